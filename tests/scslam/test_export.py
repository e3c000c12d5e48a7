"""`scslam.export.export_geometry` on a small mesh."""

import pytest

o3d = pytest.importorskip("open3d")


def test_obj_header_names_the_final_file(tmp_path):
    from scslam.export import export_geometry

    src = tmp_path / "mesh.ply"
    assert o3d.io.write_triangle_mesh(str(src), o3d.geometry.TriangleMesh.create_box())
    dst = export_geometry(src, tmp_path / "room.obj")
    header = [line for line in dst.read_text().splitlines() if line.startswith("# object name:")]
    assert header == ["# object name: room"]
    assert len(o3d.io.read_triangle_mesh(str(dst)).triangles) == 12
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply", "room.obj"]  # no temporary left
