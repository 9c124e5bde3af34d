"""Independent reference: the layered scene exported to Mitsuba 3 and path traced.

``render_mitsuba(scene, lens, budget)`` builds a Mitsuba scene in memory (no
files) and renders it with Mitsuba's own ``thinlens`` camera, triangle
intersection and Monte Carlo integrator, so it shares no code with
``renderers.raytrace``. It answers the same question: the thin-lens image of
``docs/conventions.md`` (``p = x + K (d(p) - d_f) u``, pixels the mean over
their square, linear premultiplied light). Only circular apertures: Mitsuba's
thin lens samples a disc.

The mapping, derived
--------------------
World frame = image frame. World X points image-right, Y image-down, Z away
from the camera (a right-handed frame); the camera's pinhole sits at the
origin. Mitsuba's camera space has x to the image-*left* and y up, so the
sensor's ``to_world`` is ``look_at(origin=0, target=+Z, up=-Y)``, which sends
camera (x, y, z) to world (-x, -y, z).

Pinhole projection and pixel centres. With focal length f (pixels) and the
frame centre (c_x, c_y) = (W/2, H/2), a point (X, Y, Z) projects to
``x = c_x + f X / Z``, ``y = c_y + f Y / Z``. f is free: we take the largest
of W and the distance of any layer corner from the centre along x or y, so
that every surface point has |X|, |Y| <= Z (see "ray epsilon" below). The
horizontal field of view is ``2 atan(W / 2f)`` (``fov_axis = "x"``; square
pixels make f the same along y). Mitsuba's film maps film position (0, 0)
to the top-left corner of pixel (0, 0) and, with the ``box`` reconstruction
filter of radius 1/2, adds each sample only to the pixel whose square holds
it: pixel (i, j) is the mean over ``[j, j+1) x [i, i+1)``, centre
``(j + 0.5, i + 0.5)``, as ours.

Disparity and depth. ``Z = D0 / d`` with ``D0 = 1000``: disparity 1 (nearest)
is at Z = D0 and d -> 0 goes to infinity (d = 0 itself is refused). A layer's
plane ``d = a x + b y + c`` is then ``D0 / Z = a x + b y + c``; substituting the
projection and multiplying by Z gives ``a f X + b f Y + (a c_x + b c_y + c) Z
= D0``, a true 3D plane.

K and the aperture radius. A thin-lens ray leaves lens point L (on the plane
Z = 0) towards the point of the focal plane Z_f that the pinhole sees at film
point x, i.e. ``Z_f (x - c) / f``. At depth Z it is at
``L + (Z_f (x - c)/f - L) Z / Z_f``, which projects to
``x + f L (1/Z - 1/Z_f) = x + (f / D0) L (d - d_f)``. With ``L = R u``, u on
the unit disc, this is the convention's ``x + K (d - d_f) u`` exactly when
``R = K D0 / f`` (``aperture_radius``) and ``Z_f = D0 / d_f``
(``focus_distance``, always set: Mitsuba's default is far_clip). d_f = 0
(focus at infinity) uses d_f = 1e-7, an error of at most K * 1e-7 pixels.
Mitsuba's lens samples sit in camera space, mirrored relative to ours; the
disc is symmetric, so the distribution of u is the same.

Layers. Each layer becomes a triangle mesh with one quad (two triangles) per
texel that is not fully transparent; the quad's corners are the texel's
image corners back-projected onto the layer's plane. A projective map sends
lines to lines, so the surface points the pinhole sees inside a texel's
square are exactly that planar quad, for tilted planes too. (One quad per
layer would not do: a mesh's uv interpolation is affine on the 3D surface,
which for a tilted plane is not the projective map of image space; on the
first 8 sampled 128 px backgrounds of ``datagen verify mitsuba`` a
two-triangle quad puts texels 12 to 196 px from where they belong.) Each
quad's four vertices carry the texel centre as uv, so the ``nearest``
bitmap lookup returns that texel whatever the point in the quad. The mesh
is a one-sided ``area`` emitter facing the camera whose radiance is the
premultiplied RGB bitmap (linear, ``raw``), inside a ``mask`` BSDF whose
opacity is the alpha bitmap. Mitsuba adds a surface's emission whatever its
opacity and then passes the path through with probability ``1 - alpha``;
the nested BSDF is a black smooth conductor, so the other branch ends the
path and no light is sampled. The expected value is ``rgb + (1 - alpha) *
(what is behind)``: the premultiplied *over* of our composite. Every
pass-through is a bounce, so ``max_depth`` and ``rr_depth`` exceed the
number of layers (no Russian roulette).

Ray epsilon. A pass-through restarts the ray ``(1 + max|p|) * 8.9e-5``
beyond the surface (Mitsuba's ``RayEpsilon`` for float32); a layer closer
than that behind a semi-transparent texel would be skipped. With Z >= D0 =
1000 and |X|, |Y| <= Z this is a relative depth of at most 8.9e-5 (measured:
a layer 6e-5 behind vanishes, 1e-4 behind shows). Overlapping layers whose
relative depth gap is below ``MIN_RELATIVE_DEPTH_GAP`` = 2e-4 (as the Sec. 3
sampler's independent foreground disparities sometimes are) are therefore
pushed apart: the farther plane is scaled by ``s = min (1 - 2e-4) d_near /
d_far >= 1 - 2e-4`` over the overlap, which changes its blur radius by at
most ``K * 2e-4`` px per push (0.013 px at K = 64). The result says how many
layers were moved.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from renderers.errors import InvalidInput
from renderers.scene import Layer, Lens, Scene, grid_overlap, rect_corners

#: Depth scale: Z = DEPTH_SCALE / disparity (scene units); large, so the ray epsilon is relative.
DEPTH_SCALE = 1000.0
#: Focus disparity used for d_f = 0 (infinity), so that Z_f stays finite.
SMALLEST_FOCUS_DISPARITY = 1e-7
#: Overlapping layers are pushed apart to at least this relative depth gap (module doc).
MIN_RELATIVE_DEPTH_GAP = 2e-4
#: Samples traced per mi.render call, at most; more spp are split into passes to bound memory.
MAX_SAMPLES_PER_PASS = 1 << 22


@dataclass(frozen=True)
class MitsubaBudget:
    """Samples per pixel and the seed."""

    spp: int = 1024
    seed: int = 0

    def __post_init__(self):
        if not isinstance(self.spp, (int, np.integer)) or isinstance(self.spp, bool) or self.spp < 1:
            raise InvalidInput(f"MitsubaBudget.spp = {self.spp!r}: use a whole number of samples >= 1")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) \
                or not 0 <= self.seed < 2**32:
            raise InvalidInput(f"MitsubaBudget.seed = {self.seed!r}: use an integer in [0, 2**32)")


@dataclass(frozen=True, eq=False)
class MitsubaResult:
    """linear: (H, W, 3) float32 premultiplied linear RGB over black; the variant used;
    wall-clock seconds (export + render); layers_pushed: layers moved back by the ray-epsilon guard."""

    linear: np.ndarray
    variant: str
    seconds: float
    layers_pushed: int


@dataclass(frozen=True)
class ThinLensCamera:
    """The Mitsuba camera that reproduces a (scene, lens) pair; lengths in scene units."""

    width: int
    height: int
    focal_length_px: float
    aperture_radius: float
    focus_distance: float

    @classmethod
    def for_scene(cls, scene: Scene, lens: Lens) -> "ThinLensCamera":
        reach = max(max(abs(x0 - 0.5 * scene.width), abs(x1 - 0.5 * scene.width),
                        abs(y0 - 0.5 * scene.height), abs(y1 - 0.5 * scene.height))
                    for x0, y0, x1, y1 in (layer.bounds for layer in scene.layers))
        focal_length_px = float(max(scene.width, scene.height, reach))
        focus_disparity = max(lens.focus_disparity, SMALLEST_FOCUS_DISPARITY)
        return cls(width=scene.width, height=scene.height, focal_length_px=focal_length_px,
                   aperture_radius=lens.K * DEPTH_SCALE / focal_length_px,
                   focus_distance=DEPTH_SCALE / focus_disparity)

    @property
    def fov_x_degrees(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.focal_length_px)))

    def back_project(self, x, y, disparity) -> np.ndarray:
        """World points (..., 3) that the pinhole sees at image (x, y) with the given disparity."""
        depth = DEPTH_SCALE / np.asarray(disparity, dtype=np.float64)
        world_x = (np.asarray(x, dtype=np.float64) - 0.5 * self.width) * depth / self.focal_length_px
        world_y = (np.asarray(y, dtype=np.float64) - 0.5 * self.height) * depth / self.focal_length_px
        return np.stack(np.broadcast_arrays(world_x, world_y, depth), axis=-1)


def render_mitsuba(scene: Scene, lens: Lens, budget: MitsubaBudget, mi) -> MitsubaResult:
    """Path trace ``scene`` through ``lens`` with Mitsuba 3 (see the module doc for the mapping).

    ``mi`` is the mitsuba module with a variant set; the caller configures it
    (``datagen.verify.mitsuba_runtime.load_mitsuba`` finds a usable libLLVM),
    so this module reads no environment and touches no system folder.
    """
    check_exportable(scene, lens)
    variant = mi.variant()
    start = time.perf_counter()
    planes, layers_pushed = separated_planes(scene.layers)
    mitsuba_scene = mi.load_dict(scene_dict(mi, scene, lens, planes))
    passes = _split_samples(budget.spp, scene.width * scene.height)
    pass_seeds = np.random.SeedSequence(budget.seed).generate_state(len(passes), np.uint32)
    total = np.zeros((scene.height, scene.width, 3), np.float64)
    for pass_spp, pass_seed in zip(passes, pass_seeds):
        image = np.asarray(mi.render(mitsuba_scene, spp=int(pass_spp), seed=int(pass_seed)))
        total += pass_spp * image[..., :3]
    linear = (total / budget.spp).astype(np.float32)
    return MitsubaResult(linear=linear, variant=variant, seconds=time.perf_counter() - start,
                         layers_pushed=layers_pushed)


def check_exportable(scene: Scene, lens: Lens) -> None:
    """Refuse what the Mitsuba reference cannot reproduce, with the reason and the fix."""
    scene.validate_for(lens)
    if not lens.aperture.is_circle:
        raise InvalidInput(
            f"lens.aperture has {lens.aperture.blades} blades: Mitsuba's thinlens camera samples a "
            "disc only; verify polygonal apertures with another reference or use blades = 0")
    for index, layer in enumerate(scene.layers):
        low, _ = layer.disparity_range()
        if low <= 0.0:
            raise InvalidInput(
                f"layer {index} ({layer.name or 'unnamed'}) reaches disparity {low:.3g} (infinitely far) "
                "on its grid; the Mitsuba reference needs d > 0 there: crop the layer or raise its disparity")


def separated_planes(layers: tuple[Layer, ...]) -> tuple[list[tuple[float, float, float]], int]:
    """Disparity planes with overlapping layers at least MIN_RELATIVE_DEPTH_GAP apart, and how many moved.

    Nearest first, each layer's plane is scaled (moved back) just enough to
    clear every nearer layer it overlaps, as already moved. Planes are linear,
    so the ratio d_near / d_far is extreme at a corner of the overlap.
    """
    planes = [layer.disparity_plane for layer in layers]
    pushed = 0
    for far_index in range(1, len(layers)):
        scale = 1.0
        for near_index in range(far_index):
            overlap = grid_overlap(layers[near_index], layers[far_index])
            if overlap is not None:
                corners = rect_corners(*overlap)
                near_d = _plane_at(planes[near_index], *corners)
                far_d = _plane_at(planes[far_index], *corners)
                scale = min(scale, float(np.min((1.0 - MIN_RELATIVE_DEPTH_GAP) * near_d / far_d)))
        if scale < 1.0:
            planes[far_index] = tuple(scale * value for value in planes[far_index])
            pushed += 1
    return planes, pushed


def _plane_at(plane, x, y):
    a, b, c = plane
    return a * x + b * y + c


def _split_samples(spp: int, pixel_count: int) -> list[int]:
    """spp split into near-equal passes of at most MAX_SAMPLES_PER_PASS samples in all."""
    passes = min(spp, max(1, math.ceil(spp * pixel_count / MAX_SAMPLES_PER_PASS)))
    base, extra = divmod(spp, passes)
    return [base + 1] * extra + [base] * (passes - extra)


def scene_dict(mi, scene: Scene, lens: Lens, planes) -> dict:
    """The Mitsuba scene (a ``mi.load_dict`` dict) of ``scene`` through ``lens``, layer k on ``planes[k]``."""
    camera = ThinLensCamera.for_scene(scene, lens)
    corner_disparities = np.concatenate([_plane_at(plane, *rect_corners(*layer.bounds))
                                         for plane, layer in zip(planes, scene.layers)])
    nearest, farthest = float(corner_disparities.max()), float(corner_disparities.min())
    bounces = len(scene.layers) + 2  # each pass-through of a mask is a bounce; no Russian roulette
    description = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": bounces, "rr_depth": bounces},
        "sensor": {
            "fov": camera.fov_x_degrees, "fov_axis": "x",
            "near_clip": 0.5 * DEPTH_SCALE / nearest, "far_clip": 2.0 * DEPTH_SCALE / farthest,
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]),
            "sampler": {"type": "independent"},
            "film": {"type": "hdrfilm", "width": scene.width, "height": scene.height,
                     "pixel_format": "rgb", "component_format": "float32",
                     "rfilter": {"type": "box"}},
        },
    }
    if lens.K > 0.0:
        description["sensor"].update(type="thinlens", aperture_radius=camera.aperture_radius,
                                     focus_distance=camera.focus_distance)
    else:
        # thinlens refuses a zero radius; K = 0 is the pinhole.
        description["sensor"]["type"] = "perspective"
    for index, (layer, plane) in enumerate(zip(scene.layers, planes)):
        mesh = _layer_mesh(mi, layer, plane, camera, f"layer{index:03d}")
        if mesh is not None:
            description[f"layer{index:03d}"] = mesh
    return description


def _layer_mesh(mi, layer: Layer, plane, camera: ThinLensCamera, name: str):
    """One emissive, alpha-masked quad per visible texel (see the module doc); None if all transparent."""
    rows, cols = np.nonzero(layer.rgba[..., 3] > 0.0)
    if rows.size == 0:
        return None
    x0, y0 = layer.offset
    # Texel corners: top-left, top-right, bottom-left, bottom-right, in image pixels.
    corner_x = x0 + cols[:, None] + np.array([0.0, 1.0, 0.0, 1.0])
    corner_y = y0 + rows[:, None] + np.array([0.0, 0.0, 1.0, 1.0])
    positions = camera.back_project(corner_x, corner_y, _plane_at(plane, corner_x, corner_y))
    # The texel centre as uv at all four corners; Mitsuba's bitmap v runs from the top row down.
    uv = np.stack([(cols + 0.5) / layer.width, (rows + 0.5) / layer.height], axis=-1)
    texcoords = np.repeat(uv[:, None, :], 4, axis=1)
    first = 4 * np.arange(rows.size, dtype=np.uint32)[:, None]
    # (0, 2, 1) and (1, 2, 3) wind so that the normal points at the camera (-Z):
    # the area emitter is one-sided.
    faces = np.concatenate([first + np.array([0, 2, 1], np.uint32),
                            first + np.array([1, 2, 3], np.uint32)])

    radiance = mi.Bitmap(np.ascontiguousarray(layer.rgba[..., :3]))
    opacity = mi.Bitmap(np.ascontiguousarray(layer.rgba[..., 3:4]))
    props = mi.Properties()
    props["emitter"] = mi.load_dict({
        "type": "area",
        "radiance": {"type": "bitmap", "bitmap": radiance, "filter_type": "nearest", "raw": True},
    })
    props["bsdf"] = mi.load_dict({
        "type": "mask",
        "opacity": {"type": "bitmap", "bitmap": opacity, "filter_type": "nearest", "raw": True},
        "bsdf": {"type": "conductor", "specular_reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
    })
    mesh = mi.Mesh(name, 4 * rows.size, 2 * rows.size, props=props, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    float_buffer = type(params["vertex_positions"])
    params["vertex_positions"] = float_buffer(positions.astype(np.float32).ravel())
    params["vertex_texcoords"] = float_buffer(texcoords.astype(np.float32).ravel())
    params["faces"] = type(params["faces"])(faces.ravel())
    params.update()
    return mesh
