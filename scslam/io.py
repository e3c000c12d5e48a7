"""Atomic output helpers: write to a temporary file in the same folder, then rename.

A killed process therefore never leaves a half-written file in place of a good one.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from scslam.errors import OutputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    On any exception the temporary file is removed and ``path`` keeps its old contents; an
    ``OSError`` (disk full, read-only folder...) becomes an :class:`OutputError` naming ``path``.
    The temporary name keeps the suffix of ``path`` so that writers choosing the format from the
    extension (OpenCV, open3d, matplotlib) still work.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{parent}: output folder does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=parent)
    except OSError as exc:
        raise OutputError(f"{parent}: cannot write there ({exc.strerror})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600 files; give the output the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(exc, OSError):  # disk full, folder made read-only or removed meanwhile...
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically write ``text`` to ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as indented JSON (numpy scalars and arrays converted)."""

    def default(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return write_text(path, json.dumps(obj, indent=2, default=default) + "\n")


def write_with(path: str | os.PathLike, writer: Callable[[Path], Any]) -> Path:
    """Atomically create ``path`` by calling ``writer(tmp_path)`` (e.g. ``cv2.imwrite``)."""
    with atomic_path(path) as tmp:
        result = writer(tmp)
        if result is False:  # cv2.imwrite and open3d writers report failure by returning False
            raise OutputError(f"{path}: writer failed")
    return Path(path)


def prepare_run_dir(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Create an output folder; refuse an existing non-empty one unless ``overwrite``."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise OutputError(f"{path}: exists and is not a folder")
        if any(path.iterdir()) and not overwrite:
            raise OutputError(f"{path}: output folder exists and is not empty (use --overwrite)")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot create output folder ({exc.strerror})") from None
    if not os.access(path, os.W_OK):
        raise OutputError(f"{path}: output folder is not writable")
    return path
