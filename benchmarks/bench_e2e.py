"""End to end: frames/s, stage times and peak memory of ``scslam run`` against the plain VO loop.

    .venv/bin/python benchmarks/bench_e2e.py                      # 1500 frames at 416x128 and 832x256, 3 runs
    .venv/bin/python benchmarks/bench_e2e.py --sizes 416x128 --frames 200 --runs 1   # a quick look
    .venv/bin/python benchmarks/bench_e2e.py --scaling 500 1500 4500                  # memory and time vs length
    .venv/bin/python benchmarks/bench_e2e.py --variant fp32 runtime.precision=fp32 --variant ...

The sequence is a synthetic town rendered along the first frames of KITTI odometry sequence 00's
ground-truth path (``../shared/data/kitti_gt_poses/00.txt``, 4,541 poses, loops after ~1,500
frames; a circle of 100 m radius without it), with two moving cars, at the size measured. It is
rendered once into ``--data`` (not timed) and reused by later runs.

Every measurement runs in a fresh Python process (so its peak RSS is its own), in this order per
run: the baseline, then each variant; figures are medians over ``--runs`` runs. The processes
get the OpenMP wait policy ``scslam`` sets (``OMP_WAIT_POLICY=PASSIVE`` unless the environment
gives one; run with ``OMP_WAIT_POLICY=ACTIVE`` to compare).

- ``baseline``: the paper's plain VO loop (SC-SfMLearner-Release's ``test_vo.py``): read a frame,
  normalise it, ``pose_net(I_t, I_{t+1})`` in fp32, batch 1, contiguous memory, chain
  ``T_world_{t+1} = T_world_t @ inv(T_{t+1}_t)``, write the trajectory. Its time includes loading
  the weights, as the whole run's does.
- variants: :func:`scslam.run_slam` with the network front end, TSDF and loop closure on,
  with ``--set``-style overrides: ``default`` (configs/default.yaml as it is) and ``fast``
  (PoseNet in bf16 too, see ``benchmarks/check_fast_accuracy.py`` for what that costs in t_err),
  and any ``--variant NAME KEY=VALUE ...`` given.

Printed per variant: frames/s of the whole run (loading the weights, setup, frames, solve, TSDF,
mesh, trajectories, report) and of the frame loop, the ratio of each to the baseline's, peak RSS
(``VmHWM``), and milliseconds per frame of each stage: decode (the wait for the reader), pose
net, depth net, tracker, loops (the wait for the detector; its own work, overlapped when
``loops.background``, is ``loops work``), graph, TSDF (fusing and meshing), output (keyframe
spill, trajectories, JSON, report and plots), setup. ``--scaling`` runs ``default`` on the
first 500 / 1,500 / 4,500 frames and prints time, frames/s and peak RSS against length.

Weights: randomly initialised DispResNet-18 + PoseResNet-18 (speed does not depend on the
values; random weights barely move, so keyframes are taken every ``--keyframe-every`` frames, the
density trained weights give on KITTI), or ``--weights FILE``, run at the measured size whatever
size it was trained at. The machine's load average is printed before and after: other
processes on the cores slow every stage.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

import numpy as np

KITTI_PATH = REPO.parent / "shared" / "data" / "kitti_gt_poses" / "00.txt"
SEQUENCE = "e2e"
#: Variants run unless --variant replaces them: name -> --set overrides.
VARIANTS = {
    "default": [],
    "fast": ["runtime.precision=bf16"],
}
#: Printed stages: label -> keys of RunResult.timings summed.
STAGE_ROWS = {
    "decode": ("read",), "pose net": ("pose_net",), "depth net": ("depth_net",), "tracker": ("tracker", "memory"),
    "refine": ("refine",),
    "loops (wait)": ("loops",), "loops work": ("loops_work",), "graph": ("graph",), "TSDF": ("map",),
    "output": ("write", "report"), "setup": ("setup", "load"),
}


# ----------------------------------------------------------------------------------------------
# data


def ensure_sequence(data: Path, size: tuple[int, int], frames: int, log=print) -> Path:
    """Root of a rendered sequence ``SEQUENCE`` of at least ``frames`` frames at ``size``
    (rendered now unless ``data`` already holds one)."""
    from scslam.synth import synthesize_sequence
    from scslam.synth.trajectories import circle_poses
    from scslam.trajectory import read_kitti_poses, write_kitti_poses

    root = data / f"{size[0]}x{size[1]}"
    marker = root / "bench.json"
    if KITTI_PATH.is_file():
        source, poses = str(KITTI_PATH), read_kitti_poses(KITTI_PATH)
    else:
        source, poses = "circle r=100 m", circle_poses(100.0, 1.0, max(frames, 4541))
    if len(poses) < frames:
        raise SystemExit(f"{source}: {len(poses)} poses, fewer than the {frames} frames asked for")
    if marker.is_file():
        info = json.loads(marker.read_text())
        if info.get("source") == source and info.get("frames", 0) >= frames:
            return root
    root.mkdir(parents=True, exist_ok=True)
    write_kitti_poses(root / "path.txt", poses[:frames])
    t0 = time.perf_counter()
    log(f"rendering {frames} frames at {size[0]}x{size[1]} along {source} into {root} (once; not timed) ...")
    synthesize_sequence(root, SEQUENCE, trajectory=str(root / "path.txt"), frames=frames, size=size,
                        moving_objects=2, seed=0, overwrite=True)
    log(f"  rendered in {time.perf_counter() - t0:.0f} s")
    marker.write_text(json.dumps({"source": source, "frames": frames, "size": list(size)}))
    return root


def random_weights(path: Path) -> Path:
    import torch

    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    if not path.is_file():
        torch.manual_seed(0)
        save_checkpoint(path, {"depth": build_depth_net(), "pose": build_pose_net()})
    return path


# ----------------------------------------------------------------------------------------------
# what runs in the child processes


def peak_rss_mib() -> float:
    """Peak resident memory of this process (``VmHWM``), MiB (Linux)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def run_config(spec: dict):
    from scslam.config import load_config

    cfg = load_config(spec.get("config_files", []), spec.get("overrides", []))
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", spec["root"], SEQUENCE, 2
    cfg.data.width, cfg.data.height = spec["size"]
    cfg.data.max_frames = spec["frames"]
    if spec.get("threads") is not None:
        cfg.runtime.threads = spec["threads"]
    if spec.get("keyframe_every"):
        cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every = "every", spec["keyframe_every"]
    return cfg


