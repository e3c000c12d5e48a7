"""Run-time settings resolved once, at the edge: device, threads and seeds."""

from __future__ import annotations

import random

import numpy as np

from scslam.errors import ConfigError


def resolve_device(name: str) -> str:
    """Turn ``auto`` into ``cuda`` when a GPU is present (else ``cpu``); check other names.

    Returns a string suitable for ``torch.device``.
    """
    import torch

    name = (name or "auto").strip().lower()
    if name == "auto":
        if torch.cuda.is_available():
            return "cuda"
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return "mps"
        return "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"runtime.device: expected auto, cpu, cuda, cuda:N or mps, got {name!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"runtime.device: {name} requested but torch {torch.__version__} sees no CUDA GPU")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ConfigError(f"runtime.device: {name} requested but only {torch.cuda.device_count()} GPU(s) exist")
    return str(dev)


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's generators."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def set_threads(threads: int) -> None:
    """Set torch's CPU thread count (0 keeps torch's default)."""
    if threads < 0:
        raise ConfigError(f"runtime.threads: expected 0 or a positive number, got {threads}")
    if threads:
        import torch

        torch.set_num_threads(threads)
