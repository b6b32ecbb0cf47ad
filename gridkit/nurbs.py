"""The NURBS kernel: vectorised curves and surfaces.

:class:`NurbsCurve` (2D curves in uv or in the flat plane, 3D space curves) and
:class:`NurbsSurface` are frozen, validated values holding read-only arrays. Every
evaluation is vectorised over the parameters: knot spans are found with
``np.searchsorted`` and the non-zero B-spline basis functions and their derivatives
are computed for all points at once (Piegl & Tiller, *The NURBS Book*, A2.2 with the
derivative recurrence of eq 2.9, vectorised over points). Rational curves and surfaces are
evaluated in homogeneous coordinates and divided by the quotient rule (P&T A4.2, A4.4).

Conventions
-----------
* Full clamped knot vectors only: the first and last knot are repeated ``degree + 1``
  times, interior knots at most ``degree`` times.
* Parameters outside the domain are clamped to it (evaluating a clamped NURBS outside
  its domain has no geometric meaning); NaN or inf parameters raise :class:`ShapeError`.
* Surface control points are ``(nu, nv, 3)``: the first index runs along u.

Bad input raises a :class:`gridkit.errors.NurbsError` subclass with a one-line message.
geomdl is imported only inside :meth:`NurbsCurve.from_geomdl` / ``to_geomdl`` (and the
surface equivalents), never at module import time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from gridkit._validate import (
    check_finite,
    data_array,
    data_integer,
    data_keys,
    data_table,
    integer,
    number,
    points,
    real_array,
)
from gridkit.errors import DegreeError, KnotVectorError, NurbsError, ShapeError, WeightError

__all__ = ["NurbsCurve", "NurbsSurface"]

_HALF_SQRT2 = math.sqrt(0.5)
_T = TypeVar("_T")

# the keys of to_data / from_data (the optional one last)
_CURVE_KEYS = ("degree", "knots", "control_points", "weights")
_SURFACE_KEYS = ("degree_u", "degree_v", "knots_u", "knots_v", "control_points", "weights")


# ----------------------------------------------------------------------------------------
# input conversion and validation
# ----------------------------------------------------------------------------------------
MAX_COUNT = 10_000_000
"""Largest point or piece count a sampling method allocates (as ``divide_by_length``)."""


def _float_array(value: Any, name: str, error: type[NurbsError] = ShapeError) -> np.ndarray:
    return real_array(value, name, error)


def _check_finite(arr: np.ndarray, name: str, error: type[NurbsError] = ShapeError) -> None:
    check_finite(arr, name, error)


def _as_degree(value: Any, name: str) -> int:
    return integer(value, name, DegreeError, minimum=1)


def _as_count(value: Any, name: str, minimum: int, maximum: int | None = None) -> int:
    return integer(value, name, NurbsError, minimum=minimum, maximum=maximum)


def _as_order(value: Any) -> int:
    return integer(value, "order", NurbsError, minimum=0)


def _as_positive(value: Any, name: str, allow_zero: bool = False) -> float:
    return number(value, name, NurbsError, minimum=0.0, strict=not allow_zero)


def _check_knots(knots: Any, degree: int, count: int, name: str) -> np.ndarray:
    """Validate a full clamped knot vector for ``count`` control points."""
    arr = _float_array(knots, name, KnotVectorError)
    if arr.ndim != 1:
        raise KnotVectorError(f"{name} must be 1-D, got shape {arr.shape}")
    need = count + degree + 1
    if arr.shape[0] != need:
        raise KnotVectorError(
            f"{name} has {arr.shape[0]} knots; {count} control points of degree {degree} "
            f"need {need} (control points + degree + 1)"
        )
    _check_finite(arr, name, KnotVectorError)
    if np.any(np.diff(arr) < 0):
        raise KnotVectorError(f"{name} must be non-decreasing")
    if arr[0] == arr[-1]:
        raise KnotVectorError(f"{name} spans an empty domain [{arr[0]}, {arr[-1]}]")
    if np.any(arr[: degree + 1] != arr[0]) or np.any(arr[-degree - 1 :] != arr[-1]):
        raise KnotVectorError(
            f"{name} must be clamped: first and last knot repeated degree + 1 = "
            f"{degree + 1} times"
        )
    interior = arr[degree + 1 : -degree - 1]
    if interior.size:
        if np.any(interior == arr[0]) or np.any(interior == arr[-1]):
            raise KnotVectorError(
                f"{name} must be clamped with end multiplicity exactly degree + 1 = {degree + 1}"
            )
        _, multiplicity = np.unique(interior, return_counts=True)
        if np.any(multiplicity > degree):
            raise KnotVectorError(
                f"{name} has an interior knot of multiplicity {int(multiplicity.max())}; "
                f"at most degree = {degree} is valid"
            )
    return arr


def _check_weights(weights: Any, shape: tuple[int, ...], name: str = "weights") -> np.ndarray:
    arr = _float_array(weights, name, WeightError)
    if arr.shape != shape:
        raise WeightError(f"{name} must have shape {shape} to match the control points, "
                          f"got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise WeightError(f"{name} must be finite and > 0")
    return arr


def _data_of(data: Any, where: str, keys: tuple[str, ...], what: str
             ) -> tuple[Mapping[str, Any], Callable[[str, str], NurbsError]]:
    """The table of a ``from_data`` call, its keys checked (the last, weights, optional), and
    its ``fail(key, problem)``, which names the key after ``where``."""
    prefix = f"{where}." if where else ""

    def fail(key: str, problem: str) -> NurbsError:
        return NurbsError(f"{prefix}{key}: {problem}")

    table = data_table(data, where or "data",
                       lambda key, problem: NurbsError(f"{key}: {problem}"))
    data_keys(table, keys, "", fail)
    for key in keys[:-1]:
        if key not in table:
            raise fail(key, f"missing; {what} needs {', '.join(keys[:-2])} and {keys[-2]} "
                            "(weights optional)")
    return table, fail


def _built(make: Callable[[], _T], where: str) -> _T:
    """``make()``, its NurbsError prefixed with ``where`` the data came from."""
    try:
        return make()
    except NurbsError as exc:
        if not where:
            raise
        raise type(exc)(f"{where}: {exc}") from None


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def _points(value: Any, dim: int, name: str = "points") -> np.ndarray:
    """A finite ``(k, dim)`` array; a single ``(dim,)`` point gives ``(1, dim)``."""
    return points(value, dim, name, ShapeError)


# ----------------------------------------------------------------------------------------
# vectorised B-spline basis
# ----------------------------------------------------------------------------------------
def _spans(knots: np.ndarray, degree: int, count: int, t: np.ndarray) -> np.ndarray:
    """Knot span index i with knots[i] <= t < knots[i + 1] (last span closed), ``(k,)``."""
    span = np.searchsorted(knots, t, side="right") - 1
    return np.clip(span, degree, count - 1)


def _basis(knots: np.ndarray, degree: int, t: np.ndarray, span: np.ndarray,
           order: int) -> np.ndarray:
    """Non-zero basis functions and derivatives at ``t``.

    Returns ``(k, order + 1, degree + 1)``: ``[:, d, j]`` is the d-th derivative of
    ``N_{span - degree + j, degree}`` at ``t``. Derivatives above the degree are zero.
    Internally rows are basis functions and columns points (contiguous per function).
    """
    p = degree
    k = t.shape[0]
    # Cox-de Boor triangle (P&T A2.2), keeping the table of every lower degree.
    left = np.empty((p + 1, k))
    right = np.empty((p + 1, k))
    tables = [np.ones((1, k))]
    for j in range(1, p + 1):
        left[j] = t - np.take(knots, span + 1 - j)
        right[j] = np.take(knots, span + j) - t
        lower = tables[-1]
        table = np.empty((j + 1, k))
        saved = np.zeros(k)
        for r in range(j):
            temp = lower[r] / (right[r + 1] + left[j - r])
            table[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        table[j] = saved
        tables.append(table)
    out = np.zeros((order + 1, p + 1, k))
    out[0] = tables[p]
    # Derivatives by N'_{i,q} = q (N_{i,q-1} / (U_{i+q} - U_i)
    #                              - N_{i+1,q-1} / (U_{i+q+1} - U_{i+1})), applied d times
    # to the degree p - d table (P&T eq 2.9), 0/0 taken as 0. coefficient[q][i] holds
    # q / (U_{i+q} - U_i) (0 for an empty interval).
    if order >= 1:
        coefficient = {}
        for q in range(1, p + 1):
            gap = knots[q:] - knots[:-q]
            coefficient[q] = np.divide(q, gap, out=np.zeros_like(gap), where=gap > 0)
        for d in range(1, min(order, p) + 1):
            values = tables[p - d]
            for q in range(p - d + 1, p + 1):
                first = span - q  # index of the first function of degree q
                new = np.zeros((q + 1, k))
                for j in range(q + 1):
                    if j >= 1:  # + N_{i,q-1} q / (U_{i+q} - U_i), i = first + j
                        new[j] += values[j - 1] * np.take(coefficient[q], first + j)
                    if j < q:  # - N_{i+1,q-1} q / (U_{i+q+1} - U_{i+1})
                        new[j] -= values[j] * np.take(coefficient[q], first + j + 1)
                values = new
            out[d] = values
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def _design(knots: np.ndarray, degree: int, count: int, t: np.ndarray,
            order: int = 0) -> np.ndarray:
    """Dense design matrices ``(order + 1, k, count)`` of the basis and its derivatives."""
    span = _spans(knots, degree, count, t)
    ders = _basis(knots, degree, t, span, order)
    matrix = np.zeros((order + 1, t.shape[0], count))
    rows = np.arange(t.shape[0])[:, None]
    cols = span[:, None] - degree + np.arange(degree + 1)
    for d in range(order + 1):
        matrix[d, rows, cols] = ders[:, d]
    return matrix


def _binomial(n: int, k: int) -> float:
    return float(math.comb(n, k))


def _rational_curve(ders_w: np.ndarray) -> np.ndarray:
    """Quotient rule (P&T A4.2): ``(k, o + 1, d + 1)`` homogeneous -> ``(k, o + 1, d)``."""
    a = ders_w[..., :-1]
    w = ders_w[..., -1]
    out = np.empty_like(a)
    for k in range(ders_w.shape[1]):
        v = a[:, k].copy()
        for i in range(1, k + 1):
            v -= _binomial(k, i) * w[:, i, None] * out[:, k - i]
        out[:, k] = v / w[:, 0, None]
    return out


def _rational_surface(ders_w: np.ndarray, order: int) -> np.ndarray:
    """Quotient rule (P&T A4.4): ``(k, o+1, o+1, 4)`` homogeneous -> ``(k, o+1, o+1, 3)``."""
    a = ders_w[..., :-1]
    w = ders_w[..., -1]
    out = np.zeros_like(a)
    for k in range(order + 1):
        for m in range(order - k + 1):
            v = a[:, k, m].copy()
            for j in range(1, m + 1):
                v -= _binomial(m, j) * w[:, 0, j, None] * out[:, k, m - j]
            for i in range(1, k + 1):
                v -= _binomial(k, i) * w[:, i, 0, None] * out[:, k - i, m]
                inner = np.zeros_like(v)
                for j in range(1, m + 1):
                    inner += _binomial(m, j) * w[:, i, j, None] * out[:, k - i, m - j]
                v -= _binomial(k, i) * inner
            out[:, k, m] = v / w[:, 0, 0, None]
    return out


def _uniform_clamped_knots(degree: int, count: int, start: float, end: float) -> np.ndarray:
    inner = np.linspace(start, end, count - degree + 1)
    return np.concatenate([np.full(degree, start), inner, np.full(degree, end)])


# ----------------------------------------------------------------------------------------
# closest points: projected, safeguarded Newton iteration (shared by curves and surfaces)
# ----------------------------------------------------------------------------------------
def _curve_step(d: np.ndarray, target: np.ndarray, t: np.ndarray, lo: np.ndarray,
                hi: np.ndarray) -> np.ndarray:
    """Projected Newton step ``(k, 1)`` for min |C(t) - target|^2 from derivatives ``d``."""
    r = d[:, 0] - target
    c1, c2 = d[:, 1], d[:, 2]
    g = np.einsum("kd,kd->k", c1, r)
    gauss = np.einsum("kd,kd->k", c1, c1)
    h = gauss + np.einsum("kd,kd->k", c2, r)
    # Newton where the second derivative of the squared distance is positive, otherwise
    # Gauss-Newton (always a descent direction); the line search guards both.
    h = np.where(h > 1e-12 * gauss, h, gauss * (1 + 1e-12) + 1e-300)
    x = t[:, 0]
    fixed = ((x <= lo[0]) & (g > 0)) | ((x >= hi[0]) & (g < 0))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        step = np.where(fixed, 0.0, -g / h)
    return np.where(np.isfinite(step), step, 0.0)[:, None]


def _surface_step(d: np.ndarray, target: np.ndarray, uv: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> np.ndarray:
    """Projected Newton step ``(k, 2)`` for min |S(u, v) - target|^2 from derivatives ``d``."""
    r = d[:, 0, 0] - target
    su, sv = d[:, 1, 0], d[:, 0, 1]
    suu, suv, svv = d[:, 2, 0], d[:, 1, 1], d[:, 0, 2]

    def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.einsum("kd,kd->k", a, b)

    g0, g1 = dot(su, r), dot(sv, r)
    ga, gb, gc = dot(su, su), dot(su, sv), dot(sv, sv)
    a, b, c = ga + dot(suu, r), gb + dot(suv, r), gc + dot(svv, r)
    # Newton where the Hessian of the squared distance is positive definite, otherwise
    # Levenberg-damped Gauss-Newton (a descent direction); the line search guards both.
    definite = (a > 0) & (c > 0) & (a * c - b * b > 1e-12 * np.abs(a * c))
    damping = 1e-12 * (ga + gc) + 1e-300
    a = np.where(definite, a, ga + damping)
    b = np.where(definite, b, gb)
    c = np.where(definite, c, gc + damping)
    # active set: a coordinate on a bound whose descent direction points outwards stays
    fix_u = ((uv[:, 0] <= lo[0]) & (g0 > 0)) | ((uv[:, 0] >= hi[0]) & (g0 < 0))
    fix_v = ((uv[:, 1] <= lo[1]) & (g1 > 0)) | ((uv[:, 1] >= hi[1]) & (g1 < 0))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        det = a * c - b * b
        both_u = -(c * g0 - b * g1) / det
        both_v = -(a * g1 - b * g0) / det
        step_u = np.where(fix_u, 0.0, np.where(fix_v, -g0 / a, both_u))
        step_v = np.where(fix_v, 0.0, np.where(fix_u, -g1 / c, both_v))
    step = np.column_stack([step_u, step_v])
    return np.where(np.isfinite(step), step, 0.0)


def _minimise(step_fn: Any, value_fn: Any, target: np.ndarray, x: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Projected Newton with backtracking, vectorised over points.

    ``step_fn(x, target) -> step`` and ``value_fn(x) -> points``. Every accepted step
    decreases (or keeps) the squared distance, so the result is never worse than the
    start. Returns ``(x, squared_distance)``.
    """
    extent = hi - lo
    x = np.clip(x, lo, hi)
    diff = value_fn(x) - target
    f = np.einsum("kd,kd->k", diff, diff)
    active = np.arange(x.shape[0])
    for _ in range(iterations):
        if active.size == 0:
            break
        xa, ta, fa = x[active], target[active], f[active]
        step = step_fn(xa, ta)
        # at most a quarter of the domain per step and coordinate (clipping each coordinate,
        # not scaling the whole step, so a wild step along a degenerate direction, e.g. v at
        # a sphere's pole, does not stall progress along the other)
        step = np.clip(step, -0.25 * extent, 0.25 * extent)
        x_new, f_new = xa.copy(), fa.copy()
        accepted = np.zeros(active.size, dtype=bool)
        pending = np.arange(active.size)
        alpha = 1.0
        for _ in range(10):
            trial = np.clip(xa[pending] + alpha * step[pending], lo, hi)
            diff = value_fn(trial) - ta[pending]
            ft = np.einsum("kd,kd->k", diff, diff)
            # accept rounding-level increases so the last Newton step, which sharpens the
            # parameters after the distance itself has converged, is not refused
            ok = ft <= fa[pending] * (1 + 1e-15) + 1e-300
            chosen = pending[ok]
            x_new[chosen], f_new[chosen] = trial[ok], ft[ok]
            accepted[chosen] = True
            pending = pending[~ok]
            if pending.size == 0:
                break
            alpha *= 0.5
        moved = np.max(np.abs(x_new - xa) / extent, axis=1)
        # converged: the step is negligible, or no longer strictly decreases the distance
        done = ~accepted | (moved <= 1e-15) | (f_new >= fa)
        x[active], f[active] = x_new, f_new
        active = active[~done]
    if iterations > 1:
        # polish: once the distance has converged to rounding, the parameters may still be
        # off by ~sqrt(eps); two plain Newton steps, kept unless they lose more than rounding
        # (rounding of the distance itself is ~eps times the coordinates' magnitude)
        slack = 8 * np.finfo(float).eps * (np.max(np.abs(target), axis=1) + 1.0)
        for _ in range(2):
            trial = np.clip(x + step_fn(x, target), lo, hi)
            diff = value_fn(trial) - target
            ft = np.einsum("kd,kd->k", diff, diff)
            keep = np.sqrt(ft) <= np.sqrt(f) + slack
            x[keep], f[keep] = trial[keep], ft[keep]
    return x, f


