"""Checking a finished dataset against its manifest (``datagen verify DATASET``).

For every file the manifest lists: it exists (else *missing*), has the
recorded size (shorter: *truncated*) and sha256 (else *corrupt*), and opens
(EXR stacks are read whole and must hold only finite values; sidecars must
parse). The manifest must agree with the dataset identity, a scene the
build recorded as failed is reported missing, and every scene must hold its
sidecar, scene stack and one stack per variant.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from datagen.dataset.layout import SCENE_FILE, SIDECAR_NAME, scene_dir, variant_file
from datagen.dataset.manifest import IDENTITY_NAME, file_sha256, read_manifest
from datagen.io.exr import read_exr


@dataclass
class VerifyReport:
    root: str
    scenes: int = 0
    files: int = 0
    problems: list = field(default_factory=list)
    bad_scenes: set = field(default_factory=set)

    @property
    def ok(self) -> bool:
        return not self.problems

    def verdict(self) -> str:
        if self.ok:
            return f"OK: {self.root}: {self.scenes} scenes, {self.files} files, all checksums match"
        return (f"FAILED: {self.root}: {len(self.problems)} problems in {len(self.bad_scenes)} "
                f"scenes (or dataset files); rerun datagen build with the same arguments to rebuild them")


def verify_dataset(root: str | os.PathLike) -> VerifyReport:
    """Check ``root``; raises UserError only when there is no readable manifest."""
    root = Path(root)
    manifest = read_manifest(root)
    report = VerifyReport(root=str(root), scenes=len(manifest.get("scenes", [])))
    _check_identity(root, manifest, report)
    listed = manifest["files"]
    for failure in manifest.get("failures", []):
        _problem(report, scene_dir(failure["index"]),
                 f"{scene_dir(failure['index'])}: missing, the build failed: {failure.get('error', '?')}")
    variants = int(manifest.get("counts", {}).get("variants_per_scene", 0))
    for scene in manifest.get("scenes", []):
        expected = [SCENE_FILE, SIDECAR_NAME] + [variant_file(v) for v in range(variants)]
        for name in expected:
            if f"{scene['dir']}/{name}" not in listed:
                _problem(report, scene["dir"], f"{scene['dir']}/{name}: not in the manifest")
    for relative, entry in sorted(listed.items()):
        report.files += 1
        problem = _check_file(root / relative, entry)
        if problem:
            _problem(report, relative.split("/")[0], f"{relative}: {problem}")
    return report


def _check_identity(root, manifest, report):
    try:
        identity = json.loads((root / IDENTITY_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        _problem(report, "dataset", f"{IDENTITY_NAME}: missing or unreadable ({exc})")
        return
    for key in ("seed", "recipe"):
        if identity.get(key) != manifest.get(key):
            _problem(report, "dataset", f"{IDENTITY_NAME} and manifest.json disagree on the {key}")


def _check_file(path: Path, entry: dict) -> str | None:
    if not path.is_file():
        return "missing"
    size = path.stat().st_size
    if size < entry["bytes"]:
        return f"truncated ({size} of {entry['bytes']} bytes)"
    if size != entry["bytes"] or file_sha256(path) != entry["sha256"]:
        return "corrupt (sha256 differs from the manifest)"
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