def network_front_end(cfg, weights: str, size: tuple[int, int], device: str = "cpu"):
    """The SLAM system's network front end with the networks at ``size`` whatever the file says."""
    from frontend.inference import DepthPredictor, PosePredictor
    from scslam.slam.frontends import NetworkFrontEnd
    from scslam.slam.settings import network_precision

    pose_bf16, depth_bf16 = network_precision(cfg)
    batch = max(1, cfg.tracker.window)
    opts = {"engine": cfg.runtime.engine, "precision": cfg.runtime.precision, "cache_dir": cfg.runtime.cache_dir or None}
    depth = DepthPredictor.from_weights(weights, device=device, size=size, batch_size=batch, bf16=depth_bf16, **opts)
    pose = PosePredictor.from_weights(cfg.run.pose_weights or weights, device=device, size=size, batch_size=batch,
                                      bf16=pose_bf16, **opts)
    depth.prepare()
    pose.prepare()
    return NetworkFrontEnd(depth, pose, descriptors=cfg.loops.descriptor == "encoder")


def child_slam(spec: dict) -> dict:
    from scslam.app.run import run_slam

    t0 = time.perf_counter()
    cfg = run_config(spec)
    if cfg.runtime.threads:
        import torch

        torch.set_num_threads(cfg.runtime.threads)
    front = network_front_end(cfg, spec["weights"], tuple(spec["size"]))
    load_s = time.perf_counter() - t0
    trace: list[tuple[int, float]] = []

    def progress(done: int, total: int | None) -> None:
        if total and (done == 1 or done * 10 // total != (done - 1) * 10 // total):
            trace.append((done, round(rss_mib(), 1)))

    cpu0 = os.times()
    with tempfile.TemporaryDirectory() as tmp:
        res = run_slam(cfg, Path(tmp) / "run", front_end=front, progress=progress)
        metrics = res.metrics
    cpu1 = os.times()
    timings = dict(res.timings)
    timings["load"] = load_s
    trajectories = metrics.get("trajectories") or {}
    t_err = {k: (v.get("kitti") or {}).get("t_err_percent") for k, v in trajectories.items()}
    return {
        "frames": res.frames, "keyframes": res.keyframes, "loops": res.loops_accepted, "loops_used": res.loops_used,
        "seconds": timings["total"] + load_s, "timings": timings,
        "loop_seconds": sum(timings[s] for s in ("read", "networks", "tracker", "loops", "graph")),
        "cpu_seconds": (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system),
        "peak_rss_mib": peak_rss_mib(), "rss_trace": trace, "pose_bf16": front.pose.bf16, "engine": front.pose.engine,
        "depth_bf16": front.depth.bf16, "t_err_percent": t_err,
    }


def child_vo(spec: dict) -> dict:
    """The plain VO loop of the paper's code: PoseNet per consecutive pair, fp32, batch 1, chained."""
    import torch

    from frontend.inference import PosePredictor, vectors_to_matrices
    from scslam.datasets import open_from_config
    from scslam.trajectory import write_kitti_poses

    t0 = time.perf_counter()
    cfg = run_config(spec)
    if cfg.runtime.threads:
        torch.set_num_threads(cfg.runtime.threads)
    seq = open_from_config(cfg.data)
    pose = PosePredictor.from_weights(spec["weights"], size=tuple(spec["size"]), batch_size=1, bf16=False,
                                      channels_last=False)
    load_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    T_world = np.eye(4)
    poses = [T_world]
    prev = None
    read_s = 0.0
    frames = iter(seq)
    for _ in range(len(seq)):
        tr = time.perf_counter()
        image = next(frames).image
        read_s += time.perf_counter() - tr
        x = pose.preprocess([image])
        if prev is not None:
            vec = pose.predict_tensor(prev, x)  # T_{t+1}_t
            T_world = T_world @ np.linalg.inv(vectors_to_matrices(vec.double().numpy())[0])
            poses.append(T_world)
        prev = x
    loop_s = time.perf_counter() - t1
    with tempfile.TemporaryDirectory() as tmp:
        write_kitti_poses(Path(tmp) / "poses.txt", np.stack(poses))
    total = time.perf_counter() - t0
    return {"frames": len(poses), "seconds": total, "loop_seconds": loop_s, "load_seconds": load_s,
            "read_seconds": read_s, "peak_rss_mib": peak_rss_mib()}


def child_environment() -> dict:
    """This environment with the OpenMP wait policy ``scslam`` sets (unless given)."""
    from scslam.cli import OMP_WAIT_POLICY

    return {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", OMP_WAIT_POLICY)}


def in_child(mode: str, spec: dict) -> dict:
    """Run ``mode`` (``slam`` or ``vo``) in a fresh interpreter; its result dict."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode, json.dumps(spec)]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=child_environment(),
                          check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{mode} run failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------------------------
# printing


def median(values) -> float:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else float("nan")


def spread(values) -> str:
    return f"{min(values):.2f}-{max(values):.2f}" if len(values) > 1 else ""


def print_size(size, frames, baseline: list[dict], variants: dict[str, list[dict]]) -> None:
    w, h = size
    base_fps = median([r["frames"] / r["seconds"] for r in baseline])
    base_loop = median([r["frames"] / r["loop_seconds"] for r in baseline])
    print(f"\n{w}x{h}, {frames} frames, medians of {len(baseline)} run(s)")
    print(f"  {'':22s} {'whole fps':>10s} {'x base':>7s} {'loop fps':>9s} {'x base':>7s} {'peak RSS':>9s}  "
          f"keyframes loops  (range of whole fps)")
    fps = [r["frames"] / r["seconds"] for r in baseline]
    print(f"  {'baseline (plain VO)':22s} {base_fps:10.2f} {1.0:7.2f} {base_loop:9.2f} {1.0:7.2f} "
          f"{median([r['peak_rss_mib'] for r in baseline]):7.0f} MiB  {'':15s}  {spread(fps)}")
    for name, runs in variants.items():
        fps = [r["frames"] / r["seconds"] for r in runs]
        loop = median([r["frames"] / r["loop_seconds"] for r in runs])
        print(f"  {name:22s} {median(fps):10.2f} {median(fps) / base_fps:7.2f} {loop:9.2f} {loop / base_loop:7.2f} "
              f"{median([r['peak_rss_mib'] for r in runs]):7.0f} MiB  {runs[0]['keyframes']:9d} "
              f"{runs[0]['loops']:5d}  {spread(fps)}")
    print(f"  ms/frame per stage (main thread; baseline: decode "
          f"{1e3 * median([r['read_seconds'] / r['frames'] for r in baseline]):.2f}, pose net + rest "
          f"{1e3 * median([(r['loop_seconds'] - r['read_seconds']) / r['frames'] for r in baseline]):.2f})")
    print(f"  {'':22s} " + " ".join(f"{label:>12s}" for label in STAGE_ROWS))
    for name, runs in variants.items():
        row = [1e3 * median([sum(r["timings"].get(k, 0.0) for k in keys) / r["frames"] for r in runs])
               for keys in STAGE_ROWS.values()]
        print(f"  {name:22s} " + " ".join(f"{v:12.2f}" for v in row))
    for name, runs in variants.items():
        r = runs[0]
        print(f"  {name}: engine {r.get('engine', 'torch')}, bf16 pose {r['pose_bf16']}, depth {r['depth_bf16']}; CPU "
              f"{median([x['cpu_seconds'] / x['seconds'] for x in runs]):.2f} cores busy; RSS (MiB) at frame "
              + ", ".join(f"{d}: {m:.0f}" for d, m in r["rss_trace"]))


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", default=["416x128", "832x256"], help="WIDTHxHEIGHT of frames and networks")
    parser.add_argument("--frames", type=int, default=1500, help="frames per run (default 1500)")
    parser.add_argument("--runs", type=int, default=3, help="runs of each measurement (median printed)")
    parser.add_argument("--scaling", type=int, nargs="*", help="instead: run lengths for the scaling table (500 1500 4500)")
    parser.add_argument("--variant", nargs="+", action="append", metavar=("NAME", "KEY=VALUE"),
                        help="a pipeline variant: its name and --set overrides (replaces the default ones)")
    parser.add_argument("--config", action="append", default=[], help="config file(s) under every variant")
    parser.add_argument("--weights", type=Path, help="weights file (default: random initialisation)")
    parser.add_argument("--keyframe-every", type=int, default=3, help="a keyframe every N frames (0: motion thresholds)")
    parser.add_argument("--threads", type=int, help="torch threads in every run (runtime.threads; default torch's)")
    parser.add_argument("--data", type=Path, default=REPO / "runs" / "bench_e2e", help="where the sequences are rendered")
    parser.add_argument("--no-baseline", action="store_true", help="skip the plain VO baseline")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        mode, spec = args.child[0], json.loads(args.child[1])
        print(json.dumps(child_slam(spec) if mode == "slam" else child_vo(spec)))
        return

    import torch

    variants = {v[0]: v[1:] for v in args.variant} if args.variant else dict(VARIANTS)
    print(f"load average before: {load()}; {os.cpu_count()} CPUs; torch {torch.__version__}, "
          f"{args.threads or torch.get_num_threads()} threads, OMP_WAIT_POLICY={child_environment()['OMP_WAIT_POLICY']}")
    args.data.mkdir(parents=True, exist_ok=True)
    weights = str(args.weights.resolve()) if args.weights else str(random_weights(args.data / "random_resnet18.pth"))
    print(f"weights: {weights if args.weights else 'random initialisation'}; keyframes "
          + (f"every {args.keyframe_every} frames" if args.keyframe_every else "by motion"))
    base = {"weights": weights, "keyframe_every": args.keyframe_every, "threads": args.threads,
            "config_files": [str(Path(c).resolve()) for c in args.config]}

    if args.scaling:
        size = tuple(int(v) for v in args.sizes[0].lower().split("x"))
        root = ensure_sequence(args.data, size, max(args.scaling))
        name, overrides = next(iter(variants.items()))
        print(f"\nscaling at {size[0]}x{size[1]}, variant {name} {' '.join(overrides)}; medians of {args.runs} run(s)")
        print(f"  {'frames':>7s} {'seconds':>9s} {'fps':>7s} {'peak RSS':>10s} {'RSS at last frame':>18s} "
              f"{'keyframes':>9s} {'loops':>5s}")
        peaks, ends = {}, {}
        for n in args.scaling:
            runs = [in_child("slam", {**base, "root": str(root), "size": size, "frames": n, "overrides": overrides})
                    for _ in range(args.runs)]
            peaks[n] = median([r["peak_rss_mib"] for r in runs])
            ends[n] = median([r["rss_trace"][-1][1] for r in runs])
            print(f"  {n:7d} {median([r['seconds'] for r in runs]):9.1f} "
                  f"{median([r['frames'] / r['seconds'] for r in runs]):7.2f} {peaks[n]:6.0f} MiB {ends[n]:14.0f} MiB "
                  f"{runs[0]['keyframes']:9d} {runs[0]['loops']:5d}", flush=True)
        lo, hi = min(peaks), max(peaks)
        for label, values in (("peak RSS", peaks), ("RSS at the last frame", ends)):
            if hi == lo:
                break
            print(f"  {label} grows by {values[hi] - values[lo]:.0f} MiB from {lo} to {hi} frames "
                  f"({(values[hi] - values[lo]) / (hi - lo) * 1024:.1f} KiB per frame)")
    else:
        for text in args.sizes:
            size = tuple(int(v) for v in text.lower().split("x"))
            root = ensure_sequence(args.data, size, args.frames)
            spec = {**base, "root": str(root), "size": size, "frames": args.frames}
            baseline, results = [], {name: [] for name in variants}
            for run in range(args.runs):
                if not args.no_baseline:
                    baseline.append(in_child("vo", spec))
                for name, overrides in variants.items():
                    results[name].append(in_child("slam", {**spec, "overrides": overrides}))
                print(f"  {text}: run {run + 1}/{args.runs} done (load average {load()})", flush=True)
            if not baseline:
                baseline = [{"frames": 1, "seconds": float("nan"), "loop_seconds": float("nan"),
                             "read_seconds": float("nan"), "peak_rss_mib": float("nan")}]
            print_size(size, args.frames, baseline, results)
    print(f"\nload average after: {load()}")


if __name__ == "__main__":
    main()
