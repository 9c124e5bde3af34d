"""The numba integrator: per pixel, rays over footprint x aperture, front-to-back compositing.

For pixel (i, j) and the layers whose reach contains it (nearest first),
each ray takes a 4D sample point (aperture point via
``renderers.aperture.sample_aperture`` from dimensions 0-1, film offset in
the pixel square from 2-3), meets each layer at its thin-lens hit point,
reads the box texel there, and composites premultiplied RGBA front to back::

    C += T * rgb_k,   T *= 1 - alpha_k,   stop when T == 0 (an opaque texel).

A ray returns (C, 1 - T): premultiplied linear RGB over black, and coverage.
Rays go to ``SPLITS`` split estimates with independent sample scrambling;
the kernel accumulates each split's sums, so that a later round extends
every split (Sobol points ``done/SPLITS .. total/SPLITS`` of each) without
repeating work.

Film integral (``film_integral``, on unless the budget asks for plain rays).
For a fixed aperture point u the film offset x (uniform on the pixel square)
can often be integrated exactly (Rao-Blackwellisation: the estimate keeps
its mean, E_u[E_x[L | u]] = E[L], and loses the film part of its noise). The
ray through the pixel centre meets layer k at c_k; on a fronto-parallel
layer every film point's hit is c_k + (x - centre), a unit square, which
overlaps the 2x2 texels around c_k with bilinear weights. So where, front to
back, every layer's 2x2 block is clear (alpha 0) up to a layer whose block
is opaque (alpha 1), E_x[L | u] is that layer's bilinear value at c_k, and
no film offset is drawn. A tilted layer in front of it or at it bends the
hits away from the unit square: there the ray adds the bilinear value plus
L(x, u) - g(x, u), g the opaque layer's texel at x + (c_k - centre), whose
mean over x is that same bilinear value. The hit is affine in the film
point, p(x) = p(xc) + (x - xc) + K u g.(x - xc) / (1 - K g.u), so where every
layer in front is passed and that lean cannot carry p(x) out of g's texel,
L = g exactly and the ray takes no second solve and reads no texel: it adds
the bilinear value, which is what tracing it gives bit for bit (the bilinear
value plus L - g, the difference taken first, exactly 0 there). Where the
first block that is not clear is partly covered (an edge, a matte), and the
layers in front are passed, the blocks from there to the first opaque one
(at most ``CELL_LAYERS``) are composited exactly over the film square
(``_cell_integral``): each block switches texel at one x and one y split of
the square, so the splits cut it into cells on which every layer shows one
texel, and the mean is the area-weighted sum of the cells' composites; a
tilted layer among them adds L - G at the ray's film point, G the cells'
translate (mean known), as above. Longer chains take plain compositing.

Control variate (``exact``): where one layer alone is visible and
``control[i, j]`` holds a defocus S0, a ray adds ``f - g``, its own texel
minus the texel that the same (x, u) meets on the fronto-parallel layer of
defocus S0 (``p = x + S0 u``). The exact integral of g is added back by the
caller, so the estimate stays unbiased and only the difference is noisy.

Blurred-layer control (``layer_control``): on a pixel with entries every ray
also evaluates ``g = sum_e (w_e c_e - (w R)_e a_e)(x + S_e u)`` over the
entries' layers (c_e the premultiplied texel, a_e its alpha) and adds it to
``control_sums`` (same layout as ``sums``); the caller combines the two per
round (``layer_control.ControlCombiner``).

Work only where asked: a pixel with 1 ray (only in-focus content) traces
the pixel centre through the aperture centre, once; a pixel whose rays can
only see one layer (``sole``, ``planner.sole_visible_layer``) visits only
that layer; the circle never enters the polygon sampler. Each other pixel
visits only the layers its rays can see (``_visible_layers``), decided once
for a whole tile where the tile's pixels must all agree (``_tile_verdicts``);
a tile without rays this call is passed over before it allocates anything.
Per ray, a fronto-parallel layer whose grid the pixel square, moved by the
ray's defocus offset, cannot meet is passed on one compare of the aperture
point against the layer's aperture box (``_aperture_box``), before any
solve or lookup: at large blur a foreground's footprint spans far more than
the layer, and most rays pass most of a pixel's layers that way (they still
count as layer visits).
Tiles run in parallel (``prange``) and each pixel depends only on its own
integers, so the sums are bit-identical for any thread count and tiling.

Latency, not arithmetic, sets a ray's cost: which layer stops a ray, and
whether its block is clear, opaque or mixed, are coin flips that the branch
predictor misses, and each miss restarts the ray's chain from its sample.
So the chain is kept short, with the same IEEE operations on the same
values in the same order (no fast-math, no fused multiply-adds that the
plain expressions do not ask for), which keeps every sum bit for bit what
the straightforward order gives: each ray's sample (aperture and film
point) is drawn one ray ahead, and each pixel's layers are copied once into
slot tables (``_fill_slots``: texel start, grid, block start and plane with
its defocus K (c - d_f) already multiplied out) that a ray indexes by slot,
not through the layer list. A texel or block index that is known to be >= 0
is cast to uint64 before it indexes: numba wraps a signed index (adds the
length where it is negative), a compare and a select on the ray's chain
to every lookup.
"""
import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from renderers.aperture import sample_aperture
from renderers.raytrace.layers import BLOCK_CLEAR, BLOCK_MIXED, BLOCK_OPAQUE, coverage_count, plane_hit, texel_at
from renderers.raytrace.sampling import advance, coordinate, scramble_seeds, seek
from renderers.vector_ir import splat, widened_texel

#: Independent split estimates per pixel (``estimate`` needs more than two).
SPLITS = 3
#: Pixels: a bound on how far two float64 evaluations of one ray-layer hit (``layers.hit_point``
#: and its affine form in the film point) can differ. Hits lie within 2^20 px of the frame and
#: the solve's denominator is >= 0.1, so they agree to ~1e-9 px; a hit that lands closer than
#: this to a texel edge takes the exact solve.
_HIT_ROUNDING = 1e-6


