"""Direct pose refinement (frontend.align): recovers a known motion of a textured plane from a
perturbed start, refuses what it cannot trust, and drives the tracker's frame-to-keyframe chain."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from frontend.align import AlignConfig, AlignResult, DirectAligner, se3_exp
from frontend.errors import FrontendError
from frontend.tracker import Tracker, TrackerConfig, rotation_angle_deg

W, H = 224, 96
K = np.array([[180.0, 0.0, 111.5], [0.0, 180.0, 47.5], [0.0, 0.0, 1.0]])


def texture(seed: int = 0) -> np.ndarray:
    """A smooth random texture, RGB uint8 (gradients everywhere, nothing repeats)."""
    rng = np.random.default_rng(seed)
    g = sum(cv2.resize(rng.random((H // s + 1, W // s + 1)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
            / (k + 1) for k, s in enumerate((2, 4, 8)))
    g = (g - g.min()) / (g.max() - g.min())
    return np.repeat((30 + 200 * g)[..., None], 3, axis=2).astype(np.uint8)


def plane_scene(T_cur_kf: np.ndarray, seed: int = 0):
    """Keyframe image, its depth and the current image of a tilted textured plane.

    The plane ``n . X = d`` in the keyframe camera (leaning back like a road seen ahead, so
    depth varies over the image) maps keyframe pixels to current ones by the homography
    ``K (R + t n^T / d) K^-1``.
    """
    kf = texture(seed)
    n = np.array([0.0, -0.35, 1.0])
    n /= np.linalg.norm(n)
    d = 8.0
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    depth = (d / (rays @ n)).astype(np.float32)  # z of the ray's hit (ray z component is 1)
    R, t = T_cur_kf[:3, :3], T_cur_kf[:3, 3]
    Hm = K @ (R + np.outer(t, n) / d) @ np.linalg.inv(K)
    cur = cv2.warpPerspective(kf, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return kf, depth, cur


def motion(rot_deg=(0.3, 1.5, 0.2), t=(0.1, 0.02, 0.6)) -> np.ndarray:
    return se3_exp(np.concatenate([t, np.radians(rot_deg)]))


def errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    D = T @ np.linalg.inv(T_true)
    return rotation_angle_deg(D), float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))


def test_se3_exp_matches_rodrigues_and_is_near_identity_for_small_steps():
    w = np.array([0.1, -0.3, 0.2])
    T = se3_exp(np.concatenate([[1.0, 2.0, 3.0], w]))
    R, _ = cv2.Rodrigues(w)
    assert np.allclose(T[:3, :3], R, atol=1e-12)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    tiny = se3_exp(np.array([1e-4, 0, 0, 0, 0, 1e-12]))
    assert np.allclose(tiny[:3, 3], [1e-4, 0, 0]) and np.allclose(tiny[:3, :3], np.eye(3), atol=1e-11)


def test_refinement_recovers_the_true_motion_from_a_perturbed_start():
    T_true = motion()
    kf, depth, cur = plane_scene(T_true)
    start = se3_exp(np.array([0.04, -0.03, 0.05, *np.radians([0.4, -0.5, 0.3])])) @ T_true
    r0, t0 = errors(start, T_true)
    out = DirectAligner(K).refine(0, kf, depth, cur, start)
    assert isinstance(out, AlignResult) and out.accepted, out.reason
    r1, t1 = errors(out.T_cur_kf, T_true)
    assert r0 > 0.5 and r1 < 0.05 * r0, (r0, r1)
    assert t1 < 0.1 * t0, (t0, t1)
    assert out.cost_after < out.cost_before


def test_refinement_handles_a_brightness_change_and_depth_at_network_size():
    T_true = motion()
    kf, depth, cur = plane_scene(T_true, seed=1)
    cur = np.clip(cur.astype(np.float32) * 1.15 + 12, 0, 255).astype(np.uint8)  # exposure change
    small = cv2.resize(depth, (W // 2, H // 2), interpolation=cv2.INTER_NEAREST)  # as the network gives it
    start = se3_exp(np.array([0.03, 0.0, -0.04, *np.radians([0.3, 0.4, 0.0])])) @ T_true
    out = DirectAligner(K).refine(0, kf, small, cur, start)
    assert out.accepted, out.reason
    r1, t1 = errors(out.T_cur_kf, T_true)
    assert r1 < 0.05 and t1 < 0.01, (r1, t1)


def test_refinement_is_refused_and_the_start_kept_when_it_cannot_be_trusted():
    T_true = motion()
    kf, depth, cur = plane_scene(T_true)
    start = se3_exp(np.array([0.0, 0.0, 0.0, *np.radians([0.5, 0.0, 0.0])])) @ T_true
    # a correction larger than allowed is refused
    out = DirectAligner(K, AlignConfig(max_rotation_deg=0.05)).refine(0, kf, depth, cur, start)
    assert not out.accepted and out.reason == "rotation change too large"
    assert np.array_equal(out.T_cur_kf, start)
    # a textureless keyframe gives nothing to align
    flat = np.full_like(kf, 128)
    out = DirectAligner(K).refine(0, flat, depth, cur, start)
    assert not out.accepted and "textured" in out.reason and np.array_equal(out.T_cur_kf, start)
    # no valid depth either
    out = DirectAligner(K).refine(0, kf, np.zeros_like(depth), cur, start)
    assert not out.accepted and np.array_equal(out.T_cur_kf, start)
    # a non-finite start is passed through untouched
    bad = start.copy()
    bad[0, 3] = np.nan
    out = DirectAligner(K).refine(0, kf, depth, cur, bad)
    assert not out.accepted and "finite" in out.reason


def test_keyframe_preparation_is_reused_while_the_key_stays():
    T_true = motion()
    kf, depth, cur = plane_scene(T_true)
    al = DirectAligner(K)
    al.refine(5, kf, depth, cur, T_true)
    prepared = al._points
    al.refine(5, kf, depth, cur, T_true)
    assert al._points is prepared  # same keyframe: not rebuilt
    al.refine(6, kf, depth, cur, T_true)
    assert al._points is not prepared
    assert al.calls == 3


def test_refinements_against_a_prepared_keyframe_equal_those_of_a_fresh_aligner():
    # what is prepared once per keyframe (pyramid, points, Jacobians, the affine fit's design
    # matrix) gives, frame after frame, exactly what preparing it again for each frame gives
    kf, depth, _ = plane_scene(motion())
    shared = DirectAligner(K)
    for k, rot in enumerate(((0.3, 1.5, 0.2), (0.1, -0.8, 0.0), (-0.4, 0.6, 0.3))):
        T_true = motion(rot_deg=rot, t=(0.05 * k, 0.01, 0.3 + 0.2 * k))
        _, _, cur = plane_scene(T_true)
        cur = np.clip(cur.astype(np.float32) * (1.0 + 0.1 * k) + 5 * k, 0, 255).astype(np.uint8)
        start = se3_exp(np.array([0.03, -0.02, 0.04, *np.radians([0.3, -0.4, 0.2])])) @ T_true
        cached, fresh = shared.refine(7, kf, depth, cur, start), DirectAligner(K).refine(7, kf, depth, cur, start)
        assert cached.accepted and fresh.accepted, (cached.reason, fresh.reason)
        assert np.array_equal(cached.T_cur_kf, fresh.T_cur_kf)
        assert (cached.cost_before, cached.cost_after) == (fresh.cost_before, fresh.cost_after)
        assert errors(cached.T_cur_kf, T_true)[0] < 0.05


@pytest.mark.parametrize("n", [1, 2, 7, 2808])
def test_the_solvers_median_is_numpys_bit_for_bit(n):
    from frontend.align import _median

    rng = np.random.default_rng(n)
    a = rng.normal(size=n) * 1e-3
    a[: n // 3] = a[0]  # ties
    assert _median(a) == np.median(a)
    b = a.copy()
    assert _median(b, overwrite=True) == np.median(a)  # partitioned in place, the same value
    a[n // 2] = np.nan
    assert math.isnan(_median(a)) and math.isnan(np.median(a))
    assert math.isnan(_median(np.zeros(0)))


def test_bad_settings_and_intrinsics_are_one_line_errors():
    with pytest.raises(FrontendError, match="AlignConfig.iterations"):
        AlignConfig(iterations=())
    with pytest.raises(FrontendError, match="AlignConfig.points"):
        AlignConfig(points=0)
    with pytest.raises(FrontendError, match="intrinsics"):
        DirectAligner(np.eye(2))
    with pytest.raises(FrontendError, match="depth map"):
        DirectAligner(K).refine(0, texture(), np.zeros((2, H, W)), texture(), np.eye(4))


# ----------------------------------------------------------------------------------------------
# the tracker with a refinement


class _Fixed:
    """A refinement that answers a fixed ``T_cur_kf`` for every frame, and records its calls."""

    def __init__(self, T, accepted=True):
        self.T, self.ok, self.calls = T, accepted, []

    def __call__(self, key, kf_image, kf_depth, cur_image, T_cur_kf):
        self.calls.append((key, T_cur_kf.copy()))
        return AlignResult(self.T if self.ok else T_cur_kf, self.ok, 1.0, 0.5, "" if self.ok else "cost not lowered")


def _tracker(refine, every=3):
    step = se3_exp(np.array([0.0, 0.0, -0.5, 0.0, math.radians(1.0), 0.0]))  # T_{t+1}_t

    def pose_fn(tgt, ref):
        return np.repeat(step[None], len(tgt), axis=0)

    def depth_fn(images):
        return np.full((len(images), 8, 12), 10.0, np.float32), None

    cfg = TrackerConfig(keyframe_mode="every", keyframe_every=every, window=4)
    return Tracker(cfg, pose_fn, depth_fn, refine_fn=refine), step


def _run(tracker, n=10):
    out = []
    rng = np.random.default_rng(0)
    for _ in range(n):
        out += tracker.track(rng.integers(0, 255, (8, 12, 3), dtype=np.uint8))
    return out + tracker.finish()


def test_tracker_poses_become_frame_to_keyframe_with_an_accepted_refinement():
    T_fix = se3_exp(np.array([0.0, 0.0, -0.4, 0.0, 0.0, 0.0]))  # every frame 0.4 ahead of its keyframe
    refine = _Fixed(T_fix)
    tracker, step = _tracker(refine)
    res = _run(tracker)
    assert [r.index for r in res] == list(range(10))
    assert tracker.refine_counts == {"accepted": 9}
    # frame 0 is the first reference; every keyframe (0, 3, 6, 9) refers to the one before it
    keys = [k for k, _ in refine.calls]
    assert keys == [0, 0, 0, 3, 3, 3, 6, 6, 6]
    # PoseNet's chain from the refined previous pose is the refinement's start
    _, start1 = refine.calls[0]
    assert np.allclose(start1, step)
    world = {r.index: r.T_world_cam for r in res}
    for i in range(1, 10):
        kf = 3 * ((i - 1) // 3)
        assert np.allclose(world[i], world[kf] @ np.linalg.inv(T_fix)), i
        assert np.allclose(res[i].T_prev_cur, np.linalg.inv(world[i - 1]) @ world[i])
        assert res[i].refined
    assert not res[0].refined


def test_tracker_keeps_posenet_poses_when_no_refinement_is_accepted():
    plain, _ = _tracker(None)
    refused, _ = _tracker(_Fixed(np.eye(4), accepted=False))
    a, b = _run(plain), _run(refused)
    for ra, rb in zip(a, b):
        assert np.allclose(ra.T_world_cam, rb.T_world_cam) and not rb.refined
    assert refused.refine_counts == {"cost not lowered": 9}


def test_a_refinement_that_barely_lowers_the_cost_leaves_the_start():
    """``min_gain``: where the start already explains the frame (the true motion here), the
    alignment cannot lower the cost by 10 % and the start stays; from a perturbed start it can."""
    T_true = motion()
    kf, depth, cur = plane_scene(T_true)
    near = DirectAligner(K).refine(0, kf, depth, cur, T_true)
    assert not near.accepted and near.reason in ("cost lowered too little", "cost not lowered"), near.reason
    np.testing.assert_array_equal(near.T_cur_kf, T_true)
    assert near.cost_after > 0.9 * near.cost_before
    taken = DirectAligner(K, AlignConfig(min_gain=0.0)).refine(0, kf, depth, cur, T_true)
    assert taken.accepted or taken.reason == "cost not lowered"
    start = se3_exp(np.array([0.04, -0.03, 0.05, *np.radians([0.4, -0.5, 0.3])])) @ T_true
    assert DirectAligner(K).refine(0, kf, depth, cur, start).accepted
    with pytest.raises(FrontendError, match="min_gain"):
        AlignConfig(min_gain=1.0)


def test_refinement_counts_of_the_frames_kept_when_a_window_is_cut_short():
    """Issue 37.12: Ctrl-C within a window's refinements lost its frames but kept their counts
    ("92 of 139 accepted" for 136 frames); the counts of the frames kept leave them out."""

    class _Interrupting(_Fixed):
        def __call__(self, *args):
            if len(self.calls) == 5:  # frame 6: the third refinement of the second window
                raise KeyboardInterrupt
            return super().__call__(*args)

    tracker, _ = _tracker(_Interrupting(np.eye(4)))
    kept = []
    rng = np.random.default_rng(0)
    with pytest.raises(KeyboardInterrupt):
        for _ in range(10):
            kept += tracker.track(rng.integers(0, 255, (8, 12, 3), dtype=np.uint8))
    assert [r.index for r in kept] == [0, 1, 2, 3]
    assert tracker.refine_counts == {"accepted": 5}  # frames 1-5 were refined ...
    assert tracker.refine_counts_until(len(kept)) == {"accepted": 3}  # ... of which 1-3 were kept


@pytest.mark.parametrize("count", [3000, 800])
def test_the_points_spread_over_the_grid_are_those_of_one_sort_of_every_pixel(count):
    from frontend.align import _spread

    # the selection that sorts every textured pixel by (cell, -gradient, index), as a reference
    def reference(idx, mag, shape):
        H, W = shape
        cells = max(1, int(math.sqrt(count / 8.0)))
        ys, xs = np.divmod(idx, W)
        cell = (ys * cells // H) * cells + (xs * cells // W)
        order = np.argsort(cell - np.minimum(mag, 0.999), kind="stable")
        idx, cell = idx[order], cell[order]
        rank = np.arange(idx.size) - np.searchsorted(cell, np.arange(cells * cells))[cell]
        return idx[rank < max(1, count // (cells * cells))]

    rng = np.random.default_rng(count)
    shape = (256, 832)
    mag = rng.random(shape).astype(np.float32) ** 3  # most pixels weak, as in images
    mag[:40, :300] = 0.25  # a flat patch: ties within cells, decided by the index
    mag[200:, 600:] = 0.0  # a textureless corner: cells with fewer than their share of strong pixels
    mag[200:210, 600:700] = 0.02
    mag[5, 5] = 1.5  # above the 0.999 clip
    idx = np.flatnonzero(mag >= 0.01)
    got = _spread(idx, mag.reshape(-1)[idx], shape, count)
    want = reference(idx, mag.reshape(-1)[idx], shape)
    assert idx.size > 8 * count  # large enough for the pre-selection to drop pixels
    assert np.array_equal(got, want)
