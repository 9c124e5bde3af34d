"""The scene file format: round trip, the documented example, and one clear error per bad field."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from datagen.errors import USER_ERRORS, UserError
from datagen.io.exr import write_exr
from datagen.io.scene_file import load_scene, save_scene
from renderers import Aperture, InvalidInput, Layer, Lens, Scene

DOC = Path(__file__).resolve().parents[1] / "docs" / "scene-format.md"


def doc_example() -> dict:
    blocks = re.findall(r"```json\n(.*?)```", DOC.read_text(), re.DOTALL)
    return json.loads(blocks[0])


def write_json(path: Path, document: dict) -> Path:
    path.write_text(json.dumps(document))
    return path


def random_scene(rng) -> Scene:
    back = rng.random((20, 24, 4), dtype=np.float32) * 3.0  # HDR colour
    back[..., 3] = 1.0
    front = rng.random((6, 7, 4), dtype=np.float32)
    front[..., :3] *= front[..., 3:]  # premultiplied
    front[0, 0] = 0.0
    return Scene(16, 12, (Layer(front, (-2, 9), (0.0, 0.0, 0.9), "front"),
                          Layer(back, (-4, -4), (0.001, -0.002, 0.3), "back")))


def test_round_trip_is_exact_and_bytes_are_reproducible(tmp_path):
    scene = random_scene(np.random.default_rng(1))
    lens = Lens(K=7.5, focus_disparity=0.25, gamma=3.0, aperture=Aperture(6, 0.3))
    save_scene(tmp_path / "a" / "s.json", scene, lens, metadata={"seed": 5})
    save_scene(tmp_path / "b" / "s.json", scene, lens, metadata={"seed": 5})
    loaded, loaded_lens = load_scene(tmp_path / "a" / "s.json")
    assert loaded_lens == lens
    assert (loaded.width, loaded.height) == (scene.width, scene.height)
    for original, copy in zip(scene.layers, loaded.layers, strict=True):
        assert np.array_equal(original.rgba, copy.rgba)
        assert copy.offset == original.offset and copy.name == original.name
        assert copy.disparity_plane == original.disparity_plane
    files_a = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert files_a == ["s.json", "s_layer00.exr", "s_layer01.exr"]
    for name in files_a:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_half_float_layer_images_load(tmp_path):
    rgba = np.full((88, 104, 4), 0.25, np.float16)
    rgba[..., 3] = 1.0
    scene, _ = load_scene(image_scene(tmp_path, rgba))
    assert scene.layers[1].rgba.dtype == np.float32 and np.all(scene.layers[1].rgba[..., :3] == 0.25)


def test_lens_is_optional(tmp_path):
    document = doc_example()
    del document["lens"]
    assert load_scene(write_json(tmp_path / "s.json", document))[1] is None


def test_documented_example_loads_as_described(tmp_path):
    scene, lens = load_scene(write_json(tmp_path / "edge.json", doc_example()))
    assert lens == Lens(K=20, focus_disparity=0.7, gamma=2.2)
    half_plane, background = scene.layers
    # The fill colour is straight; loaded layers are premultiplied (alpha 1 here, so equal).
    assert np.allclose(half_plane.rgba[0, 0], [0.9, 0.5, 0.1, 1.0])
    # The half-plane starts at x = 32 and reaches past the right edge; the
    # background covers the frame plus 20 px (= K) on every side.
    assert half_plane.bounds[0] == 32 and half_plane.bounds[2] >= 64 + 20
    assert background.bounds == (-20, -20, 64 + 20, 48 + 20)
    lo, hi = background.disparity_range()
    assert (lo, hi) == pytest.approx((0.14, 0.436))
    assert scene.max_blur_radius(lens) == pytest.approx(20 * (0.7 - 0.14))


def test_documented_example_composites_to_a_half_plane_edge(tmp_path):
    from renderers.composite import composite_all_in_focus
    scene, _ = load_scene(write_json(tmp_path / "edge.json", doc_example()))
    aif = composite_all_in_focus(scene)
    assert np.allclose(aif.linear[:, :32], [0.2, 0.4, 0.8]) and np.allclose(aif.linear[:, 32:], [0.9, 0.5, 0.1])
    assert np.all(aif.layer_id[:, 32:] == 0) and np.all(aif.layer_id[:, :32] == 1)
    # Left of the edge we see the tilted plane d = 0.002 x + 0.001 y + 0.2 at pixel centres.
    assert aif.disparity[10, 5] == pytest.approx(0.002 * 5.5 + 0.001 * 10.5 + 0.2, abs=1e-6)


def test_fill_colour_is_premultiplied_on_load(tmp_path):
    document = doc_example()
    document["layers"][0]["fill"] = [0.8, 0.4, 2.0, 0.25]
    scene, _ = load_scene(write_json(tmp_path / "s.json", document))
    assert np.allclose(scene.layers[0].rgba[3, 3], [0.2, 0.1, 0.5, 0.25])


def image_scene(tmp_path, rgba, **layer_fields) -> Path:
    """The doc example with its background replaced by the EXR image ``rgba``."""
    write_exr(tmp_path / "back.exr", {"RGBA": rgba})
    return point_at(tmp_path, "back.exr", **layer_fields)


def point_at(tmp_path, image, **layer_fields):
    """The doc example with its background layer read from ``image``."""
    document = doc_example()
    document["layers"][1] = {"image": image, "offset": [-20, -20],
                             "disparity_plane": [0.0, 0.0, 0.2], **layer_fields}
    return write_json(tmp_path / "s.json", document)


def opaque(height, width, value=0.5):
    rgba = np.full((height, width, 4), value, np.float32)
    rgba[..., 3] = 1.0
    return rgba


def edit(change):
    """A bad-file case: apply ``change`` to the doc example."""
    def build(tmp_path):
        document = doc_example()
        change(document)
        return write_json(tmp_path / "s.json", document)
    return build


def nan_texel(tmp_path):
    rgba = opaque(88, 104)
    rgba[5, 5, 1] = np.nan
    return image_scene(tmp_path, rgba)


def alpha_texel(tmp_path):
    rgba = opaque(88, 104)
    rgba[5, 5, 3] = 1.2
    return image_scene(tmp_path, rgba)


def rgb_only(tmp_path):
    write_exr(tmp_path / "back.exr", {"RGB": opaque(88, 104)[..., :3]})
    return point_at(tmp_path, "back.exr")


def not_json(tmp_path):
    (tmp_path / "s.json").write_text("{")
    return tmp_path / "s.json"


def corrupt_exr(tmp_path):
    (tmp_path / "back.exr").write_bytes(b"not an exr")
    return point_at(tmp_path, "back.exr")


BAD_FILES = {
    "missing scene file": (lambda tmp_path: tmp_path / "absent.json", UserError, "not found"),
    "not json": (not_json, InvalidInput, "not valid JSON"),
    "missing image": (lambda tmp_path: point_at(tmp_path, "gone.exr"), UserError,
                      r"layers\[1\]\.image: file 'gone.exr' not found"),
    "corrupt image": (corrupt_exr, UserError, r"layers\[1\]\.image: 'back.exr' is not a readable EXR"),
    "image without alpha": (rgb_only, InvalidInput, r"layers\[1\]\.image: .*needs channels R, G, B, A"),
    "wrong image size": (lambda tmp_path: image_scene(tmp_path, opaque(88, 104), size=[64, 48]),
                         InvalidInput, r"layers\[1\]\.image: 'back.exr' is 104x88 but size says 64x48"),
    "missing field": (edit(lambda d: d["layers"][0].pop("disparity_plane")), InvalidInput,
                      r"layers\[0\]\.disparity_plane: missing required field"),
    "not an object": (lambda tmp_path: write_json(tmp_path / "s.json", [1, 2]), InvalidInput,
                      r"top level: must be a JSON object, got list"),
    "missing width": (edit(lambda d: d.pop("width")), InvalidInput, r"width: missing required field"),
    "fill without size": (edit(lambda d: d["layers"][1].pop("size")), InvalidInput,
                          r"layers\[1\]\.size: missing"),
    "image and fill": (edit(lambda d: d["layers"][0].update(image="x.exr")), InvalidInput,
                       r"layers\[0\]: give exactly one"),
    "NaN plane": (edit(lambda d: d["layers"][1]["disparity_plane"].__setitem__(2, float("nan"))),
                  InvalidInput, r"layers\[1\]\.disparity_plane\[2\]: must be finite"),
    "NaN texel": (nan_texel, InvalidInput, r"layers\[1\]: .*NaN"),
    "fill alpha above 1": (edit(lambda d: d["layers"][0]["fill"].__setitem__(3, 1.5)), InvalidInput,
                           r"layers\[0\]\.fill\[3\]: alpha 1.5 is outside \[0, 1\]"),
    "texel alpha above 1": (alpha_texel, InvalidInput, r"layers\[1\]: .*alpha outside \[0, 1\]"),
    "negative disparity": (edit(lambda d: d["layers"][1]["disparity_plane"].__setitem__(2, 0.0)),
                           InvalidInput, r"layers\[1\]: .*disparity spans \[-0.06"),
    "interpenetrating": (edit(lambda d: d["layers"][0]["disparity_plane"].__setitem__(2, 0.3)),
                         InvalidInput, r"layers\[0\] and layers\[1\] interpenetrate"),
    "unknown layer field": (edit(lambda d: d["layers"][0].update(colour=[1, 1, 1])), InvalidInput,
                            r"layers\[0\]\.colour: unknown field"),
    "unknown top field": (edit(lambda d: d.update(fps=24)), InvalidInput, r"fps: unknown field"),
    "unknown lens field": (edit(lambda d: d["lens"].update(f_number=2)), InvalidInput,
                           r"lens\.f_number: unknown field"),
    "bad lens value": (edit(lambda d: d["lens"].update(focus_disparity=2)), InvalidInput,
                       r"s.json: lens.focus_disparity = 2.0 is outside"),
    "fractional offset": (edit(lambda d: d["layers"][0].update(offset=[1.5, 0])), InvalidInput,
                          r"layers\[0\]\.offset\[0\]: must be an integer"),
    "too steep for K": (edit(lambda d: d["lens"].update(K=500)), InvalidInput,
                        r"layers\[1\] \(tilted background\): K \* \|grad d\| = 1.118.*degenerates"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file_gives_one_line_naming_the_field(tmp_path, case):
    build, error_type, pattern = BAD_FILES[case]
    path = build(tmp_path)
    with pytest.raises(error_type) as caught:
        load_scene(path)
    message = str(caught.value)
    assert "\n" not in message
    assert re.search(pattern, message), message
    assert isinstance(caught.value, USER_ERRORS)  # the CLI prints it as one line, exit 2
