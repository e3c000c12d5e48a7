"""Tests of frontend.geometry: known values, round trips, gradients and warps of analytic scenes."""

from __future__ import annotations

import math
import os

import cv2
import numpy as np
import pytest
import torch

from frontend import geometry as g
from frontend.errors import FrontendError

K_NP = np.array([[120.0, 0.0, 63.3], [0.0, 110.0, 37.8], [0.0, 0.0, 1.0]])


def batch_K(B: int = 1, dtype=torch.float64, K: np.ndarray = K_NP) -> torch.Tensor:
    return torch.as_tensor(K, dtype=dtype).expand(B, 3, 3).clone()


def gaussian_blob(h: int, w: int, u0: float, v0: float, sigma: float) -> np.ndarray:
    """Float image of a Gaussian centred at pixel coordinates (u0, v0) (OpenCV convention)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * sigma**2))


def centroid(img: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroid (u, v) of a non-negative image."""
    v, u = np.mgrid[0 : img.shape[0], 0 : img.shape[1]].astype(np.float64)
    s = img.sum()
    return np.array([(u * img).sum() / s, (v * img).sum() / s])


def project_np(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    p = K @ X
    return p[:2] / p[2]


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# ------------------------------------------------------------------------------------------
# Intrinsics
# ------------------------------------------------------------------------------------------


def test_scale_intrinsics_known_values_numpy():
    K = np.array([[100, 0, 50], [0, 80, 40], [0, 0, 1]], dtype=np.int64)
    out = g.scale_intrinsics(K, 0.5, 0.25)
    assert out.dtype == np.float64
    np.testing.assert_allclose(
        out, [[50.0, 0.0, 24.75], [0.0, 20.0, 9.625], [0.0, 0.0, 1.0]], rtol=0, atol=1e-12
    )
    assert K[0, 2] == 50  # input untouched


def test_scale_intrinsics_returns_copy():
    K = K_NP.copy()
    out = g.scale_intrinsics(K, 1.0, 1.0)
    np.testing.assert_array_equal(out, K)
    out[0, 0] = -1.0
    assert K[0, 0] == K_NP[0, 0]


def test_resize_intrinsics_matches_cv2_resize():
    """A blob drawn at a projected point lands where the resized K projects it."""
    h, w = 120, 200
    X = np.array([0.13, -0.07, 1.9])
    u0, v0 = project_np(K_NP, X)
    img = gaussian_blob(h, w, u0, v0, sigma=3.0).astype(np.float32)
    for dst_wh in [(130, 70), (320, 190)]:
        resized = cv2.resize(img, dst_wh, interpolation=cv2.INTER_LINEAR)
        K2 = g.resize_intrinsics(K_NP, (w, h), dst_wh)
        expected = project_np(K2, X)
        np.testing.assert_allclose(centroid(resized.astype(np.float64)), expected, atol=0.03)
        # The naive convention (cx * s) is measurably wrong here, so the check has teeth.
        sx = dst_wh[0] / w
        assert abs(K_NP[0, 2] * sx - K2[0, 2]) > 0.1


def test_resize_intrinsics_torch_matches_interpolate_and_numpy():
    h, w = 120, 200
    X = np.array([-0.2, 0.05, 2.3])
    u0, v0 = project_np(K_NP, X)
    img = torch.from_numpy(gaussian_blob(h, w, u0, v0, sigma=3.0))[None, None]
    dst_w, dst_h = 150, 84
    resized = torch.nn.functional.interpolate(
        img, size=(dst_h, dst_w), mode="bilinear", align_corners=False
    )
    K_t = batch_K(2, torch.float32)
    K2 = g.resize_intrinsics(K_t, (w, h), (dst_w, dst_h))
    assert K2.dtype == torch.float32 and K2.shape == (2, 3, 3)
    np.testing.assert_allclose(
        K2[0].double().numpy(), g.resize_intrinsics(K_NP, (w, h), (dst_w, dst_h)), atol=1e-4
    )
    expected = project_np(K2[1].double().numpy(), X)
    np.testing.assert_allclose(centroid(resized[0, 0].numpy()), expected, atol=0.03)


def test_scale_intrinsics_torch_per_batch_factors_and_grad():
    K = batch_K(2).requires_grad_(True)
    out = g.scale_intrinsics(K, torch.tensor([0.5, 2.0], dtype=torch.float64), 1.0)
    assert out[0, 0, 0].item() == pytest.approx(60.0)
    assert out[1, 0, 0].item() == pytest.approx(240.0)
    assert out[1, 0, 2].item() == pytest.approx((63.3 + 0.5) * 2.0 - 0.5)
    assert out[1, 1, 1].item() == pytest.approx(110.0)
    out.sum().backward()
    assert K.grad is not None and K.grad[1, 0, 0].item() == pytest.approx(2.0)


def test_crop_intrinsics_matches_cropped_image():
    h, w = 120, 200
    X = np.array([0.1, 0.02, 2.0])
    img = gaussian_blob(h, w, *project_np(K_NP, X), sigma=2.5)
    x0, y0 = 37, 21
    crop = img[y0 : y0 + 80, x0 : x0 + 120]
    Kc = g.crop_intrinsics(K_NP, x0, y0)
    np.testing.assert_allclose(centroid(crop), project_np(Kc, X), atol=1e-3)
    Kt = g.crop_intrinsics(batch_K(1, torch.float32), x0, y0)
    np.testing.assert_allclose(Kt[0].double().numpy(), Kc, atol=1e-5)


def test_flip_intrinsics_matches_flipped_image():
    """The flipped image is seen by a mirrored camera: the point (-x, y, z) projects correctly."""
    h, w = 120, 200
    X = np.array([0.25, -0.1, 2.0])
    img = gaussian_blob(h, w, *project_np(K_NP, X), sigma=2.5)
    flipped = cv2.flip(img, 1)
    Kf = g.flip_intrinsics(K_NP, w)
    X_mirror = X * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(centroid(flipped), project_np(Kf, X_mirror), atol=1e-3)
    assert Kf[0, 2] == pytest.approx(w - 1 - K_NP[0, 2])
    Kt = g.flip_intrinsics(batch_K(3), w)
    np.testing.assert_allclose(Kt[2].numpy(), Kf, atol=1e-12)
    # Flipping twice is the identity.
    np.testing.assert_allclose(g.flip_intrinsics(Kf, w), K_NP, atol=1e-12)


def test_intrinsics_reject_bad_shape():
    with pytest.raises(FrontendError, match="scale_intrinsics"):
        g.scale_intrinsics(np.eye(4), 1.0, 1.0)
    with pytest.raises(FrontendError, match="crop_intrinsics"):
        g.crop_intrinsics(torch.eye(2), 0, 0)
    with pytest.raises(FrontendError, match="resize_intrinsics"):
        g.resize_intrinsics(K_NP, (0, 10), (5, 5))


# ------------------------------------------------------------------------------------------
# Rotations and poses
# ------------------------------------------------------------------------------------------


def test_euler2mat_elementary_and_order():
    a = 0.3
    Rx = g.euler2mat(torch.tensor([[a, 0.0, 0.0]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(
        Rx, [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]], atol=1e-15
    )
    Ry = g.euler2mat(torch.tensor([[0.0, a, 0.0]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(Ry, rot_y(a), atol=1e-15)
    Rz = g.euler2mat(torch.tensor([[0.0, 0.0, a]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(Rz, rot_z(a), atol=1e-15)
    angles = np.array([0.4, -0.7, 1.9])
    R = g.euler2mat(torch.tensor(angles)[None])[0].numpy()
    expected = rot_x(angles[0]) @ rot_y(angles[1]) @ rot_z(angles[2])
    np.testing.assert_allclose(R, expected, atol=1e-14)
    assert not np.allclose(R, rot_z(angles[2]) @ rot_y(angles[1]) @ rot_x(angles[0]), atol=1e-3)


def test_pose_vec2mat_maps_target_points_into_reference():
    vec = torch.tensor([[0.5, -0.2, 1.0, 0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    T = g.pose_vec2mat(vec)
    assert T.shape == (1, 4, 4)
    np.testing.assert_allclose(T[0, 3].numpy(), [0, 0, 0, 1])
    p_tgt = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    # Rz(90 deg) maps x to y, then the translation is added.
    np.testing.assert_allclose((T[0] @ p_tgt)[:3].numpy(), [0.5, 0.8, 1.0], atol=1e-15)


def test_pose_vec_round_trip():
    gen = torch.Generator().manual_seed(0)
    vec = torch.rand(64, 6, generator=gen, dtype=torch.float64) * 2 - 1
    vec[:, 3] *= math.pi * 0.99
    vec[:, 4] *= math.pi / 2 * 0.99
    vec[:, 5] *= math.pi * 0.99
    back = g.mat2pose_vec(g.pose_vec2mat(vec))
    np.testing.assert_allclose(back.numpy(), vec.numpy(), atol=1e-10)
    # (B, 3, 4) input is accepted too.
    np.testing.assert_allclose(
        g.mat2pose_vec(g.pose_vec2mat(vec)[:, :3]).numpy(), vec.numpy(), atol=1e-10
    )


@pytest.mark.parametrize("ry", [math.pi / 2, -math.pi / 2])
def test_mat2pose_vec_gimbal_lock(ry):
    vec = torch.tensor([[0.1, 0.2, 0.3, 0.4, ry, -0.9]], dtype=torch.float64)
    T = g.pose_vec2mat(vec)
    back = g.mat2pose_vec(T)
    assert torch.isfinite(back).all()
    assert back[0, 5].item() == 0.0
    assert back[0, 4].item() == pytest.approx(ry, abs=1e-7)
    np.testing.assert_allclose(g.pose_vec2mat(back).numpy(), T.numpy(), atol=1e-12)
    # float32 near (not at) gimbal lock still reproduces the rotation.
    vec32 = torch.tensor([[0.0, 0.0, 0.0, 0.4, ry * (1 - 1e-5), -0.9]])
    R32 = g.pose_vec2mat(vec32)
    np.testing.assert_allclose(g.pose_vec2mat(g.mat2pose_vec(R32)).numpy(), R32.numpy(), atol=1e-3)


def test_pose_vec2mat_gradcheck():
    vec = torch.tensor([[0.1, -0.3, 0.2, 0.3, -0.2, 0.5], [1.0, 0.0, -1.0, -1.2, 0.7, 2.0]],
                       dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(g.pose_vec2mat, (vec,))


def test_invert_transform():
    gen = torch.Generator().manual_seed(1)
    T = g.pose_vec2mat(torch.randn(5, 6, generator=gen, dtype=torch.float64))
    np.testing.assert_allclose(
        (g.invert_transform(T) @ T).numpy(), np.broadcast_to(np.eye(4), (5, 4, 4)), atol=1e-12
    )
    np.testing.assert_allclose(g.invert_transform(T).numpy(), np.linalg.inv(T.numpy()), atol=1e-12)


def test_axis_angle_known_values():
    aa = torch.tensor([[0.0, 0.0, math.pi / 2], [0.0, 0.0, 0.0]], dtype=torch.float64)
    R = g.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(R[0].numpy(), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_array_equal(R[1].numpy(), np.eye(3))
    # A rotation about x agrees with the Euler convention.
    a = 0.8
    Rx = g.axis_angle_to_matrix(torch.tensor([[a, 0.0, 0.0]], dtype=torch.float64))
    np.testing.assert_allclose(Rx[0].numpy(), rot_x(a), atol=1e-15)


def test_axis_angle_round_trip_generic_small_and_near_pi():
    gen = torch.Generator().manual_seed(2)
    axes = torch.randn(7, 3, generator=gen, dtype=torch.float64)
    axes = torch.nn.functional.normalize(axes, dim=-1)
    angles = torch.tensor([1e-12, 1e-7, 1e-3, 1.0, 2.5, math.pi - 1e-3, math.pi - 1e-7],
                          dtype=torch.float64)
    aa = axes * angles[:, None]
    R = g.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(
        (R @ R.transpose(1, 2)).numpy(), np.broadcast_to(np.eye(3), (7, 3, 3)), atol=1e-14
    )
    back = g.matrix_to_axis_angle(R)
    np.testing.assert_allclose(back.numpy(), aa.numpy(), rtol=1e-7, atol=1e-12)
    # Reconstructed matrices agree to machine precision too.
    np.testing.assert_allclose(g.axis_angle_to_matrix(back).numpy(), R.numpy(), atol=1e-13)


def test_matrix_to_axis_angle_exactly_pi():
    R = torch.tensor([[[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]], dtype=torch.float64)  # pi about x
    aa = g.matrix_to_axis_angle(R)
    assert abs(abs(aa[0, 0].item()) - math.pi) < 1e-12
    np.testing.assert_allclose(aa[0, 1:].numpy(), [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(g.axis_angle_to_matrix(aa).numpy(), R.numpy(), atol=1e-12)


def test_axis_angle_gradcheck():
    aa = torch.tensor([[0.3, -0.2, 0.9], [1e-5, 2e-5, -1e-5]], dtype=torch.float64,
                      requires_grad=True)
    assert torch.autograd.gradcheck(g.axis_angle_to_matrix, (aa,))
    R = g.axis_angle_to_matrix(torch.tensor([[0.3, -0.2, 0.9]], dtype=torch.float64))
    grad = torch.autograd.grad(g.matrix_to_axis_angle(R.requires_grad_(True)).sum(), R)[0]
    assert torch.isfinite(grad).all()
    zero = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    (grad0,) = torch.autograd.grad(g.axis_angle_to_matrix(zero)[0, 1, 0], zero)
    np.testing.assert_allclose(grad0.numpy(), [[0.0, 0.0, 1.0]], atol=1e-12)


# ------------------------------------------------------------------------------------------
# Pixels, points and projection
# ------------------------------------------------------------------------------------------


def test_pixel_grid_layout():
    grid = g.pixel_grid(2, 3, 4, dtype=torch.float64)
    assert grid.shape == (2, 3, 3, 4) and grid.dtype == torch.float64
    assert grid[1, 0, 2, 3].item() == 3.0 and grid[1, 1, 2, 3].item() == 2.0
    assert (grid[:, 2] == 1).all()


def test_project_known_point():
    K = batch_K()
    pts = torch.tensor([0.5, -0.25, 2.0], dtype=torch.float64).view(1, 3, 1, 1)
    uv, z = g.project(pts, K)
    assert uv.shape == (1, 1, 1, 2) and z.shape == (1, 1, 1, 1)
    np.testing.assert_allclose(uv[0, 0, 0].numpy(), [120 * 0.25 + 63.3, 110 * -0.125 + 37.8])
    assert z.item() == 2.0


def test_backproject_project_round_trip():
    gen = torch.Generator().manual_seed(3)
    B, H, W = 2, 5, 7
    depth = torch.rand(B, 1, H, W, generator=gen, dtype=torch.float64) * 10 + 0.5
    K = batch_K(B)
    K[1, 0, 1] = 3.0  # skew is handled through the full inverse
    pts = g.backproject(depth, K)
    assert pts.shape == (B, 3, H, W)
    np.testing.assert_allclose(pts[:, 2:3].numpy(), depth.numpy(), atol=1e-12)
    uv, z = g.project(pts, K)
    expected = g.pixel_grid(B, H, W, dtype=torch.float64)[:, :2].permute(0, 2, 3, 1)
    np.testing.assert_allclose(uv.numpy(), expected.numpy(), atol=1e-10)
    np.testing.assert_allclose(z.numpy(), depth.numpy(), atol=1e-12)


def test_backproject_project_gradcheck():
    gen = torch.Generator().manual_seed(4)
    depth = (torch.rand(1, 1, 3, 4, generator=gen, dtype=torch.float64) + 1).requires_grad_(True)
    K = batch_K().requires_grad_(True)
    assert torch.autograd.gradcheck(g.backproject, (depth, K))
    pts = (torch.randn(1, 3, 3, 4, generator=gen, dtype=torch.float64) * 0.3)
    pts[:, 2] = pts[:, 2].abs() + 1.0
    pts.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, k: g.project(p, k)[0], (pts, K))


def test_transform_points_matches_matrix_product():
    gen = torch.Generator().manual_seed(5)
    T = g.pose_vec2mat(torch.randn(2, 6, generator=gen, dtype=torch.float64))
    pts = torch.randn(2, 3, 4, 5, generator=gen, dtype=torch.float64)
    out = g.transform_points(T, pts)
    hom = torch.cat([pts.reshape(2, 3, -1), torch.ones(2, 1, 20, dtype=torch.float64)], dim=1)
    np.testing.assert_allclose(out.reshape(2, 3, -1).numpy(), (T @ hom)[:, :3].numpy(), atol=1e-12)


def test_dtype_follows_input():
    depth = torch.ones(1, 1, 4, 5)
    K = batch_K(1, torch.float32)
    pts = g.backproject(depth, K)
    uv, z = g.project(pts, K)
    assert pts.dtype == uv.dtype == z.dtype == torch.float32
    assert g.pose_vec2mat(torch.zeros(1, 6, dtype=torch.float64)).dtype == torch.float64


def test_shape_errors_name_function_and_argument():
    msg = r"backproject: depth must have shape \(\*, 1, \*, \*\)"
    with pytest.raises(FrontendError, match=msg):
        g.backproject(torch.ones(1, 4, 5), batch_K())
    with pytest.raises(FrontendError, match="pose_vec2mat: vec"):
        g.pose_vec2mat(torch.zeros(2, 7))
    with pytest.raises(FrontendError, match="transform_points: T"):
        g.transform_points(torch.eye(4), torch.zeros(1, 3, 2, 2))


# ------------------------------------------------------------------------------------------
# Inverse warp
# ------------------------------------------------------------------------------------------


def texture(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Smooth texture on the world plane, three channels."""
    return np.stack(
        [
            np.sin(3.0 * X) * np.cos(2.0 * Y),
            np.cos(2.5 * X + 1.0 * Y),
            0.5 * np.sin(1.5 * X - 2.0 * Y + 0.3),
        ]
    )


def render_plane(K: np.ndarray, T_cam_world: np.ndarray, plane_z: float, H: int, W: int):
    """Image and depth of the textured plane z_world = plane_z seen by a camera."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays_cam = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(H * W)])
    T_world_cam = np.linalg.inv(T_cam_world)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3:]
    rays_world = R @ rays_cam
    s = (plane_z - t[2]) / rays_world[2]  # depth along the camera z axis (rays have z = 1)
    pts = t + rays_world * s
    img = texture(pts[0], pts[1]).reshape(3, H, W)
    return img, s.reshape(1, H, W)


def plane_scene(H=24, W=32):
    K = np.array([[30.0, 0.0, (W - 1) / 2 + 0.3], [0.0, 30.0, (H - 1) / 2 - 0.2], [0, 0, 1]])
    T_tgt_world = np.eye(4)
    T_src_world = np.eye(4)
    T_src_world[:3, :3] = rot_y(0.04) @ rot_x(-0.03)
    T_src_world[:3, 3] = [0.12, -0.05, 0.2]
    img_tgt, depth_tgt = render_plane(K, T_tgt_world, 3.0, H, W)
    img_src, depth_src = render_plane(K, T_src_world, 3.0, H, W)
    T_src_tgt = T_src_world @ np.linalg.inv(T_tgt_world)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))[None]  # noqa: E731
    return t(img_tgt), t(depth_tgt), t(img_src), t(depth_src), t(T_src_tgt), t(K)


def test_inverse_warp_analytic_plane():
    img_tgt, depth_tgt, img_src, depth_src, T_src_tgt, K = plane_scene()
    r = g.inverse_warp(img_src, depth_tgt, depth_src, T_src_tgt, K, grid_convention="exact")
    assert isinstance(r, g.WarpResult)
    valid = r.valid_mask.bool()
    assert 0.5 < valid.float().mean().item() < 1.0  # the motion moves part of the view out
    err = (r.image - img_tgt).abs()[valid.expand_as(img_tgt)]
    assert err.max().item() < 0.02
    # Computed depth is the z of the plane points in the source frame, which the source depth
    # map agrees with: the geometry-consistency residual vanishes where valid.
    pts_src = g.transform_points(T_src_tgt, g.backproject(depth_tgt, K))
    np.testing.assert_allclose(r.computed_depth.numpy(), pts_src[:, 2:3].numpy(), atol=1e-12)
    depth_err = (r.projected_depth - r.computed_depth).abs()[valid]
    assert depth_err.max().item() < 1e-3
    # Outside the source view the zero padding gives zeros.
    assert (r.image[(~valid).expand_as(img_tgt)] == 0).all()
    # The pose in the wrong direction does not explain the images.
    bad = g.inverse_warp(img_src, depth_tgt, depth_src, g.invert_transform(T_src_tgt), K,
                         grid_convention="exact")
    bad_valid = bad.valid_mask.bool().expand_as(img_tgt)
    assert (bad.image - img_tgt).abs()[bad_valid].mean().item() > 10 * err.mean().item()


@pytest.mark.parametrize("dyadic", [True, False])
def test_inverse_warp_identity_pose_exact_is_identity(dyadic):
    """With intrinsics whose arithmetic is exact every pixel maps to itself; with generic ones,
    round-off may push border pixels just outside the image (strict bounds, as the release),
    and every other pixel is reproduced."""
    gen = torch.Generator().manual_seed(6)
    img = torch.rand(2, 3, 6, 9, generator=gen, dtype=torch.float64)
    depth_t = torch.rand(2, 1, 6, 9, generator=gen, dtype=torch.float64).mul(4).round().add(1)
    depth_s = torch.rand(2, 1, 6, 9, generator=gen, dtype=torch.float64) + 1
    T = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    K_dyadic = np.array([[4.0, 0.0, 4.0], [0.0, 2.0, 2.5], [0.0, 0.0, 1.0]])
    K = batch_K(2, K=K_dyadic if dyadic else K_NP)
    r = g.inverse_warp(img, depth_t, depth_s, T, K, grid_convention="exact")
    np.testing.assert_allclose(r.computed_depth.numpy(), depth_t.numpy(), atol=1e-12)
    valid = r.valid_mask.bool()
    if dyadic:
        assert valid.all()
    else:
        assert valid[:, :, 1:-1, 1:-1].all()
    np.testing.assert_allclose(r.image[valid.expand_as(img)].numpy(),
                               img[valid.expand_as(img)].numpy(), atol=1e-12)
    np.testing.assert_allclose(r.projected_depth[valid].numpy(), depth_s[valid].numpy(),
                               atol=1e-12)


def bilinear_zero_pad(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample a (H, W) image at float pixel positions with zeros outside."""
    H, W = img.shape
    pad = np.pad(img, 1)
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    fx, fy = x - x0, y - y0

    def at(yy, xx):
        ok = (yy >= -1) & (yy <= H) & (xx >= -1) & (xx <= W)
        return np.where(ok, pad[np.clip(yy + 1, 0, H + 1), np.clip(xx + 1, 0, W + 1)], 0.0)

    return (at(y0, x0) * (1 - fx) * (1 - fy) + at(y0, x0 + 1) * fx * (1 - fy)
            + at(y0 + 1, x0) * (1 - fx) * fy + at(y0 + 1, x0 + 1) * fx * fy)


def test_inverse_warp_release_convention_reads_stretched_positions():
    """The release normalises by (W - 1) and samples with align_corners=False: pixel u is read at
    u * W / (W - 1) - 0.5 (and likewise in v)."""
    gen = torch.Generator().manual_seed(7)
    H, W = 5, 8
    img = torch.rand(1, 1, H, W, generator=gen, dtype=torch.float64)
    depth = torch.ones(1, 1, H, W, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None]
    r = g.inverse_warp(img, depth, depth, T, batch_K())
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    expected = bilinear_zero_pad(img[0, 0].numpy(), u * W / (W - 1) - 0.5, v * H / (H - 1) - 0.5)
    # The outermost rows and columns project exactly onto the normalised border (+-1), where the
    # rounding of K @ K^-1 (which differs between CPUs) decides inside or outside: compare the rest.
    inner = (slice(1, -1), slice(1, -1))
    np.testing.assert_allclose(r.image[0, 0].numpy()[inner], expected[inner], atol=1e-12)
    assert not np.allclose(r.image[0, 0].numpy()[inner], img[0, 0].numpy()[inner], atol=1e-3)
    assert (r.valid_mask[0, 0][inner] == 1).all()


def test_inverse_warp_masks_points_behind_source_camera_and_clamps_depth():
    """Every target point lands at source depth -1. With the depth clamped at 1e-3, the point of
    pixel (0, 0) still projects to pixel (0, 0) of the source; it must be invalid all the same."""
    H, W = 4, 6
    img = torch.ones(1, 1, H, W, dtype=torch.float64)
    depth = torch.ones(1, 1, H, W, dtype=torch.float64)
    K = batch_K(K=np.array([[2.0, 0, 2.5], [0, 2.0, 1.5], [0, 0, 1]]))
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, :3, 3] = torch.tensor([2 * 2.5 / 2.0, 2 * 1.5 / 2.0, -2.0], dtype=torch.float64)
    points = g.transform_points(T, g.backproject(depth, K))
    uv, z = g.project(points, K)
    assert (z == -1).all() and uv[0, 0, 0].tolist() == [0.0, 0.0]
    r = g.inverse_warp(img, depth, depth, T, K)
    assert (r.valid_mask == 0).all()
    assert (r.image == 0).all()
    assert (r.computed_depth == 1e-3).all()


def test_inverse_warp_border_padding_keeps_mask():
    img_tgt, depth_tgt, img_src, depth_src, T_src_tgt, K = plane_scene(12, 16)
    kw = dict(grid_convention="exact")
    z = g.inverse_warp(img_src, depth_tgt, depth_src, T_src_tgt, K, **kw)
    b = g.inverse_warp(img_src, depth_tgt, depth_src, T_src_tgt, K, padding_mode="border", **kw)
    np.testing.assert_array_equal(z.valid_mask.numpy(), b.valid_mask.numpy())
    inside = z.valid_mask.bool().expand_as(img_src)
    np.testing.assert_allclose(z.image[inside].numpy(), b.image[inside].numpy(), atol=1e-12)
    assert (b.image[~inside] != 0).any()


def test_inverse_warp_gradcheck():
    gen = torch.Generator().manual_seed(8)
    H, W = 4, 5
    img = torch.rand(1, 2, H, W, generator=gen, dtype=torch.float64).requires_grad_(True)
    depth_t = (torch.rand(1, 1, H, W, generator=gen, dtype=torch.float64) + 2).requires_grad_(True)
    depth_s = (torch.rand(1, 1, H, W, generator=gen, dtype=torch.float64) + 2).requires_grad_(True)
    pose = torch.tensor([[0.013, -0.021, 0.017, 0.011, -0.007, 0.009]], dtype=torch.float64,
                        requires_grad=True)
    K = batch_K(K=np.array([[4.0, 0.0, 2.1], [0.0, 4.0, 1.4], [0.0, 0.0, 1.0]]))

    def fn(i, dt, ds, p, convention):
        r = g.inverse_warp(i, dt, ds, g.pose_vec2mat(p), K, grid_convention=convention)
        return r.image, r.projected_depth, r.computed_depth

    for convention in ("release", "exact"):
        out = fn(img, depth_t, depth_s, pose, convention)
        assert 0 < out[0].abs().sum().item()
        assert torch.autograd.gradcheck(
            lambda i, dt, ds, p, c=convention: fn(i, dt, ds, p, c), (img, depth_t, depth_s, pose)
        )


def test_inverse_warp_float32_and_errors():
    img_tgt, depth_tgt, img_src, depth_src, T_src_tgt, K = plane_scene(12, 16)
    r64 = g.inverse_warp(img_src, depth_tgt, depth_src, T_src_tgt, K)
    r32 = g.inverse_warp(img_src.float(), depth_tgt.float(), depth_src.float(), T_src_tgt.float(),
                         K.float())
    for a, b in zip(r32, r64):
        assert a.dtype == torch.float32
        np.testing.assert_allclose(a.double().numpy(), b.numpy(), atol=1e-4)
    with pytest.raises(FrontendError, match="inverse_warp: depth_src"):
        g.inverse_warp(img_src, depth_tgt, depth_src[..., :-1], T_src_tgt, K)
    with pytest.raises(FrontendError, match="grid_convention"):
        g.inverse_warp(img_src, depth_tgt, depth_src, T_src_tgt, K, grid_convention="other")
    with pytest.raises(FrontendError, match="padding_mode"):
        g.inverse_warp(img_src, depth_tgt, depth_src, T_src_tgt, K, padding_mode="nearest")


def test_inverse_warp_real_rgbd_depth_consistency(shared_data):
    """7-Scenes depth and ground-truth poses: warping frame 40's depth into frame 0 with
    T_src_tgt = inv(T_world_src) @ T_world_tgt makes the computed and projected depths agree,
    and the wrong direction or no motion does not."""
    root = shared_data / "7scenes_redkitchen"
    if not root.is_dir():
        reason = f"7-Scenes sample not found at {root}"
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)

    def load(i):
        d = cv2.imread(str(root / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        d = d.astype(np.float32)
        d[(d == 0) | (d == 65535)] = 0.0
        pose = np.loadtxt(root / f"frame-{i:06d}.pose.txt")
        return torch.from_numpy(d / 1000.0)[None, None], pose

    depth_tgt, T_world_tgt = load(0)
    depth_src, T_world_src = load(40)
    K = torch.from_numpy(np.loadtxt(root / "camera-intrinsics.txt")).float()[None]
    T_src_tgt = np.linalg.inv(T_world_src) @ T_world_tgt

    def median_residual(T):
        r = g.inverse_warp(depth_src, depth_tgt, depth_src, torch.from_numpy(T).float()[None], K)
        m = (r.valid_mask > 0) & (depth_tgt > 0) & (r.projected_depth > 0)
        assert m.float().mean().item() > 0.5
        res = (r.computed_depth - r.projected_depth).abs() / (r.computed_depth + r.projected_depth)
        return res[m].median().item()

    good = median_residual(T_src_tgt)
    assert good < 0.005
    assert median_residual(np.linalg.inv(T_src_tgt)) > 5 * good
    assert median_residual(np.eye(4)) > 5 * good
