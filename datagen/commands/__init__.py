"""One module per ``datagen`` sub-command: argument parsing and reporting only.

The work itself lives in the stage packages (``datagen.sampler``,
``renderers``, ``datagen.pipeline``, ...); a command wires flags to them.
"""
