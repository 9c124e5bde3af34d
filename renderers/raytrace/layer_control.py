"""The blurred-layer control variate: each fronto-parallel layer's footprint integral, weighted by the
visibility the blurred alpha of the layers in front predicts.

A ray (x, u) of pixel i composites ``L(x, u) = sum_k V_k(x, u) c_k(p_k)``, with ``c_k`` layer k's
premultiplied linear RGBA box texel at the ray's hit ``p_k = x + S_k u`` (S_k its defocus, px, > 0 in
front) and ``V_k`` the ray's transmittance through the layers in front of k (nearest first;
docs/conventions.md). The control is

    g(x, u) = sum_k w_k c_k(x + S_k u),        E[g] = sum_k w_k B_k(i),

over the pixel's fronto-parallel layers, with ``B_k(i)`` ``exact``'s closed form: the layer's texels
weighted by the pixel square convolved with the aperture scaled by ``S_k`` (here one FFT correlation per
layer for the whole frame, numpy's: deterministic, any blur). The weights are the visibility layer k
would have if the layers in front hid it independently of where a ray crosses the aperture,

    w_k = prod_{j < k} (1 - A_j(i)),        A_j = the alpha of B_j,

so that ``L - g = sum_k c_k(p_k) (V_k - w_k)`` vanishes where every ray sees the same layers (the texture
of a blurred foreground, seen whole) and is left where an occluder's edge sweeps across the aperture.
The pixel's estimate is ``L - beta g + beta E[g]`` per channel, beta chosen per round from the
neighbours (``ControlCombiner``); for any beta its own rays do not set, it is unbiased. Layers behind a
predicted visibility below ``MIN_WEIGHT`` are left out of g and E[g] alike.

The planner gives it to every blurred pixel that ``exact``'s single-layer forms do not serve. Tilted
layers stay out: taken with ``exact``'s S0 and rule for them, they added variance (over the 8 variants
of default-recipe scenes 0 and 2 at 512 px, 1.12x the rays with tilted layers alone in the control,
0.79x with fronto-parallel ones alone).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from renderers.raytrace.exact import footprint_weights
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
#: Side of the window whose other pixels set a pixel's coefficient (as ``estimate`` pools).
WINDOW = 5


@dataclass(frozen=True, eq=False)
class LayerControl:
    """Per pixel (row-major CSR over ``start``) the layers of its control, nearest first: layer (int64),
    defocus (float64 S, px) and weight (float64 w); offset (H, W, 4) float64 the control's mean E[g]
    (linear premultiplied RGBA)."""

    start: np.ndarray
    layer: np.ndarray
    defocus: np.ndarray
    weight: np.ndarray
    offset: np.ndarray

    @staticmethod
    def empty(height: int, width: int) -> "LayerControl":
        return LayerControl(np.zeros(height * width + 1, np.int64), np.zeros(0, np.int64), np.zeros(0),
                            np.zeros(0), np.zeros((height, width, 4)))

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


def blurred_layer(layers: PackedLayers, k: int, defocus: float, blades: int, corners: np.ndarray,
                  width: int, height: int):
    """B_k (``exact``'s footprint integral at ``defocus``) over the frame pixels it can be non-zero at:
    ((row0, col0), (h, w, 4) float64 linear premultiplied RGBA), or None where that is no pixel."""
    x0, y0, w, h = (int(v) for v in layers.grid[k])
    weights = footprint_weights(defocus, blades, corners)
    radius = weights.shape[0] // 2
    col0, row0 = max(x0 - radius, 0), max(y0 - radius, 0)
    col1, row1 = min(x0 + w + radius, width), min(y0 + h + radius, height)
    if w == 0 or col0 >= col1 or row0 >= row1:
        return None
    texels = layers.texels[layers.start[k]:layers.start[k] + w * h].reshape(h, w, 4)
    # The output rectangle padded by the table's radius; canvas (r, c) is frame (row0 - R + r, col0 - R + c).
    canvas = np.zeros((4, row1 - row0 + 2 * radius, col1 - col0 + 2 * radius))
    top, left = y0 - (row0 - radius), x0 - (col0 - radius)
    r_lo, c_lo = max(top, 0), max(left, 0)
    r_hi, c_hi = min(top + h, canvas.shape[1]), min(left + w, canvas.shape[2])
    canvas[:, r_lo:r_hi, c_lo:c_hi] = np.moveaxis(texels[r_lo - top:r_hi - top, c_lo - left:c_hi - left], -1, 0)
    return (row0, col0), _fft_correlate(canvas, weights)


@numba.njit(cache=True)
def _entries(maps, map_start, map_box, map_layer, map_defocus, candidate, min_weight):
    """The CSR of ``LayerControl`` from the layers' blurred maps (flat (N, 4) ``maps``, map m at
    ``map_start[m]`` covering rows/cols ``map_box[m]`` = (row0, col0, h, w), nearest layer first), in two
    passes: count, then fill."""
    height, width = candidate.shape
    start = np.zeros(height * width + 1, np.int64)
    layer, defocus, weight = np.empty(0, np.int64), np.empty(0), np.empty(0)
    offset = np.zeros((height, width, 4))
    for fill in (False, True):
        if fill:
            for p in range(height * width):
                start[p + 1] += start[p]
            layer, defocus, weight = np.empty(start[-1], np.int64), np.empty(start[-1]), np.empty(start[-1])
        for row in range(height):
            for col in range(width):
                if not candidate[row, col]:
                    continue
                pixel = row * width + col
                n, visible = start[pixel], 1.0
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
                    if fill:
                        layer[n], defocus[n], weight[n] = map_layer[m], map_defocus[m], visible
                        for channel in range(4):
                            offset[row, col, channel] += visible * maps[at, channel]
                        n += 1
                    else:
                        start[pixel + 1] += 1
                    visible *= 1.0 - min(max(alpha, 0.0), 1.0)
    return start, layer, defocus, weight, offset


def layer_control(layers: PackedLayers, K: float, focus: float, blades: int, corners: np.ndarray,
                  candidate: np.ndarray) -> LayerControl:
    """The control of every ``candidate`` (H, W) pixel (see the module docstring)."""
    height, width = candidate.shape
    maps, boxes, layer_of, defocus_of = [], [], [], []
    for k in range(layers.count):
        a, b, c = layers.plane[k]
        defocus = K * (c - focus)
        if a != 0.0 or b != 0.0 or not MIN_BLUR <= abs(defocus) <= MAX_BLUR:
            continue
        blurred = blurred_layer(layers, k, defocus, blades, corners, width, height)
        if blurred is None:
            continue
        (row0, col0), values = blurred
        maps.append(np.ascontiguousarray(values).reshape(-1, 4))
        boxes.append((row0, col0, values.shape[0], values.shape[1]))
        layer_of.append(k)
        defocus_of.append(defocus)
    if not maps:
        return LayerControl.empty(height, width)
    map_start = np.cumsum([0] + [len(m) for m in maps[:-1]]).astype(np.int64)
    start, layer, defocus, weight, offset = _entries(
        np.concatenate(maps), map_start, np.array(boxes, np.int64), np.array(layer_of, np.int64),
        np.array(defocus_of, np.float64), candidate, MIN_WEIGHT)
    return LayerControl(start, layer, defocus, weight, offset)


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
