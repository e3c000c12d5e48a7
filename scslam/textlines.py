"""Reading line-oriented text files (poses, times, calibration) with errors that name the line."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from scslam.errors import DatasetError


def data_lines(path: str | os.PathLike, what: str) -> Iterator[tuple[int, str]]:
    """Yield ``(lineno, line)`` (1-based, stripped) for the non-blank, non-``#`` lines of ``path``.

    Raises:
        DatasetError: the file does not exist (named as a ``what`` file) or is not text.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: {what} file not found")
    try:
        with open(path) as fh:
            for lineno, line in enumerate(fh, 1):
                line = line.strip()
                if line and not line.startswith("#"):
                    yield lineno, line
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: {what} file is not text") from None
