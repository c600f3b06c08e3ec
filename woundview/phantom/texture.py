"""Procedural texture of the phantom: colour (albedo) and sub-millimetre relief.

All functions are evaluated at skin coordinates ``(u, v)`` (metres), so the
texture is resolution independent: the renderer evaluates the colour at every
pixel's hit point and the relief at every mesh vertex.  Noise is value noise
on a seeded random lattice (bilinear with smoothstep), summed over octaves.

The colour texture is deliberately rich at the 1–10 mm scale (pores,
freckles, mottling, fabric weave of the sheet): RGB-D odometry's photometric
term needs contrast that stays put when the camera moves.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "Noise",
    "SKIN_TONES",
    "skin_albedo",
    "bed_albedo",
    "background_albedo",
    "marker_pattern",
    "skin_relief",
    "bed_relief",
]

#: base skin albedo (RGB 0..1) by tone
SKIN_TONES = {
    "light": np.array([0.93, 0.76, 0.66]),
    "medium": np.array([0.76, 0.55, 0.41]),
    "dark": np.array([0.43, 0.29, 0.21]),
}

_TABLE = 1024


class Noise:
    """Seeded value noise: ``noise(u, v, cell_m, octave)`` in about [-1, 1], smooth at the scale ``cell_m``."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng([int(seed), 0x5EED])
        self.table = rng.uniform(-1.0, 1.0, size=(_TABLE, _TABLE)).astype(np.float64)
        self.offsets = rng.integers(0, _TABLE, size=(64, 2))

    def __call__(self, u, v, cell_m: float, octave: int = 0) -> np.ndarray:
        x = np.asarray(u, float) / cell_m
        y = np.asarray(v, float) / cell_m
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        fx = fx * fx * (3 - 2 * fx)
        fy = fy * fy * (3 - 2 * fy)
        ox, oy = self.offsets[octave % len(self.offsets)]
        i0 = (x0.astype(np.int64) + ox) % _TABLE
        j0 = (y0.astype(np.int64) + oy) % _TABLE
        i1, j1 = (i0 + 1) % _TABLE, (j0 + 1) % _TABLE
        t = self.table
        a = t[i0, j0] + (t[i1, j0] - t[i0, j0]) * fx
        b = t[i0, j1] + (t[i1, j1] - t[i0, j1]) * fx
        return a + (b - a) * fy

    def fbm(self, u, v, cell_m: float, octaves: int = 4, base_octave: int = 0, gain: float = 0.5) -> np.ndarray:
        out = np.zeros(np.shape(u))
        amp, norm, cell = 1.0, 0.0, cell_m
        for k in range(octaves):
            out += amp * self(u, v, cell, base_octave + k)
            norm += amp
            amp *= gain
            cell *= 0.5
        return out / norm


def skin_albedo(noise: Noise, u, v, tone: str) -> np.ndarray:
    """Skin colour (N, 3) in 0..1: mottling, pores, freckles."""
    base = SKIN_TONES[tone]
    mott = noise.fbm(u, v, 0.018, 3, base_octave=0)
    mid = noise.fbm(u, v, 0.004, 3, base_octave=4)
    pores = noise(u, v, 0.0007, 8)
    freck = np.clip((noise.fbm(u, v, 0.0025, 2, base_octave=10) - 0.35) * 4.0, 0.0, 1.0)
    shade = 1.0 + 0.07 * mott + 0.08 * mid + 0.05 * pores - 0.28 * freck
    redness = 0.04 * noise.fbm(u, v, 0.010, 2, base_octave=14)
    col = base[None, :] * shade[:, None]
    col[:, 0] += redness * 0.6
    col[:, 2] -= redness * 0.3
    return col


def bed_albedo(noise: Noise, u, v, s, slough_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Wound-bed colour (N, 3) and wetness (N,) at normalised radius ``s`` (< 1 inside).

    Granulation tissue (red, granular), slough patches (yellow) covering
    about ``slough_fraction`` of the bed, darker toward the walls.
    """
    gran = np.array([0.72, 0.15, 0.13])
    slough = np.array([0.86, 0.76, 0.42])
    granule = noise(u, v, 0.0009, 20)
    mid = noise.fbm(u, v, 0.003, 2, base_octave=22)
    col = gran[None, :] * (1.0 + 0.22 * granule + 0.12 * mid)[:, None]
    field = noise.fbm(u, v, 0.006, 3, base_octave=26)
    # fbm is roughly symmetric about 0 with spread ~0.35: choose the threshold from the wanted coverage
    thr = 0.45 * (1.0 - 2.0 * slough_fraction)
    w = np.clip((field - thr) * 8.0, 0.0, 1.0)[:, None]
    col = col * (1 - w) + slough[None, :] * (1.0 + 0.08 * granule)[:, None] * w
    col = col * (0.82 + 0.18 * np.clip(1.0 - s, 0.0, 1.0) ** 0.3)[:, None]
    wet = 1.0 - 0.6 * w[:, 0]
    return col, wet


def rim_blend(s_outside: np.ndarray, width: float = 0.12) -> np.ndarray:
    """Weight (0..1) of the pink epithelial rim just outside an outline (s from 1 to 1 + width)."""
    t = np.clip((s_outside - 1.0) / width, 0.0, 1.0)
    return (1.0 - t) ** 1.5


RIM_COLOR = np.array([0.90, 0.52, 0.52])


def background_albedo(noise: Noise, x, y) -> np.ndarray:
    """A light blue-grey woven sheet under the patient (world x, y in metres)."""
    base = np.array([0.52, 0.60, 0.68])
    weave = 0.06 * np.sin(2 * np.pi * x / 0.0016) * np.sin(2 * np.pi * y / 0.0016)
    folds = 0.10 * noise.fbm(x, y, 0.03, 3, base_octave=40)
    speck = 0.08 * noise(x, y, 0.002, 44)
    return base[None, :] * (1.0 + weave + folds + speck)[:, None]


def marker_pattern(marker_id: int) -> np.ndarray:
    """The 6×6 cells of an ArUco DICT_4X4_50 marker (with its black frame): 1 = white."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img = cv2.aruco.generateImageMarker(d, int(marker_id), 6)
    return (img > 127).astype(np.float64)


def skin_relief(noise: Noise, u, v) -> np.ndarray:
    """Sub-millimetre skin relief (m, along the normal): fine wrinkles and pores, ~0.03 mm RMS."""
    return 0.0001 * noise.fbm(u, v, 0.0012, 2, base_octave=50)


def bed_relief(noise: Noise, u, v) -> np.ndarray:
    """Granulation relief of the bed (m): granules of ~1 mm, ~0.12 mm RMS (on pis4 it adds ~2 % to the area)."""
    return 0.0004 * noise.fbm(u, v, 0.0014, 2, base_octave=54)
