"""Sharded builds (``--shard i/n``) and ``datagen merge``: one dataset from n separate jobs.

For users whose scheduler is SLURM or a job array: job i of n runs
``datagen build --shard i/n`` and builds the scenes of the index shards
k = i, i + n, i + 2n, ... (shard k is the fixed range [k S, (k+1) S) of S
scenes, ``datagen.dataset.index``). So each job owns whole index ranges and
writes their shard files itself, plus its record ``index/job-I-of-N.json``
(the identity, the split, the shard files it wrote with their sha256, its
failures) instead of the root. All jobs write into one shared output folder
(a shared filesystem; jobs built on separate disks are copied into one
folder first: their scene folders and index files never collide).

``merge_shards`` reads the job records and the shard files, never a scene
folder, so it is O(index), not O(scenes x files). It checks that the jobs fit
together (same seed, recipe, software and shard size as the folder's
``dataset.json``; one split of n >= 1 jobs, every job present, none with
failures; each job lists exactly its own ranges, complete) and that each
shard file is the one its job recorded (size and sha256) and holds what its
range must (every index of the range once, each scene folder
``scene_NNNNNN`` of its index, plain file names: nothing outside the
dataset). Then it writes ``index.json`` exactly as an unsharded build
would, byte for byte. Data files are checked by ``datagen verify``.
"""
from __future__ import annotations

import concurrent.futures
import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path

from datagen import __version__
from datagen.dataset.index import (DEFAULT_SCENES_PER_SHARD, IDENTITY_NAME, INDEX_FOLDER, JOB_FORMAT,
                                   INDEX_VERSION, IndexFileError, ShardInfo, job_file, read_json,
                                   read_shard, shard_count, shard_range)
from datagen.pipeline.output import write_root
from datagen.errors import UserError

#: Threads that read and check shard files (hashing and reading release the GIL).
MAX_MERGE_THREADS = 8
_SHARD_SPEC = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")
_JOB_FILE = re.compile(r"^job-(\d+)-of-(\d+)\.json$")


@dataclass(frozen=True)
class Shard:
    """Job ``index`` of ``count``: the index shards whose number is ``index`` modulo ``count``."""

    index: int
    count: int

    @classmethod
    def parse(cls, text: str) -> "Shard":
        match = _SHARD_SPEC.match(text)
        if not match or not 0 <= int(match[1]) < int(match[2]):
            raise UserError(f"--shard {text!r}: write i/n with 0 <= i < n, e.g. --shard 0/4 for the "
                            "first of 4 shards")
        return cls(int(match[1]), int(match[2]))

    def numbers(self, scenes: int, scenes_per_shard: int) -> range:
        """The index shards this job builds."""
        return range(self.index, shard_count(scenes, scenes_per_shard), self.count)

    def indices(self, scenes: int, scenes_per_shard: int):
        """The scene indices this job builds, in order."""
        for number in self.numbers(scenes, scenes_per_shard):
            yield from range(*shard_range(number, scenes_per_shard, scenes))

    def check_fits(self, scenes: int, scenes_per_shard: int) -> None:
        """Refuse a split into more jobs than the dataset has index shards (some jobs would idle)."""
        shards = shard_count(scenes, scenes_per_shard)
        if self.count > shards:
            raise UserError(f"--shard {self}: {scenes} scenes make {shards} index shards of "
                            f"{scenes_per_shard} scenes, fewer than {self.count} jobs; split into at most "
                            f"{shards} jobs, or start the dataset with a smaller --index-shard-size")

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


@dataclass(frozen=True)
class _JobRecord:
    path: Path
    shard: Shard
    scenes_requested: int
    shards: list
    document: dict


def merge_shards(out: str | os.PathLike) -> tuple[Path, int]:
    """Check the job records and shard files in ``out/index`` and write ``out/index.json``.

    Returns (root path, scene count). Raises UserError, writing nothing,
    when the jobs do not make up exactly one complete dataset.
    """
    out = Path(out)
    dataset_identity, size = _dataset_identity(out)
    folder = out / INDEX_FOLDER
    paths = sorted(folder.glob("job-*.json")) if folder.is_dir() else []
    if not paths:
        legacy = " (shards/ holds manifests of an older version: rebuild with this one)" \
            if (out / "shards").is_dir() else ""
        raise UserError(f"{folder} holds no job records{legacy}; build the shards first "
                        f"(datagen build --shard i/n --out {out} ...)")
    jobs = [_read_job(path, size) for path in paths]
    wanted = {key: value for key, value in dataset_identity.items() if key != "index"}
    for job in jobs:
        _check_identity(job, wanted, out)
    _check_split(jobs, out)
    first = jobs[0]
    owned = [(job, info) for job in sorted(jobs, key=lambda job: job.shard.index) for info in job.shards]
    _check_shard_files(out, owned)
    shards = sorted((info for _, info in owned), key=lambda info: info.first)
    path = write_root(out, wanted, size, first.scenes_requested, first.document["variants_per_scene"],
                      shards, [])
    return path, sum(info.scenes for info in shards)


def _dataset_identity(out: Path) -> tuple[dict, int]:
    path = out / IDENTITY_NAME
    if not path.is_file():
        raise UserError(f"{path} not found: {out} is not a dataset folder; give the --out the shards "
                        "were built into")
    document = read_json(path, "dataset identity")
    software = document.get("software")
    version = software.get("bokeh-datagen") if isinstance(software, dict) else None
    if version != __version__:
        raise UserError(f"{out} was built with bokeh-datagen {version}, this is {__version__}; merge "
                        "with the version that built it")
    index = document.get("index")
    size = index.get("scenes_per_shard") if isinstance(index, dict) else DEFAULT_SCENES_PER_SHARD
    if type(size) is not int or size < 1:
        raise UserError(f"{path} has an index shard size {size!r}, not a positive integer; it is corrupt")
    return document, size


