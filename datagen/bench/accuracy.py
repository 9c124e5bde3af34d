"""The accuracy experiment: error against a converged reference, and the wall and CPU time it cost.

``datagen bench accuracy`` (``datagen.commands.bench_accuracy``) runs
``measure``; the ``AccuracyResult`` it returns renders its report and plots
(``datagen.bench.accuracy_report``), which the command writes to
``./accuracy.md`` + ``./accuracy/`` or ``DIR/accuracy.md`` with ``--docs DIR``.

Scenes. ``SCENE_LADDER`` spans easy to hard, all from the Sec. 3 sampler
(``datagen.sampler``) with the bundled asset library: a small blur with a
circular aperture; a medium blur over HDR highlights; and K = 60 with large
foregrounds over highlights and a 6-blade aperture. ``--scenes N`` takes the
first N.

Reference. Our ray tracer (``renderers.raytrace``) at a fixed budget with
its own seed and without its closed forms (``RayBudget(exact=False)``: every
pixel traced, so the reference shares no shortcut with what it judges), from
``reference_factor x DEFAULT_QUALITY`` doubled until its own noise estimate
implies ``reference_psnr`` (``converged_reference``); that estimate is
reported (``ReferenceInfo``).

Methods, each at a ladder of budgets, each timed by wall clock and by the
process's CPU time (all threads) after a warm-up call on the same scene
(numba / Dr.Jit compilation is outside the clock; Mitsuba's per-scene
export is inside it, as a user pays it):

* ``ours``: the ray tracer asked for each display PSNR of ``targets``
  (``RayBudget(target_db=...)``, the way the build renders), so its time to
  a measured PSNR includes its own rounds and stopping rule.
* ``grid-fair``: MPIB's fixed-grid method written for speed
  (``renderers.baselines.grid_fair``), the speed baseline, at
  ``grid_sizes`` points per side. A grid predicted (from the previous size's
  seconds per ray) to take longer than ``grid_seconds_limit`` renders only a
  centred band of rows; its times are then scaled to the frame
  (``Measurement.extrapolated``; per-tile culling makes the cost vary a
  little across the frame, so the scaled time is an estimate) and its error
  is measured on that band. On every scene the faithful port
  (``renderers.baselines.mpib``) renders a band of rows at
  ``MPIB_CHECK_GRID`` points per side too, and ``MpibCheck`` records how far grid-fair's image is from it.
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
from pathlib import Path

import numpy as np

from datagen.metrics import ErrorMetrics, depth_edge_region, display_clipped, error_metrics, psnr_from_mse

HELP = "error vs time (wall and CPU) for ours, grid-fair (MPIB's method), Mitsuba 3 and Alg. 2; report + plots"
#: The report's file name (in the current directory or --docs DIR); its plots go into the folder of its stem.
REPORT = "accuracy.md"
#: Points per side of the grid at which grid-fair is checked against the faithful MPIB port.
MPIB_CHECK_GRID = 5


@dataclass(frozen=True)
class LadderScene:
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
    LadderScene("easy", "small blur (K = 8), circular aperture, default sampler", index=0,
              K=8.0, focus_fraction=0.5),
    LadderScene("medium", "K = 30 over HDR highlights, circular aperture", index=1,
              K=30.0, focus_fraction=0.5, sampler={"highlight_probability": 1.0}),
    LadderScene("hard", "K = 60, large foregrounds over HDR highlights, 6-blade aperture, "
              "focus near the background", index=2, K=60.0, focus_fraction=0.2, blades=6,
              rotation=0.3, sampler={"highlight_probability": 1.0, "foreground_size": (0.05, 0.6)}),
)


@dataclass(frozen=True)
class AccuracyConfig:
    """size: frame px (square); scenes: how many of ``SCENE_LADDER``;
    targets: the display PSNRs (dB) ours is asked for; reference_factor: x ``DEFAULT_QUALITY``,
    the reference's starting quality;
    reference_psnr, reference_seconds_limit: when the reference's doubling stops (``converged_reference``);
    grid_sizes: grid-fair's points per side (MPIB's grid, end points included);
    grid_seconds_limit: predicted wall seconds above which a grid renders a band of rows;
    mitsuba_spp: samples per pixel (empty: Mitsuba skipped)."""

    size: int = 512
    scenes: int = 3
    targets: tuple[float, ...] = (36.0, 40.0, 45.0, 50.0)
    reference_factor: float = 8.0
    grid_sizes: tuple[int, ...] = (3, 5, 7, 9, 11, 15, 21, 31, 51)
    reference_psnr: float = 60.0
    reference_seconds_limit: float = 400.0
    grid_seconds_limit: float = 40.0
    mitsuba_spp: tuple[int, ...] = (16, 64, 256, 1024)
    seed: int = 1


@dataclass(frozen=True, eq=False)
class BenchmarkScene:
    """A sampled scene, its lens, and the all-in-focus composite (linear RGB, disparity)."""

    spec: LadderScene
    scene: object
    lens: object
    aif_linear: np.ndarray
    disparity: np.ndarray
    foreground_families: tuple[str, ...]


@dataclass(frozen=True)
class ReferenceInfo:
    """The converged reference: its quality, rays per pixel, seconds and own noise estimate.

    error_estimate_rms: the tracer's per-pixel RMS display error estimate, RMS over the frame.
    estimated_psnr: the PSNR that estimate implies (dB).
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
    seconds, cpu_seconds: wall clock, and CPU time of the process over all its threads.
    samples_per_pixel: rays per pixel (mean for ours; grid points inside the aperture).
    extrapolated: both times scaled up from a band of ``rows_rendered`` rows.
    phases: the ray tracer's own seconds per phase (plan, trace, estimate), ours only.
    estimated_db: the PSNR the tracer's own error estimate implies, ours only.
    """

    scene: str
    method: str
    budget: float
    label: str
    seconds: float
    cpu_seconds: float
    samples_per_pixel: float | None
    errors: ErrorMetrics
    extrapolated: bool = False
    rows_rendered: int | None = None
    phases: dict | None = None
    estimated_db: float | None = None


@dataclass(frozen=True)
class MpibCheck:
    """grid-fair against the faithful MPIB port on ``rows`` centred rows at ``samples_per_side``:
    the largest |difference| of any linear channel, and pixels NaN (no hit) in either."""

    samples_per_side: int
    rows: int
    max_abs_difference: float
    nan_pixels: int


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
    mpib_check: MpibCheck | None = None


def ladder_scene(spec: LadderScene, size: int, library) -> BenchmarkScene:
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


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(item) for item in text.split(","))


def _integers(text: str) -> tuple[int, ...]:
    return tuple(int(item) for item in text.split(",") if item)


def joined(values) -> str:
    """Comma-separated values, as the list flags take them."""
    return ",".join(f"{value:g}" for value in values)


def add_arguments(parser):
    defaults = AccuracyConfig()
    parser.add_argument("--size", type=int, default=defaults.size, help=f"frame width = height, px (default {defaults.size})")
    parser.add_argument("--scenes", type=int, default=defaults.scenes,
                        help=f"how many scenes of the easy-to-hard ladder (1-{len(SCENE_LADDER)})")
    parser.add_argument("--targets", type=_floats, default=defaults.targets,
                        help="ray-tracer ladder, comma-separated display PSNR targets in dB "
                             f"(default {joined(defaults.targets)})")
    parser.add_argument("--reference-factor", type=float, default=defaults.reference_factor,
                        help="the reference's starting quality, a multiple of DEFAULT_QUALITY "
                             f"(default {defaults.reference_factor:g})")
    parser.add_argument("--reference-psnr", type=float, default=defaults.reference_psnr,
                        help="double the reference's quality until its own noise estimate implies this "
                             f"PSNR (default {defaults.reference_psnr:g} dB)...")
    parser.add_argument("--reference-seconds-limit", type=float, default=defaults.reference_seconds_limit,
                        help=f"...or until one reference render takes this long (default {defaults.reference_seconds_limit:g} s)")
    parser.add_argument("--grid-sizes", type=_integers, default=defaults.grid_sizes,
                        help="grid-fair points per side, comma-separated, each >= 3 "
                             f"(default {joined(defaults.grid_sizes)}; MPIB uses 51, its demo 101)")
    parser.add_argument("--grid-seconds-limit", type=float, default=defaults.grid_seconds_limit,
                        help="a grid render predicted to take longer renders a band of rows, "
                             f"its time scaled to the frame (default {defaults.grid_seconds_limit:g} s)")
    parser.add_argument("--mitsuba-spp", type=_integers, default=defaults.mitsuba_spp,
                        help=f"Mitsuba samples per pixel, comma-separated (default {joined(defaults.mitsuba_spp)})")
    parser.add_argument("--no-mitsuba", action="store_true", help="skip Mitsuba 3")


def config_from_args(args) -> AccuracyConfig:
    """The AccuracyConfig the flags ask for; bad values raise UserError."""
    from datagen.errors import UserError

    if not 1 <= args.scenes <= len(SCENE_LADDER):
        raise UserError(f"--scenes {args.scenes}: choose 1 to {len(SCENE_LADDER)} scenes of the ladder")
    if args.size < 16:
        raise UserError(f"--size {args.size}: use at least 16 px (SSIM needs a 7x7 window and grid bands 16 rows)")
    from renderers.raytrace import MAX_TARGET_DB

    if not args.targets or min(args.targets) <= 0 or max(args.targets) > MAX_TARGET_DB:
        raise UserError(f"--targets {joined(args.targets)}: give display PSNRs in (0, {MAX_TARGET_DB:g}] dB")
    if not args.grid_sizes or min(args.grid_sizes) < 3:
        raise UserError(f"--grid-sizes {args.grid_sizes}: give one or more sizes >= 3 "
                        "(MPIB's grid spans [-1, 1] with its end points)")
    config = AccuracyConfig(
        size=args.size, scenes=args.scenes, targets=tuple(args.targets),
        reference_factor=args.reference_factor, grid_sizes=tuple(args.grid_sizes),
        reference_psnr=args.reference_psnr, reference_seconds_limit=args.reference_seconds_limit,
        grid_seconds_limit=args.grid_seconds_limit, mitsuba_spp=() if args.no_mitsuba else tuple(args.mitsuba_spp),
        seed=AccuracyConfig.seed)
    if config.mitsuba_spp:
        try:
            from datagen.verify.mitsuba_runtime import load_mitsuba
            load_mitsuba(None)
        except ImportError as exc:
            raise UserError(f"Mitsuba 3 is not usable ({exc}); install the mitsuba extra or pass --no-mitsuba")
    return config


def command_line(config: AccuracyConfig) -> str:
    """The command with every setting spelt out, for the report's first line."""
    return (f"datagen bench accuracy --size {config.size} --scenes {config.scenes} "
            f"--targets {joined(config.targets)} --reference-factor {config.reference_factor:g} "
            f"--reference-psnr {config.reference_psnr:g} --reference-seconds-limit {config.reference_seconds_limit:g} "
            f"--grid-sizes {joined(config.grid_sizes)} --grid-seconds-limit {config.grid_seconds_limit:g} "
            + (f"--mitsuba-spp {joined(config.mitsuba_spp)}" if config.mitsuba_spp else "--no-mitsuba"))


