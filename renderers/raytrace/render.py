"""Orchestration of the ray tracer: validate, pack, plan, trace; no file I/O."""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numba
import numpy as np

from renderers.errors import InvalidInput
from renderers.raytrace.budget import RayBudget
from renderers.raytrace.kernel import trace_tiles
from renderers.raytrace.layers import pack_layers
from renderers.raytrace.planner import DEFAULT_TILE_SIZE, RenderPlan, plan_work, summarise_samples
from renderers.raytrace.refine import refined_samples
from renderers.scene import Lens, Scene


@dataclass(frozen=True, eq=False)
class RenderResult:
    """linear: (H, W, 3) float32 premultiplied linear HDR over black; alpha: (H, W) coverage;
    error_estimate: (H, W) float32 estimated remaining error of ``linear`` (RGB mean);
    plan: the deterministic decisions; stats: JSON-serialisable measurements (incl. seconds)."""

    linear: np.ndarray
    alpha: np.ndarray
    error_estimate: np.ndarray
    plan: RenderPlan
    stats: dict


def render(scene: Scene, lens: Lens, budget: RayBudget = RayBudget(), *,
           tile_size: int = DEFAULT_TILE_SIZE) -> RenderResult:
    """Thin-lens layered ray trace of ``scene`` through ``lens`` (see ``renderers.raytrace``)."""
    if not isinstance(scene, Scene) or not isinstance(lens, Lens) or not isinstance(budget, RayBudget):
        raise InvalidInput("render(scene, lens, budget) takes a Scene, a Lens and a RayBudget")
    if not isinstance(tile_size, (int, np.integer)) or tile_size < 1:
        raise InvalidInput(f"tile_size = {tile_size!r}: use an integer >= 1 (pixels)")
    scene.validate_for(lens)
    seconds = {}
    clock = time.perf_counter()
    layers = pack_layers(scene)
    plan, work = plan_work(scene.width, scene.height, layers, lens, budget, int(tile_size))
    seconds["plan"] = time.perf_counter() - clock

    height, width = scene.height, scene.width
    sums = np.zeros((height, width, 2, 4), np.float64)
    visited = np.zeros((height, width), np.int64)
    nothing = np.zeros_like(work.samples)

    def trace(done, total):
        # Work per tile is very uneven (blur, refinement): hand tiles out one at a time.
        with numba.parallel_chunksize(1):
            trace_tiles(width, height, int(tile_size), done, total, work.reach, work.tile_start,
                        work.tile_layers, layers.texels, layers.start, layers.grid, layers.plane,
                        float(lens.K), float(lens.focus_disparity), int(lens.aperture.blades),
                        float(lens.aperture.rotation), int(budget.seed), sums, visited)

    clock = time.perf_counter()
    trace(nothing, work.samples)
    seconds["trace_pilot"] = time.perf_counter() - clock
    clock = time.perf_counter()
    samples = refined_samples(sums, work.samples, lens.gamma)
    seconds["refine_plan"] = time.perf_counter() - clock
    clock = time.perf_counter()
    trace(work.samples, samples)
    seconds["trace_refine"] = time.perf_counter() - clock
    plan = replace(plan, refinement={
        "pixels_refined_fraction": float((samples > work.samples).mean()),
        "samples_per_pixel": summarise_samples(samples)})

    # A one-ray pixel holds its exact ray in both halves: divide by 2, not by 1.
    divisor = np.where(samples == 1, 2, np.maximum(samples, 1))[..., None].astype(np.float64)
    linear = ((sums[:, :, 0, :3] + sums[:, :, 1, :3]) / divisor).astype(np.float32)
    alpha = ((sums[:, :, 0, 3] + sums[:, :, 1, 3]) / divisor[..., 0]).astype(np.float32)
    error = (np.abs(sums[:, :, 0, :3] - sums[:, :, 1, :3]).mean(axis=2) / divisor[..., 0]).astype(np.float32)

    rays = int(samples.sum(dtype=np.int64))
    stats = {
        "samples_per_pixel": summarise_samples(samples),
        "pilot_samples_per_pixel": summarise_samples(work.samples),
        "layers_visited": {"per_ray": float(visited.sum()) / max(rays, 1),
                           "per_tile_list": plan.layers_per_tile["mean"]},
        "error_estimate": {"mean": float(error.mean()),
                           "rms": float(np.sqrt(np.mean(np.square(error, dtype=np.float64)))),
                           "max": float(error.max())},
        "seconds": {**seconds, "total": sum(seconds.values())},
    }
    return RenderResult(linear=linear, alpha=alpha, error_estimate=error, plan=plan, stats=stats)
