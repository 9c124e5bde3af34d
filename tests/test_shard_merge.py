"""Sharded builds (--shard i/n) and datagen merge: the merged jobs are the whole dataset.

Shards here run on the local runner (the Dask runner shares the same
orchestration, tested in test_distributed.py), with index shards of 2
scenes so that 4 scenes make 2 index shards and each of 2 jobs owns one.
Every refusal must name the problem in one line, exit 2 and write no root;
the tampered job records and shard files are the cases of issue 12 item 8.
"""
import hashlib
import json
import shutil

import pytest
from test_build_pipeline import OVERRIDES, SEED, SIZE, cli_args, digests

from datagen.cli import main
from datagen.dataset.index import ROOT_NAME, decode_shard
from datagen.dataset.integrity import verify_dataset
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.scene_job import BuildJob
from datagen.pipeline.shard import Shard

SCENES = 4
PER_SHARD = 2
SHARD_0 = "index/scenes-000000000-000000002.shard"
SHARD_1 = "index/scenes-000000002-000000004.shard"


def make_job(out, seed=SEED):
    return BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), seed, scenes_per_shard=PER_SHARD)


def build_shard(out, shard, seed=SEED):
    return build_local(make_job(out, seed), SCENES, workers=1, progress=False, shard=Shard.parse(shard))


def without_job_records(root):
    return {path: digest for path, digest in digests(root).items() if not path.startswith("index/job-")}


