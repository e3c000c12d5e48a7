"""Your own footage: a folder of images or a video file, with an intrinsics YAML.

Intrinsics YAML (keys other than these are an error)::

    fx: 718.856          # focal lengths in pixels, > 0
    fy: 718.856
    cx: 607.19           # principal point in pixels
    cy: 185.22
    width: 1241          # optional: the image size these numbers belong to (checked)
    height: 376
    fps: 10              # optional: frame rate of an image folder (default 10), and of a video
                         # whose container has none; timestamps are frame / fps
    distortion: [k1, k2, p1, p2, k3]   # optional, OpenCV order (4, 5, 8, 12 or 14 numbers)
    # or, instead of distortion, OpenCV-style top-level keys (each optional, default 0):
    k1: -0.28
    k2: 0.07
    p1: 0.0
    p2: 0.0
    k3: 0.0

``configs/cameras/example.yaml`` is a commented example. Timestamps other than ``frame / fps``
come from a text file with one time in seconds per frame (``data.timestamps``).

Distortion is removed on read (``cv2.initUndistortRectifyMap`` + ``cv2.remap``, bilinear) onto
the *same* pinhole ``K``: the sequence's ``K`` is the YAML's (scaled to the output size), and the
undistorted image keeps the native size, so strongly barrel-distorted footage gets black corners
rather than a changed field of view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from scslam.datasets.base import (
    Frame,
    ImageFileSequence,
    ImageSequence,
    PathLike,
    Size,
    frame_times,
    image_wh,
    list_images,
    read_rgb,
    require_file,
    time_order_problem,
)
from scslam.datasets.image_kinds import check_same_kind
from scslam.datasets.textfiles import read_scalars
from scslam.errors import DatasetError

#: Frame rate assumed for image folders when the YAML gives none.
DEFAULT_FPS = 10.0

#: OpenCV's names of the first five distortion coefficients, accepted as top-level keys.
OPENCV_DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")

_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "fps", "distortion", *OPENCV_DISTORTION_KEYS)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics (pixels) with optional image size, frame rate and OpenCV distortion."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    distortion: tuple[float, ...] | None = None

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def _number(data: dict, key: str, path: Path, positive: bool) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DatasetError(f"{path}: '{key}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise DatasetError(f"{path}: '{key}' must be > 0, got {value!r}")
    return float(value)


def read_intrinsics_yaml(path: PathLike) -> CameraIntrinsics:
    """Read and validate an intrinsics YAML (format in the module docstring).

    Raises:
        DatasetError: missing file, bad YAML, unknown / missing key, fx or fy <= 0, a
            non-positive width, height or fps, a distortion list of the wrong length, both
            ``distortion`` and ``k1 k2 p1 p2 k3``; the message names the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: intrinsics file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise DatasetError(f"{path}{where}: not valid YAML") from None
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: intrinsics file is not text") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a mapping with fx, fy, cx, cy")
    unknown = sorted(str(k) for k in data if k not in _KEYS)
    if unknown:
        raise DatasetError(f"{path}: unknown key '{unknown[0]}' (valid: {', '.join(_KEYS)})")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise DatasetError(f"{path}: missing key '{missing[0]}' (fx, fy, cx, cy are required)")
    fx, fy = _number(data, "fx", path, True), _number(data, "fy", path, True)
    cx, cy = _number(data, "cx", path, False), _number(data, "cy", path, False)
    size = []
    for key in ("width", "height"):
        v = data.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
            raise DatasetError(f"{path}: '{key}' must be a positive integer, got {v!r}")
        size.append(v)
    if (size[0] is None) != (size[1] is None):
        raise DatasetError(f"{path}: give both 'width' and 'height' or neither")
    fps = _number(data, "fps", path, True) if data.get("fps") is not None else None
    dist = data.get("distortion")
    named = [k for k in OPENCV_DISTORTION_KEYS if data.get(k) is not None]
    if named and dist is not None:
        raise DatasetError(
            f"{path}: give the distortion either as 'distortion: [...]' or as {', '.join(OPENCV_DISTORTION_KEYS)}, "
            f"not both (found 'distortion' and '{named[0]}')"
        )
    if named:
        dist = [_number(data, k, path, False) if k in named else 0.0 for k in OPENCV_DISTORTION_KEYS]
    if dist is not None:
        if not isinstance(dist, (list, tuple)) or len(dist) not in (4, 5, 8, 12, 14):
            raise DatasetError(
                f"{path}: 'distortion' must be a list of 4, 5, 8, 12 or 14 numbers "
                f"([k1, k2, p1, p2, k3, ...]), got {dist!r}"
            )
        if not all(
            not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in dist
        ):
            raise DatasetError(f"{path}: 'distortion' must hold finite numbers, got {dist!r}")
        dist = tuple(float(v) for v in dist)
        if not any(dist):
            dist = None
    return CameraIntrinsics(fx, fy, cx, cy, size[0], size[1], fps, dist)


