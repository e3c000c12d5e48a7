"""A loop's relative pose from the two images' epipolar geometry, with the depth for its length only.

PnP on a keyframe's learned depth absorbs the depth's errors into the pose: learned depth is off
by a smooth factor that varies across the image (and more at edges and far surfaces), and PnP
trades rotation against translation to fit it; on the kitchen's true revisit (keyframes
326/336-493, 0.28 m and 15-20 deg apart) its rotation came out 8-11 deg off. The essential matrix
of the same ORB matches gives the rotation and the translation's direction from the pixels
alone; the depth is then needed for one number, the translation's length.

With little parallax (the cameras turned on the spot, or moved little against the scene's depth)
the essential matrix is ill-determined; then the rotation is the one that best aligns the two
sets of viewing rays (a pure rotation's fit, off by at most about the parallax), and the
translation is fitted to the 3-D points with that rotation held fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class EpipolarPose:
    """Relative pose of two views from their matches.

    Attributes:
        R_j_i: (3, 3) rotation mapping directions of view ``i`` into view ``j``.
        direction: (3,) unit translation of ``T_j_i`` (in ``j``), or None when the parallax is
            too small to tell it (then the translation is left to the 3-D points).
        inliers: (N,) bool over the matches: epipolar (or, without parallax, rotation) inliers.
        parallax_deg: median angle between the inliers' rays once the rotation is undone.
    """

    R_j_i: np.ndarray
    direction: np.ndarray | None
    inliers: np.ndarray
    parallax_deg: float


def rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) unit viewing rays of pixels ``uv`` (N, 2) under intrinsics ``K`` (3, 3)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ np.linalg.inv(K).T
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of the rotation ``Ra^T Rb``, degrees."""
    c = (float(np.trace(np.asarray(Ra).T @ np.asarray(Rb))) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def ray_rotation(ri: np.ndarray, rj: np.ndarray) -> np.ndarray:
    """Rotation ``R`` minimising ``sum |rj - R ri|^2`` over unit rays (N, 3) (Kabsch)."""
    U, _, Vt = np.linalg.svd(rj.T @ ri)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _parallax_deg(R: np.ndarray, ri: np.ndarray, rj: np.ndarray) -> float:
    if not len(ri):
        return math.nan
    c = np.clip(np.sum((ri @ R.T) * rj, axis=1), -1.0, 1.0)
    return float(np.degrees(np.median(np.arccos(c))))


def epipolar_pose(
    uv_i: np.ndarray, uv_j: np.ndarray, K: np.ndarray, threshold: float, confidence: float,
    min_parallax_deg: float, min_inliers: int = 8,
) -> EpipolarPose | None:
    """Relative rotation (and translation direction) of view ``j`` from view ``i``.

    Args:
        uv_i, uv_j: (N, 2) matched pixels in the two images (same intrinsics ``K``).
        K: (3, 3) intrinsics.
        threshold: epipolar inlier threshold, pixels (Sampson distance).
        confidence: RANSAC confidence.
        min_parallax_deg: below this median parallax the essential matrix is not trusted: the
            rotation comes from the rays alone and ``direction`` is None.
        min_inliers: fewer inliers than this: None.

    Returns:
        An :class:`EpipolarPose`, or None when no geometry was found.
    """
    uv_i = np.asarray(uv_i, dtype=np.float64).reshape(-1, 2)
    uv_j = np.asarray(uv_j, dtype=np.float64).reshape(-1, 2)
    if len(uv_i) < max(int(min_inliers), 5):
        return None
    try:  # MAGSAC++: deterministic, and a sharper model than RANSAC's at the same threshold
        E, mask = cv2.findEssentialMat(uv_i, uv_j, K, method=cv2.USAC_MAGSAC,
                                       prob=float(confidence), threshold=float(threshold))
    except cv2.error:  # a degenerate minimal sample set (coincident matches): no model
        return None
    if E is None or E.shape != (3, 3) or mask is None:
        return None
    n, R, t, pose_mask = cv2.recoverPose(E, uv_i, uv_j, K, mask=mask.copy())
    inliers = pose_mask.reshape(-1) > 0
    ri, rj = rays(uv_i, K), rays(uv_j, K)
    if int(inliers.sum()) >= min_inliers:
        parallax = _parallax_deg(R, ri[inliers], rj[inliers])
        if parallax >= min_parallax_deg:
            return EpipolarPose(R, t.reshape(3) / np.linalg.norm(t), inliers, parallax)
    else:  # a turn on the spot leaves E arbitrary, and its cheirality test may keep few points
        inliers = mask.reshape(-1) > 0
        if int(inliers.sum()) < min_inliers:
            return None
    # Too little parallax to trust E: the rotation that aligns the rays, with its own inliers
    # (rays within the threshold's angle, plus the parallax the inliers of E show).
    R = ray_rotation(ri[inliers], rj[inliers])
    tol = math.atan(float(threshold) / float(K[0, 0])) + math.radians(min_parallax_deg)
    c = np.clip(np.sum((ri @ R.T) * rj, axis=1), -1.0, 1.0)
    inliers = np.arccos(c) <= tol
    if int(inliers.sum()) < min_inliers:
        return None
    R = ray_rotation(ri[inliers], rj[inliers])
    return EpipolarPose(R, None, inliers, _parallax_deg(R, ri[inliers], rj[inliers]))


def translation(R: np.ndarray, direction: np.ndarray | None, points_i: np.ndarray,
                rays_j: np.ndarray) -> np.ndarray | None:
    """Translation of ``T_j_i`` given its rotation, from 3-D points of ``i`` (N, 3) and the rays
    (N, 3) that see them in ``j``.

    With a ``direction``: its length only, the weighted median over the points of the length
    that puts each point on its ray (a point's weight grows with how much the length moves it
    across the ray), so the depth's errors scale the step but cannot turn it. Without: the
    least-squares translation with ``R`` fixed (each point's distance to its ray), then again
    over the points within three times the median residual. None when undetermined.
    """
    Q = np.asarray(points_i, dtype=np.float64) @ R.T  # the points, rotated into j's axes
    x = np.asarray(rays_j, dtype=np.float64)
    if len(Q) < 3:
        return None
    if direction is not None:
        a = np.cross(x, direction)  # how a unit length moves a point across its ray
        b = np.cross(x, Q)
        w = np.sum(a * a, axis=1)
        ok = w > 1e-12
        if ok.sum() < 3:
            return None
        s = -np.sum(a[ok] * b[ok], axis=1) / w[ok]
        order = np.argsort(s)
        cum = np.cumsum(w[ok][order])
        length = float(s[order][np.searchsorted(cum, 0.5 * cum[-1])])
        return length * np.asarray(direction, dtype=np.float64)
    # (I - x x^T)(Q + t) = 0 per point: the part of Q + t across the ray vanishes.
    proj = np.eye(3)[None] - x[:, :, None] * x[:, None, :]
    keep = np.ones(len(Q), bool)
    t = np.zeros(3)
    for _ in range(2):
        A = proj[keep].reshape(-1, 3)
        y = -np.einsum("nkl,nl->nk", proj[keep], Q[keep]).reshape(-1)
        t = np.linalg.lstsq(A, y, rcond=None)[0]
        r = np.linalg.norm(np.einsum("nkl,nl->nk", proj, Q + t), axis=1) / np.linalg.norm(Q + t, axis=1)
        keep = r <= 3.0 * max(float(np.median(r)), 1e-9)
        if keep.sum() < 3:
            return None
    return t
