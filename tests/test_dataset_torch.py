"""The torch items: documented shapes, crop safety over a whole DataLoader epoch, the split, corruption."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import MIXED_BLUR, build_dataset, items_under_one_seed  # noqa: E402
from datagen.dataset.corruption import corrupt_disparity  # noqa: E402
from datagen.dataset.loader import BokehDataset  # noqa: E402
from datagen.dataset.torch_loader import BokehTrainingSet, corrupt_window, in_split  # noqa: E402
from datagen.errors import UserError  # noqa: E402
from datagen.pipeline.pack import pack_dataset  # noqa: E402
from renderers.scene import Lens  # noqa: E402

SIZE = 256


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """256 px scenes mixing s = 1 and s > 4, unpacked and (a copy) packed."""
    root = build_dataset(tmp_path_factory.mktemp("mixed"), MIXED_BLUR, scenes=2, size=SIZE)
    scales = [info["scale"] for info in BokehTrainingSet(root, "arnet", crop=2).infos]
    assert min(scales) == 1.0 and max(scales) > 4.0
    return root


@pytest.fixture(scope="module")
def packed(mixed, tmp_path_factory):
    import shutil
    copy = tmp_path_factory.mktemp("packed") / "dataset"
    shutil.copytree(mixed, copy)
    pack_dataset(copy)
    return copy


@pytest.mark.parametrize("network", ["arnet", "iunet"])
@pytest.mark.parametrize("which", ["mixed", "packed"])
def test_a_whole_epoch_at_crop_256_never_raises(network, which, request):
    """Crop 256 on 256 px scenes: ARNet's levels of the s > 4 variants (~50 px) and IUNet's
    steps before the last cannot hold it and are left out at index time; every remaining item
    (s = 1 and s > 4 alike) loads, through two worker processes."""
    root = request.getfixturevalue(which)
    dataset = BokehTrainingSet(root, network, crop=256, corrupt_probability=0.5)
    assert dataset.packed == (which == "packed")
    assert dataset.dropped >= 2 and len(dataset) >= 2
    torch.manual_seed(0)
    loader = torch.utils.data.DataLoader(dataset, batch_size=2, num_workers=2)
    seen = 0
    for batch in loader:
        seen += len(batch[0])
        image, defocus, gamma, bokeh = (batch[0], batch[1], batch[3 if network == "iunet" else 2],
                                        batch[4 if network == "iunet" else 3])
        assert image.shape[1:] == bokeh.shape[1:] == (3, 256, 256) and defocus.shape[1:] == (1, 256, 256)
        assert gamma.shape[1:] == (1, 1, 1)
        assert all(torch.isfinite(tensor).all() for tensor in batch)
    assert seen == len(dataset)


def test_arnet_items_have_the_documented_shapes_and_ranges(mixed):
    torch.manual_seed(0)
    loader = torch.utils.data.DataLoader(BokehTrainingSet(mixed, "arnet", crop=32), batch_size=2)
    image, defocus, gamma, bokeh, error_map = next(iter(loader))
    assert image.shape == bokeh.shape == (2, 3, 32, 32)
    assert defocus.shape == error_map.shape == (2, 1, 32, 32)
    assert gamma.shape == (2, 1, 1, 1) and torch.all((gamma >= 0) & (gamma <= 1))
    assert (image * gamma).shape == image.shape  # broadcasts as ARNet's gamma plane needs
    assert defocus.abs().max() <= 1.0 + 1e-5  # ARNet sees at most 10 px, in units of 10 px
    assert 0 <= error_map.min() and error_map.max() <= 1


def test_iunet_items_pair_the_upsampled_coarse_ground_truth_with_the_same_window(mixed):
    dataset = BokehTrainingSet(mixed, "iunet", crop=64, aperture=True)
    torch.manual_seed(3)
    image, defocus, coarse, gamma, bokeh, mask, aperture = dataset[len(dataset) - 1]
    assert image.shape == bokeh.shape == coarse.shape == (3, 64, 64)
    assert defocus.abs().max() <= 1.0 and 0 <= mask.min() and mask.max() <= 1
    assert gamma.shape == (1, 1, 1) and aperture.shape == (2, 1, 1)
    assert torch.equal(aperture[:, 0, 0], torch.tensor([0.0, 0.0]))  # the default recipe: circles
    # The coarse input is the same region at a lower resolution: close to the target, not equal.
    assert 0 < (coarse - bokeh).abs().mean() < 0.05


def test_each_iunet_step_is_its_own_item(mixed):
    dataset = BokehTrainingSet(mixed, "iunet", crop=2)
    expected = sum(len(info["levels"]["iunet"]) for info in dataset.infos)
    assert len(dataset) == expected and dataset.dropped == 0
    assert len({level for _, level in dataset.items}) >= 3  # s > 4: three steps


def test_an_impossible_crop_is_refused_with_the_largest_that_fits(mixed):
    with pytest.raises(UserError, match=f"largest that fits is {SIZE} px"):
        BokehTrainingSet(mixed, "arnet", crop=SIZE + 2)


def test_split_is_by_scene_index_and_disjoint():
    scenes = range(100)
    train = {n for n in scenes if in_split(n, "train", 10)}
    validation = {n for n in scenes if in_split(n, "validation", 10)}
    assert validation == set(range(9, 100, 10)) and not train & validation and train | validation == set(scenes)


def test_split_selects_scenes_of_the_dataset(mixed):
    every = 2  # scenes 0 and 1: scene 1 validates
    train = BokehTrainingSet(mixed, "arnet", crop=2, split="train", validation_every=every)
    validation = BokehTrainingSet(mixed, "arnet", crop=2, split="validation", validation_every=every)
    assert {train.infos[s]["scene_index"] for s, _ in train.items} == {0}
    assert {validation.infos[s]["scene_index"] for s, _ in validation.items} == {1}


def test_stored_corruption_is_the_signed_defocus_of_a_stored_copy(mixed):
    dataset = BokehTrainingSet(mixed, "arnet", crop=SIZE, corrupt_probability=1.0, corruption="stored")
    sample, _ = dataset.items[0]  # an s = 1 variant: the level is full resolution
    data = BokehDataset(mixed).read(sample, ["disparity_corrupted", "defocus"])
    lens = data["lens"]
    candidates = [Lens(lens["K"], lens["focus_disparity"]).signed_defocus(d) / 10
                  for d in data["disparity_corrupted"]]
    torch.manual_seed(0)
    _, defocus, *_ = dataset[0]
    assert min(np.abs(defocus[0].numpy() - c).max() for c in candidates) < 1e-5
    assert np.abs(defocus[0].numpy() - data["defocus"] / 10).max() > 1e-3


@pytest.mark.parametrize("params", [{"kind": "blur", "sigma": 2.7}, {"kind": "blur", "sigma": 0.4},
                                    {"kind": "dilate", "radius": 3}, {"kind": "erode", "radius": 2},
                                    {"kind": "dilate", "radius": 0}])
def test_corrupting_a_window_equals_corrupting_the_whole_level(params):
    level = np.random.default_rng(0).random((70, 90)).astype(np.float32)
    whole = corrupt_disparity(level, params["kind"], params.get("sigma", params.get("radius")))
    for top, left, size in ((0, 0, 16), (30, 40, 24), (70 - 20, 90 - 20, 20), (0, 90 - 32, 32)):
        window = (slice(top, top + size), slice(left, left + size))
        np.testing.assert_allclose(corrupt_window(lambda r, c: level[r, c], *window, params), whole[window],
                                   atol=1e-6)


@pytest.mark.parametrize("which", ["mixed", "packed"])
def test_random_corruption_changes_the_input_defocus_only(which, request):
    root = request.getfixturevalue(which)
    # ARNet's s = 1 levels, whole: its defocus is never clamped and the crop holds every depth
    # edge of the scene, so every corruption (blur, dilation, erosion by >= 1 px) shows.
    corrupted = BokehTrainingSet(root, "arnet", crop=SIZE, corrupt_probability=1.0, corruption="random")
    clean = BokehTrainingSet(root, "arnet", crop=SIZE, corrupt_probability=0.0)
    changed = tried = 0
    for item, reference in items_under_one_seed(corrupted, clean, range(6)):
        assert torch.equal(item[0], reference[0])
        for got, want in zip(item[2:], reference[2:]):
            assert torch.equal(got, want)  # targets and gamma are never corrupted
        tried += 1
        changed += bool((item[1] - reference[1]).abs().max() > 1e-3)
    assert changed == tried >= 12
