"""Build recipes: a documented TOML file, flag overrides, validation at the boundary.

A recipe says how every scene and variant of a dataset is drawn: the scene
size and foreground count, the number of variants per scene, the
distributions of K (pixels of blur radius per unit disparity), of the focal
disparity d_f (normalised, [0, 1], 1 = nearest), of gamma (BokehMe's
``linear = display ** gamma``, [1, 5]) and of the aperture (circle or
Eq. 33 polygon and its rotation), the network input's quantisation, the ray
tracer's target error, the disparity corruption (Sec. 3's augmentation) and
Alg. 1's error-map parameters. The presets in ``datagen/recipes/*.toml``
document each choice.

Overrides use dotted keys with TOML values: ``--set lens.K.high=40``,
``--set variants=2``, ``--set 'aperture.blades={dist="constant", value=6}'``.
Every problem is a ``UserError`` that names the field and the fix.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass
from typing import Literal, get_args, get_origin
from importlib import resources
from pathlib import Path

from datagen import limits
from datagen.errors import UserError
from renderers.raytrace.budget import MAX_TARGET_DB, RAY_CAP_LIMIT

DistributionKind = Literal["constant", "uniform", "loguniform", "choice", "grid"]
BlurParameter = Literal["K", "max_blur"]
FocusRange = Literal["absolute", "scene"]
CorruptionKind = Literal["blur", "dilate", "erode"]
AlphaMode = Literal["auto", "straight", "premultiplied"]
DISTRIBUTIONS = get_args(DistributionKind)
#: The preset every recipe is read on top of: the one source of default values.
BASE_PRESET = "default"


@dataclass(frozen=True)
class Distribution:
    """One scalar distribution.

    constant: ``value``. uniform / loguniform: ``[low, high]`` (loguniform
    needs low > 0). choice: one of ``values`` (optional ``weights``). grid:
    ``count`` evenly spaced values from low to high inclusive; variant j of a
    scene takes point ``j mod count`` (BLB's evenly spaced focal planes).
    """

    dist: DistributionKind = "constant"
    value: float | None = None
    low: float | None = None
    high: float | None = None
    values: tuple[float, ...] | None = None
    weights: tuple[float, ...] | None = None
    count: int | None = None

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest value the distribution can produce."""
        if self.dist == "constant":
            return self.value, self.value
        if self.dist == "choice":
            return min(self.values), max(self.values)
        return self.low, self.high


# The spec classes below have no default values on purpose: every value comes
# from datagen/recipes/default.toml (or the recipe read on top of it), so a
# default is stated once and documented where users read it.

@dataclass(frozen=True)
class SceneSpec:
    """size: width = height in pixels. n_foregrounds: foreground objects per scene.
    sampler: further ``datagen.sampler.SamplerConfig`` fields, passed through
    (lists become tuples); the sampler validates them."""

    size: int
    n_foregrounds: int
    sampler: dict


@dataclass(frozen=True)
class LensSpec:
    """K in pixels of blur radius per unit disparity. blur_parameter "K" draws K
    itself; "max_blur" draws the largest |S| in the frame and sets
    K = max_blur / max|d - d_f| (capped at K_max). K_max bounds every K and sets
    the sampler's margin (layers extend ceil(K_max) px past the frame).
    focus_range "absolute" draws d_f in [0, 1]; "scene" maps the draw t in
    [0, 1] to d_min + t (d_max - d_min) of the frame's disparity, so the
    focal plane lies on the content."""

    K: Distribution
    blur_parameter: BlurParameter
    K_max: float
    focus_disparity: Distribution
    focus_range: FocusRange
    gamma: Distribution


@dataclass(frozen=True)
class ApertureSpec:
    """blades: 0 = circle, n >= 3 = Eq. 33 polygon. rotation_deg: phi in degrees
    (the polygon has a vertex at image angle -phi)."""

    blades: Distribution
    rotation_deg: Distribution


@dataclass(frozen=True)
class InputSpec:
    """The network input ``image``, made as a camera makes it: display values
    clipped to [0, 1], then quantised to ``bits`` bits (``round(v (2^bits - 1)) /
    (2^bits - 1)``; 0 = not quantised, bits <= 16). BokehMe's demo feeds 8-bit photos."""

    bits: int


@dataclass(frozen=True)
class RenderSpec:
    """The ray tracer's ``RayBudget``: target_db, the display PSNR every variant is rendered to
    (dB at the variant's own gamma; 0 = no target, a fixed budget of ``quality``); quality, the
    pilot's samples per square pixel of blurred footprint (the fixed budget when target_db = 0);
    pixel_error, the bound on every pixel's estimated RMS display error (0 = none);
    max_rays_per_pixel, the ray cap (reported in the sidecar when hit)."""

    target_db: float
    quality: float
    pixel_error: float
    max_rays_per_pixel: int

    def budget(self, seed: int):
        """The RayBudget of this spec for one variant's render seed."""
        from renderers.raytrace import RayBudget
        return RayBudget(target_db=self.target_db or None, quality=self.quality,
                         pixel_error=self.pixel_error or None, max_rays_per_pixel=self.max_rays_per_pixel,
                         seed=seed)


@dataclass(frozen=True)
class CorruptionSpec:
    """Sec. 3's disparity augmentation: ``count`` corrupted copies per scene, each a
    Gaussian blur (sigma in px), a grey dilation or an erosion (disc radius in px)."""

    enabled: bool
    count: int
    kinds: tuple[CorruptionKind, ...]
    blur_sigma: tuple[float, float]
    radius: tuple[int, int]


@dataclass(frozen=True)
class ErrorMapSpec:
    """Alg. 1: delta1 (softness), delta2 (narrowness; Table 1's best is 4, 2/3),
    zeta (threshold of the depth-boundary mask M, in full disparity ranges per
    image size, see ``renderers.error_map``; its default is 4)."""

    delta1: float
    delta2: float
    zeta: float


@dataclass(frozen=True)
class AssetsSpec:
    """Where scene content comes from (``datagen.assets.load_library``).

    backgrounds, foregrounds: a folder of RGB photographs / of RGBA matted
    objects ("" = none: the bundled procedural families only); a relative
    path is relative to the working directory. background_share,
    foreground_share: the share of backgrounds / foregrounds drawn from that
    folder, in [0, 1]; the procedural families share the rest by weight.
    foreground_alpha: how the foreground files store alpha, "auto",
    "straight" or "premultiplied" (``datagen.assets.user_assets``).
    background_weights, foreground_weights: family name -> weight, replacing
    the weights of ``assets_spec/`` (0 leaves a family out; unlisted
    families keep theirs): the recipe's family mix.
    """

    backgrounds: str
    foregrounds: str
    background_share: float
    foreground_share: float
    foreground_alpha: AlphaMode
    background_weights: dict
    foreground_weights: dict

    def library_arguments(self) -> dict:
        """Keyword arguments of ``datagen.assets.load_library`` for this spec."""
        return {"backgrounds_dir": self.backgrounds or None, "foregrounds_dir": self.foregrounds or None,
                "background_share": self.background_share, "foreground_share": self.foreground_share,
                "background_weights": dict(self.background_weights),
                "foreground_weights": dict(self.foreground_weights), "alpha_mode": self.foreground_alpha}


@dataclass(frozen=True)
class Recipe:
    name: str
    variants: int
    scene: SceneSpec
    assets: AssetsSpec
    lens: LensSpec
    aperture: ApertureSpec
    input: InputSpec
    render: RenderSpec
    corruption: CorruptionSpec
    error_map: ErrorMapSpec

    def to_dict(self) -> dict:
        """Plain JSON-able form; ``recipe_from_dict(r.to_dict()) == r``."""
        return _plain(dataclasses.asdict(self))


# -- loading ---------------------------------------------------------------

def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("datagen.recipes").iterdir()
                  if p.name.endswith(".toml"))


