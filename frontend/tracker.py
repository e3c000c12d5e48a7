"""The streaming tracker: frame-to-frame poses from PoseNet, depth per keyframe from DispResNet.

The tracker is fed one frame at a time (``track(image)``) and returns the results that are ready;
``finish()`` returns the rest. Frames are processed in windows of ``window`` frames so that the
networks run batched; results therefore come out up to ``window - 1`` frames late, in order.

Poses follow SC-Depth: ``pose_fn(I_tgt, I_ref)`` returns ``T_ref_tgt``. With ``tgt = t`` and
``ref = t + 1`` that is ``T_{t+1}_t``, and the frame-to-frame chain is
``T_world_{t+1} = T_world_t @ inv(T_{t+1}_t)`` (world = first frame).

The tracker knows nothing of networks: it takes two callables, so tests can drive it with
ground-truth poses and depths.

With a ``refine_fn`` (e.g. :meth:`frontend.align.DirectAligner.refine`) each frame's PoseNet
estimate is refined against the newest keyframe before it whose depth is known (keyframes against
the previous keyframe), so poses become frame-to-keyframe rather than chained frame to frame.
Keyframes are chosen from PoseNet's motion within a window, and a frame whose refined pose turns
the keyframe's by more than ``keyframe_rotation_deg`` (PoseNet underestimated the turn) becomes
one after its refinement; the refined poses carry over to the next window.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from frontend.config import KEYFRAME_MODES, TrackerConfig  # noqa: F401 - re-exported
from frontend.errors import FrontendError


class PoseFn(Protocol):
    def __call__(self, tgt: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``tgt, ref: (B, H, W, 3) uint8`` -> ``T_ref_tgt: (B, 4, 4) float64``."""


class RefineFn(Protocol):
    def __call__(self, kf_key: int, kf_image: np.ndarray, kf_depth: np.ndarray, cur_image: np.ndarray,
                 T_cur_kf: np.ndarray) -> Any:
        """Refine ``T_cur_kf``; returns an object with ``T_cur_kf``, ``accepted`` and ``reason``.
        With :attr:`Tracker.refine_full` it is also called with the keyword ``full=(keyframe
        image, current image)`` at the input's own size, which such a refinement must take."""


