"""Smoke test of ``datagen bench sampler`` on a tiny scene: it measures and writes its section where told."""
from datagen.cli import main


def test_bench_sampler_writes_its_section_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["bench", "sampler", "--size", "48", "--K-max", "4", "--foregrounds-count", "2", "--repeats", "2"]
    assert main(args) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:sampler -->" in text and "| sample + composite (whole scene) |" in text
    docs = tmp_path / "docs"
    assert main([*args, "--docs", str(docs)]) == 0
    assert "<!-- bench:sampler -->" in (docs / "benchmarks.md").read_text()
