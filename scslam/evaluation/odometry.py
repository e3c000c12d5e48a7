"""One call that scores a trajectory, its files, its JSON and plots, and a printable table.

:func:`evaluate_odometry` aligns the estimate once (:func:`align_trajectory`) and reports, for that
alignment: the KITTI odometry errors, ATE and RPE (evo), and the snippet ATE of Zhou et al.
(alignment-free: it fits a scale per snippet).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scslam.errors import EvaluationError
from scslam.evaluation.alignment import Alignment, align_trajectory, check_pose_pair
from scslam.evaluation.kitti_odometry import KITTI_LENGTHS, KITTI_STEP, KittiOdometryResult, kitti_odometry_error
from scslam.evaluation.plots import plot_segment_errors, plot_trajectories_top_view
from scslam.evaluation.trajectory_metrics import (
    ErrorStats,
    RpeResult,
    SnippetResult,
    absolute_trajectory_error,
    path_length,
    relative_pose_error,
    snippet_ate,
)
from scslam.io import write_json
from scslam.trajectory import read_kitti_poses, read_tum

TRAJECTORY_FORMATS = ("kitti", "tum")
#: A TUM estimate of which fewer poses than this share find a ground-truth stamp is warned about.
MIN_ASSOCIATED_FRACTION = 0.9
#: An aligned ATE or RPE (``scale``, ``6dof``, ``7dof``) of fewer poses is not reported: the fit
#: has nearly as many unknowns as the poses give equations (7 for Sim(3), 3 per pose) and absorbs
#: the error (a 7-DoF fit to two poses leaves an ATE of 0).
MIN_ALIGNED_POSES = 5
METRICS_FILE = "metrics.json"
TRAJECTORY_PLOT_FILE = "trajectory_top_view.png"
SEGMENT_PLOT_FILE = "segment_errors.png"


@dataclass(frozen=True)
class OdometryReport:
    """All trajectory metrics of one estimate against its ground truth, for one alignment."""

    name: str
    num_poses: int
    path_length: float  #: ground-truth path length, metres
    alignment: Alignment
    kitti: KittiOdometryResult
    ate: ErrorStats
    rpe: RpeResult | None  #: None with fewer than two poses
    snippet: SnippetResult | None  #: None with fewer poses than one snippet
    gt_poses: np.ndarray = field(repr=False)  #: (N, 4, 4) ground truth
    est_poses: np.ndarray = field(repr=False)  #: (N, 4, 4) aligned estimate
    timestamps: np.ndarray | None = field(default=None, repr=False)  #: (N,) seconds (TUM)
    sources: dict = field(default_factory=dict)  #: file names and format, when read from files
    #: TUM files: ``{"poses", "estimate_poses", "ground_truth_poses", "fraction"}`` of the association
    associated: dict | None = None
    warnings: tuple[str, ...] = ()  #: e.g. too few poses associated by timestamp, or to align

    @property
    def meaningful(self) -> bool:
        """Whether the ATE and RPE mean anything: no alignment, or at least
        :data:`MIN_ALIGNED_POSES` poses to align."""
        return self.alignment.mode == "none" or self.num_poses >= MIN_ALIGNED_POSES

    def to_dict(self) -> dict:
        """JSON-ready figures (poses left out; NaN written as null)."""
        return {
            "name": self.name,
            "num_poses": self.num_poses,
            "path_length_m": self.path_length,
            "alignment": self.alignment.to_dict(),
            "kitti": self.kitti.to_dict(),
            "ate": self.ate.to_dict(),
            "rpe": self.rpe.to_dict() if self.rpe is not None else None,
            "snippet": self.snippet.to_dict() if self.snippet is not None else None,
            **({"sources": dict(self.sources)} if self.sources else {}),
            **({"associated": dict(self.associated)} if self.associated is not None else {}),
            **({"warnings": list(self.warnings)} if self.associated is not None or self.warnings else {}),
        }


def evaluate_odometry(
    gt: np.ndarray,
    est: np.ndarray,
    *,
    align: str = "7dof",
    name: str = "estimate",
    timestamps: np.ndarray | None = None,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = KITTI_STEP,
    rpe_delta: float = 1,
    rpe_delta_unit: str = "frames",
    snippet_length: int = 5,
) -> OdometryReport:
    """Score ``est`` against ``gt`` after aligning it with ``align``.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.
        est: ``(N, 4, 4)`` estimated ``T_world_cam`` of the same frames.
        align: ``none | scale | 6dof | 7dof``, used for the KITTI metric, ATE and RPE.
        timestamps: ``(N,)`` seconds, kept in the report.
        lengths, step: KITTI segment lengths (m) and start spacing (frames).
        rpe_delta, rpe_delta_unit: RPE pair spacing (``frames`` or ``m``).
        snippet_length: frames per snippet of the snippet ATE.
    """
    gt, est = check_pose_pair(gt, est)
    aligned, alignment = align_trajectory(gt, est, align)
    rpe = (
        relative_pose_error(gt, est, delta=rpe_delta, delta_unit=rpe_delta_unit, align=align)
        if len(gt) >= 2
        else None
    )
    snippet = snippet_ate(gt, est, snippet_length) if len(gt) >= snippet_length else None
    warnings = ()
    if align != "none" and len(gt) < MIN_ALIGNED_POSES:
        warnings = (f"{name}: ATE and RPE of {len(gt)} poses after a {align} alignment are not meaningful "
                    f"(the fit absorbs the error; they need at least {MIN_ALIGNED_POSES} poses)",)
    return OdometryReport(
        name=name,
        num_poses=len(gt),
        path_length=path_length(gt),
        alignment=alignment,
        kitti=kitti_odometry_error(gt, aligned, lengths, step),
        ate=absolute_trajectory_error(gt, est, align),
        rpe=rpe,
        snippet=snippet,
        gt_poses=gt,
        est_poses=aligned,
        timestamps=None if timestamps is None else np.asarray(timestamps, dtype=np.float64),
        warnings=warnings,
    )


@dataclass(frozen=True)
class TumAssociation:
    """Poses of two TUM files matched by timestamp, and how many of each file's poses matched."""

    gt: np.ndarray  #: (M, 4, 4)
    est: np.ndarray  #: (M, 4, 4)
    timestamps: np.ndarray  #: (M,) seconds, of the estimate
    estimate_poses: int  #: poses in the estimate file
    ground_truth_poses: int  #: poses in the ground-truth file

    @property
    def fraction(self) -> float:
        """Share of the estimate's poses that found a ground-truth stamp."""
        return len(self.est) / self.estimate_poses if self.estimate_poses else 0.0

    def to_dict(self) -> dict:
        return {"poses": len(self.est), "estimate_poses": self.estimate_poses,
                "ground_truth_poses": self.ground_truth_poses, "fraction": self.fraction}


