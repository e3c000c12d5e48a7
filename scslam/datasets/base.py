"""Frames and sequences: the one interface every dataset reader offers.

A :class:`Sequence` is a lazily read, random-access list of :class:`Frame` objects. Nothing is
decoded until a frame is asked for, and iterating yields one frame at a time, so a sequence of
any length costs the memory of one frame.

Conventions (as everywhere in scslam):

- ``image``: numpy ``uint8`` ``(H, W, 3)`` RGB; grey sources are replicated to three channels.
- ``K``: ``(3, 3)`` float64 at the *output* size; pixel centres follow OpenCV (top-left pixel
  centre at ``(0, 0)``), scaled with :func:`frontend.geometry.scale_intrinsics`.
- ``pose``: ``(4, 4)`` float64 ``T_world_cam`` (camera to world).
- ``depth``: ``(H, W)`` float32 metres at the output size, 0 where invalid.
- Sizes are ``(W, H)``. ``size=None`` keeps the native resolution; otherwise images are resized
  with ``cv2.resize`` (``INTER_AREA`` when shrinking, ``INTER_LINEAR`` when enlarging) and
  ground-truth depth with nearest-neighbour sampling.
"""

from __future__ import annotations

import abc
import dataclasses
import os
import re
from collections.abc import Callable, Iterator, Sized
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from frontend.geometry import scale_intrinsics
from scslam.datasets.image_files import read_image, read_rgb, truncation_problem  # noqa: F401 - re-exported
from scslam.errors import DatasetError

PathLike = str | os.PathLike
Size = tuple[int, int] | None
SizedFrames = list[Path] | Sized

#: Image file extensions recognised in image folders (lower case, with the dot).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


@dataclass
class Frame:
    """One frame of a sequence.

    Attributes:
        index: position of the frame in the sequence it was read from.
        name: file stem (or ``frame-NNNNNN`` style id) of the frame.
        image: ``(H, W, 3)`` uint8 RGB at the output size.
        timestamp: seconds.
        K: ``(3, 3)`` float64 intrinsics at the output size.
        pose: ``(4, 4)`` float64 ``T_world_cam`` ground truth, or None.
        depth: ``(H, W)`` float32 ground-truth depth in metres (0 = invalid), or None.
        full_image: ``(H0, W0, 3)`` uint8 RGB at the input's own size (after undistortion) when
            ``image`` was resized from it, else None (``image`` is that size). Its intrinsics are
            ``K`` scaled by ``W0 / W`` and ``H0 / H``. Loop closure matches keyframes at this size:
            a 160x128 network frame holds too few ORB features. Readers hand it along with every
            frame; the SLAM system keeps it only for keyframes, and only until their features
            are extracted.
    """

    index: int
    name: str
    image: np.ndarray
    timestamp: float
    K: np.ndarray
    pose: np.ndarray | None = None
    depth: np.ndarray | None = None
    full_image: np.ndarray | None = None


class Sequence(abc.ABC):
    """A lazily read, random-access sequence of :class:`Frame` objects.

    Subclasses implement ``__len__``, ``_load(i)`` (``0 <= i < len``), ``K``, ``image_size`` and
    ``timestamps``; ``gt_poses`` defaults to None. Integer indexing (negative allowed) reads one
    frame from disk; slicing returns a lazy view (see :func:`subsequence`).
    """

    name: str = ""

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def _load(self, i: int) -> Frame:
        """Read frame ``i`` (already range-checked) from disk."""

    @property
    @abc.abstractmethod
    def K(self) -> np.ndarray:
        """``(3, 3)`` float64 intrinsics at the output size."""

    @property
    @abc.abstractmethod
    def image_size(self) -> tuple[int, int]:
        """``(W, H)`` of the output images."""

    @property
    @abc.abstractmethod
    def timestamps(self) -> np.ndarray:
        """``(N,)`` float64 seconds, one per frame."""

    @property
    def gt_poses(self) -> np.ndarray | None:
        """``(N, 4, 4)`` float64 ground-truth ``T_world_cam``, or None when the dataset has none."""
        return None

    def __getitem__(self, i: int | slice) -> Frame | Sequence:
        if isinstance(i, slice):
            return SubSequence(self, range(len(self))[i])
        if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
            raise TypeError(f"sequence indices must be integers or slices, not {type(i).__name__}")
        n = len(self)
        j = int(i) + n if i < 0 else int(i)
        if not 0 <= j < n:
            raise IndexError(f"frame index {int(i)} out of range for {self.name!r} ({n} frames)")
        return self._load(j)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self._load(i)

    def __repr__(self) -> str:
        w, h = self.image_size
        return f"{type(self).__name__}({self.name!r}, {len(self)} frames, {w}x{h})"


