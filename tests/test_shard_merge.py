"""Sharded builds (--shard i/n) and datagen merge: the merged shards are the whole dataset.

Shards here run on the local runner (the Dask runner shares the same
orchestration, tested in test_distributed.py). Every refusal must name the
problem in one line and write no manifest.
"""
import json
import shutil

import pytest
from test_build_pipeline import OVERRIDES, SEED, SIZE, cli_args, digests

from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.scene_job import BuildJob
from datagen.pipeline.shard import Shard
from datagen.dataset.integrity import verify_dataset
from datagen.cli import main

SCENES = 4


def build_shard(out, shard, seed=SEED):
    job = BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), seed)
    return build_local(job, SCENES, workers=1, progress=False, shard=Shard.parse(shard))


def without_shard_manifests(root):
    return {path: digest for path, digest in digests(root).items() if not path.startswith("shards/")}


def refusal(out, capsys):
    """Run datagen merge on ``out``, expect exit 2 and no manifest; return the one-line error."""
    assert main(["merge", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error:") and "\n" not in error
    assert not (out / "manifest.json").exists()
    return error


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    job = BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), SEED)
    assert not build_local(job, SCENES, workers=1, progress=False).failures
    return out


@pytest.fixture(scope="module")
def half(tmp_path_factory):
    """Shard 0/2 alone in a folder; tests copy it and add what they need."""
    out = tmp_path_factory.mktemp("half")
    summary = build_shard(out, "0/2")
    assert summary.built == 2 and not summary.failures
    return out


def test_shard_selects_index_mod_n():
    assert Shard.parse("1/3").indices(10) == [1, 4, 7]
    assert Shard.parse(" 0 / 1 ").indices(3) == [0, 1, 2]


def test_shards_merged_equal_the_whole_build(half, whole, tmp_path, capsys):
    out = tmp_path / "merged"
    shutil.copytree(half, out)
    assert main(cli_args(out, scenes=SCENES) + ["--shard", "1/2"]) == 0
    assert not (out / "manifest.json").exists()  # a shard writes only its shard manifest
    assert sorted(p.name for p in (out / "shards").iterdir()) == ["shard-0-of-2.json", "shard-1-of-2.json"]
    assert main(["merge", str(out)]) == 0
    assert f"merged {SCENES} scenes" in capsys.readouterr().out
    assert without_shard_manifests(out) == digests(whole)
    assert verify_dataset(out).ok


def test_a_shard_clears_leftover_temporaries_only_in_its_own_scene_folders(half, tmp_path):
    out = tmp_path / "shared"
    shutil.copytree(half, out)
    (out / "scene_000000" / "scene.json").unlink()  # shard 0/2 must rebuild scene 0
    own = out / "scene_000000" / ".tmp-variant_00.exr.abc.exr"
    own.write_bytes(b"left by a killed writer")
    other = out / "scene_000001" / ".tmp-variant_00.exr.def.exr"  # shard 1/2 may be writing it now
    other.parent.mkdir()
    other.write_bytes(b"being written by shard 1/2")
    summary = build_shard(out, "0/2")
    assert (summary.built, summary.skipped, summary.temporaries_removed) == (1, 1, 1)
    assert not own.exists() and other.exists()


def test_merge_refuses_overlapping_shards(half, tmp_path, capsys):
    out = tmp_path / "overlap"
    shutil.copytree(half, out)
    build_shard(out, "0/3")  # scenes 0, 3: scene 0 is also in shard 0/2
    error = refusal(out, capsys)
    assert "scene 0" in error and "overlap" in error


def test_merge_refuses_a_split_with_another_shard_count(half, tmp_path, capsys):
    out = tmp_path / "splits"
    shutil.copytree(half, out)
    build_shard(out, "1/3")  # scene 1: no overlap with 0/2 = {0, 2}, but another split
    assert "mismatched splits" in refusal(out, capsys)


def test_merge_refuses_a_shard_with_another_seed(half, tmp_path, capsys):
    out, elsewhere = tmp_path / "mixed", tmp_path / "elsewhere"
    shutil.copytree(half, out)
    build_shard(elsewhere, "1/2", seed=SEED + 1)
    shutil.copytree(elsewhere / "shards", out / "shards", dirs_exist_ok=True)
    error = refusal(out, capsys)
    assert "shard 1/2" in error and "another seed" in error and "mismatched" in error


def test_merge_refuses_a_missing_shard_or_one_with_failures(half, tmp_path, capsys, monkeypatch):
    out = tmp_path / "incomplete"
    shutil.copytree(half, out)
    assert "shard 1/2 is missing" in refusal(out, capsys)
    monkeypatch.setenv("DATAGEN_FAULT", "raise:3")
    summary = build_shard(out, "1/2")
    assert set(summary.failures) == {3}
    shard_manifest = json.loads((out / "shards" / "shard-1-of-2.json").read_text())
    assert shard_manifest["failures"][0]["index"] == 3
    assert "shard 1/2 has failed scenes (3" in refusal(out, capsys)


def test_merge_refuses_a_listed_scene_whose_folder_is_absent(half, tmp_path, capsys):
    out = tmp_path / "uncopied"
    shutil.copytree(half, out)
    build_shard(out, "1/2")
    shutil.rmtree(out / "scene_000003")
    assert "scene 3" in refusal(out, capsys)


@pytest.mark.parametrize("spec", ["2/2", "1", "a/b", "0/0"])
def test_bad_shard_is_one_line_error_and_writes_nothing(tmp_path, capsys, spec):
    out = tmp_path / "bad"
    assert main(cli_args(out) + ["--shard", spec]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error: --shard") and "i/n" in error and "\n" not in error
    assert not out.exists()
