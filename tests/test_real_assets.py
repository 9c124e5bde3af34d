"""Real assets in the build: folders of photographs and matted objects, their formats, checks and provenance."""
import hashlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pytest

from datagen.assets import load_library
from datagen.assets.image_header import read_header
from datagen.assets.photos import PHOTOGRAPHS, load_photograph
from datagen.assets.user_assets import decode
from datagen.cli import main
from datagen.dataset.index import open_index
from datagen.dataset.layout import scene_dir
from datagen.errors import UserError
from test_assets import srgb_decoded


def srgb_encoded(linear):
    """IEC 61966-2-1's sRGB encoding, restated from the standard."""
    linear = np.clip(linear, 0.0, 1.0)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)


def photo_png(path: Path, name: str, size: int) -> Path:
    """A small 8-bit sRGB PNG of bundled photograph ``name`` (as a user would have)."""
    image = cv2.resize(load_photograph(name), (size, size), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), np.round(255 * srgb_encoded(image[..., ::-1])).astype(np.uint8))
    return path


def matte_png(path: Path, name: str, size: int, seed: int) -> Path:
    """A matted object: a photograph crop under a soft elliptical alpha, straight RGBA PNG."""
    rng = np.random.default_rng(seed)
    colour = np.round(255 * srgb_encoded(cv2.resize(load_photograph(name), (size, size)))).astype(np.uint8)
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    a, b = size * rng.uniform(0.3, 0.48), size * rng.uniform(0.3, 0.48)
    rho = np.hypot((xs - size / 2) / a, (ys - size / 2) / b)
    alpha = np.clip((1.0 - rho) * size / 6, 0.0, 1.0)  # a few px of soft edge
    rgba = np.dstack([colour[..., ::-1], np.round(255 * alpha).astype(np.uint8)])
    cv2.imwrite(str(path), rgba)
    return path


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("assets")
    backgrounds, foregrounds = root / "B", root / "F"
    backgrounds.mkdir(), foregrounds.mkdir()
    for name in ("astronaut.png", "coffee.png", "grass.png"):
        photo_png(backgrounds / name, name, 48)
    for seed, name in enumerate(("chelsea.png", "rocket.jpg")):
        matte_png(foregrounds / f"object{seed}.png", name, 24, seed)
    return backgrounds, foregrounds


TINY = ["--size", "24", "--no-progress", "--set", "variants=1", "--set", "scene.n_foregrounds=3",
        "--set", "lens.K_max=3", "--set", 'lens.K={dist="uniform", low=1, high=3}',
        "--set", "corruption.count=1", "--set", "render.quality=0.05"]


def build(out, folders, workers=1, extra=()):
    backgrounds, foregrounds = folders
    return main(["build", "--scenes", "8", "--backgrounds", str(backgrounds), "--foregrounds", str(foregrounds),
                 "--out", str(out), "--workers", str(workers), *TINY, *extra])


def test_build_from_skimage_pngs_records_every_file_and_each_layers_source(tmp_path, folders):
    out = tmp_path / "D"
    assert build(out, folders) == 0
    identity = json.loads((out / "dataset.json").read_text())
    expected = {role: {path.name: hashlib.sha256(path.read_bytes()).hexdigest() for path in sorted(folder.iterdir())}
                for role, folder in zip(("backgrounds", "foregrounds"), folders)}
    assert identity["assets"] == expected
    index = open_index(out)
    assert index.scenes == 8
    used = set()
    for position in range(index.scenes):
        sidecar = json.loads((out / scene_dir(index.scene_at(position)) / "scene.json").read_text())
        for layer in sidecar["layers"]:
            source = layer["source"]
            role = "backgrounds" if layer["name"].startswith("background") else "foregrounds"
            assert source["kind"] == "file" and source["sha256"] == expected[role][source["file"]]
            assert Path(source["folder"]) == folders[role == "foregrounds"]
            used.add(source["file"])
    assert len(used) >= 4  # the files are drawn at random, not always the first


def test_real_asset_builds_are_byte_identical_across_worker_counts(tmp_path, folders):
    assert build(tmp_path / "one", folders, workers=1, extra=["--set", "scene.n_foregrounds=2"]) == 0
    assert build(tmp_path / "two", folders, workers=2, extra=["--set", "scene.n_foregrounds=2"]) == 0
    roots = [(tmp_path / name / "index.json").read_bytes() for name in ("one", "two")]
    # The root holds each index shard's sha256, and each shard every data file's.
    assert roots[0] == roots[1] and open_index(tmp_path / "one").counts["files"] == 8 * 3  # scene.exr, variant_00.exr, scene.json per scene
    assert (tmp_path / "one" / "dataset.json").read_bytes() == (tmp_path / "two" / "dataset.json").read_bytes()


