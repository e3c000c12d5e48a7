"""Loop closure: retrieval by a global descriptor, verification by ORB matches and PnP RANSAC.

For each new keyframe ``j`` the detector ranks the stored keyframes, except the most recent ones,
by the cosine similarity of a global descriptor: a vector handed in by the caller (for instance
pooled encoder features), or by default a small blurred, zero-mean, unit-norm grey thumbnail
computed here. The best few candidates ``i`` are verified geometrically: ORB features of ``j``
are matched to those of ``i`` (Lowe's ratio test), the matched features of ``i`` are lifted to 3-D
with ``i``'s depth map, and ``cv2.solvePnPRansac`` estimates the pose of ``j`` in ``i``. Because
the 3-D points carry ``i``'s depth units (network units for learned depth), the loop transform
comes out in the same units as the odometry. A candidate is accepted when

- the inlier count and the inlier ratio (inliers / ratio-test matches) pass their thresholds
  (PnP is not even tried when there are fewer matches than ``min_inliers``);
- the pose is well constrained: the standard deviation of ``j``'s position, propagated from the
  inliers' reprojection residuals through the PnP Jacobian, is small against the scene's depth.
  Inliers that all lie far away or in one corner of the image (a street's vanishing point) leave
  the distance along the viewing direction ill-determined: such a pose can be off by a tenth of
  the baseline while every other figure looks good;
- the candidate's depth, moved into the query by the pose, agrees with the query's depth;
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
  after a lap is larger than a block), but not this one when both are verified.

Features on depth discontinuities (silhouettes of facades, poles and trees, where ORB likes to
fire) get no 3-D point: their depth could belong to either side of the edge, and a point on the
wrong side still reprojects within the RANSAC threshold on a short baseline, biasing the pose.

The detector keeps, per keyframe, only its descriptor, its ORB features with their 3-D points
(extracted once, when the keyframe is added) and a coarse grid of its depth, never the images or
depth maps. With ``spill_dir`` the features (about 100 kB a keyframe) go to one ``.npz`` file per
keyframe and are read back only when the keyframe is a candidate, so the detector's memory stays
at its descriptors (2 kB a keyframe for 512 float32 values) on long sequences; the results are
the same either way.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from backend.util import as_intrinsics, as_pose
from backend.config import LoopClosureConfig
from backend.errors import BackendError



@dataclass
class LoopCandidate:
    """The verification record of one candidate pair.

    Attributes:
        i: the older (matched) keyframe id.
        j: the query keyframe id.
        score: global descriptor cosine similarity.
        matches: ratio-test ORB matches whose feature in ``i`` has a 3-D point.
        inliers: PnP RANSAC inliers.
        inlier_ratio: ``inliers / matches`` (0 without matches).
        accepted: whether both thresholds passed.
        T_i_j: (4, 4) float64 pose of ``j`` in ``i`` (maps frame ``j`` into frame ``i``),
            translation in ``i``'s depth units; None when PnP failed. Feed it to
            ``PoseGraph.add_loop(i, j, T_i_j)``.
        depth_consistency: fraction of ``i``'s depth grid that agrees with ``j``'s depth under
            the estimated pose and scale; nan when the query's depth was not given.
        scale_i_j: one depth unit of ``j`` in units of ``i`` (median over inliers), when the
            query's depth was given and is valid at the inliers; else None. For Sim(3) graphs:
            ``PoseGraph.add_loop(i, j, T_i_j, scale=scale_i_j)``.
        reason: ``"accepted"`` or why not (``"no matches"``, ``"few matches"`` (fewer than
            ``min_inliers``: PnP not tried), ``"pnp failed"``, ``"few inliers"``,
            ``"low inlier ratio"``, ``"uncertain pose"``, ``"inconsistent depth"``,
            ``"inconsistent odometry"``, ``"ambiguous place"``).
        position_sigma: standard deviation of ``j``'s position in ``i`` as a fraction of ``i``'s
            median depth (see ``LoopClosureConfig.max_position_sigma``); nan without a pose.
        drift: distance between the loop's and the odometry's translation of ``T_i_j`` as a
            fraction of the path from ``i`` to ``j`` plus ``i``'s median depth (see
            ``LoopClosureConfig.max_drift``); nan without odometry poses.
    """

    i: int
    j: int
    score: float
    matches: int
    inliers: int
    inlier_ratio: float
    accepted: bool
    T_i_j: np.ndarray | None
    depth_consistency: float
    scale_i_j: float | None
    reason: str
    position_sigma: float = math.nan
    drift: float = math.nan


@dataclass
class _Features:
    keypoints: np.ndarray  # (N, 2) float32 pixel coordinates
    descriptors: np.ndarray  # (N, 32) uint8 ORB
    depth: np.ndarray | None  # (N,) float64 depth at the keypoints (nan where invalid)
    image_shape: tuple[int, int]  # (H, W) of the image the keypoints live in
    points: np.ndarray | None = None  # (N, 3) camera-frame points, after lift()
    grid: np.ndarray | None = None  # (M, 3) coarse camera-frame points of the depth map
    median_depth: float = math.nan  # median valid depth of the depth map, after lift()


def _grey(image: np.ndarray, name: str) -> np.ndarray:
    image = np.asarray(image)
    if (
        image.dtype != np.uint8
        or image.ndim not in (2, 3)
        or (image.ndim == 3 and image.shape[2] != 3)
    ):
        raise BackendError(
            f"{name}: expected a uint8 HxWx3 RGB (or HxW grey) image, got {image.dtype} {image.shape}"
        )
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def _depth_map(depth, name: str = "depth") -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise BackendError(f"{name}: expected an (H, W) depth map, got shape {depth.shape}")
    return depth


def thumbnail_descriptor(image: np.ndarray, size: tuple[int, int] = (16, 12)) -> np.ndarray:
    """Default global descriptor: blurred grey thumbnail, zero mean, unit norm.

    Args:
        image: (H, W, 3) uint8 RGB or (H, W) uint8 grey.
        size: (width, height) of the thumbnail.

    Returns:
        (width * height,) float32 unit vector.
    """
    grey = _grey(image, "thumbnail_descriptor")
    small = cv2.resize(grey, tuple(int(s) for s in size), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small.astype(np.float32), (3, 3), 0).reshape(-1)
    small -= small.mean()
    norm = float(np.linalg.norm(small))
    return small / norm if norm > 0 else small


def position_sigma(points: np.ndarray, residuals: np.ndarray, K: np.ndarray) -> float:
    """Standard deviation of a camera's position estimated by PnP from its inliers.

    The pose is perturbed on the left, ``P' = (I + [w]x) P + v``; then ``v`` is the displacement
    of the camera centre (in camera axes), and the covariance of ``(w, v)`` is
    ``s^2 (J^T J)^-1``, ``J`` the Jacobian of the pinhole projections and ``s`` the residuals'
    RMS (at least 0.5 px, so that a perfect fit does not read as a perfect pose).

    Args:
        points: (N, 3) inliers in the camera frame (any depth units).
        residuals: (N, 2) their reprojection errors, pixels.
        K: (3, 3) intrinsics.

    Returns:
        ``sqrt(trace(cov(v)))`` in the points' units; ``inf`` when the pose is unconstrained
        (fewer than 4 points, or a singular system).
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(residuals, dtype=np.float64).reshape(-1, 2)
    n = len(P)
    if n < 4 or len(r) != n:
        return math.inf
    K = np.asarray(K, dtype=np.float64)
    X, Y, Z = P[:, 0], P[:, 1], np.maximum(P[:, 2], 1e-12)
    du = np.stack([K[0, 0] / Z, K[0, 1] / Z, -(K[0, 0] * X + K[0, 1] * Y) / Z**2], axis=1)
    dv = np.stack([np.zeros(n), K[1, 1] / Z, -K[1, 1] * Y / Z**2], axis=1)
    skew = np.zeros((n, 3, 3))  # [P]x; dP'/dw = -[P]x, dP'/dv = I
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -P[:, 2], P[:, 1], -P[:, 0]
    skew -= np.swapaxes(skew, 1, 2)
    J = np.empty((2 * n, 6))
    J[0::2, :3] = -np.einsum("nk,nkl->nl", du, skew)
    J[1::2, :3] = -np.einsum("nk,nkl->nl", dv, skew)
    J[0::2, 3:], J[1::2, 3:] = du, dv
    s2 = max(float(np.sum(r**2)) / max(2 * n - 6, 1), 0.25)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return math.inf
    var = float(np.trace(cov[3:, 3:]))
    return math.sqrt(var) if math.isfinite(var) and var >= 0 else math.inf


