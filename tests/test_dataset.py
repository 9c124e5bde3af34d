"""The NumPy loader: documented keys, shapes and dtypes; targets consistent with the stored data."""
import numpy as np
import pytest

from datagen.dataset import targets
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.scene_job import BuildJob
from datagen.dataset import SAMPLE_KEYS, BokehDataset
from renderers.scatter import scatter_render
from renderers.scene import Aperture

SIZE = 64
# K = 40 with d_f at the far end: max |S| > 10 px (s > 1) in every variant.
OVERRIDES = ["variants=2", "scene.n_foregrounds=3", "lens.K=40.0", "lens.K_max=40.0",
             "lens.focus_disparity=0.0", "lens.focus_range=\"absolute\"", "render.quality=0.25",
             "corruption.count=2"]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    out = tmp_path_factory.mktemp("loader")
    job = BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), seed=3)
    assert not build_local(job, 2, workers=1, progress=False).failures
    return out


def test_length_keys_shapes_and_dtypes(dataset_root):
    ds = BokehDataset(dataset_root)
    assert len(ds) == 4
    sample = ds[3]
    assert tuple(sample) == SAMPLE_KEYS
    assert (sample["scene_index"], sample["variant"]) == (1, 1)
    for key in ("aif_linear", "image", "bokeh_linear", "bokeh", "classical"):
        assert sample[key].shape == (SIZE, SIZE, 3) and sample[key].dtype == np.float32, key
    for key in ("disparity", "coverage", "defocus", "defocus_dilated", "error_map", "bokeh_noise"):
        assert sample[key].shape == (SIZE, SIZE) and sample[key].dtype == np.float32, key
    assert sample["disparity_corrupted"].shape == (2, SIZE, SIZE)
    assert sample["layer_id"].dtype == np.uint32
    for key in SAMPLE_KEYS:
        value = sample[key]
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            assert np.all(np.isfinite(value)), key
    with pytest.raises(IndexError):
        ds[4]


def test_stored_channels_follow_the_conventions(dataset_root):
    sample = BokehDataset(dataset_root, with_targets=False)[0]
    lens = sample["lens"]
    np.testing.assert_allclose(sample["defocus"], lens["K"] * (sample["disparity"] - lens["focus_disparity"]),
                               atol=1e-5)
    # image = what an 8-bit camera gives: aif_linear ** (1 / gamma) clipped to [0, 1], in steps of 1/255.
    expected = np.rint(np.clip(sample["aif_linear"] ** (1 / sample["gamma"]), 0, 1) * 255) / 255
    assert np.abs(sample["image"] - expected).max() <= 1 / 255 + 1e-6
    assert np.mean(sample["image"] == expected.astype(np.float32)) > 0.999  # float rounding at .5 aside
    np.testing.assert_array_equal(np.rint(sample["image"] * 255) / np.float32(255), sample["image"])
    # Alg. 2 runs on that input, as at inference (not on the HDR all-in-focus).
    classical, _ = scatter_render(sample["image"], sample["defocus"], sample["gamma"],
                                  Aperture(sample["aperture_blades"], sample["aperture_rotation"]))
    np.testing.assert_allclose(sample["classical"], classical, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(sample["bokeh"], sample["bokeh_linear"] ** (1 / sample["gamma"]),
                               rtol=2e-3, atol=1e-3)
    # Dilated defocus is the largest S reaching a pixel: never below S itself.
    assert np.all(sample["defocus_dilated"] >= sample["defocus"] - 1e-5)
    assert 0 <= sample["error_map"].min() and sample["error_map"].max() <= 1


def test_targets_are_the_documented_derivation(dataset_root):
    sample = BokehDataset(dataset_root)[1]
    arnet = sample["arnet"]
    assert arnet["scale"] == pytest.approx(max(np.abs(sample["defocus"]).max() / 10, 1))
    assert arnet["scale"] > 1
    assert np.abs(arnet["defocus"]).max() <= 10 + 1e-4
    size = targets.arnet_size(sample["defocus"].shape, arnet["scale"])
    assert size == (int(SIZE / arnet["scale"]),) * 2
    np.testing.assert_allclose(arnet["bokeh"], targets.resize_bilinear(sample["bokeh"], size))
    steps = sample["iunet"]
    assert len(steps) == int(np.log2(arnet["scale"])) + 1
    assert steps[-1]["bokeh"].shape == (SIZE, SIZE, 3)
    np.testing.assert_array_equal(steps[-1]["bokeh"], sample["bokeh"])
    np.testing.assert_array_equal(steps[-1]["image"], sample["image"])


def test_read_opens_only_the_files_that_hold_the_keys(dataset_root, monkeypatch):
    from pathlib import Path

    import datagen.dataset.loader as loader

    opened, real = [], loader.read_exr
    monkeypatch.setattr(loader, "read_exr", lambda path: opened.append(Path(path).name) or real(path))
    ds = BokehDataset(dataset_root)
    sample = ds.read(1, ["bokeh", "defocus"])
    assert opened == ["variant_01.exr"]
    assert tuple(sample) == (*loader.INFO_KEYS, "bokeh", "defocus")
    np.testing.assert_array_equal(sample["bokeh"], ds[1]["bokeh"])
    opened.clear()
    assert set(ds.read(1, ["coverage"])) == {*loader.INFO_KEYS, "coverage"}
    assert opened == ["variant_01.exr", "scene.exr"]  # the lens lives in the variant's header
    with pytest.raises(KeyError, match="unknown sample keys"):
        ds.read(0, ["bokeh", "nonsense"])
