"""The Mitsuba 3 reference against closed forms, and the bias check against our tracer.

Runs on whatever variant ``datagen.verify.mitsuba_runtime`` finds (llvm_ad_rgb
with libLLVM >= 19, else scalar_rgb); nothing here skips.
"""
import math

import numpy as np
import pytest

from datagen.cli import main
from datagen.io.scene_file import save_scene
from datagen.verify import mitsuba as experiment
from renderers.composite import composite_all_in_focus
from renderers.errors import InvalidInput
from datagen.verify.mitsuba_runtime import MIN_LLVM_MAJOR, VARIANTS, find_libllvm, llvm_major, load_mitsuba
from renderers.mitsuba_ref import MitsubaBudget, render_mitsuba
from renderers.scene import Aperture, Layer, Lens, Scene


def _mitsuba():
    """Mitsuba configured the project's way (LLVM if usable, else scalar_rgb)."""
    return load_mitsuba()[0]


def _opaque(height, width, rgb):
    rgba = np.ones((height, width, 4), np.float32)
    rgba[..., :3] = rgb
    return rgba


def _letter_f(colour=(1.0, 0.2, 0.05)):
    """An 'F': no mirror or rotation of it maps onto itself."""
    alpha = np.zeros((12, 9), np.float32)
    alpha[1:11, 1:3] = 1.0
    alpha[1:3, 1:8] = 1.0
    alpha[5:7, 1:6] = 1.0
    rgba = np.zeros((12, 9, 4), np.float32)
    rgba[..., :3] = alpha[..., None] * np.asarray(colour, np.float32)
    rgba[..., 3] = alpha
    return rgba


def _textured_background(rng, width, height, margin, plane):
    rgba = _opaque(height + 2 * margin, width + 2 * margin, 0.0)
    rgba[..., :3] = rng.uniform(0.05, 1.0, size=(height + 2 * margin, width + 2 * margin, 3))
    return Layer(rgba, (-margin, -margin), plane, "background")


def _assert_exact_but_for_edge_samples(actual, expected):
    """Equal to 1e-5 except a rare sample within float32 rounding of a texel edge.

    Texel corners go through float32 world coordinates, so a ray within ~1e-6
    px of an edge may read the neighbour texel: allow at most 1 % of pixels.
    """
    off = np.abs(actual - expected).max(axis=-1) > 1e-5
    assert off.mean() < 0.01, f"{off.sum()} of {off.size} pixels differ"


def test_libllvm_discovery_reads_major_versions():
    assert llvm_major("/usr/lib/llvm-19/lib/libLLVM.so.1") == 19
    assert llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    found = find_libllvm()
    assert found is None or llvm_major(found) >= MIN_LLVM_MAJOR


def test_in_focus_render_is_the_composite_and_the_right_way_up():
    """K = 0 with opaque texels only: every pixel sees exactly one texel, no noise at all."""
    rng = np.random.default_rng(1)
    width, height = 40, 30
    scene = Scene(width, height, (
        Layer(_letter_f(), (27, 3), (0.0, 0.0, 0.8), "F off centre"),
        _textured_background(rng, width, height, 4, (0.003, -0.002, 0.3)),
    ))
    expected = composite_all_in_focus(scene).linear
    result = render_mitsuba(scene, Lens(K=0.0, focus_disparity=0.5), MitsubaBudget(spp=4, seed=3), _mitsuba())
    assert result.variant in VARIANTS
    _assert_exact_but_for_edge_samples(result.linear, expected)
    # The check can fail: a mirrored or upside-down image is far off.
    for flipped in (expected[:, ::-1], expected[::-1]):
        assert np.abs(result.linear - flipped).max() > 0.5


def test_in_focus_letter_over_a_blurred_background_keeps_its_orientation():
    rng = np.random.default_rng(2)
    width, height = 40, 30
    letter = Layer(_letter_f(), (27, 3), (0.0, 0.0, 0.8), "F")
    scene = Scene(width, height, (letter, _textured_background(rng, width, height, 8, (0.0, 0.0, 0.3))))
    result = render_mitsuba(scene, Lens(K=12.0, focus_disparity=0.8), MitsubaBudget(spp=16, seed=4), _mitsuba())
    inside = letter.rgba[..., 3] == 1.0  # opaque texels of the focused letter are noise-free
    _assert_exact_but_for_edge_samples(result.linear[3:15, 27:36][inside], letter.rgba[inside][:, :3])
    assert not np.array_equal(inside, inside[:, ::-1]) and not np.array_equal(inside, inside[::-1])


