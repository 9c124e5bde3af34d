"""Time the torch loader: items per second per core, from the EXR stacks and from the packed copy.

Builds --scenes scenes (default 4, 512 px, the default recipe at a low ray
budget: loading cost does not depend on the ray budget) into a temporary
folder, or uses --dataset DIR as it is; packs it (timed), then draws
--items items per configuration from ``BokehTrainingSet`` at --crop
(default 256) in one process, torch on one thread: ARNet and IUNet, from
the EXR stacks (``source="exr"``) and from the packed copy
(``source="packed"``), with and without fresh per-item corruption
(probability 0.5). Files are read once before timing (warm page cache, as
in an epoch after the first). CPU seconds count every thread of the
process (OpenEXR decodes with a thread pool), so items per CPU second is
the throughput per core; wall seconds are reported beside it. The goal is
200 items/s per core from the packed copy. The report is the ``loader``
section of benchmarks.md.
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from datagen.bench.report import markdown_table

HELP = "time training items per second per core, EXR stacks against the packed copy (section 'loader')"
SECTION = "loader"
GOAL_ITEMS_PER_CORE_SECOND = 200.0


def add_arguments(parser):
    parser.add_argument("--dataset", type=Path, metavar="DIR",
                        help="time this dataset (packed into DIR/packed if it is not) instead of building one")
    parser.add_argument("--scenes", type=int, default=4, help="scenes to build (default 4)")
    parser.add_argument("--size", type=int, default=512, help="scene size in px (default 512)")
    parser.add_argument("--quality", type=float, default=0.02,
                        help="render.quality of the built scenes (default 0.02; does not change loading cost)")
    parser.add_argument("--crop", type=int, default=256, help="crop size in px (default 256)")
    parser.add_argument("--items", type=int, default=400,
                        help="items timed per configuration from the packed copy (default 400; a tenth from EXR)")


@dataclass(frozen=True)
class Row:
    source: str
    network: str
    corrupt_probability: float
    items: int
    cpu_s: float
    wall_s: float

    @property
    def per_core(self) -> float:
        return self.items / self.cpu_s


@dataclass(frozen=True)
class LoaderResult:
    size: int
    crop: int
    scenes: int
    samples: int
    built: bool
    pack_cpu_s: float
    pack_wall_s: float
    pack_bytes: int
    exr_bytes: int
    load_average: tuple[float, float]   # 1-minute load average before and after the timing
    rows: tuple[Row, ...]

    def speedup(self, network: str, corrupt_probability: float) -> float:
        by = {(r.source, r.network, r.corrupt_probability): r.per_core for r in self.rows}
        return by[("packed", network, corrupt_probability)] / by[("exr", network, corrupt_probability)]

    def markdown(self) -> str:
        table = markdown_table(
            ["source", "network", "corruption p", "items", "CPU s", "wall s", "items / CPU s", "items / wall s"],
            [[r.source, r.network, r.corrupt_probability, r.items, r.cpu_s, r.wall_s, r.per_core,
              r.items / r.wall_s] for r in self.rows])
        packed = [r for r in self.rows if r.source == "packed"]
        worst = min(packed, key=lambda r: r.per_core)
        verdict = "meets" if worst.per_core >= GOAL_ITEMS_PER_CORE_SECOND else "misses"
        speedups = ", ".join(f"{n} {self.speedup(n, p):.0f}x" + (" (corrupted)" if p else "")
                             for n in ("arnet", "iunet") for p in sorted({r.corrupt_probability for r in packed}))
        where = (f"{self.scenes} scenes of the default recipe built for the bench" if self.built
                 else f"a given dataset of {self.scenes} scenes")
        return (f"## Loader (training items)\n\n`datagen bench loader`: {where}, {self.size} px, "
                f"{self.samples} samples, crop {self.crop}, `BokehTrainingSet` in one process, torch on one "
                f"thread, warm page cache. Items / CPU s is the throughput per core; wall seconds grow "
                f"with whatever else runs (load average {self.load_average[0]:.1f} before, "
                f"{self.load_average[1]:.1f} after the timing).\n\n{table}\n\n"
                f"Packed over EXR, per core: {speedups}. The slowest packed configuration gives "
                f"{worst.per_core:.0f} items/s per core: it {verdict} the goal of "
                f"{GOAL_ITEMS_PER_CORE_SECOND:.0f}. `datagen pack` took {self.pack_cpu_s:.1f} CPU s "
                f"({self.pack_wall_s:.1f} s wall) and wrote {self.pack_bytes / 2**20:.0f} MiB for "
                f"{self.exr_bytes / 2**20:.0f} MiB of EXR stacks.\n")


def measure(args, progress=lambda line: None) -> LoaderResult:
    from datagen.errors import UserError

    if args.scenes < 1 or args.items < 10 or args.crop < 2 or args.crop % 2:
        raise UserError("--scenes must be >= 1, --items >= 10 and --crop an even size >= 2")
    if args.dataset is not None:
        return _measure(args, args.dataset, built=False, progress=progress)
    from datagen.pipeline.local import build_local
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import BuildJob

    with tempfile.TemporaryDirectory(prefix="bench-loader-") as out:
        recipe = load_recipe("default", [f"render.quality={args.quality}"], size=args.size)
        progress(f"building {args.scenes} scenes at {args.size} px into {out}")
        summary = build_local(BuildJob(out=out, recipe=recipe, seed=0), args.scenes, workers=1, progress=False)
        if summary.failures:
            raise UserError(f"the benchmark build failed: {summary.format()}")
        return _measure(args, Path(out), built=True, progress=progress)


def _measure(args, root: Path, built: bool, progress) -> LoaderResult:
    import torch

    from datagen.dataset.pack import has_pack, pack_folder
    from datagen.dataset.torch_loader import BokehTrainingSet
    from datagen.pipeline.pack import pack_dataset

    from datagen.dataset.index import open_index

    index = open_index(root)
    pack_cpu = pack_wall = 0.0
    if not has_pack(root) or built:
        progress("packing")
        cpu, wall = time.process_time(), time.perf_counter()
        pack_dataset(root)
        pack_cpu, pack_wall = time.process_time() - cpu, time.perf_counter() - wall
    pack_bytes = sum(p.stat().st_size for p in pack_folder(root).rglob("*.npy"))
    exr_bytes = sum(entry["bytes"] for position in range(index.scenes)
                    for name, entry in index.entry(index.scene_at(position))["files"].items() if name.endswith(".exr"))
    import os

    load_before = os.getloadavg()[0]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    try:
        for source in ("exr", "packed"):
            for network in ("arnet", "iunet"):
                for corrupt_probability in (0.0, 0.5):
                    dataset = BokehTrainingSet(root, network, crop=args.crop, source=source,
                                               corrupt_probability=corrupt_probability)
                    count = args.items if source == "packed" else max(args.items // 10, 5)
                    rows.append(_time(dataset, count, source, network, corrupt_probability))
                    progress(f"{source} {network} p={corrupt_probability}: {rows[-1].per_core:.1f} items/CPU s")
    finally:
        torch.set_num_threads(threads)
    return LoaderResult(args.size, args.crop, index.scenes,
                        len(BokehTrainingSet(root, "arnet", crop=2, source="exr").infos), built,
                        pack_cpu, pack_wall, pack_bytes, exr_bytes, (load_before, os.getloadavg()[0]),
                        tuple(rows))


def _time(dataset, count: int, source: str, network: str, corrupt_probability: float) -> Row:
    import torch

    torch.manual_seed(0)
    order = [int(i) for i in torch.randint(len(dataset), (count,))]
    for i in sorted(set(order)):  # warm the page cache (and the first-call allocations)
        dataset[i]
    cpu, wall = time.process_time(), time.perf_counter()
    for i in order:
        dataset[i]
    return Row(source, network, corrupt_probability, count, time.process_time() - cpu, time.perf_counter() - wall)
