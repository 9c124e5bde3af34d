"""Numerical hard cases: the edges of every renderer, map and writer, against closed forms.

Each case names the edge it stands on (radius, gamma, alpha, slope, size,
focus, closed-form domain). Images are tiny and the ray budget low, so the
whole module runs in seconds; where a result is a noisy estimate the bound
is a multiple of its own binomial standard deviation.
"""
import math

import numpy as np
import pytest
from conftest import LOW_BUDGET, assert_every_output_finite_and_in_range, background, constant_layer

from datagen.assets import load_library
from datagen.pipeline.scene_job import HALF_MAX, _to_half
from datagen.dataset.targets import iunet_targets
from datagen.cli import main
from datagen.io.exr import read_exr, write_exr
from datagen.sampler import SamplerConfig, sample_scene
from renderers import edge_analysis
from renderers.color import to_display, to_linear
from renderers.composite import composite_all_in_focus
from renderers.errors import InvalidInput
from renderers.raytrace import RayBudget, render
from renderers.raytrace.budget import samples_for_radius
from renderers.raytrace.layers import hit_point
from renderers.scatter import NORM_EPSILON, scatter_render
from renderers.scene import MAX_PLANE_SLOPE_BLUR, Layer, Lens, Scene


# -- radii -------------------------------------------------------------------

def test_zero_blur_everywhere_returns_the_composite_exactly_in_every_renderer():
    scene = Scene(12, 12, (constant_layer(5, 4, (0.9, 0.2, 0.1), 0.6, (3, 2), (0, 0, 0.8)),
                           background(12, (0.1, 0.3, 0.9), 0.3, 0)))
    for lens in (Lens(K=0.0, focus_disparity=0.5, gamma=2.2), Lens(K=0.0, focus_disparity=1.0, gamma=5.0)):
        traced, composite, defocus, bokeh, dilated, error = assert_every_output_finite_and_in_range(scene, lens)
        np.testing.assert_array_equal(traced.linear, composite.linear)
        np.testing.assert_array_equal(bokeh, to_display(composite.linear, lens.gamma))
        assert not dilated.any() and not error.any() and traced.plan.samples_per_pixel["max"] == 1


def test_focal_plane_exactly_on_a_layer_keeps_that_layer_sharp():
    # The foreground is in focus; the background behind it is blurred.
    front = constant_layer(4, 4, (1.0, 0.5, 0.0), 1.0, (4, 4), (0, 0, 0.7))
    scene = Scene(12, 12, (front, background(12, (0.0, 0.0, 1.0), 0.2, 12)))
    lens = Lens(K=20.0, focus_disparity=0.7)
    traced, composite, defocus, bokeh, dilated, error = assert_every_output_finite_and_in_range(scene, lens)
    inside = (slice(4, 8), slice(4, 8))
    # A ray through an in-focus opaque layer hits it at its film point: the square is exact.
    np.testing.assert_array_equal(traced.linear[inside], composite.linear[inside])
    assert np.all(defocus[inside] == 0.0)
    assert np.all(dilated[inside] == 0.0)  # the blurred background is behind: it never wins


def test_sub_half_pixel_blur_moves_an_edge_by_the_mean_disc_segment():
    # A white 4x4 square blurred by r = 0.3 px over black. A film point at distance t from a
    # straight edge sees the segment of the disc beyond it; over the pixel, the mean
    # fraction is (2/3) r^3 / (pi r^2) = 2 r / (3 pi), gained outside the edge, lost inside.
    radius = 0.3
    front = constant_layer(4, 4, (1.0, 1.0, 1.0), 1.0, (4, 4), (0, 0, 0.6))
    scene = Scene(12, 12, (front, background(12, (0.0, 0.0, 0.0), 0.0, 2)))
    lens = Lens(K=radius / 0.6, focus_disparity=0.0, gamma=1.0)
    budget = RayBudget(quality=64.0)
    traced, composite, *_ = assert_every_output_finite_and_in_range(scene, lens, budget)
    change = np.abs(traced.linear[..., 0] - composite.linear[..., 0])
    edges = np.zeros((12, 12), bool)   # pixels on either side of an edge, > r from its corners
    edges[5:7, [3, 4, 7, 8]] = edges[[3, 4, 7, 8], 5:7] = True
    reached = np.zeros((12, 12), bool)  # the square dilated by r, in whole pixels
    reached[3:9, 3:9] = True
    assert not change[~reached].any()   # beyond the blur: one exact ray, no change
    assert not change[5:7, 5:7].any()   # inside the square every ray hits it
    expected = 2 * radius / (3 * math.pi)
    rays = int(samples_for_radius(np.array(radius), np.array(True), budget.quality)) * edges.sum()
    assert abs(change[edges].mean() - expected) < 5 * math.sqrt(expected / rays)


