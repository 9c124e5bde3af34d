"""Alg. 2 + Alg. 3 (renderers.scatter) against the scatter-form reference and closed forms."""
import math

import numba
import numpy as np
import pytest

from renderers import scatter
from renderers.errors import InvalidInput
from renderers.scatter import scatter_render
from renderers.scatter_reference import scatter_render_reference
from renderers.scene import Aperture

APERTURES = [Aperture(), Aperture(blades=6, rotation=0.3), Aperture(blades=5, rotation=1.0)]


def random_scene(seed, height=23, width=29, max_radius=7.0, in_focus_fraction=0.2):
    rng = np.random.default_rng(seed)
    image = (rng.random((height, width, 3)) * 2.0).astype(np.float32)
    defocus = rng.uniform(-max_radius, max_radius, (height, width)).astype(np.float32)
    defocus[rng.random((height, width)) < in_focus_fraction] = 0.0
    return image, defocus


@pytest.mark.parametrize("aperture", APERTURES, ids=["circle", "hexagon", "pentagon"])
def test_fast_equals_scatter_reference(aperture):
    image, defocus = random_scene(1)
    bokeh, dilated = scatter_render(image, defocus, 2.2, aperture)
    ref_bokeh, ref_dilated = scatter_render_reference(image, defocus, 2.2, aperture)
    assert np.abs(bokeh - ref_bokeh).max() < 1e-5
    assert np.array_equal(dilated, ref_dilated)


@pytest.mark.parametrize("blurred_radius", [30.0, 200.0])
def test_truncated_tail_is_below_one_millionth(blurred_radius):
    # The worst case for cutting the tail: a strongly blurred pixel whose own
    # weight is small, ringed by sharp sources whose tails it loses.
    image = np.zeros((31, 31, 3), np.float32)
    image[::2, ::2] = 1.0
    defocus = np.full((31, 31), 0.05, np.float32)
    defocus[14:17, 14:17] = blurred_radius
    bokeh, _ = scatter_render(image, defocus, 1.0)
    untruncated, _ = scatter_render_reference(image, defocus, 1.0, tail=12.0)
    assert np.abs(bokeh - untruncated).max() < 1e-6


@pytest.mark.parametrize("gamma", [1.0, 2.2, 5.0])
def test_in_focus_returns_input_exactly(gamma):
    image, _ = random_scene(2)
    image[0, 0] = 40.0   # HDR
    bokeh, dilated = scatter_render(image, np.zeros(image.shape[:2], np.float32), gamma)
    assert np.array_equal(bokeh, image)
    assert np.array_equal(dilated, np.zeros(image.shape[:2], np.float32))


@pytest.mark.parametrize("aperture", APERTURES, ids=["circle", "hexagon", "pentagon"])
def test_uniform_image_stays_uniform(aperture):
    _, defocus = random_scene(3, max_radius=9.0)
    image = np.full(defocus.shape + (3,), 0.7, np.float32)
    bokeh, _ = scatter_render(image, defocus, 2.2, aperture)
    assert np.abs(bokeh - 0.7).max() < 1e-6


def test_gamma_one_is_a_weighted_mean_in_display_space():
    # With gamma = 1 the output is a convex combination of the inputs; a
    # radius far beyond the frame gives every pixel the same, flat weight, so
    # every pixel becomes the image mean (the step is 1 - 1e-9 everywhere).
    image, _ = random_scene(4, height=6, width=7)
    defocus = np.full((6, 7), 100.0, np.float32)
    bokeh, dilated = scatter_render(image, defocus, 1.0)
    np.testing.assert_allclose(bokeh, np.broadcast_to(image.mean(axis=(0, 1)), bokeh.shape), atol=1e-6)
    assert np.all(dilated == 100.0)


def test_gamma_five_linearises_before_blending():
    image, _ = random_scene(4, height=6, width=7)
    defocus = np.full((6, 7), -100.0, np.float32)
    bokeh, _ = scatter_render(image, defocus, 5.0)
    expected = ((image.astype(np.float64) ** 5).mean(axis=(0, 1))) ** (1 / 5)
    np.testing.assert_allclose(bokeh, np.broadcast_to(expected, bokeh.shape), rtol=1e-5)


