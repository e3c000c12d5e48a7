"""Epipolar pose refinement (frontend.epipolar): recovers a known motion in a ray-cast street from
a perturbed start, takes the translation's length from the keyframe depth or PoseNet, and refuses
what it cannot trust."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from street_scene import render_street

from frontend.align import se3_exp
from frontend.epipolar import EpipolarConfig, EpipolarRefiner, pair_rotation
from frontend.errors import FrontendError
from frontend.tracker import rotation_angle_deg

W, H = 320, 96
K = np.array([[200.0, 0.0, 159.5], [0.0, 200.0, 47.5], [0.0, 0.0, 1.0]])


def render(T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return render_street(T_world_cam, K, W, H)


def motion(rot_deg=(0.3, 1.5, 0.1), t=(0.05, 0.02, 1.0)) -> np.ndarray:
    """``T_world_cur``: the current camera in the keyframe's frame (forward is +z)."""
    return se3_exp(np.concatenate([t, np.radians(rot_deg)]))


@pytest.fixture(scope="module")
def scene():
    kf, depth = render(np.eye(4))
    T_world_cur = motion()
    cur, _ = render(T_world_cur)
    return kf, depth, cur, np.linalg.inv(T_world_cur)


def _start(T_true: np.ndarray) -> np.ndarray:
    """PoseNet-like start: 1 degree off in rotation, translation 20 % long and 8 degrees off."""
    T = se3_exp(np.array([0, 0, 0, 0.01, -0.012, 0.005])) @ T_true
    T[:3, 3] = 1.2 * (cv2.Rodrigues(np.array([0.0, math.radians(8), 0.0]))[0] @ T_true[:3, 3])
    return T


def _direction_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def test_refinement_recovers_rotation_heading_and_length_from_the_keyframe_depth(scene):
    kf, depth, cur, T_true = scene
    start = _start(T_true)
    assert rotation_angle_deg(start @ np.linalg.inv(T_true)) > 0.9
    ref = EpipolarRefiner(K)
    out = ref.refine(0, kf, depth, cur, start)
    assert out.accepted, out.reason
    assert rotation_angle_deg(out.T_cur_kf @ np.linalg.inv(T_true)) < 0.05
    assert _direction_error_deg(out.T_cur_kf[:3, 3], T_true[:3, 3]) < 1.0
    length = np.linalg.norm(out.T_cur_kf[:3, 3]) / np.linalg.norm(T_true[:3, 3])
    assert abs(length - 1) < 0.03, length
    assert ref.last_inliers >= 100 and ref.last_parallax > 1.0
    assert out.cost_after < out.cost_before  # the refined pose explains the tracks better


