"""Smoke test of ``datagen bench raytrace`` on a tiny benchmark scene: it measures and writes its section."""
from datagen.cli import main


def test_bench_raytrace_writes_its_section_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "raytrace", "--size", "24", "--calibration-size", "24", "--calibration-pairs", "2",
                 "--variant-scenes", "1", "--variant-size", "32"]) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:raytrace -->" in text and "ns per ray" in text and "ns per layer visit" in text
    for heading in ("Rays to a target", "Calibration of the error estimate", "Near-focus textured plane"):
        assert heading in text
    assert "fewer rays than fixed quality 0.25" in text
    # Each synthetic scene and budget over the pairs asked for: their count and the mean's range.
    assert "| HDR 5-50, 6 blades, gamma 2.2 | fixed quality 1 | 2 |" in text
    # The default-recipe calibration: its table, its groups and a verdict on the goal.
    assert "Default-recipe variants: every variant of scenes 0-0 (master seed 2" in text
    assert "| all | 4 |" in text and "On these variants the estimate meets the goal" in text
    assert "the synthetic scenes above: " in text and " at target 45 dB" in text and " at fixed quality 1" in text


def test_bench_raytrace_rejects_a_negative_variant_count(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "raytrace", "--variant-scenes", "-1"]) == 2
    assert "--variant-scenes must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "benchmarks.md").exists()


def test_bench_raytrace_rejects_no_calibration_pairs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "raytrace", "--calibration-pairs", "0"]) == 2
    assert "--calibration-pairs must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "benchmarks.md").exists()
