"""Training data from the config: frame sources per ``train.dataset`` and the snippet datasets
built on them (see :mod:`scslam.training` for the table of data sets)."""

from __future__ import annotations

import re
from collections.abc import Callable
from collections.abc import Sequence as Seq
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from frontend.errors import FrontendError
from scslam.errors import ConfigError, DatasetError

SYNTH_DEPTH_SCALE = 256.0


class DepthPngSource:
    """A sequence with ground-truth depth from a folder of 16-bit PNGs (metres * 256, 0 = none),
    one per frame and named as the frames (scslam.synth's ``depth_2``), resized (nearest) to the
    sequence's output size. ``source[i]`` is the sequence's frame with ``depth`` filled in."""

    def __init__(self, seq: Any, depth_dir: Path):
        self.seq, self.depth_dir = seq, Path(depth_dir)
        self.name = getattr(seq, "name", str(depth_dir))
        if not self.depth_dir.is_dir():
            raise DatasetError(f"{self.depth_dir}: depth folder not found (16-bit PNG metres*256)")

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, i: int):
        frame = self.seq[i]
        path = self.depth_dir / f"{frame.name}.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise DatasetError(f"{path}: expected a 16-bit single-channel depth PNG")
        depth = raw.astype(np.float32) / SYNTH_DEPTH_SCALE
        h, w = frame.image.shape[:2]
        if depth.shape != (h, w):
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        frame.depth = depth
        return frame


def colour_only(seq: Any) -> Any:
    """Switch a reader (KittiRaw, SevenScenes) to colour only and return it: its frames are then
    read without ground-truth depth or poses (no LiDAR projection, no depth PNGs), which is all
    training needs."""
    for flag in ("has_depth", "has_poses"):
        if hasattr(seq, flag):
            setattr(seq, flag, False)
    return seq


class InMemory:
    """All frames of a sequence decoded once, in order (for videos, where random access seeks).

    Memory: ``N * H * W * 3`` bytes at the output size.
    """

    def __init__(self, seq: Any):
        self.name = getattr(seq, "name", "")
        self.frames = [(f.image, f.K) for f in seq]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int):
        return self.frames[i]


def full_frame(native: Any, i: int, image: np.ndarray) -> np.ndarray | None:
    """Frame ``i`` of ``native`` (a sequence at the input's own size, or None) where it is
    larger than ``image``, the frame at the reading size: what the run's reader hands on as
    ``Frame.full_image``."""
    if native is None:
        return None
    full = native[i].image
    return full if full.shape[0] > image.shape[0] or full.shape[1] > image.shape[1] else None


def _limit(seq: Any, max_frames: int) -> Any:
    from scslam.datasets import subsequence

    return subsequence(seq, 0, 1, max_frames) if max_frames and len(seq) > max_frames else seq


_FRAME_RANGE = re.compile(r"^(?P<name>.*\S)\s*\[(?P<start>\s*\d*\s*):(?P<stop>\s*\d*\s*)\]$")


def split_frame_range(entry: str, key: str = "train.train_sequences") -> tuple[str, int, int | None]:
    """``"NAME[start:stop]"`` -> ``(NAME, start, stop)``; a plain ``"NAME"`` -> ``(NAME, 0, None)``.

    Either bound may be left out (``[400:]``, ``[:400]``); ``stop`` is exclusive.

    Raises:
        ConfigError: a malformed or empty range (the message names ``key`` and the entry).
    """
    entry = str(entry)
    if "[" not in entry and "]" not in entry:
        return entry, 0, None
    m = _FRAME_RANGE.match(entry)
    if m is None:
        raise ConfigError(f"{key}: {entry!r}: expected NAME or NAME[start:stop] with whole numbers")
    start = int(m["start"]) if m["start"].strip() else 0
    stop = int(m["stop"]) if m["stop"].strip() else None
    if stop is not None and stop <= start:
        raise ConfigError(f"{key}: {entry!r}: the frame range is empty (stop <= start)")
    return m["name"], start, stop


