"""The sharded index at scale, by simulation: a synthetic index of N scenes (no images).

Writes ``dataset.json`` and, as ``--jobs`` separate ``--shard i/n`` jobs
would, every index shard file and job record through the build's own
``IndexWriter``, fed synthetic records of the shape ``build_scene`` returns
(a sidecar, a scene stack and ``--variants`` variant stacks per scene, each
with a sha256 and a size). Then it times, with wall and CPU seconds:

* merging the jobs (``datagen merge``: reads every job record and shard file);
* opening the index (the root only) and reading one scene's entry (one
  shard), each on a freshly opened index, at random scene indices;
* streaming verification of the index (``datagen verify --index-only``:
  every shard file read, checked against the root and decoded, one at a time);
* what a resume of the complete dataset checks instead of its scenes'
  sidecars (``recorded_shards``: every shard file the root lists, read,
  hashed and decoded);
* the loader's start-up (``BokehDataset(root)``) and a DataLoader worker's
  memory: in a child process, its resident memory after opening the
  dataset and locating 1000 random samples, and the growth over the
  interpreter with the loader imported;
* decoding one shard (validated, as merge and verify do) in the binary
  format against the same entries as JSON Lines of columnar blocks, the
  format of index version 1 (the format's justification).

Merge and verify also run in child processes, so their peak resident memory
is their own. The report is the ``index`` section of benchmarks.md.
"""
from __future__ import annotations

import json
import os
import random
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

from datagen.bench.report import markdown_table

HELP = "time the sharded index on a synthetic dataset of N scenes (report section 'index')"
SECTION = "index"

#: Targets of issue 17 at 10^7 scenes.
TARGETS = {"loader start-up s": 1.0, "loader worker MB": 100.0, "one entry ms (median)": 10.0,
           "merge s": 60.0, "root MB": 1.0}


def add_arguments(parser):
    parser.add_argument("--scenes", type=int, default=1_000_000, help="synthetic scenes (default 10^6)")
    parser.add_argument("--index-shard-size", type=int, default=10_000, dest="scenes_per_shard",
                        help="scenes per index shard (default 10000, the build's default)")
    parser.add_argument("--jobs", type=int, default=100, help="--shard i/n jobs that write it (default 100)")
    parser.add_argument("--variants", type=int, default=4, help="variants per scene (default 4)")
    parser.add_argument("--real-scene-size", type=int, default=512, metavar="PX",
                        help="first build one real scene of the default recipe at PX px; its files' sizes "
                             "become the synthetic ones and give the storage per scene (0: skip; default 512)")
    parser.add_argument("--repeats", type=int, default=20, help="random scenes for open / one entry (default 20)")
    parser.add_argument("--workdir", type=Path,
                        help="where to write the synthetic dataset (default: a temporary folder; removed after)")


@dataclass(frozen=True)
class Timing:
    wall_s: float
    cpu_s: float
    peak_mb: float | None = None


