"""Synthetic sequences: KITTI layout, ground-truth consistency, moving-object masks, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from frontend.geometry import inverse_warp
from scslam.datasets.kitti_odometry import KittiOdometry
from scslam.errors import ConfigError, DatasetError, OutputError
from scslam.synth import SyntheticSequence, depth_to_png, synthesize_sequence, write_sequence
from scslam.synth.textures import MATERIAL_IDS
from scslam.synth.town import FRONTAGE, ROAD_HALF
from scslam.synth.trajectories import CAMERA_HEIGHT, camera_path
from scslam.trajectory import read_kitti_poses

SIZE = (416, 128)
FRAMES = 12
SEED = 3


# The warps here are small; on a busy 2-core machine extra threads only contend.
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A short straight sequence with one oncoming and one leading car, built and written once."""
    seq = SyntheticSequence("straight", FRAMES, SIZE, moving_objects=2, seed=SEED)
    root = tmp_path_factory.mktemp("synth")
    calls = []
    summary = write_sequence(seq, root, "s0", progress=lambda d, t: calls.append((d, t)))
    return seq, root, summary, calls


def _read_frame(root: Path, name: str, i: int):
    d = root / "sequences" / name
    img = cv2.imread(str(d / "image_2" / f"{i:06d}.png"), cv2.IMREAD_COLOR)[:, :, ::-1]
    depth = cv2.imread(str(d / "depth_2" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    moving = cv2.imread(str(d / "moving_2" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    return img, depth, moving


def _t(a: np.ndarray) -> torch.Tensor:
    a = torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)
    return a.permute(2, 0, 1)[None] if a.dim() == 3 else a[None, None]


def _backproject_world(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    p = rays * depth.ravel()
    return (T_world_cam[:3, :3] @ p + T_world_cam[:3, 3:]).T  # (H*W, 3)


def _inside_car(points: np.ndarray, seq: SyntheticSequence, i: int, margin: float) -> np.ndarray:
    """Per point: index of the moving car whose (grown by ``margin``) box holds it, else -1."""
    out = np.full(len(points), -1)
    for k, (model, T) in enumerate(seq.car_poses(i)):
        local = (np.linalg.inv(T) @ np.c_[points, np.ones(len(points))].T)[:3].T
        c, h = seq.town.car_centres[model], seq.town.car_half_extents[model]
        inside = np.all(np.abs(local - c) <= h + margin, axis=1)
        out[inside & (out < 0)] = k
    return out


# -------------------------------------------------------------------------------------------
# Layout and reader
# -------------------------------------------------------------------------------------------


def test_kitti_reader_loads_the_sequence_unchanged(written):
    seq, root, summary, _ = written
    ds = KittiOdometry(root, "s0", camera=2)
    assert len(ds) == FRAMES
    assert ds.image_size == SIZE
    np.testing.assert_allclose(ds.K, seq.K, atol=1e-9)
    np.testing.assert_allclose(ds.timestamps, np.arange(FRAMES) / 10.0, atol=1e-9)
    np.testing.assert_allclose(ds.gt_poses, seq.poses, atol=1e-8)
    np.testing.assert_allclose(ds.gt_poses[0], np.eye(4), atol=1e-12)
    frame = ds[5]
    assert frame.image.shape == (SIZE[1], SIZE[0], 3) and frame.image.dtype == np.uint8
    np.testing.assert_array_equal(frame.image, seq.render(5).image)
    # speed at 10 Hz is KITTI-like
    speed = np.linalg.norm(np.diff(ds.gt_poses[:, :3, 3], axis=0), axis=1) * 10
    assert 7.5 < speed.min() and speed.max() < 12.5
    assert summary.frames == FRAMES and summary.render_s > 0 and summary.wall_s > 0


def test_files_written(written):
    seq, root, _, calls = written
    d = root / "sequences" / "s0"
    for sub in ("image_2", "depth_2", "moving_2"):
        assert sorted(p.name for p in (d / sub).iterdir()) == [f"{i:06d}.png" for i in range(FRAMES)]
    assert not list(d.rglob("*.tmp*")), "temporary files left behind"
    info = json.loads((d / "synth.json").read_text())
    assert info["seed"] == SEED and info["frames"] == FRAMES and info["size"] == list(SIZE)
    assert info["moving_objects"] == 2 and len(info["moving_cars"]) == 2
    assert info["town"]["buildings"] > 10 and info["town"]["parked_cars"] > 0
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(d / "scene.ply"))
    assert len(mesh.triangles) == len(seq.town.static) and mesh.has_vertex_colors()
    assert calls == [(i, FRAMES) for i in range(1, FRAMES + 1)]


def test_depth_png_follows_kitti_convention(written):
    seq, root, _, _ = written
    f = seq.render(4)
    _, depth_png, moving_png = _read_frame(root, "s0", 4)
    assert depth_png.dtype == np.uint16 and depth_png.shape == (SIZE[1], SIZE[0])
    sky = f.depth == 0
    assert sky[:10].mean() > 0.05, "expected sky at the top of the image"
    assert np.all(depth_png[sky] == 0)
    hit = depth_png > 0
    np.testing.assert_allclose(depth_png[hit] / 256.0, f.depth[hit], atol=1 / 512 + 1e-6)
    np.testing.assert_array_equal(moving_png > 0, f.moving)
    assert set(np.unique(moving_png)) <= {0, 255}
    assert depth_to_png(np.array([[300.0, -1.0, 1.0]], np.float32)).tolist() == [[0, 0, 256]]


def test_depth_is_z_depth_of_the_road_below_the_camera(written):
    """Pixels on the road ahead back-project 1.65 m below the camera (level, straight road)."""
    seq, _, _, _ = written
    i = 0
    f = seq.render(i)
    H, W = f.depth.shape
    rows = slice(H - 12, H)
    cols = slice(W // 2 - 15, W // 2 + 15)
    pts = _backproject_world(f.depth, seq.K, seq.poses[i]).reshape(H, W, 3)[rows, cols].reshape(-1, 3)
    drop = pts[:, 1] - seq.poses[i][1, 3]
    # the camera wobbles by a fraction of a degree; the road is flat
    np.testing.assert_allclose(drop, CAMERA_HEIGHT, atol=0.03)


# -------------------------------------------------------------------------------------------
# Ground-truth self-consistency
# -------------------------------------------------------------------------------------------


def _warp_pair(root, seq, t, T_src_tgt=None):
    img_t, d_t, m_t = _read_frame(root, "s0", t)
    img_s, d_s, m_s = _read_frame(root, "s0", t + 1)
    if T_src_tgt is None:
        T_src_tgt = np.linalg.inv(seq.poses[t + 1]) @ seq.poses[t]
    K = torch.as_tensor(seq.K)[None]
    T = torch.as_tensor(T_src_tgt)[None]
    dt, ds = _t(d_t / 256.0), _t(d_s / 256.0)
    w = inverse_warp(_t(img_s / 255.0), dt, ds, T, K, grid_convention="exact")
    wm = inverse_warp(_t(m_s / 255.0), dt, ds, T, K, grid_convention="exact").image
    err = (w.image - _t(img_t / 255.0)).abs().mean(1)[0].numpy()
    cons = ((w.computed_depth - w.projected_depth).abs() / (w.computed_depth + w.projected_depth))[0, 0].numpy()
    valid = (w.valid_mask[0, 0].numpy() > 0) & (d_t > 0) & (w.projected_depth[0, 0].numpy() > 0)
    return err, valid, cons < 0.02, m_t > 0, wm[0, 0].numpy()


def test_static_pixels_warp_onto_the_next_frame(written):
    """Warping frame t+1 into t with gt depth and pose reproduces the static scene."""
    seq, root, _, _ = written
    for t in range(0, FRAMES - 1, 3):
        err, valid, consistent, moving_t, moving_next = _warp_pair(root, seq, t)
        static = valid & consistent & ~moving_t & (moving_next == 0)
        assert static.sum() > 0.75 * valid.sum()
        assert err[static].mean() < 0.02, f"frame {t}: mean L1 {err[static].mean():.4f}"
        # large errors on static pixels are rare (edges only)
        assert (err[static] > 0.1).mean() < 0.01, f"frame {t}: {(err[static] > 0.1).mean():.4f}"
        if t:
            continue
        # a wrong pose breaks it: the test can fail
        T_bad = np.linalg.inv(seq.poses[t + 1]) @ seq.poses[t]
        T_bad[:3, 3] += [0.0, 0.0, 0.3]
        err_b, valid_b, _, _, _ = _warp_pair(root, seq, t, T_bad)
        assert err_b[valid_b & ~moving_t].mean() > 1.5 * err[static].mean()


def test_moving_mask_is_exactly_the_moving_cars(written):
    """Mask pixels back-project into a moving car's box; no other pixel does."""
    seq, root, _, _ = written
    seen = 0
    for i in range(FRAMES):
        _, depth_png, moving_png = _read_frame(root, "s0", i)
        depth = depth_png / 256.0
        mask = moving_png > 0
        pts = _backproject_world(depth, seq.K, seq.poses[i])
        hit = depth.ravel() > 0
        inside_loose = _inside_car(pts, seq, i, margin=0.05)
        inside_tight = _inside_car(pts, seq, i, margin=-0.05)
        m = mask.ravel()
        seen += m.sum()
        if m.any():
            assert (inside_loose[m] >= 0).mean() > 0.995
        assert (inside_tight[hit & ~m] >= 0).sum() <= 2, f"frame {i}: car pixels missing from the mask"
    assert seen > 2000, "the moving cars should be visible"


def test_moving_mask_marks_the_pixels_that_break_the_static_warp(written):
    """Inside the mask the static warp fails and the car's own motion explains the pixels.

    "Large" means larger than 95 % of the static pixels' errors in the same frame.
    """
    seq, root, _, _ = written
    checked = 0
    large, total = 0, 0
    for t in range(FRAMES - 1):
        err, valid, consistent, moving_t, moving_next = _warp_pair(root, seq, t)
        inside = valid & moving_t
        if inside.sum() < 300:
            continue
        static = valid & consistent & ~moving_t & (moving_next == 0)
        assert err[inside].mean() > 4 * err[static].mean(), f"frame {t}"
        large += (err[inside] > np.percentile(err[static], 95)).sum()
        total += inside.sum()
        # the same pixels, warped with the car's motion instead, are consistent
        _, depth_png, _ = _read_frame(root, "s0", t)
        owner = _inside_car(_backproject_world(depth_png / 256.0, seq.K, seq.poses[t]), seq, t, 0.05)
        owner = owner.reshape(moving_t.shape)
        cars_t, cars_n = seq.car_poses(t), seq.car_poses(t + 1)
        # away from the silhouette, where the lens blur mixes car and background
        core = cv2.erode(moving_t.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        for k in range(len(cars_t)):
            sel = inside & core & (owner == k)
            if sel.sum() < 300:
                continue
            T_src_tgt = np.linalg.inv(seq.poses[t + 1]) @ cars_n[k][1] @ np.linalg.inv(cars_t[k][1]) @ seq.poses[t]
            err_c, valid_c, cons_c, _, moving_c = _warp_pair(root, seq, t, T_src_tgt)
            ok = sel & valid_c & cons_c & (moving_c > 0.999)
            if ok.sum() < 150:  # the car is leaving the view
                continue
            assert err_c[ok].mean() < 0.03, f"frame {t} car {k}: {err_c[ok].mean():.4f}"
            assert err_c[ok].mean() < 0.5 * err[sel].mean()
            checked += 1
    assert checked >= 2
    assert large > 0.5 * total, f"only {large / total:.2f} of the moving pixels have a large static-warp error"


# -------------------------------------------------------------------------------------------
# Determinism and seeds
# -------------------------------------------------------------------------------------------


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_same_seed_gives_identical_files(written, tmp_path):
    _, root, _, _ = written
    synthesize_sequence(tmp_path, "s0", "straight", FRAMES, SIZE, moving_objects=2, seed=SEED)
    a, b = _files(root), _files(tmp_path)
    assert a.keys() == b.keys()
    different = [k for k in a if a[k] != b[k]]
    assert not different


def test_different_seed_gives_a_different_town(written, tmp_path):
    seq, _, _, _ = written
    other = SyntheticSequence("straight", 2, SIZE, moving_objects=2, seed=SEED + 1)
    assert other.town.counts != seq.town.counts or len(other.town.static) != len(seq.town.static)
    diff = np.abs(other.render(1).image.astype(int) - seq.render(1).image.astype(int)).mean()
    assert diff > 10


# -------------------------------------------------------------------------------------------
# Trajectories and layout
# -------------------------------------------------------------------------------------------


def test_loop_returns_to_its_start_and_revisits_the_same_geometry():
    seq = SyntheticSequence("loop", None, (208, 64), moving_objects=0, seed=1)
    poses = seq.poses
    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) * 10
    assert 7.9 < speed.min() and speed.max() < 12.1
    assert seq.path.route.closed and 300 < seq.path.route.length < 900
    n_lap = int(np.argmax(seq.path.s >= seq.path.route.length))
    assert n_lap > 0 and len(seq) > n_lap + 20, "the default loop should go past its start"
    # after one lap the camera passes through its first position again (frames are <= 1.2 m apart)
    half = len(seq) // 2
    j = half + int(np.argmin(np.linalg.norm(poses[half:, :3, 3] - poses[0, :3, 3], axis=1)))
    assert np.linalg.norm(poses[j, :3, 3]) < 0.65
    R_rel = poses[j, :3, :3].T @ poses[0, :3, :3]
    assert np.degrees(np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1))) < 3
    a, b = seq.render(0).image.astype(float), seq.render(j).image.astype(float)
    far = seq.render(n_lap // 2).image.astype(float)
    assert np.abs(a - b).mean() < 0.4 * np.abs(a - far).mean()


def _static_vertices_by_material(town, names):
    ids = [MATERIAL_IDS[n] for n in names]
    tri = np.isin(town.static.material, ids)
    return town.static.vertices[town.static.triangles[tri]].reshape(-1, 3)


def _check_clear_of_road(seq):
    from scipy.spatial import cKDTree

    from scslam.synth.town import CENTRE_OFFSET

    route = seq.path.route
    centre = route.points + CENTRE_OFFSET * route.right(route.s)
    # densify the centreline to 0.1 m so that point distances approximate the polyline's
    dense_s = np.arange(0, route.length, 0.1)
    dense = route.position(dense_s) + CENTRE_OFFSET * route.right(dense_s)
    tree = cKDTree(dense[:, [0, 2]])
    assert len(centre) > 0
    buildings = _static_vertices_by_material(seq.town, [m for m in MATERIAL_IDS if m.startswith("facade_")]
                                             + ["roof_tiles", "roof_flat", "wall_plain"])
    d, _ = tree.query(buildings[:, [0, 2]])
    # eaves overhang the walls by 0.35 m
    assert d.min() >= FRONTAGE - 0.2, f"a building reaches {d.min():.2f} m from the road centre"
    furniture = _static_vertices_by_material(seq.town, ["metal", "bark", "foliage", "hedge", "stone_wall", "fence",
                                                        "utility_box"])
    d, _ = tree.query(furniture[:, [0, 2]])
    assert d.min() >= ROAD_HALF, f"street furniture reaches {d.min():.2f} m from the road centre"
    # the camera path never runs through a parked car
    cars = _static_vertices_by_material(seq.town, ["car_paint", "car_glass", "tyre"])
    d, _ = cKDTree(route.points[:, [0, 2]]).query(cars[:, [0, 2]])
    assert d.min() > 1.0


def test_loop_town_keeps_buildings_and_poles_off_the_road():
    seq = camera_path("loop", None, 5)
    from scslam.synth.town import build_town

    class _Seq:
        path = seq
        town = build_town(seq, 5, 0)

    _check_clear_of_road(_Seq)


@pytest.mark.slow
def test_kitti_path_town(shared_data, tmp_path):
    """A real KITTI path: poses kept, town built around the whole path, loops revisit it."""
    gt = shared_data / "kitti_gt_poses" / "09.txt"
    if not gt.is_file():
        pytest.skip(f"{gt} not found")
    from scslam.synth.town import build_town

    path = camera_path(gt, None, 0)
    kitti = read_kitti_poses(gt)
    assert len(path.poses) == len(kitti)
    # horizontal motion kept exactly; heights only changed where the path comes back
    np.testing.assert_allclose(path.poses[:, [0, 2], 3], kitti[:, [0, 2], 3], atol=1e-6)
    np.testing.assert_allclose(path.poses[:, :3, :3], kitti[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(path.poses[:400, 1, 3], kitti[:400, 1, 3], atol=1e-6)
    assert 0 < path.height_correction_m < 10

    class _Seq:
        pass

    _Seq.path = path
    _Seq.town = build_town(path, 0, 0)
    _check_clear_of_road(_Seq)
    # a short, rendered piece
    summary = synthesize_sequence(tmp_path, "k09", gt, frames=4, size=(208, 64), seed=0)
    ds = KittiOdometry(tmp_path, "k09", camera=2)
    np.testing.assert_allclose(ds.gt_poses, kitti[:4], atol=1e-8)
    assert summary.frames == 4


# -------------------------------------------------------------------------------------------
# Errors
# -------------------------------------------------------------------------------------------


def test_bad_arguments_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="trajectory"):
        synthesize_sequence(tmp_path, "x", "circle", frames=2)
    with pytest.raises(ConfigError, match="frames"):
        synthesize_sequence(tmp_path, "x", "straight", frames=0)
    with pytest.raises(ConfigError, match="size"):
        synthesize_sequence(tmp_path, "x", "straight", frames=2, size=(416,))
    with pytest.raises(ConfigError, match="moving_objects"):
        synthesize_sequence(tmp_path, "x", "straight", frames=2, moving_objects=-1)
    with pytest.raises(ConfigError, match="name"):
        synthesize_sequence(tmp_path, "a/b", "straight", frames=2)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    with pytest.raises(DatasetError, match="bad.txt:1"):
        synthesize_sequence(tmp_path, "x", bad, frames=2)
    assert not (tmp_path / "sequences").exists()


def test_existing_sequence_is_not_overwritten(written, tmp_path):
    seq, _, _, _ = written
    write_sequence(seq, tmp_path, "s0")
    with pytest.raises(OutputError, match="s0"):
        synthesize_sequence(tmp_path, "s0", "straight", frames=2)
    # with overwrite, a shorter sequence replaces it and leaves no stale frames
    synthesize_sequence(tmp_path, "s0", "straight", frames=2, size=SIZE, seed=SEED, overwrite=True)
    assert len(KittiOdometry(tmp_path, "s0", camera=2)) == 2
