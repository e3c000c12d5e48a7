"""Keyframes: their record, and the store of their images and depth maps until the map is built.

The store keeps each keyframe's image and depth in memory, or, given a spill folder, in one
``.npz`` file per keyframe there (written atomically, read back when the map is fused), so that
memory stays flat however long the run::

    store = KeyframeStore()                        # in memory
    store = KeyframeStore(spill_dir=run / "keyframes")   # on disk
    store.put(kf_id, image, depth)
    image, depth = store.load(kf_id)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scslam.errors import OutputError
from scslam.io import write_with

#: Subfolder of the keyframe spill where the loop detector keeps its per-keyframe features.
LOOP_FEATURE_DIR = "loop_features"


@dataclass
class KeyframeRecord:
    """One keyframe.

    Attributes:
        id: keyframe id (0, 1, ... in tracking order).
        frame: its frame's position among the frames tracked.
        T_world_tracked: ``(4, 4)`` float64 the tracker's ``T_world_cam`` the graph is built on
            (``keyframes.json``'s ``T_world_cam_tracked``): PoseNet's chain, refined where
            ``tracker.refine``'s refinement was taken. PoseNet's own pose of the frame is in
            :attr:`~scslam.slam.system.Solution.f2f`.
        depth_median: median valid depth (network units), NaN when none is valid.
        fallback: what the tracker fell back on for this frame (``TrackResult.fallback``).
        path: its spill file in a :class:`KeyframeStore` on disk, None in memory.
    """

    id: int
    frame: int
    T_world_tracked: np.ndarray
    depth_median: float
    fallback: tuple[str, ...] = ()
    path: Path | None = None


class KeyframeStore:
    """Keyframe images ``(H, W, 3)`` uint8 and depth maps ``(h, w)`` float32 by keyframe id.

    Args:
        spill_dir: an existing folder: each keyframe goes to ``kf_<id>.npz`` there and nothing of
            it stays in memory. None (the default): kept in memory.
    """

    def __init__(self, spill_dir: str | os.PathLike | None = None):
        self.spill_dir = None if spill_dir is None else Path(spill_dir)
        if self.spill_dir is not None and not self.spill_dir.is_dir():
            raise OutputError(f"{self.spill_dir}: keyframe spill folder does not exist")
        self._memory: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._paths: dict[int, Path] = {}

    @property
    def loop_feature_dir(self) -> Path | None:
        """Where the loop detector may spill its features beside the keyframes (None in memory)."""
        return None if self.spill_dir is None else self.spill_dir / LOOP_FEATURE_DIR

    def put(self, kf_id: int, image: np.ndarray, depth: np.ndarray) -> Path | None:
        """Keep keyframe ``kf_id``'s ``image`` and ``depth``; returns its spill file (None in memory)."""
        if self.spill_dir is None:
            self._memory[kf_id] = (image, depth)
            return None
        path = self.spill_dir / f"kf_{kf_id:06d}.npz"
        write_with(path, lambda tmp: np.savez(tmp, image=image, depth=depth))
        self._paths[kf_id] = path
        return path

    def load(self, kf_id: int) -> tuple[np.ndarray, np.ndarray]:
        """``(image (H, W, 3) uint8, depth (h, w) float32)`` of keyframe ``kf_id``."""
        if kf_id in self._memory:
            return self._memory[kf_id]
        path = self._paths.get(kf_id)
        if path is None:
            raise KeyError(f"keyframe {kf_id} is not in the store")
        with np.load(path) as data:
            return data["image"], data["depth"]

    def __contains__(self, kf_id: object) -> bool:
        return kf_id in self._memory or kf_id in self._paths

    def __len__(self) -> int:
        return len(self._memory) + len(self._paths)
