"""SC-Depth's self-supervised training loop: small, with its parts built elsewhere.

The caller builds the networks (:mod:`frontend.networks`), the snippet datasets
(:mod:`frontend.data`) and the options, and calls :func:`train`. One step: depth of the target
and of each reference, PoseNet both ways for each reference, :func:`frontend.losses.sc_depth_loss`,
Adam. After each epoch: validation (depth metrics with median scaling where the validation set
has ground-truth depth, else the photometric loss), then checkpoints.

Files written in ``out_dir`` (each atomically, temporary file then rename):

- ``last.pth`` / ``best.pth``: both networks in :func:`frontend.networks.checkpoints.save_checkpoint`'s
  format (loadable with ``load_depth_net`` / ``load_pose_net``, i.e. ``--weights FILE``), meta with
  epoch, step, resolution and validation metrics; ``best`` is the lowest validation ``abs_rel``
  (or photometric loss, or with ``select_by="odometry"`` the f2f t_err of the ``odometry``
  callable); with ``keep_epochs`` also ``epoch_NNN.pth`` after every epoch. With
  ``ema_decay`` these files (and validation) hold the moving average of the weights;
- ``average.pth`` (with ``average_from``): the equal-weight average of the networks at the end
  of every epoch from that epoch on (stochastic weight averaging over epoch ends), rewritten and
  validated after each of those epochs, its metrics in ``val_average.csv``;
- ``resume.pt``: everything :func:`train` needs to continue exactly: networks, optimiser,
  learning-rate schedule, epoch, batch, step, best metric and the python / numpy / torch random
  states. The data order needs no state: :class:`frontend.data.EpochSampler` derives it from the
  seed, so a resumed run's next loss equals the uninterrupted run's;
- ``log.csv`` (one row per step), ``val.csv`` (one row per validation) and TensorBoard events in
  ``tb/`` (needs the ``tensorboard`` package; ``TrainOptions.tensorboard=False`` skips them).

Multi-process training (``torchrun``, DDP): call :func:`init_distributed` first; :func:`train`
then wraps the networks in ``DistributedDataParallel``, gives each process its share of every
epoch's draws, and only rank 0 validates and writes files.
"""

from __future__ import annotations

import collections
import contextlib
import csv
import math
import os
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.optim import swa_utils
from torch.utils.data import DataLoader, Dataset, Subset

from common.io import atomic_path
from frontend.config import SELECT_BY, LossConfig, TrainOptions  # noqa: F401 - re-exported
from frontend.data import EpochSampler
from frontend.errors import CheckpointError, FrontendError
from frontend.geometry import pose_vec2mat
from frontend.losses import LossConfig, LossTerms, rotation_prior_loss, sc_depth_loss, with_prior_rotations
from frontend.networks.checkpoints import save_checkpoint

RESUME_FORMAT = "scslam-train-state"
RESUME_VERSION = 1
LOG_FIELDS = ["epoch", "step", "total", "photo", "smooth", "geometry", "lr", "sec_per_step"]
DEPTH_METRICS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
#: Options that must not change when a run is resumed (they define the data order and the loss).
RESUME_FIXED = ("batch_size", "epoch_size", "seed", "loss")





