"""The planner's compiled bookkeeping against plain restatements: the pixel summary
(``summarise_samples``) equals its numpy formulation value for value, ``mean`` and the fractions to
the bit; the tile lists (``_tile_lists``) are, per row-major tile, the layers whose reach meets it."""
import numpy as np
import pytest

from renderers.raytrace.planner import _tile_lists, summarise_samples


def _by_numpy(samples):
    return {"min": int(samples.min()), "mean": float(samples.mean()), "max": int(samples.max()),
            "total": int(samples.sum(dtype=np.int64)),
            "one_ray_fraction": float((samples == 1).mean()),
            "no_ray_fraction": float((samples == 0).mean())}


@pytest.mark.parametrize("case", ["mixed", "constant", "strided", "large"])
def test_sample_summary_is_the_numpy_summary_bit_for_bit(case):
    rng = np.random.default_rng(7)
    samples = rng.choice([0, 1, 1, 2, 7, 64, 4096], (37, 53)).astype(np.int64)
    if case == "constant":
        samples[...] = 1
    elif case == "strided":
        samples = samples[::2, 1::3]
    elif case == "large":
        samples = rng.integers(0, 2 ** 40, (61, 29))
    summary = summarise_samples(samples)
    expected = _by_numpy(samples)
    assert summary == expected
    assert all(type(summary[key]) is type(expected[key]) for key in expected)


@pytest.mark.parametrize("width, height, tile_size", [(70, 45, 16), (64, 64, 16), (9, 30, 7)])
def test_tile_lists_hold_the_layers_whose_reach_meets_each_tile(width, height, tile_size):
    rng = np.random.default_rng(5)
    corner = rng.integers(-5, max(width, height), (40, 2))
    reach = np.concatenate([corner, corner + rng.integers(0, 30, (40, 2))], axis=1)
    reach[:, 0::2] = reach[:, 0::2].clip(0, width)
    reach[:, 1::2] = reach[:, 1::2].clip(0, height)
    reach[::7] = 0  # empty reaches
    tile_start, tile_layers = _tile_lists(reach, width, height, tile_size)
    expected = []
    for r0 in range(0, height, tile_size):
        for c0 in range(0, width, tile_size):
            c1, r1 = min(width, c0 + tile_size), min(height, r0 + tile_size)
            expected.append([k for k, (col0, row0, col1, row1) in enumerate(reach)
                             if col0 < c1 and col1 > c0 and row0 < r1 and row1 > r0])
    assert len(tile_start) == len(expected) + 1 and tile_start[0] == 0
    assert [tile_layers[a:b].tolist() for a, b in zip(tile_start[:-1], tile_start[1:])] == expected
    assert 0 < len(tile_layers) < len(expected) * len(reach)