def _as_intrinsics(intrinsics: PathLike | CameraIntrinsics | None) -> CameraIntrinsics:
    if isinstance(intrinsics, CameraIntrinsics):
        return intrinsics
    if intrinsics is None or str(intrinsics) == "":
        raise DatasetError(
            "data.intrinsics: an intrinsics YAML (fx, fy, cx, cy) is required for folder and video input"
        )
    return read_intrinsics_yaml(intrinsics)


class _Undistorting(ImageSequence):
    """Shared set-up of the folder and video readers: intrinsics, size check, undistortion."""

    def _setup_camera(
        self, name: str, cam: CameraIntrinsics, native: tuple[int, int], where: object, size: Size
    ):
        if cam.width is not None and (cam.width, cam.height) != native:
            raise DatasetError(
                f"{where}: frames are {native[0]}x{native[1]} but the intrinsics are for "
                f"{cam.width}x{cam.height}"
            )
        self.intrinsics = cam
        self._maps = None
        if cam.distortion is not None:
            self._maps = cv2.initUndistortRectifyMap(
                cam.K, np.asarray(cam.distortion), None, cam.K, native, cv2.CV_16SC2
            )
        self._setup(name, native, cam.K, size)

    def _prepare(self, img: np.ndarray) -> np.ndarray:
        if self._maps is None:
            return img
        return cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR)

    def _read_ground_truth(self, path: PathLike | None, n: int, where: str) -> None:
        self._gt = None if path is None or str(path) == "" else read_ground_truth(path, n, where)

    @property
    def gt_poses(self) -> np.ndarray | None:
        gt = getattr(self, "_gt", None)
        return None if gt is None else gt.copy()

    def _pose(self, i: int) -> np.ndarray | None:
        gt = getattr(self, "_gt", None)
        return None if gt is None else gt[i].copy()


def read_ground_truth(path: PathLike, n: int, where: str) -> np.ndarray:
    """``data.ground_truth``: one camera pose ``T_world_cam`` per frame, 12 numbers (KITTI 3x4)
    or 16 (a flattened 4x4) a line, exactly ``n`` of them (``where`` names the frames); ``(n, 4, 4)``.

    Raises:
        DatasetError: missing file, bad lines, another count than ``n``; the message names the file.
    """
    from scslam.trajectory import read_pose_matrices

    path = require_file(Path(path), "data.ground_truth: one camera-to-world pose per frame")
    poses = read_pose_matrices(path)
    if len(poses) != n:
        raise DatasetError(f"{path}: {len(poses)} poses for the {where} (data.ground_truth: one per frame)")
    return poses


def read_timestamps(path: PathLike, n: int, where: str) -> np.ndarray:
    """``data.timestamps``: one time in seconds per line, exactly ``n`` of them (``where`` names
    the frames, for the message), ``(n,)`` float64.

    Raises:
        DatasetError: missing file, a line that is not one number, another count than ``n``,
            a time not later than the one before it; the message names the file.
    """
    path = require_file(Path(path), "data.timestamps: one time in seconds per frame")
    times = frame_times(path, lambda p: read_scalars(p, "timestamp"), range(n), DEFAULT_FPS, where=where)
    bad = np.flatnonzero(np.diff(times) <= 0)  # the rule of time_order_problem, on the whole file
    if len(bad):
        i = int(bad[0]) + 1
        raise DatasetError(f"{path}: timestamp {i + 1} {time_order_problem(times[i - 1], times[i])} "
                           "(data.timestamps)")
    return times


def select_images(path: PathLike, pattern: str = "", mixed_images: bool = False) -> list[Path]:
    """The images of folder ``path`` an image-folder input reads (``scslam run``'s ``folder``,
    ``scslam infer``), in natural name order: those ``pattern`` picks (a glob on the file names;
    ``""`` or ``"*"`` = every image file), all of one kind and size unless ``mixed_images``.

    Raises:
        DatasetError: a missing folder, no image (matching ``pattern``), a pattern with a ``/``,
            images of different kinds (the message suggests a pattern).
    """
    path = Path(path)
    pattern = str(pattern or "*")
    if "/" in pattern or "\\" in pattern:
        raise DatasetError(f"data.pattern: a glob on file names inside {path}, without '/', got {pattern!r}")
    if pattern == "*":
        files = list_images(path, "image folder")
    else:
        try:
            files = list_images(path, f"image folder, data.pattern {pattern!r}", pattern)
        except DatasetError:
            if not path.is_dir():
                raise
            n = len(list_images(path, "image folder"))
            raise DatasetError(
                f"{path}: no image file matches data.pattern {pattern!r} ({n} images in the folder)"
            ) from None
    if not mixed_images:
        check_same_kind(path, files)
    return files


