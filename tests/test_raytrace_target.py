"""Rendering to a target: met against independent higher-budget renders, a calibrated estimate,
the near-focus plane without outliers, exact single layers, determinism in target mode."""
import math

import numpy as np
import pytest

from conftest import render_on_one_thread

from datagen.metrics import display_clipped, psnr_display
from datagen.bench.raytrace import NEAR_FOCUS_REFERENCE_QUALITY, calibration_scenes, near_focus_plane
from renderers.aperture import aperture_corners
from renderers.raytrace import RayBudget, render
from renderers.raytrace.exact import footprint_weights, quadrature_size
from renderers.raytrace.kernel import SPLITS
from renderers.scene import Aperture, Layer, Lens, Scene

SCENES = calibration_scenes()


@pytest.mark.parametrize("name, scene, lens", SCENES, ids=[s[0] for s in SCENES])
def test_default_target_is_met_against_an_independent_8x_reference(name, scene, lens):
    # The reference shares no closed form or control variate (exact=False), has its own seed and
    # 8x the rays of the target (9 dB more); the measured error includes the reference's own.
    reference = render(scene, lens, RayBudget(target_db=45.0 + 10 * math.log10(8), seed=77, exact=False))
    result = render(scene, lens, RayBudget(seed=1))
    assert result.stats["target"]["met"] and not result.stats["target"]["cap_hit"]
    assert psnr_display(result.linear, reference.linear, lens.gamma) >= 45.0
    assert result.stats["target"]["rays"] == result.stats["samples_per_pixel"]["total"]


@pytest.mark.parametrize("name, scene, lens", SCENES, ids=[s[0] for s in SCENES])
def test_jackknife_variance_matches_the_spread_of_independent_renders(name, scene, lens):
    # Pairs of independent renders: per pair the summed estimate over the measured (D(A) - D(B))^2,
    # averaged over 16 pairs (one pair alone is noisy: at HDR highlights 0.77-1.02).
    ratios = {"jackknife_db": [], "estimated_db": []}
    for pair in range(16):
        a, b = render(scene, lens, RayBudget(seed=2 * pair + 1)), render(scene, lens, RayBudget(seed=2 * pair + 2))
        measured = np.mean((display_clipped(a.linear, lens.gamma) - display_clipped(b.linear, lens.gamma)) ** 2)
        for key, values in ratios.items():
            values.append(sum(10 ** (-r.stats["target"][key] / 10) for r in (a, b)) / measured)
    jackknife, estimate = np.mean(ratios["jackknife_db"]), np.mean(ratios["estimated_db"])
    # No pixel's own splits decide its own rays (the allocation and the bound pool its neighbours only),
    # so the jackknife is what the render stops on, uncorrected (``datagen bench raytrace`` measures it
    # on these scenes and on held-out default-recipe variants).
    assert 0.9 <= jackknife <= 1.1
    # The never-zero floor only adds (nil on these scenes: their rays seldom all agree; the two are
    # read back from dB, hence the rounding allowance).
    assert jackknife * (1 - 1e-9) <= estimate <= 1.1


def test_near_focus_textured_plane_reaches_45_db_with_no_outlier_pixel():
    scene, lens = near_focus_plane()
    reference = render(scene, lens, RayBudget(quality=NEAR_FOCUS_REFERENCE_QUALITY, seed=99, exact=False))
    result = render(scene, lens, RayBudget())
    error = display_clipped(result.linear, lens.gamma) - display_clipped(reference.linear, lens.gamma)
    assert -10 * math.log10(np.mean(error ** 2)) >= 45.0
    assert np.abs(error).max() <= 0.05
    assert result.plan.control_variate_fraction == 1.0  # a single tilted layer, near focus everywhere