@numba.njit(cache=True, inline="always")
def _fill_slots(row, col, count, pixel_layers, start, grid, plane, block_start, K, focus, slot_start, slot_grid,
                slot_plane, slot_block_start, slot_box):
    """Copy the rows of the pixel's ``count`` layers (``pixel_layers``, nearest first) into its slot tables.

    Slot s holds the s-th listed layer's ``start``, ``grid`` and ``block_start`` rows of
    ``layers.PackedLayers``, laid out like them, and ``slot_plane[s]`` = (a, b, K (c - d_f)), so
    that ``texel_at`` and ``plane_hit`` read them by slot (see the module doc), and
    ``slot_box[s]`` its aperture box (``_aperture_box``).
    """
    for slot in range(count):
        layer = pixel_layers[slot]
        slot_start[slot] = start[layer]
        slot_block_start[slot] = block_start[layer]
        for k in range(4):
            slot_grid[slot, k] = grid[layer, k]
        slot_plane[slot, 0] = plane[layer, 0]
        slot_plane[slot, 1] = plane[layer, 1]
        slot_plane[slot, 2] = K * (plane[layer, 2] - focus)
        if plane[layer, 0] != 0.0 or plane[layer, 1] != 0.0:
            for k in range(2):
                slot_box[slot, 2 * k], slot_box[slot, 2 * k + 1] = -math.inf, math.inf
        else:
            for k, centre in ((0, col + 0.5), (1, row + 0.5)):
                slot_box[slot, 2 * k], slot_box[slot, 2 * k + 1] = _aperture_box(
                    centre, slot_plane[slot, 2], grid[layer, k], grid[layer, 2 + k])


@numba.njit(cache=True, inline="always")
def _aperture_box(centre, defocus, origin, extent):
    """The aperture coordinates u (one axis) outside of which the unit square around the centre ray's
    hit ``centre + defocus u`` on a fronto-parallel layer surely misses its grid ``origin ..
    origin + extent``, as (low, high).

    Outside it, every film point's hit misses the grid too (it lies within 1/2 px of that square's
    middle), so a ray there passes the layer unchanged in both the film integral (a clear block)
    and plain compositing (a transparent texel), whichever it takes: the test reads u alone, which
    a ray knows before any lookup, so a ray that passes most of a pixel's layers (a foreground's
    blurred footprint spans far more than the layer) resolves each of them in one compare instead
    of a chain of solve, floors, bounds and a table read. The bounds are widened by
    ``_HIT_ROUNDING`` px, far beyond the float rounding of the hit, so the skip never disagrees
    with the full test (``tests/test_raytrace_kernel.py`` compares the sums bit for bit).
    """
    near = origin - 0.5 - centre - _HIT_ROUNDING
    far = origin + extent + 0.5 - centre + _HIT_ROUNDING
    if defocus == 0.0:  # the hit is the centre for every u: always or never outside
        return (-math.inf, math.inf) if near <= 0.0 <= far else (math.inf, -math.inf)
    inverse = 1.0 / defocus  # one division per axis; its rounding is far inside the widening
    low, high = near * inverse, far * inverse
    return (low, high) if defocus > 0.0 else (high, low)


@numba.njit(cache=True, inline="always")
def _outside(ux, uy, slot, slot_box):
    """Whether aperture point u lies outside the slot's aperture box (``_aperture_box``)."""
    return ux < slot_box[slot, 0] or ux > slot_box[slot, 1] or uy < slot_box[slot, 2] or uy > slot_box[slot, 3]


@numba.njit(cache=True, inline="always")
def _over(red, green, blue, transmittance, texels, texel):
    """Front-to-back compositing of one premultiplied RGBA texel under the transmittance so far:
    (r, g, b, transmittance) after it."""
    alpha = texels[texel, 3]
    return (red + transmittance * texels[texel, 0], green + transmittance * texels[texel, 1],
            blue + transmittance * texels[texel, 2], transmittance * (1.0 - alpha))


@numba.njit(cache=True, inline="always")
def _trace_ray(x, y, ux, uy, first, count, texels, slot_start, slot_grid, slot_plane, slot_box, K):
    """Composite one ray front to back through the pixel's layers ``first .. count - 1`` (slots of
    ``_fill_slots``; the caller knows the ray passes the ones before unchanged).

    Returns (r, g, b, coverage, layers visited).
    """
    transmittance = 1.0
    red = green = blue = 0.0
    visited = 0
    clear = texels.shape[0] - 1  # the transparent texel after the last layer (``layers.pack_layers``)
    for slot in range(first, count):
        visited += 1
        if _outside(ux, uy, slot, slot_box):
            continue  # every film point misses the layer: the transparent texel, which changes nothing
        px, py = plane_hit(x, y, ux, uy, K, slot_plane[slot, 2], slot_plane[slot, 0], slot_plane[slot, 1])
        texel = texel_at(px, py, slot, slot_start, slot_grid)
        # A miss reads the transparent texel and a clear texel adds 0 and keeps the transmittance
        # (colour is premultiplied: 0 where alpha is 0), bit for bit as skipping them would;
        # not branching on them spares the mispredictions of rays that straddle a matte edge.
        red, green, blue, transmittance = _over(red, green, blue, transmittance, texels,
                                                np.uint64(texel if texel >= 0 else clear))
        # Only at exactly 0: behind a texel of alpha 1 - 6e-8 an HDR highlight of
        # 1e4 still adds 6e-4, which the all-in-focus composite keeps too.
        if transmittance == 0.0:
            break
    return red, green, blue, 1.0 - transmittance, visited


@intrinsic
def _bilinear_rgb(typingctx, texels, top, bottom, wx, wy):
    """The bilinear mean of premultiplied RGB over texels ``top``, ``top + 1`` (weights 1 - wx, wx)
    and ``bottom``, ``bottom + 1``, rows 1 - wy and wy, of C-contiguous (N, 4) float32 ``texels``.

    The sum ``w00 t00 + w01 t01 + w10 t10 + w11 t11`` in float64, left to right, with
    w00 = (1 - wx)(1 - wy), w01 = wx (1 - wy), w10 = (1 - wx) wy, w11 = wx wy: on all four
    channels at once (one 16-byte load and one widening per texel, 4-wide float64 products
    and sums; the alpha lane is dropped), the same operations on the same values per channel
    as the scalar expression, so bit-identical to it (no fused multiply-add: LLVM only fuses
    when told it may).
    """
    if not (isinstance(texels, types.Array) and texels.dtype == types.float32 and texels.ndim == 2
            and texels.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, value=args[0]).data
        top_index, bottom_index, x, y = args[1:]
        one = ir.Constant(ir.DoubleType(), 1.0)
        next_texel = ir.Constant(ir.IntType(64), 1)

        def term(weight, index):  # the weight times the texel's RGBA, widened to float64
            return builder.fmul(splat(builder, weight), widened_texel(builder, data, index))

        x_left, y_top = builder.fsub(one, x), builder.fsub(one, y)
        total = term(builder.fmul(x_left, y_top), top_index)
        top_right, bottom_right = builder.add(top_index, next_texel), builder.add(bottom_index, next_texel)
        total = builder.fadd(total, term(builder.fmul(x, y_top), top_right))
        total = builder.fadd(total, term(builder.fmul(x_left, y), bottom_index))
        total = builder.fadd(total, term(builder.fmul(x, y), bottom_right))
        return context.make_tuple(builder, signature.return_type,
                                  [builder.extract_element(total, ir.Constant(ir.IntType(32), k)) for k in range(3)])
    return types.UniTuple(types.float64, 3)(texels, top, bottom, wx, wy), codegen


