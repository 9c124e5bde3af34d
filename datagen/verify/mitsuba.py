"""The ray tracer against Mitsuba 3: a bias test with teeth (issue 4).

Statistic. m1 and m2 are Mitsuba renders (``renderers.mitsuba_ref``) at the
same spp with independent seeds; each pixel's noise has variance s^2, so
``E MSE(m1, m2) = 2 s^2``. g is our tracer (``renderers.raytrace``) at a
budget where its own noise variance s_g^2 is small, with a bias b. Then
``E MSE(g, m1) = s^2 + s_g^2 + mean(b^2)`` and

    ratio = MSE(g, m1) / (MSE(m1, m2) / 2)  ~  1 + (s_g^2 + mean(b^2)) / s^2

is 1 without bias and grows with it. A scene passes at ``ratio <=
RATIO_LIMIT`` (1.15). MSEs are over every pixel and channel of the linear
premultiplied RGB (the conventions of ``docs/conventions.md``).

g is the mean of two tracer renders with independent seeds, each at half
the budget, so its noise share ``s_g^2 / s^2 = (MSE(g1, g2) / 4) / (MSE(m1,
m2) / 2)`` is measured, not assumed. The budget is a sample count: the
pixels reached by the largest blur radius r of the scene get about
``tracer_samples`` rays (the tracer's quality knob is samples per square
pixel of blurred footprint, ``1 + 4 r + pi r^2``).

Teeth. Two broken conventions, made by perturbing the tracer's *inputs*
only: (1) K off by 5 % (the lens handed to the tracer has 1.05 K); (2) the
film shifted by half a pixel, made exactly by tracing a copy of the scene
at twice the resolution (each texel 2x2, content moved left by one fine
pixel, disparity plane and K rescaled to fine pixels) and box-averaging 2x2
fine pixels back: output pixel (i, j) then integrates ``[j + 1/2, j + 3/2)
x [i, i + 1)`` of the original scene. A useful check must fail both.

Lenses. Scene i gets lens family ``i mod 4``: focus in front of every
layer, inside the layers, behind every layer (all at K = 0.2 W), and a
large K (0.5 W, capped by the tilted background's ``K |grad d| <= 0.85``)
focused inside. The sampled backgrounds are tilted planes, and the
foreground families include fine alpha (hair, branches, lattices).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import cv2
import numpy as np

from datagen.assets import load_library
from datagen.metrics import psnr_from_mse
from datagen.sampler import SamplerConfig, sample_scene
from renderers.color import to_display
from datagen.verify.mitsuba_runtime import load_mitsuba
from renderers.mitsuba_ref import MitsubaBudget, render_mitsuba
from renderers.raytrace import RayBudget, render
from renderers.scene import Layer, Lens, Scene

RATIO_LIMIT = 1.15
DEFAULT_SPP = 1024
#: Tracer rays at the most blurred pixels, per Mitsuba sample per pixel.
TRACER_SAMPLES_PER_SPP = 4
#: Side (pixels) of the window in which the excess error is summed to locate the worst spot.
WORST_WINDOW = 9
LENS_FAMILIES = ("d_f in front", "d_f inside", "d_f behind", "large K")
K_FRACTION = 0.2
LARGE_K_FRACTION = 0.5
LARGE_K_SLOPE_BLUR = 0.85
K_ERROR = 1.05
PERTURBATIONS = ("K x 1.05", "film + 1/2 px")


@dataclass(frozen=True, eq=False)
class BiasCase:
    """One scene and lens to check; ``name`` labels it in tables and file names."""

    name: str
    scene: Scene
    lens: Lens
    lens_label: str


@dataclass(frozen=True, eq=False)
class TracerImage:
    """Our tracer's image (mean of two half-budget seeds), its measured noise variance, seconds."""

    linear: np.ndarray
    noise_variance: float
    seconds: float


@dataclass(frozen=True, eq=False)
class Comparison:
    """The bias statistic of one tracer image against the Mitsuba pair."""

    ratio: float
    psnr_db: float
    worst_xy: tuple[int, int]
    tracer_noise_share: float

    @property
    def passed(self) -> bool:
        return self.ratio <= RATIO_LIMIT


@dataclass(frozen=True, eq=False)
class CaseResult:
    case: BiasCase
    comparison: Comparison
    perturbed: dict[str, Comparison]
    tracer: TracerImage
    mitsuba: tuple[np.ndarray, np.ndarray]
    mitsuba_seconds: tuple[float, float]
    variant: str
    layers_pushed: int


