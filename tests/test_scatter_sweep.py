"""Alg. 2 + 3's sweep (renderers.scatter) bit for bit against a plain restatement of its arithmetic.

``test_scatter.py`` checks the result against the scatter form (to float32
rounding) and closed forms. This file pins the sweep's own float operations:
the fast path shares a circle's band products between its two sides and two
rows, caches row geometry along runs of equal radii, keeps a block's rows in a
ring and addresses everything by flat index. None of that may change a bit. The
restatement below visits every source in raster order and every pixel it
reaches one by one, with the same terms: the band's tabulated soft step times
the source's light added to the pixel's sums, the core's light added to a
difference array of its row at the span's ends, prefix sums at the end.
"""
import math

import numpy as np
import pytest

from renderers import scatter
from renderers.aperture import polygon_radius_factor
from renderers.color import to_display, to_linear
from renderers.scatter import CORE_MARGIN, STEP_TABLE_DENSITY, TAIL_MARGIN, scatter_render
from renderers.scene import Aperture


def soft_step(t):
    """The tabulated 0.5 + 0.5 tanh(4 t), interpolated linearly (t > -TAIL_MARGIN); 1 in the core."""
    if t >= CORE_MARGIN:
        return 1.0
    position = (t + TAIL_MARGIN) * STEP_TABLE_DENSITY
    index = int(position)
    below = scatter._STEP_TABLE[index]
    return below + (position - index) * (scatter._STEP_TABLE[index + 1] - below)


def polygon_span(apothem, dy, normals, limit):
    """Integer dx range of row dy inside {p : p . n <= apothem for every edge normal n}; (1, 0) if empty."""
    if apothem <= 0.0:
        return 1, 0
    low, high = -limit, limit
    for normal_x, normal_y in normals:
        bound = apothem - dy * normal_y
        if normal_x > 1e-12:
            high = min(high, bound / normal_x)
        elif normal_x < -1e-12:
            low = max(low, bound / normal_x)
        elif bound < 0.0:
            return 1, 0
    if low > high:
        return 1, 0
    return math.ceil(low), math.floor(high)


def restated_render(image, defocus, gamma, aperture):
    """Alg. 2 + Alg. 3 source by source, pixel by pixel, in plain Python floats (IEEE doubles):
    C / W in linear light (float64), S^d (float32), lit by its own light alone."""
    height, width = defocus.shape
    linear = to_linear(image, gamma)
    radius = np.abs(defocus).astype(np.float64)
    row_reach = np.where(radius.max(axis=1) > 0.0,
                         np.minimum(radius.max(axis=1) + TAIL_MARGIN, height - 1.0), 0.0).astype(np.int64)
    half = math.ceil(min(float(radius.max()) + TAIL_MARGIN, max(height, width)))
    half_x = min(half, width - 1)
    blades, rotation = aperture.blades, float(aperture.rotation)
    normals = [(math.cos(-rotation + math.pi * (2 * edge + 1) / blades),
                math.sin(-rotation + math.pi * (2 * edge + 1) / blades)) for edge in range(blades)]
    inscribed = math.cos(math.pi / blades) if blades else 1.0
    sums = np.zeros((height, width, 4))
    core = np.zeros((height, width + 1, 4))   # difference arrays of the core spans
    lit = np.zeros((height, width + 1), np.int64)
    band_lit = np.zeros((height, width), np.int64)
    dilated = defocus.astype(np.float64)

    def add(array, y, x, scale, light):
        for channel in range(4):
            array[y, x, channel] = array[y, x, channel] + scale * light[channel]

    for source_y in range(height):
        for source_x in range(width):
            r = float(radius[source_y, source_x])
            norm = 1.0 / (r * r + scatter.NORM_EPSILON)
            light = [norm] + [norm * float(value) for value in linear[source_y, source_x]]
            value = float(defocus[source_y, source_x])
            if r == 0.0:
                add(sums, source_y, source_x, 0.5, light)
                continue
            outer = r + TAIL_MARGIN
            for dy in range(int(row_reach[source_y]) + 1):
                if dy * dy > outer * outer:
                    break
                for y, signed_dy in {(source_y + dy, dy), (source_y - dy, -dy)}:
                    if not 0 <= y < height:
                        continue
                    if blades == 0:
                        outer_last = int(min(math.sqrt(outer * outer - dy * dy), width))
                        core_last, inner = -1, r - CORE_MARGIN
                        if inner > 0.0 and dy * dy <= inner * inner:
                            core_last = int(min(math.sqrt(inner * inner - dy * dy), width))
                        start = core_last + 1
                        band = [dx for dx in range(start, outer_last + 1)
                                if r - math.sqrt(dx * dx + dy * dy) > -TAIL_MARGIN]
                        covered = max([dx for dx in range(width + 1) if math.sqrt(dx * dx + dy * dy) < r],
                                      default=-1)
                        if core_last >= 0 and max(source_x - core_last, 0) <= min(source_x + core_last, width - 1):
                            add(core, y, max(source_x - core_last, 0), 1.0, light)
                            add(core, y, min(source_x + core_last, width - 1) + 1, -1.0, light)
                        for x in range(max(source_x - covered, 0), min(source_x + covered, width - 1) + 1):
                            dilated[y, x] = max(dilated[y, x], value)
                        reach = start + len(band)   # it lights |dx| < reach: core and band
                        lo, hi = max(source_x - reach + 1, 0), min(source_x + reach - 1, width - 1)
                        if lo <= hi:
                            lit[y, lo] += 1
                            lit[y, hi + 1] -= 1
                        for dx in band:
                            for x in {source_x - dx, source_x + dx}:
                                if 0 <= x < width:
                                    add(sums, y, x, soft_step(r - math.sqrt(dx * dx + dy * dy)), light)
                        continue
                    outer_first, outer_last = polygon_span(r * inscribed + TAIL_MARGIN, signed_dy, normals,
                                                           width + 1.0)
                    core_first, core_last = polygon_span(r * inscribed - CORE_MARGIN, signed_dy, normals,
                                                         width + 1.0)
                    core_lo, core_hi = max(source_x + core_first, 0), min(source_x + core_last, width - 1)
                    if max(source_x + outer_first, 0) > min(source_x + outer_last, width - 1):
                        continue
                    if core_first <= core_last and core_lo <= core_hi:
                        add(core, y, core_lo, 1.0, light)
                        add(core, y, core_hi + 1, -1.0, light)
                        lit[y, core_lo] += 1
                        lit[y, core_hi + 1] -= 1
                        dilated[y, core_lo:core_hi + 1] = np.maximum(dilated[y, core_lo:core_hi + 1], value)
                    for x in range(max(source_x + outer_first, 0), min(source_x + outer_last, width - 1) + 1):
                        dx = x - source_x
                        if core_first <= dx <= core_last or abs(dx) > half_x:
                            continue
                        distance = math.sqrt(dx * dx + dy * dy)
                        reach = r * polygon_radius_factor(float(dx), float(signed_dy), blades, rotation)
                        if reach - distance > -TAIL_MARGIN:
                            add(sums, y, x, soft_step(reach - distance), light)
                            band_lit[y, x] += 1
                            if distance < reach:
                                dilated[y, x] = max(dilated[y, x], value)
    bokeh_linear = np.empty(image.shape)
    alone = np.empty(defocus.shape, bool)
    for y in range(height):
        running = np.zeros(4)
        count = 0
        for x in range(width):
            running += core[y, x]
            count += lit[y, x]
            weight = sums[y, x, 0] + running[0]
            bokeh_linear[y, x] = (sums[y, x, 1:] + running[1:]) / weight
            alone[y, x] = count + band_lit[y, x] == (1 if radius[y, x] > 0.0 else 0)
    return bokeh_linear, dilated.astype(np.float32), alone


