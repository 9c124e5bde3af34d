"""Every procedural generator the spec files may name, by role.

Importing the generator modules registers them (``registry.register``);
this module is the one place that imports them all, so the registry itself
depends on nothing and there is no import cycle.
"""
from __future__ import annotations

from datagen.assets import backgrounds, dead_leaves, fine_structure, foregrounds, photos  # noqa: F401
from datagen.assets.registry import GENERATORS, Generator


def generators(role: str) -> dict[str, Generator]:
    """Every registered generator of ``role`` ("background" or "foreground")."""
    return {name: gen for name, gen in GENERATORS.items() if gen.role == role}
