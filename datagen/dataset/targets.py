"""Training targets of BokehMe's neural renderer (ARNet and IUNet), derived from full-resolution data.

The dataset stores every variant at full resolution only; these functions
derive the multi-scale targets exactly and deterministically, so the loader
(``datagen.dataset``) yields them and no consumer reimplements them.
``docs/dataset-format.md`` states the same rules.

Scales (BokehMe's adaptive rendering):

* ARNet runs at ``1/s`` of the full resolution with ``s = max(max|S| / 10, 1)``
  (S the full-resolution signed defocus, pixels), so it never sees more than
  ``ARNET_MAX_BLUR`` = 10 px of blur.
* IUNet upsamples x2 per step: steps ``k = 1 .. ceil(log2 s)`` have ratio
  ``r_k = min(2^k / s, 1)`` of the full resolution (the last step ends at full
  resolution; that is floor(log2 s) + 1 steps unless s is a power of 2). Step
  k's input bokeh is the ground truth at ratio ``r_k / 2`` (for k < n that is
  step k-1's scale, for k = 1 ARNet's), so every step is an exact x2 pair.

Resampling: a ground truth rendered at full resolution and area-averaged is
the right ground truth at a coarser scale (a coarser pixel is the mean of
the light over its footprint). So colours are area-averaged in *linear*
light (``cv2.INTER_AREA``) and only then turned into display values with the
variant's gamma. Maps (defocus, dilated defocus, error map) are area-averaged
too; defocus is in pixels, so at ratio r it is also multiplied by r (S / s).
Sizes at ratio r are ``max(1, round(r * H)) x max(1, round(r * W))``.

The fusion mask of a step is BokehMe's trust region of IUNet: the indicator
of ``|S_dilated| < 10`` px at that scale, Gaussian-blurred with
``sigma = FUSION_SIGMA_FRACTION * (h + w)`` pixels (our choice; the paper
gives no value), in [0, 1].
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from renderers.color import to_display

#: Largest blur (px) ARNet sees; s = max(max|S| / ARNET_MAX_BLUR, 1).
ARNET_MAX_BLUR = 10.0
#: Fusion-mask blur, as a fraction of (height + width) at the step's scale.
FUSION_SIGMA_FRACTION = 0.005


def adaptive_scale(signed_defocus: np.ndarray) -> float:
    """BokehMe's s = max(max|S| / 10, 1) for a full-resolution signed defocus map (px)."""
    return max(float(np.abs(signed_defocus).max()) / ARNET_MAX_BLUR, 1.0)


def iunet_ratios(scale: float) -> list[float]:
    """Resolution ratios r_k = min(2^k / s, 1), k = 1 .. ceil(log2 s), of IUNet's steps."""
    steps = math.ceil(math.log2(scale) - 1e-12) if scale > 1.0 else 0
    return [min(2.0 ** k / scale, 1.0) for k in range(1, steps + 1)]


def size_at(shape: tuple[int, ...], ratio: float) -> tuple[int, int]:
    """(height, width) of a full-resolution ``shape`` at resolution ``ratio``."""
    return max(1, round(ratio * shape[0])), max(1, round(ratio * shape[1]))


def area_resize(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-average ``array`` ((H, W) or (H, W, C)) to ``size`` = (height, width), float32."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.shape[:2] == tuple(size):
        return array.copy()
    return cv2.resize(array, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def colour_at(linear: np.ndarray, gamma: float, size: tuple[int, int]) -> np.ndarray:
    """Display colour at ``size``: area average in linear light, then ``** (1 / gamma)``."""
    return to_display(area_resize(linear, size), gamma)


def defocus_at(defocus: np.ndarray, ratio: float, size: tuple[int, int]) -> np.ndarray:
    """Signed (or dilated) defocus at resolution ``ratio``: area average times ratio (px at that scale)."""
    return area_resize(defocus, size) * np.float32(ratio)


def fusion_mask(dilated_defocus: np.ndarray) -> np.ndarray:
    """Blurred indicator of |S_dilated| < 10 px (IUNet's trust region), for a map at its own scale."""
    mask = (np.abs(dilated_defocus) < ARNET_MAX_BLUR).astype(np.float32)
    sigma = FUSION_SIGMA_FRACTION * (mask.shape[0] + mask.shape[1])
    return cv2.GaussianBlur(mask, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REPLICATE)


def arnet_targets(aif_linear, bokeh_linear, defocus, error_map, gamma) -> dict:
    """ARNet's sample at scale 1/s: display image, defocus (px, |S/s| <= 10), display GT, error map."""
    scale = adaptive_scale(defocus)
    size = size_at(defocus.shape, 1.0 / scale)
    return {"scale": scale,
            "image": colour_at(aif_linear, gamma, size),
            "defocus": defocus_at(defocus, 1.0 / scale, size),
            "bokeh": colour_at(bokeh_linear, gamma, size),
            "error_map": area_resize(error_map, size)}


def iunet_targets(aif_linear, bokeh_linear, defocus, defocus_dilated, gamma) -> list[dict]:
    """IUNet's steps, coarse to fine: each a dict of ratio, display image, defocus (px at that
    scale), the display GT at half that resolution (``bokeh_coarse``), the display GT target
    and the fusion mask."""
    steps = []
    for ratio in iunet_ratios(adaptive_scale(defocus)):
        size = size_at(defocus.shape, ratio)
        steps.append({"ratio": ratio,
                      "image": colour_at(aif_linear, gamma, size),
                      "defocus": defocus_at(defocus, ratio, size),
                      "bokeh_coarse": colour_at(bokeh_linear, gamma, size_at(defocus.shape, ratio / 2)),
                      "bokeh": colour_at(bokeh_linear, gamma, size),
                      "fusion_mask": fusion_mask(defocus_at(defocus_dilated, ratio, size))})
    return steps
