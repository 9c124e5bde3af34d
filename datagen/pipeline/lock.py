"""One writer per dataset folder: ``flock``'d lock files held for a build's whole lifetime.

An unsharded build holds ``OUT/.tmp-build.lock`` exclusively. A shard build
(``--shard i/n``; many may share ``OUT``) holds it shared, so that no
unsharded build runs beside shards, and holds ``OUT/.tmp-build-shard-I-of-N.lock``
exclusively, so that one shard has one writer. A second build is refused with
one line naming the holder: the exclusive holder writes its pid, host and
start time into its lock file; the lock itself is the kernel's ``flock``,
which is released when the holder exits however it dies, so a killed build
never leaves a stale lock (no pid guessing). On NFS, Linux maps ``flock`` to
POSIX byte-range locks, which the NFS lock manager serves across machines.

The lock files start with ``.tmp-`` so that the folder checks of
``datagen.pipeline.output`` treat them as housekeeping, and
``remove_temporaries`` never deletes them. The last holder removes a lock
file when it lets go (a shard build only once no other shard holds the
folder's); a build that takes a lock checks that the file it locked is still
the one at that path, so removing it never lets two builds in.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from datagen.errors import UserError
from datagen.io.atomic import LOCK_PREFIX

DATASET_LOCK = LOCK_PREFIX + ".lock"
_SHARED_HOLDERS = "shard builds"


def shard_lock_name(shard) -> str:
    return f"{LOCK_PREFIX}-shard-{shard.index}-of-{shard.count}.lock"


@contextlib.contextmanager
def build_lock(out: str | os.PathLike, shard=None):
    """Hold the folder's lock (and ``shard``'s) for the ``with`` body; UserError if another build holds it."""
    out = Path(out)
    if shard is None:
        with _flock(out / DATASET_LOCK, exclusive=True, label=f"{out}"):
            yield
        return
    with _flock(out / DATASET_LOCK, exclusive=False, label=f"{out}"), \
            _flock(out / shard_lock_name(shard), exclusive=True, label=f"shard {shard} of {out}"):
        yield


@contextlib.contextmanager
def _flock(path: Path, exclusive: bool, label: str):
    fd = _locked_descriptor(path, exclusive, label)
    try:
        text = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                           "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                           "command": " ".join(sys.argv)}) if exclusive else _SHARED_HOLDERS
        os.ftruncate(fd, 0)
        os.pwrite(fd, text.encode("utf-8") + b"\n", 0)
        yield
    finally:
        _remove_if_last(fd, path, exclusive)
        os.close(fd)  # releases the lock


def _remove_if_last(fd: int, path: Path, exclusive: bool) -> None:
    """Remove the lock file while still holding it exclusively (the last shard out does it)."""
    if not exclusive:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return
    path.unlink(missing_ok=True)


def _locked_descriptor(path: Path, exclusive: bool, label: str) -> int:
    """An open descriptor of ``path`` holding its flock; UserError naming the holder if it is taken."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise UserError(f"{label} is being written by another build ({holder}, lock "
                            f"{path.name}); wait for it to end or stop it, then rerun") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # its last holder removed it meanwhile: lock the file now at ``path``


def _holder(fd: int) -> str:
    """Who holds the lock, from what the holder wrote into the file."""
    text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
    if text == _SHARED_HOLDERS:
        return f"held by {_SHARED_HOLDERS}"
    try:
        holder = json.loads(text)
        return f"pid {holder['pid']} on host {holder['host']}, started {holder['started']}"
    except (ValueError, KeyError, TypeError):
        return "holder unknown"
