"""Measure the label-free judge (scslam.training.judge) against the labels: for each weights file,
the judge's score on the held-back blocks of a shared real sequence, and the ATE of the same
blocks tracked alone (7-DoF per block, the mean over blocks) and, given a run folder, the whole
run's ATE.

    .venv/bin/python experiments/scripts/judge_check.py 7scenes W1.pth[@160x128] W2.pth ...

A weights file runs at its training size unless ``@WxH`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))


def main() -> None:
    from bench_real_video import config, sequences

    from frontend.networks.checkpoints import load_depth_net, load_pose_net
    from scslam.datasets import open_from_config
    from scslam.evaluation import evaluate_odometry
    from scslam.training import judge
    from scslam.training.sources import InMemory

    ap = argparse.ArgumentParser()
    ap.add_argument("sequence")
    ap.add_argument("weights", nargs="+")
    ap.add_argument("--gap", type=int, default=None)
    ap.add_argument("--refine", default=None, help="tracker.refine for the blocks (default: the default's)")
    args = ap.parse_args()
    shared = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    overrides, _ = sequences(shared)[args.sequence]
    cfg = config(overrides, None, refine=args.refine)
    seq = open_from_config(cfg.data)
    native_cfg = config({**overrides, "data.width": 0, "data.height": 0}, None)
    native = open_from_config(native_cfg.data)
    blocks = judge.holdout_blocks(len(seq))
    t0 = time.perf_counter()
    frames = {i: native[i].image for b in blocks for i in b}
    ref, gap = judge.epipolar_reference(frames, native.K, blocks, args.gap)
    print(f"{args.sequence}: {len(seq)} frames at {seq.image_size}, blocks {[(b.start, b.stop) for b in blocks]}, "
          f"gap {gap}, {len(ref)} pairs ({sum(p.t is not None for p in ref)} with direction), "
          f"median inliers {np.median([p.inliers for p in ref]):.0f}, parallax {np.median([p.parallax_px for p in ref]):.1f} px, "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    gt = seq.gt_poses
    # the reference against the ground truth itself
    gt_poses = {i: gt[i] for b in blocks for i in b}
    print("ground truth:", judge.score_poses(gt_poses, ref).as_dict(), flush=True)
    source = InMemory(seq)
    for spec in args.weights:
        path, _, size = spec.partition("@")
        depth_net, meta = load_depth_net(path)
        pose_net, _ = load_pose_net(path)
        size = tuple(int(v) for v in size.split("x")) if size else (int(meta["width"]), int(meta["height"]))
        t0 = time.perf_counter()
        fe = judge.network_front_end(depth_net, pose_net, size, max(1, cfg.tracker.window))
        poses = judge.track_blocks(cfg, source, blocks, fe, seq.image_size, native)
        score = judge.score_poses(poses, ref)
        ates = []
        for b in blocks:
            est = np.stack([poses[i] for i in b])
            ates.append(evaluate_odometry(gt[list(b)], est, align="7dof", lengths=(1e9,), step=len(b)).ate.rmse)
        print(json.dumps({"weights": spec, "size": size, **score.as_dict(), "block_ate": round(float(np.mean(ates)), 4),
                          "seconds": round(time.perf_counter() - t0, 1)}), flush=True)


if __name__ == "__main__":
    main()
