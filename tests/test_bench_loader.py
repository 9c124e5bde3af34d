"""Smoke test of ``datagen bench loader`` on tiny scenes: it measures both sources and writes its section."""
import pytest

pytest.importorskip("torch")

from datagen.cli import main  # noqa: E402


def test_bench_loader_writes_its_section_where_told(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "loader", "--scenes", "1", "--size", "48", "--crop", "8", "--items", "10"]) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:loader -->" in text
    for source in ("exr", "packed"):
        for network in ("arnet", "iunet"):
            assert f"| {source} | {network} | 0 |" in text and f"| {source} | {network} | 0.5 |" in text
    assert "Packed over EXR, per core:" in text


def test_bench_loader_refuses_an_odd_crop(tmp_path, capsys):
    assert main(["bench", "loader", "--crop", "7", "--no-write"]) == 2
    assert "even size" in capsys.readouterr().err
