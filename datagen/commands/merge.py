"""Merge the shard manifests of a sharded build into the dataset's manifest.json.

After every "datagen build --shard i/n --out DATASET ..." job has finished
(all into one shared DATASET folder, or copied into one), this checks that
the shards make up exactly one dataset: same seed, recipe and software as
DATASET/dataset.json, no scene in two shards, no shard missing or with
failed scenes, every scene folder present. Then it writes
DATASET/manifest.json, byte-identical to that of an unsharded build.
Mismatched or overlapping shards are refused and nothing is written.

Example:
  datagen build --scenes 1000 --out /shared/train --shard 0/2   # job 0
  datagen build --scenes 1000 --out /shared/train --shard 1/2   # job 1
  datagen merge /shared/train
"""
from __future__ import annotations

HELP = "combine the shard manifests of a sharded build into the dataset manifest"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET",
                        help="the --out folder the shards were built into (holds shards/*.json)")


def run(args) -> int:
    from datagen.pipeline.shard import merge_shards

    path, scenes = merge_shards(args.dataset)
    print(f"merged {scenes} scenes into {path}")
    return 0
