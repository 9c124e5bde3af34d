"""Bad input through the command line: one clear line, exit status 2, nothing half-written.

Every case runs ``datagen.cli.main`` as a user would and checks three things:
stderr is one line ``datagen: error: ...`` naming the problem (and its fix),
the status is 2, and the output location holds nothing new. The library-level
refusal tables of ``test_scene_file`` and ``test_assets`` are reused here, so
each of their cases is also checked end to end. A full disk is simulated
by making every atomic write from the Nth on run out of space halfway.
"""
import contextlib
import errno
import hashlib
import json
import os
import pickle
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_assets import BAD_FOLDERS
from test_scene_file import BAD_FILES

from datagen.dataset.layout import SIDECAR_NAME, TIMINGS_NAME, read_sidecar
from datagen.dataset.index import ROOT_NAME
from datagen.pipeline.recipe import load_recipe
from datagen.pipeline.runner import describe_failure, run_build
from datagen.pipeline.scene_job import BuildJob
from datagen.dataset.integrity import verify_dataset
from datagen.cli import main
from datagen.errors import UserError
from datagen.io import atomic
from datagen.io.exr import read_exr

#: A dataset of tiny, cheap scenes (16 px, one variant, little blur).
TINY = ["variants=1", "scene.n_foregrounds=2", "lens.K.low=1.0", "lens.K.high=3.0", "lens.K_max=3.0",
        "render.quality=0.25", "corruption.count=1"]


def build_args(out, scenes=3, extra=(), flags=()):
    """``datagen build`` of the TINY dataset; ``extra`` overrides and then ``flags`` come last."""
    args = ["build", "--scenes", str(scenes), "--out", str(out), "--size", "16", "--workers", "1",
            "--no-progress"]
    for item in [*TINY, *extra]:
        args += ["--set", item]
    return args + list(flags)


def one_line_error(capfd, argv) -> str:
    """Run the CLI; assert status 2 and a single ``datagen: error:`` line; return it."""
    status = main([str(arg) for arg in argv])
    error = capfd.readouterr().err.strip()
    assert status == 2, error
    assert error.startswith("datagen: error: ") and "\n" not in error, error
    return error


def digests(root: Path) -> dict:
    """sha256 of every file under ``root`` except the timings, by relative path."""
    return {str(path.relative_to(root)): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(root.rglob("*")) if path.is_file() and path.name != TIMINGS_NAME}


# -- recipes and flags ---------------------------------------------------------
# Cases that tests/test_build_pipeline.py already runs through the CLI (negative K,
# gamma 0, variants 0, size 0, an unknown field, --scenes 0) are not repeated here.

