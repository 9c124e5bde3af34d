"""Training targets of BokehMe's neural renderer (ARNet and IUNet), derived from full-resolution data.

The dataset stores every variant at full resolution only; these functions
derive the multi-scale samples exactly and deterministically, so the loader
(``datagen.dataset``) yields them and no consumer reimplements them.
``docs/dataset-format.md`` states the same rules. By default every number
follows BokehMe's inference code (``demo.py`` of the public release), so a
network trained on these samples sees at training what it sees at inference.

Scales (BokehMe's adaptive rendering), with S the full-resolution signed
defocus in pixels and H x W the full size:

* ``s = max(max|S| / 10, 1)`` (``adaptive_scale``). ARNet runs on an
  ``floor(H / s) x floor(W / s)`` level (demo.py's ``scale_factor = 1/s``
  resize) with defocus ``S / s``, so it never sees more than
  ``ARNET_MAX_BLUR`` = 10 px of blur.
* IUNet runs ``int(log2 s)`` intermediate steps ``k = 0, 1, ...`` at ratio
  ``r_k = 2^(k+1) / s``, size ``int(r_k H) x int(r_k W)``, then one final
  step at full resolution, always, also when s = 1 (``iunet_levels``). Each
  step's coarse input is the previous level's bokeh (ARNet's level for the
  first step), so consecutive sizes are about, not exactly, x2 apart (and
  equal at s = 1, or twice full resolution when s is a power of 2, as in
  demo.py). Levels are at least 1 px (demo.py would fail on an empty one).
* Defocus at ratio r is ``r * resize(S)`` (pixels at that scale).

Resampling (``Resampling``):

* ``"bilinear"`` (default, demo.py's): bilinear interpolation with
  ``align_corners=True`` (PyTorch's convention: the corner pixel centres of
  both grids coincide; a 1-pixel axis samples the first pixel) on display
  values and on the maps. The ground truth at a level is the full-resolution
  ground truth resized the same way as the input, so an in-focus region's
  target equals its input at every level.
* ``"area"``: area averaging (``cv2.INTER_AREA``) in linear light
  (``display ** gamma``, averaged, back to display) and of the maps: the
  mean of the light over a coarser pixel's footprint.

Fusion mask of a step (demo.py's trust region of IUNet): the indicator of
``|S_dilated| < 10`` px at that level, blurred by a normalised Gaussian of
kernel radius ``r = round(0.005 (h + w))`` px (half to even, as Python
rounds) and ``sigma = 0.3 (r - 1) + 0.8``, over a ``(2r + 1)^2`` window with
replicated borders; r = 0 leaves the indicator as it is. At the final step
with s = 1 it is all ones (IUNet's output is used everywhere).

References: Peng et al., BokehMe: When Neural Rendering Meets Classical
Rendering, CVPR 2022 (adaptive rendering, Sec. 3.3 of the paper), and its
public ``demo.py``.
"""
from __future__ import annotations

import math
from typing import Literal, NamedTuple

import cv2
import numpy as np

from renderers.color import to_display, to_linear

#: Largest blur (px) ARNet sees; s = max(max|S| / ARNET_MAX_BLUR, 1).
ARNET_MAX_BLUR = 10.0
#: Fusion-mask kernel radius, as a fraction of (height + width) at the step's level (demo.py).
FUSION_RADIUS_FRACTION = 0.005

Resampling = Literal["bilinear", "area"]
RESAMPLINGS: tuple[Resampling, ...] = ("bilinear", "area")


def adaptive_scale(signed_defocus: np.ndarray) -> float:
    """BokehMe's s = max(max|S| / 10, 1) for a full-resolution signed defocus map (px)."""
    return max(float(np.abs(signed_defocus).max()) / ARNET_MAX_BLUR, 1.0)


def arnet_size(shape: tuple[int, ...], scale: float) -> tuple[int, int]:
    """(height, width) of ARNet's level: ``floor(H / s) x floor(W / s)`` (demo.py's
    ``scale_factor = 1 / s``), at least 1 px."""
    factor = 1.0 / scale
    return max(1, math.floor(shape[0] * factor)), max(1, math.floor(shape[1] * factor))


class IUNetLevel(NamedTuple):
    """One IUNet step: its resolution ``ratio``, its ``size`` (height, width) and the
    ``coarse_size`` of its coarse input (the previous step's size, ARNet's for the first)."""

    ratio: float
    size: tuple[int, int]
    coarse_size: tuple[int, int]


def iunet_levels(shape: tuple[int, ...], scale: float) -> list[IUNetLevel]:
    """IUNet's steps, coarse to fine: ``int(log2 s)`` steps at ``r_k = 2^(k+1) / s``,
    size ``int(r_k H) x int(r_k W)`` (at least 1 px), then the final full-resolution
    step (ratio 1, size H x W). Depends on the shape and s only (no pixels needed)."""
    levels, coarse = [], arnet_size(shape, scale)
    for k in range(int(np.log2(scale))):
        ratio = 2 ** (k + 1) / scale
        size = (max(1, int(ratio * shape[0])), max(1, int(ratio * shape[1])))
        levels.append(IUNetLevel(ratio, size, coarse))
        coarse = size
    levels.append(IUNetLevel(1.0, (int(shape[0]), int(shape[1])), coarse))
    return levels


