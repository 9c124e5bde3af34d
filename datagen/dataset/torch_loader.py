"""PyTorch training items for BokehMe's ARNet and IUNet (the ``[torch]`` extra), crop-safe and fast.

``BokehTrainingSet(root, network, crop)`` is a ``torch.utils.data.Dataset``
of ready tuples, CHW float32, with BokehMe's network normalisations:

* defocus in units of 10 px (``S / 10``); IUNet's is also clamped to [-1, 1];
* gamma as ``(gamma - 1) / 4`` in [0, 1], shaped ``[1, 1, 1]`` so a batch
  ``[B, 1, 1, 1]`` broadcasts against ``[B, C, H, W]``;
* colours in display space, as ``datagen.dataset.targets`` derives them
  (``resampling``: demo.py's bilinear by default, or ``"area"``).

``network="arnet"``: ``(image[3,c,c], defocus[1,c,c], gamma[1,1,1], bokeh[3,c,c],
error_map[1,c,c])`` at ARNet's level (ratio 1/s). ``network="iunet"``:
``(image[3,c,c], defocus[1,c,c], bokeh_coarse[3,c,c], gamma[1,1,1],
bokeh[3,c,c], fusion_mask[1,c,c])`` at one pyramid step; every step of every
sample is an item of its own (every variant has at least the final
full-resolution step), and ``bokeh_coarse`` is the ground truth on the
previous level upsampled to the step's level (demo.py's bilinear upsample),
cropped at the same window. ``c`` must be even (ARNet's space-to-depth by 2).
``aperture=True`` appends ``aperture[2,1,1]`` = (blades,
rotation in radians; blades 0 = circle).

Crop safety: an item is one (sample, level) pair, and pairs whose level
cannot hold the crop (ARNet's level shrinks to H / s, IUNet's early steps
to 2^(k+1) H / s) are left out when the index is built, from the sizes alone;
``dropped`` counts them. So ``__getitem__`` never fails on a valid dataset,
and an index that would be empty raises ``UserError`` naming the largest
crop that fits.

Split: deterministic by scene index, independent of the dataset's size or
shards: scene ``n`` is in ``"validation"`` iff ``n % validation_every ==
validation_every - 1`` (``"train"`` holds the rest, ``"all"`` every scene).

Input corruption (Sec. 3's augmentation; targets are never corrupted):
with probability ``corrupt_probability`` the input defocus is replaced by
``corruption="stored"``: ``Lens.signed_defocus`` of one of the scene's
stored corrupted disparities, resampled like the defocus; or
``corruption="random"``: a fresh blur / dilation / erosion drawn per item
from the dataset recipe's ``corruption`` section (amounts in full-resolution
px, scaled to the level), applied to the level's defocus around the crop
(exact: see ``datagen.dataset.corruption``).

Source: ``"packed"`` reads the memory-mapped copy of ``datagen pack``
(``datagen.dataset.pack``), ``"exr"`` derives the level from the EXR stacks
per item (only that level), ``"auto"`` (default) takes the packed copy when
there is one. A stale packed copy is refused, never silently ignored.

Randomness (crops, corruption) uses ``torch``'s generator, so
``torch.manual_seed`` and DataLoader worker seeding apply.
"""
from __future__ import annotations

import os
from typing import Literal

import numpy as np
import torch

from datagen.dataset.corruption import corrupt_disparity, amount, draw_corruption, reach, scaled
from datagen.dataset.levels import INPUTS, NETWORKS, channels_first, compute_level, largest_crop, level_sizes
from datagen.dataset.loader import BokehDataset
from datagen.dataset.pack import has_pack, open_pack
from datagen.errors import UserError

#: BokehMe's defocus unit: networks see S / 10 px.
DEFOCUS_UNIT = 10.0
Split = Literal["train", "validation", "all"]


def in_split(scene_index: int, split: Split, validation_every: int) -> bool:
    """Whether scene ``scene_index`` belongs to ``split`` (1 scene in ``validation_every`` validates)."""
    validation = scene_index % validation_every == validation_every - 1
    return split == "all" or validation == (split == "validation")


