"""Dataset-level files: the identity written first, the manifest written last.

* ``dataset.json`` (identity): format version, master seed and the fully
  resolved recipe. Written before any scene, so that a rerun with another
  recipe or seed in the same folder is refused instead of mixing datasets.
* ``manifest.json``: identity plus counts, the scene list and a sha256 and size per
  data file (every scene's EXR stacks and sidecar). It holds nothing that
  varies between runs, so it is byte-identical for the same seed and recipe.
  Per-scene ``timings.json`` files are excluded from it on purpose.

This module is the format and its reader; the pipeline writes it
(``datagen.pipeline.output``).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from datagen.errors import UserError

FORMAT = "bokeh-datagen-dataset"
VERSION = 1
IDENTITY_NAME = "dataset.json"
MANIFEST_NAME = "manifest.json"


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_entry(path: str | os.PathLike) -> dict:
    """What the manifest records per file: its sha256 and size (a short file is truncated)."""
    return {"sha256": file_sha256(path), "bytes": os.path.getsize(path)}


def dumps(document: dict) -> str:
    """Canonical JSON (sorted keys, no NaN), so equal content gives equal bytes."""
    return json.dumps(document, indent=1, sort_keys=True, allow_nan=False) + "\n"


def read_manifest(out: str | os.PathLike) -> dict:
    path = Path(out) / MANIFEST_NAME
    if not path.is_file():
        raise UserError(f"{path} not found: the build is unfinished or this is not a dataset; "
                        "rerun datagen build to complete it")
    document = read_json(path, "manifest")
    if document.get("format") != FORMAT or not isinstance(document.get("files"), dict):
        raise UserError(f"{path} is not a bokeh-datagen manifest")
    return document


def read_json(path: Path, what: str) -> dict:
    """A JSON object from ``path``; UserError naming ``what`` if it is unreadable or not an object."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{what} {path} cannot be read ({exc}); it is corrupt") from None
    if not isinstance(document, dict):
        raise UserError(f"{what} {path} is not a JSON object; it is corrupt")
    return document
