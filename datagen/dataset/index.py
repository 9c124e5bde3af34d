"""The dataset's index: identity first, then fixed-range shard files and a small root file.

Layout (docs/dataset-format.md)::

    DATASET/dataset.json                          identity, written before any scene
    DATASET/index.json                            root: identity, counts, shard list (atomic)
    DATASET/index/scenes-000000000-000010000.json scenes [0, 10000), written once, when complete
    DATASET/index/scenes-000010000-000020000.partial.json   a range with failed scenes
    DATASET/index/job-3-of-16.json                a ``--shard 3/16`` job's record (merge input)

* ``dataset.json``: format version, master seed, the fully resolved recipe
  and ``index.scenes_per_shard`` (S). Written first, so that a rerun with
  another recipe or seed in the same folder is refused.
* A **shard file** covers the fixed scene-index range [k S, min((k+1) S, N)).
  It is written when every scene of the range is complete and is then never
  rewritten: a rerun produces the same bytes and leaves it alone. A range
  that still has failed scenes at the end of a run is written as a
  ``.partial.json`` file listing the complete ones; it is replaced by the
  complete file once the range completes. A shard file is JSON Lines: a
  header line (range and the byte length of each block), then one line per
  block of 250 scene indices, each columnar (one list per field: the
  per-scene records of ``build_scene`` transposed), see ``encode_shard``.
  Columns parse about 3x faster than one JSON object per scene (measured by
  ``datagen bench index``), which matters because merge and verify parse
  every shard; blocks let a reader parse one block to get one scene's entry.
* The **root** ``index.json``: the identity, S, the counts and one entry per
  shard file with its range, scene count, sha256 and size. About 200 bytes a
  shard: 10^7 scenes in 1000 shards give a root of about 0.2 MB. It is
  replaced atomically after shards complete and at the end of a run.

Everything is a function of (recipe, seed, scene index) only, so a
killed-and-resumed build, a sharded build merged and a one-worker build
write the same bytes. Per-scene ``timings.json`` files are not indexed.

Readers go through ``open_index``, which also opens datasets written with
the single ``manifest.json`` of format version 1 (``datagen migrate-index``
converts them). Nothing here imports the pipeline; it writes the index
(``datagen.pipeline.output``).
"""
from __future__ import annotations

import bisect
import collections
import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from datagen import limits
from datagen.dataset.layout import scene_dir
from datagen.errors import UserError

FORMAT = "bokeh-datagen-dataset"
VERSION = 1
IDENTITY_NAME = "dataset.json"
ROOT_NAME = "index.json"
INDEX_FOLDER = "index"
ROOT_FORMAT = "bokeh-datagen-index"
SHARD_FORMAT = "bokeh-datagen-index-shard"
JOB_FORMAT = "bokeh-datagen-index-job"
INDEX_VERSION = 1
#: The single manifest of format version 1 (read for compatibility, converted by migrate-index).
LEGACY_MANIFEST_NAME = "manifest.json"
#: Scenes per index shard unless the dataset says otherwise (``datagen build --index-shard-size``).
DEFAULT_SCENES_PER_SHARD = 10_000
#: A data file's name inside its scene folder: no separators, no leading dot (stays in the folder).
_FILE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_INT, _STR, _SHA256_LENGTH = {int}, {str}, {64}
#: Scenes per block of a shard file: one entry is read by parsing one block (~0.1 MB), not the shard.
BLOCK_SCENES = 250
#: Longest shard header line read (a 10^6-scene shard has 4000 block lengths: ~30 kB).
_HEADER_LIMIT = 1 << 20
#: Shards a reader keeps decoded (a DataLoader worker reading scenes in random order re-reads others).
_CACHED_SHARDS = 4


class IndexFileError(ValueError):
    """An index file that does not hold what the root or the format says (message: what is wrong)."""


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_entry(path: str | os.PathLike) -> dict:
    """What the index records per file: its sha256 and size (a short file is truncated)."""
    return {"sha256": file_sha256(path), "bytes": os.path.getsize(path)}


