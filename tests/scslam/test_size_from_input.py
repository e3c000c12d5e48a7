"""One size, chosen from the input: frames are read near their own aspect (``data.width: 0`` at
``data.height``), an adapted run's networks run at that size, and a run whose networks stretch
the frames says so. On the real HoloLens walk (3:2) and 7-Scenes kitchen (4:3) as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from scslam.cli import main
from scslam.config import Config
from scslam.training.adapt_record import adapt_size

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"


def test_the_adaptation_size_follows_the_input_not_the_weights(shared_data):
    cfg = Config()
    cfg.data.kind, cfg.data.root = "7scenes", str(shared_data / "7scenes_redkitchen")
    assert adapt_size(cfg, SHIPPED) == (160, 128)  # 640x480, where the weights were trained at 224x64
    cfg.data.kind, cfg.data.root = "folder", str(shared_data / "hololens" / "images")
    cfg.data.intrinsics = str(shared_data / "hololens" / "camera.yaml")
    assert adapt_size(cfg, SHIPPED) == (192, 128)  # 540x360
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(
        shared_data / "kitti_odometry"), "06", 0
    assert adapt_size(cfg, SHIPPED) == (416, 128)  # 1226x370
    cfg.run.network_size = [224, 64]  # an explicit network size still wins
    assert adapt_size(cfg, SHIPPED) == (224, 64)


@pytest.mark.slow
def test_a_hololens_run_reads_near_3_to_2_scores_its_ground_truth_and_warns_of_the_stretch(shared_data, tmp_path,
                                                                                         capsys):
    holo = shared_data / "hololens"
    out = tmp_path / "run"
    code = main(["run", "--input", str(holo / "images"), "--intrinsics", str(holo / "camera.yaml"),
                 "--weights", str(SHIPPED), "--out", str(out), "--set", f"data.ground_truth={holo / 'poses.txt'}",
                 "--set", "data.max_frames=30", "--set", "loops.enabled=false", "--set", "tsdf.enabled=false"])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["image_size"] == [192, 128]  # not squashed to 416x128
    assert metrics["run"]["network_size"] == [224, 64]  # the weights' own size, without --adapt ...
    err = capsys.readouterr().err
    assert "stretched by" in err and "--adapt" in err  # ... which the run says
    assert 0 < metrics["trajectories"]["optimised"]["ate"]["rmse"] < 2.0  # scored against data.ground_truth
    assert (out / "ground_truth.txt").is_file()
