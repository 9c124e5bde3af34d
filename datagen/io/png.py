"""8-bit PNG previews, written atomically.

Previews are for looking at, not data: the input is *display* values (apply
``renderers.color.to_display`` to linear light first), clipped to [0, 1] and
rounded to 8 bits. Grey (H, W) or RGB (H, W, 3) in RGB order.
"""
from __future__ import annotations

import os

import cv2
import numpy as np

from datagen.io.atomic import write_bytes_atomic


def write_png_atomic(path: str | os.PathLike, display: np.ndarray) -> None:
    """Write display values in [0, 1] (clipped) as an 8-bit PNG."""
    pixels = np.round(np.clip(display, 0.0, 1.0) * 255.0).astype(np.uint8)
    if pixels.ndim == 3:
        pixels = np.ascontiguousarray(pixels[..., ::-1])  # OpenCV stores BGR
    ok, encoded = cv2.imencode(".png", pixels)
    if not ok:
        raise ValueError(f"PNG encoding failed for an array of shape {display.shape}")
    write_bytes_atomic(path, encoded.tobytes())
