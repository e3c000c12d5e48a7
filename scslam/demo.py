"""``scslam demo``: a self-contained run on an embedded default, needing no data set or weights.

It renders a short synthetic loop with moving cars (exact depth and poses), simulates a drifting
frame-to-frame odometry from the ground-truth motion with seeded noise, and evaluates it against
the ground truth with the KITTI metric, ATE and RPE, writing the usual run folder. The odometry is
simulated, not estimated, and the outputs say so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from scslam.config import Config, write_resolved_config
from scslam.datasets import KittiOdometry
from scslam.evaluation import evaluate_odometry, format_odometry_table, write_odometry_report
from scslam.io import prepare_run_dir, write_json
from scslam.synth import synthesize_sequence
from scslam.trajectory import write_kitti_poses, write_tum

SEQUENCE = "demo"


@dataclass
class DemoResult:
    out_dir: Path
    table: str
    metrics: dict
    outputs: dict[str, Path] = field(default_factory=dict)


def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    k = w / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def simulate_odometry(gt: np.ndarray, seed: int, rot_sigma_deg: float = 0.08, trans_sigma: float = 0.01,
                      scale_drift: float = 2e-4) -> np.ndarray:
    """Chain ground-truth relative motions corrupted by seeded noise into a drifting trajectory.

    Each step gets a rotation error of ``rot_sigma_deg`` (per axis), a relative translation error
    of ``trans_sigma`` and a slowly drifting scale (a random walk of ``scale_drift`` per frame),
    the error types of monocular visual odometry. ``gt: (N, 4, 4)`` -> ``(N, 4, 4)``.
    """
    rng = np.random.default_rng(seed)
    out = [gt[0].copy()]
    scale = 1.0
    for a, b in zip(gt[:-1], gt[1:]):
        rel = np.linalg.inv(a) @ b
        noisy = rel.copy()
        noisy[:3, :3] = rel[:3, :3] @ _rotvec_to_matrix(np.radians(rng.normal(0.0, rot_sigma_deg, 3)))
        scale *= 1.0 + rng.normal(0.0, scale_drift)
        noisy[:3, 3] = scale * rel[:3, 3] * (1.0 + rng.normal(0.0, trans_sigma, 3))
        out.append(out[-1] @ noisy)
    return np.array(out)


def run_demo(out_dir: str | os.PathLike = "runs/demo", frames: int = 300, seed: int = 7, overwrite: bool = False,
             progress: Optional[Callable[[int, int], None]] = None) -> DemoResult:
    out = prepare_run_dir(out_dir, overwrite=overwrite)
    data_root = out / "data"
    data_root.mkdir(exist_ok=True)
    cfg = Config()
    cfg.data.root, cfg.data.sequence, cfg.synth.frames, cfg.synth.seed = str(data_root), SEQUENCE, frames, seed
    write_resolved_config(cfg, out / "config.yaml")
    summary = synthesize_sequence(data_root, SEQUENCE, trajectory="loop", frames=frames,
                                  size=(cfg.synth.width, cfg.synth.height), moving_objects=cfg.synth.moving_objects,
                                  seed=seed, progress=progress, overwrite=overwrite)
    seq = KittiOdometry(data_root, SEQUENCE, camera=2)
    gt = seq.gt_poses
    est = simulate_odometry(gt, seed)
    outputs = {
        "trajectory (KITTI)": write_kitti_poses(out / "trajectory_f2f.txt", est),
        "trajectory (TUM)": write_tum(out / "trajectory_f2f.tum", seq.timestamps, est),
    }
    report = evaluate_odometry(gt, est, align=cfg.eval.align, name="simulated_f2f")
    written = write_odometry_report(out, report)
    outputs.update({"metrics": written["metrics"], "top view": written["trajectory_plot"],
                    "error vs length": written["segment_errors_plot"]})
    write_json(out / "demo.json", {"note": "the odometry is simulated from ground truth with seeded noise",
                                   "synth": summary.to_dict()})
    table = ("simulated frame-to-frame odometry (ground-truth motion + seeded noise) on a "
             f"{summary.frames}-frame synthetic loop of {summary.path_length_m:.0f} m\n"
             + format_odometry_table(report))
    return DemoResult(out, table, report.to_dict(), outputs)
