"""Smoke test of ``datagen bench build`` on a tiny build: it times, checks every variant against
an independent reference and writes its section where told."""
from datagen.cli import main


def test_bench_build_checks_every_variant_and_writes_its_section(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["bench", "build", "--scenes", "1", "--size", "32", "--workers", "1",
            "--set", "variants=2", "--set", "scene.n_foregrounds=2", "--set", "lens.K_max=6.0",
            "--set", 'lens.K={dist="uniform", low=2.0, high=6.0}', "--set", "corruption.count=1"]
    assert main([*args, "--docs", str(tmp_path / "docs")]) == 0
    text = (tmp_path / "docs" / "benchmarks.md").read_text()
    assert "<!-- bench:build -->" in text and "CPU s per scene" in text
    assert "variants (" in text and "at >= 45 dB" in text and "Fixed quality 0.25" in text
    # Two variants in the per-variant table, each with a measured PSNR.
    assert text.count("\n| 0 | ") == 2
