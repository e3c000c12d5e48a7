"""Loop closure on real 7-Scenes RGB-D frames: PnP pose of a known pair, units of the candidate's
depth, rejection of non-overlapping pairs and of a repeated-texture pair, and precision of the
streaming detector against ground-truth poses; the pose-uncertainty, depth-edge and odometry
checks on constructed cases."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from backend.errors import BackendError
from backend.loop_closure import (
    LoopClosureConfig,
    LoopDetector,
    position_sigma,
    thumbnail_descriptor,
    verify_pair,
)

K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])

#: PnP settings for these 640x480 frames (the defaults suit the networks' 416x128 images)
VGA = {"reprojection_error": 4.0, "ransac_iterations": 500}


@pytest.fixture(scope="module")
def frame(redkitchen_frame):
    """``frame(i)``: 7-Scenes redkitchen frame ``i`` (tests/conftest.py)."""
    return redkitchen_frame


def relative_gt(frame, i: int, j: int) -> np.ndarray:
    """Ground-truth T_i_j."""
    return np.linalg.inv(frame(i)[2]) @ frame(j)[2]


def pose_error(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in the poses' units)."""
    E = np.linalg.inv(T_ref) @ T
    angle = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return float(angle), float(np.linalg.norm(E[:3, 3]))


def overlap(frame, i: int, j: int) -> float:
    """Fraction of a grid of frame i's depth that lands in frame j with a matching depth (gt poses)."""
    _, di, _ = frame(i)
    _, dj, _ = frame(j)
    v, u = np.mgrid[4:480:16, 4:640:16]
    z = di[v, u]
    keep = z > 0
    u, v, z = u[keep], v[keep], z[keep]
    P = np.stack([(u - 320) / 585 * z, (v - 240) / 585 * z, z, np.ones_like(z)])
    Q = (np.linalg.inv(relative_gt(frame, i, j)) @ P)[:3]
    zq = Q[2]
    front = zq > 0.1
    uq = 585 * Q[0] / np.where(front, zq, 1) + 320
    vq = 585 * Q[1] / np.where(front, zq, 1) + 240
    ok = front & (uq >= 0) & (uq < 640) & (vq >= 0) & (vq < 480)
    dq = np.zeros_like(zq)
    dq[ok] = dj[vq[ok].astype(int), uq[ok].astype(int)]
    ok &= (dq > 0) & (np.abs(dq - zq) < 0.05 + 0.05 * zq)
    return float(ok.mean())


# ------------------------------------------------------------------------------ pair verification
def test_pair_pose_matches_ground_truth(frame):
    img_i, depth_i, _ = frame(0)
    img_j, depth_j, _ = frame(30)
    r = verify_pair(img_i, depth_i, img_j, K, depth_j=depth_j, i=0, j=30)
    assert (r.i, r.j) == (0, 30)
    assert r.accepted and r.reason == "accepted"
    assert r.inliers >= 100 and r.inlier_ratio > 0.5
    rot, trans = pose_error(r.T_i_j, relative_gt(frame, 0, 30))
    assert rot < 1.0 and trans < 0.02  # degrees, metres (the pair is 5 cm apart)
    assert r.scale_i_j == pytest.approx(1.0, rel=0.02)
    assert r.depth_consistency > 0.9
    assert 0 < r.position_sigma < 0.005  # well constrained: < 1 cm at ~2.5 m median depth
    assert np.isnan(r.drift)  # no odometry handed in


