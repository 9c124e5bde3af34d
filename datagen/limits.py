"""Every bound on user input, in one table, checked once at the boundary before any allocation.

A scene file, a recipe or a flag can ask for work or memory no machine has
(a 10^5 x 10^5 frame, 10^9 scenes, 10^12 rays per pixel). Each such number
is checked here, before anything is allocated or written, and refused with
one ``UserError`` line naming the limit, its value and how to raise it::

    datagen: error: scene file s.json: width x height = 1e+10 pixels exceeds the limit of
    6.71089e+07 pixels in one frame (DATAGEN_MAX_FRAME_PIXELS); raise it with
    DATAGEN_MAX_FRAME_PIXELS=N if this machine has the memory

Every limit reads its environment variable ``DATAGEN_MAX_<NAME>`` at the
time of the check (so a test or a big machine can raise it for one command);
the defaults and what each costs are in ``docs/reliability.md``. The
renderers never read these (they are pure functions of validated input):
every array they allocate is sized from numbers checked here first.
"""
from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from datagen.errors import UserError

_PREFIX = "DATAGEN_MAX_"


@dataclass(frozen=True)
class Limit:
    """An upper bound on one input quantity; ``what`` completes "the limit of N ...".

    ``default`` may be a callable (evaluated at check time, e.g. from the
    machine's core count).
    """

    name: str
    default: object
    what: str
    integer: bool = True

    @property
    def variable(self) -> str:
        return _PREFIX + self.name

    @property
    def value(self) -> float:
        """The bound in force: ``DATAGEN_MAX_<NAME>`` if set, else the default."""
        text = os.environ.get(self.variable, "").strip()
        if not text:
            return self.default() if callable(self.default) else self.default
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or value <= 0:
            raise UserError(f"{self.variable}={text!r}: give a positive number (the limit of "
                            f"{self.what}), or unset it for the default")
        return int(value) if self.integer and value == int(value) else value

    def check(self, subject: str, amount) -> None:
        """Refuse ``amount`` (a number, or NaN) above the bound, naming ``subject``."""
        bound = self.value
        if isinstance(amount, float) and math.isnan(amount):
            raise UserError(f"{subject} is NaN; give a finite number")
        if not amount <= bound:
            raise UserError(f"{subject} = {_number(amount)} exceeds the limit of {_number(bound)} "
                            f"{self.what} ({self.variable}); raise it with {self.variable}=N if this "
                            "machine has the memory and time")


def _number(value) -> str:
    if isinstance(value, int) and abs(value) < 10 ** 9:
        return f"{value:,}"
    return f"{float(value):.6g}"


# -- the table -------------------------------------------------------------
#: Pixels in one frame (width x height): each frame-sized float32 RGBA buffer is 16 bytes/pixel.
FRAME_PIXELS = Limit("FRAME_PIXELS", 8192 * 8192, "pixels in one frame")
#: Texels in one layer (its padded grid): 16 bytes each as float32 RGBA.
LAYER_PIXELS = Limit("LAYER_PIXELS", 2 ** 27, "texels in one layer")
#: Texels over all layers of a scene.
SCENE_TEXELS = Limit("SCENE_TEXELS", 2 ** 28, "texels over all layers of one scene")
#: |offset| of a layer's grid in pixels (beyond it no blur reaches the frame).
COORDINATE = Limit("COORDINATE", 2 ** 20, "pixels of layer offset from the frame")
#: Linear light of a layer texel (float32 sums of such values stay finite).
COLOUR = Limit("COLOUR", 1e9, "linear light in a layer texel", integer=False)
#: Pilot rays per pixel, quality x (1 + 4 K + pi K^2): with the refinement pass (x 3) it stays
#: far below 2^31, so no per-pixel ray count overflows a 32-bit integer.
RAYS_PER_PIXEL = Limit("RAYS_PER_PIXEL", 2 ** 26, "pilot rays per pixel (quality x (1 + 4 K + pi K^2))")
#: The ray tracer's quality (samples per square pixel of blurred footprint).
QUALITY = Limit("QUALITY", 1024, "ray-tracer quality (samples per square pixel of blur)", integer=False)
#: K, pixels of blur radius per unit disparity (the field plans for K in [0, 200]).
K = Limit("K", 200, "pixels of blur radius per unit disparity", integer=False)
#: Aperture blades of an Eq. 33 polygon.
BLADES = Limit("BLADES", 64, "aperture blades")
#: |aperture rotation| in radians (float64 angles lose their precision far beyond it).
ROTATION = Limit("ROTATION", 1e6, "radians of aperture rotation", integer=False)
#: Local worker processes: each holds a renderer's working set.
WORKERS = Limit("WORKERS", lambda: 4 * (os.cpu_count() or 1), "worker processes (4 per core)")
#: Scenes of one build.
SCENES = Limit("SCENES", 10 ** 7, "scenes in one dataset")
#: Variants per scene and corrupted disparities per scene.
VARIANTS = Limit("VARIANTS", 1024, "variants per scene")
CORRUPTIONS = Limit("CORRUPTIONS", 64, "corrupted disparities per scene")
#: Foreground objects per scene.
FOREGROUNDS = Limit("FOREGROUNDS", 1000, "foregrounds per scene")
#: N of the grid baseline's N x N aperture grid (MPIB's demo uses 101).
GRID_SIZE = Limit("GRID_SIZE", 1024, "aperture grid points per side (--grid-size)")
#: Mitsuba samples per pixel.
SPP = Limit("SPP", 2 ** 20, "Mitsuba samples per pixel (--spp)")
#: Bytes of a scene JSON file, a manifest or sidecar, a layer image.
SCENE_FILE_BYTES = Limit("SCENE_FILE_BYTES", 64 * 2 ** 20, "bytes in a scene file")
MANIFEST_BYTES = Limit("MANIFEST_BYTES", 2 ** 30, "bytes in a manifest or sidecar")
IMAGE_BYTES = Limit("IMAGE_BYTES", 2 ** 31, "bytes in an image file")
#: Nesting depth of a JSON document (Python's parser recurses once per level).
JSON_DEPTH = Limit("JSON_DEPTH", 64, "levels of JSON nesting")

