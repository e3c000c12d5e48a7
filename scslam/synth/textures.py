"""Procedural, tileable texture atlas with mipmaps, sampled trilinearly in numpy.

Every material is one square tileable RGB image of ``TEXTURE_SIZE`` texels that covers
``scale_u x scale_v`` metres of surface; texture coordinates on the meshes are in metres, so the
sampler needs only the material id and the interpolated ``(u, v)``. To hide the tiling, colours
are multiplied by a smooth "macro" noise sampled at a much larger, incommensurate period.

Mipmaps (2x2 box averages down to 1x1) and a per-pixel level chosen from the pixel's footprint on
the surface keep distant or grazing surfaces from aliasing, which matters here: an aliased
texture changes from frame to frame and breaks the photometric consistency that self-supervised
training relies on.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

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


# --------------------------------------------------------------------------------------------
# Noise and drawing helpers (all tileable on the S x S torus)
# --------------------------------------------------------------------------------------------


def spectral_noise(
    rng: np.random.Generator,
    size: int,
    beta: float = 1.0,
    fmin: float = 1.0,
    fmax: float | None = None,
    stretch: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Tileable noise with a power-law spectrum, zero mean and unit standard deviation.

    Args:
        rng: random generator.
        size: side in texels.
        beta: amplitude falls as ``f**-beta`` (1 = pink-ish, multi-scale).
        fmin, fmax: band of spatial frequencies kept, in cycles per tile.
        stretch: frequency weights ``(x, y)``; ``(1, 8)`` gives streaks along y.

    Returns:
        ``(size, size)`` float32.
    """
    fmax = size / 2 if fmax is None else fmax
    f = _frequency_grid(size, float(stretch[0]), float(stretch[1]))
    band = (f >= fmin) & (f <= fmax)
    amp = np.zeros(f.shape, np.float32)
    amp[band] = f[band] ** np.float32(-beta)
    re = rng.standard_normal(f.shape, dtype=np.float32)
    im = rng.standard_normal(f.shape, dtype=np.float32)
    out = np.fft.irfft2((re + 1j * im) * amp, s=(size, size)).astype(np.float32)
    out -= out.mean()
    std = out.std()
    return out / std if std > 0 else out


@functools.lru_cache(maxsize=16)
def _frequency_grid(size: int, sx: float, sy: float) -> np.ndarray:
    fy = np.fft.fftfreq(size) * size
    fx = np.fft.rfftfreq(size) * size
    f = np.sqrt((fx[None, :] * sx) ** 2 + (fy[:, None] * sy) ** 2).astype(np.float32)
    f.flags.writeable = False
    return f


def _fill(img: np.ndarray, x0: float, y0: float, x1: float, y1: float, value) -> None:
    """Fill the texel rectangle ``[x0, x1) x [y0, y1)`` (rounded), wrapping around the tile."""
    S = img.shape[0]
    xs = np.arange(int(round(x0)), int(round(x1))) % S
    ys = np.arange(int(round(y0)), int(round(y1))) % S
    if len(xs) and len(ys):
        img[np.ix_(ys, xs)] = value


def _blend_rect(img: np.ndarray, x0, y0, x1, y1, layer: np.ndarray) -> None:
    """Copy ``layer`` (same shape as ``img``) into a wrapped rectangle of ``img``."""
    S = img.shape[0]
    xs = np.arange(int(round(x0)), int(round(x1))) % S
    ys = np.arange(int(round(y0)), int(round(y1))) % S
    if len(xs) and len(ys):
        img[np.ix_(ys, xs)] = layer[np.ix_(ys, xs)]


def _grain(rng, S, amp_fine=0.05, amp_mid=0.05, amp_coarse=0.05):
    """Grey multi-scale grain: fine speckle, mid blotches and coarse stains."""
    return (
        amp_fine * spectral_noise(rng, S, 0.3, S / 8, S / 2)
        + amp_mid * spectral_noise(rng, S, 1.0, 8, S / 8)
        + amp_coarse * spectral_noise(rng, S, 1.5, 1, 8)
    )


