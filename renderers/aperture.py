"""Aperture geometry: Eq. 33's polygon radius factor and uniform aperture samples.

The aperture is the unit disc, or the regular n-gon inscribed in it with a
vertex at image angle ``-rotation``. Angles are ``atan2(dy, dx)`` in image
coordinates (x right, y down), i.e. clockwise on screen.

Eq. 33 as printed uses ``arctan(l^y / l^x)``, whose range is half a turn: for
odd n that makes a point-symmetric shape, not an n-gon. We use the full-angle
``atan2``, which equals the printed form for even n. The ``|.|`` of Eq. 33 is
kept implicit: the factor is symmetric about each sector's middle, so a floor
modulo gives the same value.

All functions are numba ``njit`` so that the ray tracer and Alg. 2 kernels
call them inline.
"""
import math

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic


@numba.njit(cache=True, inline="always")
def polygon_radius_factor(dx, dy, blades, rotation):
    """Eq. 33: k = sin(pi/2 - pi/n) / sin(pi/2 - pi/n + mod(theta + phi, 2 pi / n)).

    The polygon's boundary radius in direction (dx, dy) divided by its
    circumradius: 1 at a vertex, cos(pi/n) at an edge's middle. ``blades == 0``
    (circle) returns 1.
    """
    if blades == 0:
        return 1.0
    sector = 2.0 * math.pi / blades
    theta = math.atan2(dy, dx) + rotation
    t = theta - sector * math.floor(theta / sector)
    half = math.pi / blades
    return math.cos(half) / math.cos(half - t)


