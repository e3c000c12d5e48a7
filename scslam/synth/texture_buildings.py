"""Textures of the buildings: facades (windows, doors, shops), plain walls and roofs."""

from __future__ import annotations

import numpy as np

from scslam.synth.texture_drawing import blend_rect, bricks, fill, grain_noise, rgb, spectral_noise, window


def facade(rng, S, style):
    """A 12 m x 16 m facade tile: v covers -1..15 m (32 texels per metre), 4 bays of 3 m."""
    ppm = S / 16.0
    if style in ("facade_brick", "facade_yellow_brick"):
        colour = (0.66, 0.36, 0.28) if style == "facade_brick" else (0.82, 0.72, 0.5)
        img = bricks(rng, S, 48, 212, colour, jitter=0.10, mortar=0.12)
    elif style == "facade_panels":
        img = rgb(0.7 + grain_noise(rng, S, 0.03, 0.03, 0.04), (0.95, 0.95, 0.93))
        yy, xx = np.mgrid[0:S, 0:S]
        seams = ((xx % int(1.5 * ppm)) < 2) | ((yy % int(3 * ppm)) < 2)
        img = np.where(seams[..., None], img * 0.6, img)
    else:
        base = 0.78 + grain_noise(rng, S, 0.04, 0.05, 0.06)
        stains = np.clip(spectral_noise(rng, S, 1.5, 1, 12, stretch=(4, 1)), 0, None)
        img = rgb(base - 0.05 * stains, (1.0, 0.97, 0.92))
    img = img.astype(np.float32)
    bay = S / 4

    def vrow(metres):  # texel row of a height above ground (v axis points down the tile)
        return (15.0 - metres) * ppm

    # plinth (-1..0.4 m) and cornice band (12.5..13.0 m)
    plinth = rgb(0.45 + grain_noise(rng, S, 0.06, 0.04, 0.02), (0.9, 0.88, 0.85))
    blend_rect(img, 0, vrow(0.4), S, vrow(-1.0), plinth)
    fill(img, 0, vrow(13.0), S, vrow(12.5), np.array([0.6, 0.58, 0.55], np.float32) * rng.uniform(0.8, 1.2))
    frame = np.array(rng.choice([[0.92, 0.92, 0.9], [0.45, 0.3, 0.2], [0.3, 0.3, 0.32]]), np.float32)
    shutter = np.array(rng.uniform(0.2, 0.7, 3), np.float32)
    if style == "facade_timber":  # dark beams framing every storey
        beam = np.array([0.28, 0.18, 0.12], np.float32)
        for k in range(4):
            fill(img, 0, vrow(3.5 + 3 * k + 0.15), S, vrow(3.5 + 3 * k - 0.1), beam)
        for b in range(8):
            fill(img, b * bay / 2 - 3, vrow(12.5), b * bay / 2 + 3, vrow(3.5), beam)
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
            window(rng, img, x0, y0, w * ppm, h * ppm, frame, mullions=style != "facade_modern", ppm=ppm)
            if style == "facade_shutters":
                fill(img, x0 - 0.45 * ppm, y0, x0 - 0.1 * ppm, y0 + h * ppm, shutter)
                fill(img, x0 + (w + 0.1) * ppm, y0, x0 + (w + 0.45) * ppm, y0 + h * ppm, shutter)
    # ground floor (0..3.5 m): a door in one bay, shop windows or plain windows elsewhere
    door_bay = int(rng.integers(0, 4))
    for b in range(4):
        if b == door_bay:
            w, h = 1.1, 2.2
            x0 = b * bay + (bay - w * ppm) / 2
            door = np.array(rng.uniform(0.15, 0.6, 3), np.float32)
            fill(img, x0 - 3, vrow(h + 0.1), x0 + w * ppm + 3, vrow(0.4), frame * 0.8)
            door_img = rgb(1 + grain_noise(rng, S, 0.05, 0.03, 0.0), door)
            blend_rect(img, x0, vrow(h), x0 + w * ppm, vrow(0.4), door_img)
            fill(img, x0 + w * ppm * 0.8, vrow(1.15), x0 + w * ppm * 0.8 + 4, vrow(1.0), (0.8, 0.75, 0.5))
        elif style == "facade_shop":
            w, h = 2.5, 2.2
            x0 = b * bay + (bay - w * ppm) / 2
            window(rng, img, x0, vrow(0.6 + h), w * ppm, h * ppm, frame, mullions=False, ppm=ppm)
            sign = np.array(rng.uniform(0.1, 0.9, 3), np.float32)
            sign_img = rgb(1 + 0.3 * spectral_noise(rng, S, 0.5, 8, 64), sign)
            blend_rect(img, b * bay + 4, vrow(3.3), (b + 1) * bay - 4, vrow(2.95), sign_img)
        else:
            w, h = 1.2, 1.5
            x0 = b * bay + (bay - w * ppm) / 2
            window(rng, img, x0, vrow(1.0 + h), w * ppm, h * ppm, frame, ppm=ppm)
    return img


def _wall_plain(rng, S):
    base = 0.75 + grain_noise(rng, S, 0.05, 0.05, 0.07)
    return rgb(base, (1.0, 0.96, 0.9))


def _roof_tiles(rng, S):
    img = bricks(rng, S, 27, 20, (0.55, 0.25, 0.18), jitter=0.15, mortar=0.08, mortar_colour=(0.3, 0.15, 0.1))
    yy = np.mgrid[0:S, 0:S][0]
    ridge = 0.8 + 0.2 * ((yy % (S / 20)) / (S / 20))
    return img * ridge[..., None]


def _roof_flat(rng, S):
    return rgb(0.45 + grain_noise(rng, S, 0.1, 0.05, 0.06), (0.95, 0.95, 0.95))



#: material name -> ``maker(rng, S)``; the facades are drawn by :func:`facade` with their style
BUILDING_MAKERS = {"wall_plain": _wall_plain, "roof_tiles": _roof_tiles, "roof_flat": _roof_flat}
