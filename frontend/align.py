"""Direct (photometric) pose refinement against a keyframe's predicted depth.

PoseNet's rotations carry a small systematic bias at low resolution (on the synthetic KITTI
paths with stage 2 of scslam's 224x64 weights, a pitch offset of about 0.1 degrees per frame), and over
a few hundred metres that bias, not the translation, dominates the trajectory error (with the
true rotations, the f2f t_err on synthetic 09 falls from 27 % to 6 %). The
keyframe depth that DispResNet already predicts pins the geometry, so the tracker can refine
PoseNet's estimate by aligning the current image to the keyframe image, as direct visual
odometry does:

    minimise  sum_p  rho( I_cur(pi(T_cur_kf  D_kf(p) K^-1 p)) - (alpha I_kf(p) + beta) )

over ``T_cur_kf`` (SE(3)), starting from PoseNet's estimate. ``rho`` is Huber's loss with a
MAD-based scale, ``alpha, beta`` an affine brightness change solved in closed form each
iteration. The solver is inverse compositional Gauss-Newton (the Jacobians are those of the
keyframe and are computed once per pyramid level), coarse to fine, on the keyframe pixels of
highest gradient. Translation keeps the units of the depth map, so SC-Depth's scale
consistency carries over.

The refinement is accepted only if it lowers the robust photometric cost at full resolution
and moves the pose by less than ``max_rotation_deg`` / ``max_translation`` (of the keyframe's
median depth); otherwise PoseNet's estimate stands.

How far this goes is set by the depth: on the rendered depth of the synthetic sequences it
takes t_err to 3-5 %; on the network's (compressed: far too near, near too far) it can be worse
than a good PoseNet's chain, while the optimised trajectory still gains, because the local poses
then agree with the depth the loop closures use (``experiments/scripts/eval_refine.py``).

Everything here is numpy and OpenCV; images are ``(H, W, 3) uint8`` RGB, depths ``(H, W)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from frontend.config import AlignConfig
from frontend.errors import FrontendError
from frontend.tracker import rotation_angle_deg


class AlignResult(NamedTuple):
    """``T_cur_kf``: the refined (or, when not accepted, the initial) pose; ``accepted``;
    ``cost_before`` / ``cost_after``: robust RMS photometric residual at full resolution
    (0-1 intensities); ``reason``: why it was not accepted ("" when it was)."""

    T_cur_kf: np.ndarray
    accepted: bool
    cost_before: float
    cost_after: float
    reason: str


# ----------------------------------------------------------------------------------------------
# SE(3) helpers


def skew(v: np.ndarray) -> np.ndarray:
    """``(N, 3) -> (N, 3, 3)`` cross-product matrices."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """``xi = (v, w)`` (translation part first) -> ``4x4`` rigid transform."""
    v, w = np.asarray(xi[:3], dtype=np.float64), np.asarray(xi[3:], dtype=np.float64)
    theta = float(np.linalg.norm(w))
    Wx = skew(w)
    if theta < 1e-10:
        R = np.eye(3) + Wx
        V = np.eye(3) + 0.5 * Wx
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta**2
        c = (theta - math.sin(theta)) / theta**3
        R = np.eye(3) + a * Wx + b * (Wx @ Wx)
        V = np.eye(3) + b * Wx + c * (Wx @ Wx)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, V @ v
    return T


# ----------------------------------------------------------------------------------------------
# Images


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def _pyramid(gray: np.ndarray, levels: int) -> list[np.ndarray]:
    out = [gray]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def _level_K(K: np.ndarray, level: int) -> np.ndarray:
    """Intrinsics of pyramid level ``level`` (pixel centres: ``x_l = (x + 0.5) / 2^l - 0.5``)."""
    s = 0.5**level
    Kl = K.astype(np.float64).copy()
    Kl[0, 0] *= s
    Kl[1, 1] *= s
    Kl[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    Kl[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    return Kl


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at ``(u, v)`` (caller keeps them inside ``[0, W-1) x [0, H-1)``)."""
    H, W = img.shape
    u0 = np.floor(u).astype(np.int64)
    v0 = np.floor(v).astype(np.int64)
    du, dv = u - u0, v - v0
    flat = img.reshape(-1)
    i = v0 * W + u0
    return ((1 - du) * (1 - dv) * flat[i] + du * (1 - dv) * flat[i + 1]
            + (1 - du) * dv * flat[i + W] + du * dv * flat[i + W + 1])


