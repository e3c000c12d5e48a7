"""Training-time augmentation of snippets: random scale-and-crop, horizontal flip, normalisation.

Every frame of a snippet gets the same transform, and the intrinsics follow it (through
:mod:`frontend.geometry`'s helpers, pixel-centre convention). Randomness comes only from the
``numpy.random.Generator`` passed in, so a sample is reproducible from its seed (the training
loop derives one per draw; see :mod:`frontend.data`).

Images enter as ``(N, 3, H, W)`` float tensors with values in ``[0, 255]`` and leave normalised
as the networks expect: ``(x / 255 - 0.45) / 0.225``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from frontend.errors import FrontendError
from frontend.geometry import crop_intrinsics, flip_intrinsics, resize_intrinsics

#: Normalisation of every SC-Depth network input.
MEAN = 0.45
STD = 0.225


@dataclass
class AugmentConfig:
    """Which augmentations to draw (defaults: the release's training transform).

    Attributes:
        scale_crop: zoom each axis by an independent factor in ``[1, max_scale]`` and crop a
            random window of the original size.
        max_scale: largest zoom factor.
        flip: mirror left-right with probability 0.5.
    """

    scale_crop: bool = True
    max_scale: float = 1.15
    flip: bool = True

    def __post_init__(self) -> None:
        if self.max_scale < 1.0:
            raise FrontendError(f"AugmentConfig.max_scale: expected >= 1, got {self.max_scale}")


def images_to_tensor(images: Sequence[np.ndarray]) -> torch.Tensor:
    """Stack ``N`` uint8 ``(H, W, 3)`` RGB images into a float32 ``(N, 3, H, W)`` tensor in [0, 255]."""
    if not images:
        raise FrontendError("images_to_tensor: no images given")
    shape = images[0].shape
    for img in images:
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape != shape:
            raise FrontendError(
                f"images_to_tensor: expected uint8 (H, W, 3) RGB images of one size, got "
                f"{img.dtype} {img.shape} beside {shape}"
            )
    arr = np.ascontiguousarray(np.stack(images).transpose(0, 3, 1, 2))
    return torch.from_numpy(arr).to(torch.float32)


def normalize(x: torch.Tensor) -> torch.Tensor:
    """``(x / 255 - 0.45) / 0.225`` for images with values in [0, 255]; any shape."""
    return (x / 255.0 - MEAN) / STD


def random_scale_crop(
    x: torch.Tensor, K: np.ndarray, rng: np.random.Generator, max_scale: float = 1.15
) -> tuple[torch.Tensor, np.ndarray]:
    """Zoom by ``(sx, sy)`` drawn uniformly in ``[1, max_scale]`` and crop back to ``(H, W)``.

    The zoomed size is ``(int(W * sx), int(H * sy))`` (bilinear, ``align_corners=False``), the
    crop offset uniform over the valid positions; ``K`` is resized to the zoomed size exactly,
    then cropped.

    Args:
        x: ``(N, C, H, W)`` float images.
        K: ``(3, 3)`` intrinsics of ``x``.
        rng: source of the random draws.
        max_scale: largest zoom per axis.

    Returns:
        ``(x', K')``: ``(N, C, H, W)`` images and the float64 ``(3, 3)`` intrinsics of the crop.
    """
    _, _, H, W = x.shape
    sx, sy = rng.uniform(1.0, max_scale, 2)
    sw, sh = int(W * sx), int(H * sy)
    oy = int(rng.integers(sh - H + 1))
    ox = int(rng.integers(sw - W + 1))
    if (sw, sh) != (W, H):
        x = F.interpolate(x, size=(sh, sw), mode="bilinear", align_corners=False)
    K = crop_intrinsics(resize_intrinsics(K, (W, H), (sw, sh)), ox, oy)
    return x[:, :, oy : oy + H, ox : ox + W], K


def random_flip(
    x: torch.Tensor, K: np.ndarray, rng: np.random.Generator, p: float = 0.5
) -> tuple[torch.Tensor, np.ndarray]:
    """Mirror left-right with probability ``p`` (one draw); ``K`` follows (``cx' = W - 1 - cx``).

    Args:
        x: ``(N, C, H, W)`` images.
        K: ``(3, 3)`` intrinsics.
        rng: source of the draw.

    Returns:
        ``(x', K')``.
    """
    if rng.random() < p:
        return torch.flip(x, dims=[3]), flip_intrinsics(K, x.shape[3])
    return x, np.array(K, dtype=np.float64, copy=True)


def augment_snippet(
    images: Sequence[np.ndarray],
    K: np.ndarray,
    rng: np.random.Generator | None,
    cfg: AugmentConfig | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn a snippet's uint8 frames into normalised network input, augmented when ``rng`` is given.

    Order as in the release: flip, then scale-and-crop, then normalisation.

    Args:
        images: ``N`` uint8 ``(H, W, 3)`` RGB frames of one size.
        K: ``(3, 3)`` intrinsics of the frames.
        rng: None = no augmentation (validation).
        cfg: which augmentations (default :class:`AugmentConfig`).

    Returns:
        ``(x, K)``: ``(N, 3, H, W)`` float32 normalised images and ``(3, 3)`` float32 intrinsics.
    """
    x = images_to_tensor(images)
    K = np.array(K, dtype=np.float64, copy=True)
    if K.shape != (3, 3):
        raise FrontendError(f"augment_snippet: K must be (3, 3), got {K.shape}")
    if rng is not None:
        cfg = cfg or AugmentConfig()
        if cfg.flip:
            x, K = random_flip(x, K, rng)
        if cfg.scale_crop:
            x, K = random_scale_crop(x, K, rng, cfg.max_scale)
    return normalize(x).contiguous(), torch.from_numpy(np.asarray(K, dtype=np.float32))
