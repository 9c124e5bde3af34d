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
