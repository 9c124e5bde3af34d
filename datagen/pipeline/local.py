"""The local runner: scene tasks in a process pool on one machine.

The order of work, resume, progress, failures and the index are
``runner.run_build``'s; this module only executes scene tasks: in this
process for one worker, else in a ``forkserver`` process pool (numba and
OpenEXR are not fork-safe once threads exist). Pool workers send their
per-variant progress through a queue, read here between results.
Each worker uses ``cpu_count // workers`` numba threads so the machine is not
oversubscribed; results do not depend on it. Worker count and completion order change no
byte: each scene's files depend only on (recipe, seed, index).

Workers die with the build. A worker's parent is the forkserver, which
stays alive as long as any worker does, and a worker blocked on (or busy
with) a task does not notice that the main process is gone; so a parent-death
signal would never come, and a main process killed by the OOM killer or
``kill -9`` would leave workers finishing their scenes after the folder's
lock was released. Each worker therefore watches the main process through a
pidfd (``os.pidfd_open``: no pid reuse can fool it) on a watchdog thread,
and SIGKILLs itself the moment the main process ends. Its half-written
temporaries are then removed by the next build.
"""
from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import os
import queue
import select
import signal
import threading

from datagen.pipeline.runner import BuildSummary, SceneFailure, build_scene_task, describe_failure, run_build
from datagen.pipeline.scene_job import BuildJob
from datagen.pipeline.shard import Shard


def build_local(job: BuildJob, scenes: int, workers: int = 1, progress: bool = True,
                shard: Shard | None = None, checksums: bool = True, adopt: bool = False,
                rescan: bool = False) -> BuildSummary:
    """Build scenes ``0 .. scenes-1`` of ``job`` (or ``shard``'s share), skipping complete ones.

    ``checksums``, ``adopt`` and ``rescan`` are ``runner.run_build``'s.
    """
    return run_build(job, scenes, functools.partial(_run, workers=workers), shard=shard,
                     progress=progress, checksums=checksums, adopt=adopt, rescan=rescan)


def _run(job, indices, fault, workers, progress=None):
    """Yield (index, record dict | SceneFailure) as scenes finish; pass variants to ``progress``."""
    if workers <= 1:
        for index in indices:
            yield index, _guarded(job, index, fault, progress)
        return
    context = multiprocessing.get_context("forkserver")
    threads = max(1, (os.cpu_count() or 1) // workers)
    # Handed to each worker as it starts (a multiprocessing queue travels only that way); no
    # manager process: starting one re-imports the CLI and delayed every pool build by seconds.
    events = context.Queue()
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                initializer=_init_worker,
                                                initargs=(threads, events, os.getpid())) as pool:
        futures = {pool.submit(_pooled, job, index, fault): index for index in indices}
        pending = set(futures)
        try:
            while pending:
                done, pending = concurrent.futures.wait(
                    pending, timeout=_POLL_SECONDS, return_when=concurrent.futures.FIRST_COMPLETED)
                _drain(events, progress)
                for future in done:
                    try:
                        outcome = future.result()
                    except concurrent.futures.process.BrokenProcessPool:
                        # A worker died (killed, out of memory): its scenes stay unfinished.
                        outcome = SceneFailure("a worker process died; rerun to resume")
                    yield futures[future], outcome
            _drain(events, progress)
        except BaseException:
            for future in futures:
                future.cancel()
            raise


#: How often the pool loop passes variant progress on while no scene finishes.
_POLL_SECONDS = 0.5
#: In a pool worker: the queue its scene tasks put their ``VariantDone`` events on.
_worker_events = None


def _drain(events, progress):
    """Pass on the events that have arrived (a scene's may come after its outcome: the runner
    counts them only for scenes still running)."""
    while True:
        try:
            event = events.get_nowait()
        except queue.Empty:
            return
        if progress is not None:
            progress(event)


def _pooled(job, index, fault):
    return _guarded(job, index, fault, _worker_events.put)


def _guarded(job, index, fault, progress):
    # A failing scene is reported, not fatal: the other scenes still get built.
    try:
        return build_scene_task(job, index, fault, progress)
    except Exception as exc:  # noqa: BLE001 - any renderer failure becomes a recorded failure
        return describe_failure(exc)


def _init_worker(threads: int, events, build_pid: int) -> None:
    global _worker_events
    _die_with_the_build(build_pid)
    # Progress is best effort: a worker exits without waiting to flush undelivered events.
    events.cancel_join_thread()
    _worker_events = events
    import numba
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


def _die_with_the_build(build_pid: int) -> None:
    """SIGKILL this worker as soon as process ``build_pid`` ends (now, if it already has)."""
    try:
        pidfd = os.pidfd_open(build_pid)
    except ProcessLookupError:
        os._exit(1)

    def watch():
        select.select([pidfd], [], [])  # readable once the process has exited
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="datagen-build-watchdog", daemon=True).start()
