"""examples/train_smoke.py learns: both small networks' validation loss falls on unseen scenes."""
import importlib.util
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from conftest import build_dataset  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train_smoke.py"
# d_f = 0 and K >= 12: every variant has s > 1, so IUNet has items in both splits.
OVERRIDES = ["variants=3", "scene.n_foregrounds=4", "render.quality=0.05", "corruption.count=1",
             'lens.K={dist="uniform", low=12.0, high=24.0}', "lens.focus_disparity=0.0",
             'lens.focus_range="absolute"']


def _example():
    spec = importlib.util.spec_from_file_location("train_smoke", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_smoke_training_lowers_the_validation_loss(tmp_path):
    root = build_dataset(tmp_path / "data", OVERRIDES, scenes=4, size=64)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        results = _example().train(root, steps=60, crop=24, batch_size=8, validation_every=4, log=lambda _: None)
    finally:
        torch.set_num_threads(threads)
    for network, losses in results.items():
        # An untrained network scores ~0.3-0.5 (L1 on display values); a working loop halves it in 60 steps.
        assert losses["after"] < 0.5 * losses["before"], (network, losses)
