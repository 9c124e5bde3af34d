"""Write the accuracy experiment (``datagen.bench.accuracy``) as Markdown and PNG plots.

Everything in the report, the conclusion sentences included, is computed
from the ``SceneResult`` list it is given. "Time to reach" a PSNR target
interpolates log(seconds) linearly in PSNR between the swept budgets of a
method (``datagen.metrics.time_to_reach``), on the wall clock and on
the CPU clock separately; a method that never reaches the target gets a
lower bound from its most expensive budget, never an extrapolation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from datagen.metrics import time_to_reach
from datagen.bench.report import markdown_table

TARGET_DB = 45.0
#: Speed-up goals at TARGET_DB, ours against each method: (on every scene, on a scene with K >= GOAL_LARGE_K).
#: grid-fair: issue 13; Mitsuba: issue 8.
GOALS = {"grid-fair": (3.0, 10.0), "mitsuba": (100.0, 100.0)}
GOAL_LARGE_K = 60.0
METHOD_NAMES = {"ours": "ours (ray tracer)", "grid-fair": "grid-fair (MPIB's method)", "mitsuba": "Mitsuba 3",
                "classical": "Alg. 2 (classical)"}
PLOT_STYLE = {"ours": ("tab:blue", "o"), "grid-fair": ("tab:orange", "s"), "mitsuba": ("tab:green", "^"),
              "classical": ("tab:red", "*")}
CLOCKS = ("wall", "cpu")
#: Colour scale top of the error-map figure, |display error|.
ERROR_MAP_VMAX = 0.05


@dataclass(frozen=True)
class TimeToTarget:
    """Seconds a method needs to reach TARGET_DB; if it never does, ``at_least`` is its dearest time.

    at_cheapest: its cheapest budget already reaches the target, so ``seconds`` is an upper bound.
    """

    seconds: float | None
    at_least: float | None
    best_psnr: float
    at_cheapest: bool


def elapsed(measurement, clock: str = "wall") -> float:
    """A measurement's seconds on ``clock``: "wall" or "cpu" (process CPU time, all threads)."""
    return measurement.seconds if clock == "wall" else measurement.cpu_seconds


def time_to_target(result, method: str, target: float = TARGET_DB, clock: str = "wall") -> TimeToTarget | None:
    """TimeToTarget of ``method`` on one scene on ``clock``, or None if the method was not run there."""
    rows = [m for m in result.measurements if m.method == method]
    if not rows:
        return None
    seconds = time_to_reach([(elapsed(m, clock), m.errors.psnr) for m in rows], target)
    best = max(rows, key=lambda m: m.errors.psnr)
    cheapest = min(rows, key=lambda m: elapsed(m, clock))
    return TimeToTarget(seconds, None if seconds is not None else max(elapsed(m, clock) for m in rows),
                        best.errors.psnr, cheapest.errors.psnr >= target)


def speed_ratio(ours: TimeToTarget, other: TimeToTarget) -> tuple[float, str]:
    """(other's time / ours, both reaching the same PSNR; qualifier): "" exact, ">=" or "<=" a bound,
    "~" both bounds. One that reaches it at its cheapest budget gives an upper bound on its own time."""
    qualifier = {(False, False): "", (True, False): ">= ", (False, True): "<= ", (True, True): "~ "}
    return other.seconds / ours.seconds, qualifier[(ours.at_cheapest, other.at_cheapest)]


@dataclass(frozen=True)
class Comparison:
    """Ours against another method on one clock at ``at_db``: TARGET_DB, or the other's best PSNR where
    it never reaches the target (more budget does not buy it: a grid method's error against the
    reference stops falling), so that the ratio compares equal quality, never a budget's cost.

    ratio: other's seconds / ours (None if ours does not reach ``at_db``); qualifier as ``speed_ratio``.
    """

    at_db: float
    ours: TimeToTarget
    other: TimeToTarget
    ratio: float | None
    qualifier: str

    @property
    def at_target(self) -> bool:
        return self.at_db == TARGET_DB

    def cell(self, with_db: bool = True) -> str:
        """"2.5x", or "<= 2.5x at 41.3 dB" off the target (``with_db``)."""
        if self.ratio is None:
            return f"- (ours < {self.at_db:.1f} dB)"
        return (f"{self.qualifier}{self.ratio:.1f}x"
                + ("" if self.at_target or not with_db else f" at {self.at_db:.1f} dB"))


