
import json

import pytest

from scslam.cli import main
from scslam.datasets import KittiOdometry
from scslam.trajectory import read_kitti_poses


@pytest.mark.slow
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


def test_synth_frames_zero_renders_the_whole_trajectory(tmp_path, capsys):
    poses = tmp_path / "path.txt"
    rows = [[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0.8 * i] for i in range(7)]
    poses.write_text("".join(" ".join(str(v) for v in r) + "\n" for r in rows))
    args = ["synth", "--out", str(tmp_path / "out"), "--name", "s", "--trajectory", str(poses), "--frames", "0",
            "--size", "160x64"]
    assert main(args) == 0
    assert "wrote 7 frames of 160x64" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_writes_run_folder(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "40", "--ground-truth-front-end"]) == 0
    printed = capsys.readouterr().out
    assert "ATE rmse" in printed and "ground-truth motion and depth with seeded drift" in printed
    assert "ATE rmse: frame-to-frame" in printed and "loop closures:" in printed  # 38 m: no KITTI segments
    assert "mesh against the synthetic scene: F-score" in printed
    run = out / "run"
    for name in ["config.yaml", "metrics.json", "trajectory_f2f.txt", "trajectory_opt.txt", "mesh.ply",
                 "report.md", "loops.json", "keyframes.json"]:
        assert (run / name).stat().st_size > 0, name
    assert read_kitti_poses(run / "trajectory_opt.txt").shape == (40, 4, 4)
    assert json.loads((run / "metrics.json").read_text())
    assert "direct pose refinement: " in (run / "report.md").read_text()  # exact depth: align to it
    assert main(["demo", "--out", str(out), "--frames", "40", "--ground-truth-front-end"]) == 2  # no --overwrite


@pytest.mark.slow
def test_demo_with_a_weights_file_and_a_missing_one(tmp_path, capsys):
    import torch

    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    torch.manual_seed(0)
    w = save_checkpoint(tmp_path / "w.pth", {"depth": build_depth_net(), "pose": build_pose_net()},
                        {"width": 224, "height": 64})
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "12", "--weights", str(w)]) == 0
    printed = capsys.readouterr().out
    assert "front end: networks of w.pth" in printed and "ATE rmse" in printed
    cfg = (out / "run" / "config.yaml").read_text()
    assert "front_end: network" in cfg and "w.pth" in cfg
    missing = tmp_path / "none.pth"
    assert main(["demo", "--out", str(tmp_path / "d2"), "--weights", str(missing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.pth" in err[0]
    assert not (tmp_path / "d2").exists()  # nothing written


@pytest.mark.slow
def test_shipped_weights_are_small_and_drive_the_default_demo(tmp_path, capsys):
    from frontend.networks.checkpoints import inspect_weights
    from scslam.app.demo import SHIPPED_WEIGHTS

    assert SHIPPED_WEIGHTS.is_file(), f"{SHIPPED_WEIGHTS} missing from the checkout"
    assert SHIPPED_WEIGHTS.stat().st_size <= 60e6
    info = inspect_weights(SHIPPED_WEIGHTS)
    nets = info["nets"]
    assert (nets["depth"]["arch"], nets["depth"]["num_layers"]) == ("dispresnet", 18)
    assert (nets["pose"]["arch"], nets["pose"]["num_layers"]) == ("poseresnet", 18)
    assert (info["meta"]["width"], info["meta"]["height"], info["meta"]["stored_dtype"]) == (224, 64, "float16")
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "12"]) == 0
    printed = capsys.readouterr().out
    assert "front end: networks of scslam-synth-r18-224x64.pth (shipped with scslam)" in printed
    assert "epipolar pose refinement: " in (out / "run" / "report.md").read_text()
