"""Assets for the Sec. 3 sampler: procedural families declared in ``assets_spec/``, or user folders.

``load_library(backgrounds_dir=None, foregrounds_dir=None)`` returns the
``Library`` the sampler draws from. Backgrounds are linear HDR RGB,
foregrounds premultiplied linear RGBA (``docs/conventions.md``).
"""
from datagen.assets.library import Library, load_library

__all__ = ["Library", "load_library"]
