"""Dataset-level files: the identity written first, the manifest written last.

* ``dataset.json`` (identity): format version, master seed and the fully
  resolved recipe. Written before any scene, so that a rerun with another
  recipe or seed in the same folder is refused instead of mixing datasets.
* ``manifest.json``: identity plus counts, the scene list and a sha256 and size per
  data file (every scene's EXR stacks and sidecar). It holds nothing that
  varies between runs, so it is byte-identical for the same seed and recipe.
  Per-scene ``timings.json`` files are excluded from it on purpose.

These functions are the seam for any runner (``datagen.build.local`` or a
distributed one): ``prepare_output`` once, ``build_scene`` per index,
``write_manifest`` over the returned records.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from datagen import __version__
from datagen.errors import UserError
from datagen.io.atomic import TEMP_PREFIX, make_output_folder, remove_temporaries, write_text_atomic

FORMAT = "bokeh-datagen-dataset"
VERSION = 1
IDENTITY_NAME = "dataset.json"
MANIFEST_NAME = "manifest.json"


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_entry(path: str | os.PathLike) -> dict:
    """What the manifest records per file: its sha256 and size (a short file is truncated)."""
    return {"sha256": file_sha256(path), "bytes": os.path.getsize(path)}


def dumps(document: dict) -> str:
    """Canonical JSON (sorted keys, no NaN), so equal content gives equal bytes."""
    return json.dumps(document, indent=1, sort_keys=True, allow_nan=False) + "\n"


def identity(job) -> dict:
    return {"format": FORMAT, "version": VERSION, "seed": job.seed, "recipe": job.recipe.to_dict(),
            "software": {"bokeh-datagen": __version__}}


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


def read_manifest(out: str | os.PathLike) -> dict:
    path = Path(out) / MANIFEST_NAME
    if not path.is_file():
        raise UserError(f"{path} not found: the build is unfinished or this is not a dataset; "
                        "rerun datagen build to complete it")
    document = read_json(path, "manifest")
    if document.get("format") != FORMAT or not isinstance(document.get("files"), dict):
        raise UserError(f"{path} is not a bokeh-datagen manifest")
    return document


def read_json(path: Path, what: str) -> dict:
    """A JSON object from ``path``; UserError naming ``what`` if it is unreadable or not an object."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{what} {path} cannot be read ({exc}); it is corrupt") from None
    if not isinstance(document, dict):
        raise UserError(f"{what} {path} is not a JSON object; it is corrupt")
    return document


def _differences(old, new, prefix=""):
    if isinstance(old, dict) and isinstance(new, dict):
        for key in set(old) | set(new):
            yield from _differences(old.get(key), new.get(key), f"{prefix}.{key}" if prefix else key)
    elif old != new:
        yield prefix or "the recipe"
