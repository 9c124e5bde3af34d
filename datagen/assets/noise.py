"""Multi-scale value noise (fractional Brownian motion, fBm).

A sum of octaves: octave o is a grid of independent normal values, one per
cell of ``scale / 2**o`` pixels, upsampled bicubically to the image, with
amplitude ``persistence**o``. Octaves finer than about 1.5 px are skipped
(they would alias). The result is standardised to zero mean and unit
standard deviation per channel. With persistence near 0.5 the power spectrum
falls roughly as 1/f^2, the statistic of natural images.
"""
from __future__ import annotations

import cv2
import numpy as np


def fbm_noise(rng: np.random.Generator, height: int, width: int, channels: int,
              scale: float, octaves: int, persistence: float) -> np.ndarray:
    """Standardised fBm noise, float32 ``(height, width, channels)``; ``scale`` is the coarsest cell in px."""
    total = np.zeros((height, width, channels), np.float32)
    amplitude = 1.0
    for octave in range(octaves):
        cell = scale / 2.0 ** octave
        if cell < 1.5:
            break
        grid = rng.standard_normal((int(np.ceil(height / cell)) + 1, int(np.ceil(width / cell)) + 1,
                                    channels)).astype(np.float32)
        layer = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amplitude * layer.reshape(height, width, channels)
        amplitude *= persistence
    total -= total.mean(axis=(0, 1))
    std = total.std(axis=(0, 1))
    return total / np.where(std > 0, std, 1.0)
