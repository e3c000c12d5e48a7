"""Frame-to-frame odometry, depth and scale consistency of trained weights on synthetic KITTI paths.

The evaluation of the ``configs/train_synth.yaml`` experiment: for each weights file and each
validation sequence rendered by ``scslam train`` (``train.root``, KITTI odometry layout), the
pose network is chained frame to frame as in the paper (``T_w,t+1 = T_w,t inv(T_t+1,t)``, fp32
or with ``--bf16`` bf16 autocast, batch 8) and scored against the rendered ground truth after 7-DoF alignment: KITTI t_err / r_err,
ATE, and the spread of the per-window scale factor (windows of 100 frames, the paper's
scale-consistency claim). Depth: Eigen metrics with median scaling on every ``--depth-every``-th
frame against the rendered depth (capped at 80 m).

    .venv/bin/python experiments/scripts/eval_synth_odometry.py \\
        --weights with_gc=runs/train_synth_224x64/best.pth \\
        --weights without_gc=runs/train_synth_224x64_nogc/best.pth \\
        --out runs/eval_synth

Prints one table row per (weights, sequence) and writes ``results.json``, the f2f trajectories
(KITTI format), top views and a plot of the window scales under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

from frontend.inference import DepthPredictor, PosePredictor  # noqa: E402
from scslam.cli import parse_size  # noqa: E402
from scslam.datasets import open_sequence  # noqa: E402
from scslam.evaluation import compute_depth_errors, evaluate_odometry, plot_trajectories_top_view  # noqa: E402
from scslam.evaluation.trajectory_metrics import window_scale_factors  # noqa: E402
from scslam.slam.frontends import read_depth_png  # noqa: E402
from scslam.training import chain_relative as chain  # noqa: E402
from scslam.trajectory import write_kitti_poses  # noqa: E402


def evaluate(label: str, weights: Path, root: Path, seq_name: str, args) -> dict:
    engine = {"engine": args.engine, "precision": args.precision}
    pose = PosePredictor.from_weights(weights, size=args.size, bf16=args.bf16, batch_size=8, **engine)
    size = pose.size
    seq = open_sequence("kitti_odometry", root, seq_name, camera=2, size=size)
    gt = seq.gt_poses
    if gt is None:
        raise SystemExit(f"{root}/poses/{seq_name}.txt: ground truth needed")
    t0 = time.perf_counter()
    images = [f.image for f in seq]
    rel = pose.predict_sequence(images)
    est = chain(rel)
    t_pose = time.perf_counter() - t0
    rep = evaluate_odometry(gt, est, align="7dof", name=f"{label} {seq_name}")
    scales = window_scale_factors(gt, est, window=args.window)

    depth = DepthPredictor.from_weights(weights, size=size, bf16=args.bf16, batch_size=8, **engine)
    depth_dir = root / "sequences" / seq_name / "depth_2"
    idx = list(range(0, len(seq), args.depth_every))
    preds = depth.predict([images[i] for i in idx])
    errs = []
    for i, p in zip(idx, preds):
        g = read_depth_png(depth_dir / f"{seq[i].name}.png")
        errs.append(compute_depth_errors(g, p, max_depth=80.0, name=f"{seq_name}/{i}").errors)
    abs_rel = float(np.mean([e.abs_rel for e in errs]))
    a1 = float(np.mean([e.a1 for e in errs]))

    out = Path(args.out) / label
    out.mkdir(parents=True, exist_ok=True)
    write_kitti_poses(out / f"{seq_name}_f2f.txt", est)
    plot_trajectories_top_view(out / f"{seq_name}_top_view.png", gt, {f"f2f ({label})": rep.est_poses},
                               title=f"synthetic {seq_name}: frame-to-frame, 7-DoF aligned")
    return {
        "label": label, "weights": str(weights), "sequence": seq_name, "frames": len(seq),
        "size": list(size), "t_err_pct": rep.kitti.t_err, "r_err_deg_per_100m": rep.kitti.r_err,
        "ate_m": rep.ate.rmse, "scale": scales.to_dict(), "depth_abs_rel": abs_rel, "depth_a1": a1,
        "depth_frames": len(idx), "pose_seconds": t_pose, "bf16": bool(args.bf16),
    }


def plot_scales(results: list[dict], seq_name: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 3.2), dpi=120)
    for r in results:
        if r["sequence"] != seq_name:
            continue
        s = np.asarray(r["scale"]["scales"])
        ax.plot(np.asarray(r["scale"]["starts"]) + r["scale"]["window"] / 2, s / s.mean(), marker="o",
                markersize=3, label=f"{r['label']} (spread {100 * r['scale']['spread_cv']:.1f}%)")
    ax.axhline(1.0, color="black", linewidth=0.6)
    ax.set_xlabel("frame")
    ax.set_ylabel("window scale / mean")
    ax.set_title(f"synthetic {seq_name}: scale of the f2f odometry per {results[0]['scale']['window']} frames")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", action="append", required=True, metavar="LABEL=FILE")
    ap.add_argument("--root", default="runs/synth_kitti_224x64", help="train.root of the experiment")
    ap.add_argument("--sequences", nargs="+", default=["09", "10"])
    ap.add_argument("--window", type=int, default=100, help="frames per scale window")
    ap.add_argument("--depth-every", type=int, default=10, help="score the depth of every n-th frame")
    ap.add_argument("--out", default="runs/eval_synth")
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast for both networks (default fp32)")
    ap.add_argument("--engine", default="auto", choices=("auto", "torch", "openvino"),
                    help="inference engine (runtime.engine; auto: OpenVINO on a CPU)")
    ap.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16", "int8"),
                    help="inference precision (runtime.precision; auto follows --bf16)")
    ap.add_argument("--size", type=parse_size, default=None, metavar="WxH",
                    help="run both networks at this size (default: the size the weights were trained at)")
    ap.add_argument("--figure", default="", help="also write the window-scale plot of the first sequence here")
    args = ap.parse_args()
    root = Path(args.root)
    results = []
    print(f"{'weights':<14} {'seq':>4} {'t_err %':>8} {'r_err':>8} {'ATE m':>8} {'scale CV %':>10} "
          f"{'max/min':>8} {'abs_rel':>8} {'a1':>6}")
    for item in args.weights:
        label, _, path = item.partition("=")
        if not path:
            raise SystemExit(f"--weights {item!r}: expected LABEL=FILE")
        for s in args.sequences:
            r = evaluate(label, Path(path), root, s, args)
            results.append(r)
            print(f"{label:<14} {s:>4} {r['t_err_pct']:8.2f} {r['r_err_deg_per_100m']:8.3f} {r['ate_m']:8.2f} "
                  f"{100 * r['scale']['spread_cv']:10.2f} {r['scale']['max_over_min']:8.3f} "
                  f"{r['depth_abs_rel']:8.4f} {r['depth_a1']:6.3f}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    plot_scales(results, args.sequences[0], out / f"scales_{args.sequences[0]}.png")
    if args.figure:
        plot_scales(results, args.sequences[0], Path(args.figure))
    print(f"r_err in deg/100 m; ATE after 7-DoF alignment; written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
