"""Foregrounds made of fine structure: fur and hair, thin wires, foliage.

These are where the classical scatter renderer fails and the networks earn
their keep (BokehMe, Sec. 1): depth edges whose alpha is fractional over
many pixels. All three draw with OpenCV on a canvas ``SUPERSAMPLING`` times
finer and box-filter it down (``datagen.assets.patterns.supersampled``), so
a strand or wire of width ``w < 1`` px gets partial alpha equal to the
share of each pixel it covers. The finest width the canvas draws is one
canvas pixel, ``1 / SUPERSAMPLING`` px; thinner lines are drawn that wide
with the value ``w * SUPERSAMPLING`` instead of 1, which keeps their
coverage (area) right.

Colour comes from the shared fill (``premultiplied``): a flat or fBm colour,
a dead-leaves texture or a photograph crop.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from datagen.assets.foregrounds import FILL_PARAMS, unit_coordinates, premultiplied, star_outline
from datagen.assets.patterns import CANVAS_SHIFT, canvas_polygons, edge_coverage, supersampled
from datagen.assets.registry import Param, register


def _line_style(width_px: float, factor: int) -> tuple[int, float]:
    """(canvas thickness, value) that draws a line ``width_px`` wide with the right coverage."""
    canvas_width = width_px * factor
    thickness = max(int(round(canvas_width)), 1)
    return thickness, min(1.0, canvas_width / thickness)


@register("foreground", "fur", {
    "strands": Param("log", (10.0, 50000.0), (1500.0, 8000.0), "number of strands"),
    "strand_width": Param("log", (0.05, 4.0), (0.15, 0.6), "strand width at the root, px (tips are half as wide)"),
    "length": Param("float", (0.02, 1.0), (0.1, 0.45), "strand length, fraction of the box half-size"),
    "curl": Param("float", (0.0, 1.5), (0.0, 0.35), "random turning per strand segment, radians"),
    "flow": Param("float", (0.0, 1.0), (0.0, 0.7), "0 = strands grow along the body's normal, 1 = all one way"),
    "body": Param("float", (0.1, 0.95), (0.35, 0.75), "radius of the opaque body, fraction of the half-size"),
    "opacity": Param("float", (0.05, 1.0), (0.5, 1.0), "alpha of one strand where it covers a whole pixel"),
    **FILL_PARAMS,
})
def fur(rng, width, height, params):
    """A furry body: a star-shaped opaque core fringed by thousands of tapering sub-pixel strands."""
    count, steps = int(round(params["strands"])), 8
    body = star_outline(rng, np.linspace(0, 2 * math.pi, 256, endpoint=False), 5, 0.3) * params["body"]
    roots = rng.uniform(0, 2 * math.pi, count)
    slot = (roots / (2 * math.pi) * body.size).astype(int) % body.size
    # Roots lie in a band inside the outline, so the fringe grows out of the body.
    depth = body[slot] * rng.uniform(0.75, 1.0, count)
    start = depth[:, None] * np.stack([np.cos(roots), np.sin(roots)], axis=-1)
    flow_heading = rng.uniform(0, 2 * math.pi)
    # Blend the normal and the common direction as unit vectors (no wrap-around at +-pi).
    normal = np.stack([np.cos(roots), np.sin(roots)], axis=-1)
    common = np.array([math.cos(flow_heading), math.sin(flow_heading)])
    mixed = (1.0 - params["flow"]) * normal + params["flow"] * common
    heading = np.arctan2(mixed[:, 1], mixed[:, 0])
    headings = heading[:, None] + np.cumsum(rng.normal(0, params["curl"], (count, steps)), axis=1)
    step = params["length"] * rng.uniform(0.4, 1.0, count)[:, None] / steps
    path = np.concatenate([start[:, None], start[:, None] + np.cumsum(
        step[..., None] * np.stack([np.cos(headings), np.sin(headings)], axis=-1), axis=1)], axis=1)
    reach = max(float(np.abs(path).max()), 1e-6)
    half = np.array([width / 2, height / 2])
    points = half + path / reach * (half - 1.0)
    x, y, px_per_unit = unit_coordinates(width, height)
    theta = np.arctan2(y, x)
    outline = body[(((theta % (2 * math.pi)) / (2 * math.pi) * body.size).astype(int)) % body.size] / reach
    core = edge_coverage((outline - np.hypot(x, y)) * px_per_unit, 0.5)

    def draw(canvas, to_canvas, factor):
        canvas_points = canvas_polygons(points, to_canvas)
        for part, width_px in ((slice(0, steps // 2 + 1), params["strand_width"]),
                               (slice(steps // 2, steps + 1), params["strand_width"] / 2)):
            thickness, value = _line_style(width_px, factor)
            cv2.polylines(canvas, list(canvas_points[:, part]), False, value, thickness, shift=CANVAS_SHIFT)
    strands = params["opacity"] * supersampled(height, width, draw)
    alpha = 1.0 - (1.0 - core) * (1.0 - strands)
    return premultiplied(rng, alpha.astype(np.float32), params)


@register("foreground", "wires", {
    "count": Param("int", (1, 64), (1, 6), "number of wires"),
    "wire_width": Param("log", (0.05, 16.0), (0.2, 2.5), "width of the widest wire, px (each is 0.3-1 of it)"),
    "sag": Param("float", (0.0, 0.5), (0.0, 0.15), "sag of each wire's middle, fraction of its length"),
    "spread": Param("float", (0.0, 90.0), (0.0, 30.0), "spread of the wires' directions, degrees"),
    **FILL_PARAMS,
})
def wires(rng, width, height, params):
    """Cables, power lines, threads: sagging curves across the whole box, down to sub-pixel width."""
    heading = rng.uniform(0, math.pi)
    span = math.hypot(width, height)
    centre = np.array([width / 2, height / 2])
    t = np.linspace(-0.5, 0.5, 65)
    curves, widths = [], []
    for _ in range(params["count"]):
        angle = heading + math.radians(rng.uniform(-params["spread"], params["spread"]))
        along = np.array([math.cos(angle), math.sin(angle)])
        across = np.array([-along[1], along[0]])
        offset = rng.uniform(-0.5, 0.5) * min(width, height)
        # A parabola (the shallow-sag form of the catenary) across the box and beyond it.
        sag = params["sag"] * span * (1.0 - 4.0 * t * t)
        down = sag[:, None] * np.array([0.0, 1.0])  # image y points down: wires sag downwards
        curves.append(centre + offset * across + (t * span)[:, None] * along + down)
        widths.append(params["wire_width"] * rng.uniform(0.3, 1.0))

    def draw(canvas, to_canvas, factor):
        for curve, width_px in zip(curves, widths):
            thickness, value = _line_style(width_px, factor)
            cv2.polylines(canvas, [to_canvas(curve)], False, value, thickness, shift=CANVAS_SHIFT)
    return premultiplied(rng, supersampled(height, width, draw), params)


@register("foreground", "foliage", {
    "leaf_count": Param("log", (1.0, 5000.0), (40.0, 600.0), "number of leaves"),
    "leaf_size": Param("log", (0.005, 0.5), (0.06, 0.2), "leaf length, fraction of the box's longer side"),
    "elongation": Param("float", (1.0, 8.0), (1.5, 4.0), "leaf length / width"),
    "stem_width": Param("log", (0.05, 8.0), (0.2, 1.5), "width of the stems, px"),
    "shading": Param("float", (0.0, 1.0), (0.2, 0.7), "spread of the leaves' brightness (0 = all alike)"),
    **FILL_PARAMS,
})
def foliage(rng, width, height, params):
    """A leafy spray: pointed leaves on thin stems, holes between them, each leaf shaded on its own.

    Stems are random walks from a common root; leaves (lens shapes: two
    circular arcs meeting at points) sit along them at random angles. Leaves
    are drawn back to front on two canvases, coverage and brightness, so a
    pixel's shade is that of the leaves covering it, box-filtered.
    """
    count = int(round(params["leaf_count"]))
    longer = max(width, height)
    size = params["leaf_size"] * longer
    stems = int(rng.integers(3, 9))
    root = np.array([rng.uniform(0.3, 0.7) * width, height - 1.0])
    stem_paths = []
    for _ in range(stems):
        heading = -math.pi / 2 + rng.uniform(-1.0, 1.0)
        turns = heading + np.cumsum(rng.normal(0, 0.25, 8))
        steps = rng.uniform(0.03, 0.07) * longer
        stem_paths.append(root + np.concatenate([[[0.0, 0.0]], np.cumsum(
            steps * np.stack([np.cos(turns), np.sin(turns)], axis=-1), axis=0)]))
    # Leaf k sits on a random stem at a random point, pointing away from it.
    which = rng.integers(0, stems, count)
    where = rng.uniform(0.15, 1.0, count)
    angles = rng.uniform(0, 2 * math.pi, count)
    lengths = size * rng.uniform(0.6, 1.0, count)
    shades = np.clip(1.0 - params["shading"] * rng.uniform(0, 1, count), 0.05, 1.0)
    # Leaf outlines, all at once: (count, 18, 2) points, petiole at the base point.
    outline_t = np.linspace(-1.0, 1.0, 9)
    along = (lengths / 2)[:, None] * (1.0 + outline_t)  # from the petiole to the tip
    bulge = (lengths / (2 * params["elongation"]))[:, None] * (1.0 - outline_t ** 2)
    local = np.concatenate([np.stack([along, bulge], axis=-1),
                            np.stack([along[:, ::-1], -bulge[:, ::-1]], axis=-1)], axis=1)
    cos, sin = np.cos(angles)[:, None], np.sin(angles)[:, None]
    turned = np.stack([local[..., 0] * cos - local[..., 1] * sin, local[..., 0] * sin + local[..., 1] * cos],
                      axis=-1)
    bases = np.empty((count, 2))
    for stem in range(stems):  # the base point: linear interpolation along the leaf's stem
        chosen = which == stem
        path = stem_paths[stem]
        position = where[chosen] * (len(path) - 1)
        bases[chosen] = np.stack([np.interp(position, np.arange(len(path)), path[:, axis]) for axis in (0, 1)],
                                 axis=-1)
    leaf_outlines = bases[:, None, :] + turned  # (count, 18, 2), px
    leaves = list(leaf_outlines)
    # Everything is fitted into the box (keeping px sizes), like branches.
    everything = np.concatenate(stem_paths + leaves)
    low, span = everything.min(axis=0), np.maximum(np.ptp(everything, axis=0), 1e-6)
    pad = 1.0
    fit = min((width - 2 * pad) / span[0], (height - 2 * pad) / span[1], 1.0)
    shift = np.array([width, height]) / 2 - (low + span / 2) * fit

    def place(points):
        return points * fit + shift

    stem_style = params["stem_width"] * fit

    def draw_cover(canvas, to_canvas, factor):
        thickness, value = _line_style(stem_style, factor)
        cv2.polylines(canvas, [to_canvas(place(path)) for path in stem_paths], False, value, thickness,
                      shift=CANVAS_SHIFT)
        for leaf in canvas_polygons(place(leaf_outlines), to_canvas):
            cv2.fillPoly(canvas, [leaf], 1.0, shift=CANVAS_SHIFT)

    def draw_shade(canvas, to_canvas, factor):
        thickness, value = _line_style(stem_style, factor)
        cv2.polylines(canvas, [to_canvas(place(path)) for path in stem_paths], False, 0.6 * value, thickness,
                      shift=CANVAS_SHIFT)
        for leaf, shade in zip(canvas_polygons(place(leaf_outlines), to_canvas), shades):
            cv2.fillPoly(canvas, [leaf], float(shade), shift=CANVAS_SHIFT)

    alpha = supersampled(height, width, draw_cover)
    # Mean brightness of what covers each pixel: the shade canvas holds shade x coverage.
    shade = supersampled(height, width, draw_shade) / np.maximum(alpha, 1e-6)
    return premultiplied(rng, alpha, params, shade=np.clip(shade, 0.0, 1.0).astype(np.float32))
