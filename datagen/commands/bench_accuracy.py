"""Error against time: our ray tracer, the grid baseline, Mitsuba 3 and Alg. 2.

    datagen bench accuracy [--size 512] [--scenes 3] [--out docs/accuracy]

Renders benchmark scenes from the Sec. 3 sampler (easy to hard) with every
method at a ladder of budgets, measures PSNR, SSIM, max abs error and the
error near depth edges against a converged reference (our tracer at a very
large budget), and writes the plots into OUT and the report beside it as
OUT.md (``datagen.bench.accuracy`` measures; ``datagen.bench.accuracy_report``
writes). The defaults are the run of docs/accuracy.md (its timed renders
alone add up to about 18 minutes on the shared 2-core VM); --size 256 or
--scenes 2 for a quicker look.
"""
from __future__ import annotations

HELP = "error vs time for ours, the grid baseline, Mitsuba 3 and Alg. 2; report + plots"


def _factors(text: str) -> tuple[float, ...]:
    return tuple(float(item) for item in text.split(","))


def _integers(text: str) -> tuple[int, ...]:
    return tuple(int(item) for item in text.split(",") if item)


def add_arguments(parser):
    from pathlib import Path

    parser.add_argument("--size", type=int, default=512, help="frame width = height, px (default 512)")
    parser.add_argument("--scenes", type=int, default=3, help="how many scenes of the easy-to-hard ladder (1-3)")
    parser.add_argument("--out", type=Path, default=Path("docs/accuracy"),
                        help="folder for the plots; the report goes to OUT.md (default docs/accuracy)")
    # Defaults None: the experiment's own defaults (datagen.bench.accuracy.AccuracyConfig) apply.
    parser.add_argument("--quality-factors", type=_factors,
                        help="ray-tracer ladder, comma-separated multiples of DEFAULT_QUALITY "
                             "(default 0.125,0.25,0.5,1,2)")
    parser.add_argument("--reference-factor", type=float,
                        help="the reference's starting quality, a multiple of DEFAULT_QUALITY (default 8)")
    parser.add_argument("--reference-psnr", type=float,
                        help="double the reference's quality until its own noise estimate implies this "
                             "PSNR (default 60 dB)...")
    parser.add_argument("--reference-seconds-limit", type=float,
                        help="...or until one reference render takes this long (default 400 s)")
    parser.add_argument("--grid-sizes", type=_integers,
                        help="grid points per side, comma-separated (default 5,9,15,21,31,51,101; "
                             "51 and 101 are MPIB's)")
    parser.add_argument("--grid-seconds-limit", type=float,
                        help="a grid render predicted to take longer renders a band of rows, "
                             "its time scaled to the frame (default 40 s)")
    parser.add_argument("--mitsuba-spp", type=_integers,
                        help="Mitsuba samples per pixel, comma-separated (default 16,64,256,1024)")
    parser.add_argument("--no-mitsuba", action="store_true", help="skip Mitsuba 3")


def run(args) -> int:
    import os
    from dataclasses import replace

    from datagen.bench.accuracy import SCENE_LADDER, AccuracyConfig, run_accuracy
    from datagen.bench.accuracy_report import write_report
    from datagen.bench.report import machine_line
    from datagen.errors import UserError

    if not 1 <= args.scenes <= len(SCENE_LADDER):
        raise UserError(f"--scenes {args.scenes}: choose 1 to {len(SCENE_LADDER)} scenes of the ladder")
    if args.size < 16:
        raise UserError(f"--size {args.size}: use at least 16 px (SSIM needs a 7x7 window and grid bands 16 rows)")
    chosen = {name: getattr(args, name) for name in
              ("quality_factors", "reference_factor", "reference_psnr", "reference_seconds_limit",
               "grid_sizes", "grid_seconds_limit", "mitsuba_spp")
              if getattr(args, name) is not None}
    config = replace(AccuracyConfig(size=args.size, scenes=args.scenes), **chosen)
    if args.no_mitsuba:
        config = replace(config, mitsuba_spp=())
    if not config.quality_factors or min(config.quality_factors) <= 0 \
            or max(config.quality_factors) >= config.reference_factor:
        raise UserError("--quality-factors must be > 0 and below --reference-factor "
                        f"({config.reference_factor:g}), or the reference is no reference")
    if config.mitsuba_spp:
        try:
            from datagen.verify.mitsuba_runtime import load_mitsuba
            load_mitsuba(None)
        except ImportError as exc:
            raise UserError(f"Mitsuba 3 is not usable ({exc}); install the mitsuba extra or pass --no-mitsuba")
    machine, load_at_start = machine_line(), os.getloadavg()[0]
    results = run_accuracy(config, progress=lambda line: print(line, flush=True))
    report = write_report(results, args.out, _command_line(args, config), machine,
                          (load_at_start, os.getloadavg()[0]))
    print(f"wrote {report} and plots in {args.out}")
    return 0


def _command_line(args, config) -> str:
    """The command with every setting spelt out, for the report's first line."""
    def joined(values):
        return ",".join(f"{value:g}" for value in values)
    return (f"datagen bench accuracy --size {config.size} --scenes {config.scenes} --out {args.out} "
            f"--quality-factors {joined(config.quality_factors)} --reference-factor {config.reference_factor:g} "
            f"--reference-psnr {config.reference_psnr:g} --reference-seconds-limit {config.reference_seconds_limit:g} "
            f"--grid-sizes {joined(config.grid_sizes)} --grid-seconds-limit {config.grid_seconds_limit:g} "
            + (f"--mitsuba-spp {joined(config.mitsuba_spp)}" if config.mitsuba_spp else "--no-mitsuba"))
