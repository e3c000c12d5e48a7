"""run_inference: folder / image / video inputs, the three files per frame, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from frontend.errors import CheckpointError
from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.checkpoints import load_depth_net, save_checkpoint
from scslam.errors import ConfigError, DatasetError, OutputError
from scslam.infer import colorize_inverse_depth, depth_to_png16, run_inference


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "depth.pt"
    save_checkpoint(path, build_depth_net("dispresnet", 18).eval(), {"width": 96, "height": 64})
    return path


def _write_images(folder, names, h=50, w=70):
    folder.mkdir()
    rng = np.random.default_rng(0)
    imgs = {}
    for name in names:
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        assert cv2.imwrite(str(folder / name), img)
        imgs[name] = img
    return imgs


def test_folder_outputs_and_summary(tmp_path, weights):
    _write_images(tmp_path / "in", ["img10.png", "img2.png", "img1.png"])
    calls = []
    summary = run_inference(
        tmp_path / "in",
        weights,
        tmp_path / "out",
        batch_size=2,
        bf16=False,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(0, 3), (2, 3), (3, 3)]  # a bar's rate counts from before the first batch
    assert summary["frames"] == 3 and summary["stems"] == ["img1", "img10"]  # natural name order
    assert summary["network_size"] == [96, 64] and summary["output_size"] == "network"
    assert summary["model"] == {
        "arch": "dispresnet",
        "num_layers": 18,
        "decoder": "sc_v1",
        "format": "scslam",
    }
    out = tmp_path / "out"
    assert json.loads((out / "inference.json").read_text())["frames"] == 3
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["inference.json", "depth_png_scales.json"]
        + [f"{s}{e}" for s in ("img1", "img2", "img10") for e in (".npy", ".png", "_color.png")]
    )
    # The outputs agree with a direct prediction of the same model.
    model, _ = load_depth_net(weights)
    from frontend.inference import DepthPredictor

    img = cv2.cvtColor(cv2.imread(str(tmp_path / "in" / "img2.png")), cv2.COLOR_BGR2RGB)
    expected = DepthPredictor(model, (96, 64), bf16=False).predict([img])[0]
    depth = np.load(out / "img2.npy")
    assert depth.dtype == np.float32 and depth.shape == (64, 96)
    np.testing.assert_allclose(depth, expected, rtol=1e-5)
    png = cv2.imread(str(out / "img2.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (64, 96)
    scale = json.loads((out / "depth_png_scales.json").read_text())["scales"]["img2"]
    assert png.max() == 65535  # the largest depth uses the top of the range
    np.testing.assert_allclose(png / scale, depth, atol=0.5 / scale + 1e-6)
    assert summary["warnings"] == []  # 70x50 frames at 96x64: aspect 1.40 vs 1.50, under 10 %
    color = cv2.imread(str(out / "img2_color.png"), cv2.IMREAD_UNCHANGED)
    assert color.dtype == np.uint8 and color.shape == (64, 96, 3)


def test_full_size_and_size_override(tmp_path, weights):
    _write_images(tmp_path / "in", ["a.png"], h=50, w=70)
    s = run_inference(
        tmp_path / "in", weights, tmp_path / "o1", size=(64, 64), full_size=True, bf16=False
    )
    assert s["network_size"] == [64, 64] and np.load(tmp_path / "o1" / "a.npy").shape == (50, 70)
    assert len(s["warnings"]) == 1 and "64x64" in s["warnings"][0] and "--size" in s["warnings"][0]
    s = run_inference(
        tmp_path / "in" / "a.png", weights, tmp_path / "o2", bf16=False
    )  # a single image file
    assert s["input_kind"] == "image" and s["frames"] == 1


def test_video_input(tmp_path, weights):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (80, 48))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    rng = np.random.default_rng(1)
    for _ in range(4):
        writer.write(rng.integers(0, 256, (48, 80, 3), dtype=np.uint8))
    writer.release()
    s = run_inference(path, weights, tmp_path / "out", batch_size=3, bf16=False)
    assert s["input_kind"] == "video" and s["frames"] == 4 and s["stems"] == ["000000", "000003"]
    assert (tmp_path / "out" / "000003_color.png").is_file()


def test_errors(tmp_path, weights):
    with pytest.raises(DatasetError, match="input not found"):
        run_inference(tmp_path / "missing", weights, tmp_path / "o")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no images"):
        run_inference(tmp_path / "empty", weights, tmp_path / "o")
    _write_images(tmp_path / "dup", ["x.png", "x.jpg"])
    with pytest.raises(DatasetError, match="differ in kind"):  # .png beside .jpg: as scslam run reads a folder
        run_inference(tmp_path / "dup", weights, tmp_path / "o")
    with pytest.raises(DatasetError, match="same outputs"):
        run_inference(tmp_path / "dup", weights, tmp_path / "o", mixed_images=True)
    _write_images(tmp_path / "in", ["a.png"])
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("x")
    with pytest.raises(OutputError, match="not empty"):
        run_inference(tmp_path / "in", weights, busy)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt: corrupt"):
        run_inference(tmp_path / "in", bad, tmp_path / "o")
    pose_only = tmp_path / "pose.pt"
    save_checkpoint(pose_only, build_pose_net("posenet"))
    with pytest.raises(CheckpointError, match="not a depth network"):
        run_inference(tmp_path / "in", pose_only, tmp_path / "o")
    with pytest.raises(ConfigError, match="multiples of 32"):
        run_inference(tmp_path / "in", weights, tmp_path / "o", size=(100, 64))
    with pytest.raises(ConfigError, match="batch_size"):
        run_inference(tmp_path / "in", weights, tmp_path / "o", batch_size=0)
    assert not (tmp_path / "o").exists()  # nothing created by failed runs
    not_video = tmp_path / "notes.txt"
    not_video.write_text("hello")
    with pytest.raises(DatasetError, match="cannot open as a video"):
        run_inference(not_video, weights, tmp_path / "o")


def test_png_and_colour_helpers():
    depth = np.array([[0.0, np.nan], [50.0, 100.0]], np.float32)
    png, scale = depth_to_png16(depth)
    assert scale == 655.35 and png.tolist() == [[0, 0], [32768, 65535]]
    # network depths of ~0.5-1.5 got ~230 grey levels at KITTI's fixed x256; now ~43,700
    ramp = np.linspace(0.5, 1.5, 200 * 300, dtype=np.float32).reshape(200, 300)
    png, scale = depth_to_png16(ramp)
    assert len(np.unique(png)) > 40_000
    assert np.abs(png / scale - ramp).max() <= 0.5 / scale + 1e-6
    color = colorize_inverse_depth(np.linspace(1, 10, 100, dtype=np.float32).reshape(10, 10))
    assert color.shape == (10, 10, 3) and color.dtype == np.uint8
    assert color[0, 0].sum() > color[-1, -1].sum()  # near (small depth) is brighter
    assert colorize_inverse_depth(np.ones((4, 4), np.float32)).shape == (4, 4, 3)


def test_real_kitti_folder(tmp_path, shared_data, weights):
    folder = shared_data / "kitti_odometry" / "sequences" / "06" / "image_0"
    src = tmp_path / "kitti"
    src.mkdir()
    for i in range(2):  # two frames, linked rather than copied
        (src / f"{i:06d}.png").symlink_to(folder / f"{i:06d}.png")
    s = run_inference(src, weights, tmp_path / "out", size=(416, 128))
    assert s["frames"] == 2 and s["network_size"] == [416, 128]
    depth = np.load(tmp_path / "out" / "000001.npy")
    assert depth.shape == (128, 416) and np.isfinite(depth).all()


def _sevenscenes_folder(folder, n=3):
    """A 7-Scenes-like folder: colour JPEGs beside 16-bit depth PNGs and pose files."""
    folder.mkdir()
    rng = np.random.default_rng(2)
    for i in range(n):
        assert cv2.imwrite(str(folder / f"frame-{i:06d}.color.jpg"), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
        assert cv2.imwrite(str(folder / f"frame-{i:06d}.depth.png"),
                           rng.integers(500, 3000, (48, 64), dtype=np.uint16))
        (folder / f"frame-{i:06d}.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    return folder


def test_a_sevenscenes_folder_predicts_its_colour_frames_only(tmp_path, weights):
    """Issue 37.5: the depth PNGs beside the colour frames are not frames."""
    folder = _sevenscenes_folder(tmp_path / "seq-01")
    s = run_inference(folder, weights, tmp_path / "out", bf16=False)
    assert s["frames"] == 3 and s["input_kind"] == "7scenes"
    assert s["stems"] == ["frame-000000.color", "frame-000002.color"]
    assert not list((tmp_path / "out").glob("*.depth*"))


def test_infer_honours_the_pattern_and_refuses_mixed_kinds(tmp_path, weights):
    """Issue 37.5: data.pattern picks the images (as scslam run); mixed kinds are refused."""
    folder = _sevenscenes_folder(tmp_path / "seq-01")
    s = run_inference(folder, weights, tmp_path / "o1", bf16=False, pattern="frame-00000[01].color.*")
    assert s["frames"] == 2 and s["stems"] == ["frame-000000.color", "frame-000001.color"]
    with pytest.raises(DatasetError, match=r"differ in kind.*data\.pattern"):
        run_inference(folder, weights, tmp_path / "o2", bf16=False, pattern="frame-*")
    s = run_inference(folder, weights, tmp_path / "o3", bf16=False, pattern="frame-*", mixed_images=True)
    assert s["frames"] == 6  # asked for: both kinds
    with pytest.raises(DatasetError, match="no image file matches data.pattern"):
        run_inference(folder, weights, tmp_path / "o4", bf16=False, pattern="*.tif")
    with pytest.raises(ConfigError, match="data.pattern"):
        run_inference(folder / "frame-000000.color.jpg", weights, tmp_path / "o5", pattern="*.jpg")
    mixed = tmp_path / "mixed"
    _write_images(mixed, ["a.png"], h=50, w=70)
    assert cv2.imwrite(str(mixed / "b.png"), np.zeros((30, 40, 3), np.uint8))
    with pytest.raises(DatasetError, match="differ in kind or size"):
        run_inference(mixed, weights, tmp_path / "o6", bf16=False)


@pytest.mark.slow
def test_cli_infer_reads_data_pattern(tmp_path, weights, capsys):
    from scslam.cli import main

    folder = _sevenscenes_folder(tmp_path / "seq-01")
    code = main(["infer", "--input", str(folder), "--weights", str(weights), "--out", str(tmp_path / "out"),
                 "--no-bf16", "--set", "data.pattern=frame-000001.color.*"])
    assert code == 0 and "wrote depth for 1 frame(s)" in capsys.readouterr().out
