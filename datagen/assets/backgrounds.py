"""Procedural background generators (replacing the paper's 150 downloaded backgrounds, Sec. 3 (i)).

Each returns linear HDR RGB, float32 ``(height, width, 3)``, >= 0, for any
size (the sampler asks for frame + margin on every side). Colours are chosen
in display space and linearised with gamma 2.2 (``datagen.assets.palette``).
``add_highlights`` adds small discs of light well above 1 in linear light:
out of focus they become the bokeh balls a real bokeh dataset needs.

Parameters are declared with their units for the spec files; see
``assets_spec/README.md``.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from datagen.assets.noise import fbm_noise
from datagen.assets.palette import linearise, random_colors
from datagen.assets.patterns import CANVAS_SHIFT, pixel_grid, square_wave_coverage, supersampled
from datagen.assets.registry import Param, register

_SATURATION = Param("float", (0.0, 1.0), (0.2, 0.9), "colour saturation (HSV S, display space)")
_ANGLE = Param("float", (0.0, 180.0), (0.0, 180.0), "orientation of the pattern, degrees")
_SOFTNESS = Param("float", (0.0, 32.0), (0.0, 2.0), "half-width of the edge blur, px (0 = hard, box-filtered)")


def _blend(colors: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Per-pixel mix ``(1 - w) * colors[0] + w * colors[1]`` in display space."""
    return colors[0] + weight[..., None] * (colors[1] - colors[0])


@register("background", "fbm_noise", {
    "scale": Param("log", (2.0, 2048.0), (16.0, 256.0), "coarsest noise cell, px"),
    "octaves": Param("int", (1, 12), (3, 7), "number of octaves (each half the cell of the last)"),
    "persistence": Param("float", (0.0, 1.0), (0.35, 0.7), "amplitude ratio between octaves"),
    "contrast": Param("float", (0.0, 1.0), (0.05, 0.25), "colour standard deviation, display units"),
    "saturation": _SATURATION,
})
def fbm_background(rng, width, height, params):
    """Colourful multi-scale noise: three fBm channels mixed by a random colour matrix."""
    noise = fbm_noise(rng, height, width, 3, params["scale"], params["octaves"], params["persistence"])
    mean = random_colors(rng, 1, (params["saturation"],) * 2, (0.3, 0.7))[0]
    # A random rotation of the noise channels keeps their variances but
    # correlates them, so colours vary along random directions, not only R/G/B.
    basis, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    display = mean + params["contrast"] * (noise @ basis.astype(np.float32))
    return linearise(display)


@register("background", "gradient", {
    "stops": Param("int", (2, 8), (2, 4), "number of colour stops"),
    "angle": _ANGLE,
    "curvature": Param("float", (0.0, 1.0), (0.0, 1.0), "0 = linear gradient, 1 = radial"),
    "grain": Param("float", (0.0, 0.2), (0.0, 0.03), "fine noise amplitude, display units"),
    "saturation": _SATURATION,
})
def gradient_background(rng, width, height, params):
    """Smooth colour gradient, linear or radial, through random colour stops."""
    xs, ys = pixel_grid(height, width)
    theta = math.radians(params["angle"])
    linear = (xs * math.cos(theta) + ys * math.sin(theta))
    linear = (linear - linear.min()) / max(float(np.ptp(linear)), 1e-6)
    cx, cy = rng.uniform(0, width), rng.uniform(0, height)
    radial = np.hypot(xs - cx, ys - cy)
    radial /= max(float(radial.max()), 1e-6)
    t = (1.0 - params["curvature"]) * linear + params["curvature"] * radial
    stops = random_colors(rng, params["stops"], (params["saturation"],) * 2, (0.1, 0.95))
    positions = np.linspace(0.0, 1.0, params["stops"])
    display = np.stack([np.interp(t, positions, stops[:, c]) for c in range(3)], axis=-1)
    if params["grain"] > 0:
        display += params["grain"] * fbm_noise(rng, height, width, 1, 4.0, 2, 0.5)
    return linearise(display.astype(np.float32))


