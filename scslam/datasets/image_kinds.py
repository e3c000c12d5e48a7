"""What kind of image a file holds (format, channels, bit depth, size), read from its header.

Used by the folder reader to refuse a folder that mixes images of different kinds or sizes
(7-Scenes keeps ``frame-NNNNNN.color.jpg`` beside ``frame-NNNNNN.depth.png``). PNG and JPEG
headers are parsed directly (a few bytes per file, nothing decoded); other formats are decoded
once with OpenCV.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from scslam.errors import DatasetError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # colour type -> channels once decoded (palette: RGB)
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_EXTENSION_ALIASES = {".jpeg": ".jpg", ".tiff": ".tif"}


@dataclass(frozen=True)
class ImageKind:
    """Format (lower-case extension, ``.jpeg`` as ``.jpg``), channels, bits per channel, size."""

    extension: str
    channels: int
    bits: int
    width: int
    height: int

    def describe(self) -> str:
        """E.g. ``.png 640x480 1-channel 16-bit``."""
        return f"{self.extension} {self.width}x{self.height} {self.channels}-channel {self.bits}-bit"


def png_kind(head: bytes) -> tuple[int, int, int, int] | None:
    """``(channels once decoded, bits per channel, width, height)`` from a PNG's first 26 bytes
    (its IHDR chunk), None where they are not one."""
    if len(head) < 26 or head[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", head[16:24])
    bits, colour = head[24], head[25]
    return _PNG_CHANNELS.get(colour, 0), (8 if colour == 3 else bits), width, height


def _jpeg_kind(path: Path) -> tuple[int, int, int, int] | None:
    with open(path, "rb") as fh:
        if fh.read(2) != b"\xff\xd8":
            return None
        while True:
            byte = fh.read(1)
            while byte and byte != b"\xff":  # skip to the next marker
                byte = fh.read(1)
            while byte == b"\xff":  # fill bytes
                byte = fh.read(1)
            if not byte:
                return None
            marker = byte[0]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                continue  # markers without a length
            raw = fh.read(2)
            if len(raw) < 2:
                return None
            length = struct.unpack(">H", raw)[0]
            if marker in _JPEG_SOF:
                body = fh.read(6)
                if len(body) < 6:
                    return None
                bits, height, width, channels = struct.unpack(">BHHB", body)
                return channels, bits, width, height
            if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before it
                return None
            fh.seek(length - 2, 1)


def image_kind(path: Path) -> ImageKind:
    """The :class:`ImageKind` of one image file.

    Raises:
        DatasetError: the file cannot be read or decoded; the message names it.
    """
    path = Path(path)
    ext = path.suffix.lower()
    ext = _EXTENSION_ALIASES.get(ext, ext)
    try:
        with open(path, "rb") as fh:
            head = fh.read(32)
        found = None
        if head.startswith(PNG_SIGNATURE):
            found = png_kind(head)
        elif head.startswith(b"\xff\xd8"):
            found = _jpeg_kind(path)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read image ({exc.strerror or exc})") from None
    if found is None:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"{path}: cannot decode image (corrupt or unsupported format)")
        channels = 1 if img.ndim == 2 else int(img.shape[2])
        found = (channels, int(np.dtype(img.dtype).itemsize * 8), int(img.shape[1]), int(img.shape[0]))
    return ImageKind(ext, *found)


def _suggest_pattern(files: list[Path]) -> str:
    """A ``data.pattern`` that picks ``files``: their shared inner suffix (``*.color.*``) or extension."""
    inner = {Path(p.stem).suffix for p in files}
    if len(inner) == 1 and next(iter(inner)):
        return f"*{next(iter(inner))}.*"
    return f"*{files[0].suffix}"


def check_same_kind(folder: Path, files: list[Path]) -> None:
    """Raise when the images ``files`` of ``folder`` differ in format, channels, bit depth or size.

    Files that cannot be read or decoded are left out here: reading them fails frame by frame,
    as ``data.on_bad_frame`` says.

    Raises:
        DatasetError: one line naming the folder, each kind found with its count, and a
            ``data.pattern`` that would pick the most common kind.
    """
    kinds = {}
    for p in files:
        try:
            kinds[p] = image_kind(p)
        except DatasetError:  # an unreadable file is the reader's to report (data.on_bad_frame)
            continue
    counts = Counter(kinds.values())
    if len(counts) <= 1:
        return
    found = ", ".join(f"{n} x {kind.describe()}" for kind, n in counts.most_common())
    common = counts.most_common(1)[0][0]
    pattern = _suggest_pattern([p for p, k in kinds.items() if k == common])
    raise DatasetError(
        f"{folder}: the images differ in kind or size ({found}); pick the camera frames with "
        f"data.pattern (e.g. --set \"data.pattern='{pattern}'\") or allow them with data.mixed_images: true"
    )
