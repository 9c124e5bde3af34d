"""End to end: datagen build / verify / inspect on tiny datasets.

Determinism is checked as bytes: the same seed and recipe must give identical
data files and sidecars whatever the worker count, and after SIGKILLs at
random moments plus a rerun. Only the per-scene timings.json may differ.
"""
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from datagen.dataset.layout import TIMINGS_NAME
from datagen.pipeline.local import build_local
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.scene_job import BuildJob, camera_input
from datagen.dataset.integrity import verify_dataset
from datagen.cli import main
from datagen.io.exr import read_exr

# Small and cheap: 48 px, few layers, little blur, low ray density.
OVERRIDES = ["variants=2", "scene.n_foregrounds=4", "lens.K.low=2.0", "lens.K.high=8.0",
             "lens.K_max=8.0", "render.quality=0.5", "corruption.count=2"]
SIZE = 48
SEED = 7
SCENES = 3


def cli_args(out, scenes=SCENES, workers=1, seed=SEED, extra=()):
    args = ["build", "--scenes", str(scenes), "--out", str(out), "--seed", str(seed),
            "--size", str(SIZE), "--workers", str(workers), "--no-progress"]
    for item in list(OVERRIDES) + list(extra):
        args += ["--set", item]
    return args


def digests(root: Path) -> dict:
    """sha256 of every file except the timings, keyed by relative path."""
    return {str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(root.rglob("*")) if path.is_file() and path.name != TIMINGS_NAME}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    job = BuildJob(str(out), load_recipe("default", OVERRIDES, size=SIZE), SEED)
    summary = build_local(job, SCENES, workers=1, progress=False)
    assert summary.built == SCENES and not summary.failures
    return out


def test_build_writes_complete_verifiable_dataset(reference):
    report = verify_dataset(reference)
    assert report.ok, report.problems
    assert report.scenes == SCENES
    names = sorted(p.name for p in (reference / "scene_000000").iterdir())
    assert names == ["scene.exr", "scene.json", "timings.json", "variant_00.exr", "variant_01.exr"]


def test_no_nan_or_inf_and_documented_pixel_types(reference):
    for path in sorted(reference.rglob("*.exr")):
        channels, _ = read_exr(path)
        for name, array in channels.items():
            assert np.all(np.isfinite(array.astype(np.float64))), (path, name)
    scene, _ = read_exr(reference / "scene_000000" / "scene.exr")
    variant, attributes = read_exr(reference / "scene_000000" / "variant_00.exr")
    assert scene["aif_linear"].dtype == np.float16 and scene["disparity"].dtype == np.float32
    assert scene["layer_id"].dtype == np.uint32
    assert variant["bokeh_linear"].dtype == np.float16 and variant["defocus"].dtype == np.float32
    assert variant["defocus_dilated"].dtype == np.float32
    # The stored defocus is S = K (d - d_f) of the stored disparity and lens.
    expected = attributes["K"] * (scene["disparity"] - attributes["focus_disparity"])
    np.testing.assert_allclose(variant["defocus"], expected, rtol=1e-5, atol=1e-5)