def test_single_fronto_parallel_layer_is_computed_exactly_without_rays():
    rng = np.random.default_rng(4)
    rgba = np.ones((40, 40, 4), np.float32)
    rgba[..., :3] = rng.random((40, 40, 3)) ** 3 * 4.0  # HDR-ish texture
    scene = Scene(24, 24, (Layer(rgba, (-8, -8), (0.0, 0.0, 0.3)),))
    for aperture in (Aperture(), Aperture(5, 0.4)):
        lens = Lens(K=10.0, focus_disparity=0.6, gamma=2.2, aperture=aperture)  # S = -3 px
        exact = render(scene, lens, RayBudget())
        assert exact.stats["samples_per_pixel"]["total"] == 0 and exact.plan.exact_fraction == 1.0
        assert not exact.error_estimate.any()
        traced = render(scene, lens, RayBudget(quality=64.0, exact=False))
        error = display_clipped(exact.linear, 2.2) - display_clipped(traced.linear, 2.2)
        # Within the plain tracer's own noise (its estimate), and unbiased.
        assert np.sqrt(np.mean(error ** 2)) < 1.5 * traced.stats["error_estimate"]["rms"]
        assert abs(error.mean()) < 3 * traced.stats["error_estimate"]["rms"] / math.sqrt(error.size)
    # The weights sum to 1 and their quadrature has converged (M against 4 M rows per pixel of height).
    for blades in (0, 6):
        corners = aperture_corners(blades, 0.2)
        coarse = footprint_weights(2.7, blades, corners)
        fine = footprint_weights(2.7, blades, corners, size=4 * quadrature_size(2.7))
        assert coarse.sum() == pytest.approx(1.0, abs=1e-9) and np.abs(coarse - fine).max() < 2e-5


def test_target_mode_does_not_depend_on_thread_count_or_tiling():
    name, scene, lens = SCENES[0]
    budget = RayBudget(seed=7)
    reference = render(scene, lens, budget)
    single = render_on_one_thread(scene, lens, budget, tile_size=7)
    for other in (single, render(scene, lens, budget, tile_size=64)):
        np.testing.assert_array_equal(other.linear, reference.linear)
        np.testing.assert_array_equal(other.error_estimate, reference.error_estimate)
        assert other.stats["target"]["history"] == reference.stats["target"]["history"]


def test_a_per_pixel_bound_is_honoured_by_the_estimate_and_costs_rays():
    name, scene, lens = SCENES[0]
    plain = render(scene, lens, RayBudget(seed=3, pixel_error=None))
    # 0.008: below the largest pixel error the plain render ends with (0.011), so that the bound binds.
    bounded = render(scene, lens, RayBudget(seed=3, pixel_error=0.008))
    # The bound is checked on the neighbours' pooled jackknife (``estimate.bound``), not the pixel's own
    # 3-degree-of-freedom one (the error map): the map's RMS over pixels stays within it.
    assert bounded.stats["target"]["met"]
    assert math.sqrt(np.mean(np.square(bounded.error_estimate, dtype=np.float64))) <= 0.008
    assert bounded.stats["target"]["stop"] == "met" and bounded.stats["target"]["pixels_over_bound"] == 0
    assert bounded.stats["samples_per_pixel"]["total"] > plain.stats["samples_per_pixel"]["total"]


@pytest.mark.parametrize("name, scene, lens", SCENES[:2], ids=[s[0] for s in SCENES[:2]])
def test_the_stop_lands_near_the_target_not_far_beyond_it(name, scene, lens):
    # Against an independent render at 64x the target's rays (18 dB more, its own error negligible):
    # at or above 45 dB, and within 2.5 dB of it (the stop's margin for an 8x reference is 0.5 dB).
    reference = render(scene, lens, RayBudget(target_db=45.0 + 10 * math.log10(64), seed=78, exact=False))
    result = render(scene, lens, RayBudget(seed=2))
    assert 45.0 <= psnr_display(result.linear, reference.linear, lens.gamma) <= 47.5
    assert result.stats["target"]["rounds"] <= 6


def test_rounds_re_estimate_only_traced_pixels_and_agree_with_a_fresh_estimate():
    from renderers.raytrace.estimate import ErrorEstimator
    rng = np.random.default_rng(5)
    height, width = 12, 16
    sums = rng.random((height, width, SPLITS, 4))
    sums[:3, :, :, 1] = 0.25  # agreeing splits in one channel: the floor
    rays = np.full((height, width), 16 * SPLITS, np.int64)
    offset = np.zeros((height, width, 4))
    composite = rng.random((height, width, 3))
    blur = np.full((height, width), 3.0)
    blur[:, :4] = 0.5  # footprint known to hold its window
    rolling = ErrorEstimator(offset, 2.2, composite, blur)
    rolling.update(sums, rays, np.ones((height, width), bool))
    changed = np.zeros((height, width), bool)
    changed[2:7, 3:9] = True
    sums[changed] *= 1.7
    rays[changed] = 64 * SPLITS
    incremental = rolling.update(sums, rays, changed)
    fresh = ErrorEstimator(offset, 2.2, composite, blur).update(sums, rays, np.ones((height, width), bool))
    for field in ("variance", "pooled", "bound"):
        np.testing.assert_array_equal(getattr(incremental, field), getattr(fresh, field))
    assert incremental.mse == fresh.mse and incremental.floored == fresh.floored > 0


