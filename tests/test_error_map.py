"""Alg. 1 (renderers.error_map) against closed forms on straight edges."""
import math

import cv2
import numpy as np
import pytest

from renderers.errors import InvalidInput
from renderers.error_map import boundary_threshold, target_error_map


def side_weight(beta, delta2=2 / 3):
    return 0.5 + 0.5 * math.tanh(10 * (delta2 - beta))


def expected_straight_edge(size, edge, r_before, r_after, delta1=4.0):
    """E* across a straight edge between index edge - 1 and edge: both boundary
    lines see (r_before, r_after), so E* = (1 - (l / r_max)^delta1) side(beta)
    with l the distance to the nearer boundary line."""
    r_max = max(r_before, r_after)
    side = side_weight(min(r_before, r_after) / r_max)
    index = np.arange(size)
    distance = np.minimum(np.abs(index - (edge - 1)), np.abs(index - edge))
    return np.where(distance <= r_max, (1 - (distance / r_max) ** delta1) * side, 0.0)


def test_vertical_edge_matches_closed_form():
    disparity = np.full((30, 40), 0.3, np.float32)
    disparity[:, 20:] = 0.7
    defocus = np.where(disparity > 0.5, 2.0, -6.0).astype(np.float32)
    error = target_error_map(disparity, defocus)
    expected = expected_straight_edge(40, 20, 6.0, 2.0)
    np.testing.assert_allclose(error, np.broadcast_to(expected, error.shape), atol=1e-6)


def test_horizontal_edge_matches_closed_form():
    disparity = np.full((40, 30), 0.9, np.float32)
    disparity[25:] = 0.1
    defocus = np.where(disparity > 0.5, 9.5, -1.0).astype(np.float32)
    error = target_error_map(disparity, defocus, delta1=2.0)
    expected = expected_straight_edge(40, 25, 9.5, 1.0, delta1=2.0)
    np.testing.assert_allclose(error, np.broadcast_to(expected[:, None], error.shape), atol=1e-6)


def test_equal_blur_on_both_sides_is_barely_an_error():
    disparity = np.full((20, 20), 0.2, np.float32)
    disparity[:, 10:] = 0.8
    defocus = np.full((20, 20), 5.0, np.float32)
    assert target_error_map(disparity, defocus).max() <= side_weight(1.0) + 1e-7


def test_zero_away_from_depth_edges():
    yy, xx = np.mgrid[:48, :64]
    plane = (0.05 + 0.9 * (xx + 0.5 * yy) / 96).astype(np.float32)   # spans most of [0, 1]
    defocus = (20 * (plane - 0.5)).astype(np.float32)
    assert not target_error_map(plane, defocus).any()
    disc = np.where(np.hypot(xx - 40, yy - 20) < 6, 0.9, plane).astype(np.float32)
    error = target_error_map(disc, (20 * (disc - 0.5)).astype(np.float32))
    far = np.hypot(xx - 40, yy - 20) > 6 + 2 + 20 * (0.9 - 0.5)   # disc + mask width + r_max
    assert error.max() > 0.5 and not error[far].any()


@pytest.mark.parametrize("size", [64, 128])
def test_zeta_is_relative_to_image_size(size):
    # A ramp three full disparity ranges steep (per image size) is below
    # zeta = 4 and above zeta = 2, at any resolution.
    xx = np.arange(size)[None, :].repeat(8, axis=0)
    ramp = np.clip(0.5 + 3.0 * (xx - size / 2) / size, 0.2, 0.8).astype(np.float32)
    defocus = (10 * ramp).astype(np.float32)
    assert not target_error_map(ramp, defocus, zeta=4.0).any()
    assert target_error_map(ramp, defocus, zeta=2.0).any()


def test_random_maps_stay_in_unit_interval():
    rng = np.random.default_rng(0)
    disparity = rng.random((33, 35)).astype(np.float32)
    defocus = rng.uniform(-15, 15, (33, 35)).astype(np.float32)
    error = target_error_map(disparity, defocus)
    assert error.dtype == np.float32 and error.min() >= 0.0 and error.max() <= 1.0
    assert np.all(np.isfinite(error))


def direct_error_map(disparity, defocus, delta1=4.0, delta2=2 / 3, zeta=4.0):
    """Alg. 1 as the paper writes it: every boundary pixel, every pixel of its square, in Python floats."""
    grad_x = cv2.Sobel(disparity, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    grad_y = cv2.Sobel(disparity, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    height, width = disparity.shape
    radius = np.abs(defocus)
    error = np.zeros((height, width), np.float32)
    nearest = lambda value, size: min(max(math.floor(value + 0.5), 0), size - 1)
    for y in range(height):
        for x in range(width):
            gx, gy = float(grad_x[y, x]), float(grad_y[y, x])
            magnitude = math.hypot(gx, gy)
            if not magnitude > boundary_threshold(height, width, zeta):
                continue
            ux, uy = gx / magnitude, gy / magnitude
            r_plus = float(radius[nearest(y + uy, height), nearest(x + ux, width)])
            r_minus = float(radius[nearest(y - uy, height), nearest(x - ux, width)])
            r_max = max(r_plus, r_minus)
            if r_max == 0.0:
                continue
            side = side_weight(min(r_plus, r_minus) / r_max, delta2)
            half = math.floor(r_max)
            for ty in range(max(y - half, 0), min(y + half + 1, height)):
                for tx in range(max(x - half, 0), min(x + half + 1, width)):
                    distance = math.hypot(tx - x, ty - y)
                    if distance <= r_max:
                        error[ty, tx] = max(error[ty, tx], (1.0 - (distance / r_max) ** delta1) * side)
    return error


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_equals_the_direct_evaluation_on_random_layered_maps(seed):
    # Discs of random depth over a tilted plane, random focus: many edges, radii shared and not.
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:40, :44]
    disparity = (0.1 + 0.3 * xx / 44).astype(np.float32)
    for _ in range(6):
        cx, cy, size = rng.uniform(0, 44), rng.uniform(0, 40), rng.uniform(3, 12)
        disparity = np.where(np.hypot(xx - cx, yy - cy) < size, rng.uniform(0.4, 1.0), disparity)
    disparity = disparity.astype(np.float32)
    defocus = (rng.uniform(5, 25) * (disparity - rng.uniform(0, 1))).astype(np.float32)
    delta1 = [4.0, 2.5, 1.0][seed]
    np.testing.assert_array_equal(target_error_map(disparity, defocus, delta1=delta1),
                                  direct_error_map(disparity, defocus, delta1=delta1))


@pytest.mark.parametrize("kwargs, message", [
    (dict(disparity=np.full((4, 4), 1.5)), "normalise"),
    (dict(signed_defocus=np.zeros((4, 5))), "shape"),
    (dict(signed_defocus=np.full((4, 4), np.inf)), "NaN or infinite"),
    (dict(delta1=0.0), "delta1"),
    (dict(zeta=-1.0), "zeta"),
])
def test_bad_input_is_one_clear_error(kwargs, message):
    arguments = dict(disparity=np.zeros((4, 4)), signed_defocus=np.zeros((4, 4)))
    arguments.update(kwargs)
    with pytest.raises(InvalidInput, match=message):
        target_error_map(**arguments)
