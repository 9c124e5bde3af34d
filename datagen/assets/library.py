"""The asset library the sampler draws from: background and foreground sources with weights.

A source is either a procedural family (``datagen.assets.spec.FamilySpec``,
from ``assets_spec/``) or a user folder (``datagen.assets.user_assets``);
both offer ``name``, ``weight`` and ``generate(rng, width, height)``.
"""
from __future__ import annotations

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


def load_library(backgrounds_dir=None, foregrounds_dir=None, specs_dir=None) -> Library:
    """The bundled procedural families, with either role replaced by a user folder if given."""
    specs_dir = bundled_specs_dir() if specs_dir is None else Path(specs_dir)
    if (backgrounds_dir is None or foregrounds_dir is None) and not specs_dir.is_dir():
        raise UserError(f"asset specs not found at {specs_dir}; reinstall bokeh-datagen "
                        "(its wheel ships them) or pass --backgrounds/--foregrounds")
    backgrounds = (open_folder(backgrounds_dir, "background"),) if backgrounds_dir is not None \
        else load_specs(specs_dir / "backgrounds", "background")
    foregrounds = (open_folder(foregrounds_dir, "foreground"),) if foregrounds_dir is not None \
        else load_specs(specs_dir / "foregrounds", "foreground")
    return Library(backgrounds, foregrounds)
