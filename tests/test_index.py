"""The sharded index: written as ranges complete, identical after kill + resume, read O(shard).

Small index shards (1 or 2 scenes) make a 3-scene build write several shard
files, so resume, partial shards, --shard/--sample verification and
one-shard reads are exercised on real builds. A version-1 dataset (one
manifest.json) is made from a real build by restating the old writer, and
must load, verify and migrate to the same index a build writes now.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from test_build_pipeline import OVERRIDES, SEED, SIZE, cli_args, digests

from datagen.cli import main
from datagen.dataset.index import (IDENTITY_NAME, INDEX_FOLDER, LEGACY_MANIFEST_NAME, ROOT_NAME,
                                   IndexFileError, decode_shard, encode_shard, open_index)
from datagen.dataset.integrity import verify_dataset
from datagen.dataset.loader import BokehDataset
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.scene_job import BuildJob

SCENES = 3


def make_job(out, per_shard=None):
    return BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), SEED, scenes_per_shard=per_shard)


def build(out, per_shard=None):
    return build_local(make_job(out, per_shard), SCENES, workers=1, progress=False)


@pytest.fixture(scope="module")
def per_scene(tmp_path_factory):
    """3 scenes, one index shard per scene."""
    out = tmp_path_factory.mktemp("per_scene")
    assert not build(out, 1).failures
    return out


@pytest.fixture(scope="module")
def default_layout(tmp_path_factory):
    """3 scenes in one index shard of the default size."""
    out = tmp_path_factory.mktemp("default_layout")
    assert not build(out).failures
    return out


def one_line_error(capsys):
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error:") and "\n" not in error
    return error


def test_shard_files_round_trip_any_record_shape():
    records = [{"index": i, "dir": f"scene_{i:06d}",
                "files": {"a.exr": {"sha256": f"{i:064x}", "bytes": i}, **({"b.json": {"bytes": 7}} if i % 2 else {})}}
               for i in range(300, 900) if i % 7]
    table = decode_shard(encode_shard(300, 900, records[::-1]), 300, 900)
    assert table.indices == [record["index"] for record in records]
    assert [table.entry(p) for p in range(len(records))] == records
    assert table.file_count == sum(len(record["files"]) for record in records)
    with pytest.raises(IndexFileError, match="covers"):
        decode_shard(encode_shard(300, 900, records), 0, 600)


def test_a_build_writes_one_shard_file_per_range_and_a_small_root(per_scene):
    names = sorted(p.name for p in (per_scene / INDEX_FOLDER).iterdir())
    assert names == [f"scenes-00000000{i}-00000000{i + 1}.json" for i in range(SCENES)]
    root = json.loads((per_scene / ROOT_NAME).read_text())
    assert root["counts"] == {"scenes": 3, "scenes_requested": 3, "variants_per_scene": 2, "files": 12,
                              "shards": 3, "failures": 0}
    assert json.loads((per_scene / IDENTITY_NAME).read_text())["index"] == {"scenes_per_shard": 1}
    assert verify_dataset(per_scene).ok


def test_kill_after_a_shard_completed_then_resume_gives_identical_bytes(per_scene, tmp_path):
    out = tmp_path / "killed"
    first_shard = out / INDEX_FOLDER / "scenes-000000000-000000001.json"
    command = [sys.executable, "-m", "datagen", *cli_args(out), "--index-shard-size", "1"]
    process = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    while process.poll() is None and not first_shard.exists():
        time.sleep(0.002)
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert first_shard.exists() and not (out / "scene_000002" / "scene.json").exists(), \
        "the kill must land after scene 0's shard and before the last scene"
    written = first_shard.read_bytes()
    assert main(cli_args(out) + ["--index-shard-size", "1"]) == 0
    assert first_shard.read_bytes() == written  # written once, never rewritten
    assert digests(out) == digests(per_scene)
    assert verify_dataset(out).ok


def test_a_failed_scene_leaves_a_partial_shard_that_a_rerun_replaces(tmp_path, monkeypatch):
    out, whole = tmp_path / "failing", tmp_path / "whole"
    assert not build(whole, 2).failures
    monkeypatch.setenv("DATAGEN_FAULT", "raise:1")
    summary = build(out, 2)
    assert set(summary.failures) == {1}
    partial = out / INDEX_FOLDER / "scenes-000000000-000000002.partial.json"
    assert partial.is_file() and (out / INDEX_FOLDER / "scenes-000000002-000000003.json").is_file()
    dataset = BokehDataset(out)
    assert len(dataset) == 2 * 2 and [dataset.locate(i)[0] for i in (0, 2)] == ["scene_000000", "scene_000002"]
    report = verify_dataset(out)
    assert not report.ok and any("scene_000001: missing, the build failed" in line for line in report.problems)
    monkeypatch.delenv("DATAGEN_FAULT")
    assert not build(out, 2).failures
    assert not partial.exists()
    assert digests(out) == digests(whole)


def test_another_index_shard_size_on_resume_is_refused(per_scene, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(per_scene, out)
    assert main(cli_args(out) + ["--index-shard-size", "2"]) == 2
    assert "--index-shard-size 1" in one_line_error(capsys)
    assert main(cli_args(out)) == 0  # left out: the dataset's own size


def test_the_loader_reads_only_the_root_for_complete_shards(per_scene, tmp_path):
    out = tmp_path / "rootonly"
    shutil.copytree(per_scene, out)
    reference = BokehDataset(per_scene, with_targets=False)[5]
    shutil.rmtree(out / INDEX_FOLDER)
    dataset = BokehDataset(out, with_targets=False)
    assert len(dataset) == SCENES * 2 and dataset.locate(5) == ("scene_000002", 1)
    sample = dataset[5]
    assert sample["scene_index"] == 2 and (sample["bokeh"] == reference["bokeh"]).all()


def test_inspect_of_one_scene_reads_only_its_shard(per_scene, tmp_path, capsys):
    out = tmp_path / "oneshard"
    shutil.copytree(per_scene, out)
    for number in (0, 1):
        (out / INDEX_FOLDER / f"scenes-00000000{number}-00000000{number + 1}.json").unlink()
    assert main(["inspect", str(out), "--scene", "2"]) == 0
    assert "scene_000002" in capsys.readouterr().out
    assert main(["inspect", str(out), "--scene", "7"]) == 2
    assert "scene 7 is not in the index" in one_line_error(capsys)
    assert main(["inspect", str(out), "--scene", "1"]) == 2
    assert "cannot be read" in one_line_error(capsys)


def test_verify_one_shard_a_sample_or_the_index_only(per_scene, tmp_path, capsys):
    out = tmp_path / "damaged"
    shutil.copytree(per_scene, out)
    victim = out / "scene_000002" / "variant_01.exr"
    victim.write_bytes(victim.read_bytes()[:100])
    assert main(["verify", str(out), "--shard", "0"]) == 0
    assert "index shard 0, scenes 0-0" in capsys.readouterr().out
    assert main(["verify", str(out), "--shard", "2"]) == 1
    assert "scene_000002/variant_01.exr: truncated" in capsys.readouterr().out
    assert main(["verify", str(out), "--sample", "3"]) == 1
    assert "3 scenes sampled" in capsys.readouterr().out
    assert main(["verify", str(out), "--index-only"]) == 0
    capsys.readouterr()
    assert main(["verify", str(out), "--shard", "3"]) == 2
    assert "index shards 0 to 2" in one_line_error(capsys)


def test_verify_reports_a_damaged_or_missing_shard_file(per_scene, tmp_path, capsys):
    out = tmp_path / "shardfile"
    shutil.copytree(per_scene, out)
    shard = out / INDEX_FOLDER / "scenes-000000001-000000002.json"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01
    shard.write_bytes(bytes(data))
    assert main(["verify", str(out)]) == 1
    assert "scenes-000000001-000000002.json: does not match the sha256" in capsys.readouterr().out
    shard.unlink()
    assert main(["verify", str(out)]) == 1
    assert "scenes-000000001-000000002.json: cannot be read" in capsys.readouterr().out
    assert main(cli_args(out) + ["--index-shard-size", "1"]) == 0  # a plain rerun rewrites it
    assert digests(out) == digests(per_scene)


def test_verify_does_not_follow_a_symbolic_link_out_of_the_dataset(per_scene, tmp_path, capsys):
    out, outside = tmp_path / "linked", tmp_path / "outside"
    shutil.copytree(per_scene, out)
    shutil.move(out / "scene_000001", outside)
    (out / "scene_000001").symlink_to(outside)
    assert main(["verify", str(out)]) == 1
    assert "scene_000001/scene.exr: points outside the dataset" in capsys.readouterr().out


def make_version_1(source, out):
    """Copy ``source`` and give it the version-1 layout: the old writer's manifest.json, no index,
    a dataset.json without the index layout (what bokeh-datagen wrote before the sharded index)."""
    shutil.copytree(source, out)
    index = open_index(out)
    records = [index.entry(index.scene_at(position)) for position in range(index.scenes)]
    files = {f"{record['dir']}/{name}": entry for record in records for name, entry in record["files"].items()}
    document = {**index.identity,
                "counts": {"scenes": len(records), "variants_per_scene": index.variants_per_scene,
                           "files": len(files)},
                "scenes": [{"index": record["index"], "dir": record["dir"]} for record in records],
                "files": files}
    (out / LEGACY_MANIFEST_NAME).write_text(json.dumps(document, indent=1, sort_keys=True) + "\n")
    identity = json.loads((out / IDENTITY_NAME).read_text())
    del identity["index"]
    (out / IDENTITY_NAME).write_text(json.dumps(identity, indent=1, sort_keys=True) + "\n")
    (out / ROOT_NAME).unlink()
    shutil.rmtree(out / INDEX_FOLDER)
    return out


def test_a_version_1_dataset_loads_verifies_and_migrates_to_the_index_a_build_writes(
        default_layout, tmp_path, capsys):
    out = make_version_1(default_layout, tmp_path / "v1")
    dataset, reference = BokehDataset(out, with_targets=False), BokehDataset(default_layout, with_targets=False)
    assert len(dataset) == len(reference)
    assert (dataset[3]["bokeh"] == reference[3]["bokeh"]).all()
    assert verify_dataset(out).ok
    victim = out / "scene_000001" / "scene.exr"
    saved = victim.read_bytes()
    victim.unlink()
    assert main(["verify", str(out)]) == 1
    assert "scene_000001/scene.exr: missing" in capsys.readouterr().out
    victim.write_bytes(saved)
    assert main(["migrate-index", str(out)]) == 0
    assert "migrated 3 scenes" in capsys.readouterr().out
    assert not (out / LEGACY_MANIFEST_NAME).exists()
    def without_identity(root):
        return {path: digest for path, digest in digests(root).items() if path != IDENTITY_NAME}
    assert without_identity(out) == without_identity(default_layout)
    assert verify_dataset(out).ok
    assert main(["migrate-index", str(out)]) == 2
    assert "nothing to migrate" in one_line_error(capsys)
    assert main(cli_args(out)) == 0  # a migrated dataset resumes (nothing to build)


@pytest.mark.parametrize("edit, words", [
    (lambda m: m["scenes"][0].update(dir="../../etc"), "not scene_NNNNNN"),
    (lambda m: m["files"].update({"../../etc/passwd": {"sha256": "0" * 64, "bytes": 1}}), "not a file of a listed scene"),
    (lambda m: m["files"].update({"scene_000000/../../x": m["files"].pop("scene_000000/scene.exr")}),
     "not a plain file name"),
])
def test_a_version_1_manifest_naming_files_outside_the_dataset_is_refused(default_layout, tmp_path,
                                                                          capsys, edit, words):
    out = make_version_1(default_layout, tmp_path / "v1")
    manifest = json.loads((out / LEGACY_MANIFEST_NAME).read_text())
    edit(manifest)
    (out / LEGACY_MANIFEST_NAME).write_text(json.dumps(manifest))
    assert main(["verify", str(out)]) == 2
    assert words in one_line_error(capsys)
    with pytest.raises(Exception, match="corrupt"):
        BokehDataset(out)
