"""The label-free judge of an adaptation: does the trajectory the run will track agree better with
the frames' own epipolar geometry, on frames the adaptation never trained on?

Adaptation (:mod:`scslam.training.adapt`) trains on most of the input and holds back a few blocks
of consecutive frames (:func:`holdout_blocks`). On those blocks the judge

1. builds a reference that owes nothing to the networks (:func:`epipolar_reference`): for pairs
   of frames ``gap`` apart, SIFT features of the frames *at their native resolution* (a 640x480
   kitchen frame gives hundreds of matches where the networks' 160x128 gives tens), matched with
   the ratio test, the essential matrix by MAGSAC and its decomposition: the relative rotation of
   every pair, and the direction of travel of the pairs whose parallax left after undoing that
   rotation is large enough to fix it;
2. tracks each block as the run would (the run's own tracker settings, refinement included; no
   map) with the networks to be judged (:func:`track_blocks`);
3. scores the tracked relative poses against the reference (:func:`score_poses`): the median
   rotation error and the median error of the direction of travel, in degrees.

Lower is better; :meth:`TrajectoryScore.error` combines the two. It measures what the run's
odometry edges are made of, and it cannot see the length of each translation: a scale that
drifts from block to block, or depth that is wrong where the trajectory is right (the map), go
unnoticed. ``docs/adaptation.md`` says what it was measured against.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

#: Frames of the input held back from adaptation (in blocks) for the judge and its reference.
HOLDOUT_FRACTION = 0.2
#: Most and fewest frames of one held-back block; at most this many blocks.
BLOCK_MIN, BLOCK_MAX, MAX_BLOCKS = 8, 25, 4
#: SIFT features per native frame; Lowe's ratio; MAGSAC threshold in native pixels.
SIFT_FEATURES, RATIO, RANSAC_PX = 2000, 0.8, 1.0
#: Fewest essential-matrix inliers of a reference pair.
MIN_INLIERS = 40
#: The direction of travel of a pair counts where the median parallax left after undoing its
#: rotation reaches this fraction of the image width (0.6 px a frame at 640: the translation is
#: then at least a few times the error of a feature position).
MIN_PARALLAX = 0.01
#: The pair gap is the smallest of these whose median parallax reaches :data:`TARGET_PARALLAX`
#: of the image width (consecutive frames of a car, several of a hand-held camera at 30 Hz).
GAPS = (1, 2, 3, 4, 6, 8)
TARGET_PARALLAX = 0.02


def holdout_blocks(n: int, fraction: float = HOLDOUT_FRACTION) -> list[range]:
    """The blocks of ``n`` frames held back from adaptation: ``fraction`` of the frames (at
    least :data:`BLOCK_MIN` a block, at most :data:`BLOCK_MAX`), in up to :data:`MAX_BLOCKS`
    blocks, each at the end of an equal share of the sequence (so every part of the input is
    judged). ``[]`` where ``n`` is too short to spare a block."""
    if fraction <= 0 or n < 4 * BLOCK_MIN:
        return []
    want = max(BLOCK_MIN, int(round(fraction * n)))
    count = int(min(MAX_BLOCKS, max(1, want // BLOCK_MIN)))
    length = int(min(BLOCK_MAX, max(BLOCK_MIN, want // count)))
    share = n // count
    return [range((k + 1) * share - length, (k + 1) * share) for k in range(count)]


def kept_ranges(n: int, blocks: list[range]) -> list[range]:
    """The ranges of ``n`` frames between the held-back ``blocks`` (what adaptation trains on)."""
    out, start = [], 0
    for b in sorted(blocks, key=lambda r: r.start):
        if b.start > start:
            out.append(range(start, b.start))
        start = b.stop
    if start < n:
        out.append(range(start, n))
    return out


@dataclass
class ReferencePair:
    """The epipolar geometry of frames ``i`` and ``j``: ``R`` of ``T_j_i``, the unit direction
    ``t`` of its translation (None where the parallax is too small to fix it), the inliers and
    the median parallax after undoing the rotation, in pixels."""

    i: int
    j: int
    R: np.ndarray
    t: np.ndarray | None
    inliers: int
    parallax_px: float


def _grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


class _Features:
    def __init__(self, grey: np.ndarray, sift: Any):
        self.kp, self.desc = sift.detectAndCompute(grey, None)
        self.xy = np.float64([k.pt for k in self.kp]).reshape(-1, 2)


def _matches(a: _Features, b: _Features, matcher: Any) -> tuple[np.ndarray, np.ndarray]:
    if a.desc is None or b.desc is None or len(a.kp) < 2 or len(b.kp) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    good = [m for m, n in (p for p in matcher.knnMatch(a.desc, b.desc, k=2) if len(p) == 2)
            if m.distance < RATIO * n.distance]
    return a.xy[[m.queryIdx for m in good]], b.xy[[m.trainIdx for m in good]]


def _pair(i: int, j: int, a: _Features, b: _Features, K: np.ndarray, width: int, matcher: Any) -> ReferencePair | None:
    p, q = _matches(a, b, matcher)
    if len(p) < MIN_INLIERS:
        return None
    E, mask = cv2.findEssentialMat(p, q, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=RANSAC_PX)
    if E is None or E.shape != (3, 3) or mask is None:
        return None
    inl = mask.ravel().astype(bool)
    if inl.sum() < MIN_INLIERS:
        return None
    _, R, t, pose_mask = cv2.recoverPose(E, p[inl], q[inl], K)
    # parallax left after undoing the rotation: where the infinite homography K R K^-1 puts p
    H = K @ R @ np.linalg.inv(K)
    ph = np.c_[p[inl], np.ones(inl.sum())] @ H.T
    parallax = float(np.median(np.linalg.norm(ph[:, :2] / ph[:, 2:3] - q[inl], axis=1)))
    direction = t.ravel() / max(np.linalg.norm(t), 1e-12) if parallax >= MIN_PARALLAX * width else None
    return ReferencePair(i, j, R, direction, int(inl.sum()), parallax)


def epipolar_reference(frames: dict[int, np.ndarray], K: np.ndarray, blocks: list[range],
                       gap: int | None = None) -> tuple[list[ReferencePair], int]:
    """The reference pairs ``(i, i + gap)`` and ``(i, i + 2 gap)`` inside each block of ``blocks`` (positions of the
    frames of ``frames``: native-resolution ``uint8`` images, grey or RGB, with ``K`` their 3x3
    intrinsics) and the gap used: ``gap``, or the smallest of :data:`GAPS` (at most half a block)
    whose median parallax reaches :data:`TARGET_PARALLAX` of the width on a few pairs."""
    sift = cv2.SIFT_create(nfeatures=SIFT_FEATURES)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    K = np.asarray(K, dtype=np.float64)
    feats = {i: _Features(_grey(frames[i]), sift) for b in blocks for i in b}
    width = _grey(next(iter(frames.values()))).shape[1]
    longest = max((len(b) for b in blocks), default=0)
    if gap is None:
        gap = 1
        for g in (g for g in GAPS if g <= max(1, longest // 2)):
            samples = [_pair(b.start + k, b.start + k + g, feats[b.start + k], feats[b.start + k + g], K, width, matcher)
                       for b in blocks for k in (0, len(b) // 2) if b.start + k + g < b.stop]
            par = [s.parallax_px for s in samples if s is not None]
            gap = g
            if par and float(np.median(par)) >= TARGET_PARALLAX * width:
                break
    pairs = []
    for step in (gap, 2 * gap):  # the wider pairs fix the direction of travel better
        for b in blocks:
            for i in range(b.start, b.stop - step):
                pair = _pair(i, i + step, feats[i], feats[i + step], K, width, matcher)
                if pair is not None:
                    pairs.append(pair)
    return pairs, gap


def _angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


#: Weight of the direction-of-travel error in :attr:`TrajectoryScore.error`.
DIRECTION_WEIGHT = 0.1


@dataclass
class TrajectoryScore:
    """Agreement of a trajectory with the reference: median rotation error and median error of
    the direction of travel (degrees) over ``pairs`` and ``direction_pairs`` reference pairs."""

    rotation_deg: float
    direction_deg: float
    pairs: int
    direction_pairs: int
    rotation_errors: list[float] = field(default_factory=list, repr=False)
    direction_errors: list[float] = field(default_factory=list, repr=False)

    @property
    def error(self) -> float:
        """One figure, lower is better: the two medians in degrees, the direction's weighted by
        :data:`DIRECTION_WEIGHT` (a heading error of a degree misplaces the path about as
        much as a rotation error of a tenth of one)."""
        parts = [self.rotation_deg] if math.isfinite(self.rotation_deg) else []
        if math.isfinite(self.direction_deg):
            parts.append(DIRECTION_WEIGHT * self.direction_deg)
        return float(sum(parts)) if parts else math.nan

    def as_dict(self) -> dict:
        return {"rotation_deg": round(self.rotation_deg, 4), "direction_deg": round(self.direction_deg, 3),
                "error": round(self.error, 4), "pairs": self.pairs, "direction_pairs": self.direction_pairs}


def score_poses(poses: dict[int, np.ndarray], reference: list[ReferencePair]) -> TrajectoryScore:
    """Score the ``T_world_cam`` ``poses`` (position -> 4x4) on the reference pairs both ends of
    which they hold."""
    rot, dirs = [], []
    for p in reference:
        if p.i not in poses or p.j not in poses:
            continue
        T = np.linalg.inv(poses[p.j]) @ poses[p.i]  # T_j_i
        rot.append(_angle_deg(p.R.T @ T[:3, :3]))
        if p.t is not None:
            t = T[:3, 3]
            n = float(np.linalg.norm(t))
            dirs.append(180.0 if n < 1e-12 else math.degrees(math.acos(float(np.clip(t @ p.t / n, -1.0, 1.0)))))
    med = (lambda v: float(np.median(v)) if v else math.nan)
    return TrajectoryScore(med(rot), med(dirs), len(rot), len(dirs), rot, dirs)


def track_blocks(cfg: Any, frames: Any, blocks: list[range], front_end: Any, size: tuple[int, int],
                 native: Any = None) -> dict[int, np.ndarray]:
    """Track each block of ``frames`` (``frames[i]`` = ``(image, K)`` at the reading size, as
    :class:`scslam.training.sources.InMemory`) on its own, as the run would (``cfg``'s tracker
    and refinement, no loop closure across blocks, no map; ``native``: the input at its own size,
    ``native[i].image`` handed to the refinement as the run's reader does), with ``front_end``;
    the optimised ``T_world_cam`` of every frame of the blocks, by position."""
    from scslam.slam.api import Slam
    from scslam.training.sources import full_frame

    run_cfg = copy.deepcopy(cfg)
    run_cfg.tsdf.enabled = False
    out: dict[int, np.ndarray] = {}
    for b in blocks:
        K = np.asarray(frames[b.start][1], dtype=np.float64)
        with Slam(front_end, K, config=run_cfg, size=size) as slam:
            for i in b:
                slam.track(frames[i][0], float(i), full_image=full_frame(native, i, frames[i][0]))
            result = slam.finish()
        for k, i in enumerate(b):
            out[i] = np.asarray(result.opt[k], dtype=np.float64)
    return out


def network_front_end(depth_net: Any, pose_net: Any, size: tuple[int, int], batch: int) -> Any:
    """A front end of the torch networks at ``size`` (eval mode: the caller restores training)."""
    from frontend.inference import DepthPredictor, PosePredictor
    from scslam.slam.frontends import NetworkFrontEnd

    depth_net.eval()
    pose_net.eval()
    return NetworkFrontEnd(DepthPredictor(depth_net, size=size, batch_size=batch, bf16=False),
                           PosePredictor(pose_net, size=size, batch_size=batch, bf16=False))
