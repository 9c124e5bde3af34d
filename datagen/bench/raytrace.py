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
  seconds of the trace divided by rays traced and by layer visits. The
  aperture map alone (the corner table and polynomial disc map against the
  per-sample libm sin/cos map, ``renderers.aperture``) is timed on 4 M samples.
* Rays to a target: target 40 / 45 / 50 dB against the former fixed quality
  0.25, rays per pixel, CPU seconds, the estimate and the measured PSNR.
* Calibration: on a colour, an HDR (highlights 5-50, the sampler's range) and
  a gamma-5 scene, two renders with different seeds; the estimated variance
  (the sum of both estimates) over the measured one, mean (D(A) - D(B))^2.
  Reported for the plain jackknife, the estimate (its measured correction
  and never-zero floor: what the renderer stops on) and pooled (what it
  allocates rays with).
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
REFERENCE_FACTOR = 8.0
NEAR_FOCUS_REFERENCE_QUALITY = 1024.0


def add_arguments(parser):
    parser.add_argument("--size", type=int, default=512, help="benchmark frame width = height (default 512)")
    parser.add_argument("--calibration-size", type=int, default=40,
                        help="calibration scenes' width = height (default 40)")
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


@dataclass(frozen=True)
class RaytraceResult:
    size: int
    focus: float
    per_ray: list          # (aperture, tracer, rays, visits, CPU s) single thread, fixed quality 0.25
    aperture_map: list     # (map, ns per sample circle, ns per sample 6-gon)
    sweep: list            # (aperture, budget, rays/px, CPU s, wall s, estimated dB, measured dB, rounds)
    reference: list        # (aperture, rays/px, CPU s)
    calibration: list      # (scene, mode, jackknife ratio, pooled ratio, estimated dB, measured dB)
    near_focus: dict
    memory_gib: float | None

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
        from renderers.raytrace.estimate import CALIBRATION_INTERCEPT, CALIBRATION_PER_GAMMA
        calibration = markdown_table(["scene", "budget", "jackknife / measured", "estimate / measured",
                                      "pooled / measured", "estimated dB", "measured dB (A vs B, each)"],
                                     self.calibration)
        near = self.near_focus
        text = [
            "## Ray tracer", "",
            f"`datagen bench raytrace --size {self.size}`. Benchmark scene: default sampler, 36 foregrounds "
            f"(master seed 0, scene 0), {self.size}x{self.size}, K = 30, d_f = {self.focus:.3f}, gamma 2.2. "
            "PSNR on the display image, peak 1, against the plain tracer (no closed form or control variate) "
            f"with another seed at {REFERENCE_FACTOR:g}x the rays of the 50 dB target "
            + ", ".join(f"({a}: {r:.0f} rays/px, {s:.0f} CPU s)" for a, r, s in self.reference) + ".", "",
            f"### Cost per ray (one thread, fixed quality {FIXED_QUALITY:g})", "",
            "plain: `RayBudget(exact=False)`; default: film integral, exact pixels and control variates "
            "(exact pixels take no rays).", "", per_ray, "", maps, "",
            "### Rays to a target", "", sweep, "", *[f"- {line}" for line in sorted(ratios)], "",
            "### Calibration of the error estimate", "",
            "Two renders A and B with different seeds; estimated variance (estimate of A + estimate of B) "
            "over the measured mean (D(A) - D(B))^2, D the clipped display transform at the scene's gamma. "
            "The renderer stops on the estimate: the jackknife times its measured correction "
            f"(x({CALIBRATION_INTERCEPT:g} + {CALIBRATION_PER_GAMMA:g} gamma)) with its never-zero floor (where every "
            "ray of a pixel agreed in a channel, but for a control variate's pixels), "
            "and allocates rays on the pooled one (each pixel at least its 5x5 neighbourhood's per-ray "
            "variance), which is meant to err high; the goal for the estimate is [0.9, 1.1].", "",
            calibration, "",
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

    from datagen.metrics import display_clipped, psnr_display
    from datagen.errors import UserError
    from renderers.raytrace import RayBudget, render
    from renderers.scene import Aperture, Lens

    if args.size < 16 or args.calibration_size < 16:
        raise UserError("--size and --calibration-size must be at least 16 px")
    scene, focus = benchmark_scene(args.size)
    per_ray, sweep, references = [], [], []
    for label, aperture in (("circle", Aperture()), ("6-blade", Aperture(6, 0.0))):
        lens = Lens(K=30.0, focus_disparity=focus, gamma=2.2, aperture=aperture)
        render(scene, lens, RayBudget(quality=0.01))  # compile outside the clock
        for tracer, exact in (("plain", False), ("default", True)):
            threads = numba.get_num_threads()
            try:
                numba.set_num_threads(1)
                clock = time.process_time()
                timed = render(scene, lens, RayBudget(quality=FIXED_QUALITY, seed=3, exact=exact))
                cpu = time.process_time() - clock
            finally:
                numba.set_num_threads(threads)
            trace_share = timed.stats["seconds"]["trace"] / timed.stats["seconds"]["total"]
            per_ray.append((label, tracer, timed.stats["samples_per_pixel"]["total"],
                            timed.stats["layers_visited"]["total"], cpu * trace_share))
            progress(f"{label}, {tracer}: {1e9 * cpu * trace_share / per_ray[-1][2]:.0f} ns per ray")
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
        for mode, budgets in (("target 45 dB", (RayBudget(seed=1), RayBudget(seed=2))),
                              ("fixed quality 1", (RayBudget(quality=1.0, seed=1), RayBudget(quality=1.0, seed=2)))):
            a, b = (render(cal_scene, lens, budget) for budget in budgets)
            measured = float(np.mean((display_clipped(a.linear, lens.gamma) - display_clipped(b.linear, lens.gamma)) ** 2))
            def ratio(key):
                return sum(10 ** (-r.stats["target"][key] / 10) for r in (a, b)) / measured
            jackknife = ratio("jackknife_db") * measured
            calibration.append([name, mode, ratio("jackknife_db"), ratio("estimated_db"), ratio("pooled_db"),
                                a.stats["target"]["estimated_db"], -10 * math.log10(measured / 2)])
            progress(f"calibration {name}, {mode}: {jackknife / measured:.2f}")
    near_focus = near_focus_measurement(progress)
    memory = _peak_memory_1024() if args.memory else None
    return RaytraceResult(size=args.size, focus=focus, per_ray=per_ray, aperture_map=_aperture_map_ns(),
                          sweep=sweep, reference=references, calibration=calibration, near_focus=near_focus,
                          memory_gib=memory)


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
