"""Front ends: what turns frames into relative poses and keyframe depth for the tracker.

A front end is a small object with ``pose_fn`` / ``depth_fn`` (see
:class:`frontend.tracker.Tracker`) and ``register(index, frame)``: :class:`NetworkFrontEnd` (the
networks of a weights file) and :class:`GroundTruthFrontEnd` (a dataset's ground-truth poses and
depth, corrupted by seeded odometry noise, for tests, demos and debugging the back end).
"""

from __future__ import annotations

import hashlib
import math
import os
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

from scslam.config import Config
from scslam.datasets import Frame, Sequence
from scslam.datasets.base import resize_depth
from scslam.errors import ConfigError, DatasetError
from scslam.slam.settings import network_precision

if TYPE_CHECKING:  # torch loads with the networks, not with this module
    from frontend.inference import DepthPredictor, PosePredictor


class FrontEnd(Protocol):
    """What the SLAM system needs of a front end (see :class:`frontend.tracker.Tracker`)."""

    name: str

    def register(self, index: int, frame: Frame) -> None:
        """Called with every frame (``index`` = its position in the sequence) before it is tracked."""

    def pose_fn(self, tgt: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``tgt, ref: (B, H, W, 3) uint8`` -> ``T_ref_tgt: (B, 4, 4) float64``."""

    def depth_fn(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``(B, H, W, 3) uint8`` -> ``(depth (B, h, w) float32, descriptors (B, D) or None)``."""

    # Optional: ``release() -> None`` frees what running the networks holds once the frame loop is
    # over (:func:`release_front_end`); they are built again if the front end is used once more.


def release_front_end(front_end: Any) -> None:
    """Call ``front_end.release()`` where it has one (:meth:`NetworkFrontEnd.release`): the
    steps after the frame loop (map, scores, report) need no network."""
    release = getattr(front_end, "release", None)
    if callable(release):
        release()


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

    def __init__(self, depth: DepthPredictor, pose: PosePredictor, descriptors: bool = False):
        self.depth, self.pose = depth, pose
        self._descriptors = bool(descriptors) and getattr(depth.model, "encoder", None) is not None

    @classmethod
    def from_weights(
        cls, path: str | os.PathLike, device: Any = "cpu", size: tuple[int, int] | None = None,
        descriptors: bool = False, batch_size: int = 8, pose_path: str | os.PathLike | None = None,
        pose_bf16: bool | None = None, depth_bf16: bool | None = None,
        network_size: tuple[int, int] | None = None, engine: str = "torch", precision: str = "auto",
        cache_dir: str | None = None, engine_torch_threads: int | None = None,
    ) -> NetworkFrontEnd:
        """Load both networks of ``path`` (the pose network from ``pose_path`` when given, as
        SC-SfMLearner-Release ships two files) onto ``device``.

        The networks run at ``network_size`` ``(W, H)`` when given, else at the file's training
        size (``meta`` width and height) when it gives one, else at ``size`` ``(W, H)`` (the
        frames' size); :attr:`network_size` says which. ``pose_bf16`` / ``depth_bf16`` None follow
        :mod:`frontend.inference`'s defaults (see :func:`network_precision`). ``engine``,
        ``precision``, ``cache_dir``: :mod:`frontend.engines` (``runtime.engine``, ...); the engines
        are converted (or read from the cache) here, not in the frame loop. ``engine_torch_threads``:
        :class:`frontend.inference.DepthPredictor`'s; None: :func:`scslam.openmp.engine_torch_threads`
        (1 where torch's OpenMP threads would spin, as when torch was imported before scslam).
        """
        from frontend.inference import DepthPredictor, PosePredictor

        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"run.weights: {path}: weights file not found")
        pose_path = Path(pose_path) if pose_path else path
        if not pose_path.is_file():
            raise ConfigError(f"run.pose_weights: {pose_path}: weights file not found")
        if engine_torch_threads is None:
            from scslam.openmp import engine_torch_threads as resolve_engine_torch_threads

            engine_torch_threads = resolve_engine_torch_threads()
        opts: dict[str, Any] = {"engine": engine, "precision": precision, "cache_dir": cache_dir,
                                "engine_torch_threads": engine_torch_threads}
        # (from_weights is annotated as returning the base class: the cast names the one it builds)
        depth = cast("DepthPredictor", DepthPredictor.from_weights(path, device=device, batch_size=batch_size,
                                                                   bf16=depth_bf16, **opts))
        if network_size is not None:
            size = (network_size[0], network_size[1])
        elif depth.meta.get("width") and depth.meta.get("height"):
            size = depth.size  # the depth network's training size drives both networks
        if size is not None and tuple(size) != depth.size:
            meta = depth.meta
            depth = DepthPredictor(depth.model, size=size, mean=depth.mean, std=depth.std, batch_size=batch_size,
                                   bf16=depth_bf16, **opts)
            depth.meta = meta
        pose = cast("PosePredictor", PosePredictor.from_weights(pose_path, device=device, size=size,
                                                                batch_size=batch_size, bf16=pose_bf16, **opts))
        depth.prepare()
        pose.prepare()
        return cls(depth, pose, descriptors=descriptors)

    @property
    def network_size(self) -> tuple[int, int]:
        """``(W, H)`` the networks run at (both share it)."""
        w, h = self.depth.size
        return w, h

    def register(self, index: int, frame: Frame) -> None:
        pass

    def release(self) -> None:
        """Free both networks' compiled engines, their buffers and bf16 copies (the torch
        networks stay); the next prediction builds them again (OpenVINO: from the cache)."""
        self.depth.release()
        self.pose.release()

    def pose_fn(self, tgt: np.ndarray, ref: np.ndarray) -> np.ndarray:
        return self.pose.predict_matrix(tgt, ref)

    def pose_sequence_fn(self, images: np.ndarray) -> np.ndarray:
        """``(N, H, W, 3)`` consecutive frames -> ``T_{t+1}_t (N - 1, 4, 4)``, each frame prepared once."""
        return self.pose.predict_sequence(images)

    def depth_fn(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if not self._descriptors:
            return np.asarray(self.depth.predict(images), dtype=np.float32), None
        return self.depth.predict_with_descriptors(images)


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
    to be the latest registered of them: a sequence played back, :func:`scslam.datasets.played_back`,
    shows its frames again, and the tracker asks about recent frames). Depth comes from the frame (``Frame.depth``) or from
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
        self.image_size = (image_size[0], image_size[1])
        self.depth_dir = None if depth_dir is None else Path(depth_dir)
        self._index: OrderedDict[bytes, int] = OrderedDict()
        self._frames: OrderedDict[int, tuple[str, np.ndarray | None]] = OrderedDict()
        self._cache = int(cache)

    def register(self, index: int, frame: Frame) -> None:
        if not 0 <= index < len(self.poses):
            raise DatasetError(f"ground_truth front end: frame {index} has no ground-truth pose")
        key = _digest(frame.image)
        self._index[key] = index
        self._index.move_to_end(key)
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


