"""The blurred-layer control variate: the first-order expansion of the composite about the blurred layers.

A ray (x, u) of pixel i composites ``L(x, u) = sum_k V_k(x, u) c_k(p_k)``, with ``c_k`` layer k's
premultiplied linear RGBA box texel at the ray's hit ``p_k`` (S_k its defocus, px, > 0 in front),
``a_k`` its alpha and ``V_k = prod_{j < k} (1 - a_j(p_j))`` the ray's transmittance through the layers in
front of k (nearest first; docs/conventions.md). Each lookup's mean over the pixel's rays is ``exact``'s
closed form where the layer is fronto-parallel, ``p_k = x + S_k u``: ``B_k(i)``, the layer's texels
weighted by the pixel square convolved with the aperture scaled by ``S_k`` (here one FFT correlation per
layer for the whole frame, numpy's: deterministic, any blur), and ``A_k``, the alpha of B_k. L is
multilinear in the lookups; its expansion to first order about their means is the control

    g(x, u) = sum_k w_k (c_k(x + S_k u) - R_k a_k(x + S_k u)),    E[g] = sum_k w_k (B_k - R_k A_k),

    w_k = prod_{j < k} (1 - A_j),    R_k = sum_{m > k} B_m prod_{k < j < m} (1 - A_j),

w_k the visibility the blurred alpha in front predicts and R_k the blurred layers behind k composited:
what a ray that passes k's matte sees. The first term takes out the texture of a blurred foreground seen
whole; the second the edge of an occluder sweeping across the aperture over what lies behind it (a matte's
edge over the highlights behind it, exactly where both are flat). Any w and R keep E[g] exact, so layers
that are not sampled enter them through stand-ins (``approximate_blurred_layer``), and a layer behind a
visibility below ``MIN_WEIGHT`` through neither.

Which layers are sampled. Fronto-parallel ones of MIN_BLUR <= |S| <= MAX_BLUR; and at pixels where a
tilted layer's centre defocus S lies in (``exact.CONTROL_MAX_BLUR``, TILTED_MAX_BLUR] and
``exact.control_lean`` <= ``exact.CONTROL_MAX_LEAN`` (the single-layer control's rule beyond near focus),
the tilted layer through its fronto-parallel stand-in of defocus S0 = ``exact.control_defocus``: the
lookup is at x + S0 u, its mean ``exact.add_exact_values`` at S0 (a ray's true hit stays within the lean
of it). Nearer focus its texture varies little under the footprint and its lookups saved no rays.

The pixel's estimate is ``L - beta g + beta E[g]`` per channel, beta chosen per round from the
neighbours (``ControlCombiner``); for any beta its own rays do not set, it is unbiased. The planner gives
the control to every blurred pixel that ``exact``'s single-layer forms do not serve.

Measured (rays per pixel to the 45 dB target, summed over the 16 variants of default-recipe scenes 0-3 at
512 px; every variant at >= 45.37 dB against an independent reference at 54 dB): the first term alone
724, with the second 673, with tilted layers of |S| <= 16 px 631 (<= 4: 675, <= 8: 673, <= 32: 631);
with the pilot of 0.01 (``budget.DEFAULT_QUALITY``) 611, and without the tilted entries of |S| <= 4 608.
One coefficient per group (fronto-parallel, tilted: a 2x2 least-squares fit per window) instead of one
for both: 627, not worth its memory.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from renderers.raytrace.exact import (CONTROL_MAX_BLUR, CONTROL_MAX_LEAN, add_exact_values, control_defocus,
                                      control_lean, footprint_weights)
from renderers.raytrace.kernel import SPLITS
from renderers.raytrace.layers import PackedLayers

#: Smallest |S| (px) of a layer in the control. Below it a layer's texture varies little under the
#: footprint (and ``kernel``'s film integral takes the pixel square out), so the control saves few rays for
#: its FFT, weight table and per-ray lookups: over the 16 variants of default-recipe scenes 0-3 at 512 px
#: (one thread), with every layer in it 0.794x the rays and 1.004x the CPU of none, with |S| >= 8 0.799x
#: and 0.936x, with |S| >= 16 0.874x and 0.935x.
MIN_BLUR = 8.0
#: Largest |S| (px) of a layer in the control (its FFT grows as (2 |S|)^2; beyond, such layers are rare).
MAX_BLUR = 256.0
#: Layers behind a predicted visibility below this stay out of a pixel's control.
MIN_WEIGHT = 1.0 / 256.0
#: Blurred alpha at or below this is no coverage (an FFT leaves ~1e-17 where there is none).
MIN_COVERAGE = 1e-9
#: Largest |S| (px) at the pixel centre of a tilted layer in the control (at its fronto-parallel stand-in of
#: defocus ``exact.control_defocus``, beyond ``exact.CONTROL_MAX_BLUR`` and where ``exact.control_lean``
#: allows).
TILTED_MAX_BLUR = 16.0
#: Kinds of layer in ``_entries``.
NOT_SAMPLED, FRONTO, TILTED = 0, 1, 2
#: Side of the window whose other pixels set a pixel's coefficient (as ``estimate`` pools).
WINDOW = 5


@dataclass(frozen=True, eq=False)
class LayerControl:
    """Per pixel (row-major CSR over ``start``) the layers of its control, nearest first: layer (int64),
    defocus (float64: S, or a tilted layer's S0; px), weight (float64 w) and behind ((N, 4) float64 w R,
    linear premultiplied RGBA); offset (H, W, 4) float64 the control's mean E[g] (linear premultiplied
    RGBA)."""

    start: np.ndarray
    layer: np.ndarray
    defocus: np.ndarray
    weight: np.ndarray
    behind: np.ndarray
    offset: np.ndarray

    @staticmethod
    def empty(height: int, width: int) -> "LayerControl":
        return LayerControl(np.zeros(height * width + 1, np.int64), np.zeros(0, np.int64), np.zeros(0),
                            np.zeros(0), np.zeros((0, 4)), np.zeros((height, width, 4)))

    @property
    def pixels(self) -> int:
        """How many pixels take the control."""
        return int(np.count_nonzero(np.diff(self.start)))


def _fft_correlate(canvas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``out[y, x, ch] = sum_d weights[dy + R, dx + R] canvas[ch, y + R + dy, x + R + dx]`` for a (4, h, w)
    canvas and a (2R + 1)^2 table: (h - 2R, w - 2R, 4), the correlation where the table lies inside the
    canvas, by real FFT (cyclic, and its wrap-around never reaches these outputs)."""
    height, width = canvas.shape[1:]
    radius = weights.shape[0] // 2
    shape = (cv2.getOptimalDFTSize(height), cv2.getOptimalDFTSize(width))  # the least 2^a 3^b 5^c
    kernel = np.fft.rfft2(weights[::-1, ::-1], shape)
    full = np.fft.irfft2(np.fft.rfft2(canvas, shape) * kernel, shape)
    return np.moveaxis(full[:, 2 * radius:height, 2 * radius:width], 0, -1)


