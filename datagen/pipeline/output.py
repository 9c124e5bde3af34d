"""The dataset folder from the writer's side: identity first, manifest last.

``prepare_output`` once per build (creates the folder or checks it holds the
same dataset), ``build_scene`` per index, ``write_manifest`` over the
returned records. The formats are in ``datagen.dataset.manifest``.
"""
from __future__ import annotations

import os
from pathlib import Path

from datagen import __version__
from datagen.dataset.manifest import FORMAT, IDENTITY_NAME, MANIFEST_NAME, VERSION, dumps, read_json
from datagen.errors import UserError
from datagen.pipeline.scene_job import asset_files
from datagen.io.atomic import TEMP_PREFIX, make_output_folder, remove_temporaries, write_text_atomic


def identity(job) -> dict:
    document = {"format": FORMAT, "version": VERSION, "seed": job.seed, "recipe": job.recipe.to_dict(),
                "software": {"bokeh-datagen": __version__}}
    # What the dataset is made from: the sha256 of every user asset file (only when there are any).
    files = asset_files(job.recipe)
    if any(files.values()):
        document["assets"] = files
    return document

def prepare_output(out: str | os.PathLike, job, remove_leftovers: bool = True) -> int:
    """Create ``out`` or check it holds this job's dataset; clear leftover temporaries.

    Returns how many ``.tmp-*`` files a killed writer had left (0 with
    ``remove_leftovers=False``: shards sharing ``out`` clear only their own
    scene folders). Raises UserError if ``out`` holds another seed or recipe.
    """
    out = make_output_folder(out)
    path = out / IDENTITY_NAME
    wanted = identity(job)
    if path.exists():
        existing = read_json(path, "dataset identity")
        if existing.get("seed") != wanted["seed"]:
            raise UserError(f"{out} holds a dataset built with seed {existing.get('seed')}, not "
                            f"{job.seed}; rerun with --seed {existing.get('seed')} to resume it, "
                            "or choose another --out")
        if existing.get("assets") != wanted.get("assets"):
            raise UserError(f"{out} holds a dataset built from other asset files (their checksums in "
                            f"{IDENTITY_NAME} differ); rerun with the same folders to resume it, "
                            "or choose another --out")
        if existing.get("recipe") != wanted["recipe"]:
            changed = sorted(_differences(existing.get("recipe", {}), wanted["recipe"]))
            raise UserError(f"{out} holds a dataset built with another recipe (differs in "
                            f"{', '.join(changed[:4])}); rerun with that recipe to resume it, "
                            "or choose another --out")
    elif any(not entry.name.startswith(TEMP_PREFIX) for entry in out.iterdir()):
        raise UserError(f"{out} is not empty and holds no {IDENTITY_NAME}; choose an empty or new --out")
    else:
        write_text_atomic(path, dumps(wanted))
    return remove_temporaries(out) if remove_leftovers else 0

def write_manifest(out: str | os.PathLike, job, records: list[dict], failures: list[dict] = ()) -> Path:
    """Write ``manifest.json`` over the complete scenes' records (from ``build_scene``).

    ``failures`` (``{"index", "error", "traceback"}`` per scene that could not
    be built) appear as a ``failures`` list only when there are any: a
    complete dataset's manifest has none.
    """
    records = sorted(records, key=lambda record: record["index"])
    files = {}
    for record in records:
        for name, entry in record["files"].items():
            files[f"{record['dir']}/{name}"] = entry
    document = {**identity(job),
                "counts": {"scenes": len(records), "variants_per_scene": job.recipe.variants,
                           "files": len(files)},
                "scenes": [{"index": r["index"], "dir": r["dir"]} for r in records],
                "files": files}
    if failures:
        document["failures"] = sorted(failures, key=lambda failure: failure["index"])
    path = Path(out) / MANIFEST_NAME
    write_text_atomic(path, dumps(document))
    return path

def _differences(old, new, prefix=""):
    if isinstance(old, dict) and isinstance(new, dict):
        for key in set(old) | set(new):
            yield from _differences(old.get(key), new.get(key), f"{prefix}.{key}" if prefix else key)
    elif old != new:
        yield prefix or "the recipe"
