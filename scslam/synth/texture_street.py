"""Textures of the street: road surfaces, pavements, ground, trees, walls and street furniture."""

from __future__ import annotations

import numpy as np

from scslam.synth.texture_drawing import bricks, fill, grain_noise, rgb, spectral_noise


def _asphalt(rng, S):
    g = 0.32 + grain_noise(rng, S, 0.07, 0.04, 0.05)
    speck = rng.random((S, S)) < 0.02
    g = np.where(speck, g + rng.uniform(0.1, 0.3, (S, S)), g)
    cracks = np.abs(spectral_noise(rng, S, 1.2, 2, 64)) < 0.03
    g = np.where(cracks, g * 0.6, g)
    patch = spectral_noise(rng, S, 2.0, 1, 6) > 1.2  # repaired patches, darker
    g = np.where(patch, g * 0.8, g)
    return rgb(g, (1.0, 1.0, 1.02))


def _paint(rng, S):
    wear = spectral_noise(rng, S, 0.8, 4, S / 4)
    g = 0.88 + 0.04 * spectral_noise(rng, S, 0.3, 32, S / 2)
    g = np.where(wear > 1.3, 0.45 + 0.1 * wear / 3, g)
    return rgb(g, (1.0, 1.0, 0.97))


def _kerb(rng, S):
    g = 0.62 + grain_noise(rng, S, 0.10, 0.04, 0.03)
    xx = np.mgrid[0:S, 0:S][1]
    joints = (xx % (S // 4)) < 2  # a joint every metre (4 m tile)
    g = np.where(joints, g * 0.55, g)
    return rgb(g, (1.0, 0.99, 0.97))


def _slabs(rng, S):
    n = 12  # 0.5 m slabs on a 6 m tile
    p = S / n
    yy, xx = np.mgrid[0:S, 0:S]
    shade = 1 + 0.08 * rng.standard_normal((n, n))
    g = (0.58 * shade[(yy / p).astype(int) % n, (xx / p).astype(int) % n]) + grain_noise(rng, S, 0.06, 0.04, 0.04)
    joints = ((xx % p) < 1.5) | ((yy % p) < 1.5)
    g = np.where(joints, g * 0.6, g)
    return rgb(g, (1.0, 0.98, 0.95))


def _pavers(rng, S):
    return bricks(rng, S, 20, 40, (0.62, 0.38, 0.32), jitter=0.15, mortar=0.12, mortar_colour=(0.45, 0.43, 0.4))


def _grass(rng, S):
    blades = spectral_noise(rng, S, 0.2, S / 8, S / 2)
    tufts = spectral_noise(rng, S, 1.0, 4, S / 8)
    dry = spectral_noise(rng, S, 1.5, 1, 6)
    g = 0.35 + 0.06 * blades + 0.07 * tufts
    green = rgb(g, (0.55, 0.85, 0.35))
    brown = rgb(g, (0.8, 0.7, 0.45))
    t = np.clip(0.5 + 0.35 * dry, 0, 1)[..., None]
    return green * t + brown * (1 - t)


def _soil(rng, S):
    g = 0.40 + grain_noise(rng, S, 0.08, 0.06, 0.06)
    pebbles = spectral_noise(rng, S, 0.0, S / 16, S / 4) > 2.0
    g = np.where(pebbles, g + 0.15, g)
    return rgb(g, (0.85, 0.72, 0.55))



def _metal(rng, S):
    streak = spectral_noise(rng, S, 0.8, 2, S / 4, stretch=(1, 12))
    return rgb(0.5 + 0.06 * streak + grain_noise(rng, S, 0.03, 0.02, 0.05), (0.95, 0.97, 1.0))


def _bark(rng, S):
    ridges = spectral_noise(rng, S, 0.6, 4, S / 4, stretch=(1, 10))
    return rgb(0.32 + 0.10 * ridges + grain_noise(rng, S, 0.05, 0.03, 0.03), (0.8, 0.62, 0.45))


def _leaves(rng, S, colour, density):
    leaves = np.zeros((S, S), np.float32)
    for scale in (S / 6, S / 12, S / 24):
        leaves += spectral_noise(rng, S, 0.5, S / scale / 2, S / scale * 2) / 3
    holes = spectral_noise(rng, S, 1.0, 4, 32) < -density
    g = 0.32 + 0.12 * leaves + grain_noise(rng, S, 0.05, 0.0, 0.04)
    g = np.where(holes, g * 0.35, g)
    return rgb(g, colour)


def _stone_wall(rng, S):
    img = bricks(rng, S, 8, 16, (0.62, 0.6, 0.55), jitter=0.2, mortar=0.1, mortar_colour=(0.4, 0.39, 0.36))
    return img * (1 + grain_noise(rng, S, 0.08, 0.06, 0.0))[..., None]


def _fence(rng, S):
    xx = np.mgrid[0:S, 0:S][1]
    boards = 40
    shade = 1 + 0.12 * rng.standard_normal(boards)
    board = (xx / (S / boards)).astype(int) % boards
    gap = (xx % (S / boards)) < 2.5
    wood = spectral_noise(rng, S, 0.7, 2, S / 4, stretch=(12, 1))
    g = (0.5 + 0.06 * wood) * shade[board]
    g = np.where(gap, 0.12, g)
    return rgb(g, (0.85, 0.65, 0.45))


def _sign(rng, S):
    yy, xx = (np.mgrid[0:S, 0:S].astype(np.float32) + 0.5) / S - 0.5
    r = np.hypot(xx, yy)
    kind = int(rng.integers(0, 3))
    img = np.ones((S, S, 3), np.float32) * 0.9
    if kind == 0:  # red ring, white centre, black numerals-ish bars
        img[r > 0.33] = (0.8, 0.1, 0.1)
        bars = (np.abs(yy) < 0.12) & ((np.abs(xx + 0.1) < 0.04) | (np.abs(np.hypot(xx - 0.08, yy) - 0.08) < 0.03))
        img[bars] = (0.1, 0.1, 0.1)
    elif kind == 1:  # blue disc with white arrow
        img[:] = (0.1, 0.3, 0.75)
        img[(np.abs(xx) < 0.06) & (yy > -0.2)] = (0.95, 0.95, 0.95)
        img[(yy < -0.1) & (yy > -0.35) & (np.abs(xx) < (yy + 0.35) * 0.9)] = (0.95, 0.95, 0.95)
    else:  # yellow diamond
        img[:] = (0.95, 0.95, 0.95)
        img[np.abs(xx) + np.abs(yy) < 0.4] = (0.95, 0.78, 0.1)
        img[np.abs(xx) + np.abs(yy) < 0.3] = (0.95, 0.95, 0.95)
    img[r > 0.48] = (0.5, 0.5, 0.52)
    return img * (1 + 0.03 * spectral_noise(rng, S, 0.5, 8, 64))[..., None]


def _utility_box(rng, S):
    img = rgb(0.6 + grain_noise(rng, S, 0.04, 0.04, 0.06), (0.82, 0.85, 0.8))
    for _ in range(10):  # stickers and graffiti blobs
        x, y = rng.integers(0, S, 2)
        w, h = rng.integers(S // 30, S // 8, 2)
        fill(img, x, y, x + w, y + h, rng.uniform(0.1, 0.95, 3))
    return img


#: material name -> ``maker(rng, S)`` returning an ``(S, S, 3)`` float image
STREET_MAKERS = {
    "asphalt": _asphalt, "paint": _paint, "kerb": _kerb, "pavement_slabs": _slabs,
    "pavement_pavers": _pavers, "grass": _grass, "soil": _soil, "metal": _metal, "bark": _bark,
    "foliage": lambda r, s: _leaves(r, s, (0.45, 0.75, 0.3), 1.2),
    "hedge": lambda r, s: _leaves(r, s, (0.35, 0.6, 0.25), 1.6),
    "stone_wall": _stone_wall, "fence": _fence, "sign": _sign, "utility_box": _utility_box,
}
