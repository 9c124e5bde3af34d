"""The sharded index: written as ranges complete, identical after kill + resume, read O(shard).

Small index shards (1 or 2 scenes) make a 3-scene build write several shard
files, so resume, partial shards, --shard/--sample verification and
one-shard reads are exercised on real builds. Older datasets are made from a
real build by restating their writers: one manifest.json (dataset format
version 1) and JSON Lines shards (index version 1); they must load, verify
and migrate to the same index a build writes now. Resume is O(shard): the
sidecar reads of a rerun are counted, on real builds and on synthetic ones
(an ``execute`` that returns records without rendering).
"""
import functools
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest
from test_build_pipeline import OVERRIDES, SEED, SIZE, cli_args, digests

from datagen.cli import main
from datagen.dataset.index import (IDENTITY_NAME, INDEX_FOLDER, LEGACY_MANIFEST_NAME, ROOT_NAME,
                                   IndexFileError, decode_shard, dumps, encode_shard, open_index, read_entry,
                                   read_shard_bytes)
from datagen.dataset.index_json_lines import decode_json_lines_shard, encode_json_lines_shard
from datagen.dataset.integrity import verify_dataset
from datagen.dataset.layout import scene_dir
from datagen.dataset.loader import BokehDataset
from datagen.pipeline import output, runner
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.runner import run_build
from datagen.pipeline.scene_job import BuildJob
from datagen.pipeline.shard import Shard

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


def shard_name(first, stop, partial=False):
    return f"scenes-{first:09d}-{stop:09d}{'.partial' if partial else ''}.shard"


def synthetic_records(first, stop, skip=None):
    """Records of [first, stop) (less the multiples of ``skip``); odd scenes list one file more."""
    return [{"index": i, "dir": f"scene_{i:06d}",
             "files": {"a.exr": {"sha256": f"{i:064x}", "bytes": i},
                       **({"b.json": {"sha256": f"{i + 1:064x}", "bytes": 7}} if i % 2 else {})}}
            for i in range(first, stop) if skip is None or i % skip]


def test_shard_files_round_trip_and_one_row_is_read_at_its_place(tmp_path):
    records = synthetic_records(300, 900, skip=7)
    data = encode_shard(300, 900, records[::-1])
    table = decode_shard(data, 300, 900)
    assert table.indices == [record["index"] for record in records] and not table.covers_range
    assert [table.entry(p) for p in range(len(records))] == records
    assert table.file_count == sum(len(record["files"]) for record in records)
    header, _, rows = data.partition(b"\n")
    assert json.loads(header)["row_bytes"] == 8 + 2 * (1 + 8 + 32) and len(rows) == len(records) * 90
    path = tmp_path / "partial.shard"
    path.write_bytes(data)
    for scene in (300, 301, 307, 308, 898, 899):  # listed or not, first and last
        assert read_entry(path, 300, 900, scene) == next((r for r in records if r["index"] == scene), None)
    whole = synthetic_records(0, 600)
    (tmp_path / "whole.shard").write_bytes(encode_shard(0, 600, whole))
    assert decode_shard(encode_shard(0, 600, whole), 0, 600).covers_range
    assert read_entry(tmp_path / "whole.shard", 0, 600, 421) == whole[421]
    with pytest.raises(IndexFileError, match="covers"):
        decode_shard(data, 0, 600)


def test_the_json_lines_shards_of_index_version_1_still_decode():
    records = synthetic_records(300, 900, skip=7)
    table = decode_json_lines_shard(encode_json_lines_shard(300, 900, records), 300, 900)
    assert [table.entry(p) for p in range(len(records))] == records
    with pytest.raises(IndexFileError, match="not scene_NNNNNN"):
        decode_json_lines_shard(encode_json_lines_shard(300, 900, [{**records[0], "dir": "../../etc"}]), 300, 900)


def flip_row_field(data, position, field, value):
    """``data`` with row ``position``'s ``field`` (a name of the row dtype) set to ``value``."""
    table = decode_shard(data, *[json.loads(data.partition(b"\n")[0])[key] for key in ("first", "stop")])
    rows = table.rows.copy()
    rows[field][position] = value
    return data.partition(b"\n")[0] + b"\n" + rows.tobytes()