def associate_tum_files(gt_path: str | os.PathLike, est_path: str | os.PathLike,
                        max_time_diff: float = 0.01) -> TumAssociation:
    """Match the poses of two TUM files by timestamp with evo's ``sync.associate_trajectories``
    (nearest stamp within ``max_time_diff`` seconds, as ``evo_ape tum``).

    Raises:
        EvaluationError: no stamp of the estimate is within ``max_time_diff`` of one of the truth.
    """
    from evo.core import sync
    from evo.core.trajectory import PoseTrajectory3D

    (t_gt, p_gt), (t_est, p_est) = read_tum(gt_path), read_tum(est_path)
    ref = PoseTrajectory3D(poses_se3=list(p_gt), timestamps=t_gt, name=str(gt_path))
    traj = PoseTrajectory3D(poses_se3=list(p_est), timestamps=t_est, name=str(est_path))
    try:
        ref, traj = sync.associate_trajectories(ref, traj, max_diff=max_time_diff)
    except sync.SyncException:
        raise EvaluationError(
            f"{est_path}: no timestamp within {max_time_diff} s of one in {gt_path}"
        ) from None
    return TumAssociation(np.stack(ref.poses_se3), np.stack(traj.poses_se3),
                          np.asarray(traj.timestamps, dtype=np.float64), len(t_est), len(t_gt))


def association_warning(assoc: TumAssociation, gt_path: str | os.PathLike, max_time_diff: float) -> str | None:
    """One line when fewer than :data:`MIN_ASSOCIATED_FRACTION` of the estimate's poses matched."""
    if assoc.fraction >= MIN_ASSOCIATED_FRACTION:
        return None
    return (
        f"only {len(assoc.est)} of {assoc.estimate_poses} estimated poses ({assoc.fraction:.0%}) have a "
        f"ground-truth timestamp within {max_time_diff} s in {gt_path}: the metrics score those alone; "
        "are the estimate's times real? (image folders and videos get frame / fps unless data.timestamps "
        "names a file of times)"
    )


