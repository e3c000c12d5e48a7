"""SC-Depth's self-supervised training loop: small, with its parts built elsewhere.

The caller builds the networks (:mod:`frontend.networks`), the snippet datasets
(:mod:`frontend.data`) and the options (:class:`frontend.config.TrainOptions`), and calls
:func:`train`. One step: depth of the target and of each reference, PoseNet both ways for each
reference, :func:`frontend.losses.sc_depth_loss`, Adam. After each epoch: validation (depth
metrics with median scaling where the validation set has ground-truth depth, else the
photometric loss), then checkpoints.

The parts: :mod:`~frontend.train.model` (the networks as one module, the loss of a batch),
:mod:`~frontend.train.validation`, :mod:`~frontend.train.state` (``resume.pt``, random states),
:mod:`~frontend.train.averaging` (``average.pth``), :mod:`~frontend.train.logs` (CSV and
TensorBoard), :mod:`~frontend.train.distributed` (torchrun / DDP) and
:mod:`~frontend.train.results`; this module holds only the loop.

Files written in ``out_dir`` (each atomically, temporary file then rename):

- ``last.pth`` / ``best.pth``: both networks in :func:`frontend.networks.checkpoints.save_checkpoint`'s
  format (loadable with ``load_depth_net`` / ``load_pose_net``, i.e. ``--weights FILE``), meta with
  epoch, step, resolution and validation metrics; ``best`` is the lowest validation ``abs_rel``
  (or photometric loss, or with ``select_by="odometry"`` the f2f t_err of the ``odometry``
  callable); with ``keep_epochs`` also ``epoch_NNN.pth`` after every epoch;
- ``average.pth`` (with ``average_from``): the equal-weight average of the networks at the end
  of every epoch from that epoch on (stochastic weight averaging over epoch ends), rewritten and
  validated after each of those epochs, its metrics in ``val_average.csv``;
- ``resume.pt``: everything :func:`train` needs to continue exactly: networks, optimiser,
  learning-rate schedule, epoch, batch, step, best metric and the python / numpy / torch random
  states. The data order needs no state: :class:`frontend.data.EpochSampler` derives it from the
  seed, so a resumed run's next loss equals the uninterrupted run's. At the end of an epoch the
  networks are those of ``last.pth``, so the state names that file instead of holding a copy
  (:mod:`~frontend.train.state`);
- one copy of equal files: ``best.pth`` and ``epoch_NNN.pth`` of the epoch that wrote
  ``last.pth`` are hard links to it (copies where the file system has no hard links); each is
  an ordinary file that loads on its own, and a later ``last.pth`` replaces only its own name;
- ``log.csv`` (one row per step), ``val.csv`` (one row per validation) and TensorBoard events in
  ``tb/`` (needs the ``tensorboard`` package; ``TrainOptions.tensorboard=False`` skips them).

Multi-process training (``torchrun``, DDP): call :func:`init_distributed` first; :func:`train`
then wraps the networks in ``DistributedDataParallel``, gives each process its share of every
epoch's draws, and only rank 0 validates and writes files.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from frontend.config import SELECT_BY, LossConfig, OptimOptions, TrainOptions
from frontend.data import EpochSampler
from frontend.errors import FrontendError
from frontend.losses import LossTerms
from frontend.networks.checkpoints import save_checkpoint
from frontend.train.averaging import EpochAverage
from frontend.train.distributed import (
    distributed_model,
    init_distributed,
    local_device,
    rank_and_world,
)
from frontend.train.logs import TrainLogs
from frontend.train.model import SCDepthModel, compute_loss, to_device
from frontend.train.results import TrainProgress, TrainResult, data_counts
from frontend.train.state import (
    NETS_FILE,
    RESUME_FORMAT,
    RESUME_VERSION,
    drop_kept_nets,
    fixed_options,
    keep_state_nets,
    link_or_copy,
    load_resume_state,
    restore,
    rng_state,
    save_training_state,
)
from frontend.train.validation import Validator, depth_errors, val_subset, validate

__all__ = [
    "SELECT_BY",
    "LossConfig",
    "OptimOptions",
    "SCDepthModel",
    "TrainOptions",
    "TrainProgress",
    "TrainResult",
    "compute_loss",
    "depth_errors",
    "init_distributed",
    "load_resume_state",
    "local_device",
    "train",
    "validate",
]


class _Run:
    """One call of :func:`train` once its parts are built: the step, the end of an epoch and the
    training state, sharing the position (``step``, ``best``) and the result."""

    def __init__(self, core: SCDepthModel, optimizer: torch.optim.Optimizer,
                 scheduler: torch.optim.lr_scheduler.MultiStepLR, opts: TrainOptions, out_dir: Path,
                 seed: int, meta: dict, average: EpochAverage, progress: Callable[[TrainProgress], None] | None):
        self.core, self.optimizer, self.scheduler = core, optimizer, scheduler
        self.params = list(core.parameters())
        self.opts, self.out_dir, self.seed, self.meta = opts, out_dir, seed, meta
        self.average, self.progress = average, progress
        self.rank, self.world = rank_and_world()
        self.main = self.rank == 0
        self.resume_path = out_dir / "resume.pt"
        self.step, self.best, self.total_steps = 0, math.inf, 0
        self.validation: Validator | None = None
        self.logs: TrainLogs | None = None
        self.result: TrainResult | None = None

    @property
    def lr(self) -> float:
        return self.optimizer.param_groups[0]["lr"]

    def report(self, phase: str, epoch: int, loss: float, it_per_s: float = 0.0, metrics: dict | None = None) -> None:
        if self.progress is not None and self.main:
            self.progress(TrainProgress(phase, epoch, self.opts.epochs, self.step, self.total_steps, loss,
                                        it_per_s, self.lr, metrics))

    def save_state(self, epoch: int, batch: int, nets_in_last: bool = False) -> None:
        """``resume.pt`` at ``batch`` of ``epoch`` (0-based; rank 0 only). With ``nets_in_last``
        (``last.pth`` was just written with these networks) it names that file instead of holding
        the networks."""
        if not self.main:
            return
        if nets_in_last:
            nets = {"nets_file": NETS_FILE, "nets_step": self.step}
        else:
            nets = {"depth": self.core.depth_net.state_dict(), "pose": self.core.pose_net.state_dict()}
        save_training_state({
            "format": RESUME_FORMAT, "version": RESUME_VERSION,
            "epoch": epoch, "batch": batch, "step": self.step, "best": self.best, "select_by": self.opts.select_by,
            **nets, "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "rng": rng_state(), "options": fixed_options(self.opts, self.seed), **self.average.state(),
        }, self.resume_path)
        drop_kept_nets(self.out_dir)

    def _stopped(self, epoch: int, what: str) -> FrontendError:
        last_good = str(self.resume_path) if self.resume_path.is_file() else "none written yet"
        return FrontendError(f"training stopped at epoch {epoch + 1}, step {self.step + 1}: {what}; weights not "
                             f"updated; last good checkpoint: {last_good}")

    def train_step(self, model: nn.Module, batch: dict, epoch: int) -> LossTerms:
        """One optimisation step; refuses a non-finite loss or gradient before the update."""
        terms = compute_loss(model, batch, self.opts.loss, self.opts.bf16)
        finite = torch.isfinite(terms.total.detach()).to(torch.float32)
        if self.world > 1:
            dist.all_reduce(finite, op=dist.ReduceOp.MIN)
        if finite.item() < 1:
            vals = ", ".join(f"{k}={float(torch.as_tensor(getattr(terms, k)).detach()):.4g}" for k in LossTerms._fields)
            raise self._stopped(epoch, f"the loss is not finite ({vals})")
        self.optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(self.params, math.inf)
        if not bool(torch.isfinite(gnorm)):
            raise self._stopped(epoch, f"the gradients are not finite (loss {float(terms.total.detach()):.4g})")
        self._warm_up()
        self.optimizer.step()
        self.step += 1
        return terms

    def _warm_up(self) -> None:
        """The learning rate of this step: the schedule's, scaled by ``(step + 1) / warmup_steps``
        during the first ``opts.optim.warmup_steps`` steps (Adam's first steps move every weight by
        about the learning rate whatever its gradient: too much for networks being fine-tuned)."""
        if not self.opts.optim.warmup_steps:
            return
        factor = min(1.0, (self.step + 1) / self.opts.optim.warmup_steps)
        for group, lr in zip(self.optimizer.param_groups, self.scheduler.get_last_lr()):
            group["lr"] = lr * factor

    def log_step(self, terms: LossTerms, epoch: int, dt: float) -> None:
        loss = float(terms.total.detach())
        self.result.losses.append(loss)
        row = {"epoch": epoch + 1, "step": self.step, "total": loss,
               "photo": float(terms.photo.detach()), "smooth": float(terms.smooth.detach()),
               "geometry": float(terms.geometry.detach()), "lr": self.lr, "sec_per_step": dt}
        if self.opts.loss.rotation_weight > 0:  # the column only where the term exists
            row["rotation"] = float(terms.rotation.detach())
        if self.opts.loss.teacher_weight > 0:
            row["teacher"] = float(terms.teacher.detach())
        self.logs.step(row, self.step % self.opts.log_every == 0)
        self.report("train", epoch + 1, loss, 1.0 / dt if dt > 0 else 0.0)

    def weights_meta(self, epoch: int, metrics: dict) -> dict:
        """The meta of a weights file written after ``epoch`` with these validation metrics."""
        return {**self.meta, "epoch": epoch, "step": self.step,
                "val": {k: v for k, v in metrics.items() if isinstance(v, (float, str))}}

    def validate_first(self) -> None:
        """Validate the initial networks (logged as epoch 0)."""
        metrics = self.validation(self.core)
        if self.main:
            self.logs.val(0, 0, metrics)
        self.result.val_history.append(metrics)
        self.report("val", 0, float(metrics.get("score", math.nan)), metrics=metrics)

    def end_epoch(self, epoch: int) -> None:
        """After ``epoch`` (0-based): validate, write the weights files, the average and the state."""
        opts, result, done = self.opts, self.result, epoch + 1
        metrics = self.validation(self.core)
        score = metrics.get("score", math.nan)
        # Without a validation score, best.pth follows last.pth.
        improved = math.isnan(score) or score < self.best
        if improved and not math.isnan(score):
            self.best = score
        if self.main:
            meta = self.weights_meta(done, metrics)
            nets = {"depth": self.core.depth_net, "pose": self.core.pose_net}
            keep_state_nets(self.out_dir)  # the current resume.pt may take its networks from last.pth
            result.last = save_checkpoint(self.out_dir / NETS_FILE, nets, meta)
            # the same networks and meta: one file under several names
            if improved:
                result.best = link_or_copy(result.last, self.out_dir / "best.pth")
            if opts.keep_epochs:
                link_or_copy(result.last, self.out_dir / f"epoch_{done:03d}.pth")
            self.logs.val(done, self.step, metrics)
        avg_metrics = self.average_epoch(done, metrics) if self.average.due(done) else None
        self.save_state(done, 0, nets_in_last=True)
        result.epochs_done, result.steps = done, self.step
        result.best_metric = (metrics.get("score_name", "score"), self.best)
        result.val_history.append(metrics)
        self.report("val", done, float(score), metrics=metrics)
        if avg_metrics is not None:
            self.report("average", done, float(avg_metrics.get("score", math.nan)), metrics=avg_metrics)

    def average_epoch(self, done: int, metrics: dict) -> dict:
        """Average in the networks after epoch ``done``, validate and write ``average.pth``."""
        average = self.average
        average.add(self.core, done)
        # an average of one epoch is that epoch's networks, validated just before
        avg_metrics = dict(metrics) if len(average.epochs) == 1 else self.validation(average.model.module)
        if self.main:
            meta = {**self.weights_meta(done, avg_metrics), "averaged_epochs": list(average.epochs)}
            nets = average.model.module
            self.result.average = save_checkpoint(self.out_dir / "average.pth",
                                                  {"depth": nets.depth_net, "pose": nets.pose_net}, meta)
            self.logs.val(done, self.step, avg_metrics, average=True)
        self.result.average_epochs = list(average.epochs)
        self.result.average_history.append(avg_metrics)
        return avg_metrics


def _out_of_time(opts: TrainOptions, seconds: float, world: int, device: torch.device) -> bool:
    """Whether ``opts.max_minutes`` has passed (every process stops at the same step)."""
    if not opts.max_minutes:
        return False
    late = torch.tensor(float(seconds >= 60.0 * opts.max_minutes), device=device)
    if world > 1:
        dist.all_reduce(late, op=dist.ReduceOp.MAX)
    return bool(late.item())


def _existing_files(result: TrainResult, out_dir: Path, average: EpochAverage) -> None:
    """The weights files an earlier run of a resumed one left in ``out_dir``."""
    if (out_dir / "last.pth").is_file():
        result.last = out_dir / "last.pth"
    if average.model is not None and (out_dir / "average.pth").is_file():
        result.average, result.average_epochs = out_dir / "average.pth", list(average.epochs)
    if (out_dir / "best.pth").is_file():
        result.best = out_dir / "best.pth"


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
    *,
    seed: int = 0,
    meta: dict | None = None,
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
        seed: seed of the data order and of the data loader (a resumed run must keep it).
        meta: extra plain values stored in the weights files (e.g. ``width``, ``height``).

    Returns:
        :class:`TrainResult`.

    Raises:
        FrontendError: non-finite loss or gradients (training stops before the update; the
            files of the last checkpoint are left intact), bad options, missing tensorboard.
        CheckpointError: the resume state is unreadable or was written with other fixed options.
    """
    opts = opts or TrainOptions()
    device, out_dir = _checked_target(opts, odometry, device, out_dir)
    run = _new_run(depth_net, pose_net, opts, device, out_dir, seed, meta, progress)
    start_epoch, start_batch = _resume(run, resume) if resume else (0, 0)
    model = distributed_model(run.core, device, run.world)
    sampler, loader, val_loader = _loaders(run, train_set, val_set)
    _start(run, sampler, val_loader, (train_set, val_set), device, odometry, bool(resume), start_epoch)
    model.train()
    t_start = time.perf_counter()
    try:
        for epoch in range(start_epoch, opts.epochs):
            first = start_batch if epoch == start_epoch else 0
            out_of_time = _train_epoch(run, model, loader, sampler, epoch, first, t_start, device)
            run.scheduler.step()
            run.end_epoch(epoch)
            if run.world > 1:
                dist.barrier()
            if out_of_time:
                break
    finally:
        run.logs.close()
    run.result.steps = run.step
    return run.result