@pytest.mark.parametrize("damage, words", [
    (lambda d: d[:-1], "truncated or extended"),
    (lambda d: d + b"\0", "truncated or extended"),
    (lambda d: flip_row_field(d, 3, "a.exr:listed", 2), "neither 0 nor 1"),
    (lambda d: flip_row_field(d, 3, "a.exr:bytes", -1), "not a non-negative integer"),
    (lambda d: flip_row_field(d, 3, "index", 302), "out of order or twice"),
    (lambda d: flip_row_field(d, 3, "index", 10 ** 6), "outside [300, 900)"),
    (lambda d: d.replace(b'"a.exr"', b'"../a"', 1), "not a plain file name"),
    (lambda d: d.replace(b'"version":2', b'"version":3', 1), "not a version-2"),
])
def test_a_damaged_shard_is_refused(damage, words):
    data = encode_shard(300, 900, synthetic_records(300, 900, skip=7))
    with pytest.raises(IndexFileError, match=re.escape(words)):
        decode_shard(damage(data), 300, 900)


def test_a_build_writes_one_shard_file_per_range_and_a_small_root(per_scene):
    names = sorted(p.name for p in (per_scene / INDEX_FOLDER).iterdir())
    assert names == [shard_name(i, i + 1) for i in range(SCENES)]
    root = json.loads((per_scene / ROOT_NAME).read_text())
    assert root["counts"] == {"scenes": 3, "scenes_requested": 3, "variants_per_scene": 2, "files": 12,
                              "shards": 3, "failures": 0}
    assert json.loads((per_scene / IDENTITY_NAME).read_text())["index"] == {"scenes_per_shard": 1}
    assert verify_dataset(per_scene).ok


def test_kill_after_a_shard_completed_then_resume_gives_identical_bytes(per_scene, tmp_path):
    out = tmp_path / "killed"
    first_shard = out / INDEX_FOLDER / shard_name(0, 1)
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
    partial = out / INDEX_FOLDER / shard_name(0, 2, partial=True)
    assert partial.is_file() and (out / INDEX_FOLDER / shard_name(2, 3)).is_file()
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
        (out / INDEX_FOLDER / shard_name(number, number + 1)).unlink()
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
    shard = out / INDEX_FOLDER / shard_name(1, 2)
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01
    shard.write_bytes(bytes(data))
    assert main(["verify", str(out)]) == 1
    assert f"{shard_name(1, 2)}: does not match the sha256" in capsys.readouterr().out
    shard.unlink()
    assert main(["verify", str(out)]) == 1
    assert f"{shard_name(1, 2)}: cannot be read" in capsys.readouterr().out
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


def make_index_version_1(source, out):
    """Copy ``source`` and give it index version 1: JSON Lines shard files named ``.json`` and a root
    of version 1 recording them (what bokeh-datagen wrote before the binary shards)."""
    shutil.copytree(source, out)
    index = open_index(out)
    root = json.loads((out / ROOT_NAME).read_text())
    for entry, info in zip(root["shards"], index.shards):
        table = index.table(info)
        data = encode_json_lines_shard(info.first, info.stop, [table.entry(p) for p in range(len(table.indices))])
        (out / info.file).unlink()
        name = info.file.replace(".shard", ".json")
        (out / name).write_bytes(data)
        entry.update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
    root["version"] = 1
    (out / ROOT_NAME).write_text(dumps(root))
    return out


def test_an_index_of_version_1_loads_verifies_resumes_and_migrates(per_scene, tmp_path, capsys):
    out = make_index_version_1(per_scene, tmp_path / "v1index")
    assert sorted(p.name for p in (out / INDEX_FOLDER).iterdir()) == [
        shard_name(i, i + 1).replace(".shard", ".json") for i in range(SCENES)]
    dataset, reference = BokehDataset(out, with_targets=False), BokehDataset(per_scene, with_targets=False)
    assert len(dataset) == len(reference) and (dataset[3]["bokeh"] == reference[3]["bokeh"]).all()
    assert verify_dataset(out).ok
    assert main(["inspect", str(out), "--scene", "1"]) == 0
    assert "scene_000001" in capsys.readouterr().out
    resumed = tmp_path / "resumed"
    shutil.copytree(out, resumed)
    assert main(cli_args(resumed) + ["--index-shard-size", "1"]) == 0  # a resume rewrites it: this version
    assert digests(resumed) == digests(per_scene)
    assert main(["migrate-index", str(out)]) == 0
    assert "migrated 3 scenes" in capsys.readouterr().out
    assert digests(out) == digests(per_scene)  # the shards and root a build writes now, .json files gone
    assert verify_dataset(out).ok
    assert main(["migrate-index", str(out)]) == 2
    assert "nothing to migrate" in one_line_error(capsys)


def test_a_damaged_row_is_one_line_from_inspect_and_a_problem_for_verify(per_scene, tmp_path, capsys):
    out = tmp_path / "row"
    shutil.copytree(per_scene, out)
    shard = out / INDEX_FOLDER / shard_name(1, 2)
    shard.write_bytes(flip_row_field(shard.read_bytes(), 0, "scene.exr:listed", 2))
    assert main(["inspect", str(out), "--scene", "1"]) == 2
    assert "neither 0 nor 1" in one_line_error(capsys)
    assert main(["verify", str(out), "--index-only"]) == 1
    assert f"{shard_name(1, 2)}: does not match the sha256" in capsys.readouterr().out


