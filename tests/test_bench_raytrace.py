"""Smoke test of ``datagen bench raytrace`` on a tiny benchmark scene: it measures and writes its section."""
from datagen.cli import main


def test_bench_raytrace_writes_its_section_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "raytrace", "--size", "24", "--calibration-size", "24"]) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:raytrace -->" in text and "ns per ray" in text and "ns per layer visit" in text
    for heading in ("Rays to a target", "Calibration of the error estimate", "Near-focus textured plane"):
        assert heading in text
    assert "fewer rays than fixed quality 0.25" in text
