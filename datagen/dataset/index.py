"""The dataset's index: identity first, then fixed-range shard files and a small root file.

Layout (docs/dataset-format.md)::

    DATASET/dataset.json                           identity, written before any scene
    DATASET/index.json                             root: identity, counts, shard list (atomic)
    DATASET/index/scenes-000000000-000010000.shard scenes [0, 10000), written once, when complete
    DATASET/index/scenes-000010000-000020000.partial.shard   a range with failed scenes
    DATASET/index/job-3-of-16.json                 a ``--shard 3/16`` job's record (merge input)

* ``dataset.json``: format version, master seed, the fully resolved recipe
  and ``index.scenes_per_shard`` (S). Written first, so that a rerun with
  another recipe or seed in the same folder is refused.
* A **shard file** covers the fixed scene-index range [k S, min((k+1) S, N)).
  It is written when every scene of the range is complete and is then never
  rewritten: a rerun produces the same bytes and leaves it alone. A range
  that still has failed scenes at the end of a run is written as a
  ``.partial.shard`` file listing the complete ones; it is replaced by the
  complete file once the range completes. A shard file (index version 2)
  is one JSON header line (range, scene count, file names, row size)
  followed by one fixed-size little-endian binary row per scene, in
  index order: the scene index (int64), then for each file name of the
  header, in order, a listed flag (uint8), the size (int64) and the raw
  sha256 (32 bytes), see ``encode_shard``. Decoding is ``numpy.frombuffer``
  plus a few vectorised checks, so merge, verify and a resume cost little
  more than the sha256 of the file (a 10^4-scene shard decodes in under
  1 ms, the JSON Lines of version 1 in over 100 ms: ``datagen bench
  index``); one scene's entry is one row, read at its offset. A scene's folder is not stored: it is
  ``scene_NNNNNN`` of its index.
* The **root** ``index.json``: the identity, S, the counts and one entry per
  shard file with its range, scene count, sha256 and size. About 200 bytes a
  shard: 10^7 scenes in 1000 shards give a root of about 0.2 MB. It is
  replaced atomically after shards complete and at the end of a run.

Everything is a function of (recipe, seed, scene index) only, so a
killed-and-resumed build, a sharded build merged and a one-worker build
write the same bytes. Per-scene ``timings.json`` files are not indexed.

Readers go through ``open_index``, which also opens the datasets of older
versions: a root of index version 1, whose shards are JSON Lines of
columnar blocks (``datagen.dataset.index_json_lines``), and the single
``manifest.json`` of dataset format version 1. ``datagen migrate-index``
converts both. Nothing here imports the pipeline; it writes the index
(``datagen.pipeline.output``).
"""
from __future__ import annotations

import bisect
import collections
import functools
import hashlib
import json
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
#: The index version written: binary row shards. Version 1 (JSON Lines shards) is read too.
INDEX_VERSION = 2
JSON_LINES_VERSION = 1
#: A shard file's name ends with its format's suffix (the root's version says which).
SHARD_SUFFIX = {JSON_LINES_VERSION: ".json", INDEX_VERSION: ".shard"}
#: The single manifest of format version 1 (read for compatibility, converted by migrate-index).
LEGACY_MANIFEST_NAME = "manifest.json"
#: Scenes per index shard unless the dataset says otherwise (``datagen build --index-shard-size``).
DEFAULT_SCENES_PER_SHARD = 10_000
#: A data file's name inside its scene folder: no separators, no leading dot (stays in the folder).
_FILE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_INT, _STR, _SHA256_LENGTH = {int}, {str}, {64}
#: Longest shard header line read (a version-1 header of a 10^6-scene shard is ~30 kB).
HEADER_LIMIT = 1 << 20
#: Shards a reader keeps decoded (a DataLoader worker reading scenes in random order re-reads others).
_CACHED_SHARDS = 4
#: The keys of one file's entry, and the only ones a shard stores.
ENTRY_KEYS = frozenset({"sha256", "bytes"})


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
    """Canonical JSON without whitespace, for the shard headers (and version-1 shard lines)."""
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


