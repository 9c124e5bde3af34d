"""The error estimate's update: work proportional to the changed pixels, the same numbers as the
former whole-image arithmetic (cv2.blur pooling, sums over rows in order), any thread count."""
import math

import cv2
import numba
import numpy as np

from renderers.raytrace.estimate import ErrorEstimator, calibration, resolve
from renderers.raytrace.kernel import SPLITS


def _whole_image_pooling(per_ray, rays):
    """The former ``pooled``: max(own, 5x5 cv2.blur mean over sampled pixels) / n, float32, whole image."""
    sampled = (rays >= SPLITS).astype(np.float32)
    n = np.maximum(rays, 1).astype(np.float32)
    own = per_ray.astype(np.float32)
    weight = cv2.blur(sampled, (5, 5))
    local = cv2.blur(own * sampled, (5, 5)) / np.maximum(weight, 1e-12)
    return np.where(sampled > 0, np.maximum(own, local), own) / n


def _whole_image_totals(variance, jackknife, agreed):
    """The former sums: per row in column order, then over rows in order (plain float64)."""
    totals = [0.0, 0.0, 0.0, 0.0]
    for row in range(variance.shape[0]):
        partial = [0.0, 0.0, 0.0, 0.0]
        for col in range(variance.shape[1]):
            total = 0.0
            for channel in range(3):
                v = float(variance[row, col, channel])
                total += v
                partial[2] += float(jackknife[row, col, channel])
                if not agreed[row, col, channel]:
                    partial[1] += v * v
            partial[0] += total
            partial[3] += float(agreed[row, col].any())
        totals = [t + p for t, p in zip(totals, partial)]
    return totals


def _scene(rng, height=40, width=56):
    sums = rng.random((height, width, SPLITS, 4)) ** 3 * 4.0
    sums[:6, :, :, 1] = 0.25                 # agreeing splits: the floor
    sums[10:14, 5:30] = 0.0                  # black, every split agrees
    rays = rng.choice([0, 1, 4, 16, 64, 256], size=(height, width)).astype(np.int64)
    offset = np.zeros((height, width, 4))
    offset[20:24] = 0.02                     # an exact part (control variate)
    sums[20:22, :, :, 2] = 0.5               # a control variate whose splits agree: no floor
    composite = rng.random((height, width, 3)) * 3.0
    blur = rng.choice([0.0, 0.5, 3.0, 20.0, 300.0], size=(height, width))
    return sums, rays, offset, composite, blur


def test_incremental_update_equals_the_whole_image_arithmetic_bit_for_bit():
    rng = np.random.default_rng(11)
    sums, rays, offset, composite, blur = _scene(rng)
    for gamma in (1.0, 2.2, 5.0):
        estimator = ErrorEstimator(offset, gamma, composite, blur)
        estimate = estimator.update(sums, rays, np.ones(rays.shape, bool))
        for fraction in (0.5, 0.05, 0.002, 0.0):
            changed = rng.random(rays.shape) < fraction
            changed[0, -1] = changed[-1, 0] = fraction > 0  # corners: the reflected pooling window
            sums[changed] += rng.random((int(changed.sum()), SPLITS, 4)) ** 3
            rays[changed] += 64
            estimate = estimator.update(sums, rays, changed)
            n = np.maximum(rays, 1)
            mean_per_ray = (estimate.variance.sum(axis=2) / 3.0 * n).astype(np.float32)
            max_per_ray = (estimator._bounded.max(axis=2, initial=0.0) * n).astype(np.float32)
            np.testing.assert_array_equal(estimate.pooled, _whole_image_pooling(mean_per_ray, rays))
            np.testing.assert_array_equal(estimate.bound, _whole_image_pooling(max_per_ray, rays))
            variance, jackknife, agreed = estimate.variance, estimator._jackknife, estimator._agreed
            np.testing.assert_array_equal(estimate.mean_variance, variance.mean(axis=2))
            totals = _whole_image_totals(variance, jackknife, agreed)
            size = variance.size
            assert estimate.mse == totals[0] / size and estimate.jackknife_mse == totals[2] / size
            assert estimate.mse_error == math.sqrt(2.0 / (SPLITS - 1) * totals[1]) / size
            assert estimate.floored == int(totals[3]) > 0
            # The bound holds a floor only within 1 px of blur; its pooling spreads it over the 5x5 window.
            own = (agreed.any(axis=2) & (blur > 0) & (blur <= 1)).astype(np.uint8)
            assert own.any() and not own.all()
            np.testing.assert_array_equal(estimate.bound_floored, cv2.dilate(own, np.ones((5, 5), np.uint8)) > 0)
            # The calibrated jackknife where the splits disagree or a control variate's do (beyond 1 px
            # of blur); the floor only raises the other agreeing channels.
            plain = ~agreed
            plain[20:24] |= ~((blur[20:24] > 0) & (blur[20:24] <= 1))[..., None]  # within 1 px it stays
            np.testing.assert_array_equal(variance[plain], calibration(gamma) * jackknife[plain])
            assert np.all(variance[agreed] >= calibration(gamma) * jackknife[agreed])
            assert agreed[20:22, :, 2].any()  # the control variate case is exercised
            assert np.any(variance[agreed & ~plain] > calibration(gamma) * jackknife[agreed & ~plain])


