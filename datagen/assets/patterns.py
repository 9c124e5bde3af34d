"""Anti-aliased pattern primitives shared by the background and foreground generators.

Three ways to get partial pixel coverage at edges (the box pixel filter of
``docs/conventions.md``):

* ``square_wave_coverage``: stripes, checkers and bars, box-filtered exactly
  along the pattern's normal;
* ``edge_coverage``: from a signed distance in pixels, a linear ramp of
  width ``2 * softness`` (softness >= 0.5 px approximates the box filter of a
  hard edge; larger values are deliberately soft edges);
* ``supersampled``: draw with OpenCV on a canvas ``SUPERSAMPLING`` times
  finer and average back down (``INTER_AREA`` is the exact box filter for
  integer factors), for polygons and polylines; thin lines then get
  fractional coverage equal to their width in pixels. OpenCV's rasteriser
  also fills the canvas pixels its edges pass through, so filled shapes come
  out dilated by about half a canvas pixel (1/8 px) along their outline.
  The alpha array is the asset's ground truth either way.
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


def square_wave_coverage(u: np.ndarray, period: float, duty: float, filter_width: float = 1.0) -> np.ndarray:
    """Box-filtered square wave along ``u`` (px): 1 on the first ``duty * period`` of each period.

    Exact: the mean of the wave over ``[u - w/2, u + w/2]``, ``w = max(filter_width, 1)``,
    from the wave's antiderivative. With w = 1 it is the pixel's coverage when
    ``u`` runs along a pixel axis (a fine approximation for rotated patterns),
    so bars narrower than a pixel get partial coverage equal to their width.
    """
    width = max(float(filter_width), 1.0)
    on_length = duty * period

    def antiderivative(s):
        return np.floor(s / period) * on_length + np.minimum(np.mod(s, period), on_length)

    coverage = (antiderivative(u + width / 2) - antiderivative(u - width / 2)) / width
    return np.clip(coverage, 0.0, 1.0).astype(np.float32)  # the difference rounds past [0, 1]


def supersampled(height: int, width: int, draw) -> np.ndarray:
    """Coverage in [0, 1] of what ``draw(canvas, to_canvas, factor)`` paints with value 1 on a finer canvas.

    ``draw`` receives a float32 canvas ``factor`` times larger, a function
    mapping image points ``(n, 2)`` (x, y in px) to OpenCV's fixed-point
    canvas coordinates, and the factor (to scale line thicknesses). It must
    pass ``shift=CANVAS_SHIFT`` to the OpenCV drawing call.
    """
    factor = SUPERSAMPLING
    canvas = np.zeros((height * factor, width * factor), np.float32)
    draw(canvas, lambda points: _to_canvas(points, factor), factor)
    return np.clip(cv2.resize(canvas, (width, height), interpolation=cv2.INTER_AREA), 0.0, 1.0)


#: Fractional bits of the canvas coordinates handed to OpenCV.
CANVAS_SHIFT = 4


def canvas_polygons(polygons: np.ndarray, to_canvas) -> np.ndarray:
    """``to_canvas`` of every point of ``polygons`` (..., points, 2) in one call, in the same shape.

    The mapping is elementwise, so this is exactly ``[to_canvas(p) for p in
    polygons]`` stacked, without a NumPy round trip per polygon (foliage
    draws hundreds of leaves on each of its two canvases).
    """
    polygons = np.asarray(polygons)
    return to_canvas(polygons.reshape(-1, 2)).reshape(polygons.shape)


def _to_canvas(points, factor) -> np.ndarray:
    # OpenCV puts pixel k's centre at k (ours: k + 0.5) and fills pixels whose
    # centre is inside the shape, so shift by half a canvas pixel.
    points = np.asarray(points, np.float64) * factor - 0.5
    return np.round(points * (1 << CANVAS_SHIFT)).astype(np.int32)
