"""``scslam prepare``: SC-Depth's prepared format (scene folders of jpg + ``cam.txt``,
``train.txt`` / ``val.txt``) from KITTI raw or odometry at a chosen size, static frames dropped."""

from __future__ import annotations

import os
from collections.abc import Callable
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from scslam.errors import ConfigError


def frame_motion(a: np.ndarray, b: np.ndarray, method: str = "flow") -> float:
    """How much two uint8 RGB frames differ: mean optical-flow magnitude in pixels (Farneback,
    ``method="flow"``) or mean absolute grey difference in [0, 1] (``"photometric"``)."""
    ga = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    gb = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY)
    if method == "photometric":
        return float(np.abs(ga.astype(np.float32) - gb.astype(np.float32)).mean() / 255.0)
    if method != "flow":
        raise ConfigError(f"static_method: expected flow or photometric, got {method!r}")
    flow = cv2.calcOpticalFlowFarneback(ga, gb, None, 0.5, 3, 15, 3, 5, 1.2, 0)
    return float(np.linalg.norm(flow, axis=2).mean())


@dataclass
class PreparedSceneInfo:
    """One scene written by :func:`prepare_dataset`."""

    name: str
    split: str
    frames_in: int
    frames_kept: int
    written: bool


@dataclass
class PrepareSummary:
    """What :func:`prepare_dataset` wrote: the folder and its scenes (``written`` False for
    scenes left out with fewer than 3 kept frames)."""

    out_dir: Path
    scenes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"out_dir": str(self.out_dir), "scenes": [vars(s) for s in self.scenes]}


