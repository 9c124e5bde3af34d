"""Building one scene of a dataset end to end: the unit of work of every runner.

``build_scene(job, index)`` samples scene ``index`` (Sec. 3 steps i-ii), draws
its variants (``variants``), renders each with the thin-lens ray tracer (the
ground truth, Sec. 3 step iii) and with the classical pipeline (Alg. 2 and
the dilated defocus of Alg. 3; Alg. 1's target error map), and writes::

    scene_000123/scene.exr        per scene: all-in-focus, disparity, layer ids, coverage,
                                  corrupted disparities
    scene_000123/variant_00.exr   per (K, d_f, gamma, aperture): everything one
    ...                           training sample needs
    scene_000123/timings.json     seconds per stage (varies run to run; not checksummed)
    scene_000123/scene.json       the sidecar, written LAST, with each data file's size and sha256

A scene is complete when its sidecar is readable, its own ``checksum``
matches its content, and every file it lists has the recorded size and
(unless the resume skips checksums) sha256 (``stored_record``); anything
else is rebuilt, so a rerun repairs a truncated, corrupted or deleted file.

Each file is written under a temporary name and renamed into place, and every
byte of the EXR files and the sidecar is a function of (recipe, seed, index)
alone. So the function is idempotent and can be retried or run in any order
on any worker; it returns small JSON-able metadata. The channels and header
attributes are those of the table ``datagen.dataset.channels`` (documented in
``docs/dataset-format.md``).

The network input ``image`` is what a camera gives, as at BokehMe's
inference: the all-in-focus display values clipped to [0, 1] and quantised to
``recipe.input.bits`` bits. The ground truth is ray traced from the HDR
scene, and Alg. 2's ``classical`` is computed from the clipped, quantised
``image``, as BokehMe's demo computes it from its 8-bit photo.

HDR: EXR HALF holds at most 65504. Colours are clamped to [0, 65504] before
they are stored as HALF (the count of clamped values is in the sidecar), and
any NaN or infinity from a renderer fails the scene instead of being written.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen import __version__
from datagen.assets import load_library
from datagen.dataset import channels as ch
from datagen.pipeline.corrupt import draw_corruptions
from datagen.dataset.layout import (SCENE_FILE, SIDECAR_FORMAT, SIDECAR_NAME, TIMINGS_NAME, read_sidecar,
                                  scene_dir, scene_is_complete, variant_file)
from datagen.dataset.index import dumps, file_entry, file_sha256
from datagen.pipeline.recipe import Recipe, sampler_config
from datagen.dataset.targets import adaptive_scale
from datagen.pipeline.variants import draw_variants
from datagen.io.atomic import write_text_atomic
from datagen.io.exr import write_exr
from datagen.sampler import sample_scene
from datagen.seeds import scene_int_seed, scene_rng
from renderers.color import to_display
from renderers.error_map import target_error_map
from renderers.raytrace import RayBudget, pack_layers, render
from renderers.scatter import scatter_render

__all__ = ["BuildJob", "VariantDone", "asset_files", "build_scene", "camera_input", "recipe_library",
           "scene_dir", "scene_is_complete", "stored_record"]

#: Largest finite HALF value; larger colours are clamped to it.
HALF_MAX = float(np.finfo(np.float16).max)
#: ``layer_id`` where no layer covers a pixel (UINT cannot hold -1).
NO_LAYER = np.uint32(2 ** 32 - 1)
STAGES = ("sample", "corrupt", "raytrace", "classical", "error_map", "write")


@dataclass(frozen=True)
class BuildJob:
    """What every scene of one dataset shares; small and picklable (sent to workers).

    ``scenes_per_shard``: the index's fixed shard size (``datagen build
    --index-shard-size``); None takes the folder's, else the default.
    """

    out: str
    recipe: Recipe
    seed: int = 0
    scenes_per_shard: int | None = None


@dataclass(frozen=True)
class VariantDone:
    """Progress of a scene task: variant ``variant`` (0-based) of ``variants`` of scene
    ``index`` is written; the ray tracer traced ``rays`` rays for it in ``seconds`` (wall)."""

    index: int
    variant: int
    variants: int
    rays: int
    seconds: float


def build_scene(job: BuildJob, index: int, progress=None) -> dict:
    """Render scene ``index`` of ``job`` into ``job.out/scene_dir(index)``; idempotent.

    Returns ``{"index", "dir", "files": {name: {"sha256", "bytes"}}, "timings": {stage: s},
    "skipped": bool}``; a scene already complete (``stored_record``) is not rebuilt (skipped). ``progress``,
    if given, is called with a ``VariantDone`` after each variant (a large-blur variant
    can take minutes; the build's bar shows them).
    """
    stored = stored_record(job.out, index)
    if stored is not None:
        return stored
    folder = Path(job.out) / scene_dir(index)
    folder.mkdir(parents=True, exist_ok=True)
    # A sidecar whose files do not match is stale: the scene is unfinished until the new one is in.
    (folder / SIDECAR_NAME).unlink(missing_ok=True)
    recipe = job.recipe
    clock = _StageClock()

    with clock("sample"):
        sampled = sample_scene(sampler_config(recipe), job.seed, index, recipe_library(recipe))
        scene, composite = sampled.scene, sampled.composite
        aif_linear = _to_half(composite.linear, "all-in-focus")
        disparity = np.ascontiguousarray(composite.disparity, dtype=np.float32)
    with clock("corrupt"):
        corruptions = draw_corruptions(disparity, recipe.corruption,
                                       scene_rng(job.seed, index, "corruption"))
    scene_channels = {ch.AIF_LINEAR: aif_linear.array, ch.DISPARITY: disparity,
                      ch.LAYER_ID: np.where(composite.layer_id < 0, NO_LAYER, composite.layer_id),
                      ch.COVERAGE: np.clip(composite.coverage, 0.0, 1.0),
                      ch.DISPARITY_CORRUPTED: [corrupted for corrupted, _ in corruptions]}
    with clock("write"):
        write_exr(folder / SCENE_FILE, ch.encode("scene", scene_channels),
                  ch.attributes({ch.SOFTWARE: __version__}))

    lenses = draw_variants(recipe, disparity, scene_rng(job.seed, index, "variants"))
    with clock("raytrace"):
        layers = pack_layers(scene)  # the lens does not change it: once for every variant
    variant_records, variant_timings = [], []
    for number, lens in enumerate(lenses):
        before = dict(clock.totals)
        seed = scene_int_seed(job.seed, index, f"render/{number}")
        record, stats = _build_variant(folder / variant_file(number), scene, layers, lens, seed,
                                       recipe, aif_linear.array, disparity, clock)
        variant_records.append({"file": variant_file(number), **record})
        render_seconds = _jsonable(stats.get("seconds", {}))
        variant_timings.append({"seconds": {stage: clock.totals[stage] - before.get(stage, 0.0)
                                            for stage in clock.totals},
                                "render": render_seconds})
        if progress is not None:
            progress(VariantDone(index, number, len(lenses), int(stats["samples_per_pixel"]["total"]),
                                 float(render_seconds.get("total", 0.0))))

    with clock("write"):
        files = {name: file_entry(folder / name)
                 for name in [SCENE_FILE] + [variant_file(n) for n in range(len(lenses))]}
    recipe_fields = recipe.to_dict()
    sidecar = {
        "format": SIDECAR_FORMAT, "software": {"bokeh-datagen": __version__},
        "index": index, "seed": job.seed,
        # datagen.seeds stream names; the sampler's own is in sampler.stream.
        "streams": ["variants", "corruption"] + [f"render/{n}" for n in range(len(lenses))],
        "size": [scene.width, scene.height],
        "recipe": {"name": recipe.name, "render": recipe_fields["render"],
                   "error_map": recipe_fields["error_map"]},
        "asset_families": _asset_families(sampled.metadata),
        "sampler": _jsonable(sampled.metadata),
        "layers": [{"name": layer.name, "offset": list(layer.offset),
                    "size": [layer.width, layer.height],
                    "disparity_plane": list(layer.disparity_plane), "source": _jsonable(source)}
                   for layer, source in zip(scene.layers, _layer_sources(sampled.metadata))],
        "disparity_range": [float(disparity.min()), float(disparity.max())],
        "aif_clamped_values": aif_linear.clamped,
        "corruptions": [params for _, params in corruptions],
        "variants": variant_records,
        "files": files,
    }
    timings = {"stages": dict(clock.totals), "cpu_stages": dict(clock.cpu_totals),
               "variants": variant_timings}
    write_text_atomic(folder / TIMINGS_NAME, json.dumps(timings, indent=1, sort_keys=True) + "\n")
    sidecar[SIDECAR_CHECKSUM] = _sidecar_checksum(sidecar)
    write_text_atomic(folder / SIDECAR_NAME, dumps(sidecar))  # last: the scene is now complete
    return _record(index, folder, sidecar, timings=timings["stages"], skipped=False)


def stored_record(out: str, index: int, checksums: bool = True) -> dict | None:
    """``build_scene``'s record of scene ``index`` if it is complete (``skipped``), else None.

    Complete: the sidecar parses, its ``checksum`` matches the rest of it, it is
    scene ``index``'s, and every file it lists has its recorded size and, with
    ``checksums``, its sha256. Sizes cost one ``stat`` per file; checksums read
    every byte, which is what catches a flipped byte.
    """
    folder = Path(out) / scene_dir(index)
    sidecar = read_sidecar(folder)
    if sidecar is None or sidecar.get("index") != index or not _files_match(folder, sidecar, checksums):
        return None
    return _record(index, folder, sidecar, timings={}, skipped=True)


#: The sidecar's own sha256 (of its canonical JSON without this key): a byte flipped inside a
#: number or a digest still parses, so parsing alone cannot tell a damaged sidecar.
SIDECAR_CHECKSUM = "checksum"


def _sidecar_checksum(sidecar: dict) -> str:
    body = {key: value for key, value in sidecar.items() if key != SIDECAR_CHECKSUM}
    return hashlib.sha256(dumps(body).encode("utf-8")).hexdigest()


def _files_match(folder: Path, sidecar: dict, checksums: bool) -> bool:
    try:
        if sidecar.get(SIDECAR_CHECKSUM) != _sidecar_checksum(sidecar):
            return False
        for name, entry in sidecar["files"].items():
            path = folder / name
            if path.parent != folder or not path.is_file() or path.stat().st_size != entry["bytes"]:
                return False
            if checksums and file_sha256(path) != entry["sha256"]:
                return False
    except (KeyError, TypeError, AttributeError, ValueError, OSError):
        return False  # a sidecar of the right format but the wrong shape: rebuild the scene
    return True


def _build_variant(path, scene, layers, lens, render_seed, recipe, aif_linear, disparity, clock):
    """Render one variant (ground truth, Alg. 2 + 3, Alg. 1) of ``scene`` (packed: ``layers``), write its stack;
    return (record, stats)."""
    with clock("raytrace"):
        result = render(scene, lens, recipe.render.budget(render_seed), layers=layers)
        bokeh_linear = _to_half(result.linear, "ray-traced bokeh")
        bokeh_display = _to_half(to_display(result.linear, lens.gamma), "bokeh display")
    with clock("classical"):
        signed_defocus = lens.signed_defocus(disparity).astype(np.float32)
        image, clipped = camera_input(aif_linear, lens.gamma, recipe.input.bits)
        classical, dilated_defocus = scatter_render(image, signed_defocus, lens.gamma, lens.aperture)
        classical = _to_half(classical, "classical bokeh")
    with clock("error_map"):
        errors = recipe.error_map
        error_map = target_error_map(disparity, signed_defocus, delta1=errors.delta1,
                                     delta2=errors.delta2, zeta=errors.zeta)
    with clock("write"):
        channels = {ch.IMAGE: _finite(image, "input image"),
                    ch.BOKEH_LINEAR: bokeh_linear.array, ch.BOKEH: bokeh_display.array,
                    ch.CLASSICAL: classical.array,
                    ch.DEFOCUS: signed_defocus,
                    ch.DEFOCUS_DILATED: _finite(dilated_defocus, "dilated defocus"),
                    ch.ERROR_MAP: _finite(error_map, "error map"),
                    ch.BOKEH_NOISE: _to_half(result.error_estimate, "noise estimate").array}
        write_exr(path, ch.encode("variant", channels), _lens_attributes(lens, recipe.input.bits))
    record = {
        "lens": lens.to_dict(), "render_seed": render_seed,
        "plan": result.plan.to_dict(),
        # The tracer's statistics minus its timings, which vary run to run.
        "render_stats": _jsonable({k: v for k, v in result.stats.items() if k != "seconds"}),
        # What the variant was rendered to: target, the estimate reached, the rays spent.
        "render_target": _jsonable({key: result.stats["target"][key] for key in
                                    ("target_db", "estimated_db", "met", "rays", "cap_hit")}),
        "max_abs_defocus": float(np.abs(signed_defocus).max()),
        "arnet_scale": adaptive_scale(signed_defocus),
        "input_clipped_values": clipped,
        "clamped_values": {ch.BOKEH_LINEAR.name: bokeh_linear.clamped, ch.BOKEH.name: bokeh_display.clamped,
                           ch.CLASSICAL.name: classical.clamped}}
    return record, result.stats


def camera_input(aif_linear: np.ndarray, gamma: float, bits: int) -> tuple[np.ndarray, int]:
    """The network input from the stored (HALF, float16) linear all-in-focus image, as a camera gives it.

    ``clip(aif_linear ** (1 / gamma), 0, 1)`` in float32, then with ``bits > 0``
    ``round(v (2^bits - 1)) / (2^bits - 1)`` (round half to even); the values
    equal BokehMe's demo's ``uint8 / 255.0`` at 8 bits. Returns the image and
    how many values the clip lowered (HDR highlights above 1).

    A pixel's value depends on its HALF value alone, so the chain is evaluated
    once for each of the 65,536 HALF bit patterns and looked up per pixel: the
    same float32 values as evaluating it per pixel (the same NumPy operations on
    the same inputs), for about a third of the CPU of a 512 px frame.
    """
    if aif_linear.dtype != np.float16:
        raise TypeError(f"camera_input takes the HALF (float16) all-in-focus image, got {aif_linear.dtype}")
    image_of, clipped_of = _camera_table(float(gamma), int(bits))
    codes = aif_linear.view(np.uint16)
    return np.take(image_of, codes), int(np.count_nonzero(np.take(clipped_of, codes)))


def _camera_table(gamma: float, bits: int) -> tuple[np.ndarray, np.ndarray]:
    """``camera_input``'s float32 value and whether the clip lowered it, per HALF bit pattern (index)."""
    halves = np.arange(2 ** 16, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(np.float32)
    with np.errstate(invalid="ignore"):  # NaN patterns: never looked up (stored images are finite)
        display = to_display(halves, gamma)
        clipped = display > 1.0
        image = np.clip(display, 0.0, 1.0).astype(np.float32)
        if bits:
            levels = np.float32(2 ** bits - 1)
            image = np.rint(image * levels) / levels
    return image, clipped


# -- helpers ---------------------------------------------------------------

@dataclass(frozen=True)
class _Half:
    array: np.ndarray  # float16
    clamped: int       # values that were above HALF_MAX


def _to_half(values: np.ndarray, what: str) -> _Half:
    """Clamp linear or display colour to [0, HALF_MAX] and convert; refuse NaN/inf."""
    values = np.asarray(values)
    low, high = _extremes(values, what)
    # Most images need no clamp: then the count and the clip (an identity, -0.0 kept) are skipped.
    clamped = int(np.count_nonzero(values > HALF_MAX)) if high > HALF_MAX else 0
    if low < 0.0 or high > HALF_MAX:
        values = np.clip(values, 0.0, HALF_MAX)
    return _Half(values.astype(np.float16), clamped)


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    values = np.asarray(values)
    _extremes(values, what)
    return values


def _extremes(values: np.ndarray, what: str) -> tuple[float, float]:
    """(min, max) of ``values``; FloatingPointError if any is NaN or infinite.

    NaN propagates through both reductions and an infinity is an extreme, so
    both are finite exactly when every value is (the check ``_finite`` makes).
    """
    if values.size == 0:
        return 0.0, 0.0
    low, high = float(values.min()), float(values.max())
    if not (np.isfinite(low) and np.isfinite(high)):
        raise FloatingPointError(f"{what} holds NaN or infinite values; not writing it")
    return low, high


def recipe_library(recipe: Recipe):
    """The asset library of ``recipe``'s ``assets`` (user folders checked, files hashed), once per process.

    The build command calls it before any scene is built, so a broken,
    oversized or alpha-less asset file stops the build with one line.
    """
    arguments = recipe.assets.library_arguments()
    # The folders' listings (name, size, mtime) are part of the key, so changed files are reread.
    listings = [sorted((entry.name, entry.stat().st_size, entry.stat().st_mtime_ns) for entry in Path(folder).iterdir())
                for folder in (arguments["backgrounds_dir"], arguments["foregrounds_dir"])
                if folder is not None and Path(folder).is_dir()]
    return _library(json.dumps(arguments, sort_keys=True), json.dumps(listings))


def asset_files(recipe: Recipe) -> dict:
    """sha256 of every user asset file the recipe draws from: ``{"backgrounds": {name: sha}, ...}``."""
    return recipe_library(recipe).files()


@functools.lru_cache(maxsize=4)
def _library(arguments: str, listings: str):
    # One asset library per process and folder state: workers build many scenes.
    return load_library(**json.loads(arguments))


def _layer_sources(metadata: dict) -> list:
    """What each layer was made from, nearest first like ``scene.layers`` (the background last)."""
    return [fg["source"] for fg in metadata["foregrounds"]] + [metadata["background"]["source"]]


def _asset_families(metadata: dict) -> dict:
    return {"background": metadata.get("background", {}).get("family"),
            "foregrounds": sorted({fg.get("family") for fg in metadata.get("foregrounds", [])})}


def _lens_attributes(lens, input_bits: int) -> dict:
    # Header attributes let OpenEXR tools show the lens without the sidecar.
    return ch.attributes({ch.K: lens.K, ch.FOCUS_DISPARITY: lens.focus_disparity, ch.GAMMA: lens.gamma,
                          ch.APERTURE_BLADES: lens.aperture.blades,
                          ch.APERTURE_ROTATION: lens.aperture.rotation, ch.INPUT_BITS: input_bits,
                          ch.SOFTWARE: __version__})


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _record(index, folder, sidecar, timings, skipped) -> dict:
    files = dict(sidecar["files"])
    files[SIDECAR_NAME] = file_entry(folder / SIDECAR_NAME)
    return {"index": index, "dir": folder.name, "files": files, "timings": timings, "skipped": skipped}


class _StageClock:
    """Wall and CPU seconds per stage name: ``with clock("raytrace"): ...``.

    CPU seconds (this process, all its threads) do not grow when other
    programs share the machine, so benchmarks project throughput from them.
    """

    def __init__(self):
        self.totals = {}
        self.cpu_totals = {}

    @contextlib.contextmanager
    def __call__(self, stage):
        start, cpu_start = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.totals[stage] = self.totals.get(stage, 0.0) + time.perf_counter() - start
            self.cpu_totals[stage] = self.cpu_totals.get(stage, 0.0) + time.process_time() - cpu_start
