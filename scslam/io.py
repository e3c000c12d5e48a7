"""The application's output helpers, built on the one atomic writer of :mod:`scslam_common.io`.

Every file is written to a temporary file in the same folder, then renamed: a killed process never
leaves a half-written file in place of a good one. Here a failed write is an :class:`OutputError`
naming the path.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from scslam.errors import OutputError
from scslam_common import io as _common_io


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    :func:`scslam_common.io.atomic_path` with failures (a missing or read-only folder, a full disk...)
    raised as :class:`OutputError` naming ``path``.
    """
    with _common_io.atomic_path(path, error=OutputError) as tmp:
        yield tmp


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically write ``text`` to ``path``."""
    return _common_io.write_text(path, text, error=OutputError)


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
    """Atomically create ``path`` by calling ``writer(tmp_path)`` (e.g. ``cv2.imwrite``); a writer
    returning ``False`` (how OpenCV and open3d report failure) raises :class:`OutputError`."""
    return _common_io.write_with(path, writer, error=OutputError)


def make_folder(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Create ``path`` (and its parents) if missing and check it can be written: a folder an
    output goes into, made before the work that fills it. OutputError naming it (as ``what``)
    otherwise."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot create {what} ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK):
        raise OutputError(f"{path}: {what} is not writable")
    return path


def prepare_run_dir(path: str | os.PathLike, overwrite: bool = False, overwrite_hint: str = "--overwrite") -> Path:
    """Create an output folder; refuse an existing non-empty one unless ``overwrite``
    (``overwrite_hint``: how the caller's user asks for that, named in the message: the command
    line's ``--overwrite``, an API's ``overwrite=True``)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise OutputError(f"{path}: exists and is not a folder")
        if any(path.iterdir()) and not overwrite:
            raise OutputError(f"{path}: output folder exists and is not empty (use {overwrite_hint})")
    return make_folder(path)
