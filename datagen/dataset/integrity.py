"""Checking a dataset against its index (``datagen verify DATASET``), one shard at a time.

The root must agree with the dataset identity and cover every scene range
[0, N); each shard file must have the size and sha256 the root records and
hold what its range must (``datagen.dataset.index.decode_shard``: scene
folders follow from their index and file names are plain names, so
nothing outside the dataset is ever read, nor followed through a symbolic
link). Then, for every scene the shard
lists: it holds its sidecar, scene stack and one stack per variant, and
every file exists (else *missing*), has the recorded size (shorter:
*truncated*) and sha256 (else *corrupt*), and opens (EXR stacks are read
whole and must hold only finite values; sidecars must parse). A scene the
build recorded as failed, and a scene of a range the index does not list,
is reported missing.

Shards are read one by one and dropped, so memory stays that of one shard.
``shard=K`` checks index shard K only; ``sample=N`` N scenes drawn at random
(each shard they fall in is read once); ``files=False`` checks only the
index itself.
"""
from __future__ import annotations

import json
import os
import random
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from datagen.dataset.index import IDENTITY_NAME, IndexFileError, file_sha256, open_index, shard_count, shard_range
from datagen.dataset.layout import SCENE_FILE, SIDECAR_NAME, scene_dir, variant_file
from datagen.errors import UserError
from datagen.io.exr import read_exr


@dataclass
class VerifyReport:
    root: str
    scenes: int = 0
    files: int = 0
    shards: int = 0
    problems: list = field(default_factory=list)
    bad_scenes: set = field(default_factory=set)
    scope: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems

    def verdict(self) -> str:
        scope = f" ({self.scope})" if self.scope else ""
        if self.ok:
            return (f"OK: {self.root}{scope}: {self.scenes} scenes, {self.files} files, {self.shards} index "
                    "shards, all checksums match")
        return (f"FAILED: {self.root}{scope}: {len(self.problems)} problems in {len(self.bad_scenes)} "
                f"scenes (or dataset files); rerun datagen build with the same arguments and --rescan to rebuild them")


def verify_dataset(root: str | os.PathLike, shard: int | None = None, sample: int | None = None,
                   seed: int = 0, files: bool = True) -> VerifyReport:
    """Check ``root``; raises UserError only when there is no readable index or a bad selection."""
    root = Path(root)
    index = open_index(root)
    report = VerifyReport(root=str(root))
    size, requested = index.scenes_per_shard, int(index.counts["scenes_requested"])
    infos = {info.first // size: info for info in index.shards}
    numbers = range(shard_count(requested, size))
    if shard is not None:
        if shard not in numbers:
            raise UserError(f"--shard {shard}: {root} has index shards 0 to {len(numbers) - 1} "
                            f"({size} scenes each)")
        numbers = [shard]
        report.scope = f"index shard {shard}, scenes {shard * size}-{shard_range(shard, size, requested)[1] - 1}"
    chosen = None
    if sample is not None:
        if sample < 1:
            raise UserError(f"--sample {sample}: sample at least 1 scene")
        listed = index.scenes
        positions = sorted(random.Random(seed).sample(range(listed), min(sample, listed)))
        chosen = {}
        for position in positions:
            scene = index.scene_at(position)
            chosen.setdefault(scene // size, set()).add(scene)
        numbers = sorted(chosen)
        report.scope = f"{len(positions)} scenes sampled with seed {seed}"
    if shard is None and sample is None:
        _check_identity(root, index, report)
        for failure in index.failures:
            where = scene_dir(failure["index"]) if type(failure.get("index")) is int else "?"
            _problem(report, where, f"{where}: missing, the build failed: {failure.get('error', '?')}")
    failed = {failure.get("index") for failure in index.failures}
    for number in numbers:
        first, stop = shard_range(number, size, requested)
        info = infos.get(number)
        if info is None:
            if chosen is None:
                _problem(report, f"scenes {first}-{stop - 1}",
                         f"scenes {first}-{stop - 1}: missing, the index lists no shard for them")
            continue
        report.shards += 1
        try:
            table = index.table(info)
        except IndexFileError as exc:
            _problem(report, info.file, f"{info.file}: {exc}")
            continue
        unlisted = sorted(set(range(first, stop)) - set(table.indices) - failed) if chosen is None else []
        if unlisted:
            _problem(report, f"scenes {first}-{stop - 1}",
                     f"{info.file}: {len(unlisted)} scenes missing (not built yet), first {unlisted[0]}")
        if not files and chosen is None and table.lists_every(_scene_files(index.variants_per_scene)):
            # The index alone, and every scene has its files: count by columns, not per scene.
            report.scenes += len(table.indices)
            report.files += table.file_count
            continue
        for position, scene in enumerate(table.indices):
            if chosen is not None and scene not in chosen[number]:
                continue
            report.scenes += 1
            _check_scene(root, table.entry(position), index.variants_per_scene, files, report)
    return report


def _scene_files(variants: int) -> list[str]:
    """The files every complete scene lists: its scene stack, sidecar and one stack per variant."""
    return [SCENE_FILE, SIDECAR_NAME] + [variant_file(v) for v in range(variants)]


def _check_scene(root: Path, entry: dict, variants: int, files: bool, report: VerifyReport) -> None:
    folder = entry["dir"]
    inside = root.resolve()
    for name in _scene_files(variants):
        if name not in entry["files"]:
            _problem(report, folder, f"{folder}/{name}: not in the index")
    for name, recorded in sorted(entry["files"].items()):
        report.files += 1
        if files:
            path = root / folder / name
            # Names are plain and folders scene_NNNNNN, but a symbolic link could still lead out.
            problem = ("points outside the dataset (a symbolic link); not read"
                       if path.exists() and not path.resolve().is_relative_to(inside) else _check_file(path, recorded))
            if problem:
                _problem(report, folder, f"{folder}/{name}: {problem}")


def _check_identity(root, index, report):
    try:
        identity = json.loads((root / IDENTITY_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        _problem(report, "dataset", f"{IDENTITY_NAME}: missing or unreadable ({exc})")
        return
    for key in ("seed", "recipe"):
        if not isinstance(identity, dict) or identity.get(key) != index.identity.get(key):
            _problem(report, "dataset", f"{IDENTITY_NAME} and {index.path.name} disagree on the {key}")


def _check_file(path: Path, entry: dict) -> str | None:
    if not path.is_file():
        return "missing"
    size = path.stat().st_size
    if size < entry.get("bytes", 0):
        return f"truncated ({size} of {entry['bytes']} bytes)"
    if size != entry.get("bytes") or file_sha256(path) != entry.get("sha256"):
        return "corrupt (sha256 differs from the index)"
    try:
        if path.suffix == ".exr":
            channels, _ = read_exr(path)
            bad = [name for name, array in channels.items()
                   if array.dtype.kind == "f" and not np.all(np.isfinite(array))]
            if bad:
                return f"holds NaN or infinite values in {', '.join(bad)}"
        elif path.suffix == ".json":
            json.loads(path.read_text(encoding="utf-8"))
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises bare RuntimeError on bad files
        return f"does not open ({type(exc).__name__}: {exc})"
    return None


def _problem(report, scene, line):
    report.problems.append(line)
    report.bad_scenes.add(scene)
