"""The official SC-Depth VO loop against the whole ``scslam run``, on the same real KITTI frames.

    .venv/bin/python benchmarks/bench_official_vo.py                        # 416x128 and 832x256, 3 runs each
    .venv/bin/python benchmarks/bench_official_vo.py --sizes 416x128 --runs 1 --frames 150   # a quick look
    .venv/bin/python benchmarks/bench_official_vo.py --set runtime.precision=int8           # scslam with overrides

Frames: the shared KITTI odometry sequence 06 (``../shared/data/kitti_odometry``, 51 grey frames
of 1226x370, ``image_0``), played forwards and backwards (0..50, 49..0, 1..50, ...) until
``--frames`` frames, so both loops see a long real sequence (the backward sweeps revisit places,
so loop closure has work). The files are symbolic links in a KITTI layout under ``--data``, with
the ground-truth poses in the same order.

Networks: the official layout (``dispnet_model_best.pth.tar``, ``exp_pose_model_best.pth.tar``:
``{"state_dict": ...}`` of DispResNet-18 and PoseResNet-18), written from ``--weights`` (default
the weights scslam ships), run at the measured size whatever size they were trained at.

- ``official``: a re-implementation of the per-pair work of SC-SfMLearner-Release's
  ``test_vo.py``: ``imageio`` read (grey frames replicated to three channels; the official
  script reads the colour camera), ``skimage.transform.resize`` of the float image (bilinear,
  anti-aliased), ``(x / 255 - 0.45) / 0.225``, PoseResNet-18 in torch fp32 at batch 1 per
  consecutive pair under ``no_grad``, ``pose_vec2mat`` and the chain
  ``T_world_{t+1} = T_world_t @ inv(T_{t+1}_t)``, the poses written with ``np.savetxt``.
- ``scslam``: :func:`scslam.run_slam` with configs/default.yaml (engine ``auto``: OpenVINO on
  this CPU; depth on keyframes chosen by motion, pose graph, loop closure, TSDF, mesh, evaluation
  and report), frames read at the network size on the read-ahead thread.

Each measurement runs in a fresh Python process, official and scslam alternated, ``--runs`` times;
figures are medians. The CPU time per frame of each (all threads) is printed too: on a machine
shared with other work it is a steadier measure than frames/s. "whole" frames/s count from loading the weights to the last file written;
"loop" frames/s only the frame loop. After its run the scslam process times the bare engine on
random input at every batch size the run used, as often as the run used it ("bare batched"), and
prints each network stage's time against it. ``--threads`` (default 2) sets torch's and
OpenVINO's threads in both.

Engines: ``--engines`` (default ``auto openvino ncnn``) are scslam runs with that
``runtime.engine``, each round running the official loop and then every engine, so all see the
same machine load. Floors: the fp32 multiply-add rate of this CPU is measured once (oneDNN on
ResNet-18's 3x3 shapes, ``bench_compute_floor.conv_rate``), and each network stage per frame is
printed against the networks' multiply-adds at that rate, for direct convolution and for
Winograd F(4,3) (4x fewer multiplications in the 3x3 stride-1 layers; the transforms are not
counted, so it is a lower bound).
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
from collections import Counter
from pathlib import Path

import numpy as np

from scslam.runtime import cpu_model

REPO = Path(__file__).resolve().parents[1]
KITTI = REPO.parent / "shared" / "data" / "kitti_odometry"
SEQUENCE = "06"
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"
DEPTH_FILE, POSE_FILE = "dispnet_model_best.pth.tar", "exp_pose_model_best.pth.tar"
#: Printed scslam stages: label -> keys of RunResult.timings summed.
STAGES = {
    "read (wait)": ("read",), "pose net": ("pose_net",), "depth net": ("depth_net",),
    "tracker": ("tracker", "memory"), "loops (wait)": ("loops",), "graph": ("graph",), "TSDF+mesh": ("map",),
    "output": ("write", "report"), "setup": ("setup", "load"),
}


def cpu_seconds() -> float:
    """CPU time (user + system) of this process, all its threads, so far."""
    t = os.times()
    return t.user + t.system




# ----------------------------------------------------------------------------------------------
# data and weights


def ping_pong(n_source: int, frames: int) -> list[int]:
    order, step, i = [0], 1, 0
    while len(order) < frames:
        if not 0 <= i + step < n_source:
            step = -step
        i += step
        order.append(i)
    return order


def ensure_data(data: Path, frames: int) -> Path:
    """A KITTI layout of ``frames`` links to the shared sequence 06 frames, played back and forth."""
    src = KITTI / "sequences" / SEQUENCE
    images = sorted((src / "image_0").glob("*.png"))
    if not images:
        raise SystemExit(f"{src / 'image_0'}: no frames (the shared KITTI data is needed)")
    root = data / f"kitti06_pingpong_{frames}"
    seq = root / "sequences" / SEQUENCE
    if (seq / "times.txt").is_file():
        return root
    order = ping_pong(len(images), frames)
    tmp = Path(tempfile.mkdtemp(dir=data, prefix=".tmp-"))
    (tmp / "sequences" / SEQUENCE / "image_0").mkdir(parents=True)
    (tmp / "poses").mkdir()
    for k, i in enumerate(order):
        os.symlink(images[i].resolve(), tmp / "sequences" / SEQUENCE / "image_0" / f"{k:06d}.png")
    (tmp / "sequences" / SEQUENCE / "calib.txt").write_text((src / "calib.txt").read_text())
    (tmp / "sequences" / SEQUENCE / "times.txt").write_text("".join(f"{0.1 * k:.6e}\n" for k in range(frames)))
    gt = (KITTI / "poses" / f"{SEQUENCE}.txt").read_text().splitlines()
    (tmp / "poses" / f"{SEQUENCE}.txt").write_text("".join(gt[i] + "\n" for i in order))
    os.rename(tmp, root)
    return root


def official_weights(data: Path, weights: Path) -> tuple[Path, Path]:
    """``weights`` rewritten as the official release's two files (``{"state_dict": ...}``)."""
    import torch

    from frontend.networks.checkpoints import load_depth_net, load_pose_net

    folder = data / f"official_{weights.stem}"
    depth, pose = folder / DEPTH_FILE, folder / POSE_FILE
    if not (depth.is_file() and pose.is_file()):
        folder.mkdir(parents=True, exist_ok=True)
        torch.save({"state_dict": load_depth_net(weights)[0].state_dict()}, depth)
        torch.save({"state_dict": load_pose_net(weights)[0].state_dict()}, pose)
    return depth, pose


