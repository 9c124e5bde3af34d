"""Build a dataset: N scenes, each with its variants, as EXR stacks with JSON sidecars.

Resumable: rerunning the same command skips finished scenes and completes
the rest. The index shards that index.json (or the --shard job's record)
lists as complete, and that match their recorded sha256, are kept without
reading their scenes; in the other ranges a scene is finished when its
files match its sidecar scene.json (each file's size, and its sha256
unless --skip-checksums), and a truncated, corrupted or deleted file makes
the rerun rebuild its scene. A data file damaged after its index shard
completed is found by datagen verify, and rebuilt by a rerun with
--rescan (which checks every scene against its sidecar). The same
--seed and recipe give byte-identical data files whatever --workers is.
A folder that holds another seed or recipe is refused; one whose
dataset.json was lost is resumed with --adopt. One build writes into a
folder at a time (a lock file; a second build is refused, naming the first).

Real assets (the paper's setting): --backgrounds DIR (RGB photographs) and
--foregrounds DIR (RGBA matted objects: PNG, TIFF or EXR, straight or
premultiplied alpha, see assets_spec/README.md) replace the procedural
families, or mix with them (recipe assets.background_share and
assets.foreground_share). Every file is checked before any scene is built;
dataset.json records each file's sha256 and every layer in a sidecar names
its source file.

Scale out (docs/scale-out.md): --scheduler tcp://HOST:PORT runs the scenes
on an existing Dask cluster, --scheduler local on a LocalCluster of
--workers processes. The index is written in shards of fixed scene ranges
(--index-shard-size, default 10000 scenes), each as soon as its range is
complete, and a small root index.json. --shard i/n (one job of a SLURM
array, say) builds only the index shards i, i+n, i+2n, ... and writes
index/job-i-of-n.json; datagen merge then writes the root. Scenes that
fail are retried (on Dask), then listed with their tracebacks in the root
(or job record), and the exit status is 1.

Examples:
  datagen build --scenes 1000 --out data/train
  datagen build --scenes 8 --size 256 --out out/demo --recipe paper-fig3
  datagen build --scenes 1000 --out data/arnet --recipe arnet-1024
  datagen build --scenes 100 --out data/blur20 --set lens.K.high=20
  datagen build --scenes 1000 --out data/real --backgrounds photos/ --foregrounds mattes/
  datagen build --scenes 100000 --out /shared/train --scheduler tcp://head:8786
  datagen build --scenes 100000 --out /shared/train --scheduler tls://head:8786
  datagen build --scenes 100000 --out /shared/train --shard 3/16
"""
from __future__ import annotations

import os

from datagen.errors import UserError

HELP = "build a dataset of scenes and variants (resumable, deterministic)"


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, required=True, help="number of scenes (indices 0..N-1)")
    parser.add_argument("--out", required=True, help="output folder (created; or resumed)")
    parser.add_argument("--recipe", default="default",
                        help="preset name (default, polygon, arnet-1024, paper-fig3, blb-like) "
                             "or a .toml path")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="worker processes (default: min(2, cores))")
    parser.add_argument("--size", type=int, help="scene width = height in pixels (recipe scene.size)")
    parser.add_argument("--backgrounds", metavar="DIR",
                        help="folder of RGB photographs to use as backgrounds (recipe assets.backgrounds)")
    parser.add_argument("--foregrounds", metavar="DIR",
                        help="folder of RGBA matted objects (PNG, TIFF, EXR) to use as foregrounds "
                             "(recipe assets.foregrounds)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a recipe field, dotted key and TOML value (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT|tls://HOST:PORT|local",
                        help="run on a Dask cluster: an existing scheduler (tls:// uses Dask's TLS "
                             "settings; connecting runs the scheduler's pickled code: see "
                             "docs/scale-out.md), or 'local' for a LocalCluster of --workers processes "
                             "(default: a local process pool)")
    parser.add_argument("--shard", metavar="I/N",
                        help="build only index shards I, I+N, I+2N, ...; then datagen merge OUT")
    parser.add_argument("--index-shard-size", type=int, metavar="SCENES", dest="scenes_per_shard",
                        help="scenes per index shard, fixed when the dataset is started (default 10000)")
    parser.add_argument("--skip-checksums", action="store_true",
                        help="on resume, trust a finished scene whose files have their recorded sizes "
                             "without reading them (default: also compare each file's sha256)")
    parser.add_argument("--rescan", action="store_true",
                        help="on resume, check every scene against its sidecar, also those of index shards "
                             "recorded complete (reads every sidecar: what rebuilds the data files datagen "
                             "verify reports damaged; default: keep recorded complete shards unread)")
    parser.add_argument("--adopt", action="store_true",
                        help="resume a folder whose dataset.json is missing or damaged: rewrite it "
                             "for this command once the scenes' sidecars and index agree with it")


def run(args) -> int:
    from datagen import limits

    if args.scenes < 1:
        raise UserError(f"--scenes {args.scenes}: build at least one scene (--scenes 1 or more)")
    limits.SCENES.check("--scenes", args.scenes)
    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: use at least one worker")
    if args.scenes_per_shard is not None and args.scenes_per_shard < 1:
        raise UserError(f"--index-shard-size {args.scenes_per_shard}: use at least 1 scene per shard")
    limits.WORKERS.check("--workers", args.workers)
    if not 0 <= args.seed < 2 ** 63:
        raise UserError(f"--seed {args.seed}: seeds are non-negative integers below 2^63")
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import BuildJob
    from datagen.pipeline.shard import Shard

    shard = Shard.parse(args.shard) if args.shard is not None else None
    folders = {role: os.path.abspath(folder) for role in ("backgrounds", "foregrounds")
               if (folder := getattr(args, role)) is not None}
    recipe = load_recipe(args.recipe, args.overrides, size=args.size, **folders)
    from datagen.pipeline.scene_job import recipe_library
    recipe_library(recipe)  # every asset file checked before any scene is built (UserError)
    job = BuildJob(out=os.path.abspath(args.out), recipe=recipe, seed=args.seed,
                   scenes_per_shard=args.scenes_per_shard)
    progress = not args.no_progress
    if args.scheduler is None:
        from datagen.pipeline.local import build_local
        summary = build_local(job, args.scenes, workers=args.workers, progress=progress, shard=shard,
                              checksums=not args.skip_checksums, adopt=args.adopt,
                              rescan=args.rescan)
    else:
        from datagen.pipeline.distributed import build_distributed, connect
        with connect(args.scheduler, args.workers) as client:
            summary = build_distributed(job, args.scenes, client, shard=shard, progress=progress,
                                        checksums=not args.skip_checksums, adopt=args.adopt,
                                        rescan=args.rescan)
    print(summary.format())
    return 1 if summary.failures else 0
