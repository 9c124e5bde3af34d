"""The asset library the sampler draws from: background and foreground sources with weights.

A source is either a procedural family (``datagen.assets.spec.FamilySpec``,
from ``assets_spec/``) or a user folder (``datagen.assets.user_assets``);
both offer ``name``, ``weight`` and ``generate(rng, width, height)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.assets.spec import load_specs
from datagen.assets.user_assets import open_folder
from datagen.errors import UserError

#: The bundled family specs, found relative to the package (repository layout).
BUNDLED_SPECS = Path(__file__).resolve().parents[2] / "assets_spec"


@dataclass(frozen=True)
class Library:
    backgrounds: tuple
    foregrounds: tuple

    @staticmethod
    def pick(rng: np.random.Generator, sources: tuple):
        """One source, chosen with probability proportional to its weight."""
        weights = np.array([source.weight for source in sources], dtype=np.float64)
        return sources[int(rng.choice(len(sources), p=weights / weights.sum()))]


def load_library(backgrounds_dir=None, foregrounds_dir=None, specs_dir=BUNDLED_SPECS) -> Library:
    """The bundled procedural families, with either role replaced by a user folder if given."""
    specs_dir = Path(specs_dir)
    if (backgrounds_dir is None or foregrounds_dir is None) and not specs_dir.is_dir():
        raise UserError(f"bundled asset specs not found at {specs_dir}; "
                        "install from the repository (pip install -e .) or pass --backgrounds/--foregrounds")
    backgrounds = (open_folder(backgrounds_dir, "background"),) if backgrounds_dir is not None \
        else load_specs(specs_dir / "backgrounds", "background")
    foregrounds = (open_folder(foregrounds_dir, "foreground"),) if foregrounds_dir is not None \
        else load_specs(specs_dir / "foregrounds", "foreground")
    return Library(backgrounds, foregrounds)
