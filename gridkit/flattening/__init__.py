"""Flattening a NURBS surface's parameter lattice, and the maps between uv and the flat plane.

The paper (section "Surface flattening", Figs 9-12) divides the full parameter domain into an
``N x M`` lattice, maps it onto the surface and unfolds the resulting quad mesh into the plane.
:func:`flatten` builds the lattice and hands its nodes to a *flattening method*, chosen by name
from :data:`METHODS`:

- ``"equal_area"`` (the default): the paper's rule of identical area, eqs 6-11
  (:mod:`gridkit.flattening.equal_area`);
- ``"lscm"``: a global least-squares conformal map, for comparison
  (:mod:`gridkit.flattening.lscm`).

The result is a :class:`Flattening`: the flat lattice plus exact, vectorised maps ``uv -> flat``
(bilinear in a lattice cell) and ``flat -> uv`` (its inverse), the trimming loops in the plane,
and the distortion measures of ``shared/reference/metrics.md``.

Adding a method
---------------
A method is a function ``flatten_lattice(xyz, *, length_weight) -> flat`` taking the lattice
nodes ``xyz (N + 1, M + 1, 3)`` (m) and returning their flat positions ``(N + 1, M + 1, 2)`` (m)
(``length_weight`` is the identical-area regulariser; a method without one ignores it). Write it
in a module of this package and add one line to the registry (``_METHODS`` below, read as
:data:`METHODS`); it can then be chosen everywhere a method is named: ``flatten(method=...)``,
``generate(flattening_method=...)``, a case file's ``[flattening] method`` and the designer's
dropdown.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._rows import column_max, column_min, row_max
from gridkit._validate import choice, integer, number, points
from gridkit.errors import FlattenError
from gridkit.flattening import equal_area, lscm
from gridkit.flattening._lattice import _cell_area_3d, _cell_area_flat, _cross2, _norm
from gridkit.flattening.equal_area import LENGTH_WEIGHT

if TYPE_CHECKING:  # pragma: no cover - typing only
    from numpy.typing import ArrayLike, NDArray

    from gridkit.nurbs import NurbsSurface
    from gridkit.trim import TrimmedSurface

__all__ = ["DEFAULT_METHOD", "METHODS", "UNEVEN_RATIO", "Flattening", "default_resolution",
           "flatten", "lattice_parameters"]

#: A flattening method: lattice nodes ``xyz (N + 1, M + 1, 3)`` -> flat ``(N + 1, M + 1, 2)``.
FlatteningMethod = Callable[..., "NDArray[np.float64]"]

# the registry: one line per method
_METHODS: dict[str, FlatteningMethod] = {
    "equal_area": equal_area.flatten_lattice,
    "lscm": lscm.flatten_lattice,
}
#: name -> flattening method, read-only: the one list of the methods gridkit knows
METHODS: Mapping[str, FlatteningMethod] = MappingProxyType(_METHODS)

#: the method used when none is named (the paper's)
DEFAULT_METHOD = "equal_area"

#: smallest and largest accepted number of lattice cells per side
MIN_CELLS = 2
MAX_CELLS = 2000
#: the default lattice has about DEFAULT_CELLS cells per side on a square-ish surface,
#: each side clamped to DEFAULT_RANGE
DEFAULT_CELLS = 64
DEFAULT_RANGE = (10, 200)

#: a direction whose uniform lattice cells differ in length (mean over iso-curves) by more than
#: this factor gets a lattice at equal arc lengths instead (:func:`lattice_parameters`)
UNEVEN_RATIO = 4.0
#: iso-curves (across the other direction) whose mean length measures a direction
_ISO_CURVES = 9
#: samples per knot span, and at least this many samples over a direction, for arc lengths
_SPAN_SAMPLES = 8
_MIN_SAMPLES = 257


def check_method(method: Any) -> str:
    """``method`` if it names a flattening method, else a one-line FlattenError listing them.

    Examples
    --------
    >>> check_method("lscm")
    'lscm'
    >>> check_method("conformal")
    Traceback (most recent call last):
    ...
    gridkit.errors.FlattenError: method 'conformal' is unknown; valid: 'equal_area', 'lscm'
    """
    return choice(method, "method", METHODS, FlattenError)


# ----------------------------------------------------------------------------------------
# input handling
# ----------------------------------------------------------------------------------------
def _split_surface(surface: Any) -> tuple[Any, Any]:
    """Return ``(nurbs_surface, trimmed_or_None)`` for a NurbsSurface or TrimmedSurface."""
    if hasattr(surface, "surface") and hasattr(surface, "loops") and hasattr(surface, "loop_uv"):
        trimmed, base = surface, surface.surface
    else:
        trimmed, base = None, surface
    if not (hasattr(base, "evaluate_grid") and hasattr(base, "domain")):
        raise FlattenError(f"surface must be a NurbsSurface or a TrimmedSurface, got "
                           f"{type(surface).__name__}")
    return base, trimmed


def _domain(surface: Any) -> tuple[float, float, float, float]:
    try:
        (u0, u1), (v0, v1) = surface.domain
        u0, u1, v0, v1 = float(u0), float(u1), float(v0), float(v1)
    except (TypeError, ValueError) as exc:
        raise FlattenError(f"surface.domain must be ((u0, u1), (v0, v1)), got "
                           f"{surface.domain!r}") from exc
    if not (np.isfinite([u0, u1, v0, v1]).all() and u1 > u0 and v1 > v0):
        raise FlattenError(f"surface domain must be finite with u0 < u1 and v0 < v1, got "
                           f"(({u0}, {u1}), ({v0}, {v1}))")
    return u0, u1, v0, v1


def _grid(surface: Any, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    xyz = np.asarray(surface.evaluate_grid(u, v), dtype=float)
    if xyz.shape != (u.size, v.size, 3):
        raise FlattenError(f"surface.evaluate_grid returned shape {xyz.shape}, expected "
                           f"{(u.size, v.size, 3)}")
    if not np.isfinite(xyz).all():
        raise FlattenError("the surface evaluates to NaN or inf on the flattening lattice")
    return xyz


def _samples(surface: Any, axis: int, lo: float, hi: float) -> np.ndarray:
    """Parameters along one direction for arc lengths: uniform, plus :data:`_SPAN_SAMPLES` in
    every knot span (so a short span carrying much of the surface is sampled too)."""
    uniform = np.linspace(lo, hi, _MIN_SAMPLES)
    knots = getattr(surface, ("knots_u", "knots_v")[axis], None)
    if knots is None:
        return uniform
    breaks = np.unique(np.clip(np.asarray(knots, dtype=float), lo, hi))
    if breaks.size < 2:
        return uniform
    local = np.linspace(0.0, 1.0, _SPAN_SAMPLES, endpoint=False)
    spans = (breaks[:-1, None] + local[None, :] * np.diff(breaks)[:, None]).ravel()
    return np.unique(np.concatenate([uniform, spans, breaks]))


def _cumulative_length(surface: Any, t: np.ndarray, across: np.ndarray, axis: int
                       ) -> np.ndarray:
    """``(k,)`` cumulative mean length (m), up to each parameter ``t`` along ``axis``, of the
    iso-curves at the parameters ``across`` of the other direction."""
    if hasattr(surface, "evaluate"):  # the patch kernel: faster than the design matrices
        a, b = np.meshgrid(across, t, indexing="ij")      # (lines, k)
        uv = np.column_stack([b.ravel(), a.ravel()] if axis == 0 else [a.ravel(), b.ravel()])
        xyz = np.asarray(surface.evaluate(uv), float).reshape(across.size, t.size, 3)
        if not np.isfinite(xyz).all():
            raise FlattenError("the surface evaluates to NaN or inf on the flattening lattice")
    else:
        xyz = _grid(surface, t, across) if axis == 0 else _grid(surface, across, t)
        if axis == 0:
            xyz = np.swapaxes(xyz, 0, 1)                   # (lines, k, 3)
    step = _norm(np.diff(xyz, axis=1)).mean(axis=0)
    return np.concatenate([[0.0], np.cumsum(step)])


def _uneven(surface: Any, u0: float, u1: float, v0: float, v1: float) -> bool:
    """Whether a knot span is shorter than 1/128 of its direction's range (where the default
    resolution's 129 uniform samples could miss it)."""
    for axis, lo, hi in ((0, u0, u1), (1, v0, v1)):
        knots = getattr(surface, ("knots_u", "knots_v")[axis], None)
        if knots is None:
            continue
        breaks = np.unique(np.clip(np.asarray(knots, dtype=float), lo, hi))
        if breaks.size > 2 and np.diff(breaks).min() < (hi - lo) / 128:
            return True
    return False


