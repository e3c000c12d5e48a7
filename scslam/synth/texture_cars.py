"""Textures of the cars: paint with reflections and decals, glass, tyres, lights and grilles."""

from __future__ import annotations

import numpy as np

from scslam.synth.texture_drawing import fill, rgb, spectral_noise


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
    img = rgb(g, (1, 1, 1))
    for _ in range(14):  # decals: stripes and lettering blocks in contrasting colours
        x, y = rng.uniform(0, S, 2)
        w, h = rng.uniform(0.2, 1.2) * ppm, rng.uniform(0.05, 0.25) * ppm
        fill(img, x, y, x + w, y + h, rng.choice([[0.1, 0.1, 0.1], [1.0, 1.0, 1.0], [1.0, 0.8, 0.1],
                                                    [0.1, 0.3, 0.9], [0.9, 0.15, 0.1]]))
    return img


def _car_glass(rng, S):
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32) / S
    refl = 0.25 * np.clip(np.sin((xx * 3 + yy * 7) * 2 * np.pi), 0, None) ** 4
    g = 0.12 + refl + 0.06 * spectral_noise(rng, S, 1.0, 2, 32)
    return rgb(g, (0.6, 0.7, 0.85))


def _tyre(rng, S):
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    r = np.hypot(((xx % (S / 3)) - S / 6), ((yy % (S / 3)) - S / 6)) / (S / 3)
    g = np.where(r < 0.2, 0.55 + 0.15 * np.cos(np.arctan2(yy % (S / 3) - S / 6, xx % (S / 3) - S / 6) * 5), 0.1)
    return rgb(g + 0.03 * spectral_noise(rng, S, 0.5, 16, S / 2), (1, 1, 1))


def _car_light(rng, S):
    g = 0.85 + 0.08 * spectral_noise(rng, S, 0.5, 8, S / 2)
    return rgb(g, (1, 1, 1))


def _car_grille(rng, S):
    yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
    slats = ((yy / (S / 16)) % 1.0) < 0.45
    g = np.where(slats, 0.55, 0.08) + 0.05 * spectral_noise(rng, S, 0.5, 8, S / 2)
    g = np.where(((xx / (S / 8)) % 1.0) < 0.06, 0.55, g)
    return rgb(g, (1, 1, 1))


#: material name -> ``maker(rng, S)``
CAR_MAKERS = {"car_paint": _car_paint, "car_glass": _car_glass, "tyre": _tyre, "car_light": _car_light,
              "car_grille": _car_grille}