def _seeded_minimise(step_fn: Any, value_fn: Any, target: np.ndarray, tree: Any,
                     samples: np.ndarray, lo: np.ndarray, hi: np.ndarray, seeds: int,
                     iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Run :func:`_minimise` from the ``seeds`` nearest samples of each target; keep the best."""
    seeds = min(seeds, samples.shape[0])
    if target.shape[0] == 0:
        return np.zeros((0, samples.shape[1])), np.zeros(0)
    _, nearest = tree.query(target, k=seeds)
    nearest = np.asarray(nearest).reshape(target.shape[0], seeds)
    start = samples[nearest.ravel()]
    repeated = np.repeat(target, seeds, axis=0)
    x, f = _minimise(step_fn, value_fn, repeated, start, lo, hi, iterations)
    f = f.reshape(target.shape[0], seeds)
    best = np.argmin(f, axis=1)
    x = x.reshape(target.shape[0], seeds, -1)[np.arange(target.shape[0]), best]
    return x, f[np.arange(target.shape[0]), best]


# ----------------------------------------------------------------------------------------
# NurbsCurve
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class NurbsCurve:
    """A clamped NURBS curve in 2D (uv or flat plane) or 3D.

    Parameters
    ----------
    degree : int
        Polynomial degree, >= 1.
    knots : (n + degree + 1,) float
        Full clamped knot vector (end knots repeated ``degree + 1`` times).
    control_points : (n, d) float
        Control points, ``d`` in (2, 3), ``n >= degree + 1``. Units are the caller's
        (uv units for curves in the parameter domain, metres otherwise).
    weights : (n,) float or None
        Positive finite weights; ``None`` for a non-rational B-spline.

    Raises
    ------
    DegreeError, KnotVectorError, WeightError, ShapeError
        On invalid input (all :class:`gridkit.errors.NurbsError`).

    Examples
    --------
    >>> quarter = NurbsCurve(2, [0, 0, 0, 1, 1, 1], [[1, 0], [1, 1], [0, 1]],
    ...                      weights=[1, 0.5 ** 0.5, 1])          # a quarter circle, r = 1
    >>> quarter.evaluate([0.0, 0.5, 1.0]).round(6)
    array([[1.      , 0.      ],
           [0.707107, 0.707107],
           [0.      , 1.      ]])
    >>> round(quarter.length(), 9)                               # pi / 2
    1.570796327
    """

    degree: int
    knots: np.ndarray
    control_points: np.ndarray
    weights: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        degree = _as_degree(self.degree, "degree")
        points = _float_array(self.control_points, "control_points")
        if points.ndim != 2 or points.shape[1] not in (2, 3):
            raise ShapeError(f"control_points must have shape (n, 2) or (n, 3), "
                             f"got {points.shape}")
        _check_finite(points, "control_points")
        count = points.shape[0]
        if count < degree + 1:
            raise DegreeError(f"degree {degree} needs at least {degree + 1} control points, "
                              f"got {count}")
        knots = _check_knots(self.knots, degree, count, "knots")
        weights = None if self.weights is None else _check_weights(self.weights, (count,))
        object.__setattr__(self, "degree", degree)
        object.__setattr__(self, "knots", _readonly(knots))
        object.__setattr__(self, "control_points", _readonly(points))
        object.__setattr__(self, "weights", None if weights is None else _readonly(weights))
        w = np.ones(count) if weights is None else weights
        object.__setattr__(self, "_homogeneous",
                           _readonly(np.concatenate([points * w[:, None], w[:, None]], axis=1)))

    # --- value semantics ------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, NurbsCurve):
            return NotImplemented
        if (self.weights is None) != (other.weights is None):
            return False
        return (self.degree == other.degree
                and np.array_equal(self.knots, other.knots)
                and np.array_equal(self.control_points, other.control_points)
                and (self.weights is None or np.array_equal(self.weights, other.weights)))

    def __hash__(self) -> int:
        w = b"" if self.weights is None else self.weights.tobytes()
        return hash((self.degree, self.knots.tobytes(), self.control_points.tobytes(), w))

    def __repr__(self) -> str:
        t0, t1 = self.domain
        kind = "rational" if self.is_rational else "non-rational"
        return (f"NurbsCurve(degree {self.degree}, {self.count} control points in "
                f"{self.dim}D, {kind}, domain [{t0:.6g}, {t1:.6g}])")

    # --- properties -------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Dimension of the control points, 2 or 3."""
        return int(self.control_points.shape[1])

    @property
    def count(self) -> int:
        """Number of control points."""
        return int(self.control_points.shape[0])

    @property
    def domain(self) -> tuple[float, float]:
        """Parameter domain ``(t0, t1)``."""
        return float(self.knots[0]), float(self.knots[-1])

    @property
    def is_rational(self) -> bool:
        """True when the curve has weights."""
        return self.weights is not None

    # --- evaluation -------------------------------------------------------------------
    def _params(self, t: Any, name: str = "t") -> np.ndarray:
        arr = _float_array(t, name)
        if arr.ndim == 0:
            arr = arr[None]
        if arr.ndim != 1:
            raise ShapeError(f"{name} must be a scalar or have shape (k,), got {arr.shape}")
        _check_finite(arr, name)
        t0, t1 = self.domain
        return np.clip(arr, t0, t1)

    def _derivatives(self, t: np.ndarray, order: int) -> np.ndarray:
        span = _spans(self.knots, self.degree, self.count, t)
        basis = _basis(self.knots, self.degree, t, span, order)
        index = span[:, None] - self.degree + np.arange(self.degree + 1)
        net = self.control_points if self.weights is None else self._homogeneous
        patch = np.take(net, index, axis=0)  # (k, p + 1, width)
        ders = np.matmul(basis, patch)  # (k, order + 1, width)
        if self.weights is None:
            return ders
        return _rational_curve(ders)

    def evaluate(self, t: Any) -> np.ndarray:
        """Points on the curve.

        Parameters
        ----------
        t : (k,) float or float
            Parameters (clamped to :attr:`domain`).

        Returns
        -------
        (k, d) float
        """
        return self._derivatives(self._params(t), 0)[:, 0]

    def derivatives(self, t: Any, order: int = 1) -> np.ndarray:
        """Point and derivatives with respect to t.

        Returns
        -------
        (k, order + 1, d) float
            ``[:, j]`` is the j-th derivative (``[:, 0]`` the point).
        """
        return self._derivatives(self._params(t), _as_order(order))

    def tangents(self, t: Any) -> np.ndarray:
        """Unit tangents ``(k, d)`` (zero where the first derivative vanishes)."""
        d1 = self.derivatives(t, 1)[:, 1]
        norm = np.linalg.norm(d1, axis=1, keepdims=True)
        return np.divide(d1, norm, out=np.zeros_like(d1), where=norm > 0)

    def sample(self, count: int) -> np.ndarray:
        """``(count, d)`` points at uniform parameters, ends included."""
        count = _as_count(count, "count", 2, MAX_COUNT)
        t0, t1 = self.domain
        return self.evaluate(np.linspace(t0, t1, count))

    # --- closest points ---------------------------------------------------------------
    def _samples(self) -> tuple[np.ndarray, Any]:
        if "samples" not in self._cache:
            from scipy.spatial import cKDTree

            t0, t1 = self.domain
            count = int(np.clip(16 * self.count, 64, 4000))
            t = np.linspace(t0, t1, count)
            self._cache["samples"] = (t[:, None], cKDTree(self.evaluate(t)))
        return self._cache["samples"]

    def _step(self, t: np.ndarray, target: np.ndarray) -> np.ndarray:
        t0, t1 = self.domain
        d = self._derivatives(t[:, 0], 2)
        return _curve_step(d, target, t, np.array([t0]), np.array([t1]))

    def _value(self, t: np.ndarray) -> np.ndarray:
        return self._derivatives(t[:, 0], 0)[:, 0]

    def closest_points(self, points: Any, t0: Any = None, *, iterations: int = 50,
                       seeds: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points on the curve, by seeded projected Newton iteration.

        Parameters
        ----------
        points : (k, d) float
            Query points in the curve's units.
        t0 : (k,) float, optional
            Warm start: Newton from these parameters only (no global search).
        iterations : int
            Maximum Newton iterations.
        seeds : int
            Without ``t0``: Newton runs from this many nearest samples of a dense sampling
            (KD-tree) and the best result is kept.

        Returns
        -------
        t : (k,) float
            Parameters in the domain.
        points : (k, d) float
            Closest points.
        distance : (k,) float
        """
        target = _points(points, self.dim, "points")
        lo, hi = (np.array([x]) for x in self.domain)
        iterations = _as_count(iterations, "iterations", 1)
        if t0 is None:
            samples, tree = self._samples()
            t, _ = _seeded_minimise(self._step, self._value, target, tree, samples, lo, hi,
                                    _as_count(seeds, "seeds", 1), iterations)
        else:
            start = self._params(t0, "t0")
            if start.shape[0] != target.shape[0]:
                raise ShapeError(f"t0 must have shape ({target.shape[0]},) to match points, "
                                 f"got {start.shape}")
            t, _ = _minimise(self._step, self._value, target, start[:, None], lo, hi,
                             iterations)
        t = t[:, 0]
        closest = self.evaluate(t)
        return t, closest, np.linalg.norm(closest - target, axis=1)

    def project_step(self, points: Any, t: Any) -> np.ndarray:
        """One clamped, safeguarded Newton step of the closest-point problem from ``t``.

        Returns ``(k,)`` parameters whose points are no farther from ``points`` than
        those at ``t``.
        """
        target = _points(points, self.dim, "points")
        start = self._params(t, "t")
        if start.shape[0] != target.shape[0]:
            raise ShapeError(f"t must have shape ({target.shape[0]},) to match points, "
                             f"got {start.shape}")
        lo, hi = (np.array([x]) for x in self.domain)
        out, _ = _minimise(self._step, self._value, target, start[:, None], lo, hi, 1)
        return out[:, 0]

    # --- length -----------------------------------------------------------------------
    _GAUSS_ORDER = 16

    def _speed_integral(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Integral of |C'(t)| over each ``[a, b]`` by 16-point Gauss-Legendre, ``(m,)``."""
        nodes, wts = np.polynomial.legendre.leggauss(self._GAUSS_ORDER)
        half = (b - a) / 2
        t = ((a + b) / 2)[None, :] + half[None, :] * nodes[:, None]  # (g, m)
        d1 = self._derivatives(t.ravel(), 1)[:, 1]
        speed = np.linalg.norm(d1, axis=1).reshape(t.shape)
        return half * (wts @ speed)

    def _length_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Breaks ``(m + 1,)`` (knot spans, each split into equal pieces) and cumulative
        arc length at each break, refined until the total changes by < 1e-13 relative."""
        if "length" not in self._cache:
            spans = np.unique(self.knots)
            pieces = 1
            previous = None
            while True:
                fractions = np.linspace(0.0, 1.0, pieces + 1)[:-1]
                starts = spans[:-1, None] + np.diff(spans)[:, None] * fractions[None, :]
                breaks = np.append(starts.ravel(), spans[-1])
                piece = self._speed_integral(breaks[:-1], breaks[1:])
                total = float(piece.sum())
                if previous is not None and (abs(total - previous) <= 1e-13 * total
                                             or pieces >= 1024):
                    break
                if self.degree == 1 and not self.is_rational:
                    break  # constant speed per span: Gauss-Legendre is exact
                previous = total
                pieces *= 2
            cumulative = np.concatenate([[0.0], np.cumsum(piece)])
            self._cache["length"] = (breaks, cumulative)
        return self._cache["length"]

    def length(self) -> float:
        """Arc length over the whole domain (Gauss-Legendre per knot span, refined by
        span subdivision until converged to about 1e-13 relative)."""
        return float(self._length_table()[1][-1])

    def arc_length(self, t: Any) -> np.ndarray:
        """Arc length from the domain start to each parameter, ``(k,)``."""
        t = self._params(t)
        breaks, cumulative = self._length_table()
        piece = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, breaks.size - 2)
        return cumulative[piece] + self._speed_integral(breaks[piece], t)

    def param_at_length(self, s: Any) -> np.ndarray:
        """Parameters at arc lengths ``s (k,)`` from the start (clamped to [0, length]).

        Safeguarded Newton (bisection fallback) inside the Gauss-Legendre piece holding
        each length; accurate to about 1e-13 of the curve length.
        """
        s = _float_array(s, "s")
        if s.ndim == 0:
            s = s[None]
        if s.ndim != 1:
            raise ShapeError(f"s must be a scalar or have shape (k,), got {s.shape}")
        _check_finite(s, "s")
        breaks, cumulative = self._length_table()
        total = cumulative[-1]
        s = np.clip(s, 0.0, total)
        piece = np.clip(np.searchsorted(cumulative, s, side="right") - 1, 0, breaks.size - 2)
        lo, hi = breaks[piece].copy(), breaks[piece + 1].copy()
        start = breaks[piece]
        target = s - cumulative[piece]
        piece_length = cumulative[piece + 1] - cumulative[piece]
        with np.errstate(divide="ignore", invalid="ignore"):
            fraction = np.where(piece_length > 0, target / piece_length, 0.0)
        t = lo + (hi - lo) * np.clip(fraction, 0.0, 1.0)
        for _ in range(60):
            error = self._speed_integral(start, t) - target
            if np.all(np.abs(error) <= 1e-14 * max(total, 1e-300)):
                break
            hi = np.where(error > 0, t, hi)
            lo = np.where(error <= 0, t, lo)
            speed = np.linalg.norm(self._derivatives(t, 1)[:, 1], axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                newton = t - error / speed
            inside = np.isfinite(newton) & (newton > lo) & (newton < hi)
            t = np.where(inside, newton, (lo + hi) / 2)
        return t

    def divide_by_count(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Divide into ``count`` pieces of equal arc length.

        Returns
        -------
        t : (count + 1,) float
        points : (count + 1, d) float
            Ends included.
        """
        count = _as_count(count, "count", 1, MAX_COUNT)
        t = self.param_at_length(np.linspace(0.0, self.length(), count + 1))
        t[0], t[-1] = self.domain
        return t, self.evaluate(t)

    def divide_by_length(self, length: float) -> tuple[np.ndarray, np.ndarray]:
        """Points at arc-length steps of ``length`` from the start, end point appended.

        The last piece may be shorter than ``length`` (a remainder below 1e-9 of the
        curve length is absorbed: the end point replaces the last step point).

        Returns
        -------
        t : (k,) float
        points : (k, d) float
        """
        step = _as_positive(length, "length")
        total = self.length()
        steps = int(math.floor(total / step * (1 + 1e-12)))
        if steps > MAX_COUNT:
            raise NurbsError(f"length {step} gives {steps} pieces on a curve of length "
                             f"{total}; at most 10 million are allowed")
        s = step * np.arange(steps + 1, dtype=float)
        if total - s[-1] <= 1e-9 * total:
            s[-1] = total
        else:
            s = np.append(s, total)
        if s.size == 1:
            s = np.array([0.0, total])
        t = self.param_at_length(s)
        t[0], t[-1] = self.domain
        return t, self.evaluate(t)

    # --- editing ----------------------------------------------------------------------
    def extend(self, start: float = 0.0, end: float = 0.0) -> NurbsCurve:
        """Extend by tangent lines of lengths ``start`` and ``end`` at the two ends.

        The result is one curve of the same degree: each extension is a straight
        degree-``p`` Bezier piece joined at a ``p``-fold knot. Its parameter length is
        chosen so the speed matches the curve's end speed (C1 join), so the domain grows
        to ``[t0 - start / |C'(t0)|, t1 + end / |C'(t1)|]``.

        Parameters
        ----------
        start, end : float
            Extension lengths (>= 0) in the curve's own units.
        """
        start = _as_positive(start, "start", allow_zero=True)
        end = _as_positive(end, "end", allow_zero=True)
        if start == 0.0 and end == 0.0:
            return self
        p = self.degree
        t0, t1 = self.domain
        ders = self._derivatives(np.array([t0, t1]), 1)
        w = np.ones(self.count) if self.weights is None else np.asarray(self.weights)
        points = [np.asarray(self.control_points)]
        weights = [w]
        knots = np.asarray(self.knots)
        knots_start = [knots[1:-1]]
        fraction = np.arange(p) / p  # Bezier control points evenly spaced along the line
        for side, amount in (("start", start), ("end", end)):
            if amount == 0.0:
                continue
            index = 0 if side == "start" else 1
            speed = float(np.linalg.norm(ders[index, 1]))
            if not speed > 0:
                raise NurbsError(f"cannot extend at the {side}: the tangent there is zero")
            tangent = ders[index, 1] / speed
            delta = amount / speed
            if side == "start":
                anchor = self.control_points[0]
                line = anchor - (1.0 - fraction)[:, None] * amount * tangent
                points.insert(0, line)
                weights.insert(0, np.full(p, w[0]))
                knots_start.insert(0, np.full(p + 1, t0 - delta))
            else:
                anchor = self.control_points[-1]
                line = anchor + (1.0 - fraction[::-1])[:, None] * amount * tangent
                points.append(line)
                weights.append(np.full(p, w[-1]))
                knots_start.append(np.full(p + 1, t1 + delta))
        if start == 0.0:
            knots_start.insert(0, np.array([t0]))
        if end == 0.0:
            knots_start.append(np.array([t1]))
        new_weights = None if self.weights is None else np.concatenate(weights)
        return NurbsCurve(p, np.concatenate(knots_start), np.vstack(points), new_weights)

    def reversed(self) -> NurbsCurve:
        """The same curve traversed backwards over the same domain."""
        t0, t1 = self.domain
        weights = None if self.weights is None else self.weights[::-1]
        return NurbsCurve(self.degree, (t0 + t1) - self.knots[::-1],
                          self.control_points[::-1], weights)

    def is_closed(self, tol: float = 1e-9) -> bool:
        """True when the end points coincide within ``tol * max(1, extent)``, where
        extent is the diagonal of the control points' bounding box."""
        tol = _as_positive(tol, "tol", allow_zero=True)
        ends = self.evaluate(np.array(self.domain))
        extent = float(np.linalg.norm(np.ptp(self.control_points, axis=0)))
        return bool(np.linalg.norm(ends[1] - ends[0]) <= tol * max(1.0, extent))

    # --- constructors -----------------------------------------------------------------
    @classmethod
    def interpolate(cls, points: Any, degree: int = 3) -> NurbsCurve:
        """Global interpolation through ``points (k, d)`` (P&T 9.2.1).

        Chord-length parameters on [0, 1] and knots by averaging. The degree is lowered to
        ``k - 1`` when there are too few points.
        """
        degree = _as_degree(degree, "degree")
        arr = _float_array(points, "points")
        if arr.ndim != 2 or arr.shape[1] not in (2, 3) or arr.shape[0] < 2:
            raise ShapeError(f"points must have shape (k, 2) or (k, 3) with k >= 2, "
                             f"got {arr.shape}")
        _check_finite(arr, "points")
        chord = np.linalg.norm(np.diff(arr, axis=0), axis=1)
        if np.any(chord == 0):
            raise ShapeError("points must not repeat consecutively (zero chord length)")
        p = min(degree, arr.shape[0] - 1)
        params = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
        params[-1] = 1.0
        count = arr.shape[0]
        # knots by averaging: u_{j+p} = mean(params[j:j+p]), j = 1 .. count - p - 1
        if count - p - 1 > 0:
            windows = np.lib.stride_tricks.sliding_window_view(params[1:-1], p)
            inner = windows.mean(axis=1)
        else:
            inner = np.zeros(0)
        knots = np.concatenate([np.zeros(p + 1), inner, np.ones(p + 1)])
        # banded collocation system (P&T 9.2.1), solved sparse so long point lists are cheap
        from scipy.sparse import csc_matrix
        from scipy.sparse.linalg import spsolve

        span = _spans(knots, p, count, params)
        basis = _basis(knots, p, params, span, 0)[:, 0]
        rows = np.repeat(np.arange(count), p + 1)
        cols = (span[:, None] - p + np.arange(p + 1)).ravel()
        matrix = csc_matrix((basis.ravel(), (rows, cols)), shape=(count, count))
        with np.errstate(all="ignore"):
            control = np.asarray(spsolve(matrix, arr)).reshape(count, arr.shape[1])
        if not np.all(np.isfinite(control)):
            raise NurbsError("interpolation system is singular for these points")
        return cls(p, knots, control)

    @classmethod
    def from_geomdl(cls, obj: Any) -> NurbsCurve:
        """From a geomdl 5 ``BSpline.Curve`` or ``NURBS.Curve`` (weights read from
        ``ctrlptsw``, whose coordinates are stored multiplied by the weight)."""
        try:
            degree = obj.degree
            knots = list(obj.knotvector)
            rational = bool(getattr(obj, "rational", False))
            if rational:
                weighted = np.array(obj.ctrlptsw, dtype=float)
            else:
                points = np.array(obj.ctrlpts, dtype=float)
        except (AttributeError, TypeError, ValueError) as exc:
            raise NurbsError(f"obj must be a geomdl curve ({exc})") from None
        if rational:
            if weighted.ndim != 2 or weighted.shape[1] < 2:
                raise ShapeError(f"geomdl ctrlptsw must be (n, d + 1), got {weighted.shape}")
            weights = weighted[:, -1]
            if np.any(weights <= 0) or not np.all(np.isfinite(weights)):
                raise WeightError("geomdl weights must be finite and > 0")
            return cls(degree, knots, weighted[:, :-1] / weights[:, None], weights)
        return cls(degree, knots, points)

    def to_geomdl(self) -> Any:
        """A geomdl 5 ``NURBS.Curve`` (rational) or ``BSpline.Curve`` with the same knots
        (not normalised: ``normalize_kv=False``)."""
        from geomdl import NURBS, BSpline

        if self.is_rational:
            curve = NURBS.Curve(normalize_kv=False)
            curve.degree = self.degree
            curve.ctrlptsw = np.asarray(self._homogeneous).tolist()
        else:
            curve = BSpline.Curve(normalize_kv=False)
            curve.degree = self.degree
            curve.ctrlpts = self.control_points.tolist()
        curve.knotvector = self.knots.tolist()
        return curve

    # --- constructors -----------------------------------------------------------------
    @classmethod
    def polyline(cls, points: Any, closed: bool = False) -> NurbsCurve:
        """Degree-1 curve through ``points (k, d)``, parameter = cumulative chord length.

        Consecutive duplicate points are dropped. ``closed=True`` appends the first point
        when the last one differs from it.
        """
        arr = _float_array(points, "points")
        if arr.ndim != 2 or arr.shape[1] not in (2, 3):
            raise ShapeError(f"points must have shape (k, 2) or (k, 3), got {arr.shape}")
        _check_finite(arr, "points")
        if closed and arr.shape[0] >= 1 and np.any(arr[0] != arr[-1]):
            arr = np.vstack([arr, arr[:1]])
        if arr.shape[0] >= 2:
            keep = np.concatenate([[True], np.any(np.diff(arr, axis=0) != 0, axis=1)])
            arr = arr[keep]
        if arr.shape[0] < 2:
            raise ShapeError("points must contain at least 2 distinct points for a polyline")
        chord = np.linalg.norm(np.diff(arr, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(chord)])
        knots = np.concatenate([[0.0], s, [s[-1]]])
        return cls(1, knots, arr)

    @classmethod
    def circle(cls, center: Any, radius: float) -> NurbsCurve:
        """Rational quadratic circle, counter-clockwise, 9 control points, domain [0, 1].

        Parameters
        ----------
        center : (d,) float
            Centre, ``d`` in (2, 3); a 3D circle lies in the plane z = center[2].
        radius : float
            Radius > 0.
        """
        c = _float_array(center, "center")
        if c.ndim != 1 or c.shape[0] not in (2, 3):
            raise ShapeError(f"center must have shape (2,) or (3,), got {c.shape}")
        _check_finite(c, "center")
        r = _as_positive(radius, "radius")
        square = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1],
                           [1, -1], [1, 0]], dtype=float) * r
        points = np.zeros((9, c.shape[0]))
        points[:, :2] = square
        points += c
        weights = np.array([1, _HALF_SQRT2] * 4 + [1], dtype=float)
        knots = np.array([0, 0, 0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1, 1, 1], dtype=float)
        return cls(2, knots, points, weights)

    # --- plain data -------------------------------------------------------------------
    def to_data(self) -> dict[str, Any]:
        """The curve as plain data (lists and numbers), the keys of :meth:`from_data`.

        Returns
        -------
        dict
            ``degree``, ``knots`` (full clamped), ``control_points`` (``(n, d)`` nested lists)
            and, for a rational curve only, ``weights``. This is the layout of a case file's
            ``nurbs = {...}`` loop or guide (``docs/case-format.md``).

        Examples
        --------
        >>> line = NurbsCurve(1, [0, 0, 1, 1], [[0, 0], [2, 1]])
        >>> line.to_data()
        {'degree': 1, 'knots': [0.0, 0.0, 1.0, 1.0], 'control_points': [[0.0, 0.0], [2.0, 1.0]]}
        >>> NurbsCurve.from_data(line.to_data()) == line
        True
        """
        data: dict[str, Any] = {"degree": self.degree, "knots": self.knots.tolist(),
                                "control_points": self.control_points.tolist()}
        if self.weights is not None:
            data["weights"] = self.weights.tolist()
        return data

    @classmethod
    def from_data(cls, data: Mapping[str, Any], *, where: str = "",
                  dim: int | None = None) -> NurbsCurve:
        """Build a curve from plain data (:meth:`to_data`'s layout), checking every key.

        Parameters
        ----------
        data : mapping
            ``degree``, ``knots``, ``control_points`` and optionally ``weights``, as plain
            numbers and lists (parsed TOML or JSON).
        where : str
            Where the data came from, the start of every key named in an error
            (``"guides[0].nurbs"`` gives ``guides[0].nurbs.knots: ...``).
        dim : {2, 3} or None
            The dimension the caller needs (2: uv or the flat plane); None accepts both.

        Raises
        ------
        NurbsError
            A missing, unknown or mistyped key (named), or a curve the constructor refuses.

        Examples
        --------
        >>> NurbsCurve.from_data({"degree": 1, "knots": [0, 0, 1, 1],
        ...                       "control_points": [[0, 0], [1, 1]]})
        NurbsCurve(degree 1, 2 control points in 2D, non-rational, domain [0, 1])
        >>> try:
        ...     NurbsCurve.from_data({"degree": 1, "knots": [0, 0, 1, 1]}, where="outer")
        ... except NurbsError as exc:
        ...     print(exc)
        outer.control_points: missing; a NURBS curve needs degree, knots and control_points ...
        """
        table, fail = _data_of(data, where, _CURVE_KEYS, "a NURBS curve")
        degree = data_integer(table["degree"], "degree", fail, 1)
        knots = data_array(table["knots"], "knots", (None,),
                           "an array of numbers (a full clamped knot vector)", fail)
        points = {2: "an array of [u, v] points", 3: "an array of [x, y, z] points"}
        cps = data_array(table["control_points"], "control_points", (None, dim),
                         points.get(dim, "an array of 2D or 3D points"), fail)
        weights = None
        if "weights" in table:
            weights = data_array(table["weights"], "weights", (None,),
                                 "an array of positive numbers", fail)
        return _built(lambda: cls(degree, knots, cps, weights), where)


