"""Write one benchmark's results into its own section of a markdown report.

The file is wherever the user points ``datagen bench`` (default
``./benchmarks.md``; ``--docs docs/`` for the project's own). Each bench
owns a section between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->`` markers and rewrites only that, so benches run
independently and the file keeps every other section as it was.
"""
from __future__ import annotations

import platform
import re
import time
from pathlib import Path

import numpy as np

_HEADER = "# Benchmarks\n\nWritten by `datagen bench ...`; every figure comes from the run that wrote it.\n"


def machine_line() -> str:
    import os
    return (f"{platform.node() or 'host'}: {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"numpy {np.__version__}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")


def write_section(name: str, markdown: str, path: Path) -> Path:
    """Replace (or append) the section ``name`` of ``path`` with ``markdown``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = path.read_text() if path.exists() else _HEADER
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    block = f"{start}\n{markdown.strip()}\n\n_{machine_line()}_\n{end}"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.DOTALL)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)
    return path


def markdown_table(header: list[str], rows: list[list]) -> str:
    def cell(value):
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
