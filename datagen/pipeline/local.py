"""The local runner: scene tasks in a process pool on one machine.

The order of work, resume, progress, failures and the manifest are
``runner.run_build``'s; this module only executes scene tasks: in this
process for one worker, else in a ``forkserver`` process pool (numba and
OpenEXR are not fork-safe once threads exist). Each worker uses
``cpu_count // workers`` numba threads so the machine is not oversubscribed;
results do not depend on it. Worker count and completion order change no
byte: each scene's files depend only on (recipe, seed, index).
"""
from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing
import os

from datagen.pipeline.runner import BuildSummary, SceneFailure, build_scene_task, describe_failure, run_build
from datagen.pipeline.scene_job import BuildJob
from datagen.pipeline.shard import Shard


def build_local(job: BuildJob, scenes: int, workers: int = 1, progress: bool = True,
                shard: Shard | None = None) -> BuildSummary:
    """Build scenes ``0 .. scenes-1`` of ``job`` (or ``shard``'s share), skipping complete ones."""
    return run_build(job, scenes, functools.partial(_run, workers=workers), shard=shard,
                     progress=progress)


def _run(job, indices, fault, workers):
    """Yield (index, record dict | SceneFailure) as scenes finish."""
    if workers <= 1:
        for index in indices:
            yield index, _guarded(job, index, fault)
        return
    context = multiprocessing.get_context("forkserver")
    threads = max(1, (os.cpu_count() or 1) // workers)
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                initializer=_init_worker, initargs=(threads,)) as pool:
        futures = {pool.submit(_guarded, job, index, fault): index for index in indices}
        try:
            for future in concurrent.futures.as_completed(futures):
                try:
                    outcome = future.result()
                except concurrent.futures.process.BrokenProcessPool:
                    # A worker died (killed, out of memory): its scenes stay unfinished.
                    outcome = SceneFailure("a worker process died; rerun to resume")
                yield futures[future], outcome
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _guarded(job, index, fault):
    # A failing scene is reported, not fatal: the other scenes still get built.
    try:
        return build_scene_task(job, index, fault)
    except Exception as exc:  # noqa: BLE001 - any renderer failure becomes a recorded failure
        return describe_failure(exc)


def _init_worker(threads: int) -> None:
    import numba
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
