"""RGBA planes as MPIB's tracer reads them: packed for numba, with MPIB's bilinear lookup.

MPIB (Peng et al., ECCV 2022) stores each layer as a frame-sized RGBA image
whose disparity is a plane (its Eq. 7; here ``Layer.disparity_plane``,
``d = a x + b y + c``), layers nearest first. Its tracer addresses texels
by their centres: texel (row, col) of a layer sits at
``(x0 + col + 0.5, y0 + row + 0.5)`` in this project's image coordinates
(pixel (i, j) covers [j, j+1) x [i, i+1)), and a ray reads the layer where
it meets the plane by bilinear interpolation of the four texel centres
around that point. Restated from MPIB's kernel, with (x, y) the hit point
in texel-centre units of the layer (``x = px - x0 - 0.5``):

* the lookup exists only for ``0 <= x < w`` and ``0 <= y < h`` (so half a
  texel is lost at the left and top edges, and the last half texel at the
  right and bottom edges repeats the edge texel: MPIB clamps the second
  index, not the weights);
* ``x1 = floor(x)``, ``x2 = x1 + 1``, ``x2' = min(x2, w - 1)`` (same in y);
* alpha = bilinear of the texels' alpha with weights ``(x2 - x)``,
  ``(x - x1)``, ``(y2 - y)``, ``(y - y1)``;
* colour = bilinear of alpha x colour with the same weights, i.e. the
  bilinear of this project's premultiplied texels.

A layer packs whole (``mpib``) or cropped to a rectangle of its grid
(``grid_fair`` drops transparent margins); a crop changes no lookup if it
keeps one transparent texel around the covered ones, because bilinear
weights then see alpha 0 on both sides of the crop's edge.

References: J. Peng, J. Zhang, X. Luo, H. Lu, K. Xian, Z. Cao, "MPIB: An
MPI-Based Bokeh Rendering Framework for Realistic Partial Occlusion
Effects", ECCV 2022 (public ``bokeh_generator.py``, ``kernel_Render_updateOutput``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from renderers.scene import Scene


@dataclass(frozen=True, eq=False)
class PackedPlanes:
    """All layers of a scene in flat arrays, nearest first.

    texels: (sum of h*w, 4) float32 premultiplied linear RGBA, row-major per layer.
    start: (L,) int64 index of each layer's first texel.
    grid: (L, 4) int64 rows (x0, y0, w, h): the packed rectangle's top-left texel corner in
        image pixels and its size (w = h = 0: nothing packed, every lookup misses).
    plane: (L, 3) float64 rows (a, b, c) of ``d = a x + b y + c`` (image pixels).
    """

    texels: np.ndarray
    start: np.ndarray
    grid: np.ndarray
    plane: np.ndarray


def pack_planes(scene: Scene, crops=None) -> PackedPlanes:
    """Pack every layer, or the rectangle ``crops[k] = (row0, row1, col0, col1)`` of layer k's grid."""
    count = len(scene.layers)
    start = np.zeros(count, np.int64)
    grid = np.zeros((count, 4), np.int64)
    plane = np.zeros((count, 3), np.float64)
    pieces, offset = [], 0
    for index, layer in enumerate(scene.layers):
        row0, row1, col0, col1 = (0, layer.height, 0, layer.width) if crops is None else crops[index]
        piece = layer.rgba[row0:row1, col0:col1]
        pieces.append(piece)
        start[index] = offset
        grid[index] = (layer.offset[0] + col0, layer.offset[1] + row0, piece.shape[1], piece.shape[0])
        plane[index] = layer.disparity_plane
        offset += piece.shape[0] * piece.shape[1]
    texels = np.zeros((max(offset, 1), 4), np.float32)
    for index, piece in enumerate(pieces):
        texels[start[index]:start[index] + piece.size // 4] = piece.reshape(-1, 4)
    return PackedPlanes(texels=texels, start=start, grid=grid, plane=plane)


@numba.njit(cache=True, inline="always")
def bilinear_lookup(px, py, layer, texels, start, grid):
    """MPIB's bilinear read of ``layer`` at image point (px, py).

    Returns (r, g, b, alpha): premultiplied colour and alpha, or alpha = -1
    where MPIB's bounds test fails (no lookup at all).
    """
    width = grid[layer, 2]
    height = grid[layer, 3]
    x = px - grid[layer, 0] - 0.5
    y = py - grid[layer, 1] - 0.5
    if not (0.0 <= y < height and 0.0 <= x < width):
        return 0.0, 0.0, 0.0, -1.0
    x1 = int(x)
    y1 = int(y)
    x2 = x1 + 1
    y2 = y1 + 1
    x2c = min(x2, width - 1)
    y2c = min(y2, height - 1)
    wx1 = x2 - x  # weight of column x1
    wx2 = x - x1  # weight of column x2
    wy1 = y2 - y
    wy2 = y - y1
    top = start[layer] + y1 * width
    bottom = start[layer] + y2c * width
    t11, t12, t21, t22 = top + x1, top + x2c, bottom + x1, bottom + x2c
    alpha = wy1 * (wx1 * texels[t11, 3] + wx2 * texels[t12, 3]) + wy2 * (wx1 * texels[t21, 3] + wx2 * texels[t22, 3])
    r = wy1 * (wx1 * texels[t11, 0] + wx2 * texels[t12, 0]) + wy2 * (wx1 * texels[t21, 0] + wx2 * texels[t22, 0])
    g = wy1 * (wx1 * texels[t11, 1] + wx2 * texels[t12, 1]) + wy2 * (wx1 * texels[t21, 1] + wx2 * texels[t22, 1])
    b = wy1 * (wx1 * texels[t11, 2] + wx2 * texels[t12, 2]) + wy2 * (wx1 * texels[t21, 2] + wx2 * texels[t22, 2])
    return r, g, b, alpha
