"""datagen bench accuracy: a tiny run end to end (ours, grid-fair, Alg. 2; Mitsuba skipped for time)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from datagen.assets import load_library
from datagen.bench.accuracy import (SCENE_LADDER, AccuracyConfig, ladder_scene, converged_reference,
                                    measure_grid, row_band, run_accuracy)
from datagen.bench.accuracy_report import write_report
from datagen.metrics import depth_edge_region, error_metrics
from datagen.cli import main
from renderers.baselines import render_grid_fair
from renderers.scene import Layer, Lens, Scene

LOW, HIGH = 25.0, 50.0  # 25 dB lands where the per-pixel bound puts it (~41 dB at 40 px)
# The reference at quality 7.68 (factor x the pilot density 0.01) with no doubling: well above both targets.
TINY = AccuracyConfig(size=40, scenes=2, targets=(LOW, HIGH), reference_factor=768.0,
                      reference_psnr=0.0, grid_sizes=(5, 21), grid_seconds_limit=1e9, mitsuba_spp=())


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    results = run_accuracy(TINY)
    out = tmp_path_factory.mktemp("bench") / "accuracy"
    report = write_report(results, out, "datagen bench accuracy (test)", "test machine", (0.0, 0.0))
    return results, out, report


def test_report_and_plots_are_written(tiny_run):
    results, out, report = tiny_run
    text = report.read_text()
    assert report == out.parent / "accuracy.md"
    for plot in ("error_vs_time.png", "error_maps.png"):
        assert (out / plot).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"accuracy/{plot}" in text
    assert "to reach 45 dB" in text or "does not reach 45 dB" in text
    rows = [line for line in text.splitlines() if line.startswith("| easy |") or line.startswith("| medium |")]
    measured = sum(len(r.measurements) for r in results)
    assert len(rows) == measured + 2 * len(results)  # + the scene table and the summary table


def test_every_method_ran_and_numbers_are_finite(tiny_run):
    results, _, _ = tiny_run
    for result in results:
        methods = {m.method for m in result.measurements}
        assert methods == {"ours", "grid-fair", "classical"}
        assert result.mpib_check.max_abs_difference < 1e-5 and result.mpib_check.nan_pixels == 0
        assert math.isfinite(result.reference.estimated_psnr)
        for m in result.measurements:
            e = m.errors
            assert m.seconds > 0 and m.cpu_seconds > 0
            assert all(math.isfinite(v) for v in (e.psnr, e.rmse, e.ssim, e.max_abs))
            assert 0.0 <= e.max_abs <= 1.0 and -1.0 <= e.ssim <= 1.0
            for region in (e.psnr_edges, e.psnr_smooth):
                assert region is None or math.isfinite(region)


def test_error_falls_as_the_budget_grows(tiny_run):
    results, _, _ = tiny_run
    for result in results:
        for method in ("ours", "grid-fair"):
            rows = sorted((m for m in result.measurements if m.method == method), key=lambda m: m.budget)
            assert rows[-1].errors.psnr > rows[0].errors.psnr + 1.0, (result.bench.spec.name, method)
            assert rows[-1].errors.rmse < rows[0].errors.rmse


def test_a_grid_predicted_too_slow_renders_a_band_and_scales_its_time(tiny_run):
    results, _, _ = tiny_run
    bench = results[0].bench
    truth = results[0].reference_display
    edges = np.zeros(truth.shape[:2], bool)
    # A zero limit: every grid after the first (which sets the cost per ray) is too slow.
    full, banded = measure_grid(bench, truth, edges, replace(TINY, grid_seconds_limit=0.0))
    assert not full.extrapolated and full.rows_rendered == TINY.size
    assert banded.extrapolated and banded.rows_rendered == 16
    assert banded.budget == 21 and math.isfinite(banded.errors.psnr)


def test_reference_doubles_its_quality_until_its_noise_estimate_meets_the_target():
    bench = ladder_scene(SCENE_LADDER[0], 24, load_library())
    _, first = converged_reference(bench.scene, bench.lens, TINY)
    wanted = replace(TINY, reference_psnr=first.estimated_psnr + 4.0)
    _, converged = converged_reference(bench.scene, bench.lens, wanted)
    assert converged.quality > first.quality
    assert converged.estimated_psnr >= wanted.reference_psnr
    _, capped = converged_reference(bench.scene, bench.lens, replace(wanted, reference_seconds_limit=0.0))
    assert capped.quality == first.quality


def test_row_band_renders_the_same_rows_as_the_full_frame():
    rng = np.random.default_rng(3)
    rgba = rng.uniform(0, 1, (30, 24, 4)).astype(np.float32)
    rgba[..., :3] *= rgba[..., 3:]
    background = np.ones((44, 44, 4), np.float32)
    background[..., :3] = rng.uniform(0, 1, (44, 44, 3))
    scene = Scene(24, 24, (Layer(rgba, (-2, -3), (0.0, 0.0, 0.9)),
                           Layer(background, (-10, -10), (0.002, 0.004, 0.3))))
    lens = Lens(K=6.0, focus_disparity=0.5)
    full = render_grid_fair(scene, lens, 7).linear
    band = render_grid_fair(row_band(scene, 9, 5), lens, 7).linear
    np.testing.assert_allclose(band, full[9:14], atol=1e-6)


def test_depth_edge_region_is_around_the_step_only():
    disparity = np.full((32, 64), 0.2, np.float32)
    disparity[:, 32:] = 0.8
    region = depth_edge_region(disparity, 10.0 * (disparity - 0.2))
    assert region[:, 28:36].all()            # within the blur radius (6 px) of the step
    assert not region[:, :20].any() and not region[:, 45:].any()


def test_region_psnr_splits_the_error():
    reference = np.zeros((16, 16, 3))
    image = reference.copy()
    image[:, :8] = 0.1                     # error only on the left half
    edges = np.zeros((16, 16), bool)
    edges[:, :8] = True
    e = error_metrics(image, reference, edges)
    assert e.psnr_edges == pytest.approx(20.0)
    assert e.psnr_smooth == math.inf
    assert e.psnr == pytest.approx(10 * math.log10(1 / 0.005))


def test_cli_refuses_a_scene_count_outside_the_ladder(capsys):
    assert main(["bench", "accuracy", "--scenes", "9", "--no-mitsuba"]) == 2
    assert "--scenes 9" in capsys.readouterr().err


def test_cli_writes_the_report_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["bench", "accuracy", "--size", "24", "--scenes", "1", "--targets", "30,40",
            "--reference-factor", "4", "--reference-psnr", "0", "--grid-sizes", "3,5", "--no-mitsuba"]
    assert main(args) == 0
    text = (tmp_path / "accuracy.md").read_text()
    assert "datagen bench accuracy --size 24 --scenes 1" in text and "grid-fair" in text
    assert (tmp_path / "accuracy" / "error_vs_time.png").exists()
    docs = tmp_path / "docs"
    assert main([*args, "--docs", str(docs)]) == 0
    assert (docs / "accuracy.md").exists() and (docs / "accuracy" / "error_maps.png").exists()


def test_cli_refuses_a_grid_without_its_end_points(capsys):
    assert main(["bench", "accuracy", "--grid-sizes", "2,5", "--no-mitsuba"]) == 2
    assert "--grid-sizes" in capsys.readouterr().err


def test_a_method_that_never_reaches_the_target_is_compared_at_its_best_psnr():
    from types import SimpleNamespace

    from datagen.bench.accuracy import Measurement
    from datagen.bench.accuracy_report import compare

    def row(method, seconds, psnr):
        errors = error_metrics(np.zeros((8, 8, 3)), np.zeros((8, 8, 3)), np.zeros((8, 8), bool))
        return Measurement("s", method, seconds, "", seconds, 2 * seconds, None, replace(errors, psnr=psnr))
    # The grid's error stops falling at 41 dB; ours passes 41 dB at 0.2 s (log-time interpolation) and 45 at 0.4 s.
    result = SimpleNamespace(measurements=[row("ours", 0.1, 37.0), row("ours", 0.4, 45.0), row("ours", 0.8, 48.0),
                                           row("grid-fair", 0.5, 41.0), row("grid-fair", 4.0, 40.0)])
    wall = compare(result, "grid-fair", "wall")
    assert wall.at_db == 41.0 and wall.ratio == pytest.approx(0.5 / 0.2) and wall.qualifier == "<= "
    assert wall.cell() == "<= 2.5x at 41.0 dB"
    assert compare(result, "grid-fair", "cpu").ratio == pytest.approx(1.0 / 0.4)
    result.measurements.append(row("grid-fair", 8.0, 46.0))  # now it reaches 45 dB: compared there
    reached = compare(result, "grid-fair", "wall")
    # log-time interpolation between (4 s, 40 dB) and (8 s, 46 dB): 4^(1/6) 8^(5/6) = 2^(17/6) s.
    assert reached.at_db == 45.0 and reached.qualifier == "" and reached.ratio == pytest.approx(2 ** (17 / 6) / 0.4)
