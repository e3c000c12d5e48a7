"""The map's depth after a refused adaptation (:mod:`scslam.app.map_depth`): points triangulated
with the run's poses, each depth's shape against them, and the verdict on held-back keyframes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from scslam.app import map_depth as md

W, H, F = 160, 128, 120.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
PLANE = 2.0  # metres: a fronto-parallel textured wall
STEP = 0.08  # metres sideways between keyframes


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.random((H * 2, W * 4)).astype(np.float32)
    t = cv2.GaussianBlur(t, (0, 0), 1.5)
    t = (255 * (t - t.min()) / (t.max() - t.min())).astype(np.uint8)
    return cv2.cvtColor(t, cv2.COLOR_GRAY2RGB)


def _view(texture: np.ndarray, x: float) -> np.ndarray:
    """The wall seen from a camera ``x`` metres to the right: the texture shifted by ``F x / PLANE``."""
    shift = F * x / PLANE
    M = np.float32([[1, 0, -shift - W], [0, 0 + 1, -H / 2]])
    return cv2.warpAffine(texture, M, (W, H), flags=cv2.INTER_LINEAR)


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _scene(n: int = 8):
    tex = _texture()
    xs = [STEP * k for k in range(n)]
    return [_view(tex, x) for x in xs], [_pose(x) for x in xs]


def test_points_triangulated_with_the_true_poses_lie_on_the_wall():
    images, poses = _scene(2)
    uv, z = md.triangulated_points(images[0], images[1], K, np.linalg.inv(poses[1]) @ poses[0])
    assert len(z) >= 100
    assert np.median(np.abs(z / PLANE - 1)) < 0.02
    # the poses' scale is the points' scale: a baseline twice as long puts them twice as far
    T = np.linalg.inv(poses[1]) @ poses[0]
    T[:3, 3] *= 2
    _, z2 = md.triangulated_points(images[0], images[1], K, T)
    assert np.median(z2) == pytest.approx(2 * PLANE, rel=0.03)


def test_shape_error_ignores_the_scale_and_sees_the_shape():
    uv = np.stack(np.meshgrid(np.arange(10, W, 15), np.arange(10, H, 15)), -1).reshape(-1, 2).astype(float)
    z = np.full(len(uv), PLANE)
    flat = np.full((H, W), 7.0, np.float32)  # the wall's shape at another scale
    tilted = np.tile(np.linspace(1.0, 3.0, W, dtype=np.float32), (H, 1))  # a slanted wall
    assert md.shape_error(flat, uv, z) == pytest.approx(0.0, abs=1e-9)
    assert md.shape_error(tilted, uv, z) > 0.2
    assert math.isnan(md.shape_error(np.zeros((H, W), np.float32), uv, z))


def test_the_candidate_depth_is_used_only_where_its_shape_is_better_on_held_back_keyframes():
    images, poses = _scene(8)
    frames = list(range(0, 80, 10))
    blocks = [[0, 80]]
    flat = [np.full((H // 2, W), 0.5, np.float32) for _ in frames]  # the right shape at half the run's scale
    tilted = [np.tile(np.linspace(0.5, 2.0, W, dtype=np.float32), (H, 1)) for _ in frames]
    choice = md.choose(frames, images, tilted, flat, poses, K, blocks)
    assert choice.source == "adaptation" and choice.pairs == 2 * 2 + 2 * 3 + 4 * 4  # up to two on either side
    assert choice.candidate_error < 0.01 and choice.run_error > 0.1 and choice.candidate_better == 1.0
    # one scale for the whole run: the run's depth median over the candidate's
    assert choice.scale == pytest.approx(np.median(tilted[0]) / 0.5, rel=1e-6)
    assert "refused adaptation's depth" in choice.why
    # the other way round, the run's own depth stays
    kept = md.choose(frames, images, flat, tilted, poses, K, blocks)
    assert kept.source == "run" and kept.run_error < kept.candidate_error
    # keyframes outside the held-back blocks are not scored: one keyframe has too few pairs
    few = md.choose(frames, images, tilted, flat, poses, K, [[30, 35]])
    assert few.source == "run" and few.pairs == 4 < md.MIN_PAIRS and "needed" in few.why
    # a held-back keyframe is paired with the two before and after it, wherever they are
    spread = md.choose(frames, images, tilted, flat, poses, K, [[0, 5], [30, 35], [70, 75]])
    assert spread.source == "adaptation" and spread.pairs == 2 + 4 + 2
    # only the held-back keyframes need depths; the neighbours give their tracks
    some = [d if f in (30, 40) else None for d, f in zip(tilted, frames)]
    cands = [d if f in (30, 40) else None for d, f in zip(flat, frames)]
    assert md.choose(frames, images, some, cands, poses, K, [[30, 45]]).pairs == 8
    assert md.choose([], [], [], [], [], K, blocks).source == "run"
    assert set(choice.to_dict()) == {"source", "pairs", "run_error", "candidate_error", "candidate_better",
                                     "scale", "why"}


def test_keyframes_are_paired_only_with_their_neighbours_across_gaps_in_what_is_read():
    images, poses = _scene(8)
    frames = list(range(0, 80, 10))
    flat = [np.full((H, W), 0.5, np.float32) for _ in frames]
    tilted = [np.tile(np.linspace(0.5, 2.0, W, dtype=np.float32), (H, 1)) for _ in frames]
    # keyframes 0-2 and 5-7 of a longer run were read (around held-back frames 20 and 50): keyframe
    # 2 has only 0 and 1 as neighbours here, not 5 and 6, which merely follow it in the list
    positions = [0, 1, 2, 5, 6, 7]
    pick = lambda xs: [xs[p] for p in positions]  # noqa: E731
    depths = lambda xs: [xs[p] if frames[p] in (20, 50) else None for p in positions]  # noqa: E731
    choice = md._choose_in_runs(positions, pick(frames), pick(images), depths(tilted), depths(flat), pick(poses), K,
                                [[20, 21], [50, 51]])
    assert choice.pairs == 2 + 2  # keyframe 2 with 0 and 1, keyframe 5 with 6 and 7


def test_each_keyframe_of_the_map_is_scaled_to_its_points_triangulated_with_the_run_poses():
    images, poses = _scene(6)
    images[5] = np.full_like(images[5], 128)  # a blank frame: nothing to track, the others' median
    store = {k: (im, np.ones((H, W), np.float32)) for k, im in enumerate(images)}
    predicted = []

    def predict(image):
        predicted.append(image.shape)
        return np.full((H // 2, W // 2), 0.25, np.float32)  # the right shape at an eighth of the scale

    depth_for = md.KeyframeScaledDepth(predict, store.__getitem__, list(range(6)), poses, K, fallback=99.0)
    assert depth_for.counts == {"triangulated": 5, "fallback": 1}  # 4 tracks into 3; the blank 5 into nothing
    for k in range(5):
        assert depth_for.scales[k] == pytest.approx(PLANE / 0.25, rel=0.03)
    assert depth_for.scales[5] == pytest.approx(np.median([depth_for.scales[k] for k in range(5)]))
    out = depth_for(2, images[2], store[2][1])
    assert out.shape == (H // 2, W // 2) and np.median(out) == pytest.approx(PLANE, rel=0.03)
    # with no keyframe measured, the verdict's scale
    blank = {k: (np.full_like(im, 128), d) for k, (im, d) in store.items()}
    assert md.KeyframeScaledDepth(predict, blank.__getitem__, list(range(6)), poses, K, 7.0).scales[0] == 7.0
