"""What every build runner shares: the order of work, progress, failures and the summary.

A runner (``local``: a process pool; ``distributed``: a Dask cluster) only
says how scene tasks are executed: an ``execute(job, indices, fault, progress=...)``
generator that yields ``(index, record | SceneFailure)`` as scenes finish and
may call ``progress(VariantDone)`` (in this process) as variants finish.
``run_build`` does the rest the same way for both:

1. take the folder's lock (``datagen.pipeline.lock``: one writer per
   folder, or per shard), held until the end;
2. ``prepare_output`` (refuse another dataset in the folder; with
   ``adopt``, first rewrite a missing or damaged ``dataset.json`` from the
   scenes' sidecars, ``datagen.pipeline.adopt``); clear leftover ``.tmp-*``
   files: only this shard's scene folders for a shard, since other shards
   may be writing into the same folder right now;
3. skip the scenes that are complete, execute the others, with one tqdm
   bar counting variants (a
   large-blur variant can take minutes), with the scenes done and the ray
   tracer's rays per second (all workers) beside it. Resuming costs
   O(shard), not O(scenes): the complete index shards that the last root
   (or job record) lists and that match their recorded sha256
   (``output.recorded_shards``) are kept whole, without reading their
   scenes' sidecars. Only the scenes of the other ranges are checked
   against their sidecar (sizes always, sha256 unless ``checksums=False``;
   a damaged scene is rebuilt). So a data file damaged or deleted after its
   shard completed is not noticed by a resume: ``datagen verify`` finds it,
   and ``rescan=True`` (``datagen build --rescan``) checks every scene as
   if no shard were recorded, which rebuilds it;
4. feed every complete scene's record to the ``IndexWriter``: each index
   shard is written as soon as its scene range is complete, and at the end
   the root ``index.json`` (or the job record of a ``--shard i/n`` job),
   with each failure's error line and traceback.

A scene that fails because the disk is full stops the build instead (a
``UserError``: one line, exit status 2): the scenes already complete are
kept, the failed one has no sidecar, the root is not rewritten, and
rerunning the same command once there is space resumes.

Every byte a scene task writes depends only on (recipe, seed, index), so
the runner, worker count and completion order change nothing.
"""
from __future__ import annotations

import contextlib
import os
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from datagen.io.atomic import make_output_folder
from datagen.pipeline import faults
from datagen.pipeline.adopt import adopt_identity, refuse_orphaned_scenes
from datagen.pipeline.lock import build_lock
from datagen.dataset.index import INDEX_FOLDER, shard_count, shard_range
from datagen.dataset.layout import scene_dir
from datagen.pipeline.output import IndexWriter, prepare_output, recorded_shards, with_index_layout
from datagen.pipeline.scene_job import STAGES, BuildJob, VariantDone, build_scene, stored_record
from datagen.pipeline.shard import Shard
from datagen.errors import UserError, disk_full_message, is_disk_full
from datagen.io.atomic import remove_temporaries


@dataclass(frozen=True)
class SceneFailure:
    """Why a scene was not built: one summary line and the full traceback text.

    ``disk_full`` is the user-facing line when the device filled up (else
    empty): not the scene's fault, and every later write would fail too.
    """

    error: str
    traceback: str = ""
    disk_full: str = ""

    def to_dict(self, index: int) -> dict:
        return {"index": index, "error": self.error, "traceback": self.traceback}


def describe_failure(exc: BaseException, tb=None) -> SceneFailure:
    """``ExcType: message (file:line)`` of the innermost frame, plus the traceback text."""
    tb = tb if tb is not None else exc.__traceback__
    frames = traceback.extract_tb(tb)
    where = f" ({os.path.basename(frames[-1].filename)}:{frames[-1].lineno})" if frames else ""
    return SceneFailure(f"{type(exc).__name__}: {exc}{where}",
                        "".join(traceback.format_exception(type(exc), exc, tb)),
                        disk_full_message(exc) if is_disk_full(exc) else "")


