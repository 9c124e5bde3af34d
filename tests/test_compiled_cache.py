"""numba's compiled code is kept per version of the sources, so an edit in one module reaches the
compiled functions of another that read its constants (numba's own cache would keep the old code)."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba

from renderers.compiled_cache import cache_folder, source_hash

ROOT = Path(__file__).resolve().parent.parent


def _tree(tmp_path):
    for package in ("renderers", "datagen"):
        (tmp_path / package / "sub").mkdir(parents=True)
        (tmp_path / package / "__init__.py").write_text("x = 1\n")
        (tmp_path / package / "sub" / "a.py").write_text("y = 2\n")
    return tmp_path


def test_source_hash_follows_every_python_file_and_nothing_else(tmp_path):
    root = _tree(tmp_path)
    first = source_hash(root)
    (root / "datagen" / "notes.txt").write_text("not code")
    assert source_hash(root) == first
    (root / "renderers" / "sub" / "a.py").write_text("y = 3\n")
    second = source_hash(root)
    assert second != first and len(second) == 16
    (root / "renderers" / "sub" / "a.py").rename(root / "renderers" / "sub" / "b.py")
    assert source_hash(root) not in (first, second)  # a renamed file is another version


def test_cache_folder_honours_the_environment_and_is_idempotent(tmp_path):
    root = _tree(tmp_path)
    version = source_hash(root)
    assert cache_folder(root, {"XDG_CACHE_HOME": "/c"}) == Path("/c/bokeh-datagen/numba") / version
    assert cache_folder(root, {"NUMBA_CACHE_DIR": "/n"}) == Path("/n") / version
    assert cache_folder(root, {"NUMBA_CACHE_DIR": f"/n/{version}"}) == Path("/n") / version


def test_importing_the_packages_points_numba_at_this_version():
    assert numba.config.CACHE_DIR == os.environ["NUMBA_CACHE_DIR"] == str(cache_folder(ROOT))


def test_an_edit_to_a_constant_reaches_a_cached_function_of_another_module(tmp_path):
    """The planner's compiled decision reads exact.CONTROL_MAX_LEAN; after that constant is edited in
    a copy of the sources, a fresh process must decide with the new value."""
    for package in ("renderers", "datagen"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    probe = (
        "import numpy as np\n"
        "from renderers.raytrace.planner import _sole_layer_values\n"
        "K, focus = 40.0, 0.5\n"
        "plane = np.array([[0.0012, 0.0, 0.8]])\n"  # S 12.0 px at the pixel, control_lean 0.73 px
        "out = [np.full((1, 1), np.nan), np.zeros((1, 1), bool), np.zeros((1, 1), bool)]\n"
        "_sole_layer_values(np.zeros((1, 1), np.int64), np.ones((1, 1)), plane, np.ones(1), K, focus, *out)\n"
        "print(bool(out[2][0, 0]))\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "PYTHONPATH": str(tmp_path)}

    def controlled():
        run = subprocess.run([sys.executable, "-c", probe], env=env, cwd=tmp_path, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        return run.stdout.strip() == "True"

    assert not controlled() and not controlled()  # the second run loads the first's compiled code
    exact = tmp_path / "renderers" / "raytrace" / "exact.py"
    text = exact.read_text()
    assert "\nCONTROL_MAX_LEAN = 0.5\n" in text
    exact.write_text(text.replace("\nCONTROL_MAX_LEAN = 0.5\n", "\nCONTROL_MAX_LEAN = 1.0\n"))
    assert controlled()
