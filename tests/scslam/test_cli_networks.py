"""`scslam infer`, `scslam weights inspect`, `export` and `average` through the command line."""

import numpy as np
import pytest
import torch

from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.checkpoints import save_checkpoint
from scslam.cli import main


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "w.pth"
    save_checkpoint(path, {"depth": build_depth_net(), "pose": build_pose_net()}, {"width": 128, "height": 64})
    return path


def test_weights_inspect(weights, tmp_path, capsys):
    assert main(["weights", "inspect", str(weights)]) == 0
    out = capsys.readouterr().out
    assert "depth: dispresnet-18" in out and "pose: poseresnet-18" in out and "width=128" in out
    bad = tmp_path / "bad.pth"
    bad.write_bytes(weights.read_bytes()[:1000])  # truncated
    assert main(["weights", "inspect", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.pth" in err[0]


def test_weights_export_half(weights, tmp_path, capsys):
    out = tmp_path / "ship.pth"
    assert main(["weights", "export", str(weights), "--out", str(out), "--half"]) == 0
    text = capsys.readouterr().out
    assert "float16" in text and "depth: dispresnet-18" in text and "width=128" in text
    assert 0.45 < out.stat().st_size / weights.stat().st_size < 0.55
    # refused without --overwrite, nothing changed
    before = out.read_bytes()
    assert main(["weights", "export", str(weights), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ship.pth" in err[0] and "--overwrite" in err[0]
    assert out.read_bytes() == before
    assert main(["weights", "export", str(weights)]) == 2
    assert "--out" in capsys.readouterr().err


def test_weights_average(weights, tmp_path, capsys):
    torch.manual_seed(1)
    second = tmp_path / "w2.pth"
    save_checkpoint(second, {"depth": build_depth_net(), "pose": build_pose_net()}, {"width": 128, "height": 64})
    out = tmp_path / "avg.pth"
    assert main(["weights", "average", str(weights), str(second), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "averaged_from=['w.pth', 'w2.pth']" in text and "width=128" in text
    a, b, m = (torch.load(p, weights_only=True)["nets"]["pose"]["state_dict"] for p in (weights, second, out))
    k = next(k for k, v in m.items() if v.is_floating_point() and v.numel() > 1)
    torch.testing.assert_close(m[k], (a[k] + b[k]) / 2)
    before = out.read_bytes()
    for args, needle in (([str(weights), str(second), "--out", str(out)], "--overwrite"),
                         ([str(weights), "--out", str(tmp_path / "x.pth")], "at least two weights files"),
                         ([str(weights), str(second), "--out", str(weights), "--overwrite"], "is one of the input files"),
                         ([str(weights), str(second)], "--out FILE is required")):
        assert main(["weights", "average", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
    assert out.read_bytes() == before and not (tmp_path / "x.pth").exists()


@pytest.mark.slow
def test_infer_folder(shared_data, weights, tmp_path, capsys):
    import shutil

    src = tmp_path / "images"
    src.mkdir()
    for name in ["000000.png", "000001.png", "000002.png"]:
        shutil.copy(shared_data / "kitti_odometry" / "sequences" / "06" / "image_0" / name, src / name)
    out = tmp_path / "out"
    assert main(["infer", "--input", str(src), "--weights", str(weights), "--out", str(out), "--no-bf16"]) == 0
    assert "wrote depth for 3 frame(s)" in capsys.readouterr().out
    depth = np.load(out / "000001.npy")
    assert depth.shape == (64, 128) and depth.dtype == np.float32 and np.all(depth > 0)
    for suffix in (".png", "_color.png"):
        assert (out / f"000001{suffix}").stat().st_size > 0
    # the folder exists now: refused without --overwrite
    assert main(["infer", "--input", str(src), "--weights", str(weights), "--out", str(out)]) == 2


@pytest.mark.slow
def test_run_with_two_official_style_files(shared_data, tmp_path, capsys):
    """SC-SfMLearner-Release ships depth and pose in two files: --weights and --pose-weights."""
    torch.manual_seed(1)
    disp, pose = tmp_path / "dispnet_model_best.pth.tar", tmp_path / "exp_pose_model_best.pth.tar"
    torch.save({"epoch": 1, "state_dict": build_depth_net().state_dict()}, disp)
    torch.save({"epoch": 1, "state_dict": build_pose_net().state_dict()}, pose)
    out = tmp_path / "run"
    args = ["run", "--sequence", "06", "--kitti-root", str(shared_data / "kitti_odometry"), "--out", str(out),
            "--set", "data.camera=0", "--set", "data.width=224", "--set", "data.height=64",
            "--set", "data.max_frames=8", "--set", "tsdf.enabled=false", "--weights", str(disp)]
    assert main(args + ["--pose-weights", str(pose)]) == 0
    assert "8 frames" in capsys.readouterr().out
    assert len((out / "trajectory_opt.txt").read_text().splitlines()) == 8
    # the depth file alone holds no pose network: refused with one line naming the file
    assert main(args + ["--overwrite"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dispnet_model_best.pth.tar" in err[0]


def test_weights_action_help_is_its_own(capsys):
    """``scslam weights inspect --help`` describes inspect, not the generic ``weights`` help."""
    with pytest.raises(SystemExit) as exit_:
        main(["weights", "inspect", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "usage: scslam weights inspect" in out and "which networks and architecture" in out
    assert "equal-weight average" not in out