def test_blur_larger_than_the_image_spreads_a_square_by_its_area_over_the_disc():
    # Ray tracer: a lone 6x6 square blurred by r = 30 px shows colour A / (pi r^2) at every pixel.
    radius, side = 30.0, 6
    scene = Scene(8, 8, (constant_layer(side, side, (1.0, 1.0, 1.0), 1.0, (1, 1), (0, 0, 0.6)),))
    lens = Lens(K=radius / 0.6, focus_disparity=0.0, gamma=1.0)
    traced, *_ = assert_every_output_finite_and_in_range(scene, lens, RayBudget(quality=0.2, exact=False))
    expected = side * side / (math.pi * radius ** 2)
    rays = traced.stats["samples_per_pixel"]["total"]
    sigma = math.sqrt(expected * (1 - expected) / rays)
    assert abs(traced.linear[..., 0].mean() - expected) < 5 * sigma
    # A single fronto-parallel layer is also computed exactly (renderers.raytrace.exact): no rays.
    exact, *_ = assert_every_output_finite_and_in_range(scene, lens, RayBudget())
    assert exact.stats["samples_per_pixel"]["total"] == 0
    np.testing.assert_allclose(exact.linear[..., 0], expected, rtol=1e-4)


def test_blur_larger_than_the_image_makes_alg2_and_alg3_global_averages():
    # Every source covers every pixel with its core: B_j = (sum w_i I_i^g / sum w_i)^(1/g)
    # with w_i = 1 / (r_i^2 + 0.2), the same for all j; S^d_j = max S.
    rng = np.random.default_rng(5)
    image = rng.random((5, 7, 3)).astype(np.float32)
    defocus = rng.choice([-1.0, 1.0], (5, 7)).astype(np.float32) * rng.uniform(20.0, 40.0, (5, 7)).astype(np.float32)
    gamma = 3.0
    bokeh, dilated = scatter_render(image, defocus, gamma)
    weight = 1.0 / (defocus.astype(np.float64) ** 2 + NORM_EPSILON)
    mean = (weight[..., None] * image.astype(np.float64) ** gamma).sum((0, 1)) / weight.sum()
    np.testing.assert_allclose(bokeh, np.broadcast_to(mean ** (1 / gamma), bokeh.shape), rtol=1e-5)
    assert np.all(dilated == defocus.max())


@pytest.mark.parametrize("K", [0.0, 200.0])
def test_extreme_K_on_a_uniform_scene_stays_uniform(K):
    colour = (0.25, 0.5, 2.0)
    scene = Scene(6, 6, (background(6, colour, 0.9, 200),))
    lens = Lens(K=K, focus_disparity=0.1, gamma=2.0)  # 160 px of blur at K = 200
    traced, composite, defocus, bokeh, dilated, error = assert_every_output_finite_and_in_range(
        scene, lens, RayBudget(quality=0.002))
    np.testing.assert_allclose(traced.linear, np.broadcast_to(colour, traced.linear.shape), rtol=1e-6)
    np.testing.assert_allclose(bokeh, to_display(composite.linear, 2.0), rtol=1e-5)
    assert np.all(dilated == defocus) and not error.any()


# -- gamma and HDR -----------------------------------------------------------

@pytest.mark.parametrize("gamma", [1.0, 5.0])
def test_exact_zero_pixels_stay_exactly_zero(gamma):
    black = np.zeros((6, 6, 3), np.float32)
    assert not to_display(black, gamma).any() and not to_linear(black, gamma).any()
    bokeh, _ = scatter_render(black, np.full((6, 6), 3.0, np.float32), gamma)
    assert not bokeh.any()
    scene = Scene(6, 6, (background(6, (0.0, 0.0, 0.0), 0.5, 4),))
    traced = render(scene, Lens(K=8.0, focus_disparity=0.0, gamma=gamma), LOW_BUDGET)
    assert not traced.linear.any() and not traced.error_estimate.any()


