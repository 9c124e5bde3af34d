"""Write a dataset's packed copy (``datagen pack DIR``; format: ``datagen.dataset.pack``).

Per scene: read each variant once from its EXR stacks, derive every ARNet
and IUNet level with ``datagen.dataset.levels.compute_level`` (the function
the EXR path of the loader uses per item, so both paths give the same
numbers up to the float16 storage of colours), write each array as an
uncompressed ``.npy`` under a temporary name and rename it, then write the
scene's ``record.json``. ``pack.json`` is written last over every scene.

Resumable: ``pack.json`` is deleted first (a half-rewritten pack is never
valid), and a scene whose ``record.json`` lists the same source checksums
as the dataset's index is kept as it is. Scenes are independent, so ``workers``
processes pack them in parallel.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.dataset.layout import SCENE_FILE, variant_file
from datagen.dataset.levels import FIELDS, INPUTS, NETWORKS, channels_first, compute_level, level_sizes
from datagen.dataset.loader import BokehDataset
from datagen.dataset.pack import (DTYPES, FORMAT, PACK_NAME, SCENE_RECORD, VERSION, level_dir,
                                  index_digest, pack_folder)
from datagen.dataset.index import dumps
from datagen.dataset import targets
from datagen.errors import UserError
from datagen.io.atomic import make_output_folder, remove_temporaries, write_bytes_atomic, write_text_atomic


@dataclass(frozen=True)
class PackSummary:
    folder: Path
    scenes: int
    packed: int        # scenes written by this run (the rest were already packed)
    samples: int
    files: int
    bytes: int


def pack_dataset(root: str | os.PathLike, workers: int = 1, progress=lambda done, total: None,
                 resampling: targets.Resampling = "bilinear") -> PackSummary:
    """Write (or complete) ``root``'s packed copy with levels resampled by ``resampling``."""
    if workers < 1:
        raise UserError(f"--workers {workers}: use 1 or more processes")
    if resampling not in targets.RESAMPLINGS:
        raise UserError(f"--resampling {resampling}: use one of {', '.join(targets.RESAMPLINGS)}")
    dataset = BokehDataset(root, with_targets=False)
    folder = make_output_folder(pack_folder(root), flag="DATASET")
    (folder / PACK_NAME).unlink(missing_ok=True)
    remove_temporaries(folder)
    positions = range(dataset.index.scenes)
    todo = [p for p in positions if not _is_packed(folder, dataset, p, resampling)]
    progress(len(positions) - len(todo), len(positions))
    if workers == 1 or len(todo) <= 1:
        for done, position in enumerate(todo, len(positions) - len(todo) + 1):
            _pack_scene(str(root), position, resampling)
            progress(done, len(positions))
    else:
        with ProcessPoolExecutor(workers) as pool:
            for done, _ in enumerate(pool.map(_pack_scene, [str(root)] * len(todo), todo,
                                              [resampling] * len(todo)),
                                     len(positions) - len(todo) + 1):
                progress(done, len(positions))
    samples, files = [], {}
    for position in positions:
        record = json.loads((folder / dataset.scene_folder(position) / SCENE_RECORD).read_text(encoding="utf-8"))
        samples.extend(record["samples"])
        files.update({f"{dataset.scene_folder(position)}/{name}": entry for name, entry in record["files"].items()})
    document = {"format": FORMAT, "version": VERSION, "index_sha256": index_digest(root),
                "resampling": resampling,
                "counts": {"scenes": len(positions), "samples": len(samples), "files": len(files)},
                "samples": samples, "files": files}
    write_text_atomic(folder / PACK_NAME, dumps(document))
    return PackSummary(folder, len(positions), len(todo), len(samples), len(files),
                       sum(entry["bytes"] for entry in files.values()))


def _sources(dataset: BokehDataset, position: int, variant: int) -> dict:
    listed = dataset.index.entry(dataset.index.scene_at(position))["files"]
    return {name: listed[name]["sha256"] for name in (SCENE_FILE, variant_file(variant))}


def _is_packed(folder: Path, dataset: BokehDataset, position: int, resampling: str) -> bool:
    path = folder / dataset.scene_folder(position) / SCENE_RECORD
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    wanted = [_sources(dataset, position, v) for v in range(dataset.variants_per_scene)]
    return (record.get("resampling") == resampling
            and [sample.get("sources") for sample in record.get("samples", [])] == wanted)


def _pack_scene(root: str, position: int, resampling: str) -> None:
    dataset = BokehDataset(root, with_targets=False)
    folder = pack_folder(root)
    scene = dataset.scene_folder(position)
    samples, files = [], {}
    for variant in range(dataset.variants_per_scene):
        index = position * dataset.variants_per_scene + variant
        sample = dataset.read(index, {*INPUTS["arnet"], *INPUTS["iunet"], "disparity_corrupted"})
        scale = targets.adaptive_scale(sample["defocus"])
        shape = sample["defocus"].shape
        entry = {"scene_index": sample["scene_index"], "dir": scene, "variant": variant,
                 "lens": sample["lens"], "gamma": sample["gamma"], "scale": scale,
                 "size": [shape[0], shape[1]], "sources": _sources(dataset, position, variant),
                 "corrupted": int(len(sample["disparity_corrupted"])), "levels": {}}
        for network in NETWORKS:
            levels = level_sizes(network, scale, shape)
            entry["levels"][network] = [{"ratio": sizes["ratio"], "size": list(sizes["size"])} for sizes in levels]
            for level in range(len(levels)):
                arrays = compute_level(sample, network, level, resampling=resampling)
                relative = level_dir(scene, variant, network, level)
                for name in FIELDS[network]:
                    data = _npy_bytes(channels_first(name, arrays[name]).astype(DTYPES[name]))
                    write_bytes_atomic(folder / relative / f"{name}.npy", data)
                    files[f"{relative.split('/', 1)[1]}/{name}.npy"] = {
                        "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        samples.append(entry)
    write_text_atomic(folder / scene / SCENE_RECORD,
                      dumps({"resampling": resampling, "samples": samples, "files": files}))


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()