def prepare_dataset(
    kind: str,
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    sequences: Seq[str],
    size: tuple[int, int] = (416, 128),
    val_sequences: Seq[str] = (),
    cameras: Seq[int] = (2, 3),
    static_threshold: float = 0.5,
    static_method: str = "flow",
    with_depth: bool = False,
    max_frames: int = 0,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> PrepareSummary:
    """Write SC-Depth's prepared training format from KITTI raw or odometry; ``scslam prepare``.

    Every (sequence, camera) becomes a scene folder ``NAME_CC`` (KITTI raw: the drive's folder
    name, odometry: the sequence id) holding ``NNNNNN.jpg`` frames at ``size``, ``cam.txt`` (the
    scaled 3x3 K), ``poses.txt`` when ground-truth poses exist (12 numbers per kept frame) and,
    with ``with_depth``, ``NNNNNN.npy`` ground-truth depth for frames that have it. Static
    frames are dropped: a frame is kept only when its motion (:func:`frame_motion`) relative to
    the last kept frame is at least ``static_threshold`` (0 keeps every frame). Scenes of fewer
    than 3 kept frames are left out. ``train.txt`` lists the scenes of ``sequences``,
    ``val.txt`` those of ``val_sequences``.

    Args:
        kind: ``"kitti_raw"`` or ``"kitti_odometry"``.
        root: the dataset root (as ``data.root``).
        out_dir: the prepared folder (created; must be empty unless ``overwrite``).
        sequences: training sequences (odometry ids or raw ``DATE/DRIVE``).
        size: ``(W, H)`` of the written frames.
        val_sequences: validation sequences.
        cameras: KITTI cameras to use (0/1 grey are written as RGB).
        static_threshold: minimum motion to keep a frame (pixels of flow, or grey difference).
        static_method: ``"flow"`` or ``"photometric"``.
        with_depth: also write ground-truth depth (KITTI raw LiDAR) as ``.npy``.
        max_frames: read at most this many frames per sequence (0 = all).
        overwrite: write into an existing, non-empty ``out_dir``.
        progress: ``progress(done, total)`` over all frames read.

    Returns:
        :class:`PrepareSummary`.

    Raises:
        ConfigError: unknown kind or method; DatasetError: reader errors; OutputError: the
            folder exists and is not empty.
    """
    from scslam.io import prepare_run_dir, write_text

    jobs = _checked_jobs(kind, static_method, static_threshold, sequences, val_sequences)
    opened = [
        (_open_sequence(kind, root, name, cam, size, with_depth), split)
        for name, split in jobs for cam in cameras
    ]
    out = prepare_run_dir(out_dir, overwrite=overwrite)
    total = sum(min(len(s), max_frames) if max_frames else len(s) for (s, _), _ in opened)
    done = 0
    summary = PrepareSummary(out)
    lists: dict[str, list[str]] = {"train": [], "val": []}
    for (seq, scene), split in opened:
        n = min(len(seq), max_frames) if max_frames else len(seq)
        folder = out / scene
        folder.mkdir(exist_ok=True)
        kept_poses, done = _write_frames(
            seq, n, folder, static_threshold, static_method, with_depth, (done, total, progress)
        )
        kept = len(kept_poses)
        written = _finish_scene(folder, seq, kept_poses)
        if written:
            lists[split].append(scene)
        summary.scenes.append(PreparedSceneInfo(scene, split, n, kept, written))
    write_text(out / "train.txt", "".join(f"{s}\n" for s in lists["train"]))
    write_text(out / "val.txt", "".join(f"{s}\n" for s in lists["val"]))
    return summary


def _checked_jobs(
    kind: str, static_method: str, static_threshold: float, sequences: Seq[str],
    val_sequences: Seq[str],
) -> list[tuple[str, str]]:
    """The ``(sequence, split)`` pairs to prepare, training first, once the options are checked.

    Raises:
        ConfigError: unknown kind or static method, a negative threshold, or no sequence.
    """
    if kind not in ("kitti_raw", "kitti_odometry"):
        raise ConfigError(f"prepare: kind must be kitti_raw or kitti_odometry, got {kind!r}")
    if static_method not in ("flow", "photometric"):
        raise ConfigError(f"prepare: static_method must be flow or photometric, got {static_method!r}")
    if static_threshold < 0:
        raise ConfigError(f"prepare: static_threshold must be >= 0, got {static_threshold}")
    jobs = [(s, "train") for s in sequences] + [(s, "val") for s in val_sequences]
    if not jobs:
        raise ConfigError("prepare: give at least one sequence")
    return jobs


def _open_sequence(
    kind: str, root: str | os.PathLike, name: str, cam: int, size: tuple[int, int],
    with_depth: bool,
):
    """``(sequence reader, scene folder name NAME_CC)`` of one sequence and camera (KITTI raw
    readers skip depth unless ``with_depth``)."""
    from scslam.datasets import KittiOdometry, KittiRaw, parse_raw_sequence

    if kind == "kitti_odometry":
        seq = KittiOdometry(root, name, camera=cam, size=size)
        return seq, f"{seq.name.split('/')[1]}_{cam:02d}"
    date, drive = parse_raw_sequence(name)
    seq = KittiRaw(root, date, drive, camera=cam, size=size)
    if not with_depth:
        seq.has_depth = False
    return seq, f"{seq.drive_dir.name}_{cam:02d}"


def _write_frames(
    seq, n: int, folder: Path, static_threshold: float, static_method: str, with_depth: bool,
    progress_state: tuple[int, int, Callable[[int, int], None] | None],
) -> tuple[list, int]:
    """Write the moving frames among the first ``n`` of ``seq`` into ``folder`` as
    ``NNNNNN.jpg`` (and ``.npy`` depth with ``with_depth``), reporting each frame read.

    ``progress_state`` is ``(done, total, progress)`` over the whole dataset. Returns
    ``(kept, done)``: one entry per kept frame (its 12 pose numbers, or None without
    ground-truth poses) and the updated count of frames read.
    """
    from scslam.io import write_with

    done, total, progress = progress_state
    poses_all = seq.gt_poses
    kept, last = [], None
    for i in range(n):
        frame = seq[i]
        done += 1
        if progress is not None:
            progress(done, total)
        if last is not None and static_threshold > 0 and frame_motion(last, frame.image, static_method) < static_threshold:
            continue
        last = frame.image
        stem = f"{len(kept):06d}"
        bgr = np.ascontiguousarray(frame.image[:, :, ::-1])
        write_with(folder / f"{stem}.jpg", lambda p, im=bgr: cv2.imwrite(str(p), im, [cv2.IMWRITE_JPEG_QUALITY, 95]))
        if with_depth and frame.depth is not None:
            write_with(folder / f"{stem}.npy", lambda p, d=frame.depth: np.save(p, d.astype(np.float32)))
        kept.append(poses_all[i][:3].reshape(-1) if poses_all is not None else None)
    return kept, done


def _finish_scene(folder: Path, seq, kept_poses: list) -> bool:
    """Write ``cam.txt`` (and ``poses.txt`` when the kept frames have poses) for a scene of at
    least 3 kept frames and return True; otherwise delete the scene's folder and return False."""
    from scslam.io import write_text

    if len(kept_poses) < 3:
        for p in folder.iterdir():
            p.unlink()
        folder.rmdir()
        return False
    write_text(folder / "cam.txt", "".join(" ".join(f"{v:.9e}" for v in row) + "\n" for row in seq.K))
    poses = [p for p in kept_poses if p is not None]
    if poses:
        write_text(folder / "poses.txt", "".join(" ".join(f"{v:.9e}" for v in p) + "\n" for p in poses))
    return True
