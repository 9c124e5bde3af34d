"""Property-based tests (hypothesis) over random small scenes and lenses.

Invariants that hold for every scene the model accepts: every output is
finite and every map in its documented range (``conftest``'s check), a lens
with K = 0 reproduces the all-in-focus composite, a uniform scene stays
uniform, Alg. 2 stays inside the range of its input, the dilated defocus is
>= the signed defocus, the error map lies in [0, 1]. And at the command
line: a fuzzed scene file or recipe override either renders or builds with
exit status 0 and finite output, or is refused with exit status 2, one line
and nothing written; never a traceback. Settings are
derandomised (the same examples on every run, so CI is reproducible) and
small. Shrunk failures found here are kept as regular tests at the end.
"""
import contextlib
import io
import json
import math
import tempfile
from pathlib import Path

import numpy as np
from conftest import assert_every_output_finite_and_in_range, background
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from datagen.cli import main
from datagen.io.exr import read_exr
from renderers.color import to_display
from renderers.error_map import target_error_map
from renderers.raytrace.layers import hit_point
from renderers.scatter import scatter_render
from renderers.scene import MAX_PLANE_SLOPE_BLUR, Aperture, Layer, Lens, Scene

PROPERTY_SETTINGS = settings(max_examples=30, deadline=None, derandomize=True,
                             suppress_health_check=[HealthCheck.too_slow])

apertures = st.builds(Aperture, blades=st.sampled_from([0, 3, 5, 8]),
                      rotation=st.floats(0.0, 2 * math.pi))
lenses = st.builds(Lens, K=st.one_of(st.just(0.0), st.floats(0.0, 24.0)),
                   focus_disparity=st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0)),
                   gamma=st.one_of(st.sampled_from([1.0, 5.0]), st.floats(1.0, 5.0)), aperture=apertures)
#: How a foreground's alpha is drawn: opaque, random, nearly invisible, or transparent.
ALPHA_KINDS = ("opaque", "random", "faint", "clear")


def random_texture(rng, h, w, alpha_kind, hdr):
    rgba = np.zeros((h, w, 4), np.float32)
    rgba[..., 3] = {"opaque": 1.0, "random": rng.random((h, w)), "faint": 1e-8, "clear": 0.0}[alpha_kind]
    peak = 1e4 if hdr else 1.0
    rgba[..., :3] = rng.random((h, w, 3)) * peak * rgba[..., 3:]
    return rgba


@st.composite
def scenes_for(draw, lens):
    """A small scene valid for ``lens``: a textured, possibly tilted background covering the
    frame plus the largest blur, and up to two foregrounds nearer than it, nearest first."""
    width, height = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    margin = math.ceil(lens.K) + 1
    side_w, side_h = width + 2 * margin, height + 2 * margin
    # Tilt within the slope bound and so that the plane stays in [0, 0.4] over its grid.
    slope_limit = min(MAX_PLANE_SLOPE_BLUR / max(lens.K, 1e-9), 0.2 / (side_w + side_h))
    a, b = draw(st.floats(-1.0, 1.0)) * slope_limit / 2, draw(st.floats(-1.0, 1.0)) * slope_limit / 2
    centre = draw(st.floats(0.2, 0.4 - 0.1))
    c = centre - a * (width / 2) - b * (height / 2)
    back_rgba = random_texture(rng, side_h, side_w, "opaque", draw(st.booleans()))
    layers = [Layer(back_rgba, (-margin, -margin), (a, b, c), "background")]
    depth = 0.45
    for _ in range(draw(st.integers(0, 2))):
        depth = draw(st.floats(depth, 1.0))  # nearer (or coplanar with) the previous one
        h, w = draw(st.integers(1, height + 4)), draw(st.integers(1, width + 4))
        offset = (draw(st.integers(-3, width)), draw(st.integers(-3, height)))
        rgba = random_texture(rng, h, w, draw(st.sampled_from(ALPHA_KINDS)), draw(st.booleans()))
        layers.insert(0, Layer(rgba, offset, (0.0, 0.0, depth)))
    return Scene(width, height, tuple(layers))


