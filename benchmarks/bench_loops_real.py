"""Loop closure on real footage: the whole pipeline on the shared sequences, forwards and played back.

    python benchmarks/bench_loops_real.py                        # every shared sequence, both ways
    python benchmarks/bench_loops_real.py --only kitchen --set loops.exclude_recent=10
    python benchmarks/bench_loops_real.py --front-end ground_truth   # GT depth, drifting GT odometry

Each sequence runs through :class:`scslam.Slam` as ``scslam run`` would (its reader, the network
front end with the weights below, the loop detector at the input's own resolution), once as
recorded and once played forwards then backwards (:func:`scslam.datasets.played_back`: every
place is revisited on the way back). Weights: ``/work/adapted/7scenes.pth`` and
``/work/adapted/kitti06.pth`` where present (``--adapted DIR``), else the shipped weights.

Printed per run: keyframes, verified and accepted candidates; *revisit precision*: accepted loops
whose two frames are a ground-truth revisit (within ``--radius`` metres and ``--angle`` degrees,
7-Scenes' indoor scale: 0.3 m and 30 deg; KITTI: 10 m); *pose precision* and *recall* as
``metrics.json`` has them (:func:`scslam.evaluation.loops.loop_truth`: a loop is true when its pose is within
``eval.loop_truth_*`` of the truth; recall: keyframes with a revisit older than ``exclude_recent``
keyframes that got a true accepted loop); the rejection reasons; the detector's time.

Which sequence tuned what is listed in ``TUNED`` below and printed with the results: figures on
a sequence that tuned a setting are training figures.
"""

from __future__ import annotations

import argparse
import collections
import os
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: Which sequence chose which loop setting (the others are held out for it).
TUNED = {
    "loops.exclude_recent": "kitchen (its one revisit is 16 keyframes back)",
    "loops.orb_features": "kitchen (the revisit pair 330-495 with sensor depth)",
    "loops.max_baseline": "kitchen played back",
    "loops.descriptor": "kitchen (forward and played back)",
    "loops.loop_pose": "kitchen played back and the synthetic towns of bench_loop_closure.py (pnp, vetted by the "
                       "epipolar rotation: synthetic precision 1.000 against 0.987 with the epipolar pose)",
    "loops.min_parallax_deg": "kitchen (sensor-depth pairs 0-30 and the clip of tests/scslam/slam/test_loops_real.py)",
    "loops.max_rotation_gap_deg": "kitchen played back",
    "loops.epipolar_threshold": "kitchen played back (0.5 and 1.0 px gave the same figures there)",
}


def sequences(data: Path, adapted: Path) -> dict[str, tuple[list[str], Path | None]]:
    """name -> (``--set`` overrides, weights or None for the shipped ones)."""
    holo = data / "hololens"
    kitchen_w, kitti_w = adapted / "7scenes.pth", adapted / "kitti06.pth"
    return {
        "kitchen": (["data.kind=7scenes", f"data.root={data / '7scenes_redkitchen'}", "data.max_frames=500"],
                    kitchen_w if kitchen_w.is_file() else None),
        "hololens": (["data.kind=folder", f"data.root={holo / 'images'}", f"data.intrinsics={holo / 'camera.yaml'}",
                      f"data.ground_truth={holo / 'poses.txt'}"], None),
        "kitti06": (["data.kind=kitti_odometry", f"data.root={data / 'kitti_odometry'}", "data.sequence=06", "data.camera=0"],
                    kitti_w if kitti_w.is_file() else None),
    }