def lens_for(scene: Scene, family: str) -> Lens:
    """The lens of one family (module doc) for ``scene``'s disparities."""
    nearest = max(layer.disparity_range()[1] for layer in scene.layers)
    farthest = min(layer.disparity_range()[0] for layer in scene.layers)
    centres = sorted(float(layer.disparity_at(scene.width / 2, scene.height / 2)) for layer in scene.layers)
    inside = centres[len(centres) // 2] if len(centres) > 1 else centres[0]
    K = K_FRACTION * scene.width
    if family == "d_f in front":
        return Lens(K=K, focus_disparity=min(1.0, nearest + 0.5 * (1.0 - nearest)))
    if family == "d_f inside":
        return Lens(K=K, focus_disparity=inside)
    if family == "d_f behind":
        return Lens(K=K, focus_disparity=0.5 * farthest)
    if family == "large K":
        K = LARGE_K_FRACTION * scene.width
        steepest = max(layer.slope for layer in scene.layers)
        if steepest > 0:
            K = min(K, LARGE_K_SLOPE_BLUR / steepest)
        return Lens(K=K, focus_disparity=inside)
    raise ValueError(f"unknown lens family {family!r}; use one of {LENS_FAMILIES}")


def describe_lens(lens: Lens) -> str:
    return f"K={lens.K:.1f} d_f={lens.focus_disparity:.3f}"


def sampled_cases(count: int, size: int, master_seed: int = 0) -> list[BiasCase]:
    """Scenes 0 .. count-1 of the Sec. 3 sampler at ``size`` px, scene i with lens family i mod 4.

    Foregrounds stop at disparity 0.9 so that "d_f in front" has room in front.
    """
    library = load_library()
    # K_max bounds the background's slope and sets the margin for the large-K lens.
    config = SamplerConfig(width=size, height=size, K_max=LARGE_K_FRACTION * size,
                           foreground_disparity_max=0.9)
    cases = []
    for index in range(count):
        scene = sample_scene(config, master_seed, index, library).scene
        family = LENS_FAMILIES[index % len(LENS_FAMILIES)]
        cases.append(BiasCase(f"sampled-{index}", scene, lens_for(scene, family), family))
    return cases


def tracer_quality(scene: Scene, lens: Lens, samples: float) -> float:
    """The tracer quality that gives ``samples`` rays at the pixels of largest blur."""
    radius = scene.max_blur_radius(lens)
    return samples / (1.0 + 4.0 * radius + math.pi * radius * radius)


def trace(scene: Scene, lens: Lens, samples: float, seed: int = 0) -> TracerImage:
    """Our tracer at ``samples`` rays per most-blurred pixel, as two half-budget seeds."""
    quality = tracer_quality(scene, lens, samples / 2.0)
    start = time.perf_counter()
    first = render(scene, lens, RayBudget(quality=quality, seed=2 * seed)).linear
    second = render(scene, lens, RayBudget(quality=quality, seed=2 * seed + 1)).linear
    seconds = time.perf_counter() - start
    return TracerImage(linear=0.5 * (first + second), noise_variance=mse(first, second) / 4.0,
                       seconds=seconds)


def film_shifted_scene(scene: Scene, lens: Lens) -> tuple[Scene, Lens]:
    """The scene at twice the resolution, moved left by one fine pixel (half a coarse one).

    Fine coordinates X = 2 x - 1, Y = 2 y; texel b of a layer at x0 covers
    fine [2 x0 + 2 b - 1, 2 x0 + 2 b + 1); ``d'(X, Y) = d((X + 1) / 2, Y / 2)``
    and blur radii double (K' = 2 K). Averaging fine pixels 2 j, 2 j + 1 gives
    coarse film x in [j + 1/2, j + 3/2).
    """
    layers = []
    for layer in scene.layers:
        a, b, c = layer.disparity_plane
        x0, y0 = layer.offset
        texels = np.repeat(np.repeat(layer.rgba, 2, axis=0), 2, axis=1)
        layers.append(Layer(texels, (2 * x0 - 1, 2 * y0), (a / 2, b / 2, c + a / 2), layer.name))
    return Scene(2 * scene.width, 2 * scene.height, tuple(layers)), replace(lens, K=2.0 * lens.K)


def trace_film_shifted(scene: Scene, lens: Lens, samples: float, seed: int = 0) -> TracerImage:
    """Our tracer with its film shifted right by half a pixel (``film_shifted_scene``)."""
    fine_scene, fine_lens = film_shifted_scene(scene, lens)
    # Four fine pixels make one output pixel, so each needs a quarter of the rays.
    fine = trace(fine_scene, fine_lens, samples / 4.0, seed)
    height, width = scene.height, scene.width

    def coarse(image):
        return image.reshape(height, 2, width, 2, 3).mean(axis=(1, 3))

    # Averaging four independent-noise pixels divides the noise variance by 4.
    return TracerImage(linear=coarse(fine.linear), noise_variance=fine.noise_variance / 4.0,
                       seconds=fine.seconds)


def mse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.square(a.astype(np.float64) - b.astype(np.float64))))