class SubSequence(Sequence):
    """A lazy view on some frames of another sequence (see :func:`subsequence`).

    Frames keep the ``index`` and ``name`` they have in the parent sequence, and poses keep the
    parent's world frame.
    """

    def __init__(self, parent: Sequence, indices: range | np.ndarray):
        self.parent = parent
        self.indices = indices
        self.name = parent.name

    def __len__(self) -> int:
        return len(self.indices)

    def _load(self, i: int) -> Frame:
        return self.parent[self.indices[i]]

    @property
    def K(self) -> np.ndarray:
        return self.parent.K

    @property
    def image_size(self) -> tuple[int, int]:
        return self.parent.image_size

    @property
    def timestamps(self) -> np.ndarray:
        return self.parent.timestamps[np.asarray(self.indices, dtype=np.int64)]

    @property
    def gt_poses(self) -> np.ndarray | None:
        poses = self.parent.gt_poses
        return None if poses is None else poses[np.asarray(self.indices, dtype=np.int64)]


def subsequence(seq: Sequence, start: int = 0, stride: int = 1, max_frames: int = 0) -> Sequence:
    """A lazy view with frames ``start, start + stride, ...``, at most ``max_frames`` (0 = all).

    The view reads nothing itself; frames keep their parent ``index``, ``name``, timestamp and
    pose (the world frame is the parent's). ``start=0, stride=1, max_frames=0`` returns ``seq``.

    Raises:
        DatasetError: ``start`` outside the sequence, ``stride < 1`` or ``max_frames < 0``.
    """
    n = len(seq)
    if not isinstance(start, (int, np.integer)) or not 0 <= start < n:
        raise DatasetError(f"data.start: {start} is outside sequence {seq.name!r} of {n} frames")
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise DatasetError(f"data.stride: expected an integer >= 1, got {stride}")
    if not isinstance(max_frames, (int, np.integer)) or max_frames < 0:
        raise DatasetError(f"data.max_frames: expected an integer >= 0 (0 = all), got {max_frames}")
    if start == 0 and stride == 1 and max_frames == 0:
        return seq
    indices = range(int(start), n, int(stride))
    if max_frames:
        indices = indices[: int(max_frames)]
    return SubSequence(seq, indices)


class PlayedBack(SubSequence):
    """A sequence played forwards, then backwards to its first frame (see :func:`played_back`).

    Position ``p < n`` is frame ``p`` of the parent; position ``n + k`` is frame ``n - 2 - k``,
    so the last frame is shown once and the view has ``2n - 1`` frames. Frames keep their
    parent's ``index``, ``name``, pose and depth; the times of the way back mirror the way out
    (``2 t_last - t``) so that they keep increasing.
    """

    def __init__(self, parent: Sequence):
        n = len(parent)
        if n < 2:
            raise DatasetError(f"played_back: {parent.name!r} has {n} frame(s); playing back needs at least 2")
        super().__init__(parent, np.concatenate([np.arange(n), np.arange(n - 2, -1, -1)]).astype(np.int64))
        self.name = f"{parent.name} (played back)"
        t = np.asarray(parent.timestamps, dtype=np.float64)
        self._times = np.concatenate([t, 2.0 * t[-1] - t[-2::-1]])

    def _load(self, i: int) -> Frame:
        return dataclasses.replace(self.parent[int(self.indices[i])], timestamp=float(self._times[i]))

    @property
    def timestamps(self) -> np.ndarray:
        return self._times.copy()


def played_back(seq: Sequence) -> Sequence:
    """A lazy view of ``seq`` played forwards, then backwards (``2 len(seq) - 1`` frames).

    Every place of the way out is revisited on the way back, under the same viewpoints (reversed
    motion): real revisits with known ground truth, for measuring loop closure on real footage.
    Reads nothing itself.

    Raises:
        DatasetError: ``seq`` has fewer than 2 frames.
    """
    return PlayedBack(seq)


