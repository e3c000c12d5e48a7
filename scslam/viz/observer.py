"""The run logged to Rerun as it goes: a :class:`~scslam.slam.observer.SlamObserver`.

Entities (world = the first camera, KITTI/OpenCV axes: x right, y down, z forward)::

    world/camera                 Transform3D: the current frame-to-frame (PoseNet) pose
    world/camera/image           Pinhole (the frustum) + Image (every viz.image_every frames)
    world/keyframe               Transform3D of the newest keyframe
    world/keyframe/depth         Pinhole + DepthImage (network units, turbo colour map)
    world/trajectory/f2f/<k>     LineStrips3D: the frame-to-frame path so far, in pieces of
                                 F2F_PIECE frames (only the newest one changes)
    world/trajectory/optimised   LineStrips3D: the optimised keyframes after every graph update,
                                 every frame after the solve
    world/trajectory/ground_truth  LineStrips3D, Sim(3)-aligned onto the optimised path (at the end)
    world/keyframes              Points3D: keyframe positions (optimised where known)
    world/loops/accepted         LineStrips3D between the keyframes of loops used by the solver
    world/loops/rejected         LineStrips3D of the candidates verification or GNC rejected
    world/map                    Mesh3D (viz.map: mesh) or Points3D (cloud) at the end
    stats/frames_per_s, stats/loops/accepted, stats/loops/rejected
    stats/refine/photometric_residual (tracker.refine: direct) or stats/refine/sampson_distance_px
                                 (epipolar): the refinement's cost of every refined frame

Timelines: ``frame`` (count of frames tracked) and ``time`` (the sequence's timestamps, seconds).
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from scslam.config import VizConfig
from scslam.slam.observer import SlamObserver
from scslam.viz.stream import VizStream, import_rerun

F2F_COLOR = (230, 160, 40)
OPT_COLOR = (40, 170, 255)
GT_COLOR = (150, 150, 150)
KEYFRAME_COLOR = (255, 255, 255)
ACCEPTED_COLOR = (40, 220, 90)
REJECTED_COLOR = (235, 60, 60, 40)
#: Frames over which frames/s is measured (results come in windows, so one gap is not a rate).
FPS_WINDOW = 20
#: Frames per piece of the frame-to-frame path (``world/trajectory/f2f/<k>``): each frame re-logs
#: only the newest piece, so logging the path costs the same per frame however long the run.
F2F_PIECE = 200


def default_blueprint(eye: dict | None = None, panels: bool = True) -> Any:
    """The viewer layout of a run: the 3D world beside the image, the keyframe depth and the
    scalars. ``eye``: ``EyeControls3D`` keywords (position, look_target, eye_up) of the 3D view;
    ``panels=False`` collapses the viewer's side and time panels (for a picture)."""
    import rerun.blueprint as rrb

    world = rrb.Spatial3DView(origin="world", name="world (first camera = origin)",
                              eye_controls=None if eye is None else rrb.EyeControls3D(**eye))
    side = rrb.Vertical(
        rrb.Spatial2DView(origin="world/camera/image", name="image"),
        rrb.Spatial2DView(origin="world/keyframe/depth", name="keyframe depth (network units)"),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="stats", contents="stats/frames_per_s", name="frames/s"),
            rrb.TimeSeriesView(origin="stats/refine", name="refinement residual"),
            rrb.TimeSeriesView(origin="stats/loops", name="loops: accepted, rejected"),
        ),
    )
    return rrb.Blueprint(rrb.Horizontal(world, side, column_shares=[3, 2]), collapse_panels=not panels)


def _time_kwargs(t: float) -> dict:
    """``set_time`` keywords for a sequence time: seconds from the start, or a Unix time."""
    return {"timestamp": t} if t > 1e8 else {"duration": t}


