"""Time the Sec. 3 sampler: sample + composite one scene (36 objects by default), median of several.

Each repetition samples a different scene index (the cost depends on the
families drawn), so the median is over scenes, not over one cached scene.
The all-in-focus composite is also timed alone on the same scenes. Results go
to the ``sampler`` section of docs/benchmarks.md.
"""
from __future__ import annotations

HELP = "time sampling + compositing a scene; writes docs/benchmarks.md (sampler)"


def add_arguments(parser):
    parser.add_argument("--size", type=int, default=512, help="frame width = height in px (default 512)")
    parser.add_argument("--K-max", type=float, default=60.0, dest="K_max",
                        help="sets the margin, ceil(K_max) px (default 60)")
    parser.add_argument("--foregrounds-count", type=int, default=36, dest="n_foregrounds")
    parser.add_argument("--repeats", type=int, default=9, help="scenes timed (default 9)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")


def run(args) -> int:
    import statistics
    import time

    from datagen.assets import load_library
    from datagen.bench.report import markdown_table, write_section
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
    rows = [["sample + composite (whole scene)", 1e3 * statistics.median(totals), 1e3 * min(totals),
             1e3 * max(totals)],
            ["of which: all-in-focus composite", 1e3 * statistics.median(composites), 1e3 * min(composites),
             1e3 * max(composites)]]
    table = markdown_table(["step", "median ms", "min ms", "max ms"], rows)
    padded = args.size + 2 * config.padding
    text = (f"## Scene sampler (Sec. 3)\n\n`datagen bench sampler`: {args.size}x{args.size} frame, "
            f"{args.n_foregrounds} foregrounds, margin {config.padding} px (background "
            f"{padded}x{padded}), bundled procedural families, {args.repeats} scenes (seed 0, "
            f"indices 1-{args.repeats}), one process, wall-clock time.\n\n{table}\n")
    print(text)
    if not args.no_write:
        print(f"wrote {write_section('sampler', text)}")
    return 0
