"""Training data: 3-frame snippets (middle frame is the target) over any source of frames.

A *frame source* is anything with ``len(source)`` and ``source[i]`` giving one frame as

- an object with ``image`` (uint8 ``(H, W, 3)`` RGB) and ``K`` (``(3, 3)``) attributes and,
  optionally, ``depth`` (``(H, W)`` metres, 0 = invalid) -- e.g. scslam's dataset frames;
- a tuple ``(image, K)`` or ``(image, K, depth)``;
- a dict with keys ``image``, ``K`` and optionally ``depth``.

A list of such frames is a source; :class:`CallableSource` turns a function ``i -> frame`` into
one, and :class:`PreparedScene` reads one scene of SC-Depth's prepared format::

    ROOT/train.txt, ROOT/val.txt     scene folder names, one per line
    ROOT/SCENE/*.jpg                 frames in name order
    ROOT/SCENE/cam.txt               3x3 intrinsics at the stored size (9 numbers)
    ROOT/SCENE/*.npy                 optional ground-truth depth of the same-named jpg

Reproducible order. :class:`EpochSampler` draws each epoch's samples from a generator seeded
by ``(seed, epoch)`` and gives every draw its own augmentation seed ``(seed, epoch, position)``;
the order and the augmentations of a run are therefore a function of the seed alone, and a
resumed run skips the draws it has already used.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from frontend.augment import AugmentConfig, augment_snippet
from frontend.errors import FrontendError

Key = int | tuple


class CallableSource:
    """A frame source from a function ``fn(i) -> frame`` and a length."""

    def __init__(self, fn: Callable[[int], Any], length: int, name: str = ""):
        if length < 0:
            raise FrontendError(f"CallableSource {name!r}: length must be >= 0, got {length}")
        self.fn, self.length, self.name = fn, int(length), name

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> Any:
        if not 0 <= i < self.length:
            raise IndexError(f"frame {i} out of range for source {self.name!r} of {self.length} frames")
        return self.fn(i)


def frame_parts(frame: Any, where: str = "frame") -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(image, K, depth or None)`` of a frame given as an object, tuple or dict (see module doc)."""
    if isinstance(frame, dict):
        image, K, depth = frame.get("image"), frame.get("K"), frame.get("depth")
    elif isinstance(frame, (tuple, list)):
        if len(frame) not in (2, 3):
            raise FrontendError(f"{where}: expected (image, K) or (image, K, depth), got {len(frame)} items")
        image, K = frame[0], frame[1]
        depth = frame[2] if len(frame) == 3 else None
    else:
        image, K, depth = getattr(frame, "image", None), getattr(frame, "K", None), getattr(frame, "depth", None)
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise FrontendError(f"{where}: image must be uint8 (H, W, 3) RGB, got {got}")
    K = np.asarray(K, dtype=np.float64) if K is not None else None
    if K is None or K.shape != (3, 3):
        raise FrontendError(f"{where}: K must be a (3, 3) matrix, got {None if K is None else K.shape}")
    if depth is not None:
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != image.shape[:2]:
            raise FrontendError(f"{where}: depth {depth.shape} does not match the image {image.shape[:2]}")
    return image, K, depth