def _preset_text(name: str) -> str | None:
    resource = resources.files("datagen.recipes") / f"{name}.toml"
    return resource.read_text(encoding="utf-8") if resource.is_file() else None


def _parse_toml(text: str, label: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"recipe {label} is not valid TOML: {exc}") from None


def load_recipe(name_or_path: str = BASE_PRESET, overrides: list[str] = (),
                size: int | None = None, backgrounds: str | None = None,
                foregrounds: str | None = None) -> Recipe:
    """Read a preset name or a TOML path on top of the ``default`` preset, apply
    ``key=value`` overrides, ``size`` and the asset folders, validate.

    A recipe file states only what it changes: every field it leaves out has
    the ``default`` preset's value (tables merge field by field; a
    distribution is replaced whole).
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        if not path.is_file():
            raise UserError(f"recipe file {path} not found; give a preset ({', '.join(preset_names())}) "
                            "or a path to a .toml file")
        text, label = path.read_text(encoding="utf-8"), str(path)
    else:
        text = _preset_text(name_or_path)
        if text is None:
            raise UserError(f"unknown recipe {name_or_path!r}; presets are {', '.join(preset_names())}, "
                            "or give a path to a .toml file")
        label = f"preset {name_or_path!r}"
    chosen = _parse_toml(text, label)
    chosen.setdefault("name", path.stem if path.suffix == ".toml" else name_or_path)
    document = _parse_toml(_preset_text(BASE_PRESET), f"preset {BASE_PRESET!r}")
    _merge(document, chosen, Recipe)
    for item in overrides:
        apply_override(document, item)
    if size is not None:
        document.setdefault("scene", {})["size"] = size
    for role, folder in (("backgrounds", backgrounds), ("foregrounds", foregrounds)):
        if folder is not None:
            document.setdefault("assets", {})[role] = folder
    return recipe_from_dict(document)


def _merge(base: dict, update: dict, cls) -> None:
    """Lay ``update`` over ``base`` in place: sub-specs and free tables merge, everything else is replaced."""
    hints = typing.get_type_hints(cls)
    for key, value in update.items():
        hint = hints.get(key)
        nested = dataclasses.is_dataclass(hint) and hint is not Distribution
        if isinstance(value, dict) and isinstance(base.get(key), dict) and (nested or hint is dict):
            if nested:
                _merge(base[key], value, hint)
            else:
                base[key].update(value)
        else:
            base[key] = value


def apply_override(document: dict, item: str) -> None:
    """Set ``a.b.c=value`` (a TOML value; bare words are strings) in ``document`` in place."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"--set {item!r}: write key=value with a dotted key, e.g. --set lens.K.high=40")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    parts = key.split(".")
    node = document
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            raise UserError(f"--set {key}: {'.'.join(parts[:depth + 1])} is a value, not a table")
        node = child
    node[parts[-1]] = value


