"""Variance-driven refinement: where the next rays go, from the jackknife estimate.

Per pixel i with n_i rays, ``estimate`` gives the display variance ``v_i``
(RGB mean, the estimate the target is checked on) and the pooled variance
``p_i`` (the mean per-ray variance of the other pixels of its 5x5 window over
n_i, ``estimate.pooled``), so its per-ray display standard deviation is
``sigma_i = sqrt(n_i p_i)``: a pixel's own splits do not decide its own rays,
so its estimate is not selected low (see ``estimate``).

Target mode. With n_i' rays the pixel's variance becomes
``v_i (n_i / n_i')^a``, a = 1 the 1/n law, larger where scrambled Sobol
converges faster (``convergence_exponent`` reads a from the last round, in
[1, MAX_EXPONENT]), so the image MSE after the round is predicted as
``(1/N) sum_i v_i (n_i / n_i')^a``. The allocation is the Lagrange optimum
for the per-ray deviations, ``n_i' = c sigma_i``, clipped,

    n_i' = clip(c sigma_i, lo_i, cap),   lo_i = n_i (counts only grow),

with the smallest c whose prediction reaches ``AIM x M`` (M the target MSE,
or less by the stop rule's margin of 2 standard errors where that is larger;
bisection in log c, ``_scale_for_goal``, over per-pixel pieces computed once
a round so that no power is taken inside it); a round then takes its share
of that, at most ``PIXEL_GROWTH`` n_i per pixel and ``MAX_GROWTH`` x the
rays in all (a smaller c if that binds, ``_scale_for_budget``), and
re-measures. Once the estimate meets the goal no bisection runs: only the
bound's pixels get rays. The shape follows the pooled deviation (a pixel
whose rays all missed a highlight its neighbours met is not starved); the
scale follows the estimate, so the round lands at the target.

Per-pixel bound b on the RMS error (max over RGB, checked on
``estimate.bound``): a pixel over it (``bound_i > b^2``, only those) has
``lo_i`` raised to the rays that bring it to ``BOUND_AIM x b^2`` if its bound
falls as n^-r_i, ``n_i (bound_i / (BOUND_AIM b^2))^(1/r_i)``: r_i = 1 (the
1/n law) while the goal is ahead, where the pixel is newly over, and wherever
its bound is a jackknife (a slower apparent fall there is the noise of rare
hits: extrapolated, it sent ~2,000 rays to pixels of a gamma-4.6 variant
that ended 28x under the bound); once only the bound is left, a pixel whose
bound may hold a floor (``estimate.ErrorEstimate.bound_floored``) that was
over, got rays and still is takes the rate its bound showed, in
[2/gamma, 1] (``bound_rates``; a floor near black falls as n^-(2/gamma)),
so that it is done in a round or two rather than a ray or so per pixel for
each of many rounds.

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
#: Target mode: allocate for AIM x the target MSE. Not for the stop rule's own margin (2 standard
#: errors, ~1 % of the MSE by the last round, taken separately) but for single variants whose estimate
#: reads low: default-recipe variants read 0.63-1.59 of their measured variance. With AIM = 1 (and the
#: margin the round will end with) 12 variants of default scenes 0-2 at 512 px took 0.93x the rays and
#: one measured 44.7 dB against the build's 8x reference (45.1 at 0.9).
AIM = 0.9
#: Target mode: a pixel over the per-pixel bound gets the rays that bring it to BOUND_AIM x the bound.
BOUND_AIM = 0.9
#: Target mode: at most this factor more rays in the image per round (the allocation then
#: follows sigma for that total): a noisy pilot's extrapolation is re-measured before the rest.
MAX_GROWTH = 4
#: Target mode: at most this factor more rays per pixel per round.
PIXEL_GROWTH = 16
#: The fastest convergence the allocation assumes (v ~ n^-a). Scrambled Sobol reaches
#: n^-(1 + 2/d) = n^-1.5 on the 4D integrals' discontinuities asymptotically, but a pilot's
#: few rays per split overstate the variance more than that: the estimate fell 16x for 3x the
#: rays after a pilot of 4 splits of 4 rays on the bench raytrace scene.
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
def _pieces(sigma, variance, rays, low, high, exponent):
    """Per pixel, what the prediction and the rays are as a function of c, computed once per round:
    n_i' = lo_i for c <= c_lo_i = lo_i / sigma_i, hi_i for c >= c_hi_i = hi_i / sigma_i, c sigma_i
    between, so v_i (n_i / n_i')^a is v_i (n_i / lo_i)^a, v_i (n_i / hi_i)^a or c^-a v_i (n_i / sigma_i)^a
    (no power inside the bisection). Most pixels share n_i / lo_i = 1 and n_i / hi_i = 1 / PIXEL_GROWTH:
    their power is taken once (the same value)."""
    size = sigma.size
    c_lo, c_hi = np.empty(size), np.empty(size)
    at_lo, at_hi, between = np.empty(size), np.empty(size), np.empty(size)
    ratio_hi, power_hi = math.nan, math.nan  # the last n_i / hi_i and its power
    for i in range(size):
        low_i = min(low[i], high[i])
        if sigma[i] > 0.0:
            c_lo[i], c_hi[i] = low_i / sigma[i], high[i] / sigma[i]
        else:  # n_i' = lo_i whatever c
            c_lo[i], c_hi[i] = math.inf, math.inf
        if variance[i] > 0.0:
            ratio = rays[i] / low_i
            at_lo[i] = variance[i] * (1.0 if ratio == 1.0 else ratio ** exponent)  # 1^a = 1 exactly
            ratio = rays[i] / high[i]
            if ratio != ratio_hi:
                ratio_hi, power_hi = ratio, ratio ** exponent
            at_hi[i] = variance[i] * power_hi
            between[i] = variance[i] * (rays[i] / sigma[i]) ** exponent if sigma[i] > 0.0 else 0.0
        else:
            at_lo[i] = at_hi[i] = between[i] = 0.0
    return c_lo, c_hi, at_lo, at_hi, between


@numba.njit(cache=True)
def _predicted(scale, c_lo, c_hi, at_lo, at_hi, between, exponent):
    """sum_i v_i (n_i / clip(scale sigma_i, lo_i, hi_i))^a from ``_pieces``, in pixel order."""
    total = 0.0
    power = scale ** -exponent if scale > 0.0 else math.inf
    for i in range(c_lo.size):
        if scale <= c_lo[i]:
            total += at_lo[i]
        elif scale >= c_hi[i]:
            total += at_hi[i]
        else:
            total += between[i] * power
    return total


@numba.njit(cache=True)
def _rays(scale, sigma, low, high):
    """sum_i clip(scale sigma_i, lo_i, hi_i), in pixel order."""
    total = 0.0
    for i in range(sigma.size):
        total += min(max(scale * sigma[i], low[i]), high[i])
    return total


@numba.njit(cache=True)
def _steps(lo, hi):
    """Bisection steps on [lo, hi] in log c for 1e-4 relative precision in c (far below the rounding
    of counts to SPLITS)."""
    return int(math.ceil(math.log2(max(hi - lo, 1e-4) / 1e-4)))


@numba.njit(cache=True)
def _bracket(sigma, low, high):
    """log of the c range over which some n_i' = clip(c sigma_i, lo_i, hi_i) changes (lo > hi: none)."""
    smallest, largest = math.inf, 0.0
    for i in range(sigma.size):
        if sigma[i] > 0.0:
            smallest = min(smallest, low[i] / sigma[i])
            largest = max(largest, high[i] / sigma[i])
    if largest == 0.0:
        return 0.0, -1.0
    return math.log(smallest), math.log(largest)


@numba.njit(cache=True)
def _scale_for_goal(sigma, variance, rays, low, high, goal, exponent):
    """The smallest c with sum_i v_i (n_i / clip(c sigma_i, lo_i, hi_i))^a <= goal (bisection in
    log c); 0 if lo already meets the goal."""
    c_lo, c_hi, at_lo, at_hi, between = _pieces(sigma, variance, rays, low, high, exponent)
    if _predicted(0.0, c_lo, c_hi, at_lo, at_hi, between, exponent) <= goal:
        return 0.0
    lo, hi = _bracket(sigma, low, high)
    if lo > hi:
        return 0.0
    for _ in range(_steps(lo, hi)):
        middle = 0.5 * (lo + hi)
        if _predicted(math.exp(middle), c_lo, c_hi, at_lo, at_hi, between, exponent) <= goal:
            hi = middle
        else:
            lo = middle
    return math.exp(hi)


@numba.njit(cache=True)
def _scale_for_budget(sigma, low, high, budget):
    """The largest c with sum_i clip(c sigma_i, lo_i, hi_i) <= budget (bisection in log c)."""
    lo, hi = _bracket(sigma, low, high)
    if lo > hi:
        return 0.0
    for _ in range(_steps(lo, hi)):
        middle = 0.5 * (lo + hi)
        if _rays(math.exp(middle), sigma, low, high) > budget:
            hi = middle
        else:
            lo = middle
    return math.exp(hi) if _rays(math.exp(hi), sigma, low, high) <= budget else math.exp(lo)


@numba.njit(cache=True)
def _pair_ids(first, second):
    """Per entry the index of its (first, second) pair among the distinct pairs, and the distinct pairs
    (order of first appearance), by open addressing on the integer counts."""
    size = 1
    while size < 2 * first.size:
        size *= 2
    slot_pair = np.full(size, -1, np.int64)
    ids = np.empty(first.size, np.int64)
    pairs = np.empty((first.size, 2))
    count = 0
    for i in range(first.size):
        slot = (np.int64(first[i]) * 1000003 + np.int64(second[i])) & (size - 1)
        while True:
            pair = slot_pair[slot]
            if pair < 0:
                slot_pair[slot] = pair = count
                pairs[count, 0], pairs[count, 1] = first[i], second[i]
                count += 1
                break
            if pairs[pair, 0] == first[i] and pairs[pair, 1] == second[i]:
                break
            slot = (slot + 1) & (size - 1)
        ids[i] = pair
    return ids, pairs[:count]


@numba.njit(cache=True)
def _fit_exponent(before, rays_before, after, rays_after):
    """The exponent a in [1, MAX_EXPONENT] with sum before_i (n_i / n_i') ** a = sum after_i (bisection).
    Pixels share few (n_i, n_i') pairs: each step takes one power per pair, then sums in pixel order."""
    measured = 0.0
    for i in range(before.size):
        measured += after[i]
    ids, pairs = _pair_ids(rays_before, rays_after)
    power = np.empty(len(pairs))
    lo, hi = 1.0, MAX_EXPONENT
    for _ in range(16):  # 1e-5 in the exponent
        middle = 0.5 * (lo + hi)
        for pair in range(len(pairs)):
            power[pair] = (pairs[pair, 0] / pairs[pair, 1]) ** middle
        predicted = 0.0
        for i in range(before.size):
            predicted += before[i] * power[ids[i]]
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


def bound_rates(bound: np.ndarray, rays: np.ndarray, bound_before: np.ndarray, rays_before: np.ndarray,
                pixel_error: float, floored: np.ndarray, gamma: float) -> np.ndarray:
    """The rate a (bound ~ n^-a) at which each pixel's pooled bound is taken to fall in the next round,
    float64: 1 (the 1/n law of sampling noise) for a pixel newly over the bound ``pixel_error^2``
    and for every pixel whose bound is a jackknife (an apparent slower fall there is the noise of rare
    hits, and extrapolating it sends thousands of rays to a pixel); for one whose bound may hold a floor
    (``floored``, ``estimate.ErrorEstimate.bound_floored``) that was over it, got rays and still is,
    the rate the last round showed, in [min(1, 2/gamma), 1] (a floor near black falls as n^-(2/gamma)).
    Any shape (the whole image or the pixels a round gave rays), the same for every argument."""
    limit = pixel_error ** 2
    stubborn = floored & (bound > limit) & (bound_before > limit) & (rays > rays_before) & (rays_before >= SPLITS)
    rate = np.ones(rays.shape)
    if stubborn.any():
        shown = np.log(bound_before[stubborn] / bound[stubborn]) / np.log(rays[stubborn] / rays_before[stubborn])
        rate[stubborn] = np.clip(shown, min(1.0, 2.0 / gamma), 1.0)
    return rate


@numba.njit(cache=True)
def _gather(pooled, mean_variance, bound, rays, rate, limit, capped):
    """One pass over the image in pixel order: for the sampled pixels (>= SPLITS rays), their
    per-ray deviation sigma_i, RGB-mean variance v_i, count n_i and the round's limits lo_i <= hi_i
    (``target_samples``; ``rate`` None: every bound falls as 1/n); and the summed variance of the
    others (exact pixels, fixed error)."""
    height, width = rays.shape
    size = 0
    for row in range(height):
        for col in range(width):
            size += rays[row, col] >= SPLITS
    sigma, mean, count = np.empty(size), np.empty(size), np.empty(size)
    low, high = np.empty(size), np.empty(size)
    fixed = 0.0
    i = 0
    for row in range(height):
        for col in range(width):
            v = mean_variance[row, col]
            n = float(rays[row, col])
            if rays[row, col] < SPLITS:
                fixed += v
                continue
            sigma[i] = math.sqrt(float(pooled[row, col]) * n)
            mean[i], count[i] = v, n
            high[i] = min(PIXEL_GROWTH * n, capped)
            wanted = n
            if bound[row, col] > limit:
                exponent = 1.0 if rate is None else 1.0 / rate[row, col]
                wanted = n * (bound[row, col] / (BOUND_AIM * limit)) ** exponent
            low[i] = min(wanted, high[i])
            i += 1
    return sigma, mean, count, low, high, fixed


@numba.njit(cache=True)
def _scatter(rays, scale, sigma, low, high, capped):
    """New totals (int64): clip(scale sigma_i, lo_i, hi_i) rounded up to SPLITS at the sampled
    pixels, in ``_gather``'s order, never fewer than before nor above the cap."""
    height, width = rays.shape
    new = rays.copy()
    i = 0
    for row in range(height):
        for col in range(width):
            if rays[row, col] < SPLITS:
                continue
            wanted = SPLITS * math.ceil(min(max(scale * sigma[i], low[i]), high[i]) / SPLITS)
            new[row, col] = min(max(rays[row, col], np.int64(wanted)), np.int64(capped))
            i += 1
    return new


def target_samples(estimate, rays: np.ndarray, target_mse: float, pixel_error: float | None,
                   cap: int, exponent: float = 1.0, bound_rate: np.ndarray | None = None,
                   margin: float = 0.0) -> np.ndarray:
    """Next ray totals (int64) for the target MSE from an ``estimate.ErrorEstimate``, with variance
    falling as n^-exponent (``convergence_exponent``) and each pixel's bound as n^-bound_rate
    (``bound_rates``; None: 1); see the module docstring."""
    capped = SPLITS * (cap // SPLITS)
    # Only pixels over the bound, each to BOUND_AIM x it at its own rate: few pixels, and a round
    # that leaves one over costs a full round for it alone.
    limit = math.inf if pixel_error is None else float(pixel_error) ** 2
    sigma, variance, n, low, high, fixed = _gather(estimate.pooled, estimate.mean_variance, estimate.bound, rays,
                                                   bound_rate, limit, float(capped))
    if sigma.size == 0:
        return rays
    # Below the target by the larger of (1 - AIM) x it and the stop rule's own margin (``margin``, its
    # 2 standard errors): where the image estimate is noisy (rare HDR hits) 10 % is not enough, and a
    # round that thinks the goal holds gives no rays while the stop rule still waits.
    goal = rays.size * min(AIM * target_mse, target_mse - margin) - fixed
    # This round's share of the allocation that reaches the goal with no limit but the cap: at most
    # PIXEL_GROWTH x per pixel and MAX_GROWTH x in all (a pixel that needs more than a round may
    # give does not inflate the others).
    if float(variance.sum()) <= goal:
        scale = 0.0  # the goal holds already: only the bound's pixels get rays (counts only grow)
    else:
        budget = max(MAX_GROWTH * float(n.sum()), float(low.sum()))
        scale = _scale_for_budget(sigma, low, high, budget)
        if goal > 0.0:
            uncapped = np.full(sigma.size, float(capped))
            scale = min(scale, _scale_for_goal(sigma, variance, n, low, uncapped, goal, float(exponent)))
    return _scatter(rays, scale, sigma, low, high, capped)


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
