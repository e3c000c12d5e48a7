"""Every loop that the forward checks accept, verified the other way round as well: how often do
true and false loops of the shared real sequences pass it? (experiments/README.md, "Loops
verified both ways".)

    .venv/bin/python experiments/scripts/loops_both_ways.py --reuse DIR --out runs/loops_both_ways

Runs ``benchmarks/bench_real_slam.py`` with those arguments and ``--set loops.mutual=false``, with the
loop detector patched to verify each accepted loop back (the candidate's features into the
query's, PnP on the query's depth; all checks but depth and odometry, the rotation gap included)
and to record the verdict and the rotation between the two PnP poses; then prints, per run, the
accepted loops against the ground-truth revisits (0.3 m / 30 deg indoors, 3 m on KITTI).
"""

from __future__ import annotations

import json
import math
import runpy
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]

import scslam.app.run as run_module  # noqa: E402
from backend import loop_closure  # noqa: E402

RECORDS: list[dict] = []
CURRENT = {"out": ""}
POSED = ("few inliers", "low inlier ratio", "no matches", "few matches", "pnp failed")


def rot_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def patch() -> None:
    run_slam = run_module.run_slam

    def tagged(cfg, out, *args, **kwargs):  # which run the detector's records belong to
        CURRENT["out"] = str(Path(out).resolve())
        return run_slam(cfg, out, *args, **kwargs)

    run_module.run_slam = tagged
    forward = loop_closure.LoopDetector.add_keyframe

    def add_keyframe(self, index, image, depth, descriptor=None, pose=None, K=None):
        records = forward(self, index, image, depth, descriptor=descriptor, pose=pose, K=K)
        query = self._features[len(self._ids) - 1]
        for r in records:
            if r.T_i_j is None or r.reason in POSED:
                continue
            back = self._verifier.verify(r.j, r.i, r.score, query, self._features[self._ids.index(r.i)], None, None,
                                         self._Ks[-1])
            row = {"out": CURRENT["out"], "i": r.i, "j": r.j, "reverse": back.reason}
            if back.T_i_j is not None:
                row["rotation_between_deg"] = rot_deg(np.asarray(r.T_i_j)[:3, :3] @ np.asarray(back.T_i_j)[:3, :3])
            RECORDS.append(row)
        return records

    loop_closure.LoopDetector.add_keyframe = add_keyframe


def analyse(out: Path) -> None:
    for run in sorted(p.parent for p in out.glob("*/*/loops.json")):
        by_pair = {(r["i"], r["j"]): r for r in RECORDS if r["out"] == str(run.resolve())}
        gt = np.loadtxt(run / "ground_truth.txt").reshape(-1, 3, 4)
        G = np.tile(np.eye(4), (len(gt), 1, 1))
        G[:, :3, :] = gt
        radius = 3.0 if run.parent.name.startswith("kitti") else 0.3
        rows = []
        for loop in json.loads((run / "loops.json").read_text())["loops"]:
            if not loop["accepted"] or (loop["i"], loop["j"]) not in by_pair:
                continue
            T_gt = np.linalg.inv(G[loop["frame_i"]]) @ G[loop["frame_j"]]
            true = np.linalg.norm(T_gt[:3, 3]) <= radius and rot_deg(T_gt[:3, :3]) <= 30
            rows.append((true, by_pair[(loop["i"], loop["j"])]))
        if not rows:
            continue
        n_true = sum(t for t, _ in rows)
        back_true = sum(t and r["reverse"] == "accepted" for t, r in rows)
        back_false = sum((not t) and r["reverse"] == "accepted" for t, r in rows)
        gaps = [r.get("rotation_between_deg") for t, r in rows if t and r.get("rotation_between_deg") is not None]
        print(f"{run.parent.name}/{run.name}: accepted {len(rows)} ({n_true} true); verified back: true {back_true}, "
              f"false {back_false}; rotation between the two PnP poses, true loops: median "
              f"{np.median(gaps) if gaps else float('nan'):.2f}, max {max(gaps) if gaps else float('nan'):.2f} deg; "
              f"false loops: " + ", ".join(f"{r.get('rotation_between_deg', float('nan')):.2f} deg ({r['reverse']})"
                                           for t, r in rows if not t))


def run_patched_bench(args: list[str], patch, analyse) -> None:
    """``bench_real_slam.py`` with ``args`` after ``patch()``, then ``analyse(its --out folder)``
    (also when it fails part way)."""
    out = Path(args[args.index("--out") + 1]) if "--out" in args else REPO / "runs" / "bench_real_slam"
    patch()
    sys.argv = ["bench_real_slam.py", *args]
    try:
        runpy.run_path(str(REPO / "benchmarks" / "bench_real_slam.py"), run_name="__main__")
    finally:
        analyse(out)


def main() -> None:
    run_patched_bench([*sys.argv[1:], "--set", "loops.mutual=false"], patch, analyse)


if __name__ == "__main__":
    main()
