"""Sample one Sec. 3 scene and write it in the scene file format (docs/scene-format.md).

Writes into --out:
  scene.json, scene_layerKK.exr   the layers, nearest first, and the sampler's metadata
  composite.exr                   all-in-focus composite: aif (linear premultiplied RGB, HDR),
                                  alpha, disparity (float32, [0, 1], 1 = nearest), coverage,
                                  layer (uint32: index in the layer list + 1; 0 = no layer)
  preview_aif.png                 the all-in-focus image for display (gamma 2.2, clipped to 8 bit)
  preview_disparity.png           disparity as grey levels (white = 1 = nearest)

The scene depends only on (--seed, --index) and the options, so any scene of
a dataset can be rebuilt alone.
"""
from __future__ import annotations

HELP = "sample one synthetic scene (Sec. 3) into a scene file with previews"


def add_arguments(parser):
    parser.add_argument("--seed", type=int, required=True, help="master seed of the dataset (>= 0)")
    parser.add_argument("--index", type=int, required=True, help="scene index (>= 0)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--size", type=int, default=512, help="frame width = height in px (default 512)")
    parser.add_argument("--K-max", type=float, default=60.0, dest="K_max",
                        help="largest K the scene must support; sets the margin and the "
                             "background slope bound (default 60)")
    parser.add_argument("--foregrounds-count", type=int, default=36, dest="n_foregrounds",
                        help="foreground objects (default 36, as in the paper)")
    parser.add_argument("--backgrounds", metavar="DIR", help="folder of RGB images to use as backgrounds")
    parser.add_argument("--foregrounds", metavar="DIR",
                        help="folder of RGBA matted objects (PNG, TIFF, EXR) to use as foregrounds")


def run(args) -> int:
    import time

    import numpy as np

    from datagen.assets import load_library
    from datagen.errors import UserError
    from datagen.io.atomic import make_output_folder
    from datagen.io.exr import write_exr
    from datagen.io.png import write_png_atomic
    from datagen.io.scene_file import save_scene
    from datagen.sampler import SamplerConfig, sample_scene
    from renderers.color import to_display

    from datagen import limits

    if args.seed < 0 or args.index < 0:
        raise UserError("--seed and --index must be >= 0")
    limits.check_frame(f"--size {args.size}", args.size, args.size)
    limits.K.check("--K-max", args.K_max)
    limits.FOREGROUNDS.check("--foregrounds-count", args.n_foregrounds)
    started = time.perf_counter()
    config = SamplerConfig(width=args.size, height=args.size, K_max=args.K_max,
                           n_foregrounds=args.n_foregrounds)
    library = load_library(args.backgrounds, args.foregrounds)
    out = make_output_folder(args.out)
    sampled = sample_scene(config, args.seed, args.index, library)
    composite = sampled.composite
    write_exr(out / "composite.exr", {
        "aif": composite.linear, "alpha": composite.alpha, "disparity": composite.disparity,
        "coverage": composite.coverage, "layer": (composite.layer_id + 1).astype(np.uint32)})
    write_png_atomic(out / "preview_aif.png", to_display(composite.linear, 2.2))
    write_png_atomic(out / "preview_disparity.png", composite.disparity)
    save_scene(out / "scene.json", sampled.scene, metadata=sampled.metadata)  # last: marks completion
    families = sorted({meta["family"] for meta in sampled.metadata["foregrounds"]})
    print(f"wrote {out / 'scene.json'}: {len(sampled.scene.layers)} layers, background "
          f"{sampled.metadata['background']['family']}, foregrounds {', '.join(families)} "
          f"({time.perf_counter() - started:.2f} s)")
    return 0
