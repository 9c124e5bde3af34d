"""Measure a build: CPU seconds per scene per stage, and whether every variant meets its target.

Builds ``--scenes`` scenes (default 4) at ``--size`` (default 512) with
``--recipe`` (default: default) into a temporary folder with ``--workers``
processes and reads every scene's timings.json and sidecar. Per stage it
reports wall and CPU seconds per scene in one worker. CPU seconds do not
grow when other programs share the cores, so the projection to an idle
machine divides the cores by the CPU seconds per scene; the measured wall
time per scene (and the load average during the run) is reported beside it.
The goal is 1000 scenes per hour on 2 cores: 7.2 CPU s per scene.

Accuracy, judged against something the build did not compute: every
variant's stored ``bokeh_linear`` is compared, in the display space of its
own gamma, with an independent reference, the plain ray tracer (no closed
forms or control variates, ``RayBudget(exact=False)``) with another seed at
``--reference-factor`` (default 8) times the target's rays, i.e. a target
10 log10(8) = 9.0 dB higher. ``--compare-quality Q`` (default 0.25, the
former fixed default; 0 = skip) also renders every variant at that fixed
quality and reports its rays and PSNR against the same reference.

The speed baseline on the build's own variants: ``--compare-grid`` (default
5,7,9,11,15,21,31,41; 0 = skip) renders every variant with grid-fair
(``renderers.baselines.grid_fair``: MPIB's fixed-grid method written as
well as our tracer) up that ladder of grids until it reaches the target
against the same reference, and re-renders it with our tracer exactly as the
build did (same budget and seed: the stored image, which the check asserts),
both timed in this one process, interleaved (CPU seconds of all threads,
setup included). Two comparisons follow: per variant, the smallest grid of
the ladder that reaches the target (an oracle: it is chosen against the
reference, which a build does not have); and one grid for every variant
(a build must choose its grid before it renders): the largest of those least
grids, over the variants that some grid of the ladder brings to the target,
at which the variants that passed below it are rendered again. The report
is the ``build`` section of benchmarks.md for the default recipe, ``build-NAME``
for another (``--recipe polygon``: the same check over circle and polygon
apertures).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from datagen.bench.report import markdown_table

HELP = "time a small build per stage (default recipe, 512 px) and check every variant against an 8x reference"
SECTION = "build"

#: 1000 scenes per hour on 2 cores.
GOAL_CPU_SECONDS_PER_SCENE = 7.2
#: The warm-up scene's size (px): small, with the same recipe, so it compiles what the build will run.
WARM_UP_SIZE = 64
#: grid-fair's grids (n x n aperture points before cutting to the aperture) tried per variant.
GRID_LADDER = (5, 7, 9, 11, 15, 21, 31, 41)


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, default=4, help="scenes to build (default 4)")
    parser.add_argument("--size", type=int, default=512, help="scene size in px (default 512)")
    parser.add_argument("--recipe", default="default", help="preset or .toml (default: default)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override, as for datagen build")
    parser.add_argument("--reference-factor", type=float, default=8.0,
                        help="reference rays as a multiple of the target's (default 8; 0 = no accuracy check)")
    parser.add_argument("--compare-quality", type=float, default=0.25,
                        help="also render each variant at this fixed quality (default 0.25; 0 = skip)")
    parser.add_argument("--compare-grid", default=",".join(map(str, GRID_LADDER)),
                        help="grid-fair's ladder of grids (n x n), rendered per variant until it reaches the "
                             f"target (default {','.join(map(str, GRID_LADDER))}; 0 = skip)")


@dataclass(frozen=True)
class VariantCheck:
    scene: int
    variant: int
    gamma: float
    K: float
    blades: int
    max_abs_defocus: float
    arnet_scale: float
    iunet_steps: int      # IUNet passes demo.py runs: int(log2 s) + 1, the last at full resolution
    rays_per_pixel: float
    estimated_db: float | None
    measured_db: float | None = None
    fixed_rays_per_pixel: float | None = None
    fixed_db: float | None = None
    cpu_seconds: float | None = None      # our tracer, re-rendered as the build did, in the check's process
    grid_rungs: tuple = ()                # GridRung per grid-fair render: up the ladder, then the one grid for all


@dataclass(frozen=True)
class GridRung:
    """One grid-fair render of a variant: its grid (n x n), aperture points, CPU s and PSNR against the
    variant's reference."""
    grid: int
    rays_per_pixel: int
    cpu_seconds: float
    db: float


