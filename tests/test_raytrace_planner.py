"""The planner's compiled passes and the exact sums against plain per-pixel restatements of their
definitions, the convergence fit against a per-pixel bisection, and the bound's rate read from the
previous round (not from the estimator's live array)."""
import importlib
import math

import numpy as np
import pytest

from renderers.aperture import aperture_corners
from renderers.raytrace import RayBudget, render
from renderers.raytrace.exact import CONTROL_MAX_BLUR, add_exact_values, footprint_weights
from renderers.raytrace.layers import pack_layers
from renderers.raytrace.planner import plan_work, sole_visible_layer
from renderers.raytrace.refine import MAX_EXPONENT, convergence_exponent
from renderers.scene import Aperture, Layer, Lens, Scene

# The module, not the function ``renderers.raytrace.render`` that the package exports under its name.
render_module = importlib.import_module("renderers.raytrace.render")


def _matted_scene(size: int = 40, seed: int = 3) -> tuple[Scene, Lens]:
    """A tilted opaque background, an opaque square with holes and a soft rim, a half-transparent
    strip and a clear layer with one opaque texel."""
    rng = np.random.default_rng(seed)
    back = np.ones((size + 20, size + 20, 4), np.float32)
    back[..., :3] = rng.random((size + 20, size + 20, 3))
    square = np.ones((18, 18, 4), np.float32)
    square[..., :3] = rng.random((18, 18, 3))
    square[0, :, 3] = square[:, -1, 3] = 0.5
    square[7:9, 7:9] = 0.0  # a hole
    strip = np.zeros((6, 30, 4), np.float32)
    strip[..., 3] = 0.5
    strip[..., 1] = 0.25
    clear = np.zeros((10, 10, 4), np.float32)
    clear[4, 4] = (1.0, 0.0, 0.0, 1.0)
    layers = (Layer(clear, (25, 2), (0.0, 0.0, 0.9)), Layer(strip, (3, 30), (0.0, 0.0, 0.7)),
              Layer(square, (8, 6), (0.0, 0.0, 0.6)), Layer(back, (-10, -10), (0.003, -0.002, 0.3)))
    return Scene(size, size, layers), Lens(K=8.0, focus_disparity=0.55, gamma=2.2, aperture=Aperture())


def _sole_by_definition(layers, reach, radii, height, width):
    """``sole_visible_layer``'s docstring read pixel by pixel: slice each reaching layer's alpha over
    the texel rectangle T_k and test it directly."""
    sole = np.full((height, width), -1, np.int64)
    for row in range(height):
        for col in range(width):
            reaching = [k for k in range(layers.count)
                        if reach[k, 0] <= col < reach[k, 2] and reach[k, 1] <= row < reach[k, 3]]
            for position, k in enumerate(reaching):
                x0, y0, w, h = layers.grid[k]
                alpha = layers.texels[layers.start[k]:layers.start[k] + w * h, 3].reshape(h, w)
                c0, c1 = math.floor(col - radii[k]) - x0, math.floor(col + 1 + radii[k]) - x0
                r0, r1 = math.floor(row - radii[k]) - y0, math.floor(row + 1 + radii[k]) - y0
                window = alpha[max(r0, 0):max(r1 + 1, 0), max(c0, 0):max(c1 + 1, 0)]
                if not window.any():
                    continue  # clear on its T: rays pass it
                inside = r0 >= 0 and c0 >= 0 and r1 < h and c1 < w
                opaque = inside and bool((window == 1.0).all())
                sole[row, col] = k if opaque or position == len(reaching) - 1 else -2
                break
    return sole


def test_sole_visible_layer_matches_its_definition_pixel_by_pixel():
    scene, lens = _matted_scene()
    layers = pack_layers(scene)
    plan, work = plan_work(scene.width, scene.height, layers, lens, RayBudget())
    radii = np.zeros(layers.count)
    for k in range(layers.count):  # the layer's largest blur: its plane's extremes at the grid corners
        x0, y0, w, h = layers.grid[k]
        a, b, c = layers.plane[k]
        radii[k] = max(abs(lens.K * (a * x + b * y + c - lens.focus_disparity))
                       for x in (x0, x0 + w) for y in (y0, y0 + h))
    sole = sole_visible_layer(layers, work.reach, radii, scene.height, scene.width)
    expected = _sole_by_definition(layers, work.reach, radii, scene.height, scene.width)
    np.testing.assert_array_equal(sole, expected)
    assert (sole >= 0).any() and (sole == -2).any()


