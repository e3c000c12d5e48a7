"""Speed of the depth and pose networks on this machine, and what bf16 autocast costs in accuracy.

    python benchmarks/bench_networks.py             # ms/frame table (a few minutes on 2 cores)
    python benchmarks/bench_networks.py --quick     # 416x128 only, fewer runs
    python benchmarks/bench_networks.py --accuracy  # bf16 vs fp32 on KITTI frames
    python benchmarks/bench_networks.py --accuracy --weights FILE   # ... with trained weights
    python benchmarks/bench_networks.py --engines --threads 2      # OpenVINO against ncnn, alternated

``--engines``: the engines of :mod:`frontend.engines` on PoseResNet-18 and DispResNet-18 with
random weights, fp32 (and OpenVINO bf16 for depth where the CPU has it), every engine timed once
a round, ``--runs`` rounds, medians in ms per frame (per pair for the pose network; ncnn runs a
batch image by image, so it is timed at batch 1). Set ``OMP_WAIT_POLICY=PASSIVE`` as ``scslam``
does: ncnn's OpenMP threads otherwise spin and, under other load, wait for each other.

Timings: median over ``--runs`` timed forward passes after ``--warmup`` untimed ones, under
``torch.inference_mode``, random weights (speed does not depend on them), divided by the batch
size. Columns: fp32 (contiguous), fp32 + channels_last, bf16 autocast + channels_last, and the
bf16 inference copy the predictors run (batch norm folded, weights cast to bf16 once, channels
last, pose decoder in float32; ``frontend.networks.fuse``). PoseResNet
times one pair per frame. The machine's load average is printed before and after, since other
processes on the cores change the figures.

Accuracy: depth abs_rel between the bf16 and fp32 outputs, and for poses the relative
translation difference ``|t_bf16 - t_fp32| / |t_fp32|`` and rotation-angle difference
``angle(R_bf16^T R_fp32) / angle(R_fp32)`` over consecutive KITTI odometry frames, for three kinds
of weights: random (the initialisation), perturbed (each tensor plus ``--perturb`` times its
standard deviation of Gaussian noise, batch-norm statistics then re-estimated on the frames) and
briefly trained (``--train-steps`` Adam steps from the random weights at 224x64:
depth regressing a flat-ground depth prior of 1-80 m, pose regressing the ground-truth
frame-to-frame motion, both in units of 10 m; ResNet-18 only), whose outputs span wider ranges,
unlike random weights whose depth is nearly constant.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]

from frontend.inference import DepthPredictor, PosePredictor, fast_bf16_available, preprocess
from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.fuse import inference_copy

NETS = {
    "DispResNet-18": lambda: build_depth_net("dispresnet", 18),
    "DispResNet-50": lambda: build_depth_net("dispresnet", 50),
    "PoseResNet-18": lambda: build_pose_net("poseresnet", 18),
}


def _load() -> str:
    try:
        one, five, fifteen = os.getloadavg()
        return f"load average {one:.2f} {five:.2f} {fifteen:.2f}"
    except OSError:
        return "load average unknown"


def _time_one(
    net: torch.nn.Module,
    is_pose: bool,
    batch: int,
    size: tuple[int, int],
    mode: str,
    runs: int,
    warmup: int,
) -> float:
    w, h = size
    cl = mode != "fp32"
    autocast = mode == "autocast+cl"
    fmt = torch.channels_last if cl else torch.contiguous_format
    net = net.to(memory_format=fmt)
    x = torch.randn(batch, 3, h, w).contiguous(memory_format=fmt)
    y = torch.randn(batch, 3, h, w).contiguous(memory_format=fmt)
    if mode == "bf16 copy":  # what the predictors run: BN folded, weights cast once
        net = inference_copy(net, torch.bfloat16).to(memory_format=fmt)
        x, y = x.to(torch.bfloat16), y.to(torch.bfloat16)
    times = []
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        for i in range(warmup + runs):
            t0 = time.perf_counter()
            net(x, y) if is_pose else net.depth(x)
            if i >= warmup:
                times.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(times) / batch


def bench_speed(args: argparse.Namespace) -> None:
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    batches = [int(b) for b in args.batches.split(",")]
    modes = ["fp32", "fp32+cl", "autocast+cl", "bf16 copy"]
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}, "
        f"fast bf16: {fast_bf16_available(torch.device('cpu'))}"
    )
    print(f"before: {_load()}")
    print(
        f"{'network':<15} {'size':>8} {'batch':>5} " + " ".join(f"{m + ' ms':>14}" for m in modes)
    )
    for name in args.nets.split(","):
        torch.manual_seed(0)
        net = NETS[name]().eval()
        for size in sizes:
            for batch in batches:
                cells = [
                    _time_one(net, name.startswith("Pose"), batch, size, m, args.runs, args.warmup)
                    for m in modes
                ]
                print(
                    f"{name:<15} {size[0]:>4}x{size[1]:<3} {batch:>5} "
                    + " ".join(f"{c:>14.1f}" for c in cells),
                    flush=True,
                )
    print(f"after: {_load()}")


def _engine_candidates(net: torch.nn.Module, kind: str, size: tuple[int, int], threads: int, cache) -> dict:
    """label -> (engine, batch) of the engines :func:`bench_engines` alternates."""
    from frontend.engines import cpu_bf16_flags, ncnn_available
    from frontend.engines.ncnn_engine import NcnnEngine
    from frontend.engines.openvino_engine import OpenVINOEngine

    out = {"openvino b1": (OpenVINOEngine(net, kind, size, "fp32", cache, threads=threads), 1),
           "openvino b8": (OpenVINOEngine(net, kind, size, "fp32", cache, threads=threads), 8)}
    if ncnn_available():
        out["ncnn (Winograd)"] = (NcnnEngine(net, kind, size, "fp32", cache, threads=threads), 1)
        out["ncnn, Winograd off"] = (NcnnEngine(net, kind, size, "fp32", cache, threads=threads, winograd=False), 1)
    if kind == "depth" and cpu_bf16_flags():
        out["openvino bf16 b8"] = (OpenVINOEngine(net, kind, size, "bf16", cache, threads=threads), 8)
    return out


def bench_engines(args: argparse.Namespace) -> None:
    """fp32 ms per frame of each engine, alternated round by round (every engine once a round)."""
    from frontend.engines import ModelCache, cpu_avx512_flags

    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    cache = ModelCache(args.cache_dir or None)
    threads = torch.get_num_threads()
    from scslam.runtime import cpu_model

    print(f"{cpu_model()}, {threads} threads, AVX-512 {cpu_avx512_flags()}, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}; random weights and inputs; "
          f"medians of {args.runs} rounds; {_load()}")
    for name in ("PoseResNet-18", "DispResNet-18"):
        kind = "pose" if name.startswith("Pose") else "depth"
        torch.manual_seed(0)
        net = NETS[name]().eval()
        for w, h in sizes:
            cands = _engine_candidates(net, kind, (w, h), threads, cache)
            inputs = {label: [np.random.default_rng(0).standard_normal((b, 3, h, w), dtype=np.float32)
                              for _ in range(1 if kind == "depth" else 2)] for label, (_, b) in cands.items()}
            for label, (engine, _) in cands.items():
                engine.load()  # converted once into the cache, then read
                engine(*inputs[label])  # warm-up
            times: dict[str, list[float]] = {label: [] for label in cands}
            for _ in range(args.runs):
                for label, (engine, batch) in cands.items():
                    t0 = time.perf_counter()
                    engine(*inputs[label])
                    times[label].append(1e3 * (time.perf_counter() - t0) / batch)
            cells = ", ".join(f"{label} {statistics.median(v):.1f}" for label, v in times.items())
            print(f"{name} {w}x{h} ms/frame: {cells} ({_load()})", flush=True)


def _kitti_frames(data: Path, count: int) -> list[np.ndarray]:
    import cv2

    folder = data / "kitti_odometry" / "sequences" / "06" / "image_0"
    files = sorted(folder.glob("*.png"))[:count]
    if len(files) < 2:
        raise SystemExit(f"{folder}: KITTI frames not found (set --data or SCSLAM_SHARED_DATA)")
    return [
        cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2RGB) for f in files
    ]


def _perturb(net: torch.nn.Module, scale: float, calib: list[torch.Tensor]) -> None:
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in net.parameters():
            spread = float(p.std()) if p.numel() > 1 else float(p.abs().mean()) + 1e-3
            p.add_(scale * spread * torch.randn(p.shape, generator=gen))
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.reset_running_stats()
                m.momentum = None  # cumulative average over the calibration passes
        net.train()
        for args in calib:
            net(*args) if isinstance(args, tuple) else net.depth(args)
    net.eval()


def _ground_prior(n: int, size: tuple[int, int]) -> torch.Tensor:
    """Depth of a flat road seen by KITTI's camera (1.65 m high), 1..80 m, in units of 10 m
    (network-like units of 0.1..8): ``(n, 1, H, W)``."""
    w, h = size
    f = 707.0912 * w / 1226.0
    v0 = 183.1104 * h / 370.0
    v = torch.arange(h, dtype=torch.float32) + 0.5
    depth = torch.where(
        v > v0 + 1e-3, f * 1.65 / (v - v0).clamp(min=1e-3), torch.full_like(v, 80.0)
    )
    return (depth.clamp(1.0, 80.0) / 10.0).view(1, 1, h, 1).expand(n, 1, h, w).contiguous()


def _train(net: torch.nn.Module, steps: int, batches: list, targets: list) -> None:
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    net.train()
    for step in range(steps):
        args, target = batches[step % len(batches)], targets[step % len(targets)]
        if isinstance(args, tuple):
            loss = (net(*args) - target).abs().mean()
        else:
            loss = (torch.log(net.depth(args)) - torch.log(target)).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()


def _gt_motion(data: Path, count: int) -> torch.Tensor:
    from frontend.geometry import mat2pose_vec
    from scslam.trajectory import read_kitti_poses

    P = read_kitti_poses(data / "kitti_odometry" / "poses" / "06.txt")[:count]
    T = np.linalg.inv(P[1:]) @ P[:-1]  # T_{t+1}_t
    T[:, :3, 3] /= 10.0  # the depth prior's units of 10 m
    return mat2pose_vec(torch.from_numpy(T)).float()


def _angle(R: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))


def _from_file(path: str, kind: str):
    """The ``kind`` network of a weights file, or (None, None) when the file has none."""
    from frontend.networks.checkpoints import inspect_weights, load_depth_net, load_pose_net

    info = inspect_weights(path)
    if kind not in info["nets"]:
        return None, None
    net, meta = (load_depth_net if kind == "depth" else load_pose_net)(path)
    meta["description"] = info["nets"][kind]["description"]
    return net, meta


def bench_accuracy(args: argparse.Namespace) -> None:
    size = tuple(int(v) for v in args.accuracy_size.split("x"))
    frames = _kitti_frames(Path(args.data), args.frames)
    x = preprocess(frames, size)
    print(
        f"{len(frames)} KITTI 06 frames at {size[0]}x{size[1]}; perturbation {args.perturb} x std; {_load()}"
    )
    gt = _gt_motion(Path(args.data), len(frames))
    pairs = [(x[:-1], x[1:])]
    train_size = (224, 64)  # about half size (multiples of 32), to keep this quick
    xs = preprocess(frames, train_size)
    if not args.weights:
        print(
            f"training: {args.train_steps} Adam steps at {train_size[0]}x{train_size[1]}",
            flush=True,
        )
    kinds = ("random", "perturbed", "trained") if not args.weights else ("file",)
    for weights in kinds:
        depth_names = {"trained": ("DispResNet-18",), "file": ("file",)}.get(
            weights, ("DispResNet-18", "DispResNet-50")
        )
        for name in depth_names:
            torch.manual_seed(0)
            if weights == "file":
                net, meta = _from_file(args.weights, "depth")
                if net is None:
                    continue
                name = meta["description"]
            else:
                net = NETS[name]().eval()
            if weights == "perturbed":
                _perturb(net, args.perturb, [x])
            elif weights == "trained":
                _train(net, args.train_steps, [xs], [_ground_prior(len(frames), train_size)])
            d32 = DepthPredictor(net, size, bf16=False).predict(frames)
            d16 = DepthPredictor(net, size, bf16=True).predict(frames)
            rel = np.abs(d16 - d32) / d32
            print(
                f"{weights:>9} {name}: depth abs_rel {100 * rel.mean():.3f} %, max rel {100 * rel.max():.2f} %, "
                f"fp32 depth range {d32.min():.2f}..{d32.max():.2f}",
                flush=True,
            )
        torch.manual_seed(0)
        pose_name = "PoseResNet-18"
        if weights == "file":
            net, meta = _from_file(args.weights, "pose")
            if net is None:
                continue
            pose_name = meta["description"]
        else:
            net = NETS[pose_name]().eval()
        if weights == "perturbed":
            _perturb(net, args.perturb, pairs)
        elif weights == "trained":
            _train(net, args.train_steps, [(xs[:-1], xs[1:])], [gt])
        T32 = PosePredictor(net, size, bf16=False).predict_sequence(frames)
        T16 = PosePredictor(net, size, bf16=True).predict_sequence(frames)
        dt = np.linalg.norm(T16[:, :3, 3] - T32[:, :3, 3], axis=1) / np.linalg.norm(
            T32[:, :3, 3], axis=1
        )
        dr = _angle(np.transpose(T16[:, :3, :3], (0, 2, 1)) @ T32[:, :3, :3]) / _angle(
            T32[:, :3, :3]
        )
        print(
            f"{weights:>9} {pose_name}: translation rel diff mean {100 * dt.mean():.2f} % (max {100 * dt.max():.2f} %), "
            f"rotation rel diff mean {100 * dr.mean():.2f} % (max {100 * dr.max():.2f} %), "
            f"|t| {np.linalg.norm(T32[:, :3, 3], axis=1).mean():.2e}, angle {np.degrees(_angle(T32[:, :3, :3])).mean():.3f} deg",
            flush=True,
        )


def main() -> None:
    data = os.environ.get("SCSLAM_SHARED_DATA", str(REPO.parent / "shared" / "data"))
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--nets", default=",".join(NETS))
    ap.add_argument("--sizes", default="416x128,832x256")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="416x128 only, 3 runs")
    ap.add_argument("--engines", action="store_true",
                    help="the inference engines (OpenVINO batch 1 / 8, ncnn with and without Winograd, "
                         "OpenVINO bf16 for depth where native) alternated, fp32 ms/frame, instead of torch modes")
    ap.add_argument("--threads", type=int, default=0, help="torch's and the engines' threads (0: torch's default)")
    ap.add_argument("--cache-dir", default="", help="conversion cache of --engines (default: runtime.cache_dir's)")
    ap.add_argument(
        "--accuracy", action="store_true", help="bf16 vs fp32 on KITTI frames instead of timings"
    )
    ap.add_argument("--data", default=data, help="shared data folder (kitti_odometry/ inside)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--accuracy-size", default="416x128", help="WxH of the --accuracy comparison")
    ap.add_argument("--perturb", type=float, default=0.3)
    ap.add_argument("--train-steps", type=int, default=30)
    ap.add_argument(
        "--weights", default="", help="--accuracy with the networks of this weights file instead"
    )
    args = ap.parse_args()
    if args.quick:
        args.sizes, args.runs = "416x128", 3
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.engines:
        bench_engines(args)
    elif args.accuracy:
        bench_accuracy(args)
    else:
        bench_speed(args)


if __name__ == "__main__":
    main()