def test_mask_is_premultiplied_over_with_binomial_noise():
    """alpha texels over an opaque layer: mean = composite, variance = alpha (1 - alpha) c_b^2 / spp."""
    width = height = 24
    alpha = np.tile(np.linspace(0.1, 0.9, width, dtype=np.float32), (height, 1))
    front = np.zeros((height, width, 4), np.float32)
    front[..., 0] = 0.5 * alpha
    front[..., 3] = alpha
    back_rgb = np.array([0.0, 1.0, 2.0], np.float32)
    scene = Scene(width, height, (Layer(front, (0, 0), (0.0, 0.0, 0.7)),
                                  Layer(_opaque(height, width, back_rgb), (0, 0), (0.0, 0.0, 0.2))))
    spp = 64
    result = render_mitsuba(scene, Lens(K=0.0, focus_disparity=0.5), MitsubaBudget(spp=spp, seed=5), _mitsuba())
    expected = composite_all_in_focus(scene).linear
    _assert_exact_but_for_edge_samples(result.linear[..., :1], expected[..., :1])  # red is front only
    variance = alpha * (1.0 - alpha) * back_rgb[2] ** 2 / spp
    z_squared = (result.linear[..., 2] - expected[..., 2]) ** 2 / variance
    assert 0.8 < z_squared.mean() < 1.2


def _disc_fraction_left_of(t):
    """Area fraction of the unit disc with first coordinate < t."""
    t = np.clip(t, -1.0, 1.0)
    return 0.5 + (t * np.sqrt(1.0 - t * t) + np.arcsin(t)) / math.pi


@pytest.mark.parametrize("focus_disparity", [0.2, 1.0])
def test_defocused_edge_matches_the_disc_closed_form(focus_disparity):
    """An opaque white half-plane x < 16 at d = 0.6: pixel = mean over its square of the disc fraction.

    Focus behind (0.2) and in front (1.0) of the layer: the blur radius is |K (d - d_f)|.
    """
    width, height, edge, K = 32, 6, 16, 20.0
    margin = 24
    layer = Layer(_opaque(height + 2 * margin, edge + margin, 1.0), (-margin, -margin), (0.0, 0.0, 0.6))
    scene = Scene(width, height, (layer,))
    lens = Lens(K=K, focus_disparity=focus_disparity)
    radius = abs(K * (0.6 - focus_disparity))
    spp = 1024
    profile = render_mitsuba(scene, lens, MitsubaBudget(spp=spp, seed=6), _mitsuba()).linear[..., 0]
    film_x = np.arange(width)[:, None] + (np.arange(4000)[None, :] + 0.5) / 4000

    def chi_squared(assumed_radius):
        expected = _disc_fraction_left_of((edge - film_x) / assumed_radius).mean(axis=1)
        variance = np.maximum(expected * (1.0 - expected), 1e-12) / spp  # each sample is 0 or 1
        blurred = np.broadcast_to((expected > 1e-6) & (expected < 1.0 - 1e-6), profile.shape)
        return float(np.mean((profile - expected) ** 2 / variance, where=blurred))

    assert chi_squared(radius) < 1.5
    assert chi_squared(1.1 * radius) > 3.0  # a 10 % error in the radius is visible


def test_coplanar_layers_composite_in_list_order():
    """Equal disparity is allowed; Mitsuba's ray epsilon would lose the farther one without the push."""
    width = height = 16
    front = np.zeros((height, width, 4), np.float32)
    front[..., 3] = 0.5
    front[..., 0] = 0.5
    scene = Scene(width, height, (Layer(front, (0, 0), (0.0, 0.0, 0.6)),
                                  Layer(_opaque(height, width, (0.0, 1.0, 0.0)), (0, 0), (0.0, 0.0, 0.6))))
    result = render_mitsuba(scene, Lens(K=0.0, focus_disparity=0.5), MitsubaBudget(spp=256, seed=7), _mitsuba())
    assert result.layers_pushed == 1
    assert abs(float(result.linear[..., 1].mean()) - 0.5) < 0.02


def test_scalar_variant_agrees_with_the_composite():
    mitsuba, variant = load_mitsuba("scalar_rgb")
    assert variant == "scalar_rgb"
    scene = Scene(12, 10, (Layer(_letter_f(), (2, -1), (0.0, 0.0, 0.5)),
                           Layer(_opaque(10, 12, 0.25), (0, 0), (0.0, 0.0, 0.1))))
    result = render_mitsuba(scene, Lens(K=0.0, focus_disparity=0.5), MitsubaBudget(spp=4), mitsuba)
    assert result.variant == "scalar_rgb"
    _assert_exact_but_for_edge_samples(result.linear, composite_all_in_focus(scene).linear)


