"""Weights files: the official SC-Depth checkpoints and scslam's own format.

Readable formats (told apart by their content, not their names):

``sc_sfmlearner``
    SC-SfMLearner-Release (SC-Depth V1) and SfMLearner files such as
    ``dispnet_model_best.pth.tar`` / ``exp_pose_model_best.pth.tar``: a dict with ``state_dict``
    (and ``epoch``) holding one network. Depth: DispResNet-18/50 (``encoder.encoder.*``,
    ``decoder.decoder.<i>.*``), DispNet or the NeurIPS release's residual DispResNet
    (``conv1.0.*`` .. ``predict_disp1.0.*``). Pose: PoseResNet (``decoder.net.<i>.*``) or
    PoseNet/PoseExpNet (``conv1.0.*`` .. ``pose_pred.*``).
``sc_depth_pl``
    sc_depth_pl Lightning ``.ckpt`` files: ``state_dict`` with ``depth_net.`` and ``pose_net.``
    prefixes (a V2 ``rectify_net.`` is reported and not loaded) and ``hyper_parameters`` giving the
    ResNet depth and the dataset, hence the training resolution.
``state_dict``
    A bare state dict of one of the networks above (or with those prefixes).
``scslam``
    :func:`save_checkpoint`'s files: one or both networks, each with its ``arch_config()``, plus a
    ``meta`` dict (normalisation, training resolution, anything else), so the file alone rebuilds
    the networks.

``module.`` prefixes (DataParallel) are removed. The architecture is read from the key names and
shapes; loading is then strict: every parameter and buffer of the network must be in the file
with its shape, and every key of the file must be used, except three kinds of keys known to be
unused: a torchvision ``fc`` classifier left in a ResNet encoder (``encoder.encoder.fc.*``),
the explainability-mask branch of a PoseExpNet, and the ``num_batches_tracked`` counters of
batch norm (absent from files of old PyTorch; they do not affect the outputs).

Files are read without running arbitrary pickled code: with ``torch.load(weights_only=True)``
and, for Lightning files that pickle classes of packages that are not needed here, an unpickler
that admits only torch's weights-only allowlist and stands in an inert placeholder for any other
class.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import pickle
import re
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from common.io import atomic_path
from frontend.errors import CheckpointError

FORMAT_NAME = "scslam-weights"
FORMAT_VERSION = 1
#: Input normalisation of every SC-Depth network: ``(x / 255 - mean) / std`` per channel.
DEFAULT_MEAN = (0.45, 0.45, 0.45)
DEFAULT_STD = (0.225, 0.225, 0.225)
#: Training resolution ``(width, height)`` of sc_depth_pl models per ``dataset_name``.
SC_DEPTH_PL_TRAINING_SIZE = {
    "kitti": (832, 256),
    "ddad": (640, 384),
    "nyu": (320, 256),
    "tum": (320, 256),
    "bonn": (320, 256),
}
KINDS = ("depth", "pose")
_PL_PREFIXES = {"depth_net.": "depth", "pose_net.": "pose"}
_BN_BUFFERS = ("running_mean", "running_var", "num_batches_tracked")
_MASK_BRANCH = re.compile(r"^(upconv[1-5]|predict_mask[1-4])\.")
_SHOW = 5


# --------------------------------------------------------------------------------------------
# Reading files safely
# --------------------------------------------------------------------------------------------


class _Unresolved(dict):
    """Inert stand-in for a class a checkpoint names that is not needed to read weights.

    It records its constructor arguments and pickled state and behaves as a dict (Lightning's
    ``AttributeDict`` is one), so hyper-parameters stay readable.
    """

    qualified_name = "?"

    def __new__(cls, *args: Any, **kwargs: Any):
        return dict.__new__(cls)

    def __init__(self, *args: Any, **kwargs: Any):
        dict.__init__(self)
        self.__dict__["args"] = args

    def __setstate__(self, state: Any) -> None:
        self.__dict__["state"] = state

    def __repr__(self) -> str:
        return f"<unresolved {self.qualified_name} {dict.__repr__(self)}>"


_STUBS: dict[str, type] = {}


def _stub(qualified_name: str) -> type:
    if qualified_name not in _STUBS:
        _STUBS[qualified_name] = type(
            "Unresolved", (_Unresolved,), {"qualified_name": qualified_name}
        )
    return _STUBS[qualified_name]


def _allowed_globals() -> dict[str, Any]:
    allowed: dict[str, Any] = {}
    with contextlib.suppress(Exception):  # torch's own weights-only allowlist (private helper)
        from torch._weights_only_unpickler import _get_allowed_globals

        allowed.update(_get_allowed_globals())
    if not allowed:
        allowed.update(
            {
                "collections.OrderedDict": collections.OrderedDict,
                "torch._utils._rebuild_tensor_v2": torch._utils._rebuild_tensor_v2,
                "torch._utils._rebuild_parameter": torch._utils._rebuild_parameter,
                "torch.device": torch.device,
            }
        )
    allowed["argparse.Namespace"] = argparse.Namespace
    return allowed


class _PlaceholderUnpickler(pickle.Unpickler):
    _allowed: dict[str, Any] | None = None

    def find_class(self, module: str, name: str) -> Any:
        if _PlaceholderUnpickler._allowed is None:
            _PlaceholderUnpickler._allowed = _allowed_globals()
        full = f"{module}.{name}"
        if full in _PlaceholderUnpickler._allowed:
            return _PlaceholderUnpickler._allowed[full]
        return _stub(full)


_placeholder_pickle = types.ModuleType("scslam_placeholder_pickle")
_placeholder_pickle.Unpickler = _PlaceholderUnpickler
_placeholder_pickle.load = lambda f, **kw: _PlaceholderUnpickler(f, **kw).load()


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def read_weights_file(path: str | os.PathLike) -> Any:
    """Unpickle a torch weights file onto the CPU without executing pickled code.

    Raises:
        CheckpointError: the file is missing, truncated, corrupt or not a torch file.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: weights file not found")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "global" not in str(exc).lower():
            raise CheckpointError(
                f"{path}: corrupt or not a torch weights file ({_short(exc)})"
            ) from None
    except Exception as exc:  # noqa: BLE001 - torch reports bad files with many exception types
        raise CheckpointError(
            f"{path}: corrupt, truncated or not a torch weights file ({_short(exc)})"
        ) from None
    try:  # the file pickles classes of other packages (e.g. Lightning's AttributeDict)
        return torch.load(
            path, map_location="cpu", pickle_module=_placeholder_pickle, weights_only=False
        )
    except Exception as exc:  # noqa: BLE001 - as above
        raise CheckpointError(
            f"{path}: corrupt, truncated or not a torch weights file ({_short(exc)})"
        ) from None