def _affine_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least squares ``y ~ alpha x + beta`` in closed form (centred, so that nearly constant
    ``x`` loses no precision to cancellation); ``alpha`` is NaN where ``x`` is constant."""
    mx, my = float(np.mean(x)), float(np.mean(y))
    dx = x - mx
    sxx = float(dx @ dx)
    alpha = float(dx @ (y - my)) / sxx if sxx > 0 else math.nan
    return alpha, my - alpha * mx


def _median(a: np.ndarray, overwrite: bool = False) -> float:
    """``np.median`` of a 1-D float array, the same value bit for bit (NaN if it holds one),
    without its generic machinery: the solver takes two medians per iteration of a few
    thousand points, where that machinery costs as much as the partition. ``overwrite``:
    partition ``a`` itself (a temporary the caller no longer needs) instead of a copy."""
    n = a.size
    if n == 0:
        return math.nan
    kth = [n // 2 - 1, n // 2, n - 1] if n % 2 == 0 else [n // 2, n - 1]
    part = a if overwrite else a.copy()
    part.partition(kth)
    if math.isnan(part[-1]):
        return math.nan
    return float(part[n // 2]) if n % 2 else float((part[n // 2 - 1] + part[n // 2]) / 2.0)


def _spread(idx: np.ndarray, mag: np.ndarray, shape: tuple[int, int], count: int) -> np.ndarray:
    """Of the pixels ``idx`` (flat indices into ``shape``, ascending) with gradients ``mag``,
    those of highest gradient in each cell of a grid over the image (``count // cells**2`` per
    cell), ordered by cell, then by falling gradient, then by index.

    One stable sort on ``cell - min(mag, 0.999)`` orders all three (gradients are below 1). It
    need not sort every pixel: a pixel below the ``4 count``-th highest gradient overall is kept
    only in a cell that has fewer than its share above it, so the others are dropped before the
    sort (the same pixels in the same order; at 832x256 the sort was ~130k pixels a keyframe).
    """
    H, W = shape
    cells = max(1, int(math.sqrt(count / 8.0)))
    per = max(1, count // (cells * cells))
    ys, xs = np.divmod(idx, W)
    cell = (ys * cells // H) * cells + (xs * cells // W)
    m = np.minimum(mag, 0.999)
    keep = 4 * per * cells * cells
    if idx.size > 2 * keep:
        threshold = np.partition(m, idx.size - keep)[idx.size - keep]
        strong = m >= threshold
        enough = np.bincount(cell[strong], minlength=cells * cells) >= per
        candidate = strong | ~enough[cell]
        idx, cell, m = idx[candidate], cell[candidate], m[candidate]
    order = np.argsort(cell - m, kind="stable")
    idx, cell = idx[order], cell[order]
    first = np.searchsorted(cell, np.arange(cells * cells))
    rank = np.arange(idx.size) - first[cell]
    return idx[rank < per]


# ----------------------------------------------------------------------------------------------
# The aligner

_EYE6 = np.eye(6)


@dataclass
class _Level:
    K: np.ndarray
    cur_shape: tuple[int, int]
    rays: np.ndarray  # (N, 3) K^-1 [u, v, 1] of the keyframe points
    z: np.ndarray  # (N,) their depths
    g: np.ndarray  # (N, 2) keyframe intensity gradients there
    I: np.ndarray  # noqa: E741 (N,) keyframe intensities, I as in the photometric error's notation
    median: float  # keyframe median depth



def _points(level: _Level) -> tuple[np.ndarray, np.ndarray]:
    """Keyframe points ``X (N, 3)`` and the inverse compositional Jacobians ``J (N, 6)``:
    d I_kf(pi(exp(xi) X)) / d xi at xi = 0 (translation first)."""
    z = level.z
    X = level.rays * z[:, None]
    K = level.K
    inv_z = 1.0 / z
    # d(u, v)/dX at X, times dX/dxi = [I | -[X]x] (left perturbation)
    du = np.stack([K[0, 0] * inv_z, np.zeros_like(z), -K[0, 0] * X[:, 0] * inv_z**2], axis=1)
    dv = np.stack([np.zeros_like(z), K[1, 1] * inv_z, -K[1, 1] * X[:, 1] * inv_z**2], axis=1)
    g = level.g[:, :1] * du + level.g[:, 1:] * dv
    return X, np.concatenate([g, np.cross(X, g)], axis=1)  # g . (-[X]x w) = (X x g) . w


class DirectAligner:
    """Refines ``T_cur_kf`` by photometric alignment (see the module docstring).

    ``K``: ``3x3`` intrinsics of the images it is given. ``calls`` counts the
    refinements asked for.
    """

    def __init__(self, K: np.ndarray, config: AlignConfig | None = None):
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise FrontendError(f"direct alignment: expected 3x3 intrinsics with positive focal lengths, got {K.tolist()}")
        self.K = K
        self.config = config or AlignConfig()
        self._kf_key: int | None = None
        self._kf_levels: list[_Level] = []
        self._kf_median = float("nan")
        self._points: list[tuple[np.ndarray, np.ndarray]] = []
        self.calls = 0

    # ------------------------------------------------------------------ keyframe preparation
    def _select(self, gray: np.ndarray, depth: np.ndarray, K: np.ndarray, count: int) -> _Level | None:
        H, W = gray.shape
        gx = np.zeros_like(gray)
        gy = np.zeros_like(gray)
        gx[:, 1:-1] = 0.5 * (gray[:, 2:] - gray[:, :-2])
        gy[1:-1, :] = 0.5 * (gray[2:, :] - gray[:-2, :])
        mag = np.hypot(gx, gy)
        positive = np.isfinite(depth) & (depth > 0)
        valid = positive & (mag >= self.config.min_gradient)
        valid[:2, :] = valid[-2:, :] = False
        valid[:, :2] = valid[:, -2:] = False
        idx = np.flatnonzero(valid)
        if idx.size < self.config.min_points:
            return None
        if idx.size > count:  # spread the points: in each grid cell keep those of highest gradient
            idx = _spread(idx, mag.reshape(-1)[idx], (H, W), count)
        ys, xs = np.divmod(idx, W)
        rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones(idx.size)], axis=1)
        g = np.stack([gx.reshape(-1)[idx], gy.reshape(-1)[idx]], axis=1).astype(np.float64)
        return _Level(K, (H, W), rays, depth.reshape(-1)[idx].astype(np.float64), g,
                      gray.reshape(-1)[idx].astype(np.float64), float(np.median(depth[positive])))

    def _prepare(self, key: int, kf_image: np.ndarray, kf_depth: np.ndarray) -> None:
        if self._kf_key == key:
            return
        cfg = self.config
        gray = _gray(kf_image)
        H, W = gray.shape
        depth = np.asarray(kf_depth, dtype=np.float32)
        if depth.ndim != 2:
            raise FrontendError(f"direct alignment: expected an (H, W) depth map, got shape {depth.shape}")
        if depth.shape != (H, W):  # depth at the network's size: bring it to the image's
            depth = cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)
        levels = 1
        while levels < cfg.levels and (H >> levels) >= cfg.min_level_height:
            levels += 1
        pyr = _pyramid(gray, levels)
        self._kf_levels = []
        for lvl in range(levels - 1, -1, -1):  # coarsest first
            g = pyr[lvl]
            d = depth if lvl == 0 else cv2.resize(depth, (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
            level = self._select(g, d, _level_K(self.K, lvl), cfg.points)
            if level is not None:
                self._kf_levels.append(level)
        if self._kf_levels and self._kf_levels[-1].cur_shape != (H, W):
            self._kf_levels = []  # no usable full-resolution level: nothing to compare costs on
        valid = depth[np.isfinite(depth) & (depth > 0)]
        self._kf_median = float(np.median(valid)) if valid.size else float("nan")
        self._points = [_points(level) for level in self._kf_levels]
        self._kf_key = key

    # ------------------------------------------------------------------ solving
    @staticmethod
    def _warp(level: _Level, X: np.ndarray, img: np.ndarray, T: np.ndarray):
        """The points that land inside ``img`` and their warped intensities: ``(mask (N,),
        samples (mask.sum(),))``."""
        P = X @ T[:3, :3].T + T[:3, 3]
        z = P[:, 2]
        K = level.K
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * P[:, 0] / z + K[0, 2]
            v = K[1, 1] * P[:, 1] / z + K[1, 2]
        H, W = img.shape
        ok = (z > 1e-6) & np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < W - 1) & (v >= 0) & (v < H - 1)
        return ok, _bilinear(img, u[ok], v[ok])

    def _cost(self, ok: np.ndarray, s: np.ndarray, k: float) -> float:
        """Robust RMS residual of full-resolution warped samples ``(ok, s)`` (see :meth:`_warp`)
        with Huber threshold ``k``; points that leave the image count as outliers, so a pose
        cannot win by losing points."""
        level = self._kf_levels[-1]
        inside = s.size
        if inside < self.config.min_points:
            return math.inf
        r = s - level.I[ok]
        r = r - _median(r)
        a = np.abs(r)
        rho = np.where(a <= k, 0.5 * r * r, k * (a - 0.5 * k))
        lost = len(ok) - inside
        return math.sqrt(2.0 * (float(rho.sum()) + lost * k * k) / len(ok))

    def _solve(self, pyr: list[np.ndarray], gray: np.ndarray, T0: np.ndarray) -> np.ndarray:
        """Inverse compositional Gauss-Newton, coarse to fine, from ``T0``."""
        cfg = self.config
        T = T0.copy()
        n = len(self._kf_levels)
        for li, (level, (X, J0)) in enumerate(zip(self._kf_levels, self._points)):
            img = pyr[n - 1 - li]
            if img.shape != level.cur_shape:
                img = cv2.resize(gray, (level.cur_shape[1], level.cur_shape[0]), interpolation=cv2.INTER_AREA)
            for _ in range(cfg.iterations[min(li, len(cfg.iterations) - 1)]):
                ok, Ic = self._warp(level, X, img, T)
                if Ic.size < cfg.min_points:
                    break
                inside = np.flatnonzero(ok)  # rows by index: take() is far cheaper than a boolean mask on (N, k)
                Ik = level.I.take(inside)
                alpha, beta = _affine_fit(Ik, Ic)
                if not 0.5 < alpha < 2.0:
                    alpha, beta = 1.0, float(np.mean(Ic - Ik))
                r = Ic - (alpha * Ik + beta)
                sigma = 1.4826 * _median(np.abs(r - _median(r)), overwrite=True) + 1e-6
                k = cfg.huber * sigma
                a = np.abs(r)
                w = np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
                J = J0.take(inside, axis=0) * alpha
                Jw = J * w[:, None]
                H = Jw.T @ J
                try:
                    xi = np.linalg.solve(H + 1e-9 * np.trace(H) * _EYE6, Jw.T @ r)
                except np.linalg.LinAlgError:
                    break
                if not np.all(np.isfinite(xi)):
                    break
                T = T @ np.linalg.inv(se3_exp(xi))
                if np.linalg.norm(xi[3:]) < 1e-7 and np.linalg.norm(xi[:3]) < 1e-7 * max(level.median, 1e-6):
                    break
        return T

    def refine(self, kf_key: int, kf_image: np.ndarray, kf_depth: np.ndarray, cur_image: np.ndarray,
               T_cur_kf: np.ndarray) -> AlignResult:
        """Refine ``T_cur_kf`` (keyframe ``kf_key``'s points into the current camera).

        ``kf_key`` identifies the keyframe: its pyramid and points are prepared once and reused
        while the same key comes back.
        """
        T0 = np.asarray(T_cur_kf, dtype=np.float64)
        self.calls += 1
        if not np.all(np.isfinite(T0)):
            return AlignResult(T0, False, math.nan, math.nan, "initial pose not finite")
        self._prepare(kf_key, kf_image, kf_depth)
        cfg = self.config
        if not self._kf_levels:
            return AlignResult(T0, False, math.nan, math.nan, "too few textured keyframe pixels")
        gray = _gray(cur_image)
        pyr = _pyramid(gray, len(self._kf_levels))
        # Huber threshold of the cost from the residuals at the initial pose (the same for
        # both poses compared)
        X = self._points[-1][0]
        ok, s = self._warp(self._kf_levels[-1], X, gray, T0)
        if s.size < cfg.min_points:
            return AlignResult(T0, False, math.nan, math.nan, "too few points inside the image")
        d = s - self._kf_levels[-1].I[ok]
        k = cfg.huber * (1.4826 * _median(np.abs(d - _median(d)), overwrite=True) + 1e-6)
        T = self._solve(pyr, gray, T0)
        before = self._cost(ok, s, k)
        after = self._cost(*self._warp(self._kf_levels[-1], X, gray, T), k)
        if not np.all(np.isfinite(T)):
            return AlignResult(T0, False, before, math.nan, "diverged")
        dT = T @ np.linalg.inv(T0)
        if rotation_angle_deg(dT) > cfg.max_rotation_deg:
            return AlignResult(T0, False, before, after, "rotation change too large")
        scale = self._kf_median if np.isfinite(self._kf_median) else 1.0
        if np.linalg.norm(dT[:3, 3]) > cfg.max_translation * scale:
            return AlignResult(T0, False, before, after, "translation change too large")
        if not after < before:
            return AlignResult(T0, False, before, after, "cost not lowered")
        if after > before * (1.0 - cfg.min_gain):
            return AlignResult(T0, False, before, after, "cost lowered too little")
        return AlignResult(T, True, before, after, "")
