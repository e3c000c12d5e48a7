"""``scslam train``: the config's networks, options and validation around
:func:`frontend.train.train`, with checkpoints and logs in ``output.dir/train.name``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from scslam.errors import ConfigError, OutputError
from scslam.training.sources import (
    build_datasets,
    frame_sources,
    render_synthetic,
    split_frame_range,
)


def chain_relative(rel: np.ndarray) -> np.ndarray:
    """``(N-1, 4, 4)`` ``T_{t+1}_t`` -> ``(N, 4, 4)`` ``T_world_t`` (world = the first frame)."""
    out = np.empty((len(rel) + 1, 4, 4))
    out[0] = np.eye(4)
    for i, r in enumerate(rel):
        out[i + 1] = out[i] @ np.linalg.inv(r)
    return out


def odometry_validator(cfg: Any, chunk: int = 256) -> Callable[[Any], dict] | None:
    """The ``odometry`` callable of :func:`frontend.train.train` for ``train.val_odometry``, or
    None when that list is empty.

    At every validation it chains the pose network frame to frame over each listed validation
    sequence (fp32, at the training size, as the paper's VO) and scores it against the sequence's
    ground-truth poses after 7-DoF alignment: ``odometry_t_err_NAME`` / ``r_err`` / ``ate`` per
    sequence and ``odometry_t_err``, their mean t_err (KITTI segments of 100-800 m; a sequence too
    short for them gives NaN and is left out of the mean). Frames are read ``chunk`` at a time.
    """
    from frontend.inference import PosePredictor
    from scslam.evaluation import evaluate_odometry

    t = cfg.train
    if not t.val_odometry:
        if t.select_by == "odometry":
            raise ConfigError("train.select_by: 'odometry' needs train.val_odometry (validation sequences with "
                              "ground-truth poses to chain the pose network over)")
        return None
    entries = list(t.val_sequences)
    names = [split_frame_range(e, "train.val_sequences")[0] for e in entries]
    sources = frame_sources(cfg, "val")
    seqs = []
    for want in t.val_odometry:
        if want in entries:
            k = entries.index(want)
        elif want in names:
            k = names.index(want)
        else:
            raise ConfigError(f"train.val_odometry: {want!r} is not one of train.val_sequences {entries}")
        seq = getattr(sources[k], "seq", sources[k])
        gt = getattr(seq, "gt_poses", None)
        if gt is None:
            raise ConfigError(f"train.val_odometry: validation sequence {want!r} has no ground-truth poses")
        if len(seq) < 2:
            raise ConfigError(f"train.val_odometry: validation sequence {want!r} has fewer than 2 frames")
        seqs.append((names[k], seq, np.asarray(gt, dtype=np.float64)))

    def odometry(pose_net: Any) -> dict:
        pred = PosePredictor(pose_net, size=(t.width, t.height), batch_size=8, bf16=False,
                             channels_last=t.channels_last)
        out: dict = {}
        t_errs = []
        for name, seq, gt in seqs:
            rel = []
            for s0 in range(0, len(seq) - 1, chunk):  # chunks overlap by one frame
                rel.append(pred.predict_sequence([seq[i].image for i in range(s0, min(s0 + chunk + 1, len(seq)))]))
            rep = evaluate_odometry(gt, chain_relative(np.concatenate(rel)), align="7dof")
            out[f"odometry_t_err_{name}"] = float(rep.kitti.t_err)
            out[f"odometry_r_err_{name}"] = float(rep.kitti.r_err)
            out[f"odometry_ate_{name}"] = float(rep.ate.rmse)
            if np.isfinite(rep.kitti.t_err):
                t_errs.append(float(rep.kitti.t_err))
        out["odometry_t_err"] = float(np.mean(t_errs)) if t_errs else float("nan")
        return out

    return odometry


def build_networks(cfg: Any):
    """``(depth_net, pose_net)`` of ``train.depth_arch`` / ``train.pose_arch``, initialised from
    ``train.init_weights`` (any weights file the networks can read) when set."""
    from frontend.networks import build_depth_net, build_pose_net
    from scslam.config import checked_section

    t = checked_section(cfg, "train")
    if t.width % 32 or t.height % 32:
        raise ConfigError(f"train.width/train.height: must be multiples of 32, got {t.width}x{t.height}")
    enc = t.encoder_weights or None
    depth = build_depth_net(t.depth_arch, t.num_layers, t.decoder, enc if t.depth_arch == "dispresnet" else None)
    pose = build_pose_net(t.pose_arch, 18, t.decoder, enc if t.pose_arch == "poseresnet" else None)
    if t.init_weights:
        from frontend.networks.checkpoints import load_depth_net, load_pose_net

        d0, _ = load_depth_net(t.init_weights)
        p0, _ = load_pose_net(t.init_weights)
        depth, pose = d0.train(), p0.train()
    return depth, pose


def train_options(cfg: Any):
    """The ``train`` section as :func:`frontend.train.train`'s options (it is a
    :class:`frontend.config.TrainOptions`), range-checked."""
    from scslam.config import checked_section

    return checked_section(cfg, "train")


def weights_meta(cfg: Any) -> dict:
    """What the weights files of a training run record beside the networks: the training size and
    the data set."""
    t = cfg.train
    return {"width": t.width, "height": t.height, "dataset": t.dataset}


def bf16_warning(cfg: Any, device: Any) -> str | None:
    """A one-line warning when ``train.bf16`` is on but ``device`` runs bf16 only by emulation
    (a CPU without AVX512-BF16 / AMX: about 10x slower a step than float32), else None."""
    import torch

    from frontend.inference import fast_bf16_available

    if not cfg.train.bf16 or torch.device(device).type != "cpu" or fast_bf16_available(torch.device(device)):
        return None
    return ("warning: train.bf16: this CPU has no native bfloat16 (AVX512-BF16 / AMX), so autocast is emulated "
            "and a step takes several times longer than in float32; --set train.bf16=false --set "
            "train.channels_last=false trains faster here")


def run_name(cfg: Any) -> str:
    """``train.name``, or when it is empty ``train_<train.dataset>_<W>x<H>`` of the size the
    networks train at (``train.width`` x ``train.height``), so the folder follows ``--set
    train.width=...``."""
    t = cfg.train
    return t.name or f"train_{t.dataset}_{t.width}x{t.height}"


def run_name_warning(cfg: Any) -> str | None:
    """A one-line warning (without the ``warning:`` prefix) when an explicit ``train.name`` holds a
    size ``WxH`` other than ``train.width`` x ``train.height`` (a config's name kept after ``--set
    train.width=...``), else None."""
    import re

    t = cfg.train
    sizes = [(int(w), int(h)) for w, h in re.findall(r"(?<![0-9])([0-9]+)x([0-9]+)(?![0-9])", t.name or "")]
    if not sizes or (t.width, t.height) in sizes:
        return None
    named = "x".join(map(str, sizes[0]))
    return (f"train.name: {t.name!r} says {named} but the networks train at {t.width}x{t.height} (train.width x "
            f"train.height); set train.name to match, or to '' for train_{t.dataset}_{t.width}x{t.height}")


def run_dir(cfg: Any) -> Path:
    """``output.dir / run_name(cfg)``: where a training run writes."""
    return Path(cfg.output.dir) / run_name(cfg)


def run_training(cfg: Any, resume: bool = False, progress: Callable | None = None,
                 device: str | None = None):
    """Train SC-Depth as the config says; what ``scslam train`` runs.

    Writes into :func:`run_dir`: ``config.yaml`` (resolved config), ``last.pth`` / ``best.pth``
    (both networks, loadable as ``--weights``), ``resume.pt``, ``log.csv``, ``val.csv``, ``tb/``.
    Under ``torchrun`` (``WORLD_SIZE > 1``) every process runs this; rank 0 writes.

    Args:
        cfg: a :class:`scslam.config.Config`.
        resume: continue the run in :func:`run_dir` from its ``resume.pt``.
        progress: called with a :class:`frontend.train.TrainProgress` after every step and
            validation (rank 0 only).
        device: torch device; None resolves ``runtime.device`` (``auto``: cuda, mps or cpu).

    Returns:
        :class:`frontend.train.TrainResult`.

    Raises:
        ConfigError, DatasetError, OutputError: bad config, data or run folder;
        FrontendError / CheckpointError: non-finite loss, unreadable resume state.
    """
    from frontend.train import init_distributed, local_device, train
    from scslam.config import write_resolved_config
    from scslam.io import prepare_run_dir
    from scslam.runtime import resolve_device, seed_everything, set_threads

    dev = local_device(device or resolve_device(cfg.runtime.device))
    rank, world = init_distributed(dev)
    set_threads(cfg.runtime.threads)
    seed_everything(cfg.runtime.seed)
    out = run_dir(cfg)
    if resume:
        if not (out / "resume.pt").is_file():
            raise OutputError(f"{out}: no resume.pt to resume from (run without --resume first)")
    elif rank == 0:
        prepare_run_dir(out, overwrite=cfg.output.overwrite)
    if cfg.train.dataset == "synth" and rank == 0:
        render_synthetic(cfg, list(cfg.train.train_sequences) + list(cfg.train.val_sequences))
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    if rank == 0:
        write_resolved_config(cfg, out / "config.yaml")
    train_set, val_set = build_datasets(cfg)
    odometry = odometry_validator(cfg)
    depth, pose = build_networks(cfg)
    return train(depth, pose, train_set, val_set, out, train_options(cfg), dev, resume=resume, progress=progress,
                 odometry=odometry, seed=cfg.runtime.seed, meta=weights_meta(cfg))

