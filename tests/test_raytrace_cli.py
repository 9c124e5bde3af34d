"""``datagen render``: a scene file to linear EXR + display PNG; bad input is one line, exit 2."""
import numpy as np

from datagen.cli import main
from datagen.io.exr import read_exr
from datagen.io.scene_file import save_scene
from renderers.color import to_display
from renderers.composite import composite_all_in_focus
from renderers.scene import Layer, Lens, Scene


def small_scene():
    rng = np.random.default_rng(2)
    back = np.ones((40, 40, 4), np.float32)
    back[..., :3] = rng.random((40, 40, 3))
    front = np.zeros((6, 6, 4), np.float32)
    front[...] = (2.0, 0.5, 0.1, 1.0)
    return Scene(24, 24, (Layer(front, (9, 9), (0, 0, 0.8)), Layer(back, (-8, -8), (0, 0, 0.3))))


def test_render_writes_linear_exr_and_display_png(tmp_path, capsys):
    path = save_scene(tmp_path / "scene.json", small_scene(), Lens(K=6.0, focus_disparity=0.5, gamma=2.2))
    out = tmp_path / "out" / "bokeh.exr"
    assert main(["render", str(path), "--out", str(out), "--quality", "0.5"]) == 0
    channels, attributes = read_exr(out)
    assert channels["bokeh"].shape == (24, 24, 3) and channels["error_estimate"].shape == (24, 24)
    assert np.isfinite(channels["bokeh"]).all() and channels["bokeh"].max() > 1.0  # HDR kept
    assert '"plan"' in attributes["render_info"] and (tmp_path / "out" / "bokeh.png").exists()
    # Lens overrides: K = 0 gives exactly the in-focus composite; the grid methods too.
    for renderer in ("raytrace", "mpib", "grid-fair"):
        assert main(["render", str(path), "--out", str(out), "--renderer", renderer, "--K", "0",
                     "--grid-size", "5"]) == 0
        np.testing.assert_array_equal(read_exr(out)[0]["bokeh"], composite_all_in_focus(small_scene()).linear)
    assert "grid-fair grid 5x5 (13 rays/pixel)" in capsys.readouterr().out


def test_render_bad_input_is_one_line_exit_2_and_no_output(tmp_path, capsys):
    path = save_scene(tmp_path / "nolens.json", small_scene())
    out = tmp_path / "bokeh.exr"
    assert main(["render", str(path), "--out", str(out)]) == 2
    assert "--K and --focus" in capsys.readouterr().err
    assert main(["render", str(path), "--out", str(out), "--K", "5", "--focus", "0.5", "--quality", "-1"]) == 2
    assert "quality" in capsys.readouterr().err
    assert main(["render", str(path), "--out", str(tmp_path / "new" / "bokeh.exr"), "--K", "5", "--focus", "0.5",
                 "--renderer", "mpib", "--grid-size", "2"]) == 2
    assert not (tmp_path / "new").exists()
    assert "samples per side = 2" in capsys.readouterr().err
    # Issue 12: a quality that used to wrap int32 ray counts (black image, exit 0) is refused.
    for flag, value in (("--quality", "1e12"), ("--target", "500")):
        assert main(["render", str(path), "--out", str(out), "--K", "5", "--focus", "0.5", flag, value]) == 2
        error = capsys.readouterr().err
        assert error.count("\n") == 1 and flag.strip("-") in error
    assert main(["render", str(tmp_path / "missing.json"), "--out", str(out)]) == 2
    assert main(["render", str(path), "--out", str(tmp_path / "bokeh.png"), "--K", "5", "--focus", "0.5"]) == 2
    assert not list(tmp_path.glob("bokeh*"))


def test_display_png_uses_the_lens_gamma(tmp_path):
    import cv2
    path = save_scene(tmp_path / "scene.json", small_scene(), Lens(K=0.0, focus_disparity=0.5, gamma=3.0))
    out = tmp_path / "bokeh.exr"
    assert main(["render", str(path), "--out", str(out)]) == 0
    png = cv2.imread(str(tmp_path / "bokeh.png"))[..., ::-1] / 255.0
    expected = np.clip(to_display(composite_all_in_focus(small_scene()).linear, 3.0), 0, 1)
    assert np.abs(png - expected).max() <= 0.5 / 255 + 1e-6
