"""Smoke test of ``datagen bench index`` on a tiny synthetic index: it measures and writes its section."""
from datagen.cli import main


def test_bench_index_writes_its_section_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["bench", "index", "--scenes", "1200", "--index-shard-size", "300", "--jobs", "2",
            "--repeats", "3", "--real-scene-size", "32", "--workdir", str(tmp_path / "work")]
    assert main(args) == 0
    text = (tmp_path / "benchmarks.md").read_text()
    assert "<!-- bench:index -->" in text and "| merge 2 jobs (`datagen merge`) |" in text
    assert "| root MB | < 1 |" in text and "One real scene of the default recipe at 32 px" in text
    assert "| 10^7 | 33334 |" in text  # index shards of 300 scenes at 10^7
    assert not any((tmp_path / "work").iterdir())  # the synthetic dataset is removed
    docs = tmp_path / "docs"
    assert main([*args, "--docs", str(docs)]) == 0
    assert "<!-- bench:index -->" in (docs / "benchmarks.md").read_text()
