"""The target error map E* (Alg. 1, Eqs. 30-32): where Alg. 2 is expected to be wrong.

E* is the spatially variant dilation of the depth-boundary mask:

1. Sobel (3 x 3, ``cv2``, replicated border) on the disparity gives G^x, G^y
   and ``G = hypot(G^x, G^y)``; the boundary mask is ``M = 1(G > zeta)``
   (Eq. 30).
2. For each boundary pixel p_i, two samples one pixel along the gradient on
   either side, rounded to the nearest pixel (Eq. 31, and Eq. 32 with the
   misprint fixed: the paper swaps G^x and G^y there; the mirror of Eq. 31
   is ``(x_i - G^x/G, y_i - G^y/G)``). ``r_min``, ``r_max`` are the smaller
   and larger of ``|S|`` at the two samples.
3. Every pixel p_j within ``r_max`` of p_i gets
   ``e_ij = (1 - alpha^delta1) (1/2 + 1/2 tanh(10 (delta2 - beta)))`` with
   ``alpha = l_ij / r_max``, ``beta = r_min / r_max`` (Eq. 26), and
   ``E*_j = max(E*_j, e_ij)``. The paper traverses the square
   ``[-r_max, r_max]^2``; its corners have alpha > 1, so e_ij <= 0 there and
   they never raise the max: the disc ``l_ij <= r_max`` traversed here gives
   the same map. A boundary with ``r_max = 0`` (in focus on both sides)
   has no blur and so no error; it adds nothing.

Units: disparity normalised to [0, 1] (1 = nearest); signed defocus in pixels
(positive in front of the focus, only |S| is used); output float32 in [0, 1],
0 away from depth edges.

The threshold. The 3 x 3 Sobel of a disparity step of height Dd is 4 Dd in
any resolution, while a smooth plane whose disparity changes by Dd across
the whole image (``N = max(H, W)`` pixels) gives ``8 Dd / N``. zeta is
therefore given *relative to image size*: the mask keeps
``G > 8 zeta / N``, i.e. gradients steeper than a plane that spans zeta
full disparity ranges across the frame. The default zeta = 4 leaves planes
spanning the whole [0, 1] range (the Sec. 3 background) unmarked with a 4x
margin, and marks steps of ``Dd > 8 / N`` (0.016 at 512 px).
"""
from __future__ import annotations

import math

import cv2
import numba
import numpy as np

from renderers.errors import InvalidInput

#: Default boundary threshold, in full disparity ranges per image size (see above).
DEFAULT_ZETA = 4.0


def boundary_threshold(height: int, width: int, zeta: float = DEFAULT_ZETA) -> float:
    """Sobel-magnitude threshold of Eq. 30 for a zeta given relative to image size."""
    return 8.0 * zeta / max(height, width)