def trajectory_format_of(path: str | os.PathLike) -> str:
    """``kitti`` or ``tum`` for a trajectory file: ``.tum`` -> tum, ``.kitti`` -> kitti, else (``.txt``,
    which both formats use) told from the columns of its first data line (12 KITTI, 8 TUM).

    Raises:
        DatasetError: a missing or empty file, or a line of another number of columns.
    """
    from scslam.export import trajectory_format

    by_suffix = {".tum": "tum", ".kitti": "kitti"}.get(Path(path).suffix.lower())
    return by_suffix or trajectory_format(path)


def read_trajectory_pair(
    gt_path: str | os.PathLike,
    est_path: str | os.PathLike,
    fmt: str = "kitti",
    max_time_diff: float = 0.01,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read matching poses from two trajectory files.

    KITTI files must hold the same number of poses (line i is frame i in both). TUM files are
    associated by timestamp (:func:`associate_tum_files`).

    Returns:
        ``(gt (M, 4, 4), est (M, 4, 4), timestamps (M,) of the estimate or None)``.
    """
    if fmt not in TRAJECTORY_FORMATS:
        raise EvaluationError(f"trajectory format {fmt!r}: expected one of {', '.join(TRAJECTORY_FORMATS)}")
    if fmt == "kitti":
        gt, est = read_kitti_poses(gt_path), read_kitti_poses(est_path)
        if len(gt) != len(est):
            raise EvaluationError(f"{est_path}: holds {len(est)} poses but {gt_path} holds {len(gt)}")
        return gt, est, None
    assoc = associate_tum_files(gt_path, est_path, max_time_diff)
    return assoc.gt, assoc.est, assoc.timestamps


def evaluate_odometry_files(
    gt_path: str | os.PathLike,
    est_path: str | os.PathLike,
    fmt: str | None = "kitti",
    align: str = "7dof",
    *,
    max_time_diff: float = 0.01,
    name: str | None = None,
    **options,
) -> OdometryReport:
    """:func:`evaluate_odometry` on two trajectory files (``fmt``: ``kitti``, ``tum``, or None to
    tell it from the estimate with :func:`trajectory_format_of`).

    TUM files: ``report.associated`` says how many poses matched by timestamp, and
    ``report.warnings`` holds a line when fewer than :data:`MIN_ASSOCIATED_FRACTION` of the
    estimate's poses did. ``options`` are passed on (``lengths``, ``step``, ``rpe_delta``,
    ``rpe_delta_unit``, ``snippet_length``); ``name`` defaults to the estimate's file stem.
    """
    if fmt is None:
        fmt = trajectory_format_of(est_path)
    assoc, warnings = None, []
    if fmt == "tum":
        assoc = associate_tum_files(gt_path, est_path, max_time_diff)
        gt, est, stamps = assoc.gt, assoc.est, assoc.timestamps
        warning = association_warning(assoc, gt_path, max_time_diff)
        if warning:
            warnings.append(warning)
    else:
        gt, est, stamps = read_trajectory_pair(gt_path, est_path, fmt, max_time_diff)
    report = evaluate_odometry(
        gt, est, align=align, name=name or Path(est_path).stem, timestamps=stamps, **options
    )
    sources = {"ground_truth": str(gt_path), "estimate": str(est_path), "format": fmt}
    if fmt == "tum":
        sources["max_time_diff_s"] = max_time_diff
    return replace(report, sources=sources, associated=None if assoc is None else assoc.to_dict(),
                   warnings=report.warnings + tuple(warnings))


def _as_mapping(report: OdometryReport | Mapping[str, OdometryReport]) -> dict[str, OdometryReport]:
    if isinstance(report, OdometryReport):
        return {report.name: report}
    reports = dict(report)
    if not reports:
        raise EvaluationError("no odometry report given")
    return reports


def write_odometry_report(
    out_dir: str | os.PathLike,
    report: OdometryReport | Mapping[str, OdometryReport],
    *,
    prefix: str = "",
) -> dict[str, Path]:
    """Write ``metrics.json``, ``trajectory_top_view.png`` and ``segment_errors.png`` into the
    existing folder ``out_dir`` (each name preceded by ``prefix``), atomically.

    One report gives ``metrics.json`` = ``report.to_dict()``; a mapping name -> report (e.g.
    frame-to-frame and optimised trajectories against the same ground truth) gives
    ``{name: report.to_dict(), ...}`` and draws every estimate in the same two plots (the top
    view shows the first report's ground truth).

    Returns:
        ``{"metrics": path, "trajectory_plot": path, "segment_errors_plot": path}``.
    """
    out_dir = Path(out_dir)
    reports = _as_mapping(report)
    single = isinstance(report, OdometryReport)
    first = next(iter(reports.values()))
    metrics = first.to_dict() if single else {k: r.to_dict() for k, r in reports.items()}
    align_note = ", ".join(sorted({r.alignment.mode for r in reports.values()}))
    paths = {
        "metrics": write_json(out_dir / f"{prefix}{METRICS_FILE}", metrics),
        "trajectory_plot": plot_trajectories_top_view(
            out_dir / f"{prefix}{TRAJECTORY_PLOT_FILE}",
            first.gt_poses,
            {k: r.est_poses for k, r in reports.items()},
            title=f"top view (x-z), alignment: {align_note}",
        ),
        "segment_errors_plot": plot_segment_errors(
            out_dir / f"{prefix}{SEGMENT_PLOT_FILE}",
            {k: r.kitti for k, r in reports.items()},
            title=f"KITTI segment errors, alignment: {align_note}",
        ),
    }
    return paths


def _fmt(x: float | None, spec: str = ".4f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(x, spec)


def _too_few(report: OdometryReport) -> str:
    return f"n/a ({report.num_poses} poses)"


def format_odometry_table(report: OdometryReport | Mapping[str, OdometryReport]) -> str:
    """A plain-text table, one column per estimate, for printing."""
    reports = _as_mapping(report)
    rows: list[tuple[str, list[str]]] = [
        ("alignment", [r.alignment.mode for r in reports.values()]),
        ("scale", [_fmt(r.alignment.scale) for r in reports.values()]),
        ("poses", [str(r.num_poses) for r in reports.values()]),
        ("gt path length [m]", [_fmt(r.path_length, ".1f") for r in reports.values()]),
        ("KITTI t_err [%]", [_fmt(r.kitti.t_err) for r in reports.values()]),
        ("KITTI r_err [deg/100m]", [_fmt(r.kitti.r_err) for r in reports.values()]),
        ("KITTI segments", [str(r.kitti.num_segments) for r in reports.values()]),
        # too few poses to align: "n/a (N poses)", not the 0.0000 the fit leaves
        ("ATE rmse [m]", [_fmt(r.ate.rmse) if r.meaningful else _too_few(r) for r in reports.values()]),
        ("ATE mean [m]", [_fmt(r.ate.mean) if r.meaningful else _too_few(r) for r in reports.values()]),
        ("ATE max [m]", [_fmt(r.ate.max) if r.meaningful else _too_few(r) for r in reports.values()]),
    ]
    rows += [
        (
            "RPE trans rmse [m]",
            [_fmt(r.rpe.translation.rmse) if r.rpe and r.meaningful else _too_few(r) if r.rpe else "n/a"
             for r in reports.values()],
        ),
        (
            "RPE rot rmse [deg]",
            [_fmt(r.rpe.rotation.rmse) if r.rpe else "n/a" for r in reports.values()],
        ),
        (
            "snippet ATE [m]",
            [
                f"{r.snippet.ate_mean:.4f} +- {r.snippet.ate_std:.4f}" if r.snippet else "n/a"
                for r in reports.values()
            ],
        ),
        (
            "snippet RE [rad]",
            [
                f"{r.snippet.re_mean:.4f} +- {r.snippet.re_std:.4f}" if r.snippet else "n/a"
                for r in reports.values()
            ],
        ),
    ]
    names = list(reports)
    w0 = max(len(r[0]) for r in rows)
    widths = [max(len(n), *(len(r[1][i]) for r in rows)) for i, n in enumerate(names)]
    lines = [" " * w0 + "  " + "  ".join(n.rjust(w) for n, w in zip(names, widths))]
    for label, cells in rows:
        lines.append(label.ljust(w0) + "  " + "  ".join(c.rjust(w) for c, w in zip(cells, widths)))
    return "\n".join(lines)
