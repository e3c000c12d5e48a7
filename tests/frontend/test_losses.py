"""Tests of frontend.losses: the paper's losses on analytic scenes, and equality with the
formulas of the SC-SfMLearner release (re-implemented independently below)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from frontend import losses as L
from frontend.errors import FrontendError
from frontend.geometry import invert_transform, mat2pose_vec, pose_vec2mat

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

# ------------------------------------------------------------------------------------------
# An analytic textured scene: a slanted plane with a smooth colour texture, ray-cast exactly.
# ------------------------------------------------------------------------------------------

PLANE_N = np.array([-0.25, -0.15, 1.0])  # plane n . X = PLANE_H in world coordinates
PLANE_H = 8.0


def rot_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def make_pose(t, angles=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot_xyz(*angles)
    T[:3, 3] = t
    return T


def texture(X: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] of world points ``X`` (..., 3): a few smooth sinusoids per channel."""
    x, y = X[..., 0], X[..., 1]
    chans = []
    for k, (a, b, p) in enumerate([(2.3, 1.7, 0.0), (1.9, 2.6, 1.0), (3.1, 1.2, 2.0)]):
        c = 0.5 + 0.22 * np.sin(a * x + p) * np.cos(b * y - p) + 0.18 * np.sin(0.8 * x + 1.3 * y + k)
        chans.append(c)
    return np.clip(np.stack(chans, -1), 0.0, 1.0)


def render_plane(T_world_cam: np.ndarray, K: np.ndarray, H: int, W: int):
    """(image (H, W, 3) float in [0, 1], depth (H, W)) of the plane seen by a camera."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1 in camera
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d_world = rays @ R.T
    t = (PLANE_H - PLANE_N @ c) / (d_world @ PLANE_N)
    X = c + t[..., None] * d_world
    return texture(X), t


def normalise(img01: np.ndarray, dtype=torch.float64) -> torch.Tensor:
    """(H, W, 3) in [0, 1] -> (1, 3, H, W) network input (x - 0.45) / 0.225."""
    return ((torch.as_tensor(img01, dtype=dtype).permute(2, 0, 1)[None] - 0.45) / 0.225)


def K_for(W: int, H: int) -> np.ndarray:
    return np.array([[0.9 * W, 0.0, W / 2 - 0.3], [0.0, 0.9 * W, H / 2 + 0.2], [0.0, 0.0, 1.0]])


def plane_pair(H=48, W=80, T_world_ref=None, dtype=torch.float64):
    """Target at the origin and one reference camera: tensors of images, depths, pose, K."""
    K = K_for(W, H)
    T_world_tgt = np.eye(4)
    if T_world_ref is None:
        T_world_ref = make_pose([0.25, -0.05, 0.45], (0.01, -0.02, 0.005))
    img_t, d_t = render_plane(T_world_tgt, K, H, W)
    img_r, d_r = render_plane(T_world_ref, K, H, W)
    T_ref_tgt = np.linalg.inv(T_world_ref) @ T_world_tgt
    as_t = lambda a: torch.as_tensor(a, dtype=dtype)
    return dict(
        tgt=normalise(img_t, dtype), ref=normalise(img_r, dtype),
        d_tgt=as_t(d_t)[None, None], d_ref=as_t(d_r)[None, None],
        T_ref_tgt=as_t(T_ref_tgt)[None], K=as_t(K)[None],
    )


# ------------------------------------------------------------------------------------------
# Reference: the release's published formulas, written out independently from pose vectors.
# ------------------------------------------------------------------------------------------


def ref_rotation(angles: torch.Tensor) -> torch.Tensor:
    """R = Rx @ Ry @ Rz as three explicit matrix products."""
    B = angles.shape[0]
    out = []
    for a in angles:
        rx, ry, rz = a
        one, zero = torch.ones_like(rx), torch.zeros_like(rx)
        Rx = torch.stack([one, zero, zero, zero, rx.cos(), -rx.sin(), zero, rx.sin(), rx.cos()]).view(3, 3)
        Ry = torch.stack([ry.cos(), zero, ry.sin(), zero, one, zero, -ry.sin(), zero, ry.cos()]).view(3, 3)
        Rz = torch.stack([rz.cos(), -rz.sin(), zero, rz.sin(), rz.cos(), zero, zero, zero, one]).view(3, 3)
        out.append(Rx @ Ry @ Rz)
    return torch.stack(out).view(B, 3, 3)


def ref_warp(img, depth, ref_depth, vec, K, padding_mode):
    """The release's inverse warp (pose vector from target to source)."""
    b, _, h, w = img.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=img.dtype), torch.arange(w, dtype=img.dtype), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)]).view(1, 3, -1)
    cam = (torch.inverse(K) @ pix) * depth.view(b, 1, -1)
    P = K @ torch.cat([ref_rotation(vec[:, 3:]), vec[:, :3, None]], dim=2)
    pc = P[:, :, :3] @ cam + P[:, :, 3:]
    Z = pc[:, 2].clamp(min=1e-3)
    xn = 2 * (pc[:, 0] / Z) / (w - 1) - 1
    yn = 2 * (pc[:, 1] / Z) / (h - 1) - 1
    if padding_mode == "zeros":
        xn = torch.where((xn > 1) | (xn < -1), torch.full_like(xn, 2.0), xn)
        yn = torch.where((yn > 1) | (yn < -1), torch.full_like(yn, 2.0), yn)
    grid = torch.stack([xn, yn], dim=2).view(b, h, w, 2)
    warped = F.grid_sample(img, grid, padding_mode=padding_mode, align_corners=False)
    valid = (grid.abs().max(dim=-1)[0] <= 1).unsqueeze(1).to(img.dtype)
    projected = F.grid_sample(ref_depth, grid, padding_mode=padding_mode, align_corners=False)
    return warped, valid, projected, Z.view(b, 1, h, w)


