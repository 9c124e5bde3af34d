"""Index version 1's shard files: JSON Lines of columnar blocks (read for compatibility).

Datasets written before index version 2 list their scenes in shard files
``index/scenes-F-S.json``: a header line ``{"format":
"bokeh-datagen-index-shard", "first", "stop", "block_scenes": 250,
"block_bytes": [...]}``, then one canonical-JSON line per block of 250
scene indices (fixed ranges from ``first``, empty blocks included), each
the records of its scenes transposed into columns. ``datagen.dataset.index``
reads them through ``decode_json_lines_shard`` (imported only for such a
dataset) into the same validated ``ShardTable`` as the binary shards;
``datagen migrate-index`` rewrites them in version 2.
"""
from __future__ import annotations

from datagen.dataset.index import (HEADER_LIMIT, SHARD_FORMAT, IndexFileError, ShardTable, columns_table,
                                   compact_dumps, load_json)

#: Scenes per block of a version-1 shard file.
BLOCK_SCENES = 250


def encode_json_lines_shard(first: int, stop: int, records: list[dict]) -> bytes:
    """A version-1 shard file: JSON Lines of columnar blocks (what versions before 2 wrote).

    Line 1 is the header ``{"format", "first", "stop", "block_scenes": B,
    "block_bytes": [...]}``; then one line per block of B scene indices,
    each ``{"first", "stop", "index": [...], "dir": [...], "files": {name:
    {key: [...]}}}``, null where a scene lacks a file. Written only to
    compare the formats (``datagen bench index``) and to make version-1
    datasets in tests.
    """
    records = sorted(records, key=lambda record: record["index"])
    blocks, position = [], 0
    for block_first in range(first, stop, BLOCK_SCENES):
        block_stop = min(block_first + BLOCK_SCENES, stop)
        end = position
        while end < len(records) and records[end]["index"] < block_stop:
            end += 1
        block = records[position:end]
        names = sorted({name for record in block for name in record["files"]})
        files = {name: {key: [record["files"].get(name, {}).get(key) for record in block]
                        for key in sorted({key for record in block for key in record["files"].get(name, {})})}
                 for name in names}
        blocks.append(compact_dumps({"first": block_first, "stop": block_stop,
                                     "index": [record["index"] for record in block],
                                     "dir": [record["dir"] for record in block], "files": files}).encode("utf-8"))
        position = end
    header = {"format": SHARD_FORMAT, "first": first, "stop": stop, "block_scenes": BLOCK_SCENES,
              "block_bytes": [len(block) for block in blocks]}
    return compact_dumps(header).encode("utf-8") + b"".join(blocks)


def decode_json_lines_shard(data: bytes, first: int, stop: int) -> ShardTable:
    """Decode and validate a whole version-1 shard file for [first, stop); raises IndexFileError."""
    end = data.find(b"\n", 0, HEADER_LIMIT) + 1
    header = load_json(data[:end], "header")
    if not isinstance(header, dict) or header.get("format") != SHARD_FORMAT or "version" in header:
        raise IndexFileError("is not a version-1 bokeh-datagen index shard")
    if (header.get("first"), header.get("stop")) != (first, stop):
        raise IndexFileError(f"covers [{header.get('first')}, {header.get('stop')}), not [{first}, {stop})")
    lengths = header.get("block_bytes")
    if (header.get("block_scenes") != BLOCK_SCENES or not isinstance(lengths, list)
            or len(lengths) != -(-(stop - first) // BLOCK_SCENES)
            or any(type(length) is not int or length < 2 for length in lengths)):
        raise IndexFileError(f"has a header without one byte length per block of {BLOCK_SCENES} scenes")
    if end + sum(lengths) != len(data):
        raise IndexFileError(f"holds {len(data)} bytes, not the {end + sum(lengths)} its header adds up to")
    indices, dirs, files, position = [], [], {}, end
    for number, length in enumerate(lengths):
        block_first = first + number * BLOCK_SCENES
        block = load_json(data[position:position + length], "block")
        position += length
        if not isinstance(block, dict) or (block.get("first"), block.get("stop")) != (
                block_first, min(block_first + BLOCK_SCENES, stop)):
            raise IndexFileError(f"has a block that does not cover [{block_first}, {block_first + BLOCK_SCENES})")
        block_indices, block_dirs, block_files = block.get("index"), block.get("dir"), block.get("files")
        if not isinstance(block_indices, list) or not isinstance(block_dirs, list) \
                or not isinstance(block_files, dict) or len(block_dirs) != len(block_indices) or not all(
                    isinstance(columns, dict) and all(isinstance(column, list) and len(column) == len(block_indices)
                                                      for column in columns.values())
                    for columns in block_files.values()):
            raise IndexFileError("has a block whose index, dir and files columns are not of one length")
        before = len(indices)
        indices.extend(block_indices)
        dirs.extend(block_dirs)
        for name, columns in block_files.items():
            merged = files.setdefault(name, {})
            for key, column in columns.items():
                merged_column = merged.setdefault(key, [])
                merged_column.extend([None] * (before - len(merged_column)))  # blocks that lack it
                merged_column.extend(column)
    for columns in files.values():
        for column in columns.values():
            column.extend([None] * (len(indices) - len(column)))
    return columns_table(first, stop, indices, dirs, files)
