"""Sharded builds (``--shard i/n``) and ``datagen merge``: one dataset from n separate jobs.

For users whose scheduler is SLURM or a job array: job i of n runs
``datagen build --shard i/n`` and builds only the scenes with
``index % n == i``. All shards write into one shared output folder (a
shared filesystem; shards built on separate disks are copied into one
folder first: their scene folders and shard manifests never collide). Each
writes ``shards/shard-I-of-N.json`` instead of ``manifest.json``: the
dataset identity, the shard, the total scene count, its scenes' file
checksums and its failures.

``merge_shards`` checks that the shard manifests fit together (same seed,
recipe and software as the folder's ``dataset.json``; no scene in two
shards; one shard split, every shard present, none with failures; every
listed scene folder present) and writes ``manifest.json`` exactly as an
unsharded build would, byte for byte.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from datagen import __version__
from datagen.dataset.layout import scene_is_complete
from datagen.dataset.manifest import IDENTITY_NAME, dumps, read_json
from datagen.pipeline.output import identity, write_manifest
from datagen.errors import UserError
from datagen.io.atomic import write_text_atomic

SHARDS_FOLDER = "shards"
SHARD_FORMAT = "bokeh-datagen-shard"
_SHARD_SPEC = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")
_IDENTITY_KEYS = ("format", "version", "seed", "recipe", "software")


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count``: the scenes whose index is ``index`` modulo ``count``."""

    index: int
    count: int

    @classmethod
    def parse(cls, text: str) -> "Shard":
        match = _SHARD_SPEC.match(text)
        if not match or not 0 <= int(match[1]) < int(match[2]):
            raise UserError(f"--shard {text!r}: write i/n with 0 <= i < n, e.g. --shard 0/4 for the "
                            "first of 4 shards")
        return cls(int(match[1]), int(match[2]))

    def indices(self, scenes: int) -> list[int]:
        return list(range(self.index, scenes, self.count))

    @property
    def file_name(self) -> str:
        return f"shard-{self.index}-of-{self.count}.json"

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def write_shard_manifest(out, job, shard: Shard, scenes: int, records: list[dict],
                         failures: list[dict]) -> Path:
    """Write ``out/shards/shard-I-of-N.json`` over this shard's complete scenes and failures."""
    document = {**identity(job), "format": SHARD_FORMAT,
                "shard": {"index": shard.index, "count": shard.count}, "scenes_total": scenes,
                "scenes": [{"index": r["index"], "dir": r["dir"], "files": r["files"]}
                           for r in sorted(records, key=lambda record: record["index"])],
                "failures": sorted(failures, key=lambda failure: failure["index"])}
    path = Path(out) / SHARDS_FOLDER / shard.file_name
    write_text_atomic(path, dumps(document))
    return path


@dataclass(frozen=True)
class _ShardManifest:
    path: Path
    shard: Shard
    scenes_total: int
    document: dict


def merge_shards(out: str | os.PathLike) -> tuple[Path, int]:
    """Check the shard manifests in ``out/shards`` and write ``out/manifest.json``.

    Returns (manifest path, scene count). Raises UserError, writing nothing,
    when the shards do not make up exactly one complete dataset.
    """
    from datagen.pipeline.recipe import recipe_from_dict
    from datagen.pipeline.scene_job import BuildJob

    out = Path(out)
    dataset_identity = _dataset_identity(out)
    shards = [_read_shard(path) for path in sorted((out / SHARDS_FOLDER).glob("shard-*.json"))]
    if not shards:
        raise UserError(f"{out / SHARDS_FOLDER} holds no shard manifests; build the shards first "
                        f"(datagen build --shard i/n --out {out} ...)")
    for shard in shards:
        _check_identity(shard, dataset_identity, out)
    owner = {}
    for shard in shards:
        for scene in shard.document["scenes"]:
            if scene["index"] in owner:
                raise UserError(f"scene {scene['index']} is in shard {owner[scene['index']].shard} "
                                f"({owner[scene['index']].path.name}) and in shard {shard.shard} "
                                f"({shard.path.name}): the shards overlap; delete the manifests in "
                                f"{out / SHARDS_FOLDER} of the split you do not want")
            owner[scene["index"]] = shard
    _check_split(shards, out)
    records = [scene for shard in shards for scene in shard.document["scenes"]]
    for scene in records:
        if not scene_is_complete(out, scene["index"]):
            raise UserError(f"scene {scene['index']} (shard {owner[scene['index']].shard}) is not "
                            f"complete in {out}: copy its folder {scene['dir']} here from where the "
                            "shard was built, or rebuild that shard")
    recipe = recipe_from_dict(dataset_identity["recipe"])
    job = BuildJob(out=str(out), recipe=recipe, seed=dataset_identity["seed"])
    return write_manifest(out, job, records), len(records)


