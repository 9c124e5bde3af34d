"""Closed forms of Sec. 1: the colour error of scattering rendering at a depth edge (Eqs. 1-29).

Two fronto-parallel planes meet at a straight edge: the foreground a (colour
c_a, blur radius r_a) covers a half-plane, the background b (c_b, r_b) is
everywhere behind it. The pixel of interest lies at distance l_a from the
edge, on the foreground (cases (a), (d) of Fig. 2) or on the background
(cases (e), (h)); (a), (e) have r_a < r_b, (d), (h) have r_a > r_b. With

    alpha = l_a / max(r_a, r_b),   beta = min(r_a, r_b) / max(r_a, r_b)     (Eq. 26)

the ratios l_a / r_a and l_a / r_b follow from Eqs. 28, 29, and the circular
segment measures are

    m = theta_a - sin theta_a cos theta_a,  theta_a = arccos(l_a / r_a)      (Eqs. 2, 9)
    n = theta_b - sin theta_b cos theta_b,  theta_b = arccos(l_a / r_b)      (Eqs. 6, 10)

(a segment of a unit disc cut at distance l has area theta - sin cos; if the
disc does not reach the edge, l >= r, it is 0). With c_a = 1, c_b = 0 the
renderings are, on the foreground side, ``B* = (pi - m) / pi`` (Eq. 12) and
``B = (pi - m) / (pi - m + n)`` (Eq. 13, whose printed ``S_a^2`` is ``S_a^*``),
and on the background side ``B* = m / pi`` and ``B = m / (m + pi - n)``. Their
difference H is Eq. 14 (a), 17 (d), 20 (e), 23 (h); its maxima are 1/3, 1/2,
3/2 - sqrt 2 and 1/6 (Eqs. 15, 18, 21, 24).

B* is the fraction of the aperture whose rays reach each plane, i.e. what a
thin-lens ray tracer returns for the pixel's centre; B is Alg. 2 with the
hard kernel and weights 1 / r^2 (energy conservation), evaluated as areas.

Domain edges: ``beta = 0`` (one plane in focus) makes the ratio to that
plane's radius infinite, taken as "the disc does not reach the edge" (the
limit used by Eqs. 16, 22); theta is computed as ``2 asin(sqrt((1 - x) / 2))``,
exact near x = 1 where arccos loses digits, and ``theta - sin theta cos theta``
by its series for small theta, where the difference cancels.
"""
from __future__ import annotations

import math

import numpy as np

#: The four simplified cases of Fig. 2 and whether the pixel lies on the foreground.
CASES = ("a", "d", "e", "h")
ON_FOREGROUND = {"a": True, "d": True, "e": False, "h": False}
#: Whether the foreground is the less blurred plane (r_a < r_b).
FOREGROUND_SHARPER = {"a": True, "d": False, "e": True, "h": False}
#: Eqs. 15, 18, 21, 24: max H for |c_a - c_b| = 1.
PAPER_MAXIMA = {"a": 1.0 / 3.0, "d": 0.5, "e": 1.5 - math.sqrt(2.0), "h": 1.0 / 6.0}
#: Below this theta, theta - sin theta cos theta uses its series (relative error < 1e-16).
_SERIES_THETA = 1e-2


def segment_measure(ratio):
    """theta - sin theta cos theta with theta = arccos(ratio); ratio >= 1 (or inf) gives 0."""
    ratio = np.clip(np.asarray(ratio, dtype=np.float64), 0.0, 1.0)
    theta = 2.0 * np.arcsin(np.sqrt((1.0 - ratio) / 2.0))
    double = 2.0 * theta
    series = double ** 3 / 12.0 - double ** 5 / 240.0 + double ** 7 / 10080.0
    return np.where(theta < _SERIES_THETA, series, theta - 0.5 * np.sin(double))


def _check_case(case):
    if case not in CASES:
        raise ValueError(f"case {case!r} is not one of Fig. 2's simplified cases {CASES}")


def case_measures(case, alpha, beta):
    """(m, n) of Eqs. 9, 10 for a case at (alpha, beta) via Eqs. 28, 29."""
    _check_case(case)
    alpha = np.asarray(alpha, dtype=np.float64)
    beta = np.asarray(beta, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        over_beta = np.where(beta > 0.0, alpha / np.where(beta > 0.0, beta, 1.0), np.inf)
    if FOREGROUND_SHARPER[case]:   # Eq. 28: l_a / r_a = alpha / beta, l_a / r_b = alpha
        return segment_measure(over_beta), segment_measure(alpha)
    return segment_measure(alpha), segment_measure(over_beta)   # Eq. 29


def real_rendering(case, alpha, beta):
    """B* for c_a = 1, c_b = 0: Eq. 12 on the foreground side, m / pi on the background side."""
    m, _ = case_measures(case, alpha, beta)
    return (math.pi - m) / math.pi if ON_FOREGROUND[case] else m / math.pi


def scattering_rendering(case, alpha, beta, in_focus_energy=math.pi):
    """B for c_a = 1, c_b = 0: Eq. 13 on the foreground side, m / (m + pi - n) on the background side.

    in_focus_energy: the weight of a whole disc of a plane in exact focus
    (beta = 0). The area model gives pi (area pi r^2 times 1 / r^2); Alg. 2
    gives the soft step at l = 0 over the regulariser, 0.5 / 0.2 = 2.5.
    """
    m, n = case_measures(case, alpha, beta)
    sharp_scale = np.where(np.asarray(beta) == 0.0, in_focus_energy / math.pi, 1.0)
    foreground_scale = sharp_scale if FOREGROUND_SHARPER[case] else 1.0
    background_scale = 1.0 if FOREGROUND_SHARPER[case] else sharp_scale
    if ON_FOREGROUND[case]:
        foreground, background = (math.pi - m) * foreground_scale, n * background_scale
    else:
        foreground, background = m * foreground_scale, (math.pi - n) * background_scale
    return foreground / (foreground + background)


def color_difference(case, alpha, beta):
    """H = |B* - B| for |c_a - c_b| = 1, as printed in Eqs. 14, 17, 20, 23."""
    m, n = case_measures(case, alpha, beta)
    if case == "a":
        return (math.pi - m) * (n - m) / (math.pi * (math.pi - m + n))
    if case == "d":
        return (math.pi - m) * (m - n) / (math.pi * (math.pi - m + n))
    if case == "e":
        return m * (n - m) / (math.pi * (math.pi - n + m))
    return m * (m - n) / (math.pi * (math.pi - n + m))


def maximum_by_exhaustion(case, samples=801):
    """Max of H over an (alpha, beta) grid on [0, 1]^2 (Sec. 1.2): (H_max, alpha, beta).

    The grid is 0 plus geometric steps from 1e-6 to 1: the maxima sit at the
    corner alpha, beta -> 0 (Eqs. 16, 19, 22, 25), and for case (e) along a
    direction alpha / beta = const inside it, which a uniform grid misses.
    """
    grid = np.concatenate([[0.0], np.geomspace(1e-6, 1.0, samples - 1)])
    alpha, beta = np.meshgrid(grid, grid, indexing="ij")
    difference = color_difference(case, alpha, beta)
    index = np.unravel_index(int(np.argmax(difference)), difference.shape)
    return float(difference[index]), float(alpha[index]), float(beta[index])
