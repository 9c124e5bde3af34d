"""Sec. 1 reproduced by experiment: the colour error of Alg. 2 at a depth edge, measured.

For the cases (a), (d), (e), (h) of Fig. 2 we build two-plane edge scenes
from ``renderers.scene`` types: an opaque foreground half-plane ``x < edge``
of linear colour c_a = 1 in front of an opaque background of c_b = 0 that
covers the frame, both fronto-parallel, gamma = 1 so that display = linear
and ``|c_a - c_b| = 1``. One scene per ordering of the radii and per beta
(Eq. 26): the larger radius is ``radius`` px, the smaller ``beta * radius``;
"foreground sharper" (r_a < r_b, cases (a) and (e)) focuses at d_f = 1 in
front of both planes, "foreground blurrier" (r_a > r_b, (d) and (h)) at
d_f = 0 behind them. On the scene's middle row the pixels at distance
``l_a = k + 1/2`` from the edge give ``alpha = l_a / radius`` for every k at
once, on the foreground side (cases (a), (d)) and the background side
((e), (h)).

At each such pixel:

* B*, the real rendering: ``renderers.raytrace.render`` (thin lens, rays
  occluded by the foreground plane), on a one-row frame along the measured
  row (layers extend past it), so a high ray budget is cheap.
* B, the scattering rendering: ``renderers.scatter.scatter_render`` on the
  all-in-focus composite and signed defocus of the same scene
  (``renderers.composite``, ``Lens.signed_defocus``), on a frame that holds
  every source within reach of the row.
* H = |B* - B|, against the closed forms of ``renderers.edge_analysis``
  (Eqs. 14, 17, 20, 23). B* and B are also compared one by one with Eqs. 12
  and 13, which tells the two renderers' deviations apart.

What the comparison can and cannot show. Eq. 12 is exactly the fraction of
the aperture whose rays reach each plane, i.e. what the tracer integrates,
including the occlusion of the background by the foreground; the
remaining differences are the tracer's pixel footprint (it averages over
l_a -+ 1/2 where Eq. 12 is a point value; we also report the closed form
averaged over the footprint) and its sampling noise. Eq. 13 is Alg. 2 with
a hard kernel, continuous areas and weights 1 / r^2; Alg. 2 has a soft rim
(tanh, about 0.25 px wide), the 0.2 in ``1 / (r^2 + 0.2)`` and sums over
pixel centres, all O(1 / r) effects at the rim, hence radii of >= 20 px
where it matters. A plane in exact focus (beta = 0) has no rim, but Alg. 2
gives each of its pixels the weight 0.5 / 0.2 = 2.5, where the area model
of Eq. 13 has pi r^2 / r^2 = pi: Alg. 2 under-weights in-focus content by
2.5 / pi next to blurred content. That is a property of Alg. 2 (its 0.2
regulariser), not of our implementation; it is reported separately, and
checked against Eq. 13 with that energy (``in_focus_energy``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from renderers.composite import composite_all_in_focus
from renderers.edge_analysis import (CASES, FOREGROUND_SHARPER, ON_FOREGROUND, color_difference,
                                     real_rendering, scattering_rendering)
from renderers.scatter import NORM_EPSILON, TAIL_MARGIN, scatter_render
from renderers.scene import Aperture, Layer, Lens, Scene

#: Blur scale of the edge scenes: disparities are radius / K apart, all in [0, 1].
EDGE_K = 100.0
#: Alg. 2's weight of one pixel in exact focus: the soft step at l = 0 over the regulariser.
ALG2_IN_FOCUS_ENERGY = 0.5 / NORM_EPSILON
#: Gauss-Legendre nodes for the closed form averaged over a pixel's footprint.
_FOOTPRINT_NODES, _FOOTPRINT_WEIGHTS = np.polynomial.legendre.leggauss(16)


@dataclass(frozen=True)
class EdgeMeasurement:
    """One case at one beta: per alpha, measured and closed-form renderings (c_a = 1, c_b = 0)."""

    case: str
    beta: float
    alpha: np.ndarray            # l_a / max radius, at pixel centres
    real_traced: np.ndarray      # B* from the ray tracer
    scatter: np.ndarray          # B from Alg. 2
    real_closed: np.ndarray      # Eq. 12 (or its background form) at the pixel centre
    real_closed_footprint: np.ndarray  # the same averaged over the pixel's footprint
    scatter_closed: np.ndarray   # Eq. 13 (or its background form)
    scatter_closed_alg2_energy: np.ndarray  # the same with Alg. 2's in-focus weight 2.5 (beta = 0)

    @property
    def measured_difference(self) -> np.ndarray:
        return np.abs(self.real_traced - self.scatter)

    @property
    def closed_difference(self) -> np.ndarray:
        return color_difference(self.case, self.alpha, self.beta)


def edge_scene(width, height, edge_x, margin, foreground_disparity, background_disparity):
    """Opaque foreground (colour 1) on x < edge_x before an opaque background (colour 0)."""
    full_height = height + 2 * margin
    background = np.zeros((full_height, width + 2 * margin, 4), np.float32)
    background[..., 3] = 1.0
    foreground = np.ones((full_height, edge_x + margin, 4), np.float32)
    return Scene(width=width, height=height, layers=(
        Layer(foreground, offset=(-margin, -margin),
              disparity_plane=(0.0, 0.0, foreground_disparity), name="foreground"),
        Layer(background, offset=(-margin, -margin),
              disparity_plane=(0.0, 0.0, background_disparity), name="background"),
    ))


def _edge_lens_and_disparities(foreground_sharper, radius, beta):
    """Lens and plane disparities giving r_a, r_b = (beta R, R) or (R, beta R)."""
    small, large = beta * radius / EDGE_K, radius / EDGE_K
    if foreground_sharper:   # focus in front of both planes: r = K (1 - d)
        lens = Lens(K=EDGE_K, focus_disparity=1.0, gamma=1.0, aperture=Aperture())
        return lens, 1.0 - small, 1.0 - large
    lens = Lens(K=EDGE_K, focus_disparity=0.0, gamma=1.0, aperture=Aperture())
    return lens, large, small


def measure_ordering(foreground_sharper, radius, beta, quality, seed=0):
    """Measure both cases of one radius ordering at one beta: {case: EdgeMeasurement}."""
    from renderers.raytrace import RayBudget, render

    lens, foreground_d, background_d = _edge_lens_and_disparities(foreground_sharper, radius, beta)
    margin = radius + 8
    # Ray tracer: one row of 2 R pixels, the edge in its middle.
    traced_scene = edge_scene(2 * radius, 1, radius, margin, foreground_d, background_d)
    traced = render(traced_scene, lens, RayBudget(quality=quality, seed=seed)).linear[0, :, 0]
    # Alg. 2: the same row inside a frame holding every source that reaches it.
    reach = radius + int(math.ceil(TAIL_MARGIN)) + 1
    frame_scene = edge_scene(2 * radius + 2 * reach, 2 * reach + 1, radius + reach, margin,
                             foreground_d, background_d)
    composite = composite_all_in_focus(frame_scene)
    defocus = lens.signed_defocus(composite.disparity).astype(np.float32)
    bokeh, _ = scatter_render(composite.linear, defocus, lens.gamma, lens.aperture)
    scattered = bokeh[reach, reach:reach + 2 * radius, 0]

    distance = np.abs(np.arange(2 * radius) + 0.5 - radius)
    on_foreground = np.arange(2 * radius) < radius
    results = {}
    for case in CASES:
        if FOREGROUND_SHARPER[case] != foreground_sharper:
            continue
        side = on_foreground if ON_FOREGROUND[case] else ~on_foreground
        order = np.argsort(distance[side])
        alpha = distance[side][order] / radius
        nodes = alpha[:, None] + 0.5 * _FOOTPRINT_NODES[None, :] / radius
        footprint = (real_rendering(case, np.abs(nodes), beta) * _FOOTPRINT_WEIGHTS).sum(axis=1) / 2.0
        results[case] = EdgeMeasurement(
            case=case, beta=float(beta), alpha=alpha,
            real_traced=traced[side][order].astype(np.float64),
            scatter=scattered[side][order].astype(np.float64),
            real_closed=real_rendering(case, alpha, beta),
            real_closed_footprint=footprint,
            scatter_closed=scattering_rendering(case, alpha, beta),
            scatter_closed_alg2_energy=scattering_rendering(case, alpha, beta, ALG2_IN_FOCUS_ENERGY))
    return results


def run_experiment(radius=40, betas=np.linspace(0.0, 1.0, 11), quality=4.0, seed=0, progress=None):
    """All four cases over the beta grid: {case: [EdgeMeasurement per beta]}."""
    measurements = {case: [] for case in CASES}
    for foreground_sharper in (True, False):
        for beta in betas:
            for case, measurement in measure_ordering(foreground_sharper, radius, float(beta),
                                                      quality, seed).items():
                measurements[case].append(measurement)
            if progress is not None:
                progress()
    return measurements


def summarise(measurements, radius, min_radius=20.0):
    """Per case, the worst deviations over three groups of beta.

    "large": both radii >= min_radius; "small": 0 < smaller radius < min_radius
    (Alg. 2's soft rim of the smaller disc shows); "in focus": beta = 0.
    """
    groups = {
        "large": lambda m: m.beta * radius >= min_radius,
        "small": lambda m: 0.0 < m.beta * radius < min_radius,
        "in focus": lambda m: m.beta == 0.0,
    }
    rows = {}
    for case, per_beta in measurements.items():
        def worst(select, values):
            chosen = [np.max(values(m)) for m in per_beta if select(m)]
            return float(max(chosen)) if chosen else float("nan")

        row = {
            "measured_max": worst(lambda m: True, lambda m: m.measured_difference),
            "closed_max_on_grid": worst(lambda m: True, lambda m: m.closed_difference),
            "tracer_vs_eq12": worst(lambda m: True, lambda m: np.abs(m.real_traced - m.real_closed_footprint)),
            "tracer_vs_eq12_centre": worst(lambda m: True, lambda m: np.abs(m.real_traced - m.real_closed)),
        }
        for name, select in groups.items():
            row[f"h_error {name}"] = worst(
                select, lambda m: np.abs(m.measured_difference - m.closed_difference))
            row[f"scatter_vs_eq13 {name}"] = worst(select, lambda m: np.abs(m.scatter - m.scatter_closed))
        row["scatter_vs_eq13 in focus, Alg. 2 energy"] = worst(
            groups["in focus"], lambda m: np.abs(m.scatter - m.scatter_closed_alg2_energy))
        rows[case] = row
    return rows


def plot_graphs(measurements, path, betas_to_draw=(0.0, 0.1, 0.2, 0.4, 0.6, 0.8)):
    """Fig. 2's four H(alpha, beta) graphs, closed form (lines) against measured (dots), as a PNG.

    For beta = 0 a dashed line adds the closed form with Alg. 2's in-focus weight.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 4, figsize=(13, 3.5))
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(betas_to_draw)))
    fine_alpha = np.linspace(0.0, 1.0, 400)
    for axis, case in zip(axes, CASES):
        for color, beta in zip(colors, betas_to_draw):
            matches = [m for m in measurements[case] if abs(m.beta - beta) < 1e-9]
            if not matches:
                continue
            axis.plot(fine_alpha, color_difference(case, fine_alpha, beta), color=color, lw=1.2,
                      label=f"β = {beta:g}")
            axis.plot(matches[0].alpha, matches[0].measured_difference, ".", color=color, ms=3)
            if beta == 0.0:
                energy = np.abs(real_rendering(case, fine_alpha, 0.0)
                                - scattering_rendering(case, fine_alpha, 0.0, ALG2_IN_FOCUS_ENERGY))
                axis.plot(fine_alpha, energy, "--", color=color, lw=0.9,
                          label="β = 0, Alg. 2 in-focus weight 2.5")
        axis.set_title(f"case ({case})")
        axis.set_xlabel("α = l_a / max(r_a, r_b)")
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("H = |B* − B|,  |c_a − c_b| = 1")
    axes[-1].legend(fontsize=6.5, loc="upper right")
    figure.suptitle("Sec. 1, Fig. 2: closed forms (lines) against ray tracer B* and Alg. 2 B (dots)",
                    fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)
