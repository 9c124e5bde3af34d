"""Corrupted disparity maps: the paper's input augmentation (Sec. 3; BLB ships 15 per scene).

Real disparity estimates have soft or misplaced depth boundaries. A network
trained on perfect disparity only fails there, so training pairs may swap the
input disparity for a corrupted copy while the ground truth stays as rendered:

* ``blur``: Gaussian blur with standard deviation ``sigma`` pixels (edges soften);
* ``dilate``: grey dilation by a disc of ``radius`` pixels (near objects grow,
  since disparity is larger = nearer);
* ``erode``: grey erosion by the same disc (near objects shrink).

Input and output are normalised disparity maps (float32, [0, 1], 1 = nearest);
every operation keeps values inside the input's range. Borders replicate the
edge pixel. The drawn parameters are returned so the sidecar can record them.
"""
from __future__ import annotations

import cv2
import numpy as np

from datagen.pipeline.recipe import CorruptionSpec


def corrupt_disparity(disparity: np.ndarray, kind: str, amount: float) -> np.ndarray:
    """One corruption: ``kind`` in blur/dilate/erode; ``amount`` = sigma or disc radius (px)."""
    disparity = np.ascontiguousarray(disparity, dtype=np.float32)
    if kind == "blur":
        return cv2.GaussianBlur(disparity, (0, 0), sigmaX=float(amount), sigmaY=float(amount),
                                borderType=cv2.BORDER_REPLICATE)
    radius = int(amount)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    operation = {"dilate": cv2.dilate, "erode": cv2.erode}[kind]
    return operation(disparity, disc, borderType=cv2.BORDER_REPLICATE)


def draw_corruptions(disparity: np.ndarray, spec: CorruptionSpec,
                     rng: np.random.Generator) -> list[tuple[np.ndarray, dict]]:
    """``spec.count`` corrupted copies and their parameters ``{"kind", "sigma" | "radius"}``."""
    if not spec.enabled:
        return []
    corrupted = []
    for _ in range(spec.count):
        kind = spec.kinds[int(rng.integers(len(spec.kinds)))]
        if kind == "blur":
            low, high = spec.blur_sigma
            amount = float(low + rng.random() * (high - low))
            params = {"kind": kind, "sigma": amount}
        else:
            low, high = spec.radius
            amount = int(rng.integers(low, high + 1))
            params = {"kind": kind, "radius": amount}
        corrupted.append((corrupt_disparity(disparity, kind, amount), params))
    return corrupted