def compare(result, method: str, clock: str = "wall") -> Comparison | None:
    """Comparison of ours with ``method`` on one scene and clock, or None if ``method`` was not run."""
    reaching = time_to_target(result, method, clock=clock)
    if reaching is None:
        return None
    at_db = TARGET_DB if reaching.seconds is not None else reaching.best_psnr
    other = time_to_target(result, method, target=at_db, clock=clock)
    ours = time_to_target(result, "ours", target=at_db, clock=clock)
    if ours.seconds is None:
        return Comparison(at_db, ours, other, None, "")
    ratio, qualifier = speed_ratio(ours, other)
    return Comparison(at_db, ours, other, ratio, qualifier)


def write_report(results, out_dir: Path, command: str, machine: str, load_averages: tuple[float, float]) -> Path:
    """Write the plots into ``out_dir`` and the report beside it as ``<out_dir>.md``; return its path.

    machine: ``datagen.bench.report.machine_line()`` taken when the run started;
    load_averages: the 1-minute load average at its start and end.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    report = out_dir.parent / f"{out_dir.name}.md"
    plot_error_vs_time(results, out_dir / "error_vs_time.png")
    plot_error_maps(results[-1], out_dir / "error_maps.png")
    report.write_text(report_markdown(results, out_dir.name, command, machine, load_averages))
    return report


def report_markdown(results, plots_dir: str, command: str, machine: str,
                    load_averages: tuple[float, float]) -> str:
    size = results[0].bench.scene.width
    parts = [
        "# Accuracy against time",
        f"Written by `{command}`; every number and plot comes from that one run on "
        f"{machine}. The machine was shared (load average {load_averages[0]:.1f} at the "
        f"start, {load_averages[1]:.1f} at the end, on its CPU count above), so absolute seconds are "
        "noisy; all methods ran interleaved in one process, so ratios are fairer than absolute times.",
        f"**How it is measured.** {len(results)} scenes of {size}x{size} from the Sec. 3 sampler. "
        "The reference is our ray tracer at a very large budget: from --reference-factor times "
        "the tracer's default quality, doubled until the PSNR its own noise estimate implies reaches "
        "--reference-psnr or one render takes --reference-seconds-limit (the budget and estimate "
        "are below). Errors are on the display image clip(linear^(1/2.2), 0, 1) with "
        "peak 1: PSNR and RMSE over every pixel and channel, SSIM (skimage, 7x7, RGB), max abs "
        "error of any channel, and PSNR near depth edges (pixels where Alg. 1's target error map "
        "E* is non-zero: within the larger blur radius of a depth boundary) and in the smooth rest. "
        "Seconds are wall clock and CPU time of the process (all threads) after a warm-up call "
        "(compilation excluded; Mitsuba's per-scene export included); speed-ups are given on both "
        "clocks. The speed baseline is grid-fair: MPIB's fixed-grid method (its aperture grid with end "
        "points, rays from the pixel centre, bilinear lookup, its alpha thresholds, C / W) written as "
        "well as our tracer (numba, trimmed layers, layer culling per 16x16 tile, early exit, parallel "
        "tiles). " + _mpib_check_text(results) + " Grid rows marked * rendered a centred band of rows "
        "only; their time is scaled to the frame (an estimate: culling makes the cost per row vary) and "
        "their error is measured on that band."
        + ("" if size == 512 else
           f" The goals are stated at 512x512; this run is {size}x{size}, so its verdicts "
           "hold for this size only."),
        "## Scenes and references",
        markdown_table(["scene", "what", "K", "d_f", "aperture", "layers", "hair foregrounds",
                        "edge region", "reference quality", "reference rays/px", "reference s",
                        "reference noise estimate (dB)"],
                       [_scene_row(r) for r in results]),
        "## Time to reach 45 dB",
        markdown_table(["scene", "ours wall s", "ours CPU s", "grid-fair wall s", "grid-fair CPU s",
                        "grid-fair / ours (wall)", "grid-fair / ours (CPU)", "Mitsuba wall s",
                        "Mitsuba / ours (wall)", "Alg. 2 wall s", "Alg. 2 PSNR: all / edges / smooth (dB)"],
                       [_summary_row(r) for r in results]),
        conclusion(results),
        "## The default target",
        default_target_text(results),
        f"![error against time]({plots_dir}/error_vs_time.png)",
        f"Error maps, scene '{results[-1].bench.spec.name}': the reference, then |display error| "
        f"(max over RGB, colour scale 0 to {ERROR_MAP_VMAX}) of ours at three budgets and of Alg. 2.",
        f"![error maps]({plots_dir}/error_maps.png)",
        "## Every measurement",
        markdown_table(["scene", "method", "budget", "rays/px", "wall s", "CPU s", "PSNR (dB)", "SSIM",
                        "max abs", "PSNR edges", "PSNR smooth"],
                       [_measurement_row(m) for r in results for m in r.measurements]),
    ]
    return "\n\n".join(parts) + "\n"


def conclusion(results) -> str:
    """The generated conclusion: time to 45 dB per method and scene, the goals, what dominates."""
    sentences = []
    for result in results:
        ours = time_to_target(result, "ours")
        if ours.seconds is None:
            sentences.append(f"On '{result.bench.spec.name}' ours does not reach {TARGET_DB:g} dB "
                             f"(best {ours.best_psnr:.1f} dB).")
            continue
        parts = [f"On '{result.bench.spec.name}', to reach {TARGET_DB:g} dB ours needs {_seconds(ours)} s"
                 + (" (its cheapest rung already does)" if ours.at_cheapest else "")]
        for method in ("grid-fair", "mitsuba"):
            parts.append(_versus(result, method))
        sentences.append(", ".join(parts) + ".")
        sentences.append(_dominant_cost(result, ours.seconds))
    sentences.append(_goal_text(results))
    sentences.append(_classical_text(results))
    return "**Conclusion.** " + " ".join(s for s in sentences if s)


def default_target_text(results) -> str:
    """What the build's default target gives, measured, and how ours' error falls with its time."""
    from datagen.pipeline.recipe import load_recipe

    target = load_recipe("default").render.target_db
    gains, asked = [], []
    for result in results:
        rows = sorted((m for m in result.measurements if m.method == "ours"), key=lambda m: m.budget)
        steps = [f"{(b.errors.psnr - a.errors.psnr) / math.log2(b.cpu_seconds / a.cpu_seconds):.1f}"
                 if b.cpu_seconds > a.cpu_seconds else "-" for a, b in zip(rows, rows[1:])]
        gains.append(f"'{result.bench.spec.name}': " + ", ".join(steps))
        asked += [f"'{result.bench.spec.name}' asked {m.budget:g} dB, estimated {_db(m.estimated_db)} dB, "
                  f"measured {m.errors.psnr:.1f} dB" for m in rows]
    default = [m for r in results for m in r.measurements if m.method == "ours" and m.budget == target]
    verdict = ("" if not default else
               f" At the build's default target, {target:g} dB (`render.target_db`), the measured PSNR is at or "
               f"above it on {sum(m.errors.psnr >= target for m in default)} of {len(default)} scenes.")
    return ("Each rung asks the tracer for a display PSNR; it traces in rounds until its own estimate says "
            "the target is met. Against the independent reference: " + "; ".join(asked) + "." + verdict
            + " Monte Carlo noise falls 3 dB per doubling of rays; measured, dB gained per doubling of CPU "
            f"time between consecutive rungs: {'; '.join(gains)}.")


def _versus(result, method: str) -> str:
    name = METHOD_NAMES[method]
    other = time_to_target(result, method)
    if other is None:
        return f"{name} not run" + (" (polygonal aperture: Mitsuba's thin lens samples a disc)"
                                    if method == "mitsuba" and not result.bench.lens.aperture.is_circle else "")
    wall, cpu = compare(result, method, "wall"), compare(result, method, "cpu")
    ratios = f"{wall.cell(False)} our time on the wall clock, {cpu.cell(False)} on the CPU clock"
    if other.seconds is not None:
        return f"{name} {_seconds(other)} s ({ratios})"
    best = max((m for m in result.measurements if m.method == method), key=lambda m: m.errors.psnr)
    return (f"{name} does not reach it at any budget of the run (best {other.best_psnr:.1f} dB, at {best.label} "
            f"in {best.seconds:.2f} s; dearest budget {other.at_least:.2f} s); at that best PSNR it takes {ratios}")


def _dominant_cost(result, ours_seconds: float) -> str:
    """What the time goes into, from the ours rung nearest the target and the other methods' cheapest rungs."""
    ours = min((m for m in result.measurements if m.method == "ours"),
               key=lambda m: abs(math.log(m.seconds / ours_seconds)))
    phases = ours.phases
    traced = phases["trace"]
    pixels = result.bench.scene.width * result.bench.scene.height
    text = (f"Near that point ({ours.label}, {ours.samples_per_pixel:.0f} rays/px) ours spends "
            f"{100 * traced / phases['total']:.0f}% of its time tracing rays, "
            f"{ours.samples_per_pixel * pixels / ours.seconds / 1e6:.1f} M rays/s")
    mitsuba = sorted((m for m in result.measurements if m.method == "mitsuba"), key=lambda m: m.budget)
    if len(mitsuba) >= 2:
        cheapest, dearest = mitsuba[0], mitsuba[-1]
        per_spp = (dearest.seconds - cheapest.seconds) / (dearest.budget - cheapest.budget)
        text += (f"; Mitsuba takes {cheapest.seconds:.2f} s at {cheapest.budget:g} spp, a fixed cost per "
                 "render (scene export with one quad per texel, and setup, timed together), and about "
                 f"{per_spp * 1000:.1f} s more per 1000 spp")
    grid = [m for m in result.measurements if m.method == "grid-fair"]
    if grid:
        best = max(grid, key=lambda m: m.errors.psnr)
        rays_per_second = max(m.samples_per_pixel * pixels / m.seconds for m in grid)
        dearest = max(grid, key=lambda m: m.budget)
        text += (f"; grid-fair traces up to {rays_per_second / 1e6:.1f} M rays/s (grid points x pixels, "
                 f"through the layers that reach each tile of {len(result.bench.scene.layers)}), from the pixel "
                 f"centre only (no footprint integration); its best is {best.errors.psnr:.1f} dB, at {best.label}"
                 + (f", below {TARGET_DB:g} dB" if best.errors.psnr < TARGET_DB else ""))
        if best is not dearest and dearest.errors.psnr_edges is not None and dearest.errors.psnr_smooth is not None:
            text += (f"; more points do not help it: at {dearest.label} it has {dearest.errors.psnr_smooth:.1f} dB in "
                     f"smooth regions but {dearest.errors.psnr_edges:.1f} dB near depth edges, where rays from the "
                     "pixel centre reading bilinear texels of each layer apart converge to another image than the "
                     "footprint-integrated reference")
    return text + "."


