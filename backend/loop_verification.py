"""Geometric verification of a loop candidate: ORB features and ratio-test matches, PnP RANSAC on
the candidate's depth, then the pose's uncertainty, depth consistency and odometry checks.

See :mod:`backend.loop_closure` for the checks and why each is there; :class:`Verifier` is shared
by :func:`verify_pair` and :class:`backend.loop_closure.LoopDetector`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from backend.config import LoopClosureConfig
from backend.errors import BackendError
from backend.loop_epipolar import epipolar_pose, rays, rotation_angle_deg, translation
from backend.loop_retrieval import ratio_matches
from backend.util import as_intrinsics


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
            ``PoseGraph.add_loop(i, j, T_i_j)``. With ``loop_pose="epipolar"`` its
            rotation and translation direction come from the essential matrix and only the
            length from ``i``'s depth, except below ``min_parallax_deg`` (PnP's pose then).
        depth_consistency: fraction of ``i``'s depth grid that agrees with ``j``'s depth under
            the estimated pose and scale; nan when the query's depth was not given.
        scale_i_j: one depth unit of ``j`` in units of ``i`` (median over inliers), when the
            query's depth was given and is valid at the inliers; else None. For Sim(3) graphs:
            ``PoseGraph.add_loop(i, j, T_i_j, scale=scale_i_j)``.
        reason: ``"accepted"`` or why not (``"no matches"``, ``"few matches"`` (fewer than
            ``min_inliers``: PnP not tried), ``"pnp failed"``, ``"few inliers"``,
            ``"low inlier ratio"``, ``"uncertain pose"``, ``"inconsistent rotation"``,
            ``"inconsistent depth"``,
            ``"wide baseline"``, ``"inconsistent odometry"``, ``"not verified back"``
            (``LoopClosureConfig.mutual``), ``"ambiguous place"``, ``"weaker than another
            loop"`` (``LoopClosureConfig.best_only``)).
        position_sigma: standard deviation of ``j``'s position in ``i`` as a fraction of ``i``'s
            median depth, from PnP's inliers (see ``LoopClosureConfig.max_position_sigma``); nan
            without a pose.
        drift: distance between the loop's and the odometry's translation of ``T_i_j`` as a
            fraction of the path from ``i`` to ``j`` plus ``i``'s median depth (see
            ``LoopClosureConfig.max_drift``); nan without odometry poses.
        baseline: length of ``T_i_j``'s translation as a fraction of ``i``'s median depth (see
            ``LoopClosureConfig.max_baseline``); nan without a pose.
        rotation_gap_deg: angle between PnP's rotation and the epipolar one (see
            ``LoopClosureConfig.max_rotation_gap_deg``); nan without both, and, with PnP's loop
            pose, where the essential matrix was not needed (PnP's pose failed the inlier,
            inlier-ratio or position checks already, or the rotation check is off).
        parallax_deg: median parallax of the epipolar inliers, degrees; nan without them (as
            ``rotation_gap_deg``).
        reverse: with ``LoopClosureConfig.mutual``, the verdict of the verification the other way
            round (``"accepted"`` or its reason), run for loops the forward checks accept; ""
            where it did not run.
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
    baseline: float = math.nan
    rotation_gap_deg: float = math.nan
    parallax_deg: float = math.nan
    reverse: str = ""


@dataclass
class Features:
    keypoints: np.ndarray  # (N, 2) float32 pixel coordinates
    descriptors: np.ndarray  # (N, 32) uint8 ORB
    depth: np.ndarray | None  # (N,) float64 depth at the keypoints (nan where invalid)
    image_shape: tuple[int, int]  # (H, W) of the image the keypoints live in
    points: np.ndarray | None = None  # (N, 3) camera-frame points, after lift()
    grid: np.ndarray | None = None  # (M, 3) coarse camera-frame points of the depth map
    median_depth: float = math.nan  # median valid depth of the depth map, after lift()
    response: np.ndarray | None = None  # (N,) detector responses, before lift() (retrieval by votes)


def grey_image(image: np.ndarray, name: str) -> np.ndarray:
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


def depth_map(depth, name: str = "depth") -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise BackendError(f"{name}: expected an (H, W) depth map, got shape {depth.shape}")
    return depth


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


class Verifier:
    """ORB extraction, matching, PnP and the depth check, shared by verify_pair and LoopDetector."""

    def __init__(self, K: np.ndarray, config: LoopClosureConfig) -> None:
        self.K = as_intrinsics(K)
        self.config = config
        self.orb = cv2.ORB_create(nfeatures=int(config.orb_features))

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

    def _depth_at_image_size(self, depth: np.ndarray, shape) -> np.ndarray:
        """``depth`` (any resolution) bilinearly resized to the image's ``shape`` (H, W), nan where
        any of the depth pixels it blends is invalid, so a keypoint between two depth pixels gets
        their blend instead of the nearer one's value."""
        H, W = shape
        d = self._valid(depth)
        if d.shape == (H, W):
            return d
        bad = (~np.isfinite(d)).astype(np.float32)
        up = cv2.resize(np.where(np.isfinite(d), d, 0.0).astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
        bad_up = cv2.resize(bad, (W, H), interpolation=cv2.INTER_LINEAR)
        return np.where(bad_up > 0, np.nan, up.astype(np.float64))

    def _sample_smooth_full(self, depth: np.ndarray, uv: np.ndarray, shape) -> np.ndarray:
        """Depth at image points ``uv`` (N, 2) of an image of ``shape`` (H, W), from ``depth``
        upsampled to that size; nan on depth edges: where the depth over the window that covers
        the 3x3 pixels of the *depth map* around the point varies by more than ``max_depth_step``
        (relative), or holds an invalid pixel. The window grows with the upsampling factor, so
        the edge test means the same at any image size."""
        full = self._depth_at_image_size(depth, shape)
        rows, cols = self._pixels(full.shape, uv, shape)
        z = full[rows, cols]
        step = float(self.config.max_depth_step)
        if step <= 0 or not len(z):
            return z
        factor = max(shape[0] / depth.shape[0], shape[1] / depth.shape[1])
        r = max(1, int(math.ceil(factor * 1.5 - 0.5)))  # 1.5 depth pixels around the centre
        box = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        filled = np.where(np.isfinite(full), full, 0.0).astype(np.float32)
        hi = cv2.dilate(filled, box, borderType=cv2.BORDER_REPLICATE)[rows, cols].astype(np.float64)
        lo = cv2.erode(filled, box, borderType=cv2.BORDER_REPLICATE)[rows, cols].astype(np.float64)
        z[(lo <= 0) | (hi - lo > step * z)] = np.nan  # comparisons with nan are False
        return z

    def _backproject(self, uv: np.ndarray, z: np.ndarray, K: np.ndarray | None = None) -> np.ndarray:
        K = self.K if K is None else K
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x * z, y * z, z], axis=1)

    def features(self, image, depth) -> Features:
        """ORB features of ``image``, with the depth at each (nan where invalid or on a depth
        edge) when given; a depth map of another resolution is upsampled to the image's."""
        grey = grey_image(image, "image")
        shape = grey.shape[:2]
        depth = None if depth is None else depth_map(depth)
        keypoints, descriptors = self.orb.detectAndCompute(grey, None)
        if descriptors is None or not keypoints:
            uv = np.zeros((0, 2), np.float32)
            descriptors = np.zeros((0, 32), np.uint8)
            response = np.zeros(0, np.float32)
        else:
            uv = np.array([k.pt for k in keypoints], dtype=np.float32)
            response = np.array([k.response for k in keypoints], dtype=np.float32)
        z = None if depth is None else self._sample_smooth_full(depth, uv, shape)
        return Features(uv, descriptors, z, shape, response=response)

    def lift(self, f: Features, depth, K: np.ndarray | None = None) -> Features:
        """Keep the features with valid depth, back-project them with ``K`` (the intrinsics of
        the features' image; default the verifier's), and add the coarse depth grid."""
        if f.depth is None:
            raise BackendError("depth: a keyframe needs a depth map to be matched against")
        depth = depth_map(depth)
        valid = np.isfinite(f.depth)
        points = self._backproject(f.keypoints[valid].astype(np.float64), f.depth[valid], K)
        H, W = f.image_shape
        gw, gh = (int(n) for n in self.config.grid_size)
        u, v = np.meshgrid((np.arange(gw) + 0.5) * W / gw, (np.arange(gh) + 0.5) * H / gh)
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        z = self._sample(depth, uv, f.image_shape)
        ok = np.isfinite(z)
        grid = self._backproject(uv[ok], z[ok], K)
        all_z = self._valid(depth)
        all_z = all_z[np.isfinite(all_z)]
        median = float(np.median(all_z)) if all_z.size else math.nan
        return Features(
            f.keypoints[valid], f.descriptors[valid], f.depth[valid], f.image_shape, points, grid,
            median,
        )

    @staticmethod
    def _project(P: np.ndarray, K: np.ndarray):
        in_front = P[:, 2] > 0
        pix = (P / np.where(in_front, P[:, 2], 1.0)[:, None]) @ K.T
        return pix[:, :2], in_front

    def _consistency(self, grid_i, T_j_i, scale, depth_j, image_shape, K) -> float:
        """Fraction of ``i``'s grid points seen by ``j`` whose depth agrees with ``j``'s."""
        P = grid_i @ T_j_i[:3, :3].T + T_j_i[:3, 3]
        uv, ok = self._project(P, K)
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
        self, i, j, score, fi: Features, fj: Features, depth_j=None, odometry=None, K=None
    ) -> LoopCandidate:
        """Verify candidate ``i`` for query ``j``; ``odometry``: None or ``(T_i_j, path)``, the
        odometry's relative pose and the path length between the two (depth units); ``K``: the
        intrinsics of ``j``'s image (default: the verifier's)."""
        c = self.config
        K = self.K if K is None else as_intrinsics(K)
        record = LoopCandidate(
            i, j, float(score), 0, 0, 0.0, False, None, math.nan, None, "no matches", math.nan
        )
        if fi.points is None or len(fi.descriptors) < 2 or len(fj.descriptors) < 2:
            return record
        qidx, tidx = ratio_matches(fj.descriptors, fi.descriptors, c.ratio)
        record.matches = len(qidx)
        if len(qidx) < max(int(c.min_inliers), 6):  # PnP could not find enough inliers
            record.reason = "few matches" if len(qidx) else "no matches"
            return record
        obj = fi.points[tidx]
        img = fj.keypoints[qidx].astype(np.float64)
        T_pnp = self._pnp(obj, img, K)
        if T_pnp is None:
            record.reason = "pnp failed"
            return record
        P, inl = self._count_inliers(record, obj, img, T_pnp, K, fi.median_depth)
        T_j_i, used = T_pnp, inl
        if self._needs_epipolar(record):
            T_j_i, P, used = self._epipolar_pose(record, fi.keypoints[tidx], img, K, obj, T_pnp, P, inl)
        record.T_i_j = np.linalg.inv(T_j_i)
        self._odometry_checks(record, fi.median_depth, odometry)
        self._depth_checks(record, T_j_i, P, used, fi, fj, qidx, depth_j, K)
        record.reason = _verdict(record, c)
        record.accepted = record.reason == "accepted"
        return record

    def _pnp(self, obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> np.ndarray | None:
        """``T_j_i`` (4, 4) from EPnP RANSAC (seeded with ``config.seed``) refined with
        Levenberg-Marquardt on its inliers; None when RANSAC finds fewer than 4 inliers."""
        c = self.config
        cv2.setRNGSeed(int(c.seed))
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            K,
            None,
            iterationsCount=int(c.ransac_iterations),
            reprojectionError=float(c.reprojection_error),
            confidence=float(c.ransac_confidence),
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inliers is None or len(inliers) < 4:
            return None
        inl = inliers.reshape(-1)
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
        T_pnp = np.eye(4)
        T_pnp[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_pnp[:3, 3] = tvec.reshape(3)
        return T_pnp

    def _count_inliers(
        self, record: LoopCandidate, obj, img, T_pnp, K, median_depth: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Count the inliers again at the refined pose, with the same threshold, and record them,
        their ratio and the position's uncertainty; returns ``(P, inl)``: the points in ``j``'s
        frame and the inliers' indices."""
        P = obj @ T_pnp[:3, :3].T + T_pnp[:3, 3]
        uv, in_front = self._project(P, K)
        inl = np.flatnonzero(in_front & (np.linalg.norm(uv - img, axis=1) <= self.config.reprojection_error))
        record.inliers = int(len(inl))
        if math.isfinite(median_depth) and median_depth > 0:
            sigma = position_sigma(P[inl], uv[inl] - img[inl], K)
            record.position_sigma = sigma / median_depth
        record.inlier_ratio = record.inliers / record.matches
        return P, inl

    def _needs_epipolar(self, record: LoopCandidate) -> bool:
        """Whether the essential matrix can change ``record``'s verdict or pose: always with
        ``loop_pose="epipolar"`` (it gives the pose); with PnP's pose only where the rotation
        check is on and PnP's pose passed the checks before it. (It is the verification's
        costliest step; skipping it elsewhere changes no verdict and no pose.)"""
        c = self.config
        if c.loop_pose == "epipolar":
            return True
        if not math.isfinite(c.max_rotation_gap_deg):
            return False
        return _verdict(record, c) not in ("few inliers", "low inlier ratio", "uncertain pose")

    def _epipolar_pose(self, record: LoopCandidate, kp_i, img, K, obj, T_pnp, P, inl):
        """Record the epipolar rotation's gap to PnP's and the parallax; returns ``(T_j_i, P,
        used)``: PnP's pose, points and inliers, or with ``loop_pose="epipolar"`` and enough
        parallax the essential matrix's pose with the length from ``i``'s depth."""
        c = self.config
        T_j_i, used = T_pnp, inl
        epi = epipolar_pose(
            kp_i, img, K, c.epipolar_threshold,
            c.ransac_confidence, c.min_parallax_deg, min_inliers=max(int(c.min_inliers) // 2, 8),
        )
        if epi is not None:
            record.rotation_gap_deg = rotation_angle_deg(T_pnp[:3, :3], epi.R_j_i)
            record.parallax_deg = epi.parallax_deg
            # Below min_parallax_deg the essential matrix is ill-determined, while PnP's pose
            # bends little with the depth's errors (a pure rotation fits any depth): keep PnP's.
            if c.loop_pose == "epipolar" and epi.direction is not None:
                ep = np.flatnonzero(epi.inliers)
                t = translation(epi.R_j_i, epi.direction, obj[ep], rays(img[ep], K))
                if t is not None and np.all(np.isfinite(t)):
                    T_j_i = np.eye(4)
                    T_j_i[:3, :3], T_j_i[:3, 3] = epi.R_j_i, t
                    P, used = obj @ epi.R_j_i.T + t, ep
        return T_j_i, P, used

    @staticmethod
    def _odometry_checks(record: LoopCandidate, median_depth: float, odometry) -> None:
        """Record the baseline of ``record.T_i_j`` and its drift from the odometry's pose."""
        if math.isfinite(median_depth) and median_depth > 0:
            record.baseline = float(np.linalg.norm(record.T_i_j[:3, 3])) / median_depth
        if odometry is not None and math.isfinite(median_depth):
            T_odo, path = odometry
            gap = float(np.linalg.norm(record.T_i_j[:3, 3] - T_odo[:3, 3]))
            record.drift = gap / (float(path) + median_depth)

    def _depth_checks(self, record: LoopCandidate, T_j_i, P, used, fi: Features, fj: Features, qidx, depth_j, K):
        """Record the scale between the two depths (median over the inliers, with ``j``'s
        depth) and the agreement of ``i``'s depth grid with ``depth_j``."""
        if fj.depth is not None and len(used):
            zq = fj.depth[qidx[used]]
            known = np.isfinite(zq) & (P[used, 2] > 0)
            if known.sum() >= 3:
                record.scale_i_j = float(np.median(P[used][known, 2] / zq[known]))
        if depth_j is not None and fi.grid is not None:
            scale = record.scale_i_j if record.scale_i_j is not None else 1.0
            record.depth_consistency = self._consistency(
                fi.grid, T_j_i, scale, depth_map(depth_j), fj.image_shape, K
            )


def _verdict(record: LoopCandidate, c: LoopClosureConfig) -> str:
    """``"accepted"``, or the first check of a posed candidate that fails (in this order)."""
    if record.inliers < c.min_inliers:
        return "few inliers"
    if record.inlier_ratio < c.min_inlier_ratio:
        return "low inlier ratio"
    if not record.position_sigma <= c.max_position_sigma:  # nan fails too
        return "uncertain pose"
    if record.rotation_gap_deg > c.max_rotation_gap_deg:  # False for nan
        return "inconsistent rotation"
    if record.depth_consistency < c.min_depth_consistency:  # False for nan
        return "inconsistent depth"
    if record.baseline > c.max_baseline:  # False for nan
        return "wide baseline"
    if record.drift > c.max_drift:  # False for nan (no odometry)
        return "inconsistent odometry"
    return "accepted"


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
    verifier = Verifier(K, config if config is not None else LoopClosureConfig())
    fi = verifier.lift(verifier.features(image_i, depth_i), depth_i)
    fj = verifier.features(image_j, depth_j)
    return verifier.verify(i, j, math.nan, fi, fj, depth_j)
