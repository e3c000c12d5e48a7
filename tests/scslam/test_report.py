"""The run report (:mod:`scslam.report`): verified loops checked against the ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.motion import path

from backend.loop_closure import LoopCandidate
from scslam.evaluation.loops import loop_truth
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


def test_revisit_radius_follows_the_data(shared_data, tmp_path):
    """Issue 37.12: 7-Scenes loop recall used KITTI's 10 m revisit radius ("recall 0.000 over 34
    keyframes": every keyframe of a 2 m kitchen was a revisit); eval.revisit_distance 0 picks an
    indoor radius (0.3 m on 7-Scenes, issue 35; a 40th of the ground truth's extent for other footage,
    at least that), 10 m on driving data."""
    import json
    import shutil

    from scslam.app.run import run_slam
    from scslam.config import Config
    from scslam.evaluation.loops import OUTDOOR_REVISIT_M, revisit_radius

    room = np.repeat(np.eye(4)[None], 3, axis=0)
    room[:, :3, 3] = [[0, 0, 0], [1.2, 0.0, 0.0], [1.2, 1.6, 0.0]]  # 2 m across
    assert revisit_radius("7scenes", room) == pytest.approx(0.3)
    line = path(41, step=2.0, turn_deg=0.0, sideways=0.0)  # a straight path 80 m long
    assert revisit_radius("folder", line) == pytest.approx(2.0)
    line[:, :3, 3] *= 10  # 800 m
    assert revisit_radius("folder", line) == OUTDOOR_REVISIT_M
    assert revisit_radius("folder", room) == pytest.approx(0.3)  # a room 2 m across: the floor
    assert revisit_radius("kitti_odometry", room) == OUTDOOR_REVISIT_M
    assert revisit_radius("video", room[:1]) == pytest.approx(0.3)  # a camera that stayed put: the floor
    seq = tmp_path / "kitchen"
    seq.mkdir()
    src = shared_data / "7scenes_redkitchen"
    shutil.copy(src / "camera-intrinsics.txt", seq)
    for p in sorted(src.glob("frame-*"))[: 3 * 40]:
        shutil.copy(p, seq)
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.run.front_end = "7scenes", str(seq), "ground_truth"
    cfg.data.width, cfg.data.height, cfg.tsdf.enabled = 160, 120, False
    run_slam(cfg, tmp_path / "run")
    truth = json.loads((tmp_path / "run" / "metrics.json").read_text())["loops"]["truth"]
    assert 0.25 <= truth["revisit_distance"] < 1.0
    cfg.eval.revisit_distance = 3.0  # a radius given is taken as given
    run_slam(cfg, tmp_path / "run3")
    assert json.loads((tmp_path / "run3" / "metrics.json").read_text())["loops"]["truth"]["revisit_distance"] == 3.0
