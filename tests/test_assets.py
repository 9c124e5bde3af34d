"""Procedural asset families, spec validation and user asset folders."""
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from skimage.measure import label

from datagen.assets import load_library
from datagen.assets.backgrounds import add_highlights
from datagen.assets.library import bundled_specs_dir
from datagen.assets.noise import fbm_noise
from datagen.assets.patterns import CANVAS_SHIFT, canvas_polygons, square_wave_coverage, supersampled
from datagen.assets.catalog import generators
from datagen.assets.spec import load_spec, load_specs
from datagen.errors import UserError

LIBRARY = load_library()
BACKGROUNDS = {family.name: family for family in LIBRARY.backgrounds}
FOREGROUNDS = {family.name: family for family in LIBRARY.foregrounds}


@pytest.mark.parametrize("name", sorted(BACKGROUNDS))
@pytest.mark.parametrize("size", [(1, 1), (37, 23), (160, 120)])
def test_every_background_family_generates_linear_rgb(name, size):
    rgb, params, _ = BACKGROUNDS[name].generate(np.random.default_rng(0), *size)
    assert rgb.shape == (size[1], size[0], 3) and rgb.dtype == np.float32
    assert np.all(np.isfinite(rgb)) and rgb.min() >= 0.0
    for key, (low, high) in BACKGROUNDS[name].ranges.items():
        assert low <= params[key] <= high


@pytest.mark.parametrize("name", sorted(FOREGROUNDS))
@pytest.mark.parametrize("size", [(3, 4), (37, 23), (128, 96)])
def test_every_foreground_family_generates_premultiplied_rgba(name, size):
    rgba, params, source = FOREGROUNDS[name].generate(np.random.default_rng(1), *size)
    assert rgba.shape == (size[1], size[0], 4) and rgba.dtype == np.float32
    for key, (low, high) in FOREGROUNDS[name].ranges.items():
        assert low <= params[key] <= high, key
    assert source["family"] == name and ("photo" in source) == (params["photo"] > 0)
    alpha = rgba[..., 3]
    assert np.all(np.isfinite(rgba)) and rgba.min() >= 0.0
    assert alpha.max() <= 1.0
    assert not np.any((alpha == 0) & np.any(rgba[..., :3] > 0, axis=-1)), "colour where alpha = 0"
    # Straight colour (rgb / alpha) is a linearised display value, so at most 1.
    covered = alpha > 0
    assert np.all(rgba[..., :3][covered] <= alpha[covered, None] * (1 + 1e-5))
    if min(size) >= 23:
        assert alpha.max() > 0.5, "a mid-sized object should be visible"


def test_generator_defaults_lie_inside_their_bounds():
    for role in ("background", "foreground"):
        for generator in generators(role).values():
            assert generator.doc, f"{generator.name} needs a docstring"
            for name, param in generator.params.items():
                assert param.kind in ("float", "log", "int"), name
                assert param.bounds[0] <= param.default[0] <= param.default[1] <= param.bounds[1], name
                assert param.kind != "log" or param.bounds[0] > 0, name


def test_spec_readme_documents_every_generator_and_bundled_family():
    readme = (bundled_specs_dir() / "README.md").read_text()
    for role in ("background", "foreground"):
        for name, generator in generators(role).items():
            assert f"### `{name}`" in readme, f"assets_spec/README.md does not document generator {name}"
            section = readme.split(f"### `{name}`")[1].split("###")[0]
            for key, param in generator.params.items():
                row = (f"| `{key}` | {param.kind} | {param.bounds[0]:g} – {param.bounds[1]:g} | "
                       f"{param.default[0]:g} – {param.default[1]:g} | {param.doc} |")
                assert row in section, f"README row of {name}.{key} is out of date; expected {row}"
    for path in sorted(bundled_specs_dir().glob("*/*.toml")):
        assert f"`{path.parent.name}/{path.name}`" in readme, f"README does not list {path.name}"


