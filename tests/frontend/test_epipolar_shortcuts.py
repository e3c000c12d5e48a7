"""The epipolar refinement's two shortcuts give exactly what the plain OpenCV calls give: Lucas-Kanade
tracked back only where the forward track converged, and the cheirality test run on RANSAC's inliers
alone (a ray-cast street with corners that leave the frame, and outlier tracks)."""

from __future__ import annotations

import cv2
import numpy as np
from street_scene import render_street

from frontend.align import se3_exp
from frontend.epipolar import EpipolarConfig, _essential_pose, _lk_checked

W, H = 320, 96
K = np.array([[200.0, 0.0, 159.5], [0.0, 200.0, 47.5], [0.0, 0.0, 1.0]])


def _plain_lk(src_gray, gray, src, cfg):
    """Forward and backward over every point, as two full calls."""
    lk = dict(winSize=(cfg.lk_window, cfg.lk_window), maxLevel=cfg.lk_levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(src_gray, gray, src, None, **lk)
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(gray, src_gray, p1, src.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    b = p1.reshape(-1, 2)
    ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1)
    ok &= np.linalg.norm(p0r.reshape(-1, 2) - src.reshape(-1, 2), axis=1) < cfg.fb_threshold
    ok &= (b[:, 0] >= 0) & (b[:, 0] <= W - 1) & (b[:, 1] >= 0) & (b[:, 1] <= H - 1)
    return p1, ok


def test_tracking_back_only_the_converged_points_changes_nothing():
    cfg = EpipolarConfig()
    kf, _ = render_street(np.eye(4), K, W, H)
    # a wide step with a turn: corners near the edges leave the frame and fail forward
    cur, _ = render_street(se3_exp(np.concatenate([[0.3, 0.05, 2.0], np.radians([0.5, 6.0, 0.3])])), K, W, H)
    g0, g1 = cv2.cvtColor(kf, cv2.COLOR_RGB2GRAY), cv2.cvtColor(cur, cv2.COLOR_RGB2GRAY)
    src = cv2.goodFeaturesToTrack(g0, 500, 0.001, 3.0, blockSize=3).astype(np.float32).reshape(-1, 1, 2)
    expected_p1, expected_ok = _plain_lk(g0, g1, src, cfg)
    p1, ok = _lk_checked(g0, g1, src, None, cfg)
    assert np.array_equal(p1, expected_p1) and np.array_equal(ok, expected_ok)
    fwd_failed = len(src) - int(cv2.calcOpticalFlowPyrLK(g0, g1, src, None, winSize=(9, 9), maxLevel=3)[1].sum())
    assert fwd_failed > 0, "the case must have forward failures for the shortcut to matter"
    assert 0 < ok.sum() < len(src)


def test_cheirality_on_the_ransac_inliers_alone_gives_the_same_pose_and_inliers():
    rng = np.random.default_rng(3)
    X = np.c_[rng.uniform(-4, 4, 400), rng.uniform(-1.5, 1.5, 400), rng.uniform(3, 30, 400)]
    T = se3_exp(np.concatenate([[0.1, 0.02, 1.0], np.radians([0.4, 2.0, 0.2])]))
    a = X @ K.T
    a = a[:, :2] / a[:, 2:]
    Y = X @ T[:3, :3].T + T[:3, 3]
    b = Y @ K.T
    b = b[:, :2] / b[:, 2:] + rng.normal(0, 0.1, (400, 2))
    b[:60] += rng.uniform(-15, 15, (60, 2))  # outlier tracks
    cfg = EpipolarConfig()
    cv2.setRNGSeed(7)
    E, mask = cv2.findEssentialMat(a, b, K, method=cv2.USAC_ACCURATE, prob=0.999, threshold=cfg.ransac_threshold)
    _, R_ref, t_ref, m_ref, _ = cv2.recoverPose(E, a, b, K, distanceThresh=1e6, mask=mask.copy())
    inl = m_ref.reshape(-1) > 0
    assert 0 < (mask.reshape(-1) == 0).sum() and inl.sum() >= cfg.min_inliers
    cv2.setRNGSeed(7)
    R, t, a_in, b_in, _ = _essential_pose(a, b, K, np.linalg.inv(K), cfg)
    assert np.array_equal(R, R_ref)
    assert np.array_equal(t, t_ref.reshape(3) / max(np.linalg.norm(t_ref), 1e-12))
    assert np.array_equal(a_in, a[inl]) and np.array_equal(b_in, b[inl])