def _rgb(grey: np.ndarray, colour) -> np.ndarray:
    return grey[..., None] * np.asarray(colour, dtype=np.float32)[None, None, :]


def _bricks(rng, S, nx, ny, colour, jitter=0.12, mortar=0.1, mortar_colour=(0.75, 0.73, 0.7)):
    """Running-bond bricks: ``nx`` bricks across and ``ny`` courses down one tile."""
    bw, bh = S / nx, S / ny
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    row = np.floor(yy / bh).astype(int)
    xs = xx + (row % 2) * bw / 2
    col = np.floor(xs / bw).astype(int) % nx
    fx = (xs / bw) % 1.0
    fy = (yy / bh) % 1.0
    shade = 1.0 + jitter * rng.standard_normal((ny, nx)).astype(np.float32)
    per_brick = shade[row % ny, col]
    mx = mortar * bh / bw
    in_mortar = (fx < mx) | (fx > 1 - mx) | (fy < mortar) | (fy > 1 - mortar)
    grain = 1.0 + _grain(rng, S, 0.06, 0.05, 0.03)
    brick = _rgb(per_brick * grain, colour)
    mort = _rgb(grain * 0.95, mortar_colour)
    return np.where(in_mortar[..., None], mort, brick)


def _window(rng, img, x0, y0, w, h, frame_colour, mullions=True, ppm=32.0):
    """A window at texel ``(x0, y0)`` of size ``w x h`` texels: frame, glass, sill, curtains."""
    S = img.shape[0]
    fw = max(2, int(round(0.07 * ppm)))
    _fill(img, x0 - fw, y0 - fw, x0 + w + fw, y0 + h + fw, frame_colour)
    yy = np.linspace(0, 1, max(int(round(h)), 1), dtype=np.float32)[:, None]
    xx = np.linspace(0, 1, max(int(round(w)), 1), dtype=np.float32)[None, :]
    refl = 0.5 * np.exp(-((xx - rng.uniform(0.2, 0.8) - 0.6 * yy) ** 2) / 0.02)
    base = 0.10 + 0.18 * (1 - yy) + refl * rng.uniform(0.3, 1.0)
    noise = 0.04 * rng.standard_normal(base.shape).astype(np.float32)
    glass = np.clip(base + noise, 0, 1)[..., None] * np.array([0.55, 0.65, 0.8], np.float32)
    if rng.random() < 0.6:  # curtains: a lighter panel on one side, different per window
        cw = rng.uniform(0.2, 0.45)
        side = xx < cw if rng.random() < 0.5 else xx > 1 - cw
        curtain = np.array(rng.uniform(0.5, 0.9, 3), np.float32) * (0.8 + 0.2 * np.sin(xx * 60))[..., None]
        glass = np.where(side[..., None], curtain * np.ones_like(glass), glass)
    ys = np.arange(int(round(y0)), int(round(y0)) + glass.shape[0]) % S
    xs = np.arange(int(round(x0)), int(round(x0)) + glass.shape[1]) % S
    img[np.ix_(ys, xs)] = glass
    if mullions:
        _fill(img, x0 + w / 2 - fw / 2, y0, x0 + w / 2 + fw / 2, y0 + h, frame_colour)
        _fill(img, x0, y0 + h * 0.35 - fw / 2, x0 + w, y0 + h * 0.35 + fw / 2, frame_colour)
    # sill
    _fill(img, x0 - 2 * fw, y0 + h + fw, x0 + w + 2 * fw, y0 + h + 2.5 * fw, np.array(frame_colour) * 0.85)


# --------------------------------------------------------------------------------------------
# Materials
# --------------------------------------------------------------------------------------------


