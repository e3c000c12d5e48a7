"""What the library writes (:meth:`scslam.slam.api.SlamResult.save`): trajectories (KITTI and TUM),
``keyframes.json`` and ``loops.json``. A run's other files (the partial trajectory, the map's
score) are the application's (:mod:`scslam.app.outputs`).

Every file is written atomically (:mod:`scslam.io`, :mod:`scslam.trajectory`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from scslam.slam.system import LoopRecord, Solution
from scslam.trajectory import write_kitti_poses, write_tum


def write_trajectories(out: Path, sol: Solution, stamps: np.ndarray, gt: np.ndarray | None) -> dict[str, Path]:
    """KITTI and TUM files of both trajectories, and of the ground truth when given
    (``ground_truth.txt``, ``ground_truth.tum``: the frames' times, as the trajectories')."""
    written = {
        "trajectory_f2f": write_kitti_poses(out / "trajectory_f2f.txt", sol.f2f),
        "trajectory_opt": write_kitti_poses(out / "trajectory_opt.txt", sol.opt),
        "trajectory_f2f_tum": write_tum(out / "trajectory_f2f.tum", stamps, sol.f2f),
        "trajectory_opt_tum": write_tum(out / "trajectory_opt.tum", stamps, sol.opt),
    }
    if gt is not None:
        written["ground_truth"] = write_kitti_poses(out / "ground_truth.txt", gt)
        if len(gt) == len(stamps):
            written["ground_truth_tum"] = write_tum(out / "ground_truth.tum", stamps, gt)
    return written


def keyframes_json(sol: Solution, stamps: np.ndarray, skipped: list[dict] | None = None) -> dict:
    """``keyframes.json``: per keyframe its id, frame (row of the trajectory files), time, median
    depth, Sim(3) scale, network fallbacks and its poses: frame-to-frame (PoseNet's chain, the
    row of ``trajectory_f2f``), tracked (what the graph was built on: the refined chain under
    ``tracker.refine``, else the same) and optimised; and the frames skipped as unreadable
    (``{"index": position in the sequence, "reason": ...}``)."""
    return {
        "count": len(sol.keyframes),
        "skipped_frames": list(skipped or []),
        "keyframes": [
            {
                "id": k.id, "frame": k.frame, "timestamp": float(stamps[k.frame]),
                "median_depth": k.depth_median if math.isfinite(k.depth_median) else None,
                "scale": sol.keyframe_scales[k.id], "fallback": list(k.fallback),
                "T_world_cam_f2f": np.asarray(sol.f2f[k.frame]).round(9).tolist(),
                "T_world_cam_tracked": k.T_world_tracked.round(9).tolist(),
                "T_world_cam_opt": np.asarray(sol.keyframe_poses[k.id]).round(9).tolist(),
            }
            for k in sol.keyframes
        ],
    }


def loops_json(loops: list[LoopRecord]) -> dict:
    """``loops.json``: every verified candidate pair with its figures, accepted or not."""
    return {
        "verified": len(loops),
        "accepted": sum(r.candidate.accepted for r in loops),
        "used": sum(r.used for r in loops),
        "loops": [r.to_dict() for r in loops],
    }