def bad_recipe_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[lens\nK = 3\n")
    return ["--recipe", path]


def unknown_field_in_file(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text("[lens]\nfocal_length = 50\n")
    return ["--recipe", path]


BAD_RECIPES = {
    "K_max above 200": (["--set", "lens.K_max=500"], r"lens\.K_max = 500.0: use 0 < K_max <= 200"),
    "d_f above 1": (["--set", "lens.focus_range=\"absolute\"", "--set", "lens.focus_disparity.high=1.5"],
                    r"lens\.focus_disparity can take values in \[0, 1.5\]"),
    "gamma above 5": (["--set", "lens.gamma.high=6"], r"lens\.gamma .*\[1, 5\]"),
    "two blades": (["--set", "aperture.blades=2"], r"aperture\.blades .*0 \(circle\) or >= 3"),
    "quality 0": (["--set", "render.quality=0"], r"render\.quality = 0.0: use a finite quality > 0"),
    "negative foregrounds": (["--set", "scene.n_foregrounds=-1"], r"scene\.n_foregrounds = -1"),
    "wrong type": (["--set", "variants=\"many\""], r"variants must be an integer, got 'many'"),
    "NaN value": (["--set", "lens.gamma.low=nan"], r"lens\.gamma\.low must be a finite number, got nan"),
    "unknown distribution": (["--set", "lens.K.dist=\"normal\""], r"lens\.K\.dist = 'normal'; use one of"),
    "loguniform from 0": (["--set", "lens.K={dist=\"loguniform\", low=0, high=3}"],
                          r"lens\.K\.low = 0.0: a loguniform needs low > 0"),
    "reversed range": (["--set", "lens.K.low=3.0", "--set", "lens.K.high=1.0"], r"lens\.K: low 3.0 > high 1.0; swap"),
    "size below 16": (["--size", "8"], r"scene\.size = 8: use scene\.size >= 16"),
    "override without =": (["--set", "lens.K"], r"--set 'lens\.K': write key=value"),
    "error map delta2": (["--set", "error_map.delta2=2"], r"error_map\.delta2 <= 1"),
    "corruption kind": (["--set", "corruption.kinds=[\"smear\"]"], r"corruption\.kinds\[0\] = 'smear'; use one of 'blur'"),
    "sampler field owned by the recipe": (["--set", "scene.sampler.width=3"],
                                          r"scene\.sampler\.width is set by the recipe itself"),
    "unknown preset": (["--recipe", "no-such-preset"], r"unknown recipe 'no-such-preset'; presets are"),
    "missing recipe file": (["--recipe", "absent.toml"], r"recipe file absent\.toml not found"),
    "corrupt recipe file": (bad_recipe_file, r"broken\.toml is not valid TOML"),
    "unknown field in a recipe file": (unknown_field_in_file, r"unknown recipe field lens\.focal_length"),
    "no workers": (["--workers", "0"], r"--workers 0: use at least one worker"),
    "negative seed": (["--seed", "-1"], r"--seed -1: seeds are non-negative"),
}


@pytest.mark.parametrize("case", sorted(BAD_RECIPES))
def test_bad_recipe_or_flag_is_one_line_and_creates_no_folder(tmp_path, capfd, case):
    flags, pattern = BAD_RECIPES[case]
    flags = flags(tmp_path) if callable(flags) else flags
    out = tmp_path / "out"
    error = one_line_error(capfd, build_args(out, flags=[str(flag) for flag in flags]))
    assert re.search(pattern, error), error
    assert not out.exists()


# -- assets --------------------------------------------------------------------

def int32_tiff(folder):
    import tifffile
    tifffile.imwrite(folder / "deep.tiff", np.full((8, 8, 3), 5, np.uint32), photometric="rgb")


def truncated_png(folder):
    cv2.imwrite(str(folder / "whole.png"), np.full((16, 16, 3), 90, np.uint8))
    data = (folder / "whole.png").read_bytes()
    (folder / "whole.png").write_bytes(data[:len(data) // 2])


#: Beyond test_assets' folders: a file of 32-bit integer pixels, one cut off halfway.
MORE_BAD_FOLDERS = {
    "int32 pixels": (int32_tiff, "background", r"deep\.tiff: uint32 pixels; use 8- or 16-bit integer"),
    "truncated": (truncated_png, "background", r"whole\.png: cannot be decoded .*re-save it"),
}


@pytest.mark.parametrize("case", sorted(BAD_FOLDERS) + sorted(MORE_BAD_FOLDERS))
def test_bad_asset_folder_is_one_line_and_writes_no_scene(tmp_path, capfd, case):
    fill, role, pattern = {**BAD_FOLDERS, **MORE_BAD_FOLDERS}[case]
    folder = tmp_path / "assets"
    folder.mkdir()
    fill(folder)
    out = tmp_path / "out"
    error = one_line_error(capfd, ["scene", "--seed", 0, "--index", 0, "--out", out, "--size", 32,
                                    "--foregrounds-count", 1, f"--{role}s", folder])
    assert re.search(pattern, error), error
    assert not out.exists()


def test_missing_asset_folder(tmp_path, capfd):
    out = tmp_path / "out"
    error = one_line_error(capfd, ["scene", "--seed", 0, "--index", 0, "--out", out,
                                    "--backgrounds", tmp_path / "nowhere"])
    assert "--backgrounds" in error and "no such folder" in error
    assert not out.exists()


# -- scene files ---------------------------------------------------------------

#: One white fill layer reaching 2 px past a 4x4 frame.
WHITE_FILL = {"fill": [1, 1, 1, 1], "size": [8, 8], "offset": [-2, -2], "disparity_plane": [0, 0, 0.5]}


def fill_scene(tmp_path, layers=(WHITE_FILL,)):
    """A 4x4 scene file with a lens and ``layers`` (valid by default)."""
    scene = tmp_path / "fill.json"
    scene.write_text(json.dumps({"width": 4, "height": 4, "lens": {"K": 2, "focus_disparity": 0.5},
                                 "layers": list(layers)}))
    return scene


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_scene_file_is_one_line_and_renders_nothing(tmp_path, capfd, case):
    make, _, pattern = BAD_FILES[case]
    scene = make(tmp_path)
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", scene, "--out", out, "--quality", 0.01])
    assert re.search(pattern, error), error
    assert not out.parent.exists()


@pytest.mark.parametrize("layers, pattern", [
    ([], r"fill\.json: layers: must be a non-empty list of layers, nearest first"),
    ([{**WHITE_FILL, "size": [0, 8]}], r"fill\.json: layers\[0\]\.size\[0\]: must be >= 1, got 0"),
])
def test_scene_file_without_layers_or_with_an_empty_one_renders_nothing(tmp_path, capfd, layers, pattern):
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", fill_scene(tmp_path, layers), "--out", out])
    assert re.search(pattern, error), error
    assert not out.parent.exists()


@pytest.mark.parametrize("flags, pattern", [
    (["--focus", "1.5"], r"focus_disparity = 1.5 is outside \[0, 1\]"),
    (["--K", "-1"], r"lens.K = -1.0 is negative"),
    (["--gamma", "0.5"], r"gamma = 0.5: use gamma >= 1"),
    (["--blades", "2"], r"blades = 2: use 0 for a circle or >= 3"),
])
def test_bad_lens_flags_are_one_line_and_render_nothing(tmp_path, capfd, flags, pattern):
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", fill_scene(tmp_path), "--out", out, *flags])
    assert re.search(pattern, error), error
    assert not out.parent.exists()


# -- output folders ------------------------------------------------------------

@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A complete tiny dataset, built once (3 scenes)."""
    out = tmp_path_factory.mktemp("dataset")
    assert main(build_args(out)) == 0
    return out


def test_folder_holding_another_recipe_is_refused_untouched(dataset, capfd):
    before = digests(dataset)
    error = one_line_error(capfd, build_args(dataset, extra=["lens.K.high=2.0"]))
    assert "holds a dataset built with another recipe (differs in lens.K.high)" in error
    assert digests(dataset) == before


def test_folder_holding_other_files_is_refused_untouched(tmp_path, capfd):
    (tmp_path / "thesis.tex").write_text("keep me")
    error = one_line_error(capfd, build_args(tmp_path))
    assert "is not empty and holds no dataset.json; choose an empty or new --out" in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.tex"]


def test_corrupt_dataset_identity_is_refused_untouched(tmp_path, capfd):
    (tmp_path / "dataset.json").write_text('{"format": ')
    error = one_line_error(capfd, build_args(tmp_path))
    assert "dataset identity" in error and "it is corrupt" in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dataset.json"]


def parent_is_a_file(tmp_path):
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    return tmp_path / "notes.txt" / "out"


UNWRITABLE = {  # root ignores permissions; these fail for root too
    "parent is a file": (parent_is_a_file, r"cannot write there \(Not a directory\); choose a writable folder"),
    "inside /proc": (lambda tmp_path: Path("/proc/datagen-test-out"),
                     r"/proc/datagen-test-out: cannot write there \(No such file or directory\)"),
    "out is a file": (lambda tmp_path: parent_is_a_file(tmp_path).parent, r"notes\.txt is a file; give a folder"),
}


@pytest.mark.parametrize("case", sorted(UNWRITABLE))
@pytest.mark.parametrize("command", ["build", "scene", "render", "inspect"])
def test_unwritable_output_is_refused_with_one_line(dataset, tmp_path, capfd, case, command):
    make, pattern = UNWRITABLE[case]
    out = make(tmp_path)
    argv = {"build": build_args(out),
            "scene": ["scene", "--seed", 0, "--index", 0, "--out", out, "--size", 16, "--foregrounds-count", 1],
            "render": ["render", fill_scene(tmp_path), "--out", out / "bokeh.exr"],
            "inspect": ["inspect", dataset / "scene_000000", "--sheet", out / "sheet.png"]}[command]
    error = one_line_error(capfd, argv)
    assert re.search(pattern, error), error


# -- the disk filling up ---------------------------------------------------------

class FillingDisk:
    """From the ``full_from``-th atomic write on, each write gets half its bytes out and then
    fails with ENOSPC, as a full device does, until ``free()``."""

    def __init__(self, monkeypatch, full_from):
        self.writes = 0
        self.full_from = full_from
        real = atomic.atomic_path

        @contextlib.contextmanager
        def filling(path):
            with real(path) as tmp:
                yield tmp
                self.writes += 1
                if self.full_from is not None and self.writes >= self.full_from:
                    data = Path(tmp).read_bytes()
                    Path(tmp).write_bytes(data[:len(data) // 2])
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(atomic, "atomic_path", filling)

    def free(self):
        self.full_from = None


def test_disk_full_mid_build_stops_with_one_line_keeps_finished_scenes_and_resumes(
        dataset, tmp_path, capfd, monkeypatch):
    out = tmp_path / "filling"
    # Writes: dataset.json, then per scene scene.exr, variant_00.exr, timings.json, scene.json.
    # Write 7 is scene 1's variant: scene 0 completes, scene 1 is cut off in the middle.
    disk = FillingDisk(monkeypatch, full_from=7)
    error = one_line_error(capfd, build_args(out))
    assert re.search(r"scene 1: no space left on the device; free space and rerun the same command", error)
    assert not list(out.rglob(".tmp-*"))                       # no partial file anywhere
    assert read_sidecar(out / "scene_000000") is not None      # the finished scene is kept whole
    assert not (out / "scene_000001" / SIDECAR_NAME).exists()  # the cut-off scene is not counted done
    assert not (out / "scene_000002").exists() and not (out / ROOT_NAME).exists()
    for exr in out.rglob("*.exr"):                             # every file under a final name is whole
        read_exr(exr)
    assert digests(out / "scene_000000") == digests(dataset / "scene_000000")

    disk.free()
    assert main(build_args(out)) == 0
    assert verify_dataset(out).ok
    assert digests(out) == digests(dataset)


def test_disk_full_reported_by_a_worker_stops_the_build_and_its_runner(tmp_path):
    # What a pool or Dask worker sends back: describe_failure of its OSError, pickled.
    def execute(job, indices, fault, progress):
        try:
            for index in indices:
                failure = describe_failure(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
                yield index, pickle.loads(pickle.dumps(failure))
                asked.append(index)
        finally:
            closed.append(True)

    asked, closed = [], []
    job = BuildJob(str(tmp_path / "out"), load_recipe("default", TINY, size=16))
    with pytest.raises(UserError, match=r"^scene 0: no space left on the device; free space and rerun"):
        run_build(job, 3, execute, progress=False)
    assert closed and not asked  # stopped at the first full-disk failure; the runner was closed
    assert not (tmp_path / "out" / ROOT_NAME).exists()


def test_disk_full_while_rendering_is_one_line_and_leaves_no_file(tmp_path, capfd, monkeypatch):
    FillingDisk(monkeypatch, full_from=1)
    out = tmp_path / "bokeh.exr"
    error = one_line_error(capfd, ["render", fill_scene(tmp_path), "--out", out, "--quality", 0.05])
    assert "no space left on the device; free space and rerun the same command" in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fill.json"]


# -- limits: memory and time bombs refused before anything is allocated -------------

def scene_file(tmp_path, document, name="bomb.json"):
    path = tmp_path / name
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    return path


def fill_document(**changes):
    """The 4x4 WHITE_FILL scene file as a dict, with top-level or layer-0 ``changes``."""
    layer = {**WHITE_FILL, **changes.pop("layer", {})}
    return {"width": 4, "height": 4, "lens": {"K": 2, "focus_disparity": 0.5}, "layers": [layer],
            **changes}


def fifo(tmp_path):
    path = tmp_path / "pipe.json"
    os.mkfifo(path)
    return path


def deep_json(tmp_path):
    return scene_file(tmp_path, "[" * 100000 + "]" * 100000)


BOMB_SCENE_FILES = {
    "frame 1e5 x 1e5": (lambda t: scene_file(t, fill_document(width=10 ** 5, height=10 ** 5)),
                        r"width x height = 1e\+10 exceeds the limit of 67,108,864 pixels in one frame "
                        r"\(DATAGEN_MAX_FRAME_PIXELS\); raise it with DATAGEN_MAX_FRAME_PIXELS=N"),
    "fill layer 30000^2": (lambda t: scene_file(t, fill_document(layer={"size": [30000, 30000]})),
                           r"layers\[0\]\.size: width x height = 900,000,000 exceeds the limit of 134,217,728 texels in "
                           r"one layer \(DATAGEN_MAX_LAYER_PIXELS\)"),
    "all layers together": (lambda t: scene_file(t, fill_document(
        layers=[{**WHITE_FILL, "size": [10000, 10000]}] * 3)), r"texels over layers.* DATAGEN_MAX_SCENE_TEXELS"),
    "offset 2^63": (lambda t: scene_file(t, fill_document(layer={"offset": [2 ** 63, 0]})),
                    r"layers\[0\]\.offset x = 9\.22337e\+18 exceeds .* DATAGEN_MAX_COORDINATE"),
    "deep nesting": (deep_json, r"nesting depth = 100,000 exceeds the limit of 64 levels"),
    "fill colour 1e39": (lambda t: scene_file(t, fill_document(layer={"fill": [1e39, 1, 1, 1]})),
                         r"layers\[0\]\.fill = 1e\+39 exceeds .* DATAGEN_MAX_COLOUR"),
    "a million blades": (lambda t: scene_file(t, fill_document(
        lens={"K": 2, "focus_disparity": 0.5, "aperture": {"blades": 10 ** 6}})),
        r"lens\.aperture\.blades = 1,000,000 exceeds the limit of 64 aperture blades"),
    "rotation 1e300": (lambda t: scene_file(t, fill_document(
        lens={"K": 2, "focus_disparity": 0.5, "aperture": {"blades": 5, "rotation": 1e300}})),
        r"\|lens\.aperture\.rotation\| = 1e\+300 exceeds .* DATAGEN_MAX_ROTATION"),
    "/dev/zero": (lambda t: Path("/dev/zero"), r"scene file /dev/zero is not a regular file"),
    "a FIFO": (fifo, r"pipe\.json is not a regular file \(a folder, device or pipe\)"),
    "a folder": (lambda t: t, r"is not a regular file"),
    "a huge file": (lambda t: scene_file(t, " " * (2 ** 20 + 1) + "{}"),
                    r"size = 1,048,579 exceeds the limit of 1,048,576 bytes in a scene file"),
}


@pytest.mark.parametrize("case", sorted(BOMB_SCENE_FILES))
def test_scene_file_bombs_are_refused_before_allocation(tmp_path, capfd, monkeypatch, case):
    monkeypatch.setenv("DATAGEN_MAX_SCENE_FILE_BYTES", str(2 ** 20))  # "a huge file" without writing 64 MB
    make, pattern = BOMB_SCENE_FILES[case]
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", make(tmp_path), "--out", out])
    assert re.search(pattern, error), error
    assert not out.parent.exists()


def test_a_limit_is_raised_by_its_environment_variable(tmp_path, capfd, monkeypatch):
    path = scene_file(tmp_path, fill_document(layer={"fill": [1e10, 1, 1, 1]}))
    out = tmp_path / "render" / "bokeh.exr"
    assert "DATAGEN_MAX_COLOUR" in one_line_error(capfd, ["render", path, "--out", out])
    monkeypatch.setenv("DATAGEN_MAX_COLOUR", "1e11")
    assert main(["render", str(path), "--out", str(out), "--quality", "0.05"]) == 0
    assert capfd.readouterr().err == ""
    monkeypatch.setenv("DATAGEN_MAX_COLOUR", "lots")
    assert "DATAGEN_MAX_COLOUR='lots': give a positive number" in one_line_error(
        capfd, ["render", path, "--out", tmp_path / "again" / "bokeh.exr"])


BAD_RENDER_FLAGS = {
    "quality 1e12": (["--quality", "1e12"], r"--quality = 1e\+12 exceeds the limit of 1,024"),
    "quality nan": (["--quality", "nan"], r"--quality = nan: use a finite quality > 0"),
    "rays per pixel": (["--quality", "1000", "--K", "200", "--focus", "0"],
                       r"rays per pixel = .* exceeds .* DATAGEN_MAX_RAYS_PER_PIXEL"),
    "grid size 0": (["--renderer", "mpib", "--grid-size", "0"], r"--grid-size 0: use at least 1"),
    "grid size 1e5": (["--renderer", "grid-fair", "--grid-size", "100000"], r"--grid-size = 100,000 exceeds"),
    "spp 0": (["--renderer", "mitsuba", "--spp", "0"], r"--spp 0: use at least 1"),
    "seed 2^64": (["--seed", str(2 ** 64)], r"--seed 18446744073709551616: use an integer in \[0, 2\^63\)"),
    "K above 200": (["--K", "1e6"], r"--K = 1e\+06 exceeds the limit of 200 pixels of blur radius"),
    "blades 1e6": (["--blades", "1000000"], r"--blades = 1,000,000 exceeds the limit of 64"),
    "rotation 1e300": (["--rotation", "1e300"], r"\|--rotation\| = 1e\+300 exceeds"),
    "blur past the padding": (["--K", "8", "--focus", "0"],
                              r"largest blur radius, 4 px, exceeds the layers' padding of 2 px past the frame"
                              r".*or pass --allow-short-padding"),
}


@pytest.mark.parametrize("case", sorted(BAD_RENDER_FLAGS))
def test_bad_render_flags_are_refused_before_the_output_folder_exists(tmp_path, capfd, case):
    flags, pattern = BAD_RENDER_FLAGS[case]
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", fill_scene(tmp_path), "--out", out, *flags])
    assert re.search(pattern, error), error
    assert not out.parent.exists()


def test_short_padding_is_only_a_warning_when_asked(tmp_path, capfd):
    out = tmp_path / "render" / "bokeh.exr"
    argv = ["render", fill_scene(tmp_path), "--out", out, "--K", "8", "--focus", "0", "--quality", "0.05",
            "--allow-short-padding"]
    assert main([str(arg) for arg in argv]) == 0
    warning = capfd.readouterr().err.strip()
    assert warning.startswith("datagen: warning: ") and "\n" not in warning and "padding of 2 px" in warning
    assert out.is_file()


def test_sampled_scene_rendered_past_its_margin_is_refused(tmp_path, capfd):
    # Issue 12 item 9: a scene sampled with --K-max 10 has 10 px of padding; K 40 at d_f = 1 needs more.
    assert main(["scene", "--seed", "0", "--index", "0", "--out", str(tmp_path / "s"), "--size", "32",
                 "--K-max", "10", "--foregrounds-count", "2"]) == 0
    capfd.readouterr()
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", tmp_path / "s" / "scene.json", "--out", out,
                                   "--K", "40", "--focus", "1.0"])
    assert "exceeds the layers' padding of 10 px" in error
    assert not out.parent.exists()


BAD_SCENE_FLAGS = {
    "size 1e5": (["--size", "100000"], r"--size 100000: width x height = 1e\+10 exceeds"),
    "K-max 1e6": (["--K-max", "1e6"], r"--K-max = 1e\+06 exceeds the limit of 200"),
    "ten million foregrounds": (["--foregrounds-count", "10000000"],
                                r"--foregrounds-count = 10,000,000 exceeds the limit of 1,000 foregrounds"),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENE_FLAGS))
def test_bad_scene_flags_are_refused_before_the_output_folder_exists(tmp_path, capfd, case):
    flags, pattern = BAD_SCENE_FLAGS[case]
    out = tmp_path / "scene"
    error = one_line_error(capfd, ["scene", "--seed", "0", "--index", "0", "--out", out, *flags])
    assert re.search(pattern, error), error
    assert not out.exists()


BAD_BUILDS = {
    "a billion scenes": (["--scenes", "1000000000"], r"--scenes = 1e\+09 exceeds the limit of 10,000,000"),
    "a thousand workers": (["--workers", "1000"], r"--workers = 1,000 exceeds the limit of \d+ worker processes"),
    "quality 1e300": (["--set", "render.quality=1e300"], r"render\.quality = 1e\+300 exceeds the limit"),
    "rays per pixel": (["--set", "render.quality=1000", "--set", "lens.K_max=200"],
                       r"render\.quality at K = 200: rays per pixel = .* DATAGEN_MAX_RAYS_PER_PIXEL"),
    "size 1e5": (["--size", "100000"], r"scene\.size = 100000: width x height = 1e\+10 exceeds"),
    "foregrounds 1e7": (["--set", "scene.n_foregrounds=10000000"], r"scene\.n_foregrounds = 10,000,000"),
    "variants 1e9": (["--set", "variants=1000000000"], r"variants = 1e\+09 exceeds the limit of 1,024"),
    "corruptions 1e9": (["--set", "corruption.count=1000000000"], r"corruption\.count = 1e\+09 exceeds"),
    "rotation 1e300": (["--set", "aperture.rotation_deg=1e300"], r"aperture\.rotation_deg can take values"),
    "sampler field of the wrong type": (["--set", "scene.sampler.exposure='a'"],
                                        r"scene\.sampler\.exposure must be \[low, high\], got 'a'"),
    "sampler field NaN": (["--set", "scene.sampler.foreground_gap=nan"],
                          r"scene\.sampler\.foreground_gap must be a finite number, got nan"),
    "sampler pair of strings": (["--set", "scene.sampler.highlight_count=['a', 'b']"],
                                r"scene\.sampler\.highlight_count\[0\] must be an integer"),
    "seed 2^64": (["--seed", str(2 ** 64)], r"--seed 18446744073709551616: seeds are non-negative integers "
                                            r"below 2\^63"),
}


@pytest.mark.parametrize("case", sorted(BAD_BUILDS))
def test_bad_build_is_refused_before_the_output_folder_exists(tmp_path, capfd, case):
    flags, pattern = BAD_BUILDS[case]
    out = tmp_path / "out"
    error = one_line_error(capfd, build_args(out, flags=flags))
    assert re.search(pattern, error), error
    assert not out.exists()


# -- what the C library and numpy say -------------------------------------------------

def test_truncated_layer_exr_is_one_line_with_what_openexr_said(tmp_path, capfd):
    image = tmp_path / "back.exr"
    rgba = np.random.default_rng(0).random((64, 64, 4)).astype(np.float32)
    rgba[..., :3] *= rgba[..., 3:]
    from datagen.io.exr import write_exr
    write_exr(image, {"RGBA": rgba})
    image.write_bytes(image.read_bytes()[:1500])
    path = scene_file(tmp_path, {"width": 16, "height": 16, "layers": [
        {"image": "back.exr", "offset": [-24, -24], "disparity_plane": [0, 0, 0.5]}]})
    error = one_line_error(capfd, ["render", path, "--out", tmp_path / "render" / "b.exr", "--K", "1",
                                   "--focus", "0.5"])
    assert "layers[0].image: 'back.exr' is not a readable EXR" in error
    assert not (tmp_path / "render").exists()


# -- layer images stay inside the scene's folder ----------------------------------------

@pytest.mark.parametrize("where", ["parent", "absolute"])
def test_layer_image_outside_the_scene_folder_needs_a_flag(tmp_path, capfd, where):
    from datagen.io.exr import write_exr
    rgba = np.ones((8, 8, 4), np.float32)
    write_exr(tmp_path / "outside.exr", {"RGBA": rgba})
    (tmp_path / "scenes").mkdir()
    name = "../outside.exr" if where == "parent" else str(tmp_path / "outside.exr")
    path = scene_file(tmp_path / "scenes", {"width": 4, "height": 4, "lens": {"K": 2, "focus_disparity": 0.5},
                                            "layers": [{"image": name, "offset": [-2, -2],
                                                        "disparity_plane": [0, 0, 0.5]}]})
    out = tmp_path / "render" / "bokeh.exr"
    error = one_line_error(capfd, ["render", path, "--out", out])
    assert "lies outside the scene file's folder" in error and "--allow-outside-images" in error
    assert not out.parent.exists()
    argv = ["render", path, "--out", out, "--quality", "0.05", "--allow-outside-images"]
    assert main([str(arg) for arg in argv]) == 0 and out.is_file()


# -- inspect on damaged files --------------------------------------------------------------

def damage_scene_exr(folder):
    path = folder / "scene_000000" / "scene.exr"
    path.write_bytes(path.read_bytes()[:200])


def sidecar_without_keys(folder):
    path = folder / "scene_000000" / SIDECAR_NAME
    document = json.loads(path.read_text())
    del document["variants"], document["size"]
    path.write_text(json.dumps(document))


def index_shards_not_a_list(folder):
    path = folder / ROOT_NAME
    document = json.loads(path.read_text())
    document["shards"] = "all of them"
    path.write_text(json.dumps(document))


@pytest.mark.parametrize("damage, pattern", [
    (damage_scene_exr, r"scene_000000.* is damaged .*scene\.exr.*rerun datagen build"),
    (sidecar_without_keys, r"scene_000000.* is damaged .*rerun datagen build"),
    (index_shards_not_a_list, r"index\.json"),
])
def test_inspect_on_damaged_files_is_one_line(dataset, tmp_path, capfd, damage, pattern):
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    damage(copy)
    error = one_line_error(capfd, ["inspect", copy])
    assert re.search(pattern, error), error


# -- the fault hook ---------------------------------------------------------------------------

def test_fault_hook_is_off_outside_the_test_suite(monkeypatch):
    from datagen.pipeline import faults
    monkeypatch.setenv("DATAGEN_FAULT", "raise:0")
    assert faults.from_environment() is not None
    monkeypatch.delenv("PYTEST_CURRENT_TEST")
    assert faults.from_environment() is None


def test_an_oversized_index_is_refused_before_it_is_read(tmp_path, capfd, monkeypatch):
    """Issue 12: a 2 GB manifest is refused from its size, not parsed (limit lowered to keep the file small)."""
    (tmp_path / ROOT_NAME).write_text('{"format": "x", "pad": "' + "a" * 4096 + '"}')
    monkeypatch.setenv("DATAGEN_MAX_MANIFEST_BYTES", "1024")
    assert main(["verify", str(tmp_path)]) == 2
    error = capfd.readouterr().err
    assert error.count("\n") == 1 and "DATAGEN_MAX_MANIFEST_BYTES" in error
