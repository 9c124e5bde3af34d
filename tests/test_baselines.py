"""The grid baselines: ``mpib`` pinned to MPIB's arithmetic, ``grid_fair`` equal to it, both near the tracer."""
import math

import numpy as np
import pytest
from conftest import background, constant_layer

from datagen.assets import load_library
from datagen.bench.accuracy import SCENE_LADDER, ladder_scene
from renderers.baselines import mpib_aperture_grid, render_grid_fair, render_mpib, render_scrambled_points
from renderers.aperture import aperture_corners, polygon_radius_factor
from renderers.baselines.grid_fair import _scrambled_points
from renderers.composite import composite_all_in_focus
from renderers.errors import InvalidInput
from renderers.raytrace import RayBudget, render
from renderers.scene import Aperture, Layer, Lens, Scene


def mpib_pixel(x, y, images, alphas, coffs, K, df, samples_per_side):
    """MPIB's kernel for one pixel, restated in its own terms: integer pixel coordinates (texel centres),
    frame-sized straight-colour images and alphas, planes in depth z = A X + B Y + C, focus depth df."""
    height, width = alphas.shape[1:]
    num, total = 0.0, np.zeros(3)
    for i in range(samples_per_side):
        for j in range(samples_per_side):
            xs, ys = i * 2 / (samples_per_side - 1) - 1, j * 2 / (samples_per_side - 1) - 1
            if xs ** 2 + ys ** 2 > 1:
                continue
            u, v = xs * K, ys * K
            alpha_prev = 1.0
            for (A, B, C), image, alpha in zip(coffs, images, alphas):
                t = (A * u + B * v + C) / (df - A * (df * x - u) - B * (df * y - v) + 1e-5)
                x_map = (t * (df * x - u) + u) / (t * df + 1e-5)
                y_map = (t * (df * y - v) + v) / (t * df + 1e-5)
                if not (0 <= y_map < height and 0 <= x_map < width):
                    continue
                x1, y1 = int(x_map), int(y_map)
                x2, y2 = x1 + 1, y1 + 1
                x2_, y2_ = min(x2, width - 1), min(y2, height - 1)
                f1, f2 = (x2 - x_map) * alpha[y1, x1], (x_map - x1) * alpha[y1, x2_]
                f3, f4 = (x2 - x_map) * alpha[y2_, x1], (x_map - x1) * alpha[y2_, x2_]
                alpha_curr = (y2 - y_map) * (f1 + f2) + (y_map - y1) * (f3 + f4)
                if alpha_curr < 0.01:
                    continue
                total += alpha_prev * ((y2 - y_map) * (f1 * image[y1, x1] + f2 * image[y1, x2_])
                                       + (y_map - y1) * (f3 * image[y2_, x1] + f4 * image[y2_, x2_]))
                num += alpha_curr * alpha_prev
                if alpha_curr > 0.99:
                    break
                alpha_prev *= 1 - alpha_curr
    return total / num


