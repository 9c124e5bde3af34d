"""One module per ``datagen`` sub-command: argument parsing and reporting only.

The work itself lives in the stage packages (``datagen.sampler``,
``renderers``, ``datagen.build``, ...); a command wires flags to them.
"""
