"""Pose graph: recovery of perturbed loops, real KITTI trajectories with drift and false loops,
sphere2500 against its ground truth, iSAM2 against batch, and the Sim(3) graph on scale drift."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from backend.errors import BackendError
from backend.pose_graph import PoseGraph, PoseGraphConfig, read_g2o
from backend.pose_graph_values import from_sim3, to_sim3


# ------------------------------------------------------------------------------------- helpers
def umeyama(P: np.ndarray, Q: np.ndarray, with_scale: bool = False):
    """(s, R, t) minimising ||s R P + t - Q|| over (N, 3) point sets."""
    mp, mq = P.mean(0), Q.mean(0)
    X, Y = P - mp, Q - mq
    U, S, Vt = np.linalg.svd(Y.T @ X / len(P))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / X.var(0).sum()) if with_scale else 1.0
    return s, R, mq - s * R @ mp


def ate(est: dict[int, np.ndarray] | list, gt: np.ndarray, with_scale: bool = False) -> float:
    """RMS position error after a rigid (or similarity) Umeyama alignment."""
    if isinstance(est, dict):
        est = [est[k] for k in range(len(gt))]
    P = np.array([T[:3, 3] for T in est])
    Q = gt[:, :3, 3]
    s, R, t = umeyama(P, Q, with_scale)
    return float(np.sqrt((((s * P @ R.T + t) - Q) ** 2).sum(1).mean()))


def expmap(xi: np.ndarray) -> np.ndarray:
    """(6,) tangent (rx, ry, rz, tx, ty, tz) -> (4, 4)."""
    return gtsam.Pose3.Expmap(np.asarray(xi, dtype=np.float64)).matrix()


def rot_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))


def circle(n: int, radius: float) -> np.ndarray:
    """(n, 4, 4) poses on a horizontal circle, each camera looking along the tangent."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        a = 2 * np.pi * k / n
        poses[k, :3, :3] = gtsam.Rot3.Yaw(a + np.pi / 2).matrix()
        poses[k, :3, 3] = (radius * np.cos(a), radius * np.sin(a), 0.0)
    return poses


def load_kitti(data: Path, seq: str, step: int) -> np.ndarray:
    rows = np.loadtxt(data / "kitti_gt_poses" / f"{seq}.txt").reshape(-1, 3, 4)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3] = rows
    return poses[::step]


