"""The built-in case surfaces: the paper's case studies as trimmed NURBS surfaces.

:func:`builtin_surface` (and :func:`builtin_names`, :func:`builtin_description`):

- ``british_museum``: the Great Court roof, a bicubic NURBS fitted by least squares to
  C.J.K. Williams' height function over the whole court rectangle (the paper's "complete
  surface", Fig 24), trimmed by the court rectangle and the Reading Room circle.
- ``crescent``, ``stadium``, ``round_hole``, ``relaxation_example``: surfaces of our own design
  standing in for the paper's Figs 8-18, 42-46, 47-50 and 20-22 (the paper gives no numbers for
  them).

Every built-in uses plan coordinates as its uv domain: ``u = x`` and ``v = y`` in metres (the
control points' x, y are the Greville abscissae of the knots, so the surface reproduces
``x(u, v) = u`` and ``y(u, v) = v`` exactly), and trimming loops are plain plan curves.

Examples
--------
>>> from gridkit.cases import builtin_names, builtin_surface
>>> builtin_names()
('british_museum', 'crescent', 'stadium', 'round_hole', 'relaxation_example')
>>> museum = builtin_surface("british_museum")
>>> museum.surface.domain, museum.n_loops
(((-36.625, 36.625), (-51.125, 46.025)), 2)
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gridkit.errors import CaseError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from numpy.typing import ArrayLike

    from gridkit.nurbs import NurbsCurve, NurbsSurface
    from gridkit.trim import TrimmedSurface

__all__ = [
    "BM_A",
    "BM_B",
    "BM_C",
    "BM_D",
    "BM_H_CEN",
    "BM_H_EDG",
    "british_museum_height",
    "builtin_description",
    "builtin_names",
    "builtin_surface",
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


def _as_xy(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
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


def british_museum_height(x: ArrayLike, y: ArrayLike) -> np.ndarray:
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

    Examples
    --------
    >>> british_museum_height([0.0, 0.0, 0.0], [BM_A, 30.0, BM_C])   # circle, roof, rectangle
    array([20.955     , 25.78258074, 19.71      ])
    >>> british_museum_height(0.0, 0.0)     # inside the Reading Room: no roof
    array(nan)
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


#: environment variable naming the directory of fitted built-in surfaces (see _cache_dir)
CACHE_ENV = "GRIDKIT_CACHE_DIR"


def _cache_dir() -> Path | None:
    """Where fitted built-in surfaces are kept: ``$GRIDKIT_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/gridkit``, else ``~/.cache/gridkit``; None when the variable is set to
    an empty string (no cache)."""
    given = os.environ.get(CACHE_ENV)
    if given is not None:
        return Path(given) if given else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "gridkit"


def _fit_key(name: str, knots_u: np.ndarray, knots_v: np.ndarray, degree: int,
             samples_per_span: int) -> str:
    """The cache key of one fit: everything its result depends on (this module's source,
    which holds the height functions, the knots, degree and sampling, and the versions of
    numpy and scipy that solve it)."""
    import scipy

    digest = hashlib.sha256()
    digest.update(Path(__file__).read_bytes())
    for part in (name, str(degree), str(samples_per_span), np.__version__, scipy.__version__):
        digest.update(part.encode() + b"\0")
    digest.update(np.ascontiguousarray(knots_u, float).tobytes() + b"\0")
    digest.update(np.ascontiguousarray(knots_v, float).tobytes())
    return digest.hexdigest()[:32]


def _fit_height_surface(height: Callable[[np.ndarray, np.ndarray], np.ndarray],
                        knots_u: np.ndarray, knots_v: np.ndarray, degree: int = 3,
                        samples_per_span: int = 3, *, cache_name: str | None = None
                        ) -> NurbsSurface:
    """Least-squares bicubic fit of ``z = height(x, y)`` with ``uv = xy`` (separable LS).

    The sample grid is a tensor product of ``samples_per_span`` points per knot span in each
    direction, so the least-squares problem ``min |Bu P Bv^T - Z|`` separates into two small
    solves (``P = Bu^+ Z Bv^+T``). Control points are ``(greville_u, greville_v, P)``.

    With ``cache_name``, the fitted control net is kept on disk (:func:`_cache_dir`) under
    a key of all its inputs (:func:`_fit_key`) and read back by later processes: the same
    surface bit for bit, without the fit or the import of scipy.interpolate (about 0.5-1.5 s
    here together). A cache that cannot be read or written is ignored (the fit is run).
    """
    from gridkit.nurbs import NurbsSurface

    folder = _cache_dir() if cache_name is not None else None
    path = None
    if folder is not None:
        key = _fit_key(cache_name, knots_u, knots_v, degree, samples_per_span)
        path = folder / f"fit-{cache_name}-{key}.npy"
        try:
            cps = np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            pass
        else:
            return NurbsSurface(degree, degree, knots_u, knots_v, cps)
    cps = _fit_control_net(height, knots_u, knots_v, degree, samples_per_span)
    if path is not None:
        _store(path, cps)
    return NurbsSurface(degree, degree, knots_u, knots_v, cps)


def _store(path: Path, array: np.ndarray) -> None:
    """Write ``array`` to ``path`` atomically (a temporary file beside it, then a rename);
    any failure leaves no file and is ignored (a cache is an optimisation)."""
    from gridkit._atomic import write_file
    from gridkit.errors import GridkitError

    def produce(temporary: str) -> None:
        with open(temporary, "wb") as handle:
            np.save(handle, array, allow_pickle=False)

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_file(path, produce)
    except (OSError, GridkitError):
        pass


def _fit_control_net(height: Callable[[np.ndarray, np.ndarray], np.ndarray],
                     knots_u: np.ndarray, knots_v: np.ndarray, degree: int,
                     samples_per_span: int) -> np.ndarray:
    """The control net ``(nu, nv, 3)`` of :func:`_fit_height_surface` (the fit itself)."""
    from scipy.interpolate import BSpline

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
    return cps


def _uniform_knots(lo: float, hi: float, spans: int, degree: int = 3) -> np.ndarray:
    br = np.linspace(lo, hi, spans + 1)
    br[0], br[-1] = lo, hi
    return _clamped(br, degree)


def _closed_bspline(points: ArrayLike) -> NurbsCurve:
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
    surface = _fit_height_surface(_british_museum_complete_height, ku, kv,
                                  cache_name="british_museum")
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
    surface = _fit_height_surface(_crescent_height, ku, kv, cache_name="crescent")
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
    surface = _fit_height_surface(_stadium_height, ku, kv, cache_name="stadium")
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
    surface = _fit_height_surface(_round_hole_height, ku, kv, cache_name="round_hole")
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
    surface = _fit_height_surface(_relaxation_height, ku, kv, cache_name="relaxation_example")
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


def _check_builtin_name(name: object) -> None:
    if not isinstance(name, str) or name not in _BUILTINS:
        raise CaseError(f"unknown built-in surface {name!r}; valid names: "
                        + ", ".join(_BUILTINS))


@cache
def _builtin_cached(name: str) -> TrimmedSurface:
    return _BUILTINS[name][0]()


def builtin_surface(name: str) -> TrimmedSurface:
    """The built-in trimmed surface ``name`` (see :func:`builtin_names`).

    The surfaces are built once per process and shared: they are immutable values. Their
    fitted control nets are kept on disk between processes, in ``$GRIDKIT_CACHE_DIR`` (else
    ``$XDG_CACHE_HOME/gridkit`` or ``~/.cache/gridkit``; an empty ``GRIDKIT_CACHE_DIR`` turns
    the cache off), under a key of everything a fit depends on (this module's source, the
    knots, the numpy and scipy versions): a later process reads the same net bit for bit
    instead of fitting (the British Museum fit with its scipy import takes 0.5-1.5 s), and a
    change of any input fits anew.

    Raises
    ------
    CaseError
        If ``name`` is not a built-in surface.

    Examples
    --------
    >>> builtin_surface("round_hole")
    TrimmedSurface(...)
    >>> builtin_surface("round_hole") is builtin_surface("round_hole")     # built once
    True
    """
    _check_builtin_name(name)
    return _builtin_cached(name)
