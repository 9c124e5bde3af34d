"""Smoke test of ``datagen bench classical`` on a tiny frame: fast and reference agree, the report is written."""
from datagen.cli import main


def test_bench_classical_measures_and_writes_its_section(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "classical", "--size", "32", "--radius", "3", "--repeats", "1"]) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:classical -->" in text and "## Classical renderer" in text
    rows = [line for line in text.splitlines() if line.startswith("| worst case")]
    assert len(rows) == 2
    circle = rows[0].split("|")
    assert float(circle[-2]) < 1e-5  # max abs difference between Alg. 2 and its NumPy reference
