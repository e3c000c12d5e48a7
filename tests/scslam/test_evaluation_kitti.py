"""KITTI odometry metric and trajectory alignment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scslam.errors import EvaluationError
from scslam.evaluation import (
    KITTI_LENGTHS,
    align_trajectory,
    fit_alignment,
    kitti_odometry_error,
    trajectory_distances,
    umeyama,
)
from scslam.trajectory import read_kitti_poses


@pytest.fixture(scope="module")
def kitti_gt(shared_data):
    """``kitti_gt(seq)``: the KITTI ground-truth poses of sequence ``seq`` from the shared data."""

    def read(seq: str) -> np.ndarray:
        return read_kitti_poses(shared_data / "kitti_gt_poses" / f"{seq}.txt")

    return read


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of axis-angle vectors (N, 3)."""
    th = np.linalg.norm(w, axis=1)[:, None, None]
    k = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def drifted(gt: np.ndarray, seed: int, rot_sigma=2e-3, trans_sigma=0.02, scale=1.0) -> np.ndarray:
    """Chain gt's relative motions with seeded noise: a trajectory that drifts away."""
    rng = np.random.default_rng(seed)
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    noise = np.tile(np.eye(4), (len(rel), 1, 1))
    noise[:, :3, :3] = rodrigues(rng.normal(0, rot_sigma, (len(rel), 3)))
    noise[:, :3, 3] = rng.normal(0, trans_sigma, (len(rel), 3))
    rel = rel @ noise
    rel[:, :3, 3] *= scale
    out = [gt[0].copy()]
    for r in rel:
        out.append(out[-1] @ r)
    return np.stack(out)


