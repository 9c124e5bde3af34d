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
aperture only, never on the pixel. The aperture scaled by S is convex, so
each of its rows is one interval and the integral of L along it is closed
(L is piecewise linear); the rows are integrated by the
midpoint rule in vy, 64 or more per pixel of height, per unit interval
between L's kinks (``tests`` compare it with a fine 2D midpoint rule).

Two uses (``planner`` decides which pixels):

* A pixel whose rays can only ever see one fronto-parallel layer
  (``planner.sole_visible_layer``: the layers in front are clear and it is
  opaque over the texels any ray can meet, or nothing lies behind it) is
  computed exactly: no ray, no noise.
* A pixel whose rays can only see one tilted layer uses the fronto-parallel
  layer of its centre's defocus S0 as a control variate: the kernel samples
  only the difference of the two (``kernel._sample_single``) and this module
  adds the exact value back. The difference is non-zero only where the tilt
  moves a ray across a texel edge, so the near-focus texture that needs
  thousands of plain rays for 45 dB needs a few dozen. Near focus (|S| <=
  ``CONTROL_MAX_BLUR``) every such pixel takes it, S0 rounded to
  ``CONTROL_STEP``. Further out the two hits drift apart with the blur, and
  the difference decorrelates from the layer's texture, so it is taken only
  where they stay within ``CONTROL_MAX_LEAN`` px of each other
  (``control_lean``) on a layer without highlights (``CONTROL_MAX_TEXEL``),
  S0 on a geometric grid of ratio ``CONTROL_RATIO`` (a render meets a few
  dozen tables, not one per 1/32 px).
