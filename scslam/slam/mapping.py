"""The dense map, built after the solve: keyframe depths fused into TSDF submaps with the
optimised poses, so loop closures correct the mesh too.

Keyframes are read back from the :class:`~scslam.slam.keyframes.KeyframeStore` and fused one at a
time, in order. With ``max_blocks``, a volume that holds that many voxel blocks is closed: its
mesh and surface points go to the outputs and fusion goes on in an empty volume of the same voxel
size, so memory stays bounded however long the run. The outputs are PLY files written part by part
(:func:`build_map`) or arrays in memory (:func:`build_map_in_memory`, an :class:`InMemoryMap`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from backend.mapping import PlyWriter, TSDFConfig, TSDFMap
from frontend.geometry import scale_intrinsics
from scslam.slam.keyframes import KeyframeRecord, KeyframeStore


class MapCancelled(Exception):
    """The fusion stopped before its next keyframe because ``cancel()`` said so; nothing is written."""


@dataclass
class MapSummary:
    """What the fusion fused and wrote: TSDF submaps, the voxel blocks of the largest,
    and the vertices, faces and points written."""

    submaps: int
    max_blocks: int
    vertices: int
    faces: int
    points: int
    depth_max: float | None = None  #: the fusion's depth cut-off (depth units), set by the first keyframe


class GeometrySink(Protocol):
    """Where the parts of a mesh or point cloud go (a :class:`backend.mapping.PlyWriter`, a
    :class:`GeometryParts`)."""

    num_vertices: int
    num_faces: int

    def add(self, vertices: np.ndarray, colors: np.ndarray, faces: np.ndarray | None = None) -> None: ...


class GeometryParts:
    """Parts of a mesh (``faces=True``) or point cloud gathered in memory, as
    :class:`backend.mapping.PlyWriter` gathers them in a file (faces index the part's vertices)."""

    def __init__(self, faces: bool = False):
        self._vertices: list[np.ndarray] = []
        self._colors: list[np.ndarray] = []
        self._faces: list[np.ndarray] | None = [] if faces else None
        self.num_vertices = 0
        self.num_faces = 0

    def add(self, vertices: np.ndarray, colors: np.ndarray, faces: np.ndarray | None = None) -> None:
        """``vertices (N, 3)`` float, ``colors (N, 3)`` uint8, ``faces (F, 3)`` (meshes only)."""
        if self._faces is not None:
            faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
            self._faces.append(faces + self.num_vertices)
            self.num_faces += len(faces)
        self._vertices.append(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
        self._colors.append(np.asarray(colors, dtype=np.uint8).reshape(-1, 3))
        self.num_vertices += len(self._vertices[-1])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(vertices (V, 3) float64, colors (V, 3) uint8, faces (F, 3) int32 or None)``."""
        vertices = np.concatenate(self._vertices) if self._vertices else np.zeros((0, 3))
        colors = np.concatenate(self._colors) if self._colors else np.zeros((0, 3), np.uint8)
        if self._faces is None:
            return vertices, colors, None
        faces = np.concatenate(self._faces) if self._faces else np.zeros((0, 3), np.int64)
        return vertices, colors, faces.astype(np.int32)


class SubmapFusion:
    """TSDF fusion in submaps of at most ``max_blocks`` voxel blocks (0: one volume), each closed
    into ``mesh`` and ``cloud`` when full; :meth:`finish` closes the last one.

    Args:
        K: ``(3, 3)`` intrinsics of the ``image_size = (W, H)`` images (scaled to each depth map).
    """

    def __init__(self, K: np.ndarray, image_size: tuple[int, int], config: TSDFConfig, mesh: GeometrySink,
                 cloud: GeometrySink, max_blocks: int = 0):
        if max_blocks:
            config = dataclasses.replace(config, initial_blocks=int(max_blocks) + int(max_blocks) // 8)
        self.K, self.image_size, self.config, self.max_blocks = K, tuple(image_size), config, int(max_blocks)
        self.mesh, self.cloud = mesh, cloud
        self.tsdf = TSDFMap(config)
        self.summary = MapSummary(0, 0, 0, 0, 0)

    def integrate(self, image: np.ndarray, depth: np.ndarray, T_world_kf: np.ndarray, scale: float = 1.0) -> None:
        """Fuse ``image (H, W, 3)`` uint8 and ``depth (h, w)`` float32 (any resolution) seen from
        ``T_world_kf (4, 4)`` with Sim(3) ``scale``."""
        W, H = self.image_size
        h, w = depth.shape
        K_depth = self.K if (w, h) == (W, H) else np.asarray(scale_intrinsics(self.K, w / W, h / H))
        self.tsdf.integrate(image, depth, K_depth, T_world_kf, scale=scale)
        if self.max_blocks and self.tsdf.num_blocks >= self.max_blocks:
            self._close()
            # the next submaps keep the first one's voxel size and depth range
            self.config = dataclasses.replace(self.config, voxel_size=self.tsdf.voxel_size,
                                              max_depth=self.tsdf.depth_max)
            self.tsdf = TSDFMap(self.config)

    def _close(self) -> None:
        m = self.tsdf.extract_mesh()
        points, colors = self.tsdf.extract_point_cloud()
        s = self.summary
        s.submaps += 1
        s.max_blocks = max(s.max_blocks, self.tsdf.num_blocks)
        if s.depth_max is None:
            s.depth_max = self.tsdf.depth_max
        self.tsdf.release()  # the volume's blocks go before its mesh and cloud are written
        self.mesh.add(m.vertices, m.colors, m.faces)
        del m
        self.cloud.add(points, colors)

    def finish(self) -> MapSummary:
        """Close the last submap; the summary of everything fused."""
        if self.tsdf.num_integrated or not self.summary.submaps:
            self._close()
        s = self.summary
        s.vertices, s.faces, s.points = self.mesh.num_vertices, self.mesh.num_faces, self.cloud.num_vertices
        return s


def fuse_map(
    keyframes: list[KeyframeRecord], store: KeyframeStore, poses: Mapping[int, np.ndarray],
    scales: Mapping[int, float], K: np.ndarray, image_size: tuple[int, int], config: TSDFConfig,
    mesh: GeometrySink, cloud: GeometrySink, every: int = 1, max_blocks: int = 0,
    cancel: Callable[[], bool] | None = None,
    depth_for: Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> MapSummary:
    """Fuse every ``every``-th of ``keyframes`` (images and depths from ``store``) with the
    optimised ``poses`` (``T_world_kf (4, 4)``) and Sim(3) ``scales`` by id into ``mesh`` and
    ``cloud`` (see :class:`SubmapFusion`). ``cancel``, asked before each keyframe and before the
    last submap is closed, stops the fusion with :class:`MapCancelled` when it returns True.
    ``depth_for(id, image, depth)``, where given, returns the depth fused instead of the stored one
    (in the same units)."""
    fusion = SubmapFusion(K, image_size, config, mesh, cloud, max_blocks)
    for kf in keyframes[:: max(1, int(every))]:
        if cancel is not None and cancel():
            raise MapCancelled("map fusion cancelled")
        image, depth = store.load(kf.id)
        if depth_for is not None:
            depth = depth_for(kf.id, image, depth)
        fusion.integrate(image, depth, poses[kf.id], scales.get(kf.id, 1.0))
    if cancel is not None and cancel():  # before the last submap's mesh is extracted
        raise MapCancelled("map fusion cancelled")
    return fusion.finish()


def build_map(
    keyframes: list[KeyframeRecord], store: KeyframeStore, poses: Mapping[int, np.ndarray],
    scales: Mapping[int, float], K: np.ndarray, image_size: tuple[int, int], config: TSDFConfig,
    mesh_path: Path, cloud_path: Path, every: int = 1, max_blocks: int = 0,
    cancel: Callable[[], bool] | None = None,
    depth_for: Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> MapSummary:
    """:func:`fuse_map` into binary PLY files ``mesh_path`` and ``cloud_path`` (written part by
    part, then renamed into place).

    Args:
        keyframes: the records of the keyframes, their images ``(H, W, 3)`` uint8 and depths
            ``(h, w)`` float32 (any resolution; ``K`` is scaled to it) in ``store``.
        poses, scales: optimised ``T_world_kf`` (4, 4) and Sim(3) scale per keyframe id.
        K: ``(3, 3)`` intrinsics of the ``image_size = (W, H)`` images.
        every: fuse every ``every``-th keyframe.
        max_blocks: voxel blocks per submap (0: one volume for all keyframes).
        cancel: asked before each keyframe; True stops with :class:`MapCancelled`, and neither
            file nor any temporary file of theirs is left.
        depth_for: ``(id, image, depth) -> depth`` fused instead of the stored depth (None: the stored).
    """
    with PlyWriter(mesh_path, faces=True) as mesh, PlyWriter(cloud_path) as cloud:
        return fuse_map(keyframes, store, poses, scales, K, image_size, config, mesh, cloud, every, max_blocks,
                        cancel, depth_for)


@dataclass
class InMemoryMap:
    """A fused map as arrays: the mesh's ``vertices (V, 3)`` float64, ``colors (V, 3)`` uint8 and
    ``faces (F, 3)`` int32, the cloud's ``points (P, 3)`` and ``point_colors (P, 3)``, and the
    fusion's :class:`MapSummary`."""

    vertices: np.ndarray
    colors: np.ndarray
    faces: np.ndarray
    points: np.ndarray
    point_colors: np.ndarray
    summary: MapSummary

    def mesh(self) -> Any:
        """An ``open3d.geometry.TriangleMesh`` (vertex colours in [0, 1])."""
        import open3d as o3d

        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.faces))
        mesh.vertex_colors = o3d.utility.Vector3dVector(self.colors / 255.0)
        return mesh

    def point_cloud(self) -> Any:
        """An ``open3d.geometry.PointCloud`` (colours in [0, 1])."""
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        cloud.colors = o3d.utility.Vector3dVector(self.point_colors / 255.0)
        return cloud

    def write(self, mesh_path: str | os.PathLike, cloud_path: str | os.PathLike) -> tuple[Path, Path]:
        """Write the mesh and the cloud as binary PLY files (atomically), as :func:`build_map` does."""
        with PlyWriter(mesh_path, faces=True) as mesh, PlyWriter(cloud_path) as cloud:
            mesh.add(self.vertices, self.colors, self.faces)
            cloud.add(self.points, self.point_colors)
        return Path(mesh_path), Path(cloud_path)


def build_map_in_memory(
    keyframes: list[KeyframeRecord], store: KeyframeStore, poses: Mapping[int, np.ndarray],
    scales: Mapping[int, float], K: np.ndarray, image_size: tuple[int, int], config: TSDFConfig,
    every: int = 1, max_blocks: int = 0,
) -> InMemoryMap:
    """:func:`build_map` into memory: an :class:`InMemoryMap` (arguments as there)."""
    mesh, cloud = GeometryParts(faces=True), GeometryParts()
    summary = fuse_map(keyframes, store, poses, scales, K, image_size, config, mesh, cloud, every, max_blocks)
    vertices, colors, faces = mesh.arrays()
    points, point_colors, _ = cloud.arrays()
    assert faces is not None  # the parts of a mesh (faces=True) always have faces
    return InMemoryMap(vertices, colors, faces, points, point_colors, summary)
