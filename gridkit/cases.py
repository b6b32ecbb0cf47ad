"""Case files and the built-in case surfaces.

A *case* is everything one run of the pipeline needs: a trimmed surface, one or two guide-lines,
a rod length, a pattern, relaxation settings and the output formats. Cases are written as TOML
files (``docs/case-format.md``), read by :func:`load_case` with a strict validator, and run by
:func:`run_case` (which the ``gridkit run`` command calls).

Built-in surfaces (:func:`builtin_surface`, :func:`builtin_names`):

- ``british_museum``: the Great Court roof, a bicubic NURBS fitted by least squares to
  C.J.K. Williams' height function over the whole court rectangle (the paper's "complete
  surface", Fig 24), trimmed by the court rectangle and the Reading Room circle.
- ``crescent``, ``stadium``, ``round_hole``, ``relaxation_example``: surfaces of our own design
  standing in for the paper's Figs 8-18, 42-46, 47-50 and 20-22 (the paper gives no numbers for
  them).

Every built-in uses plan coordinates as its uv domain: ``u = x`` and ``v = y`` in metres (the
control points' x, y are the Greville abscissae of the knots, so the surface reproduces
``x(u, v) = u`` and ``y(u, v) = v`` exactly), and trimming loops are plain plan curves.

Case files are data: they are parsed with :mod:`tomllib` and never evaluated.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit.errors import CaseError, GridkitError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.grid import Grid
    from gridkit.guides import Guide
    from gridkit.nurbs import NurbsCurve, NurbsSurface
    from gridkit.relax import RelaxParams
    from gridkit.trim import TrimmedSurface

__all__ = [
    "BM_A",
    "BM_B",
    "BM_C",
    "BM_D",
    "BM_H_CEN",
    "BM_H_EDG",
    "Case",
    "british_museum_height",
    "builtin_names",
    "builtin_surface",
    "builtin_description",
    "case_from_dict",
    "load_case",
    "run_case",
    "OUTPUT_FORMATS",
]

# ======================================================================================
# British Museum Great Court roof (shared/reference/british-museum.md)
# ======================================================================================
#: Reading Room radius (m)
BM_A = 22.245
#: half-width of the court east-west (m)
BM_B = 36.625
#: distance from the Reading Room centre to the north side (m)
BM_C = 46.025
#: distance from the Reading Room centre to the south side (m)
BM_D = 51.125
BM_LAMBDA = 0.5
BM_MU = 14.0
#: height along the Reading Room, r = a (m)
BM_H_CEN = 20.955
#: height along the court rectangle (m)
BM_H_EDG = 19.71

# The "complete surface" inside the Reading Room (r < a), where Williams' formula has no
# meaning: the formula's own analytic continuation (it is smooth across r = a) blended into a
# gentle dome over the band a - _BM_BLEND < r < a with a C2 quintic smoothstep, so the height is
# C3 across r = a and the least-squares fit sees no kink there.
_BM_BLEND = 8.0  # width of the blend band inside the circle (m)
_BM_DOME = 1.0  # rise of the dome at the centre above h_cen (m)

# points within this distance (m) of the rectangle or the circle get the exact boundary limit
_BM_BOUNDARY_TOL = 1e-9

# Knots of the fitted surface: 1 m spans in the interior, graded geometrically down to 2 cm at
# the rectangle (the corner terms of z3 behave like X Y / sqrt(X^2 + Y^2), a cone at each corner,
# and exp(-mu (1 - x/b)) has a 2.6 m length scale at the edges). 95 x 119 control points.
_BM_SPACING = 1.0
_BM_EDGE_SPACING = 0.02
_BM_RATIO = 1.4


def _as_xy(x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    try:
        xa = np.asarray(x, dtype=float)
        ya = np.asarray(y, dtype=float)
        xa, ya = np.broadcast_arrays(xa, ya)
    except (TypeError, ValueError) as exc:
        raise CaseError(f"british_museum_height: x and y must be numbers or arrays of the "
                        f"same shape ({exc})") from None
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
        raise CaseError("british_museum_height: x and y must be finite (no NaN or inf)")
    return xa, ya


def _williams_formula(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Williams' z = z1 + z2 + z3 evaluated literally (NaN/inf where it is 0/0 or 0 * inf)."""
    a, b, c, d = BM_A, BM_B, BM_C, BM_D
    r = np.hypot(x, y)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cos_t = x / r
        sin_t = y / r
        psi = (1 - x / b) * (1 + x / b) * (1 - y / c) * (1 + y / d)
        den = ((1 - a * cos_t / b) * (1 + a * cos_t / b)
               * (1 - a * sin_t / c) * (1 + a * sin_t / d))
        eta = psi / den
        ratio = r / a - 1
        alpha = ratio * psi
        corner_sum = np.zeros_like(r)
        for big_x in (b - x, b + x):
            for big_y in (c - y, d + y):
                corner_sum = corner_sum + np.hypot(big_x, big_y) / (big_x * big_y)
        beta = (1 - a / r) / corner_sum
        east = cos_t**2
        north = (sin_t**2 + sin_t) / 2
        south = (sin_t**2 - sin_t) / 2
        z1 = BM_H_EDG + (BM_H_CEN - BM_H_EDG) * eta
        z2 = alpha * ((1 - BM_LAMBDA) * ((35 + 10 * psi) * east + 24 * north
                                         + (7.5 + 12 * psi) * south - 1.6)
                      - 10 * east + 10 * north**2 * (1 - 3 * alpha)
                      + 2.5 * south**2 * ratio**2)
        mu = BM_MU
        ex = np.exp(-mu * (1 - x / b)) + np.exp(-mu * (1 + x / b))
        ey = np.exp(-mu * (1 - y / c)) + np.exp(-mu * (1 + y / d))
        z3 = beta * (BM_LAMBDA * (3.5 * east + 3 * sin_t**2 + 0.3 * sin_t)
                     + 1.05 * ex * ey)
    return z1 + z2 + z3


def british_museum_height(x: Any, y: Any) -> np.ndarray:
    """Height of the British Museum Great Court roof (Williams 2001), vectorised.

    Parameters
    ----------
    x, y : array_like of float, broadcastable
        Plan coordinates in metres, origin at the Reading Room centre, +x east, +y north.

    Returns
    -------
    z : ndarray of float, the broadcast shape of ``x`` and ``y``
        Height in metres over the roof region ``-b <= x <= b, -d <= y <= c, r >= a``; the exact
        limits are returned on its boundaries (``h_edg = 19.71`` on the rectangle, ``h_cen =
        20.955`` on the Reading Room circle), where "on" means within 1e-9 m (so points put on
        a boundary by floating-point arithmetic count). NaN outside the roof region (inside the
        Reading Room, where the formula has no meaning, or outside the court).

    Raises
    ------
    CaseError
        If ``x`` or ``y`` is not numeric, not broadcastable, or not finite.
    """
    xa, ya = _as_xy(x, y)
    z = _williams_formula(xa, ya)
    r = np.hypot(xa, ya)
    tol = _BM_BOUNDARY_TOL
    in_rect = (np.abs(xa) <= BM_B + tol) & (ya <= BM_C + tol) & (ya >= -BM_D - tol)
    on_rect = in_rect & ((np.abs(xa) >= BM_B - tol) | (ya >= BM_C - tol) | (ya <= -BM_D + tol))
    on_circle = np.abs(r - BM_A) <= tol
    z = np.where(on_circle, BM_H_CEN, z)
    z = np.where(on_rect, BM_H_EDG, z)
    z = np.where(in_rect & (r >= BM_A - tol), z, np.nan)
    return z


def _smoothstep5(s: np.ndarray) -> np.ndarray:
    """Quintic smoothstep: 0 -> 1 on [0, 1] with zero first and second derivatives at the ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _british_museum_complete_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Williams' height over the whole rectangle, with the smooth extension inside the disc."""
    z = _williams_formula(x, y)
    r = np.hypot(x, y)
    inside = r < BM_A
    ri = r[inside]
    dome = BM_H_CEN + _BM_DOME * (1 - (ri / BM_A) ** 2)
    w = _smoothstep5((ri - (BM_A - _BM_BLEND)) / _BM_BLEND)
    continued = np.where(w > 0, z[inside], 0.0)  # the formula is singular at r = 0 (w = 0 there)
    z[inside] = dome + (continued - dome) * w
    on_rect = (np.abs(x) >= BM_B) | (y >= BM_C) | (y <= -BM_D)
    z[on_rect] = BM_H_EDG  # exact limit (the formula is 0/0 at the corners)
    return z