@numba.njit(cache=True, inline="always")
def _block_at(px, py, slot, slot_grid, slot_block_start, blocks):
    """The verdict (``layers.block_verdicts``) on the 2x2 texels of the layer in ``slot`` that the unit
    square centred at (px, py) overlaps, with the block's top-left texel (column, row) in the grid and
    its floors (floor(px - 1/2), floor(py - 1/2)) in pixels: ``BLOCK_CLEAR`` where the block lies
    outside the grid."""
    fx, fy = math.floor(px - 0.5), math.floor(py - 0.5)
    col, row = int(fx) - slot_grid[slot, 0], int(fy) - slot_grid[slot, 1]
    width, height = slot_grid[slot, 2], slot_grid[slot, 3]
    if col < -1 or row < -1 or col >= width or row >= height:
        return BLOCK_CLEAR, col, row, fx, fy
    return blocks[np.uint64(slot_block_start[slot] + (row + 1) * (width + 1) + col + 1)], col, row, fx, fy


@numba.njit(cache=True, inline="always")
def _footprint_block(px, py, slot, texels, slot_start, slot_grid, slot_block_start, blocks):
    """The 2x2 box texels of the layer in ``slot`` that the unit square centred at (px, py) overlaps, in one verdict.

    Returns (verdict, r, g, b, top-left texel): ``BLOCK_CLEAR`` if every texel there
    has alpha 0 (or lies outside the grid), ``BLOCK_OPAQUE`` if all four have alpha 1
    (so all four lie inside the grid), with the overlap-weighted (bilinear) mean of
    their premultiplied RGB and the flat index of the block's top-left texel, else
    ``BLOCK_MIXED`` (``layers.block_verdicts``).
    """
    verdict, col, row, fx, fy = _block_at(px, py, slot, slot_grid, slot_block_start, blocks)
    if verdict != BLOCK_OPAQUE:
        return verdict, 0.0, 0.0, 0.0, -1
    t00 = slot_start[slot] + row * slot_grid[slot, 2] + col
    t10 = t00 + slot_grid[slot, 2]
    red, green, blue = _bilinear_rgb(texels, t00, t10, px - 0.5 - fx, py - 0.5 - fy)
    return BLOCK_OPAQUE, red, green, blue, t00


#: The most layers whose blocks ``_cell_integral`` composites exactly over the film square, in
#: (n + 1)^2 cells; a ray with a longer chain of partly covered blocks takes plain compositing.
CELL_LAYERS = 4


@intrinsic
def _texel_sum(typingctx, texels, indices, weights):
    """``sum_k weights[k] * texels[indices[k]]`` (RGBA in float64, k in order) over 8 rows of C-contiguous
    (N, 4) float32 ``texels``: one 16-byte load and widening per texel, 4-wide products and sums, the
    same IEEE operations per channel as the scalar sum (no fused multiply-add)."""
    if not (isinstance(texels, types.Array) and texels.dtype == types.float32 and texels.ndim == 2
            and texels.layout == "C" and isinstance(indices, types.UniTuple) and indices.count == 8
            and indices.dtype == types.int64 and isinstance(weights, types.UniTuple) and weights.count == 8
            and weights.dtype == types.float64):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, value=args[0]).data
        total = None
        for k in range(8):
            weight = splat(builder, builder.extract_value(args[2], k))
            term = builder.fmul(weight, widened_texel(builder, data, builder.extract_value(args[1], k)))
            total = term if total is None else builder.fadd(total, term)
        return context.make_tuple(builder, signature.return_type,
                                  [builder.extract_element(total, ir.Constant(ir.IntType(32), c)) for c in range(4)])
    return types.UniTuple(types.float64, 4)(texels, indices, weights), codegen


@numba.njit(cache=True, inline="always")
def _cell_composite(fx, fy, layers, texels, cell_texel, cell_split):
    """Front-to-back composite at film offset (fx, fy) in [0, 1)^2 of the gathered blocks: layer k
    reads the texel of its 2x2 block right of its x split and below its y split. Returns
    (r, g, b, coverage)."""
    transmittance = 1.0
    red = green = blue = 0.0
    for k in range(layers):
        corner = (1 if fx >= cell_split[k, 0] else 0) + (2 if fy >= cell_split[k, 1] else 0)
        red, green, blue, transmittance = _over(red, green, blue, transmittance, texels,
                                                np.uint64(cell_texel[k, corner]))
        if transmittance == 0.0:
            break
    return red, green, blue, 1.0 - transmittance


@numba.njit(cache=True, inline="always")
def _sorted_splits(layers, cell_split, axis, out):
    """The gathered blocks' splits on one axis, ascending, in ``out[:layers]`` (insertion sort)."""
    for k in range(layers):
        value = cell_split[k, axis]
        j = k
        while j > 0 and out[j - 1] > value:
            out[j] = out[j - 1]
            j -= 1
        out[j] = value


