"""Cars of the town: the low-poly car model and the cars parked along the kerbs."""

from __future__ import annotations

import numpy as np

from scslam.synth.mesh import Mesh, MeshBuilder
from scslam.synth.town_layout import LANE_LINE, ROAD_HALF, Layout, Run, frame_at, rect_outline, spans
from scslam.synth.trajectories import pose_from_forward

CAR_COLOURS = [(0.95, 0.95, 0.95), (0.7, 0.72, 0.75), (0.15, 0.15, 0.17), (0.7, 0.1, 0.1),
               (0.12, 0.25, 0.6), (0.2, 0.4, 0.25), (0.85, 0.7, 0.2), (0.45, 0.3, 0.2),
               (0.5, 0.55, 0.6), (0.9, 0.45, 0.1)]


def car_model(rng: np.random.Generator) -> tuple[Mesh, np.ndarray, np.ndarray]:
    """A low-poly car in its local frame (x right, y down, z forward, origin on the ground).

    Returns ``(mesh, centre (3,), half extents (3,))`` of its bounding box.
    """
    mb = MeshBuilder()
    L = rng.uniform(3.9, 4.8)
    W = rng.uniform(1.7, 1.85)
    paint = np.maximum(np.array(CAR_COLOURS[int(rng.integers(0, len(CAR_COLOURS)))]), 0.3) * rng.uniform(0.9, 1.1)
    axes = np.array([[0, 0, 1.0], [0, -1.0, 0], [1.0, 0, 0]])  # length along z, up, depth along x
    body_lo, body_hi = 0.3, rng.uniform(0.95, 1.05)
    off = rng.uniform(0, 5, 2)
    mb.box([0, -(body_lo + body_hi) / 2, 0], axes, [L / 2, (body_hi - body_lo) / 2, W / 2], "car_paint",
           tint=paint, uv_offset=off, skip_bottom=False)
    # cabin: a frustum from the belt line to the roof
    roof_h = body_hi + rng.uniform(0.42, 0.55)
    zr0, zf0 = -L / 2 + 0.5, L / 2 - 1.25
    zr1, zf1 = -L / 2 + 0.95, L / 2 - 2.0
    x0, x1 = W / 2 - 0.08, W / 2 - 0.25
    lo = [[-x0, -body_hi, zr0], [x0, -body_hi, zr0], [x0, -body_hi, zf0], [-x0, -body_hi, zf0]]
    hi = [[-x1, -roof_h, zr1], [x1, -roof_h, zr1], [x1, -roof_h, zf1], [-x1, -roof_h, zf1]]
    lo, hi = np.array(lo), np.array(hi)
    for a, b in ((0, 1), (1, 2), (2, 3), (3, 0)):
        P = np.array([lo[a], lo[b], hi[b], hi[a]])
        ln, hgt = np.linalg.norm(lo[b] - lo[a]), np.linalg.norm(hi[a] - lo[a])
        uv = np.array([[0, hgt], [ln, hgt], [ln, 0], [0, 0]]) + off
        mb.quads(P[None], uv[None], "car_glass")
    # pillars between the side windows keep the glass from being one flat patch
    for z in ((zr0 + zf0) / 2,):
        for sx in (-1, 1):
            p0 = np.array([sx * (x0 + 0.005), -body_hi, z - 0.06])
            p1 = np.array([sx * (x0 + 0.005), -body_hi, z + 0.06])
            p2 = np.array([sx * (x1 + 0.005), -roof_h, z + 0.06])
            p3 = np.array([sx * (x1 + 0.005), -roof_h, z - 0.06])
            mb.quads(np.array([p0, p1, p2, p3])[None], np.array([[0, 0], [0.12, 0], [0.12, 0.5], [0, 0.5]])[None],
                     "car_paint", paint)
    mb.quads(hi[None], hi[None][:, :, [0, 2]] + off, "car_paint", paint)
    # wheels
    for sx in (-1, 1):
        for sz in (-1, 1):
            base = np.array([sx * (W / 2 - 0.11) - sx * 0.0, -0.31, sz * (L / 2 - 0.8)])
            axis = np.array([sx * 1.0, 0, 0])
            mb.prism(base - axis * 0.12, axis, 0.31, 0.24, 10, "tyre")
    # lights
    for sx in (-1, 1):
        xa, xb = sorted([sx * (W / 2 - 0.1), sx * (W / 2 - 0.38)])
        front = np.array([[xa, -0.72, L / 2 + 0.005], [xb, -0.72, L / 2 + 0.005],
                          [xb, -0.85, L / 2 + 0.005], [xa, -0.85, L / 2 + 0.005]])
        mb.quads(front[None], front[None][:, :, :2] * 3, "car_light", (1.0, 0.97, 0.85))
        rear = front * np.array([1, 1, -1])
        mb.quads(rear[None], rear[None][:, :, :2] * 3, "car_light", (0.9, 0.12, 0.1))
    grille = np.array([[-W / 2 + 0.4, -0.62, L / 2 + 0.004], [W / 2 - 0.4, -0.62, L / 2 + 0.004],
                       [W / 2 - 0.4, -0.86, L / 2 + 0.004], [-W / 2 + 0.4, -0.86, L / 2 + 0.004]])
    mb.quads(grille[None], grille[None][:, :, :2], "car_grille")
    # bumpers and number plates
    for sz in (-1, 1):
        mb.box([0, -0.42, sz * (L / 2 - 0.05)], axes, [0.14, 0.12, W / 2 + 0.02], "tyre", tint=(1.6, 1.6, 1.6),
               uv_offset=off, skip_bottom=False)
        z = sz * (L / 2 + 0.1)
        plate = np.array([[-0.26, -0.38, z], [0.26, -0.38, z], [0.26, -0.5, z], [-0.26, -0.5, z]])
        mb.quads(plate[None], plate[None][:, :, :2] * 4, "car_light", (1.0, 1.0, 0.95))
    # side mirrors
    for sx in (-1, 1):
        mb.box([sx * (W / 2 + 0.08), -body_hi - 0.05, zf0 - 0.1], axes, [0.08, 0.06, 0.09], "car_paint",
               tint=paint, skip_bottom=False)
    mesh = mb.build()
    lo_b, hi_b = mesh.vertices.min(0), mesh.vertices.max(0)
    return mesh, (lo_b + hi_b) / 2, (hi_b - lo_b) / 2


