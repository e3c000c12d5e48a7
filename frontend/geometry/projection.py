"""Pixels, points and projection: pixel grids, back-projection, rigid transforms of point maps."""

from __future__ import annotations

import torch

from frontend.geometry.checks import check_shape, check_transform


def pixel_grid(
    B: int,
    H: int,
    W: int,
    device: torch.device | None = None,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Homogeneous pixel coordinates ``[u, v, 1]`` of every pixel (OpenCV convention).

    Args:
        B, H, W: batch size, image height and width.
        device, dtype: of the result (torch defaults when ``None``).

    Returns:
        ``(B, 3, H, W)`` tensor with ``out[:, 0, v, u] = u``, ``out[:, 1, v, u] = v``,
        ``out[:, 2] = 1``.
    """
    dtype = dtype if dtype is not None else torch.get_default_dtype()
    v, u = torch.meshgrid(
        torch.arange(H, device=device, dtype=dtype),
        torch.arange(W, device=device, dtype=dtype),
        indexing="ij",
    )
    grid = torch.stack([u, v, torch.ones_like(u)], dim=0)
    return grid.unsqueeze(0).expand(B, 3, H, W)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """3-D points in the camera frame of every pixel: ``depth * K^-1 [u, v, 1]^T``.

    Args:
        depth: ``(B, 1, H, W)`` depth (z, not ray length).
        K: ``(B, 3, 3)`` intrinsics.

    Returns:
        ``(B, 3, H, W)`` points ``[x, y, z]``.
    """
    check_shape(depth, "backproject", "depth", (None, 1, None, None))
    B, _, H, W = depth.shape
    check_shape(K, "backproject", "K", (B, 3, 3))
    pix = pixel_grid(B, H, W, device=depth.device, dtype=depth.dtype).reshape(B, 3, H * W)
    rays = torch.linalg.inv(K) @ pix
    return rays.reshape(B, 3, H, W) * depth


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply rigid transforms: ``T_a_b`` maps frame-b points ``R @ p + t`` into frame a.

    Args:
        T: ``(B, 4, 4)`` or ``(B, 3, 4)`` transforms.
        points: ``(B, 3, H, W)`` points in frame b.

    Returns:
        ``(B, 3, H, W)`` points in frame a.
    """
    check_transform(T, "transform_points")
    B = T.shape[0]
    check_shape(points, "transform_points", "points", (B, 3, None, None))
    flat = points.reshape(B, 3, -1)
    out = T[:, :3, :3] @ flat + T[:, :3, 3:]
    return out.reshape(points.shape)


def project(
    points: torch.Tensor, K: torch.Tensor, min_depth: float = 1e-3
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pinhole projection of camera-frame points to pixel coordinates.

    ``uv = (K p)[:2] / max(z, min_depth)``: the clamp keeps the division finite; points with
    ``z <= 0`` get meaningless ``uv`` and the caller should mask them with ``z``.

    Args:
        points: ``(B, 3, H, W)`` points ``[x, y, z]``.
        K: ``(B, 3, 3)`` intrinsics.
        min_depth: smallest divisor.

    Returns:
        ``uv``: ``(B, H, W, 2)`` pixel coordinates ``(u, v)`` (OpenCV convention);
        ``z``: ``(B, 1, H, W)`` depths, not clamped.
    """
    check_shape(points, "project", "points", (None, 3, None, None))
    B, _, H, W = points.shape
    check_shape(K, "project", "K", (B, 3, 3))
    p = (K @ points.reshape(B, 3, -1)).reshape(B, 3, H, W)
    z = p[:, 2:3]
    uv = p[:, :2] / z.clamp(min=min_depth)
    return uv.permute(0, 2, 3, 1), points[:, 2:3]
