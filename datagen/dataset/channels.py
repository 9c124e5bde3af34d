"""The channels and header attributes of a dataset's EXR stacks: one table, read by all.

Every channel a build writes is a ``Channel`` here: its name, EXR pixel type,
colour space, units, whether it is stored once per scene (``scene.exr``) or
once per variant (``variant_NN.exr``), and what it holds. The writer
(``datagen.pipeline.scene_job``) encodes through ``encode``, the loader
(``datagen.dataset.loader``) decodes through ``decode``, and
``tests/test_channels.py`` checks ``docs/dataset-format.md`` against the
table, so a channel name, type, space or unit is written in one place.

Conventions (docs/conventions.md): ``display = linear ** (1 / gamma)``;
disparity normalised to [0, 1], 1 = nearest; signed defocus
``S = K (d - d_f)`` in pixels of blur radius, positive in front of the focal
plane. A colour channel of name ``n`` is stored as ``n.R``, ``n.G``, ``n.B``
(``datagen.io.exr``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

PixelType = Literal["HALF", "FLOAT", "UINT"]
Space = Literal["linear", "display", "none"]
Scope = Literal["scene", "variant"]

#: EXR pixel type -> the NumPy dtype ``datagen.io.exr`` writes it from and reads it as.
DTYPES = {"HALF": np.dtype(np.float16), "FLOAT": np.dtype(np.float32), "UINT": np.dtype(np.uint32)}


@dataclass(frozen=True)
class Channel:
    """One stored channel. ``components`` is 1 (a map) or 3 (RGB). ``numbered``
    channels are a family of copies ``NAME_00``, ``NAME_01``, ... (as many as the
    recipe asks for; the loader stacks them along a first axis)."""

    name: str
    components: Literal[1, 3]
    pixel_type: PixelType
    space: Space
    units: str
    scope: Scope
    description: str
    numbered: bool = False

    @property
    def dtype(self) -> np.dtype:
        return DTYPES[self.pixel_type]

    def copy_name(self, number: int) -> str:
        """Stored name of copy ``number`` of a numbered channel."""
        return f"{self.name}_{number:02d}"

    def copy_names(self, stored) -> list[str]:
        """The stored names of this numbered channel's copies among ``stored`` names, in order."""
        prefix = self.name + "_"
        return sorted(n for n in stored if n.startswith(prefix) and n[len(prefix):].isdigit())


@dataclass(frozen=True)
class Attribute:
    """One custom EXR header attribute (OpenEXR tools show it without the sidecar)."""

    name: str
    kind: Literal["float", "int", "string"]
    units: str
    scope: Scope | Literal["both"]
    description: str


AIF_LINEAR = Channel(
    "aif_linear", 3, "HALF", "linear", "relative radiance", "scene",
    "all-in-focus image, premultiplied linear light over black, >= 0, HDR (may exceed 1), "
    "clamped to 65504")
DISPARITY = Channel(
    "disparity", 1, "FLOAT", "none", "normalised disparity", "scene",
    "disparity of the layer that contributes most to the pixel, at the pixel centre, "
    "[0, 1], 1 = nearest")
LAYER_ID = Channel(
    "layer_id", 1, "UINT", "none", "index", "scene",
    "index of that layer in the scene's layer list (0 = nearest; the background is the last); "
    "4294967295 where no layer covers the pixel (never in sampled scenes: the background is opaque)")
COVERAGE = Channel(
    "coverage", 1, "HALF", "none", "fraction", "scene",
    "that layer's front-to-back compositing weight, [0, 1]")
DISPARITY_CORRUPTED = Channel(
    "disparity_corrupted", 1, "FLOAT", "none", "normalised disparity", "scene",
    "corrupted copies of `disparity` (Sec. 3's augmentation): Gaussian blur, grey dilation or "
    "erosion; parameters in the sidecar's `corruptions[NN]`", numbered=True)

IMAGE = Channel(
    "image", 3, "FLOAT", "display", "display value", "variant",
    "network input, what a camera gives: `aif_linear ** (1 / gamma)` clipped to [0, 1] and "
    "quantised to `input.bits` bits (`round(v (2^b - 1)) / (2^b - 1)`; 0 = not quantised)")
BOKEH_LINEAR = Channel(
    "bokeh_linear", 3, "HALF", "linear", "relative radiance", "variant",
    "ground truth from the thin-lens ray tracer of the HDR scene, >= 0, clamped to 65504")
BOKEH = Channel(
    "bokeh", 3, "HALF", "display", "display value", "variant",
    "ground truth in display space, `bokeh_linear ** (1 / gamma)` computed before the HALF "
    "rounding; not clipped (HDR highlights exceed 1)")
CLASSICAL = Channel(
    "classical", 3, "HALF", "display", "display value", "variant",
    "Alg. 2 (scattering) applied to `image` (the clipped, quantised input, as at inference) "
    "with `defocus` and the variant's gamma and aperture")
DEFOCUS = Channel(
    "defocus", 1, "FLOAT", "none", "px", "variant",
    "signed defocus `S = K (disparity - d_f)`, > 0 in front of the focal plane")
DEFOCUS_DILATED = Channel(
    "defocus_dilated", 1, "FLOAT", "none", "px", "variant",
    "Alg. 3's dilated defocus: the largest S whose aperture reaches the pixel, signed")
