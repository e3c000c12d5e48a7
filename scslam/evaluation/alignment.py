"""Aligning an estimated trajectory to the ground truth before it is scored.

A monocular estimate has an unknown global scale and, unless both start at the identity, an
unknown world frame. The modes:

- ``none``: the estimate as it is.
- ``scale``: one least-squares scale about the origin, ``s = sum(p_gt . p_est) / sum(p_est . p_est)``
  over all positions (as monocular KITTI evaluations do: both trajectories start at the identity,
  only the scale is unknown).
- ``6dof``: rigid Umeyama fit of the positions (rotation and translation).
- ``7dof``: similarity Umeyama fit of the positions (rotation, translation and scale).

An alignment ``(s, R, t)`` maps a pose ``T_world_cam = [Rp | p]`` to ``[R Rp | s R p + t]``: the
camera positions are moved by the similarity, the orientations by its rotation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scslam.errors import EvaluationError
from scslam.trajectory import MAX_ROTATION_DEVIATION, project_rotations, rotation_deviation

ALIGN_MODES = ("none", "scale", "6dof", "7dof")


@dataclass(frozen=True)
class Alignment:
    """The similarity ``p -> scale * rotation @ p + translation`` applied to the estimate."""

    mode: str
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def matrix(self) -> np.ndarray:
        """The alignment as a 4x4 Sim(3) matrix ``[[s R, t], [0, 1]]``."""
        m = np.eye(4)
        m[:3, :3] = self.scale * np.asarray(self.rotation)
        m[:3, 3] = self.translation
        return m

    def apply(self, poses: np.ndarray) -> np.ndarray:
        """Align ``poses`` ``(N, 4, 4)`` (``T_world_cam``); returns new ``(N, 4, 4)`` float64 poses."""
        poses = np.asarray(poses, dtype=np.float64)
        out = poses.copy()
        R = np.asarray(self.rotation, dtype=np.float64)
        out[:, :3, :3] = R @ poses[:, :3, :3]
        out[:, :3, 3] = self.scale * poses[:, :3, 3] @ R.T + np.asarray(self.translation)
        return out

    def to_dict(self) -> dict:
        """A JSON-ready description: mode, scale and the 4x4 Sim(3) matrix."""
        return {"mode": self.mode, "scale": float(self.scale), "matrix": self.matrix.tolist()}


def check_pose_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate two trajectories of equal length; returns both as ``(N, 4, 4)`` float64 with
    their rotations projected onto SO(3) (:func:`scslam.trajectory.project_rotations`): evo's
    metrics refuse a rotation more than 1e-6 from orthonormal, and real ground truth (7-Scenes'
    KinectFusion poses: 2-4e-4) or long float32 chains are not that exact. A 3x3 block further
    than :data:`~scslam.trajectory.MAX_ROTATION_DEVIATION` from a rotation is an error."""
    gt = np.asarray(gt, dtype=np.float64)
    est = np.asarray(est, dtype=np.float64)
    for what, p in (("ground truth", gt), ("estimate", est)):
        if p.ndim != 3 or p.shape[1:] != (4, 4):
            raise EvaluationError(f"{what} poses have shape {p.shape}, expected (N, 4, 4)")
        if not np.all(np.isfinite(p)):
            raise EvaluationError(f"{what} poses hold NaN or Inf")
        bad = np.flatnonzero(~(rotation_deviation(p[:, :3, :3]) <= MAX_ROTATION_DEVIATION))
        if len(bad):
            raise EvaluationError(f"{what} pose {int(bad[0])} (0-based): the 3x3 block is not a rotation matrix")
    if len(gt) != len(est):
        raise EvaluationError(f"ground truth has {len(gt)} poses but the estimate has {len(est)}")
    if len(gt) == 0:
        raise EvaluationError("trajectories are empty")
    return project_rotations(gt), project_rotations(est)


#: Positions whose RMS spread about their mean is under this (in their own units) do not move:
#: rounding noise, as of a still camera's chain composed in floating point, is no trajectory.
STILL_SPREAD = 1e-12


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (Umeyama 1991) with ``dst ~ s R src + t``.

    Args:
        src: ``(N, 3)`` points to be moved (estimate positions).
        dst: ``(N, 3)`` target points (ground-truth positions).
        with_scale: fit ``s``; otherwise ``s = 1``.

    Returns:
        ``(R (3, 3), t (3,), s)``. With collinear points the rotation about the line is one of the
        minimisers; the scale and the fitted positions are still unique.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    x, y = src - mu_src, dst - mu_dst
    var_src = float(np.mean(np.sum(x * x, axis=1)))
    # a spread of rounding noise (a still camera's chain composed in floating point) is no motion
    if var_src <= STILL_SPREAD ** 2 or float(np.max(np.abs(y))) == 0.0:
        raise EvaluationError("cannot align: the estimated or ground-truth positions do not move")
    cov = y.T @ x / len(src)
    u, d, vt = np.linalg.svd(cov)
    s_fix = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s_fix[2] = -1.0
    R = (u * s_fix) @ vt
    scale = float(np.sum(d * s_fix) / var_src) if with_scale else 1.0
    t = mu_dst - scale * R @ mu_src
    return R, t, scale


def fit_alignment(gt: np.ndarray, est: np.ndarray, mode: str) -> Alignment:
    """Fit the alignment ``mode`` (one of :data:`ALIGN_MODES`) of ``est`` onto ``gt``.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam``.
    """
    if mode not in ALIGN_MODES:
        raise EvaluationError(f"alignment mode {mode!r}: expected one of {', '.join(ALIGN_MODES)}")
    gt, est = check_pose_pair(gt, est)
    p_gt, p_est = gt[:, :3, 3], est[:, :3, 3]
    if mode == "none":
        return Alignment("none")
    if mode == "scale":
        denom = float(np.sum(p_est * p_est))
        if denom <= 1e-300:
            raise EvaluationError("cannot fit a scale: the estimated positions are all at the origin")
        return Alignment("scale", scale=float(np.sum(p_gt * p_est)) / denom)
    if len(gt) < 2:
        raise EvaluationError(f"{mode} alignment needs at least 2 poses, got {len(gt)}")
    R, t, s = umeyama(p_est, p_gt, with_scale=(mode == "7dof"))
    return Alignment(mode, scale=s, rotation=R, translation=t)


def align_trajectory(gt: np.ndarray, est: np.ndarray, mode: str = "7dof") -> tuple[np.ndarray, Alignment]:
    """Align ``est`` onto ``gt`` with ``mode`` in ``none | scale | 6dof | 7dof``.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam``, same frames as ``gt``.

    Returns:
        ``(aligned (N, 4, 4) float64, alignment)``: the aligned estimate and the transform used.
    """
    alignment = fit_alignment(gt, est, mode)
    return alignment.apply(est), alignment
