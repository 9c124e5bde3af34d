"""Ground truth: the thin-lens layered ray tracer (BokehMe Sec. 3, "simplified ray tracing").

Model (units: pixels; conventions in docs/conventions.md)
---------------------------------------------------------
The bokeh image of a layered scene through a thin lens with blur scale K
(pixels per unit disparity) focused at disparity d_f. Output pixel (i, j) is

    B(i, j) = 1/|F| 1/|A|  integral over x in F, u in A of  L(x, u)  dx du

with F = [j, j+1) x [i, i+1) the pixel's footprint (a box pixel filter) and
A the unit aperture: the disc, or the n-gon of Eq. 33 inscribed in it with a
vertex at angle -phi (``renderers.aperture.sample_aperture`` samples it
uniformly). The ray (x, u) meets layer k where

    p = x + K (d_k(p) - d_f) u,        S_k = K (d_k - d_f) signed defocus (px, > 0 in front),

closed form for a constant-disparity layer and a 2x2 Sherman-Morrison solve
for a plane layer (``layers.hit_point``; the determinant is >= 1 - K|grad d|
> 0.1 by ``Scene.validate_for``, so never NaN). L(x, u) composites the box
texels (nearest) that the ray meets, premultiplied linear RGBA, front to
back (nearest layer first) until it is opaque, over black. Hence the point
behind the focal plane images as the aperture shape and one in front as
its point reflection, and with every layer in focus (S = 0) the result is
exactly ``renderers.composite.composite_all_in_focus(scene).linear``.

Output is linear HDR (premultiplied over black, may exceed 1) with its
coverage alpha; the display image is ``renderers.color.to_display(linear,
gamma)`` = ``linear ** (1 / gamma)``, which this package never applies.

Estimation (details in docs/raytrace.md): per pixel, a deterministic 4D
low-discrepancy pattern (``sampling``: Owen-scrambled Sobol) dealt to
``kernel.SPLITS`` = 3 independent splits. Where a ray's footprint meets one
opaque layer the film offset is integrated out exactly (a bilinear lookup);
a pixel whose rays can only see one fronto-parallel layer is computed
exactly, with no ray, and one tilted layer near focus serves as a control
variate (``exact``). Elsewhere the fronto-parallel layers blurred by 8 px or
more are a control variate together (``layer_control``): each one's
footprint integral, weighted by the visibility the blurred alpha in front
predicts, with a coefficient per pixel from its neighbours. The budget (``budget``) is a display-PSNR target by
default: a pilot whose ray counts follow the blur of the layers visible at
the pixel (``planner``), then rounds that put rays where the 4-split
jackknife variance of the display image says they help (``refine``,
``estimate``) until the estimate meets the target and the
per-pixel bound, or the ray cap stops it (reported). ``error_estimate`` is
each pixel's estimated RMS display error.

Modules: ``layers`` (packing, ray-layer hit, texel lookup), ``sampling``,
``budget``, ``planner``, ``exact`` (closed forms, control variates),
``layer_control`` (the blurred-layer control variate),
``kernel`` (numba integrator), ``estimate``, ``refine``, ``render``
(orchestration; no file I/O).

Public API::

    from renderers.raytrace import RayBudget, render
    result = render(scene, lens, RayBudget(target_db=45.0, seed=0))
    result.linear, result.alpha, result.error_estimate, result.plan.to_dict(), result.stats

Several lenses of one scene can share its packing (it does not depend on the lens)::

    layers = pack_layers(scene)
    results = [render(scene, lens, budget, layers=layers) for lens in lenses]
"""
from renderers.raytrace.budget import DEFAULT_QUALITY, DEFAULT_TARGET_DB, MAX_QUALITY, MAX_TARGET_DB, RayBudget
from renderers.raytrace.layers import PackedLayers, pack_layers
from renderers.raytrace.planner import RenderPlan
from renderers.raytrace.render import RenderResult, render

__all__ = ["DEFAULT_QUALITY", "DEFAULT_TARGET_DB", "MAX_QUALITY", "MAX_TARGET_DB", "PackedLayers", "RayBudget",
           "RenderPlan", "RenderResult", "pack_layers", "render"]
