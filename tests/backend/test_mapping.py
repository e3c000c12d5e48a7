"""TSDF fusion: real 7-Scenes sensor depth with ground-truth poses gives a mesh on the fused
points; wrong poses do not; relative voxel sizes follow the depth unit; PLY output is atomic."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from backend.errors import BackendError
from backend.mapping import PlyWriter, TSDFConfig, TSDFMap, write_ply

K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
FRAMES = tuple(range(0, 100, 10))  # every 10th of the first 100 frames


@pytest.fixture(scope="module")
def frame(redkitchen_frame):
    """``frame(i)``: 7-Scenes redkitchen frame ``i`` (tests/conftest.py)."""
    return redkitchen_frame


def sensor_points(frame, frames, depth_max: float) -> np.ndarray:
    """(N, 3) world points of the fused depth maps, every 4th pixel."""
    out = []
    for i in frames:
        _, depth, T = frame(i)
        v, u = np.nonzero((depth > 0) & (depth <= depth_max))
        v, u = v[::4], u[::4]
        z = depth[v, u].astype(np.float64)
        P = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
        out.append(P @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def fuse(frame, poses: dict[int, np.ndarray], config: TSDFConfig | None = None, depth_factor: float = 1.0):
    tsdf = TSDFMap(config)
    for i in FRAMES:
        img, depth, _ = frame(i)
        tsdf.integrate(img, depth * depth_factor, K, poses[i])
    return tsdf


@pytest.fixture(scope="module")
def gt_poses(frame) -> dict[int, np.ndarray]:
    return {i: frame(i)[2] for i in FRAMES}


@pytest.fixture(scope="module")
def gt_map(frame, gt_poses) -> TSDFMap:
    return fuse(frame, gt_poses)


def fraction_near(
    vertices: np.ndarray, points: np.ndarray, radius: float, sample: int = 20_000
) -> float:
    """Fraction of ``vertices`` (a seeded sample of them) within ``radius`` of ``points``."""
    if len(vertices) > sample:
        vertices = vertices[np.random.default_rng(0).choice(len(vertices), sample, replace=False)]
    distance, _ = cKDTree(points).query(vertices, distance_upper_bound=2 * radius)
    return float(np.mean(distance <= radius))


def test_mesh_lies_on_the_fused_sensor_points(frame, gt_map):
    mesh = gt_map.extract_mesh()
    assert gt_map.num_integrated == len(FRAMES)
    # voxel = median depth of the first keyframe / 128: about 1.5 cm for this ~1.9 m scene
    assert 0.005 < gt_map.voxel_size < 0.03
    assert gt_map.sdf_trunc == pytest.approx(4 * gt_map.voxel_size)
    assert len(mesh.vertices) > 10_000 and len(mesh.faces) > 10_000
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int32
    assert mesh.colors.dtype == np.uint8 and mesh.colors.shape == mesh.vertices.shape
    assert mesh.faces.max() < len(mesh.vertices)
    points = sensor_points(frame, FRAMES, gt_map.depth_max)
    assert fraction_near(mesh.vertices, points, 2 * gt_map.voxel_size) >= 0.9
    # the colours are the scene's, not a constant
    assert mesh.colors.std(axis=0).min() > 10


def test_wrong_poses_spoil_the_mesh(frame, gt_poses, gt_map):
    """The same test on poses with a 10 cm / 3 degree error per frame fails."""
    rng = np.random.default_rng(0)
    wrong = {}
    for i, T in gt_poses.items():
        R, _ = cv2.Rodrigues(rng.normal(0, np.radians(3.0), 3))
        E = np.eye(4)
        E[:3, :3] = R
        E[:3, 3] = rng.normal(0, 0.1, 3)
        wrong[i] = T @ E
    tsdf = fuse(frame, wrong)
    mesh = tsdf.extract_mesh()
    points = sensor_points(frame, FRAMES, gt_map.depth_max)
    assert fraction_near(mesh.vertices, points, 2 * tsdf.voxel_size) < 0.8


def test_point_cloud_lies_on_the_mesh_surface(gt_map):
    points, colors = gt_map.extract_point_cloud()
    assert len(points) > 10_000 and colors.dtype == np.uint8 and colors.shape == points.shape
    mesh = gt_map.extract_mesh()
    assert fraction_near(points, mesh.vertices, gt_map.voxel_size) >= 0.95


def test_relative_voxel_follows_the_depth_unit(frame, gt_poses, gt_map):
    """Depth in a unit ten times smaller (and poses likewise) gives the same map, scaled."""
    scaled_poses = {i: T.copy() for i, T in gt_poses.items()}
    for T in scaled_poses.values():
        T[:3, 3] *= 0.1
    small = fuse(frame, scaled_poses, depth_factor=0.1)
    assert small.voxel_size == pytest.approx(0.1 * gt_map.voxel_size, rel=1e-4)
    assert small.depth_max == pytest.approx(0.1 * gt_map.depth_max, rel=1e-4)
    a = gt_map.extract_mesh().vertices
    b = small.extract_mesh().vertices * 10.0
    assert len(b) == pytest.approx(len(a), rel=0.02)
    assert fraction_near(b, a, gt_map.voxel_size) > 0.95


def test_scale_argument_multiplies_depth(frame):
    img, depth, T = frame(0)
    config = TSDFConfig(voxel_size=0.03)
    a, b = TSDFMap(config), TSDFMap(config)
    a.integrate(img, depth, K, T)
    b.integrate(img, 0.5 * depth, K, T, scale=2.0)
    va, vb = a.extract_mesh().vertices, b.extract_mesh().vertices
    assert len(va) > 1000
    np.testing.assert_allclose(va, vb, atol=1e-5)


def test_absolute_settings_and_max_depth(frame):
    img, depth, T = frame(0)
    tsdf = TSDFMap(TSDFConfig(voxel_size=0.04, truncation_voxels=3.0, max_depth=1.5))
    tsdf.integrate(img, depth, K, T)
    assert (tsdf.voxel_size, tsdf.sdf_trunc, tsdf.depth_max) == (0.04, pytest.approx(0.12), 1.5)
    vertices = tsdf.extract_mesh().vertices
    camera = (vertices - T[:3, 3]) @ T[:3, :3]  # world -> camera
    assert len(vertices) > 0
    assert camera[:, 2].max() < 1.5 + 2 * tsdf.sdf_trunc


def test_colour_is_resized_to_the_depth_resolution(frame):
    img, depth, T = frame(0)
    half = cv2.resize(depth, (320, 240), interpolation=cv2.INTER_NEAREST)
    tsdf = TSDFMap(TSDFConfig(voxel_size=0.03))
    tsdf.integrate(img, half, K * np.array([[0.5], [0.5], [1.0]]), T)
    assert len(tsdf.extract_mesh().vertices) > 1000


def test_extraction_is_repeatable(gt_map):
    """Marching cubes is multi-threaded; the arrays still come out in one order."""
    a, b = gt_map.extract_mesh(), gt_map.extract_mesh()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.colors, b.colors)


def test_mesh_arrays_are_open3ds_mesh_sorted(gt_map):
    """The int32 faces renumbered a chunk at a time are those of the sort done in int64 at once."""
    import backend.mapping as mapping

    raw = gt_map._volume.extract_triangle_mesh(weight_threshold=gt_map._weight_threshold())
    vertices = raw.vertex.positions.numpy().astype(np.float64)
    order = np.lexsort(vertices.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[raw.triangle.indices.numpy().astype(np.int64)]
    faces = faces[np.lexsort(faces.T[::-1])].astype(np.int32)
    chunk = mapping._FACE_CHUNK
    try:
        mapping._FACE_CHUNK = 1000  # many chunks
        m = gt_map.extract_mesh()
    finally:
        mapping._FACE_CHUNK = chunk
    assert m.faces.dtype == np.int32 and len(faces) > 1000
    np.testing.assert_array_equal(m.faces, faces)
    np.testing.assert_array_equal(m.vertices, vertices[order])


def test_a_released_map_keeps_its_figures_and_extracts_empty(frame, gt_poses):
    tsdf = fuse(frame, gt_poses)
    voxel, depth_max = tsdf.voxel_size, tsdf.depth_max
    assert tsdf.num_blocks > 0
    tsdf.release()
    assert tsdf.num_blocks == 0 and len(tsdf.extract_mesh().vertices) == 0
    assert (tsdf.voxel_size, tsdf.depth_max, tsdf.num_integrated) == (voxel, depth_max, len(FRAMES))


def test_min_observations_keeps_surfaces_seen_often_enough(frame, gt_map, gt_poses):
    strict = fuse(frame, gt_poses, TSDFConfig(min_observations=5))
    n_all, n_strict = len(gt_map.extract_mesh().vertices), len(strict.extract_mesh().vertices)
    assert 0 < n_strict < n_all


def test_ply_files_are_written_atomically(gt_map, tmp_path):
    mesh_path = gt_map.write_mesh(tmp_path / "mesh.ply")
    cloud_path = gt_map.write_point_cloud(tmp_path / "cloud.ply")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply", "mesh.ply"]  # no leftovers
    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    arrays = gt_map.extract_mesh()
    assert len(mesh.vertices) == len(arrays.vertices) and len(mesh.triangles) == len(arrays.faces)
    np.testing.assert_allclose(np.asarray(mesh.vertices), arrays.vertices, atol=1e-6)
    cloud = o3d.io.read_point_cloud(str(cloud_path))
    assert len(cloud.points) == len(gt_map.extract_point_cloud()[0])
    with pytest.raises(BackendError, match="output folder does not exist"):
        gt_map.write_mesh(tmp_path / "missing" / "mesh.ply")
    with pytest.raises(BackendError, match=".ply"):
        write_ply(tmp_path / "mesh.obj", arrays.vertices)


def test_ply_written_in_parts_reads_back_as_their_union(gt_map, tmp_path):
    m = gt_map.extract_mesh()
    half = len(m.faces) // 2
    used = np.unique(m.faces[half:])  # the second part: its own vertices, faces re-indexed
    remap = np.full(len(m.vertices), -1)
    remap[used] = np.arange(len(used))
    with PlyWriter(tmp_path / "mesh.ply", faces=True) as ply:
        ply.add(m.vertices, m.colors, m.faces[:half])
        ply.add(m.vertices[used], m.colors[used], remap[m.faces[half:]])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply"]  # no leftovers
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    assert len(V) == len(m.vertices) + len(used) and len(F) == len(m.faces)
    np.testing.assert_array_equal(V[F[:half]], m.vertices[m.faces[:half]])
    np.testing.assert_array_equal(V[F[half:]], m.vertices[m.faces[half:]])
    np.testing.assert_array_equal(np.rint(np.asarray(mesh.vertex_colors)[: len(m.colors)] * 255), m.colors)
    points, colors = gt_map.extract_point_cloud()
    with PlyWriter(tmp_path / "cloud.ply") as ply:
        ply.add(points[:10], colors[:10])
        ply.add(points[10:], colors[10:])
        ply.add(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    np.testing.assert_array_equal(np.asarray(o3d.io.read_point_cloud(str(tmp_path / "cloud.ply")).points), points)
    with pytest.raises(BackendError, match="face indices"), PlyWriter(tmp_path / "bad.ply", faces=True) as ply:
        ply.add(m.vertices[:3], m.colors[:3], np.array([[0, 1, 3]]))
    assert not any(p.name.startswith(".bad") or p.name == "bad.ply" for p in tmp_path.iterdir())
    with pytest.raises(BackendError, match="faces"), PlyWriter(tmp_path / "c.ply") as ply:
        ply.add(m.vertices[:3], m.colors[:3], np.array([[0, 1, 2]]))
    with pytest.raises(BackendError, match="output folder"):
        PlyWriter(tmp_path / "missing" / "m.ply")


def test_empty_map_and_bad_inputs():
    tsdf = TSDFMap()
    mesh = tsdf.extract_mesh()
    assert mesh.vertices.shape == (0, 3) and mesh.faces.shape == (0, 3)
    assert tsdf.extract_point_cloud()[0].shape == (0, 3)
    img = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(BackendError, match="no valid depth"):
        tsdf.integrate(img, np.zeros((4, 4), np.float32), K, np.eye(4))
    with pytest.raises(BackendError, match="uint8"):
        tsdf.integrate(img.astype(np.float32), np.ones((4, 4), np.float32), K, np.eye(4))
    with pytest.raises(BackendError, match="T_world_cam"):
        tsdf.integrate(img, np.ones((4, 4), np.float32), K, np.ones((4, 4)))
    with pytest.raises(BackendError, match="TSDFConfig.voxel_size"):
        TSDFConfig(voxel_size=-1.0)
    with pytest.raises(BackendError, match="TSDFConfig.max_depth"):
        TSDFConfig(min_depth=2.0, max_depth=1.0)


def test_render_mesh_image_shows_the_mesh_and_its_colours(tmp_path):
    from backend.mapping import render_mesh_image, write_mesh_image, write_ply

    # A red ground square (y = 0, KITTI's ground plane with y down) with a green wall on its far side.
    V = np.array([[-5, 0, -5], [5, 0, -5], [5, 0, 5], [-5, 0, 5],
                  [-5, 0, 5], [5, 0, 5], [5, -4, 5], [-5, -4, 5]], np.float64)
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int32)
    C = np.array([[220, 30, 30]] * 4 + [[30, 200, 30]] * 4, np.uint8)
    img = render_mesh_image(V, F, C, size=(160, 120), elevation_deg=60, azimuth_deg=-90)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert (img[0, 0] == 255).all() and (img[-1, -1] == 255).all()  # background
    covered = (img != 255).any(axis=2)
    assert 0.15 < covered.mean() < 0.9
    red = (img[..., 0] > 1.5 * img[..., 1]) & covered
    green = (img[..., 1] > 1.5 * img[..., 0]) & covered
    assert red.sum() > 500 and green.sum() > 100
    # seen from the near side, the far wall is above the ground in the image
    assert np.nonzero(green)[0].mean() < np.nonzero(red)[0].mean()
    with pytest.raises(BackendError, match="empty"):
        render_mesh_image(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    ply = write_ply(tmp_path / "m.ply", V, C, F)
    png = write_mesh_image(ply, tmp_path / "m.png", size=(80, 60))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(BackendError, match="no triangle mesh"):
        write_mesh_image(write_ply(tmp_path / "pts.ply", V, C), tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


def test_a_depth_map_without_valid_depth_fuses_nothing(frame, gt_poses):
    """After the first keyframe set the scale, one with no valid depth (all 0, all beyond the
    fusion's range) is skipped: Open3D would abort the run's map on it."""
    img, depth, _ = frame(FRAMES[0])
    tsdf = TSDFMap(TSDFConfig(voxel_size=0.05, max_depth=3.0))
    tsdf.integrate(img, depth, K, gt_poses[FRAMES[0]])
    blocks = tsdf.num_blocks
    tsdf.integrate(img, np.zeros_like(depth), K, gt_poses[FRAMES[0]])
    tsdf.integrate(img, np.full_like(depth, 9.0), K, gt_poses[FRAMES[0]])
    assert tsdf.num_integrated == 1 and tsdf.num_blocks == blocks
    empty = TSDFMap(TSDFConfig(voxel_size=0.05, max_depth=3.0))  # scale given: nothing to set it from
    empty.integrate(img, np.zeros_like(depth), K, np.eye(4))
    assert empty.num_integrated == 0 and empty.extract_mesh().vertices.shape == (0, 3)


def test_mesh_comparison_colours_the_map_by_its_distance(tmp_path):
    from backend.mesh_image import ERROR_COLOURS, write_mesh_comparison

    # the reference: a 4 m ground square (y = 0, y down); the map: the same square, its right half
    # lifted 0.3 m, moved by a known similarity that the comparison undoes
    xs = np.linspace(-2, 2, 21)
    gx, gz = np.meshgrid(xs, xs)
    V = np.stack([gx.ravel(), np.zeros(gx.size), gz.ravel()], axis=1)
    F = np.array([[r * 21 + c, r * 21 + c + 1, (r + 1) * 21 + c] for r in range(20) for c in range(20)]
                 + [[r * 21 + c + 1, (r + 1) * 21 + c + 1, (r + 1) * 21 + c] for r in range(20) for c in range(20)])
    lifted = V.copy()
    lifted[lifted[:, 0] > 0.05, 1] -= 0.3
    s, t = 2.0, np.array([1.0, 0.5, -3.0])
    ply = write_ply(tmp_path / "map.ply", (lifted - t) / s, np.full((len(V), 3), 150, np.uint8), F)
    png = write_mesh_comparison((V, F, None), ply, tmp_path / "cmp.png", s * np.eye(3), t,
                                size=(120, 90), elevation_deg=89.0, azimuth_deg=-90.0)
    img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
    assert img.shape == (90, 360, 3)
    err = img[:, 240:].astype(int)
    green = (err[..., 1] > err[..., 0] + 40) & (err[..., 1] > err[..., 2] + 40)
    red = (err[..., 0] > err[..., 1] + 60) & (err[..., 0] > err[..., 2] + 60)
    assert green.sum() > 300 and red.sum() > 300 and ERROR_COLOURS[0][1] > ERROR_COLOURS[0][0]
    # the lifted half is red, the half in place green: on opposite sides of the picture
    cols = np.arange(120)[None].repeat(90, 0)
    assert abs(cols[green].mean() - cols[red].mean()) > 20  # measured: 29 px apart (the square spans ~60)
    with pytest.raises(BackendError, match="mesh file not found"):
        write_mesh_comparison((V, F, None), tmp_path / "none.ply", tmp_path / "x.png", np.eye(3), np.zeros(3))
