"""Small shared helpers of the back end: input checks and atomic file output (on :mod:`scslam_common.io`)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from backend.errors import BackendError
from scslam_common.io import write_with


def as_pose(T: np.ndarray, name: str = "pose", atol: float = 1e-3) -> np.ndarray:
    """Check a rigid transform and return it as float64 (4, 4) with an exactly orthonormal rotation.

    Args:
        T: (4, 4) rigid transform; its rotation may deviate from orthonormal by up to ``atol``
            (float32 round-off), and is projected back onto SO(3).
        name: what to call it in the error message.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise BackendError(f"{name}: expected a (4, 4) transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise BackendError(f"{name}: transform has non-finite entries")
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise BackendError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > atol or np.linalg.det(R) <= 0:
        raise BackendError(f"{name}: upper-left 3x3 block is not a rotation matrix")
    U, _, Vt = np.linalg.svd(R)
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def as_intrinsics(K: np.ndarray, name: str = "K") -> np.ndarray:
    """Check a pinhole intrinsics matrix and return it as float64 (3, 3)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise BackendError(
            f"{name}: expected a finite (3, 3) intrinsics matrix, got shape {K.shape}"
        )
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], (0.0, 0.0, 1.0)):
        raise BackendError(f"{name}: expected fx, fy > 0 and last row [0, 0, 1]")
    return K


def sigmas_vector(sigmas, size: int, name: str) -> np.ndarray:
    """Check a vector of ``size`` positive standard deviations."""
    s = np.asarray(sigmas, dtype=np.float64).reshape(-1)
    if s.shape != (size,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise BackendError(f"{name}: expected {size} positive standard deviations, got {list(s)}")
    return s


def write_atomically(path: str | os.PathLike, writer: Callable[[Path], object]) -> Path:
    """Create ``path`` by ``writer(tmp_path)`` on a temporary file beside it, then rename.

    :func:`scslam_common.io.write_with` with failures raised as :class:`BackendError`. The temporary
    file keeps the suffix of ``path`` (open3d picks the format from it); a writer returning
    ``False`` (open3d's way of failing) is a failure too.
    """
    return write_with(path, writer, error=BackendError)


def colors_to_uint8(colors: np.ndarray) -> np.ndarray:
    """Open3D's 0-1 colours as uint8 (``(0, 3)`` for none)."""
    if colors.size == 0:
        return np.zeros((0, 3), np.uint8)
    return np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8)