def test_mixed_share_draws_both_user_and_procedural_content(folders):
    library = load_library(*folders, background_share=0.5, foreground_share=0.25)
    rng = np.random.default_rng(0)
    picks = [library.pick(rng, library.foregrounds).name.startswith("user:") for _ in range(4000)]
    assert np.mean(picks) == pytest.approx(0.25, abs=0.03)
    picks = [library.pick(rng, library.backgrounds).name.startswith("user:") for _ in range(4000)]
    assert np.mean(picks) == pytest.approx(0.5, abs=0.03)


def test_changed_asset_files_refuse_to_resume(tmp_path, capfd, folders):
    backgrounds = tmp_path / "B"
    backgrounds.mkdir()
    for path in folders[0].iterdir():
        (backgrounds / path.name).write_bytes(path.read_bytes())
    out = tmp_path / "D"
    argv = ["build", "--scenes", "1", "--backgrounds", str(backgrounds), "--out", str(out), *TINY]
    assert main(argv) == 0
    photo_png(backgrounds / "astronaut.png", "camera.png", 48)
    assert main(argv) == 2
    assert "built from other asset files" in capfd.readouterr().err


def write_bomb(path):
    """A well-formed PNG header declaring 50000 x 50000 px (a 7.5 GB RGB decode) over a little data."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 50000, 50000, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 150001)) + chunk(b"IEND", b""))


BAD_FILES = {
    "bomb": ("backgrounds", write_bomb, r"huge\.png: declares 50000x50000 px"),
    "no alpha": ("foregrounds", lambda path: cv2.imwrite(str(path), np.full((8, 8, 3), 9, np.uint8)),
                 r"huge\.png: a foreground needs an alpha channel"),
    "broken": ("foregrounds", lambda path: path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 30),
               r"huge\.png: cannot be decoded"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_build_refuses_a_bad_asset_in_one_line_before_any_scene(tmp_path, capfd, folders, case):
    role, write, pattern = BAD_FILES[case]
    folder = tmp_path / role
    folder.mkdir()
    source = folders[role == "foregrounds"]
    for path in source.iterdir():
        (folder / path.name).write_bytes(path.read_bytes())
    write(folder / "huge.png")
    out = tmp_path / "D"
    capfd.readouterr()
    assert main(["build", "--scenes", "2", f"--{role}", str(folder), "--out", str(out), *TINY]) == 2
    error = capfd.readouterr().err.strip()
    assert error.startswith("datagen: error: ") and "\n" not in error and re.search(pattern, error), error
    assert not out.exists()


# -- formats and alpha ----------------------------------------------------------

def test_headers_are_read_without_decoding(tmp_path):
    rgba = np.zeros((12, 20, 4), np.uint8)
    rgba[..., 3] = np.arange(20) * 12  # not constant: encoders drop an opaque alpha
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    cv2.imwrite(str(tmp_path / "b.jpg"), rgba[..., :3])
    cv2.imwrite(str(tmp_path / "c.bmp"), rgba[..., :3])
    cv2.imwrite(str(tmp_path / "d.webp"), rgba, [cv2.IMWRITE_WEBP_QUALITY, 101])
    cv2.imwrite(str(tmp_path / "e.tiff"), rgba)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.ones((12, 20, 3), np.float16)}).write(str(tmp_path / "f.exr"))
    found = {path.name: read_header(path) for path in sorted(tmp_path.iterdir())}
    assert {name: (h.width, h.height) for name, h in found.items()} == dict.fromkeys(found, (20, 12))
    assert {name: h.has_alpha for name, h in found.items()} == {
        "a.png": True, "b.jpg": False, "c.bmp": False, "d.webp": True, "e.tiff": True, "f.exr": False}


def test_straight_png_premultiplied_tiff_and_linear_exr_of_one_object_decode_alike(tmp_path):
    import tifffile

    rng = np.random.default_rng(3)
    alpha = rng.uniform(0, 1, (16, 16))
    alpha[:4] = 0.0
    linear = rng.uniform(0.05, 1.0, (16, 16, 3))
    encoded = srgb_encoded(linear)
    straight = np.dstack([encoded, alpha])
    cv2.imwrite(str(tmp_path / "straight.png"),
                np.round(65535 * straight[..., [2, 1, 0, 3]]).astype(np.uint16))
    # A TIFF with associated alpha holds alpha times the encoded colour (16 bit).
    premultiplied = np.dstack([encoded * alpha[..., None], alpha])
    tifffile.imwrite(tmp_path / "assoc.tiff", np.round(65535 * premultiplied).astype(np.uint16),
                     photometric="rgb", extrasamples=["assocalpha"])
    exr = np.dstack([linear * alpha[..., None], alpha]).astype(np.float32)  # EXR: premultiplied linear
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGBA": exr}).write(str(tmp_path / "linear.exr"))
    expected = np.dstack([linear * alpha[..., None], alpha])
    for name in ("straight.png", "assoc.tiff", "linear.exr"):
        rgba = decode(tmp_path / name, "foreground")
        visible = alpha > 0.02  # 16-bit premultiplied colour loses precision where alpha is tiny
        assert np.allclose(rgba[visible], expected[visible], atol=2e-4), name
        assert np.all(rgba[..., :3][alpha == 0] == 0), name
    # Forcing the mode: a straight file read as premultiplied comes out brighter (divided by alpha).
    forced = decode(tmp_path / "straight.png", "foreground", "premultiplied")
    read_as_stored = decode(tmp_path / "straight.png", "foreground")
    assert np.all(forced[..., :3][alpha > 0.1] >= read_as_stored[..., :3][alpha > 0.1] - 1e-6)


def test_bundled_photographs_load_offline_without_fetching(monkeypatch):
    import skimage.data._fetchers as fetchers

    def refuse(*args, **kwargs):
        raise AssertionError("a photograph was fetched: nothing may be downloaded")
    monkeypatch.setattr(fetchers, "_fetch", refuse)
    load_photograph.cache_clear()
    for name in PHOTOGRAPHS:
        image = load_photograph(name)
        assert image.ndim == 3 and image.shape[2] == 3 and min(image.shape[:2]) >= 300
        assert image.dtype == np.float32 and 0 <= image.min() and image.max() <= 1


def test_a_missing_photograph_is_one_clear_line(monkeypatch):
    load_photograph.cache_clear()
    with pytest.raises(UserError, match=r"skimage/data/nothing\.png is missing"):
        load_photograph("nothing.png")


@pytest.mark.parametrize("setting, pattern", [
    ("assets.foreground_weights.nosuch=1", r"foreground family 'nosuch' in the weights is not one of"),
    ("assets.background_share=1.5", r"assets.background_share = 1.5: use a share in \[0, 1\]"),
    ('assets.foreground_alpha="linear"', r"assets.foreground_alpha = 'linear'; use one of"),
    ("assets.background_weights.photo=-1", r"assets.background_weights.photo = -1: use a number >= 0"),
])
def test_bad_asset_recipe_fields_are_one_line_before_any_scene(tmp_path, capfd, setting, pattern):
    out = tmp_path / "D"
    capfd.readouterr()
    assert main(["build", "--scenes", "1", "--out", str(out), *TINY, "--set", setting]) == 2
    error = capfd.readouterr().err.strip()
    assert "\n" not in error and re.search(pattern, error), error
    assert not out.exists()


def test_float_backgrounds_are_linear_as_stored_and_integer_ones_srgb_decoded(tmp_path):
    import tifffile

    rng = np.random.default_rng(4)
    linear = rng.uniform(0, 4, (10, 12, 3)).astype(np.float32)  # HDR: above 1 is kept
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": linear}).write(str(tmp_path / "hdr.exr"))
    tifffile.imwrite(tmp_path / "float.tiff", linear, photometric="rgb")
    encoded = rng.integers(0, 256, (10, 12, 3), dtype=np.uint8)
    tifffile.imwrite(tmp_path / "eight.tiff", encoded, photometric="rgb")
    assert np.array_equal(decode(tmp_path / "hdr.exr", "background"), linear)
    assert np.array_equal(decode(tmp_path / "float.tiff", "background"), linear)
    decoded = decode(tmp_path / "eight.tiff", "background")
    assert np.allclose(decoded, srgb_decoded(encoded / 255.0), atol=1e-6)
