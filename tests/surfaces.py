"""The standard test surfaces, shared by the test modules (and served as fixtures by conftest.py).

Every function builds a fresh, exact NURBS where one exists:

- :func:`plane`: a bilinear rectangle, uv [0, 1]^2;
- :func:`height_surface`: a bicubic least-squares fit of a quadric over a rectangle, uv [0, 1]^2;
- :func:`dome`: a bicubic 4 x 4 patch with a gentle bump;
- :func:`bumpy`: a doubly curved rational bicubic patch (random, seeded);
- :func:`saddle`, :func:`cylinder_patch`, :func:`cone_patch`, :func:`sphere_patch`: exact
  (rational) quadrics, the oracles of the flattening tests; :func:`oblique_cylinder` a
  developable cylinder fitted on a lattice oblique to its rulings; :func:`clustered_dome` a
  dome whose knots cluster at one side;
- :func:`random_trimmed_case`: a random roof with holes, guides and a rod length (seeded);
- :func:`freeform_surface`, :func:`rectangle_trimmed` (from ``lattice.py``, which also builds
  the jittered lattice grids of the relaxation tests).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from lattice import freeform_surface, rectangle_trimmed

from gridkit.nurbs import NurbsSurface

__all__ = ["bumpy", "clustered_dome", "cone_patch", "cylinder_patch", "dome", "freeform_surface",
           "height_surface", "oblique_cylinder", "plane", "random_trimmed_case", "rational_arc",
           "rectangle_trimmed", "saddle", "sphere_patch"]


def plane(width: float = 3.0, depth: float = 2.0, z: float = 0.0) -> NurbsSurface:
    """The rectangle [0, width] x [0, depth] at height z, uv domain [0, 1]^2."""
    cp = np.zeros((2, 2, 3))
    cp[1, :, 0] = width
    cp[:, 1, 1] = depth
    cp[..., 2] = z
    return NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1], cp)


def height_surface(width: float, depth: float, a: float = 0.0, b: float = 0.0, c: float = 0.0,
                   n: int = 9) -> NurbsSurface:
    """A bicubic fit of z = a x^2 + b y^2 + c x y over [0, width] x [0, depth] (centred)."""
    x = np.linspace(0.0, width, n)
    y = np.linspace(0.0, depth, n)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    xc, yc = gx - width / 2, gy - depth / 2
    z = a * xc ** 2 + b * yc ** 2 + c * xc * yc
    return NurbsSurface.fit(np.stack([gx, gy, z], axis=-1), 6, 6)


def dome(size: float = 10.0, rise: float = 1.0) -> NurbsSurface:
    """A bicubic 4 x 4 patch over [0, size]^2 m with a gentle bump, uv domain [0, 1]^2."""
    x = np.linspace(0.0, size, 4)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    zz = rise * np.sin(xx / size * np.pi) * np.sin(yy / size * np.pi)
    knots = [0, 0, 0, 0, 1, 1, 1, 1]
    return NurbsSurface(3, 3, knots, knots, np.stack([xx, yy, zz], -1))


def bumpy(seed: int = 0) -> NurbsSurface:
    """A doubly curved bicubic rational patch over about 10 m x 8 m."""
    rng = np.random.default_rng(seed)
    n = 6
    x, y = np.meshgrid(np.linspace(0, 10, n), np.linspace(0, 8, n), indexing="ij")
    z = 2.0 * np.sin(x / 4.0) * np.cos(y / 5.0) + 0.3 * rng.standard_normal((n, n))
    cp = np.stack([x, y, z], axis=-1)
    knots = np.array([0, 0, 0, 0, 1 / 3, 2 / 3, 1, 1, 1, 1], float)
    weights = rng.uniform(0.7, 1.4, (n, n))
    return NurbsSurface(3, 3, knots, knots, cp, weights)


def saddle(size: float = 4.0, depth: float = 1.0) -> NurbsSurface:
    """z = depth (x^2 - y^2) / (size / 2)^2 on a size x size square (exact biquadratic)."""
    c = np.array([-size / 2, 0.0, size / 2])
    square = np.array([1.0, -1.0, 1.0])            # Bernstein coefficients of (x / half)^2
    net = np.zeros((3, 3, 3))
    net[..., 0], net[..., 1] = c[:, None], c[None, :]
    net[..., 2] = depth * (square[:, None] - square[None, :])
    return NurbsSurface(2, 2, [0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1], net)


def rational_arc(angle: float, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Rational quadratic arc from -angle/2 to angle/2 (angle < pi): points (3, 2), weights."""
    half = angle / 2
    points = radius * np.array([[math.cos(half), -math.sin(half)], [1.0 / math.cos(half), 0.0],
                                [math.cos(half), math.sin(half)]])
    return points, np.array([1.0, math.cos(half), 1.0])


def cylinder_patch(angle: float = math.pi / 2, radius: float = 2.0,
                   height: float = 3.0) -> NurbsSurface:
    arc, w = rational_arc(angle, radius)
    net = np.zeros((3, 2, 3))
    net[:, :, :2] = arc[:, None]
    net[:, 1, 2] = height
    return NurbsSurface(2, 1, [0, 0, 0, 1, 1, 1], [0, 0, 1, 1], net, np.repeat(w[:, None], 2, 1))


def cone_patch(angle: float = math.pi / 2, r0: float = 1.0, r1: float = 3.0,
               height: float = 2.0) -> NurbsSurface:
    arc, w = rational_arc(angle)
    net = np.zeros((3, 2, 3))
    net[:, 0, :2], net[:, 1, :2] = r0 * arc, r1 * arc
    net[:, 1, 2] = height
    return NurbsSurface(2, 1, [0, 0, 0, 1, 1, 1], [0, 0, 1, 1], net, np.repeat(w[:, None], 2, 1))


