"""The public streaming API: :class:`Slam` in, :class:`SlamResult` out.

Example::

    import scslam

    slam = scslam.Slam.from_weights("weights.pth", K, size=(416, 128))
    for t, image in frames:              # image: (128, 416, 3) uint8 RGB, t: seconds
        for f in slam.track(image, t):   # the frames whose pose became known (a window's worth)
            print(f.index, f.T_world_cam[:3, 3], "keyframe" if f.keyframe else "")
    slam.poses()                         # (N, 4, 4) every frame's best pose now (loops applied)
    result = slam.finish()               # poses (N, 4, 4), timestamps (N,), keyframes, loops
    mesh = result.mesh()                 # open3d.geometry.TriangleMesh, in memory
    result.save("runs/mine")             # trajectories, keyframes.json, loops.json, mesh/cloud.ply

The three constructors take their arguments in one order: what the networks come from (a front
end, a config, a weights file), then the intrinsics ``K``, then keywords only (``size``,
``config``, ``spill_dir``, ``observer``...). Misuse (a frame after :meth:`Slam.finish`, the depth
of an unknown keyframe) raises :class:`~scslam.errors.SlamStateError`; a value it cannot take
(``K``, ``size``, an image, a time) :class:`~scslam.errors.SlamInputError`, a ``ValueError``.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np
import numpy.typing as npt

from backend.mapping import TSDFConfig
from frontend.tracker import TrackResult
from scslam.config import Config
from scslam.datasets import Frame
from scslam.errors import ConfigError, SlamInputError, SlamStateError
from scslam.io import prepare_run_dir, write_json
from scslam.slam.data_checks import FrameStatistics, few_frames_warning
from scslam.slam.frame_checks import check_full_image, check_rgb, checked_time
from scslam.slam.frontends import FrontEnd, network_front_end
from scslam.slam.keyframes import KeyframeStore
from scslam.slam.mapping import InMemoryMap, MapSummary, build_map, build_map_in_memory
from scslam.slam.observer import SlamObserver
from scslam.slam.outputs import keyframes_json, loops_json, write_trajectories
from scslam.slam.settings import (
    loop_closure_config,
    pose_graph_config,
    refine_config,
    tracker_config,
    tsdf_config,
)
from scslam.slam.system import SlamSystem, Solution
from scslam.slam.timing import StageTimer


@dataclass(frozen=True)
class FramePose:
    """What is known of one frame as soon as the tracker has placed it.

    Attributes:
        index: the frame's position in the stream (0, 1, ...).
        t: its time in seconds.
        T_world_cam: ``(4, 4)`` float64 the tracker's pose (world = the first frame): PoseNet's,
            refined where the tracker refined it; the chain the pose graph is built on. Later
            corrections (loop closures, the final solve) are in :meth:`Slam.poses` and
            :meth:`Slam.finish`.
        T_world_posenet: ``(4, 4)`` PoseNet's own frame-to-frame chain (the paper's odometry).
        keyframe: whether the frame became a keyframe (its depth: :meth:`Slam.keyframe_depth`).
        keyframe_id: the id of the keyframe the frame is tracked against (its own when ``keyframe``).
        refined: whether the tracker's refinement replaced PoseNet's motion of this frame.
    """

    index: int
    t: float
    T_world_cam: np.ndarray
    T_world_posenet: np.ndarray
    keyframe: bool
    keyframe_id: int
    refined: bool


def check_intrinsics(K: npt.ArrayLike) -> np.ndarray:
    """``K`` as a ``(3, 3)`` float64 array with finite entries and positive focal lengths.

    Raises:
        SlamInputError: anything else.
    """
    try:
        out = np.array(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise SlamInputError(f"K: expected a 3x3 intrinsics matrix, got {type(K).__name__}") from None
    if out.shape != (3, 3):
        raise SlamInputError(f"K: expected a 3x3 intrinsics matrix, got shape {out.shape}")
    if not np.all(np.isfinite(out)) or out[0, 0] <= 0 or out[1, 1] <= 0:
        raise SlamInputError(f"K: expected finite entries and positive focal lengths, got {out.tolist()}")
    return out


def _check_size(size: Any) -> tuple[int, int] | None:
    """``size`` as ``(W, H)`` positive integers, or None; SlamInputError for anything else."""
    if size is None:
        return None
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise SlamInputError(f"size: expected (width, height), got {size!r}") from None
    if w < 1 or h < 1:
        raise SlamInputError(f"size: expected a positive (width, height), got {size!r}")
    return w, h


@dataclass
class _MapInputs:
    """What :class:`SlamResult` needs to fuse its map after the solve."""

    store: KeyframeStore
    K: np.ndarray
    image_size: tuple[int, int]
    config: TSDFConfig | None  # None: tsdf.enabled is off
    every: int
    max_blocks: int


@dataclass
class SlamResult(Solution):
    """What :meth:`Slam.finish` returns: the solved trajectory, and the map on demand.

    Attributes (besides :class:`~scslam.slam.system.Solution`'s ``f2f``, ``opt`` (both
    ``(N, 4, 4)`` float64 ``T_world_cam``), ``keyframes``, ``loops``, ``keyframe_poses``,
    ``keyframe_scales``, ``summary``):
        timestamps: ``(N,)`` float64 seconds of the frames tracked.
        warnings: one line each where the result rests on little or degenerate data (too few
            frames, frames nearly black or flat; :mod:`scslam.slam.data_checks`).
    """

    timestamps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    warnings: list[str] = field(default_factory=list)
    _inputs: _MapInputs | None = field(default=None, repr=False, compare=False)
    _map: InMemoryMap | None = field(default=None, repr=False, compare=False)

    def fused_map(self) -> InMemoryMap:
        """The TSDF map of the keyframes with the optimised poses, as arrays (fused once, then kept).

        Raises:
            ConfigError: ``tsdf.enabled`` is off, or there is no keyframe.
        """
        if self._map is None:
            inputs, config = self._map_inputs()
            self._map = build_map_in_memory(
                self.keyframes, inputs.store, self.keyframe_poses, self.keyframe_scales, inputs.K,
                inputs.image_size, config, inputs.every, inputs.max_blocks,
            )
        return self._map

    def mesh(self) -> Any:
        """The map's mesh: an ``open3d.geometry.TriangleMesh`` in the optimised world (run units)."""
        return self.fused_map().mesh()

    def point_cloud(self) -> Any:
        """The map's surface points: an ``open3d.geometry.PointCloud``."""
        return self.fused_map().point_cloud()

    def _map_inputs(self) -> tuple[_MapInputs, TSDFConfig]:
        """What the map is fused from, and its TSDF settings; ConfigError when there is no map."""
        inputs = self._inputs
        if not self.keyframes or inputs is None:
            raise ConfigError("no map: it needs at least one keyframe, and no frame was tracked")
        if inputs.config is None:
            raise ConfigError("tsdf.enabled: the map is off in this Slam's config")
        return inputs, inputs.config

    def save(self, folder: str | os.PathLike, overwrite: bool = False) -> dict[str, Path]:
        """Write the trajectories (``trajectory_{f2f,opt}.txt`` KITTI, ``.tum`` TUM),
        ``keyframes.json``, ``loops.json`` and, when the map is on, ``mesh.ply`` and
        ``cloud.ply``, each atomically.

        Args:
            folder: created when missing; refused when it is not empty unless ``overwrite``.

        Returns:
            label -> path of every file written.

        Raises:
            OutputError: the folder cannot be written, or holds files and not ``overwrite``.
        """
        out = prepare_run_dir(folder, overwrite=overwrite, overwrite_hint="save(..., overwrite=True)")
        written: dict[str, Path] = {}
        if len(self.f2f):
            written.update(write_trajectories(out, self, self.timestamps, None))
        written["keyframes"] = write_json(out / "keyframes.json", keyframes_json(self, self.timestamps))
        written["loops"] = write_json(out / "loops.json", loops_json(self.loops))
        if self.has_map:
            mesh, cloud = out / "mesh.ply", out / "cloud.ply"
            if self._map is not None:
                self._map.write(mesh, cloud)
            else:
                self.write_map(mesh, cloud)
            written["mesh"], written["cloud"] = mesh, cloud
        return written

    @property
    def has_map(self) -> bool:
        """The map is on (``tsdf.enabled``) and there are keyframes to fuse."""
        return self._inputs is not None and self._inputs.config is not None and bool(self.keyframes)

    def write_map(self, mesh_path: str | os.PathLike, cloud_path: str | os.PathLike,
                  cancel: Callable[[], bool] | None = None,
                  depth_for: Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None = None) -> MapSummary:
        """Fuse the map straight into ``mesh_path`` and ``cloud_path`` (binary PLY), submap by
        submap, without holding it in memory (:func:`~scslam.slam.mapping.build_map`); ``cancel``,
        asked before each keyframe, stops it with :class:`~scslam.slam.mapping.MapCancelled`;
        ``depth_for(id, image, depth)`` gives the depth to fuse instead of the keyframe's own."""
        inputs, config = self._map_inputs()
        return build_map(self.keyframes, inputs.store, self.keyframe_poses, self.keyframe_scales, inputs.K,
                         inputs.image_size, config, Path(mesh_path), Path(cloud_path), inputs.every,
                         inputs.max_blocks, cancel, depth_for)

    def keyframe_data(self, keyframe_id: int) -> tuple[np.ndarray, np.ndarray]:
        """A keyframe's stored ``(image (H, W, 3) uint8, depth (h, w) float32)``: the image at
        :attr:`map_intrinsics`' size, the depth in network units at the network's size."""
        inputs, _ = self._map_inputs()
        return inputs.store.load(keyframe_id)

    @property
    def map_intrinsics(self) -> tuple[np.ndarray, tuple[int, int]]:
        """``(K (3, 3), (W, H))`` of the keyframes' stored images."""
        inputs, _ = self._map_inputs()
        w, h = inputs.image_size
        return np.asarray(inputs.K, np.float64), (int(w), int(h))


