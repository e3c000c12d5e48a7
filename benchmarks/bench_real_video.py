"""Real footage the weights never saw: ATE (7-DoF alignment) of scslam on the shared real frames,
against a straight line at constant speed and a camera standing still, computed in the same run.

For each shared sequence (KITTI 06 frames 0-50, 7-Scenes redkitchen frames 0-499) it runs the
system as a user would (input, intrinsics, weights: nothing else; the default refinement is
``direct`` where it lowers the photometric cost by ``tracker.direct.min_gain``) and with the other
refinements, and prints

    | sequence | PoseNet f2f | default run, optimised | refine=none | refine=epipolar | straight line | standing still |

With ``--adapt`` every run first adapts the networks to the sequence itself (``scslam run
--adapt``; the first run adapts, the others reuse the adapted weights) and the table also gives
the time of adaptation plus the default run and, on 7-Scenes, the depth abs_rel against the
Kinect depth before and after adaptation (median scaling, 0.1-10 m, every 10th frame).

    .venv/bin/python benchmarks/bench_real_video.py [--adapt] [--only 7scenes|kitti06] [--out DIR]

Reads ``../shared/data`` (or ``$SCSLAM_SHARED_DATA``). The figures depend on the CPU only through
time; state the CPU model (printed) with them.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from scslam.runtime import cpu_model

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"




def sequences(shared: Path) -> dict:
    """name -> (config overrides of the user's command, network size of an adapted run or None:
    without ``--adapt`` the networks run at the weights' training size, as a user's plain run)."""
    return {
        "kitti06": ({"data.kind": "kitti_odometry", "data.root": str(shared / "kitti_odometry"), "data.sequence": "06",
                     "data.camera": 0}, None),
        "7scenes": ({"data.kind": "7scenes", "data.root": str(shared / "7scenes_redkitchen"), "data.max_frames": 500},
                    [160, 128]),
    }


def config(overrides: dict, network_size, refine: str | None = None):
    from scslam.config import Config

    cfg = Config()
    for dotted, value in overrides.items():
        section, key = dotted.split(".")
        setattr(getattr(cfg, section), key, value)
    if network_size is not None:  # frames read at the size the networks adapt and run at
        cfg.run.network_size = list(network_size)
        cfg.data.width, cfg.data.height = network_size
    if refine is not None:
        cfg.tracker.refine = refine
    return cfg


def ate_of(metrics: dict, which: str) -> float:
    return float(metrics["trajectories"][which]["ate"]["rmse"])


def baselines(gt: np.ndarray) -> tuple[float, float]:
    """ATE of a straight line at constant speed (7-DoF aligned) and of the best still camera."""
    from scslam.evaluation import evaluate_odometry

    line = np.tile(np.eye(4), (len(gt), 1, 1))
    line[:, 2, 3] = np.arange(len(gt), dtype=np.float64)
    straight = evaluate_odometry(gt, line, align="7dof", lengths=(1e9,), step=len(gt)).ate.rmse
    p = gt[:, :3, 3]
    still = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))
    return float(straight), still


def depth_abs_rel(weights: Path, seq_root: Path, size, frames: int, every: int = 10) -> float:
    """Mean abs_rel of the depth network against the 7-Scenes Kinect depth (median scaling)."""
    from frontend.inference import DepthPredictor
    from scslam.datasets import SevenScenes
    from scslam.evaluation.depth import compute_depth_errors

    seq = SevenScenes(seq_root)
    pred = DepthPredictor.from_weights(weights, size=tuple(size) if size else None, bf16=False)
    errs = []
    for i in range(0, min(frames, len(seq)), every):
        f = seq[i]
        d = pred.predict([f.image])[0]
        errs.append(compute_depth_errors(f.depth, d, min_depth=0.1, max_depth=10.0).errors.abs_rel)
    return float(np.mean(errs))


def bench(name: str, overrides: dict, size, out: Path, adapt: bool) -> dict:
    from scslam.slam.run import run_slam

    row: dict = {"sequence": name}
    t0 = time.perf_counter()
    default = run_slam(config(overrides, size), out / name / "default", weights=SHIPPED, overwrite=True, adapt=adapt)
    row["default_s"] = time.perf_counter() - t0
    weights = Path(default.metrics["run"]["weights"])
    row["posenet_f2f"] = ate_of(default.metrics, "frame_to_frame")
    row["default_opt"] = ate_of(default.metrics, "optimised")
    row["frames"] = default.frames
    if default.adaptation:
        row["adaptation"] = {k: default.adaptation[k] for k in ("steps", "seconds", "photo_before", "photo_after")}
    for refine in ("none", "epipolar"):
        # the adapted weights of the default run (no second adaptation)
        res = run_slam(config(overrides, size, refine), out / name / refine, weights=weights, overwrite=True)
        row[refine] = ate_of(res.metrics, "optimised")
    from scslam.trajectory import read_kitti_poses

    row["straight"], row["still"] = baselines(read_kitti_poses(default.out_dir / "ground_truth.txt"))
    row["path_m"] = float(np.sum(np.linalg.norm(np.diff(read_kitti_poses(default.out_dir / "ground_truth.txt")[:, :3, 3],
                                                                axis=0), axis=1)))
    if name == "7scenes":
        root = Path(overrides["data.root"])
        row["abs_rel_shipped"] = depth_abs_rel(SHIPPED, root, size, row["frames"])
        if adapt:
            row["abs_rel_adapted"] = depth_abs_rel(weights, root, size, row["frames"])
    return row


def table(rows: list[dict], adapt: bool) -> str:
    head = ["sequence", "path", "PoseNet f2f", "default run, optimised", "refine=none", "refine=epipolar",
            "straight line", "standing still"]
    if adapt:
        head += ["adaptation + default run", "photometric loss"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"{r['sequence']} ({r['frames']} frames)", f"{r['path_m']:.1f} m"] + [
            f"{r[k]:.3f} m" for k in ("posenet_f2f", "default_opt", "none", "epipolar", "straight", "still")]
        if adapt:
            a = r.get("adaptation") or {}
            cells += [f"{r['default_s'] / 60:.1f} min ({a.get('steps')} steps)",
                      f"{a.get('photo_before', float('nan')):.4f} -> {a.get('photo_after', float('nan')):.4f}"]
        lines.append("| " + " | ".join(cells) + " |")
    for r in rows:
        if "abs_rel_shipped" in r:
            extra = f", adapted {r['abs_rel_adapted']:.3f}" if "abs_rel_adapted" in r else ""
            lines.append(f"\n{r['sequence']} depth abs_rel against the Kinect depth: shipped {r['abs_rel_shipped']:.3f}{extra}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--adapt", action="store_true", help="adapt the networks to each sequence first (scslam run --adapt)")
    ap.add_argument("--only", choices=["kitti06", "7scenes"], help="one sequence")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_real_video"), help="run folders (default: %(default)s)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    shared = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    import torch

    torch.set_num_threads(args.threads)
    rows = []
    for name, (overrides, size) in sequences(shared).items():
        if args.only and name != args.only:
            continue
        rows.append(bench(name, overrides, size if args.adapt else None, args.out / ("adapted" if args.adapt else "shipped"),
                          args.adapt))
        print(json.dumps(rows[-1]), flush=True)
    print(f"\n{cpu_model()}, {args.threads} threads, float32; ATE after 7-DoF alignment\n")
    print(table(rows, args.adapt))


if __name__ == "__main__":
    main()
