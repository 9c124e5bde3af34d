"""Time to reach 40 / 45 / 50 dB: the ray tracer against the fixed-grid baseline.

Fixed benchmark scene: the default Sec. 3 sampler (36 foregrounds, master
seed 0, scene 0) at 512 x 512, K = 30, d_f the middle of the scene's
disparity range, gamma 2.2, a circular and a 6-blade aperture. The
reference is the ray tracer at 16x the default quality (other seed).
PSNR is computed on the display image ``clip(linear ** (1/2.2), 0, 1)``
with peak 1. Times come from this run; "time to reach" interpolates
log(time) linearly in PSNR between swept budgets. Peak memory is the
maximum resident set of a child process rendering 1024 x 1024 at the
default quality. Results are printed and written to the ``raytrace``
section of docs/benchmarks.md.
"""
from __future__ import annotations

HELP = "ray tracer vs fixed-grid baseline: time to 40/45/50 dB, speed ratio, memory"

TARGETS_DB = (40.0, 45.0, 50.0)
QUALITY_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)     # x DEFAULT_QUALITY
GRID_SIZES = (9, 15, 21, 31, 51)
REFERENCE_FACTOR = 16


def add_arguments(parser):
    parser.add_argument("--size", type=int, default=512, help="frame width = height (default 512)")
    parser.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md")


def benchmark_scene(size: int):
    from datagen.assets import load_library
    from datagen.sampler import SamplerConfig, sample_scene
    scene = sample_scene(SamplerConfig(width=size, height=size, K_max=30), 0, 0, load_library()).scene
    low = min(layer.disparity_range()[0] for layer in scene.layers)
    high = max(layer.disparity_range()[1] for layer in scene.layers)
    return scene, 0.5 * (low + high)


def _peak_memory_1024() -> float:
    import subprocess
    import sys
    code = ("import resource; from datagen.bench.raytrace import benchmark_scene;"
            "from renderers.raytrace import render; from renderers.scene import Lens;"
            "s, f = benchmark_scene(1024); render(s, Lens(K=30, focus_disparity=f, gamma=2.2));"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0 ** 2  # KiB -> GiB


def run(args) -> int:
    import os
    import time

    from datagen.metrics import psnr_display, time_to_reach
    from datagen.bench.report import markdown_table, write_section
    from renderers.baseline_grid import render_grid
    from renderers.raytrace import DEFAULT_QUALITY, RayBudget, render
    from renderers.scene import Aperture, Lens

    scene, focus = benchmark_scene(args.size)
    rows, summary = [], []
    for label, aperture in (("circle", Aperture()), ("6-blade", Aperture(6, 0.0))):
        lens = Lens(K=30.0, focus_disparity=focus, gamma=2.2, aperture=aperture)
        render(scene, lens, RayBudget(quality=DEFAULT_QUALITY / 8))  # compile outside the clock
        render_grid(scene, lens, 3)
        reference = render(scene, lens, RayBudget(quality=REFERENCE_FACTOR * DEFAULT_QUALITY, seed=12345)).linear
        ours = []
        for factor in QUALITY_FACTORS:
            clock, cpu = time.perf_counter(), time.process_time()
            result = render(scene, lens, RayBudget(quality=factor * DEFAULT_QUALITY, seed=1))
            seconds, cpu = time.perf_counter() - clock, time.process_time() - cpu
            ours.append((seconds, psnr_display(result.linear, reference), cpu))
            rows.append([label, "raytrace", f"quality {factor * DEFAULT_QUALITY:g}",
                         f"{result.stats['samples_per_pixel']['mean']:.1f}", seconds, cpu, ours[-1][1]])
            print(rows[-1], flush=True)
        grid = []
        for size in GRID_SIZES:
            clock, cpu = time.perf_counter(), time.process_time()
            image = render_grid(scene, lens, size)
            seconds, cpu = time.perf_counter() - clock, time.process_time() - cpu
            grid.append((seconds, psnr_display(image, reference), cpu))
            rows.append([label, "grid baseline", f"{size}x{size}", "-", seconds, cpu, grid[-1][1]])
            print(rows[-1], flush=True)
        best_grid_psnr = max(p[1] for p in grid)
        for target, name in [(t, f"{t:g} dB") for t in TARGETS_DB] + \
                [(best_grid_psnr, f"baseline's best, {best_grid_psnr:.1f} dB")]:
            row = [label, name]
            for clock in (0, 2):  # wall, then CPU seconds
                ours_t = time_to_reach([(p[clock], p[1]) for p in ours], target)
                grid_t = time_to_reach([(p[clock], p[1]) for p in grid], target)
                row += [_seconds(ours_t), _seconds(grid_t),
                        f"{grid_t / ours_t:.1f}x" if ours_t and grid_t else "-"]
            summary.append(row)
    memory = _peak_memory_1024()
    text = "\n\n".join([
        f"Scene: default sampler, 36 foregrounds (master seed 0, scene 0), {args.size}x{args.size}, "
        f"K = 30, d_f = {focus:.3f} (middle of the scene's disparity range), gamma 2.2. Reference: "
        f"the ray tracer at {REFERENCE_FACTOR}x the default quality ({REFERENCE_FACTOR * DEFAULT_QUALITY:g}), "
        "another seed. PSNR on the display image clip(linear^(1/2.2), 0, 1), peak 1. "
        "Time to reach: log-time interpolated between the swept budgets; '-' = not reached.",
        markdown_table(["aperture", "target", "ray tracer wall s", "baseline wall s", "speed-up (wall)",
                        "ray tracer CPU s", "baseline CPU s", "speed-up (CPU)"], summary),
        markdown_table(["aperture", "renderer", "budget", "rays/pixel", "wall s", "CPU s (all threads)",
                        "PSNR (dB)"], rows),
        f"Load average (1 min) at the end of the sweep: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
        "(the machine is shared: wall times include waiting for a core; CPU seconds do not).",
        f"Peak resident memory, 1024x1024 at the default quality ({DEFAULT_QUALITY:g}), whole process: "
        f"{memory:.2f} GiB.",
    ])
    print(text)
    if not args.no_write:
        print(f"wrote {write_section('raytrace', text)}")
    return 0


def _seconds(value):
    return "-" if value is None else f"{value:.2f}"