def ref_ssim_loss(x, y):
    x, y = F.pad(x, [1] * 4, mode="reflect"), F.pad(y, [1] * 4, mode="reflect")
    pool = lambda t: F.avg_pool2d(t, 3, 1)
    mx, my = pool(x), pool(y)
    sx, sy, sxy = pool(x**2) - mx**2, pool(y**2) - my**2, pool(x * y) - mx * my
    n = (2 * mx * my + 0.01**2) * (2 * sxy + 0.03**2)
    d = (mx**2 + my**2 + 0.01**2) * (sx + sy + 0.03**2)
    return torch.clamp((1 - n / d) / 2, 0, 1)


def ref_mean_on_mask(diff, valid):
    m = valid.expand_as(diff)
    return (diff * m).sum() / m.sum() if m.sum() > 10000 else torch.zeros((), dtype=diff.dtype)


def ref_pairwise(tgt, ref, d_t, d_r, vec, K, ssim, mask, auto, padding):
    warped, valid, projected, computed = ref_warp(ref, d_t, d_r, vec, K, padding)
    diff = (tgt - warped).abs().clamp(0, 1)
    ddiff = ((computed - projected).abs() / (computed + projected)).clamp(0, 1)
    if auto:
        valid = (diff.mean(1, True) < (tgt - ref).abs().mean(1, True)).to(diff.dtype) * valid
    if ssim:
        diff = 0.15 * diff + 0.85 * ref_ssim_loss(tgt, warped)
    if mask:
        diff = diff * (1 - ddiff)
    return ref_mean_on_mask(diff, valid), ref_mean_on_mask(ddiff, valid)


def ref_photo_geometry(tgt, refs, K, d_t, d_refs, vecs, vecs_inv, max_scales, ssim, mask, auto, padding):
    photo = geo = 0
    h, w = tgt.shape[-2:]
    for ref, d_r, vec, vec_inv in zip(refs, d_refs, vecs, vecs_inv):
        for s in range(min(len(d_t), max_scales)):
            dt = d_t[s] if s == 0 else F.interpolate(d_t[s], (h, w), mode="nearest")
            dr = d_r[s] if s == 0 else F.interpolate(d_r[s], (h, w), mode="nearest")
            p1, g1 = ref_pairwise(tgt, ref, dt, dr, vec, K, ssim, mask, auto, padding)
            p2, g2 = ref_pairwise(ref, tgt, dr, dt, vec_inv, K, ssim, mask, auto, padding)
            photo, geo = photo + p1 + p2, geo + g1 + g2
    return photo, geo


