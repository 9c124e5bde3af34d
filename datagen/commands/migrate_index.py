"""Convert a dataset written with the single manifest.json (format version 1) to the sharded index.

Writes DATASET/index/scenes-*.json (fixed ranges of the dataset's index
shard size, 10000 scenes unless dataset.json says otherwise) and the root
DATASET/index.json from the manifest, then removes manifest.json. Data
files are not read; check them afterwards with datagen verify DATASET.
Datasets of version 1 also load and verify without migrating; migrating
makes loading, inspecting and verifying them O(shard) instead of O(dataset).

Example:
  datagen migrate-index data/train && datagen verify data/train
"""
from __future__ import annotations

HELP = "convert a dataset's single manifest.json into the sharded index"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="a dataset folder holding manifest.json")


def run(args) -> int:
    from datagen.pipeline.output import migrate_legacy_manifest

    path, scenes = migrate_legacy_manifest(args.dataset)
    print(f"migrated {scenes} scenes into {path}")
    return 0