@register("background", "stripes", {
    "period": Param("log", (2.0, 1024.0), (6.0, 128.0), "stripe period, px"),
    "duty": Param("float", (0.05, 0.95), (0.2, 0.8), "fraction of each period in the first colour"),
    "angle": _ANGLE,
    "softness": _SOFTNESS,
    "saturation": _SATURATION,
})
def stripes_background(rng, width, height, params):
    """Parallel stripes of two colours with anti-aliased or soft edges."""
    xs, ys = pixel_grid(height, width)
    theta = math.radians(params["angle"])
    u = xs * math.cos(theta) + ys * math.sin(theta) + rng.uniform(0, params["period"])
    weight = square_wave_coverage(u, params["period"], params["duty"], 2.0 * params["softness"])
    colors = random_colors(rng, 2, (params["saturation"],) * 2, (0.1, 0.95))
    return linearise(_blend(colors, weight))


@register("background", "checkers", {
    "cell": Param("log", (2.0, 1024.0), (6.0, 96.0), "side of one square, px"),
    "angle": Param("float", (0.0, 90.0), (0.0, 90.0), "rotation of the board, degrees"),
    "softness": _SOFTNESS,
    "saturation": _SATURATION,
})
def checkers_background(rng, width, height, params):
    """A rotated checkerboard: the product of two square waves."""
    xs, ys = pixel_grid(height, width)
    theta = math.radians(params["angle"])
    period = 2.0 * params["cell"]
    u = xs * math.cos(theta) + ys * math.sin(theta) + rng.uniform(0, period)
    v = -xs * math.sin(theta) + ys * math.cos(theta) + rng.uniform(0, period)
    # The board is the product of two +-1 square waves, so its (separable) box
    # filter is the product of their filtered values.
    su = 2.0 * square_wave_coverage(u, period, 0.5, 2.0 * params["softness"]) - 1.0
    sv = 2.0 * square_wave_coverage(v, period, 0.5, 2.0 * params["softness"]) - 1.0
    colors = random_colors(rng, 2, (params["saturation"],) * 2, (0.1, 0.95))
    return linearise(_blend(colors, 0.5 + 0.5 * su * sv))


@register("background", "shape_clutter", {
    "count": Param("log", (1.0, 5000.0), (40.0, 400.0), "number of shapes"),
    "size": Param("log", (1.0, 2048.0), (8.0, 160.0), "largest shape size, px (sizes are log-uniform from 1/8 of it)"),
    "saturation": _SATURATION,
})
def shape_clutter_background(rng, width, height, params):
    """Dead-leaves clutter: random discs, rectangles and triangles painted over each other.

    Occluding shapes with a power-law size distribution reproduce the edge
    and scale statistics of natural images (the dead-leaves model).
    """
    count = int(round(params["count"]))
    colors = random_colors(rng, count + 1, (params["saturation"],) * 2, (0.05, 0.95))
    display = np.broadcast_to(colors[0], (height, width, 3)).copy()
    largest = params["size"]
    sizes = np.exp(rng.uniform(math.log(largest / 8.0), math.log(largest), count))
    centres = rng.uniform((0, 0), (width, height), (count, 2))
    kinds = rng.integers(0, 3, count)
    angles = rng.uniform(0, 2 * math.pi, count)
    for index in range(count):
        outline = _shape_outline(kinds[index], centres[index], sizes[index], angles[index], rng)
        # Only the shape's bounding box is supersampled and blended.
        x0, y0 = np.maximum(np.floor(outline.min(axis=0)).astype(int) - 1, 0)
        x1, y1 = np.minimum(np.ceil(outline.max(axis=0)).astype(int) + 1, (width, height))
        if x0 >= x1 or y0 >= y1:
            continue
        local = outline - (x0, y0)
        cover = supersampled(y1 - y0, x1 - x0, lambda canvas, to_canvas, _: cv2.fillPoly(
            canvas, [to_canvas(local)], 1.0, shift=CANVAS_SHIFT))
        box = display[y0:y1, x0:x1]
        box += cover[..., None] * (colors[index + 1] - box)
    return linearise(display)


