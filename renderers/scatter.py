"""The classical scattering renderer (Alg. 2, Eq. 33) and the dilated defocus map (Alg. 3).

Both come out of one race-free numba *gather* pass: every output pixel p_j
sums over the source pixels p_i that can reach it, which equals Alg. 2's
scatter form (``renderers.scatter_reference``) term by term.

Alg. 2, with ``l_ij = |p_j - p_i|`` in pixels and ``r_i = |S_i|``::

    w_ij = (0.5 + 0.5 tanh(4 (r_i k_ij - l_ij))) / (r_i^2 + 0.2)
    C_j = sum_i w_ij I_i^gamma,   W_j = sum_i w_ij,   B_j = (C_j / W_j)^(1/gamma)

(the paper prints the inner loop variable as p_i; it is the neighbour p_j).
``k_ij`` is Eq. 33's polygon factor (``renderers.aperture.polygon_radius_factor``)
in the direction ``(dx, dy) = (x_j - x_i, y_j - y_i)`` from the source to
the pixel it lights, so a source spreads into the n-gon with a vertex at
angle ``-rotation``; the circle has ``k = 1``. As in BokehMe, every source
uses this unreflected shape whatever the sign of S (docs/conventions.md).
The ``r_i^2`` in the denominator is not scaled by ``k``: Eq. 33 multiplies
only the ``r_i`` of the soft step.

Alg. 3: ``S^d_j = max(S_j, max {S_i : l_ij < r_i k_ij})``. The paper writes
``1(l_ij / r_i < 1) * S_i`` inside the max; taken literally, the zero of
the indicator would clamp every negative S^d to 0 around each pixel, so the
indicator is read as a filter (only sources whose hard aperture covers p_j
compete). ``S^d`` starts as ``S``.

Traversal range. The soft step has a tail past ``r k``; a source lights
the pixels with ``l < r + TAIL_MARGIN`` (k <= 1). There the step is
``1 / (1 + e^32) = 1.3e-14`` of its peak. The worst ratio of cut-off light
to W_j is a 200 px pixel (own weight >= 0.5 / (200^2 + 0.2)) ringed by
sources of tiny radius (weight up to 1 / 0.2): about 2 pi 4.5 of them lose
<= 1.3e-14 / 0.2 each, 1.4e-7 of the result, inside the 1e-6 budget.
Inside ``r cos(pi / n) - CORE_MARGIN`` (the inscribed circle) the step
equals 1 to within 1 / (1 + e^20) = 2.1e-9 relative, so it is taken as 1 there
without evaluating tanh or Eq. 33. A source in exact focus (r = 0) is a point:
it lights only its own pixel, with the step's value at l = 0, 0.5 / 0.2,
so S = 0 everywhere returns the input exactly (the tail would otherwise
leak 1.4e-4 of each pixel into its neighbours).

Search window. Pixels are grouped in TILE x TILE tiles; each tile gets the
largest radius among the source tiles that can reach it, and its pixels
gather from a square of that radius plus the tail. Large blur is thus paid
for only near large blur.

Units and conventions: image in display space (>= 0, HDR allowed), signed
defocus in pixels of blur radius, positive in front of the focal plane; the
result is display space again. See docs/conventions.md.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from renderers.aperture import polygon_radius_factor
from renderers.color import to_display, to_linear
from renderers.errors import InvalidInput
from renderers.scene import Aperture

#: Pixels past ``r`` where the soft step is cut (step value 1.3e-14 there).
TAIL_MARGIN = 4.0
#: Pixels inside the inscribed radius where the soft step is taken as exactly 1.
CORE_MARGIN = 2.5
#: Side of the square tiles that share one search window.
TILE = 16
#: Alg. 2's regulariser of the energy normalisation ``1 / (r^2 + 0.2)``.
NORM_EPSILON = 0.2


def validate_scatter_inputs(image_display, signed_defocus, gamma, aperture):
    """Check Alg. 2's inputs once; return (image float32 (H, W, 3), defocus float32 (H, W))."""
    image = np.asarray(image_display)
    defocus = np.asarray(signed_defocus)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise InvalidInput(f"image_display must be an (H, W, 3) array, got shape {image.shape}")
    if defocus.shape != image.shape[:2]:
        raise InvalidInput(
            f"signed_defocus has shape {defocus.shape} but the image is {image.shape[:2]}: "
            "pass one defocus value per pixel")
    image = np.ascontiguousarray(image, dtype=np.float32)
    defocus = np.ascontiguousarray(defocus, dtype=np.float32)
    if not np.all(np.isfinite(image)) or image.min() < 0.0:
        raise InvalidInput("image_display holds NaN, infinite or negative values; "
                           "pass display-space colour >= 0")
    if not np.all(np.isfinite(defocus)):
        raise InvalidInput("signed_defocus holds NaN or infinite values; pass finite pixels of blur")
    if not isinstance(gamma, (int, float, np.floating, np.integer)) or not math.isfinite(gamma) \
            or gamma < 1.0:
        raise InvalidInput(f"gamma = {gamma!r}: use a finite gamma >= 1 (1 = no transfer)")
    if not isinstance(aperture, Aperture):
        raise InvalidInput("aperture must be a renderers.scene.Aperture (circle or n blades)")
    return image, defocus


