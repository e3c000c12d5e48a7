"""The training state in ``resume.pt``: what :func:`frontend.train.train` needs to continue a run
exactly (networks, optimiser, schedule, position, best score, averages, random states), written
atomically, read back and checked against the options of the resumed run."""

from __future__ import annotations

import collections
import os
import random
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from common.io import atomic_path
from frontend.config import LossConfig, TrainOptions
from frontend.errors import CheckpointError
from frontend.train.averaging import EpochAverage

RESUME_FORMAT = "scslam-train-state"
RESUME_VERSION = 1
#: Options that must not change when a run is resumed (they define the data order and the loss).
RESUME_FIXED = ("batch_size", "epoch_size", "seed", "loss")


def rng_state() -> dict:
    """The python, numpy, torch (and CUDA) random states."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_training_state(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save(obj)`` to ``path`` atomically; a failed write keeps the previous file whole.

    Raises:
        CheckpointError: the file cannot be written (disk full, folder gone...).
    """
    try:
        with atomic_path(path) as tmp:
            torch.save(obj, tmp)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot write the training state ({exc.strerror or exc})") from None


def fixed_options(opts: TrainOptions, seed: int) -> dict:
    """The values of :data:`RESUME_FIXED` for a run of ``opts`` seeded with ``seed``."""
    d = {**asdict(opts), "seed": seed}
    return {k: d[k] for k in RESUME_FIXED}


def load_resume_state(path: str | os.PathLike) -> dict:
    """Read a ``resume.pt`` written by :func:`frontend.train.train` (CPU tensors).

    The file holds numpy and python random states, so it is unpickled in full: resume only
    from files your own runs wrote.

    Raises:
        CheckpointError: missing, unreadable or not a training state.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: training state not found (nothing to resume)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - torch reports bad files with many exception types
        raise CheckpointError(f"{path}: corrupt or truncated training state ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != RESUME_FORMAT:
        raise CheckpointError(f"{path}: not a training state written by scslam")
    return state


def check_resumable(state: dict, src: Path, opts: TrainOptions, seed: int) -> None:
    """Refuse to resume ``state`` (read from ``src``) with other fixed options or another
    ``select_by``, naming what changed."""
    fixed = fixed_options(opts, seed)
    saved_loss = state["options"].get("loss")
    if isinstance(saved_loss, dict):  # states from before a loss option existed: its default
        state["options"]["loss"] = {**asdict(LossConfig()), **saved_loss}
    if state["options"] != fixed:
        changed = []
        for k in RESUME_FIXED:
            old, new = state["options"].get(k), fixed[k]
            if isinstance(new, dict) and isinstance(old, dict):
                changed += [f"loss.{j}: {old.get(j)!r} -> {v!r}" for j, v in new.items() if old.get(j) != v]
            elif old != new:
                changed.append(f"{k}: {old!r} -> {new!r}")
        raise CheckpointError(
            f"{src}: this run changes {', '.join(changed)}; resume with the same batch size, "
            "epoch size, seed and loss"
        )
    if state.get("select_by", "score") != opts.select_by:
        raise CheckpointError(
            f"{src}: best.pth of this run follows {state.get('select_by', 'score')!r}, not "
            f"{opts.select_by!r} (train.select_by); resume with the same choice"
        )


def restore(state: dict, src: Path, core: nn.Module, optimizer: torch.optim.Optimizer,
            scheduler: torch.optim.lr_scheduler.MultiStepLR, average: EpochAverage,
            opts: TrainOptions, seed: int) -> tuple[int, int, int, float]:
    """Load a checked training state into the networks, optimiser, schedule and average, and
    restore the random states.

    Returns:
        ``(epoch, batch, step, best)`` to continue from.

    Raises:
        CheckpointError: other fixed options, or a state that does not fit these networks.
    """
    check_resumable(state, src, opts, seed)
    try:
        core.depth_net.load_state_dict(state["depth"])
        core.pose_net.load_state_dict(state["pose"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        average.restore(state, src, core)
        # The schedule of this run applies from here on (the saved one may differ).
        scheduler.milestones = collections.Counter(opts.lr_milestones)
        scheduler.gamma = opts.lr_gamma
    except (RuntimeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{src}: does not match these networks ({str(exc).splitlines()[0]})") from None
    set_rng_state(state["rng"])
    return state["epoch"], state["batch"], state["step"], state["best"]