def shard_file(first: int, stop: int, complete: bool, version: int = INDEX_VERSION) -> str:
    """The shard file's path relative to the dataset, from its range: names are never free text."""
    return f"{INDEX_FOLDER}/scenes-{first:09d}-{stop:09d}{'' if complete else '.partial'}{SHARD_SUFFIX[version]}"


def job_file(index: int, count: int) -> str:
    return f"{INDEX_FOLDER}/job-{index}-of-{count}.json"


# -- one shard's content ---------------------------------------------------

def row_dtype(names) -> np.dtype:
    """The packed little-endian row of a shard listing files ``names`` (in this order).

    ``index`` int64, then per name: ``NAME:listed`` uint8 (1 when the scene
    lists the file), ``NAME:bytes`` int64 and ``NAME:sha256`` 32 raw bytes
    (both 0 when not listed). File names hold no colon, so fields never clash.
    """
    fields = [("index", "<i8")]
    for name in names:
        fields += [(f"{name}:listed", "u1"), (f"{name}:bytes", "<i8"), (f"{name}:sha256", "u1", (32,))]
    return np.dtype(fields)


@dataclass(frozen=True, eq=False)
class ShardTable:
    """Decoded, validated scenes of a shard (or one row of it): a structured array sorted by index."""

    first: int
    stop: int
    names: tuple
    rows: np.ndarray  # row_dtype(names)

    @functools.cached_property
    def indices(self) -> list:
        return self.rows["index"].tolist()

    def position(self, index: int) -> int | None:
        position = bisect.bisect_left(self.indices, index)
        return position if position < len(self.indices) and self.indices[position] == index else None

    def entry(self, position: int) -> dict:
        """Scene ``position``'s record: ``{"index", "dir", "files": {name: {"sha256", "bytes"}}}``."""
        row = self.rows[position]
        index = int(row["index"])
        files = {name: {"sha256": row[f"{name}:sha256"].tobytes().hex(), "bytes": int(row[f"{name}:bytes"])}
                 for name in self.names if row[f"{name}:listed"]}
        return {"index": index, "dir": scene_dir(index), "files": files}

    @property
    def covers_range(self) -> bool:
        """True when every scene of [first, stop) is listed (indices are increasing inside it)."""
        return len(self.rows) == self.stop - self.first

    @property
    def file_count(self) -> int:
        """Files listed over all scenes."""
        return sum(int(np.count_nonzero(self.rows[f"{name}:listed"])) for name in self.names)

    def lists_every(self, names) -> bool:
        """True when every scene lists every file of ``names``."""
        return all(name in self.names and bool(np.all(self.rows[f"{name}:listed"])) for name in names)


def _checked(first: int, stop: int, names: tuple, rows: np.ndarray) -> ShardTable:
    """``rows`` as a ShardTable once they hold what a shard of [first, stop) may (IndexFileError).

    Checked: indices strictly increasing inside the range, listed flags 0 or
    1, sizes non-negative, and no size or sha256 for a file a scene does not
    list (one content, one byte string). Digests are raw bytes: always 64
    hex digits.
    """
    index = rows["index"]
    if len(index) and (index[0] < first or index[-1] >= stop or bool(np.any(index[1:] <= index[:-1]))):
        raise IndexFileError(f"lists scene indices outside [{first}, {stop}), out of order or twice")
    for name in names:
        listed, sizes, digests = rows[f"{name}:listed"], rows[f"{name}:bytes"], rows[f"{name}:sha256"]
        if bool(np.any(listed > 1)):
            raise IndexFileError(f"has a {name} listed flag that is neither 0 nor 1")
        if bool(np.any(sizes < 0)):
            raise IndexFileError(f"has a {name} size that is not a non-negative integer")
        absent = listed == 0
        if bool(absent.any()) and (bool(np.any(sizes[absent])) or bool(np.any(digests[absent]))):
            raise IndexFileError(f"has a size or sha256 of {name} for a scene that does not list it")
    return ShardTable(first, stop, tuple(names), rows)