def _least_grid(check: VariantCheck, target: float) -> GridRung | None:
    """The first rung of the variant's ladder at or above ``target`` dB (None: no rung reached it)."""
    return next((rung for rung in check.grid_rungs if rung.db >= target), None)


@dataclass(frozen=True)
class BuildResult:
    command: str
    recipe_name: str
    recipe_line: str
    scenes: int
    workers: int
    wall_seconds: float
    load: tuple[float, float]
    cores: int
    stages: list                      # (stage, wall s per scene, CPU s per scene)
    variants: list = field(default_factory=list)   # VariantCheck
    target_db: float | None = None
    reference_factor: float = 0.0
    compare_quality: float = 0.0
    compare_grids: tuple = ()
    check_cpu_seconds: float = 0.0

    @property
    def section(self) -> str:
        """benchmarks.md section: ``build`` for the default recipe, ``build-NAME`` for another."""
        return SECTION if self.recipe_name == "default" else f"{SECTION}-{self.recipe_name}"

    @property
    def cpu_per_scene(self) -> float:
        return sum(cpu for _, _, cpu in self.stages)

    def markdown(self) -> str:
        import numpy as np

        total_cpu = self.cpu_per_scene
        rows = [[stage, wall, cpu, 100.0 * cpu / total_cpu] for stage, wall, cpu in self.stages]
        rows.append(["total", sum(w for _, w, _ in self.stages), total_cpu, 100.0])
        cores = min(self.cores, self.workers)
        verdict = "meets" if total_cpu <= GOAL_CPU_SECONDS_PER_SCENE else "misses"
        lines = [
            f"## {self.section}", "",
            f"`{self.command}`: {self.recipe_line}",
            " Wall time includes starting the worker processes (numba loads its cache there, filled first by"
            f" a {WARM_UP_SIZE} px scene outside the clock).", "",
            markdown_table(["stage", "wall s per scene (one worker)", "CPU s per scene", "CPU share %"], rows), "",
            f"- **{total_cpu:.2f} CPU s per {self.scenes and 'scene'}** ({3600.0 * cores / total_cpu:.0f} scenes "
            f"per hour on {cores} idle cores); the goal, {GOAL_CPU_SECONDS_PER_SCENE:g} CPU s per scene "
            f"(1000 per hour on 2 cores): this {verdict} it.",
            f"- Measured: {self.wall_seconds:.1f} s wall for {self.scenes} scenes with {self.workers} workers, "
            f"load average {self.load[0]:.1f} before and {self.load[1]:.1f} after on {self.cores} cores "
            "(other programs shared them).",
        ]
        checks = self.variants
        if checks:
            blur = np.array([c.max_abs_defocus for c in checks])
            steps = np.array([c.iunet_steps for c in checks])
            rays = np.array([c.rays_per_pixel for c in checks])
            lines.append(
                f"- {len(checks)} variants: max|S| {blur.min():.1f}-{blur.max():.1f} px (median "
                f"{np.median(blur):.1f}); {np.mean(blur > 10.0):.0%} at max|S| > 10 px (ARNet scale s > 1); "
                "IUNet passes (int(log2 s) + 1, datagen.dataset.targets.iunet_levels) " + ", ".join(f"{k}: {np.mean(steps == k):.0%}" for k in sorted(set(steps.tolist())))
                + f"; rays per pixel per variant: mean {rays.mean():.0f}, max {rays.max():.0f}.")
        measured = [c for c in checks if c.measured_db is not None]
        if measured:
            met = [c for c in measured if c.measured_db >= self.target_db]
            lines.append(
                f"- Against the independent reference (plain tracer, another seed, {self.reference_factor:g}x "
                f"the target's rays): **{len(met)} of {len(measured)} variants ({len(met) / len(measured):.0%}) "
                f"at >= {self.target_db:g} dB**, min {min(c.measured_db for c in measured):.1f} dB. "
                f"The check took {self.check_cpu_seconds:.0f} CPU s.")
            polygons = [c for c in measured if c.blades]
            if polygons:
                circles = [c for c in measured if not c.blades]
                lines.append("- By aperture: " + "; ".join(
                    f"{name} {sum(c.measured_db >= self.target_db for c in group)} of {len(group)} "
                    f"(min {min(c.measured_db for c in group):.1f} dB)"
                    for name, group in (("circle", circles), ("polygon", polygons)) if group) + ".")
        fixed = [c for c in measured if c.fixed_rays_per_pixel is not None]
        if fixed:
            ours = sum(c.rays_per_pixel for c in fixed)
            theirs = sum(c.fixed_rays_per_pixel for c in fixed)
            lines.append(
                f"- Fixed quality {self.compare_quality:g} on the same variants: {theirs / len(fixed):.0f} rays "
                f"per pixel per variant against {ours / len(fixed):.0f} at the target, "
                f"**{theirs / ours:.2f}x the rays**; its PSNR against the same reference "
                f"{min(c.fixed_db for c in fixed):.1f}-{max(c.fixed_db for c in fixed):.1f} dB, "
                f"{sum(c.fixed_db < self.target_db for c in fixed)} of {len(fixed)} below {self.target_db:g} dB.")
        lines += self._grid_fair_lines(measured)
        if measured:
            gridded = bool(measured[0].grid_rungs)
            lines += ["", markdown_table(
                ["scene", "variant", "gamma", "K", "blades", "max abs S px", "rays/px", "estimated dB",
                 "measured dB"] + ([f"q {self.compare_quality:g} rays/px", f"q {self.compare_quality:g} dB"]
                                  if fixed else [])
                + (["ours CPU s", "grid-fair grid", "grid-fair dB", "grid-fair CPU s"] if gridded else []),
                [[c.scene, c.variant, c.gamma, c.K, c.blades, c.max_abs_defocus, c.rays_per_pixel,
                  c.estimated_db, c.measured_db] + ([c.fixed_rays_per_pixel, c.fixed_db] if fixed else [])
                 + (self._grid_columns(c) if gridded else []) for c in measured])]
        return "\n".join(lines) + "\n"

    def _grid_columns(self, check: VariantCheck) -> list:
        """ours CPU s, then grid-fair's least grid reaching the target (or its last rung, marked) with its
        PSNR and CPU s."""
        rung = _least_grid(check, self.target_db)
        shown = rung or check.grid_rungs[-1]
        return [check.cpu_seconds, f"{shown.grid}x{shown.grid}" + ("" if rung else " (never)"), shown.db,
                shown.cpu_seconds]

    def _grid_fair_lines(self, measured: list) -> list:
        """The grid-fair comparison: per variant at its least grid (an oracle), and one grid for all."""
        import numpy as np

        checks = [c for c in measured if c.grid_rungs]
        if not checks:
            return []
        target, ladder = self.target_db, ",".join(str(g) for g in self.compare_grids)
        ours = np.array([c.cpu_seconds for c in checks])
        reached = [(c, _least_grid(c, target)) for c in checks]
        passed = [(c, rung) for c, rung in reached if rung is not None]
        lines = [f"- grid-fair (MPIB's method written as well as ours, `renderers.baselines.grid_fair`) on the "
                 f"same variants against the same reference, up the ladder {ladder}: {len(passed)} of "
                 f"{len(checks)} reach {target:g} dB."]
        if passed:
            ratio = np.array([rung.cpu_seconds / c.cpu_seconds for c, rung in passed])
            theirs = sum(rung.cpu_seconds for _, rung in passed)
            mine = sum(c.cpu_seconds for c, _ in passed)
            lines.append(
                f"- Each variant at its least grid reaching {target:g} dB (chosen against the reference: an "
                f"oracle no build has): grid-fair CPU over ours per variant median {np.median(ratio):.2f}x "
                f"({ratio.min():.2f}-{ratio.max():.2f}x), {np.mean(ratio >= 1.0):.0%} of them at >= 1x; "
                f"summed **{theirs:.3g} against {mine:.3g} CPU s, {theirs / mine:.2f}x**.")
        if not passed:
            return lines
        grid = max(rung.grid for _, rung in passed)
        served = [c for c, _ in passed]
        at_grid = [next(r for r in c.grid_rungs if r.grid == grid) for c in served]
        theirs, mine = sum(r.cpu_seconds for r in at_grid), sum(c.cpu_seconds for c in served)
        short = sum(r.db < target for r in at_grid)
        never = len(checks) - len(passed)
        lines.append(
            f"- One grid for every variant (a build fixes its grid before it renders): {grid}x{grid}, the "
            f"largest of those least grids, on the {len(served)} variants some grid of the ladder brings to "
            f"{target:g} dB" + (f" ({short} of them read below it at {grid}x{grid}: more points need not help "
                                "a pixel-centre method)" if short else "")
            + f": grid-fair **{theirs:.3g} CPU s against our {mine:.3g}, {theirs / mine:.2f}x**"
            + (f"; the other {never} stay below {target:g} dB at every grid" if never else "")
            + f". Our tracer in the check's process, re-rendered as the build did (the stored image: asserted): "
            f"{ours.mean():.2f} CPU s per variant.")
        return lines


