"""Bias test of the ray tracer against Mitsuba 3 (see datagen.verify.mitsuba).

Renders --scenes random scenes of the Sec. 3 sampler (and any scene files
given) with Mitsuba twice (independent seeds, m1 and m2) and with our tracer
(g). Passes when MSE(g, m1) / (MSE(m1, m2) / 2) <= 1.15 on every scene; the
exit status is 1 otherwise. Prints a table (ratio, PSNR, where the largest
differences are, each renderer's seconds, the Mitsuba variant) and writes a
difference PNG per scene: ours | Mitsuba | |ours - m1| | |m1 - m2| / sqrt 2.

--teeth also renders our tracer with K off by 5 % and with its film shifted
by half a pixel; those must fail the check (they are reported, not counted).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "bias test: our ray tracer against Mitsuba 3 (ratio of MSEs, exit 1 on failure)"
DOCS_SECTION = "mitsuba-bias"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from datagen.verify.mitsuba_runtime import VARIANTS  # light: mitsuba itself is imported on use
    parser.add_argument("scene_files", nargs="*", metavar="SCENE.json",
                        help="scene files to check as well (their lens, or the next lens family)")
    parser.add_argument("--scenes", type=int, default=8, help="random sampler scenes (default 8)")
    parser.add_argument("--size", type=int, default=128, help="frame width = height of those, px (default 128)")
    parser.add_argument("--seed", type=int, default=0, help="sampler master seed (default 0)")
    parser.add_argument("--spp", type=int, default=1024, help="Mitsuba samples per pixel per render (default 1024)")
    parser.add_argument("--tracer-samples", type=float, default=None,
                        help="our tracer's rays at the most blurred pixels "
                             "(default TRACER_SAMPLES_PER_SPP = 4 x spp, datagen.verify.mitsuba)")
    parser.add_argument("--variant", choices=VARIANTS, default=None,
                        help="Mitsuba variant (default: llvm_ad_rgb if libLLVM >= 19 is found, else scalar_rgb)")
    parser.add_argument("--teeth", action="store_true",
                        help="also run the deliberately broken tracer inputs (K x 1.05, half-pixel film shift)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for the difference PNGs (default: a new temporary folder)")
    parser.add_argument("--docs", type=Path, metavar="DIR",
                        help=f"write the tables into the '{DOCS_SECTION}' section of DIR/verification.md")


def run(args: argparse.Namespace) -> int:
    import tempfile
    import time

    from datagen.bench.report import markdown_table, write_section
    from datagen.errors import UserError
    from datagen.io.png import write_png_atomic
    from datagen.io.scene_file import load_scene
    from datagen.verify import mitsuba as experiment
    from renderers.mitsuba_ref import check_exportable

    if args.scenes < 0:
        raise UserError(f"--scenes {args.scenes}: use a count >= 0")
    if args.size < 8:
        raise UserError(f"--size {args.size}: use at least 8 px")
    if args.spp < 1:
        raise UserError(f"--spp {args.spp}: use at least 1 sample per pixel")
    if args.tracer_samples is not None and args.tracer_samples <= 0:
        raise UserError(f"--tracer-samples {args.tracer_samples}: use a ray count > 0")
    if args.scenes == 0 and not args.scene_files:
        raise UserError("nothing to check: give --scenes N > 0 or scene files")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise UserError(f"--out {args.out} is a file; give a folder")

    cases = []
    for position, path in enumerate(args.scene_files):
        scene, lens = load_scene(path)
        family = experiment.LENS_FAMILIES[position % len(experiment.LENS_FAMILIES)]
        label = "from file" if lens is not None else family
        cases.append(experiment.BiasCase(Path(path).stem, scene,
                                         lens if lens is not None else experiment.lens_for(scene, family), label))
    for case in cases:  # refuse bad files before any rendering
        check_exportable(case.scene, case.lens)
    cases += experiment.sampled_cases(args.scenes, args.size, master_seed=args.seed)
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="datagen-verify-mitsuba-"))

    started = time.perf_counter()
    results = []
    for number, case in enumerate(cases):
        result = experiment.run_case(case, spp=args.spp, tracer_samples=args.tracer_samples,
                                     seed=number, teeth=args.teeth, variant=args.variant)
        results.append(result)
        write_png_atomic(out / f"{case.name}-difference.png", experiment.difference_panel(result))
        comparison = result.comparison
        print(f"{case.name}: ratio {comparison.ratio:.3f} ({'pass' if comparison.passed else 'FAIL'}), "
              f"ours {result.tracer.seconds:.1f} s, Mitsuba {sum(result.mitsuba_seconds):.1f} s",
              file=sys.stderr, flush=True)

    header, rows = experiment.results_table(results)
    table = markdown_table(header, rows)
    print(table)
    sections = [table]
    if args.teeth:
        teeth_header, teeth_rows = experiment.teeth_table(results)
        caught = sum(not comparison.passed for result in results for comparison in result.perturbed.values())
        tried = sum(len(result.perturbed) for result in results)
        teeth = (f"Deliberately broken tracer inputs (must fail, ratio > {experiment.RATIO_LIMIT}): "
                 f"caught {caught} of {tried}.\n\n" + markdown_table(teeth_header, teeth_rows))
        print("\n" + teeth)
        sections.append(teeth)
    failed = [result.case.name for result in results if not result.comparison.passed]
    print(f"\ndifference PNGs: {out}")
    command = (f"datagen verify mitsuba --scenes {args.scenes} --size {args.size} --spp {args.spp}"
               + (" --teeth" if args.teeth else "") + "".join(f" {path}" for path in args.scene_files))
    if args.docs is not None:
        summary = (f"`{command}`: {len(results) - len(failed)} of {len(results)} scenes pass "
                   f"(ratio <= {experiment.RATIO_LIMIT}); the run took "
                   f"{(time.perf_counter() - started) / 60:.1f} min.")
        write_section(DOCS_SECTION, "\n\n".join([summary, *sections]), args.docs / "verification.md")
    if failed:
        print(f"FAILED: ratio > {experiment.RATIO_LIMIT} on {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"passed: ratio <= {experiment.RATIO_LIMIT} on all {len(results)} scenes")
    return 0