ERROR_MAP = Channel(
    "error_map", 1, "HALF", "none", "fraction", "variant",
    "Alg. 1's target error map E*, [0, 1] (1 = the classical render is wrong there)")
BOKEH_NOISE = Channel(
    "bokeh_noise", 1, "HALF", "display", "display value", "variant",
    "the ray tracer's per-pixel estimated RMS error of the display image "
    "`clip(bokeh_linear ** (1 / gamma), 0, 1)` (root of the RGB mean variance, from its "
    "independent sample splits); >= 0, 0 where the pixel is computed exactly")

#: Every channel, in storage order: per scene first, then per variant.
CHANNELS = (AIF_LINEAR, DISPARITY, LAYER_ID, COVERAGE, DISPARITY_CORRUPTED,
            IMAGE, BOKEH_LINEAR, BOKEH, CLASSICAL, DEFOCUS, DEFOCUS_DILATED, ERROR_MAP, BOKEH_NOISE)
SCENE_CHANNELS = tuple(c for c in CHANNELS if c.scope == "scene")
VARIANT_CHANNELS = tuple(c for c in CHANNELS if c.scope == "variant")

SOFTWARE = Attribute("bokeh_datagen", "string", "version", "both",
                     "version of the bokeh-datagen package that wrote the file")
K = Attribute("K", "float", "px per unit disparity", "variant",
              "blur parameter: largest blur radius for a unit disparity difference")
FOCUS_DISPARITY = Attribute("focus_disparity", "float", "normalised disparity", "variant",
                            "d_f, the focal plane, [0, 1]")
GAMMA = Attribute("gamma", "float", "exponent", "variant",
                  "`linear = display ** gamma`, [1, 5]")
APERTURE_BLADES = Attribute("aperture_blades", "int", "count", "variant",
                            "0 = circle, n >= 3 = Eq. 33 n-gon")
APERTURE_ROTATION = Attribute("aperture_rotation", "float", "rad", "variant",
                              "polygon rotation phi (a vertex at image angle -phi); 0 for a circle")
INPUT_BITS = Attribute("input_bits", "int", "bits", "variant",
                       "quantisation of `image` (the recipe's `input.bits`; 0 = not quantised)")

#: Every header attribute.
ATTRIBUTES = (SOFTWARE, K, FOCUS_DISPARITY, GAMMA, APERTURE_BLADES, APERTURE_ROTATION, INPUT_BITS)


def encode(scope: Scope, arrays: dict[Channel, np.ndarray | list[np.ndarray]]) -> dict[str, np.ndarray]:
    """EXR channels (stored name -> array of the table's dtype) of one ``scope``'s stack.

    ``arrays`` maps every channel of the scope to its array (a numbered
    channel: to a list of copies). A missing or foreign channel, a wrong
    number of components or a value the dtype cannot hold is a bug in the
    writer: ``ValueError``.
    """
    expected = {c for c in CHANNELS if c.scope == scope}
    if set(arrays) != expected:
        names = sorted(c.name for c in set(arrays) ^ expected)
        raise ValueError(f"{scope} stack: channels {names} missing or not of this scope")
    stored = {}
    for channel in CHANNELS:
        if channel not in arrays:
            continue
        copies = arrays[channel]
        named = ([(channel.copy_name(n), a) for n, a in enumerate(copies)] if channel.numbered
                 else [(channel.name, copies)])
        for name, array in named:
            array = np.asarray(array)
            components = 1 if array.ndim == 2 else array.shape[2]
            if array.ndim not in (2, 3) or components != channel.components:
                raise ValueError(f"channel {name}: shape {array.shape}, expected "
                                 f"{channel.components} component(s)")
            if channel.pixel_type == "HALF" and _beyond_half(array):
                raise ValueError(f"channel {name}: values beyond HALF's 65504; clamp before encoding")
            stored[name] = np.ascontiguousarray(array, dtype=channel.dtype)
    return stored


def _beyond_half(array: np.ndarray) -> bool:
    """Whether a value's magnitude exceeds HALF's 65504 (so it would be stored as infinity)."""
    if array.dtype == np.float16:
        # Only an infinity lies beyond 65504 in float16: exponent all ones, significand 0. A bit
        # test, since float16 arithmetic (abs, max) runs in software, ~3 ns a value.
        return bool(np.any((array.view(np.uint16) & 0x7FFF) == 0x7C00))
    return bool(np.abs(array).max(initial=0) > np.finfo(np.float16).max)


def decode(channel: Channel, stored: dict[str, np.ndarray]) -> np.ndarray:
    """A channel read back from an EXR stack as float32 (``layer_id``: uint32).

    A numbered channel comes back stacked, ``(copies, H, W)``; with no copies,
    ``(0, H, W)`` of the stack's size.
    """
    wide = np.uint32 if channel.pixel_type == "UINT" else np.float32
    if not channel.numbered:
        return stored[channel.name].astype(wide, copy=False)
    names = channel.copy_names(stored)
    if not names:
        height, width = next(iter(stored.values())).shape[:2]
        return np.zeros((0, height, width), wide)
    return np.stack([stored[name].astype(wide, copy=False) for name in names])


def attributes(values: dict[Attribute, object]) -> dict[str, object]:
    """Header attributes (name -> value of the attribute's kind) from ``{Attribute: value}``."""
    cast = {"float": float, "int": int, "string": str}
    return {attribute.name: cast[attribute.kind](value) for attribute, value in values.items()}
