"""The arrays one network item is cut from: ARNet's level, or one IUNet step, of one sample.

A *level* is what ``datagen.dataset.targets`` derives for one network at one
scale, computed on its own (an IUNet item needs one pyramid step, not all of
them) and extended with the input defocus of every stored corrupted
disparity at that scale:

* ARNet (ratio 1/s, s = max(max|S| / 10, 1)): ``image`` (display, H'xW'x3),
  ``defocus`` (px at that scale), ``bokeh`` (display), ``error_map``.
* IUNet step k (ratio r_k): ``image``, ``defocus``, ``bokeh_coarse`` (display
  ground truth at r_k / 2), ``bokeh`` (display target), ``fusion_mask``.
* both: ``defocus_corrupted`` (C x H' x W'), ``Lens.signed_defocus`` of each
  stored corrupted disparity, resampled as ``defocus`` is.

The packed copy (``datagen.dataset.pack``) stores exactly these arrays; the
EXR path computes them per item, so both paths cut items from the same
numbers. ``level_sizes`` gives every level's size from a sidecar alone, so a
loader can drop the levels a crop cannot fit before reading any pixels.

References: Peng et al., "BokehMe: When Neural Rendering Meets Classical
Rendering", CVPR 2022, Sec. 3.3 (adaptive resizing, IUNet) and the
supplement's Sec. 3 (corrupted disparities).
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from datagen.dataset import targets
from renderers.scene import Lens

Network = Literal["arnet", "iunet"]

#: Arrays of a level, per network, in the order the torch tuples use them.
FIELDS = {"arnet": ("image", "defocus", "bokeh", "error_map", "defocus_corrupted"),
          "iunet": ("image", "defocus", "bokeh_coarse", "bokeh", "fusion_mask", "defocus_corrupted")}
#: ``BokehDataset.read`` keys a level is computed from (``disparity_corrupted`` only when asked for).
INPUTS = {"arnet": ("aif_linear", "bokeh_linear", "defocus", "error_map"),
          "iunet": ("aif_linear", "bokeh_linear", "defocus", "defocus_dilated")}


def level_count(network: Network, scale: float) -> int:
    """How many levels a sample of adaptive scale ``scale`` has for ``network``."""
    return 1 if network == "arnet" else len(targets.iunet_ratios(scale))


def level_ratio(network: Network, scale: float, level: int) -> float:
    """Resolution of ``level`` as a fraction of full resolution."""
    return 1.0 / scale if network == "arnet" else targets.iunet_ratios(scale)[level]


def level_sizes(network: Network, scale: float, shape: tuple[int, int]) -> list[dict]:
    """Per level, ``{"size": (h, w)}`` and for IUNet also ``"coarse_size"`` (of ``bokeh_coarse``)."""
    sizes = []
    for level in range(level_count(network, scale)):
        ratio = level_ratio(network, scale, level)
        entry = {"size": targets.size_at(shape, ratio)}
        if network == "iunet":
            entry["coarse_size"] = targets.size_at(shape, ratio / 2)
        sizes.append(entry)
    return sizes


def channels_first(name: str, array: np.ndarray) -> np.ndarray:
    """A level array in C x h x w layout (maps get one channel; ``defocus_corrupted`` already is)."""
    if array.ndim == 2:
        return array[None]
    return array if name == "defocus_corrupted" else array.transpose(2, 0, 1)


def compute_level(sample: dict, network: Network, level: int, corrupted: bool = True) -> dict:
    """Level ``level`` of ``network`` for a sample read by ``BokehDataset.read`` with
    ``INPUTS[network]`` (plus ``disparity_corrupted`` when ``corrupted``); float32 arrays."""
    scale = targets.adaptive_scale(sample["defocus"])
    ratio = level_ratio(network, scale, level)
    shape = sample["defocus"].shape
    size = targets.size_at(shape, ratio)
    gamma = sample["gamma"]
    if network == "arnet":
        out = targets.arnet_targets(sample["aif_linear"], sample["bokeh_linear"], sample["defocus"],
                                    sample["error_map"], gamma)
        out.pop("scale")
    else:
        # Step ``level`` of targets.iunet_targets, alone (tests/test_dataset_levels.py pins the equality).
        out = {"image": targets.colour_at(sample["aif_linear"], gamma, size),
               "defocus": targets.defocus_at(sample["defocus"], ratio, size),
               "bokeh_coarse": targets.colour_at(sample["bokeh_linear"], gamma, targets.size_at(shape, ratio / 2)),
               "bokeh": targets.colour_at(sample["bokeh_linear"], gamma, size),
               "fusion_mask": targets.fusion_mask(targets.defocus_at(sample["defocus_dilated"], ratio, size))}
    stored = sample.get("disparity_corrupted") if corrupted else None
    if stored is not None and len(stored):
        lens = Lens(K=sample["lens"]["K"], focus_disparity=sample["lens"]["focus_disparity"], gamma=gamma)
        out["defocus_corrupted"] = np.stack([
            targets.defocus_at(lens.signed_defocus(disparity).astype(np.float32), ratio, size)
            for disparity in stored])
    else:
        out["defocus_corrupted"] = np.zeros((0, *size), np.float32)
    return out
