"""Disparity corruption: the paper's input augmentation (BokehMe Sec. 3; BLB ships 15 per scene).

Real disparity estimates have soft or misplaced depth boundaries. A network
trained on perfect disparity only fails there, so training pairs may swap the
input disparity for a corrupted copy while the ground truth stays as rendered:

* ``blur``: Gaussian blur with standard deviation ``sigma`` pixels (edges soften);
* ``dilate``: grey dilation by a disc of ``radius`` pixels (near objects grow,
  since disparity is larger = nearer);
* ``erode``: grey erosion by the same disc (near objects shrink).

Every operation keeps values inside the input's range; borders replicate the
edge pixel. The build draws fixed copies per scene from the recipe's
``corruption`` section (``datagen.pipeline.corrupt``); the torch loader
draws fresh ones per item from the same section (``corruption="random"``).
Both draw with ``draw_corruption``, so the two agree on what a corruption is.

Because signed defocus ``S = K (d - d_f)`` is an increasing affine map of
disparity (K >= 0), blurring, dilating or eroding S is exactly the same as
doing it to d and then computing S: the loader corrupts the defocus map of
the level a network sees, with the amounts scaled to that level
(``scaled``).

References: Peng et al., "BokehMe: When Neural Rendering Meets Classical
Rendering", CVPR 2022, Sec. 3 of the supplement (training data).
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

KINDS = ("blur", "dilate", "erode")


def corrupt_disparity(disparity: np.ndarray, kind: str, amount: float) -> np.ndarray:
    """One corruption of a float map: ``kind`` in blur/dilate/erode; ``amount`` = sigma or disc radius (px)."""
    disparity = np.ascontiguousarray(disparity, dtype=np.float32)
    if kind == "blur":
        if amount <= 0:
            return disparity.copy()
        return cv2.GaussianBlur(disparity, (0, 0), sigmaX=float(amount), sigmaY=float(amount),
                                borderType=cv2.BORDER_REPLICATE)
    radius = int(amount)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    operation = {"dilate": cv2.dilate, "erode": cv2.erode}[kind]
    return operation(disparity, disc, borderType=cv2.BORDER_REPLICATE)


def draw_corruption(kinds: Sequence[str], blur_sigma: Sequence[float], radius: Sequence[int],
                    rng: np.random.Generator) -> dict:
    """Parameters of one corruption, ``{"kind", "sigma" | "radius"}``: a kind uniformly from
    ``kinds``, then sigma uniform in ``blur_sigma`` (px) or an integer disc radius uniform in
    ``radius`` (px, both ends included)."""
    kind = kinds[int(rng.integers(len(kinds)))]
    if kind == "blur":
        low, high = blur_sigma
        return {"kind": kind, "sigma": float(low + rng.random() * (high - low))}
    low, high = radius
    return {"kind": kind, "radius": int(rng.integers(low, high + 1))}


def amount(params: dict) -> float:
    """The size of a corruption in px: its sigma (blur) or its disc radius."""
    return float(params["sigma"] if params["kind"] == "blur" else params["radius"])


def scaled(params: dict, ratio: float) -> dict:
    """The same corruption at resolution ``ratio`` of full resolution: sigma times ratio, or the
    disc radius times ratio rounded to whole pixels (0 leaves the map unchanged)."""
    if params["kind"] == "blur":
        return {"kind": "blur", "sigma": params["sigma"] * ratio}
    return {"kind": params["kind"], "radius": int(round(params["radius"] * ratio))}


def reach(params: dict) -> int:
    """How far (px) a corruption reads from a pixel: 4 sigma for the blur, the radius otherwise;
    a window padded by this much corrupts its interior as the whole map would (up to the
    Gaussian's tail beyond 4 sigma)."""
    return int(np.ceil(4 * params["sigma"])) if params["kind"] == "blur" else int(params["radius"])
