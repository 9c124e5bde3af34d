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
  exactly, a tilted one near focus gets a control variate (both ``exact``).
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

import numpy as np

from renderers.aperture import aperture_corners
from renderers.raytrace.budget import RayBudget, samples_for_radius
from renderers.raytrace.exact import CONTROL_MAX_BLUR, CONTROL_STEP, EXACT_MAX_BLUR, add_exact_values
from renderers.raytrace.kernel import centre_rays
from renderers.raytrace.layers import PackedLayers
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
    offset: np.ndarray         # (H, W, 4) float64 exact part of each pixel (exact module)
    composite: np.ndarray      # (H, W, 4) float64 all-in-focus composite (linear RGBA)
    visible_blur: np.ndarray   # (H, W) float64 largest |S| of the layers visible at the centre


def _largest_blur(lens: Lens, plane, x_lo, x_hi, y_lo, y_hi):
    """max |K (a x + b y + c - d_f)| over the rectangles [x_lo, x_hi] x [y_lo, y_hi] (broadcasts)."""
    a, b, c = plane
    ax_lo, ax_hi = np.minimum(a * x_lo, a * x_hi), np.maximum(a * x_lo, a * x_hi)
    by_lo, by_hi = np.minimum(b * y_lo, b * y_hi), np.maximum(b * y_lo, b * y_hi)
    low = lens.K * (ax_lo + by_lo + c - lens.focus_disparity)
    high = lens.K * (ax_hi + by_hi + c - lens.focus_disparity)
    return np.maximum(np.abs(low), np.abs(high))


