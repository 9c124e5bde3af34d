"""Measure scale-out: scenes per minute on Dask with 1 and 2 workers and on the local pool.

In one run, on the same recipe, three configurations: a LocalCluster of 1
worker, a LocalCluster of 2 workers (both started first and warmed up with
one untimed scene per worker, so numba's cache is loaded; cluster start-up
is reported apart), and the local process pool of 2 workers (its pool
starts inside each timed build, as in real use). In each of --rounds
rounds every configuration builds the same --scenes scenes in turn, each
into its own temporary folder, so that a change in the machine's load
falls on all three alike; the figures are sums over rounds.

Per-task overhead is what a worker spends on a task outside the scene:
(workers x build wall - the scenes' in-task seconds) / scenes, as a share
of the in-task seconds per scene. The goal is 2 Dask workers >= 1.8x one
worker on 2 cores, overhead < 2 %. Other processes on the machine distort
both: the load average before and after is reported with the figures, and
the CPU share (CPU seconds the scenes got / workers x wall, from each
scene's timings.json) tells waiting for cores apart from Dask's own
overhead. The report is the "scale" section of benchmarks.md.
"""
from __future__ import annotations

from dataclasses import dataclass

from datagen.bench.report import markdown_table
from datagen.errors import UserError

HELP = "scenes/minute on Dask (1 and 2 workers) and the local pool (report section 'scale')"
SECTION = "scale"

GOAL_SPEEDUP = 1.8
GOAL_OVERHEAD_PERCENT = 2.0


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, default=8, help="scenes per configuration and round "
                        "(default 8)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="rounds; each builds --scenes with every configuration in turn (default 2)")
    parser.add_argument("--size", type=int, default=64, help="scene size in px (default 64)")
    parser.add_argument("--recipe", default="default", help="preset or .toml (default: default)")
    parser.add_argument("--seed", type=int, default=0, help="master seed of round 0 (default 0)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override, as for datagen build")


@dataclass
class Measured:
    """One configuration's timed builds, summed over rounds."""

    name: str
    workers: int
    startup: float | None = None  # seconds to start its cluster
    built: int = 0
    wall: float = 0.0
    in_task: float = 0.0          # wall seconds inside the scenes' stages, summed over scenes
    cpu: float = 0.0              # CPU seconds inside them

    def add(self, summary, out: str) -> None:
        if summary.failures or summary.built != summary.requested:
            raise UserError(f"the benchmark build ({self.name}) failed: {summary.format()}")
        self.built += summary.built
        self.wall += summary.wall_seconds
        self.in_task += summary.scene_seconds
        self.cpu += _cpu_seconds(out, summary.built)

    @property
    def scenes_per_minute(self) -> float:
        return 60.0 * self.built / self.wall

    @property
    def overhead_percent(self) -> float:
        return 100.0 * (self.workers * self.wall - self.in_task) / self.in_task

    def row(self) -> list:
        overhead = (self.workers * self.wall - self.in_task) / self.built
        return [self.name, self.scenes_per_minute, self.wall, self.in_task / self.built, overhead,
                self.overhead_percent, self.cpu / self.built,
                100.0 * self.cpu / (self.workers * self.wall),
                "-" if self.startup is None else f"{self.startup:.1f}"]