def test_rerun_skips_complete_scenes_and_rebuilds_a_scene_without_sidecar(reference, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    (copy / "scene_000001" / "scene.json").unlink()
    (copy / "index.json").unlink()  # killed before the root listed the scenes' index shard
    (copy / "scene_000001" / ".tmp-variant_00.exr.abc.exr").write_bytes(b"partial")
    job = BuildJob(str(copy), load_recipe("default", OVERRIDES, size=SIZE), SEED)
    summary = build_local(job, SCENES, workers=1, progress=False)
    assert (summary.built, summary.skipped, summary.temporaries_removed) == (1, 2, 1)
    assert digests(copy) == digests(reference)


def file_count(root: Path) -> int:
    return sum(1 for path in root.rglob("*") if path.is_file()) if root.exists() else 0


def run_and_watch(command, out, kill_at_files=None):
    """Run a build in its own process group, to its end or until a SIGKILL.

    With ``kill_at_files``, SIGKILL the whole group as soon as the output
    folder holds that many files (temporaries included). Progress, not a
    clock, picks the moment, so the kill lands mid-build however loaded or
    idle the machine is.
    """
    process = subprocess.Popen(command, start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while process.poll() is None:
        if kill_at_files is not None and file_count(out) >= kill_at_files:
            os.killpg(process.pid, signal.SIGKILL)
            break
        time.sleep(0.002)
    process.wait()
    if kill_at_files is None:
        assert process.returncode == 0, process.stderr.read().decode()
    process.stderr.close()


def test_two_workers_and_sigkill_at_random_moments_give_identical_bytes(reference, tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "datagen", *cli_args(out, workers=2)]
    run_and_watch(command, out)
    assert digests(out) == digests(reference)  # two worker processes, same bytes as one
    shutil.rmtree(out)
    # Kill points before the last scene's files: each build is cut while scenes remain.
    files_per_scene = file_count(reference / "scene_000000")
    last_kill_point = file_count(reference) - files_per_scene - 1
    kill_points = sorted(np.random.default_rng().choice(np.arange(1, last_kill_point), 3, replace=False))
    for kill_point in kill_points:
        run_and_watch(command, out, kill_at_files=kill_point)
        assert not (out / "index.json").exists(), f"kill at {kill_point} files landed after the end"
    run_and_watch(command, out)
    assert digests(out) == digests(reference), f"kill points {kill_points}"
    assert verify_dataset(out).ok
    assert not list(out.rglob(".tmp-*"))


def test_other_seed_or_recipe_in_existing_folder_is_refused(reference, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    before = digests(copy)
    assert main(cli_args(copy, seed=SEED + 1)) == 2
    assert "seed 7" in capsys.readouterr().err
    assert main(cli_args(copy, extra=["lens.K.high=6.0"])) == 2
    assert "lens.K.high" in capsys.readouterr().err
    assert digests(copy) == before


@pytest.mark.parametrize("args, field", [
    (["--set", "lens.K.low=-1"], "lens.K"), (["--set", "lens.gamma=0"], "lens.gamma"),
    (["--set", "variants=0"], "variants"), (["--size", "0"], "scene.size"),
    (["--set", "lens.colour=3"], "lens.colour"), (["--scenes", "0"], "--scenes"),
])
def test_bad_input_is_one_line_naming_the_field_and_leaves_nothing(tmp_path, capsys, args, field):
    out = tmp_path / "bad"
    argv = ["build", "--scenes", "1", "--out", str(out), *args]
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error:") and field in error and "\n" not in error
    assert not out.exists()


@pytest.mark.parametrize("damage, word", [("truncate", "truncated"), ("flip", "corrupt"),
                                          ("delete", "missing")])
def test_verify_reports_damaged_files(reference, tmp_path, capsys, damage, word):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    victim = copy / "scene_000002" / "variant_01.exr"
    data = bytearray(victim.read_bytes())
    if damage == "truncate":
        victim.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "flip":
        data[len(data) // 2] ^= 0xFF
        victim.write_bytes(bytes(data))
    else:
        victim.unlink()
    assert main(["verify", str(copy)]) == 1
    output = capsys.readouterr().out
    assert f"scene_000002/variant_01.exr: {word}" in output and "FAILED" in output


def test_verify_without_index_is_a_user_error(tmp_path, capsys):
    assert main(["verify", str(tmp_path)]) == 2
    assert "index.json not found" in capsys.readouterr().err


def test_inspect_prints_channel_table_and_plan_and_writes_sheet(reference, tmp_path, capsys):
    sheet = tmp_path / "sheet.png"
    assert main(["inspect", str(reference), "--scene", "1", "--sheet", str(sheet)]) == 0
    output = capsys.readouterr().out
    for expected in ("scene_000001", "aif_linear (RGB)", "HALF", "FLOAT", "UINT", "NaN",
                     "defocus_dilated", "plan:", "K "):
        assert expected in output
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_hdr_above_half_range_is_clamped_never_inf(tmp_path):
    # Highlights of 1e5-1e6 linear exceed HALF's 65504: stored clamped, counted in the sidecar.
    hot = OVERRIDES + ["variants=1", "scene.sampler.highlight_probability=1.0",
                       "scene.sampler.highlight_intensity=[1e5, 1e6]"]
    job = BuildJob(str(tmp_path), load_recipe("default", hot, size=32), SEED)
    assert not build_local(job, 1, workers=1, progress=False).failures
    scene, _ = read_exr(tmp_path / "scene_000000" / "scene.exr")
    variant, _ = read_exr(tmp_path / "scene_000000" / "variant_00.exr")
    sidecar = json.loads((tmp_path / "scene_000000" / "scene.json").read_text())
    assert sidecar["aif_clamped_values"] > 0
    assert float(scene["aif_linear"].max()) == 65504.0
    for array in (scene["aif_linear"], variant["bokeh_linear"], variant["bokeh"], variant["classical"]):
        assert np.all(np.isfinite(array)) and array.max() <= 65504.0


def test_verify_reports_a_scene_the_build_failed(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DATAGEN_FAULT", "raise:1")  # datagen.pipeline.faults test hook
    out = tmp_path / "failed"
    assert main(cli_args(out, scenes=2)) == 1
    monkeypatch.delenv("DATAGEN_FAULT")
    capsys.readouterr()
    assert main(["verify", str(out)]) == 1
    assert "scene_000001: missing, the build failed" in capsys.readouterr().out


# -- a rerun repairs damaged files --------------------------------------------------------

def damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif how == "flip":
        data[len(data) // 2] ^= 0x01  # one bit: the file may still parse
        path.write_bytes(bytes(data))
    else:
        path.unlink()


@pytest.mark.parametrize("how", ["truncate", "flip", "delete"])
@pytest.mark.parametrize("victim", ["scene_000002/scene.exr", "scene_000002/variant_01.exr",
                                    "scene_000002/scene.json", "index.json"])
def test_a_rescan_repairs_a_damaged_file_byte_for_byte(reference, tmp_path, capsys, victim, how):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    damage(copy / victim, how)
    assert main(cli_args(copy) + ["--rescan"]) == 0
    rebuilt = 0 if victim == "index.json" else 1
    assert f"scenes: {rebuilt} built, {SCENES - rebuilt} already complete" in capsys.readouterr().out
    assert digests(copy) == digests(reference)
    assert verify_dataset(copy).ok


@pytest.mark.parametrize("victim", ["scene_000002/variant_01.exr", "index.json"])
def test_a_plain_rerun_keeps_a_complete_index_shard_unread_and_repairs_only_the_index(
        reference, tmp_path, capsys, victim):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    damage(copy / victim, "flip")
    assert main(cli_args(copy)) == 0
    assert f"scenes: 0 built, {SCENES} already complete" in capsys.readouterr().out
    if victim == "index.json":  # the root does not match: every scene is checked, the root rewritten
        assert digests(copy) == digests(reference)
    else:  # the shard is recorded complete: its scenes are not read; verify finds the damage
        assert main(["verify", str(copy)]) == 1
        assert "variant_01.exr: corrupt" in capsys.readouterr().out


def test_skip_checksums_still_catches_a_truncated_file_but_trusts_sizes(reference, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    damage(copy / "scene_000001" / "variant_00.exr", "flip")
    damage(copy / "scene_000002" / "variant_00.exr", "truncate")
    assert main(cli_args(copy) + ["--rescan", "--skip-checksums"]) == 0
    assert "scenes: 1 built, 2 already complete" in capsys.readouterr().out  # the flip is not read
    assert main(cli_args(copy) + ["--rescan"]) == 0
    assert "scenes: 1 built, 2 already complete" in capsys.readouterr().out  # now it is
    assert digests(copy) == digests(reference)


@pytest.mark.parametrize("how", ["truncate", "flip", "delete"])
def test_a_lost_dataset_identity_is_refused_then_adopted(reference, tmp_path, capsys, how):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    damage(copy / "dataset.json", how)
    assert main(cli_args(copy)) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error: ") and "\n" not in error
    assert main(cli_args(copy) + ["--adopt"]) == 0
    assert digests(copy) == digests(reference)


def test_adopt_refuses_another_seed(reference, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(reference, copy)
    (copy / "dataset.json").unlink()
    assert main(cli_args(copy, seed=SEED + 1) + ["--adopt"]) == 2
    assert "--adopt: " in capsys.readouterr().err and not (copy / "dataset.json").exists()


# -- one writer per folder ------------------------------------------------------------------

def test_a_second_build_on_a_locked_folder_is_refused_naming_the_holder(tmp_path, capsys):
    from datagen.pipeline.lock import build_lock
    from datagen.pipeline.shard import Shard

    out = tmp_path / "locked"
    out.mkdir()
    with build_lock(out):
        assert main(cli_args(out)) == 2
        error = capsys.readouterr().err.strip()
        assert f"is being written by another build (pid {os.getpid()} on host " in error and "\n" not in error
        assert main(cli_args(out) + ["--shard", "0/2"]) == 2
        capsys.readouterr()
    with build_lock(out, Shard(0, 2)), build_lock(out, Shard(1, 2)):  # shards share the folder
        with pytest.raises(Exception, match=r"shard 0/2 of .* is being written by another build \(pid"):
            with build_lock(out, Shard(0, 2)):
                pass
        with pytest.raises(Exception, match=r"another build \(held by shard builds"):
            with build_lock(out):
                pass
    assert list(out.iterdir()) == []  # the last holder removes the lock files


def lock_holder_pid(out: Path) -> int | None:
    try:
        return json.loads((out / ".tmp-build.lock").read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None


def test_concurrent_build_is_refused_and_the_first_finishes_intact(reference, tmp_path, capsys):
    out = tmp_path / "first"
    process = subprocess.Popen([sys.executable, "-m", "datagen", *cli_args(out)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while lock_holder_pid(out) is None and process.poll() is None:
        time.sleep(0.01)
    assert main(cli_args(out)) == 2
    assert f"(pid {process.pid} on host" in capsys.readouterr().err
    assert process.wait() == 0, process.stderr.read().decode()
    process.stderr.close()
    assert digests(out) == digests(reference)


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc's parent links)."""
    children = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_sigkill_of_the_main_process_alone_stops_every_worker_and_resumes_identically(reference, tmp_path):
    out = tmp_path / "orphans"
    command = [sys.executable, "-m", "datagen", *cli_args(out, workers=2)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = set()
    while process.poll() is None and (len(workers) < 3 or file_count(out) < 3):  # forkserver + 2 workers
        workers = descendants(process.pid)
        time.sleep(0.01)
    assert process.poll() is None, "the build ended before it could be killed"
    process.send_signal(signal.SIGKILL)  # the main process only, as the OOM killer does
    process.wait()
    deadline = time.monotonic() + 30
    while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in workers), "a worker outlived the build"
    run_and_watch(command, out)
    assert digests(out) == digests(reference)


@pytest.mark.parametrize("gamma, bits", [(1.0, 8), (2.2, 8), (4.7, 0), (3.1, 10)])
def test_camera_input_by_table_equals_the_per_pixel_chain_bit_for_bit(gamma, bits):
    # Every finite non-negative HALF value (HDR above 1, subnormals, -0.0), in random order.
    codes = np.arange(2 ** 16, dtype=np.uint32).astype(np.uint16)
    values = codes.view(np.float16)
    stored = np.random.default_rng(7).permutation(values[np.isfinite(values) & (values >= 0)])
    stored = np.resize(stored, (100, 110, 3))  # every value at least once
    image, clipped = camera_input(stored, gamma, bits)
    display = np.power(np.maximum(stored.astype(np.float32), 0.0), 1.0 / gamma, dtype=np.float32) \
        if gamma != 1.0 else stored.astype(np.float32)
    expected = np.clip(display, 0.0, 1.0).astype(np.float32)
    if bits:
        levels = np.float32(2 ** bits - 1)
        expected = np.rint(expected * levels) / levels
    assert image.dtype == np.float32 and image.shape == stored.shape
    assert np.array_equal(image.view(np.uint32), expected.view(np.uint32))
    assert clipped == np.count_nonzero(display > 1.0) > 0
