"""Convert an older dataset's index to this version's (index version 2: binary shard files).

Two older layouts are converted:
- index version 1 (DATASET/index.json with JSON Lines shard files
  index/scenes-*.json): each shard file is checked against the size and
  sha256 the root records, rewritten as index/scenes-*.shard, then the
  root is replaced and the .json shard files removed;
- dataset format version 1 (one DATASET/manifest.json): shard files of
  the dataset's index shard size (10000 scenes unless dataset.json says
  otherwise) and the root are written from the manifest, then
  manifest.json is removed.
Data files are not read; check them afterwards with datagen verify DATASET.
Older datasets also load and verify without migrating; migrating makes
merging, verifying and resuming them cost what a current dataset does.

Example:
  datagen migrate-index data/train && datagen verify data/train
"""
from __future__ import annotations

HELP = "convert a dataset's older index (manifest.json, or JSON Lines shards) into the current one"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET",
                        help="a dataset folder holding manifest.json or an index.json of version 1")


def run(args) -> int:
    from datagen.pipeline.output import migrate_index

    path, scenes = migrate_index(args.dataset)
    print(f"migrated {scenes} scenes into {path}")
    return 0
