"""NumPy loader for datasets written by ``datagen build`` (format: docs/dataset-format.md).

``BokehDataset(root)`` indexes every (scene, variant) pair listed in the
dataset's manifest; ``ds[i]`` reads only that scene's ``scene.exr`` and the
variant's ``variant_XX.exr`` and returns a dict of float32 arrays (HALF
channels are widened), plus the ARNet and IUNet targets derived from them
(``datagen.dataset.targets``: BokehMe's adaptive scale s = max(max|S| / 10, 1)
and its x2 pyramid). ``ds.read(i, keys)`` returns only ``keys`` and opens only
the files that hold them: OpenEXR decodes every channel of a file it opens,
so skipping ``scene.exr`` is the saving a channel subset can give (the packed
copy, ``datagen.dataset.pack``, is the fast path). Units: colours linear or
display as the key says (``display = linear ** (1 / gamma)``), disparity
normalised to [0, 1] (1 = nearest), defocus in pixels of blur radius,
positive in front of the focal plane.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from datagen.dataset import targets
from datagen.dataset.manifest import read_manifest
from datagen.dataset.layout import SCENE_FILE, read_sidecar, variant_file
from datagen.errors import UserError
from datagen.io.exr import read_exr

#: Keys read from ``scene.exr`` (per scene) and from ``variant_NN.exr`` (per variant).
SCENE_KEYS = ("aif_linear", "disparity", "disparity_corrupted", "layer_id", "coverage")
VARIANT_KEYS = ("image", "bokeh_linear", "bokeh", "classical", "defocus", "defocus_dilated",
                "error_map", "bokeh_noise")
#: Keys every read returns (from the manifest and the variant header).
INFO_KEYS = ("scene_index", "variant", "lens", "gamma")
#: Keys of ``BokehDataset[i]`` (the nested "arnet" and "iunet" are documented in docs/dataset-format.md).
SAMPLE_KEYS = (*INFO_KEYS, *SCENE_KEYS, *VARIANT_KEYS, "arnet", "iunet")


class BokehDataset:
    """Random access to the samples of a finished dataset; nothing is loaded up front."""

    def __init__(self, root: str | os.PathLike, with_targets: bool = True):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.scene_dirs = [entry["dir"] for entry in self.manifest["scenes"]]
        self.scene_indices = [int(entry["index"]) for entry in self.manifest["scenes"]]
        self.variants_per_scene = int(self.manifest["counts"]["variants_per_scene"])
        self.with_targets = with_targets

    def __len__(self) -> int:
        return len(self.scene_dirs) * self.variants_per_scene

    def locate(self, i: int) -> tuple[str, int]:
        """(scene folder name, variant number) of sample ``i``."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        scene, variant = divmod(i % len(self), self.variants_per_scene)
        return self.scene_dirs[scene], variant

    def scene_index(self, i: int) -> int:
        """The scene index (as in ``scene_NNNNNN``) of sample ``i``."""
        return self.scene_indices[(i % len(self)) // self.variants_per_scene]

    def sidecar(self, i: int) -> dict:
        """The scene's JSON sidecar (all parameters, seeds, render plans)."""
        folder, _ = self.locate(i)
        document = read_sidecar(self.root / folder)
        if document is None:
            raise UserError(f"{self.root / folder} has no readable sidecar; run datagen verify "
                            f"{self.root} and rebuild the scenes it reports")
        return document

    def __getitem__(self, i: int) -> dict:
        sample = self.read(i, SCENE_KEYS + VARIANT_KEYS)
        if self.with_targets:
            sample["arnet"] = targets.arnet_targets(sample["aif_linear"], sample["bokeh_linear"],
                                                    sample["defocus"], sample["error_map"], sample["gamma"])
            sample["iunet"] = targets.iunet_targets(sample["aif_linear"], sample["bokeh_linear"],
                                                    sample["defocus"], sample["defocus_dilated"], sample["gamma"])
        return sample

    def read(self, i: int, keys: Iterable[str]) -> dict:
        """Sample ``i``'s ``keys`` (any of ``SCENE_KEYS`` and ``VARIANT_KEYS``) and ``INFO_KEYS``,
        in ``SAMPLE_KEYS`` order; ``scene.exr`` is opened only when a scene key is asked for."""
        keys = set(keys)
        unknown = keys - set(SCENE_KEYS) - set(VARIANT_KEYS)
        if unknown:
            raise KeyError(f"unknown sample keys {sorted(unknown)}; use {SCENE_KEYS + VARIANT_KEYS}")
        folder, variant = self.locate(i)
        variant_channels, attributes = read_exr(self.root / folder / variant_file(variant))
        gamma = float(attributes["gamma"])
        sample = {
            "scene_index": self.scene_index(i),
            "variant": variant,
            "lens": {"K": float(attributes["K"]), "focus_disparity": float(attributes["focus_disparity"]),
                     "gamma": gamma, "aperture": {"blades": int(attributes["aperture_blades"]),
                                                  "rotation": float(attributes["aperture_rotation"])}},
            "gamma": gamma,
        }
        if keys & set(SCENE_KEYS):
            scene_channels, _ = read_exr(self.root / folder / SCENE_FILE)
            corrupted = sorted(name for name in scene_channels if name.startswith("disparity_corrupted_"))
            height, width = scene_channels["disparity"].shape
            scene_values = {
                "aif_linear": lambda: _f32(scene_channels["aif_linear"]),
                "disparity": lambda: _f32(scene_channels["disparity"]),
                "disparity_corrupted": lambda: (np.stack([_f32(scene_channels[n]) for n in corrupted])
                                                if corrupted else np.zeros((0, height, width), np.float32)),
                "layer_id": lambda: scene_channels["layer_id"],
                "coverage": lambda: _f32(scene_channels["coverage"]),
            }
            sample.update({key: scene_values[key]() for key in SCENE_KEYS if key in keys})
        sample.update({key: _f32(variant_channels[key]) for key in VARIANT_KEYS if key in keys})
        return sample


def _f32(array: np.ndarray) -> np.ndarray:
    return array.astype(np.float32, copy=False)