def _read_job(path: Path, size: int) -> _JobRecord:
    document = read_json(path, "job record")
    fix = f"remove it from {path.parent} and rerun that job's build"
    try:
        job, requested = document.get("job"), document.get("scenes_requested")
        if document.get("format") != JOB_FORMAT or not isinstance(job, dict):
            raise IndexFileError("is not a bokeh-datagen job record")
        if document.get("version") != INDEX_VERSION:
            raise IndexFileError(f"is a job record of index version {document.get('version')!r}, not "
                                 f"{INDEX_VERSION}")
        index, count = job.get("index"), job.get("count")
        if type(index) is not int or type(count) is not int or count < 1 or not 0 <= index < count:
            raise IndexFileError(f"names job {index}/{count}: a split needs n >= 1 jobs and 0 <= i < n")
        if _JOB_FILE.match(path.name).groups() != (str(index), str(count)):
            raise IndexFileError(f"is the record of job {index}/{count}, not of its file name")
        if type(requested) is not int or requested < 1:
            raise IndexFileError(f"has a scene count {requested!r}, not a positive integer")
        if type(document.get("variants_per_scene")) is not int \
                or not isinstance(document.get("shards"), list) or not isinstance(document.get("failures"), list):
            raise IndexFileError("lacks its variants_per_scene, shard list or failures")
        if document.get("scenes_per_shard") != size:
            raise IndexFileError(f"has shards of {document.get('scenes_per_shard')!r} scenes, not the "
                                 f"dataset's {size}")
        shards = [ShardInfo.from_dict(entry) for entry in document["shards"]]
    except IndexFileError as exc:
        raise UserError(f"{path} {exc}; {fix}") from None
    return _JobRecord(path, Shard(index, count), requested, shards, document)


def _check_identity(job: _JobRecord, wanted: dict, out: Path) -> None:
    got_identity = job.document.get("identity") if isinstance(job.document.get("identity"), dict) else {}
    for key in ("format", "version", "seed", "recipe", "software", "assets"):
        got = got_identity.get(key)
        if got != wanted.get(key):
            detail = "" if key in ("recipe", "assets") else f" ({got}, not {wanted.get(key)})"
            raise UserError(f"shard {job.shard} ({job.path.name}) was built with another {key} "
                            f"than {out / IDENTITY_NAME}{detail}: the shards are mismatched; rebuild "
                            "that shard with the dataset's --seed and recipe")


def _check_split(jobs: list[_JobRecord], out: Path) -> None:
    first = jobs[0]
    folder = out / INDEX_FOLDER
    for job in jobs[1:]:
        if (job.shard.count, job.scenes_requested) != (first.shard.count, first.scenes_requested):
            raise UserError(f"shard {first.shard} of {first.scenes_requested} scenes and shard {job.shard} "
                            f"of {job.scenes_requested} scenes are mismatched splits; delete the "
                            f"job records in {folder} of the split you do not want")
    present = {job.shard.index: job for job in jobs}
    size = first.document["scenes_per_shard"]
    for index in range(first.shard.count):
        shard = Shard(index, first.shard.count)
        if index not in present:
            raise UserError(f"shard {shard} is missing (no {job_file(index, shard.count)}); build it "
                            f"with datagen build --shard {shard} --scenes {first.scenes_requested} --out {out}")
        job = present[index]
        if job.document["failures"]:
            failed = ", ".join(str(failure.get("index")) if isinstance(failure, dict) else "?"
                               for failure in job.document["failures"])
            raise UserError(f"shard {shard} has failed scenes ({failed}; tracebacks in "
                            f"{job.path}); rerun its build to retry them, then merge")
        listed = [(info.first, info.stop, info.complete) for info in job.shards]
        expected = [(*shard_range(number, size, first.scenes_requested), True)
                    for number in shard.numbers(first.scenes_requested, size)]
        if listed != expected:
            raise UserError(f"shard {shard} ({job.path.name}) does not list exactly its complete index "
                            f"ranges (scenes {_describe(expected)}); rerun its build to complete it, then merge")


def _check_shard_files(out: Path, owned: list) -> None:
    """Each (job, shard) pair's file is the one the job recorded and holds exactly its range.

    Shard files are read, hashed and decoded in a few threads (the binary
    shards decode in a few vectorised checks, so the sha256 is most of the
    work, and hashlib and file reads release the GIL), in order, and the
    first problem is reported.
    """
    workers = max(1, min(os.cpu_count() or 1, MAX_MERGE_THREADS))
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        problems = pool.map(functools.partial(_shard_problem, out), [info for _, info in owned])
        try:
            for (job, info), problem in zip(owned, problems):
                if problem:
                    raise UserError(f"{out / info.file} (shard {job.shard}) {problem}; rerun that shard's build "
                                    "(with the files copied from where it ran), then merge")
        finally:
            pool.shutdown(cancel_futures=True)


def _shard_problem(out: Path, info: ShardInfo) -> str | None:
    """What is wrong with ``info``'s shard file (reads only it), or None."""
    try:
        table = read_shard(out, info)
        if not table.covers_range:
            return f"does not list every scene of [{info.first}, {info.stop})"
        if table.file_count != info.files:
            return f"lists {table.file_count} files, not the {info.files} its job recorded"
    except IndexFileError as exc:
        return str(exc)
    return None


def _describe(ranges) -> str:
    return ", ".join(f"{first}-{stop - 1}" for first, stop, _ in ranges[:3]) + (" ..." if len(ranges) > 3 else "")
