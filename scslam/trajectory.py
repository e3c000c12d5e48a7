"""Trajectory files: KITTI (3x4 row-major per line) and TUM (``t tx ty tz qx qy qz qw``).

Poses are ``T_world_cam``: numpy float64 arrays of shape (N, 4, 4).
Reading errors name the file and the 1-based line number.

Every reader returns rotations projected onto SO(3) (:func:`project_rotations`, the nearest
rotation by SVD): pose files from real systems are orthonormal only to their writer's precision
(7-Scenes' KinectFusion poses to 2-4e-4, files written with 6 decimals to ~1e-6), while the
trajectory metrics (evo) refuse rotations that are more than 1e-6 from orthonormal.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scslam.errors import DatasetError
from scslam.io import write_text
from scslam.textlines import data_lines


def _parse_rows(path: Path, ncols: int, what: str, linenos: list[int] | None = None) -> np.ndarray:
    rows = []
    for lineno, line in data_lines(path, what):
        if linenos is not None:
            linenos.append(lineno)
        parts = line.split()
        if len(parts) != ncols:
            raise DatasetError(f"{path}:{lineno}: expected {ncols} numbers per {what} line, got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: {what} line holds a value that is not a number") from None
        if not np.all(np.isfinite(vals)):
            raise DatasetError(f"{path}:{lineno}: {what} line holds NaN or Inf")
        rows.append(vals)
    if not rows:
        raise DatasetError(f"{path}: {what} file is empty")
    return np.asarray(rows, dtype=np.float64)


#: Largest deviation ``max|R^T R - I|`` of a rotation read from a file that is still taken as one
#: (and projected onto SO(3)); beyond it the file holds something that is not a rotation.
MAX_ROTATION_DEVIATION = 1e-2


def rotation_deviation(R: np.ndarray) -> np.ndarray:
    """``max|R^T R - I|`` of ``(..., 3, 3)`` matrices, and ``inf`` where ``det R <= 0``."""
    R = np.asarray(R, dtype=np.float64)
    dev = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    return np.where(np.linalg.det(R) > 0, dev, np.inf)


#: Rotations closer than this to orthonormal are left exactly as they are (the SVD would only
#: add its own round-off to them).
ORTHONORMAL_TOLERANCE = 1e-9


def project_rotations(poses: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` (or ``(..., 3, 3)``) transforms with each rotation replaced by the nearest
    rotation matrix (Frobenius norm: ``U diag(1, 1, det(U V^T)) V^T`` of its SVD); rotations
    within :data:`ORTHONORMAL_TOLERANCE` of orthonormal and the translations are kept as they
    are. A new float64 array."""
    out = np.array(poses, dtype=np.float64, copy=True)
    R = out[..., :3, :3]
    off = ~(rotation_deviation(R) <= ORTHONORMAL_TOLERANCE)
    if not np.any(off):
        return out
    U, _, Vt = np.linalg.svd(R[off])
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= d[..., None]
    R[off] = U @ Vt
    return out