@numba.njit(cache=True, inline="always")
def _cell_sum(layers, texels, cell_texel, cell_split, cell_sorted):
    """The area-weighted sum of the composites of the cells the gathered blocks' splits cut the film
    square into (``_cell_integral``): (r, g, b, coverage)."""
    _sorted_splits(layers, cell_split, 0, cell_sorted[0])
    _sorted_splits(layers, cell_split, 1, cell_sorted[1])
    red = green = blue = cover = 0.0
    x_low = 0.0
    for i in range(layers + 1):
        x_high = cell_sorted[0, i] if i < layers else 1.0
        if x_high > x_low:
            y_low = 0.0
            for j in range(layers + 1):
                y_high = cell_sorted[1, j] if j < layers else 1.0
                if y_high > y_low:
                    area = (x_high - x_low) * (y_high - y_low)
                    r, g, b, c = _cell_composite(0.5 * (x_low + x_high), 0.5 * (y_low + y_high), layers, texels,
                                                 cell_texel, cell_split)
                    red += area * r
                    green += area * g
                    blue += area * b
                    cover += area * c
                    y_low = y_high
            x_low = x_high
    return red, green, blue, cover


@numba.njit(cache=True, inline="always")
def _two_block_sum(texels, cell_texel, cell_split):
    """``_cell_sum`` of two blocks, front F over back B, without the cells: E[F] + E[(1 - F_a) B].

    E[F] is F's bilinear value; E[(1 - F_a) B] weighs B's corner (k, l) by the sum over F's corners
    (i, j) of (1 - F_a[i, j]) times the length of the overlap of F's column i with B's column k
    and of F's row j with B's row l (the cells are products of a column and a row overlap).
    """
    fx, bx, fy, by = cell_split[0, 0], cell_split[1, 0], cell_split[0, 1], cell_split[1, 1]
    # Overlap of F's column i (0: [0, fx), 1: [fx, 1)) with B's column k, and rows alike.
    x00, x01, x10, x11 = min(fx, bx), max(fx - bx, 0.0), max(bx - fx, 0.0), 1.0 - max(fx, bx)
    y00, y01, y10, y11 = min(fy, by), max(fy - by, 0.0), max(by - fy, 0.0), 1.0 - max(fy, by)
    f0, f1, f2, f3 = cell_texel[0, 0], cell_texel[0, 1], cell_texel[0, 2], cell_texel[0, 3]
    t0, t1 = 1.0 - texels[np.uint64(f0), 3], 1.0 - texels[np.uint64(f1), 3]
    t2, t3 = 1.0 - texels[np.uint64(f2), 3], 1.0 - texels[np.uint64(f3), 3]
    # Row j of F through B's column k: x0k t(0, j) + x1k t(1, j).
    top0, top1 = x00 * t0 + x10 * t1, x01 * t0 + x11 * t1
    bottom0, bottom1 = x00 * t2 + x10 * t3, x01 * t2 + x11 * t3
    wx0, wx1, wy0, wy1 = fx, 1.0 - fx, fy, 1.0 - fy
    return _texel_sum(texels, (f0, f1, f2, f3, cell_texel[1, 0], cell_texel[1, 1], cell_texel[1, 2], cell_texel[1, 3]),
                      (wx0 * wy0, wx1 * wy0, wx0 * wy1, wx1 * wy1,
                       y00 * top0 + y10 * bottom0, y00 * top1 + y10 * bottom1,
                       y01 * top0 + y11 * bottom0, y01 * top1 + y11 * bottom1))


@numba.njit(cache=True, inline="always")
def _cell_integral(col, row, x, y, ux, uy, first, count, texels, slot_start, slot_grid, slot_plane,
                   slot_block_start, slot_box, K, blocks, cell_texel, cell_split, cell_sorted):
    """The film integral of one aperture point u through partly covered blocks, from slot ``first``
    on (every slot before it is passed by every film point).

    The centre ray's hit on layer k is c_k; a film offset f in the pixel square meets a
    fronto-parallel layer at c_k + (f - 1/2), so as f moves over the square the layer shows the
    four texels of its 2x2 block, switching at one x and one y split. Over the n gathered blocks
    (front to back, up to the first opaque one) the splits cut the square into at most (n + 1)^2
    cells on which every layer shows one texel, and E_f[L | u] is the area-weighted sum of the
    cells' composites (``_cell_sum``; two blocks: ``_two_block_sum``): exact, whatever the
    blocks' alphas, with no film offset drawn. A tilted layer (met or passed from ``first`` on)
    bends its hits away from the translate: there the cells integrate that translate G exactly
    and the ray adds L(f, u) - G(f, u) at its own film point, whose mean over f is the difference
    of the two integrals, so the estimate stays unbiased; where only the last, opaque block is
    tilted and its lean cannot carry the ray's hit out of the translate's texel, L = G and nothing
    is traced. Returns (r, g, b, coverage, layers visited, done); not done (more than
    ``CELL_LAYERS`` blocks to composite): the caller traces the ray plainly.
    """
    xc, yc = col + 0.5, row + 0.5
    clear = texels.shape[0] - 1
    layers = 0
    visited = 0
    tilted_count, tilted_slot, tilted_opaque = 0, -1, False  # tilted layers from ``first`` on; the last
    tilted_x = tilted_y = 0.0
    for slot in range(first, count):
        visited += 1
        if _outside(ux, uy, slot, slot_box):
            continue
        a, b = slot_plane[slot, 0], slot_plane[slot, 1]
        cx, cy = plane_hit(xc, yc, ux, uy, K, slot_plane[slot, 2], a, b)
        if a != 0.0 or b != 0.0:
            tilted_count += 1
            tilted_slot, tilted_x, tilted_y = slot, cx, cy
        verdict, block_col, block_row, left, top = _block_at(cx, cy, slot, slot_grid, slot_block_start, blocks)
        if verdict == BLOCK_CLEAR:
            continue
        width, height = slot_grid[slot, 2], slot_grid[slot, 3]
        if layers == CELL_LAYERS:
            return 0.0, 0.0, 0.0, 0.0, visited, False
        top_left = slot_start[slot] + block_row * width + block_col
        if 0 <= block_col < width - 1 and 0 <= block_row < height - 1:  # the block lies inside the grid
            cell_texel[layers, 0], cell_texel[layers, 1] = top_left, top_left + 1
            cell_texel[layers, 2], cell_texel[layers, 3] = top_left + width, top_left + width + 1
        else:  # texels outside the grid read the transparent texel
            for corner in range(4):
                texel_col, texel_row = block_col + (corner & 1), block_row + (corner >> 1)
                inside = 0 <= texel_col < width and 0 <= texel_row < height
                cell_texel[layers, corner] = top_left + (corner >> 1) * width + (corner & 1) if inside else clear
        # The film offset f reads the right column where (c - 1/2 - left) + f >= 1.
        cell_split[layers, 0] = 1.0 - (cx - 0.5 - left)
        cell_split[layers, 1] = 1.0 - (cy - 0.5 - top)
        layers += 1
        if verdict == BLOCK_OPAQUE:
            tilted_opaque = tilted_slot == slot
            break
    if layers == 2:
        red, green, blue, cover = _two_block_sum(texels, cell_texel, cell_split)
    else:
        red, green, blue, cover = _cell_sum(layers, texels, cell_texel, cell_split, cell_sorted)
    if tilted_count == 0:
        return red, green, blue, cover, visited, True
    if tilted_count == 1 and tilted_opaque:
        # Every layer in front of the opaque tilted one is a translate: where its lean cannot carry the
        # ray's own hit p(f) = s + u K g.(f - fc) / den out of the translate's texel (by more than the
        # solve's rounding), L = G.
        a, b = slot_plane[tilted_slot, 0], slot_plane[tilted_slot, 1]
        hx, hy = tilted_x - 0.5 + (x - col), tilted_y - 0.5 + (y - row)
        room_x = min(hx - math.floor(hx), math.floor(hx) + 1.0 - hx) - _HIT_ROUNDING
        room_y = min(hy - math.floor(hy), math.floor(hy) + 1.0 - hy) - _HIT_ROUNDING
        den = 1.0 - K * (a * ux + b * uy)
        lean = K * abs(a * (x - xc) + b * (y - yc))
        if abs(ux) * lean < room_x * den and abs(uy) * lean < room_y * den:
            return red, green, blue, cover, visited, True
    r, g, b, c, more = _trace_ray(x, y, ux, uy, first, count, texels, slot_start, slot_grid, slot_plane,
                                  slot_box, K)
    gr, gg, gb, gc = _cell_composite(x - col, y - row, layers, texels, cell_texel, cell_split)
    return red + (r - gr), green + (g - gg), blue + (b - gb), cover + (c - gc), visited + more, True


