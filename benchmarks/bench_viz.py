"""What logging to Rerun costs a run: ``scslam run`` with and without ``--record FILE.rrd``.

    .venv/bin/python benchmarks/bench_viz.py                        # 150 frames at 416x128, 3 runs each
    .venv/bin/python benchmarks/bench_viz.py --frames 60 --runs 1    # a quick look
    .venv/bin/python benchmarks/bench_viz.py --ground-truth-front-end --set viz.jpeg_quality=80

The sequence is a synthetic loop (a circle of 20 m radius at 2.5 m a frame, two moving cars)
rendered once at 416x128 into ``--data`` (not timed). Each run is a fresh ``scslam run`` process
on it with the shipped weights (network front end: PoseNet + DispResNet, loop closure, TSDF; or
``--ground-truth-front-end``, which leaves the networks out, so logging weighs more), the two
kinds alternated (off, on, on, off, ...) so that a drift of the machine's load touches both alike.

Printed per kind: the median over ``--runs`` of the whole command's wall-clock seconds, of its
CPU seconds (user + system, all its threads: what logging adds there is its cost whatever else
runs on the machine) and of the frame loop's frames/s (``metrics.json``
``timing.tracking_frames_per_s``, what a progress bar shows), the ratios on/off, the recording's
size, the CPU model and the load average before and after (other processes on the cores slow
every wall-clock figure; the CPU seconds much less). Extra ``--set KEY=VALUE`` apply to both
kinds (e.g. ``viz.image_every=2``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scslam.runtime import cpu_model

REPO = Path(__file__).resolve().parents[1]
SEQUENCE = "vizbench"
SIZE = (416, 128)




def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())



def render(data: Path, frames: int) -> None:
    from scslam.synth import synthesize_sequence
    from scslam.synth.trajectories import circle_poses
    from scslam.trajectory import write_kitti_poses

    marker = data / "sequences" / SEQUENCE / "times.txt"
    if marker.is_file() and len(marker.read_text().split()) == frames:
        return
    data.mkdir(parents=True, exist_ok=True)
    write_kitti_poses(data / "circle.txt", circle_poses(20.0, 2.5, frames))
    synthesize_sequence(data, SEQUENCE, trajectory=str(data / "circle.txt"), frames=frames, size=SIZE, seed=3,
                        moving_objects=2, overwrite=True)


def one_run(args: argparse.Namespace, out: Path, record: Path | None) -> tuple[float, float, float]:
    """``(wall seconds, CPU seconds, tracking frames/s)`` of one ``scslam run``."""
    cmd = [sys.executable, "-m", "scslam.cli", "-q", "run", "--sequence", SEQUENCE, "--kitti-root", str(args.data),
           "--out", str(out), "--overwrite", "--set", f"data.width={SIZE[0]}", "--set", f"data.height={SIZE[1]}",
           "--set", f"runtime.threads={args.threads}"]
    if args.ground_truth_front_end:
        cmd += ["--set", "run.front_end=ground_truth"]
    else:
        cmd += ["--weights", str(args.weights)]
    for s in args.set:
        cmd += ["--set", s]
    if record is not None:
        record.unlink(missing_ok=True)
        cmd += ["--record", str(record)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    metrics = json.loads((out / "metrics.json").read_text())
    return wall, cpu, float(metrics["timing"]["tracking_frames_per_s"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--runs", type=int, default=3, help="runs of each kind (default 3)")
    p.add_argument("--threads", type=int, default=2, help="runtime.threads (default 2)")
    p.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "scslam_bench_viz")
    p.add_argument("--weights", type=Path, default=REPO / "weights" / "scslam-synth-r18-224x64.pth")
    p.add_argument("--ground-truth-front-end", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a setting for both kinds")
    args = p.parse_args()

    render(args.data, args.frames)
    work = Path(tempfile.mkdtemp(prefix="bench_viz_"))
    front = "ground truth" if args.ground_truth_front_end else f"network ({args.weights.name})"
    print(f"CPU: {cpu_model()}, {os.cpu_count()} CPUs; load average before: {load()}")
    print(f"{args.frames} frames at {SIZE[0]}x{SIZE[1]}, front end {front}, runtime.threads={args.threads}, "
          f"{args.runs} runs of each kind, alternated; settings: {' '.join(args.set) or '(defaults)'}")
    times: dict[str, list[tuple[float, float, float]]] = {"off": [], "on": []}
    size = 0
    for r in range(args.runs):
        for kind in (("off", "on") if r % 2 == 0 else ("on", "off")):
            rrd = work / "run.rrd" if kind == "on" else None
            times[kind].append(one_run(args, work / kind, rrd))
            if rrd is not None:
                size = rrd.stat().st_size
            wall, cpu, fps = times[kind][-1]
            print(f"  run {r + 1}, --record {kind}: {wall:.2f} s, CPU {cpu:.2f} s, tracking {fps:.2f} frames/s",
                  flush=True)
    wall, cpu, fps = ({k: statistics.median(x[i] for x in v) for k, v in times.items()} for i in range(3))
    for kind, text in (("off", "without --record"), ("on", "with --record   ")):
        print(f"{'' if kind == 'on' else chr(10)}{text}: {wall[kind]:.2f} s, CPU {cpu[kind]:.2f} s, "
              f"tracking {fps[kind]:.2f} frames/s (medians)")
    print(f"recording: {size / 1e6:.1f} MB")
    print(f"ratio on/off: wall {wall['on'] / wall['off']:.3f}, CPU {cpu['on'] / cpu['off']:.3f}, "
          f"tracking time {fps['off'] / fps['on']:.3f}")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
