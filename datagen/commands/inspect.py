"""Show what a built scene or dataset holds.

Given a scene folder (scene_000123/): the channel table of every EXR stack
(name, pixel type, size, min/max/mean, NaN count), the sidecar's key
parameters and each variant's render plan. Given a dataset folder: its
identity and counts, one line per scene of the first index shard (up to
20), then the first scene (or --scene N, which reads one index shard) in
full. --sheet OUT.png writes a labelled contact sheet of that scene:
all-in-focus, disparity, then per variant the ground truth, the classical
output, the error map and the signed defocus.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

from datagen.dataset.layout import SCENE_FILE, read_sidecar, scene_dir
from datagen.dataset.index import IDENTITY_NAME, ROOT_NAME, open_index
from datagen.errors import UserError
from datagen.io.atomic import make_output_folder

#: Scenes listed one per line for a dataset; the rest are counted.
_LISTED_SCENES = 20

HELP = "print the channels, parameters and render plans of a scene or dataset; --sheet writes a PNG"


def add_arguments(parser) -> None:
    parser.add_argument("path", help="a scene folder (scene_000123) or a dataset folder")
    parser.add_argument("--scene", type=int, help="for a dataset: the scene index to show in full")
    parser.add_argument("--sheet", metavar="OUT.png", help="write a labelled contact sheet of the scene")


def run(args) -> int:
    path = Path(args.path)
    if not path.is_dir():
        raise UserError(f"{path} is not a folder; give a scene folder or a dataset folder")
    if args.sheet:
        make_output_folder(Path(args.sheet).parent, "--sheet")
    if (path / IDENTITY_NAME).is_file():
        with _damaged(path / ROOT_NAME):
            folder = _print_dataset(path, args.scene)
    else:
        folder = path
    sidecar = read_sidecar(folder)
    if sidecar is None:
        raise UserError(f"{folder} holds no complete scene (scene.json missing or unreadable); "
                        "finish it with datagen build, or give a scene_NNNNNN folder")
    with _damaged(folder):
        _print_scene(folder, sidecar)
    if args.sheet:
        from datagen.dataset.sheet import write_contact_sheet
        print(f"wrote {write_contact_sheet(folder, sidecar, args.sheet)}")
    return 0


@contextlib.contextmanager
def _damaged(what: Path):
    """A file of the wrong shape (keys missing, wrong types, an EXR that does not open) is one line."""
    try:
        yield
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, RuntimeError) as exc:
        detail = f"{type(exc).__name__}: {exc}" if not isinstance(exc, KeyError) else f"no key {exc}"
        raise UserError(f"{what} is damaged ({' '.join(detail.split())}); datagen verify names the "
                        "damaged files; rerun datagen build with the same arguments and --rescan to "
                        "rebuild them") from None


def _print_dataset(root: Path, scene: int | None) -> Path:
    """Print the dataset's identity and one line per scene; return the folder of the scene to show."""
    index = open_index(root)
    counts = index.counts
    print(f"dataset {root}: recipe {index.identity['recipe'].get('name')!r}, seed {index.identity['seed']}, "
          f"{index.scenes} scenes x {index.variants_per_scene} variants, {counts['files']} files, "
          f"{len(index.shards)} index shards of up to {index.scenes_per_shard} scenes")
    if not index.scenes:
        raise UserError(f"{root} has no complete scenes yet")
    print(f"{'scene':<14} {'size':>9}  variants (K / d_f / gamma / blades)")
    listed = [index.scene_at(position) for position in range(min(_LISTED_SCENES, index.scenes))]
    for listed_index in listed:
        sidecar = read_sidecar(root / scene_dir(listed_index)) or {}
        lenses = "  ".join(f"{v['lens']['K']:.1f}/{v['lens']['focus_disparity']:.2f}/"
                           f"{v['lens']['gamma']:.1f}/{v['lens']['aperture']['blades']}"
                           for v in sidecar.get("variants", []))
        size = "x".join(str(n) for n in sidecar.get("size", []))
        print(f"{scene_dir(listed_index):<14} {size:>9}  {lenses}")
    if index.scenes > len(listed):
        print(f"... and {index.scenes - len(listed)} more scenes")
    if scene is not None and index.entry(scene) is None:
        raise UserError(f"scene {scene} is not in the index of {root} (not built, or failed); "
                        f"give --scene with an index the dataset lists, e.g. {listed[0]}")
    chosen = scene_dir(listed[0] if scene is None else scene)
    print()
    return root / chosen


def _print_scene(folder: Path, sidecar: dict) -> None:
    from datagen.dataset.sheet import channel_rows

    print(f"scene {folder}: index {sidecar['index']}, seed {sidecar['seed']}, "
          f"size {sidecar['size'][0]}x{sidecar['size'][1]}, {len(sidecar['layers'])} layers, "
          f"disparity range [{sidecar['disparity_range'][0]:.4f}, {sidecar['disparity_range'][1]:.4f}], "
          f"software {sidecar['software']}")
    families = sidecar["asset_families"]
    print(f"assets: background {families['background']}; foregrounds {', '.join(families['foregrounds'])}")
    for number, params in enumerate(sidecar["corruptions"]):
        print(f"corrupted disparity {number:02d}: {params}")
    files = [SCENE_FILE] + [variant["file"] for variant in sidecar["variants"]]
    header = f"{'file':<15} {'channel':<28} {'type':<5} {'size':>9} {'min':>11} {'max':>11} {'mean':>11} {'NaN':>5}"
    print(header)
    print("-" * len(header))
    for name in files:
        for row in channel_rows(folder / name):
            print(f"{name:<15} {row['channel']:<28} {row['type']:<5} {row['size']:>9} "
                  f"{row['min']:>11.5g} {row['max']:>11.5g} {row['mean']:>11.5g} {row['nan']:>5}")
    for variant in sidecar["variants"]:
        lens, plan = variant["lens"], variant["plan"]
        print(f"{variant['file']}: K {lens['K']:.3f}, d_f {lens['focus_disparity']:.4f}, "
              f"gamma {lens['gamma']:.3f}, aperture {lens['aperture']}, max|S| "
              f"{variant['max_abs_defocus']:.2f} px, ARNet scale s {variant['arnet_scale']:.3f}, "
              f"clamped {variant['clamped_values']}")
        print(f"  plan: tiles {plan.get('tiles')} ({plan.get('tiles_empty')} empty), "
              f"layers/tile {plan.get('layers_per_tile')}, spp {plan.get('samples_per_pixel')}, "
              f"max blur {plan.get('max_blur_radius')}, budget {plan.get('budget')}")