class SnippetDataset(Dataset):
    """Snippets of ``sequence_length`` frames ``skip`` apart; the middle frame is the target.

    A source of ``n`` frames gives targets ``h*skip .. n-1-h*skip`` with ``h = (length-1)/2``;
    sources too short for one snippet are left out. With several steps (``skip=[1, 2]``) the
    snippets of every step are pooled: the samples of the first step come first, then those of
    the next, so a wider baseline can be mixed into training.

    Items are dicts of tensors:

    - ``tgt``: ``(3, H, W)`` normalised target image;
    - ``refs``: ``(R, 3, H, W)`` normalised reference images (earlier ones first), ``R = length-1``;
    - ``K``: ``(3, 3)`` float32 intrinsics (after augmentation);
    - ``depth``: ``(1, H, W)`` float32 ground-truth depth of the target (only with ``with_depth``);
    - ``rot_prior`` / ``rot_valid``: ``(R, 3, 3)`` float32 rotation of each ``T_ref_tgt`` from
      the essential matrix of the augmented target and reference, and ``(R,)`` float32 1 where
      there is one (identity and 0 where not); only with ``rotation_prior``;
    - ``teacher`` / ``teacher_valid`` / ``teacher_scales``: ``(R, 4, 4)`` float32 teacher
      ``T_ref_tgt`` of each pair, ``(R,)`` 1 where both frames have a teacher pose, and ``(2,)``
      the source's typical teacher translation and rotation (radians; medians over its pairs);
      only with ``teacher``;
    - ``index``: the sample's index.

    Args:
        sources: frame sources (see module doc); frames of one snippet must share a size.
        sequence_length: odd number of frames per snippet (3 in SC-Depth).
        skip: frame step between neighbours of a snippet, or a list of steps to pool.
        augment: augmentation applied to training draws; None = none (validation).
        seed: base of the augmentation seeds of integer keys (see :meth:`__getitem__`).
        with_depth: also return the target's ground-truth depth (every frame must have one).
        rotation_prior: settings of :func:`frontend.epipolar.pair_rotation` to attach each pair's
            epipolar rotation (None = none). It is computed on the augmented frames with their
            intrinsics, so a flip or crop needs no correction.
        teacher: per source, ``(n, 4, 4)`` teacher camera poses ``T_world_cam`` of its frames
            (NaN where a frame has none), or None for a source without; None = no teacher. A
            zoom and crop leaves relative poses as they are, a flip would mirror them: the
            augmentation must not flip.
    """

    def __init__(
        self,
        sources: Sequence[Any],
        sequence_length: int = 3,
        skip: int | Sequence[int] = 1,
        augment: AugmentConfig | None = None,
        seed: int = 0,
        with_depth: bool = False,
        rotation_prior: Any = None,
        teacher: Sequence[np.ndarray | None] | None = None,
    ):
        if sequence_length < 3 or sequence_length % 2 == 0:
            raise FrontendError(f"sequence_length: expected an odd number >= 3, got {sequence_length}")
        skips = [skip] if isinstance(skip, (int, np.integer)) else list(skip)
        if not skips or any(isinstance(k, bool) or int(k) != k or k < 1 for k in skips):
            raise FrontendError(f"skip: expected an integer >= 1 or a list of them, got {skip!r}")
        if len(set(skips)) != len(skips):
            raise FrontendError(f"skip: each step once, got {skip!r}")
        self.sources = list(sources)
        self.half = (sequence_length - 1) // 2
        self.skips = [int(k) for k in skips]
        self.skip = self.skips[0]
        self.augment = augment
        self.seed = int(seed)
        self.with_depth = with_depth
        self.rotation_prior = rotation_prior
        self.teacher = None if teacher is None else self._check_teacher(teacher, augment)
        # (source, target frame, step) per sample
        self.samples: list[tuple[int, int, int]] = [
            (s, i, k)
            for k in self.skips
            for s, src in enumerate(self.sources)
            for i in range(self.half * k, len(src) - self.half * k)
        ]

    def _check_teacher(self, teacher: Sequence[np.ndarray | None], augment: Any) -> list:
        if augment is not None and getattr(augment, "flip", False):
            raise FrontendError("teacher poses: the augmentation must not flip (a flip mirrors the relative poses)")
        if len(teacher) != len(self.sources):
            raise FrontendError(f"teacher: {len(teacher)} pose arrays for {len(self.sources)} sources")
        out = []
        for s, (poses, src) in enumerate(zip(teacher, self.sources)):
            if poses is None:
                out.append(None)
                continue
            poses = np.asarray(poses, dtype=np.float64)
            if poses.shape != (len(src), 4, 4):
                raise FrontendError(f"teacher of source {s}: expected ({len(src)}, 4, 4) poses, got {poses.shape}")
            out.append((poses, self._teacher_scales(poses)))
        return out

    def _teacher_scales(self, poses: np.ndarray) -> np.ndarray:
        """Median translation and rotation angle (radians) of the teacher's snippet pairs."""
        ts, rs = [], []
        for k in self.skips:
            rel = np.linalg.inv(poses[:-k]) @ poses[k:]
            ok = np.isfinite(rel).all(axis=(1, 2))
            ts.append(np.linalg.norm(rel[ok, :3, 3], axis=1))
            c = (np.trace(rel[ok, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0
            rs.append(np.arccos(np.clip(c, -1.0, 1.0)))
        t, r = np.concatenate(ts), np.concatenate(rs)
        # floors: a still camera must not make every error huge
        return np.array([max(float(np.median(t)) if len(t) else 1.0, 1e-3),
                         max(float(np.median(r)) if len(r) else 1.0, np.radians(0.1))], dtype=np.float32)

    def _teacher_item(self, s: int, i: int, offsets: list[int]) -> dict[str, torch.Tensor]:
        entry = self.teacher[s]
        R = len(offsets)
        rel = np.tile(np.eye(4, dtype=np.float32), (R, 1, 1))
        valid = np.zeros(R, np.float32)
        scales = np.ones(2, np.float32)
        if entry is not None:
            poses, scales = entry
            for j, o in enumerate(offsets):
                T = np.linalg.inv(poses[i + o]) @ poses[i]  # T_ref_tgt
                if np.isfinite(T).all():
                    rel[j], valid[j] = T, 1.0
        return {"teacher": torch.from_numpy(rel), "teacher_valid": torch.from_numpy(valid),
                "teacher_scales": torch.from_numpy(scales.copy())}

    def __len__(self) -> int:
        return len(self.samples)

    def _rng(self, index: int, key: Key) -> np.random.Generator | None:
        if self.augment is None:
            return None
        if isinstance(key, tuple):
            return np.random.default_rng([self.seed, *(int(k) for k in key[1:])])
        return np.random.default_rng([self.seed, index])

    def __getitem__(self, key: Key) -> dict[str, torch.Tensor]:
        """Sample ``key``: an index, or ``(index, *draw)`` from :class:`EpochSampler` whose
        ``draw`` numbers seed the augmentation (an integer key uses ``(seed, index)``)."""
        index = int(key[0]) if isinstance(key, tuple) else int(key)
        s, i, k = self.samples[index]
        src = self.sources[s]
        name = getattr(src, "name", "") or f"source {s}"
        tgt_img, K, depth = frame_parts(src[i], f"{name} frame {i}")
        imgs = [tgt_img]
        offsets = [o for o in range(-self.half * k, self.half * k + 1, k) if o != 0]
        for o in offsets:
            img, _, _ = frame_parts(src[i + o], f"{name} frame {i + o}")
            imgs.append(img)
        x, K_out = augment_snippet(imgs, K, self._rng(index, key), self.augment)
        item = {"tgt": x[0], "refs": x[1:], "K": K_out, "index": torch.tensor(index)}
        if self.rotation_prior is not None:
            item["rot_prior"], item["rot_valid"] = epipolar_priors(x, K_out, self.rotation_prior)
        if self.teacher is not None:
            item.update(self._teacher_item(s, i, offsets))
        if self.with_depth:
            if depth is None:
                raise FrontendError(f"{name} frame {i}: no ground-truth depth, but with_depth is set")
            item["depth"] = torch.from_numpy(np.ascontiguousarray(depth))[None]
        return item


def epipolar_priors(x: torch.Tensor, K: torch.Tensor, config: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotations of ``T_ref_tgt`` for a snippet's normalised frames ``x`` (``(N, 3, H, W)``,
    target first) by :func:`frontend.epipolar.pair_rotation`: ``(N-1, 3, 3)`` float32
    rotations (identity where there is none) and ``(N-1,)`` float32 validity."""
    from frontend.augment import MEAN, STD
    from frontend.epipolar import pair_rotation

    imgs = ((x * STD + MEAN) * 255.0).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()
    Kn = K.double().numpy()
    rots = np.tile(np.eye(3, dtype=np.float32), (len(imgs) - 1, 1, 1))
    valid = np.zeros(len(imgs) - 1, np.float32)
    for j in range(1, len(imgs)):
        R = pair_rotation(imgs[0], imgs[j], Kn, config)
        if R is not None:
            rots[j - 1], valid[j - 1] = R, 1.0
    return torch.from_numpy(rots), torch.from_numpy(valid)


class EpochSampler(Sampler):
    """Draws of one epoch: ``batches * batch_size`` samples per process, reproducible by seed.

    The epoch's order is the concatenation of permutations of all samples drawn from
    ``numpy.random.default_rng([seed, epoch])``, cut to ``batches * batch_size * world_size``
    draws (``batches = 0``: one pass, ``len // (batch_size * world_size)`` batches). Process
    ``rank`` takes every ``world_size``-th draw. Each draw yields ``(index, epoch, position)``;
    :class:`SnippetDataset` seeds its augmentation with ``(seed, epoch, position)``.

    Call :meth:`set_epoch` before iterating an epoch and :meth:`set_start` to skip the first
    ``start`` batches (resuming mid-epoch).
    """

    def __init__(self, num_samples: int, batch_size: int, batches: int = 0, seed: int = 0,
                 rank: int = 0, world_size: int = 1):
        if num_samples < 1:
            raise FrontendError("EpochSampler: the training set holds no snippets")
        if batch_size < 1 or batches < 0 or not 0 <= rank < world_size:
            raise FrontendError(
                f"EpochSampler: bad batch_size={batch_size}, batches={batches}, rank={rank}, world_size={world_size}"
            )
        self.num_samples, self.batch_size, self.seed = num_samples, batch_size, seed
        self.rank, self.world_size = rank, world_size
        self.batches = batches or num_samples // (batch_size * world_size)
        if self.batches < 1:
            raise FrontendError(
                f"EpochSampler: {num_samples} snippets are fewer than one batch of {batch_size} per process"
            )
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def set_start(self, start_batch: int) -> None:
        self.start = int(start_batch)

    def order(self, epoch: int) -> np.ndarray:
        """``(batches * batch_size * world_size,)`` sample indices of ``epoch``, all processes."""
        need = self.batches * self.batch_size * self.world_size
        rng = np.random.default_rng([self.seed, epoch])
        perms = [rng.permutation(self.num_samples) for _ in range(-(-need // self.num_samples))]
        return np.concatenate(perms)[:need]

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        order = self.order(self.epoch)
        positions = np.arange(self.rank, len(order), self.world_size)
        for pos in positions[self.start * self.batch_size :]:
            yield (int(order[pos]), self.epoch, int(pos))

    def __len__(self) -> int:
        return max(0, self.batches - self.start) * self.batch_size


# --------------------------------------------------------------------------------------------
# SC-Depth's prepared format
# --------------------------------------------------------------------------------------------


def _read_cam(path: Path) -> np.ndarray:
    try:
        vals = np.array(path.read_text().split(), dtype=np.float64)
    except ValueError:
        raise FrontendError(f"{path}: intrinsics must be 9 numbers (3x3 matrix)") from None
    except OSError:
        raise FrontendError(f"{path}: intrinsics file not found (cam.txt with a 3x3 matrix)") from None
    if vals.size != 9 or not np.all(np.isfinite(vals)):
        raise FrontendError(f"{path}: intrinsics must be 9 finite numbers (3x3 matrix), got {vals.size}")
    return vals.reshape(3, 3)


class PreparedScene:
    """One scene folder of the prepared format: a frame source of ``(image, K[, depth])``."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FrontendError(f"{self.folder}: scene folder not found")
        self.name = self.folder.name
        self.K = _read_cam(self.folder / "cam.txt")
        self.files = sorted(self.folder.glob("*.jpg"))

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> tuple:
        import cv2

        path = self.files[i]
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FrontendError(f"{path}: cannot decode image")
        image = np.ascontiguousarray(bgr[:, :, ::-1])
        depth_path = path.with_suffix(".npy")
        if depth_path.is_file():
            return image, self.K, np.load(depth_path).astype(np.float32)
        return image, self.K


def read_scene_list(root: str | os.PathLike, split: str = "train") -> list[str]:
    """Scene names listed in ``ROOT/{split}.txt`` (blank lines skipped)."""
    path = Path(root) / f"{split}.txt"
    if not path.is_file():
        raise FrontendError(f"{path}: scene list not found (prepared format needs train.txt and val.txt)")
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def prepared_sources(root: str | os.PathLike, split: str = "train") -> list[PreparedScene]:
    """The scenes of a prepared folder's ``split`` (``"train"`` or ``"val"``) as frame sources."""
    root = Path(root)
    return [PreparedScene(root / name) for name in read_scene_list(root, split)]