def test_pooling_of_frames_narrower_than_its_window_matches_cv2():
    # A one-row render (the edge experiment's) or a 2 px frame reflects the 5x5 window more than once;
    # reading past the arrays there gave different rays to the same pixels from run to run.
    rng = np.random.default_rng(4)
    for height, width in ((1, 60), (2, 7), (60, 1), (1, 1), (3, 2)):
        sums, rays, offset, composite, blur = _scene(rng, height, width)
        estimate = ErrorEstimator(offset, 2.2, composite, blur).update(sums, rays, np.ones(rays.shape, bool))
        n = np.maximum(rays, 1)
        mean_per_ray = (estimate.variance.sum(axis=2) / 3.0 * n).astype(np.float32)
        np.testing.assert_array_equal(estimate.pooled, _whole_image_pooling(mean_per_ray, rays))
        assert np.all(np.isfinite(estimate.pooled))


def test_jackknife_is_the_delete_one_variance_of_the_display_value():
    rng = np.random.default_rng(3)
    sums, rays, offset, composite, blur = _scene(rng, 8, 9)
    rays[...] = 64
    gamma = 2.2
    estimator = ErrorEstimator(offset, gamma, composite, blur)
    estimator.update(sums, rays, np.ones(rays.shape, bool))
    per_split = rays[..., None, None] // SPLITS
    leave_one_out = offset[:, :, None, :3] + (sums[..., :3].sum(axis=2, keepdims=True) - sums[..., :3]) \
        / ((SPLITS - 1) * per_split)
    shown = np.sign(leave_one_out) * np.minimum(np.abs(leave_one_out) ** (1 / gamma), 1.0)
    expected = (SPLITS - 1) / SPLITS * ((shown - shown.mean(axis=2, keepdims=True)) ** 2).sum(axis=2)
    np.testing.assert_allclose(estimator._jackknife, expected, rtol=1e-12, atol=1e-300)


def test_update_does_not_depend_on_the_thread_count():
    rng = np.random.default_rng(8)
    sums, rays, offset, composite, blur = _scene(rng)
    changed = rng.random(rays.shape) < 0.1
    results = []
    threads = numba.get_num_threads()
    try:
        for count in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(count)
            estimator = ErrorEstimator(offset, 5.0, composite, blur)
            estimator.update(sums, rays, np.ones(rays.shape, bool))
            more = sums.copy()
            more[changed] *= 1.3
            results.append(estimator.update(more, rays + 4 * changed, changed))
    finally:
        numba.set_num_threads(threads)
    for other in results[1:]:
        for field in ("variance", "pooled", "bound"):
            np.testing.assert_array_equal(getattr(other, field), getattr(results[0], field))
        assert other.mse == results[0].mse and other.mse_error == results[0].mse_error


def test_footprint_range_sees_what_a_blurred_neighbour_brings_past_a_sharp_centre():
    """A pixel whose centre sees a sharp layer (blur 0.5 px) beside one whose centre sees a layer blurred
    by 6 px: rays past the edge meet that layer at its blur, so the range reaches a highlight 6 px
    away, while the own window (the pixel and its 8 neighbours, known to lie in the footprint) does not."""
    from renderers.raytrace.estimate import FootprintRange
    composite = np.full((24, 24, 3), 0.2)
    composite[5, 11] = 20.0  # a highlight 6 px to the right
    radius = np.full((24, 24), 0.5)
    radius[:, 6:] = 6.0      # the blurred layer's centres start one column to the right
    spread = FootprintRange(composite, radius)
    rows, cols = np.array([5]), np.array([5])
    assert spread.known(rows, cols)[0]
    assert np.allclose(spread.at(rows, cols), 19.8)
    assert np.allclose(spread.at(rows, cols, own=True), 0.0)
    # Away from the blurred layer the window stays the pixel's own.
    assert np.allclose(spread.at(np.array([5]), np.array([1])), 0.0)


def test_resolve_is_the_mean_of_the_split_means_bit_for_bit():
    sums, rays, offset, _, _ = _scene(np.random.default_rng(5))
    per_split = np.maximum(rays // SPLITS, 1).astype(np.float64)
    expected = offset + sums.sum(axis=2) / (SPLITS * per_split)[..., None]
    np.testing.assert_array_equal(resolve(sums, offset, rays), expected)