# ----------------------------------------------------------------------------------------
# NurbsSurface
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class NurbsSurface:
    """A clamped tensor-product NURBS surface in 3D.

    Parameters
    ----------
    degree_u, degree_v : int
        Degrees, >= 1.
    knots_u : (nu + degree_u + 1,) float
    knots_v : (nv + degree_v + 1,) float
        Full clamped knot vectors.
    control_points : (nu, nv, 3) float
        Control net in metres, first index along u.
    weights : (nu, nv) float or None
        Positive finite weights; ``None`` for a non-rational surface.

    Raises
    ------
    DegreeError, KnotVectorError, WeightError, ShapeError
        On invalid input (all :class:`gridkit.errors.NurbsError`).

    Examples
    --------
    >>> saddle = NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
    ...                       [[[0, 0, 0], [0, 1, 1]], [[1, 0, 1], [1, 1, 0]]])
    >>> saddle.evaluate([[0.5, 0.5]])
    array([[0.5, 0.5, 0.5]])
    >>> uv, xyz, distance = saddle.closest_points(saddle.evaluate([[0.3, 0.6]]))
    >>> uv.round(9), distance.round(9)
    (array([[0.3, 0.6]]), array([0.]))
    """

    degree_u: int
    degree_v: int
    knots_u: np.ndarray
    knots_v: np.ndarray
    control_points: np.ndarray
    weights: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        degree_u = _as_degree(self.degree_u, "degree_u")
        degree_v = _as_degree(self.degree_v, "degree_v")
        points = _float_array(self.control_points, "control_points")
        if points.ndim != 3 or points.shape[2] != 3:
            raise ShapeError(f"control_points must have shape (nu, nv, 3), got {points.shape}")
        _check_finite(points, "control_points")
        nu, nv = points.shape[:2]
        if nu < degree_u + 1:
            raise DegreeError(f"degree_u {degree_u} needs at least {degree_u + 1} control "
                              f"points along u, got {nu}")
        if nv < degree_v + 1:
            raise DegreeError(f"degree_v {degree_v} needs at least {degree_v + 1} control "
                              f"points along v, got {nv}")
        knots_u = _check_knots(self.knots_u, degree_u, nu, "knots_u")
        knots_v = _check_knots(self.knots_v, degree_v, nv, "knots_v")
        weights = None if self.weights is None else _check_weights(self.weights, (nu, nv))
        object.__setattr__(self, "degree_u", degree_u)
        object.__setattr__(self, "degree_v", degree_v)
        object.__setattr__(self, "knots_u", _readonly(knots_u))
        object.__setattr__(self, "knots_v", _readonly(knots_v))
        object.__setattr__(self, "control_points", _readonly(points))
        object.__setattr__(self, "weights", None if weights is None else _readonly(weights))
        w = np.ones((nu, nv)) if weights is None else weights
        object.__setattr__(self, "_homogeneous",
                           _readonly(np.concatenate([points * w[..., None], w[..., None]],
                                                    axis=2)))

    # --- value semantics ------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, NurbsSurface):
            return NotImplemented
        if (self.weights is None) != (other.weights is None):
            return False
        return (self.degree_u == other.degree_u and self.degree_v == other.degree_v
                and np.array_equal(self.knots_u, other.knots_u)
                and np.array_equal(self.knots_v, other.knots_v)
                and np.array_equal(self.control_points, other.control_points)
                and (self.weights is None or np.array_equal(self.weights, other.weights)))

    def __hash__(self) -> int:
        w = b"" if self.weights is None else self.weights.tobytes()
        return hash((self.degree_u, self.degree_v, self.knots_u.tobytes(),
                     self.knots_v.tobytes(), self.control_points.tobytes(), w))

    def __repr__(self) -> str:
        (u0, u1), (v0, v1) = self.domain
        nu, nv = self.count
        kind = "rational" if self.is_rational else "non-rational"
        return (f"NurbsSurface(degrees ({self.degree_u}, {self.degree_v}), {nu} x {nv} "
                f"control points, {kind}, domain [{u0:.6g}, {u1:.6g}] x [{v0:.6g}, {v1:.6g}])")

    # --- properties -------------------------------------------------------------------
    @property
    def count(self) -> tuple[int, int]:
        """Control net size ``(nu, nv)``."""
        return int(self.control_points.shape[0]), int(self.control_points.shape[1])

    @property
    def domain(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Parameter domain ``((u0, u1), (v0, v1))``."""
        return ((float(self.knots_u[0]), float(self.knots_u[-1])),
                (float(self.knots_v[0]), float(self.knots_v[-1])))

    @property
    def is_rational(self) -> bool:
        """True when the surface has weights."""
        return self.weights is not None

    # --- evaluation -------------------------------------------------------------------
    def _uv(self, uv: Any, name: str = "uv") -> np.ndarray:
        arr = _points(uv, 2, name)
        (u0, u1), (v0, v1) = self.domain
        return np.column_stack([np.clip(arr[:, 0], u0, u1), np.clip(arr[:, 1], v0, v1)])

    def _axis(self, values: Any, name: str, lo: float, hi: float) -> np.ndarray:
        arr = _float_array(values, name)
        if arr.ndim == 0:
            arr = arr[None]
        if arr.ndim != 1:
            raise ShapeError(f"{name} must have shape (k,), got {arr.shape}")
        _check_finite(arr, name)
        return np.clip(arr, lo, hi)

    def _derivatives(self, uv: np.ndarray, order: int) -> np.ndarray:
        pu, pv = self.degree_u, self.degree_v
        nu, nv = self.count
        u, v = uv[:, 0], uv[:, 1]
        span_u = _spans(self.knots_u, pu, nu, u)
        span_v = _spans(self.knots_v, pv, nv, v)
        basis_u = _basis(self.knots_u, pu, u, span_u, order)
        basis_v = _basis(self.knots_v, pv, v, span_v, order)
        k = uv.shape[0]
        index_u = span_u[:, None] - pu + np.arange(pu + 1)
        index_v = span_v[:, None] - pv + np.arange(pv + 1)
        flat_index = (index_u[:, :, None] * nv + index_v[:, None, :]).reshape(-1)
        net = self.control_points if self.weights is None else self._homogeneous
        width = net.shape[2]
        patch = np.take(net.reshape(nu * nv, width), flat_index, axis=0)
        patch = patch.reshape(k, (pu + 1) * (pv + 1), width)
        # tensor-product basis weights for every (i, j) derivative pair, then one batched
        # contraction with the control patch
        tensor = basis_u[:, :, None, :, None] * basis_v[:, None, :, None, :]
        tensor = tensor.reshape(k, (order + 1) ** 2, (pu + 1) * (pv + 1))
        out = np.matmul(tensor, patch).reshape(k, order + 1, order + 1, width)
        if order > 0:
            mask = np.add.outer(np.arange(order + 1), np.arange(order + 1)) > order
            out[:, mask] = 0.0
        if self.weights is None:
            return out
        return _rational_surface(out, order)

    def evaluate(self, uv: Any) -> np.ndarray:
        """Points on the surface.

        Parameters
        ----------
        uv : (k, 2) float
            Parameters (clamped to :attr:`domain`); a single ``(2,)`` pair gives ``(1, 3)``.

        Returns
        -------
        (k, 3) float, metres
        """
        return self._derivatives(self._uv(uv), 0)[:, 0, 0]

    def evaluate_grid(self, u: Any, v: Any) -> np.ndarray:
        """Points on the tensor grid ``u x v`` (fast path by design matrices).

        Parameters
        ----------
        u : (a,) float
        v : (b,) float

        Returns
        -------
        (a, b, 3) float, metres; ``[i, j]`` is the point at ``(u[i], v[j])``.
        """
        (u0, u1), (v0, v1) = self.domain
        u = self._axis(u, "u", u0, u1)
        v = self._axis(v, "v", v0, v1)
        nu, nv = self.count
        matrix_u = _design(self.knots_u, self.degree_u, nu, u)[0]  # (a, nu)
        matrix_v = _design(self.knots_v, self.degree_v, nv, v)[0]  # (b, nv)
        if "net_by_component" not in self._cache:  # (width, nu, nv), contiguous
            net = self._homogeneous if self.weights is not None else self.control_points
            self._cache["net_by_component"] = np.ascontiguousarray(np.moveaxis(net, 2, 0))
        net = self._cache["net_by_component"]
        grid = np.matmul(np.matmul(matrix_u, net), matrix_v.T)  # (width, a, b)
        if self.weights is not None:
            grid = grid[:3] / grid[3]
        return np.ascontiguousarray(np.moveaxis(grid, 0, 2))

    def derivatives(self, uv: Any, order: int = 1) -> np.ndarray:
        """Point and partial derivatives.

        Returns
        -------
        (k, order + 1, order + 1, 3) float
            ``[:, i, j]`` is d^(i+j) S / du^i dv^j; entries with ``i + j > order`` are zero.
        """
        return self._derivatives(self._uv(uv), _as_order(order))

    def normals(self, uv: Any) -> np.ndarray:
        """Unit normals ``Su x Sv``, ``(k, 3)``.

        Where ``Su x Sv`` vanishes (a degenerate edge such as a sphere's pole) the normal
        is taken at a parameter nudged by 1e-7 of the domain towards its centre; a normal
        still undefined there is returned as zeros.
        """
        uv = self._uv(uv)
        d = self._derivatives(uv, 1)
        n = np.cross(d[:, 1, 0], d[:, 0, 1])
        size = np.linalg.norm(n, axis=1)
        # degenerate where |Su x Sv| is negligible against the larger derivative squared
        scale = np.maximum(np.linalg.norm(d[:, 1, 0], axis=1),
                           np.linalg.norm(d[:, 0, 1], axis=1)) ** 2
        bad = (size <= 1e-10 * scale) | (size == 0)
        if np.any(bad):
            (u0, u1), (v0, v1) = self.domain
            centre = np.array([(u0 + u1) / 2, (v0 + v1) / 2])
            nudged = uv[bad] + 1e-7 * (centre - uv[bad])
            d2 = self._derivatives(nudged, 1)
            n[bad] = np.cross(d2[:, 1, 0], d2[:, 0, 1])
            size = np.linalg.norm(n, axis=1)
        return np.divide(n, size[:, None], out=np.zeros_like(n), where=size[:, None] > 0)

    # --- closest points ---------------------------------------------------------------
    def _samples(self) -> tuple[np.ndarray, Any]:
        if "samples" not in self._cache:
            from scipy.spatial import cKDTree

            (u0, u1), (v0, v1) = self.domain
            nu, nv = self.count
            # dense enough for strongly rational or wavy nets; built once per surface
            u = np.linspace(u0, u1, int(np.clip(16 * nu, 64, 256)))
            v = np.linspace(v0, v1, int(np.clip(16 * nv, 64, 256)))
            grid = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
            xyz = self.evaluate_grid(u, v).reshape(-1, 3)
            self._cache["samples"] = (grid, cKDTree(xyz))
        return self._cache["samples"]

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        (u0, u1), (v0, v1) = self.domain
        return np.array([u0, v0]), np.array([u1, v1])

    def _step(self, uv: np.ndarray, target: np.ndarray) -> np.ndarray:
        lo, hi = self._bounds()
        return _surface_step(self._derivatives(uv, 2), target, uv, lo, hi)

    def _value(self, uv: np.ndarray) -> np.ndarray:
        return self._derivatives(uv, 0)[:, 0, 0]

    def closest_points(self, xyz: Any, uv0: Any = None, *, iterations: int = 50,
                       seeds: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points on the surface, by seeded projected Newton iteration.

        Parameters
        ----------
        xyz : (k, 3) float
            Query points, metres.
        uv0 : (k, 2) float, optional
            Warm start: Newton from these parameters only (no global search).
        iterations : int
            Maximum Newton iterations.
        seeds : int
            Without ``uv0``: Newton runs from this many nearest samples of a dense grid
            (KD-tree) and the best result is kept.

        Returns
        -------
        uv : (k, 2) float
            Parameters in the domain.
        xyz : (k, 3) float
            Closest points, metres.
        distance : (k,) float
            Distances, metres.
        """
        target = _points(xyz, 3, "xyz")
        lo, hi = self._bounds()
        iterations = _as_count(iterations, "iterations", 1)
        if uv0 is None:
            samples, tree = self._samples()
            uv, _ = _seeded_minimise(self._step, self._value, target, tree, samples, lo, hi,
                                     _as_count(seeds, "seeds", 1), iterations)
        else:
            start = self._uv(uv0, "uv0")
            if start.shape[0] != target.shape[0]:
                raise ShapeError(f"uv0 must have shape ({target.shape[0]}, 2) to match xyz, "
                                 f"got {start.shape}")
            uv, _ = _minimise(self._step, self._value, target, start, lo, hi, iterations)
        closest = self.evaluate(uv)
        return uv, closest, np.linalg.norm(closest - target, axis=1)

    def project_step(self, xyz: Any, uv: Any) -> np.ndarray:
        """One clamped, safeguarded Newton step of the closest-point problem from ``uv``.

        Parameters
        ----------
        xyz : (k, 3) float
            Points to project, metres.
        uv : (k, 2) float
            Current parameters (e.g. of the previous iteration).

        Returns
        -------
        (k, 2) float
            New parameters in the domain; ``S(new)`` is never farther from ``xyz`` than
            ``S(uv)`` (the step is halved until it does not increase the distance).
        """
        target = _points(xyz, 3, "xyz")
        start = self._uv(uv, "uv")
        if start.shape[0] != target.shape[0]:
            raise ShapeError(f"uv must have shape ({target.shape[0]}, 2) to match xyz, "
                             f"got {start.shape}")
        lo, hi = self._bounds()
        out, _ = _minimise(self._step, self._value, target, start, lo, hi, 1)
        return out

    # --- fitting and conversion -------------------------------------------------------
    @classmethod
    def fit(cls, points: Any, count_u: int, count_v: int, degree_u: int = 3,
            degree_v: int = 3, u: Any = None, v: Any = None) -> NurbsSurface:
        """Least-squares fit of a grid of points (non-rational).

        The tensor-product least-squares problem ``N_u P N_v^T = X`` is solved separably
        (first along u, then along v), which equals the full least-squares solution.

        Parameters
        ----------
        points : (a, b, 3) float
            Grid of points, metres; ``points[i, j]`` is at parameters ``(u[i], v[j])``.
        count_u, count_v : int
            Control points along u and v (``degree + 1 <= count <= a`` resp. ``b``).
        degree_u, degree_v : int
        u : (a,) float, optional
            Non-decreasing parameters of the rows, default uniform on [0, 1].
        v : (b,) float, optional
            Parameters of the columns, default uniform on [0, 1].

        Returns
        -------
        NurbsSurface
            Knots uniform clamped over ``[u[0], u[-1]] x [v[0], v[-1]]``.
        """
        grid = _float_array(points, "points")
        if grid.ndim != 3 or grid.shape[2] != 3:
            raise ShapeError(f"points must have shape (a, b, 3), got {grid.shape}")
        _check_finite(grid, "points")
        a, b = grid.shape[:2]
        degree_u = _as_degree(degree_u, "degree_u")
        degree_v = _as_degree(degree_v, "degree_v")
        params = []
        for name, values, size in (("u", u, a), ("v", v, b)):
            if values is None:
                values = np.linspace(0.0, 1.0, size)
            arr = _float_array(values, name)
            if arr.shape != (size,):
                raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
            _check_finite(arr, name)
            if np.any(np.diff(arr) < 0) or arr[0] == arr[-1]:
                raise NurbsError(f"{name} must be non-decreasing with {name}[0] < {name}[-1]")
            params.append(arr)
        matrices = []
        for name, count, degree, size, arr in (("count_u", count_u, degree_u, a, params[0]),
                                               ("count_v", count_v, degree_v, b, params[1])):
            count = _as_count(count, name, 1)
            if count < degree + 1:
                raise DegreeError(f"{name} = {count} is too small for degree {degree}; "
                                  f"need >= {degree + 1}")
            if count > size:
                raise NurbsError(f"{name} = {count} exceeds the {size} points along that "
                                 f"direction; need <= {size}")
            knots = _uniform_clamped_knots(degree, int(count), arr[0], arr[-1])
            matrix = _design(knots, degree, int(count), arr)[0]
            if np.linalg.matrix_rank(matrix) < count:
                raise NurbsError(f"{name} = {count}: some knot spans hold too few "
                                 f"parameters for a unique fit; use fewer control points")
            matrices.append((knots, matrix))
        (knots_u, matrix_u), (knots_v, matrix_v) = matrices
        cu, cv = matrix_u.shape[1], matrix_v.shape[1]
        along_u = np.linalg.lstsq(matrix_u, grid.reshape(a, b * 3), rcond=None)[0]
        along_u = along_u.reshape(cu, b, 3).transpose(1, 0, 2).reshape(b, cu * 3)
        control = np.linalg.lstsq(matrix_v, along_u, rcond=None)[0]
        control = control.reshape(cv, cu, 3).transpose(1, 0, 2)
        return cls(degree_u, degree_v, knots_u, knots_v, control)

    @classmethod
    def from_geomdl(cls, obj: Any) -> NurbsSurface:
        """From a geomdl 5 ``BSpline.Surface`` or ``NURBS.Surface`` (control points in
        geomdl's flat v-fastest order; weights read from ``ctrlptsw``)."""
        try:
            degree_u, degree_v = obj.degree_u, obj.degree_v
            nu, nv = int(obj.ctrlpts_size_u), int(obj.ctrlpts_size_v)
            knots_u, knots_v = list(obj.knotvector_u), list(obj.knotvector_v)
            rational = bool(getattr(obj, "rational", False))
            flat = np.array(obj.ctrlptsw if rational else obj.ctrlpts, dtype=float)
        except (AttributeError, TypeError, ValueError) as exc:
            raise NurbsError(f"obj must be a geomdl surface ({exc})") from None
        width = 4 if rational else 3
        if flat.shape != (nu * nv, width):
            raise ShapeError(f"geomdl control points must be ({nu * nv}, {width}), "
                             f"got {flat.shape}")
        net = flat.reshape(nu, nv, width)
        if not rational:
            return cls(degree_u, degree_v, knots_u, knots_v, net)
        weights = net[..., 3]
        if np.any(weights <= 0) or not np.all(np.isfinite(weights)):
            raise WeightError("geomdl weights must be finite and > 0")
        return cls(degree_u, degree_v, knots_u, knots_v, net[..., :3] / weights[..., None],
                   weights)

    def to_geomdl(self) -> Any:
        """A geomdl 5 ``NURBS.Surface`` (rational) or ``BSpline.Surface`` with the same
        knots (``normalize_kv=False``)."""
        from geomdl import NURBS, BSpline

        nu, nv = self.count
        if self.is_rational:
            surface = NURBS.Surface(normalize_kv=False)
            flat = np.asarray(self._homogeneous).reshape(nu * nv, 4)
        else:
            surface = BSpline.Surface(normalize_kv=False)
            flat = self.control_points.reshape(nu * nv, 3)
        surface.degree_u = self.degree_u
        surface.degree_v = self.degree_v
        surface.set_ctrlpts(flat.tolist(), nu, nv)
        surface.knotvector_u = self.knots_u.tolist()
        surface.knotvector_v = self.knots_v.tolist()
        return surface

    # --- constructors -----------------------------------------------------------------
    @classmethod
    def sphere(cls, center: Any = (0.0, 0.0, 0.0), radius: float = 1.0) -> NurbsSurface:
        """Exact rational biquadratic sphere; u from north to south pole, v around z.

        Normals ``Su x Sv`` point outwards.

        Domain ``[0, 1] x [0, 1]``, control net ``(5, 9)``.
        """
        c = _points(center, 3, "center")[0]
        r = _as_positive(radius, "radius")
        # profile: semicircle in the (rho, z) half plane, from (0, 1) down to (0, -1)
        rho = np.array([0.0, 1.0, 1.0, 1.0, 0.0])
        z = np.array([1.0, 1.0, 0.0, -1.0, -1.0])
        w_profile = np.array([1.0, _HALF_SQRT2, 1.0, _HALF_SQRT2, 1.0])
        ring = NurbsCurve.circle((0.0, 0.0), 1.0)
        xy = ring.control_points
        points = np.empty((5, 9, 3))
        points[..., 0] = rho[:, None] * xy[None, :, 0]
        points[..., 1] = rho[:, None] * xy[None, :, 1]
        points[..., 2] = z[:, None]
        points = points * r + c
        weights = w_profile[:, None] * ring.weights[None, :]
        knots_u = np.array([0, 0, 0, 0.5, 0.5, 1, 1, 1], dtype=float)
        return cls(2, 2, knots_u, ring.knots, points, weights)

    @classmethod
    def cylinder(cls, center: Any = (0.0, 0.0, 0.0), radius: float = 1.0,
                 height: float = 1.0) -> NurbsSurface:
        """Exact rational cylinder about z; u along the axis (degree 1), v around it.

        ``center`` is the centre of the bottom circle; domain ``[0, 1] x [0, 1]``.
        """
        c = _points(center, 3, "center")[0]
        r = _as_positive(radius, "radius")
        h = _as_positive(height, "height")
        ring = NurbsCurve.circle((0.0, 0.0), r)
        points = np.zeros((2, 9, 3))
        points[:, :, :2] = ring.control_points[None]
        points[1, :, 2] = h
        points = points + c
        weights = np.vstack([ring.weights, ring.weights])
        return cls(1, 2, np.array([0.0, 0.0, 1.0, 1.0]), ring.knots, points, weights)

    # --- plain data -------------------------------------------------------------------
    def to_data(self) -> dict[str, Any]:
        """The surface as plain data (lists and numbers), the keys of :meth:`from_data`.

        Returns
        -------
        dict
            ``degree_u``, ``degree_v``, ``knots_u``, ``knots_v``, ``control_points``
            (``nu`` lists of ``nv`` ``[x, y, z]``, m) and, for a rational surface only,
            ``weights`` (``nu`` lists of ``nv``). This is the layout of a case file's explicit
            ``[surface]`` (``docs/case-format.md``).

        Examples
        --------
        >>> patch = NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
        ...                      [[[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 1]]])
        >>> sorted(patch.to_data())
        ['control_points', 'degree_u', 'degree_v', 'knots_u', 'knots_v']
        >>> NurbsSurface.from_data(patch.to_data()) == patch
        True
        """
        data: dict[str, Any] = {"degree_u": self.degree_u, "degree_v": self.degree_v,
                                "knots_u": self.knots_u.tolist(),
                                "knots_v": self.knots_v.tolist(),
                                "control_points": self.control_points.tolist()}
        if self.weights is not None:
            data["weights"] = self.weights.tolist()
        return data

    @classmethod
    def from_data(cls, data: Mapping[str, Any], *, where: str = "") -> NurbsSurface:
        """Build a surface from plain data (:meth:`to_data`'s layout), checking every key.

        Parameters
        ----------
        data : mapping
            ``degree_u``, ``degree_v``, ``knots_u``, ``knots_v``, ``control_points`` and
            optionally ``weights``, as plain numbers and lists (parsed TOML or JSON).
        where : str
            Where the data came from, the start of every key named in an error
            (``"surface"`` gives ``surface.knots_u: ...``).

        Raises
        ------
        NurbsError
            A missing, unknown or mistyped key (named), or a surface the constructor refuses.

        Examples
        --------
        >>> NurbsSurface.from_data({"degree_u": 1, "degree_v": 1, "knots_u": [0, 0, 1, 1],
        ...                         "knots_v": [0, 0, 1, 1], "control_points": [[1, 2]]})
        Traceback (most recent call last):
        ...
        gridkit.errors.NurbsError: control_points: must be nu rows of nv [x, y, z] points (metres)
        """
        table, fail = _data_of(data, where, _SURFACE_KEYS, "a NURBS surface")
        du = data_integer(table["degree_u"], "degree_u", fail, 1)
        dv = data_integer(table["degree_v"], "degree_v", fail, 1)
        knots = "an array of numbers (a full clamped knot vector)"
        ku = data_array(table["knots_u"], "knots_u", (None,), knots, fail)
        kv = data_array(table["knots_v"], "knots_v", (None,), knots, fail)
        cps = data_array(table["control_points"], "control_points", (None, None, 3),
                         "nu rows of nv [x, y, z] points (metres)", fail)
        weights = None
        if "weights" in table:
            weights = data_array(table["weights"], "weights", (None, None),
                                 "nu rows of nv positive numbers", fail)
        return _built(lambda: cls(du, dv, ku, kv, cps, weights), where)
