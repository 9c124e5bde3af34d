"""Where numba keeps the compiled code of this project: one folder per version of its sources.

numba's on-disk cache (``cache=True``) is checked against the source file
of the cached function only: a function compiled with another module's
constant or inlined helper keeps the old machine code after that module
changes (numba's "changes in symbols defined in another file are not
detected"; global variables are "treated as constants"). The kernel inlines
the sampler, the aperture map and the layers' hit and texel lookups, and the planner reads
the control variate's limits from ``exact``, so an edit there would leave
renders running code that is no longer in the tree. The cache folder is
therefore named after a hash of every ``.py`` file of the ``renderers`` and
``datagen`` packages: any edit selects a fresh folder, and unchanged sources
share one across processes, workers and runs.

The folder lies under ``$NUMBA_CACHE_DIR`` where that is set, else under
``$XDG_CACHE_HOME/bokeh-datagen/numba`` (``~/.cache`` by default). Folders
of other source versions are left alone (another checkout may be using
one); deleting the whole ``numba`` folder is always safe between runs.

This module reads the packages' own sources, the one file access of
``renderers`` (imported first by both packages' ``__init__``, before any
compiled function is defined).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

_PACKAGES = ("renderers", "datagen")


def source_hash(root: Path) -> str:
    """16 hex digits of SHA-256 over the relative path and bytes of every .py file of the packages."""
    digest = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(b"\0")
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()[:16]


def cache_folder(root: Path, environ=os.environ) -> Path:
    """The compiled-code folder for the sources under ``root`` (see the module docstring); a
    ``NUMBA_CACHE_DIR`` that already names it (set by ``select`` in a parent process) is kept."""
    version = source_hash(root)
    base = environ.get("NUMBA_CACHE_DIR")
    if not base:
        base = Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bokeh-datagen" / "numba"
    base = Path(base)
    return base if base.name == version else base / version


def select() -> None:
    """Point numba's cache at this source version's folder (before any ``cache=True`` function exists).

    Set in the environment too: numba re-reads its configuration from there when a ``NUMBA_`` variable
    changes, and worker processes inherit it."""
    try:
        folder = str(cache_folder(Path(__file__).resolve().parent.parent))
    except (OSError, RuntimeError):  # unreadable sources or no home folder: numba's own default stays
        return
    os.environ["NUMBA_CACHE_DIR"] = folder
    import numba

    numba.config.CACHE_DIR = folder
