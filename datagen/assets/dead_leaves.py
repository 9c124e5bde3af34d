"""The dead-leaves model: occluding discs with a power-law size distribution.

The standard synthetic model with natural-image statistics (Matheron 1968;
Lee, Mumford and Huang 2001; Gousseau and Roueff 2007): discs ("leaves")
fall one after another on the plane, each hiding what lies under it. With
radii distributed as ``p(r) ∝ r^-exponent`` on ``[r_min, r_max]`` and
``exponent`` near 3, the image is scale invariant over that range: its power
spectrum falls as about ``1/f^2`` and its gradients are heavy-tailed, as in
photographs.

Rendering is front to back: the first disc drawn is the topmost one. Each
pixel keeps a transmittance ``T`` (the share of its square not yet hidden);
a disc of coverage ``c`` adds ``T c`` of its colour and leaves
``T (1 - c)``. ``c`` is a 1 px linear ramp of the signed distance to the
circle, the box filter of a hard edge to first order, so edges are
anti-aliased. Discs are drawn until the expected hidden share of every pixel
covers every pixel but 1e-3 of it; whatever is left shows the mean colour.

Colours are chosen in display space (``random_colors``), with an optional
fine fBm grain over the result (sensor noise, fine texture), then linearised
with ``ASSET_GAMMA`` like the other procedural families.

References: G. Matheron, "Modèle séquentiel de partition aléatoire", 1968.
A. B. Lee, D. Mumford, J. Huang, "Occlusion models for natural images",
IJCV 41, 2001.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from datagen.assets.noise import fbm_noise
from datagen.assets.palette import linearise, random_colors
from datagen.assets.registry import Param, register

#: Discs are drawn in batches whose summed area is this many times the image area.
COVER_DEPTH = 7.0
#: At most this many discs per image (bounds the time of tiny r_min on huge images).
MAX_DISCS = 2_000_000


def power_law_radii(rng: np.random.Generator, count: int, r_min: float, r_max: float,
                    exponent: float) -> np.ndarray:
    """``count`` radii with density ``∝ r^-exponent`` on ``[r_min, r_max]`` (inverse-CDF draws)."""
    u = rng.uniform(0.0, 1.0, count)
    if abs(exponent - 1.0) < 1e-9:
        return r_min * (r_max / r_min) ** u
    k = 1.0 - exponent
    return (r_min ** k + u * (r_max ** k - r_min ** k)) ** (1.0 / k)


def mean_square_radius(r_min: float, r_max: float, exponent: float) -> float:
    """E[r^2] of ``power_law_radii``, closed form."""
    if r_max <= r_min:
        return r_min * r_min
    def moment(power):  # integral of r^(power - exponent) over [r_min, r_max]
        k = power - exponent + 1.0
        return math.log(r_max / r_min) if abs(k) < 1e-9 else (r_max ** k - r_min ** k) / k
    return moment(2.0) / moment(0.0)


def dead_leaves_image(rng: np.random.Generator, width: int, height: int, r_min: float, r_max: float,
                      exponent: float, colours) -> np.ndarray:
    """Display-space dead-leaves image ``(height, width, 3)``; ``colours(n)`` returns n RGB colours.

    Each disc's centre is uniform over the image grown by the disc's own
    radius, so every disc touches the image (this weights discs larger than
    the image a little more than the infinite-plane model does). Discs come
    in batches of ``COVER_DEPTH`` image areas until no pixel shows more than
    ``1e-3`` of what lies below them, or ``MAX_DISCS`` were drawn.
    """
    r_max = max(r_max, r_min)
    batch = int(min(MAX_DISCS, math.ceil(COVER_DEPTH * width * height
                                         / (math.pi * mean_square_radius(r_min, r_max, exponent)))))
    image = np.zeros((height, width, 3), np.float64)
    transmittance = np.ones((height, width), np.float64)
    drawn, palette_sum = 0, np.zeros(3)
    while drawn < MAX_DISCS and transmittance.max() > 1e-3:
        radii = power_law_radii(rng, batch, r_min, r_max, exponent)
        centres = rng.uniform(-radii[:, None], np.array([width, height]) + radii[:, None], (batch, 2))
        palette = np.asarray(colours(batch), np.float64)
        _paint(image, transmittance, centres, radii, palette)
        drawn += batch
        palette_sum += palette.sum(axis=0)
    image += transmittance[..., None] * (palette_sum / drawn)
    return image.astype(np.float32)


@numba.njit(cache=True)
def _paint(image, transmittance, centres, radii, palette):  # pragma: no cover (compiled)
    height, width = transmittance.shape
    for index in range(radii.shape[0]):
        cx, cy, r = centres[index, 0], centres[index, 1], radii[index]
        x0, x1 = max(int(cx - r - 1.0), 0), min(int(cx + r + 2.0), width)
        y0, y1 = max(int(cy - r - 1.0), 0), min(int(cy + r + 2.0), height)
        for y in range(y0, y1):
            dy = y + 0.5 - cy
            for x in range(x0, x1):
                t = transmittance[y, x]
                if t < 1e-4:
                    continue
                dx = x + 0.5 - cx
                cover = min(max(r - math.sqrt(dx * dx + dy * dy) + 0.5, 0.0), 1.0)
                if cover > 0.0:
                    weight = t * cover
                    for c in range(3):
                        image[y, x, c] += weight * palette[index, c]
                    transmittance[y, x] = t - weight


def dead_leaves_texture(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A linear-light dead-leaves texture for foreground fills: radii 1 px to half the box, exponent 3."""
    display = dead_leaves_image(rng, width, height, 1.0, max(1.0, max(width, height) / 2), 3.0,
                                lambda n: random_colors(rng, n, (0.0, 0.6), (0.1, 0.95)))
    return linearise(display)


@register("background", "dead_leaves", {
    "r_min": Param("log", (0.5, 64.0), (1.0, 3.0), "smallest disc radius, px"),
    "r_max": Param("log", (2.0, 4096.0), (100.0, 600.0), "largest disc radius, px"),
    "exponent": Param("float", (1.0, 5.0), (2.7, 3.3), "power of the radius density r^-exponent (3: scale invariant)"),
    "saturation": Param("float", (0.0, 1.0), (0.1, 0.6), "largest colour saturation (HSV S, display space)"),
    "grain": Param("float", (0.0, 0.2), (0.0, 0.03), "fine fBm noise amplitude, display units"),
})
def dead_leaves_background(rng, width, height, params):
    """Dead leaves: occluding discs with power-law radii, the synthetic model with natural statistics."""
    display = dead_leaves_image(rng, width, height, params["r_min"], params["r_max"], params["exponent"],
                                lambda n: random_colors(rng, n, (0.0, params["saturation"]), (0.05, 0.95)))
    if params["grain"] > 0:
        display += params["grain"] * fbm_noise(rng, height, width, 1, 8.0, 3, 0.6)
    return linearise(display)