@numba.njit(cache=True, inline="always")
def _film_integrated_ray(col, row, x, y, ux, uy, count, texels, slot_start, slot_grid, slot_plane,
                         slot_block_start, slot_box, K, blocks, cell_texel, cell_split, cell_sorted):
    """One aperture point u with the film offset integrated out where that is exact (see the module doc).

    (x, y): the ray's film point, read only where the ray needs it. Returns (r, g, b, coverage,
    layers visited).
    """
    xc, yc = col + 0.5, row + 0.5
    tilted = False
    visited = 0
    verdict = BLOCK_CLEAR
    passed = 0  # leading fronto-parallel layers clear under the footprint: every ray passes them
    for slot in range(count):
        visited += 1
        if _outside(ux, uy, slot, slot_box):  # a fronto-parallel layer whose block is clear (outside the grid)
            if not tilted:
                passed = slot + 1
            continue
        a, b = slot_plane[slot, 0], slot_plane[slot, 1]
        tilted = tilted or a != 0.0 or b != 0.0
        cx, cy = plane_hit(xc, yc, ux, uy, K, slot_plane[slot, 2], a, b)
        verdict, red, green, blue, corner = _footprint_block(cx, cy, slot, texels, slot_start, slot_grid,
                                                             slot_block_start, blocks)
        if verdict == BLOCK_CLEAR:
            if not tilted:
                passed = slot + 1
            continue
        if verdict == BLOCK_MIXED:
            if passed == slot:
                r, g, bl, cover, more, done = _cell_integral(col, row, x, y, ux, uy, slot, count, texels, slot_start,
                                                             slot_grid, slot_plane, slot_block_start, slot_box, K,
                                                             blocks, cell_texel, cell_split, cell_sorted)
                if done:
                    return r, g, bl, cover, visited - 1 + more
            break
        if not tilted:
            return red, green, blue, 1.0, visited
        # Control variate g: the layer's texel at x shifted by the centre's hit offset (the
        # layers in front are clear there), whose mean over x is the bilinear value above.
        # Clamped to the 2x2 block, which the shifted unit square lies in up to rounding: one of
        # the block's four texels, indexed from its top-left one (``corner``).
        sx, sy = x + (cx - xc), y + (cy - yc)
        left, top = math.floor(cx - 0.5), math.floor(cy - 0.5)
        tx = min(max(math.floor(sx), left), left + 1)
        ty = min(max(math.floor(sy), top), top + 1)
        if passed == slot:
            # Every layer in front is passed by every film point, and the solve is affine in x: the
            # ray's own hit is p(x) = s + u K g.(x - xc) / den with s = x + (c - xc). Where that lean
            # cannot carry p(x) out of g's texel (by more than the solve's rounding), the ray meets
            # g's texel, opaque, and L - g is that texel minus itself, exactly 0: no second solve and
            # no texel read, the bilinear value as it is (what red + (L - g) below gives).
            den = 1.0 - K * (a * ux + b * uy)
            lean = K * abs(a * (x - xc) + b * (y - yc))
            room_x = min(sx - tx, tx + 1.0 - sx) - _HIT_ROUNDING
            room_y = min(sy - ty, ty + 1.0 - sy) - _HIT_ROUNDING
            if abs(ux) * lean < room_x * den and abs(uy) * lean < room_y * den:
                return red, green, blue, 1.0, visited
        r, g, bl, cover, more = _trace_ray(x, y, ux, uy, passed, count, texels, slot_start, slot_grid,
                                           slot_plane, slot_box, K)
        texel = np.uint64(corner + int(tx - left) + int(ty - top) * slot_grid[slot, 2])
        # The difference first: where the ray met g's texel it is exactly 0, so the shortcut above is
        # this sum bit for bit.
        return (red + (r - texels[texel, 0]), green + (g - texels[texel, 1]), blue + (bl - texels[texel, 2]),
                cover, visited + more)
    if not tilted and verdict == BLOCK_CLEAR:
        return 0.0, 0.0, 0.0, 0.0, visited  # every layer is clear under the footprint: no light
    r, g, bl, cover, more = _trace_ray(x, y, ux, uy, passed, count, texels, slot_start, slot_grid, slot_plane,
                                       slot_box, K)
    return r, g, bl, cover, visited + more