def test_loop_pose_comes_in_the_candidates_depth_units(frame):
    """Network depth has an arbitrary unit per keyframe: the pose follows the candidate's."""
    img_i, depth_i, _ = frame(0)
    img_j, depth_j, _ = frame(30)
    metric = verify_pair(img_i, depth_i, img_j, K, depth_j=depth_j)
    scaled = verify_pair(img_i, 0.25 * depth_i, img_j, K, depth_j=0.5 * depth_j)
    assert scaled.accepted
    np.testing.assert_allclose(scaled.T_i_j[:3, 3], 0.25 * metric.T_i_j[:3, 3], atol=1e-3)
    np.testing.assert_allclose(scaled.T_i_j[:3, :3], metric.T_i_j[:3, :3], atol=1e-3)
    # one unit of j's depth (0.5 units per metre) is 0.5 units of i's (0.25 units per metre)
    assert scaled.scale_i_j == pytest.approx(0.5, rel=0.02)


@pytest.mark.parametrize("pair", [(150, 400), (100, 450), (50, 420), (125, 425)])
def test_non_overlapping_pairs_are_rejected(frame, pair):
    i, j = pair
    assert overlap(frame, i, j) < 0.05  # the ground truth says they do not see the same surfaces
    img_i, depth_i, _ = frame(i)
    img_j, depth_j, _ = frame(j)
    r = verify_pair(img_i, depth_i, img_j, K, depth_j=depth_j, i=i, j=j)
    assert not r.accepted
    assert r.reason in ("no matches", "few matches", "pnp failed", "few inliers", "low inlier ratio",
                        "uncertain pose")


def test_depth_check_rejects_a_pose_fitted_to_repeated_texture(frame):
    """Frames 280 and 455 both see the tiled wall; ORB + PnP lock onto a pose ~19 degrees off."""
    config = LoopClosureConfig(min_inliers=20)
    img_i, depth_i, _ = frame(280)
    img_j, depth_j, _ = frame(455)
    blind = verify_pair(img_i, depth_i, img_j, K, config)
    assert blind.accepted  # ORB + PnP alone are fooled ...
    assert pose_error(blind.T_i_j, relative_gt(frame, 280, 455))[0] > 10.0
    checked = verify_pair(img_i, depth_i, img_j, K, config, depth_j=depth_j)
    assert not checked.accepted and checked.reason == "inconsistent depth"  # ... the depth is not
    assert checked.depth_consistency < config.min_depth_consistency


def test_pnp_is_not_tried_below_min_inliers_matches(frame):
    img_i, depth_i, _ = frame(0)
    img_j, depth_j, _ = frame(30)
    r = verify_pair(img_i, depth_i, img_j, K, LoopClosureConfig(min_inliers=5000), depth_j=depth_j)
    assert 100 < r.matches < 5000
    assert (r.accepted, r.reason, r.inliers, r.T_i_j) == (False, "few matches", 0, None)


def test_uncertain_pose_is_rejected(frame):
    img_i, depth_i, _ = frame(0)
    img_j, depth_j, _ = frame(30)
    r = verify_pair(img_i, depth_i, img_j, K, LoopClosureConfig(max_position_sigma=1e-4), depth_j=depth_j)
    assert r.inliers >= 100 and r.position_sigma > 1e-4
    assert not r.accepted and r.reason == "uncertain pose"