def _dataset_identity(out: Path) -> dict:
    path = out / IDENTITY_NAME
    if not path.is_file():
        raise UserError(f"{path} not found: {out} is not a dataset folder; give the --out the shards "
                        "were built into")
    document = read_json(path, "dataset identity")
    version = document.get("software", {}).get("bokeh-datagen")
    if version != __version__:
        raise UserError(f"{out} was built with bokeh-datagen {version}, this is {__version__}; merge "
                        "with the version that built it")
    return document


def _read_shard(path: Path) -> _ShardManifest:
    document = read_json(path, "shard manifest")
    try:
        if document["format"] != SHARD_FORMAT:
            raise KeyError("format")
        shard = Shard(int(document["shard"]["index"]), int(document["shard"]["count"]))
        return _ShardManifest(path, shard, int(document["scenes_total"]), document)
    except (KeyError, TypeError, ValueError):
        raise UserError(f"{path} is not a bokeh-datagen shard manifest; remove it from "
                        f"{path.parent}") from None


def _check_identity(shard: _ShardManifest, dataset_identity: dict, out: Path) -> None:
    wanted = {**dataset_identity, "format": SHARD_FORMAT}
    for key in _IDENTITY_KEYS:
        if shard.document.get(key) != wanted.get(key):
            detail = "" if key == "recipe" else f" ({shard.document.get(key)}, not {wanted.get(key)})"
            raise UserError(f"shard {shard.shard} ({shard.path.name}) was built with another {key} "
                            f"than {out / IDENTITY_NAME}{detail}: the shards are mismatched; rebuild "
                            "that shard with the dataset's --seed and recipe")


def _check_split(shards: list[_ShardManifest], out: Path) -> None:
    first = shards[0]
    for shard in shards[1:]:
        if (shard.shard.count, shard.scenes_total) != (first.shard.count, first.scenes_total):
            raise UserError(f"shard {first.shard} of {first.scenes_total} scenes and shard {shard.shard} "
                            f"of {shard.scenes_total} scenes are mismatched splits; delete the "
                            f"manifests in {out / SHARDS_FOLDER} of the split you do not want")
    present = {shard.shard.index: shard for shard in shards}
    for index in range(first.shard.count):
        shard = Shard(index, first.shard.count)
        if index not in present:
            raise UserError(f"shard {shard} is missing (no {SHARDS_FOLDER}/{shard.file_name}); build it "
                            f"with datagen build --shard {shard} --scenes {first.scenes_total} --out {out}")
        found = present[index]
        if found.document["failures"]:
            failed = ", ".join(str(failure["index"]) for failure in found.document["failures"])
            raise UserError(f"shard {shard} has failed scenes ({failed}; tracebacks in "
                            f"{found.path}); rerun its build to retry them, then merge")
        listed = sorted(scene["index"] for scene in found.document["scenes"])
        if listed != shard.indices(first.scenes_total):
            raise UserError(f"shard {shard} ({found.path.name}) does not list all of its scenes; rerun "
                            "its build to complete it, then merge")
