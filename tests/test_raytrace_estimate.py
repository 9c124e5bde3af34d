"""The error estimate's update: work proportional to the changed pixels, the same numbers as a whole-image
restatement (the leave-one-out pooling, sums over rows in order), any thread count; no pixel's own splits
in its own pooled estimate."""
import math

import cv2
import numba
import numpy as np

from renderers.raytrace.estimate import BOUND_OUTLIER, ErrorEstimator, resolve
from renderers.raytrace.kernel import SPLITS


def _reflected(index, size):
    """cv2's BORDER_REFLECT_101 for any integer index array (the edge pixel not repeated)."""
    if size == 1:
        return np.zeros_like(index)
    period = 2 * (size - 1)
    index = np.abs(index) % period
    return np.where(index >= size, period - index, index)


def _whole_image_pooling(per_ray, rays, floor=None):
    """``pooled`` restated: the mean per-ray variance of the OTHER sampled pixels of the 5x5 window (borders
    reflected, every copy of the pixel itself left out) over the pixel's own n, float32; its own where the
    window holds no other sampled pixel or the pixel has fewer than SPLITS rays. With ``floor`` (per ray),
    ``bound``: at least that, and the own value where it exceeds BOUND_OUTLIER x the others'."""
    height, width = rays.shape
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    total = np.zeros((height, width))
    count = np.zeros((height, width))
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            r, c = _reflected(rows + dy, height), _reflected(cols + dx, width)
            other = ((r != rows) | (c != cols)) & (rays[r, c] >= SPLITS)
            total += np.where(other, per_ray[r, c].astype(np.float64), 0.0)
            count += other
    n = np.maximum(rays, 1).astype(np.float32)
    own = per_ray.astype(np.float32)
    local = (total / np.maximum(count, 1.0)).astype(np.float32)
    if floor is not None:
        local = np.maximum(np.maximum(local, floor.astype(np.float32)),
                           np.where(own > BOUND_OUTLIER * local, own, np.float32(0.0)))
    return np.where((rays >= SPLITS) & (count > 0), local, own) / n


def _floor_per_ray(estimator, rays):
    """The own floor that ``bound`` keeps: the largest bounded variance among the agreeing channels, per ray."""
    floor = np.where(estimator._agreed, estimator._bounded, 0.0).max(axis=2)
    return (floor * np.maximum(rays, 1)).astype(np.float32)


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
            np.testing.assert_allclose(estimate.pooled, _whole_image_pooling(mean_per_ray, rays), rtol=1e-6, atol=0)
            np.testing.assert_allclose(estimate.bound, _whole_image_pooling(max_per_ray, rays, _floor_per_ray(estimator, rays)),
                                       rtol=1e-6, atol=0)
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
            # The jackknife where the splits disagree or a control variate's do (beyond 1 px of blur); the
            # floor only raises the other agreeing channels.
            plain = ~agreed
            plain[20:24] |= ~((blur[20:24] > 0) & (blur[20:24] <= 1))[..., None]  # within 1 px it stays
            np.testing.assert_array_equal(variance[plain], jackknife[plain])
            assert np.all(variance[agreed] >= jackknife[agreed])
            assert agreed[20:22, :, 2].any()  # the control variate case is exercised
            assert np.any(variance[agreed & ~plain] > jackknife[agreed & ~plain])


def test_pooling_of_frames_narrower_than_its_window_matches_the_restatement():
    # A one-row render (the edge experiment's) or a 2 px frame reflects the 5x5 window more than once;
    # reading past the arrays there gave different rays to the same pixels from run to run.
    rng = np.random.default_rng(4)
    for height, width in ((1, 60), (2, 7), (60, 1), (1, 1), (3, 2)):
        sums, rays, offset, composite, blur = _scene(rng, height, width)
        estimate = ErrorEstimator(offset, 2.2, composite, blur).update(sums, rays, np.ones(rays.shape, bool))
        n = np.maximum(rays, 1)
        mean_per_ray = (estimate.variance.sum(axis=2) / 3.0 * n).astype(np.float32)
        np.testing.assert_allclose(estimate.pooled, _whole_image_pooling(mean_per_ray, rays), rtol=1e-6, atol=0)
        assert np.all(np.isfinite(estimate.pooled))