#: Every limit, for the docs and the tests.
ALL = (FRAME_PIXELS, LAYER_PIXELS, SCENE_TEXELS, COORDINATE, COLOUR, RAYS_PER_PIXEL, QUALITY, K,
       BLADES, ROTATION, WORKERS, SCENES, VARIANTS, CORRUPTIONS, FOREGROUNDS, GRID_SIZE, SPP,
       SCENE_FILE_BYTES, MANIFEST_BYTES, IMAGE_BYTES, JSON_DEPTH)


# -- derived checks --------------------------------------------------------

def pilot_rays_per_pixel(quality: float, K: float) -> float:
    """The ray tracer's largest pilot sample count: quality x (1 + 4 K + pi K^2) (Steiner's formula)."""
    return quality * (1.0 + 4.0 * K + math.pi * K * K)


def check_quality(subject: str, quality, K_bound: float | None = None) -> float:
    """``quality`` is a finite number in (0, QUALITY]; with ``K_bound`` its rays per pixel fit too."""
    if isinstance(quality, bool) or not isinstance(quality, (int, float)) or not math.isfinite(quality) \
            or quality <= 0:
        raise UserError(f"{subject} = {quality!r}: use a finite quality > 0")
    QUALITY.check(subject, quality)
    if K_bound is not None:
        RAYS_PER_PIXEL.check(f"{subject} at K = {K_bound:g}: rays per pixel",
                             pilot_rays_per_pixel(quality, K_bound))
    return float(quality)


def check_frame(subject: str, width: int, height: int) -> None:
    FRAME_PIXELS.check(f"{subject}: width x height", width * height)


def read_regular_file(path: str | os.PathLike, limit: Limit, what: str) -> bytes:
    """The bytes of ``path`` if it is a regular file no larger than ``limit``; else one UserError.

    A FIFO, ``/dev/zero`` or a socket would block or never end; they are refused
    from ``stat`` before anything is read, and at most limit + 1 bytes are read.
    """
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise UserError(f"{what} {path} not found") from None
    except OSError as exc:
        raise UserError(f"{what} {path} cannot be read ({exc.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise UserError(f"{what} {path} is not a regular file (a folder, device or pipe); "
                        "give a file")
    limit.check(f"{what} {path}: size", info.st_size)
    bound = int(limit.value)
    try:
        with open(path, "rb") as handle:
            data = handle.read(bound + 1)
    except OSError as exc:
        raise UserError(f"{what} {path} cannot be read ({exc.strerror})") from None
    limit.check(f"{what} {path}: size", len(data))  # grew since stat
    return data


def json_depth(text: str) -> int:
    """Deepest nesting of objects and arrays in a JSON text (strings skipped), without parsing."""
    import re

    import numpy as np

    skeleton = re.sub(r'"(?:[^"\\]|\\.)*"', "", text).encode("utf-8", "surrogatepass")
    codes = np.frombuffer(skeleton, np.uint8)
    steps = (np.isin(codes, (ord("["), ord("{"))).astype(np.int64)
             - np.isin(codes, (ord("]"), ord("}"))).astype(np.int64))
    return int(np.cumsum(steps).max(initial=0))


def check_json_depth(subject: str, text: str) -> None:
    JSON_DEPTH.check(f"{subject}: nesting depth", json_depth(text))
