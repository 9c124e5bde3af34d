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


def test_bench_build_names_its_section_after_a_preset_other_than_default(tmp_path, monkeypatch):
    """``--recipe polygon`` writes section build-polygon and leaves the default's build section alone;
    its polygon variants are counted apart."""
    monkeypatch.chdir(tmp_path)
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "benchmarks.md").write_text("# Benchmarks\n\n<!-- bench:build -->\nkept\n<!-- /bench:build -->\n")
    args = ["bench", "build", "--recipe", "polygon", "--scenes", "1", "--size", "32", "--workers", "1",
            "--set", "variants=3", "--set", "scene.n_foregrounds=2", "--set", "lens.K_max=6.0",
            "--set", 'lens.K={dist="uniform", low=2.0, high=6.0}', "--set", "corruption.count=1",
            "--set", 'aperture.blades={dist="choice", values=[0, 6], weights=[0.5, 0.5]}',
            "--compare-quality", "0", "--reference-factor", "2"]
    assert main([*args, "--docs", str(docs)]) == 0
    text = (docs / "benchmarks.md").read_text()
    assert "<!-- bench:build -->\nkept\n<!-- /bench:build -->" in text
    assert "<!-- bench:build-polygon -->" in text and "## build-polygon" in text
    assert "--recipe polygon" in text
    assert "- By aperture: circle 1 of 1" in text and "; polygon " in text and " of 2 (min " in text
