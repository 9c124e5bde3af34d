"""The ray budget: one quality knob, and the per-pixel sample count it implies.

``quality`` is a sample density: samples per square pixel of the blurred
pixel footprint. A pixel that the largest circle of confusion of radius r
(pixels) can reach integrates over its unit square dilated by a disc of
radius r, whose area is (Steiner's formula) ``1 + 4 r + pi r^2``. So

    samples(r) = 0                                   no layer reaches the pixel
               = 1                                   r == 0 (only in-focus content:
                                                     the box texel is constant over the
                                                     pixel, one ray is exact)
               = 2 * ceil(quality * (1 + 4r + pi r^2) / 2)   otherwise

always even, so that it splits into two independent half-budget estimates.
This is the pilot pass; ``refine`` then adds ``REFINE_FACTOR`` times as many
rays where the pilot's display error is large, so the total is about three
times the pilot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from renderers.errors import InvalidInput

#: Chosen so that ``datagen bench raytrace`` reaches >= 45 dB against a render
#: at 16x this budget on the benchmark scene (see docs/benchmarks.md).
DEFAULT_QUALITY = 0.125


@dataclass(frozen=True)
class RayBudget:
    """quality: samples per square pixel of blurred footprint (> 0); seed: sample pattern seed (>= 0)."""

    quality: float = DEFAULT_QUALITY
    seed: int = 0

    def __post_init__(self):
        if not isinstance(self.quality, (int, float, np.integer, np.floating)) \
                or not math.isfinite(self.quality) or self.quality <= 0:
            raise InvalidInput(f"budget quality = {self.quality!r}: use a finite sample density > 0 "
                               f"(samples per square pixel of blur; default {DEFAULT_QUALITY})")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) \
                or not 0 <= self.seed < 2 ** 63:
            raise InvalidInput(f"budget seed = {self.seed!r}: use an integer in [0, 2^63)")

    def to_dict(self) -> dict:
        return {"quality": float(self.quality), "seed": int(self.seed)}


def samples_for_radius(radius: np.ndarray, reached: np.ndarray, quality: float) -> np.ndarray:
    """Per-pixel sample count (int32) from the largest reaching blur radius (pixels)."""
    footprint = 1.0 + 4.0 * radius + math.pi * radius * radius
    blurred = 2 * np.ceil(quality * footprint / 2.0)
    samples = np.where(radius > 0.0, blurred, 1.0)
    return np.where(reached, samples, 0.0).astype(np.int32)
