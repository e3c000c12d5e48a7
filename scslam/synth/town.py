"""A procedural town laid out around a route: roads, pavements, buildings, trees, cars.

The road's centreline runs 1.75 m to the left of the camera, so that the camera drives in the
right-hand lane; the cross-section (lanes, parking strips, kerbs, pavements, yards) is drawn in
:mod:`scslam.synth.town_layout`.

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

Where the parts live: the cross-section and the layout state in :mod:`scslam.synth.town_layout`,
roads and terrain in :mod:`scslam.synth.town_roads`, buildings, yards and trees in
:mod:`scslam.synth.town_buildings`, street furniture in :mod:`scslam.synth.town_furniture`, the car
model and parked cars in :mod:`scslam.synth.town_cars`; :func:`build_town` sequences them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scslam.synth.mesh import Mesh
from scslam.synth.town_buildings import build_frontage
from scslam.synth.town_cars import build_parked_cars, car_model
from scslam.synth.town_furniture import build_street_furniture
from scslam.synth.town_layout import CENTRE_OFFSET, FRONTAGE, ONCOMING_LANE, ROAD_HALF, Layout, spans
from scslam.synth.town_roads import build_roads, build_terrain
from scslam.synth.trajectories import CAMERA_HEIGHT, CameraPath, Route, pose_from_forward

__all__ = ["CENTRE_OFFSET", "FRONTAGE", "ROAD_HALF", "Town", "Track", "build_town", "car_model"]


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
    L = Layout(path, seed, block_length)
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
        counts["blocks"] = sum(len(spans(L, run, 0, 0)) for run in runs)
    return Town(static, models, np.array(halves).reshape(-1, 3), np.array(centres).reshape(-1, 3), tracks,
                path.route, counts, sun)
