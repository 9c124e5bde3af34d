"""Time the Sec. 3 sampler: sample + composite one scene (36 objects by default), median of several.

Each repetition samples a different scene index (the cost depends on the
families drawn), so the median is over scenes, not over one cached scene.
The all-in-focus composite is also timed alone on the same scenes. The
report is the ``sampler`` section of benchmarks.md.
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

from datagen.bench.report import markdown_table

HELP = "time sampling + compositing a scene (report section 'sampler')"
SECTION = "sampler"


def add_arguments(parser):
    parser.add_argument("--size", type=int, default=512, help="frame width = height in px (default 512)")
    parser.add_argument("--K-max", type=float, default=60.0, dest="K_max",
                        help="sets the margin, ceil(K_max) px (default 60)")
    parser.add_argument("--foregrounds-count", type=int, default=36, dest="n_foregrounds")
    parser.add_argument("--repeats", type=int, default=9, help="scenes timed (default 9)")


@dataclass(frozen=True)
class SamplerResult:
    size: int
    n_foregrounds: int
    padding: int
    repeats: int
    totals_s: tuple[float, ...]       # sample + composite, per scene
    composites_s: tuple[float, ...]   # of which the composite alone

    def markdown(self) -> str:
        def row(label, values):
            return [label, 1e3 * statistics.median(values), 1e3 * min(values), 1e3 * max(values)]
        table = markdown_table(["step", "median ms", "min ms", "max ms"],
                               [row("sample + composite (whole scene)", self.totals_s),
                                row("of which: all-in-focus composite", self.composites_s)])
        padded = self.size + 2 * self.padding
        return (f"## Scene sampler (Sec. 3)\n\n`datagen bench sampler`: {self.size}x{self.size} frame, "
                f"{self.n_foregrounds} foregrounds, margin {self.padding} px (background "
                f"{padded}x{padded}), bundled procedural families, {self.repeats} scenes (seed 0, "
                f"indices 1-{self.repeats}), one process, wall-clock time.\n\n{table}\n")


def measure(args, progress=lambda line: None) -> SamplerResult:
    from datagen.assets import load_library
    from datagen.errors import UserError
    from datagen.sampler import SamplerConfig, sample_scene
    from renderers.composite import composite_all_in_focus

    if args.repeats < 1:
        raise UserError("--repeats must be >= 1")
    config = SamplerConfig(width=args.size, height=args.size, K_max=args.K_max,
                           n_foregrounds=args.n_foregrounds)
    library = load_library()
    sample_scene(config, 0, 0, library)  # warm-up: imports, first-call allocations
    totals, composites = [], []
    for index in range(1, args.repeats + 1):
        started = time.perf_counter()
        sampled = sample_scene(config, 0, index, library)
        totals.append(time.perf_counter() - started)
        started = time.perf_counter()
        composite_all_in_focus(sampled.scene)
        composites.append(time.perf_counter() - started)
        progress(f"scene {index}: {1e3 * totals[-1]:.0f} ms")
    return SamplerResult(args.size, args.n_foregrounds, config.padding, args.repeats,
                         tuple(totals), tuple(composites))
