"""Predictors: preprocessing, batching, output sizes, bf16, pose matrices, real KITTI frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from frontend.errors import FrontendError
from frontend.inference import (
    DEFAULT_SIZE,
    DepthPredictor,
    PosePredictor,
    preprocess,
    resolve_bf16,
    vectors_to_matrices,
)
from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.checkpoints import save_checkpoint

SIZE = (96, 64)


@pytest.fixture(scope="module")
def depth_net():
    torch.manual_seed(0)
    return build_depth_net("dispresnet", 18).eval()


@pytest.fixture(scope="module")
def pose_net():
    torch.manual_seed(1)
    return build_pose_net("poseresnet", 18).eval()


def _images(n, h=48, w=80, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


def test_preprocess_normalises_resizes_and_replicates_grey():
    black = np.zeros((10, 20, 3), np.uint8)
    white = np.full((40, 30), 255, np.uint8)  # grey, other size
    x = preprocess([black, white], (16, 8))
    assert x.shape == (2, 3, 8, 16) and x.dtype == torch.float32
    torch.testing.assert_close(x[0], torch.full((3, 8, 16), -0.45 / 0.225))
    torch.testing.assert_close(x[1], torch.full((3, 8, 16), 0.55 / 0.225))
    img = _images(1, 8, 16)[0]
    same = preprocess(img[None], (16, 8))  # (B, H, W, 3) array at the network size: no resampling
    expected = (torch.from_numpy(img).permute(2, 0, 1).float() / 255 - 0.45) / 0.225
    torch.testing.assert_close(same[0], expected)


def test_preprocess_rejects_bad_images():
    with pytest.raises(FrontendError, match="uint8"):
        preprocess([np.zeros((8, 8, 3), np.float32)], (8, 8))
    with pytest.raises(FrontendError, match=r"\(B, H, W, 3\)"):
        preprocess(np.zeros((8, 8, 3), np.uint8), (8, 8))
    with pytest.raises(FrontendError, match="shape"):
        preprocess([np.zeros((8, 8, 4), np.uint8)], (8, 8))


def test_depth_predictor_matches_direct_forward(depth_net):
    imgs = _images(3)
    pred = DepthPredictor(depth_net, SIZE, bf16=False)
    depth = pred.predict(imgs)
    assert depth.shape == (3, 64, 96) and depth.dtype == np.float32
    with torch.no_grad():
        ref = depth_net.depth(preprocess(imgs, SIZE).contiguous())[:, 0].numpy()
    np.testing.assert_allclose(depth, ref, rtol=1e-5)
    assert float(depth.std()) > 0


def test_batching_and_input_size_outputs(depth_net):
    imgs = _images(5)
    full = DepthPredictor(depth_net, SIZE, batch_size=8, bf16=False).predict(imgs)
    split = DepthPredictor(depth_net, SIZE, batch_size=2, bf16=False).predict(np.stack(imgs))
    np.testing.assert_allclose(split, full, rtol=1e-5)
    pred = DepthPredictor(depth_net, SIZE, bf16=False)
    same = pred.predict(imgs[:2], at_input_size=True)
    assert same.shape == (2, 48, 80)
    mixed = pred.predict([imgs[0], _images(1, 30, 50)[0]], at_input_size=True)
    assert isinstance(mixed, list) and [m.shape for m in mixed] == [(48, 80), (30, 50)]
    np.testing.assert_allclose(mixed[0], same[0], rtol=1e-5)


def test_predictor_restores_training_mode():
    net = build_depth_net("dispresnet", 18).train()
    DepthPredictor(net, SIZE, bf16=False).predict(_images(1))
    assert net.training


def test_bf16_changes_depth_by_well_under_one_percent(depth_net):
    imgs = _images(2)
    fp32 = DepthPredictor(depth_net, SIZE, bf16=False).predict(imgs)
    bf16 = DepthPredictor(depth_net, SIZE, bf16=True).predict(imgs)
    assert not np.array_equal(fp32, bf16)  # autocast did run
    assert float(np.mean(np.abs(bf16 - fp32) / fp32)) < 0.01


def test_bf16_defaults():
    cpu = torch.device("cpu")
    assert resolve_bf16(True, "pose", cpu) is True
    assert resolve_bf16(False, "depth", cpu) is False
    assert resolve_bf16(None, "pose", cpu) is False
    assert resolve_bf16(None, "depth", torch.device("meta")) is False


def test_size_validation(depth_net):
    with pytest.raises(FrontendError, match="multiples of 32"):
        DepthPredictor(depth_net, (100, 64))
    with pytest.raises(FrontendError, match="batch_size"):
        DepthPredictor(depth_net, SIZE, batch_size=0)
    assert DepthPredictor(depth_net).size == DEFAULT_SIZE
    PosePredictor(build_pose_net("posenet"), (100, 60))  # any size for pose networks


def test_pose_vectors_to_matrices_known_value():
    T = vectors_to_matrices(np.array([[1.0, 2.0, 3.0, 0.0, 0.0, math.pi / 2]]))
    assert T.shape == (1, 4, 4) and T.dtype == np.float64
    expected = np.array(
        [[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]]
    )
    np.testing.assert_allclose(T[0], expected, atol=1e-12)


def test_pose_predictor_pairs_matrices_and_sequences(pose_net):
    imgs = _images(4, seed=3)
    pred = PosePredictor(pose_net, SIZE, batch_size=2)
    assert pred.bf16 is False
    vec = pred.predict(imgs[:3], imgs[1:])
    assert vec.shape == (3, 6) and vec.dtype == np.float64
    with torch.no_grad():
        x = preprocess(imgs, SIZE)
        ref = pose_net(x[:3], x[1:]).double().numpy()
    np.testing.assert_allclose(vec, ref, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(
        pred.predict_matrix(imgs[:3], imgs[1:]), vectors_to_matrices(vec), atol=1e-12
    )
    np.testing.assert_allclose(
        pred.predict_sequence(imgs), vectors_to_matrices(vec), rtol=1e-4, atol=1e-9
    )
    with pytest.raises(FrontendError, match="3 target images but 2"):
        pred.predict(imgs[:3], imgs[:2])


def test_from_weights_uses_the_files_meta(tmp_path, depth_net):
    path = tmp_path / "w.pt"
    save_checkpoint(
        path,
        depth_net,
        {"width": 128, "height": 64, "mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25]},
    )
    pred = DepthPredictor.from_weights(path, bf16=False)
    assert (
        pred.size == (128, 64)
        and pred.mean == (0.5, 0.5, 0.5)
        and pred.meta["arch"] == "dispresnet"
    )
    assert DepthPredictor.from_weights(path, size=(64, 64)).size == (64, 64)


def test_real_kitti_frames(shared_data, depth_net):
    import cv2

    folder = shared_data / "kitti_odometry" / "sequences" / "06" / "image_0"
    grey = [cv2.imread(str(folder / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for i in range(2)]
    assert all(g is not None and g.shape == (370, 1226) for g in grey)
    pred = DepthPredictor(depth_net, (416, 128))
    depth = pred.predict(grey, at_input_size=True)
    assert depth.shape == (2, 370, 1226)
    assert (
        np.isfinite(depth).all() and depth.min() >= 1 / 10.01 - 1e-4 and depth.max() <= 100.0 + 1e-3
    )