def test_mpib_matches_a_restatement_of_mpibs_kernel_in_its_own_depth_terms():
    rng = np.random.default_rng(5)
    size, K, d_f = 24, 6.0, 0.5
    # Three frame-sized layers, as MPIB holds them: a soft-edged disc, a translucent square, a tilted background.
    yy, xx = np.mgrid[0:size, 0:size]
    disc = np.clip(4.0 - np.hypot(xx - 9, yy - 11), 0.0, 1.0)
    square = np.where((xx >= 12) & (xx < 20) & (yy >= 4) & (yy < 14), 0.6, 0.0)
    alphas = np.stack([disc, square, np.ones((size, size))])
    images = rng.uniform(0.1, 3.0, (3, size, size, 3))  # straight colour, HDR
    planes = [(0.0, 0.0, 0.9), (0.004, -0.003, 0.7), (0.006, 0.004, 0.15)]  # disparity a x + b y + c
    layers = tuple(Layer(np.concatenate([images[k] * alphas[k][..., None], alphas[k][..., None]], axis=2)
                         .astype(np.float32), (0, 0), (a, b, c - 0.5 * (a + b))) for k, (a, b, c) in enumerate(planes))
    # The project's image point x + 0.5 is MPIB's integer pixel x, hence c - (a + b) / 2 above.
    ours = render_mpib(Scene(size, size, layers), Lens(K=K, focus_disparity=d_f), 7)
    # MPIB's Eq. 7 coefficients: 1/z = a x + b y + c  <=>  z = -a/c X - b/c Y + 1/c (X = x z, Y = y z).
    coffs = [(-a / c, -b / c, 1 / c) for a, b, c in planes]
    stored = [layer.rgba for layer in layers]
    images32 = [np.where(s[..., 3:] > 0, s[..., :3] / np.maximum(s[..., 3:], 1e-30), 0.0) for s in stored]
    alphas32 = np.stack([s[..., 3] for s in stored]).astype(np.float64)
    for x, y in [(9, 11), (12, 4), (16, 13), (3, 20), (20, 2), (11, 8)]:
        expected = mpib_pixel(x, y, images32, alphas32, coffs, K, 1 / d_f, 7)
        np.testing.assert_allclose(ours.linear[y, x], expected, rtol=2e-4, atol=2e-4, err_msg=f"pixel {(x, y)}")


def test_mpib_grid_keeps_its_end_points():
    three = {tuple(p) for p in mpib_aperture_grid(3)}
    assert three == {(-1.0, 0.0), (0.0, -1.0), (0.0, 0.0), (0.0, 1.0), (1.0, 0.0)}
    assert len(mpib_aperture_grid(5)) == 13
    # 51 per side (MPIB's default): the 1961 lattice points of radius <= 25, less the few exact boundary points
    # (Pythagorean triples) that x^2 + y^2 <= 1 rounds away in float64, as in MPIB's own Python loop.
    assert 1950 <= len(mpib_aperture_grid(51)) <= 1961
    assert np.all(np.hypot(*mpib_aperture_grid(9, 6, 0.3).T) <= 1.0) and len(mpib_aperture_grid(9, 6, 0.3)) < 49
    with pytest.raises(InvalidInput, match=">= 3"):
        mpib_aperture_grid(2)


def test_bilinear_lookup_at_the_pixel_centre_by_hand():
    # Opaque fronto-parallel ramp v = |col - 5| at d = 1, focus 0.5, K = 1: the 3x3 grid's rays shift the lookup
    # by 0.5 u. Pixel 5 reads texel-centre coordinates 4.5, 5, 5, 5, 5.5 -> 0.5, 0, 0, 0, 0.5; mean 0.2.
    rgba = np.ones((30, 30, 4), np.float32)
    rgba[..., :3] = np.abs(np.arange(30) - 15.0)[None, :, None]
    scene = Scene(12, 12, (Layer(rgba, (-10, -10), (0.0, 0.0, 1.0)),))
    image = render_mpib(scene, Lens(K=1.0, focus_disparity=0.5), 3).linear
    assert image[4, 5, 0] == pytest.approx(0.2, abs=1e-6)   # column 5 is texel 15, the ramp's kink
    assert image[4, 8, 0] == pytest.approx(3.0, abs=1e-6)   # on the straight part the shifts cancel
    # In focus every ray reads the texel centre: exactly the all-in-focus composite.
    flat = render_mpib(scene, Lens(K=0.0, focus_disparity=0.5), 5).linear
    np.testing.assert_array_equal(flat, composite_all_in_focus(scene).linear)


