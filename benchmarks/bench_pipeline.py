"""Frames per second of a whole ``scslam run`` and the share of each stage.

Runs :func:`scslam.run_slam` with the network front end (DispResNet-18 + PoseResNet-18;
randomly initialised unless ``--weights`` is given) on

1. a rendered synthetic loop (a circle of ``--radius`` m driven at 1 m per frame, about 1.15
   laps, so loops close at the end), and
2. the real KITTI odometry frames of ``../shared/data/kitti_odometry`` (sequence 06, camera 0,
   51 frames), when present,

at ``--size`` (416x128 by default), and prints frames/s of the whole run (setup and report
included) and of the frame loop alone (reading, networks, tracker, loops, graph), with the
seconds and share of every stage, and the resident memory at every tenth of the synthetic run
(it should stay flat: keyframes are spilled to disk). Random weights barely move, so the tracker's motion
thresholds would pick a keyframe only every ``keyframe_max_gap`` frames; by default a keyframe is
taken every ``--keyframe-every`` frames instead, the density trained weights give on KITTI.
The machine's load average is printed before and after: other processes on the cores slow
every stage.

    python benchmarks/bench_pipeline.py [--frames 290] [--size 416x128] [--keyframe-every 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]



def random_weights(path: Path) -> Path:
    import torch

    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    torch.manual_seed(0)
    return save_checkpoint(path, {"depth": build_depth_net(), "pose": build_pose_net()})


def rss_mib() -> float:
    """Resident memory of this process, MiB (Linux)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class MemoryTrace:
    """Progress callback that samples the resident memory at every tenth of the frames."""

    def __init__(self) -> None:
        self.samples: list[tuple[int, float]] = []

    def __call__(self, done: int, total: int | None) -> None:
        if total and (done == 1 or done * 10 // total != (done - 1) * 10 // total):
            self.samples.append((done, rss_mib()))

    def line(self) -> str:
        return "  memory (RSS, MiB) at frame " + ", ".join(f"{d}: {m:.0f}" for d, m in self.samples)


def report(label: str, res, memory: MemoryTrace | None = None) -> None:
    t = res.timings
    loop_s = sum(t[s] for s in ("read", "networks", "tracker", "loops", "graph"))
    print(f"\n{label}: {res.frames} frames, {res.keyframes} keyframes, {res.loops_accepted} loops accepted "
          f"({res.loops_verified} verified)")
    print(f"  whole run   {t['total']:7.2f} s  {res.frames / t['total']:6.2f} frames/s")
    print(f"  frame loop  {loop_s:7.2f} s  {res.frames / loop_s:6.2f} frames/s (read, networks, tracker, loops, graph)")
    for stage, share in res.stage_shares().items():
        print(f"    {stage:9s} {t[stage]:7.3f} s  {100 * share:5.1f} %  {1000 * t[stage] / res.frames:7.2f} ms/frame")
    if memory is not None:
        print(memory.line())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=290, help="synthetic frames (default 290)")
    parser.add_argument("--radius", type=float, default=40.0, help="radius of the synthetic loop in metres")
    parser.add_argument("--size", default="416x128", help="WIDTHxHEIGHT of the frames and networks")
    parser.add_argument("--keyframe-every", type=int, default=3, help="a keyframe every N frames (0: motion thresholds)")
    parser.add_argument("--weights", type=Path, help="weights file (default: random initialisation)")
    parser.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti_odometry")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch CPU threads (runtime.threads; 0 = torch's default, one per core)")
    parser.add_argument("--skip-synth", action="store_true", help="only the KITTI frames")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))

    import torch

    from scslam.app.run import run_slam
    from scslam.config import Config
    from scslam.synth import synthesize_sequence
    from scslam.synth.trajectories import circle_poses
    from scslam.trajectory import write_kitti_poses

    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"{os.cpu_count()} CPUs, torch {torch.__version__} with {torch.get_num_threads()} threads")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        weights = args.weights or random_weights(tmp / "random.pth")

        def config() -> Config:
            cfg = Config()
            cfg.data.width, cfg.data.height = width, height
            cfg.runtime.threads = args.threads
            if args.keyframe_every:
                cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every = "every", args.keyframe_every
            return cfg

        if not args.skip_synth:
            t0 = time.perf_counter()
            write_kitti_poses(tmp / "circle.txt", circle_poses(args.radius, 1.0, args.frames))
            synthesize_sequence(tmp / "data", "loop", trajectory=str(tmp / "circle.txt"), size=(width, height), seed=1)
            print(f"rendered {args.frames} synthetic frames in {time.perf_counter() - t0:.1f} s (not timed below)")
            cfg = config()
            cfg.data.root, cfg.data.sequence = str(tmp / "data"), "loop"
            cfg.eval.segment_lengths = [50.0, 100.0, 200.0]
            memory = MemoryTrace()
            res = run_slam(cfg, tmp / "run_synth", weights=weights, progress=memory)
            report(f"synthetic loop at {width}x{height}", res, memory)
        if (args.kitti / "sequences" / "06").is_dir():
            cfg = config()
            cfg.data.root, cfg.data.sequence, cfg.data.camera = str(args.kitti), "06", 0
            res = run_slam(cfg, tmp / "run_kitti", weights=weights)
            report(f"KITTI 06 (camera 0) at {width}x{height}", res)
        else:
            print(f"\n{args.kitti}: no KITTI frames, skipped")
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
