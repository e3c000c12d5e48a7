"""The odometry edges between two consecutive keyframes, weighed by how well the refiner fares.

With a refiner the tracker reports two relative motions of each keyframe pair: the refined one
(direct photometric or epipolar alignment to the previous keyframe, kept where the refiner
accepted it) and PoseNet's own chain. Neither wins everywhere on real footage (PoseNet's chain
with weights adapted to the footage, the refined one with weights that never saw it; the figures
are in experiments/README.md), so both motions enter the graph, each with its own Gaussian noise,
and the graph fuses them.

What tells them apart is how often the refiner accepts its result (all but always on synthetic
footage, one frame in five on a walk it cannot follow). PoseNet's sigmas are ``rho`` times the refined motion's, with

    rho = posenet_sigma_factor * s / (1 - s),

``s`` the share of accepted refinements among the last ``refine_share_frames`` refined frames
(clipped to [0.01, 0.99]): the odds that the refiner's model fits this stretch of footage. The
two sigmas are scaled so that their information adds up to that of one edge of
``odometry_sigmas`` (``1 / s_r^2 + 1 / s_p^2 = 1 / s^2``, and likewise ``odometry_scale_sigma``
in Sim(3) graphs): the split moves the keyframes between the two motions, not the odometry's
stiffness against the loop edges.

Where no refinement was accepted between the keyframes the two motions are the same and one edge
with ``odometry_sigmas`` is added, as without a refiner.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from backend.config import PoseGraphConfig
from backend.errors import BackendError
from backend.util import as_pose, sigmas_vector

#: The acceptance share is clipped to [SHARE_CLIP, 1 - SHARE_CLIP] so that its odds stay finite.
SHARE_CLIP = 0.01


def odometry_measurements(
    T_refined: np.ndarray, T_posenet: np.ndarray | None, refined: bool, share: float, config: PoseGraphConfig
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The odometry edges of one keyframe pair ``(i, j)``, as ``[(T_i_j (4, 4), sigmas (6,),
    scale_sigma), ...]``, the arguments of :meth:`backend.pose_graph.PoseGraph.add_odometry`.

    Args:
        T_refined: (4, 4) the tracked (refined) motion ``T_i_j``.
        T_posenet: (4, 4) PoseNet's own motion ``T_i_j``, or None (no refiner: one edge).
        refined: whether a refinement was accepted on a frame after keyframe ``i`` up to ``j``
            (else the two motions are the same and one edge is added).
        share: the refiner's recent acceptance share, in [0, 1] (:class:`OdometryWeights`).
        config: ``odometry_sigmas``, ``odometry_scale_sigma`` and ``posenet_sigma_factor``.
    """
    base = sigmas_vector(config.odometry_sigmas, 6, "PoseGraphConfig.odometry_sigmas")
    T_refined = as_pose(T_refined, "odometry_measurements(T_refined)")
    scale = float(config.odometry_scale_sigma)
    if T_posenet is None or not refined or not config.posenet_sigma_factor > 0:
        return [(T_refined, base, scale)]
    if not 0.0 <= share <= 1.0:
        raise BackendError(f"odometry_measurements: share must be in [0, 1], got {share}")
    T_posenet = as_pose(T_posenet, "odometry_measurements(T_posenet)")
    s = min(max(float(share), SHARE_CLIP), 1.0 - SHARE_CLIP)
    rho = float(config.posenet_sigma_factor) * s / (1.0 - s)
    k_refined, k_posenet = math.sqrt(1.0 + 1.0 / rho**2), math.sqrt(1.0 + rho**2)
    return [(T_refined, base * k_refined, scale * k_refined), (T_posenet, base * k_posenet, scale * k_posenet)]


class OdometryWeights:
    """The refiner's acceptance share over the last ``config.refine_share_frames`` refined
    frames, fed one frame at a time in order, and the odometry edges it weighs.

    Typical use, per tracked frame::

        weights.add_frame(outcome)   # "" (not refined), "accepted", or why it was not
        if keyframe:
            edges = weights.edges(T_refined, T_posenet, refined_since_previous_keyframe)
    """

    def __init__(self, config: PoseGraphConfig) -> None:
        self.config = config
        self._outcomes: deque[bool] = deque(maxlen=int(config.refine_share_frames))

    def add_frame(self, outcome: str) -> None:
        """Record one frame's refinement outcome ("" when it was not refined: not counted)."""
        if outcome:
            self._outcomes.append(outcome == "accepted")

    @property
    def share(self) -> float:
        """Accepted share of the recent refined frames (0 before any)."""
        return sum(self._outcomes) / len(self._outcomes) if self._outcomes else 0.0

    def edges(self, T_refined: np.ndarray, T_posenet: np.ndarray | None, refined: bool):
        """:func:`odometry_measurements` at the current share."""
        return odometry_measurements(T_refined, T_posenet, refined, self.share, self.config)
