"""The blurred-layer control variate (``renderers.raytrace.layer_control``): its mean is exact, its
weights are the predicted visibility and what lies behind, its coefficient comes from the neighbours only,
and renders with it stay unbiased and need fewer rays where blurred layers are textured."""
import math

import numpy as np
import pytest
from conftest import render_on_one_thread

import renderers.raytrace.planner as planner
from datagen.metrics import display_clipped, psnr_display
from renderers.aperture import aperture_corners
from renderers.raytrace import RayBudget, pack_layers, render
from renderers.raytrace.exact import add_exact_values, control_defocus
from renderers.raytrace.kernel import SPLITS
from renderers.raytrace.layer_control import (MIN_BLUR, MIN_WEIGHT, ControlCombiner, LayerControl, blurred_layer,
                                              layer_control)
from renderers.scene import Aperture, Layer, Lens, Scene


def _textured(rng, height, width, block=3, soft_edge=True):
    """A textured disc matte: colour in blocks of ``block`` texels, alpha 1 inside, a linear ramp over
    4 texels at its rim (``soft_edge``) or a hard edge."""
    coarse = rng.random((height // block + 1, width // block + 1, 3)).astype(np.float32)
    rgba = np.zeros((height, width, 4), np.float32)
    rgba[..., :3] = np.kron(coarse, np.ones((block, block, 1), np.float32))[:height, :width]
    yy, xx = np.mgrid[:height, :width]
    radius = np.hypot(yy - (height - 1) / 2, xx - (width - 1) / 2)
    edge = min(height, width) / 2 - 1
    rgba[..., 3] = np.clip((edge - radius) / 4.0, 0.0, 1.0) if soft_edge else (radius <= edge)
    rgba[..., :3] *= rgba[..., 3:]
    return rgba


def _scene(seed=3, size=40, tilt=(0.0, 0.0)):
    """Two textured mattes in front of a textured opaque background, fronto-parallel or tilted by
    ``tilt`` (disparity per px in x and y, about the frame's centre)."""
    rng = np.random.default_rng(seed)
    back = np.ones((size + 60, size + 60, 4), np.float32)
    back[..., :3] = np.kron(rng.random(((size + 60) // 4 + 1, (size + 60) // 4 + 1, 3)),
                            np.ones((4, 4, 1)))[:size + 60, :size + 60]
    plane = (tilt[0], tilt[1], 0.3 - (tilt[0] + tilt[1]) * size / 2)
    return Scene(size, size, (Layer(_textured(rng, 22, 26), (4, 6), (0.0, 0.0, 0.92)),
                              Layer(_textured(rng, 30, 24), (14, 12), (0.0, 0.0, 0.85)),
                              Layer(back, (-30, -30), plane)))


@pytest.mark.parametrize("defocus, aperture", [(12.3, Aperture()), (-9.6, Aperture(6, 0.3))],
                         ids=["circle, in front", "6-blade, behind"])
def test_blurred_layer_is_exacts_footprint_integral_at_every_pixel(defocus, aperture):
    scene = _scene()
    layers = pack_layers(scene)
    corners = aperture_corners(aperture.blades, aperture.rotation)
    (row0, col0), values = blurred_layer(layers, 0, defocus, aperture.blades, corners, scene.width, scene.height)
    rows, cols = np.mgrid[row0:row0 + values.shape[0], col0:col0 + values.shape[1]]
    direct = np.zeros((scene.height, scene.width, 4))
    add_exact_values(rows.ravel(), cols.ravel(), np.full(rows.size, defocus), np.zeros(rows.size, np.int64),
                     layers, aperture.blades, corners, direct)
    np.testing.assert_allclose(values, direct[rows, cols], rtol=0, atol=1e-12)
    # Outside its rectangle the footprint meets no texel of the layer.
    outside = np.ones((scene.height, scene.width), bool)
    outside[rows, cols] = False
    assert not direct[outside].any()


def test_weights_and_behind_are_the_visibility_and_the_composite_the_blurred_layers_predict():
    scene = _scene()
    layers = pack_layers(scene)
    lens = Lens(K=40.0, focus_disparity=0.6)
    corners = aperture_corners(0, 0.0)
    candidate = np.ones((scene.height, scene.width), bool)
    candidate[:, :5] = False
    control = layer_control(layers, lens.K, lens.focus_disparity, 0, corners, candidate)
    maps = [blurred_layer(layers, k, lens.K * (layers.plane[k, 2] - lens.focus_disparity), 0, corners,
                          scene.width, scene.height) for k in range(layers.count)]
    assert control.pixels == candidate.sum()
    seen_behind = 0
    for row, col in [(0, 39), (20, 20), (30, 10), (12, 33), (39, 5)]:
        entries = slice(control.start[row * scene.width + col], control.start[row * scene.width + col + 1])
        met, visible = [], 1.0
        for k, ((row0, col0), values) in enumerate(maps):
            r, c = row - row0, col - col0
            if not (0 <= r < values.shape[0] and 0 <= c < values.shape[1]) or values[r, c, 3] <= 1e-9:
                continue
            if visible < MIN_WEIGHT:
                break
            met.append((k, visible, values[r, c]))
            visible *= 1.0 - values[r, c, 3]
        # R_k: the blurred layers behind k composited, back to front.
        expected_behind, expected_offset, behind = [], np.zeros(4), np.zeros(4)
        for k, weight, value in reversed(met):
            expected_behind.insert(0, weight * behind)
            expected_offset += weight * (value - behind * value[3])
            behind = value + (1.0 - value[3]) * behind
        assert list(control.layer[entries]) == [k for k, _, _ in met] and len(met) >= 1
        np.testing.assert_allclose(control.weight[entries], [weight for _, weight, _ in met], rtol=1e-12)
        np.testing.assert_allclose(control.behind[entries], expected_behind, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(control.offset[row, col], expected_offset, rtol=1e-12, atol=1e-15)
        seen_behind += len(met) > 1
    assert seen_behind >= 2
    assert not np.diff(control.start).reshape(candidate.shape)[:, :5].any()


def test_a_tilted_layer_enters_at_its_fronto_parallel_stand_in_with_an_exact_mean():
    """A tilted background near the foregrounds: entries at S0 = ``exact.control_defocus`` of its centre
    defocus where the lean allows, and the mean of its term is w (B_S0 - R A_S0) by ``exact``'s sums."""
    scene = _scene(tilt=(0.0004, 0.0002))
    layers = pack_layers(scene)
    lens = Lens(K=40.0, focus_disparity=0.6)
    corners = aperture_corners(6, 0.2)
    candidate = np.ones((scene.height, scene.width), bool)
    control = layer_control(layers, lens.K, lens.focus_disparity, 6, corners, candidate)
    tilted = np.flatnonzero(control.layer == 2)
    assert len(tilted) > 0.8 * scene.width * scene.height
    pixel = np.repeat(np.arange(scene.width * scene.height), np.diff(control.start))
    a, b, c = layers.plane[2]
    for entry in tilted[:: len(tilted) // 7]:
        row, col = divmod(int(pixel[entry]), scene.width)
        centre = lens.K * (a * (col + 0.5) + b * (row + 0.5) + c - lens.focus_disparity)
        assert control.defocus[entry] == control_defocus(centre)
        mean = np.zeros((scene.height, scene.width, 4))
        add_exact_values(np.array([row]), np.array([col]), np.array([control.defocus[entry]]), np.array([2]),
                         layers, 6, corners, mean)
        value = mean[row, col]
        others = [e for e in range(control.start[pixel[entry]], control.start[pixel[entry] + 1]) if e != entry]
        fronto = sum(control.weight[e] * blurred_value(layers, control, e, 6, corners, scene) -
                     control.behind[e] * blurred_value(layers, control, e, 6, corners, scene)[3] for e in others)
        expected = fronto + control.weight[entry] * value - control.behind[entry] * value[3]
        np.testing.assert_allclose(control.offset[row, col], expected, rtol=1e-12, atol=1e-14)


def blurred_value(layers, control, entry, blades, corners, scene):
    """B at the entry's pixel of its (fronto-parallel) layer, from ``blurred_layer``."""
    pixel = np.searchsorted(control.start, entry, side="right") - 1
    row, col = divmod(int(pixel), scene.width)
    (row0, col0), values = blurred_layer(layers, int(control.layer[entry]), float(control.defocus[entry]), blades,
                                         corners, scene.width, scene.height)
    return values[row - row0, col - col0]


def test_layers_of_small_blur_and_tilted_layers_beyond_the_lean_stay_out():
    rng = np.random.default_rng(1)
    scene = Scene(24, 24, (Layer(_textured(rng, 12, 12), (6, 6), (0.0, 0.0, 0.62)),
                           Layer(_textured(rng, 40, 40), (-8, -8), (0.001, 0.0, 0.2))))
    layers = pack_layers(scene)
    # |S| = 0.8 px in front; the tilted one behind, 16 px at its slope 0.04: a lean of 0.7 px
    lens = Lens(K=40.0, focus_disparity=0.6)
    assert abs(lens.K * (0.62 - 0.6)) < MIN_BLUR
    control = layer_control(layers, lens.K, lens.focus_disparity, 0, aperture_corners(0, 0.0),
                            np.ones((24, 24), bool))
    assert control.pixels == 0 and not control.offset.any()


def test_the_coefficient_comes_from_the_neighbours_only():
    height, width = 9, 11
    rng = np.random.default_rng(4)
    start = np.arange(height * width + 1, dtype=np.int64)  # every pixel has one entry
    control = LayerControl(start, np.zeros(height * width, np.int64), np.full(height * width, 10.0),
                           np.ones(height * width), np.zeros((height * width, 4)), rng.random((height, width, 4)))
    rays = np.full((height, width), 30, np.int64)
    sums = rng.random((height, width, SPLITS, 4))
    control_sums = sums * 0.5 + 0.1 * rng.random(sums.shape)
    changed = np.ones((height, width), bool)

    def beta_of(light, g):
        combiner = ControlCombiner(control, np.zeros((height, width, 4)), light)
        combiner.control_sums[...] = g
        combiner.update(light, rays, changed)
        return combiner.beta.copy(), combiner

    beta, combiner = beta_of(sums, control_sums)
    assert np.all((beta >= 0.0) & (beta <= 1.0)) and beta.max() > 0.5
    # Its combined sums and exact part are L - beta g and exact + beta E[g].
    np.testing.assert_allclose(combiner.sums, sums - beta[:, :, None, :] * control_sums, rtol=1e-15)
    np.testing.assert_allclose(combiner.offset, beta * control.offset, rtol=1e-15)
    moved_light, moved_control = sums.copy(), control_sums.copy()
    moved_light[4, 5] = rng.random((SPLITS, 4)) * 10
    moved_control[4, 5] = rng.random((SPLITS, 4))
    moved, _ = beta_of(moved_light, moved_control)
    assert np.array_equal(moved[4, 5], beta[4, 5])  # its own splits do not set its own coefficient
    window = np.zeros((height, width), bool)
    window[2:7, 3:8] = True
    window[4, 5] = False
    assert not np.array_equal(moved[window], beta[window])  # it sets its neighbours' ...
    assert np.array_equal(moved[~window], beta[~window])  # ... and no one else's


def test_where_layers_of_one_colour_meet_the_coefficient_falls_to_zero_and_the_image_is_exact():
    """A hard-edged matte of the background's own colour: every ray returns that colour, g does not, so a
    coefficient of 1 would add noise; from the neighbours it is 0 and every pixel is the colour itself."""
    colour = np.array([0.3, 0.5, 0.2], np.float32)
    front = np.zeros((20, 20, 4), np.float32)
    yy, xx = np.mgrid[:20, :20]
    front[..., 3] = np.hypot(yy - 9.5, xx - 9.5) <= 9
    front[..., :3] = colour * front[..., 3:]
    back = np.ones((80, 80, 4), np.float32)
    back[..., :3] = colour
    scene = Scene(24, 24, (Layer(front, (2, 2), (0.0, 0.0, 0.9)), Layer(back, (-28, -28), (0.0, 0.0, 0.3))))
    result = render(scene, Lens(K=30.0, focus_disparity=0.6), RayBudget(quality=0.5, seed=2))
    assert result.plan.layer_control_fraction > 0.5
    np.testing.assert_allclose(result.linear, np.broadcast_to(colour, result.linear.shape), rtol=0, atol=1e-6)


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (0.0004, 0.0002)], ids=["fronto-parallel", "tilted background"])
def test_renders_with_it_are_unbiased_and_meet_the_target_on_fewer_rays(monkeypatch, tilt):
    """Textured mattes blurred by 10-13 px over a background blurred by 12 px: unbiased against an
    independent plain reference at 62 dB, 45 dB met on each seed, on fewer rays than without the control."""
    scene = _scene(tilt=tilt)
    lens = Lens(K=40.0, focus_disparity=0.6, gamma=2.2)
    reference = render(scene, lens, RayBudget(target_db=62.0, seed=77, exact=False))
    means, with_control, without = [], 0, 0
    for seed in range(1, 5):
        result = render(scene, lens, RayBudget(seed=seed))
        assert result.plan.layer_control_fraction > 0.3
        assert result.stats["target"]["met"] and psnr_display(result.linear, reference.linear, 2.2) >= 45.0
        means.append(np.mean(display_clipped(result.linear, 2.2) - display_clipped(reference.linear, 2.2)))
        with_control += result.stats["target"]["rays"]
        with monkeypatch.context() as patch:
            patch.setattr(planner, "layer_control", lambda *args: LayerControl.empty(scene.height, scene.width))
            without += render(scene, lens, RayBudget(seed=seed)).stats["target"]["rays"]
    assert abs(np.mean(means)) < 3 * np.std(means, ddof=1) / math.sqrt(len(means))
    assert with_control < 0.8 * without


def test_renders_with_it_do_not_depend_on_thread_count_or_tiling():
    scene = _scene()
    lens = Lens(K=40.0, focus_disparity=0.6, gamma=2.2)
    budget = RayBudget(seed=5)
    reference = render(scene, lens, budget)
    assert reference.plan.layer_control_fraction > 0.3
    for other in (render_on_one_thread(scene, lens, budget, tile_size=7), render(scene, lens, budget, tile_size=64)):
        np.testing.assert_array_equal(other.linear, reference.linear)
        np.testing.assert_array_equal(other.error_estimate, reference.error_estimate)
        assert other.stats["target"]["history"] == reference.stats["target"]["history"]
