"""What the engine tests share: random input images, the relative error they bound, and networks
whose batch-norm statistics are away from (0, 1)."""

from __future__ import annotations

import numpy as np
import torch


def random_images(n: int, size: tuple[int, int], seed: int = 0) -> list[np.ndarray]:
    """``n`` uint8 RGB images of ``size`` (W, H), uniform noise from ``seed``."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]


def relative_error(a, b) -> float:
    """The largest absolute difference over the largest magnitude of ``b``."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def perturbed_bn(net: torch.nn.Module) -> torch.nn.Module:
    """``net`` in eval mode with batch-norm statistics away from (0, 1), so a wrong folding of them would show."""
    g = torch.Generator().manual_seed(5)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(0.1 * torch.randn(m.num_features, generator=g))
            m.running_var.copy_(0.5 + torch.rand(m.num_features, generator=g))
    return net.eval()
