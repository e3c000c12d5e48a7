"""Tests of scslam.training: frame sources from the readers, `scslam prepare` on real KITTI data
and on a made-up static sequence, and an end-to-end training run on synthetic streets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from frontend.data import SnippetDataset, frame_parts, prepared_sources
from scslam.config import load_config
from scslam.errors import ConfigError, OutputError
from scslam.training import (
    build_datasets,
    frame_motion,
    frame_sources,
    prepare_dataset,
    run_dir,
    run_training,
    split_frame_range,
    train_options,
)
from scslam.training.run import weights_meta

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def cfg_with(tmp_path: Path, *overrides: str):
    return load_config([], [f"output.dir={tmp_path / 'runs'}", "runtime.threads=1", *overrides])


# ------------------------------------------------------------------------------------------
# Frame sources
# ------------------------------------------------------------------------------------------


def test_kitti_odometry_and_7scenes_sources_from_shared_data(shared_data, tmp_path):
    data = shared_data
    cfg = cfg_with(tmp_path, "train.dataset=kitti_odometry", f"train.root={data / 'kitti_odometry'}",
                   "train.train_sequences=['06']", "data.camera=0", "train.width=208", "train.height=64")
    (src,) = frame_sources(cfg, "train")
    image, K, depth = frame_parts(src[5])
    assert len(src) == 51 and image.shape == (64, 208, 3) and depth is None
    assert K[0, 0] == pytest.approx(707.0912 * 208 / 1226, rel=1e-3)  # P0 of sequence 06 (04-12 calibration), scaled
    assert frame_sources(cfg, "val") == []

    cfg = cfg_with(tmp_path, "train.dataset=7scenes", f"train.root={data}",
                   "train.train_sequences=['7scenes_redkitchen']", "train.width=256", "train.height=192",
                   "train.max_frames=20")
    (src,) = frame_sources(cfg, "train")
    frame = src[3]
    assert len(src) == 20 and frame.image.shape == (192, 256, 3)
    assert frame.depth is None and frame.pose is None  # colour only for training
    np.testing.assert_allclose(frame.K[0, 0], 585 * 256 / 640)


def test_frame_ranges_split_one_sequence_into_train_and_val(shared_data, tmp_path):
    cfg = cfg_with(tmp_path, "train.dataset=7scenes", f"train.root={shared_data}",
                   "train.train_sequences=['7scenes_redkitchen[0:400]']",
                   "train.val_sequences=['7scenes_redkitchen[490:]']", "train.width=128", "train.height=96")
    (train,) = frame_sources(cfg, "train")
    (val,) = frame_sources(cfg, "val")
    assert len(train) == 400 and train[399].name == "frame-000399" and train[0].depth is None
    assert len(val) == 10 and val[0].name == "frame-000490"
    assert val[0].depth is not None and val[0].depth.shape == (96, 128)  # validation keeps the sensor depth
    assert split_frame_range("09") == ("09", 0, None)
    assert split_frame_range("a b[:7]") == ("a b", 0, 7)
    for bad, msg in [("x[5:2]", "empty"), ("x[a:3]", "NAME\\[start:stop\\]"), ("x[3]", "NAME"), ("x]", "NAME")]:
        with pytest.raises(ConfigError, match=msg):
            split_frame_range(bad)
    cfg = cfg_with(tmp_path, "train.dataset=7scenes", f"train.root={shared_data}",
                   "train.train_sequences=['7scenes_redkitchen[600:]']", "train.width=128", "train.height=96")
    with pytest.raises(ConfigError, match="train.train_sequences.*starts at frame 600.*500 frames"):
        frame_sources(cfg, "train")


def test_folder_source_and_config_errors(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    (tmp_path / "cam.yaml").write_text("fx: 100\nfy: 100\ncx: 63.5\ncy: 47.5\n")
    cfg = cfg_with(tmp_path, "train.dataset=folder", f"train.root={tmp_path}", "train.train_sequences=['imgs']",
                   f"data.intrinsics={tmp_path / 'cam.yaml'}", "train.width=64", "train.height=64")
    train_set, val_set = build_datasets(cfg)
    assert len(train_set) == 2 and val_set is None
    assert "rot_prior" not in train_set[0]
    with_prior = build_datasets(cfg_with(tmp_path, "train.dataset=folder", f"train.root={tmp_path}",
                                         "train.train_sequences=['imgs']", f"data.intrinsics={tmp_path / 'cam.yaml'}",
                                         "train.width=64", "train.height=64", "train.loss.rotation_weight=1",
                                         "train.rotation_prior_min_parallax=0.5"))[0]
    assert with_prior.rotation_prior.min_parallax == 0.5 and with_prior.rotation_prior.chain is False
    assert with_prior[0]["rot_prior"].shape == (2, 3, 3) and with_prior[0]["rot_valid"].shape == (2,)
    item = train_set[0]
    assert item["tgt"].shape == (3, 64, 64) and item["K"][0, 0] == pytest.approx(50.0, rel=0.2)
    with pytest.raises(ConfigError, match="train.train_sequences"):
        frame_sources(cfg_with(tmp_path, "train.dataset=folder"), "train")
    with pytest.raises(ConfigError, match="train.root"):
        frame_sources(cfg_with(tmp_path, "train.dataset=synth", "train.train_sequences=['a']"), "train")


def test_train_options_are_the_train_section(tmp_path):
    opts = train_options(cfg_with(tmp_path, "train.optim.lr=0.0003", "train.loss.with_mask=false", "train.loss.num_scales=4",
                                  "train.max_depth=10", "runtime.seed=7"))
    assert opts.optim.lr == 3e-4 and opts.loss.with_mask is False and opts.loss.num_scales == 4
    assert opts.max_depth == 10.0 and opts.optim.betas == (0.9, 0.999)
    assert not hasattr(opts, "seed") and not hasattr(opts, "meta")  # run_training passes them to train()
    assert weights_meta(cfg_with(tmp_path)) == {"width": 416, "height": 128, "dataset": "synth"}
    assert (opts.optim.batch_size, opts.epoch_size, opts.epochs, opts.optim.val_samples) == (4, 1000, 200, 200)
    assert opts.loss.photo_weight == 1.0 and opts.loss.smooth_weight == 0.1 and opts.loss.geometry_weight == 0.5
    assert opts.loss.grid_convention == "release"
    assert train_options(cfg_with(tmp_path, "train.loss.grid_convention=exact")).loss.grid_convention == "exact"
    assert opts.loss.rotation_weight == 0.0  # the paper's objective unless asked
    assert train_options(cfg_with(tmp_path, "train.loss.rotation_weight=10")).loss.rotation_weight == 10.0
    assert opts.loss.rotation_in_warp is False
    assert train_options(cfg_with(tmp_path, "train.loss.rotation_in_warp=true")).loss.rotation_in_warp is True
    with pytest.raises(ConfigError, match=r"train.loss.rotation_weight: expected >= 0, got -1"):
        train_options(cfg_with(tmp_path, "train.loss.rotation_weight=-1"))
    with pytest.raises(ConfigError, match="train.rotation_prior_min_parallax"):
        train_options(cfg_with(tmp_path, "train.rotation_prior_min_parallax=-0.5"))
    with pytest.raises(ConfigError, match="train.loss.grid_convention: expected one of release, exact"):
        cfg_with(tmp_path, "train.loss.grid_convention=other")


# ------------------------------------------------------------------------------------------
# scslam prepare
# ------------------------------------------------------------------------------------------


def test_prepare_kitti_odometry_from_shared_data(shared_data, tmp_path):
    data = shared_data / "kitti_odometry"
    out = tmp_path / "prep"
    summary = prepare_dataset("kitti_odometry", data, out, ["06"], size=(208, 64), cameras=(0,),
                              static_threshold=0.0, max_frames=12)
    (scene,) = summary.scenes
    assert (scene.name, scene.frames_in, scene.frames_kept, scene.written) == ("06_00", 12, 12, True)
    assert (out / "train.txt").read_text() == "06_00\n" and (out / "val.txt").read_text() == ""
    K = np.loadtxt(out / "06_00" / "cam.txt")
    assert K[0, 0] == pytest.approx(707.0912 * 208 / 1226, rel=1e-3)
    poses = np.loadtxt(out / "06_00" / "poses.txt")
    assert poses.shape == (12, 12)
    np.testing.assert_allclose(poses[0], np.eye(4)[:3].ravel(), atol=1e-6)
    (src,) = prepared_sources(out, "train")
    img, K2, _ = frame_parts(src[0])
    assert img.shape == (64, 208, 3)
    np.testing.assert_allclose(K2, K)
    assert len(SnippetDataset([src])) == 10
    with pytest.raises(OutputError, match="not empty"):
        prepare_dataset("kitti_odometry", data, out, ["06"], size=(208, 64), cameras=(0,), max_frames=3)


def write_fake_odometry(root: Path, motions: list[int]) -> None:
    """A KITTI odometry layout whose frame k is a texture shifted by sum(motions[:k]) pixels."""
    seq = root / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (80, 400, 3), dtype=np.uint8), (5, 5), 1.5)
    shift = 0
    for k, m in enumerate(motions):
        shift += m
        cv2.imwrite(str(seq / "image_2" / f"{k:06d}.png"), tex[:, shift : shift + 200])
    P = "7.0e+01 0 1.0e+02 0 0 7.0e+01 4.0e+01 0 0 0 1 0"
    (seq / "calib.txt").write_text("".join(f"P{i}: {P}\n" for i in range(4)))


@pytest.mark.parametrize("method, threshold", [("flow", 1.0), ("photometric", 0.01)])
def test_prepare_drops_static_frames(tmp_path, method, threshold):
    motions = [0, 4, 0, 0, 4, 4, 0, 4]  # frames 2, 3 and 6 repeat their predecessor
    write_fake_odometry(tmp_path / "kitti", motions)
    summary = prepare_dataset("kitti_odometry", tmp_path / "kitti", tmp_path / "out", [], size=(192, 64),
                              val_sequences=["00"], cameras=(2,), static_threshold=threshold,
                              static_method=method)
    (scene,) = summary.scenes
    assert scene.split == "val" and scene.frames_in == 8 and scene.frames_kept == 5
    assert (tmp_path / "out" / "val.txt").read_text() == "00_02\n"
    assert len(list((tmp_path / "out" / "00_02").glob("*.jpg"))) == 5


def test_frame_motion_measures():
    rng = np.random.default_rng(2)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (64, 160, 3), dtype=np.uint8), (5, 5), 1.5)
    a, b = tex[:, :128], tex[:, 3:131]
    assert frame_motion(a, a) < 0.05
    assert 2.0 < frame_motion(a, b) < 4.0  # a 3-pixel shift
    assert frame_motion(a, a, "photometric") == 0.0 < frame_motion(a, b, "photometric")
    with pytest.raises(ConfigError, match="static_method"):
        frame_motion(a, b, "sift")


# ------------------------------------------------------------------------------------------
# End to end: synthetic streets, train, resume
# ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_run_training_on_synthetic_streets_and_resume(tmp_path):
    pytest.importorskip("open3d")
    root = tmp_path / "synth"
    cfg = cfg_with(
        tmp_path, "train.dataset=synth", f"train.root={root}", "train.train_sequences=['a']",
        "train.val_sequences=['a']", "synth.trajectory=straight", "synth.frames=6", "synth.width=64",
        "synth.height=64", "synth.moving_objects=1", "train.width=64", "train.height=64", "train.epochs=1",
        "train.epoch_size=2", "train.optim.batch_size=1", "train.loss.min_valid=0", "train.tensorboard=false",
        "train.name=run1",
    )
    seen = []
    result = run_training(cfg, progress=seen.append, device="cpu")
    out = run_dir(cfg)
    assert (root / "sequences" / "a" / "depth_2").is_dir() and (root / "poses" / "a.txt").is_file()
    assert result.steps == 2 and [p.phase for p in seen] == ["train", "train", "val"]
    assert result.best_metric[0] == "abs_rel" and 0 < result.val_history[0]["abs_rel"] < 1
    for name in ("config.yaml", "last.pth", "best.pth", "resume.pt", "log.csv", "val.csv"):
        assert (out / name).is_file(), name
    assert load_config([out / "config.yaml"]) == cfg
    from frontend.networks.checkpoints import load_depth_net

    _, meta = load_depth_net(out / "last.pth")
    assert (meta["width"], meta["height"], meta["dataset"]) == (64, 64, "synth")
    # A second run into the same folder is refused; --resume continues it.
    with pytest.raises(OutputError, match="not empty"):
        run_training(cfg, device="cpu")
    cfg.train.epochs = 2
    more = run_training(cfg, resume=True, device="cpu")
    assert more.steps == 4 and more.epochs_done == 2 and len(more.losses) == 2
    cfg.train.name = "fresh"
    with pytest.raises(OutputError, match="no resume.pt"):
        run_training(cfg, resume=True, device="cpu")


def write_fake_raw(root: Path, n: int = 6) -> None:
    """A KITTI raw drive (camera 02 only, no LiDAR) of textured frames shifting 4 px each."""
    date = root / "2011_09_26"
    img_dir = date / "2011_09_26_drive_0001_sync" / "image_02" / "data"
    img_dir.mkdir(parents=True)
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (64, 160, 3), dtype=np.uint8), (5, 5), 1.5)
    for i in range(n):
        cv2.imwrite(str(img_dir / f"{i:010d}.png"), tex[:, 4 * i : 4 * i + 96])
    P = "6.0e+01 0 4.75e+01 0 0 6.0e+01 3.15e+01 0 0 0 1 0"
    (date / "calib_cam_to_cam.txt").write_text(f"R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: {P}\n")


def test_kitti_raw_sources_and_prepare(tmp_path):
    write_fake_raw(tmp_path / "raw")
    cfg = cfg_with(tmp_path, "train.dataset=kitti_raw", f"train.root={tmp_path / 'raw'}",
                   "train.train_sequences=['2011_09_26/0001']", "train.val_sequences=['2011_09_26/0001']",
                   "train.width=64", "train.height=64")
    train_set, val_set = build_datasets(cfg)
    assert len(train_set) == 4 and len(val_set) == 4
    assert "depth" not in val_set[0]  # no LiDAR in this drive: photometric validation
    assert train_set[0]["K"][0, 0] >= 40.0  # 60 * 64/96, times the random zoom
    summary = prepare_dataset("kitti_raw", tmp_path / "raw", tmp_path / "prep", ["2011_09_26/0001"],
                              size=(64, 64), cameras=(2,), static_threshold=0.5)
    (scene,) = summary.scenes
    assert scene.name == "2011_09_26_drive_0001_sync_02" and scene.frames_kept == 6
    np.testing.assert_allclose(np.loadtxt(tmp_path / "prep" / scene.name / "cam.txt")[0, 0], 40.0)


def test_video_source_decoded_once(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (128, 96))
    if not writer.isOpened():
        pytest.skip("OpenCV cannot write MJPG video here")
    rng = np.random.default_rng(4)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (96, 200, 3), dtype=np.uint8), (5, 5), 1.5)
    for i in range(7):
        writer.write(np.ascontiguousarray(tex[:, 5 * i : 5 * i + 128]))
    writer.release()
    (tmp_path / "cam.yaml").write_text("fx: 100\nfy: 100\ncx: 63.5\ncy: 47.5\n")
    cfg = cfg_with(tmp_path, "train.dataset=video", f"train.root={tmp_path}", "train.train_sequences=['clip.avi']",
                   f"data.intrinsics={tmp_path / 'cam.yaml'}", "train.width=64", "train.height=64",
                   "train.max_frames=5")
    (src,) = frame_sources(cfg, "train")
    image, K, _ = frame_parts(src[4])
    assert len(src) == 5 and image.shape == (64, 64, 3)
    np.testing.assert_allclose(K[0, 0], 50.0)


# ------------------------------------------------------------------------------------------
# Odometry validation (train.val_odometry, train.select_by)
# ------------------------------------------------------------------------------------------


def _constant_frames_kitti(root: Path, steps: np.ndarray) -> Path:
    """A KITTI odometry layout (sequence 05) whose frame i is the constant image i and whose
    cam0 poses translate by ``steps[i]`` (no rotation), so camera 2 moves the same way."""
    from tests.scslam.test_datasets_kitti_odometry import P0, P1, P2, P3, _row

    seq = root / "sequences" / "05"
    (seq / "image_2").mkdir(parents=True)
    n = len(steps) + 1
    for i in range(n):
        assert cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), np.full((40, 120, 3), i, np.uint8))
    (seq / "calib.txt").write_text("\n".join([_row("P0", P0), _row("P1", P1), _row("P2", P2), _row("P3", P3)]) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[1:, :3, 3] = np.cumsum(steps, axis=0)
    (root / "poses").mkdir()
    (root / "poses" / "05.txt").write_text("".join(" ".join(f"{v:.9e}" for v in p[:3].reshape(-1)) + "\n"
                                                   for p in poses))
    return root


class _LookupPoseNet:
    """A pose network that reads the frame index off the (constant) target image and returns
    the pose vector of that pair from a table."""

    def __new__(cls, table):
        import torch

        class Net(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.dummy = torch.nn.Parameter(torch.zeros(1))
                self.table = torch.as_tensor(table, dtype=torch.float32)

            def forward(self, tgt, ref):
                index = torch.round((tgt[:, 0, 0, 0] * 0.225 + 0.45) * 255).long()
                return self.table[index] + 0 * self.dummy

        return Net()


def test_odometry_validation_chains_the_pose_network_over_the_sequence(tmp_path):
    from scslam.training import odometry_validator

    rng = np.random.default_rng(3)
    steps = np.stack([rng.uniform(-0.1, 0.1, 130), np.zeros(130), rng.uniform(0.9, 1.1, 130)], axis=1)
    root = _constant_frames_kitti(tmp_path / "kitti", steps)
    cfg = cfg_with(tmp_path, "train.dataset=kitti_odometry", f"train.root={root}", "train.train_sequences=[05]",
                   "train.val_sequences=['05[0:131]']", "train.val_odometry=[05]", "train.width=64",
                   "train.height=32", "train.select_by=odometry")
    validate = odometry_validator(cfg, chunk=50)  # chunks of 50 frames: the joins must not lose a pair
    truth = np.concatenate([-steps, np.zeros_like(steps)], axis=1)  # T_{t+1}_t: translation -step, no rotation
    net = _LookupPoseNet(truth)
    net.train()
    exact = validate(net)
    assert net.training  # the network's mode is left as it was
    assert exact["odometry_t_err_05"] < 1e-3 and exact["odometry_ate_05"] < 1e-3
    assert exact["odometry_t_err"] == exact["odometry_t_err_05"]
    drifting = truth.copy()
    drifting[:, 4] = np.deg2rad(0.3)  # a yaw bias of 0.3 degrees per frame
    bad = validate(_LookupPoseNet(drifting))
    assert bad["odometry_t_err_05"] > 5.0 and bad["odometry_r_err_05"] > 20.0


def test_odometry_validation_config_errors(tmp_path):
    from scslam.training import odometry_validator

    steps = np.tile([0.0, 0.0, 1.0], (5, 1))
    root = _constant_frames_kitti(tmp_path / "kitti", steps)
    base = ["train.dataset=kitti_odometry", f"train.root={root}", "train.train_sequences=[05]",
            "train.val_sequences=[05]", "train.width=64", "train.height=32"]
    assert odometry_validator(cfg_with(tmp_path, *base)) is None
    with pytest.raises(ConfigError, match="train.select_by: 'odometry' needs train.val_odometry"):
        odometry_validator(cfg_with(tmp_path, *base, "train.select_by=odometry"))
    with pytest.raises(ConfigError, match=r"train.val_odometry: '09' is not one of train.val_sequences \['05'\]"):
        odometry_validator(cfg_with(tmp_path, *base, "train.val_odometry=['09']"))
    (root / "poses" / "05.txt").unlink()
    with pytest.raises(ConfigError, match="'05' has no ground-truth poses"):
        odometry_validator(cfg_with(tmp_path, *base, "train.val_odometry=['05']"))
    with pytest.raises(ConfigError, match="train.select_by"):
        cfg_with(tmp_path, *base, "train.select_by=abs_rel")


def test_average_from_reaches_the_train_options_and_is_checked(tmp_path):
    from scslam.training import train_options

    assert train_options(cfg_with(tmp_path, "train.epochs=6", "train.average_from=1")).average_from == 1
    assert train_options(cfg_with(tmp_path)).average_from == 0
    with pytest.raises(ConfigError, match=r"train.average_from: expected 0 \(off\) or an epoch in 1..6 \(epochs\), got 7"):
        train_options(cfg_with(tmp_path, "train.epochs=6", "train.average_from=7"))


def test_run_name_follows_the_size_trained_at(tmp_path):
    from scslam.training import run_dir, run_name, run_name_warning

    cfg = cfg_with(tmp_path, "train.width=448", "train.height=128")
    assert cfg.train.name == "" and run_name(cfg) == "train_synth_448x128"
    assert run_dir(cfg) == tmp_path / "runs" / "train_synth_448x128" and run_name_warning(cfg) is None
    # a config's name kept after --set train.width=...: used as given, with a warning naming both sizes
    cfg = cfg_with(tmp_path, "train.name=train_synth_224x64_stage2", "train.width=448", "train.height=128")
    assert run_name(cfg) == "train_synth_224x64_stage2"
    warning = run_name_warning(cfg)
    assert "train.name" in warning and "224x64" in warning and "448x128" in warning and "\n" not in warning
    for fine in ("train.name=train_synth_448x128_stage2", "train.name=run1", "train.name=exp_2x"):
        assert run_name_warning(cfg_with(tmp_path, fine, "train.width=448", "train.height=128")) is None


def test_bf16_warning_only_where_bf16_is_emulated(tmp_path, monkeypatch):
    import frontend.inference as inference
    from scslam.training import bf16_warning

    cfg = cfg_with(tmp_path, "train.bf16=true")
    monkeypatch.setattr(inference, "fast_bf16_available", lambda device: False)
    assert "train.bf16" in bf16_warning(cfg, "cpu") and "train.bf16=false" in bf16_warning(cfg, "cpu")
    assert "--set train.channels_last=false" in bf16_warning(cfg, "cpu")  # both settings the fix needs
    assert bf16_warning(cfg_with(tmp_path, "train.bf16=false"), "cpu") is None
    monkeypatch.setattr(inference, "fast_bf16_available", lambda device: True)
    assert bf16_warning(cfg, "cpu") is None