class TrainProgress(NamedTuple):
    """What the progress callback receives after every step (``phase="train"``), every
    validation (``phase="val"``, ``metrics`` set) and every validation of ``average.pth``
    (``phase="average"``)."""

    phase: str
    epoch: int
    epochs: int
    step: int
    total_steps: int
    loss: float
    it_per_s: float
    lr: float
    metrics: dict | None = None


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        out_dir: the run folder.
        epochs_done: epochs completed (including those of earlier runs when resumed).
        steps: optimisation steps done in total.
        last: path of ``last.pth`` (None when no epoch finished).
        best: path of ``best.pth`` (None when no epoch finished).
        best_metric: name and value of the best validation metric.
        average: path of ``average.pth`` (None without ``average_from`` or before that epoch).
        average_epochs: the epochs averaged into it.
        losses: total loss of every step run by this call, in order.
        val_history: validation metrics of every epoch run by this call (preceded by the initial
            networks' with ``validate_first``).
        average_history: validation metrics of ``average.pth`` after every epoch of this call
            that changed it.
    """

    out_dir: Path
    epochs_done: int
    steps: int
    last: Path | None
    best: Path | None
    best_metric: tuple[str, float]
    average: Path | None = None
    average_epochs: list = field(default_factory=list)
    losses: list = field(default_factory=list)
    val_history: list = field(default_factory=list)
    average_history: list = field(default_factory=list)


class SCDepthModel(nn.Module):
    """Depth and pose networks run as one module (so DDP sees a single forward).

    ``forward(tgt, refs)`` returns, for ``tgt: (B, 3, H, W)`` and ``refs: (B, R, 3, H, W)``:
    ``(tgt_depths, ref_depths, poses, poses_inv)`` with ``tgt_depths`` a list of ``(B, 1, h, w)``
    depths per scale (finest first), ``ref_depths`` one such list per reference, and ``poses`` /
    ``poses_inv`` lists of ``(B, 4, 4)`` ``T_ref_tgt`` / ``T_tgt_ref`` from PoseNet run both ways.
    Depths and poses are float32 even under autocast.
    """

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, num_scales: int = 1,
                 channels_last: bool = False):
        super().__init__()
        self.depth_net, self.pose_net, self.num_scales = depth_net, pose_net, num_scales
        self.channels_last = channels_last

    def depths(self, x: torch.Tensor) -> list[torch.Tensor]:
        disps = self.depth_net.disparities(x)[: self.num_scales]
        return [1.0 / d.float() for d in disps]

    def forward(self, tgt: torch.Tensor, refs: torch.Tensor):
        ref_list = list(refs.unbind(1))
        if self.channels_last:
            tgt = tgt.contiguous(memory_format=torch.channels_last)
            ref_list = [r.contiguous(memory_format=torch.channels_last) for r in ref_list]
        tgt_depths = self.depths(tgt)
        ref_depths = [self.depths(r) for r in ref_list]
        poses = [pose_vec2mat(self.pose_net(tgt, r).float()) for r in ref_list]
        poses_inv = [pose_vec2mat(self.pose_net(r, tgt).float()) for r in ref_list]
        return tgt_depths, ref_depths, poses, poses_inv


def _autocast(device: torch.device, enabled: bool):
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def compute_loss(model: nn.Module, batch: dict, cfg: LossConfig, bf16: bool = False) -> LossTerms:
    """Forward ``model`` (an :class:`SCDepthModel`, maybe DDP-wrapped) on a batch and return the
    loss terms. The batch (``tgt (B, 3, H, W)``, ``refs (B, R, 3, H, W)``, ``K (B, 3, 3)``) must
    already be on the model's device."""
    tgt, refs, K = batch["tgt"], batch["refs"], batch["K"]
    with _autocast(tgt.device, bf16):
        tgt_depths, ref_depths, poses, poses_inv = model(tgt, refs)
    tgt32, refs32 = tgt.float(), [r.float() for r in refs.unbind(1)]
    with _autocast(tgt.device, False):
        if cfg.rotation_weight <= 0:
            return sc_depth_loss(tgt32, refs32, K.float(), tgt_depths, ref_depths, poses, poses_inv, cfg)
        if "rot_prior" not in batch:
            raise FrontendError("loss.rotation_weight > 0 needs batches with rotation priors "
                                "(SnippetDataset(rotation_prior=...))")
        prior = (batch["rot_prior"], batch["rot_valid"])
        warp_poses, warp_poses_inv = with_prior_rotations(poses, poses_inv, *prior) if cfg.rotation_in_warp \
            else (poses, poses_inv)
        terms = sc_depth_loss(tgt32, refs32, K.float(), tgt_depths, ref_depths, warp_poses, warp_poses_inv, cfg)
        rot = rotation_prior_loss(poses, poses_inv, *prior)
        return terms._replace(total=terms.total + cfg.rotation_weight * rot, rotation=rot)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def depth_errors(gt: torch.Tensor, pred: torch.Tensor, min_depth: float = 1e-3,
                 max_depth: float = 80.0) -> dict[str, float]:
    """Eigen depth metrics of one image after median scaling.

    Args:
        gt: ``(H, W)`` ground-truth depth (0 = invalid).
        pred: ``(H, W)`` predicted depth (any scale).

    Returns:
        ``{abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3}``; empty when no pixel is valid.
    """
    valid = (gt > min_depth) & (gt < max_depth)
    if not bool(valid.any()):
        return {}
    g = gt[valid].double()
    p = pred[valid].double()
    p = (p * torch.median(g) / torch.median(p)).clamp(min_depth, max_depth)
    thresh = torch.maximum(g / p, p / g)
    return {
        "abs_rel": float(((g - p).abs() / g).mean()),
        "sq_rel": float(((g - p) ** 2 / g).mean()),
        "rmse": float(torch.sqrt(((g - p) ** 2).mean())),
        "rmse_log": float(torch.sqrt(((g.log() - p.log()) ** 2).mean())),
        "a1": float((thresh < 1.25).double().mean()),
        "a2": float((thresh < 1.25**2).double().mean()),
        "a3": float((thresh < 1.25**3).double().mean()),
    }


@torch.no_grad()
def validate(model: SCDepthModel, loader: DataLoader, opts: TrainOptions, device: torch.device) -> dict:
    """Validation metrics over ``loader``: depth metrics (mean over images, median scaling) when
    batches carry ``depth``, else the photometric, geometry and smoothness losses (mean over
    batches, auto-mask off as in the release). The decisive value is under ``"score"``."""
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    with_depth = None
    try:
        for batch in loader:
            batch = _to(batch, device)
            with_depth = "depth" in batch
            if with_depth:
                tgt = batch["tgt"]
                if opts.channels_last:
                    tgt = tgt.contiguous(memory_format=torch.channels_last)
                with _autocast(device, opts.bf16):
                    pred = model.depth_net.depth(tgt).float()
                gt = batch["depth"]
                if pred.shape[-2:] != gt.shape[-2:]:
                    pred = nn.functional.interpolate(pred, gt.shape[-2:], mode="bilinear", align_corners=False)
                for g, p in zip(gt[:, 0], pred[:, 0]):
                    errs = depth_errors(g, p, opts.min_depth, opts.max_depth)
                    if errs:
                        for k, v in errs.items():
                            sums[k] = sums.get(k, 0.0) + v
                        count += 1
            else:
                # the paper's objective only: validation snippets carry no rotation priors
                cfg = LossConfig(**{**asdict(opts.loss), "with_auto_mask": False, "num_scales": 1,
                                    "rotation_weight": 0.0, "rotation_in_warp": False})
                terms = compute_loss(model, batch, cfg, opts.bf16)
                for k in ("photo", "geometry", "smooth", "total"):
                    sums[k] = sums.get(k, 0.0) + float(getattr(terms, k))
                count += 1
    finally:
        model.train(was_training)
    if count == 0:
        return {"score": float("nan")}
    out = {k: v / count for k, v in sums.items()}
    out["score"] = out["abs_rel"] if with_depth else out["photo"]
    out["score_name"] = "abs_rel" if with_depth else "photo"
    return out


# --------------------------------------------------------------------------------------------
# Distributed helpers
# --------------------------------------------------------------------------------------------


def init_distributed(device: str | torch.device = "cpu") -> tuple[int, int]:
    """Join the process group ``torchrun`` describes (env ``RANK``, ``WORLD_SIZE``,
    ``MASTER_ADDR``...) when ``WORLD_SIZE > 1``; NCCL for CUDA devices, else gloo.

    Returns:
        ``(rank, world_size)``; ``(0, 1)`` outside torchrun.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size()


def local_device(device: str | torch.device) -> torch.device:
    """``device`` with the CUDA index of this process's ``LOCAL_RANK`` under torchrun."""
    device = torch.device(device)
    if device.type == "cuda" and device.index is None and "LOCAL_RANK" in os.environ:
        return torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    return device


def _dist() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


# --------------------------------------------------------------------------------------------
# Checkpoints and logs
# --------------------------------------------------------------------------------------------


def _rng_state() -> dict:
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _atomic_torch_save(obj: Any, path: Path) -> None:
    try:
        with atomic_path(path) as tmp:
            torch.save(obj, tmp)
    except OSError as exc:  # the previous file, if any, is still whole
        raise CheckpointError(f"{path}: cannot write the training state ({exc.strerror or exc})") from None


def _fixed_options(opts: TrainOptions) -> dict:
    d = asdict(opts)
    return {k: d[k] for k in RESUME_FIXED}


def load_resume_state(path: str | os.PathLike) -> dict:
    """Read a ``resume.pt`` written by :func:`train` (CPU tensors).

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


class _Logs:
    """CSV logs and TensorBoard of rank 0 (a no-op object on other ranks)."""

    def __init__(self, out_dir: Path, enabled: bool, tensorboard: bool, resume_step: int | None):
        self.enabled = enabled
        self.tb = None
        if not enabled:
            return
        self.train_csv = out_dir / "log.csv"
        self.val_csv = out_dir / "val.csv"
        self.avg_csv = out_dir / "val_average.csv"
        if resume_step is not None:  # drop rows of steps after the checkpoint
            for p in (self.train_csv, self.val_csv, self.avg_csv):
                self._truncate(p, resume_step)
        else:
            for p in (self.train_csv, self.val_csv, self.avg_csv):
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise FrontendError(
                    "TensorBoard logging needs the 'tensorboard' package (pip install tensorboard), "
                    "or turn it off (train.tensorboard: false)"
                ) from None
            self.tb = SummaryWriter(str(out_dir / "tb"), purge_step=resume_step)

    @staticmethod
    def _truncate(path: Path, step: int) -> None:
        if not path.is_file():
            return
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            rows, fields = list(reader), reader.fieldnames
        if not fields or "step" not in fields:  # not even a whole header: start the log afresh
            path.unlink()
            return
        # A killed process may have left a last row cut short: keep only whole rows up to the step.
        kept = [r for r in rows if None not in r and None not in r.values() and r["step"].isdigit()
                and int(r["step"]) <= step]
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(fields))
            w.writeheader()
            w.writerows(kept)

    @staticmethod
    def _append(path: Path, row: dict) -> None:
        new = not path.is_file()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)

    def step(self, row: dict, log_tb: bool) -> None:
        if not self.enabled:
            return
        self._append(self.train_csv, row)
        if self.tb is not None and log_tb:
            for k in ("total", "photo", "smooth", "geometry", "rotation"):
                if k in row:
                    self.tb.add_scalar(f"train/{k}", row[k], row["step"])
            self.tb.add_scalar("train/lr", row["lr"], row["step"])
            self.tb.add_scalar("train/sec_per_step", row["sec_per_step"], row["step"])

    def val(self, epoch: int, step: int, metrics: dict, average: bool = False) -> None:
        if not self.enabled:
            return
        values = {k: v for k, v in metrics.items() if isinstance(v, float)}
        self._append(self.avg_csv if average else self.val_csv, {"epoch": epoch, "step": step, **values})
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{'val_average' if average else 'val'}/{k}", v, step)
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


# --------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------


def _val_subset(val_set: Dataset, n: int) -> Dataset:
    if n <= 0 or n >= len(val_set):
        return val_set
    idx = np.linspace(0, len(val_set) - 1, n).round().astype(int)
    return Subset(val_set, sorted(set(idx.tolist())))


def train(
    depth_net: nn.Module,
    pose_net: nn.Module,
    train_set: Dataset,
    val_set: Dataset | None,
    out_dir: str | os.PathLike,
    opts: TrainOptions | None = None,
    device: str | torch.device = "cpu",
    resume: bool | str | os.PathLike = False,
    progress: Callable[[TrainProgress], None] | None = None,
    odometry: Callable[[nn.Module], dict] | None = None,
) -> TrainResult:
    """Train SC-Depth's depth and pose networks (in place) and write checkpoints and logs.

    Args:
        depth_net: a depth network of :mod:`frontend.networks` (``disparities(x)``).
        pose_net: a pose network (``pose_net(tgt, ref) -> (B, 6)``).
        train_set: a :class:`frontend.data.SnippetDataset` (accepting sampler keys).
        val_set: snippets for validation (with ``depth`` for depth metrics), or None.
        out_dir: existing folder for checkpoints and logs.
        opts: hyper-parameters (default :class:`TrainOptions`).
        device: where to train (the caller resolves ``auto``).
        resume: False, True (``out_dir/resume.pt``) or a path of a ``resume.pt``.
        progress: called with a :class:`TrainProgress` after every step and validation.
        odometry: called with the pose network at every validation; the metrics it returns
            (``odometry_t_err``: the mean f2f t_err, and any others) join the validation
            metrics, and with ``opts.select_by == "odometry"`` ``odometry_t_err`` is the score
            ``best.pth`` follows (lower is better). The callable must leave the network's mode
            and weights as they were.

    Returns:
        :class:`TrainResult`.

    Raises:
        FrontendError: non-finite loss or gradients (training stops before the update; the
            files of the last checkpoint are left intact), bad options, missing tensorboard.
        CheckpointError: the resume state is unreadable or was written with other fixed options.
    """
    opts = opts or TrainOptions()
    if opts.select_by == "odometry" and odometry is None:
        raise FrontendError("TrainOptions.select_by: 'odometry' needs an odometry callable (validation sequences "
                            "with ground-truth poses)")
    device = torch.device(device)
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise FrontendError(f"{out_dir}: output folder does not exist")
    rank, world = _dist()
    main = rank == 0

    core = SCDepthModel(depth_net, pose_net, opts.loss.num_scales, opts.channels_last).to(device)
    if opts.channels_last:
        core = core.to(memory_format=torch.channels_last)
    params = list(core.parameters())
    optimizer = torch.optim.Adam(params, lr=opts.lr, betas=tuple(opts.betas), weight_decay=opts.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, list(opts.lr_milestones), opts.lr_gamma)

    def new_average() -> swa_utils.AveragedModel:
        """A moving average (a deep copy of the networks) that starts at their present weights."""
        avg = swa_utils.AveragedModel(core, multi_avg_fn=swa_utils.get_ema_multi_avg_fn(opts.ema_decay),
                                      use_buffers=True)
        avg.update_parameters(core)
        return avg

    # The moving average, when kept, is what gets validated and saved.
    ema = new_average() if opts.ema_decay > 0 else None
    # The equal-weight average of the epoch ends (average_from), created at the first such epoch.
    swa: swa_utils.AveragedModel | None = None
    average_epochs: list[int] = []
    start_epoch, start_batch, step = 0, 0, 0
    best = math.inf
    resume_path = out_dir / "resume.pt"
    if resume:
        src = resume_path if resume is True else Path(resume)
        state = load_resume_state(src)
        fixed = _fixed_options(opts)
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
        try:
            core.depth_net.load_state_dict(state["depth"])
            core.pose_net.load_state_dict(state["pose"])
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            if ema is not None:
                if "ema" in state:
                    ema.load_state_dict(state["ema"])
                else:  # the earlier run kept no average: it starts at the resumed weights
                    ema = new_average()
            if opts.average_from and "average" in state:
                if state["average_epochs"] and state["average_epochs"][0] != opts.average_from:
                    raise CheckpointError(
                        f"{src}: average.pth of this run averages epochs from {state['average_epochs'][0]}, "
                        f"not from {opts.average_from} (train.average_from); resume with the same value"
                    )
                swa = swa_utils.AveragedModel(ema.module if ema is not None else core, use_buffers=True)
                swa.load_state_dict(state["average"])
                average_epochs = list(state["average_epochs"])
            elif opts.average_from and state["epoch"] >= opts.average_from:
                raise CheckpointError(
                    f"{src}: this run kept no average of its epochs (train.average_from was off) and is past "
                    f"epoch {opts.average_from}; average its epoch files instead (scslam weights average)"
                )
            # The schedule of this run applies from here on (the saved one may differ).
            scheduler.milestones = collections.Counter(opts.lr_milestones)
            scheduler.gamma = opts.lr_gamma
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{src}: does not match these networks ({str(exc).splitlines()[0]})") from None
        start_epoch, start_batch, step, best = state["epoch"], state["batch"], state["step"], state["best"]
        _set_rng_state(state["rng"])

    model: nn.Module = core
    if world > 1:
        ids = [device.index] if device.type == "cuda" and device.index is not None else None
        # Heads of unused scales get no gradient, hence find_unused_parameters.
        model = nn.parallel.DistributedDataParallel(core, device_ids=ids, find_unused_parameters=True)

    sampler = EpochSampler(len(train_set), opts.batch_size, opts.epoch_size, opts.seed, rank, world)
    loader_gen = torch.Generator().manual_seed(opts.seed)  # keeps DataLoader off the global RNG
    loader = DataLoader(train_set, batch_size=opts.batch_size, sampler=sampler, num_workers=opts.workers,
                        drop_last=True, generator=loader_gen, persistent_workers=False)
    val_loader = None
    if val_set is not None and len(val_set) > 0 and main:
        val_loader = DataLoader(_val_subset(val_set, opts.val_samples), batch_size=opts.batch_size,
                                shuffle=False, num_workers=opts.workers)

    total_steps = opts.epochs * sampler.batches
    logs = _Logs(out_dir, main, opts.tensorboard, step if resume else None)
    result = TrainResult(out_dir=out_dir, epochs_done=start_epoch, steps=step, last=None, best=None,
                         best_metric=("score", best))
    last_path, best_path = out_dir / "last.pth", out_dir / "best.pth"
    if last_path.is_file():
        result.last = last_path
    if swa is not None and (out_dir / "average.pth").is_file():
        result.average, result.average_epochs = out_dir / "average.pth", list(average_epochs)
    if best_path.is_file():
        result.best = best_path

    def save_state(epoch: int, batch: int) -> None:
        if not main:
            return
        _atomic_torch_save({
            "format": RESUME_FORMAT, "version": RESUME_VERSION,
            "epoch": epoch, "batch": batch, "step": step, "best": best, "select_by": opts.select_by,
            "depth": core.depth_net.state_dict(), "pose": core.pose_net.state_dict(),
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
            "rng": _rng_state(), "options": _fixed_options(opts),
            **({"ema": ema.state_dict()} if ema is not None else {}),
            **({"average": swa.state_dict(), "average_epochs": average_epochs} if swa is not None else {}),
        }, resume_path)

    def last_good() -> str:
        return str(resume_path) if resume_path.is_file() else "none written yet"

    def evaluated() -> SCDepthModel:
        """The networks that are validated and saved: the moving average when there is one."""
        return ema.module if ema is not None else core

    def weights_meta(epoch: int, metrics: dict) -> dict:
        """The meta of a weights file written after ``epoch`` with these validation metrics."""
        return {**opts.meta, "epoch": epoch, "step": step,
                "val": {k: v for k, v in metrics.items() if isinstance(v, (float, str))}}

    def validation(net: SCDepthModel) -> dict:
        metrics = validate(net, val_loader, opts, device) if val_loader is not None else {}
        if odometry is not None:
            metrics.update(odometry(net.pose_net))
            if opts.select_by == "odometry":
                metrics["score"] = float(metrics.get("odometry_t_err", math.nan))
                metrics["score_name"] = "odometry_t_err"
        return metrics

    if opts.validate_first and not resume and (val_loader is not None or odometry is not None) and step == 0:
        metrics = validation(evaluated())
        if main:
            logs.val(0, 0, metrics)
        result.val_history.append(metrics)
        if progress is not None and main:
            progress(TrainProgress("val", 0, opts.epochs, 0, total_steps, float(metrics.get("score", math.nan)),
                                   0.0, optimizer.param_groups[0]["lr"], metrics))

    model.train()
    try:
        for epoch in range(start_epoch, opts.epochs):
            sampler.set_epoch(epoch)
            first = start_batch if epoch == start_epoch else 0
            sampler.set_start(first)
            t_last = time.perf_counter()
            for b, batch in enumerate(loader, start=first):
                batch = _to(batch, device)
                terms = compute_loss(model, batch, opts.loss, opts.bf16)
                finite = torch.isfinite(terms.total.detach()).to(torch.float32)
                if world > 1:
                    dist.all_reduce(finite, op=dist.ReduceOp.MIN)
                if finite.item() < 1:
                    vals = ", ".join(f"{k}={float(torch.as_tensor(getattr(terms, k)).detach()):.4g}" for k in LossTerms._fields)
                    raise FrontendError(
                        f"training stopped at epoch {epoch + 1}, step {step + 1}: the loss is not finite "
                        f"({vals}); weights not updated; last good checkpoint: {last_good()}"
                    )
                optimizer.zero_grad(set_to_none=True)
                terms.total.backward()
                gnorm = torch.nn.utils.clip_grad_norm_(params, math.inf)
                if not bool(torch.isfinite(gnorm)):
                    raise FrontendError(
                        f"training stopped at epoch {epoch + 1}, step {step + 1}: the gradients are not "
                        f"finite (loss {float(terms.total.detach()):.4g}); weights not updated; last good "
                        f"checkpoint: {last_good()}"
                    )
                optimizer.step()
                if ema is not None:
                    ema.update_parameters(core)
                step += 1
                now = time.perf_counter()
                dt, t_last = now - t_last, now
                loss_val = float(terms.total.detach())
                result.losses.append(loss_val)
                lr = optimizer.param_groups[0]["lr"]
                row = {"epoch": epoch + 1, "step": step, "total": loss_val,
                       "photo": float(terms.photo.detach()), "smooth": float(terms.smooth.detach()),
                       "geometry": float(terms.geometry.detach()), "lr": lr, "sec_per_step": dt}
                if opts.loss.rotation_weight > 0:  # the column only where the term exists
                    row["rotation"] = float(terms.rotation.detach())
                logs.step(row, step % opts.log_every == 0)
                if progress is not None and main:
                    progress(TrainProgress("train", epoch + 1, opts.epochs, step, total_steps, loss_val,
                                           1.0 / dt if dt > 0 else 0.0, lr))
                if opts.checkpoint_every and (b + 1) % opts.checkpoint_every == 0 and b + 1 < sampler.batches:
                    save_state(epoch, b + 1)
            scheduler.step()

            metrics = validation(evaluated())
            score = metrics.get("score", math.nan)
            # Without a validation score, best.pth follows last.pth.
            improved = math.isnan(score) or score < best
            if improved and not math.isnan(score):
                best = score
            if main:
                meta = weights_meta(epoch + 1, metrics)
                if ema is not None:
                    meta["ema_decay"] = opts.ema_decay
                net = evaluated()
                nets = {"depth": net.depth_net, "pose": net.pose_net}
                save_checkpoint(last_path, nets, meta)
                result.last = last_path
                if improved:
                    save_checkpoint(best_path, nets, meta)
                    result.best = best_path
                if opts.keep_epochs:
                    save_checkpoint(out_dir / f"epoch_{epoch + 1:03d}.pth", nets, meta)
                logs.val(epoch + 1, step, metrics)
            if opts.average_from and epoch + 1 >= opts.average_from:
                if swa is None:
                    swa = swa_utils.AveragedModel(evaluated(), use_buffers=True)
                swa.update_parameters(evaluated())
                average_epochs.append(epoch + 1)
                # an average of one epoch is that epoch's networks, validated just above
                avg_metrics = dict(metrics) if len(average_epochs) == 1 else validation(swa.module)
                if main:
                    meta = {**weights_meta(epoch + 1, avg_metrics), "averaged_epochs": list(average_epochs)}
                    average_path = out_dir / "average.pth"
                    save_checkpoint(average_path, {"depth": swa.module.depth_net, "pose": swa.module.pose_net}, meta)
                    result.average = average_path
                    logs.val(epoch + 1, step, avg_metrics, average=True)
                result.average_epochs = list(average_epochs)
                result.average_history.append(avg_metrics)
            save_state(epoch + 1, 0)
            result.epochs_done, result.steps = epoch + 1, step
            result.best_metric = (metrics.get("score_name", "score"), best)
            result.val_history.append(metrics)
            if progress is not None and main:
                progress(TrainProgress("val", epoch + 1, opts.epochs, step, total_steps,
                                       float(score), 0.0, optimizer.param_groups[0]["lr"], metrics))
                if average_epochs and average_epochs[-1] == epoch + 1:
                    avg = result.average_history[-1]
                    progress(TrainProgress("average", epoch + 1, opts.epochs, step, total_steps,
                                           float(avg.get("score", math.nan)), 0.0,
                                           optimizer.param_groups[0]["lr"], avg))
            if world > 1:
                dist.barrier()
    finally:
        logs.close()
    result.steps = step
    return result