@dataclass(frozen=True)
class ScaleResult:
    command: str
    rounds: int
    scenes: int
    seed: int
    size: int
    variants: int
    quality: float
    measured: tuple[Measured, Measured, Measured]   # Dask 1 worker, Dask 2 workers, local pool
    load_before: float
    load_after: float

    @property
    def speedup(self) -> float:
        one, two, _ = self.measured
        return two.scenes_per_minute / one.scenes_per_minute

    def markdown(self) -> str:
        import os

        one, two, pool = self.measured
        return "\n".join([
            "## scale",
            "",
            f"`{self.command}`: {self.rounds} round(s) of {self.scenes} scenes per configuration (round r: "
            f"seed {self.seed} + r, the same scenes for every configuration), {self.variants} "
            f"variant(s) per scene, ray-tracer quality {self.quality:g}, {self.size} px. The "
            "configurations take turns within each round; figures are sums over rounds. Dask runs follow "
            "one untimed warm-up scene per worker; cluster start-up is apart. In-task s: wall seconds "
            "inside the scene's stages. Overhead: worker-seconds per task outside them (workers x wall "
            "- in-task s, per scene). CPU share: CPU seconds the scenes got / (workers x wall); below "
            "100 % the workers waited, for Dask or for cores that other processes held.",
            "",
            markdown_table(["configuration", "scenes/min", "wall s", "in-task s per scene",
                            "overhead s per task", "overhead %", "CPU s per scene", "CPU share %",
                            "start-up s"], [measured.row() for measured in self.measured]),
            "",
            f"- Speed-up, 2 Dask workers over 1: **{self.speedup:.2f}x** (goal >= {GOAL_SPEEDUP}x: "
            f"{'met' if self.speedup >= GOAL_SPEEDUP else 'missed'}); local pool / 2 Dask workers: "
            f"{pool.scenes_per_minute / two.scenes_per_minute:.2f}.",
            f"- Dask overhead with 1 worker: **{one.overhead_percent:.1f} %** of scene time (goal < "
            f"{GOAL_OVERHEAD_PERCENT} %: {'met' if one.overhead_percent < GOAL_OVERHEAD_PERCENT else 'missed'}).",
            f"- Load average (1 min) before / after: {self.load_before:.1f} / {self.load_after:.1f} on "
            f"{os.cpu_count()} cores. A load above the core count means other processes shared the "
            "cores: the speed-up is then understated and the overhead noisy; on a quiet machine rerun "
            f"`{self.command}`.",
        ])


def measure(args, progress=lambda line: None) -> ScaleResult:
    import contextlib
    import os
    import tempfile
    import time
    from pathlib import Path

    from datagen.pipeline.distributed import build_distributed, connect
    from datagen.pipeline.local import build_local
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import BuildJob

    if args.scenes < 2 or args.rounds < 1:
        raise UserError(f"--scenes {args.scenes} --rounds {args.rounds}: use at least 2 scenes and "
                        "1 round")
    recipe = load_recipe(args.recipe, args.overrides, size=args.size)
    load_before = os.getloadavg()
    one = Measured("Dask LocalCluster, 1 worker", 1)
    two = Measured("Dask LocalCluster, 2 workers", 2)
    pool = Measured("local process pool, 2 workers", 2)
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp, contextlib.ExitStack() as stack:
        def job(name, seed):
            return BuildJob(out=str(Path(tmp) / name), recipe=recipe, seed=seed)

        clients = {}
        for measured in (one, two):
            start = time.perf_counter()
            clients[measured.name] = client = stack.enter_context(connect("local", measured.workers))
            client.wait_for_workers(measured.workers)
            measured.startup = time.perf_counter() - start
            # Untimed: one scene per worker (a seed no round uses) loads numba's cache in each.
            build_distributed(job(f"warmup-{measured.workers}", args.seed + args.rounds),
                              measured.workers, client, progress=False)
        # Rounds take turns so that a change in the machine's load hits every configuration alike.
        for round_index in range(args.rounds):
            seed = args.seed + round_index
            for measured in (one, two):
                out = job(f"{measured.workers}-workers-{round_index}", seed)
                measured.add(build_distributed(out, args.scenes, clients[measured.name]), out.out)
            out = job(f"pool-{round_index}", seed)
            pool.add(build_local(out, args.scenes, workers=2), out.out)
            progress(f"round {round_index + 1} of {args.rounds} done")
    load_after = os.getloadavg()

    command = (f"datagen bench scale --scenes {args.scenes} --rounds {args.rounds} --size {args.size} "
               f"--recipe {args.recipe}" + "".join(f" --set {o}" for o in args.overrides))
    return ScaleResult(command, args.rounds, args.scenes, args.seed, args.size, recipe.variants,
                       recipe.render.quality, (one, two, pool), load_before[0], load_after[0])


def _cpu_seconds(out: str, scenes: int) -> float:
    """CPU seconds of the scenes' stages, from their timings.json (``cpu_stages``)."""
    import json
    from pathlib import Path

    from datagen.dataset.layout import TIMINGS_NAME, scene_dir

    return sum(sum(json.loads((Path(out) / scene_dir(index) / TIMINGS_NAME).read_text())
                   ["cpu_stages"].values()) for index in range(scenes))
