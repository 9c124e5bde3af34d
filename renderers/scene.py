"""The layered scene model that every renderer consumes.

Small plain structs, validated once, at construction. Renderers are pure
functions of (Scene, Lens, budget); everything they need is in these types,
and nothing here reads or writes files (``datagen.io.scene_file`` does).

Conventions (the full text is ``docs/conventions.md``):

* Image coordinates are continuous pixels: x to the right, y down, origin at
  the top-left corner of the frame. Pixel (row i, column j) is the square
  ``[j, j+1) x [i, i+1)``; its centre is ``(j + 0.5, i + 0.5)``. A rendered
  pixel is the mean over that square (a box pixel filter).
* Disparity is normalised to [0, 1], 1 = nearest.
* Signed defocus ``S = K * (d - d_f)`` in pixels of blur radius, positive in
  front of the focal plane (d > d_f). The blur radius is ``r = |S|``.
* Colour in layers is *linear*, premultiplied RGBA, and may exceed 1 (HDR
  highlights). ``display = linear ** (1 / gamma)`` and
  ``linear = display ** gamma`` (BokehMe's convention).
* A layer's texels are squares of constant colour (box reconstruction): texel
  (a, b) of a layer at integer offset (x0, y0) covers
  ``[x0 + b, x0 + b + 1) x [y0 + a, y0 + a + 1)``. Outside its grid a layer is
  fully transparent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from renderers.errors import InvalidInput

#: Largest allowed ``K * |grad d|`` of a plane layer. The thin-lens ray-plane
#: solve ``(I - K u g^T) p = ...`` has determinant ``1 - K g.u >= 1 - K|g|``;
#: beyond this bound the solve is ill-conditioned (and at 1 singular), so such
#: scenes are refused at validation instead of rendering NaN.
MAX_PLANE_SLOPE_BLUR = 0.9


@dataclass(frozen=True)
class Aperture:
    """Aperture shape on the unit lens disc.

    ``blades == 0`` is the circle. ``blades >= 3`` is the regular polygon of
    Eq. 33 inscribed in the unit circle (so K is its circumradius), with a
    vertex at image angle ``-rotation`` (radians; angles are measured with
    ``atan2(dy, dx)`` in image coordinates, y down). The shape is that of the
    bokeh ball of a point *behind* the focal plane; in the ray tracer a point
    in front of it shows the point-reflected shape, as in a real lens. Alg. 2
    (like BokehMe) uses the unreflected shape for every pixel.
    """

    blades: int = 0
    rotation: float = 0.0

    def __post_init__(self):
        if not isinstance(self.blades, (int, np.integer)) or isinstance(self.blades, bool):
            raise InvalidInput(f"aperture.blades must be an integer, got {self.blades!r}")
        if self.blades != 0 and self.blades < 3:
            raise InvalidInput(
                f"aperture.blades = {self.blades}: use 0 for a circle or >= 3 for a polygon")
        if not math.isfinite(self.rotation):
            raise InvalidInput(f"aperture.rotation must be finite, got {self.rotation!r}")

    @property
    def is_circle(self) -> bool:
        return self.blades == 0

    def to_dict(self) -> dict:
        return {"blades": int(self.blades), "rotation": float(self.rotation)}


@dataclass(frozen=True)
class Lens:
    """Thin lens in BokehMe's parametrisation.

    K: blur radius in pixels per unit of normalised disparity (>= 0). With
       disparity in [0, 1], K is the largest possible blur radius.
    focus_disparity: d_f in [0, 1], the disparity that is in focus.
    gamma: >= 1; linear = display ** gamma. It changes only the display
       transform of the ground truth, and the linearisation in Alg. 2.
    aperture: circle or n-blade polygon (Eq. 33).
    """

    K: float
    focus_disparity: float
    gamma: float = 2.2
    aperture: Aperture = field(default_factory=Aperture)

    def __post_init__(self):
        for name in ("K", "focus_disparity", "gamma"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
                raise InvalidInput(f"lens.{name} must be a finite number, got {value!r}")
        if self.K < 0:
            raise InvalidInput(f"lens.K = {self.K} is negative: K is a blur radius in pixels, use K >= 0")
        if not 0.0 <= self.focus_disparity <= 1.0:
            raise InvalidInput(
                f"lens.focus_disparity = {self.focus_disparity} is outside [0, 1]: "
                "disparity is normalised, choose d_f in [0, 1]")
        if self.gamma < 1.0:
            raise InvalidInput(f"lens.gamma = {self.gamma}: use gamma >= 1 (1 = no transfer)")
        if not isinstance(self.aperture, Aperture):
            raise InvalidInput("lens.aperture must be an Aperture")

    def signed_defocus(self, disparity):
        """S = K (d - d_f), pixels, positive in front of the focal plane."""
        return self.K * (np.asarray(disparity) - self.focus_disparity)

    def to_dict(self) -> dict:
        return {"K": float(self.K), "focus_disparity": float(self.focus_disparity),
                "gamma": float(self.gamma), "aperture": self.aperture.to_dict()}


@dataclass(frozen=True, eq=False)
class Layer:
    """One premultiplied linear RGBA layer with a planar disparity.

    rgba: float32 array (h, w, 4), premultiplied linear RGB and alpha in [0, 1],
        every RGB value finite, >= 0 and <= alpha * (any HDR scale) (no
        negative light). Texel (a, b) covers image pixels
        ``[x0 + b, x0 + b + 1) x [y0 + a, y0 + a + 1)``.
    offset: integer (x0, y0) of the grid's top-left corner in image pixels;
        negative values and grids larger than the frame let a layer extend
        past the frame by the largest blur.
    disparity_plane: (a, b, c) with ``d(x, y) = a x + b y + c`` in image pixel
        coordinates; ``a = b = 0`` is a fronto-parallel layer. The background
        of the Sec. 3 sampler is a tilted plane: 1/z is linear in image
        coordinates for any 3D plane, so this is a true 3D plane.
    name: free text kept for metadata (e.g. the asset family).
    """

    rgba: np.ndarray
    offset: tuple[int, int] = (0, 0)
    disparity_plane: tuple[float, float, float] = (0.0, 0.0, 0.5)
    name: str = ""

    def __post_init__(self):
        rgba = self.rgba
        label = f"layer {self.name!r}" if self.name else "layer"
        if not isinstance(rgba, np.ndarray) or rgba.ndim != 3 or rgba.shape[2] != 4:
            shape = getattr(rgba, "shape", None)
            raise InvalidInput(f"{label}: rgba must be an (h, w, 4) array, got shape {shape}")
        if rgba.shape[0] < 1 or rgba.shape[1] < 1:
            raise InvalidInput(f"{label}: rgba is empty, shape {rgba.shape}")
        if rgba.dtype != np.float32:
            object.__setattr__(self, "rgba", np.ascontiguousarray(rgba, dtype=np.float32))
            rgba = self.rgba
        if not np.all(np.isfinite(rgba)):
            raise InvalidInput(f"{label}: rgba holds NaN or infinite values")
        alpha = rgba[..., 3]
        if alpha.min() < 0.0 or alpha.max() > 1.0:
            raise InvalidInput(
                f"{label}: alpha outside [0, 1] (min {alpha.min():.4g}, max {alpha.max():.4g})")
        if rgba[..., :3].min() < 0.0:
            raise InvalidInput(f"{label}: negative colour; layers hold linear light >= 0")
        # Channel by channel: the same verdict as np.any(rgba[..., :3] > 0, axis=-1), whose
        # length-3 inner loops cost four times as much.
        lit = (rgba[..., 0] > 0.0) | (rgba[..., 1] > 0.0) | (rgba[..., 2] > 0.0)
        if np.any((alpha == 0.0) & lit):
            raise InvalidInput(
                f"{label}: colour where alpha = 0; colours must be premultiplied by alpha")
        x0, y0 = self.offset
        if int(x0) != x0 or int(y0) != y0:
            raise InvalidInput(f"{label}: offset {self.offset} must be integer pixels")
        object.__setattr__(self, "offset", (int(x0), int(y0)))
        plane = tuple(float(v) for v in self.disparity_plane)
        if len(plane) != 3 or not all(math.isfinite(v) for v in plane):
            raise InvalidInput(f"{label}: disparity_plane must be three finite numbers (a, b, c)")
        object.__setattr__(self, "disparity_plane", plane)
        lo, hi = self.disparity_range()
        if lo < 0.0 or hi > 1.0:
            raise InvalidInput(
                f"{label}: disparity spans [{lo:.4g}, {hi:.4g}] over the layer; "
                "normalised disparity must stay in [0, 1]")

    # -- geometry -------------------------------------------------------
    @property
    def height(self) -> int:
        return self.rgba.shape[0]

    @property
    def width(self) -> int:
        return self.rgba.shape[1]

    @property
    def bounds(self) -> tuple[int, int, int, int]:
        """(x_min, y_min, x_max, y_max) of the grid in image pixels (max exclusive)."""
        x0, y0 = self.offset
        return x0, y0, x0 + self.width, y0 + self.height

    @property
    def is_fronto_parallel(self) -> bool:
        return self.disparity_plane[0] == 0.0 and self.disparity_plane[1] == 0.0

    @property
    def slope(self) -> float:
        """|grad d| in 1/pixel."""
        return math.hypot(self.disparity_plane[0], self.disparity_plane[1])

    def disparity_at(self, x, y):
        a, b, c = self.disparity_plane
        return a * np.asarray(x, dtype=np.float64) + b * np.asarray(y, dtype=np.float64) + c

    def disparity_range(self, rect=None) -> tuple[float, float]:
        """Min and max disparity over a rectangle (default: the layer's grid).

        A plane's extremes over a rectangle sit at its corners.
        """
        d = self.disparity_at(*rect_corners(*(rect if rect is not None else self.bounds)))
        return float(d.min()), float(d.max())


@dataclass(frozen=True, eq=False)
class Scene:
    """An image size and its layers, ordered nearest first.

    Layers must not interpenetrate: wherever two layers' grids overlap, the
    nearer one (earlier in the list) has disparity >= the farther one's.
    Equality is allowed (touching or coplanar layers); the nearer layer is
    then composited in front.
    """

    width: int
    height: int
    layers: tuple[Layer, ...]

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise InvalidInput(f"scene.{name} = {value!r}: the image size must be an integer >= 1")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        layers = tuple(self.layers)
        if not all(isinstance(layer, Layer) for layer in layers):
            raise InvalidInput("scene.layers must all be Layer objects")
        object.__setattr__(self, "layers", layers)
        for near_index in range(len(layers)):
            for far_index in range(near_index + 1, len(layers)):
                _check_order(layers, near_index, far_index)

    def validate_for(self, lens: Lens) -> None:
        """Refuse scene/lens pairs the thin-lens tracer cannot solve stably."""
        for index, layer in enumerate(self.layers):
            blur_slope = lens.K * layer.slope
            if blur_slope > MAX_PLANE_SLOPE_BLUR:
                raise InvalidInput(
                    f"layer {index} ({layer.name or 'unnamed'}): K * |grad d| = {blur_slope:.3f} "
                    f"exceeds {MAX_PLANE_SLOPE_BLUR}; the ray-plane solve degenerates. "
                    "Reduce K or the plane's slope")

    def frame_padding(self) -> int | None:
        """Pixels by which the widest layer extends past every edge of the frame.

        Blur pulls in light from up to the blur radius outside the frame, so a
        lens whose ``max_blur_radius`` exceeds this darkens the border. None
        when no layer covers the whole frame (nothing was padded).
        """
        paddings = [min(-x0, -y0, x1 - self.width, y1 - self.height)
                    for x0, y0, x1, y1 in (layer.bounds for layer in self.layers)]
        padding = max(paddings, default=-1)
        return padding if padding >= 0 else None

    def max_blur_radius(self, lens: Lens) -> float:
        """Largest |S| over all layers' grids (pixels)."""
        radius = 0.0
        for layer in self.layers:
            lo, hi = layer.disparity_range()
            radius = max(radius, abs(lens.K * (lo - lens.focus_disparity)),
                         abs(lens.K * (hi - lens.focus_disparity)))
        return radius


def rect_corners(x0, y0, x1, y1) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ys) float64 of a rectangle's four corners: where a plane's extremes over it lie."""
    return np.array([x0, x1, x0, x1], np.float64), np.array([y0, y0, y1, y1], np.float64)


def grid_overlap(near: Layer, far: Layer) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) of the intersection of two layers' grids (max exclusive), or None if empty."""
    nx0, ny0, nx1, ny1 = near.bounds
    fx0, fy0, fx1, fy1 = far.bounds
    x0, y0, x1, y1 = max(nx0, fx0), max(ny0, fy0), min(nx1, fx1), min(ny1, fy1)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def _check_order(layers, near_index, far_index):
    near, far = layers[near_index], layers[far_index]
    rect = grid_overlap(near, far)
    if rect is None:
        return
    # d_near - d_far is linear, so its minimum over the overlap is at a corner.
    xs, ys = rect_corners(*rect)
    gap = near.disparity_at(xs, ys) - far.disparity_at(xs, ys)
    # Tolerance: plane coefficients round-trip through JSON as float64.
    if gap.min() < -1e-9:
        raise InvalidInput(
            f"layers {near_index} and {far_index} interpenetrate: layer {near_index} is listed "
            f"nearer but is {-gap.min():.4g} farther in disparity where they overlap. "
            "Order layers nearest first with non-crossing disparities")