# --------------------------------------------------------------------------------------------
# Recognising networks
# --------------------------------------------------------------------------------------------


def _listing(keys: list[str]) -> str:
    shown = ", ".join(keys[:_SHOW])
    return shown + (f", ... (+{len(keys) - _SHOW} more)" if len(keys) > _SHOW else "")


def _format_key_problem(missing: list[str], unexpected: list[str], bad_shapes: list[str]) -> str:
    parts = []
    if missing:
        parts.append(f"missing {len(missing)} key(s): {_listing(missing)}")
    if unexpected:
        parts.append(f"unexpected {len(unexpected)} key(s): {_listing(unexpected)}")
    if bad_shapes:
        parts.append(f"{len(bad_shapes)} shape mismatch(es): {_listing(bad_shapes)}")
    return "; ".join(parts)


def _strip_module(state: Mapping[str, Any]) -> dict[str, Any]:
    keys = list(state)
    if keys and all(k.startswith("module.") for k in keys):
        return {k[len("module.") :]: v for k, v in state.items()}
    return dict(state)


def _resnet_depth(state: Mapping[str, Any], prefix: str) -> int | None:
    """ResNet depth from the block counts of ``<prefix>layer1..4``; None if not a known one."""
    from frontend.networks.resnet import RESNET_SPECS

    counts = []
    for stage in range(1, 5):
        pat = re.compile(rf"^{re.escape(prefix)}layer{stage}\.(\d+)\.")
        idx = {int(m.group(1)) for k in state if (m := pat.match(k))}
        counts.append(max(idx) + 1 if idx else 0)
    block = "bottleneck" if f"{prefix}layer1.0.conv3.weight" in state else "basic"
    for layers, (kind, blocks) in RESNET_SPECS.items():
        if kind == block and tuple(counts) == blocks:
            return layers
    return None


