"""ATE and RPE through evo's library, and the 5-frame snippet ATE of Zhou et al.

ATE and RPE are computed by ``evo.core`` (``PosePath3D``, ``metrics.APE`` / ``metrics.RPE``,
``PosePath3D.align``), so the figures are those ``evo_ape`` / ``evo_rpe`` print for the same
trajectories and alignment. evo is imported on first use, keeping ``import scslam`` light.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from scslam.errors import EvaluationError
from scslam.evaluation.alignment import ALIGN_MODES, check_pose_pair, fit_alignment


@dataclass(frozen=True)
class ErrorStats:
    """Statistics of a per-pose (or per-pair) error, as evo reports them."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    count: int
    unit: str
    alignment: str

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error for pose pairs ``delta`` apart."""

    translation: ErrorStats  #: metres
    rotation: ErrorStats  #: degrees
    delta: float
    delta_unit: str  #: ``frames`` or ``m``

    def to_dict(self) -> dict:
        return {
            "delta": self.delta,
            "delta_unit": self.delta_unit,
            "translation": self.translation.to_dict(),
            "rotation": self.rotation.to_dict(),
        }


@dataclass(frozen=True)
class SnippetResult:
    """Snippet ATE and rotation error (Zhou et al. 2017, as SC-SfMLearner's ``test_pose.py``)."""

    ate_mean: float  #: metres
    ate_std: float
    re_mean: float  #: radians
    re_std: float
    num_snippets: int
    snippet_length: int

    def to_dict(self) -> dict:
        return {
            "ate_mean_m": self.ate_mean,
            "ate_std_m": self.ate_std,
            "re_mean_rad": self.re_mean,
            "re_std_rad": self.re_std,
            "num_snippets": self.num_snippets,
            "snippet_length": self.snippet_length,
        }


def _path(poses: np.ndarray):
    from evo.core.trajectory import PosePath3D

    return PosePath3D(poses_se3=[p.copy() for p in poses])


def _stats(metric, unit: str, alignment: str) -> ErrorStats:
    s = metric.get_all_statistics()
    return ErrorStats(
        rmse=float(s["rmse"]),
        mean=float(s["mean"]),
        median=float(s["median"]),
        std=float(s["std"]),
        min=float(s["min"]),
        max=float(s["max"]),
        count=int(len(metric.error)),
        unit=unit,
        alignment=alignment,
    )


def _aligned_paths(gt: np.ndarray, est: np.ndarray, align: str):
    """evo paths of ``gt`` and of ``est`` aligned with ``align``.

    ``6dof`` and ``7dof`` use evo's Umeyama alignment (``evo_ape -a`` and ``-as``). evo refuses
    collinear positions (a straight drive); those fall back to :func:`fit_alignment`, whose
    fitted positions are the same unique minimiser. ``scale`` is the least-squares scale about the
    origin of :func:`fit_alignment` (evo's ``-s`` alone fits Umeyama's scale instead, which
    differs).
    """
    from evo.core.geometry import GeometryException

    if align not in ALIGN_MODES:
        raise EvaluationError(f"alignment mode {align!r}: expected one of {', '.join(ALIGN_MODES)}")
    gt, est = check_pose_pair(gt, est)
    if align == "scale":
        est = fit_alignment(gt, est, "scale").apply(est)
    ref, path = _path(gt), _path(est)
    if align in ("6dof", "7dof"):
        try:
            path.align(ref, correct_scale=(align == "7dof"))
        except GeometryException:
            path = _path(fit_alignment(gt, est, align).apply(est))
    return ref, path


def absolute_trajectory_error(gt: np.ndarray, est: np.ndarray, align: str = "7dof") -> ErrorStats:
    """ATE: statistics of the position error after alignment, computed by evo (``metrics.APE``).

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam`` of the same frames.
        align: ``none | scale | 6dof | 7dof`` (``6dof`` is evo's SE(3) Umeyama, ``7dof`` Sim(3)).

    Returns:
        metres; ``rmse`` is the usual ATE.
    """
    from evo.core import metrics

    ref, path = _aligned_paths(gt, est, align)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, path))
    return _stats(ape, "m", align)


