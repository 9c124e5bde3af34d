"""Variance-driven refinement: where the next rays go, from the jackknife estimate.

Per pixel i with n_i rays, ``estimate`` gives the display variance ``v_i``
(RGB mean, the calibrated estimate the target is checked on) and the pooled
variance ``p_i >= v_i`` (at least its neighbourhood's per-ray variance,
``estimate.pooled``), so its per-ray display standard deviation is
``sigma_i = sqrt(n_i p_i)``.

Target mode. With n_i' rays the pixel's variance becomes
``v_i (n_i / n_i')^a``, a = 1 the 1/n law, larger where scrambled Sobol
converges faster (``convergence_exponent`` reads a from the last round, in
[1, MAX_EXPONENT]), so the image MSE after the round is predicted as
``(1/N) sum_i v_i (n_i / n_i')^a``. The allocation is the Lagrange optimum
for the per-ray deviations, ``n_i' = c sigma_i``, clipped,

    n_i' = clip(c sigma_i, lo_i, cap),   lo_i = n_i (counts only grow),

with the smallest c whose prediction reaches ``AIM x M`` (M the target MSE;
bisection, ``_scale``); a round then takes its share of that,
at most ``PIXEL_GROWTH`` n_i per pixel and ``MAX_GROWTH`` x the rays in all
(a smaller c if that binds), and re-measures. The shape follows the pooled
deviation (a pixel whose rays all missed a highlight its neighbours met is
not starved); the scale follows the calibrated estimate, so the round lands
at the target instead of at the pooled estimate's 1.4-1.6x pessimism. A
per-pixel bound b on the RMS error (max over RGB, checked on
``estimate.bound``) raises ``lo_i`` to ``n_i bound_i / (AIM b^2)``, only
where it binds.

Fixed mode (``RayBudget(quality=q)``): one pass adds ``REFINE_FACTOR x pilot``
rays, shared in proportion to sigma_i (the allocation that minimises the
image MSE for a fixed total).

Counts only grow, stay multiples of SPLITS, and are a deterministic function
of the sums (the bisection runs on one thread in a fixed order), so the
result stays independent of threads and tiling.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from renderers.raytrace.budget import round_up_to_splits
from renderers.raytrace.kernel import SPLITS

#: Fixed mode: refinement rays as a multiple of the pilot's.
REFINE_FACTOR = 2.0
#: Target mode: allocate for AIM x the target MSE (the margin the stop rule asks for).
AIM = 0.9
#: Target mode: at most this factor more rays in the image per round (the allocation then
#: follows sigma for that total): a noisy pilot's extrapolation is re-measured before the rest.
MAX_GROWTH = 4
#: Target mode: at most this factor more rays per pixel per round.
PIXEL_GROWTH = 16
#: The fastest convergence the allocation assumes (v ~ n^-a). Scrambled Sobol reaches
#: n^-(1 + 2/d) = n^-1.5 on the 4D integrals' discontinuities asymptotically, but a pilot's
#: 4 rays per split overstate the variance more than that: the estimate fell 16x for 3x the
#: rays after the pilot of the bench raytrace scene.
MAX_EXPONENT = 3.0
#: The rate the first round after the pilot assumes (none measured yet): an undershoot
#: costs a round, an overshoot rays.
PILOT_EXPONENT = 2.0


def per_ray_sigma(variance: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sigma, sampled): per-ray display standard deviation from an (H, W) variance map and the mask
    of sampled pixels (>= SPLITS rays)."""
    sampled = rays >= SPLITS
    return np.where(sampled, np.sqrt(variance * rays), 0.0), sampled


@numba.njit(cache=True)
def _predicted(scale, sigma, variance, rays, low, high, exponent):
    """sum_i v_i (n_i / clip(scale sigma_i, lo_i, hi_i)) ** exponent over the sampled pixels."""
    total = 0.0
    for i in range(sigma.size):
        if variance[i] > 0.0:
            ratio = rays[i] / min(max(scale * sigma[i], low[i]), high[i])
            total += variance[i] * (ratio if exponent == 1.0 else ratio ** exponent)
    return total


@numba.njit(cache=True)
def _rays(scale, sigma, low, high):
    total = 0.0
    for i in range(sigma.size):
        total += min(max(scale * sigma[i], low[i]), high[i])
    return total


