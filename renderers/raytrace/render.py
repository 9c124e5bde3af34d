"""Orchestration of the ray tracer: validate, pack, plan, trace in rounds to the target; no file I/O.

Target mode: pilot (``planner``), then up to ``MAX_ROUNDS`` rounds of
``refine.target_samples`` until the estimate (``estimate``) says the target
is met with margin, ``mse + 2 * mse_error <= M / (1 + REFERENCE_SHARE)``
(about 97.5 % one-sided confidence, with room for the error of an 8x
reference that checks it), and every pixel's pooled estimate is within the
per-pixel bound, or no pixel below the ray cap wants more
(``stats["target"]["stop"]``: ``met``, ``cap`` or ``rounds``, with the
pixels still over the bound). Each round re-estimates
only the pixels it traced (``estimate.ErrorEstimator``) and allocates with
the convergence rate the last round showed (``refine.convergence_exponent``;
for the bound's pixels ``refine.bound_rates``), so a render takes a few
rounds and most of its time is rays. Fixed mode: pilot and
one refinement pass. Either way ``stats["target"]`` reports what was asked,
what the estimate reached, the rays spent and whether the cap stopped it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import NamedTuple

import numba
import numpy as np

from renderers.errors import InvalidInput
from renderers.raytrace.budget import RayBudget
from renderers.raytrace.estimate import ErrorEstimate, ErrorEstimator, resolve
from renderers.raytrace.kernel import SPLITS, trace_tiles
from renderers.raytrace.layer_control import ControlCombiner, LayerControl
from renderers.raytrace.layers import PackedLayers, pack_layers
from renderers.raytrace.planner import DEFAULT_TILE_SIZE, RenderPlan, plan_work, summarise_samples
from renderers.raytrace.refine import (PILOT_EXPONENT, bound_rates, convergence_exponent, refined_samples,
                                      target_samples)
from renderers.scene import Lens, Scene

#: Target mode: refinement rounds after the pilot, at most.
MAX_ROUNDS = 16
#: Target mode: a target is met when it holds against an independent reference of 8x the
#: rays (how ``datagen bench build`` checks every variant), whose own error, 1/8 of ours,
#: adds to the measured one: the estimate must reach M / (1 + 1/8).
REFERENCE_SHARE = 1.0 / 8.0


@dataclass(frozen=True, eq=False)
class RenderResult:
    """linear: (H, W, 3) float32 premultiplied linear HDR over black; alpha: (H, W) coverage;
    error_estimate: (H, W) float32 estimated RMS error of the display image
    clip(linear ** (1/gamma), 0, 1) (root of the RGB mean variance, ``estimate``);
    plan: the deterministic decisions; stats: JSON-serialisable measurements (incl. seconds)."""

    linear: np.ndarray
    alpha: np.ndarray
    error_estimate: np.ndarray
    plan: RenderPlan
    stats: dict


class _Round(NamedTuple):
    """What a round started from at the pixels it gave rays (flat indices, row-major): their RGB-mean
    variance, pooled bound and ray counts (the other pixels' counts did not change)."""

    pixels: np.ndarray
    variance: np.ndarray
    bound: np.ndarray
    rays: np.ndarray

    @classmethod
    def start(cls, pixels: np.ndarray, estimate: ErrorEstimate, rays: np.ndarray) -> "_Round":
        """The round about to give rays to ``pixels``: their values before it."""
        return cls(pixels, estimate.mean_variance.ravel()[pixels], estimate.bound.ravel()[pixels],
                   rays.ravel()[pixels])

    def now(self, image: np.ndarray) -> np.ndarray:
        """An (H, W) map's values at the round's pixels, in their order."""
        return image.ravel()[self.pixels]


def _psnr(mse: float) -> float | None:
    """Display PSNR (dB, peak 1) of an MSE; None for 0 (the render is exact)."""
    return None if mse <= 0.0 else -10.0 * math.log10(mse)


def _goal(budget: RayBudget) -> float:
    """The MSE the estimate must reach for the target (display, peak 1)."""
    return budget.target_mse / (1.0 + REFERENCE_SHARE)


def _margin(estimate: ErrorEstimate) -> float:
    """The stop rule's margin on the image MSE: 2 standard errors of the estimate."""
    return 2.0 * estimate.mse_error


def _goal_met(estimate: ErrorEstimate, budget: RayBudget) -> bool:
    """The image MSE holds with margin: ``mse + 2 se <= goal`` (the per-pixel bound aside)."""
    return estimate.mse + _margin(estimate) <= _goal(budget)


def _met(estimate: ErrorEstimate, budget: RayBudget) -> bool:
    if not _goal_met(estimate, budget):
        return False
    # The per-pixel bound is checked on the pooled variance: a single pixel's (SPLITS - 1)-degree-of-freedom
    # jackknife is too noisy to bound its own tail.
    return budget.pixel_error is None or float(estimate.bound.max(initial=0.0)) <= budget.pixel_error ** 2


def trace_work(layers: PackedLayers, lens: Lens, work, seed: int, film_integral: bool, tile_size: int,
               done: np.ndarray, total: np.ndarray, sums: np.ndarray, control_sums: np.ndarray | None,
               visited: np.ndarray) -> None:
    """Trace rays ``done .. total`` of every pixel of a plan's ``work`` (``planner.plan_work``) into
    ``sums``, ``control_sums`` (the blurred-layer control's g, ``layer_control``; None: traced without
    it) and ``visited`` (``kernel.trace_tiles``); ``done`` is not changed."""
    control = work.layer_control
    if control_sums is None:  # trace without the control: no pixel has an entry, nothing is written
        control_sums = np.zeros((1, 1, 1, 4))
        if len(control.layer):
            control = LayerControl.empty(*sums.shape[:2])
    scene = layers.scene
    # Work per tile is very uneven (blur, refinement): hand tiles out one at a time.
    with numba.parallel_chunksize(1):
        trace_tiles(scene.width, scene.height, tile_size, done, total, work.reach, work.tile_start,
                    work.tile_layers, layers.texels, layers.start, layers.grid, layers.plane,
                    float(lens.K), float(lens.focus_disparity), int(lens.aperture.blades),
                    work.corners, seed, work.control, work.sole, film_integral, layers.blocks,
                    layers.block_start, layers.coverage, control.start, control.layer, control.defocus,
                    control.weight, control.behind, sums, control_sums, visited)


def render(scene: Scene, lens: Lens, budget: RayBudget = RayBudget(), *,
           tile_size: int = DEFAULT_TILE_SIZE, layers: PackedLayers | None = None) -> RenderResult:
    """Thin-lens layered ray trace of ``scene`` through ``lens`` (see ``renderers.raytrace``).

    ``layers``: ``pack_layers(scene)``, packed once for several lenses of the scene (None: packed here)."""
    if not isinstance(scene, Scene) or not isinstance(lens, Lens) or not isinstance(budget, RayBudget):
        raise InvalidInput("render(scene, lens, budget) takes a Scene, a Lens and a RayBudget")
    if not isinstance(tile_size, (int, np.integer)) or tile_size < 1:
        raise InvalidInput(f"tile_size = {tile_size!r}: use an integer >= 1 (pixels)")
    if layers is not None and (not isinstance(layers, PackedLayers) or layers.scene is not scene):
        raise InvalidInput("render(scene, ..., layers=): pass pack_layers(scene) of the scene rendered, or None")
    scene.validate_for(lens)
    seconds = {"plan": 0.0, "trace": 0.0, "estimate": 0.0}
    clock = time.perf_counter()
    layers = pack_layers(scene) if layers is None else layers
    plan, work = plan_work(scene.width, scene.height, layers, lens, budget, int(tile_size))
    seconds["plan"] = time.perf_counter() - clock

    height, width = scene.height, scene.width
    sums = np.zeros((height, width, SPLITS, 4), np.float64)
    visited = np.zeros((height, width), np.int64)
    rays = np.zeros((height, width), np.int64)
    # The blurred-layer control (``layer_control``): its g's sums beside the rays', combined per round.
    # The estimator reads the combined exact part, and finds exact's control pixels in it now, before any beta.
    combiner = ControlCombiner(work.layer_control, work.offset, sums)
    estimator = ErrorEstimator(combiner.offset, lens.gamma, work.composite[..., :3], work.visible_blur)

    def trace(total, changed):
        clock = time.perf_counter()
        trace_work(layers, lens, work, int(budget.seed), budget.exact, int(tile_size), rays, total, sums,
                   combiner.control_sums, visited)
        rays[...] = total
        seconds["trace"] += time.perf_counter() - clock
        clock = time.perf_counter()
        estimate = estimator.update(combiner.sums, rays, combiner.update(sums, rays, changed))
        seconds["estimate"] += time.perf_counter() - clock
        history.append({"rays": int(rays.sum(dtype=np.int64)), "estimated_db": _psnr(estimate.mse)})
        return estimate

    history = []
    # The pilot sets every pixel, also those it gives no ray (their value is the exact part).
    estimate = trace(work.samples, np.ones((height, width), np.bool_))
    cap = budget.max_rays_per_pixel
    if budget.targeted:
        exponent, stop, last = PILOT_EXPONENT, "rounds", None
        for _ in range(MAX_ROUNDS):
            if _met(estimate, budget):
                break
            # While the goal is ahead, the rate the last round showed sets the allocation; once only
            # the bound is left, each round is for a few pixels and must finish them, at their rate.
            settled = _goal_met(estimate, budget)
            bound_rate = None
            if last is not None and not settled:
                exponent = convergence_exponent(last.variance, last.rays, last.now(estimate.mean_variance),
                                                last.now(rays))
            elif last is not None and budget.pixel_error is not None:
                rate = bound_rates(last.now(estimate.bound), last.now(rays), last.bound, last.rays,
                                   budget.pixel_error, last.now(estimate.bound_floored), lens.gamma)
                if np.any(rate != 1.0):  # else every bound falls as 1/n, target_samples' default
                    bound_rate = np.ones(rays.shape)
                    bound_rate.flat[last.pixels] = rate
            total = target_samples(estimate, rays, _goal(budget), budget.pixel_error, cap, exponent, bound_rate,
                                   _margin(estimate))
            changed = total != rays
            pixels = np.flatnonzero(changed)
            if pixels.size == 0:
                stop = "cap"  # every pixel that wants more is at the cap
                break
            last = _Round.start(pixels, estimate, rays)
            estimate = trace(total, changed)
        stop = "met" if _met(estimate, budget) else stop
    else:
        total = refined_samples(estimate.pooled, rays, cap)
        estimate, stop = trace(total, total != rays), None
    plan = replace(plan, refinement={
        "pixels_refined_fraction": float((rays > work.samples).mean()),
        "samples_per_pixel": summarise_samples(rays)})

    value = resolve(combiner.sums, combiner.offset, rays)
    # A control variate's estimate can dip below 0 by noise; light and coverage cannot.
    linear = np.maximum(value[..., :3], 0.0).astype(np.float32)
    alpha = np.clip(value[..., 3], 0.0, 1.0).astype(np.float32)
    error = estimate.pixel_rms()
    total_rays = int(rays.sum(dtype=np.int64))
    at_cap = int((rays >= SPLITS * (cap // SPLITS)).sum())
    stats = {
        "target": {"target_db": budget.target_db, "pixel_error": budget.pixel_error,
                   "estimated_db": _psnr(estimate.mse),
                   "estimated_db_lower": _psnr(estimate.mse + _margin(estimate)),
                   "pooled_db": _psnr(float(estimate.pooled.mean())),
                   "jackknife_db": _psnr(estimate.jackknife_mse),
                   "met": _met(estimate, budget) if budget.targeted else None,
                   "rays": total_rays, "rounds": len(history) - 1, "history": history,
                   "max_rays_per_pixel": cap, "pixels_at_cap": at_cap,
                   "cap_hit": bool(budget.targeted and at_cap and not _met(estimate, budget)),
                   "floored_pixels": estimate.floored, "stop": stop,
                   "pixels_over_bound": None if budget.pixel_error is None
                   else int((estimate.bound > budget.pixel_error ** 2).sum())},
        "samples_per_pixel": summarise_samples(rays),
        "pilot_samples_per_pixel": summarise_samples(work.samples),
        "layers_visited": {"per_ray": float(visited.sum()) / max(total_rays, 1),
                           "total": int(visited.sum()),
                           "per_tile_list": plan.layers_per_tile["mean"]},
        "error_estimate": {"mean": float(error.mean()),
                           "rms": float(np.sqrt(np.mean(np.square(error, dtype=np.float64)))),
                           "max": float(error.max(initial=0.0))},
        "seconds": {**seconds, "total": sum(seconds.values())},
    }
    return RenderResult(linear=linear, alpha=alpha, error_estimate=error, plan=plan, stats=stats)
