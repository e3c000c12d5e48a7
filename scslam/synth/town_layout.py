"""The town's cross-section and the state shared while laying it out around a route.

Cross-section (lateral metres from the road centreline, which runs 1.75 m to the left of the
camera so that the camera drives in the right-hand lane)::

    |facades| yard | pavement 2.5 | kerb 0.3 | parking | lane | lane | parking | kerb | pavement | yard |
                                         -5.6  -3.5     0      +3.5   +5.6

:class:`Layout` holds the route's centreline, the occupancy grid that keeps objects apart and
the mesh being built; :func:`spans` cuts a run of road into independently laid out stretches
(blocks, with a block length). The builders live in ``town_roads``, ``town_buildings``,
``town_furniture`` and ``town_cars``; :func:`scslam.synth.town.build_town` sequences them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from scslam.synth.mesh import MeshBuilder
from scslam.synth.trajectories import CAMERA_HEIGHT, CameraPath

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


def rect_outline(centre, axis, half_a, half_b, step=0.5) -> np.ndarray:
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


class Layout:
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



def frame_at(L: Layout, run: Run, s: float):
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


def _run_span(L: Layout, run: Run) -> tuple[float, float]:
    ss = L.s[run.idx]
    return float(ss[0]), float(ss[-1] + (STEP if run.closed else 0.0))


def spans(L: Layout, run: Run, kind: int, side: int) -> list[tuple[float, float, np.random.Generator]]:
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


def clear_of_roads(L: Layout, outline: np.ndarray, clearance: float) -> bool:
    return bool(np.all(L.road_distance(outline) >= clearance))