def relative_pose_error(
    gt: np.ndarray,
    est: np.ndarray,
    delta: float = 1,
    delta_unit: str = "frames",
    align: str = "7dof",
    all_pairs: bool = False,
) -> RpeResult:
    """RPE through evo (``metrics.RPE``): translation (m) and rotation angle (deg) of
    ``inv(inv(G_i) G_j) inv(P_i) P_j`` for pairs ``(i, j)`` ``delta`` apart.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam`` of the same frames.
        delta: pair spacing, in ``delta_unit`` (``frames`` or ``m`` of path length).
        align: alignment of ``est`` first; only its scale changes the RPE.
        all_pairs: use all pairs ``delta`` apart rather than consecutive ones.
    """
    from evo.core import filters, metrics
    from evo.core.units import Unit

    units = {"frames": Unit.frames, "m": Unit.meters}
    if delta_unit not in units:
        raise EvaluationError(f"RPE delta unit {delta_unit!r}: expected frames or m")
    if delta_unit == "frames" and (int(delta) != delta or delta < 1):
        raise EvaluationError(f"RPE delta {delta}: expected a positive whole number of frames")
    if not delta > 0:
        raise EvaluationError(f"RPE delta {delta}: expected a positive number")
    delta = int(delta) if delta_unit == "frames" else float(delta)
    ref, path = _aligned_paths(gt, est, align)
    out = {}
    for key, relation, unit in (
        ("translation", metrics.PoseRelation.translation_part, "m"),
        ("rotation", metrics.PoseRelation.rotation_angle_deg, "deg"),
    ):
        rpe = metrics.RPE(relation, delta=delta, delta_unit=units[delta_unit], all_pairs=all_pairs)
        try:
            rpe.process_data((ref, path))
        except filters.FilterException:
            raise EvaluationError(
                f"RPE: no pose pairs {delta} {delta_unit} apart in a trajectory of {len(gt)} poses"
            ) from None
        out[key] = _stats(rpe, unit, align)
    return RpeResult(out["translation"], out["rotation"], delta, delta_unit)


def snippet_ate(gt: np.ndarray, est: np.ndarray, snippet_length: int = 5) -> SnippetResult:
    """The snippet pose error of Zhou et al. (SfMLearner), from full trajectories.

    For every window of ``snippet_length`` consecutive frames (stride 1), both trajectories are
    expressed relative to the window's first frame; one scale ``s = sum(t_gt . t_est) /
    sum(t_est . t_est)`` is fitted per window; the window's ATE is
    ``|| t_gt - s t_est ||_F / snippet_length`` over its stacked positions, and its RE the mean
    angle of ``R_gt inv(R_est)``. Means and (population) standard deviations over the windows.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam``; its global scale and frame do not matter.
    """
    gt, est = check_pose_pair(gt, est)
    k = int(snippet_length)
    if k != snippet_length or k < 2:
        raise EvaluationError(f"snippet length {snippet_length}: expected a whole number >= 2")
    n_snip = len(gt) - k + 1
    if n_snip < 1:
        raise EvaluationError(f"snippet ATE needs at least {k} poses, got {len(gt)}")
    idx = np.arange(n_snip)[:, None] + np.arange(k)[None, :]  # (S, k)

    def relative(poses: np.ndarray) -> np.ndarray:
        return np.linalg.inv(poses[:n_snip])[:, None] @ poses[idx]  # (S, k, 4, 4)

    rel_gt, rel_est = relative(gt), relative(est)
    t_gt, t_est = rel_gt[..., :3, 3], rel_est[..., :3, 3]  # (S, k, 3)
    num = np.sum(t_gt * t_est, axis=(1, 2))
    den = np.sum(t_est * t_est, axis=(1, 2))
    # A window with no estimated motion has the same ATE for every scale; take 0.
    scale = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    ate = np.linalg.norm((t_gt - scale[:, None, None] * t_est).reshape(n_snip, -1), axis=1) / k
    R = rel_gt[..., :3, :3] @ np.linalg.inv(rel_est[..., :3, :3])
    sin2 = np.linalg.norm(
        np.stack([R[..., 0, 1] - R[..., 1, 0], R[..., 1, 2] - R[..., 2, 1], R[..., 0, 2] - R[..., 2, 0]], -1),
        axis=-1,
    )
    cos2 = np.trace(R, axis1=-2, axis2=-1) - 1.0
    re = np.arctan2(sin2, cos2).mean(axis=1)
    return SnippetResult(
        ate_mean=float(ate.mean()),
        ate_std=float(ate.std()),
        re_mean=float(re.mean()),
        re_std=float(re.std()),
        num_snippets=int(n_snip),
        snippet_length=k,
    )


