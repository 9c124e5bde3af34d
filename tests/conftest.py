"""Small scene builders shared by the test modules (import them: ``from conftest import ...``)."""
import numpy as np

from renderers.scene import Layer


def constant_layer(h, w, colour, alpha=1.0, offset=(0, 0), plane=(0.0, 0.0, 0.2)):
    """An (h, w) layer of one straight colour at coverage ``alpha``, stored premultiplied."""
    rgba = np.zeros((h, w, 4), np.float32)
    rgba[..., :3] = np.asarray(colour, np.float32) * alpha
    rgba[..., 3] = alpha
    return Layer(rgba, offset, plane)