def sim3(scale: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = np.eye(4)
    m[:3, :3] = scale * rodrigues(rng.normal(0, 1.0, (1, 3)))[0]
    m[:3, 3] = rng.normal(0, 50.0, 3)
    return m


def apply_sim3(m: np.ndarray, poses: np.ndarray) -> np.ndarray:
    s = np.cbrt(np.linalg.det(m[:3, :3]))
    out = poses.copy()
    out[:, :3, :3] = (m[:3, :3] / s) @ poses[:, :3, :3]
    out[:, :3, 3] = poses[:, :3, 3] @ m[:3, :3].T + m[:3, 3]
    return out


def reference_kitti(gt, est, lengths=KITTI_LENGTHS, step=10):
    """The devkit's loops written out in plain Python (float32 path length, one segment at a time).

    Relative poses use general linear solves, as the devkit uses general inverses: KITTI's
    ground-truth rotations are printed to a few digits and are not exactly orthonormal, so the
    transpose-as-inverse shortcut would move small rotation errors visibly.
    """
    f32 = np.float32
    n = len(gt)
    dist = [f32(0.0)]
    for i in range(1, n):
        dx = f32(gt[i - 1][0, 3] - gt[i][0, 3])
        dy = f32(gt[i - 1][1, 3] - gt[i][1, 3])
        dz = f32(gt[i - 1][2, 3] - gt[i][2, 3])
        dist.append(f32(dist[i - 1] + np.sqrt(f32(dx * dx + dy * dy + dz * dz))))

    segments = {}  # (first, length) -> (last, t_err, r_err)
    for length in lengths:
        last = 0
        for first in range(0, n, step):
            last = max(last, first)  # segment ends never move back as the start advances
            while last < n and not dist[last] > f32(dist[first] + f32(length)):
                last += 1
            if last == n:
                break
            delta_gt = np.linalg.solve(gt[first], gt[last])
            delta_est = np.linalg.solve(est[first], est[last])
            err = np.linalg.solve(delta_est, delta_gt)
            R_err, t_err = err[:3, :3], err[:3, 3]
            c = 0.5 * (R_err[0, 0] + R_err[1, 1] + R_err[2, 2] - 1.0)
            r = math.acos(max(min(c, 1.0), -1.0))
            t = math.sqrt(sum(float(v) ** 2 for v in t_err))
            segments[(first, length)] = (last, t / length, r / length)
    t_all = [v[1] for v in segments.values()]
    r_all = [v[2] for v in segments.values()]
    per_length = {}
    for length in lengths:
        vals = [v for k, v in segments.items() if k[1] == length]
        per_length[length] = (
            100.0 * sum(v[1] for v in vals) / len(vals) if vals else math.nan,
            180.0 / math.pi * 100.0 * sum(v[2] for v in vals) / len(vals) if vals else math.nan,
            len(vals),
        )
    return {
        "t_err": 100.0 * sum(t_all) / len(t_all),
        "r_err": 180.0 / math.pi * 100.0 * sum(r_all) / len(r_all),
        "segments": segments,
        "per_length": per_length,
    }


@pytest.mark.parametrize("seq,seed", [("00", 0), ("09", 1)])
def test_kitti_metric_matches_independent_loops(kitti_gt, seq, seed):
    gt = kitti_gt(seq)
    est = drifted(gt, seed)
    res = kitti_odometry_error(gt, est)
    ref = reference_kitti(gt, est)
    assert res.num_segments == len(ref["segments"]) > 500
    assert res.t_err == pytest.approx(ref["t_err"], rel=1e-6)
    assert res.r_err == pytest.approx(ref["r_err"], rel=1e-6)
    assert res.t_err > 0.3 and res.r_err > 0.1  # the drift is visible
    got = {
        (int(f), float(L)): (int(e), t, r)
        for f, e, L, t, r in zip(
            res.segments.first_frame, res.segments.last_frame, res.segments.length,
            res.segments.t_err, res.segments.r_err,
        )
    }
    assert got.keys() == ref["segments"].keys()
    assert all(got[k][0] == ref["segments"][k][0] for k in got)
    for pl in res.per_length:
        t, r, k = ref["per_length"][pl.length]
        assert pl.num_segments == k
        assert pl.t_err == pytest.approx(t, rel=1e-6)
        assert pl.r_err == pytest.approx(r, rel=1e-6)


def test_segments_follow_devkit_order_and_rule(kitti_gt):
    gt = kitti_gt("09")
    res = kitti_odometry_error(gt, gt)
    s = res.segments
    dist = trajectory_distances(gt)
    # Start every 10 frames; ordered by start then length.
    assert np.all(s.first_frame % 10 == 0)
    keys = list(zip(s.first_frame.tolist(), s.length.tolist()))
    assert keys == sorted(keys)
    # The end is the first frame beyond start distance + length.
    target = dist[s.first_frame] + s.length.astype(np.float32)
    assert np.all(dist[s.last_frame] > target)
    assert np.all(dist[s.last_frame - 1] <= target)
    # 09 is 1705 m long: the devkit counts 958 segments on it.
    assert res.num_segments == 958
    assert [p.num_segments for p in res.per_length] == [147, 140, 134, 127, 119, 108, 97, 86]


def test_path_length_accumulates_in_float32(kitti_gt):
    gt = kitti_gt("09")
    dist = trajectory_distances(gt)
    assert dist.dtype == np.float32 and dist[0] == 0.0
    assert dist[-1] == pytest.approx(1705.05, abs=0.05)


def test_identical_trajectories_give_zero(kitti_gt):
    gt = kitti_gt("09")
    res = kitti_odometry_error(gt, gt.copy())
    assert res.num_segments == 958
    assert res.t_err < 1e-9
    assert res.r_err < 1e-4  # acos near 1 leaves ~1e-8 rad of rounding noise per segment
    assert all(p.t_err < 1e-9 for p in res.per_length)


def test_known_rotation_and_scale_error():
    # A straight 1 km drive at 1 m per frame: a segment of L metres ends at the first frame *beyond*
    # L, i.e. L + 1 frames on, so an estimate 2 % too long is off by 0.02 (L + 1) m.
    n = 1001
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n, dtype=np.float64)
    est = gt.copy()
    est[:, 2, 3] *= 1.02
    res = kitti_odometry_error(gt, est)
    counts = np.array([p.num_segments for p in res.per_length])
    assert counts.tolist() == [90, 80, 70, 60, 50, 40, 30, 20]
    lengths = np.array(KITTI_LENGTHS)
    for p in res.per_length:
        assert p.t_err == pytest.approx(2.0 * (p.length + 1) / p.length, rel=1e-9)
    assert res.t_err == pytest.approx(np.sum(counts * 2.0 * (lengths + 1) / lengths) / counts.sum(), rel=1e-9)
    assert res.r_err == pytest.approx(0.0, abs=1e-6)
    # A yaw error growing by 0.01 deg per frame: 0.01 (L + 1) deg over L metres.
    yaw = np.deg2rad(0.01) * np.arange(n)
    est = gt.copy()
    est[:, 0, 0] = est[:, 2, 2] = np.cos(yaw)
    est[:, 0, 2], est[:, 2, 0] = np.sin(yaw), -np.sin(yaw)
    res = kitti_odometry_error(gt, est)
    for p in res.per_length:
        assert p.r_err == pytest.approx((p.length + 1) / p.length, rel=1e-6)
        assert p.t_err > 0  # the heading error swings the end point sideways


def test_short_trajectory_has_no_segment(kitti_gt):
    gt = kitti_gt("09")[:50]
    res = kitti_odometry_error(gt, gt)
    assert res.num_segments == 0 and math.isnan(res.t_err) and math.isnan(res.r_err)
    assert res.to_dict()["t_err_percent"] is None
    # Shorter segment lengths make short sequences measurable.
    res = kitti_odometry_error(gt, drifted(gt, 3), lengths=(10.0, 20.0), step=5)
    assert res.num_segments > 0 and res.t_err > 0


def test_metric_input_errors(kitti_gt):
    gt = kitti_gt("09")[:100]
    with pytest.raises(EvaluationError, match="100 poses but the estimate has 99"):
        kitti_odometry_error(gt, gt[:99])
    with pytest.raises(EvaluationError, match="shape"):
        kitti_odometry_error(gt[:, :3], gt[:, :3])
    with pytest.raises(EvaluationError, match="segment lengths"):
        kitti_odometry_error(gt, gt, lengths=(0.0,))
    with pytest.raises(EvaluationError, match="segment step"):
        kitti_odometry_error(gt, gt, step=0)


