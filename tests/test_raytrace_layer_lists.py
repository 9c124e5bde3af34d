"""The kernel's per-pixel layer lists (``kernel._visible_layers``): dropping fronto-parallel layers
that are clear under a pixel's whole footprint and stopping at one that is opaque there must give
the sums of the full lists bit for bit, with fewer layer visits."""
import numpy as np
import pytest

from renderers.raytrace import RayBudget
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
    visited = np.zeros((scene.height, scene.width), np.int64)
    trace_tiles(scene.width, scene.height, tile_size, done, total, work.reach, work.tile_start, work.tile_layers,
                layers.texels, layers.start, layers.grid, layers.plane, float(lens.K), float(lens.focus_disparity),
                int(lens.aperture.blades), work.corners, int(budget.seed), work.control, work.sole, exact,
                layers.blocks, layers.block_start, coverage, sums, visited)
    return sums, int(visited.sum())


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
