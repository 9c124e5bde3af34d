"""PyTorch wrapper (the ``[torch]`` extra): ready ARNet and IUNet training tuples with random crops.

Built on ``datagen.dataset.BokehDataset`` and the targets of
``datagen.dataset.targets`` (BokehMe's adaptive scale s = max(max|S| / 10, 1)
and its x2 pyramid), with BokehMe's network normalisations applied:

* defocus in units of 10 px (``S / 10``); IUNet's is also clamped to [-1, 1];
* gamma as ``(gamma - 1) / 4`` in [0, 1], one value per sample;
* colours in display space (``linear ** (1 / gamma)``), CHW float32.

``network="arnet"`` yields ``(image[3,c,c], defocus[1,c,c], gamma[1], bokeh[3,c,c],
error_map[1,c,c])`` at ARNet's scale 1/s. ``network="iunet"`` picks one pyramid
step at random (every variant has one: the final full-resolution step) and yields
``(image[3,c,c], defocus[1,c,c], bokeh_coarse[3,c,c], gamma[1], bokeh[3,c,c],
fusion_mask[1,c,c])``; ``bokeh_coarse`` is the ground truth on the previous level
upsampled to the step's level (bilinear, ``align_corners=True``: demo.py's
upsample) and cropped at the same window.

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
        arnet = targets.arnet_targets(sample["image"], sample["bokeh"], sample["defocus"],
                                      sample["error_map"], sample["gamma"])
        ratio = 1.0 / arnet["scale"]
        defocus = targets.defocus_at(input_defocus, ratio, arnet["defocus"].shape)
        top, left = self._corner(arnet["image"].shape, self.crop)
        window = (slice(top, top + self.crop), slice(left, left + self.crop))
        return (_chw(arnet["image"][window]), _chw(defocus[window] / DEFOCUS_UNIT), gamma,
                _chw(arnet["bokeh"][window]), _chw(arnet["error_map"][window]))

    def _iunet(self, sample, input_defocus, gamma):
        steps = len(targets.iunet_levels(sample["defocus"].shape, targets.adaptive_scale(sample["defocus"])))
        step = targets.iunet_step(sample["image"], sample["bokeh"], sample["defocus"],
                                  sample["defocus_dilated"], sample["gamma"], int(torch.randint(steps, (1,))))
        size = step["bokeh"].shape[:2]
        defocus = targets.defocus_at(input_defocus, step["ratio"], size)
        defocus = np.clip(defocus / DEFOCUS_UNIT, -1.0, 1.0)
        coarse = targets.resize_bilinear(step["bokeh_coarse"], size)
        top, left = self._corner(size, self.crop)
        window = (slice(top, top + self.crop), slice(left, left + self.crop))
        return (_chw(step["image"][window]), _chw(defocus[window]), _chw(coarse[window]),
                gamma, _chw(step["bokeh"][window]), _chw(step["fusion_mask"][window]))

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
