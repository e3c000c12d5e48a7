"""Loop-closure precision and recall on real 7-Scenes redkitchen frames, and its cost per keyframe.

    python benchmarks/bench_loop_closure.py                # keyframes every 5th frame
    python benchmarks/bench_loop_closure.py --step 10 --exclude 10

Keyframes (colour, metric sensor depth) stream into ``LoopDetector`` with the default
``LoopClosureConfig`` (``--exclude`` sets ``exclude_recent``). Ground truth comes from the poses:

- an accepted loop is true when its PnP pose is within ``--max-deg`` degrees and ``--max-m`` metres
  of the ground-truth relative pose (7-Scenes colour and depth are not registered, which biases
  colour-based PnP by a few degrees on wide baselines; false loops are off by 12-20 degrees);
- a query has a revisit when some keyframe outside the excluded window sees the same surfaces:
  at least ``--min-overlap`` of a grid of its depth lands in the query with a matching depth.

Printed: verified and accepted candidates, precision (true / accepted), recall (queries with a
true accepted loop / queries with a revisit), and the median time of ``add_keyframe`` (ORB,
retrieval, verification of up to ``num_candidates`` candidates).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from backend.loop_closure import LoopClosureConfig, LoopDetector  # noqa: E402

K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])


def load(folder: Path, i: int):
    bgr = cv2.imread(str(folder / f"frame-{i:06d}.color.jpg"), cv2.IMREAD_COLOR)
    raw = cv2.imread(str(folder / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
    depth = raw.astype(np.float32) / 1000.0
    depth[(raw == 0) | (raw == 65535)] = 0.0
    return (
        cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
        depth,
        np.loadtxt(folder / f"frame-{i:06d}.pose.txt"),
    )


def overlap(di: np.ndarray, dj: np.ndarray, T_j_i: np.ndarray) -> float:
    v, u = np.mgrid[4:480:16, 4:640:16]
    z = di[v, u]
    keep = z > 0
    u, v, z = u[keep], v[keep], z[keep]
    P = np.stack([(u - 320) / 585 * z, (v - 240) / 585 * z, z])
    Q = T_j_i[:3, :3] @ P + T_j_i[:3, 3:4]
    front = Q[2] > 0.1
    uq = 585 * Q[0] / np.where(front, Q[2], 1) + 320
    vq = 585 * Q[1] / np.where(front, Q[2], 1) + 240
    ok = front & (uq >= 0) & (uq < 640) & (vq >= 0) & (vq < 480)
    dq = np.zeros_like(z)
    dq[ok] = dj[vq[ok].astype(int), uq[ok].astype(int)]
    ok &= (dq > 0) & (np.abs(dq - Q[2]) < 0.05 + 0.05 * Q[2])
    return float(ok.mean()) if ok.size else 0.0


def pose_error(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(T_ref) @ T
    return float(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))), float(
        np.linalg.norm(E[:3, 3])
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_data = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--data", type=Path, default=default_data / "7scenes_redkitchen")
    parser.add_argument("--step", type=int, default=5)
    parser.add_argument("--exclude", type=int, default=20)
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--max-deg", type=float, default=10.0)
    parser.add_argument("--max-m", type=float, default=0.3)
    parser.add_argument("--min-overlap", type=float, default=0.3)
    parser.add_argument("--separation", type=int, default=LoopClosureConfig().candidate_separation)
    args = parser.parse_args()
    if not args.data.is_dir():
        sys.exit(f"{args.data}: 7-Scenes folder not found (set --data or SCSLAM_SHARED_DATA)")

    ids = list(range(0, args.frames, args.step))
    frames = {i: load(args.data, i) for i in ids}
    config = LoopClosureConfig(exclude_recent=args.exclude, candidate_separation=args.separation)
    detector = LoopDetector(K, config)
    times, verified, accepted, true_queries = [], 0, 0, set()
    true_loops = 0
    for j in ids:
        img, depth, _ = frames[j]
        t = time.perf_counter()
        records = detector.add_keyframe(j, img, depth)
        times.append(time.perf_counter() - t)
        verified += len(records)
        for r in records:
            if not r.accepted:
                continue
            accepted += 1
            T_gt = np.linalg.inv(frames[r.i][2]) @ frames[j][2]
            rot, trans = pose_error(r.T_i_j, T_gt)
            if rot < args.max_deg and trans < args.max_m:
                true_loops += 1
                true_queries.add(j)
    with_revisit = 0
    for n, j in enumerate(ids):
        _, dj, Tj = frames[j]
        for i in ids[: max(0, n - args.exclude)]:
            _, di, Ti = frames[i]
            if overlap(di, dj, np.linalg.inv(Tj) @ Ti) >= args.min_overlap:
                with_revisit += 1
                break
    precision = true_loops / accepted if accepted else float("nan")
    recall = len(true_queries) / with_revisit if with_revisit else float("nan")
    print(f"{len(ids)} keyframes (every {args.step}th frame), exclude_recent {args.exclude}")
    print(f"verified {verified} candidates, accepted {accepted}, true {true_loops}")
    print(
        f"precision {precision:.3f}  recall {recall:.3f} ({len(true_queries)} of {with_revisit} "
        f"queries with a revisit)"
    )
    print(
        f"add_keyframe median {statistics.median(times) * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms "
        f"(640x480, {config.orb_features} ORB features, {config.num_candidates} candidates); "
        f"load average {os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