def test_many_blades_equal_the_circle():
    image, defocus = random_scene(5)
    circle, circle_dilated = scatter_render(image, defocus, 2.2, Aperture())
    polygon, polygon_dilated = scatter_render(image, defocus, 2.2, Aperture(blades=4000, rotation=0.4))
    # 1 - cos(pi / 4000) = 3e-7: the rim moves by < 2e-6 px at r = 7.
    assert np.abs(circle - polygon).max() < 1e-5
    assert np.array_equal(circle_dilated, polygon_dilated)


def test_polygon_orientation_follows_eq33():
    # A square (4 blades) with a vertex at angle -rotation = 0 reaches 5 px
    # along +x from an isolated source but only 5 cos(pi/4) = 3.5 px along
    # the diagonal's edge middle; Alg. 3 marks exactly the hard polygon.
    defocus = np.zeros((21, 21), np.float32)
    defocus[10, 10] = 5.5
    _, dilated = scatter_render(np.ones((21, 21, 3), np.float32), defocus, 1.0, Aperture(blades=4))
    marked = dilated == 5.5
    assert marked[10, 15] and marked[10, 5] and marked[15, 10] and marked[5, 10]
    assert not marked[14, 14] and marked[12, 12]


def test_dilated_defocus_against_brute_force():
    image, defocus = random_scene(6, height=13, width=11, max_radius=5.0)
    _, dilated = scatter_render(image, defocus, 2.2)
    height, width = defocus.shape
    expected = defocus.copy()
    for y in range(height):
        for x in range(width):
            for source_y in range(height):
                for source_x in range(width):
                    if math.hypot(x - source_x, y - source_y) < abs(defocus[source_y, source_x]):
                        expected[y, x] = max(expected[y, x], defocus[source_y, source_x])
    assert np.array_equal(dilated, expected)
    assert np.all(dilated >= defocus)


def test_dilated_equals_defocus_where_nothing_larger_reaches():
    defocus = np.full((20, 24), -3.0, np.float32)
    defocus[5, 6] = 4.0
    _, dilated = scatter_render(np.ones((20, 24, 3), np.float32), defocus, 2.2)
    yy, xx = np.mgrid[:20, :24]
    reached = np.hypot(xx - 6, yy - 5) < 4.0
    assert np.all(dilated[reached] == 4.0)
    # Elsewhere the largest S that reaches is the pixel's own (negative) value, not 0.
    assert np.all(dilated[~reached] == -3.0)


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1)])
def test_tiny_images(shape):
    rng = np.random.default_rng(7)
    image = rng.random(shape + (3,)).astype(np.float32)
    defocus = rng.uniform(-20, 20, shape).astype(np.float32)
    bokeh, dilated = scatter_render(image, defocus, 2.2, Aperture(blades=6))
    ref_bokeh, ref_dilated = scatter_render_reference(image, defocus, 2.2, Aperture(blades=6))
    assert np.abs(bokeh - ref_bokeh).max() < 1e-5
    assert np.array_equal(dilated, ref_dilated)
    if shape == (1, 1):
        assert np.array_equal(bokeh, image)


def test_nan_free_for_extreme_radii():
    image, defocus = random_scene(8, height=9, width=10)
    defocus[::3] = 1e30
    defocus[1::3] = 1e-30
    bokeh, dilated = scatter_render(image, defocus, 5.0)
    assert np.all(np.isfinite(bokeh)) and np.all(np.isfinite(dilated))


def test_result_does_not_depend_on_thread_count():
    image, defocus = random_scene(9, height=40, width=33, max_radius=12.0)
    previous = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = scatter_render(image, defocus, 2.2, Aperture(blades=7))
        numba.set_num_threads(previous)
        many = scatter_render(image, defocus, 2.2, Aperture(blades=7))
    finally:
        numba.set_num_threads(previous)
    assert np.array_equal(one[0], many[0]) and np.array_equal(one[1], many[1])


@pytest.mark.parametrize("aperture", APERTURES[:2], ids=["circle", "hexagon"])
def test_blocks_of_output_rows_do_not_change_the_result(aperture, monkeypatch):
    # Blocks of 3 rows: most sources light rows of several blocks, and rows
    # dy below and above a source fall into different blocks.
    image, defocus = random_scene(10, height=31, width=17, max_radius=9.0)
    whole = scatter_render(image, defocus, 2.2, aperture)
    monkeypatch.setattr(scatter, "BLOCK_BYTES", 3 * 17 * scatter.block_bytes_per_pixel(17))
    blocks = scatter_render(image, defocus, 2.2, aperture)
    assert np.array_equal(whole[0], blocks[0]) and np.array_equal(whole[1], blocks[1])


