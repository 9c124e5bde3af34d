"""Scalar draws shared by the sampler, the asset families and the recipe's variants.

Each maps one uniform number ``u`` in [0, 1) to a value, so a caller that
must consume exactly one uniform per field (``datagen.pipeline.variants``)
and one that draws from a generator use the same arithmetic.
"""
from __future__ import annotations

import math


def uniform(u: float, low: float, high: float) -> float:
    """Uniform on [low, high]."""
    return float(low + u * (high - low))


def power_law(u: float, low: float, high: float, power: float) -> float:
    """Density proportional to ``x^-power`` on [low, high] (inverse CDF; power 1 is log-uniform).

    ``low > 0`` unless ``low == high`` (a fixed value, returned as is).
    """
    if low == high:
        return float(low)
    if abs(power - 1.0) < 1e-9:
        return float(math.exp(math.log(low) + u * (math.log(high) - math.log(low))))
    k = 1.0 - power
    return float((low ** k + u * (high ** k - low ** k)) ** (1.0 / k))


def log_uniform(u: float, low: float, high: float) -> float:
    """Log-uniform on [low, high], low > 0: for scales and counts spanning decades."""
    return power_law(u, low, high, 1.0)
