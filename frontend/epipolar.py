"""Epipolar pose refinement: rotation and heading from tracked corners, scale from the networks.

At scslam's low network resolution PoseNet's rotation is what fails: a bias of a few hundredths
of a degree per frame and a gain error in turns that, over hundreds of metres, outweighs every
error of its translation (with the true rotations, the demo's frame-to-frame t_err falls from 13 %
to 4 %). Direct refinement (:mod:`frontend.align`) needs accurate depth to fix that. The
essential matrix does not need depth at all: it fixes the rotation and the direction of travel
from point correspondences alone, and leaves one unknown, the length of the translation, which
the networks give in SC-Depth's scale-consistent units. This is the division of labour of
DF-VO (Zhan et al., "Visual odometry revisited: what should be learnt?", ICRA 2020), with sparse
Lucas-Kanade tracks in place of a flow network:

1. Shi-Tomasi corners on the keyframe, spread with a minimum distance, found once per keyframe;
2. pyramidal Lucas-Kanade tracking into the current frame, starting where the keyframe depth and
   PoseNet's pose put each corner, kept when tracking back lands within ``fb_threshold`` pixels
   of the corner;
3. the essential matrix by OpenCV's USAC (five-point solver, RANSAC with local optimisation) and
   its decomposition by the cheirality test, giving ``R`` and the unit translation ``t``;
4. the length of ``t``: the median ratio of the keyframe's predicted depth to the depth
   triangulated with unit baseline (``scale: depth``, the default), or PoseNet's (``posenet``).

The result is rejected, and PoseNet's estimate stands, when too few correspondences survive,
when the median parallax left after undoing the rotation is too small for a reliable direction
(a stopped car, a pure turn), or when the result disagrees with PoseNet by more than
``max_rotation_deg`` in rotation or ``max_direction_deg`` in the direction of travel.

It has the interface of :meth:`frontend.align.DirectAligner.refine`, so the tracker uses either.
Images are ``(H, W, 3) uint8`` RGB; depths ``(H, W)`` at any size (resampled to the image's).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from frontend.align import AlignConfig, AlignResult, DirectAligner, skew
from frontend.config import SCALE_SOURCES, EpipolarConfig  # noqa: F401 - re-exported
from frontend.errors import FrontendError
from frontend.geometry import scale_intrinsics
from frontend.tracker import rotation_angle_deg


def _gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise FrontendError(f"epipolar refinement: expected an (H, W, 3) uint8 image, got {image.dtype} {image.shape}")
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


#: The widest frame the refinement tracks on where it is given the input's own frames: wider ones
#: (KITTI's 1241 px) are shrunk to it, which keeps a 640x480 camera at its own size and costs a
#: quarter of the Lucas-Kanade time on KITTI's full width.
FULL_SIZE_MAX_WIDTH = 640


class EpipolarRefiner:
    """Replaces PoseNet's rotation and direction of travel by the essential matrix's.

    ``K``: ``3x3`` intrinsics of the images it is given. ``calls`` counts the refinements asked
    for; ``last_inliers`` and ``last_parallax`` describe the latest one (for diagnostics).
    """

    def __init__(self, K: np.ndarray, config: EpipolarConfig | None = None,
                 read_size: tuple[int, int] | None = None):
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise FrontendError(f"epipolar refinement: expected 3x3 intrinsics with positive focal lengths, "
                                f"got {K.tolist()}")
        self._read_K = K
        self.config = config or EpipolarConfig()
        self.read_size = read_size
        self._size: tuple[int, int] | None = None  # (H, W) the geometry below is for
        self.K, self._Kinv, self._cfg = K, np.linalg.inv(K), self.config
        self._kf_key: int | None = None
        self._kf_gray: np.ndarray | None = None
        self._chain: tuple | None = None  # (key, last gray image, keyframe corners, their positions there)
        self._kf_points: np.ndarray = np.zeros((0, 1, 2), np.float32)
        self._kf_depth: np.ndarray | None = None
        self.calls = 0
        self.last_inliers = 0
        self.last_parallax = math.nan

    def use_read_size(self, width: int, height: int) -> None:
        """Say which image size ``K`` (and the pixel settings) belong to: images of another size
        (the input's own frames, larger than the frames the networks read) are then refined with
        ``K`` and every pixel setting scaled by the size ratio."""
        self.read_size = (int(width), int(height))
        self._size = None

    def _capped(self, image: np.ndarray) -> np.ndarray:
        """A full-size frame, shrunk to :data:`FULL_SIZE_MAX_WIDTH` pixels wide where it is wider
        (and wider than the read size)."""
        h, w = np.asarray(image).shape[:2]
        width = max(FULL_SIZE_MAX_WIDTH, self.read_size[0] if self.read_size else 0)
        if w <= width:
            return image
        return cv2.resize(image, (width, max(1, int(round(h * width / w)))), interpolation=cv2.INTER_AREA)

    def _geometry(self, shape: tuple[int, int]) -> None:
        """Intrinsics and settings for images of ``shape`` ``(H, W)``: those of the read size,
        scaled where the images are larger (a pixel there is ``f`` pixels here)."""
        if self._size == shape:
            return
        self._size = shape
        if self.read_size is None or (shape[1], shape[0]) == tuple(self.read_size):
            self.K, self._cfg = self._read_K, self.config
        else:
            sx, sy = shape[1] / self.read_size[0], shape[0] / self.read_size[1]
            self.K = np.asarray(scale_intrinsics(self._read_K, sx, sy))
            f = max(1.0, 0.5 * (sx + sy))
            c = self.config
            self._cfg = dataclasses.replace(
                c, min_distance=c.min_distance * f, fb_threshold=c.fb_threshold * f,
                ransac_threshold=c.ransac_threshold * f, min_parallax=c.min_parallax * f,
                lk_window=int(round(c.lk_window * f)) | 1, lk_levels=c.lk_levels + int(round(math.log2(f))))
        self._Kinv = np.linalg.inv(self.K)

    # ------------------------------------------------------------------ keyframe
    def _prepare(self, key: int, kf_image: np.ndarray, kf_depth: np.ndarray) -> None:
        if self._kf_key == key:
            return
        cfg = self._cfg
        gray = _gray(kf_image)
        corners = cv2.goodFeaturesToTrack(gray, maxCorners=int(cfg.features), qualityLevel=float(cfg.quality),
                                          minDistance=float(cfg.min_distance), blockSize=3)
        self._kf_points = (np.zeros((0, 1, 2), np.float32) if corners is None
                           else corners.astype(np.float32).reshape(-1, 1, 2))
        self._kf_gray = gray
        depth = np.asarray(kf_depth, dtype=np.float32)
        if depth.ndim != 2:
            raise FrontendError(f"epipolar refinement: expected an (H, W) depth map, got shape {depth.shape}")
        self._kf_depth = depth
        self._kf_key = key

    def _predict(self, T0: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Where the keyframe corners land under the start pose and the keyframe depth: the
        tracker's first guess, so that wide baselines (keyframes metres apart) still track."""
        p0 = self._kf_points.reshape(-1, 2).astype(np.float64)
        d = self._depth_at(p0, shape)
        X = np.c_[p0, np.ones(len(p0))] @ self._Kinv.T * d[:, None]
        x = (X @ T0[:3, :3].T + T0[:3, 3]) @ self.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            guess = x[:, :2] / x[:, 2:3]
        # no usable depth, or behind the camera: start from the corner itself
        bad = ~(np.isfinite(d) & (d > 0) & (x[:, 2] > 1e-6) & np.all(np.isfinite(guess), axis=1))
        guess[bad] = p0[bad]
        H, W = shape
        guess[:, 0] = np.clip(guess[:, 0], 0, W - 1)
        guess[:, 1] = np.clip(guess[:, 1], 0, H - 1)
        return guess.astype(np.float32).reshape(-1, 1, 2)

    def _track(self, gray: np.ndarray, T0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Corners of the keyframe and where they are in ``gray``, forward-backward checked.

        With ``chain`` the corners are followed frame by frame from the last frame refined
        against the same keyframe (small steps track where one wide step would not); otherwise,
        and for the first frame after a keyframe, from the keyframe, starting at the predicted
        positions."""
        cfg = self._cfg
        if cfg.chain and self._chain is not None and self._chain[0] == self._kf_key:
            _, src_gray, kf_pts, src = self._chain
            guess = src.copy()
        else:
            src_gray, kf_pts = self._kf_gray, self._kf_points.reshape(-1, 2)
            src = self._kf_points
            guess = self._predict(T0, gray.shape)
        if len(src) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2))
        p1, ok = _lk_checked(src_gray, gray, src, guess, cfg)
        if p1 is None:
            return np.zeros((0, 2)), np.zeros((0, 2))
        self._chain = (self._kf_key, gray, kf_pts[ok], p1[ok].reshape(-1, 1, 2))
        return kf_pts[ok].astype(np.float64), p1.reshape(-1, 2)[ok].astype(np.float64)

    def _depth_at(self, pts: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        d = self._kf_depth
        sy, sx = d.shape[0] / shape[0], d.shape[1] / shape[1]
        u = np.clip(np.round((pts[:, 0] + 0.5) * sx - 0.5).astype(int), 0, d.shape[1] - 1)
        v = np.clip(np.round((pts[:, 1] + 0.5) * sy - 0.5).astype(int), 0, d.shape[0] - 1)
        return d[v, u].astype(np.float64)

    # ------------------------------------------------------------------ refinement
    def refine(self, kf_key: int, kf_image: np.ndarray, kf_depth: np.ndarray, cur_image: np.ndarray,
               T_cur_kf: np.ndarray, full: tuple[np.ndarray, np.ndarray] | None = None) -> AlignResult:
        """Refine ``T_cur_kf`` (keyframe ``kf_key``'s points into the current camera).

        ``full``: the keyframe's and the current frame's images at the input's own size, used
        instead of ``kf_image`` and ``cur_image`` (with ``K`` and the pixel settings scaled,
        :meth:`use_read_size`). ``cost_before`` / ``cost_after`` of the result are the median
        Sampson distances (pixels) of the inliers under PoseNet's and the refined pose.
        """
        if full is not None:
            # the keyframe's image is read only when a new keyframe is prepared: shrink it then alone
            kf_image = full[0] if kf_key == self._kf_key else self._capped(full[0])
            cur_image = self._capped(full[1])
        T0 = np.asarray(T_cur_kf, dtype=np.float64)
        self.calls += 1
        self.last_inliers, self.last_parallax = 0, math.nan
        if not np.all(np.isfinite(T0)):
            return AlignResult(T0, False, math.nan, math.nan, "initial pose not finite")
        gray = _gray(cur_image)
        self._geometry(gray.shape)
        self._prepare(kf_key, kf_image, kf_depth)
        cfg = self._cfg
        if gray.shape != self._kf_gray.shape:
            raise FrontendError(f"epipolar refinement: frame size {gray.shape[1]}x{gray.shape[0]} differs from the "
                                f"keyframe's {self._kf_gray.shape[1]}x{self._kf_gray.shape[0]}")
        a, b = self._track(gray, T0)
        if len(a) < cfg.min_inliers:
            return AlignResult(T0, False, math.nan, math.nan, "too few tracked corners")
        solved = _essential_pose(a, b, self.K, self._Kinv, cfg)
        if isinstance(solved, str):
            return AlignResult(T0, False, math.nan, math.nan, solved)
        R, t, a, b, self.last_parallax = solved
        self.last_inliers = len(a)
        if self.last_parallax < cfg.min_parallax:
            return AlignResult(T0, False, math.nan, math.nan, "too little parallax")
        t0 = T0[:3, 3]
        if cfg.scale == "posenet":
            length = float(np.linalg.norm(t0))
        else:
            length = self._depth_scale(a, b, R, t, gray.shape)
        if not (np.isfinite(length) and length > 0):
            return AlignResult(T0, False, math.nan, math.nan, "no translation length")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, length * t
        too_far = _departure(T, t, T0, cfg.max_rotation_deg, cfg.max_direction_deg)
        if too_far:
            return AlignResult(T0, False, math.nan, math.nan, too_far)
        before = _median_sampson(a, b, self._Kinv, T0)
        after = _median_sampson(a, b, self._Kinv, T)
        return AlignResult(T, True, before, after, "")

    def _depth_scale(self, a: np.ndarray, b: np.ndarray, R: np.ndarray, t: np.ndarray,
                     shape: tuple[int, int]) -> float:
        """Median ratio of the keyframe's predicted depth to the depth triangulated with ``|t| = 1``."""
        P0 = self.K @ np.c_[np.eye(3), np.zeros(3)]
        P1 = self.K @ np.c_[R, t]
        X = cv2.triangulatePoints(P0, P1, a.T, b.T)
        z = X[2] / X[3]
        d = self._depth_at(a, shape)
        ok = np.isfinite(z) & (z > 0) & np.isfinite(d) & (d > 0)
        if ok.sum() < self._cfg.min_inliers:
            return math.nan
        return float(np.median(d[ok] / z[ok]))


def _lk_checked(src_gray: np.ndarray, gray: np.ndarray, src: np.ndarray, guess: np.ndarray | None,
                cfg: EpipolarConfig) -> tuple[np.ndarray | None, np.ndarray]:
    """Pyramidal Lucas-Kanade of the ``(N, 1, 2)`` float32 points ``src`` from ``src_gray`` into
    ``gray`` (starting at ``guess``, or at ``src`` itself when None), then back again.

    Returns ``(positions (N, 1, 2) or None, ok (N,) bool)``: ``ok`` where both directions
    converged, the backward track lands within ``fb_threshold`` pixels of the start and the
    position is inside the image."""
    lk = dict(winSize=(int(cfg.lk_window), int(cfg.lk_window)), maxLevel=int(cfg.lk_levels),
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    if guess is None:
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(src_gray, gray, src, None, **lk)
    else:
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(src_gray, gray, src, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    if p1 is None:
        return None, np.zeros(len(src), bool)
    ok = st1.reshape(-1) == 1
    # back again only where the forward track converged (the rest fail either way; each point is
    # tracked on its own, so the others' results are the same)
    fwd = np.flatnonzero(ok)
    if len(fwd):
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(gray, src_gray, p1[fwd], src[fwd], flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                               **lk)
        back_ok = st2.reshape(-1) == 1  # src[fwd] again: LK may write its result into the start it was given
        back_ok &= np.linalg.norm(p0r.reshape(-1, 2) - src[fwd].reshape(-1, 2), axis=1) < cfg.fb_threshold
        ok[fwd] = back_ok
    H, W = gray.shape
    b = p1.reshape(-1, 2)
    ok &= (b[:, 0] >= 0) & (b[:, 0] <= W - 1) & (b[:, 1] >= 0) & (b[:, 1] <= H - 1)
    return p1, ok


def _essential_pose(a: np.ndarray, b: np.ndarray, K: np.ndarray, Kinv: np.ndarray, cfg: EpipolarConfig):
    """Relative pose of correspondences ``a -> b`` (``(N, 2)`` float64 pixels) from the essential
    matrix.

    Returns ``(R, t, a_inliers, b_inliers, parallax)`` with ``t`` of unit length and ``parallax``
    the median pixel motion left once the rotation is undone (the translation's signal), or a
    string saying why there is no result."""
    # OpenCV's USAC (local optimisation of the best model) rather than plain RANSAC, measured
    # before the tracks were chained: t_err 4.45 against 3.78 % on synthetic 10, 3.33 against
    # 4.10 % on the demo, at half the time (16 against 28 s for the demo's tracker)
    E, mask = cv2.findEssentialMat(a, b, K, method=cv2.USAC_ACCURATE, prob=0.999,
                                   threshold=float(cfg.ransac_threshold))
    if E is None or E.shape != (3, 3):  # several solutions stacked, or none: degenerate
        return "no unique essential matrix"
    # The cheirality test on RANSAC's inliers alone: recoverPose triangulates every point it is
    # given for each of the four decompositions and counts those its mask keeps, so handing it
    # only the inliers gives the same pose and inliers with less triangulation.
    ransac = np.flatnonzero(mask.reshape(-1))
    if len(ransac) < cfg.min_inliers:
        return "too few inliers"
    a, b = a[ransac], b[ransac]
    # distanceThresh: points farther than that many baselines count as behind the camera; the
    # default 50 drops every point of a hand-held camera that moved a few millimetres
    _, R, t, mask, _ = cv2.recoverPose(E, a, b, K, distanceThresh=1e6)
    inl = mask.reshape(-1) > 0
    if int(inl.sum()) < cfg.min_inliers:
        return "too few inliers"
    a, b = a[inl], b[inl]
    ha = np.c_[a, np.ones(len(a))] @ (K @ R @ Kinv).T
    rot = ha[:, :2] / ha[:, 2:3]
    parallax = float(np.median(np.linalg.norm(b - rot, axis=1)))
    t = t.reshape(3) / max(np.linalg.norm(t), 1e-12)
    return R, t, a, b, parallax


def pair_rotation(image_a: np.ndarray, image_b: np.ndarray, K: np.ndarray,
                  config: EpipolarConfig | None = None) -> np.ndarray | None:
    """The rotation of ``T_b_a`` (frame ``a``'s points into frame ``b``) from the essential matrix
    of two frames alone, without depth or a pose guess; None when there is no reliable one.

    Shi-Tomasi corners of ``a`` are tracked into ``b`` from where they are (pyramidal
    Lucas-Kanade, forward-backward checked); the essential matrix comes from OpenCV's USAC and
    the cheirality test. There is no result with fewer than ``min_inliers`` inliers, with less
    than ``min_parallax`` pixels of translation parallax (a pure turn or a stopped camera, where
    the essential matrix is degenerate), or with a rotation over ``max_rotation_deg``. This is
    the training signal of ``train.loss.rotation_weight`` (:mod:`frontend.losses`).

    Args:
        image_a, image_b: ``(H, W, 3)`` uint8 RGB frames of one size.
        K: ``3x3`` intrinsics of both.
        config: settings (``chain``, ``scale`` and ``max_direction_deg`` play no part).

    Returns:
        ``(3, 3)`` float64 rotation matrix, or None.
    """
    cfg = config or EpipolarConfig()
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FrontendError(f"pair_rotation: expected 3x3 intrinsics with positive focal lengths, got {K.tolist()}")
    ga, gb = _gray(image_a), _gray(image_b)
    if ga.shape != gb.shape:
        raise FrontendError(f"pair_rotation: frame sizes differ, {ga.shape[1]}x{ga.shape[0]} and "
                            f"{gb.shape[1]}x{gb.shape[0]}")
    corners = cv2.goodFeaturesToTrack(ga, maxCorners=int(cfg.features), qualityLevel=float(cfg.quality),
                                      minDistance=float(cfg.min_distance), blockSize=3)
    if corners is None or len(corners) < cfg.min_inliers:
        return None
    src = corners.astype(np.float32).reshape(-1, 1, 2)
    p1, ok = _lk_checked(ga, gb, src, None, cfg)
    if p1 is None or int(ok.sum()) < cfg.min_inliers:
        return None
    a = src.reshape(-1, 2)[ok].astype(np.float64)
    b = p1.reshape(-1, 2)[ok].astype(np.float64)
    solved = _essential_pose(a, b, K, np.linalg.inv(K), cfg)
    if isinstance(solved, str):
        return None
    R, _, _, _, parallax = solved
    if parallax < cfg.min_parallax:
        return None
    T = np.eye(4)
    T[:3, :3] = R
    if rotation_angle_deg(T) > cfg.max_rotation_deg:
        return None
    return R


def _median_sampson(a: np.ndarray, b: np.ndarray, Kinv: np.ndarray, T: np.ndarray) -> float:
    """Median Sampson distance (pixels) of correspondences ``a -> b`` under the pose ``T`` (a to
    b); ``Kinv``: the inverse intrinsics."""
    t = T[:3, 3]
    if not np.linalg.norm(t) > 0:
        return math.nan
    F = Kinv.T @ skew(t) @ T[:3, :3] @ Kinv
    x1 = np.c_[a, np.ones(len(a))]
    x2 = np.c_[b, np.ones(len(b))]
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    num = np.sum(x2 * Fx1, axis=1) ** 2
    den = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return float(np.median(np.sqrt(num / np.maximum(den, 1e-18))))


#: Hybrid: PoseNet is lost only where its pose also explains the native frames' tracks clearly
#: worse than the epipolar one (median Sampson distance this many times the epipolar pose's), so
#: that an essential matrix gone wrong does not replace a PoseNet that was right.
LOST_COST_RATIO = 2.0


class HybridRefiner:
    """Direct alignment, with the epipolar pose taking over where PoseNet is lost.

    Each frame is refined both ways: the epipolar refinement on the input's own frames (``full``)
    without its checks against PoseNet, and the direct alignment as configured. Without the
    input's own frames (frames read at their own size) it is the direct alignment alone. Where the
    epipolar pose turns PoseNet's by more than ``lost_rotation_deg`` or moves in a direction more
    than ``max_direction_deg`` from PoseNet's (the epipolar settings), and PoseNet's pose explains
    the tracks :data:`LOST_COST_RATIO` times worse, PoseNet is taken to be lost and the epipolar
    pose is used (a fast hand-held turn that the networks never saw); else the direct alignment's
    result, as ``tracker.refine: direct`` gives it. ``rescued`` counts the epipolar poses taken,
    ``last_epipolar`` says whether the latest result is one.
    """

    def __init__(self, K: np.ndarray, direct: AlignConfig | None = None, epipolar: EpipolarConfig | None = None):
        gates = epipolar or EpipolarConfig()
        self.lost_rotation_deg, self.max_direction_deg = gates.lost_rotation_deg, gates.max_direction_deg
        self.direct = DirectAligner(K, direct)
        self.epipolar = EpipolarRefiner(K, dataclasses.replace(gates, max_rotation_deg=180.0, max_direction_deg=180.0))
        self.rescued = 0
        self.last_epipolar = False

    def use_read_size(self, width: int, height: int) -> None:
        self.epipolar.use_read_size(width, height)

    def refine(self, kf_key: int, kf_image: np.ndarray, kf_depth: np.ndarray, cur_image: np.ndarray,
               T_cur_kf: np.ndarray, full: tuple[np.ndarray, np.ndarray] | None = None) -> AlignResult:
        self.last_epipolar = False
        if full is None:  # at the networks' size the essential matrix is not trusted over PoseNet
            return self.direct.refine(kf_key, kf_image, kf_depth, cur_image, T_cur_kf)
        e = self.epipolar.refine(kf_key, kf_image, kf_depth, cur_image, T_cur_kf, full=full)
        if e.accepted and not e.cost_before <= LOST_COST_RATIO * e.cost_after:
            T = e.T_cur_kf
            if _departure(T, T[:3, 3] / np.linalg.norm(T[:3, 3]), np.asarray(T_cur_kf, dtype=np.float64),
                          self.lost_rotation_deg, self.max_direction_deg):
                self.rescued += 1
                self.last_epipolar = True
                return e
        return self.direct.refine(kf_key, kf_image, kf_depth, cur_image, T_cur_kf)


def _departure(T: np.ndarray, direction: np.ndarray, T0: np.ndarray, max_rotation_deg: float,
               max_direction_deg: float) -> str:
    """Why the pose ``T`` (its unit ``direction`` of travel) is too far from ``T0``: it turns it by
    more than ``max_rotation_deg`` or moves more than ``max_direction_deg`` from its direction;
    "" where it is not."""
    if rotation_angle_deg(T @ np.linalg.inv(T0)) > max_rotation_deg:
        return "rotation change too large"
    n0 = float(np.linalg.norm(T0[:3, 3]))
    if n0 > 0:
        cosang = float(np.clip(np.dot(direction, T0[:3, 3]) / n0, -1.0, 1.0))
        if math.degrees(math.acos(cosang)) > max_direction_deg:
            return "direction change too large"
    return ""
