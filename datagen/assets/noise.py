"""Multi-scale value noise (fractional Brownian motion, fBm).

A sum of octaves: octave o is a grid of independent normal values, one per
cell of ``scale / 2**o`` pixels, upsampled bicubically to the image, with
amplitude ``persistence**o``. Octaves finer than about 1.5 px are skipped
(they would alias). The result is standardised to zero mean and unit
standard deviation per channel. With persistence near 0.5 the power spectrum
falls roughly as 1/f^2, the statistic of natural images.

The standardisation of a three-channel noise is one compiled pass
(``_standardise``) with NumPy's own arithmetic for ``mean`` and ``std`` over
axes (0, 1): float32 sums accumulated pixel after pixel (NumPy's order for
a reduction whose output runs along the innermost axis) and divided in
float64. The result is the same bits, at a fraction of the cost of NumPy's
length-3 inner loops.
"""
from __future__ import annotations

import cv2
import numba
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
        layer = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC).reshape(height, width, channels)
        # In place: the float32 products ``amplitude * layer`` without a temporary image per octave.
        total += np.multiply(layer, amplitude, out=layer)
        amplitude *= persistence
    if channels == 3:
        return _standardise(total.reshape(-1, channels)).reshape(height, width, channels)
    # One channel reduces along the innermost axis, where NumPy sums pairwise.
    total -= total.mean(axis=(0, 1))
    std = total.std(axis=(0, 1))
    total /= np.where(std > 0, std, 1.0)
    return total


@numba.njit(cache=True)
def _standardise(values):
    """``v -= mean; v /= (std or 1)`` per column of (pixels, channels) float32, in place; returned.

    Exactly NumPy's ``mean`` then ``std`` over the pixels: float32 running
    sums in pixel order, each divided by the count in float64 and rounded to
    float32; std from the mean of the already centred values, squares and
    their sum in float32.
    """
    pixels, channels = values.shape
    mean = _column_means(values)
    for pixel in range(pixels):
        for channel in range(channels):
            values[pixel, channel] -= mean[channel]
    centre = _column_means(values)
    squares = np.zeros(channels, np.float32)
    for pixel in range(pixels):
        for channel in range(channels):
            deviation = values[pixel, channel] - centre[channel]
            squares[channel] += deviation * deviation
    scale = np.empty(channels, np.float32)
    for channel in range(channels):
        std = np.sqrt(np.float32(np.float64(squares[channel]) / pixels))
        scale[channel] = std if std > 0 else np.float32(1.0)
    for pixel in range(pixels):
        for channel in range(channels):
            values[pixel, channel] /= scale[channel]
    return values


@numba.njit(cache=True)
def _column_means(values):
    pixels, channels = values.shape
    sums = np.zeros(channels, np.float32)
    for pixel in range(pixels):
        for channel in range(channels):
            sums[channel] += values[pixel, channel]
    means = np.empty(channels, np.float32)
    for channel in range(channels):
        means[channel] = np.float32(np.float64(sums[channel]) / pixels)
    return means
