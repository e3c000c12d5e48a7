"""Procedural, tileable texture atlas with mipmaps, sampled trilinearly in numpy.

Every material is one square tileable RGB image of ``TEXTURE_SIZE`` texels that covers
``scale_u x scale_v`` metres of surface; texture coordinates on the meshes are in metres, so the
sampler needs only the material id and the interpolated ``(u, v)``. To hide the tiling, colours
are multiplied by a smooth "macro" noise sampled at a much larger, incommensurate period.

Mipmaps (2x2 box averages down to 1x1) and a per-pixel level chosen from the pixel's footprint on
the surface keep distant or grazing surfaces from aliasing, which matters here: an aliased
texture changes from frame to frame and breaks the photometric consistency that self-supervised
training relies on.

The materials are drawn by family in ``texture_street``, ``texture_buildings`` and
``texture_cars`` with the helpers of ``texture_drawing``; this module holds the material table,
builds the atlas and samples it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scslam.synth.texture_buildings import BUILDING_MAKERS, facade
from scslam.synth.texture_cars import CAR_MAKERS
from scslam.synth.texture_drawing import spectral_noise
from scslam.synth.texture_street import STREET_MAKERS

TEXTURE_SIZE = 512
MACRO_SIZE = 256

# name: (metres per tile along u, along v, macro period in metres, macro amplitude)
MATERIALS: dict[str, tuple[float, float, float, float]] = {
    "asphalt": (8.0, 8.0, 37.0, 0.22),
    "paint": (4.0, 4.0, 23.0, 0.10),
    "kerb": (4.0, 4.0, 29.0, 0.12),
    "pavement_slabs": (6.0, 6.0, 31.0, 0.18),
    "pavement_pavers": (4.0, 4.0, 31.0, 0.18),
    "grass": (6.0, 6.0, 41.0, 0.35),
    "soil": (6.0, 6.0, 27.0, 0.30),
    "facade_brick": (12.0, 16.0, 53.0, 0.12),
    "facade_plaster": (12.0, 16.0, 53.0, 0.15),
    "facade_shutters": (12.0, 16.0, 53.0, 0.12),
    "facade_shop": (12.0, 16.0, 53.0, 0.12),
    "facade_panels": (12.0, 16.0, 53.0, 0.10),
    "facade_yellow_brick": (12.0, 16.0, 53.0, 0.12),
    "facade_timber": (12.0, 16.0, 53.0, 0.12),
    "facade_modern": (12.0, 16.0, 53.0, 0.10),
    "wall_plain": (8.0, 8.0, 29.0, 0.18),
    "roof_tiles": (8.0, 8.0, 33.0, 0.18),
    "roof_flat": (10.0, 10.0, 33.0, 0.20),
    "metal": (2.0, 2.0, 13.0, 0.10),
    "bark": (2.0, 4.0, 13.0, 0.15),
    "foliage": (4.0, 4.0, 17.0, 0.30),
    "hedge": (4.0, 4.0, 17.0, 0.25),
    "stone_wall": (4.0, 4.0, 19.0, 0.15),
    "fence": (4.0, 4.0, 19.0, 0.15),
    "car_paint": (5.0, 5.0, 11.0, 0.10),
    "car_glass": (4.0, 4.0, 11.0, 0.10),
    "tyre": (2.0, 2.0, 7.0, 0.05),
    "car_light": (1.0, 1.0, 7.0, 0.05),
    "car_grille": (1.0, 1.0, 7.0, 0.05),
    "sign": (1.0, 1.0, 7.0, 0.02),
    "utility_box": (2.0, 2.0, 9.0, 0.12),
}
MATERIAL_IDS = {name: i for i, name in enumerate(MATERIALS)}
FACADES = [n for n in MATERIALS if n.startswith("facade_")]

_MAKERS = {**STREET_MAKERS, **BUILDING_MAKERS, **CAR_MAKERS}


def _material_image(name: str, rng: np.random.Generator, S: int) -> np.ndarray:
    if name.startswith("facade_"):
        return facade(rng, S, name)
    return _MAKERS[name](rng, S)


@dataclass
class TextureAtlas:
    """All material textures and their mipmaps, flattened for vectorised gathers.

    Attributes:
        texels: ``(T,)`` uint32, RGB packed little-endian (R in the lowest byte), every mip
            level of every material, level by level.
        level_offset: ``(L,)`` int64 first row of each level in ``texels``.
        size: texels per side at level 0 (a power of two).
        scale: ``(M, 2)`` float32 metres per tile along u and v.
        macro: ``(MACRO_SIZE, MACRO_SIZE)`` float32 smooth noise in about ``[-1, 1]``.
        macro_period: ``(M,)`` float32 metres per macro tile.
        macro_amp: ``(M,)`` float32 macro modulation amplitude.
        mean_colour: ``(M, 3)`` float32 average albedo in ``[0, 1]`` (for mesh vertex colours).
        sky_clouds: ``(128, 512)`` float32 cloud cover in ``[0, 1]`` over azimuth x elevation.
    """

    texels: np.ndarray
    level_offset: np.ndarray
    size: int
    scale: np.ndarray
    macro: np.ndarray
    macro_period: np.ndarray
    macro_amp: np.ndarray
    mean_colour: np.ndarray
    sky_clouds: np.ndarray

    @property
    def levels(self) -> int:
        return len(self.level_offset)

    def sample(self, mat: np.ndarray, uv: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Trilinearly filtered albedo, with macro modulation.

        Args:
            mat: ``(N,)`` integer material ids.
            uv: ``(N, 2)`` texture coordinates in metres.
            footprint: ``(N,)`` size of the pixel on the surface, in metres.

        Returns:
            ``(N, 3)`` float32 albedo, roughly in ``[0, 1]``.
        """
        mat = mat.astype(np.int32)
        S = self.size
        inv_scale = np.take(self._inv_scale, mat, axis=0)
        tx = uv[:, 0] * inv_scale[:, 0]  # level-0 texel coordinates
        ty = uv[:, 1] * inv_scale[:, 1]
        lam = footprint * np.take(self._inv_texel_m, mat)
        np.maximum(lam, 1.0, out=lam)
        np.log2(lam, out=lam)
        np.minimum(lam, self.levels - 1, out=lam)
        l0 = lam.astype(np.int32)  # floor, lam >= 0
        frac = lam - l0.astype(np.float32)
        l1 = np.minimum(l0 + 1, self.levels - 1)
        idx = np.empty((8, len(mat)), np.int32)
        wts = []
        for k, level in enumerate((l0, l1)):
            m = (S >> level) - 1
            shift = np.log2(S).astype(np.int32) - level  # log2 of the level's size
            inv = np.take(self._inv_pow2, level)
            x = tx * inv - 0.5
            y = ty * inv - 0.5
            x0f = np.floor(x)
            y0f = np.floor(y)
            wts.append((x - x0f, y - y0f))
            x0 = x0f.astype(np.int32) & m
            y0 = y0f.astype(np.int32) & m
            x1 = (x0 + 1) & m
            base = np.take(self._level_offset32, level) + (mat << (2 * shift))
            r0 = base + (y0 << shift)
            r1 = base + (((y0 + 1) & m) << shift)
            np.add(r0, x0, out=idx[4 * k + 0])
            np.add(r0, x1, out=idx[4 * k + 1])
            np.add(r1, x0, out=idx[4 * k + 2])
            np.add(r1, x1, out=idx[4 * k + 3])
        taps = np.take(self._packed, idx).view(np.uint8).reshape(8, -1, 4)
        weights = np.empty((8, len(mat)), np.float32)
        for k, level_w in enumerate((1.0 - frac, frac)):
            fx, fy = wts[k]
            gx, gy = 1.0 - fx, 1.0 - fy
            top, bot = gy * level_w, fy * level_w
            np.multiply(gx, top, out=weights[4 * k + 0])
            np.multiply(fx, top, out=weights[4 * k + 1])
            np.multiply(gx, bot, out=weights[4 * k + 2])
            np.multiply(fx, bot, out=weights[4 * k + 3])
        out = np.einsum("kn,knc->nc", weights, taps)  # trilinear: 2 levels x 4 taps
        # macro modulation breaks up the tiling
        inv_period = np.take(self._inv_macro_period, mat)
        m = bilinear_wrap(self.macro, uv[:, 0] * inv_period, uv[:, 1] * inv_period)
        gain = (1.0 + np.take(self.macro_amp, mat) * m) * np.float32(1.0 / 255.0)
        out *= gain[:, None]
        return out[:, :3]

    def __post_init__(self) -> None:
        S = self.size
        self._inv_scale = (S / self.scale).astype(np.float32)
        self._inv_texel_m = (S / np.sqrt(self.scale[:, 0] * self.scale[:, 1])).astype(np.float32)
        self._inv_pow2 = (1.0 / 2.0 ** np.arange(self.levels)).astype(np.float32)
        self._level_offset32 = self.level_offset.astype(np.int32)
        self._inv_macro_period = (MACRO_SIZE / self.macro_period).astype(np.float32)
        self._packed = self.texels


