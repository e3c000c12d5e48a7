"""Loop closure: retrieval by a global descriptor or by feature votes, verification by ORB
matches and PnP RANSAC.

For each new keyframe ``j`` the detector ranks the stored keyframes, except the most recent ones,
by the cosine similarity of a global descriptor: a vector handed in by the caller (for instance
pooled encoder features), or by default a small blurred, zero-mean, unit-norm grey thumbnail
computed here; or, with ``retrieval="votes"``, by the votes of the keyframes' own ORB features
(:mod:`backend.loop_retrieval`: a faiss index of each keyframe's strongest descriptors, which
ranks revisits under viewpoint change that a global descriptor misses). The best few candidates
``i`` are verified geometrically: ORB features of ``j`` are matched to those of ``i`` (Lowe's
ratio test), the matched features of ``i`` are lifted to 3-D with ``i``'s depth map, and
``cv2.solvePnPRansac`` estimates the pose of ``j`` in ``i``. Because
the 3-D points carry ``i``'s depth units (network units for learned depth), the loop transform
comes out in the same units as the odometry. PnP bends its rotation to absorb the learned depth's
smooth errors, so the essential matrix of the same matches (:mod:`backend.loop_epipolar`), which
does not use the depth, vets PnP's rotation (``max_rotation_gap_deg``); with
``loop_pose="epipolar"`` the loop's rotation and translation direction come from it and the depth
gives only the translation's length (PnP's pose is kept where the parallax is too small for the
essential matrix). A candidate is accepted when

- the inlier count and the inlier ratio (inliers / ratio-test matches) pass their thresholds
  (PnP is not even tried when there are fewer matches than ``min_inliers``);
- the pose is well constrained: the standard deviation of ``j``'s position, propagated from the
  inliers' reprojection residuals through the PnP Jacobian, is small against the scene's depth.
  Inliers that all lie far away or in one corner of the image (a street's vanishing point) leave
  the distance along the viewing direction ill-determined: such a pose can be off by a tenth of
  the baseline while every other figure looks good;
- PnP's rotation agrees with the epipolar one (``max_rotation_gap_deg``): where they differ by
  more, the depth is badly wrong there (or the place is not the same), whichever pose is used;
- the candidate's depth, moved into the query by the pose, agrees with the query's depth;
- the loop's translation is short against the candidate's median depth (``max_baseline``): a loop
  joins two views of one place; further apart, learned depth's errors bend the PnP pose;
- when the caller hands in the keyframes' odometry poses: the loop agrees with the odometry up to
  the drift the odometry may have gathered on the way from ``i`` to ``j`` (a fraction of the path
  travelled). Repeated, look-alike places (a street of identical houses, tiled walls) pass every
  check on the two images, since they *are* alike: only where the camera has been tells them
  apart. A false loop between copies a block apart claims a jump of a block against odometry
  that travelled that block;
- with odometry poses, the query's accepted candidates agree on where it is: two loops that put
  it at places the odometry keeps apart (by more than ``max_drift`` of the path between the two
  candidates, plus a median depth) mean that it looks like two places, and all of its loops are
  rejected. Copies of a block next to the true revisit pass the drift check (the drift allowed
  after a lap is larger than a block), but not this one when both are verified;
- with ``mutual`` (the default), the loop verifies the other way round too: the candidate's
  features matched into the query's and PnP on the *query's* depth pass the inlier, ratio and
  spread checks. A pose that one learned depth map bends to fit (a sideways step taken for a
  turn) is rarely well-determined on the other's; the loop keeps its forward pose.

Images are best handed in at the input's own size, with the keyframe's depth at whatever
resolution it has (the networks'): the depth is upsampled to the image where the features are
lifted, and ``add_keyframe(..., K=...)`` takes the intrinsics of that size. A 640x480 kitchen
frame gives ORB several times the matches of its 160x128 network copy, which found too few to
verify a revisit.

Features on depth discontinuities (silhouettes of facades, poles and trees, where ORB likes to
fire) get no 3-D point: their depth could belong to either side of the edge, and a point on the
wrong side still reprojects within the RANSAC threshold on a short baseline, biasing the pose.
The edge test looks at the 3x3 pixels of the depth map around a feature, whatever the image's size.

The detector keeps, per keyframe, only its descriptor, its ORB features with their 3-D points
(extracted once, when the keyframe is added) and a coarse grid of its depth, never the images or
depth maps. With ``spill_dir`` the features (about 100 kB a keyframe) go to one ``.npz`` file per
keyframe and are read back only when the keyframe is a candidate, so the detector's memory stays
at its descriptors (2 kB a keyframe for 512 float32 values) on long sequences; the results are
the same either way.

The geometric verification lives in :mod:`backend.loop_verification` and the per-keyframe
feature store in :mod:`backend.loop_features`; this module holds the descriptor and the detector.
"""

