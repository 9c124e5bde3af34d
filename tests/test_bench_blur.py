"""``datagen bench blur``: a smoke test on a tiny size, and its figures checked against a real build."""
import argparse
import json

import numpy as np
import pytest

from datagen.bench import blur
from datagen.cli import main
from datagen.errors import UserError

# A cheap recipe for the build the bench is checked against (the bench traces no rays; the build does).
TINY_RECIPE = """variants = 3
[scene]
n_foregrounds = 4
[lens]
K = { dist = "loguniform", low = 2.0, high = 12.0 }
K_max = 12.0
[render]
target_db = 0.0
quality = 0.05
[corruption]
count = 1
"""


def bench_args(**changes):
    parser = argparse.ArgumentParser()
    blur.add_arguments(parser)
    args = parser.parse_args([])
    for name, value in changes.items():
        setattr(args, name, value)
    return args


def test_bench_blur_writes_its_section_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["bench", "blur", "--variants", "4", "--size", "48", "--recipes", "default", "polygon", "arnet-1024"]
    assert main(args) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:blur -->" in text and "### Which crop sizes each preset serves" in text
    assert "| `arnet-1024` | 48 | arnet |" in text and "(scenes of `default`)" in text
    docs = tmp_path / "docs"
    assert main([*args, "--docs", str(docs)]) == 0
    assert "<!-- bench:blur -->" in (docs / "benchmarks.md").read_text()


def test_the_bench_draws_what_a_build_records(tmp_path):
    """max|S| and s of every variant equal the sidecars of a real build of the same recipe and seed."""
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(TINY_RECIPE)
    out = tmp_path / "data"
    assert main(["build", "--scenes", "2", "--out", str(out), "--size", "40", "--recipe", str(recipe),
                 "--seed", "3", "--workers", "1", "--no-progress"]) == 0
    recorded = [variant for index in range(2)
                for variant in json.loads((out / f"scene_{index:06d}" / "scene.json").read_text())["variants"]]
    result = blur.measure(bench_args(variants=5, recipes=[str(recipe)], size=40, seed=3))
    (drawn,) = result.presets
    assert (drawn.scenes, len(drawn.scale)) == (2, 6)
    assert drawn.max_abs_defocus.tolist() == [v["max_abs_defocus"] for v in recorded]
    assert drawn.scale.tolist() == [v["arnet_scale"] for v in recorded]


def test_crop_shares_follow_the_loaders_rule():
    """At 512 px: s = 2.5 gives ARNet a 204 px level (holds 192, not 256); IUNet 204 -> 409 -> 512."""
    preset = blur.PresetBlur("x", 512, 1, 2, "K = 1", np.array([25.0, 5.0]), np.array([2.5, 1.0]), 0.0, 0.0, None)
    assert preset.arnet_level().tolist() == [204, 512]
    assert preset.iunet_passes().tolist() == [2, 1]
    assert (preset.served("arnet", 192), preset.served("arnet", 256)) == (1.0, 0.5)
    # IUNet items: (409, 512) for s = 2.5 and (512,) for s = 1; a 410 px crop fits 2 of the 3.
    assert preset.served("iunet", 410) == pytest.approx(2 / 3)


@pytest.mark.parametrize("changes", [{"variants": 0}, {"crops": [255]}])
def test_bad_arguments_are_refused(changes):
    with pytest.raises(UserError):
        blur.measure(bench_args(recipes=["default"], size=32, **changes))
