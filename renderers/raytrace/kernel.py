"""The numba integrator: per pixel, rays over footprint x aperture, front-to-back compositing.

For pixel (i, j) and the layers whose reach contains it (nearest first),
each ray takes a 4D sample point (film offset in the pixel square, aperture
point via ``renderers.aperture.sample_aperture``), meets each layer at its
thin-lens hit point, reads the box texel there, and composites
premultiplied RGBA front to back::

    C += T * rgb_k,   T *= 1 - alpha_k,   stop when T == 0 (an opaque texel).

A ray returns (C, 1 - T): premultiplied linear RGB over black, and coverage.
Rays go to ``SPLITS`` split estimates with independent sample scrambling;
the kernel accumulates each split's sums, so that a later round extends
every split (Sobol points ``done/SPLITS .. total/SPLITS`` of each) without
repeating work.

Control variate (``exact``): where one layer alone reaches the pixel and
``control[i, j]`` holds a defocus S0, a ray adds ``f - g``, its own texel
minus the texel that the same (x, u) meets on the fronto-parallel layer of
defocus S0 (``p = x + S0 u``). The exact integral of g is added back by the
caller, so the estimate stays unbiased and only the difference is noisy.

Work only where asked: a pixel with 1 ray (only in-focus content) traces
the pixel centre through the aperture centre, once; a pixel that one layer
reaches skips compositing; the circle never enters the polygon sampler.
Tiles run in parallel (``prange``) and each pixel depends only on its own
integers, so the sums are bit-identical for any thread count and tiling.
"""
import math

import numba
import numpy as np

from renderers.aperture import sample_aperture
from renderers.raytrace.layers import hit_point, texel_at
from renderers.raytrace.sampling import advance, coordinate, scramble_seeds, seek

#: Independent split estimates per pixel (``estimate`` needs more than two).
SPLITS = 4


@numba.njit(cache=True, inline="always")
def _trace_ray(x, y, ux, uy, pixel_layers, count, texels, start, grid, plane, K, focus, out):
    """Composite one ray front to back through ``count`` layers; adds (r, g, b, coverage) to out.

    Returns the number of layers the ray visited.
    """
    transmittance = 1.0
    visited = 0
    for slot in range(count):
        layer = pixel_layers[slot]
        visited += 1
        px, py = hit_point(x, y, ux, uy, K, focus, plane[layer, 0], plane[layer, 1], plane[layer, 2])
        texel = texel_at(px, py, layer, start, grid)
        if texel < 0:
            continue
        alpha = texels[texel, 3]
        if alpha == 0.0:
            continue
        out[0] += transmittance * texels[texel, 0]
        out[1] += transmittance * texels[texel, 1]
        out[2] += transmittance * texels[texel, 2]
        transmittance *= 1.0 - alpha
        # Only at exactly 0: behind a texel of alpha 1 - 6e-8 an HDR highlight of
        # 1e4 still adds 6e-4, which the all-in-focus composite keeps too.
        if transmittance == 0.0:
            break
    out[3] += 1.0 - transmittance
    return visited


@numba.njit(cache=True, inline="always")
def _sample_single(x, y, ux, uy, layer, texels, start, grid, plane, K, focus, control, out):
    """One ray against the only layer that reaches the pixel: a lookup, no compositing.

    With a control defocus S0 (not NaN) it adds texel(hit) - texel(x + S0 u).
    """
    px, py = hit_point(x, y, ux, uy, K, focus, plane[layer, 0], plane[layer, 1], plane[layer, 2])
    texel = texel_at(px, py, layer, start, grid)
    if control == control:  # not NaN
        other = texel_at(x + control * ux, y + control * uy, layer, start, grid)
        if other == texel:
            return
        if other >= 0:
            for channel in range(4):
                out[channel] -= texels[other, channel]
    if texel >= 0:
        for channel in range(4):
            out[channel] += texels[texel, channel]


