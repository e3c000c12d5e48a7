"""Front ends (:mod:`scslam.slam.frontends`): seeded drifting odometry, the ground-truth front end,
the networks' front end and its precision."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers.motion import H, W, frames, path

from scslam.config import Config
from scslam.errors import DatasetError
from scslam.slam.frontends import (
    GroundTruthFrontEnd,
    NetworkFrontEnd,
    drifting_odometry,
    release_front_end,
)
from scslam.slam.settings import network_precision


def test_drifting_odometry_is_seeded_and_exact_without_noise():
    gt = path(30)
    poses, scales = drifting_odometry(gt, 0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(poses, gt, atol=1e-9)
    np.testing.assert_array_equal(scales, 1.0)
    a, sa = drifting_odometry(gt, 3, 0.5, 0.05, 0.01)
    b, sb = drifting_odometry(gt, 3, 0.5, 0.05, 0.01)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)
    np.testing.assert_allclose(a[0], gt[0])
    assert np.linalg.norm(a[-1, :3, 3] - gt[-1, :3, 3]) > 0.05 and np.ptp(sa) > 0
    c, _ = drifting_odometry(gt, 4, 0.5, 0.05, 0.01)
    assert not np.allclose(a, c)


def test_ground_truth_front_end_serves_registered_frames():
    gt, fs = path(6), frames(6)
    front = GroundTruthFrontEnd(gt, (W, H), seed=0, rotation_noise_deg=0.0, translation_noise=0.0, scale_drift=0.05)
    for i, f in enumerate(fs):
        front.register(i, f)
    tgt = np.stack([fs[1].image, fs[4].image])
    ref = np.stack([fs[2].image, fs[0].image])
    T = front.pose_fn(tgt, ref)  # T_ref_tgt
    assert T.shape == (2, 4, 4)
    p = front.poses
    np.testing.assert_allclose(T[0], np.linalg.inv(p[2]) @ p[1], atol=1e-12)
    np.testing.assert_allclose(T[1], np.linalg.inv(p[0]) @ p[4], atol=1e-12)
    # rotations are exact without rotation noise; translations carry the drifting scale
    np.testing.assert_allclose(p[:, :3, :3], gt[:, :3, :3], atol=1e-12)
    depth, desc = front.depth_fn(np.stack([fs[3].image, fs[5].image]))
    assert desc is None and depth.shape == (2, H, W) and depth.dtype == np.float32
    np.testing.assert_allclose(depth[0], fs[3].depth * front.scales[3], rtol=1e-6)
    np.testing.assert_allclose(depth[1], fs[5].depth * front.scales[5], rtol=1e-6)
    with pytest.raises(DatasetError, match="not registered"):
        front.pose_fn(np.zeros((1, H, W, 3), np.uint8), tgt[:1])


def test_ground_truth_front_end_reads_depth_pngs(tmp_path):
    import cv2

    f = frames(1)[0]
    cv2.imwrite(str(tmp_path / f"{f.name}.png"), np.full((2 * H, 2 * W), 2560, np.uint16))  # 10 m, twice the size
    front = GroundTruthFrontEnd(path(1), (W, H), depth_dir=tmp_path, rotation_noise_deg=0.0,
                                translation_noise=0.0, scale_drift=0.0)
    front.register(0, dataclasses.replace(f, depth=None))
    depth, _ = front.depth_fn(f.image[None])
    assert depth.shape == (1, H, W)
    np.testing.assert_allclose(depth, 10.0)


def test_network_front_end_gives_depth_and_pooled_encoder_descriptors():
    import torch

    from frontend.inference import DepthPredictor, PosePredictor
    from frontend.networks import build_depth_net, build_pose_net

    torch.manual_seed(0)
    depth = DepthPredictor(build_depth_net(), size=(96, 64), bf16=False)
    pose = PosePredictor(build_pose_net(), size=(96, 64))
    images = np.random.default_rng(0).integers(0, 256, (3, 40, 60, 3), dtype=np.uint8)
    d, desc = NetworkFrontEnd(depth, pose, descriptors=True).depth_fn(images)
    assert d.shape == (3, 64, 96) and np.all(d > 0)
    assert desc.shape == (3, 512) and desc.dtype == np.float32 and np.all(np.isfinite(desc))
    assert not np.allclose(desc[0], desc[1])
    d2, none = NetworkFrontEnd(depth, pose).depth_fn(images)
    assert none is None
    np.testing.assert_allclose(d2, d, rtol=1e-5)  # the hook does not change the depth
    T = NetworkFrontEnd(depth, pose).pose_fn(images[:2], images[1:])
    assert T.shape == (2, 4, 4) and np.allclose(T[:, 3], [0, 0, 0, 1])


def test_a_released_network_front_end_predicts_the_same_again():
    import torch

    from frontend.inference import DepthPredictor, PosePredictor
    from frontend.networks import build_depth_net, build_pose_net

    torch.manual_seed(0)
    depth = DepthPredictor(build_depth_net(), size=(96, 64), bf16=True)  # a bf16 inference copy to drop
    pose = PosePredictor(build_pose_net(), size=(96, 64), bf16=False)
    front = NetworkFrontEnd(depth, pose)
    images = np.random.default_rng(0).integers(0, 256, (2, 64, 96, 3), dtype=np.uint8)
    d, _ = front.depth_fn(images)
    T = front.pose_fn(images[:1], images[1:])
    assert depth._fast is not None
    release_front_end(front)
    assert depth._fast is None
    d2, _ = front.depth_fn(images)
    assert np.array_equal(d2, d) and np.array_equal(front.pose_fn(images[:1], images[1:]), T)
    release_front_end(object())  # a front end without release(): nothing to do


def test_network_precision_reaches_the_predictors(tmp_path):
    import torch

    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    cfg = Config()
    assert network_precision(cfg) == (None, None)  # auto: each network's own default
    for precision, flags in (("fp32", (False, False)), ("bf16", (True, True)), ("int8", (False, False))):
        cfg.runtime.precision = precision  # runtime.precision, the one precision key, sets both networks
        assert network_precision(cfg) == flags, precision
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "w.pth", {"depth": build_depth_net(), "pose": build_pose_net()})
    front = NetworkFrontEnd.from_weights(path, size=(64, 64), pose_bf16=True, depth_bf16=False)
    assert front.pose.bf16 and not front.depth.bf16
    front = NetworkFrontEnd.from_weights(path, size=(64, 64), pose_bf16=False, depth_bf16=True)
    assert not front.pose.bf16 and front.depth.bf16
    images = np.random.default_rng(1).integers(0, 256, (6, 64, 64, 3), dtype=np.uint8)
    chained = front.pose_sequence_fn(images)  # each frame prepared once
    assert chained.shape == (5, 4, 4)
    np.testing.assert_allclose(chained, front.pose_fn(images[:-1], images[1:]), rtol=1e-6, atol=1e-9)


def test_runtime_precision_sets_both_networks_and_auto_keeps_the_per_network_rule(tmp_path):
    """Issue 36: one precision key. ``auto`` is today's rule (fp32 PoseNet; DispResNet bf16 where
    the CPU runs bf16 natively), fp32 and bf16 apply to both networks."""
    import torch

    from frontend.inference import DEPTH_BF16_DEFAULT, POSE_BF16_DEFAULT, fast_bf16_available
    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import save_checkpoint
    from scslam.slam.frontends import network_front_end

    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "w.pth", {"depth": build_depth_net(), "pose": build_pose_net()})
    fast = fast_bf16_available(torch.device("cpu"))
    expected = {"auto": ("bf16" if POSE_BF16_DEFAULT and fast else "fp32", "bf16" if DEPTH_BF16_DEFAULT and fast else "fp32"),
                "fp32": ("fp32", "fp32"), "bf16": ("bf16", "bf16")}
    for precision, (pose, depth) in expected.items():
        cfg = Config()
        cfg.run.weights, cfg.runtime.engine, cfg.runtime.precision = str(path), "torch", precision
        front = network_front_end(cfg, (64, 64))
        assert (front.pose.precision, front.depth.precision) == (pose, depth), precision