# ======================================================================================
# construction helpers for the built-in surfaces
# ======================================================================================
def _graded_breakpoints(lo: float, hi: float, spacing: float, edge_spacing: float,
                        ratio: float) -> np.ndarray:
    """Breakpoints on [lo, hi]: spans growing by ``ratio`` from ``edge_spacing`` at both ends up to
    ``spacing``, then uniform spans of at most ``spacing`` in the middle."""
    steps = []
    h = edge_spacing
    while h < spacing:
        steps.append(h)
        h *= ratio
    edge = np.cumsum(steps) if steps else np.zeros(0)
    graded = float(edge[-1]) if steps else 0.0
    length = hi - lo
    middle = length - 2 * graded
    count = max(1, int(math.ceil(middle / spacing - 1e-9)))
    mid = graded + np.linspace(0.0, middle, count + 1)
    t = np.concatenate([[0.0], edge, mid[1:-1], length - edge[::-1], [length]]) + lo
    t[0], t[-1] = lo, hi
    return t


def _clamped(breakpoints: np.ndarray, degree: int = 3) -> np.ndarray:
    return np.concatenate([[breakpoints[0]] * degree, breakpoints, [breakpoints[-1]] * degree])


def _greville(knots: np.ndarray, degree: int) -> np.ndarray:
    n = len(knots) - degree - 1
    return np.array([knots[i + 1:i + degree + 1].mean() for i in range(n)])


def _fit_height_surface(height: Callable[[np.ndarray, np.ndarray], np.ndarray],
                        knots_u: np.ndarray, knots_v: np.ndarray, degree: int = 3,
                        samples_per_span: int = 3) -> NurbsSurface:
    """Least-squares bicubic fit of ``z = height(x, y)`` with ``uv = xy`` (separable LS).

    The sample grid is a tensor product of ``samples_per_span`` points per knot span in each
    direction, so the least-squares problem ``min |Bu P Bv^T - Z|`` separates into two small
    solves (``P = Bu^+ Z Bv^+T``). Control points are ``(greville_u, greville_v, P)``.
    """
    from scipy.interpolate import BSpline

    from gridkit.nurbs import NurbsSurface

    def samples(knots: np.ndarray) -> np.ndarray:
        br = np.unique(knots)
        s = np.linspace(0.0, 1.0, samples_per_span + 1)[:-1]
        pts = (br[:-1, None] + np.diff(br)[:, None] * s).ravel()
        return np.concatenate([pts, br[-1:]])

    us, vs = samples(knots_u), samples(knots_v)
    zz = height(*np.meshgrid(us, vs, indexing="ij"))
    bu = BSpline.design_matrix(us, knots_u, degree).toarray()
    bv = BSpline.design_matrix(vs, knots_v, degree).toarray()
    p = np.linalg.lstsq(bu, zz, rcond=None)[0]
    p = np.linalg.lstsq(bv, p.T, rcond=None)[0].T
    gu, gv = _greville(knots_u, degree), _greville(knots_v, degree)
    cps = np.empty((len(gu), len(gv), 3))
    cps[..., 0] = gu[:, None]
    cps[..., 1] = gv[None, :]
    cps[..., 2] = p
    return NurbsSurface(degree, degree, knots_u, knots_v, cps)


def _uniform_knots(lo: float, hi: float, spans: int, degree: int = 3) -> np.ndarray:
    br = np.linspace(lo, hi, spans + 1)
    br[0], br[-1] = lo, hi
    return _clamped(br, degree)


def _closed_bspline(points: Any) -> NurbsCurve:
    """The closed uniform cubic B-spline with control polygon ``points (k, 2)``, as a clamped NURBS.

    Each span of the periodic uniform cubic B-spline is converted to its Bezier form
    (b0 = (Q[i-1] + 4 Q[i] + Q[i+1]) / 6, b1 = (2 Q[i] + Q[i+1]) / 3,
    b2 = (Q[i] + 2 Q[i+1]) / 3), and the Bezier pieces are joined with triple interior knots. The
    curve is C2 and closed (the seam included); its parameter runs over [0, k].
    """
    from gridkit.nurbs import NurbsCurve

    q = np.asarray(points, dtype=float)
    k = len(q)
    prev, nxt = np.roll(q, 1, axis=0), np.roll(q, -1, axis=0)
    b0 = (prev + 4 * q + nxt) / 6
    b1 = (2 * q + nxt) / 3
    b2 = (q + 2 * nxt) / 3
    ctrl = np.empty((3 * k + 1, 2))
    ctrl[0:-1:3], ctrl[1::3], ctrl[2::3] = b0, b1, b2
    ctrl[-1] = b0[0]
    interior = np.repeat(np.arange(1, k, dtype=float), 3)
    knots = np.concatenate([[0.0] * 4, interior, [float(k)] * 4])
    return NurbsCurve(3, knots, ctrl)


def _ellipse_points(center: Sequence[float], ax: float, ay: float, count: int = 24,
                    angle: float = 0.0, power: float = 2.0) -> np.ndarray:
    """Points on a (super)ellipse ``|x/ax|^p + |y/ay|^p = 1`` rotated by ``angle``, CCW."""
    t = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    e = 2.0 / power
    x = ax * np.sign(c) * np.abs(c) ** e
    y = ay * np.sign(s) * np.abs(s) ** e
    ca, sa = math.cos(angle), math.sin(angle)
    return np.column_stack([center[0] + ca * x - sa * y, center[1] + sa * x + ca * y])


def _rounded_triangle(center: Sequence[float], size: float, angle: float = 0.0) -> np.ndarray:
    """Control polygon (vertices and edge points) of a rounded equilateral triangle."""
    t = angle + np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    corners = np.column_stack([np.cos(t), np.sin(t)]) * size + np.asarray(center, float)
    nxt = np.roll(corners, -1, axis=0)
    pts = [corners, (2 * corners + nxt) / 3, (corners + 2 * nxt) / 3]
    return np.stack(pts, axis=1).reshape(-1, 2)


# ======================================================================================
# the built-in surfaces
# ======================================================================================
def _build_british_museum() -> TrimmedSurface:
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

    ku = _clamped(_graded_breakpoints(-BM_B, BM_B, _BM_SPACING, _BM_EDGE_SPACING, _BM_RATIO))
    kv = _clamped(_graded_breakpoints(-BM_D, BM_C, _BM_SPACING, _BM_EDGE_SPACING, _BM_RATIO))
    surface = _fit_height_surface(_british_museum_complete_height, ku, kv)
    reading_room = NurbsCurve.circle(np.array([0.0, 0.0]), BM_A)
    return TrimmedSurface(surface, outer=None, holes=(reading_room,))


def _crescent_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # a doubly curved shell over the crescent, highest over its thick western part
    return (4.0 + 10.0 * (1 - ((x + 8.0) / 38.0) ** 2 - (y / 42.0) ** 2)
            + 1.5 * np.sin(x / 9.0) * np.cos(y / 11.0))


def _crescent_outline() -> np.ndarray:
    # the region between the circle R = 30 about (0, 0) and the circle R = 24 about (12, 0):
    # thick (18 m) in the west, tips at (19.5, +-22.8); sampled as a control polygon whose
    # cubic B-spline rounds the tips
    outer_t = np.linspace(np.arctan2(22.8, 19.5), 2 * np.pi - np.arctan2(22.8, 19.5), 28)
    outer = np.column_stack([30.0 * np.cos(outer_t), 30.0 * np.sin(outer_t)])
    tip = np.arctan2(-22.8, 19.5 - 12.0)
    inner_t = np.linspace(tip + 2 * np.pi, -tip, 22)[1:-1]  # the western arc, tip 2 -> tip 1
    inner = np.column_stack([12.0 + 24.0 * np.cos(inner_t), 24.0 * np.sin(inner_t)])
    return np.vstack([outer, inner])


def _build_crescent() -> TrimmedSurface:
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

    ku = _uniform_knots(-33.0, 23.0, 8)
    kv = _uniform_knots(-33.0, 33.0, 9)
    surface = _fit_height_surface(_crescent_height, ku, kv)
    outer = _closed_bspline(_crescent_outline())
    holes = (
        NurbsCurve.circle(np.array([-21.0, 0.0]), 3.5),
        _closed_bspline(_ellipse_points((-15.5, 18.5), 3.2, 1.8, 16, angle=-0.7)),
        _closed_bspline(_ellipse_points((-15.5, -18.5), 2.8, 2.8, 12, angle=0.4, power=1.2)),
    )
    return TrimmedSurface(surface, outer=outer, holes=holes)


def _stadium_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # saddle-like canopy: high over the long sides (main stands), lower at the ends
    sx, sy = x / 115.0, y / 95.0
    return 30.0 - 8.0 * sx**2 + 6.0 * sy**2 - 10.0 * (sx**2 + sy**2) ** 2 + 2.0 * np.sin(2 * sx)


