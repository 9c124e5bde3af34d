"""The thin-lens layered ray tracer against closed forms and independent references."""
import math

import numpy as np
import pytest
from conftest import constant_layer, render_on_one_thread

from renderers.aperture import aperture_area, aperture_mask
from renderers.color import to_display
from renderers.composite import composite_all_in_focus
from renderers.errors import InvalidInput
from renderers.raytrace import RayBudget, render
from renderers.raytrace.kernel import SPLITS
from renderers.scene import Aperture, Layer, Lens, Scene


def display(linear, gamma):
    return np.clip(to_display(linear, gamma), 0.0, 1.0).astype(np.float64)


def textured_scene(size=40, seed=0, margin=24):
    """Random-texture tilted background plus an opaque and a translucent foreground."""
    rng = np.random.default_rng(seed)
    side = size + 2 * margin
    back = np.ones((side, side, 4), np.float32)
    back[..., :3] = rng.random((side, side, 3))
    front = np.zeros((14, 18, 4), np.float32)
    front[..., 3] = (rng.random((14, 18)) > 0.3).astype(np.float32)
    front[..., :3] = rng.random((14, 18, 3)) * front[..., 3:]
    glass = constant_layer(10, 10, (0.2, 0.9, 0.4), alpha=0.5, offset=(22, 4), plane=(0, 0, 0.9))
    return Scene(size, size, (
        glass,
        Layer(front, (6, 12), (0.0, 0.0, 0.75)),
        Layer(back, (-margin, -margin), (0.002, -0.001, 0.3)),
    ))


def test_in_focus_scene_is_exactly_the_all_in_focus_composite():
    scene = textured_scene()
    expected = composite_all_in_focus(scene)
    for lens in (Lens(K=0.0, focus_disparity=0.5), Lens(K=0.0, focus_disparity=0.1, aperture=Aperture(6, 0.3))):
        result = render(scene, lens, RayBudget(seed=3))
        np.testing.assert_array_equal(result.linear, expected.linear)
        np.testing.assert_allclose(result.alpha, expected.alpha, atol=1e-6)
        assert result.plan.samples_per_pixel["max"] == 1
        assert not result.error_estimate.any()
    # Every layer exactly at d_f, with K > 0: still one exact ray per pixel.
    flat = Scene(16, 16, (constant_layer(6, 6, (1, 0, 0), 0.5, (3, 3), (0, 0, 0.4)),
                          constant_layer(30, 30, (0, 0, 1), 1.0, (-7, -7), (0, 0, 0.4))))
    result = render(flat, Lens(K=50.0, focus_disparity=0.4), RayBudget())
    np.testing.assert_array_equal(result.linear, composite_all_in_focus(flat).linear)
    assert result.plan.samples_per_pixel["max"] == 1


def test_uniform_scene_stays_uniform_at_any_blur():
    colour = (0.3, 2.5, 0.7)  # HDR green
    layers = (constant_layer(8, 8, colour, 1.0, (5, 5), (0, 0, 0.95)),
              constant_layer(6, 12, colour, 1.0, (20, 14), (0, 0, 0.6)),
              constant_layer(120, 120, colour, 1.0, (-40, -40), (0.001, 0.0015, 0.1)))
    scene = Scene(40, 40, layers)
    for K in (5.0, 35.0):
        result = render(scene, Lens(K=K, focus_disparity=0.4, aperture=Aperture(5, 0.2)), RayBudget(quality=0.5))
        np.testing.assert_allclose(result.linear, np.broadcast_to(colour, result.linear.shape), rtol=1e-5)
        np.testing.assert_allclose(result.alpha, 1.0, atol=1e-6)


def half_plane_fraction(signed_distance, radius):
    """Eq. 12's aperture fraction (pi - m) / pi that sees the half-plane, m = theta - sin cos,
    theta = arccos(l / r): the disc of radius r at signed distance l inside the edge
    loses the circular segment beyond it. Negative l (outside) gives m / pi by symmetry."""
    theta = np.arccos(np.clip(signed_distance / radius, -1.0, 1.0))
    return (np.pi - (theta - np.sin(theta) * np.cos(theta))) / np.pi


def test_half_plane_edge_matches_eq12_aperture_fraction():
    edge, radius, size = 24, 6.0, 48
    fg, bg = np.array([1.0, 0.5, 0.2]), np.array([0.1, 0.2, 0.9])
    front = constant_layer(size + 40, edge + 20, fg, 1.0, (-20, -20), (0, 0, 0.7))  # x < edge
    back = constant_layer(size + 40, size + 40, bg, 1.0, (-20, -20), (0, 0, 0.4))  # in focus
    scene = Scene(size, size, (front, back))
    lens = Lens(K=radius / 0.3, focus_disparity=0.4)
    result = render(scene, lens, RayBudget(quality=8.0, seed=1))
    band = slice(edge - 8, edge + 8)
    expected = np.empty((16, 3))
    for slot, col in enumerate(range(edge - 8, edge + 8)):
        # Box pixel filter: average the closed form over the pixel's footprint [col, col + 1).
        xs = col + (np.arange(512) + 0.5) / 512
        fraction = half_plane_fraction(edge - xs, radius).mean()
        expected[slot] = fraction * fg + (1 - fraction) * bg
    error = result.linear[:, band] - expected[None]  # the edge is the same on every row
    assert np.abs(error).max() < 8e-3 and np.abs(error.mean(axis=0)).max() < 1.5e-3
    # The error estimate has the size of the actual display error (its RMS is the RMS error in theory).
    shown = display(result.linear[:, band], lens.gamma) - display(np.broadcast_to(expected, error.shape), lens.gamma)
    ratio = np.sqrt(np.mean(result.error_estimate[:, band] ** 2) / np.mean(shown ** 2))
    assert 0.5 < ratio < 2.0, ratio