def recipe_from_dict(document: dict) -> Recipe:
    """Validate a parsed recipe and build the dataclasses; raises UserError naming the field."""
    recipe = _build(Recipe, document, "")
    _validate(recipe)
    return recipe


# -- structure -------------------------------------------------------------

def _build(cls, data, where):
    if not isinstance(data, dict):
        raise UserError(f"recipe field {where or 'top level'} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise UserError(f"unknown recipe field {_join(where, unknown[0])}; "
                        f"fields of {where or 'the recipe'} are {', '.join(known)}")
    values = {}
    for name in known:
        path = _join(where, name)
        if name not in data:
            raise UserError(f"recipe field {path} is missing; every recipe is read on top of the "
                            f"{BASE_PRESET!r} preset, which must state it")
        hint, raw = hints[name], data[name]
        if hint is Distribution:
            values[name] = _distribution(raw, path)
        elif dataclasses.is_dataclass(hint):
            values[name] = _build(hint, raw, path)
        else:
            values[name] = _scalar(raw, hint, path)
    return cls(**values)


def _scalar(raw, hint, path):
    """``raw`` checked against the annotation ``hint`` (bool, int, float, str, dict, Literal, tuple)."""
    origin = get_origin(hint)
    if origin is Literal:
        choices = get_args(hint)
        if raw not in choices:
            raise UserError(f"recipe field {path} = {raw!r}; use one of "
                            f"{', '.join(repr(choice) for choice in choices)}")
        return raw
    if origin is tuple:
        items, ellipsis = get_args(hint), get_args(hint)[-1] is Ellipsis
        example = "[low, high]" if not ellipsis else "a list"
        if not isinstance(raw, list) or (not ellipsis and len(raw) != len(items)):
            raise UserError(f"recipe field {path} must be {example}, got {raw!r}")
        return tuple(_scalar(item, items[0] if ellipsis else items[i], f"{path}[{i}]")
                     for i, item in enumerate(raw))
    if hint is bool:
        if not isinstance(raw, bool):
            raise UserError(f"recipe field {path} must be true or false, got {raw!r}")
        return raw
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise UserError(f"recipe field {path} must be an integer, got {raw!r}")
        return raw
    if hint is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
            raise UserError(f"recipe field {path} must be a finite number, got {raw!r}")
        return float(raw)
    if hint is str:
        if not isinstance(raw, str):
            raise UserError(f"recipe field {path} must be a string, got {raw!r}")
        return raw
    if hint is dict:
        if not isinstance(raw, dict):
            raise UserError(f"recipe field {path} must be a table, got {raw!r}")
        return copy.deepcopy(raw)
    raise AssertionError(f"unhandled recipe field type {hint!r} at {path}")