def detect_net(state: Mapping[str, Any], where: str = "state dict") -> tuple[str, dict, list[str]]:
    """Tell which network a state dict (``module.`` prefix removed) belongs to.

    Returns:
        ``(kind, arch_config, ignored_keys)``: ``kind`` is ``"depth"`` or ``"pose"``,
        ``arch_config`` the arguments of the factory, ``ignored_keys`` the keys of the file known to
        be unused (torchvision ``fc``, PoseExpNet mask branch).

    Raises:
        CheckpointError: the keys are not those of a known network.
    """
    enc = "encoder.encoder."
    if f"{enc}conv1.weight" in state:
        w = state[f"{enc}conv1.weight"]
        in_ch = int(w.shape[1]) if getattr(w, "ndim", 0) == 4 else -1
        layers = _resnet_depth(state, enc)
        if layers is None:
            raise CheckpointError(
                f"{where}: ResNet encoder of unknown depth (layer1..4 block counts do not match)"
            )
        ignored = sorted(k for k in state if k.startswith(f"{enc}fc."))
        if in_ch == 3:
            if "decoder.decoder.0.conv.conv.weight" in state:
                decoder = "sc_v1"
            elif "decoder.upconvs0.0.conv.conv.weight" in state:
                decoder = "sc_depth_pl"
            else:
                raise CheckpointError(
                    f"{where}: ResNet depth encoder without a known decoder (decoder.decoder.* or decoder.upconvs0.*)"
                )
            return (
                "depth",
                {"arch": "dispresnet", "num_layers": layers, "decoder": decoder},
                ignored,
            )
        if in_ch == 6:
            if "decoder.net.0.weight" in state:
                decoder = "sc_v1"
            elif "decoder.conv_squeeze.weight" in state:
                decoder = "sc_depth_pl"
            else:
                raise CheckpointError(
                    f"{where}: ResNet pose encoder without a known decoder (decoder.net.* or decoder.conv_squeeze)"
                )
            return "pose", {"arch": "poseresnet", "num_layers": layers, "decoder": decoder}, ignored
        raise CheckpointError(
            f"{where}: ResNet encoder with {in_ch} input channels (expected 3 for depth, 6 for pose)"
        )
    if "conv1.0.weight" in state and "predict_disp1.0.weight" in state:
        arch = "dispresnet_cc" if "conv2.0.conv1.weight" in state else "dispnet"
        return "depth", {"arch": arch, "num_layers": None, "decoder": None}, []
    if "conv1.0.weight" in state and "pose_pred.weight" in state:
        in_ch = int(state["conv1.0.weight"].shape[1])
        if in_ch % 3 or in_ch < 6:
            raise CheckpointError(
                f"{where}: PoseNet with {in_ch} input channels (expected 6, 9, ...)"
            )
        ignored = sorted(k for k in state if _MASK_BRANCH.match(k))
        config = {
            "arch": "posenet",
            "num_layers": None,
            "decoder": None,
            "nb_ref_imgs": in_ch // 3 - 1,
        }
        return "pose", config, ignored
    raise CheckpointError(
        f"{where}: not a known depth or pose network (first keys: {_listing(sorted(state))})"
    )


def _attr(obj: Any, name: str) -> Any:
    if obj is None:
        return None
    if isinstance(obj, argparse.Namespace):
        return getattr(obj, name, None)
    if isinstance(obj, Mapping) and name in obj:
        return obj[name]
    for holder in ("state", "args"):
        inner = getattr(obj, "__dict__", {}).get(holder)
        if isinstance(inner, Mapping) and name in inner:
            return inner[name]
    return None