def dumps(document: dict) -> str:
    """Canonical JSON (sorted keys, no NaN), so equal content gives equal bytes."""
    return json.dumps(document, indent=1, sort_keys=True, allow_nan=False) + "\n"


def compact_dumps(document: dict) -> str:
    """Canonical JSON without whitespace, for the shard files (most of the index's bytes)."""
    return json.dumps(document, sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n"


def read_json(path: Path, what: str) -> dict:
    """A JSON object from ``path``; UserError naming ``what`` if it is unreadable, larger than the
    ``MANIFEST_BYTES`` limit (read no further than that) or not an object."""
    data = limits.read_regular_file(path, limits.MANIFEST_BYTES, what)
    try:
        document = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise UserError(f"{what} {path} cannot be read ({exc}); it is corrupt") from None
    if not isinstance(document, dict):
        raise UserError(f"{what} {path} is not a JSON object; it is corrupt")
    return document


# -- shard ranges and names ------------------------------------------------

def shard_range(number: int, scenes_per_shard: int, scenes: int) -> tuple[int, int]:
    """[first, stop) of index shard ``number`` in a dataset of ``scenes`` scenes."""
    first = number * scenes_per_shard
    return first, min(first + scenes_per_shard, scenes)


def shard_count(scenes: int, scenes_per_shard: int) -> int:
    return -(-scenes // scenes_per_shard)


def shard_file(first: int, stop: int, complete: bool) -> str:
    """The shard file's path relative to the dataset, from its range: names are never free text."""
    return f"{INDEX_FOLDER}/scenes-{first:09d}-{stop:09d}{'' if complete else '.partial'}.json"


def job_file(index: int, count: int) -> str:
    return f"{INDEX_FOLDER}/job-{index}-of-{count}.json"


# -- one shard's content ---------------------------------------------------

def encode_shard(first: int, stop: int, records: list[dict]) -> bytes:
    """A shard file over ``records`` (``build_scene``'s ``{"index", "dir", "files"}``, any order).

    Line 1 is the header ``{"format", "first", "stop", "block_scenes": B,
    "block_bytes": [...]}``; then one line per block of B scene indices
    (fixed ranges from ``first``, empty blocks included), each a columnar
    object ``{"first", "stop", "index": [...], "dir": [...], "files": {name:
    {key: [...]}}}``: ``files`` becomes one column per (file name, key), null
    where a scene lacks that file or key, so any record shape transposes.
    The header's byte lengths let a reader seek to the one block that holds
    a scene instead of parsing the shard.
    """
    records = sorted(records, key=lambda record: record["index"])
    blocks, position = [], 0
    for block_first in range(first, stop, BLOCK_SCENES):
        block_stop = min(block_first + BLOCK_SCENES, stop)
        end = position
        while end < len(records) and records[end]["index"] < block_stop:
            end += 1
        blocks.append(compact_dumps(_columns(block_first, block_stop, records[position:end])).encode("utf-8"))
        position = end
    header = {"format": SHARD_FORMAT, "first": first, "stop": stop, "block_scenes": BLOCK_SCENES,
              "block_bytes": [len(block) for block in blocks]}
    return compact_dumps(header).encode("utf-8") + b"".join(blocks)


def _columns(first: int, stop: int, records: list[dict]) -> dict:
    names = sorted({name for record in records for name in record["files"]})
    files = {}
    for name in names:
        keys = sorted({key for record in records for key in record["files"].get(name, {})})
        files[name] = {key: [record["files"].get(name, {}).get(key) for record in records] for key in keys}
    return {"first": first, "stop": stop, "index": [record["index"] for record in records],
            "dir": [record["dir"] for record in records], "files": files}


@dataclass(frozen=True)
class ShardTable:
    """Decoded, validated scenes of a shard (or of one block of it): sorted indices and file columns."""

    first: int
    stop: int
    indices: list
    files: dict

    def position(self, index: int) -> int | None:
        position = bisect.bisect_left(self.indices, index)
        return position if position < len(self.indices) and self.indices[position] == index else None

    def entry(self, position: int) -> dict:
        """Scene ``position``'s record: ``{"index", "dir", "files": {name: {"sha256", "bytes"}}}``."""
        index = self.indices[position]
        files = {}
        for name, columns in self.files.items():
            values = {key: column[position] for key, column in columns.items() if column[position] is not None}
            if values:
                files[name] = values
        return {"index": index, "dir": scene_dir(index), "files": files}

    @property
    def file_count(self) -> int:
        """Files listed over all scenes (a scene lists a file when any of its columns is set)."""
        count = 0
        for columns in self.files.values():
            if not any(None in column for column in columns.values()):
                count += len(self.indices)  # the usual case: every scene has the file
            else:
                count += sum(1 for values in zip(*columns.values()) if any(v is not None for v in values))
        return count


def _load_json(data: bytes, what: str):
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise IndexFileError(f"has a {what} that is not JSON ({exc})") from None


def _header(line: bytes, first: int, stop: int) -> list[int]:
    """The block byte lengths of a shard header line for [first, stop) (IndexFileError)."""
    header = _load_json(line, "header")
    if not isinstance(header, dict) or header.get("format") != SHARD_FORMAT:
        raise IndexFileError("is not a bokeh-datagen index shard")
    if (header.get("first"), header.get("stop")) != (first, stop):
        raise IndexFileError(f"covers [{header.get('first')}, {header.get('stop')}), not [{first}, {stop})")
    lengths = header.get("block_bytes")
    if (header.get("block_scenes") != BLOCK_SCENES or not isinstance(lengths, list)
            or len(lengths) != -(-(stop - first) // BLOCK_SCENES)
            or any(type(length) is not int or length < 2 for length in lengths)):
        raise IndexFileError(f"has a header without one byte length per block of {BLOCK_SCENES} scenes")
    return lengths


def decode_shard(data: bytes, first: int, stop: int) -> ShardTable:
    """Parse and validate a whole shard file for the range [first, stop); raises IndexFileError."""
    end = data.find(b"\n") + 1
    lengths = _header(data[:end], first, stop)
    if end + sum(lengths) != len(data):
        raise IndexFileError(f"holds {len(data)} bytes, not the {end + sum(lengths)} its header adds up to")
    indices, files, position = [], {}, end
    for number, length in enumerate(lengths):
        block_first = first + number * BLOCK_SCENES
        block = decode_block(data[position:position + length], block_first, min(block_first + BLOCK_SCENES, stop))
        position += length
        if block.indices:
            for name, columns in block.files.items():
                merged = files.setdefault(name, {})
                for key, column in columns.items():
                    merged.setdefault(key, [None] * len(indices)).extend(column)
            indices.extend(block.indices)
            for columns in files.values():
                for column in columns.values():
                    column.extend([None] * (len(indices) - len(column)))
    return ShardTable(first, stop, indices, files)


def decode_block(data: bytes, first: int, stop: int) -> ShardTable:
    """Parse and validate one block line for [first, stop); raises IndexFileError.

    Checked: the range, indices strictly increasing inside it, each ``dir``
    equal to ``scene_dir(index)`` (a scene's folder is never free text, so
    nothing outside the dataset is ever named), file names without
    separators, every column as long as the index, each sha256 64 hex
    digits and each size a non-negative integer.
    """
    if not data.endswith(b"\n"):
        raise IndexFileError("has a block that does not end its line (truncated)")
    document = _load_json(data, "block")
    if not isinstance(document, dict) or (document.get("first"), document.get("stop")) != (first, stop):
        raise IndexFileError(f"has a block that does not cover [{first}, {stop})")
    indices, dirs, files = document.get("index"), document.get("dir"), document.get("files")
    if not isinstance(indices, list) or not isinstance(dirs, list) or not isinstance(files, dict):
        raise IndexFileError("lacks its index, dir or files columns")
    if not set(map(type, indices)) <= _INT:
        raise IndexFileError("has a scene index that is not an integer")
    if indices != list(range(first, stop)) and indices and not (
            first <= indices[0] and indices[-1] < stop and all(a < b for a, b in zip(indices, indices[1:]))):
        raise IndexFileError(f"lists scene indices outside [{first}, {stop}) or out of order")
    if dirs != [scene_dir(index) for index in indices]:
        bad = next((d for d, i in zip(dirs, indices) if d != scene_dir(i)), None)
        raise IndexFileError(f"names a scene folder {bad!r} that is not scene_NNNNNN of its index")
    for name, columns in files.items():
        if not isinstance(name, str) or not _FILE_NAME.match(name) or not isinstance(columns, dict):
            raise IndexFileError(f"names a file {name!r} that is not a plain file name")
        for key, column in columns.items():
            if not isinstance(column, list) or len(column) != len(indices):
                raise IndexFileError(f"has a {name} {key} column of another length than its index")
        digests = [value for value in columns.get("sha256", ()) if value is not None]
        if not (set(map(type, digests)) <= _STR and set(map(len, digests)) <= _SHA256_LENGTH
                and _is_lower_hex("".join(digests))):
            raise IndexFileError(f"has a {name} sha256 that is not 64 hex digits")
        sizes = [value for value in columns.get("bytes", ()) if value is not None]
        if not set(map(type, sizes)) <= _INT or (sizes and min(sizes) < 0):
            raise IndexFileError(f"has a {name} size that is not a non-negative integer")
    return ShardTable(first, stop, indices, files)


def _is_lower_hex(text: str) -> bool:
    """True when ``text`` is lower-case hex digits only (``bytes.fromhex`` would skip spaces)."""
    try:
        return len(bytes.fromhex(text)) * 2 == len(text) and text == text.lower()
    except ValueError:
        return False


def read_block(path: Path, first: int, stop: int, index: int) -> ShardTable:
    """The validated block of shard file ``path`` ([first, stop)) that holds scene ``index``.

    Reads the header line and that one block (about 1/40 of a shard), not
    the whole file, so it does not check the file's sha256 against the root:
    ``datagen verify`` does.
    """
    try:
        with open(path, "rb") as handle:
            lengths = _header(handle.readline(_HEADER_LIMIT), first, stop)
            number = (index - first) // BLOCK_SCENES
            handle.seek(handle.tell() + sum(lengths[:number]))
            data = handle.read(lengths[number])
    except OSError as exc:
        raise IndexFileError(f"cannot be read ({exc.strerror or exc})") from None
    block_first = first + number * BLOCK_SCENES
    return decode_block(data, block_first, min(block_first + BLOCK_SCENES, stop))


# -- the root --------------------------------------------------------------

@dataclass(frozen=True)
class ShardInfo:
    """A root's (or job record's) entry for one shard file."""

    first: int
    stop: int
    scenes: int
    files: int
    sha256: str
    bytes: int

    @property
    def complete(self) -> bool:
        return self.scenes == self.stop - self.first

    @property
    def file(self) -> str:
        return shard_file(self.first, self.stop, self.complete)

    def to_dict(self) -> dict:
        return {"first": self.first, "stop": self.stop, "scenes": self.scenes, "files": self.files,
                "sha256": self.sha256, "bytes": self.bytes}

    @classmethod
    def from_dict(cls, entry) -> "ShardInfo":
        """Raises IndexFileError unless ``entry`` is a well-formed shard entry."""
        fields = ("first", "stop", "scenes", "files", "bytes")
        if (not isinstance(entry, dict) or any(type(entry.get(key)) is not int or entry[key] < 0
                                               for key in fields)
                or not isinstance(entry.get("sha256"), str) or not _SHA256.match(entry["sha256"])
                or not 0 < entry["stop"] - entry["first"] or entry["scenes"] > entry["stop"] - entry["first"]):
            raise IndexFileError(f"has a malformed shard entry {str(entry)[:80]}")
        return cls(entry["first"], entry["stop"], entry["scenes"], entry["files"], entry["sha256"], entry["bytes"])


def read_shard_bytes(root: Path, info: ShardInfo) -> bytes:
    """The shard file's bytes, checked against the size and sha256 recorded for it (IndexFileError)."""
    path = root / info.file
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise IndexFileError(f"cannot be read ({exc.strerror or exc})") from None
    if len(data) != info.bytes:
        raise IndexFileError(f"holds {len(data)} bytes, not the {info.bytes} recorded for it")
    if hashlib.sha256(data).hexdigest() != info.sha256:
        raise IndexFileError("does not match the sha256 recorded for it (corrupt)")
    return data


def check_shard_list(shards: list, scenes_per_shard: int, scenes_requested: int) -> list[ShardInfo]:
    """ShardInfo of each entry, checked to lie on the fixed ranges in order (IndexFileError)."""
    infos = [ShardInfo.from_dict(entry) for entry in shards]
    numbers = []
    for info in infos:
        number = info.first // scenes_per_shard
        if (info.first, info.stop) != shard_range(number, scenes_per_shard, scenes_requested):
            raise IndexFileError(f"lists a shard [{info.first}, {info.stop}) that is not a range of "
                                 f"{scenes_per_shard} scenes of a {scenes_requested}-scene dataset")
        numbers.append(number)
    if numbers != sorted(set(numbers)):
        raise IndexFileError("lists shards out of order or twice")
    return infos


class DatasetIndex:
    """An opened index: identity and counts at once, shard files read only when asked.

    Memory is the root's shard list (a few hundred bytes a shard) plus the
    last few shards read, whatever the dataset's size.
    """

    def __init__(self, root: Path, document: dict, shards: list[ShardInfo], legacy: dict | None = None):
        self.root = root
        self.identity = document["identity"]
        self.scenes_per_shard = document["scenes_per_shard"]
        self.counts = document["counts"]
        self.failures = document.get("failures", [])
        self.shards = shards
        self.legacy = legacy
        self._firsts = [info.first for info in shards]
        self._cumulative = [0]
        for info in shards:
            self._cumulative.append(self._cumulative[-1] + info.scenes)
        self._tables = collections.OrderedDict()  # the last _CACHED_SHARDS shards read

    @property
    def path(self) -> Path:
        return self.root / (LEGACY_MANIFEST_NAME if self.legacy is not None else ROOT_NAME)

    @property
    def scenes(self) -> int:
        """Complete scenes the index lists."""
        return self._cumulative[-1]

    @property
    def variants_per_scene(self) -> int:
        return int(self.counts["variants_per_scene"])

    def table(self, info: ShardInfo) -> ShardTable:
        """The shard's decoded content, checked against the root (IndexFileError); the last few are cached."""
        if self.legacy is not None:
            return self.legacy[info.first]
        if info not in self._tables:
            self._tables[info] = decode_shard(read_shard_bytes(self.root, info), info.first, info.stop)
            while len(self._tables) > _CACHED_SHARDS:
                self._tables.popitem(last=False)
        self._tables.move_to_end(info)
        return self._tables[info]

    def scene_at(self, position: int) -> int:
        """The scene index of the ``position``-th complete scene (0-based, in index order)."""
        if not 0 <= position < self.scenes:
            raise IndexError(f"scene {position} out of range for {self.scenes} scenes")
        number = bisect.bisect_right(self._cumulative, position) - 1
        info, offset = self.shards[number], position - self._cumulative[number]
        if info.complete:
            return info.first + offset  # a complete range holds every index: no shard read
        return self._table_or_error(info).indices[offset]

    def shard_of(self, index: int) -> ShardInfo | None:
        number = bisect.bisect_right(self._firsts, index) - 1
        if number >= 0 and index < self.shards[number].stop:
            return self.shards[number]
        return None

    def entry(self, index: int) -> dict | None:
        """Scene ``index``'s record (reads one shard), or None when the index does not list it."""
        info = self.shard_of(index)
        if info is None:
            return None
        if self.legacy is not None or info in self._tables:
            table = self._table_or_error(info)
        else:
            try:
                table = read_block(self.root / info.file, info.first, info.stop, index)
            except IndexFileError as exc:
                raise UserError(f"{self.root / info.file} {exc}; run datagen verify {self.root}, then "
                                "rerun datagen build with the same arguments to rewrite it") from None
        position = table.position(index)
        return None if position is None else table.entry(position)

    def _table_or_error(self, info: ShardInfo) -> ShardTable:
        try:
            return self.table(info)
        except IndexFileError as exc:
            raise UserError(f"{self.root / info.file} {exc}; run datagen verify {self.root}, then "
                            "rerun datagen build with the same arguments to rewrite it") from None


def open_index(root: str | os.PathLike) -> DatasetIndex:
    """Open ``root``'s index (``index.json``, or a version-1 ``manifest.json``); reads the root only."""
    root = Path(root)
    path = root / ROOT_NAME
    if not path.is_file():
        if (root / LEGACY_MANIFEST_NAME).is_file():
            return _open_legacy(root)
        raise UserError(f"{path} not found: the build is unfinished or this is not a dataset; "
                        "rerun datagen build to complete it (or datagen merge after a sharded build)")
    document = read_json(path, "dataset index")
    try:
        if document.get("format") != ROOT_FORMAT or document.get("version") != INDEX_VERSION:
            raise IndexFileError(f"is not a version-{INDEX_VERSION} bokeh-datagen index")
        size, counts = document.get("scenes_per_shard"), document.get("counts")
        if (type(size) is not int or size < 1 or not isinstance(counts, dict)
                or type(counts.get("scenes_requested")) is not int or type(counts.get("variants_per_scene")) is not int
                or not isinstance(document.get("identity"), dict) or not isinstance(document.get("shards"), list)
                or not isinstance(document.get("failures", []), list)
                or not all(isinstance(failure, dict) and type(failure.get("index")) is int
                           for failure in document.get("failures", []))):
            raise IndexFileError("lacks its identity, scenes_per_shard, counts, shard list or failures")
        shards = check_shard_list(document["shards"], size, counts["scenes_requested"])
    except IndexFileError as exc:
        raise UserError(f"{path} {exc}; it is corrupt: rerun datagen build with the same arguments "
                        "(or datagen merge) to rewrite it") from None
    return DatasetIndex(root, document, shards)


def _open_legacy(root: Path) -> DatasetIndex:
    """A version-1 dataset: the whole ``manifest.json`` becomes one in-memory shard."""
    path = root / LEGACY_MANIFEST_NAME
    document = read_json(path, "manifest")
    scenes, listed = document.get("scenes"), document.get("files")
    if (document.get("format") != FORMAT or not isinstance(listed, dict) or not isinstance(scenes, list)
            or not all(isinstance(s, dict) and type(s.get("index")) is int for s in scenes)):
        raise UserError(f"{path} is not a bokeh-datagen manifest")
    records = {scene["index"]: {"index": scene["index"], "dir": scene.get("dir"), "files": {}}
               for scene in scenes}
    by_dir = {record["dir"]: record for record in records.values()}
    strays = []
    for relative, entry in listed.items():
        folder, _, name = str(relative).partition("/")
        if folder in by_dir and isinstance(entry, dict):
            by_dir[folder]["files"][name] = entry
        else:
            strays.append(relative)
    stop = max(records, default=-1) + 1
    try:
        table = decode_shard(encode_shard(0, max(stop, 1), list(records.values())), 0, max(stop, 1))
    except (IndexFileError, TypeError) as exc:
        raise UserError(f"{path} {exc}; it is corrupt (or was edited): rebuild the dataset") from None
    if strays:
        raise UserError(f"{path} lists {strays[0]!r}, which is not a file of a listed scene; it is "
                        "corrupt (or was edited): rebuild the dataset")
    counts = document.get("counts", {})
    files = sum(len(record["files"]) for record in records.values())
    info = ShardInfo(0, max(stop, 1), len(records), files, "0" * 64, 0)
    opened = {"identity": {key: value for key, value in document.items()
                           if key not in ("counts", "scenes", "files", "failures")},
              "scenes_per_shard": max(stop, 1),
              "counts": {"scenes": len(records), "scenes_requested": stop,
                         "variants_per_scene": int(counts.get("variants_per_scene", 0)), "files": files},
              "failures": [failure for failure in document.get("failures", []) if isinstance(failure, dict)]
              if isinstance(document.get("failures"), list) else []}
    return DatasetIndex(root, opened, [info] if records else [], legacy={0: table})
