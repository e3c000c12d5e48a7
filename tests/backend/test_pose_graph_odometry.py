"""Odometry edges weighed by the refiner's acceptance share: a graph with one low-quality edge and
a good one beside it follows the good one; the two edges' information adds up to one edge's, so a
loop still corrects the drift as much."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from backend.errors import BackendError
from backend.pose_graph import PoseGraph, PoseGraphConfig
from backend.pose_graph_odometry import SHARE_CLIP, OdometryWeights, odometry_measurements


def step(x: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = gtsam.Rot3.Yaw(yaw).matrix()
    T[0, 3] = x
    return T


def test_one_edge_without_a_refinement_or_posenet_motion():
    cfg = PoseGraphConfig()
    for edges in (odometry_measurements(step(1.0), None, True, 0.5, cfg),
                  odometry_measurements(step(1.0), step(1.2), False, 0.5, cfg),
                  odometry_measurements(step(1.0), step(1.2), True, 0.5, PoseGraphConfig(posenet_sigma_factor=0.0))):
        assert len(edges) == 1
        np.testing.assert_allclose(edges[0][0], step(1.0))
        np.testing.assert_allclose(edges[0][1], cfg.odometry_sigmas)
        assert edges[0][2] == cfg.odometry_scale_sigma
    with pytest.raises(BackendError, match="share"):
        odometry_measurements(step(1.0), step(1.2), True, 1.5, cfg)


@pytest.mark.parametrize("share", [0.0, 0.2, 0.5, 0.8, 1.0])
def test_posenet_sigmas_follow_the_odds_and_information_adds_up(share):
    cfg = PoseGraphConfig(posenet_sigma_factor=0.5)
    base = np.asarray(cfg.odometry_sigmas)
    (T_r, s_r, k_r), (T_p, s_p, k_p) = odometry_measurements(step(1.1), step(1.0), True, share, cfg)
    s = min(max(share, SHARE_CLIP), 1 - SHARE_CLIP)
    np.testing.assert_allclose(s_p / s_r, 0.5 * s / (1 - s))
    np.testing.assert_allclose(1 / s_r**2 + 1 / s_p**2, 1 / base**2)
    assert 1 / k_r**2 + 1 / k_p**2 == pytest.approx(1 / cfg.odometry_scale_sigma**2)  # Sim(3) graphs
    np.testing.assert_allclose(T_r, step(1.1))
    np.testing.assert_allclose(T_p, step(1.0))


def test_share_counts_the_recent_refined_frames_only():
    w = OdometryWeights(PoseGraphConfig(refine_share_frames=4))
    assert w.share == 0.0
    for outcome in ["", "accepted", "cost lowered too little", "accepted", "accepted"]:
        w.add_frame(outcome)  # "" (not refined) is not counted
    assert w.share == pytest.approx(3 / 4)
    w.add_frame("rotation change too large")
    w.add_frame("diverged")  # the window keeps the last four: accepted, accepted, and these two
    assert w.share == pytest.approx(2 / 4)
    assert len(w.edges(step(1.1), step(1.0), True)) == 2


def solve_chain(edges_of, n: int = 6) -> dict[int, np.ndarray]:
    g = PoseGraph(PoseGraphConfig(optimizer="lm"))
    for i in range(n):
        g.add_keyframe(i, step(float(i)))
    for i in range(n - 1):
        for T, sigmas, *_ in edges_of(i):
            g.add_odometry(i, i + 1, T, sigmas=sigmas)
    return g.optimize()


def yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


@pytest.mark.parametrize("bad", ["refined", "posenet"])
def test_graph_follows_the_good_motion_beside_one_bad_edge(bad):
    """On edge 2-3 one motion is off by a 0.3 rad turn: the refined one where the refiner has just
    turned down most frames (share 0.1), PoseNet's where it accepts nearly all (share 0.98). The
    weighted graph follows the other motion there; one fixed noise model for both splits the turn."""
    cfg = PoseGraphConfig(posenet_sigma_factor=0.16)
    base = np.asarray(cfg.odometry_sigmas)
    share = 0.1 if bad == "refined" else 0.98

    def motions(i):
        wrong = step(1.0, yaw=0.3) if i == 2 else step(1.0)
        return (wrong, step(1.0)) if bad == "refined" else (step(1.0), wrong)

    weighted = solve_chain(lambda i: odometry_measurements(*motions(i), True, share, cfg))
    fixed = solve_chain(lambda i: [(motions(i)[0], base), (motions(i)[1], base)])
    assert abs(yaw(np.linalg.inv(weighted[2]) @ weighted[3])) < 0.02  # not the 0.3 rad turn
    assert abs(yaw(np.linalg.inv(fixed[2]) @ fixed[3]) - 0.15) < 0.01
    assert np.linalg.norm(weighted[5][:3, 3] - [5.0, 0.0, 0.0]) < 0.05
    assert np.linalg.norm(fixed[5][:3, 3] - [5.0, 0.0, 0.0]) > 0.25  # 0.15 rad of turn, three steps on


def test_a_loop_corrects_the_weighted_odometry_as_much_as_one_edge():
    """A loop pulls a drifting ring shut by as much with the two weighted edges as with one edge
    of the default sigmas, since their information adds up to that edge's."""
    n = 8
    drift = step(1.0, yaw=2 * np.pi / n + 0.03)

    def ring(edges):
        g = PoseGraph(PoseGraphConfig(optimizer="lm", robust_loss="none"))
        for i in range(n + 1):
            g.add_keyframe(i)
        for i in range(n):
            for T, s, *_ in edges:
                g.add_odometry(i, i + 1, T, sigmas=s)
        before = g.optimize()
        g.add_loop(0, n, np.eye(4))
        return before, g.optimize()

    gap = lambda P: float(np.linalg.norm(P[n][:3, 3] - P[0][:3, 3]))  # noqa: E731
    cfg = PoseGraphConfig()
    before, after = ring(odometry_measurements(drift, drift, True, 0.5, cfg))
    _, single = ring([(drift, cfg.odometry_sigmas)])
    assert gap(before) > 0.2
    assert gap(after) < 0.2 * gap(before)
    assert gap(after) == pytest.approx(gap(single), rel=1e-3)
