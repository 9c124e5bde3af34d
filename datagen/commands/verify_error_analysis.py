"""Sec. 1 of BokehMe's supplement, reproduced: Alg. 2's colour error at a depth edge.

Builds two-plane edge scenes for Fig. 2's cases (a), (d), (e), (h), sweeps
alpha = l_a / max(r_a, r_b) and beta = min / max radius (Eq. 26), renders the
pixels of the middle row with the ray tracer (B*) and with Alg. 2 (B), and
compares H = |B* - B| (|c_a - c_b| = 1) with the closed forms (Eqs. 14, 17,
20, 23). Prints the maxima (1/3, 1/2, 3/2 - sqrt 2, 1/6) and the deviations;
exits 1 when a checked deviation exceeds --tolerance:

* the ray tracer against Eq. 12 (averaged over the pixel footprint),
* H against the closed form where both radii are >= 20 px,
* at beta = 0, Alg. 2 against Eq. 13 with Alg. 2's in-focus weight 0.5 / 0.2.

See datagen.verify.error_analysis and docs/error-analysis.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path

HELP = "reproduce Sec. 1 / Fig. 2: Alg. 2's edge error against the ray tracer and the closed forms"

CHECKED = ("tracer_vs_eq12", "h_error large", "scatter_vs_eq13 in focus, Alg. 2 energy")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--radius", type=int, default=40,
                        help="the larger blur radius, px (default 40; >= 20)")
    parser.add_argument("--betas", type=int, default=11,
                        help="number of beta values evenly spaced in [0, 1] (default 11)")
    parser.add_argument("--quality", type=float, default=4.0,
                        help="ray-tracer sample density (samples per square pixel of blur, default 4)")
    parser.add_argument("--tolerance", type=float, default=2e-3,
                        help="largest accepted deviation of the checked quantities (default 0.002)")
    parser.add_argument("--figure", type=Path, default=None,
                        help="write the four H(alpha, beta) graphs to this PNG")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from datagen.bench.report import markdown_table
    from datagen.errors import UserError
    from datagen.verify import error_analysis as experiment
    from renderers.edge_analysis import CASES, PAPER_MAXIMA, maximum_by_exhaustion

    if args.radius < 20:
        raise UserError(f"--radius {args.radius}: use >= 20 px so that Alg. 2's soft rim does not matter")
    if args.betas < 2:
        raise UserError(f"--betas {args.betas}: use at least 2 values (0 and 1 are always included)")
    if not args.quality > 0:
        raise UserError(f"--quality {args.quality}: use a sample density > 0")
    if not args.tolerance > 0:
        raise UserError(f"--tolerance {args.tolerance}: use a positive number")
    if args.figure is not None and not args.figure.parent.is_dir():
        raise UserError(f"--figure {args.figure}: folder {args.figure.parent} does not exist")

    betas = np.linspace(0.0, 1.0, args.betas)
    with tqdm(total=2 * len(betas), desc="edge scenes", leave=False) as bar:
        measurements = experiment.run_experiment(args.radius, betas, args.quality, progress=bar.update)
    summary = experiment.summarise(measurements, args.radius)

    maxima = []
    for case in CASES:
        supremum, at_alpha, at_beta = maximum_by_exhaustion(case)
        maxima.append([f"({case})", PAPER_MAXIMA[case], supremum, f"{at_alpha:.2g}, {at_beta:.2g}",
                       summary[case]["closed_max_on_grid"], summary[case]["measured_max"]])
    print(f"Maxima of H (radius {args.radius} px, {args.betas} betas, alpha = (k + 1/2) / {args.radius}):")
    print(markdown_table(["case", "paper", "closed form sup", "at (alpha, beta)",
                          "closed form on grid", "measured on grid"], maxima))
    print()
    columns = ["tracer_vs_eq12", "tracer_vs_eq12_centre", "h_error large", "h_error small",
               "h_error in focus", "scatter_vs_eq13 large", "scatter_vs_eq13 small",
               "scatter_vs_eq13 in focus", "scatter_vs_eq13 in focus, Alg. 2 energy"]
    print("Largest deviations (large: both radii >= 20 px; small: 0 < smaller < 20 px; in focus: beta = 0):")
    print(markdown_table(["case", *columns], [[f"({case})", *(summary[case][c] for c in columns)]
                                              for case in CASES]))
    if args.figure is not None:
        experiment.plot_graphs(measurements, args.figure)
        print(f"\nwrote {args.figure}")
    failures = [(case, name, summary[case][name]) for case in CASES for name in CHECKED
                if not summary[case][name] <= args.tolerance]
    for case, name, value in failures:
        print(f"FAIL ({case}) {name} = {value:.3g} > {args.tolerance:g}")
    if not failures:
        print(f"\nPASS: every checked deviation <= {args.tolerance:g}")
    return 1 if failures else 0
