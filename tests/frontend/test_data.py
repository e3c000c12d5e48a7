"""Tests of frontend.data and frontend.augment: snippets, augmentation with intrinsics, sampling
order, and SC-Depth's prepared folder format."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from frontend.augment import AugmentConfig, augment_snippet, normalize, random_flip, random_scale_crop
from frontend.data import (
    CallableSource,
    EpochSampler,
    PreparedScene,
    SnippetDataset,
    frame_parts,
    prepared_sources,
)
from frontend.errors import FrontendError

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

W, H = 40, 24
K0 = np.array([[30.0, 0.0, 19.2], [0.0, 28.0, 11.7], [0.0, 0.0, 1.0]])


def texture(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A smooth colour pattern of continuous pixel coordinates of the original camera."""
    chans = [0.5 + 0.4 * np.sin(0.31 * u + 0.2 * v + k) * np.cos(0.23 * v - 0.4 * k) for k in range(3)]
    return np.stack(chans, -1)


def render(K: np.ndarray, w: int = W, h: int = H) -> np.ndarray:
    """(h, w, 3) float in [0, 255] of a fronto-parallel plane seen with intrinsics K.

    The plane's texture is defined in the normalised image coordinates of K0, so any camera
    with the same centre and orientation sees it through ``x = K^-1 [u, v, 1]``.
    """
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return 255.0 * texture(x * K0[0, 0] + K0[0, 2], y * K0[1, 1] + K0[1, 2])


def numbered_source(n: int, name: str = "seq"):
    """Frames whose every pixel holds the frame number (to check snippet order)."""

    def frame(i: int):
        return SimpleNamespace(image=np.full((H, W, 3), i, np.uint8), K=K0, depth=np.full((H, W), i + 1.0, np.float32))

    return CallableSource(frame, n, name)


def test_snippets_middle_target_and_ordered_references():
    ds = SnippetDataset([numbered_source(6), numbered_source(2, "short"), numbered_source(5)], skip=1)
    assert len(ds) == 4 + 0 + 3  # the 2-frame source is too short
    item = ds[0]
    assert item["tgt"].shape == (3, H, W) and item["refs"].shape == (2, 3, H, W)
    value = lambda t: round(float(t.mean() * 0.225 + 0.45) * 255)
    assert [value(item["tgt"]), value(item["refs"][0]), value(item["refs"][1])] == [1, 0, 2]
    last = ds[len(ds) - 1]  # third source, target 3
    assert [value(last["tgt"]), value(last["refs"][0]), value(last["refs"][1])] == [3, 2, 4]
    five = SnippetDataset([numbered_source(9)], sequence_length=5, skip=2)
    assert len(five) == 1
    it = five[0]
    assert value(it["tgt"]) == 4 and [value(r) for r in it["refs"]] == [0, 2, 6, 8]


def test_pooled_steps_give_each_steps_snippets_in_order():
    value = lambda t: round(float(t.mean() * 0.225 + 0.45) * 255)
    ds = SnippetDataset([numbered_source(7), numbered_source(4, "short")], skip=[1, 2])
    # step 1: targets 1..5 of the first source, 1..2 of the second; step 2: targets 2..4 of the first
    assert len(ds) == 5 + 2 + 3
    items = [ds[i] for i in range(len(ds))]
    frames = [[value(it["tgt"])] + [value(r) for r in it["refs"]] for it in items]
    assert frames[:7] == [[t, t - 1, t + 1] for t in range(1, 6)] + [[t, t - 1, t + 1] for t in (1, 2)]
    assert frames[7:] == [[t, t - 2, t + 2] for t in (2, 3, 4)]
    assert ds.skip == 1 and ds.skips == [1, 2]
    for bad in (0, [1, 0], [], [2, 2], [1.5]):
        with pytest.raises(FrontendError, match="skip"):
            SnippetDataset([numbered_source(7)], skip=bad)


def test_with_depth_and_frame_formats():
    ds = SnippetDataset([numbered_source(4)], with_depth=True)
    assert ds[1]["depth"].shape == (1, H, W) and float(ds[1]["depth"].max()) == 3.0
    img = np.zeros((H, W, 3), np.uint8)
    for frame in [(img, K0), (img, K0, np.ones((H, W))), {"image": img, "K": K0}]:
        image, K, _ = frame_parts(frame)
        assert image is img and K.shape == (3, 3)
    with pytest.raises(FrontendError, match="uint8"):
        frame_parts((img.astype(np.float32), K0))
    with pytest.raises(FrontendError, match=r"K must be a \(3, 3\)"):
        frame_parts((img, np.eye(4)))
    with pytest.raises(FrontendError, match="no ground-truth depth"):
        SnippetDataset([[(img, K0)] * 3], with_depth=True)[0]
    with pytest.raises(FrontendError, match="odd"):
        SnippetDataset([], sequence_length=4)


