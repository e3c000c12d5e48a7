"""Dense map: TSDF fusion of keyframe colour and depth with the (optimised) keyframe poses.

Keyframes are fused one at a time into an Open3D ``t.geometry.VoxelBlockGrid`` (voxel blocks in
a hash map that grows as needed, on the CPU), so memory grows with the mapped volume, not with
the number of keyframes; nothing of a keyframe is kept after :meth:`TSDFMap.integrate` returns.
(The legacy ``ScalableTSDFVolume`` of open3d 0.20's wheel extracts empty meshes here.) The voxel size and truncation may be absolute, or
relative to the scene's depth scale (the median valid depth of the first fused keyframe), which
suits learned depth in network units. Meshes and point clouds come back as numpy arrays or are
written as PLY (atomically: a temporary file beside the target, then a rename).

This and :mod:`backend.mesh_image` (the mesh picture) are the back-end modules that import open3d.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from backend.config import TSDFConfig
from backend.errors import BackendError

# the mesh picture lives in backend.mesh_image; callers (and tests that patch it) use these names here
from backend.mesh_image import render_mesh_image, write_mesh_image
from backend.util import as_intrinsics, as_pose, colors_to_uint8, write_atomically


@dataclass
class MeshArrays:
    """A triangle mesh as arrays.

    Attributes:
        vertices: (V, 3) float64 world coordinates.
        faces: (F, 3) int32 vertex indices.
        colors: (V, 3) uint8 RGB.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray


#: Faces renumbered at a time by :meth:`TSDFMap.extract_mesh`.
_FACE_CHUNK = 1 << 18