def run_one(overrides: list[str], weights: Path | None, played: bool, radius: float, angle: float) -> dict:
    """One pipeline run; returns the tallies."""
    from scslam import Slam
    from scslam.config import SHIPPED_WEIGHTS, load_config
    from scslam.datasets import open_from_config, played_back
    from scslam.evaluation.loops import loop_truth, revisit_pairs
    from scslam.slam.frontends import build_front_end

    cfg = load_config(overrides=overrides)
    if cfg.run.front_end == "network" and not cfg.run.weights:
        cfg.run.weights = str(weights if weights is not None else SHIPPED_WEIGHTS)
    cfg.tsdf.enabled = False
    seq = open_from_config(cfg.data)
    if played:
        seq = played_back(seq)
    gt = seq.gt_poses
    slam = Slam(build_front_end(cfg, seq), seq.K, config=cfg, size=seq.image_size)
    t0 = time.perf_counter()
    for position, frame in enumerate(seq):
        slam.add_frame(frame, position)
    result = slam.finish()
    seconds = time.perf_counter() - t0
    frames = [k.frame for k in result.keyframes]
    truth = loop_truth(result.loops, frames, gt, cfg.loops.exclude_recent, _scale(gt, result.opt),
                       cfg.eval.loop_truth_translation, cfg.eval.loop_truth_rotation_deg, radius)
    accepted = [r for r in result.loops if r.candidate.accepted]
    near = revisit_pairs(gt, [r.frame_i for r in accepted], [r.frame_j for r in accepted], radius, angle)
    return {
        "name": seq.name, "frames": len(seq), "keyframes": len(frames), "verified": len(result.loops),
        "accepted": len(accepted), "at_revisit": int(near.sum()), "truth": truth, "seconds": seconds,
        "reasons": collections.Counter(r.candidate.reason for r in result.loops),
        "off": [(r.frame_i, r.frame_j) for r, ok in zip(accepted, near) if not ok],
    }


def _scale(gt: np.ndarray, est: np.ndarray) -> float:
    """Metres per estimate unit: the Sim(3) alignment's scale of the optimised trajectory."""
    from scslam.evaluation.alignment import fit_alignment

    return float(fit_alignment(gt, est, "7dof").scale)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_data = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--data", type=Path, default=default_data)
    parser.add_argument("--adapted", type=Path, default=Path("/work/adapted"))
    parser.add_argument("--only", nargs="+", choices=("kitchen", "hololens", "kitti06"))
    parser.add_argument("--way", choices=("both", "forward", "played"), default="both")
    parser.add_argument("--front-end", choices=("network", "ground_truth"), default="network")
    parser.add_argument("--radius", type=float, default=0.0, help="revisit radius, metres (0: 0.3 indoors, 10 on KITTI)")
    parser.add_argument("--angle", type=float, default=30.0, help="revisit angle, degrees")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = parser.parse_args()
    print("tuned: " + "; ".join(f"{k} on {v}" for k, v in TUNED.items()))
    for name, (overrides, weights) in sequences(args.data, args.adapted).items():
        if args.only and name not in args.only:
            continue
        if not Path(overrides[1].split("=", 1)[1]).exists():
            print(f"{name}: data not found; skipped")
            continue
        radius = args.radius or (10.0 if name.startswith("kitti") else 0.3)
        for played in {"both": (False, True), "forward": (False,), "played": (True,)}[args.way]:
            extra = [f"run.front_end={args.front_end}"] + args.set
            r = run_one(overrides + extra, weights if args.front_end == "network" else None, played, radius, args.angle)
            t = r["truth"]
            prec = r["at_revisit"] / r["accepted"] if r["accepted"] else float("nan")
            recall = "n/a" if t.recall is None else f"{t.recall:.2f}"
            pose_p = "n/a" if t.precision is None else f"{t.precision:.2f}"
            print(f"{name}{' played back' if played else ''} ({r['frames']} frames, "
                  f"{(weights.name if weights else 'shipped weights') if args.front_end == 'network' else args.front_end}): "
                  f"{r['keyframes']} keyframes, verified {r['verified']}, accepted {r['accepted']}, at a revisit "
                  f"{r['at_revisit']} (precision {prec:.2f}, < {radius:g} m, < {args.angle:g} deg); pose precision "
                  f"{pose_p}, recall {recall} over {t.revisit_queries} keyframes with a revisit; {r['seconds']:.0f} s")
            print("  rejected: " + ", ".join(f"{n} {k}" for k, n in r["reasons"].most_common() if k != "accepted"))
            for fi, fj in r["off"]:
                print(f"  accepted away from a revisit: frames {fi}-{fj}")


if __name__ == "__main__":
    main()