def _canvas(layers: PackedLayers, k: int, radius: int, width: int, height: int):
    """Layer k's premultiplied texels on a (4, h + 2R, w + 2R) canvas whose inner (h, w) are the frame pixels
    within ``radius`` of the layer: ((row0, col0) of that rectangle, canvas), or None where it is empty;
    canvas (r, c) is frame (row0 - R + r, col0 - R + c)."""
    x0, y0, w, h = (int(v) for v in layers.grid[k])
    col0, row0 = max(x0 - radius, 0), max(y0 - radius, 0)
    col1, row1 = min(x0 + w + radius, width), min(y0 + h + radius, height)
    if w == 0 or col0 >= col1 or row0 >= row1:
        return None
    texels = layers.texels[layers.start[k]:layers.start[k] + w * h].reshape(h, w, 4)
    canvas = np.zeros((4, row1 - row0 + 2 * radius, col1 - col0 + 2 * radius))
    top, left = y0 - (row0 - radius), x0 - (col0 - radius)
    r_lo, c_lo = max(top, 0), max(left, 0)
    r_hi, c_hi = min(top + h, canvas.shape[1]), min(left + w, canvas.shape[2])
    canvas[:, r_lo:r_hi, c_lo:c_hi] = np.moveaxis(texels[r_lo - top:r_hi - top, c_lo - left:c_hi - left], -1, 0)
    return (row0, col0), canvas


