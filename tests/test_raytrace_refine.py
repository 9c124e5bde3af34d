"""refine's per-pixel pieces of the prediction against a plain restatement with C's pow, bit for bit: a
shortcut (a shared power, the pilot exponent's square as a product: C's pow(x, 2) differs from x * x in
~0.1 % of values) must not change a value."""
import math

import numpy as np
import pytest

from renderers.raytrace.kernel import SPLITS
from renderers.raytrace.refine import PILOT_EXPONENT, _pieces, _scale_for_goal

power = np.frompyfunc(math.pow, 2, 1)


def _restated(sigma, variance, rays, low, high, exponent):
    """c_lo, c_hi, v (n / lo)^a, v (n / hi)^a, v (n / sigma)^a as the refine docstring states them."""
    low = np.minimum(low, high)
    positive = sigma > 0.0
    with np.errstate(divide="ignore"):
        c_lo = np.where(positive, low / sigma, math.inf)
        c_hi = np.where(positive, high / sigma, math.inf)
        between = np.where(positive, variance * power(rays / np.where(positive, sigma, 1.0), exponent).astype(float),
                           0.0)
    at_lo = variance * np.where(rays / low == 1.0, 1.0, power(rays / low, exponent).astype(float))
    at_hi = variance * power(rays / high, exponent).astype(float)
    empty = variance <= 0.0
    at_lo[empty], at_hi[empty], between[empty] = 0.0, 0.0, 0.0
    return c_lo, c_hi, at_lo, at_hi, between


@pytest.mark.parametrize("exponent", [PILOT_EXPONENT, 1.0, 1.2808074951171875, 3.0])
def test_pieces_are_the_stated_powers_bit_for_bit(exponent):
    rng = np.random.default_rng(5)
    size = 200000
    rays = SPLITS * rng.integers(1, 512, size).astype(np.float64)
    sigma = 10.0 ** rng.uniform(-4.0, 1.0, size)
    sigma[::97] = 0.0
    variance = sigma ** 2 / rays * rng.uniform(0.5, 2.0, size)
    variance[::89] = 0.0
    low = rays * np.where(rng.random(size) < 0.2, rng.uniform(1.0, 30.0, size), 1.0)
    high = np.minimum(16.0 * rays, 4096.0)
    got = _pieces(sigma, variance, rays, low, high, exponent)
    for name, a, b in zip(("c_lo", "c_hi", "at_lo", "at_hi", "between"), got,
                          _restated(sigma, variance, rays, low, high, exponent)):
        np.testing.assert_array_equal(a, b, err_msg=name)
    goal = 0.3 * float(got[2].sum())
    assert _scale_for_goal(sigma, variance, rays, low, high, goal, exponent) > 0.0