class BokehTrainingSet(torch.utils.data.Dataset):
    def __init__(self, root: str | os.PathLike, network: Literal["arnet", "iunet"] = "arnet",
                 crop: int = 256, split: Split = "all", validation_every: int = 10,
                 corrupt_probability: float = 0.0, corruption: Literal["stored", "random"] = "random",
                 source: Literal["auto", "packed", "exr"] = "auto", aperture: bool = False,
                 resampling: Literal["bilinear", "area"] = "bilinear"):
        if network not in ("arnet", "iunet"):
            raise ValueError(f"network = {network!r}: use 'arnet' or 'iunet'")
        if crop < 2 or crop % 2:
            raise ValueError(f"crop = {crop}: use an even crop size >= 2 px")
        if split not in ("train", "validation", "all"):
            raise ValueError(f"split = {split!r}: use 'train', 'validation' or 'all'")
        if validation_every < 2:
            raise ValueError(f"validation_every = {validation_every}: use 2 or more (1 scene in N validates)")
        if not 0.0 <= corrupt_probability <= 1.0:
            raise ValueError(f"corrupt_probability = {corrupt_probability}: use a value in [0, 1]")
        if corruption not in ("stored", "random"):
            raise ValueError(f"corruption = {corruption!r}: use 'stored' or 'random'")
        if source not in ("auto", "packed", "exr"):
            raise ValueError(f"source = {source!r}: use 'auto', 'packed' or 'exr'")
        self.network, self.crop, self.aperture = network, crop, aperture
        self.corrupt_probability, self.corruption = corrupt_probability, corruption
        self.samples = BokehDataset(root, with_targets=False, resampling=resampling)
        self.resampling = resampling
        self.packed = source == "packed" or (source == "auto" and has_pack(root))
        self.pack = open_pack(root, resampling) if self.packed else None
        self.infos = self.pack.samples if self.packed else self._infos_from_sidecars()
        self.random_corruption = self.samples.index.identity["recipe"]["corruption"]
        self.items, self.dropped = [], 0
        for sample, info in enumerate(self.infos):
            if not in_split(info["scene_index"], split, validation_every):
                continue
            for level, sizes in enumerate(info["levels"][network]):
                if self._fits(sizes):
                    self.items.append((sample, level))
                else:
                    self.dropped += 1
        if not self.items:
            largest = max((self._largest_crop(s) for info in self.infos
                           if in_split(info["scene_index"], split, validation_every)
                           for s in info["levels"][network]), default=0)
            raise UserError(f"no {network} level of the {split!r} split of {root} holds a {crop} px crop "
                            f"(the largest that fits is {largest} px); use a smaller crop or larger scenes")
        if corrupt_probability > 0 and corruption == "stored" and \
                any(self.infos[s]["corrupted"] == 0 for s, _ in self.items):
            raise UserError(f"{root} has scenes without stored corrupted disparities; "
                            "use corruption='random' or build with corruption.count >= 1")

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        sample, level_index = self.items[i]
        info = self.infos[sample]
        corrupt = float(torch.rand(())) < self.corrupt_probability
        stored = int(torch.randint(info["corrupted"], (1,))) if corrupt and self.corruption == "stored" else None
        level = self._level(sample, level_index, stored)
        _, height, width = level.shape("image")
        top, left = self._corner((height, width), self.crop)
        rows, cols = slice(top, top + self.crop), slice(left, left + self.crop)
        if stored is not None:
            copy = stored if self.packed else 0  # the EXR path resampled only the drawn copy
            defocus = level.window("defocus_corrupted", rows, cols, slice(copy, copy + 1))
        elif corrupt:
            defocus = self._randomly_corrupted(level, rows, cols, info["levels"][self.network][level_index]["ratio"])
        else:
            defocus = level.window("defocus", rows, cols)
        defocus = torch.from_numpy(defocus).float() / DEFOCUS_UNIT
        gamma = torch.full((1, 1, 1), (info["gamma"] - 1.0) / 4.0, dtype=torch.float32)
        if self.network == "arnet":
            item = (_tensor(level.window("image", rows, cols)), defocus, gamma,
                    _tensor(level.window("bokeh", rows, cols)), _tensor(level.window("error_map", rows, cols)))
        else:
            item = (_tensor(level.window("image", rows, cols)), defocus.clamp_(-1.0, 1.0),
                    _tensor(level.window("bokeh_coarse", rows, cols)), gamma,
                    _tensor(level.window("bokeh", rows, cols)), _tensor(level.window("fusion_mask", rows, cols)))
        if self.aperture:
            blades_rotation = (info["lens"]["aperture"]["blades"], info["lens"]["aperture"]["rotation"])
            item = (*item, torch.tensor(blades_rotation, dtype=torch.float32).reshape(2, 1, 1))
        return item

    def _level(self, sample: int, level: int, stored: int | None):
        """A reader of the level's arrays: the packed copy's files, or the level computed from the
        EXR stacks (with only the one stored corrupted disparity this item uses)."""
        if self.packed:
            return self.pack.level(sample, self.network, level)
        keys = set(INPUTS[self.network]) | ({"disparity_corrupted"} if stored is not None else set())
        data = self.samples.read(sample, keys)
        if stored is not None:
            data["disparity_corrupted"] = data["disparity_corrupted"][stored:stored + 1]
        arrays = compute_level(data, self.network, level, corrupted=stored is not None, resampling=self.resampling)
        return ArrayLevel({name: channels_first(name, array) for name, array in arrays.items()})

    def _randomly_corrupted(self, level, rows: slice, cols: slice, ratio: float) -> np.ndarray:
        """A fresh corruption of the level's defocus (amounts scaled to its ``ratio``), on the crop."""
        spec = self.random_corruption
        rng = np.random.default_rng(int(torch.randint(2 ** 62, (1,))))
        params = scaled(draw_corruption(spec["kinds"], spec["blur_sigma"], spec["radius"], rng), ratio)
        return corrupt_window(lambda r, c: level.window("defocus", r, c)[0], rows, cols, params)[None]

    def _fits(self, sizes: dict) -> bool:
        return self._largest_crop(sizes) >= self.crop

    def _largest_crop(self, sizes: dict) -> int:
        return largest_crop(sizes["size"])

    def _infos_from_sidecars(self) -> list[dict]:
        """Per sample what the index needs, from the sidecars (no pixels read)."""
        infos = []
        for start in range(0, len(self.samples), self.samples.variants_per_scene):
            sidecar = self.samples.sidecar(start)
            width, height = sidecar["size"]
            for variant in sidecar["variants"]:
                scale = float(variant["arnet_scale"])
                infos.append({"scene_index": int(sidecar["index"]), "scale": scale,
                              "gamma": float(variant["lens"]["gamma"]), "lens": variant["lens"],
                              "corrupted": len(sidecar.get("corruptions", [])),
                              "levels": {network: level_sizes(network, scale, (height, width))
                                         for network in NETWORKS}})
        return infos

    def _corner(self, shape, size):
        height, width = shape[:2]
        top = int(torch.randint(height - size + 1, (1,)))
        left = int(torch.randint(width - size + 1, (1,)))
        return top, left