def shard_table(first: int, stop: int, records: list[dict]) -> ShardTable:
    """The validated table of ``records`` (``build_scene``'s ``{"index", "dir", "files"}``, any order).

    The records are transposed into columns for ``columns_table``, which
    checks them; each file's entry must be exactly ``{"sha256", "bytes"}``.
    """
    if not all(isinstance(record, dict) and type(record.get("index")) is int for record in records):
        raise IndexFileError("has a scene index that is not an integer")
    records = sorted(records, key=lambda record: record["index"])
    if not all(isinstance(record.get("files"), dict) for record in records):
        raise IndexFileError("lacks the files of a scene")
    files = {}
    for name in {name for record in records for name in record["files"]}:
        entries = [record["files"].get(name) for record in records]
        if not all(entry is None or (isinstance(entry, dict) and entry.keys() == ENTRY_KEYS) for entry in entries):
            raise IndexFileError(f"lists {name} without exactly its sha256 and size")
        files[name] = {key: [None if entry is None else entry[key] for entry in entries] for key in ENTRY_KEYS}
    return columns_table(first, stop, [record["index"] for record in records],
                         [record.get("dir") for record in records], files)


def columns_table(first: int, stop: int, indices: list, dirs: list, files: dict) -> ShardTable:
    """The validated table of scenes given as columns: ``files`` maps a file name to ``{"sha256":
    [...], "bytes": [...]}``, each as long as ``indices``, None where a scene does not list the file.

    Raises IndexFileError unless each index is an integer in [first, stop),
    increasing, each ``dir`` is ``scene_dir(index)`` (a scene's folder is
    never free text, so nothing outside the dataset is ever named), file
    names have no separators, and each listed file has both a sha256 of 64
    lower-case hex digits and a non-negative integer size. A name that no
    scene lists is left out (one content, one byte string).
    """
    if not set(map(type, indices)) <= _INT:
        raise IndexFileError("has a scene index that is not an integer")
    if indices and (indices[0] < first or indices[-1] >= stop or any(a >= b for a, b in zip(indices, indices[1:]))):
        raise IndexFileError(f"lists scene indices outside [{first}, {stop}), out of order or twice")
    if dirs != [scene_dir(index) for index in indices]:
        bad = next(folder for folder, index in zip(dirs, indices) if folder != scene_dir(index))
        raise IndexFileError(f"names a scene folder {bad!r} that is not scene_NNNNNN of its index")
    listed_files = {}
    for name in sorted(files, key=str):
        if not isinstance(name, str) or not _FILE_NAME.match(name):
            raise IndexFileError(f"names a file {name!r} that is not a plain file name")
        columns = files[name]
        if not isinstance(columns, dict) or not set(columns) <= ENTRY_KEYS or not all(
                isinstance(column, list) and len(column) == len(indices) for column in columns.values()):
            raise IndexFileError(f"has {name} columns other than a sha256 and a size per scene")
        digests, sizes = columns.get("sha256", [None] * len(indices)), columns.get("bytes", [None] * len(indices))
        listed = [digest is not None for digest in digests]
        if listed != [size is not None for size in sizes]:
            raise IndexFileError(f"lists {name} without exactly its sha256 and size")
        if any(listed):
            listed_files[name] = (listed, [d for d in digests if d is not None], [b for b in sizes if b is not None])
    rows = np.zeros(len(indices), row_dtype(listed_files))
    rows["index"] = indices
    for name, (listed, digests, sizes) in listed_files.items():
        if not set(map(type, sizes)) <= _INT or min(sizes) < 0:
            raise IndexFileError(f"has a {name} size that is not a non-negative integer")
        joined = "".join(digests) if set(map(type, digests)) <= _STR else ""
        if not set(map(len, digests)) <= _SHA256_LENGTH or not _is_lower_hex(joined) \
                or len(joined) != 64 * len(digests):
            raise IndexFileError(f"has a {name} sha256 that is not 64 hex digits")
        mask = np.array(listed, bool)
        rows[f"{name}:listed"] = mask
        rows[f"{name}:bytes"][mask] = sizes
        rows[f"{name}:sha256"][mask] = np.frombuffer(bytes.fromhex(joined), np.uint8).reshape(-1, 32)
    return ShardTable(first, stop, tuple(listed_files), rows)


def _is_lower_hex(text: str) -> bool:
    """True when ``text`` is lower-case hex digits only (``bytes.fromhex`` would skip spaces)."""
    try:
        return len(bytes.fromhex(text)) * 2 == len(text) and text == text.lower()
    except ValueError:
        return False


