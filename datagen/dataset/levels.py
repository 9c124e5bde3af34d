"""The arrays one network item is cut from: ARNet's level, or one IUNet step, of one sample.

A *level* is what ``datagen.dataset.targets`` derives for one network at one
scale, computed on its own (an IUNet item needs one pyramid step, not all of
them: ``targets.iunet_step``) and extended with the input defocus of every
stored corrupted disparity at that scale:

* ARNet (ratio 1/s, s = max(max|S| / 10, 1)): ``image`` (display, h x w x 3),
  ``defocus`` (px at that scale), ``bokeh`` (display), ``error_map``.
* IUNet step k: ``image``, ``defocus``, ``bokeh_coarse`` (the display ground
  truth on the previous level, upsampled to this one: bilinear,
  ``align_corners=True``, as demo.py upsamples IUNet's coarse input),
  ``bokeh`` (display target), ``fusion_mask``; all h x w.
* both: ``defocus_corrupted`` (C x h x w), ``Lens.signed_defocus`` of each
  stored corrupted disparity, resampled as ``defocus`` is.

The packed copy (``datagen.dataset.pack``) stores exactly these arrays; the
EXR path computes them per item, so both paths cut items from the same
numbers. ``level_sizes`` gives every level's size and ratio from the shape
and s alone, so a loader can drop the levels a crop cannot fit before
reading any pixels.

References: Peng et al., "BokehMe: When Neural Rendering Meets Classical
Rendering", CVPR 2022, Sec. 3.3 (adaptive rendering, IUNet), its public
``demo.py``, and the supplement's Sec. 3 (corrupted disparities).
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from datagen.dataset import targets
from renderers.scene import Lens

Network = Literal["arnet", "iunet"]
NETWORKS: tuple[Network, ...] = ("arnet", "iunet")

#: Arrays of a level, per network, in the order the torch tuples use them.
FIELDS = {"arnet": ("image", "defocus", "bokeh", "error_map", "defocus_corrupted"),
          "iunet": ("image", "defocus", "bokeh_coarse", "bokeh", "fusion_mask", "defocus_corrupted")}
#: ``BokehDataset.read`` keys a level is computed from (``disparity_corrupted`` only when asked
#: for): all in ``variant_NN.exr``, so the EXR path opens ``scene.exr`` only for stored copies.
INPUTS = {"arnet": ("image", "bokeh", "defocus", "error_map"),
          "iunet": ("image", "bokeh", "defocus", "defocus_dilated")}


def level_sizes(network: Network, scale: float, shape: tuple[int, int]) -> list[dict]:
    """Per level of ``network`` for a sample of adaptive scale ``scale`` and full ``shape``:
    ``{"ratio": r, "size": (h, w)}`` (ARNet has one level; IUNet one per step, coarse to fine)."""
    if network == "arnet":
        return [{"ratio": 1.0 / scale, "size": targets.arnet_size(shape, scale)}]
    return [{"ratio": level.ratio, "size": level.size} for level in targets.iunet_levels(shape, scale)]


def largest_crop(size: tuple[int, int]) -> int:
    """The largest even square crop (px) a level of ``size`` = (height, width) holds.

    The torch loader keeps a (sample, level) item for crop ``c`` iff
    ``largest_crop(size) >= c`` (crops are even: ARNet's space-to-depth by 2),
    so this is the rule that decides which crops a dataset serves.
    """
    smallest = min(size)
    return smallest - smallest % 2


def channels_first(name: str, array: np.ndarray) -> np.ndarray:
    """A level array in C x h x w layout (maps get one channel; ``defocus_corrupted`` already is)."""
    if array.ndim == 2:
        return array[None]
    return array if name == "defocus_corrupted" else array.transpose(2, 0, 1)


def compute_level(sample: dict, network: Network, level: int, corrupted: bool = True,
                  resampling: targets.Resampling = "bilinear") -> dict:
    """Level ``level`` of ``network`` for a sample read by ``BokehDataset.read`` with
    ``INPUTS[network]`` (plus ``disparity_corrupted`` when ``corrupted``); float32, h x w (x 3)."""
    gamma = sample["gamma"]
    if network == "arnet":
        out = targets.arnet_targets(sample["image"], sample["bokeh"], sample["defocus"],
                                    sample["error_map"], gamma, resampling)
        ratio = 1.0 / out.pop("scale")
    else:
        out = targets.iunet_step(sample["image"], sample["bokeh"], sample["defocus"],
                                 sample["defocus_dilated"], gamma, level, resampling)
        ratio = out.pop("ratio")
    size = out["bokeh"].shape[:2]
    if network == "iunet":
        out["bokeh_coarse"] = targets.resize_bilinear(out["bokeh_coarse"], size)
    stored = sample.get("disparity_corrupted") if corrupted else None
    if stored is not None and len(stored):
        lens = Lens(K=sample["lens"]["K"], focus_disparity=sample["lens"]["focus_disparity"], gamma=gamma)
        out["defocus_corrupted"] = np.stack([
            targets.defocus_at(lens.signed_defocus(disparity).astype(np.float32), ratio, size, resampling)
            for disparity in stored])
    else:
        out["defocus_corrupted"] = np.zeros((0, *size), np.float32)
    return out