@pytest.mark.parametrize("gamma", [1.0, 5.0])
def test_hdr_highlight_of_1e4_stays_finite_bounded_and_fits_half(gamma):
    highlight = constant_layer(2, 2, (1e4, 1e4, 1e4), 1.0, (5, 5), (0, 0, 0.8))
    scene = Scene(12, 12, (highlight, background(12, (0.05, 0.05, 0.05), 0.2, 8)))
    lens = Lens(K=10.0, focus_disparity=0.2, gamma=gamma)
    traced, composite, defocus, bokeh, *_ = assert_every_output_finite_and_in_range(scene, lens)
    # Alg. 2 is a convex blend in linear light: no display value exceeds the input's largest.
    assert bokeh.max() <= (1e4 ** (1 / gamma)) * (1 + 1e-5)
    # The ray tracer's pixels are means of texels: <= the highlight.
    assert traced.linear.max() <= 1e4 * (1 + 1e-6)
    for values in (traced.linear, bokeh, composite.linear):
        stored = _to_half(values, "test")
        assert stored.clamped == 0 and np.isfinite(stored.array).all()
        np.testing.assert_allclose(stored.array.astype(np.float32), values, rtol=2 ** -11, atol=1e-7)


def test_half_channels_clamp_beyond_65504_and_count_it(tmp_path):
    # The build's documented rule (docs/dataset-format.md): clamp to [0, 65504], count, never inf.
    values = np.array([[[1e4, 65504.0, 1e5]]], np.float32)
    stored = _to_half(values, "test")
    assert stored.clamped == 1
    write_exr(tmp_path / "hdr.exr", {"bokeh": stored.array})
    read, _ = read_exr(tmp_path / "hdr.exr")
    np.testing.assert_array_equal(read["bokeh"].astype(np.float32), [[[1e4, HALF_MAX, HALF_MAX]]])
    with pytest.raises(FloatingPointError, match="NaN or infinite"):
        _to_half(np.array([np.inf], np.float32), "test")


# -- alpha -------------------------------------------------------------------

def test_alpha_1e8_is_seen_as_light_not_as_the_nearest_surface():
    faint = constant_layer(12, 12, (1.0, 1.0, 1.0), 1e-8, (-2, -2), (0, 0, 0.9))
    scene = Scene(8, 8, (faint, background(8, (0.5, 0.0, 0.0), 0.3, 4)))
    lens = Lens(K=4.0, focus_disparity=0.3)
    traced, composite, defocus, *_ = assert_every_output_finite_and_in_range(scene, lens)
    # The background contributes most: its disparity and no depth edge at the faint layer.
    assert np.all(composite.layer_id == 1) and np.allclose(composite.disparity, 0.3)
    np.testing.assert_allclose(composite.linear[..., 0], 1e-8 + (1 - 1e-8) * 0.5, rtol=1e-6)


def test_alpha_just_below_one_leaks_exactly_its_transmittance():
    alpha = float(np.nextafter(np.float32(1.0), np.float32(0.0)))  # 1 - 6e-8, the largest float32 < 1
    near = constant_layer(12, 12, (0.0, 0.0, 0.0), alpha, (-2, -2), (0, 0, 0.9))
    scene = Scene(8, 8, (near, background(8, (1e4, 1e4, 1e4), 0.3, 4)))
    traced, composite, *_ = assert_every_output_finite_and_in_range(scene, Lens(K=0.0, focus_disparity=0.5))
    np.testing.assert_allclose(traced.linear, (1.0 - alpha) * 1e4, rtol=1e-3)
    assert np.all(composite.alpha <= 1.0) and np.all(composite.layer_id == 0)


def test_fully_transparent_layer_changes_nothing():
    back = background(10, (0.2, 0.6, 0.4), 0.3, 6)
    clear = Layer(np.zeros((10, 10, 4), np.float32), (0, 0), (0.0, 0.0, 0.95))
    lens = Lens(K=10.0, focus_disparity=0.6)
    with_clear = assert_every_output_finite_and_in_range(Scene(10, 10, (clear, back)), lens)
    alone = assert_every_output_finite_and_in_range(Scene(10, 10, (back,)), lens)
    for ours, reference in zip(with_clear, alone):
        if isinstance(ours, np.ndarray):
            np.testing.assert_array_equal(ours, reference)
    np.testing.assert_array_equal(with_clear[0].linear, alone[0].linear)


