"""The ray budget: a target error (the default) or a fixed sample density, and the pilot it implies.

Target mode (the default, ``RayBudget()`` = 45 dB). ``target_db`` is a PSNR
(peak 1) of the display image ``clip(linear ** (1/gamma), 0, 1)`` at the
lens' own gamma, i.e. a target mean squared display error
``M = 10 ** (-target_db / 10)`` over pixels and channels; ``pixel_error``
optionally bounds every pixel's estimated RMS display error (max over RGB)
as well (default 0.02: no pixel estimated more than 0.05 / 2.5 off). The
bound holds for the 5x5-pooled jackknife (``estimate``'s ``bound``: the
pixel's neighbours, its own floor, its own jackknife where an outlier); the
error map a render returns is each pixel's own estimate, which can read
above the bound where the pixel's 2-degree-of-freedom (SPLITS - 1) jackknife reads high
and its neighbours' does not. The
renderer traces a pilot, then rounds of variance-driven
refinement (``refine``) until the estimate (``estimate``) says the target is
met or ``max_rays_per_pixel`` stops it; the result reports which.

Fixed mode (expert knob): ``RayBudget(quality=q)`` with no target gives the
pre-target behaviour: a pilot of ``q`` samples per square pixel of the
blurred footprint, then one refinement pass of ``refine.REFINE_FACTOR``
times as many rays. With both given, ``quality`` is the target mode's pilot
density.

Footprint. A pixel that a circle of confusion of radius r (pixels) reaches
integrates over its unit square dilated by a disc of radius r, of area
(Steiner's formula) ``1 + 4 r + pi r^2``. Pilot rays per pixel:

    0                                no layer reaches it, or it is exact (``exact``)
    1                                r == 0: only in-focus content; the box texel is
                                     constant over the pixel, one ray is exact
    SPLITS * max(MIN_RAYS_PER_SPLIT, ceil(q * (1 + 4r + pi r^2) / SPLITS))   otherwise

with r the largest blur that reaches the pixel in fixed mode, and in target
mode the largest blur of the layers visible at its centre (what the pixel
sees; ``kernel.centre_rays``), since refinement then decides the total.

Bounds (so that counts never overflow and a typo fails loudly): quality in
(0, ``MAX_QUALITY``], target in (0, ``MAX_TARGET_DB``] dB, ray counts int64
and at most ``max_rays_per_pixel`` <= ``RAY_CAP_LIMIT`` per pixel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from renderers.errors import InvalidInput
from renderers.raytrace.kernel import SPLITS

#: The default target: 45 dB display PSNR per variant (the project's accuracy bar).
DEFAULT_TARGET_DB = 45.0
#: Default bound on every pixel's estimated RMS display error in target mode: a
#: pixel 2.5 standard deviations out is then 0.05 off (the near-focus plane of
#: datagen bench raytrace then has no pixel above 0.05).
DEFAULT_PIXEL_ERROR = 0.02
#: The pilot's sample density in target mode (refinement decides the total; a blurred pixel keeps
#: at least SPLITS x MIN_RAYS_PER_SPLIT = 18 rays, so 0.01 sets only pilots of blur over ~23 px).
#: 0.03 rather than 0.125: on the 12 variants of default-recipe scenes 0-2 at 512 px, 1464 -> 1403
#: rays/px summed, every variant still >= 45 dB against the 8x independent reference. 0.01 rather
#: than 0.03 (with the blurred-layer control, which makes large blur cheap): the 16 variants of scenes
#: 0-3, 631 -> 612, every one still >= 45.37 dB against an independent reference; the accuracy bench's
#: 'hard' scene (K 60) 199 -> 140 rays/px at 45 dB (0.005: 167, its last round overshooting).
DEFAULT_QUALITY = 0.01
#: No estimate of display error means anything beyond 80 dB (RMS 1e-4, below the
#: HALF precision of the dataset's files).
MAX_TARGET_DB = 80.0
#: Samples per square pixel of blurred footprint; above this a render of K = 200
#: would need ~1e9 rays per pixel.
MAX_QUALITY = 4096.0
#: Default per-pixel ray cap (a pixel at the cap is reported, never silently wrong).
DEFAULT_MAX_RAYS_PER_PIXEL = 1 << 16
RAY_CAP_LIMIT = 1 << 30
#: At least this many pilot rays per split where any blur reaches: with fewer, the
#: splits agree by chance on near-focus texture and the estimate reads 0 (3 x 6 = 18 rays:
#: the 16 of 4 splits of 4, rounded up to a multiple of 3).
MIN_RAYS_PER_SPLIT = 6


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
        and math.isfinite(value)


@dataclass(frozen=True)
class RayBudget:
    """target_db: display PSNR to reach (dB; default 45 unless ``quality`` alone is given);
    quality: samples per square pixel of blurred footprint (fixed mode, or the pilot's density);
    pixel_error: bound on each pixel's estimated RMS display error (None: none); max_rays_per_pixel:
    the ray cap; seed: sample pattern seed; exact: use ``exact``'s closed forms and control
    variates and ``kernel``'s film-integrated rays (False traces every pixel with plain rays: a
    reference that shares no closed form with the default)."""

    target_db: float | None = None
    quality: float | None = None
    pixel_error: float | None = DEFAULT_PIXEL_ERROR
    max_rays_per_pixel: int = DEFAULT_MAX_RAYS_PER_PIXEL
    seed: int = 0
    exact: bool = True

    def __post_init__(self):
        if self.target_db is None and self.quality is None:
            object.__setattr__(self, "target_db", DEFAULT_TARGET_DB)
        if self.target_db is not None and (not _is_number(self.target_db)
                                           or not 0 < self.target_db <= MAX_TARGET_DB):
            raise InvalidInput(f"budget target_db = {self.target_db!r}: use a display PSNR in "
                               f"(0, {MAX_TARGET_DB:g}] dB (default {DEFAULT_TARGET_DB:g})")
        if self.quality is not None and (not _is_number(self.quality) or not 0 < self.quality <= MAX_QUALITY):
            raise InvalidInput(f"budget quality = {self.quality!r}: use a sample density in "
                               f"(0, {MAX_QUALITY:g}] (samples per square pixel of blur)")
        if self.pixel_error is not None and (not _is_number(self.pixel_error) or not 0 < self.pixel_error <= 1):
            raise InvalidInput(f"budget pixel_error = {self.pixel_error!r}: use an RMS display error in (0, 1]")
        if not isinstance(self.max_rays_per_pixel, (int, np.integer)) or isinstance(self.max_rays_per_pixel, bool) \
                or not SPLITS <= self.max_rays_per_pixel <= RAY_CAP_LIMIT:
            raise InvalidInput(f"budget max_rays_per_pixel = {self.max_rays_per_pixel!r}: use an integer in "
                               f"[{SPLITS}, {RAY_CAP_LIMIT}]")
        if not isinstance(self.exact, bool):
            raise InvalidInput(f"budget exact = {self.exact!r}: use True or False")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) \
                or not 0 <= self.seed < 2 ** 63:
            raise InvalidInput(f"budget seed = {self.seed!r}: use an integer in [0, 2^63)")

    @property
    def targeted(self) -> bool:
        return self.target_db is not None

    @property
    def pilot_quality(self) -> float:
        return DEFAULT_QUALITY if self.quality is None else float(self.quality)

    @property
    def target_mse(self) -> float:
        return 10.0 ** (-self.target_db / 10.0)

    def to_dict(self) -> dict:
        return {"target_db": None if self.target_db is None else float(self.target_db),
                "quality": None if self.quality is None else float(self.quality),
                "pixel_error": None if self.pixel_error is None else float(self.pixel_error),
                "max_rays_per_pixel": int(self.max_rays_per_pixel), "seed": int(self.seed),
                "exact": bool(self.exact)}


def footprint_area(radius: np.ndarray) -> np.ndarray:
    """Steiner's formula: area (px^2) of the unit pixel square dilated by a disc of radius r."""
    return 1.0 + 4.0 * radius + math.pi * radius * radius


def round_up_to_splits(rays: np.ndarray) -> np.ndarray:
    """Ray counts rounded up to a multiple of SPLITS (int64)."""
    return (SPLITS * np.ceil(np.asarray(rays, np.float64) / SPLITS)).astype(np.int64)


def samples_for_radius(radius: np.ndarray, reached: np.ndarray, quality: float,
                       cap: int = DEFAULT_MAX_RAYS_PER_PIXEL, blurred: np.ndarray | None = None) -> np.ndarray:
    """Pilot rays per pixel (int64) from a blur radius r (pixels): the table in the module docstring.

    ``blurred`` (default ``radius > 0``) marks the pixels that any blur reaches;
    the others get the one exact ray.
    """
    radius = np.asarray(radius, np.float64)
    wanted = np.minimum(quality * footprint_area(radius), float(cap))
    counts = np.maximum(round_up_to_splits(wanted), SPLITS * MIN_RAYS_PER_SPLIT)
    counts = np.minimum(counts, SPLITS * (cap // SPLITS))
    samples = np.where(radius > 0.0 if blurred is None else blurred, counts, 1)
    return np.where(reached, samples, 0).astype(np.int64)
