"""The loop detector's per-keyframe features, in memory or spilled to one ``.npz`` file each."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from backend.errors import BackendError
from backend.loop_verification import Features

_SPILLED = ("keypoints", "descriptors", "depth", "points", "grid")


class FeatureStore:
    """The keyframes' lifted :class:`Features`, in memory or one ``.npz`` file each in a folder
    (read back exactly: same arrays, same dtypes). The median depths stay in memory."""

    def __init__(self, spill_dir: str | os.PathLike | None = None) -> None:
        self._dir = None if spill_dir is None else Path(spill_dir)
        if self._dir is not None:
            try:
                self._dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise BackendError(f"loop closure spill folder {self._dir}: cannot create it ({exc})") from exc
        self._items: list[Features | Path] = []
        self._shapes: list[tuple[int, int]] = []
        self.median_depth: list[float] = []

    def __len__(self) -> int:
        return len(self._items)

    def append(self, f: Features) -> None:
        self.median_depth.append(f.median_depth)
        self._shapes.append(f.image_shape)
        if self._dir is None:
            self._items.append(f)
            return
        path = self._dir / f"features_{len(self._items):06d}.npz"
        try:
            np.savez(path, **{k: getattr(f, k) for k in _SPILLED})
        except OSError as exc:
            raise BackendError(f"{path}: cannot write loop-closure features ({exc})") from exc
        self._items.append(path)

    def __getitem__(self, k: int) -> Features:
        item = self._items[k]
        if isinstance(item, Features):
            return item
        try:
            with np.load(item) as z:
                arrays = {name: z[name] for name in _SPILLED}
        except (OSError, ValueError, KeyError) as exc:
            raise BackendError(f"{item}: cannot read loop-closure features back ({exc})") from exc
        return Features(arrays["keypoints"], arrays["descriptors"], arrays["depth"], self._shapes[k],
                         arrays["points"], arrays["grid"], self.median_depth[k])