from __future__ import annotations

import dataclasses
import math
import os

import cv2
import numpy as np

from backend.config import LoopClosureConfig
from backend.errors import BackendError
from backend.loop_features import FeatureStore
from backend.loop_retrieval import VoteIndex, strongest
from backend.loop_verification import Features, LoopCandidate, Verifier, grey_image, position_sigma, verify_pair
from backend.util import as_intrinsics, as_pose

__all__ = ["LoopCandidate", "LoopClosureConfig", "LoopDetector", "position_sigma", "thumbnail_descriptor",
           "verify_pair"]


def thumbnail_descriptor(image: np.ndarray, size: tuple[int, int] = (16, 12)) -> np.ndarray:
    """Default global descriptor: blurred grey thumbnail, zero mean, unit norm.

    Args:
        image: (H, W, 3) uint8 RGB or (H, W) uint8 grey.
        size: (width, height) of the thumbnail.

    Returns:
        (width * height,) float32 unit vector.
    """
    grey = grey_image(image, "thumbnail_descriptor")
    small = cv2.resize(grey, tuple(int(s) for s in size), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small.astype(np.float32), (3, 3), 0).reshape(-1)
    small -= small.mean()
    norm = float(np.linalg.norm(small))
    return small / norm if norm > 0 else small


def _unit(descriptor: np.ndarray) -> np.ndarray:
    d = np.asarray(descriptor, dtype=np.float32).reshape(-1)
    if d.size == 0 or not np.all(np.isfinite(d)):
        raise BackendError("descriptor: expected a non-empty finite vector")
    n = float(np.linalg.norm(d))
    return d / n if n > 0 else d


def _keep_strongest(records: list[LoopCandidate], position: dict[int, int], window: int) -> None:
    """``LoopClosureConfig.best_only``: of one query's accepted loops whose candidates lie fewer
    than ``window`` keyframes apart (``position``: keyframe id -> place in the database), keep the
    one with the most PnP inliers (the first of equals) and refuse the others. Loops to distant
    candidates (two visits of the place) are kept side by side."""
    kept: list[LoopCandidate] = []
    for r in sorted((r for r in records if r.accepted), key=lambda r: -r.inliers):
        if any(abs(position[r.i] - position[k.i]) < window for k in kept):
            r.accepted, r.reason = False, "weaker than another loop"
        else:
            kept.append(r)


