"""Where a dataset's files live, and when a scene counts as complete (docs/dataset-format.md).

Light on purpose (no renderer imports) so loaders, ``inspect`` and ``verify``
can use it::

    DATASET/dataset.json              identity, written first
    DATASET/index.json                root of the sharded index (index/scenes-*.json)
    DATASET/scene_000123/scene.exr    per-scene channels
    DATASET/scene_000123/variant_00.exr ...
    DATASET/scene_000123/timings.json not checksummed (varies run to run)
    DATASET/scene_000123/scene.json   sidecar, written last: the scene is complete
"""
from __future__ import annotations

import json
import os
from pathlib import Path

SCENE_FILE = "scene.exr"
SIDECAR_NAME = "scene.json"
TIMINGS_NAME = "timings.json"
SIDECAR_FORMAT = "bokeh-datagen-scene-record"


def scene_dir(index: int) -> str:
    return f"scene_{index:06d}"


def variant_file(variant: int) -> str:
    return f"variant_{variant:02d}.exr"


def read_sidecar(folder: str | os.PathLike) -> dict | None:
    """A complete scene's sidecar, or None when the scene is unfinished or the sidecar unreadable."""
    try:
        document = json.loads((Path(folder) / SIDECAR_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(document, dict) or document.get("format") != SIDECAR_FORMAT:
        return None
    return document


def scene_is_complete(out: str | os.PathLike, index: int) -> bool:
    """True once the scene's sidecar (written after every other file) is in place and readable."""
    return read_sidecar(Path(out) / scene_dir(index)) is not None
