"""Small synthetic camera paths and frames shared by the tests of the SLAM system and its report.

Importable as ``helpers.motion`` (``pythonpath = ["tests"]`` in pyproject.toml).
"""

from __future__ import annotations

import math

import numpy as np

from scslam.datasets import Frame
from scslam.slam.frontends import GroundTruthFrontEnd

#: Size and intrinsics of :func:`frames`.
W, H = 32, 24
K = np.array([[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]])


def rot_y(deg: float) -> np.ndarray:
    """``(4, 4)`` rotation by ``deg`` degrees about the camera's y axis."""
    a = math.radians(deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    return T


def path(n: int, step: float = 1.0, turn_deg: float = 3.0, sideways: float = 0.1) -> np.ndarray:
    """``(n, 4, 4)`` ``T_world_cam`` of a camera moving ``step`` forward (and ``sideways``) per
    frame while turning ``turn_deg`` about y."""
    poses = [np.eye(4)]
    for _ in range(n - 1):
        T = rot_y(turn_deg)
        T[:3, 3] = [sideways, 0.0, step]
        poses.append(poses[-1] @ T)
    return np.array(poses)


def frames(n: int, seed: int = 0) -> list[Frame]:
    """``n`` frames of seeded noise (``H x W``, intrinsics ``K``, 10 fps) with depth in 5-20."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        depth = rng.uniform(5.0, 20.0, (H, W)).astype(np.float32)
        out.append(Frame(i, f"{i:06d}", rng.integers(0, 256, (H, W, 3), dtype=np.uint8), i / 10, K, None, depth))
    return out


class WallFrontEnd(GroundTruthFrontEnd):
    """The ground-truth front end for plain images: a wall 6 m ahead as every frame's depth, at the
    front end's ``image_size`` (``Slam.track`` hands the front end frames without depth)."""

    def _depth(self, index: int) -> np.ndarray:
        w, h = self.image_size
        return np.full((h, w), 6.0, np.float32) * np.float32(self.scales[index])


def random_images(n: int, size: tuple[int, int], seed: int = 0) -> list[np.ndarray]:
    """``n`` uint8 RGB images of ``size`` (W, H), uniform noise from ``seed``."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]
