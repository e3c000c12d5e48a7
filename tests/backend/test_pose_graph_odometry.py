"""Odometry edges weighed by the tracker's quality: a graph with one bad refined edge and
PoseNet's good motion beside it follows PoseNet's; where the two agree, nothing moves."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from backend.pose_graph import PoseGraph, PoseGraphConfig
from backend.pose_graph_odometry import motion_disagreement, odometry_measurements


def step(x: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = gtsam.Rot3.Yaw(yaw).matrix()
    T[0, 3] = x
    return T


def test_disagreement_is_zero_for_equal_motions_and_counts_sigmas():
    cfg = PoseGraphConfig()
    assert motion_disagreement(step(1.0), step(1.0), cfg.odometry_sigmas) == pytest.approx(0.0, abs=1e-12)
    # 0.1 of translation along x is 2 sigmas (0.05) in one of six entries: RMS 2 / sqrt(6)
    d = motion_disagreement(step(1.1), step(1.0), cfg.odometry_sigmas)
    assert d == pytest.approx(2.0 / np.sqrt(6.0), rel=1e-6)


def test_measurements_without_refinement_are_one_edge():
    cfg = PoseGraphConfig()
    assert len(odometry_measurements(step(1.0), None, True, cfg)) == 1
    assert len(odometry_measurements(step(1.0), step(1.2), False, cfg)) == 1
    off = PoseGraphConfig(posenet_sigma_factor=0.0)
    assert len(odometry_measurements(step(1.0), step(1.2), True, off)) == 1


def test_posenet_sigmas_grow_with_disagreement_and_information_adds_up():
    cfg = PoseGraphConfig(posenet_sigma_factor=0.5, posenet_disagreement=2.0)
    base = np.asarray(cfg.odometry_sigmas)
    for refined in (step(1.0), step(1.5), step(1.0, yaw=0.1)):
        (T_r, s_r), (T_p, s_p) = odometry_measurements(refined, step(1.0), True, cfg)
        d = motion_disagreement(refined, step(1.0), base)
        np.testing.assert_allclose(s_p / s_r, 0.5 * np.sqrt(1 + (2 * d) ** 2))
        np.testing.assert_allclose(1 / s_r**2 + 1 / s_p**2, 1 / base**2)
        np.testing.assert_allclose(T_r, refined)
        np.testing.assert_allclose(T_p, step(1.0))
    # agreeing motions: PoseNet's at half the refined one's sigma
    (_, s_r), (_, s_p) = odometry_measurements(step(1.0), step(1.0), True, cfg)
    np.testing.assert_allclose(s_p / s_r, 0.5)


def solve_chain(edges_of, n: int = 6) -> dict[int, np.ndarray]:
    g = PoseGraph(PoseGraphConfig(optimizer="lm"))
    for i in range(n):
        g.add_keyframe(i, step(float(i)))
    for i in range(n - 1):
        for T, sigmas in edges_of(i):
            g.add_odometry(i, i + 1, T, sigmas=sigmas)
    return g.optimize()


def yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def test_graph_follows_the_good_motion_beside_one_bad_edge():
    """On edge 2-3 PoseNet's motion is off by a turn that an accepted refinement (which lowered
    the image residual) does not see: PoseNet's edge there is the low-quality one. The weighted
    graph follows the refined motion on that edge and PoseNet's where the two agree; the same
    two edges with one fixed noise model would split the turn."""
    cfg = PoseGraphConfig(posenet_sigma_factor=0.25, posenet_disagreement=2.0)
    base = np.asarray(cfg.odometry_sigmas)

    def posenet(i):
        return step(1.0, yaw=0.3) if i == 2 else step(1.0)

    def refined(i):
        return step(1.0) if i == 2 else step(1.0 + 0.004 * (-1) ** i)  # a little alignment noise

    weighted = solve_chain(lambda i: odometry_measurements(refined(i), posenet(i), True, cfg))
    fixed = solve_chain(lambda i: [(refined(i), base), (posenet(i), base)])
    assert abs(yaw(np.linalg.inv(weighted[2]) @ weighted[3])) < 0.01  # not PoseNet's 0.3 rad turn
    assert abs(yaw(np.linalg.inv(fixed[2]) @ fixed[3]) - 0.15) < 0.01
    # where they agree, the motion follows PoseNet's (1.0) more than the refined one's (1.004)
    gap = np.linalg.inv(weighted[1]) @ weighted[2]
    assert abs(gap[0, 3] - 1.0) < 0.002
    assert np.linalg.norm(weighted[5][:3, 3] - [5.0, 0.0, 0.0]) < 0.02
    assert np.linalg.norm(fixed[5][:3, 3] - [5.0, 0.0, 0.0]) > 0.25  # 0.15 rad of turn over three steps


def test_a_loop_corrects_the_weighted_odometry_as_much_as_one_edge():
    """The two motions' information adds up to one edge's, so a loop pulls a drifting ring shut
    by as much as it does with one edge of the default sigmas."""
    n = 8
    drift = step(1.0, yaw=2 * np.pi / n + 0.03)

    def ring(edges):
        g = PoseGraph(PoseGraphConfig(optimizer="lm", robust_loss="none"))
        for i in range(n + 1):
            g.add_keyframe(i)
        for i in range(n):
            for T, s in edges:
                g.add_odometry(i, i + 1, T, sigmas=s)
        before = g.optimize()
        g.add_loop(0, n, np.eye(4))
        return before, g.optimize()

    gap = lambda P: float(np.linalg.norm(P[n][:3, 3] - P[0][:3, 3]))  # noqa: E731
    cfg = PoseGraphConfig()
    before, after = ring(odometry_measurements(drift, drift, True, cfg))
    _, single = ring([(drift, cfg.odometry_sigmas)])
    assert gap(before) > 0.2
    assert gap(after) < 0.2 * gap(before)
    assert gap(after) == pytest.approx(gap(single), rel=1e-3)
