"""Crash-safe writes: write under a temporary name in the same folder, fsync, rename.

A reader (or a resumed build) sees either the old file or the complete new
one, never a partial file. Temporary names start with ``.tmp-`` so that a
cleaner can find what a killed writer left behind.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from datagen.errors import UserError

TEMP_PREFIX = ".tmp-"
#: Lock files (``datagen.pipeline.lock``) share the prefix but are never removed as leftovers.
LOCK_PREFIX = TEMP_PREFIX + "build"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=TEMP_PREFIX + path.name + ".", suffix=path.suffix,
                                    dir=path.parent)
    os.close(fd)
    # mkstemp creates 0600; datasets are shared, so use the umask like open() does.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_name, 0o666 & ~umask)
    try:
        yield Path(tmp_name)
        with open(tmp_name, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)


def make_output_folder(folder: str | os.PathLike, flag: str = "--out") -> Path:
    """Create ``folder`` (and its parents) and check a file can be created in it.

    The check at the boundary, before any work: a path under a regular file,
    in a read-only or virtual file system (``/proc``) or without permission
    raises one ``UserError`` line naming ``flag`` instead of a traceback later.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UserError(f"{flag} {folder} is a file; give a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=TEMP_PREFIX + "probe.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"{flag} {folder}: cannot write there ({exc.strerror}); "
                        "choose a writable folder") from None
    return folder


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def remove_temporaries(folder: str | os.PathLike, recursive: bool = True) -> int:
    """Delete the ``.tmp-*`` files a killed writer left under ``folder`` (not lock files; only those
    directly in it unless ``recursive``); return the count."""
    count = 0
    for tmp in (Path(folder).rglob if recursive else Path(folder).glob)(TEMP_PREFIX + "*"):
        if tmp.is_file() and not tmp.name.startswith(LOCK_PREFIX):
            tmp.unlink()
            count += 1
    return count
