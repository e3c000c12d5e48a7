"""The odometry edges between two consecutive keyframes, weighed by what the tracker measured.

With a refiner the tracker reports two relative motions of each keyframe pair: the refined one
(direct photometric or epipolar alignment to the previous keyframe, where it was accepted) and
PoseNet's own chain. Neither wins everywhere on real footage: on the 7-Scenes kitchen with
weights adapted to it PoseNet's chain tracks better (ATE 0.085 against 0.099 m), with the shipped
synthetic weights the refined one does (0.138 against 0.288 m). Both therefore enter the graph,
each with its own Gaussian noise, and the graph fuses them:

- the refined motion with ``odometry_sigmas``;
- PoseNet's with ``odometry_sigmas * posenet_sigma_factor * sqrt(1 + (posenet_disagreement * d)^2)``,
  ``d`` the RMS of ``Log(inv(T_posenet) @ T_refined)`` in units of ``odometry_sigmas``. Where an
  accepted refinement, which lowered the image residual, moved far from PoseNet's motion, PoseNet's
  motion is the doubtful one; where the two agree PoseNet's chain, whose errors do not pile up
  the way the per-keyframe alignments' do, is trusted more.

Where no refinement was accepted between the keyframes the two motions are the same and one edge
with ``odometry_sigmas`` is added, as without a refiner.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from backend.config import PoseGraphConfig
from backend.util import as_pose, sigmas_vector


def motion_disagreement(T_refined: np.ndarray, T_posenet: np.ndarray, sigmas) -> float:
    """RMS of the tangent-space difference ``Log(inv(T_posenet) @ T_refined)`` (rotation, then
    translation, as gtsam orders Pose3), each entry divided by its entry of ``sigmas`` (6,)."""
    s = sigmas_vector(sigmas, 6, "sigmas")
    xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T_posenet) @ T_refined))
    return float(np.sqrt(np.mean((np.asarray(xi) / s) ** 2)))


def odometry_measurements(
    T_refined: np.ndarray, T_posenet: np.ndarray | None, refined: bool, config: PoseGraphConfig
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The odometry edges of one keyframe pair ``(i, j)``, as ``[(T_i_j (4, 4), sigmas (6,)), ...]``.

    Args:
        T_refined: (4, 4) the tracked (refined) motion ``T_i_j``.
        T_posenet: (4, 4) PoseNet's own motion ``T_i_j``, or None (no refiner: one edge).
        refined: whether a refinement was accepted on a frame after keyframe ``i`` up to ``j``
            (else the two motions are the same and one edge is added).
        config: ``odometry_sigmas``, ``posenet_sigma_factor``, ``posenet_disagreement``.
    """
    base = sigmas_vector(config.odometry_sigmas, 6, "PoseGraphConfig.odometry_sigmas")
    T_refined = as_pose(T_refined, "odometry_measurements(T_refined)")
    if T_posenet is None or not refined or not config.posenet_sigma_factor > 0:
        return [(T_refined, base)]
    T_posenet = as_pose(T_posenet, "odometry_measurements(T_posenet)")
    d = motion_disagreement(T_refined, T_posenet, base)
    rho = float(config.posenet_sigma_factor) * math.sqrt(1.0 + (float(config.posenet_disagreement) * d) ** 2)
    return [(T_refined, base * math.sqrt(1.0 + 1.0 / rho**2)), (T_posenet, base * math.sqrt(1.0 + rho**2))]
