"""Optimisation time of the pose graph for 1,000, 5,000 and 20,000 keyframes with 1% loop edges.

    python benchmarks/bench_pose_graph.py                 # sizes 1000, 5000 and 20000, 5 runs each
    python benchmarks/bench_pose_graph.py --sizes 1000 --runs 3

The trajectory is synthetic and seeded: a path that winds around a 100 m square several times
(so revisits exist), 1 m per keyframe, odometry with white noise plus a yaw bias (drift; the
default ~3 deg/100 m is the rotation error the SC-Depth paper reports for its odometry), and loop
edges between revisited places (1% of the keyframes, i.e. 10, 50 and 200 loops). Per size it prints:

- batch LM (Huber loops) and batch GNC (the default optimiser): median wall time of
  ``PoseGraph.optimize()`` over ``--runs`` fresh graphs, with the iterations and the ATE of the
  result (metres, after a rigid alignment) next to the drifted ATE;
- iSAM2: the median time of one incremental ``update()`` after an odometry-only keyframe, and
  after a keyframe that brings a loop edge, measured while the graph grows from empty to the
  full size (the whole stream's total is printed too), then the final batch ``optimize()`` that
  starts from the iSAM2 estimate, as a pipeline would run it.

A batch solve from the raw odometry chain can stall in a local minimum when the accumulated
rotation drift is large (try ``--yaw-bias 0.002``); solving incrementally first avoids that.

Times include building the gtsam factors and reading the estimate back to numpy, as a caller
sees them. The load average is printed because other processes on the cores change the figures.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from importlib import metadata
from pathlib import Path

import gtsam
import numpy as np

REPO = Path(__file__).resolve().parents[1]

from backend.pose_graph import PoseGraph, PoseGraphConfig  # noqa: E402

ODO_SIGMAS = (0.004, 0.004, 0.004, 0.03, 0.03, 0.03)
LOOP_SIGMAS = (0.01, 0.01, 0.01, 0.1, 0.1, 0.1)


def trajectory(n: int) -> np.ndarray:
    """(n, 4, 4) poses winding around a 100 m square, one lap per 400 keyframes, with a
    sideways weave so laps do not coincide exactly."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    perimeter = 400.0
    for k in range(n):
        s = (k * 1.0) % perimeter  # 1 m per keyframe
        side, u = divmod(s, 100.0)
        corners = np.array([[0, 0], [100, 0], [100, 100], [0, 100], [0, 0]], dtype=float)
        a, b = corners[int(side)], corners[int(side) + 1]
        xy = a + (b - a) * (u / 100.0)
        heading = np.arctan2(*(b - a)[::-1])
        offset = 2.0 * np.sin(2 * np.pi * k / 97.0)
        xy = xy + offset * np.array([-np.sin(heading), np.cos(heading)])
        poses[k, :3, :3] = gtsam.Rot3.Yaw(heading).matrix()
        poses[k, :2, 3] = xy
    return poses