# ----------------------------------------------------------------------------------------------
# the two measurements (in child processes)


def child_official(spec: dict) -> dict:
    """The official test_vo.py per-pair work (see the module docstring)."""
    try:
        import imageio.v2 as imageio
        from skimage.transform import resize as imresize
    except ImportError as e:
        raise SystemExit(f"the official loop reads and resizes with imageio and scikit-image ({e.name} is missing): "
                         ".venv/bin/pip install -e '.[bench]' (with -e: a plain install replaces the checkout's "
                         "editable one)") from None
    import torch

    from frontend.geometry import pose_vec2mat
    from frontend.networks.checkpoints import load_pose_net

    torch.set_num_threads(spec["threads"])
    w, h = spec["size"]
    t0, cpu0 = time.perf_counter(), cpu_seconds()
    pose_net, _ = load_pose_net(spec["pose"])
    pose_net.eval()
    files = sorted((Path(spec["root"]) / "sequences" / SEQUENCE / "image_0").glob("*.png"))
    stage = Counter()

    def load_tensor_image(path: Path) -> torch.Tensor:
        t = time.perf_counter()
        img = imageio.imread(path).astype(np.float32)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        t1 = time.perf_counter()
        if img.shape[:2] != (h, w):
            img = imresize(img, (h, w)).astype(np.float32)
        t2 = time.perf_counter()
        x = ((torch.from_numpy(np.transpose(img, (2, 0, 1))).unsqueeze(0) / 255 - 0.45) / 0.225)
        t3 = time.perf_counter()
        stage["read"] += t1 - t
        stage["resize"] += t2 - t1
        stage["normalise"] += t3 - t2
        return x

    t_loop = time.perf_counter()
    with torch.no_grad():
        global_pose = np.eye(4)
        poses = [global_pose[0:3, :].reshape(1, 12)]
        img1 = load_tensor_image(files[0])
        for path in files[1:]:
            img2 = load_tensor_image(path)
            t = time.perf_counter()
            pose = pose_net(img1, img2)
            t1 = time.perf_counter()
            pose_mat = pose_vec2mat(pose).squeeze(0).cpu().numpy()[:3]  # the official one returns 3x4
            pose_mat = np.vstack([pose_mat, np.array([0, 0, 0, 1])])
            global_pose = global_pose @ np.linalg.inv(pose_mat)
            poses.append(global_pose[0:3, :].reshape(1, 12))
            img1 = img2
            stage["pose net"] += t1 - t
            stage["chain"] += time.perf_counter() - t1
    loop_s = time.perf_counter() - t_loop
    with tempfile.TemporaryDirectory() as tmp:
        np.savetxt(Path(tmp) / f"{SEQUENCE}.txt", np.concatenate(poses, axis=0), delimiter=" ", fmt="%1.8e")
    return {"frames": len(files), "seconds": time.perf_counter() - t0, "loop_seconds": loop_s, "stages": dict(stage),
            "cpu_seconds": cpu_seconds() - cpu0}