def _projected(P: np.ndarray, K: np.ndarray, w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points after the left perturbation P' = exp([w]x) P + v."""
    Q = P @ cv2.Rodrigues(w)[0].T + v
    return (Q[:, :2] / Q[:, 2:]) * np.diag(K)[:2] + K[:2, 2]


def test_position_sigma_matches_a_numerical_covariance():
    rng = np.random.default_rng(0)
    Kq = np.array([[300.0, 0.0, 208.0], [0.0, 300.0, 64.0], [0.0, 0.0, 1.0]])
    P = np.stack([rng.uniform(-8, 8, 60), rng.uniform(-3, 1.5, 60), rng.uniform(6, 40, 60)], axis=1)
    residuals = rng.normal(0.0, 1.5, (60, 2))
    # independent reference: finite-difference Jacobian of the projections
    J = np.empty((120, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        J[:, k] = ((_projected(P, Kq, d[:3], d[3:]) - _projected(P, Kq, -d[:3], -d[3:])) / 2e-6).ravel()
    s2 = np.sum(residuals**2) / (120 - 6)
    expected = np.sqrt(np.trace(s2 * np.linalg.inv(J.T @ J)[3:, 3:]))
    assert position_sigma(P, residuals, Kq) == pytest.approx(expected, rel=1e-4)
    # units follow the points; exact residuals read as 0.5 px
    assert position_sigma(3.0 * P, residuals, Kq) == pytest.approx(3.0 * expected, rel=1e-4)
    floor = position_sigma(P, np.zeros_like(residuals), Kq)
    assert floor == pytest.approx(expected * 0.5 / np.sqrt(s2), rel=1e-4)
    # points far away in one corner constrain the distance along the view poorly
    far = np.stack([rng.uniform(-2, 2, 60), rng.uniform(-1, 1, 60), rng.uniform(60, 90, 60)], axis=1)
    assert position_sigma(far, residuals, Kq) > 20 * expected
    assert position_sigma(P[:3], residuals[:3], Kq) == np.inf


def test_features_on_depth_edges_get_no_3d_point(frame):
    """The same image twice: a depth step through the middle removes the features on it."""
    img = frame(0)[0]
    flat = np.full((480, 640), 2.0, np.float32)
    step = flat.copy()
    step[:, 320:] = 3.0
    ref = verify_pair(img, flat, img, K, depth_j=flat)
    edged = verify_pair(img, step, img, K, depth_j=step)
    kept = verify_pair(img, step, img, K, LoopClosureConfig(max_depth_step=0.0), depth_j=step)
    assert ref.accepted and edged.accepted and kept.accepted
    assert kept.matches == ref.matches
    assert 0 < ref.matches - edged.matches < 0.2 * ref.matches  # the features within a pixel of the step
    np.testing.assert_allclose(edged.T_i_j, np.eye(4), atol=1e-3)


# ---------------------------------------------------------------------------- streaming detector
@pytest.mark.slow
def test_detector_precision_against_ground_truth_revisits(frame):
    """Keyframes every 10th of 500 frames; the camera returns to frames ~270-310 at ~470-499.

    A loop counts as true when its pose is within 10 degrees and 0.3 m of the ground truth:
    7-Scenes colour and depth are not registered, which biases colour-based PnP by a few
    degrees on wide-baseline pairs, while the false loops it must avoid are off by 12-20 degrees.
    """
    detector = LoopDetector(K, LoopClosureConfig(exclude_recent=10, **VGA))
    accepted = []
    for j in range(0, 500, 10):
        img, depth, _ = frame(j)
        for r in detector.add_keyframe(j, img, depth):
            assert j - r.i > 10 * 10  # never one of the 10 most recent keyframes
            if r.accepted:
                rot, trans = pose_error(r.T_i_j, relative_gt(frame, r.i, r.j))
                accepted.append(rot < 10.0 and trans < 0.3)
    assert len(detector) == 50
    assert len(accepted) >= 3
    assert np.mean(accepted) >= 0.95


@pytest.mark.slow
def test_spilled_features_give_the_same_loops(frame, tmp_path):
    """Keeping the keyframes' features in files changes nothing of the results."""
    config = LoopClosureConfig(exclude_recent=10, **VGA)
    memory, spilled = LoopDetector(K, config), LoopDetector(K, config, spill_dir=tmp_path / "f")
    found = 0
    for j in range(0, 500, 10):
        img, depth, _ = frame(j)
        a, b = memory.add_keyframe(j, img, depth), spilled.add_keyframe(j, img, depth)
        assert [(r.i, r.j, r.accepted, r.reason, r.inliers, r.matches) for r in a] == \
            [(r.i, r.j, r.accepted, r.reason, r.inliers, r.matches) for r in b]
        for ra, rb in zip(a, b):
            if ra.T_i_j is not None:
                np.testing.assert_array_equal(ra.T_i_j, rb.T_i_j)
        found += sum(r.accepted for r in a)
    assert found >= 3
    assert len(list((tmp_path / "f").glob("features_*.npz"))) == 50
    assert all(not hasattr(item, "points") for item in spilled._features._items)  # only paths held
    (tmp_path / "f" / "features_000000.npz").write_bytes(b"broken")
    with pytest.raises(BackendError, match="features_000000.npz: cannot read"):
        spilled._features[0]


def test_exclude_recent_and_handed_in_descriptors(frame):
    img, depth, _ = frame(0)
    detector = LoopDetector(
        K, LoopClosureConfig(exclude_recent=3, num_candidates=2, candidate_separation=1, best_only=False)
    )
    counts = [len(detector.add_keyframe(k, img, depth, descriptor=np.ones(8))) for k in range(6)]
    assert counts == [0, 0, 0, 0, 1, 2]
    last = detector.add_keyframe(6, img, depth, descriptor=np.ones(8))
    assert all(r.accepted and r.score == pytest.approx(1.0) for r in last)
    np.testing.assert_allclose(last[0].T_i_j, np.eye(4), atol=1e-3)  # the same image
    with pytest.raises(BackendError, match="descriptor has 4 entries"):
        detector.add_keyframe(7, img, depth, descriptor=np.ones(4))
    with pytest.raises(BackendError, match="already added"):
        detector.add_keyframe(6, img, depth, descriptor=np.ones(8))


def test_loops_that_contradict_the_odometry_are_rejected(frame):
    """The same image at every keyframe: a loop says 'same place'. Odometry that has the camera
    drive 4 m between keyframes (16 m from keyframe 0 to 4) contradicts it; odometry that stays
    put, or drifts less than ``max_drift`` of the path, does not."""
    img, depth, _ = frame(0)
    config = LoopClosureConfig(exclude_recent=3, num_candidates=1)

    def last_loop(step: np.ndarray):
        detector = LoopDetector(K, config)
        for k in range(5):
            pose = np.eye(4)
            pose[:3, 3] = k * step
            records = detector.add_keyframe(k, img, depth, descriptor=np.ones(8), pose=pose)
        (r,) = records
        return r

    still = last_loop(np.zeros(3))
    assert still.accepted and still.drift < 1e-3
    moving = last_loop(np.array([0.0, 0.0, 4.0]))
    assert not moving.accepted and moving.reason == "inconsistent odometry"
    median = float(np.median(depth[depth > 0]))
    assert moving.drift == pytest.approx(16.0 / (16.0 + median), rel=0.01)
    drifting = last_loop(np.array([0.0, 0.0, 0.05]))  # 0.2 m over 0.2 m of path: within budget
    assert drifting.accepted and 0 < drifting.drift < config.max_drift
    detector = LoopDetector(K, config)
    detector.add_keyframe(0, img, depth, descriptor=np.ones(8), pose=np.eye(4))
    with pytest.raises(BackendError, match="odometry pose for every keyframe"):
        detector.add_keyframe(1, img, depth, descriptor=np.ones(8))
    with pytest.raises(BackendError, match="pose"):
        detector.add_keyframe(2, img, depth, descriptor=np.ones(8), pose=np.ones((4, 4)))


def test_a_query_that_looks_like_two_places_is_ambiguous(frame):
    """Keyframes 0 and 1 are 4 m apart by odometry but look the same; the camera drives out and
    back to 2 m from both. Each loop alone is within the drift budget, but the two put the query
    4 m apart: the place is ambiguous and both are rejected. Two candidates at one place are
    not (``best_only`` then keeps the stronger of the two, as these neighbours are one visit)."""
    img, depth, _ = frame(0)
    config = LoopClosureConfig(exclude_recent=3, num_candidates=2, candidate_separation=1, best_only=False)

    def last_query(z: list[float]):
        detector = LoopDetector(K, config)
        for k, zk in enumerate(z):
            pose = np.eye(4)
            pose[2, 3] = zk
            records = detector.add_keyframe(k, img, depth, descriptor=np.ones(8), pose=pose)
        return records

    records = last_query([0.0, 4.0, 8.0, 8.0, 4.0, 2.0])
    assert [r.i for r in records] == [0, 1]
    assert all(r.drift < config.max_drift for r in records)
    assert [(r.accepted, r.reason) for r in records] == [(False, "ambiguous place")] * 2
    records = last_query([0.0, 0.0, 4.0, 4.0, 2.0, 0.0])
    assert [(r.i, r.accepted) for r in records] == [(0, True), (1, True)]
    config = dataclasses.replace(config, best_only=True)
    records = last_query([0.0, 0.0, 4.0, 4.0, 2.0, 0.0])
    assert sorted(r.reason for r in records) == ["accepted", "weaker than another loop"]


def test_candidates_are_spread_over_the_database(frame):
    img, depth, _ = frame(0)
    small = (
        cv2.resize(img, (160, 120)),
        cv2.resize(depth, (160, 120), interpolation=cv2.INTER_NEAREST),
    )
    config = LoopClosureConfig(exclude_recent=0, num_candidates=3, candidate_separation=3)
    detector = LoopDetector(K / np.array([[4.0], [4.0], [1.0]]), config)
    for k in range(8):
        detector.add_keyframe(10 * k, *small, descriptor=np.ones(3))
    picked = [r.i for r in detector.add_keyframe(80, *small, descriptor=np.ones(3))]
    assert picked == [0, 30, 60]  # equal scores: the first of each group, three apart


def test_thumbnail_descriptor_is_unit_and_brightness_invariant(frame):
    img = frame(0)[0]
    d = thumbnail_descriptor(img)
    assert d.shape == (16 * 12,) and d.dtype == np.float32
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-5)
    brighter = np.clip(img.astype(np.int16) + 20, 0, 255).astype(np.uint8)
    assert float(thumbnail_descriptor(brighter) @ d) > 0.99
    assert float(thumbnail_descriptor(frame(450)[0]) @ d) < 0.9


def test_bad_config_and_inputs_raise_backend_error():
    with pytest.raises(BackendError, match="LoopClosureConfig.ratio"):
        LoopClosureConfig(ratio=1.5)
    with pytest.raises(BackendError, match="LoopClosureConfig.min_depth_consistency"):
        LoopClosureConfig(min_depth_consistency=2.0)
    with pytest.raises(BackendError, match="LoopClosureConfig.max_position_sigma"):
        LoopClosureConfig(max_position_sigma=0.0)
    with pytest.raises(BackendError, match="LoopClosureConfig.max_depth_step"):
        LoopClosureConfig(max_depth_step=-1.0)
    with pytest.raises(BackendError, match="LoopClosureConfig.max_drift"):
        LoopClosureConfig(max_drift=float("nan"))
    with pytest.raises(BackendError, match="LoopClosureConfig.loop_pose: expected 'epipolar' or 'pnp', got 'E'"):
        LoopClosureConfig(loop_pose="E")
    with pytest.raises(BackendError, match="LoopClosureConfig.epipolar_threshold"):
        LoopClosureConfig(epipolar_threshold=0.0)
    with pytest.raises(BackendError, match="LoopClosureConfig.min_parallax_deg"):
        LoopClosureConfig(min_parallax_deg=float("nan"))
    with pytest.raises(BackendError, match="LoopClosureConfig.max_rotation_gap_deg"):
        LoopClosureConfig(max_rotation_gap_deg=-1.0)
    with pytest.raises(BackendError, match="K"):
        LoopDetector(np.eye(2))
    detector = LoopDetector(K)
    with pytest.raises(BackendError, match="uint8"):
        detector.add_keyframe(0, np.zeros((48, 64, 3), np.float32), np.ones((48, 64)))
    with pytest.raises(BackendError, match="depth map"):
        detector.add_keyframe(0, np.zeros((48, 64, 3), np.uint8), np.ones(5))


def test_depth_edge_window_follows_the_upsampling():
    """Features are lifted from the depth map upsampled to the image; a feature within 1.5 depth
    pixels of a depth step gets no depth at any image size (3x3 depth pixels, as at equal sizes)."""
    from backend.loop_verification import Verifier

    depth = np.ones((30, 40), np.float32)
    depth[:, 20:] = 2.0  # a step between depth columns 19 and 20
    verifier = Verifier(K, LoopClosureConfig())
    for factor in (1, 4):
        edge = 20 * factor - 0.5  # the step in image pixels (centres at integers)
        uv = np.array([[edge - 0.5 * factor, 50], [edge + 0.5 * factor, 50],
                       [edge - 3 * factor, 50], [edge + 3 * factor, 50]], np.float32)
        z = verifier._sample_smooth_full(depth, uv, (30 * factor, 40 * factor))
        assert np.isnan(z[:2]).all(), factor
        np.testing.assert_allclose(z[2:], [1.0, 2.0])


def test_features_at_the_input_size_with_a_small_depth(frame):
    """The 640x480 frame with a depth map at the networks' 160x120 (the system's case) matches
    a revisit that its 160x120 copy cannot: many times the matches."""
    from frontend.geometry import scale_intrinsics

    (img_i, depth_i, T_i), (img_j, depth_j, T_j) = frame(330), frame(495)
    small = [cv2.resize(im, (160, 120), interpolation=cv2.INTER_AREA) for im in (img_i, img_j)]
    d_i, d_j = (cv2.resize(d, (160, 120), interpolation=cv2.INTER_NEAREST) for d in (depth_i, depth_j))
    low = verify_pair(small[0], d_i, small[1], scale_intrinsics(K, 0.25, 0.25), depth_j=d_j)
    full = verify_pair(img_i, d_i, img_j, K, depth_j=d_j)
    assert full.matches >= 4 * max(low.matches, 10)
    assert full.accepted, full.reason
    rot, trans = pose_error(full.T_i_j, np.linalg.inv(T_i) @ T_j)
    assert rot < 10.0 and trans < 0.3


# ------------------------------------------------------------------------------ epipolar loop pose
def test_the_epipolar_rotation_does_not_bend_with_a_smoothly_wrong_depth(frame):
    """Learned depth is off by a smooth factor that varies over the image: here the sensor depth of
    frame 0 times a vertical ramp (1 at the top row to 2 at the bottom). PnP on it turns the
    rotation several degrees off; the essential matrix of the same matches does not see the
    depth, so the epipolar pose keeps the rotation it has with the true depth, and only the
    translation's length comes from the depth."""
    img_i, depth_i, _ = frame(0)
    img_j, _, _ = frame(60)  # 0.29 m and ~10 degrees from frame 0
    truth = relative_gt(frame, 0, 60)
    ramp = (1.0 + np.linspace(0.0, 1.0, depth_i.shape[0], dtype=np.float32))[:, None]
    free = dict(VGA, max_rotation_gap_deg=1e9)
    pnp = verify_pair(img_i, depth_i * ramp, img_j, K, LoopClosureConfig(loop_pose="pnp", **free))
    epi = verify_pair(img_i, depth_i * ramp, img_j, K, LoopClosureConfig(loop_pose="epipolar", **free))
    exact = verify_pair(img_i, depth_i, img_j, K, LoopClosureConfig(loop_pose="epipolar", **free))
    assert pose_error(pnp.T_i_j, truth)[0] > 4.0
    assert epi.accepted and pose_error(epi.T_i_j, truth)[0] < 2.5
    assert epi.parallax_deg > 1.0  # the essential matrix's rotation, not the rays' fit
    np.testing.assert_allclose(epi.T_i_j[:3, :3], exact.T_i_j[:3, :3], atol=1e-9)
    # the translation keeps its direction; its length follows the (wrong) depth
    d_epi, d_exact = epi.T_i_j[:3, 3], exact.T_i_j[:3, 3]
    assert np.dot(d_epi, d_exact) / np.linalg.norm(d_epi) / np.linalg.norm(d_exact) > 0.9999
    assert 1.0 < np.linalg.norm(d_epi) / np.linalg.norm(d_exact) < 2.0
    # the two rotations disagree by about PnP's error: the check rejects such a pose
    assert epi.rotation_gap_deg == pytest.approx(pnp.rotation_gap_deg)
    strict = verify_pair(img_i, depth_i * ramp, img_j, K, LoopClosureConfig(max_rotation_gap_deg=3.0, **VGA))
    assert strict.reason == "inconsistent rotation" and not strict.accepted


def test_without_parallax_the_rotation_comes_from_the_rays():
    """A camera turned on the spot: the essential matrix is undetermined, the rays' rotation is
    exact and the translation fitted to the points with it is (near) zero."""
    from backend.loop_epipolar import epipolar_pose, rays, rotation_angle_deg, translation

    rng = np.random.default_rng(3)
    P = rng.uniform([-2.0, -1.5, 2.0], [2.0, 1.5, 6.0], (200, 3))
    R = cv2.Rodrigues(np.array([0.02, 0.15, -0.03]))[0]

    def project(X):
        x = X @ K.T
        return x[:, :2] / x[:, 2:]

    uv_i = project(P) + rng.normal(0, 0.3, (200, 2))
    uv_j = project(P @ R.T) + rng.normal(0, 0.3, (200, 2))
    uv_j[:30] = rng.uniform([0, 0], [640, 480], (30, 2))  # outliers
    epi = epipolar_pose(uv_i, uv_j, K, 1.0, 0.999, 1.0)
    assert epi is not None and epi.direction is None and epi.parallax_deg < 1.0
    assert rotation_angle_deg(epi.R_j_i, R) < 0.1
    assert not epi.inliers[:30].any() and epi.inliers[30:].mean() > 0.9
    t = translation(epi.R_j_i, None, P[epi.inliers], rays(uv_j[epi.inliers], K))
    assert np.linalg.norm(t) < 0.02


def test_ratio_matches_equal_opencv_brute_force(frame):
    """faiss's exhaustive search gives OpenCV knnMatch's ratio-test matches exactly, on real ORB
    features of an overlapping and a distant pair and on descriptors built with ties."""
    from backend.loop_verification import ratio_matches

    orb = cv2.ORB_create(nfeatures=3000)
    desc = {i: orb.detectAndCompute(cv2.cvtColor(frame(i)[0], cv2.COLOR_RGB2GRAY), None)[1] for i in (0, 10, 300)}
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    tied = np.concatenate([base, base, base[:10] ^ 1])  # equal nearest and second distances
    cases = [(desc[10], desc[0]), (desc[300], desc[0]), (base, tied), (tied, base)]
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    for query, train in cases:
        pairs = bf.knnMatch(query, train, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        q, t = ratio_matches(query, train, 0.8)
        assert q.tolist() == [m.queryIdx for m in good]
        assert t.tolist() == [m.trainIdx for m in good]
    assert len(ratio_matches(desc[10], desc[0], 0.8)[0]) > 100  # an overlapping pair matches
    assert len(ratio_matches(desc[10], desc[0][:1], 0.8)[0]) == 0  # no second neighbour, no match


def test_a_loop_must_verify_both_ways(frame):
    """A query whose own depth cannot place the candidate (its depth scrambled) is refused with
    ``mutual``, though the candidate's depth places the query well; without it, accepted."""
    img_i, depth_i, _ = frame(0)
    img_j, depth_j, _ = frame(10)
    scrambled = depth_j * np.random.default_rng(0).uniform(0.3, 3.0, depth_j.shape).astype(np.float32)
    records = {}
    for mutual in (True, False):
        cfg = LoopClosureConfig(exclude_recent=0, mutual=mutual, min_depth_consistency=0.0, **VGA)
        detector = LoopDetector(K, cfg)
        detector.add_keyframe(0, img_i, depth_i)
        (records[mutual],) = detector.add_keyframe(1, img_j, scrambled)
    one_way, both = records[False], records[True]
    assert one_way.accepted and one_way.reverse == ""
    assert not both.accepted and both.reason == "not verified back" and both.reverse not in ("", "accepted")
    assert both.inliers == one_way.inliers  # the forward verification is the same
    # a true pair with both depths verifies both ways
    detector = LoopDetector(K, LoopClosureConfig(exclude_recent=0, **VGA))
    detector.add_keyframe(0, img_i, depth_i)
    (r,) = detector.add_keyframe(1, img_j, depth_j)
    assert r.accepted and r.reverse == "accepted"


@pytest.mark.parametrize("setting", [{}, {"max_rotation_gap_deg": 1.0}])
def test_skipping_the_essential_matrix_changes_no_verdict(frame, monkeypatch, setting):
    """The verifier skips the essential matrix where it cannot change the verdict or the pose
    (PnP's pose failed an earlier check; the way back, whose rotation is not vetted): the
    detector's loops, reasons and poses are those of always computing it, on real frames with
    every kind of verdict (the default checks; a tight rotation check, so that it refuses some)."""
    from backend.loop_verification import Verifier

    def run():
        detector = LoopDetector(K, LoopClosureConfig(exclude_recent=10, num_candidates=8, **VGA, **setting))
        out = []
        for j in range(0, 500, 20):
            img, depth, _ = frame(j)
            out += [(r.i, r.j, r.reason, r.reverse, None if r.T_i_j is None else r.T_i_j.round(12).tobytes())
                    for r in detector.add_keyframe(j, img, depth)]
        return out

    calls = {"n": 0}
    needs = Verifier._needs_epipolar

    def counted(self, record):
        calls["n"] += 1
        return needs(self, record)

    monkeypatch.setattr(Verifier, "_needs_epipolar", counted)
    skipping = run()
    skipped = calls["n"]
    monkeypatch.setattr(Verifier, "_needs_epipolar", lambda self, record: True)
    assert run() == skipping
    reasons = {r[2] for r in skipping}
    assert "few inliers" in reasons and skipped > 0
    assert ("inconsistent rotation" if setting else "accepted") in reasons


def test_a_keyframe_keeps_only_its_strongest_loop_of_a_visit(frame):
    """``best_only``: where candidates of one keyframe fewer than ``2 * candidate_separation``
    keyframes apart verify (one visit of the place), only the one with the most PnP inliers is
    accepted, the others refused as weaker; loops to candidates farther apart are all kept, and
    without it all are. The rest of each verification is the same."""

    def run(best_only):
        detector = LoopDetector(K, LoopClosureConfig(exclude_recent=10, num_candidates=8, candidate_separation=1,
                                                     best_only=best_only, **VGA))
        return [detector.add_keyframe(j, img, depth) for j in range(0, 500, 10) for img, depth, _ in [frame(j)]]

    plain, best = run(False), run(True)
    refused = 0
    for a, b in zip(plain, best):
        assert [(r.i, r.inliers, r.reason) for r in a if r.reason != "accepted"] == \
            [(r.i, r.inliers, r.reason) for r in b if r.reason not in ("accepted", "weaker than another loop")]
        expected = []  # strongest first, none within 2 keyframes (ids are frames, 10 apart) of a stronger one
        for r in sorted((r for r in a if r.accepted), key=lambda r: -r.inliers):
            if all(abs(r.i - k.i) >= 2 * 10 for k in expected):
                expected.append(r)
        assert sorted(r.i for r in b if r.accepted) == sorted(r.i for r in expected)
        refused += sum(r.reason == "weaker than another loop" for r in b)
    assert refused >= 1
