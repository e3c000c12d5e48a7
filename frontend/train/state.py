"""The training state in ``resume.pt``: what :func:`frontend.train.train` needs to continue a run
exactly (networks, optimiser, schedule, position, best score, averages, random states), written
atomically, read back and checked against the options of the resumed run.

A state written at the end of an epoch holds no copy of the networks: they are those of
``last.pth``, written just before, so the state names that file and its step (``nets_file``,
``nets_step``) and :func:`restore` reads them from there. While ``last.pth`` is replaced, the
networks the current ``resume.pt`` refers to stay in ``resume_nets.pth`` (a hard link, no
space), removed once the new state is written, so a run killed in between still resumes. A state
written mid-epoch (``checkpoint_every``) holds the networks itself.
"""

from __future__ import annotations

import collections
import os
import random
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from frontend.config import LossConfig, TrainOptions
from frontend.errors import CheckpointError
from frontend.train.averaging import EpochAverage
from scslam_common.io import atomic_path

RESUME_FORMAT = "scslam-train-state"
RESUME_VERSION = 2
#: The weights file a state written at the end of an epoch takes its networks from.
NETS_FILE = "last.pth"
#: Where those networks are kept while ``NETS_FILE`` is being replaced.
KEPT_NETS_FILE = "resume_nets.pth"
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


def link_or_copy(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Make ``dst`` the same file as ``src``: a hard link (no space) where the file system has
    them, else a copy; ``dst`` is replaced atomically.

    Raises:
        CheckpointError: neither can be made (disk full, folder gone...).
    """
    src, dst = Path(src), Path(dst)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.link")
    try:
        tmp.unlink(missing_ok=True)
        try:
            os.link(src, tmp)
        except OSError:  # no hard links here (some network and FAT file systems)
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CheckpointError(f"{dst}: cannot write it as {src.name} ({exc.strerror or exc})") from None
    return dst


def keep_state_nets(out_dir: Path) -> None:
    """Before ``NETS_FILE`` in ``out_dir`` is replaced: keep its networks as ``KEPT_NETS_FILE``
    for the ``resume.pt`` there that may refer to them (unless kept already)."""
    nets, kept = out_dir / NETS_FILE, out_dir / KEPT_NETS_FILE
    if nets.is_file() and (out_dir / "resume.pt").is_file() and not kept.is_file():
        link_or_copy(nets, kept)


def drop_kept_nets(out_dir: Path) -> None:
    """After a new ``resume.pt`` is in place: the kept networks are no longer needed (a file that
    cannot be removed is left: it costs space, not correctness)."""
    try:
        (out_dir / KEPT_NETS_FILE).unlink(missing_ok=True)
    except OSError:
        pass


def state_nets(state: dict, src: Path) -> tuple[dict, dict, Path | None]:
    """``(depth, pose, file)``: the network state dicts of a training state read from ``src``, and
    the weights file beside it they came from (None when the state holds them itself).

    Raises:
        CheckpointError: the file the state names is missing or holds the networks of another step.
    """
    if "depth" in state:
        return state["depth"], state["pose"], None
    want = state["nets_step"]
    seen = []
    for path in (src.parent / state["nets_file"], src.parent / KEPT_NETS_FILE):
        if not path.is_file():
            continue
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
            step, nets = payload["meta"].get("step"), payload["nets"]
        except Exception:  # noqa: BLE001 - torch reports bad files with many exception types
            seen.append(f"{path.name} unreadable")
            continue
        if step == want:
            return nets["depth"]["state_dict"], nets["pose"]["state_dict"], path
        seen.append(f"{path.name} holds step {step}")
    raise CheckpointError(
        f"{src}: takes the networks of step {want} from {state['nets_file']} beside it, but "
        f"{', '.join(seen) or 'it is missing'}; keep resume.pt with the run folder's weights files"
    )


def fixed_options(opts: TrainOptions, seed: int) -> dict:
    """The values of :data:`RESUME_FIXED` for a run of ``opts`` seeded with ``seed``."""
    d = {**asdict(opts), "batch_size": opts.optim.batch_size, "seed": seed}  # the key resume.pt files keep
    return {k: d[k] for k in RESUME_FIXED}


def load_resume_state(path: str | os.PathLike) -> dict:
    """Read a ``resume.pt`` written by :func:`frontend.train.train` (CPU tensors), with the
    networks under ``depth`` and ``pose`` also where the file names the weights file that holds
    them (``nets_from`` then says which file it was: :func:`state_nets`).

    The file holds numpy and python random states, so it is unpickled in full: resume only
    from files your own runs wrote.

    Raises:
        CheckpointError: missing, unreadable or not a training state, or the weights file it
            names is missing or of another step.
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
    if "depth" not in state:
        state["depth"], state["pose"], nets_from = state_nets(state, path)
        state["nets_from"] = str(nets_from)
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
    """Load a checked training state into the networks (from the state, or from the weights file
    it names: :func:`state_nets`), optimiser, schedule and average, and restore the random states.

    Returns:
        ``(epoch, batch, step, best)`` to continue from.

    Raises:
        CheckpointError: other fixed options, or a state that does not fit these networks.
    """
    check_resumable(state, src, opts, seed)
    if "depth" not in state:  # a state read without load_resume_state
        state["depth"], state["pose"], nets_from = state_nets(state, src)
        state["nets_from"] = str(nets_from)
    if Path(state.get("nets_from", "")).name == NETS_FILE:
        drop_kept_nets(src.parent)  # left by a run stopped after its new state was written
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
