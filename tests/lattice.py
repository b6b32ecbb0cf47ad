"""Test/benchmark helper: distorted quadrilateral lattices on a free-form NURBS surface.

Builds grids directly through the :class:`gridkit.grid.Grid` constructor (no generate.py):
a k x k lattice of cells in the unit uv square, interior nodes jittered in uv, boundary nodes
slid along the domain-rectangle loop, corners fixed.
"""

from __future__ import annotations

import numpy as np

from gridkit.grid import (
    EDGE_A,
    EDGE_B,
    EDGE_BOUNDARY,
    NODE_BOUNDARY,
    NODE_CORNER,
    NODE_INTERIOR,
    Grid,
)
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.trim import TrimmedSurface

RECTANGLE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def freeform_surface(size: float = 12.0, height: float = 3.0) -> NurbsSurface:
    """A doubly curved bicubic roof over ``size x size`` metres on the unit uv square."""
    n = 7
    knots = np.concatenate([[0.0] * 4, np.linspace(0, 1, n - 2)[1:-1], [1.0] * 4])
    g = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(g * size, g * size, indexing="ij")
    # a hump plus a saddle-ish twist, irregular control spacing
    x = x + 0.08 * size * np.sin(2.3 * g)[None, :] * np.sin(np.pi * g)[:, None]
    z = height * np.sin(np.pi * g)[:, None] * np.sin(np.pi * g)[None, :]
    z = z + 0.35 * height * np.outer(g - 0.5, 2 * g - 0.6)
    return NurbsSurface(3, 3, knots, knots.copy(), np.stack([x, y, z], axis=2))


def rectangle_trimmed(surface: NurbsSurface) -> TrimmedSurface:
    """The whole domain trimmed by the rectangle loop (0,0)-(1,0)-(1,1)-(0,1), t = 0..4."""
    return TrimmedSurface.from_uv(surface, outer=NurbsCurve.polyline(RECTANGLE, closed=True))


def _rectangle_t(uv: np.ndarray) -> np.ndarray:
    """Chord-length parameter of points on the unit-square loop (counter-clockwise from 0,0)."""
    u, v = uv[:, 0], uv[:, 1]
    t = np.full(u.shape, np.nan)
    eps = 1e-12
    side = [np.abs(v) < eps, np.abs(u - 1) < eps, np.abs(v - 1) < eps, np.abs(u) < eps]
    vals = [u, 1 + v, 2 + (1 - u), 3 + (1 - v)]
    for mask, val in zip(side[::-1], vals[::-1], strict=True):  # first side wins at corners
        t = np.where(mask, val, t)
    t = np.where(np.abs(t - 4.0) < eps, 0.0, t)
    return t


def lattice_grid(
    surface: NurbsSurface, cells: int, jitter: float = 0.0, seed: int = 0,
    rod_length: float | None = None, triangulate: bool = False,
) -> Grid:
    """A ``cells x cells`` quad lattice on the unit uv square mapped onto ``surface``.

    ``jitter`` is the uv perturbation of every non-corner node as a fraction of a cell
    (interior nodes in both directions, boundary nodes along their side). ``rod_length``
    defaults to the mean member length of the undistorted lattice.
    """
    k = cells
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, k + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1)
    on_u = (uv[:, 0] == 0) | (uv[:, 0] == 1)
    on_v = (uv[:, 1] == 0) | (uv[:, 1] == 1)
    corner = on_u & on_v
    boundary = (on_u | on_v) & ~corner
    interior = ~(on_u | on_v)

    if rod_length is None:
        plain = surface.evaluate(uv)
        e0 = np.concatenate([np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1),
                             np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)])
        rod_length = float(np.linalg.norm(plain[e0[:, 1]] - plain[e0[:, 0]], axis=1).mean())

    h = 1.0 / k
    jit = rng.uniform(-jitter * h, jitter * h, uv.shape)
    uv = uv.copy()
    uv[interior] += jit[interior]
    along_u = boundary & on_v  # sides v = 0 / v = 1: slide in u
    along_v = boundary & on_u
    uv[along_u, 0] += jit[along_u, 0]
    uv[along_v, 1] += jit[along_v, 1]

    edges, roles, lines = [], [], []
    for i in range(k + 1):  # lines of constant u (index i) run along v: family B
        for j in range(k):
            a, b = idx[i, j], idx[i, j + 1]
            edges.append((a, b))
            on_side = i in (0, k)
            roles.append(EDGE_BOUNDARY if on_side else EDGE_B)
            lines.append(0 if on_side else i)
    for j in range(k + 1):  # lines of constant v (index j) run along u: family A
        for i in range(k):
            a, b = idx[i, j], idx[i + 1, j]
            edges.append((a, b))
            on_side = j in (0, k)
            roles.append(EDGE_BOUNDARY if on_side else EDGE_A)
            lines.append(0 if on_side else j)
    faces = tuple(
        (int(idx[i, j]), int(idx[i + 1, j]), int(idx[i + 1, j + 1]), int(idx[i, j + 1]))
        for i in range(k) for j in range(k)
    )
    node_roles = np.full(uv.shape[0], NODE_INTERIOR, np.int8)
    node_roles[boundary] = NODE_BOUNDARY
    node_roles[corner] = NODE_CORNER
    node_loops = np.where(interior, -1, 0)
    boundary_t = np.where(interior, np.nan, _rectangle_t(uv))
    grid = Grid(
        xyz=surface.evaluate(uv), uv=uv, edges=np.array(edges), faces=faces,
        node_roles=node_roles, node_loops=node_loops, boundary_t=boundary_t,
        edge_roles=np.array(roles, np.int8), edge_lines=np.array(lines), rod_length=rod_length,
    )
    return grid.triangulate() if triangulate else grid