def _asphalt(rng, S):
    g = 0.32 + _grain(rng, S, 0.07, 0.04, 0.05)
    speck = rng.random((S, S)) < 0.02
    g = np.where(speck, g + rng.uniform(0.1, 0.3, (S, S)), g)
    cracks = np.abs(spectral_noise(rng, S, 1.2, 2, 64)) < 0.03
    g = np.where(cracks, g * 0.6, g)
    patch = spectral_noise(rng, S, 2.0, 1, 6) > 1.2  # repaired patches, darker
    g = np.where(patch, g * 0.8, g)
    return _rgb(g, (1.0, 1.0, 1.02))


def _paint(rng, S):
    wear = spectral_noise(rng, S, 0.8, 4, S / 4)
    g = 0.88 + 0.04 * spectral_noise(rng, S, 0.3, 32, S / 2)
    g = np.where(wear > 1.3, 0.45 + 0.1 * wear / 3, g)
    return _rgb(g, (1.0, 1.0, 0.97))


def _kerb(rng, S):
    g = 0.62 + _grain(rng, S, 0.10, 0.04, 0.03)
    xx = np.mgrid[0:S, 0:S][1]
    joints = (xx % (S // 4)) < 2  # a joint every metre (4 m tile)
    g = np.where(joints, g * 0.55, g)
    return _rgb(g, (1.0, 0.99, 0.97))


def _slabs(rng, S):
    n = 12  # 0.5 m slabs on a 6 m tile
    p = S / n
    yy, xx = np.mgrid[0:S, 0:S]
    shade = 1 + 0.08 * rng.standard_normal((n, n))
    g = (0.58 * shade[(yy / p).astype(int) % n, (xx / p).astype(int) % n]) + _grain(rng, S, 0.06, 0.04, 0.04)
    joints = ((xx % p) < 1.5) | ((yy % p) < 1.5)
    g = np.where(joints, g * 0.6, g)
    return _rgb(g, (1.0, 0.98, 0.95))


def _pavers(rng, S):
    return _bricks(rng, S, 20, 40, (0.62, 0.38, 0.32), jitter=0.15, mortar=0.12, mortar_colour=(0.45, 0.43, 0.4))


def _grass(rng, S):
    blades = spectral_noise(rng, S, 0.2, S / 8, S / 2)
    tufts = spectral_noise(rng, S, 1.0, 4, S / 8)
    dry = spectral_noise(rng, S, 1.5, 1, 6)
    g = 0.35 + 0.06 * blades + 0.07 * tufts
    green = _rgb(g, (0.55, 0.85, 0.35))
    brown = _rgb(g, (0.8, 0.7, 0.45))
    t = np.clip(0.5 + 0.35 * dry, 0, 1)[..., None]
    return green * t + brown * (1 - t)


def _soil(rng, S):
    g = 0.40 + _grain(rng, S, 0.08, 0.06, 0.06)
    pebbles = spectral_noise(rng, S, 0.0, S / 16, S / 4) > 2.0
    g = np.where(pebbles, g + 0.15, g)
    return _rgb(g, (0.85, 0.72, 0.55))


def _facade(rng, S, style):
    """A 12 m x 16 m facade tile: v covers -1..15 m (32 texels per metre), 4 bays of 3 m."""
    ppm = S / 16.0
    if style in ("facade_brick", "facade_yellow_brick"):
        colour = (0.66, 0.36, 0.28) if style == "facade_brick" else (0.82, 0.72, 0.5)
        img = _bricks(rng, S, 48, 212, colour, jitter=0.10, mortar=0.12)
    elif style == "facade_panels":
        img = _rgb(0.7 + _grain(rng, S, 0.03, 0.03, 0.04), (0.95, 0.95, 0.93))
        yy, xx = np.mgrid[0:S, 0:S]
        seams = ((xx % int(1.5 * ppm)) < 2) | ((yy % int(3 * ppm)) < 2)
        img = np.where(seams[..., None], img * 0.6, img)
    else:
        base = 0.78 + _grain(rng, S, 0.04, 0.05, 0.06)
        stains = np.clip(spectral_noise(rng, S, 1.5, 1, 12, stretch=(4, 1)), 0, None)
        img = _rgb(base - 0.05 * stains, (1.0, 0.97, 0.92))
    img = img.astype(np.float32)
    bay = S / 4

    def vrow(metres):  # texel row of a height above ground (v axis points down the tile)
        return (15.0 - metres) * ppm

    # plinth (-1..0.4 m) and cornice band (12.5..13.0 m)
    plinth = _rgb(0.45 + _grain(rng, S, 0.06, 0.04, 0.02), (0.9, 0.88, 0.85))
    _blend_rect(img, 0, vrow(0.4), S, vrow(-1.0), plinth)
    _fill(img, 0, vrow(13.0), S, vrow(12.5), np.array([0.6, 0.58, 0.55], np.float32) * rng.uniform(0.8, 1.2))
    frame = np.array(rng.choice([[0.92, 0.92, 0.9], [0.45, 0.3, 0.2], [0.3, 0.3, 0.32]]), np.float32)
    shutter = np.array(rng.uniform(0.2, 0.7, 3), np.float32)
    if style == "facade_timber":  # dark beams framing every storey
        beam = np.array([0.28, 0.18, 0.12], np.float32)
        for k in range(4):
            _fill(img, 0, vrow(3.5 + 3 * k + 0.15), S, vrow(3.5 + 3 * k - 0.1), beam)
        for b in range(8):
            _fill(img, b * bay / 2 - 3, vrow(12.5), b * bay / 2 + 3, vrow(3.5), beam)
    # upper storeys: 3 floors of 3 m from 3.5 m
    for k in range(3):
        floor = 3.5 + 3 * k
        for b in range(4):
            if style == "facade_modern":
                w, h = 2.4, 1.9
            else:
                w, h = rng.uniform(1.1, 1.4), rng.uniform(1.4, 1.6)
            x0 = b * bay + (bay - w * ppm) / 2
            y0 = vrow(floor + 0.9 + h)
            _window(rng, img, x0, y0, w * ppm, h * ppm, frame, mullions=style != "facade_modern", ppm=ppm)
            if style == "facade_shutters":
                _fill(img, x0 - 0.45 * ppm, y0, x0 - 0.1 * ppm, y0 + h * ppm, shutter)
                _fill(img, x0 + (w + 0.1) * ppm, y0, x0 + (w + 0.45) * ppm, y0 + h * ppm, shutter)
    # ground floor (0..3.5 m): a door in one bay, shop windows or plain windows elsewhere
    door_bay = int(rng.integers(0, 4))
    for b in range(4):
        if b == door_bay:
            w, h = 1.1, 2.2
            x0 = b * bay + (bay - w * ppm) / 2
            door = np.array(rng.uniform(0.15, 0.6, 3), np.float32)
            _fill(img, x0 - 3, vrow(h + 0.1), x0 + w * ppm + 3, vrow(0.4), frame * 0.8)
            door_img = _rgb(1 + _grain(rng, S, 0.05, 0.03, 0.0), door)
            _blend_rect(img, x0, vrow(h), x0 + w * ppm, vrow(0.4), door_img)
            _fill(img, x0 + w * ppm * 0.8, vrow(1.15), x0 + w * ppm * 0.8 + 4, vrow(1.0), (0.8, 0.75, 0.5))
        elif style == "facade_shop":
            w, h = 2.5, 2.2
            x0 = b * bay + (bay - w * ppm) / 2
            _window(rng, img, x0, vrow(0.6 + h), w * ppm, h * ppm, frame, mullions=False, ppm=ppm)
            sign = np.array(rng.uniform(0.1, 0.9, 3), np.float32)
            sign_img = _rgb(1 + 0.3 * spectral_noise(rng, S, 0.5, 8, 64), sign)
            _blend_rect(img, b * bay + 4, vrow(3.3), (b + 1) * bay - 4, vrow(2.95), sign_img)
        else:
            w, h = 1.2, 1.5
            x0 = b * bay + (bay - w * ppm) / 2
            _window(rng, img, x0, vrow(1.0 + h), w * ppm, h * ppm, frame, ppm=ppm)
    return img


def _wall_plain(rng, S):
    base = 0.75 + _grain(rng, S, 0.05, 0.05, 0.07)
    return _rgb(base, (1.0, 0.96, 0.9))


def _roof_tiles(rng, S):
    img = _bricks(rng, S, 27, 20, (0.55, 0.25, 0.18), jitter=0.15, mortar=0.08, mortar_colour=(0.3, 0.15, 0.1))
    yy = np.mgrid[0:S, 0:S][0]
    ridge = 0.8 + 0.2 * ((yy % (S / 20)) / (S / 20))
    return img * ridge[..., None]


def _roof_flat(rng, S):
    return _rgb(0.45 + _grain(rng, S, 0.1, 0.05, 0.06), (0.95, 0.95, 0.95))


def _metal(rng, S):
    streak = spectral_noise(rng, S, 0.8, 2, S / 4, stretch=(1, 12))
    return _rgb(0.5 + 0.06 * streak + _grain(rng, S, 0.03, 0.02, 0.05), (0.95, 0.97, 1.0))


def _bark(rng, S):
    ridges = spectral_noise(rng, S, 0.6, 4, S / 4, stretch=(1, 10))
    return _rgb(0.32 + 0.10 * ridges + _grain(rng, S, 0.05, 0.03, 0.03), (0.8, 0.62, 0.45))


def _leaves(rng, S, colour, density):
    leaves = np.zeros((S, S), np.float32)
    for scale in (S / 6, S / 12, S / 24):
        leaves += spectral_noise(rng, S, 0.5, S / scale / 2, S / scale * 2) / 3
    holes = spectral_noise(rng, S, 1.0, 4, 32) < -density
    g = 0.32 + 0.12 * leaves + _grain(rng, S, 0.05, 0.0, 0.04)
    g = np.where(holes, g * 0.35, g)
    return _rgb(g, colour)


def _stone_wall(rng, S):
    img = _bricks(rng, S, 8, 16, (0.62, 0.6, 0.55), jitter=0.2, mortar=0.1, mortar_colour=(0.4, 0.39, 0.36))
    return img * (1 + _grain(rng, S, 0.08, 0.06, 0.0))[..., None]


def _fence(rng, S):
    xx = np.mgrid[0:S, 0:S][1]
    boards = 40
    shade = 1 + 0.12 * rng.standard_normal(boards)
    board = (xx / (S / boards)).astype(int) % boards
    gap = (xx % (S / boards)) < 2.5
    wood = spectral_noise(rng, S, 0.7, 2, S / 4, stretch=(12, 1))
    g = (0.5 + 0.06 * wood) * shade[board]
    g = np.where(gap, 0.12, g)
    return _rgb(g, (0.85, 0.65, 0.45))


def _car_paint(rng, S):
    """5 m tile (u along the car, v down from the top): sky reflection on the upper body, a dark
    sill, door seams, dirt and a few decals, so that a moving car's pixels are distinguishable."""
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    ppm = S / 5.0
    v = (yy / ppm) % 1.25  # body height pattern repeats every 1.25 m of v
    g = 0.62 + 0.05 * spectral_noise(rng, S, 1.0, 2, 48)
    g += 0.3 * np.exp(-((v - 0.35) ** 2) / 0.01)  # bright reflection band
    g -= 0.25 * (v > 0.85)  # darker lower sill
    seams = np.zeros((S, S), bool)
    for m in (0.9, 2.1, 3.2):
        seams |= np.abs((xx / ppm) % 5.0 - m) < 0.012
    g = np.where(seams, g * 0.4, g)
    dirt = np.clip(spectral_noise(rng, S, 1.0, 3, 64, stretch=(1, 3)), 0, None)
    g = g - 0.06 * dirt
    img = _rgb(g, (1, 1, 1))
    for _ in range(14):  # decals: stripes and lettering blocks in contrasting colours
        x, y = rng.uniform(0, S, 2)
        w, h = rng.uniform(0.2, 1.2) * ppm, rng.uniform(0.05, 0.25) * ppm
        _fill(img, x, y, x + w, y + h, rng.choice([[0.1, 0.1, 0.1], [1.0, 1.0, 1.0], [1.0, 0.8, 0.1],
                                                    [0.1, 0.3, 0.9], [0.9, 0.15, 0.1]]))
    return img


def _car_glass(rng, S):
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32) / S
    refl = 0.25 * np.clip(np.sin((xx * 3 + yy * 7) * 2 * np.pi), 0, None) ** 4
    g = 0.12 + refl + 0.06 * spectral_noise(rng, S, 1.0, 2, 32)
    return _rgb(g, (0.6, 0.7, 0.85))


def _tyre(rng, S):
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    r = np.hypot(((xx % (S / 3)) - S / 6), ((yy % (S / 3)) - S / 6)) / (S / 3)
    g = np.where(r < 0.2, 0.55 + 0.15 * np.cos(np.arctan2(yy % (S / 3) - S / 6, xx % (S / 3) - S / 6) * 5), 0.1)
    return _rgb(g + 0.03 * spectral_noise(rng, S, 0.5, 16, S / 2), (1, 1, 1))


def _car_light(rng, S):
    g = 0.85 + 0.08 * spectral_noise(rng, S, 0.5, 8, S / 2)
    return _rgb(g, (1, 1, 1))


def _car_grille(rng, S):
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    slats = ((yy / (S / 16)) % 1.0) < 0.45
    g = np.where(slats, 0.55, 0.08) + 0.05 * spectral_noise(rng, S, 0.5, 8, S / 2)
    g = np.where(((xx / (S / 8)) % 1.0) < 0.06, 0.55, g)
    return _rgb(g, (1, 1, 1))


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
    img = _rgb(0.6 + _grain(rng, S, 0.04, 0.04, 0.06), (0.82, 0.85, 0.8))
    for _ in range(10):  # stickers and graffiti blobs
        x, y = rng.integers(0, S, 2)
        w, h = rng.integers(S // 30, S // 8, 2)
        _fill(img, x, y, x + w, y + h, rng.uniform(0.1, 0.95, 3))
    return img


def _material_image(name: str, rng: np.random.Generator, S: int) -> np.ndarray:
    if name.startswith("facade_"):
        return _facade(rng, S, name)
    makers = {
        "asphalt": _asphalt, "paint": _paint, "kerb": _kerb, "pavement_slabs": _slabs,
        "pavement_pavers": _pavers, "grass": _grass, "soil": _soil, "wall_plain": _wall_plain,
        "roof_tiles": _roof_tiles, "roof_flat": _roof_flat, "metal": _metal, "bark": _bark,
        "foliage": lambda r, s: _leaves(r, s, (0.45, 0.75, 0.3), 1.2),
        "hedge": lambda r, s: _leaves(r, s, (0.35, 0.6, 0.25), 1.6),
        "stone_wall": _stone_wall, "fence": _fence, "car_paint": _car_paint,
        "car_glass": _car_glass, "tyre": _tyre, "car_light": _car_light, "car_grille": _car_grille, "sign": _sign,
        "utility_box": _utility_box,
    }
    return makers[name](rng, S)


# --------------------------------------------------------------------------------------------
# Atlas and sampler
# --------------------------------------------------------------------------------------------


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
        m = _bilinear_wrap(self.macro, uv[:, 0] * inv_period, uv[:, 1] * inv_period)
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


def _bilinear_wrap(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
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
