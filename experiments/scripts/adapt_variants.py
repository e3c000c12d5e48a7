"""Adaptation settings compared on one shared real sequence: adapt (``scslam.training.adapt``)
with ``--set adapt.KEY=VALUE`` overrides, then print the photometric loss before and after, the
seconds, PoseNet's chain ATE (7-DoF), the default run's optimised ATE (refine direct, loops on) and,
on 7-Scenes, depth abs_rel against the Kinect depth.

    .venv/bin/python experiments/scripts/adapt_variants.py --seq 7scenes --out /tmp/av/skip3 \
        --set adapt.skip=3 --set adapt.teacher_weight=0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "benchmarks"))


def sequence_config(name: str, sets: list[str]):
    """``(config, overrides, network size)`` of bench_real_video's sequence ``name`` with the
    ``SECTION.KEY=VALUE`` (YAML value) settings ``sets``."""
    import bench_real_video as brv
    import yaml

    shared = Path(brv.os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    overrides, size = brv.sequences(shared)[name]
    cfg = brv.config(overrides, size)
    for item in sets:
        dotted, value = item.split("=", 1)
        section, key = dotted.split(".")
        setattr(getattr(cfg, section), key, yaml.safe_load(value))
    return cfg, overrides, size


def main() -> None:
    import bench_real_video as brv

    from scslam.app.run import run_slam
    from scslam.training.adapt import adapt_weights

    p = argparse.ArgumentParser()
    p.add_argument("--seq", choices=["7scenes", "kitti06"], required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", default=[], help="adapt.KEY=VALUE (YAML value)")
    p.add_argument("--no-run", action="store_true", help="skip the default run")
    args = p.parse_args()
    cfg, overrides, size = sequence_config(args.seq, args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = adapt_weights(cfg, brv.SHIPPED, out / "adapted.pth", reuse=False,
                        stage=lambda line: print(f"[{time.perf_counter() - t0:6.1f} s] {line}", flush=True))
    row = {"settings": args.set, "seconds": round(time.perf_counter() - t0, 1), "photo_before": res.photo_before,
           "photo_after": res.photo_after, "phases": res.record["phases"], "notes": res.record["notes"]}
    if not args.no_run:
        run = run_slam(cfg, out / "run", weights=out / "adapted.pth", overwrite=True)
        row["posenet_f2f"] = brv.ate_of(run.metrics, "frame_to_frame")
        row["opt"] = brv.ate_of(run.metrics, "optimised")
        row["run_seconds"] = round(time.perf_counter() - t0 - row["seconds"], 1)
    if args.seq == "7scenes":
        row["abs_rel"] = brv.depth_abs_rel(out / "adapted.pth", Path(overrides["data.root"]), size, 500)
    print(json.dumps(row, indent=1, default=float))
    (out / "row.json").write_text(json.dumps(row, indent=1, default=float))


if __name__ == "__main__":
    main()