def _recording(fn, sizes: Counter, count):
    def wrapped(*args):
        sizes[count(*args)] += 1
        return fn(*args)
    return wrapped


def _bare_seconds(predictor, kind: str, sizes: Counter, reps: int = 3) -> float:
    """The bare engine (``predict_tensor`` on random normalised input) for the same batches."""
    import torch

    w, h = predictor.size
    total = 0.0
    for batch, n in sizes.items():
        x = torch.randn(batch, 3, h, w)
        run = ((lambda x=x: predictor.predict_tensor(x)) if kind == "depth"
               else (lambda x=x: predictor.predict_tensor(x, x)))
        run()  # compile this batch size
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            run()
            times.append(time.perf_counter() - t)
        total += n * statistics.median(times)
    return total


def child_slam(spec: dict) -> dict:
    import torch

    from scslam.app.run import run_slam
    from scslam.config import load_config
    from scslam.slam.frontends import network_front_end

    t0, cpu0 = time.perf_counter(), cpu_seconds()
    cfg = load_config([], spec["overrides"])
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", spec["root"], SEQUENCE, 0
    cfg.data.width, cfg.data.height = spec["size"]  # frames read and resized on the read-ahead thread
    cfg.run.weights, cfg.run.pose_weights, cfg.run.front_end = spec["depth"], spec["pose"], "network"
    cfg.run.network_size = list(spec["size"])
    cfg.runtime.threads = spec["threads"]
    torch.set_num_threads(spec["threads"])
    front = network_front_end(cfg, tuple(spec["size"]), "cpu")
    load_s = time.perf_counter() - t0
    if spec.get("warm_only"):
        return {"seconds": load_s}
    pose_sizes, depth_sizes = Counter(), Counter()
    front.pose_sequence_fn = _recording(front.pose_sequence_fn, pose_sizes, lambda images: len(images) - 1)
    front.depth_fn = _recording(front.depth_fn, depth_sizes, lambda images: len(images))
    with tempfile.TemporaryDirectory() as tmp:
        res = run_slam(cfg, Path(tmp) / "run", front_end=front)
    seconds, cpu = time.perf_counter() - t0, cpu_seconds() - cpu0
    timings = dict(res.timings)
    timings["load"] = load_s
    with open("/proc/self/status") as fh:
        peak = next((int(line.split()[1]) / 1024 for line in fh if line.startswith("VmHWM:")), float("nan"))
    return {
        "frames": res.frames, "keyframes": res.keyframes, "loops": res.loops_accepted, "seconds": seconds,
        "loop_seconds": sum(timings.get(s, 0.0) for s in ("read", "networks", "tracker", "memory", "loops", "graph")),
        "timings": timings, "engine": front.pose.engine, "depth_engine": front.depth.engine,
        "precision": [front.pose.precision, front.depth.precision],
        "bare_pose": _bare_seconds(front.pose, "pose", pose_sizes),
        "bare_depth": _bare_seconds(front.depth, "depth", depth_sizes),
        "pose_batches": dict(pose_sizes), "depth_batches": dict(depth_sizes), "peak_rss_mib": peak, "cpu_seconds": cpu,
    }


