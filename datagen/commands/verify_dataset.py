"""Check a built dataset: manifest, identity, every file's size and sha256, every file opens.

Reports each missing, truncated or corrupt file with its scene, and scenes
whose sidecar is missing or unreadable. Exit status 0 when everything checks,
1 when any problem was found, 2 when DATASET has no readable manifest.
"""
from __future__ import annotations

HELP = "check a dataset's manifest, checksums and files (exit 1 on any problem)"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", help="dataset folder (holds manifest.json)")
    parser.add_argument("--quiet", action="store_true", help="print only problems and the verdict")


def run(args) -> int:
    from datagen.dataset.integrity import verify_dataset

    report = verify_dataset(args.dataset)
    for line in report.problems:
        print(line)
    if not args.quiet or report.problems:
        print(report.verdict())
    return 0 if report.ok else 1