class Slam:
    """Monocular SLAM on a stream of frames: :meth:`track` each, then :meth:`finish`.

    Owns the front end, the tracker, the loop detector and the pose graph
    (:class:`~scslam.slam.system.SlamSystem`). Keyframe images and depths stay in memory unless
    ``spill_dir`` is given. Use :meth:`from_weights` or :meth:`from_config`; the constructor
    takes a ready front end (e.g. a :class:`~scslam.slam.frontends.GroundTruthFrontEnd`). All
    three take the source of the networks, then ``K``, then keywords.

    Args:
        front_end: a :class:`~scslam.slam.frontends.FrontEnd`.
        K: ``(3, 3)`` intrinsics of the frames.
        config: settings (``tracker``, ``pose_graph``, ``loops``, ``tsdf``, ``runtime``); default
            :class:`scslam.config.Config` ().
        size: ``(W, H)`` the frames must have; None: whatever the first frame has.
        spill_dir: an existing folder to keep the keyframes in, one ``kf_<id>.npz`` each
            (default: in memory).
        timer: stage timer to count into (default: a new one, :attr:`timer`).
        observer: told of every frame, keyframe, loop, graph update and of the solve
            (:class:`~scslam.slam.observer.SlamObserver`, e.g. :class:`scslam.viz.RerunObserver`);
            started before the first frame, closed once by :meth:`finish`, :meth:`close` or the
            end of a ``with`` block (also after an error). None (the default) costs nothing.

    Raises:
        SlamInputError: ``K`` not a 3x3 intrinsics matrix, a bad ``size``.
        ConfigError: a bad config value. OutputError: ``spill_dir`` is not a folder.
    """

    def __init__(self, front_end: FrontEnd, K: npt.ArrayLike, *, config: Config | None = None,
                 size: tuple[int, int] | None = None, spill_dir: str | os.PathLike | None = None,
                 timer: StageTimer | None = None, observer: SlamObserver | None = None) -> None:
        self.K = check_intrinsics(K)
        self.size = _check_size(size)
        cfg = self.config = copy.deepcopy(config) if config is not None else Config()
        self.timer = timer if timer is not None else StageTimer()
        self.store = KeyframeStore(spill_dir)
        map_config = tsdf_config(cfg) if cfg.tsdf.enabled else None
        self._map_settings = (map_config, cfg.tsdf.every, cfg.tsdf.max_blocks)
        self.system = SlamSystem(
            self.K, front_end, tracker_config(cfg), pose_graph_config(cfg),
            loop_closure_config(cfg) if cfg.loops.enabled else None, self.store,
            online=cfg.pose_graph.online, descriptors=cfg.loops.descriptor == "encoder", timer=self.timer,
            background_loops=cfg.loops.background, trim_memory=cfg.runtime.trim_memory, refine=refine_config(cfg),
            observer=observer, retrieval="votes" if cfg.loops.descriptor == "orb" else "descriptor",
        )
        self.observer = observer
        self._timestamps: list[float] = []
        self._frame_stats = FrameStatistics()
        self._shape: tuple[int, ...] | None = None if self.size is None else (self.size[1], self.size[0], 3)
        self._state: Literal["open", "finished", "closed"] = "open"
        self._observer_started = self._observer_closed = False

    @classmethod
    def from_weights(cls, weights: str | os.PathLike, K: npt.ArrayLike, *, size: tuple[int, int] | None = None,
                     config: Config | None = None, device: str | None = None,
                     pose_weights: str | os.PathLike | None = None, spill_dir: str | os.PathLike | None = None,
                     timer: StageTimer | None = None, observer: SlamObserver | None = None) -> Slam:
        """A :class:`Slam` with the networks of a weights file.

        Args:
            weights: the weights file (DispResNet and PoseNet; ``pose_weights`` for a separate PoseNet).
            K: ``(3, 3)`` intrinsics of the frames.
            size: ``(W, H)`` of the frames; the networks run at the file's training size when it
                records one, else at this size.
            config: further settings (``run.weights`` and ``run.front_end`` are set from here).
            device: ``cpu``, ``cuda``... (default ``runtime.device`` of the config, ``auto``).
            spill_dir, timer, observer: as for the constructor.

        Raises:
            ConfigError: no such weights file. SlamInputError: a bad ``K`` or ``size``.
            CheckpointError: the file holds no usable networks.
        """
        cfg = copy.deepcopy(config) if config is not None else Config()
        cfg.run.weights, cfg.run.front_end = str(weights), "network"
        if pose_weights is not None:
            cfg.run.pose_weights = str(pose_weights)
        return cls.from_config(cfg, K, size=size, device=device, spill_dir=spill_dir, timer=timer, observer=observer)

    @classmethod
    def from_config(cls, config: Config, K: npt.ArrayLike, *, size: tuple[int, int] | None = None,
                    front_end: FrontEnd | None = None, device: str | None = None,
                    spill_dir: str | os.PathLike | None = None, timer: StageTimer | None = None,
                    observer: SlamObserver | None = None) -> Slam:
        """A :class:`Slam` with the settings of ``config`` and the network front end of
        ``run.weights`` (or the given ``front_end``); arguments as for :meth:`from_weights`."""
        K = check_intrinsics(K)
        size = _check_size(size)
        if front_end is None:
            if config.run.front_end != "network":
                raise ConfigError(f"run.front_end={config.run.front_end}: needs a data set's ground truth; "
                                  "pass front_end= or use scslam.run_slam")
            if device is None:
                from scslam.runtime import resolve_device

                device = resolve_device(config.runtime.device)
            front_end = network_front_end(config, size, device)
        return cls(front_end, K, config=config, size=size, spill_dir=spill_dir, timer=timer, observer=observer)

    # ------------------------------------------------------------------------------ streaming
    def track(self, image: np.ndarray, t: float | None = None, *,
              full_image: np.ndarray | None = None) -> list[FramePose]:
        """Track one frame.

        Args:
            image: ``(H, W, 3)`` uint8 RGB, the size of the first frame (and ``size``).
            t: its time in seconds (default: its index, 0, 1, ...), later than the frame
                before's (the rule of ``data.timestamps`` files).
            full_image: the same frame at the camera's own size, larger than ``image`` (which
                was resized from it; ``K`` stays ``image``'s): the epipolar and hybrid
                refinements and loop closure then work on it, as ``scslam run`` does.

        Returns:
            The :class:`FramePose` of every frame placed by this call, in order: PoseNet runs on
            windows of ``tracker.window`` frames, so a frame's pose comes with the frame that
            fills its window (up to ``window - 1`` frames late; ``tracker.window: 1`` for every
            frame at once) and most calls return an empty list; :meth:`flush` returns the rest.

        Raises:
            SlamInputError: not a numpy array, a wrong dtype or shape, a bad time (not a finite
                number, or not later than the time before); the frame is not tracked.
            SlamStateError: after :meth:`finish` or :meth:`close`.
        """
        index = len(self._timestamps)
        t = float(index) if t is None else t
        if full_image is not None:
            check_full_image(full_image, image, index)
        return self.add_frame(Frame(index, f"{index:06d}", image, t, self.K, full_image=full_image))

    def add_frame(self, frame: Frame, position: int | None = None) -> list[FramePose]:
        """Track a data set's :class:`~scslam.datasets.Frame` (its name and depth reach the front
        end: the ground-truth front end needs them); ``position``: its position in the sequence
        (default: the count of frames tracked). Returns and raises as :meth:`track`."""
        self._check_open("track", "for more frames")
        self._check_image(frame.image)
        t = checked_time(frame.timestamp, len(self._timestamps), self._timestamps[-1] if self._timestamps else None)
        if self.observer is not None and not self._observer_started:
            self._observer_started = True
            h, w = frame.image.shape[:2]
            self.observer.start(self.K, self.size or (w, h), None, None)
        self._timestamps.append(t)  # first: Ctrl-C within add_frame may leave the frame tracked
        self._frame_stats.add(frame.image)
        return self._poses_of(self.system.add_frame(frame, position))

    def _poses_of(self, results: list[TrackResult]) -> list[FramePose]:
        sys_ = self.system
        return [FramePose(r.index, self._timestamps[r.index], sys_.tracked[r.index].copy(), sys_.f2f[r.index].copy(),
                          bool(r.is_keyframe), int(sys_.frame_keyframe[r.index]), bool(r.refined))
                for r in results]

    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` float64 the best pose known now of every frame placed so far: on the
        live pose graph's estimate of its keyframe (``pose_graph.online``), so frames move when a
        loop closes; without one, the tracker's chain. :meth:`finish` solves the graph in full."""
        return self.system.current_poses()

    def keyframe_depth(self, keyframe_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The image and depth map of a keyframe: ``(H, W, 3)`` uint8 RGB and ``(H', W')``
        float32 depth in the networks' units (the depth network's size), read back from disk
        when the keyframes spill.

        Raises:
            SlamStateError: no keyframe with that id (yet).
        """
        if keyframe_id not in self.store:
            raise SlamStateError(f"Slam.keyframe_depth: no keyframe {keyframe_id!r} "
                                 f"({len(self.system.keyframes)} keyframes so far)")
        return self.store.load(keyframe_id)

    def _check_open(self, method: str, hint: str = "") -> None:
        """SlamStateError when :meth:`finish` or :meth:`close` was called."""
        if self._state != "open":
            how = "finished" if self._state == "finished" else "closed (Slam.close, or the end of its with block)"
            raise SlamStateError(f"Slam.{method}: this Slam is {how}" + (f"; start a new one {hint}" if hint else ""))

    def _check_image(self, image: Any) -> None:
        check_rgb(image, len(self._timestamps), self._shape)
        if self._shape is None:
            self._shape = image.shape

    def flush(self) -> list[FramePose]:
        """Track the frames still waiting in the tracker's window (:meth:`finish` does it);
        returns their :class:`FramePose` (none when no frame waits). Frames may follow.

        Raises:
            SlamStateError: after :meth:`finish` or :meth:`close`.
        """
        self._check_open("flush")
        return self._poses_of(self.system.flush())

    def finish(self, flush: bool = True) -> SlamResult:
        """Solve: batch-optimise the pose graph and place every frame; then close the observer.

        Args:
            flush: track the frames still in the tracker's window first; False (after an
                interruption) solves only the frames tracked so far.

        Returns:
            A :class:`SlamResult`; its map is fused when asked for (:meth:`SlamResult.mesh`,
            :meth:`SlamResult.save`).

        Raises:
            SlamStateError: finished already (or closed).
        """
        if self._state == "finished":
            raise SlamStateError("Slam.finish: called twice; the first call's result holds everything")
        self._check_open("finish")
        try:
            try:
                if flush:
                    self.flush()
                self._state = "finished"
                sol = self.system.solve()
            finally:
                self._state = "finished"
                self.system.close()
            result = self._result(sol)
            if self.observer is not None:
                self.observer.solved(result)
        finally:
            self._close_observer()
        return result

    def _result(self, sol: Solution) -> SlamResult:
        """The solution with the frames' times, the data warnings and what the map needs."""
        config, every, max_blocks = self._map_settings
        size = self.size or (None if self._shape is None else (self._shape[1], self._shape[0]))
        inputs = None if size is None else _MapInputs(self.store, self.K, size, config, every, max_blocks)
        n = len(sol.f2f)
        stamps = np.asarray(self._timestamps[:n], dtype=np.float64)
        warnings = [w for w in (few_frames_warning(n), self._frame_stats.warning(n)) if w]
        return SlamResult(**vars(sol), timestamps=stamps, warnings=warnings, _inputs=inputs)

    def close(self) -> None:
        """Stop the background loop detector without solving (after an error) and close the
        observer; nothing can be tracked after it. A no-op after :meth:`finish` or a first close."""
        if self._state == "open":
            self._state = "closed"
        self.system.close()
        self._close_observer()

    def _close_observer(self) -> None:
        if self.observer is not None and not self._observer_closed:
            self._observer_closed = True
            self.observer.close()

    @property
    def num_frames(self) -> int:
        """Frames handed to :meth:`track` so far."""
        return len(self._timestamps)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