@st.composite
def scene_and_lens(draw):
    lens = draw(lenses)
    return draw(scenes_for(lens)), lens


@PROPERTY_SETTINGS
@given(scene_and_lens())
def test_every_output_is_finite_and_every_map_in_range(case):
    scene, lens = case
    outputs = assert_every_output_finite_and_in_range(scene, lens)
    # Pixels are means of front-to-back composites: never brighter than the brightest texel.
    brightest = max(float((layer.rgba[..., :3] / np.maximum(layer.rgba[..., 3:], 1e-30)).max())
                    for layer in scene.layers)
    assert outputs.traced.linear.max() <= brightest * (1 + 1e-5)


@PROPERTY_SETTINGS
@given(scene_and_lens())
def test_in_focus_equals_the_all_in_focus_image(case):
    scene, lens = case
    in_focus = Lens(K=0.0, focus_disparity=lens.focus_disparity, gamma=lens.gamma, aperture=lens.aperture)
    outputs = assert_every_output_finite_and_in_range(scene, in_focus)
    np.testing.assert_array_equal(outputs.traced.linear, outputs.composite.linear)
    np.testing.assert_array_equal(outputs.classical, to_display(outputs.composite.linear, lens.gamma))
    assert not outputs.dilated.any() and not outputs.error.any()


@PROPERTY_SETTINGS
@given(lenses, st.integers(1, 9), st.integers(1, 9),
       st.tuples(*[st.floats(0.0, 1e4)] * 3), st.floats(0.0, 1.0))
def test_a_uniform_scene_stays_uniform(lens, width, height, colour, depth):
    margin = math.ceil(lens.K) + 1
    side = max(width, height)
    scene = Scene(width, height, (background(side, colour, depth, margin),))
    outputs = assert_every_output_finite_and_in_range(scene, lens)
    expected = np.broadcast_to(np.asarray(colour, np.float32), outputs.traced.linear.shape)
    np.testing.assert_allclose(outputs.traced.linear, expected, rtol=1e-6)
    np.testing.assert_allclose(outputs.classical, to_display(expected, lens.gamma), rtol=1e-5)


@PROPERTY_SETTINGS
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 12), st.integers(1, 12), st.floats(0.0, 30.0),
       st.floats(1.0, 5.0), apertures)
def test_alg2_stays_inside_its_input_range_and_alg3_dilates(seed, width, height, max_radius, gamma, aperture):
    rng = np.random.default_rng(seed)
    image = (rng.random((height, width, 3)) * rng.choice([1.0, 1e4])).astype(np.float32)
    defocus = rng.uniform(-max_radius, max_radius, (height, width)).astype(np.float32)
    defocus[rng.random((height, width)) < 0.3] = 0.0
    bokeh, dilated = scatter_render(image, defocus, gamma, aperture)
    assert np.isfinite(bokeh).all() and np.isfinite(dilated).all()
    # A convex blend in linear light, displayed: inside each channel's input range.
    low, high = image.min(axis=(0, 1)), image.max(axis=(0, 1))
    assert np.all(bokeh >= low * (1 - 1e-5)) and np.all(bokeh <= high * (1 + 1e-5))
    assert np.all(dilated >= defocus) and dilated.max() == defocus.max()
    # Uniform light stays uniform whatever the defocus map.
    flat, _ = scatter_render(np.full_like(image, 0.7), defocus, gamma, aperture)
    np.testing.assert_allclose(flat, 0.7, rtol=1e-5)


@PROPERTY_SETTINGS
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 16), st.integers(1, 16), st.floats(0.0, 200.0),
       st.floats(0.0, 1.0))
