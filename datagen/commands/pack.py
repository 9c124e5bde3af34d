"""Write a training-friendly copy of a dataset: every ARNet / IUNet level as memory-mappable .npy.

The copy goes to DATASET/packed/ (format: docs/dataset-format.md, "Packed
copy"). It is tied to the dataset's index by checksum; the torch loader
uses it when it is present and current. Resumable: rerun the same command to
finish an interrupted pack. --check verifies every packed file against
pack.json instead of packing.

Example:
  datagen build --scenes 1000 --out /data/train
  datagen pack /data/train --workers 8
"""
from __future__ import annotations

HELP = "write a memory-mappable packed copy of a dataset for fast training loads"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="a finished dataset (holds its index)")
    parser.add_argument("--workers", type=int, default=1, help="processes packing scenes (default 1)")
    parser.add_argument("--resampling", choices=("bilinear", "area"), default="bilinear",
                        help="how levels are resampled (default bilinear, as BokehMe's demo.py; "
                             "area: area averaging in linear light)")
    parser.add_argument("--check", action="store_true",
                        help="verify the packed copy's checksums (exit 1 on any problem) instead of packing")


def run(args) -> int:
    if args.check:
        from datagen.dataset.pack import verify_pack

        problems = verify_pack(args.dataset)
        for line in problems:
            print(line)
        print(f"FAILED: {len(problems)} problems; rerun datagen pack {args.dataset}" if problems
              else f"OK: {args.dataset}: the packed copy matches pack.json and the dataset's index")
        return 1 if problems else 0
    from tqdm import tqdm

    from datagen.pipeline.pack import pack_dataset

    bars = []

    def progress(done, total):  # the bar opens at the first report, after the dataset was read
        if not bars:
            bars.append(tqdm(total=total, unit="scene", desc="pack"))
        bars[0].n = done
        bars[0].refresh()

    try:
        summary = pack_dataset(args.dataset, args.workers, progress, args.resampling)
    finally:
        for bar in bars:
            bar.close()
    print(f"packed {summary.samples} samples of {summary.scenes} scenes ({summary.packed} packed now, "
          f"{summary.scenes - summary.packed} already packed): {summary.files} files, "
          f"{summary.bytes / 2**20:.1f} MiB in {summary.folder}")
    return 0
