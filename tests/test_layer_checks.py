"""Layer's premultiplication check, tested against its plain NumPy form."""
import numpy as np
import pytest

from renderers import InvalidInput, Layer


def _plain_verdict(rgba):
    return bool(np.any((rgba[..., 3] == 0.0) & np.any(rgba[..., :3] > 0.0, axis=-1)))


@pytest.mark.parametrize("seed", range(6))
def test_colour_where_alpha_is_zero_is_refused_exactly_where_the_plain_check_refuses(seed):
    # Layer tests channel by channel; the plain way reduces the three channels with np.any(axis=-1).
    rng = np.random.default_rng(seed)
    rgba = rng.uniform(0.0, 2.0, (17, 23, 4)).astype(np.float32)
    rgba[..., 3] = rng.uniform(0.0, 1.0, (17, 23))
    transparent = rng.uniform(size=(17, 23)) < 0.3
    rgba[transparent] = 0.0
    rgba[transparent & (rng.uniform(size=(17, 23)) < 0.5), :3] = -0.0  # signed zeros are dark, not light
    cases = [rgba, rgba[:, ::2], rgba[::-1]]  # contiguous and strided grids
    if seed % 2:  # one lit texel under zero alpha, in a channel that varies with the seed
        lit = rgba.copy()
        row, column = np.argwhere(transparent)[0]
        lit[row, column, seed % 3] = np.float32(1e-38)
        cases.append(lit)
    for case in cases:
        if _plain_verdict(case):
            with pytest.raises(InvalidInput, match="premultiplied"):
                Layer(case)
        else:
            assert Layer(case).rgba.shape == case.shape
    assert any(_plain_verdict(case) for case in cases) == bool(seed % 2)