def test_alpha_thresholds_and_normalisation_by_accumulated_weight():
    bright = background(8, (4.0, 4.0, 4.0), 0.2, 6)
    for alpha, expected in [(0.995, 0.5), (0.005, 4.0), (0.5, 0.5 * 0.5 + 0.5 * 4.0)]:
        front = constant_layer(20, 20, (0.5, 0.5, 0.5), alpha, (-6, -6), (0.0, 0.0, 0.8))
        result = render_mpib(Scene(8, 8, (front, bright)), Lens(K=3.0, focus_disparity=0.5), 5)
        # 0.995 > 0.99 stops the ray (the background's 0.005 share is dropped and W renormalises);
        # 0.005 < 0.01 is skipped; 0.5 composites front to back: C = 0.25 + 0.5 * 4, W = 1.
        np.testing.assert_allclose(result.linear, expected, rtol=1e-6)
    # One translucent layer alone: C / W is its straight colour, not colour over black; W per ray = 0.5.
    glass = Scene(8, 8, (constant_layer(20, 20, (0.3, 0.6, 0.9), 0.5, (-6, -6), (0.0, 0.0, 0.3)),))
    result = render_mpib(glass, Lens(K=2.0, focus_disparity=0.5), 5)
    np.testing.assert_allclose(result.linear, np.broadcast_to([0.3, 0.6, 0.9], (8, 8, 3)), rtol=1e-6)
    np.testing.assert_allclose(result.weight, 0.5, rtol=1e-6)


def test_no_hit_is_nan_as_in_mpib_and_counted():
    sparse = Scene(20, 20, (constant_layer(4, 4, (1, 1, 1), 1.0, (2, 2), (0.0, 0.0, 0.9)),))
    for renderer in (render_mpib, render_grid_fair):
        result = renderer(sparse, Lens(K=5.0, focus_disparity=0.5), 9)
        hole = np.isnan(result.linear).any(axis=2)
        assert hole[15:, 15:].all() and not hole[4, 4]
        assert result.uncovered == hole.sum() and np.all(result.weight[hole] == 0.0)


@pytest.fixture(scope="module")
def ladder():
    library = load_library()
    return [ladder_scene(spec, 64, library) for spec in SCENE_LADDER]


