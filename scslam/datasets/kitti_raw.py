"""KITTI raw (synced + rectified) reader, with Velodyne ground-truth depth.

Layout (official)::

    ROOT/DATE/calib_cam_to_cam.txt                  P_rect_0k (3x4), R_rect_00 (3x3), ...
    ROOT/DATE/calib_velo_to_cam.txt                 R (3x3), T (3): Velodyne -> cam0 (unrectified)
    ROOT/DATE/DATE_drive_XXXX_sync/image_0k/data/0000000000.png ...
    ROOT/DATE/DATE_drive_XXXX_sync/image_0k/timestamps.txt        "2011-09-26 13:02:25.964389445"
    ROOT/DATE/DATE_drive_XXXX_sync/velodyne_points/data/0000000000.bin   float32 x, y, z, reflectance

Ground-truth depth follows the Eigen-split evaluation of the depth literature (Eigen et al.
2014, as re-implemented by Monodepth2 and SC-Depth): a point ``X`` of the scan is projected with
``P_rect_0k @ R_rect_00 @ [R|T]_velo_to_cam``; points behind the scanner (``x < 0``) or the camera
(depth <= 0) are dropped; pixel coordinates are rounded and, by default, shifted by one pixel
(``round(u) - 1``), the 1-based-index legacy of the original MATLAB code that published numbers
carry; where several points land in a pixel the nearest depth is kept; empty pixels are 0.

:meth:`KittiRaw.gt_depth` always returns this map at the *native* image size, which is where
depth is evaluated (predictions are resized up to it). ``Frame.depth`` is at the *output* size:
when the sequence is resized the scan is projected again with the projection matrix scaled like
``K`` (not a resampled native map), so every valid pixel holds a real LiDAR depth.
"""

from __future__ import annotations

import calendar
import re
from datetime import datetime
from pathlib import Path
from typing import NamedTuple

import numpy as np

from frontend.geometry import scale_intrinsics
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
    require_file,
)
from scslam.datasets.kitti_odometry import KITTI_FPS
from scslam.datasets.textfiles import calib_array, read_calib_file
from scslam.errors import DatasetError
from scslam.textlines import data_lines

_DATE = re.compile(r"^\d{4}_\d{2}_\d{2}$")
_DRIVE = re.compile(r"(?:(\d{4}_\d{2}_\d{2})_drive_)?(\d{1,4})(?:_sync)?")


def drive_name(drive: int | str) -> str:
    """``2``, ``"0002"`` or ``"2011_09_26_drive_0002_sync"`` -> ``"0002"``."""
    m = _DRIVE.fullmatch(str(drive).strip())
    if not m:
        raise DatasetError(f"drive: expected a KITTI raw drive number such as 0002, got {drive!r}")
    return f"{int(m.group(2)):04d}"


def parse_kitti_raw_timestamps(path: Path) -> np.ndarray:
    """``timestamps.txt`` lines ``YYYY-MM-DD HH:MM:SS.fffffffff`` -> ``(N,)`` POSIX seconds (UTC)."""
    out = []
    for lineno, line in data_lines(path, "timestamps"):
        whole, _, frac = line.partition(".")
        try:
            t = datetime.strptime(whole, "%Y-%m-%d %H:%M:%S")
            f = float("0." + frac) if frac else 0.0
            if frac and not frac.isdigit():
                raise ValueError(frac)
        except ValueError:
            raise DatasetError(
                f"{path}:{lineno}: expected 'YYYY-MM-DD HH:MM:SS.fraction', got {line[:40]!r}"
            ) from None
        out.append(calendar.timegm(t.timetuple()) + f)
    return np.asarray(out, dtype=np.float64)


def load_velodyne(path: Path) -> np.ndarray:
    """A Velodyne scan ``.bin`` (float32 x, y, z, reflectance) -> ``(N, 4)`` float32."""
    if not path.is_file():
        raise DatasetError(f"{path}: Velodyne scan not found")
    data = np.fromfile(path, dtype=np.float32)
    if data.size % 4:
        raise DatasetError(f"{path}: size is not a whole number of float32 (x, y, z, r) points")
    return data.reshape(-1, 4)


