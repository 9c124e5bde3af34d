"""NumPy loader for datasets written by ``datagen build`` (format: docs/dataset-format.md).

``BokehDataset(root)`` indexes every (scene, variant) pair listed in the
dataset's index (``datagen.dataset.index``); ``ds[i]`` reads only that scene's ``scene.exr`` and the
variant's ``variant_XX.exr`` and returns a dict of float32 arrays (HALF
channels are widened; the channels are those of ``datagen.dataset.channels``),
the lens and aperture from the variant's header, plus the ARNet and IUNet
targets derived from them (``datagen.dataset.targets``: BokehMe's adaptive
scale s = max(max|S| / 10, 1) and its pyramid, resampled as demo.py does by
default, ``resampling="area"`` for area averaging in linear light).
``ds.read(i, keys)`` returns only ``keys`` and opens only the files that hold
them: OpenEXR decodes every channel of a file it opens, so skipping
``scene.exr`` is the saving a channel subset can give (the packed copy,
``datagen.dataset.pack``, is the fast path). Units: colours linear or display
as the key says (``display = linear ** (1 / gamma)``), disparity normalised
to [0, 1] (1 = nearest), defocus in pixels of blur radius, positive in front
of the focal plane.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from datagen.dataset import channels as ch
from datagen.dataset import targets
from datagen.dataset.index import open_index
from datagen.dataset.layout import SCENE_FILE, read_sidecar, scene_dir, variant_file
from datagen.errors import UserError
from datagen.io.exr import read_exr

#: Keys every read returns (from the index and the variant's header).
INFO_KEYS = ("scene_index", "variant", "lens", "gamma", "aperture_blades", "aperture_rotation")
#: Keys of ``BokehDataset[i]``: the lens, then one per channel of the table (numbered
#: channels stacked under their name), then the targets (the nested "arnet" and "iunet"
#: are documented in docs/dataset-format.md).
SAMPLE_KEYS = INFO_KEYS + tuple(channel.name for channel in ch.CHANNELS) + ("arnet", "iunet")


class BokehDataset:
    """Random access to the samples of a finished dataset; nothing is loaded up front."""

    def __init__(self, root: str | os.PathLike, with_targets: bool = True,
                 resampling: targets.Resampling = "bilinear"):
        if resampling not in targets.RESAMPLINGS:
            raise ValueError(f"resampling = {resampling!r}: use one of {', '.join(targets.RESAMPLINGS)}")
        self.resampling = resampling
        self.root = Path(root)
        self.index = open_index(self.root)
        self.variants_per_scene = self.index.variants_per_scene
        self.with_targets = with_targets

    def __len__(self) -> int:
        return self.index.scenes * self.variants_per_scene

    def locate(self, i: int) -> tuple[str, int]:
        """(scene folder name, variant number) of sample ``i``."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        scene, variant = divmod(i % len(self), self.variants_per_scene)
        return self.scene_folder(scene), variant

    def scene_index(self, i: int) -> int:
        """The scene index (as in ``scene_NNNNNN``) of sample ``i``."""
        return self.index.scene_at((i % len(self)) // self.variants_per_scene)

    def scene_folder(self, position: int) -> str:
        """Folder name of the ``position``-th scene of the index (0-based)."""
        return scene_dir(self.index.scene_at(position))

    def sidecar(self, i: int) -> dict:
        """The scene's JSON sidecar (all parameters, seeds, render plans)."""
        folder, _ = self.locate(i)
        document = read_sidecar(self.root / folder)
        if document is None:
            raise UserError(f"{self.root / folder} has no readable sidecar; run datagen verify "
                            f"{self.root} and rebuild the scenes it reports")
        return document

    def __getitem__(self, i: int) -> dict:
        sample = self.read(i, [channel.name for channel in ch.CHANNELS])
        if self.with_targets:
            sample["arnet"] = targets.arnet_targets(sample["image"], sample["bokeh"], sample["defocus"],
                                                    sample["error_map"], sample["gamma"], self.resampling)
            sample["iunet"] = targets.iunet_targets(sample["image"], sample["bokeh"], sample["defocus"],
                                                    sample["defocus_dilated"], sample["gamma"], self.resampling)
        return sample

    def read(self, i: int, keys: Iterable[str]) -> dict:
        """Sample ``i``'s channels named in ``keys`` and the ``INFO_KEYS``, in ``SAMPLE_KEYS``
        order; ``scene.exr`` is opened only when a per-scene channel is asked for."""
        keys = set(keys)
        unknown = keys - {channel.name for channel in ch.CHANNELS}
        if unknown:
            raise KeyError(f"unknown sample keys {sorted(unknown)}; use channel names of "
                           "datagen.dataset.channels")
        folder, variant = self.locate(i)
        variant_channels, attributes = read_exr(self.root / folder / variant_file(variant))
        gamma = float(attributes[ch.GAMMA.name])
        blades = int(attributes[ch.APERTURE_BLADES.name])
        rotation = float(attributes[ch.APERTURE_ROTATION.name])
        sample = {
            "scene_index": self.scene_index(i),
            "variant": variant,
            "lens": {"K": float(attributes[ch.K.name]),
                     "focus_disparity": float(attributes[ch.FOCUS_DISPARITY.name]),
                     "gamma": gamma, "aperture": {"blades": blades, "rotation": rotation}},
            "gamma": gamma,
            "aperture_blades": blades,
            "aperture_rotation": rotation,
        }
        wanted_scene = [channel for channel in ch.SCENE_CHANNELS if channel.name in keys]
        if wanted_scene:
            scene_channels, _ = read_exr(self.root / folder / SCENE_FILE)
            sample.update({channel.name: ch.decode(channel, scene_channels) for channel in wanted_scene})
        sample.update({channel.name: ch.decode(channel, variant_channels)
                       for channel in ch.VARIANT_CHANNELS if channel.name in keys})
        return sample
