"""Renderers over the layered scene model: pure functions of (scene, lens, budget).

No module in this package writes files; one reads some, first of all: ``compiled_cache`` hashes
the packages' own sources to name numba's cache folder.
"""
from renderers import compiled_cache

compiled_cache.select()

from renderers.errors import InvalidInput  # noqa: E402 (after the cache folder is chosen)
from renderers.scene import Aperture, Layer, Lens, Scene  # noqa: E402

__all__ = ["Aperture", "InvalidInput", "Layer", "Lens", "Scene"]
