"""The kernel's per-pixel layer lists (``kernel._visible_layers``): dropping fronto-parallel layers
that are clear under a pixel's whole footprint and stopping at one that is opaque there must give
the sums of the full lists bit for bit, with fewer layer visits; and the verdicts a tile takes once
for all its pixels (``kernel._tile_verdicts``) must give every pixel the list its own tests give."""
import math

import numba
import numpy as np
import pytest

from renderers.raytrace import RayBudget, kernel
from renderers.raytrace.kernel import SPLITS, trace_tiles
from renderers.raytrace.layers import coverage_tables, pack_layers
from renderers.raytrace.planner import plan_work
from renderers.scene import Aperture, Layer, Lens, Scene


def _scene(size: int = 64, seed: int = 3) -> Scene:
    """An opaque textured disc (its grid's corners are clear), a half-transparent ring, and a
    tilted textured background, all reaching most of the frame."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:40, :40]
    radius = np.hypot(yy - 19.5, xx - 19.5)
    disc = np.zeros((40, 40, 4), np.float32)
    disc[..., 3] = radius <= 19.0
    disc[..., :3] = rng.random((40, 40, 3)) * disc[..., 3:]
    ring = np.zeros((30, 30, 4), np.float32)
    ring[..., 3] = np.where(np.abs(np.hypot(*np.mgrid[:30, :30] - 14.5) - 12.0) < 2.0, 0.5, 0.0)
    ring[..., 1] = ring[..., 3] * 1.5
    back = np.ones((size + 40, size + 40, 4), np.float32)
    back[..., :3] = rng.random((size + 40, size + 40, 3)) ** 2 * 3.0
    return Scene(size, size, (Layer(ring, (30, 2), (0.0, 0.0, 0.9)), Layer(disc, (8, 14), (0.0, 0.0, 0.7)),
                              Layer(back, (-20, -20), (0.002, -0.0015, 0.3))))


def _trace(scene, lens, layers, exact, coverage, rays=24, tile_size=8):
    """Plan with the layers' own tables (the planner reads them too), trace with ``coverage``."""
    budget = RayBudget(quality=1.0, seed=11, exact=exact)
    _, work = plan_work(scene.width, scene.height, layers, lens, budget, tile_size)
    done = np.zeros((scene.height, scene.width), np.int64)
    total = np.where(work.samples > 0, rays, 0).astype(np.int64)
    sums = np.zeros((scene.height, scene.width, SPLITS, 4))
    control_sums = np.zeros_like(sums)
    visited = np.zeros((scene.height, scene.width), np.int64)
    control = work.layer_control
    trace_tiles(scene.width, scene.height, tile_size, done, total, work.reach, work.tile_start, work.tile_layers,
                layers.texels, layers.start, layers.grid, layers.plane, float(lens.K), float(lens.focus_disparity),
                int(lens.aperture.blades), work.corners, int(budget.seed), work.control, work.sole, exact,
                layers.blocks, layers.block_start, coverage, control.start, control.layer, control.defocus,
                control.weight, control.behind, sums, control_sums, visited)
    return np.concatenate([sums, control_sums], axis=3), int(visited.sum())


@pytest.mark.parametrize("exact", [True, False], ids=["film integral", "plain"])
@pytest.mark.parametrize("aperture", [Aperture(), Aperture(6, 0.3)], ids=["circle", "6-blade"])
def test_narrowed_layer_lists_give_the_full_lists_sums_bit_for_bit(aperture, exact):
    scene = _scene()
    lens = Lens(K=14.0, focus_disparity=0.6, gamma=2.2, aperture=aperture)
    layers = pack_layers(scene)
    # Tables of a texture whose every texel is half transparent: no layer is ever clear or opaque
    # under a footprint, so every pixel keeps its full list.
    translucent = layers.texels.copy()
    translucent[:-1, 3] = 0.5
    full = coverage_tables(translucent, layers.start, layers.grid, layers.block_start, len(layers.blocks))
    narrowed, narrowed_visits = _trace(scene, lens, layers, exact, layers.coverage)
    reference, reference_visits = _trace(scene, lens, layers, exact, full)
    assert np.array_equal(narrowed, reference)
    assert narrowed_visits < reference_visits


def test_coverage_tables_count_every_texel_rectangle():
    scene = _scene()
    layers = pack_layers(scene)
    rng = np.random.default_rng(0)
    for k in range(layers.count):
        x0, y0, w, h = layers.grid[k]
        alpha = layers.texels[layers.start[k]:layers.start[k] + w * h, 3].reshape(h, w)
        table = layers.coverage[layers.block_start[k]:layers.block_start[k] + (w + 1) * (h + 1)].reshape(h + 1, w + 1, 2)
        for _ in range(20):
            r0, c0 = rng.integers(0, h), rng.integers(0, w)
            r1, c1 = rng.integers(r0, h) + 1, rng.integers(c0, w) + 1
            counts = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
            window = alpha[r0:r1, c0:c1]
            assert counts[0] == np.count_nonzero(window != 0.0)
            assert counts[1] == np.count_nonzero(window != 1.0)


