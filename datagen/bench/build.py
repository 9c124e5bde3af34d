"""Measure a build: seconds per scene per stage, and the projected scenes per hour.

Builds --scenes scenes (default 4) at --size (default 512) with --recipe
(default: default) into a temporary folder with --workers processes, then
reads every scene's timings.json. Per stage it reports wall and CPU
seconds per scene in one worker. CPU seconds do not grow when other
programs share the cores, so the projection to an idle machine divides the
cores by the CPU seconds per scene; the measured wall time per scene (and the
load average during the run) is reported beside it. The result replaces the "build" section of
docs/benchmarks.md. The goal is 1000 scenes per hour on 2 cores (3.6 s per
scene of wall time).
"""
from __future__ import annotations

HELP = "time a small build per stage (default recipe, 512 px) into docs/benchmarks.md"

GOAL_SECONDS_PER_SCENE = 3.6


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, default=4, help="scenes to build (default 4)")
    parser.add_argument("--size", type=int, default=512, help="scene size in px (default 512)")
    parser.add_argument("--recipe", default="default", help="preset or .toml (default: default)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override, as for datagen build")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md")


def run(args) -> int:
    import json
    import os
    import tempfile
    from pathlib import Path

    import numpy as np

    from datagen.bench.report import markdown_table, write_section
    from datagen.dataset.layout import TIMINGS_NAME, read_sidecar, scene_dir
    from datagen.pipeline.local import build_local
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import STAGES, BuildJob
    from datagen.errors import UserError

    if args.scenes < 1 or args.workers < 1:
        raise UserError("--scenes and --workers must be at least 1")
    recipe = load_recipe(args.recipe, args.overrides, size=args.size)
    with tempfile.TemporaryDirectory(prefix="bench-build-") as out:
        job = BuildJob(out=out, recipe=recipe, seed=args.seed)
        load_before = os.getloadavg()[0]
        summary = build_local(job, args.scenes, workers=args.workers, progress=True)
        load_after = os.getloadavg()[0]
        if summary.failures:
            raise UserError(f"the benchmark build failed: {summary.format()}")
        per_scene = []
        spp, max_blur, rays = [], [], 0
        for index in range(args.scenes):
            folder = Path(out) / scene_dir(index)
            per_scene.append(json.loads((folder / TIMINGS_NAME).read_text()))
            for variant in read_sidecar(folder)["variants"]:
                spp.append(variant["render_stats"]["samples_per_pixel"]["mean"])
                rays += variant["render_stats"]["samples_per_pixel"]["total"]
                max_blur.append(variant["max_abs_defocus"])
    wall = {stage: float(np.mean([t["stages"].get(stage, 0.0) for t in per_scene])) for stage in STAGES}
    cpu = {stage: float(np.mean([t["cpu_stages"].get(stage, 0.0) for t in per_scene])) for stage in STAGES}
    cpu_total = sum(cpu.values())
    cores = os.cpu_count() or 1
    idle_per_scene = cpu_total / min(cores, args.workers)
    wall_per_scene = summary.wall_seconds / args.scenes
    rows = [[stage, wall[stage], cpu[stage], 100.0 * cpu[stage] / cpu_total] for stage in STAGES]
    rows.append(["total", sum(wall.values()), cpu_total, 100.0])
    dominant = max(STAGES, key=cpu.get)
    verdict = "meets" if idle_per_scene <= GOAL_SECONDS_PER_SCENE else "misses"
    ns_per_ray = 1e9 * cpu["raytrace"] * args.scenes / max(rays, 1)
    # CPU left for ray tracing within the goal, once the other stages are paid.
    ray_budget = GOAL_SECONDS_PER_SCENE * min(cores, args.workers) - (cpu_total - cpu["raytrace"])
    ray_factor = cpu["raytrace"] / ray_budget if ray_budget > 0 else float("inf")
    markdown = "\n".join([
        "## build",
        "",
        f"`datagen bench build --scenes {args.scenes} --size {args.size} --recipe {args.recipe} "
        f"--workers {args.workers}`" + "".join(f" --set {o}" for o in args.overrides) + ": "
        f"{recipe.variants} variants per scene, ray-tracer quality {recipe.render.quality:g}, "
        f"K {recipe.lens.K.dist} {recipe.lens.K.bounds()}, "
        f"{recipe.scene.n_foregrounds} foregrounds."
        " Wall time includes starting the worker processes (numba loads its cache there).",
        "",
        markdown_table(["stage", "wall s per scene (one worker)", "CPU s per scene", "CPU share %"], rows),
        "",
        f"- Measured: {summary.wall_seconds:.1f} s wall for {args.scenes} scenes with {args.workers} "
        f"workers = {wall_per_scene:.2f} s per scene, with the load average at {load_before:.1f} "
        f"before and {load_after:.1f} after on {cores} cores (other programs shared them).",
        f"- Projected on {min(cores, args.workers)} idle cores: {cpu_total:.1f} CPU s / "
        f"{min(cores, args.workers)} = **{idle_per_scene:.2f} s per scene**, "
        f"{3600.0 / idle_per_scene:.0f} scenes per hour. The goal is {GOAL_SECONDS_PER_SCENE} s "
        f"(1000 per hour): this {verdict} it by a factor {idle_per_scene / GOAL_SECONDS_PER_SCENE:.2f}.",
        f"- Dominant stage: **{dominant}** ({100.0 * cpu[dominant] / cpu_total:.0f}% of CPU time). Mean rays per pixel over variants: {np.mean(spp):.0f} "
        f"(min {np.min(spp):.0f}, max {np.max(spp):.0f}); max |S| per variant: mean "
        f"{np.mean(max_blur):.1f} px, max {np.max(max_blur):.1f} px.",
        f"- Ray tracing costs {ns_per_ray:.0f} ns of CPU per ray ({rays / args.scenes / 1e6:.0f} M rays "
        f"per scene). Rays per pixel grow linearly with `render.quality` and with the blurred "
        f"footprint 1 + 4r + pi r^2 of the largest reaching blur r (`renderers.raytrace.budget`). "
        + (f"Meeting the goal with this tracer needs {ray_factor:.1f}x fewer rays per scene, e.g. "
           f"`--set render.quality={recipe.render.quality / ray_factor:.2g}` (noisier ground truth), "
           "a smaller K range or fewer variants." if ray_factor > 1 else "The goal is met."),
    ])
    print(markdown)
    if not args.no_write:
        print(f"wrote section 'build' of {write_section('build', markdown)}")
    return 0