def measure(args, progress=lambda line: None) -> BuildResult:
    import json
    import os
    import tempfile
    import time
    from pathlib import Path

    import numpy as np

    from datagen.dataset.layout import TIMINGS_NAME, read_sidecar, scene_dir, variant_file
    from datagen.dataset.targets import iunet_levels
    from datagen.errors import UserError
    from datagen.pipeline.local import build_local
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import STAGES, BuildJob

    if args.scenes < 1 or args.workers < 1:
        raise UserError("--scenes and --workers must be at least 1")
    if args.reference_factor < 0 or args.compare_quality < 0:
        raise UserError("--reference-factor and --compare-quality must be >= 0 (0 = skip)")
    grids = _grid_ladder(args.compare_grid)
    recipe = load_recipe(args.recipe, args.overrides, size=args.size)
    target = recipe.render.target_db or None
    checks, check_cpu = [], 0.0
    # numba compiles on first use and caches to disk; after a code change the timed workers would
    # compile instead (~45 CPU s each, inside the first scene's raytrace stage). One small scene first
    # refreshes the cache, so the stages time rendering only.
    with tempfile.TemporaryDirectory(prefix="bench-build-warm-") as warm:
        build_local(BuildJob(out=warm, recipe=load_recipe(args.recipe, args.overrides, size=WARM_UP_SIZE),
                             seed=args.seed), 1, workers=1, progress=False)
    with tempfile.TemporaryDirectory(prefix="bench-build-") as out:
        job = BuildJob(out=out, recipe=recipe, seed=args.seed)
        load_before = os.getloadavg()[0]
        summary = build_local(job, args.scenes, workers=args.workers, progress=True)
        load_after = os.getloadavg()[0]
        if summary.failures:
            raise UserError(f"the benchmark build failed: {summary.format()}")
        per_scene = []
        for index in range(args.scenes):
            folder = Path(out) / scene_dir(index)
            per_scene.append(json.loads((folder / TIMINGS_NAME).read_text()))
            for number, variant in enumerate(read_sidecar(folder)["variants"]):
                scale = float(variant["arnet_scale"])
                stats = variant["render_stats"]
                checks.append(VariantCheck(
                    scene=index, variant=number, gamma=variant["lens"]["gamma"], K=variant["lens"]["K"],
                    blades=variant["lens"]["aperture"]["blades"], max_abs_defocus=variant["max_abs_defocus"],
                    arnet_scale=scale, iunet_steps=len(iunet_levels((args.size, args.size), scale)),
                    rays_per_pixel=stats["samples_per_pixel"]["mean"],
                    estimated_db=stats["target"]["estimated_db"]))
        if args.reference_factor > 0:
            clock = time.process_time()
            checks = _check_against_references(job, args, checks, target, grids, progress)
            check_cpu = time.process_time() - clock
    wall = {stage: float(np.mean([t["stages"].get(stage, 0.0) for t in per_scene])) for stage in STAGES}
    cpu = {stage: float(np.mean([t["cpu_stages"].get(stage, 0.0) for t in per_scene])) for stage in STAGES}
    command = (f"datagen bench build --scenes {args.scenes} --size {args.size} --recipe {args.recipe} "
               f"--workers {args.workers}" + "".join(f" --set {o}" for o in args.overrides))
    render = recipe.render
    recipe_line = (f"{recipe.variants} variants per scene, "
                   + (f"target {render.target_db:g} dB per variant (pilot quality {render.quality:g})"
                      if target else f"fixed quality {render.quality:g}")
                   + f", {_blur_draw(recipe.lens)}, {recipe.scene.n_foregrounds} foregrounds.")
    return BuildResult(command=command, recipe_name=Path(args.recipe).stem, recipe_line=recipe_line, scenes=args.scenes, workers=args.workers,
                       wall_seconds=summary.wall_seconds, load=(load_before, load_after),
                       cores=os.cpu_count() or 1, stages=[(s, wall[s], cpu[s]) for s in STAGES],
                       variants=checks, target_db=target, reference_factor=args.reference_factor,
                       compare_quality=args.compare_quality, compare_grids=grids if target else (),
                       check_cpu_seconds=check_cpu)


