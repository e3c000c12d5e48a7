"""``scslam export``: a run's mesh, point cloud or trajectory in another format.

Geometry (``mesh.ply``, ``cloud.ply``) is read with Open3D and written as PLY or OBJ (meshes), or
PLY, PCD or XYZ (point clouds), the format following the destination's extension. Trajectories
are KITTI (12 numbers per line) or TUM (``t tx ty tz qx qy qz qw``) files; the source format is
told from its columns, the destination's from ``fmt`` or its extension (``.tum`` -> TUM, ``.txt``
or ``.kitti`` -> KITTI). KITTI to TUM needs timestamps: a file with one per line (as KITTI's
``times.txt``), or the TUM file of the same trajectory beside the source (``trajectory_opt.tum``
beside ``trajectory_opt.txt``, as a run folder holds). Every output is written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scslam.errors import DatasetError, OutputError
from scslam.io import write_with
from scslam.textlines import data_lines
from scslam.trajectory import read_kitti_poses, read_tum, write_kitti_poses, write_tum

MESH_SUFFIXES = (".ply", ".obj")
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")
TRAJECTORY_FORMATS = ("kitti", "tum")
_TRAJECTORY_SUFFIXES = {".tum": "tum", ".txt": "kitti", ".kitti": "kitti"}


def _check_dst(src: Path, dst: Path, overwrite: bool) -> None:
    if not src.is_file():
        raise DatasetError(f"{src}: file not found")
    if dst.exists() and not overwrite:
        raise OutputError(f"{dst}: exists (use --overwrite)")
    if dst.exists() and dst.resolve() == src.resolve():
        raise OutputError(f"{dst}: is the source file itself")


def _ply_faces(path: Path) -> int:
    """Number of faces a PLY header declares (0 for a point cloud)."""
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise DatasetError(f"{path}: not a PLY file")
        for _ in range(200):
            line = fh.readline()
            if not line or line.strip() == b"end_header":
                break
            parts = line.split()
            if len(parts) == 3 and parts[0] == b"element" and parts[1] == b"face":
                return int(parts[2])
    return 0


def _write_mesh_as(tmp: Path, name: str, mesh) -> bool:
    """Write ``mesh`` to ``tmp`` as Open3D would write a file called ``name``: an OBJ names its file in
    its header (``# object name:``), so it is written under ``name`` in a private folder beside
    ``tmp`` and moved onto it. Returns Open3D's success flag."""
    import tempfile

    import open3d as o3d

    with tempfile.TemporaryDirectory(prefix=".export.", dir=tmp.parent) as folder:
        named = Path(folder) / name
        ok = o3d.io.write_triangle_mesh(str(named), mesh, write_ascii=named.suffix.lower() == ".obj")
        if ok:
            os.replace(named, tmp)
        return ok


def export_geometry(src: str | os.PathLike, dst: str | os.PathLike, overwrite: bool = False) -> Path:
    """Convert a mesh (PLY/OBJ) to PLY/OBJ, or a point cloud (PLY/PCD/XYZ) to PLY/PCD/XYZ.

    Raises:
        DatasetError: missing or unreadable source.
        OutputError: an unsupported destination extension, or ``dst`` exists without ``overwrite``.
    """
    import open3d as o3d

    src, dst = Path(src), Path(dst)
    _check_dst(src, dst, overwrite)
    suffix, out = src.suffix.lower(), dst.suffix.lower()
    is_mesh = suffix == ".obj" or (suffix == ".ply" and _ply_faces(src) > 0)
    if is_mesh:
        if out not in MESH_SUFFIXES:
            raise OutputError(f"{dst}: a mesh is written as {' or '.join(MESH_SUFFIXES)}, not {out or 'no extension'}")
        mesh = o3d.io.read_triangle_mesh(str(src))
        if len(mesh.vertices) == 0:
            raise DatasetError(f"{src}: no vertices read (not a mesh Open3D can read)")
        return write_with(dst, lambda tmp: _write_mesh_as(tmp, dst.name, mesh))
    if suffix not in CLOUD_SUFFIXES:
        raise DatasetError(f"{src}: expected a .ply, .obj, .pcd or .xyz file")
    if out not in CLOUD_SUFFIXES:
        raise OutputError(f"{dst}: a point cloud is written as {', '.join(CLOUD_SUFFIXES)}, not {out or 'no extension'}")
    cloud = o3d.io.read_point_cloud(str(src))
    if len(cloud.points) == 0 and src.stat().st_size > 0 and suffix != ".ply":
        raise DatasetError(f"{src}: no points read")
    return write_with(dst, lambda tmp: o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=out == ".xyz"))


