"""Dataset readers: every reader is a lazy :class:`Sequence` of :class:`Frame` objects.

>>> seq = open_sequence("kitti_odometry", root="data/kitti", sequence="09", size=(416, 128))  # doctest: +SKIP
>>> for frame in subsequence(seq, start=0, stride=1, max_frames=100):                        # doctest: +SKIP
...     frame.image, frame.K, frame.pose        # (128, 416, 3) uint8 RGB, (3, 3), (4, 4) or None
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from scslam.datasets.base import (
    SIZE_MULTIPLE,
    Frame,
    Sequence,
    Size,
    SubSequence,
    check_size,
    one_side_from_aspect,
    played_back,
    size_for_aspect,
    subsequence,
)
from scslam.datasets.folder import CameraIntrinsics, ImageFolder, VideoFile, read_intrinsics_yaml
from scslam.datasets.kitti_odometry import KittiOdometry
from scslam.datasets.kitti_raw import EigenSample, KittiRaw, project_velodyne, read_eigen_split
from scslam.datasets.sevenscenes import SevenScenes
from scslam.errors import DatasetError

#: The ``data.kind`` values :func:`open_sequence` accepts.
KINDS = ("kitti_odometry", "kitti_raw", "folder", "video", "7scenes")

__all__ = [
    "KINDS",
    "SIZE_MULTIPLE",
    "CameraIntrinsics",
    "EigenSample",
    "Frame",
    "ImageFolder",
    "KittiOdometry",
    "KittiRaw",
    "Sequence",
    "SevenScenes",
    "SubSequence",
    "VideoFile",
    "frames_found",
    "size_for_aspect",
    "open_from_config",
    "open_sequence",
    "parse_raw_sequence",
    "played_back",
    "project_velodyne",
    "read_eigen_split",
    "read_intrinsics_yaml",
    "reads_key",
    "subsequence",
]


#: ``data.*`` keys that only some kinds read; every kind reads the others.
_KIND_KEYS = {
    "sequence": ("kitti_odometry", "kitti_raw"), "camera": ("kitti_odometry", "kitti_raw"),
    "pattern": ("folder",), "mixed_images": ("folder",), "intrinsics": ("folder", "video"),
    "timestamps": ("folder", "video"),
}


def reads_key(kind: str, key: str) -> bool:
    """Whether input of ``data.kind`` ``kind`` reads ``data.<key>`` (a video has no
    ``data.camera``, a 7-Scenes folder no ``data.sequence``): what a summary or a record names."""
    return kind in _KIND_KEYS.get(key, (kind,))


def parse_raw_sequence(sequence: str) -> tuple[str, str]:
    """``"2011_09_26/0002"``, ``"2011_09_26/2011_09_26_drive_0002_sync"`` or
    ``"2011_09_26_drive_0002"`` -> ``("2011_09_26", "0002")``."""
    text = str(sequence).strip().strip("/")
    m = re.fullmatch(r"(\d{4}_\d{2}_\d{2})/(?:\d{4}_\d{2}_\d{2}_drive_)?(\d{1,4})(?:_sync)?", text)
    if not m:
        m = re.fullmatch(r"(\d{4}_\d{2}_\d{2})_drive_(\d{1,4})(?:_sync)?", text)
    if not m:
        raise DatasetError(
            f"data.sequence: expected DATE/DRIVE for kitti_raw, such as 2011_09_26/0002, got {sequence!r}"
        )
    return m.group(1), f"{int(m.group(2)):04d}"


def open_sequence(
    kind: str,
    root: str | Path | None = None,
    sequence: str | int | None = None,
    camera: int = 2,
    size: Size = None,
    intrinsics: str | Path | CameraIntrinsics | None = None,
    start: int = 0,
    stride: int = 1,
    max_frames: int = 0,
    *,
    pattern: str = "",
    mixed_images: bool = False,
    timestamps: str | Path | None = None,
    ground_truth: str | Path | None = None,
) -> Sequence:
    """Open a dataset by kind; the frames are read lazily.

    Args:
        kind: one of :data:`KINDS`.
        root: ``kitti_odometry``: folder with ``sequences/``; ``kitti_raw``: folder with the
            ``DATE`` folders; ``folder``: the image folder; ``video``: the video file;
            ``7scenes``: the sequence folder.
        sequence: KITTI odometry id (``"09"``) or kitti_raw ``DATE/DRIVE``; ignored by the others.
        camera: KITTI camera 0-3; ignored by the others.
        size: output ``(W, H)``; None or ``(0, 0)`` for the native size; one side 0: that side
            from the input's aspect (:func:`size_for_aspect`).
        intrinsics: intrinsics YAML for ``folder`` / ``video``; ignored by the others.
        start, stride, max_frames: passed to :func:`subsequence` (0 frames = all).
        pattern, mixed_images: ``folder``: glob on the file names (``""`` = every image) and
            whether images of different kinds or sizes are accepted (see :class:`ImageFolder`).
        timestamps: ``folder`` / ``video``: a text file with one time in seconds per frame.
        ground_truth: ``folder`` / ``video``: a pose file, one ``T_world_cam`` per frame.

    Raises:
        DatasetError: unknown kind (the message lists the valid ones) or any reader error.
    """
    if kind not in KINDS:
        raise DatasetError(f"data.kind: unknown dataset kind {kind!r} (valid: {', '.join(KINDS)})")
    if root is None or str(root) == "":
        raise DatasetError(f"data.root: a dataset path is required for kind {kind!r}")
    size = size if one_side_from_aspect(size) else check_size(size)  # one side 0: the reader takes it from the aspect
    if kind == "kitti_odometry":
        if sequence is None or str(sequence) == "":
            raise DatasetError("data.sequence: a KITTI odometry sequence id such as 09 is required")
        seq: Sequence = KittiOdometry(root, sequence, camera=camera, size=size)
    elif kind == "kitti_raw":
        date, drive = parse_raw_sequence("" if sequence is None else str(sequence))
        seq = KittiRaw(root, date, drive, camera=camera, size=size)
    elif kind == "folder":
        seq = ImageFolder(root, intrinsics, size=size, pattern=pattern, mixed_images=mixed_images,
                          timestamps=timestamps, ground_truth=ground_truth)
    elif kind == "video":
        seq = VideoFile(root, intrinsics, size=size, timestamps=timestamps, ground_truth=ground_truth)
    else:
        seq = SevenScenes(root, size=size)
    return subsequence(seq, start, stride, max_frames)


def frames_found(seq: Sequence) -> int:
    """Frames the input of ``seq`` holds, before ``start`` / ``stride`` / ``max_frames`` (for an
    image folder: the images ``data.pattern`` picks)."""
    while isinstance(seq, SubSequence):
        seq = seq.parent
    return int(getattr(seq, "found", len(seq)))


def open_from_config(data: Any) -> Sequence:
    """Open the sequence a ``data:`` config section describes.

    ``data`` is any object with the attributes ``kind, root, sequence, camera, width, height,
    intrinsics, start, stride, max_frames`` (``width = height = 0``: native size; one of them 0:
    that side from the input's aspect, :func:`size_for_aspect`), and optionally ``pattern,
    mixed_images, timestamps, ground_truth``.
    """
    width, height = int(data.width), int(data.height)
    return open_sequence(
        data.kind,
        root=data.root,
        sequence=data.sequence,
        camera=data.camera,
        size=None if width == 0 and height == 0 else (width, height),
        intrinsics=data.intrinsics or None,
        start=data.start,
        stride=data.stride,
        max_frames=data.max_frames,
        pattern=getattr(data, "pattern", ""),
        mixed_images=bool(getattr(data, "mixed_images", False)),
        timestamps=getattr(data, "timestamps", "") or None,
        ground_truth=getattr(data, "ground_truth", "") or None,
    )
