"""Real photographs that ship inside the scikit-image wheel, as backgrounds and as foreground textures.

``skimage.data`` bundles a few photographs in the wheel itself (the rest are
fetched with pooch on demand). ``PHOTOGRAPHS`` lists the natural ones of
scikit-image 0.26 that are bundled: colour scenes (astronaut, chelsea,
coffee, hubble_deep_field, motorcycle_left, rocket) and grey textures and
scenes (brick, camera, coins, grass, gravel, moon). They are read straight
from the installed package folder with OpenCV, never through ``skimage.data``'s
fetchers, so nothing is ever downloaded; a missing file is a ``UserError``
naming it. Each is decoded with the sRGB curve (``srgb_to_linear``) once per
process and kept in memory (41 MB for all twelve), and so is its mirror image
once a crop has mirrored it (as much again at most).

``photo_crop`` is the augmentation: a random photograph, mirrored or not,
rescaled by a random zoom over the scale that just covers the asked box, and
cropped at a random place, in linear light (resampling linear values: area
averaging to shrink, bilinear to enlarge). ``photo`` is the background
generator built on it, with the colour augmentation below; foreground
families take photo textures through their ``photo`` fill weight
(``datagen.assets.foregrounds``).

Colour augmentation, all linear maps of linear RGB: a hue rotation about the
grey axis, a saturation scale around the Rec. 709 luminance, an exposure
gain; a grey photograph is first tinted by a random colour of saturation
``tint``. These photographs are also the reference set of
``datagen bench realism``.
"""
from __future__ import annotations

import functools
from importlib import resources

import cv2
import numpy as np

from datagen.assets.palette import LUMINANCE, colour_matrix, random_colors, srgb_to_linear
from datagen.assets.registry import Param, register
from datagen.errors import UserError

#: The natural photographs bundled in scikit-image 0.26's wheel (file names in ``skimage/data``).
PHOTOGRAPHS = ("astronaut.png", "brick.png", "camera.png", "chelsea.png", "coffee.png", "coins.png",
               "grass.png", "gravel.png", "hubble_deep_field.jpg", "moon.png", "motorcycle_left.png",
               "rocket.jpg")


@functools.lru_cache(maxsize=None)
def load_photograph(name: str) -> np.ndarray:
    """Bundled photograph ``name`` as linear RGB float32 ``(h, w, 3)`` (grey ones repeated to 3 channels)."""
    path = resources.files("skimage.data") / name
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if image is None:
        raise UserError(f"bundled photograph skimage/data/{name} is missing from the installed "
                        "scikit-image; reinstall scikit-image 0.26 (its wheel ships the file)")
    codes = np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., 2::-1]
    levels = np.iinfo(image.dtype).max
    # Decode each of the file's codes once and look the pixels up: the same float32 values as
    # srgb_to_linear(codes / levels) per pixel, for a fifth of the CPU.
    linear = srgb_to_linear(np.arange(levels + 1, dtype=np.float32) / levels)[codes]
    linear.setflags(write=False)
    return linear


@functools.lru_cache(maxsize=None)
def mirrored_photograph(name: str) -> np.ndarray:
    """``load_photograph(name)`` mirrored left-right, contiguous and read-only.

    OpenCV copies a mirrored view into a contiguous image on every resize;
    keeping the copy spares that per crop, with the same pixels resized.
    """
    mirrored = np.ascontiguousarray(load_photograph(name)[:, ::-1])
    mirrored.setflags(write=False)
    return mirrored


@functools.lru_cache(maxsize=None)
def is_grey(name: str) -> bool:
    """Whether bundled photograph ``name`` is a grey image."""
    image = load_photograph(name)
    return bool(np.array_equal(image[..., 0], image[..., 1]) and np.array_equal(image[..., 1], image[..., 2]))


def photo_crop(rng: np.random.Generator, width: int, height: int, zoom: float,
               flip: bool) -> tuple[np.ndarray, dict]:
    """A random photograph fitted to ``width x height`` (linear RGB, a new array) and what was drawn.

    The photograph is scaled by ``zoom`` (>= 1) times the smallest scale at
    which it covers the box, mirrored left-right if ``flip``, and cropped at
    a uniformly random place.
    """
    name = PHOTOGRAPHS[int(rng.integers(len(PHOTOGRAPHS)))]
    image = load_photograph(name)
    source_height, source_width = image.shape[:2]
    scale = max(width / source_width, height / source_height) * zoom
    scaled_width = max(width, round(source_width * scale))
    scaled_height = max(height, round(source_height * scale))
    x0 = int(rng.integers(scaled_width - width, endpoint=True))
    y0 = int(rng.integers(scaled_height - height, endpoint=True))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    scaled = cv2.resize(mirrored_photograph(name) if flip else image, (scaled_width, scaled_height),
                        interpolation=interpolation)
    crop = np.array(scaled[y0:y0 + height, x0:x0 + width], dtype=np.float32)
    return crop, {"photo": f"skimage/data/{name}", "scale": scale, "crop": [x0, y0], "flip": bool(flip)}


@register("background", "photo", {
    "zoom": Param("log", (1.0, 16.0), (1.0, 2.5), "magnification over the scale that just covers the frame"),
    "flip": Param("int", (0, 1), (0, 1), "1 = mirrored left-right"),
    "hue": Param("float", (-180.0, 180.0), (-15.0, 15.0), "hue rotation about the grey axis, degrees"),
    "saturation": Param("float", (0.0, 2.0), (0.7, 1.3), "saturation scale around the luminance"),
    "exposure": Param("log", (0.05, 20.0), (0.6, 1.6), "linear gain"),
    "tint": Param("float", (0.0, 1.0), (0.0, 0.4), "saturation of the colour a grey photograph is tinted with"),
})
def photo_background(rng, width, height, params):
    """A bundled scikit-image photograph: cropped, flipped, rescaled and colour-augmented."""
    rgb, source = photo_crop(rng, width, height, params["zoom"], bool(params["flip"]))
    tint = random_colors(rng, 1, (params["tint"],) * 2, (1.0, 1.0))[0]
    if is_grey(source["photo"].rsplit("/", 1)[1]):
        rgb *= srgb_to_linear(tint) / float(srgb_to_linear(tint) @ LUMINANCE)
    rgb = np.maximum(rgb @ colour_matrix(params["hue"], params["saturation"], (params["exposure"],) * 3), 0.0)
    return rgb.astype(np.float32), source
