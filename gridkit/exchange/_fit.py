"""Curves between a surface's uv and space, to a tolerance, and clamping (private, numpy).

A trimming loop is exact in the surface's uv (a :class:`gridkit.nurbs.NurbsCurve`); CAD files
also want its 3D edge, ``S(C(t))``, which is no NURBS of low degree. And a file whose trims
cannot be read gives only the 3D edges, to be pulled back into uv. Both directions are built
here the same way, by :func:`adaptive_hermite`: a piecewise cubic Hermite interpolation of the
exact curve (values and derivatives from the chain rule), its pieces halved until the curve on
the surface is within a tolerance (metres) of the exact one at the quarter points of every
piece; the pieces become one cubic B-spline (double knots where the curve is C1, triple knots
at the kinks of the input curve).

:func:`clamp` turns OpenNURBS's possibly unclamped or periodic knot vectors into gridkit's full
clamped ones by knot insertion (Boehm's algorithm, Piegl & Tiller A5.1).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from gridkit.errors import ExchangeError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.nurbs import NurbsCurve, NurbsSurface

__all__ = ["adaptive_hermite", "clamp", "mapped_curve", "pull_back", "surface_curve_3d"]

#: a piece is halved at most this often (2**-40 of a span is below any tolerance of interest)
_MAX_DEPTH = 40
#: most pieces of one fitted curve
_MAX_PIECES = 200_000
_QUARTERS = np.array([0.25, 0.5, 0.75])

#: ``evaluate(t (k,), side) -> (values (k, d), derivatives (k, d))``, side +1 from the right
Evaluate = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]
#: ``error(t (k,), values (k, d)) -> (k,)`` distance (m) of the fit's values at t from the curve
ErrorOf = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _hermite_values(p0: np.ndarray, d0: np.ndarray, p1: np.ndarray, d1: np.ndarray,
                    h: np.ndarray, s: float) -> np.ndarray:
    """Cubic Hermite interpolation on pieces of length h at the local parameter s."""
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * p0 + (h10 * h)[:, None] * d0 + h01 * p1 + (h11 * h)[:, None] * d1


def adaptive_hermite(evaluate: Evaluate, error_of: ErrorOf, breaks: np.ndarray,
                     kinks: np.ndarray, tolerance: float, what: str
                     ) -> tuple[int, np.ndarray, np.ndarray, float]:
    """A cubic B-spline through the exact curve, halving pieces until within ``tolerance``.

    Parameters
    ----------
    evaluate, error_of
        See :data:`Evaluate` and :data:`ErrorOf`.
    breaks : (b,) float
        Increasing parameters, the first pieces (ends of the domain included).
    kinks : (b,) bool
        Breaks where the curve may have a corner: left and right derivatives are evaluated
        apart there (``side=-1`` and ``+1``) and the B-spline keeps the corner.
    tolerance : float
        Largest distance (m) allowed at the quarter points of every piece.
    what : str
        The curve, for the error message.

    Returns
    -------
    degree, knots (full clamped), control points (n, d), largest error found (m)

    Raises
    ------
    ExchangeError
        The tolerance is not reached within 2**40 halvings of a piece or 200 000 pieces.
    """
    t = np.asarray(breaks, float)
    kink = np.asarray(kinks, bool).copy()
    kink[[0, -1]] = True
    values, right = evaluate(t, +1)
    left = right.copy()
    if np.any(kink):
        left[kink] = evaluate(t[kink], -1)[1]
    depth = np.zeros(t.size - 1, int)
    worst = 0.0
    while True:
        h = np.diff(t)
        errors = np.zeros(h.size)
        for s in _QUARTERS:
            fit = _hermite_values(values[:-1], right[:-1], values[1:], left[1:], h, s)
            errors = np.maximum(errors, error_of(t[:-1] + s * h, fit))
        bad = errors > tolerance
        if not np.any(bad):
            worst = float(errors.max(initial=0.0))
            break
        if np.any(depth[bad] >= _MAX_DEPTH) or t.size + int(bad.sum()) > _MAX_PIECES:
            raise ExchangeError(f"{what} cannot be fitted within {tolerance:.3g} m "
                                f"(still {float(errors.max()):.3g} m off)")
        middles = t[:-1][bad] + 0.5 * h[bad]
        new_values, new_derivatives = evaluate(middles, +1)
        order = np.argsort(np.concatenate([t, middles]), kind="stable")
        t = np.concatenate([t, middles])[order]
        values = np.concatenate([values, new_values])[order]
        right = np.concatenate([right, new_derivatives])[order]
        left = np.concatenate([left, new_derivatives])[order]
        kink = np.concatenate([kink, np.zeros(middles.size, bool)])[order]
        new_depth = np.repeat(depth + bad, np.where(bad, 2, 1))
        depth = new_depth
    # Bezier pieces [P0, P0 + h D0 / 3, P1 - h D1 / 3, P1], joined: a smooth break (one
    # derivative for both sides) is a double knot without its point, a kink a triple knot
    h = np.diff(t)[:, None]
    b1 = values[:-1] + h * right[:-1] / 3
    b2 = values[1:] - h * left[1:] / 3
    points = [values[:1]]
    knots = [np.full(4, t[0])]
    for k in range(h.size):
        points.append(np.stack([b1[k], b2[k]]))
        if k + 1 < h.size:
            if kink[k + 1]:
                points.append(values[k + 1:k + 2])
                knots.append(np.full(3, t[k + 1]))
            else:
                knots.append(np.full(2, t[k + 1]))
    points.append(values[-1:])
    knots.append(np.full(4, t[-1]))
    return 3, np.concatenate(knots), np.concatenate(points), worst


def _curve_breaks(curve: NurbsCurve, per_span: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Breaks (``per_span`` pieces per knot span) and which of them are kinks (knots of
    multiplicity >= degree: the curve is only C0 there)."""
    knots = np.asarray(curve.knots)
    distinct, counts = np.unique(knots, return_counts=True)
    pieces = [np.linspace(a, b, per_span + 1)[:-1] for a, b in zip(distinct[:-1], distinct[1:],
                                                                    strict=True)]
    breaks = np.concatenate([*pieces, distinct[-1:]])
    kinks = np.isin(breaks, distinct[counts >= curve.degree])
    return breaks, kinks