"""
from __future__ import annotations

import functools
import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from renderers.vector_ir import DOUBLE4, row_pointer, splat, widened_texel

#: Largest |S| (px) computed exactly on a fronto-parallel layer; beyond, the
#: weight table (2 |S| + 5)^2 grows and such pixels are rare, so they are traced.
EXACT_MAX_BLUR = 64.0
#: Largest |S| (px) at the pixel centre where a tilted layer gets the control variate whatever its tilt.
CONTROL_MAX_BLUR = 4.0
#: Defocus step (px) of the control variate's fronto-parallel layers near focus.
CONTROL_STEP = 1.0 / 32.0
#: Beyond CONTROL_MAX_BLUR (up to EXACT_MAX_BLUR), the largest distance (px) between a ray's hit on the
#: tilted layer and on the control variate's fronto-parallel one (``control_lean``) at which it is taken.
#: On the 48 variants of ``datagen bench build`` (512 px), with CONTROL_MAX_TEXEL, none needed more rays at 0.5
#: than without the control; at 1 px (measured without CONTROL_MAX_TEXEL) a variant of K 51 and gamma 4.5
#: needed 1.5x (215 -> 321 rays/px), its texture decorrelating under the drift.
CONTROL_MAX_LEAN = 0.5
#: Beyond CONTROL_MAX_BLUR the control variate is taken only on layers with no texel brighter than this
#: (linear, any channel): where the drift crosses the edge of a highlight (the sampler's are 5-50) the
#: difference is rare and large, its estimate too noisy to steer the rounds (the accuracy bench's 'medium'
#: scene, HDR highlights at K = 30: at target 50 dB it took 546 rays/px for 56.8 dB, against 188 for 51.6).
CONTROL_MAX_TEXEL = 4.0
#: Ratio of the geometric grid of the control variate's |S0| beyond CONTROL_MAX_BLUR: S0 is within
#: |S| / 64 of the centre's S, and a render integrates a few dozen tables.
CONTROL_RATIO = 1.0 + 1.0 / 32.0
#: Weight tables of |S| <= CONTROL_MAX_BLUR kept across renders: every S0 of the control variate's grid
#: (2 CONTROL_MAX_BLUR / CONTROL_STEP + 1 = 257 values) for four apertures, under 1.1 MB.
CACHED_TABLES = 4 * (2 * round(CONTROL_MAX_BLUR / CONTROL_STEP) + 1)
#: Pixels of one row, weight table and layer summed together (``_weighted_sums``): four
#: independent 4-lane sums hide the latency of a float64 add.
RUN = 4


@numba.njit(cache=True)
def control_defocus(centre: float) -> float:
    """The control variate's S0 for a pixel centre's defocus S (px): S rounded to ``CONTROL_STEP`` where
    |S| <= ``CONTROL_MAX_BLUR``, else to the geometric grid CONTROL_MAX_BLUR * CONTROL_RATIO^k."""
    if abs(centre) <= CONTROL_MAX_BLUR:
        return np.rint(centre / CONTROL_STEP) * CONTROL_STEP
    steps = np.rint(math.log(abs(centre) / CONTROL_MAX_BLUR) / math.log(CONTROL_RATIO))
    return math.copysign(CONTROL_MAX_BLUR * CONTROL_RATIO ** steps, centre)


@numba.njit(cache=True)
def control_lean(centre: float, control: float, slope: float) -> float:
    """Bound (px) on |p(x, u) - p0(x, u)| over the pixel square and the unit aperture, where p is the hit
    on a plane layer of defocus ``centre`` at the pixel centre and gradient magnitude ``slope`` = K |grad d|
    (< 1), and p0 = x + S0 u the hit on the fronto-parallel layer of defocus ``control`` = S0.

    p - x = S(x) u / (1 - K g.u) (the plane's solve), so p - p0 = u (S(x) - S0) + u S(x) K g.u / (1 - K g.u),
    with |S(x) - S(centre)| <= slope / sqrt(2) over the square; hence the bound
    |S - S0| + f + (|S| + f) slope / (1 - slope), f = slope / sqrt(2). Infinite for slope >= 1."""
    if not slope < 1.0:
        return math.inf
    film = slope / math.sqrt(2.0)
    return abs(centre - control) + film + (abs(centre) + film) * slope / (1.0 - slope)


def quadrature_size(defocus: float) -> int:
    """Midpoint rows per pixel of the aperture's height: 64, or 512 / |S| where that is more (a small
    blur's few texels need finer rows: 1024 over a disc's height)."""
    return max(64, math.ceil(512.0 / max(abs(defocus), 1e-6)))


@numba.njit(cache=True, inline="always")
def _tent_integral(low, high):
    """The integral of L(v) = max(0, 1 - |v|) over [low, high]: per linear piece of L (cut at -1, 0 and 1)
    its length times L at its middle, which is exact and, unlike a difference of antiderivatives,
    keeps its relative precision on a tiny interval (a blur of 1e-70 px)."""
    total = 0.0
    for left, right in ((-1.0, 0.0), (0.0, 1.0)):
        a, b = max(low, left), min(high, right)
        if b > a:
            total += (b - a) * (1.0 - abs(0.5 * (a + b)))
    return total


@numba.njit(cache=True)
def _accumulate_rows(defocus, blades, corners, rows_per_px, radius, out):
    """Add w_S(d) times the aperture's area |S A| to ``out`` by the midpoint rule over the height vy.

    The scaled aperture S A is convex, so its row at height vy is one interval [xl, xr], and the
    integral of L(dx - vx) over it is closed (``_tent_integral`` over [dx - xr, dx - xl]).
    What is left is one integral over vy of L(dy - vy) times that, taken per unit interval of vy
    between integers (where L has its kinks), on rows_per_px midpoints per pixel."""
    sides = corners.shape[0] - 1
    scaled = defocus * corners  # the scaled aperture's vertices, once (not per row)
    if blades == 0:
        top, bottom = -abs(defocus), abs(defocus)
    else:
        top, bottom = scaled[:sides, 1].min(), scaled[:sides, 1].max()
    for unit in range(int(math.floor(top)), int(math.ceil(bottom))):
        low, high = max(float(unit), top), min(float(unit + 1), bottom)
        if high <= low:
            continue
        pieces = max(1, math.ceil(rows_per_px * (high - low)))
        step = (high - low) / pieces
        for piece in range(pieces):
            vy = low + (piece + 0.5) * step
            if blades == 0:
                half = math.sqrt(max(defocus * defocus - vy * vy, 0.0))
                xl, xr = -half, half
            else:
                xl, xr = math.inf, -math.inf
                for k in range(sides):
                    py, qy = scaled[k, 1], scaled[k + 1, 1]
                    if py != qy and min(py, qy) <= vy <= max(py, qy):
                        px, qx = scaled[k, 0], scaled[k + 1, 0]
                        x = px + (vy - py) * (qx - px) / (qy - py)
                        xl, xr = min(xl, x), max(xr, x)
                if xr < xl:
                    continue
            for dy in (unit, unit + 1):
                weight = step * (1.0 - abs(dy - vy))
                for dx in range(int(math.floor(xl)) - 1, int(math.ceil(xr)) + 2):
                    out[dy + radius, dx + radius] += weight * _tent_integral(dx - xr, dx - xl)


def footprint_weights(defocus: float, blades: int, corners: np.ndarray, size: int | None = None) -> np.ndarray:
    """w_S(d) as a (2R + 1, 2R + 1) float64 array, R = ceil(|S|) + 1, index [dy + R, dx + R], summing
    to 1; ``size``: midpoint rows per pixel of height (default ``quadrature_size``)."""
    radius = math.ceil(abs(defocus)) + 1
    out = np.zeros((2 * radius + 1, 2 * radius + 1), np.float64)
    if defocus == 0.0:
        out[radius, radius] = 1.0  # every ray meets the pixel's own texel square
        return out
    _accumulate_rows(float(defocus), int(blades), corners, int(size or quadrature_size(defocus)), radius, out)
    return out / out.sum()


@functools.lru_cache(maxsize=CACHED_TABLES)
def _small_table(defocus: float, blades: int, corners: tuple) -> np.ndarray:
    """``footprint_weights`` of |S| <= CONTROL_MAX_BLUR, kept across renders (read-only)."""
    table = footprint_weights(defocus, blades, np.array(corners, np.float64).reshape(-1, 2))
    table.flags.writeable = False
    return table


@numba.njit(cache=True)
def _nonzero_spans(tables, radii):
    """(tables, side, 2) int64: per table and row, the first and last column of non-zero weight
    (last < first where the row is all zero); table k's weights lie in its first 2 radii[k] + 1 rows
    and columns, the rest of the padded array is not read."""
    count, side = tables.shape[0], tables.shape[1]
    spans = np.empty((count, side, 2), np.int64)
    spans[:, :, 0], spans[:, :, 1] = side, -1
    for table in range(count):
        extent = 2 * radii[table] + 1
        for row in range(extent):
            first, last = side, -1
            for col in range(extent):
                if tables[table, row, col] != 0.0:
                    first, last = min(first, col), col
            spans[table, row, 0], spans[table, row, 1] = first, last
    return spans


def _row_products(lanes: int):
    """An intrinsic ``f(texels, first, weights, offset, count, sums)`` that adds, for each lane
    p < ``lanes`` and i = 0 .. count - 1 in that order,
    ``sums[p, c] += weights[offset + i] * texels[first + p + i, c]`` (c = RGBA, float64).

    ``texels`` is C-contiguous (N, 4) float32, ``weights`` 1-D and ``sums`` C-contiguous
    (>= lanes, 4) float64. Each lane is one 4-wide float64 vector (one 16-byte load and one
    widening per texel), kept in a register over the loop: per lane and channel the same
    products and sums in the same order as the scalar ``sum += weight * texel``, so bit-identical
    to it (no fused multiply-add: LLVM only fuses when told it may). Lanes share the weight.
    """
    @intrinsic
    def row_products(typingctx, texels, first, weights, offset, count, sums):
        if not (isinstance(texels, types.Array) and texels.dtype == types.float32 and texels.ndim == 2
                and texels.layout == "C" and isinstance(weights, types.Array) and weights.ndim == 1
                and weights.dtype == types.float64 and isinstance(sums, types.Array)
                and sums.dtype == types.float64 and sums.ndim == 2 and sums.layout == "C"):
            return None

        def codegen(context, builder, signature, args):
            texel_data, weight_array, sum_data = (
                context.make_array(signature.args[k])(context, builder, value=args[k]) for k in (0, 2, 5))
            texel_data, sum_data = texel_data.data, sum_data.data
            first_texel, first_weight, size = args[1], args[3], args[4]
            index_type = ir.IntType(64)
            stride = cgutils.unpack_tuple(builder, weight_array.strides, 1)[0]

            def lane_sum(p):  # row p of ``sums``, one DOUBLE4
                return row_pointer(builder, sum_data, ir.Constant(index_type, p), DOUBLE4)

            lanes_sum = [cgutils.alloca_once(builder, DOUBLE4) for _ in range(lanes)]
            for p, total in enumerate(lanes_sum):
                builder.store(builder.load(lane_sum(p), align=8), total)
            with cgutils.for_range(builder, size) as loop:
                byte = builder.mul(builder.add(first_weight, loop.index), stride)
                pointer = builder.gep(builder.bitcast(weight_array.data, ir.IntType(8).as_pointer()), [byte])
                weight = splat(builder, builder.load(builder.bitcast(pointer, ir.DoubleType().as_pointer())))
                texel_index = builder.add(first_texel, loop.index)
                for p, total in enumerate(lanes_sum):
                    texel = widened_texel(builder, texel_data, builder.add(texel_index, ir.Constant(index_type, p)))
                    builder.store(builder.fadd(builder.load(total), builder.fmul(weight, texel)), total)
            for p, total in enumerate(lanes_sum):
                builder.store(builder.load(total), lane_sum(p), align=8)
            return context.get_dummy_value()
        return types.void(texels, types.int64, weights, types.int64, types.int64, sums), codegen
    return row_products


_add_run_row = _row_products(RUN)
_add_pixel_row = _row_products(1)


@numba.njit(cache=True)
def _runs(rows, cols, layer_of, table_index):
    """CSR offsets of the runs of up to RUN consecutive entries on one row at consecutive columns
    with one table and one layer."""
    offsets = np.empty(len(rows) + 1, np.int64)
    count, n = 0, 0
    while n < len(rows):
        offsets[count] = n
        count += 1
        m = n + 1
        while (m < len(rows) and m - n < RUN and rows[m] == rows[n] and cols[m] == cols[n] + (m - n)
               and table_index[m] == table_index[n] and layer_of[m] == layer_of[n]):
            m += 1
        n = m
    offsets[count] = len(rows)
    return offsets[:count + 1]


@numba.njit(cache=True, parallel=True)
def _weighted_sums(rows, cols, layer_of, table_index, tables, spans, radii, texels, start, grid, out):
    """out[rows[n], cols[n]] += sum_d tables[table_index[n]][d] * texel of layer ``layer_of[n]`` at
    (col + dx, row + dy) (RGBA), in the order dy, then dx ascending, over the non-zero weights
    (``spans``; a zero weight adds exactly 0) inside the layer's grid.

    A full run of RUN neighbours (``_runs``) reads one weight per texel for all of them: per
    table row, each pixel first adds its own terms left of the columns all of them cover,
    then the shared columns go four pixels at a time, then each pixel's terms right of
    them, so every pixel's sum keeps its order (and its bits)."""
    runs = _runs(rows, cols, layer_of, table_index)
    for r in numba.prange(len(runs) - 1):
        n, size = runs[r], runs[r + 1] - runs[r]
        row, col, table, layer = rows[n], cols[n], table_index[n], layer_of[n]
        x0, y0, width, height = grid[layer, 0], grid[layer, 1], grid[layer, 2], grid[layer, 3]
        radius = radii[table]
        sums = np.zeros((RUN, 4), np.float64)
        for dy in range(-radius, radius + 1):
            ty = row + dy - y0
            if ty < 0 or ty >= height:
                continue
            weights = tables[table, dy + radius]
            base = start[layer] + ty * width + col - x0  # texel of pixel col at dx = 0
            first, last = spans[table, dy + radius, 0] - radius, spans[table, dy + radius, 1] - radius
            # Pixel col + p adds dx in [max(first, x0 - col - p), min(last, x0 + width - 1 - col - p)].
            lo, hi = max(first, x0 - col), min(last, x0 + width - size - col)
            shared = size == RUN and lo <= hi
            if shared and lo == first and hi == last:  # the whole row inside the grid for every pixel
                _add_run_row(texels, base + lo, weights, lo + radius, hi - lo + 1, sums)
                continue
            for p in range(size):
                lo_p, hi_p = max(first, x0 - col - p), min(last, x0 + width - 1 - col - p)
                end = lo - 1 if shared else hi_p
                if end >= lo_p:
                    _add_pixel_row(texels, base + p + lo_p, weights, lo_p + radius, end - lo_p + 1, sums[p:p + 1])
            if shared:
                _add_run_row(texels, base + lo, weights, lo + radius, hi - lo + 1, sums)
                for p in range(size):
                    hi_p = min(last, x0 + width - 1 - col - p)
                    if hi_p > hi:
                        _add_pixel_row(texels, base + p + hi + 1, weights, hi + 1 + radius, hi_p - hi, sums[p:p + 1])
        for p in range(size):
            for channel in range(4):
                out[row, col + p, channel] += sums[p, channel]


