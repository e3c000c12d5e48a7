"""Street furniture on the pavements: lamp posts, road signs and utility boxes."""

from __future__ import annotations

import numpy as np

from scslam.synth.town_layout import (
    FRONTAGE,
    KERB_H,
    KERB_W,
    ROAD_HALF,
    Layout,
    Run,
    clear_of_roads,
    frame_at,
    rect_outline,
    spans,
)


def build_street_furniture(L: Layout, run: Run, side: int) -> None:
    for s0, s1, rng in spans(L, run, 31, side):
        _build_furniture_span(L, run, side, rng, s0, s1)


def _build_furniture_span(L: Layout, run: Run, side: int, rng, s0: float, s1: float) -> None:
    s = s0 + rng.uniform(5, 30)
    while s < s1 - 2:
        c, t2, r2 = frame_at(L, run, s)
        o2 = side * r2
        kind = rng.choice(["lamp", "lamp", "sign", "box"])
        if kind == "box":
            xz = c[[0, 2]] + (FRONTAGE - 0.45) * o2
            ok = clear_of_roads(L, rect_outline(xz, t2, 0.45, 0.3), ROAD_HALF + KERB_W + 0.2)
            if ok and L.occ.free(xz, t2, 0.45, 0.3, 0.2):
                y0 = float(c[1]) - KERB_H
                h = rng.uniform(1.0, 1.4)
                axes = np.array([[t2[0], 0, t2[1]], [0, -1, 0], [o2[0], 0, o2[1]]])
                L.mb.box([xz[0], y0 - h / 2, xz[1]], axes, [0.45, h / 2, 0.3], "utility_box",
                         uv_offset=rng.uniform(0, 2, 2))
                L.occ.mark(xz, t2, 0.45, 0.3)
                L.counts["boxes"] += 1
        else:
            xz = c[[0, 2]] + (ROAD_HALF + KERB_W + 0.45) * o2
            if float(L.road_distance(xz[None])[0]) >= ROAD_HALF + KERB_W + 0.3 and L.occ.free(
                    xz, t2, 0.15, 0.15, 0.3):
                y0 = float(c[1]) - KERB_H
                base = np.array([xz[0], y0, xz[1]])
                up = np.array([0, -1.0, 0])
                if kind == "lamp":
                    h = rng.uniform(5.5, 7.5)
                    L.mb.prism(base, up, 0.09, h, 8, "metal")
                    axes = np.array([[o2[0], 0, o2[1]], [0, -1, 0], [t2[0], 0, t2[1]]])
                    L.mb.box(base + up * (h + 0.1) - np.array([o2[0], 0, o2[1]]) * 0.25, axes,
                             [0.45, 0.1, 0.18], {"side": "metal", "top": "metal", "bottom": "car_light"},
                             skip_bottom=False)
                    L.counts["poles"] += 1
                else:
                    h = rng.uniform(2.3, 2.8)
                    L.mb.prism(base, up, 0.045, h + 0.35, 6, "metal")
                    n3 = -side * np.array([t2[0], 0, t2[1]])  # the plate faces the traffic on this side
                    f = -n3
                    ru = np.array([f[2], 0, -f[0]])  # the viewer's right
                    ctr = base + up * (h + 0.1) + n3 * 0.06
                    half = 0.35
                    P = np.array([ctr - ru * half - up * half, ctr + ru * half - up * half,
                                  ctr + ru * half + up * half, ctr - ru * half + up * half])
                    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]])
                    L.mb.quads(P[None], uv[None], "sign")
                    L.mb.quads((P - n3 * 0.02)[None], uv[None], "metal")
                    L.counts["signs"] += 1
                L.occ.mark(xz, t2, 0.15, 0.15)
        s += rng.uniform(18, 40)