def test_normalisation_matches_networks_convention():
    x = torch.tensor([0.0, 114.75, 255.0])
    torch.testing.assert_close(normalize(x), torch.tensor([-2.0, 0.0, (1 - 0.45) / 0.225]))


def test_scale_crop_intrinsics_match_the_image():
    """The zoomed crop must be what a camera with the adjusted K sees."""
    base = render(K0)
    rng = np.random.default_rng(3)
    zoomed = 0
    for _ in range(6):
        x = torch.from_numpy(base.transpose(2, 0, 1)[None].copy()).float()
        out, K = random_scale_crop(x, K0, rng, max_scale=1.15)
        assert out.shape == x.shape
        assert K[0, 0] >= K0[0, 0] and K[1, 1] >= K0[1, 1]
        if K[0, 0] == K0[0, 0] and K[1, 1] == K0[1, 1]:
            continue  # int(W * s) == W: no zoom on either axis
        zoomed += 1
        expect = render(K)
        err = np.abs(out[0].numpy().transpose(1, 2, 0) - expect)[2:-2, 2:-2]
        assert err.mean() < 2.5, err.mean()  # bilinear interpolation error only (of 255)
        # The unadjusted K would be far off.
        assert np.abs(out[0].numpy().transpose(1, 2, 0) - base)[2:-2, 2:-2].mean() > 4 * err.mean()
    assert zoomed >= 3


def test_flip_mirrors_image_and_intrinsics():
    x = torch.arange(2 * 3 * H * W, dtype=torch.float32).reshape(2, 3, H, W)
    for seed in range(20):  # find both outcomes
        out, K = random_flip(x, K0, np.random.default_rng(seed))
        if K[0, 2] != K0[0, 2]:
            torch.testing.assert_close(out, torch.flip(x, [3]))
            assert K[0, 2] == pytest.approx(W - 1 - K0[0, 2])
            break
    else:
        pytest.fail("no flip in 20 draws")


def test_augmentation_is_the_same_for_all_frames_and_reproducible():
    imgs = [np.clip(render(K0) + 10 * k, 0, 255).astype(np.uint8) for k in range(3)]
    a, Ka = augment_snippet(imgs, K0, np.random.default_rng(7), AugmentConfig())
    b, Kb = augment_snippet(imgs, K0, np.random.default_rng(7), AugmentConfig())
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(Ka, Kb)
    # Frames differ by a constant offset before augmentation; a shared warp keeps it (interior).
    diff = (a[1] - a[0])[:, 2:-2, 2:-2] * 0.225 * 255
    assert float((diff - 10).abs().mean()) < 0.5
    _, Kp = augment_snippet(imgs, K0, None)
    np.testing.assert_allclose(Kp.numpy(), K0.astype(np.float32))
    ds = SnippetDataset([CallableSource(lambda i: (imgs[i % 3], K0), 5)], augment=AugmentConfig(), seed=1)
    torch.testing.assert_close(ds[(0, 2, 5)]["tgt"], ds[(0, 2, 5)]["tgt"])
    assert not torch.equal(ds[(0, 2, 5)]["K"], ds[(0, 2, 6)]["K"])  # another draw, another crop


def test_epoch_sampler_order_skip_and_ranks():
    s = EpochSampler(10, batch_size=3, batches=5, seed=4)
    s.set_epoch(2)
    draws = list(s)
    assert len(draws) == 15 == len(s)
    assert all(e == 2 for _, e, _ in draws) and [p for _, _, p in draws] == list(range(15))
    idx = [i for i, _, _ in draws]
    assert sorted(idx[:10]) == list(range(10))  # a full permutation first
    again = EpochSampler(10, 3, 5, seed=4)
    again.set_epoch(2)
    assert list(again) == draws
    again.set_epoch(3)
    assert [i for i, _, _ in again] != idx
    s.set_start(2)
    assert list(s) == draws[6:] and len(s) == 9
    # Two ranks split every epoch's draws between them.
    r0, r1 = EpochSampler(10, 3, 5, 4, rank=0, world_size=2), EpochSampler(10, 3, 5, 4, rank=1, world_size=2)
    for r in (r0, r1):
        r.set_epoch(2)
    p0, p1 = {p for _, _, p in r0}, {p for _, _, p in r1}
    assert not p0 & p1 and p0 | p1 == set(range(30))
    assert EpochSampler(10, 3, 0).batches == 3  # one pass
    with pytest.raises(FrontendError, match="fewer than one batch"):
        EpochSampler(2, 3, 0)


