"""The ``datagen`` command line.

Each sub-command is a module in ``datagen.commands`` with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Command modules import
their heavy dependencies inside ``run`` so that ``--help`` stays fast.
Grouped commands (``verify``, ``bench``) list their members in ``GROUPS``.

Bad input raises ``UserError`` or ``InvalidInput``; it is printed as one line,
``datagen: error: ...``, with exit status 2. So is a write that finds the disk
full (every writer writes atomically, so nothing partial is left behind).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from datagen.errors import USER_ERRORS, disk_full_message, is_disk_full

COMMANDS = {
    "scene": "datagen.commands.scene",
    "render": "datagen.commands.render",
    "build": "datagen.commands.build",
    "merge": "datagen.commands.merge",
    "migrate-index": "datagen.commands.migrate_index",
    "inspect": "datagen.commands.inspect",
    "pack": "datagen.commands.pack",
}
GROUPS = {
    "verify": {
        "dataset": "datagen.commands.verify_dataset",
        "mitsuba": "datagen.commands.verify_mitsuba",
        "error-analysis": "datagen.commands.verify_error_analysis",
    },
    "bench": {
        "raytrace": "datagen.bench.raytrace",
        "classical": "datagen.bench.classical",
        "sampler": "datagen.bench.sampler",
        "build": "datagen.bench.build",
        "scale": "datagen.bench.scale",
        "realism": "datagen.bench.realism",
        "index": "datagen.bench.index",
        "loader": "datagen.bench.loader",
        "blur": "datagen.bench.blur",
        "gap": "datagen.bench.gap",
        "accuracy": "datagen.commands.bench_accuracy",
    },
}
GROUP_HELP = {
    "verify": "check a dataset, or the renderers against references",
    "bench": "measure speed and accuracy; reports go to ./benchmarks.md or --docs DIR",
}


def _available(modules: dict[str, str]) -> dict[str, object]:
    found = {}
    for name, module_name in modules.items():
        try:
            found[name] = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
    return found


def _add_command(subparsers, name, module):
    parser = subparsers.add_parser(name, help=module.HELP, description=module.__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    module.add_arguments(parser)
    parser.set_defaults(_run=module.run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="datagen", description="Synthetic bokeh training data (BokehMe Sec. 3) on the CPU.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in _available(COMMANDS).items():
        _add_command(subparsers, name, module)
    for group, members in GROUPS.items():
        group_parser = subparsers.add_parser(group, help=GROUP_HELP[group], description=GROUP_HELP[group])
        group_sub = group_parser.add_subparsers(dest="member", required=True, metavar="WHAT")
        for name, module in _available(members).items():
            # A bench module (``measure`` + ``markdown``) goes through the one writer;
            # accuracy writes a report with plots and is a command module of its own.
            if group == "bench" and hasattr(module, "measure"):
                from datagen.commands.bench import BenchCommand
                module = BenchCommand(module)
            _add_command(group_sub, name, module)
    return parser


def _normalise(argv: list[str]) -> list[str]:
    # ``datagen verify DIR`` is short for ``datagen verify dataset DIR``.
    if len(argv) >= 2 and argv[0] == "verify" and argv[1] not in GROUPS["verify"] \
            and not argv[1].startswith("-"):
        return ["verify", "dataset", *argv[1:]]
    return argv


#: How numba's OpenMP threads wait between parallel regions: asleep, not spinning. libgomp's default
#: spins for milliseconds after each region; a render runs dozens of short ones (each round's trace
#: and estimate), and on the accuracy bench's 'easy' scene (256 px, two threads) that spinning cost
#: as much CPU as the render's own work. A value the user set wins.
THREAD_WAIT_POLICY = "PASSIVE"


def main(argv: list[str] | None = None) -> int:
    # Before any parallel call loads libgomp, which reads it once; worker processes inherit it.
    os.environ.setdefault("OMP_WAIT_POLICY", THREAD_WAIT_POLICY)
    argv = _normalise(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except USER_ERRORS as exc:
        print(f"datagen: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        print(f"datagen: error: {disk_full_message(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("datagen: interrupted; finished files are kept, rerun to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