def refusal(out, capsys):
    """Run datagen merge on ``out``, expect exit 2 and no root; return the one-line error."""
    assert main(["merge", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error:") and "\n" not in error
    assert not (out / ROOT_NAME).exists()
    return error


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    assert not build_local(make_job(out), SCENES, workers=1, progress=False).failures
    return out


@pytest.fixture(scope="module")
def half(tmp_path_factory):
    """Job 0/2 alone in a folder; tests copy it and add what they need."""
    out = tmp_path_factory.mktemp("half")
    summary = build_shard(out, "0/2")
    assert summary.built == 2 and not summary.failures
    return out


@pytest.fixture(scope="module")
def both(half, tmp_path_factory):
    """Jobs 0/2 and 1/2 in one folder, not merged."""
    out = tmp_path_factory.mktemp("both") / "dataset"
    shutil.copytree(half, out)
    assert not build_shard(out, "1/2").failures
    return out


def test_a_job_builds_whole_index_ranges():
    assert list(Shard.parse("1/3").indices(10, 2)) == [2, 3, 8, 9]
    assert list(Shard.parse(" 0 / 1 ").indices(3, 2)) == [0, 1, 2]
    assert list(Shard.parse("1/2").numbers(5, 2)) == [1]


def test_jobs_merged_equal_the_whole_build(both, whole, tmp_path, capsys):
    out = tmp_path / "merged"
    shutil.copytree(both, out)
    assert not (out / ROOT_NAME).exists()  # a job writes its shards and its record, not the root
    assert sorted(p.name for p in (out / "index").iterdir()) == [
        "job-0-of-2.json", "job-1-of-2.json", SHARD_0.split("/")[1], SHARD_1.split("/")[1]]
    assert main(["merge", str(out)]) == 0
    assert f"merged {SCENES} scenes" in capsys.readouterr().out
    assert without_job_records(out) == digests(whole)  # data files, shard files and root, byte for byte
    assert verify_dataset(out).ok


def test_merge_reads_index_files_not_scene_folders(both, tmp_path, monkeypatch):
    out = tmp_path / "merged"
    shutil.copytree(both, out)
    for folder in out.glob("scene_*"):
        shutil.rmtree(folder)  # merge must not need them (verify reports them missing)
    assert main(["merge", str(out)]) == 0
    report = verify_dataset(out)
    assert not report.ok and "scene_000000/scene.exr: missing" in report.problems


def test_a_job_clears_leftover_temporaries_only_in_its_own_scene_folders(half, tmp_path):
    out = tmp_path / "shared"
    shutil.copytree(half, out)
    (out / "scene_000000" / "scene.json").unlink()  # job 0/2 must rebuild scene 0:
    (out / "index" / "job-0-of-2.json").unlink()  # killed before its record listed its shard
    own = out / "scene_000000" / ".tmp-variant_00.exr.abc.exr"
    own.write_bytes(b"left by a killed writer")
    other = out / "scene_000002" / ".tmp-variant_00.exr.def.exr"  # job 1/2 may be writing it now
    other.parent.mkdir()
    other.write_bytes(b"being written by job 1/2")
    summary = build_shard(out, "0/2")
    assert (summary.built, summary.skipped, summary.temporaries_removed) == (1, 1, 1)
    assert not own.exists() and other.exists()


def test_more_jobs_than_index_shards_is_refused(tmp_path, capsys):
    out = tmp_path / "many"
    argv = cli_args(out, scenes=SCENES) + ["--index-shard-size", str(PER_SHARD), "--shard", "2/3"]
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert "2 index shards" in error and "at most 2 jobs" in error and "\n" not in error
    assert not out.exists()


def test_merge_refuses_a_split_with_another_job_count(both, tmp_path, capsys):
    out = tmp_path / "splits"
    shutil.copytree(both, out)
    record = json.loads((out / "index/job-1-of-2.json").read_text())
    record["job"] = {"index": 1, "count": 3}
    (out / "index/job-1-of-3.json").write_text(json.dumps(record))
    assert "mismatched splits" in refusal(out, capsys)


def test_merge_refuses_a_shard_with_another_seed(half, tmp_path, capsys):
    out, elsewhere = tmp_path / "mixed", tmp_path / "elsewhere"
    shutil.copytree(half, out)
    build_shard(elsewhere, "1/2", seed=SEED + 1)
    shutil.copy(elsewhere / "index/job-1-of-2.json", out / "index")
    error = refusal(out, capsys)
    assert "shard 1/2" in error and "another seed" in error and "mismatched" in error


def test_merge_refuses_a_missing_job_or_one_with_failures(half, tmp_path, capsys, monkeypatch):
    out = tmp_path / "incomplete"
    shutil.copytree(half, out)
    assert "shard 1/2 is missing" in refusal(out, capsys)
    monkeypatch.setenv("DATAGEN_FAULT", "raise:3")
    summary = build_shard(out, "1/2")
    assert set(summary.failures) == {3}
    record = json.loads((out / "index" / "job-1-of-2.json").read_text())
    assert record["failures"][0]["index"] == 3
    assert (out / "index/scenes-000000002-000000004.partial.shard").is_file()
    assert "shard 1/2 has failed scenes (3" in refusal(out, capsys)


def tamper_shard(out, name, change):
    """Edit shard file ``name`` with ``change(header, rows)`` -> (header, rows), keep it self-consistent
    (scene count, row size) and record its new checksum in its job: only merge's content checks can
    catch it."""
    path = out / name
    first, stop = (int(part) for part in path.name.split(".")[0].split("-")[1:])
    header_line, _, _ = path.read_bytes().partition(b"\n")
    header, rows = change(json.loads(header_line), decode_shard(path.read_bytes(), first, stop).rows.copy())
    header.update(scenes=len(rows), row_bytes=rows.dtype.itemsize)
    data = (json.dumps(header, sort_keys=True, separators=(",", ":")) + "\n").encode() + rows.tobytes()
    path.write_bytes(data)
    for record_path in (out / "index").glob("job-*.json"):
        record = json.loads(record_path.read_text())
        for entry in record["shards"]:
            if f"scenes-{entry['first']:09d}-{entry['stop']:09d}.shard" == path.name:
                entry.update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
        record_path.write_text(json.dumps(record))


def set_index_out_of_range(header, rows):
    rows["index"][1] = 7
    return header, rows


def repeat_an_index(header, rows):
    rows["index"][1] = rows["index"][0]
    return header, rows


def drop_a_scene(header, rows):
    return header, rows[:-1]


def set_a_listed_flag(header, rows):
    rows["scene.exr:listed"][0] = 2
    return header, rows


def set_escaping_file_name(header, rows):
    header["files"][header["files"].index("scene.exr")] = "../../../etc/passwd"
    return header, rows


@pytest.mark.parametrize("change, words", [
    (set_index_out_of_range, "outside [0, 2)"),
    (repeat_an_index, "out of order or twice"),
    (drop_a_scene, "does not list every scene"),
    (set_a_listed_flag, "neither 0 nor 1"),
    (set_escaping_file_name, "not a plain file name"),
])
def test_merge_refuses_a_tampered_shard_file(both, tmp_path, capsys, change, words):
    out = tmp_path / "tampered"
    shutil.copytree(both, out)
    tamper_shard(out, SHARD_0, change)
    error = refusal(out, capsys)
    assert words in error and SHARD_0 in error


def test_merge_refuses_a_shard_file_that_does_not_match_its_checksum(both, tmp_path, capsys):
    out = tmp_path / "flipped"
    shutil.copytree(both, out)
    data = bytearray((out / SHARD_1).read_bytes())
    data[len(data) // 2] ^= 0x01
    (out / SHARD_1).write_bytes(bytes(data))
    assert "does not match the sha256" in refusal(out, capsys)
    (out / SHARD_1).unlink()
    assert "cannot be read" in refusal(out, capsys)


@pytest.mark.parametrize("job, words", [({"index": 0, "count": 0}, "n >= 1 jobs"),
                                        ({"index": 2, "count": 2}, "0 <= i < n"),
                                        ({"index": "0", "count": 2}, "0 <= i < n")])
def test_merge_refuses_a_bad_job_split(both, tmp_path, capsys, job, words):
    out = tmp_path / "split"
    shutil.copytree(both, out)
    record = json.loads((out / "index/job-0-of-2.json").read_text())
    record["job"] = job
    (out / "index/job-0-of-2.json").unlink()
    (out / f"index/job-{job['index']}-of-{job['count']}.json").write_text(json.dumps(record))
    assert words in refusal(out, capsys)


def test_merge_refuses_a_job_that_lists_another_range(both, tmp_path, capsys):
    out = tmp_path / "ranges"
    shutil.copytree(both, out)
    record = json.loads((out / "index/job-0-of-2.json").read_text())
    other = json.loads((out / "index/job-1-of-2.json").read_text())
    record["shards"] = other["shards"]  # job 0 claims job 1's range
    (out / "index/job-0-of-2.json").write_text(json.dumps(record))
    assert "does not list exactly its complete index ranges" in refusal(out, capsys)


@pytest.mark.parametrize("spec", ["2/2", "1", "a/b", "0/0"])
def test_bad_shard_is_one_line_error_and_writes_nothing(tmp_path, capsys, spec):
    out = tmp_path / "bad"
    assert main(cli_args(out) + ["--shard", spec]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error: --shard") and "i/n" in error and "\n" not in error
    assert not out.exists()
