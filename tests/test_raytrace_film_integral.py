"""The tracer's exact shortcuts against the plain tracer (``RayBudget(exact=False)``), which shares
none of them, at a much higher budget with another seed: the film offset integrated out per
aperture point (``kernel._film_integrated_ray``) and the pixels whose rays all see one layer
(``planner.sole_visible_layer``)."""
import math

import numba
import numpy as np
import pytest

from datagen.metrics import display_clipped
from renderers.aperture import sample_aperture
from renderers.raytrace import RayBudget, render
from renderers.raytrace.kernel import CELL_LAYERS, _fill_slots, _film_integrated_ray, _trace_ray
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


@numba.njit
def _film_means(col, row, ux, uy, count, texels, slot_start, slot_grid, slot_plane, slot_block_start, slot_box, K,
                blocks, side):
    """Per aperture point u: the film-integrated ray at the centre of the pixel square, and the means over a
    side x side midpoint grid of film points of the film-integrated ray and of the plain ray (r, g, b, coverage)."""
    cell_texel = np.empty((CELL_LAYERS, 4), np.int64)
    cell_split = np.empty((CELL_LAYERS, 2))
    cell_sorted = np.empty((2, CELL_LAYERS))
    integrated, plain = np.zeros(4), np.zeros(4)
    r, g, b, c, _ = _film_integrated_ray(col, row, col + 0.5, row + 0.5, ux, uy, count, texels, slot_start,
                                         slot_grid, slot_plane, slot_block_start, slot_box, K, blocks, cell_texel,
                                         cell_split, cell_sorted)
    centre = np.array((r, g, b, c))
    weight = 1.0 / side ** 2
    for i in range(side):
        for j in range(side):
            x, y = col + (i + 0.5) / side, row + (j + 0.5) / side
            r, g, b, c, _ = _film_integrated_ray(col, row, x, y, ux, uy, count, texels, slot_start, slot_grid,
                                                 slot_plane, slot_block_start, slot_box, K, blocks, cell_texel,
                                                 cell_split, cell_sorted)
            integrated += np.array((r, g, b, c)) * weight
            r, g, b, c, _ = _trace_ray(x, y, ux, uy, 0, count, texels, slot_start, slot_grid, slot_plane, slot_box, K)
            plain += np.array((r, g, b, c)) * weight
    return centre, integrated, plain


@pytest.mark.parametrize("tilt", [0.0, 0.004], ids=["fronto-parallel", "tilted background"])
def test_film_integral_through_mattes_is_the_film_mean_of_plain_rays(tilt):
    # Three mattes of random alpha (0, 0.4, 0.7 or 1 per texel: every block kind, chains of up to 4
    # partly covered blocks) over a textured opaque background. Per aperture point u, the film-integrated
    # ray's mean over the pixel square is the plain rays' mean over it; with fronto-parallel layers
    # alone it needs no film point (the same value anywhere in the square).
    rng = np.random.default_rng(3)

    def matte(size, offset, depth):
        rgba = np.zeros((size, size, 4), np.float32)
        rgba[..., 3] = rng.choice([0.0, 0.4, 0.7, 1.0], (size, size))
        rgba[..., :3] = rng.random((size, size, 3)) * 3.0 * rgba[..., 3:]
        return Layer(rgba, offset, (0.0, 0.0, depth))

    back = np.ones((60, 60, 4), np.float32)
    back[..., :3] = rng.random((60, 60, 3)) * 2.0
    scene = Scene(24, 24, (matte(14, (4, 5), 0.9), matte(16, (6, 3), 0.8), matte(12, (8, 9), 0.7),
                           Layer(back, (-18, -18), (tilt, -0.5 * tilt, 0.3))))
    lens = Lens(K=10.0, focus_disparity=0.55, aperture=Aperture())
    layers = pack_layers(scene)
    count = layers.count
    slot_start, slot_block_start = np.empty(count, np.int64), np.empty(count, np.int64)
    slot_grid, slot_plane, slot_box = np.empty((count, 4), np.int64), np.empty((count, 3)), np.empty((count, 4))
    side = 256
    worst, cells = 0.0, 0
    for _ in range(60):
        col, row = (int(v) for v in rng.integers(6, 18, 2))
        _fill_slots(row, col, count, np.arange(count), layers.start, layers.grid, layers.plane, layers.block_start,
                    lens.K, lens.focus_disparity, slot_start, slot_grid, slot_plane, slot_block_start, slot_box)
        if tilt == 0.0:
            # u on a 1/64 lattice: every layer's defocus (3.5, 2.5, 1.5, -2.5 px) times u puts its texel
            # switches on multiples of 1/128 of the square, so the midpoint grid's mean is exact.
            ux, uy = 1.0, 1.0
            while ux * ux + uy * uy > 1.0:
                ux, uy = (int(v) / 64.0 for v in rng.integers(-64, 65, 2))
        else:
            ux, uy = sample_aperture(*rng.random(2), 0, np.zeros((2, 2)))
        centre, integrated, plain = _film_means(col, row, ux, uy, count, layers.texels, slot_start, slot_grid,
                                                slot_plane, slot_block_start, slot_box, lens.K, layers.blocks, side)
        if tilt == 0.0:
            np.testing.assert_allclose(plain, centre, rtol=0, atol=1e-9)  # up to the rounding of 65,536 terms
            np.testing.assert_allclose(integrated, centre, rtol=0, atol=1e-9)
        else:  # the grid errs by at most a row or column of film points per texel switch
            assert np.abs(integrated - plain).max() < 8 * 3.0 / side, (col, row, ux, uy, integrated, plain)
        worst = max(worst, float(np.abs(integrated - plain).max()))
        cells += bool(np.abs(plain - centre).max() > 0.0)
    assert cells > 30 and worst > 0.0  # most rays meet a partly covered block on the way
