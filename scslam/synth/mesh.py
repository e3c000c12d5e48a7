"""Triangle meshes with per-triangle material, tint and texture coordinates (in metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scslam.synth.textures import MATERIAL_IDS


@dataclass
class Mesh:
    """A triangle soup ready for ray casting and texturing.

    Attributes:
        vertices: ``(V, 3)`` float64 positions.
        triangles: ``(T, 3)`` int32 vertex indices.
        uv: ``(T, 3, 2)`` float32 texture coordinates (metres) of each triangle's corners.
        material: ``(T,)`` int16 material ids (see :data:`scslam.synth.textures.MATERIALS`).
        tint: ``(T, 3)`` float32 colour multiplier.
        normals: ``(T, 3)`` float32 unit face normals.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    material: np.ndarray
    tint: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return len(self.triangles)

    def transformed(self, T: np.ndarray) -> Mesh:
        """The mesh moved by the rigid 4x4 ``T`` (normals rotated)."""
        R, t = T[:3, :3], T[:3, 3]
        return Mesh(_rotate(self.vertices, R) + t, self.triangles, self.uv, self.material, self.tint,
                    _rotate(self.normals, R).astype(np.float32))


def _rotate(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``v @ R.T`` for ``(N, 3)`` v, elementwise (small products in BLAS contend for threads)."""
    return np.stack([v[:, 0] * R[k, 0] + v[:, 1] * R[k, 1] + v[:, 2] * R[k, 2] for k in range(3)], axis=1)


def _face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.maximum(norm, 1e-12)).astype(np.float32)


class MeshBuilder:
    """Accumulates triangles; every primitive gets its own vertices (flat shading, free UVs)."""

    def __init__(self) -> None:
        self._tris: list[np.ndarray] = []  # (n, 3, 3) corner positions
        self._uv: list[np.ndarray] = []  # (n, 3, 2)
        self._mat: list[np.ndarray] = []
        self._tint: list[np.ndarray] = []

    def triangles(self, P: np.ndarray, UV: np.ndarray, material: str, tint=(1.0, 1.0, 1.0)) -> None:
        """Add triangles ``P (n, 3, 3)`` with corner texture coordinates ``UV (n, 3, 2)``."""
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3, 3)
        if len(P) == 0:
            return
        self._tris.append(P)
        self._uv.append(np.asarray(UV, dtype=np.float32).reshape(-1, 3, 2))
        self._mat.append(np.full(len(P), MATERIAL_IDS[material], np.int16))
        tint = np.asarray(tint, dtype=np.float32)
        self._tint.append(np.broadcast_to(tint, (len(P), 3)).copy())

    def mesh(self, mesh: Mesh) -> None:
        """Add every triangle of ``mesh`` with its own materials and tints."""
        if len(mesh) == 0:
            return
        self._tris.append(mesh.vertices[mesh.triangles])
        self._uv.append(mesh.uv.astype(np.float32))
        self._mat.append(mesh.material.astype(np.int16))
        self._tint.append(mesh.tint.astype(np.float32))

    def quads(self, P: np.ndarray, UV: np.ndarray, material: str, tint=(1.0, 1.0, 1.0)) -> None:
        """Add quads ``P (n, 4, 3)`` (corners in order around the quad), ``UV (n, 4, 2)``."""
        P = np.asarray(P, dtype=np.float64).reshape(-1, 4, 3)
        UV = np.asarray(UV, dtype=np.float32).reshape(-1, 4, 2)
        idx = np.array([[0, 1, 2], [0, 2, 3]])
        self.triangles(P[:, idx].reshape(-1, 3, 3), UV[:, idx].reshape(-1, 3, 2), material,
                       np.repeat(np.broadcast_to(np.asarray(tint, np.float32), (len(P), 3)), 2, axis=0))

    def box(self, centre, axes, half, materials, tint=(1.0, 1.0, 1.0), uv_offset=(0.0, 0.0),
            skip_bottom=True) -> None:
        """An oriented box.

        Args:
            centre: ``(3,)``; axes: ``(3, 3)`` rows = unit axes a0 (length), a1 (up, i.e. -y
                in the world), a2 (depth); half: ``(3,)`` half extents along them.
            materials: one name, or a dict with keys ``"side"``, ``"top"``, ``"bottom"``.
            uv_offset: added to every face's texture coordinates (metres).
        """
        centre = np.asarray(centre, float)
        a = np.asarray(axes, float) * np.asarray(half, float)[:, None]
        mats = materials if isinstance(materials, dict) else {"side": materials, "top": materials, "bottom": materials}
        h = np.asarray(half, float)
        off = np.asarray(uv_offset, np.float32)
        # faces as (u axis index, v axis index, normal axis index, sign)
        faces = []
        for k, sgn in ((2, -1), (2, 1), (0, -1), (0, 1)):
            u_ax = 0 if k == 2 else 2
            faces.append((u_ax, 1, k, sgn, mats["side"]))
        faces.append((0, 2, 1, 1, mats["top"]))
        if not skip_bottom:
            faces.append((0, 2, 1, -1, mats["bottom"]))
        for u_ax, v_ax, n_ax, sgn, mat in faces:
            c = centre + sgn * a[n_ax]
            corners = [c - a[u_ax] - a[v_ax], c + a[u_ax] - a[v_ax], c + a[u_ax] + a[v_ax], c - a[u_ax] + a[v_ax]]
            su, sv = 2 * h[u_ax], 2 * h[v_ax]
            uv = np.array([[0, sv], [su, sv], [su, 0], [0, 0]], np.float32) + off
            self.quads(np.array(corners)[None], uv[None], mat, tint)

    def prism(self, base_centre, up, radius, height, sides, material, tint=(1.0, 1.0, 1.0), cap=True) -> None:
        """A vertical (or any axis) prism with ``sides`` faces; ``up`` is its unit axis."""
        up = np.asarray(up, float)
        ref = np.array([1.0, 0, 0]) if abs(up[0]) < 0.9 else np.array([0, 0, 1.0])
        e1 = np.cross(up, ref)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(up, e1)
        ang = np.linspace(0, 2 * np.pi, sides + 1)
        ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
        b = np.asarray(base_centre, float) + radius * ring
        t = b + height * up
        P = np.stack([b[:-1], b[1:], t[1:], t[:-1]], axis=1)
        circ = 2 * np.pi * radius
        u = ang / (2 * np.pi) * circ
        UV = np.stack([np.stack([u[:-1], np.full(sides, height)], -1), np.stack([u[1:], np.full(sides, height)], -1),
                       np.stack([u[1:], np.zeros(sides)], -1), np.stack([u[:-1], np.zeros(sides)], -1)], axis=1)
        self.quads(P, UV, material, tint)
        if cap:
            c = np.asarray(base_centre, float) + height * up
            tri = np.stack([np.broadcast_to(c, (sides, 3)), t[:-1], t[1:]], axis=1)
            uvc = radius * np.stack([np.zeros((sides, 2)), np.stack([np.cos(ang[:-1]), np.sin(ang[:-1])], -1),
                                     np.stack([np.cos(ang[1:]), np.sin(ang[1:])], -1)], axis=1)
            self.triangles(tri, uvc, material, tint)

    def blob(self, centre, radii, material, rng: np.random.Generator, tint=(1.0, 1.0, 1.0), bumpiness=0.18) -> None:
        """A bumpy ellipsoid (subdivided icosahedron), box-mapped texture coordinates."""
        V, F = icosphere(2)
        V = V * (1 + bumpiness * rng.uniform(-1, 1, (len(V), 1)))
        V = V * np.asarray(radii, float) + np.asarray(centre, float)
        P = V[F]
        n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        self.triangles(P, box_uv(P, n), material, tint)

    def build(self) -> Mesh:
        if not self._tris:
            empty = np.zeros((0, 3))
            return Mesh(empty, np.zeros((0, 3), np.int32), np.zeros((0, 3, 2), np.float32),
                        np.zeros(0, np.int16), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
        P = np.concatenate(self._tris)
        V = P.reshape(-1, 3)
        F = np.arange(len(V), dtype=np.int32).reshape(-1, 3)
        return Mesh(V, F, np.concatenate(self._uv), np.concatenate(self._mat), np.concatenate(self._tint),
                    _face_normals(V, F))


def box_uv(P: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Texture coordinates by projecting each triangle on the axis plane facing its normal.

    Args:
        P: ``(n, 3, 3)`` triangle corners; normals: ``(n, 3)``.

    Returns:
        ``(n, 3, 2)`` coordinates in metres.
    """
    ax = np.argmax(np.abs(normals), axis=1)
    pick = np.array([[2, 1], [0, 2], [0, 1]])[ax]  # x-facing: (z, y); y-facing: (x, z); z-facing: (x, y)
    rows = np.arange(len(P))[:, None]
    return np.stack([P[rows, :, pick[:, :1]].reshape(len(P), 3), P[rows, :, pick[:, 1:]].reshape(len(P), 3)], axis=-1)


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: ``(V, 3)`` vertices and ``(F, 3)`` faces."""
    t = (1 + 5**0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        verts = list(V)
        cache: dict[tuple[int, int], int] = {}

        def mid(i, j, verts=verts, cache=cache):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = (verts[i] + verts[j]) / 2
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        newF = []
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            newF += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        V, F = np.array(verts), np.array(newF)
    return V, F
