"""The blur each recipe preset draws, and the crop sizes its ARNet and IUNet levels serve.

For every preset (``datagen/recipes/*.toml``, or ``--recipes``) the bench
draws ``--variants`` lenses the way ``datagen build`` does: scenes 0, 1, ...
of master seed ``--seed`` are sampled by the real scene sampler
(``datagen.sampler.sample_scene`` with the preset's sampler configuration
and asset library), and each scene's lenses are drawn by
``datagen.pipeline.variants.draw_variants`` from its ``"variants"`` stream.
No ray is traced: nothing here depends on the pixels' colours.

Per variant it derives what a build's sidecar records and the loader reads:

* ``max|S|`` (px), the largest blur radius in the frame, ``S = K (d - d_f)``
  (``Lens.signed_defocus``, in float32 as the build stores ``defocus``);
* BokehMe's adaptive scale ``s = max(max|S| / 10, 1)``
  (``datagen.dataset.targets.adaptive_scale``, the sidecar's ``arnet_scale``);
* ARNet's level, ``floor(H / s)`` px, and IUNet's steps (demo.py's count,
  ``int(log2 s)`` intermediate ones plus the final full-resolution one;
  ``datagen.dataset.levels.level_sizes``);
* for each crop size, whether the loader keeps ARNet's item and each IUNet
  step's item (``datagen.dataset.levels.largest_crop``, the rule
  ``BokehTrainingSet`` drops items by), so the shares are what training gets.

Only a scene's extreme disparities enter: ``draw_variants`` reads the
disparity map's minimum and maximum, and ``S`` is monotone in d (float32
rounding included), so ``max|S|`` over the map is ``max|S|`` over its two
extremes. The bench keeps those two numbers per scene, and presets with the
same sampler configuration and assets (``default`` and ``polygon``) share
their scenes.

References: Peng et al., "BokehMe: When Neural Rendering Meets Classical
Rendering", CVPR 2022, Sec. 3.3 (adaptive rendering), its public ``demo.py``
(the scale, ARNet's resize, IUNet's loop), and the supplement's Sec. 3
(scene sampling).
"""
from __future__ import annotations

import concurrent.futures
import json
import math
import resource
import time
from dataclasses import dataclass

import numpy as np

from datagen.bench.report import markdown_table

HELP = "the blur each preset draws (max|S|, s, IUNet passes) and the crops its levels serve (section 'blur')"
SECTION = "blur"
#: Crop sizes (px, at the level's own scale) the report checks.
CROPS = (128, 192, 256, 384, 512)
#: The default preset's goals (issue 13): max|S| up to 40 px at 512 px, >= 1/3 of variants at s > 1.
DEFAULT_GOAL_BLUR, DEFAULT_GOAL_SHARE = 40.0, 1.0 / 3.0
#: ``arnet-1024``'s goal: ARNet at large blur (most variants at s > 1, s up to 4) with this crop, px.
ARNET_GOAL_CROP = 256


