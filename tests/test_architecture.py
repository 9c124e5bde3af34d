"""The house rules as tests: which package may import which, and what a renderer may touch.

- ``renderers`` is pure (a function of scene, lens and budget): it imports
  nothing from ``datagen``, opens no file, reads no environment variable,
  lists no folder and starts no process. One module is infrastructure, not
  a renderer, and the only exception: ``renderers/compiled_cache.py`` hashes
  the packages' own sources at import to name numba's cache folder, and
  only the package's ``__init__`` imports it.
- ``datagen.dataset`` is the read side: it never imports the write side,
  ``datagen.pipeline``.
Checked on the source (every import, wherever it stands, and every call) and
by importing every renderer module in a fresh interpreter.
"""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMPILED_CACHE = ROOT / "renderers" / "compiled_cache.py"
RENDERERS = sorted(path for path in (ROOT / "renderers").rglob("*.py") if path != COMPILED_CACHE)
READ_SIDE = sorted((ROOT / "datagen" / "dataset").rglob("*.py"))

#: Names whose use means I/O, the environment or processes.
FORBIDDEN_CALLS = {"open", "glob", "iglob", "listdir", "scandir", "walk", "getenv", "putenv",
                   "read_text", "read_bytes", "write_text", "write_bytes", "imread", "imwrite",
                   "load", "save", "savez", "fromfile", "tofile", "system", "popen", "Popen", "run"}
FORBIDDEN_MODULES = {"os", "glob", "subprocess", "shutil", "pathlib", "tempfile", "io", "pickle"}


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def _relative(path):
    return str(path.relative_to(ROOT))


def _is_ir_instruction(function) -> bool:
    """``builder.load(pointer)`` in a numba intrinsic's codegen emits an LLVM load from memory
    (llvmlite's IRBuilder, always named ``builder`` there), not a file read."""
    return (isinstance(function, ast.Attribute) and function.attr == "load"
            and isinstance(function.value, ast.Name) and function.value.id == "builder")


def purity_violations(source: str) -> list[str]:
    """What in ``source`` breaks the renderers' contract, one line per finding."""
    tree = ast.parse(source)
    found = [f"imports {name}" for name in sorted(set(_imports(tree)))
             if name.split(".")[0] == "datagen" or name.split(".")[0] in FORBIDDEN_MODULES]
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "environ":
            found.append(f"line {node.lineno}: reads the environment")
        if isinstance(node, ast.Call):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if name in FORBIDDEN_CALLS and not _is_ir_instruction(node.func):
                found.append(f"line {node.lineno}: calls {name}()")
    return sorted(found)


@pytest.mark.parametrize("path", RENDERERS, ids=_relative)
def test_renderers_import_nothing_from_datagen_and_touch_no_files_or_environment(path):
    assert purity_violations(path.read_text()) == []


def test_only_the_package_init_imports_the_compiled_cache_module():
    importers = [_relative(path) for path in RENDERERS + sorted((ROOT / "datagen").rglob("*.py"))
                 if any(name.endswith("compiled_cache") for name in _imports(ast.parse(path.read_text())))
                 or "import compiled_cache" in path.read_text()]
    assert importers == ["renderers/__init__.py"]


def test_the_purity_check_sees_each_kind_of_violation():
    source = "import os\nfrom datagen.io import exr\nx = os.environ['A']\nopen('f')\nnp.save('x', a)\n"
    assert purity_violations(source) == ["imports datagen.io", "imports os", "line 3: reads the environment",
                                         "line 4: calls open()", "line 5: calls save()"]
    # An LLVM load in an intrinsic's codegen is memory, not a file; numpy's load still counts.
    assert purity_violations("v = builder.load(pointer)\nnp.load('x')\n") == ["line 2: calls load()"]


@pytest.mark.parametrize("path", READ_SIDE, ids=_relative)
def test_the_read_side_never_imports_the_pipeline(path):
    imported = set(_imports(ast.parse(path.read_text(), str(path))))
    assert not {name for name in imported if name.startswith("datagen.pipeline")}, \
        f"{_relative(path)} imports the write side"


def test_importing_every_renderer_loads_no_datagen_module():
    modules = [".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
               for path in RENDERERS]
    code = ("import importlib, sys\n"
            f"for name in {modules!r}: importlib.import_module(name)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'datagen'))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "[]"
