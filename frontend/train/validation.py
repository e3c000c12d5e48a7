"""Validation after each epoch: depth metrics (median scaling) or the photometric loss, and the
odometry callable's metrics; :class:`Validator` gives the score ``best.pth`` follows."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset

from frontend.config import LossConfig, TrainOptions
from frontend.train.model import SCDepthModel, autocast_bf16, compute_loss, to_device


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
            batch = to_device(batch, device)
            with_depth = "depth" in batch
            if with_depth:
                tgt = batch["tgt"]
                if opts.channels_last:
                    tgt = tgt.contiguous(memory_format=torch.channels_last)
                with autocast_bf16(device, opts.bf16):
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
                # the paper's objective only, PoseNet's poses: validation snippets carry no rotation priors nor
                # teacher poses
                cfg = LossConfig(**{**asdict(opts.loss), "with_auto_mask": False, "num_scales": 1,
                                    "rotation_weight": 0.0, "rotation_in_warp": False, "teacher_weight": 0.0,
                                    "teacher_in_warp": False})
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


def val_subset(val_set: Dataset, n: int) -> Dataset:
    """``n`` snippets of ``val_set`` evenly spread over it (all of them for ``n <= 0``)."""
    if n <= 0 or n >= len(val_set):
        return val_set
    idx = np.linspace(0, len(val_set) - 1, n).round().astype(int)
    return Subset(val_set, sorted(set(idx.tolist())))


class Validator:
    """Validates networks after an epoch: :func:`validate` on ``loader`` (if any), then the
    ``odometry`` callable's metrics (if any), whose ``odometry_t_err`` becomes the score with
    ``opts.select_by == "odometry"``."""

    def __init__(self, loader: DataLoader | None, opts: TrainOptions, device: torch.device,
                 odometry: Callable[[nn.Module], dict] | None):
        self.loader, self.opts, self.device, self.odometry = loader, opts, device, odometry

    @property
    def active(self) -> bool:
        """Whether there is anything to validate with."""
        return self.loader is not None or self.odometry is not None

    def __call__(self, net: SCDepthModel) -> dict:
        metrics = validate(net, self.loader, self.opts, self.device) if self.loader is not None else {}
        if self.odometry is not None:
            metrics.update(self.odometry(net.pose_net))
            if self.opts.select_by == "odometry":
                metrics["score"] = float(metrics.get("odometry_t_err", math.nan))
                metrics["score_name"] = "odometry_t_err"
        return metrics
