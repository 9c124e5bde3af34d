"""Render a scene file: linear EXR (bokeh RGB, alpha, error estimate) plus a display PNG.

    datagen render SCENE.json --renderer raytrace|mpib|grid-fair|mitsuba --out bokeh.exr [--target DB]
                   [--quality Q] [--spp N] [--grid-size N] [--K K] [--focus D_F] [--gamma G] [--blades N]
                   [--rotation PHI]

The lens comes from the scene file; flags override its fields (a file with no
lens needs at least --K and --focus). The EXR holds linear HDR light
(premultiplied over black); the PNG beside it (same stem) is
``renderers.color.to_display(linear, gamma)`` clipped to 8 bits. The ray
tracer's plan and statistics go into the EXR header as JSON. The renderers
are the table ``datagen.render_adapters.RENDERERS``; the grid methods (mpib,
grid-fair) write NaN where no ray met a layer, as MPIB does, and say how many
such pixels there are (black in the PNG).

Every flag is checked before the output folder is created, against the
bounds of ``datagen.limits`` too. A lens whose largest blur radius exceeds
the layers' padding past the frame (the sampler pads by ``--K-max``) is
refused, since the border would darken; ``--allow-short-padding`` renders it
anyway with a warning. Layer images outside the scene file's folder are
refused unless ``--allow-outside-images``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from datagen.errors import UserError

HELP = "render a scene file with a chosen renderer to linear EXR + display PNG"


def add_arguments(parser):
    from datagen.render_adapters import RENDERERS
    from renderers.raytrace import DEFAULT_QUALITY, DEFAULT_TARGET_DB, MAX_QUALITY, MAX_TARGET_DB
    parser.add_argument("scene", type=Path, help="scene JSON (docs/scene-format.md)")
    parser.add_argument("--out", type=Path, required=True, help="output .exr; the PNG goes beside it")
    parser.add_argument("--renderer", choices=sorted(RENDERERS), default="raytrace")
    parser.add_argument("--target", type=float, default=DEFAULT_TARGET_DB,
                        help=f"ray tracer: display PSNR (dB, at the lens gamma) to trace to, at most "
                             f"{MAX_TARGET_DB:g}; 0 = a fixed budget of --quality (default {DEFAULT_TARGET_DB:g})")
    parser.add_argument("--quality", type=float, default=DEFAULT_QUALITY,
                        help=f"ray tracer: pilot rays per square pixel of blurred footprint, at most "
                             f"{MAX_QUALITY:g}; with --target 0 the fixed budget (the error-driven second "
                             f"pass adds twice as many) (default {DEFAULT_QUALITY})")
    parser.add_argument("--seed", type=int, default=0, help="sample seed (ray tracer, mitsuba)")
    parser.add_argument("--spp", type=int, default=1024, help="mitsuba: samples per pixel")
    parser.add_argument("--grid-size", type=int, default=51,
                        help="mpib, grid-fair: N x N aperture grid with end points (default 51, MPIB's)")
    parser.add_argument("--K", type=float, help="override lens K (px of blur per unit disparity)")
    parser.add_argument("--focus", type=float, help="override lens focus disparity d_f in [0, 1]")
    parser.add_argument("--gamma", type=float, help="override lens gamma (display transfer)")
    parser.add_argument("--blades", type=int, help="override aperture blades (0 = circle, >= 3)")
    parser.add_argument("--rotation", type=float, help="override aperture rotation phi (radians)")
    parser.add_argument("--allow-short-padding", action="store_true",
                        help="render even when the blur reaches past the layers' padding (a warning "
                             "instead of an error; the frame's border then darkens)")
    parser.add_argument("--allow-outside-images", action="store_true",
                        help="read layer images outside the scene file's folder (absolute paths, ../)")


def _check_flags(args) -> None:
    """The flags' own bounds (``datagen.limits``), before anything is read or written."""
    from datagen import limits

    if not 0 <= args.seed < 2 ** 63:
        raise UserError(f"--seed {args.seed}: use an integer in [0, 2^63)")
    if args.renderer == "raytrace":
        limits.check_quality("--quality", args.quality)
    if args.renderer in ("mpib", "grid-fair"):
        if args.grid_size < 1:
            raise UserError(f"--grid-size {args.grid_size}: use at least 1 (an N x N aperture grid)")
        limits.GRID_SIZE.check("--grid-size", args.grid_size)
    if args.renderer == "mitsuba":
        if args.spp < 1:
            raise UserError(f"--spp {args.spp}: use at least 1 sample per pixel")
        limits.SPP.check("--spp", args.spp)
    if args.K is not None:
        limits.K.check("--K", args.K)
    if args.blades is not None:
        limits.BLADES.check("--blades", args.blades)
    if args.rotation is not None:
        limits.ROTATION.check("|--rotation|", abs(args.rotation))