@numba.njit(cache=True, inline="always")
def _sample_single(x, y, ux, uy, texels, slot_start, slot_grid, slot_plane, K, control, out):
    """One ray against the only layer that reaches the pixel (slot 0): a lookup, no compositing.

    With a control defocus S0 (not NaN) it adds texel(hit) - texel(x + S0 u).
    """
    px, py = plane_hit(x, y, ux, uy, K, slot_plane[0, 2], slot_plane[0, 0], slot_plane[0, 1])
    texel = texel_at(px, py, 0, slot_start, slot_grid)
    if control == control:  # not NaN
        other = texel_at(x + control * ux, y + control * uy, 0, slot_start, slot_grid)
        if other == texel:
            return
        if other >= 0:
            for channel in range(4):
                out[channel] -= texels[np.uint64(other), channel]
    if texel >= 0:
        for channel in range(4):
            out[channel] += texels[np.uint64(texel), channel]


@numba.njit(cache=True, inline="always")
def _reaches(row, col, layer, reach):
    """Whether the layer's reach (``planner``) holds pixel (row, col)."""
    return reach[layer, 0] <= col < reach[layer, 2] and reach[layer, 1] <= row < reach[layer, 3]


@numba.njit(cache=True, inline="always")
def _pixel_layers(row, col, first, last, tile_layers, reach, pixel_layers):
    """Fill ``pixel_layers`` with the tile's layers whose reach holds the pixel; return their count."""
    count = 0
    for index in range(first, last):
        layer = tile_layers[index]
        if _reaches(row, col, layer, reach):
            pixel_layers[count] = layer
            count += 1
    return count


#: ``_tile_verdicts`` codes: a layer's culling is decided per pixel, or once for the whole tile.
_PER_PIXEL, _TILE_CLEAR, _TILE_OPAQUE = 0, 1, 2


@numba.njit(cache=True, inline="always")
def _culling_slopes(K, plane, spread, shrink):
    """Per layer the constants of ``_texel_rect``'s radius: K|g| sqrt(1/2) and 1 - K|g| (computed once a call)."""
    for layer in range(len(plane)):
        a, b = plane[layer, 0], plane[layer, 1]
        lean = K * math.sqrt(a * a + b * b)
        spread[layer] = lean * math.sqrt(0.5)
        shrink[layer] = 1.0 - lean


@numba.njit(cache=True, inline="always")
def _texel_rect(row, col, layer, grid, plane, spread, shrink, K, focus):
    """The rectangle of texels (columns lo_c .. hi_c, rows lo_r .. hi_r, inclusive, relative to the
    layer's grid, not clipped to it) that the rays of pixel (row, col) can meet on ``layer``.

    A ray from film point x in the pixel square meets the layer at p with
    |p - x| <= |S(p)| (|u| <= 1), S = K (g.p + c - d_f). With
    |S(p)| <= |S(xc)| + K|g| (|p - x| + |x - xc|) and |x - xc| <= sqrt(1/2),
    |p - x| <= r = (|S(xc)| + K|g| sqrt(1/2)) / (1 - K|g|) (K|g| <= 0.9,
    ``Scene.validate_for``; ``spread`` and ``shrink`` from ``_culling_slopes``):
    p lies in the texel rectangle of columns floor(col - r) .. floor(col + 1 + r),
    rows alike. r is widened by far more than the float rounding of a hit
    (``_HIT_ROUNDING``). On a fronto-parallel layer (g = 0) r is the same
    float for every pixel, so the bounds only grow with col and row.
    """
    a, b = plane[layer, 0], plane[layer, 1]
    centre = K * (a * (col + 0.5) + b * (row + 0.5) + plane[layer, 2] - focus)
    radius = (abs(centre) + spread[layer]) / shrink[layer] * (1.0 + _HIT_ROUNDING) + _HIT_ROUNDING
    x0, y0 = grid[layer, 0], grid[layer, 1]
    return (int(math.floor(col - radius)) - x0, int(math.floor(col + 1 + radius)) - x0,
            int(math.floor(row - radius)) - y0, int(math.floor(row + 1 + radius)) - y0)


@numba.njit(cache=True, inline="always")
def _rect_counts(lo_c, hi_c, lo_r, hi_r, layer, grid, coverage, block_start):
    """How many texels with alpha != 0 and with alpha != 1 the texel rectangle of ``_texel_rect``
    holds, and whether all of it lies inside the layer's grid."""
    width, height = grid[layer, 2], grid[layer, 3]
    inside = lo_c >= 0 and lo_r >= 0 and hi_c < width and hi_r < height
    lo_c, hi_c = max(lo_c, 0), min(hi_c, width - 1)
    lo_r, hi_r = max(lo_r, 0), min(hi_r, height - 1)
    if lo_c > hi_c or lo_r > hi_r:
        return 0, 1, False
    base = block_start[layer]
    return (coverage_count(coverage, base, width, 0, lo_r, hi_r, lo_c, hi_c),
            coverage_count(coverage, base, width, 1, lo_r, hi_r, lo_c, hi_c), inside)


@numba.njit(cache=True, inline="always")
def _tile_verdicts(row0, col0, row1, col1, first, last, tile_layers, grid, plane, spread, shrink, K, focus,
                   coverage, block_start, verdicts):
    """Culling decided once for the tile's pixels rows row0 .. row1, columns col0 .. col1 (inclusive),
    per listed layer (``verdicts[index - first]``).

    A fronto-parallel layer's texel rectangles (``_texel_rect``) all lie in the one spanned by the
    tile's first pixel's lower bounds and its last pixel's upper bounds. Clear on all of it
    (``_TILE_CLEAR``): every pixel would drop it. Inside the grid and opaque on all of it
    (``_TILE_OPAQUE``): every pixel's list would end there. Else, and for a tilted layer,
    ``_PER_PIXEL``. So ``_visible_layers`` gives every pixel the list its own tests give.
    """
    for index in range(first, last):
        layer = tile_layers[index]
        verdicts[index - first] = _PER_PIXEL
        if plane[layer, 0] != 0.0 or plane[layer, 1] != 0.0:
            continue
        lo_c, _, lo_r, _ = _texel_rect(row0, col0, layer, grid, plane, spread, shrink, K, focus)
        _, hi_c, _, hi_r = _texel_rect(row1, col1, layer, grid, plane, spread, shrink, K, focus)
        covered, translucent, inside = _rect_counts(lo_c, hi_c, lo_r, hi_r, layer, grid, coverage, block_start)
        if covered == 0:
            verdicts[index - first] = _TILE_CLEAR
        elif inside and translucent == 0:
            verdicts[index - first] = _TILE_OPAQUE