def _wide(rng, shape, decades):
    """Normal values times 10^k, k uniform in [-decades, decades): magnitudes so far apart that any change
    in the order or fusing of the float operations changes the rounded sums."""
    return rng.normal(size=shape) * 10.0 ** rng.integers(-decades, decades, shape)


@numba.njit
def _add_each_scaled(sums, indices, scales, lights):
    for term in range(indices.shape[0]):
        scatter._add_scaled_light(sums, indices[term], scales[term], lights, 4 * term)


def test_vector_light_update_equals_the_scalar_statements():
    # Alg. 2's sums are float64 C += step * light per channel; the 4-wide update must round
    # exactly as that (no FMA contraction), including a negative scale and overlapping quads.
    rng = np.random.default_rng(12)
    sums = _wide(rng, 40, 8)
    indices = rng.integers(0, 37, 500)
    scales = _wide(rng, 500, 6)
    lights = _wide(rng, (500, 4), 6)
    expected = sums.copy()
    for index, scale, light in zip(indices, scales, lights):
        for channel in range(4):
            expected[index + channel] = expected[index + channel] + scale * light[channel]
    _add_each_scaled(sums, indices, scales, lights.reshape(-1))
    assert np.array_equal(sums, expected)


@numba.njit
def _add_each_scaled_twice_and_four(sums, indices, scales, lights):
    for term in range(indices.shape[0]):
        first, second, third, fourth = indices[term]
        if term % 2:
            scatter._add_scaled_light_twice(sums, first, second, scales[term], lights, 4 * term)
        else:
            scatter._add_scaled_light_four(sums, first, second, third, fourth, scales[term], lights, 4 * term)


def test_shared_product_light_updates_equal_the_scalar_statements():
    # A circle's band adds one product step * light to two or four pixels: each sum must be
    # what the scalar statements give, one multiply per term and the product added unchanged.
    rng = np.random.default_rng(13)
    sums = _wide(rng, 80, 8)
    indices = np.stack([rng.choice(19, 4, replace=False) * 4 for _ in range(300)])
    scales = _wide(rng, 300, 6)
    lights = _wide(rng, (300, 4), 6)
    expected = sums.copy()
    for term, (targets, scale, light) in enumerate(zip(indices, scales, lights)):
        for index in targets[:2] if term % 2 else targets:
            for channel in range(4):
                expected[index + channel] = expected[index + channel] + scale * light[channel]
    _add_each_scaled_twice_and_four(sums, indices, scales, lights.reshape(-1))
    assert np.array_equal(sums, expected)


@pytest.mark.parametrize("image, defocus, gamma, message", [
    (np.zeros((4, 4, 3)), np.zeros((4, 5)), 2.2, "shape"),
    (np.zeros((4, 4)), np.zeros((4, 4)), 2.2, "(H, W, 3)"),
    (np.zeros((4, 4, 3)), np.full((4, 4), np.nan), 2.2, "NaN"),
    (-np.ones((4, 4, 3)), np.zeros((4, 4)), 2.2, "negative"),
    (np.zeros((4, 4, 3)), np.zeros((4, 4)), 0.5, "gamma"),
])
def test_bad_input_is_one_clear_error(image, defocus, gamma, message):
    with pytest.raises(InvalidInput, match=message.replace("(", r"\(").replace(")", r"\)")):
        scatter_render(image, defocus, gamma, Aperture())


@numba.njit
def _add_each_core_span(differences, firsts, ends, lights):
    for term in range(firsts.shape[0]):
        scatter._add_core_span(differences, firsts[term], ends[term], lights, 4 * term)


def test_core_span_update_equals_the_scalar_statements():
    # A core span adds its light at its first pixel and subtracts it past its last, per channel.
    rng = np.random.default_rng(14)
    differences = _wide(rng, 64, 8)
    firsts = rng.integers(0, 8, 300) * 4
    ends = firsts + rng.integers(1, 8, 300) * 4
    lights = _wide(rng, (300, 4), 6)
    expected = differences.copy()
    for first, end, light in zip(firsts, ends, lights):
        for channel in range(4):
            expected[first + channel] = expected[first + channel] + light[channel]
            expected[end + channel] = expected[end + channel] - light[channel]
    _add_each_core_span(differences, firsts, ends, lights.reshape(-1))
    assert np.array_equal(differences, expected)