@pytest.mark.parametrize("blades, rotation", [(5, 0.0), (5, 0.7), (3, -0.4)])
def test_polygon_bokeh_ball_orientation_and_front_reflection(blades, rotation):
    size, radius, value = 41, 12.0, 50.0
    centre = size // 2
    # A 3x3 bright block centred on pixel `centre`, so that each ball pixel gets ~100 hits.
    rgba = np.zeros((3, 3, 4), np.float32)
    rgba[...] = (value, value, value, 1.0)
    interior = value * 9 / (aperture_area(blades) * radius ** 2)  # ball level, energy conserved
    for depth, flip in ((0.1, 0.0), (0.9, math.pi)):  # behind focus: the aperture; in front: reflected
        scene = Scene(size, size, (Layer(rgba, (centre - 1, centre - 1), (0, 0, depth)),))
        lens = Lens(K=radius / 0.4, focus_disparity=0.5, aperture=Aperture(blades, rotation))
        image = render(scene, lens, RayBudget(quality=8.0)).linear[..., 0]
        ball = image > 0.5 * interior
        expected = aperture_mask(radius, blades, rotation + flip, size)
        wrong = aperture_mask(radius, blades, rotation + math.pi - flip, size)
        iou = (ball & expected).sum() / (ball | expected).sum()
        iou_wrong = (ball & wrong).sum() / (ball | wrong).sum()
        assert iou > 0.93 and iou - iou_wrong > 0.08, (depth, iou, iou_wrong)


def test_results_do_not_depend_on_thread_count_or_tiling():
    scene = textured_scene()
    lens = Lens(K=12.0, focus_disparity=0.5, aperture=Aperture(6, 0.2))
    budget = RayBudget(quality=1.0, seed=7)
    reference = render(scene, lens, budget)
    single = render_on_one_thread(scene, lens, budget, tile_size=7)
    tiled = render(scene, lens, budget, tile_size=64)
    for other in (single, tiled):
        np.testing.assert_array_equal(other.linear, reference.linear)
        np.testing.assert_array_equal(other.error_estimate, reference.error_estimate)
    assert reference.plan.to_dict() == render(scene, lens, budget).plan.to_dict()
    assert render(scene, lens, RayBudget(quality=1.0, seed=8)).linear.tobytes() != reference.linear.tobytes()


def test_absent_effects_cost_nothing_and_neutral_effects_change_nothing():
    scene = textured_scene()
    circle = render(scene, Lens(K=10.0, focus_disparity=0.5), RayBudget(quality=2.0))
    polygon = render(scene, Lens(K=10.0, focus_disparity=0.5, aperture=Aperture(10000, 0.0)), RayBudget(quality=2.0))
    lens_gamma = Lens(K=10.0, focus_disparity=0.5).gamma
    difference = np.sqrt(np.mean((display(circle.linear, lens_gamma) - display(polygon.linear, lens_gamma)) ** 2))
    noise = math.hypot(circle.stats["error_estimate"]["rms"], polygon.stats["error_estimate"]["rms"])
    assert difference < 2.0 * noise
    assert any("polygon" in line for line in circle.plan.skipped)
    assert not any("polygon" in line for line in polygon.plan.skipped)

    # Occlusion is neutral when the occluder is a coplanar copy of the background under it:
    # the same image, but there the pixels composite two layers (closed forms off: they apply
    # only where one layer alone reaches a pixel, and would change the estimator, not the image).
    back = scene.layers[2]
    copy = Layer(back.rgba[30:60, 30:60].copy(), (back.offset[0] + 30, back.offset[1] + 30),
                 back.disparity_plane)
    lens = Lens(K=10.0, focus_disparity=0.5)
    alone = render(Scene(40, 40, (back,)), lens, RayBudget(exact=False))
    covered = render(Scene(40, 40, (copy, back)), lens, RayBudget(exact=False))
    np.testing.assert_array_equal(covered.linear, alone.linear)
    assert alone.plan.pixels_composited_fraction == 0.0
    assert covered.plan.pixels_composited_fraction > 0.5
    assert alone.stats["layers_visited"]["per_ray"] == 1.0 < covered.stats["layers_visited"]["per_ray"]
    # A layer with no coverage is dropped by the planner.
    clear = Layer(np.zeros((80, 80, 4), np.float32), (-20, -20), (0.0, 0.0, 1.0))
    hidden = render(Scene(40, 40, (clear, back)), lens, RayBudget(exact=False))
    np.testing.assert_array_equal(hidden.linear, alone.linear)
    assert any("no texel of alpha > 0" in line for line in hidden.plan.skipped)


