"""PyTorch wrapper (the ``[torch]`` extra): ready ARNet and IUNet training tuples with random crops.

Built on ``datagen.dataset.BokehDataset`` and the targets of
``datagen.dataset.targets`` (BokehMe's adaptive scale s = max(max|S| / 10, 1)
and its x2 pyramid), with BokehMe's network normalisations applied:

* defocus in units of 10 px (``S / 10``); IUNet's is also clamped to [-1, 1];
* gamma as ``(gamma - 1) / 4`` in [0, 1], one value per sample;
* colours in display space (``linear ** (1 / gamma)``), CHW float32.

``network="arnet"`` yields ``(image[3,c,c], defocus[1,c,c], gamma[1], bokeh[3,c,c],
error_map[1,c,c])`` at ARNet's scale 1/s. ``network="iunet"`` picks one pyramid
step at random and yields ``(image[3,c,c], defocus[1,c,c], bokeh_coarse[3,c/2,c/2],
gamma[1], bokeh[3,c,c], fusion_mask[1,c,c])``; the coarse crop covers the same
image region (crop corners are even, ``c`` must be even). Only variants with
s > 1 have IUNet steps, so the IUNet index holds just those.

``corrupt_probability``: chance that the input defocus is computed from one
of the scene's corrupted disparities (``K (d_corrupted - d_f)``, Sec. 3's
augmentation) instead of the true one; targets are never corrupted.

Randomness (crops, step, corruption) uses ``torch``'s generator, so
``torch.manual_seed`` and DataLoader worker seeding apply.
"""
from __future__ import annotations

import os

import numpy as np
import torch

from datagen.dataset import targets
from datagen.dataset.loader import BokehDataset

#: BokehMe's defocus unit: networks see S / 10 px.
DEFOCUS_UNIT = 10.0


class BokehTrainingSet(torch.utils.data.Dataset):
    def __init__(self, root: str | os.PathLike, network: str = "arnet", crop: int = 128,
                 corrupt_probability: float = 0.0):
        if network not in ("arnet", "iunet"):
            raise ValueError(f"network = {network!r}: use 'arnet' or 'iunet'")
        if crop < 2 or crop % 2:
            raise ValueError(f"crop = {crop}: use an even crop size >= 2 px")
        if not 0.0 <= corrupt_probability <= 1.0:
            raise ValueError(f"corrupt_probability = {corrupt_probability}: use a value in [0, 1]")
        self.samples = BokehDataset(root, with_targets=False)
        self.network, self.crop, self.corrupt_probability = network, crop, corrupt_probability
        self.indices = list(range(len(self.samples)))
        if network == "iunet":
            per_scene = self.samples.variants_per_scene
            scales = [variant["arnet_scale"] for i in range(0, len(self.samples), per_scene)
                      for variant in self.samples.sidecar(i)["variants"]]
            self.indices = [i for i, scale in enumerate(scales) if scale > 1.0]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int):
        sample = self.samples[self.indices[i]]
        input_defocus = self._input_defocus(sample)
        gamma = torch.tensor([(sample["gamma"] - 1.0) / 4.0], dtype=torch.float32)
        if self.network == "arnet":
            return self._arnet(sample, input_defocus, gamma)
        return self._iunet(sample, input_defocus, gamma)

    def _arnet(self, sample, input_defocus, gamma):
        arnet = targets.arnet_targets(sample["aif_linear"], sample["bokeh_linear"], sample["defocus"],
                                      sample["error_map"], sample["gamma"])
        ratio = 1.0 / arnet["scale"]
        defocus = targets.defocus_at(input_defocus, ratio, arnet["defocus"].shape)
        top, left = self._corner(arnet["image"].shape, self.crop)
        window = (slice(top, top + self.crop), slice(left, left + self.crop))
        return (_chw(arnet["image"][window]), _chw(defocus[window] / DEFOCUS_UNIT), gamma,
                _chw(arnet["bokeh"][window]), _chw(arnet["error_map"][window]))

    def _iunet(self, sample, input_defocus, gamma):
        steps = targets.iunet_targets(sample["aif_linear"], sample["bokeh_linear"], sample["defocus"],
                                      sample["defocus_dilated"], sample["gamma"])
        step = steps[int(torch.randint(len(steps), (1,)))]
        defocus = targets.defocus_at(input_defocus, step["ratio"], step["defocus"].shape)
        defocus = np.clip(defocus / DEFOCUS_UNIT, -1.0, 1.0)
        half = self.crop // 2
        # Coarse pixel (y, x) covers fine pixels 2y, 2y+1: keep the fine window inside the fine level.
        coarse_shape = [min(c, f // 2) for c, f in zip(step["bokeh_coarse"].shape[:2], step["bokeh"].shape[:2])]
        top, left = self._corner(coarse_shape, half)
        fine = (slice(2 * top, 2 * top + self.crop), slice(2 * left, 2 * left + self.crop))
        coarse = (slice(top, top + half), slice(left, left + half))
        return (_chw(step["image"][fine]), _chw(defocus[fine]), _chw(step["bokeh_coarse"][coarse]),
                gamma, _chw(step["bokeh"][fine]), _chw(step["fusion_mask"][fine]))

    def _input_defocus(self, sample):
        corrupted = sample["disparity_corrupted"]
        if len(corrupted) and float(torch.rand(())) < self.corrupt_probability:
            lens = sample["lens"]
            disparity = corrupted[int(torch.randint(len(corrupted), (1,)))]
            return (lens["K"] * (disparity - lens["focus_disparity"])).astype(np.float32)
        return sample["defocus"]

    def _corner(self, shape, size):
        height, width = shape[:2]
        if height < size or width < size:
            raise ValueError(f"crop {self.crop} px does not fit a {width}x{height} level; "
                             "use a smaller crop or a larger scene size")
        top = int(torch.randint(height - size + 1, (1,)))
        left = int(torch.randint(width - size + 1, (1,)))
        return top, left


def _chw(array: np.ndarray) -> torch.Tensor:
    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.ndim == 2:
        array = array[None]
    else:
        array = array.transpose(2, 0, 1)
    return torch.from_numpy(np.ascontiguousarray(array))
