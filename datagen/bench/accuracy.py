"""The accuracy experiment: error against a converged reference, and the wall time it cost.

Pure measurement: no files, no Markdown (``accuracy_report`` writes those).

Scenes. ``SCENE_LADDER`` spans easy to hard, all from the Sec. 3 sampler
(``datagen.sampler``) with the bundled asset library: a small blur with a
circular aperture; a medium blur over HDR highlights; and K = 60 with large
foregrounds over highlights and a 6-blade aperture. ``--scenes N`` takes the
first N.

Reference. Our ray tracer (``renderers.raytrace``) with its own seed, from
``reference_factor x DEFAULT_QUALITY`` doubled until its own noise estimate
implies ``reference_psnr`` (``converged_reference``); that estimate is
reported (``ReferenceInfo``).

Methods, each at a ladder of budgets, each timed by wall clock after a
warm-up call on the same scene (numba / Dr.Jit compilation is outside the
clock; Mitsuba's per-scene export is inside it, as a user pays it):

* ``ours``: the ray tracer at ``quality_factors x DEFAULT_QUALITY``.
* ``grid``: the fixed-grid baseline (``renderers.baseline_grid``). Its cost
  is the same for every pixel (every grid ray through every layer, no
  culling), so a grid predicted to take longer than ``grid_seconds_limit``
  renders only a centred band of rows; its time is then extrapolated to the
  frame (``Measurement.extrapolated``) and its error is measured on that band.
* ``mitsuba``: Mitsuba 3 (``renderers.mitsuba_ref``) at ``mitsuba_spp``;
  circular apertures only (Mitsuba's thin lens samples a disc).
* ``classical``: Alg. 2 (``renderers.scatter.scatter_render``) on the
  all-in-focus composite and its disparity, one budget.

Errors (``datagen.metrics``) are on the clipped display image, peak 1,
over the frame and split into depth-edge and smooth regions.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from datagen.metrics import ErrorMetrics, depth_edge_region, display_clipped, error_metrics, psnr_from_mse


@dataclass(frozen=True)
class SceneSpec:
    """One benchmark scene: what the sampler draws and the lens it is seen through.

    sampler: overrides of ``datagen.sampler.SamplerConfig`` (K_max is the lens's K).
    focus_fraction: d_f as a fraction of the frame's disparity range (0 = farthest).
    blades, rotation: the aperture (``renderers.scene.Aperture``), rotation in radians.
    """

    name: str
    description: str
    index: int
    K: float
    focus_fraction: float
    blades: int = 0
    rotation: float = 0.0
    sampler: dict = field(default_factory=dict)


SCENE_LADDER = (
    SceneSpec("easy", "small blur (K = 8), circular aperture, default sampler", index=0,
              K=8.0, focus_fraction=0.5),
    SceneSpec("medium", "K = 30 over HDR highlights, circular aperture", index=1,
              K=30.0, focus_fraction=0.5, sampler={"highlight_probability": 1.0}),
    SceneSpec("hard", "K = 60, large foregrounds over HDR highlights, 6-blade aperture, "
              "focus near the background", index=2, K=60.0, focus_fraction=0.2, blades=6,
              rotation=0.3, sampler={"highlight_probability": 1.0, "foreground_size": (0.05, 0.6)}),
)


@dataclass(frozen=True)
class AccuracyConfig:
    """size: frame px (square); scenes: how many of ``SCENE_LADDER``;
    quality_factors, reference_factor: x ``DEFAULT_QUALITY`` (the reference's starting point);
    reference_psnr, reference_seconds_limit: when the reference's doubling stops (``converged_reference``);
    grid_sizes: points per side;
    grid_seconds_limit: predicted seconds above which a grid renders a band of rows;
    mitsuba_spp: samples per pixel (empty: Mitsuba skipped)."""

    size: int = 512
    scenes: int = 3
    quality_factors: tuple[float, ...] = (0.125, 0.25, 0.5, 1.0, 2.0)
    reference_factor: float = 8.0
    grid_sizes: tuple[int, ...] = (5, 9, 15, 21, 31, 51, 101)
    reference_psnr: float = 60.0
    reference_seconds_limit: float = 400.0
    grid_seconds_limit: float = 40.0
    mitsuba_spp: tuple[int, ...] = (16, 64, 256, 1024)
    seed: int = 1


@dataclass(frozen=True, eq=False)
class BenchmarkScene:
    """A sampled scene, its lens, and the all-in-focus composite (linear RGB, disparity)."""

    spec: SceneSpec
    scene: object
    lens: object
    aif_linear: np.ndarray
    disparity: np.ndarray
    foreground_families: tuple[str, ...]


@dataclass(frozen=True)
class ReferenceInfo:
    """The converged reference: its quality, rays per pixel, seconds and own noise estimate.

    error_estimate_rms: the tracer's per-pixel estimate (linear RGB mean), RMS over the frame.
    estimated_psnr: that estimate carried through the display transform (PSNR it implies, dB).
    """

    quality: float
    samples_per_pixel: float
    seconds: float
    error_estimate_rms: float
    estimated_psnr: float


@dataclass(frozen=True)
class Measurement:
    """One render of one method at one budget, and its errors against the reference.

    budget: the method's own knob (quality, grid points per side, spp; 0 for classical).
    samples_per_pixel: rays per pixel (mean for ours; grid points inside the aperture).
    extrapolated: seconds scaled up from a band of ``rows_rendered`` rows.
    phases: the ray tracer's own seconds per phase (plan, pilot, refine), ours only.
    """

    scene: str
    method: str
    budget: float
    label: str
    seconds: float
    samples_per_pixel: float | None
    errors: ErrorMetrics
    extrapolated: bool = False
    rows_rendered: int | None = None
    phases: dict | None = None


@dataclass(frozen=True, eq=False)
class SceneResult:
    """Everything measured on one scene. edge_fraction: share of pixels in the depth-edge region;
    reference_display: the reference's clipped display image (H, W, 3)."""

    bench: BenchmarkScene
    reference: ReferenceInfo
    edge_fraction: float
    measurements: tuple[Measurement, ...]
    reference_display: np.ndarray
    #: measurement label -> |display error| (H, W), max over RGB: ours at three rungs, and Alg. 2.
    error_maps: dict


def benchmark_scene(spec: SceneSpec, size: int, library) -> BenchmarkScene:
    """Sample ``spec``'s scene at ``size`` x ``size`` and fix its lens."""
    from datagen.sampler import SamplerConfig, sample_scene
    from renderers.scene import Aperture, Lens

    config = SamplerConfig(width=size, height=size, K_max=spec.K, **spec.sampler)
    sampled = sample_scene(config, 0, spec.index, library)
    disparity = sampled.composite.disparity
    low, high = float(disparity.min()), float(disparity.max())
    lens = Lens(K=spec.K, focus_disparity=low + spec.focus_fraction * (high - low), gamma=2.2,
                aperture=Aperture(spec.blades, spec.rotation))
    families = tuple(item["family"] for item in sampled.metadata["foregrounds"])
    return BenchmarkScene(spec, sampled.scene, lens, sampled.composite.linear, disparity, families)


def run_accuracy(config: AccuracyConfig, progress=lambda line: None) -> list[SceneResult]:
    """Measure every method on the first ``config.scenes`` scenes of the ladder."""
    from datagen.assets import load_library

    library = load_library()
    return [measure_scene(benchmark_scene(spec, config.size, library), config, progress)
            for spec in SCENE_LADDER[:config.scenes]]


def measure_scene(bench: BenchmarkScene, config: AccuracyConfig, progress) -> SceneResult:
    from renderers.raytrace import DEFAULT_QUALITY, RayBudget, render

    scene, lens = bench.scene, bench.lens
    edges = depth_edge_region(bench.disparity, lens.signed_defocus(bench.disparity))
    render(scene, lens, RayBudget(quality=DEFAULT_QUALITY / 64))  # compile outside the clock
    reference, reference_info = converged_reference(scene, lens, config)
    progress(f"{bench.spec.name}: reference {reference_info}")
    truth = display_clipped(reference.linear, lens.gamma)

    def record(measurement):
        progress(f"{bench.spec.name}: {measurement.method} {measurement.label}: "
                 f"{measurement.seconds:.2f} s, {measurement.errors.psnr:.2f} dB")
        return measurement

    measurements, error_maps = [], {}
    factors = sorted(config.quality_factors)
    # The cheapest, middle and dearest rungs keep their error maps for the report.
    mapped = {factors[0], factors[len(factors) // 2], factors[-1]}
    for factor in factors:
        clock = time.perf_counter()
        result = render(scene, lens, RayBudget(quality=factor * DEFAULT_QUALITY, seed=config.seed))
        seconds = time.perf_counter() - clock
        shown = display_clipped(result.linear, lens.gamma)
        label = f"quality {factor * DEFAULT_QUALITY:g}"
        measurements.append(record(Measurement(
            bench.spec.name, "ours", factor * DEFAULT_QUALITY, label, seconds,
            result.stats["samples_per_pixel"]["mean"], error_metrics(shown, truth, edges),
            phases=result.stats["seconds"])))
        if factor in mapped:
            error_maps[label] = np.abs(shown - truth).max(axis=2)
    measurements += [record(m) for m in measure_grid(bench, truth, edges, config)]
    if config.mitsuba_spp and lens.aperture.is_circle:
        measurements += [record(m) for m in _measure_mitsuba(bench, truth, edges, config)]
    classical, classical_map = _measure_classical(bench, truth, edges)
    measurements.append(record(classical))
    error_maps[classical.label] = classical_map
    return SceneResult(bench, reference_info, float(edges.mean()), tuple(measurements), truth, error_maps)


def converged_reference(scene, lens, config: AccuracyConfig):
    """Our tracer from ``reference_factor x DEFAULT_QUALITY`` up, doubling the quality until its own
    noise estimate implies ``reference_psnr`` dB or a render takes ``reference_seconds_limit``.

    A fixed factor is not enough: the rays a quality buys grow with the blur, so a
    small-blur scene with HDR highlights stays noisy at a factor that is ample at K = 60.
    Returns (RenderResult, ReferenceInfo).
    """
    from renderers.raytrace import DEFAULT_QUALITY, RayBudget, render

    quality = config.reference_factor * DEFAULT_QUALITY
    while True:
        clock = time.perf_counter()
        reference = render(scene, lens, RayBudget(quality=quality, seed=config.seed + 1_000_003))
        info = ReferenceInfo(
            quality=quality, samples_per_pixel=reference.stats["samples_per_pixel"]["mean"],
            seconds=time.perf_counter() - clock,
            error_estimate_rms=reference.stats["error_estimate"]["rms"],
            estimated_psnr=_estimated_psnr(reference.linear, reference.error_estimate, lens.gamma))
        if info.estimated_psnr >= config.reference_psnr or info.seconds >= config.reference_seconds_limit:
            return reference, info
        quality *= 2


def _estimated_psnr(linear, error_estimate, gamma) -> float:
    """PSNR (dB) implied by the tracer's own per-pixel error estimate, on the clipped display image."""
    upper = display_clipped(linear + error_estimate[..., None], gamma)
    return psnr_from_mse(float(np.mean((upper - display_clipped(linear, gamma)) ** 2)))


def measure_grid(bench: BenchmarkScene, truth, edges, config: AccuracyConfig):
    """Yield a Measurement per grid size; a size predicted (from the previous size's cost per ray
    and pixel) to exceed ``grid_seconds_limit`` renders a centred band of at least 16 rows."""
    from renderers.baseline_grid import aperture_grid, render_grid

    scene, lens, height = bench.scene, bench.lens, bench.scene.height
    render_grid(scene, lens, 1)  # compile outside the clock
    seconds_per_ray_pixel = None
    for grid_size in config.grid_sizes:
        points = len(aperture_grid(grid_size, lens.aperture.blades, lens.aperture.rotation))
        rows = height
        if seconds_per_ray_pixel is not None:
            predicted = seconds_per_ray_pixel * points * scene.width * height
            if predicted > config.grid_seconds_limit:
                rows = max(16, min(height, int(height * config.grid_seconds_limit / predicted)))
        top = (height - rows) // 2
        clock = time.perf_counter()
        image = render_grid(row_band(scene, top, rows), lens, grid_size)
        seconds = time.perf_counter() - clock
        seconds_per_ray_pixel = seconds / (points * scene.width * rows)
        band = slice(top, top + rows)
        yield Measurement(
            bench.spec.name, "grid", grid_size, f"{grid_size}x{grid_size}", seconds * height / rows,
            points, error_metrics(display_clipped(image, lens.gamma), truth[band], edges[band]),
            extrapolated=rows < height, rows_rendered=rows)


def row_band(scene, top: int, rows: int):
    """The same scene seen through a frame of ``rows`` rows starting at row ``top``.

    Moving the frame down by ``top`` px moves every layer up by ``top`` and
    shifts its disparity plane so that each layer keeps its disparity at
    each of its texels: ``d'(x, y) = d(x, y + top)``.
    """
    from renderers.scene import Layer, Scene

    if top == 0 and rows == scene.height:
        return scene
    layers = tuple(Layer(layer.rgba, (layer.offset[0], layer.offset[1] - top),
                         (layer.disparity_plane[0], layer.disparity_plane[1],
                          layer.disparity_plane[2] + layer.disparity_plane[1] * top), layer.name)
                   for layer in scene.layers)
    return Scene(scene.width, rows, layers)


def _measure_mitsuba(bench: BenchmarkScene, truth, edges, config: AccuracyConfig):
    from datagen.verify.mitsuba_runtime import load_mitsuba
    from renderers.mitsuba_ref import MitsubaBudget, render_mitsuba

    mi, _ = load_mitsuba()
    render_mitsuba(bench.scene, bench.lens, MitsubaBudget(spp=1), mi)  # JIT compilation outside the clock
    for spp in config.mitsuba_spp:
        clock = time.perf_counter()
        result = render_mitsuba(bench.scene, bench.lens, MitsubaBudget(spp=spp, seed=config.seed), mi)
        seconds = time.perf_counter() - clock
        yield Measurement(bench.spec.name, "mitsuba", spp, f"{spp} spp ({result.variant})", seconds, spp,
                          error_metrics(display_clipped(result.linear, bench.lens.gamma), truth, edges))


def _measure_classical(bench: BenchmarkScene, truth, edges):
    """Alg. 2 on the display all-in-focus image, as the build feeds it; returns (row, |error| map)."""
    from renderers.color import to_display
    from renderers.scatter import scatter_render

    lens = bench.lens
    image_display = to_display(bench.aif_linear, lens.gamma)
    defocus = lens.signed_defocus(bench.disparity).astype(np.float32)
    scatter_render(image_display[:8, :8], defocus[:8, :8], lens.gamma, lens.aperture)  # compile
    clock = time.perf_counter()
    bokeh_display, _ = scatter_render(image_display, defocus, lens.gamma, lens.aperture)
    seconds = time.perf_counter() - clock
    shown = np.clip(bokeh_display, 0.0, 1.0).astype(np.float64)
    return (Measurement(bench.spec.name, "classical", 0.0, "Alg. 2", seconds, None,
                        error_metrics(shown, truth, edges)),
            np.abs(shown - truth).max(axis=2))