def test_alpha_features_of_the_foreground_families():
    """Each family shows the matting case it exists for."""
    rng = np.random.default_rng(2)

    def alpha_of(name, size=160):
        return FOREGROUNDS[name].generate(rng, size, size)[0][..., 3]

    def partial_fraction(alpha):
        return np.mean((alpha > 0.02) & (alpha < 0.98)) / max(np.mean(alpha > 0.02), 1e-9)

    hard, soft, hair = alpha_of("blob_hard"), alpha_of("blob_soft"), alpha_of("hair")
    assert partial_fraction(hard) < 0.1  # an anti-aliased outline only
    assert partial_fraction(soft) > 2 * partial_fraction(hard)
    assert partial_fraction(hair) > 0.3  # sub-pixel strands: mostly partial coverage
    holes = alpha_of("blob_holes")
    # Transparent regions: the outside plus at least one enclosed hole.
    assert label(holes < 0.5, connectivity=1).max() >= 2
    lattice = alpha_of("lattice")
    assert label(lattice < 0.5, connectivity=1).max() >= 4


def test_supersampled_coverage_matches_area_up_to_the_documented_dilation():
    triangle = np.array([[0.3, 0.2], [9.1, 1.7], [4.4, 8.9]])
    cover = supersampled(10, 10, lambda canvas, to_canvas, _: cv2.fillPoly(
        canvas, [to_canvas(triangle)], 1.0, shift=CANVAS_SHIFT))
    x, y = triangle.T
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    perimeter = np.sum(np.hypot(*(triangle - np.roll(triangle, 1, axis=0)).T))
    assert area <= cover.sum() <= area + perimeter / 8 + 0.1
    # A line one canvas pixel wide covers a quarter pixel per pixel of length.
    line = supersampled(8, 40, lambda canvas, to_canvas, _: cv2.line(
        canvas, *map(tuple, to_canvas([[5, 4], [35, 4]]).tolist()), 1.0, 1, shift=CANVAS_SHIFT))
    assert line.sum() == pytest.approx(30 * 0.25, rel=0.05)
    assert line.max() <= 0.5


def test_canvas_polygons_equal_converting_each_polygon_alone():
    # Foliage, fur and hair convert all their outlines in one call; the plain way is one call each.
    rng = np.random.default_rng(5)
    # Points on the rounding boundaries of the 1/16 canvas grid as well as random ones.
    polygons = np.concatenate([rng.uniform(-3.0, 40.0, (50, 18, 2)),
                               np.round(rng.uniform(0, 40, (50, 18, 2)) * 64) / 64 + 1 / 128])
    converted = []

    def draw(canvas, to_canvas, factor):
        converted.append((canvas_polygons(polygons, to_canvas), [to_canvas(p) for p in polygons]))
    supersampled(8, 8, draw)
    at_once, one_by_one = converted[0]
    assert at_once.dtype == np.int32 and at_once.shape == polygons.shape
    np.testing.assert_array_equal(at_once, np.stack(one_by_one))


def test_fbm_is_standardised_and_persistence_adds_fine_detail():
    smooth = fbm_noise(np.random.default_rng(3), 128, 128, 1, 64.0, 6, 0.2)
    rough = fbm_noise(np.random.default_rng(3), 128, 128, 1, 64.0, 6, 0.9)
    for noise in (smooth, rough):
        assert abs(noise.mean()) < 1e-4 and noise.std() == pytest.approx(1.0, rel=1e-3)
    assert np.abs(np.diff(rough, axis=1)).mean() > 2 * np.abs(np.diff(smooth, axis=1)).mean()


def test_highlight_keeps_its_energy_and_is_hdr():
    image = np.zeros((32, 32, 3), np.float32)
    add_highlights(np.random.default_rng(4), image, 1, (2.5, 2.5), (20.0, 20.0))
    # The tint's brightest channel is 1, so that channel holds pi r^2 * value.
    assert image.sum(axis=(0, 1)).max() == pytest.approx(math.pi * 2.5 ** 2 * 20.0, rel=0.03)
    night, _, _ = BACKGROUNDS["night_lights"].generate(np.random.default_rng(5), 200, 200)
    assert night.max() >= 5.0 and np.median(night) < 0.2