class KittiProblem:
    """KITTI ground truth turned into drifting odometry plus loop edges from true revisits."""

    ODO_SIGMAS = (0.004, 0.004, 0.004, 0.03, 0.03, 0.03)
    LOOP_SIGMAS = (0.01, 0.01, 0.01, 0.1, 0.1, 0.1)

    def __init__(self, gt: np.ndarray, step: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.gt = gt
        n = len(gt)
        self.odometry = []
        for k in range(n - 1):
            # white noise plus a yaw bias: the drift of a visual odometry
            noise = np.r_[rng.normal(0, 0.002, 3) + (0, 0.003, 0), rng.normal(0, 0.02, 3)]
            self.odometry.append(np.linalg.inv(gt[k]) @ gt[k + 1] @ expmap(noise))
        self.drifted = [np.eye(4)]
        for T in self.odometry:
            self.drifted.append(self.drifted[-1] @ T)
        pos = gt[:, :3, 3]
        dist = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        gap = np.arange(n)[None] - np.arange(n)[:, None]
        pairs = np.argwhere((dist < 5.0) & (gap >= 300 // step))
        self.loops = []
        last = -10
        for i, j in pairs[np.argsort(pairs[:, 1], kind="stable")]:
            if j - last >= 2:  # at most one loop edge every other keyframe
                noise = np.r_[rng.normal(0, 0.005, 3), rng.normal(0, 0.05, 3)]
                self.loops.append((int(i), int(j), np.linalg.inv(gt[i]) @ gt[j] @ expmap(noise)))
                last = j
        # 20% of the loop edges replaced by false ones: far-apart pairs with a plausible transform
        self.false_index = set(
            rng.choice(len(self.loops), len(self.loops) // 5, replace=False).tolist()
        )
        self.with_false = list(self.loops)
        for m in sorted(self.false_index):
            while True:
                i, j = sorted(rng.choice(n, 2, replace=False).tolist())
                if dist[i, j] > 50 and j - i > 10:
                    break
            self.with_false[m] = (i, j, self.loops[int(rng.integers(len(self.loops)))][2])

    def graph(self, loops, **config) -> PoseGraph:
        cfg = PoseGraphConfig(
            odometry_sigmas=self.ODO_SIGMAS, loop_sigmas=self.LOOP_SIGMAS, **config
        )
        g = PoseGraph(cfg)
        for k, T in enumerate(self.drifted):
            g.add_keyframe(k, T)
        for k, T in enumerate(self.odometry):
            g.add_odometry(k, k + 1, T)
        for i, j, T in loops:
            g.add_loop(i, j, T)
        return g


@pytest.fixture(scope="module")
def kitti05(shared_data) -> KittiProblem:
    return KittiProblem(load_kitti(shared_data, "05", step=5), step=5)


# --------------------------------------------------------------------------------- unit checks
def test_sim3_conversion_matches_gtsam_action():
    rng = np.random.default_rng(1)
    T = expmap(rng.normal(0, 0.5, 6))
    s = 1.7
    S = to_sim3(T, s)
    p = rng.normal(size=3)
    np.testing.assert_allclose(S.transformFrom(p), s * T[:3, :3] @ p + T[:3, 3], atol=1e-12)
    T2, s2 = from_sim3(S)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    assert s2 == pytest.approx(s)


@pytest.mark.parametrize("optimizer", ["lm", "gnc"])
@pytest.mark.parametrize("similarity", [False, True])
def test_perturbed_loop_recovers_ground_truth(similarity, optimizer):
    """gtsam's Pose3 SLAM test: exact measurements around a loop, perturbed start, optimise."""
    rng = np.random.default_rng(0)
    gt = circle(8, 5.0)
    g = PoseGraph(PoseGraphConfig(similarity=similarity, optimizer=optimizer))
    for k in range(8):
        start = gt[k] if k == 0 else gt[k] @ expmap(rng.normal(0, 0.1, 6))
        g.add_keyframe(k, start)
    for k in range(8):
        i, j = k, (k + 1) % 8
        if j == 0:
            g.add_loop(i, j, np.linalg.inv(gt[i]) @ gt[j])
        else:
            g.add_odometry(i, j, np.linalg.inv(gt[i]) @ gt[j])
    est = g.optimize()
    assert g.summary.final_error < 1e-8 < g.summary.initial_error
    for k in range(8):
        np.testing.assert_allclose(est[k], gt[k], atol=1e-5)
    np.testing.assert_allclose(list(g.scales().values()), 1.0, atol=1e-6)


def test_missing_initial_poses_are_chained_through_odometry():
    gt = circle(6, 3.0)
    g = PoseGraph()
    g.add_keyframe(0, gt[0])
    for k in range(1, 6):
        g.add_keyframe(k)
        g.add_odometry(k - 1, k, np.linalg.inv(gt[k - 1]) @ gt[k])
    est = g.optimize()
    for k in range(6):
        np.testing.assert_allclose(est[k], gt[k], atol=1e-6)


def test_bad_input_raises_backend_error():
    g = PoseGraph()
    g.add_keyframe(0)
    with pytest.raises(BackendError, match="already exists"):
        g.add_keyframe(0)
    with pytest.raises(BackendError, match="keyframe 1 has not been added"):
        g.add_odometry(0, 1, np.eye(4))
    g.add_keyframe(1)
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(BackendError, match="not a rotation"):
        g.add_loop(0, 1, bad)
    with pytest.raises(BackendError, match=r"\(4, 4\)"):
        g.add_odometry(0, 1, np.eye(3))
    with pytest.raises(BackendError, match="PoseGraphConfig.robust_loss"):
        PoseGraphConfig(robust_loss="tukey")
    with pytest.raises(BackendError, match="PoseGraphConfig.loop_sigmas"):
        PoseGraphConfig(loop_sigmas=(0.1, 0.1, 0.1))
    with pytest.raises(BackendError, match="no keyframes"):
        PoseGraph().optimize()
    orphan = PoseGraph()
    orphan.add_keyframe(0)
    orphan.add_keyframe(1)
    with pytest.raises(BackendError, match="no initial pose"):
        orphan.optimize()


def test_cauchy_loop_edge_resists_one_gross_false_loop():
    rng = np.random.default_rng(3)
    gt = circle(12, 5.0)
    results = {}
    for loss in ("none", "cauchy"):
        g = PoseGraph(PoseGraphConfig(optimizer="lm", robust_loss=loss, robust_threshold=3.0))
        for k in range(12):
            g.add_keyframe(k, gt[k] @ expmap(rng.normal(0, 0.01, 6)))
        for k in range(11):
            g.add_odometry(k, k + 1, np.linalg.inv(gt[k]) @ gt[k + 1])
        g.add_loop(11, 0, np.linalg.inv(gt[11]) @ gt[0])
        g.add_loop(2, 8, np.eye(4))  # false: keyframes 2 and 8 are 10 m apart
        results[loss] = g.optimize()
    err = {
        k: max(np.linalg.norm(v[i][:3, 3] - gt[i][:3, 3]) for i in range(12))
        for k, v in results.items()
    }
    assert err["none"] > 1.0
    assert err["cauchy"] < 0.1 * err["none"]


# --------------------------------------------------------------------------------- real data
def test_kitti_loops_halve_the_drift(kitti05):
    p = kitti05
    assert len(p.loops) >= 20
    drifted = ate(p.drifted, p.gt)
    assert drifted > 20.0  # the seeded drift is large (metres over the 2.2 km sequence)
    est = p.graph(p.loops, optimizer="lm", robust_loss="none").optimize()
    assert ate(est, p.gt) <= 0.5 * drifted
    assert ate(est, p.gt) < 5.0


@pytest.mark.slow
def test_kitti_false_loops_are_rejected_by_gnc(kitti05):
    p = kitti05
    clean = ate(p.graph(p.loops, optimizer="gnc").optimize(), p.gt)
    g = p.graph(p.with_false, optimizer="gnc")
    robust = ate(g.optimize(), p.gt)
    assert abs(robust - clean) <= 0.1 * clean
    weights = [w for _, w in g.summary.loop_weights]
    assert all(weights[m] < 0.5 for m in p.false_index)
    true_weights = [w for m, w in enumerate(weights) if m not in p.false_index]
    assert np.mean(np.array(true_weights) > 0.5) >= 0.9
    # Without a robust treatment the same false loops wreck the trajectory.
    naive = ate(p.graph(p.with_false, optimizer="lm", robust_loss="none").optimize(), p.gt)
    assert naive > 3.0 * clean


def test_isam2_incremental_matches_batch(shared_data):
    p = KittiProblem(load_kitti(shared_data, "05", step=10), step=10, seed=1)
    config = dict(optimizer="lm", robust_loss="huber", robust_threshold=3.0)
    batch = p.graph(p.loops, **config).optimize()
    cfg = PoseGraphConfig(odometry_sigmas=p.ODO_SIGMAS, loop_sigmas=p.LOOP_SIGMAS, **config)
    g = PoseGraph(cfg)
    loops_by_query: dict[int, list] = {}
    for i, j, T in p.loops:
        loops_by_query.setdefault(j, []).append((i, T))
    for k in range(len(p.gt)):
        g.add_keyframe(k, p.drifted[0] if k == 0 else None)
        if k:
            g.add_odometry(k - 1, k, p.odometry[k - 1])
        for i, T in loops_by_query.get(k, []):
            g.add_loop(i, k, T)
        incremental = g.update()
        assert set(incremental) == set(range(k + 1))
    assert g.summary.method == "isam2"
    diff = max(np.linalg.norm(incremental[k][:3, 3] - batch[k][:3, 3]) for k in batch)
    rot = max(rot_deg(np.linalg.inv(incremental[k]) @ batch[k]) for k in batch)
    assert diff < 0.05  # metres, over a 2.2 km trajectory
    assert rot < 0.05  # degrees
    assert ate(incremental, p.gt) <= 0.5 * ate(p.drifted, p.gt)


@pytest.mark.slow
def test_sphere2500_optimises_to_ground_truth(shared_data):
    folder = shared_data / "pose_graphs"
    _, edges = read_g2o(folder / "sphere2500_groundtruth.txt")
    gt = {0: np.eye(4)}
    for i, j, T, _ in edges:
        if j == i + 1:
            gt[j] = gt[i] @ T
    gt_poses = np.array([gt[k] for k in range(len(gt))])
    loose = PoseGraphConfig(relative_error_tol=1e-4, absolute_error_tol=1e-4)  # half the time
    g = PoseGraph.from_g2o(folder / "sphere2500.txt", loose)
    assert len(g.keyframes) == 2500 and g.num_odometry == 4949
    # the file has no vertices: the start is the odometry chain
    start = ate(g._starting_poses(g.keyframes)[0], gt_poses)
    est = g.optimize()
    final = ate(est, gt_poses)
    assert g.summary.final_error < 1e-3 * g.summary.initial_error
    assert final < 0.1 * start
    assert final < 1.0  # metres, on a sphere of radius 50 m


def test_pose3example_loads_vertices_and_edges(shared_data):
    path = shared_data / "pose_graphs" / "pose3example.txt"
    poses, edges = read_g2o(path)
    assert sorted(poses) == [0, 1, 2, 3, 4] and len(edges) == 6
    g = PoseGraph.from_g2o(path, robust_loops=True)
    assert g.num_loops == 2 and g.num_odometry == 4
    g.optimize()
    assert g.summary.final_error < g.summary.initial_error


def test_g2o_errors(tmp_path):
    with pytest.raises(BackendError, match="not found"):
        read_g2o(tmp_path / "missing.g2o")
    empty = tmp_path / "empty.g2o"
    empty.write_text("# nothing\n")
    with pytest.raises(BackendError, match="no 3-D vertices or edges"):
        read_g2o(empty)


# ------------------------------------------------------------------------------------- Sim(3)
def test_sim3_graph_absorbs_scale_drift():
    """Odometry whose unit shrinks 1.5% per keyframe around a loop closed with a measured scale."""
    n = 40
    gt = circle(n, 10.0)
    units = np.exp(-0.015 * np.arange(n))  # world metres per local unit is 1 / units[k]
    rng = np.random.default_rng(5)
    results = {}
    for similarity in (False, True):
        # odometry scale loosely held (drift), loop scale tightly measured
        config = PoseGraphConfig(
            similarity=similarity,
            robust_loss="none",
            odometry_scale_sigma=0.05,
            loop_scale_sigma=0.01,
        )
        g = PoseGraph(config)
        g.add_keyframe(0, gt[0])
        for k in range(1, n):
            g.add_keyframe(k)
            T = np.linalg.inv(gt[k - 1]) @ gt[k] @ expmap(np.r_[rng.normal(0, 1e-3, 3), 0, 0, 0])
            T[:3, 3] *= units[k - 1]  # translation measured in keyframe k-1's unit
            g.add_odometry(k - 1, k, T)
        T_0_last = np.linalg.inv(gt[0]) @ gt[n - 1]
        g.add_loop(0, n - 1, T_0_last, scale=units[0] / units[n - 1])
        results[similarity] = (g.optimize(), g.scales())
    se3_ate = ate(results[False][0], gt, with_scale=True)
    sim3_ate = ate(results[True][0], gt, with_scale=True)
    assert sim3_ate < 0.25 * se3_ate
    scales = results[True][1]
    # the last keyframe's local unit is recovered: world metres per unit = 1 / units[-1]
    assert scales[n - 1] == pytest.approx(1.0 / units[n - 1], rel=0.05)
    assert scales[0] == pytest.approx(1.0, abs=1e-6)


def test_update_after_optimize_continues_from_the_batch_estimate():
    gt = circle(10, 4.0)
    g = PoseGraph(PoseGraphConfig(similarity=True))
    g.add_keyframe(0, gt[0])
    for k in range(1, 9):
        g.add_keyframe(k)
        g.add_odometry(k - 1, k, np.linalg.inv(gt[k - 1]) @ gt[k])
    g.optimize()
    g.add_keyframe(9)
    g.add_odometry(8, 9, np.linalg.inv(gt[8]) @ gt[9])
    g.add_loop(9, 0, np.linalg.inv(gt[9]) @ gt[0])
    est = g.update()
    assert g.summary.method == "isam2" and g.summary.iterations == g.config.isam2_loop_iterations
    for k in range(10):
        np.testing.assert_allclose(est[k], gt[k], atol=1e-6)


def test_gnc_after_online_updates_starts_from_odometry():
    """Look-alike places: ten false loops (a place half a lap away claims the query) stream in
    before the ten true ones of the second lap. iSAM2 with Huber loops is bent by them as they
    arrive; the final GNC solve starts from odometry, so it rejects them all and ends where a
    batch GNC solve of the same graph ends."""
    rng = np.random.default_rng(0)
    gt = np.concatenate([circle(100, 40.0), circle(100, 40.0)[:20]])
    odometry = [
        np.linalg.inv(gt[k]) @ gt[k + 1] @ expmap(np.r_[rng.normal(0, 0.002, 3) + (0, 0, 0.002),
                                                        rng.normal(0, 0.02, 3)])
        for k in range(len(gt) - 1)
    ]
    drifted = [gt[0]]
    for T in odometry:
        drifted.append(drifted[-1] @ T)
    true = [(k, 100 + k, np.linalg.inv(gt[k]) @ gt[100 + k]) for k in range(0, 20, 2)]
    false = [(j - 60, j, np.eye(4)) for j in range(62, 72)]
    config = PoseGraphConfig(
        odometry_sigmas=(0.01,) * 3 + (0.05,) * 3, loop_sigmas=(0.02,) * 3 + (0.1,) * 3,
        optimizer="gnc", robust_loss="huber",
    )

    def build(online: bool) -> PoseGraph:
        g = PoseGraph(config)
        by_query: dict[int, list] = {}
        for i, j, T in true + false:
            by_query.setdefault(j, []).append((i, T))
        for k in range(len(gt)):
            g.add_keyframe(k, drifted[k])
            if k:
                g.add_odometry(k - 1, k, odometry[k - 1])
            for i, T in by_query.get(k, []):
                g.add_loop(i, k, T)
            if online:
                g.update()
        return g

    streamed = build(online=True)
    final = streamed.optimize()
    batch = build(online=False).optimize()
    assert ate(final, gt) < 0.5 < ate(drifted, gt)
    assert max(np.linalg.norm(final[k][:3, 3] - batch[k][:3, 3]) for k in batch) < 1e-3
    weights = dict(streamed.summary.loop_weights)
    assert all(weights[(i, j)] < 0.5 for i, j, _ in false)
