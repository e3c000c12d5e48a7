"""What the frame loop costs outside the networks, stage by stage, in CPU time; code versions side by side.

    .venv/bin/python benchmarks/bench_frame_loop.py                                   # 416x128 and 832x256, 300 frames, 2 rounds
    .venv/bin/python benchmarks/bench_frame_loop.py --sizes 832x256 --frames 150 --rounds 1   # a quick look
    .venv/bin/python benchmarks/bench_frame_loop.py --checkout /tmp/before --checkout .       # before / after a change
    .venv/bin/python benchmarks/bench_frame_loop.py --set runtime.trim_memory=false          # with overrides

Each measurement is one :func:`scslam.run_slam` (configs/default.yaml: refinement, loop closure,
TSDF, mesh, evaluation, report) in a fresh process, on the frames of
``benchmarks/bench_official_vo.py`` (the shared KITTI 06 frames played back and forth, the
shipped weights in the official layout, run at the measured size). ``--checkout`` names source
trees whose code is measured (``PYTHONPATH`` and working folder set to it; e.g. ``git worktree
add /tmp/before HEAD~3``); every round runs each of them in turn, so all see the same machine
load, and figures are medians over the rounds.

Printed per stage (:data:`scslam.slam.timing.STAGES`; ``refine`` is the part of ``tracker`` spent
in the pose refinement), milliseconds per frame: the stage's wall-clock time, as the run's
timings give it, and the main thread's CPU time in it (``time.thread_time``). On a machine that
other work shares, wall-clock stages stretch with the load while CPU time stays close to the
work done; the CPU time misses what a stage hands to other threads (the networks' engine threads,
Open3D's), so read it for the stages that compute on the main thread: tracker, refine, memory,
graph, map (partly), write, report, setup. ``loops work`` is the loop detector on its background
thread (wall). Also printed: the process's CPU time per frame (all threads), its minor page
faults per frame, the load average, and whether the optimised trajectories of the versions are
the same bytes.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: Printed rows: label -> stage key.
ROWS = {"read (wait)": "read", "pose net": "pose_net", "depth net": "depth_net", "tracker": "tracker",
        "  of it refine": "refine", "memory (heap trim)": "memory", "loops (wait)": "loops", "graph": "graph",
        "TSDF+mesh": "map", "write": "write", "report": "report", "setup": "setup"}


def child(spec: dict) -> dict:
    """One run with the code on ``sys.path`` (the checkout), timed per stage in wall and CPU time."""
    import resource

    import torch

    from scslam.slam import timing

    cpu: dict[str, float] = {}
    wall_stage = timing.StageTimer.stage

    @contextlib.contextmanager
    def stage(self, *names, minus=None):  # the run's own stage timer, plus the main thread's CPU time
        t0, before = time.thread_time(), cpu.get(minus, 0.0) if minus else 0.0
        try:
            with wall_stage(self, *names, minus=minus):
                yield
        finally:
            dt = time.thread_time() - t0 - ((cpu.get(minus, 0.0) - before) if minus else 0.0)
            for name in names:
                cpu[name] = cpu.get(name, 0.0) + dt

    timing.StageTimer.stage = stage
    from scslam.app.run import run_slam
    from scslam.config import load_config
    from scslam.slam.frontends import network_front_end

    cfg = load_config([], spec["overrides"])
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", spec["root"], "06", 0
    cfg.data.width, cfg.data.height = spec["size"]
    cfg.run.weights, cfg.run.pose_weights, cfg.run.front_end = spec["depth"], spec["pose"], "network"
    cfg.run.network_size = list(spec["size"])
    cfg.runtime.threads = spec["threads"]
    torch.set_num_threads(spec["threads"])
    c0 = time.process_time()
    front = network_front_end(cfg, tuple(spec["size"]), "cpu")
    with tempfile.TemporaryDirectory() as tmp:
        res = run_slam(cfg, Path(tmp) / "run", front_end=front)
        digest = hashlib.md5((Path(tmp) / "run" / "trajectory_opt.txt").read_bytes()).hexdigest()
    n = res.frames
    return {"frames": n, "keyframes": res.keyframes, "wall": {k: v / n for k, v in res.timings.items()},
            "cpu": {k: v / n for k, v in cpu.items()}, "process_cpu": (time.process_time() - c0) / n,
            "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt / n, "trajectory": digest}


def run_child(checkout: Path, spec: dict) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)], cwd=checkout,
                          env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{checkout}: run failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def report(size: str, results: dict[str, list[dict]]) -> None:
    names = list(results)
    med = statistics.median
    first = results[names[0]][0]
    print(f"\n{size}: {first['frames']} frames, {first['keyframes']} keyframes; ms/frame, medians of "
          f"{len(results[names[0]])} round(s): wall / main-thread CPU")
    print(f"  {'stage':<20}" + "".join(f"{name[-28:]:>30}" for name in names))
    for label, key in ROWS.items():
        cells = [f"{1e3 * med(r['wall'].get(key, 0.0) for r in results[n]):9.2f} / "
                 f"{1e3 * med(r['cpu'].get(key, 0.0) for r in results[n]):7.2f}" for n in names]
        print(f"  {label:<20}" + "".join(f"{c:>30}" for c in cells))
    print(f"  {'loops work (bg)':<20}" + "".join(
        f"{1e3 * med(r['wall'].get('loops_work', 0.0) for r in results[n]):>19.2f}" + " " * 11 for n in names))
    print(f"  {'process CPU':<20}" + "".join(
        f"{1e3 * med(r['process_cpu'] for r in results[n]):>19.1f}" + " " * 11 for n in names))
    print(f"  {'page faults':<20}" + "".join(f"{med(r['faults'] for r in results[n]):>19.0f}" + " " * 11 for n in names))
    digests = {r["trajectory"] for n in names for r in results[n]}
    print(f"  trajectory_opt.txt: {'the same bytes in every run' if len(digests) == 1 else 'differs: ' + ', '.join(sorted(digests))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", default=["416x128", "832x256"], help="WIDTHxHEIGHT of the networks")
    parser.add_argument("--frames", type=int, default=300, help="frames per run (KITTI 06 played back and forth)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds, each running every checkout (medians printed)")
    parser.add_argument("--checkout", type=Path, action="append", default=[],
                        help="a source tree whose code is measured (repeat to compare; default: this one)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads of torch and the engines")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override of every run")
    parser.add_argument("--data", type=Path, default=HERE.parent / "runs" / "bench_official_vo",
                        help="links and weights go here (those of bench_official_vo.py)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    sys.path.insert(0, str(HERE))
    from bench_official_vo import SHIPPED, ensure_data, official_weights

    checkouts = [c.resolve() for c in (args.checkout or [HERE.parent])]
    args.data.mkdir(parents=True, exist_ok=True)
    root = ensure_data(args.data, args.frames)
    depth, pose = official_weights(args.data, SHIPPED.resolve())
    print(f"checkouts: {', '.join(map(str, checkouts))}; overrides: {' '.join(args.overrides) or 'none'}; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for size in args.sizes:
        spec = {"root": str(root), "size": [int(v) for v in size.lower().split("x")], "threads": args.threads,
                "depth": str(depth), "pose": str(pose), "overrides": args.overrides}
        results: dict[str, list[dict]] = {str(c): [] for c in checkouts}
        for r in range(args.rounds):
            for c in checkouts:
                results[str(c)].append(run_child(c, spec))
            print(f"  {size}: round {r + 1}/{args.rounds} done, load average {os.getloadavg()[0]:.2f}", flush=True)
        report(size, results)
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
