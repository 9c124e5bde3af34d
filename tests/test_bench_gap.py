"""``datagen bench gap``: a small run through the CLI, and its tracer rows checked against the tracer."""
import numpy as np
from conftest import background, constant_layer

from datagen.bench.accuracy import SCENE_LADDER
from datagen.bench.gap import METHODS, TIMED, uniform_trace
from datagen.cli import main
from renderers.raytrace import RayBudget
from renderers.raytrace.kernel import SPLITS
from renderers.raytrace.layers import pack_layers
from renderers.raytrace.planner import plan_work
from renderers.raytrace.render import trace_work
from renderers.scene import Lens, Scene


def test_bench_gap_writes_a_row_per_scene_and_grid(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "gap", "--size", "48", "--scenes", "1", "--grid-sizes", "5,7", "--seeds", "1"]) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:gap -->" in text and "datagen bench gap --size 48 --scenes 1 --grid-sizes 5,7" in text
    name = SCENE_LADDER[0].name
    rows = [line for line in text.splitlines() if line.startswith(f"| {name} | ")]
    # Two ray-count rows (5x5: 13 points in the disc, 7x7: 29), then the steps row.
    assert [row.split(" | ")[2] for row in rows[:2]] == ["13", "29"] and len(rows) == 3
    cells = rows[0].strip("| ").split(" | ")
    assert len(cells) == 3 + len(METHODS) + len(TIMED) and all(np.isfinite(float(c)) for c in cells[3:])


def test_bench_gap_refuses_bad_settings_with_one_line_and_no_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for bad in (["--seeds", "0"], ["--grid-sizes", "2,5"], ["--grid-sizes", "five"], ["--scenes", "9"]):
        assert main(["bench", "gap", "--size", "48", *bad]) == 2
        error = capsys.readouterr().err.strip().splitlines()
        assert len(error) == 1 and bad[0] in error[0]
    assert not (tmp_path / "benchmarks.md").exists()


def test_uniform_trace_is_the_mean_of_its_first_scrambles_of_the_tracers_own_sums():
    # A half-covering square over an in-focus background: pixels far from the square take no ray.
    scene = Scene(32, 32, (constant_layer(8, 8, (0.9, 0.4, 0.1), 0.6, (10, 12), (0.0, 0.0, 0.8)),
                           background(32, (0.2, 0.3, 0.5), 0.5, 4)))
    lens = Lens(K=8.0, focus_disparity=0.5)
    layers = pack_layers(scene)
    _, work = plan_work(scene.width, scene.height, layers, lens, RayBudget(quality=0.125))
    traced = work.samples > 1
    assert traced.any() and not traced.all()
    sums = np.zeros((*traced.shape, SPLITS, 4))
    total = np.where(traced, SPLITS * 8, work.samples).astype(np.int64)
    trace_work(layers, lens, work, 5, True, 16, np.zeros(traced.shape, np.int64), total, sums, None,
               np.zeros(traced.shape, np.int64))
    for scrambles in (1, 3):
        image, seconds = uniform_trace(layers, lens, work, 8, scrambles, 5)
        mean = work.offset[..., :3] + sums[..., :scrambles, :3].sum(axis=2) / (8 * scrambles)
        np.testing.assert_array_equal(image[traced], np.maximum(mean[traced], 0.0))
        np.testing.assert_array_equal(image[~traced], np.maximum(work.offset[..., :3] + sums[..., 0, :3], 0.0)[~traced])
        assert seconds >= 0.0
