"""Exact pixels of one layer of constant disparity: the pixel square convolved with the scaled aperture.

A ray of pixel (i, j) meets a fronto-parallel layer of defocus S (pixels)
at ``p = x + S u`` (x uniform on the pixel square ``[j, j+1) x [i, i+1)``,
u uniform on the unit aperture A). With box texels ``t`` the pixel value is
therefore a fixed weighted sum of the few texels under the blurred
footprint (BokehMe Sec. 3's thin lens; the box pixel filter of
``renderers.raytrace``)::

    B(i, j) = sum_d  w_S(d)  t(j + dx, i + dy),
    w_S(d)  = E_u[ L(dx - S ux) L(dy - S uy) ],    L(v) = max(0, 1 - |v|),

where L, the box convolved with itself, is the overlap of the pixel square
shifted by S u with texel d. The weights sum to 1 and depend on S and the
aperture only, never on the pixel. They are integrated by the midpoint rule
on an M x M grid of the unit square pushed through the area-preserving
concentric map (circle) or in (radius, edge parameter) per triangle of the
n-gon with the density 2 s (each point adds its four bilinear weights); L is
continuous, so the rule converges fast (``tests`` compare M with 4 M).

Two uses (``planner`` decides which pixels):

* A pixel whose rays can only ever see one fronto-parallel layer
  (``planner.sole_visible_layer``: the layers in front are clear and it is
  opaque over the texels any ray can meet, or nothing lies behind it) is
  computed exactly: no ray, no noise.
* A pixel whose rays can only see one tilted layer, near focus, uses the
  fronto-parallel layer of its centre's defocus rounded to ``CONTROL_STEP``
  as a control variate: the kernel samples only the difference of the two
  (``kernel._sample_single``) and this module adds the exact value back.
  The difference is non-zero only where the tilt moves a ray across a texel
  edge, so the near-focus texture that needs thousands of plain rays for
  45 dB needs a few dozen.
"""
from __future__ import annotations

import functools
import math

import numba
import numpy as np

from renderers.aperture import sample_aperture

#: Largest |S| (px) computed exactly on a fronto-parallel layer; beyond, the
#: weight table (2 |S| + 5)^2 grows and such pixels are rare, so they are traced.
EXACT_MAX_BLUR = 64.0
#: Largest |S| (px) at the pixel centre where a tilted layer gets the control variate.
CONTROL_MAX_BLUR = 4.0
#: Defocus step (px) of the control variate's fronto-parallel layers.
CONTROL_STEP = 1.0 / 32.0
#: Weight tables of |S| <= CONTROL_MAX_BLUR kept across renders: every S0 of the control variate's grid
#: (2 CONTROL_MAX_BLUR / CONTROL_STEP + 1 = 257 values) for four apertures, under 1.1 MB.
CACHED_TABLES = 4 * (2 * round(CONTROL_MAX_BLUR / CONTROL_STEP) + 1)


def quadrature_size(defocus: float, blades: int) -> int:
    """Midpoint grid side M: >= 256 (circle, always even) or >= 256 / sqrt(n) per triangle (n-gon),
    about 32 points per pixel of |S| along a radius."""
    size = max(256, 32 * math.ceil(abs(defocus)))
    return size if blades == 0 else max(16, math.ceil(size / math.sqrt(blades)))


@numba.njit(cache=True, inline="always")
def _add_bilinear(qx, qy, weight, radius, out):
    """Add the four bilinear weights L(dx - qx) L(dy - qy) of offset q, times ``weight``."""
    fx, fy = math.floor(qx), math.floor(qy)
    wx, wy = qx - fx, qy - fy
    col, row = int(fx) + radius, int(fy) + radius
    out[row, col] += weight * (1.0 - wx) * (1.0 - wy)
    out[row, col + 1] += weight * wx * (1.0 - wy)
    out[row + 1, col] += weight * (1.0 - wx) * wy
    out[row + 1, col + 1] += weight * wx * wy


@numba.njit(cache=True)
def _accumulate_weights(defocus, blades, corners, size, radius, out):
    step = 1.0 / size
    if blades == 0:
        # Concentric map: piecewise smooth, equal-area cells. It commutes with ux -> -ux and
        # uy -> -uy, and an even grid is symmetric under both, so one quadrant of points and the
        # mirrored tables give the same sum in a quarter of the time.
        half = size // 2
        for i in range(half, size):
            for k in range(half, size):
                ux, uy = sample_aperture((i + 0.5) * step, (k + 0.5) * step, blades, corners)
                _add_bilinear(defocus * ux, defocus * uy, step * step, radius, out)
        out[:, :] = out + out[::-1, :] + out[:, ::-1] + out[::-1, ::-1]
        return
    # Polygon: per triangle (centre, vertex k, vertex k + 1) the point s ((1 - t) c_k + t c_k+1)
    # has density 2 s ds dt; the midpoint rule in (s, t) with that weight avoids the square
    # root that ``sample_aperture``'s map puts at the centre.
    for sector in range(blades):
        for i in range(size):
            radial = (i + 0.5) * step
            weight = 2.0 * radial * step * step / blades
            for k in range(size):
                t = (k + 0.5) * step
                ux = radial * ((1.0 - t) * corners[sector, 0] + t * corners[sector + 1, 0])
                uy = radial * ((1.0 - t) * corners[sector, 1] + t * corners[sector + 1, 1])
                _add_bilinear(defocus * ux, defocus * uy, weight, radius, out)


