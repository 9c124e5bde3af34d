"""All-in-focus composite of a layered scene (Sec. 3, step ii).

Layers are composited with the premultiplied *over* operator, evaluated at
each pixel of the frame. Texels are squares aligned with pixels (integer
layer offsets, box reconstruction), so the texel a pixel sees is constant
over the pixel's footprint and this composite is exactly what the thin-lens
ray tracer returns with every layer in focus.

Outputs, all (height, width):

* ``linear``: premultiplied linear RGB (float32, >= 0, HDR allowed). Where the
  layers do not cover a pixel completely, the remainder is black. It is
  accumulated in float64 in the ray tracer's order and rounded once, so an
  in-focus ray trace (which composites each ray in float64) equals it bit for bit.
* ``alpha``: total coverage ``1 - prod(1 - alpha_k)`` in [0, 1].
* ``disparity``: normalised disparity in [0, 1] (float32) of the layer that
  contributes most to the pixel (largest front-to-back weight
  ``alpha_k * prod_{j<k}(1 - alpha_j)``), evaluated at the pixel centre.
  Where no layer covers the pixel it is 0 (infinitely far).
* ``layer_id``: index of that layer in ``scene.layers`` (int32), -1 where
  nothing covers the pixel.
* ``coverage``: that layer's front-to-back weight in [0, 1] (float32).

Each layer is composited by one compiled pass over its intersection with the
frame (``_over_layer``), with the same float64 expressions, in the same
order, as the array form ``color += T c; T *= 1 - a``, so the result does not
depend on how it is evaluated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from renderers.scene import Scene


@dataclass(frozen=True, eq=False)
class Composite:
    linear: np.ndarray
    alpha: np.ndarray
    disparity: np.ndarray
    layer_id: np.ndarray
    coverage: np.ndarray


def composite_all_in_focus(scene: Scene) -> Composite:
    """Front-to-back over-composite of ``scene.layers`` on the frame grid."""
    height, width = scene.height, scene.width
    color = np.zeros((height, width, 3), np.float64)
    transmittance = np.ones((height, width), np.float64)
    disparity = np.zeros((height, width), np.float32)
    layer_id = np.full((height, width), -1, np.int32)
    coverage = np.zeros((height, width), np.float32)
    for index, layer in enumerate(scene.layers):
        x0, y0, x1, y1 = layer.bounds
        # The layer's intersection with the frame, in frame and layer indices.
        fx0, fy0, fx1, fy1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if fx0 >= fx1 or fy0 >= fy1:
            continue
        a, b, c = layer.disparity_plane
        _over_layer(layer.rgba[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0], fx0, fy0, index, a, b, c,
                    color, transmittance, disparity, layer_id, coverage)
    alpha = np.clip(1.0 - transmittance, 0.0, 1.0).astype(np.float32)
    return Composite(linear=color.astype(np.float32), alpha=alpha, disparity=disparity,
                     layer_id=layer_id, coverage=coverage)


@numba.njit(cache=True)
def _over_layer(texels, fx0, fy0, index, a, b, c, color, transmittance, disparity, layer_id, coverage):
    """Composite one layer's texels (float32 RGBA, frame pixels from (fx0, fy0)) under what is in front.

    Per pixel, in float64: the layer's weight ``T alpha``, ``color += T rgb``,
    ``T *= 1 - alpha``; where the weight beats the best so far, the pixel takes
    the layer's disparity ``a (x + 0.5) + b (y + 0.5) + c`` at its centre, its
    index and the weight.
    """
    rows, columns = texels.shape[0], texels.shape[1]
    for row in range(rows):
        y = fy0 + row
        for column in range(columns):
            x = fx0 + column
            alpha = np.float64(texels[row, column, 3])
            through = transmittance[y, x]
            weight = through * alpha
            for channel in range(3):
                color[y, x, channel] += through * np.float64(texels[row, column, channel])
            transmittance[y, x] = through * (1.0 - alpha)
            if weight > coverage[y, x]:
                disparity[y, x] = a * (x + 0.5) + b * (y + 0.5) + c
                layer_id[y, x] = index
                coverage[y, x] = weight
