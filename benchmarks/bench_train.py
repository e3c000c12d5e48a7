"""Training-step speed of SC-Depth (DispResNet + PoseResNet, 3-frame snippets, both directions).

Prints seconds per optimisation step (forward, loss, backward, Adam) for fp32 and for bfloat16
autocast + channels_last, on random snippets already in memory, and the time to load and
augment one batch from a rendered synthetic sequence.

    .venv/bin/python benchmarks/bench_train.py --size 208x64 --batch 4 --steps 10
    .venv/bin/python benchmarks/bench_train.py --size 416x128 --batch 4 --steps 10   # the KITTI training size
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np
import torch

from frontend.losses import LossConfig
from frontend.networks import build_depth_net, build_pose_net
from frontend.train import SCDepthModel, compute_loss
from scslam.cli import parse_size


def step_times(size, batch, steps, bf16, channels_last, device):
    w, h = size
    torch.manual_seed(0)
    model = SCDepthModel(build_depth_net(), build_pose_net(), 1, channels_last).to(device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    K = torch.tensor([[0.58 * w, 0, w / 2], [0, 1.92 * h, h / 2], [0, 0, 1.0]]).expand(batch, 3, 3)
    batch_data = {"tgt": torch.randn(batch, 3, h, w), "refs": torch.randn(batch, 2, 3, h, w), "K": K.clone()}
    batch_data = {k: v.to(device) for k, v in batch_data.items()}
    cfg = LossConfig(min_valid=0)
    times = []
    for i in range(steps + 2):
        t0 = time.perf_counter()
        terms = compute_loss(model, batch_data, cfg, bf16)
        opt.zero_grad()
        terms.total.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i >= 2:  # warm-up steps excluded
            times.append(time.perf_counter() - t0)
    return times


def loading_time(size, batch, reps=5):
    from frontend.augment import AugmentConfig
    from frontend.data import SnippetDataset
    from scslam.datasets import KittiOdometry
    from scslam.synth import synthesize_sequence

    with tempfile.TemporaryDirectory() as tmp:
        synthesize_sequence(tmp, "s", "straight", frames=12, size=size, moving_objects=1, seed=0)
        ds = SnippetDataset([KittiOdometry(tmp, "s", camera=2, size=size)], augment=AugmentConfig())
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for _ in range(reps):
            for _ in range(batch):
                ds[(int(rng.integers(len(ds))), 0, int(rng.integers(1 << 30)))]
        return (time.perf_counter() - t0) / reps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=parse_size, default="208x64", metavar="WxH", help="training image size")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    size = args.size
    device = torch.device(args.device)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {device}, "
          f"size {size[0]}x{size[1]}, batch {args.batch}")
    for name, bf16, cl in (("fp32", False, False), ("bf16+channels_last", True, True)):
        t = step_times(size, args.batch, args.steps, bf16, cl, device)
        print(f"  {name:20s} {statistics.median(t):.3f} s/step, {1 / statistics.median(t):.2f} iterations/s "
              f"(median of {len(t)}, min {min(t):.3f} s)")
    print(f"  data: {loading_time(size, args.batch):.3f} s to load and augment one batch of snippets")


if __name__ == "__main__":
    main()