def ref_smooth(d_t, tgt, d_refs, refs):
    def one(disp, img):
        disp = disp / (disp.mean(2, True).mean(3, True) + 1e-7)
        gx = (disp[:, :, :, :-1] - disp[:, :, :, 1:]).abs() * torch.exp(
            -(img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, True))
        gy = (disp[:, :, :-1, :] - disp[:, :, 1:, :]).abs() * torch.exp(
            -(img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, True))
        return gx.mean() + gy.mean()

    total = one(d_t[0], tgt)
    for d_r, img in zip(d_refs, refs):
        total = total + one(d_r[0], img)
    return total


def snippet_batch(dtype=torch.float64, B=4, H=48, W=80, seed=0):
    """A batch of 3-frame snippets of the plane with noisy depths and poses (non-trivial losses).

    Returns images, K, depth pyramids (3 scales) and pose vectors tgt->ref and ref->tgt.
    """
    rng = np.random.default_rng(seed)
    K = K_for(W, H)
    tgts, refs, dts, drs, vecs, vecs_inv = [], [[], []], [], [[], []], [[], []], [[], []]
    for _ in range(B):
        T_world_tgt = make_pose(rng.normal(0, 0.2, 3), rng.normal(0, 0.02, 3))
        img_t, d_t = render_plane(T_world_tgt, K, H, W)
        tgts.append(normalise(img_t, dtype))
        dts.append(d_t * np.exp(rng.normal(0, 0.05, d_t.shape)))
        for r, sign in enumerate((-1, 1)):
            T_world_ref = T_world_tgt @ make_pose(sign * np.array([0.2, 0.03, 0.5]) + rng.normal(0, 0.05, 3),
                                                  sign * np.array([0.01, 0.02, 0.0]) + rng.normal(0, 0.005, 3))
            img_r, d_r = render_plane(T_world_ref, K, H, W)
            refs[r].append(normalise(img_r, dtype))
            drs[r].append(d_r * np.exp(rng.normal(0, 0.05, d_r.shape)))
            T = torch.as_tensor(np.linalg.inv(T_world_ref) @ T_world_tgt, dtype=dtype)[None]
            noise = torch.as_tensor(rng.normal(0, 0.01, (2, 6)), dtype=dtype)
            vecs[r].append(mat2pose_vec(T)[0] + noise[0])
            vecs_inv[r].append(mat2pose_vec(invert_transform(T))[0] + noise[1])

    def pyramid(ds):
        d = torch.as_tensor(np.stack(ds), dtype=dtype)[:, None]
        return [d, F.avg_pool2d(d, 2), F.avg_pool2d(d, 4)]

    return dict(
        tgt=torch.cat(tgts), refs=[torch.cat(r) for r in refs],
        K=torch.as_tensor(K, dtype=dtype).expand(B, 3, 3).clone(),
        d_t=pyramid(dts), d_refs=[pyramid(d) for d in drs],
        vecs=[torch.stack(v) for v in vecs], vecs_inv=[torch.stack(v) for v in vecs_inv],
    )


# ------------------------------------------------------------------------------------------
# Equality with the release
# ------------------------------------------------------------------------------------------

# Every combination of (ssim, mask, auto-mask) at one scale; two of them at three scales.
SWITCHES = [(*sw, 1) for sw in itertools.product([True, False], repeat=3)]
SWITCHES += [(True, True, True, 3), (False, True, False, 3)]


@pytest.fixture(scope="module")
def batch64():
    return snippet_batch(torch.float64)


