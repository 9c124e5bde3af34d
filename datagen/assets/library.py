"""The asset library the sampler draws from: background and foreground sources with weights.

A source is either a procedural family (``datagen.assets.spec.FamilySpec``,
from ``assets_spec/``) or a user folder (``datagen.assets.user_assets``);
both offer ``name``, ``weight`` and ``generate(rng, width, height) ->
(array, params, source)``.

The mix: each role's procedural families keep their spec weights unless
``*_weights`` overrides them (family name -> weight; 0 leaves a family out).
A user folder of that role is drawn with probability ``*_share`` and the
procedural families share the rest in proportion to their weights; share 1
(the default) uses the folder alone.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from datagen.assets.spec import load_specs
from datagen.assets.user_assets import open_folder
from datagen.errors import UserError


def bundled_specs_dir() -> Path:
    """The bundled family specs (the design card's top-level ``assets_spec/``).

    From a source tree that is the checkout's own folder; an installed wheel
    carries the same files as the package data ``datagen.assets_spec``. The
    checkout is asked first so that a second checkout run in place reads its
    own specs, not those an editable install points at.
    """
    checkout = Path(__file__).resolve().parents[2] / "assets_spec"
    if checkout.is_dir():
        return checkout
    return Path(str(resources.files("datagen") / "assets_spec"))


@dataclass(frozen=True)
class Library:
    backgrounds: tuple
    foregrounds: tuple

    @staticmethod
    def pick(rng: np.random.Generator, sources: tuple):
        """One source, chosen with probability proportional to its weight."""
        weights = np.array([source.weight for source in sources], dtype=np.float64)
        return sources[int(rng.choice(len(sources), p=weights / weights.sum()))]

    def files(self) -> dict:
        """``{"backgrounds": {name: sha256}, "foregrounds": {...}}`` of the user folders' files."""
        return {f"{role}s": {path.name: checksum for source in sources if hasattr(source, "checksums")
                             for path, checksum in zip(source.paths, source.checksums)}
                for role, sources in (("background", self.backgrounds), ("foreground", self.foregrounds))}

def load_library(backgrounds_dir=None, foregrounds_dir=None, specs_dir=None, *,
                 background_share: float = 1.0, foreground_share: float = 1.0,
                 background_weights: dict | None = None, foreground_weights: dict | None = None,
                 alpha_mode: str = "auto") -> Library:
    """The bundled procedural families, mixed with (or replaced by) a user folder per role if given."""
    specs_dir = bundled_specs_dir() if specs_dir is None else Path(specs_dir)
    return Library(
        _sources("background", backgrounds_dir, specs_dir, background_share, background_weights, alpha_mode),
        _sources("foreground", foregrounds_dir, specs_dir, foreground_share, foreground_weights, alpha_mode))


def _sources(role, folder, specs_dir, share, weights, alpha_mode) -> tuple:
    if not 0.0 <= share <= 1.0:
        raise UserError(f"{role} share {share}: use a share of user {role}s in [0, 1]")
    user = open_folder(folder, role, alpha_mode) if folder is not None else None
    if user is not None and share == 1.0:
        return (user,)
    if not specs_dir.is_dir():
        raise UserError(f"asset specs not found at {specs_dir}; reinstall bokeh-datagen "
                        "(its wheel ships them) or pass --backgrounds/--foregrounds")
    families = load_specs(specs_dir / f"{role}s", role)
    if weights:
        known = {family.name for family in families}
        unknown = sorted(set(weights) - known)
        if unknown:
            raise UserError(f"{role} family {unknown[0]!r} in the weights is not one of {', '.join(sorted(known))}")
        for name, weight in weights.items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight >= 0:
                raise UserError(f"{role} family weight {name} = {weight!r}: use a number >= 0")
        families = tuple(dataclasses.replace(family, weight=float(weights.get(family.name, family.weight)))
                         for family in families)
        families = tuple(family for family in families if family.weight > 0)
        if not families:
            raise UserError(f"every {role} family has weight 0; give at least one a positive weight")
    if user is None or share == 0.0:
        return families
    total = sum(family.weight for family in families)
    return families + (dataclasses.replace(user, weight=total * share / (1.0 - share)),)
