"""Frames per second of the synthetic-sequence renderer, at 416x128 and 832x256.

For each size it builds one loop sequence with moving cars, then reports the median over
``--runs`` runs of: rendering alone, PNG encoding + writing alone, and the whole
``write_sequence`` (rendering overlapped with writing on a second thread), in frames/s, and
the CPU time per frame of rendering and of writing (which, unlike wall time, does not depend on
how busy the machine is). The load average is printed before and after.

    .venv/bin/python benchmarks/bench_synth.py [--frames 60] [--runs 3] [--moving-objects 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from scslam.synth.sequence import SyntheticSequence, write_frame, write_sequence


def _load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"load average {a:.2f} {b:.2f} {c:.2f}"
    except OSError:
        return "load average unavailable"


def bench(size, frames: int, runs: int, moving: int) -> dict:
    t0 = time.perf_counter()
    seq = SyntheticSequence("loop", frames, size, moving_objects=moving, seed=0)
    setup = time.perf_counter() - t0
    render, write, total, render_cpu, write_cpu = [], [], [], [], []
    for _ in range(runs):
        rendered = []
        t, c = time.perf_counter(), time.process_time()
        for i in range(frames):
            rendered.append(seq.render(i))
        render.append(frames / (time.perf_counter() - t))
        render_cpu.append((time.process_time() - c) / frames * 1000)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            for sub in ("image_2", "depth_2", "moving_2"):
                (d / sub).mkdir()
            t, c = time.perf_counter(), time.process_time()
            for i, f in enumerate(rendered):
                write_frame(d, i, f)
            write.append(frames / (time.perf_counter() - t))
            write_cpu.append((time.process_time() - c) / frames * 1000)
        with tempfile.TemporaryDirectory() as tmp:
            summary = write_sequence(seq, tmp, "bench")
            total.append(summary.fps)
    return {
        "size": f"{size[0]}x{size[1]}",
        "setup_s": setup,
        "triangles": len(seq.town.static),
        "render_fps": statistics.median(render),
        "write_fps": statistics.median(write),
        "total_fps": statistics.median(total),
        "render_cpu_ms": statistics.median(render_cpu),
        "write_cpu_ms": statistics.median(write_cpu),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--moving-objects", type=int, default=2)
    args = ap.parse_args()
    print(f"cpus: {os.cpu_count()}, before: {_load()}")
    print(f"{'size':>9} {'triangles':>9} {'setup s':>8} {'render fps':>11} {'write fps':>10} {'total fps':>10}"
          f" {'render cpu ms':>14} {'write cpu ms':>13}")
    for size in ((416, 128), (832, 256)):
        r = bench(size, args.frames, args.runs, args.moving_objects)
        print(f"{r['size']:>9} {r['triangles']:>9} {r['setup_s']:>8.2f} {r['render_fps']:>11.1f} "
              f"{r['write_fps']:>10.1f} {r['total_fps']:>10.1f} {r['render_cpu_ms']:>14.1f} {r['write_cpu_ms']:>13.1f}")
    print(f"after: {_load()}")
    print("fps: wall clock, median of runs; total = write_sequence (rendering overlapped with PNG writing);")
    print("cpu ms: process CPU time per frame, all threads (meaningful when the machine is shared)")


if __name__ == "__main__":
    main()