def _direction(t: np.ndarray, s: np.ndarray, count: int) -> tuple[np.ndarray, bool]:
    """``count + 1`` lattice parameters along one direction, and whether they are adapted:
    uniform, unless the uniform cells' lengths differ by more than :data:`UNEVEN_RATIO`; then
    at equal arc lengths (with 1e-3 of a uniform spacing mixed in, so no cell is empty where
    the surface collapses)."""
    uniform = np.linspace(t[0], t[-1], count + 1)
    cells = np.diff(np.interp(uniform, t, s))
    if s[-1] > 0 and cells.max() <= UNEVEN_RATIO * cells.min():
        return uniform, False
    blend = s / s[-1] + 1e-3 * (t - t[0]) / (t[-1] - t[0]) if s[-1] > 0 else t - t[0]
    out = np.interp(np.linspace(blend[0], blend[-1], count + 1), blend, t)
    out[0], out[-1] = t[0], t[-1]
    return out, True


def lattice_parameters(surface: NurbsSurface | TrimmedSurface, resolution: tuple[int, int]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The flattening lattice's parameters ``(u (N + 1,), v (M + 1,))`` for a surface.

    Along each direction the lattice is uniform in the parameter when that gives cells of
    similar length on the surface; where the uniform cells differ in length by more than
    :data:`UNEVEN_RATIO` (the mean length of 9 iso-curves across the other direction, sampled
    in every knot span) the lattice follows the surface instead: its parameters are at equal
    arc lengths, so a short knot span carrying much of the surface gets as many cells as its
    size asks (a v-span [-1, 0] of [-520, 239] holding a third of a roof gets a third of the
    cells, not a fraction of one).

    Parameters
    ----------
    surface : NurbsSurface or TrimmedSurface
    resolution : (N, M)
        Cells along u and v.

    Returns
    -------
    u : (N + 1,) float
    v : (M + 1,) float
        Strictly increasing, spanning the domain.

    Examples
    --------
    >>> from gridkit.nurbs import NurbsSurface
    >>> ramp = NurbsSurface(1, 2, [0, 0, 1, 1], [0, 0, 0, 1, 100, 100, 100],
    ...                     [[[0, 0, 0], [0, 5, 0], [0, 10, 0], [0, 11, 0]],
    ...                      [[4, 0, 0], [4, 5, 0], [4, 10, 0], [4, 11, 0]]])
    >>> u, v = lattice_parameters(ramp, (4, 4))
    >>> u.tolist()                       # even along u: uniform
    [0.0, 0.25, 0.5, 0.75, 1.0]
    >>> bool(v[1] < 1.0)   # 5.05 m of 11 m lie in v < 1: a cell of 4 ends inside it
    True
    >>> bool(np.diff(v).min() > 0)
    True
    """
    base, _ = _split_surface(surface)
    n, m = _as_resolution(resolution)
    u0, u1, v0, v1 = _domain(base)
    tu, tv = _samples(base, 0, u0, u1), _samples(base, 1, v0, v1)
    lines = np.linspace(0.0, 1.0, _ISO_CURVES)
    su = _cumulative_length(base, tu, v0 + lines * (v1 - v0), 0)
    sv = _cumulative_length(base, tv, u0 + lines * (u1 - u0), 1)
    (u, adapted_u), (v, adapted_v) = _direction(tu, su, n), _direction(tv, sv, m)
    # a direction measured on iso-curves at uniform parameters of an uneven other direction
    # may miss most of the surface: measured again on iso-curves at equal arc lengths of it
    if adapted_v:
        across = np.interp(lines * sv[-1], sv, tv)
        u, _ = _direction(tu, _cumulative_length(base, tu, across, 0), n)
    if adapted_u:
        across = np.interp(lines * su[-1], su, tu)
        v, _ = _direction(tv, _cumulative_length(base, tv, across, 1), m)
    return u, v


def default_resolution(surface: NurbsSurface | TrimmedSurface) -> tuple[int, int]:
    """The default lattice ``(N, M)`` for a surface: cells roughly square in 3D.

    Following the paper ("on the basis of a relationship between surface adjacent boundary
    lengths"), ``Lu`` is the mean length of the iso-curves ``v = v0``, ``v = v1`` and the middle
    iso-curve ``v = (v0 + v1) / 2`` (the middle one keeps a collapsed edge, such as a pole, from
    spoiling the ratio), ``Lv`` likewise along v. Then ``N / M = Lu / Lv`` with ``N * M`` about
    ``DEFAULT_CELLS ** 2``, each side rounded and clamped to ``DEFAULT_RANGE`` (10..200).

    Parameters
    ----------
    surface : NurbsSurface or TrimmedSurface

    Returns
    -------
    (N, M) : tuple of int
        Cells along u and along v.
    """
    base, _ = _split_surface(surface)
    u0, u1, v0, v1 = _domain(base)
    t = np.linspace(0.0, 1.0, 129)
    u, v = u0 + t * (u1 - u0), v0 + t * (v1 - v0)
    if _uneven(base, u0, u1, v0, v1):  # sample every knot span: a short one may hold much
        u, v = _samples(base, 0, u0, u1), _samples(base, 1, v0, v1)
    # the mean length of the three iso-curves each way (by the patch kernel where the surface
    # has one: 3.5 of the 4.6 ms this took on the British Museum net went to the design
    # matrices' product of a long axis by a short one)
    length_u = float(_cumulative_length(base, u, np.array([v0, 0.5 * (v0 + v1), v1]), 0)[-1])
    length_v = float(_cumulative_length(base, v, np.array([u0, 0.5 * (u0 + u1), u1]), 1)[-1])
    if not (length_u > 0.0 and length_v > 0.0):
        raise FlattenError(f"surface is degenerate: iso-curve lengths along u {length_u:g} m "
                           f"and along v {length_v:g} m must both be positive")
    ratio = math.sqrt(length_u / length_v)
    lo, hi = DEFAULT_RANGE
    n = int(min(max(round(DEFAULT_CELLS * ratio), lo), hi))
    m = int(min(max(round(DEFAULT_CELLS / ratio), lo), hi))
    return n, m


def _as_resolution(resolution: Any) -> tuple[int, int]:
    valid = f"a pair (N, M) of integers with {MIN_CELLS} <= N, M <= {MAX_CELLS} cells per side"
    if isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        resolution = (resolution, resolution)
    try:
        pair = tuple(resolution)
    except TypeError:
        raise FlattenError(f"resolution must be {valid}, got {resolution!r}") from None
    if len(pair) != 2 or any(isinstance(x, bool) for x in pair):
        raise FlattenError(f"resolution must be {valid}, got {resolution!r}")
    try:
        n, m = (operator.index(x) for x in pair)
    except TypeError:
        raise FlattenError(f"resolution must be {valid}, got {resolution!r}") from None
    if not (MIN_CELLS <= n <= MAX_CELLS and MIN_CELLS <= m <= MAX_CELLS):
        raise FlattenError(f"resolution must be {valid}, got ({n}, {m})")
    return int(n), int(m)


def _as_points(xy: Any, name: str) -> np.ndarray:
    return points(xy, 2, name, FlattenError)



# ----------------------------------------------------------------------------------------
# the inverse map: cell location + inverse bilinear
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _CellIndex:
    """A uniform bucket grid over the flat cells' bounding boxes (CSR lists of cells)."""

    origin: np.ndarray          # (2,) lower-left corner of the bucket grid
    size: np.ndarray            # (2,) bucket width and height
    shape: tuple[int, int]      # buckets along x and along y
    start: np.ndarray           # (buckets + 1,) CSR offsets
    cells: np.ndarray           # cell ids (flattened i * M + j), grouped by bucket


def _build_index(corners: np.ndarray) -> _CellIndex:
    """Index of cells ``corners (C, 4, 2)`` (00, 10, 11, 01)."""
    c0, c1, c2, c3 = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    # the reductions over the four corners and the two axes written out (the same values)
    lo = np.minimum(np.minimum(np.minimum(c0, c1), c2), c3)
    hi = np.maximum(np.maximum(np.maximum(c0, c1), c2), c3)
    pad = 1e-9 * row_max(np.maximum(hi - lo, 1e-300))[:, None]
    lo, hi = lo - pad, hi + pad
    origin, top = column_min(lo), column_max(hi)
    extent = np.maximum(top - origin, 1e-300)
    ncell = corners.shape[0]
    gx = max(1, int(math.ceil(math.sqrt(ncell * extent[0] / extent[1]))))
    gy = max(1, int(math.ceil(ncell / gx)))
    gx, gy = min(gx, 4 * ncell), min(gy, 4 * ncell)
    size = extent / np.array([gx, gy])
    ix0, iy0 = _bucket(lo, origin, size, (gx, gy)).T
    ix1, iy1 = _bucket(hi, origin, size, (gx, gy)).T
    wx, wy = ix1 - ix0 + 1, iy1 - iy0 + 1
    counts = wx * wy
    owner = np.repeat(np.arange(ncell), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    bucket = (iy0[owner] + local // wx[owner]) * gx + ix0[owner] + local % wx[owner]
    order = np.argsort(bucket, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(bucket, minlength=gx * gy))])
    return _CellIndex(origin, size, (gx, gy), start, owner[order])


#: cells :meth:`Flattening.to_uv` walks through from its first guess before it searches
_WALK_STEPS = 4

#: points per block of :meth:`Flattening.to_uv`: the block's temporaries stay in cache
_UV_BLOCK = 8192


def _bucket(points: np.ndarray, origin: np.ndarray, size: np.ndarray,
            shape: tuple[int, int]) -> np.ndarray:
    cell = np.floor((points - origin) / size).astype(np.intp)
    return np.clip(cell, 0, np.array(shape) - 1)


#: rows of the per-cell table of :func:`_cell_terms` (what :func:`_inverse_bilinear` needs)
_TERMS = ("p00 x", "p00 y", "e x", "e y", "f x", "f y", "g x", "g y", "e x g", "e x f", "size")


def _cell_terms(corners: np.ndarray) -> np.ndarray:
    """The constants of each cell's bilinear map, ``(11, C)`` (rows :data:`_TERMS`), from its
    corners ``(C, 4, 2)`` (00, 10, 11, 01): the map is ``p00 + s e + t f + s t g``; ``e x g``
    and ``e x f`` are cross products, ``size`` the sum of the four edge lengths."""
    p00, p10, p11, p01 = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    e, f, g = p10 - p00, p01 - p00, p11 - p10 - p01 + p00
    size = _norm(e) + _norm(f) + _norm(p11 - p10) + _norm(p11 - p01)
    return np.ascontiguousarray(np.vstack([p00.T, e.T, f.T, g.T, _cross2(e, g)[None],
                                           _cross2(e, f)[None], size[None]]))


def _finite_or_half(values: np.ndarray) -> None:
    """Replace the NaN and infinite entries of ``values`` by 0.5, in place."""
    bad = ~np.isfinite(values)
    if bad.any():
        values[bad] = 0.5


def _inverse_bilinear(terms: np.ndarray, x: np.ndarray, y: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve ``bilinear(cell, s, t) = (x, y)`` for ``(s, t)``; ``terms (11, k)``: the columns
    of :func:`_cell_terms` of each point's cell; ``x, y (k,)``.

    Closed form (a quadratic in s, the root nearest [0, 1]) followed by two Newton steps on
    the full 2x2 system for full precision. Returns ``(s (k,), t (k,), violation (k,))``
    where ``violation`` is how far ``(s, t)`` lies outside the unit square (inf if unsolved).
    Structure of arrays: every operation on whole ``(k,)`` rows.
    """
    ex, ey, fx, fy, gx, gy, a2, ef, size = terms[2:]
    hx, hy = x - terms[0], y - terms[1]
    a1 = ef - (hx * gy - hy * gx)
    a0 = -(hx * fy - hy * fx)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        root = np.sqrt(np.maximum(a1 * a1 - 4.0 * a2 * a0, 0.0))
        q = -0.5 * (a1 + np.where(a1 >= 0, root, -root))
        r1 = np.where(a2 != 0, q / a2, np.inf)
        r2 = np.where(q != 0, a0 / q, 0.0)
        d1 = np.maximum(np.maximum(-r1, r1 - 1.0), 0.0)
        d2 = np.maximum(np.maximum(-r2, r2 - 1.0), 0.0)
        # the root nearer [0, 1]; a NaN distance counts as farther than any other
        s = np.where((d1 < d2) | (np.isnan(d2) & ~np.isnan(d1)), r1, r2)
        _finite_or_half(s)
        cx, cy = fx + s * gx, fy + s * gy
        t = ((hx - s * ex) * cx + (hy - s * ey) * cy) / (cx * cx + cy * cy)
        _finite_or_half(t)
        for _ in range(2):
            jux, juy, jvx, jvy = ex + t * gx, ey + t * gy, fx + s * gx, fy + s * gy
            st = s * t
            rx = s * ex + t * fx + st * gx - hx
            ry = s * ey + t * fy + st * gy - hy
            det = jux * jvy - juy * jvx
            ds = (rx * jvy - ry * jvx) / det
            dt = (jux * ry - juy * rx) / det
            ok = np.isfinite(ds) & np.isfinite(dt)
            if ok.all():
                s, t = s - ds, t - dt
            else:
                s, t = np.where(ok, s - ds, s), np.where(ok, t - dt, t)
        st = s * t
        rx = s * ex + t * fx + st * gx - hx
        ry = s * ey + t * fy + st * gy - hy
        violation = np.maximum(np.maximum(np.maximum(-s, s - 1.0), np.maximum(-t, t - 1.0)),
                               0.0)
        violation[~(np.sqrt(rx * rx + ry * ry) <= 1e-10 * size)] = np.inf
    return s, t, violation


# ----------------------------------------------------------------------------------------
# the value
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Flattening:
    """A surface's lattice flattened into the plane, with exact maps between uv and flat.

    Parameters
    ----------
    surface : NurbsSurface
        The (untrimmed) surface.
    trimmed : TrimmedSurface or None
        The trimmed surface this flattening was made for, if any.
    u : (N + 1,) float
        Lattice parameters along u, strictly increasing, spanning the domain.
    v : (M + 1,) float
        Lattice parameters along v.
    xyz : (N + 1, M + 1, 3) float
        Lattice nodes on the surface, metres; ``xyz[i, j] = S(u[i], v[j])``.
    flat : (N + 1, M + 1, 2) float
        The same nodes in the flat plane, metres.
    method : str
        The name of the method that flattened it, a key of :data:`METHODS`.

    Examples
    --------
    >>> from gridkit.nurbs import NurbsSurface
    >>> plane = NurbsSurface(1, 1, [0, 0, 2, 2], [0, 0, 1, 1],
    ...                      [[[0, 0, 0], [0, 1, 0]], [[2, 0, 0], [2, 1, 0]]])
    >>> f = flatten(plane, resolution=(4, 2))
    >>> f.resolution, f.method
    ((4, 2), 'equal_area')
    >>> f.to_flat([[2.0, 0.5]])          # the centre of the lattice goes to the origin
    array([[1., 0.]])
    """

    surface: NurbsSurface
    trimmed: TrimmedSurface | None
    u: NDArray[np.float64]
    v: NDArray[np.float64]
    xyz: NDArray[np.float64]
    flat: NDArray[np.float64]
    method: str

    def __post_init__(self) -> None:
        u = np.array(self.u, dtype=float)
        v = np.array(self.v, dtype=float)
        xyz = np.array(self.xyz, dtype=float)
        flat = np.array(self.flat, dtype=float)
        if u.ndim != 1 or v.ndim != 1 or u.size < MIN_CELLS + 1 or v.size < MIN_CELLS + 1:
            raise FlattenError(f"u and v must be 1-D with at least {MIN_CELLS + 1} values, got "
                               f"shapes {u.shape} and {v.shape}")
        if not (np.isfinite(u).all() and np.isfinite(v).all()
                and np.all(np.diff(u) > 0) and np.all(np.diff(v) > 0)):
            raise FlattenError("u and v must be finite and strictly increasing")
        shape = (u.size, v.size)
        if xyz.shape != (*shape, 3) or flat.shape != (*shape, 2):
            raise FlattenError(f"xyz must have shape {(*shape, 3)} and flat {(*shape, 2)}, got "
                               f"{xyz.shape} and {flat.shape}")
        if not (np.isfinite(xyz).all() and np.isfinite(flat).all()):
            raise FlattenError("xyz and flat must be finite (no NaN or inf)")
        check_method(self.method)
        for name, arr in (("u", u), ("v", v), ("xyz", xyz), ("flat", flat)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # --- basic facts ------------------------------------------------------------------
    @property
    def report(self) -> None:
        """The stage report of :func:`flatten`: None (the value itself says everything:
        ``method``, ``resolution``, :meth:`distortion`)."""
        return None

    @property
    def resolution(self) -> tuple[int, int]:
        """Cells ``(N, M)`` along u and v."""
        return self.u.size - 1, self.v.size - 1

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the flat lattice, metres."""
        lo = self.flat.reshape(-1, 2).min(axis=0)
        hi = self.flat.reshape(-1, 2).max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @cached_property
    def _corners(self) -> np.ndarray:
        """Flat cell corners ``(N * M, 4, 2)`` in the order 00, 10, 11, 01."""
        f = self.flat
        c = np.stack([f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]], axis=2)
        return c.reshape(-1, 4, 2)

    @cached_property
    def _index(self) -> _CellIndex:
        return _build_index(self._corners)

    @cached_property
    def _terms(self) -> np.ndarray:
        """Each cell's bilinear map constants, ``(11, N * M)`` (:func:`_cell_terms`)."""
        return _cell_terms(self._corners)

    # --- maps -------------------------------------------------------------------------
    def to_flat(self, uv: ArrayLike) -> NDArray[np.float64]:
        """Map parameters to the flat plane, bilinearly in the lattice cell containing them.

        Parameters
        ----------
        uv : (k, 2) float
            Surface parameters (a single ``(2,)`` pair is accepted).

        Returns
        -------
        (k, 2) float, metres
            NaN rows for parameters outside the domain (beyond a rounding tolerance of
            1e-12 of the domain size).
        """
        uv = _as_points(uv, "uv")
        out = np.full(uv.shape, np.nan)
        u, v = self.u, self.v
        tol_u, tol_v = 1e-12 * (u[-1] - u[0]), 1e-12 * (v[-1] - v[0])
        inside = ((uv[:, 0] >= u[0] - tol_u) & (uv[:, 0] <= u[-1] + tol_u)
                  & (uv[:, 1] >= v[0] - tol_v) & (uv[:, 1] <= v[-1] + tol_v))
        rows = None if inside.all() else np.flatnonzero(inside)
        pu, pv = (uv[:, 0], uv[:, 1]) if rows is None else (uv[:, 0].take(rows),
                                                             uv[:, 1].take(rows))
        pu, pv = np.clip(pu, u[0], u[-1]), np.clip(pv, v[0], v[-1])
        i = np.clip(np.searchsorted(u, pu, side="right") - 1, 0, u.size - 2)
        j = np.clip(np.searchsorted(v, pv, side="right") - 1, 0, v.size - 2)
        u0, v0 = u.take(i), v.take(j)
        s = ((pu - u0) / (u.take(i + 1) - u0))[:, None]
        t = ((pv - v0) / (v.take(j + 1) - v0))[:, None]
        # the four corners gathered by row of the lattice flattened to (nodes, 2): the same
        # values as f[i, j] and its neighbours, several times faster than fancy indexing
        f, width = self._flat_rows, v.size
        at = i * width + j
        corner = ((1 - s) * (1 - t) * f.take(at, axis=0) + s * (1 - t) * f.take(at + width, axis=0)
                  + s * t * f.take(at + width + 1, axis=0) + (1 - s) * t * f.take(at + 1, axis=0))
        if rows is None:
            return corner
        out[rows] = corner
        return out

    @cached_property
    def _flat_rows(self) -> np.ndarray:
        """The flat lattice as rows ``(N + 1) * (M + 1), 2``, node ``(i, j)`` at row
        ``i * (M + 1) + j``."""
        return np.ascontiguousarray(self.flat).reshape(-1, 2)

    @cached_property
    def _guess(self) -> np.ndarray:
        """Per bucket of :attr:`_index`, the cell whose corners' centre is nearest the bucket's
        centre (-1 for a bucket no cell overlaps): where :meth:`to_uv` starts its walk."""
        index = self._index
        gx, gy = index.shape
        counts = np.diff(index.start)
        bucket = np.repeat(np.arange(gx * gy), counts)
        centre = index.origin + index.size * np.column_stack([bucket % gx + 0.5,
                                                              bucket // gx + 0.5])
        gap = self._corner_means.take(index.cells, axis=0) - centre
        order = np.lexsort((np.einsum("ij,ij->i", gap, gap), bucket))
        guess = np.full(gx * gy, -1, np.intp)
        first = np.flatnonzero(np.r_[True, bucket[order][1:] != bucket[order][:-1]])
        guess[bucket[order][first]] = index.cells[order][first]
        return guess

    @cached_property
    def _corner_means(self) -> np.ndarray:
        """The mean of each cell's four flat corners, ``(N * M, 2)``:
        ``_corners.mean(axis=1)``, its sum in the same order."""
        c = self._corners
        return (((c[:, 0] + c[:, 1]) + c[:, 2]) + c[:, 3]) / 4.0

    def to_uv(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Map flat points back to parameters: the exact inverse of :meth:`to_flat`.

        The containing cell is found by a walk over the lattice: from the cell nearest the
        point's bucket (a bucket grid over the flat cells' bounding boxes), the bilinear map
        of the current cell is inverted (closed form plus two Newton steps) and the walk moves
        to the neighbouring cell on the side where the local coordinates leave ``[0, 1]``, a
        few steps at most. A point that does not land strictly inside a cell that way (one on
        or within 1e-9 of a cell edge, or beyond the walk) is solved in every cell whose box
        holds it, and the cell it lies in most nearly is taken.

        Parameters
        ----------
        xy : (k, 2) float, metres

        Returns
        -------
        (k, 2) float
            Surface parameters; NaN rows for points outside the flattened lattice.
        """
        xy = _as_points(xy, "xy")
        out = np.full(xy.shape, np.nan)
        for start in range(0, xy.shape[0], _UV_BLOCK):
            block = slice(start, start + _UV_BLOCK)
            self._to_uv_block(xy[block, 0], xy[block, 1], out[block])
        return out

    def _to_uv_block(self, x: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
        """:meth:`to_uv` of the points ``(x, y)`` (each ``(k,)``) into ``out (k, 2)``
        (left NaN for points not found)."""
        index = self._index
        (ox, oy), (sx, sy), (gx, gy) = index.origin, index.size, index.shape
        top_x, top_y = ox + sx * gx, oy + sy * gy
        inside = (x >= ox) & (x <= top_x) & (y >= oy) & (y <= top_y)
        if inside.all():
            point_ids, px, py = None, np.ascontiguousarray(x), np.ascontiguousarray(y)
        else:
            point_ids = np.flatnonzero(inside)
            px, py = x[point_ids], y[point_ids]
        bx = np.floor((px - ox) / sx).astype(np.intp)  # the bucket, as _bucket
        by = np.floor((py - oy) / sy).astype(np.intp)
        np.clip(bx, 0, gx - 1, out=bx)
        np.clip(by, 0, gy - 1, out=by)
        bucket = by * gx
        bucket += bx
        n, m = self.u.size - 1, self.v.size - 1
        terms = self._terms
        cell = self._guess.take(bucket)
        todo = np.flatnonzero(cell >= 0)
        count = px.size
        # the cell and local coordinates of each point found (-1: not found yet)
        found = np.full(count, -1, np.intp)
        s_all = t_all = None
        for _ in range(_WALK_STEPS):
            if todo.size == 0:
                break
            if todo.size == count:  # every point: no gathers of the rows
                here = cell
                s, t, violation = _inverse_bilinear(terms.take(here, axis=1), px, py)
            else:
                here = cell.take(todo)
                s, t, violation = _inverse_bilinear(terms.take(here, axis=1), px.take(todo),
                                                    py.take(todo))
            hit = violation == 0.0
            if s_all is None and todo.size == count:  # the first pass over every point
                found[hit] = here[hit]
                s_all, t_all = s, t
                miss = np.flatnonzero(~hit)
                todo, here, s, t = miss, here.take(miss), s.take(miss), t.take(miss)
            else:
                if s_all is None:
                    s_all, t_all = np.empty(count), np.empty(count)
                rows = todo[hit]
                found[rows], s_all[rows], t_all[rows] = here[hit], s[hit], t[hit]
                miss = ~hit
                todo, here, s, t = todo[miss], here[miss], s[miss], t[miss]
            ci, cj = here // m, here % m
            ni = np.clip(ci + (s > 1.0) - (s < 0.0), 0, n - 1)
            nj = np.clip(cj + (t > 1.0) - (t < 0.0), 0, m - 1)
            moves = np.isfinite(s) & np.isfinite(t) & ((ni != ci) | (nj != cj))
            todo = todo[moves]
            cell[todo] = ni[moves] * m + nj[moves]
        others = np.flatnonzero(found < 0)
        if others.size:
            if s_all is None:
                s_all, t_all = np.empty(count), np.empty(count)
            rows, cells, st = self._search_cells(np.column_stack([px[others], py[others]]),
                                                 bucket[others])
            rows = others[rows]
            found[rows], s_all[rows], t_all[rows] = cells, st[:, 0], st[:, 1]
            done = np.flatnonzero(found >= 0)
            if point_ids is None:
                point_ids = done
            else:
                point_ids = point_ids[done]
            found, s_all, t_all = found[done], s_all[done], t_all[done]
        if found.size == 0:
            return
        ci, cj = found // m, found % m
        s, t = np.clip(s_all, 0.0, 1.0), np.clip(t_all, 0.0, 1.0)
        u, v = self.u, self.v
        uc, vc = u.take(ci), v.take(cj)
        s *= u.take(ci + 1) - uc
        s += uc
        t *= v.take(cj + 1) - vc
        t += vc
        if point_ids is None:
            out[:, 0], out[:, 1] = s, t
        else:
            out[point_ids, 0], out[point_ids, 1] = s, t

    def _search_cells(self, xy: np.ndarray, bucket: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`to_uv` for points ``xy (k, 2)`` in buckets ``bucket (k,)`` by solving every
        cell of the bucket: ``(points found (j,), their cells (j,), local (s, t) (j, 2))``,
        the cell of smallest violation, accepted within 1e-9."""
        index = self._index
        first, last = index.start[bucket], index.start[bucket + 1]
        counts = last - first
        pair_point = np.repeat(np.arange(xy.shape[0]), counts)
        local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        pair_cell = index.cells[np.repeat(first, counts) + local]
        if pair_cell.size == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, 2))
        s, t, violation = _inverse_bilinear(self._terms.take(pair_cell, axis=1),
                                            xy[pair_point, 0], xy[pair_point, 1])
        # best candidate per point: smallest violation (cells sharing an edge both contain it)
        order = np.lexsort((violation, pair_point))
        head = order[np.flatnonzero(np.r_[True, pair_point[order][1:]
                                          != pair_point[order][:-1]])]
        head = head[violation[head] <= 1e-9]
        return pair_point[head], pair_cell[head], np.column_stack([s[head], t[head]])

    def loops_flat(self, count: int | None = None) -> list[np.ndarray]:
        """The trimming loops mapped into the plane, outer first.

        Parameters
        ----------
        count : int or None
            Points per loop, passed to ``TrimmedSurface.loop_uv``. Without a trimmed surface
            the outer loop is the domain rectangle: the lattice boundary nodes
            (``count=None``) or ``count`` points evenly spaced along the rectangle in uv.

        Returns
        -------
        list of (k, 2) float
            Closed rings (the closing point not repeated), metres.
        """
        if count is not None:
            count = integer(count, "count", FlattenError, minimum=3)
        if self.trimmed is not None:
            return [self.to_flat(self.trimmed.loop_uv(k, count))
                    for k in range(len(self.trimmed.loops))]
        n, m = self.resolution
        if count is None:
            ring = np.concatenate([self.flat[:, 0], self.flat[n, 1:], self.flat[n - 1::-1, m],
                                   self.flat[0, m - 1:0:-1]])
            return [ring.copy()]
        u0, u1, v0, v1 = self.u[0], self.u[-1], self.v[0], self.v[-1]
        du, dv = u1 - u0, v1 - v0
        walk = np.arange(count) * (2 * (du + dv) / count)
        corners_at = np.cumsum([0.0, du, dv, du, dv])
        uv = np.column_stack([np.interp(walk, corners_at, [u0, u1, u1, u0, u0]),
                              np.interp(walk, corners_at, [v0, v0, v1, v1, v0])])
        return [self.to_flat(uv)]

    # --- distortion -------------------------------------------------------------------
    def cell_areas(self) -> tuple[np.ndarray, np.ndarray]:
        """``(area_flat, area_3d)``, each ``(N, M)`` m^2.

        ``area_flat`` is the signed flat area of each cell (positive when not flipped);
        ``area_3d`` the mean of the areas of the 3D cell's two triangulations.
        """
        return _cell_area_flat(self.flat), _cell_area_3d(self.xyz)

    @cached_property
    def _distortion(self) -> dict[str, Any]:
        area_flat, area_3d = self.cell_areas()
        total_3d = float(area_3d.sum())
        ratio = area_flat / np.where(area_3d > 0, area_3d, np.nan)
        log_ratio = np.abs(np.log(np.where(ratio > 0, ratio, np.nan)))
        if np.all(np.isnan(log_ratio)):
            worst = (0, 0)
        else:
            worst = np.unravel_index(np.nanargmax(np.where(ratio > 0, log_ratio, np.inf)),
                                     ratio.shape)
        f, x = self.flat, self.xyz
        flat_len = np.concatenate([_norm(np.diff(f, axis=0)).ravel(),
                                   _norm(np.diff(f, axis=1)).ravel()])
        len_3d = np.concatenate([_norm(np.diff(x, axis=0)).ravel(),
                                 _norm(np.diff(x, axis=1)).ravel()])
        # bilinear Jacobian at the four corners of each cell; it is affine in (s, t), so
        # positive at all four corners means orientation-preserving on the whole cell
        p00, p10, p11, p01 = f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]
        jac = np.stack([_cross2(p10 - p00, p01 - p00), _cross2(p10 - p00, p11 - p10),
                        _cross2(p11 - p01, p11 - p10), _cross2(p11 - p01, p01 - p00)])
        # edges of (near) zero 3D length, e.g. along a pole, have no meaningful ratio
        real = len_3d > 1e-9 * len_3d.mean()
        length_ratio = flat_len[real] / len_3d[real]
        return {
            "area_error": float(np.abs(area_flat - area_3d).sum() / total_3d),
            "total_area_error": float(abs(area_flat.sum() - total_3d) / total_3d),
            "worst_area_ratio": float(ratio[worst]),
            "worst_cell": (int(worst[0]), int(worst[1])),
            "area_ratio_min": float(np.nanmin(ratio)),
            "area_ratio_max": float(np.nanmax(ratio)),
            "length_error": float(np.abs(flat_len - len_3d).sum() / len_3d.sum()),
            "total_length_error": float(abs(flat_len.sum() - len_3d.sum()) / len_3d.sum()),
            "length_ratio_min": float(length_ratio.min()),
            "length_ratio_max": float(length_ratio.max()),
            "foldovers": int(np.count_nonzero(np.any(jac <= 0.0, axis=0))),
            "cells": int(area_3d.size),
            "area_3d": total_3d,
            "area_flat": float(area_flat.sum()),
        }

    def distortion(self) -> dict[str, Any]:
        """Distortion of the flat lattice against the 3D lattice (metrics.md), a plain dict.

        Returns
        -------
        area_error : float
            ``sum |A_flat - A_3d| / sum A_3d`` over cells.
        total_area_error : float
            ``|sum A_flat - sum A_3d| / sum A_3d``.
        worst_area_ratio : float
            ``A_flat / A_3d`` of the cell farthest from 1 (in log scale); ``worst_cell`` is its
            ``(i, j)``; ``area_ratio_min`` / ``area_ratio_max`` the extremes.
        length_error : float
            ``sum |l_flat - l_3d| / sum l_3d`` over lattice edges (3D chord lengths);
            ``total_length_error`` the relative difference of the sums;
            ``length_ratio_min`` / ``length_ratio_max`` the extremes of ``l_flat / l_3d``.
        foldovers : int
            Cells whose bilinear map is not orientation-preserving everywhere (a flipped or
            non-convex flat cell). Must be zero for :meth:`to_uv` to be single-valued.
        cells, area_3d, area_flat
            Cell count and total areas (m^2).
        """
        return dict(self._distortion)


# ----------------------------------------------------------------------------------------
# entry point
# ----------------------------------------------------------------------------------------
def flatten(surface: NurbsSurface | TrimmedSurface,
            resolution: int | tuple[int, int] | None = None, method: str = DEFAULT_METHOD, *,
            length_weight: float = LENGTH_WEIGHT) -> Flattening:
    """Flatten a surface's ``N x M`` parameter lattice into the plane.

    Parameters
    ----------
    surface : NurbsSurface or TrimmedSurface
        The full parameter domain is flattened (holes and trimming ignored, as in the paper);
        a TrimmedSurface is kept for :meth:`Flattening.loops_flat`.
    resolution : (N, M) or int or None
        Cells along u and v (2..2000 each); ``None`` picks :func:`default_resolution`.
        The lattice is uniform in the parameters where that gives cells of similar length,
        else at equal arc lengths (:func:`lattice_parameters`).
    method : str
        A key of :data:`METHODS`: ``"equal_area"`` (the default), the paper's identical-area
        unfolding (eqs 6-11); ``"lscm"``, a global least-squares conformal map scaled to the
        same total area.
    length_weight : float
        Weight (>= 0, keyword only) of the small length-preserving regulariser in the
        identical-area solve (see :func:`gridkit.flattening.equal_area._solve_nodes`);
        ignored by ``"lscm"``.

    Returns
    -------
    Flattening

    Raises
    ------
    FlattenError
        For a bad surface, resolution or method (an unknown name lists the valid ones), or a
        degenerate lattice.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> f = flatten(builtin_surface("relaxation_example"), resolution=(20, 15))
    >>> f.flat.shape
    (21, 16, 2)
    >>> round(f.distortion()["area_error"], 4)
    0.0002
    >>> flatten(builtin_surface("relaxation_example"), method="mercator")
    Traceback (most recent call last):
    ...
    gridkit.errors.FlattenError: method 'mercator' is unknown; valid: 'equal_area', 'lscm'
    """
    base, trimmed = _split_surface(surface)
    method = check_method(method)
    length_weight = number(length_weight, "length_weight", FlattenError, minimum=0.0)
    n, m = default_resolution(base) if resolution is None else _as_resolution(resolution)
    u, v = lattice_parameters(base, (n, m))
    xyz = _grid(base, u, v)
    flat = METHODS[method](xyz, length_weight=length_weight)
    if not np.isfinite(flat).all():
        raise FlattenError("flattening produced non-finite points; the lattice is degenerate "
                           "(collapsed cells), try another resolution")
    return Flattening(base, trimmed, u, v, xyz, flat, method)