def test_refuses_what_mitsuba_cannot_reproduce():
    layer = Layer(_opaque(4, 4, 1.0), (0, 0), (0.0, 0.0, 0.5))
    with pytest.raises(InvalidInput, match="disc only"):
        render_mitsuba(Scene(4, 4, (layer,)), Lens(K=2.0, focus_disparity=0.5, aperture=Aperture(blades=6)),
                       MitsubaBudget(), _mitsuba())
    at_infinity = Layer(_opaque(4, 4, 1.0), (0, 0), (0.0, 0.0, 0.0))
    with pytest.raises(InvalidInput, match="infinitely far"):
        render_mitsuba(Scene(4, 4, (at_infinity,)), Lens(K=2.0, focus_disparity=0.5), MitsubaBudget(), _mitsuba())
    with pytest.raises(InvalidInput, match="spp"):
        MitsubaBudget(spp=0)


def test_film_shift_perturbation_is_exactly_half_a_pixel():
    """In focus, the shifted film sees half of each of two neighbouring texels."""
    rng = np.random.default_rng(8)
    scene = Scene(10, 6, (_textured_background(rng, 10, 6, 2, (0.004, 0.001, 0.4)),))
    lens = Lens(K=0.0, focus_disparity=0.4)
    shifted = experiment.trace_film_shifted(scene, lens, samples=4).linear
    padded = np.zeros((6, 14, 3), np.float32)
    padded[:, 2:12] = composite_all_in_focus(scene).linear
    padded[:, 12] = scene.layers[0].rgba[2:8, 12, :3]  # the background's texels right of the frame
    np.testing.assert_allclose(shifted, 0.5 * (padded[:, 2:12] + padded[:, 3:13]), atol=1e-6)


def _busy_scene(size, seed):
    """A tilted random texture under three layers of random fractional alpha, no HDR highlights.

    Noise everywhere keeps the MSE ratio steady (sd ~2 % measured at 64 px);
    the sampler's scenes at this size are dominated by a few highlight pixels
    and their ratio wanders by 15-20 % from seed to seed.
    """
    rng = np.random.default_rng(seed)
    margin = size // 2
    layers = []
    for disparity in (0.85, 0.7, 0.55):
        height, width = (int(v) for v in rng.integers(size // 4, size // 2, 2))
        alpha = np.clip(rng.uniform(-0.5, 1.5, (height, width)), 0.0, 1.0).astype(np.float32)
        rgba = np.zeros((height, width, 4), np.float32)
        rgba[..., :3] = alpha[..., None] * rng.uniform(0.2, 1.0, 3).astype(np.float32)
        rgba[..., 3] = alpha
        offset = tuple(int(v) for v in rng.integers(-size // 8, size - width // 2, 2))
        layers.append(Layer(rgba, offset, (0.0, 0.0, disparity)))
    extent = size + 2 * margin
    layers.append(_textured_background(rng, size, size, margin, (0.4 / extent, -0.2 / extent, 0.3)))
    return Scene(size, size, tuple(layers))


@pytest.mark.parametrize("K_fraction, focus_disparity", [(0.2, 0.6), (0.3, 0.1)])
def test_bias_check_passes_and_has_teeth(K_fraction, focus_disparity):
    """d_f among the layers / behind them all: no bias, and a half-pixel film shift is caught."""
    scene = _busy_scene(48, seed=10)
    case = experiment.BiasCase("busy", scene, Lens(K=K_fraction * 48, focus_disparity=focus_disparity), "test")
    result = experiment.run_case(case, spp=128, tracer_samples=16 * 128, teeth=True)
    assert result.comparison.tracer_noise_share < 0.05
    assert result.comparison.passed, result.comparison.ratio
    assert not result.perturbed["film + 1/2 px"].passed
    assert result.perturbed["K x 1.05"].ratio > result.comparison.ratio


def test_verify_command_on_a_scene_file(tmp_path, capsys):
    rng = np.random.default_rng(9)
    scene = Scene(24, 24, (Layer(_letter_f(), (12, 4), (0.0, 0.0, 0.8)),
                           _textured_background(rng, 24, 24, 8, (0.002, 0.001, 0.2))))
    path = tmp_path / "letter.json"
    save_scene(path, scene, Lens(K=8.0, focus_disparity=0.5))
    out = tmp_path / "out"
    status = main(["verify", "mitsuba", "--scenes", "0", "--spp", "256", "--out", str(out), str(path)])
    printed = capsys.readouterr().out
    assert status == 0, printed
    assert "| letter | from file: K=8.0 d_f=0.500 |" in printed
    assert (out / "letter-difference.png").is_file()


@pytest.mark.parametrize("arguments, message", [
    (["--scenes", "0"], "nothing to check"),
    (["--spp", "0"], "--spp 0"),
    (["--scenes", "1", "--size", "4"], "--size 4"),
])
def test_verify_command_refuses_bad_arguments(arguments, message, capsys):
    assert main(["verify", "mitsuba", *arguments]) == 2
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1
