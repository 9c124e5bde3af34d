"""The wheel's contents follow the tree: every package and bundled spec is listed in pyproject.toml."""
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_lists_every_package_of_the_tree():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    in_tree = {".".join(init.parent.relative_to(ROOT).parts)
               for top in ("datagen", "renderers") for init in (ROOT / top).rglob("__init__.py")}
    assert in_tree <= listed, f"add to [tool.setuptools] packages: {sorted(in_tree - listed)}"
    mapped = config["package-dir"]
    assert mapped == {"datagen.assets_spec": "assets_spec"}
    spec_folders = {"datagen.assets_spec." + folder.name
                    for folder in (ROOT / "assets_spec").iterdir() if folder.is_dir()}
    assert spec_folders <= listed, f"add to packages and package-data: {sorted(spec_folders - listed)}"
    assert all(name in config["package-data"] for name in spec_folders | {"datagen.recipes"})
