"""`scslam train` and `scslam prepare` through the command line (tiny sizes)."""

import pytest
import torch

from scslam.cli import main


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_train_command_runs_and_resumes(tmp_path, capsys):
    root = tmp_path / "synth"
    sets = [
        f"output.dir={tmp_path / 'runs'}", "runtime.threads=1", "train.dataset=synth", f"train.root={root}",
        "train.train_sequences=['a']", "train.val_sequences=['a']", "synth.trajectory=straight", "synth.frames=6",
        "synth.width=64", "synth.height=64", "synth.moving_objects=0", "train.width=64", "train.height=64",
        "train.epochs=1", "train.epoch_size=2", "train.batch_size=1", "train.min_valid=0",
        "train.tensorboard=false", "train.name=cli",
    ]
    args = ["train"] + [a for s in sets for a in ("--set", s)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "trained 1 epochs (2 steps)" in out and "best.pth" in out
    assert (tmp_path / "runs" / "cli" / "best.pth").is_file()
    # the same run folder again: refused with one line; --resume with more epochs continues
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(args + ["--set", "train.epochs=2", "--resume"]) == 0
    assert "trained 2 epochs (4 steps)" in capsys.readouterr().out


def test_prepare_command(shared_data, tmp_path, capsys):
    out = tmp_path / "prepared"
    args = ["prepare", "kitti_odometry", "--root", str(shared_data / "kitti_odometry"), "--out", str(out),
            "--sequences", "06", "--size", "192x64", "--cameras", "0", "--max-frames", "8"]
    assert main(args) == 0
    assert "wrote 1 scene(s)" in capsys.readouterr().out
    assert (out / "train.txt").is_file()
    assert len(list(out.glob("*/*.jpg"))) >= 3
