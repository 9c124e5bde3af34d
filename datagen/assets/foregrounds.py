"""Procedural alpha-matted foreground generators (replacing the paper's 300 matted objects, Sec. 3 (i)).

Each returns premultiplied linear RGBA, float32 ``(height, width, 4)``: an
object filling its ``width x height`` box, alpha in [0, 1] with partial
coverage at its edges, colour = fill * alpha (exactly 0 where alpha is 0).
The families cover the hard cases for matting and partial occlusion: hard
and soft edges (``blob``, ``polygon``), holes (``blob``, ``lattice``), thin
structures (``branches``, ``lattice``) and fine hair-like alpha (``hair``,
strands narrower than a pixel). Every family shares the fill parameters
(flat or fBm-textured colour, chosen in display space, linearised with 2.2).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from datagen.assets.dead_leaves import dead_leaves_texture
from datagen.assets.noise import fbm_noise
from datagen.assets.palette import linearise, random_colors
from datagen.assets.photos import photo_crop
from datagen.assets.patterns import (CANVAS_SHIFT, canvas_polygons, edge_coverage, pixel_grid,
                                     square_wave_coverage, supersampled)
from datagen.assets.registry import Param, register

FILL_PARAMS = {
    "texture": Param("float", (0.0, 1.0), (0.0, 1.0), "amplitude of the fBm texture of the fill (0 = flat colour)"),
    "saturation": Param("float", (0.0, 1.0), (0.1, 1.0), "fill saturation (HSV S, display space)"),
    "value": Param("float", (0.0, 1.0), (0.15, 1.0), "fill brightness (HSV V, display space)"),
    "dead_leaves": Param("float", (0.0, 1.0), (0.0, 0.0), "weight of a dead-leaves texture in the fill (linear light)"),
    "photo": Param("float", (0.0, 1.0), (0.0, 0.0), "weight of a bundled photograph crop in the fill (linear light)"),
}
_SOFTNESS = Param("float", (0.0, 32.0), (0.0, 3.0), "half-width of the edge ramp, px (0 = hard, anti-aliased)")
#: Zoom range of photograph crops used as fill textures (``datagen.assets.photos.photo_crop``).
PHOTO_TEXTURE_ZOOM = (1.0, 4.0)


def premultiplied(rng, alpha: np.ndarray, params, shade: np.ndarray | None = None):
    """Colour the coverage ``alpha`` with the family's fill; return (premultiplied RGBA, source or None).

    The fill is a random display-space colour with an optional fBm texture,
    linearised, then mixed in linear light with a dead-leaves texture
    (weight ``dead_leaves``) and a photograph crop (weight ``photo``): a natural
    texture under a procedural alpha. ``shade`` (optional, per pixel) scales
    the colour, for families that light their parts differently. The source
    names the photograph used, if any.
    """
    height, width = alpha.shape
    display = random_colors(rng, 1, (params["saturation"],) * 2, (params["value"],) * 2)[0]
    display = np.broadcast_to(display, (height, width, 3))
    if params["texture"] > 0:
        scale = max(height, width) * rng.uniform(0.1, 0.5)
        display = display + 0.2 * params["texture"] * fbm_noise(rng, height, width, 3, max(scale, 2.0), 4, 0.5)
    linear = linearise(display)
    source = None
    if params["dead_leaves"] > 0:
        linear = linear + params["dead_leaves"] * (dead_leaves_texture(rng, width, height) - linear)
    if params["photo"] > 0:
        zoom = float(np.exp(rng.uniform(*np.log(PHOTO_TEXTURE_ZOOM))))
        photo, source = photo_crop(rng, width, height, zoom, bool(rng.integers(2)))
        linear = linear + params["photo"] * (photo - linear)
    if shade is not None:
        linear = linear * shade[..., None]
    rgba = np.empty((height, width, 4), np.float32)
    np.multiply(linear, alpha[..., None], out=rgba[..., :3])
    rgba[..., 3] = alpha
    return rgba, source


def unit_coordinates(width, height):
    """Pixel centres mapped to [-1, 1]^2 over the box, and the px per unit (the shorter half-side)."""
    xs, ys = pixel_grid(height, width)
    return (xs - width / 2) / (width / 2), (ys - height / 2) / (height / 2), min(width, height) / 2


def star_outline(rng, theta: np.ndarray, lobes: int, roughness: float) -> np.ndarray:
    """Radius in (0, 1] of a random star-shaped outline at angles ``theta``: ``lobes`` harmonics.

    ``(1 + sum_k a_k cos(k theta + phi_k)) / (1 + sum_k a_k)`` with
    ``a_k = roughness * U(0, 1) / k``: at most 1, so the shape fits its box.
    """
    harmonics = np.arange(1, lobes + 1)
    amplitudes = roughness * rng.uniform(0, 1, harmonics.size) / harmonics
    phases = rng.uniform(0, 2 * math.pi, harmonics.size)
    wobble = np.cos(harmonics * np.asarray(theta)[..., None] + phases) @ amplitudes
    return (1.0 + wobble) / (1.0 + amplitudes.sum())


@register("foreground", "blob", {
    "lobes": Param("int", (1, 16), (2, 7), "number of harmonics of the outline"),
    "roughness": Param("float", (0.0, 0.45), (0.05, 0.35), "outline harmonic amplitude"),
    "softness": _SOFTNESS,
    "holes": Param("int", (0, 12), (0, 2), "number of holes"),
    "hole_size": Param("float", (0.02, 0.5), (0.08, 0.25), "hole radius, fraction of the box half-size"),
    **FILL_PARAMS,
})
def blob(rng, width, height, params):
    """A star-shaped blob with a hard or soft edge, optionally with holes."""
    x, y, px_per_unit = unit_coordinates(width, height)
    rho = np.hypot(x, y)
    # Keep the soft ramp inside the box so the object is not cut at its border.
    outer = max(0.05, 1.0 - (max(params["softness"], 0.5) + 1.0) / px_per_unit)
    radius = outer * star_outline(rng, np.arctan2(y, x), params["lobes"], params["roughness"])
    alpha = edge_coverage((radius - rho) * px_per_unit, params["softness"])
    for _ in range(params["holes"]):
        angle, distance = rng.uniform(0, 2 * math.pi), rng.uniform(0, 0.5 * outer)
        hole = np.hypot(x - distance * math.cos(angle), y - distance * math.sin(angle))
        alpha *= 1.0 - edge_coverage((params["hole_size"] - hole) * px_per_unit, 0.5)
    return premultiplied(rng, alpha, params)


@register("foreground", "polygon", {
    "vertices": Param("int", (3, 64), (3, 12), "number of vertices"),
    "concavity": Param("float", (0.0, 0.9), (0.0, 0.6), "random inward pull of vertices (0 = convex)"),
    **FILL_PARAMS,
})
def polygon(rng, width, height, params):
    """A random polygon with hard straight edges (box-filtered by supersampling)."""
    count = params["vertices"]
    angles = np.sort(rng.uniform(0, 2 * math.pi, count))
    radii = 1.0 - params["concavity"] * rng.uniform(0, 1, count)
    points = np.stack([(0.5 + 0.5 * radii * np.cos(angles)) * width,
                       (0.5 + 0.5 * radii * np.sin(angles)) * height], axis=-1)
    alpha = supersampled(height, width, lambda canvas, to_canvas, _: cv2.fillPoly(
        canvas, [to_canvas(points)], 1.0, shift=CANVAS_SHIFT))
    return premultiplied(rng, alpha, params)


@register("foreground", "lattice", {
    "bar_width": Param("log", (0.3, 64.0), (1.0, 5.0), "width of the bars, px"),
    "spacing": Param("log", (2.0, 512.0), (6.0, 32.0), "distance between bars, px"),
    "angle": Param("float", (0.0, 90.0), (0.0, 90.0), "rotation of the grid, degrees"),
    **FILL_PARAMS,
})
def lattice(rng, width, height, params):
    """A grid of thin bars (fence, window mesh): thin structures around many holes."""
    xs, ys = pixel_grid(height, width)
    theta = math.radians(params["angle"])
    spacing = params["spacing"]
    duty = min(params["bar_width"] / spacing, 0.9)
    u = xs * math.cos(theta) + ys * math.sin(theta) + rng.uniform(0, spacing)
    v = -xs * math.sin(theta) + ys * math.cos(theta) + rng.uniform(0, spacing)
    # A bar narrower than a pixel gets partial coverage equal to its width.
    bars_u = square_wave_coverage(u, spacing, duty)
    bars_v = square_wave_coverage(v, spacing, duty)
    alpha = 1.0 - (1.0 - bars_u) * (1.0 - bars_v)
    return premultiplied(rng, alpha, params)


@register("foreground", "branches", {
    "thickness": Param("log", (0.25, 32.0), (0.6, 4.0), "trunk thickness, px (children thin by 0.7 per level)"),
    "depth": Param("int", (1, 8), (3, 6), "levels of branching"),
    "spread": Param("float", (0.05, 1.5), (0.25, 0.8), "branching angle, radians"),
    **FILL_PARAMS,
})
def branches(rng, width, height, params):
    """A recursively branching twig: thin structures down to sub-pixel width."""
    segments = []  # (x0, y0, x1, y1, thickness) in unit coordinates, y up
    tips = [(0.0, 0.0, math.pi / 2, 1.0, params["thickness"])]
    for _ in range(params["depth"]):
        grown = []
        for x, y, heading, length, thickness in tips:
            end_x, end_y = x + length * math.cos(heading), y + length * math.sin(heading)
            segments.append((x, y, end_x, end_y, thickness))
            for _ in range(int(rng.integers(2, 4))):
                turn = rng.uniform(-params["spread"], params["spread"])
                grown.append((end_x, end_y, heading + turn, length * rng.uniform(0.55, 0.8), thickness * 0.7))
        tips = grown
    lines = np.array(segments)
    # Fit the drawing into the box (keeping each line's thickness in px).
    ends = np.concatenate([lines[:, 0:2], lines[:, 2:4]])
    low, span = ends.min(axis=0), np.maximum(np.ptp(ends, axis=0), 1e-6)
    pad = params["thickness"] / 2 + 0.5
    box = np.array([width - 2 * pad, height - 2 * pad]).clip(min=1.0)

    def to_image(points):
        unit = (points - low) / span
        return np.stack([pad + unit[:, 0] * box[0], pad + (1.0 - unit[:, 1]) * box[1]], axis=-1)

    starts, stops = to_image(lines[:, 0:2]), to_image(lines[:, 2:4])

    def draw(canvas, to_canvas, factor):
        for start, stop, thickness in zip(to_canvas(starts), to_canvas(stops), lines[:, 4] * factor):
            cv2.line(canvas, tuple(map(int, start)), tuple(map(int, stop)), 1.0,
                     max(int(round(thickness)), 1), shift=CANVAS_SHIFT)
    return premultiplied(rng, supersampled(height, width, draw), params)


@register("foreground", "hair", {
    "strands": Param("log", (1.0, 10000.0), (80.0, 800.0), "number of hair strands"),
    "strand_width": Param("float", (0.25, 4.0), (0.25, 1.0), "strand width, px (under 1: partial coverage)"),
    "length": Param("float", (0.05, 1.0), (0.3, 0.8), "strand length, fraction of the box half-size"),
    "curl": Param("float", (0.0, 2.0), (0.0, 0.8), "random turning per strand segment, radians"),
    "core": Param("float", (0.0, 0.9), (0.15, 0.5), "radius of the opaque soft core, fraction of half-size"),
    **FILL_PARAMS,
})
def hair(rng, width, height, params):
    """A furry ball: a soft core with many strands narrower than a pixel (fine hair-like alpha)."""
    count, steps = int(round(params["strands"])), 6
    roots = rng.uniform(0, 2 * math.pi, count)
    headings = roots[:, None] + np.cumsum(rng.normal(0, params["curl"], (count, steps)), axis=1)
    step = params["length"] * rng.uniform(0.5, 1.0, count)[:, None] / steps
    start = params["core"] * np.stack([np.cos(roots), np.sin(roots)], axis=-1)[:, None]
    path = np.concatenate([start, start + np.cumsum(
        step[..., None] * np.stack([np.cos(headings), np.sin(headings)], axis=-1), axis=1)], axis=1)
    # Unit coordinates to px, squeezed so strands stay inside the box.
    reach = max(float(np.abs(path).max()), 1e-6)
    half = np.array([width / 2, height / 2])
    points = half + path / reach * (half - 1.0)
    x, y, px_per_unit = unit_coordinates(width, height)
    core = edge_coverage((params["core"] / reach - np.hypot(x, y)) * px_per_unit, 2.0)

    def draw(canvas, to_canvas, factor):
        polylines = list(canvas_polygons(points, to_canvas))
        cv2.polylines(canvas, polylines, False, 1.0, max(int(round(params["strand_width"] * factor)), 1),
                      shift=CANVAS_SHIFT)
    strands = supersampled(height, width, draw)
    alpha = 1.0 - (1.0 - core) * (1.0 - strands)
    return premultiplied(rng, alpha, params)


@register("foreground", "translucent", {
    "lobes": Param("int", (1, 16), (2, 6), "number of harmonics of the outline"),
    "roughness": Param("float", (0.0, 0.45), (0.0, 0.25), "outline harmonic amplitude"),
    "opacity": Param("float", (0.02, 1.0), (0.15, 0.7), "mean alpha inside the object"),
    "variation": Param("float", (0.0, 1.0), (0.1, 0.5), "relative amplitude of the smooth alpha variation"),
    "scale": Param("log", (0.05, 4.0), (0.3, 1.2), "size of the alpha variation, fraction of the box"),
    "rim": Param("float", (0.0, 1.0), (0.0, 0.7), "extra opacity towards the outline (glass seen edge-on)"),
    **FILL_PARAMS,
})
def translucent(rng, width, height, params):
    """Glass, smoke, gauze: a crisp anti-aliased outline around a smoothly varying partial alpha.

    Inside, alpha is ``opacity (1 + variation n) + rim (1 - opacity) (rho / R)^4``,
    clipped to [0, 1], with ``n`` a standardised fBm field of cell ``scale``
    times the box and ``rho / R`` the relative distance to the outline: the
    whole object is fractional alpha, not only its edge.
    """
    x, y, px_per_unit = unit_coordinates(width, height)
    rho = np.hypot(x, y)
    outer = max(0.05, 1.0 - 1.5 / px_per_unit)
    radius = outer * star_outline(rng, np.arctan2(y, x), params["lobes"], params["roughness"])
    edge = edge_coverage((radius - rho) * px_per_unit, 0.5)
    cell = max(2.0, params["scale"] * max(width, height))
    field = fbm_noise(rng, height, width, 1, cell, 4, 0.5)[..., 0]
    inside = params["opacity"] * (1.0 + params["variation"] * field) + \
        params["rim"] * (1.0 - params["opacity"]) * np.minimum(rho / np.maximum(radius, 1e-6), 1.0) ** 4
    return premultiplied(rng, (edge * np.clip(inside, 0.0, 1.0)).astype(np.float32), params)
