"""The ray tracer: cost per ray, rays to a target, the estimate's calibration, the near-focus plane.

Benchmark scene: the default Sec. 3 sampler (36 foregrounds, master seed 0,
scene 0) at ``--size`` (default 512), K = 30, d_f the middle of the scene's
disparity range, gamma 2.2, a circular and a 6-blade aperture. Every PSNR
is on the display image ``clip(linear ** (1/gamma), 0, 1)``, peak 1,
against an independent reference: the plain tracer (``RayBudget(exact=False)``:
no closed form, no control variate) with another seed at 8x the rays of the
highest target (a target 9.0 dB higher).

* Cost per ray: one thread, the benchmark scene at fixed quality 0.25, traced
  plainly (``exact=False``) and as the renderer's default traces it (film
  integral, exact pixels, control variates: what a build's rays cost); CPU
  seconds of the trace (the least of 3 renders of the same rays) divided by
  rays traced and by layer visits. The
  aperture map alone (the corner table and polynomial disc map against the
  per-sample libm sin/cos map, ``renderers.aperture``) is timed on 4 M samples.
* Rays to a target: target 40 / 45 / 50 dB against the former fixed quality
  0.25, rays per pixel, CPU seconds, the estimate and the measured PSNR.
* Calibration: on a colour, an HDR (highlights 5-50, the sampler's range) and
  a gamma-5 scene, at the target and at fixed quality 1, ``--calibration-pairs``
  pairs of renders with different seeds (default 32: at HDR highlights a
  single pair read 0.77-1.02 at the target and 0.77-2.73 at fixed quality 1,
  and the mean of the first 8 pairs 0.898 where that of 32 read 0.927); per
  pair the estimated
  variance (the sum of both estimates) over the measured one, mean
  (D(A) - D(B))^2, then the mean over the pairs.
  Reported for the plain jackknife, the estimate (the jackknife with its
  never-zero floor: what the renderer stops on) and pooled (what it
  allocates rays with: each pixel's neighbours, not itself). The same on
  default-recipe variants (``--variant-scenes`` scenes of 4 variants, default
  16, at ``--variant-size`` px, default 256, master seed ``--variant-seed``,
  default 2; nothing in the estimate is fitted to them): each variant at the recipe's
  target twice, per gamma band and per kind (colour, HDR highlights, high
  gamma), the mean over variants of estimated / measured against the goal
  [0.9, 1.1].
* Near-focus plane: 96 px of four saturated colours at random per texel,
  tilted through the focal plane (|S| <= 1.4 px), K = 30, at the default
  target, against the plain tracer at quality 1024 (8192x the default
  pilot density): PSNR, largest pixel error, pixels above 0.05.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from datagen.bench.report import markdown_table

HELP = "ray tracer: ns per ray, rays to 40/45/50 dB vs fixed quality 0.25, estimate calibration, near-focus plane"
SECTION = "raytrace"

TARGETS_DB = (40.0, 45.0, 50.0)
FIXED_QUALITY = 0.25
#: The budgets the synthetic scenes' calibration is measured at, (label, quality): the default
#: target (quality None), and a fixed quality.
CALIBRATION_BUDGETS = (("target 45 dB", None), ("fixed quality 1", 1.0))
REFERENCE_FACTOR = 8.0
#: Renders per tracer for the cost per ray (the least CPU counts: the machines are shared).
PER_RAY_REPEATS = 3
NEAR_FOCUS_REFERENCE_QUALITY = 1024.0
#: Goal for estimated / measured variance.
CALIBRATION_GOAL = (0.9, 1.1)
#: Gamma bands of the default recipe's uniform 1-5 draw; gamma >= 4 is the "high gamma" kind.
GAMMA_BANDS = ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 5.0))
HIGH_GAMMA = 4.0
#: Linear values above this are the sampler's highlights (5-50), beyond any foreground's colour
#: augmentation (exposure <= 2 x channel gain <= 1.15 of an albedo <= 1).
HDR_LEVEL = 4.0


def add_arguments(parser):
    parser.add_argument("--size", type=int, default=512, help="benchmark frame width = height (default 512)")
    parser.add_argument("--calibration-size", type=int, default=40,
                        help="calibration scenes' width = height (default 40)")
    parser.add_argument("--calibration-pairs", type=int, default=32,
                        help="pairs of independent renders per calibration scene and budget (default 32)")
    parser.add_argument("--variant-scenes", type=int, default=16,
                        help="default-recipe scenes (4 variants each) for the calibration (default 16; 0 = skip)")
    parser.add_argument("--variant-size", type=int, default=256,
                        help="their width = height (default 256)")
    parser.add_argument("--variant-seed", type=int, default=2,
                        help="their master seed (default 2)")
    parser.add_argument("--memory", action="store_true",
                        help="also measure peak memory of a 1024 x 1024 render (a child process)")


def benchmark_scene(size: int):
    from datagen.assets import load_library
    from datagen.sampler import SamplerConfig, sample_scene
    scene = sample_scene(SamplerConfig(width=size, height=size, K_max=30), 0, 0, load_library()).scene
    low = min(layer.disparity_range()[0] for layer in scene.layers)
    high = max(layer.disparity_range()[1] for layer in scene.layers)
    return scene, 0.5 * (low + high)


def _textured(size: int, seed: int, margin: int = 24, highlights: tuple[float, float] | None = None):
    """Random-texture tilted background (optionally with 2x2 HDR highlights), an opaque and a translucent
    foreground: a scene every estimate and allocation decision is exercised on."""
    import numpy as np

    from renderers.scene import Layer, Scene
    rng = np.random.default_rng(seed)
    side = size + 2 * margin
    back = np.ones((side, side, 4), np.float32)
    back[..., :3] = rng.random((side, side, 3))
    if highlights is not None:
        for _ in range(max(1, side * side // 400)):
            y, x = rng.integers(0, side - 2, 2)
            back[y:y + 2, x:x + 2, :3] = np.exp(rng.uniform(*np.log(highlights), 3))
    front = np.zeros((14, 18, 4), np.float32)
    front[..., 3] = (rng.random((14, 18)) > 0.3).astype(np.float32)
    front[..., :3] = rng.random((14, 18, 3)) * front[..., 3:]
    glass = np.zeros((10, 10, 4), np.float32)
    glass[...] = (0.1, 0.45, 0.2, 0.5)
    return Scene(size, size, (Layer(glass, (size // 2, 4), (0.0, 0.0, 0.9)),
                              Layer(front, (6, 12), (0.0, 0.0, 0.75)),
                              Layer(back, (-margin, -margin), (0.002, -0.001, 0.3))))


def calibration_scenes(size: int = 40):
    """(name, scene, lens): colour at gamma 2.2, HDR highlights 5-50 with a 6-blade aperture, gamma 5."""
    from renderers.scene import Aperture, Lens
    return [("colour, gamma 2.2", _textured(size, 0), Lens(K=12.0, focus_disparity=0.5, gamma=2.2)),
            ("HDR 5-50, 6 blades, gamma 2.2", _textured(size, 1, highlights=(5.0, 50.0)),
             Lens(K=12.0, focus_disparity=0.5, gamma=2.2, aperture=Aperture(6, 0.3))),
            ("colour, gamma 5", _textured(size, 2), Lens(K=8.0, focus_disparity=0.6, gamma=5.0))]


def near_focus_plane(size: int = 96, seed: int = 0, K: float = 30.0, max_blur: float = 1.4, gamma: float = 2.2):
    """The issue's near-focus plane: each texel one of four saturated colours at random, the plane tilted
    so that S = K (d - d_f) runs from -max_blur to +max_blur px along a diagonal over its grid."""
    import numpy as np

    from renderers.scene import Layer, Lens, Scene
    rng = np.random.default_rng(seed)
    margin = math.ceil(max_blur) + 1
    side = size + 2 * margin
    palette = np.array([(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0)], np.float32)
    rgba = np.ones((side, side, 4), np.float32)
    rgba[..., :3] = palette[rng.integers(0, 4, (side, side))]
    focus = 0.5
    slope = max_blur / (math.hypot(side, side) / 2) / K
    a, b = 0.8 * slope, 0.6 * slope
    plane = (a, b, focus - a * size / 2 - b * size / 2)
    return Scene(size, size, (Layer(rgba, (-margin, -margin), plane),)), Lens(K=K, focus_disparity=focus, gamma=gamma)


@dataclass(frozen=True, eq=False)
class CalibrationPairs:
    """A synthetic scene at one budget, rendered as independent pairs (A, B) of seeds. ``pairs`` rows:
    measured mean (D(A) - D(B))^2, the sums of A's and B's estimated display variance by the
    jackknife, the estimate (what the render stops on) and the pooled one, and A's estimated dB."""
    scene: str
    mode: str
    pairs: np.ndarray

    def ratio(self, column: int) -> np.ndarray:
        """Per pair: the estimates' sum in ``column`` (1 jackknife, 2 estimate, 3 pooled) over the measured."""
        return self.pairs[:, column] / self.pairs[:, 0]

    def row(self) -> list:
        import numpy as np
        estimate = self.ratio(2)
        measured_db = -10 * np.log10(self.pairs[:, 0] / 2)
        return [self.scene, self.mode, len(self.pairs),
                f"{estimate.mean():.3f} ({estimate.min():.2f} - {estimate.max():.2f})",
                self.pairs[:, 2].sum() / self.pairs[:, 0].sum(), self.ratio(1).mean(), self.ratio(3).mean(),
                self.pairs[:, 4].mean(), measured_db.mean()]