class ImageFolder(_Undistorting, ImageFileSequence):
    """The images of one folder (natural name order: ``img2`` before ``img10``), read lazily.

    Args:
        path: the folder.
        intrinsics: intrinsics YAML path or a :class:`CameraIntrinsics`.
        size: output ``(W, H)``, or None for the native size.
        pattern: glob on the file names (``*.color.*``); ``""`` or ``"*"`` = every image file.
        mixed_images: accept images that differ in format, channels, bit depth or size
            (otherwise a DatasetError names the kinds found and suggests a ``pattern``).
        timestamps: a text file with one time in seconds per image (after ``pattern``).
        ground_truth: a pose file with one ``T_world_cam`` per image (after ``pattern``), 12 or
            16 numbers a line (:func:`read_ground_truth`); None: no ground truth.

    Timestamps are read from ``timestamps``, else ``i / fps`` with the YAML's ``fps`` (default
    10). ``found`` is the number of images the folder holds that ``pattern``
    picks.
    """

    def __init__(self, path: PathLike, intrinsics: PathLike | CameraIntrinsics, size: Size = None,
                 *, pattern: str = "", mixed_images: bool = False, timestamps: PathLike | None = None,
                 ground_truth: PathLike | None = None):
        path = Path(path)
        self._files = select_images(path, pattern, mixed_images)
        cam = _as_intrinsics(intrinsics)
        self.fps = cam.fps or DEFAULT_FPS
        self.found = len(self._files)
        if timestamps is not None and str(timestamps) != "":
            self._times = read_timestamps(timestamps, len(self._files), f"{len(self._files)} images in {path}")
        else:
            self._times = np.arange(len(self._files), dtype=np.float64) / self.fps
        self._read_ground_truth(ground_truth, len(self._files), f"{len(self._files)} images in {path}")
        first = read_rgb(self._files[0])
        self._setup_camera(f"folder/{path.name}", cam, image_wh(first), self._files[0], size)

    def _load(self, i: int) -> Frame:
        path = self._files[i]
        image, full = self._fit_full(read_rgb(path), path)
        return Frame(i, path.stem, image, float(self._times[i]), self.K, self._pose(i), full_image=full)


class VideoFile(_Undistorting):
    """The frames of a video file, decoded lazily with OpenCV (FFmpeg).

    Sequential reads decode the next frame; any other index seeks first (slower). The frame
    count and rate come from the container (``CAP_PROP_FRAME_COUNT``, ``CAP_PROP_FPS``;
    when the container has no rate, the YAML's ``fps`` or 10 is used), timestamps are ``i / fps``
    unless ``timestamps`` names a text file with one time in seconds per frame.

    Args:
        path: the video file.
        intrinsics: intrinsics YAML path or a :class:`CameraIntrinsics`.
        size: output ``(W, H)``, or None for the native size.
        timestamps: a text file with one time in seconds per frame (count checked).
        ground_truth: a pose file with one ``T_world_cam`` per frame (:func:`read_ground_truth`).
    """

    def __init__(self, path: PathLike, intrinsics: PathLike | CameraIntrinsics, size: Size = None,
                 *, timestamps: PathLike | None = None, ground_truth: PathLike | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: video file not found")
        cam = _as_intrinsics(intrinsics)
        cap = self._open()
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        ok, bgr = cap.read()
        if not ok or bgr is None:
            cap.release()
            raise DatasetError(f"{self.path}: cannot decode the first video frame")
        if n <= 0:
            n = 1
            while cap.grab():
                n += 1
            cap.release()
            cap = self._open()
        else:
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        self._cap, self._next, self._n = cap, 0, n
        self.fps = fps if math.isfinite(fps) and fps > 0 else (cam.fps or DEFAULT_FPS)
        self.found = n
        if timestamps is not None and str(timestamps) != "":
            self._times = read_timestamps(timestamps, n, f"{n} frames of {self.path}")
        else:
            self._times = np.arange(n, dtype=np.float64) / self.fps
        self._read_ground_truth(ground_truth, n, f"{n} frames of {self.path}")
        self._setup_camera(f"video/{self.path.stem}", cam, image_wh(bgr), self.path, size)

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise DatasetError(f"{self.path}: cannot open video (corrupt or unsupported format)")
        return cap

    def __len__(self) -> int:
        return self._n

    @property
    def timestamps(self) -> np.ndarray:
        return self._times.copy()

    def _load(self, i: int) -> Frame:
        if self._cap is None:
            self._cap, self._next = self._open(), 0
        if i != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            self._next = -1
            raise DatasetError(f"{self.path}: cannot decode frame {i} of {self._n}")
        self._next = i + 1
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        where = f"{self.path} (frame {i})"
        image, full = self._fit_full(rgb, where)
        return Frame(i, f"{i:06d}", image, float(self._times[i]), self.K, self._pose(i), full_image=full)

    def close(self) -> None:
        """Release the decoder (it is reopened on the next read)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __getstate__(self) -> dict:
        # A decoder cannot be pickled (e.g. into data-loader workers); each copy reopens its own.
        state = self.__dict__.copy()
        state["_cap"] = None
        return state

    def __del__(self) -> None:
        cap = getattr(self, "_cap", None)
        if cap is not None:
            cap.release()
