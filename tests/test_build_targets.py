"""ARNet / IUNet target derivation against closed forms."""
import math

import numpy as np
import pytest

from datagen.dataset import targets


@pytest.mark.parametrize("max_blur, scale, ratios", [
    (4.0, 1.0, []), (10.0, 1.0, []), (25.0, 2.5, [0.8, 1.0]), (40.0, 4.0, [0.5, 1.0]),
    (50.0, 5.0, [0.4, 0.8, 1.0]),
])
def test_adaptive_scale_and_pyramid_ratios(max_blur, scale, ratios):
    defocus = np.zeros((8, 8), np.float32)
    defocus[3, 4] = -max_blur
    assert targets.adaptive_scale(defocus) == pytest.approx(scale)
    assert targets.iunet_ratios(scale) == pytest.approx(ratios)
    if scale > 1 and not math.log2(scale).is_integer():
        assert len(ratios) == math.floor(math.log2(scale)) + 1


def test_colour_is_area_averaged_in_linear_light_then_displayed():
    rng = np.random.default_rng(0)
    linear = rng.uniform(0, 4, (8, 8, 3)).astype(np.float32)
    gamma = 2.5
    down = targets.colour_at(linear, gamma, (4, 4))
    block_mean = linear.reshape(4, 2, 4, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(down, block_mean ** (1 / gamma), rtol=1e-5)


def test_defocus_scales_with_resolution():
    defocus = np.full((40, 40), 24.0, np.float32)
    np.testing.assert_allclose(targets.defocus_at(defocus, 0.5, (20, 20)), 12.0)


def test_arnet_sample_never_exceeds_ten_pixels_of_blur():
    y, x = np.mgrid[0:64, 0:64]
    defocus = (30.0 * (x / 63.0) - 5.0).astype(np.float32)  # -5 .. 25 px
    linear = np.ones((64, 64, 3), np.float32)
    sample = targets.arnet_targets(linear, linear, defocus, np.zeros((64, 64), np.float32), 2.0)
    assert sample["scale"] == pytest.approx(2.5)
    assert sample["image"].shape == (26, 26, 3)  # round(64 / 2.5)
    assert np.abs(sample["defocus"]).max() <= targets.ARNET_MAX_BLUR + 1e-4


def test_iunet_steps_pair_each_target_with_the_gt_at_half_its_resolution():
    defocus = np.full((64, 64), 40.0, np.float32)  # s = 4
    dilated = defocus.copy()
    dilated[:, :32] = 2.0  # trusted half
    linear = np.random.default_rng(1).uniform(0, 1, (64, 64, 3)).astype(np.float32)
    steps = targets.iunet_targets(linear, linear, defocus, dilated, 2.2)
    assert [step["ratio"] for step in steps] == [0.5, 1.0]
    for step in steps:
        height = round(64 * step["ratio"])
        assert step["image"].shape == step["bokeh"].shape == (height, height, 3)
        assert step["bokeh_coarse"].shape == (height // 2, height // 2, 3)
        np.testing.assert_allclose(step["defocus"], 40.0 * step["ratio"], rtol=1e-6)
        mask = step["fusion_mask"]
        assert 0 <= mask.min() and mask.max() <= 1
        assert mask[:, 0].mean() > 0.99 and mask[:, -1].mean() < 0.01  # trusted where |S_dil| < 10
    # The fine target of step 1 is the coarse input of step 2.
    np.testing.assert_allclose(steps[1]["bokeh_coarse"], steps[0]["bokeh"], rtol=1e-6)