def _stadium_outline() -> np.ndarray:
    # a rounded oval 239 m x 166 m, with a 20 m deep notch at the north entrance (non-convex)
    t = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    r = 1.0 + 0.04 * np.cos(2 * t) - 0.33 * np.exp(-(((t - np.pi / 2) / 0.3) ** 2))
    return np.column_stack([115.0 * r * np.cos(t), 92.0 * r * np.sin(t)])


def _build_stadium() -> TrimmedSurface:
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

    ku = _uniform_knots(-125.0, 125.0, 10)
    kv = _uniform_knots(-100.0, 100.0, 8)
    surface = _fit_height_surface(_stadium_height, ku, kv)
    outer = _closed_bspline(_stadium_outline())
    holes = (
        # the opening over the pitch: a rounded rectangle 124 m x 86 m
        _closed_bspline(_ellipse_points((0.0, -4.0), 62.0, 43.0, 40, power=3.5)),
        # a round skylight over the south stand
        NurbsCurve.circle(np.array([0.0, -69.0]), 6.0),
        # a slot skylight close to the eastern edge (about 3 m from the outline)
        _closed_bspline(_ellipse_points((112.0, 0.0), 3.0, 12.0, 16)),
        # a rounded triangular light well over the west stand
        _closed_bspline(_rounded_triangle((-84.0, 10.0), 9.0, angle=0.3)),
    )
    return TrimmedSurface(surface, outer=outer, holes=holes)


def _round_hole_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # a shell rising to 14 m, with a low wave along its length
    return (5.0 + 9.0 * (1 - (x / 46.0) ** 2) * (1 - (y / 36.0) ** 2)
            + 1.2 * np.cos(x / 12.0 + 0.5) * np.sin(y / 15.0))


def _round_hole_outline() -> np.ndarray:
    t = np.linspace(0.0, 2 * np.pi, 40, endpoint=False)
    r = 1.0 + 0.06 * np.cos(3 * t + 0.4) + 0.03 * np.sin(2 * t)
    return np.column_stack([40.0 * r * np.cos(t), 30.0 * r * np.sin(t)])


def _build_round_hole() -> TrimmedSurface:
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

    ku = _uniform_knots(-46.0, 46.0, 8)
    kv = _uniform_knots(-36.0, 36.0, 6)
    surface = _fit_height_surface(_round_hole_height, ku, kv)
    outer = _closed_bspline(_round_hole_outline())
    holes = (NurbsCurve.circle(np.array([9.0, 4.0]), 8.0),)
    return TrimmedSurface(surface, outer=outer, holes=holes)


def _relaxation_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # a free-form wave: a saddle with a bump
    return (6.0 + 0.004 * (x**2 - y**2) + 2.5 * np.exp(-((x - 5.0) ** 2 + (y - 3.0) ** 2) / 60.0)
            + 0.8 * np.sin(x / 6.0))


def _build_relaxation_example() -> TrimmedSurface:
    from gridkit.trim import TrimmedSurface

    ku = _uniform_knots(-20.0, 20.0, 6)
    kv = _uniform_knots(-15.0, 15.0, 5)
    surface = _fit_height_surface(_relaxation_height, ku, kv)
    return TrimmedSurface(surface, outer=None, holes=())


_BUILTINS: dict[str, tuple[Callable[[], TrimmedSurface], str]] = {
    "british_museum": (
        _build_british_museum,
        "British Museum Great Court roof (Williams' function, 73.25 m x 97.15 m, "
        "Reading Room r = 22.245 m)"),
    "crescent": (
        _build_crescent,
        "crescent shell 48 m x 60 m with three holes (our design, paper Figs 8-18)"),
    "stadium": (
        _build_stadium,
        "stadium canopy, non-convex outline 239 m x 166 m, four voids (our design, Figs 42-46)"),
    "round_hole": (
        _build_round_hole,
        "free-form roof 80 m x 61 m with one round hole r = 8 m (our design, Figs 47-50)"),
    "relaxation_example": (
        _build_relaxation_example,
        "untrimmed free-form surface 40 m x 30 m (our design, Figs 20-22)"),
}


def builtin_names() -> tuple[str, ...]:
    """Names of the built-in case surfaces, in a fixed order."""
    return tuple(_BUILTINS)


def builtin_description(name: str) -> str:
    """One-line description of the built-in surface ``name``."""
    _check_builtin_name(name)
    return _BUILTINS[name][1]


def _check_builtin_name(name: Any) -> None:
    if not isinstance(name, str) or name not in _BUILTINS:
        raise CaseError(f"unknown built-in surface {name!r}; valid names: "
                        + ", ".join(_BUILTINS))


@cache
def _builtin_cached(name: str) -> TrimmedSurface:
    return _BUILTINS[name][0]()


def builtin_surface(name: str) -> TrimmedSurface:
    """The built-in trimmed surface ``name`` (see :func:`builtin_names`).

    The surfaces are built once per process (the British Museum fit takes a few hundredths of a
    second) and shared: they are immutable values.

    Raises
    ------
    CaseError
        If ``name`` is not a built-in surface.
    """
    _check_builtin_name(name)
    return _builtin_cached(name)


# ======================================================================================
# case files
# ======================================================================================
#: every output format a case may ask for; json, csv are always written, html on request
OUTPUT_FORMATS: tuple[str, ...] = (
    "json", "csv", "html", "step", "iges", "brep", "stl", "obj", "dxf",
)
_EXCHANGE_FORMATS = {"step": ".step", "iges": ".iges", "brep": ".brep", "stl": ".stl",
                     "obj": ".obj", "dxf": ".dxf"}
_SURFACE_FILE_SUFFIXES = (".step", ".stp", ".iges", ".igs", ".brep")
_PATTERNS = ("quad", "triangle")
#: points of a ``points_xyz`` guide must lie this close to the surface (m)
_XYZ_GUIDE_TOLERANCE = 0.01

_TOP_KEYS = {"name": True, "description": False, "surface": True, "boundary": False,
             "guides": True, "grid": True, "relax": False, "output": False}
_NURBS_SURFACE_KEYS = ("degree_u", "degree_v", "knots_u", "knots_v", "control_points",
                       "weights")
_SURFACE_KEYS = ("builtin", "file", "face", *_NURBS_SURFACE_KEYS)
_BOUNDARY_KEYS = ("outer", "holes")
_LOOP_KINDS = ("polyline", "circle", "nurbs")
_GUIDE_KINDS = ("polyline", "nurbs", "points_xyz")
_GRID_KEYS = ("rod_length", "pattern", "merge_tolerance", "resolution", "guide_smoothing")
# relaxation keys: the set plus the remaining RelaxParams fields
_RELAX_FLOAT_KEYS = ("k_spring", "k_curve", "k_surface", "e1", "e2", "damping", "dt", "mass",
                     "tolerance", "k_spring_initial")
_RELAX_INT_KEYS = ("iterations", "initial_iterations")
#: upper bound of relax.iterations and relax.initial_iterations (relax preallocates one history
#: value per iteration; 10 million is hours of relaxation on any grid a case can describe)
_MAX_RELAX_ITERATIONS = 10_000_000
_RELAX_BOOL_KEYS = ("fix_corners", "project", "pull_cap", "prevent_folds")
_RELAX_CHOICE_KEYS = ("diagonal_rest", "cut_rest")  # "rod" (the paper's) or "initial"
_RELAX_KEYS = ("enabled", *_RELAX_FLOAT_KEYS, *_RELAX_INT_KEYS, *_RELAX_BOOL_KEYS,
               *_RELAX_CHOICE_KEYS)
_OUTPUT_KEYS = ("formats",)