def test_an_opaque_uniform_layer_covering_everything_hides_what_lies_behind():
    colour = (0.3, 0.7, 0.1)
    cover = background(10, colour, 0.8, 12)
    rng = np.random.default_rng(2)
    behind = Layer(np.concatenate([rng.random((40, 40, 3)), np.ones((40, 40, 1))], axis=2).astype(np.float32),
                   (-15, -15), (0.0, 0.0, 0.1))
    lens = Lens(K=10.0, focus_disparity=0.1)  # the cover is blurred (r = 7), what is behind is sharp
    traced, composite, defocus, bokeh, dilated, error = assert_every_output_finite_and_in_range(
        Scene(10, 10, (cover, behind)), lens)
    np.testing.assert_allclose(traced.linear, np.broadcast_to(colour, traced.linear.shape), rtol=1e-6)
    assert np.all(composite.layer_id == 0) and not error.any()


def test_coplanar_layers_render_as_their_premultiplied_composite():
    rng = np.random.default_rng(4)
    plane = (0.002, -0.001, 0.5)
    rgba = np.zeros((20, 20, 4), np.float32)
    rgba[..., 3] = rng.random((20, 20))
    rgba[..., :3] = rng.random((20, 20, 3)) * rgba[..., 3:]
    front = Layer(rgba, (-5, -5), plane)
    back = Layer(np.concatenate([rng.random((20, 20, 3)), np.ones((20, 20, 1))], axis=2).astype(np.float32),
                 (-5, -5), plane)
    merged = composite_all_in_focus(Scene(20, 20, (Layer(rgba, (0, 0), plane), Layer(back.rgba, (0, 0), plane))))
    single = Layer(np.concatenate([merged.linear, merged.alpha[..., None]], axis=2), (-5, -5), plane)
    lens = Lens(K=8.0, focus_disparity=0.3)
    budget = RayBudget(quality=0.5, seed=1, exact=False)  # the control variate applies to one layer only
    two = render(Scene(10, 10, (front, back)), lens, budget)
    one = render(Scene(10, 10, (single,)), lens, budget)
    np.testing.assert_allclose(two.linear, one.linear, rtol=1e-5, atol=1e-6)


def test_touching_tilted_layer_renders_finite():
    # A tilted plane that touches the fronto layer behind it along the line x = 0.
    touching = constant_layer(8, 8, (1.0, 1.0, 1.0), 1.0, (0, 0), (0.01, 0.0, 0.4))
    scene = Scene(8, 8, (touching, background(8, (0.2, 0.2, 0.2), 0.4, 6)))
    assert_every_output_finite_and_in_range(scene, Lens(K=10.0, focus_disparity=0.9))


# -- the ray-plane solve near its degenerate limit ----------------------------

@pytest.mark.parametrize("K", [10.0, 200.0])
def test_ray_plane_hit_solves_the_thin_lens_equation_just_under_the_slope_bound(K):
    slope = MAX_PLANE_SLOPE_BLUR / K * (1 - 1e-12)
    a, b, c, focus = slope * 0.6, slope * 0.8, 0.5, 0.2
    for angle in np.linspace(0, 2 * math.pi, 17):
        ux, uy = math.cos(angle), math.sin(angle)  # on the rim: angle 0.927 is along the gradient
        px, py = hit_point(3.5, 4.5, ux, uy, K, focus, a, b, c)
        defocus = K * (a * px + b * py + c - focus)
        assert math.isfinite(px) and math.isfinite(py)
        assert abs(px - (3.5 + defocus * ux)) < 1e-9 and abs(py - (4.5 + defocus * uy)) < 1e-9


def test_slope_bound_accepts_just_under_and_refuses_just_over():
    K = 200.0
    layer = lambda slope: constant_layer(1, 1, (1.0, 1.0, 1.0), 1.0, (0, 0), (slope, 0.0, 0.5))  # noqa: E731
    under = Scene(1, 1, (layer(MAX_PLANE_SLOPE_BLUR / K * (1 - 1e-9)),))
    lens = Lens(K=K, focus_disparity=0.5)
    assert_every_output_finite_and_in_range(under, lens, RayBudget(quality=0.01))
    over = Scene(1, 1, (layer(MAX_PLANE_SLOPE_BLUR / K * (1 + 1e-9)),))
    with pytest.raises(InvalidInput, match="K \\* \\|grad d\\| = 0.900 exceeds 0.9"):
        render(over, lens)


# -- tiny images, empty scenes, a foreground larger than the frame --------------

