"""``datagen bench realism``: its estimators against known answers, and a smoke run that writes its report."""
import numpy as np
import pytest

from datagen.bench.realism import depth_edges, gradient_kurtosis, spectrum_slope
from datagen.cli import main


@pytest.mark.parametrize("beta", [1.0, 2.0, 3.0])
def test_spectrum_slope_recovers_the_exponent_of_power_law_noise(beta):
    # Gaussian noise shaped to power |f|^-beta: the estimator must return -beta.
    rng = np.random.default_rng(int(beta))
    size = 256
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(size), np.fft.fftfreq(size)))
    f[0, 0] = 1.0
    spectrum = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) * f ** (-beta / 2)
    image = np.real(np.fft.ifft2(spectrum))
    assert spectrum_slope(image) == pytest.approx(-beta, abs=0.15)


def test_gradient_kurtosis_is_zero_for_gaussian_and_three_for_laplacian_steps():
    rng = np.random.default_rng(0)
    # One row whose log(Y' + 1/255) is a random walk: its differences are exactly the steps.
    for steps, excess in ((rng.standard_normal(200_000), 0.0), (rng.laplace(size=200_000), 3.0)):
        luma = np.exp(np.cumsum(1e-3 * steps))[None] - 1 / 255
        assert gradient_kurtosis(luma) == pytest.approx(excess, abs=0.1)


def test_depth_edges_mark_both_sides_of_a_layer_change():
    ids = np.zeros((6, 6), np.int32)
    ids[:, 3:] = 1
    edges = depth_edges(ids)
    assert edges[:, 2:4].all() and not edges[:, :2].any() and not edges[:, 4:].any()


def test_bench_realism_writes_its_report_and_montage_where_told(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["bench", "realism", "--size", "48", "--scenes", "1", "--no-families"]
    assert main([*args, "--docs", str(tmp_path / "docs")]) == 0
    text = (tmp_path / "docs" / "realism.md").read_text()
    assert "<!-- bench:realism -->" in text and "| photographs (12) |" in text and "| default recipe |" in text
    assert "spectrum slope: default median" in text
    montage = (tmp_path / "docs" / "realism-montage.png").read_bytes()
    assert montage.startswith(b"\x89PNG") and not (tmp_path / "benchmarks.md").exists()
