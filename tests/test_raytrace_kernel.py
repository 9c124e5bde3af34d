"""The kernel's plain rays (``RayBudget(exact=False)``) against a restatement in the straightforward
order: every layer of the scene indexed by layer (``layers.hit_point``, ``layers.texel_at``), each
ray's sample drawn when the ray needs it. The kernel copies each pixel's layers into slot tables with
the defocus multiplied out and draws samples one ray ahead (``kernel`` module doc); the sums must be
the restatement's bit for bit, over two rounds (the second resumes each pixel's sample sequence)."""
import math

import numba
import numpy as np
import pytest

from renderers.aperture import sample_aperture
from renderers.raytrace import RayBudget
from renderers.raytrace.kernel import SPLITS, _aperture_box, trace_tiles
from renderers.raytrace.layers import hit_point, pack_layers, texel_at
from renderers.raytrace.planner import plan_work
from renderers.raytrace.sampling import advance, coordinate, scramble_seeds, seek
from renderers.scene import Aperture, Lens
from test_raytrace_layer_lists import _scene  # a ring, a disc and a tilted background


@numba.njit
def _ray(x, y, ux, uy, texels, start, grid, plane, K, focus):
    """One ray composited front to back through every layer: (r, g, b, coverage)."""
    transmittance = 1.0
    red = green = blue = 0.0
    for layer in range(len(start)):
        px, py = hit_point(x, y, ux, uy, K, focus, plane[layer, 0], plane[layer, 1], plane[layer, 2])
        texel = texel_at(px, py, layer, start, grid)
        if texel < 0:
            continue
        red += transmittance * texels[texel, 0]
        green += transmittance * texels[texel, 1]
        blue += transmittance * texels[texel, 2]
        transmittance *= 1.0 - texels[texel, 3]
        if transmittance == 0.0:
            break
    return red, green, blue, 1.0 - transmittance


@numba.njit
def _restated_sums(done, total, texels, start, grid, plane, K, focus, blades, corners, seed, sums):
    """Add rays ``done .. total`` of every pixel to ``sums``, split by split, ray by ray."""
    state = np.zeros(4, np.uint64)
    height, width = done.shape
    for row in range(height):
        for col in range(width):
            if total[row, col] <= done[row, col]:
                continue
            if total[row, col] == 1:  # the one exact ray: pixel centre, aperture centre, in every split
                ray = _ray(col + 0.5, row + 0.5, 0.0, 0.0, texels, start, grid, plane, K, focus)
                for split in range(SPLITS):
                    for channel in range(4):
                        sums[row, col, split, channel] += ray[channel]
                continue
            begin, end = done[row, col] // SPLITS, total[row, col] // SPLITS
            for split in range(SPLITS):
                seeds = scramble_seeds(seed, row, col, split)
                seek(begin, state)
                red = green = blue = cover = 0.0
                for n in range(begin, end):
                    if n > begin:
                        advance(n, state)
                    ux, uy = sample_aperture(coordinate(state, seeds, 0), coordinate(state, seeds, 1), blades,
                                             corners)
                    r, g, b, c = _ray(col + coordinate(state, seeds, 2), row + coordinate(state, seeds, 3), ux, uy,
                                      texels, start, grid, plane, K, focus)
                    red += r
                    green += g
                    blue += b
                    cover += c
                sums[row, col, split, 0] += red
                sums[row, col, split, 1] += green
                sums[row, col, split, 2] += blue
                sums[row, col, split, 3] += cover


@pytest.mark.parametrize("aperture", [Aperture(), Aperture(6, 0.3)], ids=["circle", "6-blade"])
def test_plain_rays_are_the_straightforward_restatement_bit_for_bit(aperture):
    scene = _scene()
    lens = Lens(K=14.0, focus_disparity=0.6, gamma=2.2, aperture=aperture)
    layers = pack_layers(scene)
    budget = RayBudget(quality=1.0, seed=23, exact=False)
    _, work = plan_work(scene.width, scene.height, layers, lens, budget, 8)
    shape = (scene.height, scene.width)
    sums, visited = np.zeros(shape + (SPLITS, 4)), np.zeros(shape, np.int64)
    restated = np.zeros(shape + (SPLITS, 4))
    done = np.zeros(shape, np.int64)
    control = work.layer_control  # exact=False: empty, as the plain reference traces
    assert control.pixels == 0
    # A pilot of 12 rays per pixel (the one centre ray in every fifth column), then 20 more.
    centre = np.arange(scene.width) % 5 == 0
    for rays in (12, 32):
        total = np.where(centre, 1, rays) * np.ones(shape, np.int64)
        trace_tiles(scene.width, scene.height, 8, done, total, work.reach, work.tile_start, work.tile_layers,
                    layers.texels, layers.start, layers.grid, layers.plane, float(lens.K),
                    float(lens.focus_disparity), int(lens.aperture.blades), work.corners, int(budget.seed),
                    work.control, work.sole, False, layers.blocks, layers.block_start, layers.coverage,
                    control.start, control.layer, control.defocus, control.weight, control.behind, sums,
                    np.zeros((1, 1, 1, 4)), visited)
        _restated_sums(done, total, layers.texels, layers.start, layers.grid, layers.plane, float(lens.K),
                       float(lens.focus_disparity), int(lens.aperture.blades), work.corners, int(budget.seed),
                       restated)
        done = total
    assert np.array_equal(sums, restated)


def test_aperture_box_only_skips_layers_that_every_film_point_misses():
    """Where ``_aperture_box`` lets a ray skip a fronto-parallel layer, the full tests agree: the
    centre hit's block lies outside the grid (a clear verdict in the film integral) and every film
    point of the pixel square meets no texel (plain compositing). Checked at u on and next to the
    box's bounds, where a bound computed without margin would round the wrong way, and at random u."""
    rng = np.random.default_rng(11)
    skipped = 0
    for _ in range(3000):
        centre = float(rng.integers(-20, 80)) + 0.5
        defocus = float(rng.choice([0.0, 1e-12, rng.uniform(-60, 60), rng.uniform(-2, 2)]))
        origin, extent = int(rng.integers(-10, 70)), int(rng.integers(0, 40))
        low, high = _aperture_box(centre, defocus, origin, extent)
        near = [low, high, np.nextafter(low, -np.inf), np.nextafter(high, np.inf)]
        for u in [v for v in near if abs(v) <= 1.0] + list(rng.uniform(-1, 1, 8)):
            if low <= u <= high:
                continue
            skipped += 1
            hit = centre + defocus * u
            assert not -1 <= math.floor(hit - 0.5) - origin < extent
            for offset in (0.0, 0.5, 1.0 - 2.0**-32):
                assert not 0 <= math.floor(centre - 0.5 + offset + defocus * u) - origin < extent
    assert skipped > 10000
