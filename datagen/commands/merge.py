"""Merge the job records of a sharded build into the dataset's root index.json.

After every "datagen build --shard i/n --out DATASET ..." job has finished
(all into one shared DATASET folder, or copied into one), this checks that
the jobs make up exactly one dataset: same seed, recipe, software and index
shard size as DATASET/dataset.json, one split of n >= 1 jobs, none missing
or with failed scenes, and each index shard file exactly as its job recorded
it (size, sha256) and holding every scene of its range, with scene folders
and file names inside the dataset. It reads the index files only, never a
scene folder. Then it writes DATASET/index.json, byte-identical to that of
an unsharded build. Mismatched or damaged jobs are refused (one line, exit
2) and nothing is written. Check the data files with datagen verify.

Example:
  datagen build --scenes 100000 --out /shared/train --shard 0/2   # job 0
  datagen build --scenes 100000 --out /shared/train --shard 1/2   # job 1
  datagen merge /shared/train
"""
from __future__ import annotations

HELP = "combine the job records of a sharded build into the dataset's root index"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET",
                        help="the --out folder the shards were built into (holds index/job-*.json)")


def run(args) -> int:
    from datagen.pipeline.shard import merge_shards

    path, scenes = merge_shards(args.dataset)
    print(f"merged {scenes} scenes into {path}; check the data files with datagen verify {args.dataset}")
    return 0
