"""Measure scale-out: scenes per minute on Dask with 1 and 2 workers and on the local pool.

In one run, on the same recipe and --scenes, each into its own temporary
folder: a LocalCluster of 1 worker, a LocalCluster of 2 workers (each
warmed up first with one untimed scene per worker, so numba's cache is
loaded; cluster start-up is reported apart), and the local process pool of
2 workers (its pool starts inside the timed build, as in real use).

Per-task overhead is what a worker spends on a task outside the scene:
(workers x build wall - the scenes' in-task seconds) / scenes, as a share
of the in-task seconds per scene. The goal is 2 Dask workers >= 1.8x one
worker on 2 cores, overhead < 2 %. Other processes on the machine distort
both: the load average before and after is reported with the figures, and
the CPU share (CPU seconds the scenes got / workers x wall, from each
scene's timings.json) tells waiting for cores apart from Dask's own
overhead. The result replaces the "scale" section of docs/benchmarks.md.
"""
from __future__ import annotations

from dataclasses import dataclass

HELP = "scenes/minute on Dask (1 and 2 workers) and the local pool, into docs/benchmarks.md"

GOAL_SPEEDUP = 1.8
GOAL_OVERHEAD_PERCENT = 2.0


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, default=8, help="scenes per configuration (default 8)")
    parser.add_argument("--size", type=int, default=64, help="scene size in px (default 64)")
    parser.add_argument("--recipe", default="default", help="preset or .toml (default: default)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override, as for datagen build")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md")


@dataclass
class Measured:
    """One configuration's timed build."""

    name: str
    workers: int
    summary: object       # runner.BuildSummary
    cpu_seconds: float    # CPU seconds inside the scene tasks, summed over scenes
    startup: float | None = None

    @property
    def scenes_per_minute(self) -> float:
        return 60.0 * self.summary.built / self.summary.wall_seconds

    def row(self) -> list:
        built, wall = self.summary.built, self.summary.wall_seconds
        in_task = self.summary.scene_seconds / built
        overhead = (self.workers * wall - self.summary.scene_seconds) / built
        return [self.name, self.scenes_per_minute, wall, in_task, overhead, 100.0 * overhead / in_task,
                self.cpu_seconds / built, 100.0 * self.cpu_seconds / (self.workers * wall),
                "-" if self.startup is None else f"{self.startup:.1f}"]


def run(args) -> int:
    import os
    import tempfile
    import time
    from pathlib import Path

    from datagen.bench.report import markdown_table, write_section
    from datagen.build.distributed import build_distributed, connect
    from datagen.build.local import build_local
    from datagen.build.recipe import load_recipe
    from datagen.build.scene_job import BuildJob
    from datagen.errors import UserError

    if args.scenes < 2:
        raise UserError(f"--scenes {args.scenes}: use at least 2 scenes per configuration")
    recipe = load_recipe(args.recipe, args.overrides, size=args.size)
    load_before = os.getloadavg()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        def job(name, seed=args.seed):
            return BuildJob(out=str(Path(tmp) / name), recipe=recipe, seed=seed)

        for workers in (1, 2):
            start = time.perf_counter()
            with connect("local", workers) as client:
                client.wait_for_workers(workers)
                startup = time.perf_counter() - start
                # Untimed: one scene per worker (another seed) loads numba's cache in each.
                build_distributed(job(f"warmup-{workers}", args.seed + 1), workers, client, progress=False)
                timed = job(f"dask-{workers}")
                summary = build_distributed(timed, args.scenes, client, progress=True)
            results.append(Measured(f"Dask LocalCluster, {workers} worker{'s' * (workers > 1)}", workers,
                                    summary, _cpu_seconds(timed.out, args.scenes), startup))
        timed = job("local-2")
        summary = build_local(timed, args.scenes, workers=2, progress=True)
        results.append(Measured("local process pool, 2 workers", 2, summary,
                                _cpu_seconds(timed.out, args.scenes)))
    load_after = os.getloadavg()
    for result in results:
        if result.summary.failures or result.summary.built != args.scenes:
            raise UserError(f"the benchmark build ({result.name}) failed: {result.summary.format()}")

    one, two, pool = results
    speedup = two.scenes_per_minute / one.scenes_per_minute
    overhead_one = one.row()[5]
    command = (f"datagen bench scale --scenes {args.scenes} --size {args.size} --recipe {args.recipe}"
               + "".join(f" --set {o}" for o in args.overrides))
    markdown = "\n".join([
        "## scale",
        "",
        f"`{command}`: {args.scenes} scenes per configuration, {recipe.variants} variant(s) per scene, "
        f"ray-tracer quality {recipe.render.quality:g}, {args.size} px. Dask runs are timed after one "
        "untimed warm-up scene per worker; cluster start-up is apart. In-task s: wall seconds inside "
        "the scene's stages. Overhead: worker-seconds per task outside them (workers x wall - "
        "in-task s, per scene). CPU share: CPU seconds the scenes got / (workers x wall); below "
        "100 % the workers waited, for Dask or for cores that other processes held.",
        "",
        markdown_table(["configuration", "scenes/min", "wall s", "in-task s per scene",
                        "overhead s per task", "overhead %", "CPU s per scene", "CPU share %",
                        "start-up s"], [result.row() for result in results]),
        "",
        f"- Speed-up, 2 Dask workers over 1: **{speedup:.2f}x** (goal >= {GOAL_SPEEDUP}x: "
        f"{'met' if speedup >= GOAL_SPEEDUP else 'missed'}); local pool / 2 Dask workers: "
        f"{pool.scenes_per_minute / two.scenes_per_minute:.2f}.",
        f"- Dask overhead with 1 worker: **{overhead_one:.1f} %** of scene time (goal < "
        f"{GOAL_OVERHEAD_PERCENT} %: {'met' if overhead_one < GOAL_OVERHEAD_PERCENT else 'missed'}).",
        f"- Load average (1 min) before / after: {load_before[0]:.1f} / {load_after[0]:.1f} on "
        f"{os.cpu_count()} cores. A load above the core count means other processes shared the "
        "cores: the speed-up is then understated and the overhead noisy; on a quiet machine rerun "
        f"`{command}`.",
    ])
    print(markdown)
    if not args.no_write:
        print(f"wrote section 'scale' of {write_section('scale', markdown)}")
    return 0


def _cpu_seconds(out: str, scenes: int) -> float:
    """CPU seconds of the scenes' stages, from their timings.json (``cpu_stages``)."""
    import json
    from pathlib import Path

    from datagen.build.layout import TIMINGS_NAME, scene_dir

    return sum(sum(json.loads((Path(out) / scene_dir(index) / TIMINGS_NAME).read_text())
                   ["cpu_stages"].values()) for index in range(scenes))
