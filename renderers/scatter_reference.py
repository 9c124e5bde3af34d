"""Alg. 2 + Alg. 3 in the paper's scatter form, in plain vectorised NumPy: the reference.

For every offset ``(dx, dy) = (x_j - x_i, y_j - y_i)`` in a square around
the sources, all sources scatter at once onto the shifted pixels::

    w = (0.5 + 0.5 tanh(4 (r k(dx, dy) - l))) / (r^2 + 0.2),   l = hypot(dx, dy)
    W[dst] += w,   C[dst] += w * I^gamma[src],
    S^d[dst] = max(S^d[dst], S[src])  where  l < r k

with k from Eq. 33 (one value per offset: it depends only on the direction).
The square is ``max r + tail`` wide, so no source is cut before its step is
below ``1 / (1 + e^(8 tail))`` (1.6e-28 for the default 8 px): this is the
untruncated kernel, against which ``renderers.scatter`` (which cuts at
``r + 4`` and takes the step as 1 deep inside) is tested. A source with
r = 0 is a point, as in ``renderers.scatter``. Conventions and the reading
of Alg. 3's indicator are those of ``renderers.scatter``.

It costs one full-image pass per offset, ``(2 (max r + tail) + 1)^2``
passes: use it on small images.
"""
from __future__ import annotations

import math

import numpy as np

from renderers.aperture import polygon_radius_factor
from renderers.color import to_display, to_linear
from renderers.scatter import NORM_EPSILON, validate_scatter_inputs
from renderers.scene import Aperture


def scatter_render_reference(image_display, signed_defocus, gamma, aperture=Aperture(), tail=8.0):
    """Same contract as ``renderers.scatter.scatter_render``; ``tail`` in pixels past max r."""
    image, defocus = validate_scatter_inputs(image_display, signed_defocus, gamma, aperture)
    height, width = defocus.shape
    linear = to_linear(image, float(gamma)).astype(np.float64)
    radius = np.abs(defocus).astype(np.float64)
    norm = 1.0 / (radius ** 2 + NORM_EPSILON)
    largest = float(radius.max())
    half = 0 if largest == 0.0 else min(int(math.ceil(largest + tail)), max(height, width))
    color = np.zeros((height, width, 3))
    weight_sum = np.zeros((height, width))
    dilated = defocus.astype(np.float64)
    for dy in range(-half, half + 1):
        for dx in range(-half, half + 1):
            if abs(dy) >= height or abs(dx) >= width:
                continue
            # Sources [src] land on the pixels [dst] = [src] + (dy, dx).
            src = (slice(max(-dy, 0), height - max(dy, 0)), slice(max(-dx, 0), width - max(dx, 0)))
            dst = (slice(max(dy, 0), height - max(-dy, 0)), slice(max(dx, 0), width - max(-dx, 0)))
            distance = math.hypot(dx, dy)
            reach = radius[src] * polygon_radius_factor(float(dx), float(dy), aperture.blades,
                                                        float(aperture.rotation))
            step = 0.5 + 0.5 * np.tanh(4.0 * (reach - distance))
            if distance > 0.0:
                step[radius[src] == 0.0] = 0.0  # in-focus sources are points
            weight = step * norm[src]
            weight_sum[dst] += weight
            color[dst] += weight[..., None] * linear[src]
            covered = distance < reach
            dilated[dst] = np.where(covered, np.maximum(dilated[dst], defocus[src]), dilated[dst])
    bokeh_linear = (color / weight_sum[..., None]).astype(np.float32)
    return to_display(bokeh_linear, float(gamma)), dilated.astype(np.float32)
