"""The plan's pixel summary (``planner.summarise_samples``, one compiled pass) equals its numpy
restatement value for value, ``mean`` and the fractions to the bit."""
import numpy as np
import pytest

from renderers.raytrace.planner import summarise_samples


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
