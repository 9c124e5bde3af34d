"""Check a built dataset: its index, identity, every file's size and sha256, every file opens.

Streams the index one shard file at a time (memory: one shard). Reports
each missing, truncated or corrupt file with its scene, index shards that
do not match the root, and scene ranges the index does not cover.
--shard K checks index shard K only (scenes K*S to (K+1)*S-1); --sample N
checks N scenes drawn at random (--seed picks them); --index-only checks
the index files but opens no data file. Exit status 0 when everything
checks, 1 when any problem was found, 2 when DATASET has no readable index.
"""
from __future__ import annotations

HELP = "check a dataset's index, checksums and files (exit 1 on any problem)"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", help="dataset folder (holds index.json, or manifest.json of version 1)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--shard", type=int, metavar="K", help="check index shard K only")
    which.add_argument("--sample", type=int, metavar="N", help="check N scenes drawn at random")
    parser.add_argument("--seed", type=int, default=0, help="seed of --sample's draw (default 0)")
    parser.add_argument("--index-only", action="store_true",
                        help="check the index files only, not the data files they list")
    parser.add_argument("--quiet", action="store_true", help="print only problems and the verdict")


def run(args) -> int:
    from datagen.dataset.integrity import verify_dataset

    report = verify_dataset(args.dataset, shard=args.shard, sample=args.sample, seed=args.seed,
                            files=not args.index_only)
    for line in report.problems:
        print(line)
    if not args.quiet or report.problems:
        print(report.verdict())
    return 0 if report.ok else 1
