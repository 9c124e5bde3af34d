"""ARNet / IUNet targets against an independent re-statement of BokehMe's demo.py.

The ``demo_*`` functions below re-state, in this file, the arithmetic of the
public ``demo.py`` of BokehMe (its ``pipeline`` and ``gaussian_blur``): level
sizes from PyTorch's own ``F.interpolate`` (``scale_factor = 1/s``, then
``int(ratio * H)``), bilinear ``align_corners=True`` resampling by PyTorch,
and the fusion mask's Gaussian written out as a direct 2-D convolution over
an edge-padded array. Defocus is in demo.py's units (10 px).
"""
import math

import numpy as np
import pytest

from datagen.dataset import targets

torch = pytest.importorskip("torch")
F = torch.nn.functional


def demo_interpolate(array, size=None, scale_factor=None):
    """F.interpolate(..., mode='bilinear', align_corners=True) of an (H, W[, C]) array."""
    tensor = torch.from_numpy(np.ascontiguousarray(array, np.float32))
    tensor = tensor[None, None] if tensor.ndim == 2 else tensor.permute(2, 0, 1)[None]
    out = F.interpolate(tensor, size=size, scale_factor=scale_factor, mode="bilinear", align_corners=True)[0]
    return (out[0] if array.ndim == 2 else out.permute(1, 2, 0)).numpy()


def demo_gaussian_blur(x, r):
    """demo.py's gaussian_blur: kernel radius int(round(r)), sigma 0.3 (r - 1) + 0.8, replicate pad."""
    r = int(round(r))
    sigma = 0.3 * (r - 1) + 0.8
    ys, xs = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    kernel = np.exp(-(xs ** 2 + ys ** 2) / 2 / sigma ** 2)
    kernel = kernel / kernel.sum()
    padded = np.pad(x.astype(np.float64), r, mode="edge")
    out = np.zeros(x.shape, np.float64)
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out += kernel[dy, dx] * padded[dy:dy + x.shape[0], dx:dx + x.shape[1]]
    return out


def demo_mask(defocus_dilate_re):
    inside = ((defocus_dilate_re < 1) & (defocus_dilate_re > -1)).astype(np.float32)
    return demo_gaussian_blur(inside, 0.005 * (inside.shape[0] + inside.shape[1]))


def demo_pipeline(image, bokeh, defocus, defocus_dilate):
    """What demo.py feeds ARNet and each IUNet step (defocus in units of 10 px); the coarse
    ground truth of a step is the ground truth on the level demo.py's coarse bokeh has."""
    height, width = defocus.shape
    adapt_scale = max(float(np.abs(defocus).max()), 1)
    image_re = demo_interpolate(image, scale_factor=1 / adapt_scale)
    arnet = {"image": image_re,
             "defocus": 1 / adapt_scale * demo_interpolate(defocus, scale_factor=1 / adapt_scale),
             "bokeh": demo_interpolate(bokeh, scale_factor=1 / adapt_scale)}
    previous, steps = image_re.shape[:2], []
    for scale in range(int(np.log2(adapt_scale))):
        ratio = 2 ** (scale + 1) / adapt_scale
        h_re, w_re = int(ratio * height), int(ratio * width)
        steps.append({"ratio": ratio, "image": demo_interpolate(image, size=(h_re, w_re)),
                      "defocus": ratio * demo_interpolate(defocus, size=(h_re, w_re)),
                      "bokeh_coarse": demo_interpolate(bokeh, size=previous),
                      "bokeh": demo_interpolate(bokeh, size=(h_re, w_re)),
                      "fusion_mask": demo_mask(ratio * demo_interpolate(defocus_dilate, size=(h_re, w_re)))})
        previous = (h_re, w_re)
    steps.append({"ratio": 1.0, "image": image, "defocus": defocus,
                  "bokeh_coarse": demo_interpolate(bokeh, size=previous), "bokeh": bokeh,
                  "fusion_mask": demo_mask(defocus_dilate)})
    return arnet, steps


def variant(max_blur, height=61, width=77, seed=0):
    """A display image and ground truth and a signed / dilated defocus (px) peaking at max_blur."""
    rng = np.random.default_rng(seed)
    image = rng.uniform(0, 1, (height, width, 3)).astype(np.float32)
    bokeh = rng.uniform(0, 1.5, (height, width, 3)).astype(np.float32)
    y, x = np.mgrid[0:height, 0:width]
    defocus = (max_blur * (x / (width - 1) * 1.4 - 0.4)).astype(np.float32)  # -0.4 .. 1.0 x max_blur
    dilated = np.maximum(defocus, np.roll(defocus, 3, axis=1)) + rng.uniform(-2, 2, (height, width))
    return image, bokeh, defocus, dilated.astype(np.float32)


# s = 1, 1 < s < 2 (no intermediate step), 2 (a power of 2: a full-size step twice), 2.5, 4.6.
@pytest.mark.parametrize("max_blur", [7.0, 15.0, 20.0, 25.0, 46.0])
def test_levels_resampling_and_mask_equal_demo_py(max_blur):
    image, bokeh, defocus, dilated = variant(max_blur)
    demo_arnet, demo_steps = demo_pipeline(image, bokeh, defocus / 10, dilated / 10)
    arnet = targets.arnet_targets(image, bokeh, defocus, np.zeros_like(defocus), 2.2)
    assert arnet["scale"] == pytest.approx(max(max_blur / 10, 1), rel=1e-6)
    assert arnet["image"].shape == demo_arnet["image"].shape
    np.testing.assert_allclose(arnet["image"], demo_arnet["image"], atol=5e-7)
    np.testing.assert_allclose(arnet["bokeh"], demo_arnet["bokeh"], atol=5e-7)
    np.testing.assert_allclose(arnet["defocus"] / 10, demo_arnet["defocus"], atol=5e-7)
    steps = targets.iunet_targets(image, bokeh, defocus, dilated, 2.2)
    assert [s["ratio"] for s in steps] == pytest.approx([s["ratio"] for s in demo_steps])
    levels = targets.iunet_levels(defocus.shape, arnet["scale"])  # sizes from the shape alone
    assert [(lv.size, lv.coarse_size) for lv in levels] == [(s["bokeh"].shape[:2], s["bokeh_coarse"].shape[:2])
                                                           for s in demo_steps]
    for step, demo in zip(steps, demo_steps):
        for key in ("image", "bokeh_coarse", "bokeh", "fusion_mask"):
            assert step[key].shape == demo[key].shape, key
            np.testing.assert_allclose(step[key], demo[key], atol=5e-7, err_msg=key)
        np.testing.assert_allclose(step["defocus"] / 10, demo["defocus"], atol=5e-7)
    assert len(steps) == (1 if max_blur <= 10 else int(math.log2(max_blur / 10)) + 1)
    # A step's coarse input is the previous step's (or ARNet's) target.
    for coarse, fine in zip([arnet] + steps[:-1], steps):
        np.testing.assert_array_equal(fine["bokeh_coarse"], coarse["bokeh"])


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (7, 2), (64, 64), (33, 65)])
def test_bilinear_align_corners_equals_pytorch(shape):
    array = np.random.default_rng(2).uniform(0, 1, (*shape, 3)).astype(np.float32)
    for size in [(1, 1), (max(1, shape[0] // 3), shape[1]), (shape[0] * 2 + 1, max(1, shape[1] - 1))]:
        np.testing.assert_allclose(targets.resize_bilinear(array, size), demo_interpolate(array, size=size),
                                   atol=5e-7)


@pytest.mark.parametrize("shape", [(8, 8), (40, 60), (150, 150), (512, 512), (3, 400)])
def test_fusion_mask_equals_demo_gaussian_blur(shape):
    rng = np.random.default_rng(3)
    dilated = rng.uniform(-25, 25, shape).astype(np.float32)
    dilated[: shape[0] // 2] = 0.0  # a trusted block with an edge
    np.testing.assert_allclose(targets.fusion_mask(dilated), demo_mask(dilated / 10), atol=1e-6)


def test_fusion_mask_kernel_radius_not_sigma():
    # 512 x 512: radius round(5.12) = 5, sigma 0.3 * 4 + 0.8 = 2.0 px (not sigma 5.12).
    step = np.zeros((512, 512), np.float32)
    step[:, 256:] = 20.0  # untrusted right half
    row = targets.fusion_mask(step)[0]
    assert row[250] == 1.0 and row[261] == 0.0  # nothing past the 5 px radius
    weights = np.exp(-np.arange(-5, 6) ** 2 / 8.0)
    assert row[255] == pytest.approx(weights[:6].sum() / weights.sum(), abs=1e-6)


def test_s1_variant_has_one_full_resolution_iunet_step_trusted_everywhere():
    image, bokeh, defocus, _ = variant(8.0)  # max |S| = 8 px: s = 1
    steps = targets.iunet_targets(image, bokeh, defocus, np.clip(defocus, -9.5, 9.5), 1.7)
    assert len(steps) == 1 and steps[0]["ratio"] == 1.0
    np.testing.assert_array_equal(steps[0]["fusion_mask"], 1.0)
    np.testing.assert_array_equal(steps[0]["image"], image)
    # ARNet runs at full resolution at s = 1: the coarse input is its target, the full-size GT.
    np.testing.assert_array_equal(steps[0]["bokeh_coarse"], bokeh)
    np.testing.assert_array_equal(steps[0]["defocus"], defocus)


def test_area_option_averages_linear_light_in_blocks():
    rng = np.random.default_rng(0)
    display = rng.uniform(0, 1.3, (8, 8, 3)).astype(np.float32)
    gamma = 2.5
    down = targets.colour_at(display, gamma, (4, 4), "area")
    block_mean = (display.astype(np.float64) ** gamma).reshape(4, 2, 4, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(down, block_mean ** (1 / gamma), rtol=1e-5)
    defocus = np.full((40, 40), 24.0, np.float32)
    np.testing.assert_allclose(targets.defocus_at(defocus, 0.5, (20, 20), "area"), 12.0)
    # Same levels as the default, another kernel.
    image, bokeh, defocus, dilated = variant(25.0)
    area = targets.iunet_targets(image, bokeh, defocus, dilated, 2.0, "area")
    bilinear = targets.iunet_targets(image, bokeh, defocus, dilated, 2.0)
    assert [s["image"].shape for s in area] == [s["image"].shape for s in bilinear]
    assert not np.allclose(area[0]["image"], bilinear[0]["image"], atol=1e-3)
    with pytest.raises(ValueError, match="resampling"):
        targets.resize_map(defocus, (4, 4), "nearest")


def test_arnet_sample_never_exceeds_ten_pixels_of_blur():
    image, bokeh, defocus, _ = variant(46.0, 64, 64)
    sample = targets.arnet_targets(image, bokeh, defocus, np.zeros((64, 64), np.float32), 2.0)
    assert sample["image"].shape == (13, 13, 3)  # floor(64 / 4.6)
    assert np.abs(sample["defocus"]).max() <= targets.ARNET_MAX_BLUR + 1e-4


def test_tiny_levels_keep_at_least_one_pixel():
    defocus = np.full((2, 3), 45.0, np.float32)  # s = 4.5: demo.py's floor(2 / 4.5) would be 0
    assert targets.arnet_size(defocus.shape, 4.5) == (1, 1)
    levels = targets.iunet_levels(defocus.shape, 4.5)
    assert [level.size for level in levels] == [(1, 1), (1, 2), (2, 3)]
    assert [level.coarse_size for level in levels] == [(1, 1), (1, 1), (1, 2)]