def test_sample_budget_follows_the_largest_reaching_blur():
    # In-focus background; one blurred foreground square in a corner.
    fg = constant_layer(6, 6, (1, 1, 1), 1.0, (2, 2), (0, 0, 0.8))
    bg = constant_layer(60, 60, (0.5, 0.5, 0.5), 1.0, (0, 0), (0, 0, 0.4))
    scene = Scene(60, 60, (fg, bg))
    lens = Lens(K=20.0, focus_disparity=0.4)  # foreground blur radius 8
    result = render(scene, lens, RayBudget(quality=1.0))
    spp = result.plan.samples_per_pixel  # the pilot budget, before error-driven refinement
    assert spp["min"] == 1 and spp["max"] == SPLITS * math.ceil((1 + 32 + 64 * math.pi) / SPLITS)
    # Far from the foreground's reach (8 + 8 px) the pixel is exactly the in-focus composite.
    far = (slice(20, None), slice(20, None))
    np.testing.assert_array_equal(result.linear[far], composite_all_in_focus(scene).linear[far])
    assert 0.0 < result.plan.samples_per_pixel["one_ray_fraction"] < 1.0


def test_degenerate_plane_slopes_raise_and_near_limit_stays_finite():
    back = constant_layer(40, 40, (0.5, 0.5, 0.5), 1.0, (-10, -10), (0.01, 0.0, 0.2))  # |g| = 0.01
    scene = Scene(20, 20, (back,))
    with pytest.raises(InvalidInput, match="degenerates"):
        render(scene, Lens(K=95.0, focus_disparity=0.5))  # K |g| = 0.95
    result = render(scene, Lens(K=89.0, focus_disparity=0.5), RayBudget(quality=0.05))
    assert np.isfinite(result.linear).all() and np.isfinite(result.error_estimate).all()


def test_budget_rejects_bad_values_and_caps_what_would_overflow():
    for field, value in (("quality", 0.0), ("quality", 1e12), ("quality", float("nan")), ("target_db", 0.0),
                         ("target_db", 200.0), ("pixel_error", 0.0), ("max_rays_per_pixel", 2 ** 40),
                         ("seed", -1), ("exact", 1)):
        with pytest.raises(InvalidInput, match=field):
            RayBudget(**{field: value})
    assert RayBudget().target_db == 45.0 and RayBudget(quality=1.0).target_db is None
    # The largest quality at the largest blur: counts are int64 and stop at the cap, never wrap.
    from renderers.raytrace.budget import MAX_QUALITY, samples_for_radius
    counts = samples_for_radius(np.array([1000.0]), np.array([True]), MAX_QUALITY, cap=2 ** 30)
    assert counts.dtype == np.int64 and counts[0] == SPLITS * (2 ** 30 // SPLITS)
    # A capped render says so and still returns the right (uniform) image.
    scene = textured_scene()
    uniform = Scene(40, 40, (constant_layer(100, 100, (0.5, 0.2, 0.1), 1.0, (-30, -30), (0.002, 0.0, 0.3)),))
    result = render(uniform, Lens(K=10.0, focus_disparity=0.5), RayBudget(target_db=80.0, max_rays_per_pixel=64))
    np.testing.assert_allclose(result.linear, np.broadcast_to((0.5, 0.2, 0.1), result.linear.shape), rtol=1e-5)
    capped = render(scene, Lens(K=10.0, focus_disparity=0.5), RayBudget(target_db=60.0, max_rays_per_pixel=32))
    assert capped.stats["target"]["cap_hit"] and not capped.stats["target"]["met"]
    assert capped.stats["samples_per_pixel"]["max"] <= 32 and capped.linear.max() > 0.0


def test_fixed_mode_refinement_shares_rays_in_proportion_to_display_noise():
    from renderers.raytrace.refine import REFINE_FACTOR, refined_samples
    rays = np.full((20, 40), 6 * SPLITS, np.int64)
    variance = np.zeros((20, 40, 3))
    variance[:, :20] = 0.005 ** 2
    variance[:, 20:] = 0.02 ** 2   # four times the standard deviation on the right
    refined = refined_samples(variance, rays, cap=1 << 16)
    left, right = refined[:, :15], refined[:, 25:]
    assert np.all(refined >= rays) and np.all(refined % SPLITS == 0)
    assert abs(right.mean() / left.mean() / 4.0 - 1.0) < 0.1  # n proportional to sigma (rounding to SPLITS)
    assert abs(refined.sum() / rays.sum() / (1 + REFINE_FACTOR) - 1.0) < 0.05  # rounding up to SPLITS
    # One-ray (exact) pixels are never refined.
    rays[:, :5] = 1
    assert np.all(refined_samples(variance, rays, cap=1 << 16)[:, :5] == 1)