def _curve_side(curve: NurbsCurve) -> Callable[[np.ndarray, int], np.ndarray]:
    """``ders(t, side) -> (k, 2, d)``: values and first derivatives, from the right
    (``side=+1``, gridkit's convention at a knot) or the left (through the reversed curve)."""
    reverse = curve.reversed()
    t0, t1 = curve.domain

    def ders(t: np.ndarray, side: int) -> np.ndarray:
        if side > 0:
            return curve.derivatives(t, 1)
        out = reverse.derivatives((t0 + t1) - t, 1)
        out[:, 1] *= -1.0
        return out

    return ders


def surface_curve_3d(surface: NurbsSurface, loop: NurbsCurve, tolerance: float,
                     what: str = "a loop") -> tuple[NurbsCurve, float]:
    """The space curve ``S(C(t))`` of a uv curve as a cubic B-spline in the same parameter,
    within ``tolerance`` (m) of it; returns the curve and the largest error found."""
    from gridkit.nurbs import NurbsCurve

    ders = _curve_side(loop)

    def evaluate(t: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
        c = ders(t, side)
        s = surface.derivatives(c[:, 0], 1)
        return s[:, 0, 0], s[:, 1, 0] * c[:, 1, :1] + s[:, 0, 1] * c[:, 1, 1:]

    def error_of(t: np.ndarray, fit: np.ndarray) -> np.ndarray:
        return np.linalg.norm(fit - surface.evaluate(loop.evaluate(t)), axis=1)

    breaks, kinks = _curve_breaks(loop)
    degree, knots, points, worst = adaptive_hermite(evaluate, error_of, breaks, kinks,
                                                    tolerance, f"the 3D edge of {what}")
    return NurbsCurve(degree, knots, points), worst


def pull_back(surface: NurbsSurface, edge: NurbsCurve, tolerance: float,
              what: str = "an edge") -> tuple[NurbsCurve, float]:
    """A 3D curve on (or near) the surface as a cubic B-spline in its uv and in the same
    parameter, whose image ``S(c(t))`` is within ``tolerance`` (m) of the curve's closest
    points on the surface; returns the uv curve and the largest error found.

    Points are pulled back by closest points (warm-started from the fit so far); derivatives
    by the least-squares chain rule ``c' = (J^T J)^-1 J^T E'`` with ``J = [S_u S_v]``.
    """
    from gridkit.nurbs import NurbsCurve

    ders = _curve_side(edge)
    known_t: list[np.ndarray] = []
    known_uv: list[np.ndarray] = []

    def evaluate(t: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
        e = ders(t, side)
        start = None
        if known_t:
            kt = np.concatenate(known_t)
            ku = np.concatenate(known_uv)
            order = np.argsort(kt)
            kt, ku = kt[order], ku[order]
            start = np.column_stack([np.interp(t, kt, ku[:, 0]), np.interp(t, kt, ku[:, 1])])
        uv, _, _ = surface.closest_points(e[:, 0], start, verify=start is not None)
        if side > 0:
            known_t.append(t)
            known_uv.append(uv)
        s = surface.derivatives(uv, 1)
        jac = np.stack([s[:, 1, 0], s[:, 0, 1]], axis=2)  # (k, 3, 2)
        normal = np.einsum("kai,kaj->kij", jac, jac)
        # regularised where the surface collapses (a pole): the halving copes with the rest
        normal += 1e-14 * np.trace(normal, axis1=1, axis2=2)[:, None, None] * np.eye(2)
        normal[np.trace(normal, axis1=1, axis2=2) == 0] = np.eye(2)
        rhs = np.einsum("kai,ka->ki", jac, e[:, 1])
        return uv, np.linalg.solve(normal, rhs[:, :, None])[:, :, 0]

    def error_of(t: np.ndarray, fit: np.ndarray) -> np.ndarray:
        # against the edge's closest points on the surface: an edge a little off the surface
        # (its modelling tolerance) is pulled back exactly onto it
        _, target, _ = surface.closest_points(edge.evaluate(t), fit)
        return np.linalg.norm(surface.evaluate(fit) - target, axis=1)

    breaks, kinks = _curve_breaks(edge)
    degree, knots, points, worst = adaptive_hermite(evaluate, error_of, breaks, kinks,
                                                    tolerance, f"the uv curve of {what}")
    return NurbsCurve(degree, knots, points), worst


def mapped_curve(surface: NurbsSurface, curve: NurbsCurve,
                 mapping: Callable[[np.ndarray], np.ndarray], tolerance: float,
                 what: str = "a trim") -> tuple[NurbsCurve, float]:
    """The uv curve ``mapping(C(t))`` (``mapping``: uv ``(k, 2)`` -> uv ``(k, 2)``, smooth, for
    a surface's own parameters to those of its NURBS form) as a cubic B-spline in ``t``, within
    ``tolerance`` (m) on ``surface``: values exact, derivatives by one-sided 4th-order
    differences in the direction of ``side``."""
    from gridkit.nurbs import NurbsCurve

    t0, t1 = curve.domain
    step = 1e-4 * (t1 - t0)

    def values(t: np.ndarray) -> np.ndarray:
        return mapping(curve.evaluate(np.clip(t, t0, t1)))

    def evaluate(t: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
        h = side * np.minimum(step, np.maximum(np.where(side > 0, t1 - t, t - t0), 0) / 4)
        h = np.where(h == 0, side * step * 1e-3, h)
        f = [values(t + k * h) for k in range(5)]
        d = (-25 * f[0] + 48 * f[1] - 36 * f[2] + 16 * f[3] - 3 * f[4]) / (12 * h[:, None])
        return f[0], d

    def error_of(t: np.ndarray, fit: np.ndarray) -> np.ndarray:
        return np.linalg.norm(surface.evaluate(fit) - surface.evaluate(values(t)), axis=1)

    breaks, kinks = _curve_breaks(curve)
    degree, knots, points, worst = adaptive_hermite(evaluate, error_of, breaks, kinks,
                                                    tolerance, f"the uv curve of {what}")
    return NurbsCurve(degree, knots, points), worst


def clamp(degree: int, knots: np.ndarray, points: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """A full clamped knot vector and homogeneous points ``(n, ...)`` for the same curve (or
    surface direction, along axis 0) over its domain, from OpenNURBS's knots
    ``(n + degree - 1,)``, which may be unclamped (periodic curves, some surfaces).

    Examples
    --------
    >>> import numpy as np
    >>> knots, points = clamp(2, np.array([-2.0, -1.0, 0.0, 1.0, 2.0, 3.0]),
    ...                       np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0], [3.0, 1.0],
    ...                                 [4.0, 1.0]]))
    >>> knots.tolist()                   # the domain [-1, 2], clamped
    [-1.0, -1.0, -1.0, 0.0, 1.0, 2.0, 2.0, 2.0]
    >>> points[:, 0].tolist()            # a uniform quadratic: the line x = t + 1.5
    [0.5, 1.0, 2.0, 3.0, 3.5]
    """
    from gridkit.nurbs import clamp_knots

    p = degree
    knots = np.asarray(knots, float)
    points = np.asarray(points, float)
    n = points.shape[0]
    if knots.size != n + p - 1:
        raise ExchangeError(f"a knot vector of {knots.size} knots does not fit {n} control "
                            f"points of degree {p} (OpenNURBS needs {n + p - 1})")
    full = np.concatenate([knots[:1], knots, knots[-1:]])
    start, end = full[p], full[n]
    if not start < end:
        raise ExchangeError(f"the domain [{start:.6g}, {end:.6g}] of a knot vector is empty")
    full, points, _ = clamp_knots(p, full, points)  # the one knot insertion (gridkit.nurbs)
    return full, points
