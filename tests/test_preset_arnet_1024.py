"""The ``arnet-1024`` preset: large blur for ARNet with 256 px crops; it loads, draws what it says, builds."""
import json

import numpy as np

from datagen.cli import main
from datagen.dataset.levels import largest_crop, level_sizes
from datagen.dataset.targets import adaptive_scale
from datagen.pipeline.recipe import load_recipe, preset_names
from datagen.pipeline.variants import draw_variants

# A frame whose disparity spans [0.05, 0.95]: reach = max|d - d_f| >= 0.45, so K = max|S| / reach
# stays under K_max = 100 and the drawn max|S| is the realised one.
FRAME = np.linspace(0.05, 0.95, 64, dtype=np.float32).reshape(8, 8)


def drawn_scales(recipe, frame=FRAME, seed=0):
    lenses = draw_variants(recipe, frame, np.random.default_rng(seed))
    return np.array([adaptive_scale(lens.signed_defocus(frame).astype(np.float32)) for lens in lenses])


def test_the_preset_is_listed_and_states_its_fields():
    assert "arnet-1024" in preset_names()
    recipe = load_recipe("arnet-1024")
    assert (recipe.scene.size, recipe.lens.blur_parameter, recipe.lens.K.dist) == (1024, "max_blur", "loguniform")
    assert (recipe.lens.K.low, recipe.lens.K.high, recipe.lens.K_max) == (5.0, 40.0, 100.0)
    assert recipe.aperture.blades.value == 0  # circles: ARNet has no aperture input


def test_every_arnet_level_holds_a_256_crop_and_most_variants_are_downscaled():
    recipe = load_recipe("arnet-1024", ["variants=1000"])
    scales = drawn_scales(recipe)
    assert 1.0 <= scales.min() and scales.max() <= 4.0
    assert all(largest_crop(level_sizes("arnet", s, (1024, 1024))[0]["size"]) >= 256 for s in scales)
    # log-uniform max|S| on [5, 40]: P(s > 1) = ln 4 / ln 8 = 2/3, P(s >= 2) = 1/3.
    assert abs(np.mean(scales > 1.0) - 2 / 3) < 0.04 and abs(np.mean(scales >= 2.0) - 1 / 3) < 0.04
    # The default at 512 px cannot serve ARNet a 256 px crop from its variants at s > 2.
    default = drawn_scales(load_recipe("default", ["variants=1000"]))
    served = [largest_crop(level_sizes("arnet", s, (512, 512))[0]["size"]) >= 256 for s in default]
    assert 0.7 < np.mean(served) < 0.95


def test_a_tiny_build_with_the_preset_works(tmp_path):
    out = tmp_path / "data"
    # Small size and a cheap fixed ray budget; the preset's lens draws as they are.
    assert main(["build", "--scenes", "1", "--out", str(out), "--recipe", "arnet-1024", "--size", "64",
                 "--workers", "1", "--no-progress", "--set", "variants=2", "--set", "scene.n_foregrounds=3",
                 "--set", "render.target_db=0", "--set", "render.quality=0.01", "--set", "corruption.count=1"]) == 0
    assert json.loads((out / "dataset.json").read_text())["recipe"]["name"] == "arnet-1024"
    sidecar = json.loads((out / "scene_000000" / "scene.json").read_text())
    for variant in sidecar["variants"]:
        assert 1.0 <= variant["arnet_scale"] <= 4.0 and variant["max_abs_defocus"] <= 40.0 + 1e-4
        assert variant["lens"]["K"] <= 100.0
