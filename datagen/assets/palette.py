"""Colours for procedural assets, chosen in display space and linearised.

Procedural colours and textures are designed like photographs, in display
space, and converted to linear light with ``ASSET_GAMMA`` (2.2, the sRGB
approximation): a design choice for colours that were never encoded. Image
files (user assets, the bundled photographs) are sRGB-encoded and are
decoded with the exact curve, ``srgb_to_linear``. Layers then hold linear
light, as the conventions require. ``colour_matrix`` is the colour
augmentation shared by the sampler and the photo backgrounds.
"""
from __future__ import annotations

import math

import numba
import numpy as np


#: Rec. 709 luminance weights of linear RGB (the pivot of saturation changes).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)
#: Display gamma of procedural asset colours (linear = display ** 2.2).
ASSET_GAMMA = 2.2


def random_colors(rng: np.random.Generator, count: int, saturation: tuple[float, float],
                  value: tuple[float, float]) -> np.ndarray:
    """``count`` random display-space RGB colours, float32 ``(count, 3)``: uniform hue, given S and V ranges."""
    hue, sat, val = rng.uniform(0.0, 1.0, count), rng.uniform(*saturation, count), rng.uniform(*value, count)
    return hsv_to_rgb(hue, sat, val).astype(np.float32)


@numba.njit(cache=True)
def hsv_to_rgb(hue, saturation, value):
    """HSV (each in [0, 1], float64 arrays) to RGB, float64 ``(n, 3)``: the hexcone model.

    Sector ``i = floor(6 h) mod 6``, ``f = 6 h - floor(6 h)``, ``p = v (1 - s)``,
    ``q = v (1 - f s)``, ``t = v (1 - (1 - f) s)``; RGB is (v, t, p), (q, v, p),
    (p, v, t), (p, q, v), (t, p, v), (v, p, q) for sectors 0-5. The same float64
    expressions as ``skimage.color.hsv2rgb``, hence the same values, without its
    per-call array work (dead-leaves textures draw tens of thousands of colours).
    """
    rgb = np.empty((hue.shape[0], 3))
    for index in range(hue.shape[0]):
        h, s, v = hue[index], saturation[index], value[index]
        sector = math.floor(h * 6)
        f = h * 6 - sector
        p = v * (1 - s)
        q = v * (1 - f * s)
        t = v * (1 - (1 - f) * s)
        choice = int(sector) % 6
        if choice == 0:
            r, g, b = v, t, p
        elif choice == 1:
            r, g, b = q, v, p
        elif choice == 2:
            r, g, b = p, v, t
        elif choice == 3:
            r, g, b = p, q, v
        elif choice == 4:
            r, g, b = t, p, v
        else:
            r, g, b = v, p, q
        rgb[index, 0], rgb[index, 1], rgb[index, 2] = r, g, b
    return rgb


def linearise(display: np.ndarray) -> np.ndarray:
    """Display values in [0, 1] (clipped) to linear light with ``ASSET_GAMMA``, float32.

    ``to_linear(clip(display, 0, 1), ASSET_GAMMA)``: the clip already does
    ``to_linear``'s clamp at 0 (an identity on clipped values, and 0 ** gamma
    is +0 for either zero), so the power runs on the clipped copy in place:
    the same values without two more passes over the image.
    """
    clipped = np.clip(display, 0.0, 1.0, dtype=np.float32)
    return np.power(clipped, ASSET_GAMMA, out=clipped)


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """The sRGB decoding function (IEC 61966-2-1): encoded values in [0, 1] to linear light.

    .. math:: L = V / 12.92 \\; (V \\le 0.04045), \\quad L = ((V + 0.055) / 1.055)^{2.4} \\; \\text{else}

    Every 8- and 16-bit image file (user assets, the bundled photographs) is
    decoded with it: such files are sRGB-encoded unless they say otherwise,
    and the exact curve differs from ``display ** 2.2`` by up to 0.0085
    (linear units, near V = 0.75) and by a large factor in the deep darks
    (V = 0.01: 7.7e-4 against 4.0e-5). Float files (EXR, float TIFF) are linear
    already and are not passed through it.
    """
    encoded = np.clip(encoded, 0.0, 1.0, dtype=np.float32)
    return np.where(encoded <= 0.04045, encoded / 12.92,
                    ((encoded + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """The sRGB encoding function, the inverse of ``srgb_to_linear``; linear is clipped to [0, 1]."""
    linear = np.clip(linear, 0.0, 1.0, dtype=np.float32)
    return np.where(linear <= 0.0031308, 12.92 * linear,
                    1.055 * linear ** (1.0 / 2.4) - 0.055).astype(np.float32)


def colour_matrix(hue_degrees: float, saturation: float, gains) -> np.ndarray:
    """The colour augmentation as one 3x3 matrix ``M`` applied as ``rgb @ M`` to linear RGB.

    First a hue rotation by ``hue_degrees`` about the grey axis (Rodrigues'
    formula), then the saturation scale ``luminance + s (rgb - luminance)``
    (``LUMINANCE`` weights), then a gain per channel. Being linear, it acts
    the same on straight and on premultiplied colour.
    """
    angle = math.radians(hue_degrees)
    axis = np.full(3, 1.0 / math.sqrt(3.0))
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rotation = math.cos(angle) * np.eye(3) + math.sin(angle) * cross + (1.0 - math.cos(angle)) * np.outer(axis, axis)
    saturate = saturation * np.eye(3) + (1.0 - saturation) * np.outer(np.ones(3), LUMINANCE)
    # The three maps act on column vectors right to left; transposed for row vectors.
    return (np.diag(np.asarray(gains, np.float64)) @ saturate @ rotation).T.astype(np.float32)
