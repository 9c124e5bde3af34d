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


def test_bench_build_times_grid_fair_up_its_ladder_beside_our_tracer(tmp_path, monkeypatch):
    """Every variant gets our re-render's CPU and grid-fair's least grid reaching the target, in the
    table and in the two comparisons (per variant, and one grid for all)."""
    monkeypatch.chdir(tmp_path)
    args = ["bench", "build", "--scenes", "1", "--size", "32", "--workers", "1",
            "--set", "variants=2", "--set", "scene.n_foregrounds=2", "--set", "lens.K_max=6.0",
            "--set", 'lens.K={dist="uniform", low=2.0, high=6.0}', "--set", "corruption.count=1",
            "--compare-quality", "0", "--reference-factor", "2", "--compare-grid", "3,5,9,15,31"]
    assert main([*args, "--docs", str(tmp_path / "docs")]) == 0
    text = (tmp_path / "docs" / "benchmarks.md").read_text()
    assert "up the ladder 3,5,9,15,31: " in text and " of 2 reach 45 dB." in text
    assert "| ours CPU s | grid-fair grid | grid-fair dB | grid-fair CPU s |" in text
    rows = [line.split(" | ") for line in text.splitlines() if line.startswith("| 0 | ")]
    assert len(rows) == 2
    for row in rows:  # ours' CPU, then a grid of the ladder (or its last, never reaching the target)
        assert float(row[-4]) > 0 and row[-3].split(" ")[0] in {f"{g}x{g}" for g in (3, 5, 9, 15, 31)}
        assert (float(row[-2]) >= 45.0) != row[-3].endswith("(never)")


def test_bench_build_rejects_a_bad_grid_ladder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for ladder in ("9,5", "x", "1,3"):
        assert main(["bench", "build", "--scenes", "1", "--size", "32", "--compare-grid", ladder]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--compare-grid" in err[0] and "ascending" in err[0]
    assert not (tmp_path / "docs").exists()


def test_grid_fair_comparison_counts_variants_no_grid_serves_and_sums_cpu():
    """The report's arithmetic on made-up checks: one variant never reaches the target; the one grid
    for all is the largest least grid, over the variants some grid serves."""
    from datagen.bench.build import BuildResult, GridRung, VariantCheck

    def check(variant, ours, rungs):
        return VariantCheck(scene=0, variant=variant, gamma=2.2, K=10.0, blades=0, max_abs_defocus=5.0,
                            arnet_scale=1.0, iunet_steps=1, rays_per_pixel=10.0, estimated_db=46.0,
                            measured_db=45.5, cpu_seconds=ours, grid_rungs=tuple(GridRung(*r) for r in rungs))

    checks = [check(0, 1.0, [(5, 13, 0.1, 40.0), (9, 49, 0.5, 46.0)]),
              check(1, 2.0, [(5, 13, 0.2, 47.0), (9, 49, 0.8, 48.0)]),
              check(2, 4.0, [(5, 13, 0.3, 30.0), (9, 49, 1.0, 41.0)])]
    result = BuildResult(command="c", recipe_name="default", recipe_line="r", scenes=1, workers=1,
                         wall_seconds=1.0, load=(0.0, 0.0), cores=2, stages=[("raytrace", 1.0, 1.0)],
                         variants=checks, target_db=45.0, reference_factor=8.0, compare_grids=(5, 9))
    text = result.markdown()
    assert "2 of 3 reach 45 dB" in text
    # Least grids: 9x9 at 0.5 s against 1.0, 5x5 at 0.2 against 2.0: summed 0.7 against 3.
    assert "median 0.30x (0.10-0.50x)" in text and "summed **0.7 against 3 CPU s, 0.23x**" in text
    # One grid: 9x9 over variants 0 and 1, 0.5 + 0.8 against 3.
    assert "9x9, the largest of those least grids, on the 2 variants" in text
    assert "grid-fair **1.3 CPU s against our 3, 0.43x**" in text and "the other 1 stay below 45 dB" in text
    assert "| 9x9 (never) | 41 | 1 |" in text