@numba.njit
def _kernel_lists(width, height, tile_size, reach, tile_start, tile_layers, texels, grid, plane, K, focus, coverage,
                  block_start, lists, counts, verdicts_seen):
    """Every pixel's list as ``trace_tiles`` builds it: the tile's verdicts, then ``_visible_layers``."""
    tiles_x = (width + tile_size - 1) // tile_size
    spread, shrink = np.empty(len(plane)), np.empty(len(plane))
    kernel._culling_slopes(K, plane, spread, shrink)
    for tile in range(tiles_x * ((height + tile_size - 1) // tile_size)):
        first, last = tile_start[tile], tile_start[tile + 1]
        verdicts = np.empty(max(last - first, 1), np.int64)
        pixel_layers = np.empty(max(last - first, 1), np.int64)
        row0, col0 = (tile // tiles_x) * tile_size, (tile % tiles_x) * tile_size
        row1, col1 = min(row0 + tile_size, height), min(col0 + tile_size, width)
        kernel._tile_verdicts(row0, col0, row1 - 1, col1 - 1, first, last, tile_layers, grid, plane, spread, shrink,
                              K, focus, coverage, block_start, verdicts)
        for index in range(last - first):
            verdicts_seen[verdicts[index]] += 1
        for row in range(row0, row1):
            for col in range(col0, col1):
                count = kernel._visible_layers(row, col, first, last, tile_layers, verdicts, reach, grid, plane,
                                               spread, shrink, K, focus, coverage, block_start, pixel_layers)
                counts[row, col] = count
                lists[row, col, :count] = pixel_layers[:count]


@numba.njit
def _restated_lists(width, height, tile_size, reach, tile_start, tile_layers, texels, start, grid, plane, K, focus,
                    lists, counts):
    """Every pixel's list by the rule alone: each layer of its tile whose reach holds it, tested on its
    own texel rectangle (alphas counted texel by texel), dropped if fronto-parallel and clear there,
    the last if opaque there and inside the grid."""
    tiles_x = (width + tile_size - 1) // tile_size
    for row in range(height):
        for col in range(width):
            tile = (row // tile_size) * tiles_x + col // tile_size
            count = 0
            for index in range(tile_start[tile], tile_start[tile + 1]):
                layer = tile_layers[index]
                if not (reach[layer, 0] <= col < reach[layer, 2] and reach[layer, 1] <= row < reach[layer, 3]):
                    continue
                a, b = plane[layer, 0], plane[layer, 1]
                lean = K * math.sqrt(a * a + b * b)
                centre = K * (a * (col + 0.5) + b * (row + 0.5) + plane[layer, 2] - focus)
                radius = (abs(centre) + lean * math.sqrt(0.5)) / (1.0 - lean) * (1.0 + 1e-6) + 1e-6
                x0, y0, w, h = grid[layer, 0], grid[layer, 1], grid[layer, 2], grid[layer, 3]
                c0, c1 = int(math.floor(col - radius)) - x0, int(math.floor(col + 1 + radius)) - x0
                r0, r1 = int(math.floor(row - radius)) - y0, int(math.floor(row + 1 + radius)) - y0
                covered = translucent = 0
                for r in range(max(r0, 0), min(r1, h - 1) + 1):
                    for c in range(max(c0, 0), min(c1, w - 1) + 1):
                        alpha = texels[start[layer] + r * w + c, 3]
                        covered += alpha != 0.0
                        translucent += alpha != 1.0
                if covered == 0 and a == 0.0 and b == 0.0:
                    continue
                lists[row, col, count] = layer
                count += 1
                if c0 >= 0 and r0 >= 0 and c1 < w and r1 < h and translucent == 0:
                    break
            counts[row, col] = count


@pytest.mark.parametrize("K, tile_size", [(3.0, 4), (8.0, 8), (14.0, 6)])
def test_tile_verdicts_give_every_pixel_the_list_of_its_own_tests(K, tile_size):
    scene = _scene(96)
    lens = Lens(K=K, focus_disparity=0.6, gamma=2.2)
    layers = pack_layers(scene)
    _, work = plan_work(scene.width, scene.height, layers, lens, RayBudget(quality=1.0, seed=5), tile_size)
    shape = (scene.height, scene.width)
    lists, counts = np.full(shape + (layers.count,), -1, np.int64), np.zeros(shape, np.int64)
    restated, restated_counts = lists.copy(), counts.copy()
    seen = np.zeros(3, np.int64)
    args = (scene.width, scene.height, tile_size, work.reach, work.tile_start, work.tile_layers, layers.texels)
    _kernel_lists(*args, layers.grid, layers.plane, float(lens.K), float(lens.focus_disparity), layers.coverage,
                  layers.block_start, lists, counts, seen)
    _restated_lists(*args, layers.start, layers.grid, layers.plane, float(lens.K), float(lens.focus_disparity),
                    restated, restated_counts)
    assert np.array_equal(counts, restated_counts)
    assert np.array_equal(lists, restated)
    # Every verdict occurs: tiles where the disc is decided clear or opaque once, and tiles tested per pixel.
    assert seen[kernel._TILE_CLEAR] > 0 and seen[kernel._TILE_OPAQUE] > 0 and seen[kernel._PER_PIXEL] > 0
