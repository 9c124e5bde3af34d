"""The layered scene model: validation at the boundary, and the in-focus composite."""
import numpy as np
import pytest

from renderers import Aperture, InvalidInput, Layer, Lens, Scene
from renderers.aperture import (aperture_area, aperture_corners, aperture_mask, polygon_radius_factor,
                                sample_aperture, sample_aperture_trigonometric)
from renderers.composite import composite_all_in_focus


def opaque(h, w, value=0.5, offset=(0, 0), plane=(0.0, 0.0, 0.2), name=""):
    rgba = np.zeros((h, w, 4), np.float32)
    rgba[..., :3] = value
    rgba[..., 3] = 1.0
    return Layer(rgba, offset, plane, name)


def test_layer_rejects_bad_alpha_nan_and_unpremultiplied():
    rgba = np.zeros((2, 2, 4), np.float32)
    rgba[0, 0, 3] = 1.5
    with pytest.raises(InvalidInput, match="alpha outside"):
        Layer(rgba)
    rgba[0, 0, 3] = np.nan
    with pytest.raises(InvalidInput, match="NaN"):
        Layer(rgba)
    rgba[0, 0, 3] = 0.0
    rgba[0, 0, 0] = 0.3
    with pytest.raises(InvalidInput, match="premultiplied"):
        Layer(rgba)


def test_layer_rejects_disparity_outside_unit_range():
    with pytest.raises(InvalidInput, match=r"\[0, 1\]"):
        opaque(4, 4, plane=(0.0, 0.0, -0.1))
    with pytest.raises(InvalidInput, match=r"\[0, 1\]"):
        opaque(4, 100, plane=(0.02, 0.0, 0.5))  # 0.5 + 0.02 * 100 > 1


def test_scene_rejects_interpenetrating_layers_and_accepts_touching():
    back = opaque(8, 8, plane=(0.01, 0.0, 0.3))  # 0.3 .. 0.38 over the grid
    with pytest.raises(InvalidInput, match="interpenetrate"):
        Scene(8, 8, (opaque(4, 4, offset=(4, 0), plane=(0, 0, 0.35)), back))
    Scene(8, 8, (opaque(4, 4, offset=(4, 0), plane=(0, 0, 0.38)), back))


def test_lens_validation_messages():
    with pytest.raises(InvalidInput, match="negative"):
        Lens(K=-1, focus_disparity=0.5)
    with pytest.raises(InvalidInput, match="gamma"):
        Lens(K=1, focus_disparity=0.5, gamma=0)
    with pytest.raises(InvalidInput, match=r"\[0, 1\]"):
        Lens(K=1, focus_disparity=1.5)
    with pytest.raises(InvalidInput, match="blades"):
        Aperture(blades=2)


def test_degenerate_plane_slope_is_refused_for_the_lens():
    scene = Scene(64, 64, (opaque(64, 64, plane=(0.01, 0.0, 0.0)),))
    scene.validate_for(Lens(K=50, focus_disparity=0.5))
    with pytest.raises(InvalidInput, match="degenerates"):
        scene.validate_for(Lens(K=95, focus_disparity=0.5))


def test_composite_is_front_to_back_over_with_layer_ids():
    half = np.zeros((4, 4, 4), np.float32)
    half[..., 3] = 0.5
    half[..., 0] = 0.5 * 2.0  # premultiplied red of linear value 2 (HDR)
    front = Layer(half, (2, 0), (0, 0, 0.9), "front")
    back = opaque(6, 8, value=1.0, offset=(-1, -1), plane=(0, 0, 0.1), name="back")
    comp = composite_all_in_focus(Scene(6, 4, (front, back)))
    np.testing.assert_allclose(comp.linear[0, 3], [1.0 + 0.5, 0.5, 0.5])
    np.testing.assert_allclose(comp.linear[0, 0], [1.0, 1.0, 1.0])
    assert comp.layer_id[0, 0] == 1 and comp.layer_id[0, 3] in (0, 1)
    np.testing.assert_allclose(comp.alpha, 1.0)
    assert comp.disparity[0, 0] == np.float32(0.1)


def test_eq33_factor_vertex_edge_and_circle():
    assert polygon_radius_factor(1.0, 0.0, 0, 0.3) == 1.0
    assert polygon_radius_factor(1.0, 0.0, 6, 0.0) == pytest.approx(1.0)
    assert polygon_radius_factor(np.cos(np.pi / 6), np.sin(np.pi / 6), 6, 0.0) == pytest.approx(np.cos(np.pi / 6))
    # A vertex sits at angle -rotation.
    assert polygon_radius_factor(np.cos(-0.4), np.sin(-0.4), 5, 0.4) == pytest.approx(1.0)


@pytest.mark.parametrize("blades,rotation", [(0, 0.0), (6, 0.2), (5, 1.0)])
def test_aperture_samples_are_uniform_inside_the_shape(blades, rotation):
    rng = np.random.default_rng(0)
    corners = aperture_corners(blades, rotation)
    uniform = rng.random((4000, 2))
    points = np.array([sample_aperture(a, b, blades, corners) for a, b in uniform])
    # The corner table and the polynomial sin/cos give the trigonometric map's points.
    direct = np.array([sample_aperture_trigonometric(a, b, blades, rotation) for a, b in uniform])
    np.testing.assert_allclose(points, direct, rtol=0, atol=1e-10)
    radius = np.hypot(points[:, 0], points[:, 1])
    limit = np.array([polygon_radius_factor(x, y, blades, rotation) for x, y in points])
    assert np.all(radius <= limit + 1e-9)
    # Uniform density: the fraction inside half the scale is a quarter.
    assert np.mean(radius <= 0.5 * limit) == pytest.approx(0.25, abs=0.03)
    mask = aperture_mask(200.0, blades, rotation)
    assert mask.sum() / 200.0**2 == pytest.approx(aperture_area(blades), rel=0.01)