class TSDFMap:
    """Incremental TSDF volume.

    Example::

        tsdf = TSDFMap(TSDFConfig())
        for kf in keyframes:
            tsdf.integrate(kf.image, kf.depth, K, poses[kf.id], scale=scales[kf.id])
        mesh = tsdf.extract_mesh()
        tsdf.write_mesh(run_dir / "mesh.ply")
    """

    def __init__(self, config: TSDFConfig | None = None) -> None:
        self.config = config if config is not None else TSDFConfig()
        self._volume: o3d.t.geometry.VoxelBlockGrid | None = None
        self._device = o3c.Device("CPU:0")
        self.voxel_size: float | None = None
        self.sdf_trunc: float | None = None
        self.depth_max: float | None = None
        self.num_integrated = 0

    def _create(self, depth: np.ndarray) -> None:
        c = self.config
        valid = depth[np.isfinite(depth) & (depth > c.min_depth)]
        if c.max_depth is not None:
            valid = valid[valid <= c.max_depth]
        if c.voxel_size is None or c.max_depth is None:
            if valid.size == 0:
                raise BackendError(
                    "integrate: the first keyframe has no valid depth to set the scale"
                )
            reference = float(np.median(valid))
        self.voxel_size = (
            float(c.voxel_size) if c.voxel_size is not None else reference / c.voxels_per_depth
        )
        self.depth_max = (
            float(c.max_depth) if c.max_depth is not None else c.max_depth_factor * reference
        )
        self.sdf_trunc = float(c.truncation_voxels) * self.voxel_size
        self._volume = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=self.voxel_size,
            block_resolution=int(c.block_resolution),
            block_count=int(c.initial_blocks),
            device=self._device,
        )

    def integrate(
        self,
        image: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        T_world_cam: np.ndarray,
        scale: float = 1.0,
    ) -> None:
        """Fuse one keyframe.

        Args:
            image: (H, W, 3) uint8 RGB; resized to the depth map's size if it differs.
            depth: (h, w) float depth (0, negative or non-finite = invalid).
            K: (3, 3) intrinsics of the depth map's resolution (h, w).
            T_world_cam: (4, 4) camera pose.
            scale: multiplies the depth (the keyframe's Sim(3) scale from the pose graph).

        A depth map with no valid pixel within the fusion's range fuses nothing (and is not
        counted in ``num_integrated``).
        """
        depth = np.asarray(depth)
        if depth.ndim == 3 and depth.shape[-1] == 1:
            depth = depth[..., 0]
        if depth.ndim != 2:
            raise BackendError(f"integrate: expected an (H, W) depth map, got shape {depth.shape}")
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise BackendError(
                f"integrate: expected a uint8 HxWx3 RGB image, got {image.dtype} {image.shape}"
            )
        if not (np.isfinite(scale) and scale > 0):
            raise BackendError(f"integrate: scale must be positive, got {scale}")
        K = as_intrinsics(K, "integrate: K")
        T = as_pose(T_world_cam, "integrate: T_world_cam")
        h, w = depth.shape
        if image.shape[:2] != (h, w):
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        d = depth.astype(np.float32) * np.float32(scale)
        d[~np.isfinite(d) | (d <= self.config.min_depth)] = 0.0
        if self._volume is None:
            self._create(d)
        if not np.any((d > 0) & (d <= self.depth_max)):
            return  # nothing to fuse (Open3D refuses a depth map that touches no voxel block)
        depth_t = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d), device=self._device))
        color = np.ascontiguousarray(image, dtype=np.float32) / np.float32(255.0)
        color_t = o3d.t.geometry.Image(o3c.Tensor(color, device=self._device))
        K_t = o3c.Tensor(K, dtype=o3c.float64)
        T_cam_world = o3c.Tensor(np.linalg.inv(T), dtype=o3c.float64)
        trunc = float(self.config.truncation_voxels)
        try:
            blocks = self._volume.compute_unique_block_coordinates(
                depth_t, K_t, T_cam_world, 1.0, self.depth_max, trunc
            )
        except RuntimeError as exc:  # Open3D aborts on a depth map that touches no voxel block
            if "No block is touched" in str(exc):
                return
            raise BackendError(f"integrate: Open3D: {' '.join(str(exc).split())}") from None
        self._volume.integrate(
            blocks, depth_t, color_t, K_t, K_t, T_cam_world, 1.0, self.depth_max, trunc
        )
        self.num_integrated += 1

    @property
    def num_blocks(self) -> int:
        """Voxel blocks allocated so far (each ``block_resolution**3`` voxels of 20 bytes)."""
        return 0 if self._volume is None else int(self._volume.hashmap().size())

    def extract_mesh(self) -> MeshArrays:
        """Marching-cubes mesh of the fused surface (empty arrays before any keyframe is fused)."""
        if self._volume is None or self.num_blocks == 0:
            return MeshArrays(
                np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8)
            )
        mesh = self._volume.extract_triangle_mesh(weight_threshold=self._weight_threshold())
        if "positions" not in mesh.vertex or len(mesh.vertex.positions) == 0:
            return MeshArrays(
                np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8)
            )
        vertices = mesh.vertex.positions.numpy().astype(np.float64)
        colors = colors_to_uint8(mesh.vertex.colors.numpy())
        # Marching cubes runs multi-threaded: sort for an output that is the same run to run.
        order = np.lexsort(vertices.T[::-1])
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        # the faces renumbered straight from Open3D's int64 indices into int32, a chunk at a time
        # (a full submap's mesh is large: no int64 copies of it), then Open3D's mesh is let go
        indices = mesh.triangle.indices.numpy()
        faces = np.empty(indices.shape, np.int32)
        for i in range(0, len(indices), _FACE_CHUNK):
            faces[i : i + _FACE_CHUNK] = rank[indices[i : i + _FACE_CHUNK]]
        del indices, mesh, rank
        faces = faces[np.lexsort(faces.T[::-1])]
        return MeshArrays(vertices[order], faces, colors[order])

    def release(self) -> None:
        """Free the volume (its voxel blocks); the figures (``voxel_size``, ``depth_max``,
        ``num_integrated``) stay, and the map extracts as empty from then on."""
        self._volume = None

    def _weight_threshold(self) -> float:
        # open3d keeps voxels whose weight is strictly above the threshold; weights count
        # integrations, so half a unit below the wanted count keeps exactly those seen enough.
        return float(self.config.min_observations) - 0.5

    def extract_point_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface points of the fused volume: ((N, 3) float64 points, (N, 3) uint8 RGB)."""
        if self._volume is None or self.num_blocks == 0:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        cloud = self._volume.extract_point_cloud(weight_threshold=self._weight_threshold())
        if "positions" not in cloud.point or len(cloud.point.positions) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        points = cloud.point.positions.numpy().astype(np.float64)
        order = np.lexsort(points.T[::-1])
        return points[order], colors_to_uint8(cloud.point.colors.numpy())[order]

    def write_mesh(self, path: str | os.PathLike) -> Path:
        """Write the mesh as binary PLY at ``path`` (atomically); returns the path."""
        m = self.extract_mesh()
        return write_ply(path, m.vertices, m.colors, m.faces)

    def write_point_cloud(self, path: str | os.PathLike) -> Path:
        """Write the point cloud as binary PLY at ``path`` (atomically); returns the path."""
        points, colors = self.extract_point_cloud()
        return write_ply(path, points, colors)


class PlyWriter:
    """A binary PLY written part by part, holding only the part being added.

    The layout is Open3D's: vertices ``double x, y, z, uchar red, green, blue``; with
    ``faces``, triangles as ``list uchar uint vertex_indices``. Each :meth:`add` appends to
    temporary files beside ``path``; :meth:`close` writes the header with the totals and the
    data (atomically: a temporary file, then a rename) and removes them; :meth:`discard` only
    removes them. As a context manager it closes, or discards on an exception.

    Example::

        with PlyWriter(run_dir / "mesh.ply", faces=True) as ply:
            for part in parts:
                ply.add(part.vertices, part.colors, part.faces)
    """

    VERTEX = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    FACE = np.dtype([("n", "u1"), ("v", "<u4", (3,))])

    def __init__(self, path: str | os.PathLike, faces: bool = False) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".ply":
            raise BackendError(f"{self.path}: expected a .ply file name")
        if not self.path.parent.is_dir():
            raise BackendError(f"{self.path.parent}: output folder does not exist")
        self.num_vertices = 0
        self.num_faces = 0
        self._parts: dict[str, Any] = {}
        try:
            self._parts["vertex"] = self._temporary("vertex")
            if faces:
                self._parts["face"] = self._temporary("face")
        except BackendError:
            self.discard()
            raise

    def _temporary(self, what: str):
        try:
            return tempfile.NamedTemporaryFile(
                dir=self.path.parent, prefix=f".{self.path.stem}.", suffix=f".{what}", delete=False
            )
        except OSError as exc:
            raise self._error(exc) from None

    def _error(self, exc: OSError) -> BackendError:
        """A failed write of the parts (a full disk...) as a :class:`BackendError` naming the file."""
        return BackendError(f"{self.path}: cannot write ({exc.strerror or exc})")

    def _write(self, what: str, records: np.ndarray) -> None:
        try:
            self._parts[what].write(records.view(np.uint8))  # the records' own bytes, not a copy
        except OSError as exc:
            raise self._error(exc) from None

    def add(self, vertices: np.ndarray, colors: np.ndarray, faces: np.ndarray | None = None) -> None:
        """Append a part: ``vertices`` (N, 3) float, ``colors`` (N, 3) uint8, ``faces`` (F, 3)
        indices into this part's vertices (meshes only)."""
        if colors is None:
            raise BackendError(f"{self.path}: colors must be uint8 (N, 3) like the vertices")
        if ("face" in self._parts) != (faces is not None):
            raise BackendError(f"{self.path}: faces given to a point-cloud writer, or missing for a mesh")
        vertices, colors, faces = _checked_arrays(self.path, vertices, colors, faces)
        records = np.empty(len(vertices), self.VERTEX)
        for k, axis in enumerate("xyz"):
            records[axis] = vertices[:, k]
        for k, channel in enumerate(("red", "green", "blue")):
            records[channel] = colors[:, k]
        if faces is not None:
            tri = np.empty(len(faces), self.FACE)
            tri["n"] = 3
            tri["v"] = faces  # (non-negative, checked) then offset in place: no int64 copies of a large part
            tri["v"] += np.uint32(self.num_vertices)
            self._write("face", tri)
            self.num_faces += len(faces)
        self._write("vertex", records)
        self.num_vertices += len(vertices)

    def _header(self) -> bytes:
        lines = ["ply", "format binary_little_endian 1.0", f"element vertex {self.num_vertices}"]
        lines += [f"property double {a}" for a in "xyz"] + [f"property uchar {c}" for c in ("red", "green", "blue")]
        if "face" in self._parts:
            lines += [f"element face {self.num_faces}", "property list uchar uint vertex_indices"]
        return ("\n".join(lines + ["end_header"]) + "\n").encode("ascii")

    def close(self) -> Path:
        """Write the file; returns its path."""

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as out:
                out.write(self._header())
                for part in self._parts.values():
                    part.flush()  # an OSError here (the last buffered bytes) is the atomic writer's to name
                    with open(part.name, "rb") as src:
                        shutil.copyfileobj(src, out, 1 << 20)

        try:
            return write_atomically(self.path, write)
        finally:
            self.discard()

    def discard(self) -> None:
        """Remove the temporary files (nothing is written)."""
        for part in self._parts.values():
            with contextlib.suppress(OSError):  # a full disk fails the flush of the last buffered bytes
                part.close()
            Path(part.name).unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()