def _pose_rows(path: Path, rows: np.ndarray, linenos: list[int], what: str) -> np.ndarray:
    """``(N, 4, 4)`` poses of rows of 12 (3x4) or 16 (4x4) numbers, rotations checked and projected."""
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows.shape[1] == 16:
        full = rows.reshape(-1, 4, 4)
        bad = np.flatnonzero(np.abs(full[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > 1e-6)
        if len(bad):
            raise DatasetError(f"{path}:{linenos[bad[0]]}: {what} line's last row is not 0 0 0 1")
        rows = full[:, :3, :].reshape(-1, 12)
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    bad = np.flatnonzero(~(rotation_deviation(poses[:, :3, :3]) <= MAX_ROTATION_DEVIATION))
    if len(bad):
        raise DatasetError(f"{path}:{linenos[bad[0]]}: {what} line's 3x3 block is not a rotation matrix")
    return project_rotations(poses)


def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI pose file: one ``T_world_cam`` per line, 12 numbers (3x4 row-major).

    Rotations within :data:`MAX_ROTATION_DEVIATION` of orthonormal are projected onto SO(3)
    (:func:`project_rotations`); a line whose 3x3 block is further from a rotation is an error
    naming it.

    Returns ``(N, 4, 4)`` float64.
    """
    linenos: list[int] = []
    rows = _parse_rows(Path(path), 12, "KITTI pose", linenos)
    return _pose_rows(Path(path), rows, linenos, "KITTI pose")


def read_pose_matrices(path: str | os.PathLike) -> np.ndarray:
    """Read one ``T_world_cam`` per line, as 12 numbers (KITTI's 3x4 row-major) or 16 (a
    flattened 4x4 whose last row is ``0 0 0 1``), the same count on every line. Rotations are
    checked and projected as :func:`read_kitti_poses` does.

    Returns ``(N, 4, 4)`` float64.
    """
    path = Path(path)
    first = next(iter(data_lines(path, "pose")), None)
    ncols = 16 if first is not None and len(first[1].split()) == 16 else 12
    linenos: list[int] = []
    rows = _parse_rows(path, ncols, "pose (12 or 16 numbers)", linenos)
    return _pose_rows(path, rows, linenos, "pose")


def kitti_lines(poses: np.ndarray) -> list[str]:
    """``(N, 4, 4)`` poses as the lines of a KITTI pose file (no line ends)."""
    poses = np.asarray(poses, dtype=np.float64)
    return [" ".join(f"{v:.9e}" for v in p[:3, :4].reshape(-1)) for p in poses]


def write_kitti_poses(path: str | os.PathLike, poses: np.ndarray) -> Path:
    """Atomically write ``(N, 4, 4)`` poses as a KITTI pose file."""
    return write_text(path, "\n".join(kitti_lines(poses)) + "\n")


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory. Returns ``(timestamps (N,), poses (N, 4, 4))``."""
    linenos: list[int] = []
    rows = _parse_rows(Path(path), 8, "TUM pose", linenos)
    norms = np.linalg.norm(rows[:, 4:8], axis=1)
    if not np.all(norms > 1e-9):
        bad = int(np.argmin(norms > 1e-9))
        raise DatasetError(f"{path}:{linenos[bad]}: TUM pose line has a zero quaternion (qx qy qz qw)")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, 3] = rows[:, 1:4]
    poses[:, :3, :3] = quat_xyzw_to_rot(rows[:, 4:8])
    return rows[:, 0].copy(), poses


def tum_lines(timestamps: np.ndarray, poses: np.ndarray) -> list[str]:
    """``timestamps (N,)`` and ``poses (N, 4, 4)`` as the lines of a TUM trajectory
    (``t tx ty tz qx qy qz qw``, no line ends)."""
    poses = np.asarray(poses, dtype=np.float64)
    q = rot_to_quat_xyzw(poses[:, :3, :3])
    return [
        f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*p[:3, 3], *qq))
        for t, p, qq in zip(np.asarray(timestamps, dtype=np.float64), poses, q)
    ]


def write_tum(path: str | os.PathLike, timestamps: np.ndarray, poses: np.ndarray) -> Path:
    """Atomically write a TUM trajectory (``t tx ty tz qx qy qz qw`` per line)."""
    return write_text(path, "\n".join(tum_lines(timestamps, poses)) + "\n")


def quat_xyzw_to_rot(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(N, 4)`` as x, y, z, w to rotation matrices ``(N, 3, 3)``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rot_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` to unit quaternions ``(N, 4)`` (x, y, z, w), w >= 0."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((len(R), 4))
    for i, m in enumerate(R):
        # Shepperd's method: pivot on the largest of trace and diagonal for stability.
        tr = np.trace(m)
        diag = np.diag(m)
        k = int(np.argmax([tr, *diag]))
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr)
            q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
            q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
            q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
        q = np.asarray(q)
        out[i] = q if q[3] >= 0 else -q
    return out / np.linalg.norm(out, axis=1, keepdims=True)
