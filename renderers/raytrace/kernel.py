"""The numba integrator: per pixel, rays over footprint x aperture, front-to-back compositing.

For pixel (i, j) and the layers whose reach contains it (nearest first),
each ray takes a 4D sample point (film offset in the pixel square, aperture
point via ``renderers.aperture.sample_aperture``), meets each layer at its
thin-lens hit point, reads the box texel there, and composites
premultiplied RGBA front to back::

    C += T * rgb_k,   T *= 1 - alpha_k,   stop when T == 0 (an opaque texel).

A ray returns (C, 1 - T): premultiplied linear RGB over black, and coverage.
Rays split into two halves with independent sample scrambling; the kernel
accumulates each half's sums, so that a later pass can extend both halves
(Sobol points ``done/2 .. total/2`` of each) without repeating work.

Work only where asked: a pixel with 1 ray (only in-focus content) traces
the pixel centre through the aperture centre, once; a pixel that one layer
reaches skips compositing; the circle never enters the polygon sampler.
Tiles run in parallel (``prange``) and each pixel depends only on its own
integers, so the sums are bit-identical for any thread count and tiling.
"""
import numba
import numpy as np

from renderers.aperture import sample_aperture
from renderers.raytrace.layers import hit_point, texel_at
from renderers.raytrace.sampling import advance, coordinate, scramble_seeds, seek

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
def _sample_single(x, y, ux, uy, layer, texels, start, grid, plane, K, focus, out):
    """One ray against the only layer that reaches the pixel: a lookup, no compositing."""
    px, py = hit_point(x, y, ux, uy, K, focus, plane[layer, 0], plane[layer, 1], plane[layer, 2])
    texel = texel_at(px, py, layer, start, grid)
    if texel >= 0:
        for channel in range(4):
            out[channel] += texels[texel, channel]


@numba.njit(cache=True, parallel=True)
def trace_tiles(width, height, tile_size, done, total, reach, tile_start, tile_layers,
                texels, start, grid, plane, K, focus, blades, rotation, seed, sums, visited):
    """Trace rays ``done .. total`` of every pixel (both (H, W) int32), adding to ``sums``.

    sums: (H, W, 2, 4) float64 per-half totals of (r, g, b, coverage); a pixel
    with ``total == 1`` gets its single exact ray in both halves. visited:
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
                count = 0
                for index in range(first, last):
                    layer = tile_layers[index]
                    if reach[layer, 0] <= col < reach[layer, 2] and reach[layer, 1] <= row < reach[layer, 3]:
                        pixel_layers[count] = layer
                        count += 1
                if count == 0:
                    continue
                if total[row, col] == 1:
                    acc = sums[row, col, 0]
                    visited[row, col] += _trace_ray(col + 0.5, row + 0.5, 0.0, 0.0, pixel_layers, count,
                                                    texels, start, grid, plane, K, focus, acc)
                    sums[row, col, 1, :] = acc
                    continue
                begin, end = done[row, col] // 2, total[row, col] // 2
                for half in range(2):
                    seeds = scramble_seeds(seed, row, col, half)
                    acc = sums[row, col, half]
                    seek(begin, state)
                    for n in range(begin, end):
                        if n > begin:
                            advance(n, state)
                        x = col + coordinate(state, seeds, 0)
                        y = row + coordinate(state, seeds, 1)
                        ux, uy = sample_aperture(coordinate(state, seeds, 2), coordinate(state, seeds, 3),
                                                 blades, rotation)
                        if count == 1:
                            _sample_single(x, y, ux, uy, pixel_layers[0], texels, start, grid, plane,
                                           K, focus, acc)
                            visited[row, col] += 1
                        else:
                            visited[row, col] += _trace_ray(x, y, ux, uy, pixel_layers, count, texels,
                                                            start, grid, plane, K, focus, acc)
