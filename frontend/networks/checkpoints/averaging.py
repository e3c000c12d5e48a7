"""Averaging weights files of the same networks (:func:`average_weights`)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from frontend.errors import CheckpointError
from frontend.networks.checkpoints.loading import (
    describe_arch,
    inspect_weights,
    load_strict,
    rebuild,
    split_file,
)
from frontend.networks.checkpoints.saving import plain_entries, save_checkpoint
from frontend.networks.weights_file import read_weights_file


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
        _, held, src_meta, _ = split_file(read_weights_file(src), src)
        if kinds is None:
            kinds = sorted(held)
            # validation, epoch and step describe one file, not the average
            file_meta.update(plain_entries(src_meta, skip=("val", "epoch", "step", "stored_dtype")))
        elif sorted(held) != kinds:
            raise CheckpointError(
                f"{src}: holds the {' and '.join(sorted(held))} network(s), but {srcs[0]} holds {' and '.join(kinds)}"
            )
        for kind in kinds:
            config = dict(held[kind]["config"])
            model = rebuild(kind, config, src)  # from the file read above, strictly as load_*_net does
            load_strict(model, held[kind], kind, src)
            if i == 0:
                configs[kind], models[kind] = config, model
                sums[kind] = {k: v.double() for k, v in model.state_dict().items() if v.is_floating_point()}
                continue
            if config != configs[kind]:
                mine, theirs = describe_arch(config), describe_arch(configs[kind])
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
