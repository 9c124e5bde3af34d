"""Build a dataset: N scenes, each with its variants, as EXR stacks with JSON sidecars.

Resumable: rerunning the same command skips finished scenes (a scene is
finished once its sidecar scene.json is in) and completes the rest. The same
--seed and recipe give byte-identical data files whatever --workers is.
A folder that holds another seed or recipe is refused.

Examples:
  datagen build --scenes 1000 --out data/train
  datagen build --scenes 8 --size 256 --out out/demo --recipe paper-fig3
  datagen build --scenes 100 --out data/k40 --set lens.K.high=40 --set lens.K_max=40
"""
from __future__ import annotations

import os

from datagen.errors import UserError

HELP = "build a dataset of scenes and variants (resumable, deterministic)"


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, required=True, help="number of scenes (indices 0..N-1)")
    parser.add_argument("--out", required=True, help="output folder (created; or resumed)")
    parser.add_argument("--recipe", default="default",
                        help="preset name (default, paper-fig3, blb-like) or a .toml path")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="worker processes (default: min(2, cores))")
    parser.add_argument("--size", type=int, help="scene width = height in pixels (recipe scene.size)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a recipe field, dotted key and TOML value (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    if args.scenes < 1:
        raise UserError(f"--scenes {args.scenes}: build at least one scene (--scenes 1 or more)")
    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: use at least one worker")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: seeds are non-negative integers")
    from datagen.build.local import build_local
    from datagen.build.recipe import load_recipe
    from datagen.build.scene_job import BuildJob

    recipe = load_recipe(args.recipe, args.overrides, size=args.size)
    job = BuildJob(out=os.path.abspath(args.out), recipe=recipe, seed=args.seed)
    summary = build_local(job, args.scenes, workers=args.workers, progress=not args.no_progress)
    print(summary.format())
    return 1 if summary.failures else 0
