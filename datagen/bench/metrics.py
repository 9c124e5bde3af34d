"""Image-error and cost metrics shared by the benches.

Every error is measured on the *display* image ``clip(linear ** (1/gamma), 0, 1)``
(``renderers.color.to_display``, then clipped to [0, 1]), the image a
person or a network sees, with peak value 1. Inputs are linear HDR renders,
premultiplied over black, (H, W, 3).
"""
from __future__ import annotations

import math

import numpy as np

from renderers.color import to_display


def display_clipped(linear: np.ndarray, gamma: float) -> np.ndarray:
    """float64 display image in [0, 1] of a linear render."""
    return np.clip(to_display(linear, gamma), 0.0, 1.0).astype(np.float64)


def psnr_display(image, reference, gamma=2.2) -> float:
    """PSNR (dB, peak 1) of ``image`` against ``reference`` on the clipped display image."""
    mse = float(np.mean((display_clipped(image, gamma) - display_clipped(reference, gamma)) ** 2))
    return float("inf") if mse == 0.0 else 10.0 * np.log10(1.0 / mse)


def time_to_reach(points, target):
    """Interpolated seconds to reach ``target`` dB from (seconds, psnr) points, or None.

    log(time) is interpolated linearly in PSNR between the two points that
    bracket the target; if the cheapest point already reaches it, its time.
    """
    points = sorted(points)
    if points and points[0][1] >= target:
        return points[0][0]
    for (t0, p0), (t1, p1) in zip(points, points[1:]):
        if p0 < target <= p1:
            w = (target - p0) / (p1 - p0)
            return math.exp((1 - w) * math.log(t0) + w * math.log(t1))
    return None
