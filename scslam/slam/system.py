"""The streaming SLAM system: frames in, one at a time; a solved trajectory out.

::

    frame ──► Tracker (PoseNet per window of frames, DispResNet per keyframe): the tracked chain
                 │ (PoseNet's f2f chain, refined where tracker.refine's refinement is taken)
                 │ keyframe: image + depth into the KeyframeStore
                 ├─► LoopDetector.add_keyframe (optionally on a thread) ──► verified loop edges
                 └─► PoseGraph, in keyframe order: odometry edges from the previous keyframe
                     (the tracked motion, and PoseNet's beside it where a refinement was
                     accepted, weighed by the refiner's acceptance share), loop edges, iSAM2 update
    solve(): batch GNC/LM over the keyframes, then every frame placed by its odometry relative
    to the (optimised) keyframes around it.

The frame-level state is two 4x4 poses and two integers per frame; the loop detector keeps only
ORB features and a descriptor per keyframe (found on the input's own frame, ``Frame.full_image``,
held only while the frame is in the tracker's window); keyframe images and depths are in the store (on disk
when it spills), so memory stays flat on long sequences.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.loop_closure import LoopCandidate, LoopClosureConfig, LoopDetector
from backend.pose_graph import OptimizationSummary, PoseGraph, PoseGraphConfig
from backend.pose_graph_odometry import OdometryWeights
from frontend.align import AlignConfig
from frontend.epipolar import EpipolarConfig, EpipolarRefiner, HybridRefiner
from frontend.geometry import scale_intrinsics
from frontend.tracker import Tracker, TrackerConfig, TrackResult
from scslam.datasets import Frame
from scslam.slam import threads
from scslam.slam.frontends import FrontEnd
from scslam.slam.keyframes import KeyframeRecord, KeyframeStore
from scslam.slam.observer import SlamObserver
from scslam.slam.settings import make_refiner, uses_full_size
from scslam.slam.timing import StageTimer

#: Keyframes whose loop detection may still be running on the background thread; the frame loop
#: waits when more are outstanding (each holds its image and depth until it is done).
LOOP_BACKLOG = 4


@dataclass
class LoopRecord:
    """A verified loop candidate between keyframes ``i`` (older) and ``j``."""

    candidate: LoopCandidate
    frame_i: int
    frame_j: int
    gnc_weight: float | None = None

    @property
    def used(self) -> bool:
        """Accepted by verification and not rejected by GNC."""
        return self.candidate.accepted and (self.gnc_weight is None or self.gnc_weight >= 0.5)

    def to_dict(self) -> dict:
        c = self.candidate

        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "i": c.i, "j": c.j, "frame_i": self.frame_i, "frame_j": self.frame_j,
            "score": num(c.score), "matches": c.matches, "inliers": c.inliers,
            "inlier_ratio": num(c.inlier_ratio), "depth_consistency": num(c.depth_consistency),
            "position_sigma": num(c.position_sigma), "drift": num(c.drift), "baseline": num(c.baseline),
            "rotation_gap_deg": num(c.rotation_gap_deg), "parallax_deg": num(c.parallax_deg),
            "reverse": c.reverse or None,
            "scale_i_j": num(c.scale_i_j), "accepted": c.accepted, "reason": c.reason,
            "gnc_weight": self.gnc_weight, "used": self.used,
            "T_i_j": None if c.T_i_j is None else np.asarray(c.T_i_j).round(9).tolist(),
        }


@dataclass
class Solution:
    """The frames tracked, solved.

    Attributes:
        f2f, opt: ``(N, 4, 4)`` frame-to-frame and optimised ``T_world_cam``. ``f2f`` is
            PoseNet's chain (the paper's visual odometry) also under ``tracker.refine``, whose
            refined poses go into the graph and so into ``opt``.
        keyframes, loops: the keyframe and loop records of those frames.
        keyframe_poses, keyframe_scales: optimised ``T_world_kf`` and Sim(3) scale by id.
        summary: the solver's :class:`backend.pose_graph.OptimizationSummary` (None: nothing solved).
    """

    f2f: np.ndarray
    opt: np.ndarray
    keyframes: list[KeyframeRecord]
    loops: list[LoopRecord]
    keyframe_poses: dict[int, np.ndarray]
    keyframe_scales: dict[int, float]
    summary: OptimizationSummary | None


def _loop_pose(candidate: LoopCandidate) -> np.ndarray:
    """An accepted loop candidate's ``T_i_j`` (verification sets it whenever it accepts)."""
    if candidate.T_i_j is None:
        raise RuntimeError(f"loop {candidate.i}-{candidate.j}: accepted without a pose")
    return candidate.T_i_j


