"""Procedural, band-limited textures: hashed value noise, fractal noise, soft periodic pulses."""

from __future__ import annotations

import numpy as np


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Integer lattice → pseudo-random float in [0, 1) (xor-shift-multiply hash, int64 math)."""
    h = (ix * 374761393 + iy * 668265263 + (seed * 1274126177 & 0xFFFFFFFF)) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def _value_noise(a: np.ndarray, b: np.ndarray, seed: int) -> np.ndarray:
    """Smooth value noise with unit lattice spacing, values in [−0.5, 0.5)."""
    fa, fb = np.floor(a), np.floor(b)
    ia, ib = fa.astype(np.int64), fb.astype(np.int64)
    ta, tb = (a - fa).astype(np.float32), (b - fb).astype(np.float32)
    ta = ta * ta * (3 - 2 * ta)
    tb = tb * tb * (3 - 2 * tb)
    n00 = _hash01(ia, ib, seed)
    n10 = _hash01(ia + 1, ib, seed)
    n01 = _hash01(ia, ib + 1, seed)
    n11 = _hash01(ia + 1, ib + 1, seed)
    return (n00 + (n10 - n00) * ta) * (1 - tb) + (n01 + (n11 - n01) * ta) * tb - 0.5


def _band(freq: float, footprint: np.ndarray) -> np.ndarray:
    """Attenuation of a pattern of `freq` cycles/m seen with `footprint` m/pixel (≈0.37 at Nyquist)."""
    x = freq * footprint
    return np.exp(-4.0 * x * x).astype(np.float32)


def _fbm(a, b, footprint, seed: int, base_freq: float, octaves: int) -> np.ndarray:
    """Band-limited fractal noise, roughly in [−0.5, 0.5]."""
    out = np.zeros(a.shape, np.float32)
    amp, freq, total = 1.0, base_freq, 0.0
    for o in range(octaves):
        w = _band(freq, footprint)
        out += amp * w * _value_noise(a * freq, b * freq, seed + 7919 * o)
        total += amp
        amp *= 0.75  # slow decay: detail down to the pixel scale, for photometric matching
        freq *= 2.0
    return out / np.float32(total * 0.5)


def _soft_pulse(x: np.ndarray, period: float, duty: float, footprint: np.ndarray) -> np.ndarray:
    """Periodic 0/1 pattern (1 on a `duty` fraction of each period) with edges about one pixel
    wide, fading to its mean `duty` where the period spans under a few pixels."""
    phase = np.mod(x / period, 1.0)
    edge = np.maximum(footprint / period, 1e-4)
    inside = np.clip((duty / 2 - np.abs(phase - 0.5)) / edge + 0.5, 0.0, 1.0)
    fade = _band(1.0 / period, footprint * 0.5)
    return (duty + (inside - duty) * fade).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The scene
