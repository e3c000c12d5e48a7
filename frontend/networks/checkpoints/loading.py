"""Loading weights files of every readable format (see :mod:`frontend.networks.checkpoints`).

:func:`split_file` tells the format of a read file and splits it into networks; each is rebuilt
from its architecture and loaded strictly.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from frontend.errors import CheckpointError, FrontendError
from frontend.networks.factory import build_net
from frontend.networks.weights_file import (
    detect_net,
    key_problems,
    list_keys,
    read_weights_file,
    strip_module,
)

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
#: Batch-norm buffers: statistics and counters, not parameters.
BN_BUFFERS = ("running_mean", "running_var", "num_batches_tracked")
_PL_PREFIXES = {"depth_net.": "depth", "pose_net.": "pose"}


def default_meta() -> dict[str, Any]:
    """The meta a file has when it says nothing: SC-Depth's normalisation, no training size."""
    return {"mean": list(DEFAULT_MEAN), "std": list(DEFAULT_STD), "height": None, "width": None}


# --------------------------------------------------------------------------------------------
# Splitting a file into networks
# --------------------------------------------------------------------------------------------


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


def split_file(obj: Any, path: Path) -> tuple[str, dict[str, dict], dict, list[str]]:
    """A read weights file as ``(format, nets, file_meta, other_nets)``; ``nets[kind] = {"state_dict", "config", "ignored"}``."""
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
        state = strip_module(obj["state_dict"])
        for key in ("epoch", "global_step"):
            if isinstance(obj.get(key), (int, float)):
                meta[key] = obj[key]
        fmt = "sc_sfmlearner"
    elif (
        isinstance(obj, Mapping) and obj and all(isinstance(v, torch.Tensor) for v in obj.values())
    ):
        state = strip_module(obj)
        fmt = "state_dict"
    else:
        what = (
            type(obj).__name__
            if not isinstance(obj, Mapping)
            else f"dict with keys {list_keys(sorted(map(str, obj)))}"
        )
        raise CheckpointError(f"{path}: no state_dict of a network found ({what})")

    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: state_dict entries that are not tensors: {list_keys(bad)}")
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


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def describe_arch(config: Mapping[str, Any]) -> str:
    """``arch-layers (decoder decoder)``, e.g. ``dispresnet-18 (sc_v1 decoder)``."""
    arch = config.get("arch", "?")
    if config.get("num_layers"):
        arch += f"-{config['num_layers']}"
    if config.get("decoder"):
        arch += f" ({config['decoder']} decoder)"
    return arch


def rebuild(kind: str, config: Mapping[str, Any], path: Path, materialise: bool = True) -> nn.Module:
    """The network of ``kind`` that ``config`` (a file's ``arch_config()``) describes, for a
    file's weights to be loaded into (:func:`load_strict`).

    Its parameters are not initialised: it is built on the meta device and, with
    ``materialise``, given uninitialised memory on the CPU (the random initialisation of
    ResNet-18's convolutions costs more than loading their weights). A network with a buffer that
    no state dict holds (so that loading would leave it unset) is built the ordinary way."""
    try:
        with torch.device("meta"):
            model = build_net(kind, dict(config))
        if not materialise:
            return model
        if {name for name, _ in model.named_buffers()} <= set(model.state_dict()):
            return _materialised(model)
        return build_net(kind, dict(config))
    except (FrontendError, ValueError) as exc:
        raise CheckpointError(
            f"{path}: cannot build the {kind} network it describes ({exc})"
        ) from None


def _materialised(model: nn.Module) -> nn.Module:
    """``model`` (built on the meta device) with uninitialised CPU memory for every parameter and
    buffer. (``Module.to_empty`` would do it through ``torch.empty_like``, whose meta-tensor path
    imports sympy and torch.fx: most of a second on the first call.)"""
    for m in model.modules():
        for name, p in m._parameters.items():
            if p is not None:
                m._parameters[name] = nn.Parameter(torch.empty(p.shape, dtype=p.dtype), requires_grad=p.requires_grad)
        for name, b in m._buffers.items():
            if b is not None:
                m._buffers[name] = torch.empty(b.shape, dtype=b.dtype)
    return model


def check_keys(
    expected: Mapping[str, torch.Tensor], entry: Mapping, kind: str, path: Path
) -> dict:
    """The file's used entries after checking them against the network's state dict."""
    state = {k: v for k, v in entry["state_dict"].items() if k not in set(entry["ignored"])}
    problems = key_problems(expected, state)
    if problems:
        raise CheckpointError(
            f"{path}: {kind} weights do not match {describe_arch(entry['config'])}: {problems}"
        )
    return state


def load_strict(model: nn.Module, entry: Mapping[str, Any], kind: str, path: Path) -> None:
    """Load a :func:`split_file` entry into ``model``: every key used, shapes equal, values finite."""
    expected = model.state_dict()
    state = check_keys(expected, entry, kind, path)
    nonfinite = [
        k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())
    ]
    if nonfinite:
        raise CheckpointError(f"{path}: {kind} weights hold NaN or Inf in {list_keys(nonfinite)}")
    for k, v in expected.items():
        if k not in state:  # num_batches_tracked only
            state[k] = torch.zeros_like(v)
    model.load_state_dict(state, strict=True)


def _num_params(state: Mapping[str, torch.Tensor], ignored: list[str]) -> int:
    skip = set(ignored)
    return int(
        sum(v.numel() for k, v in state.items() if k not in skip and not k.endswith(BN_BUFFERS))
    )


def _net_meta(fmt: str, kind: str, entry: Mapping, file_meta: Mapping, path: Path) -> dict:
    meta = default_meta()
    meta.update(file_meta)
    meta.update({"kind": kind, "format": fmt, "path": str(path)})
    config = dict(entry["config"])
    meta.update(config)
    meta["config"] = config
    meta["num_params"] = _num_params(entry["state_dict"], entry["ignored"])
    meta["ignored_keys"] = list(entry["ignored"])
    return meta


def load_net(path: str | os.PathLike, kind: str, device: Any = None) -> tuple[nn.Module, dict]:
    """The ``kind`` network of a weights file, loaded strictly, and its meta (:func:`load_depth_net`)."""
    path = Path(path)
    fmt, nets, file_meta, _ = split_file(read_weights_file(path), path)
    if kind not in nets:
        held = " and ".join(f"a {k} network" for k in nets)
        raise CheckpointError(f"{path}: holds {held}, not a {kind} network")
    entry = nets[kind]
    model = rebuild(kind, entry["config"], path)
    load_strict(model, entry, kind, path)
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
    return load_net(path, "depth", device)


def load_pose_net(path: str | os.PathLike, device: Any = None) -> tuple[nn.Module, dict]:
    """As :func:`load_depth_net`, for the pose network."""
    return load_net(path, "pose", device)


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
    fmt, nets, file_meta, others = split_file(read_weights_file(path), path)
    report: dict[str, Any] = {"path": str(path), "format": fmt, "nets": {}, "other_nets": others}
    for kind, entry in nets.items():
        model = rebuild(kind, entry["config"], path, materialise=False)
        check_keys(model.state_dict(), entry, kind, path)
        info = dict(entry["config"])
        info["description"] = describe_arch(entry["config"])
        info["num_params"] = _num_params(entry["state_dict"], entry["ignored"])
        info["ignored_keys"] = list(entry["ignored"])
        info["loads"] = True
        report["nets"][kind] = info
    meta = default_meta()
    meta.update(file_meta)
    report["meta"] = meta
    return report