def _plain(value: Any) -> Any:
    """A JSON-friendly copy of a hyper-parameter value (others become their repr)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        return value.item()
    return repr(value)


def _split_file(obj: Any, path: Path) -> tuple[str, dict[str, dict], dict, list[str]]:
    """``(format, nets, file_meta, other_nets)``; ``nets[kind] = {"state_dict", "config", "ignored"}``."""
    if isinstance(obj, Mapping) and obj.get("format") == FORMAT_NAME:
        if obj.get("version") != FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: {FORMAT_NAME} version {obj.get('version')!r} is not supported (expected {FORMAT_VERSION})"
            )
        nets_in = obj.get("nets")
        if not isinstance(nets_in, Mapping) or not nets_in:
            raise CheckpointError(f"{path}: {FORMAT_NAME} file without networks")
        nets = {}
        for kind, entry in nets_in.items():
            if (
                kind not in KINDS
                or not isinstance(entry, Mapping)
                or not isinstance(entry.get("state_dict"), Mapping)
            ):
                raise CheckpointError(f"{path}: malformed entry {kind!r} in {FORMAT_NAME} file")
            nets[kind] = {
                "state_dict": dict(entry["state_dict"]),
                "config": dict(entry.get("config", {})),
                "ignored": [],
            }
        return "scslam", nets, dict(obj.get("meta") or {}), []

    meta: dict[str, Any] = {}
    if isinstance(obj, Mapping) and isinstance(obj.get("state_dict"), Mapping):
        state = _strip_module(obj["state_dict"])
        for key in ("epoch", "global_step"):
            if isinstance(obj.get(key), (int, float)):
                meta[key] = obj[key]
        fmt = "sc_sfmlearner"
    elif (
        isinstance(obj, Mapping) and obj and all(isinstance(v, torch.Tensor) for v in obj.values())
    ):
        state = _strip_module(obj)
        fmt = "state_dict"
    else:
        what = (
            type(obj).__name__
            if not isinstance(obj, Mapping)
            else f"dict with keys {_listing(sorted(map(str, obj)))}"
        )
        raise CheckpointError(f"{path}: no state_dict of a network found ({what})")

    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: state_dict entries that are not tensors: {_listing(bad)}")
    if any(k.startswith(p) for k in state for p in _PL_PREFIXES):
        nets, others = {}, set()
        for prefix, kind in _PL_PREFIXES.items():
            sub = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
            if sub:
                nets[kind] = sub
        for k in state:
            if not any(k.startswith(p) for p in _PL_PREFIXES):
                others.add(k.split(".", 1)[0])
        if fmt == "sc_sfmlearner":
            fmt = "sc_depth_pl"
            hparams = _attr(obj.get("hyper_parameters"), "hparams") or obj.get("hyper_parameters")
            for key in ("model_version", "dataset_name", "resnet_layers"):
                value = _attr(hparams, key)
                if value is not None:
                    meta[key] = _plain(value)
            size = SC_DEPTH_PL_TRAINING_SIZE.get(str(meta.get("dataset_name", "")).lower())
            if size is not None:
                meta["width"], meta["height"] = size
            if isinstance(obj.get("pytorch-lightning_version"), str):
                meta["pytorch_lightning_version"] = obj["pytorch-lightning_version"]
        out = {}
        for kind, sub in nets.items():
            det_kind, config, ignored = detect_net(sub, f"{path} ({kind}_net)")
            if det_kind != kind:
                raise CheckpointError(f"{path}: {kind}_net.* holds a {det_kind} network")
            out[kind] = {"state_dict": sub, "config": config, "ignored": ignored}
        return fmt, out, meta, sorted(others)
    kind, config, ignored = detect_net(state, str(path))
    return fmt, {kind: {"state_dict": state, "config": config, "ignored": ignored}}, meta, []


def _describe(config: Mapping[str, Any]) -> str:
    arch = config.get("arch", "?")
    if config.get("num_layers"):
        arch += f"-{config['num_layers']}"
    if config.get("decoder"):
        arch += f" ({config['decoder']} decoder)"
    return arch


def _build(kind: str, config: Mapping[str, Any], path: Path) -> nn.Module:
    from frontend.errors import FrontendError
    from frontend.networks import build_net

    try:
        return build_net(kind, dict(config))
    except (FrontendError, ValueError) as exc:
        raise CheckpointError(
            f"{path}: cannot build the {kind} network it describes ({exc})"
        ) from None


def _check_keys(
    expected: Mapping[str, torch.Tensor], entry: Mapping, kind: str, path: Path
) -> dict:
    """The file's used entries after checking them against the network's state dict."""
    state = {k: v for k, v in entry["state_dict"].items() if k not in set(entry["ignored"])}
    missing = [k for k in expected if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in expected]
    bad_shapes = [
        f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    if missing or unexpected or bad_shapes:
        raise CheckpointError(
            f"{path}: {kind} weights do not match {_describe(entry['config'])}: "
            + _format_key_problem(missing, unexpected, bad_shapes)
        )
    return state


def _load_strict(model: nn.Module, entry: Mapping[str, Any], kind: str, path: Path) -> None:
    expected = model.state_dict()
    state = _check_keys(expected, entry, kind, path)
    nonfinite = [
        k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())
    ]
    if nonfinite:
        raise CheckpointError(f"{path}: {kind} weights hold NaN or Inf in {_listing(nonfinite)}")
    for k, v in expected.items():
        if k not in state:  # num_batches_tracked only
            state[k] = torch.zeros_like(v)
    model.load_state_dict(state, strict=True)


def _num_params(state: Mapping[str, torch.Tensor], ignored: list[str]) -> int:
    skip = set(ignored)
    return int(
        sum(v.numel() for k, v in state.items() if k not in skip and not k.endswith(_BN_BUFFERS))
    )


def _net_meta(fmt: str, kind: str, entry: Mapping, file_meta: Mapping, path: Path) -> dict:
    meta: dict[str, Any] = {
        "mean": list(DEFAULT_MEAN),
        "std": list(DEFAULT_STD),
        "height": None,
        "width": None,
    }
    meta.update(file_meta)
    meta.update({"kind": kind, "format": fmt, "path": str(path)})
    config = dict(entry["config"])
    meta.update(config)
    meta["config"] = config
    meta["num_params"] = _num_params(entry["state_dict"], entry["ignored"])
    meta["ignored_keys"] = list(entry["ignored"])
    return meta


def _load_kind(path: str | os.PathLike, kind: str, device: Any) -> tuple[nn.Module, dict]:
    path = Path(path)
    fmt, nets, file_meta, _ = _split_file(read_weights_file(path), path)
    if kind not in nets:
        held = " and ".join(f"a {k} network" for k in nets)
        raise CheckpointError(f"{path}: holds {held}, not a {kind} network")
    entry = nets[kind]
    model = _build(kind, entry["config"], path)
    _load_strict(model, entry, kind, path)
    model.eval()
    if device is not None:
        model.to(device)
    return model, _net_meta(fmt, kind, entry, file_meta, path)


def load_depth_net(path: str | os.PathLike, device: Any = None) -> tuple[nn.Module, dict]:
    """Build the depth network a weights file describes and load its weights strictly.

    Args:
        path: any format of the module docstring.
        device: where to put the model (default: stays on the CPU).

    Returns:
        ``(model, meta)``: the network in eval mode and a dict with ``kind``, ``format``,
        ``arch``, ``num_layers``, ``decoder``, ``config`` (for ``build_depth_net``), ``mean``,
        ``std``, ``height``/``width`` (training resolution, None when the file does not say),
        ``num_params``, ``ignored_keys``, ``path`` and whatever the file's own meta holds.

    Raises:
        CheckpointError: unreadable file, no depth network in it, or keys/shapes that do not match
            (the message lists the missing and unexpected keys).
    """
    return _load_kind(path, "depth", device)


def load_pose_net(path: str | os.PathLike, device: Any = None) -> tuple[nn.Module, dict]:
    """As :func:`load_depth_net`, for the pose network."""
    return _load_kind(path, "pose", device)


def inspect_weights(path: str | os.PathLike) -> dict:
    """Say what a weights file holds, checking that each network in it loads.

    Returns:
        ``{"path", "format", "nets": {kind: {"arch", "num_layers", "decoder", ["nb_ref_imgs"],
        "description", "num_params", "ignored_keys", "loads": True}}, "meta": {...},
        "other_nets": [...]}``; ``meta`` holds the normalisation, training resolution and what
        else the file records (epoch, dataset, ...); ``other_nets`` the prefixes of networks scslam
        does not use (e.g. ``rectify_net`` of SC-DepthV2).

    Raises:
        CheckpointError: as :func:`load_depth_net`.
    """
    path = Path(path)
    fmt, nets, file_meta, others = _split_file(read_weights_file(path), path)
    report: dict[str, Any] = {"path": str(path), "format": fmt, "nets": {}, "other_nets": others}
    for kind, entry in nets.items():
        with torch.device("meta"):
            model = _build(kind, entry["config"], path)
        _check_keys(model.state_dict(), entry, kind, path)
        info = dict(entry["config"])
        info["description"] = _describe(entry["config"])
        info["num_params"] = _num_params(entry["state_dict"], entry["ignored"])
        info["ignored_keys"] = list(entry["ignored"])
        info["loads"] = True
        report["nets"][kind] = info
    meta = {"mean": list(DEFAULT_MEAN), "std": list(DEFAULT_STD), "height": None, "width": None}
    meta.update(file_meta)
    report["meta"] = meta
    return report


# --------------------------------------------------------------------------------------------
# Writing scslam's format
# --------------------------------------------------------------------------------------------


def _kind_of(model: nn.Module) -> str:
    if hasattr(model, "depth") and hasattr(model, "disparities"):
        return "depth"
    return "pose"


def _check_plain(value: Any, where: str) -> None:
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, str):
                raise CheckpointError(f"checkpoint meta {where}: keys must be strings, got {k!r}")
            _check_plain(v, f"{where}.{k}")
        return
    raise CheckpointError(
        f"checkpoint meta {where}: expected a number, string, list or dict, got {type(value).__name__}"
    )


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module | Mapping[str, nn.Module],
    meta: Mapping[str, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write networks and what rebuilds them into one file, atomically (temp file + rename).

    Args:
        path: the file to write (its folder must exist).
        model: a depth or pose network of :mod:`frontend.networks`, or ``{"depth": net,
            "pose": net}`` (either may be left out).
        meta: plain values stored beside the weights: ``height`` and ``width`` (training
            resolution), ``mean`` and ``std`` (normalisation, default SC-Depth's 0.45 / 0.225)
            and anything else (step, dataset, losses...). Numbers, strings, lists, dicts only.
        half: store the floating-point parameters as float16 (half the size; batch-norm
            statistics stay float32). Loading converts them back to float32.

    Returns:
        ``path``.

    Raises:
        CheckpointError: a network without ``arch_config()``, non-plain meta, or the file
            cannot be written.
    """
    path = Path(path)
    nets_in = dict(model) if isinstance(model, Mapping) else {_kind_of(model): model}
    if not nets_in or any(k not in KINDS for k in nets_in):
        raise CheckpointError(
            f"{path}: save_checkpoint expects a network or a dict with keys {KINDS}"
        )
    file_meta = {
        "mean": list(DEFAULT_MEAN),
        "std": list(DEFAULT_STD),
        "height": None,
        "width": None,
    }
    file_meta.update(dict(meta or {}))
    _check_plain(file_meta, "meta")
    nets = {}
    for kind, net in nets_in.items():
        if not hasattr(net, "arch_config"):
            raise CheckpointError(
                f"{path}: the {kind} network {type(net).__name__} has no arch_config()"
            )
        state = {
            k: v.detach().to("cpu", copy=True).contiguous() for k, v in net.state_dict().items()
        }
        if half:
            state = {
                k: v.half() if v.is_floating_point() and not k.endswith(_BN_BUFFERS) else v
                for k, v in state.items()
            }
        nets[kind] = {"config": dict(net.arch_config()), "state_dict": state}
    if half:
        file_meta["stored_dtype"] = "float16"
    payload = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "meta": file_meta, "nets": nets}
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise CheckpointError(f"{path}: output folder {parent} does not exist")
    try:
        with atomic_path(path) as tmp:
            torch.save(payload, tmp)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot write weights ({exc.strerror or exc})") from None
    return path