@pytest.mark.parametrize("blades", [0, 5])
def test_exact_values_are_the_weighted_sums_of_their_definition(blades):
    scene, lens = _matted_scene()
    layers = pack_layers(scene)
    corners = aperture_corners(blades, 0.3)
    rng = np.random.default_rng(9)
    count = 60
    layer_of = rng.integers(0, layers.count, count)
    rows, cols = rng.integers(0, scene.height, count), rng.integers(0, scene.width, count)
    keep = np.unique(rows * scene.width + cols, return_index=True)[1]  # one entry per pixel
    rows, cols, layer_of = rows[keep], cols[keep], layer_of[keep]
    # Small S (cached tables, also a value repeated across renders) and one above CONTROL_MAX_BLUR.
    defocus = rng.choice([0.25, -1.5, 3.0, CONTROL_MAX_BLUR + 2.6], len(rows))
    out = np.zeros((scene.height, scene.width, 4))
    for _ in range(2):  # the second call reads the cached small tables
        out[...] = 0.0
        add_exact_values(rows, cols, defocus, layer_of, layers, blades, corners, out)
        for row, col, value, k in zip(rows, cols, defocus, layer_of):
            table = footprint_weights(float(value), blades, corners)
            radius = (table.shape[0] - 1) // 2
            x0, y0, w, h = layers.grid[k]
            # The layer's texels on the frame, padded by the table's radius (transparent outside its grid).
            canvas = np.zeros((scene.height + 2 * radius, scene.width + 2 * radius, 4))
            grid = layers.texels[layers.start[k]:layers.start[k] + w * h].reshape(h, w, 4)
            for ty in range(h):
                for tx in range(w):
                    y, x = y0 + ty + radius, x0 + tx + radius
                    if 0 <= y < canvas.shape[0] and 0 <= x < canvas.shape[1]:
                        canvas[y, x] = grid[ty, tx]
            expected = np.einsum("ij,ijc->c", table, canvas[row:row + 2 * radius + 1, col:col + 2 * radius + 1])
            np.testing.assert_allclose(out[row, col], expected, rtol=1e-12, atol=1e-14)


def test_convergence_fit_matches_a_per_pixel_bisection():
    rng = np.random.default_rng(2)
    rays_before = 4.0 * rng.integers(1, 40, 5000)
    rays_after = rays_before * rng.choice([1, 2, 3, 5], 5000)
    before = rng.random(5000) ** 3
    after = before * (rays_before / rays_after) ** 1.37 * rng.uniform(0.8, 1.2, 5000)
    lo, hi = 1.0, MAX_EXPONENT
    grown = rays_after > rays_before
    for _ in range(16):  # the documented bisection, one power per pixel
        middle = 0.5 * (lo + hi)
        predicted = sum(b * (n / m) ** middle for b, n, m in zip(before[grown], rays_before[grown], rays_after[grown]))
        lo, hi = (middle, hi) if predicted > after[grown].sum() else (lo, middle)
    fitted = convergence_exponent(before, rays_before.astype(np.int64), after, rays_after.astype(np.int64))
    assert fitted == pytest.approx(0.5 * (lo + hi), abs=2e-5) and fitted == pytest.approx(1.37, abs=0.05)


def test_the_bound_rate_compares_this_round_with_the_previous_one(monkeypatch):
    scene, lens = _matted_scene(size=32)
    calls = []

    def spy(bound, rays, bound_before, rays_before, pixel_error, floored, gamma):
        calls.append((bound.copy(), bound_before.copy(), rays.copy(), rays_before.copy()))
        return original(bound, rays, bound_before, rays_before, pixel_error, floored, gamma)

    original = render_module.bound_rates
    monkeypatch.setattr(render_module, "bound_rates", spy)
    render(scene, lens, RayBudget(seed=1, pixel_error=0.004))
    assert calls, "the scene must reach rounds where only the per-pixel bound is left"
    for bound, bound_before, rays, rays_before in calls:
        traced = rays > rays_before
        # Pixels that got rays have a new bound; an alias of the live estimate would read equal.
        assert traced.any() and not np.array_equal(bound[traced], bound_before[traced])