@numba.njit(cache=True)
def _distinct(values):
    """``np.unique(values, return_inverse=True)`` for values in long runs of a few distinct ones
    (the planner's row-major S0): only the first value of each run is sorted and looked up."""
    heads = np.empty(len(values), np.float64)
    count = 0
    for n in range(len(values)):
        if n == 0 or values[n] != values[n - 1]:
            heads[count] = values[n]
            count += 1
    distinct = np.unique(heads[:count])
    index = np.empty(len(values), np.int64)
    for n in range(len(values)):
        index[n] = index[n - 1] if n > 0 and values[n] == values[n - 1] else np.searchsorted(distinct, values[n])
    return distinct, index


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
    values, table_index = _distinct(np.asarray(defocus, np.float64))
    radii = np.array([math.ceil(abs(v)) + 1 for v in values], np.int64)
    side = 2 * int(radii.max()) + 1
    tables = np.zeros((len(values), side, side), np.float64)
    key = tuple(np.asarray(corners, np.float64).ravel().tolist())
    for index, value in enumerate(values):
        value = float(value)
        weights = (_small_table(value, int(blades), key) if abs(value) <= CONTROL_MAX_BLUR
                   else footprint_weights(value, blades, corners))
        tables[index, :weights.shape[0], :weights.shape[1]] = weights
    _weighted_sums(np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.asarray(layer_of, np.int64),
                   table_index, tables, _nonzero_spans(tables, radii), radii, layers.texels,
                   layers.start, layers.grid, out)
    return len(values)
