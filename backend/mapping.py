"""Dense map: TSDF fusion of keyframe colour and depth with the (optimised) keyframe poses.

Keyframes are fused one at a time into an Open3D ``t.geometry.VoxelBlockGrid`` (voxel blocks in
a hash map that grows as needed, on the CPU), so memory grows with the mapped volume, not with
the number of keyframes; nothing of a keyframe is kept after :meth:`TSDFMap.integrate` returns.
(The legacy ``ScalableTSDFVolume`` of open3d 0.20's wheel extracts empty meshes here.) The voxel size and truncation may be absolute, or
relative to the scene's depth scale (the median valid depth of the first fused keyframe), which
suits learned depth in network units. Meshes and point clouds come back as numpy arrays or are
written as PLY (atomically: a temporary file beside the target, then a rename).

This is the only back-end module that imports open3d.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Self

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from backend.util import as_intrinsics, as_pose, write_atomically
from backend.config import TSDFConfig
from backend.errors import BackendError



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
        depth_t = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d), device=self._device))
        color = np.ascontiguousarray(image, dtype=np.float32) / np.float32(255.0)
        color_t = o3d.t.geometry.Image(o3c.Tensor(color, device=self._device))
        K_t = o3c.Tensor(K, dtype=o3c.float64)
        T_cam_world = o3c.Tensor(np.linalg.inv(T), dtype=o3c.float64)
        trunc = float(self.config.truncation_voxels)
        blocks = self._volume.compute_unique_block_coordinates(
            depth_t, K_t, T_cam_world, 1.0, self.depth_max, trunc
        )
        self._volume.integrate(
            blocks, depth_t, color_t, K_t, K_t, T_cam_world, 1.0, self.depth_max, trunc
        )
        self.num_integrated += 1

    @property
    def num_blocks(self) -> int:
        """Voxel blocks allocated so far (each ``block_resolution**3`` voxels of 20 bytes)."""
        return 0 if self._volume is None else int(self._volume.hashmap().size())

    def extract_mesh(self) -> MeshArrays:
        """Marching-cubes mesh of the fused surface (empty arrays before any keyframe)."""
        if self._volume is None:
            return MeshArrays(
                np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8)
            )
        mesh = self._volume.extract_triangle_mesh(weight_threshold=self._weight_threshold())
        if "positions" not in mesh.vertex or len(mesh.vertex.positions) == 0:
            return MeshArrays(
                np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8)
            )
        vertices = mesh.vertex.positions.numpy().astype(np.float64)
        colors = _to_uint8(mesh.vertex.colors.numpy())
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
        if self._volume is None:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        cloud = self._volume.extract_point_cloud(weight_threshold=self._weight_threshold())
        if "positions" not in cloud.point or len(cloud.point.positions) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        points = cloud.point.positions.numpy().astype(np.float64)
        order = np.lexsort(points.T[::-1])
        return points[order], _to_uint8(cloud.point.colors.numpy())[order]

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
        self._parts = {"vertex": self._temporary("vertex")}
        if faces:
            self._parts["face"] = self._temporary("face")

    def _temporary(self, what: str):
        return tempfile.NamedTemporaryFile(
            dir=self.path.parent, prefix=f".{self.path.stem}.", suffix=f".{what}", delete=False
        )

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
            self._parts["face"].write(tri.view(np.uint8))  # the records' own bytes, not a copy
            self.num_faces += len(faces)
        self._parts["vertex"].write(records.view(np.uint8))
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
                    part.flush()
                    with open(part.name, "rb") as src:
                        shutil.copyfileobj(src, out, 1 << 20)

        try:
            return write_atomically(self.path, write)
        finally:
            self.discard()

    def discard(self) -> None:
        """Remove the temporary files (nothing is written)."""
        for part in self._parts.values():
            part.close()
            Path(part.name).unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def _to_uint8(colors: np.ndarray) -> np.ndarray:
    if colors.size == 0:
        return np.zeros((0, 3), np.uint8)
    return np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8)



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


def render_mesh_image(
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
    size: tuple[int, int] = (960, 720),
    elevation_deg: float = 55.0,
    azimuth_deg: float = 30.0,
    up: tuple[float, float, float] = (0.0, -1.0, 0.0),
) -> np.ndarray:
    """Ray-cast a coloured triangle mesh from an oblique virtual camera, without a display.

    The camera looks at the mesh's centre from ``elevation_deg`` above the ground plane (the plane
    normal to ``up``; KITTI's camera frame has y pointing down, hence ``up = -y``) at azimuth
    ``azimuth_deg``, far enough for the whole mesh to fit. Pixels are the interpolated vertex
    colour (grey without colours) shaded by a head light and a sky light (Lambertian, two-sided);
    the background is white.

    Args:
        vertices: ``(V, 3)`` float; faces: ``(F, 3)`` int; colors: ``(V, 3)`` uint8 or None.
        size: ``(W, H)`` of the image.

    Returns:
        ``(H, W, 3)`` uint8 RGB.

    Raises:
        BackendError: an empty mesh or bad shapes.
    """
    # float32 vertices and uint32 faces stay as they are (a long run's mesh is large); any other
    # type is taken as float64 / int64
    V = np.asarray(vertices)
    V = (V if V.dtype == np.float32 else np.asarray(V, np.float64)).reshape(-1, 3)
    F = np.asarray(faces)
    F = (F if F.dtype in (np.uint32, np.int64) else np.asarray(F, np.int64)).reshape(-1, 3)
    if len(V) == 0 or len(F) == 0:
        raise BackendError("render_mesh_image: the mesh is empty (no vertices or faces)")
    if F.min() < 0 or F.max() >= len(V):
        raise BackendError(f"render_mesh_image: face indices outside 0..{len(V) - 1}")
    C = (np.full((len(V), 3), 180, np.uint8) if colors is None else np.asarray(colors, np.uint8).reshape(-1, 3))
    if len(C) != len(V):
        raise BackendError(f"render_mesh_image: {len(C)} colours for {len(V)} vertices")
    W, H = int(size[0]), int(size[1])
    u = np.asarray(up, np.float64)
    u /= np.linalg.norm(u)
    # Robust extent: ignore the outermost 0.5 % of vertices (stray far surfaces).
    # (a column at a time, in float64: the figures np.percentile(V, q, axis=0) gives, a column's copy at once)
    lo = np.array([np.percentile(V[:, k].astype(np.float64), 0.5) for k in range(3)])
    hi = np.array([np.percentile(V[:, k].astype(np.float64), 99.5) for k in range(3)])
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
    # Ground-plane basis orthogonal to up.
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = a - u * (a @ u)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    to_cam = np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * u
    fov = np.radians(40.0)
    dist = radius / np.sin(fov / 2) * 1.05
    eye = centre + to_cam * dist
    fwd = (centre - eye) / np.linalg.norm(centre - eye)
    right = np.cross(fwd, u)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    f = 0.5 * min(W, H) / np.tan(fov / 2)
    px, py = np.meshgrid((np.arange(W) - (W - 1) / 2) / f, (np.arange(H) - (H - 1) / 2) / f)
    dirs = fwd[None] + px.reshape(-1, 1) * right[None] + py.reshape(-1, 1) * down[None]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    rays = np.concatenate([np.broadcast_to(eye, dirs.shape), dirs], axis=1).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    # Embree copies the triangles into its own buffers: the float32 / uint32 arrays are shared, not copied again
    scene.add_triangles(o3c.Tensor.from_numpy(np.ascontiguousarray(V, np.float32)),
                        o3c.Tensor.from_numpy(np.ascontiguousarray(F, np.uint32)))
    hit = scene.cast_rays(o3c.Tensor(rays))
    t = hit["t_hit"].numpy()
    ok = np.isfinite(t)
    img = np.full((H * W, 3), 255.0)
    if ok.any():
        prim = hit["primitive_ids"].numpy()[ok].astype(np.int64)
        uv = hit["primitive_uvs"].numpy()[ok]
        tri = F[prim]
        w0 = 1.0 - uv[:, 0] - uv[:, 1]
        col = (w0[:, None] * C[tri[:, 0]] + uv[:, :1] * C[tri[:, 1]] + uv[:, 1:2] * C[tri[:, 2]])
        n = hit["primitive_normals"].numpy()[ok].astype(np.float64)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        head = np.abs(np.sum(n * dirs[ok], axis=1))
        sky = np.abs(n @ u)
        shade = 0.35 + 0.4 * head + 0.25 * sky
        img[ok] = col * shade[:, None]
    return np.clip(img, 0, 255).reshape(H, W, 3).astype(np.uint8)


def write_mesh_image(mesh_path: str | os.PathLike, png_path: str | os.PathLike, **kwargs) -> Path:
    """Render a PLY mesh (:func:`render_mesh_image`) into a PNG, atomically; returns the PNG path.

    Raises:
        BackendError: the mesh cannot be read or is empty, or the PNG cannot be written.
    """
    mesh_path, png_path = Path(mesh_path), Path(png_path)
    if not mesh_path.is_file():
        raise BackendError(f"{mesh_path}: mesh file not found")
    V, C, F = _read_mesh_arrays(mesh_path)
    if len(V) == 0 or F is None or len(F) == 0:
        raise BackendError(f"{mesh_path}: no triangle mesh in the file (empty or not a mesh PLY)")
    img = render_mesh_image(V, F, C, **kwargs)
    del V, C, F

    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise BackendError(f"{png_path}: cannot write the PNG")

    return write_atomically(png_path, write)


def _read_mesh_arrays(mesh_path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``(vertices (V, 3), colors (V, 3) uint8 or None, faces (F, 3))`` of a mesh file, as compact
    as they come: a binary PLY (:func:`backend.ply.read_ply`) gives uint32 faces and, where every
    coordinate is a float32 value (TSDF meshes are), float32 vertices; anything else is read by
    Open3D (float64, int64)."""
    from backend.ply import read_ply

    arrays = read_ply(mesh_path)
    if arrays is None:
        mesh = o3d.io.read_triangle_mesh(str(mesh_path))
        V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles, np.int64)
        C = _to_uint8(np.asarray(mesh.vertex_colors)) if mesh.has_vertex_colors() else None
        return V, C, F
    V, C, F = arrays
    V32 = V.astype(np.float32)
    if np.array_equal(V32, V):  # the same values: the picture is the same from either
        V = V32
    return V, C, F
