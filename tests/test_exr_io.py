import numpy as np

from datagen.io.exr import read_exr, write_exr


def test_exr_round_trip_types_groups_and_attributes(tmp_path):
    rng = np.random.default_rng(1)
    channels = {
        "rgba": rng.random((5, 7, 4)).astype(np.float32),
        "bokeh": rng.random((5, 7, 3)).astype(np.float16),
        "disparity": rng.random((5, 7)).astype(np.float32),
        "layer_id": np.arange(35, dtype=np.uint32).reshape(5, 7),
    }
    write_exr(tmp_path / "a.exr", channels, {"datagen_version": "0.1.0", "K": 12.5})
    back, attributes = read_exr(tmp_path / "a.exr")
    for name, array in channels.items():
        assert back[name].dtype == array.dtype
        np.testing.assert_array_equal(back[name], array)
    assert attributes["datagen_version"] == "0.1.0" and attributes["K"] == 12.5
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_exr_zip_level_is_the_fast_one_and_lossless(tmp_path):
    # The level changes the encoder's effort, so the bytes differ from OpenEXR's default level 4;
    # the file must still be a plain ZIP-compressed EXR that decodes exactly.
    import ctypes
    import OpenEXR

    from datagen.io import exr

    rng = np.random.default_rng(2)
    smooth = np.linspace(0.0, 4.0, 64 * 64 * 3).reshape(64, 64, 3)
    channels = {"bokeh": (smooth + 0.01 * rng.random((64, 64, 3))).astype(np.float16)}
    write_exr(tmp_path / "fast.exr", channels)
    core = ctypes.CDLL(OpenEXR.__file__)
    core.exr_get_default_zip_compression_level.restype = None
    level = ctypes.c_int(-2)
    core.exr_get_default_zip_compression_level(ctypes.byref(level))
    assert level.value == exr.ZIP_LEVEL == 1 == exr._set_zip_level()
    with OpenEXR.File(str(tmp_path / "fast.exr")) as stored:
        assert stored.header()["compression"] == OpenEXR.ZIP_COMPRESSION
        np.testing.assert_array_equal(stored.channels()["bokeh"].pixels, channels["bokeh"])
    core.exr_set_default_zip_compression_level(ctypes.c_int(4))
    try:
        exr._set_zip_level.cache_clear()
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     dict(channels)).write(str(tmp_path / "default.exr"))
    finally:
        exr._set_zip_level()  # back to ZIP_LEVEL for the rest of the process
    assert (tmp_path / "fast.exr").read_bytes() != (tmp_path / "default.exr").read_bytes()
    back, _ = read_exr(tmp_path / "default.exr")
    np.testing.assert_array_equal(back["bokeh"], channels["bokeh"])
