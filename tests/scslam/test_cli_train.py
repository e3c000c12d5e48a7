"""`scslam train` and `scslam prepare` through the command line (tiny sizes)."""

import pytest
import torch

from scslam.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@pytest.mark.slow
def test_train_command_runs_and_resumes(tmp_path, capsys):
    root = tmp_path / "synth"
    sets = [
        f"output.dir={tmp_path / 'runs'}", "runtime.threads=1", "train.dataset=synth", f"train.root={root}",
        "train.train_sequences=['a']", "train.val_sequences=['a']", "synth.trajectory=straight", "synth.frames=6",
        "synth.width=64", "synth.height=64", "synth.moving_objects=0", "train.width=64", "train.height=64",
        "train.epochs=1", "train.epoch_size=2", "train.optim.batch_size=1", "train.loss.min_valid=0",
        "train.tensorboard=false", "train.name=cli",
    ]
    args = ["train"] + [a for s in sets for a in ("--set", s)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "trained 1 epochs (2 steps)" in out and "best.pth" in out
    assert "loaded 4 training snippets of 6 frames, 4 validation snippets of 6 frames" in out
    assert "best weights (validation abs_rel " in out and "epoch 1/1 validation: abs_rel" in out
    assert (tmp_path / "runs" / "cli" / "best.pth").is_file()
    # the same run folder again: refused with one line; --resume with more epochs continues
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(args + ["--set", "train.epochs=2", "--resume"]) == 0
    assert "trained 2 epochs (4 steps)" in capsys.readouterr().out
    # without validation sequences: no empty validation lines, and best.pth is said to be the last
    # (named for another size than it trains at: it says so)
    novalid = [a.replace("train.val_sequences=['a']", "train.val_sequences=[]").replace("name=cli", "name=nv_32x32")
               for a in args]
    assert main(novalid) == 0
    out, err = capsys.readouterr()
    assert "validation:" not in out and "no validation sequences, so best.pth is the last epoch's" in out
    assert "loaded 4 training snippets of 6 frames, no validation snippets" in out
    assert "warning: train.name: 'nv_32x32' says 32x32 but the networks train at 64x64" in err


def test_prepare_command(shared_data, tmp_path, capsys):
    out = tmp_path / "prepared"
    args = ["prepare", "kitti_odometry", "--root", str(shared_data / "kitti_odometry"), "--out", str(out),
            "--sequences", "06", "--size", "192x64", "--cameras", "0", "--max-frames", "8"]
    assert main(args) == 0
    assert "wrote 1 scene(s)" in capsys.readouterr().out
    assert (out / "train.txt").is_file()
    assert len(list(out.glob("*/*.jpg"))) >= 3


@pytest.mark.slow
def test_pretrained_encoder_is_loaded_from_a_local_torchvision_file(tmp_path, capsys):
    from frontend.networks.resnet import ResNet

    # a torchvision-style ResNet-18 state dict (encoder names + the classifier) with known values
    enc = ResNet(18)
    state = {k: torch.full_like(v, 0.125) if v.is_floating_point() else v for k, v in enc.state_dict().items()}
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    root = tmp_path / "synth"
    sets = [
        f"output.dir={tmp_path / 'runs'}", "runtime.threads=1", "train.dataset=synth", f"train.root={root}",
        "train.train_sequences=['a']", "synth.trajectory=straight", "synth.frames=5", "synth.width=64",
        "synth.height=64", "train.width=64", "train.height=64", "train.epochs=1", "train.epoch_size=1",
        "train.optim.batch_size=1", "train.loss.min_valid=0", "train.tensorboard=false", "train.name=pre", "train.optim.lr=1e-12",
    ]
    args = ["train", "--pretrained-encoder", str(path)] + [a for s in sets for a in ("--set", s)]
    assert main(args) == 0
    from frontend.networks.checkpoints import load_depth_net

    net, _ = load_depth_net(tmp_path / "runs" / "pre" / "last.pth")
    w = dict(net.named_parameters())
    conv1 = next(v for k, v in w.items() if k.endswith("conv1.weight") and v.shape[1] == 3)
    assert torch.allclose(conv1, torch.full_like(conv1, 0.125))  # lr ~0: the initialisation survives
    assert main(["train", "--pretrained-encoder", str(tmp_path / "none.pth")]) == 2
    assert "none.pth: file not found" in capsys.readouterr().err
