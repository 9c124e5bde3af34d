"""The peers' method (MPIB, BokehDiff): a fixed grid of aperture samples, every pixel, every layer.

For comparison only; the ground truth is ``renderers.raytrace``. Per output
pixel, rays leave the pixel *centre* (no footprint integration) through the
points of a regular ``grid_size x grid_size`` grid on [-1, 1]^2 that fall
inside the unit aperture (disc, or the Eq. 33 polygon), meet every layer at
its thin-lens hit point (same geometry as the tracer,
``renderers.raytrace.layers.hit_point``), and composite front to back through
all layers with no culling and no early exit. The pixel is the mean over
the grid rays, premultiplied linear RGB over black. Every pixel uses the
same grid, which is what shows as ghost copies at large blur.

MPIB divides by the accumulated weight without an epsilon (NaN where no ray
hits anything); here the divisor is the number of grid points inside the
aperture, which is checked to be >= 1, so the result is always finite.
Units: pixels; output linear HDR like the tracer's.
"""
from __future__ import annotations

import numba
import numpy as np

from renderers.aperture import polygon_radius_factor
from renderers.errors import InvalidInput
from renderers.raytrace.layers import hit_point, pack_layers, texel_at
from renderers.scene import Lens, Scene

#: MPIB's grid (51) and its demo's (101).
MPIB_GRID_SIZES = (51, 101)


def aperture_grid(grid_size: int, blades: int, rotation: float) -> np.ndarray:
    """(n, 2) grid points (cell centres of [-1, 1]^2) inside the unit aperture."""
    if not isinstance(grid_size, (int, np.integer)) or grid_size < 1:
        raise InvalidInput(f"grid_size = {grid_size!r}: use an integer >= 1")
    centres = (np.arange(grid_size) + 0.5) * (2.0 / grid_size) - 1.0
    uy, ux = np.meshgrid(centres, centres, indexing="ij")
    ux, uy = ux.ravel(), uy.ravel()
    limit = np.array([polygon_radius_factor(x, y, blades, rotation) for x, y in zip(ux, uy)])
    inside = np.hypot(ux, uy) <= limit
    if not inside.any():
        raise InvalidInput(f"grid_size = {grid_size} puts no point inside the aperture; use a larger grid")
    return np.stack([ux[inside], uy[inside]], axis=1)


@numba.njit(cache=True, parallel=True)
def _grid_kernel(width, height, points, texels, start, grid, plane, K, focus, out):
    layers = start.shape[0]
    for row in numba.prange(height):
        for col in range(width):
            r = g = b = 0.0
            for n in range(points.shape[0]):
                transmittance = 1.0
                for layer in range(layers):
                    px, py = hit_point(col + 0.5, row + 0.5, points[n, 0], points[n, 1], K, focus,
                                       plane[layer, 0], plane[layer, 1], plane[layer, 2])
                    texel = texel_at(px, py, layer, start, grid)
                    if texel >= 0:
                        r += transmittance * texels[texel, 0]
                        g += transmittance * texels[texel, 1]
                        b += transmittance * texels[texel, 2]
                        transmittance *= 1.0 - texels[texel, 3]
            out[row, col, 0] = r / points.shape[0]
            out[row, col, 1] = g / points.shape[0]
            out[row, col, 2] = b / points.shape[0]


def render_grid(scene: Scene, lens: Lens, grid_size: int) -> np.ndarray:
    """(H, W, 3) float32 linear bokeh by the fixed-grid method (see module docstring)."""
    scene.validate_for(lens)
    points = aperture_grid(grid_size, lens.aperture.blades, lens.aperture.rotation)
    layers = pack_layers(scene)
    out = np.zeros((scene.height, scene.width, 3), np.float32)
    _grid_kernel(scene.width, scene.height, points, layers.texels, layers.start, layers.grid,
                 layers.plane, float(lens.K), float(lens.focus_disparity), out)
    return out