def _shape_outline(kind, centre, size, angle, rng) -> np.ndarray:
    """Vertices (x, y) in px of a disc (0), rectangle (1) or triangle (2) of diameter ``size``."""
    if kind == 0:
        turns = np.linspace(0, 2 * math.pi, 32, endpoint=False)
        radii = np.full(32, size / 2)
    elif kind == 1:
        aspect = rng.uniform(0.3, 1.0)
        half = np.array([[1, aspect], [-1, aspect], [-1, -aspect], [1, -aspect]]) * size / 2
        turns = np.arctan2(half[:, 1], half[:, 0])
        radii = np.hypot(half[:, 0], half[:, 1])
    else:
        turns = np.sort(rng.uniform(0, 2 * math.pi, 3))
        radii = np.full(3, size / 2)
    return centre + np.stack([radii * np.cos(turns + angle), radii * np.sin(turns + angle)], axis=-1)


@register("background", "night_lights", {
    "brightness": Param("float", (0.0, 1.0), (0.02, 0.25), "mean level of the dark base, display units"),
    "count": Param("log", (1.0, 10000.0), (20.0, 200.0), "number of highlights"),
    "radius": Param("float", (0.3, 32.0), (0.5, 3.0), "largest highlight radius, px"),
    "intensity": Param("log", (1.0, 1000.0), (5.0, 50.0), "largest highlight value, linear light"),
    "scale": Param("log", (2.0, 2048.0), (16.0, 256.0), "coarsest cell of the base noise, px"),
})
def night_lights_background(rng, width, height, params):
    """A dark noisy scene with many small HDR highlights (city lights, fairy lights)."""
    noise = fbm_noise(rng, height, width, 3, params["scale"], 5, 0.55)
    base = linearise(params["brightness"] * (1.0 + 0.6 * noise))
    return add_highlights(rng, base, int(round(params["count"])), (0.5, params["radius"]),
                          (max(1.0, params["intensity"] / 10.0), params["intensity"]))


def add_highlights(rng, image: np.ndarray, count: int, radius: tuple[float, float],
                   intensity: tuple[float, float]) -> np.ndarray:
    """Add ``count`` small discs of light to a linear RGB image (in place; returned).

    Each disc: centre uniform over the image, radius uniform in ``radius``
    (px), peak value log-uniform in ``intensity`` (linear light, e.g. 5-50,
    far above the display white of 1), a pale random tint. Coverage of the
    pixel squares is computed with 4x4 samples per pixel, so sub-pixel
    highlights keep their total energy ``pi r^2 * value``.
    """
    height, width = image.shape[:2]
    tints = random_colors(rng, count, (0.0, 0.6), (1.0, 1.0))  # pale: brightest channel 1
    offsets = (np.arange(4, dtype=np.float32) + 0.5) / 4.0
    for index in range(count):
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        r = rng.uniform(*radius)
        value = math.exp(rng.uniform(math.log(intensity[0]), math.log(intensity[1])))
        x0, y0 = max(int(cx - r) - 1, 0), max(int(cy - r) - 1, 0)
        x1, y1 = min(int(cx + r) + 2, width), min(int(cy + r) + 2, height)
        sub_x = (np.arange(x0, x1)[:, None] + offsets).ravel()
        sub_y = (np.arange(y0, y1)[:, None] + offsets).ravel()
        inside = ((sub_x[None, :] - cx) ** 2 + (sub_y[:, None] - cy) ** 2) <= r * r
        cover = inside.reshape(y1 - y0, 4, x1 - x0, 4).mean(axis=(1, 3), dtype=np.float32)
        image[y0:y1, x0:x1] += cover[..., None] * (value * tints[index])
    return image