def test_jackknife_is_the_delete_one_variance_of_the_display_value():
    rng = np.random.default_rng(3)
    sums, rays, offset, composite, blur = _scene(rng, 8, 9)
    rays[...] = 16 * SPLITS
    gamma = 2.2
    estimator = ErrorEstimator(offset, gamma, composite, blur)
    estimator.update(sums, rays, np.ones(rays.shape, bool))
    per_split = rays[..., None, None] // SPLITS
    leave_one_out = offset[:, :, None, :3] + (sums[..., :3].sum(axis=2, keepdims=True) - sums[..., :3]) \
        / ((SPLITS - 1) * per_split)
    shown = np.sign(leave_one_out) * np.minimum(np.abs(leave_one_out) ** (1 / gamma), 1.0)
    expected = (SPLITS - 1) / SPLITS * ((shown - shown.mean(axis=2, keepdims=True)) ** 2).sum(axis=2)
    # Within the binomial series' stated bound (``estimate._SERIES_TERMS``; exact off the series).
    np.testing.assert_allclose(estimator._jackknife, expected, rtol=4e-8, atol=1e-300)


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


def test_a_pixels_own_splits_do_not_decide_its_own_rays():
    """Perturb one pixel's splits: its pooled (allocation) and bound values, and so the rays the next round
    gives it, stay bit for bit what they were, while its neighbours' change; its own estimate (what the
    render stops on) does change. A pixel whose own reading pulled its rays would keep its estimate where
    it read low (the selection that made the jackknife read ~0.82 of the measured variance). Only an
    outlier, own jackknife above BOUND_OUTLIER x its neighbours', takes its own into its bound."""
    from renderers.raytrace.refine import target_samples
    rng = np.random.default_rng(21)
    height, width = 16, 18
    sums = 1.0 + 0.1 * rng.random((height, width, SPLITS, 4))
    rays = np.full((height, width), 64, np.int64)
    offset = np.zeros((height, width, 4))
    composite = np.full((height, width, 3), 1.0)
    blur = np.full((height, width), 3.0)
    before = ErrorEstimator(offset, 2.2, composite, blur).update(sums, rays, np.ones(rays.shape, bool))
    pooled, bound, own = before.pooled.copy(), before.bound.copy(), before.mean_variance.copy()
    # Only the per-pixel bound asks for rays (the goal holds): a bound between the pixels' bounds now.
    limit = float(np.sqrt(np.quantile(bound, 0.5)))
    first = target_samples(before, rays, 1.0, limit, 1 << 16)
    for pixel in ((7, 9), (0, 0), (1, 1), (15, 16)):  # inside, a corner, reflected twice, a border
        def perturbed(spread):
            """The pixel's splits spread ``spread`` x as far from their mean: its jackknife ~spread^2 x."""
            moved = sums.copy()
            mean = moved[pixel].mean(axis=0, keepdims=True)
            moved[pixel] = mean + spread * (moved[pixel] - mean)
            return ErrorEstimator(offset, 2.2, composite, blur).update(moved, rays, np.ones(rays.shape, bool))
        after = perturbed(1.6)
        assert after.mean_variance[pixel] > 2.0 * own[pixel]
        assert after.pooled[pixel] == pooled[pixel] and after.bound[pixel] == bound[pixel]
        near = np.zeros(rays.shape, bool)
        near[max(pixel[0] - 2, 0):pixel[0] + 3, max(pixel[1] - 2, 0):pixel[1] + 3] = True
        near[pixel] = False
        assert np.all(after.pooled[near] > pooled[near]) and np.all(after.bound[near] > bound[near])
        np.testing.assert_array_equal(after.pooled[~near], pooled[~near])
        second = target_samples(after, rays, 1.0, limit, 1 << 16)
        assert second[pixel] == first[pixel]
        assert np.any(second[near] > first[near])
        # An outlier no neighbour shares: the bound takes the pixel's own jackknife; the allocation does not.
        outlier = perturbed(40.0)
        assert outlier.pooled[pixel] == pooled[pixel] and outlier.bound[pixel] > 100 * bound[pixel]