@dataclass(frozen=True, eq=False)
class AccuracyResult:
    """One run: its scenes' results, the command that ran it, the machine line and the 1-minute load
    average at its start and end."""

    results: list
    command: str
    machine: str
    load_averages: tuple[float, float]

    def markdown(self, plots_dir: str = "accuracy") -> str:
        from datagen.bench.accuracy_report import report_markdown
        return report_markdown(self.results, plots_dir, self.command, self.machine, self.load_averages)

    def write(self, folder) -> Path:
        """Write ``folder/accuracy.md`` and its plots into ``folder/accuracy/``; return the report's path."""
        from datagen.bench.accuracy_report import write_report
        return write_report(self.results, Path(folder) / Path(REPORT).stem, self.command, self.machine,
                            self.load_averages)


def measure(args, progress=lambda line: None) -> AccuracyResult:
    """Run the experiment the flags describe (``add_arguments``)."""
    import os

    from datagen.bench.report import machine_line

    config = config_from_args(args)
    machine, load_at_start = machine_line(), os.getloadavg()[0]
    results = run_accuracy(config, progress)
    return AccuracyResult(results, command_line(config), machine, (load_at_start, os.getloadavg()[0]))


def run_accuracy(config: AccuracyConfig, progress=lambda line: None) -> list[SceneResult]:
    """Measure every method on the first ``config.scenes`` scenes of the ladder."""
    from datagen.assets import load_library

    library = load_library()
    return [measure_scene(ladder_scene(spec, config.size, library), config, progress)
            for spec in SCENE_LADDER[:config.scenes]]