def _select(seq: Any, start: int, stop: int | None, max_frames: int, key: str, entry: str) -> Any:
    """Frames ``start:stop`` of ``seq`` (then at most ``max_frames``)."""
    from scslam.datasets import subsequence

    if start or stop is not None:
        if start >= len(seq):
            raise ConfigError(f"{key}: {entry!r}: starts at frame {start} but the sequence has {len(seq)} frames")
        n = (min(stop, len(seq)) if stop is not None else len(seq)) - start
        seq = subsequence(seq, start, 1, n)
    return _limit(seq, max_frames)


def _resolve(root: str, entry: str) -> Path:
    p = Path(entry)
    return p if p.is_absolute() or not root else Path(root) / p


def synth_trajectory(cfg: Any, name: str) -> str:
    """The trajectory a synthetic sequence ``name`` follows: ``train.synth_poses/NAME.txt`` when
    ``train.synth_poses`` is set, else ``synth.trajectory``."""
    if cfg.train.synth_poses:
        path = Path(cfg.train.synth_poses) / f"{name}.txt"
        if not path.is_file():
            raise ConfigError(f"train.synth_poses: {path} not found (a KITTI pose file per synthetic sequence)")
        return str(path)
    return cfg.synth.trajectory


def render_synthetic(cfg: Any, names: Seq[str], progress: Callable[[str, int, int], None] | None = None) -> list[Path]:
    """Render the synthetic sequences ``names`` into ``train.root`` unless already there.

    Sequence ``k`` of ``train_sequences + val_sequences`` gets town seed ``synth.seed + k``;
    size, frames and moving objects come from the ``synth`` section.

    Returns:
        The sequence folders.
    """
    from scslam.synth import synthesize_sequence

    if not cfg.train.root:
        raise ConfigError("train.root: a folder for the synthetic sequences is required (train.dataset: synth)")
    root = Path(cfg.train.root)
    order = [split_frame_range(e, "train.train_sequences")[0] for e in cfg.train.train_sequences]
    order += [split_frame_range(e, "train.val_sequences")[0] for e in cfg.train.val_sequences]
    out = []
    for name in dict.fromkeys(split_frame_range(n)[0] for n in names):
        seq_dir = root / "sequences" / name
        if not (seq_dir / "image_2").is_dir() or not (root / "poses" / f"{name}.txt").is_file():
            root.mkdir(parents=True, exist_ok=True)
            cb = (lambda done, total, n=name: progress(n, done, total)) if progress else None
            synthesize_sequence(root, name, synth_trajectory(cfg, name), cfg.synth.frames or None,
                                (cfg.synth.width, cfg.synth.height), cfg.synth.moving_objects,
                                cfg.synth.seed + order.index(name), progress=cb, overwrite=True,
                                aliasing=cfg.synth.aliasing)
        out.append(seq_dir)
    return out


