"""Microsoft 7-Scenes reader (one sequence folder, e.g. ``redkitchen/seq-01``).

Files per frame ``NNNNNN``::

    frame-NNNNNN.color.png | .jpg   640x480 RGB
    frame-NNNNNN.depth.png          uint16 millimetres; 0 and 65535 are invalid
    frame-NNNNNN.pose.txt           4x4 camera-to-world (T_world_cam), 4 lines of 4 numbers

Intrinsics come from ``camera-intrinsics.txt`` (a 3x3 matrix, 3 lines of 3 numbers) when the
folder has one, else the dataset's published values fx = fy = 585, cx = 320, cy = 240.
Poses keep the dataset's world frame. The Kinect depth is not registered to the colour camera
in 7-Scenes; it is returned as stored, resized with nearest-neighbour sampling to the output
size. Timestamps are ``i / 30`` s (the Kinect's rate).
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from scslam.datasets.base import (
    Frame,
    ImageSequence,
    PathLike,
    Size,
    image_wh,
    read_rgb,
    require_dir,
    resize_depth,
)
from scslam.datasets.textfiles import read_matrix, rigid_problem
from scslam.errors import DatasetError
from scslam.trajectory import project_rotations

#: Published 7-Scenes intrinsics, used when the folder holds no ``camera-intrinsics.txt``.
SEVENSCENES_K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
SEVENSCENES_FPS = 30.0

_COLOR = re.compile(r"^frame-(\d+)\.color\.(png|jpg|jpeg)$", re.IGNORECASE)


def read_depth_png(path: Path) -> np.ndarray:
    """A uint16 millimetre depth PNG -> ``(H, W)`` float32 metres, 0 (and 65535) -> 0."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        if not path.is_file():
            raise DatasetError(f"{path}: depth file not found")
        raise DatasetError(f"{path}: cannot decode depth image (corrupt or unsupported format)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"{path}: expected a single-channel uint16 depth PNG, got {raw.dtype} {raw.shape}")
    depth = raw.astype(np.float32) / 1000.0
    depth[(raw == 0) | (raw == 65535)] = 0.0
    return depth


def read_pose_txt(path: Path) -> np.ndarray:
    """A 4x4 pose file -> ``(4, 4)`` float64, checked to be a rigid transform, its rotation
    projected onto SO(3): 7-Scenes' KinectFusion rotations are orthonormal only to 2-4e-4."""
    T = read_matrix(path, 4, 4, "pose")
    problem = rigid_problem(T)
    if problem:
        raise DatasetError(f"{path}: pose {problem}")
    return project_rotations(T)


def is_sevenscenes_folder(path: PathLike) -> bool:
    """Whether ``path`` is a folder of 7-Scenes frames (``frame-NNNNNN.color.png/jpg``)."""
    folder = Path(path)
    return folder.is_dir() and any(_COLOR.match(p.name) for p in folder.glob("frame-*.color.*"))


def color_files(folder: PathLike) -> list[Path]:
    """The colour frames ``frame-NNNNNN.color.png/jpg`` of a 7-Scenes folder, by frame number
    (the depth maps and pose files beside them are not frames).

    Raises:
        DatasetError: a missing folder or no colour frame.
    """
    folder = require_dir(Path(folder), "7-Scenes sequence folder")
    found = []
    for p in folder.iterdir():
        m = _COLOR.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        raise DatasetError(f"{folder}: no frame-NNNNNN.color.png/jpg images (7-Scenes sequence folder)")
    return [p for _, p in sorted(found)]


class SevenScenes(ImageSequence):
    """A 7-Scenes sequence folder, read lazily.

    Args:
        path: folder holding ``frame-NNNNNN.*`` files.
        size: output ``(W, H)``, or None for the native size.

    Attributes:
        has_depth / has_poses: whether the first frame has a depth / pose file; then every
            frame must have one (a missing one is an error naming it).
        gt_poses: ``(N, 4, 4)`` ``T_world_cam`` (all pose files, read on first use), or None.
    """

    def __init__(self, path: PathLike, size: Size = None):
        folder = require_dir(Path(path), "7-Scenes sequence folder")
        self.folder = folder
        self._files = color_files(folder)
        self._ids = [p.name.split(".")[0] for p in self._files]

        intr = folder / "camera-intrinsics.txt"
        K = read_matrix(intr, 3, 3, "intrinsics") if intr.is_file() else SEVENSCENES_K.copy()
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise DatasetError(f"{intr}: fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
        self.has_depth = self._depth_path(0).is_file()
        self.has_poses = self._pose_path(0).is_file()
        self._poses: np.ndarray | None = None
        first = read_rgb(self._files[0])
        self._setup(f"7scenes/{folder.parent.name}/{folder.name}", image_wh(first), K, size)

    def _depth_path(self, i: int) -> Path:
        return self.folder / f"{self._ids[i]}.depth.png"

    def _pose_path(self, i: int) -> Path:
        return self.folder / f"{self._ids[i]}.pose.txt"

    def __len__(self) -> int:
        return len(self._files)

    @property
    def timestamps(self) -> np.ndarray:
        return np.arange(len(self), dtype=np.float64) / SEVENSCENES_FPS

    @property
    def gt_poses(self) -> np.ndarray | None:
        if not self.has_poses:
            return None
        if self._poses is None:
            self._poses = np.stack([read_pose_txt(self._pose_path(i)) for i in range(len(self))])
        return self._poses.copy()

    def _load(self, i: int) -> Frame:
        path = self._files[i]
        image, full = self._fit_full(read_rgb(path), path)
        depth = pose = None
        if self.has_depth:
            depth = resize_depth(read_depth_png(self._depth_path(i)), self.image_size)
        if self.has_poses:
            pose = self._poses[i].copy() if self._poses is not None else read_pose_txt(self._pose_path(i))
        return Frame(i, self._ids[i], image, i / SEVENSCENES_FPS, self.K, pose, depth, full)