def _distribution(raw, path) -> Distribution:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = {"dist": "constant", "value": raw}
    if not isinstance(raw, dict):
        raise UserError(f"recipe field {path} must be a number or a table like "
                        f'{{dist = "uniform", low = 0, high = 1}}, got {raw!r}')
    allowed = {f.name for f in dataclasses.fields(Distribution)}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise UserError(f"unknown recipe field {path}.{unknown[0]}; a distribution has {', '.join(sorted(allowed))}")
    dist = _scalar(raw.get("dist", "constant"), DistributionKind, f"{path}.dist")
    needs = {"constant": ("value",), "uniform": ("low", "high"), "loguniform": ("low", "high"),
             "choice": ("values",), "grid": ("low", "high", "count")}[dist]
    for name in needs:
        if name not in raw:
            raise UserError(f"recipe field {path}.{name} is missing: a {dist} distribution needs "
                            f"{', '.join(needs)}")
    number = lambda v, w: _scalar(v, float, w)  # noqa: E731
    out = {"dist": dist}
    for name in ("value", "low", "high"):
        if name in raw:
            out[name] = number(raw[name], f"{path}.{name}")
    for name in ("values", "weights"):
        if name in raw:
            items = raw[name]
            if not isinstance(items, list) or not items:
                raise UserError(f"recipe field {path}.{name} must be a non-empty list of numbers")
            out[name] = tuple(number(v, f"{path}.{name}[{i}]") for i, v in enumerate(items))
    if "count" in raw:
        out["count"] = _scalar(raw["count"], int, f"{path}.count")
    result = Distribution(**out)
    if dist in ("uniform", "loguniform", "grid") and result.low > result.high:
        raise UserError(f"recipe field {path}: low {result.low} > high {result.high}; swap them")
    if dist == "loguniform" and result.low <= 0:
        raise UserError(f"recipe field {path}.low = {result.low}: a loguniform needs low > 0")
    if dist == "grid" and result.count < 1:
        raise UserError(f"recipe field {path}.count = {result.count}: use count >= 1")
    if result.weights is not None:
        if dist != "choice" or len(result.weights) != len(result.values):
            raise UserError(f"recipe field {path}.weights: give one weight per value of a choice")
        if min(result.weights) < 0 or sum(result.weights) <= 0:
            raise UserError(f"recipe field {path}.weights must be >= 0 with a positive sum")
    return result


def sampler_config(recipe: Recipe):
    """The scene sampler's configuration for ``recipe`` (the sampler pads layers by ceil(K_max))."""
    from datagen.sampler import SamplerConfig

    hints = typing.get_type_hints(SamplerConfig)
    unknown = sorted(set(recipe.scene.sampler) - set(hints))
    if unknown:
        raise UserError(f"unknown recipe field scene.sampler.{unknown[0]}; the sampler takes "
                        f"{', '.join(sorted(set(hints) - set(_SET_BY_THE_RECIPE)))}")
    # Typed by the sampler's own annotations (a finite number, or a [low, high] pair of them).
    extra = {name: _scalar(value, hints[name], f"scene.sampler.{name}")
             for name, value in recipe.scene.sampler.items() if name not in _SET_BY_THE_RECIPE}
    return SamplerConfig(width=recipe.scene.size, height=recipe.scene.size, K_max=recipe.lens.K_max,
                         n_foregrounds=recipe.scene.n_foregrounds, **extra)


#: SamplerConfig fields the recipe sets from its own fields (scene.size, lens.K_max, ...).
_SET_BY_THE_RECIPE = ("width", "height", "K_max", "margin", "n_foregrounds")


# -- ranges ----------------------------------------------------------------