def add_arguments(parser):
    parser.add_argument("--variants", type=int, default=2000,
                        help="variants per preset, drawn from whole scenes (default 2000)")
    parser.add_argument("--recipes", nargs="+", metavar="NAME",
                        help="presets or .toml paths (default: every preset in datagen/recipes/)")
    parser.add_argument("--size", type=int, default=None,
                        help="frame size for every recipe, px (default: each recipe's scene.size)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="processes sampling scenes (default 1)")
    parser.add_argument("--crops", type=int, nargs="+", default=list(CROPS),
                        help=f"crop sizes to check, even px (default {' '.join(map(str, CROPS))})")


@dataclass(frozen=True)
class PresetBlur:
    """The draws of one recipe: per variant max|S| (px) and s, plus the frame it was drawn for."""

    name: str
    size: int
    variants_per_scene: int
    scenes: int
    blur_draw: str                    # the recipe's blur parameter and its distribution
    max_abs_defocus: np.ndarray       # px, per variant
    scale: np.ndarray                 # s = max(max|S| / 10, 1), per variant
    cpu_s: float
    wall_s: float
    shared_with: str | None           # the preset whose sampled scenes were reused, if any

    def levels(self, network: str) -> list[list[dict]]:
        from datagen.dataset.levels import level_sizes
        return [level_sizes(network, float(s), (self.size, self.size)) for s in self.scale]

    def iunet_passes(self) -> np.ndarray:
        return np.array([len(levels) for levels in self.levels("iunet")])

    def arnet_level(self) -> np.ndarray:
        return np.array([levels[0]["size"][0] for levels in self.levels("arnet")])

    def served(self, network: str, crop: int) -> float:
        """Share of ``network``'s items (ARNet: one per variant; IUNet: one per step) the loader keeps."""
        from datagen.dataset.levels import largest_crop
        kept = [largest_crop(level["size"]) >= crop for levels in self.levels(network) for level in levels]
        return float(np.mean(kept))


@dataclass(frozen=True)
class BlurResult:
    command: str
    seed: int
    crops: tuple[int, ...]
    presets: tuple[PresetBlur, ...]

    def markdown(self) -> str:
        rows = []
        for p in self.presets:
            blur, s, passes = p.max_abs_defocus, p.scale, p.iunet_passes()
            level = p.arnet_level()
            rows.append([f"`{p.name}`", p.size, p.blur_draw, f"{len(blur)} ({p.scenes})",
                         f"{blur.min():.1f} / {np.median(blur):.1f} / {np.percentile(blur, 90):.1f} / "
                         f"{blur.max():.1f}",
                         f"{np.median(s):.2f} / {s.max():.2f}", _percent(np.mean(s > 1.0)),
                         _percent(np.mean(s >= 2.0)), _percent(np.mean(s > 3.0)),
                         ", ".join(f"{k}: {_percent(np.mean(passes == k))}" for k in sorted(set(passes.tolist()))),
                         f"{level.min()} / {int(np.median(level))}"])
        draws = markdown_table(["preset", "px", "blur draw", "variants (scenes)",
                                "max abs S px: min / median / p90 / max", "s: median / max", "s > 1",
                                "s >= 2", "s > 3", "IUNet passes", "ARNet level px: min / median"], rows)
        crops = markdown_table(
            ["preset", "px", "network"] + [f"{c} px" for c in self.crops],
            [[f"`{p.name}`", p.size, network] + [_percent(p.served(network, c)) for c in self.crops]
             for p in self.presets for network in ("arnet", "iunet")])
        timing = "; ".join(f"`{p.name}` {p.cpu_s:.0f} CPU s, {p.wall_s:.0f} s wall"
                           + (f" (scenes of `{p.shared_with}`)" if p.shared_with else "")
                           for p in self.presets)
        return (f"## Blur per preset: ARNet's scale, IUNet's passes, the crops each serves\n\n"
                f"`{self.command}`: per preset, scenes 0, 1, ... of master seed {self.seed} sampled by the "
                "scene sampler at the preset's size and their lenses drawn by "
                "`datagen.pipeline.variants.draw_variants`, as `datagen build` draws them (no ray tracing). "
                "max|S| is the largest blur radius in the frame (px), s = max(max|S| / 10, 1) BokehMe's "
                "adaptive scale (the sidecar's `arnet_scale`); ARNet runs on floor(H / s) px; IUNet "
                "passes = int(log2 s) + 1, the last at full resolution (`datagen.dataset.targets`, as "
                "demo.py runs them).\n\n" + draws + "\n\n"
                "### Which crop sizes each preset serves\n\n"
                "Share of the items `BokehTrainingSet(network=..., crop=c)` keeps (ARNet: one per variant, "
                "on its level of floor(H / s) px; IUNet: one per step), by the loader's own rule "
                "(`datagen.dataset.levels.largest_crop`: a level holds crop c when its shorter side, "
                "rounded down to even, is at least c); the rest are dropped.\n\n"
                + crops + "\n\n" + self._goals() + f"- Time: {timing}.\n")

    def _goals(self) -> str:
        lines = []
        for p in self.presets:
            top, share = float(p.max_abs_defocus.max()), float(np.mean(p.scale > 1.0))
            if p.name == "default":
                met = share >= DEFAULT_GOAL_SHARE and 0.9 * DEFAULT_GOAL_BLUR <= top <= DEFAULT_GOAL_BLUR + 1e-3
                lines.append(f"- `default` at {p.size} px: {_percent(share)} of the variants at s > 1 "
                             f"(goal >= {_percent(DEFAULT_GOAL_SHARE)}), largest max|S| {top:.1f} px (goal: up "
                             f"to {DEFAULT_GOAL_BLUR:.0f} px): **{'met' if met else 'missed'}**.")
            if p.name == "arnet-1024":
                served = p.served("arnet", ARNET_GOAL_CROP)
                met = served == 1.0 and share >= 0.5 and p.scale.max() > 3.0
                lines.append(f"- `arnet-1024` at {p.size} px: ARNet's level holds a {ARNET_GOAL_CROP} px crop in "
                             f"{_percent(served)} of the variants (goal 100 %), {_percent(share)} at s > 1 "
                             f"(goal >= 50 %), s up to {p.scale.max():.2f} (goal: > 3, up to 4): "
                             f"**{'met' if met else 'missed'}**.")
        return "\n".join(lines) + ("\n" if lines else "")


def _percent(share: float) -> str:
    """A share in percent; never rounded to 0 % or 100 % when it is not exactly that."""
    if 0.0 < share < 0.001:
        return "< 0.1 %"
    if 0.999 < share < 1.0:
        return "> 99.9 %"
    return f"{100 * share:.1f} %"


def _blur_draw(recipe) -> str:
    K = recipe.lens.K
    name = "max abs S" if recipe.lens.blur_parameter == "max_blur" else "K"
    if K.dist == "constant":
        return f"{name} = {K.value:g}"
    if K.dist == "choice":
        return f"{name} in {{{', '.join(f'{v:g}' for v in K.values)}}}"
    return f"{name} {K.dist} [{K.low:g}, {K.high:g}]"


def measure(args, progress=lambda line: None) -> BlurResult:
    from datagen.errors import UserError
    from datagen.pipeline.recipe import load_recipe, preset_names, sampler_config

    if args.variants < 1:
        raise UserError(f"--variants {args.variants}: use 1 or more variants per preset")
    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: use 1 or more processes")
    if any(c < 2 or c % 2 for c in args.crops):
        raise UserError(f"--crops {' '.join(map(str, args.crops))}: crops are even sizes >= 2 px "
                        "(ARNet's space-to-depth by 2)")
    names = args.recipes or preset_names()
    recipes = [load_recipe(name, size=args.size) for name in names]
    scenes_by_config: dict[str, tuple[str, dict]] = {}
    presets = []
    for recipe in recipes:
        key = json.dumps([repr(sampler_config(recipe)), recipe.to_dict()["assets"]], sort_keys=True)
        owner, extremes = scenes_by_config.setdefault(key, (recipe.name, {}))
        presets.append(_draw_preset(recipe, args.variants, args.seed, args.workers, extremes,
                                    None if owner == recipe.name else owner, progress))
    command = "datagen bench blur --variants " + str(args.variants) + \
        (f" --size {args.size}" if args.size else "") + (f" --recipes {' '.join(names)}" if args.recipes else "") + \
        (f" --workers {args.workers}" if args.workers > 1 else "")
    return BlurResult(command, args.seed, tuple(args.crops), tuple(presets))


def _draw_preset(recipe, variants: int, seed: int, workers: int, extremes: dict, shared_with,
                 progress) -> PresetBlur:
    """Draw ``variants`` lenses (whole scenes) of ``recipe``; ``extremes`` caches each scene's
    (min, max) disparity by scene index, for the presets that sample the same scenes."""
    from datagen.dataset.targets import adaptive_scale
    from datagen.pipeline.variants import draw_variants
    from datagen.seeds import scene_rng

    started, started_cpu, children_cpu = time.perf_counter(), time.process_time(), _children_cpu()
    scenes = math.ceil(variants / recipe.variants)
    missing = [(recipe, seed, index) for index in range(scenes) if index not in extremes]
    if workers > 1 and len(missing) > 1:
        with concurrent.futures.ProcessPoolExecutor(workers) as pool:
            found = list(pool.map(_scene_extremes, missing, chunksize=max(1, len(missing) // (8 * workers))))
    else:
        found = [_scene_extremes(job) for job in missing]
    extremes.update({index: pair for (_, _, index), pair in zip(missing, found)})
    progress(f"{recipe.name}: {len(missing)} scenes sampled, {scenes - len(missing)} reused")
    blur, scale = [], []
    for index in range(scenes):
        for lens in draw_variants(recipe, extremes[index], scene_rng(seed, index, "variants")):
            defocus = lens.signed_defocus(extremes[index]).astype(np.float32)
            blur.append(float(np.abs(defocus).max()))
            scale.append(adaptive_scale(defocus))
    return PresetBlur(recipe.name, recipe.scene.size, recipe.variants, scenes, _blur_draw(recipe),
                      np.array(blur), np.array(scale),
                      time.process_time() - started_cpu + _children_cpu() - children_cpu,
                      time.perf_counter() - started, shared_with)


def _scene_extremes(job) -> np.ndarray:
    """The (min, max) of scene ``index``'s disparity channel, as a build computes it: the sampler's
    composite disparity as float32 (``datagen.pipeline.scene_job.build_scene``)."""
    from datagen.pipeline.recipe import sampler_config
    from datagen.pipeline.scene_job import recipe_library
    from datagen.sampler import sample_scene

    recipe, seed, index = job
    disparity = np.ascontiguousarray(
        sample_scene(sampler_config(recipe), seed, index, recipe_library(recipe)).composite.disparity,
        dtype=np.float32)
    return np.array([disparity.min(), disparity.max()], dtype=np.float32)


def _children_cpu() -> float:
    """CPU seconds of the finished worker processes (user + system)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime
