"""The Sec. 3 scene sampler: invariants, determinism, the slope bound, and `datagen scene`."""
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from datagen.assets import load_library
from datagen.cli import main
from datagen.errors import UserError
from datagen.io.exr import read_exr
from datagen.io.scene_file import load_scene, save_scene
from datagen.sampler import SamplerConfig, augment_colour, sample_scene
from renderers import Lens
from renderers.composite import composite_all_in_focus
from renderers.scene import MAX_PLANE_SLOPE_BLUR, Layer, Scene

LIBRARY = load_library()
SMALL = SamplerConfig(width=96, height=80, K_max=20.0)


@pytest.fixture(scope="module")
def sampled_scenes():
    return [sample_scene(SMALL, 11, index, LIBRARY) for index in range(4)]


def test_scene_invariants(sampled_scenes):
    for sampled in sampled_scenes:
        scene, metadata = sampled.scene, sampled.metadata
        *foregrounds, background = scene.layers
        assert len(foregrounds) == 36
        # The background: opaque, exactly frame + margin, disparity inside its interval.
        margin = SMALL.padding
        assert margin == 20
        assert background.bounds == (-margin, -margin, 96 + margin, 80 + margin)
        assert np.all(background.rgba[..., 3] == 1.0)
        low, high = background.disparity_range()
        assert SMALL.background_disparity[0] <= low <= high <= SMALL.background_disparity[1]
        disparities = [layer.disparity_plane[2] for layer in foregrounds]
        assert all(layer.is_fronto_parallel for layer in foregrounds)
        assert min(disparities) >= high + SMALL.foreground_gap - 1e-12
        assert max(disparities) <= 1.0
        assert disparities == sorted(disparities, reverse=True)  # nearest first
        for layer in foregrounds:
            x0, y0, x1, y1 = layer.bounds
            assert -margin <= x0 and x1 <= 96 + margin and -margin <= y0 and y1 <= 80 + margin
            alpha = layer.rgba[..., 3]
            assert 0.0 <= alpha.min() and alpha.max() <= 1.0
            assert not np.any((alpha == 0) & np.any(layer.rgba[..., :3] != 0, axis=-1))
        # The composite is the all-in-focus image of these layers; the frame is fully covered.
        assert np.all(sampled.composite.alpha == 1.0)
        assert np.array_equal(sampled.composite.linear, composite_all_in_focus(scene).linear)
        behind = sampled.composite.layer_id == len(scene.layers) - 1
        ys, xs = np.nonzero(behind)
        assert np.allclose(sampled.composite.disparity[behind],
                           background.disparity_at(xs + 0.5, ys + 0.5), atol=1e-6)
        # Metadata: JSON, and it describes the layers it sits beside.
        json.dumps(metadata)
        assert [meta["disparity"] for meta in metadata["foregrounds"]] == disparities
        assert metadata["background"]["disparity_plane"] == list(background.disparity_plane)
        assert all(meta["family"] and "params" in meta for meta in metadata["foregrounds"])


def test_highlights_appear_in_some_scenes(sampled_scenes):
    more = [sample_scene(SamplerConfig(width=48, height=48, K_max=4, n_foregrounds=0), 3, index, LIBRARY)
            for index in range(12)]
    peaks = [float(s.composite.linear.max()) for s in sampled_scenes + more]
    assert max(peaks) > 5.0, "no HDR highlight (> 5 in linear light) in 16 scenes"