@pytest.mark.parametrize("ssim, mask, auto, num_scales", SWITCHES)
def test_photo_and_geometry_equal_release_float64(batch64, ssim, mask, auto, num_scales):
    b = batch64
    cfg = L.LossConfig(with_ssim=ssim, with_mask=mask, with_auto_mask=auto, num_scales=num_scales)
    ours = L.photo_and_geometry_loss(
        b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"],
        [pose_vec2mat(v) for v in b["vecs"]], [pose_vec2mat(v) for v in b["vecs_inv"]], cfg,
    )
    theirs = ref_photo_geometry(b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"], b["vecs"],
                                b["vecs_inv"], num_scales, ssim, mask, auto, "zeros")
    # Non-trivial values: the masked means were above the release's 10000-element threshold.
    assert float(theirs[0]) > 0.05 and float(theirs[1]) > 0.01
    torch.testing.assert_close(ours[0], theirs[0], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(ours[1], theirs[1], rtol=1e-10, atol=1e-12)


def test_border_padding_equal_release(batch64):
    b = batch64
    cfg = L.LossConfig(padding_mode="border")
    ours = L.photo_and_geometry_loss(
        b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"],
        [pose_vec2mat(v) for v in b["vecs"]], [pose_vec2mat(v) for v in b["vecs_inv"]], cfg,
    )
    theirs = ref_photo_geometry(b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"], b["vecs"],
                                b["vecs_inv"], 1, True, True, True, "border")
    torch.testing.assert_close(ours[0], theirs[0], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(ours[1], theirs[1], rtol=1e-10, atol=1e-12)


def test_float32_equal_release_and_smoothness(batch64):
    b = snippet_batch(torch.float32, seed=1)
    poses = [pose_vec2mat(v) for v in b["vecs"]]
    poses_inv = [pose_vec2mat(v) for v in b["vecs_inv"]]
    terms = L.sc_depth_loss(b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"], poses, poses_inv)
    photo, geo = ref_photo_geometry(b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"], b["vecs"],
                                    b["vecs_inv"], 1, True, True, True, "zeros")
    smooth = ref_smooth(b["d_t"], b["tgt"], b["d_refs"], b["refs"])
    torch.testing.assert_close(terms.photo, photo, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(terms.geometry, geo, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(terms.smooth, smooth, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(terms.total, photo + 0.1 * smooth + 0.5 * geo, rtol=1e-5, atol=1e-7)
    assert float(smooth) > 1e-3


def test_smoothness_equals_release_float64(batch64):
    b = batch64
    ours = L.smooth_loss(b["d_t"], b["tgt"], b["d_refs"], b["refs"])
    torch.testing.assert_close(ours, ref_smooth(b["d_t"], b["tgt"], b["d_refs"], b["refs"]),
                               rtol=1e-12, atol=1e-14)


def test_ablation_switches_change_the_total(batch64):
    b = batch64
    poses = [pose_vec2mat(v) for v in b["vecs"]]
    poses_inv = [pose_vec2mat(v) for v in b["vecs_inv"]]
    args = (b["tgt"], b["refs"], b["K"], b["d_t"], b["d_refs"], poses, poses_inv)
    full = L.sc_depth_loss(*args)
    no_gc = L.sc_depth_loss(*args, cfg=L.LossConfig(with_gc=False))
    torch.testing.assert_close(no_gc.total, full.photo + 0.1 * full.smooth)
    torch.testing.assert_close(no_gc.geometry, full.geometry)
    no_mask = L.sc_depth_loss(*args, cfg=L.LossConfig(with_mask=False))
    assert float(no_mask.photo) > float(full.photo)  # M <= 1 only lowers the weighted error
    three = L.sc_depth_loss(*args, cfg=L.LossConfig(num_scales=3))
    assert float(three.photo) > float(full.photo) * 1.5  # three scales add three sums


# ------------------------------------------------------------------------------------------
# Behaviour on analytic scenes
# ------------------------------------------------------------------------------------------


def interior_mean(out) -> float:
    """Mean per-pixel photometric error over valid pixels at least 2 pixels from invalid ones
    (SSIM windows at the edge of the valid region see the warp's zero padding)."""
    inner = -F.max_pool2d(-out.valid_mask, 5, 1, 2)
    return float((out.photo_map.mean(1, keepdim=True) * inner).sum() / inner.sum())


@pytest.mark.parametrize("convention, bound, geo_bound", [("exact", 0.003, 1e-3), ("release", 0.05, 0.01)])
def test_photometric_near_zero_with_true_depth_and_pose(convention, bound, geo_bound):
    p = plane_pair()
    cfg = L.LossConfig(min_valid=0, with_auto_mask=False, grid_convention=convention)
    good = L.pairwise_loss(p["tgt"], p["ref"], p["d_tgt"], p["d_ref"], p["T_ref_tgt"], p["K"], cfg)
    assert float(good.valid_mask.mean()) > 0.7
    assert interior_mean(good) < bound
    assert float(good.photo) < 0.07
    assert float(good.geometry) < geo_bound
    # A wrong translation (twice the true one) or a wrong depth scale is clearly worse.
    T_bad = p["T_ref_tgt"].clone()
    T_bad[:, :3, 3] *= 2.0
    bad = L.pairwise_loss(p["tgt"], p["ref"], p["d_tgt"], p["d_ref"], T_bad, p["K"], cfg)
    assert interior_mean(bad) > 4 * interior_mean(good) and float(bad.photo) > 0.15
    scaled = L.pairwise_loss(p["tgt"], p["ref"], 0.6 * p["d_tgt"], p["d_ref"], p["T_ref_tgt"], p["K"], cfg)
    assert interior_mean(scaled) > 4 * interior_mean(good) and float(scaled.photo) > 0.12


def test_geometry_loss_zero_when_consistent_and_grows_with_rescaling():
    p = plane_pair()
    cfg = L.LossConfig(min_valid=0, grid_convention="exact")
    values = []
    for s in (1.0, 1.1, 1.3, 2.0):
        out = L.pairwise_loss(p["tgt"], p["ref"], p["d_tgt"], s * p["d_ref"], p["T_ref_tgt"], p["K"], cfg)
        values.append(float(out.geometry))
    assert values[0] < 1e-3
    assert all(b > a for a, b in zip(values, values[1:]))
    # A pure rescaling by s gives D_diff ~ (s - 1) / (s + 1) everywhere.
    assert values[-1] == pytest.approx(1.0 / 3.0, abs=0.02)
    # Scaling both depths and the translation together keeps them consistent (scale ambiguity).
    T = p["T_ref_tgt"].clone()
    T[:, :3, 3] *= 3.0
    out = L.pairwise_loss(p["tgt"], p["ref"], 3 * p["d_tgt"], 3 * p["d_ref"], T, p["K"], cfg)
    assert float(out.geometry) < 1e-3


def test_self_discovered_mask_flags_inconsistent_region():
    p = plane_pair()
    d_ref = p["d_ref"].clone()
    d_ref[..., 10:30, 20:50] *= 0.3  # an "object" in the reference that the target depth disagrees with
    out = L.pairwise_loss(p["tgt"], p["ref"], p["d_tgt"], d_ref, p["T_ref_tgt"], p["K"],
                          L.LossConfig(min_valid=0, grid_convention="exact"))
    low = (out.weight_mask < 0.5) & (out.valid_mask > 0)
    assert 300 < int(low.sum()) < 900  # the 600-pixel region, moved by the warp
    torch.testing.assert_close(out.weight_mask, 1 - out.depth_diff)


def test_auto_mask_drops_pixels_of_a_static_pair():
    p = plane_pair(T_world_ref=np.eye(4))
    # Identical frames: the identity error is 0 so no pixel is "better explained" by the warp.
    out = L.pairwise_loss(p["tgt"], p["tgt"], p["d_tgt"], p["d_tgt"], p["T_ref_tgt"], p["K"],
                          L.LossConfig(min_valid=0))
    assert float(out.valid_mask.sum()) == 0.0
    assert float(out.photo) == 0.0


def test_gradients_finite_and_nonzero():
    b = snippet_batch(torch.float32, B=2, H=32, W=48, seed=3)
    d_t = [d.clone().requires_grad_(True) for d in b["d_t"]]
    d_refs = [[d.clone().requires_grad_(True) for d in ds] for ds in b["d_refs"]]
    vecs = [v.clone().requires_grad_(True) for v in b["vecs"]]
    vecs_inv = [v.clone().requires_grad_(True) for v in b["vecs_inv"]]
    terms = L.sc_depth_loss(b["tgt"], b["refs"], b["K"], d_t, d_refs,
                            [pose_vec2mat(v) for v in vecs], [pose_vec2mat(v) for v in vecs_inv],
                            L.LossConfig(min_valid=0, num_scales=3))
    terms.total.backward()
    for t in [d_t[0], d_t[2], d_refs[0][0], d_refs[1][1], *vecs, *vecs_inv]:
        assert t.grad is not None and torch.isfinite(t.grad).all()
        assert float(t.grad.abs().sum()) > 0


def test_mean_on_mask_threshold_and_graph():
    x = torch.rand(1, 3, 10, 10, requires_grad=True)
    mask = torch.zeros(1, 1, 10, 10)
    mask[..., :5, :] = 1
    val = L.mean_on_mask(x, mask, min_valid=100)  # 150 expanded elements > 100
    torch.testing.assert_close(val, x[..., :5, :].mean())
    zero = L.mean_on_mask(x, mask, min_valid=150)  # not strictly more than 150
    assert float(zero.detach()) == 0.0
    zero.backward()  # still part of the graph
    assert torch.all(x.grad == 0)


def test_ssim_dissimilarity_known_values():
    x = torch.rand(2, 3, 12, 16, dtype=torch.float64)
    assert float(L.ssim_dissimilarity(x, x).abs().max()) < 1e-12
    # Constant images a and b: SSIM = (2ab + C1) / (a^2 + b^2 + C1).
    a, b = 0.3, 0.7
    out = L.ssim_dissimilarity(torch.full((1, 1, 5, 5), a, dtype=torch.float64),
                               torch.full((1, 1, 5, 5), b, dtype=torch.float64))
    expect = (1 - (2 * a * b + 1e-4) / (a * a + b * b + 1e-4)) / 2
    torch.testing.assert_close(out, torch.full_like(out, expect))
    y = (1 - x).clone()  # anti-correlated: large dissimilarity
    assert float(L.ssim_dissimilarity(x, y).mean()) > 0.4


def test_smoothness_is_scale_invariant_and_edge_aware():
    img = torch.zeros(1, 3, 16, 16)
    depth = torch.ones(1, 1, 16, 16)
    assert float(L.edge_aware_smoothness(depth, img)) == 0.0
    depth[..., 8:, :] = 2.0  # a depth step between rows 7 and 8
    flat = L.edge_aware_smoothness(depth, img)
    torch.testing.assert_close(L.edge_aware_smoothness(5 * depth, img), flat)
    img_edge = img.clone()
    img_edge[..., 8:, :] = 3.0  # an image edge at the same place discounts the depth step
    assert float(L.edge_aware_smoothness(depth, img_edge)) < 0.1 * float(flat)


def test_bad_inputs_raise():
    with pytest.raises(FrontendError, match="num_scales"):
        L.LossConfig(num_scales=0)
    with pytest.raises(FrontendError, match="padding_mode"):
        L.LossConfig(padding_mode="wrap")
    p = plane_pair(H=16, W=20)
    with pytest.raises(FrontendError, match="one entry per reference"):
        L.photo_and_geometry_loss(p["tgt"], [p["ref"]], p["K"], p["d_tgt"], [], [p["T_ref_tgt"]], [p["T_ref_tgt"]])


# ------------------------------------------------------------------------------------------
# The epipolar rotation prior (not one of the paper's terms; off by default)
# ------------------------------------------------------------------------------------------


def _batch_poses(angles_list):
    """(B, 4, 4) transforms with the given Euler angles (translation 1 m forward)."""
    vec = torch.tensor([[0.0, 0.0, -1.0, *a] for a in angles_list], dtype=torch.float64)
    return pose_vec2mat(vec)


def test_rotation_prior_loss_zero_at_the_prior_and_the_small_angle_error_elsewhere():
    angles = [(0.01, -0.02, 0.003), (0.0, 0.015, -0.004)]
    T = _batch_poses(angles)
    prior = T[:, :3, :3].unsqueeze(1).clone()  # (B, 1, 3, 3)
    valid = torch.ones(2, 1, dtype=torch.float64)
    zero = L.rotation_prior_loss([T], [invert_transform(T)], prior, valid)
    assert float(zero) < 1e-12
    # a yaw error of 0.01 rad in the forward pose only: mean over the 2 x 2 directions = sin(0.01) / 2
    off = pose_vec2mat(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.01, 0.0]], dtype=torch.float64))
    T_bad = T @ off
    loss = L.rotation_prior_loss([T_bad], [invert_transform(T)], prior, valid)
    assert float(loss) == pytest.approx(math.sin(0.01) / 2, rel=1e-3)
    # in both directions: the inverse pose's error is the same turn about the axis seen through
    # the prior (P off^T P^T), whose L1 norm is that of the rotated yaw axis
    loss2 = L.rotation_prior_loss([T_bad], [invert_transform(T_bad)], prior, valid)
    axes = prior[:, 0, :, 1]  # P @ e_y per batch item
    expected = math.sin(0.01) * (1.0 + float(axes.abs().sum(dim=1).mean())) / 2
    assert float(loss2) == pytest.approx(expected, rel=1e-4)
    assert float(loss2) > float(loss)
    # a pair without a prior plays no part; with none at all the loss is 0
    valid_one = torch.tensor([[1.0], [0.0]], dtype=torch.float64)
    T_mixed = torch.stack([T[0], T_bad[1]])
    assert float(L.rotation_prior_loss([T_mixed], [invert_transform(T_mixed)], prior, valid_one)) < 1e-12
    none = L.rotation_prior_loss([T_bad], [invert_transform(T_bad)], prior, torch.zeros(2, 1, dtype=torch.float64))
    assert float(none) == 0.0


def test_rotation_prior_loss_gradient_pulls_towards_the_prior_and_bad_shapes_raise():
    prior = _batch_poses([(0.0, 0.02, 0.0)])[:, :3, :3].unsqueeze(1)
    vec = torch.tensor([[0.0, 0.0, -1.0, 0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    vec_inv = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    loss = L.rotation_prior_loss([pose_vec2mat(vec)], [pose_vec2mat(vec_inv)], prior, torch.ones(1, 1))
    loss.backward()
    assert torch.isfinite(vec.grad).all() and torch.isfinite(vec_inv.grad).all()
    assert vec.grad[0, 4] < 0 < vec_inv.grad[0, 4]  # forward yaw up towards +0.02, inverse down
    assert torch.all(vec.grad[0, :3] == 0)  # translations untouched
    T = _batch_poses([(0.0, 0.0, 0.0)])
    with pytest.raises(FrontendError, match="rotation_prior_loss: expected prior"):
        L.rotation_prior_loss([T], [T], prior[:, :, :2], torch.ones(1, 1))
    with pytest.raises(FrontendError, match="inverse poses"):
        L.rotation_prior_loss([T], [], prior, torch.ones(1, 1))
    with pytest.raises(FrontendError, match="rotation_weight"):
        L.LossConfig(rotation_weight=-1.0)


def test_with_prior_rotations_swaps_rotations_only_where_a_prior_exists():
    T = _batch_poses([(0.01, 0.02, 0.0), (0.0, -0.01, 0.005)])
    T[:, :3, 3] = torch.tensor([[0.1, 0.0, -1.0], [0.0, 0.2, -0.9]], dtype=torch.float64)
    T_inv = invert_transform(T)
    prior = _batch_poses([(0.0, 0.03, 0.0), (0.0, 0.0, 0.0)])[:, :3, :3].unsqueeze(1)
    valid = torch.tensor([[1.0], [0.0]], dtype=torch.float64)
    before, before_inv = T.clone(), T_inv.clone()
    (out,), (out_inv,) = L.with_prior_rotations([T], [T_inv], prior, valid)
    assert torch.equal(T, before) and torch.equal(T_inv, before_inv)  # the inputs are not modified
    torch.testing.assert_close(out[0, :3, :3], prior[0, 0])
    torch.testing.assert_close(out_inv[0, :3, :3], prior[0, 0].T)
    torch.testing.assert_close(out[:, :3, 3], T[:, :3, 3])  # translations kept
    torch.testing.assert_close(out_inv[:, :3, 3], T_inv[:, :3, 3])
    torch.testing.assert_close(out[1], T[1])  # no prior: PoseNet's pose as it was
    torch.testing.assert_close(out_inv[1], T_inv[1])
