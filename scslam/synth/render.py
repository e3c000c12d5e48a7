"""CPU ray casting of a town with open3d: colour, z-depth and a moving-object mask per frame.

The static scene lives in one ``RaycastingScene`` built once. Moving cars are put in a second,
small scene each frame, and only the rays inside the cars' projected bounding boxes are cast
against it; each pixel keeps the nearer hit. Colour is the material texture (trilinear mipmaps)
times the triangle's tint, lit by one directional light plus ambient (Lambertian, two-sided).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from scslam.synth.mesh import Mesh
from scslam.synth.textures import TextureAtlas, bilinear_wrap

AMBIENT = 0.5
DIFFUSE = 0.6
HORIZON = np.array([0.78, 0.83, 0.88], np.float32)
ZENITH = np.array([0.33, 0.52, 0.82], np.float32)
BELOW_HORIZON = np.array([0.52, 0.54, 0.5], np.float32)


@dataclass
class RenderedFrame:
    """One rendered view.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float32 z-depth in metres along the optical axis, 0 where the ray
            hits nothing (sky).
        moving: ``(H, W)`` bool, True where the nearest surface belongs to a moving car.
    """

    image: np.ndarray
    depth: np.ndarray
    moving: np.ndarray


def _tensor(a: np.ndarray, dtype) -> o3d.core.Tensor:
    return o3d.core.Tensor(np.ascontiguousarray(a, dtype=dtype))


class Renderer:
    """Renders views of a static mesh plus rigidly moving car meshes.

    Args:
        static: the static scene (world frame).
        car_models: car meshes in their local frames.
        car_boxes: ``(C, 2, 3)`` local bounding box (centre, half extents) of each model.
        atlas: textures of every material.
        K: ``(3, 3)`` intrinsics; size: ``(W, H)``.
        sun: ``(3,)`` unit vector towards the light (world).
    """

    def __init__(self, static: Mesh, car_models: list[Mesh], car_boxes: np.ndarray, atlas: TextureAtlas,
                 K: np.ndarray, size: tuple[int, int], sun: np.ndarray, blur_sigma: float = 0.0):
        self.W, self.H = int(size[0]), int(size[1])
        self.blur_sigma = float(blur_sigma)
        self.K = np.asarray(K, np.float64)
        self.atlas = atlas
        self.sun = (np.asarray(sun, np.float64) / np.linalg.norm(sun)).astype(np.float32)
        self.static = static
        self.scene = o3d.t.geometry.RaycastingScene()
        if len(static):
            self.scene.add_triangles(_tensor(static.vertices, np.float32), _tensor(static.triangles, np.uint32))
        self._static_table = self._table(static)
        self.car_models = car_models
        self.car_boxes = np.asarray(car_boxes, np.float64).reshape(-1, 2, 3)
        u, v = np.meshgrid(np.arange(self.W, dtype=np.float64), np.arange(self.H, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=0)
        self.dirs_cam = (np.linalg.inv(self.K) @ pix).T.astype(np.float32)  # (H*W, 3), z = 1: t_hit = z-depth
        self.dir_len = np.linalg.norm(self.dirs_cam, axis=1).astype(np.float32)
        self.focal = float((self.K[0, 0] + self.K[1, 1]) / 2)

    def render(self, T_world_cam: np.ndarray, cars: list[tuple[int, np.ndarray]] = ()) -> RenderedFrame:
        """Render the view of camera ``T_world_cam`` (4x4) with moving cars at ``cars``.

        Args:
            T_world_cam: ``(4, 4)`` camera pose.
            cars: ``(model index, T_world_car (4, 4))`` pairs.

        Returns:
            A :class:`RenderedFrame`.
        """
        R = T_world_cam[:3, :3]
        t = T_world_cam[:3, 3]
        n = self.H * self.W
        rays = np.empty((n, 6), np.float32)
        rays[:, :3] = t.astype(np.float32)
        # elementwise rather than a BLAS product: no thread pool to contend with on a busy machine
        Rf = R.astype(np.float32)
        dc = self.dirs_cam
        for k in range(3):
            rays[:, 3 + k] = dc[:, 0] * Rf[k, 0] + dc[:, 1] * Rf[k, 1] + dc[:, 2] * Rf[k, 2]
        dirs = rays[:, 3:]
        hit = self.scene.cast_rays(_tensor(rays, np.float32))
        t_hit = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy().astype(np.int64)
        bary = hit["primitive_uvs"].numpy()
        moving = np.zeros(n, bool)
        dyn = self._cast_cars(rays, T_world_cam, cars)
        if dyn is not None:
            sel, d_t, d_prim, d_bary, d_mesh = dyn
            nearer = d_t < t_hit[sel]
            idx = sel[nearer]
            t_hit[idx] = d_t[nearer]
            bary[idx] = d_bary[nearer]
            moving[idx] = True
            dyn_prim = d_prim[nearer]
        hit_mask = np.isfinite(t_hit)
        static_px = np.flatnonzero(hit_mask & ~moving)
        colour = np.empty((n, 3), np.float32)
        # attributes of every hit pixel, from the static mesh or this frame's car mesh
        parts = [(static_px, self.static, prim[static_px])]
        if dyn is not None and len(idx):
            parts.append((idx, d_mesh, dyn_prim))
        for px, mesh, p in parts:
            if len(px) == 0:
                continue
            table = self._static_table if mesh is self.static else self._table(mesh)
            a = np.take(table, p, axis=0)  # (N, 15): uv of 3 corners, normal, lit tint front/back
            b = bary[px]
            b0, b1 = b[:, 0], b[:, 1]
            uv = np.empty((len(px), 2), np.float32)
            for k in range(2):
                uv[:, k] = a[:, k] + (a[:, 2 + k] - a[:, k]) * b0 + (a[:, 4 + k] - a[:, k]) * b1
            d = dirs[px]
            nd = a[:, 6] * d[:, 0] + a[:, 7] * d[:, 1] + a[:, 8] * d[:, 2]
            dl = self.dir_len[px]
            cos = np.abs(nd) / dl
            footprint = t_hit[px] * dl / np.sqrt(np.maximum(cos, 0.02)) * np.float32(1.0 / self.focal)
            albedo = self.atlas.sample(np.take(mesh.material, p), uv, footprint)
            albedo *= np.where((nd > 0)[:, None], a[:, 12:15], a[:, 9:12])  # the lit side faces the camera
            colour[px] = albedo
        sky = np.flatnonzero(~hit_mask)
        if len(sky):
            colour[sky] = self._sky(dirs[sky])
        colour = colour.reshape(self.H, self.W, 3)
        if self.blur_sigma > 0:  # the lens's point spread: softens the one-ray-per-pixel aliasing
            colour = cv2.GaussianBlur(colour, (0, 0), self.blur_sigma, borderType=cv2.BORDER_REFLECT)
        image = np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8)
        depth = np.where(hit_mask, t_hit, 0.0).astype(np.float32).reshape(self.H, self.W)
        return RenderedFrame(image, depth, moving.reshape(self.H, self.W))

    def _table(self, mesh: Mesh) -> np.ndarray:
        """Per-triangle attributes ``(T, 15)`` float32: corner uvs (6), normal (3), tint times
        the Lambertian light seen from the front (3) and from the back (3)."""
        n = mesh.normals.astype(np.float32)
        nl = n[:, 0] * self.sun[0] + n[:, 1] * self.sun[1] + n[:, 2] * self.sun[2]
        front = mesh.tint * (AMBIENT + DIFFUSE * np.maximum(nl, 0.0))[:, None]
        back = mesh.tint * (AMBIENT + DIFFUSE * np.maximum(-nl, 0.0))[:, None]
        return np.ascontiguousarray(np.concatenate([mesh.uv.reshape(-1, 6), n, front, back], axis=1),
                                    dtype=np.float32)

    def _cast_cars(self, rays, T_world_cam, cars):
        """Cast the rays that may see a car against this frame's car scene."""
        if not cars:
            return None
        T_cam_world = np.linalg.inv(T_world_cam)
        box = np.zeros((self.H, self.W), bool)
        meshes = []
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if (i ^ j).bit_count() == 1]
        near = 0.05
        for model, T in cars:
            centre, half = self.car_boxes[model]
            T_cam_car = T_cam_world @ T
            pc = (T_cam_car[:3, :3] @ (centre + signs * half).T + T_cam_car[:3, 3:4]).T  # (8, 3)
            z = pc[:, 2]
            if np.all(z < near):
                continue
            pts = [pc[z >= near]]
            for i, j in edges:  # where the box crosses the near plane
                if (z[i] < near) != (z[j] < near):
                    f = (near - z[i]) / (z[j] - z[i])
                    pts.append((pc[i] + f * (pc[j] - pc[i]))[None])
            pts = np.vstack(pts)
            uv = (self.K @ pts.T)[:2] / pts[:, 2]
            u0, v0 = np.floor(uv.min(1)).astype(int) - 1
            u1, v1 = np.ceil(uv.max(1)).astype(int) + 1
            u0, u1 = max(u0, 0), min(u1, self.W - 1)
            v0, v1 = max(v0, 0), min(v1, self.H - 1)
            if u0 > u1 or v0 > v1:
                continue
            box[v0:v1 + 1, u0:u1 + 1] = True
            meshes.append(self.car_models[model].transformed(T))
        if not meshes:
            return None
        sel = np.flatnonzero(box.ravel())
        if len(sel) == 0:
            return None
        merged = _concat(meshes)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(_tensor(merged.vertices, np.float32), _tensor(merged.triangles, np.uint32))
        hit = scene.cast_rays(_tensor(rays[sel], np.float32))
        return (sel, hit["t_hit"].numpy(), hit["primitive_ids"].numpy().astype(np.int64),
                hit["primitive_uvs"].numpy(), merged)

    def _sky(self, dirs: np.ndarray) -> np.ndarray:
        d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        el = np.arcsin(np.clip(-d[:, 1], -1, 1))
        az = np.arctan2(d[:, 0], d[:, 2])
        k = np.clip(el / (np.pi / 2), 0, 1) ** 0.6
        base = HORIZON * (1 - k[:, None]) + ZENITH * k[:, None]
        clouds = self.atlas.sky_clouds
        h, w = clouds.shape
        c = bilinear_wrap(clouds, (az / (2 * np.pi) % 1.0) * w, np.clip(el / (np.pi / 2), 0, 1) * (h - 1))
        c = (c * np.clip(el / 0.15, 0, 1))[:, None]
        col = base * (1 - 0.8 * c) + 0.8 * c * np.array([0.93, 0.93, 0.95], np.float32) * (0.85 + 0.15 * c)
        return np.where((el < 0)[:, None], BELOW_HORIZON, col).astype(np.float32)


def _concat(meshes: list[Mesh]) -> Mesh:
    offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offs)]).astype(np.int32),
        np.concatenate([m.uv for m in meshes]),
        np.concatenate([m.material for m in meshes]),
        np.concatenate([m.tint for m in meshes]),
        np.concatenate([m.normals for m in meshes]),
    )