def _checked_target(
    opts: TrainOptions, odometry: Callable | None, device: str | torch.device, out_dir: str | os.PathLike,
) -> tuple[torch.device, Path]:
    """``(device, out_dir)`` of :func:`train` as a torch device and a path, once checked.

    Raises:
        FrontendError: ``select_by="odometry"`` without an odometry callable, or no such folder.
    """
    if opts.select_by == "odometry" and odometry is None:
        raise FrontendError("TrainOptions.select_by: 'odometry' needs an odometry callable (validation sequences "
                            "with ground-truth poses)")
    device = torch.device(device)
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise FrontendError(f"{out_dir}: output folder does not exist")
    return device, out_dir


def _new_run(depth_net: nn.Module, pose_net: nn.Module, opts: TrainOptions, device: torch.device, out_dir: Path,
             seed: int, meta: dict | None, progress: Callable[[TrainProgress], None] | None) -> _Run:
    """The networks as one module on ``device``, Adam and its step schedule, as a fresh :class:`_Run`."""
    core = SCDepthModel(depth_net, pose_net, opts.loss.num_scales, opts.channels_last, opts.optim.freeze_bn).to(device)
    if opts.channels_last:
        core = core.to(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(core.parameters(), lr=opts.optim.lr, betas=tuple(opts.optim.betas),
                                 weight_decay=opts.optim.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, list(opts.lr_milestones), opts.lr_gamma)
    return _Run(core, optimizer, scheduler, opts, out_dir, seed, dict(meta or {}), EpochAverage(opts.average_from),
                progress)


def _resume(run: _Run, resume: bool | str | os.PathLike) -> tuple[int, int]:
    """Restore ``run`` from ``resume`` (True: ``out_dir/resume.pt``, else its path); returns the
    ``(epoch, batch)`` to continue from. Raises CheckpointError for an unusable state."""
    src = run.resume_path if resume is True else Path(resume)
    start_epoch, start_batch, run.step, run.best = restore(
        load_resume_state(src), src, run.core, run.optimizer, run.scheduler, run.average, run.opts, run.seed)
    return start_epoch, start_batch


def _loaders(run: _Run, train_set: Dataset, val_set: Dataset | None) -> tuple[EpochSampler, DataLoader, DataLoader | None]:
    """``(sampler, train loader, validation loader)``: the seeded epoch order of this process's
    share, and the validation subset on rank 0 only (None without validation snippets)."""
    opts, seed = run.opts, run.seed
    sampler = EpochSampler(len(train_set), opts.optim.batch_size, opts.epoch_size, seed, run.rank, run.world)
    loader_gen = torch.Generator().manual_seed(seed)  # keeps DataLoader off the global RNG
    loader = DataLoader(train_set, batch_size=opts.optim.batch_size, sampler=sampler, num_workers=opts.workers,
                        drop_last=True, generator=loader_gen, persistent_workers=False)
    val_loader = None
    if val_set is not None and len(val_set) > 0 and run.main:
        val_loader = DataLoader(val_subset(val_set, opts.optim.val_samples), batch_size=opts.optim.batch_size,
                                shuffle=False, num_workers=opts.workers)
    return sampler, loader, val_loader


def _start(run: _Run, sampler: EpochSampler, val_loader: DataLoader | None, sets: tuple, device: torch.device,
           odometry: Callable | None, resumed: bool, start_epoch: int) -> None:
    """Give ``run`` its validator, step count, logs and result (with the files an earlier run
    left; ``sets`` is ``(train_set, val_set)`` for its data counts), and validate the initial
    networks where ``opts.validate_first`` asks for it."""
    opts = run.opts
    run.validation = Validator(val_loader, opts, device, odometry)
    run.total_steps = opts.epochs * sampler.batches
    run.logs = TrainLogs(run.out_dir, run.main, opts.tensorboard, run.step if resumed else None)
    run.result = TrainResult(out_dir=run.out_dir, epochs_done=start_epoch, steps=run.step, last=None, best=None,
                             best_metric=("score", run.best), data=data_counts(*sets))
    _existing_files(run.result, run.out_dir, run.average)
    if opts.validate_first and not resumed and run.validation.active and run.step == 0:
        run.validate_first()


def _train_epoch(run: _Run, model: nn.Module, loader: DataLoader, sampler: EpochSampler, epoch: int, first: int,
                 t_start: float, device: torch.device) -> bool:
    """The steps of ``epoch`` from batch ``first`` on, logging each and writing ``resume.pt``
    every ``opts.checkpoint_every`` batches; returns whether ``opts.max_minutes`` cut it short."""
    opts = run.opts
    sampler.set_epoch(epoch)
    sampler.set_start(first)
    t_last = time.perf_counter()
    for b, batch in enumerate(loader, start=first):
        terms = run.train_step(model, to_device(batch, device), epoch)
        now = time.perf_counter()
        dt, t_last = now - t_last, now
        run.log_step(terms, epoch, dt)
        if opts.checkpoint_every and (b + 1) % opts.checkpoint_every == 0 and b + 1 < sampler.batches:
            run.save_state(epoch, b + 1)
        if _out_of_time(opts, now - t_start, run.world, device):
            return True
    return False
