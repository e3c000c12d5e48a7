"""The epipolar refinement on the input's own frames (``tracker.epipolar.full_size``) and the
hybrid refinement (``tracker.refine: hybrid``): a ray-cast street seen at the networks' read size
and at twice that, a hand-held-like small baseline, and a PoseNet start that is lost."""

from __future__ import annotations

import math

import numpy as np
import pytest
from street_scene import render_street

from frontend.align import AlignConfig, DirectAligner, se3_exp
from frontend.epipolar import EpipolarConfig, EpipolarRefiner, HybridRefiner
from frontend.geometry import scale_intrinsics
from frontend.tracker import Tracker, TrackerConfig, rotation_angle_deg

W, H = 320, 96  # the read size
K = np.array([[200.0, 0.0, 159.5], [0.0, 200.0, 47.5], [0.0, 0.0, 1.0]])
K_FULL = np.asarray(scale_intrinsics(K, 2.0, 2.0))  # the input's own frames, 640x192


def _direction_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


@pytest.fixture(scope="module")
def scene():
    """Keyframe and current frame at the read size and at the full size; depth at the read size."""
    T_world_cur = se3_exp(np.concatenate([[0.05, 0.02, 1.0], np.radians([0.3, 1.5, 0.1])]))
    kf, depth = render_street(np.eye(4), K, W, H)
    cur, _ = render_street(T_world_cur, K, W, H)
    kf_full, _ = render_street(np.eye(4), K_FULL, 2 * W, 2 * H)
    cur_full, _ = render_street(T_world_cur, K_FULL, 2 * W, 2 * H)
    return kf, depth, cur, kf_full, cur_full, np.linalg.inv(T_world_cur)


def _start(T_true: np.ndarray, rot_deg: float) -> np.ndarray:
    """A start ``rot_deg`` degrees off in yaw, the translation 20 % long."""
    T = se3_exp(np.array([0, 0, 0, 0, math.radians(rot_deg), 0])) @ T_true
    T[:3, 3] = 1.2 * T_true[:3, 3]
    return T


def test_full_size_frames_give_the_pose_with_the_read_size_intrinsics_and_depth(scene):
    kf, depth, cur, kf_full, cur_full, T_true = scene
    start = _start(T_true, 1.0)
    read = EpipolarRefiner(K)
    at_read = read.refine(0, kf, depth, cur, start)
    full = EpipolarRefiner(K, read_size=(W, H))
    out = full.refine(0, kf, depth, cur, start, full=(kf_full, cur_full))
    assert at_read.accepted and out.accepted, (at_read.reason, out.reason)
    assert np.allclose(full.K, K_FULL)  # K and every pixel setting follow the size
    assert rotation_angle_deg(out.T_cur_kf @ np.linalg.inv(T_true)) < 0.05
    assert _direction_error_deg(out.T_cur_kf[:3, 3], T_true[:3, 3]) < 1.0
    length = np.linalg.norm(out.T_cur_kf[:3, 3]) / np.linalg.norm(T_true[:3, 3])
    assert abs(length - 1) < 0.03, length  # the read-size depth scales the full-size geometry
    # the same keyframe, back at the read size: the geometry follows the images again
    again = full.refine(1, kf, depth, cur, start)
    assert again.accepted and np.allclose(full.K, K)
    assert np.allclose(again.T_cur_kf, at_read.T_cur_kf)


def test_use_read_size_is_what_makes_larger_frames_scale():
    ref = EpipolarRefiner(K, EpipolarConfig(lk_window=9, min_parallax=1.0))
    ref.use_read_size(W, H)
    ref._geometry((2 * H, 2 * W))
    assert ref._cfg.lk_window == 19 and ref._cfg.min_parallax == 2.0 and ref._cfg.lk_levels == 4
    ref._geometry((H, W))
    assert ref._cfg is ref.config


def test_a_small_baseline_far_from_the_scene_is_refined():
    """Depths 60 to 400 times the baseline, as a hand-held camera 640 px wide a few millimetres
    from where it was: every point lies beyond OpenCV's default cheirality distance of 50
    baselines, which used to leave "too few inliers"."""
    T_world_cur = se3_exp(np.concatenate([[0.1, 0.0, 0.0], np.radians([0.0, 0.4, 0.0])]))
    kf, depth = render_street(np.eye(4), K_FULL, 2 * W, 2 * H)
    cur, _ = render_street(T_world_cur, K_FULL, 2 * W, 2 * H)
    T_true = np.linalg.inv(T_world_cur)
    assert depth.min() / 0.1 > 50
    out = EpipolarRefiner(K_FULL, EpipolarConfig(min_parallax=0.5)).refine(0, kf, depth, cur, _start(T_true, 0.3))
    assert out.accepted, out.reason
    assert rotation_angle_deg(out.T_cur_kf @ np.linalg.inv(T_true)) < 0.1