def _plain_entries(meta: Mapping[str, Any], skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """The entries of a file's meta that can be written again (plain values), less ``skip``."""
    kept = {}
    for k, v in meta.items():
        if k in skip:
            continue
        try:
            _check_plain(v, k)
        except CheckpointError:
            continue
        kept[k] = v
    return kept


def export_weights(
    sources: str | os.PathLike | list[str | os.PathLike],
    path: str | os.PathLike,
    half: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> dict:
    """Rewrite the networks of one or more weights files (any readable format) as one scslam file.

    For example the official SC-SfMLearner-Release pair (``dispnet_model_best.pth.tar`` and
    ``exp_pose_model_best.pth.tar``) becomes one file with both networks, or a training checkpoint
    becomes a float16 file to ship (``half=True``).

    Args:
        sources: weights file(s); each network kind may come from one file only.
        path: the scslam file to write (atomically).
        half: store float16 parameters (see :func:`save_checkpoint`).
        meta: extra meta entries (override those read from the sources).

    Returns:
        :func:`inspect_weights` of the written file.

    Raises:
        CheckpointError: unreadable sources, a kind found in two sources, or none found.
    """
    srcs = [Path(p) for p in (sources if isinstance(sources, (list, tuple)) else [sources])]
    nets: dict[str, nn.Module] = {}
    file_meta: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for src in srcs:
        _, held, src_meta, _ = _split_file(read_weights_file(src), src)
        for kind in held:
            if kind in nets:
                raise CheckpointError(f"{src}: also holds a {kind} network (already read from {origin[kind]})")
            model, net_meta = _load_kind(src, kind, "cpu")
            nets[kind], origin[kind] = model, str(src)
            for key in ("mean", "std", "height", "width"):
                if net_meta.get(key) is not None:
                    file_meta.setdefault(key, net_meta[key])
        for k, v in _plain_entries(src_meta, skip=("mean", "std", "height", "width")).items():
            file_meta.setdefault(k, v)
    if not nets:
        raise CheckpointError(f"{', '.join(map(str, srcs))}: no depth or pose network found")
    file_meta["exported_from"] = {k: os.path.basename(v) for k, v in origin.items()}
    file_meta.update(dict(meta or {}))
    save_checkpoint(path, nets, file_meta, half=half)
    return inspect_weights(path)



def average_weights(
    sources: list[str | os.PathLike],
    path: str | os.PathLike,
    half: bool = False,
    meta: Mapping[str, Any] | None = None,
) -> dict:
    """Write the equal-weight average of several weights files of the same networks (a "model
    soup", or stochastic weight averaging over saved epochs) as one scslam file.

    Every floating-point parameter and buffer (batch-norm statistics too) is the mean over the
    files, summed in float64; integer buffers (batch-norm counters, which do not affect the
    outputs) are the last file's. A training run's ``average.pth`` (``TrainOptions.average_from``)
    equals this average of its ``epoch_NNN.pth`` files from that epoch on.

    Args:
        sources: at least two weights files (any readable format), each holding the same kinds
            of network with the same architecture.
        path: the scslam file to write (atomically).
        half: store float16 parameters (see :func:`save_checkpoint`).
        meta: extra meta entries (override those of the first file).

    Returns:
        :func:`inspect_weights` of the written file.

    Raises:
        CheckpointError: fewer than two files, unreadable files, or files whose networks differ
            in kind or architecture (the message names the file).
    """
    srcs = [Path(p) for p in sources]
    if len(srcs) < 2:
        raise CheckpointError(f"average_weights: expected at least two weights files, got {len(srcs)}")
    kinds: list[str] | None = None
    configs: dict[str, dict] = {}
    sums: dict[str, dict[str, torch.Tensor]] = {}
    models: dict[str, nn.Module] = {}
    file_meta: dict[str, Any] = {}
    for i, src in enumerate(srcs):
        _, held, src_meta, _ = _split_file(read_weights_file(src), src)
        if kinds is None:
            kinds = sorted(held)
            # validation, epoch and step describe one file, not the average
            file_meta.update(_plain_entries(src_meta, skip=("val", "epoch", "step", "stored_dtype")))
        elif sorted(held) != kinds:
            raise CheckpointError(
                f"{src}: holds the {' and '.join(sorted(held))} network(s), but {srcs[0]} holds {' and '.join(kinds)}"
            )
        for kind in kinds:
            config = dict(held[kind]["config"])
            model = _build(kind, config, src)  # from the file read above, strictly as load_*_net does
            _load_strict(model, held[kind], kind, src)
            if i == 0:
                configs[kind], models[kind] = config, model
                sums[kind] = {k: v.double() for k, v in model.state_dict().items() if v.is_floating_point()}
                continue
            if config != configs[kind]:
                mine, theirs = _describe(config), _describe(configs[kind])
                if mine == theirs:
                    mine, theirs = str(config), str(configs[kind])
                raise CheckpointError(
                    f"{src}: its {kind} network is {mine}, but {srcs[0]}'s is {theirs}; only the same "
                    "architecture can be averaged"
                )
            state = model.state_dict()
            for k, acc in sums[kind].items():
                acc += state[k].double()
            ints = {k: v for k, v in state.items() if not v.is_floating_point()}
            models[kind].load_state_dict(ints, strict=False)
    for kind, model in models.items():
        ref = model.state_dict()
        model.load_state_dict({k: (acc / len(srcs)).to(ref[k].dtype) for k, acc in sums[kind].items()}, strict=False)
    file_meta["averaged_from"] = [os.path.basename(s) for s in srcs]
    file_meta.update(dict(meta or {}))
    save_checkpoint(path, models, file_meta, half=half)
    return inspect_weights(path)
