"""The SLAM system end to end: frames in, trajectories, keyframes, loops, a map and a report out.

This is the one module that wires :mod:`frontend` and :mod:`backend` together::

    frames (read ahead on a thread) ──► Tracker (PoseNet per window of frames, DispResNet per
               │                        keyframe)   frame-to-frame chain (f2f)
               │ keyframe: image + depth spilled to RUN/keyframes/*.npz
               ├─► LoopDetector.add_keyframe (on a thread) ──► verified loop edges
               └─► PoseGraph, in keyframe order: odometry edge from the previous keyframe
                   (composed f2f motion), loop edges, iSAM2 update; batch GNC/LM at the end
    after the solve: every frame placed by its odometry relative to its (optimised) keyframe,
    then the keyframes read back one at a time and fused into TSDF submaps (so loop closures
    correct the mesh too) ──► mesh.ply, cloud.ply; trajectories, JSON and the report.

Memory stays flat on long sequences: the frame-level state is two 4x4 poses and two integers per
frame; keyframe images and depths live on disk until the map is built; the loop detector keeps
only ORB features and a descriptor per keyframe; the map is fused in submaps of at most
``tsdf.max_blocks`` voxel blocks, each meshed into the PLY files when full; freed heap memory is
handed back after every window (``runtime.trim_memory``).

Front ends are small objects with ``pose_fn`` / ``depth_fn`` (see :class:`frontend.tracker.Tracker`)
and ``register(index, frame)``: :class:`NetworkFrontEnd` (a weights file) and
:class:`GroundTruthFrontEnd` (a dataset's ground-truth poses and depth, corrupted by seeded
odometry noise, for tests, demos and debugging the back end).

Typical use (what ``scslam run`` does)::

    cfg = resolve_run_config(load_config(files, overrides), sequence="09", kitti_root=root)
    result = run_slam(cfg, "runs/09", weights="model.pth", progress=callback)
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import dataclasses
import hashlib
import itertools
import math
import os
import queue
import re
import shutil
import sys
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, Self

import numpy as np

from backend.loop_closure import LoopCandidate, LoopClosureConfig, LoopDetector
from backend.mapping import PlyWriter, TSDFConfig, TSDFMap
from backend.pose_graph import PoseGraph, PoseGraphConfig
from frontend.align import AlignConfig, DirectAligner
from frontend.epipolar import EpipolarConfig, EpipolarRefiner
from frontend.geometry import scale_intrinsics
from frontend.tracker import Tracker, TrackerConfig, TrackResult
from scslam.config import Config, write_resolved_config
from scslam.datasets import Frame, Sequence, open_from_config
from scslam.datasets.base import resize_depth
from scslam.errors import ConfigError, DatasetError
from scslam.io import prepare_run_dir, write_json, write_with
from scslam.slam.settings import (  # noqa: F401 - moved there
    KITTI_ROOT_ENV,
    loop_closure_config,
    make_refiner,
    mesh_eval_settings,
    network_precision,
    pose_graph_config,
    refine_config,
    resolve_run_config,
    tracker_config,
    tsdf_config,
)
from scslam.trajectory import write_kitti_poses, write_tum

#: Subfolder of the keyframe spill where the loop detector keeps its per-keyframe features.
LOOP_FEATURE_DIR = "loop_features"
#: Folder of the run that holds the spilled keyframes while the run lasts.
KEYFRAME_DIR = "keyframes"
#: Stage names of :attr:`RunResult.timings`, in pipeline order: wall-clock seconds of the main
#: thread, so they add up to the run's time. ``read`` and ``loops`` count only the waits for the
#: background reader and loop detector (``runtime.prefetch``, ``loops.background``).
STAGES = ("setup", "read", "networks", "tracker", "memory", "loops", "graph", "map", "write", "report")
#: Further keys of :attr:`RunResult.timings`, not part of the sum: ``networks`` split into PoseNet
#: (``pose_net``) and DispResNet (``depth_net``), and the seconds the loop detector worked
#: (``loops_work``; on the background thread, overlapped with the rest, when ``loops.background``),
#: and the part of ``tracker`` spent on pose refinement (``refine``, ``tracker.refine``).
SUBSTAGES = ("pose_net", "depth_net", "loops_work", "refine")
#: Keyframes whose loop detection may still be running on the background thread; the frame loop
#: waits when more are outstanding (each holds its image and depth until it is done).
LOOP_BACKLOG = 4

Progress = Callable[[int, int | None], Any] | None


# ----------------------------------------------------------------------------------------------
# Configuration: CLI options onto the config, config sections onto the back-end dataclasses


# ----------------------------------------------------------------------------------------------
# Front ends


class FrontEnd(Protocol):
    """What the pipeline needs of a front end (see :class:`frontend.tracker.Tracker`)."""

    name: str

    def register(self, index: int, frame: Frame) -> None:
        """Called with every frame (``index`` = its position in the sequence) before it is tracked."""

    def pose_fn(self, tgt: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``tgt, ref: (B, H, W, 3) uint8`` -> ``T_ref_tgt: (B, 4, 4) float64``."""

    def depth_fn(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``(B, H, W, 3) uint8`` -> ``(depth (B, h, w) float32, descriptors (B, D) or None)``."""


class NetworkFrontEnd:
    """PoseNet and DispResNet of a weights file as the tracker's ``pose_fn`` / ``depth_fn``.

    Args:
        depth: a :class:`frontend.inference.DepthPredictor`.
        pose: a :class:`frontend.inference.PosePredictor`.
        descriptors: also return, per keyframe, the depth encoder's deepest feature map
            averaged over the image (``(B, C)``, C = 512 for ResNet-18) as the loop-retrieval
            descriptor; None when the depth network has no ResNet encoder.
    """

    name = "network"

    def __init__(self, depth, pose, descriptors: bool = False):
        self.depth, self.pose = depth, pose
        self._descriptors = bool(descriptors) and getattr(depth.model, "encoder", None) is not None
        self._features: list[Any] = []

    @classmethod
    def from_weights(
        cls, path: str | os.PathLike, device: Any = "cpu", size: tuple[int, int] | None = None,
        descriptors: bool = False, batch_size: int = 8, pose_path: str | os.PathLike | None = None,
        pose_bf16: bool | None = None, depth_bf16: bool | None = None,
    ) -> NetworkFrontEnd:
        """Load both networks of ``path`` (the pose network from ``pose_path`` when given, as
        SC-SfMLearner-Release ships two files) onto ``device``.

        The networks run at the file's training size (``meta`` width and height) when it gives
        one, else at ``size`` ``(W, H)``; ``pose_bf16`` / ``depth_bf16`` None follow
        :mod:`frontend.inference`'s defaults (see :func:`network_precision`).
        """
        from frontend.inference import DepthPredictor, PosePredictor

        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"run.weights: {path}: weights file not found")
        pose_path = Path(pose_path) if pose_path else path
        if not pose_path.is_file():
            raise ConfigError(f"run.pose_weights: {pose_path}: weights file not found")
        depth = DepthPredictor.from_weights(path, device=device, batch_size=batch_size, bf16=depth_bf16)
        if depth.meta.get("width") and depth.meta.get("height"):
            size = depth.size  # the depth network's training size drives both networks
        elif size is not None:
            depth = DepthPredictor(depth.model, size=size, mean=depth.mean, std=depth.std, batch_size=batch_size,
                                   bf16=depth_bf16)
        pose = PosePredictor.from_weights(pose_path, device=device, size=size, batch_size=batch_size, bf16=pose_bf16)
        return cls(depth, pose, descriptors=descriptors)

    def register(self, index: int, frame: Frame) -> None:
        pass

    def pose_fn(self, tgt: np.ndarray, ref: np.ndarray) -> np.ndarray:
        return self.pose.predict_matrix(tgt, ref)

    def pose_sequence_fn(self, images: np.ndarray) -> np.ndarray:
        """``(N, H, W, 3)`` consecutive frames -> ``T_{t+1}_t (N - 1, 4, 4)``, each frame prepared once."""
        return self.pose.predict_sequence(images)

    def depth_fn(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if not self._descriptors:
            return np.asarray(self.depth.predict(images), dtype=np.float32), None
        self._features = []
        # the module that runs may be a bf16 copy of depth.model (frontend.inference)
        handle = self.depth.runner().encoder.register_forward_hook(self._keep_features)
        try:
            depth = np.asarray(self.depth.predict(images), dtype=np.float32)
        finally:
            handle.remove()
        desc = np.concatenate(self._features, axis=0)
        self._features = []
        return depth, desc

    def _keep_features(self, module, inputs, outputs) -> None:
        deepest = outputs[-1] if isinstance(outputs, (list, tuple)) else outputs
        self._features.append(deepest.float().mean(dim=(2, 3)).cpu().numpy().astype(np.float32))


def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    k = w / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def drifting_odometry(
    gt: np.ndarray, seed: int, rotation_noise_deg: float = 0.08, translation_noise: float = 0.01,
    scale_drift: float = 2e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Chain ground-truth motion corrupted by seeded noise, as monocular odometry drifts.

    Each step's rotation gets ``N(0, rotation_noise_deg)`` per axis, its translation a relative
    error ``N(0, translation_noise)`` per axis and the current scale, a random walk with steps
    ``N(0, scale_drift)`` (relative).

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``.

    Returns:
        ``(poses (N, 4, 4), scales (N,))``: the drifting chain (starting at ``gt[0]``) and the
        scale of each frame (1 at frame 0; frame ``t``'s depth in chain units is ``scales[t]``
        times its metric depth).
    """
    gt = np.asarray(gt, dtype=np.float64)
    rng = np.random.default_rng(seed)
    out = np.empty_like(gt)
    out[0] = gt[0]
    scales = np.ones(len(gt))
    scale = 1.0
    for t in range(1, len(gt)):
        rel = np.linalg.inv(gt[t - 1]) @ gt[t]
        noisy = rel.copy()
        noisy[:3, :3] = rel[:3, :3] @ _rotvec_to_matrix(np.radians(rng.normal(0.0, rotation_noise_deg, 3)))
        scale *= 1.0 + rng.normal(0.0, scale_drift)
        noisy[:3, 3] = scale * rel[:3, 3] * (1.0 + rng.normal(0.0, translation_noise, 3))
        out[t] = out[t - 1] @ noisy
        scales[t] = scale
    return out, scales


def read_depth_png(path: Path, size: tuple[int, int] | None = None, png_scale: float = 256.0) -> np.ndarray:
    """A uint16 depth PNG (``metres * png_scale``, 0 = invalid) -> ``(H, W)`` float32 metres,
    resized to ``size = (W, H)`` by nearest neighbour when given."""
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
    if raw is None:
        if not path.is_file():
            raise DatasetError(f"{path}: ground-truth depth file not found")
        raise DatasetError(f"{path}: cannot decode the depth PNG")
    depth = raw.astype(np.float32) / np.float32(png_scale)
    return depth if size is None else resize_depth(depth, size)


def _digest(image: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16).digest()


class GroundTruthFrontEnd:
    """Ground-truth poses and depths as a front end, with seeded drift (:func:`drifting_odometry`).

    The tracker hands images, not indices, to ``pose_fn`` / ``depth_fn``; frames are recognised
    by a digest of their pixels, registered by :meth:`register` (byte-identical frames are taken
    to be the first of them). Depth comes from the frame (``Frame.depth``) or from
    ``depth_dir/<frame name>.png`` (uint16, metres * 256, as synthetic sequences write), scaled
    by the frame's drift scale so that depth and odometry share units.

    Args:
        gt_poses: ``(N, 4, 4)`` ``T_world_cam`` of the frames in run order.
        image_size: ``(W, H)`` of the frames (depth is resized to it).
        depth_dir: folder of depth PNGs, used for frames without ``Frame.depth``.
        seed, rotation_noise_deg, translation_noise, scale_drift: see :func:`drifting_odometry`.
    """

    name = "ground_truth"

    def __init__(
        self, gt_poses: np.ndarray, image_size: tuple[int, int], depth_dir: Path | None = None,
        seed: int = 0, rotation_noise_deg: float = 0.08, translation_noise: float = 0.01,
        scale_drift: float = 2e-4, cache: int = 256,
    ):
        self.poses, self.scales = drifting_odometry(
            gt_poses, seed, rotation_noise_deg, translation_noise, scale_drift
        )
        self.image_size = tuple(image_size)
        self.depth_dir = None if depth_dir is None else Path(depth_dir)
        self._index: OrderedDict[bytes, int] = OrderedDict()
        self._frames: OrderedDict[int, tuple[str, np.ndarray | None]] = OrderedDict()
        self._cache = int(cache)

    def register(self, index: int, frame: Frame) -> None:
        if not 0 <= index < len(self.poses):
            raise DatasetError(f"ground_truth front end: frame {index} has no ground-truth pose")
        self._index.setdefault(_digest(frame.image), index)
        self._frames[index] = (frame.name, frame.depth)
        while len(self._frames) > self._cache:
            self._frames.popitem(last=False)
        while len(self._index) > self._cache:
            self._index.popitem(last=False)

    def _lookup(self, image: np.ndarray) -> int:
        index = self._index.get(_digest(image))
        if index is None:
            raise DatasetError("ground_truth front end: an image was not registered (register every frame first)")
        return index

    def pose_fn(self, tgt: np.ndarray, ref: np.ndarray) -> np.ndarray:
        out = np.empty((len(tgt), 4, 4))
        for k, (a, b) in enumerate(zip(tgt, ref)):
            i, j = self._lookup(a), self._lookup(b)
            out[k] = np.linalg.inv(self.poses[j]) @ self.poses[i]  # T_ref_tgt
        return out

    def _depth(self, index: int) -> np.ndarray:
        name, depth = self._frames[index]
        if depth is None:
            if self.depth_dir is None:
                raise DatasetError(
                    f"ground_truth front end: frame {name} has no ground-truth depth (no depth folder)"
                )
            depth = read_depth_png(self.depth_dir / f"{name}.png", self.image_size)
        return np.asarray(depth, dtype=np.float32) * np.float32(self.scales[index])

    def depth_fn(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return np.stack([self._depth(self._lookup(img)) for img in images]), None


def build_front_end(cfg: Config, seq: Sequence, device: str = "cpu") -> FrontEnd:
    """The front end ``cfg.run.front_end`` names, for ``seq``.

    ``network`` loads ``cfg.run.weights``; ``ground_truth`` needs the sequence's ground-truth
    poses and depth (``Frame.depth``, or a ``depth_<camera>`` folder beside the KITTI-layout images,
    as :func:`scslam.synth.synthesize_sequence` writes).

    Raises:
        ConfigError: no weights file for ``network``.
        DatasetError: ``ground_truth`` on a sequence without ground truth.
    """
    if cfg.run.front_end == "network":
        if not cfg.run.weights:
            raise ConfigError(
                "run.weights: the network front end needs a weights file (--weights FILE or run.weights)"
            )
        size = seq.image_size
        pose_bf16, depth_bf16 = network_precision(cfg)
        return NetworkFrontEnd.from_weights(
            cfg.run.weights, device=device, size=size, descriptors=cfg.loops.descriptor == "encoder",
            batch_size=max(1, cfg.tracker.window), pose_path=cfg.run.pose_weights or None,
            pose_bf16=pose_bf16, depth_bf16=depth_bf16,
        )
    gt = seq.gt_poses
    if gt is None:
        raise DatasetError(f"run.front_end=ground_truth: {seq.name} has no ground-truth poses")
    depth_dir = None
    if cfg.data.kind == "kitti_odometry":
        from scslam.datasets.kitti_odometry import sequence_name

        depth_dir = Path(cfg.data.root) / "sequences" / sequence_name(cfg.data.sequence) / f"depth_{cfg.data.camera}"
        if not depth_dir.is_dir():
            raise DatasetError(
                f"{depth_dir}: folder not found (run.front_end=ground_truth needs ground-truth depth)"
            )
    r = cfg.run
    return GroundTruthFrontEnd(
        gt, seq.image_size, depth_dir, seed=cfg.runtime.seed, rotation_noise_deg=r.gt_rotation_noise_deg,
        translation_noise=r.gt_translation_noise, scale_drift=r.gt_scale_drift,
    )


# ----------------------------------------------------------------------------------------------
# The streaming system


@dataclass
class KeyframeRecord:
    """One keyframe: its id, its frame (position in the run), f2f pose and spill file."""

    id: int
    frame: int
    T_world_f2f: np.ndarray
    depth_median: float
    fallback: tuple[str, ...] = ()
    path: Path | None = None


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

        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "i": c.i, "j": c.j, "frame_i": self.frame_i, "frame_j": self.frame_j,
            "score": num(c.score), "matches": c.matches, "inliers": c.inliers,
            "inlier_ratio": num(c.inlier_ratio), "depth_consistency": num(c.depth_consistency),
            "position_sigma": num(c.position_sigma), "drift": num(c.drift),
            "scale_i_j": num(c.scale_i_j), "accepted": c.accepted, "reason": c.reason,
            "gnc_weight": self.gnc_weight, "used": self.used,
            "T_i_j": None if c.T_i_j is None else np.asarray(c.T_i_j).round(9).tolist(),
        }


class _Timer:
    def __init__(self) -> None:
        self.seconds = dict.fromkeys(STAGES + SUBSTAGES, 0.0)

    def wrap(self, stages: tuple[str, ...], fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                for stage in stages:
                    self.seconds[stage] += dt

        return timed


def heap_trimmer() -> Callable[[], Any] | None:
    """glibc's ``malloc_trim(0)``: hand the free pages of the C heap back to the system; None
    where the C library has none (not Linux, musl).

    Long runs interleave the networks' short-lived buffers with long-lived small allocations
    (loop-closure features, pose-graph factors), so freed heap pages stay resident and the RSS
    creeps up by ~80 kB per frame at 416x128; trimming after every window of frames keeps it flat
    for about 1 ms per frame.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: trim(0)


class Prefetcher:
    """Iterate ``source`` on a background thread, up to ``depth`` items ahead of the consumer.

    Frames are read and decoded (OpenCV and file reads release the GIL) while the networks run.
    Items come out in order; an exception raised by ``source`` is raised by ``next`` in the
    consumer's thread, after the items before it. :meth:`close` (also on leaving a ``with``
    block) stops the thread.

    Example::

        with Prefetcher(sequence, 16) as frames:
            for frame in frames:
                ...
    """

    _END = object()

    def __init__(self, source: Iterable, depth: int):
        if depth < 1:
            raise ConfigError(f"runtime.prefetch: expected 0 (off) or a positive number of frames, got {depth}")
        self._queue: queue.Queue = queue.Queue(maxsize=int(depth))
        self._stop = threading.Event()
        self._finished = False
        self._thread = threading.Thread(target=self._run, args=(source,), name="scslam-prefetch", daemon=True)
        self._thread.start()

    def _run(self, source: Iterable) -> None:
        try:
            for item in source:
                if not self._put((item, None)):
                    return
            self._put((self._END, None))
        except Exception as exc:  # noqa: BLE001 - any reading error is handed to the consumer, which raises it
            self._put((self._END, exc))

    def _put(self, entry: tuple) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(entry, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Iterator:
        return self

    def __next__(self):
        if self._finished:
            raise StopIteration
        item, exc = self._queue.get()
        if item is self._END:
            self._finished = True
            self._thread.join()
            if exc is not None:
                raise exc
            raise StopIteration
        return item

    def close(self) -> None:
        """Stop reading ahead and wait for the thread (it finishes the item it is reading)."""
        self._stop.set()
        self._finished = True
        while self._thread.is_alive():
            with contextlib.suppress(queue.Empty):
                self._queue.get(timeout=0.05)
        self._thread.join()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SlamSystem:
    """Streaming SLAM: :meth:`add_frame` per frame, :meth:`flush`, then :meth:`solve`.

    Args:
        K: ``(3, 3)`` intrinsics of the frames.
        front_end: a :class:`FrontEnd`.
        tracker: tracker settings.
        graph: pose-graph settings.
        loops: loop-closure settings, or None to detect no loops.
        online: run iSAM2 after every keyframe (else only the final batch solve).
        descriptors: hand the front end's descriptors to the loop detector (else thumbnails).
        spill_dir: existing folder where keyframe images and depths are written (npz).
        timer: stage timer shared with the caller.
        background_loops: detect loops on a background thread while the next frames are tracked.
            Each keyframe enters the pose graph (odometry, its loops, the iSAM2 update) once its
            detection is done, in keyframe order, so the results equal those of a run without it.
            Call :meth:`close` when done.
        trim_memory: return freed heap memory to the system after every window of frames
            (:func:`heap_trimmer`), so the RSS does not creep up on long runs.
    """

    def __init__(
        self, K: np.ndarray, front_end: FrontEnd, tracker: TrackerConfig, graph: PoseGraphConfig,
        loops: LoopClosureConfig | None, spill_dir: Path, online: bool = True,
        descriptors: bool = False, timer: _Timer | None = None, background_loops: bool = False,
        trim_memory: bool = False, refine: AlignConfig | EpipolarConfig | None = None,
    ):
        self.K = np.asarray(K, dtype=np.float64)
        self.front_end = front_end
        self.timer = timer if timer is not None else _Timer()
        sequence_fn = getattr(front_end, "pose_sequence_fn", None)
        self.aligner = make_refiner(self.K, refine)
        self.tracker = Tracker(
            tracker, self.timer.wrap(("networks", "pose_net"), front_end.pose_fn),
            self.timer.wrap(("networks", "depth_net"), front_end.depth_fn),
            None if sequence_fn is None else self.timer.wrap(("networks", "pose_net"), sequence_fn),
            None if self.aligner is None else self.timer.wrap(("refine",), self.aligner.refine),
        )
        self.graph_config = graph
        self.graph = PoseGraph(graph)
        # the detector's per-keyframe features live on disk beside the spilled keyframes
        self.detector = (LoopDetector(self.K, loops, spill_dir=Path(spill_dir) / LOOP_FEATURE_DIR)
                         if loops is not None else None)
        self._loop_worker = (
            ThreadPoolExecutor(1, thread_name_prefix="scslam-loops")
            if self.detector is not None and background_loops else None
        )
        # Keyframes not yet in the pose graph, oldest first, with their loop candidates (or the
        # Future of them while the background detector works on them).
        self._waiting: deque[tuple[KeyframeRecord, Future | list[LoopCandidate]]] = deque()
        self._graph_tail: KeyframeRecord | None = None  # newest keyframe in the live graph
        self._trim = heap_trimmer() if trim_memory else None
        self.online = online
        self.online_error: str | None = None
        self.descriptors = descriptors
        self.spill_dir = Path(spill_dir)
        self.f2f: list[np.ndarray] = []
        self.frame_keyframe: list[int] = []
        self.T_kf_frame: list[np.ndarray] = []
        self.keyframes: list[KeyframeRecord] = []
        self.loops: list[LoopRecord] = []
        self.fallbacks: list[tuple[int, str]] = []
        self._images: dict[int, np.ndarray] = {}
        self._kf_frame: dict[int, int] = {}
        self._count = 0

    # -------------------------------------------------------------------------------- tracking
    def add_frame(self, frame: Frame, position: int | None = None) -> None:
        """Track one frame (``frame.image``: ``(H, W, 3)`` uint8 RGB).

        ``position``: the frame's position in the sequence, handed to the front end's
        ``register`` (default: the count of frames added, the same when no frame was skipped).
        """
        index = self._count
        self.front_end.register(index if position is None else position, frame)
        self._images[index] = frame.image
        self._count += 1
        t0 = time.perf_counter()
        net0 = self.timer.seconds["networks"]
        results = self.tracker.track(frame.image)
        self.timer.seconds["tracker"] += time.perf_counter() - t0 - (self.timer.seconds["networks"] - net0)
        for r in results:
            self._consume(r)
        if results and self._trim is not None:  # a window was processed: its buffers are free
            t0 = time.perf_counter()
            self._trim()
            self.timer.seconds["memory"] += time.perf_counter() - t0

    def flush(self) -> None:
        """Track the frames still waiting in the tracker's window and put every keyframe into
        the pose graph (waiting for the background loop detector)."""
        t0 = time.perf_counter()
        net0 = self.timer.seconds["networks"]
        results = self.tracker.finish()
        self.timer.seconds["tracker"] += time.perf_counter() - t0 - (self.timer.seconds["networks"] - net0)
        for r in results:
            self._consume(r)
        self._enter_graph(keep=0)

    def close(self) -> None:
        """Stop the background loop detector (waits for the keyframe it works on)."""
        if self._loop_worker is not None:
            self._loop_worker.shutdown(wait=True, cancel_futures=True)

    @property
    def num_tracked(self) -> int:
        return len(self.f2f)

    def _consume(self, r: TrackResult) -> None:
        image = self._images.pop(r.index)
        if r.is_keyframe:
            self._add_keyframe(r, image)
        kf = self.keyframes[-1]
        self.T_kf_frame.append(np.linalg.inv(kf.T_world_f2f) @ r.T_world_cam)
        self.frame_keyframe.append(kf.id)
        self.f2f.append(r.T_world_cam)
        self.fallbacks.extend((r.index, what) for what in r.fallback)

    def _add_keyframe(self, r: TrackResult, image: np.ndarray) -> None:
        depth = np.asarray(r.depth, dtype=np.float32)
        valid = depth[np.isfinite(depth) & (depth > 0)]
        path = self.spill_dir / f"kf_{r.keyframe_id:06d}.npz"
        t0 = time.perf_counter()
        write_with(path, lambda tmp: np.savez(tmp, image=image, depth=depth))
        self.timer.seconds["write"] += time.perf_counter() - t0
        kf = KeyframeRecord(r.keyframe_id, r.index, r.T_world_cam.copy(),
                            float(np.median(valid)) if valid.size else math.nan, tuple(r.fallback), path)
        self.keyframes.append(kf)
        self._kf_frame[kf.id] = kf.frame
        candidates: Future | list[LoopCandidate] = []
        if self.detector is not None:
            desc = r.descriptor if self.descriptors else None
            if self._loop_worker is not None:
                candidates = self._loop_worker.submit(self._detect, kf.id, image, depth, desc, kf.T_world_f2f)
            else:
                t0 = time.perf_counter()
                candidates = self._detect(kf.id, image, depth, desc, kf.T_world_f2f)
                self.timer.seconds["loops"] += time.perf_counter() - t0
        self._waiting.append((kf, candidates))
        self._enter_graph(keep=LOOP_BACKLOG)

    def _detect(self, kf_id: int, image: np.ndarray, depth: np.ndarray, desc: np.ndarray | None,
                pose: np.ndarray) -> list:
        t0 = time.perf_counter()
        try:
            return self.detector.add_keyframe(kf_id, image, depth, desc, pose=pose)
        finally:
            self.timer.seconds["loops_work"] += time.perf_counter() - t0

    def _enter_graph(self, keep: int) -> None:
        """Put the waiting keyframes whose loops are known into the pose graph, in order: odometry
        edge from the previous keyframe, accepted loop edges, iSAM2 update. Waits for the
        background detector while more than ``keep`` keyframes wait."""
        while self._waiting:
            kf, candidates = self._waiting[0]
            if isinstance(candidates, Future):
                if len(self._waiting) <= keep and not candidates.done():
                    return
                t0 = time.perf_counter()
                candidates = candidates.result()
                self.timer.seconds["loops"] += time.perf_counter() - t0
            self._waiting.popleft()
            for c in candidates:
                self.loops.append(LoopRecord(c, self._kf_frame[c.i], kf.frame))
            t0 = time.perf_counter()
            self.graph.add_keyframe(kf.id, kf.T_world_f2f)
            prev, self._graph_tail = self._graph_tail, kf
            if prev is not None:
                self.graph.add_odometry(prev.id, kf.id, np.linalg.inv(prev.T_world_f2f) @ kf.T_world_f2f)
            for c in candidates:
                if c.accepted:
                    self.graph.add_loop(c.i, c.j, c.T_i_j, scale=c.scale_i_j or 1.0)
            if self.online and self.online_error is None:
                try:
                    self.graph.update()
                except RuntimeError as exc:  # gtsam's indeterminant systems: fall back to the batch solve
                    self.online_error = f"iSAM2 failed at keyframe {kf.id}: {exc}".splitlines()[0]
            self.timer.seconds["graph"] += time.perf_counter() - t0

    # --------------------------------------------------------------------------------- solving
    def _graph_for(self, keyframes: list[KeyframeRecord], loops: list[LoopRecord]) -> PoseGraph:
        """The live graph when it holds exactly these keyframes and loops, else a new one built
        from them (Ctrl-C may have struck between two updates of the live graph)."""
        g = self.graph
        accepted = [r.candidate for r in loops if r.candidate.accepted]
        if (g.keyframes == [k.id for k in keyframes] and g.num_odometry == len(keyframes) - 1
                and g.num_loops == len(accepted)):
            return g
        graph = PoseGraph(self.graph_config)
        for prev, k in zip([None] + keyframes[:-1], keyframes):
            graph.add_keyframe(k.id, k.T_world_f2f)
            if prev is not None:
                graph.add_odometry(prev.id, k.id, np.linalg.inv(prev.T_world_f2f) @ k.T_world_f2f)
        for c in accepted:
            graph.add_loop(c.i, c.j, c.T_i_j, scale=c.scale_i_j or 1.0)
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
        t0 = time.perf_counter()
        while self._waiting:
            kf, candidates = self._waiting.popleft()
            if isinstance(candidates, Future):
                candidates = candidates.result()
            self.loops.extend(LoopRecord(c, self._kf_frame[c.i], kf.frame) for c in candidates)
        self.timer.seconds["loops"] += time.perf_counter() - t0
        t0 = time.perf_counter()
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
        f2f = np.stack(self.f2f)
        opt = np.empty((n, 4, 4))
        frame_of = {k.id: k.frame for k in keyframes}
        next_kf = {a.id: b for a, b in itertools.pairwise(keyframes)}
        for f in range(n):
            kf = self.frame_keyframe[f]
            opt[f] = _place(poses[kf], self.T_kf_frame[f], scales.get(kf, 1.0))
            b = next_kf.get(kf)
            if b is not None and f != frame_of[kf]:
                from_b = _place(poses[b.id], np.linalg.inv(b.T_world_f2f) @ f2f[f], scales.get(b.id, 1.0))
                w = (f - frame_of[kf]) / (b.frame - frame_of[kf])
                opt[f] = _interpolate(opt[f], from_b, w)
        self.timer.seconds["graph"] += time.perf_counter() - t0
        return Solution(
            f2f, opt, keyframes, loops, {k.id: poses[k.id] for k in keyframes},
            {k.id: float(scales.get(k.id, 1.0)) for k in keyframes}, summary,
        )


def _place(T_world_kf: np.ndarray, T_kf_f: np.ndarray, scale: float) -> np.ndarray:
    """``T_world_kf @ [R_kf_f, scale * t_kf_f]``."""
    T = T_kf_f.copy()
    T[:3, 3] *= scale
    return T_world_kf @ T


def _interpolate(A: np.ndarray, B: np.ndarray, w: float) -> np.ndarray:
    """The rigid transform a fraction ``w`` of the way from ``A`` to ``B`` (translation linearly,
    rotation along the geodesic)."""
    import cv2

    rvec = cv2.Rodrigues(np.ascontiguousarray(A[:3, :3].T @ B[:3, :3]))[0]
    out = np.eye(4)
    out[:3, :3] = A[:3, :3] @ cv2.Rodrigues(w * rvec)[0]
    out[:3, 3] = (1.0 - w) * A[:3, 3] + w * B[:3, 3]
    return out


@dataclass
class Solution:
    """The frames tracked, solved.

    Attributes:
        f2f, opt: ``(N, 4, 4)`` frame-to-frame and optimised ``T_world_cam``.
        keyframes, loops: the keyframe and loop records of those frames.
        keyframe_poses, keyframe_scales: optimised ``T_world_kf`` and Sim(3) scale by id.
        summary: the solver's :class:`backend.pose_graph.OptimizationSummary`.
    """

    f2f: np.ndarray
    opt: np.ndarray
    keyframes: list[KeyframeRecord]
    loops: list[LoopRecord]
    keyframe_poses: dict[int, np.ndarray]
    keyframe_scales: dict[int, float]
    summary: Any


@dataclass
class MapSummary:
    """What :func:`build_map` fused and wrote: TSDF submaps, the voxel blocks of the largest,
    and the vertices, faces and points written."""

    submaps: int
    max_blocks: int
    vertices: int
    faces: int
    points: int
    depth_max: float | None = None  #: the fusion's depth cut-off (depth units), set by the first keyframe


def build_map(
    keyframes: list[KeyframeRecord], poses: Mapping[int, np.ndarray], scales: Mapping[int, float],
    K: np.ndarray, image_size: tuple[int, int], config: TSDFConfig, mesh_path: Path, cloud_path: Path,
    every: int = 1, max_blocks: int = 0,
) -> MapSummary:
    """Fuse the spilled keyframes into TSDF maps with the optimised poses and write the mesh
    and the point cloud (binary PLY).

    Keyframes are read back and fused one at a time, in order. With ``max_blocks``, a volume
    that holds that many voxel blocks is closed: its mesh and surface points are appended to
    the PLY files and fusion goes on in an empty volume of the same voxel size, so memory stays
    bounded however long the run. Places seen from two such submaps (where one ends and the
    next begins, or a revisit) then get a surface from each.

    Args:
        keyframes: records whose ``path`` holds ``image`` ``(H, W, 3)`` uint8 and ``depth``
            ``(h, w)`` float32 (any resolution; ``K`` is scaled to it).
        poses, scales: optimised ``T_world_kf`` (4, 4) and Sim(3) scale per keyframe id.
        K: ``(3, 3)`` intrinsics of the ``image_size = (W, H)`` images.
        mesh_path, cloud_path: the ``.ply`` files to write.
        every: fuse every ``every``-th keyframe.
        max_blocks: voxel blocks per submap (0: one volume for all keyframes).
    """
    W, H = image_size
    if max_blocks:
        config = dataclasses.replace(config, initial_blocks=int(max_blocks) + int(max_blocks) // 8)
    tsdf = TSDFMap(config)
    summary = MapSummary(0, 0, 0, 0, 0)
    with PlyWriter(mesh_path, faces=True) as mesh, PlyWriter(cloud_path) as cloud:

        def close_submap(tsdf: TSDFMap) -> None:
            m = tsdf.extract_mesh()
            mesh.add(m.vertices, m.colors, m.faces)
            points, colors = tsdf.extract_point_cloud()
            cloud.add(points, colors)
            summary.submaps += 1
            summary.max_blocks = max(summary.max_blocks, tsdf.num_blocks)
            if summary.depth_max is None:
                summary.depth_max = tsdf.depth_max

        for kf in keyframes[:: max(1, int(every))]:
            with np.load(kf.path) as data:
                image, depth = data["image"], data["depth"]
            h, w = depth.shape
            K_depth = K if (w, h) == (W, H) else scale_intrinsics(K, w / W, h / H)
            tsdf.integrate(image, depth, K_depth, poses[kf.id], scale=scales.get(kf.id, 1.0))
            if max_blocks and tsdf.num_blocks >= max_blocks:
                close_submap(tsdf)
                # the next submaps keep the first one's voxel size and depth range
                config = dataclasses.replace(config, voxel_size=tsdf.voxel_size, max_depth=tsdf.depth_max)
                tsdf = TSDFMap(config)
        if tsdf.num_integrated or not summary.submaps:
            close_submap(tsdf)
        summary.vertices, summary.faces, summary.points = mesh.num_vertices, mesh.num_faces, cloud.num_vertices
    return summary


# ----------------------------------------------------------------------------------------------
# The run


@dataclass
class RunResult:
    """What :func:`run_slam` did and wrote.

    Attributes:
        out_dir: the run folder.
        frames: frames tracked (all of the sequence unless ``interrupted``).
        total_frames: frames in the sequence.
        keyframes: keyframes.
        loops_verified / loops_accepted / loops_used: candidates verified, accepted by
            verification, and kept by the solver (GNC weight >= 0.5).
        interrupted: the run was stopped by Ctrl-C (KeyboardInterrupt); the trajectories of
            the frames tracked so far were written, the map and the report were not.
        skipped_frames: frames left out under ``data.on_bad_frame: skip``, as
            ``{"index": position in the sequence, "reason": message}``.
        outputs: label -> path of every file written.
        metrics: the contents of ``metrics.json``.
        table: frame-to-frame against optimised (:func:`scslam.evaluation.format_odometry_table`),
            or None without ground truth.
        timings: seconds per stage (:data:`STAGES`) and ``"total"``.
        fps: frames per second of the whole run.
    """

    out_dir: Path
    frames: int
    total_frames: int
    keyframes: int
    loops_verified: int
    loops_accepted: int
    loops_used: int
    interrupted: bool
    skipped_frames: list[dict] = field(default_factory=list)
    outputs: dict[str, Path] = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    table: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    fps: float = 0.0

    def stage_shares(self) -> dict[str, float]:
        """Fraction of the total time per stage."""
        total = self.timings.get("total", 0.0)
        return {s: (self.timings.get(s, 0.0) / total if total > 0 else 0.0) for s in STAGES}


def read_frames(seq: Sequence, on_bad_frame: str = "stop", skipped: list[dict] | None = None):
    """Yield ``(position, frame)`` for the frames of ``seq`` in order, one read at a time.

    A frame that cannot be read (corrupt or truncated image, another size than the first...:
    a :class:`DatasetError` of the reader) stops the iteration with that error when
    ``on_bad_frame`` is ``"stop"``; under ``"skip"`` it is left out and appended to ``skipped``
    as ``{"index": position, "reason": message}``.
    """
    if on_bad_frame not in ("stop", "skip"):
        raise ConfigError(f"data.on_bad_frame: expected stop or skip, got {on_bad_frame!r}")
    for i in range(len(seq)):
        try:
            frame = seq[i]
        except DatasetError as exc:
            if on_bad_frame == "stop":
                raise DatasetError(f"{exc} (frame {i} of {len(seq)})") from None
            if skipped is not None:
                skipped.append({"index": i, "reason": str(exc)})
            continue
        yield i, frame


def default_run_dir(cfg: Config) -> Path:
    """``output.dir / run_<sequence or input name>``."""
    if cfg.data.kind in ("kitti_odometry", "kitti_raw"):
        name = str(cfg.data.sequence)
    else:
        name = Path(cfg.data.root).stem or "input"
    return Path(cfg.output.dir) / ("run_" + re.sub(r"[^A-Za-z0-9_.-]+", "_", name))


def run_slam(
    cfg: Config,
    out_dir: str | os.PathLike | None = None,
    *,
    weights: str | os.PathLike | None = None,
    front_end: FrontEnd | None = None,
    overwrite: bool | None = None,
    progress: Progress = None,
) -> RunResult:
    """Run the whole system on the sequence ``cfg.data`` describes and write the run folder.

    Args:
        cfg: resolved config (see :func:`resolve_run_config`); ``data`` picks the frames,
            ``tracker``, ``pose_graph``, ``loops``, ``tsdf`` and ``run`` the rest.
        out_dir: run folder (default :func:`default_run_dir`).
        weights: weights file (overrides ``run.weights``; implies ``run.front_end=network``).
        front_end: a ready :class:`FrontEnd` (overrides ``run.front_end``).
        overwrite: write into an existing non-empty folder (default ``output.overwrite``).
        progress: called as ``progress(frames_done, total_frames)`` after every frame.

    Returns:
        A :class:`RunResult`. Ctrl-C during tracking stops reading, solves the graph of what was
        tracked and writes the trajectories so far (``interrupted=True``).

    A frame that cannot be read is handled as ``data.on_bad_frame`` says (see
    :func:`read_frames`). ``skip``: the trajectory files hold one row per frame read (the TUM
    files' timestamps show the gap), ``metrics.json`` (``run.skipped_frames``) and
    ``keyframes.json`` (``skipped_frames``) list the frames left out; keyframe, loop and
    fallback frame numbers count the frames read. ``stop``: the frames before the bad one are
    tracked, solved and written as for a finished run, then the DatasetError is raised.

    Raises:
        ConfigError, DatasetError, OutputError, FrontendError, CheckpointError, BackendError.
    """
    from scslam.report import REPORT_FILES, evaluate_run, write_run_report
    from scslam.runtime import resolve_device, seed_everything, set_threads

    start = time.perf_counter()
    cfg = copy.deepcopy(cfg)
    if weights is not None and str(weights):
        cfg.run.weights, cfg.run.front_end = str(weights), "network"
    overwrite = cfg.output.overwrite if overwrite is None else bool(overwrite)
    # Everything that can fail on the user's input fails before the run folder is created.
    track_cfg, graph_cfg = tracker_config(cfg), pose_graph_config(cfg)
    align_cfg = refine_config(cfg)
    loop_cfg = loop_closure_config(cfg) if cfg.loops.enabled else None
    map_cfg = tsdf_config(cfg) if cfg.tsdf.enabled else None
    mesh_eval_settings(cfg)
    seq = open_from_config(cfg.data)
    if len(seq) < 2:
        raise DatasetError(f"{seq.name}: a run needs at least 2 frames, the sequence has {len(seq)}")
    if cfg.runtime.prefetch < 0:
        raise ConfigError(f"runtime.prefetch: expected 0 (off) or a positive number of frames, got {cfg.runtime.prefetch}")
    set_threads(cfg.runtime.threads)
    seed_everything(cfg.runtime.seed)
    device = resolve_device(cfg.runtime.device)
    if front_end is None:
        front_end = build_front_end(cfg, seq, device)
    out = prepare_run_dir(out_dir if out_dir is not None else default_run_dir(cfg), overwrite=overwrite)
    for name in RUN_FILES + REPORT_FILES:  # a rerun must not leave outputs of the last one behind
        (out / name).unlink(missing_ok=True)
    spill = out / KEYFRAME_DIR
    shutil.rmtree(spill, ignore_errors=True)
    spill.mkdir()
    outputs: dict[str, Path] = {"config": write_resolved_config(cfg, out / "config.yaml")}

    timer = _Timer()
    timer.seconds["setup"] = time.perf_counter() - start
    system = SlamSystem(
        seq.K, front_end, track_cfg, graph_cfg, loop_cfg, spill, online=cfg.pose_graph.online,
        descriptors=cfg.loops.descriptor == "encoder", timer=timer, background_loops=cfg.loops.background,
        trim_memory=cfg.runtime.trim_memory, refine=align_cfg,
    )
    total = len(seq)
    interrupted = False
    skipped: list[dict] = []
    stopped: DatasetError | None = None
    positions: list[int] = []  # position in the sequence of every frame handed to the system
    source = read_frames(seq, cfg.data.on_bad_frame, skipped)
    frames = Prefetcher(source, cfg.runtime.prefetch) if cfg.runtime.prefetch else source
    try:
        try:
            while True:
                t0 = time.perf_counter()
                try:
                    item = next(frames, None)
                except DatasetError as exc:  # data.on_bad_frame: stop
                    stopped = exc
                    item = None
                timer.seconds["read"] += time.perf_counter() - t0
                if item is None:
                    break
                position, frame = item
                system.add_frame(frame, position)
                positions.append(position)
                if progress is not None:
                    progress(position + 1, total)
            system.flush()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if isinstance(frames, Prefetcher):
                frames.close()
        sol = system.solve()
    finally:
        system.close()  # the background loop detector, also when reading or tracking failed
    n = len(sol.f2f)
    rows = np.asarray(positions[:n], dtype=np.int64)
    gt = seq.gt_poses
    gt = None if gt is None else gt[rows]
    stamps = seq.timestamps[rows]

    # The steps after the frame loop each build and drop large arrays (the map's volume and mesh,
    # the mesh score's trees); trimming between them keeps one step's freed pages from adding to
    # the next step's peak.
    trim = (heap_trimmer() if cfg.runtime.trim_memory else None) or (lambda: None)
    t0 = time.perf_counter()
    if n:
        outputs.update(write_trajectories(out, sol, stamps, gt))
    outputs["keyframes"] = write_json(out / "keyframes.json", keyframes_json(sol, stamps, skipped))
    outputs["loops"] = write_json(out / "loops.json", loops_json(sol.loops))
    timer.seconds["write"] += time.perf_counter() - t0
    trim()

    if map_cfg is not None and not interrupted and sol.keyframes:
        t0 = time.perf_counter()
        map_summary = build_map(sol.keyframes, sol.keyframe_poses, sol.keyframe_scales, seq.K, seq.image_size,
                                map_cfg, out / "mesh.ply", out / "cloud.ply", cfg.tsdf.every, cfg.tsdf.max_blocks)
        outputs["mesh"], outputs["cloud"] = out / "mesh.ply", out / "cloud.ply"
        timer.seconds["map"] += time.perf_counter() - t0
        trim()
    if cfg.run.keep_keyframes:
        shutil.rmtree(spill / LOOP_FEATURE_DIR, ignore_errors=True)
        outputs["keyframe_data"] = spill
    else:
        shutil.rmtree(spill, ignore_errors=True)

    t0 = time.perf_counter()
    reports = evaluate_run(gt, sol.f2f, sol.opt, cfg.eval, stamps) if gt is not None and n >= 2 else None
    map_score = (score_synthetic_map(cfg, seq, sol, gt, outputs["mesh"], map_summary.depth_max)
                 if reports is not None and "mesh" in outputs else None)
    trim()
    run_info = {
        "sequence": seq.name, "frames": n, "total_frames": total, "interrupted": interrupted,
        "skipped_frames": skipped, "stopped_at": None if stopped is None else str(stopped),
        "front_end": getattr(front_end, "name", type(front_end).__name__),
        "weights": cfg.run.weights or None if cfg.run.front_end == "network" else None, "device": device,
        "image_size": list(seq.image_size), "keyframes": len(sol.keyframes),
        "fallbacks": [[i, what] for i, what in system.fallbacks if i < n],
        # tracker.refine: how many refinements were accepted, and why the others were not
        "refinement": dict(system.tracker.refine_counts) if system.aligner is not None else None,
        "refinement_method": cfg.tracker.refine if system.aligner is not None else None,
        "online_solver_error": system.online_error,
        "solver": None if sol.summary is None else {
            "method": sol.summary.method, "iterations": sol.summary.iterations,
            "initial_error": sol.summary.initial_error, "final_error": sol.summary.final_error,
            "seconds": sol.summary.seconds,
        },
    }
    written, metrics, table = write_run_report(
        out, run_info, reports, sol, gt, cfg, dict(timer.seconds), time.perf_counter() - start,
        plots=not interrupted, map_score=map_score,
    )
    outputs.update(written)
    timer.seconds["report"] += time.perf_counter() - t0
    timings = dict(timer.seconds)
    timings["total"] = time.perf_counter() - start
    if stopped is not None:
        raise DatasetError(
            f"{stopped}; the run stopped there, the {n} frames before it are written to {out} "
            "(data.on_bad_frame: skip leaves such frames out)"
        )
    used = sum(r.used for r in sol.loops)
    return RunResult(
        out_dir=out, frames=n, total_frames=total, keyframes=len(sol.keyframes), loops_verified=len(sol.loops),
        loops_accepted=sum(r.candidate.accepted for r in sol.loops), loops_used=used, interrupted=interrupted,
        skipped_frames=skipped, outputs=outputs, metrics=metrics, table=table, timings=timings,
        fps=n / timings["total"] if timings["total"] > 0 else 0.0,
    )


#: Files :func:`run_slam` writes besides the report's (:data:`scslam.report.REPORT_FILES`).
RUN_FILES = (
    "config.yaml", "trajectory_f2f.txt", "trajectory_opt.txt", "trajectory_f2f.tum", "trajectory_opt.tum",
    "ground_truth.txt", "keyframes.json", "loops.json", "mesh.ply", "cloud.ply",
)


def score_synthetic_map(
    cfg: Config, seq: Sequence, sol: Solution, gt: np.ndarray, mesh_path: Path, depth_max: float,
) -> dict | None:
    """The mesh F-score against the scene of a synthetic sequence (``scene.ply`` beside its
    images, see :func:`scslam.synth.synthesize_sequence`), for ``metrics.json``'s ``map``.

    The mesh is moved into the ground-truth world by the ``eval.align`` similarity of the
    optimised trajectory onto ``gt`` (``(N, 4, 4)``), fitted to positions and orientations
    (:func:`scslam.evaluation.mesh.fit_map_alignment`); the reference is what the fused keyframes
    saw of the scene (their ground-truth poses and depth maps, up to the map's fusion depth
    ``depth_max``, in run units).

    Returns:
        :meth:`scslam.evaluation.mesh.MeshEvaluation.to_dict` plus ``scene``, ``{"scene", "error"}``
        when it cannot be scored (nothing of the scene visible, a depth map missing), or None for
        a sequence without a scene mesh.
    """
    from scslam.datasets import SubSequence
    from scslam.datasets.kitti_odometry import sequence_name
    from scslam.errors import EvaluationError
    from scslam.evaluation.mesh import (
        fit_map_alignment,
        read_mesh,
        score_synthetic_mesh,
    )

    if cfg.data.kind != "kitti_odometry":
        return None
    seq_dir = Path(cfg.data.root) / "sequences" / sequence_name(cfg.data.sequence)
    scene, depth_dir = seq_dir / "scene.ply", seq_dir / f"depth_{cfg.data.camera}"
    base, index = (seq.parent, seq.indices) if isinstance(seq, SubSequence) else (seq, range(len(seq)))
    files = getattr(base, "files", None)
    if not scene.is_file() or not depth_dir.is_dir() or files is None:
        return None
    threshold, samples = mesh_eval_settings(cfg)
    fused = sol.keyframes[:: max(1, int(cfg.tsdf.every))]
    poses = gt[[k.frame for k in fused]]
    depths = (read_depth_png(depth_dir / f"{files[index[k.frame]].stem}.png", seq.image_size) for k in fused)
    medians = [k.depth_median for k in fused if math.isfinite(k.depth_median) and k.depth_median > 0]
    try:
        alignment = fit_map_alignment(gt, sol.opt, cfg.eval.align, float(np.median(medians)) if medians else 1.0)
        vertices, triangles = read_mesh(mesh_path, triangles=False)  # the score uses its vertices only
        scene_v, scene_f = read_mesh(scene)
        result = score_synthetic_mesh(
            vertices, triangles, scene_v, scene_f, poses, depths, seq.K, alignment,
            float(depth_max) * alignment.scale, threshold=threshold, samples=samples, seed=cfg.runtime.seed,
        ).to_dict()
    except (EvaluationError, DatasetError) as exc:  # a run's outputs stand without the score; say why
        return {"scene": str(scene), "error": str(exc)}
    return {"scene": str(scene), **result}


def write_trajectories(out: Path, sol: Solution, stamps: np.ndarray, gt: np.ndarray | None) -> dict[str, Path]:
    """KITTI and TUM files of both trajectories (and ``ground_truth.txt`` when given)."""
    written = {
        "trajectory_f2f": write_kitti_poses(out / "trajectory_f2f.txt", sol.f2f),
        "trajectory_opt": write_kitti_poses(out / "trajectory_opt.txt", sol.opt),
        "trajectory_f2f_tum": write_tum(out / "trajectory_f2f.tum", stamps, sol.f2f),
        "trajectory_opt_tum": write_tum(out / "trajectory_opt.tum", stamps, sol.opt),
    }
    if gt is not None:
        written["ground_truth"] = write_kitti_poses(out / "ground_truth.txt", gt)
    return written


def keyframes_json(sol: Solution, stamps: np.ndarray, skipped: list[dict] | None = None) -> dict:
    """``keyframes.json``: per keyframe its id, frame (row of the trajectory files), time, median
    depth, Sim(3) scale, network fallbacks and both poses; and the frames skipped as unreadable
    (``{"index": position in the sequence, "reason": ...}``)."""
    return {
        "count": len(sol.keyframes),
        "skipped_frames": list(skipped or []),
        "keyframes": [
            {
                "id": k.id, "frame": k.frame, "timestamp": float(stamps[k.frame]),
                "median_depth": k.depth_median if math.isfinite(k.depth_median) else None,
                "scale": sol.keyframe_scales[k.id], "fallback": list(k.fallback),
                "T_world_cam_f2f": k.T_world_f2f.round(9).tolist(),
                "T_world_cam_opt": np.asarray(sol.keyframe_poses[k.id]).round(9).tolist(),
            }
            for k in sol.keyframes
        ],
    }


def loops_json(loops: list[LoopRecord]) -> dict:
    """``loops.json``: every verified candidate pair with its figures, accepted or not."""
    return {
        "verified": len(loops),
        "accepted": sum(r.candidate.accepted for r in loops),
        "used": sum(r.used for r in loops),
        "loops": [r.to_dict() for r in loops],
    }