def blurred_layer(layers: PackedLayers, k: int, defocus: float, blades: int, corners: np.ndarray,
                  width: int, height: int):
    """B_k (``exact``'s footprint integral at ``defocus``) over the frame pixels it can be non-zero at:
    ((row0, col0), (h, w, 4) float64 linear premultiplied RGBA), or None where that is no pixel."""
    weights = footprint_weights(defocus, blades, corners)
    placed = _canvas(layers, k, weights.shape[0] // 2, width, height)
    if placed is None:
        return None
    corner, canvas = placed
    return corner, _fft_correlate(canvas, weights)


def approximate_blurred_layer(layers: PackedLayers, k: int, defocus: float, width: int, height: int):
    """A box-filtered stand-in for B_k at ``defocus`` (the box of the aperture disc's area), as
    ``blurred_layer`` returns it: for w and R (module docstring), where any value keeps E[g] exact."""
    side = 2 * round(0.5 * math.sqrt(math.pi) * abs(defocus)) + 1
    radius = side // 2
    placed = _canvas(layers, k, radius, width, height)
    if placed is None:
        return None
    corner, canvas = placed
    inner = [cv2.boxFilter(plane, -1, (side, side), borderType=cv2.BORDER_CONSTANT)[radius:plane.shape[0] - radius,
                                                                                   radius:plane.shape[1] - radius]
             for plane in canvas]
    return corner, np.stack(inner, axis=-1)


@numba.njit(cache=True)
def _entries(maps, map_start, map_box, map_layer, map_defocus, map_sampled, map_plane, K, focus, tilted_max_blur,
             candidate, min_weight):
    """The CSR of ``LayerControl`` from the layers' blurred maps (flat (N, 4) ``maps``, map m at
    ``map_start[m]`` covering rows/cols ``map_box[m]`` = (row0, col0, h, w), nearest layer first), in two
    passes: count, then fill. ``map_sampled[m]``: FRONTO (an entry of defocus ``map_defocus[m]`` wherever
    its map covers), TILTED (an entry at S0 where the module docstring's rule allows, for the layer of
    plane ``map_plane[m]``; its mean is ``_add_tilted_means``'s) or NOT_SAMPLED (in w and R only)."""
    height, width = candidate.shape
    start = np.zeros(height * width + 1, np.int64)
    layer, defocus, weight = np.empty(0, np.int64), np.empty(0), np.empty(0)
    behind_weight = np.empty((0, 4))
    offset = np.zeros((height, width, 4))
    met_at, met_entry = np.empty(len(map_layer), np.int64), np.empty(len(map_layer), np.int64)
    m_of = np.empty(len(map_layer), np.int64)
    behind = np.zeros(4)
    for fill in (False, True):
        if fill:
            for p in range(height * width):
                start[p + 1] += start[p]
            layer, defocus, weight = np.empty(start[-1], np.int64), np.empty(start[-1]), np.empty(start[-1])
            behind_weight = np.empty((start[-1], 4))
        for row in range(height):
            for col in range(width):
                if not candidate[row, col]:
                    continue
                pixel = row * width + col
                n, visible, met = start[pixel], 1.0, 0
                for m in range(len(map_layer)):
                    r, c = row - map_box[m, 0], col - map_box[m, 1]
                    if r < 0 or c < 0 or r >= map_box[m, 2] or c >= map_box[m, 3]:
                        continue
                    at = map_start[m] + r * map_box[m, 3] + c
                    alpha = maps[at, 3]
                    if not alpha > MIN_COVERAGE:
                        continue
                    if visible < min_weight:
                        break  # visibility only falls: every later layer is below it too
                    met_at[met], met_entry[met], m_of[met] = at, -1, m
                    value = map_defocus[m]
                    take = map_sampled[m] == FRONTO
                    if map_sampled[m] == TILTED:
                        a, b, c = map_plane[m, 0], map_plane[m, 1], map_plane[m, 2]
                        centre = K * (a * (col + 0.5) + b * (row + 0.5) + c - focus)
                        value = control_defocus(centre)
                        take = CONTROL_MAX_BLUR < abs(centre) <= tilted_max_blur \
                            and control_lean(centre, value, K * math.hypot(a, b)) <= CONTROL_MAX_LEAN
                    if take:
                        if fill:
                            layer[n], defocus[n], weight[n] = map_layer[m], value, visible
                            met_entry[met] = n
                            n += 1
                        else:
                            start[pixel + 1] += 1
                    met += 1
                    visible *= 1.0 - min(max(alpha, 0.0), 1.0)
                if not fill:
                    continue
                # Back to front: the radiance behind each entry, the blurred layers behind it composited.
                behind[:] = 0.0
                for t in range(met - 1, -1, -1):
                    at, e = met_at[t], met_entry[t]
                    if e >= 0:
                        for channel in range(4):
                            behind_weight[e, channel] = weight[e] * behind[channel]
                        if map_sampled[m_of[t]] == FRONTO:  # tilted layers' exact part: ``_add_tilted_means``
                            for channel in range(4):
                                offset[row, col, channel] += weight[e] * (maps[at, channel]
                                                                          - behind[channel] * maps[at, 3])
                    clear = 1.0 - min(max(maps[at, 3], 0.0), 1.0)
                    for channel in range(4):
                        behind[channel] = maps[at, channel] + clear * behind[channel]
    return start, layer, defocus, weight, behind_weight, offset


def layer_control(layers: PackedLayers, K: float, focus: float, blades: int, corners: np.ndarray,
                  candidate: np.ndarray) -> LayerControl:
    """The control of every ``candidate`` (H, W) pixel (see the module docstring)."""
    height, width = candidate.shape
    if not candidate.any():  # no pixel to serve: no map to blur
        return LayerControl.empty(height, width)
    maps, boxes, layer_of, defocus_of, sampled, planes = [], [], [], [], [], []
    for k in range(layers.count):
        a, b, c = layers.plane[k]
        fronto = a == 0.0 and b == 0.0
        defocus = K * (a * 0.5 * width + b * 0.5 * height + c - focus)
        if fronto and MIN_BLUR <= abs(defocus) <= MAX_BLUR:
            blurred = blurred_layer(layers, k, defocus, blades, corners, width, height)
        else:
            blurred = approximate_blurred_layer(layers, k, min(abs(defocus), MAX_BLUR), width, height)
        if blurred is None:
            continue
        (row0, col0), values = blurred
        maps.append(np.ascontiguousarray(values).reshape(-1, 4))
        boxes.append((row0, col0, values.shape[0], values.shape[1]))
        layer_of.append(k)
        defocus_of.append(defocus)
        sampled.append(FRONTO if fronto and MIN_BLUR <= abs(defocus) <= MAX_BLUR else
                       NOT_SAMPLED if fronto else TILTED)
        planes.append(layers.plane[k])
    if not any(sampled):
        return LayerControl.empty(height, width)
    map_start = np.cumsum([0] + [len(m) for m in maps[:-1]]).astype(np.int64)
    start, layer, defocus, weight, behind, offset = _entries(
        np.concatenate(maps), map_start, np.array(boxes, np.int64), np.array(layer_of, np.int64),
        np.array(defocus_of, np.float64), np.array(sampled, np.int64), np.array(planes, np.float64), K, focus,
        TILTED_MAX_BLUR, candidate, MIN_WEIGHT)
    _add_tilted_means(layers, start, layer, defocus, weight, behind, blades, corners, offset)
    return LayerControl(start, layer, defocus, weight, behind, offset)


@numba.njit(cache=True)
def _tilted_entries(start, layer, plane, width):
    """The entries of tilted layers and their pixels' rows and columns (int64 each)."""
    count = 0
    for entry in range(len(layer)):
        count += plane[layer[entry], 0] != 0.0 or plane[layer[entry], 1] != 0.0
    entries, rows, cols = np.empty(count, np.int64), np.empty(count, np.int64), np.empty(count, np.int64)
    n = 0
    for pixel in range(len(start) - 1):
        for entry in range(start[pixel], start[pixel + 1]):
            if plane[layer[entry], 0] != 0.0 or plane[layer[entry], 1] != 0.0:
                entries[n], rows[n], cols[n] = entry, pixel // width, pixel % width
                n += 1
    return entries, rows, cols


@numba.njit(cache=True)
def _add_terms(entries, rows, cols, means, weight, behind, offset):
    """offset[pixel] += w means[pixel] - (w R) alpha(means[pixel]) for the listed entries."""
    for n in range(len(entries)):
        row, col, entry = rows[n], cols[n], entries[n]
        for channel in range(4):
            offset[row, col, channel] += weight[entry] * means[row, col, channel] \
                - behind[entry, channel] * means[row, col, 3]


def _add_tilted_means(layers, start, layer, defocus, weight, behind, blades, corners, offset):
    """E[w (c - R alpha)] of the tilted layers' entries, each at its fronto-parallel stand-in of defocus S0
    (``exact.add_exact_values``), added to ``offset``."""
    height, width = offset.shape[:2]
    entries, rows, cols = _tilted_entries(start, layer, layers.plane, width)
    for k in np.unique(layer[entries]):
        mine = layer[entries] == k
        means = np.zeros((height, width, 4))
        add_exact_values(rows[mine], cols[mine], defocus[entries[mine]], layer[entries[mine]], layers, blades,
                         corners, means)
        _add_terms(entries[mine], rows[mine], cols[mine], means, weight, behind, offset)


@numba.njit(cache=True)
def _moments(sums, control_sums, rays, has_control, pixels, moments):
    """For the listed (flat) pixels with a control and rays: moments[pixel] = n x (per channel, the sum
    over splits of dL dg, then of dg dg), dL and dg the split means' deviations from their mean, n the
    pixel's rays (per-ray scale)."""
    width = rays.shape[1]
    for p in pixels:
        row, col = p // width, p % width
        if not has_control[row, col] or rays[row, col] < SPLITS:
            continue
        per_split = float(rays[row, col] // SPLITS)
        for channel in range(4):
            light_mean = control_mean = 0.0
            for split in range(SPLITS):
                light_mean += sums[row, col, split, channel]
                control_mean += control_sums[row, col, split, channel]
            light_mean /= SPLITS
            control_mean /= SPLITS
            cross = square = 0.0
            for split in range(SPLITS):
                light = (sums[row, col, split, channel] - light_mean) / per_split
                control = (control_sums[row, col, split, channel] - control_mean) / per_split
                cross += light * control
                square += control * control
            moments[row, col, channel] = rays[row, col] * cross
            moments[row, col, 4 + channel] = rays[row, col] * square


@numba.njit(cache=True)
def _pool(moments, pixels, pooled):
    """pooled[pixel] = sum of moments over the other pixels of its WINDOW x WINDOW window, for the listed
    pixels (``cv2.boxFilter`` minus the own where most pixels need it)."""
    height, width = moments.shape[:2]
    half = WINDOW // 2
    for p in pixels:
        row, col = p // width, p % width
        pooled[row, col] = 0.0
        for r in range(max(row - half, 0), min(row + half + 1, height)):
            for c in range(max(col - half, 0), min(col + half + 1, width)):
                if r != row or c != col:
                    for k in range(8):
                        pooled[row, col, k] += moments[r, c, k]


@numba.njit(cache=True)
def _combine(sums, control_sums, pooled, has_control, rays, exact_offset, control_offset, pixels, beta,
             combined_sums, offset, changed):
    """For the listed (flat) pixels: beta from the pooled moments, then the pixel's sums
    ``sums - beta control_sums`` and exact part ``exact_offset + beta control_offset``; ``changed`` set
    where beta changed. A pixel with fewer than SPLITS rays keeps beta 0 (the kernel samples g only on a
    pixel's split rays, and every blurred pixel has them)."""
    width = has_control.shape[1]
    for p in pixels:
        row, col = p // width, p % width
        if has_control[row, col] and rays[row, col] >= SPLITS:
            for channel in range(4):
                value = 0.0
                if pooled[row, col, 4 + channel] > 0.0:
                    value = min(max(pooled[row, col, channel] / pooled[row, col, 4 + channel], 0.0), 1.0)
                if value != beta[row, col, channel]:
                    beta[row, col, channel] = value
                    changed[row, col] = True
        for channel in range(4):
            b = beta[row, col, channel]
            for split in range(SPLITS):
                combined_sums[row, col, split, channel] = sums[row, col, split, channel] \
                    - b * control_sums[row, col, split, channel]
            offset[row, col, channel] = exact_offset[row, col, channel] + b * control_offset[row, col, channel]


class ControlCombiner:
    """Per round, the coefficient beta of each pixel's blurred-layer control and the sums and exact part
    that the estimate and the image are made of: ``L - beta g`` per split and ``exact + beta E[g]``.

    beta, per channel, is Cov(L, g) / Var(g) of the per-ray values as the split means of the *other*
    controlled pixels of the pixel's WINDOW x WINDOW window show them (n Cov and n Var of their split
    means, summed), clipped to [0, 1], and 0 where they show none: the pixel's own rays never set it, so
    its estimate stays unbiased and its jackknife is not selected low (as ``estimate`` allocates). Where
    the control does not help (an edge between layers of similar colour: L is smooth there, g's terms
    are not) beta falls to 0.

    ``sums`` and ``offset`` are the arrays the estimate reads (``sums`` is the rays' own where no pixel
    has a control; ``offset`` starts as the exact part, beta 0); ``update`` rewrites them where rays or
    beta changed.
    """

    def __init__(self, control: LayerControl, exact_offset: np.ndarray, sums: np.ndarray):
        height, width = exact_offset.shape[:2]
        self._control = control
        self._exact = exact_offset
        self._has_control = np.diff(control.start).reshape(height, width) > 0
        self._active = bool(self._has_control.any())
        self.offset = exact_offset.copy()
        self.control_sums = np.zeros_like(sums) if self._active else None
        self.sums = np.zeros_like(sums) if self._active else sums
        self.beta = np.zeros((height, width, 4))
        self._moments = np.zeros((height, width, 8))
        self._pooled = np.zeros((height, width, 8))

    def update(self, sums: np.ndarray, rays: np.ndarray, changed: np.ndarray) -> np.ndarray:
        """After the pixels ``changed`` (H, W) got rays: the pixels whose estimate is to be redone (those and
        the ones whose beta moved)."""
        if not self._active:
            return changed
        _moments(sums, self.control_sums, rays, self._has_control, np.flatnonzero(changed), self._moments)
        near = cv2.dilate(changed.view(np.uint8), np.ones((WINDOW, WINDOW), np.uint8)).view(np.bool_)
        pixels = np.flatnonzero(near)
        if 4 * len(pixels) > near.size:
            self._pooled[...] = cv2.boxFilter(self._moments, -1, (WINDOW, WINDOW), normalize=False,
                                              borderType=cv2.BORDER_CONSTANT) - self._moments
        else:
            _pool(self._moments, pixels, self._pooled)
        redo = changed.copy()
        _combine(sums, self.control_sums, self._pooled, self._has_control, rays, self._exact, self._control.offset,
                 pixels, self.beta, self.sums, self.offset, redo)
        return redo
