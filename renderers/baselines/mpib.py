"""MPIB's bokeh tracer over RGBA planes, ported faithfully to the CPU (numba).

For comparison only; the ground truth is ``renderers.raytrace``. This is the
method of MPIB's public ray tracer (Peng et al., ECCV 2022,
``bokeh_generator.py``), restated step by step; it is faithful in its
arithmetic, not in its speed (every ray visits every layer, as on the GPU).

Aperture grid (``mpib_aperture_grid``). ``n`` points per side on [-1, 1]
*with* end points, ``u_i = 2 i / (n - 1) - 1``, kept where
``u_x^2 + u_y^2 <= 1`` (MPIB: n = 51 by default, 101 in its demo). MPIB's
aperture is a disc; for an n-blade aperture the points are further kept
inside the Eq. 33 polygon (``renderers.aperture.polygon_radius_factor``), an
extension MPIB does not have.

Rays. One ray per grid point from the pixel *centre* (no footprint
integration): the ray from pixel centre x through lens point K u meets the
layer plane at ``p = x + K (d(p) - d_f) u`` (``renderers.raytrace.layers.
hit_point``: MPIB's ray-plane intersection in depth, rewritten for a
disparity plane; MPIB's 1e-5 guards in that division are left out, they move
a hit by < 1e-5 relative and do not exist for a plane at disparity 0,
infinitely far, which MPIB's depth form cannot hold).

Compositing, per ray, layers nearest first (``composite_ray``), with the
bilinear lookup of ``renderers.baselines.planes``:

* no lookup (outside the layer): next layer;
* alpha < 0.01: skipped, the transmittance T is not changed;
* otherwise ``C += T * colour``, ``W += T * alpha``; then if alpha > 0.99
  the ray stops (the remaining ``T (1 - alpha)`` is dropped), else
  ``T *= 1 - alpha``.

Normalisation: ``pixel = C / W`` summed over the grid's rays, with no
epsilon. Where no ray met any texel with alpha >= 0.01, W = 0 and the pixel
is NaN, as in MPIB; ``GridRender.weight`` (W per ray) says where, and
``GridRender.uncovered`` counts them. Where W < 1 the colour is
renormalised by its coverage, not composited over black.

Units: pixels; output linear HDR. Sums in float64 (MPIB: float32).

References: J. Peng et al., "MPIB: An MPI-Based Bokeh Rendering Framework
for Realistic Partial Occlusion Effects", ECCV 2022; BokehMe (Peng et al.,
CVPR 2022) Eq. 33 for the polygon.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from renderers.aperture import polygon_radius_factor
from renderers.baselines.planes import bilinear_lookup, pack_planes
from renderers.errors import InvalidInput
from renderers.raytrace.layers import hit_point
from renderers.scene import Lens, Scene

#: MPIB's grid (51 per side) and its demo's (101).
MPIB_SAMPLES_PER_SIDE = (51, 101)
#: MPIB's alpha thresholds: below SKIP a lookup is ignored, above STOP the ray ends.
ALPHA_SKIP = 0.01
ALPHA_STOP = 0.99


@dataclass(frozen=True, eq=False)
class GridRender:
    """A fixed-grid render.

    linear: (H, W, 3) float32, C / W (NaN where W = 0).
    weight: (H, W) float32, accumulated alpha W divided by the number of rays (0 to 1).
    samples_per_side, rays_per_pixel: the grid, and how many of its points lie in the aperture.
    """

    linear: np.ndarray
    weight: np.ndarray
    samples_per_side: int
    rays_per_pixel: int

    @property
    def uncovered(self) -> int:
        """Pixels that no ray covered (W = 0): NaN in ``linear``."""
        return int(np.count_nonzero(self.weight == 0.0))


def mpib_aperture_grid(samples_per_side: int, blades: int = 0, rotation: float = 0.0) -> np.ndarray:
    """(n, 2) float64 lens points in [-1, 1]^2, MPIB's order (x outer, y inner), inside the aperture."""
    if not isinstance(samples_per_side, (int, np.integer)) or isinstance(samples_per_side, bool) \
            or samples_per_side < 3:
        raise InvalidInput(f"samples per side = {samples_per_side!r}: use an integer >= 3 "
                           "(MPIB's grid spans [-1, 1] with its end points)")
    points = []
    for i in range(samples_per_side):
        for j in range(samples_per_side):
            x = i * 2 / (samples_per_side - 1) - 1
            y = j * 2 / (samples_per_side - 1) - 1
            if x ** 2 + y ** 2 <= 1 and (blades == 0 or np.hypot(x, y) <= polygon_radius_factor(x, y, blades, rotation)):
                points.append((x, y))
    if not points:
        raise InvalidInput(f"samples per side = {samples_per_side} puts no grid point inside the "
                           f"{blades}-blade aperture; use a larger grid")
    return np.array(points, np.float64)


@numba.njit(cache=True, inline="always")
def composite_ray(x, y, ux, uy, layers, count, texels, start, grid, plane, K, focus, sums):
    """MPIB's front-to-back composite of one ray through ``layers[:count]`` (nearest first).

    (x, y): pixel centre, (ux, uy): unit lens point. Adds to sums = (C_r, C_g, C_b, W).
    """
    transmittance = 1.0
    for slot in range(count):
        layer = layers[slot]
        px, py = hit_point(x, y, ux, uy, K, focus, plane[layer, 0], plane[layer, 1], plane[layer, 2])
        r, g, b, alpha = bilinear_lookup(px, py, layer, texels, start, grid)
        if alpha < ALPHA_SKIP:  # includes "no lookup" (alpha = -1)
            continue
        sums[0] += r * transmittance
        sums[1] += g * transmittance
        sums[2] += b * transmittance
        sums[3] += alpha * transmittance
        if alpha > ALPHA_STOP:
            break
        transmittance *= 1.0 - alpha


@numba.njit(cache=True, inline="always")
def normalise(sums, rays, out, weight, row, col):
    """MPIB's ``C / W`` with no epsilon (NaN where W = 0); weight = W / rays."""
    for channel in range(3):
        out[row, col, channel] = sums[channel] / sums[3] if sums[3] != 0.0 else np.nan
    weight[row, col] = sums[3] / rays


@numba.njit(cache=True, parallel=True)
def _mpib_kernel(width, height, points, texels, start, grid, plane, K, focus, out, weight):
    every_layer = np.arange(start.shape[0])
    for row in numba.prange(height):
        sums = np.zeros(4)
        for col in range(width):
            sums[:] = 0.0
            for n in range(points.shape[0]):
                composite_ray(col + 0.5, row + 0.5, points[n, 0], points[n, 1], every_layer, every_layer.shape[0],
                              texels, start, grid, plane, K, focus, sums)
            normalise(sums, points.shape[0], out, weight, row, col)


def render_mpib(scene: Scene, lens: Lens, samples_per_side: int) -> GridRender:
    """Linear bokeh by MPIB's tracer (module docstring) on an ``n x n`` aperture grid."""
    scene.validate_for(lens)
    points = mpib_aperture_grid(samples_per_side, lens.aperture.blades, lens.aperture.rotation)
    planes = pack_planes(scene)
    out = np.empty((scene.height, scene.width, 3), np.float32)
    weight = np.empty((scene.height, scene.width), np.float32)
    _mpib_kernel(scene.width, scene.height, points, planes.texels, planes.start, planes.grid, planes.plane,
                 float(lens.K), float(lens.focus_disparity), out, weight)
    return GridRender(out, weight, samples_per_side, len(points))