# --------------------------------------------------------------------------------------------
# Helpers shared by the readers
# --------------------------------------------------------------------------------------------


def check_size(size: Size) -> Size:
    """Validate an output size: None (native) or ``(W, H)`` positive ints; ``(0, 0)`` = native."""
    if size is None:
        return None
    try:
        w, h = (int(v) for v in size)
        ok = all(float(v) == int(v) for v in size)
    except (TypeError, ValueError):
        raise DatasetError(f"size: expected (width, height) integers, got {size!r}") from None
    if ok and w == 0 and h == 0:
        return None
    if not ok or w <= 0 or h <= 0:
        raise DatasetError(f"size: expected (width, height) > 0, or both 0 for native, got {size!r}")
    return (w, h)


#: ``data.width`` / ``data.height`` 0 beside a given other side: the side chosen from the input's
#: aspect is a multiple of this (what the networks' encoders need) and at least twice it.
SIZE_MULTIPLE = 32


def size_for_aspect(native: tuple[int, int], width: int, height: int) -> tuple[int, int] | None:
    """The size ``(W, H)`` frames of ``native`` size are read at for ``data.width`` x
    ``data.height``: both 0 -> None (native); one 0 -> that side from the input's aspect, the
    nearest multiple of :data:`SIZE_MULTIPLE` (at least twice it), e.g. ``0 x 128``: 640x480 ->
    160x128, 540x360 -> 192x128, KITTI's 1226x370 -> 416x128; both given -> as given."""
    width, height = int(width), int(height)
    if width < 0 or height < 0:
        raise DatasetError(f"data.width/data.height: expected sizes >= 0, got {width}x{height}")
    if width == 0 and height == 0:
        return None
    if width and height:
        return width, height
    W, H = (float(v) for v in native)

    def side(v: float) -> int:
        return int(max(2 * SIZE_MULTIPLE, SIZE_MULTIPLE * round(v / SIZE_MULTIPLE)))

    return (side(height * W / H), height) if width == 0 else (width, side(width * H / W))


def one_side_from_aspect(size: Size) -> bool:
    """Whether ``size`` gives one side and leaves the other (0) to the input's aspect."""
    if size is None or isinstance(size, str):
        return False
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        return False
    return (w == 0) != (h == 0)


def require_dir(path: Path, what: str) -> Path:
    """``path`` if it is a folder, else a DatasetError naming it and what was expected there."""
    if not path.is_dir():
        raise DatasetError(f"{path}: folder not found ({what})")
    return path


def require_file(path: Path, what: str) -> Path:
    """``path`` if it is a file, else a DatasetError naming it and what was expected there."""
    if not path.is_file():
        raise DatasetError(f"{path}: file not found ({what})")
    return path