@pytest.mark.parametrize("width, height", [(1, 1), (9, 1), (1, 9)])
def test_tiny_images_through_every_renderer_map_pyramid_and_writer(tmp_path, width, height):
    front = constant_layer(1, 1, (1.0, 0.5, 0.2), 1.0, (0, 0), (0, 0, 0.9))
    scene = Scene(width, height, (front, background(max(width, height), (0.1, 0.2, 0.3), 0.1, 30)))
    lens = Lens(K=30.0, focus_disparity=0.1, gamma=2.2)  # 24 px of blur on a 1-9 px image
    traced, composite, defocus, bokeh, dilated, error = assert_every_output_finite_and_in_range(scene, lens)
    steps = iunet_targets(to_display(composite.linear, lens.gamma), to_display(traced.linear, lens.gamma),
                          defocus, dilated, lens.gamma)
    assert steps and all(min(step["image"].shape[:2]) >= 1 for step in steps)
    write_exr(tmp_path / "tiny.exr", {"bokeh": _to_half(traced.linear, "test").array, "defocus": defocus})
    read, _ = read_exr(tmp_path / "tiny.exr")
    assert read["bokeh"].shape == (height, width, 3)
    np.testing.assert_array_equal(read["defocus"], defocus)


def test_empty_scene_renders_black_with_no_coverage():
    traced = render(Scene(5, 3, ()), Lens(K=10.0, focus_disparity=0.5))
    assert not traced.linear.any() and not traced.alpha.any()
    assert traced.plan.samples_per_pixel["max"] == 0


def test_sampled_scene_without_foregrounds_is_its_background_alone():
    sampled = sample_scene(SamplerConfig(width=16, height=16, K_max=8.0, n_foregrounds=0), 0, 0, load_library())
    assert len(sampled.scene.layers) == 1 and np.all(sampled.composite.layer_id == 0)
    lens = Lens(K=8.0, focus_disparity=float(sampled.composite.disparity.mean()), gamma=2.0)
    traced, *_ = assert_every_output_finite_and_in_range(sampled.scene, lens)
    np.testing.assert_allclose(traced.alpha, 1.0, rtol=1e-6)  # the background covers frame + margin


def test_foreground_larger_than_the_frame_covers_it_at_any_blur():
    colour = (0.9, 0.8, 0.7)
    big = constant_layer(60, 60, colour, 1.0, (-25, -25), (0, 0, 0.9))
    scene = Scene(10, 10, (big, background(10, (0.0, 0.0, 1.0), 0.1, 30)))
    traced, composite, *_ = assert_every_output_finite_and_in_range(scene, Lens(K=25.0, focus_disparity=0.1))
    np.testing.assert_allclose(traced.linear, np.broadcast_to(colour, traced.linear.shape), rtol=1e-6)


# -- focus disparity edges -----------------------------------------------------

@pytest.mark.parametrize("focus, sign", [(0.0, 1.0), (1.0, -1.0)])
def test_focus_at_the_ends_of_the_range_puts_everything_on_one_side(focus, sign):
    front = constant_layer(4, 4, (1.0, 1.0, 1.0), 1.0, (3, 3), (0, 0, 0.7))
    scene = Scene(10, 10, (front, background(10, (0.2, 0.2, 0.2), 0.3, 10)))
    _, _, defocus, _, dilated, _ = assert_every_output_finite_and_in_range(scene, Lens(K=10.0, focus_disparity=focus))
    assert np.all(sign * defocus > 0) and np.all(sign * dilated > 0)


@pytest.mark.parametrize("focus", [-1e-9, 1.0 + 1e-9, math.nan])
def test_focus_outside_the_unit_range_is_refused(focus):
    with pytest.raises(InvalidInput, match="focus_disparity"):
        Lens(K=10.0, focus_disparity=focus)


# -- the closed forms of Sec. 1 at their domain edges ---------------------------

def test_segment_measure_at_the_ends_of_arccos():
    assert edge_analysis.segment_measure(1.0) == 0.0              # the disc just touches the edge
    assert edge_analysis.segment_measure(np.inf) == 0.0           # it does not reach the edge
    assert edge_analysis.segment_measure(0.0) == pytest.approx(math.pi / 2, rel=1e-15)  # half disc


