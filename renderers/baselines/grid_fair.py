"""MPIB's fixed-grid method written as well as the project's tracer: the honest speed baseline.

Same rays, lookup, compositing and normalisation as ``renderers.baselines.
mpib`` (MPIB's grid with end points, bilinear lookup at the pixel centre,
its alpha thresholds, ``C / W`` with NaN where nothing was hit), so the image
is ``render_mpib``'s up to float rounding. What changes is the work:

* Trimmed layers: each layer is packed cropped to the bounding box of its
  texels with alpha > 0 grown by one texel (clipped to its grid). MPIB's
  bilinear lookup reads alpha 0 on both sides of that crop's edge, so no
  ray's lookup changes (``renderers.baselines.planes``).
* Layer culling per tile (16 x 16 pixels): a ray from pixel centre x meets a
  layer at ``p = x + K (d(p) - d_f) u`` with ``|u| <= 1``, so it can only
  read a layer whose packed rectangle, grown by the layer's reach
  ``R = K max |d - d_f|`` over it (a plane's extremes lie at its corners),
  contains x; each tile traces only the layers whose grown rectangles meet
  it (grown by one more pixel against rounding), nearest first.
* Early exit: MPIB's own (a ray stops at its first lookup with alpha >
  0.99), kept.
* One ray where all rays are equal: in a tile whose layers all have reach 0
  (K = 0, or every layer at the focal disparity) every grid ray meets the
  same points, and C / W of one ray is that of all of them.
* Tiles run in parallel (numba ``prange``); each pixel's sums depend only on
  its own rays, so the image does not depend on the thread count.

``render_scrambled_points`` keeps all of this and replaces the grid by each
pixel's own Owen-scrambled Sobol points through the tracer's aperture map
(the tracer's split-0 points), so that the two differ in the point set
alone (``datagen bench gap``).

References: J. Peng et al., MPIB, ECCV 2022 (the method); BokehMe (Peng et
al., CVPR 2022) Eq. 33 for the polygon aperture.
"""
from __future__ import annotations


import numba
import numpy as np

from renderers.aperture import aperture_corners, sample_aperture
from renderers.baselines.mpib import GridRender, composite_ray, mpib_aperture_grid, normalise
from renderers.baselines.planes import pack_planes
from renderers.errors import InvalidInput
from renderers.raytrace.sampling import advance, coordinate, scramble_seeds, seek
from renderers.scene import Lens, Scene, rect_corners

#: Pixels per side of a culling tile.
TILE = 16


def transparent_margin_crops(scene: Scene) -> list[tuple[int, int, int, int]]:
    """Per layer (row0, row1, col0, col1): the covered texels' bounding box grown by one texel."""
    crops = []
    for layer in scene.layers:
        covered = layer.rgba[..., 3] > 0.0
        rows, cols = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
        if len(rows) == 0:
            crops.append((0, 0, 0, 0))
            continue
        crops.append((max(rows[0] - 1, 0), min(rows[-1] + 2, layer.height),
                      max(cols[0] - 1, 0), min(cols[-1] + 2, layer.width)))
    return crops


def layer_reach(grid: np.ndarray, plane: np.ndarray, lens: Lens) -> np.ndarray:
    """(L,) float64 largest blur radius K |d - d_f| (px) over each packed rectangle (0 when empty)."""
    reach = np.zeros(len(grid))
    for index, ((x0, y0, w, h), (a, b, c)) in enumerate(zip(grid, plane)):
        if w and h:
            xs, ys = rect_corners(x0, y0, x0 + w + 1, y0 + h + 1)  # lookups reach x0 + w + 0.5
            reach[index] = lens.K * np.abs(a * xs + b * ys + c - lens.focus_disparity).max()
    return reach


@numba.njit(cache=True)
def _scrambled_points(seed, row, col, blades, corners, state, seeds, out):
    """Fill ``out`` (n, 2) with the pixel's first n aperture points of the tracer's sampler: Sobol
    dimensions 0-1, Owen-scrambled with the pixel's split-0 seeds, through its aperture map
    (``state``, ``seeds``: scratch of 4 uint64 each)."""
    seeds[0], seeds[1], seeds[2], seeds[3] = scramble_seeds(seed, row, col, 0)
    seek(0, state)
    for n in range(out.shape[0]):
        if n > 0:
            advance(n, state)
        out[n, 0], out[n, 1] = sample_aperture(coordinate(state, seeds, 0), coordinate(state, seeds, 1), blades,
                                               corners)


