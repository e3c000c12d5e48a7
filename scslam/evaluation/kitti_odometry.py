"""The KITTI odometry metric, as the official devkit (``evaluate_odometry.cpp``) computes it.

For every start frame ``s = 0, step, 2 step, ...`` and every segment length ``L`` (100, ..., 800 m),
the segment ends at the first frame ``e`` whose ground-truth path length exceeds that of ``s`` by
more than ``L`` (no segment when there is none). Its error pose is::

    delta_gt  = inv(G_s) @ G_e          delta_est = inv(P_s) @ P_e
    error     = inv(delta_est) @ delta_gt

with translation error ``|t(error)| / L`` and rotation error
``acos(clamp((trace(R(error)) - 1) / 2, -1, 1)) / L``. The sequence figures are the means over all
(start, length) pairs: ``t_err`` in percent and ``r_err`` in degrees per 100 m.

The devkit accumulates the ground-truth path length in single precision; so does
:func:`trajectory_distances`, so that every segment ends on the same frame as in the devkit (in double
precision a few segment ends move by one frame on a 4 km sequence). Errors are computed in double
precision.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from scslam.errors import EvaluationError
from scslam.evaluation.alignment import check_pose_pair

#: The devkit's segment lengths in metres.
KITTI_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
#: The devkit's spacing of segment starts, in frames (one second at 10 Hz).
KITTI_STEP = 10
#: Radians per metre to degrees per 100 m.
RAD_PER_M_TO_DEG_PER_100M = 180.0 / math.pi * 100.0


def _nan_to_none(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@dataclass(frozen=True)
class LengthError:
    """Mean errors of the segments of one length."""

    length: float  #: metres
    t_err: float  #: percent
    r_err: float  #: degrees per 100 m
    num_segments: int

    def to_dict(self) -> dict:
        return {
            "length_m": self.length,
            "t_err_percent": _nan_to_none(self.t_err),
            "r_err_deg_per_100m": _nan_to_none(self.r_err),
            "num_segments": self.num_segments,
        }


@dataclass(frozen=True)
class KittiSegments:
    """Every (start, length) pair the metric scored; arrays of shape ``(M,)``."""

    first_frame: np.ndarray  #: int
    last_frame: np.ndarray  #: int
    length: np.ndarray  #: metres
    t_err: np.ndarray  #: translation error / length (dimensionless)
    r_err: np.ndarray  #: rotation error / length, radians per metre


@dataclass(frozen=True)
class KittiOdometryResult:
    """KITTI odometry errors of one trajectory; NaN figures when no segment fits."""

    t_err: float  #: percent, mean over all segments
    r_err: float  #: degrees per 100 m, mean over all segments
    num_segments: int
    per_length: tuple[LengthError, ...]
    segments: KittiSegments
    lengths: tuple[float, ...] = KITTI_LENGTHS
    step: int = KITTI_STEP

    def to_dict(self) -> dict:
        """JSON-ready figures (NaN written as null); the raw segments are left out."""
        return {
            "t_err_percent": _nan_to_none(self.t_err),
            "r_err_deg_per_100m": _nan_to_none(self.r_err),
            "num_segments": self.num_segments,
            "lengths_m": list(self.lengths),
            "step_frames": self.step,
            "per_length": [p.to_dict() for p in self.per_length],
        }


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length of ``poses`` ``(N, 4, 4)``: ``(N,)`` float32, starting at 0.

    Accumulated in float32 operation by operation as the devkit does (``float dx = ...;
    dist[i] = dist[i-1] + sqrt(dx*dx + dy*dy + dz*dz)``).
    """
    p = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    d = (p[:-1] - p[1:]).astype(np.float32)
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    step = np.sqrt(dx * dx + dy * dy + dz * dz)
    dist = np.zeros(len(p), dtype=np.float32)
    if len(step):
        dist[1:] = np.cumsum(step, dtype=np.float32)  # np.add.accumulate adds in order
    return dist


def segment_pairs(
    gt: np.ndarray, lengths: Sequence[float] = KITTI_LENGTHS, step: int = KITTI_STEP
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The devkit's segments: ``(first_frame (M,), last_frame (M,), length (M,))``.

    Ordered as the devkit visits them: by start frame, then by length.
    """
    dist = trajectory_distances(gt)
    n = len(dist)
    starts = np.arange(0, n, step)
    firsts, lasts, lens = [], [], []
    for length in lengths:
        # First frame with dist > dist[first] + length, in float32 like the devkit. dist is
        # non-decreasing, so a right-sided binary search finds it.
        target = dist[starts] + np.float32(length)
        last = np.searchsorted(dist, target, side="right")
        ok = last < n
        firsts.append(starts[ok])
        lasts.append(last[ok])
        lens.append(np.full(int(ok.sum()), float(length)))
    first = np.concatenate(firsts).astype(np.int64)
    last = np.concatenate(lasts).astype(np.int64)
    length = np.concatenate(lens)
    # Devkit order: outer loop over starts, inner loop over lengths (stable sort keeps lengths).
    order = np.argsort(first, kind="stable")
    return first[order], last[order], length[order]


def kitti_odometry_error(
    gt: np.ndarray,
    est: np.ndarray,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = KITTI_STEP,
) -> KittiOdometryResult:
    """KITTI odometry ``t_err`` (%) and ``r_err`` (deg/100 m) of ``est`` against ``gt``.

    The estimate is scored as it is: align it first (:func:`align_trajectory`) when its scale is
    unknown.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam`` of the same frames.
        lengths: segment lengths in metres (the devkit's 100..800 by default).
        step: spacing of segment starts in frames.
    """
    gt, est = check_pose_pair(gt, est)
    lengths = tuple(float(v) for v in lengths)
    if not lengths or any(not (v > 0) for v in lengths):
        raise EvaluationError(f"segment lengths {lengths}: expected positive metres")
    if int(step) != step or step < 1:
        raise EvaluationError(f"segment step {step}: expected a positive whole number of frames")
    step = int(step)

    first, last, length = segment_pairs(gt, lengths, step)
    inv = np.linalg.inv
    delta_gt = inv(gt[first]) @ gt[last]
    delta_est = inv(est[first]) @ est[last]
    error = inv(delta_est) @ delta_gt
    cos = 0.5 * (np.trace(error[:, :3, :3], axis1=1, axis2=2) - 1.0)
    r_err = np.arccos(np.clip(cos, -1.0, 1.0)) / length
    t_err = np.linalg.norm(error[:, :3, 3], axis=1) / length
    segments = KittiSegments(first, last, length, t_err, r_err)

    per_length = []
    for v in lengths:
        sel = length == v
        k = int(sel.sum())
        per_length.append(
            LengthError(
                length=v,
                t_err=float(100.0 * t_err[sel].mean()) if k else math.nan,
                r_err=float(RAD_PER_M_TO_DEG_PER_100M * r_err[sel].mean()) if k else math.nan,
                num_segments=k,
            )
        )
    m = len(first)
    return KittiOdometryResult(
        t_err=float(100.0 * t_err.mean()) if m else math.nan,
        r_err=float(RAD_PER_M_TO_DEG_PER_100M * r_err.mean()) if m else math.nan,
        num_segments=m,
        per_length=tuple(per_length),
        segments=segments,
        lengths=lengths,
        step=step,
    )
