"""Small text-file parsers shared by the readers; every error names the file and 1-based line."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scslam.errors import DatasetError
from scslam.textlines import data_lines


def _numbers(text: str, path: Path, lineno: int, what: str) -> np.ndarray:
    try:
        vals = np.array([float(t) for t in text.split()], dtype=np.float64)
    except ValueError:
        raise DatasetError(f"{path}:{lineno}: {what} holds a value that is not a number") from None
    if not np.all(np.isfinite(vals)):
        raise DatasetError(f"{path}:{lineno}: {what} holds NaN or Inf")
    return vals


def read_calib_file(path: Path) -> dict[str, tuple[int, str]]:
    """Read a KITTI-style ``KEY: values`` file as ``{key: (line number, value text)}``.

    Blank and ``#`` lines are skipped; a line without ``:`` is an error naming file and line,
    and so is a file that is not text.
    """
    rows: dict[str, tuple[int, str]] = {}
    for lineno, line in data_lines(path, "calibration"):
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise DatasetError(f"{path}:{lineno}: expected 'KEY: values', got {line[:40]!r}")
        rows[key.strip()] = (lineno, value.strip())
    return rows


def calib_array(
    rows: dict[str, tuple[int, str]], path: Path, key: str, count: int, required: bool = True
) -> np.ndarray | None:
    """The ``count`` numbers of row ``key`` (float64), checked; None if absent and not required."""
    if key not in rows:
        if required:
            raise DatasetError(f"{path}: no '{key}:' row (needed: {count} numbers)")
        return None
    lineno, text = rows[key]
    vals = _numbers(text, path, lineno, f"'{key}:' row")
    if len(vals) != count:
        raise DatasetError(f"{path}:{lineno}: '{key}:' row needs {count} numbers, got {len(vals)}")
    return vals


def read_scalars(path: Path, what: str) -> np.ndarray:
    """One finite number per non-blank line, ``(N,)`` float64."""
    vals = []
    for lineno, line in data_lines(path, what):
        v = _numbers(line, path, lineno, f"{what} line")
        if len(v) != 1:
            raise DatasetError(f"{path}:{lineno}: {what} line needs 1 number, got {len(v)}")
        vals.append(v[0])
    return np.asarray(vals, dtype=np.float64)


def read_matrix(path: Path, rows: int, cols: int, what: str) -> np.ndarray:
    """A ``rows x cols`` matrix written as ``rows`` lines of ``cols`` numbers (blank lines skipped)."""
    out = []
    for lineno, line in data_lines(path, what):
        v = _numbers(line, path, lineno, f"{what} line")
        if len(v) != cols:
            raise DatasetError(f"{path}:{lineno}: {what} line needs {cols} numbers, got {len(v)}")
        if len(out) == rows:
            raise DatasetError(f"{path}:{lineno}: {what} has more than {rows} lines")
        out.append(v)
    if len(out) != rows:
        raise DatasetError(f"{path}: {what} needs {rows} lines of {cols} numbers, got {len(out)}")
    return np.stack(out)


def rigid_problem(T: np.ndarray, tol: float = 1e-2) -> str | None:
    """Why the ``(4, 4)`` matrix ``T`` is not a rigid transform (None when it is, within ``tol``)."""
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return "is not a finite 4x4 matrix"
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        return "last row is not [0 0 0 1]"
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        return "rotation part is not a rotation matrix"
    return None
