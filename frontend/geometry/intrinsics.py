"""Intrinsics helpers: scale, resize, crop and flip a 3x3 ``K`` with the image.

They accept a numpy array (and return a float64 copy) or a torch tensor of shape ``(..., 3, 3)``
(and return a new tensor of the same dtype and device).
"""

from __future__ import annotations

import numpy as np
import torch

from frontend.errors import FrontendError

ArrayOrTensor = np.ndarray | torch.Tensor
ScalarOrTensor = float | torch.Tensor


def _copy_intrinsics(K: ArrayOrTensor, name: str) -> ArrayOrTensor:
    """Return a writable copy of ``K`` (float64 for numpy), checking its trailing shape."""
    if isinstance(K, torch.Tensor):
        if K.dim() < 2 or K.shape[-2:] != (3, 3):
            raise FrontendError(f"{name}: K must have shape (..., 3, 3), got {tuple(K.shape)}")
        if not K.is_floating_point():
            K = K.to(torch.get_default_dtype())
        return K.clone()
    K = np.array(K, dtype=np.float64, copy=True)
    if K.ndim < 2 or K.shape[-2:] != (3, 3):
        raise FrontendError(f"{name}: K must have shape (..., 3, 3), got {K.shape}")
    return K


def _as_factor(value: ScalarOrTensor, K: ArrayOrTensor) -> ScalarOrTensor:
    """Make a per-matrix factor broadcast against ``K[..., 0, 0]``."""
    if isinstance(value, torch.Tensor):
        if isinstance(K, torch.Tensor):
            return value.to(device=K.device, dtype=K.dtype)
        return value.detach().cpu().numpy().astype(np.float64)
    if isinstance(value, np.ndarray):
        if isinstance(K, torch.Tensor):
            return torch.as_tensor(value, device=K.device, dtype=K.dtype)
        return value.astype(np.float64)
    return float(value)


def scale_intrinsics(K: ArrayOrTensor, sx: ScalarOrTensor, sy: ScalarOrTensor) -> ArrayOrTensor:
    """Intrinsics of an image resized by factors ``sx`` (width) and ``sy`` (height).

    Uses the pixel-centre convention of ``cv2.resize`` (and of ``F.interpolate`` with
    ``align_corners=False``): a point at pixel ``u`` in the source lies at
    ``(u + 0.5) * sx - 0.5`` in the resized image, so

        fx' = fx * sx,  fy' = fy * sy,  cx' = (cx + 0.5) * sx - 0.5,  cy' = (cy + 0.5) * sy - 0.5.

    Args:
        K: ``(..., 3, 3)`` numpy array or torch tensor.
        sx: width factor ``W_dst / W_src``; a float or a tensor broadcastable to ``K.shape[:-2]``.
        sy: height factor ``H_dst / H_src``; same rules as ``sx``.

    Returns:
        A new ``(..., 3, 3)`` matrix: float64 numpy for numpy input, same dtype/device for torch.
    """
    out = _copy_intrinsics(K, "scale_intrinsics")
    sx = _as_factor(sx, out)
    sy = _as_factor(sy, out)
    out[..., 0, 0] = out[..., 0, 0] * sx
    out[..., 0, 1] = out[..., 0, 1] * sx
    out[..., 1, 1] = out[..., 1, 1] * sy
    out[..., 0, 2] = (out[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (out[..., 1, 2] + 0.5) * sy - 0.5
    return out


def resize_intrinsics(
    K: ArrayOrTensor, src_wh: tuple[int, int], dst_wh: tuple[int, int]
) -> ArrayOrTensor:
    """Intrinsics of an image resized from ``src_wh = (W, H)`` to ``dst_wh = (W', H')``.

    Same convention as :func:`scale_intrinsics` with ``sx = W'/W`` and ``sy = H'/H``.

    Args:
        K: ``(..., 3, 3)`` numpy array or torch tensor.
        src_wh: source image size as ``(width, height)``.
        dst_wh: resized image size as ``(width, height)``.

    Returns:
        A new ``(..., 3, 3)`` matrix.
    """
    (sw, sh), (dw, dh) = src_wh, dst_wh
    if min(sw, sh, dw, dh) <= 0:
        raise FrontendError(
            f"resize_intrinsics: sizes must be positive (width, height), got {src_wh} -> {dst_wh}"
        )
    return scale_intrinsics(K, dw / sw, dh / sh)


def crop_intrinsics(K: ArrayOrTensor, x0: ScalarOrTensor, y0: ScalarOrTensor) -> ArrayOrTensor:
    """Intrinsics of the crop whose top-left pixel is ``(x0, y0)`` of the original image.

    ``cx' = cx - x0``, ``cy' = cy - y0``; focal lengths are unchanged.

    Args:
        K: ``(..., 3, 3)`` numpy array or torch tensor.
        x0: first kept column; a float or a tensor broadcastable to ``K.shape[:-2]``.
        y0: first kept row; same rules as ``x0``.

    Returns:
        A new ``(..., 3, 3)`` matrix.
    """
    out = _copy_intrinsics(K, "crop_intrinsics")
    out[..., 0, 2] = out[..., 0, 2] - _as_factor(x0, out)
    out[..., 1, 2] = out[..., 1, 2] - _as_factor(y0, out)
    return out


def flip_intrinsics(K: ArrayOrTensor, width: ScalarOrTensor) -> ArrayOrTensor:
    """Intrinsics of an image flipped left-right (pixel ``u`` goes to ``width - 1 - u``).

    ``cx' = width - 1 - cx`` and the skew changes sign (zero skew stays zero); focal lengths are
    unchanged. The result is the pinhole model of the flipped image in a mirrored camera frame
    whose x axis points left in the original camera.

    Args:
        K: ``(..., 3, 3)`` numpy array or torch tensor.
        width: image width in pixels; a float or a tensor broadcastable to ``K.shape[:-2]``.

    Returns:
        A new ``(..., 3, 3)`` matrix.
    """
    out = _copy_intrinsics(K, "flip_intrinsics")
    out[..., 0, 2] = _as_factor(width, out) - 1.0 - out[..., 0, 2]
    out[..., 0, 1] = 0.0 - out[..., 0, 1]
    return out