@pytest.mark.parametrize("K_max, margin", [(5.0, None), (200.0, None), (60.0, 0), (200.0, 2)])
def test_background_slope_respects_K_max(K_max, margin):
    # With a margin of K_max the padded grid spans >= 2 K_max px, so the
    # disparity interval alone keeps K_max |grad d| <= 0.5; small margins
    # (or a margin chosen for a smaller recipe) leave the slope bound to bind.
    config = SamplerConfig(width=64, height=48, K_max=K_max, margin=margin, n_foregrounds=0,
                           max_slope_blur=0.9, background_disparity=(0.0, 0.98), foreground_gap=0.0)
    lens = Lens(K=K_max, focus_disparity=0.5)
    slope_blurs = []
    for index in range(25):
        sampled = sample_scene(config, 5, index, LIBRARY)
        background = sampled.scene.layers[-1]
        assert K_max * background.slope <= 0.9 <= MAX_PLANE_SLOPE_BLUR
        sampled.scene.validate_for(lens)
        low, high = background.disparity_range()
        assert 0.0 <= low and high <= 0.98
        slope_blurs.append(K_max * background.slope)
    assert max(slope_blurs) > (0.45 if margin is not None else 0.0)  # tilted; up to the bound where it binds


def test_same_seed_gives_identical_bytes(tmp_path):
    config = SamplerConfig(width=64, height=48, K_max=10.0)
    first, second = (sample_scene(config, 7, 2, load_library()) for _ in range(2))
    for name in ("linear", "alpha", "disparity", "layer_id", "coverage"):
        assert getattr(first.composite, name).tobytes() == getattr(second.composite, name).tobytes()
    save_scene(tmp_path / "a" / "scene.json", first.scene, metadata=first.metadata)
    save_scene(tmp_path / "b" / "scene.json", second.scene, metadata=second.metadata)
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert len(names) == len(first.scene.layers) + 1
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_scene_i_does_not_depend_on_other_scenes():
    config = SamplerConfig(width=48, height=40, K_max=8.0, n_foregrounds=6)
    alone = sample_scene(config, 9, 3, LIBRARY)
    in_sequence = [sample_scene(config, 9, index, LIBRARY) for index in (5, 0, 1, 2, 3)][-1]
    assert alone.composite.linear.tobytes() == in_sequence.composite.linear.tobytes()
    assert alone.metadata == in_sequence.metadata
    other = sample_scene(config, 9, 4, LIBRARY)
    assert other.composite.linear.tobytes() != alone.composite.linear.tobytes()


def test_foreground_larger_than_the_frame_is_cropped_to_the_margin():
    config = SamplerConfig(width=40, height=32, K_max=6.0, n_foregrounds=3, foreground_size=(1.6, 2.0))
    sampled = sample_scene(config, 1, 0, LIBRARY)
    for layer, meta in zip(sampled.scene.layers[:-1], sampled.metadata["foregrounds"]):
        assert layer.bounds[0] >= -6 and layer.bounds[2] <= 46 and layer.bounds[1] >= -6 and layer.bounds[3] <= 38
        assert meta["size"] == [layer.width, layer.height] and meta["offset"] == list(layer.offset)
    # At 1.6-2x the frame, some object's box reaches past the frame on both sides.
    assert any(layer.bounds[0] < 0 and layer.bounds[2] > 40 for layer in sampled.scene.layers[:-1])