@dataclass(frozen=True)
class RaytraceResult:
    size: int
    calibration_size: int
    calibration_pairs: int
    focus: float
    per_ray: list          # (aperture, tracer, rays, visits, CPU s) single thread, fixed quality 0.25
    aperture_map: list     # (map, ns per sample circle, ns per sample 6-gon)
    sweep: list            # (aperture, budget, rays/px, CPU s, wall s, estimated dB, measured dB, rounds)
    reference: list        # (aperture, rays/px, CPU s)
    calibration: list      # CalibrationPairs per synthetic scene and budget
    near_focus: dict
    memory_gib: float | None
    variant_calibration: list = ()   # VariantCalibration rows (default-recipe variants)
    variant_setting: tuple = ()      # (scenes, size, master seed, CPU s)

    def markdown(self) -> str:
        per_ray = markdown_table(["aperture", "tracer", "rays", "layer visits per ray", "ns per ray",
                                  "ns per layer visit"],
                                 [[a, t, f"{r / 1e6:.1f} M", v / r, 1e9 * s / r, 1e9 * s / v]
                                  for a, t, r, v, s in self.per_ray])
        maps = markdown_table(["aperture map", "ns per sample, circle", "ns per sample, 6 blades"], self.aperture_map)
        sweep = markdown_table(["aperture", "budget", "rays/px", "CPU s", "wall s", "estimated dB", "measured dB",
                                "rounds"], self.sweep)
        ratios = []
        for aperture in {row[0] for row in self.sweep}:
            rows = {row[1]: row for row in self.sweep if row[0] == aperture}
            fixed, target = rows.get(f"fixed quality {FIXED_QUALITY:g}"), rows.get("target 45 dB")
            if fixed and target:
                ratios.append(f"{aperture}: target 45 dB uses {fixed[2] / target[2]:.2f}x fewer rays than "
                              f"fixed quality {FIXED_QUALITY:g} ({target[6]:.1f} against {fixed[6]:.1f} dB measured)")
        calibration = markdown_table(["scene", "budget", "pairs", "estimate / measured, mean (range)",
                                      "sum of estimates / sum of measured", "jackknife / measured, mean",
                                      "pooled / measured, mean", "estimated dB, mean",
                                      "measured dB (A vs B, each), mean"],
                                     [entry.row() for entry in self.calibration])
        near = self.near_focus
        text = [
            "## Ray tracer", "",
            f"`datagen bench raytrace --size {self.size} --calibration-pairs {self.calibration_pairs}"
            + (" --variant-scenes {} --variant-size {} --variant-seed {}".format(*self.variant_setting[:3])
               if self.variant_setting else " --variant-scenes 0") + "`. Benchmark scene: default sampler, 36 foregrounds "
            f"(master seed 0, scene 0), {self.size}x{self.size}, K = 30, d_f = {self.focus:.3f}, gamma 2.2. "
            "PSNR on the display image, peak 1, against the plain tracer (no closed form or control variate) "
            f"with another seed at {REFERENCE_FACTOR:g}x the rays of the 50 dB target "
            + ", ".join(f"({a}: {r:.0f} rays/px, {s:.0f} CPU s)" for a, r, s in self.reference) + ".", "",
            f"### Cost per ray (one thread, fixed quality {FIXED_QUALITY:g}, best of {PER_RAY_REPEATS})", "",
            "plain: `RayBudget(exact=False)`; default: film integral, exact pixels and control variates "
            "(exact pixels take no rays).", "", per_ray, "", maps, "",
            "### Rays to a target", "", sweep, "", *[f"- {line}" for line in sorted(ratios)], "",
            "### Calibration of the error estimate", "",
            f"Three synthetic scenes of {self.calibration_size} px (`calibration_scenes`), each budget rendered as "
            f"{self.calibration_pairs} independent pairs A and B (seeds 2p + 1 "
            "and 2p + 2); per pair the estimated variance (estimate of A + estimate of B) over the measured mean "
            "(D(A) - D(B))^2, D the clipped display transform at the scene's gamma, then the mean over the pairs "
            "(one pair alone is noisy: the range over the pairs is in parentheses). "
            "The renderer stops on the estimate: the jackknife, uncorrected, with its never-zero floor (where "
            "every ray of a pixel agreed in a channel, but for a control variate's pixels), and allocates rays "
            "on the pooled one (the mean per-ray variance of the other pixels of its 5x5 window: no pixel's "
            "own splits decide its own rays); the goal for the estimate is [0.9, 1.1].", "",
            calibration, "",
            *self._variant_calibration_text(),
            "### Near-focus textured plane", "",
            f"96 px, four saturated colours at random per texel, tilted through focus (|S| <= 1.4 px), K = 30, "
            f"gamma 2.2, default target: **{near['psnr']:.1f} dB**, largest pixel error {near['max_abs']:.3f}, "
            f"{near['above']} of {near['values']} values above 0.05, {near['rays_per_pixel']:.0f} rays/px "
            f"({near['cpu']:.2f} CPU s), against the plain tracer at quality {NEAR_FOCUS_REFERENCE_QUALITY:g} "
            f"({near['reference_rays_per_pixel']:.0f} rays/px). The former default, fixed quality 0.125 "
            f"with the plain tracer: {near['plain_psnr']:.1f} dB.",
        ]
        if self.memory_gib is not None:
            text += ["", f"Peak resident memory, 1024x1024 at the default target, whole process: {self.memory_gib:.2f} GiB."]
        return "\n".join(text) + "\n"


    def _variant_calibration_text(self) -> list:
        if not self.variant_calibration:
            return []
        scenes, size, seed, cpu = self.variant_setting
        summary = calibration_summary(self.variant_calibration)
        overall = next(row for row in summary if row[0] == "all")
        groups = [row for row in summary if row[0] != "all"]
        low, high = CALIBRATION_GOAL
        met = [row[0] for row in groups if row[-1] == "yes"]
        missed = [row[0] for row in groups if row[-1] != "yes"]
        def outside(mode):
            return [f"{entry.scene} ({entry.ratio(2).mean():.2f})" for entry in self.calibration
                    if entry.mode == mode and not low <= entry.ratio(2).mean() <= high]
        verdict = (f"On these variants the estimate meets the goal [{low:g}, {high:g}] "
                   + ("in every group" if not missed else f"in {', '.join(met) or 'no group'}; not in {', '.join(missed)}")
                   + f" (all {overall[1]} variants: {overall[2]})")
        verdicts = []
        for mode, _ in CALIBRATION_BUDGETS:
            missed_here = outside(mode)
            verdicts.append(f"outside it at {mode} ({', '.join(missed_here)})" if missed_here
                            else f"within it at {mode}")
        verdict += "; the synthetic scenes above: " + "; ".join(verdicts) + "."
        table = markdown_table(["variants", "count", "estimate / measured, mean (range)",
                                "sum of estimates / sum of measured", "jackknife / measured, mean",
                                f"mean within [{low:g}, {high:g}]"], summary)
        return [f"Default-recipe variants: every variant of scenes 0-{scenes - 1} (master seed {seed}; nothing in "
                f"the estimate is fitted to them), {size} px, rendered at the recipe's target "
                "twice (the build's render seed and another); per variant the sum of both estimates over the "
                "measured mean (D(A) - D(B))^2 in its own display space, then the mean over the variants of "
                f"a gamma band or kind (colour: no linear value above {HDR_LEVEL:g} and gamma < {HIGH_GAMMA:g}; "
                f"HDR highlights: values above {HDR_LEVEL:g}, the sampler's highlights, and gamma < "
                f"{HIGH_GAMMA:g}; high gamma: gamma >= {HIGH_GAMMA:g}). {len(self.variant_calibration)} "
                f"variants, {cpu:.0f} CPU s.", "", table, "", verdict, ""]