def _grid_ladder(text: str) -> tuple:
    """``--compare-grid``'s sizes, ascending and >= 2; () for 0 (skip)."""
    from datagen.errors import UserError
    try:
        sizes = tuple(int(part) for part in str(text).split(","))
    except ValueError:
        sizes = ()
    if sizes == (0,):
        return ()
    if not sizes or any(b <= a for a, b in zip(sizes, sizes[1:])) or sizes[0] < 2:
        raise UserError(f"--compare-grid {text!r}: give ascending grid sizes >= 2 separated by commas "
                        "(e.g. 5,7,9), or 0 to skip")
    return sizes


def _check_against_references(job, args, checks, target, grids, progress):
    """Re-sample each scene, read each variant's stored bokeh, and measure it against a reference; with
    ``grids`` (and a target), time our tracer's render again and grid-fair up the ladder (module docstring)."""
    import time
    from dataclasses import replace

    import numpy as np
    from pathlib import Path

    from datagen.metrics import psnr_display
    from datagen.dataset.layout import scene_dir, variant_file
    from datagen.io.exr import read_exr
    from datagen.seeds import scene_int_seed
    from renderers.baselines.grid_fair import render_grid_fair
    from renderers.raytrace import MAX_TARGET_DB, RayBudget, render

    recipe = job.recipe
    grids = grids if target else ()
    checked, references = [], {}
    for index in range(args.scenes):
        sampled, lenses = _scene_variants(job, index)
        if grids and index == 0:  # load both renderers' compiled code outside the clocks
            render(sampled.scene, lenses[0], recipe.render.budget(0))
            render_grid_fair(sampled.scene, lenses[0], grids[0])
        for number, lens in enumerate(lenses):
            check = next(c for c in checks if c.scene == index and c.variant == number)
            stored = read_exr(Path(job.out) / scene_dir(index) / variant_file(number))[0]["bokeh_linear"]
            level = target if target else check.estimated_db
            reference_db = min(level + 10.0 * math.log10(args.reference_factor), MAX_TARGET_DB)
            seed = scene_int_seed(job.seed, index, f"reference/{number}")
            reference = render(sampled.scene, lens, RayBudget(target_db=reference_db, seed=seed, exact=False))
            measured = psnr_display(stored.astype("float32"), reference.linear, lens.gamma)
            render_seed = scene_int_seed(job.seed, index, f"render/{number}")
            fixed_rays = fixed_db = None
            if args.compare_quality > 0:
                fixed = render(sampled.scene, lens, RayBudget(quality=args.compare_quality, seed=render_seed))
                fixed_rays = fixed.stats["samples_per_pixel"]["mean"]
                fixed_db = psnr_display(fixed.linear, reference.linear, lens.gamma)
            ours_cpu, rungs = None, ()
            if grids:
                clock = time.process_time()
                ours = render(sampled.scene, lens, recipe.render.budget(render_seed))
                ours_cpu = time.process_time() - clock
                if not np.array_equal(ours.linear.astype(np.float16), stored.astype(np.float16)):
                    raise AssertionError(f"scene {index} variant {number}: the re-render is not the stored image")
                rungs = _grid_rungs(sampled.scene, lens, reference.linear, grids, target, render_grid_fair)
                references[index, number] = reference.linear
            checked.append(replace(check, measured_db=measured, fixed_rays_per_pixel=fixed_rays, fixed_db=fixed_db,
                                   cpu_seconds=ours_cpu, grid_rungs=rungs))
            progress(f"scene {index} variant {number}: gamma {lens.gamma:.2f}, K {lens.K:.1f}, "
                     f"{check.rays_per_pixel:.0f} rays/px, estimated {check.estimated_db:.1f} dB, measured "
                     f"{measured:.1f} dB" + (f"; quality {args.compare_quality:g}: {fixed_rays:.0f} rays/px, "
                                             f"{fixed_db:.1f} dB" if fixed_rays else "")
                     + (f"; ours {ours_cpu:.2f} CPU s, grid-fair {rungs[-1].grid}x{rungs[-1].grid} "
                        f"{rungs[-1].db:.1f} dB in {rungs[-1].cpu_seconds:.2f} CPU s" if rungs else ""))
    if references:
        checked = _one_grid_for_all(job, checked, references, target, render_grid_fair, progress)
    return checked


