"""Colours for procedural assets, chosen in display space and linearised.

Procedural colours and textures are designed like photographs, in display
space, and converted to linear light with ``ASSET_GAMMA`` (2.2, the sRGB
approximation), the same transfer used for user images
(``datagen.assets.user_assets``). Layers then hold linear light, as the
conventions require.
"""
from __future__ import annotations

import numpy as np
from skimage.color import hsv2rgb

from renderers.color import to_linear

#: Display gamma of asset colours and of user images (linear = display ** 2.2).
ASSET_GAMMA = 2.2


def random_colors(rng: np.random.Generator, count: int, saturation: tuple[float, float],
                  value: tuple[float, float]) -> np.ndarray:
    """``count`` random display-space RGB colours, float32 ``(count, 3)``: uniform hue, given S and V ranges."""
    hsv = np.stack([rng.uniform(0.0, 1.0, count), rng.uniform(*saturation, count),
                    rng.uniform(*value, count)], axis=-1)
    return hsv2rgb(hsv[None]).astype(np.float32)[0]


def linearise(display: np.ndarray) -> np.ndarray:
    """Display values in [0, 1] (clipped) to linear light with ``ASSET_GAMMA``."""
    return to_linear(np.clip(display, 0.0, 1.0, dtype=np.float32), ASSET_GAMMA)
