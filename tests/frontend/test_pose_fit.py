"""Fitting PoseNet's decoder to a teacher's frame-to-frame motion (``scslam adapt``'s last step):
the loss it minimises, that the fit moves PoseNet's poses onto the teacher's and leaves the
encoder alone, and its errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from frontend.errors import FrontendError
from frontend.geometry import pose_vec2mat
from frontend.networks.pose_resnet import PoseResNet
from frontend.train.pose_fit import (
    encode_pairs,
    fit_pose_decoder,
    motion_scales,
    pose_fit_loss,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def teacher_motions(n: int, seed: int = 0) -> torch.Tensor:
    """``(n, 4, 4)`` small, varied motions (centimetres and tenths of a degree)."""
    g = np.random.default_rng(seed)
    v = np.concatenate([g.normal(0, 0.01, (n, 3)), g.normal(0, 0.005, (n, 3))], axis=1)
    return pose_vec2mat(torch.tensor(v, dtype=torch.float32))


def test_the_loss_is_zero_at_the_teacher_and_counts_translation_and_rotation_by_their_scales():
    P = teacher_motions(6)
    t_scale, r_scale = motion_scales(P)
    assert t_scale > 0 and r_scale >= math.radians(0.01)
    assert float(pose_fit_loss(P, P, t_scale, r_scale)) == pytest.approx(0.0, abs=1e-6)
    T = P.clone()
    T[:, 0, 3] += 2 * t_scale  # a translation error of twice the scale in x
    assert float(pose_fit_loss(T, P, t_scale, r_scale)) == pytest.approx(2.0, rel=1e-4)
    small = pose_vec2mat(torch.tensor([[0, 0, 0, 0, 0, r_scale]] * 6, dtype=torch.float32))
    R = P.clone()
    R[:, :3, :3] = P[:, :3, :3] @ small[:, :3, :3]  # a rotation error of one scale about z
    assert float(pose_fit_loss(R, P, t_scale, r_scale)) == pytest.approx(1.0, rel=1e-3)


def test_fitting_moves_posenet_onto_the_teacher_and_leaves_the_encoder_alone():
    torch.manual_seed(0)
    net = PoseResNet(18)
    net.eval()
    frames = torch.randn(9, 3, 64, 64)
    targets = teacher_motions(8)
    encoder = {k: v.clone() for k, v in net.encoder.state_dict().items()}
    decoder = {k: v.clone() for k, v in net.decoder.state_dict().items()}
    seen = []
    res = fit_pose_decoder(net, frames, targets, epochs=100, lr=3e-4, batch_size=16,
                           progress=lambda e, loss: seen.append(e))
    assert seen == list(range(1, 101)) and res.pairs == 16 and len(res.losses) == 100
    assert res.loss_after < 0.35 * res.loss_before, (res.loss_before, res.loss_after)
    assert not net.training  # left in the mode it came in
    assert all(torch.equal(v, net.encoder.state_dict()[k]) for k, v in encoder.items())
    assert any(not torch.equal(v, net.decoder.state_dict()[k]) for k, v in decoder.items())
    with torch.no_grad():
        fwd = pose_vec2mat(net(frames[:-1], frames[1:]))
        bwd = pose_vec2mat(net(frames[1:], frames[:-1]))
    t_scale, _ = motion_scales(targets)
    err = (fwd[:, :3, 3] - targets[:, :3, 3]).norm(dim=1)
    assert float(err.median()) < 0.5 * t_scale
    err_inv = (bwd[:, :3, 3] - torch.linalg.inv(targets)[:, :3, 3]).norm(dim=1)  # both directions were fitted
    assert float(err_inv.median()) < 0.5 * t_scale


def test_bad_shapes_and_networks_are_refused():
    net = PoseResNet(18)
    with pytest.raises(FrontendError, match=r"targets \(N - 1, 4, 4\)"):
        fit_pose_decoder(net, torch.randn(5, 3, 64, 64), teacher_motions(5), epochs=1)
    with pytest.raises(FrontendError, match="has no encoder and decoder"):
        fit_pose_decoder(torch.nn.Conv2d(6, 6, 1), torch.randn(5, 3, 64, 64), teacher_motions(4), epochs=1)


def test_a_fit_from_the_encoders_features_of_an_earlier_call_is_the_fit_from_the_frames():
    torch.manual_seed(0)
    frames, targets = torch.randn(6, 3, 64, 64), teacher_motions(5)
    net = PoseResNet(18)
    net.eval()
    start = {k: v.clone() for k, v in net.state_dict().items()}
    from_frames = fit_pose_decoder(net, frames, targets, epochs=3, seed=1)
    fitted = {k: v.clone() for k, v in net.state_dict().items()}
    net.load_state_dict(start)
    feats = encode_pairs(net, frames)
    assert feats.shape[0] == 10  # both directions of the 5 pairs
    from_feats = fit_pose_decoder(net, None, targets, features=feats, epochs=3, seed=1)
    assert from_feats.losses == pytest.approx(from_frames.losses, rel=1e-5)
    assert all(torch.allclose(v, net.state_dict()[k], atol=1e-6) for k, v in fitted.items())
    with pytest.raises(FrontendError, match="do not belong to targets"):
        fit_pose_decoder(net, None, teacher_motions(4), features=feats, epochs=1)
    with pytest.raises(FrontendError, match="expected frames"):
        fit_pose_decoder(net, None, targets, epochs=1)
