"""Tileable noise and drawing helpers for the procedural textures (all wrap on the S x S torus)."""

from __future__ import annotations

import functools

import numpy as np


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


def wrapped_rect(S: int, x0, y0, x1, y1):
    """Index of the texel rectangle ``[x0, x1) x [y0, y1)`` (rounded) of an ``S x S`` tile, wrapping
    around it (for ``img[index]``), or None when the rectangle is empty."""
    xs = np.arange(int(round(x0)), int(round(x1))) % S
    ys = np.arange(int(round(y0)), int(round(y1))) % S
    return np.ix_(ys, xs) if len(xs) and len(ys) else None


def fill(img: np.ndarray, x0: float, y0: float, x1: float, y1: float, value) -> None:
    """Fill the texel rectangle ``[x0, x1) x [y0, y1)`` (rounded), wrapping around the tile."""
    index = wrapped_rect(img.shape[0], x0, y0, x1, y1)
    if index is not None:
        img[index] = value


def blend_rect(img: np.ndarray, x0, y0, x1, y1, layer: np.ndarray) -> None:
    """Copy ``layer`` (same shape as ``img``) into a wrapped rectangle of ``img``."""
    index = wrapped_rect(img.shape[0], x0, y0, x1, y1)
    if index is not None:
        img[index] = layer[index]


def grain_noise(rng, S, amp_fine=0.05, amp_mid=0.05, amp_coarse=0.05):
    """Grey multi-scale grain: fine speckle, mid blotches and coarse stains."""
    return (
        amp_fine * spectral_noise(rng, S, 0.3, S / 8, S / 2)
        + amp_mid * spectral_noise(rng, S, 1.0, 8, S / 8)
        + amp_coarse * spectral_noise(rng, S, 1.5, 1, 8)
    )


def rgb(grey: np.ndarray, colour) -> np.ndarray:
    return grey[..., None] * np.asarray(colour, dtype=np.float32)[None, None, :]


def bricks(rng, S, nx, ny, colour, jitter=0.12, mortar=0.1, mortar_colour=(0.75, 0.73, 0.7)):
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
    grain = 1.0 + grain_noise(rng, S, 0.06, 0.05, 0.03)
    brick = rgb(per_brick * grain, colour)
    mort = rgb(grain * 0.95, mortar_colour)
    return np.where(in_mortar[..., None], mort, brick)


def window(rng, img, x0, y0, w, h, frame_colour, mullions=True, ppm=32.0):
    """A window at texel ``(x0, y0)`` of size ``w x h`` texels: frame, glass, sill, curtains."""
    S = img.shape[0]
    fw = max(2, int(round(0.07 * ppm)))
    fill(img, x0 - fw, y0 - fw, x0 + w + fw, y0 + h + fw, frame_colour)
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
        fill(img, x0 + w / 2 - fw / 2, y0, x0 + w / 2 + fw / 2, y0 + h, frame_colour)
        fill(img, x0, y0 + h * 0.35 - fw / 2, x0 + w, y0 + h * 0.35 + fw / 2, frame_colour)
    # sill
    fill(img, x0 - 2 * fw, y0 + h + fw, x0 + w + 2 * fw, y0 + h + 2.5 * fw, np.array(frame_colour) * 0.85)
