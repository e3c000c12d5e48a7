"""What 2.5x the official VO loop asks of this CPU: the pose network's arithmetic floor.

The whole ``scslam run`` runs PoseNet on every frame, as the official loop does. However well the
rest is hidden, a frame cannot cost less than PoseResNet-18's multiply-adds at the fastest rate
this CPU reaches on its convolutions. This script measures, in one process:

- the official loop's time per frame (``bench_official_vo.child_official``: imageio read,
  skimage resize, normalisation, PoseResNet-18 fp32 batch 1 in torch, chaining) on the shared
  KITTI 06 frames, and what 2.5x of it leaves per frame;
- PoseResNet-18's multiply-adds at the size (``torch.utils.flop_counter``);
- the fastest fp32 rate of the CPU on the network's own 3x3 convolution shapes (oneDNN through
  torch, channels-last, batch 8; best of several runs), and OpenVINO's PoseResNet-18 at batch 8;
- the floor, multiply-adds over that rate, against the time 2.5x allows; and the floor of
  Winograd F(4,3), which does the 3x3 stride-1 layers' work with 4x fewer multiplications
  (:func:`conv_macs_split`, :func:`floors_ms`; ``bench_official_vo.py`` prints both per stage).

    .venv/bin/python benchmarks/bench_compute_floor.py [--sizes 416x128 832x256] [--threads 2]

State the CPU model (printed) with the figures.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_official_vo import REPO, child_official, ensure_data, official_weights

from scslam.runtime import cpu_model


def network_macs(size: tuple[int, int]) -> tuple[float, float]:
    """Multiply-adds of PoseResNet-18 (one pair) and DispResNet-18 (one image) at ``size``."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from frontend.networks.disp_resnet import DispResNet
    from frontend.networks.pose_resnet import PoseResNet

    w, h = size
    x = torch.randn(1, 3, h, w)
    out = []
    for net, inputs in ((PoseResNet(18).eval(), (x, x)), (DispResNet(18).eval(), (x,))):
        with FlopCounterMode(display=False) as counter, torch.no_grad():
            net(*inputs)
        out.append(counter.get_total_flops() / 2.0)
    return out[0], out[1]


#: Winograd F(4,3) computes a 4x4 output tile of a 3x3 convolution with 6x6 = 36 multiplications
#: where direct convolution needs 16 x 9 = 144: 4x fewer (transforms not counted: a lower bound).
WINOGRAD_F43_GAIN = 144.0 / 36.0