@pytest.mark.parametrize("centre", [4.3, -9.7, 23.0, 61.0])
def test_control_defocus_lies_on_its_grid_within_a_64th_of_the_blur(centre):
    from renderers.raytrace.exact import CONTROL_RATIO, control_defocus
    value = control_defocus(centre)
    steps = math.log(abs(value) / CONTROL_MAX_BLUR) / math.log(CONTROL_RATIO)
    assert math.copysign(1.0, value) == math.copysign(1.0, centre) and abs(steps - round(steps)) < 1e-9
    assert abs(value - centre) <= abs(centre) / 64.0


def test_control_lean_bounds_the_drift_between_the_two_hits():
    """The bound holds for film points and aperture points drawn at random, and is not loose by more
    than the film's share: the drift reaches within 10 % of it somewhere."""
    from renderers.raytrace.exact import control_defocus, control_lean
    rng = np.random.default_rng(3)
    K, focus = 40.0, 0.5
    for a, b, c in [(0.0004, -0.0002, 0.75), (-0.0011, 0.0007, 0.2), (0.0, 0.003, 0.3)]:
        slope = K * math.hypot(a, b)
        xc, yc = 40.5, 30.5
        centre = K * (a * xc + b * yc + c - focus)
        value = control_defocus(centre)
        bound = control_lean(centre, value, slope)
        x, y = xc - 0.5 + rng.random(20000), yc - 0.5 + rng.random(20000)
        radius, angle = np.sqrt(rng.random(20000)), rng.random(20000) * 2 * np.pi
        ux, uy = radius * np.cos(angle), radius * np.sin(angle)
        # The plane's hit: p - x = S(x) u / (1 - K g.u), S(x) = K (d(x) - d_f).
        scale = K * (a * x + b * y + c - focus) / (1.0 - K * (a * ux + b * uy))
        drift = np.hypot(scale * ux - value * ux, scale * uy - value * uy)
        assert drift.max() <= bound * (1 + 1e-12)
        assert drift.max() >= 0.9 * (bound - slope / math.sqrt(2.0) * (1 + slope / (1 - slope)))


def test_control_variate_reaches_past_near_focus_only_where_the_tilt_keeps_the_hits_close():
    """A sole tilted layer at |S| 8-16 px takes the control variate where its gentle tilt keeps the drift
    within CONTROL_MAX_LEAN, and not where a steeper one does not, nor on a layer with a highlight."""
    from renderers.raytrace.exact import CONTROL_MAX_LEAN, CONTROL_MAX_TEXEL, control_defocus, control_lean
    rgba = np.ones((80, 80, 4), np.float32)
    highlight = rgba.copy()
    highlight[40, 40, 1] = np.nextafter(np.float32(CONTROL_MAX_TEXEL), np.float32(np.inf))
    lens = Lens(K=40.0, focus_disparity=0.5)
    a = -0.01 / lens.K
    scene = Scene(24, 24, (Layer(highlight, (-28, -28), (a, 0.0, 0.8 + 8 * a)),))
    assert not np.isfinite(plan_work(24, 24, pack_layers(scene), lens, RayBudget())[1].control).any()
    for slope, expected in ((0.01, True), (0.08, False)):
        # d = 0.8 at column 0, falling by slope / K per column: S from 12 px to ~0 ... keep S > 8 px.
        a = -slope / lens.K
        scene = Scene(24, 24, (Layer(rgba, (-28, -28), (a, 0.0, 0.8 + 8 * a)),))
        _, work = plan_work(24, 24, pack_layers(scene), lens, RayBudget())
        centres = lens.K * (a * (np.arange(24) + 0.5) + 0.8 + 8 * a - 0.5)
        assert np.all(np.abs(centres) > 8.0)
        leans = [control_lean(s, control_defocus(s), slope) for s in centres]
        assert all((lean <= CONTROL_MAX_LEAN) == expected for lean in leans)
        assert np.isfinite(work.control).all() == expected and (~np.isfinite(work.control)).all() != expected