@dataclass(frozen=True)
class Case:
    """One validated run of the pipeline (what a case file describes).

    Attributes
    ----------
    name : str
        Human-readable name of the case.
    path : pathlib.Path or None
        The case file, or None for a case built from a dict.
    trimmed : TrimmedSurface
        The trimmed surface (uv loops).
    guides : tuple of Guide
        One or two guide-lines (one: single-family pattern; two: quadrilaterals).
    rod_length : float
        Target member length l (m).
    pattern : str
        ``"quad"`` or ``"triangle"``.
    relax_enabled : bool
        Whether :func:`gridkit.relax.relax` runs after generation.
    relax_params : RelaxParams
        Relaxation parameters.
    output_formats : tuple of str
        Requested formats (subset of :data:`OUTPUT_FORMATS`).
    merge_tolerance : float
        Node merge tolerance as a fraction of ``rod_length`` (passed to ``generate``).
    resolution : tuple of int or None
        Flattening lattice ``(N, M)``, or None for the flattening module's default.
    description : str
        Optional free text.
    guide_smoothing : "auto" or float
        Knot spacing (m) of the least-squares cubic that replaces each guide once mapped to the
        flat plane (0: never); ``"auto"``: only if the guides as mapped fold when advanced
        (passed to :func:`gridkit.generate.generate`).
    surface_file : pathlib.Path or None
        The CAD file the surface was read from (``surface.file``), if any.
    """

    name: str
    path: Path | None
    trimmed: TrimmedSurface
    guides: tuple[Guide, ...]
    rod_length: float
    pattern: str
    relax_enabled: bool
    relax_params: RelaxParams
    output_formats: tuple[str, ...]
    merge_tolerance: float = 0.3
    resolution: tuple[int, int] | None = None
    description: str = field(default="")
    guide_smoothing: str | float = "auto"
    surface_file: Path | None = None


