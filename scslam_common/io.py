"""The one atomic writer: write to a temporary file in the target's folder, then rename.

A killed process therefore never leaves a half-written file in place of a good one, and a failed
write leaves the old file (if any) as it was, with no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

#: The class of the error a failed write raises: ``error(message)``.
ErrorType = Callable[[str], BaseException]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, error: ErrorType | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The temporary name keeps the suffix of ``path`` (writers choosing the format from the
    extension, such as OpenCV, open3d and matplotlib, still work) and the file gets the
    permissions a plain ``open()`` would give (mkstemp's are 0600). On any exception the
    temporary file is removed and ``path`` keeps its old contents.

    Args:
        path: the file to create or replace.
        error: when given, a missing folder and any ``OSError`` (disk full, read-only folder...)
            raise ``error(message)`` naming the path instead; otherwise the ``OSError`` propagates.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if error is not None and not parent.is_dir():
        raise error(f"{parent}: output folder does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=parent)
    except OSError as exc:
        if error is None:
            raise
        raise error(f"{parent}: cannot write there ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if error is not None and isinstance(exc, OSError):
            raise error(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise


def write_with(path: str | os.PathLike, writer: Callable[[Path], Any], *, error: ErrorType | None = None) -> Path:
    """Atomically create ``path`` by calling ``writer(tmp_path)`` (e.g. ``cv2.imwrite``).

    A writer returning ``False`` (how OpenCV and open3d report failure) counts as a failed write:
    it raises ``error(message)``, or ``OSError`` without ``error``. Returns ``path``.
    """
    path = Path(path)
    with atomic_path(path, error=error) as tmp:
        if writer(tmp) is False:
            raise (error or OSError)(f"{path}: writer failed")
    return path


def write_text(path: str | os.PathLike, text: str, *, error: ErrorType | None = None) -> Path:
    """Atomically write ``text`` to ``path``; returns ``path``."""
    with atomic_path(path, error=error) as tmp:
        tmp.write_text(text)
    return Path(path)
