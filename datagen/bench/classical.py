"""Speed of the classical renderer: Alg. 2 + Alg. 3 in one pass, against the NumPy reference.

Two defocus maps at --size x --size with the largest blur --radius px:

* worst case: every pixel blurred by exactly --radius (each pixel gathers
  from a full disc of that radius);
* sampler scene: a Sec. 3 scene (``datagen.sampler``, procedural assets,
  seed 0), d_f = 0.5, K chosen so that max |S| = --radius.

Times ``renderers.scatter.scatter_render`` (circle and a 6-blade polygon;
best of --repeats, after a warm-up that compiles) and, for the circle,
``renderers.scatter_reference`` once; the report is the ``classical``
section of benchmarks.md. Wall-clock seconds depend on
what else runs on the machine, so the CPU seconds of the process and the
1-minute load average are reported too, and the speed ratios (wall and
CPU) are taken within the same run.
"""
from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

from datagen.bench.report import markdown_table

HELP = "time Alg. 2 + Alg. 3 at 512 x 512, max blur 30 px, and the ratio to the NumPy reference"
SECTION = "classical"
GAMMA = 2.2
HEADER = ["defocus", "aperture", "Alg. 2 + 3 wall s (best)", "CPU s", "NumPy reference wall s",
          "reference CPU s", "wall ratio", "CPU ratio", "max abs difference"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--size", type=int, default=512, help="frame width = height, px (default 512)")
    parser.add_argument("--radius", type=float, default=30.0, help="largest blur radius, px (default 30)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of the fast renderer (default 3)")
    parser.add_argument("--no-reference", action="store_true", help="skip the (slow) NumPy reference")


def _timed(function, *arguments):
    wall, cpu = time.perf_counter(), time.process_time()
    result = function(*arguments)
    return result, time.perf_counter() - wall, time.process_time() - cpu


@dataclass(frozen=True)
class ClassicalResult:
    size: int
    radius: float
    repeats: int
    threads: int
    load_average: float
    rows: tuple[tuple, ...]   # one per (defocus case, aperture), columns as HEADER

    def markdown(self) -> str:
        return (f"## Classical renderer (Alg. 2 + 3)\n\n"
                f"Alg. 2 + Alg. 3 (`renderers.scatter.scatter_render`) at {self.size} x {self.size}, "
                f"max blur radius {self.radius:g} px, gamma {GAMMA}, {self.threads} numba threads; "
                f"the NumPy scatter-form reference (`renderers.scatter_reference`) in the same run. "
                f"Best of {self.repeats} runs after compilation. 1-minute load average at the end: "
                f"{self.load_average:.1f} on {os.cpu_count()} cores (other jobs share the machine, so wall "
                f"seconds are inflated; CPU s / threads estimates the time without them). The CPU ratio "
                f"compares work (the reference is single-threaded NumPy).\n\n"
                f"{markdown_table(HEADER, [list(row) for row in self.rows])}\n\n"
                f"Command: `datagen bench classical --size {self.size} --radius {self.radius:g} "
                f"--repeats {self.repeats}`")


def measure(args: argparse.Namespace, progress=lambda line: None) -> ClassicalResult:
    import numba
    import numpy as np

    from datagen.assets.library import load_library
    from datagen.errors import UserError
    from datagen.sampler import SamplerConfig, sample_scene
    from renderers.color import to_display
    from renderers.scatter import scatter_render
    from renderers.scatter_reference import scatter_render_reference
    from renderers.scene import Aperture

    if args.size < 16:
        raise UserError(f"--size {args.size}: use at least 16 px")
    if not 0 < args.radius <= 200:
        raise UserError(f"--radius {args.radius}: use a blur radius in (0, 200] px")
    if args.repeats < 1:
        raise UserError(f"--repeats {args.repeats}: use at least 1")

    sampled = sample_scene(SamplerConfig(width=args.size, height=args.size, K_max=args.radius * 2),
                           0, 0, load_library())
    offset = sampled.composite.disparity.astype(np.float64) - 0.5
    scene_defocus = (args.radius * offset / np.abs(offset).max()).astype(np.float32)
    scene_image = to_display(sampled.composite.linear, GAMMA)
    rng = np.random.default_rng(0)
    noise_image = rng.random((args.size, args.size, 3)).astype(np.float32)
    cases = [("worst case: all pixels at max radius", noise_image,
              np.full((args.size, args.size), args.radius, np.float32)),
             ("sampler scene (seed 0)", scene_image, scene_defocus)]
    apertures = [("circle", Aperture()), ("6 blades", Aperture(blades=6, rotation=0.2))]

    # Compile outside the timings.
    for _, aperture in apertures:
        scatter_render(noise_image[:24, :24], cases[0][2][:24, :24], GAMMA, aperture)
    rows = []
    for name, image, defocus in cases:
        for aperture_name, aperture in apertures:
            runs = [_timed(scatter_render, image, defocus, GAMMA, aperture) for _ in range(args.repeats)]
            (fast, _), wall, cpu = min(runs, key=lambda run: run[1])
            row = [name, aperture_name, wall, cpu]
            if aperture.is_circle and not args.no_reference:
                (reference, _), reference_wall, reference_cpu = _timed(
                    scatter_render_reference, image, defocus, GAMMA, aperture)
                row += [reference_wall, reference_cpu, reference_wall / wall, reference_cpu / cpu,
                        float(np.abs(fast - reference).max())]
            else:
                row += ["-"] * 5
            rows.append(tuple(row))
            progress(" | ".join(str(value) for value in row))
    return ClassicalResult(args.size, args.radius, args.repeats, numba.get_num_threads(),
                           os.getloadavg()[0], tuple(rows))
