import json

import numpy as np

from scslam.cli import main
from scslam.datasets import KittiOdometry
from scslam.demo import simulate_odometry
from scslam.trajectory import read_kitti_poses


def test_synth_command_writes_a_kitti_sequence(tmp_path, capsys):
    args = ["synth", "--out", str(tmp_path), "--name", "s00", "--frames", "6", "--size", "160x64", "--seed", "3"]
    assert main(args) == 0
    assert "wrote 6 frames of 160x64" in capsys.readouterr().out
    seq = KittiOdometry(tmp_path, "s00", camera=2)
    assert len(seq) == 6 and seq.image_size == (160, 64)
    # an existing sequence is refused without --overwrite, with one line
    assert main(args) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(args + ["--overwrite"]) == 0


def test_simulated_odometry_drifts_but_starts_at_ground_truth():
    t = np.linspace(0, 50, 100)
    gt = np.tile(np.eye(4), (100, 1, 1))
    gt[:, 2, 3] = t
    est = simulate_odometry(gt, seed=0)
    np.testing.assert_allclose(est[0], gt[0])
    err = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert 0 < err[-1] < 5.0 and err[-1] > err[10]
    np.testing.assert_array_equal(est, simulate_odometry(gt, seed=0))


def test_demo_writes_run_folder(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "40"]) == 0
    printed = capsys.readouterr().out
    assert "ATE rmse" in printed and "simulated" in printed
    for name in ["config.yaml", "metrics.json", "trajectory_f2f.txt", "trajectory_f2f.tum",
                 "trajectory_top_view.png", "segment_errors.png", "demo.json"]:
        assert (out / name).stat().st_size > 0, name
    assert read_kitti_poses(out / "trajectory_f2f.txt").shape == (40, 4, 4)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ate"]["rmse"] > 0