class DepthFn(Protocol):
    def __call__(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``images: (B, H, W, 3) uint8`` -> ``(depth (B, H, W) float32, descriptors (B, D) or None)``."""





@dataclass
class TrackResult:
    """What the tracker knows of one frame.

    ``T_world_cam`` is the tracked pose (world = first frame): PoseNet's frame-to-frame chain, or
    with a refiner the chain of refined poses; ``T_prev_cur`` the relative pose from the previous
    frame (identity for the first). ``T_world_posenet`` is always PoseNet's own chain (the
    paper's visual odometry), whatever the refiner did. Keyframes carry ``depth``
    ``(H, W) float32`` in network units and the descriptor the depth function returned.
    ``fallback`` names what was replaced because the network gave NaN/Inf ("pose", "depth").

    What the refiner measured of this frame, as it reported it (the pose graph weighs each
    keyframe's odometry by it): ``refine_outcome`` is "" when the frame was not refined (no refiner,
    or no keyframe depth yet), "accepted", or why the refinement was not accepted;
    ``refine_cost_before`` / ``refine_cost_after`` the refiner's cost under PoseNet's and the
    refined pose (photometric RMS for the direct aligner, median Sampson distance in pixels for the
    epipolar one; nan where it has none). ``refined`` is True when the refined pose was kept.
    """

    index: int
    T_world_cam: np.ndarray
    T_prev_cur: np.ndarray
    is_keyframe: bool = False
    keyframe_id: int = -1
    depth: np.ndarray | None = None
    descriptor: np.ndarray | None = None
    fallback: tuple[str, ...] = ()
    refined: bool = False
    T_world_posenet: np.ndarray | None = None
    refine_outcome: str = ""
    refine_cost_before: float = math.nan
    refine_cost_after: float = math.nan

    @property
    def refine_gain(self) -> float:
        """The fraction by which the refinement lowered the refiner's cost, ``1 - after / before``
        (nan where either cost is unknown)."""
        before, after = self.refine_cost_before, self.refine_cost_after
        if not (math.isfinite(before) and math.isfinite(after) and before > 0):
            return math.nan
        return 1.0 - after / before


def rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))


def average_poses(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The midpoint of two nearby rigid transforms (translation mean, rotation geodesic midpoint)."""
    R_ab = A[:3, :3].T @ B[:3, :3]
    angle = math.acos(float(np.clip((np.trace(R_ab) - 1.0) / 2.0, -1.0, 1.0)))
    out = np.eye(4)
    if angle < 1e-12:
        out[:3, :3] = A[:3, :3]
    else:
        w = np.array([R_ab[2, 1] - R_ab[1, 2], R_ab[0, 2] - R_ab[2, 0], R_ab[1, 0] - R_ab[0, 1]])
        axis = w / (2.0 * math.sin(angle))
        half = 0.5 * angle
        Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R_half = np.eye(3) + math.sin(half) * Kx + (1 - math.cos(half)) * (Kx @ Kx)
        out[:3, :3] = A[:3, :3] @ R_half
    out[:3, 3] = 0.5 * (A[:3, 3] + B[:3, 3])
    return out


@dataclass
class _Pending:
    index: int
    image: np.ndarray
    full: np.ndarray | None = None


@dataclass
class Tracker:
    """Streaming tracker. ``track(image) -> list[TrackResult]`` (ready results, in order); ``finish()``.

    ``image``: ``(H, W, 3) uint8`` RGB, all frames the same size.
    """

    config: TrackerConfig
    pose_fn: Callable[[np.ndarray, np.ndarray], np.ndarray]
    depth_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]
    #: Optional ``images (N, H, W, 3) uint8 -> T_{t+1}_t (N - 1, 4, 4)``, the same as
    #: ``pose_fn(images[:-1], images[1:])`` but free to prepare each image once.
    pose_sequence_fn: Callable[[np.ndarray], np.ndarray] | None = None
    #: Optional pose refinement against a keyframe (see the module docstring).
    refine_fn: RefineFn | None = None
    #: Also hand ``refine_fn`` the frames' full-size images (``track``'s ``full_image``), as
    #: ``full=(keyframe's, current frame's)``, where both are known.
    refine_full: bool = False
    _pending: list[_Pending] = field(default_factory=list, init=False)
    _prev_image: np.ndarray | None = field(default=None, init=False)
    _T_world_prev: np.ndarray = field(default_factory=lambda: np.eye(4), init=False)
    _T_world_posenet: np.ndarray = field(default_factory=lambda: np.eye(4), init=False)
    _T_prev_rel: np.ndarray = field(default_factory=lambda: np.eye(4), init=False)
    _T_world_kf: np.ndarray = field(default_factory=lambda: np.eye(4), init=False)
    _kf_index: int = field(default=-1, init=False)
    _kf_count: int = field(default=0, init=False)
    _depth_scale: float = field(default=float("nan"), init=False)
    _last_depth: np.ndarray | None = field(default=None, init=False)
    _count: int = field(default=0, init=False)
    _shape: tuple[int, ...] | None = field(default=None, init=False)
    fallback_frames: list[tuple[int, str]] = field(default_factory=list, init=False)
    #: Refinement outcome of each frame refined, ``(index, "accepted" or why it was not)``.
    refine_outcomes: list[tuple[int, str]] = field(default_factory=list, init=False)
    #: Frames made keyframes after their refinement (see :meth:`_promote`), by index.
    refined_keyframes: list[int] = field(default_factory=list, init=False)
    _ref: tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = field(default=None, init=False)

    @property
    def refine_counts(self) -> dict[str, int]:
        """Refinement outcomes: "accepted" and each reason a refinement was not accepted, counted."""
        return self.refine_counts_until(None)

    def refine_counts_until(self, frames: int | None) -> dict[str, int]:
        """:attr:`refine_counts` of the frames before index ``frames`` (None: all): those a
        caller kept, when a window was cut short (Ctrl-C) after some of its frames were refined."""
        counts: dict[str, int] = {}
        for index, reason in self.refine_outcomes:
            if frames is None or index < frames:
                counts[reason] = counts.get(reason, 0) + 1
        return counts

    def track(self, image: np.ndarray, full_image: np.ndarray | None = None) -> list[TrackResult]:
        """Add a frame; ``full_image``: the same frame at the input's own size, which the
        refinement uses instead of ``image`` with :attr:`refine_full`."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise FrontendError(f"tracker: frame {self._count}: expected (H, W, 3) uint8, got {image.dtype} {image.shape}")
        if self._shape is None:
            self._shape = image.shape
        elif image.shape != self._shape:
            raise FrontendError(f"tracker: frame {self._count}: size {image.shape[1]}x{image.shape[0]} differs from "
                                f"the first frame's {self._shape[1]}x{self._shape[0]}")
        self._pending.append(_Pending(self._count, image, full_image if self.refine_full else None))
        self._count += 1
        if len(self._pending) >= self.config.window:
            return self._process()
        return []

    def finish(self) -> list[TrackResult]:
        return self._process() if self._pending else []

    # ------------------------------------------------------------------------------------------

    def _relative_poses(self, frames: list[_Pending]) -> list[tuple[np.ndarray, bool]]:
        """``T_prev_cur`` for each pending frame that has a predecessor, with a finite flag."""
        chain = ([] if self._prev_image is None else [self._prev_image]) + [f.image for f in frames]
        if len(chain) < 2:
            return []
        images = np.stack(chain)
        tgt, ref = images[:-1], images[1:]  # pairs (previous, current)
        if self.pose_sequence_fn is not None:
            T_cur_prev = np.asarray(self.pose_sequence_fn(images), dtype=np.float64)
        else:
            T_cur_prev = np.asarray(self.pose_fn(tgt, ref), dtype=np.float64)  # T_ref_tgt
        ok = np.isfinite(T_cur_prev).all(axis=(1, 2))
        if self.config.fb_average:
            T_prev_cur_bwd = np.asarray(self.pose_fn(ref, tgt), dtype=np.float64)  # T_tgt_ref = T_prev_cur
            ok &= np.isfinite(T_prev_cur_bwd).all(axis=(1, 2))
        out = []
        for k in range(len(tgt)):
            if not ok[k]:
                out.append((np.eye(4), False))
                continue
            T = np.linalg.inv(T_cur_prev[k])
            if self.config.fb_average:
                T = average_poses(T, T_prev_cur_bwd[k])
            out.append((T, True))
        return out

    def _is_keyframe(self, index: int, T_world_cur: np.ndarray) -> bool:
        cfg = self.config
        if self._kf_index < 0:
            return True
        if cfg.keyframe_mode == "every":
            return index % cfg.keyframe_every == 0
        if index - self._kf_index >= cfg.keyframe_max_gap:
            return True
        T_kf_cur = np.linalg.inv(self._T_world_kf) @ T_world_cur
        if self._turned_past(T_kf_cur):
            return True
        scale = self._depth_scale if np.isfinite(self._depth_scale) else 1.0
        return float(np.linalg.norm(T_kf_cur[:3, 3])) / scale > cfg.keyframe_translation

    def _process(self) -> list[TrackResult]:
        frames, self._pending = self._pending, []
        T_world_start = self._T_world_prev
        rel = self._relative_poses(frames)
        results: list[TrackResult] = []
        k = 0
        for f in frames:
            fallback: tuple[str, ...] = ()
            if f.index == 0:
                T_prev_cur = np.eye(4)
            else:
                T_prev_cur, ok = rel[k]
                k += 1
                if not ok:  # constant-velocity fallback
                    T_prev_cur = self._T_prev_rel.copy()
                    fallback = ("pose",)
                    self.fallback_frames.append((f.index, "pose"))
            T_world_cur = self._T_world_prev @ T_prev_cur
            self._T_world_posenet = self._T_world_posenet @ T_prev_cur
            res = TrackResult(f.index, T_world_cur, T_prev_cur, fallback=fallback,
                              T_world_posenet=self._T_world_posenet.copy())
            # Keyframe decisions use the median depth of the newest keyframe whose depth is known;
            # within one window that may be an earlier keyframe (depth is scale-consistent).
            if self._is_keyframe(f.index, T_world_cur):
                res.is_keyframe = True
                res.keyframe_id = self._kf_count
                self._kf_count += 1
                self._kf_index = f.index
                self._T_world_kf = T_world_cur
            self._T_world_prev, self._T_prev_rel = T_world_cur, T_prev_cur
            results.append(res)
        self._prev_image = frames[-1].image
        images = {f.index: f.image for f in frames}
        self._fill_depths([r for r in results if r.is_keyframe], images)
        if self.refine_fn is not None:
            self._refine(results, images, T_world_start, {f.index: f.full for f in frames if f.full is not None})
        return results

    def _refine(self, results: list[TrackResult], images: dict[int, np.ndarray], T_world_start: np.ndarray,
                full: dict[int, np.ndarray]) -> None:
        """Replace the window's PoseNet chain by poses refined against the newest keyframe
        (``full``: the frames' full-size images, by index, handed on where the keyframe's is known)."""
        T_world_prev = T_world_start
        for r in results:
            T_world_cur = T_world_prev @ r.T_prev_cur  # PoseNet's motion from the refined previous pose
            if self._ref is not None:
                key, kf_image, kf_depth, T_world_kf, kf_full = self._ref
                T_cur_kf = np.linalg.inv(T_world_cur) @ T_world_kf
                cur_full = full.get(r.index)
                extra = {} if kf_full is None or cur_full is None else {"full": (kf_full, cur_full)}
                out = self.refine_fn(key, kf_image, kf_depth, images[r.index], T_cur_kf, **extra)
                reason = "accepted" if out.accepted else (out.reason or "rejected")
                self.refine_outcomes.append((r.index, reason))
                r.refine_outcome = reason
                r.refine_cost_before = float(getattr(out, "cost_before", math.nan))
                r.refine_cost_after = float(getattr(out, "cost_after", math.nan))
                if out.accepted:
                    T_world_cur = T_world_kf @ np.linalg.inv(out.T_cur_kf)
                    r.refined = True
                if (not r.is_keyframe and self.config.keyframe_mode == "motion"
                        and self._turned_past(np.linalg.inv(T_world_kf) @ T_world_cur)):
                    self._promote(r, results, images)
            r.T_prev_cur = np.linalg.inv(T_world_prev) @ T_world_cur
            r.T_world_cam = T_world_cur
            if r.is_keyframe and r.depth is not None:
                self._ref = (r.index, images[r.index], r.depth, T_world_cur, full.get(r.index))
                self._T_world_kf = T_world_cur
            T_world_prev = T_world_cur
        self._T_world_prev = T_world_prev
        if results:
            self._T_prev_rel = results[-1].T_prev_cur

    def _promote(self, r: TrackResult, results: list[TrackResult], images: dict[int, np.ndarray]) -> None:
        """Make ``r`` a keyframe: its refined pose turns the keyframe's by more than
        ``keyframe_rotation_deg``, which PoseNet's motion (what chose the window's keyframes) did
        not. A network that never saw fast turns underestimates them, and the frames after would be
        refined against a keyframe ever further away (on a hand-held walk turning 4 degrees a frame,
        the epipolar refinement is 0.4 degrees off below 10 degrees from its keyframe and 1.4-2.7
        beyond). Its depth is predicted now; the window's later keyframes' ids move up by one."""
        later = [x for x in results if x.is_keyframe and x.index > r.index]
        r.is_keyframe = True
        r.keyframe_id = later[0].keyframe_id if later else self._kf_count
        for x in later:
            x.keyframe_id += 1
        self._kf_count += 1
        # the window's last keyframe stays the one later decisions measure from
        self._fill_depths([r], images, newest=not later)
        if not later:
            self._kf_index = r.index
        self.refined_keyframes.append(r.index)

    def _turned_past(self, T_kf_cur: np.ndarray) -> bool:
        """The "motion" keyframes' rotation test: ``T_kf_cur`` turns by more than
        ``keyframe_rotation_deg``."""
        return rotation_angle_deg(T_kf_cur) > self.config.keyframe_rotation_deg

    def _fill_depths(self, keyframes: list[TrackResult], images: dict[int, np.ndarray], newest: bool = True) -> None:
        """Predict the depth (and descriptor) of ``keyframes``; with ``newest`` the last of them
        becomes the depth keyframe decisions and fallbacks use."""
        if not keyframes:
            return
        depth, desc = self.depth_fn(np.stack([images[r.index] for r in keyframes]))
        depth = np.asarray(depth, dtype=np.float32)
        for i, r in enumerate(keyframes):
            d = depth[i]
            if not np.all(np.isfinite(d)) or not np.any(d > 0):
                if self._last_depth is None:
                    raise FrontendError(f"tracker: frame {r.index}: depth network gave no finite depth")
                d = self._last_depth
                r.fallback = r.fallback + ("depth",)
                self.fallback_frames.append((r.index, "depth"))
            r.depth = d
            r.descriptor = None if desc is None else np.asarray(desc[i], dtype=np.float32)
            if newest:
                self._last_depth = d
        if newest:
            self._depth_scale = float(np.median(self._last_depth[self._last_depth > 0]))