def scatter_render(image_display, signed_defocus, gamma, aperture=Aperture()):
    """Alg. 2 + Alg. 3: (bokeh_display (H, W, 3) float32, dilated_defocus (H, W) float32).

    image_display: all-in-focus image in display space, ``linear ** (1/gamma)``.
    signed_defocus: S = K (d - d_f) in pixels, positive in front of the focus.
    gamma: >= 1; Alg. 2 blends ``image ** gamma`` and returns ``(C / W) ** (1/gamma)``.
    aperture: ``renderers.scene.Aperture``; polygons by Eq. 33.
    """
    image, defocus = validate_scatter_inputs(image_display, signed_defocus, gamma, aperture)
    linear = to_linear(image, float(gamma))
    radius = np.abs(defocus).astype(np.float64)
    window = _tile_windows(radius)
    bokeh_linear = np.empty(image.shape, np.float32)
    dilated = np.empty(defocus.shape, np.float32)
    lit_by_itself = np.empty(defocus.shape, np.bool_)
    _gather(linear, defocus, radius, window, aperture.blades, float(aperture.rotation),
            bokeh_linear, dilated, lit_by_itself)
    # A pixel that only its own light reaches is its input: skipping the
    # gamma round trip keeps it bit-exact (in focus returns the input).
    bokeh_display = np.where(lit_by_itself[..., None], image, to_display(bokeh_linear, float(gamma)))
    return bokeh_display, dilated


@numba.njit(cache=True)
def _tile_windows(radius):
    """Per output tile, the largest radius of any source tile that can reach it."""
    height, width = radius.shape
    tiles_y = (height + TILE - 1) // TILE
    tiles_x = (width + TILE - 1) // TILE
    tile_radius = np.zeros((tiles_y, tiles_x))
    for y in range(height):
        for x in range(width):
            ty, tx = y // TILE, x // TILE
            tile_radius[ty, tx] = max(tile_radius[ty, tx], radius[y, x])
    window = np.zeros((tiles_y, tiles_x))
    for ty in range(tiles_y):
        for tx in range(tiles_x):
            reach_radius = tile_radius[ty, tx]
            if reach_radius == 0.0:
                continue
            # Capped by the frame so that huge radii do not overflow the tile count.
            span = int(math.ceil(min(reach_radius + TAIL_MARGIN, height + width) / TILE))
            for oy in range(max(ty - span, 0), min(ty + span + 1, tiles_y)):
                for ox in range(max(tx - span, 0), min(tx + span + 1, tiles_x)):
                    window[oy, ox] = max(window[oy, ox], reach_radius)
    return window


@numba.njit(cache=True, parallel=True)
def _gather(linear, defocus, radius, window, blades, rotation, out_linear, out_dilated, out_alone):
    height, width = defocus.shape
    inscribed = math.cos(math.pi / blades) if blades > 0 else 1.0
    # Per-source constants: squared outer reach, squared core radius, 1 / (r^2 + 0.2).
    outer_sq = np.empty((height, width))
    core_sq = np.empty((height, width))
    norm = np.empty((height, width))
    for y in numba.prange(height):
        for x in range(width):
            r = radius[y, x]
            outer_sq[y, x] = (r + TAIL_MARGIN) ** 2 if r > 0.0 else 0.0
            core = r * inscribed - CORE_MARGIN
            core_sq[y, x] = core * core if core > 0.0 else -1.0
            norm[y, x] = 1.0 / (r * r + NORM_EPSILON)
    for y in numba.prange(height):
        for x in range(width):
            reach = window[y // TILE, x // TILE]
            half = 0 if reach == 0.0 else int(math.ceil(min(reach + TAIL_MARGIN, height + width)))
            total_weight = 0.0
            red = 0.0
            green = 0.0
            blue = 0.0
            dilated = defocus[y, x]
            alone = True
            for source_y in range(max(y - half, 0), min(y + half + 1, height)):
                dy = y - source_y
                for source_x in range(max(x - half, 0), min(x + half + 1, width)):
                    dx = x - source_x
                    distance_sq = dx * dx + dy * dy
                    if distance_sq > outer_sq[source_y, source_x]:
                        continue
                    if distance_sq <= core_sq[source_y, source_x]:
                        step = 1.0
                        covered = True
                    else:
                        distance = math.sqrt(distance_sq)
                        reach_here = radius[source_y, source_x]
                        if blades > 0:
                            reach_here *= polygon_radius_factor(float(dx), float(dy), blades, rotation)
                        step = 0.5 + 0.5 * math.tanh(4.0 * (reach_here - distance))
                        covered = distance < reach_here
                    weight = step * norm[source_y, source_x]
                    if weight > 0.0 and distance_sq > 0:
                        alone = False
                    total_weight += weight
                    red += weight * linear[source_y, source_x, 0]
                    green += weight * linear[source_y, source_x, 1]
                    blue += weight * linear[source_y, source_x, 2]
                    if covered and defocus[source_y, source_x] > dilated:
                        dilated = defocus[source_y, source_x]
            if total_weight > 0.0:
                out_linear[y, x, 0] = red / total_weight
                out_linear[y, x, 1] = green / total_weight
                out_linear[y, x, 2] = blue / total_weight
            else:
                # Unreachable for finite float32 defocus (the own weight is >= 0.5 / (r^2 + 0.2)).
                out_linear[y, x, 0] = linear[y, x, 0]
                out_linear[y, x, 1] = linear[y, x, 1]
                out_linear[y, x, 2] = linear[y, x, 2]
            out_dilated[y, x] = dilated
            out_alone[y, x] = alone
