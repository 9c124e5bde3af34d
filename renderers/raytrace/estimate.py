"""The error estimate: per pixel and channel, the display-space variance from independent splits.

Each pixel's rays go to ``kernel.SPLITS`` = 4 independent randomised-QMC
estimates (own Owen scrambling each, ``sampling``) of the same integral.
With per-split means ``m_s`` (plus the exact part ``c`` of ``exact``, the
same for every split) the pixel's linear value is ``m = c + mean_s m_s`` and
its display value ``D(m)``, ``D(v) = clip(max(v, 0) ** (1/gamma), 0, 1)``,
the image the PSNR target is stated on. D is non-linear (steep near 0 at
high gamma, flat where clipped), so the variance of D(m) is estimated by the
delete-one jackknife over the splits (Efron & Stein 1981), which evaluates
D at means of 3/4 of the rays rather than at a single split's:

    m_(s) = c + (sum_t m_t - m_s) / (S - 1),
    Var[D(m)] ~ (S - 1) / S  sum_s (D(m_(s)) - mean_t D(m_(t)))^2,

per channel, with D extended to negative split means (``to_display_signed``).
The image estimate is the mean over pixels and channels (the expected
squared display error, i.e. the PSNR the render reaches), with the standard
error of that mean from the jackknife's own spread (a jackknife variance
from S splits has relative variance ~ 2 / (S - 1)); ``datagen bench
raytrace`` measures its calibration against independent renders. For
allocating rays (``refine``) each pixel takes the larger of its own per-ray
variance and its 5x5 neighbourhood's mean (``pooled``): rare events (a
blurred HDR highlight that a pixel's rays all missed) show in the
neighbours that met them, and without pooling such pixels starve.

Never zero by accident: where all splits of a pixel agree exactly in a
channel (every ray returned the same value there, typically 0) while the
pixel's footprint holds several values, the estimate of that channel is at
least the display error of missing a part of weight 1 / (n + 2) of the
footprint (Laplace's rule of succession after n agreeing rays):
``(D(m +- range / (n + 2)) - D(m))^2``,
with ``range`` the spread of the all-in-focus linear values within the
footprint (the pixel square dilated by the visible layers' blur: the texels
within ceil(r) px). Near black at
high gamma this is large, as the display error there is.
Exact pixels (one in-focus ray, or ``exact``'s closed form) have zero error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from renderers.raytrace.kernel import SPLITS

#: Window half-sizes (px) at which the footprint range is evaluated; a pixel uses
#: the first one that covers its blur (a superset of its footprint).
_POOL = 5
_RANGE_LEVELS = (0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256)


@dataclass(frozen=True, eq=False)
class ErrorEstimate:
    """variance: (H, W, 3) float64 estimated display variance; pooled: the same, each pixel at least
    its neighbourhood's per-ray variance (``pooled``, for allocating rays); sampled: ``pooled``
    without the never-zero floor (the per-pixel bound is checked on what the rays measured: a
    floor near black at high gamma can demand more rays than any cap); mse: the mean of
    ``variance``; mse_error: the standard error of ``mse``; jackknife_mse: the mean before the
    floor; floored: pixels where some channel's splits agreed and took the floor."""

    variance: np.ndarray
    pooled: np.ndarray
    sampled: np.ndarray
    mse: float
    mse_error: float
    jackknife_mse: float
    floored: int

    @property
    def psnr(self) -> float:
        return math.inf if self.mse <= 0.0 else -10.0 * math.log10(self.mse)

    def pixel_rms(self) -> np.ndarray:
        """(H, W) float32 estimated RMS display error (root of the RGB mean variance)."""
        return np.sqrt(self.variance.mean(axis=2)).astype(np.float32)


def to_display_signed(linear: np.ndarray, gamma: float) -> np.ndarray:
    """D extended to negative values, sign(v) min(|v| ** (1/gamma), 1), float64.

    A split mean is negative only by noise (a control variate's difference);
    clamping it to 0 as D does would hide that noise from the jackknife.
    """
    return np.sign(linear) * np.minimum(np.abs(linear) ** (1.0 / gamma), 1.0)


