"""The peers' method, a fixed grid of aperture rays from each pixel centre, in two implementations.

* ``mpib``: a faithful CPU port of MPIB's bokeh tracer over RGBA planes
  (Peng et al., ECCV 2022, ``bokeh_generator.py``): its grid with end
  points, bilinear lookup, alpha thresholds and normalisation by the
  accumulated weight, every layer for every ray.
* ``grid_fair``: the same arithmetic written as well as the project's own
  tracer (trimmed layers, layer culling per tile, parallel tiles), the
  honest speed baseline. Its images equal ``mpib``'s up to float rounding.
  ``render_scrambled_points`` is its rays through the tracer's own
  per-pixel scrambled points instead of the grid (``datagen bench gap``).

Both are for comparison only; the ground truth is ``renderers.raytrace``.
``planes`` holds what both read: the packed planes and MPIB's lookup.
"""
from renderers.baselines.grid_fair import render_grid_fair, render_scrambled_points
from renderers.baselines.mpib import GridRender, mpib_aperture_grid, render_mpib

__all__ = ["GridRender", "mpib_aperture_grid", "render_grid_fair", "render_mpib", "render_scrambled_points"]
