"""Choose the Mitsuba 3 variant: the LLVM JIT where a usable libLLVM exists, else ``scalar_rgb``.

Dr.Jit's LLVM backend loads libLLVM at run time, from ``DRJIT_LIBLLVM_PATH``
when that is set *before mitsuba is first imported*. On Debian, LLVM 14 and
15 make Dr.Jit 1.5 abort while compiling ("Cannot select: fminimum"), which
no ``try`` can catch, so only libLLVM major version >= ``MIN_LLVM_MAJOR`` (19
is the one known to work) is ever handed to it. Without one, or when the
LLVM variant fails to start, Mitsuba runs as ``scalar_rgb``: the same
integrator, slower. The caller is told which variant it got.

This is the layer that configures Mitsuba (environment, system folders), so
that ``renderers.mitsuba_ref`` stays pure: it takes the module that
``load_mitsuba`` returns.
"""
from __future__ import annotations

import glob
import os
import re
import sys

LLVM_VARIANT = "llvm_ad_rgb"
SCALAR_VARIANT = "scalar_rgb"
VARIANTS = (LLVM_VARIANT, SCALAR_VARIANT)
MIN_LLVM_MAJOR = 19

#: Where Debian/Ubuntu (and local builds) put libLLVM; the version is in the name or folder.
_LIBLLVM_PATTERNS = (
    "/usr/lib/*/libLLVM-*.so*",
    "/usr/lib/*/libLLVM.so.*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
)
_MAJOR_IN_FOLDER = re.compile(r"/llvm-(\d+)/")
_MAJOR_IN_NAME = re.compile(r"libLLVM(?:-|\.so\.)(\d+)")


def llvm_major(path: str) -> int | None:
    """The LLVM major version a library path names, or None.

    ``/usr/lib/llvm-19/lib/libLLVM.so.1`` -> 19 (the folder wins: ``.so.1`` is
    an ABI number there), ``libLLVM-19.so`` -> 19, ``libLLVM.so.19.1`` -> 19.
    """
    found = _MAJOR_IN_FOLDER.search(path) or _MAJOR_IN_NAME.search(path)
    return int(found.group(1)) if found else None


def find_libllvm() -> str | None:
    """Path of the newest installed libLLVM with major version >= MIN_LLVM_MAJOR, or None."""
    best = None
    for pattern in _LIBLLVM_PATTERNS:
        for path in sorted(glob.glob(pattern)):
            major = llvm_major(path)
            if major is None or major < MIN_LLVM_MAJOR or not os.path.isfile(path):
                continue
            if best is None or major > best[0]:
                best = (major, path)
    return best[1] if best else None


def load_mitsuba(variant: str | None = None):
    """Import mitsuba with a variant set; returns ``(mitsuba module, variant name)``.

    ``variant=None`` takes ``llvm_ad_rgb`` when a usable libLLVM is found (or
    ``DRJIT_LIBLLVM_PATH`` was set by the user) and falls back to
    ``scalar_rgb``; naming a variant insists on it (ImportError if it cannot
    start).
    """
    if variant is not None and variant not in VARIANTS:
        raise ValueError(f"unknown Mitsuba variant {variant!r}; use one of {', '.join(VARIANTS)}")
    if "mitsuba" not in sys.modules and not os.environ.get("DRJIT_LIBLLVM_PATH"):
        libllvm = find_libllvm()
        if libllvm is not None:
            os.environ["DRJIT_LIBLLVM_PATH"] = libllvm
    import mitsuba

    wanted = [variant] if variant is not None else list(VARIANTS)
    if variant is None and not os.environ.get("DRJIT_LIBLLVM_PATH"):
        # Dr.Jit's own search could pick up an LLVM that crashes it.
        wanted.remove(LLVM_VARIANT)
    failure = None
    for name in wanted:
        try:
            mitsuba.set_variant(name)
            if name == LLVM_VARIANT:
                mitsuba.Float([0.0])  # starts the JIT; raises if libLLVM cannot be used
            return mitsuba, name
        except (ImportError, AttributeError, RuntimeError) as exc:
            failure = exc
    raise ImportError(f"no Mitsuba variant could start (tried {', '.join(wanted)}): {failure}")
