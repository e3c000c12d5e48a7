"""PNG plots of trajectories and of KITTI segment errors, written atomically.

matplotlib is used through its object-oriented Agg canvas (no pyplot, no global backend switch),
imported on first use.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from scslam.errors import EvaluationError
from scslam.evaluation.kitti_odometry import KittiOdometryResult
from scslam.io import write_with

_AXIS_NAMES = "xyz"


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: str | os.PathLike) -> Path:
    return write_with(path, lambda tmp: fig.savefig(tmp, format="png"))


def plot_trajectories_top_view(
    path: str | os.PathLike,
    gt: np.ndarray | None,
    estimates: Mapping[str, np.ndarray],
    *,
    plane: tuple[int, int] = (0, 2),
    title: str | None = None,
) -> Path:
    """Top view of the ground truth and of one or more (aligned) estimates, as a PNG.

    Args:
        path: output ``.png``.
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``, or None.
        estimates: name -> ``(M, 4, 4)`` ``T_world_cam``.
        plane: the two position axes drawn; ``(0, 2)`` is the x-z plane of KITTI's camera frame
            (x right, z forward), the ground plane seen from above.
    """
    a, b = plane
    if not {a, b} <= {0, 1, 2} or a == b:
        raise EvaluationError(f"plot plane {plane}: expected two different axes among 0, 1, 2")
    fig = _figure(7.0, 7.0)
    ax = fig.add_subplot(1, 1, 1)
    start = None
    if gt is not None:
        p = np.asarray(gt)[:, :3, 3]
        ax.plot(p[:, a], p[:, b], color="black", linewidth=1.5, label="ground truth")
        start = p[0]
    for name, poses in estimates.items():
        p = np.asarray(poses)[:, :3, 3]
        ax.plot(p[:, a], p[:, b], linewidth=1.0, label=name)
        if start is None:
            start = p[0]
    if start is not None:
        ax.plot([start[a]], [start[b]], "ks", markerfacecolor="none", markersize=8, label="start")
    ax.set_xlabel(f"{_AXIS_NAMES[a]} [m]")
    ax.set_ylabel(f"{_AXIS_NAMES[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_segment_errors(
    path: str | os.PathLike,
    results: KittiOdometryResult | Mapping[str, KittiOdometryResult],
    *,
    min_segments: int = 3,
    title: str | None = None,
) -> Path:
    """Translation (%) and rotation (deg/100 m) error against segment length, as a PNG.

    Lengths with fewer than ``min_segments`` segments are left out, as in the devkit's plots.
    An estimate with no segment at all gives an empty panel with a note.
    """
    if isinstance(results, KittiOdometryResult):
        results = {"estimate": results}
    fig = _figure(10.0, 4.0)
    ax_t = fig.add_subplot(1, 2, 1)
    ax_r = fig.add_subplot(1, 2, 2)
    drawn = False
    for name, res in results.items():
        rows = [p for p in res.per_length if p.num_segments >= min_segments]
        if not rows:
            continue
        drawn = True
        x = [p.length for p in rows]
        ax_t.plot(x, [p.t_err for p in rows], "s-", label=name)
        ax_r.plot(x, [p.r_err for p in rows], "s-", label=name)
    for ax, ylabel in ((ax_t, "translation error [%]"), (ax_r, "rotation error [deg/100 m]")):
        ax.set_xlabel("path length [m]")
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0)
        ax.grid(True, linewidth=0.3)
        if drawn:
            ax.legend(loc="best")
        else:
            ax.text(0.5, 0.5, "trajectory shorter than the shortest segment", ha="center",
                    va="center", transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
