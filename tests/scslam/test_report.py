"""The run report (:mod:`scslam.report`): verified loops checked against the ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.motion import path

from backend.loop_closure import LoopCandidate
from scslam.report import loop_truth
from scslam.slam.system import LoopRecord


def test_loop_truth_counts_precision_and_recall():
    gt = path(40, step=1.0, turn_deg=0.0)
    gt[30:] = gt[:10]  # frames 30..39 revisit frames 0..9, 3 m to the side
    gt[30:, 0, 3] += 3.0
    kf = list(range(0, 40, 2))
    exact = np.linalg.inv(gt[0]) @ gt[30]
    wrong = exact.copy()
    wrong[:3, 3] += [2.0, 0.0, 0.0]

    def record(i, j, fi, fj, T, accepted=True, weight=None):
        c = LoopCandidate(i, j, 0.9, 50, 40, 0.8, accepted, T, 1.0, 1.0, "accepted" if accepted else "few inliers")
        return LoopRecord(c, fi, fj, weight)

    scaled = exact.copy()
    scaled[:3, 3] /= 2.0  # in units of half a metre
    loops = [record(0, 15, 0, 30, scaled), record(1, 16, 2, 32, wrong, weight=0.0),
             record(2, 17, 4, 34, None, accepted=False)]
    truth = loop_truth(loops, kf, gt, exclude_recent=5, scale=2.0)
    assert truth.true == [True, False, False]
    assert (truth.accepted, truth.true_accepted, truth.used, truth.true_used) == (2, 1, 1, 1)
    assert truth.precision == pytest.approx(0.5)
    assert truth.revisit_queries == 5  # keyframes at frames 30, 32, ..., 38
    assert truth.recall == pytest.approx(1 / 5)
    assert loop_truth(loops, kf, gt, exclude_recent=5, scale=1.0).true[0] is False  # wrong units
