"""Shape checks shared by the front end's geometry functions."""

from __future__ import annotations

import torch

from frontend.errors import FrontendError


def check_shape(x: torch.Tensor, fn: str, name: str, shape: tuple) -> None:
    """Raise :class:`FrontendError` unless ``x`` is a tensor matching ``shape``.

    ``shape`` holds ints (exact sizes) and ``None`` (any size).
    """
    if not isinstance(x, torch.Tensor):
        raise FrontendError(f"{fn}: {name} must be a torch.Tensor, got {type(x).__name__}")
    ok = x.dim() == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise FrontendError(f"{fn}: {name} must have shape {want}, got {tuple(x.shape)}")


def check_transform(T: torch.Tensor, fn: str, name: str = "T") -> None:
    if not isinstance(T, torch.Tensor) or T.dim() != 3 or T.shape[-2:] not in ((4, 4), (3, 4)):
        got = tuple(T.shape) if isinstance(T, torch.Tensor) else type(T).__name__
        raise FrontendError(f"{fn}: {name} must have shape (B, 4, 4) or (B, 3, 4), got {got}")