@numba.njit(cache=True, parallel=True)
def _grid_fair_kernel(width, height, points, texels, start, grid, plane, reach, K, focus, out, weight, seed, blades,
                      corners):
    """seed < 0: every pixel's rays through ``points``; else through its own ``_scrambled_points``
    (as many as ``points`` has rows)."""
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    layer_count = start.shape[0]
    for tile in numba.prange(tiles_x * tiles_y):
        tx0 = (tile % tiles_x) * TILE
        ty0 = (tile // tiles_x) * TILE
        tx1 = min(tx0 + TILE, width)
        ty1 = min(ty0 + TILE, height)
        layers = np.empty(layer_count, np.int64)
        count = 0
        tile_reach = 0.0
        for layer in range(layer_count):
            w = grid[layer, 2]
            h = grid[layer, 3]
            if w == 0 or h == 0:
                continue
            grow = reach[layer] + 1.0
            # Pixel centres tx0 + 0.5 .. tx1 - 0.5 against lookups [x0 + 0.5, x0 + w + 0.5) grown by the reach.
            if tx1 - 0.5 < grid[layer, 0] + 0.5 - grow or tx0 + 0.5 >= grid[layer, 0] + w + 0.5 + grow:
                continue
            if ty1 - 0.5 < grid[layer, 1] + 0.5 - grow or ty0 + 0.5 >= grid[layer, 1] + h + 0.5 + grow:
                continue
            layers[count] = layer
            count += 1
            tile_reach = max(tile_reach, reach[layer])
        rays = points.shape[0] if tile_reach > 0.0 else 1
        sums = np.zeros(4)
        # Zeros: a tile of reach 0 traces its one ray through u = 0, which meets what every ray meets.
        pixel_points = np.zeros_like(points) if seed >= 0 else points
        state, seeds = np.zeros(4, np.uint64), np.zeros(4, np.uint64)
        for row in range(ty0, ty1):
            for col in range(tx0, tx1):
                sums[:] = 0.0
                if seed >= 0 and rays > 1:
                    _scrambled_points(seed, row, col, blades, corners, state, seeds, pixel_points)
                for n in range(rays):
                    composite_ray(col + 0.5, row + 0.5, pixel_points[n, 0], pixel_points[n, 1], layers, count,
                                  texels, start, grid, plane, K, focus, sums)
                normalise(sums, rays, out, weight, row, col)


def render_grid_fair(scene: Scene, lens: Lens, samples_per_side: int) -> GridRender:
    """Linear bokeh by MPIB's method (module docstring) on an ``n x n`` aperture grid."""
    scene.validate_for(lens)
    points = mpib_aperture_grid(samples_per_side, lens.aperture.blades, lens.aperture.rotation)
    out, weight = _render(scene, lens, points, -1)
    return GridRender(out, weight, samples_per_side, len(points))


def render_scrambled_points(scene: Scene, lens: Lens, rays_per_pixel: int, seed: int = 0) -> GridRender:
    """grid-fair with its grid replaced by ``rays_per_pixel`` points per pixel of the tracer's own
    sampler (``renderers.raytrace.sampling``: scrambled Sobol, per pixel, through the area-preserving
    aperture map): the same rays from the pixel centre, lookups, thresholds and ``C / W``, so that
    against ``render_grid_fair`` at the same count only the point set differs. For measurement
    (``datagen bench gap``); ``samples_per_side`` of the result is 0 (no grid)."""
    for name, value, least in (("rays_per_pixel", rays_per_pixel, 1), ("seed", seed, 0)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < least:
            raise InvalidInput(f"{name} = {value!r}: use an integer >= {least}")
    scene.validate_for(lens)
    out, weight = _render(scene, lens, np.zeros((int(rays_per_pixel), 2)), int(seed))
    return GridRender(out, weight, 0, int(rays_per_pixel))


def _render(scene: Scene, lens: Lens, points: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(C / W, W / rays) of ``_grid_fair_kernel`` over the scene's trimmed planes."""
    planes = pack_planes(scene, transparent_margin_crops(scene))
    reach = layer_reach(planes.grid, planes.plane, lens)
    out = np.empty((scene.height, scene.width, 3), np.float32)
    weight = np.empty((scene.height, scene.width), np.float32)
    _grid_fair_kernel(scene.width, scene.height, points, planes.texels, planes.start, planes.grid,
                      planes.plane, reach, float(lens.K), float(lens.focus_disparity), out, weight, seed,
                      int(lens.aperture.blades), aperture_corners(lens.aperture.blades, lens.aperture.rotation))
    return out, weight