def in_child(mode: str, spec: dict) -> dict:
    env = {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", mode, json.dumps(spec)],
                          cwd=REPO, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{mode} run failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------------------------
# printing


def med(values) -> float:
    return statistics.median(values)


def fps_list(runs: list[dict]) -> str:
    return ", ".join(f"{r['frames'] / r['seconds']:.2f}" for r in runs)


def _ncnn_version() -> str:
    try:
        import ncnn
    except ImportError:
        return "not installed: runtime.engine ncnn falls back to openvino"
    return ncnn.__version__


def print_engine_summary(size, official: list[dict], slam: dict[str, list[dict]]) -> None:
    """One line per engine: whole and loop ratios to the official loop, pose stage per frame."""
    w, h = size
    o_fps = med([r["frames"] / r["seconds"] for r in official])
    o_loop = med([r["frames"] / r["loop_seconds"] for r in official])
    print(f"\n{w}x{h} engines (medians of {len(official)} alternated rounds):")
    for engine, runs in slam.items():
        n = runs[0]["frames"]
        s_fps, s_loop = med([r["frames"] / r["seconds"] for r in runs]), med([r["frames"] / r["loop_seconds"] for r in runs])
        print(f"  {engine:<9} pose {runs[0]['engine']}, depth {runs[0].get('depth_engine', '?')}: whole "
              f"{s_fps / o_fps:.2f}x, loop {s_loop / o_loop:.2f}x the official loop; pose net "
              f"{1e3 * med([r['timings'].get('pose_net', 0.0) for r in runs]) / n:.1f} ms/frame, depth net "
              f"{1e3 * med([r['timings'].get('depth_net', 0.0) for r in runs]) / n:.1f} ms/frame")


def print_floors(runs: list[dict], n: int, splits: dict, rate: float) -> None:
    """Each network stage per frame against its direct and Winograd F(4,3) floors."""
    from bench_compute_floor import floors_ms

    for kind, key in (("pose", "pose_net"), ("depth", "depth_net")):
        passes = sum(int(b) * c for b, c in runs[0][f"{kind}_batches"].items())  # pairs or keyframes
        direct, winograd = floors_ms(splits[kind], rate)
        stage = 1e3 * med([r["timings"].get(key, 0.0) for r in runs]) / n
        per = passes / n
        print(f"  {kind} net vs floors: stage {stage:.1f} ms/frame; {per:.2f} passes/frame x floor direct "
              f"{direct:.1f} ms = {per * direct:.1f} ms/frame ({stage / (per * direct) if per else float('nan'):.2f}x), "
              f"Winograd F(4,3) {winograd:.1f} ms = {per * winograd:.1f} ms/frame "
              f"({stage / (per * winograd) if per else float('nan'):.2f}x)")


def report(size, official: list[dict], slam: list[dict], label: str = "", splits: dict | None = None,
           rate: float = 0.0) -> None:
    w, h = size
    n = official[0]["frames"]
    o_fps, s_fps = med([r["frames"] / r["seconds"] for r in official]), med([r["frames"] / r["seconds"] for r in slam])
    o_loop = med([r["frames"] / r["loop_seconds"] for r in official])
    s_loop = med([r["frames"] / r["loop_seconds"] for r in slam])
    s = slam[0]
    print(f"\n{w}x{h} {label}: {n} frames, medians of {len(official)} alternated run(s); scslam engine pose/depth "
          f"{s['engine']}/{s.get('depth_engine', '?')}, "
          f"precision pose/depth {'/'.join(s['precision'])}, {s['keyframes']} keyframes, {s['loops']} loops accepted")
    print(f"  official VO loop  whole {o_fps:6.2f} frames/s   loop {o_loop:6.2f} frames/s   "
          f"(runs: {fps_list(official)})")
    print(f"  scslam run        whole {s_fps:6.2f} frames/s   loop {s_loop:6.2f} frames/s   "
          f"(runs: {fps_list(slam)}); peak RSS "
          f"{med([r['peak_rss_mib'] for r in slam]):.0f} MiB")
    print(f"  ratio scslam / official: whole {s_fps / o_fps:.2f}x, loop {s_loop / o_loop:.2f}x")
    o_cpu = med([r["cpu_seconds"] / r["frames"] for r in official])
    s_cpu = med([r["cpu_seconds"] / r["frames"] for r in slam])
    print(f"  CPU time per frame (all threads; robust to other load): official {1e3 * o_cpu:.1f} ms, scslam "
          f"{1e3 * s_cpu:.1f} ms -> ratio {o_cpu / s_cpu:.2f}x; cores busy: official "
          f"{med([r['cpu_seconds'] / r['seconds'] for r in official]):.2f}, "
          f"scslam {med([r['cpu_seconds'] / r['seconds'] for r in slam]):.2f}")
    print("  official ms/frame: " + ", ".join(
        f"{k} {1e3 * med([r['stages'].get(k, 0.0) / r['frames'] for r in official]):.1f}"
        for k in ("read", "resize", "normalise", "pose net", "chain")))
    print("  scslam ms/frame:   " + ", ".join(
        f"{label} {1e3 * med([sum(r['timings'].get(k, 0.0) for k in keys) / r['frames'] for r in slam]):.1f}"
        for label, keys in STAGES.items())
          + f", loops work (background) {1e3 * med([r['timings'].get('loops_work', 0.0) / r['frames'] for r in slam]):.1f}")
    for kind, key in (("pose net", "pose_net"), ("depth net", "depth_net")):
        stage = med([r["timings"].get(key, 0.0) for r in slam])
        bare = med([r[f"bare_{kind.split()[0]}"] for r in slam])
        batches = s[f"{kind.split()[0]}_batches"]
        print(f"  {kind}: stage {1e3 * stage / n:.1f} ms/frame, bare engine batched {1e3 * bare / n:.1f} ms/frame "
              f"-> {stage / bare if bare else float('nan'):.2f}x (batches {dict(sorted(batches.items()))})")
    if splits and rate:
        print_floors(slam, n, splits, rate)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", default=["416x128", "832x256"], help="WIDTHxHEIGHT of the networks")
    parser.add_argument("--frames", type=int, default=400, help="frames per run (sequence 06 played back and forth)")
    parser.add_argument("--runs", type=int, default=3, help="alternated runs of each (medians printed)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads of torch and OpenVINO")
    parser.add_argument("--weights", type=Path, default=SHIPPED, help="weights with DispResNet-18 and PoseResNet-18")
    parser.add_argument("--engines", nargs="+", default=["auto", "openvino", "ncnn"],
                        help="runtime.engine of the scslam runs, each alternated with the official loop")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override of the scslam runs")
    parser.add_argument("--data", type=Path, default=REPO / "runs" / "bench_official_vo", help="links and weights go here")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        mode, spec = args.child[0], json.loads(args.child[1])
        print(json.dumps(child_official(spec) if mode == "official" else child_slam(spec)))
        return
    import openvino
    import torch
    from bench_compute_floor import conv_rate, network_splits

    args.data.mkdir(parents=True, exist_ok=True)
    root = ensure_data(args.data, args.frames)
    depth, pose = official_weights(args.data, args.weights.resolve())
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical CPUs, {args.threads} threads; torch {torch.__version__}, "
          f"openvino {openvino.__version__}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"frames: {root} (KITTI 06 image_0, 1226x370, played back and forth); networks: {depth.parent} "
          f"(from {args.weights.name}); scslam overrides: {' '.join(args.overrides) or 'none'}; engines "
          f"{', '.join(args.engines)} (ncnn {_ncnn_version()})")
    torch.set_num_threads(args.threads)
    rate, where = conv_rate(tuple(int(v) for v in args.sizes[0].lower().split("x")))
    print(f"measured fp32 peak: {rate / 1e9:.0f} GMAC/s (oneDNN, {where}, batch 8, best of 7; "
          "benchmarks/bench_compute_floor.py); floors below: the networks' multiply-adds at that rate, "
          "direct convolution and Winograd F(4,3) (4x fewer multiplications in 3x3 stride-1 layers)")
    for text in args.sizes:
        size = [int(v) for v in text.lower().split("x")]
        spec = {"root": str(root), "size": size, "threads": args.threads, "depth": str(depth), "pose": str(pose),
                "overrides": args.overrides}
        variants = {engine: {**spec, "overrides": [*args.overrides, f"runtime.engine={engine}"]} for engine in args.engines}
        for variant in variants.values():
            in_child("slam", {**variant, "warm_only": True})  # converts the networks into the cache (not timed)
        official, slam = [], {engine: [] for engine in variants}
        for run in range(args.runs):  # round by round: the official loop, then each engine
            official.append(in_child("official", spec))
            line = f"official {official[-1]['frames'] / official[-1]['seconds']:.2f}"
            for engine, variant in variants.items():
                slam[engine].append(in_child("slam", variant))
                line += f", scslam {engine} {slam[engine][-1]['frames'] / slam[engine][-1]['seconds']:.2f}"
            print(f"  {text}: run {run + 1}/{args.runs}: {line} frames/s", flush=True)
        splits = network_splits(tuple(size))
        for engine in variants:
            report(size, official, slam[engine], f"runtime.engine={engine}", splits, rate)
        print_engine_summary(size, official, slam)
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