def build_scene_task(job: BuildJob, index: int, fault: faults.Fault | None = None,
                     progress=None) -> dict:
    """The body of every runner's scene task: the test hook (if set), then ``build_scene``
    (``progress`` receives its ``VariantDone`` events)."""
    if fault is not None:
        fault.inject(job.out, index)
    return build_scene(job, index, progress)


@dataclass
class BuildSummary:
    requested: int
    shard: Shard | None = None
    built: int = 0
    skipped: int = 0
    temporaries_removed: int = 0
    failures: dict = field(default_factory=dict)   # index -> SceneFailure
    stage_seconds: dict = field(default_factory=dict)  # stage -> total seconds over built scenes
    wall_seconds: float = 0.0
    index_file: str = ""  # the root index.json, or the job record of a --shard job

    @property
    def scene_seconds(self) -> float:
        """Seconds spent inside scene tasks, summed over workers."""
        return sum(self.stage_seconds.values())

    def add(self, index: int, outcome) -> None:
        if isinstance(outcome, SceneFailure):
            self.failures[index] = outcome
            return
        self.built += 1
        for stage, seconds in outcome["timings"].items():
            self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + seconds

    def format(self) -> str:
        which = f"shard {self.shard}: " if self.shard else ""
        lines = [f"{which}scenes: {self.built} built, {self.skipped} already complete, "
                 f"{len(self.failures)} failed, of {self.requested}; wall {self.wall_seconds:.1f} s"]
        if self.temporaries_removed:
            lines.append(f"removed {self.temporaries_removed} leftover temporary files")
        if self.built:
            per_stage = ", ".join(f"{stage} {self.stage_seconds.get(stage, 0.0) / self.built:.2f}"
                                  for stage in STAGES)
            lines.append(f"seconds per scene (summed over workers): {per_stage}; total "
                         f"{self.scene_seconds / self.built:.2f}")
        for index, failure in sorted(self.failures.items()):
            lines.append(f"FAILED scene {index}: {failure.error}")
        if self.failures:
            lines.append(f"tracebacks are in {self.index_file}; rerun the same command to retry the "
                         "failed scenes (finished ones are kept)")
        return "\n".join(lines)


def run_build(job: BuildJob, scenes: int, execute, *, shard: Shard | None = None,
              progress: bool = True, checksums: bool = True, adopt: bool = False,
              rescan: bool = False) -> BuildSummary:
    """Build scenes ``0 .. scenes-1`` (or this shard's share) with ``execute``; write the index.

    ``checksums=False`` trusts a complete scene whose files have their recorded
    sizes without reading them; ``adopt`` rewrites a missing or damaged
    ``dataset.json`` when the scenes' sidecars agree with ``job``; ``rescan``
    checks the scenes of recorded complete index shards too (O(scenes)).
    """
    fault = faults.from_environment()  # before any write: a bad value is refused up front
    if shard is not None and not adopt:  # a job that cannot fit is refused before the folder exists
        shard.check_fits(scenes, with_index_layout(job).scenes_per_shard)
    with build_lock(make_output_folder(job.out), shard):
        if adopt:
            adopt_identity(job)
        else:
            refuse_orphaned_scenes(job)
        return _build_locked(job, scenes, execute, shard, progress, checksums, fault, rescan)


def _remove_leftovers(out: Path, numbers, recorded: dict, size: int, scenes: int, shard) -> int:
    """Delete the ``.tmp-*`` files of killed writers where this run may write; return the count.

    The scene folders of the ranges not recorded complete (a recorded
    range's scenes are not revisited, so neither are their folders); for a
    whole build also the dataset folder itself and ``index/`` (a shard job
    clears only its own shard files' temporaries, ``IndexWriter``: the
    other jobs may be writing theirs).
    """
    removed = 0
    for number in numbers:
        if number not in recorded:
            for index in range(*shard_range(number, size, scenes)):
                if (out / scene_dir(index)).is_dir():
                    removed += remove_temporaries(out / scene_dir(index))
    if shard is None:
        removed += remove_temporaries(out, recursive=False)
        if (out / INDEX_FOLDER).is_dir():
            removed += remove_temporaries(out / INDEX_FOLDER)
    return removed


