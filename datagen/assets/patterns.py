"""Anti-aliased pattern primitives shared by the background and foreground generators.

Two ways to get partial pixel coverage at edges (the box pixel filter of
``docs/conventions.md``):

* ``edge_coverage``: from a signed distance in pixels, a linear ramp of
  width ``2 * softness`` (softness >= 0.5 px approximates the box filter of a
  hard edge; larger values are deliberately soft edges);
* ``supersampled``: draw with OpenCV on a canvas ``factor`` times finer and
  average back down (``INTER_AREA`` is the exact box filter for integer
  factors), for polygons and polylines; thin lines then get fractional
  coverage equal to their width in pixels.
"""
from __future__ import annotations

import cv2
import numpy as np

#: Supersampling factor of ``supersampled``: coverage comes in steps of 1/16.
SUPERSAMPLING = 4


def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates (x, y), float32, each ``(height, width)``."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    return xs + 0.5, ys + 0.5


def edge_coverage(signed_distance: np.ndarray, softness: float) -> np.ndarray:
    """Coverage in [0, 1] from a signed distance (px, positive inside)."""
    softness = max(float(softness), 0.5)
    return np.clip(0.5 + signed_distance / (2.0 * softness), 0.0, 1.0).astype(np.float32)


def square_wave_distance(u: np.ndarray, period: float, duty: float) -> np.ndarray:
    """Signed distance (px) to the nearest edge of a square wave along ``u``.

    Positive on the first ``duty * period`` of every period, negative on the rest.
    """
    phase = np.mod(u, period)
    on_length = duty * period
    inside = phase < on_length
    to_on_edges = np.minimum(phase, on_length - phase)
    to_off_edges = np.minimum(phase - on_length, period - phase)
    return np.where(inside, to_on_edges, -to_off_edges).astype(np.float32)


def supersampled(height: int, width: int, draw) -> np.ndarray:
    """Coverage in [0, 1] of what ``draw(canvas, factor)`` paints with value 1 on a finer canvas.

    ``draw`` receives a float32 canvas ``factor`` times larger and the factor,
    and paints in canvas pixels (multiply image coordinates by the factor).
    """
    factor = SUPERSAMPLING
    canvas = np.zeros((height * factor, width * factor), np.float32)
    draw(canvas, factor)
    return cv2.resize(canvas, (width, height), interpolation=cv2.INTER_AREA)