@numba.njit(cache=True, inline="always")
def _visible_layers(row, col, first, last, tile_layers, verdicts, reach, grid, plane, spread, shrink, K, focus,
                    coverage, block_start, pixel_layers):
    """Fill ``pixel_layers`` with the tile's layers whose reach holds the pixel and that its rays can
    see, nearest first; return their count.

    A fronto-parallel layer clear (alpha 0) on every texel the pixel's rays can
    meet (``_texel_rect``) is dropped: every ray passes it unchanged (it adds
    0 and keeps the transmittance, and the film integral counts it as passed). The
    list ends at a layer opaque (alpha 1) on all of them: every ray stops there.
    Both leave the sums bit for bit as the full list gives them. Where the tile
    decided it (``_tile_verdicts``) the pixel takes that verdict; the tile's last
    listed layer, if tilted, is kept untested (nothing follows it to cut).
    """
    kept = 0
    for index in range(first, last):
        layer = tile_layers[index]
        if not _reaches(row, col, layer, reach):
            continue
        verdict = verdicts[index - first]
        if verdict == _TILE_CLEAR:
            continue
        fronto = plane[layer, 0] == 0.0 and plane[layer, 1] == 0.0
        last_stop = verdict == _TILE_OPAQUE  # every ray stops on this layer
        if verdict == _PER_PIXEL and (fronto or index < last - 1):
            lo_c, hi_c, lo_r, hi_r = _texel_rect(row, col, layer, grid, plane, spread, shrink, K, focus)
            covered, translucent, inside = _rect_counts(lo_c, hi_c, lo_r, hi_r, layer, grid, coverage, block_start)
            # Only a fronto-parallel layer is dropped: the film integral treats a ray differently once
            # a tilted layer is in front of it (``_film_integrated_ray``), even a clear one, and
            # keeping those keeps every sum bit for bit what visiting the dropped layers gives.
            if covered == 0 and fronto:
                continue
            last_stop = inside and translucent == 0
        pixel_layers[kept] = layer
        kept += 1
        if last_stop:
            break
    return kept


@numba.njit(cache=True, inline="always")
def _has_rays(row0, col0, row1, col1, done, total):
    """Whether any pixel of rows row0 .. row1 - 1, columns col0 .. col1 - 1 is given rays."""
    for row in range(row0, row1):
        for col in range(col0, col1):
            if total[row, col] > done[row, col]:
                return True
    return False


