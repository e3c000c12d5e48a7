"""The pose stage's fast path: preprocess in the engines' plain layout and the window read in place
give the same bytes as the earlier path (per-chunk preprocess, torch.cat, a contiguous copy of
each side of the pairs, copied engine inputs)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from frontend.inference import DEFAULT_MEAN, DEFAULT_STD, PosePredictor, preprocess, vectors_to_matrices
from frontend.networks import build_pose_net

SIZE = (64, 32)


def _reference_preprocess(images, size, mean=DEFAULT_MEAN, std=DEFAULT_STD):
    """The earlier preprocess, written out: each image to float, grey replicated, resized when not
    at ``size``, stacked with torch.cat, then ``x * scale - offset``."""
    w, h = size
    std_t = torch.tensor(list(std), dtype=torch.float64).view(1, 3, 1, 1)
    scale = (1.0 / (255.0 * std_t)).float()
    offset = (torch.tensor(list(mean), dtype=torch.float64).view(1, 3, 1, 1) / std_t).float()
    out = []
    for img in images:
        img = img[:, :, None] if img.ndim == 2 else img
        t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float()
        if t.shape[1] == 1:
            t = t.expand(-1, 3, -1, -1)
        if t.shape[-2:] != (h, w):
            t = F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        out.append(t)
    return torch.cat(out).mul_(scale).sub_(offset)


def _window(n, size=SIZE, seed=0):
    w, h = size
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("fmt", [torch.channels_last, torch.contiguous_format])
def test_preprocess_same_values_in_every_layout(fmt):
    window = _window(5)
    ref = _reference_preprocess(list(window), SIZE)
    for images in (window, list(window), window[1:4]):  # an array read in place, a list, a view
        x = preprocess(images, SIZE, memory_format=fmt)
        assert x.is_contiguous(memory_format=fmt) and x.dtype == torch.float32
        expected = ref if len(images) == 5 else ref[1:4]
        assert torch.equal(x, expected)
    rng = np.random.default_rng(3)
    mixed = [rng.integers(0, 256, (40, 90, 3), dtype=np.uint8), rng.integers(0, 256, (32, 64), dtype=np.uint8),
             window[0], rng.integers(0, 256, (20, 30), dtype=np.uint8)]  # resized, grey at size, at size, grey resized
    x = preprocess(mixed, SIZE, memory_format=fmt)
    assert x.is_contiguous(memory_format=fmt) and torch.equal(x, _reference_preprocess(mixed, SIZE))


def test_engine_predictor_gives_contiguous_pairs_without_copies():
    net = build_pose_net("poseresnet", 18).eval()
    assert PosePredictor(net, SIZE).input_format == torch.channels_last  # torch's networks: as before
    pytest.importorskip("openvino", reason="OpenVINO is not installed")
    pred = PosePredictor(net, SIZE, engine="openvino")
    x = pred.preprocess(_window(4))
    assert x.is_contiguous() and x[:-1].is_contiguous() and x[1:].is_contiguous()


def test_pose_sequence_fast_path_equals_the_earlier_path(tmp_path):
    """predict_sequence on a window array through OpenVINO: the same bytes as the earlier path."""
    pytest.importorskip("openvino", reason="OpenVINO is not installed")
    torch.manual_seed(4)
    net = build_pose_net("poseresnet", 18).eval()
    pred = PosePredictor(net, SIZE, batch_size=3, bf16=False, engine="openvino", precision="fp32", cache_dir=tmp_path)
    window = _window(8, seed=5)
    got = pred.predict_sequence(window)
    # the same converted network (a cache hit) in its own request, its inputs copied as before
    # (a request that was given shared inputs keeps them and cannot be given copies afterwards)
    engine = PosePredictor(net, SIZE, batch_size=3, bf16=False, engine="openvino", precision="fp32",
                           cache_dir=tmp_path).engine_runner()
    engine.load()
    b = pred.batch_size
    x = torch.cat([_reference_preprocess(list(window[s : s + b]), SIZE) for s in range(0, len(window), b)])
    vectors = []
    request = engine._request
    for s in range(0, len(window) - 1, b):  # each side a contiguous copy, copied into the request, as before
        request.infer([x[:-1][s : s + b].contiguous().numpy(), x[1:][s : s + b].contiguous().numpy()])
        vectors.append(torch.from_numpy(np.array(request.get_output_tensor(0).data, dtype=np.float32)).double())
    expected = vectors_to_matrices(torch.cat(vectors).numpy())
    assert got.shape == (7, 4, 4) and np.array_equal(got, expected)
    assert np.array_equal(got, pred.predict_sequence(list(window)))  # a list of frames: the same bytes
