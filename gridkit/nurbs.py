"""The NURBS kernel: vectorised curves and surfaces.

:class:`NurbsCurve` (2D curves in uv or in the flat plane, 3D space curves) and
:class:`NurbsSurface` are frozen, validated values holding read-only arrays. Every
evaluation is vectorised over the parameters. The first evaluation of an object converts
it once (cached on the object) into one polynomial per knot span (curves) or pair of spans
(surfaces), in power form in the span's local parameter; an evaluation then locates the
spans of all points at once (a uniform look-up table), gathers their coefficients with one
``take`` and runs Horner's scheme with its derivative recurrence over all points (the B-spline
basis of Piegl & Tiller, *The NURBS Book*, A2.2 with eq 2.9, is used to build the pieces).
Rational curves and surfaces are evaluated in homogeneous coordinates and divided by the
quotient rule (P&T eqs 4.8, 4.20).

Closest points (:meth:`NurbsCurve.closest_points`, :meth:`NurbsSurface.closest_points`,
:func:`closest_points_on_surface_curve` for a trimming loop's 3D curve ``S(C(t))``) use the
same pieces: a projected, safeguarded Newton iteration vectorised over points, warm-started
or seeded from a dense sample (KD-tree).

Conventions
-----------
* Full clamped knot vectors only: the first and last knot are repeated ``degree + 1``
  times, interior knots at most ``degree`` times. Other forms are converted at the edges, in
  one place: :func:`clamp_knots` (an unclamped or uniform knot vector, by knot insertion)
  and :func:`bezier_knots` (a Bezier patch is the B-spline with these knots).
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

from gridkit._rows import row_norms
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

__all__ = ["NurbsCurve", "NurbsSurface", "bezier_knots", "clamp_knots",
           "closest_points_on_surface_curve"]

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
        # the knots are non-decreasing: a knot of multiplicity > degree equals the knot
        # degree places after it
        if interior.size > degree and np.any(interior[degree:] == interior[:-degree]):
            _, multiplicity = np.unique(interior, return_counts=True)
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


def _lsq_spline(x: np.ndarray, y: np.ndarray, knots: np.ndarray, degree: int = 3
               ) -> np.ndarray:
    """Control points of the least-squares B-spline through samples ``(x, y)``.

    Minimises ``sum_i |y_i - sum_j c_j N_j(x_i)|^2`` over the control points ``c`` for the full
    clamped ``knots``: the banded normal equations (bandwidth ``degree``) by a banded Cholesky
    factorisation, as scipy's ``make_lsq_spline`` solves them by default, in a few plain loops
    over the control points (no import of scipy.interpolate, which takes 0.5-1.5 s here).

    Parameters
    ----------
    x : (k,) float
        Sample parameters within the knots' domain.
    y : (k, d) float
        Sample values.
    knots : (n + degree + 1,) float
    degree : int

    Returns
    -------
    (n, d) float

    Raises
    ------
    numpy.linalg.LinAlgError
        When the normal matrix is not positive definite (the samples do not determine every
        control point: the Schoenberg-Whitney conditions fail).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float).reshape(x.size, -1)
    knots = np.asarray(knots, float)
    p = int(degree)
    count = knots.size - p - 1
    span = _spans(knots, p, count, x)
    basis = _basis(knots, p, x, span, 0)[:, 0]  # (k, p + 1): N_{span - p + a}(x)
    first = span - p
    # lower band of the normal matrix: band[d, c] = A[c + d, c]; right-hand side B^T y
    band = np.zeros((p + 1, count))
    rhs = np.zeros((count, y.shape[1]))
    for a in range(p + 1):
        for dim in range(y.shape[1]):
            rhs[:, dim] += np.bincount(first + a, basis[:, a] * y[:, dim], minlength=count)
        for b in range(a, p + 1):
            band[b - a] += np.bincount(first + a, basis[:, a] * basis[:, b], minlength=count)
    low = [[0.0] * count for _ in range(p + 1)]  # the Cholesky factor, banded like ``band``
    a_band = band.tolist()
    for j in range(count):
        acc = a_band[0][j] - sum(low[j - k][k] ** 2 for k in range(max(0, j - p), j))
        if not acc > 1e-14 * max(a_band[0][j], 1e-300):
            raise np.linalg.LinAlgError("the least-squares spline's normal matrix is singular")
        low[0][j] = math.sqrt(acc)
        for i in range(j + 1, min(j + p, count - 1) + 1):
            acc = a_band[i - j][j] - sum(low[i - k][k] * low[j - k][k]
                                         for k in range(max(0, i - p), j))
            low[i - j][j] = acc / low[0][j]
    z = rhs.tolist()
    for i in range(count):  # L z = B^T y
        for k in range(max(0, i - p), i):
            z[i] = [zi - low[i - k][k] * zk for zi, zk in zip(z[i], z[k], strict=True)]
        z[i] = [zi / low[0][i] for zi in z[i]]
    for i in range(count - 1, -1, -1):  # L^T c = z
        for k in range(i + 1, min(i + p, count - 1) + 1):
            z[i] = [zi - low[k - i][i] * zk for zi, zk in zip(z[i], z[k], strict=True)]
        z[i] = [zi / low[0][i] for zi in z[i]]
    return np.array(z, float)


#: OpenBLAS multiplies on one thread up to this m * n * k (65536 times its default
#: GEMM_MULTITHREAD_THRESHOLD of 4) and on every core beyond, which on a busy machine made a
#: 101 x 101 grid of the British Museum surface take 25 ms instead of 1 ms
_GEMM_ONE_THREAD = 262_144


def _small_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for ``a (m, k)`` or ``(..., m, k)`` and ``b (..., k, n)``, by products of row
    blocks of ``a`` small enough for BLAS to run each on one thread (the same sums in the
    same order: blocks split the rows, never the inner dimension)."""
    m, k = a.shape[-2:]
    n = b.shape[-1]
    rows = max(1, _GEMM_ONE_THREAD // max(k * n, 1))
    if m <= rows:
        return np.matmul(a, b)
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-2]) + (m, n)
    out = np.empty(shape)
    for start in range(0, m, rows):
        out[..., start:start + rows, :] = np.matmul(a[..., start:start + rows, :], b)
    return out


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


def bezier_knots(degree: int) -> np.ndarray:
    """The full clamped knot vector of a Bezier curve or patch side of ``degree`` on [0, 1].

    A Bezier polynomial of degree p with control points ``P_0 .. P_p`` (and weights) *is* the
    B-spline with knots ``[0] * (p + 1) + [1] * (p + 1)`` on the same control points: its
    basis functions are the Bernstein polynomials.

    Examples
    --------
    >>> bezier_knots(3).tolist()
    [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]
    """
    p = _as_degree(degree, "degree")
    return np.concatenate([np.zeros(p + 1), np.ones(p + 1)])


def _insert_knot(knots: np.ndarray, control: np.ndarray, degree: int, t: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Boehm's insertion of one knot ``t`` (P&T algorithm A5.1): the same curve on
    ``(knots + [t], control (n + 1, ...))``; ``control`` homogeneous for rational curves."""
    p = degree
    k = int(np.searchsorted(knots, t, side="right")) - 1  # knots[k] <= t < knots[k + 1]
    k = min(k, knots.size - p - 2)
    out = np.empty((control.shape[0] + 1, *control.shape[1:]))
    out[: k - p + 1] = control[: k - p + 1]
    out[k + 1 :] = control[k:]
    for i in range(k - p + 1, k + 1):
        span = knots[i + p] - knots[i]
        a = (t - knots[i]) / span if span > 0 else 0.0
        out[i] = (1.0 - a) * control[i - 1] + a * control[i]
    return np.insert(knots, k + 1, t), out


