"""Rotations and poses: Euler angles, SC-Depth pose vectors, axis-angle and rigid transforms."""

from __future__ import annotations

import torch

from frontend.geometry.checks import check_shape, check_transform


def euler2mat(angles: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from Euler angles, ``R = Rx(rx) @ Ry(ry) @ Rz(rz)`` (SC-Depth's order).

    ``Rx``, ``Ry``, ``Rz`` are the right-handed elementary rotations about the x, y and z axes.

    Args:
        angles: ``(B, 3)`` angles ``[rx, ry, rz]`` in radians.

    Returns:
        ``(B, 3, 3)`` rotation matrices.
    """
    check_shape(angles, "euler2mat", "angles", (None, 3))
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
    check_shape(R, "mat2euler", "R", (None, 3, 3))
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
    check_shape(vec, "pose_vec2mat", "vec", (None, 6))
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
    check_transform(T, "mat2pose_vec")
    return torch.cat([T[:, :3, 3], mat2euler(T[:, :3, :3])], dim=-1)


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms: ``T_b_a`` from ``T_a_b``, using ``R^T`` (no general inverse).

    Args:
        T: ``(B, 4, 4)`` or ``(B, 3, 4)`` rigid transforms.

    Returns:
        ``(B, 4, 4)`` inverses.
    """
    check_transform(T, "invert_transform")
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
    check_shape(aa, "axis_angle_to_matrix", "aa", (None, 3))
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
    check_shape(R, "matrix_to_axis_angle", "R", (None, 3, 3))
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