@pytest.mark.parametrize("gap", [1e-16, 1e-12, 1e-8, 1e-5, 1e-3])
def test_segment_measure_just_inside_the_edge_matches_its_expansion(gap):
    # theta = arccos(1 - h) = sqrt(2h) (1 + h / 12 + 3 h^2 / 160); theta - sin cos = (2 theta)^3 / 12 - ...
    ratio = 1.0 - gap
    h = 1.0 - ratio  # the representable gap
    theta = math.sqrt(2 * h) * (1 + h / 12 + 3 * h * h / 160)
    double = 2 * theta
    expected = sum((-1) ** (k + 1) * double ** (2 * k + 1) / math.factorial(2 * k + 1) for k in range(1, 8)) / 2
    assert edge_analysis.segment_measure(ratio) == pytest.approx(expected, rel=1e-12)


def test_segment_measure_is_continuous_where_the_series_takes_over():
    # theta = 1e-2 is where the series replaces theta - sin theta cos theta.
    ratios = np.cos(np.array([1e-2 * (1 - 1e-9), 1e-2 * (1 + 1e-9)]))
    below, above = edge_analysis.segment_measure(ratios)
    assert above == pytest.approx(below, rel=1e-7)


@pytest.mark.parametrize("case", edge_analysis.CASES)
def test_colour_difference_on_the_edges_of_its_domain(case):
    edge = np.array([0.0, 1e-12, 0.5, 1 - 1e-12, 1.0])
    alpha, beta = np.meshgrid(edge, edge, indexing="ij")
    difference = edge_analysis.color_difference(case, alpha, beta)
    assert np.isfinite(difference).all()
    assert difference.min() >= -1e-15 and difference.max() <= edge_analysis.PAPER_MAXIMA[case] + 1e-12
    # Equal radii (beta = 1): scattering is exact, H = 0 at every distance.
    assert np.all(np.abs(difference[:, -1]) < 1e-15)
    for rendering in (edge_analysis.real_rendering, edge_analysis.scattering_rendering):
        values = rendering(case, alpha, beta)
        assert np.isfinite(values).all() and values.min() >= 0.0 and values.max() <= 1.0 + 1e-15


# -- through the build and its writers ---------------------------------------------

def test_build_writes_an_exact_in_focus_variant_and_a_finite_K200_one(tmp_path):
    # Variant 0: K = 0, d_f = 0, gamma 1; variant 1: K = 200, d_f = 1, gamma 5 (grid draws).
    out = tmp_path / "extremes"
    grids = ['lens.K={dist="grid", low=0, high=200, count=2}', "lens.K_max=200.0",
             'lens.focus_range="absolute"', 'lens.focus_disparity={dist="grid", low=0, high=1, count=2}',
             'lens.gamma={dist="grid", low=1, high=5, count=2}']
    argv = ["build", "--scenes", "1", "--out", str(out), "--size", "16", "--workers", "1", "--no-progress"]
    for item in ["variants=2", "scene.n_foregrounds=3", "render.quality=0.01", "corruption.count=1", *grids]:
        argv += ["--set", item]
    assert main(argv) == 0
    scene, _ = read_exr(out / "scene_000000" / "scene.exr")
    sharp, _ = read_exr(out / "scene_000000" / "variant_00.exr")
    np.testing.assert_array_equal(sharp["bokeh_linear"], scene["aif_linear"])
    # The input is the 8-bit camera image of the all-in-focus; in focus, Alg. 2 returns it.
    camera = np.rint(np.clip(scene["aif_linear"].astype(np.float32), 0, 1) * 255) / np.float32(255)
    np.testing.assert_array_equal(sharp["image"], camera)
    np.testing.assert_array_equal(sharp["classical"], camera.astype(np.float16))
    assert not (sharp["defocus"].any() or sharp["defocus_dilated"].any() or sharp["error_map"].any())
    blurred, attributes = read_exr(out / "scene_000000" / "variant_01.exr")
    assert (attributes["K"], attributes["focus_disparity"], attributes["gamma"]) == (200.0, 1.0, 5.0)
    for name, values in blurred.items():
        assert np.isfinite(values).all(), name
    assert np.all(blurred["defocus"] <= 0.0) and np.all(blurred["defocus_dilated"] >= blurred["defocus"])
    assert 0.0 <= blurred["error_map"].min() and blurred["error_map"].max() <= 1.0
    linear = blurred["bokeh_linear"].astype(np.float32)
    np.testing.assert_allclose(blurred["bokeh"].astype(np.float32), linear ** (1 / 5), rtol=2e-3, atol=1e-3)