def encode_shard(first: int, stop: int, records: list[dict]) -> bytes:
    """The shard file (index version 2) of [first, stop) over ``records`` (any order; IndexFileError).

    The header line is canonical JSON ``{"files": [names, sorted], "first",
    "format", "row_bytes", "scenes", "stop", "version": 2}``; then
    ``scenes`` rows of ``row_dtype(files)``, in index order.
    """
    return encode_table(shard_table(first, stop, records))


def encode_table(table: ShardTable) -> bytes:
    """The shard file of a validated table (``encode_shard``)."""
    first, stop = table.first, table.stop
    header = {"format": SHARD_FORMAT, "version": INDEX_VERSION, "first": first, "stop": stop,
              "scenes": len(table.rows), "files": list(table.names), "row_bytes": table.rows.dtype.itemsize}
    return compact_dumps(header).encode("utf-8") + table.rows.tobytes()


def load_json(data: bytes, what: str):
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise IndexFileError(f"has a {what} that is not JSON ({exc})") from None


def _header(line: bytes, first: int, stop: int) -> tuple[tuple, int, np.dtype]:
    """(file names, scene count, row dtype) of a version-2 shard header for [first, stop)."""
    header = load_json(line, "header")
    if not isinstance(header, dict) or header.get("format") != SHARD_FORMAT \
            or header.get("version") != INDEX_VERSION:
        raise IndexFileError(f"is not a version-{INDEX_VERSION} bokeh-datagen index shard")
    if (header.get("first"), header.get("stop")) != (first, stop):
        raise IndexFileError(f"covers [{header.get('first')}, {header.get('stop')}), not [{first}, {stop})")
    names, scenes = header.get("files"), header.get("scenes")
    if not isinstance(names, list) or not all(isinstance(name, str) and _FILE_NAME.match(name) for name in names):
        bad = next((name for name in names if not isinstance(name, str) or not _FILE_NAME.match(name)), names) \
            if isinstance(names, list) else names
        raise IndexFileError(f"names a file {bad!r} that is not a plain file name")
    if names != sorted(set(names)):
        raise IndexFileError("lists its file names out of order or twice")
    if type(scenes) is not int or not 0 <= scenes <= stop - first:
        raise IndexFileError(f"has a scene count {scenes!r} outside 0 to {stop - first}")
    dtype = row_dtype(names)
    if header.get("row_bytes") != dtype.itemsize:
        raise IndexFileError(f"has rows of {header.get('row_bytes')!r} bytes, not the {dtype.itemsize} "
                             f"of its {len(names)} files")
    return tuple(names), scenes, dtype


def decode_shard(data: bytes, first: int, stop: int) -> ShardTable:
    """Decode and validate a whole version-2 shard file for the range [first, stop); IndexFileError."""
    end = data.find(b"\n", 0, HEADER_LIMIT) + 1
    if not end:
        raise IndexFileError("has no header line")
    names, scenes, dtype = _header(data[:end], first, stop)
    if len(data) != end + scenes * dtype.itemsize:
        raise IndexFileError(f"holds {len(data)} bytes, not the {end + scenes * dtype.itemsize} its header "
                             "makes (truncated or extended)")
    return _checked(first, stop, names, np.frombuffer(data, dtype, count=scenes, offset=end))


def read_entry(path: Path, first: int, stop: int, index: int) -> dict | None:
    """Scene ``index``'s record from version-2 shard file ``path`` ([first, stop)), or None.

    Reads the header and one row (a complete range holds scene i in row
    i - first; a partial one is bisected, a row per step), not the whole
    file, so it does not check the file's sha256 against the root:
    ``datagen verify`` does.
    """
    try:
        with open(path, "rb") as handle:
            line = handle.readline(HEADER_LIMIT)
            names, scenes, dtype = _header(line, first, stop)
            if os.fstat(handle.fileno()).st_size != len(line) + scenes * dtype.itemsize:
                raise IndexFileError("holds another number of bytes than its header makes (truncated or extended)")

            def row(position: int) -> np.ndarray:
                handle.seek(len(line) + position * dtype.itemsize)
                return np.frombuffer(handle.read(dtype.itemsize), dtype)

            if scenes == stop - first:
                position = index - first
            else:  # the first row whose index is not below ``index``
                low, high = 0, scenes
                while low < high:
                    middle = (low + high) // 2
                    low, high = (middle + 1, high) if row(middle)["index"][0] < index else (low, middle)
                position = low
            if position >= scenes:
                return None
            table = _checked(first, stop, names, row(position))
    except OSError as exc:
        raise IndexFileError(f"cannot be read ({exc.strerror or exc})") from None
    if table.indices[0] != index:
        if scenes == stop - first:
            raise IndexFileError(f"does not hold scene {index} in its row {index - first}")
        return None
    return table.entry(0)