def compare(ours: TracerImage, m1: np.ndarray, m2: np.ndarray) -> Comparison:
    """Ratio, PSNR (peak 1, linear) and the centre of the worst window of excess error."""
    mitsuba_noise = mse(m1, m2) / 2.0
    error = mse(ours.linear, m1)
    excess = np.mean(np.square(ours.linear.astype(np.float64) - m1)
                     - 0.5 * np.square(m1.astype(np.float64) - m2), axis=-1)
    window = cv2.blur(excess, (WORST_WINDOW, WORST_WINDOW), borderType=cv2.BORDER_CONSTANT)
    row, col = np.unravel_index(int(np.argmax(window)), window.shape)
    return Comparison(ratio=error / mitsuba_noise if mitsuba_noise > 0 else math.inf,
                      psnr_db=psnr_from_mse(error),
                      worst_xy=(int(col), int(row)),
                      tracer_noise_share=ours.noise_variance / mitsuba_noise if mitsuba_noise > 0 else math.inf)


def run_case(case: BiasCase, spp: int = DEFAULT_SPP, tracer_samples: float | None = None,
             seed: int = 0, teeth: bool = False, variant: str | None = None) -> CaseResult:
    """Mitsuba twice (seeds 2 seed, 2 seed + 1), our tracer once, and optionally the perturbed tracers."""
    samples = TRACER_SAMPLES_PER_SPP * spp if tracer_samples is None else tracer_samples
    mi, _ = load_mitsuba(variant)
    m1 = render_mitsuba(case.scene, case.lens, MitsubaBudget(spp=spp, seed=2 * seed), mi)
    m2 = render_mitsuba(case.scene, case.lens, MitsubaBudget(spp=spp, seed=2 * seed + 1), mi)
    ours = trace(case.scene, case.lens, samples, seed)
    perturbed = {}
    if teeth:
        wrong_k = trace(case.scene, replace(case.lens, K=K_ERROR * case.lens.K), samples, seed)
        perturbed[PERTURBATIONS[0]] = compare(wrong_k, m1.linear, m2.linear)
        shifted = trace_film_shifted(case.scene, case.lens, samples, seed)
        perturbed[PERTURBATIONS[1]] = compare(shifted, m1.linear, m2.linear)
    return CaseResult(case=case, comparison=compare(ours, m1.linear, m2.linear), perturbed=perturbed,
                      tracer=ours, mitsuba=(m1.linear, m2.linear),
                      mitsuba_seconds=(m1.seconds, m2.seconds), variant=m1.variant,
                      layers_pushed=m1.layers_pushed)


def difference_panel(result: CaseResult, gamma: float = 2.2) -> np.ndarray:
    """Display image: ours | Mitsuba m1 | |ours - m1| | |m1 - m2| / sqrt 2, differences on one scale.

    Without bias the last two panels show the same noise; bias shows as
    structure in the third. White = 4 noise standard deviations.
    """
    ours, (m1, m2) = result.tracer.linear, result.mitsuba
    noise_sd = math.sqrt(max(mse(m1, m2) / 2.0, 1e-20))
    ours_error = np.abs(ours - m1).mean(axis=-1) / (4.0 * noise_sd)
    mitsuba_error = (np.abs(m1 - m2).mean(axis=-1) / math.sqrt(2.0)) / (4.0 * noise_sd)
    grey = [np.repeat(np.clip(panel, 0.0, 1.0)[..., None], 3, axis=-1) for panel in (ours_error, mitsuba_error)]
    gap = np.ones((ours.shape[0], 2, 3), np.float32)
    panels = [to_display(ours, gamma), to_display(m1, gamma), *grey]
    strip = [panels[0]]
    for panel in panels[1:]:
        strip += [gap, panel]
    return np.clip(np.concatenate(strip, axis=1), 0.0, 1.0)


def results_table(results: list[CaseResult]) -> tuple[list[str], list[list]]:
    header = ["scene", "lens", "ratio", "pass", "PSNR(g, m1) dB", "worst 9x9 at (x, y)",
              "tracer noise share", "ours s", "Mitsuba s (each)", "variant", "layers pushed"]
    rows = []
    for result in results:
        comparison = result.comparison
        rows.append([result.case.name, f"{result.case.lens_label}: {describe_lens(result.case.lens)}",
                     f"{comparison.ratio:.3f}", "yes" if comparison.passed else "NO",
                     f"{comparison.psnr_db:.1f}", f"({comparison.worst_xy[0]}, {comparison.worst_xy[1]})",
                     f"{comparison.tracer_noise_share:.3f}", f"{result.tracer.seconds:.1f}",
                     f"{np.mean(result.mitsuba_seconds):.1f}", result.variant, result.layers_pushed])
    return header, rows


def teeth_table(results: list[CaseResult]) -> tuple[list[str], list[list]]:
    header = ["scene", "lens", "unperturbed ratio", *[f"{name}: ratio" for name in PERTURBATIONS]]
    rows = []
    for result in results:
        if not result.perturbed:
            continue
        cells = [f"{result.perturbed[name].ratio:.3f}" + ("" if result.perturbed[name].passed else " (caught)")
                 for name in PERTURBATIONS]
        rows.append([result.case.name, describe_lens(result.case.lens), f"{result.comparison.ratio:.3f}", *cells])
    return header, rows