def build_parked_cars(L: Layout, run: Run, side: int) -> None:
    for s0, s1, rng in spans(L, run, 41, side):
        _build_parked_span(L, run, side, rng, s0, s1)


def _build_parked_span(L: Layout, run: Run, side: int, rng, s0: float, s1: float) -> None:
    s = s0 + rng.uniform(0, 10)
    lateral = side * (LANE_LINE + 1.05)
    while s < s1 - 5:
        if rng.random() < 0.3:  # an empty stretch
            s += rng.uniform(10, 40)
            continue
        mesh, _, half = car_model(rng)
        length = 2 * half[2]
        c, t2, r2 = frame_at(L, run, s + length / 2)
        xz = c[[0, 2]] + lateral * r2
        outline = rect_outline(xz, t2, half[2], half[0], step=0.4)
        d_road = L.road_distance(outline)
        # the straight footprint may bulge 0.1 m out of its strip on a curve
        ok = (d_road.min() >= LANE_LINE - 0.1) and (d_road.max() <= ROAD_HALF + 0.1) and \
            (L.route_distance(outline).min() >= 1.3) and L.occ.free(xz, t2, half[2], half[0], 0.2)
        if ok:
            forward = np.array([t2[0], 0, t2[1]]) * (1 if side > 0 else -1)
            pos = np.array([[xz[0], float(c[1]) + 0.003 * (run.number % 8), xz[1]]])
            T = pose_from_forward(pos, forward[None])[0]
            L.mb.mesh(mesh.transformed(T))
            L.occ.mark(xz, t2, half[2], half[0])
            L.counts["parked_cars"] += 1
        s += length + rng.uniform(0.7, 3.0)