def resize_bilinear(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of ``array`` ((H, W) or (H, W, C)) to ``size`` with ``align_corners=True``.

    Output pixel i of n samples input coordinate ``i (N - 1) / (n - 1)`` (0 when
    n = 1), interpolated linearly between its two neighbours, along each axis.
    """
    array = np.asarray(array, dtype=np.float32)
    if array.shape[:2] == tuple(size):
        return array.copy()
    for axis, (old, new) in enumerate(zip(array.shape[:2], size)):
        if old == new:
            continue
        # float32 coordinates, as PyTorch computes them for float32 input (same rounding).
        step = np.float32(old - 1) / np.float32(new - 1) if new > 1 else np.float32(0.0)
        position = np.arange(new, dtype=np.float32) * step
        low = np.minimum(position.astype(np.intp), old - 1)
        high = np.minimum(low + 1, old - 1)
        weight = position - low.astype(np.float32)
        weight = weight.reshape((-1,) + (1,) * (array.ndim - 1 - axis))
        array = (np.take(array, low, axis=axis) * (1 - weight)
                 + np.take(array, high, axis=axis) * weight)
    return np.ascontiguousarray(array, dtype=np.float32)


def resize_area(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-average ``array`` ((H, W) or (H, W, C)) to ``size`` = (height, width), float32."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.shape[:2] == tuple(size):
        return array.copy()
    return cv2.resize(array, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def resize_map(array: np.ndarray, size: tuple[int, int], resampling: Resampling = "bilinear") -> np.ndarray:
    """A map (error map, mask, defocus in full-resolution px) resized to ``size``."""
    if resampling == "bilinear":
        return resize_bilinear(array, size)
    if resampling == "area":
        return resize_area(array, size)
    raise ValueError(f"resampling = {resampling!r}: use one of {', '.join(RESAMPLINGS)}")


def colour_at(display: np.ndarray, gamma: float, size: tuple[int, int],
              resampling: Resampling = "bilinear") -> np.ndarray:
    """Display colour at ``size``: bilinear on display values, or area-averaged in linear light."""
    if resampling == "area":
        return to_display(resize_area(to_linear(display, gamma), size), gamma)
    return resize_map(display, size, resampling)


def defocus_at(defocus: np.ndarray, ratio: float, size: tuple[int, int],
               resampling: Resampling = "bilinear") -> np.ndarray:
    """Signed (or dilated) defocus at resolution ``ratio``: ``ratio * resize(S)``, px at that level."""
    return resize_map(defocus, size, resampling) * np.float32(ratio)


def fusion_mask(dilated_defocus: np.ndarray) -> np.ndarray:
    """demo.py's fusion mask for a dilated defocus map at its own level (px): the indicator of
    |S_dilated| < 10 px blurred by the Gaussian of radius round(0.005 (h + w)), in [0, 1]."""
    mask = (np.abs(dilated_defocus) < ARNET_MAX_BLUR).astype(np.float32)
    radius = int(round(FUSION_RADIUS_FRACTION * (mask.shape[0] + mask.shape[1])))
    if radius == 0:
        return mask
    sigma = 0.3 * (radius - 1) + 0.8
    offsets = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-offsets ** 2 / (2 * sigma ** 2))
    # The 2-D kernel exp(-(x^2 + y^2) / 2 sigma^2) normalised over the square is this product.
    kernel = (kernel / kernel.sum()).astype(np.float32)
    blurred = cv2.sepFilter2D(mask, cv2.CV_32F, kernel, kernel, borderType=cv2.BORDER_REPLICATE)
    return np.clip(blurred, 0.0, 1.0)  # the float32 kernel sums to 1 only within rounding


def arnet_targets(image, bokeh, defocus, error_map, gamma, resampling: Resampling = "bilinear") -> dict:
    """ARNet's sample on its level (ratio 1/s): display input ``image``, ``defocus``
    (px at that level, |S / s| <= 10), display ground truth ``bokeh``, ``error_map``.

    ``image`` and ``bokeh`` are the full-resolution display channels of the
    variant, ``defocus`` its signed defocus (px), ``error_map`` Alg. 1's E*.
    """
    scale = adaptive_scale(defocus)
    size = arnet_size(defocus.shape, scale)
    return {"scale": scale,
            "image": colour_at(image, gamma, size, resampling),
            "defocus": defocus_at(defocus, 1.0 / scale, size, resampling),
            "bokeh": colour_at(bokeh, gamma, size, resampling),
            "error_map": resize_map(error_map, size, resampling)}


def iunet_step(image, bokeh, defocus, defocus_dilated, gamma, step: int,
               resampling: Resampling = "bilinear") -> dict:
    """IUNet's step ``step`` (0-based index into ``iunet_levels``; -1 = the final one).

    A dict of ``ratio``, display ``image``, ``defocus`` (px at that level),
    ``bokeh_coarse`` (the display ground truth on the previous level: the
    step's coarse input), the display ground truth ``bokeh`` (its target) and
    the ``fusion_mask``, all on the step's level except ``bokeh_coarse``.
    """
    ratio, size, coarse_size = iunet_levels(defocus.shape, adaptive_scale(defocus))[step]
    return {"ratio": ratio,
            "image": colour_at(image, gamma, size, resampling),
            "defocus": defocus_at(defocus, ratio, size, resampling),
            "bokeh_coarse": colour_at(bokeh, gamma, coarse_size, resampling),
            "bokeh": colour_at(bokeh, gamma, size, resampling),
            "fusion_mask": fusion_mask(defocus_at(defocus_dilated, ratio, size, resampling))}


def iunet_targets(image, bokeh, defocus, defocus_dilated, gamma,
                  resampling: Resampling = "bilinear") -> list[dict]:
    """Every IUNet step of the variant, coarse to fine (``iunet_step`` for each level)."""
    count = len(iunet_levels(defocus.shape, adaptive_scale(defocus)))
    return [iunet_step(image, bokeh, defocus, defocus_dilated, gamma, step, resampling)
            for step in range(count)]