@numba.njit(cache=True)
def _scale(sigma, variance, rays, low, high, goal, budget, exponent):
    """The smallest c with _predicted(c) <= goal, or the largest c whose rays stay within ``budget``
    if that is smaller (bisection in log c); 0 if lo already meets the goal (goal = -inf: the
    largest c within the budget)."""
    if _predicted(0.0, sigma, variance, rays, low, high, exponent) <= goal:
        return 0.0
    smallest, largest = math.inf, 0.0
    for i in range(sigma.size):
        if sigma[i] > 0.0:
            smallest = min(smallest, low[i] / sigma[i])
            largest = max(largest, high[i] / sigma[i])
    if largest == 0.0:
        return 0.0
    lo, hi = math.log(smallest), math.log(largest)
    # 1e-4 relative precision in c is far below the rounding of counts to SPLITS.
    for _ in range(int(math.ceil(math.log2(max(hi - lo, 1e-4) / 1e-4)))):
        middle = 0.5 * (lo + hi)
        scale = math.exp(middle)
        if (goal > -math.inf and _predicted(scale, sigma, variance, rays, low, high, exponent) <= goal) \
                or (budget < math.inf and _rays(scale, sigma, low, high) > budget):
            hi = middle
        else:
            lo = middle
    return math.exp(hi) if budget == math.inf or _rays(math.exp(hi), sigma, low, high) <= budget else math.exp(lo)


@numba.njit(cache=True)
def _fit_exponent(before, rays_before, after, rays_after):
    """The exponent a in [1, MAX_EXPONENT] with sum before_i (n_i / n_i') ** a = sum after_i (bisection)."""
    measured = 0.0
    for i in range(before.size):
        measured += after[i]
    lo, hi = 1.0, MAX_EXPONENT
    for _ in range(16):  # 1e-5 in the exponent
        middle = 0.5 * (lo + hi)
        predicted = 0.0
        for i in range(before.size):
            predicted += before[i] * (rays_before[i] / rays_after[i]) ** middle
        if predicted > measured:
            lo = middle
        else:
            hi = middle
    return 0.5 * (lo + hi)


def convergence_exponent(before: np.ndarray, rays_before: np.ndarray, after: np.ndarray,
                         rays_after: np.ndarray) -> float:
    """How fast the last round's estimate fell: the a of v ~ n^-a over the pixels it gave rays
    (variance maps (H, W), RGB mean), 1 (the 1/n law) where it cannot tell."""
    grown = (rays_before >= SPLITS) & (rays_after > rays_before)
    if not grown.any() or before[grown].sum() <= 0.0:
        return 1.0
    return float(_fit_exponent(before[grown], rays_before[grown].astype(np.float64), after[grown],
                               rays_after[grown].astype(np.float64)))


def target_samples(estimate, rays: np.ndarray, target_mse: float, pixel_error: float | None,
                   cap: int, exponent: float = 1.0) -> np.ndarray:
    """Next ray totals (int64) for the target MSE from an ``estimate.ErrorEstimate``, with variance
    falling as n^-exponent (``convergence_exponent``); see the module docstring."""
    sigma, sampled = per_ray_sigma(estimate.pooled, rays)
    capped = SPLITS * (cap // SPLITS)
    n = rays.astype(np.float64)
    low = n.copy()
    if pixel_error is not None:
        # A pixel's own bound may jump further: few pixels, and each round re-measures them.
        low = np.maximum(low, estimate.bound * n / (AIM * pixel_error ** 2))
    high = np.minimum(PIXEL_GROWTH * n, float(capped))
    low = np.minimum(low, high)
    variance = estimate.variance.mean(axis=2)
    goal = rays.size * AIM * target_mse - float(variance[~sampled].sum())
    if not sampled.any():
        return rays
    args = sigma[sampled], variance[sampled], n[sampled], low[sampled]
    # The allocation that reaches the goal with no limit but the cap, then this round's share of it:
    # at most PIXEL_GROWTH x per pixel and MAX_GROWTH x in all (a pixel that needs more than a
    # round may give does not inflate the others).
    ideal = _scale(*args, np.full(int(sampled.sum()), float(capped)), goal, math.inf, float(exponent))
    budget = max(MAX_GROWTH * float(n[sampled].sum()), float(low[sampled].sum()))
    affordable = _scale(*args, high[sampled], -math.inf, budget, float(exponent))
    scale = min(ideal, affordable)
    new = np.minimum(np.maximum(rays, round_up_to_splits(np.clip(scale * sigma, low, high))), capped)
    return np.where(sampled, np.maximum(new, rays), rays).astype(np.int64)


def refined_samples(variance: np.ndarray, rays: np.ndarray, cap: int) -> np.ndarray:
    """Fixed mode: new totals (int64) with REFINE_FACTOR x the pilot's rays shared by sigma
    (``variance``: (H, W, 3) per channel or (H, W) RGB mean)."""
    variance = variance.mean(axis=2) if variance.ndim == 3 else variance
    sigma, sampled = per_ray_sigma(variance, rays)
    if sigma.sum() == 0.0:
        return rays
    total = (1.0 + REFINE_FACTOR) * rays[sampled].sum(dtype=np.float64)
    wanted = round_up_to_splits(np.minimum(total * sigma / sigma.sum(dtype=np.float64), cap))
    capped = SPLITS * (cap // SPLITS)
    return np.where(sampled, np.minimum(np.maximum(rays, wanted), max(capped, 1)), rays).astype(np.int64)
