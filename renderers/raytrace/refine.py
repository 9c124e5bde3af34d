"""Variance-driven refinement: where the next rays go, from the jackknife estimate.

Per pixel i, ``estimate`` gives the display variance ``v_i`` (RGB mean) of
its current n_i rays (pooled with its neighbours', ``estimate.pooled``), so
its per-ray display variance is ``sigma_i^2 = n_i v_i``.

Target mode. The image MSE after refinement is ``(1/N) sum sigma_i^2 / n_i``;
the smallest total that brings it to ``AIM x M`` (M = the target MSE) is

    n_i = sigma_i  (sum_j sigma_j) / (N AIM M)          (Lagrange multiplier),

and a per-pixel bound b on the RMS error (max over RGB) adds
``n_i >= sigma_max,i^2 / b^2``. AIM < 1 aims slightly beyond the target so
that the last round does not fall just short; growth per round is limited to
``MAX_GROWTH`` (the 1/n law overshoots for randomised QMC, so each round
re-measures) and capped at the budget's ``max_rays_per_pixel``.

Fixed mode (``RayBudget(quality=q)``): one pass adds ``REFINE_FACTOR x pilot``
rays, shared in proportion to sigma_i (the allocation that minimises the
image MSE for a fixed total).

Counts only grow, stay multiples of SPLITS, and are a deterministic function
of the sums, so the result stays independent of threads and tiling.
"""
from __future__ import annotations

import numpy as np

from renderers.raytrace.budget import round_up_to_splits
from renderers.raytrace.kernel import SPLITS

#: Fixed mode: refinement rays as a multiple of the pilot's.
REFINE_FACTOR = 2.0
#: Target mode: allocate for AIM x the target MSE.
AIM = 0.9
#: Target mode: at most this factor more rays per pixel per round. The 1/n law the
#: allocation assumes is pessimistic for scrambled Sobol points (their error falls
#: faster), so a pilot's extrapolation overshoots; doubling and re-measuring does not.
MAX_GROWTH = 2
#: Target mode: growth per round that a pixel's own bound may ask for.
PIXEL_GROWTH = 16


def per_ray_sigma(variance: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sigma, sampled): per-ray display standard deviation (RGB mean of the pooled variance) and
    the mask of sampled pixels (>= SPLITS rays)."""
    sampled = rays >= SPLITS
    return np.where(sampled, np.sqrt(variance.mean(axis=2) * rays), 0.0), sampled


def target_samples(variance: np.ndarray, rays: np.ndarray, target_mse: float, pixel_error: float | None,
                   cap: int, measured: np.ndarray | None = None) -> np.ndarray:
    """Next ray totals (int64) for the target from the pooled variance (``measured``: the same
    without the never-zero floor, for the per-pixel bound); see the module docstring."""
    sigma, sampled = per_ray_sigma(variance, rays)
    wanted = np.zeros(rays.shape, np.float64)
    if sigma.sum() > 0.0:
        wanted = sigma * sigma.sum(dtype=np.float64) / (rays.size * AIM * target_mse)
    wanted = np.minimum(wanted, MAX_GROWTH * rays.astype(np.float64))
    if pixel_error is not None:
        # A pixel's own bound may jump further: few pixels, and each round re-measures them.
        worst = (variance if measured is None else measured).max(axis=2) * rays
        wanted = np.maximum(wanted, np.minimum(worst / (AIM * pixel_error ** 2),
                                               PIXEL_GROWTH * rays.astype(np.float64)))
    capped = SPLITS * (cap // SPLITS)
    new = np.minimum(np.maximum(rays, round_up_to_splits(np.minimum(wanted, capped))), capped)
    return np.where(sampled, np.maximum(new, rays), rays).astype(np.int64)


def refined_samples(variance: np.ndarray, rays: np.ndarray, cap: int) -> np.ndarray:
    """Fixed mode: new totals (int64) with REFINE_FACTOR x the pilot's rays shared by sigma."""
    sigma, sampled = per_ray_sigma(variance, rays)
    if sigma.sum() == 0.0:
        return rays
    total = (1.0 + REFINE_FACTOR) * rays[sampled].sum(dtype=np.float64)
    wanted = round_up_to_splits(np.minimum(total * sigma / sigma.sum(dtype=np.float64), cap))
    capped = SPLITS * (cap // SPLITS)
    return np.where(sampled, np.minimum(np.maximum(rays, wanted), max(capped, 1)), rays).astype(np.int64)