class RerunObserver(SlamObserver):
    """Logs a run into a :class:`~scslam.viz.stream.VizStream` (see the module for the entities).

    Args:
        stream: where to log (:func:`scslam.viz.stream.open_stream`); closed by :meth:`close`.
        config: the ``viz`` settings (default :class:`scslam.config.VizConfig`).
        rate: log ``stats/frames_per_s`` from the wall clock (off for a replay).
    """

    def __init__(self, stream: VizStream, config: VizConfig | None = None, rate: bool = True):
        self.rr = import_rerun()
        self.stream, self.rec = stream, stream.rec
        self.cfg = config or VizConfig()
        self.rate = rate
        self.K: np.ndarray | None = None
        self.size: tuple[int, int] | None = None
        self.gt: np.ndarray | None = None
        self.f2f: list[np.ndarray] = []
        self.kf_tracked: dict[int, np.ndarray] = {}  # the keyframes' tracked poses, until optimised
        self.kf_opt: dict[int, np.ndarray] = {}
        self.loops: list[tuple[int, int, bool]] = []  # (kf i, kf j, accepted)
        self.frames_logged = 0
        self._arrivals: deque[float] = deque(maxlen=FPS_WINDOW)
        self._dirty: set[str] = set()  # what changed since the last frame: keyframes, loops, optimised
        self.rec.log("world", self.rr.ViewCoordinates.RDF, static=True)

    # ------------------------------------------------------------------------------ the hook
    def start(self, K, size, timestamps=None, gt=None) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.size = (int(size[0]), int(size[1]))
        self.gt = None if gt is None else np.asarray(gt, dtype=np.float64)
        self.rec.log("world/camera/image", self.rr.Pinhole(
            image_from_camera=self.K, resolution=list(self.size), camera_xyz=self.rr.ViewCoordinates.RDF,
            image_plane_distance=self._plane_distance()), static=True)

    def frame(self, index, t, image, T_world_tracked, *, T_world_posenet, keyframe=False, residual=None) -> None:
        rr, rec, cfg = self.rr, self.rec, self.cfg
        self.flush()  # what the keyframes, loops and updates since the last frame changed, at its time
        self._set_time(index, t)
        now = time.perf_counter()
        self._arrivals.append(now)
        T = np.asarray(T_world_posenet, dtype=np.float64)  # the frame-to-frame path is PoseNet's chain
        self.f2f.append(T[:3, 3].copy())
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        if image is not None and cfg.image_every and index % cfg.image_every == 0:
            if self.K is None:  # a Slam used without run_slam: the frustum from the first image
                self.start(np.array([[image.shape[1], 0, image.shape[1] / 2], [0, image.shape[1], image.shape[0] / 2],
                                     [0, 0, 1]], float), (image.shape[1], image.shape[0]))
            img = rr.Image(image, color_model="RGB")
            rec.log("world/camera/image", img.compress(jpeg_quality=cfg.jpeg_quality) if cfg.jpeg_quality else img)
        if cfg.trajectory_every and index % cfg.trajectory_every == 0:
            self._log_f2f(last_piece=True)
        if self.rate and len(self._arrivals) == FPS_WINDOW and self._arrivals[-1] > self._arrivals[0]:
            rec.log("stats/frames_per_s", rr.Scalars((len(self._arrivals) - 1) / (self._arrivals[-1] - self._arrivals[0])))
        if residual is not None:
            rec.log(f"stats/refine/{residual[0]}", rr.Scalars(float(residual[1])))
        self.frames_logged += 1

    def keyframe(self, kf_id, index, image, depth, T_world_tracked) -> None:
        T = np.asarray(T_world_tracked, dtype=np.float64)
        self.kf_tracked[kf_id] = T.copy()
        self.log_depth(T, depth)
        self._dirty.add("keyframes")

    def loop(self, record: Any) -> None:
        c = record.candidate
        self.add_loop(c.i, c.j, bool(c.accepted))

    def graph(self, poses: dict[int, np.ndarray]) -> None:
        self.kf_opt.update(poses)
        self._dirty.update(("optimised", "keyframes", "loops"))

    def flush(self) -> None:
        """Log what keyframes, loops and graph updates changed (once per frame, however many)."""
        dirty, self._dirty = self._dirty, set()
        if "optimised" in dirty:
            self._log_path("optimised", [self.kf_opt[i][:3, 3] for i in sorted(self.kf_opt)])
        if "keyframes" in dirty:
            self.log_keyframes()
        if "loops" in dirty:
            self._log_loops()

    def solved(self, result: Any) -> None:
        """The whole optimised path, the keyframes and loops at their optimised poses, and the
        ground truth aligned onto it; ``used`` decides accepted against rejected loops."""
        opt = np.asarray(result.opt)
        if not len(opt):
            return
        self._dirty.clear()
        self.kf_opt = {k: np.asarray(T) for k, T in result.keyframe_poses.items()}
        self.loops = [(r.candidate.i, r.candidate.j, bool(r.used)) for r in result.loops]
        self._log_f2f()
        self._log_path("optimised", opt[:, :3, 3])
        self.log_keyframes()
        self._log_loops()
        self.log_ground_truth(opt)

    def map(self, mesh_path, cloud_path) -> None:
        which = self.cfg.map
        path = mesh_path if which == "mesh" else cloud_path if which == "cloud" else None
        if path is not None and Path(path).is_file():
            self.log_map(Path(path), which)

    def close(self) -> None:
        self.flush()
        self.stream.close()

    # ---------------------------------------------------------------------- plain-value logging
    def _set_time(self, index: int, t: float) -> None:
        self.rec.set_time("frame", sequence=int(index))
        self.rec.set_time("time", **_time_kwargs(float(t)))

    def _plane_distance(self) -> float:
        """Frustum depth: a twentieth of the path so far, at least 0.2 units."""
        if len(self.f2f) < 2:
            return 0.5
        span = float(np.linalg.norm(np.ptp(np.asarray(self.f2f), axis=0)))
        return max(0.2, span / 20.0)

    def log_depth(self, T_world_kf: np.ndarray, depth: np.ndarray) -> None:
        """A keyframe's depth (network units) under its pose, with the intrinsics scaled to it."""
        rr = self.rr
        depth = np.asarray(depth, dtype=np.float32)
        self.rec.log("world/keyframe", rr.Transform3D(translation=T_world_kf[:3, 3], mat3x3=T_world_kf[:3, :3]))
        if self.K is not None and self.size is not None:
            K = self.K.copy()
            K[0] *= depth.shape[1] / self.size[0]
            K[1] *= depth.shape[0] / self.size[1]
            self.rec.log("world/keyframe/depth", rr.Pinhole(
                image_from_camera=K, resolution=[depth.shape[1], depth.shape[0]],
                camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=self._plane_distance()))
        self.rec.log("world/keyframe/depth", rr.DepthImage(depth, meter=1.0, colormap="turbo"))

    def add_loop(self, i: int, j: int, accepted: bool) -> None:
        self.loops.append((int(i), int(j), accepted))
        self._dirty.add("loops")

    def _kf_position(self, kf: int) -> np.ndarray | None:
        T = self.kf_opt.get(kf, self.kf_tracked.get(kf))
        return None if T is None else np.asarray(T)[:3, 3]

    def _log_f2f(self, last_piece: bool = False) -> None:
        """The frame-to-frame path: its newest piece, or every piece."""
        n = len(self.f2f)
        pieces = range(max(0, (n - 2) // F2F_PIECE), (n - 2) // F2F_PIECE + 1) if last_piece else range(
            (n - 2) // F2F_PIECE + 1)
        for k in pieces:  # piece k: frames k*F2F_PIECE .. (k+1)*F2F_PIECE (sharing its end with piece k+1)
            self._log_path(f"f2f/{k}", self.f2f[k * F2F_PIECE: (k + 1) * F2F_PIECE + 1], F2F_COLOR)

    def _log_path(self, name: str, points, color=None) -> None:
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if len(pts) >= 2:
            color = color or {"optimised": OPT_COLOR, "ground_truth": GT_COLOR}.get(name, F2F_COLOR)
            self.rec.log(f"world/trajectory/{name}", self.rr.LineStrips3D([pts], colors=[color]))

    def log_keyframes(self) -> None:
        ids = sorted(set(self.kf_tracked) | set(self.kf_opt))
        pts = [p for p in (self._kf_position(i) for i in ids) if p is not None]
        if pts:
            self.rec.log("world/keyframes", self.rr.Points3D(np.asarray(pts, np.float32), colors=[KEYFRAME_COLOR],
                                                             radii=self.rr.Radius.ui_points(3.0)))

    def _log_loops(self) -> None:
        rr = self.rr
        for name, want, color, radius in (("accepted", True, ACCEPTED_COLOR, 2.5), ("rejected", False, REJECTED_COLOR, 0.5)):
            strips = []
            for i, j, accepted in self.loops:
                a, b = self._kf_position(i), self._kf_position(j)
                if accepted == want and a is not None and b is not None:
                    strips.append(np.asarray([a, b], np.float32))
            self.rec.log(f"world/loops/{name}", rr.LineStrips3D(strips, colors=[color],
                                                                radii=rr.Radius.ui_points(radius)))
            self.rec.log(f"stats/loops/{name}", rr.Scalars(float(len(strips))))

    def log_ground_truth(self, opt: np.ndarray) -> None:
        """The ground truth of the frames tracked, moved onto ``opt`` by a Sim(3) fit (the
        estimate's scale is the network's, the ground truth's metres)."""
        from scslam.errors import EvaluationError
        from scslam.evaluation.alignment import fit_alignment

        if self.gt is None or len(self.gt) < len(opt) or len(opt) < 3:
            return
        gt = self.gt[: len(opt)]
        try:
            aligned = fit_alignment(opt, gt, "7dof").apply(gt)
        except EvaluationError:
            return
        self._log_path("ground_truth", aligned[:, :3, 3])

    def log_map(self, path: Path, which: str) -> None:
        """``mesh.ply`` as a Mesh3D or ``cloud.ply`` as Points3D (at most viz.max_map_points)."""
        import open3d as o3d

        rr, limit = self.rr, self.cfg.max_map_points
        if which == "mesh":
            mesh = o3d.io.read_triangle_mesh(str(path))
            v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.triangles, np.uint32)
            if not len(v) or not len(f):
                return
            colors = np.asarray(mesh.vertex_colors, np.float32) if mesh.has_vertex_colors() else None
            if limit and len(v) > limit:  # an even share of the triangles, and only their vertices
                f = f[np.linspace(0, len(f) - 1, max(1, len(f) * limit // len(v))).astype(np.int64)]
                used, inverse = np.unique(f, return_inverse=True)
                v, f = v[used], inverse.reshape(-1, 3).astype(np.uint32)
                colors = None if colors is None else colors[used]
            self.rec.log("world/map", rr.Mesh3D(vertex_positions=v, triangle_indices=f, vertex_colors=colors))
        else:
            cloud = o3d.io.read_point_cloud(str(path))
            p = np.asarray(cloud.points, np.float32)
            colors = np.asarray(cloud.colors, np.float32) if cloud.has_colors() else None
            if limit and len(p) > limit:
                idx = np.linspace(0, len(p) - 1, limit).astype(np.int64)
                p, colors = p[idx], None if colors is None else colors[idx]
            self.rec.log("world/map", rr.Points3D(p, colors=colors, radii=rr.Radius.ui_points(1.5)))