def plan_work(width: int, height: int, layers: PackedLayers, lens: Lens, budget: RayBudget,
              tile_size: int = DEFAULT_TILE_SIZE) -> tuple[RenderPlan, WorkArrays]:
    count = layers.count
    reach_radius = np.zeros((height, width), np.float64)
    layer_count = np.zeros((height, width), np.int32)
    reach = np.zeros((count, 4), np.int64)
    radii = np.zeros(count, np.float64)
    for k in range(count):
        x0, y0, w, h = (int(v) for v in layers.grid[k])
        plane = tuple(layers.plane[k])
        if w == 0:
            continue  # no coverage: reach stays empty
        radius = float(_largest_blur(lens, plane, x0, x0 + w, y0, y0 + h))
        radii[k] = radius
        col0 = max(0, math.floor(x0 - radius))
        row0 = max(0, math.floor(y0 - radius))
        col1 = min(width, math.ceil(x0 + w + radius))
        row1 = min(height, math.ceil(y0 + h + radius))
        if col0 >= col1 or row0 >= row1:
            continue  # cannot reach the frame: reach stays empty
        reach[k] = (col0, row0, col1, row1)
        window = (slice(row0, row1), slice(col0, col1))
        layer_count[window] += 1
        if plane[0] == 0.0 and plane[1] == 0.0:
            reach_radius[window] = np.maximum(reach_radius[window], radius)
            continue
        # The part of the grid within R_k of each pixel square, as separable intervals.
        cols = np.arange(col0, col1, dtype=np.float64)
        rows = np.arange(row0, row1, dtype=np.float64)
        x_lo = np.maximum(x0, cols - radius)[None, :]
        x_hi = np.minimum(x0 + w, cols + 1 + radius)[None, :]
        y_lo = np.maximum(y0, rows - radius)[:, None]
        y_hi = np.minimum(y0 + h, rows + 1 + radius)[:, None]
        local = _largest_blur(lens, plane, x_lo, x_hi, y_lo, y_hi)
        reach_radius[window] = np.maximum(reach_radius[window], local)
    tiles_x = -(-width // tile_size)
    tiles_y = -(-height // tile_size)
    tile_lists = []
    for ty in range(tiles_y):
        for tx in range(tiles_x):
            c0, r0 = tx * tile_size, ty * tile_size
            c1, r1 = min(width, c0 + tile_size), min(height, r0 + tile_size)
            hits = (reach[:, 0] < c1) & (reach[:, 2] > c0) & (reach[:, 1] < r1) & (reach[:, 3] > r0)
            tile_lists.append(np.flatnonzero(hits))
    lengths = np.array([len(t) for t in tile_lists], np.int64)
    tile_start = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    tile_layers = np.concatenate(tile_lists).astype(np.int64) if lengths.sum() else np.zeros(0, np.int64)

    corners = aperture_corners(lens.aperture.blades, lens.aperture.rotation)
    composite = np.zeros((height, width, 4), np.float64)
    visible_blur = np.zeros((height, width), np.float64)
    centre_rays(width, height, tile_size, reach, tile_start, tile_layers, layers.texels, layers.start,
                layers.grid, layers.plane, float(lens.K), float(lens.focus_disparity), composite,
                visible_blur)
    control = np.full((height, width), np.nan)
    offset = np.zeros((height, width, 4), np.float64)
    sole = np.full((height, width), -2, np.int64)
    if budget.exact:
        sole = sole_visible_layer(layers, reach, radii, height, width)
        exact, controlled, tables = _single_layer_pixels(lens, layers, sole, reach_radius, corners,
                                                         control, offset)
    else:
        exact, controlled, tables = np.zeros((height, width), bool), np.zeros((height, width), bool), 0
    if budget.targeted:
        samples = samples_for_radius(visible_blur, layer_count > 0, budget.pilot_quality,
                                     budget.max_rays_per_pixel, blurred=reach_radius > 0.0)
    else:
        samples = samples_for_radius(reach_radius, layer_count > 0, budget.pilot_quality,
                                     budget.max_rays_per_pixel)
    samples[exact] = 0

    work = WorkArrays(samples=samples, reach=reach, tile_start=tile_start, tile_layers=tile_layers,
                      corners=corners, control=control, sole=sole, offset=offset, composite=composite,
                      visible_blur=visible_blur)
    plan = RenderPlan(
        width=width, height=height, tile_size=tile_size, tiles=len(tile_lists),
        tiles_empty=int((lengths == 0).sum()), layers=count,
        layers_per_tile={"mean": float(lengths.mean()), "max": int(lengths.max())},
        samples_per_pixel=summarise_samples(samples),
        max_blur_radius=float(reach_radius.max(initial=0.0)),
        aperture=("circle (concentric disc map)" if lens.aperture.is_circle else
                  f"{lens.aperture.blades}-blade polygon (Eq. 33), rotation {lens.aperture.rotation:.6g} rad"),
        pixels_composited_fraction=float((layer_count > 1).mean()),
        exact_fraction=float(exact.mean()), control_variate_fraction=float(controlled.mean()),
        weight_tables=tables,
        skipped=_skipped(lens, samples, layer_count, lengths, layers, exact),
        budget=budget.to_dict())
    return plan, work


def _window_counts(table, rows0, rows1, cols0, cols1):
    """Counts in the inclusive texel rectangles [rows0, rows1] x [cols0, cols1] from a summed-area table."""
    return table[rows1 + 1, cols1 + 1] - table[rows0, cols1 + 1] - table[rows1 + 1, cols0] + table[rows0, cols0]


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
    integral (``exact``). Summed-area tables make each test O(1) per pixel.
    """
    undecided = np.ones((height, width), bool)      # every reaching layer so far is clear
    first = np.full((height, width), -1, np.int64)  # the first layer not clear, if any
    opaque = np.zeros((height, width), bool)        # ... and it is opaque on its T
    behind = np.zeros((height, width), bool)        # a layer behind ``first`` reaches the pixel
    for k in range(layers.count):
        col0, row0, col1, row1 = (int(v) for v in reach[k])
        if col0 >= col1:
            continue
        window = (slice(row0, row1), slice(col0, col1))
        behind[window] |= first[window] >= 0
        x0, y0, w, h = (int(v) for v in layers.grid[k])
        alpha = layers.texels[layers.start[k]:layers.start[k] + w * h, 3].reshape(h, w)
        radius = radii[k]
        cols, rows = np.arange(col0, col1), np.arange(row0, row1)
        lo_c, hi_c = np.floor(cols - radius).astype(np.int64) - x0, np.floor(cols + 1 + radius).astype(np.int64) - x0
        lo_r, hi_r = np.floor(rows - radius).astype(np.int64) - y0, np.floor(rows + 1 + radius).astype(np.int64) - y0
        inside = ((lo_r >= 0) & (hi_r < h))[:, None] & ((lo_c >= 0) & (hi_c < w))[None, :]
        clip_c0, clip_c1 = np.clip(lo_c, 0, w - 1), np.clip(hi_c, 0, w - 1)
        clip_r0, clip_r1 = np.clip(lo_r, 0, h - 1), np.clip(hi_r, 0, h - 1)
        empty = ((lo_r > h - 1) | (hi_r < 0))[:, None] | ((lo_c > w - 1) | (hi_c < 0))[None, :]
        sums = [np.pad(np.cumsum(np.cumsum(mask, axis=0, dtype=np.int64), axis=1), ((1, 0), (1, 0)))
                for mask in (alpha != 0.0, alpha != 1.0)]
        r0, r1, c0, c1 = clip_r0[:, None], clip_r1[:, None], clip_c0[None, :], clip_c1[None, :]
        clear = empty | (_window_counts(sums[0], r0, r1, c0, c1) == 0)
        solid = inside & (_window_counts(sums[1], r0, r1, c0, c1) == 0)
        newly = undecided[window] & ~clear
        first[window] = np.where(newly, k, first[window])
        opaque[window] = np.where(newly, solid, opaque[window])
        undecided[window] &= clear
    return np.where(first < 0, -1, np.where(opaque | ~behind, first, -2))


def _single_layer_pixels(lens, layers, sole_layer, reach_radius, corners, control, offset):
    """Exact values and control variates where a single layer is all that every ray of a blurred
    pixel sees (``sole_visible_layer``).

    Fills ``control`` and ``offset`` in place; returns (exact mask, control mask, tables integrated).
    """
    height, width = sole_layer.shape
    exact = np.zeros((height, width), bool)
    tables = 0
    blades = lens.aperture.blades
    pixels = []
    for k in np.unique(sole_layer[(sole_layer >= 0) & (reach_radius > 0.0)]):
        rows, cols = np.nonzero((sole_layer == k) & (reach_radius > 0.0))
        a, b, c = layers.plane[k]
        if a == 0.0 and b == 0.0:
            defocus = lens.K * (c - lens.focus_disparity)
            if abs(defocus) > EXACT_MAX_BLUR:
                continue
            value = np.full(len(rows), defocus)
            exact[rows, cols] = True
        else:
            centre = lens.K * (a * (cols + 0.5) + b * (rows + 0.5) + c - lens.focus_disparity)
            near = np.abs(centre) <= CONTROL_MAX_BLUR
            rows, cols = rows[near], cols[near]
            value = np.round(centre[near] / CONTROL_STEP) * CONTROL_STEP
        control[rows, cols] = value
        pixels.append((rows, cols, value, np.full(len(rows), k)))
    if pixels:
        rows, cols, value, layer_of = (np.concatenate(part) for part in zip(*pixels))
        tables = add_exact_values(rows, cols, value, layer_of, layers, blades, corners, offset)
    controlled = np.isfinite(control) & ~exact
    return exact, controlled, tables


def summarise_samples(samples: np.ndarray) -> dict:
    return {"min": int(samples.min()), "mean": float(samples.mean()), "max": int(samples.max()),
            "total": int(samples.sum(dtype=np.int64)),
            "one_ray_fraction": float((samples == 1).mean()),
            "no_ray_fraction": float((samples == 0).mean())}


def _skipped(lens, samples, layer_count, tile_lengths, layers, exact) -> list:
    """The work not done, each with its reason."""
    skipped = []
    count = layers.count
    empty = int((layers.grid[:, 2] == 0).sum())
    if empty:
        skipped.append(f"{empty} layer(s) with no texel of alpha > 0: they cannot change a ray")
    if lens.aperture.is_circle:
        skipped.append("polygon aperture code: the aperture is a circle")
    skipped.append(f"display transfer: the render is linear; gamma {lens.gamma:g} is applied only "
                   "for display" + (" and is the identity" if lens.gamma == 1.0 else ""))
    one_ray = float((samples == 1).mean())
    if one_ray:
        skipped.append(f"aperture/footprint integration on {one_ray:.1%} of pixels: only in-focus "
                       "content reaches them, one ray is exact with box texels")
    if exact.any():
        skipped.append(f"rays on {exact.mean():.1%} of pixels: their rays can only see one fronto-parallel "
                       "layer, whose value is a fixed weighted sum of its texels (computed exactly)")
    single = float((layer_count == 1).mean())
    if single:
        skipped.append(f"compositing on {single:.1%} of pixels: a single layer reaches them")
    if len(tile_lengths) and count:
        culled = 1.0 - float(tile_lengths.mean()) / count
        skipped.append(f"{culled:.1%} of (tile, layer) pairs culled: the layer's blurred footprint "
                       "cannot reach the tile")
    return skipped
