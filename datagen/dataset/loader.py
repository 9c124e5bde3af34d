"""NumPy loader for datasets written by ``datagen build`` (format: docs/dataset-format.md).

``BokehDataset(root)`` indexes every (scene, variant) pair listed in the
dataset's manifest; ``ds[i]`` reads only that scene's ``scene.exr`` and the
variant's ``variant_XX.exr`` and returns a dict of float32 arrays (HALF
channels are widened), plus the ARNet and IUNet targets derived from them
(``datagen.dataset.targets``: BokehMe's adaptive scale s = max(max|S| / 10, 1)
and its x2 pyramid). Units: colours linear or display as the key says
(``display = linear ** (1 / gamma)``), disparity normalised to [0, 1]
(1 = nearest), defocus in pixels of blur radius, positive in front of the
focal plane.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from datagen.dataset import targets
from datagen.dataset.manifest import read_manifest
from datagen.dataset.layout import SCENE_FILE, read_sidecar, variant_file
from datagen.io.exr import read_exr

#: Keys of ``BokehDataset[i]`` (the nested "arnet" and "iunet" are documented in docs/dataset-format.md).
SAMPLE_KEYS = ("scene_index", "variant", "lens", "gamma", "aif_linear", "disparity",
               "disparity_corrupted", "layer_id", "coverage", "image", "bokeh_linear", "bokeh",
               "classical", "defocus", "defocus_dilated", "error_map", "bokeh_noise",
               "arnet", "iunet")


class BokehDataset:
    """Random access to the samples of a finished dataset; nothing is loaded up front."""

    def __init__(self, root: str | os.PathLike, with_targets: bool = True):
        self.root = Path(root)
        manifest = read_manifest(self.root)
        self.scene_dirs = [entry["dir"] for entry in manifest["scenes"]]
        self.variants_per_scene = int(manifest["counts"]["variants_per_scene"])
        self.with_targets = with_targets

    def __len__(self) -> int:
        return len(self.scene_dirs) * self.variants_per_scene

    def locate(self, i: int) -> tuple[str, int]:
        """(scene folder name, variant number) of sample ``i``."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        scene, variant = divmod(i % len(self), self.variants_per_scene)
        return self.scene_dirs[scene], variant

    def sidecar(self, i: int) -> dict:
        """The scene's JSON sidecar (all parameters, seeds, render plans)."""
        folder, _ = self.locate(i)
        return read_sidecar(self.root / folder)

    def __getitem__(self, i: int) -> dict:
        folder, variant = self.locate(i)
        scene_channels, _ = read_exr(self.root / folder / SCENE_FILE)
        variant_channels, attributes = read_exr(self.root / folder / variant_file(variant))
        corrupted = sorted(name for name in scene_channels if name.startswith("disparity_corrupted_"))
        height, width = scene_channels["disparity"].shape
        gamma = float(attributes["gamma"])
        sample = {
            "scene_index": int(folder.split("_")[-1]),
            "variant": variant,
            "lens": {"K": float(attributes["K"]), "focus_disparity": float(attributes["focus_disparity"]),
                     "gamma": gamma, "aperture": {"blades": int(attributes["aperture_blades"]),
                                                  "rotation": float(attributes["aperture_rotation"])}},
            "gamma": gamma,
            "aif_linear": _f32(scene_channels["aif_linear"]),
            "disparity": _f32(scene_channels["disparity"]),
            "disparity_corrupted": (np.stack([_f32(scene_channels[n]) for n in corrupted])
                                    if corrupted else np.zeros((0, height, width), np.float32)),
            "layer_id": scene_channels["layer_id"],
            "coverage": _f32(scene_channels["coverage"]),
        }
        for name in ("image", "bokeh_linear", "bokeh", "classical", "defocus", "defocus_dilated",
                     "error_map", "bokeh_noise"):
            sample[name] = _f32(variant_channels[name])
        if self.with_targets:
            sample["arnet"] = targets.arnet_targets(sample["aif_linear"], sample["bokeh_linear"],
                                                    sample["defocus"], sample["error_map"], gamma)
            sample["iunet"] = targets.iunet_targets(sample["aif_linear"], sample["bokeh_linear"],
                                                    sample["defocus"], sample["defocus_dilated"], gamma)
        return sample


def _f32(array: np.ndarray) -> np.ndarray:
    return array.astype(np.float32, copy=False)