def _checked_arrays(path: Path, vertices, colors, faces):
    """``(vertices (N, 3) float64, colors (N, 3) uint8 or None, faces (F, 3) or None)``, checked;
    a :class:`BackendError` naming ``path`` otherwise."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise BackendError(f"{path}: vertices must be (N, 3), got {vertices.shape}")
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != vertices.shape or colors.dtype != np.uint8:
            raise BackendError(f"{path}: colors must be uint8 (N, 3) like the vertices")
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise BackendError(f"{path}: faces must be (F, 3), got {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise BackendError(f"{path}: face indices out of range")
    return vertices, colors, faces

def write_ply(
    path: str | os.PathLike,
    vertices: np.ndarray,
    colors: np.ndarray | None = None,
    faces: np.ndarray | None = None,
) -> Path:
    """Write a point cloud or, with ``faces``, a triangle mesh as binary PLY (atomically).

    Args:
        path: target ``.ply`` file; its folder must exist.
        vertices: (N, 3) float coordinates.
        colors: optional (N, 3) uint8 RGB.
        faces: optional (F, 3) int vertex indices.
    """
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise BackendError(f"{path}: expected a .ply file name")
    vertices, colors, faces = _checked_arrays(path, vertices, colors, faces)
    if faces is not None:
        geometry = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces.astype(np.int32))
        )
        if colors is not None:
            geometry.vertex_colors = o3d.utility.Vector3dVector(colors / 255.0)
        return write_atomically(
            path, lambda tmp: o3d.io.write_triangle_mesh(str(tmp), geometry, write_ascii=False)
        )
    geometry = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vertices))
    if colors is not None:
        geometry.colors = o3d.utility.Vector3dVector(colors / 255.0)
    return write_atomically(
        path, lambda tmp: o3d.io.write_point_cloud(str(tmp), geometry, write_ascii=False)
    )


__all__ = ["MeshArrays", "PlyWriter", "TSDFMap", "render_mesh_image", "write_mesh_image", "write_ply"]