def test_hybrid_takes_the_epipolar_pose_only_where_posenet_is_lost(scene):
    kf, depth, cur, kf_full, cur_full, T_true = scene

    def hybrid() -> HybridRefiner:
        h = HybridRefiner(K, AlignConfig(), EpipolarConfig())
        h.use_read_size(W, H)
        return h

    lost = _start(T_true, 6.0)  # beyond epipolar.lost_rotation_deg (1.5)
    h = hybrid()
    out = h.refine(0, kf, depth, cur, lost, full=(kf_full, cur_full))
    assert out.accepted and h.rescued == 1
    assert rotation_angle_deg(out.T_cur_kf @ np.linalg.inv(T_true)) < 0.05
    # the plain epipolar refinement refuses that start, and the direct alignment cannot reach it
    assert EpipolarRefiner(K).refine(0, kf, depth, cur, lost).reason == "rotation change too large"
    direct_alone = DirectAligner(K, AlignConfig()).refine(0, kf, depth, cur, lost)
    assert not direct_alone.accepted or rotation_angle_deg(direct_alone.T_cur_kf @ np.linalg.inv(T_true)) > 1.0

    close = _start(T_true, 0.5)  # PoseNet near: the direct alignment's result, as refine: direct
    expected = DirectAligner(K, AlignConfig()).refine(0, kf, depth, cur, close)
    h = hybrid()
    out = h.refine(0, kf, depth, cur, close, full=(kf_full, cur_full))
    assert h.rescued == 0 and out.accepted == expected.accepted
    assert np.allclose(out.T_cur_kf, expected.T_cur_kf)
    # without the input's own frames: the direct alignment alone, even when PoseNet is lost
    h = hybrid()
    out = h.refine(0, kf, depth, cur, lost)
    assert h.rescued == 0 and np.allclose(out.T_cur_kf, direct_alone.T_cur_kf)


def test_the_tracker_hands_the_full_size_frames_to_the_refinement():
    seen: list[tuple] = []

    class Refine:
        def __call__(self, key, kf_image, kf_depth, cur_image, T_cur_kf, **full):
            seen.append((key, kf_image.shape, cur_image.shape, {k: tuple(a.shape for a in v) for k, v in full.items()}))
            return type("R", (), {"T_cur_kf": T_cur_kf, "accepted": False, "reason": "test"})()

    def pose_fn(tgt, ref):
        return np.repeat(np.eye(4)[None], len(tgt), axis=0)

    def depth_fn(images):
        return np.ones((len(images), 8, 16), np.float32), None

    rng = np.random.default_rng(0)
    for refine_full in (True, False):
        seen.clear()
        tracker = Tracker(TrackerConfig(window=2, keyframe_mode="every", keyframe_every=3), pose_fn, depth_fn,
                          None, Refine(), refine_full=refine_full)
        for _ in range(4):
            tracker.track(rng.integers(0, 255, (8, 16, 3), dtype=np.uint8),
                          rng.integers(0, 255, (16, 32, 3), dtype=np.uint8))
        tracker.finish()
        assert len(seen) == 3 and all(s[1] == s[2] == (8, 16, 3) for s in seen)
        assert all(s[3] == ({"full": ((16, 32, 3), (16, 32, 3))} if refine_full else {}) for s in seen)


def test_frames_wider_than_640_pixels_are_tracked_at_640(scene):
    kf, depth, cur, _, _, T_true = scene
    K4 = np.asarray(scale_intrinsics(K, 4.0, 4.0))
    T_world_cur = np.linalg.inv(T_true)
    kf_wide, _ = render_street(np.eye(4), K4, 4 * W, 4 * H)  # 1280x384
    cur_wide, _ = render_street(T_world_cur, K4, 4 * W, 4 * H)
    ref = EpipolarRefiner(K, read_size=(W, H))
    out = ref.refine(0, kf, depth, cur, _start(T_true, 1.0), full=(kf_wide, cur_wide))
    assert out.accepted, out.reason
    assert np.allclose(ref.K, K_FULL)  # 640x192: the geometry of the shrunk frames
    assert rotation_angle_deg(out.T_cur_kf @ np.linalg.inv(T_true)) < 0.05
    # the keyframe is shrunk once, when it is prepared; later frames against it shrink only
    # themselves, and (without the chain, so each call sees the same input) get the same pose
    ref = EpipolarRefiner(K, EpipolarConfig(chain=False), read_size=(W, H))
    first = ref.refine(0, kf, depth, cur, _start(T_true, 1.0), full=(kf_wide, cur_wide))
    shrunk, capped = [], ref._capped
    ref._capped = lambda image: shrunk.append(image.shape) or capped(image)
    again = ref.refine(0, kf, depth, cur, _start(T_true, 1.0), full=(kf_wide, cur_wide))
    assert shrunk == [cur_wide.shape]
    np.testing.assert_array_equal(again.T_cur_kf, first.T_cur_kf)


def test_hybrid_keeps_a_right_posenet_against_an_essential_matrix_gone_wrong(scene, monkeypatch):
    """An epipolar pose 3 degrees off a PoseNet that was right: PoseNet's pose explains the
    tracks as well as it (the Sampson costs say so), so it is not taken to be lost."""
    import frontend.epipolar as epipolar
    from frontend.align import AlignResult

    kf, depth, cur, kf_full, cur_full, T_true = scene
    wrong = se3_exp(np.array([0, 0, 0, 0, math.radians(3.0), 0])) @ T_true

    def refine(self, *args, **kwargs):
        return AlignResult(wrong, True, 0.4, 0.3, "")  # PoseNet's cost 0.4 px, the epipolar pose's 0.3

    monkeypatch.setattr(epipolar.EpipolarRefiner, "refine", refine)
    h = HybridRefiner(K)
    h.refine(0, kf, depth, cur, T_true, full=(kf_full, cur_full))
    assert h.rescued == 0
    monkeypatch.setattr(epipolar.EpipolarRefiner, "refine",
                        lambda self, *a, **k: AlignResult(wrong, True, 3.0, 0.3, ""))  # PoseNet 10x worse
    out = h.refine(0, kf, depth, cur, T_true, full=(kf_full, cur_full))
    assert h.rescued == 1 and np.array_equal(out.T_cur_kf, wrong)
