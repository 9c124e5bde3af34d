"""The delete-one jackknife of ``estimate`` against a plain restatement of its formula: bit for bit where
it takes the direct formula (agreeing splits, clamped, zero and negative values, large spreads), within
the binomial series' stated bound (4e-8 relative) of an extended-precision restatement elsewhere."""
import math

import numpy as np
import pytest

from renderers.raytrace.estimate import ErrorEstimator
from renderers.raytrace.kernel import SPLITS

RAYS = 16 * SPLITS  # 16 per split


def _sums(rng, size):
    """(size, 1, SPLITS, 4) split sums and the (size, 1, 4) exact part: full means from 1e-6 to 2 and
    relative spreads of the delete-one means from 1e-5 to 2, with agreeing, zero, clamped and negative
    channels."""
    per_split = RAYS // SPLITS
    mean = 10.0 ** rng.uniform(-6.0, 0.3, (size, 3))  # the full mean (linear)
    spread = 10.0 ** rng.uniform(-5.0, 0.3, (size, 3))  # relative, of the delete-one means
    noise = rng.standard_normal((size, SPLITS, 3))
    split_means = mean[:, None, :] * (1.0 + (SPLITS - 1) * spread[:, None, :] * noise / 2.0)
    sums = np.zeros((size, 1, SPLITS, 4))
    sums[:, 0, :, :3] = split_means * per_split
    offset = np.zeros((size, 1, 4))
    sums[: size // 10, 0, :, 0] = sums[: size // 10, 0, :1, 0]  # agreeing splits
    sums[size // 10: size // 5, 0, :, 1] = 0.0  # no light at all
    sums[size // 5: size // 5 + 50, 0, 1:, 2] = 0.0  # one split saw light
    offset[size // 4: size // 3, 0, :3] = -mean[size // 4: size // 3]  # a control variate around 0
    sums[size // 3: size // 3 + 100, 0, :, 0] *= 1.0 / mean[size // 3: size // 3 + 100, None, 0]  # about 1
    return sums, offset


def _delete_one(sums, offset, dtype):
    """(size, 1, SPLITS, 3) delete-one means m_(s) = c + (sum_t t_t - t_s) / ((S - 1) n_s) in ``dtype``,
    the split sums added in split order."""
    sums = sums[..., :3].astype(dtype)
    total = sums[:, :, 0]
    for split in range(1, SPLITS):
        total = total + sums[:, :, split]
    return offset[:, :, None, :3].astype(dtype) + (total[:, :, None] - sums) / dtype((SPLITS - 1) * (RAYS // SPLITS))


def _jackknife(leave_one_out, gamma):
    """(S - 1) / S sum_s (D(m_(s)) - mean_t D(m_(t)))^2, D(v) = sign(v) min(|v|^(1/gamma), 1), each sum
    in split order, in the arrays' precision (float64: C's pow, as the estimator takes it; numpy's own
    float64 power may be a vectorised one that differs in the last bit)."""
    one = leave_one_out.dtype.type(1.0)
    exponent = one / leave_one_out.dtype.type(gamma)
    if leave_one_out.dtype == np.float64:
        power = np.frompyfunc(math.pow, 2, 1)(np.abs(leave_one_out), exponent).astype(np.float64)
    else:
        power = np.abs(leave_one_out) ** exponent
    shown = np.sign(leave_one_out) * np.minimum(power, one)
    mean = shown[:, :, 0]
    for split in range(1, SPLITS):
        mean = mean + shown[:, :, split]
    mean = mean / SPLITS
    spread = (shown[:, :, 0] - mean) ** 2
    for split in range(1, SPLITS):
        spread = spread + (shown[:, :, split] - mean) ** 2
    return (SPLITS - 1) / SPLITS * spread


@pytest.mark.parametrize("gamma", [1.0, 1.2, 2.2, 3.7, 5.0])
def test_jackknife_is_the_delete_one_formula(gamma):
    rng = np.random.default_rng(int(gamma * 10))
    size = 40000
    sums, offset = _sums(rng, size)
    rays = np.full((size, 1), RAYS, np.int64)
    estimator = ErrorEstimator(offset, gamma, np.zeros((size, 1, 3)), np.zeros((size, 1)))
    estimator.update(sums, rays, np.ones(rays.shape, bool))
    got = estimator._jackknife

    # Where every split agrees there is no spread: exactly 0 (the formula's mean of S equal values can
    # round off them when S is not a power of two).
    agree = (sums[..., :3] == sums[:, :, :1, :3]).all(axis=2)
    direct = np.where(agree, 0.0, _jackknife(_delete_one(sums, offset, np.float64), gamma))
    precise = np.where(agree, 0.0, _jackknife(_delete_one(sums, offset, np.longdouble), gamma))
    leave_one_out = _delete_one(sums, offset, np.longdouble)
    full = leave_one_out.mean(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        reach = np.abs(leave_one_out - full[:, :, None]).max(axis=2) / np.abs(full)
    # The series' domain (delete-one means within 1/8 of a positive full mean, none clamped) and a margin.
    smooth = (full > 0) & (leave_one_out < 1).all(axis=2)
    far = ~smooth | (reach > 0.13)
    near = smooth & (reach < 0.12) & (reach > 1e-5)  # below 1e-5 the reference's own rounding shows
    assert far.sum() > 0.1 * far.size and near.sum() > 0.5 * near.size
    np.testing.assert_array_equal(got[far], direct[far])
    relative = np.abs(got[near] - precise[near]) / precise[near]
    assert relative.max() < 4e-8
    # Agreeing splits: every delete-one mean the same, no spread.
    assert np.all(got[: size // 10, :, 0] == 0.0) and np.all(estimator._agreed[: size // 10, :, 0])