# -- resume is O(shard) -------------------------------------------------------------------

def count_sidecar_reads(monkeypatch) -> list:
    """The scene indices whose sidecar the runner reads from now on (``stored_record`` calls)."""
    reads = []
    real = runner.stored_record

    def counted(out, index, checksums=True):
        reads.append(index)
        return real(out, index, checksums)
    monkeypatch.setattr(runner, "stored_record", counted)
    return reads


def synthetic_execute(job, indices, fault, progress=None, stop_after=None):
    """An ``execute`` that builds nothing: the record of a one-file scene per index (no files on disk),
    raising KeyboardInterrupt after ``stop_after`` scenes, as a killed build stops."""
    for count, index in enumerate(indices):
        if count == stop_after:
            raise KeyboardInterrupt
        digest = hashlib.sha256(str(index).encode()).hexdigest()
        yield index, {"index": index, "dir": scene_dir(index), "timings": {}, "skipped": False,
                      "files": {"scene.json": {"sha256": digest, "bytes": 100 + index}}}


def test_a_resume_reads_no_sidecar_of_a_recorded_complete_shard(tmp_path, monkeypatch):
    for scenes in (20, 40):  # twice the complete shards: the same sidecar reads
        out = tmp_path / f"synthetic-{scenes}"
        assert run_build(make_job(out, 5), scenes, synthetic_execute, progress=False).built == scenes
        index_files = digests(out / INDEX_FOLDER), (out / ROOT_NAME).read_bytes()
        reads = count_sidecar_reads(monkeypatch)
        summary = run_build(make_job(out, 5), scenes, synthetic_execute, progress=False)
        assert (summary.built, summary.skipped, reads) == (0, scenes, [])
        (out / INDEX_FOLDER / shard_name(10, 15)).unlink()  # lost: only its range's scenes are checked
        summary = run_build(make_job(out, 5), scenes, synthetic_execute, progress=False)
        assert (summary.built, summary.skipped, reads) == (5, scenes - 5, list(range(10, 15)))
        assert (digests(out / INDEX_FOLDER), (out / ROOT_NAME).read_bytes()) == index_files
        reads.clear()
        assert run_build(make_job(out, 5), scenes, synthetic_execute, progress=False, rescan=True).skipped == 0
        assert reads == list(range(scenes))  # --rescan: every sidecar (none exist here: all rebuilt)


@pytest.mark.parametrize("shard, unrecorded", [(None, list(range(10, 40))),
                                               (Shard(0, 2), [*range(20, 25), *range(30, 35)])])
def test_a_killed_build_resumes_from_the_shards_its_root_or_job_record_lists(tmp_path, monkeypatch, shard,
                                                                            unrecorded):
    monkeypatch.setattr(output, "ROOT_INTERVAL_S", 0.0)  # the root (or job record) after every shard
    out, whole = tmp_path / "killed", tmp_path / "whole"
    run_build(make_job(whole, 5), 40, synthetic_execute, shard=shard, progress=False)
    with pytest.raises(KeyboardInterrupt):  # after 12 scenes: two shards of 5 complete
        run_build(make_job(out, 5), 40, functools.partial(synthetic_execute, stop_after=12), shard=shard,
                  progress=False)
    reads = count_sidecar_reads(monkeypatch)
    summary = run_build(make_job(out, 5), 40, synthetic_execute, shard=shard, progress=False)
    assert reads == unrecorded and summary.skipped == 10
    assert digests(out / INDEX_FOLDER) == digests(whole / INDEX_FOLDER)


def test_a_resume_of_a_real_build_reads_no_sidecar(per_scene, tmp_path, monkeypatch, capsys):
    out = tmp_path / "again"
    shutil.copytree(per_scene, out)
    reads = count_sidecar_reads(monkeypatch)
    assert main(cli_args(out) + ["--index-shard-size", "1"]) == 0
    assert reads == [] and "0 built, 3 already complete" in capsys.readouterr().out
    assert digests(out) == digests(per_scene)


def test_a_shard_file_is_read_only_within_the_manifest_bytes_limit(per_scene, monkeypatch):
    index = open_index(per_scene)
    info = index.shards[0]
    assert read_shard_bytes(per_scene, info)
    monkeypatch.setenv("DATAGEN_MAX_MANIFEST_BYTES", str(info.bytes - 1))
    with pytest.raises(IndexFileError, match="over the limit .* DATAGEN_MAX_MANIFEST_BYTES"):
        read_shard_bytes(per_scene, info)
