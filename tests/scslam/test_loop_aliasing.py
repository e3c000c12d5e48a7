"""Perceptual aliasing: a straight street built from identical 40 m blocks, where places a block
apart look alike, driven by the SLAM system with the ground-truth front end (seeded drift, as the
demo). The street never comes back on itself, so every loop would be false: the image checks
are fooled (that is what the town is for), the odometry check is not, and the map stays as good
as without loop closure."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from scslam.app.run import run_slam
from scslam.config import Config
from scslam.errors import ConfigError
from scslam.synth import SyntheticSequence, write_sequence
from scslam.trajectory import read_kitti_poses

BLOCK = 40.0
FRAMES = 110  # about 110 m: from the 7th second on, keyframes meet copies of themselves a block back
SEED = 3


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    seq = SyntheticSequence("straight", FRAMES, (416, 128), moving_objects=0, seed=SEED, aliasing=BLOCK)
    root = tmp_path_factory.mktemp("aliased")
    write_sequence(seq, root, "street")
    return seq, root


def _shifted(seq: SyntheticSequence, i: int, metres: float) -> np.ndarray:
    """The pose of frame ``i`` moved ``metres`` further along the (straight) road."""
    route, s = seq.path.route, float(seq.path.s[i])
    T = seq.poses[i].copy()
    T[:3, 3] += route.position(np.array([s + metres]))[0] - route.position(np.array([s]))[0]
    return T


@pytest.mark.slow
def test_places_a_block_apart_look_alike(street):
    seq, _ = street
    assert seq.describe()["aliasing_block_m"] == BLOCK and seq.town.counts["blocks"] >= 5
    here = seq.renderer.render(seq.poses[20], []).image.astype(np.float64)
    block = seq.renderer.render(_shifted(seq, 20, BLOCK), []).image.astype(np.float64)
    half = seq.renderer.render(_shifted(seq, 20, BLOCK / 2), []).image.astype(np.float64)
    alike, unlike = np.abs(here - block).mean(), np.abs(here - half).mean()
    assert alike < 5.0 and unlike > 4 * alike  # grey levels: only the road's texture differs


def test_aliasing_must_hold_a_block():
    with pytest.raises(ConfigError, match="aliasing"):
        SyntheticSequence("straight", 5, (64, 32), aliasing=5.0)


@pytest.mark.slow
def test_look_alike_blocks_give_no_false_loop_and_keep_the_trajectory(street, tmp_path):
    _, root = street
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(root), "street", 2
    cfg.run.front_end = "ground_truth"
    cfg.runtime.seed = SEED
    cfg.tsdf.enabled = False
    cfg.eval.segment_lengths = [25.0, 50.0, 100.0]
    off_cfg = copy.deepcopy(cfg)
    off_cfg.loops.enabled = False
    on = run_slam(cfg, tmp_path / "on")
    off = run_slam(off_cfg, tmp_path / "off")

    gt = read_kitti_poses(root / "poses" / "street.txt")
    loops = json.loads((on.out_dir / "loops.json").read_text())["loops"]
    # The blocks fool appearance and geometry: candidates that pass every image check (inliers,
    # ratio, pose uncertainty, depth agreement) and are a block or more apart, i.e. false.
    fooled = [r for r in loops if r["reason"] == "inconsistent odometry"]
    assert len(fooled) >= 10
    gaps = [np.linalg.norm(gt[r["frame_j"], :3, 3] - gt[r["frame_i"], :3, 3]) for r in fooled]
    assert min(gaps) > BLOCK - 10.0
    assert all(r["inliers"] >= cfg.loops.min_inliers and r["drift"] > cfg.loops.max_drift for r in fooled)
    # No false loop reaches the graph (the street has no revisit, so none at all) ...
    truth = on.metrics["loops"]["truth"]
    assert truth["accepted"] == truth["true_accepted"] == on.loops_accepted == 0
    # ... and the optimised trajectory is as good as without loop closure.
    ate_on = on.metrics["trajectories"]["optimised"]["ate"]["rmse"]
    ate_off = off.metrics["trajectories"]["optimised"]["ate"]["rmse"]
    assert ate_on <= 1.1 * ate_off