def target_error_map(disparity, signed_defocus, delta1=4.0, delta2=2.0 / 3.0, zeta=DEFAULT_ZETA):
    """Alg. 1: the target error map E* (H, W) float32 in [0, 1].

    disparity: (H, W) normalised disparity in [0, 1].
    signed_defocus: (H, W) S = K (d - d_f) in pixels.
    delta1, delta2: Alg. 1's shape parameters (Table 1's best: 4 and 2/3).
    zeta: boundary threshold in full disparity ranges per image size.
    """
    disparity = np.asarray(disparity)
    defocus = np.asarray(signed_defocus)
    if disparity.ndim != 2 or disparity.size == 0:
        raise InvalidInput(f"disparity must be a non-empty (H, W) array, got shape {disparity.shape}")
    if defocus.shape != disparity.shape:
        raise InvalidInput(f"signed_defocus has shape {defocus.shape} but disparity is "
                           f"{disparity.shape}: pass one value per pixel")
    if not (np.all(np.isfinite(disparity)) and np.all(np.isfinite(defocus))):
        raise InvalidInput("disparity or signed_defocus holds NaN or infinite values")
    if disparity.min() < 0.0 or disparity.max() > 1.0:
        raise InvalidInput(f"disparity spans [{disparity.min():.4g}, {disparity.max():.4g}]: "
                           "normalise it to [0, 1] (1 = nearest)")
    for name, value in (("delta1", delta1), ("delta2", delta2), ("zeta", zeta)):
        if not math.isfinite(value):
            raise InvalidInput(f"{name} = {value!r} must be finite")
    if delta1 <= 0.0:
        raise InvalidInput(f"delta1 = {delta1}: use delta1 > 0 (Table 1's best is 4)")
    if zeta < 0.0:
        raise InvalidInput(f"zeta = {zeta}: use zeta >= 0 (full disparity ranges per image size)")
    disparity = disparity.astype(np.float32)
    grad_x = cv2.Sobel(disparity, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    grad_y = cv2.Sobel(disparity, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    threshold = boundary_threshold(*disparity.shape, zeta)
    sources = _boundary_sources(grad_x.astype(np.float64), grad_y.astype(np.float64), threshold,
                                np.abs(defocus).astype(np.float64), float(delta2))
    # The max is order-free, so sources are visited by radius: each radius's disc profile is built once.
    order = np.argsort(sources[:, 2], kind="stable")
    error = np.zeros(disparity.shape, np.float32)
    _dilate_sources(sources[order], float(delta1), error)
    return error


@numba.njit(cache=True)
def _boundary_sources(grad_x, grad_y, threshold, radius, delta2):
    """Rows (y, x, r_max, side weight) of the boundary pixels of Eq. 30 with r_max > 0 (Eqs. 31, 32, 26)."""
    height, width = radius.shape
    sources = np.empty((height * width, 4))
    count = 0
    for y in range(height):
        for x in range(width):
            magnitude = math.hypot(grad_x[y, x], grad_y[y, x])
            if not magnitude > threshold:
                continue
            step_x = grad_x[y, x] / magnitude
            step_y = grad_y[y, x] / magnitude
            # Eqs. 31, 32 (mirrored), rounded to the nearest pixel, kept in the frame.
            x_plus = min(max(int(math.floor(x + step_x + 0.5)), 0), width - 1)
            y_plus = min(max(int(math.floor(y + step_y + 0.5)), 0), height - 1)
            x_minus = min(max(int(math.floor(x - step_x + 0.5)), 0), width - 1)
            y_minus = min(max(int(math.floor(y - step_y + 0.5)), 0), height - 1)
            r_plus = radius[y_plus, x_plus]
            r_minus = radius[y_minus, x_minus]
            r_max = max(r_plus, r_minus)
            if r_max == 0.0:
                continue
            beta = min(r_plus, r_minus) / r_max
            sources[count, 0] = y
            sources[count, 1] = x
            sources[count, 2] = r_max
            sources[count, 3] = 0.5 + 0.5 * math.tanh(10.0 * (delta2 - beta))
            count += 1
    return sources[:count]


@numba.njit(cache=True)
def _dilate_sources(sources, delta1, error):
    """``E*_j = max(E*_j, e_ij)`` over every source i and pixel j with l_ij <= r_max (Eq. 26).

    ``e_ij = (1 - (l_ij / r_max)^delta1) * side`` depends on the offset only
    through ``l = hypot(|dx|, |dy|)``, so one disc profile
    ``1 - (l / r_max)^delta1`` serves every source of the same r_max (sources
    come sorted by r_max), and its power is evaluated on one octant
    (``|dx| >= |dy|``; hypot is symmetric in its arguments) and mirrored. The
    profile is stored as whole rows ``dx = -reach..reach``, so each row of a
    disc is one contiguous max with a slice of it. Every value is the same
    float expression as a direct evaluation, so the map is bit for bit the
    same. Serial: a max-scatter in one thread is race-free and deterministic.
    """
    height, width = error.shape
    reach = int(math.floor(min(sources[:, 2].max(), height + width))) if sources.shape[0] else 0
    profile = np.empty((reach + 1, 2 * reach + 1))  # row |dy|, column dx + reach
    span = np.empty(reach + 1, np.int64)   # largest |dx| inside the disc on the row |dy| away
    profile_radius = -1.0
    for source in range(sources.shape[0]):
        y = int(sources[source, 0])
        x = int(sources[source, 1])
        r_max = sources[source, 2]
        side_weight = sources[source, 3]
        half = int(math.floor(min(r_max, height + width)))
        if r_max != profile_radius:
            profile_radius = r_max
            _disc_profile(r_max, half, delta1, reach, profile, span)
        for target_y in range(max(y - half, 0), min(y + half + 1, height)):
            dy = abs(target_y - y)
            first = max(x - span[dy], 0)
            last = min(x + span[dy] + 1, width)
            row = profile[dy, first - x + reach:last - x + reach]
            out = error[target_y, first:last]
            for k in range(last - first):
                value = row[k] * side_weight
                current = out[k]
                out[k] = value if value > current else current


@numba.njit(cache=True)
def _disc_profile(r_max, half, delta1, reach, profile, span):
    """Fill ``profile[|dy|, dx + reach] = 1 - (hypot(dx, dy) / r_max)^delta1`` inside the disc
    ``hypot <= r_max`` and ``span[|dy|]`` (the disc's half-width on that row), for |dy| <= ``half``."""
    for dy in range(half + 1):
        span[dy] = -1
    for dy in range(half + 1):
        for dx in range(dy, half + 1):
            distance = math.hypot(dx, dy)
            if distance > r_max:
                break
            value = 1.0 - (distance / r_max) ** delta1
            profile[dy, reach + dx] = value
            profile[dy, reach - dx] = value
            profile[dx, reach + dy] = value
            profile[dx, reach - dy] = value
            span[dy] = max(span[dy], dx)
            span[dx] = max(span[dx], dy)
