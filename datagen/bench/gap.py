"""Where grid-fair's lead comes from: the estimators at equal rays, one difference at a time.

On the accuracy bench's scenes (``datagen.bench.accuracy.SCENE_LADDER``, the
same sampler, lenses and reference), at the ray counts of grid-fair's grids
(``--grid-sizes``; the aperture points of an n x n grid), four renders per
count, each differing from the one before in one thing only:

1. ``grid-fair``: MPIB's grid (``renderers.baselines.grid_fair``), rays from
   the pixel centre, bilinear lookups, ``C / W``.
2. ``scrambled points``: the same rays, lookups and ``C / W`` with the grid
   replaced by each pixel's own Owen-scrambled Sobol points through the
   tracer's aperture map (``render_scrambled_points``): the point set only.
3. ``ours, one scramble``: our tracer (``renderers.raytrace``) giving every
   traced pixel those very aperture points (its split 0 with the same seed),
   read through its own film treatment: box texels, the film offset
   integrated out over the pixel square (``kernel``'s film integral; a 4D
   sample only where it cannot be), division by the ray count.
4. ``ours, 3 scrambles``: the same rays shared by ``kernel.SPLITS`` = 3
   independent scrambles (the replicates its error estimate needs), so each
   scramble gets a third.
5. ``ours, layer control``: the tracer as it renders, those rays with the
   blurred-layer control variate (``renderers.raytrace.layer_control``: each
   pixel's estimate ``L - beta g + beta E[g]``, beta from its neighbours).

Beside them, ours at the build's target (``RayBudget(target_db=...)``, rays
where its estimate wants them) gives the rays and CPU time adaptivity buys.
Rows 1, 2, 4 and 5 are timed (CPU seconds of the process, all threads; rows 4
and 5 are the trace, and row 5's combining of L and g, not the plan: the
control's FFTs are in the target's time); row 3 traces three times the rays it
uses, so it is not.
Each row's PSNR is that of the MSE averaged over ``--seeds`` renders (row 1
is deterministic: one). PSNR is on the clipped display image, peak 1,
against the accuracy bench's converged reference (``converged_reference``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from datagen.bench.report import markdown_table

HELP = "grid-fair vs our tracer at equal rays, one difference at a time (section 'gap')"
SECTION = "gap"
#: The five renders per ray count, in the order each differs from the one before.
METHODS = ("grid-fair", "scrambled points", "ours, one scramble", "ours, 3 scrambles", "ours, layer control")
#: The renders that are timed (``ours, one scramble`` traces rays it does not use).
TIMED = ("grid-fair", "scrambled points", "ours, 3 scrambles", "ours, layer control")


def add_arguments(parser):
    from datagen.bench.accuracy import SCENE_LADDER
    parser.add_argument("--size", type=int, default=256, help="frame px (square; default 256)")
    parser.add_argument("--scenes", type=int, default=len(SCENE_LADDER),
                        help=f"how many scenes of the accuracy bench's ladder (1-{len(SCENE_LADDER)})")
    parser.add_argument("--grid-sizes", default="15,21,31",
                        help="grid-fair's points per side; each sets the ray count of a row (default 15,21,31)")
    parser.add_argument("--seeds", type=int, default=2, help="renders averaged per randomised row (default 2)")
    parser.add_argument("--target", type=float, default=45.0, help="ours at this display PSNR target (dB)")


@dataclass(frozen=True)
class GapRow:
    """One scene at one ray count: per method its display PSNR (dB) and CPU seconds (None: not timed)."""

    scene: str
    grid_size: int
    rays: int
    psnr: dict
    cpu: dict

    def step(self, method: str) -> float:
        """dB the previous method of ``METHODS`` leads ``method`` by."""
        index = METHODS.index(method)
        return self.psnr[METHODS[index - 1]] - self.psnr[method]


@dataclass(frozen=True)
class TargetRow:
    """Ours at the target: rays per pixel, measured PSNR and CPU seconds."""

    scene: str
    rays: float
    psnr: float
    cpu: float


@dataclass(frozen=True)
class GapResult:
    command: str
    machine: str
    load_averages: tuple[float, float]
    references: dict
    rows: tuple[GapRow, ...]
    targets: tuple[TargetRow, ...]
    target_db: float

    def markdown(self) -> str:
        lines = ["## grid-fair and our tracer at equal rays", "",
                 f"Written by `{self.command}` on {self.machine}; load average {self.load_averages[0]:.1f} at the "
                 f"start, {self.load_averages[1]:.1f} at the end.", "",
                 "Each render differs from the one left of it in one thing: grid-fair's grid -> each pixel's own "
                 "scrambled Sobol points (the point set) -> our tracer through those same aperture points (its "
                 "film treatment: box texels, the film offset integrated over the pixel square, a 4D sample only "
                 "where it cannot be) -> the same rays split over 3 independent scrambles (the "
                 "replicates the error estimate needs) -> with the blurred-layer control variate (the tracer as it "
                 "renders). Rays per pixel are the grid's aperture points; "
                 "'3 scrambles' takes the nearest multiple of 3. PSNR (dB) on the clipped display against the "
                 "accuracy bench's converged reference (" + ", ".join(
                     f"'{name}' {info}" for name, info in self.references.items()) + "); CPU s of the process, "
                 "all threads (ours: the trace; with the control, and its combining of L and g, not the FFTs of "
                 "its plan).", ""]
        header = ["scene", "grid", "rays/px", *(f"{m} (dB)" for m in METHODS), *(f"{m} CPU s" for m in TIMED)]
        lines.append(markdown_table(header, [
            [row.scene, f"{row.grid_size}x{row.grid_size}", row.rays, *(f"{row.psnr[m]:.2f}" for m in METHODS),
             *(f"{row.cpu[m]:.3f}" for m in TIMED)] for row in self.rows]))
        lines += ["", "What each difference costs, dB at equal rays (mean over the ray counts; range):", ""]
        steps = []
        for scene in dict.fromkeys(row.scene for row in self.rows):
            rows = [row for row in self.rows if row.scene == scene]
            cells = []
            for method in METHODS[1:]:
                values = [row.step(method) for row in rows]
                cells.append(f"{np.mean(values):+.2f} ({min(values):+.2f} to {max(values):+.2f})")
            steps.append([scene, *cells])
        lines.append(markdown_table(["scene", "grid -> scrambled points", "-> our film treatment",
                                     "-> 3 scrambles", "-> layer control"], steps))
        lines += ["", "A positive figure is what the change loses, a negative one what it gains: rays from the pixel "
                  "centre converge to another image than the footprint-integrated reference, so where grid-fair's "
                  "PSNR stops rising with its grid, our film treatment gains. Ours at the "
                  f"{self.target_db:g} dB target "
                  "(rays where its estimate wants them): " + "; ".join(
                      f"'{t.scene}' {t.rays:.0f} rays/px, {t.psnr:.2f} dB, {t.cpu:.2f} CPU s" for t in self.targets)
                  + "."]
        return "\n".join(lines) + "\n"


def _config(args):
    from datagen.bench.accuracy import SCENE_LADDER
    from datagen.errors import UserError

    try:
        grid_sizes = tuple(int(part) for part in str(args.grid_sizes).split(","))
    except ValueError:
        raise UserError(f"--grid-sizes {args.grid_sizes}: use comma-separated integers >= 3, e.g. 15,21,31") from None
    if any(size < 3 for size in grid_sizes):
        raise UserError(f"--grid-sizes {args.grid_sizes}: a grid has >= 3 points per side (MPIB's end points)")
    if not 1 <= args.scenes <= len(SCENE_LADDER):
        raise UserError(f"--scenes {args.scenes}: use 1-{len(SCENE_LADDER)}")
    if args.size < 16:
        raise UserError(f"--size {args.size}: use a frame of 16 px or more")
    if args.seeds < 1:
        raise UserError(f"--seeds {args.seeds}: use 1 or more renders per row")
    if not 10.0 <= args.target <= 100.0:
        raise UserError(f"--target {args.target}: use a display PSNR in 10-100 dB")
    return grid_sizes


def measure(args, progress=lambda line: None) -> GapResult:
    from datagen.assets import load_library
    from datagen.bench.accuracy import SCENE_LADDER, AccuracyConfig, ladder_scene
    from datagen.bench.report import machine_line

    grid_sizes = _config(args)
    machine, load_at_start = machine_line(), os.getloadavg()[0]
    library = load_library()
    references, rows, targets = {}, [], []
    for spec in SCENE_LADDER[:args.scenes]:
        bench = ladder_scene(spec, args.size, library)
        scene_rows, target, reference = measure_scene(bench, grid_sizes, args.seeds, args.target,
                                                      AccuracyConfig(size=args.size, scenes=args.scenes), progress)
        references[spec.name] = reference
        rows += scene_rows
        targets.append(target)
    command = (f"datagen bench gap --size {args.size} --scenes {args.scenes} "
               f"--grid-sizes {','.join(map(str, grid_sizes))} --seeds {args.seeds} --target {args.target:g}")
    return GapResult(command, machine, (load_at_start, os.getloadavg()[0]), references, tuple(rows),
                     tuple(targets), float(args.target))


def measure_scene(bench, grid_sizes, seeds: int, target_db: float, config, progress):
    """(rows, TargetRow, reference description) for one ladder scene."""
    from datagen.bench.accuracy import Timer, compile_tracer, converged_reference
    from datagen.metrics import display_clipped, psnr_from_mse
    from renderers.baselines.grid_fair import render_grid_fair, render_scrambled_points
    from renderers.baselines.mpib import mpib_aperture_grid
    from renderers.raytrace import DEFAULT_QUALITY, RayBudget, render
    from renderers.raytrace.layers import pack_layers
    from renderers.raytrace.planner import DEFAULT_TILE_SIZE, plan_work

    scene, lens = bench.scene, bench.lens
    reference, info = converged_reference(scene, lens, config)
    truth = display_clipped(reference.linear, lens.gamma).astype(np.float64)
    layers = pack_layers(scene)
    _, work = plan_work(scene.width, scene.height, layers, lens, RayBudget(quality=DEFAULT_QUALITY), DEFAULT_TILE_SIZE)
    timer = Timer()

    def mse(linear) -> float:
        return float(np.mean((display_clipped(np.nan_to_num(linear), lens.gamma) - truth) ** 2))

    def over_seeds(render_one) -> tuple[float, float]:
        """PSNR of the mean MSE, and the mean CPU seconds, of ``render_one(seed) -> (linear, CPU s)``."""
        renders = [render_one(seed) for seed in range(seeds)]
        return (psnr_from_mse(float(np.mean([mse(image) for image, _ in renders]))),
                float(np.mean([seconds for _, seconds in renders])))

    def timed(call, *args) -> tuple[np.ndarray, float]:
        with timer:
            image = call(*args).linear
        return image, timer.cpu

    # Compile outside the clock.
    render_grid_fair(scene, lens, 3)
    render_scrambled_points(scene, lens, 2)
    uniform_trace(layers, lens, work, 1, 3, 0, control=True)
    compile_tracer(scene, lens)
    rows = []
    for grid_size in grid_sizes:
        rays = len(mpib_aperture_grid(grid_size, lens.aperture.blades, lens.aperture.rotation))
        image, cpu = timed(render_grid_fair, scene, lens, grid_size)  # deterministic: one render
        psnrs, cpus = {"grid-fair": psnr_from_mse(mse(image))}, {"grid-fair": cpu}
        psnrs["scrambled points"], cpus["scrambled points"] = over_seeds(
            lambda seed: timed(render_scrambled_points, scene, lens, rays, seed))
        psnrs["ours, one scramble"], _ = over_seeds(lambda seed: uniform_trace(layers, lens, work, rays, 1, seed))
        psnrs["ours, 3 scrambles"], cpus["ours, 3 scrambles"] = over_seeds(
            lambda seed: uniform_trace(layers, lens, work, max(round(rays / 3), 1), 3, seed))
        psnrs["ours, layer control"], cpus["ours, layer control"] = over_seeds(
            lambda seed: uniform_trace(layers, lens, work, max(round(rays / 3), 1), 3, seed, control=True))
        row = GapRow(bench.spec.name, grid_size, rays, psnrs, cpus)
        progress(f"{bench.spec.name} {grid_size}x{grid_size} ({rays} rays): "
                 + ", ".join(f"{m} {row.psnr[m]:.2f} dB" for m in METHODS))
        rows.append(row)
    with timer:
        result = render(scene, lens, RayBudget(target_db=target_db, seed=1), layers=layers)
    target = TargetRow(bench.spec.name, result.stats["samples_per_pixel"]["mean"], psnr_from_mse(mse(result.linear)),
                       timer.cpu)
    return rows, target, f"{info.samples_per_pixel:.0f} rays/px, estimated {info.estimated_psnr:.1f} dB"


def uniform_trace(layers, lens, work, rays_per_scramble: int, scrambles: int, seed: int, control: bool = False):
    """Our tracer with ``rays_per_scramble`` rays in each of the first ``scrambles`` split estimates of
    every pixel the plan traces (``work.samples > 1``; the others keep their exact part and single ray):
    (linear (H, W, 3) float64, CPU seconds of the trace). Every split is traced, so with fewer than
    ``SPLITS`` scrambles the seconds are not the image's. ``control``: with the plan's blurred-layer
    control (``layer_control.ControlCombiner``, its combining timed too; all ``SPLITS`` scrambles)."""
    import time

    from renderers.raytrace.kernel import SPLITS
    from renderers.raytrace.layer_control import ControlCombiner
    from renderers.raytrace.planner import DEFAULT_TILE_SIZE
    from renderers.raytrace.render import trace_work

    if control and scrambles != SPLITS:
        raise ValueError(f"the control combines all {SPLITS} scrambles")
    traced = work.samples > 1
    total = np.where(traced, SPLITS * rays_per_scramble, work.samples).astype(np.int64)
    shape = work.samples.shape
    sums = np.zeros((*shape, SPLITS, 4))
    combiner = ControlCombiner(work.layer_control, work.offset, sums) if control else None
    clock = time.process_time()
    trace_work(layers, lens, work, seed, True, DEFAULT_TILE_SIZE, np.zeros(shape, np.int64), total, sums,
               combiner.control_sums if control else None, np.zeros(shape, np.int64))
    offset = work.offset
    if control:
        combiner.update(sums, total, np.ones(shape, np.bool_))
        sums, offset = combiner.sums, combiner.offset
    seconds = time.process_time() - clock
    # A one-ray pixel holds its exact ray in every split; a pixel without rays, 0 (its value is the offset).
    traced_mean = sums[..., :scrambles, :3].sum(axis=2) / (scrambles * rays_per_scramble)
    linear = offset[..., :3] + np.where(traced[..., None], traced_mean, sums[..., 0, :3])
    return np.maximum(linear, 0.0), seconds
