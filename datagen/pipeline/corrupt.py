"""The build's corrupted disparity copies: ``corruption.count`` per scene (Sec. 3's augmentation).

What a corruption is (blur, dilation, erosion, and how its parameters are
drawn) lives on the read side, ``datagen.dataset.corruption``, so the torch
loader can draw fresh ones per item the same way; this module draws the
stored copies from the recipe. Input and output are normalised disparity
maps (float32, [0, 1], 1 = nearest).
"""
from __future__ import annotations

import numpy as np

from datagen.dataset.corruption import amount, corrupt_disparity, draw_corruption
from datagen.pipeline.recipe import CorruptionSpec

__all__ = ["corrupt_disparity", "draw_corruptions"]


def draw_corruptions(disparity: np.ndarray, spec: CorruptionSpec,
                     rng: np.random.Generator) -> list[tuple[np.ndarray, dict]]:
    """``spec.count`` corrupted copies and their parameters ``{"kind", "sigma" | "radius"}``."""
    if not spec.enabled:
        return []
    corrupted = []
    for _ in range(spec.count):
        params = draw_corruption(spec.kinds, spec.blur_sigma, spec.radius, rng)
        corrupted.append((corrupt_disparity(disparity, params["kind"], amount(params)), params))
    return corrupted
