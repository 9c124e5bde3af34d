"""Second pass: spend more rays where the pilot's estimated display error is large.

The metric the ground truth is judged by is PSNR on the display image
``clip(linear ** (1 / gamma), 0, 1)``, and its error concentrates in few
pixels (rims of blurred HDR highlights, dark occlusion edges: on the
benchmark scene the worst 1 % of the pixels hold most of the squared error
of a CoC-area budget). So after the pilot pass (the CoC-area budget of
``budget.samples_for_radius``) each pixel's per-ray display noise is
estimated from its two independent halves A and B,

    e_i = mean_RGB |D(A) - D(B)| / 2,   D(v) = clip(v ** (1/gamma), 0, 1),
    sigma_i ~ e_i sqrt(n_i),

smoothed over a 5x5 box (a single |A - B| is a one-degree-of-freedom
estimate; error is spatially coherent), and a total of
``REFINE_FACTOR x pilot rays`` more is shared so that the total count is
proportional to sigma_i: the allocation that minimises the sum of
sigma_i^2 / n_i (the image MSE) for a fixed total. Counts only grow, stay
even, and are a deterministic function of the pilot, so the result stays
independent of threads and tiling.
"""
from __future__ import annotations

import cv2
import numpy as np

#: Refinement rays as a multiple of the pilot's: the pilot takes 1/3 of the budget.
REFINE_FACTOR = 2.0
_SMOOTHING = 5


def display_half_error(sums: np.ndarray, samples: np.ndarray, gamma: float) -> np.ndarray:
    """mean_RGB |D(A) - D(B)| / 2 per pixel, from per-half sums (H, W, 2, 4)."""
    per_half = np.maximum(samples // 2, 1)[..., None]
    exponent = 1.0 / gamma
    half_a = np.clip(np.maximum(sums[:, :, 0, :3] / per_half, 0.0) ** exponent, 0.0, 1.0)
    half_b = np.clip(np.maximum(sums[:, :, 1, :3] / per_half, 0.0) ** exponent, 0.0, 1.0)
    return (np.abs(half_a - half_b).mean(axis=2) / 2.0).astype(np.float32)


def refined_samples(sums: np.ndarray, samples: np.ndarray, gamma: float) -> np.ndarray:
    """New per-pixel ray totals (int32, even where > 1, never below the pilot's)."""
    traced = samples >= 2
    if not traced.any():
        return samples
    sigma_sq = np.where(traced, display_half_error(sums, samples, gamma) ** 2 * samples, 0.0)
    sigma = np.sqrt(np.maximum(cv2.blur(sigma_sq.astype(np.float32), (_SMOOTHING, _SMOOTHING)), 0.0))
    sigma = np.where(traced, sigma, 0.0)
    if sigma.sum() == 0.0:
        return samples
    total = (1.0 + REFINE_FACTOR) * samples[traced].sum(dtype=np.float64)
    wanted = 2 * np.ceil(total * sigma / sigma.sum(dtype=np.float64) / 2.0)
    return np.where(traced, np.maximum(samples, wanted), samples).astype(np.int32)
