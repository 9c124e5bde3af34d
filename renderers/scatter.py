"""The classical scattering renderer (Alg. 2, Eq. 33) and the dilated defocus map (Alg. 3).

Both come out of one race-free numba pass: every output pixel p_j sums
over the source pixels p_i that can reach it, in raster order of the
sources, which equals Alg. 2's scatter form (``renderers.scatter_reference``)
term by term.

Alg. 2, with ``l_ij = |p_j - p_i|`` in pixels and ``r_i = |S_i|``::

    w_ij = (0.5 + 0.5 tanh(4 (r_i k_ij - l_ij))) / (r_i^2 + 0.2)
    C_j = sum_i w_ij I_i^gamma,   W_j = sum_i w_ij,   B_j = (C_j / W_j)^(1/gamma)

(the paper prints the inner loop variable as p_i; it is the neighbour p_j).
``k_ij`` is Eq. 33's polygon factor (``renderers.aperture.polygon_radius_factor``)
in the direction ``(dx, dy) = (x_j - x_i, y_j - y_i)`` from the source to
the pixel it lights, so a source spreads into the n-gon with a vertex at
angle ``-rotation``; the circle has ``k = 1``. As in BokehMe, every source
uses this unreflected shape whatever the sign of S (docs/conventions.md).
The ``r_i^2`` in the denominator is not scaled by ``k``: Eq. 33 multiplies
only the ``r_i`` of the soft step.

Alg. 3: ``S^d_j = max(S_j, max {S_i : l_ij < r_i k_ij})``. The paper writes
``1(l_ij / r_i < 1) * S_i`` inside the max; taken literally, the zero of
the indicator would clamp every negative S^d to 0 around each pixel, so the
indicator is read as a filter (only sources whose hard aperture covers p_j
compete). ``S^d`` starts as ``S``.

Traversal range. The soft step has a tail past ``r k``; a source lights
the pixels with ``l < r + TAIL_MARGIN`` (k <= 1). There the step is
``1 / (1 + e^32) = 1.3e-14`` of its peak. The worst ratio of cut-off light
to W_j is a strongly blurred pixel (own weight 0.5 / (r^2 + 0.2)) ringed by
sources of tiny radius (weight up to 1 / 0.2): at r = 200 px about 2 pi 4.5
of them lose <= 1.3e-14 / 0.2 each, 1.4e-7 of the result. Measured on that
configuration (tests/test_scatter.py) the error is at float32 rounding;
with a 3 px tail it was 1.5e-6, hence 4.
Inside the aperture shrunk by CORE_MARGIN (circle ``r - CORE_MARGIN``; for
a polygon its edges moved in, so every point is that far from the rim also
along the ray from the source) the step equals 1 to within
1 / (1 + e^16) = 1.1e-7 relative, so it is taken as 1 there without
evaluating tanh or Eq. 33. A source in exact focus (r = 0) is a point:
it lights only its own pixel, with the step's value at l = 0, 0.5 / 0.2
(continuous with r -> 0+), so S = 0 everywhere returns the input exactly
(the tail would otherwise put 6.7e-4 of a pixel's weight into each
4-neighbour).

Row-span sweep. The output rows are cut into blocks (about equal work
per numba thread, at most ``BLOCK_BYTES`` of accumulators each; numba
prange over blocks). A block visits every source row that can reach it,
and for each row offset |dy| the sources of that row from left to right,
adding each to the rows dy below and above: every
output pixel still receives its terms in raster order of the sources, one
term per source, so the sums are those of a per-pixel gather bit for bit
whatever the blocks (the result does not depend on the thread count).
A block's rows live in a ring of ``2 R + 1`` rows (R: the largest row
offset any source reaches): a row is resolved as soon as the sweep has
passed every source row that reaches it, and its storage serves the row
``2 R + 1`` further down, so the accumulators stay in cache.
A source crosses an output row in one span (of the circle ``r + TAIL_MARGIN``,
or of the polygon with its edges moved out by TAIL_MARGIN, which contains
its tail); the middle of that span, inside the core, adds constant weight
and is accumulated in O(1) by difference arrays (and, for Alg. 3, by an
O(1) range-max update of a sparse table; a circle's whole covered run
``l < r`` and the count of sources lighting each pixel are spans too, so
its band pixels only add light); only the band around the rim, about
``2 pi r (TAIL_MARGIN + CORE_MARGIN)`` pixels per source, evaluates the
soft step. There the step is tabulated every 1/4096 px and interpolated
linearly (error <= 6.2 / (8 * 4096^2) = 4.6e-8 of its peak), the
distances ``l`` come from a table of ``sqrt(dx^2 + dy^2)`` and Eq. 33's k
from a table of the window's offsets, so neither sqrt, tanh nor atan2 runs
per pixel pair. A circle's spans and band steps are even in dx and in dy:
one evaluation serves both sides of the source on both rows. A run of equal
radii along a source row (a fronto-parallel layer) reuses one band
pattern and one set of spans. A source row is swept only for the offsets |dy| its largest
radius (plus the tail) reaches. A band pixel's four sums (weight, RGB) are
updated by one 4-wide vector multiply and add (``_add_scaled_light``), the
same IEEE operations per channel as scalar code; a circle's product of step
and light is formed once for the (up to four) pixels it lights, and a core
span's light enters its difference array as one 4-wide add and subtract
(``_add_core_span``). Everything is addressed by flat index: an array view
per source would cost an atomic reference-count pair each.

Units and conventions: image in display space (>= 0, HDR allowed), signed
defocus in pixels of blur radius, positive in front of the focal plane; the
result is display space again. See docs/conventions.md.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types
from numba.extending import intrinsic

from renderers.aperture import polygon_radius_factor
from renderers.color import to_display, to_linear
from renderers.errors import InvalidInput
from renderers.scene import Aperture
from renderers.vector_ir import DOUBLE4, element_pointer, splat

#: Pixels past ``r`` where the soft step is cut (step value 1.3e-14 there).
TAIL_MARGIN = 4.0
#: Pixels inside the inscribed radius where the soft step is taken as 1 (1 - 1.1e-7).
CORE_MARGIN = 2.0
#: Samples per pixel of the tabulated soft step.
STEP_TABLE_DENSITY = 4096
#: Alg. 2's regulariser of the energy normalisation ``1 / (r^2 + 0.2)``.
NORM_EPSILON = 0.2
#: An output block's accumulators stay under this many bytes (512 x 512 on one thread: one block, 32 MiB).
BLOCK_BYTES = 64 * 2 ** 20


def validate_scatter_inputs(image_display, signed_defocus, gamma, aperture):
    """Check Alg. 2's inputs once; return (image float32 (H, W, 3), defocus float32 (H, W))."""
    image = np.asarray(image_display)
    defocus = np.asarray(signed_defocus)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise InvalidInput(f"image_display must be an (H, W, 3) array, got shape {image.shape}")
    if defocus.shape != image.shape[:2]:
        raise InvalidInput(
            f"signed_defocus has shape {defocus.shape} but the image is {image.shape[:2]}: "
            "pass one defocus value per pixel")
    image = np.ascontiguousarray(image, dtype=np.float32)
    defocus = np.ascontiguousarray(defocus, dtype=np.float32)
    if not np.all(np.isfinite(image)) or image.min() < 0.0:
        raise InvalidInput("image_display holds NaN, infinite or negative values; "
                           "pass display-space colour >= 0")
    if not np.all(np.isfinite(defocus)):
        raise InvalidInput("signed_defocus holds NaN or infinite values; pass finite pixels of blur")
    if not isinstance(gamma, (int, float, np.floating, np.integer)) or not math.isfinite(gamma) \
            or gamma < 1.0:
        raise InvalidInput(f"gamma = {gamma!r}: use a finite gamma >= 1 (1 = no transfer)")
    if not isinstance(aperture, Aperture):
        raise InvalidInput("aperture must be a renderers.scene.Aperture (circle or n blades)")
    return image, defocus