def sphere_patch(angle: float = math.pi / 3, radius: float = 5.0) -> NurbsSurface:
    """The spherical patch of 60 x 60 degrees (latitude x longitude), exact rational."""
    profile, wp = rational_arc(angle)   # (rho, z) from latitude -angle/2 to angle/2
    ring, wr = rational_arc(angle)      # longitude from -angle/2 to angle/2
    net = np.zeros((3, 3, 3))
    net[..., 0] = profile[:, None, 0] * ring[None, :, 0]
    net[..., 1] = profile[:, None, 0] * ring[None, :, 1]
    net[..., 2] = profile[:, None, 1]
    return NurbsSurface(2, 2, [0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1], radius * net,
                        wp[:, None] * wr[None, :])


def oblique_cylinder(radius: float = 3.0) -> NurbsSurface:
    """A developable cylinder whose lattice is oblique to the rulings (non-planar cells)."""
    a, b = np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40), indexing="ij")
    theta, z = 0.9 * a + 0.5 * b, 2.0 * a - 3.0 * b
    points = np.stack([radius * np.cos(theta), radius * np.sin(theta), z], axis=-1)
    return NurbsSurface.fit(points, 12, 12)


def clustered_dome() -> NurbsSurface:
    """A bicubic dome whose u knots cluster at u = 0 (most of the surface in 30% of u)."""
    knots_u = np.r_[[0.0] * 4, [0.001, 0.003, 0.01, 0.03, 0.1, 0.3], [1.0] * 4]
    knots_v = np.r_[[0.0] * 4, [0.5], [1.0] * 4]
    x, y = np.linspace(0, 10, 10), np.linspace(0, 6, 5)
    net = np.zeros((10, 5, 3))
    net[..., 0], net[..., 1] = x[:, None], y[None, :]
    net[..., 2] = 3 * np.sin(np.pi * x[:, None] / 10) * np.sin(np.pi * y[None, :] / 6)
    return NurbsSurface(3, 3, knots_u, knots_v, net)


def uneven_surface() -> NurbsSurface:
    """20 m x 15 m whose v-span [-1, 0] of [-520, 239] holds a third of it (5 m): three Bezier
    pieces along v joined C0 (issue 13's very uneven parametrisation)."""
    knots_v = np.r_[[-520.0] * 4, [-1.0] * 3, [0.0] * 3, [239.0] * 4]
    y = np.linspace(0.0, 15.0, 10)
    net = np.zeros((4, 10, 3))
    net[..., 0] = np.linspace(0.0, 20.0, 4)[:, None]
    net[..., 1] = y[None, :]
    net[..., 2] = 2.0 * np.sin(np.pi * y / 15.0)[None, :]
    return NurbsSurface(3, 3, [0, 0, 0, 0, 1, 1, 1, 1], knots_v, net)


def random_trimmed_case(seed: int) -> tuple[Any, list[np.ndarray], float, str]:
    """A random roof: a trimmed height-field NURBS with holes, two crossing guides, a rod length.

    Dome, saddle or wave heights (4-12 m) over 30-60 m, fitted by an 8 x 8 bicubic; a smooth
    star-shaped polygon outline; 0-3 circular holes apart from each other; two straight guides
    through the centre crossing at 60-90 degrees; a rod length giving about 300-700 cells;
    a quad or triangle pattern.

    Returns
    -------
    (trimmed, guides, rod_length, pattern)
    """
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

    rng = np.random.default_rng(seed)
    width, depth = rng.uniform(30, 60), rng.uniform(30, 60)
    kind = rng.choice(["dome", "saddle", "wave"])
    u = np.linspace(-width / 2, width / 2, 25)
    v = np.linspace(-depth / 2, depth / 2, 25)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    rise = rng.uniform(4, 12)
    su, sv = 2 * uu / width, 2 * vv / depth
    if kind == "dome":
        z = rise * (1 - 0.5 * su**2 - 0.5 * sv**2)
    elif kind == "saddle":
        z = 0.5 * rise * (su**2 - sv**2)
    else:
        z = 0.3 * rise * np.sin(2 * np.pi * uu / width * rng.uniform(0.5, 1.5)) * np.cos(
            np.pi * vv / depth)
    surface = NurbsSurface.fit(np.stack([uu, vv, z], axis=-1), 8, 8, u=u, v=v)
    n = 24
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
    radius = 1 + rng.uniform(-0.15, 0.15, n)
    radius = np.convolve(np.r_[radius[-2:], radius, radius[:2]], np.ones(5) / 5, "valid")
    outer = np.stack([0.45 * width * radius * np.cos(angle),
                      0.45 * depth * radius * np.sin(angle)], axis=1)
    holes: list[tuple[np.ndarray, float]] = []
    for _ in range(int(rng.integers(0, 4))):
        for _attempt in range(30):
            centre = rng.uniform(-0.25, 0.25, 2) * [width, depth]
            r = rng.uniform(0.04, 0.12) * min(width, depth)
            if all(np.linalg.norm(centre - c) > r + rc + 3 for c, rc in holes):
                holes.append((centre, r))
                break
    trimmed = TrimmedSurface.from_uv(surface, outer,
                                     [NurbsCurve.circle(c, r) for c, r in holes])
    a0 = rng.uniform(0, np.pi)
    cross = np.radians(rng.uniform(60, 90))
    guides = []
    for a in (a0, a0 + cross):
        d = np.array([np.cos(a), np.sin(a)]) * 0.4 * min(width, depth)
        guides.append(np.array([-d, d]))
    rod_length = float(np.sqrt(width * depth / rng.uniform(300, 700)))
    pattern = str(rng.choice(["quad", "triangle"]))
    return trimmed, guides, rod_length, pattern
