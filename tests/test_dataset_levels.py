"""Levels computed alone (one ARNet level, one IUNet step) are exactly the targets module's."""
import numpy as np
import pytest

from conftest import MIXED_BLUR, build_dataset
from datagen.dataset import targets
from datagen.dataset.levels import INPUTS, compute_level, level_sizes
from datagen.dataset.loader import BokehDataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return BokehDataset(build_dataset(tmp_path_factory.mktemp("levels"), MIXED_BLUR, scenes=1, size=64))


@pytest.mark.parametrize("variant", [0, 1])
def test_every_level_equals_the_full_derivation(dataset, variant):
    full = dataset[variant]
    sample = dataset.read(variant, {*INPUTS["arnet"], *INPUTS["iunet"], "disparity_corrupted"})
    scale = full["arnet"]["scale"]
    shape = sample["defocus"].shape
    arnet = compute_level(sample, "arnet", 0)
    for name in ("image", "defocus", "bokeh", "error_map"):
        np.testing.assert_array_equal(arnet[name], full["arnet"][name], err_msg=name)
    assert len(level_sizes("iunet", scale, shape)) == len(full["iunet"])
    for level, (step, sizes) in enumerate(zip(full["iunet"], level_sizes("iunet", scale, shape))):
        alone = compute_level(sample, "iunet", level)
        for name in ("image", "defocus", "bokeh", "fusion_mask"):
            np.testing.assert_array_equal(alone[name], step[name], err_msg=f"step {level} {name}")
        # The coarse input comes upsampled to the step's level (demo.py's bilinear upsample).
        np.testing.assert_array_equal(alone["bokeh_coarse"],
                                      targets.resize_bilinear(step["bokeh_coarse"], sizes["size"]))
        assert alone["image"].shape[:2] == tuple(sizes["size"]) and sizes["ratio"] == step["ratio"]
    assert tuple(level_sizes("arnet", scale, shape)[0]["size"]) == arnet["image"].shape[:2]


def test_corrupted_defocus_is_resampled_like_the_defocus(dataset):
    sample = dataset.read(1, {*INPUTS["arnet"], "disparity_corrupted", "disparity"})
    lens = sample["lens"]
    level = compute_level(sample, "arnet", 0)
    assert level["defocus_corrupted"].shape == (2, *level["defocus"].shape)
    # With the true disparity in place of a copy, the resampled map is the level's defocus.
    sample["disparity_corrupted"] = sample["disparity"][None]
    same = compute_level(sample, "arnet", 0)["defocus_corrupted"][0]
    np.testing.assert_allclose(same, level["defocus"], atol=1e-4 * lens["K"])
    assert targets.adaptive_scale(sample["defocus"]) > 4
