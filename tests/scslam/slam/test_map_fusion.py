"""The map after the solve (:mod:`scslam.slam.mapping`): TSDF submaps in bounded memory, into PLY
files or into memory."""

from __future__ import annotations

import numpy as np
import pytest

from backend.mapping import TSDFConfig
from scslam.slam.keyframes import KeyframeRecord, KeyframeStore
from scslam.slam.mapping import build_map, build_map_in_memory


def wall_keyframes(tmp_path, n: int = 40):
    """Keyframes 1 m apart sliding along a textured wall about 5 m ahead, slightly tilted
    (spilled to ``tmp_path`` as a run does)."""
    Kw = np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (48, 64 + 8 * n, 3), dtype=np.uint8)
    store = KeyframeStore(tmp_path)
    records, poses = [], {}
    for k in range(n):
        T = np.eye(4)
        T[0, 3] = float(k)
        depth = np.repeat(5.0 + 0.02 * (np.arange(48, dtype=np.float32)[:, None] - 24), 64, axis=1)
        path = store.put(k, np.ascontiguousarray(texture[:, 8 * k: 8 * k + 64]), depth)
        assert path == tmp_path / f"kf_{k:06d}.npz" and path.is_file()
        records.append(KeyframeRecord(k, 3 * k, T, 5.0, (), path))
        poses[k] = T
    return records, store, poses, Kw


def test_map_in_submaps_bounds_the_volume_and_writes_their_union(tmp_path):
    import open3d as o3d

    records, store, poses, Kw = wall_keyframes(tmp_path)
    scales = dict.fromkeys(poses, 1.0)
    config = TSDFConfig(voxels_per_depth=64.0)
    one = build_map(records, store, poses, scales, Kw, (64, 48), config, tmp_path / "one.ply",
                    tmp_path / "one_cloud.ply")
    parts = build_map(records, store, poses, scales, Kw, (64, 48), config, tmp_path / "parts.ply",
                      tmp_path / "parts_cloud.ply", max_blocks=one.max_blocks // 3)
    assert one.submaps == 1 and parts.submaps >= 3
    assert parts.max_blocks < one.max_blocks / 2  # the budget plus what one keyframe added
    single = o3d.io.read_triangle_mesh(str(tmp_path / "one.ply"))
    union = o3d.io.read_triangle_mesh(str(tmp_path / "parts.ply"))
    V, F = np.asarray(union.vertices), np.asarray(union.triangles)
    assert (len(V), len(F)) == (parts.vertices, parts.faces) and len(F) >= len(single.triangles)
    np.testing.assert_allclose(V[:, 2], 5.0, atol=0.7)  # every submap's surface is the wall
    # together the submaps cover the wall as far as the single volume does
    ext_single = np.asarray(single.vertices)[:, 0].min(), np.asarray(single.vertices)[:, 0].max()
    assert V[:, 0].min() == pytest.approx(ext_single[0], abs=0.1)
    assert V[:, 0].max() == pytest.approx(ext_single[1], abs=0.1)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "parts_cloud.ply"))
    assert len(cloud.points) == parts.points > 0


def test_map_in_memory_equals_the_files(tmp_path):
    import open3d as o3d

    records, store, poses, Kw = wall_keyframes(tmp_path, n=12)
    scales = dict.fromkeys(poses, 1.0)
    config = TSDFConfig(voxels_per_depth=64.0)
    on_disk = build_map(records, store, poses, scales, Kw, (64, 48), config, tmp_path / "mesh.ply",
                        tmp_path / "cloud.ply", max_blocks=200)
    in_memory = build_map_in_memory(records, store, poses, scales, Kw, (64, 48), config, max_blocks=200)
    assert in_memory.summary == on_disk and on_disk.submaps >= 2  # faces of later submaps are offset
    mesh = in_memory.mesh()
    assert isinstance(mesh, o3d.geometry.TriangleMesh)
    written = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    np.testing.assert_allclose(np.asarray(mesh.vertices), np.asarray(written.vertices))
    np.testing.assert_array_equal(np.asarray(mesh.triangles), np.asarray(written.triangles))
    np.testing.assert_allclose(np.asarray(mesh.vertex_colors), np.asarray(written.vertex_colors), atol=1e-6)
    assert len(in_memory.point_cloud().points) == on_disk.points
    in_memory.write(tmp_path / "again.ply", tmp_path / "again_cloud.ply")
    assert (tmp_path / "again.ply").read_bytes() == (tmp_path / "mesh.ply").read_bytes()
    assert (tmp_path / "again_cloud.ply").read_bytes() == (tmp_path / "cloud.ply").read_bytes()


def test_a_depth_given_for_each_keyframe_is_fused_instead_of_the_stored_one(tmp_path):
    import open3d as o3d

    records, store, poses, Kw = wall_keyframes(tmp_path, n=12)
    scales = dict.fromkeys(poses, 1.0)
    config = TSDFConfig(voxels_per_depth=64.0, max_depth=20.0)
    seen = []

    def nearer(kf_id, image, depth):  # the wall at 3 m instead of 5
        seen.append((kf_id, image.shape, depth.shape))
        return np.full_like(depth, 3.0)

    build_map(records, store, poses, scales, Kw, (64, 48), config, tmp_path / "mesh.ply", tmp_path / "cloud.ply",
              depth_for=nearer)
    assert seen == [(k, (48, 64, 3), (48, 64)) for k in range(12)]
    V = np.asarray(o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply")).vertices)
    np.testing.assert_allclose(V[:, 2], 3.0, atol=0.2)
    assert store.load(0)[1].mean() == pytest.approx(4.99, abs=1e-4)  # the stored depth (tilted wall) is left as it was
