"""What one training sample holds: a circular default, the aperture where it varies,
an inference-like input, and per-variant build progress."""
import math

import numpy as np
import pytest

from datagen.dataset import BokehDataset
from datagen.io.exr import read_exr
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.runner import run_build
from datagen.pipeline.scene_job import BuildJob, build_scene
from datagen.pipeline.variants import draw_variants

SIZE = 48
TINY = ["variants=2", "scene.n_foregrounds=4", "lens.K.low=4.0", "lens.K.high=14.0", "lens.K_max=14.0",
        "render.quality=0.25", "corruption.count=1"]
INPUTS = ("aif_linear", "disparity", "disparity_corrupted", "layer_id", "coverage", "image", "defocus")


def build(tmp_path, name, extra=(), recipe="default", scenes=2):
    job = BuildJob(str(tmp_path / name), load_recipe(recipe, TINY + list(extra), size=SIZE), seed=11)
    summary = build_local(job, scenes, workers=1, progress=False)
    assert not summary.failures
    return BokehDataset(job.out, with_targets=False)


def test_default_recipe_draws_circles_only_and_polygon_preset_draws_polygons():
    disparity = np.linspace(0.2, 0.9, 16, dtype=np.float32).reshape(4, 4)
    default = draw_variants(load_recipe("default", ["variants=300"]), disparity, np.random.default_rng(0))
    assert {(lens.aperture.blades, lens.aperture.rotation) for lens in default} == {(0, 0.0)}
    polygon = draw_variants(load_recipe("polygon", ["variants=300"]), disparity, np.random.default_rng(0))
    blades = [lens.aperture.blades for lens in polygon]
    assert set(blades) == {0, 5, 6, 7, 8} and 0.3 < np.mean(np.array(blades) > 0) < 0.5
    assert len({lens.aperture.rotation for lens in polygon if lens.aperture.blades}) > 10


def test_circle_and_polygon_builds_share_inputs_and_differ_by_the_aperture(tmp_path):
    circle = build(tmp_path, "circle")
    hexagon = build(tmp_path, "hexagon", ['aperture.blades=6', 'aperture.rotation_deg=30.0'])
    assert len(circle) == len(hexagon) == 4
    for i in range(len(circle)):
        a, b = circle[i], hexagon[i]
        for key in INPUTS + ("lens",):
            if key == "lens":
                assert {k: v for k, v in a[key].items() if k != "aperture"} == \
                       {k: v for k, v in b[key].items() if k != "aperture"}
            else:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        assert (a["aperture_blades"], a["aperture_rotation"]) == (0, 0.0)
        assert b["aperture_blades"] == 6 and b["aperture_rotation"] == pytest.approx(math.radians(30))
        assert b["lens"]["aperture"] == {"blades": 6, "rotation": b["aperture_rotation"]}
        assert not np.array_equal(a["bokeh"], b["bokeh"])  # the answer the aperture changes
        # The header and the sidecar carry it too.
        _, attributes = read_exr(hexagon.root / hexagon.locate(i)[0] / f"variant_{i % 2:02d}.exr")
        assert attributes["aperture_blades"] == 6
        assert attributes["aperture_rotation"] == pytest.approx(math.radians(30))
        assert hexagon.sidecar(i)["variants"][i % 2]["lens"]["aperture"]["blades"] == 6


def test_default_input_is_clipped_and_8_bit_while_the_scene_stays_hdr(tmp_path):
    # Bright foregrounds: the HDR all-in-focus exceeds 1, the camera-like input does not.
    dataset = build(tmp_path, "hdr", ["scene.n_foregrounds=12", "lens.gamma=1.0"], scenes=2)
    clipped = 0
    for i in range(len(dataset)):
        sample = dataset[i]
        assert 0.0 <= sample["image"].min() and sample["image"].max() <= 1.0
        np.testing.assert_array_equal(np.rint(sample["image"] * 255) / np.float32(255), sample["image"])
        record = dataset.sidecar(i)["variants"][sample["variant"]]
        assert record["input_clipped_values"] == np.count_nonzero(sample["aif_linear"] > 1.0)  # gamma 1
        clipped += record["input_clipped_values"]
        _, attributes = read_exr(dataset.root / dataset.locate(i)[0] / f"variant_{sample['variant']:02d}.exr")
        assert attributes["input_bits"] == 8 and "bokeh_datagen" in attributes
    assert clipped > 0  # the check above saw HDR values
    unquantised = build(tmp_path, "float", ["scene.n_foregrounds=12", "lens.gamma=1.0", "input.bits=0"], scenes=1)[0]
    np.testing.assert_allclose(unquantised["image"], np.clip(unquantised["aif_linear"], 0, 1))


def test_progress_reports_every_variant_with_its_rays(tmp_path):
    job = BuildJob(str(tmp_path / "one"), load_recipe("default", TINY + ["variants=3"], size=SIZE), seed=2)
    events = []
    build_scene(job, 0, events.append)
    assert [(e.index, e.variant, e.variants) for e in events] == [(0, 0, 3), (0, 1, 3), (0, 2, 3)]
    assert all(e.rays >= SIZE * SIZE and e.seconds > 0 for e in events)


@pytest.mark.parametrize("workers", [1, 2])
def test_build_bar_counts_variants_and_shows_rays_per_second(tmp_path, capfd, workers):
    job = BuildJob(str(tmp_path / "bar"), load_recipe("default", TINY + ["variants=3"], size=SIZE), seed=2)
    assert not build_local(job, 2, workers=workers, progress=True).failures
    bar = capfd.readouterr().err.replace("\r", "\n").splitlines()
    assert any("1/6" in line for line in bar)  # a variant, before any scene is done
    final = [line for line in bar if "6/6" in line][-1]
    assert "variant" in final and "scenes 2/2" in final and "rays/s" in final


def test_a_runner_without_variant_events_still_fills_the_bar(tmp_path, capfd):
    job = BuildJob(str(tmp_path / "quiet"), load_recipe("default", TINY, size=16))

    def execute(job, indices, fault, progress):  # reports whole scenes only, as Dask does
        for index in indices:
            yield index, build_scene(job, index)

    run_build(job, 2, execute, progress=True)
    bar = capfd.readouterr().err
    assert "4/4" in bar
    assert "rays/s" not in bar  # no rate is shown rather than a false 0 rays/s