# --- alignment ---------------------------------------------------------------------------------


def test_7dof_removes_a_similarity_exactly(kitti_gt):
    gt = kitti_gt("09")
    est = apply_sim3(sim3(0.37, seed=4), gt)
    aligned, al = align_trajectory(gt, est, "7dof")
    assert al.mode == "7dof"
    assert al.scale == pytest.approx(1 / 0.37, rel=1e-9)
    np.testing.assert_allclose(aligned, gt, atol=1e-7)
    res = kitti_odometry_error(gt, aligned)
    assert res.t_err < 1e-6 and res.r_err < 1e-3


def test_6dof_removes_a_rigid_transform_but_not_scale(kitti_gt):
    gt = kitti_gt("09")
    est = apply_sim3(sim3(1.0, seed=5), gt)
    aligned, al = align_trajectory(gt, est, "6dof")
    assert al.scale == 1.0
    np.testing.assert_allclose(aligned, gt, atol=1e-7)
    aligned, _ = align_trajectory(gt, apply_sim3(sim3(0.5, seed=5), gt), "6dof")
    assert np.max(np.abs(aligned[:, :3, 3] - gt[:, :3, 3])) > 10.0


def test_scale_mode_is_least_squares_about_the_origin(kitti_gt):
    gt = kitti_gt("09")
    est = gt.copy()
    est[:, :3, 3] *= 0.37
    aligned, al = align_trajectory(gt, est, "scale")
    assert al.scale == pytest.approx(1 / 0.37, rel=1e-12)
    np.testing.assert_allclose(al.rotation, np.eye(3))
    np.testing.assert_allclose(aligned, gt, atol=1e-9)
    # On a noisy estimate it is the closed-form least-squares scale.
    noisy = drifted(gt, 6, scale=0.4)
    al = fit_alignment(gt, noisy, "scale")
    p, q = gt[:, :3, 3].ravel(), noisy[:, :3, 3].ravel()
    assert al.scale == pytest.approx(p @ q / (q @ q), rel=1e-12)
    # ... which minimises the summed squared position error about the origin.
    cost = lambda s: np.sum((p - s * q) ** 2)  # noqa: E731
    assert cost(al.scale) < min(cost(al.scale * 1.001), cost(al.scale * 0.999))


def test_none_mode_is_identity(kitti_gt):
    gt = kitti_gt("09")[:200]
    est = drifted(gt, 7)
    aligned, al = align_trajectory(gt, est, "none")
    np.testing.assert_array_equal(aligned, est)
    np.testing.assert_array_equal(al.matrix, np.eye(4))
    assert al.to_dict()["mode"] == "none"


def test_umeyama_agrees_with_evo(kitti_gt):
    from evo.core.geometry import umeyama_alignment

    gt = kitti_gt("09")
    est = apply_sim3(sim3(2.5, seed=8), drifted(gt, 8))
    for with_scale in (False, True):
        R, t, s = umeyama(est[:, :3, 3], gt[:, :3, 3], with_scale)
        R_e, t_e, s_e = umeyama_alignment(est[:, :3, 3].T, gt[:, :3, 3].T, with_scale)
        np.testing.assert_allclose(R, R_e, atol=1e-10)
        np.testing.assert_allclose(t, t_e, atol=1e-7)
        assert s == pytest.approx(s_e, rel=1e-10)


def test_alignment_keeps_rotations_proper_and_handles_collinear_paths():
    n = 50
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 2, 3] = np.arange(n) * 1.5  # straight line
    est = gt.copy()
    est[:, 2, 3] *= 0.2
    aligned, al = align_trajectory(gt, est, "7dof")
    np.testing.assert_allclose(aligned[:, :3, 3], gt[:, :3, 3], atol=1e-9)
    assert al.scale == pytest.approx(5.0, rel=1e-9)
    assert np.linalg.det(al.rotation) == pytest.approx(1.0)


def test_alignment_errors(kitti_gt):
    gt = kitti_gt("09")[:20]
    with pytest.raises(EvaluationError, match="alignment mode 'sim3'"):
        align_trajectory(gt, gt, "sim3")
    static = np.tile(np.eye(4), (20, 1, 1))
    with pytest.raises(EvaluationError, match="do not move"):
        align_trajectory(gt, static, "7dof")
    jitter = static.copy()  # a still camera's chain composed in floating point: rounding noise only
    jitter[:, :3, 3] = np.random.default_rng(0).normal(scale=1e-17, size=(20, 3))
    with pytest.raises(EvaluationError, match="do not move"):
        align_trajectory(gt, jitter, "7dof")
    slow = static.copy()  # a real, if tiny, motion still aligns
    slow[:, 2, 3] = 1e-6 * np.arange(20)
    assert align_trajectory(gt, slow, "7dof") is not None
    with pytest.raises(EvaluationError, match="origin"):
        align_trajectory(gt, static, "scale")
