"""The table of procedural generators that asset spec files may name.

A generator is a function ``generate(rng, width, height, params) -> array``
registered under a name and a role:

* ``"background"``: returns linear HDR RGB, float32 ``(height, width, 3)``, >= 0;
* ``"foreground"``: returns premultiplied linear RGBA, float32 ``(height, width, 4)``.

A generator that uses a file (a bundled photograph) returns ``(array,
source)`` instead, ``source`` a JSON-able dict naming the file, so the
scene's sidecar says what each layer was made from.

It declares every parameter it reads as a ``Param``: the kind of draw, the
bounds a spec may use, and the default range. A spec file
(``datagen.assets.spec``) narrows these ranges; the sampler draws one value
per parameter per asset and records it in the scene's metadata.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from datagen import draws

ROLES = ("background", "foreground")


@dataclass(frozen=True)
class Param:
    """One generator parameter.

    kind: ``"float"`` (uniform), ``"log"`` (log-uniform, for scales and
        counts spanning decades) or ``"int"`` (uniform integer, both ends
        included).
    bounds: the (min, max) any spec may ask for.
    default: the (low, high) range drawn from when a spec does not set it.
    doc: what the parameter is, with its unit.
    """

    kind: str
    bounds: tuple[float, float]
    default: tuple[float, float]
    doc: str

    def draw(self, rng: np.random.Generator, low: float, high: float):
        if low == high:  # a fixed parameter: no draw (and no exp(log(x)) rounding)
            return int(low) if self.kind == "int" else float(low)
        if self.kind == "int":
            return int(rng.integers(int(low), int(high), endpoint=True))
        if self.kind == "log":
            return draws.log_uniform(rng.uniform(), low, high)
        return draws.uniform(rng.uniform(), low, high)


@dataclass(frozen=True)
class Generator:
    name: str
    role: str
    function: Callable
    params: dict[str, Param]
    doc: str


GENERATORS: dict[str, Generator] = {}


def register(role: str, name: str, params: dict[str, Param]):
    """Decorator: add ``function`` to the table under ``name``."""
    assert role in ROLES, role

    def decorate(function):
        assert name not in GENERATORS, f"generator {name!r} registered twice"
        GENERATORS[name] = Generator(name, role, function, params, (function.__doc__ or "").strip())
        return function

    return decorate
