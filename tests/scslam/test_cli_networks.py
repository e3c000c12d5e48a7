"""`scslam infer` and `scslam weights inspect` through the command line."""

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
