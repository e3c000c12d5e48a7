"""One adaptation of a shared real sequence (the product's recipe), with the judge's every verdict
checked against the labels: for each state the judge scores (the source weights at their size and
at the adaptation's, after every phase) the labelled ATE of the same held-back blocks (7-DoF per
block, mean over blocks) and the mean depth abs_rel of the held-back frames where the sequence has
depth. Writes ``OUT/judged.jsonl`` (one line per verdict) and the adapted weights.

    .venv/bin/python experiments/scripts/adapt_judged.py 7scenes --out runs/judged/7scenes [--set adapt.steps=150]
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
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"


def main() -> None:
    from bench_real_video import config, sequences

    from scslam.datasets import open_from_config
    from scslam.evaluation import evaluate_odometry
    from scslam.training import adapt as adapt_module
    from scslam.training import judge

    ap = argparse.ArgumentParser()
    ap.add_argument("sequence")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--set", action="append", default=[], help="section.key=value (numbers only)")
    args = ap.parse_args()
    shared = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    overrides, _ = sequences(shared)[args.sequence]
    cfg = config(overrides, None)
    for item in args.set:
        key, value = item.split("=", 1)
        section, name = key.split(".")
        old = getattr(getattr(cfg, section), name)
        setattr(getattr(cfg, section), name, type(old)(value) if not isinstance(old, str) else value)
    seq = open_from_config(cfg.data)
    gt = seq.gt_poses
    args.out.mkdir(parents=True, exist_ok=True)
    log = open(args.out / "judged.jsonl", "w")
    real_track = judge.track_blocks
    last: dict = {}

    def tracked(cfg_, frames, blocks, front_end, size):
        poses = real_track(cfg_, frames, blocks, front_end, size)
        ates = []
        for b in blocks:
            est = np.stack([poses[i] for i in b])
            ates.append(evaluate_odometry(gt[list(b)], est, align="7dof", lengths=(1e9,), step=len(b)).ate.rmse)
        last["block_ate"] = float(np.mean(ates))
        last["network_size"] = list(front_end.network_size)
        return poses

    judge.track_blocks = tracked
    real_score = adapt_module._Adaptation.trajectory_score

    def scored(self, *a, **k):
        score = real_score(self, *a, **k)
        nets = (self.depth_net, self.pose_net) if not a else a[:2]
        size = (k.get("size") or (a[2] if len(a) > 2 else None)) or self.size
        was = [n.training for n in nets]
        fe = judge.network_front_end(*nets, tuple(size), max(1, self.cfg.tracker.window))
        whole = real_track(self.cfg, self.source, [range(len(self.source))], fe, self.size)  # the run, no map
        for n, m in zip(nets, was):
            n.train(m)
        poses = np.stack([whole[i] for i in range(len(self.source))])
        last["run_ate"] = evaluate_odometry(gt, poses, align="7dof", lengths=(1e9,), step=len(gt)).ate.rmse
        phase = self.phases[-1]["name"] if self.phases else "start"
        line = {"after": phase, "phases": len(self.phases), **score.as_dict(), **last,
                "t": round(time.perf_counter() - t0, 1)}
        log.write(json.dumps(line) + "\n")
        log.flush()
        print("JUDGED", json.dumps(line), flush=True)
        return score

    adapt_module._Adaptation.trajectory_score = scored
    t0 = time.perf_counter()
    res = adapt_module.adapt_weights(cfg, SHIPPED, args.out / "adapted.pth", work_dir=args.out / "adapt",
                                     reuse=False, stage=lambda line: print(line, flush=True))
    print("notes:", *res.warnings, sep="\n  ")
    print(json.dumps({"judge": res.record.get("judge"), "source_kept": res.record.get("source_kept"),
                      "phases": [{k: p.get(k) for k in ("name", "teacher", "kept", "photo_before", "photo_after",
                                                         "seconds")} for p in res.record["phases"]],
                      "seconds": res.seconds}, indent=1))


if __name__ == "__main__":
    main()
