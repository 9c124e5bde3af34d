"""The Sec. 3 scene sampler of BokehMe: foregrounds over a random disparity plane, back to front.

Paper, Sec. 3 (ii): "For each scene, we randomly choose 36 foreground
objects with random resizing and color augmentation, and place them on a
background image from back to front according to their disparities. The
disparity of the background image is set to a random plane while the
disparity of each foreground object is set to a random value which is larger
than the maximum disparity of the background."

Here:

* The background is an opaque layer covering the frame plus ``margin`` px on
  every side (blur pulls in light from outside the frame), with a tilted
  disparity plane ``d = a x + b y + c``: a true 3D plane, since 1/z is linear
  in image coordinates. Its disparity stays inside ``background_disparity``
  over the whole padded grid, and its slope obeys ``K_max |grad d| <=
  max_slope_blur`` so every lens up to ``K_max`` can trace it
  (``renderers.scene.MAX_PLANE_SLOPE_BLUR``).
* Each foreground has a constant disparity drawn uniformly from
  ``[max background disparity + foreground_gap, foreground_disparity_max]``,
  so it is nearer than the background everywhere; the layers are listed
  nearest first (descending disparity), i.e. placed back to front.
* Disparity is normalised to [0, 1], 1 = nearest; colours are linear light,
  premultiplied (``docs/conventions.md``).

Every random number of scene ``index`` comes from
``datagen.seeds.scene_rng(master_seed, index, "scene")``, drawn in a fixed
order, so a scene can be rebuilt alone, byte for byte.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from datagen import draws
from datagen.assets.backgrounds import add_highlights
from datagen.assets.library import Library
from datagen.assets.palette import colour_matrix
from datagen.errors import UserError
from datagen.seeds import scene_rng
from renderers.composite import Composite, composite_all_in_focus
from renderers.scene import MAX_PLANE_SLOPE_BLUR, Layer, Scene

SCENE_STREAM = "scene"


@dataclass(frozen=True)
class SamplerConfig:
    """Every distribution of the sampler. Ranges are (low, high); "log" means log-uniform.

    width, height: frame size, px.
    K_max: the largest K (px of blur per unit disparity) any recipe will use
        on these scenes; it bounds the background slope.
    margin: px the layers extend past the frame on every side. ``None``:
        ``ceil(K_max)``, enough for any focus disparity (blur radius <= K).
    n_foregrounds: foreground objects per scene (36 in the paper), or an
        inclusive (low, high) range drawn uniformly per scene.
    foreground_size: longest side of a foreground, as a fraction of
        ``min(width, height)``: the paper's "random resizing". The default
        runs from 3 % of the frame (a few px) to 1.2 (frame-filling: larger
        than the frame, cropped to frame + margin).
    foreground_size_power: sizes are drawn with density ``∝ s^-power`` on
        ``foreground_size``: 1 is log-uniform (as many objects per octave of
        size), 2 favours small objects, 0 is uniform. With the defaults
        (``power_law``'s inverse CDF): median 9 % of the frame (46 px at
        512 px, 23 px at 256 px), 2 % of objects under 16 px at 512 px (37 %
        at 256 px), 8 % above 60 % of the frame.
    foreground_aspect: height / width of a procedural foreground's box (log).
        User foregrounds keep their own aspect ratio.
    exposure: colour augmentation, linear gain of a foreground (log).
    saturation: colour augmentation, saturation scale around the luminance.
    channel_gain: colour augmentation, independent gain per RGB channel
        (white balance) (log).
    background_disparity: the interval the background plane stays in over
        its whole padded grid.
    max_slope_blur: bound on ``K_max * |grad d|`` of the background, at most
        ``MAX_PLANE_SLOPE_BLUR`` (0.9). Slopes are drawn uniformly up to it
        (and up to what ``background_disparity`` allows). With the default
        margin the padded grid spans >= 2 K_max px, so the disparity interval
        alone keeps ``K_max |grad d| <= 0.5``; the bound binds for smaller margins.
    foreground_gap: least disparity by which a foreground lies in front of
        the background's maximum.
    foreground_disparity_max: the largest foreground disparity.
    highlight_probability: chance that a background (of any family) gets
        extra small HDR highlights; ``night_lights`` backgrounds always have
        them.
    highlight_count, highlight_radius (px), highlight_intensity (linear
        light, log): those extra highlights.
    """

    width: int = 512
    height: int = 512
    K_max: float = 60.0
    margin: int | None = None
    n_foregrounds: int | tuple[int, int] = 36
    foreground_size: tuple[float, float] = (0.03, 1.2)
    foreground_size_power: float = 1.5
    foreground_aspect: tuple[float, float] = (0.5, 2.0)
    exposure: tuple[float, float] = (0.5, 2.0)
    saturation: tuple[float, float] = (0.6, 1.4)
    channel_gain: tuple[float, float] = (0.85, 1.15)
    background_disparity: tuple[float, float] = (0.0, 0.6)
    max_slope_blur: float = 0.5
    foreground_gap: float = 0.02
    foreground_disparity_max: float = 1.0
    highlight_probability: float = 0.3
    highlight_count: tuple[int, int] = (5, 60)
    highlight_radius: tuple[float, float] = (0.5, 3.0)
    highlight_intensity: tuple[float, float] = (5.0, 50.0)

    def __post_init__(self):
        def fail(field, problem):
            raise UserError(f"sampler config: {field}: {problem}")

        if self.width < 1 or self.height < 1:
            fail("width/height", f"the frame must be at least 1x1 px, got {self.width}x{self.height}")
        if not self.K_max >= 0:
            fail("K_max", f"must be >= 0, got {self.K_max}")
        if self.margin is not None and self.margin < 0:
            fail("margin", f"must be >= 0 px, got {self.margin}")
        counts = self.foreground_counts
        if len(counts) != 2 or any(int(c) != c for c in counts) or not 0 <= counts[0] <= counts[1]:
            fail("n_foregrounds", f"must be an integer >= 0 or a range (low, high), got {self.n_foregrounds}")
        for field in ("foreground_size", "foreground_aspect", "exposure", "saturation", "channel_gain",
                      "background_disparity", "highlight_count", "highlight_radius", "highlight_intensity"):
            low, high = getattr(self, field)
            if not 0 <= low <= high:
                fail(field, f"needs 0 <= low <= high, got ({low}, {high})")
        for field in ("foreground_size", "foreground_aspect", "exposure", "channel_gain",
                      "highlight_intensity"):
            if getattr(self, field)[0] <= 0:
                fail(field, "is drawn log-uniformly; its low end must be > 0")
        if self.background_disparity[1] > 1:
            fail("background_disparity", "must lie inside [0, 1]")
        if not 0 <= self.max_slope_blur <= MAX_PLANE_SLOPE_BLUR:
            fail("max_slope_blur", f"must be in [0, {MAX_PLANE_SLOPE_BLUR}] (the tracer's limit), "
                                   f"got {self.max_slope_blur}")
        if self.foreground_gap < 0 or self.foreground_disparity_max > 1 or \
                self.background_disparity[1] + self.foreground_gap > self.foreground_disparity_max:
            fail("foreground_disparity_max", "needs background_disparity[1] + foreground_gap "
                                             "<= foreground_disparity_max <= 1")
        if not math.isfinite(self.foreground_size_power):
            fail("foreground_size_power", f"must be a finite number, got {self.foreground_size_power}")
        if not 0 <= self.highlight_probability <= 1:
            fail("highlight_probability", f"must be in [0, 1], got {self.highlight_probability}")

    @property
    def foreground_counts(self) -> tuple:
        """``n_foregrounds`` as an inclusive (low, high) range."""
        if isinstance(self.n_foregrounds, (tuple, list)):
            return tuple(self.n_foregrounds)
        return self.n_foregrounds, self.n_foregrounds

    @property
    def padding(self) -> int:
        """The margin in px actually used."""
        return int(math.ceil(self.K_max)) if self.margin is None else int(self.margin)

    @property
    def padded_rect(self) -> tuple[int, int, int, int]:
        """(x_min, y_min, x_max, y_max) of frame + margin, image px (max exclusive)."""
        m = self.padding
        return -m, -m, self.width + m, self.height + m


@dataclass(frozen=True, eq=False)
class SampledScene:
    """A sampled scene: the layers (nearest first), their all-in-focus composite and what was drawn."""

    scene: Scene
    composite: Composite
    metadata: dict


def sample_scene(config: SamplerConfig, master_seed: int, index: int, library: Library) -> SampledScene:
    """Sample scene ``index`` of the dataset with ``master_seed`` (Sec. 3 (i)-(ii))."""
    rng = scene_rng(master_seed, index, SCENE_STREAM)
    background, background_meta = _background(rng, config, library)
    background_max = background.disparity_range()[1]
    count = int(rng.integers(*config.foreground_counts, endpoint=True))
    foregrounds = [_foreground(rng, config, library, draw, background_max) for draw in range(count)]
    # Nearest first; ties keep the draw order (the earlier-drawn object in front).
    order = sorted(range(len(foregrounds)), key=lambda draw: -foregrounds[draw][0].disparity_plane[2])
    layers = tuple(foregrounds[draw][0] for draw in order) + (background,)
    scene = Scene(config.width, config.height, layers)
    metadata = {
        "sampler": "BokehMe Sec. 3",
        "master_seed": int(master_seed), "index": int(index), "stream": SCENE_STREAM,
        "config": asdict(config), "margin": config.padding,
        "background": background_meta,
        "foregrounds": [foregrounds[draw][1] for draw in order],
    }
    return SampledScene(scene, composite_all_in_focus(scene), metadata)


def _background(rng, config: SamplerConfig, library: Library) -> tuple[Layer, dict]:
    x_min, y_min, x_max, y_max = config.padded_rect
    width, height = x_max - x_min, y_max - y_min
    source = library.pick(rng, library.backgrounds)
    rgb, params, provenance = source.generate(rng, width, height)
    meta = {"family": source.name, "params": params, "source": provenance, "size": [width, height],
            "offset": [x_min, y_min]}
    if rng.uniform() < config.highlight_probability:
        count = int(rng.integers(config.highlight_count[0], config.highlight_count[1], endpoint=True))
        add_highlights(rng, rgb, count, config.highlight_radius, config.highlight_intensity)
        meta["extra_highlights"] = count
    plane = _background_plane(rng, config)
    meta["disparity_plane"] = list(plane)
    rgba = np.empty((height, width, 4), np.float32)
    rgba[..., :3] = rgb
    rgba[..., 3] = 1.0
    return Layer(rgba, (x_min, y_min), plane, f"background:{source.name}"), meta


def _background_plane(rng, config: SamplerConfig) -> tuple[float, float, float]:
    """A random plane whose disparity stays in ``background_disparity`` over frame + margin.

    Direction uniform; the spread over the padded grid uniform up to the
    smaller of the disparity interval and the slope bound ``max_slope_blur / K_max``.
    """
    x_min, y_min, x_max, y_max = config.padded_rect
    low, high = config.background_disparity
    guard = min(1e-6, (high - low) / 4)  # keeps rounding of the corner values inside [low, high]
    direction = rng.uniform(0.0, 2.0 * math.pi)
    cos_t, sin_t = math.cos(direction), math.sin(direction)
    extent = abs(cos_t) * (x_max - x_min) + abs(sin_t) * (y_max - y_min)  # plane's run over the grid, px
    spread_limit = max(high - low - 2 * guard, 0.0)
    if config.K_max > 0:
        spread_limit = min(spread_limit, config.max_slope_blur / config.K_max * extent)
    slope = rng.uniform(0.0, 1.0) * spread_limit / extent
    lowest = rng.uniform(low + guard, max(high - guard - slope * extent, low + guard))
    a, b = slope * cos_t, slope * sin_t
    # The minimum over the grid sits at the corner the gradient points away from.
    c = lowest - min(a * x_min, a * x_max) - min(b * y_min, b * y_max)
    return float(a), float(b), float(c)


def _foreground(rng, config: SamplerConfig, library: Library, draw: int, background_max: float):
    source = library.pick(rng, library.foregrounds)
    longest = min(config.width, config.height) * draws.power_law(
        rng.uniform(), *config.foreground_size, config.foreground_size_power)
    aspect = _log_uniform(rng, config.foreground_aspect)
    box_width = max(1, round(longest / max(aspect, 1.0)))
    box_height = max(1, round(longest * min(aspect, 1.0)))
    rgba, params, provenance = source.generate(rng, box_width, box_height)
    augmentation = {"exposure": _log_uniform(rng, config.exposure),
                    "saturation": float(rng.uniform(*config.saturation)),
                    "channel_gain": [_log_uniform(rng, config.channel_gain) for _ in range(3)]}
    rgba = augment_colour(rgba, **augmentation)
    # Centre uniform over the frame; what lies beyond frame + margin never
    # reaches the frame, so it is cropped away.
    centre_x, centre_y = rng.uniform(0, config.width), rng.uniform(0, config.height)
    x0 = int(math.floor(centre_x - rgba.shape[1] / 2))
    y0 = int(math.floor(centre_y - rgba.shape[0] / 2))
    x_min, y_min, x_max, y_max = config.padded_rect
    # Keep at least one texel inside (matters only with a zero margin).
    x0 = min(max(x0, x_min - rgba.shape[1] + 1), x_max - 1)
    y0 = min(max(y0, y_min - rgba.shape[0] + 1), y_max - 1)
    rgba, (x0, y0) = _crop(rgba, x0, y0, config.padded_rect)
    disparity = float(rng.uniform(background_max + config.foreground_gap, config.foreground_disparity_max))
    meta = {"draw": draw, "family": source.name, "params": params, "source": provenance,
            "colour_augmentation": augmentation,
            "size": [rgba.shape[1], rgba.shape[0]], "offset": [x0, y0], "disparity": disparity}
    return Layer(rgba, (x0, y0), (0.0, 0.0, disparity), f"fg{draw:02d}:{source.name}"), meta


def _log_uniform(rng, bounds) -> float:
    return draws.log_uniform(rng.uniform(), *bounds)


def augment_colour(rgba: np.ndarray, exposure: float, saturation: float, channel_gain) -> np.ndarray:
    """Saturation around the luminance, then exposure and per-channel gains, on premultiplied linear RGB.

    All three are linear maps of the colour, so applying them to premultiplied
    values equals applying them to straight colour and premultiplying; the
    clip at 0 (over-saturation can push a channel negative) commutes with
    alpha >= 0 as well.
    """
    matrix = colour_matrix(0.0, saturation, exposure * np.asarray(channel_gain, np.float64))
    out = np.empty_like(rgba)
    np.maximum(rgba[..., :3] @ matrix, 0.0, out=out[..., :3])
    out[..., 3] = rgba[..., 3]
    return out


def _crop(rgba: np.ndarray, x0: int, y0: int, rect) -> tuple[np.ndarray, tuple[int, int]]:
    """The part of a grid at offset (x0, y0) inside ``rect``, and its new offset."""
    x_min, y_min, x_max, y_max = rect
    height, width = rgba.shape[:2]
    left, top = max(x_min - x0, 0), max(y_min - y0, 0)
    right, bottom = min(x_max - x0, width), min(y_max - y0, height)
    return np.ascontiguousarray(rgba[top:bottom, left:right]), (x0 + left, y0 + top)
