"""A procedural town laid out around a route: roads, pavements, buildings, trees, cars.

Cross-section (lateral metres from the road centreline, which runs 1.75 m to the left of the
camera so that the camera drives in the right-hand lane)::

    |facades| yard | pavement 2.5 | kerb 0.3 | parking | lane | lane | parking | kerb | pavement | yard |
                                         -5.6  -3.5     0      +3.5   +5.6

World axes are KITTI's (x right, y down, z forward at the first frame); the road surface lies
``CAMERA_HEIGHT`` below the camera path and follows its height.

Revisits. On open routes (KITTI paths) the road of a stretch that comes within 4 m of an
earlier stretch is not built twice; buildings, poles, trees and parked cars are only placed
where they keep clear of *every* part of the route (a distance test against the whole
centreline), so loops revisit the same, collision-free geometry.

Perceptual aliasing. With a block length (``build_town(..., block_length=B)``) every stretch of
road is cut into blocks of ``B`` metres, and every block gets the same buildings (facade, tint,
storeys, roof, setback), front yards, trees, street furniture and parked cars at the same
offsets: a street of identical blocks, as rows of terraced houses or a repeated housing estate,
where places that are far apart look alike. Each block's objects stay inside it, so the next
block starts after a gap, like a cross street. Objects that do not fit a curve are dropped,
so copies on bends can differ slightly from those on straights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.spatial import cKDTree

from scslam.synth.mesh import Mesh, MeshBuilder
from scslam.synth.textures import FACADES
from scslam.synth.trajectories import CAMERA_HEIGHT, CameraPath, Route, pose_from_forward

ROAD_HALF = 5.6
CENTRE_OFFSET = -1.75  # road centreline relative to the camera path (negative = left)
LANE_LINE = 3.5
KERB_W = 0.3
KERB_H = 0.12
PAVE_W = 2.5
FRONTAGE = ROAD_HALF + KERB_W + PAVE_W  # where the yards begin
ONCOMING_LANE = -3.5  # lateral offset of oncoming traffic relative to the camera path
TERRAIN_DROP = 0.2  # terrain below the lowest road within TERRAIN_REACH
TERRAIN_REACH = 10.0
SKIRT = 3.0  # depth of the pavement's outer face, hiding the terrain's drop
MERGE_DY = 1.0  # revisits within this height of the earlier road share it
STEP = 0.5

CAR_COLOURS = [(0.95, 0.95, 0.95), (0.7, 0.72, 0.75), (0.15, 0.15, 0.17), (0.7, 0.1, 0.1),
               (0.12, 0.25, 0.6), (0.2, 0.4, 0.25), (0.85, 0.7, 0.2), (0.45, 0.3, 0.2),
               (0.5, 0.55, 0.6), (0.9, 0.45, 0.1)]


@dataclass
class Track:
    """A moving car: it drives on the route with its own speed profile.

    ``kind`` is ``"oncoming"`` (other lane, opposite direction, constant speed, meeting the
    camera at ``t_meet``) or ``"leading"`` (camera's lane, ahead at a varying gap).
    """

    kind: str
    model: int
    lateral: float
    speed: float = 0.0
    t_meet: float = 0.0
    s_meet: float = 0.0
    gap: float = 0.0
    gap_amp: float = 0.0
    gap_period: float = 1.0
    gap_phase: float = 0.0

    def arc(self, t: float, s_cam: float) -> tuple[float, float]:
        """Arc length on the route at time ``t`` (camera at ``s_cam``) and heading sign."""
        if self.kind == "oncoming":
            return self.s_meet + self.speed * (self.t_meet - t), -1.0
        gap = self.gap + self.gap_amp * np.sin(2 * np.pi * t / self.gap_period + self.gap_phase)
        return s_cam + gap, 1.0

    def describe(self) -> dict:
        d = {"kind": self.kind, "lateral_m": self.lateral}
        if self.kind == "oncoming":
            d.update(speed_mps=round(self.speed, 3), meets_camera_at_s=round(self.t_meet, 3))
        else:
            d.update(gap_m=round(self.gap, 3), gap_amplitude_m=round(self.gap_amp, 3),
                     gap_period_s=round(self.gap_period, 3))
        return d


@dataclass
class Town:
    """Static scene, car models and moving-car tracks.

    Attributes:
        static: the static scene mesh (world frame).
        car_models: car meshes in their local frame (x right, y down, z forward, origin on the
            ground under the car's centre); ``tracks[k].model`` indexes them.
        car_half_extents: ``(C, 3)`` local bounding half extents of each model about its centre.
        car_centres: ``(C, 3)`` local bounding-box centres.
        tracks: moving cars.
        route: the route the town is built around.
        counts: number of objects of each kind (for ``synth.json``).
        sun: ``(3,)`` unit vector towards the sun (world).
    """

    static: Mesh
    car_models: list[Mesh]
    car_half_extents: np.ndarray
    car_centres: np.ndarray
    tracks: list[Track]
    route: Route
    counts: dict = field(default_factory=dict)
    sun: np.ndarray = field(default_factory=lambda: np.array([0.5, -0.75, 0.43]))

    def car_poses(self, t: float, s_cam: float) -> list[tuple[int, np.ndarray]]:
        """``(model index, T_world_car 4x4)`` of every moving car on the road at time ``t``."""
        out = []
        for tr in self.tracks:
            s, heading = tr.arc(t, s_cam)
            if not self.route.closed and not (0.0 <= s <= self.route.length):
                continue
            T = _pose_on_route(self.route, s, tr.lateral, heading)
            out.append((tr.model, T))
        return out


def _pose_on_route(route: Route, s: float, lateral: float, heading: float) -> np.ndarray:
    s = np.array([s])
    p = route.position(s) + lateral * route.right(s)
    p[:, 1] += CAMERA_HEIGHT
    return pose_from_forward(p, heading * route.tangent(s))[0]


# --------------------------------------------------------------------------------------------
# Layout helpers
# --------------------------------------------------------------------------------------------


class Occupancy:
    """A 2-D grid (x, z) of cells already taken by objects, to keep objects apart."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, cell: float = 0.5):
        self.lo = lo
        self.cell = cell
        shape = np.ceil((hi - lo) / cell).astype(int) + 1
        self.grid = np.zeros(shape, bool)

    def _cells(self, centre, axis, half_a, half_b, margin):
        ha, hb = half_a + margin, half_b + margin
        perp = np.array([-axis[1], axis[0]])
        ext = np.abs(axis) * ha + np.abs(perp) * hb
        i0 = np.floor((centre - ext - self.lo) / self.cell).astype(int)
        i1 = np.ceil((centre + ext - self.lo) / self.cell).astype(int)
        i0 = np.clip(i0, 0, np.array(self.grid.shape) - 1)
        i1 = np.clip(i1, 0, np.array(self.grid.shape) - 1)
        gx, gz = np.mgrid[i0[0]:i1[0] + 1, i0[1]:i1[1] + 1]
        pts = np.stack([gx, gz], -1) * self.cell + self.lo - centre
        inside = (np.abs(pts @ axis) <= ha) & (np.abs(pts @ perp) <= hb)
        return gx[inside], gz[inside]

    def free(self, centre, axis, half_a, half_b, margin=0.3) -> bool:
        gx, gz = self._cells(centre, axis, half_a, half_b, margin)
        return not self.grid[gx, gz].any()

    def mark(self, centre, axis, half_a, half_b, margin=0.0) -> None:
        gx, gz = self._cells(centre, axis, half_a, half_b, margin)
        self.grid[gx, gz] = True


def _rect_outline(centre, axis, half_a, half_b, step=0.5) -> np.ndarray:
    """Points every ``step`` m along the outline of an oriented rectangle (2-D, (x, z))."""
    perp = np.array([-axis[1], axis[0]])
    pts = []
    for sa, sb, da, db in ((-1, -1, 1, 0), (1, -1, 0, 1), (1, 1, -1, 0), (-1, 1, 0, -1)):
        length = 2 * (half_a if da else half_b)
        n = max(int(np.ceil(length / step)), 1)
        f = np.linspace(0, 1, n, endpoint=False)[:, None]
        start = centre + sa * half_a * axis + sb * half_b * perp
        pts.append(start + f * length * (da * axis + db * perp))
    return np.vstack(pts + [centre[None]])


@dataclass
class Run:
    """A stretch of road built once: indices into the centreline samples."""

    idx: np.ndarray
    closed: bool
    number: int


class _Layout:
    """Shared state while laying out the town."""

    def __init__(self, path: CameraPath, seed: int, block_length: float = 0.0):
        self.seed = seed
        self.block_length = float(block_length)
        route = path.route
        self.route = route
        self.s = route.s
        self.right = route.right(route.s)
        self.cam = route.points
        c = route.points + CENTRE_OFFSET * self.right
        c[:, 1] += CAMERA_HEIGHT  # road surface
        self.c = c
        self.tangent = route.tangent(route.s)
        self.centre_tree = cKDTree(c[:, [0, 2]])
        self.cam_tree = cKDTree(route.points[:, [0, 2]])
        lo = c[:, [0, 2]].min(0) - 160
        hi = c[:, [0, 2]].max(0) + 160
        self.lo, self.hi = lo, hi
        self.occ = Occupancy(lo, hi)
        self.mb = MeshBuilder()
        self.counts = {"buildings": 0, "trees": 0, "poles": 0, "signs": 0, "parked_cars": 0,
                       "hedges_walls_fences": 0, "boxes": 0}

    def rng(self, *key: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, *key])

    def ground_y(self, xz: np.ndarray) -> np.ndarray:
        """Road height (y) of the nearest centreline sample of each ``(n, 2)`` point."""
        _, i = self.centre_tree.query(xz)
        return self.c[i, 1]

    def road_distance(self, xz: np.ndarray) -> np.ndarray:
        """Horizontal distance of ``(n, 2)`` points to the road centreline (whole route)."""
        d, _ = self.centre_tree.query(xz)
        return d

    def route_distance(self, xz: np.ndarray) -> np.ndarray:
        d, _ = self.cam_tree.query(xz)
        return d

    # -- runs ----------------------------------------------------------------------------------

    def runs(self) -> list[Run]:
        n = len(self.s)
        if self.route.closed:
            return [Run(np.arange(n), True, 0)]
        covered = np.zeros(n, bool)
        xz = self.c[:, [0, 2]]
        for j, near in enumerate(self.centre_tree.query_ball_point(xz, r=4.0)):
            near = np.asarray(near, int)
            if len(near):
                earlier = near[(self.s[near] < self.s[j] - 30.0) & ~covered[near]]
                # a revisit at another height (a GPS altitude mismatch) gets its own road there
                if len(earlier) and np.any(np.abs(self.c[earlier, 1] - self.c[j, 1]) < MERGE_DY):
                    covered[j] = True
        runs, start = [], None
        for j in range(n + 1):
            if j < n and not covered[j]:
                start = j if start is None else start
            elif start is not None:
                a, b = max(start - 4, 0), min(j + 4, n)
                if b - a >= 3:
                    runs.append(Run(np.arange(a, b), False, len(runs)))
                start = None
        return runs


# --------------------------------------------------------------------------------------------
# Roads
# --------------------------------------------------------------------------------------------


def _strip_points(L: _Layout, run: Run, lateral: float, dy: float) -> np.ndarray:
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


def _ribbon(L: _Layout, run: Run, lat0, lat1, dy0, dy1, material, uv_mode, keep=None, tint=(1, 1, 1)):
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


def _off_other_roads(L: _Layout, run: Run, lat: float) -> np.ndarray:
    """Per quad: True where both ends of the quad at ``lat`` keep clear of every road at a
    similar height (kerbs and pavements stop where another road crosses)."""
    p = _strip_points(L, run, lat, 0.0)
    ok = np.ones(len(p), bool)
    for k, near in enumerate(L.centre_tree.query_ball_point(p[:, [0, 2]], r=ROAD_HALF - 0.15)):
        if near and np.any(np.abs(L.c[near, 1] - p[k, 1]) < 1.5):
            ok[k] = False
    a, b = _pairs(run)
    return ok[a] & ok[b]


def build_roads(L: _Layout, runs: list[Run], pavement: str) -> None:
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


def build_terrain(L: _Layout, spacing: float = 2.5) -> None:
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


# --------------------------------------------------------------------------------------------
# Buildings and street furniture
# --------------------------------------------------------------------------------------------


def _frame_at(L: _Layout, run: Run, s: float):
    """Centreline point (3,), horizontal tangent (2,) and right vector (2,) at arc length s."""
    i = run.idx
    ss = L.s[i]
    if run.closed:
        s = s % L.route.length
    k = int(np.clip(np.searchsorted(ss, s), 0, len(i) - 1))
    j = i[k]
    t = L.tangent[j][[0, 2]]
    t = t / max(np.linalg.norm(t), 1e-9)
    r = L.right[j][[0, 2]]
    return L.c[j], t, r


def _run_span(L: _Layout, run: Run) -> tuple[float, float]:
    ss = L.s[run.idx]
    return float(ss[0]), float(ss[-1] + (STEP if run.closed else 0.0))


def _spans(L: _Layout, run: Run, kind: int, side: int) -> list[tuple[float, float, np.random.Generator]]:
    """Stretches of ``run`` laid out independently, each with its own random generator.

    Without a block length: the whole run, with a generator of its own. With one: consecutive
    blocks of ``L.block_length`` m from the run's start, all with the *same* generator seed (per
    object kind and side of the road), so that every block repeats the first.
    """
    s0, s1 = _run_span(L, run)
    if L.block_length <= 0:
        return [(s0, s1, L.rng(kind, run.number, side + 1))]
    starts = np.arange(s0, s1, L.block_length)
    return [(float(a), float(min(a + L.block_length, s1)), L.rng(kind, 1000, side + 1)) for a in starts]


def _clear_of_roads(L: _Layout, outline: np.ndarray, clearance: float) -> bool:
    return bool(np.all(L.road_distance(outline) >= clearance))


def _pastel(rng) -> np.ndarray:
    base = np.array(rng.choice([[1.0, 0.95, 0.85], [0.95, 0.9, 0.8], [1.0, 0.88, 0.78], [0.88, 0.92, 0.95],
                                [0.92, 0.95, 0.86], [1.0, 0.97, 0.93], [0.9, 0.85, 0.85]]))
    return np.clip(base * rng.uniform(0.85, 1.05) + rng.normal(0, 0.03, 3), 0.4, 1.1)


def _add_building(L: _Layout, rng, centre2, t2, o2, width, depth, y_base, storeys, style, roof, tint):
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


def build_frontage(L: _Layout, run: Run, side: int, pavement: str) -> None:
    min_clear = FRONTAGE + 0.2
    blocks = L.block_length > 0
    for s0, s1, rng in _spans(L, run, 21, side):
        _build_frontage_span(L, run, side, rng, s0, s1, min_clear, blocks)


def _build_frontage_span(L: _Layout, run: Run, side: int, rng, s0: float, s1: float, min_clear: float,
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
                c, t2, r2 = _frame_at(L, run, s + w / 2)
                o2 = side * r2
                centre2 = c[[0, 2]] + (FRONTAGE + setback + depth / 2) * o2
                outline = _rect_outline(centre2, t2, w / 2, depth / 2)
                if _clear_of_roads(L, outline, min_clear) and L.occ.free(centre2, t2, w / 2, depth / 2, 0.4):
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
            c, t2, r2 = _frame_at(L, run, s + gap / 2)
            for _ in range(int(rng.integers(1, 4))):
                _tree(L, rng, c[[0, 2]] + t2 * rng.uniform(-gap / 2, gap / 2)
                      + side * r2 * (FRONTAGE + rng.uniform(2.5, 10.0)), float(c[1]))
            s += gap


def _front_yard(L: _Layout, rng, c, t2, o2, width, setback, y_base):
    if setback > 1.4 and rng.random() < 0.75:  # hedge, wall or fence along the pavement
        kind = rng.choice(["hedge", "stone_wall", "fence"])
        thick = {"hedge": rng.uniform(0.5, 0.9), "stone_wall": 0.3, "fence": 0.06}[kind]
        height = {"hedge": rng.uniform(0.8, 1.6), "stone_wall": rng.uniform(0.5, 1.1), "fence": rng.uniform(0.9, 1.3)}[kind]
        centre2 = c[[0, 2]] + (FRONTAGE + 0.3 + thick / 2) * o2
        half_a = width / 2
        if _clear_of_roads(L, _rect_outline(centre2, t2, half_a, thick / 2), FRONTAGE + 0.1) and \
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


def _tree(L: _Layout, rng, xz, y_road, max_crown=3.2):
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


def build_street_furniture(L: _Layout, run: Run, side: int) -> None:
    for s0, s1, rng in _spans(L, run, 31, side):
        _build_furniture_span(L, run, side, rng, s0, s1)


def _build_furniture_span(L: _Layout, run: Run, side: int, rng, s0: float, s1: float) -> None:
    s = s0 + rng.uniform(5, 30)
    while s < s1 - 2:
        c, t2, r2 = _frame_at(L, run, s)
        o2 = side * r2
        kind = rng.choice(["lamp", "lamp", "sign", "box"])
        if kind == "box":
            xz = c[[0, 2]] + (FRONTAGE - 0.45) * o2
            ok = _clear_of_roads(L, _rect_outline(xz, t2, 0.45, 0.3), ROAD_HALF + KERB_W + 0.2)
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


# --------------------------------------------------------------------------------------------
# Cars
# --------------------------------------------------------------------------------------------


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


def build_parked_cars(L: _Layout, run: Run, side: int) -> None:
    for s0, s1, rng in _spans(L, run, 41, side):
        _build_parked_span(L, run, side, rng, s0, s1)


def _build_parked_span(L: _Layout, run: Run, side: int, rng, s0: float, s1: float) -> None:
    s = s0 + rng.uniform(0, 10)
    lateral = side * (LANE_LINE + 1.05)
    while s < s1 - 5:
        if rng.random() < 0.3:  # an empty stretch
            s += rng.uniform(10, 40)
            continue
        mesh, _, half = car_model(rng)
        length = 2 * half[2]
        c, t2, r2 = _frame_at(L, run, s + length / 2)
        xz = c[[0, 2]] + lateral * r2
        outline = _rect_outline(xz, t2, half[2], half[0], step=0.4)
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


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def build_town(path: CameraPath, seed: int, moving_objects: int = 0, block_length: float = 0.0) -> Town:
    """Lay out the town around ``path.route`` and draw the moving cars' tracks.

    Args:
        path: camera path (its route decides where the roads go).
        seed: town seed (layout, textures and cars).
        moving_objects: number of moving cars.
        block_length: 0, or the length in metres of the identical blocks the roadside is built
            from (perceptual aliasing; see the module docstring).

    Returns:
        A :class:`Town`.
    """
    L = _Layout(path, seed, block_length)
    rng = L.rng(1)
    pavement = str(rng.choice(["pavement_slabs", "pavement_pavers"]))
    runs = L.runs()
    build_roads(L, runs, pavement)
    for run in runs:
        for side in (-1, 1):
            build_frontage(L, run, side, pavement)
    for run in runs:
        for side in (-1, 1):
            build_street_furniture(L, run, side)
            build_parked_cars(L, run, side)
    build_terrain(L)
    static = L.mb.build()

    models, centres, halves, tracks = [], [], [], []
    duration = len(path.s) / 10.0
    for k in range(int(moving_objects)):
        crng = L.rng(51, k)
        mesh, centre, half = car_model(crng)
        models.append(mesh)
        centres.append(centre)
        halves.append(half)
        if k % 2 == 0:
            t_meet = crng.uniform(0.2, 0.8) * duration
            i = min(int(round(t_meet * 10)), len(path.s) - 1)
            tracks.append(Track("oncoming", k, ONCOMING_LANE, speed=crng.uniform(7, 13), t_meet=t_meet,
                                s_meet=float(path.s[i])))
        else:
            gap = crng.uniform(15, 28)
            tracks.append(Track("leading", k, 0.0, gap=gap, gap_amp=crng.uniform(3, 6),
                                gap_period=crng.uniform(5, 12), gap_phase=crng.uniform(0, 2 * np.pi)))
    az = L.rng(2).uniform(0, 2 * np.pi)
    el = np.deg2rad(L.rng(3).uniform(35, 60))
    sun = np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)])
    counts = dict(L.counts, road_runs=len(runs), triangles=len(static))
    if L.block_length > 0:
        counts["blocks"] = sum(len(_spans(L, run, 0, 0)) for run in runs)
    return Town(static, models, np.array(halves).reshape(-1, 3), np.array(centres).reshape(-1, 3), tracks,
                path.route, counts, sun)