def scatter_render(image_display, signed_defocus, gamma, aperture=Aperture()):
    """Alg. 2 + Alg. 3: (bokeh_display (H, W, 3) float32, dilated_defocus (H, W) float32).

    image_display: all-in-focus image in display space, ``linear ** (1/gamma)``.
    signed_defocus: S = K (d - d_f) in pixels, positive in front of the focus.
    gamma: >= 1; Alg. 2 blends ``image ** gamma`` and returns ``(C / W) ** (1/gamma)``.
    aperture: ``renderers.scene.Aperture``; polygons by Eq. 33.
    """
    image, defocus = validate_scatter_inputs(image_display, signed_defocus, gamma, aperture)
    bokeh_linear, dilated, lit_by_itself = scatter_linear(image, defocus, gamma, aperture, np.float32)
    # A pixel that only its own light reaches is its input: skipping the
    # gamma round trip keeps it bit-exact (in focus returns the input).
    bokeh_display = np.where(lit_by_itself[..., None], image, to_display(bokeh_linear, float(gamma)))
    return bokeh_display, dilated


def scatter_linear(image, defocus, gamma, aperture, dtype):
    """Alg. 2's blend ``C / W`` in linear light as ``dtype`` (H, W, 3), Alg. 3's S^d (float32),
    and whether each pixel is lit by its own light alone, for validated inputs
    (``validate_scatter_inputs``). ``scatter_render`` takes float32; float64 shows the sums'
    rounding (tests/test_scatter_sweep.py)."""
    height, width = defocus.shape
    linear = to_linear(image, float(gamma))
    radius = np.abs(defocus).astype(np.float64)
    row_max_radius = radius.max(axis=1)
    # Row offsets |dy| a source row reaches: |dy| <= r + TAIL_MARGIN, within the frame.
    source_reach = np.where(row_max_radius > 0.0,
                            np.minimum(row_max_radius + TAIL_MARGIN, height - 1.0), 0.0).astype(np.int64)
    half = int(math.ceil(min(float(row_max_radius.max()) + TAIL_MARGIN, max(height, width))))
    distance = _distance_table(min(half, height - 1) + 1, min(half, width) + 2)
    if aperture.is_circle:
        factor = np.ones((1, 1))   # k = 1: the circle's band never reads the table
    else:
        factor = _polygon_factor_table(min(half, height - 1), min(half, width - 1),
                                       aperture.blades, float(aperture.rotation))
    block_starts = _block_starts(radius, numba.get_num_threads())
    bokeh_linear = np.empty(image.shape, dtype)
    dilated = np.empty(defocus.shape, np.float32)
    lit_by_itself = np.empty(defocus.shape, np.bool_)
    _scatter_blocks(linear, defocus, radius, source_reach, block_starts, distance, factor,
                    aperture.blades, float(aperture.rotation), _STEP_TABLE,
                    bokeh_linear, dilated, lit_by_itself)
    return bokeh_linear, dilated, lit_by_itself