@pytest.mark.parametrize("samples_per_side", [3, 7, 15])
def test_grid_fair_is_mpib_with_less_work(ladder, samples_per_side):
    # The accuracy bench's scenes (circle and 6-blade, K 8-60, 37 layers) and a shifted lens: trimming and
    # culling must not change a single lookup.
    for bench in ladder:
        for lens in (bench.lens, Lens(K=bench.lens.K / 2, focus_disparity=0.9, aperture=bench.lens.aperture)):
            faithful = render_mpib(bench.scene, lens, samples_per_side)
            fair = render_grid_fair(bench.scene, lens, samples_per_side)
            np.testing.assert_allclose(fair.linear, faithful.linear, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(fair.weight, faithful.weight, rtol=1e-6, atol=1e-6)


def smooth_scene(size=32, margin=20):
    """A low-frequency tilted background and a soft-edged smooth foreground: where bilinear texels
    at the pixel centre and box texels over the footprint describe the same image."""
    side = size + 2 * margin
    yy, xx = np.mgrid[0:side, 0:side] / side
    back = np.ones((side, side, 4), np.float32)
    back[..., 0], back[..., 1], back[..., 2] = (0.5 + 0.4 * np.sin(2 * math.pi * xx),
                                                0.5 + 0.4 * np.cos(2 * math.pi * yy), 0.6)
    fy, fx = np.mgrid[0:16, 0:16]
    # A raised-cosine bump peaking at 0.8: smooth everywhere and below MPIB's stop threshold (0.99).
    alpha = 0.8 * np.cos(0.5 * math.pi * np.clip(np.hypot(fx - 7.5, fy - 7.5) / 8.0, 0.0, 1.0)) ** 2
    front = np.zeros((16, 16, 4), np.float32)
    front[..., :3], front[..., 3] = alpha[..., None] * (0.9, 0.3, 0.2), alpha
    return Scene(size, size, (Layer(front, (8, 9), (0.0, 0.0, 0.8)),
                              Layer(back, (-margin, -margin), (0.002, 0.001, 0.2))))


@pytest.mark.parametrize("aperture", [Aperture(), Aperture(6, 0.3)])
def test_both_converge_to_the_tracer_on_a_smooth_scene(aperture):
    # The reference is the tracer at 16x its default quality (its own noise is ~2e-4 RMS here); the grid's
    # error falls with its size down to about that (an odd grid's error is not monotone at small sizes,
    # hence 11, 21, 41).
    scene, lens = smooth_scene(), Lens(K=8.0, focus_disparity=0.5, aperture=aperture)
    reference = render(scene, lens, RayBudget(quality=16.0, seed=3)).linear
    errors = [np.sqrt(np.mean((render_grid_fair(scene, lens, n).linear - reference) ** 2)) for n in (11, 21, 41)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 4e-4, errors
    faithful = render_mpib(scene, lens, 41).linear
    assert np.sqrt(np.mean((faithful - reference) ** 2)) == pytest.approx(errors[2], rel=1e-3)


@pytest.mark.parametrize("aperture", [Aperture(), Aperture(6, 0.3)], ids=["circle", "6-blade"])
def test_scrambled_points_converge_to_the_grid_and_only_the_point_set_differs(aperture):
    # The same rays from the pixel centre, lookups and C / W as grid-fair: at many points the two agree
    # (a mis-oriented or non-uniform aperture map would leave a floor), and more points err less.
    scene, lens = smooth_scene(), Lens(K=8.0, focus_disparity=0.5, aperture=aperture)
    dense = render_grid_fair(scene, lens, 61).linear
    errors = [np.sqrt(np.mean((render_scrambled_points(scene, lens, n, seed=2).linear - dense) ** 2))
              for n in (16, 64, 1024)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 4e-4, errors
    again = render_scrambled_points(scene, lens, 64, seed=2)
    assert again.rays_per_pixel == 64 and again.samples_per_side == 0
    np.testing.assert_array_equal(again.linear, render_scrambled_points(scene, lens, 64, seed=2).linear)
    assert not np.array_equal(again.linear, render_scrambled_points(scene, lens, 64, seed=3).linear)
    # No blur: each tile traces one ray, the same one either way.
    sharp = Lens(K=0.0, focus_disparity=0.5, aperture=aperture)
    np.testing.assert_array_equal(render_scrambled_points(scene, sharp, 16).linear,
                                  render_grid_fair(scene, sharp, 5).linear)


@pytest.mark.parametrize("blades, rotation", [(0, 0.0), (6, 0.3), (5, 1.1)])
def test_scrambled_points_fill_the_aperture_mpibs_grid_is_cut_to(blades, rotation):
    # Every point lies inside the aperture that MPIB's grid keeps (a mirrored or turned map would put
    # points outside a rotated polygon), and the points reach its rim evenly.
    points = np.empty((4096, 2))
    _scrambled_points(7, 3, 5, blades, aperture_corners(blades, rotation), np.zeros(4, np.uint64),
                      np.zeros(4, np.uint64), points)
    radius = np.hypot(points[:, 0], points[:, 1])
    limit = np.array([1.0 if blades == 0 else polygon_radius_factor(x, y, blades, rotation) for x, y in points])
    assert (radius <= limit * (1 + 1e-12)).all() and (radius > 0.98 * limit).any()
    # Uniform over the area: centred, and a quarter of it within half the rim's distance.
    assert abs(points.mean(axis=0)).max() < 0.01 and abs((radius < 0.5 * limit).mean() - 0.25) < 0.01


@pytest.mark.parametrize("rays, seed", [(0, 0), (2.5, 0), (True, 0), (4, -1)])
def test_scrambled_points_refuse_bad_counts_and_seeds(rays, seed):
    scene, lens = smooth_scene(), Lens(K=8.0, focus_disparity=0.5)
    with pytest.raises(InvalidInput, match="use an integer"):
        render_scrambled_points(scene, lens, rays, seed)