def _mpib_check_text(results) -> str:
    checks = [(r.bench.spec.name, r.mpib_check) for r in results if r.mpib_check is not None]
    if not checks:
        return ""
    worst = max(check.max_abs_difference for _, check in checks)
    nan = sum(check.nan_pixels for _, check in checks)
    first = checks[0][1]
    return (f"On every scene this run also rendered {first.rows} centred rows with the faithful CPU port of "
            f"MPIB's tracer (`renderers.baselines.mpib`, every ray through every layer) at "
            f"{first.samples_per_side}x{first.samples_per_side}: the largest |grid-fair - mpib| of any linear "
            f"channel was {worst:.2g}" + (f", and {nan} pixels were NaN (no ray met a layer)" if nan else
                                          ", with no NaN (uncovered) pixel") + ".")


def goal_for(method: str, result) -> float:
    """The speed-up goal of ours over ``method`` on this scene (``GOALS``)."""
    every, large_k = GOALS[method]
    return large_k if result.bench.lens.K >= GOAL_LARGE_K else every


def _goal_text(results) -> str:
    texts = []
    for method in GOALS:
        verdicts = []
        for result in results:
            goal, clocks = goal_for(method, result), []
            for clock in CLOCKS:
                versus = compare(result, method, clock)
                if versus is None or versus.ratio is None:
                    continue
                met = versus.ratio >= goal and versus.qualifier in ("", ">= ")
                missed = versus.ratio < goal and versus.qualifier in ("", "<= ")
                clocks.append(f"{versus.cell()} {clock} "
                              + ("(met)" if met else "(missed)" if missed else "(not shown)"))
            if clocks:
                verdicts.append(f"'{result.bench.spec.name}' (goal {goal:g}x) " + ", ".join(clocks))
        if verdicts:
            every, large_k = GOALS[method]
            goal = (f">= {every:g}x" if every == large_k else
                    f">= {every:g}x on every scene and >= {large_k:g}x at K >= {GOAL_LARGE_K:g}")
            texts.append(f"Goal ours {goal} faster than {METHOD_NAMES[method]} at {TARGET_DB:g} dB (or at its "
                         "best PSNR where it never reaches that): " + "; ".join(verdicts) + ".")
    return " ".join(texts)


