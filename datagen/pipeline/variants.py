"""Drawing a scene's variants: one (K, d_f, gamma, aperture) per render (Sec. 3, step iii).

Each scene gets ``recipe.variants`` lenses drawn from its own ``"variants"``
random stream (``datagen.seeds``), in a fixed order (variant by variant:
K, d_f, gamma, blades, rotation), so a scene's variants depend only on
(master seed, scene index, recipe).

Units and conventions (docs/conventions.md): K in pixels of blur radius per
unit of normalised disparity; d_f in [0, 1], 1 = nearest; gamma in [1, 5]
with ``linear = display ** gamma``; the aperture rotation phi in radians
(a polygon vertex at image angle -phi).
"""
from __future__ import annotations

import math

import numpy as np

from datagen import draws
from datagen.pipeline.recipe import Distribution, Recipe
from renderers.scene import Aperture, Lens


def draw(distribution: Distribution, rng: np.random.Generator, variant: int) -> float:
    """One value of ``distribution``; ``variant`` picks the point of a grid.

    Every kind consumes exactly one uniform draw, so changing one field's
    distribution never shifts the draws of the others.
    """
    u = rng.random()
    if distribution.dist == "constant":
        return float(distribution.value)
    if distribution.dist == "uniform":
        return draws.uniform(u, distribution.low, distribution.high)
    if distribution.dist == "loguniform":
        return draws.log_uniform(u, distribution.low, distribution.high)
    if distribution.dist == "choice":
        values = distribution.values
        weights = np.asarray(distribution.weights or [1.0] * len(values), dtype=np.float64)
        cumulative = np.cumsum(weights / weights.sum())
        return float(values[min(int(np.searchsorted(cumulative, u, side="right")), len(values) - 1)])
    if distribution.dist == "grid":
        if distribution.count == 1:
            return float(distribution.low)
        step = (distribution.high - distribution.low) / (distribution.count - 1)
        return float(distribution.low + (variant % distribution.count) * step)
    raise AssertionError(f"unknown distribution {distribution.dist}")


def draw_variants(recipe: Recipe, disparity: np.ndarray, rng: np.random.Generator) -> list[Lens]:
    """The scene's lenses, given its all-in-focus disparity map (for the scene-relative ranges)."""
    lens_spec = recipe.lens
    d_min, d_max = float(disparity.min()), float(disparity.max())
    lenses = []
    for variant in range(recipe.variants):
        blur = draw(lens_spec.K, rng, variant)
        focus = draw(lens_spec.focus_disparity, rng, variant)
        if lens_spec.focus_range == "scene":
            focus = d_min + focus * (d_max - d_min)
        gamma = draw(lens_spec.gamma, rng, variant)
        blades = int(draw(recipe.aperture.blades, rng, variant))
        rotation = math.radians(draw(recipe.aperture.rotation_deg, rng, variant))
        if lens_spec.blur_parameter == "max_blur":
            # blur is the largest |S| wanted in the frame: K = max_blur / max|d - d_f|.
            reach = max(abs(d_max - focus), abs(d_min - focus))
            K = lens_spec.K_max if reach * lens_spec.K_max <= blur else blur / reach
        else:
            K = blur
        lenses.append(Lens(K=float(K), focus_disparity=float(min(max(focus, 0.0), 1.0)),
                           gamma=float(gamma), aperture=Aperture(blades, rotation if blades else 0.0)))
    return lenses