def network_front_end(cfg: Config, size: tuple[int, int] | None, device: Any = "cpu") -> NetworkFrontEnd:
    """The network front end of ``cfg.run.weights`` (and ``run.pose_weights``), for frames of
    ``size = (W, H)``: the networks run at ``run.network_size`` when set, else at the file's
    training size when it records one, else at ``size``; with ``run``'s precisions,
    ``tracker.window`` as batch size and encoder descriptors when ``loops.descriptor`` is
    ``encoder``.

    Raises:
        ConfigError: no weights file, or one that does not exist; a bad ``run.network_size``.
    """
    from frontend.errors import FrontendError

    if not cfg.run.weights:
        raise ConfigError(
            "run.weights: the network front end needs a weights file (--weights FILE or run.weights)"
        )
    network_size = network_size_setting(cfg.run.network_size)
    pose_bf16, depth_bf16 = network_precision(cfg)
    try:
        return NetworkFrontEnd.from_weights(
            cfg.run.weights, device=device, size=size, descriptors=cfg.loops.descriptor == "encoder",
            batch_size=max(1, cfg.tracker.window), pose_path=cfg.run.pose_weights or None,
            pose_bf16=pose_bf16, depth_bf16=depth_bf16, network_size=network_size,
            engine=cfg.runtime.engine, precision=cfg.runtime.precision, cache_dir=cfg.runtime.cache_dir or None,
        )
    except FrontendError as exc:
        if type(exc) is FrontendError and network_size is not None:  # the size; CheckpointError passes
            raise ConfigError(f"run.network_size: {exc}") from None
        raise


def network_size_setting(value: Any) -> tuple[int, int] | None:
    """``run.network_size``: ``[]`` -> None (the weights' training size), ``[W, H]`` -> ``(W, H)``.

    Raises:
        ConfigError: anything but ``[]`` or two positive integers.
    """
    if value is None or len(value) == 0:
        return None
    if len(value) != 2 or any(isinstance(v, bool) or not isinstance(v, int) or v <= 0 for v in value):
        raise ConfigError(f"run.network_size: expected [] or [width, height] positive integers, got {list(value)!r}")
    return int(value[0]), int(value[1])


def front_end_warnings(front_end: Any, frame_size: tuple[int, int]) -> list[str]:
    """One-line warnings about how ``front_end`` sees frames of ``frame_size = (W, H)``: the
    networks' input stretches the frames' aspect ratio by more than 10 %
    (:func:`frontend.inference.aspect_warning`). Empty for front ends without networks."""
    network_size = getattr(front_end, "network_size", None)
    if network_size is None:
        return []
    from frontend.inference import aspect_warning

    warning = aspect_warning(tuple(frame_size), tuple(network_size),
                             "run.network_size (or run with --adapt: the networks then adapt at the frames' size)")
    return [] if warning is None else [warning]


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
        return network_front_end(cfg, seq.image_size, device)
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