# -- the root --------------------------------------------------------------

@dataclass(frozen=True)
class ShardInfo:
    """A root's (or job record's) entry for one shard file; ``version`` is the index version of the
    root that lists it (it says the file's format and name)."""

    first: int
    stop: int
    scenes: int
    files: int
    sha256: str
    bytes: int
    version: int = INDEX_VERSION

    @property
    def complete(self) -> bool:
        return self.scenes == self.stop - self.first

    @property
    def file(self) -> str:
        return shard_file(self.first, self.stop, self.complete, self.version)

    def to_dict(self) -> dict:
        return {"first": self.first, "stop": self.stop, "scenes": self.scenes, "files": self.files,
                "sha256": self.sha256, "bytes": self.bytes}

    @classmethod
    def from_dict(cls, entry, version: int = INDEX_VERSION) -> "ShardInfo":
        """Raises IndexFileError unless ``entry`` is a well-formed shard entry."""
        fields = ("first", "stop", "scenes", "files", "bytes")
        if (not isinstance(entry, dict) or any(type(entry.get(key)) is not int or entry[key] < 0
                                               for key in fields)
                or not isinstance(entry.get("sha256"), str) or not _SHA256.match(entry["sha256"])
                or not 0 < entry["stop"] - entry["first"] or entry["scenes"] > entry["stop"] - entry["first"]):
            raise IndexFileError(f"has a malformed shard entry {str(entry)[:80]}")
        return cls(entry["first"], entry["stop"], entry["scenes"], entry["files"], entry["sha256"],
                   entry["bytes"], version)


def read_shard_bytes(root: Path, info: ShardInfo) -> bytes:
    """The shard file's bytes, checked against the size and sha256 recorded for it (IndexFileError).

    The size is checked from ``stat`` before anything is read, so a file
    that is not the recorded one is never read whole; so is the
    ``MANIFEST_BYTES`` limit, which bounds every index file.
    """
    path = root / info.file
    try:
        status = os.stat(path)
        if not stat.S_ISREG(status.st_mode):
            raise IndexFileError("is not a regular file")
        if status.st_size != info.bytes:
            raise IndexFileError(f"holds {status.st_size} bytes, not the {info.bytes} recorded for it")
        if info.bytes > limits.MANIFEST_BYTES.value:
            raise IndexFileError(f"holds {info.bytes} bytes, over the limit of {limits.MANIFEST_BYTES.value:.0f} "
                                 f"{limits.MANIFEST_BYTES.what} (raise {limits.MANIFEST_BYTES.variable})")
        with open(path, "rb") as handle:
            data = handle.read(info.bytes + 1)
    except OSError as exc:
        raise IndexFileError(f"cannot be read ({exc.strerror or exc})") from None
    if len(data) != info.bytes:
        raise IndexFileError(f"holds {len(data)} bytes, not the {info.bytes} recorded for it")
    if hashlib.sha256(data).hexdigest() != info.sha256:
        raise IndexFileError("does not match the sha256 recorded for it (corrupt)")
    return data


def decode_shard_file(data: bytes, info: ShardInfo) -> ShardTable:
    """Decode ``info``'s shard file in the format of its version (IndexFileError)."""
    if info.version == INDEX_VERSION:
        return decode_shard(data, info.first, info.stop)
    from datagen.dataset.index_json_lines import decode_json_lines_shard  # old datasets only

    return decode_json_lines_shard(data, info.first, info.stop)


