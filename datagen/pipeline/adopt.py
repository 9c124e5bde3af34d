"""Recovering a dataset folder whose ``dataset.json`` was deleted or damaged (``datagen build --adopt``).

``dataset.json`` is what makes a rerun refuse another seed or recipe, so a
build never guesses it: without ``--adopt``, a folder that holds scene
folders but no readable ``dataset.json`` is refused with one line that says
to pass ``--adopt``. With it, the identity of the job being run is written
once every piece of evidence in the folder agrees with that job:

* every scene sidecar (``scene_*/scene.json``) that parses records this
  job's seed and the recipe's name, render and error-map settings;
* the root ``index.json`` and every job record ``index/job-*.json``, when
  present and readable, record this job's seed and full recipe in their
  ``identity``; the root's identity, index layout included, is then what is
  written back.

Scenes whose files do not match their sidecars are then rebuilt by the
resume as usual. Anything that disagrees is refused, naming the file.
"""
from __future__ import annotations

import json
from pathlib import Path

from datagen.dataset.index import IDENTITY_NAME, INDEX_FOLDER, ROOT_NAME, dumps
from datagen.dataset.layout import read_sidecar
from datagen.errors import UserError
from datagen.io.atomic import write_text_atomic
from datagen.pipeline.output import identity, with_index_layout

_SCENE_GLOB = "scene_[0-9]*"


def refuse_orphaned_scenes(job) -> None:
    """UserError if ``job.out`` holds scene folders but no readable ``dataset.json``."""
    out = Path(job.out)
    if _identity_readable(out) or not any(out.glob(_SCENE_GLOB)):
        return
    raise UserError(f"{out} holds scene folders but its {IDENTITY_NAME} is missing or unreadable; "
                    "rerun the same command with --adopt to rewrite it from the scenes' sidecars, "
                    "or choose another --out")


def adopt_identity(job) -> None:
    """Write ``job``'s ``dataset.json`` into ``job.out`` if the folder's sidecars and index agree."""
    out = Path(job.out)
    wanted = identity(job)
    current = _load(out / IDENTITY_NAME)
    if current is not None and {key: value for key, value in current.items() if key != "index"} == wanted:
        return
    recipe = wanted["recipe"]
    expected = {"seed": job.seed, "recipe": {"name": recipe["name"], "render": recipe["render"],
                                             "error_map": recipe["error_map"]}}
    evidence, size = 0, None
    for folder in sorted(out.glob(_SCENE_GLOB)):
        sidecar = read_sidecar(folder)
        if sidecar is None:
            continue  # unfinished or damaged: the resume rebuilds it
        found = {"seed": sidecar.get("seed"), "recipe": sidecar.get("recipe")}
        if found != expected:
            raise UserError(f"--adopt: {folder / 'scene.json'} was built with another seed or recipe "
                            f"than this command's; rerun with that dataset's --seed and --recipe")
        evidence += 1
    for path in [out / ROOT_NAME, *sorted((out / INDEX_FOLDER).glob("job-*.json"))]:
        document = _load(path)
        if document is None or not isinstance(document.get("identity"), dict):
            continue
        stored = document["identity"]
        if stored.get("seed") != job.seed or stored.get("recipe") != recipe:
            raise UserError(f"--adopt: {path} records another seed or recipe than this command's; "
                            "rerun with that dataset's --seed and --recipe")
        evidence += 1
        if path.name == ROOT_NAME and type(document.get("scenes_per_shard")) is int:
            size = document["scenes_per_shard"]
    if not evidence:
        raise UserError(f"--adopt: {out} holds no readable scene sidecar or index to check this "
                        "command against; build into an empty folder instead")
    if size is None:  # no readable root: the job's layout (--index-shard-size, or the default)
        (out / IDENTITY_NAME).unlink(missing_ok=True)  # a damaged file must not decide it
        size = with_index_layout(job).scenes_per_shard
    write_text_atomic(out / IDENTITY_NAME, dumps({**wanted, "index": {"scenes_per_shard": size}}))


def _identity_readable(out: Path) -> bool:
    return _load(out / IDENTITY_NAME) is not None


def _load(path: Path) -> dict | None:
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return document if isinstance(document, dict) else None