def measure_scene(bench: BenchmarkScene, config: AccuracyConfig, progress) -> SceneResult:
    from renderers.raytrace import RayBudget, render

    scene, lens = bench.scene, bench.lens
    edges = depth_edge_region(bench.disparity, lens.signed_defocus(bench.disparity))
    compile_tracer(scene, lens)
    reference, reference_info = converged_reference(scene, lens, config)
    progress(f"{bench.spec.name}: reference {reference_info}")
    truth = display_clipped(reference.linear, lens.gamma)

    def record(measurement):
        progress(f"{bench.spec.name}: {measurement.method} {measurement.label}: "
                 f"{measurement.seconds:.2f} s, {measurement.errors.psnr:.2f} dB")
        return measurement

    measurements, error_maps = [], {}
    timer = Timer()
    targets = sorted(config.targets)
    # The cheapest, middle and dearest rungs keep their error maps for the report.
    mapped = {targets[0], targets[len(targets) // 2], targets[-1]}
    for target in targets:
        with timer:
            result = render(scene, lens, RayBudget(target_db=target, seed=config.seed))
        shown = display_clipped(result.linear, lens.gamma)
        label = f"target {target:g} dB"
        measurements.append(record(Measurement(
            bench.spec.name, "ours", target, label, timer.wall, timer.cpu,
            result.stats["samples_per_pixel"]["mean"], error_metrics(shown, truth, edges),
            phases=result.stats["seconds"], estimated_db=result.stats["target"]["estimated_db"])))
        if target in mapped:
            error_maps[label] = np.abs(shown - truth).max(axis=2)
    measurements += [record(m) for m in measure_grid(bench, truth, edges, config)]
    if config.mitsuba_spp and lens.aperture.is_circle:
        measurements += [record(m) for m in _measure_mitsuba(bench, truth, edges, config)]
    classical, classical_map = _measure_classical(bench, truth, edges)
    measurements.append(record(classical))
    error_maps[classical.label] = classical_map
    check = mpib_check(bench, MPIB_CHECK_GRID)
    progress(f"{bench.spec.name}: {check}")
    return SceneResult(bench, reference_info, float(edges.mean()), tuple(measurements), truth, error_maps, check)


class Timer:
    """``with timer:`` measures ``wall`` (perf_counter) and ``cpu`` (process_time: every thread) seconds."""

    def __enter__(self):
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self._wall, time.process_time() - self._cpu
        return False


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
        reference = render(scene, lens, RayBudget(quality=quality, seed=config.seed + 1_000_003, exact=False))
        info = ReferenceInfo(
            quality=quality, samples_per_pixel=reference.stats["samples_per_pixel"]["mean"],
            seconds=time.perf_counter() - clock,
            error_estimate_rms=reference.stats["error_estimate"]["rms"],
            estimated_psnr=_estimated_psnr(reference.error_estimate))
        if info.estimated_psnr >= config.reference_psnr or info.seconds >= config.reference_seconds_limit:
            return reference, info
        quality *= 2


def _estimated_psnr(error_estimate) -> float:
    """PSNR (dB) implied by the tracer's own per-pixel RMS display error estimate."""
    return psnr_from_mse(float(np.mean(np.square(error_estimate, dtype=np.float64))))


def measure_grid(bench: BenchmarkScene, truth, edges, config: AccuracyConfig):
    """Yield a grid-fair Measurement per grid size; a size predicted (from the previous size's wall
    seconds per ray and pixel) to exceed ``grid_seconds_limit`` renders a centred band of >= 16 rows."""
    from renderers.baselines.grid_fair import render_grid_fair
    from renderers.baselines.mpib import mpib_aperture_grid

    scene, lens, height = bench.scene, bench.lens, bench.scene.height
    render_grid_fair(scene, lens, 3)  # compile outside the clock
    timer, seconds_per_ray_pixel = Timer(), None
    for grid_size in config.grid_sizes:
        points = len(mpib_aperture_grid(grid_size, lens.aperture.blades, lens.aperture.rotation))
        rows = height
        if seconds_per_ray_pixel is not None:
            predicted = seconds_per_ray_pixel * points * scene.width * height
            if predicted > config.grid_seconds_limit:
                rows = max(16, min(height, int(height * config.grid_seconds_limit / predicted)))
        top = (height - rows) // 2
        with timer:
            image = render_grid_fair(row_band(scene, top, rows), lens, grid_size).linear
        seconds_per_ray_pixel = timer.wall / (points * scene.width * rows)
        band = slice(top, top + rows)
        yield Measurement(
            bench.spec.name, "grid-fair", grid_size, f"{grid_size}x{grid_size}", timer.wall * height / rows,
            timer.cpu * height / rows, points,
            error_metrics(display_clipped(image, lens.gamma), truth[band], edges[band]),
            extrapolated=rows < height, rows_rendered=rows)


def mpib_check(bench: BenchmarkScene, samples_per_side: int, rows: int = 16) -> MpibCheck:
    """grid-fair against the faithful MPIB port (slow: every ray through every layer) on a centred band."""
    from renderers.baselines.grid_fair import render_grid_fair
    from renderers.baselines.mpib import render_mpib

    rows = min(rows, bench.scene.height)
    band = row_band(bench.scene, (bench.scene.height - rows) // 2, rows)
    faithful = render_mpib(band, bench.lens, samples_per_side).linear
    fair = render_grid_fair(band, bench.lens, samples_per_side).linear
    nan = np.isnan(faithful).any(axis=2) | np.isnan(fair).any(axis=2)
    difference = np.abs(fair - faithful)[~nan]
    return MpibCheck(samples_per_side, rows, float(difference.max()) if difference.size else 0.0,
                     int(nan.sum()))


#: Rows of the band the tracer renders to compile outside the clocks, and the target it is asked for.
WARM_UP_ROWS, WARM_UP_TARGET_DB = 16, 50.0


def compile_tracer(scene, lens) -> None:
    """Load or compile every function a target render runs (the pilot, the rounds, the control's
    combining) outside the clocks: a band of ``WARM_UP_ROWS`` centred rows at ``WARM_UP_TARGET_DB``, whose
    rounds reach the code that a one-round render (a low target, a fixed quality) never calls."""
    from renderers.raytrace import RayBudget, render

    rows = min(WARM_UP_ROWS, scene.height)
    render(row_band(scene, (scene.height - rows) // 2, rows), lens, RayBudget(target_db=WARM_UP_TARGET_DB))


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
    timer = Timer()
    for spp in config.mitsuba_spp:
        with timer:
            result = render_mitsuba(bench.scene, bench.lens, MitsubaBudget(spp=spp, seed=config.seed), mi)
        yield Measurement(bench.spec.name, "mitsuba", spp, f"{spp} spp ({result.variant})", timer.wall,
                          timer.cpu, spp,
                          error_metrics(display_clipped(result.linear, bench.lens.gamma), truth, edges))


def _measure_classical(bench: BenchmarkScene, truth, edges):
    """Alg. 2 on the display all-in-focus image, as the build feeds it; returns (row, |error| map)."""
    from renderers.color import to_display
    from renderers.scatter import scatter_render

    lens = bench.lens
    image_display = to_display(bench.aif_linear, lens.gamma)
    defocus = lens.signed_defocus(bench.disparity).astype(np.float32)
    scatter_render(image_display[:8, :8], defocus[:8, :8], lens.gamma, lens.aperture)  # compile
    with Timer() as timer:
        bokeh_display, _ = scatter_render(image_display, defocus, lens.gamma, lens.aperture)
    shown = np.clip(bokeh_display, 0.0, 1.0).astype(np.float64)
    return (Measurement(bench.spec.name, "classical", 0.0, "Alg. 2", timer.wall, timer.cpu, None,
                        error_metrics(shown, truth, edges)),
            np.abs(shown - truth).max(axis=2))
