"""Layer packing (``renderers.raytrace.layers``): the crop, the block verdicts, the flat arrays."""
import numpy as np
import pytest

from renderers.raytrace.layers import (BLOCK_CLEAR, BLOCK_MIXED, BLOCK_OPAQUE, _visible_texels, block_verdicts,
                                       pack_layers)
from renderers.scene import Layer, Scene


def _alpha(rng, height, width):
    """Alpha with runs of 0 and 1 (clear and opaque blocks) and some values between."""
    alpha = rng.choice([0.0, 1.0, 0.5], size=(height, width), p=[0.45, 0.45, 0.1]).astype(np.float32)
    alpha[rng.random((height, width)) < 0.3] = 1.0
    return alpha


def _verdicts_by_windows(alpha):
    """The definition, restated: every 2x2 window of the zero-padded grid, clear / opaque / mixed."""
    padded = np.pad(alpha, 1)
    windows = (padded[:-1, :-1], padded[:-1, 1:], padded[1:, :-1], padded[1:, 1:])
    clear = np.logical_and.reduce([w == 0.0 for w in windows])
    opaque = np.logical_and.reduce([w == 1.0 for w in windows])
    return np.where(clear, BLOCK_CLEAR, np.where(opaque, BLOCK_OPAQUE, BLOCK_MIXED)).astype(np.uint8)


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (9, 13)])
def test_block_verdicts_match_the_padded_windows(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        alpha = _alpha(rng, *shape)
        out = np.full((shape[0] + 1, shape[1] + 1), 255, np.uint8)
        block_verdicts(alpha, out)
        assert np.array_equal(out, _verdicts_by_windows(alpha))
        # A strided view (a crop's alpha channel) reads the same.
        rgba = np.zeros(shape + (4,), np.float32)
        rgba[..., 3] = alpha
        block_verdicts(rgba[..., 3], out)
        assert np.array_equal(out, _verdicts_by_windows(alpha))


def test_the_crop_is_the_bounding_box_of_alpha_above_zero():
    rng = np.random.default_rng(3)
    for _ in range(20):
        rgba = np.zeros((11, 17, 4), np.float32)
        rows, cols = sorted(rng.integers(0, 11, 2)), sorted(rng.integers(0, 17, 2))
        spots = rng.integers(0, 4)
        for _ in range(spots):
            rgba[rng.integers(rows[0], rows[1] + 1), rng.integers(cols[0], cols[1] + 1), 3] = 0.25
        layer = Layer(rgba=rgba, offset=(-3, 5))
        crop, x0, y0 = _visible_texels(layer)
        covered = rgba[..., 3] > 0.0
        if not covered.any():
            assert crop.shape[:2] == (0, 0) and (x0, y0) == (-3, 5)
            continue
        r = np.flatnonzero(covered.any(axis=1))
        c = np.flatnonzero(covered.any(axis=0))
        assert np.array_equal(crop, rgba[r[0]:r[-1] + 1, c[0]:c[-1] + 1])
        assert (x0, y0) == (-3 + c[0], 5 + r[0])


def test_packing_lays_each_crop_and_its_verdicts_out_in_order():
    rng = np.random.default_rng(5)
    layers = []
    for size, offset in (((20, 24), (0, 0)), ((8, 9), (4, 6)), ((5, 5), (1, 1))):
        rgba = np.zeros(size + (4,), np.float32)
        rgba[..., 3] = _alpha(rng, *size)
        rgba[0, :, 3] = 0.0  # a transparent margin row that packing trims
        rgba[..., :3] = rng.random(size + (3,), np.float32) * rgba[..., 3:]
        layers.append(Layer(rgba=rgba, offset=offset, disparity_plane=(0.0, 0.0, 0.9 - 0.1 * len(layers))))
    layers.append(Layer(rgba=np.zeros((3, 3, 4), np.float32)))  # no coverage: an empty grid
    packed = pack_layers(Scene(layers=tuple(layers), width=24, height=20))
    for k, layer in enumerate(layers):
        crop, x0, y0 = _visible_texels(layer)
        h, w = crop.shape[:2]
        assert tuple(packed.grid[k]) == (x0, y0, w, h)
        assert np.array_equal(packed.texels[packed.start[k]:packed.start[k] + h * w].reshape(h, w, 4), crop)
        blocks = packed.blocks[packed.block_start[k]:packed.block_start[k] + (h + 1) * (w + 1)]
        assert np.array_equal(blocks.reshape(h + 1, w + 1), _verdicts_by_windows(crop[..., 3]))
    assert np.array_equal(packed.texels[-1], np.zeros(4, np.float32))
    assert packed.blocks[-1] == BLOCK_CLEAR
    assert len(packed.blocks) == packed.block_start[-1] + 1 + 1  # the empty grid's one block, then the spare


def _two_layer_scene(seed):
    rng = np.random.default_rng(seed)
    back = np.ones((24, 24, 4), np.float32)
    back[..., :3] = rng.random((24, 24, 3), np.float32)
    front = np.zeros((10, 12, 4), np.float32)
    front[2:8, 3:10] = 1.0
    front[2:8, 3:10, :3] = rng.random((6, 7, 3), np.float32)
    return Scene(layers=(Layer(rgba=front, offset=(6, 7), disparity_plane=(0.0, 0.0, 0.8)),
                         Layer(rgba=back, disparity_plane=(0.004, -0.002, 0.3))), width=24, height=24)


def test_a_packing_shared_by_a_scenes_lenses_renders_what_each_render_packs():
    from renderers.raytrace import RayBudget, render
    from renderers.scene import Aperture, Lens

    scene = _two_layer_scene(0)
    layers = pack_layers(scene)
    for lens in (Lens(K=6.0, focus_disparity=0.5, gamma=2.2), Lens(K=3.0, focus_disparity=0.8, gamma=1.0,
                                                                    aperture=Aperture(5, 0.2))):
        budget = RayBudget(target_db=35.0, seed=4)
        own, shared = render(scene, lens, budget), render(scene, lens, budget, layers=layers)
        for a, b in ((own.linear, shared.linear), (own.alpha, shared.alpha),
                     (own.error_estimate, shared.error_estimate)):
            assert np.array_equal(a, b)
        assert own.plan == shared.plan


def test_a_packing_of_another_scene_is_refused():
    from renderers.errors import InvalidInput
    from renderers.raytrace import RayBudget, render
    from renderers.scene import Lens

    scene, other = _two_layer_scene(0), _two_layer_scene(1)
    with pytest.raises(InvalidInput, match="pack_layers"):
        render(scene, Lens(K=6.0, focus_disparity=0.5, gamma=2.2), RayBudget(quality=0.1), layers=pack_layers(other))