def _unit(descriptor: np.ndarray) -> np.ndarray:
    d = np.asarray(descriptor, dtype=np.float32).reshape(-1)
    if d.size == 0 or not np.all(np.isfinite(d)):
        raise BackendError("descriptor: expected a non-empty finite vector")
    n = float(np.linalg.norm(d))
    return d / n if n > 0 else d


class _Verifier:
    """ORB extraction, matching, PnP and the depth check, shared by verify_pair and LoopDetector."""

    def __init__(self, K: np.ndarray, config: LoopClosureConfig) -> None:
        self.K = as_intrinsics(K)
        self.config = config
        self.orb = cv2.ORB_create(nfeatures=int(config.orb_features))
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def _valid(self, z: np.ndarray) -> np.ndarray:
        z = z.astype(np.float64)
        bad = ~np.isfinite(z) | (z <= self.config.min_depth) | (z > self.config.max_depth)
        z[bad] = np.nan
        return z

    @staticmethod
    def _pixels(depth_shape, uv: np.ndarray, image_shape) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the depth-map pixels that hold image points ``uv`` (N, 2); pixel
        centres at integer coordinates, as OpenCV's keypoints, at either resolution."""
        H, W = image_shape
        h, w = depth_shape
        cols = np.clip(np.floor((uv[:, 0] + 0.5) * (w / W)).astype(np.int64), 0, w - 1)
        rows = np.clip(np.floor((uv[:, 1] + 0.5) * (h / H)).astype(np.int64), 0, h - 1)
        return rows, cols

    def _sample(self, depth: np.ndarray, uv: np.ndarray, image_shape) -> np.ndarray:
        """Depth at image points ``uv`` (N, 2), the depth map being of any resolution."""
        rows, cols = self._pixels(depth.shape, uv, image_shape)
        return self._valid(depth[rows, cols])

    def _sample_smooth(self, depth: np.ndarray, uv: np.ndarray, image_shape) -> np.ndarray:
        """As :meth:`_sample`, nan also where the depth jumps by more than ``max_depth_step``
        (relative) within the 3x3 pixels around the point, or where one of them is invalid."""
        z = self._sample(depth, uv, image_shape)
        step = float(self.config.max_depth_step)
        if step <= 0 or not len(z):
            return z
        d = self._valid(depth)
        d = np.where(np.isfinite(d), d, 0.0).astype(np.float32)
        box = np.ones((3, 3), np.uint8)
        hi = cv2.dilate(d, box, borderType=cv2.BORDER_REPLICATE)
        lo = cv2.erode(d, box, borderType=cv2.BORDER_REPLICATE)
        rows, cols = self._pixels(depth.shape, uv, image_shape)
        lo, hi = lo[rows, cols].astype(np.float64), hi[rows, cols].astype(np.float64)
        z[(lo <= 0) | (hi - lo > step * z)] = np.nan  # comparisons with nan are False
        return z

    def _backproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        K = self.K
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x * z, y * z, z], axis=1)

    def features(self, image, depth) -> _Features:
        """ORB features of ``image``, with the depth at each (nan where invalid) when given."""
        grey = _grey(image, "image")
        shape = grey.shape[:2]
        depth = None if depth is None else _depth_map(depth)
        keypoints, descriptors = self.orb.detectAndCompute(grey, None)
        if descriptors is None or not keypoints:
            uv = np.zeros((0, 2), np.float32)
            descriptors = np.zeros((0, 32), np.uint8)
        else:
            uv = np.array([k.pt for k in keypoints], dtype=np.float32)
        z = None if depth is None else self._sample_smooth(depth, uv, shape)
        return _Features(uv, descriptors, z, shape)

    def lift(self, f: _Features, depth) -> _Features:
        """Keep the features with valid depth, back-project them, and add the coarse depth grid."""
        if f.depth is None:
            raise BackendError("depth: a keyframe needs a depth map to be matched against")
        depth = _depth_map(depth)
        valid = np.isfinite(f.depth)
        points = self._backproject(f.keypoints[valid].astype(np.float64), f.depth[valid])
        H, W = f.image_shape
        gw, gh = (int(n) for n in self.config.grid_size)
        u, v = np.meshgrid((np.arange(gw) + 0.5) * W / gw, (np.arange(gh) + 0.5) * H / gh)
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        z = self._sample(depth, uv, f.image_shape)
        ok = np.isfinite(z)
        grid = self._backproject(uv[ok], z[ok])
        all_z = self._valid(depth)
        all_z = all_z[np.isfinite(all_z)]
        median = float(np.median(all_z)) if all_z.size else math.nan
        return _Features(
            f.keypoints[valid], f.descriptors[valid], f.depth[valid], f.image_shape, points, grid,
            median,
        )

    def _project(self, P: np.ndarray):
        in_front = P[:, 2] > 0
        pix = (P / np.where(in_front, P[:, 2], 1.0)[:, None]) @ self.K.T
        return pix[:, :2], in_front

    def _consistency(self, grid_i, T_j_i, scale, depth_j, image_shape) -> float:
        """Fraction of ``i``'s grid points seen by ``j`` whose depth agrees with ``j``'s."""
        P = grid_i @ T_j_i[:3, :3].T + T_j_i[:3, 3]
        uv, ok = self._project(P)
        H, W = image_shape
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        if not ok.any():
            return 0.0
        zj = self._sample(depth_j, uv[ok], image_shape) * scale  # in i's units
        zi = P[ok, 2]
        seen = np.isfinite(zj)
        if not seen.any():
            return 0.0
        agree = np.abs(zi[seen] - zj[seen]) <= self.config.depth_tolerance * zj[seen]
        return float(agree.mean())

    def verify(
        self, i, j, score, fi: _Features, fj: _Features, depth_j=None, odometry=None
    ) -> LoopCandidate:
        """Verify candidate ``i`` for query ``j``; ``odometry``: None or ``(T_i_j, path)``, the
        odometry's relative pose and the path length between the two (depth units)."""
        c = self.config
        record = LoopCandidate(
            i, j, float(score), 0, 0, 0.0, False, None, math.nan, None, "no matches", math.nan
        )
        if fi.points is None or len(fi.descriptors) < 2 or len(fj.descriptors) < 2:
            return record
        pairs = self.matcher.knnMatch(fj.descriptors, fi.descriptors, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < c.ratio * m[1].distance]
        record.matches = len(good)
        if len(good) < max(int(c.min_inliers), 6):  # PnP could not find enough inliers
            record.reason = "few matches" if good else "no matches"
            return record
        qidx = np.array([m.queryIdx for m in good])
        obj = fi.points[np.array([m.trainIdx for m in good])]
        img = fj.keypoints[qidx].astype(np.float64)
        cv2.setRNGSeed(int(c.seed))
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            self.K,
            None,
            iterationsCount=int(c.ransac_iterations),
            reprojectionError=float(c.reprojection_error),
            confidence=float(c.ransac_confidence),
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inliers is None or len(inliers) < 4:
            record.reason = "pnp failed"
            return record
        inl = inliers.reshape(-1)
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], self.K, None, rvec, tvec)
        T_j_i = np.eye(4)
        T_j_i[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_j_i[:3, 3] = tvec.reshape(3)
        # Inliers are counted again at the refined pose, with the same threshold.
        P = obj @ T_j_i[:3, :3].T + T_j_i[:3, 3]
        uv, in_front = self._project(P)
        inl = np.flatnonzero(in_front & (np.linalg.norm(uv - img, axis=1) <= c.reprojection_error))
        record.inliers = int(len(inl))
        if math.isfinite(fi.median_depth) and fi.median_depth > 0:
            sigma = position_sigma(P[inl], uv[inl] - img[inl], self.K)
            record.position_sigma = sigma / fi.median_depth
        record.inlier_ratio = record.inliers / record.matches
        record.T_i_j = np.linalg.inv(T_j_i)
        if odometry is not None and math.isfinite(fi.median_depth):
            T_odo, path = odometry
            gap = float(np.linalg.norm(record.T_i_j[:3, 3] - T_odo[:3, 3]))
            record.drift = gap / (float(path) + fi.median_depth)
        if fj.depth is not None and len(inl):
            zq = fj.depth[qidx[inl]]
            known = np.isfinite(zq)
            if known.sum() >= 3:
                record.scale_i_j = float(np.median(P[inl][known, 2] / zq[known]))
        if depth_j is not None and fi.grid is not None:
            scale = record.scale_i_j if record.scale_i_j is not None else 1.0
            record.depth_consistency = self._consistency(
                fi.grid, T_j_i, scale, _depth_map(depth_j), fj.image_shape
            )
        if record.inliers < c.min_inliers:
            record.reason = "few inliers"
        elif record.inlier_ratio < c.min_inlier_ratio:
            record.reason = "low inlier ratio"
        elif not record.position_sigma <= c.max_position_sigma:  # nan fails too
            record.reason = "uncertain pose"
        elif record.depth_consistency < c.min_depth_consistency:  # False for nan
            record.reason = "inconsistent depth"
        elif record.drift > c.max_drift:  # False for nan (no odometry)
            record.reason = "inconsistent odometry"
        else:
            record.accepted = True
            record.reason = "accepted"
        return record


def verify_pair(
    image_i: np.ndarray,
    depth_i: np.ndarray,
    image_j: np.ndarray,
    K: np.ndarray,
    config: LoopClosureConfig | None = None,
    depth_j: np.ndarray | None = None,
    i: int = 0,
    j: int = 1,
) -> LoopCandidate:
    """Verify one pair geometrically: ORB + ratio test, then PnP RANSAC on ``i``'s depth.

    Args:
        image_i: (H, W, 3) uint8 RGB of the older keyframe.
        depth_i: (h, w) float depth of ``image_i`` (any resolution; sampled at the features).
        image_j: (H, W, 3) uint8 RGB of the query keyframe.
        K: (3, 3) intrinsics of the (H, W) images.
        config: thresholds; default :class:`LoopClosureConfig`.
        depth_j: optional (h, w) depth of the query: measures ``scale_i_j`` and enables the
            depth-consistency check (without it the check is skipped).
        i, j: ids written into the record.

    Returns:
        The :class:`LoopCandidate` record (``score`` is nan: no retrieval took place).
    """
    verifier = _Verifier(K, config if config is not None else LoopClosureConfig())
    fi = verifier.lift(verifier.features(image_i, depth_i), depth_i)
    fj = verifier.features(image_j, depth_j)
    return verifier.verify(i, j, math.nan, fi, fj, depth_j)


_SPILLED = ("keypoints", "descriptors", "depth", "points", "grid")


class _FeatureStore:
    """The keyframes' lifted :class:`_Features`, in memory or one ``.npz`` file each in a folder
    (read back exactly: same arrays, same dtypes). The median depths stay in memory."""

    def __init__(self, spill_dir: str | os.PathLike | None = None) -> None:
        self._dir = None if spill_dir is None else Path(spill_dir)
        if self._dir is not None:
            try:
                self._dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise BackendError(f"loop closure spill folder {self._dir}: cannot create it ({exc})") from exc
        self._items: list[_Features | Path] = []
        self._shapes: list[tuple[int, int]] = []
        self.median_depth: list[float] = []

    def __len__(self) -> int:
        return len(self._items)

    def append(self, f: _Features) -> None:
        self.median_depth.append(f.median_depth)
        self._shapes.append(f.image_shape)
        if self._dir is None:
            self._items.append(f)
            return
        path = self._dir / f"features_{len(self._items):06d}.npz"
        try:
            np.savez(path, **{k: getattr(f, k) for k in _SPILLED})
        except OSError as exc:
            raise BackendError(f"{path}: cannot write loop-closure features ({exc})") from exc
        self._items.append(path)

    def __getitem__(self, k: int) -> _Features:
        item = self._items[k]
        if isinstance(item, _Features):
            return item
        try:
            with np.load(item) as z:
                arrays = {name: z[name] for name in _SPILLED}
        except (OSError, ValueError, KeyError) as exc:
            raise BackendError(f"{item}: cannot read loop-closure features back ({exc})") from exc
        return _Features(arrays["keypoints"], arrays["descriptors"], arrays["depth"], self._shapes[k],
                         arrays["points"], arrays["grid"], self.median_depth[k])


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
        spill_dir: str | os.PathLike | None = None,
    ) -> None:
        """``spill_dir``: keep the keyframes' features in ``.npz`` files there instead of in
        memory (created if missing; the caller removes it)."""
        self.config = config if config is not None else LoopClosureConfig()
        self._verifier = _Verifier(K, self.config)
        self._ids: list[int] = []
        self._descriptors: list[np.ndarray] = []
        self._features = _FeatureStore(spill_dir)
        self._poses: list[np.ndarray] = []  # odometry T_world_kf, when handed in
        self._path: list[float] = []  # path length from the first keyframe (depth units)

    def __len__(self) -> int:
        return len(self._ids)

    def _flag_ambiguous(self, records: list[LoopCandidate]) -> None:
        """Reject every accepted candidate of this query when two of them put the query at
        places that the odometry keeps apart: the query looks like two different places (a
        repeated block seen at its true revisit and at a copy), and which one it is cannot be
        told from the images."""
        where = {self._ids[k]: k for k in range(len(self._ids))}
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
    ) -> list[LoopCandidate]:
        """Query the database with keyframe ``index``, then store it.

        Args:
            index: keyframe id (unique; ids need not be consecutive).
            image: (H, W, 3) uint8 RGB.
            depth: (h, w) float depth of this keyframe (its own units; any resolution).
            descriptor: optional (D,) global descriptor; default :func:`thumbnail_descriptor`.
                Use the same kind for every keyframe.
            pose: optional (4, 4) ``T_world_kf`` of this keyframe by odometry (frame-to-frame
                chaining, in depth units): enables the drift check. Give it for every keyframe
                or for none.

        Returns:
            One :class:`LoopCandidate` per verified candidate, best descriptor score first
            (empty while the database holds no eligible keyframe).
        """
        index = int(index)
        if index in self._ids:
            raise BackendError(f"add_keyframe: keyframe {index} was already added")
        c = self.config
        d = (
            thumbnail_descriptor(image, c.thumbnail_size)
            if descriptor is None
            else _unit(descriptor)
        )
        if self._descriptors and d.shape != self._descriptors[0].shape:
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
        feats = self._verifier.features(image, depth)
        path = None  # path length from the first keyframe to this one, by odometry
        if pose is not None:
            last = self._poses[-1][:3, 3] if self._poses else pose[:3, 3]
            step = float(np.linalg.norm(pose[:3, 3] - last))
            path = (self._path[-1] if self._path else 0.0) + step
        records: list[LoopCandidate] = []
        eligible = len(self._ids) - int(c.exclude_recent)
        if eligible > 0:
            scores = np.stack(self._descriptors[:eligible]) @ d
            for k in self._pick(scores):
                odometry = None
                if pose is not None:
                    odometry = (np.linalg.inv(self._poses[k]) @ pose, path - self._path[k])
                records.append(
                    self._verifier.verify(
                        self._ids[k], index, float(scores[k]), self._features[k], feats, depth,
                        odometry,
                    )
                )
        if pose is not None:
            self._flag_ambiguous(records)
            self._path.append(path)
            self._poses.append(pose)
        self._ids.append(index)
        self._descriptors.append(d)
        self._features.append(self._verifier.lift(feats, depth))
        return records