def test_allocation_meets_the_predicted_target_within_the_round_budget():
    from types import SimpleNamespace

    from renderers.raytrace.refine import MAX_GROWTH, convergence_exponent, target_samples
    rays = np.full((20, 30), 6 * SPLITS, np.int64)
    variance = np.full((20, 30, 3), 1e-4)
    variance[:, 15:] = 4e-4
    estimate = SimpleNamespace(mean_variance=variance.mean(axis=2), pooled=variance.mean(axis=2),
                               bound=variance.max(axis=2))
    goal = 1e-4  # 2.5x below the current mean: within one round's growth
    total = target_samples(estimate, rays, goal, None, 1 << 16)
    assert np.all(total >= rays) and np.all(total % SPLITS == 0)
    predicted = np.mean(variance.mean(axis=2) * rays / total)
    assert 0.8 * goal <= predicted <= goal  # lands at AIM x goal, up to rounding to SPLITS
    assert abs(total[:, 20:].mean() / total[:, :10].mean() - 2.0) < 0.15  # n proportional to sigma
    # Far from the goal: the round stops at MAX_GROWTH x the rays (up to rounding to SPLITS), shared by sigma.
    far = target_samples(estimate, rays, 1e-7, None, 1 << 16)
    assert far.sum() <= MAX_GROWTH * rays.sum() * 1.05 and far[:, 20:].mean() > far[:, :10].mean()
    # The rate a round shows: variance falling as n^-1.25 is read back.
    after = variance.mean(axis=2) * (rays / far) ** 1.25
    assert convergence_exponent(variance.mean(axis=2), rays, after, far) == pytest.approx(1.25, abs=1e-3)