@numba.njit(cache=True, inline="always")
def _pixel_layers(row, col, first, last, tile_layers, reach, pixel_layers):
    """Fill ``pixel_layers`` with the tile's layers whose reach holds the pixel; return their count."""
    count = 0
    for index in range(first, last):
        layer = tile_layers[index]
        if reach[layer, 0] <= col < reach[layer, 2] and reach[layer, 1] <= row < reach[layer, 3]:
            pixel_layers[count] = layer
            count += 1
    return count


@numba.njit(cache=True, parallel=True)
def trace_tiles(width, height, tile_size, done, total, reach, tile_start, tile_layers,
                texels, start, grid, plane, K, focus, blades, corners, seed, control, sums, visited):
    """Trace rays ``done .. total`` of every pixel (both (H, W) int64), adding to ``sums``.

    sums: (H, W, SPLITS, 4) float64 per-split totals of (r, g, b, coverage); a
    pixel with ``total == 1`` gets its single exact ray in every split.
    control: (H, W) float64 control-variate defocus, NaN for none. visited:
    (H, W) int64 layer visits, incremented.
    """
    tiles_x = (width + tile_size - 1) // tile_size
    tiles = tiles_x * ((height + tile_size - 1) // tile_size)
    for tile in numba.prange(tiles):
        first, last = tile_start[tile], tile_start[tile + 1]
        pixel_layers = np.empty(max(last - first, 1), np.int64)
        state = np.zeros(4, np.uint64)
        row0 = (tile // tiles_x) * tile_size
        col0 = (tile % tiles_x) * tile_size
        for row in range(row0, min(row0 + tile_size, height)):
            for col in range(col0, min(col0 + tile_size, width)):
                if total[row, col] <= done[row, col]:
                    continue
                count = _pixel_layers(row, col, first, last, tile_layers, reach, pixel_layers)
                if count == 0:
                    continue
                if total[row, col] == 1:
                    acc = sums[row, col, 0]
                    visited[row, col] += _trace_ray(col + 0.5, row + 0.5, 0.0, 0.0, pixel_layers, count,
                                                    texels, start, grid, plane, K, focus, acc)
                    for split in range(1, SPLITS):
                        sums[row, col, split, :] = acc
                    continue
                begin, end = done[row, col] // SPLITS, total[row, col] // SPLITS
                offset = control[row, col] if count == 1 else math.nan
                for split in range(SPLITS):
                    seeds = scramble_seeds(seed, row, col, split)
                    acc = sums[row, col, split]
                    seek(begin, state)
                    for n in range(begin, end):
                        if n > begin:
                            advance(n, state)
                        x = col + coordinate(state, seeds, 0)
                        y = row + coordinate(state, seeds, 1)
                        ux, uy = sample_aperture(coordinate(state, seeds, 2), coordinate(state, seeds, 3),
                                                 blades, corners)
                        if count == 1:
                            _sample_single(x, y, ux, uy, pixel_layers[0], texels, start, grid, plane,
                                           K, focus, offset, acc)
                            visited[row, col] += 1
                        else:
                            visited[row, col] += _trace_ray(x, y, ux, uy, pixel_layers, count, texels,
                                                            start, grid, plane, K, focus, acc)


@numba.njit(cache=True, parallel=True)
def centre_rays(width, height, tile_size, reach, tile_start, tile_layers, texels, start, grid, plane,
                K, focus, composite, visible_blur, sole_layer):
    """The pre-pass: per pixel, the ray through the pixel centre and the aperture centre.

    That ray meets every layer at the pixel centre, so ``composite`` (H, W, 4)
    receives the all-in-focus composite there (exact for box texels).
    ``visible_blur`` (H, W) gets the largest |S_k| at the centre over the
    layers that contribute to it (T alpha_k > 0), ``sole_layer`` (H, W) the
    index of the only reaching layer, -1 for none, -2 for several.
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
                sole_layer[row, col] = -1 if count == 0 else (pixel_layers[0] if count == 1 else -2)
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
