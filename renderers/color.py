"""Transfer between linear light and display space (BokehMe's gamma convention).

``linear = display ** gamma`` and ``display = linear ** (1 / gamma)``, with
gamma >= 1. Negative inputs are clamped to 0 first, so the power is always
defined. gamma == 1 returns the input unchanged (no work, no copy).
"""
import numpy as np


def to_display(linear: np.ndarray, gamma: float) -> np.ndarray:
    """Linear HDR (>= 0, may exceed 1) to display values; not clipped to [0, 1]."""
    if gamma == 1.0:
        return linear
    return np.power(np.maximum(linear, 0.0), 1.0 / gamma, dtype=np.float32)


def to_linear(display: np.ndarray, gamma: float) -> np.ndarray:
    """Display values (>= 0) to linear light."""
    if gamma == 1.0:
        return display
    return np.power(np.maximum(display, 0.0), gamma, dtype=np.float32)