def conv_macs_split(net, inputs) -> tuple[float, float]:
    """Multiply-adds of one forward pass of ``net`` on ``inputs``: ``(in 3x3 stride-1 undilated
    ungrouped convolutions, everywhere else)``; the first part is what Winograd F(4,3) can do
    with 4x fewer multiplications. Counted per convolution from its output size (hooks), the rest
    (other layers) as the whole count minus the convolutions'."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    winograd = [0.0]

    def hook(module, args, output):
        if (module.kernel_size == (3, 3) and module.stride == (1, 1) and module.dilation == (1, 1)
                and module.groups == 1):
            winograd[0] += output.numel() * module.in_channels * 9

    handles = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    try:
        with FlopCounterMode(display=False) as counter, torch.no_grad():
            net(*inputs)
    finally:
        for h in handles:
            h.remove()
    total = counter.get_total_flops() / 2.0
    return winograd[0], total - winograd[0]


def floors_ms(split: tuple[float, float], rate: float) -> tuple[float, float]:
    """``(direct, Winograd F(4,3))`` floors in ms of a forward pass whose multiply-adds are
    ``split`` (:func:`conv_macs_split`) at ``rate`` multiply-adds per second."""
    fast, other = split
    return 1e3 * (fast + other) / rate, 1e3 * (fast / WINOGRAD_F43_GAIN + other) / rate


def network_splits(size: tuple[int, int]) -> dict[str, tuple[float, float]]:
    """:func:`conv_macs_split` of PoseResNet-18 (one pair) and DispResNet-18 (one image) at ``size``."""
    import torch

    from frontend.networks.disp_resnet import DispResNet
    from frontend.networks.pose_resnet import PoseResNet

    w, h = size
    x = torch.randn(1, 3, h, w)
    return {"pose": conv_macs_split(PoseResNet(18).eval(), (x, x)),
            "depth": conv_macs_split(DispResNet(18).eval(), (x,))}


def best_of(fn, runs: int = 7) -> float:
    fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def conv_rate(size: tuple[int, int], batch: int = 8) -> tuple[float, str]:
    """Fastest fp32 multiply-add rate (MAC/s) over ResNet-18's 3x3 stage shapes at ``size``."""
    import torch
    import torch.nn.functional as F

    w, h = size
    best, where = 0.0, ""
    with torch.inference_mode():
        for stage, c in enumerate((64, 128, 256, 512)):
            s = 4 * 2 ** stage
            x = torch.randn(batch, c, h // s, w // s).contiguous(memory_format=torch.channels_last)
            k = torch.randn(c, c, 3, 3).contiguous(memory_format=torch.channels_last)
            sec = best_of(lambda x=x, k=k: F.conv2d(x, k, padding=1))
            rate = batch * c * c * 9 * (h // s) * (w // s) / sec
            if rate > best:
                best, where = rate, f"{c} channels at {w // s}x{h // s}"
    return best, where


def openvino_pose_ms(size: tuple[int, int], weights: Path, batch: int = 8) -> float:
    import torch

    from frontend.inference import PosePredictor

    pred = PosePredictor.from_weights(weights, size=size, batch_size=batch, bf16=False, engine="openvino")
    w, h = size
    x = torch.randn(batch, 3, h, w)
    return 1e3 * best_of(lambda: pred.predict_tensor(x, x)) / batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="+", default=["416x128", "832x256"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=150, help="frames of the official loop (KITTI 06 back and forth)")
    ap.add_argument("--data", type=Path, default=REPO / "runs" / "bench_official_vo")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    args.data.mkdir(parents=True, exist_ok=True)
    root = ensure_data(args.data, args.frames)
    weights = REPO / "weights" / "scslam-synth-r18-224x64.pth"
    _, pose_file = official_weights(args.data, weights)
    rows = []
    for text in args.sizes:
        size = tuple(int(v) for v in text.split("x"))
        runs = [child_official({"size": size, "threads": args.threads, "pose": str(pose_file), "root": str(root)})
                for _ in range(2)]
        official_ms = 1e3 * statistics.median(r["loop_seconds"] / (r["frames"] - 1) for r in runs)
        macs, depth_macs = network_macs(size)
        rate, where = conv_rate(size)
        try:
            ov = openvino_pose_ms(size, weights)
        except Exception as e:  # noqa: BLE001 - OpenVINO missing: the floor still holds
            print(f"OpenVINO not measured: {e}")
            ov = float("nan")
        wino = floors_ms(network_splits(size)["pose"], rate)[1]
        rows.append((text, official_ms, official_ms / 2.5, macs, rate, where, 1e3 * macs / rate, ov,
                     1e3 * depth_macs / rate, wino))
    print(f"\n{cpu_model()}, {args.threads} threads, float32; load average {' '.join(Path('/proc/loadavg').read_text().split()[:3])}\n")
    print("| size | official loop, ms/frame | 2.5x allows, ms/frame | PoseResNet-18 | fastest conv rate here | "
          "PoseNet floor (direct), ms/frame | PoseNet floor (Winograd F(4,3)), ms/frame | "
          "OpenVINO PoseNet batch 8, ms/frame | DispResNet-18 floor, ms/keyframe | 2.5x possible in fp32 (direct)? |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for text, off, allow, macs, rate, where, floor, ov, depth_floor, wino in rows:
        left = allow - floor
        verdict = ("no: the pose net alone exceeds it" if left <= 0 else
                   f"only if everything else fits in {left:.1f} ms/frame: the depth network alone takes all of "
                   f"that with a keyframe every {depth_floor / left:.1f} frames")
        print(f"| {text} | {off:.1f} | {allow:.1f} | {macs / 1e9:.2f} GMAC | {rate / 1e9:.0f} GMAC/s ({where}) | "
              f"{floor:.1f} | {wino:.1f} | {ov:.1f} | {depth_floor:.1f} | {verdict} |")


if __name__ == "__main__":
    main()