def test_fixed_parameters_are_honoured_by_a_user_written_family(tmp_path):
    (tmp_path / "vertical.toml").write_text(
        'generator = "stripes"\nweight = 3\n[params]\nangle = 0\nperiod = 8\nsoftness = 0\n')
    (family,) = load_specs(tmp_path, "background")
    assert family.weight == 3.0 and family.ranges["angle"] == (0.0, 0.0)
    rgb, params, _ = family.generate(np.random.default_rng(6), 64, 16)
    assert params["period"] == 8.0
    assert np.allclose(rgb, rgb[:1])  # angle 0: stripes vary along x only
    assert np.allclose(rgb[:, :8], rgb[:, 8:16])  # period 8 px


BAD_SPECS = {
    "unknown generator": ('generator = "voronoi"\n', r"generator: unknown background generator 'voronoi'"),
    "missing generator": ('weight = 1\n', r"generator: missing"),
    "wrong role": ('generator = "hair"\n', r"unknown background generator 'hair'"),
    "unknown parameter": ('generator = "stripes"\n[params]\nfrequency = 3\n',
                          r"params.frequency: generator 'stripes' has no such parameter"),
    "out of bounds": ('generator = "stripes"\n[params]\nduty = [0.5, 1.5]\n', r"params.duty: .*allowed range"),
    "reversed": ('generator = "stripes"\n[params]\nperiod = [9, 3]\n', r"params.period: .*reversed"),
    "not integer": ('generator = "gradient"\n[params]\nstops = [2, 3.5]\n', r"params.stops: .*integer"),
    "bad weight": ('generator = "stripes"\nweight = 0\n', r"weight: must be a positive number"),
    "unknown key": ('generator = "stripes"\ncolour = 1\n', r"colour: unknown key"),
    "not toml": ('generator = \n', r"not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_SPECS))
def test_bad_spec_is_refused_naming_file_and_key(tmp_path, case):
    text, pattern = BAD_SPECS[case]
    path = tmp_path / "family.toml"
    path.write_text(text)
    with pytest.raises(UserError) as caught:
        load_spec(path, "background")
    message = str(caught.value)
    assert "family.toml" in message and "\n" not in message
    assert re.search(pattern, message), message


# -- user asset folders ---------------------------------------------------

def write_png(path: Path, rgb_or_rgba: np.ndarray) -> Path:
    """Write an RGB(A)-ordered uint8/uint16 array as PNG (OpenCV wants BGR(A))."""
    channels = rgb_or_rgba.shape[2]
    order = [2, 1, 0, 3][:channels] if channels >= 3 else list(range(channels))
    cv2.imwrite(str(path), np.ascontiguousarray(rgb_or_rgba[..., order]))
    return path


def srgb_decoded(encoded):
    """IEC 61966-2-1's sRGB decoding, restated here from the standard."""
    encoded = np.asarray(encoded, np.float64)
    return np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)


def test_user_backgrounds_are_linearised_with_the_srgb_curve_in_rgb_order(tmp_path):
    image = np.empty((40, 60, 3), np.uint8)
    image[...] = (200, 100, 5)
    write_png(tmp_path / "a.png", image)
    library = load_library(backgrounds_dir=tmp_path)
    rgb, params, source = library.backgrounds[0].generate(np.random.default_rng(7), 90, 30)
    assert rgb.shape == (30, 90, 3) and source["file"] == "a.png" and source["kind"] == "file"
    assert source["sha256"] == library.files()["backgrounds"]["a.png"]
    # 5/255 lies on the curve's linear segment, 100 and 200 on its power segment.
    assert np.allclose(rgb, srgb_decoded(np.array([200, 100, 5]) / 255.0), atol=1e-6)
    assert [family.name for family in library.foregrounds] == sorted(FOREGROUNDS)  # still bundled


def test_user_foregrounds_are_premultiplied_and_fit_keeping_aspect(tmp_path):
    image = np.zeros((20, 40, 4), np.uint16)
    image[..., :3] = (60000, 30000, 0)
    image[..., 3] = 32768
    image[:, :5, 3] = 0
    write_png(tmp_path / "wide.png", image)
    library = load_library(foregrounds_dir=tmp_path)
    rgba, params, _ = library.foregrounds[0].generate(np.random.default_rng(8), 20, 20)
    assert rgba.shape == (10, 20, 4) and params["scale"] == 0.5
    alpha = 32768 / 65535
    expected = np.array([*(srgb_decoded([60000 / 65535, 30000 / 65535, 0.0]) * alpha), alpha])
    assert np.allclose(rgba[:, 5:], expected, atol=1e-5)


def test_user_folders_drive_the_sampler(tmp_path):
    from datagen.sampler import SamplerConfig, sample_scene
    backgrounds, foregrounds = tmp_path / "bg", tmp_path / "fg"
    backgrounds.mkdir(), foregrounds.mkdir()
    rng = np.random.default_rng(9)
    write_png(backgrounds / "noise.png", rng.integers(0, 256, (50, 70, 3), dtype=np.uint8))
    blob = np.zeros((30, 30, 4), np.uint8)
    cv2.circle(blob, (15, 15), 10, (255, 128, 0, 255), -1)
    write_png(foregrounds / "disc.png", blob)
    library = load_library(backgrounds, foregrounds)
    sampled = sample_scene(SamplerConfig(width=48, height=40, K_max=8, n_foregrounds=5), 0, 0, library)
    assert sampled.metadata["background"]["family"] == "user:bg"
    assert {meta["family"] for meta in sampled.metadata["foregrounds"]} == {"user:fg"}
    assert json.loads(json.dumps(sampled.metadata))["foregrounds"][0]["source"]["file"] == "disc.png"


def write_bomb(path):
    """A valid 60000 x 60000 px grey PNG of about 3 MB: decoding it would take 3.6 GB."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = zlib.compress(b"\0" * (60001 * 500), 9)  # the first 500 rows only: truncated data, valid header
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 60000, 60000, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", rows) + chunk(b"IEND", b""))


def corrupt(folder):
    (folder / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")


def empty_file(folder):
    (folder / "empty.jpg").write_bytes(b"")


def no_alpha(folder):
    write_png(folder / "rgb.png", np.full((8, 8, 3), 90, np.uint8))


def invisible(folder):
    write_png(folder / "clear.png", np.zeros((8, 8, 4), np.uint8))


def only_text(folder):
    (folder / "README.txt").write_text("not an image")


BAD_FOLDERS = {
    "corrupt": (corrupt, "background", r"bad.png: cannot be decoded"),
    "empty file": (empty_file, "background", r"empty.jpg: cannot be decoded"),
    "no alpha": (no_alpha, "foreground", r"rgb.png: a foreground needs an alpha channel .* 3 channel"),
    "grey no alpha": (lambda folder: write_png(folder / "grey.png", np.full((8, 8, 1), 90, np.uint8)),
                      "foreground", r"grey.png: a foreground needs an alpha channel .* 1 channel"),
    "bomb": (lambda folder: write_bomb(folder / "bomb.png"), "background",
             r"bomb.png: declares 60000x60000 px, more than the 8192x8192 limit"),
    "truncated": (lambda folder: (folder / "cut.png").write_bytes(
        write_png(folder / "whole.png", np.full((64, 64, 3), 90, np.uint8)).read_bytes()[:80]),
        "background", r"cut.png: cannot be decoded"),
    "not an exr": (lambda folder: (folder / "fake.exr").write_bytes(b"\x76\x2f\x31\x01" + b"\0" * 40),
                   "background", r"fake.exr: cannot be decoded"),
    "invisible": (invisible, "foreground", r"clear.png: alpha is 0 everywhere"),
    "no images": (only_text, "background", r"--backgrounds .*: no images"),
    "empty folder": (lambda folder: None, "foreground", r"--foregrounds .*: no images"),
}


@pytest.mark.parametrize("case", sorted(BAD_FOLDERS))
def test_bad_user_folder_is_refused_up_front(tmp_path, case):
    fill, role, pattern = BAD_FOLDERS[case]
    fill(tmp_path)
    with pytest.raises(UserError) as caught:
        load_library(**{f"{role}s_dir": tmp_path})
    assert re.search(pattern, str(caught.value)), caught.value
    assert "\n" not in str(caught.value)


def test_missing_user_folder(tmp_path):
    with pytest.raises(UserError, match="no such folder"):
        load_library(backgrounds_dir=tmp_path / "nowhere")


@pytest.mark.parametrize("bar_width", [0.3, 2.5])
def test_square_wave_coverage_is_the_box_filtered_wave(bar_width):
    xs = np.arange(64, dtype=np.float32) + 0.5  # pixel centres along x
    cover = square_wave_coverage(xs + 0.37, 16.0, bar_width / 16.0)
    assert cover.min() >= 0 and cover.max() <= 1
    # Box filtering keeps the area: each 16 px period holds bar_width px of coverage.
    assert cover.reshape(4, 16).sum(axis=1) == pytest.approx([bar_width] * 4, abs=1e-5)
    if bar_width < 1:  # a sub-pixel bar never covers a pixel more than its width
        assert cover.max() <= bar_width + 1e-6


# -- natural-statistics and fine-structure families ------------------------------

def test_new_families_show_the_structure_they_exist_for():
    from datagen.assets.catalog import generators

    rng = np.random.default_rng(11)

    def alpha_of(name, size=160):
        return FOREGROUNDS[name].generate(rng, size, size)[0][..., 3]

    def partial_fraction(alpha):
        return np.mean((alpha > 0.02) & (alpha < 0.98)) / max(np.mean(alpha > 0.02), 1e-9)

    assert partial_fraction(alpha_of("translucent")) > 0.8  # the whole object is see-through
    assert partial_fraction(alpha_of("fur")) > 0.25  # a wide fringe of sub-pixel strands
    assert label(alpha_of("foliage") < 0.5, connectivity=1).max() >= 2  # gaps between the leaves
    # A wire's coverage is proportional to its width below a pixel (same geometry, same seed).
    wires = generators("foreground")["wires"].function
    params = {"count": 1, "sag": 0.0, "spread": 0.0, "texture": 0.0, "saturation": 0.5, "value": 0.5,
              "dead_leaves": 0.0, "photo": 0.0}
    thin = wires(np.random.default_rng(5), 96, 96, {**params, "wire_width": 0.2})[0][..., 3]
    wide = wires(np.random.default_rng(5), 96, 96, {**params, "wire_width": 0.4})[0][..., 3]
    assert wide.sum() / thin.sum() == pytest.approx(2.0, rel=0.1)
    assert thin.max() < 0.5 and thin.sum() > 5


def test_power_law_radii_follow_their_distribution():
    from datagen.assets.dead_leaves import mean_square_radius, power_law_radii

    for exponent in (1.0, 3.0):
        radii = power_law_radii(np.random.default_rng(12), 400_000, 1.0, 100.0, exponent)
        assert radii.min() >= 1.0 and radii.max() <= 100.0
        assert np.mean(radii ** 2) == pytest.approx(mean_square_radius(1.0, 100.0, exponent), rel=0.05)
        # The CDF of density r^-e on [1, 100], restated: (1 - r^(1-e)) / (1 - 100^(1-e)), or log for e = 1.
        for r in (2.0, 10.0, 50.0):
            cdf = math.log(r) / math.log(100.0) if exponent == 1.0 else \
                (1 - r ** (1 - exponent)) / (1 - 100.0 ** (1 - exponent))
            assert np.mean(radii <= r) == pytest.approx(cdf, abs=0.01)


def test_dead_leaves_background_has_a_natural_spectrum_and_hides_every_pixel():
    from datagen.bench.realism import display_luma, spectrum_slope

    rgb, params, _ = BACKGROUNDS["dead_leaves"].generate(np.random.default_rng(13), 256, 256)
    # Scale-invariant occlusion: power falls about as 1/f^2 (photographs: -3 to -1).
    assert -3.0 < spectrum_slope(display_luma(rgb)) < -1.3
    # No pixel is left showing the mean-colour fill: each shows the colour of some disc(s).
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 1000


def test_photo_background_is_a_crop_of_a_bundled_photograph():
    from datagen.assets.photos import PHOTOGRAPHS, photo_crop

    rgb, source = photo_crop(np.random.default_rng(14), 80, 60, zoom=1.0, flip=False)
    assert rgb.shape == (60, 80, 3) and source["photo"].split("/")[-1] in PHOTOGRAPHS
    _, params, source = BACKGROUNDS["photo"].generate(np.random.default_rng(15), 64, 64)
    assert source["kind"] == "procedural" and source["photo"].startswith("skimage/data/")


def test_colour_matrix_is_the_documented_augmentation():
    from datagen.assets.palette import LUMINANCE, colour_matrix

    colours = np.random.default_rng(16).uniform(0, 1, (20, 3)).astype(np.float32)
    assert np.allclose(colours @ colour_matrix(0.0, 1.0, (1, 1, 1)), colours, atol=1e-6)
    grey = colours @ colour_matrix(0.0, 0.0, (1, 1, 1))
    assert np.allclose(grey, (colours @ LUMINANCE)[:, None], atol=1e-6)
    # A 120 degree turn about the grey axis permutes the primaries: red becomes green.
    assert np.allclose(np.eye(3, dtype=np.float32)[0] @ colour_matrix(120.0, 1.0, (1, 1, 1)), [0, 1, 0], atol=1e-6)
    assert np.allclose(colours @ colour_matrix(0.0, 1.0, (2, 1, 0.5)), colours * [2, 1, 0.5], atol=1e-6)


def test_hsv_to_rgb_equals_scikit_image_bit_for_bit():
    # The compiled conversion must give skimage.color.hsv2rgb's values exactly, sector borders included.
    from skimage.color import hsv2rgb

    from datagen.assets.palette import hsv_to_rgb

    rng = np.random.default_rng(4)
    hue, saturation, value = rng.uniform(0, 1, (3, 5000))
    hue[:8] = [0.0, 1 / 6, 2 / 6, 0.5, 4 / 6, 5 / 6, 1 - 2 ** -53, 1e-300]
    saturation[:3] = [0.0, 1.0, 0.5]
    expected = hsv2rgb(np.stack([hue, saturation, value], axis=-1)[None])[0]
    assert hsv_to_rgb(hue, saturation, value).tobytes() == expected.tobytes()


@pytest.mark.parametrize("shape", [(1, 1), (3, 5), (64, 48), (300, 211)])
def test_fbm_standardisation_is_numpys_mean_and_std_bit_for_bit(shape):
    # _standardise restates NumPy's float32 reduction order; if NumPy changes it, this says so.
    from datagen.assets.noise import _standardise

    values = (np.random.default_rng(shape[0]).standard_normal((*shape, 3)) * 3 + 1).astype(np.float32)
    expected = values - values.mean(axis=(0, 1))
    std = expected.std(axis=(0, 1))
    expected = expected / np.where(std > 0, std, 1.0)
    got = _standardise(values.reshape(-1, 3).copy()).reshape(values.shape)
    assert got.dtype == np.float32 and got.tobytes() == expected.tobytes()


def test_linearise_equals_to_linear_of_the_clipped_values_bit_for_bit():
    # linearise skips to_linear's clamp at 0 (the clip did it) and powers in place.
    from datagen.assets.palette import ASSET_GAMMA, linearise
    from renderers.color import to_linear

    rng = np.random.default_rng(21)
    edges = np.array([-0.0, 0.0, -1e-30, 1e-45, 1e-8, 0.04045, 0.5, 1.0 - 2 ** -24, 1.0, 1.0 + 1e-7, 7.0, -3.0])
    for display in (rng.normal(0.5, 0.6, (37, 53, 3)), rng.normal(0.5, 0.6, (37, 53, 3)).astype(np.float32),
                    np.broadcast_to(edges.astype(np.float32), (5, 12)), edges):
        plain = to_linear(np.clip(display, 0.0, 1.0, dtype=np.float32), ASSET_GAMMA)
        fast = linearise(display)
        assert fast.dtype == plain.dtype == np.float32
        np.testing.assert_array_equal(fast.view(np.uint32), plain.view(np.uint32))


def test_bundled_photographs_decode_as_the_srgb_curve_per_pixel():
    # load_photograph decodes each code once and looks pixels up; the plain way decodes every pixel.
    from importlib import resources

    from datagen.assets.palette import srgb_to_linear
    from datagen.assets.photos import PHOTOGRAPHS, load_photograph

    for name in PHOTOGRAPHS:
        image = cv2.imread(str(resources.files("skimage.data") / name), cv2.IMREAD_UNCHANGED)
        rgb = np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., 2::-1]
        plain = srgb_to_linear(rgb.astype(np.float32) / np.iinfo(image.dtype).max)
        decoded = load_photograph(name)
        assert decoded.dtype == np.float32 and not decoded.flags.writeable
        np.testing.assert_array_equal(decoded.view(np.uint32), plain.view(np.uint32), err_msg=name)


@pytest.mark.parametrize("interpolation", [cv2.INTER_AREA, cv2.INTER_LINEAR])
def test_mirrored_photographs_resize_like_the_mirrored_view(interpolation):
    # photo_crop resizes a kept mirror image; the plain way hands OpenCV the mirrored view.
    from datagen.assets.photos import PHOTOGRAPHS, load_photograph, mirrored_photograph

    rng = np.random.default_rng(22)
    for name in PHOTOGRAPHS:
        image = load_photograph(name)
        mirrored = mirrored_photograph(name)
        assert mirrored.flags.c_contiguous and not mirrored.flags.writeable
        for _ in range(2):
            scale = rng.uniform(0.05, 0.95) if interpolation == cv2.INTER_AREA else rng.uniform(1.0, 3.0)
            size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
            np.testing.assert_array_equal(cv2.resize(mirrored, size, interpolation=interpolation),
                                          cv2.resize(image[:, ::-1], size, interpolation=interpolation),
                                          err_msg=f"{name} {size}")


def test_flat_fill_is_the_linearised_colour_times_alpha_bit_for_bit():
    # premultiplied multiplies into the layer's RGB; the plain way multiplies, then copies.
    from datagen.assets.foregrounds import premultiplied
    from datagen.assets.palette import linearise, random_colors

    alpha = np.random.default_rng(6).uniform(0, 1, (23, 31)).astype(np.float32)
    params = {"texture": 0.0, "saturation": 0.7, "value": 0.8, "dead_leaves": 0.0, "photo": 0.0}
    rgba, source = premultiplied(np.random.default_rng(7), alpha, params)
    colour = random_colors(np.random.default_rng(7), 1, (0.7, 0.7), (0.8, 0.8))[0]
    plain = linearise(np.broadcast_to(colour, (23, 31, 3))) * alpha[..., None]
    assert source is None
    np.testing.assert_array_equal(rgba[..., :3].view(np.uint32), plain.view(np.uint32))
    np.testing.assert_array_equal(rgba[..., 3], alpha)


@pytest.mark.parametrize("channels", [1, 3])
def test_fbm_noise_equals_the_plain_sum_of_octaves_bit_for_bit(channels):
    # fbm_noise scales each octave in place; the plain way adds amplitude * layer and divides a copy.
    from datagen.assets.noise import _standardise

    height, width, scale, octaves, persistence = 45, 67, 20.0, 5, 0.6
    rng = np.random.default_rng(8)
    total = np.zeros((height, width, channels), np.float32)
    amplitude = 1.0
    for octave in range(octaves):
        cell = scale / 2.0 ** octave
        if cell < 1.5:
            break
        grid = rng.standard_normal((int(np.ceil(height / cell)) + 1, int(np.ceil(width / cell)) + 1,
                                    channels)).astype(np.float32)
        layer = cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amplitude * layer.reshape(height, width, channels)
        amplitude *= persistence
    if channels == 3:
        plain = _standardise(total.reshape(-1, 3)).reshape(height, width, 3)
    else:
        total -= total.mean(axis=(0, 1))
        std = total.std(axis=(0, 1))
        plain = total / np.where(std > 0, std, 1.0)
    fast = fbm_noise(np.random.default_rng(8), height, width, channels, scale, octaves, persistence)
    assert fast.dtype == plain.dtype == np.float32
    np.testing.assert_array_equal(fast.view(np.uint32), plain.view(np.uint32))
