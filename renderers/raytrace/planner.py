"""The work plan: which layers each tile visits and how many rays each pixel gets.

Only the work the scene calls for:

* Reach. A ray through film point x meets layer k at ``p`` with
  ``|p - x| <= |S_k(p)| <= R_k``, where ``R_k`` is the layer's largest blur
  radius ``max |K (d_k - d_f)|`` over its grid. So pixel (i, j) can see layer
  k only if its square ``[j, j+1) x [i, i+1)`` meets the grid dilated by
  ``R_k``. That integer rectangle of pixels is the layer's *reach*; it is the
  one test both the planner and the kernel use, so culling is conservative
  and exact (a culled layer contributes nothing).
* Largest reaching blur. The largest circle of confusion that can reach a
  pixel is the largest ``|S_k|`` over the part of layer k's grid within
  ``R_k`` of the pixel, over every reaching layer (for a plane, the extremes
  of a linear function over a rectangle sit at its corners). Where it is 0,
  only in-focus content reaches: one ray is exact.
* What the pixel sees. A pre-pass (``kernel.centre_rays``) traces the ray
  through each pixel centre and the aperture centre: the all-in-focus
  composite and the largest blur among the layers visible there.
* Sole visible layer. Where every ray of a pixel can only see one layer
  (``sole_visible_layer``, from summed-area tables of each layer's alpha),
  the kernel visits only that layer; a fronto-parallel one is computed
  exactly, a tilted one gets a control variate near focus, and further out
  where its tilt keeps the hits near the control's (both ``exact``).
* Blurred-layer control. Every other blurred pixel gets the control variate
  of its fronto-parallel layers of blur >= 8 px and, beyond near focus, its
  tilted ones (``layer_control``).
* Budget. ``budget.samples_for_radius`` turns a blur into pilot rays: in
  target mode from the visible blur (refinement decides the rest), in fixed
  mode from the largest reaching blur.
* Tiles. Each tile lists the layers whose reach meets it (front to back), so
  a ray never tests a layer that cannot be there. Per pixel the kernel
  narrows the list with the same reach test; a pixel that a single layer
  reaches is traced without compositing.

The plan holds only deterministic decisions (no timings), so it can go into
byte-compared metadata.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numba
import numpy as np

from renderers.aperture import aperture_corners
from renderers.raytrace.budget import RayBudget, samples_for_radius
from renderers.raytrace.exact import (CONTROL_MAX_BLUR, CONTROL_MAX_LEAN, CONTROL_MAX_TEXEL, EXACT_MAX_BLUR,
                                      add_exact_values, control_defocus, control_lean)
from renderers.raytrace.kernel import centre_rays
from renderers.raytrace.layer_control import LayerControl, layer_control
from renderers.raytrace.layers import PackedLayers, coverage_count
from renderers.scene import Lens

#: Tile edge in pixels: small enough that culling follows the foregrounds'
#: bounds, large enough that the per-tile layer lists stay cheap.
DEFAULT_TILE_SIZE = 16


@dataclass(frozen=True)
class RenderPlan:
    """The renderer's decisions for one (scene, lens, budget), and why.

    ``samples_per_pixel`` is the pilot budget (CoC area); ``refinement`` what
    the error-driven second pass (``refine``) added.
    """

    width: int
    height: int
    tile_size: int
    tiles: int
    tiles_empty: int
    layers: int
    layers_per_tile: dict
    samples_per_pixel: dict
    max_blur_radius: float
    aperture: str
    pixels_composited_fraction: float
    exact_fraction: float = 0.0
    control_variate_fraction: float = 0.0
    layer_control_fraction: float = 0.0
    weight_tables: int = 0
    skipped: list = field(default_factory=list)
    budget: dict = field(default_factory=dict)
    refinement: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class WorkArrays:
    """What the kernel needs beyond the layers, and what the pre-pass found."""

    samples: np.ndarray        # (H, W) int64 pilot rays per pixel
    reach: np.ndarray          # (L, 4) int64 pixel rectangle (col0, row0, col1, row1), max exclusive
    tile_start: np.ndarray     # (tiles + 1,) int64 CSR offsets into tile_layers
    tile_layers: np.ndarray    # int64 layer indices per tile, nearest first
    corners: np.ndarray        # aperture corner table (renderers.aperture.aperture_corners)
    control: np.ndarray        # (H, W) float64 control-variate defocus S0, NaN for none
    sole: np.ndarray           # (H, W) int64 the one layer every ray of the pixel can see, < 0 for none
    offset: np.ndarray         # (H, W, 4) float64 exact part of each pixel (exact module), before the
                               # blurred-layer control's (``layer_control``: its coefficient is per round)
    composite: np.ndarray      # (H, W, 4) float64 all-in-focus composite (linear RGBA)
    visible_blur: np.ndarray   # (H, W) float64 largest |S| of the layers visible at the centre
    layer_control: LayerControl  # the blurred-layer control variate (``layer_control``)


@numba.njit(cache=True, inline="always")
def _largest_blur(K, focus, a, b, c, x_lo, x_hi, y_lo, y_hi):
    """max |K (a x + b y + c - d_f)| over the rectangle [x_lo, x_hi] x [y_lo, y_hi] (a plane's extremes
    over a rectangle sit at its corners)."""
    ax_lo, ax_hi = min(a * x_lo, a * x_hi), max(a * x_lo, a * x_hi)
    by_lo, by_hi = min(b * y_lo, b * y_hi), max(b * y_lo, b * y_hi)
    low = K * (ax_lo + by_lo + c - focus)
    high = K * (ax_hi + by_hi + c - focus)
    return max(abs(low), abs(high))


@numba.njit(cache=True)
def _reach(grid, plane, K, focus, width, height):
    """Per layer its reach (col0, row0, col1, row1) and largest blur R_k; per pixel the largest blur
    that can reach it and the number of layers whose reach contains it (see the module docstring)."""
    count = grid.shape[0]
    reach = np.zeros((count, 4), np.int64)
    radii = np.zeros(count, np.float64)
    reach_radius = np.zeros((height, width), np.float64)
    layer_count = np.zeros((height, width), np.int32)
    for k in range(count):
        x0, y0, w, h = grid[k, 0], grid[k, 1], grid[k, 2], grid[k, 3]
        if w == 0:
            continue  # no coverage: reach stays empty
        a, b, c = plane[k, 0], plane[k, 1], plane[k, 2]
        radius = _largest_blur(K, focus, a, b, c, x0, x0 + w, y0, y0 + h)
        radii[k] = radius
        col0 = max(0, math.floor(x0 - radius))
        row0 = max(0, math.floor(y0 - radius))
        col1 = min(width, math.ceil(x0 + w + radius))
        row1 = min(height, math.ceil(y0 + h + radius))
        if col0 >= col1 or row0 >= row1:
            continue  # cannot reach the frame: reach stays empty
        reach[k, 0], reach[k, 1], reach[k, 2], reach[k, 3] = col0, row0, col1, row1
        fronto = a == 0.0 and b == 0.0
        for row in range(row0, row1):
            # The part of the grid within R_k of the pixel square, [x_lo, x_hi] x [y_lo, y_hi].
            y_lo = max(float(y0), row - radius)
            y_hi = min(float(y0 + h), row + 1.0 + radius)
            for col in range(col0, col1):
                layer_count[row, col] += 1
                if fronto:
                    local = radius
                else:
                    x_lo = max(float(x0), col - radius)
                    x_hi = min(float(x0 + w), col + 1.0 + radius)
                    local = _largest_blur(K, focus, a, b, c, x_lo, x_hi, y_lo, y_hi)
                reach_radius[row, col] = max(reach_radius[row, col], local)
    return reach, radii, reach_radius, layer_count


@numba.njit(cache=True)
def _tile_lists(reach, width, height, tile_size):
    """CSR lists (tile_start, tile_layers) of the layers whose reach meets each tile, tiles row-major,
    layers nearest first."""
    tiles = -(-width // tile_size) * -(-height // tile_size)
    tile_start = np.zeros(tiles + 1, np.int64)
    tile_layers = np.empty(tiles * reach.shape[0], np.int64)
    tile = slot = 0
    for r0 in range(0, height, tile_size):
        r1 = min(height, r0 + tile_size)
        for c0 in range(0, width, tile_size):
            c1 = min(width, c0 + tile_size)
            for k in range(reach.shape[0]):
                if reach[k, 0] < c1 and reach[k, 2] > c0 and reach[k, 1] < r1 and reach[k, 3] > r0:
                    tile_layers[slot] = k
                    slot += 1
            tile += 1
            tile_start[tile] = slot
    return tile_start, tile_layers[:slot].copy()


def plan_work(width: int, height: int, layers: PackedLayers, lens: Lens, budget: RayBudget,
              tile_size: int = DEFAULT_TILE_SIZE) -> tuple[RenderPlan, WorkArrays]:
    count = layers.count
    reach, radii, reach_radius, layer_count = _reach(layers.grid, layers.plane, float(lens.K),
                                                     float(lens.focus_disparity), int(width), int(height))
    tile_start, tile_layers = _tile_lists(reach, int(width), int(height), int(tile_size))
    lengths = np.diff(tile_start)

    corners = aperture_corners(lens.aperture.blades, lens.aperture.rotation)
    composite = np.zeros((height, width, 4), np.float64)
    visible_blur = np.zeros((height, width), np.float64)
    centre_rays(width, height, tile_size, reach, tile_start, tile_layers, layers.texels, layers.start,
                layers.grid, layers.plane, float(lens.K), float(lens.focus_disparity), composite,
                visible_blur)
    control = np.full((height, width), np.nan)
    offset = np.zeros((height, width, 4), np.float64)
    if budget.exact:
        sole = sole_visible_layer(layers, reach, radii, height, width)
        exact, controlled, tables = _single_layer_pixels(lens, layers, sole, reach_radius, corners,
                                                         control, offset)
    else:
        sole = np.full((height, width), -2, np.int64)
        exact, controlled, tables = np.zeros((height, width), bool), np.zeros((height, width), bool), 0
    if budget.targeted:
        samples = samples_for_radius(visible_blur, layer_count > 0, budget.pilot_quality,
                                     budget.max_rays_per_pixel, blurred=reach_radius > 0.0)
    else:
        samples = samples_for_radius(reach_radius, layer_count > 0, budget.pilot_quality,
                                     budget.max_rays_per_pixel)
    samples[exact] = 0
    if budget.exact:
        blurred_layers = layer_control(layers, float(lens.K), float(lens.focus_disparity), lens.aperture.blades,
                                       corners, (reach_radius > 0.0) & np.isnan(control))
    else:
        blurred_layers = LayerControl.empty(height, width)
    summary = summarise_samples(samples)
    exact_fraction = np.count_nonzero(exact) / exact.size

    work = WorkArrays(samples=samples, reach=reach, tile_start=tile_start, tile_layers=tile_layers,
                      corners=corners, control=control, sole=sole, offset=offset, composite=composite,
                      visible_blur=visible_blur, layer_control=blurred_layers)
    plan = RenderPlan(
        width=width, height=height, tile_size=tile_size, tiles=len(lengths),
        tiles_empty=int((lengths == 0).sum()), layers=count,
        layers_per_tile={"mean": float(lengths.mean()), "max": int(lengths.max())},
        samples_per_pixel=summary,
        max_blur_radius=float(reach_radius.max(initial=0.0)),
        aperture=("circle (concentric disc map)" if lens.aperture.is_circle else
                  f"{lens.aperture.blades}-blade polygon (Eq. 33), rotation {lens.aperture.rotation:.6g} rad"),
        pixels_composited_fraction=float((layer_count > 1).mean()),
        exact_fraction=exact_fraction, control_variate_fraction=np.count_nonzero(controlled) / controlled.size,
        layer_control_fraction=blurred_layers.pixels / controlled.size,
        weight_tables=tables,
        skipped=_skipped(lens, summary["one_ray_fraction"], exact_fraction, layer_count, lengths, layers),
        budget=budget.to_dict())
    return plan, work


@numba.njit(cache=True)
def _sole_visible(coverage, block_start, grid, reach, radii, height, width):
    first = np.full((height, width), -1, np.int64)  # the first reaching layer not clear, if any
    opaque = np.zeros((height, width), np.bool_)    # ... and it is opaque on its T
    behind = np.zeros((height, width), np.bool_)    # a layer behind ``first`` reaches the pixel
    last = -1  # the last layer that reaches the frame: nothing lies behind it
    for k in range(grid.shape[0]):
        if reach[k, 0] < reach[k, 2]:
            last = k
    for k in range(last + 1):
        col0, row0, col1, row1 = reach[k, 0], reach[k, 1], reach[k, 2], reach[k, 3]
        if col0 >= col1:
            continue
        x0, y0, w, h = grid[k, 0], grid[k, 1], grid[k, 2], grid[k, 3]
        base, radius = block_start[k], radii[k]
        # T's columns per pixel column: they do not depend on the row.
        lo_c, hi_c = np.empty(col1 - col0, np.int64), np.empty(col1 - col0, np.int64)
        for col in range(col0, col1):
            lo_c[col - col0], hi_c[col - col0] = math.floor(col - radius) - x0, math.floor(col + 1 + radius) - x0
        for row in range(row0, row1):
            lo_r, hi_r = math.floor(row - radius) - y0, math.floor(row + 1 + radius) - y0
            rows_inside = lo_r >= 0 and hi_r < h
            rows_empty = lo_r > h - 1 or hi_r < 0
            r0, r1 = min(max(lo_r, 0), h - 1), min(max(hi_r, 0), h - 1)
            for col in range(col0, col1):
                if first[row, col] >= 0:  # decided by a layer in front: only "behind" can change
                    behind[row, col] = True
                    continue
                lo, hi = lo_c[col - col0], hi_c[col - col0]
                c0, c1 = min(max(lo, 0), w - 1), min(max(hi, 0), w - 1)
                clear = rows_empty or lo > w - 1 or hi < 0 or coverage_count(coverage, base, w, 0, r0, r1, c0, c1) == 0
                if not clear:
                    first[row, col] = k
                    # The last layer is the sole one opaque or not: its opacity is not tested.
                    opaque[row, col] = (k < last and rows_inside and lo >= 0 and hi < w
                                        and coverage_count(coverage, base, w, 1, r0, r1, c0, c1) == 0)
    sole = np.empty((height, width), np.int64)
    for row in range(height):
        for col in range(width):
            k = first[row, col]
            sole[row, col] = -1 if k < 0 else (k if opaque[row, col] or not behind[row, col] else -2)
    return sole


def sole_visible_layer(layers: PackedLayers, reach: np.ndarray, radii: np.ndarray, height: int,
                       width: int) -> np.ndarray:
    """(H, W) int64: the one layer that every ray of the pixel can see, -1 where none can, -2 where several may.

    A ray of pixel (i, j) meets layer k within ``R_k`` (its largest blur) of
    its film point, so inside the texel rectangle ``T_k`` of columns
    ``floor(j - R_k) .. floor(j + 1 + R_k)`` (rows alike). Layer k is the
    pixel's sole visible layer when every reaching layer in front of it has
    alpha 0 on all of its ``T``, and layer k has alpha 1 on all of ``T_k``
    (inside its grid) or no layer behind it reaches the pixel: then every ray
    composites to layer k's texel alone, and the pixel is that layer's
    integral (``exact``). The summed-area tables of each layer's alpha built at
    packing (``layers.coverage``) make each test O(1) per pixel (compiled: one
    pass per layer over its reach).
    """
    return _sole_visible(layers.coverage, layers.block_start, layers.grid, reach, radii, int(height), int(width))


@numba.njit(cache=True)
def _sole_layer_values(sole_layer, reach_radius, plane, brightest, K, focus, control, exact, controlled):
    """The blurred pixels (reach radius > 0) whose sole visible layer is fronto-parallel with |S| <=
    EXACT_MAX_BLUR (exact: S) or tilted with, at the pixel centre, |S| <= CONTROL_MAX_BLUR, or |S| <=
    EXACT_MAX_BLUR and ``exact.control_lean`` <= CONTROL_MAX_LEAN on a layer whose ``brightest`` texel
    channel is <= CONTROL_MAX_TEXEL (control variate: S0 = ``exact.control_defocus``), row-major: (rows,
    cols, S0, layer). Sets ``control`` to S0 there, ``exact`` at the first kind and ``controlled`` at the
    second."""
    height, width = sole_layer.shape
    rows = np.empty(height * width, np.int64)
    cols = np.empty(height * width, np.int64)
    values = np.empty(height * width, np.float64)
    layer_of = np.empty(height * width, np.int64)
    size = 0
    for row in range(height):
        for col in range(width):
            k = sole_layer[row, col]
            if k < 0 or not reach_radius[row, col] > 0.0:
                continue
            a, b, c = plane[k, 0], plane[k, 1], plane[k, 2]
            if a == 0.0 and b == 0.0:
                value = K * (c - focus)
                if abs(value) > EXACT_MAX_BLUR:
                    continue
                exact[row, col] = True
            else:
                centre = K * (a * (col + 0.5) + b * (row + 0.5) + c - focus)
                if not abs(centre) <= EXACT_MAX_BLUR:
                    continue
                value = control_defocus(centre)
                if abs(centre) > CONTROL_MAX_BLUR and not (
                        brightest[k] <= CONTROL_MAX_TEXEL
                        and control_lean(centre, value, K * math.hypot(a, b)) <= CONTROL_MAX_LEAN):
                    continue
                controlled[row, col] = True
            control[row, col] = value
            rows[size], cols[size], values[size], layer_of[size] = row, col, value, k
            size += 1
    return rows[:size], cols[:size], values[:size], layer_of[:size]


def _single_layer_pixels(lens, layers, sole_layer, reach_radius, corners, control, offset):
    """Exact values and control variates where a single layer is all that every ray of a blurred
    pixel sees (``sole_visible_layer``).

    Fills ``control`` and ``offset`` in place; returns (exact mask, control mask, tables integrated).
    """
    exact, controlled = np.zeros(sole_layer.shape, bool), np.zeros(sole_layer.shape, bool)
    rows, cols, value, layer_of = _sole_layer_values(sole_layer, reach_radius, layers.plane, layers.brightest,
                                                     float(lens.K), float(lens.focus_disparity), control, exact,
                                                     controlled)
    tables = add_exact_values(rows, cols, value, layer_of, layers, lens.aperture.blades, corners, offset)
    return exact, controlled, tables


@numba.njit(cache=True)
def _sample_counts(samples):
    """(min, max, total, pixels with 1, pixels with 0) of an integer array, in one pass."""
    flat = samples.ravel()
    low = high = flat[0]
    total = ones = zeros = 0
    for value in flat:
        low, high = min(low, value), max(high, value)
        total += value
        ones += value == 1
        zeros += value == 0
    return low, high, total, ones, zeros


def summarise_samples(samples: np.ndarray) -> dict:
    low, high, total, ones, zeros = _sample_counts(samples)
    return {"min": int(low), "mean": float(total) / samples.size, "max": int(high), "total": int(total),
            "one_ray_fraction": ones / samples.size, "no_ray_fraction": zeros / samples.size}


def _skipped(lens, one_ray, exact, layer_count, tile_lengths, layers) -> list:
    """The work not done, each with its reason (``one_ray``, ``exact``: fractions of pixels)."""
    skipped = []
    count = layers.count
    empty = int((layers.grid[:, 2] == 0).sum())
    if empty:
        skipped.append(f"{empty} layer(s) with no texel of alpha > 0: they cannot change a ray")
    if lens.aperture.is_circle:
        skipped.append("polygon aperture code: the aperture is a circle")
    skipped.append(f"display transfer: the render is linear; gamma {lens.gamma:g} is applied only "
                   "for display" + (" and is the identity" if lens.gamma == 1.0 else ""))
    if one_ray:
        skipped.append(f"aperture/footprint integration on {one_ray:.1%} of pixels: only in-focus "
                       "content reaches them, one ray is exact with box texels")
    if exact:
        skipped.append(f"rays on {exact:.1%} of pixels: their rays can only see one fronto-parallel "
                       "layer, whose value is a fixed weighted sum of its texels (computed exactly)")
    single = float((layer_count == 1).mean())
    if single:
        skipped.append(f"compositing on {single:.1%} of pixels: a single layer reaches them")
    if len(tile_lengths) and count:
        culled = 1.0 - float(tile_lengths.mean()) / count
        skipped.append(f"{culled:.1%} of (tile, layer) pairs culled: the layer's blurred footprint "
                       "cannot reach the tile")
    return skipped