def _classical_text(results) -> str:
    parts = []
    for result in results:
        (row,) = [m for m in result.measurements if m.method == "classical"]
        e = row.errors
        parts.append(f"'{result.bench.spec.name}' {e.psnr:.1f} dB overall, {_db(e.psnr_edges)} dB near "
                     f"depth edges ({100 * result.edge_fraction:.0f}% of pixels) and {_db(e.psnr_smooth)} dB "
                     f"in smooth regions, in {row.seconds:.2f} s")
    rows = [m for r in results for m in r.measurements if m.method == "classical"
            and m.errors.psnr_edges is not None and m.errors.psnr_smooth is not None]
    worse_at_edges = sum(m.errors.psnr_edges < m.errors.psnr_smooth for m in rows)
    return ("Alg. 2, the classical renderer that BokehMe's networks correct, reaches " + "; ".join(parts)
            + f". It is worse near depth edges than in smooth regions on {worse_at_edges} of {len(rows)} scenes.")


def _scene_row(result) -> list:
    bench, lens, reference = result.bench, result.bench.lens, result.reference
    aperture = "circle" if lens.aperture.is_circle else f"{lens.aperture.blades} blades"
    hair = sum(family == "hair" for family in bench.foreground_families)
    return [bench.spec.name, bench.spec.description, f"{lens.K:g}", f"{lens.focus_disparity:.3f}", aperture,
            len(bench.scene.layers), hair, f"{100 * result.edge_fraction:.0f}%", f"{reference.quality:g}",
            f"{reference.samples_per_pixel:.0f}", f"{reference.seconds:.1f}", f"{reference.estimated_psnr:.1f}"]


