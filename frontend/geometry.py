"""Camera geometry for the front end: intrinsics, rotations, poses, projection and warping.

Conventions (shared with the rest of scslam):

- ``T_a_b`` is a 4x4 matrix that maps points from frame ``b`` into frame ``a``.
- Pixel coordinates follow OpenCV: pixel ``(u, v)`` is column ``u``, row ``v``, and the centre of
  the top-left pixel is ``(0, 0)``.
- Intrinsics ``K`` are 3x3 ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
- Batched torch functions take and return ``(B, ...)`` tensors; device and dtype follow the inputs.

The intrinsics helpers accept a numpy array (and return a float64 copy) or a torch tensor of shape
``(..., 3, 3)`` (and return a new tensor of the same dtype and device).
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Union

import numpy as np
import torch
import torch.nn.functional as F

from frontend.errors import FrontendError

ArrayOrTensor = Union[np.ndarray, torch.Tensor]
ScalarOrTensor = Union[float, torch.Tensor]


# --------------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Shape checks
# --------------------------------------------------------------------------------------------


def _check(x: torch.Tensor, fn: str, name: str, shape: tuple) -> None:
    """Raise :class:`FrontendError` unless ``x`` is a tensor matching ``shape``.

    ``shape`` holds ints (exact sizes) and ``None`` (any size).
    """
    if not isinstance(x, torch.Tensor):
        raise FrontendError(f"{fn}: {name} must be a torch.Tensor, got {type(x).__name__}")
    ok = x.dim() == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise FrontendError(f"{fn}: {name} must have shape {want}, got {tuple(x.shape)}")


def _check_transform(T: torch.Tensor, fn: str, name: str = "T") -> None:
    if not isinstance(T, torch.Tensor) or T.dim() != 3 or T.shape[-2:] not in ((4, 4), (3, 4)):
        got = tuple(T.shape) if isinstance(T, torch.Tensor) else type(T).__name__
        raise FrontendError(f"{fn}: {name} must have shape (B, 4, 4) or (B, 3, 4), got {got}")


# --------------------------------------------------------------------------------------------
# Rotations and poses
# --------------------------------------------------------------------------------------------


def euler2mat(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from Euler angles, ``R = Rx(rx) @ Ry(ry) @ Rz(rz)`` (SC-Depth's order).

    ``Rx``, ``Ry``, ``Rz`` are the right-handed elementary rotations about the x, y and z axes.

    Args:
        angles: ``(B, 3)`` angles ``[rx, ry, rz]`` in radians.

    Returns:
        ``(B, 3, 3)`` rotation matrices.
    """
    _check(angles, "euler2mat", "angles", (None, 3))
    cx, cy, cz = torch.cos(angles).unbind(-1)
    sx, sy, sz = torch.sin(angles).unbind(-1)
    # Product Rx @ Ry @ Rz written out.
    rows = [
        cy * cz,
        -cy * sz,
        sy,
        cx * sz + sx * sy * cz,
        cx * cz - sx * sy * sz,
        -sx * cy,
        sx * sz - cx * sy * cz,
        sx * cz + cx * sy * sz,
        cx * cy,
    ]
    return torch.stack(rows, dim=-1).reshape(angles.shape[0], 3, 3)


