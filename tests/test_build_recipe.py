"""Recipes, variant drawing and disparity corruption: closed forms and refusals."""
import dataclasses

import numpy as np
import pytest

from datagen.pipeline.corrupt import corrupt_disparity, draw_corruptions
from datagen.pipeline.recipe import load_recipe, preset_names, recipe_from_dict
from datagen.pipeline.variants import draw_variants
from datagen.errors import UserError


def test_presets_load_and_round_trip():
    assert {"default", "paper-fig3", "blb-like"} <= set(preset_names())
    for name in preset_names():
        recipe = load_recipe(name)
        assert recipe_from_dict(recipe.to_dict()) == recipe


def test_overrides_reach_nested_fields_and_size_flag():
    recipe = load_recipe("default", ["lens.K.high=40", "lens.K_max=40", "variants=3",
                                     'aperture.blades={dist="constant", value=6}'], size=96)
    assert (recipe.lens.K.high, recipe.variants, recipe.scene.size) == (40.0, 3, 96)
    assert recipe.aperture.blades.value == 6


@pytest.mark.parametrize("override, field", [
    ("lens.K.low=-1", "lens.K"), ("lens.gamma=0", "lens.gamma"), ("variants=0", "variants"),
    ("scene.size=0", "scene.size"), ("lens.focus_disparity.high=1.5", "lens.focus_disparity"),
    ("lens.K.dist=\"normal\"", "lens.K.dist"), ("render.quality=0", "render.quality"),
    ("aperture.blades=2", "aperture.blades"), ("scene.sampler.foo=1", "scene.sampler.foo"),
    ("lens.K.high=70", "lens.K"),  # above K_max = 60: outside the sampler's margin
    ("render.quality=1e12", "render.quality"), ("render.target_db=200", "render.target_db"),
])
def test_bad_fields_name_the_field(override, field):
    with pytest.raises(UserError, match=field.replace(".", r"\.")):
        load_recipe("default", [override])


def test_a_recipe_file_is_read_on_top_of_the_default_preset(tmp_path):
    """One source of defaults: an empty recipe is the default preset, field by field."""
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    default, read = load_recipe("default"), load_recipe(str(empty))
    assert read.name == "empty"
    for field in dataclasses.fields(default):
        if field.name != "name":
            assert getattr(read, field.name) == getattr(default, field.name), field.name
    partial = tmp_path / "two.toml"
    partial.write_text("variants = 2\n[lens]\nK = 6.0\n")
    two = load_recipe(str(partial))
    assert (two.variants, two.lens.K.dist, two.lens.K.value) == (2, "constant", 6.0)
    assert (two.lens.K_max, two.lens.gamma, two.render) == (default.lens.K_max, default.lens.gamma, default.render)


def test_a_stored_recipe_missing_a_field_is_refused():
    document = load_recipe("default").to_dict()
    del document["lens"]["K_max"]
    with pytest.raises(UserError, match=r"lens\.K_max is missing"):
        recipe_from_dict(document)


def test_unknown_preset_lists_the_presets():
    with pytest.raises(UserError, match="paper-fig3"):
        load_recipe("no-such-recipe")


def test_paper_fig3_variants_are_the_figure_settings():
    recipe = load_recipe("paper-fig3")
    lenses = draw_variants(recipe, np.linspace(0, 1, 64, dtype=np.float32).reshape(8, 8),
                           np.random.default_rng(0))
    assert [(lens.K, lens.gamma, lens.focus_disparity) for lens in lenses] == [(12, 2, 0.05), (12, 2, 1.0)]


def test_blb_like_max_blur_and_evenly_spaced_focal_planes():
    recipe = load_recipe("blb-like")
    disparity = np.linspace(0.2, 0.9, 100, dtype=np.float32).reshape(10, 10)
    lenses = draw_variants(recipe, disparity, np.random.default_rng(3))
    focus = np.array([lens.focus_disparity for lens in lenses])
    np.testing.assert_allclose(focus, np.linspace(0.2, 0.9, 10), atol=1e-6)
    for lens in lenses:
        max_blur = np.abs(lens.signed_defocus(disparity)).max()
        assert lens.K <= recipe.lens.K_max
        if lens.K < recipe.lens.K_max:  # capped only when the focal plane sits mid-range
            assert min(abs(max_blur - level) for level in (10, 20, 30, 40, 50)) < 1e-4


def test_default_variant_draws_stay_in_their_ranges():
    """The default draws the frame's largest blur, log-uniform in [2, 40] px, with K = max|S| / reach."""
    recipe = load_recipe("default", ["variants=400"])
    disparity = np.linspace(0.1, 0.9, 16, dtype=np.float32).reshape(4, 4)
    lenses = draw_variants(recipe, disparity, np.random.default_rng(1))
    blur = np.array([np.abs(lens.signed_defocus(disparity)).max() for lens in lenses])
    reach = np.array([max(0.9 - lens.focus_disparity, lens.focus_disparity - 0.1) for lens in lenses])
    K = np.array([lens.K for lens in lenses])
    assert np.all(K <= recipe.lens.K_max) and 2.0 - 1e-4 <= blur.min() and blur.max() <= 40.0 + 1e-4
    free = K < recipe.lens.K_max  # K below its cap: the drawn max|S| is the frame's
    np.testing.assert_allclose(K[free] * reach[free], blur[free], rtol=1e-5)
    assert np.all(blur[~free] <= 60.0 * reach[~free] + 1e-4)
    assert 0.4 < np.mean(blur > 10.0) < 0.55  # log-uniform on [2, 40]: ln 4 / ln 20 = 0.46, less where capped
    assert all(0.1 - 1e-6 <= lens.focus_disparity <= 0.9 + 1e-6 for lens in lenses)
    assert {lens.aperture.blades for lens in lenses} == {0}  # circles: BokehMe's networks take no aperture


def test_corruptions_move_disparity_the_documented_way():
    disparity = np.full((32, 32), 0.2, np.float32)
    disparity[12:20, 12:20] = 0.9  # a near square
    dilated = corrupt_disparity(disparity, "dilate", 2)
    eroded = corrupt_disparity(disparity, "erode", 2)
    blurred = corrupt_disparity(disparity, "blur", 2.0)
    assert np.count_nonzero(dilated > 0.5) > 64 > np.count_nonzero(eroded > 0.5)
    assert np.all(dilated >= disparity) and np.all(eroded <= disparity)
    assert 0.2 - 1e-6 <= blurred.min() and blurred.max() <= 0.9 + 1e-6
    assert abs(blurred.mean() - disparity.mean()) < 1e-3  # replicated borders, far from the square
    drawn = draw_corruptions(disparity, load_recipe("default", ["corruption.count=5"]).corruption,
                             np.random.default_rng(0))
    assert len(drawn) == 5 and all(set(p) in ({"kind", "sigma"}, {"kind", "radius"}) for _, p in drawn)


def test_the_default_recipe_renders_to_the_library_default_target():
    from renderers.raytrace import DEFAULT_QUALITY, DEFAULT_TARGET_DB, RayBudget
    render = load_recipe("default").render
    budget = render.budget(seed=5)
    assert render.target_db == DEFAULT_TARGET_DB == RayBudget().target_db == budget.target_db
    assert render.quality == DEFAULT_QUALITY == budget.pilot_quality == RayBudget().pilot_quality
    assert render.pixel_error == budget.pixel_error == RayBudget().pixel_error
    # target_db = 0 is the fixed budget of render.quality.
    assert load_recipe("default", ["render.target_db=0"]).render.budget(seed=5).target_db is None