def block_bytes_per_pixel(width):
    """Bytes of accumulators per pixel of an output block (``_scatter_blocks``): sums and core
    differences (4 float64 each), two int64 counts, dilated S, and one float32 per level of
    the sparse table (floor(log2 width) + 1 levels)."""
    return 4 * 8 * 2 + 8 * 2 + 8 + 4 * int(width).bit_length()


def _block_starts(radius, threads):
    """First output row of each block, then the frame's height: about equal work per thread
    (a source costs about its row offsets and band pixels, both ~ r + const), no block's
    accumulators over BLOCK_BYTES. Any cut gives the same result bit for bit."""
    height, width = radius.shape
    most_rows = max(1, BLOCK_BYTES // (width * block_bytes_per_pixel(width)))
    work = np.cumsum((radius + TAIL_MARGIN + 1.0).sum(axis=1))
    shares = np.searchsorted(work, work[-1] * np.arange(1, threads) / threads, side="right")
    starts = []
    for first, end in zip([0, *shares], [*shares, height]):
        starts.extend(range(first, end, most_rows))
    return np.array(sorted(set(starts)) + [height], np.int64)


def _soft_step_table():
    """0.5 + 0.5 tanh(4 t) at t = -TAIL_MARGIN + i / STEP_TABLE_DENSITY, up to t = CORE_MARGIN."""
    count = int((TAIL_MARGIN + CORE_MARGIN) * STEP_TABLE_DENSITY) + 2
    t = -TAIL_MARGIN + np.arange(count) / STEP_TABLE_DENSITY
    return 0.5 + 0.5 * np.tanh(4.0 * t)


_STEP_TABLE = _soft_step_table()


@numba.njit(cache=True)
def _distance_table(rows, columns):
    """``sqrt(dx^2 + dy^2)`` for 0 <= dy < rows, 0 <= dx < columns, indexed [dy, dx].

    The float sqrt of the integer ``dx^2 + dy^2``: the value every test of a
    pixel's distance ``l`` to a source uses (band steps, a circle's covered run).
    """
    table = np.empty((rows, columns))
    for dy in range(rows):
        for dx in range(columns):
            table[dy, dx] = math.sqrt(dx * dx + dy * dy)
    return table


@numba.njit(cache=True)
def _polygon_factor_table(half_y, half_x, blades, rotation):
    """Eq. 33's k for every offset (dx, dy) of the window, indexed [dy + half_y, dx + half_x]."""
    table = np.empty((2 * half_y + 1, 2 * half_x + 1))
    for dy in range(-half_y, half_y + 1):
        for dx in range(-half_x, half_x + 1):
            table[dy + half_y, dx + half_x] = polygon_radius_factor(float(dx), float(dy), blades, rotation)
    return table


@numba.njit(cache=True, inline="always")
def _soft_step(t, table):
    """Tabulated 0.5 + 0.5 tanh(4 t) for t > -TAIL_MARGIN (callers cut the tail); 1 above CORE_MARGIN."""
    if t >= CORE_MARGIN:
        return 1.0
    position = (t + TAIL_MARGIN) * STEP_TABLE_DENSITY
    index = int(position)
    fraction = position - index
    # position > 0: an unsigned index spares the negative-index wrap-around.
    below = table[np.uint64(index)]
    return below + fraction * (table[np.uint64(index + 1)] - below)


def _check_light_arrays(name, sums, light):
    for array in (sums, light):
        if not (isinstance(array, types.Array) and array.ndim == 1 and array.layout == "C"
                and array.dtype == types.float64):
            raise numba.errors.TypingError(f"{name} takes contiguous 1-D float64 arrays, got {array}")


def _scaled_light_codegen(targets):
    """Codegen of ``sums[index_t + c] += scale * light[light_index + c]`` for ``targets`` indices:
    one 4-wide multiply, then one 4-wide add per target (args: sums, the indices, scale, light,
    light_index)."""
    def codegen(context, builder, sig, args):
        sums_array = context.make_array(sig.args[0])(context, builder, args[0])
        scale_value, light_value, light_index_value = args[1 + targets:]
        light_array = context.make_array(sig.args[2 + targets])(context, builder, light_value)
        source = element_pointer(builder, light_array.data, light_index_value, DOUBLE4)
        product = builder.fmul(splat(builder, scale_value), builder.load(source, align=8))
        for index_value in args[1:1 + targets]:
            target = element_pointer(builder, sums_array.data, index_value, DOUBLE4)
            builder.store(builder.fadd(builder.load(target, align=8), product), target, align=8)
        return context.get_dummy_value()
    return codegen


@intrinsic
def _add_scaled_light(typingctx, sums, index, scale, light, light_index):
    """``sums[index + c] += scale * light[light_index + c]`` for c = 0..3 (weight, R, G, B) as
    one 4-wide multiply and one 4-wide add.

    Each lane is the same IEEE double multiply and add, in the same order, as
    the four scalar statements (no fast-math flags, so no contraction into an
    FMA): the sums are bit for bit those of scalar code. LLVM's loop
    vectorizer can only vectorize a band run across pixels (it shuffles the
    interleaved channels, and runs are ~9 pixels); this vectorizes each pixel
    across its four channels, what numba's disabled SLP vectorizer would do.
    ``sums`` and ``light`` are contiguous 1-D float64 arrays (a block's sums, every
    source's ``_emitted_light``) addressed by flat indices: a view of one row or
    one source in the sweep would cost an atomic reference-count increment and
    decrement per source, more than the band's arithmetic.
    """
    _check_light_arrays("_add_scaled_light", sums, light)
    return types.void(sums, types.intp, types.float64, light, types.intp), _scaled_light_codegen(1)


@intrinsic
def _add_scaled_light_twice(typingctx, sums, first, second, scale, light, light_index):
    """``_add_scaled_light`` at two indices with one product ``scale * light``: the same multiply,
    so each sum is bit for bit what two calls give (a circle's band pixel on both sides)."""
    _check_light_arrays("_add_scaled_light_twice", sums, light)
    return (types.void(sums, types.intp, types.intp, types.float64, light, types.intp),
            _scaled_light_codegen(2))


@intrinsic
def _add_scaled_light_four(typingctx, sums, first, second, third, fourth, scale, light, light_index):
    """``_add_scaled_light`` at four indices with one product (a circle's band pixel on both
    sides of the source, on the rows dy below and above it)."""
    _check_light_arrays("_add_scaled_light_four", sums, light)
    return (types.void(sums, types.intp, types.intp, types.intp, types.intp, types.float64, light, types.intp),
            _scaled_light_codegen(4))


@intrinsic
def _add_core_span(typingctx, differences, first, end, light, light_index):
    """A core span's light in a difference array: ``differences[first + c] += light[light_index + c]``
    and ``differences[end + c] -= light[light_index + c]`` for c = 0..3, as one 4-wide add and
    one 4-wide subtract (per lane the scalar statements' IEEE operations)."""
    _check_light_arrays("_add_core_span", differences, light)

    def codegen(context, builder, sig, args):
        differences_array = context.make_array(sig.args[0])(context, builder, args[0])
        light_array = context.make_array(sig.args[3])(context, builder, args[3])
        source = element_pointer(builder, light_array.data, args[4], DOUBLE4)
        value = builder.load(source, align=8)
        for index_value, operation in ((args[1], builder.fadd), (args[2], builder.fsub)):
            target = element_pointer(builder, differences_array.data, index_value, DOUBLE4)
            builder.store(operation(builder.load(target, align=8), value), target, align=8)
        return context.get_dummy_value()

    return types.void(differences, types.intp, types.intp, light, types.intp), codegen


@numba.njit(cache=True, inline="always")
def _add_band_pixel(sums, row, x, step, emitted, light, covered, source_defocus, band_lit, dilated):
    """A polygon's band pixel x of block row ``row``: its light, its count, Alg. 3's max."""
    _add_scaled_light(sums, 4 * (row * band_lit.shape[1] + x), step, emitted, light)
    band_lit[row, x] += 1
    if covered and source_defocus > dilated[row, x]:
        dilated[row, x] = source_defocus


@numba.njit(cache=True, inline="always")
def _add_circle_band(sums, row_a, row_b, source_x, start, left, right_first, right_last, steps, emitted, light):
    """A circle's band on one row (sums offset ``row_a``) or on two (also ``row_b``; -1: none):
    ``steps[j]`` lights the pixels ``|dx| = start + j`` left of the source for j < ``left``
    and right of it for ``right_first <= j < right_last``.

    The band is even in dx and in dy, so each step's product with the light is
    computed once and added to every pixel it lights (up to four): each pixel
    receives the same single term as from separate runs.
    """
    left_pixel = row_a + 4 * (source_x - start)     # pixel j left: left_pixel - 4 j
    right_pixel = row_a + 4 * (source_x + start)    # pixel j right: right_pixel + 4 j
    other = row_b - row_a                           # offset of the second row
    both = max(min(left, right_last), right_first)  # j < both: both sides (from right_first)
    if row_b < 0:
        for j in range(min(right_first, left)):
            _add_scaled_light(sums, left_pixel - 4 * j, steps[j], emitted, light)
        for j in range(right_first, both):
            _add_scaled_light_twice(sums, left_pixel - 4 * j, right_pixel + 4 * j, steps[j], emitted, light)
        for j in range(both, left):
            _add_scaled_light(sums, left_pixel - 4 * j, steps[j], emitted, light)
        for j in range(both, right_last):
            _add_scaled_light(sums, right_pixel + 4 * j, steps[j], emitted, light)
        return
    for j in range(min(right_first, left)):
        _add_scaled_light_twice(sums, left_pixel - 4 * j, left_pixel + other - 4 * j, steps[j], emitted, light)
    for j in range(right_first, both):
        _add_scaled_light_four(sums, left_pixel - 4 * j, right_pixel + 4 * j, left_pixel + other - 4 * j,
                               right_pixel + other + 4 * j, steps[j], emitted, light)
    for j in range(both, left):
        _add_scaled_light_twice(sums, left_pixel - 4 * j, left_pixel + other - 4 * j, steps[j], emitted, light)
    for j in range(both, right_last):
        _add_scaled_light_twice(sums, right_pixel + 4 * j, right_pixel + other + 4 * j, steps[j], emitted, light)


@numba.njit(cache=True)
def _circle_band(r, dy, start, outer_last, distance, step_table, steps):
    """Soft steps of a circle's band on the rows |dy| away, at |dx| = start, start + 1, ...
    while ``l < r + TAIL_MARGIN``, into ``steps``; returns the length. The band is even in dx
    and in dy: the runs left of the core read the same steps leftwards."""
    # l grows with dx, so the cut tail is a suffix of [start, outer_last]: trim it from the end.
    length = max(outer_last - start + 1, 0)
    while length > 0 and r - distance[dy, start + length - 1] <= -TAIL_MARGIN:
        length -= 1
    for offset in range(length):
        steps[offset] = _soft_step(r - distance[dy, start + offset], step_table)
    return length


@numba.njit(cache=True)
def _polygon_band(r, dy, core_first, core_last, outer_first, outer_last, factor, half_y, half_x,
                  distance, step_table, steps, covered, side):
    """Soft steps and Alg. 3 coverage of a polygon's band on the row dy away, at dx =
    outer_first ... outer_last, into ``steps[side]`` and ``covered[side]``, with the core and
    the cut tail marked by -1; returns the length."""
    for dx in range(outer_first, outer_last + 1):
        offset = dx - outer_first
        steps[side, offset] = -1.0
        if core_first <= dx <= core_last or abs(dx) > half_x:
            continue
        reach = r * factor[dy + half_y, dx + half_x]
        if reach - distance[abs(dy), abs(dx)] > -TAIL_MARGIN:
            steps[side, offset] = _soft_step(reach - distance[abs(dy), abs(dx)], step_table)
            covered[side, offset] = distance[abs(dy), abs(dx)] < reach
    return outer_last - outer_first + 1


@numba.njit(cache=True, inline="always")
def _range_max(best, row, floor_log2, lo, hi, value):
    """Alg. 3's max of ``value`` over pixels [lo, hi] of block row ``row``: two O(1) writes to
    the sparse table ``best[row]``."""
    level = floor_log2[hi - lo + 1]
    best[row, level, lo] = max(best[row, level, lo], value)
    other = hi - (1 << level) + 1
    best[row, level, other] = max(best[row, level, other], value)


@numba.njit(cache=True, inline="always")
def _circle_covered_half_width(r, dy, limit, distance):
    """Largest dx in [0, limit] with ``l = distance[dy, dx] < r`` (the circle's hard aperture on
    row dy), -1 if none.

    Exactly the band's test on the same distances. ``limit`` (the row's width)
    bounds the answer, so a huge radius (1e30) never overflows the integer.
    """
    if not distance[dy, 0] < r:
        return -1
    covered = int(min(math.sqrt(max(r * r - dy * dy, 0.0)), float(limit)))
    if covered >= limit and distance[dy, limit] < r:
        return limit
    while distance[dy, covered] >= r:
        covered -= 1
    while distance[dy, covered + 1] < r:
        covered += 1
    return covered


@numba.njit(cache=True, inline="always")
def _circle_band_start(core_first, core_last):
    """First |dx| of a circle's band: past the core, or 0 when the row has none."""
    return core_last + 1 if core_first <= core_last else 0


@numba.njit(cache=True, inline="always")
def _polygon_row_span(apothem, dy, normal_x, normal_y, limit):
    """Integer dx range of row dy inside the polygon {p : p . n_m <= apothem for every edge normal}.

    Returns (1, 0) when empty. With the apothem shrunk by CORE_MARGIN this is
    the inset polygon, whose points lie >= CORE_MARGIN from the boundary and so
    radially too; grown by TAIL_MARGIN (mitred) it contains every pixel the
    tail reaches.
    """
    if apothem <= 0.0:
        return 1, 0
    low, high = -limit, limit
    for edge in range(normal_x.shape[0]):
        bound = apothem - dy * normal_y[edge]
        if normal_x[edge] > 1e-12:
            high = min(high, bound / normal_x[edge])
        elif normal_x[edge] < -1e-12:
            low = max(low, bound / normal_x[edge])
        elif bound < 0.0:
            return 1, 0
    if low > high:
        return 1, 0
    return int(math.ceil(low)), int(math.floor(high))


@numba.njit(cache=True, parallel=True)
def _emitted_light(linear, radius):
    """Per source, its full weight and weighted light: (1, R, G, B) / (r^2 + 0.2)."""
    height, width = radius.shape
    emitted = np.empty((height, width, 4))
    for y in numba.prange(height):
        for x in range(width):
            norm = 1.0 / (radius[y, x] ** 2 + NORM_EPSILON)
            emitted[y, x, 0] = norm
            for channel in range(3):
                emitted[y, x, 1 + channel] = norm * linear[y, x, channel]
    return emitted


@numba.njit(cache=True, parallel=True)
def _scatter_blocks(linear, defocus, radius, source_reach, block_starts, distance, factor, blades,
                    rotation, step_table, out_linear, out_dilated, out_alone):
    height, width = defocus.shape
    # Outward edge normals of the n-gon whose vertices sit at -rotation + 2 pi m / n.
    normal_x = np.empty(blades)
    normal_y = np.empty(blades)
    for edge in range(blades):
        angle = -rotation + math.pi * (2 * edge + 1) / blades
        normal_x[edge] = math.cos(angle)
        normal_y[edge] = math.sin(angle)
    half_y = (factor.shape[0] - 1) // 2
    half_x = (factor.shape[1] - 1) // 2
    inscribed = math.cos(math.pi / blades) if blades > 0 else 1.0
    floor_log2 = np.zeros(width + 1, np.int64)
    for length in range(2, width + 1):
        floor_log2[length] = floor_log2[length // 2] + 1
    levels = floor_log2[width] + 1
    # Flat (source y, x, channel): the sweep addresses a source's light by index, never by view.
    emitted = _emitted_light(linear, radius).reshape(-1)
    largest_reach = source_reach.max()
    blocks = block_starts.shape[0] - 1
    for block in numba.prange(blocks):
        first_row = block_starts[block]
        rows = block_starts[block + 1] - first_row
        # Per output row of the block: weight and RGB light (band pixels add to
        # sums, core spans to differences), how many blurred sources light each
        # pixel (in-focus ones light only themselves), and best[slot, k, x], the
        # largest S of a core span covering [x, x + 2^k) (Alg. 3). Rows live in a
        # ring of slots: block row i in slot i % slots. Row i is complete once the
        # sweep has passed source row first_row + i + largest_reach; its slot is
        # then resolved and reset for row i + slots, which no source row swept so
        # far reaches (slots > 2 largest_reach). A few MB that stay in cache
        # instead of fresh pages for the whole block.
        slots = min(rows, 2 * largest_reach + 1)
        sums = np.zeros(slots * 4 * width)   # slot-major (slot, x, channel), flat like emitted
        core_differences = np.zeros((slots, width + 1, 4))
        core_flat = core_differences.reshape(-1)   # the sweep's index: 4 (slot (width + 1) + x) + channel
        band_lit = np.zeros((slots, width), np.int64)
        core_lit = np.zeros((slots, width + 1), np.int64)
        best = np.full((slots, levels, width), -np.inf, np.float32)
        dilated = np.empty((slots, width))
        dilated[:] = defocus[first_row:first_row + slots]
        # Band patterns: the circle's serves both rows; a polygon's, one per row (index: side).
        circle_step = np.empty(2 * width + 3)
        pattern_step = np.empty((2, 2 * width + 3))
        pattern_covered = np.empty((2, 2 * width + 3), np.bool_)
        pattern_radius = np.empty(2)
        end_source = min(first_row + rows + largest_reach, height)
        for source_y in range(max(first_row - largest_reach, 0), end_source):
            reach = source_reach[source_y]
            for dy in range(reach + 1):
                # The rows dy below (side 0) and above (side 1) the source row, if in the block, by slot.
                has_below = 0 <= source_y + dy - first_row < rows
                has_above = dy > 0 and 0 <= source_y - dy - first_row < rows
                if not (has_below or has_above):
                    continue
                below = (source_y + dy - first_row) % slots
                above = (source_y - dy - first_row) % slots
                pattern_radius[:] = -1.0
                pattern_length = 0
                core_first, core_last, covered, start = 1, 0, -1, 0
                for source_x in range(width):
                    r = radius[source_y, source_x]
                    source = 4 * (source_y * width + source_x)   # its light: emitted[source + channel]
                    if r == 0.0:
                        # In exact focus: a point that lights its own pixel only, at the step's l = 0 value.
                        if dy == 0:
                            _add_scaled_light(sums, 4 * (below * width + source_x), 0.5, emitted, source)
                        continue
                    outer = r + TAIL_MARGIN
                    if dy * dy > outer * outer:
                        continue
                    source_defocus = defocus[source_y, source_x]
                    if blades == 0:
                        # The row's span of the source, of its core and of its
                        # covered run (l < r), as dx ranges, and its band's
                        # steps: even in dy, so both rows share them. All are
                        # functions of (r, dy): a run of equal radii along the
                        # source row (a fronto-parallel layer) evaluates them once.
                        if r != pattern_radius[0]:
                            pattern_radius[0] = r
                            outer_last = int(min(math.sqrt(outer * outer - dy * dy), width))
                            core = r - CORE_MARGIN
                            core_first, core_last = 1, 0
                            if core > 0.0 and dy * dy <= core * core:
                                core_last = int(min(math.sqrt(core * core - dy * dy), width))
                                core_first = -core_last
                            covered = _circle_covered_half_width(r, dy, width, distance)
                            start = _circle_band_start(core_first, core_last)
                            pattern_length = _circle_band(r, dy, start, outer_last, distance, step_table,
                                                          circle_step)
                        # The band's runs left and right of the core: |dx| = start + offset.
                        left = min(pattern_length, source_x - start + 1)
                        right_first = max(1 - start, 0)
                        right_last = min(pattern_length, width - source_x - start)
                        core_lo = max(source_x + core_first, 0)
                        core_hi = min(source_x + core_last, width - 1)
                        covered_lo = max(source_x - covered, 0)
                        covered_hi = min(source_x + covered, width - 1)
                        # It lights the run |dx| < start + pattern_length (core and band): one span count.
                        lit_lo = max(source_x - start - pattern_length + 1, 0)
                        lit_hi = min(source_x + start + pattern_length - 1, width - 1)
                        for side in range(2):
                            if side == 0 and not has_below or side == 1 and not has_above:
                                continue
                            row = below if side == 0 else above
                            if core_first <= core_last and core_lo <= core_hi:
                                _add_core_span(core_flat, 4 * (row * (width + 1) + core_lo),
                                               4 * (row * (width + 1) + core_hi + 1), emitted, source)
                            # A circle covers (l < r) the run |dx| <= covered of the row: one range max.
                            if covered >= 0 and covered_lo <= covered_hi:
                                _range_max(best, row, floor_log2, covered_lo, covered_hi, source_defocus)
                            if lit_lo <= lit_hi:
                                core_lit[row, lit_lo] += 1
                                core_lit[row, lit_hi + 1] -= 1
                        _add_circle_band(sums, 4 * (below if has_below else above) * width,
                                         4 * above * width if has_below and has_above else -1, source_x, start,
                                         left, right_first, right_last, circle_step, emitted, source)
                        continue
                    for side in range(2):
                        if side == 0 and not has_below or side == 1 and not has_above:
                            continue
                        row = below if side == 0 else above
                        signed_dy = dy if side == 0 else -dy
                        apothem = r * inscribed
                        outer_first, outer_last = _polygon_row_span(apothem + TAIL_MARGIN, signed_dy, normal_x,
                                                                    normal_y, width + 1.0)
                        core_first, core_last = _polygon_row_span(apothem - CORE_MARGIN, signed_dy, normal_x,
                                                                  normal_y, width + 1.0)
                        lo = max(source_x + outer_first, 0)
                        hi = min(source_x + outer_last, width - 1)
                        if lo > hi:
                            continue
                        core_lo = max(source_x + core_first, 0)
                        core_hi = min(source_x + core_last, width - 1)
                        if core_first <= core_last and core_lo <= core_hi:
                            _add_core_span(core_flat, 4 * (row * (width + 1) + core_lo),
                                           4 * (row * (width + 1) + core_hi + 1), emitted, source)
                            core_lit[row, core_lo] += 1
                            core_lit[row, core_hi + 1] -= 1
                            _range_max(best, row, floor_log2, core_lo, core_hi, source_defocus)
                        if r != pattern_radius[side]:
                            pattern_radius[side] = r
                            _polygon_band(r, signed_dy, core_first, core_last, outer_first, outer_last, factor,
                                          half_y, half_x, distance, step_table, pattern_step, pattern_covered, side)
                        # Left of the core, then right of it (the whole span if there is none).
                        split = core_lo if core_first <= core_last and core_lo <= core_hi else hi + 1
                        resume = core_hi + 1 if split <= hi else hi + 1
                        for index in range(lo, hi + 1 - (resume - split)):
                            x = index + (resume - split if index >= split else 0)
                            offset = x - source_x - outer_first
                            if pattern_step[side, offset] >= 0.0:
                                _add_band_pixel(sums, row, x, pattern_step[side, offset], emitted, source,
                                                pattern_covered[side, offset], source_defocus, band_lit, dilated)
            done = source_y - largest_reach - first_row
            if 0 <= done < rows:
                _finish_row(first_row, rows, done, slots, linear, defocus, radius, sums, core_differences, band_lit,
                            core_lit, best, dilated, levels, out_linear, out_dilated, out_alone)
        for done in range(max(end_source - largest_reach - first_row, 0), rows):
            _finish_row(first_row, rows, done, slots, linear, defocus, radius, sums, core_differences, band_lit,
                        core_lit, best, dilated, levels, out_linear, out_dilated, out_alone)


@numba.njit(cache=True)
def _finish_row(first_row, rows, row, slots, linear, defocus, radius, sums, core_differences, band_lit, core_lit,
                best, dilated, levels, out_linear, out_dilated, out_alone):
    """Resolve block row ``row`` (``_resolve_row``) and reset its slot for block row ``row + slots``
    if the block (``rows`` rows from ``first_row``) has it."""
    slot = row % slots
    width = band_lit.shape[1]
    _resolve_row(first_row + row, linear, radius, sums[4 * slot * width:4 * (slot + 1) * width],
                 core_differences[slot], band_lit[slot], core_lit[slot], best[slot], dilated[slot], levels,
                 out_linear, out_dilated, out_alone)
    if row + slots < rows:
        sums[4 * slot * width:4 * (slot + 1) * width] = 0.0
        core_differences[slot] = 0.0
        band_lit[slot] = 0
        core_lit[slot] = 0
        best[slot] = -np.inf
        dilated[slot] = defocus[first_row + row + slots]


@numba.njit(cache=True)
def _resolve_row(y, linear, radius, sums, core_differences, band_lit, core_lit, best, dilated, levels,
                 out_linear, out_dilated, out_alone):
    """Row y's result: prefix sums of the core spans, C / W, and Alg. 3's S^d."""
    width = sums.shape[0] // 4
    # Resolve the sparse table: each level hands its maxima to both halves below.
    for level in range(levels - 1, 0, -1):
        size = 1 << (level - 1)
        for x in range(width - size):
            best[level - 1, x] = max(best[level - 1, x], best[level, x])
            best[level - 1, x + size] = max(best[level - 1, x + size], best[level, x])
    running = np.zeros(4)
    lit = 0
    for x in range(width):
        running += core_differences[x]
        lit += core_lit[x]
        total_weight = sums[4 * x] + running[0]
        if total_weight > 0.0:
            for channel in range(3):
                out_linear[y, x, channel] = (sums[4 * x + 1 + channel] + running[1 + channel]) / total_weight
        else:
            # Unreachable for finite float32 defocus (the own weight is >= 0.5 / (r^2 + 0.2)).
            for channel in range(3):
                out_linear[y, x, channel] = linear[y, x, channel]
        out_dilated[y, x] = max(dilated[x], best[0, x])
        # Lit only by itself: a blurred pixel lights itself once, an in-focus one not at all here.
        out_alone[y, x] = lit + band_lit[x] == (1 if radius[y, x] > 0.0 else 0)
