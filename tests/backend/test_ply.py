"""backend.ply.read_ply: the arrays Open3D reads, bit for bit, without Open3D's copies."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from backend import ply
from backend.errors import BackendError
from backend.mapping import PlyWriter, render_mesh_image, write_mesh_image, write_ply


def _mesh(seed: int = 0, vertices: int = 500, faces: int = 900):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(vertices, 3)).astype(np.float32).astype(np.float64) * 10.0
    c = rng.integers(0, 256, size=(vertices, 3), dtype=np.uint8)
    f = rng.integers(0, vertices, size=(faces, 3)).astype(np.int64)
    return v, c, f


def test_a_plywriter_mesh_in_parts_reads_as_open3d_reads_it(tmp_path, monkeypatch):
    monkeypatch.setattr(ply, "CHUNK", 64)  # many chunks, and a last one that is not full
    path = tmp_path / "mesh.ply"
    parts = [_mesh(seed) for seed in range(3)]
    with PlyWriter(path, faces=True) as out:
        for v, c, f in parts:
            out.add(v, c, f)
    v, c, f = ply.read_ply(path)
    ref = o3d.io.read_triangle_mesh(str(path))
    assert v.dtype == np.float64 and c.dtype == np.uint8 and f.dtype == np.uint32
    assert np.array_equal(v, np.asarray(ref.vertices))
    assert np.array_equal(f, np.asarray(ref.triangles))
    assert np.array_equal(c, np.rint(np.asarray(ref.vertex_colors) * 255).astype(np.uint8))
    assert np.array_equal(f[: len(parts[0][2])], parts[0][2]) and len(v) == 1500

    v2, c2, f2 = ply.read_ply(path, colors=False, faces=False)
    assert np.array_equal(v2, v) and c2 is None and f2 is None


def test_open3d_written_meshes_and_clouds_read_the_same(tmp_path):
    v, c, f = _mesh(1)
    write_ply(tmp_path / "m.ply", v, c, f)  # Open3D's writer
    write_ply(tmp_path / "p.ply", v, c)
    rv, rc, rf = ply.read_ply(tmp_path / "m.ply")
    assert np.array_equal(rv, v) and np.array_equal(rc, c) and np.array_equal(rf, f)
    pv, pc, pf = ply.read_ply(tmp_path / "p.ply")
    assert np.array_equal(pv, v) and np.array_equal(pc, c) and pf is None


def test_other_layouts_are_left_to_the_caller_and_broken_files_are_errors(tmp_path):
    v, c, f = _mesh(2, vertices=20, faces=10)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    o3d.io.write_triangle_mesh(str(tmp_path / "ascii.ply"), mesh, write_ascii=True)
    assert ply.read_ply(tmp_path / "ascii.ply") is None
    quads = tmp_path / "quads.ply"
    quads.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                      b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                      + np.zeros(12, "<f4").tobytes() + bytes([4]) + np.arange(4, dtype="<i4").tobytes())
    assert ply.read_ply(quads) is None
    with PlyWriter(tmp_path / "cut.ply", faces=True) as out:
        out.add(v, c, f)
    data = (tmp_path / "cut.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-7])
    with pytest.raises(BackendError, match="truncated"):
        ply.read_ply(tmp_path / "cut.ply")
    with pytest.raises(BackendError, match="not found"):
        ply.read_ply(tmp_path / "missing.ply")


def test_the_mesh_picture_is_the_same_from_compact_arrays(tmp_path):
    # a small closed surface with float32 coordinates, as TSDF meshes have
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=3.0, resolution=20)
    v = np.asarray(sphere.vertices).astype(np.float32).astype(np.float64) + [1.0, -2.0, 30.0]
    f = np.asarray(sphere.triangles).astype(np.int64)
    c = np.random.default_rng(0).integers(0, 256, size=v.shape, dtype=np.uint8)
    before = render_mesh_image(v, f, c, size=(64, 48))  # float64 / int64, as the picture was made
    after = render_mesh_image(v.astype(np.float32), f.astype(np.uint32), c, size=(64, 48))
    assert np.array_equal(before, after) and (before < 255).any()

    import cv2

    with PlyWriter(tmp_path / "mesh.ply", faces=True) as out:
        out.add(v, c, f)
    png = write_mesh_image(tmp_path / "mesh.ply", tmp_path / "mesh.png", size=(64, 48))
    assert np.array_equal(cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB), before)


def test_a_full_disk_while_the_parts_are_written_names_the_file_and_leaves_nothing(tmp_path, monkeypatch):
    import errno
    import os
    import tempfile

    named = tempfile.NamedTemporaryFile
    budget = {"bytes": 2000}  # the disk fills up within the second part

    def small_disk(*args, **kwargs):
        part = named(*args, **kwargs)
        write = part.write

        def limited(data):
            data = bytes(memoryview(data))
            if len(data) > budget["bytes"]:
                write(data[: budget["bytes"]])
                budget["bytes"] = 0
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            budget["bytes"] -= len(data)
            return write(data)

        part.write = limited
        return part

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", small_disk)
    rng = np.random.default_rng(0)
    vertices, colors = rng.normal(size=(100, 3)), rng.integers(0, 255, (100, 3), dtype=np.uint8)
    faces = rng.integers(0, 100, (50, 3))
    with pytest.raises(BackendError, match=r"mesh\.ply: cannot write \(No space left on device\)"):
        with PlyWriter(tmp_path / "mesh.ply", faces=True) as mesh:
            mesh.add(vertices, colors, faces)
    assert list(tmp_path.iterdir()) == []  # neither the mesh nor its parts