def _one_grid_for_all(job, checks, references, target, render_grid_fair, progress):
    """Render every variant that reached ``target`` below the largest of the variants' least grids at
    that grid too (appended to its rungs), so that one grid's cost for all variants is measured."""
    from dataclasses import replace

    least = [rung for rung in (_least_grid(c, target) for c in checks) if rung is not None]
    if not least:
        return checks
    grid = max(rung.grid for rung in least)  # the least grid serving every variant that some grid serves
    checked = []
    for index in sorted({c.scene for c in checks}):
        wanting = {c.variant for c in checks if c.scene == index and _least_grid(c, target) is not None
                   and not any(r.grid == grid for r in c.grid_rungs)}
        if wanting:
            sampled, lenses = _scene_variants(job, index)
        for check in (c for c in checks if c.scene == index):
            if check.variant in wanting:
                rung = _grid_rung(sampled.scene, lenses[check.variant], grid, references[index, check.variant],
                                  render_grid_fair)
                check = replace(check, grid_rungs=check.grid_rungs + (rung,))
                progress(f"scene {index} variant {check.variant}: grid-fair {grid}x{grid} {rung.db:.1f} dB in "
                         f"{rung.cpu_seconds:.2f} CPU s")
            checked.append(check)
    return checked


def _scene_variants(job, index):
    """Scene ``index`` of the build sampled again, and its variants' lenses, as the build drew them."""
    from datagen.pipeline.recipe import sampler_config
    from datagen.pipeline.scene_job import recipe_library
    from datagen.pipeline.variants import draw_variants
    from datagen.sampler import sample_scene
    from datagen.seeds import scene_rng

    recipe = job.recipe
    sampled = sample_scene(sampler_config(recipe), job.seed, index, recipe_library(recipe))
    lenses = draw_variants(recipe, sampled.composite.disparity.astype("float32"), scene_rng(job.seed, index, "variants"))
    return sampled, lenses


def _grid_rung(scene, lens, grid, reference, render_grid_fair) -> GridRung:
    """One grid-fair render at ``grid``, timed (CPU s of the process) and measured against ``reference``."""
    import time

    from datagen.metrics import psnr_display

    clock = time.process_time()
    result = render_grid_fair(scene, lens, grid)
    cpu = time.process_time() - clock
    return GridRung(grid, result.rays_per_pixel, cpu, psnr_display(result.linear, reference, lens.gamma))


def _grid_rungs(scene, lens, reference, grids, target, render_grid_fair) -> tuple:
    """grid-fair up ``grids`` until a render reaches ``target`` dB against ``reference`` (GridRung each)."""
    rungs = []
    for grid in grids:
        rungs.append(_grid_rung(scene, lens, grid, reference, render_grid_fair))
        if rungs[-1].db >= target:
            break
    return tuple(rungs)


def _blur_draw(lens) -> str:
    """What the recipe's K draw means: K itself, or the frame's largest blur |S| (px)."""
    what = "K" if lens.blur_parameter == "K" else "largest blur max|S| (px)"
    return f"{what} {lens.K.dist} {lens.K.bounds()}, K <= {lens.K_max:g}"