def project_velodyne(
    points: np.ndarray, P_img_velo: np.ndarray, size: tuple[int, int], pixel_offset: int = 1
) -> np.ndarray:
    """Sparse depth map of a Velodyne scan, as the Eigen-split evaluation builds it.

    Args:
        points: ``(N, 3+)`` scan points in the Velodyne frame (extra columns ignored).
        P_img_velo: ``(3, 4)`` projection from Velodyne coordinates to pixels.
        size: ``(W, H)`` of the depth map.
        pixel_offset: subtracted from the rounded pixel coordinates (1 reproduces the standard
            evaluation, 0 is the geometric pixel-centre convention).

    Returns:
        ``(H, W)`` float32 depth in metres, 0 where no point landed; the nearest point wins.
    """
    w, h = size
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    pts = pts[pts[:, 0] >= 0]
    uvz = pts @ P_img_velo[:, :3].T + P_img_velo[:, 3]
    z = uvz[:, 2]
    front = z > 0
    uvz, z = uvz[front], z[front]
    u = np.round(uvz[:, 0] / z).astype(np.int64) - pixel_offset
    v = np.round(uvz[:, 1] / z).astype(np.int64) - pixel_offset
    inside = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    depth = np.full(h * w, np.inf)
    np.minimum.at(depth, v[inside] * w + u[inside], z[inside])
    depth[np.isinf(depth)] = 0.0
    return depth.reshape(h, w).astype(np.float32)


class EigenSample(NamedTuple):
    """One line of an Eigen split file (``2011_09_26/2011_09_26_drive_0002_sync 0000000069 l``)."""

    date: str
    drive: str
    frame: int
    camera: int


