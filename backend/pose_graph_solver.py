"""Batch solve of a pose graph: Levenberg-Marquardt, or graduated non-convexity (``GncLMOptimizer``)
that screens the loop factors while the prior and odometry are known inliers."""

from __future__ import annotations

import gtsam
import numpy as np

from backend.config import PoseGraphConfig


def lm_params(config: PoseGraphConfig) -> gtsam.LevenbergMarquardtParams:
    """LM parameters of ``config`` (iterations and error tolerances)."""
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(int(config.max_iterations))
    p.setRelativeErrorTol(float(config.relative_error_tol))
    p.setAbsoluteErrorTol(float(config.absolute_error_tol))
    return p


def solve_batch(
    graph: gtsam.NonlinearFactorGraph,
    initial: gtsam.Values,
    loop_factor_index: list[tuple[int, tuple[int, int]]],
    config: PoseGraphConfig,
) -> tuple[gtsam.Values, int, str, list[tuple[tuple[int, int], float]]]:
    """Solve ``graph`` from ``initial``: GNC when ``config.optimizer`` is ``"gnc"`` and there are
    loop factors, else LM.

    Args:
        loop_factor_index: ``(factor index, (i, j))`` of each loop factor in ``graph``; the other
            factors are GNC's known inliers.

    Returns:
        ``(result, iterations, method, loop_weights)``: iterations -1 for GNC (gtsam does not
        report them); ``loop_weights`` ``((i, j), weight)`` per loop factor, GNC only.
    """
    weights: list[tuple[tuple[int, int], float]] = []
    if config.optimizer == "gnc" and loop_factor_index:
        inner = lm_params(config)
        inner.setMaxIterations(int(config.gnc_inner_iterations))
        params = gtsam.GncLMParams(inner)
        params.setLambdaStep(float(config.gnc_step))
        loss = gtsam.GncLossType.GM if config.gnc_loss == "gm" else gtsam.GncLossType.TLS
        params.setLossType(loss)
        loops = {idx for idx, _ in loop_factor_index}
        params.setKnownInliers([k for k in range(graph.size()) if k not in loops])
        optimizer = gtsam.GncLMOptimizer(graph, initial, params)
        optimizer.setInlierCostThresholdsAtProbability(float(config.gnc_inlier_probability))
        result = optimizer.optimize()
        w = np.asarray(optimizer.getWeights())
        weights = [(pair, float(w[idx])) for idx, pair in loop_factor_index]
        return result, -1, "gnc", weights
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm_params(config))
    result = optimizer.optimize()
    return result, int(optimizer.iterations()), "lm", weights
