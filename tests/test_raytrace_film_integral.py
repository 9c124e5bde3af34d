"""The tracer's exact shortcuts against the plain tracer (``RayBudget(exact=False)``), which shares
none of them, at a much higher budget with another seed: the film offset integrated out per
aperture point (``kernel._film_integrated_ray``) and the pixels whose rays all see one layer
(``planner.sole_visible_layer``)."""
import math

import numpy as np
import pytest

from datagen.metrics import display_clipped
from renderers.raytrace import RayBudget, render
from renderers.raytrace.layers import pack_layers
from renderers.raytrace.planner import plan_work
from renderers.scene import Aperture, Layer, Lens, Scene


def _layered_scene(size: int = 48, seed: int = 5) -> tuple[Scene, Lens]:
    """A tilted textured background, an opaque textured fronto-parallel square with a soft matte
    rim, a half-transparent disc and a clear layer that reaches everything in front of them."""
    rng = np.random.default_rng(seed)
    back = np.ones((size + 40, size + 40, 4), np.float32)
    back[..., :3] = rng.random((size + 40, size + 40, 3)) ** 2 * 3.0
    square = np.zeros((28, 28, 4), np.float32)
    square[..., 3] = 1.0
    square[0, :, 3] = square[-1, :, 3] = square[:, 0, 3] = square[:, -1, 3] = 0.5  # matte rim
    square[..., :3] = rng.random((28, 28, 3)).astype(np.float32) * square[..., 3:]
    yy, xx = np.mgrid[:14, :14]
    disc = np.zeros((14, 14, 4), np.float32)
    disc[..., 3] = np.where((yy - 6.5) ** 2 + (xx - 6.5) ** 2 <= 36, 0.5, 0.0)
    disc[..., 0] = disc[..., 3] * 2.0
    clear = np.zeros((size, size, 4), np.float32)
    clear[0, 0] = (0.0, 0.0, 0.5, 1.0)  # one opaque corner texel: the layer is not empty
    layers = (Layer(clear, (0, 0), (0.0, 0.0, 0.95)), Layer(disc, (30, 4), (0.0, 0.0, 0.8)),
              Layer(square, (10, 14), (0.0, 0.0, 0.62)),
              Layer(back, (-20, -20), (0.002, -0.0015, 0.3)))
    return Scene(size, size, layers), Lens(K=12.0, focus_disparity=0.55, gamma=2.2, aperture=Aperture())


def _reference(scene, lens):
    return render(scene, lens, RayBudget(quality=48.0, seed=4242, exact=False))


@pytest.mark.parametrize("aperture", [Aperture(), Aperture(6, 0.3)], ids=["circle", "6-blade"])
def test_shortcuts_are_unbiased_and_less_noisy_than_plain_rays_at_equal_budget(aperture):
    scene, lens = _layered_scene()
    lens = Lens(K=lens.K, focus_disparity=lens.focus_disparity, gamma=lens.gamma, aperture=aperture)
    reference = _reference(scene, lens)
    truth = display_clipped(reference.linear, lens.gamma)
    noise = np.sqrt(np.mean(reference.error_estimate.astype(np.float64) ** 2))
    linear, display = {}, {}
    for exact in (True, False):
        result = render(scene, lens, RayBudget(quality=1.0, seed=7, exact=exact))
        linear[exact] = result.linear.astype(np.float64) - reference.linear
        display[exact] = np.sqrt(np.mean((display_clipped(result.linear, lens.gamma) - truth) ** 2))
    # Unbiased: the mean signed linear error (both renders' noise, so its RMS bounds the spread of
    # each value) is within 3 standard errors of 0. Display errors are not: D is non-linear.
    spread = np.sqrt(np.mean(linear[True] ** 2))
    assert abs(linear[True].mean()) < 3.0 * spread / math.sqrt(linear[True].size)
    # And worth it: the same pilot density with the shortcuts errs far less than plain rays.
    assert display[True] < 0.7 * display[False]
    # Pixel by pixel, at 8x the rays: the difference is the two renders' noise (their estimates),
    # nothing more; a shortcut that shifted or reweighted texels would leave a floor here.
    finer = render(scene, lens, RayBudget(quality=8.0, seed=8))
    difference = display_clipped(finer.linear, lens.gamma) - truth
    expected = np.sqrt(np.mean(finer.error_estimate.astype(np.float64) ** 2) + noise ** 2)
    assert np.sqrt(np.mean(difference ** 2)) < 1.3 * expected


def test_pixels_that_see_one_opaque_layer_are_exact_and_match_plain_rays():
    scene, lens = _layered_scene()
    plan, work = plan_work(scene.width, scene.height, pack_layers(scene), lens, RayBudget())
    sole = work.sole
    # The square (layer 2, columns 10-37, rows 14-41, S = K (0.62 - 0.55) = 0.84 px) seen alone
    # at least 1 + ceil(S) px inside its half-transparent rim, where the background shows, and
    # beyond the disc's reach (columns >= 26 down to row 21).
    inside = np.zeros(sole.shape, bool)
    inside[17:39, 13:35] = True
    inside[17:22, 26:] = False
    assert (sole[inside] == 2).all() and (sole[14, 10:38] == -2).all() and (sole[41, 10:38] == -2).all()
    # The half-transparent disc (S = 3 px) never hides the background: its pixels keep compositing.
    assert (sole[6:16, 32:42] == -2).all()
    # The tilted background alone where nothing else is near; the clear layer's opaque corner
    # texel (S = 4.8 px) keeps the corner compositing.
    assert (sole[8:12, 0:20] == 3).all() and (sole[:5, :5] == -2).all()
    result = render(scene, lens, RayBudget(seed=3))
    exact = (work.samples == 0) & (sole == 2)
    assert exact[inside].all() and not result.error_estimate[exact].any()
    reference = _reference(scene, lens)
    error = display_clipped(result.linear, lens.gamma) - display_clipped(reference.linear, lens.gamma)
    # The exact pixels agree with the independent plain render within its own noise.
    noise = reference.error_estimate[exact]
    assert np.sqrt(np.mean(error[exact] ** 2)) < 2.0 * np.sqrt(np.mean(noise ** 2))


def test_bilinear_footprint_value_is_the_scalar_weighted_sum_bit_for_bit():
    """The 4-lane bilinear (``kernel._bilinear_rgb``) gives per channel exactly the float64 sum
    w00 t00 + w01 t01 + w10 t10 + w11 t11, left to right, that the scalar expression gives."""
    import numba

    from renderers.raytrace.kernel import _bilinear_rgb

    @numba.njit
    def vector(texels, top, bottom, wx, wy):
        return _bilinear_rgb(texels, top, bottom, wx, wy)

    rng = np.random.default_rng(3)
    width = 7
    texels = (rng.random((width * 5, 4)) * rng.choice([1e-3, 1.0, 40.0], (width * 5, 1))).astype(np.float32)
    for _ in range(200):
        top = int(rng.integers(0, width * 4 - 1))
        wx, wy = rng.random(2)
        w00, w01, w10, w11 = (1.0 - wx) * (1.0 - wy), wx * (1.0 - wy), (1.0 - wx) * wy, wx * wy
        t = texels.astype(np.float64)
        expected = [w00 * t[top, c] + w01 * t[top + 1, c] + w10 * t[top + width, c] + w11 * t[top + width + 1, c]
                    for c in range(3)]
        assert vector(texels, top, top + width, wx, wy) == tuple(expected)