def path_length(poses: np.ndarray) -> float:
    """Total path length in metres of ``(N, 4, 4)`` poses."""
    p = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


@dataclass(frozen=True)
class ScaleConsistency:
    """Per-window scale factors of an estimate against ground truth (the paper's scale claim)."""

    scales: np.ndarray  #: ``(W,)`` least-squares scale est -> gt of each window
    starts: np.ndarray  #: ``(W,)`` first frame of each window
    window: int

    @property
    def spread(self) -> float:
        """Coefficient of variation ``std / |mean|`` of the window scales (0 = perfectly consistent)."""
        return float(np.std(self.scales) / abs(np.mean(self.scales))) if len(self.scales) else float("nan")

    @property
    def ratio(self) -> float:
        """``max / min`` of the window scales."""
        return float(np.max(self.scales) / np.min(self.scales)) if len(self.scales) else float("nan")

    def to_dict(self) -> dict:
        return {
            "window": self.window,
            "num_windows": int(len(self.scales)),
            "spread_cv": self.spread,
            "max_over_min": self.ratio,
            "mean": float(np.mean(self.scales)) if len(self.scales) else None,
            "scales": [float(x) for x in self.scales],
            "starts": [int(x) for x in self.starts],
        }


def window_scale_factors(gt: np.ndarray, est: np.ndarray, window: int = 100, min_motion: float = 1.0) -> ScaleConsistency:
    """Scale of ``est`` relative to ``gt`` in consecutive, non-overlapping windows of frames.

    In each window both trajectories are expressed relative to the window's first frame and one
    scale ``s = sum(t_gt . t_est) / sum(t_est . t_est)`` is fitted to the stacked positions (as the
    snippet ATE does for 5 frames). A scale-consistent estimate has the same ``s`` in every window;
    scale drift shows as a spread. Windows where the ground truth moves less than ``min_motion``
    metres (standing still) or the estimate does not move are left out.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam`` (its global scale and frame do not matter).
        window: frames per window (>= 2); a last partial window shorter than this is dropped.
    """
    gt, est = check_pose_pair(gt, est)
    k = int(window)
    if k != window or k < 2:
        raise EvaluationError(f"scale window {window}: expected a whole number >= 2")
    if len(gt) < k:
        raise EvaluationError(f"scale windows of {k} frames need at least {k} poses, got {len(gt)}")
    scales, starts = [], []
    for s0 in range(0, len(gt) - k + 1, k):
        rel_gt = np.linalg.inv(gt[s0]) @ gt[s0 : s0 + k]
        rel_est = np.linalg.inv(est[s0]) @ est[s0 : s0 + k]
        t_gt, t_est = rel_gt[:, :3, 3], rel_est[:, :3, 3]
        den = float(np.sum(t_est * t_est))
        if path_length(gt[s0 : s0 + k]) < min_motion or den <= 0:
            continue
        scales.append(float(np.sum(t_gt * t_est)) / den)
        starts.append(s0)
    return ScaleConsistency(np.asarray(scales), np.asarray(starts, dtype=np.int64), k)


__all__ = [
    "ErrorStats",
    "RpeResult",
    "SnippetResult",
    "absolute_trajectory_error",
    "relative_pose_error",
    "snippet_ate",
    "path_length",
    "ScaleConsistency",
    "window_scale_factors",
]
