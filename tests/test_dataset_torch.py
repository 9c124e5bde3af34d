"""The torch wrapper yields ready ARNet / IUNet tuples (skipped without the [torch] extra)."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from datagen.pipeline.local import build_local  # noqa: E402
from datagen.pipeline.recipe import load_recipe  # noqa: E402
from datagen.pipeline.scene_job import BuildJob  # noqa: E402
from datagen.dataset.torch_loader import BokehTrainingSet  # noqa: E402

OVERRIDES = ["variants=2", "scene.n_foregrounds=3", "lens.K=24.0", "lens.K_max=24.0",
             "lens.focus_disparity=0.0", "lens.focus_range=\"absolute\"", "render.quality=0.2",
             "corruption.count=1"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = tmp_path_factory.mktemp("torch")
    job = BuildJob(str(out), load_recipe("default", OVERRIDES, size=64), seed=5)
    assert not build_local(job, 1, workers=1, progress=False).failures
    return out


def test_arnet_tuples_batch_with_normalised_inputs(root):
    torch.manual_seed(0)
    loader = torch.utils.data.DataLoader(BokehTrainingSet(root, "arnet", crop=16), batch_size=2)
    image, defocus, gamma, bokeh, error_map = next(iter(loader))
    assert image.shape == bokeh.shape == (2, 3, 16, 16)
    assert defocus.shape == error_map.shape == (2, 1, 16, 16)
    assert gamma.shape == (2, 1) and torch.all((gamma >= 0) & (gamma <= 1))
    assert defocus.abs().max() <= 1.0 + 1e-5  # ARNet sees at most 10 px, in units of 10 px


def test_iunet_tuples_have_the_coarse_gt_upsampled_to_the_step(root):
    torch.manual_seed(1)
    dataset = BokehTrainingSet(root, "iunet", crop=16, corrupt_probability=1.0)
    assert len(dataset) == 2  # every variant has IUNet steps (at least the final one)
    image, defocus, coarse, gamma, bokeh, mask = dataset[0]
    assert image.shape == bokeh.shape == coarse.shape == (3, 16, 16)
    assert defocus.abs().max() <= 1.0 and mask.min() >= 0 and mask.max() <= 1
    assert np.isfinite(coarse.numpy()).all()