class ArrayLevel:
    """A level held in memory (the EXR path), read like ``pack.PackedLevel``: CHW arrays by window."""

    def __init__(self, arrays: dict[str, np.ndarray]):
        self.arrays = arrays

    def shape(self, name: str) -> tuple[int, int, int]:
        return self.arrays[name].shape

    def window(self, name: str, rows: slice, cols: slice, channels: slice = slice(None)) -> np.ndarray:
        return np.ascontiguousarray(self.arrays[name][channels, rows, cols])


def corrupt_window(read, rows: slice, cols: slice, params: dict) -> np.ndarray:
    """``corrupt_disparity(level, ...)[rows, cols]`` of a 2-D level read by ``read(rows, cols)``
    (which clips to the level), computed on the window padded by the corruption's reach: the
    level's border replicates as the whole map's would, so the result is the same."""
    pad = reach(params)
    top, left = max(rows.start - pad, 0), max(cols.start - pad, 0)
    padded = np.asarray(read(slice(top, rows.stop + pad), slice(left, cols.stop + pad)), dtype=np.float32)
    corrupted = corrupt_disparity(padded, params["kind"], amount(params))
    return corrupted[rows.start - top:rows.stop - top, cols.start - left:cols.stop - left]


def _tensor(array: np.ndarray) -> torch.Tensor:
    """A CHW float32 tensor from a contiguous CHW window (float16 widened by torch)."""
    return torch.from_numpy(array).float()
