"""One table from renderer name to a function that renders a scene into EXR channels.

``datagen render --renderer NAME`` and anything else that renders "with the
renderer the user named" go through ``RENDERERS``; every entry takes
``(scene, lens, RenderOptions)`` and returns a ``RenderOutput``:

* ``raytrace``: the ground truth (``renderers.raytrace``); channels bokeh,
  alpha, error_estimate.
* ``mpib``: MPIB's fixed-grid tracer, faithful port
  (``renderers.baselines.mpib``); channels bokeh and weight.
* ``grid-fair``: the same method written for speed
  (``renderers.baselines.grid_fair``), the speed baseline; same channels.
* ``mitsuba``: Mitsuba 3's thin lens (``renderers.mitsuba_ref``); bokeh.

The grid methods divide by the accumulated alpha as MPIB does: a pixel that
no ray covered is NaN in ``bokeh`` (and 0 in ``weight``), and the summary
and ``info["uncovered_pixels"]`` say how many.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Literal

RendererName = Literal["raytrace", "mpib", "grid-fair", "mitsuba"]


@dataclass(frozen=True)
class RenderOptions:
    """Each renderer's budget knob. target_db: the ray tracer's display PSNR target (None: a fixed
    budget of ``quality``, or the tracer's default target if ``quality`` is None too); quality: the
    tracer's sample density; seed: ray tracer and Mitsuba; spp: Mitsuba samples per pixel;
    samples_per_side: the grid methods' N x N grid."""

    target_db: float | None = None
    quality: float | None = None
    seed: int = 0
    spp: int = 1024
    samples_per_side: int = 51


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """channels: EXR channels, always "bokeh" (H, W, 3) linear; info: JSON-able header facts;
    summary: one line for the terminal."""

    channels: dict
    info: dict
    summary: str


def raytrace_budget(options: RenderOptions):
    """The ray tracer's RayBudget for these options (raises InvalidInput, one line, on bad values)."""
    from renderers.raytrace import RayBudget

    return RayBudget(target_db=options.target_db, quality=options.quality, seed=options.seed)


def render_raytrace(scene, lens, options: RenderOptions) -> RenderOutput:
    from renderers.raytrace import render

    result = render(scene, lens, raytrace_budget(options))
    return RenderOutput({"bokeh": result.linear, "alpha": result.alpha, "error_estimate": result.error_estimate},
                        {"plan": result.plan.to_dict(), "stats": result.stats},
                        f"{result.stats['seconds']['total']:.2f} s, "
                        f"{result.stats['samples_per_pixel']['mean']:.1f} rays/pixel, " + _estimated(result.stats))


def _estimated(stats) -> str:
    estimated = stats["target"]["estimated_db"]
    return "no estimated error (exact)" if estimated is None else f"estimated {estimated:.1f} dB"


def _grid_method(render_function, name: str):
    def render_grid(scene, lens, options: RenderOptions) -> RenderOutput:
        started = time.perf_counter()
        result = render_function(scene, lens, options.samples_per_side)
        seconds = time.perf_counter() - started
        n = result.samples_per_side
        summary = f"{seconds:.2f} s, {name} grid {n}x{n} ({result.rays_per_pixel} rays/pixel)"
        if result.uncovered:
            summary += f"; {result.uncovered} pixels met no layer and are NaN (C / W with W = 0, as in MPIB)"
        return RenderOutput({"bokeh": result.linear, "weight": result.weight},
                            {"samples_per_side": n, "rays_per_pixel": result.rays_per_pixel,
                             "uncovered_pixels": result.uncovered, "seconds": seconds}, summary)
    render_grid.__doc__ = f"The {name} fixed-grid method (``renderers.baselines``)."
    return render_grid


def _mpib(scene, lens, samples_per_side):
    from renderers.baselines.mpib import render_mpib
    return render_mpib(scene, lens, samples_per_side)


def _grid_fair(scene, lens, samples_per_side):
    from renderers.baselines.grid_fair import render_grid_fair
    return render_grid_fair(scene, lens, samples_per_side)


def render_mitsuba(scene, lens, options: RenderOptions) -> RenderOutput:
    from datagen.verify.mitsuba_runtime import load_mitsuba
    from renderers.mitsuba_ref import MitsubaBudget, render_mitsuba as mitsuba

    result = mitsuba(scene, lens, MitsubaBudget(spp=options.spp, seed=options.seed), load_mitsuba()[0])
    return RenderOutput({"bokeh": result.linear},
                        {"spp": options.spp, "variant": result.variant, "layers_pushed": result.layers_pushed},
                        f"{result.seconds:.2f} s, {options.spp} spp, {result.variant}")


def check_options(name: str, lens, options: RenderOptions) -> None:
    """Refuse bad options for renderer ``name`` (InvalidInput, one line) before anything is rendered or written."""
    if name == "raytrace":
        raytrace_budget(options)
    elif name in ("mpib", "grid-fair"):
        from renderers.baselines.mpib import mpib_aperture_grid
        mpib_aperture_grid(options.samples_per_side, lens.aperture.blades, lens.aperture.rotation)


#: Renderer name -> function(scene, lens, RenderOptions) -> RenderOutput.
RENDERERS: dict[str, Callable[..., RenderOutput]] = {
    "raytrace": render_raytrace,
    "mpib": _grid_method(_mpib, "MPIB"),
    "grid-fair": _grid_method(_grid_fair, "grid-fair"),
    "mitsuba": render_mitsuba,
}