def test_error_map_is_in_unit_range_for_any_disparity(seed, width, height, K, focus):
    rng = np.random.default_rng(seed)
    disparity = rng.random((height, width)).astype(np.float32)
    disparity[rng.random((height, width)) < 0.5] = rng.random()  # flat patches and steps
    defocus = (K * (disparity - focus)).astype(np.float32)
    error = target_error_map(disparity, defocus)
    assert np.isfinite(error).all() and error.min() >= 0.0 and error.max() <= 1.0
    assert not target_error_map(disparity, np.zeros_like(defocus)).any()  # no blur, no error


@PROPERTY_SETTINGS
@given(st.floats(0.01, 200.0), st.floats(0.0, 1.0), st.floats(0.0, 2 * math.pi), st.floats(0.0, 1.0),
       st.floats(0.0, 2 * math.pi), st.floats(-300.0, 300.0), st.floats(-300.0, 300.0),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_ray_plane_hit_solves_the_thin_lens_equation_up_to_the_slope_bound(
        K, bound_fraction, gradient_angle, aperture_radius, aperture_angle, x, y, c, focus):
    slope = bound_fraction * MAX_PLANE_SLOPE_BLUR / K
    a, b = slope * math.cos(gradient_angle), slope * math.sin(gradient_angle)
    ux, uy = aperture_radius * math.cos(aperture_angle), aperture_radius * math.sin(aperture_angle)
    px, py = hit_point(x, y, ux, uy, K, focus, a, b, c)
    defocus = K * (a * px + b * py + c - focus)
    scale = 1.0 + abs(px) + abs(py) + abs(defocus)
    assert abs(px - (x + defocus * ux)) <= 1e-12 * scale and abs(py - (y + defocus * uy)) <= 1e-12 * scale


# -- shrunk failures, kept as regular tests ---------------------------------

def test_shrunk_in_focus_translucent_texel_over_opaque_matches_the_composite_bit_for_bit():
    # Shrunk by test_in_focus_equals_the_all_in_focus_image: the composite accumulated in
    # float32 and the tracer in float64, so 0.43214464 + (1 - 0.48583537) 0.12428328 came
    # out one ulp apart (0.49604672 vs 0.4960467). The composite now accumulates in float64.
    front = np.array([[[0.43214464, 0.45379138, 0.17382957, 0.48583537]]], np.float32)
    back = np.array([[[0.12428328, 0.67062443, 0.6471895, 1.0]]], np.float32)
    scene = Scene(1, 1, (Layer(front, (0, 0), (0.0, 0.0, 1.0)), Layer(back, (0, 0), (0.0, 0.0, 0.25))))
    outputs = assert_every_output_finite_and_in_range(scene, Lens(K=0.0, focus_disparity=0.0, gamma=1.0))
    np.testing.assert_array_equal(outputs.traced.linear, outputs.composite.linear)


# -- the command line never answers fuzzed input with a traceback -------------------------

#: Few examples at the command line: each one runs a renderer or a one-scene build.
CLI_SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                        suppress_health_check=[HealthCheck.too_slow])

#: Values of every JSON kind, the edges of each (huge, tiny, negative, NaN-like) included.
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70),
              st.sampled_from([0, 1, -1, 2, 3, 4, 8, 0.5, 1e-300, 1e300, 2 ** 63, 10 ** 9, 30000]),
              st.floats(-1e6, 1e6), st.text(max_size=4)),
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.text(max_size=6), children, max_size=3)),
    max_leaves=8)
#: Values near the valid ones (so that some fuzzed files are accepted and rendered).
plausible_values = st.one_of(st.floats(0.0, 1.0), st.integers(0, 8),
                             st.lists(st.floats(0.0, 1.0), min_size=2, max_size=4),
                             st.lists(st.integers(-4, 8), min_size=2, max_size=3))

#: A valid 4x4 scene file: one fill layer padded by 2 px, a lens.
VALID_SCENE = {"width": 4, "height": 4, "lens": {"K": 2, "focus_disparity": 0.5},
               "layers": [{"fill": [1, 0.5, 0.25, 1], "size": [8, 8], "offset": [-2, -2],
                           "disparity_plane": [0, 0, 0.5]}]}