def _peak_memory_1024() -> float:
    import subprocess
    import sys
    code = ("import resource; from datagen.bench.raytrace import benchmark_scene;"
            "from renderers.raytrace import render; from renderers.scene import Lens;"
            "s, f = benchmark_scene(1024); render(s, Lens(K=30, focus_disparity=f, gamma=2.2));"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0 ** 2  # KiB -> GiB


def _aperture_map_ns(count: int = 1 << 22) -> list:
    import time

    import numba
    import numpy as np

    from renderers.aperture import aperture_corners, sample_aperture, sample_aperture_trigonometric

    @numba.njit(cache=False)
    def table_map(count, blades, corners):
        total = 0.0
        for n in range(count):
            x, y = sample_aperture((n * 0.6180339887498949) % 1.0, (n * 0.7548776662466927) % 1.0, blades, corners)
            total += x + y
        return total

    @numba.njit(cache=False)
    def trig_map(count, blades, rotation):
        total = 0.0
        for n in range(count):
            x, y = sample_aperture_trigonometric((n * 0.6180339887498949) % 1.0, (n * 0.7548776662466927) % 1.0,
                                                 blades, rotation)
            total += x + y
        return total

    @numba.njit(cache=False)
    def no_map(count):
        total = 0.0
        for n in range(count):
            total += (n * 0.6180339887498949) % 1.0 + (n * 0.7548776662466927) % 1.0
        return total

    def timed(call):
        call(1000)
        clock = time.process_time()
        call(count)
        return time.process_time() - clock

    loop = timed(no_map)
    rows = []
    for label, run in (("corner table + polynomial disc map", lambda b: (lambda n: table_map(n, b, aperture_corners(b, 0.3)))),
                       ("libm sin/cos per sample", lambda b: (lambda n: trig_map(n, b, 0.3)))):
        rows.append([label] + [1e9 * max(timed(run(blades)) - loop, 0.0) / count for blades in (0, 6)])
    return rows


def measure(args, progress=lambda line: None) -> RaytraceResult:
    import time

    import numba
    import numpy as np

    from datagen.bench.accuracy import compile_tracer
    from datagen.metrics import display_clipped, psnr_display
    from datagen.errors import UserError
    from renderers.raytrace import RayBudget, render
    from renderers.scene import Aperture, Lens

    if args.size < 16 or args.calibration_size < 16 or args.variant_size < 16:
        raise UserError("--size, --calibration-size and --variant-size must be at least 16 px")
    if args.calibration_pairs < 1:
        raise UserError("--calibration-pairs must be at least 1")
    if args.variant_scenes < 0:
        raise UserError("--variant-scenes must be >= 0 (0 = skip the default-recipe calibration)")
    scene, focus = benchmark_scene(args.size)
    per_ray, sweep, references = [], [], []
    for label, aperture in (("circle", Aperture()), ("6-blade", Aperture(6, 0.0))):
        lens = Lens(K=30.0, focus_disparity=focus, gamma=2.2, aperture=aperture)
        compile_tracer(scene, lens)
        for tracer, exact in (("plain", False), ("default", True)):
            threads = numba.get_num_threads()
            trace_cpu = math.inf
            try:
                numba.set_num_threads(1)
                for _ in range(PER_RAY_REPEATS):  # the same rays each time: the least CPU is the least disturbed
                    clock = time.process_time()
                    timed = render(scene, lens, RayBudget(quality=FIXED_QUALITY, seed=3, exact=exact))
                    cpu = time.process_time() - clock
                    trace_cpu = min(trace_cpu, cpu * timed.stats["seconds"]["trace"] / timed.stats["seconds"]["total"])
            finally:
                numba.set_num_threads(threads)
            per_ray.append((label, tracer, timed.stats["samples_per_pixel"]["total"],
                            timed.stats["layers_visited"]["total"], trace_cpu))
            progress(f"{label}, {tracer}: {1e9 * trace_cpu / per_ray[-1][2]:.0f} ns per ray")
        clock = time.process_time()
        reference = render(scene, lens, RayBudget(target_db=max(TARGETS_DB) + 10 * math.log10(REFERENCE_FACTOR),
                                                  seed=12345, exact=False))
        references.append((label, reference.stats["samples_per_pixel"]["mean"], time.process_time() - clock))
        budgets = [(f"target {t:g} dB", RayBudget(target_db=t, seed=1)) for t in TARGETS_DB]
        budgets.append((f"fixed quality {FIXED_QUALITY:g}", RayBudget(quality=FIXED_QUALITY, seed=1)))
        for name, budget in budgets:
            clock, cpu = time.perf_counter(), time.process_time()
            result = render(scene, lens, budget)
            wall, cpu = time.perf_counter() - clock, time.process_time() - cpu
            sweep.append([label, name, result.stats["samples_per_pixel"]["mean"], cpu, wall,
                          result.stats["target"]["estimated_db"], psnr_display(result.linear, reference.linear, 2.2),
                          result.stats["target"]["rounds"]])
            progress(f"{label} {name}: {sweep[-1][2]:.0f} rays/px, measured {sweep[-1][6]:.1f} dB")
    calibration = []
    for name, cal_scene, lens in calibration_scenes(args.calibration_size):
        for mode, quality in CALIBRATION_BUDGETS:
            pairs = []  # per pair of seeds: measured, then the estimates' sums (jackknife, estimate, pooled), A's dB
            for pair in range(args.calibration_pairs):
                a, b = (render(cal_scene, lens, RayBudget(quality=quality, seed=seed))
                        for seed in (2 * pair + 1, 2 * pair + 2))
                measured = float(np.mean((display_clipped(a.linear, lens.gamma)
                                          - display_clipped(b.linear, lens.gamma)) ** 2))
                pairs.append([measured] + [sum(10 ** (-r.stats["target"][key] / 10) for r in (a, b))
                                           for key in ("jackknife_db", "estimated_db", "pooled_db")]
                             + [a.stats["target"]["estimated_db"]])
            calibration.append(CalibrationPairs(name, mode, np.array(pairs)))
            progress(f"calibration {name}, {mode}: {calibration[-1].ratio(2).mean():.2f} over {len(pairs)} pairs")
    variants, variant_setting = [], ()
    if args.variant_scenes > 0:
        clock = time.process_time()
        variants = default_variant_calibration(args.variant_scenes, args.variant_size, args.variant_seed, progress)
        variant_setting = (args.variant_scenes, args.variant_size, args.variant_seed, time.process_time() - clock)
    near_focus = near_focus_measurement(progress)
    memory = _peak_memory_1024() if args.memory else None
    return RaytraceResult(size=args.size, calibration_size=args.calibration_size,
                          calibration_pairs=args.calibration_pairs, focus=focus, per_ray=per_ray,
                          aperture_map=_aperture_map_ns(),
                          sweep=sweep, reference=references, calibration=calibration, near_focus=near_focus,
                          memory_gib=memory, variant_calibration=variants, variant_setting=variant_setting)


@dataclass(frozen=True)
class VariantCalibration:
    """One default-recipe variant rendered twice: the estimates' sum over the measured variance."""
    scene: int
    variant: int
    gamma: float
    K: float
    hdr: bool            # the all-in-focus composite holds highlights (linear values > HDR_LEVEL)
    estimated: float     # estimated display variance of A plus that of B (what the render stops on)
    jackknife: float     # the same for the plain jackknife (no correction, no floor)
    measured: float      # mean (D(A) - D(B))^2 over pixels and channels

    @property
    def kind(self) -> str:
        if self.gamma >= HIGH_GAMMA:
            return f"high gamma (>= {HIGH_GAMMA:g})"
        return "HDR highlights" if self.hdr else "colour"


def default_variant_calibration(scenes: int, size: int, seed: int, progress=lambda line: None) -> list:
    """Every variant of default-recipe scenes 0 .. scenes-1 (master ``seed``) at ``size`` px, rendered at the
    recipe's target twice: A with the build's render seed, B with another; per variant the estimated variance
    (both renders' estimates added) and the measured mean (D(A) - D(B))^2 in its own display space."""
    import numpy as np

    from datagen.metrics import display_clipped
    from datagen.pipeline.recipe import load_recipe, sampler_config
    from datagen.pipeline.scene_job import recipe_library
    from datagen.pipeline.variants import draw_variants
    from datagen.sampler import sample_scene
    from datagen.seeds import scene_int_seed, scene_rng
    from renderers.raytrace import render

    recipe = load_recipe("default", size=size)
    rows = []
    for index in range(scenes):
        sampled = sample_scene(sampler_config(recipe), seed, index, recipe_library(recipe))
        disparity = sampled.composite.disparity.astype(np.float32)
        hdr = bool(np.max(sampled.composite.linear[..., :3]) > HDR_LEVEL)
        lenses = draw_variants(recipe, disparity, scene_rng(seed, index, "variants"))
        for number, lens in enumerate(lenses):
            a, b = (render(sampled.scene, lens, recipe.render.budget(scene_int_seed(seed, index, stream)))
                    for stream in (f"render/{number}", f"calibration/{number}"))
            measured = float(np.mean((display_clipped(a.linear, lens.gamma)
                                      - display_clipped(b.linear, lens.gamma)) ** 2))
            def both(key):
                return sum(10.0 ** (-r.stats["target"][key] / 10.0) for r in (a, b))
            rows.append(VariantCalibration(index, number, float(lens.gamma), float(lens.K), hdr,
                                           both("estimated_db"), both("jackknife_db"), measured))
            progress(f"calibration scene {index} variant {number}: gamma {lens.gamma:.2f}, K {lens.K:.1f}, "
                     f"estimate / measured {rows[-1].estimated / measured:.2f}")
    return rows


def calibration_summary(rows: list) -> list:
    """Per gamma band, per kind and over all: [group, variants, mean estimate / measured (min - max),
    sum of estimates / sum of measured, mean jackknife / measured, within the goal]."""
    import numpy as np

    groups = [(f"gamma {low:g}-{high:g}", [r for r in rows if low <= r.gamma < high or (high == GAMMA_BANDS[-1][1]
                                                                                         and r.gamma == high)])
              for low, high in GAMMA_BANDS]
    groups += [(kind, [r for r in rows if r.kind == kind])
               for kind in ("colour", "HDR highlights", f"high gamma (>= {HIGH_GAMMA:g})")]
    groups.append(("all", rows))
    table = []
    for name, members in groups:
        if not members:
            continue
        ratios = np.array([r.estimated / r.measured for r in members])
        jackknife = np.mean([r.jackknife / r.measured for r in members])
        low, high = CALIBRATION_GOAL
        table.append([name, len(members), f"{ratios.mean():.3f} ({ratios.min():.2f} - {ratios.max():.2f})",
                      sum(r.estimated for r in members) / sum(r.measured for r in members), jackknife,
                      "yes" if low <= ratios.mean() <= high else "no"])
    return table


def near_focus_measurement(progress=lambda line: None) -> dict:
    """The near-focus plane at the default target against the plain tracer at quality 1024."""
    import time

    import numpy as np

    from datagen.metrics import display_clipped
    from renderers.raytrace import RayBudget, render

    scene, lens = near_focus_plane()
    reference = render(scene, lens, RayBudget(quality=NEAR_FOCUS_REFERENCE_QUALITY, seed=99, exact=False))
    clock = time.process_time()
    result = render(scene, lens, RayBudget())
    cpu = time.process_time() - clock
    plain = render(scene, lens, RayBudget(quality=0.125, exact=False))
    truth = display_clipped(reference.linear, lens.gamma)
    error = display_clipped(result.linear, lens.gamma) - truth
    plain_error = display_clipped(plain.linear, lens.gamma) - truth
    measurement = {"psnr": -10 * math.log10(float(np.mean(error ** 2))), "max_abs": float(np.abs(error).max()),
                   "above": int((np.abs(error) > 0.05).sum()), "values": int(error.size),
                   "rays_per_pixel": result.stats["samples_per_pixel"]["mean"], "cpu": cpu,
                   "reference_rays_per_pixel": reference.stats["samples_per_pixel"]["mean"],
                   "plain_psnr": -10 * math.log10(float(np.mean(plain_error ** 2)))}
    progress(f"near-focus plane: {measurement['psnr']:.1f} dB, max {measurement['max_abs']:.3f}")
    return measurement
