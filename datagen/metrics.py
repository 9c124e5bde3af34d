"""Image-error and cost metrics shared by the benches and the verification experiments.

Every error is measured on the *display* image ``clip(linear ** (1/gamma), 0, 1)``
(``renderers.color.to_display``, then clipped to [0, 1]), the image a
person or a network sees, with peak value 1. Inputs are linear HDR renders,
premultiplied over black, (H, W, 3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from renderers.color import to_display


def display_clipped(linear: np.ndarray, gamma: float) -> np.ndarray:
    """float64 display image in [0, 1] of a linear render."""
    return np.clip(to_display(linear, gamma), 0.0, 1.0).astype(np.float64)


def psnr_display(image, reference, gamma=2.2) -> float:
    """PSNR (dB, peak 1) of ``image`` against ``reference`` on the clipped display image."""
    return psnr_from_mse(float(np.mean((display_clipped(image, gamma) - display_clipped(reference, gamma)) ** 2)))


def time_to_reach(points, target):
    """Interpolated seconds to reach ``target`` dB from (seconds, psnr) points, or None.

    log(time) is interpolated linearly in PSNR between the two points that
    bracket the target; if the cheapest point already reaches it, its time.
    """
    points = sorted(points)
    if points and points[0][1] >= target:
        return points[0][0]
    for (t0, p0), (t1, p1) in zip(points, points[1:]):
        if p0 < target <= p1:
            w = (target - p0) / (p1 - p0)
            return math.exp((1 - w) * math.log(t0) + w * math.log(t1))
    return None


@dataclass(frozen=True)
class ErrorMetrics:
    """Errors of one display image against a reference, both clipped to [0, 1], peak 1.

    psnr, rmse: over every pixel and channel. ssim: skimage's SSIM (7 x 7
    window, RGB as channels, data range 1). max_abs: the largest |difference|
    of any channel. psnr_edges / psnr_smooth: PSNR over the depth-edge region
    (``depth_edge_region``) and over the rest; None where a region is empty.
    """

    psnr: float
    rmse: float
    ssim: float
    max_abs: float
    psnr_edges: float | None
    psnr_smooth: float | None


def error_metrics(display: np.ndarray, reference: np.ndarray, edge_region: np.ndarray) -> ErrorMetrics:
    """ErrorMetrics of ``display`` against ``reference`` ((H, W, 3) in [0, 1]); edge_region (H, W) bool."""
    from skimage.metrics import structural_similarity

    squared = (np.asarray(display, np.float64) - reference) ** 2
    per_pixel = squared.mean(axis=2)
    mse = float(per_pixel.mean())
    return ErrorMetrics(
        psnr=psnr_from_mse(mse), rmse=math.sqrt(mse),
        ssim=float(structural_similarity(display, reference, data_range=1.0, channel_axis=2)),
        max_abs=float(np.sqrt(squared.max())),
        psnr_edges=_region_psnr(per_pixel, edge_region), psnr_smooth=_region_psnr(per_pixel, ~edge_region))


def depth_edge_region(disparity: np.ndarray, signed_defocus: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels within the larger blur radius of a depth boundary.

    This is where Alg. 1's target error map E* (``renderers.error_map``, default
    zeta, delta1, delta2) is non-zero: the pixels that light from both sides
    of a depth edge can reach, which Alg. 2 cannot get right.
    """
    from renderers.error_map import target_error_map

    return target_error_map(disparity, signed_defocus) > 0.0


def _region_psnr(per_pixel_mse: np.ndarray, region: np.ndarray) -> float | None:
    return psnr_from_mse(float(per_pixel_mse[region].mean())) if region.any() else None


def psnr_from_mse(mse: float) -> float:
    """PSNR in dB for peak 1; infinite for a perfect match."""
    return float("inf") if mse == 0.0 else 10.0 * math.log10(1.0 / mse)