def write_prepared(root, scenes=("a_02", "b_02"), n=4, with_depth=False):
    for s in scenes:
        d = root / s
        d.mkdir(parents=True)
        np.savetxt(d / "cam.txt", K0)
        for i in range(n):
            img = np.clip(render(K0) + 20 * i, 0, 255).astype(np.uint8)
            cv2.imwrite(str(d / f"{i:010d}.jpg"), img[:, :, ::-1])
            if with_depth:
                np.save(d / f"{i:010d}.npy", np.full((H, W), 5.0, np.float32))
    (root / "train.txt").write_text(scenes[0] + "\n")
    (root / "val.txt").write_text("\n".join(scenes[1:]) + "\n\n")


def test_prepared_format(tmp_path):
    write_prepared(tmp_path, with_depth=True)
    train = prepared_sources(tmp_path, "train")
    val = prepared_sources(tmp_path, "val")
    assert [s.name for s in train] == ["a_02"] and [s.name for s in val] == ["b_02"]
    image, K, depth = frame_parts(train[0][1])
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    np.testing.assert_allclose(K, K0)
    assert float(depth.mean()) == 5.0
    ref = np.clip(render(K0) + 20, 0, 255)
    assert np.abs(image.astype(float) - ref).mean() < 3  # jpg round trip, RGB order kept
    ds = SnippetDataset(train)
    assert len(ds) == 2


def test_prepared_format_errors(tmp_path):
    with pytest.raises(FrontendError, match="train.txt"):
        prepared_sources(tmp_path, "train")
    (tmp_path / "s").mkdir()
    with pytest.raises(FrontendError, match="cam.txt"):
        PreparedScene(tmp_path / "s")
    (tmp_path / "s" / "cam.txt").write_text("1 2 3\n")
    with pytest.raises(FrontendError, match="9"):
        PreparedScene(tmp_path / "s")


def test_rotation_priors_follow_the_augmentation():
    """The epipolar rotation of each (target, reference) pair comes with the snippet, computed on
    the augmented frames: a flip mirrors it (yaw and roll change sign), a crop keeps it."""
    from street_scene import render_street

    from frontend.align import se3_exp
    from frontend.epipolar import EpipolarConfig

    Ks = np.array([[200.0, 0.0, 159.5], [0.0, 200.0, 47.5], [0.0, 0.0, 1.0]])
    # the camera moves 1 m forward per frame, turning 1 degree left (yaw) and pitching 0.3 degrees
    step = se3_exp(np.r_[0.05, 0.0, 1.0, np.radians([0.3, 1.0, 0.0])])
    poses = [np.linalg.matrix_power(step, i) for i in range(3)]
    frames = [render_street(T, Ks, 320, 96)[0] for T in poses]
    src = CallableSource(lambda i: SimpleNamespace(image=frames[i], K=Ks), 3, "street")

    def truth(j: int) -> np.ndarray:  # rotation of T_ref_tgt, target frame 1
        return (np.linalg.inv(poses[j]) @ poses[1])[:3, :3]

    plain = SnippetDataset([src], augment=None, rotation_prior=EpipolarConfig(chain=False))
    item = plain[0]
    assert item["rot_prior"].shape == (2, 3, 3) and item["rot_valid"].tolist() == [1.0, 1.0]
    for k, j in enumerate((0, 2)):
        err = cv2.Rodrigues(item["rot_prior"][k].double().numpy().T @ truth(j))[0]
        assert np.degrees(np.linalg.norm(err)) < 0.05
    mirror = np.diag([-1.0, 1.0, 1.0])
    seen = set()
    for flip, crop in ((True, False), (False, True)):
        aug = SnippetDataset([src], augment=AugmentConfig(flip=flip, scale_crop=crop),
                             rotation_prior=EpipolarConfig(chain=False))
        for seed in range(6):
            it = aug[(0, seed, 0)]
            is_flip = flip and torch.equal(it["tgt"], torch.flip(item["tgt"], [2]))
            seen.add((flip, is_flip))
            for k, j in enumerate((0, 2)):
                want = mirror @ truth(j) @ mirror if is_flip else truth(j)
                err = cv2.Rodrigues(it["rot_prior"][k].double().numpy().T @ want)[0]
                assert np.degrees(np.linalg.norm(err)) < 0.1, (flip, crop, seed, k)
    assert seen == {(True, True), (True, False), (False, False)}  # flipped, unflipped and cropped draws
    # a frame repeated (no motion): no prior, identity in its place
    still = CallableSource(lambda i: SimpleNamespace(image=frames[0], K=Ks), 3, "still")
    it = SnippetDataset([still], rotation_prior=EpipolarConfig(chain=False))[0]
    assert it["rot_valid"].tolist() == [0.0, 0.0]
    torch.testing.assert_close(it["rot_prior"], torch.eye(3).expand(2, 3, 3))