def _check_lens(scene, lens, args) -> None:
    """Rays per pixel within bounds; the blur within the layers' padding (or a warning)."""
    import sys

    from datagen import limits

    limits.K.check(f"{args.scene}: lens K", lens.K)
    if args.renderer == "raytrace":
        limits.check_quality("--quality", args.quality, K_bound=lens.K)
    padding, blur = scene.frame_padding(), scene.max_blur_radius(lens)
    if padding is not None and blur > padding + 1e-9:
        problem = (f"{args.scene}: the largest blur radius, {blur:.3g} px, exceeds the layers' padding "
                   f"of {padding} px past the frame, so the border would darken")
        if not args.allow_short_padding:
            raise UserError(f"{problem}; lower --K, move --focus, resample the scene with a larger "
                            "--K-max, or pass --allow-short-padding")
        print(f"datagen: warning: {problem}", file=sys.stderr)


def _lens(file_lens, args):
    from renderers.scene import Aperture, Lens
    if file_lens is None and (args.K is None or args.focus is None):
        raise UserError(f"{args.scene} has no lens: pass --K and --focus (and optionally --gamma, --blades)")
    base = file_lens or Lens(K=args.K, focus_disparity=args.focus)
    aperture = Aperture(blades=base.aperture.blades if args.blades is None else args.blades,
                        rotation=base.aperture.rotation if args.rotation is None else args.rotation)
    return Lens(K=base.K if args.K is None else args.K,
                focus_disparity=base.focus_disparity if args.focus is None else args.focus,
                gamma=base.gamma if args.gamma is None else args.gamma, aperture=aperture)


def run(args) -> int:
    from datagen.io.atomic import make_output_folder
    from datagen.io.exr import write_exr
    from datagen.io.png import write_png_atomic
    from datagen.io.scene_file import load_scene
    from datagen.render_adapters import RENDERERS, RenderOptions, check_options
    from renderers.color import to_display

    if args.out.suffix.lower() != ".exr":
        raise UserError(f"--out {args.out}: the output must be an .exr file (the PNG is written beside it)")
    _check_flags(args)
    scene, file_lens = load_scene(args.scene, allow_outside_images=args.allow_outside_images)
    lens = _lens(file_lens, args)
    scene.validate_for(lens)
    options = RenderOptions(target_db=args.target or None, quality=args.quality, seed=args.seed, spp=args.spp,
                            samples_per_side=args.grid_size)
    check_options(args.renderer, lens, options)
    _check_lens(scene, lens, args)
    make_output_folder(args.out.parent)
    output = RENDERERS[args.renderer](scene, lens, options)
    attributes = {"renderer": args.renderer, "lens": json.dumps(lens.to_dict()),
                  "render_info": json.dumps(output.info, sort_keys=True)}
    write_exr(args.out, output.channels, attributes)
    png = args.out.with_suffix(".png")
    # NaN (a grid pixel no ray covered) shows black; the EXR keeps it.
    write_png_atomic(png, np.nan_to_num(to_display(output.channels["bokeh"], lens.gamma), nan=0.0))
    print(f"{args.renderer}: {args.out} and {png} ({scene.width}x{scene.height}, {output.summary})")
    return 0
