"""Layers packed for numba kernels, and the thin-lens ray-layer hit.

Shared by the ray tracer and the grid baseline so that both solve exactly
the same geometry.

Thin lens (docs/conventions.md): a ray from film point x through unit
aperture point u meets layer k at the image point ``p`` with
``p = x + K (d_k(p) - d_f) u``, all in pixels. For a layer with disparity
plane ``d(p) = g.p + c`` (``g = (a, b)``) that is the 2x2 system
``(I - K u g^T) p = x + K (c - d_f) u``; by Sherman-Morrison

    p = q + K u (g.q) / (1 - K g.u),    q = x + K (c - d_f) u.

The denominator is >= 1 - K|g| >= 0.1 because ``Scene.validate_for``
refuses ``K|g| > 0.9``, so the solve never divides by ~0. A fronto-parallel
layer (g = 0) is the closed form ``p = q``.

Packing trims every layer to the bounding box of its texels with alpha > 0
(a matted foreground's transparent margin can never change a ray), so the
planner's reach, and with it culling and sample budgets, follow the visible
content. A layer with no coverage packs as an empty grid.

Texture lookup is box reconstruction: the texel containing p (nearest, no
filtering), transparent outside the grid, exactly as the conventions say.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from renderers.scene import Scene


@dataclass(frozen=True, eq=False)
class PackedLayers:
    """All layers of a scene in flat arrays, nearest first.

    texels: (sum of h*w + 1, 4) float32 premultiplied linear RGBA, row-major per layer, then one
        transparent texel (0, 0, 0, 0) that a kernel reads for a ray that misses every grid.
    start: (L,) int64 index of each layer's first texel.
    grid: (L, 4) int64 rows (x0, y0, w, h) in pixels of the trimmed grid (w = h = 0: empty).
    plane: (L, 3) float64 rows (a, b, c) of ``d = a x + b y + c``.
    blocks: (sum of (h+1)*(w+1),) uint8 verdict on each 2x2 texel block (``block_verdicts``).
    block_start: (L,) int64 index of each layer's first block.
    coverage: (sum of (h+1)*(w+1), 2) int32 summed-area tables of each layer's texels with
        alpha != 0 and with alpha != 1 (``coverage_tables``), laid out like ``blocks``, so
        ``block_start`` indexes them too.
    brightest: (L,) float64 each layer's largest linear RGB channel of any texel (0 where empty).
    scene: the scene packed (by reference): packing does not depend on the lens, so a scene's
        variants can share one packing, and ``render`` can tell it belongs to the scene it renders.
    """

    texels: np.ndarray
    start: np.ndarray
    grid: np.ndarray
    plane: np.ndarray
    blocks: np.ndarray
    block_start: np.ndarray
    coverage: np.ndarray
    brightest: np.ndarray
    scene: Scene

    @property
    def count(self) -> int:
        return len(self.start)


@numba.njit(cache=True)
def _covered_box(rgba):
    """(row0, row1, col0, col1), inclusive, of the texels of an (h, w, 4) grid with alpha > 0; row1 < row0
    where there is none. Each row is scanned from both ends to its first covered texel only."""
    height, width = rgba.shape[0], rgba.shape[1]
    row0, row1, col0, col1 = height, -1, width, -1
    for row in range(height):
        first = 0
        while first < width and not rgba[row, first, 3] > 0.0:
            first += 1
        if first == width:
            continue
        last = width - 1
        while not rgba[row, last, 3] > 0.0:
            last -= 1
        row0, row1 = min(row0, row), row
        col0, col1 = min(col0, first), max(col1, last)
    return row0, row1, col0, col1


def _visible_texels(layer) -> tuple[np.ndarray, int, int]:
    """The layer's texels cropped to where alpha > 0, and the crop's image offset."""
    row0, row1, col0, col1 = _covered_box(layer.rgba)
    if row1 < row0:
        return layer.rgba[:0, :0], layer.offset[0], layer.offset[1]
    crop = layer.rgba[row0:row1 + 1, col0:col1 + 1]
    return crop, layer.offset[0] + int(col0), layer.offset[1] + int(row0)


#: ``block_verdicts`` codes.
BLOCK_CLEAR, BLOCK_OPAQUE, BLOCK_MIXED = 0, 1, 2


@numba.njit(cache=True)
def block_verdicts(alpha, out):
    """Fill ``out`` (h+1, w+1) uint8 with the verdicts on the 2x2 blocks of an (h, w) alpha grid,
    transparent outside.

    Entry [r + 1, c + 1] judges texels rows r, r+1 x columns c, c+1 (r, c from -1):
    ``BLOCK_CLEAR`` if all four have alpha 0, ``BLOCK_OPAQUE`` if all four have
    alpha 1, else ``BLOCK_MIXED``. The film-integrated rays of ``kernel`` read one
    byte instead of four alphas.
    """
    height, width = alpha.shape
    for r in range(height + 1):
        # Column c - 1's two texels (rows r - 1 and r) carried over from the last step: two reads a block.
        left_clear, left_opaque = True, False  # column -1: outside, transparent
        for c in range(width + 1):
            clear, opaque = True, False  # column w: outside
            if c < width:
                top = alpha[r - 1, c] if r >= 1 else 0.0
                bottom = alpha[r, c] if r < height else 0.0
                clear, opaque = top == 0.0 and bottom == 0.0, top == 1.0 and bottom == 1.0
            out[r, c] = (BLOCK_CLEAR if left_clear and clear else
                         BLOCK_OPAQUE if left_opaque and opaque else BLOCK_MIXED)
            left_clear, left_opaque = clear, opaque


@numba.njit(cache=True)
def coverage_tables(texels, start, grid, block_start, size):
    """(size, 2) int32: per layer, the (h+1, w+1) summed-area tables of alpha != 0 and alpha != 1.

    Entry [r, c] of layer k's tables counts texels of rows < r and columns < c
    (row-major from ``block_start[k]``), so any texel rectangle's count is four
    reads: the kernel's per-pixel test of what a pixel's rays can meet.
    """
    tables = np.zeros((size, 2), np.int32)
    for layer in range(len(start)):
        width, height = grid[layer, 2], grid[layer, 3]
        base = block_start[layer]
        for row in range(height):
            covered = translucent = 0  # this row's running counts of alpha != 0 and alpha != 1
            above, here = base + row * (width + 1), base + (row + 1) * (width + 1)
            for col in range(width):
                alpha = texels[start[layer] + row * width + col, 3]
                covered += alpha != 0.0
                translucent += alpha != 1.0
                tables[here + col + 1, 0] = tables[above + col + 1, 0] + covered
                tables[here + col + 1, 1] = tables[above + col + 1, 1] + translucent
    return tables


@numba.njit(cache=True, inline="always")
def coverage_count(coverage, base, width, which, row0, row1, col0, col1):
    """How many texels of the inclusive rectangle [row0, row1] x [col0, col1] of a layer of ``width``
    columns, whose tables start at ``base`` (``block_start``), have alpha != 0 (``which`` 0) or
    alpha != 1 (``which`` 1), from ``coverage_tables``: four reads."""
    stride = width + 1
    top, bottom = base + row0 * stride, base + (row1 + 1) * stride
    return (coverage[bottom + col1 + 1, which] - coverage[top + col1 + 1, which]
            - coverage[bottom + col0, which] + coverage[top + col0, which])


def pack_layers(scene: Scene) -> PackedLayers:
    """``scene``'s layers in the flat arrays of ``PackedLayers``, each trimmed to its texels with alpha > 0."""
    count = len(scene.layers)
    start = np.zeros(count, np.int64)
    grid = np.zeros((count, 4), np.int64)
    plane = np.zeros((count, 3), np.float64)
    block_start = np.zeros(count, np.int64)
    brightest = np.zeros(count, np.float64)
    crops = []
    offset = blocks_size = 0
    for index, layer in enumerate(scene.layers):
        crop, x0, y0 = _visible_texels(layer)
        crops.append(crop)
        start[index], block_start[index] = offset, blocks_size
        grid[index] = (x0, y0, crop.shape[1], crop.shape[0])
        plane[index] = layer.disparity_plane
        brightest[index] = crop[..., :3].max(initial=0.0)
        offset += crop.shape[0] * crop.shape[1]
        blocks_size += (crop.shape[0] + 1) * (crop.shape[1] + 1)
    texels = np.empty((offset + 1, 4), np.float32)
    texels[offset] = 0.0  # transparent, for rays that miss
    blocks = np.empty(blocks_size + 1, np.uint8)
    blocks[blocks_size] = BLOCK_CLEAR
    for index, crop in enumerate(crops):
        height, width = crop.shape[:2]
        texels[start[index]:start[index] + height * width].reshape(height, width, 4)[...] = crop
        block_verdicts(crop[..., 3], blocks[block_start[index]:block_start[index] + (height + 1) * (width + 1)]
                       .reshape(height + 1, width + 1))
    return PackedLayers(texels=texels, start=start, grid=grid, plane=plane, blocks=blocks, block_start=block_start,
                        coverage=coverage_tables(texels, start, grid, block_start, len(blocks)),
                        brightest=brightest, scene=scene)


@numba.njit(cache=True, inline="always")
def hit_point(x, y, ux, uy, K, focus, a, b, c):
    """Where the ray (film point (x, y), aperture point (ux, uy)) meets the layer plane."""
    return plane_hit(x, y, ux, uy, K, K * (c - focus), a, b)


@numba.njit(cache=True, inline="always")
def plane_hit(x, y, ux, uy, K, defocus, a, b):
    """``hit_point`` with the layer's ``defocus = K (c - d_f)`` given (a kernel computes it once per
    pixel and layer): the same operations on the same values."""
    qx = x + defocus * ux
    qy = y + defocus * uy
    if a == 0.0 and b == 0.0:
        return qx, qy
    scale = K * (a * qx + b * qy) / (1.0 - K * (a * ux + b * uy))
    return qx + scale * ux, qy + scale * uy


@numba.njit(cache=True, inline="always")
def texel_at(px, py, layer, start, grid):
    """Flat texel index of the box texel containing (px, py), or -1 outside the grid."""
    col = math.floor(px) - grid[layer, 0]
    row = math.floor(py) - grid[layer, 1]
    width = grid[layer, 2]
    if col < 0 or row < 0 or col >= width or row >= grid[layer, 3]:
        return -1
    return start[layer] + row * width + col