def _validate(recipe: Recipe) -> None:
    scene, lens = recipe.scene, recipe.lens
    _at_least("variants", recipe.variants, 1)
    limits.VARIANTS.check("recipe field variants", recipe.variants)
    _at_least("scene.size", scene.size, 16)
    limits.check_frame(f"recipe field scene.size = {scene.size}", scene.size, scene.size)
    _at_least("scene.n_foregrounds", scene.n_foregrounds, 0)
    limits.FOREGROUNDS.check("recipe field scene.n_foregrounds", scene.n_foregrounds)
    for name in _SET_BY_THE_RECIPE:
        if name in scene.sampler:
            raise UserError(f"recipe field scene.sampler.{name} is set by the recipe itself; "
                            "use scene.size, lens.K_max or scene.n_foregrounds instead")
    if not 0 < lens.K_max <= limits.K.value:
        raise UserError(f"recipe field lens.K_max = {lens.K_max}: use 0 < K_max <= {limits.K.value:g} "
                        f"pixels (the limit {limits.K.variable})")
    _in_range("lens.K", lens.K, 0.0, lens.K_max, "K is a blur radius in pixels; keep it in [0, lens.K_max]")
    _in_range("lens.focus_disparity", lens.focus_disparity, 0.0, 1.0, "d_f is a normalised disparity")
    _in_range("lens.gamma", lens.gamma, 1.0, 5.0, "gamma must lie in [1, 5] (BokehMe's range)")
    blades = recipe.aperture.blades
    _in_range("aperture.blades", blades, 0.0, limits.BLADES.value,
              f"use 0 (circle) or 3..{limits.BLADES.value} blades ({limits.BLADES.variable})")
    rotation_limit = math.degrees(limits.ROTATION.value)
    _in_range("aperture.rotation_deg", recipe.aperture.rotation_deg, -rotation_limit, rotation_limit,
              f"angles beyond that are the same polygon rotated ({limits.ROTATION.variable})")
    blade_values = [blades.value] if blades.dist == "constant" else blades.values if blades.dist == "choice" else None
    if blade_values is None or any(v != int(v) or v in (1, 2) for v in blade_values):
        raise UserError("recipe field aperture.blades must be a constant or a choice of integers, "
                        "0 (circle) or >= 3")
    sampler_config(recipe)  # the sampler validates its own fields (UserError)
    _validate_assets(recipe.assets)
    if not 0 <= recipe.input.bits <= 16:
        raise UserError(f"recipe field input.bits = {recipe.input.bits}: use 0 (not quantised) "
                        "or 1..16 bits (8 = an 8-bit photo, as BokehMe's demo reads)")
    render = recipe.render
    if not 0 <= render.target_db <= MAX_TARGET_DB:
        raise UserError(f"recipe field render.target_db = {render.target_db}: use a display PSNR in "
                        f"(0, {MAX_TARGET_DB:g}] dB, or 0 for a fixed budget of render.quality")
    if not 0 <= render.pixel_error <= 1:
        raise UserError(f"recipe field render.pixel_error = {render.pixel_error}: use an RMS display error "
                        "in (0, 1], or 0 for no per-pixel bound")
    if not 4 <= render.max_rays_per_pixel <= RAY_CAP_LIMIT:
        raise UserError(f"recipe field render.max_rays_per_pixel = {render.max_rays_per_pixel}: "
                        f"use an integer in [4, {RAY_CAP_LIMIT}]")
    limits.check_quality("recipe field render.quality", render.quality, K_bound=lens.K_max)
    corruption = recipe.corruption
    _at_least("corruption.count", corruption.count, 0)
    limits.CORRUPTIONS.check("recipe field corruption.count", corruption.count)
    if not corruption.kinds:
        raise UserError(f"recipe field corruption.kinds = {list(corruption.kinds)}: "
                        'choose from "blur", "dilate", "erode"')
    if not 0 < corruption.blur_sigma[0] <= corruption.blur_sigma[1]:
        raise UserError("recipe field corruption.blur_sigma: give [low, high] with 0 < low <= high (pixels)")
    if not 0 < corruption.radius[0] <= corruption.radius[1]:
        raise UserError("recipe field corruption.radius: give [low, high] with 0 < low <= high (pixels)")
    errors = recipe.error_map
    if errors.delta1 <= 0 or not 0 < errors.delta2 <= 1 or errors.zeta <= 0:
        raise UserError("recipe fields error_map.delta1 > 0, 0 < error_map.delta2 <= 1 and "
                        "error_map.zeta > 0 are required (the paper's best: 4, 2/3)")


def _validate_assets(assets: AssetsSpec) -> None:
    for name in ("background_share", "foreground_share"):
        if not 0.0 <= getattr(assets, name) <= 1.0:
            raise UserError(f"recipe field assets.{name} = {getattr(assets, name)}: use a share in [0, 1]")
    for name in ("background_weights", "foreground_weights"):
        for family, weight in getattr(assets, name).items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight >= 0 \
                    or not math.isfinite(weight):
                raise UserError(f"recipe field assets.{name}.{family} = {weight!r}: use a number >= 0")


def _at_least(path, value, minimum):
    if value < minimum:
        raise UserError(f"recipe field {path} = {value}: use {path} >= {minimum}")


def _in_range(path, distribution: Distribution, low, high, why):
    lo, hi = distribution.bounds()
    if lo < low or hi > high:
        raise UserError(f"recipe field {path} can take values in [{lo:g}, {hi:g}], outside "
                        f"[{low:g}, {high:g}]: {why}")


def _join(where, name):
    return f"{where}.{name}" if where else name


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