def read_shard(root: Path, info: ShardInfo) -> ShardTable:
    """``info``'s shard file read, checked against its size and sha256 and decoded (IndexFileError)."""
    return decode_shard_file(read_shard_bytes(root, info), info)


def check_shard_list(shards: list, scenes_per_shard: int, scenes_requested: int,
                     version: int = INDEX_VERSION) -> list[ShardInfo]:
    """ShardInfo of each entry, checked to lie on the fixed ranges in order (IndexFileError)."""
    infos = [ShardInfo.from_dict(entry, version) for entry in shards]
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
        self.version = document.get("version", INDEX_VERSION)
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
            self._tables[info] = read_shard(self.root, info)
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
        """Scene ``index``'s record (reads one row of one shard), or None when the index does not list it."""
        info = self.shard_of(index)
        if info is None:
            return None
        if self.legacy is not None or info in self._tables or info.version != INDEX_VERSION:
            table = self._table_or_error(info)
            position = table.position(index)
            return None if position is None else table.entry(position)
        try:
            return read_entry(self.root / info.file, info.first, info.stop, index)
        except IndexFileError as exc:
            raise self._error(info, exc) from None

    def _table_or_error(self, info: ShardInfo) -> ShardTable:
        try:
            return self.table(info)
        except IndexFileError as exc:
            raise self._error(info, exc) from None

    def _error(self, info: ShardInfo, exc: IndexFileError) -> UserError:
        return UserError(f"{self.root / info.file} {exc}; run datagen verify {self.root}, then "
                         "rerun datagen build with the same arguments to rewrite it")


def open_index(root: str | os.PathLike) -> DatasetIndex:
    """Open ``root``'s index (``index.json`` of version 2 or 1, or a ``manifest.json``); reads the root only."""
    root = Path(root)
    path = root / ROOT_NAME
    if not path.is_file():
        if (root / LEGACY_MANIFEST_NAME).is_file():
            return _open_legacy(root)
        raise UserError(f"{path} not found: the build is unfinished or this is not a dataset; "
                        "rerun datagen build to complete it (or datagen merge after a sharded build)")
    document = read_json(path, "dataset index")
    try:
        version = document.get("version")
        if document.get("format") != ROOT_FORMAT or type(version) is not int or version not in SHARD_SUFFIX:
            raise IndexFileError(f"is not a bokeh-datagen index of version {JSON_LINES_VERSION} "
                                 f"or {INDEX_VERSION}")
        size, counts = document.get("scenes_per_shard"), document.get("counts")
        if (type(size) is not int or size < 1 or not isinstance(counts, dict)
                or type(counts.get("scenes_requested")) is not int or type(counts.get("variants_per_scene")) is not int
                or not isinstance(document.get("identity"), dict) or not isinstance(document.get("shards"), list)
                or not isinstance(document.get("failures", []), list)
                or not all(isinstance(failure, dict) and type(failure.get("index")) is int
                           for failure in document.get("failures", []))):
            raise IndexFileError("lacks its identity, scenes_per_shard, counts, shard list or failures")
        shards = check_shard_list(document["shards"], size, counts["scenes_requested"], version)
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
        table = shard_table(0, max(stop, 1), list(records.values()))
    except IndexFileError as exc:
        raise UserError(f"{path} {exc}; it is corrupt (or was edited): rebuild the dataset") from None
    if strays:
        raise UserError(f"{path} lists {strays[0]!r}, which is not a file of a listed scene; it is "
                        "corrupt (or was edited): rebuild the dataset")
    counts = document.get("counts", {})
    files = table.file_count
    info = ShardInfo(0, max(stop, 1), len(records), files, "0" * 64, 0)
    opened = {"identity": {key: value for key, value in document.items()
                           if key not in ("counts", "scenes", "files", "failures")},
              "scenes_per_shard": max(stop, 1),
              "counts": {"scenes": len(records), "scenes_requested": stop,
                         "variants_per_scene": int(counts.get("variants_per_scene", 0)), "files": files},
              "failures": [failure for failure in document.get("failures", []) if isinstance(failure, dict)]
              if isinstance(document.get("failures"), list) else []}
    return DatasetIndex(root, opened, [info] if records else [], legacy={0: table})