def read_eigen_split(path: PathLike) -> list[EigenSample]:
    """Read ``eigen_test_files.txt``-style lines ``DATE/DATE_drive_XXXX_sync FRAME SIDE``.

    ``SIDE`` is ``l`` (camera 2) or ``r`` (camera 3). Returns the samples in file order.

    Raises:
        DatasetError: missing file or a line that does not parse (file and line number).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: split file not found")
    out = []
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            bad = DatasetError(
                f"{path}:{lineno}: expected 'DATE/DATE_drive_XXXX_sync FRAME l|r', got {line.strip()[:60]!r}"
            )
            if len(parts) != 3 or parts[2] not in ("l", "r") or not parts[1].isdigit():
                raise bad
            date, _, folder = parts[0].strip("/").partition("/")
            m = re.fullmatch(r"(\d{4}_\d{2}_\d{2})_drive_(\d{4})_sync", folder)
            if not _DATE.match(date) or not m or m.group(1) != date:
                raise bad
            out.append(EigenSample(date, m.group(2), int(parts[1]), 2 if parts[2] == "l" else 3))
    if not out:
        raise DatasetError(f"{path}: split file is empty")
    return out


class KittiRaw(ImageFileSequence):
    """One KITTI raw drive (``_sync``, rectified images), read lazily.

    Args:
        root: folder holding the ``DATE`` folders.
        date: ``"2011_09_26"``.
        drive: drive number (``2``, ``"0002"`` or the full folder name).
        camera: 0/1 grey (replicated to RGB) or 2/3 colour.
        size: output ``(W, H)``, or None for the native size.
        eigen_pixel_offset: shift projected LiDAR points by one pixel as the standard Eigen-split
            evaluation does (see the module docstring); False for the geometric convention.

    Attributes:
        K: ``(3, 3)`` from ``P_rect_0<camera>``, scaled to the output size.
        timestamps: ``(N,)`` POSIX seconds from ``image_0k/timestamps.txt`` (read as UTC), or
            ``i / 10`` when that file is absent.
        gt_poses: None (OXTS poses are not read).
        T_cam0_velo: ``(4, 4)`` Velodyne -> unrectified cam0 from ``calib_velo_to_cam.txt``, or None.
        has_depth: True when ``calib_velo_to_cam.txt`` and ``velodyne_points/data`` exist; then
            ``Frame.depth`` is filled and :meth:`gt_depth` works.
    """

    def __init__(
        self,
        root: PathLike,
        date: str,
        drive: int | str,
        camera: int = 2,
        size: Size = None,
        eigen_pixel_offset: bool = True,
    ):
        root = Path(root)
        date = str(date).strip().strip("/")
        if not _DATE.match(date):
            raise DatasetError(f"date: expected a KITTI raw date such as 2011_09_26, got {date!r}")
        if camera not in (0, 1, 2, 3):
            raise DatasetError(f"camera: KITTI cameras are 0, 1, 2, 3, got {camera!r}")
        self.camera = int(camera)
        self.date = date
        self.drive = drive_name(drive)
        date_dir = require_dir(root / date, f"KITTI raw date folder under {root}")
        self.drive_dir = require_dir(
            date_dir / f"{date}_drive_{self.drive}_sync", f"KITTI raw drive {self.drive} of {date}"
        )
        cam_dir = self.drive_dir / f"image_{camera:02d}"
        self._files = list_images(cam_dir / "data", f"images of camera {camera}")
        self._times = frame_times(cam_dir / "timestamps.txt", parse_kitti_raw_timestamps, self._files, KITTI_FPS)

        cam_calib = require_file(date_dir / "calib_cam_to_cam.txt", "KITTI raw camera calibration")
        rows = read_calib_file(cam_calib)
        P_rect = calib_array(rows, cam_calib, f"P_rect_{camera:02d}", 12).reshape(3, 4)
        R_rect = np.eye(4)
        R_rect[:3, :3] = calib_array(rows, cam_calib, "R_rect_00", 9).reshape(3, 3)
        K = P_rect[:3, :3].copy()
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise DatasetError(f"{cam_calib}: 'P_rect_{camera:02d}:' row has fx or fy <= 0")
        self.P_rect = P_rect

        self.eigen_pixel_offset = bool(eigen_pixel_offset)
        self._velo_dir = self.drive_dir / "velodyne_points" / "data"
        velo_calib = date_dir / "calib_velo_to_cam.txt"
        self.P_img_velo: np.ndarray | None = None
        self.T_cam0_velo: np.ndarray | None = None
        if velo_calib.is_file():
            vrows = read_calib_file(velo_calib)
            T = np.eye(4)
            T[:3, :3] = calib_array(vrows, velo_calib, "R", 9).reshape(3, 3)
            T[:3, 3] = calib_array(vrows, velo_calib, "T", 3)
            self.T_cam0_velo = T
            self.P_img_velo = P_rect @ R_rect @ T
        self.has_depth = self.P_img_velo is not None and self._velo_dir.is_dir()

        native = read_rgb(self._files[0])
        self._setup(
            f"kitti_raw/{date}_drive_{self.drive}/image_{camera:02d}",
            (native.shape[1], native.shape[0]),
            K,
            size,
        )
        if self.P_img_velo is not None:
            # Output-size projection: the same pixel scaling as K (S = K_out K_native^-1).
            S = scale_intrinsics(self.K_native, *(o / n_ for o, n_ in zip(self.image_size, self.native_size)))
            self._P_out = S @ np.linalg.inv(self.K_native) @ self.P_img_velo

    def index_of(self, frame_number: int) -> int:
        """Position in this sequence of the image named ``frame_number`` (e.g. 69 for 0000000069)."""
        for i, p in enumerate(self._files):
            if p.stem.isdigit() and int(p.stem) == int(frame_number):
                return i
        raise DatasetError(f"{self._files[0].parent}: no image for frame {frame_number}")

    def velodyne_file(self, i: int) -> Path:
        """The scan of frame ``i`` (same stem as its image)."""
        return self._velo_dir / f"{self._files[i].stem}.bin"

    def _depth(self, i: int, P: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        if not self.has_depth:
            raise DatasetError(
                f"{self.drive_dir}: no ground-truth depth (needs {self._velo_dir} and "
                f"{self.drive_dir.parent / 'calib_velo_to_cam.txt'})"
            )
        points = load_velodyne(self.velodyne_file(i))
        return project_velodyne(points, P, size, 1 if self.eigen_pixel_offset else 0)

    def gt_depth(self, i: int) -> np.ndarray:
        """Sparse LiDAR depth of frame ``i`` at the native image size: ``(H, W)`` float32 metres."""
        i = range(len(self))[i]
        return self._depth(i, self.P_img_velo, self.native_size)

    def _load(self, i: int) -> Frame:
        path = self._files[i]
        image, full = self._fit_full(read_image(path), path)
        depth = self._depth(i, self._P_out, self.image_size) if self.has_depth else None
        return Frame(i, path.stem, image, float(self._times[i]), self.K, None, depth, full)