def place_frame(T_world_kf: np.ndarray, T_kf_f: np.ndarray, scale: float) -> np.ndarray:
    """A frame's ``T_world_cam`` from a keyframe's: ``T_world_kf @ [R_kf_f, scale * t_kf_f]``
    (all ``(4, 4)``; ``scale`` the keyframe's Sim(3) scale, 1 for SE(3) graphs)."""
    T = T_kf_f.copy()
    T[:3, 3] *= scale
    return T_world_kf @ T


def interpolate_pose(A: np.ndarray, B: np.ndarray, w: float) -> np.ndarray:
    """The rigid ``(4, 4)`` transform a fraction ``w`` of the way from ``A`` to ``B``
    (translation linearly, rotation along the geodesic)."""
    import cv2

    rvec = cv2.Rodrigues(np.ascontiguousarray(A[:3, :3].T @ B[:3, :3]))[0]
    out = np.eye(4)
    out[:3, :3] = A[:3, :3] @ cv2.Rodrigues(w * rvec)[0]
    out[:3, 3] = (1.0 - w) * A[:3, 3] + w * B[:3, 3]
    return out


class SlamSystem:
    """Streaming SLAM: :meth:`add_frame` per frame, :meth:`flush`, then :meth:`solve`; :meth:`close`.

    (:class:`scslam.Slam` wraps this with checked input and a result object.)

    Args:
        K: ``(3, 3)`` intrinsics of the frames.
        front_end: a :class:`FrontEnd`.
        tracker: tracker settings.
        graph: pose-graph settings.
        loops: loop-closure settings, or None to detect no loops.
        store: where keyframe images and depths are kept (default: a :class:`KeyframeStore` in
            memory); the loop detector spills its features beside a store on disk.
        online: run iSAM2 after every keyframe (else only the final batch solve).
        descriptors: hand the front end's descriptors to the loop detector (else thumbnails).
        retrieval: how the loop detector ranks candidates, ``"descriptor"`` (the global
            descriptor) or ``"votes"`` (its keyframes' ORB features; :class:`backend.loop_closure.LoopDetector`).
        timer: stage timer shared with the caller.
        background_loops: detect loops on a background thread while the next frames are tracked.
            Each keyframe enters the pose graph (odometry, its loops, the iSAM2 update) once its
            detection is done, in keyframe order, so the results equal those of a run without it.
            Call :meth:`close` when done.
        trim_memory: return freed heap memory to the system every 32 frames, after a window
            (:func:`scslam.slam.threads.window_trimmer`), so the RSS does not creep up on long runs.
        refine: the tracker's pose refinement (:func:`scslam.slam.settings.refine_config`).
        observer: told of every frame, keyframe, loop and graph update
            (:class:`~scslam.slam.observer.SlamObserver`); None (the default) costs nothing.
    """

    def __init__(
        self, K: np.ndarray, front_end: FrontEnd, tracker: TrackerConfig, graph: PoseGraphConfig,
        loops: LoopClosureConfig | None, store: KeyframeStore | None = None, online: bool = True,
        descriptors: bool = False, timer: StageTimer | None = None, background_loops: bool = False,
        trim_memory: bool = False, refine: AlignConfig | EpipolarConfig | tuple[AlignConfig, EpipolarConfig] | None = None,
        observer: SlamObserver | None = None, retrieval: str = "descriptor",
    ):
        self.K = np.asarray(K, dtype=np.float64)
        self.front_end = front_end
        self.timer = timer if timer is not None else StageTimer()
        self.store = store if store is not None else KeyframeStore()
        sequence_fn = getattr(front_end, "pose_sequence_fn", None)
        self.aligner = make_refiner(self.K, refine)
        self.observer = observer
        self._stamps: dict[int, float] = {}  # frame times, kept for the observer only
        self._residuals: dict[int, tuple[str, float]] = {}  # id(image) -> refinement cost, for the observer
        wrap = self.timer.wrap
        refine_fn = None if self.aligner is None else wrap(("refine",), self.aligner.refine)
        if refine_fn is not None and observer is not None:
            refine_fn = self._residual_recorder(
                refine_fn, "sampson_distance_px" if isinstance(refine, EpipolarConfig) else "photometric_residual")
        self.tracker = Tracker(
            tracker, wrap(("networks", "pose_net"), front_end.pose_fn),
            wrap(("networks", "depth_net"), front_end.depth_fn),
            None if sequence_fn is None else wrap(("networks", "pose_net"), sequence_fn),
            refine_fn,
            refine_full=uses_full_size(refine),
        )
        self.graph_config = graph
        self.graph = PoseGraph(graph)
        # the detector's per-keyframe features live on disk beside spilled keyframes
        self.detector = (LoopDetector(self.K, loops, spill_dir=self.store.loop_feature_dir, retrieval=retrieval)
                         if loops is not None else None)
        self._loop_worker = (
            ThreadPoolExecutor(1, thread_name_prefix="scslam-loops")
            if self.detector is not None and background_loops else None
        )
        # Keyframes not yet in the pose graph, oldest first, with their loop candidates (or the
        # Future of them while the background detector works on them).
        self._waiting: deque[tuple[KeyframeRecord, Future | list[LoopCandidate]]] = deque()
        self._graph_tail: KeyframeRecord | None = None  # newest keyframe in the live graph
        self._trim = threads.window_trimmer(tracker.window) if trim_memory else None
        self.online = online
        self.online_error: str | None = None
        self.descriptors = descriptors
        self.f2f: list[np.ndarray] = []  # PoseNet's chain: the paper's visual odometry
        self.tracked: list[np.ndarray] = []  # what the graph is built on: the refined chain with a refiner
        self.frame_keyframe: list[int] = []
        self.T_kf_frame: list[np.ndarray] = []
        self.keyframes: list[KeyframeRecord] = []
        self.loops: list[LoopRecord] = []
        self.fallbacks: list[tuple[int, str]] = []
        self._images: dict[int, np.ndarray] = {}
        self._full_images: dict[int, np.ndarray] = {}  # Frame.full_image of frames in the tracker's window
        self._kf_frame: dict[int, int] = {}
        # The odometry edges from the previous keyframe, by keyframe id, weighed when the keyframe
        # is tracked (the refiner's recent acceptance share is known then), for the live graph
        # and a rebuilt one alike.
        self._weights = OdometryWeights(graph)
        self._kf_edges: dict[int, list[tuple[np.ndarray, np.ndarray, float]]] = {}
        self._kf_posenet: np.ndarray | None = None  # PoseNet's pose of the newest keyframe
        self._span_refined = False  # a refinement accepted since the newest keyframe
        self._count = 0

    # -------------------------------------------------------------------------------- tracking
    def add_frame(self, frame: Frame, position: int | None = None) -> list[TrackResult]:
        """Track one frame (``frame.image``: ``(H, W, 3)`` uint8 RGB).

        ``position``: the frame's position in the sequence, handed to the front end's
        ``register`` (default: the count of frames added, the same when no frame was skipped).

        Returns:
            The tracker's results of the frames whose pose became known with this frame (those
            of a window of frames when it is full, else none), in frame order.
        """
        index = self._count
        self.front_end.register(index if position is None else position, frame)
        self._images[index] = frame.image
        if frame.full_image is not None and self.detector is not None:
            self._full_images[index] = frame.full_image  # until tracked: kept only for keyframes
        if self.observer is not None:
            self._stamps[index] = float(frame.timestamp)
        self._count += 1
        if index == 0 and isinstance(self.aligner, (EpipolarRefiner, HybridRefiner)):  # K is of the read size
            self.aligner.use_read_size(frame.image.shape[1], frame.image.shape[0])
        with self.timer.stage("tracker", minus="networks"):
            results = self.tracker.track(frame.image, frame.full_image)
        for r in results:
            self._consume(r)
        if results and self._trim is not None:  # a window was processed: its buffers are free
            with self.timer.stage("memory"):
                self._trim()
        return results

    def flush(self) -> list[TrackResult]:
        """Track the frames still waiting in the tracker's window and put every keyframe into
        the pose graph (waiting for the background loop detector); returns their results."""
        with self.timer.stage("tracker", minus="networks"):
            results = self.tracker.finish()
        for r in results:
            self._consume(r)
        self._enter_graph(keep=0)
        return results

    def close(self) -> None:
        """Stop the background loop detector (waits for the keyframe it works on)."""
        if self._loop_worker is not None:
            self._loop_worker.shutdown(wait=True, cancel_futures=True)

    @property
    def num_tracked(self) -> int:
        return len(self.f2f)

    def current_poses(self) -> np.ndarray:
        """``(N, 4, 4)`` the best pose known now of every frame tracked: a frame whose keyframe
        is in the live (iSAM2) graph sits on that keyframe's estimate by its odometry from it
        (Sim(3) scale applied); a frame past the graph's newest keyframe (its loops still being
        detected) follows the tracked chain from there; without a live estimate (``online`` off, or
        before the first update), the tracked chain itself. After a loop closure the frames before
        it move with their keyframes."""
        poses = np.asarray(self.tracked, dtype=np.float64).reshape(-1, 4, 4).copy()
        estimate = self.graph.estimate if self.online and self.online_error is None else {}
        if not estimate:
            return poses
        scales = self.graph.scales()
        frame_of = {k.id: k for k in self.keyframes}
        anchor = None  # newest keyframe in the estimate at or before the frame's keyframe
        for f, kf_id in enumerate(self.frame_keyframe):
            if kf_id in estimate:
                anchor = kf_id
            if anchor is None:
                continue
            rel = np.linalg.inv(frame_of[anchor].T_world_tracked) @ poses[f]
            rel[:3, 3] *= scales.get(anchor, 1.0)
            poses[f] = estimate[anchor] @ rel
        return poses

    def _consume(self, r: TrackResult) -> None:
        image = self._images.pop(r.index)
        full = self._full_images.pop(r.index, None)
        T_world_posenet = r.T_world_cam if r.T_world_posenet is None else r.T_world_posenet  # PoseNet's own chain
        if self.observer is not None:  # first: the keyframe, its loops and the update follow at its time
            self.observer.frame(r.index, self._stamps.pop(r.index, float(r.index)), image, r.T_world_cam,
                                T_world_posenet=T_world_posenet, keyframe=r.is_keyframe,
                                residual=self._residuals.pop(id(image), None))
        self._weights.add_frame(r.refine_outcome)
        self._span_refined = self._span_refined or r.refined
        if r.is_keyframe:
            if self.keyframes:
                prev = self.keyframes[-1]
                self._kf_edges[r.keyframe_id] = self._weights.edges(
                    np.linalg.inv(prev.T_world_tracked) @ r.T_world_cam,
                    None if self._kf_posenet is None else np.linalg.inv(self._kf_posenet) @ T_world_posenet,
                    self._span_refined)
            self._kf_posenet, self._span_refined = T_world_posenet, False
            self._add_keyframe(r, image, full)
        kf = self.keyframes[-1]
        self.T_kf_frame.append(np.linalg.inv(kf.T_world_tracked) @ r.T_world_cam)
        self.frame_keyframe.append(kf.id)
        self.f2f.append(T_world_posenet)
        self.tracked.append(r.T_world_cam)
        self.fallbacks.extend((r.index, what) for what in r.fallback)

    def _residual_recorder(self, refine_fn: Callable[..., Any], name: str) -> Callable[..., Any]:
        """``refine_fn`` that also keeps each result's cost of the pose it keeps (``cost_after``
        when accepted, else ``cost_before``) by the image refined, as ``(name, cost)`` for the
        observer's frame event."""
        def refine(kf_key: Any, kf_image: np.ndarray, kf_depth: np.ndarray, cur_image: np.ndarray,
                   T_cur_kf: np.ndarray, **full: Any) -> Any:
            out = refine_fn(kf_key, kf_image, kf_depth, cur_image, T_cur_kf, **full)
            cost = getattr(out, "cost_after" if out.accepted else "cost_before", None)
            if cost is not None and math.isfinite(cost):  # hybrid: the epipolar pose where it was taken
                what = "sampson_distance_px" if getattr(self.aligner, "last_epipolar", False) else name
                self._residuals[id(cur_image)] = (what, float(cost))
            return out

        return refine

    def _add_keyframe(self, r: TrackResult, image: np.ndarray, full: np.ndarray | None = None) -> None:
        depth = np.asarray(r.depth, dtype=np.float32)
        valid = depth[np.isfinite(depth) & (depth > 0)]
        with self.timer.stage("write"):
            path = self.store.put(r.keyframe_id, image, depth)
        kf = KeyframeRecord(r.keyframe_id, r.index, r.T_world_cam.copy(),
                            float(np.median(valid)) if valid.size else math.nan, tuple(r.fallback), path)
        self.keyframes.append(kf)
        self._kf_frame[kf.id] = kf.frame
        if self.observer is not None:
            self.observer.keyframe(kf.id, kf.frame, image, depth, kf.T_world_tracked)
        candidates: Future | list[LoopCandidate] = []
        if self.detector is not None:
            desc = r.descriptor if self.descriptors else None
            # loops are matched on the input's own frame (Frame.full_image) when there is one:
            # ORB finds several times more features there than on the networks' frame
            seen, K = (image, None) if full is None else (full, self._full_K(image, full))
            if self._loop_worker is not None:
                candidates = self._loop_worker.submit(self._detect, kf.id, seen, depth, desc, kf.T_world_tracked, K)
            else:
                with self.timer.stage("loops"):
                    candidates = self._detect(kf.id, seen, depth, desc, kf.T_world_tracked, K)
        self._waiting.append((kf, candidates))
        self._enter_graph(keep=LOOP_BACKLOG)

    def _full_K(self, image: np.ndarray, full: np.ndarray) -> np.ndarray:
        """The intrinsics of ``full``, the frame ``image`` (of intrinsics ``self.K``) was resized from."""
        (h, w), (H, W) = image.shape[:2], full.shape[:2]
        return np.asarray(scale_intrinsics(self.K, W / w, H / h))

    def _detect(self, kf_id: int, image: np.ndarray, depth: np.ndarray, desc: np.ndarray | None,
                pose: np.ndarray, K: np.ndarray | None = None) -> list[LoopCandidate]:
        assert self.detector is not None  # called only with loop closure on
        with self.timer.stage("loops_work"):
            full = {} if K is None else {"K": K}  # the intrinsics of a full-size keyframe image
            return self.detector.add_keyframe(kf_id, image, depth, desc, pose=pose, **full)

    def _enter_graph(self, keep: int) -> None:
        """Put the waiting keyframes whose loops are known into the pose graph, in order: odometry
        edge from the previous keyframe, accepted loop edges, iSAM2 update. Waits for the
        background detector while more than ``keep`` keyframes wait."""
        while self._waiting:
            kf, candidates = self._waiting[0]
            if isinstance(candidates, Future):
                if len(self._waiting) <= keep and not candidates.done():
                    return
                with self.timer.stage("loops"):
                    candidates = candidates.result()
            self._waiting.popleft()
            for c in candidates:
                self.loops.append(LoopRecord(c, self._kf_frame[c.i], kf.frame))
                if self.observer is not None:
                    self.observer.loop(self.loops[-1])
            with self.timer.stage("graph"):
                self._add_to_graph(kf, candidates)

    def _add_to_graph(self, kf: KeyframeRecord, candidates: list[LoopCandidate]) -> None:
        self.graph.add_keyframe(kf.id, kf.T_world_tracked)
        prev, self._graph_tail = self._graph_tail, kf
        if prev is not None:
            for T, sigmas, scale_sigma in self._odometry_edges(prev, kf):
                self.graph.add_odometry(prev.id, kf.id, T, sigmas, scale_sigma)
        for c in candidates:
            if c.accepted:
                self.graph.add_loop(c.i, c.j, _loop_pose(c), scale=c.scale_i_j or 1.0)
        if self.online and self.online_error is None:
            try:
                self.graph.update()
            except RuntimeError as exc:  # gtsam's indeterminant systems: fall back to the batch solve
                self.online_error = f"iSAM2 failed at keyframe {kf.id}: {exc}".splitlines()[0]
            else:
                if self.observer is not None:
                    self.observer.graph(self.graph.estimate)

    def _odometry_edges(self, prev: KeyframeRecord, kf: KeyframeRecord) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """The odometry edges from ``prev`` to ``kf`` (its predecessor): the tracked (refined)
        motion, and where a refinement was accepted between them PoseNet's own motion beside it,
        weighed by the refiner's recent acceptance share (:mod:`backend.pose_graph_odometry`)."""
        edges = self._kf_edges.get(kf.id)
        if edges is None:  # not weighed when tracked: the tracked motion alone
            c = self.graph_config
            edges = [(np.linalg.inv(prev.T_world_tracked) @ kf.T_world_tracked, np.asarray(c.odometry_sigmas), c.odometry_scale_sigma)]
        return edges

    # --------------------------------------------------------------------------------- solving
    def _graph_for(self, keyframes: list[KeyframeRecord], loops: list[LoopRecord]) -> PoseGraph:
        """The live graph when it holds exactly these keyframes and loops, else a new one built
        from them (Ctrl-C may have struck between two updates of the live graph)."""
        g = self.graph
        accepted = [r.candidate for r in loops if r.candidate.accepted]
        odometry = [(a, b, self._odometry_edges(a, b)) for a, b in itertools.pairwise(keyframes)]
        if (g.keyframes == [k.id for k in keyframes] and g.num_odometry == sum(len(e) for _, _, e in odometry)
                and g.num_loops == len(accepted)):
            return g
        graph = PoseGraph(self.graph_config)
        for k in keyframes:
            graph.add_keyframe(k.id, k.T_world_tracked)
        for a, b, edges in odometry:
            for T, sigmas, scale_sigma in edges:
                graph.add_odometry(a.id, b.id, T, sigmas, scale_sigma)
        for c in accepted:
            graph.add_loop(c.i, c.j, _loop_pose(c), scale=c.scale_i_j or 1.0)
        return graph

    def solve(self) -> Solution:
        """Batch-optimise the keyframe graph and place every tracked frame.

        A frame is placed by its odometry relative to the keyframes around it: from the one
        before, ``T_world_a @ [R_a_f, s_a t_a_f]`` (``s_a`` the keyframe's Sim(3) scale, 1 for
        SE(3) graphs), and likewise from the next one; the two placements are blended by the
        frame's position between the keyframes (translation linearly, rotation along the
        geodesic), so the trajectory has no jumps where the keyframes were corrected.

        Returns:
            A :class:`Solution` for the frames tracked so far.
        """
        # After an interruption some keyframes may still wait for their loops: record them; the
        # live graph then lacks those keyframes and is rebuilt by _graph_for.
        with self.timer.stage("loops"):
            while self._waiting:
                kf, candidates = self._waiting.popleft()
                if isinstance(candidates, Future):
                    candidates = candidates.result()
                self.loops.extend(LoopRecord(c, self._kf_frame[c.i], kf.frame) for c in candidates)
        with self.timer.stage("graph"):
            return self._solve()

    def _solve(self) -> Solution:
        n = len(self.f2f)
        keyframes = [k for k in self.keyframes if k.frame < n]
        loops = [r for r in self.loops if r.frame_j < n]
        if not keyframes:
            return Solution(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), [], [], {}, {}, None)
        self.graph = self._graph_for(keyframes, loops)
        poses = self.graph.optimize()
        scales = self.graph.scales()
        summary = self.graph.summary
        weights = dict(summary.loop_weights) if summary is not None else {}
        for r in loops:
            if r.candidate.accepted:
                r.gnc_weight = weights.get((r.candidate.i, r.candidate.j))
        f2f, tracked = np.stack(self.f2f), np.stack(self.tracked)
        opt = np.empty((n, 4, 4))
        frame_of = {k.id: k.frame for k in keyframes}
        next_kf = {a.id: b for a, b in itertools.pairwise(keyframes)}
        for f in range(n):
            kf = self.frame_keyframe[f]
            opt[f] = place_frame(poses[kf], self.T_kf_frame[f], scales.get(kf, 1.0))
            b = next_kf.get(kf)
            if b is not None and f != frame_of[kf]:
                from_b = place_frame(poses[b.id], np.linalg.inv(b.T_world_tracked) @ tracked[f], scales.get(b.id, 1.0))
                w = (f - frame_of[kf]) / (b.frame - frame_of[kf])
                opt[f] = interpolate_pose(opt[f], from_b, w)
        return Solution(
            f2f, opt, keyframes, loops, {k.id: poses[k.id] for k in keyframes},
            {k.id: float(scales.get(k.id, 1.0)) for k in keyframes}, summary,
        )