def natural_key(name: str) -> list:
    """Sort key that orders ``img2`` before ``img10``."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def list_images(folder: Path, what: str, pattern: str = "*") -> list[Path]:
    """Image files (by extension) in ``folder`` in natural order; errors if none."""
    require_dir(folder, what)
    files = [p for p in folder.glob(pattern) if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
    if not files:
        raise DatasetError(f"{folder}: no images found ({what})")
    return sorted(files, key=lambda p: natural_key(p.name))


def image_wh(img: np.ndarray) -> tuple[int, int]:
    """``(W, H)`` of an ``(H, W, ...)`` array."""
    return int(img.shape[1]), int(img.shape[0])


def resize_image(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(H, W, C)`` or ``(H, W)`` to ``size = (W', H')``: INTER_AREA when shrinking, else
    linear; ``img`` itself when it has that size."""
    w, h = image_wh(img)
    if (w, h) == tuple(size):
        return img
    shrink = size[0] * size[1] < w * h
    return cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of an ``(H, W)`` depth map to ``size = (W', H')``.

    Nearest sampling never blends a valid depth with an invalid (0) one.
    """
    if image_wh(depth) == tuple(size):
        return depth
    return cv2.resize(depth, tuple(size), interpolation=cv2.INTER_NEAREST)


class ImageSequence(Sequence):
    """Base for readers of fixed-size images with one intrinsics matrix.

    Subclasses call ``_setup(name, native_size, K_native, size)`` in their constructor and
    ``_fit(image, path)`` (or ``_fit_full``, which also returns the native image) on every decoded image.
    """

    def _setup(self, name: str, native_size: tuple[int, int], K_native: np.ndarray, size: Size):
        self.name = name
        self.native_size = (int(native_size[0]), int(native_size[1]))
        self.K_native = np.asarray(K_native, dtype=np.float64).copy()
        if one_side_from_aspect(size):
            size = size_for_aspect(self.native_size, *size)
        out = check_size(size)
        self._size = self.native_size if out is None else out
        sx = self._size[0] / self.native_size[0]
        sy = self._size[1] / self.native_size[1]
        self._K = scale_intrinsics(self.K_native, sx, sy)

    @property
    def K(self) -> np.ndarray:
        return self._K.copy()

    @property
    def image_size(self) -> tuple[int, int]:
        return self._size

    def _prepare(self, img: np.ndarray) -> np.ndarray:
        """Hook applied at the native size before resizing (e.g. undistortion); identity here."""
        return img

    def _fit(self, img: np.ndarray, path: object) -> np.ndarray:
        """Check ``img`` has the sequence's native size (else a DatasetError naming ``path``),
        apply :meth:`_prepare`, then resize to the output size."""
        return self._fit_full(img, path)[0]

    def _fit_full(self, img: np.ndarray, path: object) -> tuple[np.ndarray, np.ndarray | None]:
        """As :meth:`_fit`, also returning the prepared image at the native size when the output
        size differs (``Frame.full_image``), else None. ``img`` may be ``(H, W)`` grey
        (:func:`read_image`): both come out RGB, the grey resized before it is replicated (the
        same pixels, a third of the resizing) where :meth:`_prepare` is the identity."""
        wh = image_wh(img)
        if wh != self.native_size:
            raise DatasetError(
                f"{path}: image is {wh[0]}x{wh[1]} but the sequence's images are "
                f"{self.native_size[0]}x{self.native_size[1]}"
            )
        if img.ndim == 2:
            rgb = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
            if type(self)._prepare is not ImageSequence._prepare:
                img = rgb
            else:
                small = resize_image(img, self._size)
                return (rgb, None) if small is img else (cv2.cvtColor(small, cv2.COLOR_GRAY2RGB), rgb)
        native = self._prepare(img)
        out = resize_image(native, self._size)
        return out, (None if out is native else native)


class ImageFileSequence(ImageSequence):
    """Base for readers with one image file per frame and a timestamp per frame.

    Subclasses set ``_files`` (image paths, in frame order) and ``_times`` (``(N,)`` float64
    seconds, e.g. from :func:`frame_times`) in their constructor.
    """

    _files: list[Path]
    _times: np.ndarray

    def __len__(self) -> int:
        return len(self._files)

    @property
    def timestamps(self) -> np.ndarray:
        return self._times.copy()

    @property
    def files(self) -> list[Path]:
        """Image paths, in frame order."""
        return list(self._files)


def time_order_problem(previous: float, t: float) -> str | None:
    """The one rule for frame times, whatever gives them (``data.timestamps``, a reader,
    :meth:`scslam.Slam.track`): each frame's time is later than the one before it, as a TUM
    trajectory and matching by time need. None when ``t`` keeps it, else what is wrong, to follow
    the frame's name in a message."""
    if t > previous:
        return None
    return (f"({t}) is {'the same as' if t == previous else 'before'} the time of the frame before it "
            f"({previous}); each frame's time must be later than the one before")


def frame_times(path: Path, parse: Callable[[Path], np.ndarray], files: SizedFrames, fps: float,
                where: str | None = None) -> np.ndarray:
    """Seconds of each image in ``files``: read from ``path`` by ``parse``, or ``i / fps`` when
    ``path`` is not a file. ``files`` may be any sized collection of frames (a video's
    ``range(n)``) when ``where`` names them for the message.

    Raises:
        DatasetError: ``path`` holds another number of timestamps than there are images.
    """
    n = len(files)
    if not path.is_file():
        return np.arange(n, dtype=np.float64) / fps
    times = parse(path)
    if len(times) != n:
        where = where or f"{n} images in {files[0].parent}"
        raise DatasetError(f"{path}: {len(times)} timestamps for {where}")
    return times