@dataclass(frozen=True)
class IndexResult:
    scenes: int
    scenes_per_shard: int
    jobs: int
    variants: int
    shards: int
    index_bytes: int
    root_bytes: int
    write: Timing
    merge: Timing
    open_ms: tuple[float, ...]
    entry_ms: tuple[float, ...]
    entry_cpu_ms: tuple[float, ...]
    verify: Timing
    resume: Timing
    loader_startup: Timing
    loader_rss_mb: float
    loader_growth_mb: float
    decode_binary_ms: float
    decode_json_lines_ms: float
    shard_bytes_binary: int
    shard_bytes_json_lines: int
    real_scene_size: int
    scene_bytes: int | None  # indexed files of one real scene, or None when none was built
    load_average: tuple[float, float]  # 1-minute load average before and after the run

    def checks(self) -> list[list]:
        measured = {"loader start-up s": self.loader_startup.wall_s, "loader worker MB": self.loader_rss_mb,
                    "one entry ms (median)": statistics.median(self.entry_ms), "merge s": self.merge.wall_s,
                    "root MB": self.root_bytes / 1e6}
        return [[name, f"< {limit:g}", f"{measured[name]:.4g}", "yes" if measured[name] < limit else "NO"]
                for name, limit in TARGETS.items()]

    def markdown(self) -> str:
        def ms(values):
            return f"{statistics.median(values):.3g} (max {max(values):.3g})"
        rows = [
            [f"write the index (as {self.jobs} jobs would; synthetic records)", self.write.wall_s, self.write.cpu_s, "-"],
            [f"merge {self.jobs} jobs (`datagen merge`)", self.merge.wall_s, self.merge.cpu_s, self.merge.peak_mb],
            ["streaming verification of the index (`verify --index-only`)", self.verify.wall_s,
             self.verify.cpu_s, self.verify.peak_mb],
            ["resume of the complete dataset: check every recorded shard (no sidecar read)",
             self.resume.wall_s, self.resume.cpu_s, self.resume.peak_mb],
            ["loader start-up (`BokehDataset(root)`, child process)", self.loader_startup.wall_s,
             self.loader_startup.cpu_s, self.loader_startup.peak_mb],
        ]
        table = markdown_table(["step", "wall s", "CPU s", "peak memory MB"], rows)
        reads = markdown_table(["read", "median ms (max), wall", "median CPU ms"], [
            ["open the index (root only)", ms(self.open_ms), "-"],
            ["one scene's entry (freshly opened index: reads the header and one row of one shard)", ms(self.entry_ms),
             f"{statistics.median(self.entry_cpu_ms):.3g}"],
        ])
        checks = markdown_table(["at this size", "target (issue 17, at 10^7)", "measured", "met"], self.checks())
        per_scene = self.index_bytes / self.scenes
        formats = markdown_table(["one shard of {:,} scenes".format(self.scenes_per_shard), "bytes",
                                  "decode and validate, ms"], [
            ["binary rows (index version 2, the format)", self.shard_bytes_binary, self.decode_binary_ms],
            ["JSON Lines of columnar blocks (index version 1)", self.shard_bytes_json_lines,
             self.decode_json_lines_ms]])
        scale = markdown_table(["scenes", "index shards", "index GB", "root kB", "data TB"], [
            [f"10^{exponent}", -(-10 ** exponent // self.scenes_per_shard),
             f"{10 ** exponent * per_scene / 1e9:.3g}",
             f"{self.root_bytes / self.shards * -(-10 ** exponent // self.scenes_per_shard) / 1e3:.3g}",
             f"{10 ** exponent * self.scene_bytes / 1e12:.3g}" if self.scene_bytes else "-"]
            for exponent in (6, 7)])
        storage = (f"One real scene of the default recipe at {self.real_scene_size} px ({self.variants} "
                   f"variants) holds {self.scene_bytes / 1e6:.3g} MB in its indexed files; the synthetic "
                   "records carry its file sizes. " if self.scene_bytes else "")
        return (f"## Sharded index at scale (synthetic)\n\n`datagen bench index --scenes {self.scenes} "
                f"--index-shard-size {self.scenes_per_shard} --jobs {self.jobs} --variants {self.variants}`: "
                f"{self.scenes:,} synthetic scenes ({2 + self.variants} files each), {self.shards} index "
                f"shards written by {self.jobs} `--shard i/n` jobs through the build's `IndexWriter`; no images. "
                f"Index: {self.index_bytes / 1e9:.3g} GB ({per_scene:.0f} bytes per scene), root "
                f"`index.json` {self.root_bytes / 1e3:.4g} kB. Merge, verify and the loader run in child "
                f"processes: wall s is the step's own; CPU s is the child's and its worker processes' "
                f"(merge reads and checks shards in {min(os.cpu_count() or 1, 8)} threads), interpreter start-up "
                f"included; peak memory is the child's VmHWM. Open and one entry: {len(self.open_ms)} random "
                f"scenes, each on a freshly opened index. The loader worker's resident memory after opening "
                f"and locating 1000 random samples is {self.loader_rss_mb:.1f} MB, of which "
                f"{self.loader_growth_mb:.2f} MB over the interpreter with the loader imported. 1-minute "
                f"load average {self.load_average[0]:.1f} before and {self.load_average[1]:.1f} after, on "
                f"{os.cpu_count()} cores: wall seconds include waiting for a core, CPU seconds do not."
                f"\n\n{table}\n\n"
                f"{reads}\n\n{checks}\n\nWhy binary: one shard decoded and validated (what merge, verify "
                f"and a resume do per shard, after its sha256), the format against the JSON Lines of index "
                f"version 1, the same entries (best of 3).\n\n{formats}\n\n{storage}Projected from these figures (index and root "
                f"bytes scale with the scene and shard counts; data with the real scene's size):\n\n{scale}\n")


def measure(args, progress=lambda line: None) -> IndexResult:
    from datagen.errors import UserError

    if args.scenes < 1 or args.scenes_per_shard < 1 or args.jobs < 1 or args.variants < 1 or args.repeats < 1:
        raise UserError("--scenes, --index-shard-size, --jobs, --variants and --repeats must be >= 1")
    if args.real_scene_size and args.real_scene_size < 16:
        raise UserError(f"--real-scene-size {args.real_scene_size}: use 0 (skip) or at least 16 px")
    if args.jobs > -(-args.scenes // args.scenes_per_shard):
        raise UserError(f"--jobs {args.jobs}: more jobs than the {-(-args.scenes // args.scenes_per_shard)} "
                        "index shards; use fewer jobs or a smaller --index-shard-size")
    parent = args.workdir if args.workdir is not None else Path(tempfile.gettempdir())
    parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench-index-", dir=parent))
    try:
        return _measure(args, work / "dataset", progress)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _measure(args, out: Path, progress) -> IndexResult:
    from datagen.dataset.index import ROOT_NAME, open_index

    load_before = os.getloadavg()[0]
    sizes = _real_scene_sizes(args, out.parent / "real", progress) if args.real_scene_size else None
    write = _write_synthetic(args, out, sizes, progress)
    progress(f"wrote the index in {write.wall_s:.1f} s")
    merge = _child(out, "from datagen.pipeline.shard import merge_shards\nmerge_shards(root)")
    progress(f"merged {args.jobs} jobs in {merge.wall_s:.1f} s")
    index_bytes = sum(entry.stat().st_size for entry in os.scandir(out / "index"))
    root_bytes = (out / ROOT_NAME).stat().st_size
    rng = random.Random(0)
    open_index(out).entry(0)  # warm-up: first-call imports and allocations are not a read's cost
    opened, entries, entries_cpu = [], [], []
    for _ in range(args.repeats):
        scene = rng.randrange(args.scenes)
        started = time.perf_counter()
        index = open_index(out)
        opened.append(1e3 * (time.perf_counter() - started))
        started, cpu = time.perf_counter(), time.process_time()
        entry = index.entry(scene)
        entries.append(1e3 * (time.perf_counter() - started))
        entries_cpu.append(1e3 * (time.process_time() - cpu))
        assert entry is not None and entry["index"] == scene and len(entry["files"]) == 2 + args.variants
    progress(f"one entry: median {statistics.median(entries):.2f} ms")
    verify = _child(out, textwrap.dedent(f"""\
        from datagen.dataset.integrity import verify_dataset
        report = verify_dataset(root, files=False)
        assert report.ok and report.scenes == {args.scenes}, report.problems[:3]"""))
    progress(f"verified the index in {verify.wall_s:.1f} s")
    resume = _child(out, textwrap.dedent(f"""\
        from datagen.pipeline.output import recorded_shards, with_index_layout
        from datagen.pipeline.recipe import load_recipe
        from datagen.pipeline.scene_job import BuildJob
        job = with_index_layout(BuildJob(str(root), load_recipe("default", ["variants={args.variants}"]), 0))
        shards = -(-{args.scenes} // job.scenes_per_shard)
        assert len(recorded_shards(job, {args.scenes}, range(shards))) == shards"""))
    progress(f"checked the recorded shards as a resume does in {resume.wall_s:.1f} s")
    loader = _loader_child(out, args)
    binary, json_lines = _formats(open_index(out))
    return IndexResult(args.scenes, args.scenes_per_shard, args.jobs, args.variants,
                       -(-args.scenes // args.scenes_per_shard), index_bytes, root_bytes, write, merge,
                       tuple(opened), tuple(entries), tuple(entries_cpu), verify, resume, loader["startup"],
                       loader["rss_mb"], loader["growth_mb"], binary[0], json_lines[0], binary[1], json_lines[1],
                       args.real_scene_size, sum(sizes.values()) if sizes else None,
                       (load_before, os.getloadavg()[0]))


def _real_scene_sizes(args, out: Path, progress) -> dict:
    """Bytes of each indexed file of scene 0 of the default recipe at ``--real-scene-size`` px."""
    from datagen.pipeline.output import prepare_output, with_index_layout
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import BuildJob, build_scene

    recipe = load_recipe("default", [f"variants={args.variants}"], size=args.real_scene_size)
    job = with_index_layout(BuildJob(str(out), recipe, 0))
    prepare_output(out, job)
    record = build_scene(job, 0)
    progress(f"one real scene at {args.real_scene_size} px: {sum(e['bytes'] for e in record['files'].values())} bytes")
    return {name: entry["bytes"] for name, entry in record["files"].items()}


def _write_synthetic(args, out: Path, sizes: dict | None, progress) -> Timing:
    """dataset.json, then each job's shard files and record, as ``--shard i/n`` builds write them."""
    import hashlib

    from datagen.dataset.layout import SCENE_FILE, SIDECAR_NAME, scene_dir, variant_file
    from datagen.pipeline.output import IndexWriter, prepare_output, with_index_layout
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import BuildJob
    from datagen.pipeline.shard import Shard

    recipe = load_recipe("default", [f"variants={args.variants}"])
    job = with_index_layout(BuildJob(str(out), recipe, 0, scenes_per_shard=args.scenes_per_shard))
    names = sorted(sizes) if sizes else [SCENE_FILE, SIDECAR_NAME] + [variant_file(v) for v in range(args.variants)]
    started, cpu = time.perf_counter(), time.process_time()
    prepare_output(out, job)
    for number in range(args.jobs):
        shard = Shard(number, args.jobs)
        writer = IndexWriter(job, args.scenes, shard.numbers(args.scenes, args.scenes_per_shard), shard)
        for index in shard.indices(args.scenes, args.scenes_per_shard):
            # Distinct, reproducible digests (one sha256 per scene, rotated per file); the real
            # scene's sizes (else MBs, as at 512 px).
            digest = hashlib.sha256(index.to_bytes(8, "little")).hexdigest()
            files = {name: {"sha256": digest[k:] + digest[:k],
                            "bytes": sizes[name] if sizes else 1_000_000 + 4096 * k}
                     for k, name in enumerate(names)}
            writer.add({"index": index, "dir": scene_dir(index), "files": files})
        writer.finish([])
        if number % max(1, args.jobs // 10) == 0:
            progress(f"job {number + 1}/{args.jobs} written")
    return Timing(time.perf_counter() - started, time.process_time() - cpu)


_CHILD = """\
import json, resource, sys, time
from pathlib import Path
root = Path(sys.argv[1])
def vm(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) / 1024
"""


def _run_child(code: str, out: Path) -> dict:
    """The child's last stdout line (JSON), plus ``total_cpu``: CPU seconds of the child and of
    the worker processes it waited for (merge's pool), interpreter start-up and imports included."""
    import resource

    import datagen

    env = {**os.environ, "PYTHONPATH": str(Path(datagen.__file__).resolve().parents[1])}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run([sys.executable, "-c", _CHILD + code, str(out)], capture_output=True, text=True,
                          env=env, check=False)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"bench child failed: {done.stderr.strip()[-2000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["total_cpu"] = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return result


def _child(out: Path, body: str) -> Timing:
    """Run ``body`` (with ``root``) in a child process: its wall seconds, the CPU seconds of the
    child and its worker processes (start-up included) and the child's peak resident memory."""
    code = ("import datagen.pipeline.shard, datagen.dataset.integrity\n"
            "started = time.perf_counter()\n" + body +
            "\nprint(json.dumps({'wall': time.perf_counter() - started, 'peak': vm('VmHWM')}))")
    result = _run_child(code, out)
    return Timing(result["wall"], result["total_cpu"], result["peak"])


def _loader_child(out: Path, args) -> dict:
    code = textwrap.dedent(f"""\
        import random
        from datagen.dataset.loader import BokehDataset
        before = vm('VmRSS')
        started, cpu = time.perf_counter(), time.process_time()
        dataset = BokehDataset(root)
        startup, startup_cpu = time.perf_counter() - started, time.process_time() - cpu
        assert len(dataset) == {args.scenes * args.variants}
        rng = random.Random(1)
        for _ in range(1000):
            dataset.locate(rng.randrange(len(dataset)))
        print(json.dumps({{'startup': startup, 'cpu': startup_cpu, 'rss': vm('VmRSS'),
                          'peak': vm('VmHWM'), 'growth': vm('VmRSS') - before}}))""")
    result = _run_child(code, out)
    return {"startup": Timing(result["startup"], result["cpu"], result["peak"]), "rss_mb": result["rss"],
            "growth_mb": result["growth"]}


def _formats(index) -> tuple[tuple[float, int], tuple[float, int]]:
    """(ms, bytes) of decoding and validating the first shard as stored (binary rows) and as the JSON
    Lines of columnar blocks of index version 1 (the same entries)."""
    from datagen.dataset.index import decode_shard, read_shard_bytes
    from datagen.dataset.index_json_lines import decode_json_lines_shard, encode_json_lines_shard

    info = index.shards[0]
    binary = read_shard_bytes(index.root, info)
    table = index.table(info)
    json_lines = encode_json_lines_shard(info.first, info.stop, [table.entry(p) for p in range(len(table.indices))])

    def best_ms(decode, data):
        times = []
        for _ in range(3):
            started = time.perf_counter()
            decode(data, info.first, info.stop)
            times.append(1e3 * (time.perf_counter() - started))
        return min(times)
    return ((best_ms(decode_shard, binary), len(binary)),
            (best_ms(decode_json_lines_shard, json_lines), len(json_lines)))
