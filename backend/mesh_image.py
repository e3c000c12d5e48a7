"""The mesh pictures: a PLY mesh ray-cast from above into an image or PNG (``mesh_top_view.png``),
and a map beside the reference it is scored against (:func:`write_mesh_comparison`).

Split from :mod:`backend.mapping`, which re-exports both functions; with it, the only back-end
modules that import open3d.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from backend.errors import BackendError
from backend.util import colors_to_uint8, write_atomically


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
    V, F, C = _checked(vertices, faces, colors, "render_mesh_image")
    camera = _Camera.framing(V, (int(size[0]), int(size[1])), elevation_deg, azimuth_deg, up)
    return camera.cast(V, F, C)


class _Camera:
    """A virtual pinhole camera looking at a mesh's centre (:meth:`framing`) that ray-casts
    meshes (:meth:`cast`): the same camera frames several meshes alike."""

    def __init__(self, eye: np.ndarray, fwd: np.ndarray, right: np.ndarray, down: np.ndarray, up: np.ndarray,
                 f: float, size: tuple[int, int]):
        self.eye, self.fwd, self.right, self.down, self.up, self.f, self.size = eye, fwd, right, down, up, f, size

    @classmethod
    def framing(cls, V: np.ndarray, size: tuple[int, int], elevation_deg: float, azimuth_deg: float,
                up: tuple[float, float, float]) -> _Camera:
        W, H = size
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
        return cls(eye, fwd, right, down, u, 0.5 * min(W, H) / np.tan(fov / 2), (W, H))

    def cast(self, V: np.ndarray, F: np.ndarray, C: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8: the mesh's interpolated vertex colours, shaded by a head light and
        a sky light (Lambertian, two-sided), on white."""
        W, H = self.size
        px, py = np.meshgrid((np.arange(W) - (W - 1) / 2) / self.f, (np.arange(H) - (H - 1) / 2) / self.f)
        dirs = self.fwd[None] + px.reshape(-1, 1) * self.right[None] + py.reshape(-1, 1) * self.down[None]
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        rays = np.concatenate([np.broadcast_to(self.eye, dirs.shape), dirs], axis=1).astype(np.float32)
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
            sky = np.abs(n @ self.up)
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



def _checked(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None,
             what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(V, F, C)`` checked: a non-empty mesh, faces inside it, one colour per vertex (grey without)."""
    # float32 vertices and uint32 faces stay as they are (a long run's mesh is large); any other
    # type is taken as float64 / int64
    V = np.asarray(vertices)
    V = (V if V.dtype == np.float32 else np.asarray(V, np.float64)).reshape(-1, 3)
    F = np.asarray(faces)
    F = (F if F.dtype in (np.uint32, np.int64) else np.asarray(F, np.int64)).reshape(-1, 3)
    if len(V) == 0 or len(F) == 0:
        raise BackendError(f"{what}: the mesh is empty (no vertices or faces)")
    if F.min() < 0 or F.max() >= len(V):
        raise BackendError(f"{what}: face indices outside 0..{len(V) - 1}")
    C = (np.full((len(V), 3), 180, np.uint8) if colors is None else np.asarray(colors, np.uint8).reshape(-1, 3))
    if len(C) != len(V):
        raise BackendError(f"{what}: {len(C)} colours for {len(V)} vertices")
    return V, F, C


#: Colours of :func:`write_mesh_comparison`'s error panel: within the first threshold, within the
#: second, beyond it (RGB).
ERROR_COLOURS = ((40, 170, 60), (235, 190, 30), (210, 40, 40))


def write_mesh_comparison(
    reference: tuple[np.ndarray, np.ndarray, np.ndarray | None], mesh_path: str | os.PathLike,
    png_path: str | os.PathLike, A: np.ndarray, t: np.ndarray, thresholds: tuple[float, float] = (0.05, 0.10),
    size: tuple[int, int] = (480, 360), elevation_deg: float = 85.0, azimuth_deg: float = 30.0,
    up: tuple[float, float, float] = (0.0, -1.0, 0.0),
) -> Path:
    """Three panels side by side in one PNG (atomically): the ``reference`` mesh ``(V, F, colours
    or None)``, the mesh of ``mesh_path`` moved by ``p -> A p + t`` into the reference's world,
    and that mesh coloured by each vertex's distance to the reference's surface (green within
    ``thresholds[0]``, yellow within ``thresholds[1]``, red beyond: :data:`ERROR_COLOURS`). One
    camera, framing the reference (:func:`render_mesh_image`'s), sees all three; each panel is
    ``size``.

    Raises:
        BackendError: a mesh cannot be read or is empty, or the PNG cannot be written.
    """
    mesh_path, png_path = Path(mesh_path), Path(png_path)
    rv, rf, rc = _checked(*reference, what="write_mesh_comparison: reference")
    if not mesh_path.is_file():
        raise BackendError(f"{mesh_path}: mesh file not found")
    V, C, F = _read_mesh_arrays(mesh_path)
    if len(V) == 0 or F is None or len(F) == 0:
        raise BackendError(f"{mesh_path}: no triangle mesh in the file (empty or not a mesh PLY)")
    V = np.asarray(V, np.float64) @ np.asarray(A, np.float64).T + np.asarray(t, np.float64)
    V, F, C = _checked(V, F, C, f"write_mesh_comparison: {mesh_path}")
    camera = _Camera.framing(rv, (int(size[0]), int(size[1])), elevation_deg, azimuth_deg, up)
    origin = rv.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(np.ascontiguousarray(rv - origin, np.float32)),
                        o3c.Tensor(np.ascontiguousarray(rf, np.uint32)))
    d = scene.compute_distance(o3c.Tensor(np.ascontiguousarray(V - origin, np.float32))).numpy()
    del scene
    E = np.empty((len(V), 3), np.uint8)
    for colour, keep in zip(ERROR_COLOURS, (d <= thresholds[0], (d > thresholds[0]) & (d <= thresholds[1]),
                                            d > thresholds[1])):
        E[keep] = colour
    panels = [
        (camera.cast(rv, rf, rc), "reference (measured depth)"),
        (camera.cast(V, F, C), "map"),
        (camera.cast(V, F, E), f"map: <= {thresholds[0]:g} m, <= {thresholds[1]:g} m, farther"),
    ]
    del V, F, C, E
    for img, label in panels:
        cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    img = np.concatenate([p for p, _ in panels], axis=1)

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
        C = colors_to_uint8(np.asarray(mesh.vertex_colors)) if mesh.has_vertex_colors() else None
        return V, C, F
    V, C, F = arrays
    V32 = V.astype(np.float32)
    if np.array_equal(V32, V):  # the same values: the picture is the same from either
        V = V32
    return V, C, F