def _build_locked(job, scenes, execute, shard, progress, checksums, fault, rescan) -> BuildSummary:
    start = time.perf_counter()
    job = with_index_layout(job)
    size = job.scenes_per_shard
    if shard is None:
        numbers = range(shard_count(scenes, size))
    else:
        shard.check_fits(scenes, size)
        numbers = shard.numbers(scenes, size)
    requested = sum(stop - first for first, stop in (shard_range(number, size, scenes) for number in numbers))
    summary = BuildSummary(requested=requested, shard=shard)
    prepare_output(job.out, job, remove_leftovers=False)
    index_writer = IndexWriter(job, scenes, numbers, shard)
    recorded = {} if rescan else recorded_shards(job, scenes, numbers, shard)
    summary.temporaries_removed = _remove_leftovers(Path(job.out), numbers, recorded, size, scenes, shard)
    todo = []
    for number in numbers:
        if number in recorded:  # complete and intact: its scenes' sidecars are not read
            index_writer.add_recorded(number, recorded[number])
            summary.skipped += recorded[number].scenes
            continue
        for index in range(*shard_range(number, size, scenes)):
            record = stored_record(job.out, index, checksums)  # the sidecar is read once per scene
            if record is not None:
                index_writer.add(record)
                summary.skipped += 1
            else:
                todo.append(index)
    bar = _VariantBar(requested, job.recipe.variants, summary, progress)
    try:
        if todo:
            # Closed on any exit, so a runner cancels the scenes it has not started.
            with contextlib.closing(execute(job, todo, fault, progress=bar.variant_done)) as outcomes:
                for index, outcome in outcomes:
                    if isinstance(outcome, SceneFailure) and outcome.disk_full:
                        # Stop: finished scenes stay complete, this one has no sidecar, and the
                        # root is left as it was (writing it would fail too). A rerun resumes.
                        raise UserError(f"scene {index}: {outcome.disk_full}")
                    summary.add(index, outcome)
                    if not isinstance(outcome, SceneFailure):
                        index_writer.add(outcome)
                    bar.scene_done(index)
    finally:
        bar.close()
    failures = [failure.to_dict(index) for index, failure in sorted(summary.failures.items())]
    summary.index_file = str(index_writer.finish(failures))
    summary.wall_seconds = time.perf_counter() - start
    return summary


class _VariantBar:
    """The build's tqdm bar: variants done of all requested (complete scenes count in full),
    with ``scenes done/requested`` and the ray tracer's rays per second since the start
    (left out where no variant reported yet: Dask workers report whole scenes only).

    A runner that reports no variants (or loses a scene's events) still advances the
    bar by the scene's remaining variants when the scene finishes.
    """

    def __init__(self, scenes: int, variants: int, summary: BuildSummary, enabled: bool):
        from tqdm import tqdm
        self.scenes, self.variants, self.summary = scenes, variants, summary
        self.counted = {}  # scene index -> variants counted so far (scenes in flight)
        self.finished = set()
        self.rays = 0
        self.start = time.perf_counter()
        self.bar = tqdm(total=scenes * variants, initial=summary.skipped * variants, unit="variant",
                        desc="build", disable=not enabled, dynamic_ncols=True)
        self._postfix()

    def variant_done(self, event: VariantDone) -> None:
        self.rays += event.rays
        if event.index not in self.finished:  # a late event of a finished scene is counted already
            self.counted[event.index] = self.counted.get(event.index, 0) + 1
            self.bar.update(1)
        self._postfix()

    def scene_done(self, index: int) -> None:
        self.finished.add(index)
        self.bar.update(self.variants - self.counted.pop(index, 0))
        self._postfix()

    def close(self) -> None:
        self.bar.close()

    def _postfix(self):
        summary = self.summary
        done = summary.built + summary.skipped + len(summary.failures)
        rate = self.rays / max(time.perf_counter() - self.start, 1e-9)
        rays = f", {self.bar.format_sizeof(rate)} rays/s" if self.rays else ""
        self.bar.set_postfix_str(f"scenes {done}/{self.scenes}{rays}"
                                 + (f", {len(summary.failures)} failed" if summary.failures else ""))
