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


@numba.njit(cache=True, inline="always")
def sample_aperture(u1, u2, blades, rotation):
    """Map (u1, u2) in [0, 1)^2 to a uniform point of the aperture.

    The circle uses the concentric (Shirley-Chiu) map and the polygon splits
    u1 over its n equal triangles; both keep the stratification of
    low-discrepancy input. Returns (ux, uy) in image orientation.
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
