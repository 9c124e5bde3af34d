"""bokeh-datagen: synthetic bokeh training data in the manner of BokehMe, Sec. 3.

Stages live apart: ``datagen.assets`` and ``datagen.sampler`` make scenes,
``renderers`` renders them (pure functions, no I/O), ``datagen.io`` writes and
reads files, ``datagen.pipeline`` orchestrates, ``datagen.commands`` is the CLI.
"""
import renderers  # noqa: F401 (first: it chooses numba's cache folder, renderers.compiled_cache)

__version__ = "0.1.0"