def problem(n: int, yaw_bias: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    gt = trajectory(n)
    odometry = []
    for k in range(n - 1):
        noise = np.r_[rng.normal(0, 0.002, 3) + (0, 0, yaw_bias), rng.normal(0, 0.02, 3)]
        odometry.append(np.linalg.inv(gt[k]) @ gt[k + 1] @ gtsam.Pose3.Expmap(noise).matrix())
    drifted = [np.eye(4) @ gt[0]]
    for T in odometry:
        drifted.append(drifted[-1] @ T)
    pos = gt[:, :3, 3]
    loops = []
    wanted = max(1, n // 100)
    queries = rng.permutation(np.arange(450, n))
    for j in queries:
        d = np.linalg.norm(pos[: j - 300] - pos[j], axis=1)
        if d.size and d.min() < 3.0:
            i = int(np.argmin(d))
            noise = np.r_[rng.normal(0, 0.005, 3), rng.normal(0, 0.05, 3)]
            loops.append(
                (i, int(j), np.linalg.inv(gt[i]) @ gt[j] @ gtsam.Pose3.Expmap(noise).matrix())
            )
        if len(loops) == wanted:
            break
    return gt, odometry, drifted, loops


def ate(est: dict[int, np.ndarray] | list, gt: np.ndarray) -> float:
    P = np.array([est[k][:3, 3] for k in range(len(gt))])
    Q = gt[:, :3, 3]
    mp, mq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((Q - mq).T @ (P - mp))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return float(np.sqrt((((P - mp) @ R.T + mq - Q) ** 2).sum(1).mean()))


def build(config: PoseGraphConfig, odometry, drifted, loops) -> PoseGraph:
    g = PoseGraph(config)
    for k, T in enumerate(drifted):
        g.add_keyframe(k, T)
    for k, T in enumerate(odometry):
        g.add_odometry(k, k + 1, T)
    for i, j, T in loops:
        g.add_loop(i, j, T)
    return g


def bench_batch(name: str, config: PoseGraphConfig, data, runs: int) -> None:
    gt, odometry, drifted, loops = data
    times, result, graph = [], None, None
    for _ in range(runs):
        graph = build(config, odometry, drifted, loops)
        t = time.perf_counter()
        result = graph.optimize()
        times.append(time.perf_counter() - t)
    s = graph.summary
    print(
        f"  batch {name:<4} median {statistics.median(times) * 1e3:8.1f} ms "
        f"(min {min(times) * 1e3:.1f}, max {max(times) * 1e3:.1f}; iterations {s.iterations}); "
        f"ATE {ate(result, gt):.2f} m"
    )


def bench_isam2(config: PoseGraphConfig, data) -> None:
    gt, odometry, drifted, loops = data
    by_query: dict[int, list] = {}
    for i, j, T in loops:
        by_query.setdefault(j, []).append((i, T))
    g = PoseGraph(config)
    plain, closing = [], []
    start = time.perf_counter()
    for k in range(len(gt)):
        g.add_keyframe(k, drifted[0] if k == 0 else None)
        if k:
            g.add_odometry(k - 1, k, odometry[k - 1])
        for i, T in by_query.get(k, []):
            g.add_loop(i, k, T)
        t = time.perf_counter()
        est = g.update()
        (closing if k in by_query else plain).append(time.perf_counter() - t)
    total = time.perf_counter() - start
    tail = plain[-100:]
    t = time.perf_counter()
    final = g.optimize()
    polish = time.perf_counter() - t
    print(
        f"  iSAM2 update: median {statistics.median(plain) * 1e3:.2f} ms per odometry keyframe "
        f"(last 100: {statistics.median(tail) * 1e3:.2f} ms), "
        f"{statistics.median(closing) * 1e3:.1f} ms per loop keyframe (max {max(closing) * 1e3:.1f}); "
        f"whole stream {total:.1f} s; ATE {ate(est, gt):.2f} m"
    )
    print(
        f"  then batch {g.config.optimizer.upper()} from the iSAM2 estimate: {polish * 1e3:.1f} ms; "
        f"ATE {ate(final, gt):.2f} m"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 20000])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument(
        "--yaw-bias",
        type=float,
        default=0.0005,
        help="odometry yaw bias per keyframe (rad; 1 m per keyframe, so 0.0005 is ~3 deg/100 m)",
    )
    args = parser.parse_args()
    print(f"{platform.machine()}, {os.cpu_count()} cores, gtsam {metadata.version('gtsam')}")
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    for n in args.sizes:
        data = problem(n, args.yaw_bias)
        gt, _, drifted, loops = data
        print(
            f"{n} keyframes, {len(loops)} loop edges; yaw bias {args.yaw_bias} rad per keyframe; "
            f"drifted ATE {ate(drifted, gt):.2f} m"
        )
        common = dict(odometry_sigmas=ODO_SIGMAS, loop_sigmas=LOOP_SIGMAS)
        bench_batch("LM", PoseGraphConfig(optimizer="lm", **common), data, args.runs)
        bench_batch("GNC", PoseGraphConfig(optimizer="gnc", **common), data, args.runs)
        bench_isam2(PoseGraphConfig(**common), data)
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
