"""Inference copies: batch norm folded, bf16 weights, precise modules, rebuilt on weight changes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from frontend.inference import DepthPredictor, PosePredictor
from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.fuse import fold_batchnorm, inference_copy, weights_version

SIZE = (96, 64)


def _with_real_statistics(net: nn.Module) -> nn.Module:
    """Batch norms with non-trivial running statistics and affine parameters, so folding matters."""
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_(0.3 * torch.randn(n, generator=gen))
                m.running_var.copy_(0.5 + torch.rand(n, generator=gen))
                m.weight.copy_(1 + 0.2 * torch.randn(n, generator=gen))
                m.bias.copy_(0.1 * torch.randn(n, generator=gen))
    return net.eval()


def _images(n: int, h: int = 48, w: int = 80) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(n, h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("layers", [18, 50])
def test_folding_keeps_outputs_and_removes_every_batch_norm(layers):
    torch.manual_seed(0)
    net = _with_real_statistics(build_depth_net("dispresnet", layers))
    x = torch.randn(2, 3, 64, 96)
    with torch.no_grad():
        ref = net.depth(x)
        folded = inference_copy(net, torch.float32)
        assert fold_batchnorm(folded) is folded  # folding again changes nothing
        out = folded.depth(x)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in net.modules())  # the original is untouched
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-6)


def test_folding_refuses_training_mode():
    with pytest.raises(ValueError, match="evaluation mode"):
        fold_batchnorm(build_pose_net("poseresnet", 18).train())


def test_bf16_copy_keeps_the_pose_decoder_in_float32_and_stays_close():
    torch.manual_seed(0)
    net = _with_real_statistics(build_pose_net("poseresnet", 18))
    fast = inference_copy(net, torch.bfloat16)
    assert fast.encoder.encoder.conv1.weight.dtype == torch.bfloat16
    assert all(p.dtype == torch.float32 for p in fast.decoder.parameters())
    assert not any(p.requires_grad for p in fast.parameters())
    a, b = torch.randn(2, 1, 3, 64, 96).unbind(0)
    with torch.no_grad():
        ref = net(a, b)
        out = fast(a.bfloat16(), b.bfloat16())
    assert out.dtype == torch.float32
    assert float((out - ref).abs().max()) < 0.05 * float(ref.abs().max())


def test_bf16_predictor_runs_the_copy_and_rebuilds_it_when_weights_change():
    torch.manual_seed(0)
    net = _with_real_statistics(build_depth_net("dispresnet", 18))
    pred = DepthPredictor(net, SIZE, bf16=True)
    first = pred.runner()
    assert first is not net and first is pred.runner()  # built once, reused
    before = pred.predict(_images(2))
    fp32 = DepthPredictor(net, SIZE, bf16=False).predict(_images(2))
    assert float(np.mean(np.abs(before - fp32) / fp32)) < 0.01
    version = weights_version(net)
    with torch.no_grad():  # an in-place update, as an optimizer step makes
        net.decoder.decoder[10].conv.bias.add_(1.0)
    assert weights_version(net) != version
    after = pred.predict(_images(2))
    assert pred.runner() is not first
    assert float(np.mean(np.abs(after - before) / before)) > 0.05


def test_bf16_pose_predictor_close_to_fp32():
    torch.manual_seed(0)
    net = _with_real_statistics(build_pose_net("poseresnet", 18))
    imgs = _images(4)
    v32 = PosePredictor(net, SIZE, bf16=False).predict(imgs[:-1], imgs[1:])
    v16 = PosePredictor(net, SIZE, bf16=True).predict(imgs[:-1], imgs[1:])
    assert not np.array_equal(v32, v16)
    assert np.abs(v16 - v32).max() < 0.05 * np.abs(v32).max()
