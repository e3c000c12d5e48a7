import json

from scslam.cli import main
from scslam.datasets import KittiOdometry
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


def test_demo_writes_run_folder(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "40"]) == 0
    printed = capsys.readouterr().out
    assert "ATE rmse" in printed and "ground-truth motion and depth with seeded drift" in printed
    run = out / "run"
    for name in ["config.yaml", "metrics.json", "trajectory_f2f.txt", "trajectory_opt.txt", "mesh.ply",
                 "report.md", "loops.json", "keyframes.json"]:
        assert (run / name).stat().st_size > 0, name
    assert read_kitti_poses(run / "trajectory_opt.txt").shape == (40, 4, 4)
    assert json.loads((run / "metrics.json").read_text())
    assert main(["demo", "--out", str(out), "--frames", "40"]) == 2  # refused without --overwrite