#: Coefficients of the Taylor series of sin and cos on [-pi/4, pi/4], degree 11 and 12:
#: the truncation error there is below 2e-11, far under float32 output precision.
_SIN = (1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0, -1.0 / 39916800.0)
_COS = (1.0, -0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0, 1.0 / 479001600.0)


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c in one rounding (LLVM's fma: one instruction where the CPU has FMA)."""
    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return types.float64(types.float64, types.float64, types.float64), codegen


@numba.njit(cache=True, inline="always")
def _sin_cos_quarter(phi):
    """(sin phi, cos phi) for |phi| <= pi/4 by polynomials in phi^2: no libm call per sample.

    Estrin's scheme (pairs of terms, then powers phi^4 and phi^8) with fused
    multiply-adds: the ray's chain from its sample to its hit waits 4-5 FMAs
    here instead of Horner's 6-7 multiplies and adds.
    """
    x2 = phi * phi
    x4 = x2 * x2
    s01, s23, s45 = _fma(_SIN[1], x2, _SIN[0]), _fma(_SIN[3], x2, _SIN[2]), _fma(_SIN[5], x2, _SIN[4])
    s = _fma(x4, _fma(x4, s45, s23), s01)
    c01, c23, c45 = _fma(_COS[1], x2, _COS[0]), _fma(_COS[3], x2, _COS[2]), _fma(_COS[5], x2, _COS[4])
    c = _fma(x4, _fma(x4, _fma(x4, _COS[6], c45), c23), c01)
    return s * phi, c


def aperture_corners(blades: int, rotation: float) -> np.ndarray:
    """(blades + 1, 2) float64 unit vertices of the n-gon, the first repeated last; (1, 2) for the circle.

    Vertex k sits at image angle ``-rotation + 2 pi k / n``. Computed once per
    render, so that ``sample_aperture`` needs no trigonometry per sample.
    """
    if blades == 0:
        return np.zeros((1, 2), np.float64)
    angles = -rotation + 2.0 * math.pi * np.arange(blades + 1) / blades
    corners = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    corners[-1] = corners[0]
    return corners


@numba.njit(cache=True, inline="always")
def sample_aperture(u1, u2, blades, corners):
    """Map (u1, u2) in [0, 1)^2 to a uniform point of the aperture (``corners`` from ``aperture_corners``).

    The circle uses the concentric (Shirley-Chiu) map, its sin/cos of an
    angle in [-pi/4, pi/4] by polynomial; the polygon splits u1 over its n
    equal triangles (centre, vertex k, vertex k+1) and maps (sqrt of the
    remainder, u2) onto the triangle from the corner table. Both maps are
    area preserving and keep the stratification of low-discrepancy input.
    Returns (ux, uy) in image orientation.
    """
    if blades == 0:
        a = 2.0 * u1 - 1.0
        b = 2.0 * u2 - 1.0
        if a == 0.0 and b == 0.0:
            return 0.0, 0.0
        # Radius a at phi = (pi/4)(b/a) where |a| > |b|, else radius b at phi = pi/2 - (pi/4)(a/b),
        # whose cos and sin are sin and cos of (pi/4)(a/b). The two cases differ only in which
        # coordinate is the radius and which way the pair comes out, so they are picked by selects:
        # which case a sample takes is a coin flip that a branch would mispredict half the time,
        # and in the tracer (which maps each ray's point one ray ahead) a mispredict here throws
        # away the previous ray's work in flight.
        wide = a * a > b * b
        radius = a if wide else b
        s, c = _sin_cos_quarter((math.pi / 4.0) * ((b if wide else a) / radius))
        return radius * (c if wide else s), radius * (s if wide else c)
    t = u1 * blades
    sector = min(int(t), blades - 1)
    s = math.sqrt(t - sector)
    ux = s * ((1.0 - u2) * corners[sector, 0] + u2 * corners[sector + 1, 0])
    uy = s * ((1.0 - u2) * corners[sector, 1] + u2 * corners[sector + 1, 1])
    return ux, uy


@numba.njit(cache=True)
def sample_aperture_trigonometric(u1, u2, blades, rotation):
    """The same maps as ``sample_aperture`` with libm sin/cos per sample.

    The reference that the corner-table and polynomial maps are tested
    against (``tests/test_scene_model.py``) and timed against
    (``datagen bench raytrace``).
    """
    if blades == 0:
        a = 2.0 * u1 - 1.0
        b = 2.0 * u2 - 1.0
        if a == 0.0 and b == 0.0:
            return 0.0, 0.0
        if a * a > b * b:
            radius = a
            phi = (math.pi / 4.0) * (b / a)
        else:
            radius = b
            phi = math.pi / 2.0 - (math.pi / 4.0) * (a / b)
        return radius * math.cos(phi), radius * math.sin(phi)
    t = u1 * blades
    sector = min(int(math.floor(t)), blades - 1)
    s = math.sqrt(t - sector)
    angle0 = -rotation + 2.0 * math.pi * sector / blades
    angle1 = angle0 + 2.0 * math.pi / blades
    ux = s * ((1.0 - u2) * math.cos(angle0) + u2 * math.cos(angle1))
    uy = s * ((1.0 - u2) * math.sin(angle0) + u2 * math.sin(angle1))
    return ux, uy


def aperture_area(blades: int) -> float:
    """Area of the unit aperture: pi, or (n/2) sin(2 pi / n) for the inscribed n-gon."""
    if blades == 0:
        return math.pi
    return 0.5 * blades * math.sin(2.0 * math.pi / blades)


def aperture_mask(radius: float, blades: int, rotation: float, size: int | None = None) -> np.ndarray:
    """Boolean mask of pixels whose centre lies inside the aperture scaled by ``radius``.

    For tests and previews; centred on the middle pixel of an odd ``size``.
    """
    size = size or 2 * int(math.ceil(radius)) + 1
    offsets = np.arange(size) - size // 2
    dy, dx = np.meshgrid(offsets, offsets, indexing="ij")
    dist = np.hypot(dx, dy)
    limit = np.array([[radius * polygon_radius_factor(float(x), float(y), blades, rotation)
                       for x in offsets] for y in offsets])
    return dist <= limit
