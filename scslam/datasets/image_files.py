"""Reading one image file: whole (a file cut short is named as such, never half decoded) and as
RGB, or as its grey pixels where it is an 8-bit grey PNG."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from scslam.datasets.image_kinds import PNG_SIGNATURE, png_kind
from scslam.errors import DatasetError

_PNG_END = b"IEND\xaeB`\x82"  # the IEND chunk type and its fixed CRC


def truncation_problem(data: bytes) -> str | None:
    """Why the PNG or JPEG file ``data`` is cut short (None when complete or another format).

    A PNG must hold its closing IEND chunk; a JPEG its end-of-image marker after the last
    start-of-scan (entropy-coded data never holds ``FF D9``). Checked before decoding so that a
    file cut by a crash or a full disk is named as such, and never half decoded.
    """
    if data.startswith(PNG_SIGNATURE):
        return None if _PNG_END in data else "truncated PNG (no IEND chunk)"
    if data.startswith(b"\xff\xd8"):
        return None if data.rfind(b"\xff\xd9") > data.rfind(b"\xff\xda") else "truncated JPEG (no end-of-image marker)"
    return None


def read_rgb(path: Path) -> np.ndarray:
    """Read an image file as ``(H, W, 3)`` uint8 RGB (grey replicated, alpha dropped).

    EXIF orientation is ignored: pixels stay as the sensor wrote them, matching the intrinsics.

    Raises:
        DatasetError: the file is missing, truncated (PNG/JPEG) or cannot be decoded; the
            message names it.
    """
    img = read_image(path)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img


def read_image(path: Path) -> np.ndarray:
    """As :func:`read_rgb`, but an 8-bit grey PNG (KITTI's ``image_0`` and ``image_1``) comes as
    its ``(H, W)`` uint8 grey pixels, for :meth:`scslam.datasets.base.ImageSequence._fit_full` to resize one channel
    instead of three (the same pixels once replicated)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{path}: image file not found") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read image ({exc.strerror or exc})") from None
    problem = "empty file" if not data else truncation_problem(data)
    if problem is not None:
        raise DatasetError(f"{path}: {problem}")
    buf = np.frombuffer(data, dtype=np.uint8)
    if _is_grey8_png(data):  # decoded as grey: the same pixels as the colour decoder's, at half the decoding
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        if img is not None:
            return img
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise DatasetError(f"{path}: cannot decode image (corrupt or unsupported format)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _is_grey8_png(data: bytes) -> bool:
    """Whether ``data`` is a PNG whose header says 8-bit grey without alpha."""
    kind = png_kind(data[:26]) if data.startswith(PNG_SIGNATURE) else None
    return kind is not None and kind[:2] == (1, 8)  # one channel (colour type 0), 8 bits