def _ratio_cell(versus: Comparison | None) -> str:
    return "-" if versus is None else versus.cell()


def _summary_row(result) -> list:
    ours = {clock: time_to_target(result, "ours", clock=clock) for clock in CLOCKS}
    grid = {clock: time_to_target(result, "grid-fair", clock=clock) for clock in CLOCKS}
    row = [result.bench.spec.name, _seconds(ours["wall"]), _seconds(ours["cpu"]), _seconds(grid["wall"]),
           _seconds(grid["cpu"]), _ratio_cell(compare(result, "grid-fair", "wall")),
           _ratio_cell(compare(result, "grid-fair", "cpu")), _seconds(time_to_target(result, "mitsuba")),
           _ratio_cell(compare(result, "mitsuba", "wall"))]
    (classical,) = [m for m in result.measurements if m.method == "classical"]
    e = classical.errors
    row += [f"{classical.seconds:.2f}", f"{e.psnr:.1f} / {_db(e.psnr_edges)} / {_db(e.psnr_smooth)}"]
    return row


def _measurement_row(m) -> list:
    e = m.errors
    mark = "*" if m.extrapolated else ""
    budget = m.label + (f" ({m.rows_rendered} rows)" if m.extrapolated else "")
    rays = "-" if m.samples_per_pixel is None else f"{m.samples_per_pixel:.0f}"
    return [m.scene, METHOD_NAMES[m.method], budget, rays, f"{m.seconds:.3g}{mark}", f"{m.cpu_seconds:.3g}{mark}",
            f"{e.psnr:.2f}", f"{e.ssim:.4f}",
            f"{e.max_abs:.3f}", _db(e.psnr_edges), _db(e.psnr_smooth)]


