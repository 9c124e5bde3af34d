"""``datagen bench NAME``: run one experiment of ``datagen.bench`` and write its report.

A bench module declares ``HELP``, ``SECTION``, ``add_arguments(parser)`` and
``measure(args, progress) -> result``, where ``result.markdown()`` renders
the report (a result with a ``section`` attribute names its own section, e.g. one
per recipe). This command only parses, prints and writes: by default the
section goes into ``./benchmarks.md`` (the current directory); ``--docs
docs/`` regenerates the project's ``docs/benchmarks.md``; ``--no-write``
prints only. Nothing is ever written next to the installed package.
"""
from __future__ import annotations

from pathlib import Path

BENCHMARKS_FILE = "benchmarks.md"


def add_output_arguments(parser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--docs", type=Path, metavar="DIR",
                       help=f"write the report into DIR/{BENCHMARKS_FILE} (default: ./{BENCHMARKS_FILE})")
    where.add_argument("--no-write", action="store_true", help="print the report only")


def report_path(args, module=None) -> Path:
    """Where the report goes: the bench's ``REPORT_FILE`` (default benchmarks.md) in --docs DIR or here."""
    name = getattr(module, "REPORT_FILE", BENCHMARKS_FILE)
    return (args.docs if args.docs is not None else Path.cwd()) / name


class BenchCommand:
    """Adapts a ``datagen.bench`` module to the CLI's command protocol."""

    def __init__(self, module):
        self.module = module
        self.HELP = module.HELP
        self.__doc__ = module.__doc__

    def add_arguments(self, parser) -> None:
        self.module.add_arguments(parser)
        add_output_arguments(parser)

    def run(self, args) -> int:
        from datagen.bench.report import write_section
        from datagen.io.atomic import write_bytes_atomic

        result = self.module.measure(args, progress=lambda line: print(line, flush=True))
        text = result.markdown()
        print(text)
        if not args.no_write:
            section = getattr(result, "section", self.module.SECTION)
            path = write_section(section, text, report_path(args, self.module))
            print(f"wrote section '{section}' of {path}")
            # A bench may also return figures to write beside its report (``result.files()``).
            for name, data in (result.files() if hasattr(result, "files") else {}).items():
                write_bytes_atomic(path.parent / name, data)
                print(f"wrote {path.parent / name}")
        return 0
