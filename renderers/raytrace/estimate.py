"""The error estimate: per pixel and channel, the display-space variance from independent splits.

Each pixel's rays go to ``kernel.SPLITS`` = 3 independent randomised-QMC
estimates (own Owen scrambling each, ``sampling``) of the same integral.
With per-split means ``m_s`` (plus the exact part ``c`` of ``exact``, the
same for every split) the pixel's linear value is ``m = c + mean_s m_s`` and
its display value ``D(m)``, ``D(v) = clip(max(v, 0) ** (1/gamma), 0, 1)``,
the image the PSNR target is stated on. D is non-linear (steep near 0 at
high gamma, flat where clipped), so the variance of D(m) is estimated by the
delete-one jackknife over the splits (Efron & Stein 1981), which evaluates
D at means of 2/3 of the rays rather than at a single split's:

    m_(s) = c + (sum_t m_t - m_s) / (S - 1),
    Var[D(m)] ~ (S - 1) / S  sum_s (D(m_(s)) - mean_t D(m_(t)))^2,

per channel, with D extended to negative split means (``to_display_signed``);
where the delete-one means lie within 1/8 of m, ``_jackknife`` sums D's
binomial series about m instead (one power instead of S, within 4e-8 relative).
The image estimate is the mean over pixels and channels (the expected
squared display error, i.e. the PSNR the render reaches), with the standard
error of that mean from the jackknife's own spread (a jackknife variance
from S splits has relative variance ~ 2 / (S - 1)); ``datagen bench
raytrace`` measures its calibration against independent renders. What the
render stops on is the jackknife itself (with the floor below), uncorrected.

Why three splits. The pixel's value is the mean of its splits, and scrambled
Sobol's variance falls faster than 1/n (~n^-1.4 at these counts: 4 dB per
doubling), so S splits of n/S points each cost about S^0.4 x the variance
of one n-point sequence: the split count is paid in rays. Measured on the
ray maps of 45 dB renders of ``datagen bench accuracy``'s 'medium' and 'hard'
scenes (256 px, the same rays for every S, 4 seeds) against an independent
reference at 18x the rays: 4 splits have 1.26x / 1.15x the variance of 3
and 1.47x / 1.35x that of 2. Two splits are not enough, pooled or not:
the per-pixel jackknife then evaluates D at the other split's mean, which
misreads the clipped display of HDR highlights (0.77-0.88 of the measured
variance on the HDR scene of ``datagen bench raytrace`` at the target, 2.4
at fixed quality 1), and the bound's own-outlier test fires on 0.5 % of
pixels by chance (chi^2 with one degree of freedom over 8), selecting on
the pixel's own reading: 0.90 on the default-recipe variants (0.98 with
the test at 18x, HDR still 0.77). Three keep the calibration within the
goal (``datagen bench raytrace``: figures in docs/raytrace.md); the window's
pooling (24 neighbours' splits) is what the allocation and bound rest on.

That holds because no pixel's own splits decide its own rays. A pixel's
jackknife is unbiased for the rays it has, but if its own reading chose
those rays (more where it read high) the pixels left alone are those that
read low: with the former pooling, max(own, 5x5 mean), the jackknife read
0.81-0.83 of the measured variance after the target's rounds on
default-recipe variants and needed a fitted correction that over-corrected
where rounds barely select. So for allocating rays (``refine``) each pixel
takes the mean per-ray variance (RGB mean) of the other sampled pixels of
its 5x5 window (``_pool_row``): rare events (a blurred HDR highlight that a
pixel's rays all missed) show in the neighbours that met them, and without
pooling such pixels starve. The per-pixel bound is checked on the same
pooling of the largest channel's jackknife variance (``bound``), at least
the pixel's own floor where its footprint is known (a prior, not a reading)
and its own jackknife where that exceeds ``BOUND_OUTLIER`` x its
neighbours' (an isolated feature that only the pixel sees). Measured by
``datagen bench raytrace`` (path by path, 16 default-recipe variants of
master seed 2 at 256 px, jackknife over measured variance): 0.83 with the
former pooling, 0.91 with the allocation from the neighbours only, 1.02
with the bound from them as well, 0.97 with the own floor and outliers in
the bound; the stop rule (on the image mean) and re-estimating only the
traced pixels leave no measurable share.

Never zero by accident: where all splits of a pixel agree exactly in a
channel (every ray returned the same value there, typically 0) while the
pixel's footprint may hold several values, the estimate of that channel is
the expected squared display error of having missed a part of the footprint.
Prior: even odds on "the footprint is constant in that channel" (error 0)
against "it holds another value, of weight w", w with Jeffreys' prior
Beta(1/2, 1/2). After n agreeing rays the second has posterior odds
``a = E[(1 - w)^n] = Gamma(n + 1/2) / (Gamma(1/2) Gamma(n + 1)) ~ 1 / sqrt(pi (n + 1/2))``
and w the posterior mean 1 / (2 (n + 1)), so

    floor = a / (1 + a)  (D(m +- range / (2 (n + 1))) - D(m))^2,

with ``range`` the spread of the all-in-focus linear values within the
footprint (the pixel square dilated by the visible layers' blur: the texels
within ceil(r) px), the window widened to the largest blur visible at the
centres within it (rays that pass the edge of a sharper layer meet what its
neighbours see: a highlight behind the edge reaches the pixel, not its centre).
Where the blur is at most 1 px the own window (the pixel and its 8
neighbours) lies inside the footprint, which therefore does hold those
values: there the floor of that window takes odds 1 and the per-pixel bound
covers it too (the near-focus texture of ``datagen bench raytrace``). At a black pixel the
floor falls as n^-(1/2 + 2/gamma) (n^-0.9 at gamma 5): near black at high
gamma a highlight that n rays missed is still likely and visible (a weight
of 1e-6 of a highlight of 10 is 0.09 in display at gamma 4.7). An even prior
on w (Laplace) with these odds falls as n^-(1 + 2/gamma) and was measured 5x
optimistic on such pixels of a gamma-4.7 default-recipe variant against a
reference at 10x the rays; the bound without odds falls as n^-(2/gamma) and
sent them to the ray cap.
Exact pixels (one in-focus ray, or ``exact``'s closed form) have zero error.
A control variate's pixels (an exact part and rays, ``exact``) take no floor
where their blur exceeds 1 px: their footprint is integrated exactly but for
the tilt's correction, which is non-zero only on slivers near texel edges
(within 1 px the floor stays: the near-focus texture's tilt moves rays across
texels of a saturated palette, 0.06 off without it). Measured on 48 default-recipe
variants (master seed 1, 256 px) against a second independent render, the
error of such channels where all splits agreed was nil (-0.0003 of the
measured MSE per render) while the floor charged 1.3-8.5 % of it there (mean
per gamma), up to 88 % on a variant of K = 4.7.

Rounds (``render``) re-estimate only the pixels whose rays changed
(``ErrorEstimator.update``): their jackknife and floor, the horizontal box
sums and the pooling within 2 px of them, the row sums of their rows,
with the arithmetic of a whole-image pass bit for bit; the footprint spreads
are computed once per window size and kept.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from renderers.raytrace.kernel import SPLITS

#: The per-pixel bound takes a pixel's own jackknife only where it exceeds this multiple of its neighbours'
#: (``_pool_row``): an isolated feature no neighbour shares (the near-focus plane's tilt across a texel edge:
#: without it 1-5 of its 27,648 values ended above 0.05). Lower multiples select on the own reading more
#: often: with 4 splits, at 4x the default-recipe variants' jackknife read 0.93 of the measured variance, at
#: 8x 0.97; with 3 splits (2 degrees of freedom: 3e-4 of pixels over 8x by chance) 0.96 at 8x, 0.98 at 10.6x,
#: which leaves the HDR synthetic scene of ``datagen bench raytrace`` at 0.87 (0.98 at 8x).
BOUND_OUTLIER = 8.0
#: Pooling window (px) for allocation and the per-pixel bound.
_POOL = 5
#: Window half-sizes (px) at which the footprint range is evaluated; a pixel uses
#: the first one that covers its blur (a superset of its footprint).
_RANGE_LEVELS = (0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256)


@dataclass(frozen=True, eq=False)
class ErrorEstimate:
    """variance: (H, W, 3) float64 estimated display variance (jackknife, floored where the splits
    agreed); mean_variance: (H, W) float64 its mean over RGB, ``(v_r + v_g + v_b) / 3``; pooled: (H, W)
    RGB-mean variance from the other pixels of the 5x5 window, their mean per-ray variance over the
    pixel's n (``_pool_row``, for allocating rays); bound: (H, W) the same pooling of the largest
    channel's jackknife variance, without the floor but where the footprint is known (a floor near
    black at high gamma can demand more rays than any cap), at least the pixel's own floor there and
    its own jackknife where an outlier (``BOUND_OUTLIER``); mse: the mean of ``variance``; mse_error: the
    standard error of ``mse``; jackknife_mse: the mean before the floor; floored: pixels where some
    channel's splits agreed and took the floor; bound_floored: (H, W) bool, the pixels whose ``bound``
    may come from a floor (some pixel of their pooling window took one into its bound), the only
    ones whose bound can fall slower than the 1/n law of sampling noise."""

    variance: np.ndarray
    mean_variance: np.ndarray
    pooled: np.ndarray
    bound: np.ndarray
    bound_floored: np.ndarray
    mse: float
    mse_error: float
    jackknife_mse: float
    floored: int

    @property
    def psnr(self) -> float:
        return math.inf if self.mse <= 0.0 else -10.0 * math.log10(self.mse)

    def pixel_rms(self) -> np.ndarray:
        """(H, W) float32 estimated RMS display error (root of the RGB mean variance)."""
        return np.sqrt(self.mean_variance).astype(np.float32)


def to_display_signed(linear: np.ndarray, gamma: float) -> np.ndarray:
    """D extended to negative values, sign(v) min(|v| ** (1/gamma), 1), float64.

    A split mean is negative only by noise (a control variate's difference);
    clamping it to 0 as D does would hide that noise from the jackknife.
    """
    return np.sign(linear) * np.minimum(np.abs(linear) ** (1.0 / gamma), 1.0)


@numba.njit(cache=True)
def resolve(sums: np.ndarray, offset: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """(H, W, 4) float64 linear RGBA: exact part + mean of the split means, ``c + (sum_s t_s) / (S n_s)``
    with t_s a split's sum of ray values and n_s = max(n // S, 1) its rays (a one-ray pixel holds its
    exact ray in every split); the split sums added in split order, as ``sums.sum(axis=2)`` does, in
    one pass without temporaries."""
    height, width = rays.shape
    value = np.empty((height, width, 4))
    for row in range(height):
        for col in range(width):
            rays_in_all = SPLITS * float(max(rays[row, col] // SPLITS, 1))
            for channel in range(4):
                total = sums[row, col, 0, channel]
                for split in range(1, SPLITS):
                    total += sums[row, col, split, channel]
                value[row, col, channel] = offset[row, col, channel] + total / rays_in_all
    return value


class FootprintRange:
    """max - min of the (linear) composite over the texels within ceil(radius) px of each pixel, (H, W, 3).

    Computed on demand per window size (``_RANGE_LEVELS``) and kept: rounds ask for few pixels at a time
    (and a render whose splits never agree asks for none).
    The window is that of the largest blur visible within the pixel's own (``_window``).
    """

    def __init__(self, composite: np.ndarray, radius: np.ndarray):
        self._composite = composite
        self._blur = radius
        self._levels = np.asarray(_RANGE_LEVELS, np.float64)
        self._seen: dict[int, np.ndarray] = {}
        self._spread: dict[int, np.ndarray] = {}

    @functools.cached_property
    def _image(self) -> np.ndarray:
        return self._composite.astype(np.float32)

    @functools.cached_property
    def _radius(self) -> np.ndarray:
        return self._blur.astype(np.float32)

    def _own(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The pixels' own window: index into _RANGE_LEVELS of ceil(radius); len = the whole image."""
        return np.searchsorted(self._levels, np.ceil(self._blur[rows, cols]))

    def _window(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The window (index into _RANGE_LEVELS) of the largest blur visible within the pixels' own window:
        rays that pass a layer's edge there meet what the neighbours' centres see, at its blur (a highlight
        behind the edge of a sharper layer reaches the pixel but not its centre)."""
        own = self._own(rows, cols)
        seen = np.zeros(len(rows), np.float64)
        for index in np.unique(own):
            chosen = own == index
            if index not in self._seen:
                if index == len(_RANGE_LEVELS):
                    self._seen[index] = np.broadcast_to(self._radius.max(), self._radius.shape)
                else:
                    size = 2 * _RANGE_LEVELS[index] + 1
                    self._seen[index] = cv2.dilate(self._radius, np.ones((size, size), np.uint8))
            seen[chosen] = self._seen[int(index)][rows[chosen], cols[chosen]]
        return np.maximum(own, np.searchsorted(self._levels, np.ceil(seen)))

    def _at_level(self, index: int) -> np.ndarray:
        if index not in self._spread:
            if index == len(_RANGE_LEVELS):
                flat = self._image.reshape(-1, 3)
                self._spread[index] = np.broadcast_to(flat.max(axis=0) - flat.min(axis=0), self._image.shape)
            else:
                size = 2 * _RANGE_LEVELS[index] + 1
                kernel = np.ones((size, size), np.uint8)
                self._spread[index] = cv2.dilate(self._image, kernel) - cv2.erode(self._image, kernel)
        return self._spread[index]

    def known(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Whether every texel of the pixels' own window (``at(..., own=True)``) lies in their footprint:
        0 < blur <= 1 px (the pixel square dilated by any r > 0 meets its 8 neighbours)."""
        return (self._own(rows, cols) == 1) & (self._blur[rows, cols] > 0.0)

    def at(self, rows: np.ndarray, cols: np.ndarray, own: bool = False) -> np.ndarray:
        """(len(rows), 3) float64 ranges at the given pixels: over the window of the largest blur visible
        within the pixel's own window, or (``own``) over its own window."""
        out = np.zeros((len(rows), 3), np.float64)
        levels = self._own(rows, cols) if own else self._window(rows, cols)
        for index in np.unique(levels):
            chosen = levels == index
            out[chosen] = self._at_level(int(index))[rows[chosen], cols[chosen]]
        return out


#: ``_jackknife`` expands D about the full mean to x^_SERIES_TERMS where every delete-one mean lies within
#: _SERIES_REACH of it (relative): there the jackknife is within 4e-8 (relative) of the exact formula's.
_SERIES_TERMS = 8
_SERIES_REACH = 0.125


@numba.njit(cache=True)
def _binomial_series(exponent):
    """binom(exponent, k) for k = 1.._SERIES_TERMS: the coefficients of (1 + x)^exponent - 1 in x^k."""
    coefficients = np.empty(_SERIES_TERMS)
    term = 1.0
    for k in range(_SERIES_TERMS):
        term *= (exponent - k) / (k + 1)
        coefficients[k] = term
    return coefficients


@numba.njit(cache=True, parallel=True)
def _jackknife(sums, offset, rays, pixels, exponent, jackknife, value, agreed, variance, bounded, any_agreed):
    """Per pixel of ``pixels`` (flat indices) and channel: the delete-one jackknife variance of D over the
    splits, the linear value (exact part + mean of the split means), whether every split agreed exactly,
    and the variance and bounded variance (both the jackknife) before any floor; per pixel of ``pixels``,
    whether some channel agreed (``any_agreed``, in pixels' order).

    With m the full mean and t_s the split sums of n_s rays each, the delete-one means are
    m_(s) = m (1 + x_s), x_s = (sum_t t_t - S t_s) / (S (S - 1) n_s m) (the exact part cancels), so
    D(m_(s)) = D(m) (1 + x_s)^e, e = 1/gamma. Where 0 < m_(s) < 1 for every s (D is v^e there, no clamp)
    and X = max_s |x_s| <= _SERIES_REACH (92 % of the channels that the renders of a default-recipe scene
    estimate, scene 3 at 512 px) the jackknife is (S - 1) / S D(m)^2 sum_s (f(x_s) - mean_t f(x_t))^2 with
    f(x) = (1 + x)^e - 1 to x^K, K = _SERIES_TERMS, by Horner: one power per channel instead of S (the
    powers were 2/3 of the direct formula's time). Error bound, for 0 < e <= 1 (gamma >= 1): the binomial
    coefficients fall in magnitude, |binom(e, K + 1)| <= e / (K + 1), so the truncated tail is at most
    |binom(e, K + 1)| X^(K + 1) / (1 - X) per split, while the root of the sum of squared deviations of
    f(x_s) is at least e X (1 - X / (1 - X)); hence the jackknife's relative error is at most 2 d + d^2,
    d = 2 X^K / ((K + 1) (1 - 2 X)): < 4e-8 at X = 1/8, X^8 smaller below. At small spreads the series is
    the more accurate of the two: the direct differences D(m_(s)) - mean_t D(m_(t)) lose digits to
    cancellation (relative error ~1e-16 / (e X)), the series takes them without.
    Elsewhere (a larger spread, a clamp, zero or negative values) the direct formula, with D extended to
    negative values as in ``to_display_signed``."""
    width = rays.shape[1]
    series = _binomial_series(exponent)
    for index in numba.prange(len(pixels)):
        row, col = divmod(pixels[index], width)
        shown = np.empty(SPLITS)  # per split: m_(s) - m, then f(x_s) on the series or D(m_(s)) off it
        n = rays[row, col]
        per_split = max(n // SPLITS, 1)
        any_agreed[index] = False
        for channel in range(3):
            total = 0.0
            for split in range(SPLITS):
                total += sums[row, col, split, channel]
            full = offset[row, col, channel] + total / (SPLITS * per_split)
            value[row, col, channel] = full
            jackknife[row, col, channel] = 0.0
            agreed[row, col, channel] = False
            if n >= SPLITS:
                first = sums[row, col, 0, channel]
                same = True
                farthest = 0.0  # max_s |m_(s) - m|
                for split in range(SPLITS):
                    own = sums[row, col, split, channel]
                    same = same and own == first
                    shown[split] = (total - SPLITS * own) / (SPLITS * (SPLITS - 1) * per_split)  # m_(s) - m
                    farthest = max(farthest, abs(shown[split]))
                agreed[row, col, channel] = same
                any_agreed[index] |= same
                if same:  # no spread; with SPLITS = 3 the mean of three equal values can round off them
                    variance[row, col, channel] = bounded[row, col, channel] = 0.0
                    continue
                on_series = exponent <= 1.0 and full > 0.0 and farthest <= _SERIES_REACH * full \
                    and full + farthest < 1.0
                if on_series:
                    inverse = 1.0 / full
                    for split in range(SPLITS):
                        x = shown[split] * inverse
                        f = series[_SERIES_TERMS - 1]
                        for k in range(_SERIES_TERMS - 2, -1, -1):
                            f = series[k] + x * f
                        shown[split] = x * f
                else:
                    for split in range(SPLITS):
                        v = offset[row, col, channel] + (total - sums[row, col, split, channel]) \
                            / ((SPLITS - 1) * per_split)
                        magnitude = min(abs(v) ** exponent, 1.0)
                        shown[split] = magnitude if v >= 0.0 else -magnitude
                mean = 0.0
                for split in range(SPLITS):
                    mean += shown[split]
                mean /= SPLITS
                spread = 0.0
                for split in range(SPLITS):
                    spread += (shown[split] - mean) ** 2
                if on_series:
                    spread *= math.exp(2.0 * exponent * math.log(full))  # D(m)^2 (exp and log: faster than a power)
                jackknife[row, col, channel] = (SPLITS - 1) / SPLITS * spread
            variance[row, col, channel] = jackknife[row, col, channel]
            bounded[row, col, channel] = jackknife[row, col, channel]


def _missed_odds(rays: np.ndarray) -> np.ndarray:
    """Gamma(n + 1/2) / (Gamma(1/2) Gamma(n + 1)): the odds that n agreeing rays missed a part of the
    footprint (Jeffreys' prior on its weight; see the module docstring), per entry of ``rays``."""
    counts, inverse = np.unique(rays, return_inverse=True)
    odds = np.array([math.exp(math.lgamma(c + 0.5) - math.lgamma(0.5) - math.lgamma(c + 1.0)) for c in counts])
    return odds[inverse].reshape(rays.shape)


class ErrorEstimator:
    """The estimate of one render, kept between rounds: ``update`` re-estimates the changed pixels.

    The work of an update is proportional to the pixels it is given (their jackknife and floor, the
    pooling of their 5x5 neighbourhoods, the row sums of the rows they lie in), and its result is the
    one a fresh estimator gives for the same sums, bit for bit. The arrays of the ``ErrorEstimate`` it
    returns are the estimator's own and change with the next update.
    """

    def __init__(self, offset: np.ndarray, gamma: float, composite_linear: np.ndarray, visible_blur: np.ndarray):
        height, width = visible_blur.shape
        self._offset = offset
        self._gamma = float(gamma)
        self._range = FootprintRange(composite_linear, visible_blur)
        # A control variate's pixels (an exact part and rays): the footprint is integrated exactly but
        # for the tilt's correction, so agreeing splits there take no floor beyond 1 px of blur (see
        # the module docstring).
        self._controlled = offset[..., 0] != 0.0  # any channel non-zero (a reduction over 4 is slow)
        for channel in range(1, offset.shape[2]):
            self._controlled |= offset[..., channel] != 0.0
        self._jackknife = np.zeros((height, width, 3), np.float64)
        self._variance = np.zeros((height, width, 3), np.float64)
        self._mean_variance = np.zeros((height, width), np.float64)
        self._value = np.zeros((height, width, 3), np.float64)
        self._agreed = np.zeros((height, width, 3), np.bool_)
        self._bounded = np.zeros((height, width, 3), np.float64)
        self._floor_in_bound = np.zeros((height, width), np.uint8)  # own bound holds a floor (1) or not (0)
        # Per-ray RGB-mean and largest-channel bounded variance (n v), their pooling, row sums.
        self._mean_per_ray = np.zeros((height, width), np.float32)
        self._max_per_ray = np.zeros((height, width), np.float32)
        self._floor_per_ray = np.zeros((height, width), np.float32)  # the own bound's floor (0: none)
        self._pooled = np.zeros((height, width), np.float32)
        self._bound = np.zeros((height, width), np.float32)
        self._across = np.zeros((height, width, 3), np.float64)  # horizontal box sums (``_row_box_sums``)
        self._row_sums = np.zeros((height, 4), np.float64)

    def update(self, sums: np.ndarray, rays: np.ndarray, changed: np.ndarray) -> ErrorEstimate:
        """The estimate after the pixels ``changed`` (H, W) got new rays (see the module docstring)."""
        pixels = np.flatnonzero(changed)
        any_agreed = np.empty(len(pixels), np.bool_)
        _jackknife(sums, self._offset, rays, pixels, 1.0 / self._gamma, self._jackknife,
                   self._value, self._agreed, self._variance, self._bounded, any_agreed)
        # All splits equal in a channel: every ray most likely returned the same value there.
        redo = pixels[any_agreed]
        rows, cols = np.divmod(redo, rays.shape[1])
        # Within 1 px of blur the window is inside the footprint: it does hold those values.
        known = self._range.known(rows, cols)
        # A control variate's pixels keep the floor only there (the near-focus texture).
        keep = known | ~self._controlled[rows, cols]
        rows, cols, known = rows[keep], cols[keep], known[keep][:, None]
        self._floor_in_bound.reshape(-1)[pixels] = 0
        if rows.size:
            agreed = self._agreed[rows, cols]
            n = rays[rows, cols].astype(np.float64)[:, None]
            odds = _missed_odds(n)
            centre = self._value[rows, cols]
            shown = to_display_signed(centre, self._gamma)

            def missed(spread):
                step = spread / (2.0 * (n + 1.0))
                return np.maximum(np.square(to_display_signed(centre + step, self._gamma) - shown),
                                  np.square(shown - to_display_signed(centre - step, self._gamma)))

            # Beyond the own window (what other layers' blur may bring) at the odds; within it, where the
            # window is known to lie in the footprint, for certain.
            floor = missed(self._range.at(rows, cols)) * (odds / (1.0 + odds))
            floor = np.where(known, np.maximum(floor, missed(self._range.at(rows, cols, own=True))), floor)
            variance = self._variance[rows, cols]
            self._variance[rows, cols] = np.where(agreed, np.maximum(variance, floor), variance)
            self._bounded[rows, cols] = np.where(agreed & known, self._variance[rows, cols],
                                                 self._jackknife[rows, cols])
            self._floor_in_bound[rows, cols] = (agreed & known).any(axis=1)
        totals = _refresh(pixels, rays, self._variance, self._jackknife, self._bounded, self._agreed,
                          self._mean_variance, self._mean_per_ray, self._max_per_ray, self._floor_per_ray,
                          self._across, self._pooled, self._bound, self._row_sums)
        size = self._variance.size
        # The spread of the jackknife entries; the floors are bounds, not noisy estimates.
        mse_error = math.sqrt(2.0 / (SPLITS - 1) * totals[1]) / size
        # The bound pools a 5x5 window (``_pool_row``): a floor anywhere in it may be what it reads.
        bound_floored = cv2.dilate(self._floor_in_bound, np.ones((_POOL, _POOL), np.uint8)).astype(np.bool_)
        return ErrorEstimate(variance=self._variance, mean_variance=self._mean_variance, pooled=self._pooled,
                             bound=self._bound, bound_floored=bound_floored,
                             mse=totals[0] / size, mse_error=mse_error, jackknife_mse=totals[2] / size,
                             floored=int(totals[3]))


@numba.njit(cache=True)
def _reflect(index, size):
    """cv2's default border (BORDER_REFLECT_101: the edge pixel is not repeated), for any index: a frame
    narrower than the 5 px window (1 or 2 px, e.g. a one-row render) reflects more than once."""
    if size == 1:
        return 0
    period = 2 * (size - 1)
    index = abs(index) % period
    return period - index if index >= size else index


@numba.njit(cache=True)
def _row_box_sums(row, first, last, rays, mean_per_ray, max_per_ray, across):
    """Per pixel of ``row`` in columns [first, last]: the sums over its 5 horizontal neighbours (borders
    reflected) of the sampled pixels' (>= SPLITS rays) count and per-ray variances, into
    ``across[row]`` (W, 3) float64."""
    width = rays.shape[1]
    half = _POOL // 2
    for col in range(first, last + 1):
        inside = half <= col < width - half  # the window needs no reflection
        count = 0.0
        mean = 0.0
        largest = 0.0
        for offset in range(-half, half + 1):
            c = col + offset if inside else _reflect(col + offset, width)
            if rays[row, c] >= SPLITS:
                count += 1.0
                mean += mean_per_ray[row, c]
                largest += max_per_ray[row, c]
        across[row, col, 0] = count
        across[row, col, 1] = mean
        across[row, col, 2] = largest


@numba.njit(cache=True)
def _pool_row(row, first, last, rays, mean_per_ray, max_per_ray, floor_per_ray, across, pooled_mean, pooled_max):
    """The pooled variances of the pixels of ``row`` in columns [first, last], float32: for allocation the
    mean per-ray variance (RGB mean) of the other sampled pixels (>= SPLITS rays) of the 5x5 window over the
    pixel's own n; for the bound the same of the largest channel's, but at least the pixel's own floor
    where its footprint is known (a prior, not a reading of its splits) and its own jackknife where that
    exceeds BOUND_OUTLIER x the neighbours' (an isolated feature).

    The pixel itself is left out (every copy of it that the reflected border puts in its window), so
    that its own splits do not decide its own rays: the rounds give rays where the pooled estimate reads
    high, and a pixel whose own reading pulled its rays keeps its estimate where it read low (with the
    former max(own, window mean) the jackknife read 0.81-0.83 of the measured variance after the rounds;
    see the module docstring). The neighbours still carry what a pixel's rays may have missed (a blurred
    highlight): the error is spatially coherent, the per-pixel jackknife has SPLITS - 1 degrees of freedom. Box sums in
    float64 (borders reflected without the edge pixel, cv2's BORDER_REFLECT_101), the mean in float32;
    the rows other than the pixel's own come from their horizontal sums (``_row_box_sums``), so that a
    round re-pools only the rows near the pixels it changed. A pixel with no other sampled pixel in its
    window keeps its own; pixels with fewer than SPLITS rays (exact ones) keep their own.
    """
    height, width = rays.shape
    half = _POOL // 2
    window = np.empty(_POOL, np.int64)  # the rows of the window, reflected at the borders
    for offset in range(-half, half + 1):
        window[offset + half] = _reflect(row + offset, height)
    for col in range(first, last + 1):
        n = np.float32(max(rays[row, col], 1))
        own_mean = mean_per_ray[row, col]
        own_max = max_per_ray[row, col]
        if rays[row, col] < SPLITS:
            pooled_mean[row, col] = own_mean / n
            pooled_max[row, col] = own_max / n
            continue
        count = 0.0
        mean = 0.0
        largest = 0.0
        for r in window:
            if r != row:
                count += across[r, col, 0]
                mean += across[r, col, 1]
                largest += across[r, col, 2]
                continue
            for offset in range(-half, half + 1):  # the own row: the others of its 5 columns
                c = _reflect(col + offset, width)
                if c != col and rays[row, c] >= SPLITS:
                    count += 1.0
                    mean += mean_per_ray[row, c]
                    largest += max_per_ray[row, c]
        if count == 0.0:
            pooled_mean[row, col] = own_mean / n
            pooled_max[row, col] = own_max / n
        else:
            pooled_mean[row, col] = np.float32(mean / count) / n
            others = np.float32(largest / count)
            outlier = own_max if own_max > BOUND_OUTLIER * others else np.float32(0.0)
            pooled_max[row, col] = max(floor_per_ray[row, col], others, outlier) / n


@numba.njit(cache=True)
def _refresh(pixels, rays, variance, jackknife, bounded, agreed, mean_variance, mean_per_ray, max_per_ray,
             floor_per_ray, across, pooled_mean, pooled_max, row_sums):
    """After ``pixels`` (flat indices) changed: their RGB-mean variance (float64) and per-ray RGB-mean
    and largest-channel bounded variance (float32), the horizontal box sums within 2 columns of them,
    the pooling within 2 rows and columns of them (``_pool_row``; per row, between the first and the
    last such column), the row sums (variance, squared unfloored variance, jackknife, floored pixels)
    of their rows, each added over the row in order, and the totals over the rows in order; per pixel
    and per row, so the result does not depend on which pixels a round changed. On one thread: a full
    frame takes ~8 ms, and parallel regions this short cost more CPU (threads waiting at their
    barriers, 2-3x on a busy machine) than they save in wall time."""
    height, width = rays.shape
    half = _POOL // 2
    # Per row, the first and last changed column (none: first > last). A pixel's box sum and pooling
    # read the pixels within ``half`` of it, reflected at the borders, which stay within ``half``: so
    # what a change can move lies within ``half`` of it in both directions.
    first = np.full(height, width, np.int64)
    last = np.full(height, -1, np.int64)
    for index in range(len(pixels)):
        row, col = divmod(pixels[index], width)
        n = max(rays[row, col], 1)
        total = 0.0
        largest = 0.0
        floor = 0.0
        for channel in range(3):
            total += variance[row, col, channel]
            largest = max(largest, bounded[row, col, channel])
            if agreed[row, col, channel]:  # bounded there is the floor (known footprint) or 0
                floor = max(floor, bounded[row, col, channel])
        mean_variance[row, col] = total / 3.0
        mean_per_ray[row, col] = total / 3.0 * n
        max_per_ray[row, col] = largest * n
        floor_per_ray[row, col] = floor * n
        first[row] = min(first[row], col)
        last[row] = max(last[row], col)
    rows = np.flatnonzero(last >= 0)
    pool_first = np.full(height, width, np.int64)
    pool_last = np.full(height, -1, np.int64)
    for row in rows:
        first[row] = max(first[row] - half, 0)
        last[row] = min(last[row] + half, width - 1)
        for near in range(max(row - half, 0), min(row + half, height - 1) + 1):
            pool_first[near] = min(pool_first[near], first[row])
            pool_last[near] = max(pool_last[near], last[row])
    for row in rows:
        _row_box_sums(row, first[row], last[row], rays, mean_per_ray, max_per_ray, across)
        variance_sum, unfloored_squares, jackknife_sum, floored_pixels = 0.0, 0.0, 0.0, 0.0
        for col in range(width):
            total = 0.0
            floored = False
            for channel in range(3):
                v = variance[row, col, channel]
                total += v
                jackknife_sum += jackknife[row, col, channel]
                if agreed[row, col, channel]:
                    floored = True
                else:
                    unfloored_squares += v * v
            variance_sum += total
            floored_pixels += floored
        row_sums[row, 0], row_sums[row, 1] = variance_sum, unfloored_squares
        row_sums[row, 2], row_sums[row, 3] = jackknife_sum, floored_pixels
    for row in np.flatnonzero(pool_last >= 0):
        _pool_row(row, pool_first[row], pool_last[row], rays, mean_per_ray, max_per_ray, floor_per_ray, across,
                  pooled_mean, pooled_max)
    totals = np.zeros(4)
    for row in range(height):
        for k in range(4):
            totals[k] += row_sums[row, k]
    return totals
