"""Multi-process training (``torchrun``, DDP): joining the process group, this process's device,
and the networks wrapped for it."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist
from torch import nn


def init_distributed(device: str | torch.device = "cpu") -> tuple[int, int]:
    """Join the process group ``torchrun`` describes (env ``RANK``, ``WORLD_SIZE``,
    ``MASTER_ADDR``...) when ``WORLD_SIZE > 1``; NCCL for CUDA devices, else gloo.

    Returns:
        ``(rank, world_size)``; ``(0, 1)`` outside torchrun.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size()


def local_device(device: str | torch.device) -> torch.device:
    """``device`` with the CUDA index of this process's ``LOCAL_RANK`` under torchrun."""
    device = torch.device(device)
    if device.type == "cuda" and device.index is None and "LOCAL_RANK" in os.environ:
        return torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    return device


def rank_and_world() -> tuple[int, int]:
    """``(rank, world_size)`` of the joined process group; ``(0, 1)`` without one."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def distributed_model(core: nn.Module, device: torch.device, world: int) -> nn.Module:
    """``core`` wrapped in ``DistributedDataParallel`` when ``world > 1``, else ``core`` itself."""
    if world <= 1:
        return core
    ids = [device.index] if device.type == "cuda" and device.index is not None else None
    # Heads of unused scales get no gradient, hence find_unused_parameters.
    return nn.parallel.DistributedDataParallel(core, device_ids=ids, find_unused_parameters=True)
