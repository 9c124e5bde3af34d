"""``exact``'s compiled passes bit for bit against their definitions restated as plain Python loops.

* ``add_exact_values``: per pixel, sum_d w(d) t(d) over the table's texels inside the layer's
  grid, dy then dx ascending, in float64, then added to ``out``. The compiled pass sums runs of
  neighbours four at a time in 4-lane vectors.
* ``_distinct`` (the tables' index): ``np.unique(values, return_inverse=True)``.
* ``footprint_weights`` (closed row integrals, midpoint rule in height) against an independent
  rule: each midpoint of a fine grid of the aperture adding its four bilinear weights (the
  circle's quadrant then folded), to the rules' own accuracy.

Any change of order or of an operation changes bits of the first two."""
import math

import numpy as np
import pytest

from renderers.aperture import aperture_corners, sample_aperture
from renderers.raytrace.exact import CONTROL_MAX_BLUR, RUN, _distinct, add_exact_values, footprint_weights
from renderers.raytrace.layers import pack_layers
from renderers.scene import Layer, Scene

SIZE = 30


def _texture(rng, height, width):
    """Premultiplied RGBA of alpha in (0.2, 1] and colours over five decades (so that rounding
    depends on the order of the sum)."""
    rgba = np.empty((height, width, 4), np.float32)
    rgba[..., 3] = rng.uniform(0.2, 1.0, (height, width))
    scale = 10.0 ** rng.integers(-2, 3, (height, width, 3))
    rgba[..., :3] = rng.random((height, width, 3)) * scale * rgba[..., 3:]
    return rgba


def _scene(rng):
    """A strip narrower than a run, a square and a background past the frame's edges."""
    return Scene(SIZE, SIZE, (Layer(_texture(rng, 9, 3), (13, 4)), Layer(_texture(rng, 10, 11), (4, 16)),
                              Layer(_texture(rng, SIZE + 8, SIZE + 8), (-4, -4))))


def _entries(rng):
    """Row-major pixels, as the planner lists them: per pixel the layer under it (the strip, then
    the square, else the background) and one of four S per layer, with gaps, so that runs of
    every length up to and past RUN meet grid edges and change table or layer mid-row."""
    values = (0.4, -1.7, 3.2, CONTROL_MAX_BLUR + 1.3)
    rows, cols, layer_of, defocus = [], [], [], []
    for row in range(SIZE):
        for col in range(SIZE):
            if rng.random() < 0.08:
                continue
            layer = 0 if 13 <= col < 16 and 4 <= row < 13 else 1 if 4 <= col < 15 and 16 <= row < 26 else 2
            rows.append(row)
            cols.append(col)
            layer_of.append(layer)
            defocus.append(values[(row // 3 + col // 7 + layer) % len(values)])
    return np.array(rows), np.array(cols), np.array(layer_of), np.array(defocus)


def _by_definition(rows, cols, layer_of, defocus, layers, blades, corners, out):
    for row, col, layer, value in zip(rows, cols, layer_of, defocus):
        table = footprint_weights(float(value), blades, corners)
        radius = (table.shape[0] - 1) // 2
        x0, y0, width, height = (int(v) for v in layers.grid[layer])
        texels = layers.texels[layers.start[layer]:layers.start[layer] + width * height].reshape(height, width, 4)
        total = [0.0] * 4
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                ty, tx = row + dy - y0, col + dx - x0
                if 0 <= ty < height and 0 <= tx < width:
                    weight = float(table[dy + radius, dx + radius])
                    for channel in range(4):
                        total[channel] += weight * float(texels[ty, tx, channel])
        for channel in range(4):
            out[row, col, channel] += total[channel]


@pytest.mark.parametrize("blades", [0, 6])
def test_exact_values_are_the_plain_ordered_sums_bit_for_bit(blades):
    rng = np.random.default_rng(11)
    layers = pack_layers(_scene(rng))
    corners = aperture_corners(blades, 0.2)
    rows, cols, layer_of, defocus = _entries(rng)
    start = rng.random((SIZE, SIZE, 4))
    out, expected = start.copy(), start.copy()
    tables = add_exact_values(rows, cols, defocus, layer_of, layers, blades, corners, out)
    _by_definition(rows, cols, layer_of, defocus, layers, blades, corners, expected)
    assert tables == 4
    np.testing.assert_array_equal(out.view(np.uint64), expected.view(np.uint64))
    # The runs the fast path takes are there: RUN neighbours of one table and layer on a row.
    same = ((rows[1:] == rows[:-1]) & (cols[1:] == cols[:-1] + 1) & (layer_of[1:] == layer_of[:-1])
            & (defocus[1:] == defocus[:-1]))
    assert np.convolve(same, np.ones(RUN - 1), "valid").max() == RUN - 1


def _weights_by_definition(defocus, blades, corners, size):
    radius = math.ceil(abs(defocus)) + 1
    out = np.zeros((2 * radius + 1, 2 * radius + 1))

    def add(ux, uy, weight):
        qx, qy = defocus * ux, defocus * uy
        fx, fy = math.floor(qx), math.floor(qy)
        wx, wy = qx - fx, qy - fy
        col, row = fx + radius, fy + radius
        out[row, col] += weight * (1.0 - wx) * (1.0 - wy)
        out[row, col + 1] += weight * wx * (1.0 - wy)
        out[row + 1, col] += weight * (1.0 - wx) * wy
        out[row + 1, col + 1] += weight * wx * wy

    step = 1.0 / size
    if blades == 0:
        for i in range(size // 2, size):
            for k in range(size // 2, size):
                add(*sample_aperture((i + 0.5) * step, (k + 0.5) * step, 0, corners), step * step)
        return out + out[::-1, :] + out[:, ::-1] + out[::-1, ::-1]
    for sector in range(blades):
        for i in range(size):
            radial = (i + 0.5) * step
            for k in range(size):
                t = (k + 0.5) * step
                add(radial * ((1.0 - t) * corners[sector, 0] + t * corners[sector + 1, 0]),
                    radial * ((1.0 - t) * corners[sector, 1] + t * corners[sector + 1, 1]),
                    2.0 * radial * step * step / blades)
    return out


@pytest.mark.parametrize("blades, size", [(0, 400), (5, 160), (8, 120)])
@pytest.mark.parametrize("defocus", [0.37, -2.6, 7.9])
def test_footprint_weights_match_the_midpoint_rule_over_the_aperture(blades, size, defocus):
    """The row integrals against an independent rule: every point of a fine grid of the aperture
    (through the sampler's own map) adding its four bilinear weights."""
    corners = aperture_corners(blades, 0.4)
    table = footprint_weights(defocus, blades, corners)
    expected = _weights_by_definition(defocus, blades, corners, size)
    assert table.sum() == pytest.approx(1.0, abs=1e-12) and table.min() >= 0.0
    assert np.abs(table - expected).sum() < 2e-3
    # Finer rows converge: a quarter of the default's rows is farther from the reference.
    coarse = footprint_weights(defocus, blades, corners, size=16)
    assert np.abs(table - expected).sum() < np.abs(coarse - expected).sum()


def test_distinct_values_and_their_index_are_numpys_unique():
    rng = np.random.default_rng(4)
    values = np.repeat(rng.choice([0.0, -0.0, 1.5, -3.25, 7.1e-3, 40.0], 300), rng.integers(1, 9, 300))
    for case in (values, values[:1], rng.permutation(values)):
        distinct, index = _distinct(case)
        expected, inverse = np.unique(case, return_inverse=True)
        np.testing.assert_array_equal(distinct, expected)
        np.testing.assert_array_equal(index, inverse.ravel())
