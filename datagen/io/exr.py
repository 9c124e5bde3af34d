"""OpenEXR stacks: named multi-channel layers in one scanline file, written atomically.

A key ``"bokeh"`` with an (H, W, 3) array becomes channels ``bokeh.R/G/B``
(``(H, W, 4)``: ``.R/G/B/A``; ``(H, W)``: the bare name). The pixel type follows
the dtype: float16 -> HALF, float32 -> FLOAT, uint32 -> UINT. Compression is
ZIP (lossless deflate, blocks of 16 scanlines) at deflate level ``ZIP_LEVEL`` = 1
rather than OpenEXR's default 4: on the variant stacks of a 512 px build it
spends about 35 % less CPU for files about 2 % larger, and any ZIP reader
decodes it (the level is the encoder's effort; the stream format is the same).
Custom header attributes (strings, numbers) round-trip.

OpenEXR's Python API reads every channel of a file, so group what one
consumer loads together into one file.

The file is encoded in memory and written by ``write_bytes_atomic``: OpenEXR
writing to a path drops the error of its last buffered write (a small file
"written" to a full disk comes out short without an exception), while a
Python write raises ``OSError(ENOSPC)`` and the rename never happens.

Reading a damaged file makes OpenEXR's C++ library print its own lines to
file descriptor 2 before Python sees an exception; reads redirect that
descriptor into a buffer (``_c_library_stderr``) and put what it said into
the exception's one line instead.
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import io
import os
import sys
import tempfile
import threading

import numpy as np
import OpenEXR

from datagen.io.atomic import write_bytes_atomic

#: Deflate level of the ZIP compression (1 = fastest, 9 = smallest; OpenEXR's default is 4).
ZIP_LEVEL = 1

_ALLOWED = (np.float16, np.float32, np.uint32)
_RESERVED = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder",
             "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth", "type"}


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray],
              attributes: dict | None = None) -> None:
    """Write ``channels`` (name -> (H, W) or (H, W, 3|4) array) to ``path`` atomically."""
    if not channels:
        raise ValueError("an EXR stack needs at least one channel")
    shapes = {array.shape[:2] for array in channels.values()}
    if len(shapes) != 1:
        raise ValueError(f"all channels of one EXR must share a size, got {sorted(shapes)}")
    prepared = {}
    for name, array in channels.items():
        if array.dtype.type not in _ALLOWED:
            raise TypeError(f"channel {name!r}: dtype {array.dtype} is not float16/float32/uint32")
        if array.ndim == 3 and array.shape[2] not in (1, 3, 4):
            raise ValueError(f"channel {name!r}: last axis must be 3 (RGB) or 4 (RGBA)")
        prepared[name] = np.ascontiguousarray(array[..., 0] if array.ndim == 3 and array.shape[2] == 1 else array)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (attributes or {}).items():
        if key in _RESERVED:
            raise ValueError(f"attribute {key!r} is reserved by OpenEXR")
        header[key] = value
    _set_zip_level()
    encoded = io.BytesIO()
    OpenEXR.File(header, prepared).write(encoded)
    write_bytes_atomic(path, encoded.getvalue())


@functools.cache
def _set_zip_level() -> int:
    """Make ``ZIP_LEVEL`` OpenEXR's deflate level for the files this process writes; return the level in use.

    The Python binding has no argument for it; the level is a process-wide
    default of OpenEXR's core library (its public C API
    ``exr_set_default_zip_compression_level``, linked into the binding), which
    every header created afterwards takes. The level is only the encoder's
    effort, so a binding that does not export the call (OpenEXR is ``>= 3.3``,
    not pinned) keeps its default and writes the same pixels, a little slower.
    """
    try:
        core = ctypes.CDLL(OpenEXR.__file__)
        setter, getter = core.exr_set_default_zip_compression_level, core.exr_get_default_zip_compression_level
    except (OSError, AttributeError):
        return -1  # OpenEXR's own default
    setter.restype = getter.restype = None
    setter(ctypes.c_int(ZIP_LEVEL))
    level = ctypes.c_int(-2)
    getter(ctypes.byref(level))
    return level.value


def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Read every channel (grouped back into RGB/RGBA arrays) and the custom attributes."""
    with _c_library_stderr(path), OpenEXR.File(str(path)) as exr:
        channels = {name: channel.pixels.copy() for name, channel in exr.channels().items()}
        attributes = {key: value for key, value in exr.header().items() if key not in _RESERVED}
    return channels, attributes


def read_exr_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of the data window, from the header alone (no pixel is read)."""
    with _c_library_stderr(path), OpenEXR.File(str(path), header_only=True) as exr:
        (x0, y0), (x1, y1) = exr.header()["dataWindow"]
    return int(x1) - int(x0) + 1, int(y1) - int(y0) + 1


_STDERR_LOCK = threading.Lock()


@contextlib.contextmanager
def _c_library_stderr(path):
    """Send file descriptor 2 to a buffer while OpenEXR reads ``path``.

    On an exception, its text (distinct lines joined into one, at most 300
    characters) is added to the
    exception as ``RuntimeError(path: ...)``; on success it is dropped, since
    OpenEXR prints only about damaged files. Descriptor 2 is process-wide, so
    reads that capture it take turns.
    """
    with _STDERR_LOCK, tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield
        except Exception as exc:
            os.dup2(saved, 2)
            sink.seek(0)
            lines = sink.read(4000).decode("utf-8", "replace").splitlines()
            said = " / ".join(dict.fromkeys(" ".join(line.split()) for line in lines if line.strip()))
            said = said if len(said) <= 300 else said[:297] + "..."
            detail = f"{exc}; OpenEXR: {said}" if said else str(exc)
            raise RuntimeError(f"{os.fspath(path)}: {detail}") from None
        finally:
            os.dup2(saved, 2)
            os.close(saved)
