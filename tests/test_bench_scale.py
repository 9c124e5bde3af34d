"""Smoke test of ``datagen bench scale`` on tiny scenes: three configurations build, the report is written."""
import pytest

pytest.importorskip("distributed")

from datagen.cli import main  # noqa: E402


def test_bench_scale_builds_every_configuration_and_writes_its_section(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "scale", "--scenes", "2", "--rounds", "1", "--size", "32",
                 "--set", "variants=1", "--set", "scene.n_foregrounds=2"]) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:scale -->" in text
    for configuration in ("Dask LocalCluster, 1 worker", "Dask LocalCluster, 2 workers",
                          "local process pool, 2 workers"):
        assert f"| {configuration} |" in text