def trajectory_format(path: str | os.PathLike) -> str:
    """``"kitti"`` or ``"tum"`` from the number of columns of the first data line."""
    path = Path(path)
    for lineno, line in data_lines(path, "trajectory"):  # a file that is not text: one DatasetError
        n = len(line.split())
        if n == 12:
            return "kitti"
        if n == 8:
            return "tum"
        raise DatasetError(f"{path}:{lineno}: {n} columns; expected 12 (KITTI) or 8 (TUM)")
    raise DatasetError(f"{path}: trajectory file is empty")


def _read_times(path: Path, count: int) -> np.ndarray:
    rows = []
    for lineno, line in data_lines(path, "timestamps"):
        try:
            rows.append(float(line.split()[0]))
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: expected a timestamp in seconds") from None
    if len(rows) != count:
        raise DatasetError(f"{path}: holds {len(rows)} timestamps for {count} poses")
    return np.asarray(rows)


def export_trajectory(
    src: str | os.PathLike, dst: str | os.PathLike, fmt: str | None = None,
    timestamps: str | os.PathLike | None = None, overwrite: bool = False,
) -> Path:
    """Write the trajectory ``src`` (KITTI or TUM) to ``dst`` as ``fmt`` (``kitti`` / ``tum``).

    Args:
        fmt: destination format; default from ``dst``'s extension (``.tum``: TUM; ``.txt``,
            ``.kitti``: KITTI).
        timestamps: KITTI -> TUM: a file of one timestamp per line; default the ``.tum`` file
            beside ``src`` with the same stem.

    Raises:
        DatasetError: unreadable source, or missing / mismatched timestamps.
        OutputError: unknown format, or ``dst`` exists without ``overwrite``.
    """
    src, dst = Path(src), Path(dst)
    _check_dst(src, dst, overwrite)
    if fmt is None:
        fmt = _TRAJECTORY_SUFFIXES.get(dst.suffix.lower())
        if fmt is None:
            raise OutputError(f"{dst}: cannot tell the format from the extension; give kitti or tum")
    if fmt not in TRAJECTORY_FORMATS:
        raise OutputError(f"trajectory format {fmt!r}: expected kitti or tum")
    src_fmt = trajectory_format(src)
    if src_fmt == "tum":
        stamps, poses = read_tum(src)
    else:
        poses, stamps = read_kitti_poses(src), None
    if fmt == "kitti":
        return write_kitti_poses(dst, poses)
    if stamps is None:
        if timestamps is not None:
            stamps = _read_times(Path(timestamps), len(poses))
        else:
            sibling = src.with_suffix(".tum")
            if not sibling.is_file():
                raise DatasetError(
                    f"{src}: KITTI poses have no timestamps; give a timestamps file (one per line) "
                    f"or keep {sibling.name} beside it"
                )
            stamps, _sibling_poses = read_tum(sibling)
            if len(stamps) != len(poses):
                raise DatasetError(f"{sibling}: holds {len(stamps)} poses, {src} {len(poses)}")
    return write_tum(dst, stamps, poses)


def export(
    src: str | os.PathLike, dst: str | os.PathLike, *, fmt: str | None = None,
    timestamps: str | os.PathLike | None = None, overwrite: bool = False,
) -> Path:
    """Geometry (``.ply``, ``.obj``, ``.pcd``, ``.xyz``) or trajectory (anything else) export;
    see :func:`export_geometry` and :func:`export_trajectory`."""
    if Path(src).suffix.lower() in set(MESH_SUFFIXES) | set(CLOUD_SUFFIXES):
        if fmt is not None or timestamps is not None:
            raise OutputError(f"{dst}: format and timestamps apply to trajectories only; geometry follows the extension")
        return export_geometry(src, dst, overwrite=overwrite)
    return export_trajectory(src, dst, fmt=fmt, timestamps=timestamps, overwrite=overwrite)
