"""The dataset folder from the writer's side: identity first, then the sharded index.

``prepare_output`` once per build (creates the folder or checks it holds the
same dataset), ``build_scene`` per index, an ``IndexWriter`` fed the
returned records: it writes each index shard as soon as its scene range is
complete, and the root ``index.json`` (or, for a ``--shard i/n`` job, the
job's record that ``datagen merge`` reads). The formats are in
``datagen.dataset.index``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import time
from pathlib import Path

from datagen import __version__
from datagen.dataset.index import (DEFAULT_SCENES_PER_SHARD, FORMAT, IDENTITY_NAME, INDEX_FOLDER,
                                   INDEX_VERSION, JOB_FORMAT, LEGACY_MANIFEST_NAME, ROOT_FORMAT,
                                   ROOT_NAME, VERSION, ShardInfo, dumps, encode_shard, job_file,
                                   open_index, read_json, shard_range)
from datagen.errors import UserError
from datagen.pipeline.scene_job import asset_files
from datagen.io.atomic import (TEMP_PREFIX, make_output_folder, remove_temporaries, write_bytes_atomic,
                               write_text_atomic)

#: Seconds between two rewrites of the root while a build runs (it is always written at the end).
ROOT_INTERVAL_S = 10.0


def identity(job) -> dict:
    document = {"format": FORMAT, "version": VERSION, "seed": job.seed, "recipe": job.recipe.to_dict(),
                "software": {"bokeh-datagen": __version__}}
    # What the dataset is made from: the sha256 of every user asset file (only when there are any).
    files = asset_files(job.recipe)
    if any(files.values()):
        document["assets"] = files
    return document


def with_index_layout(job):
    """``job`` with ``scenes_per_shard`` resolved: the folder's if it has a dataset, else the job's or the default.

    Raises UserError when the job asks for another shard size than the
    dataset was started with (its index ranges are fixed).
    """
    path = Path(job.out) / IDENTITY_NAME
    stored = None
    if path.is_file():
        index = read_json(path, "dataset identity").get("index")
        stored = index.get("scenes_per_shard") if isinstance(index, dict) else DEFAULT_SCENES_PER_SHARD
    wanted = job.scenes_per_shard
    if wanted is not None and stored is not None and wanted != stored:
        raise UserError(f"{job.out} holds a dataset indexed in shards of {stored} scenes, not {wanted}; "
                        f"rerun with --index-shard-size {stored} (or leave it out) to resume it")
    size = stored if stored is not None else wanted if wanted is not None else DEFAULT_SCENES_PER_SHARD
    if type(size) is not int or size < 1:
        raise UserError(f"index shard size {size!r}: use --index-shard-size N with N >= 1 scenes")
    return dataclasses.replace(job, scenes_per_shard=size)


def prepare_output(out: str | os.PathLike, job, remove_leftovers: bool = True) -> int:
    """Create ``out`` or check it holds this job's dataset; clear leftover temporaries.

    Returns how many ``.tmp-*`` files a killed writer had left (0 with
    ``remove_leftovers=False``: shards sharing ``out`` clear only their own
    scene folders). Raises UserError if ``out`` holds another seed or recipe.
    A new ``dataset.json`` records ``job.scenes_per_shard`` (resolve it with
    ``with_index_layout`` first).
    """
    out = make_output_folder(out)
    path = out / IDENTITY_NAME
    wanted = identity(job)
    layout = {"index": {"scenes_per_shard": job.scenes_per_shard or DEFAULT_SCENES_PER_SHARD}}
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
        write_text_atomic(path, dumps({**wanted, **layout}))
    return remove_temporaries(out) if remove_leftovers else 0


class IndexWriter:
    """Writes a build's index as it goes: each shard file once its range is complete, then the root.

    ``add(record)`` takes ``build_scene``'s record of each complete scene (in
    any order, each once); ``finish(failures)`` writes the ranges left
    incomplete as ``.partial`` shards, then the root (an unsharded build) or
    the job record (``--shard i/n``: ``datagen merge`` writes the root), and
    removes this run's own stale shard files. Only the records of ranges not
    yet complete are held, so memory does not grow with the dataset.
    """

    def __init__(self, job, scenes: int, numbers, shard=None):
        self.out, self.job, self.scenes, self.shard = Path(job.out), job, scenes, shard
        self.size = job.scenes_per_shard
        self.numbers = list(numbers)
        self._pending = {}   # shard number -> records of its complete scenes so far
        self._written = {}   # shard number -> ShardInfo
        self._root_written_at = time.monotonic()

    def add(self, record: dict) -> None:
        number = record["index"] // self.size
        records = self._pending.setdefault(number, [])
        records.append(record)
        first, stop = shard_range(number, self.size, self.scenes)
        if len(records) == stop - first:
            self._written[number] = write_shard(self.out, first, stop, self._pending.pop(number))
            if self.shard is None and time.monotonic() - self._root_written_at > ROOT_INTERVAL_S:
                self._write_root([])

    def finish(self, failures: list[dict] = ()) -> Path:
        """Write the partial shards, the root or job record; return the path of that file.

        ``failures`` (``{"index", "error", "traceback"}`` per scene that could
        not be built) are listed in it only when there are any.
        """
        for number, records in sorted(self._pending.items()):
            self._written[number] = write_shard(self.out, *shard_range(number, self.size, self.scenes), records)
        self._pending.clear()
        failures = sorted(failures, key=lambda failure: failure["index"])
        path = self._write_root(failures) if self.shard is None else self._write_job(failures)
        self._remove_stale()
        return path

    def _shards(self) -> list[ShardInfo]:
        return [self._written[number] for number in sorted(self._written)]

    def _write_root(self, failures: list[dict]) -> Path:
        path = write_root(self.out, identity(self.job), self.size, self.scenes, self.job.recipe.variants,
                          self._shards(), failures)
        self._root_written_at = time.monotonic()
        return path

    def _write_job(self, failures: list[dict]) -> Path:
        document = {"format": JOB_FORMAT, "version": INDEX_VERSION, "identity": identity(self.job),
                    "job": {"index": self.shard.index, "count": self.shard.count},
                    "scenes_per_shard": self.size, "scenes_requested": self.scenes,
                    "variants_per_scene": self.job.recipe.variants,
                    "shards": [info.to_dict() for info in self._shards()], "failures": failures}
        path = self.out / job_file(self.shard.index, self.shard.count)
        write_text_atomic(path, dumps(document))
        return path

    def _remove_stale(self) -> None:
        """Delete this run's ranges' shard files that its index no longer lists, and their temporaries.

        E.g. the ``.partial`` file of a range that completed, or the tail
        shard of an earlier, smaller ``--scenes``. Other jobs' ranges are
        left alone: they may be writing them now.
        """
        folder = self.out / INDEX_FOLDER
        if not folder.is_dir():
            return
        listed = {Path(info.file).name for info in self._written.values()}
        prefixes = tuple(f"scenes-{number * self.size:09d}-" for number in self.numbers)
        for entry in os.scandir(folder):
            name = entry.name[len(TEMP_PREFIX):] if entry.name.startswith(TEMP_PREFIX) else entry.name
            if name.startswith(prefixes) and entry.name not in listed:
                os.unlink(entry.path)


def write_shard(out: Path, first: int, stop: int, records: list[dict]) -> ShardInfo:
    """Write the shard file of [first, stop) over ``records`` unless it already holds these bytes."""
    data = encode_shard(first, stop, records)
    info = ShardInfo(first, stop, len(records), sum(len(record["files"]) for record in records),
                     hashlib.sha256(data).hexdigest(), len(data))
    path = out / info.file
    # A complete range gives the same bytes on every run: the file is written once and kept.
    # Different bytes mean it was damaged; then it is repaired.
    if not (path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data):
        write_bytes_atomic(path, data)
    return info


def write_root(out: Path, dataset_identity: dict, scenes_per_shard: int, scenes: int, variants: int,
               shards: list[ShardInfo], failures: list[dict]) -> Path:
    """Write ``out/index.json`` atomically over ``shards``; a version-1 manifest.json it replaces goes."""
    document = {"format": ROOT_FORMAT, "version": INDEX_VERSION, "identity": dataset_identity,
                "scenes_per_shard": scenes_per_shard,
                "counts": {"scenes": sum(info.scenes for info in shards), "scenes_requested": scenes,
                           "variants_per_scene": variants, "files": sum(info.files for info in shards),
                           "shards": len(shards), "failures": len(failures)},
                "shards": [info.to_dict() for info in shards]}
    if failures:
        document["failures"] = failures
    path = out / ROOT_NAME
    write_text_atomic(path, dumps(document))
    legacy = out / LEGACY_MANIFEST_NAME
    if legacy.exists():
        legacy.unlink()
    return path

def migrate_legacy_manifest(out: str | os.PathLike) -> tuple[Path, int]:
    """Convert a version-1 dataset's ``manifest.json`` into the sharded index; return (root, scenes).

    The scene count N is one past the largest scene index listed or failed
    (the version-1 manifest does not record it). The root is the one a build
    with this version would write; ``manifest.json`` is removed once it is
    in place. Data files are not read: check them with ``datagen verify``.
    """
    out = Path(out)
    if (out / ROOT_NAME).is_file():
        raise UserError(f"{out} already has a sharded index ({ROOT_NAME}); there is nothing to migrate")
    if not (out / LEGACY_MANIFEST_NAME).is_file():
        raise UserError(f"{out / LEGACY_MANIFEST_NAME} not found: {out} is not a version-1 dataset; "
                        "give a dataset folder that holds manifest.json")
    index = open_index(out)
    if not (out / IDENTITY_NAME).is_file():
        raise UserError(f"{out / IDENTITY_NAME} not found: the dataset has no identity; it cannot be migrated")
    stored = read_json(out / IDENTITY_NAME, "dataset identity")
    dataset_identity = {key: value for key, value in stored.items() if key != "index"}
    if dataset_identity != index.identity:
        raise UserError(f"{out / IDENTITY_NAME} and {LEGACY_MANIFEST_NAME} disagree on the dataset identity; "
                        "the folder mixes datasets: rebuild it")
    layout = stored.get("index")
    size = layout.get("scenes_per_shard") if isinstance(layout, dict) else DEFAULT_SCENES_PER_SHARD
    failures = [failure for failure in index.failures if isinstance(failure, dict)]
    table = index.table(index.shards[0]) if index.shards else None
    listed = table.indices if table is not None else []
    scenes = max([*listed, *(failure.get("index", -1) for failure in failures), -1]) + 1
    if scenes < 1:
        raise UserError(f"{out / LEGACY_MANIFEST_NAME} lists no scene; there is nothing to migrate")
    groups = {}
    for position, index_of_scene in enumerate(listed):
        groups.setdefault(index_of_scene // size, []).append(table.entry(position))
    shards = [write_shard(out, *shard_range(number, size, scenes), records)
              for number, records in sorted(groups.items())]
    path = write_root(out, dataset_identity, size, scenes, index.variants_per_scene, shards,
                      sorted(failures, key=lambda failure: failure.get("index", -1)))
    return path, len(listed)


def _differences(old, new, prefix=""):
    if isinstance(old, dict) and isinstance(new, dict):
        for key in set(old) | set(new):
            yield from _differences(old.get(key), new.get(key), f"{prefix}.{key}" if prefix else key)
    elif old != new:
        yield prefix or "the recipe"
