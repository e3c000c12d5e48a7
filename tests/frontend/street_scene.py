"""A ray-cast street for tests that need real parallax: road, house fronts, a far wall."""

from __future__ import annotations

import cv2
import numpy as np


def _noise(a: np.ndarray, b: np.ndarray, seed: int, cell: float) -> np.ndarray:
    """Value noise on a plane's coordinates ``a, b`` (metres): bilinear over a random grid."""
    grid = np.random.default_rng(seed).random((257, 257))
    x, y = a / cell, b / cell
    i, j = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - i, y - j
    i, j = i % 256, j % 256
    return ((1 - fx) * (1 - fy) * grid[j, i] + fx * (1 - fy) * grid[j, i + 1]
            + (1 - fx) * fy * grid[j + 1, i] + fx * fy * grid[j + 1, i + 1])


def render_street(T_world_cam: np.ndarray, K: np.ndarray, W: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """Image and depth of a street (road 1.5 m below the camera, house fronts 6 m either side,
    a wall 60 m ahead), each surface with its own texture; rendered at twice the size and
    averaged down so that the corners are not aliased."""
    s = 2
    Ks = K.copy()
    Ks[:2] *= s
    Ks[0, 2], Ks[1, 2] = (K[0, 2] + 0.5) * s - 0.5, (K[1, 2] + 0.5) * s - 0.5
    v, u = np.mgrid[0:H * s, 0:W * s].astype(np.float64)
    rays = np.stack([(u - Ks[0, 2]) / Ks[0, 0], (v - Ks[1, 2]) / Ks[1, 1], np.ones_like(u)], axis=-1)
    d = rays @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    best = np.full(u.shape, np.inf)
    tex = np.zeros(u.shape)
    # (axis, plane coordinate, texture axes, seed)
    for axis, c, (ta, tb), seed in ((1, 1.5, (0, 2), 1), (0, -6.0, (2, 1), 2), (0, 6.0, (2, 1), 3), (2, 60.0, (0, 1), 4)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (c - o[axis]) / d[..., axis]
        hit = np.isfinite(t) & (t > 0.1) & (t < best)
        P = o + t[..., None] * d
        val = 0.6 * _noise(P[..., ta], P[..., tb], seed, 0.15) + 0.4 * _noise(P[..., ta], P[..., tb], seed + 10, 0.6)
        best = np.where(hit, t, best)
        tex = np.where(hit, val, tex)
    img = cv2.resize((30 + 200 * tex).astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(best.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)  # ray z is 1: t is depth
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2), depth