def layered_scene(seed, height, width, max_radius):
    """Random colour under a defocus map of a few constant runs (fronto-parallel layers), some
    in exact focus, with single pixels of other radii between them: runs of equal radii and
    their ends along every source row."""
    rng = np.random.default_rng(seed)
    image = (rng.random((height, width, 3)) * 2.0).astype(np.float32)
    levels = np.array([0.0, 0.6, -2.5, 3.0, -max_radius], np.float32)
    defocus = levels[(np.arange(width)[None, :] // 5 + np.arange(height)[:, None] // 7) % levels.size]
    holes = rng.random((height, width)) < 0.05
    defocus[holes] = rng.uniform(-max_radius, max_radius, holes.sum())
    return image, defocus


def random_scene(seed, height, width, max_radius):
    rng = np.random.default_rng(seed)
    image = (rng.random((height, width, 3)) * 2.0).astype(np.float32)
    defocus = rng.uniform(-max_radius, max_radius, (height, width)).astype(np.float32)
    defocus[rng.random((height, width)) < 0.2] = 0.0
    return image, defocus


# 41 rows and radii <= 6 px: a ring of 2 * 10 + 1 = 21 rows, so every slot serves two rows.
SCENES = [("random", random_scene(1, 41, 19, 6.0)), ("layered", layered_scene(2, 41, 23, 6.0)),
          ("wide radius", random_scene(3, 12, 9, 14.0))]
APERTURES = [Aperture(), Aperture(blades=6, rotation=0.3)]


def assert_same(result, expected):
    for got, want in zip(result, expected):
        assert got.dtype == want.dtype and np.array_equal(got, want)


@pytest.mark.parametrize("aperture", APERTURES, ids=["circle", "hexagon"])
@pytest.mark.parametrize("name, scene", SCENES, ids=[name for name, _ in SCENES])
def test_sweep_equals_plain_restatement_bit_for_bit(name, scene, aperture):
    # In float64: a float32 result would hide a change in the sums' rounding (the order of the
    # terms) or a lost term from the far tail (1e-11 of the peak).
    image, defocus = scene
    expected = restated_render(image, defocus, 2.2, aperture)
    assert_same(scatter.scatter_linear(image, defocus, 2.2, aperture, np.float64), expected)
    # scatter_render's result is that blend, rounded to float32, in display space.
    bokeh, dilated = scatter_render(image, defocus, 2.2, aperture)
    assert np.array_equal(bokeh, np.where(expected[2][..., None], image,
                                          to_display(expected[0].astype(np.float32), 2.2)))
    assert np.array_equal(dilated, expected[1])


@pytest.mark.parametrize("aperture", APERTURES, ids=["circle", "hexagon"])
def test_blocks_and_rings_equal_plain_restatement(aperture, monkeypatch):
    # Blocks of 4 rows (rings as small as the block) and of 30 (a ring of 21 rows inside).
    image, defocus = SCENES[1][1]
    expected = restated_render(image, defocus, 2.2, aperture)
    for rows in (4, 30):
        monkeypatch.setattr(scatter, "BLOCK_BYTES", rows * 23 * scatter.block_bytes_per_pixel(23))
        assert_same(scatter.scatter_linear(image, defocus, 2.2, aperture, np.float64), expected)
