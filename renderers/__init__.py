"""Renderers over the layered scene model: pure functions of (scene, lens, budget).

No module in this package reads or writes files.
"""
from renderers.errors import InvalidInput
from renderers.scene import Aperture, Layer, Lens, Scene

__all__ = ["Aperture", "InvalidInput", "Layer", "Lens", "Scene"]