def _seconds(value: TimeToTarget | None) -> str:
    if value is None:
        return "not run"
    if value.seconds is not None:
        return ("<= " if value.at_cheapest else "") + f"{value.seconds:.2f}"
    return f"> {value.at_least:.2f} (best {value.best_psnr:.1f} dB)"


def _db(value) -> str:
    return "-" if value is None else f"{value:.1f}"


def plot_error_vs_time(results, path: Path) -> None:
    """Log-log RMSE (display) against CPU seconds (robust to a shared machine's load), one panel per
    scene, one curve per method."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), squeeze=False)
    target_rmse = 10.0 ** (-TARGET_DB / 20.0)
    for axis, result in zip(axes[0], results):
        for method, (colour, marker) in PLOT_STYLE.items():
            rows = sorted((m for m in result.measurements if m.method == method), key=lambda m: m.budget)
            if not rows:
                continue
            axis.plot([m.cpu_seconds for m in rows], [m.errors.rmse for m in rows], color=colour, marker=marker,
                      label=METHOD_NAMES[method])
            extrapolated = [m for m in rows if m.extrapolated]
            axis.plot([m.cpu_seconds for m in extrapolated], [m.errors.rmse for m in extrapolated], linestyle="",
                      marker=marker, markersize=11, markerfacecolor="none", color="black")
        axis.axhline(target_rmse, color="grey", linestyle="--", linewidth=1)
        axis.text(axis.get_xlim()[0], target_rmse, f" {TARGET_DB:g} dB", va="bottom", fontsize=8, color="grey")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel("CPU time (s, all threads)")
        axis.set_title(f"{result.bench.spec.name}: K = {result.bench.lens.K:g}", fontsize=10)
        axis.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("RMSE, display [0, 1]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    for axis in axes[0][1:]:  # a method missing from the first panel (Mitsuba on a polygon) still gets a label
        for handle, label in zip(*axis.get_legend_handles_labels()):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    figure.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    figure.text(0.99, 0.01, "black rings: time extrapolated from a band of rows", fontsize=7, ha="right")
    figure.tight_layout(rect=(0, 0.07, 1, 1))
    _save_small_png(figure, path, dpi=72)
    plt.close(figure)


def plot_error_maps(result, path: Path) -> None:
    """The reference and |display error| of ours at three budgets and of Alg. 2, for one scene."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("reference", result.reference_display)] + list(result.error_maps.items())
    figure, axes = plt.subplots(1, len(panels), figsize=(2.1 * len(panels) + 0.6, 2.5), layout="constrained")
    shown = None
    for axis, (label, image) in zip(axes, panels):
        if image.ndim == 3:
            axis.imshow(image, interpolation="nearest")
            axis.set_title("reference", fontsize=9)
        else:
            shown = axis.imshow(image, cmap="magma", vmin=0.0, vmax=ERROR_MAP_VMAX, interpolation="nearest")
            rows = [m for m in result.measurements if m.label == label]
            axis.set_title(f"{label}\n{rows[0].seconds:.2f} s, {rows[0].errors.psnr:.1f} dB", fontsize=8)
        axis.set_axis_off()
    figure.colorbar(shown, ax=list(axes), shrink=0.8, pad=0.01)
    _save_small_png(figure, path, dpi=64)
    plt.close(figure)


def _save_small_png(figure, path: Path, dpi: int) -> None:
    """Save as a 128-colour palette PNG: noise maps barely compress in RGB, and the docs keep PNGs small."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    Image.open(buffer).convert("RGB").quantize(colors=128).save(path, optimize=True)