def bilinear_wrap(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample of a single-channel periodic image at texel coordinates ``(x, y)``."""
    h, w = img.shape
    flat = img.ravel()
    x = x - 0.5
    y = y - 0.5
    x0f = np.floor(x)
    y0f = np.floor(y)
    fx = (x - x0f).astype(np.float32)
    fy = (y - y0f).astype(np.float32)
    if w & (w - 1) == 0 and h & (h - 1) == 0:
        x0 = x0f.astype(np.int32) & (w - 1)
        y0 = y0f.astype(np.int32) & (h - 1)
        x1 = (x0 + 1) & (w - 1)
        y1 = ((y0 + 1) & (h - 1)) * w
    else:
        x0 = x0f.astype(np.int64) % w
        y0 = y0f.astype(np.int64) % h
        x1 = (x0 + 1) % w
        y1 = ((y0 + 1) % h) * w
    y0 = y0 * w
    c00, c01, c10, c11 = np.take(flat, np.stack([y0 + x0, y0 + x1, y1 + x0, y1 + x1]))
    top = c00 + (c01 - c00) * fx
    return top + (c10 + (c11 - c10) * fx - top) * fy


def _pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """``(T, 3)`` uint8 -> ``(T,)`` uint32 so that one gather fetches a whole texel."""
    packed = np.zeros((len(rgb), 4), np.uint8)
    packed[:, :3] = rgb
    return packed.view("<u4").ravel()


def build_atlas(seed: int, size: int = TEXTURE_SIZE) -> TextureAtlas:
    """Generate every material's texture and mipmaps, deterministically from ``seed``.

    Args:
        seed: town seed; each material draws from its own generator, so the textures of one
            material do not depend on the others.
        size: texels per side (a power of two).

    Returns:
        A :class:`TextureAtlas`.
    """
    if size & (size - 1):
        raise ValueError(f"texture size must be a power of two, got {size}")
    images = []
    for i, name in enumerate(MATERIALS):
        rng = np.random.default_rng([seed, 7001, i])
        img = np.clip(_material_image(name, rng, size), 0.0, 1.0)
        images.append(np.round(img * 255).astype(np.uint8))
    levels = []
    current = images
    while True:
        levels.append(np.stack(current).reshape(-1, 3))
        n = current[0].shape[0]
        if n == 1:
            break
        current = [cv2.resize(im, (n // 2, n // 2), interpolation=cv2.INTER_AREA) for im in current]
    offsets = np.cumsum([0] + [len(lv) for lv in levels[:-1]]).astype(np.int64)
    rng = np.random.default_rng([seed, 7002])
    macro = spectral_noise(rng, MACRO_SIZE, 1.2, 1, 10) * 0.45
    clouds = np.clip(spectral_noise(rng, 512, 1.2, 2, 64)[:128] * 0.6 + 0.1, 0, 1)
    params = np.array(list(MATERIALS.values()), np.float32)
    return TextureAtlas(
        texels=_pack_rgb(np.concatenate(levels)),
        level_offset=offsets,
        size=size,
        scale=params[:, :2].copy(),
        macro=np.clip(macro, -1, 1).astype(np.float32),
        macro_period=params[:, 2].copy(),
        macro_amp=params[:, 3].copy(),
        mean_colour=np.stack([im.reshape(-1, 3).mean(0) / 255.0 for im in images]).astype(np.float32),
        sky_clouds=clouds.astype(np.float32),
    )