def frame_sources(cfg: Any, split: str) -> list:
    """Frame sources of ``split`` (``"train"`` or ``"val"``) as :mod:`frontend.data` expects.

    Training sources read colour only; validation sources keep ground-truth depth where the
    dataset has it (synthetic, KITTI raw with LiDAR, prepared folders with ``.npy``).
    """
    from scslam.datasets import (
        ImageFolder,
        KittiOdometry,
        KittiRaw,
        SevenScenes,
        VideoFile,
        parse_raw_sequence,
    )

    t = cfg.train
    key = "train.train_sequences" if split == "train" else "train.val_sequences"
    entries = list(t.train_sequences if split == "train" else t.val_sequences)
    ranges = [split_frame_range(e, key) for e in entries]
    names = [r[0] for r in ranges]
    size = (t.width, t.height)
    training = split == "train"
    kind = t.dataset
    if kind == "prepared":
        from frontend.data import prepared_sources

        if not t.root:
            raise ConfigError("train.root: the prepared dataset folder is required (train.dataset: prepared)")
        try:
            scenes = prepared_sources(t.root, split)
        except FrontendError as exc:  # the user's dataset folder
            raise DatasetError(str(exc)) from None
        for s in scenes:
            if len(s):
                h, w = cv2.imread(str(s.files[0])).shape[:2]
                if (w, h) != size:
                    raise DatasetError(
                        f"{s.folder}: images are {w}x{h} but train.width x train.height is {size[0]}x{size[1]} "
                        "(prepare the data at the training size)"
                    )
        return scenes
    if not names:
        if training:
            raise ConfigError(f"train.train_sequences: list at least one sequence for train.dataset {kind}")
        return []
    if kind in ("kitti_odometry", "kitti_raw", "synth") and not t.root:
        raise ConfigError(f"train.root: the dataset root is required for train.dataset {kind}")
    if kind == "synth":
        render_synthetic(cfg, names)
    sources = []
    for entry, (name, start, stop) in zip(entries, ranges):

        def limit(seq: Any, start=start, stop=stop, entry=entry) -> Any:
            return _select(seq, start, stop, t.max_frames, key, entry)

        if kind == "synth":
            seq = limit(KittiOdometry(t.root, name, camera=2, size=size))
            src = seq if training else DepthPngSource(seq, Path(t.root) / "sequences" / name / "depth_2")
        elif kind == "kitti_odometry":
            src = limit(KittiOdometry(t.root, name, camera=cfg.data.camera, size=size))
        elif kind == "kitti_raw":
            date, drive = parse_raw_sequence(name)
            seq = KittiRaw(t.root, date, drive, camera=cfg.data.camera, size=size)
            src = limit(colour_only(seq) if training else seq)
        elif kind == "folder":
            src = limit(ImageFolder(_resolve(t.root, name), cfg.data.intrinsics or None, size=size,
                                    pattern=cfg.data.pattern, mixed_images=cfg.data.mixed_images))
        elif kind == "video":
            src = InMemory(limit(VideoFile(_resolve(t.root, name), cfg.data.intrinsics or None, size=size)))
        elif kind == "7scenes":
            # Validation keeps the sensor depth (depth metrics); training reads colour only.
            seq = SevenScenes(_resolve(t.root, name), size=size)
            src = limit(colour_only(seq) if training else seq)
        else:  # pragma: no cover - the config's choices prevent it
            raise ConfigError(f"train.dataset: unknown kind {kind!r}")
        sources.append(src)
    return sources


def _has_depth(sources: list) -> bool:
    if not sources:
        return False
    from frontend.data import frame_parts

    try:
        return frame_parts(sources[0][0])[2] is not None
    except (IndexError, DatasetError):
        return False


def build_datasets(cfg: Any):
    """``(train_set, val_set or None)`` :class:`frontend.data.SnippetDataset` of the config."""
    from frontend.augment import AugmentConfig
    from frontend.data import SnippetDataset
    from scslam.config import checked_section

    t = checked_section(cfg, "train")
    aug = AugmentConfig(scale_crop=t.scale_crop, max_scale=t.max_scale, flip=t.flip)
    prior = None
    if t.loss.rotation_weight > 0:
        from frontend.epipolar import EpipolarConfig

        prior = EpipolarConfig(chain=False, min_parallax=t.rotation_prior_min_parallax, max_rotation_deg=10.0)
    train_set = SnippetDataset(frame_sources(cfg, "train"), t.sequence_length, t.skip, aug, cfg.runtime.seed,
                               rotation_prior=prior)
    if len(train_set) == 0:
        raise DatasetError(
            f"train.train_sequences: no {t.sequence_length}-frame snippets (skip {t.skip}) in {t.train_sequences}"
        )
    val_sources = frame_sources(cfg, "val")
    val_set = None
    if val_sources:
        val_set = SnippetDataset(val_sources, t.sequence_length, t.skip, None, cfg.runtime.seed,
                                 with_depth=_has_depth(val_sources))
    return train_set, val_set


class FrameRange:
    """The frames ``frames`` (a range of positions) of a frame source, as a source of its own
    (the stretches of an input that adaptation trains on between the judge's held-back blocks)."""

    def __init__(self, source: Any, frames: range):
        self.source, self.frames = source, frames
        self.name = f"{getattr(source, 'name', '')}[{frames.start}:{frames.stop}]"

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int):
        return self.source[self.frames[i]]
