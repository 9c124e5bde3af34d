"""Small scene builders and output checks shared by the test modules (``from conftest import ...``)."""
from typing import NamedTuple

import numpy as np

from datagen.dataset.targets import ARNET_MAX_BLUR, arnet_targets, iunet_targets
from renderers.color import to_display
from renderers.composite import Composite, composite_all_in_focus
from renderers.error_map import target_error_map
from renderers.raytrace import RayBudget, RenderResult, render
from renderers.scatter import scatter_render
from renderers.scene import Layer

#: Enough rays for finite, in-range checks on tiny images; not for accuracy.
LOW_BUDGET = RayBudget(quality=0.05, seed=3)


def constant_layer(h, w, colour, alpha=1.0, offset=(0, 0), plane=(0.0, 0.0, 0.2)):
    """An (h, w) layer of one straight colour at coverage ``alpha``, stored premultiplied."""
    rgba = np.zeros((h, w, 4), np.float32)
    rgba[..., :3] = np.asarray(colour, np.float32) * alpha
    rgba[..., 3] = alpha
    return Layer(rgba, offset, plane)


def background(size, colour, depth, margin):
    """An opaque fronto-parallel layer covering a ``size`` square frame plus ``margin`` on every side."""
    return constant_layer(size + 2 * margin, size + 2 * margin, colour, 1.0, (-margin, -margin),
                          (0.0, 0.0, depth))


class Outputs(NamedTuple):
    """Everything the build derives from one (scene, lens)."""

    traced: RenderResult
    composite: Composite
    defocus: np.ndarray
    classical: np.ndarray
    dilated: np.ndarray
    error: np.ndarray


def assert_every_output_finite_and_in_range(scene, lens, budget=LOW_BUDGET) -> Outputs:
    """Ray trace, Alg. 2/3 and Alg. 1 as the build runs them, and the ARNet/IUNet pyramids;
    check every output is finite and every map lies in its documented range."""
    traced = render(scene, lens, budget)
    composite = composite_all_in_focus(scene)
    defocus = lens.signed_defocus(composite.disparity).astype(np.float32)
    classical, dilated = scatter_render(to_display(composite.linear, lens.gamma), defocus, lens.gamma,
                                        lens.aperture)
    error = target_error_map(composite.disparity, defocus)
    for name, array in (("ray traced", traced.linear), ("noise", traced.error_estimate),
                        ("classical", classical), ("dilated", dilated), ("error map", error)):
        assert np.isfinite(array).all(), name
    assert traced.linear.min() >= 0.0 and classical.min() >= 0.0 and traced.error_estimate.min() >= 0.0
    assert 0.0 <= traced.alpha.min() and traced.alpha.max() <= 1.0 + 1e-6
    assert 0.0 <= error.min() and error.max() <= 1.0
    assert np.all(dilated >= defocus)
    for name in ("alpha", "disparity", "coverage"):
        values = getattr(composite, name)
        assert 0.0 <= values.min() and values.max() <= 1.0, name
    image, bokeh = to_display(composite.linear, lens.gamma), to_display(traced.linear, lens.gamma)
    arnet = arnet_targets(image, bokeh, defocus, error, lens.gamma)
    steps = iunet_targets(image, bokeh, defocus, dilated, lens.gamma)
    for target in [arnet, *steps]:
        for name, value in target.items():
            assert np.isfinite(value).all(), name
    assert np.abs(arnet["defocus"]).max() <= ARNET_MAX_BLUR * (1 + 1e-5)
    assert 0.0 <= arnet["error_map"].min() and arnet["error_map"].max() <= 1.0 + 1e-6
    for step in steps:
        assert 0.0 <= step["fusion_mask"].min() and step["fusion_mask"].max() <= 1.0 + 1e-6
    return Outputs(traced, composite, defocus, classical, dilated, error)


#: A tiny dataset whose variants mix s = 1 (K = 5) and s > 4 (K = 90, d_f = 0): ARNet levels
#: from full size down to under a quarter, IUNet pyramids of three steps. Seconds to build.
MIXED_BLUR = ["variants=2", "scene.n_foregrounds=2", 'lens.K={dist="grid", low=5.0, high=90.0, count=2}',
              "lens.K_max=90.0", "lens.focus_disparity=0.0", 'lens.focus_range="absolute"',
              "render.quality=0.01", "corruption.count=2"]


def build_dataset(out, overrides, scenes, size, seed=1, recipe="default"):
    """Build ``scenes`` scenes of ``recipe`` with ``overrides`` at ``size`` px into ``out``; return ``out``."""
    from datagen.pipeline.local import build_local
    from datagen.pipeline.recipe import load_recipe
    from datagen.pipeline.scene_job import BuildJob

    job = BuildJob(str(out), load_recipe(recipe, overrides, size=size), seed=seed)
    assert not build_local(job, scenes, workers=1, progress=False).failures
    return out


def items_under_one_seed(first, second, seeds):
    """Yield (first[i], second[i]) for every item i and seed, both drawn after ``torch.manual_seed``
    of that seed, so the two datasets draw the same crop, step and corruption decisions."""
    import torch

    for i in range(len(first)):
        for seed in seeds:
            torch.manual_seed(seed)
            a = first[i]
            torch.manual_seed(seed)
            yield a, second[i]


def render_on_one_thread(scene, lens, budget, tile_size):
    """``render`` with numba limited to one thread (restored after): for the determinism tests."""
    import numba

    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        return render(scene, lens, budget, tile_size=tile_size)
    finally:
        numba.set_num_threads(threads)
