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
                                   ROOT_NAME, VERSION, IndexFileError, ShardInfo, ShardTable, dumps,
                                   encode_table, job_file, open_index, read_json, read_shard,
                                   shard_range, shard_table)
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
    yet complete are held, so memory does not grow with the dataset. A
    resume hands the complete shards its last root or job record lists
    (``recorded_shards``) to ``add_recorded`` instead of their scenes.

    While the build runs, the root (or the job record) is rewritten at most
    every ``ROOT_INTERVAL_S`` after a shard completes: what a killed build's
    resume trusts without reading the scenes' sidecars.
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
            self._written[number] = write_shard(self.out, shard_table(first, stop, self._pending.pop(number)))
            if time.monotonic() - self._root_written_at > ROOT_INTERVAL_S:
                self._write_index([])

    def add_recorded(self, number: int, info: ShardInfo) -> None:
        """Shard ``number`` is complete on disk as ``info`` says (checked by ``recorded_shards``): keep it."""
        self._written[number] = info

    def finish(self, failures: list[dict] = ()) -> Path:
        """Write the partial shards, the root or job record; return the path of that file.

        ``failures`` (``{"index", "error", "traceback"}`` per scene that could
        not be built) are listed in it only when there are any.
        """
        for number, records in sorted(self._pending.items()):
            self._written[number] = write_shard(self.out, shard_table(*shard_range(number, self.size, self.scenes),
                                                                      records))
        self._pending.clear()
        failures = sorted(failures, key=lambda failure: failure["index"])
        path = self._write_index(failures)
        self._remove_stale()
        return path

    def _write_index(self, failures: list[dict]) -> Path:
        """The root (an unsharded build) or this job's record (``--shard i/n``)."""
        return self._write_root(failures) if self.shard is None else self._write_job(failures)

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
        self._root_written_at = time.monotonic()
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


def write_shard(out: Path, table: ShardTable) -> ShardInfo:
    """Write the shard file of ``table`` (``shard_table``'s) unless it already holds these bytes."""
    data = encode_table(table)
    info = ShardInfo(table.first, table.stop, len(table.rows), table.file_count,
                     hashlib.sha256(data).hexdigest(), len(data))
    path = out / info.file
    # A complete range gives the same bytes on every run: the file is written once and kept.
    # Different bytes mean it was damaged; then it is repaired.
    if not (path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data):
        write_bytes_atomic(path, data)
    return info


def recorded_shards(job, scenes: int, numbers, shard=None) -> dict[int, ShardInfo]:
    """The complete index shards of ``numbers`` that a resume may keep without reading their scenes.

    They are the complete shards that the folder's root ``index.json`` (or,
    for ``--shard i/n``, the job record) lists, when that file is of this
    index version and records this job's identity and shard size, and whose
    range is still [k S, min((k+1) S, N)) for this run's N; each file must
    have its recorded size and sha256, decode, and list every scene of its
    range and the recorded number of files. Costs one read of each shard
    file, never a scene's sidecar or data file: a data file damaged or
    deleted after its shard completed is not noticed here (``datagen
    verify`` finds it; ``datagen build --rescan`` rebuilds it).
    """
    out = Path(job.out)
    if shard is None:
        path, kind = out / ROOT_NAME, ROOT_FORMAT
    else:
        path, kind = out / job_file(shard.index, shard.count), JOB_FORMAT
    if not path.is_file():
        return {}
    try:
        document = read_json(path, "index")
    except UserError:
        return {}  # damaged: the scenes' sidecars decide, and the file is rewritten
    size, wanted = job.scenes_per_shard, set(numbers)
    if (document.get("format"), document.get("version"), document.get("scenes_per_shard")) != (
            kind, INDEX_VERSION, size) or document.get("identity") != identity(job) \
            or not isinstance(document.get("shards"), list):
        return {}
    kept = {}
    for entry in document["shards"]:
        try:
            info = ShardInfo.from_dict(entry)
            number = info.first // size
            if not info.complete or number not in wanted or (info.first, info.stop) != shard_range(
                    number, size, scenes):
                continue
            table = read_shard(out, info)
        except IndexFileError:
            continue  # damaged or not this range's: its scenes are checked one by one
        if table.covers_range and table.file_count == info.files:
            kept[number] = info
    return kept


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

def migrate_index(out: str | os.PathLike) -> tuple[Path, int]:
    """Convert an older dataset's index into this version's; return (root, scenes).

    A root ``index.json`` of index version 1 (JSON Lines shards): each shard
    file is checked against its recorded size and sha256, rewritten in the
    binary format, then the root is replaced (atomically) and the old shard
    files removed; a run killed midway leaves the old index whole, and a
    rerun completes it. A version-1 ``manifest.json``: see
    ``_migrate_manifest``. Data files are not read: check them with
    ``datagen verify``.
    """
    out = Path(out)
    if not (out / ROOT_NAME).is_file():
        return _migrate_manifest(out)
    index = open_index(out)
    if index.version == INDEX_VERSION:
        raise UserError(f"{out} already has an index of version {INDEX_VERSION} ({ROOT_NAME}); "
                        "there is nothing to migrate")
    shards = []
    for old in index.shards:
        try:
            table = read_shard(out, old)
        except IndexFileError as exc:
            raise UserError(f"{out / old.file} {exc}; it cannot be migrated: rerun datagen build with the same "
                            "arguments, which rewrites the index from the scenes' sidecars") from None
        shards.append(write_shard(out, table))
    path = write_root(out, index.identity, index.scenes_per_shard, int(index.counts["scenes_requested"]),
                      index.variants_per_scene, shards, index.failures)
    for old in index.shards:
        (out / old.file).unlink(missing_ok=True)
    return path, index.scenes


def _migrate_manifest(out: Path) -> tuple[Path, int]:
    """Convert a version-1 dataset's ``manifest.json`` into the sharded index; return (root, scenes).

    The scene count N is one past the largest scene index listed or failed
    (the version-1 manifest does not record it). The root is the one a build
    with this version would write; ``manifest.json`` is removed once it is
    in place.
    """
    if not (out / LEGACY_MANIFEST_NAME).is_file():
        raise UserError(f"{out / ROOT_NAME} and {out / LEGACY_MANIFEST_NAME} not found: {out} is not a "
                        "dataset; give a dataset folder")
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
    shards = [write_shard(out, shard_table(*shard_range(number, size, scenes), records))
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