def pooled(variance: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """max(own, 5x5 neighbourhood mean) of the per-ray variance n v, divided by n again (per channel).

    A highlight that a pixel's rays all missed, or a rare control-variate
    difference, shows in the neighbours whose rays met it: the error is
    spatially coherent, the per-pixel jackknife has 3 degrees of freedom.
    """
    sampled = (rays >= SPLITS).astype(np.float32)
    n = np.maximum(rays, 1).astype(np.float64)[..., None]
    per_ray = (variance * n).astype(np.float32)
    weight = cv2.blur(sampled, (_POOL, _POOL))[..., None]
    local = cv2.blur(per_ray * sampled[..., None], (_POOL, _POOL)) / np.maximum(weight, 1e-12)
    return np.where(sampled[..., None] > 0, np.maximum(per_ray, local) / n, variance)


def rays_per_split(rays: np.ndarray) -> np.ndarray:
    """Rays in each split (float64, >= 1): a one-ray pixel holds its exact ray in every split."""
    return np.maximum(rays // SPLITS, 1).astype(np.float64)


def resolve(sums: np.ndarray, offset: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """(H, W, 4) float64 linear RGBA: exact part + mean of the split means."""
    return offset + sums.sum(axis=2) / (SPLITS * rays_per_split(rays))[..., None]


def footprint_range(composite: np.ndarray, radius: np.ndarray, where: np.ndarray) -> np.ndarray:
    """(H, W, 3) max - min of the (linear) composite over the texels within ceil(radius) px of the pixel.

    Evaluated only at pixels ``where`` (0 elsewhere).
    """
    out = np.zeros(composite.shape, np.float64)
    if not where.any():
        return out
    image = composite.astype(np.float32)
    window = np.ceil(radius)
    pending = where.copy()
    for level in _RANGE_LEVELS:
        chosen = pending & (window <= level)
        if chosen.any():
            kernel = np.ones((2 * level + 1, 2 * level + 1), np.uint8)
            spread = cv2.dilate(image, kernel) - cv2.erode(image, kernel)
            out[chosen] = spread[chosen]
            pending &= ~chosen
        if not pending.any():
            return out
    flat = image.reshape(-1, 3)
    out[pending] = flat.max(axis=0) - flat.min(axis=0)
    return out


@numba.njit(cache=True, parallel=True)
def _jackknife(sums, offset, rays, exponent, variance, value, agreed):
    """Per pixel and channel: the delete-one jackknife variance of D over the splits, the linear
    value (exact part + mean of the split means) and whether every split agreed exactly."""
    height, width = rays.shape
    for row in numba.prange(height):
        leave_one_out = np.empty(SPLITS)
        for col in range(width):
            n = rays[row, col]
            per_split = max(n // SPLITS, 1)
            for channel in range(3):
                same = n >= SPLITS
                total = 0.0
                for split in range(SPLITS):
                    total += sums[row, col, split, channel]
                value[row, col, channel] = offset[row, col, channel] + total / (SPLITS * per_split)
                if n < SPLITS:
                    continue
                first = sums[row, col, 0, channel]
                mean = 0.0
                for split in range(SPLITS):
                    own = sums[row, col, split, channel]
                    same = same and own == first
                    v = offset[row, col, channel] + (total - own) / ((SPLITS - 1) * per_split)
                    shown = min(abs(v) ** exponent, 1.0)
                    leave_one_out[split] = shown if v >= 0.0 else -shown
                    mean += leave_one_out[split]
                mean /= SPLITS
                spread = 0.0
                for split in range(SPLITS):
                    spread += (leave_one_out[split] - mean) ** 2
                variance[row, col, channel] = (SPLITS - 1) / SPLITS * spread
                agreed[row, col, channel] = same


def estimate_error(sums: np.ndarray, offset: np.ndarray, rays: np.ndarray, gamma: float,
                   composite_linear: np.ndarray, visible_blur: np.ndarray) -> ErrorEstimate:
    """The jackknife display variance of every pixel (see the module docstring)."""
    height, width = rays.shape
    variance = np.zeros((height, width, 3), np.float64)
    value = np.zeros((height, width, 3), np.float64)
    agreed = np.zeros((height, width, 3), np.bool_)
    _jackknife(sums, offset, rays, 1.0 / gamma, variance, value, agreed)
    jackknife_mse = float(variance.mean())
    sampled_only = pooled(variance, rays)
    # All splits equal in a channel: every ray most likely returned the same value there.
    if agreed.any():
        pixels = agreed.any(axis=2)
        spread_range = footprint_range(composite_linear, visible_blur, pixels)[agreed]
        missed = spread_range / (np.broadcast_to(rays[..., None], agreed.shape)[agreed].astype(np.float64) + 2.0)
        centre = value[agreed]
        shown = to_display_signed(centre, gamma)
        floor = np.maximum(np.square(to_display_signed(centre + missed, gamma) - shown),
                           np.square(shown - to_display_signed(centre - missed, gamma)))
        variance[agreed] = np.maximum(variance[agreed], floor)
    mse = float(variance.mean())
    # The spread of the jackknife entries; the floors are bounds, not noisy estimates.
    measured = np.where(agreed, 0.0, variance)
    mse_error = math.sqrt(2.0 / (SPLITS - 1) * float(np.square(measured).sum())) / variance.size
    return ErrorEstimate(variance=variance, pooled=pooled(variance, rays), sampled=sampled_only, mse=mse,
                         mse_error=mse_error, jackknife_mse=jackknife_mse, floored=int(agreed.any(axis=2).sum()))