def test_the_bound_raises_only_pixels_over_it_and_at_the_rate_their_bound_showed():
    from types import SimpleNamespace

    from renderers.raytrace.refine import BOUND_AIM, bound_rates, target_samples
    rays = np.full((10, 12), 400 // (2 * SPLITS) * 2 * SPLITS, np.int64)  # even: half of it below
    variance = np.full((10, 12, 3), 1e-6)  # the image's goal holds: only the bound asks for rays
    bound = np.full((10, 12), 0.5e-4)
    bound[2, 3] = 2.0e-4  # over a bound of 0.01^2, newly
    bound[5, 6] = 0.95e-4  # within it, though above BOUND_AIM x it: left alone
    bound[7, 8] = 1.5e-4  # over it again after a round that gave it rays: rate 0.5 shown
    estimate = SimpleNamespace(mean_variance=variance.mean(axis=2), pooled=variance.mean(axis=2), bound=bound)
    before, rays_before = bound.copy(), rays.copy()
    before[7, 8], rays_before[7, 8] = 1.5e-4 * 2 ** 0.5, rays[7, 8] // 2
    floored = np.ones((10, 12), np.bool_)  # every bound may hold a floor: the shown rate, down to 2/gamma
    rate = bound_rates(bound, rays, before, rays_before, 0.01, floored, gamma=5.0)
    assert rate[7, 8] == pytest.approx(0.5) and rate[2, 3] == 1.0 and (rate == 1.0).sum() == rate.size - 1
    total = target_samples(estimate, rays, 1e-4, 0.01, 1 << 16, bound_rate=rate)
    changed = total != rays
    assert changed.sum() == 2 and changed[2, 3] and changed[7, 8]
    n = rays[2, 3]
    assert total[2, 3] == SPLITS * math.ceil(n * 2.0 / BOUND_AIM / SPLITS)  # the 1/n law to BOUND_AIM x the bound
    assert total[7, 8] == SPLITS * math.ceil(n * (1.5 / BOUND_AIM) ** 2 / SPLITS)  # the rate its bound showed
    # A floored bound that rose after its rays is taken to fall at the slowest rate, never faster than 1/n.
    before[7, 8] = 1.2e-4
    assert bound_rates(bound, rays, before, rays_before, 0.01, floored, gamma=5.0)[7, 8] == 0.4
    before[7, 8] = 1.5e-4 * 8
    assert bound_rates(bound, rays, before, rays_before, 0.01, floored, gamma=5.0)[7, 8] == 1.0


def test_a_jackknife_bound_is_taken_to_fall_as_one_over_n_whatever_its_last_round_showed():
    from renderers.raytrace.refine import bound_rates
    rays = np.full((6, 6), 800, np.int64)
    rays_before = np.full((6, 6), 200, np.int64)
    bound = np.full((6, 6), 1.5e-4)
    before = np.full((6, 6), 2.0e-4)  # 4x the rays, 0.75x the bound: the noise of rare hits, rate 0.21
    floored = np.zeros((6, 6), np.bool_)
    floored[0, 0] = True
    rate = bound_rates(bound, rays, before, rays_before, 0.01, floored, gamma=4.6)
    # Only a floor falls slower than 1/n (at most down to 2/gamma); a jackknife's slow fall is not extrapolated.
    assert rate[0, 0] == pytest.approx(2.0 / 4.6) and (rate[~floored] == 1.0).all()


def test_a_round_aims_below_the_goal_by_the_stop_rules_margin_where_that_is_larger():
    # The estimate is at 0.8 x the goal (within the 10 % margin of AIM) but its standard error is 0.15 x
    # the goal: the stop rule (mse + 2 se <= goal) still waits, so the round must give rays, not none.
    from types import SimpleNamespace

    from renderers.raytrace.refine import target_samples
    rays = np.full((10, 12), 16 * SPLITS, np.int64)
    variance = np.full((10, 12), 0.8e-4)
    estimate = SimpleNamespace(mean_variance=variance, pooled=variance, bound=variance)
    assert np.array_equal(target_samples(estimate, rays, 1e-4, None, 1 << 16), rays)
    wider = target_samples(estimate, rays, 1e-4, None, 1 << 16, margin=0.3e-4)
    assert np.all(wider > rays) and np.mean(variance * rays / wider) <= 0.7e-4


def test_blurred_gently_tilted_layer_takes_the_control_variate_and_meets_the_target_with_fewer_rays():
    """Beyond near focus (|S| 9-13 px) a gently tilted textured layer with bright texels (below the
    highlights' CONTROL_MAX_TEXEL) takes the control variate; renders are unbiased against an independent plain reference at 62 dB and meet
    45 dB on fewer rays than the plain tracer asked for the same target."""
    rng = np.random.default_rng(8)
    rgba = np.ones((88, 88, 4), np.float32)
    # A smooth texture (the control variate's case: the hits drift by < 0.5 px) with a few bright texels.
    coarse = rng.random((12, 12, 3)).astype(np.float32)
    rgba[..., :3] = np.kron(coarse, np.ones((8, 8, 1), np.float32))[:88, :88]
    for y, x in rng.integers(0, 86, (6, 2)):
        rgba[y:y + 2, x:x + 2, :3] = 3.5
    lens = Lens(K=40.0, focus_disparity=0.5, gamma=2.2)
    scene = Scene(32, 32, (Layer(rgba, (-28, -28), (0.00025, -0.00015, 0.78)),))
    reference = render(scene, lens, RayBudget(target_db=62.0, seed=77, exact=False))
    means = []
    for seed in range(1, 5):
        result = render(scene, lens, RayBudget(seed=seed))
        assert result.plan.control_variate_fraction > 0.9
        assert result.stats["target"]["met"] and psnr_display(result.linear, reference.linear, 2.2) >= 45.0
        means.append(np.mean(display_clipped(result.linear, 2.2) - display_clipped(reference.linear, 2.2)))
        plain = render(scene, lens, RayBudget(seed=seed, exact=False))
        assert result.stats["target"]["rays"] < 0.7 * plain.stats["target"]["rays"]
    # Unbiased: the image means of independent renders scatter about the reference's (a pixel's errors
    # are correlated with its neighbours', so their spread, not one image's, sets the scale).
    assert abs(np.mean(means)) < 3 * np.std(means, ddof=1) / math.sqrt(len(means))
