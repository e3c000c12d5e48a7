"""Writing scslam's weights format: :func:`save_checkpoint`, and :func:`export_weights` to
rewrite other files in it."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from frontend.errors import CheckpointError
from frontend.networks.checkpoints.loading import (
    BN_BUFFERS,
    FORMAT_NAME,
    FORMAT_VERSION,
    KINDS,
    default_meta,
    inspect_weights,
    load_net,
    split_file,
)
from frontend.networks.weights_file import read_weights_file
from scslam_common.io import atomic_path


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
    file_meta = default_meta()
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
                k: v.half() if v.is_floating_point() and not k.endswith(BN_BUFFERS) else v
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


def plain_entries(meta: Mapping[str, Any], skip: tuple[str, ...] = ()) -> dict[str, Any]:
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
        _, held, src_meta, _ = split_file(read_weights_file(src), src)
        for kind in held:
            if kind in nets:
                raise CheckpointError(f"{src}: also holds a {kind} network (already read from {origin[kind]})")
            model, net_meta = load_net(src, kind, "cpu")
            nets[kind], origin[kind] = model, str(src)
            for key in ("mean", "std", "height", "width"):
                if net_meta.get(key) is not None:
                    file_meta.setdefault(key, net_meta[key])
        for k, v in plain_entries(src_meta, skip=("mean", "std", "height", "width")).items():
            file_meta.setdefault(k, v)
    if not nets:
        raise CheckpointError(f"{', '.join(map(str, srcs))}: no depth or pose network found")
    file_meta["exported_from"] = {k: os.path.basename(v) for k, v in origin.items()}
    file_meta.update(dict(meta or {}))
    save_checkpoint(path, nets, file_meta, half=half)
    return inspect_weights(path)