def mat2euler(R: torch.Tensor) -> torch.Tensor:
    """Euler angles ``[rx, ry, rz]`` of rotation matrices, inverse of :func:`euler2mat`.

    Returns ``ry`` in ``[-pi/2, pi/2]`` and ``rx``, ``rz`` in ``(-pi, pi]``. At gimbal lock
    (``|ry| = pi/2``, where only ``rx +- rz`` is defined) it returns ``rz = 0``.

    Args:
        R: ``(B, 3, 3)`` rotation matrices.

    Returns:
        ``(B, 3)`` angles in radians.
    """
    _check(R, "mat2euler", "R", (None, 3, 3))
    r00, r01, r02 = R[:, 0, 0], R[:, 0, 1], R[:, 0, 2]
    r10, r11 = R[:, 1, 0], R[:, 1, 1]
    r12, r22 = R[:, 1, 2], R[:, 2, 2]
    cos_y = torch.sqrt(r00 * r00 + r01 * r01)
    ry = torch.atan2(r02, cos_y)
    locked = cos_y < torch.finfo(R.dtype).eps ** 0.5
    # Regular case: R12 = -sx*cy, R22 = cx*cy, R01 = -cy*sz, R00 = cy*cz.
    rx_reg = torch.atan2(-r12, r22)
    rz_reg = torch.atan2(-r01, r00)
    # Gimbal lock with rz = 0: R10 = sx*sy, R11 = cx, sy = +-1.
    sign_y = torch.where(r02 >= 0, torch.ones_like(r02), -torch.ones_like(r02))
    rx_lock = torch.atan2(r10 * sign_y, r11)
    rx = torch.where(locked, rx_lock, rx_reg)
    rz = torch.where(locked, torch.zeros_like(rz_reg), rz_reg)
    return torch.stack([rx, ry, rz], dim=-1)


def pose_vec2mat(vec: torch.Tensor) -> torch.Tensor:
    """4x4 transforms from SC-Depth pose vectors.

    PoseNet's output for a (target, reference) pair is ``[tx, ty, tz, rx, ry, rz]`` describing
    ``T_ref_tgt``: ``R = euler2mat([rx, ry, rz])``, ``t = [tx, ty, tz]``, and a target-frame point
    ``p`` maps to ``R @ p + t`` in the reference frame.

    Args:
        vec: ``(B, 6)`` pose vectors.

    Returns:
        ``(B, 4, 4)`` transforms with last row ``[0, 0, 0, 1]``.
    """
    _check(vec, "pose_vec2mat", "vec", (None, 6))
    R = euler2mat(vec[:, 3:])
    t = vec[:, :3].unsqueeze(-1)
    top = torch.cat([R, t], dim=-1)
    bottom = torch.zeros_like(top[:, :1, :])
    bottom[:, 0, 3] = 1.0
    return torch.cat([top, bottom], dim=1)