@numba.njit(cache=True, parallel=True, error_model="numpy")
def trace_tiles(width, height, tile_size, done, total, reach, tile_start, tile_layers,
                texels, start, grid, plane, K, focus, blades, corners, seed, control, sole, film_integral,
                blocks, block_start, coverage, control_start, control_layer, control_defocus, control_weight,
                control_behind, sums, control_sums, visited):
    """Trace rays ``done .. total`` of every pixel (both (H, W) int64), adding to ``sums``.

    sums: (H, W, SPLITS, 4) float64 per-split totals of (r, g, b, coverage); a
    pixel with ``total == 1`` gets its single exact ray in every split.
    control: (H, W) float64 control-variate defocus, NaN for none. sole: (H, W) int64
    the one layer every ray of the pixel sees (``planner.sole_visible_layer``), < 0 for none.
    film_integral: integrate the film offset out where exact (``_film_integrated_ray``), with
    blocks, block_start from ``layers.PackedLayers``.
    control_start, control_layer, control_defocus, control_weight, control_behind: the blurred-layer control
    variate (``layer_control.LayerControl``; ``control_behind`` its ``behind``): each ray of a pixel with
    entries adds its g to ``control_sums``
    (H, W, SPLITS, 4) float64, laid out like ``sums``.
    visited: (H, W) int64 layer visits, incremented.
    """
    tiles_x = (width + tile_size - 1) // tile_size
    tiles = tiles_x * ((height + tile_size - 1) // tile_size)
    spread, shrink = np.empty(len(plane), np.float64), np.empty(len(plane), np.float64)
    _culling_slopes(K, plane, spread, shrink)
    for tile in numba.prange(tiles):
        row0 = (tile // tiles_x) * tile_size
        col0 = (tile % tiles_x) * tile_size
        row1, col1 = min(row0 + tile_size, height), min(col0 + tile_size, width)
        if not _has_rays(row0, col0, row1, col1, done, total):
            continue  # later rounds give rays to few tiles: the others cost only this scan
        first, last = tile_start[tile], tile_start[tile + 1]
        pixel_layers = np.empty(max(last - first, 1), np.int64)
        verdicts = np.empty(len(pixel_layers), np.int64)
        slot_start, slot_block_start = np.empty(len(pixel_layers), np.int64), np.empty(len(pixel_layers), np.int64)
        slot_grid = np.empty((len(pixel_layers), 4), np.int64)
        slot_plane = np.empty((len(pixel_layers), 3), np.float64)
        slot_box = np.empty((len(pixel_layers), 4), np.float64)
        state = np.zeros(4, np.uint64)
        origin = np.zeros(4, np.uint64)
        ahead = np.zeros(4, np.uint64)
        acc = np.zeros(4, np.float64)
        control_acc = np.zeros(4, np.float64)
        split_seeds = np.empty((SPLITS, 4), np.uint64)
        cell_texel = np.empty((CELL_LAYERS, 4), np.int64)
        cell_split = np.empty((CELL_LAYERS, 2), np.float64)
        cell_sorted = np.empty((2, CELL_LAYERS), np.float64)
        _tile_verdicts(row0, col0, row1 - 1, col1 - 1, first, last, tile_layers, grid, plane, spread, shrink, K,
                       focus, coverage, block_start, verdicts)
        for row in range(row0, row1):
            for col in range(col0, col1):
                if total[row, col] <= done[row, col]:
                    continue
                pixel = row * width + col
                control_first, control_last = control_start[pixel], control_start[pixel + 1]
                # A pixel no layer reaches has no ray to trace, unless its control's g must be sampled.
                if sole[row, col] >= 0:
                    if _pixel_layers(row, col, first, last, tile_layers, reach, pixel_layers) == 0 \
                            and control_first == control_last:
                        continue
                    pixel_layers[0] = sole[row, col]
                    count = 1
                else:
                    count = _visible_layers(row, col, first, last, tile_layers, verdicts, reach, grid, plane, spread,
                                            shrink, K, focus, coverage, block_start, pixel_layers)
                    if count == 0 and control_first == control_last:
                        continue
                _fill_slots(row, col, count, pixel_layers, start, grid, plane, block_start, K, focus, slot_start,
                            slot_grid, slot_plane, slot_block_start, slot_box)
                if total[row, col] == 1:
                    r, g, b, cover, seen = _trace_ray(col + 0.5, row + 0.5, 0.0, 0.0, 0, count, texels, slot_start,
                                                      slot_grid, slot_plane, slot_box, K)
                    visited[row, col] += seen
                    for split in range(SPLITS):
                        sums[row, col, split, 0] += r
                        sums[row, col, split, 1] += g
                        sums[row, col, split, 2] += b
                        sums[row, col, split, 3] += cover
                    continue
                begin, end = done[row, col] // SPLITS, total[row, col] // SPLITS
                offset = control[row, col] if count == 1 else math.nan
                single = count == 1 and offset == offset
                seen = 0
                # The splits' seeds are SPLITS independent hash chains, drawn together so that they
                # overlap in the CPU; the Sobol state at ``begin`` is the same for every split.
                for split in range(SPLITS):
                    split_seeds[split, 0], split_seeds[split, 1], split_seeds[split, 2], split_seeds[split, 3] = \
                        scramble_seeds(seed, row, col, split)
                seek(begin, origin)
                for split in range(SPLITS):
                    seeds = split_seeds[split]
                    state[:] = origin
                    red = green = blue = cover = 0.0
                    acc[:] = 0.0
                    control_acc[:] = 0.0
                    # Aperture on dimensions 0-1, the pair with the best 2D stratification, film point on
                    # 2-3. Each ray's sample is drawn one ray ahead (``ahead`` holds point n + 1 while ray
                    # n runs): its chains (scrambles, division, polynomial) then run before ray n's
                    # data-dependent branches, so a mispredict there does not discard them, and a ray that
                    # needs its film point (most do) does not wait for it. The same operations on the
                    # same values: bit-identical sums.
                    next_ux, next_uy = sample_aperture(coordinate(state, seeds, 0), coordinate(state, seeds, 1),
                                                       blades, corners)
                    next_x, next_y = col + coordinate(state, seeds, 2), row + coordinate(state, seeds, 3)
                    for n in range(begin, end):
                        ux, uy, x, y = next_ux, next_uy, next_x, next_y
                        if n + 1 < end:
                            ahead[:] = state
                            advance(n + 1, ahead)
                            next_ux, next_uy = sample_aperture(coordinate(ahead, seeds, 0),
                                                               coordinate(ahead, seeds, 1), blades, corners)
                            next_x, next_y = col + coordinate(ahead, seeds, 2), row + coordinate(ahead, seeds, 3)
                        if single:
                            _sample_single(x, y, ux, uy, texels, slot_start, slot_grid, slot_plane, K, offset, acc)
                            seen += 1
                            state[:] = ahead
                            continue
                        if film_integral:
                            r, g, b, c, more = _film_integrated_ray(col, row, x, y, ux, uy, count, texels,
                                                                    slot_start, slot_grid, slot_plane,
                                                                    slot_block_start, slot_box, K, blocks,
                                                                    cell_texel, cell_split, cell_sorted)
                        else:
                            r, g, b, c, more = _trace_ray(x, y, ux, uy, 0, count, texels, slot_start, slot_grid,
                                                          slot_plane, slot_box, K)
                        for entry in range(control_first, control_last):
                            defocus = control_defocus[entry]
                            texel = texel_at(x + defocus * ux, y + defocus * uy, control_layer[entry], start, grid)
                            if texel >= 0:
                                weight, at = control_weight[entry], np.uint64(texel)
                                alpha = texels[at, 3]
                                for channel in range(4):
                                    control_acc[channel] += weight * texels[at, channel] \
                                        - control_behind[entry, channel] * alpha
                        red += r
                        green += g
                        blue += b
                        cover += c
                        seen += more
                        state[:] = ahead
                    sums[row, col, split, 0] += red + acc[0]
                    sums[row, col, split, 1] += green + acc[1]
                    sums[row, col, split, 2] += blue + acc[2]
                    sums[row, col, split, 3] += cover + acc[3]
                    if control_first < control_last:
                        for channel in range(4):
                            control_sums[row, col, split, channel] += control_acc[channel]
                visited[row, col] += seen


@numba.njit(cache=True, parallel=True)
def centre_rays(width, height, tile_size, reach, tile_start, tile_layers, texels, start, grid, plane,
                K, focus, composite, visible_blur):
    """The pre-pass: per pixel, the ray through the pixel centre and the aperture centre.

    That ray meets every layer at the pixel centre, so ``composite`` (H, W, 4)
    receives the all-in-focus composite there (exact for box texels).
    ``visible_blur`` (H, W) gets the largest |S_k| at the centre over the
    layers that contribute to it (T alpha_k > 0).
    """
    tiles_x = (width + tile_size - 1) // tile_size
    tiles = tiles_x * ((height + tile_size - 1) // tile_size)
    for tile in numba.prange(tiles):
        first, last = tile_start[tile], tile_start[tile + 1]
        pixel_layers = np.empty(max(last - first, 1), np.int64)
        row0 = (tile // tiles_x) * tile_size
        col0 = (tile % tiles_x) * tile_size
        for row in range(row0, min(row0 + tile_size, height)):
            for col in range(col0, min(col0 + tile_size, width)):
                count = _pixel_layers(row, col, first, last, tile_layers, reach, pixel_layers)
                x, y = col + 0.5, row + 0.5
                transmittance = 1.0
                blur = 0.0
                for slot in range(count):
                    layer = pixel_layers[slot]
                    texel = texel_at(x, y, layer, start, grid)
                    if texel < 0 or texels[texel, 3] == 0.0:
                        continue
                    defocus = abs(K * (plane[layer, 0] * x + plane[layer, 1] * y + plane[layer, 2] - focus))
                    blur = max(blur, defocus)
                    for channel in range(3):
                        composite[row, col, channel] += transmittance * texels[texel, channel]
                    transmittance *= 1.0 - texels[texel, 3]
                    if transmittance == 0.0:
                        break
                composite[row, col, 3] = 1.0 - transmittance
                visible_blur[row, col] = blur