#: Where a fuzzed value goes: a path into VALID_SCENE (the last key may be new).
SCENE_PATHS = [("width",), ("height",), ("lens",), ("lens", "K"), ("lens", "focus_disparity"),
               ("lens", "gamma"), ("lens", "aperture"), ("layers",), ("layers", 0),
               ("layers", 0, "fill"), ("layers", 0, "size"), ("layers", 0, "offset"),
               ("layers", 0, "disparity_plane"), ("layers", 0, "image"), ("layers", 0, "name"),
               ("metadata",), ("format",), ("version",), ("extra",)]


def run_cli(argv) -> tuple[int, str]:
    """``datagen.cli.main`` with stderr captured; an exception escaping it fails the test."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main([str(arg) for arg in argv])
    return status, err.getvalue()


def assert_refused_or_finite(status, err, out_folder: Path, outputs):
    event(f"exit status {status}")
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("datagen: error: "), err
        assert not out_folder.exists(), "a refused command wrote something"
        return
    assert status == 0 and err == "", (status, err)
    for path in outputs:
        channels, _ = read_exr(path)
        for name, array in channels.items():
            assert np.isfinite(array.astype(np.float64)).all(), (path, name)


@CLI_SETTINGS
@given(path=st.sampled_from(SCENE_PATHS), value=st.one_of(json_values, plausible_values))
def test_fuzzed_scene_file_renders_finite_or_is_refused_in_one_line(path, value):
    document = json.loads(json.dumps(VALID_SCENE))
    node = document
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene.json"
        scene.write_text(json.dumps(document))
        out = Path(tmp) / "render" / "bokeh.exr"
        status, err = run_cli(["render", scene, "--out", out, "--quality", "0.05"])
        assert_refused_or_finite(status, err, out.parent, [out])


#: Recipe fields a fuzzed override targets, with the tiny recipe every build starts from.
RECIPE_KEYS = ["variants", "scene.size", "scene.n_foregrounds", "scene.sampler.exposure",
               "scene.sampler.foreground_gap", "scene.sampler.highlight_count", "lens.K", "lens.K.low",
               "lens.K.high", "lens.K_max", "lens.blur_parameter", "lens.focus_disparity.dist",
               "lens.gamma", "aperture.blades", "aperture.rotation_deg", "render.quality",
               "corruption.count", "corruption.kinds", "corruption.radius", "error_map.zeta", "no.such.key"]
TINY_RECIPE = ["variants=1", "scene.n_foregrounds=1", "lens.K.low=1.0", "lens.K.high=2.0", "lens.K_max=2.0",
               "render.quality=0.1", "corruption.count=1"]
#: TOML texts of every kind, edges and nonsense included.
toml_values = st.one_of(
    st.sampled_from(["0", "1", "-1", "2", "16", "0.5", "1e300", "-1e300", "nan", "inf", "-inf", "true",
                     "'a'", "[]", "[1, 2]", "[0.5, 0.25]", "['a', 'b']", "{}", "{dist='constant', value=1}",
                     "{dist='uniform', low=1, high=0}", "[1, 2, 3]", "10000000000", "x=y", "[[[[1]]]]", "",
                     "'K'", "'max_blur'", "0.25", "1.5", "3", "[1, 3]", "[0.6, 1.2]", "0.01"]),
    st.integers(-10 ** 12, 10 ** 12).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr))


@CLI_SETTINGS
@given(key=st.sampled_from(RECIPE_KEYS), value=toml_values)
def test_fuzzed_recipe_override_builds_finite_or_is_refused_in_one_line(key, value):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        argv = ["build", "--scenes", "1", "--out", out, "--size", "16", "--workers", "1", "--no-progress"]
        for item in [*TINY_RECIPE, f"{key}={value}"]:
            argv += ["--set", item]
        status, err = run_cli(argv)
        assert_refused_or_finite(status, err, out, sorted(out.rglob("*.exr")))