def mat2pose_vec(T: torch.Tensor) -> torch.Tensor:
    """SC-Depth pose vectors ``[tx, ty, tz, rx, ry, rz]`` of transforms (inverse of
    :func:`pose_vec2mat`; angle ranges and gimbal lock as in :func:`mat2euler`).

    Args:
        T: ``(B, 4, 4)`` or ``(B, 3, 4)`` rigid transforms.

    Returns:
        ``(B, 6)`` pose vectors.
    """
    _check_transform(T, "mat2pose_vec")
    return torch.cat([T[:, :3, 3], mat2euler(T[:, :3, :3])], dim=-1)


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms: ``T_b_a`` from ``T_a_b``, using ``R^T`` (no general inverse).

    Args:
        T: ``(B, 4, 4)`` or ``(B, 3, 4)`` rigid transforms.

    Returns:
        ``(B, 4, 4)`` inverses.
    """
    _check_transform(T, "invert_transform")
    Rt = T[:, :3, :3].transpose(1, 2)
    t = -Rt @ T[:, :3, 3:]
    top = torch.cat([Rt, t], dim=-1)
    bottom = torch.zeros_like(top[:, :1, :])
    bottom[:, 0, 3] = 1.0
    return torch.cat([top, bottom], dim=1)


def _skew(v: torch.Tensor) -> torch.Tensor:
    """``(B, 3) -> (B, 3, 3)`` cross-product matrices, ``skew(a) @ b = a x b``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[0], 3, 3)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from axis-angle vectors (Rodrigues' formula).

    ``R = I + A [w]x + B [w]x^2`` with ``A = sin(t)/t``, ``B = (1 - cos(t))/t^2``, ``t = |w|``;
    Taylor series are used for small angles so values and gradients are finite at ``w = 0``.

    Args:
        aa: ``(B, 3)`` rotation vectors (unit axis times angle in radians).

    Returns:
        ``(B, 3, 3)`` rotation matrices.
    """
    _check(aa, "axis_angle_to_matrix", "aa", (None, 3))
    theta2 = (aa * aa).sum(-1)
    small = theta2 < 1e-6
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe2)
    half_sin = torch.sin(0.5 * theta)
    a = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    b = torch.where(
        small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0, 2.0 * half_sin * half_sin / safe2
    )
    K = _skew(aa)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(K)
    return eye + a[:, None, None] * K + b[:, None, None] * (K @ K)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors of rotation matrices (inverse of :func:`axis_angle_to_matrix`).

    The angle is in ``[0, pi]``. Stable near 0 (series for ``t / sin t``) and near pi, where
    the axis is read from the symmetric part ``(R + R^T)/2 - cos(t) I = (1 - cos t) a a^T``
    and its sign from the antisymmetric part. At exactly pi either sign is returned.

    Args:
        R: ``(B, 3, 3)`` rotation matrices.

    Returns:
        ``(B, 3)`` rotation vectors.
    """
    _check(R, "matrix_to_axis_angle", "R", (None, 3, 3))
    # w = sin(t) * axis.
    w = 0.5 * torch.stack(
        [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], dim=-1
    )
    cos_t = ((R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0) * 0.5).clamp(-1.0, 1.0)
    sin_t = w.norm(dim=-1)
    theta = torch.atan2(sin_t, cos_t)

    # Regular branch: aa = w * t / sin(t), with a series where sin(t) is tiny.
    small = sin_t < 1e-6
    t2 = theta * theta
    ratio = torch.where(
        small,
        1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0,
        theta / torch.where(small, torch.ones_like(sin_t), sin_t),
    )
    aa_regular = w * ratio[:, None]

    # Near-pi branch: column of the symmetric part with the largest diagonal.
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    S = 0.5 * (R + R.transpose(1, 2)) - cos_t[:, None, None] * eye
    k = torch.diagonal(S, dim1=1, dim2=2).argmax(dim=-1)
    col = torch.gather(S, 2, k.view(-1, 1, 1).expand(-1, 3, 1)).squeeze(-1)
    axis = col / col.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(R.dtype).tiny)
    sign = torch.where((axis * w).sum(-1) < 0, -torch.ones_like(theta), torch.ones_like(theta))
    aa_pi = axis * (sign * theta)[:, None]

    near_pi = cos_t < -0.9
    return torch.where(near_pi[:, None], aa_pi, aa_regular)


# --------------------------------------------------------------------------------------------
# Pixels, points and projection
# --------------------------------------------------------------------------------------------


def pixel_grid(
    B: int,
    H: int,
    W: int,
    device: Optional[torch.device] = None,
    dtype: Optional[torch.dtype] = None,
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
    _check(depth, "backproject", "depth", (None, 1, None, None))
    B, _, H, W = depth.shape
    _check(K, "backproject", "K", (B, 3, 3))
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
    _check_transform(T, "transform_points")
    B = T.shape[0]
    _check(points, "transform_points", "points", (B, 3, None, None))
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
    _check(points, "project", "points", (None, 3, None, None))
    B, _, H, W = points.shape
    _check(K, "project", "K", (B, 3, 3))
    p = (K @ points.reshape(B, 3, -1)).reshape(B, 3, H, W)
    z = p[:, 2:3]
    uv = p[:, :2] / z.clamp(min=min_depth)
    return uv.permute(0, 2, 3, 1), points[:, 2:3]


# --------------------------------------------------------------------------------------------
# Inverse warping
# --------------------------------------------------------------------------------------------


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
    fn = "inverse_warp"
    _check(img_src, fn, "img_src", (None, None, None, None))
    B, _, H, W = img_src.shape
    _check(depth_tgt, fn, "depth_tgt", (B, 1, H, W))
    _check(depth_src, fn, "depth_src", (B, 1, H, W))
    _check_transform(T_src_tgt, fn, "T_src_tgt")
    _check(T_src_tgt, fn, "T_src_tgt", (B, None, 4))
    _check(K, fn, "K", (B, 3, 3))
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
