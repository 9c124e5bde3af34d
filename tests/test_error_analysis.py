"""Sec. 1: the closed forms (renderers.edge_analysis) and their reproduction by experiment."""
import math

import numpy as np
import pytest

from datagen.verify.error_analysis import ALG2_IN_FOCUS_ENERGY, measure_ordering
from renderers.edge_analysis import (CASES, PAPER_MAXIMA, color_difference, maximum_by_exhaustion,
                                     real_rendering, scattering_rendering, segment_measure)


@pytest.mark.parametrize("case", CASES)
def test_maxima_are_the_papers(case):
    # Eqs. 15, 18, 21, 24: 1/3, 1/2, 3/2 - sqrt 2, 1/6.
    assert maximum_by_exhaustion(case)[0] == pytest.approx(PAPER_MAXIMA[case], abs=1e-5)


@pytest.mark.parametrize("case", CASES)
def test_printed_differences_equal_the_renderings(case):
    rng = np.random.default_rng(0)
    alpha, beta = rng.random((2, 500))
    difference = np.abs(real_rendering(case, alpha, beta) - scattering_rendering(case, alpha, beta))
    np.testing.assert_allclose(color_difference(case, alpha, beta), difference, atol=1e-14)
    assert np.all(color_difference(case, alpha, beta) >= 0.0)


def test_segment_measure_is_safe_at_its_domain_edges():
    # theta - sin theta cos theta is the area of a unit disc's segment cut at distance x.
    ratio = np.array([0.0, 0.3, 0.9])
    theta = np.arccos(ratio)
    np.testing.assert_allclose(segment_measure(ratio), theta - np.sin(theta) * np.cos(theta), rtol=1e-12)
    assert segment_measure(0.0) == pytest.approx(math.pi / 2)
    assert segment_measure(1.0) == 0.0 and segment_measure(np.inf) == 0.0 and segment_measure(7.0) == 0.0
    # Near x = 1 the segment is ~ (4 sqrt 2 / 3) (1 - x)^(3/2): no cancellation to 0 or below.
    for gap in (1e-4, 1e-8, 1e-12):
        assert segment_measure(1.0 - gap) == pytest.approx(4 * math.sqrt(2) / 3 * gap ** 1.5, rel=1e-3)
    # The small-theta series joins the direct formula continuously.
    around = np.cos(np.array([0.0099999, 0.0100001]))
    values = segment_measure(around)
    assert values[1] / values[0] == pytest.approx((0.0100001 / 0.0099999) ** 3, rel=1e-6)


def test_zero_beta_limits_are_finite():
    for case in CASES:
        values = color_difference(case, np.array([0.0, 0.5, 1.0]), 0.0)
        assert np.all(np.isfinite(values))


@pytest.mark.parametrize("foreground_sharper, cases", [(True, ("a", "e")), (False, ("d", "h"))])
def test_measured_edge_error_matches_closed_form(foreground_sharper, cases):
    # Both radii >= 20 px (30 and 21): the tracer matches Eq. 12 over the
    # pixel footprint, Alg. 2 matches Eq. 13, and so H matches Eqs. 14-23.
    measured = measure_ordering(foreground_sharper, radius=30, beta=0.7, quality=2.0)
    assert set(measured) == set(cases)
    for measurement in measured.values():
        assert np.abs(measurement.real_traced - measurement.real_closed_footprint).max() < 2e-3
        assert np.abs(measurement.scatter - measurement.scatter_closed).max() < 2e-3
        assert np.abs(measurement.measured_difference - measurement.closed_difference).max() < 2e-3
        assert measurement.closed_difference.max() > 0.01


def test_in_focus_plane_carries_alg2s_energy():
    # beta = 0: the background is in focus. Alg. 2 weighs each of its pixels
    # 0.5 / 0.2 = 2.5 where Eq. 13 has pi: case (h) differs from Eq. 13 by
    # several percent and matches it once that energy is used.
    measured = measure_ordering(False, radius=30, beta=0.0, quality=2.0)["h"]
    assert ALG2_IN_FOCUS_ENERGY == 2.5
    assert np.abs(measured.scatter - measured.scatter_closed).max() > 0.03
    assert np.abs(measured.scatter - measured.scatter_closed_alg2_energy).max() < 2e-3
