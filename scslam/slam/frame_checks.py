"""The per-frame API's checks of what a caller hands :meth:`scslam.Slam.track`: each raises a
one-line :class:`~scslam.errors.SlamInputError` naming the frame, and the frame is not tracked."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from scslam.datasets.base import time_order_problem
from scslam.errors import SlamInputError


def check_rgb(image: Any, n: int, shape: tuple[int, ...] | None) -> None:
    """``image`` of frame ``n`` is an ``(H, W, 3)`` uint8 array, of ``shape`` when given."""
    if not isinstance(image, np.ndarray):
        raise SlamInputError(f"frame {n}: expected a numpy (H, W, 3) uint8 RGB image, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise SlamInputError(f"frame {n}: expected a uint8 RGB image, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise SlamInputError(f"frame {n}: expected an (H, W, 3) RGB image, got shape {image.shape}")
    if shape is not None and image.shape != shape:
        raise SlamInputError(f"frame {n}: expected shape {shape} like the first frame (or size), got {image.shape}")


def check_full_image(full: Any, image: Any, n: int) -> None:
    """``full``, frame ``n`` at the camera's own size, is an RGB image at least ``image``'s size."""
    if not isinstance(full, np.ndarray) or full.dtype != np.uint8 or full.ndim != 3 or full.shape[2] != 3:
        what = type(full).__name__ if not isinstance(full, np.ndarray) else f"{full.dtype} {full.shape}"
        raise SlamInputError(f"frame {n}: full_image: expected a numpy (H, W, 3) uint8 RGB image, got {what}")
    if isinstance(image, np.ndarray) and image.ndim == 3 and (
            full.shape[0] < image.shape[0] or full.shape[1] < image.shape[1]):
        raise SlamInputError(f"frame {n}: full_image: expected the frame at its own size, at least "
                             f"{image.shape[1]}x{image.shape[0]}, got {full.shape[1]}x{full.shape[0]}")


def checked_time(stamp: Any, n: int, previous: float | None) -> float:
    """``stamp`` of frame ``n`` as a finite float later than ``previous`` (the frame before's,
    None for the first: the rule of ``data.timestamps`` files, one increasing time per frame)."""
    try:
        t = float(stamp)
    except (TypeError, ValueError):
        raise SlamInputError(f"frame {n}: time must be a number, got {stamp!r}") from None
    if not math.isfinite(t):
        raise SlamInputError(f"frame {n}: time must be finite, got {t}")
    problem = time_order_problem(previous, t) if previous is not None else None
    if problem:
        raise SlamInputError(f"frame {n}: time {problem}")
    return t