class LoopDetector:
    """Streaming loop detector: feed keyframes in order, get the verified candidates of each.

    Example::

        detector = LoopDetector(K, LoopClosureConfig())
        for kf in keyframes:
            for c in detector.add_keyframe(kf.id, kf.image, kf.depth, pose=kf.T_world_odometry):
                if c.accepted:
                    graph.add_loop(c.i, c.j, c.T_i_j)

    The odometry poses are optional (all keyframes or none): with them, loops that contradict
    the odometry by more than its allowed drift are rejected (``LoopClosureConfig.max_drift``).
    """

    def __init__(
        self, K: np.ndarray, config: LoopClosureConfig | None = None,
        spill_dir: str | os.PathLike | None = None, retrieval: str = "descriptor",
    ) -> None:
        """``spill_dir``: keep the keyframes' features in ``.npz`` files there instead of in
        memory (created if missing; the caller removes it). ``retrieval``: ``"descriptor"``
        ranks candidates by the global descriptor (handed in, or the thumbnail); ``"votes"`` by
        the votes of their ORB features (:mod:`backend.loop_retrieval`; descriptors handed in
        are then not used)."""
        if retrieval not in ("descriptor", "votes"):
            raise BackendError(f"LoopDetector: retrieval must be 'descriptor' or 'votes', got {retrieval!r}")
        self.config = config if config is not None else LoopClosureConfig()
        self.retrieval = retrieval
        self._votes = VoteIndex() if retrieval == "votes" else None
        self._pending: list[np.ndarray] = []  # vote descriptors of keyframes too recent to be candidates
        self._verifier = Verifier(K, self.config)
        # the way back confirms the place, not the pose (the loop keeps the forward one): its
        # rotation is not vetted again against the matches' epipolar rotation
        self._back = Verifier(K, dataclasses.replace(self.config, max_rotation_gap_deg=math.inf))
        self._ids: list[int] = []
        self._where: dict[int, int] = {}  # keyframe id -> its place in the database
        self._descriptors: list[np.ndarray] = []
        self._features = FeatureStore(spill_dir)
        self._poses: list[np.ndarray] = []  # odometry T_world_kf, when handed in
        self._path: list[float] = []  # path length from the first keyframe (depth units)
        self._Ks: list[np.ndarray | None] = []  # each keyframe's image intrinsics (None: the detector's K)

    def __len__(self) -> int:
        return len(self._ids)

    def _verify_back(self, record: LoopCandidate, query: Features, candidate: Features, K: np.ndarray | None) -> None:
        """``LoopClosureConfig.mutual``: verify the accepted ``record`` the other way round (the
        candidate's features matched into the ``query``'s, PnP on the query's depth, ``K`` the
        candidate image's intrinsics); record its verdict in ``record.reverse`` and refuse the
        loop unless it is accepted too. The pose stays the forward one."""
        back = self._back.verify(record.j, record.i, record.score, query, candidate, None, None, K)
        record.reverse = back.reason
        if not back.accepted:
            record.accepted, record.reason = False, "not verified back"

    def _flag_ambiguous(self, records: list[LoopCandidate]) -> None:
        """Reject every accepted candidate of this query when two of them put the query at
        places that the odometry keeps apart: the query looks like two different places (a
        repeated block seen at its true revisit and at a copy), and which one it is cannot be
        told from the images."""
        where = self._where
        accepted = [r for r in records if r.accepted]
        ambiguous = set()
        for n, a in enumerate(accepted):
            ka = where[a.i]
            pa = (self._poses[ka] @ a.T_i_j)[:3, 3]
            for b in accepted[n + 1:]:
                kb = where[b.i]
                pb = (self._poses[kb] @ b.T_i_j)[:3, 3]
                median = self._features.median_depth[ka]
                budget = self.config.max_drift * (abs(self._path[ka] - self._path[kb]) + median)
                if float(np.linalg.norm(pa - pb)) > budget:
                    ambiguous.update((id(a), id(b)))
        for r in accepted:
            if id(r) in ambiguous:
                r.accepted, r.reason = False, "ambiguous place"

    def _pick(self, scores: np.ndarray) -> list[int]:
        """Best-scoring database positions, at most ``num_candidates``, at least
        ``candidate_separation`` keyframes apart (neighbours of a wrong place look alike)."""
        c = self.config
        picked: list[int] = []
        for k in np.argsort(-scores, kind="stable"):
            if scores[k] < c.min_score or len(picked) == c.num_candidates:
                break
            if self._votes is not None and scores[k] <= 0:  # no feature of the query near it
                break
            if all(abs(int(k) - p) >= c.candidate_separation for p in picked):
                picked.append(int(k))
        return picked

    def add_keyframe(
        self,
        index: int,
        image: np.ndarray,
        depth: np.ndarray,
        descriptor: np.ndarray | None = None,
        pose: np.ndarray | None = None,
        K: np.ndarray | None = None,
    ) -> list[LoopCandidate]:
        """Query the database with keyframe ``index``, then store it.

        Args:
            index: keyframe id (unique; ids need not be consecutive).
            image: (H, W, 3) uint8 RGB, best at the input's own size (a frame shrunk to the
                networks' 160x128 holds too few ORB features to match a revisit).
            depth: (h, w) float depth of this keyframe (its own units; any resolution: it is
                upsampled to the image's size where features are lifted).
            descriptor: optional (D,) global descriptor; default :func:`thumbnail_descriptor`.
                Use the same kind for every keyframe.
            pose: optional (4, 4) ``T_world_kf`` of this keyframe by odometry (frame-to-frame
                chaining, in depth units): enables the drift check. Give it for every keyframe
                or for none.
            K: optional (3, 3) intrinsics of ``image``, when its size is not the one of the
                detector's ``K`` (e.g. the networks' frames give the detector's ``K`` and the
                full-size keyframe images are handed in here).

        Returns:
            One :class:`LoopCandidate` per verified candidate, best descriptor score first
            (empty while the database holds no eligible keyframe).
        """
        index = int(index)
        c = self.config
        d, pose, K = self._checked(index, image, descriptor, pose, K)
        feats = self._verifier.features(image, depth)
        path = None  # path length from the first keyframe to this one, by odometry
        if pose is not None:
            last = self._poses[-1][:3, 3] if self._poses else pose[:3, 3]
            step = float(np.linalg.norm(pose[:3, 3] - last))
            path = (self._path[-1] if self._path else 0.0) + step
        records: list[LoopCandidate] = []
        eligible = len(self._ids) - int(c.exclude_recent)
        votes = None if self._votes is None else strongest(feats.descriptors, feats.response)
        lifted = self._verifier.lift(feats, depth, K)
        if eligible > 0:
            scores = self._scores(d, votes, eligible)
            for k in self._pick(scores):
                odometry = None
                if pose is not None:
                    odometry = (np.linalg.inv(self._poses[k]) @ pose, path - self._path[k])
                fk = self._features[k]
                record = self._verifier.verify(self._ids[k], index, float(scores[k]), fk, feats, depth, odometry, K)
                if record.accepted and c.mutual:
                    self._verify_back(record, lifted, fk, self._Ks[k])
                records.append(record)
        if pose is not None:
            self._flag_ambiguous(records)
        if c.best_only:
            _keep_strongest(records, self._where, 2 * int(c.candidate_separation))
        if pose is not None:
            self._path.append(path)
            self._poses.append(pose)
        self._where[index] = len(self._ids)
        self._ids.append(index)
        if d is not None:
            self._descriptors.append(d)
        self._features.append(lifted)
        self._Ks.append(K)
        if votes is not None:
            self._queue_votes(votes)
        return records

    def _checked(self, index: int, image: np.ndarray, descriptor: np.ndarray | None, pose: np.ndarray | None,
                 K: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """``add_keyframe``'s inputs checked: ``(unit descriptor, pose, K)``; no descriptor (None)
        where retrieval is by votes."""
        if index in self._where:
            raise BackendError(f"add_keyframe: keyframe {index} was already added")
        if self._votes is not None:
            d = None
        elif descriptor is None:
            d = thumbnail_descriptor(image, self.config.thumbnail_size)
        else:
            d = _unit(descriptor)
        if d is not None and self._descriptors and d.shape != self._descriptors[0].shape:
            raise BackendError(
                f"add_keyframe({index}): descriptor has {d.shape[0]} entries, the database "
                f"{self._descriptors[0].shape[0]}"
            )
        if pose is not None:
            pose = as_pose(pose, f"add_keyframe({index}): pose")
        if self._ids and (pose is None) != (not self._poses):
            raise BackendError(
                f"add_keyframe({index}): give an odometry pose for every keyframe or for none"
            )
        return d, pose, None if K is None else as_intrinsics(K)

    def _scores(self, d: np.ndarray | None, votes: np.ndarray | None, eligible: int) -> np.ndarray:
        """The query's score against each of the ``eligible`` oldest keyframes: its feature votes
        (``retrieval="votes"``), or the cosine of the global descriptors."""
        if self._votes is not None:
            return self._votes.votes(votes)[:eligible]
        return np.stack(self._descriptors[:eligible]) @ d

    def _queue_votes(self, votes: np.ndarray) -> None:
        """Hold a keyframe's vote descriptors back until it is old enough to be a candidate."""
        self._pending.append(votes)
        while len(self._pending) > int(self.config.exclude_recent):
            self._votes.add(self._pending.pop(0))