def test_colour_augmentation_commutes_with_premultiplication():
    rng = np.random.default_rng(0)
    straight = rng.uniform(0, 2, (5, 7, 4)).astype(np.float32)
    straight[..., 3] = rng.uniform(0, 1, (5, 7))
    premultiplied = straight.copy()
    premultiplied[..., :3] *= straight[..., 3:]
    params = {"exposure": 1.7, "saturation": 1.4, "channel_gain": [0.9, 1.0, 1.1]}
    augmented_then_premultiplied = augment_colour(straight, **params)
    augmented_then_premultiplied[..., :3] *= straight[..., 3:]
    assert np.allclose(augment_colour(premultiplied, **params), augmented_then_premultiplied, atol=1e-6)
    grey = augment_colour(straight, exposure=2.0, saturation=0.0, channel_gain=[1, 1, 1])
    luminance = straight[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    assert np.allclose(grey[..., :3], 2.0 * luminance[..., None], atol=1e-5)


@pytest.mark.parametrize("field, value, message", [
    ("max_slope_blur", 0.95, "max_slope_blur"),
    ("foreground_size", (0.5, 0.1), "foreground_size"),
    ("background_disparity", (0.0, 0.99), "foreground_disparity_max"),
    ("n_foregrounds", -1, "n_foregrounds"),
    ("K_max", -3.0, "K_max"),
])
def test_bad_config_is_refused(field, value, message):
    with pytest.raises(UserError, match=message):
        SamplerConfig(**{field: value})


def test_datagen_scene_writes_a_loadable_scene_and_previews(tmp_path, capsys):
    out = tmp_path / "scene"
    assert main(["scene", "--seed", "3", "--index", "1", "--out", str(out), "--size", "64",
                 "--K-max", "12"]) == 0
    scene, lens = load_scene(out / "scene.json")
    assert lens is None and scene.width == scene.height == 64
    assert scene.layers[-1].bounds == (-12, -12, 76, 76)
    preview = cv2.imread(str(out / "preview_aif.png"))
    disparity_png = cv2.imread(str(out / "preview_disparity.png"), cv2.IMREAD_UNCHANGED)
    assert preview.shape == (64, 64, 3) and disparity_png.shape == (64, 64)
    channels, _ = read_exr(out / "composite.exr")
    expected = sample_scene(SamplerConfig(width=64, height=64, K_max=12.0), 3, 1, LIBRARY).composite
    assert np.array_equal(channels["disparity"], expected.disparity)
    assert np.array_equal(channels["layer"].astype(np.int64) - 1, expected.layer_id)
    assert np.abs(disparity_png / 255.0 - expected.disparity).max() <= 0.5 / 255 + 1e-6
    assert math.isclose(json.loads((out / "scene.json").read_text())["metadata"]["index"], 1)


def test_datagen_scene_bad_input_exits_2_without_output(tmp_path, capsys):
    out = tmp_path / "scene"
    status = main(["scene", "--seed", "3", "--index", "1", "--out", str(out),
                   "--backgrounds", str(tmp_path / "missing")])
    assert status == 2 and not out.exists()
    error = capsys.readouterr().err.strip()
    assert error.startswith("datagen: error: ") and "no such folder" in error and "\n" not in error


@settings(max_examples=40, deadline=None)
@given(width=st.integers(1, 40), height=st.integers(1, 40), K_max=st.floats(0.0, 200.0),
       margin=st.one_of(st.none(), st.integers(0, 30)), low=st.floats(0.0, 0.5), span=st.floats(0.0, 0.45),
       slope_blur=st.floats(0.0, 0.9), seed=st.integers(0, 2**32 - 1))
def test_background_plane_stays_in_its_interval_under_the_slope_bound(width, height, K_max, margin, low, span,
                                                                      slope_blur, seed):
    config = SamplerConfig(width=width, height=height, K_max=K_max, margin=margin, n_foregrounds=1,
                           background_disparity=(low, low + span), max_slope_blur=slope_blur,
                           foreground_size=(0.5, 1.0))
    sampled = sample_scene(config, seed, 0, LIBRARY)  # Scene() validates ordering and [0, 1]
    foreground, background = sampled.scene.layers
    d_min, d_max = background.disparity_range()
    assert low <= d_min <= d_max <= low + span
    assert K_max * background.slope <= slope_blur + 1e-12
    assert foreground.disparity_plane[2] >= d_max + config.foreground_gap - 1e-12


def test_foreground_sizes_follow_the_stated_power_law():
    from datagen.draws import power_law

    rng = np.random.default_rng(21)
    low, high, power = 0.03, 1.2, 1.5
    sizes = np.array([power_law(rng.uniform(), low, high, power) for _ in range(20_000)])
    assert sizes.min() >= low and sizes.max() <= high
    k = 1 - power
    for s in (0.05, 0.2, 0.8):  # CDF of density s^-power, restated
        assert np.mean(sizes <= s) == pytest.approx((s ** k - low ** k) / (high ** k - low ** k), abs=0.01)
    assert power_law(rng.uniform(), 0.2, 0.2, 3.0) == 0.2


def test_every_layer_names_its_source():
    from datagen.assets import load_library

    sampled = sample_scene(SamplerConfig(width=64, height=64, K_max=4, n_foregrounds=6), 0, 2, load_library())
    metas = sampled.metadata["foregrounds"] + [sampled.metadata["background"]]
    assert [meta["source"]["family"] for meta in metas] == [meta["family"] for meta in metas]


def test_composite_equals_the_array_form_of_the_over_operator():
    # The compiled per-layer pass against the whole-array NumPy form of the same float64 expressions.
    rng = np.random.default_rng(8)
    layers = []
    for index in range(6):
        height, width = rng.integers(1, 40, 2)
        alpha = (rng.random((height, width)) * (rng.random((height, width)) < 0.8)).astype(np.float32)
        rgba = np.concatenate([rng.random((height, width, 3)) * 3 * alpha[..., None], alpha[..., None]],
                              axis=-1).astype(np.float32)
        plane = (0.0, 0.0, 0.9 - 0.1 * index) if index < 5 else (0.001, -0.002, 0.3)
        offset = (int(rng.integers(-10, 30)), int(rng.integers(-10, 30)))
        layers.append(Layer(rgba, offset, plane))
    scene = Scene(32, 24, tuple(layers))
    color = np.zeros((24, 32, 3))
    transmittance = np.ones((24, 32))
    disparity = np.zeros((24, 32), np.float32)
    layer_id = np.full((24, 32), -1, np.int32)
    coverage = np.zeros((24, 32), np.float32)
    for index, layer in enumerate(layers):
        x0, y0, x1, y1 = layer.bounds
        fx0, fy0, fx1, fy1 = max(x0, 0), max(y0, 0), min(x1, 32), min(y1, 24)
        if fx0 >= fx1 or fy0 >= fy1:
            continue
        texels = layer.rgba[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0].astype(np.float64)
        frame = (slice(fy0, fy1), slice(fx0, fx1))
        weight = transmittance[frame] * texels[..., 3]
        color[frame] += transmittance[frame][..., None] * texels[..., :3]
        transmittance[frame] *= 1.0 - texels[..., 3]
        wins = weight > coverage[frame]
        ys, xs = np.mgrid[fy0:fy1, fx0:fx1]
        disparity[frame] = np.where(wins, layer.disparity_at(xs + 0.5, ys + 0.5).astype(np.float32),
                                    disparity[frame])
        layer_id[frame] = np.where(wins, index, layer_id[frame])
        coverage[frame] = np.where(wins, weight, coverage[frame])
    got = composite_all_in_focus(scene)
    expected = {"linear": color.astype(np.float32), "disparity": disparity, "layer_id": layer_id,
                "coverage": coverage,
                "alpha": np.clip(1.0 - transmittance, 0.0, 1.0).astype(np.float32)}
    for name, array in expected.items():
        assert getattr(got, name).dtype == array.dtype and getattr(got, name).tobytes() == array.tobytes(), name


def test_colour_augmentation_is_the_clipped_matrix_product_bit_for_bit():
    # augment_colour clips into its output array; the plain way clips a temporary and copies it.
    from datagen.assets.palette import colour_matrix

    rng = np.random.default_rng(4)
    rgba = rng.uniform(0, 3, (41, 29, 4)).astype(np.float32)
    rgba[..., 3] = rng.uniform(0, 1, (41, 29))
    params = {"exposure": 1.3, "saturation": 1.4, "channel_gain": [0.9, 1.05, 1.1]}
    matrix = colour_matrix(0.0, params["saturation"], params["exposure"] * np.asarray(params["channel_gain"]))
    plain = rgba.copy()
    plain[..., :3] = np.maximum(rgba[..., :3] @ matrix, 0.0)
    np.testing.assert_array_equal(augment_colour(rgba, **params).view(np.uint32), plain.view(np.uint32))