class _Ctx:
    """Where a value came from, for error messages: ``<file>: <key>: <problem>``."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.label = str(path) if path is not None else "<case dict>"
        self.base = path.parent if path is not None else Path.cwd()

    def error(self, key: str, message: str) -> CaseError:
        return CaseError(f"{self.label}: {key}: {message}" if key else f"{self.label}: {message}")


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__


def _table(ctx: _Ctx, value: Any, key: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ctx.error(key, f"must be a table, got {_type_name(value)}")
    return value


def _check_keys(ctx: _Ctx, table: Mapping[str, Any], allowed: Sequence[str], key: str) -> None:
    for k in table:
        if k not in allowed:
            where = f"{key}.{k}" if key else str(k)
            raise ctx.error(where, "unknown key; valid keys here: " + ", ".join(allowed))


def _number(ctx: _Ctx, value: Any, key: str, *, positive: bool = False,
            minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.error(key, f"must be a number, got {_type_name(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ctx.error(key, f"must be finite, got {value!r}")
    if positive and x <= 0:
        raise ctx.error(key, f"must be > 0, got {value!r}")
    if minimum is not None and x < minimum:
        raise ctx.error(key, f"must be >= {minimum}, got {value!r}")
    return x


def _integer(ctx: _Ctx, value: Any, key: str, minimum: int,
             maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ctx.error(key, f"must be an integer >= {minimum}, got {_type_name(value)}")
    if value < minimum:
        raise ctx.error(key, f"must be an integer >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ctx.error(key, f"must be an integer in [{minimum}, {maximum}], got {value}")
    return int(value)


def _boolean(ctx: _Ctx, value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ctx.error(key, f"must be true or false, got {_type_name(value)}")
    return value


def _string(ctx: _Ctx, value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise ctx.error(key, f"must be a string, got {_type_name(value)}")
    return value


def _numeric_array(ctx: _Ctx, value: Any, key: str, shape: tuple[int | None, ...],
                   what: str) -> np.ndarray:
    """A nested list of numbers with the given shape (None = any length >= 1)."""

    def bad() -> CaseError:
        return ctx.error(key, f"must be {what}")

    def walk(v: Any, depth: int) -> None:
        if depth == len(shape):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise bad()
            return
        if not isinstance(v, list) or not v:
            raise bad()
        if shape[depth] is not None and len(v) != shape[depth]:
            raise bad()
        for item in v:
            walk(item, depth + 1)

    walk(value, 0)
    try:
        arr = np.array(value, dtype=float)
    except ValueError:  # ragged
        raise bad() from None
    if arr.ndim != len(shape):
        raise bad()
    if not np.all(np.isfinite(arr)):
        raise ctx.error(key, "contains a non-finite number; all values must be finite")
    return arr


def _wrap(ctx: _Ctx, key: str, exc: GridkitError) -> CaseError:
    return ctx.error(key, str(exc))


# --- surface --------------------------------------------------------------------------
def _parse_nurbs_surface(ctx: _Ctx, table: Mapping[str, Any]) -> NurbsSurface:
    from gridkit.nurbs import NurbsSurface

    for k in _NURBS_SURFACE_KEYS[:-1]:
        if k not in table:
            raise ctx.error(f"surface.{k}", "missing; an explicit NURBS surface needs degree_u, "
                            "degree_v, knots_u, knots_v and control_points (weights optional)")
    du = _integer(ctx, table["degree_u"], "surface.degree_u", 1)
    dv = _integer(ctx, table["degree_v"], "surface.degree_v", 1)
    ku = _numeric_array(ctx, table["knots_u"], "surface.knots_u", (None,),
                        "an array of numbers (a full clamped knot vector)")
    kv = _numeric_array(ctx, table["knots_v"], "surface.knots_v", (None,),
                        "an array of numbers (a full clamped knot vector)")
    cps = _numeric_array(ctx, table["control_points"], "surface.control_points",
                         (None, None, 3), "nu rows of nv [x, y, z] points (metres)")
    weights = None
    if "weights" in table:
        weights = _numeric_array(ctx, table["weights"], "surface.weights", (None, None),
                                 "nu rows of nv positive numbers")
    try:
        return NurbsSurface(du, dv, ku, kv, cps, weights)
    except GridkitError as exc:
        raise _wrap(ctx, "surface", exc) from None


def _surface_file_path(ctx: _Ctx, table: Mapping[str, Any]) -> Path | None:
    """The resolved ``surface.file`` of an already validated [surface] table, or None."""
    if "file" not in table:
        return None
    path = Path(table["file"]).expanduser()
    return path if path.is_absolute() else ctx.base / path


def _parse_surface(ctx: _Ctx, value: Any) -> TrimmedSurface:
    from gridkit.trim import TrimmedSurface

    table = _table(ctx, value, "surface")
    _check_keys(ctx, table, _SURFACE_KEYS, "surface")
    modes = [m for m, present in (("builtin", "builtin" in table), ("file", "file" in table),
                                  ("explicit NURBS", any(k in table for k in
                                                         _NURBS_SURFACE_KEYS)))
             if present]
    if len(modes) != 1:
        found = " and ".join(modes) if modes else "none of them"
        raise ctx.error("surface", f"needs exactly one of builtin = \"NAME\", file = \"PATH\" "
                        f"or an explicit NURBS (degree_u, degree_v, knots_u, knots_v, "
                        f"control_points); found {found}")
    if "face" in table and "file" not in table:
        raise ctx.error("surface.face", "only valid together with surface.file")
    if "builtin" in table:
        name = _string(ctx, table["builtin"], "surface.builtin")
        if name not in _BUILTINS:
            raise ctx.error("surface.builtin", f"unknown built-in surface {name!r}; valid "
                            "names: " + ", ".join(_BUILTINS))
        return builtin_surface(name)
    if "file" in table:
        raw = _string(ctx, table["file"], "surface.file")
        face = None
        if "face" in table:
            face = _integer(ctx, table["face"], "surface.face", 0)
        path = _surface_file_path(ctx, table)
        assert path is not None
        if path.suffix.lower() not in _SURFACE_FILE_SUFFIXES:
            raise ctx.error("surface.file", f"{raw!r} is not a STEP, IGES or BREP file; valid "
                            "suffixes: " + ", ".join(_SURFACE_FILE_SUFFIXES))
        if path.is_dir():
            raise ctx.error("surface.file", f"{str(path)!r} is a directory; give the STEP, "
                            "IGES or BREP file in it")
        if not path.is_file():
            raise ctx.error("surface.file", f"no such file {str(path)!r}")
        try:
            from gridkit import exchange
        except ImportError as exc:
            raise ctx.error("surface.file", f"CAD import is unavailable ({exc})") from None
        try:
            return exchange.read_surface(path, face=face)
        except GridkitError as exc:
            raise _wrap(ctx, "surface.file", exc) from None
    surface = _parse_nurbs_surface(ctx, table)
    try:
        return TrimmedSurface(surface)
    except GridkitError as exc:
        raise _wrap(ctx, "surface", exc) from None


# --- trimming loops -------------------------------------------------------------------
def _parse_curve(ctx: _Ctx, value: Any, key: str, kinds: Sequence[str]) -> Any:
    """A 2D loop or guide: returns (kind, NurbsCurve or (k, 2) array)."""
    from gridkit.nurbs import NurbsCurve

    table = _table(ctx, value, key)
    present = [k for k in table if k in kinds]
    _check_keys(ctx, table, kinds, key)
    if len(present) != 1:
        raise ctx.error(key, "needs exactly one of " + ", ".join(kinds)
                        + (f"; found {' and '.join(present)}" if present else ""))
    kind = present[0]
    sub = f"{key}.{kind}"
    if kind == "polyline":
        pts = _numeric_array(ctx, table[kind], sub, (None, 2), "an array of [u, v] points")
        return kind, pts
    if kind == "points_xyz":
        pts = _numeric_array(ctx, table[kind], sub, (None, 3),
                             "an array of [x, y, z] points (metres) on the surface")
        if len(pts) < 2:
            raise ctx.error(sub, "needs at least 2 points")
        return kind, pts
    if kind == "circle":
        c = _table(ctx, table[kind], sub)
        _check_keys(ctx, c, ("center", "radius"), sub)
        for k in ("center", "radius"):
            if k not in c:
                raise ctx.error(f"{sub}.{k}", "missing; a circle needs center = [u, v] and "
                                "radius = r")
        center = _numeric_array(ctx, c["center"], f"{sub}.center", (2,), "[u, v]")
        radius = _number(ctx, c["radius"], f"{sub}.radius", positive=True)
        return kind, NurbsCurve.circle(center, radius)
    # nurbs
    n = _table(ctx, table[kind], sub)
    _check_keys(ctx, n, ("degree", "knots", "control_points", "weights"), sub)
    for k in ("degree", "knots", "control_points"):
        if k not in n:
            raise ctx.error(f"{sub}.{k}", "missing; a NURBS curve needs degree, knots and "
                            "control_points (weights optional)")
    degree = _integer(ctx, n["degree"], f"{sub}.degree", 1)
    knots = _numeric_array(ctx, n["knots"], f"{sub}.knots", (None,),
                           "an array of numbers (a full clamped knot vector)")
    cps = _numeric_array(ctx, n["control_points"], f"{sub}.control_points", (None, 2),
                         "an array of [u, v] points")
    weights = None
    if "weights" in n:
        weights = _numeric_array(ctx, n["weights"], f"{sub}.weights", (None,),
                                 "an array of positive numbers")
    try:
        return kind, NurbsCurve(degree, knots, cps, weights)
    except GridkitError as exc:
        raise _wrap(ctx, sub, exc) from None


def _curve_uv(curve: Any, count: int = 400) -> np.ndarray:
    if isinstance(curve, np.ndarray):
        return curve
    t0, t1 = curve.domain
    return curve.evaluate(np.linspace(t0, t1, count))


def _ring_polygon(uv: np.ndarray) -> Any:
    import shapely

    return shapely.Polygon(uv).buffer(0) if len(uv) >= 3 else shapely.Polygon()


def _parse_boundary(ctx: _Ctx, value: Any, trimmed: TrimmedSurface) -> TrimmedSurface:
    table = _table(ctx, value, "boundary")
    _check_keys(ctx, table, _BOUNDARY_KEYS, "boundary")
    (u0, u1), (v0, v1) = trimmed.surface.domain
    tol = 1e-9 * max(u1 - u0, v1 - v0)

    def in_domain(uv: np.ndarray, key: str) -> None:
        bad = ((uv[:, 0] < u0 - tol) | (uv[:, 0] > u1 + tol)
               | (uv[:, 1] < v0 - tol) | (uv[:, 1] > v1 + tol))
        if bad.any():
            p = uv[int(np.argmax(bad))]
            raise ctx.error(key, f"leaves the surface's uv domain [{u0:g}, {u1:g}] x "
                            f"[{v0:g}, {v1:g}] (at u = {p[0]:.6g}, v = {p[1]:.6g})")

    outer: Any = trimmed.loops[0]
    outer_uv = trimmed.loop_uv(0)
    if "outer" in table:
        _, outer = _parse_curve(ctx, table["outer"], "boundary.outer", _LOOP_KINDS)
        if isinstance(outer, np.ndarray) and len(outer) < 3:
            raise ctx.error("boundary.outer.polyline", "needs at least 3 points")
        outer_uv = _curve_uv(outer)
        in_domain(outer_uv, "boundary.outer")
        # the outer loop alone first, so its own fault (open, self-intersecting) is reported
        # against boundary.outer, not as a hole "outside" a broken outline
        try:
            _trimmed_from(trimmed.surface, outer, ())
        except GridkitError as exc:
            raise _wrap(ctx, "boundary.outer", exc) from None
    holes: tuple[Any, ...] = tuple(trimmed.holes)
    if "holes" in table:
        raw = table["holes"]
        if not isinstance(raw, list):
            raise ctx.error("boundary.holes", f"must be an array of loop tables, got "
                            f"{_type_name(raw)}")
        parsed = []
        for i, item in enumerate(raw):
            key = f"boundary.holes[{i}]"
            _, hole = _parse_curve(ctx, item, key, _LOOP_KINDS)
            if isinstance(hole, np.ndarray) and len(hole) < 3:
                raise ctx.error(f"{key}.polyline", "needs at least 3 points")
            in_domain(_curve_uv(hole), key)
            parsed.append(hole)
        holes = tuple(parsed)
    # holes inside the outline and pairwise disjoint, named by their key
    outer_poly = _ring_polygon(outer_uv)
    hole_polys = [_ring_polygon(_curve_uv(h)) for h in holes]
    for i, hp in enumerate(hole_polys):
        key = f"boundary.holes[{i}]"
        if not hp.within(outer_poly):
            raise ctx.error(key, "is not inside the outer loop; every hole must lie strictly "
                            "inside boundary.outer")
        for j in range(i):
            if hp.intersects(hole_polys[j]):
                raise ctx.error(key, f"overlaps boundary.holes[{j}]; holes must be disjoint")
    try:
        return _trimmed_from(trimmed.surface, outer, holes)
    except GridkitError as exc:
        raise _boundary_error(ctx, exc) from None


def _trimmed_from(surface: NurbsSurface, outer: Any, holes: Sequence[Any]) -> TrimmedSurface:
    """TrimmedSurface from parsed loops (NurbsCurve or (k, 2) polyline arrays)."""
    from gridkit.trim import TrimmedSurface

    if isinstance(outer, np.ndarray) or any(isinstance(h, np.ndarray) for h in holes):
        return TrimmedSurface.from_uv(surface, outer=outer, holes=tuple(holes))
    return TrimmedSurface(surface, outer=outer, holes=tuple(holes))


def _boundary_error(ctx: _Ctx, exc: GridkitError) -> CaseError:
    """A TrimError in the case file's words: TrimError's "hole k" (loop k, 1-based) is
    ``boundary.holes[k-1]``, its "outer loop" ``boundary.outer``."""
    import re

    text = re.sub(r"\bhole (\d+)\b", lambda m: f"boundary.holes[{int(m.group(1)) - 1}]",
                  str(exc))
    first = re.search(r"boundary\.holes\[\d+\]|\bouter loop\b", text)
    key = "boundary"
    if first is not None:
        key = first.group(0) if first.group(0).startswith("boundary") else "boundary.outer"
        if text.startswith(key + " "):
            text = text[len(key) + 1:]
    return ctx.error(key, text)


# --- guides ---------------------------------------------------------------------------
def _parse_guides(ctx: _Ctx, value: Any, trimmed: TrimmedSurface) -> tuple[Guide, ...]:
    from gridkit.guides import Guide

    if not isinstance(value, list):
        raise ctx.error("guides", f"must be an array of tables ([[guides]]), got "
                        f"{_type_name(value)}")
    if not 1 <= len(value) <= 2:
        raise ctx.error("guides", f"needs one or two [[guides]] tables, got {len(value)}")
    (u0, u1), (v0, v1) = trimmed.surface.domain
    tol = 1e-9 * max(u1 - u0, v1 - v0)
    guides = []
    for i, item in enumerate(value):
        key = f"guides[{i}]"
        kind, curve = _parse_curve(ctx, item, key, _GUIDE_KINDS)
        if kind == "polyline" and len(curve) < 2:
            raise ctx.error(f"{key}.polyline", "needs at least 2 points")
        if kind in ("polyline", "nurbs"):
            uv = _curve_uv(curve)
            bad = ((uv[:, 0] < u0 - tol) | (uv[:, 0] > u1 + tol)
                   | (uv[:, 1] < v0 - tol) | (uv[:, 1] > v1 + tol))
            if bad.any():
                p = uv[int(np.argmax(bad))]
                raise ctx.error(f"{key}.{kind}", f"leaves the surface's uv domain "
                                f"[{u0:g}, {u1:g}] x [{v0:g}, {v1:g}] (at u = {p[0]:.6g}, "
                                f"v = {p[1]:.6g}); guides must stay inside it")
            space = "uv"
        else:
            space = "xyz"
            _, _, dist = trimmed.surface.closest_points(curve)
            if np.max(dist) > _XYZ_GUIDE_TOLERANCE:
                i = int(np.argmax(dist))
                raise ctx.error(f"{key}.points_xyz", f"point {i} is {dist[i]:.3g} m from the "
                                f"surface; sketched points must lie within "
                                f"{_XYZ_GUIDE_TOLERANCE:g} m of it")
        try:
            guides.append(Guide(curve, space=space))
        except GridkitError as exc:
            raise _wrap(ctx, f"{key}.{kind}", exc) from None
    return tuple(guides)


# --- grid, relax, output --------------------------------------------------------------
def _parse_grid(ctx: _Ctx, value: Any
                ) -> tuple[float, str, float, tuple[int, int] | None, str | float]:
    table = _table(ctx, value, "grid")
    _check_keys(ctx, table, _GRID_KEYS, "grid")
    if "rod_length" not in table:
        raise ctx.error("grid.rod_length", "missing; give the target member length in metres, "
                        "e.g. rod_length = 2.0")
    rod = _number(ctx, table["rod_length"], "grid.rod_length")
    if rod <= 0:
        raise ctx.error("grid.rod_length", f"must be a positive length in metres, got {rod:g}")
    pattern = _string(ctx, table.get("pattern", "quad"), "grid.pattern")
    if pattern not in _PATTERNS:
        raise ctx.error("grid.pattern", f"must be \"quad\" or \"triangle\", got {pattern!r}")
    merge = 0.3
    if "merge_tolerance" in table:
        merge = _number(ctx, table["merge_tolerance"], "grid.merge_tolerance")
        # generate's bound: at 0.5 or more two regular nodes (one rod length apart) would merge
        if not 0.0 <= merge < 0.5:
            raise ctx.error("grid.merge_tolerance", f"is a fraction of rod_length and must be "
                            f"in [0, 0.5), got {merge:g}")
    resolution = None
    if "resolution" in table:
        res = table["resolution"]
        if (not isinstance(res, list) or len(res) != 2
                or any(isinstance(r, bool) or not isinstance(r, int) or r < 2 for r in res)):
            raise ctx.error("grid.resolution", "must be [N, M], two integers >= 2 (flattening "
                            "lattice cells)")
        resolution = (int(res[0]), int(res[1]))
    smoothing: str | float = "auto"
    if "guide_smoothing" in table:
        raw = table["guide_smoothing"]
        if raw != "auto":
            if isinstance(raw, str):
                raise ctx.error("grid.guide_smoothing", f"must be \"auto\" or a length in "
                                f"metres >= 0, got {raw!r}")
            smoothing = _number(ctx, raw, "grid.guide_smoothing", minimum=0.0)
    return rod, pattern, merge, resolution, smoothing


def _parse_relax(ctx: _Ctx, value: Any) -> tuple[bool, RelaxParams]:
    from gridkit.relax import RelaxParams

    table = _table(ctx, value, "relax") if value is not None else {}
    _check_keys(ctx, table, _RELAX_KEYS, "relax")
    enabled = _boolean(ctx, table.get("enabled", True), "relax.enabled")
    kwargs: dict[str, Any] = {}
    for k in _RELAX_FLOAT_KEYS:
        if k in table:
            kwargs[k] = _number(ctx, table[k], f"relax.{k}")
    for k in _RELAX_INT_KEYS:
        if k in table:
            kwargs[k] = _integer(ctx, table[k], f"relax.{k}", 1 if k == "iterations" else 0,
                                 _MAX_RELAX_ITERATIONS)
    for k in _RELAX_BOOL_KEYS:
        if k in table:
            kwargs[k] = _boolean(ctx, table[k], f"relax.{k}")
    for k in _RELAX_CHOICE_KEYS:
        if k in table:
            kwargs[k] = _string(ctx, table[k], f"relax.{k}")
            if kwargs[k] not in ("rod", "initial"):
                raise ctx.error(f"relax.{k}", f'must be "rod" or "initial", got {kwargs[k]!r}')
    try:
        params = RelaxParams(**kwargs)
    except GridkitError as exc:
        import re

        m = re.search(r"RelaxParams\.(\w+)", str(exc))
        key = f"relax.{m.group(1)}" if m and m.group(1) in _RELAX_KEYS else "relax"
        raise _wrap(ctx, key, exc) from None
    return enabled, params


def _parse_output(ctx: _Ctx, value: Any) -> tuple[str, ...]:
    if value is None:
        return ("json", "csv", "html")
    table = _table(ctx, value, "output")
    _check_keys(ctx, table, _OUTPUT_KEYS, "output")
    raw = table.get("formats", ["json", "csv", "html"])
    if not isinstance(raw, list) or any(not isinstance(f, str) for f in raw):
        raise ctx.error("output.formats", "must be an array of format names; valid: "
                        + ", ".join(OUTPUT_FORMATS))
    out: list[str] = []
    for f in raw:
        name = f.lower().lstrip(".")
        name = {"stp": "step", "igs": "iges"}.get(name, name)
        if name not in OUTPUT_FORMATS:
            raise ctx.error("output.formats", f"unknown format {f!r}; valid: "
                            + ", ".join(OUTPUT_FORMATS))
        if name not in out:
            out.append(name)
    return tuple(out)


def case_from_dict(data: Mapping[str, Any], path: str | os.PathLike[str] | None = None) -> Case:
    """Validate a parsed case (the TOML document as a dict) and build the :class:`Case`.

    Parameters
    ----------
    data : mapping
        The case document (see ``docs/case-format.md``).
    path : path-like, optional
        The file it came from: used in error messages and to resolve relative paths
        (the current directory when None).

    Raises
    ------
    CaseError
        ``"<file>: <key>: <what is wrong; what would be valid>"`` for any missing, unknown,
        mistyped or invalid key, a hole outside the outline, a guide outside the domain, a
        non-positive rod length, or a surface that cannot be built.
    """
    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise CaseError(f"case_from_dict: path must be None or the path (str or os.PathLike) "
                        f"of the case file, got {type(path).__name__}")
    ctx = _Ctx(Path(path) if path is not None else None)
    if not isinstance(data, Mapping):
        raise ctx.error("", f"a case must be a table of keys, got {_type_name(data)}")
    _check_keys(ctx, data, tuple(_TOP_KEYS), "")
    for k, required in _TOP_KEYS.items():
        if required and k not in data:
            hint = {"name": "name = \"...\"", "surface": "a [surface] table",
                    "guides": "guides as an array of tables: one or two [[guides]] tables",
                    "grid": "a [grid] table with rod_length"}[k]
            # a top-level key written after a [table] header belongs to that table
            where = next((t for t, v in data.items() if isinstance(v, Mapping) and k in v),
                         None)
            if where is not None:
                raise ctx.error(k, f"missing at the top level; got {where}.{k} = "
                                f"{_type_name(data[where][k])} instead (a key after the "
                                f"[{where}] header belongs to that table); a case needs {hint}")
            raise ctx.error(k, f"missing; a case needs {hint}")
    name = _string(ctx, data["name"], "name")
    description = _string(ctx, data.get("description", ""), "description")
    # cheap checks first, so an error in [grid] / [relax] / [output] costs no surface build
    rod, pattern, merge, resolution, smoothing = _parse_grid(ctx, data["grid"])
    relax_enabled, relax_params = _parse_relax(ctx, data.get("relax"))
    formats = _parse_output(ctx, data.get("output"))
    trimmed = _parse_surface(ctx, data["surface"])
    surface_file = _surface_file_path(ctx, data["surface"])
    if "boundary" in data:
        trimmed = _parse_boundary(ctx, data["boundary"], trimmed)
    guides = _parse_guides(ctx, data["guides"], trimmed)
    return Case(name=name, path=ctx.path, trimmed=trimmed, guides=guides, rod_length=rod,
                pattern=pattern, relax_enabled=relax_enabled, relax_params=relax_params,
                output_formats=formats, merge_tolerance=merge, resolution=resolution,
                description=description, guide_smoothing=smoothing,
                surface_file=surface_file)


def load_case(path: str | os.PathLike[str]) -> Case:
    """Read and validate a TOML case file.

    Relative paths inside the file (``surface.file``) resolve against the file's directory.

    Raises
    ------
    CaseError
        If the file cannot be read, is not valid TOML, or fails validation
        (:func:`case_from_dict`); the message names the file and the key.
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]

    if not isinstance(path, (str, os.PathLike)):
        raise CaseError(f"load_case: path must be the path (str or os.PathLike) of a TOML case "
                        f"file, got {type(path).__name__}")
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CaseError(f"{p}: cannot read the case file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise CaseError(f"{p}: not a UTF-8 text file; a case file is TOML text") from None
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{p}: not valid TOML ({exc})") from None
    return case_from_dict(data, p.resolve())


# ======================================================================================
# running a case
# ======================================================================================
_CORE_FILES = ("grid.json", "metrics.json", "nodes.csv", "members.csv")
#: every file name a run can write into its output directory; a successful run removes those
#: of them it did not write this time (left by an earlier run), and never any other file
_OUTPUT_NAMES = frozenset({*_CORE_FILES, "grid_unrelaxed.json", "grid.html",
                           *("grid" + ext for ext in _EXCHANGE_FORMATS.values())})


def _jsonable(value: Any) -> Any:
    """Plain JSON types (NaN and inf as null) from numpy scalars, arrays, dicts and lists."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def _nodes_csv(grid: Grid) -> str:
    from gridkit.grid import NODE_ROLE_NAMES

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "x", "y", "z", "u", "v", "role", "loop", "fixed"])
    for i in range(grid.n_nodes):
        x, y, z = grid.xyz[i]
        u, v = grid.uv[i]
        w.writerow([i, repr(float(x)), repr(float(y)), repr(float(z)), repr(float(u)),
                    repr(float(v)), NODE_ROLE_NAMES[int(grid.node_roles[i])],
                    int(grid.node_loops[i]), int(bool(grid.fixed[i]))])
    return buf.getvalue()


def _members_csv(grid: Grid) -> str:
    from gridkit.grid import EDGE_ROLE_NAMES

    lengths = grid.edge_lengths()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "node_i", "node_j", "length", "role", "line"])
    for k in range(grid.n_edges):
        i, j = grid.edges[k]
        w.writerow([k, int(i), int(j), repr(float(lengths[k])),
                    EDGE_ROLE_NAMES[int(grid.edge_roles[k])], int(grid.edge_lines[k])])
    return buf.getvalue()


def _html(grid: Grid, trimmed: TrimmedSurface, title: str) -> tuple[str, str]:
    """The interactive view: gridkit.viz.grid_figure, or a minimal plotly figure if viz is absent.

    Returns the HTML text and which figure was used (``"viz"`` or ``"fallback"``).
    """
    try:
        from gridkit import viz
    except ImportError:
        viz = None  # type: ignore[assignment]
    if viz is not None and hasattr(viz, "grid_figure"):
        fig = viz.grid_figure(grid, trimmed)
        source = "viz"
    else:  # minimal view of our own: members as NaN-separated segments
        import plotly.graph_objects as go

        seg = np.full((grid.n_edges, 3, 3), np.nan)
        seg[:, 0] = grid.xyz[grid.edges[:, 0]]
        seg[:, 1] = grid.xyz[grid.edges[:, 1]]
        seg = seg.reshape(-1, 3)
        fig = go.Figure(go.Scatter3d(x=seg[:, 0], y=seg[:, 1], z=seg[:, 2], mode="lines",
                                     name="members"))
        fig.update_layout(scene={"aspectmode": "data"})
        source = "fallback"
    fig.update_layout(title=title)
    return fig.to_html(include_plotlyjs=True, full_html=True), source


def _write_outputs(out: Path, texts: Mapping[str, str],
                   exports: Sequence[tuple[str, Callable[[Path], None]]],
                   label: str = "<case dict>",
                   keep: frozenset[str] = frozenset()) -> dict[str, Path]:
    """Write every output into a temporary directory beside ``out``, then move it into place.

    All or nothing: every target is checked first (an output name that is a directory in
    ``out`` is bad input); a new ``out`` is created by one ``rename`` of the finished temporary
    directory; into an existing directory every file is moved with ``os.replace`` (atomic per
    file) after its original was kept aside (a hard link, else a move, inside the temporary
    directory), and if any move fails every file already moved is put back. On any failure the
    temporary directory is removed and ``out`` holds exactly what it held before.

    Stale outputs: in an existing ``out``, the files of :data:`_OUTPUT_NAMES` that this run does
    not write (``grid_unrelaxed.json`` of an earlier relaxed run, ``grid.stl`` of an earlier run
    with more formats, ...) are removed as part of the same move (kept aside with the
    originals and put back if anything fails), so ``out`` never mixes two runs. Only regular
    files of those names are removed, and never a name in ``keep`` (the case file or surface
    file when it lies in ``out`` under such a name); any other file is never touched.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CaseError(f"{out}: the output directory is a file; the outputs need a directory "
                        "(an existing one, or a new path to create)")
    names = sorted({*texts, *(name for name, _ in exports)})
    if out.is_dir():
        for name in names:
            target = out / name
            if target.is_dir() or (os.path.lexists(target) and not target.is_file()):
                kind = "a directory" if target.is_dir() else "not a regular file"
                raise CaseError(f"{target}: is {kind}, where the output file {name} goes; "
                                "remove or rename it, or choose another output directory")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        # not tempfile.mkdtemp: its 0700 mode would become the output directory's mode
        tmp = parent / f".{out.name}.tmp-{secrets.token_hex(6)}"
        tmp.mkdir()
    except OSError as exc:
        raise CaseError(f"{out}: cannot create the output directory "
                        f"({exc.strerror or exc})") from None
    keep_tmp = False
    try:
        for name, text in texts.items():
            (tmp / name).write_text(text, encoding="utf-8")
        for name, write in exports:
            try:
                write(tmp / name)
            except GridkitError as exc:
                # name the final place, not the temporary directory
                message = str(exc).replace(str(tmp / name), str(out / name))
                raise type(exc)(f"{label}: output.formats: {message}") from exc
        try:
            if not out.exists():
                os.rename(tmp, out)
            else:
                stale = sorted(name for name in _OUTPUT_NAMES - set(names) - keep
                               if (out / name).is_file() and not (out / name).is_symlink())
                try:
                    _move_into(tmp, out, names, stale)
                except CaseError:  # the rollback failed: the originals are kept in tmp
                    keep_tmp = True
                    raise
                shutil.rmtree(tmp)
        except OSError as exc:  # like "cannot create": the place, not the run, is at fault
            raise CaseError(f"{out}: cannot move the outputs into the output directory "
                            f"({exc.strerror or exc}); it is unchanged") from exc
    except BaseException:
        if not keep_tmp:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {name: out / name for name in names}


def _same_directory(source: Path, out: Path) -> bool:
    """Whether the file ``source`` lies directly in the directory ``out`` (False if unknown)."""
    try:
        return source.resolve().parent == out.resolve()
    except OSError:
        return False


def _move_into(tmp: Path, out: Path, names: Sequence[str],
               stale: Sequence[str] = ()) -> None:
    """Move ``tmp/<name>`` over ``out/<name>`` for every name, then remove ``out/<name>`` for
    every stale name, all or nothing.

    Each original is first kept in ``tmp/.previous/`` (a hard link, so ``out/<name>`` never
    goes missing; a move where hard links are not available); a stale file is moved there. If
    a move fails, the files already moved are taken back out and the originals (stale ones
    too) put back, and the OSError is raised.

    Raises
    ------
    CaseError
        If the rollback itself failed: the message says where the originals are kept.
    """
    previous = tmp / ".previous"
    previous.mkdir()
    kept: dict[str, str] = {}   # name -> "link" (original still in out) or "moved"
    moved: list[str] = []       # names whose new file is in out
    removed: list[str] = []     # stale names moved out of out into previous
    try:
        for name in names:
            target = out / name
            if os.path.lexists(target):
                try:
                    os.link(target, previous / name, follow_symlinks=False)
                    kept[name] = "link"
                except OSError:
                    os.replace(target, previous / name)
                    kept[name] = "moved"
            os.replace(tmp / name, target)
            moved.append(name)
        for name in stale:
            os.replace(out / name, previous / name)
            removed.append(name)
    except BaseException:
        try:
            for name in reversed(removed):
                os.replace(previous / name, out / name)
            for name in reversed(names):
                target = out / name
                if name in moved and name not in kept:
                    os.unlink(target)
                elif name in moved or kept.get(name) == "moved":
                    os.replace(previous / name, target)
        except OSError as exc:
            raise CaseError(f"{out}: cannot put the previous outputs back after a failed "
                            f"move ({exc.strerror or exc}); they are kept in {previous}"
                            ) from exc
        raise


def _generate(case: Case, flattening: Any) -> tuple[Grid, dict[str, Any] | None]:
    """generate() for the case, with the guide smoothing of ``case.guide_smoothing``.

    The smoothing itself is :func:`gridkit.generate.generate`'s ``guide_smoothing`` (``"auto"``:
    the guides as mapped, and only if their offsets fold, least-squares cubics with knots 1/8,
    then 1/4, then 1/2 of their length apart; a number: that knot spacing in metres; 0: never).
    Its report (knot spacing used and largest deviation from the mapped guide, per guide) goes
    into ``metrics.json``; the GuideSmoothingWarning is not repeated, the summary says it.
    """
    import warnings

    from gridkit.generate import generate_with_report
    from gridkit.guides import GuideSmoothingWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        grid, report = generate_with_report(
            case.trimmed, list(case.guides), case.rod_length, pattern=case.pattern,
            flattening=flattening, merge_tolerance=case.merge_tolerance,
            guide_smoothing=case.guide_smoothing)
    return grid, report["guide_smoothing"]


def run_case(case: Case, out_dir: str | os.PathLike[str],
             progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run a case through the pipeline and write its outputs atomically into ``out_dir``.

    flatten -> generate -> measure -> relax (if enabled) -> measure, then writes ``grid.json``
    (the final grid, format ``gridkit.grid/1``), ``grid_unrelaxed.json`` (when relaxation ran),
    ``metrics.json`` (every measure before and after relaxation), ``nodes.csv``, ``members.csv``,
    ``grid.html`` (if ``"html"`` is among the formats) and ``grid.<ext>`` for each exchange
    format. Nothing is written unless every step succeeded.

    Parameters
    ----------
    case : Case
    out_dir : path-like
        Output directory (created if missing; existing files of the same names are replaced,
        and outputs of an earlier run that this run does not write are removed; other files
        are left alone).
    progress : callable ``(iteration, total) -> None``, optional
        Passed to :func:`gridkit.relax.relax`.

    Returns
    -------
    dict
        ``grid`` (final Grid), ``grid_unrelaxed``, ``relax`` (RelaxResult or None),
        ``metrics`` (``{"before": ..., "after": ...}``), ``flattening``, ``paths``
        (output name -> Path), ``timings`` (stage -> seconds), ``html`` (``"viz"``,
        ``"fallback"`` or None).
    """
    if not isinstance(case, Case):
        raise CaseError(f"run_case: case must be a gridkit.cases.Case (from load_case or "
                        f"case_from_dict), got {type(case).__name__}")
    if not isinstance(out_dir, (str, os.PathLike)):
        raise CaseError(f"run_case: out_dir must be a path (str or os.PathLike) of the output "
                        f"directory, got {type(out_dir).__name__}")
    if progress is not None and not callable(progress):
        raise CaseError(f"run_case: progress must be a callable (iteration, total) or None, "
                        f"got {type(progress).__name__}")
    label = str(case.path) if case.path is not None else "<case dict>"
    out = Path(out_dir)
    outputs = {*_CORE_FILES, "grid.html", "grid_unrelaxed.json",
               *("grid" + _EXCHANGE_FORMATS[f] for f in case.output_formats
                 if f in _EXCHANGE_FORMATS)}
    for what, source in (("case file", case.path), ("surface file", case.surface_file)):
        if source is None:
            continue
        try:
            clash = source.resolve().parent == out.resolve() and source.name in outputs
        except OSError:
            clash = False
        if clash:
            raise CaseError(f"{source}: the outputs would overwrite the {what}; choose another "
                            "output directory")
    try:
        return _run_pipeline(case, out, progress, label)
    except GridkitError as exc:
        if isinstance(exc, CaseError) or str(exc).startswith(label + ": "):
            raise
        raise _stage_error(exc, label) from exc


def _stage_error(exc: GridkitError, label: str) -> GridkitError:
    """A later stage's error in the case file's words: the file, and the key responsible.

    The error keeps its class (a GenerateError stays a GenerateError). The key is chosen from
    the stage and what its message is about; generate's advice to "raise max_nodes" is dropped
    (a case file cannot set it).
    """
    import re

    from gridkit.errors import FlattenError, GenerateError, GuideError, RelaxError

    text = str(exc)
    key = ""
    if isinstance(exc, FlattenError):
        key = "grid.resolution" if "resolution" in text else "surface"
    elif isinstance(exc, GuideError):
        m = re.match(r"guide (\d+):?\s+", text)  # generate's 0-based "guide k", as guides[k]
        key = f"guides[{m.group(1)}]" if m is not None else "guides"
        text = text[m.end():] if m is not None else text
    elif isinstance(exc, GenerateError):
        for words, k in ((("merge_tolerance",), "grid.merge_tolerance"),
                         (("guide_smoothing", "smoothing"), "grid.guide_smoothing"),
                         (("pattern",), "grid.pattern"),
                         (("rod_length", "rod length", "nodes", "members"), "grid.rod_length")):
            if any(w in text for w in words):
                key = k
                break
        text = re.sub(r"\s*or raise max_nodes", "", text)
        text = re.sub(r"more than max_nodes = (\d+)", r"more than the limit of \1 nodes", text)
    elif isinstance(exc, RelaxError):
        key = "relax"
    message = f"{label}: {key}: {text}" if key else f"{label}: {text}"
    try:
        return type(exc)(message)
    except Exception:  # noqa: BLE001 - a subclass with another signature
        return CaseError(message)


def _run_pipeline(case: Case, out: Path, progress: Callable[[int, int], None] | None,
                  label: str) -> dict[str, Any]:
    """run_case after its argument checks (see there)."""
    from gridkit.flatten import flatten
    from gridkit.metrics import measure

    timings: dict[str, float] = {}
    t = time.perf_counter()
    flattening = flatten(case.trimmed, resolution=case.resolution)
    timings["flatten"] = time.perf_counter() - t
    t = time.perf_counter()
    grid0, smoothing = _generate(case, flattening)
    timings["generate"] = time.perf_counter() - t
    t = time.perf_counter()
    before = measure(grid0, case.trimmed)
    timings["measure"] = time.perf_counter() - t
    result = None
    grid = grid0
    after = None
    if case.relax_enabled:
        from gridkit.relax import relax

        t = time.perf_counter()
        result = relax(grid0, case.trimmed, case.relax_params, progress=progress)
        timings["relax"] = time.perf_counter() - t
        grid = result.grid
        t = time.perf_counter()
        after = measure(grid, case.trimmed)
        timings["measure"] += time.perf_counter() - t

    metrics = {
        "format": "gridkit.metrics/1",
        "case": case.name,
        "rod_length": case.rod_length,
        "pattern": case.pattern,
        "counts": {"nodes": grid.n_nodes, "members": grid.n_edges, "faces": len(grid.faces)},
        "guide_smoothing": smoothing,
        "before": before,
        "after": after,
        "relax": None if result is None else {
            "iterations": result.iterations, "converged": result.converged,
            "diverged": result.diverged, "message": result.message,
            "delta_history_first": (float(result.history["delta"][0])
                                    if len(result.history.get("delta", ())) else None),
            "delta_history_last": (float(result.history["delta"][-1])
                                   if len(result.history.get("delta", ())) else None),
        },
    }
    texts: dict[str, str] = {
        "grid.json": grid.to_json(),
        "metrics.json": json.dumps(_jsonable(metrics), indent=2, allow_nan=False) + "\n",
        "nodes.csv": _nodes_csv(grid),
        "members.csv": _members_csv(grid),
    }
    if result is not None:
        texts["grid_unrelaxed.json"] = grid0.to_json()
    html_source = None
    if "html" in case.output_formats:
        t = time.perf_counter()
        texts["grid.html"], html_source = _html(grid, case.trimmed, case.name)
        timings["html"] = time.perf_counter() - t
    exports: list[tuple[str, Callable[[Path], None]]] = []
    wanted = [f for f in case.output_formats if f in _EXCHANGE_FORMATS]
    if wanted:
        try:
            from gridkit import exchange
        except ImportError as exc:
            raise CaseError(f"{label}: output.formats: CAD export is "
                            f"unavailable ({exc}); valid without it: json, csv, html") from None
        for f in wanted:
            name = "grid" + _EXCHANGE_FORMATS[f]

            def write(path: Path, _grid: Grid = grid, _fmt: str = f) -> None:
                # CAD formats carry the design surface too (a trimmed B-spline face)
                surface = case.trimmed if _fmt in ("step", "iges", "brep") else None
                exchange.write(_grid, path, surface=surface)

            exports.append((name, write))
    t = time.perf_counter()
    # the case or surface file may lie in out under an output name this run does not write
    # (run_case refuses only the names it does write): never remove it as a stale output
    keep = frozenset(source.name for source in (case.path, case.surface_file)
                     if source is not None and _same_directory(source, out))
    paths = _write_outputs(out, texts, exports, label, keep)
    timings["write"] = time.perf_counter() - t
    return {"grid": grid, "grid_unrelaxed": grid0, "relax": result, "guide_smoothing": smoothing,
            "metrics": {"before": before, "after": after}, "flattening": flattening,
            "paths": paths, "timings": timings, "html": html_source}