def footprint_weights(defocus: float, blades: int, corners: np.ndarray, size: int | None = None) -> np.ndarray:
    """w_S(d) as a (2R + 1, 2R + 1) float64 array, R = ceil(|S|) + 1, index [dy + R, dx + R]."""
    radius = math.ceil(abs(defocus)) + 1
    out = np.zeros((2 * radius + 1, 2 * radius + 1), np.float64)
    size = int(size or quadrature_size(defocus, blades))
    if blades == 0:
        size += size % 2  # the circle's rule folds an even grid by symmetry
    _accumulate_weights(float(defocus), int(blades), corners, size, radius, out)
    return out


@functools.lru_cache(maxsize=CACHED_TABLES)
def _small_table(defocus: float, blades: int, corners: tuple) -> np.ndarray:
    """``footprint_weights`` of |S| <= CONTROL_MAX_BLUR, kept across renders (read-only)."""
    table = footprint_weights(defocus, blades, np.array(corners, np.float64).reshape(-1, 2))
    table.flags.writeable = False
    return table


@numba.njit(cache=True)
def _nonzero_spans(tables):
    """(tables, side, 2) int64: per table and row, the first and last column of non-zero weight
    (last < first where the row is all zero)."""
    count, side = tables.shape[0], tables.shape[1]
    spans = np.empty((count, side, 2), np.int64)
    for table in range(count):
        for row in range(side):
            first, last = side, -1
            for col in range(side):
                if tables[table, row, col] != 0.0:
                    first, last = min(first, col), col
            spans[table, row, 0], spans[table, row, 1] = first, last
    return spans


@numba.njit(cache=True, parallel=True)
def _weighted_sums(rows, cols, layer_of, table_index, tables, spans, radii, texels, start, grid, out):
    """out[rows[n], cols[n]] += sum_d tables[table_index[n]][d] * texel of layer ``layer_of[n]`` at
    (col + dx, row + dy) (RGBA), in the order dy, then dx ascending, over the non-zero weights
    (``spans``; a zero weight adds exactly 0)."""
    for n in numba.prange(len(rows)):
        row, col, table, layer = rows[n], cols[n], table_index[n], layer_of[n]
        x0, y0, width, height = grid[layer, 0], grid[layer, 1], grid[layer, 2], grid[layer, 3]
        radius = radii[table]
        red = green = blue = alpha = 0.0
        for dy in range(-radius, radius + 1):
            ty = row + dy - y0
            if ty < 0 or ty >= height:
                continue
            weights = tables[table, dy + radius]
            base = start[layer] + ty * width + col - x0
            for dx in range(max(spans[table, dy + radius, 0] - radius, x0 - col),
                            min(spans[table, dy + radius, 1] - radius, x0 + width - 1 - col) + 1):
                weight = weights[dx + radius]
                texel = base + dx
                red += weight * texels[texel, 0]
                green += weight * texels[texel, 1]
                blue += weight * texels[texel, 2]
                alpha += weight * texels[texel, 3]
        out[row, col, 0] += red
        out[row, col, 1] += green
        out[row, col, 2] += blue
        out[row, col, 3] += alpha


def add_exact_values(rows, cols, defocus, layer_of, layers, blades, corners, out) -> int:
    """Add sum_d w_{S0}(d) t(d) of layer ``layer_of[n]`` at pixels (rows[n], cols[n]) to ``out`` (H, W, 4).

    ``defocus`` holds each pixel's S0; pixels sharing a value share one weight
    table, whatever their layer; tables of |S0| <= CONTROL_MAX_BLUR come from
    a cache kept across renders (the control variates' S0 lie on the
    CONTROL_STEP grid, so a process rendering many variants of one aperture
    integrates each once). One parallel pass for every pixel (a pass per
    layer would pay the thread pool's start-up per layer). Returns the number
    of distinct tables the render used.
    """
    if len(rows) == 0:
        return 0
    values, table_index = np.unique(defocus, return_inverse=True)
    radii = np.array([math.ceil(abs(v)) + 1 for v in values], np.int64)
    side = 2 * int(radii.max()) + 1
    tables = np.zeros((len(values), side, side), np.float64)
    key = tuple(np.asarray(corners, np.float64).ravel().tolist())
    for index, value in enumerate(values):
        value = float(value)
        weights = (_small_table(value, int(blades), key) if abs(value) <= CONTROL_MAX_BLUR
                   else footprint_weights(value, blades, corners))
        tables[index, :weights.shape[0], :weights.shape[1]] = weights
    _weighted_sums(rows.astype(np.int64), cols.astype(np.int64), np.asarray(layer_of, np.int64),
                   table_index.astype(np.int64).ravel(), tables, _nonzero_spans(tables), radii, layers.texels,
                   layers.start, layers.grid, out)
    return len(values)
