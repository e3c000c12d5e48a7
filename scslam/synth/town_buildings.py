"""The roadside of the town: buildings with facades and roofs, front yards and trees."""

from __future__ import annotations

import numpy as np

from scslam.synth.textures import FACADES
from scslam.synth.town_layout import (
    FRONTAGE,
    KERB_H,
    ROAD_HALF,
    Layout,
    Run,
    clear_of_roads,
    frame_at,
    rect_outline,
    spans,
)


def _pastel(rng) -> np.ndarray:
    base = np.array(rng.choice([[1.0, 0.95, 0.85], [0.95, 0.9, 0.8], [1.0, 0.88, 0.78], [0.88, 0.92, 0.95],
                                [0.92, 0.95, 0.86], [1.0, 0.97, 0.93], [0.9, 0.85, 0.85]]))
    return np.clip(base * rng.uniform(0.85, 1.05) + rng.normal(0, 0.03, 3), 0.4, 1.1)


def _add_building(L: Layout, rng, centre2, t2, o2, width, depth, y_base, storeys, style, roof, tint):
    """Walls with a facade texture facing the road, a flat or gabled roof."""
    mb = L.mb
    height = 3.5 + 3.0 * storeys + 0.5
    up = np.array([0.0, -1.0, 0.0])
    t3 = np.array([t2[0], 0.0, t2[1]])
    o3 = np.array([o2[0], 0.0, o2[1]])
    c3 = np.array([centre2[0], y_base, centre2[1]])
    bottom = 1.5  # walls reach below the base so that slopes never show a gap
    # corners of the footprint, anticlockwise seen from above, starting front-left
    fl = c3 - t3 * width / 2 - o3 * depth / 2
    fr = c3 + t3 * width / 2 - o3 * depth / 2
    br = c3 + t3 * width / 2 + o3 * depth / 2
    bl = c3 - t3 * width / 2 + o3 * depth / 2
    walls = [(fl, fr, width), (fr, br, depth), (br, bl, width), (bl, fl, depth)]
    for a, b, length in walls:
        n_bays = max(int(length // 3), 1)
        margin = (length - 3 * n_bays) / 2
        u0 = -margin + 3.0 * int(rng.integers(0, 4))
        P = np.array([a + bottom * -up, b + bottom * -up, b + height * up, a + height * up])
        v_lo, v_hi = 15.0 + bottom, 15.0 - height
        UV = np.array([[u0, v_lo], [u0 + length, v_lo], [u0 + length, v_hi], [u0, v_hi]])
        mb.quads(P[None], UV[None], style, tint)
    top = [p + height * up for p in (fl, fr, br, bl)]
    if roof == "flat":
        mb.quads(np.array(top)[None], np.array(top)[None][:, :, [0, 2]], "roof_flat")
    else:
        ridge_h = 0.35 * depth
        eave = 0.35
        ft = [top[0] - o3 * eave - t3 * eave, top[1] - o3 * eave + t3 * eave]
        bt = [top[2] + o3 * eave + t3 * eave, top[3] + o3 * eave - t3 * eave]
        drop = up * (-eave * 0.7)
        ridge = [(top[0] + top[3]) / 2 + up * ridge_h - t3 * eave, (top[1] + top[2]) / 2 + up * ridge_h + t3 * eave]
        slope_len = np.hypot(depth / 2 + eave, ridge_h)
        w = width + 2 * eave
        uv = np.array([[0, slope_len], [w, slope_len], [w, 0], [0, 0]])
        mb.quads(np.array([ft[0] + drop, ft[1] + drop, ridge[1], ridge[0]])[None], uv[None], "roof_tiles")
        mb.quads(np.array([bt[0] + drop, bt[1] + drop, ridge[0], ridge[1]])[None], uv[None], "roof_tiles")
        for corner_a, corner_b, r in ((top[0], top[3], ridge[0] + t3 * eave), (top[1], top[2], ridge[1] - t3 * eave)):
            tri = np.array([corner_a, corner_b, r])
            uvt = np.array([[0, ridge_h], [depth, ridge_h], [depth / 2, 0]])
            mb.triangles(tri[None], uvt[None], "wall_plain", tint)
        # fill the eaves' underside so that the roof reads as solid
    L.counts["buildings"] += 1


def build_frontage(L: Layout, run: Run, side: int, pavement: str) -> None:
    min_clear = FRONTAGE + 0.2
    blocks = L.block_length > 0
    for s0, s1, rng in spans(L, run, 21, side):
        _build_frontage_span(L, run, side, rng, s0, s1, min_clear, blocks)


def _build_frontage_span(L: Layout, run: Run, side: int, rng, s0: float, s1: float, min_clear: float,
                         blocks: bool) -> None:
    """Buildings and tree gaps from ``s0`` to ``s1``; in a block (``blocks``) nothing reaches
    past ``s1``."""
    s = s0 + rng.uniform(0, 8)
    while s < s1 - 4:
        r = rng.random()
        if r < 0.78:  # a building
            n_bays = int(rng.integers(2, 7))
            width = 3.0 * n_bays + rng.uniform(0.6, 1.6)
            depth = rng.uniform(8, 14)
            setback = rng.choice([rng.uniform(0.2, 1.0), rng.uniform(1.5, 6.0)])
            storeys = int(rng.choice([0, 1, 1, 2, 2, 3]))
            style = str(rng.choice(FACADES))
            roof = "gable" if (storeys <= 1 and rng.random() < 0.7) or rng.random() < 0.25 else "flat"
            tint = _pastel(rng) if style in ("facade_plaster", "facade_shutters", "facade_shop", "facade_timber") \
                else np.clip(rng.normal(1.0, 0.05, 3), 0.8, 1.1)
            placed = False
            for shrink in (0, 1, 2):
                w = width - 3.0 * shrink
                if w < 5 or (blocks and s + w > s1):
                    break
                c, t2, r2 = frame_at(L, run, s + w / 2)
                o2 = side * r2
                centre2 = c[[0, 2]] + (FRONTAGE + setback + depth / 2) * o2
                outline = rect_outline(centre2, t2, w / 2, depth / 2)
                if clear_of_roads(L, outline, min_clear) and L.occ.free(centre2, t2, w / 2, depth / 2, 0.4):
                    y_base = float(c[1]) - KERB_H
                    _add_building(L, rng, centre2, t2, o2, w, depth, y_base, storeys, style, roof, tint)
                    L.occ.mark(centre2, t2, w / 2, depth / 2)
                    _front_yard(L, rng, c, t2, o2, w, setback, y_base)
                    placed = True
                    s += w
                    break
            if not placed:
                s += 3.0
            s += rng.choice([rng.uniform(0.0, 1.5), rng.uniform(2.0, 7.0)])
        else:  # a gap with trees
            gap = rng.uniform(8, 20)
            if blocks and s + gap > s1:
                break
            c, t2, r2 = frame_at(L, run, s + gap / 2)
            for _ in range(int(rng.integers(1, 4))):
                _tree(L, rng, c[[0, 2]] + t2 * rng.uniform(-gap / 2, gap / 2)
                      + side * r2 * (FRONTAGE + rng.uniform(2.5, 10.0)), float(c[1]))
            s += gap


def _front_yard(L: Layout, rng, c, t2, o2, width, setback, y_base):
    if setback > 1.4 and rng.random() < 0.75:  # hedge, wall or fence along the pavement
        kind = rng.choice(["hedge", "stone_wall", "fence"])
        thick = {"hedge": rng.uniform(0.5, 0.9), "stone_wall": 0.3, "fence": 0.06}[kind]
        height = {"hedge": rng.uniform(0.8, 1.6), "stone_wall": rng.uniform(0.5, 1.1), "fence": rng.uniform(0.9, 1.3)}[kind]
        centre2 = c[[0, 2]] + (FRONTAGE + 0.3 + thick / 2) * o2
        half_a = width / 2
        if clear_of_roads(L, rect_outline(centre2, t2, half_a, thick / 2), FRONTAGE + 0.1) and \
                L.occ.free(centre2, t2, half_a, thick / 2, 0.1):
            y0 = float(c[1]) - KERB_H + 1.0  # reaches 1 m below the pavement
            axes = np.array([[t2[0], 0, t2[1]], [0, -1, 0], [o2[0], 0, o2[1]]])
            ctr = np.array([centre2[0], y0 - (height + 1.0) / 2, centre2[1]])
            L.mb.box(ctr, axes, [half_a, (height + 1.0) / 2, thick / 2], str(kind),
                     uv_offset=rng.uniform(0, 50, 2))
            L.occ.mark(centre2, t2, half_a, thick / 2)
            L.counts["hedges_walls_fences"] += 1
    if setback > 3.5 and rng.random() < 0.6:
        _tree(L, rng, c[[0, 2]] + (FRONTAGE + setback * 0.5) * o2 + t2 * rng.uniform(-width / 3, width / 3),
              float(c[1]), max_crown=setback * 0.5)


def _tree(L: Layout, rng, xz, y_road, max_crown=3.2):
    crown = rng.uniform(1.4, min(3.4, max(max_crown, 1.5)))
    trunk_r = rng.uniform(0.12, 0.25)
    d = float(L.road_distance(xz[None])[0])
    if d - 1.2 * crown < ROAD_HALF + 0.3 or d < FRONTAGE + 0.3:  # bumps reach 1.18 x the radius
        return
    if not L.occ.free(xz, np.array([1.0, 0.0]), trunk_r, trunk_r, 0.3):
        return
    y0 = y_road - KERB_H + 1.5  # the trunk starts below the pavement level
    trunk_h = rng.uniform(2.0, 3.2) + 1.5
    L.mb.prism(np.array([xz[0], y0, xz[1]]), np.array([0, -1.0, 0]), trunk_r, trunk_h + crown * 0.5, 7, "bark",
               cap=False)
    cy = y0 - trunk_h - crown * 0.75
    tint = np.clip(rng.normal([1.0, 1.0, 1.0], [0.1, 0.08, 0.1]), 0.7, 1.2)
    L.mb.blob(np.array([xz[0], cy, xz[1]]), [crown, crown * rng.uniform(0.8, 1.1), crown], "foliage", rng, tint)
    L.occ.mark(xz, np.array([1.0, 0.0]), trunk_r, trunk_r, 0.2)
    L.counts["trees"] += 1

