"""Roads of the town: asphalt, markings, kerbs and pavements along each run, and the terrain."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter

from scslam.synth.town_layout import (
    KERB_H,
    KERB_W,
    LANE_LINE,
    PAVE_W,
    ROAD_HALF,
    SKIRT,
    STEP,
    TERRAIN_DROP,
    TERRAIN_REACH,
    Layout,
    Run,
)


def _strip_points(L: Layout, run: Run, lateral: float, dy: float) -> np.ndarray:
    i = run.idx
    p = L.c[i] + lateral * L.right[i]
    p[:, 1] += dy + 0.003 * (run.number % 8)
    return p


def _pairs(run: Run) -> tuple[np.ndarray, np.ndarray]:
    n = len(run.idx)
    a = np.arange(n - 1)
    if run.closed:
        a = np.arange(n)
    return a, (a + 1) % n


def _ribbon(L: Layout, run: Run, lat0, lat1, dy0, dy1, material, uv_mode, keep=None, tint=(1, 1, 1)):
    """Quads between two offset polylines of a run. ``keep``: (n_quads,) bool."""
    p0 = _strip_points(L, run, lat0, dy0)
    p1 = _strip_points(L, run, lat1, dy1)
    a, b = _pairs(run)
    P = np.stack([p0[a], p0[b], p1[b], p1[a]], axis=1)
    s = L.s[run.idx]
    sa, sb = s[a], s[b]
    if run.closed:
        sb = np.where(b == 0, L.route.length, sb)
    if uv_mode == "world":
        UV = P[:, :, [0, 2]]
    elif uv_mode == "along":  # (arc length, lateral)
        UV = np.stack([np.stack([sa, np.full_like(sa, lat0)], -1), np.stack([sb, np.full_like(sa, lat0)], -1),
                       np.stack([sb, np.full_like(sa, lat1)], -1), np.stack([sa, np.full_like(sa, lat1)], -1)], 1)
    else:  # "face": (arc length, height above the road)
        UV = np.stack([np.stack([sa, np.full_like(sa, -dy0)], -1), np.stack([sb, np.full_like(sa, -dy0)], -1),
                       np.stack([sb, np.full_like(sa, -dy1)], -1), np.stack([sa, np.full_like(sa, -dy1)], -1)], 1)
    if keep is not None:
        P, UV = P[keep], UV[keep]
    L.mb.quads(P, UV, material, tint)
    return P


def _off_other_roads(L: Layout, run: Run, lat: float) -> np.ndarray:
    """Per quad: True where both ends of the quad at ``lat`` keep clear of every road at a
    similar height (kerbs and pavements stop where another road crosses)."""
    p = _strip_points(L, run, lat, 0.0)
    ok = np.ones(len(p), bool)
    for k, near in enumerate(L.centre_tree.query_ball_point(p[:, [0, 2]], r=ROAD_HALF - 0.15)):
        if near and np.any(np.abs(L.c[near, 1] - p[k, 1]) < 1.5):
            ok[k] = False
    a, b = _pairs(run)
    return ok[a] & ok[b]


def build_roads(L: Layout, runs: list[Run], pavement: str) -> None:
    for run in runs:
        rng = L.rng(11, run.number)
        _ribbon(L, run, -ROAD_HALF, ROAD_HALF, 0.0, 0.0, "asphalt", "world")
        # markings, 1 cm above the asphalt: dashed centre line, solid lines at the parking strips
        s = L.s[run.idx]
        a, b = _pairs(run)
        phase = rng.uniform(0, 9)
        dash = ((s[a] + phase) % 9.0 < 3.0) & ((s[b] + phase) % 9.0 < 3.0 + STEP)
        _ribbon(L, run, -0.075, 0.075, -0.01, -0.01, "paint", "along", keep=dash)
        for side in (-1, 1):
            lat = side * LANE_LINE
            _ribbon(L, run, lat - 0.06, lat + 0.06, -0.01, -0.01, "paint", "along")
        for side in (-1, 1):
            edge = side * ROAD_HALF
            keep = _off_other_roads(L, run, edge + side * (KERB_W + PAVE_W)) & _off_other_roads(L, run, edge)
            _ribbon(L, run, edge, edge, 0.0, -KERB_H, "kerb", "face", keep=keep)
            _ribbon(L, run, edge, edge + side * KERB_W, -KERB_H, -KERB_H, "kerb", "along", keep=keep)
            outer = edge + side * (KERB_W + PAVE_W)
            _ribbon(L, run, edge + side * KERB_W, outer, -KERB_H, -KERB_H, pavement, "along", keep=keep)
            _ribbon(L, run, outer, outer, -KERB_H, SKIRT, "kerb", "face", keep=keep)


def build_terrain(L: Layout, spacing: float = 2.5) -> None:
    """A height field under everything: ``TERRAIN_DROP`` below the lowest road within
    ``TERRAIN_REACH`` (so no road is ever buried), else at the nearest road's height."""
    xs = np.arange(L.lo[0], L.hi[0] + spacing, spacing)
    zs = np.arange(L.lo[1], L.hi[1] + spacing, spacing)
    lowest = np.full((len(xs), len(zs)), -np.inf)  # y grows downwards: the lowest road has max y
    ix = np.clip(np.round((L.c[:, 0] - L.lo[0]) / spacing).astype(int), 0, len(xs) - 1)
    iz = np.clip(np.round((L.c[:, 2] - L.lo[1]) / spacing).astype(int), 0, len(zs) - 1)
    np.maximum.at(lowest, (ix, iz), L.c[:, 1])
    r = int(np.ceil(TERRAIN_REACH / spacing))
    dx, dz = np.mgrid[-r:r + 1, -r:r + 1]
    lowest = maximum_filter(lowest, footprint=(dx**2 + dz**2) <= r * r, mode="constant", cval=-np.inf)
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    pts = np.stack([gx.ravel(), gz.ravel()], -1)
    y = lowest.ravel()
    far = ~np.isfinite(y)
    y[far] = L.ground_y(pts[far])
    y = y + TERRAIN_DROP
    V = np.stack([pts[:, 0], y, pts[:, 1]], -1).reshape(len(xs), len(zs), 3)
    P = np.stack([V[:-1, :-1], V[1:, :-1], V[1:, 1:], V[:-1, 1:]], axis=2).reshape(-1, 4, 3)
    L.mb.quads(P, P[:, :, [0, 2]], "grass")
