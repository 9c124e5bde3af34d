"""Error against time: our ray tracer, grid-fair (MPIB's method, written for speed), Mitsuba 3 and Alg. 2.

    datagen bench accuracy [--size 512] [--scenes 3] [--docs DIR] [--no-write]

Renders benchmark scenes from the Sec. 3 sampler (easy to hard) with every
method at a ladder of budgets, measures PSNR, SSIM, max abs error and the
error near depth edges against a converged reference (our tracer at a very
large budget), and writes the report to ./accuracy.md with its plots in
./accuracy/, or to DIR/accuracy.md and DIR/accuracy/ (``--docs docs``
regenerates the project's docs/accuracy.md). ``datagen.bench.accuracy``
measures; ``datagen.bench.accuracy_report`` renders. The defaults are the run
of docs/accuracy.md (tens of minutes on a shared 2-core machine); --size 256
or --scenes 2 for a quicker look.
"""
from __future__ import annotations

from pathlib import Path

from datagen.bench.accuracy import HELP, REPORT

__all__ = ["HELP", "add_arguments", "run"]


def add_arguments(parser):
    from datagen.bench.accuracy import add_arguments as experiment_arguments

    experiment_arguments(parser)
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--docs", type=Path, metavar="DIR",
                       help=f"write DIR/{REPORT} and its plots in DIR/{Path(REPORT).stem}/ "
                            f"(default: the current directory)")
    where.add_argument("--no-write", action="store_true", help="print the report only")


def run(args) -> int:
    from datagen.bench.accuracy import measure

    result = measure(args, progress=lambda line: print(line, flush=True))
    if args.no_write:
        print(result.markdown())
        return 0
    report = result.write(args.docs if args.docs is not None else Path.cwd())
    print(f"wrote {report} and its plots in {report.with_suffix('')}")
    return 0
