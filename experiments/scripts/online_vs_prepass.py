"""Online adaptation during tracking against the pre-pass, on one shared real sequence.

Online: the sequence is tracked in chunks of ``--chunk`` frames; before each chunk the networks
adapt (``scslam.training.adapt.adapt_weights``, continuing from the last chunk's weights) on all
frames seen so far, with an equal share of the pre-pass's step budget, and PoseNet's relative poses
of the chunk come from the weights of that moment (the first chunk: the source weights). The
pre-pass adapts once on the whole sequence with the whole budget first. Both PoseNet chains are
scored (ATE after 7-DoF alignment) on the same frames; the pre-pass's from its own adapted weights
(``--prepass W`` reuses a file adapted with the same settings).

    .venv/bin/python experiments/scripts/online_vs_prepass.py --seq 7scenes --out /tmp/ovp \
        [--set adapt.skip=3] [--prepass /tmp/av/s7/adapted.pth]
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def relative_poses(weights: Path, images: list, size) -> np.ndarray:
    from frontend.inference import PosePredictor

    return PosePredictor.from_weights(weights, size=tuple(size), batch_size=8, bf16=False).predict_sequence(images)


def chain(rel: np.ndarray) -> np.ndarray:
    T = [np.eye(4)]
    for M in rel:
        T.append(T[-1] @ np.linalg.inv(M))
    return np.stack(T)


def main() -> None:
    import bench_real_video as brv
    from adapt_variants import sequence_config

    from scslam.datasets import open_from_config
    from scslam.evaluation.trajectory_metrics import absolute_trajectory_error
    from scslam.training.adapt import adapt_weights

    p = argparse.ArgumentParser()
    p.add_argument("--seq", choices=["7scenes", "kitti06"], required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--chunk", type=int, default=100)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--prepass", default="")
    args = p.parse_args()
    cfg, _, size = sequence_config(args.seq, args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    size = size or [224, 64]
    seq_cfg = copy.deepcopy(cfg.data)
    seq_cfg.width, seq_cfg.height = size
    seq = open_from_config(seq_cfg)
    images = [f.image for f in seq]
    gt = np.asarray(seq.gt_poses)
    n = len(images)
    chunks = list(range(0, n - 1, args.chunk))
    say = lambda line: print(line, flush=True)

    # online
    t0 = time.perf_counter()
    weights, rel = brv.SHIPPED, []
    per_chunk = max(1, round(cfg.adapt.steps / max(1, len(chunks) - 1)))
    for c, start in enumerate(chunks):
        stop = min(n, start + args.chunk + 1)
        if c > 0:
            step_cfg = copy.deepcopy(cfg)
            step_cfg.data.max_frames = start + 1
            step_cfg.adapt.steps = per_chunk
            res = adapt_weights(step_cfg, weights, out / f"online_{c}.pth", reuse=False, stage=say)
            weights = res.weights
        rel.append(relative_poses(weights, images[start:stop], size))
    online_s = time.perf_counter() - t0
    online = absolute_trajectory_error(gt, chain(np.concatenate(rel))).rmse

    # pre-pass
    t0 = time.perf_counter()
    pre_w = Path(args.prepass) if args.prepass else adapt_weights(cfg, brv.SHIPPED, out / "prepass.pth", reuse=False,
                                                                  stage=say).weights
    prepass_s = time.perf_counter() - t0
    prepass = absolute_trajectory_error(gt, chain(relative_poses(pre_w, images, size))).rmse
    shipped = absolute_trajectory_error(gt, chain(relative_poses(brv.SHIPPED, images, size))).rmse
    row = {"settings": args.set, "chunk": args.chunk, "steps": cfg.adapt.steps, "shipped_posenet": shipped,
           "online_posenet": online, "online_s": round(online_s, 1), "prepass_posenet": prepass,
           "prepass_s": round(prepass_s, 1)}
    print(json.dumps(row, indent=1))
    (out / "row.json").write_text(json.dumps(row, indent=1))


if __name__ == "__main__":
    main()