def test_depth_at_the_network_size_and_a_scaled_depth_scale_the_translation(scene):
    kf, depth, cur, T_true = scene
    small = cv2.resize(depth, (W // 2, H // 2), interpolation=cv2.INTER_AREA) * 3.0  # other units
    out = EpipolarRefiner(K).refine(0, kf, small, cur, _start(T_true))
    assert out.accepted, out.reason
    length = np.linalg.norm(out.T_cur_kf[:3, 3]) / np.linalg.norm(T_true[:3, 3])
    assert abs(length - 3.0) < 0.1, length


def test_posenet_scale_keeps_the_starts_translation_length(scene):
    kf, depth, cur, T_true = scene
    start = _start(T_true)
    out = EpipolarRefiner(K, EpipolarConfig(scale="posenet")).refine(0, kf, depth, cur, start)
    assert out.accepted, out.reason
    assert np.isclose(np.linalg.norm(out.T_cur_kf[:3, 3]), np.linalg.norm(start[:3, 3]))
    assert _direction_error_deg(out.T_cur_kf[:3, 3], T_true[:3, 3]) < 1.0


def test_refinement_is_refused_and_the_start_kept_when_it_cannot_be_trusted(scene):
    kf, depth, cur, T_true = scene
    start = _start(T_true)
    cases = [
        (EpipolarConfig(max_rotation_deg=0.5), kf, cur, start, "rotation change too large"),
        (EpipolarConfig(max_direction_deg=4.0), kf, cur, start, "direction change too large"),
        (EpipolarConfig(min_parallax=50.0), kf, cur, start, "too little parallax"),
        (EpipolarConfig(), np.full_like(kf, 128), cur, start, "too few tracked corners"),
    ]
    for cfg, a, b, T0, reason in cases:
        out = EpipolarRefiner(K, cfg).refine(0, a, depth, b, T0)
        assert not out.accepted and out.reason == reason, (reason, out.reason)
        assert np.array_equal(out.T_cur_kf, T0)
    # the same image again: no translation, so no essential matrix to trust
    out = EpipolarRefiner(K).refine(0, kf, depth, kf, start)
    assert not out.accepted and np.array_equal(out.T_cur_kf, start)
    assert out.reason in ("too little parallax", "too few inliers", "no unique essential matrix"), out.reason
    bad = start.copy()
    bad[0, 3] = np.nan
    out = EpipolarRefiner(K).refine(0, kf, depth, cur, bad)
    assert not out.accepted and out.reason == "initial pose not finite"


def test_pair_rotation_recovers_the_rotation_from_two_frames_alone(scene):
    kf, _, cur, T_true = scene
    R = pair_rotation(kf, cur, K)
    assert R is not None
    T = np.eye(4)
    T[:3, :3] = R
    T_rot = np.eye(4)
    T_rot[:3, :3] = T_true[:3, :3]
    assert rotation_angle_deg(T_rot) > 1.4  # the motion turns by about 1.5 degrees
    assert rotation_angle_deg(T @ np.linalg.inv(T_rot)) < 0.05
    # the other direction gives the inverse rotation
    R_back = pair_rotation(cur, kf, K)
    assert R_back is not None
    T[:3, :3] = R_back @ R
    assert rotation_angle_deg(T) < 0.05


def test_pair_rotation_refuses_what_it_cannot_trust(scene):
    kf, _, cur, _ = scene
    assert pair_rotation(kf, kf, K) is None  # no translation: no essential matrix to trust
    assert pair_rotation(np.full_like(kf, 128), cur, K) is None  # no corners
    assert pair_rotation(kf, cur, K, EpipolarConfig(min_parallax=50.0)) is None
    assert pair_rotation(kf, cur, K, EpipolarConfig(max_rotation_deg=0.5)) is None
    with pytest.raises(FrontendError, match="intrinsics"):
        pair_rotation(kf, cur, np.eye(2))
    with pytest.raises(FrontendError, match="frame sizes differ"):
        pair_rotation(kf, cur[:, :-8].copy(), K)
    with pytest.raises(FrontendError, match="uint8"):
        pair_rotation(kf.astype(np.float32), cur, K)


def test_keyframe_corners_are_found_once_per_key(scene, monkeypatch):
    kf, depth, cur, T_true = scene
    calls = []
    real = cv2.goodFeaturesToTrack
    monkeypatch.setattr(cv2, "goodFeaturesToTrack", lambda *a, **k: calls.append(1) or real(*a, **k))
    ref = EpipolarRefiner(K)
    ref.refine(5, kf, depth, cur, T_true)
    ref.refine(5, kf, depth, cur, T_true)
    assert len(calls) == 1
    ref.refine(6, kf, depth, cur, T_true)
    assert len(calls) == 2 and ref.calls == 3


def test_bad_settings_and_inputs_name_what_is_wrong(scene):
    kf, depth, cur, T_true = scene
    with pytest.raises(FrontendError, match="EpipolarConfig.lk_window"):
        EpipolarConfig(lk_window=2)
    with pytest.raises(FrontendError, match="EpipolarConfig.scale"):
        EpipolarConfig(scale="flow")
    with pytest.raises(FrontendError, match="EpipolarConfig.ransac_threshold"):
        EpipolarConfig(ransac_threshold=0)
    with pytest.raises(FrontendError, match="EpipolarConfig.min_inliers"):
        EpipolarConfig(min_inliers=4)
    with pytest.raises(FrontendError, match="intrinsics"):
        EpipolarRefiner(np.eye(2))
    with pytest.raises(FrontendError, match="depth map"):
        EpipolarRefiner(K).refine(0, kf, depth[None], cur, T_true)
    with pytest.raises(FrontendError, match="differs from the keyframe"):
        EpipolarRefiner(K).refine(0, kf, depth, cur[:, :-8].copy(), T_true)
    with pytest.raises(FrontendError, match="uint8"):
        EpipolarRefiner(K).refine(0, kf.astype(np.float32), depth, cur, T_true)


def test_real_kitti_frames_rotation_and_heading_from_a_noisy_start(shared_data):
    """KITTI 06, left grey camera at full size: from starts 0.3 degrees off per axis, the
    refinement recovers each frame pair's rotation to a few hundredths of a degree (measured over
    the 50 pairs: median 0.025 degrees, at most 0.15 in frames 0-10, where KITTI's own GPS/IMU
    ground truth may account for part of it; heading median 0.27 degrees)."""
    from scslam.datasets import open_sequence

    seq = open_sequence("kitti_odometry", shared_data / "kitti_odometry", "06", camera=0)
    gt = seq.gt_poses
    rng = np.random.default_rng(0)
    ref = EpipolarRefiner(seq.K, EpipolarConfig(scale="posenet"))
    rot, start_rot, heading = [], [], []
    for i in range(len(seq) - 1):
        T_true = np.linalg.inv(gt[i + 1]) @ gt[i]
        T0 = se3_exp(np.r_[0.0, 0.0, 0.0, np.radians(rng.normal(0, 0.3, 3))]) @ T_true
        out = ref.refine(i, seq[i].image, np.ones((4, 4), np.float32), seq[i + 1].image, T0)
        assert out.accepted, (i, out.reason)
        rot.append(rotation_angle_deg(out.T_cur_kf @ np.linalg.inv(T_true)))
        start_rot.append(rotation_angle_deg(T0 @ np.linalg.inv(T_true)))
        heading.append(_direction_error_deg(out.T_cur_kf[:3, 3], T_true[:3, 3]))
    assert np.median(rot) < 0.05 and max(rot) < 0.25, rot
    assert np.median(start_rot) > 0.3
    assert np.median(heading) < 1.0, heading
