"""The local runner: ``build_scene`` over a process pool on one machine, with resume.

Order of work: ``prepare_output`` (refuse another dataset, clear leftover
``.tmp-*`` files), skip the scenes whose sidecar is in, build the rest in a
``forkserver`` process pool (numba and OpenEXR are not fork-safe once
threads exist), then write the manifest over every complete scene. Each
worker uses ``cpu_count // workers`` numba threads so the machine is not
oversubscribed; results do not depend on it. Worker count and completion
order change no byte: each scene's files depend only on (recipe, seed, index).
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import time
import traceback
from dataclasses import dataclass, field

from datagen.build.manifest import prepare_output, write_manifest
from datagen.build.scene_job import STAGES, BuildJob, build_scene, scene_is_complete


@dataclass
class BuildSummary:
    requested: int
    built: int = 0
    skipped: int = 0
    temporaries_removed: int = 0
    failures: dict = field(default_factory=dict)   # index -> one-line reason
    stage_seconds: dict = field(default_factory=dict)  # stage -> total seconds over built scenes
    wall_seconds: float = 0.0

    def format(self) -> str:
        lines = [f"scenes: {self.built} built, {self.skipped} already complete, "
                 f"{len(self.failures)} failed, of {self.requested}; wall {self.wall_seconds:.1f} s"]
        if self.temporaries_removed:
            lines.append(f"removed {self.temporaries_removed} leftover temporary files")
        if self.built:
            total = sum(self.stage_seconds.values())
            per_stage = ", ".join(f"{stage} {self.stage_seconds.get(stage, 0.0) / self.built:.2f}"
                                  for stage in STAGES)
            lines.append(f"seconds per scene (summed over workers): {per_stage}; total "
                         f"{total / self.built:.2f}")
        for index, reason in sorted(self.failures.items()):
            lines.append(f"FAILED scene {index}: {reason}")
        return "\n".join(lines)


def build_local(job: BuildJob, scenes: int, workers: int = 1, progress: bool = True) -> BuildSummary:
    """Build scenes ``0 .. scenes-1`` of ``job`` (skipping complete ones) and write the manifest."""
    start = time.perf_counter()
    summary = BuildSummary(requested=scenes)
    summary.temporaries_removed = prepare_output(job.out, job)
    records = []
    todo = []
    for index in range(scenes):
        if scene_is_complete(job.out, index):
            records.append(build_scene(job, index))  # returns the stored record, builds nothing
        else:
            todo.append(index)
    summary.skipped = len(records)
    bar = _progress_bar(scenes, summary.skipped, progress)
    try:
        for index, outcome in _run(job, todo, workers):
            if isinstance(outcome, dict):
                records.append(outcome)
                summary.built += 1
                for stage, seconds in outcome["timings"].items():
                    summary.stage_seconds[stage] = summary.stage_seconds.get(stage, 0.0) + seconds
            else:
                summary.failures[index] = outcome
            bar.update(1)
            elapsed_min = (time.perf_counter() - start) / 60.0
            bar.set_postfix_str(f"{summary.built / max(elapsed_min, 1e-9):.1f} scenes/min"
                                + (f", {len(summary.failures)} failed" if summary.failures else ""))
    finally:
        bar.close()
    write_manifest(job.out, job, records)
    summary.wall_seconds = time.perf_counter() - start
    return summary


def _run(job, indices, workers):
    """Yield (index, record dict | failure line) as scenes finish."""
    if not indices:
        return
    if workers <= 1:
        for index in indices:
            yield index, _guarded(job, index)
        return
    context = multiprocessing.get_context("forkserver")
    threads = max(1, (os.cpu_count() or 1) // workers)
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                initializer=_init_worker, initargs=(threads,)) as pool:
        futures = {pool.submit(_guarded, job, index): index for index in indices}
        try:
            for future in concurrent.futures.as_completed(futures):
                try:
                    outcome = future.result()
                except concurrent.futures.process.BrokenProcessPool:
                    # A worker died (killed, out of memory): its scenes stay unfinished.
                    outcome = "a worker process died; rerun to resume"
                yield futures[future], outcome
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _guarded(job, index):
    # A failing scene is reported, not fatal: the other scenes still get built.
    try:
        return build_scene(job, index)
    except Exception as exc:  # noqa: BLE001 - any renderer failure becomes a summary line
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return f"{type(exc).__name__}: {exc} ({os.path.basename(where.filename)}:{where.lineno})"


def _init_worker(threads: int) -> None:
    import numba
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


def _progress_bar(total, done, enabled):
    from tqdm import tqdm
    return tqdm(total=total, initial=done, unit="scene", desc="build", disable=not enabled,
                dynamic_ncols=True)
