"""Reading torch weights files safely, recognising the network a state dict holds, and saying
how a state dict differs from a network's: the leaf of the loaders of :mod:`frontend.networks`.

Files are read without running arbitrary pickled code: with ``torch.load(weights_only=True)``
and, for Lightning files that pickle classes of packages that are not needed here, an unpickler
that admits only torch's weights-only allowlist and stands in an inert placeholder for any other
class. This module imports no loader and no factory (from the architectures only
:data:`~frontend.networks.resnet.RESNET_SPECS`, to tell ResNet depths apart).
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

from frontend.errors import CheckpointError
from frontend.networks.resnet import RESNET_SPECS

_MASK_BRANCH = re.compile(r"^(upconv[1-5]|predict_mask[1-4])\.")
#: ResNet networks by the input channels of their encoder: kind, architecture, the key that tells
#: each decoder variant, and those keys as a message names them.
_RESNET_DECODERS = {
    3: ("depth", "dispresnet",
        (("decoder.decoder.0.conv.conv.weight", "sc_v1"), ("decoder.upconvs0.0.conv.conv.weight", "sc_depth_pl")),
        "decoder.decoder.* or decoder.upconvs0.*"),
    6: ("pose", "poseresnet",
        (("decoder.net.0.weight", "sc_v1"), ("decoder.conv_squeeze.weight", "sc_depth_pl")),
        "decoder.net.* or decoder.conv_squeeze"),
}
#: Keys shown in a message before "... (+N more)".
SHOW_KEYS = 5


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
# Key diffing
# --------------------------------------------------------------------------------------------


def list_keys(keys: list[str]) -> str:
    """The first :data:`SHOW_KEYS` keys, comma-separated, and how many more there are."""
    shown = ", ".join(keys[:SHOW_KEYS])
    return shown + (f", ... (+{len(keys) - SHOW_KEYS} more)" if len(keys) > SHOW_KEYS else "")


def key_problems(expected: Mapping[str, torch.Tensor], state: Mapping[str, Any]) -> str:
    """How ``state`` differs from a network's ``expected`` state dict, in one line ("" if it fits).

    Lists the missing keys (``num_batches_tracked`` counters may be absent), the unexpected keys
    and the shape mismatches (``key (file shape) vs (network shape)``).
    """
    missing = [k for k in expected if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in expected]
    bad_shapes = [
        f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    parts = []
    if missing:
        parts.append(f"missing {len(missing)} key(s): {list_keys(missing)}")
    if unexpected:
        parts.append(f"unexpected {len(unexpected)} key(s): {list_keys(unexpected)}")
    if bad_shapes:
        parts.append(f"{len(bad_shapes)} shape mismatch(es): {list_keys(bad_shapes)}")
    return "; ".join(parts)


def strip_module(state: Mapping[str, Any]) -> dict[str, Any]:
    """``state`` without the ``module.`` prefix DataParallel gives every key (when all have it)."""
    keys = list(state)
    if keys and all(k.startswith("module.") for k in keys):
        return {k[len("module.") :]: v for k, v in state.items()}
    return dict(state)


# --------------------------------------------------------------------------------------------
# Recognising networks
# --------------------------------------------------------------------------------------------


def resnet_depth(state: Mapping[str, Any], prefix: str) -> int | None:
    """ResNet depth from the block counts of ``<prefix>layer1..4``; None if not a known one."""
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
        layers = resnet_depth(state, enc)
        if layers is None:
            raise CheckpointError(
                f"{where}: ResNet encoder of unknown depth (layer1..4 block counts do not match)"
            )
        ignored = sorted(k for k in state if k.startswith(f"{enc}fc."))
        if in_ch not in _RESNET_DECODERS:
            raise CheckpointError(
                f"{where}: ResNet encoder with {in_ch} input channels (expected 3 for depth, 6 for pose)"
            )
        kind, arch, keys, named = _RESNET_DECODERS[in_ch]
        decoder = next((variant for key, variant in keys if key in state), None)
        if decoder is None:
            raise CheckpointError(f"{where}: ResNet {kind} encoder without a known decoder ({named})")
        return kind, {"arch": arch, "num_layers": layers, "decoder": decoder}, ignored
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
        f"{where}: not a known depth or pose network (first keys: {list_keys(sorted(state))})"
    )