def clamp_knots(degree: int, knots: Any, control_points: Any, weights: Any = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The clamped form of a B-spline whose knot vector is unclamped (e.g. uniform).

    A knot vector ``t_0 .. t_{n+p}`` of ``n`` control points has the domain
    ``[t_p, t_n]``; where the end knots are not repeated ``p + 1`` times the curve does not
    start or end at a control point. Inserting ``t_p`` and ``t_n`` until each has
    multiplicity ``p + 1`` (Boehm's knot insertion, exact) and dropping the knots and control
    points beyond them gives the same curve on its domain with a full clamped knot vector,
    the one convention of this module. Rational control points are inserted in homogeneous
    coordinates.

    Parameters
    ----------
    degree : int
    knots : (n + degree + 1,) float
        Non-decreasing; clamped or not.
    control_points : (n, ...) float
        Any trailing shape (a surface's net with the direction to clamp first).
    weights : (n, ...) float, optional

    Returns
    -------
    knots : (n' + degree + 1,) float
        Full clamped, over the same domain ``[t_p, t_n]``.
    control_points : (n', ...) float
    weights : (n', ...) float or None

    Raises
    ------
    KnotVectorError
        A knot vector of the wrong length, decreasing, or with an empty domain.

    Examples
    --------
    >>> knots, control, _ = clamp_knots(2, [0, 1, 2, 3, 4, 5], [[0, 0], [1, 2], [3, 2]])
    >>> knots.tolist(), control.tolist()   # the uniform quadratic on its domain [2, 3]
    ([2.0, 2.0, 2.0, 3.0, 3.0, 3.0], [[0.5, 1.0], [1.0, 2.0], [2.0, 2.0]])
    """
    p = _as_degree(degree, "degree")
    knots = np.asarray(_float_array(knots, "knots", KnotVectorError), dtype=float).ravel()
    control = np.array(_float_array(control_points, "control_points"), dtype=float)
    n = control.shape[0]
    if knots.size != n + p + 1:
        raise KnotVectorError(f"knots must have {n + p + 1} values (control points + degree + "
                              f"1), got {knots.size}")
    if np.any(np.diff(knots) < 0):
        raise KnotVectorError("knots must be non-decreasing")
    lo, hi = float(knots[p]), float(knots[n])
    if not hi > lo:
        raise KnotVectorError(f"the knot vector's domain [t_p, t_n] = [{lo}, {hi}] is empty")
    w = None if weights is None else np.array(_float_array(weights, "weights", WeightError))
    if w is not None:
        if w.shape != control.shape[:w.ndim] or np.any(w <= 0):
            raise WeightError(f"weights must be positive with shape {control.shape[:-1]}, got "
                              f"shape {w.shape}")
        control = np.concatenate([control * w[..., None], w[..., None]], axis=-1)
    for t in (lo, hi):
        while np.count_nonzero(knots == t) < p + 1:
            knots, control = _insert_knot(knots, control, p, t)
    first = int(np.flatnonzero(knots == lo)[0])
    last = int(np.flatnonzero(knots == hi)[-1])
    knots = knots[first : last + 1]
    control = control[first : last - p]
    if w is None:
        return knots, control, None
    w = control[..., -1]
    return knots, control[..., :-1] / w[..., None], w


def _uniform_clamped_knots(degree: int, count: int, start: float, end: float) -> np.ndarray:
    inner = np.linspace(start, end, count - degree + 1)
    return np.concatenate([np.full(degree, start), inner, np.full(degree, end)])


# ----------------------------------------------------------------------------------------
# the evaluation kernel: knot-span patches in power form, evaluated by vectorised Horner
# ----------------------------------------------------------------------------------------
# Every knot span of a curve (every pair of spans of a surface) holds one polynomial. It is
# stored once per object, lazily, as its Taylor coefficients at the span start in the local
# parameter s = (t - t_i) / h_i in [0, 1]:  c_a = h_i^a / a! * C^(a)(t_i)  (homogeneous
# coordinates for rational objects; P&T 2.5 and 4.2 for the derivatives they come from).
# The coefficients of all spans form one table with one column per span ("structure of
# arrays"): evaluating k points gathers k columns with one ``take`` and runs Horner's scheme
# (with its derivative recurrence) on whole rows, each step one numpy operation over all
# points; derivatives are scaled by 1 / h_i^a and rational ones divided by the quotient
# rule. Span location is a uniform look-up table plus an exact comparison with the next
# break, instead of a binary search per point.
#
# Rounding: the Taylor coefficients are computed from control points relative to the first
# control point of each span's window (added back to c_0), so tiny spans far from the origin
# keep their derivatives exact to rounding of the local coordinates. Rational tables keep
# such an origin as extra rows when spans are small against the whole net (more than 8 times
# smaller); otherwise they use one origin, the centre of the net (cheaper to add back).
#
# Internally points are "structure of arrays": parameters are rows (u and v separately),
# results are (dim, k) arrays; the public methods convert to (k, dim) at the end.

_CHUNK = 8192
"""Points per block in the kernels: the gathered coefficients of a block stay in cache."""

_SOLVE_CHUNK = 32768
"""Points per block of the closest-point iteration (larger: its per-call overhead weighs)."""

_WORKING_BYTES = 2048
"""Bytes of temporaries per point that a block of the closest-point iteration allocates and
frees at its peak (measured: 3,855 pages for a block of 10,000 points, about 1.6 kB each)."""

_HEADROOM_MAX = 32 << 20
"""The largest block glibc's malloc adapts its thresholds to (its DEFAULT_MMAP_THRESHOLD_MAX
on 64-bit systems), bytes."""

_headroom_done = [0]  # the largest headroom made so far in this process, bytes


def _heap_headroom(nbytes: int) -> None:
    """Make the C heap keep ``nbytes`` of freed memory mapped, where the allocator adapts.

    glibc's malloc gives the top of its heap back to the system whenever a ``free`` leaves
    more than its trim threshold there; that threshold is twice its mmap threshold, which it
    raises to the size of the largest block it has served by ``mmap`` and then freed. The
    closest-point iteration allocates and frees megabytes of temporaries in every step, more
    than twice its largest single array, so with the thresholds it leaves by itself every
    call took its working set from the system again, page by page: on this 2-core VM 3,855
    page faults per call of 10,000 points, about half of its time. One allocation of the
    working set's size, never touched (no page of it is used) and freed at once, raises the
    thresholds to it, as any program freeing a large array does; later calls reuse the freed
    temporaries. Other allocators: one untouched allocation, once per size.
    """
    nbytes = min(int(nbytes), _HEADROOM_MAX)
    if nbytes > max(_headroom_done[0], 1 << 20):
        np.empty(nbytes // 8)
        _headroom_done[0] = nbytes


def _factorials(n: int) -> np.ndarray:
    return np.array([math.factorial(a) for a in range(n)], dtype=float)


def _store(out: np.ndarray, rows: np.ndarray) -> None:
    """``out[:, c] = rows[c]`` for each component: ``(k, d)`` <- ``(d, k)``, one column at a
    time (several times faster in numpy than one transposing copy)."""
    for c in range(out.shape[1]):
        out[:, c] = rows[c]


def _aos(rows: np.ndarray) -> np.ndarray:
    """``(k, d)`` C-contiguous copy of ``rows (d, k)`` (column by column, see _store)."""
    out = np.empty((rows.shape[1], rows.shape[0]))
    _store(out, rows)
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise dot products of ``(d, k)`` arrays, ``(k,)``."""
    out = a[0] * b[0]
    for c in range(1, a.shape[0]):
        out += a[c] * b[c]
    return out


class _Spans:
    """Knot-span location on one parameter axis.

    A uniform table of bins over the domain, fine enough that a bin holds at most about one
    span break, gives the span of each bin's left edge (minus a margin, so it never
    overshoots); ``corrections`` comparisons with the next break make the result exact: the
    span ``i`` with ``breaks[i] <= t < breaks[i + 1]``, the last span closed (the convention
    of :func:`_spans`). Equal spans whose breaks the bin computation itself separates
    exactly (checked at every break and the float below it; the computation is monotone in
    ``t``) need no correction: one bin per span. When moreover the spans are exactly
    equal (``uniform``), the local parameter is the bin coordinate's fraction.
    """

    __slots__ = ("scale", "shift", "lut", "starts", "inv_h", "h", "following",
                 "corrections", "count", "uniform")

    def __init__(self, knots: np.ndarray) -> None:
        breaks = np.unique(knots)
        n = breaks.size - 1
        t0, t1 = float(breaks[0]), float(breaks[-1])
        width = t1 - t0
        h = np.diff(breaks)
        self.starts = np.ascontiguousarray(breaks[:-1])
        self.h = h
        self.inv_h = 1.0 / h
        following = breaks[1:].copy()
        following[-1] = np.inf  # the last span is closed
        self.following = following
        self.count = n
        self.uniform = False
        if self._exact(breaks):
            return
        bins = int(min(max(n, math.ceil(2.0 * width / float(h.min()))), 1 << 16))
        edges = t0 + width * (np.arange(bins + 1) / bins)
        # covers the rounding of the bin index computed as (t - t0) * scale
        margin = 1e-9 * width + 8 * np.finfo(float).eps * max(abs(t0), abs(t1))
        first = np.clip(np.searchsorted(breaks, edges[:-1] - margin, side="right") - 1,
                        0, n - 1)
        last = np.clip(np.searchsorted(breaks, edges[1:] + margin, side="right") - 1, 0, n - 1)
        self.corrections = int(np.max(last - first))
        # a padding entry absorbs the bin index of t1 (and one rounded above it)
        self.lut = np.concatenate([first, first[-1:]]).astype(np.intp)
        self.scale = bins / width
        self.shift = t0

    def _exact(self, breaks: np.ndarray) -> bool:
        """Try one bin per span without corrections; True (and set up) if exact: every
        interior break falls in its own span's bin and the float below it in the previous
        one (the ends may land in the padding, which maps to the end spans)."""
        n = breaks.size - 1
        t0, t1 = float(breaks[0]), float(breaks[-1])
        scale = n / (t1 - t0)
        inner = breaks[1:-1]
        span = ((breaks - t0) * scale).astype(np.intp)
        below = ((np.nextafter(inner, -np.inf) - t0) * scale).astype(np.intp)
        if not (span[0] == 0 and span[n] in (n - 1, n)
                and np.array_equal(span[1:n], np.arange(1, n))
                and np.array_equal(below, np.arange(n - 1))):
            return False
        self.lut = np.concatenate([np.arange(n), [n - 1]]).astype(np.intp)
        self.scale, self.shift, self.corrections = scale, t0, 0
        self.uniform = bool(np.all(self.h == self.h[0])
                            and np.array_equal((breaks - t0) * scale, np.arange(n + 1)))
        return True

    def index(self, t: np.ndarray) -> np.ndarray:
        """Span indices ``(k,)`` of parameters ``t (k,)`` inside the domain."""
        b = t - self.shift
        b *= self.scale
        i = self.lut.take(b.astype(np.intp), mode="clip")
        for _ in range(self.corrections):
            i += t >= self.following.take(i)
        return i

    def index_local(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Span indices and local parameters of ``t (k,)`` for ``uniform`` spans: the bin
        coordinate ``(t - t0) / h`` minus its span."""
        b = t - self.shift
        b *= self.scale
        i = self.lut.take(b.astype(np.intp), mode="clip")
        b -= i
        return i, b

    def locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Span indices ``(k,)`` and local parameters ``(t - start) / h`` of ``t (k,)``
        inside the domain."""
        if self.uniform:
            return self.index_local(t)
        i = self.index(t)
        s = t - self.starts.take(i)
        s *= self.inv_h.take(i)
        return i, s


def _horner(coefficients: list[np.ndarray], x: np.ndarray, order: int) -> list[np.ndarray]:
    """Horner's scheme with derivatives, on whole arrays.

    ``coefficients[a]`` multiplies ``x^a`` (arrays ``(..., k)``, views allowed), ``x (k,)``.
    Returns ``[f, f' / 1!, f'' / 2!, ...]`` up to ``min(order, degree)``. The coefficient
    arrays are consumed: the highest one becomes the first derivative's accumulator and
    is updated in place (no copies: an accumulator that starts as another's value shares
    its memory until that other one is next updated, which then allocates).
    """
    p = len(coefficients) - 1
    if p == 0:
        return [np.array(coefficients[0])]
    d = [coefficients[p] * x]
    d[0] += coefficients[p - 1]
    if order >= 1:
        d.append(coefficients[p])  # d' starts as c_p: consumed in place from here on
    shared = -1  # the accumulator that another one still aliases
    for a in range(p - 2, -1, -1):
        top = min(order, p - a)
        if top == len(d):  # an accumulator that was zero so far starts as the one below
            d.append(d[top - 1])
            shared = top - 1
            top -= 1
        for j in range(top, 0, -1):
            if j == shared:
                d[j] = d[j] * x
                shared = -1
            else:
                d[j] *= x
            d[j] += d[j - 1]
        d[0] *= x
        d[0] += coefficients[a]
    return d


def _taylor_rows(knots: np.ndarray, degree: int, count: int, starts: np.ndarray,
                 h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per span: first control index ``(n,)`` and ``h^a / a! N^(a)_r(start)`` ``(n, a, r)``."""
    span = _spans(knots, degree, count, starts)
    basis = _basis(knots, degree, starts, span, degree)  # (n, a, r)
    scale = h[:, None] ** np.arange(degree + 1)[None, :] / _factorials(degree + 1)[None, :]
    return span - degree, basis * scale[:, :, None]


def _quotient_curve(h: list[np.ndarray], dim: int) -> list[np.ndarray]:
    """Quotient rule (P&T eq 4.8) for order <= 2: homogeneous ``(dim + 1, k)`` -> ``(dim, k)``."""
    inv_w = 1.0 / h[0][dim]
    out = [h[0][:dim] * inv_w]
    if len(h) > 1:
        out.append((h[1][:dim] - h[1][dim] * out[0]) * inv_w)
    if len(h) > 2:
        v = h[2][:dim] - h[2][dim] * out[0]
        v -= 2.0 * h[1][dim] * out[1]
        out.append(v * inv_w)
    return out


def _quotient_surface(h: dict[tuple[int, int], np.ndarray]) -> dict[tuple[int, int], np.ndarray]:
    """Quotient rule (P&T eq 4.20) for order <= 2 on homogeneous ``h[(i, j)] (4, k)``
    (every ``i + j <= order`` present) -> ``(3, k)``."""
    inv_w = 1.0 / h[(0, 0)][3]
    s = h[(0, 0)][:3] * inv_w
    out = {(0, 0): s}
    for key in ((1, 0), (0, 1)):
        if key in h:
            out[key] = (h[key][:3] - h[key][3] * s) * inv_w
    for key, a, b in (((2, 0), (1, 0), (1, 0)), ((1, 1), (1, 0), (0, 1)),
                      ((0, 2), (0, 1), (0, 1))):
        if key in h:
            v = h[key][:3] - h[key][3] * s
            v -= h[a][3] * out[b]
            v -= h[b][3] * out[a]
            out[key] = v * inv_w
    return out


def _origins(points: np.ndarray, first: np.ndarray, windows: np.ndarray, rational: bool
             ) -> tuple[np.ndarray, bool]:
    """Origin of each span's local coordinates ``(spans..., dim)`` and whether it differs
    per span. ``points (n..., dim)`` control points, ``first`` the index (tuple) of each
    span's first control point, ``windows`` the index (tuple) of each span's window."""
    flat = points.reshape(-1, points.shape[-1])
    net = float(np.linalg.norm(np.ptp(flat, axis=0)))
    local = points[first]
    if not rational:
        return local, True
    window = points[windows]
    axes = tuple(range(local.ndim - 1, window.ndim - 1))
    spans = float(np.max(np.linalg.norm(np.ptp(window, axis=axes), axis=-1)))
    if net > 8.0 * spans:
        return local, True
    centre = 0.5 * (flat.min(axis=0) + flat.max(axis=0))
    return np.broadcast_to(centre, local.shape), False


class _CurvePatches:
    """Power-form pieces of a curve: ``table (rows, spans)``, rows ``(a, component)``
    (homogeneous for rational curves, then possibly the ``dim`` rows of each span's
    origin)."""

    def __init__(self, curve: NurbsCurve) -> None:
        p, n = curve.degree, curve.count
        self.degree = p
        self.dim = curve.dim
        self.rational = curve.weights is not None
        self.spans = _Spans(curve.knots)
        first, rows = _taylor_rows(curve.knots, p, n, self.spans.starts, self.spans.h)
        window = first[:, None] + np.arange(p + 1)  # (spans, p + 1)
        points = np.asarray(curve.control_points)
        origin, per_span = _origins(points, (first,), (window,), self.rational)  # (spans, dim)
        local = points[window] - origin[:, None, :]
        if self.rational:
            w = np.asarray(curve.weights)[window]
            local = np.concatenate([local * w[..., None], w[..., None]], axis=2)
        coef = np.einsum("iar,irc->aci", rows, local)  # (p + 1, width, spans)
        self.kinks, self.seam_kink = self._kinks(coef)
        if not self.rational:
            coef[0] += origin.T
        self.width = coef.shape[1]
        self.rows = (p + 1) * self.width
        table = coef.reshape(self.rows, -1)
        # the origin to add back to rational points: rows of the table, or one column
        # what to add back to rational points: per-span rows of the table, or one column
        # (None when there is nothing to add: non-rational, or an origin at 0)
        self.origin_rows = self.rational and per_span
        self.origin = None
        if self.rational and not per_span and np.any(origin[0]):
            self.origin = np.array(origin[0])[:, None]
        if self.origin_rows:
            table = np.concatenate([table, origin.T])
        # last rows (unless the spans are uniform): each span's start and 1 / length,
        # gathered with the coefficients
        if not self.spans.uniform:
            table = np.concatenate([table, self.spans.starts[None], self.spans.inv_h[None]])
        self.table = np.ascontiguousarray(table)
        self.fact = _factorials(p + 1)
        self.lo, self.hi = float(curve.knots[0]), float(curve.knots[-1])

    def _kinks(self, coef: np.ndarray) -> tuple[np.ndarray, bool]:
        """Interior breaks where the tangent direction jumps (or vanishes), and whether the
        end and start tangents differ (a kink at the seam of a closed curve)."""
        p, dim = self.degree, self.dim
        powers = np.arange(p + 1, dtype=float)
        inv_h = self.spans.inv_h

        def tangent(value: np.ndarray, slope: np.ndarray) -> np.ndarray:
            if self.rational:  # direction of (A' w - w' A) / w^2
                slope = slope[:dim] * value[dim] - slope[dim] * value[:dim]
            norm = np.linalg.norm(slope, axis=0)
            return np.divide(slope, norm, out=np.zeros_like(slope), where=norm > 0)

        start = tangent(coef[0], coef[1] * inv_h if p >= 1 else coef[0] * 0)
        end = tangent(coef.sum(axis=0), np.einsum("a,aci->ci", powers, coef) * inv_h)
        cosine = np.einsum("ci,ci->i", end[:, :-1], start[:, 1:])
        kinks = self.spans.starts[1:][cosine < 1 - 1e-12]
        seam = bool(np.dot(end[:, -1], start[:, 0]) < 1 - 1e-12)
        return kinks, seam

    def _gather(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Coefficients ``(p + 1, width, k)``, origin, local parameters and ``1 / h``."""
        spans = self.spans
        if spans.uniform:
            i, s = spans.index_local(t)
            g = self.table.take(i, axis=1)
            inv_h, end = spans.scale, g.shape[0]
        else:
            g = self.table.take(spans.index(t), axis=1)
            s = t - g[-2]
            s *= g[-1]
            inv_h, end = g[-1], -2
        coef = g[: self.rows].reshape(self.degree + 1, self.width, -1)
        origin = g[self.rows : end] if self.origin_rows else self.origin
        return coef, origin, s, inv_h

    def values(self, t: np.ndarray) -> np.ndarray:
        """``(dim, k)`` points at ``t (k,)`` inside the domain."""
        coef, origin, s, _ = self._gather(t)
        value = _horner([coef[a] for a in range(self.degree + 1)], s, 0)[0]
        if self.rational:  # as _quotient_curve, so that values equal derivatives[0]
            value = value[: self.dim] * (1.0 / value[self.dim])
            if origin is not None:
                value += origin
        return value

    def derivatives(self, t: np.ndarray, order: int) -> list[np.ndarray]:
        """``[C, C', ..., C^(order)]``, each ``(dim, k)``, at ``t (k,)`` inside the domain."""
        p = self.degree
        coef, origin, s, inv_h = self._gather(t)
        d = _horner([coef[a] for a in range(p + 1)], s, order)
        if len(d) > 1:
            scale = inv_h
            for j in range(1, len(d)):
                d[j] *= scale * self.fact[j] if j > 1 else scale
                if j + 1 < len(d):
                    scale = scale * inv_h
        while len(d) <= order:  # derivatives above the degree
            d.append(np.zeros_like(d[0]))
        if not self.rational:
            return d
        if order <= 2:
            out = _quotient_curve(d, self.dim)
        else:
            homogeneous = np.stack(d, axis=0).transpose(2, 0, 1)  # (k, order + 1, width)
            out = list(_rational_curve(homogeneous).transpose(1, 2, 0))
        if origin is not None:
            out[0] = out[0] + origin
        return out

    # public-shape wrappers, in blocks of _CHUNK points
    def points(self, t: np.ndarray) -> np.ndarray:
        """``(k, dim)`` points at ``t (k,)`` inside the domain."""
        out = np.empty((t.shape[0], self.dim))
        for start in range(0, t.shape[0], _CHUNK):
            _store(out[start : start + _CHUNK], self.values(t[start : start + _CHUNK]))
        return out

    def evaluate(self, t: np.ndarray, order: int) -> np.ndarray:
        """``(k, order + 1, dim)`` derivatives at ``t (k,)`` inside the domain."""
        out = np.empty((t.shape[0], order + 1, self.dim))
        for start in range(0, t.shape[0], _CHUNK):
            block = out[start : start + _CHUNK]
            for j, value in enumerate(self.derivatives(t[start : start + _CHUNK], order)):
                _store(block[:, j], value)
        return out


class _SurfacePatches:
    """Power-form patches of a surface: ``table (rows, patches)`` with rows ``(b, a,
    component)`` (b: power of the local v, a: of the local u, so that each power of v is
    one contiguous block; homogeneous for rational surfaces, then 3 rows of each patch's
    origin); patch ``iu * nv_spans + iv``."""

    def __init__(self, surface: NurbsSurface) -> None:
        pu, pv = surface.degree_u, surface.degree_v
        nu, nv = surface.count
        self.degrees = (pu, pv)
        self.rational = surface.weights is not None
        self.spans_u = su = _Spans(surface.knots_u)
        self.spans_v = sv = _Spans(surface.knots_v)
        nsu, nsv = su.count, sv.count
        first_u, rows_u = _taylor_rows(surface.knots_u, pu, nu, su.starts, su.h)
        first_v, rows_v = _taylor_rows(surface.knots_v, pv, nv, sv.starts, sv.h)
        wu = first_u[:, None] + np.arange(pu + 1)  # (nsu, pu + 1)
        wv = first_v[:, None] + np.arange(pv + 1)
        points = np.asarray(surface.control_points)
        window = (wu[:, None, :, None], wv[None, :, None, :])
        origin, per_patch = _origins(points, (first_u[:, None], first_v[None, :]), window,
                                     self.rational)  # (nsu, nsv, 3)
        local = points[window] - origin[:, :, None, None, :]  # (nsu, nsv, r, s, 3)
        if self.rational:
            w = np.asarray(surface.weights)[wu[:, None, :, None], wv[None, :, None, :]]
            local = np.concatenate([local * w[..., None], w[..., None]], axis=-1)
        coef = np.einsum("iar,ijrsc,jbs->bacij", rows_u, local, rows_v, optimize=True)
        if not self.rational:
            coef[0, 0] += origin.transpose(2, 0, 1)
        self.width = coef.shape[2]
        self.rows = (pu + 1) * (pv + 1) * self.width
        table = coef.reshape(self.rows, nsu * nsv)
        # the origin to add back to rational points: rows of the table, or one column
        # what to add back to rational points: per-patch rows of the table, or one column
        # (None when there is nothing to add: non-rational, or an origin at 0)
        self.origin_rows = self.rational and per_patch
        self.origin = None
        if self.rational and not per_patch and np.any(origin[0, 0]):
            self.origin = np.array(origin[0, 0])[:, None]
        if self.origin_rows:
            table = np.concatenate([table, origin.reshape(-1, 3).T])
        # last rows: each patch's u start and 1 / u length (unless the u spans are
        # uniform), then the same in v
        self.origin_end = table.shape[0]
        extra = []
        if not su.uniform:
            extra += [np.repeat(su.starts, nsv)[None], np.repeat(su.inv_h, nsv)[None]]
        if not sv.uniform:
            extra += [np.tile(sv.starts, nsu)[None], np.tile(sv.inv_h, nsu)[None]]
        table = np.concatenate([table] + extra)
        self.table = np.ascontiguousarray(table)
        self.nsv = nsv
        self.fact = _factorials(max(pu, pv) + 1)
        self.lo = np.array([surface.knots_u[0], surface.knots_v[0]], dtype=float)
        self.hi = np.array([surface.knots_u[-1], surface.knots_v[-1]], dtype=float)
        # sides whose control points collapse to one point (a sphere's poles): there the
        # other parameter is degenerate, which the closest-point search must step off
        size = float(np.linalg.norm(np.ptp(points.reshape(-1, 3), axis=0))) + 1e-300
        sides = (points[0], points[-1], points[:, 0], points[:, -1])
        self.collapsed = tuple(bool(np.all(np.abs(side - side[0]) <= 1e-12 * size))
                               for side in sides)  # u = lo, u = hi, v = lo, v = hi
        # closed directions (a sphere's or cylinder's v): opposite sides coincide, so that
        # the closest-point search wraps that parameter across the seam
        weights = (np.ones(points.shape[:2]) if surface.weights is None
                   else np.asarray(surface.weights))
        self.closed = tuple(
            bool(np.all(np.abs(a - b) <= 1e-12 * size) and np.allclose(wa, wb, rtol=1e-12))
            for a, b, wa, wb in ((points[0], points[-1], weights[0], weights[-1]),
                                 (points[:, 0], points[:, -1], weights[:, 0], weights[:, -1])))

    def _gather(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """Coefficients ``(q + 1, p + 1, width, k)``, origin, ``1 / h`` in u and v, local
        parameters in u and v."""
        su, sv = self.spans_u, self.spans_v
        if su.uniform:
            iu, s = su.index_local(u)
        else:
            iu, s = su.index(u), None
        if sv.uniform:
            iv, t = sv.index_local(v)
        else:
            iv, t = sv.index(v), None
        iu *= self.nsv
        iu += iv
        g = self.table.take(iu, axis=1)
        row = self.origin_end
        if s is None:
            s = u - g[row]
            s *= g[row + 1]
            inv_u = g[row + 1]
            row += 2
        else:
            inv_u = su.scale
        if t is None:
            t = v - g[row]
            t *= g[row + 1]
            inv_v = g[row + 1]
        else:
            inv_v = sv.scale
        pu, pv = self.degrees
        coef = g[: self.rows].reshape(pv + 1, pu + 1, self.width, -1)
        origin = g[self.rows : self.origin_end] if self.origin_rows else self.origin
        return coef, origin, inv_u, inv_v, s, t

    def values(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``(3, k)`` points at ``(u, v)`` (each ``(k,)``) inside the domain."""
        pu, pv = self.degrees
        coef, origin, _, _, s, t = self._gather(u, v)
        along_v = _horner([coef[b] for b in range(pv + 1)], t, 0)[0]
        value = _horner([along_v[a] for a in range(pu + 1)], s, 0)[0]
        if self.rational:  # as _quotient_surface, so that values equal derivatives[(0, 0)]
            value = value[:3] * (1.0 / value[3])
            if origin is not None:
                value += origin
        return value

    def derivatives(self, u: np.ndarray, v: np.ndarray, order: int
                    ) -> dict[tuple[int, int], np.ndarray]:
        """``{(i, j): d^(i+j) S / du^i dv^j}`` for every ``i + j <= order``, each ``(3, k)``,
        at ``(u, v)`` (each ``(k,)``) inside the domain."""
        pu, pv = self.degrees
        coef, origin, inv_u, inv_v, s, t = self._gather(u, v)
        along_v = _horner([coef[b] for b in range(pv + 1)], t, order)
        d: dict[tuple[int, int], np.ndarray] = {}
        for j, block in enumerate(along_v):
            for a, value in enumerate(_horner([block[a] for a in range(pu + 1)], s,
                                              order - j)):
                d[(a, j)] = value
        if order > 0:  # d/du = (1 / h_u) d/ds, and Horner's a-th term is f^(a) / a!
            power_u, power_v = [None, inv_u], [None, inv_v]
            for _ in range(2, order + 1):
                power_u.append(power_u[-1] * inv_u)
                power_v.append(power_v[-1] * inv_v)
            for (a, b), value in d.items():
                if a == 0 and b == 0:
                    continue
                scale = (power_u[a] if b == 0 else power_v[b] if a == 0
                         else power_u[a] * power_v[b])
                factor = self.fact[a] * self.fact[b]
                value *= scale * factor if factor != 1.0 else scale
        zero = None
        for a in range(order + 1):  # derivatives above the degrees
            for b in range(order + 1 - a):
                if (a, b) not in d:
                    if zero is None:
                        zero = np.zeros_like(d[(0, 0)])
                    d[(a, b)] = zero
        if not self.rational:
            return d
        if order <= 2:
            out = _quotient_surface(d)
        else:
            homogeneous = np.zeros((u.shape[0], order + 1, order + 1, self.width))
            for (a, b), value in d.items():
                _store(homogeneous[:, a, b], value)
            full = _rational_surface(homogeneous, order)
            out = {key: np.ascontiguousarray(full[:, key[0], key[1]].T) for key in d}
        if origin is not None:
            out[(0, 0)] = out[(0, 0)] + origin
        return out

    def local_derivatives(self, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
        """``[S, Ss, St, Sss, Sst, Stt, 1 / h_u, 1 / h_v]`` at ``(u, v)`` inside the domain:
        point and derivatives up to order 2 with respect to the local parameters ``s, t``
        of each point's patch (each ``(3, k)``; d/du = d/ds / h_u), then ``(1, k)`` rows of
        the reciprocal patch lengths. The closest-point iteration works in these units and
        scales its steps, which spares the scaling of every derivative."""
        pu, pv = self.degrees
        coef, origin, inv_u, inv_v, s, t = self._gather(u, v)
        along_v = _horner([coef[b] for b in range(pv + 1)], t, 2)
        d: dict[tuple[int, int], np.ndarray] = {}
        for j, block in enumerate(along_v):
            for a, value in enumerate(_horner([block[a] for a in range(pu + 1)], s, 2 - j)):
                d[(a, j)] = value
        for key in ((2, 0), (0, 2)):  # Horner's second term is f'' / 2
            if key in d:
                d[key] *= 2.0
        zero = None
        for key in ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2)):
            if key not in d:
                if zero is None:
                    zero = np.zeros_like(d[(0, 0)])
                d[key] = zero
        if self.rational:
            d = _quotient_surface(d)
            if origin is not None:
                d[(0, 0)] = d[(0, 0)] + origin
        k = u.shape[0]
        return [d[(0, 0)], d[(1, 0)], d[(0, 1)], d[(2, 0)], d[(1, 1)], d[(0, 2)],
                np.full((1, k), inv_u) if np.isscalar(inv_u) else inv_u[None],
                np.full((1, k), inv_v) if np.isscalar(inv_v) else inv_v[None]]

    # public-shape wrappers, in blocks of _CHUNK points
    def points(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``(k, 3)`` points at ``(u, v)`` (each ``(k,)``) inside the domain."""
        out = np.empty((u.shape[0], 3))
        for start in range(0, u.shape[0], _CHUNK):
            block = slice(start, start + _CHUNK)
            _store(out[block], self.values(u[block], v[block]))
        return out

    def evaluate(self, u: np.ndarray, v: np.ndarray, order: int) -> np.ndarray:
        """``(k, order + 1, order + 1, 3)`` derivatives at ``(u, v)`` inside the domain;
        entries with ``i + j > order`` are zero."""
        out = np.zeros((u.shape[0], order + 1, order + 1, 3))
        for start in range(0, u.shape[0], _CHUNK):
            block = slice(start, start + _CHUNK)
            part = out[block]
            for (a, b), value in self.derivatives(u[block], v[block], order).items():
                _store(part[:, a, b], value)
        return out


# ----------------------------------------------------------------------------------------
# closest points: projected, safeguarded Newton iteration, structure of arrays
# ----------------------------------------------------------------------------------------
# A "model" is what one closest-point problem needs: ``lo``/``hi`` bounds ``(m,)`` of its
# parameters (m = 1 for curves, 2 for surfaces), ``periodic`` (a bool per parameter: those
# of closed curves, and of the closed directions of surfaces, wrap instead of clamping),
# ``derivatives(x (m, k)) -> [P, ...]`` (what ``step`` needs, P first, each
# ``(dim, k)``), ``values(x) -> (dim, k)`` and ``step(ders, target, x, lo, hi, periodic)
# -> (step (m, k), newton (k,))`` where ``newton`` marks full Newton steps (positive
# definite Hessian, no bound active) whose quadratic convergence the minimiser may rely on.
# A curve model may also have ``pieces``: the parameters of its kinks (joints where the
# tangent direction jumps, as at the corners of a polyline) with the domain ends, or None;
# Newton then runs inside one piece at a time (see :func:`_run`).

def _curve_newton_step(ders: list[np.ndarray], target: np.ndarray, x: np.ndarray,
                       lo: Any, hi: Any, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """Projected Newton step for min |P(t) - target|^2 from ``[P, P', P'']`` ``(dim, k)``."""
    r = ders[0] - target
    g = _dot(ders[1], r)
    gauss = _dot(ders[1], ders[1])
    h = gauss + _dot(ders[2], r)
    # Newton where the second derivative of the squared distance is positive, otherwise
    # Gauss-Newton (always a descent direction); the line search guards both.
    newton = h > 1e-12 * gauss
    h = np.where(newton, h, gauss * (1 + 1e-12) + 1e-300)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        step = -g / h
    if not periodic:
        t = x[0]
        fixed = ((t <= lo) & (g > 0)) | ((t >= hi) & (g < 0))
        step[fixed] = 0.0
        newton &= ~fixed
    good = np.isfinite(step)
    return np.where(good, step, 0.0)[None], newton & good


def _surface_newton_step(d: list[np.ndarray], target: np.ndarray, uv: np.ndarray,
                         lo: Any, hi: Any, periodic: tuple[bool, ...] = (False, False)
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Projected Newton step for min |S(u, v) - target|^2 from ``[S, Su, Sv, Suu, Suv,
    Svv]`` ``(3, k)``."""
    s, su, sv, suu, suv, svv = d
    r = s - target
    g0, g1 = _dot(su, r), _dot(sv, r)
    ga, gb, gc = _dot(su, su), _dot(su, sv), _dot(sv, sv)
    a, b, c = ga + _dot(suu, r), gb + _dot(suv, r), gc + _dot(svv, r)
    # Newton where the Hessian of the squared distance is positive definite, otherwise
    # Levenberg-damped Gauss-Newton (a descent direction); the line search guards both.
    definite = (a > 0) & (c > 0) & (a * c - b * b > 1e-12 * np.abs(a * c))
    if not definite.all():
        damping = 1e-12 * (ga + gc) + 1e-300
        a = np.where(definite, a, ga + damping)
        b = np.where(definite, b, gb)
        c = np.where(definite, c, gc + damping)
    # active set: a coordinate on a bound whose descent direction points outwards stays
    # (periodic coordinates have no bounds)
    u, v = uv[0], uv[1]
    no = np.zeros(u.shape[0], dtype=bool)
    fix_u = no if periodic[0] else ((u <= lo[0]) & (g0 > 0)) | ((u >= hi[0]) & (g0 < 0))
    fix_v = no if periodic[1] else ((v <= lo[1]) & (g1 > 0)) | ((v >= hi[1]) & (g1 < 0))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        det = a * c - b * b
        step = np.empty((2, u.shape[0]))
        np.divide(b * g1 - c * g0, det, out=step[0])
        np.divide(b * g0 - a * g1, det, out=step[1])
        fixed = fix_u | fix_v
        if fixed.any():
            step[0] = np.where(fix_u, 0.0, np.where(fix_v, -g0 / a, step[0]))
            step[1] = np.where(fix_v, 0.0, np.where(fix_u, -g1 / c, step[1]))
    good = np.isfinite(step)
    if not good.all():
        step = np.where(good, step, 0.0)
    return step, definite & ~fixed & good[0] & good[1]


class _SurfaceModel:
    def __init__(self, patches: _SurfacePatches) -> None:
        self.patches = patches
        self.lo, self.hi = patches.lo, patches.hi
        self.periodic = patches.closed
        self.collapsed = patches.collapsed

    def cells(self, x: np.ndarray) -> np.ndarray:
        """The patch of each parameter pair ``(2, k)``, ``(k,)`` (the table column)."""
        patches = self.patches
        iu = patches.spans_u.index(np.minimum(np.maximum(x[0], self.lo[0]), self.hi[0]))
        iv = patches.spans_v.index(np.minimum(np.maximum(x[1], self.lo[1]), self.hi[1]))
        return iu * patches.nsv + iv

    def derivatives(self, x: np.ndarray) -> list[np.ndarray]:
        return self.patches.local_derivatives(x[0], x[1])

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.patches.values(x[0], x[1])

    def step(self, ders: list[np.ndarray], target: np.ndarray, x: np.ndarray, lo: Any,
             hi: Any, periodic: tuple[bool, ...]) -> tuple[np.ndarray, np.ndarray]:
        # Newton in each patch's local parameters (the step is invariant under the
        # rescaling, up to the tiny damping of degenerate cases), then back to u, v
        step, newton = _surface_newton_step(ders[:6], target, x, lo, hi, periodic)
        step[0] /= ders[6][0]
        step[1] /= ders[7][0]
        return step, newton


class _CurveModel:
    def __init__(self, patches: _CurvePatches, periodic: bool = False) -> None:
        self.patches = patches
        self.lo, self.hi = np.array([patches.lo]), np.array([patches.hi])
        self.periodic = (bool(periodic),)
        self.pieces = None
        if patches.kinks.size or (periodic and patches.seam_kink):
            self.pieces = np.concatenate([[patches.lo], patches.kinks, [patches.hi]])

    def cells(self, x: np.ndarray) -> np.ndarray:
        """The knot span of each parameter ``(1, k)``, ``(k,)`` (the table column)."""
        return self.patches.spans.index(np.minimum(np.maximum(x[0], self.lo[0]),
                                                   self.hi[0]))

    def derivatives(self, x: np.ndarray) -> list[np.ndarray]:
        return self.patches.derivatives(x[0], 2)

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.patches.values(x[0])

    def step(self, ders: list[np.ndarray], target: np.ndarray, x: np.ndarray, lo: Any,
             hi: Any, periodic: tuple[bool, ...]) -> tuple[np.ndarray, np.ndarray]:
        return _curve_newton_step(ders, target, x, lo[0], hi[0], periodic[0])


class _SurfaceCurveModel(_CurveModel):
    """The space curve ``S(C(t))`` of a 2D curve ``C`` in a surface's parameter domain."""

    def __init__(self, surface: _SurfacePatches, curve: _CurvePatches, periodic: bool) -> None:
        super().__init__(curve, periodic)
        self.surface = surface

    def _uv(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.surface.lo, self.surface.hi
        return (np.minimum(np.maximum(c[0], lo[0]), hi[0]),
                np.minimum(np.maximum(c[1], lo[1]), hi[1]))

    def derivatives(self, x: np.ndarray) -> list[np.ndarray]:
        c, c1, c2 = self.patches.derivatives(x[0], 2)
        d = self.surface.derivatives(*self._uv(c), 2)
        du, dv = c1[0], c1[1]
        first = d[(1, 0)] * du
        first += d[(0, 1)] * dv
        second = d[(2, 0)] * (du * du)
        second += d[(1, 1)] * (2.0 * du * dv)
        second += d[(0, 2)] * (dv * dv)
        second += d[(1, 0)] * c2[0]
        second += d[(0, 1)] * c2[1]
        return [d[(0, 0)], first, second]

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.surface.values(*self._uv(self.patches.values(x[0])))


def _wrap(x: np.ndarray, lo: Any, hi: Any, periodic: tuple[bool, ...]) -> np.ndarray:
    """Parameters ``(m, k)`` clamped into ``[lo, hi]`` (rows of scalars or ``(k,)``
    arrays), or wrapped into ``[lo, hi)`` along the ``periodic`` rows."""
    out = np.empty_like(x)
    for c in range(x.shape[0]):
        if periodic[c]:
            np.mod(x[c] - lo[c], hi[c] - lo[c], out=out[c])
            out[c] += lo[c]
        else:
            np.maximum(x[c], lo[c], out=out[c])
            np.minimum(out[c], hi[c], out=out[c])
    return out


def _minimise(model: Any, target: np.ndarray, x: np.ndarray, iterations: int,
              strict: bool = False, bounds: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projected Newton with backtracking, vectorised over points (structure of arrays).

    Parameters
    ----------
    model : a closest-point model (see above).
    target : (dim, k) float, the query points.
    x : (m, k) float, start parameters.
    iterations : int, maximum Newton steps.
    strict : bool
        Accept only steps that do not increase the distance (beyond 1e-15 relative); the
        default also accepts increases at the rounding level of the coordinates, so that
        the last steps, which sharpen the parameters once the distance has converged, are
        not refused (at most two such steps in a row).
    bounds : ((m, k), (m, k)) float, optional
        Per-point bounds (pieces of a curve) instead of the model's domain; no wrapping.

    Each step is evaluated with the derivatives the next step needs, so an iteration costs
    one kernel evaluation. Once a full Newton step is so small that the next would be
    negligible (below 1e-8 of the domain, whose square is below rounding; or, from the
    contraction of the last two steps, ``|s_k|^3 / |s_(k-1)|^2``, predicted below 1e-15 of
    the domain), only its point is evaluated and the iteration ends there. Returns ``(x
    (m, k), squared distance (k,), points (dim, k))``; never farther than the start.
    """
    k = x.shape[1]
    extent = (model.hi - model.lo)[:, None]
    limit, inv_extent = 0.25 * extent, 1.0 / extent
    if bounds is None:
        lo, hi, periodic = model.lo, model.hi, model.periodic
    else:
        lo, hi = bounds
        periodic = (False,) * x.shape[0]
    x = _wrap(x, lo, hi, periodic)
    ders = model.derivatives(x)
    points = ders[0].copy()
    r = points - target
    f = _dot(r, r)
    if strict:
        slack = None
    else:
        slack = 8 * np.finfo(float).eps * (np.max(np.abs(target), axis=0) + 1.0)
    active = np.arange(k)
    xa, fa, ta, sa, la, ha = x, f.copy(), target, slack, lo, hi
    stall = np.zeros(k, dtype=np.int8)
    previous = np.full(k, np.inf)  # relative size of the last step of each active point
    for iteration in range(iterations):
        last = iteration == iterations - 1
        step, newton = model.step(ders, ta, xa, la, ha, periodic)
        # at most a quarter of the domain per step and coordinate (clipping each coordinate,
        # not scaling the whole step, so a wild step along a degenerate direction, e.g. v at
        # a sphere's pole, does not stall progress along the other)
        np.clip(step, -limit, limit, out=step)
        raw = xa + step
        trial = _wrap(raw, la, ha, periodic)
        moved = np.abs(step)
        moved *= inv_extent
        moved = moved.max(axis=0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            predicted = moved * (moved / previous) ** 2  # the next step, if contracting
        quick = newton & ((moved < 1e-8)  # (previous is inf before the first step)
                          | ((moved < 1e-4) & (moved < 0.5 * previous) & (predicted < 1e-17)
                             & (previous < np.inf)))
        for c in range(xa.shape[0]):  # not stopped by a bound
            if not periodic[c]:
                quick &= trial[c] == raw[c]
        # points that continue need the derivatives at the trial; the others its value
        full = np.zeros(xa.shape[1], dtype=bool) if last else ~quick
        values = np.empty_like(ta)
        trial_ders = None
        if full.all():
            trial_ders = model.derivatives(trial)
            values = trial_ders[0]
        else:
            if full.any():
                trial_ders = model.derivatives(trial[:, full])
                values[:, full] = trial_ders[0]
            rest = ~full
            values[:, rest] = model.values(trial[:, rest])
        r = values - ta
        ft = _dot(r, r)
        if strict:
            ok = ft <= fa * (1 + 1e-15) + 1e-300
        else:
            ok = np.sqrt(ft) <= np.sqrt(fa) + sa
        decreased = ft < fa
        searched = np.zeros(xa.shape[1], dtype=bool)
        found = ok.copy()
        if not ok.all():  # backtracking on the points whose step increased the distance
            trial = trial.copy()
            pending = np.flatnonzero(~ok)
            searched[pending] = True
            alpha = 0.5
            for _ in range(10):
                t = _wrap(xa[:, pending] + alpha * step[:, pending],
                          la if bounds is None else la[:, pending],
                          ha if bounds is None else ha[:, pending], periodic)
                v = model.values(t)
                rr = v - ta[:, pending]
                fp = _dot(rr, rr)
                good = fp <= fa[pending] * (1 + 1e-15) + 1e-300
                chosen = pending[good]
                trial[:, chosen], values[:, chosen], ft[chosen] = t[:, good], v[:, good], fp[good]
                found[chosen] = True
                pending = pending[~good]
                if pending.size == 0:
                    break
                alpha *= 0.5
            if pending.size:  # no descent along the step: stay (converged to rounding)
                trial[:, pending] = xa[:, pending]
                values[:, pending] = points[:, active[pending]]
                ft[pending] = fa[pending]
            decreased = ft < fa
        if active.size == k:  # every point still active: plain copies
            x[...], f[...], points[...] = trial, ft, values
            stall = stall_a = np.where(decreased, 0, stall + 1).astype(np.int8)
        else:
            x[:, active] = trial
            f[active] = ft
            points[:, active] = values
            stall_a = np.where(decreased, 0, stall[active] + 1)
            stall[active] = stall_a
        done = ~found | (moved <= 1e-15) | (quick & ok) | (stall_a >= 2)
        if last or done.all():
            break
        # the contraction estimate needs a full Newton step taken as it was
        moved = np.where(newton & ~searched, moved, np.inf)
        if not done.any() and trial_ders is not None and not searched.any():
            ders = trial_ders  # every point goes on from its trial evaluation
            xa, fa, previous = trial, ft, moved
            continue
        keep = np.flatnonzero(~done)
        # derivatives for the next step: from the trial evaluation where it was accepted as
        # is, evaluated afresh where the line search moved the point (or only its value was
        # evaluated)
        fresh = searched[keep] | ~full[keep]
        if trial_ders is None or fresh.all():
            ders = model.derivatives(trial[:, keep])
        else:
            position = np.cumsum(full) - 1  # index of each full point in trial_ders
            reuse = position[keep[~fresh]]
            if fresh.any():
                again = model.derivatives(trial[:, keep[fresh]])
                ders = []
                for old, new in zip(trial_ders, again, strict=True):
                    merged = np.empty((old.shape[0], keep.size))
                    merged[:, ~fresh] = old[:, reuse]
                    merged[:, fresh] = new
                    ders.append(merged)
            else:
                ders = [a[:, reuse] for a in trial_ders]
        active = active[keep]
        xa, fa, ta, previous = trial[:, keep], ft[keep], ta[:, keep], moved[keep]
        if sa is not None:
            sa = sa[keep]
        if bounds is not None:
            la, ha = la[:, keep], ha[:, keep]
    return x, f, points


def _run(model: Any, target: np.ndarray, x: np.ndarray, iterations: int,
         strict: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_piecewise` on the points sorted by the table column of their start.

    The kernel gathers each point's coefficients from one column per span (patch) of a
    table row by row; in that order the gathers walk each row forwards, which the memory
    system serves several times faster than random columns once the table is out of cache.
    The points of a closest-point problem are independent, so the order changes nothing
    else; the results come back in the input order.
    """
    k = x.shape[1]
    if k < 512:
        return _piecewise(model, target, x, iterations, strict)
    cells = model.cells(x)
    if cells.size and cells.max() < 1 << 16:  # a radix sort of 16-bit keys: linear time
        cells = cells.astype(np.uint16)
    order = np.argsort(cells, kind="stable")
    xs, fs, ps = _piecewise(model, target.take(order, axis=1), x.take(order, axis=1),
                            iterations, strict)
    back = np.empty_like(order)
    back[order] = np.arange(k)
    return xs.take(back, axis=1), fs.take(back), ps.take(back, axis=1)


def _piecewise(model: Any, target: np.ndarray, x: np.ndarray, iterations: int,
               strict: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_minimise`, piece by piece for a curve with kinks.

    Inside a piece the curve is smooth, so Newton converges; it is clamped to the piece,
    because a step across a kink follows the wrong polynomial (and from a corner, where
    the one-sided derivative is perpendicular to the way on, Newton would not move at
    all). A point that ends on a piece's end then tries the neighbouring piece from there
    (across the seam of a closed curve too), keeping what is nearer, until it stops
    improving (at most 8 hops).
    """
    pieces = getattr(model, "pieces", None)
    if pieces is None:
        return _minimise(model, target, x, iterations, strict)
    count = pieces.size - 1
    t = _wrap(x, model.lo, model.hi, model.periodic)
    periodic = model.periodic[0]
    index = np.clip(np.searchsorted(pieces, t[0], side="right") - 1, 0, count - 1)
    x, f, points = _minimise(model, target, t, iterations, strict,
                             (pieces[index][None], pieces[index + 1][None]))
    # hop direction per point: -1 towards the previous piece, +1 the next, 0 done
    direction = np.where(x[0] == pieces[index], -1, np.where(x[0] == pieces[index + 1], 1, 0))
    for _ in range(8):
        nxt = index + direction
        if periodic:
            nxt = np.mod(nxt, count)
        movable = (direction != 0) & (nxt >= 0) & (nxt < count)
        rows = np.flatnonzero(movable)
        if rows.size == 0:
            break
        j = nxt[rows]
        start = np.where(direction[rows] < 0, pieces[j + 1], pieces[j])[None]
        xs, fs, ps = _minimise(model, target[:, rows], start, iterations, strict,
                               (pieces[j][None], pieces[j + 1][None]))
        better = fs < f[rows]
        chosen = rows[better]
        x[:, chosen], f[chosen], points[:, chosen] = xs[:, better], fs[better], ps[:, better]
        index[chosen] = j[better]
        # go on only where the new piece was better and its far end was reached
        far = np.where(direction[rows] < 0, xs[0] == pieces[j], xs[0] == pieces[j + 1])
        direction[rows[~(better & far)]] = 0
    if periodic:
        x = _wrap(x, model.lo, model.hi, model.periodic)
    return x, f, points


def _piece_of(model: Any, t: np.ndarray) -> np.ndarray | None:
    """Index of the piece (between kinks) holding each parameter ``t (k,)``, or None."""
    pieces = getattr(model, "pieces", None)
    if pieces is None:
        return None
    return np.clip(np.searchsorted(pieces, t, side="right") - 1, 0, pieces.size - 2)


def _seed_indices(nearest: np.ndarray, shape: tuple[int, ...], periodic: tuple[bool, ...],
                  piece: np.ndarray | None = None) -> np.ndarray:
    """Which of the ``seeds`` nearest samples ``(k, seeds)`` (flat indices into a sample
    grid of ``shape``) are worth a Newton run: the first always; a further one unless it is
    a grid neighbour of the first, whose run it would repeat (samples in different pieces
    ``piece (n,)`` of a curve with kinks are no neighbours). Returns ``(k, seeds)`` bool."""
    use = np.ones(nearest.shape, dtype=bool)
    if nearest.shape[1] == 1:
        return use
    grid = np.unravel_index(nearest, shape)
    for axis, size in enumerate(shape):
        gap = np.abs(grid[axis] - grid[axis][:, :1])
        if periodic[axis]:  # the samples include both ends of a periodic parameter
            gap = np.minimum(gap, size - 1 - gap) if size > 1 else gap
        if axis == 0:
            near = gap <= 1
        else:
            near &= gap <= 1
    if piece is not None:
        near &= piece[nearest] == piece[nearest[:, :1]]
    use[:, 1:] = ~near[:, 1:]
    return use


def _solve(model: Any, target: np.ndarray, start: np.ndarray | None, samples: Any,
           seeds: int, iterations: int, verify: bool, strict: bool = False
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points ``(x (m, k), squared distance (k,), points (dim, k))`` of
    ``target (dim, k)``, in blocks of _CHUNK points.

    ``start (m, k)``: warm start (Newton from there); ``None``: Newton from the nearest of
    the dense ``samples`` (and from further seeds, see :func:`_seed_indices`). ``verify``
    with a warm start: also from the nearest sample where it is no grid neighbour of the
    warm-started result; the nearer result is kept. ``samples`` is a callable returning
    ``(params (m, n), grid shape, KD-tree of the sample points)``.
    """
    m, k = model.lo.shape[0], target.shape[1]
    x, f, points = np.empty((m, k)), np.empty(k), np.empty_like(target)
    size = -(-k // max(-(-k // _SOLVE_CHUNK), 1))  # blocks of equal size
    _heap_headroom(size * _WORKING_BYTES)
    for begin in range(0, k, max(size, 1)):
        block = slice(begin, begin + size)
        t = target[:, block]
        if start is not None:
            xb, fb, pb = _run(model, t, start[:, block], iterations, strict)
            if verify:
                xb, fb, pb = _verify(model, t, xb, fb, pb, samples, iterations)
        else:
            xb, fb, pb = _seeded(model, t, samples, seeds, iterations)
        if any(getattr(model, "collapsed", ())) and not strict:
            xb, fb, pb = _off_collapsed_sides(model, t, xb, fb, pb, iterations)
        x[:, block], f[block], points[:, block] = xb, fb, pb
    return x, f, points


def _off_collapsed_sides(model: Any, target: np.ndarray, x: np.ndarray, f: np.ndarray,
                         points: np.ndarray, iterations: int
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Retry points that ended on or near a collapsed side of a surface (a pole).

    On the side every value of the other parameter gives the same point, its derivative is
    zero and Newton cannot turn towards the query's side of the pole; near it the
    parametrisation is polar, and Newton's quadratic model so poor in the angle that it may
    stop short. Newton is restarted just off the side (1e-3 of the domain) at 8 evenly spaced
    values of the other parameter, for points within 1e-2 of the domain of the side; the
    best result is kept.
    """
    lo, hi = model.lo, model.hi
    extent = hi - lo
    stuck = np.zeros(x.shape[1], dtype=bool)
    for side, (axis, bound) in enumerate(((0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1]))):
        if model.collapsed[side]:
            stuck |= np.abs(x[axis] - bound) <= 1e-2 * extent[axis]
    rows = np.flatnonzero(stuck)
    if rows.size == 0:
        return x, f, points
    count = 8
    starts = np.repeat(x[:, rows], count, axis=1)
    turn = (np.arange(count) + 0.5) / count
    for side, (axis, bound) in enumerate(((0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1]))):
        if not model.collapsed[side]:
            continue
        on = np.repeat(np.abs(x[axis, rows] - bound) <= 1e-2 * extent[axis], count)
        other = 1 - axis
        inward = 1e-3 * extent[axis] * (1.0 if side % 2 == 0 else -1.0)
        starts[axis, on] = bound + inward
        starts[other, on] = lo[other] + extent[other] * np.tile(turn, rows.size)[on]
    xs, fs, ps = _minimise(model, np.repeat(target[:, rows], count, axis=1), starts,
                           iterations)
    best = np.argmin(fs.reshape(rows.size, count), axis=1)
    pick = np.arange(rows.size) * count + best
    better = fs[pick] < f[rows]
    chosen = rows[better]
    x[:, chosen], f[chosen], points[:, chosen] = (xs[:, pick[better]], fs[pick[better]],
                                                  ps[:, pick[better]])
    return x, f, points


def _keep_nearer(x: np.ndarray, f: np.ndarray, points: np.ndarray, rows: np.ndarray,
                 result: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Replace the results of ``rows`` by ``result`` (for those rows) where it is nearer."""
    xs, fs, ps = result
    better = fs < f[rows]
    chosen = rows[better]
    x[:, chosen], f[chosen], points[:, chosen] = xs[:, better], fs[better], ps[:, better]


def _sample_step(model: Any, shape: tuple[int, ...]) -> np.ndarray:
    """The step of a uniform sample grid of ``shape`` along each parameter, ``(m, 1)``."""
    extent = (model.hi - model.lo)[:, None]
    return extent / np.array([max(n - 1, 1) for n in shape], dtype=float)[:, None]


def _both_sides_of_kinks(model: Any, target: np.ndarray, x: np.ndarray, f: np.ndarray,
                         points: np.ndarray, seed: np.ndarray, step: float, iterations: int
                         ) -> None:
    """Where a seed ``(k,)`` lies within 1.5 sample steps of a kink of a curve, also run
    Newton from the kink into each of its two pieces (the sample cannot tell which side's
    basin holds the closest point); in place."""
    pieces = getattr(model, "pieces", None)
    if pieces is None:
        return
    periodic = model.periodic[0]
    kinks = pieces if periodic else pieces[1:-1]  # the seam of a closed curve is one
    if kinks.size == 0:
        return
    near = np.abs(kinks[None, :] - seed[:, None])  # (k, kinks); kinks are few
    nearest = np.argmin(near, axis=1)
    rows = np.flatnonzero(near[np.arange(seed.size), nearest] <= 1.5 * step)
    if rows.size == 0:
        return
    kink = kinks[nearest[rows]]
    lo, hi = model.lo[0], model.hi[0]
    tiny = 1e-12 * (hi - lo)
    before = np.where(kink <= lo, hi - tiny, kink - tiny)  # the seam: the end of the last
    after = np.where(kink >= hi, lo, kink)
    for start in (before, after):
        ok = (start >= lo) & (start <= hi)
        sub = rows[ok]
        if sub.size:
            _keep_nearer(x, f, points, sub, _run(model, target[:, sub], start[ok][None],
                                                 iterations))


def _seeded(model: Any, target: np.ndarray, samples: Any, seeds: int, iterations: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    params, shape, tree = samples()
    k = target.shape[1]
    seeds = min(seeds, params.shape[1])
    _, nearest = tree.query(target.T, k=seeds)
    nearest = np.asarray(nearest).reshape(k, seeds)
    x, f, points = _run(model, target, params[:, nearest[:, 0]], iterations)
    use = _seed_indices(nearest, shape, model.periodic, _piece_of(model, params[0]))
    rows, cols = np.nonzero(use[:, 1:])
    if rows.size:
        xs, fs, ps = _run(model, target[:, rows], params[:, nearest[rows, cols + 1]],
                          iterations)
        # keep the best per point: the extra runs in order, each replacing a worse one
        for j in range(seeds - 1):
            pick = cols == j
            better = fs[pick] < f[rows[pick]]
            chosen = rows[pick][better]
            x[:, chosen] = xs[:, pick][:, better]
            f[chosen] = fs[pick][better]
            points[:, chosen] = ps[:, pick][:, better]
    _both_sides_of_kinks(model, target, x, f, points, params[0, nearest[:, 0]],
                         float(_sample_step(model, shape)[0, 0]), iterations)
    return x, f, points


def _verify(model: Any, target: np.ndarray, x: np.ndarray, f: np.ndarray,
            points: np.ndarray, samples: Any, iterations: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    params, shape, tree = samples()
    _, nearest = tree.query(target.T)
    nearest = np.asarray(nearest).reshape(-1)
    seed = params[:, nearest]
    extent = (model.hi - model.lo)[:, None]
    step = _sample_step(model, shape)
    gap = np.abs(seed - x)
    for c in range(gap.shape[0]):
        if model.periodic[c]:
            gap[c] = np.minimum(gap[c], extent[c] - gap[c])
    far = np.any(gap > 1.5 * step, axis=0)
    piece = _piece_of(model, seed[0])
    if piece is not None:  # across a kink: another basin however near
        far |= piece != _piece_of(model, x[0])
    far = np.flatnonzero(far)
    if far.size:
        _keep_nearer(x, f, points, far, _run(model, target[:, far], seed[:, far], iterations))
    _both_sides_of_kinks(model, target, x, f, points, seed[0], float(step[0, 0]), iterations)
    return x, f, points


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
        self._set(degree, knots, points, weights)

    def _set(self, degree: int, knots: np.ndarray, points: np.ndarray,
             weights: np.ndarray | None) -> None:
        """Store validated fields (float arrays this curve owns) and the homogeneous net."""
        object.__setattr__(self, "degree", degree)
        object.__setattr__(self, "knots", _readonly(knots))
        object.__setattr__(self, "control_points", _readonly(points))
        object.__setattr__(self, "weights", None if weights is None else _readonly(weights))
        w = np.ones(points.shape[0]) if weights is None else weights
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
        """Parameters as a ``(k,)`` float array clamped to the domain (the caller's own
        array when it is one already inside the domain: the kernels only read it)."""
        t0, t1 = self.domain
        if isinstance(t, np.ndarray) and t.dtype == np.float64 and t.ndim == 1 and t.size:
            if t.min() >= t0 and t.max() <= t1:  # (False for NaN)
                return t
        arr = _float_array(t, name)
        if arr.ndim == 0:
            arr = arr[None]
        if arr.ndim != 1:
            raise ShapeError(f"{name} must be a scalar or have shape (k,), got {arr.shape}")
        _check_finite(arr, name)
        np.maximum(arr, t0, out=arr)  # arr is a private copy: clamped in place
        return np.minimum(arr, t1, out=arr)

    def _patches(self) -> _CurvePatches:
        patches = self._cache.get("patches")
        if patches is None:
            patches = self._cache["patches"] = _CurvePatches(self)
        return patches

    def _derivatives(self, t: np.ndarray, order: int) -> np.ndarray:
        return self._patches().evaluate(t, order)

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
        return self._patches().points(self._params(t))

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
    def _samples(self) -> tuple[np.ndarray, tuple[int, ...], Any]:
        """Dense uniform samples for global seeds: ``(t (1, n), (n,), KD-tree)``, cached."""
        samples = self._cache.get("samples")
        if samples is None:
            from scipy.spatial import cKDTree

            t0, t1 = self.domain
            count = int(np.clip(16 * self.count, 64, 4000))
            t = np.linspace(t0, t1, count)
            samples = (t[None, :], (count,), cKDTree(self.evaluate(t)))
            self._cache["samples"] = samples
        return samples

    def _model(self) -> _CurveModel:
        model = self._cache.get("model")
        if model is None:
            model = self._cache["model"] = _CurveModel(self._patches())
        return model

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
            Without ``t0``: Newton runs from the nearest of a dense uniform sampling
            (KD-tree) and from those of the ``seeds`` nearest samples that are not
            neighbours of the nearest one (neighbours would repeat its run); the best
            result is kept.

        Returns
        -------
        t : (k,) float
            Parameters in the domain.
        points : (k, d) float
            Closest points.
        distance : (k,) float
        """
        target = _points(points, self.dim, "points")
        iterations = _as_count(iterations, "iterations", 1)
        seeds = _as_count(seeds, "seeds", 1)
        start = None
        if t0 is not None:
            start = self._params(t0, "t0")
            if start.shape[0] != target.shape[0]:
                raise ShapeError(f"t0 must have shape ({target.shape[0]},) to match points, "
                                 f"got {start.shape}")
            start = start[None, :]
        x, f, closest = _solve(self._model(), np.ascontiguousarray(target.T), start,
                               self._samples, seeds, iterations, False)
        return x[0], _aos(closest), np.sqrt(f)

    def project_step(self, points: Any, t: Any) -> np.ndarray:
        """One clamped, safeguarded Newton step of the closest-point problem from ``t``.

        Returns ``(k,)`` parameters whose points are no farther from ``points`` than
        those at ``t`` (the step is halved until it does not increase the distance).
        """
        target = _points(points, self.dim, "points")
        start = self._params(t, "t")
        if start.shape[0] != target.shape[0]:
            raise ShapeError(f"t must have shape ({target.shape[0]},) to match points, "
                             f"got {start.shape}")
        x, _, _ = _solve(self._model(), np.ascontiguousarray(target.T), start[None, :],
                         self._samples, 1, 1, False, strict=True)
        return x[0]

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
        return cls._polyline_of(arr)

    @classmethod
    def _polyline_of(cls, arr: np.ndarray) -> NurbsCurve:
        """:meth:`polyline` of finite points ``arr (k, d)``, a float array the curve may own
        (checked by the caller)."""
        if arr.shape[0] >= 2:
            keep = np.concatenate([[True], np.any(np.diff(arr, axis=0) != 0, axis=1)])
            arr = arr[keep]
        if arr.shape[0] < 2:
            raise ShapeError("points must contain at least 2 distinct points for a polyline")
        chord = np.linalg.norm(np.diff(arr, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(chord)])
        knots = np.concatenate([[0.0], s, [s[-1]]])
        if not np.all(s[1:] > s[:-1]):         # a step lost to rounding: the checks say so
            return cls(1, knots, arr)
        # points checked above, knots strictly increasing and clamped: valid as built
        curve = object.__new__(cls)
        object.__setattr__(curve, "_cache", {})
        curve._set(1, knots, arr, None)
        return curve

    @classmethod
    def _polylines_of(cls, points: np.ndarray, counts: np.ndarray) -> list[NurbsCurve] | None:
        """:meth:`_polyline_of` of each run of ``counts (K,)`` points of ``points (sum, d)``
        (finite floats, in runs one after another), the same curves, their chords and knots
        made for all runs at once (each curve's arrays are views of shared ones); None when a
        run has fewer than 2 distinct points or a step lost to rounding (the caller then makes
        them one by one, for the checks' message)."""
        counts = np.asarray(counts, np.int64)
        if points.shape[0] < 2 or counts.size == 0 or np.any(counts < 1):
            return None
        starts = np.cumsum(counts) - counts
        moved = np.diff(points, axis=0) != 0
        keep = np.empty(points.shape[0], bool)
        keep[0] = True
        keep[1:] = moved[:, 0]
        for k in range(1, moved.shape[1]):        # any coordinate moved, column by column
            keep[1:] |= moved[:, k]
        keep[starts] = True                       # each run's first point (repeats within)
        points = points.compress(keep, axis=0)
        counts = np.add.reduceat(keep.astype(np.int64), starts)
        if np.any(counts < 2):
            return None
        starts = np.cumsum(counts) - counts
        chord = row_norms(np.diff(points, axis=0))  # np.linalg.norm's bits
        steps_of = counts - 1                     # chords of each run (not those between)
        run = np.repeat(np.arange(counts.size), steps_of)
        local = np.arange(run.size) - np.repeat(np.cumsum(steps_of) - steps_of, steps_of)
        pad = np.zeros((counts.size, int(counts.max())))
        pad[run, local] = chord[starts[run] + local]
        # knots [0, 0, s_1, ..., s_(c-1), s_(c-1)]: the running sums along each row (the
        # zeros after a run repeat its last sum)
        knots = np.concatenate([np.zeros((counts.size, 2)), np.cumsum(pad, axis=1)], axis=1)
        steps = knots[:, 2:] > knots[:, 1:-1]
        inside = np.arange(pad.shape[1])[None, :] < (counts - 1)[:, None]
        if not np.all(steps | ~inside):           # a step lost to rounding: the checks say so
            return None
        homogeneous = _readonly(np.concatenate([points.astype(float, copy=False),
                                                np.ones((points.shape[0], 1))], axis=1))
        points, knots = _readonly(points), _readonly(knots)
        curves = []
        for r, (a, c) in enumerate(zip(starts.tolist(), counts.tolist(), strict=True)):
            curve = object.__new__(cls)
            put = object.__setattr__
            put(curve, "_cache", {})
            put(curve, "degree", 1)
            put(curve, "knots", knots[r, :c + 2])
            put(curve, "control_points", points[a:a + c])
            put(curve, "weights", None)
            put(curve, "_homogeneous", homogeneous[a:a + c])
            curves.append(curve)
        return curves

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

    @property
    def closed_directions(self) -> tuple[bool, bool]:
        """``(u, v)``: whether the surface closes on itself in that direction (its first and
        last rows of control points and weights coincide, to 1e-12 of the net's size: a
        cylinder's or a whole barrel's angle, a torus both ways), so that the sides
        ``u = u0`` and ``u = u1`` (``v = v0``, ``v = v1``) are one seam on the surface.

        Examples
        --------
        >>> plane = NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
        ...                      [[[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0]]])
        >>> plane.closed_directions
        (False, False)
        """
        closed = self._patches().closed
        return bool(closed[0]), bool(closed[1])

    # --- evaluation -------------------------------------------------------------------
    def _uv(self, uv: Any, name: str = "uv") -> np.ndarray:
        """Parameters as a ``(k, 2)`` float array clamped to the domain (the caller's own
        array when it is one already inside the domain: the kernels only read it)."""
        (u0, u1), (v0, v1) = self.domain
        if (isinstance(uv, np.ndarray) and uv.dtype == np.float64 and uv.ndim == 2
                and uv.shape[1] == 2 and uv.shape[0]):
            u, v = uv[:, 0], uv[:, 1]  # (column by column: a reduction over axis 0 of a
            # (k, 2) array is slow in numpy; NaN fails the tests)
            if u.min() >= u0 and u.max() <= u1 and v.min() >= v0 and v.max() <= v1:
                return uv
        arr = _points(uv, 2, name)  # a new array: clamped in place
        for column, lo, hi in ((arr[:, 0], u0, u1), (arr[:, 1], v0, v1)):
            np.maximum(column, lo, out=column)
            np.minimum(column, hi, out=column)
        return arr

    def _axis(self, values: Any, name: str, lo: float, hi: float) -> np.ndarray:
        arr = _float_array(values, name)
        if arr.ndim == 0:
            arr = arr[None]
        if arr.ndim != 1:
            raise ShapeError(f"{name} must have shape (k,), got {arr.shape}")
        _check_finite(arr, name)
        return np.clip(arr, lo, hi)

    def _patches(self) -> _SurfacePatches:
        patches = self._cache.get("patches")
        if patches is None:
            patches = self._cache["patches"] = _SurfacePatches(self)
        return patches

    def _derivatives(self, uv: np.ndarray, order: int) -> np.ndarray:
        return self._patches().evaluate(uv[:, 0], uv[:, 1], order)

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
        uv = self._uv(uv)
        return self._patches().points(uv[:, 0], uv[:, 1])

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
        grid = _small_matmul(_small_matmul(matrix_u, net), matrix_v.T)  # (width, a, b)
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
    def _samples(self) -> tuple[np.ndarray, tuple[int, ...], Any]:
        """Dense uniform grid for global seeds: ``(uv (2, n), (nu_s, nv_s), KD-tree)``."""
        samples = self._cache.get("samples")
        if samples is None:
            from scipy.spatial import cKDTree

            (u0, u1), (v0, v1) = self.domain
            nu, nv = self.count
            # dense enough for strongly rational or wavy nets; built once per surface
            u = np.linspace(u0, u1, int(np.clip(16 * nu, 64, 256)))
            v = np.linspace(v0, v1, int(np.clip(16 * nv, 64, 256)))
            grid = np.stack(np.meshgrid(u, v, indexing="ij"), axis=0).reshape(2, -1)
            xyz = self.evaluate_grid(u, v).reshape(-1, 3)
            samples = (grid, (u.size, v.size), cKDTree(xyz))
            self._cache["samples"] = samples
        return samples

    def _model(self) -> _SurfaceModel:
        model = self._cache.get("model")
        if model is None:
            model = self._cache["model"] = _SurfaceModel(self._patches())
        return model

    def _start(self, uv: Any, name: str, count: int) -> np.ndarray:
        start = self._uv(uv, name)
        if start.shape[0] != count:
            raise ShapeError(f"{name} must have shape ({count}, 2) to match xyz, "
                             f"got {start.shape}")
        return np.ascontiguousarray(start.T)

    def closest_points(self, xyz: Any, uv0: Any = None, *, iterations: int = 50,
                       seeds: int = 3, verify: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points on the surface, by seeded projected Newton iteration.

        Parameters
        ----------
        xyz : (k, 3) float
            Query points, metres.
        uv0 : (k, 2) float, optional
            Warm start: Newton from these parameters only (no global search unless
            ``verify``). From parameters near the answer this is the fast path (a few
            Newton steps, no KD-tree query).
        iterations : int
            Maximum Newton iterations.
        seeds : int
            Without ``uv0``: Newton runs from the nearest sample of a dense uniform grid
            (KD-tree) and from those of the ``seeds`` nearest samples that are not grid
            neighbours of the nearest one (neighbours would repeat its run); the best
            result is kept.
        verify : bool
            With ``uv0``: also look up the nearest grid sample of each point and, where it
            is not a grid neighbour of the warm-started result (another basin of the
            distance), run Newton from it too; the nearer result is kept. Guards a warm
            start against a wrong local minimum for the price of one KD-tree query.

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
        iterations = _as_count(iterations, "iterations", 1)
        seeds = _as_count(seeds, "seeds", 1)
        start = None if uv0 is None else self._start(uv0, "uv0", target.shape[0])
        x, f, closest = _solve(self._model(), np.ascontiguousarray(target.T), start,
                               self._samples, seeds, iterations, bool(verify))
        return _aos(x), _aos(closest), np.sqrt(f)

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
        start = self._start(uv, "uv", target.shape[0])
        x, _, _ = _solve(self._model(), np.ascontiguousarray(target.T), start, self._samples,
                         1, 1, False, strict=True)
        return _aos(x)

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

# ----------------------------------------------------------------------------------------
# closest points on a curve in a surface's parameter domain, in 3D
# ----------------------------------------------------------------------------------------
def _surface_curve_samples(surface: NurbsSurface, curve: NurbsCurve, periodic: bool
                           ) -> tuple[np.ndarray, tuple[int, ...], Any]:
    """Dense uniform samples of ``S(C(t))``: ``(t (1, n), (n,), KD-tree)``, cached on the
    curve per surface (a few surfaces at most)."""
    cache = curve._cache.setdefault("on_surface", {})
    entry = cache.get(id(surface))
    if entry is not None and entry[0] is surface:
        return entry[1]
    from scipy.spatial import cKDTree

    patches = surface._patches()
    # fine enough for the curve's own spans and for the surface spans it may cross
    count = int(np.clip(max(16 * curve.count,
                            4 * (patches.spans_u.count + patches.spans_v.count)), 64, 8192))
    t0, t1 = curve.domain
    t = np.linspace(t0, t1, count)  # both ends, also of a closed curve (one point twice)
    uv = curve.evaluate(t)
    samples = (t[None, :], (count,), cKDTree(surface.evaluate(uv)))
    if len(cache) >= 4:
        cache.clear()
    cache[id(surface)] = (surface, samples)  # holding the surface keeps its id unique
    return samples


def closest_points_on_surface_curve(surface: NurbsSurface, curve: NurbsCurve, xyz: Any,
                                    t0: Any = None, *, iterations: int = 50, seeds: int = 3,
                                    verify: bool = False
                                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points on the 3D curve ``S(C(t))`` of a 2D curve in a surface's domain.

    This is the distance to a trimming loop in space: ``C`` is the loop in uv (for example
    ``TrimmedSurface.loops[i]``), ``S`` the surface. Newton on ``t`` with the chain rule
    ``(S o C)' = Su u' + Sv v'`` and ``(S o C)'' = Suu u'^2 + 2 Suv u' v' + Svv v'^2 + Su u''
    + Sv v''``, vectorised over points, safeguarded as :meth:`NurbsSurface.closest_points`.
    A closed curve (``curve.is_closed()``) is treated as periodic: parameters wrap around
    its seam instead of being clamped, and are returned in ``[t_start, t_end)``; an open
    curve's parameters are clamped to its domain. Values of ``C`` outside the surface
    domain are clamped to it.

    Parameters
    ----------
    surface : NurbsSurface
    curve : NurbsCurve
        A 2D curve, in ``surface``'s uv.
    xyz : (k, 3) float
        Query points, metres.
    t0 : (k,) float, optional
        Warm start: Newton from these curve parameters (wrapped or clamped as above), no
        global search unless ``verify``.
    iterations : int
        Maximum Newton iterations.
    seeds : int
        Without ``t0``: Newton runs from the nearest of a dense uniform sampling of the
        space curve (KD-tree, built once per curve and surface) and from those of the
        ``seeds`` nearest samples that are not neighbours of the nearest; the best is kept.
    verify : bool
        With ``t0``: also run from the nearest sample where it is not a neighbour of the
        warm-started result, keeping the nearer result (one KD-tree query).

    Returns
    -------
    t : (k,) float
        Curve parameters.
    xyz : (k, 3) float
        Closest points ``S(C(t))``, metres.
    distance : (k,) float
        Distances, metres.

    Raises
    ------
    NurbsError
        When ``surface`` is not a :class:`NurbsSurface` or ``curve`` not a 2D
        :class:`NurbsCurve`; :class:`ShapeError` for bad ``xyz`` or ``t0``.

    Examples
    --------
    The equator of a unit sphere is the curve ``u = 0.5`` of its domain; a point 2 m from
    the centre in the equatorial plane is 1 m from it:

    >>> import numpy as np
    >>> from gridkit.nurbs import NurbsCurve, NurbsSurface, closest_points_on_surface_curve
    >>> sphere = NurbsSurface.sphere((0.0, 0.0, 0.0), 1.0)
    >>> equator = NurbsCurve.polyline([[0.5, 0.0], [0.5, 1.0]])
    >>> t, points, distance = closest_points_on_surface_curve(
    ...     sphere, equator, [[2.0, 0.0, 0.0], [0.0, 0.0, 3.0]])
    >>> np.round(distance, 9).tolist()
    [1.0, 3.16227766]
    >>> np.round(points[0], 12).tolist()
    [1.0, 0.0, 0.0]
    """
    if not isinstance(surface, NurbsSurface):
        raise NurbsError(f"surface must be a NurbsSurface, got {type(surface).__name__}")
    if not isinstance(curve, NurbsCurve) or curve.dim != 2:
        kind = (f"a {curve.dim}D NurbsCurve" if isinstance(curve, NurbsCurve)
                else type(curve).__name__)
        raise NurbsError(f"curve must be a 2D NurbsCurve in the surface's uv, got {kind}")
    target = _points(xyz, 3, "xyz")
    iterations = _as_count(iterations, "iterations", 1)
    seeds = _as_count(seeds, "seeds", 1)
    periodic = curve.is_closed()
    key = ("on_surface_model", id(surface))
    model = curve._cache.get(key)
    if model is None or model.surface is not surface._patches():
        model = _SurfaceCurveModel(surface._patches(), curve._patches(), periodic)
        curve._cache[key] = model
    start = None
    if t0 is not None:
        arr = _float_array(t0, "t0")
        if arr.ndim == 0:
            arr = arr[None]
        if arr.shape != (target.shape[0],):
            raise ShapeError(f"t0 must have shape ({target.shape[0]},) to match xyz, "
                             f"got {arr.shape}")
        _check_finite(arr, "t0")
        start = arr[None, :]
    x, f, closest = _solve(model, np.ascontiguousarray(target.T), start,
                           lambda: _surface_curve_samples(surface, curve, periodic),
                           seeds, iterations, bool(verify))
    return x[0], _aos(closest), np.sqrt(f)
