"""Declarative asset families: one TOML spec file per family.

A spec names a registered generator (``datagen.assets.registry``), a weight
(how often the sampler picks the family, relative to the others of its
role) and, optionally, narrower ranges for the generator's parameters::

    generator = "stripes"
    weight = 1.0
    description = "Fine diagonal pinstripes"
    [params]
    period = [3, 8]     # drawn per asset (uniform, or log-uniform for "log" params)
    angle = 45          # a single number fixes the parameter

Parameters not listed keep the generator's default range. Unknown keys,
generators and parameters, and ranges outside the generator's bounds are
refused with one line naming the file and the key (``UserError``), so a
user adds a family by writing a file, without code.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.assets.catalog import generators
from datagen.assets.registry import Generator
from datagen.errors import UserError

_SPEC_KEYS = {"generator", "weight", "description", "params"}


@dataclass(frozen=True)
class FamilySpec:
    """A validated family: its generator and the (low, high) range of every parameter."""

    name: str
    role: str
    generator: Generator
    ranges: dict[str, tuple[float, float]]
    weight: float
    description: str

    def draw_params(self, rng: np.random.Generator) -> dict:
        """One value per parameter (fixed parameters have low == high)."""
        return {name: self.generator.params[name].draw(rng, low, high)
                for name, (low, high) in self.ranges.items()}

    def generate(self, rng: np.random.Generator, width: int, height: int) -> tuple[np.ndarray, dict, dict]:
        """Draw parameters and make one asset of ``width x height``: (array, parameters, source).

        The source says what the asset was made from: this family, and the
        bundled photograph it used, if any.
        """
        params = self.draw_params(rng)
        made = self.generator.function(rng, width, height, params)
        array, used = made if isinstance(made, tuple) else (made, None)
        return array, params, {"kind": "procedural", "family": self.name, **(used or {})}


def load_spec(path: str | Path, role: str) -> FamilySpec:
    """Read and validate one spec file of ``role`` ("background" or "foreground")."""
    path = Path(path)
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"asset spec {path} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"asset spec {path}: not valid TOML ({exc})") from None

    def fail(key, problem):
        raise UserError(f"asset spec {path}: {key}: {problem}")

    unknown = sorted(set(document) - _SPEC_KEYS)
    if unknown:
        fail(unknown[0], f"unknown key; allowed keys are {', '.join(sorted(_SPEC_KEYS))}")
    known = generators(role)
    name = document.get("generator")
    if name is None:
        fail("generator", f"missing; name one of the {role} generators: {', '.join(sorted(known))}")
    if name not in known:
        fail("generator", f"unknown {role} generator {name!r}; known: {', '.join(sorted(known))}")
    generator = known[name]
    weight = document.get("weight", 1.0)
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight > 0 \
            or not math.isfinite(weight):
        fail("weight", f"must be a positive number, got {weight!r}")
    description = document.get("description", generator.doc.splitlines()[0] if generator.doc else "")
    if not isinstance(description, str):
        fail("description", "must be a string")
    overrides = document.get("params", {})
    if not isinstance(overrides, dict):
        fail("params", "must be a table of parameter = value or [low, high]")
    for key in sorted(set(overrides) - set(generator.params)):
        fail(f"params.{key}", f"generator {name!r} has no such parameter; it takes "
                              f"{', '.join(sorted(generator.params))}")
    ranges = {}
    for key, param in generator.params.items():
        value = overrides.get(key, list(param.default))
        ranges[key] = _range(value, param, lambda problem, key=key: fail(f"params.{key}", problem))
    return FamilySpec(path.stem, role, generator, ranges, float(weight), description)


def _range(value, param, fail) -> tuple[float, float]:
    if isinstance(value, list) and len(value) == 2:
        low, high = value
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        low = high = value
    else:
        fail(f"must be a number or [low, high], got {value!r}")
    for bound in (low, high):
        if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not math.isfinite(bound):
            fail(f"must hold finite numbers, got {value!r}")
        if param.kind == "int" and int(bound) != bound:
            fail(f"is an integer parameter, got {value!r}")
    if low > high:
        fail(f"range [{low}, {high}] is reversed; write [low, high]")
    if low < param.bounds[0] or high > param.bounds[1]:
        fail(f"[{low}, {high}] leaves the allowed range [{param.bounds[0]}, {param.bounds[1]}] "
             f"({param.doc})")
    return float(low), float(high)


def load_specs(folder: str | Path, role: str) -> tuple[FamilySpec, ...]:
    """Every ``*.toml`` family in ``folder``, sorted by file name (so draws are reproducible)."""
    folder = Path(folder)
    paths = sorted(folder.glob("*.toml"))
    if not paths:
        raise UserError(f"no {role} asset specs (*.toml) in {folder}")
    return tuple(load_spec(path, role) for path in paths)
