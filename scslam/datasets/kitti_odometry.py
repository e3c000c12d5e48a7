"""KITTI odometry benchmark reader.

Layout (official)::

    ROOT/sequences/XX/image_0/000000.png ...   (image_0, image_1 grey; image_2, image_3 colour)
    ROOT/sequences/XX/calib.txt                 P0: .. P3: rows (3x4 row-major), optional Tr:
    ROOT/sequences/XX/times.txt                 one timestamp (s) per frame
    ROOT/poses/XX.txt                           optional ground truth, sequences 00-10

Ground truth. ``poses/XX.txt`` holds ``T_world_cam0`` of the left *grey* camera (cam0), world =
cam0 at frame 0. All four rectified cameras share cam0's orientation and differ by a translation:
``P_k = K [I | t_k]`` with ``t_k = K^-1 P_k[:, 3]``, so ``T_camk_cam0 = [I | t_k]``. The reader
exposes poses of the *chosen* camera with that camera's first frame as world:

    T_world_camk(t) = T_camk_cam0 @ inv(T_world_cam0(0)) @ T_world_cam0(t) @ inv(T_camk_cam0)

For camera 0 this is the file itself (its first pose is the identity). Rotations are unchanged,
translations differ by the rotation of the baseline (at most ~6 cm for camera 2).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scslam.datasets.base import (
    Frame,
    ImageFileSequence,
    PathLike,
    Size,
    frame_times,
    list_images,
    read_image,
    read_rgb,
    require_dir,
)
from scslam.datasets.textfiles import calib_array, read_calib_file, read_scalars, rigid_problem
from scslam.errors import DatasetError
from scslam.trajectory import read_kitti_poses

#: Frame rate of the KITTI cameras, used for timestamps when ``times.txt`` is absent.
KITTI_FPS = 10.0


def sequence_name(sequence: int | str) -> str:
    """``6``, ``"6"`` or ``"06"`` -> ``"06"``; other names are kept as given."""
    text = str(sequence).strip()
    return f"{int(text):02d}" if text.isdigit() else text


def read_odometry_calib(path: Path) -> dict[str, np.ndarray]:
    """Read ``calib.txt``: every ``P0:``..``P3:`` and ``Tr:`` row present, as 3x4 float64.

    Rows may be absent; a present row that does not hold 12 numbers is an error with file:line.
    """
    rows = read_calib_file(path)
    out = {}
    for key in ("P0", "P1", "P2", "P3", "Tr"):
        vals = calib_array(rows, path, key, 12, required=False)
        if vals is not None:
            out[key] = vals.reshape(3, 4)
    return out


def camera_offset(P: np.ndarray, path: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(K, t)`` of a rectified projection ``P = K [I | t]`` (K 3x3, t (3,))."""
    K = P[:3, :3].copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(f"{path}: '{key}:' row has fx or fy <= 0")
    try:
        return K, np.linalg.solve(K, P[:, 3])
    except np.linalg.LinAlgError:
        raise DatasetError(f"{path}: '{key}:' row's left 3x3 block (K) is singular") from None


class KittiOdometry(ImageFileSequence):
    """A KITTI odometry sequence, read lazily.

    Args:
        root: folder holding ``sequences/`` (and optionally ``poses/``).
        sequence: sequence id (``6``, ``"06"``).
        camera: 0/1 grey (replicated to RGB) or 2/3 colour.
        size: output ``(W, H)``, or None for the native size.

    Attributes:
        K: ``(3, 3)`` from ``P<camera>``, scaled to the output size.
        timestamps: ``(N,)`` from ``times.txt`` (or ``i / 10`` s when the file is absent).
        gt_poses: ``(N, 4, 4)`` ``T_world_cam`` of this camera (world = its first frame), or None
            when ``poses/XX.txt`` is absent. See the module docstring.
        T_cam0_velo: ``(4, 4)`` from the ``Tr:`` row, or None.

    Raises:
        DatasetError: missing folders or calibration row, malformed calibration / times / poses,
            counts of times or poses that differ from the number of images.
    """

    def __init__(self, root: PathLike, sequence: int | str, camera: int = 2, size: Size = None):
        root = Path(root)
        seq = sequence_name(sequence)
        if camera not in (0, 1, 2, 3):
            raise DatasetError(f"camera: KITTI cameras are 0, 1, 2, 3, got {camera!r}")
        self.camera = int(camera)
        seq_dir = require_dir(root / "sequences" / seq, f"KITTI odometry sequence {seq} under {root}")
        if not (seq_dir / f"image_{camera}").is_dir():
            others = [c for c in range(4) if (seq_dir / f"image_{c}").is_dir()]
            if others:
                kinds = ", ".join(f"{c} ({'grey' if c < 2 else 'colour'})" for c in others)
                raise DatasetError(
                    f"{seq_dir / f'image_{camera}'}: folder not found; sequence {seq} has camera {kinds}: "
                    f"give --camera {others[0]} (or data.camera={others[0]})"
                )
        self._files = list_images(seq_dir / f"image_{camera}", f"images of camera {camera}")
        n = len(self._files)

        calib_path = seq_dir / "calib.txt"
        calib = read_odometry_calib(calib_path)
        key = f"P{camera}"
        if key not in calib:
            raise DatasetError(f"{calib_path}: no '{key}:' row, needed for camera {camera}")
        K, self._t_cam = camera_offset(calib[key], calib_path, key)
        self.T_cam0_velo: np.ndarray | None = None
        if "Tr" in calib:
            self.T_cam0_velo = np.vstack([calib["Tr"], [0.0, 0.0, 0.0, 1.0]])

        self._times = frame_times(
            seq_dir / "times.txt", lambda p: read_scalars(p, "timestamp"), self._files, KITTI_FPS
        )

        self._poses: np.ndarray | None = None
        pose_path = root / "poses" / f"{seq}.txt"
        if pose_path.is_file():
            poses0 = read_kitti_poses(pose_path)
            if len(poses0) != n:
                raise DatasetError(
                    f"{pose_path}: {len(poses0)} poses for {n} images in {self._files[0].parent}"
                )
            for i, T in enumerate(poses0):
                problem = rigid_problem(T)
                if problem:
                    raise DatasetError(f"{pose_path}: pose {i} (0-based) {problem}")
            self._poses = self._camera_poses(poses0)

        native = read_rgb(self._files[0])
        self._setup(f"kitti_odometry/{seq}/image_{camera}", (native.shape[1], native.shape[0]), K, size)

    def _camera_poses(self, poses0: np.ndarray) -> np.ndarray:
        """cam0 poses (world = cam0 at frame 0) -> this camera's poses (world = its frame 0)."""
        T_k_0 = np.eye(4)
        T_k_0[:3, 3] = self._t_cam
        T_0_k = np.eye(4)
        T_0_k[:3, 3] = -self._t_cam
        rebase = T_k_0 @ np.linalg.inv(poses0[0])
        return rebase @ poses0 @ T_0_k

    @property
    def gt_poses(self) -> np.ndarray | None:
        return None if self._poses is None else self._poses.copy()

    def _load(self, i: int) -> Frame:
        path = self._files[i]
        image, full = self._fit_full(read_image(path), path)
        pose = None if self._poses is None else self._poses[i].copy()
        return Frame(i, path.stem, image, float(self._times[i]), self.K, pose, None, full)
