"""The packed copy of a dataset (``datagen pack DIR``): the format and its reader.

OpenEXR decodes every channel of a file it opens (ZIP, 25 channels per
sample), and the ARNet / IUNet levels are then resampled from full
resolution: tens of CPU ms per item. The packed copy stores each level of
``datagen.dataset.levels`` once, uncompressed, as ``.npy`` files a loader
memory-maps, so an item costs a few page-cache reads of its crop::

    DATASET/packed/pack.json                              written last
    DATASET/packed/scene_000123/record.json               that scene is packed
    DATASET/packed/scene_000123/variant_00/arnet_0/image.npy
                                                 .../defocus.npy ...
    DATASET/packed/scene_000123/variant_00/iunet_1/bokeh_coarse.npy ...

Level folders are ``NETWORK_LEVEL`` (ARNet has level 0 only; IUNet's steps
are 0 .. n-1, coarse to fine). Each holds the arrays of
``levels.FIELDS[network]`` in channels-first layout (C x h x w, the layout
of a torch tensor, so a crop is a copy of a few row bands): colours, error map and fusion mask as float16
(display values in [0, 1]; HALF is how the EXR stores colour too), defocus
maps as float32 (px at that level; HALF is too coarse for defocus).
``defocus_corrupted`` is C x h x w (C = the scene's stored corrupted copies,
0 allowed).

``pack.json`` ties the copy to its dataset: ``index_sha256`` is the
sha256 of the dataset's root index file (``index.json``, which holds every
index shard's checksum; ``manifest.json`` for a version-1 dataset), each
sample lists the index's checksums of the EXR files it was made from
(``sources``), its
lens, adaptive scale and level sizes, ``resampling`` names how the levels
were resampled (``targets.Resampling``), and ``files`` holds the sha256 and
size of every ``.npy``. A pack whose index hash differs from the
dataset's is stale: ``open_pack`` refuses it (rerun ``datagen pack``).
The writer is ``datagen.pipeline.pack``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from datagen.dataset.index import file_sha256, open_index, read_json
from datagen.errors import UserError

FORMAT = "bokeh-datagen-pack"
VERSION = 1
PACK_DIR = "packed"
PACK_NAME = "pack.json"
SCENE_RECORD = "record.json"
#: Channels per level array (``defocus_corrupted`` has one per stored corrupted disparity).
CHANNELS = {"image": 3, "bokeh": 3, "bokeh_coarse": 3, "error_map": 1, "fusion_mask": 1, "defocus": 1}
#: Stored dtype per level array (float16 for bounded display values, float32 for pixels of defocus).
DTYPES = {"image": np.float16, "bokeh": np.float16, "bokeh_coarse": np.float16, "error_map": np.float16,
          "fusion_mask": np.float16, "defocus": np.float32, "defocus_corrupted": np.float32}


def index_digest(root: str | os.PathLike) -> str:
    """sha256 of the dataset's root index file (what a pack is tied to)."""
    return file_sha256(open_index(root).path)


def level_dir(scene_dir: str, variant: int, network: str, level: int) -> str:
    """Folder of one level, relative to the pack folder."""
    return f"{scene_dir}/variant_{variant:02d}/{network}_{level}"


class Pack:
    """An opened packed copy: ``samples`` (the pack.json entries, in dataset order) and
    ``level(...)``, a reader of one level's arrays."""

    def __init__(self, folder: Path, samples: list[dict]):
        self.folder = folder
        self.samples = samples

    def level(self, sample: int, network: str, level: int) -> PackedLevel:
        entry = self.samples[sample]
        return PackedLevel(self.folder / level_dir(entry["dir"], entry["variant"], network, level),
                           entry["levels"][network][level], entry["corrupted"])


class PackedLevel:
    """One level's ``.npy`` files, read by windows.

    ``window`` reads the rows of a window with one ``preadv`` per channel
    (the array's data is the file's last ``nbytes`` bytes: an uncompressed
    C-order ``.npy``), not a memory map: mapping a file costs more than
    reading a 256-row band of it, and open maps would hold a descriptor each.
    """

    def __init__(self, folder: Path, sizes: dict, corrupted: int):
        self.folder, self.sizes, self.corrupted = folder, sizes, corrupted

    def shape(self, name: str) -> tuple[int, int, int]:
        """(channels, height, width) of array ``name`` (CHW, as stored)."""
        height, width = self.sizes["size"]
        channels = self.corrupted if name == "defocus_corrupted" else CHANNELS[name]
        return channels, height, width

    def window(self, name: str, rows: slice, cols: slice, channels: slice = slice(None)) -> np.ndarray:
        """``array[channels, rows, cols]`` (stored dtype), rows and columns clipped to the array."""
        count, height, width = self.shape(name)
        dtype = np.dtype(DTYPES[name])
        first, stop, _ = rows.indices(height)
        picked = range(count)[channels]
        band = np.empty((len(picked), max(stop - first, 0), width), dtype)
        descriptor = os.open(self.folder / f"{name}.npy", os.O_RDONLY)
        try:
            start = os.fstat(descriptor).st_size - count * height * width * dtype.itemsize
            for out, channel in zip(band, picked):
                offset = start + (channel * height + first) * width * dtype.itemsize
                if os.preadv(descriptor, [out], offset) != out.nbytes:
                    raise UserError(f"{self.folder / name}.npy is truncated; run datagen pack --check")
        finally:
            os.close(descriptor)
        return np.ascontiguousarray(band[:, :, cols])


def pack_folder(root: str | os.PathLike) -> Path:
    return Path(root) / PACK_DIR


def has_pack(root: str | os.PathLike) -> bool:
    return (pack_folder(root) / PACK_NAME).is_file()


def open_pack(root: str | os.PathLike, resampling: str | None = None) -> Pack:
    """The dataset's packed copy; UserError if there is none, it is stale or unreadable, or
    (given ``resampling``) its levels were resampled otherwise."""
    folder = pack_folder(root)
    path = folder / PACK_NAME
    if not path.is_file():
        raise UserError(f"{root} has no packed copy ({path} not found); run datagen pack {root}")
    document = read_json(path, "pack index")
    if document.get("format") != FORMAT or document.get("version") != VERSION:
        raise UserError(f"{path} is not a version-{VERSION} {FORMAT} index; rerun datagen pack {root}")
    if document.get("index_sha256") != index_digest(root):
        raise UserError(f"{folder} was packed from another index than {root}'s (the dataset changed "
                        f"since); rerun datagen pack {root}")
    if resampling is not None and document.get("resampling") != resampling:
        raise UserError(f"{folder} was packed with resampling {document.get('resampling')!r}, not "
                        f"{resampling!r}; rerun datagen pack {root} --resampling {resampling}, or read "
                        "the EXR stacks (source='exr')")
    return Pack(folder, document["samples"])


def verify_pack(root: str | os.PathLike) -> list[str]:
    """Problems of the packed copy, one line each (empty when every file matches pack.json)."""
    pack = open_pack(root)
    problems = []
    files = read_json(pack.folder / PACK_NAME, "pack index")["files"]
    for relative, entry in sorted(files.items()):
        path = pack.folder / relative
        if not path.is_file():
            problems.append(f"{relative}: missing")
        elif path.stat().st_size != entry["bytes"] or file_sha256(path) != entry["sha256"]:
            problems.append(f"{relative}: corrupt (size or sha256 differs from {PACK_NAME})")
    return problems
