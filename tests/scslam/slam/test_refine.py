"""``tracker.refine: direct | epipolar`` in a whole run: with ground-truth depth, refining the
drifting odometry against each keyframe removes most of its drift from the optimised trajectory
(the graph is built on the refined poses) while the frame-to-frame trajectory stays the front
end's own chain; bad settings fail before anything is written."""

from __future__ import annotations

import pytest

from scslam.app.demo import SEQUENCE, demo_config
from scslam.app.run import run_slam
from scslam.config import Config, load_config
from scslam.errors import ConfigError
from scslam.slam.settings import refine_config
from scslam.synth import synthesize_sequence

FRAMES = 60


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("refine_data")
    synthesize_sequence(root, SEQUENCE, trajectory="loop", frames=FRAMES, size=(320, 96), moving_objects=1, seed=3)
    return root


def _run(root, out, refine: str):
    cfg = demo_config(root, FRAMES, 3, None)  # ground-truth depth and motion with seeded drift
    cfg.data.width, cfg.data.height = 320, 96
    cfg.loops.enabled = False
    cfg.tsdf.enabled = False
    cfg.run.gt_rotation_noise_deg, cfg.run.gt_translation_noise = 0.4, 0.05  # about PoseNet's errors
    cfg.tracker.refine = refine
    return run_slam(cfg, out)


@pytest.mark.slow
def test_refinement_against_keyframe_depth_removes_most_of_the_drift(data_root, tmp_path):
    plain = _run(data_root, tmp_path / "plain", "none")
    refined = _run(data_root, tmp_path / "refined", "direct")
    ate = [r.metrics["trajectories"]["optimised"]["ate"]["rmse"] for r in (plain, refined)]
    assert ate[1] < 0.3 * ate[0], ate  # measured: 0.31 m -> 0.05 m
    f2f = [r.metrics["trajectories"]["frame_to_frame"]["ate"]["rmse"] for r in (plain, refined)]
    assert f2f[1] == pytest.approx(f2f[0], rel=1e-9)  # the front end's own chain, untouched
    assert refined.timings["refine"] > 0 and plain.timings["refine"] == 0
    counts = refined.metrics["run"]["refinement"]
    assert counts["accepted"] > 0.8 * (FRAMES - 1) and sum(counts.values()) == FRAMES - 1
    assert plain.metrics["run"]["refinement"] is None
    assert "direct pose refinement: " in (refined.out_dir / "report.md").read_text()
    assert refined.metrics["run"]["refinement_method"] == "direct"


def test_epipolar_refinement_removes_most_of_the_drift(data_root, tmp_path):
    plain = _run(data_root, tmp_path / "plain", "none")
    refined = _run(data_root, tmp_path / "refined", "epipolar")
    opt = [r.metrics["trajectories"]["optimised"] for r in (plain, refined)]
    t_err = [m["kitti"]["t_err_percent"] for m in opt]
    ate = [m["ate"]["rmse"] for m in opt]
    # measured: t_err 5.8 -> 0.8 %, ATE 0.31 -> 0.22 m (the direct refinement does better here,
    # on exact depth; the epipolar one needs the depth only for the translation's length)
    assert t_err[1] < 0.3 * t_err[0], t_err
    assert ate[1] < 0.9 * ate[0], ate
    counts = refined.metrics["run"]["refinement"]
    assert counts["accepted"] > 0.8 * (FRAMES - 1) and sum(counts.values()) == FRAMES - 1
    assert refined.metrics["run"]["refinement_method"] == "epipolar"
    assert "epipolar pose refinement: " in (refined.out_dir / "report.md").read_text()


def test_refine_settings_are_checked():
    cfg = Config()
    direct, epipolar = refine_config(cfg)  # hybrid by default: direct, epipolar where PoseNet is lost
    assert direct.min_gain == pytest.approx(0.2) and epipolar.full_size and epipolar.lost_rotation_deg == 1.5
    cfg.tracker.refine = "none"
    assert refine_config(cfg) is None
    cfg.tracker.refine = "direct"
    assert refine_config(cfg).points == cfg.tracker.direct.points
    cfg.tracker.direct.iterations = ()
    with pytest.raises(ConfigError, match="tracker.direct.iterations"):
        refine_config(cfg)
    with pytest.raises(ConfigError, match="tracker.refine"):
        load_config(overrides=["tracker.refine=dense"])
    with pytest.raises(ConfigError, match="tracker.epipolar.scale"):
        load_config(overrides=["tracker.epipolar.scale=flow"])
    cfg = Config()
    cfg.tracker.refine, cfg.tracker.epipolar.lk_window = "epipolar", 1
    with pytest.raises(ConfigError, match="tracker.epipolar.lk_window"):
        refine_config(cfg)
