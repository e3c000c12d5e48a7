"""Inverse warping: sample a source view at the projections of the target view's pixels."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from frontend.errors import FrontendError
from frontend.geometry.checks import check_shape, check_transform
from frontend.geometry.projection import backproject


class WarpResult(NamedTuple):
    """Output of :func:`inverse_warp`, all in the target view.

    Attributes:
        image: ``(B, C, H, W)`` source image sampled at the target pixels' projections.
        valid_mask: ``(B, 1, H, W)`` float, 1 where the projection lies inside the source image
            and in front of the source camera, else 0.
        projected_depth: ``(B, 1, H, W)`` source depth sampled at the projections.
        computed_depth: ``(B, 1, H, W)`` depth of the target points in the source frame,
            clamped below at ``min_depth``.
    """

    image: torch.Tensor
    valid_mask: torch.Tensor
    projected_depth: torch.Tensor
    computed_depth: torch.Tensor


GRID_CONVENTIONS = ("release", "exact")


def inverse_warp(
    img_src: torch.Tensor,
    depth_tgt: torch.Tensor,
    depth_src: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    padding_mode: str = "zeros",
    min_depth: float = 1e-3,
    grid_convention: str = "release",
) -> WarpResult:
    """Sample the source view into the target view through the target depth and relative pose.

    Every target pixel is back-projected with ``depth_tgt``, moved into the source frame with
    ``T_src_tgt`` and projected with ``K`` (shared by both views); the source image and depth
    are sampled bilinearly there. This is what SC-Depth's photometric and geometry-consistency
    losses consume.

    Sampling convention. Projected pixel coordinates ``(u, v)`` are normalised as
    ``2 u / (W - 1) - 1`` and ``2 v / (H - 1) - 1``, as SC-SfMLearner-Release's
    ``inverse_warp2`` does. Then:

    - ``grid_convention="release"`` (default) samples with ``align_corners=False``, exactly as
      the release, so losses built on it reproduce the release's values. Note that this reads
      the source at pixel ``u * W / (W - 1) - 0.5`` rather than ``u`` (a sub-pixel stretch
      about the image centre, half a pixel at the borders), so the identity pose is not quite
      the identity warp, and valid samples within half a pixel of the border blend with the
      padding.
    - ``grid_convention="exact"`` samples with ``align_corners=True``, which reads the source at
      exactly ``(u, v)``: the identity pose gives the identity warp.

    As in the release, the source-frame depth is clamped at ``min_depth`` before the division,
    and with ``padding_mode="zeros"`` coordinates outside ``[-1, 1]`` are pushed out of the image
    so that no output pixel blends image and padding. Unlike the release, projections of points
    behind the source camera (depth ``<= 0`` before clamping) are also invalid and, with zero
    padding, sampled as zeros; for points in front of the camera the results are identical.

    Args:
        img_src: ``(B, C, H, W)`` source image (any channels, e.g. normalised RGB).
        depth_tgt: ``(B, 1, H, W)`` target depth.
        depth_src: ``(B, 1, H, W)`` source depth.
        T_src_tgt: ``(B, 4, 4)`` or ``(B, 3, 4)`` pose mapping target-frame points into the
            source frame (PoseNet's ``pose_vec2mat(pose_net(I_tgt, I_src))``).
        K: ``(B, 3, 3)`` intrinsics of both views at this resolution.
        padding_mode: ``grid_sample`` padding: ``"zeros"``, ``"border"`` or ``"reflection"``.
        min_depth: clamp of the computed depth.
        grid_convention: ``"release"`` or ``"exact"`` (see above).

    Returns:
        :class:`WarpResult` with ``image`` ``(B, C, H, W)``, ``valid_mask``,
        ``projected_depth`` and ``computed_depth`` ``(B, 1, H, W)``.
    """
    B, _, H, W = _checked_shape(img_src, depth_tgt, depth_src, T_src_tgt, K, padding_mode, grid_convention)
    grid, valid, z = _source_grid(depth_tgt, T_src_tgt, K, padding_mode, min_depth)
    align = grid_convention == "exact"
    sample = dict(mode="bilinear", padding_mode=padding_mode, align_corners=align)
    image = F.grid_sample(img_src, grid, **sample)
    projected_depth = F.grid_sample(depth_src, grid, **sample)
    return WarpResult(
        image=image,
        valid_mask=valid.reshape(B, 1, H, W).to(img_src.dtype),
        projected_depth=projected_depth,
        computed_depth=z.reshape(B, 1, H, W),
    )


def _checked_shape(
    img_src: torch.Tensor, depth_tgt: torch.Tensor, depth_src: torch.Tensor, T_src_tgt: torch.Tensor,
    K: torch.Tensor, padding_mode: str, grid_convention: str,
) -> tuple[int, int, int, int]:
    """``img_src``'s ``(B, C, H, W)`` once every input of :func:`inverse_warp` is checked.

    Raises:
        FrontendError: a shape or transform that does not fit, an unknown grid convention or
            padding mode, or images under 2x2 pixels.
    """
    fn = "inverse_warp"
    check_shape(img_src, fn, "img_src", (None, None, None, None))
    B, C, H, W = img_src.shape
    check_shape(depth_tgt, fn, "depth_tgt", (B, 1, H, W))
    check_shape(depth_src, fn, "depth_src", (B, 1, H, W))
    check_transform(T_src_tgt, fn, "T_src_tgt")
    check_shape(T_src_tgt, fn, "T_src_tgt", (B, None, 4))
    check_shape(K, fn, "K", (B, 3, 3))
    if grid_convention not in GRID_CONVENTIONS:
        raise FrontendError(
            f"{fn}: grid_convention must be one of {GRID_CONVENTIONS}, got {grid_convention!r}"
        )
    if padding_mode not in ("zeros", "border", "reflection"):
        raise FrontendError(
            f"{fn}: padding_mode must be 'zeros', 'border' or 'reflection', got {padding_mode!r}"
        )
    if H < 2 or W < 2:
        raise FrontendError(f"{fn}: images must be at least 2x2 pixels, got {H}x{W}")
    return B, C, H, W


def _source_grid(
    depth_tgt: torch.Tensor, T_src_tgt: torch.Tensor, K: torch.Tensor, padding_mode: str, min_depth: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(grid, valid, z)``: the target pixels' projections into the source as a ``(B, H, W, 2)``
    ``grid_sample`` grid (normalised by ``W - 1`` and ``H - 1``; with zero padding, invalid
    ones pushed out of the image), the ``(B, H*W)`` bool mask of those inside the image and in
    front of the camera (detached), and their ``(B, H*W)`` source depth clamped at ``min_depth``."""
    B, _, H, W = depth_tgt.shape
    points_tgt = backproject(depth_tgt, K).reshape(B, 3, H * W)
    # Projection matrix from target-frame points to source pixels, applied in one product.
    P = K @ T_src_tgt[:, :3, :]
    p = P[:, :, :3] @ points_tgt + P[:, :, 3:]
    z_raw = p[:, 2]
    z = z_raw.clamp(min=min_depth)
    x_norm = 2.0 * (p[:, 0] / z) / (W - 1) - 1.0
    y_norm = 2.0 * (p[:, 1] / z) / (H - 1) - 1.0

    inside_x = (x_norm >= -1.0) & (x_norm <= 1.0)
    inside_y = (y_norm >= -1.0) & (y_norm <= 1.0)
    in_front = z_raw > 0
    valid = (inside_x & inside_y & in_front).detach()
    if padding_mode == "zeros":
        outside = torch.full_like(x_norm, 2.0)
        x_norm = torch.where(inside_x & in_front, x_norm, outside)
        y_norm = torch.where(inside_y & in_front, y_norm, outside)
    grid = torch.stack([x_norm, y_norm], dim=-1).reshape(B, H, W, 2)
    return grid, valid, z
