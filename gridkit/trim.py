"""Trimmed surfaces: a NURBS surface with an outer loop and holes in its uv domain.

A :class:`TrimmedSurface` is the first value of the pipeline. Its loops are closed 2D
:class:`~gridkit.nurbs.NurbsCurve` s in the surface's parameter domain, validated with shapely at
construction (closed, simple, inside the domain, holes inside the outer loop and pairwise
disjoint) and normalised (outer loop counter-clockwise, holes clockwise in uv).

Loop indices are used throughout gridkit: 0 is the outer loop, 1, 2, ... the holes in the order
given. Error messages call them "outer loop", "hole 1", "hole 2", ..., so "hole k" is loop k.

Sampling
--------
Loops are sampled adaptively (:meth:`TrimmedSurface.loop_uv` with ``count=None``): each knot
span is cut into a few pieces, then any piece whose curve deviates from its chord by more than
``CHORD_TOLERANCE`` times the domain size (the longer side of the uv rectangle) is halved until
none does. Degree-1 loops (polylines) are sampled exactly at their vertices. The contract asks
for a chord error below 1e-4 of the domain size; we use 1e-6 so that :meth:`contains` is right
to within a millionth of the domain near curved loops, at the cost of a few hundred to a few
thousand points per curved loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

from gridkit._rows import row_norms, unique
from gridkit._validate import data_keys, data_table, integer, number, points, type_name
from gridkit.errors import NurbsError, TrimError
from gridkit.nurbs import NurbsCurve, NurbsSurface

__all__ = ["CHORD_TOLERANCE", "TrimmedSurface"]

#: chord error of the adaptive loop sampling, as a fraction of the uv domain size
CHORD_TOLERANCE = 1e-6

# closedness and domain tolerances, as fractions of the uv domain size
_CLOSE_RTOL = 1e-9
_DOMAIN_RTOL = 1e-9

# area quadrature: cells per direction over the whole domain (at least), Gauss points per
# direction in a full cell, and per direction of the collapsed-square rule on a triangle
_AREA_CELLS = 48
_AREA_GAUSS = 6
_AREA_GAUSS_TRIANGLE = 5

# the adaptive sampler stops after this many halvings of a piece, or this many points
_MAX_LEVELS = 40
_MAX_SAMPLES = 2_000_000

# largest explicit point count of loop_uv / loop_xyz (the cap of NurbsCurve.divide_by_length)
MAX_LOOP_COUNT = 10_000_000


def _loop_name(index: int) -> str:
    return "outer loop" if index == 0 else f"hole {index}"


def _fmt(p: np.ndarray) -> str:
    return f"(u, v) = ({p[0]:.6g}, {p[1]:.6g})"


#: beyond this many points outside the polygon, :meth:`TrimmedSurface.contains` drops those
#: farther than its reach from it by the polygon dilated before it measures the rest; fewer
#: are measured at once (the dilated polygon, made once per reach and surface, costs 0.85 ms
#: on British Museum case 1 and saves about 0.7 us a point: 93 points 0.12 ms measured, 0.06
#: ms prefiltered)
_PREFILTER_POINTS = 2000

#: the farthest (a fraction of the domain's size) that :meth:`TrimmedSurface._outside_distance`
#: searches near segments for a point: beyond, the candidates cost more than shapely's scan
_NEAR_REACH = 1.0 / 32.0


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``p`` from segments ``a-b`` (all ``(k, d)``)."""
    ab = b - a
    denom = np.einsum("ij,ij->i", ab, ab)
    s = np.divide(np.einsum("ij,ij->i", p - a, ab), denom, out=np.zeros_like(denom),
                  where=denom > 0)
    s = np.clip(s, 0.0, 1.0)
    return row_norms(p - (a + s[:, None] * ab))


def _adaptive_params(curve: NurbsCurve, tol: float) -> np.ndarray:
    """Parameters, ``t0`` to ``t1`` inclusive, at which the chords of ``curve`` deviate from it
    by at most ``tol`` (checked at the quarter, half and three-quarter points of each chord)."""
    breaks = np.unique(curve.knots)
    if curve.degree == 1:  # straight pieces between knots (also when rational)
        return breaks
    pieces = max(4, 2 * curve.degree)
    a = np.concatenate([np.linspace(breaks[i], breaks[i + 1], pieces + 1)[:-1]
                        for i in range(breaks.size - 1)])
    b = np.append(a[1:], breaks[-1])
    accepted: list[np.ndarray] = []
    t_span = breaks[-1] - breaks[0]
    total = 0
    for _level in range(_MAX_LEVELS):
        if a.size == 0:
            break
        fractions = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
        t = a[:, None] + fractions[None, :] * (b - a)[:, None]  # (k, 5)
        p = curve.evaluate(t.ravel()).reshape(a.size, 5, -1)
        dev = np.max(np.stack([_segment_distance(p[:, j], p[:, 0], p[:, 4])
                               for j in (1, 2, 3)]), axis=0)
        split = (dev > tol) & ((b - a) > 1e-13 * t_span)
        accepted.append(a[~split])
        total += int(np.count_nonzero(~split)) + 2 * int(np.count_nonzero(split))
        if total > _MAX_SAMPLES:
            raise TrimError(f"a trimming loop needs more than {_MAX_SAMPLES} samples to reach "
                            f"chord error {tol:.3g}; simplify the loop curve")
        mid = 0.5 * (a[split] + b[split])
        a, b = np.concatenate([a[split], mid]), np.concatenate([mid, b[split]])
    accepted.append(a)  # pieces still unresolved after _MAX_LEVELS halvings
    return np.append(np.sort(np.concatenate(accepted)), breaks[-1])


def _ring_area(ring: np.ndarray) -> float:
    """Signed (shoelace) area of a ring ``(k, 2)`` without its closing point."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _reverse(curve: NurbsCurve) -> NurbsCurve:
    """The same curve run backwards over the same domain."""
    t0, t1 = curve.domain
    knots = (t0 + t1) - curve.knots[::-1]
    weights = None if curve.weights is None else curve.weights[::-1]
    return NurbsCurve(curve.degree, knots, curve.control_points[::-1], weights)


def _dwithin(geom: Any, points: np.ndarray, distance: float) -> np.ndarray:
    """Which of the shapely ``points`` lie within ``distance`` of ``geom`` (vectorised)."""
    if hasattr(shapely, "dwithin"):  # shapely >= 2.1
        return shapely.dwithin(geom, points, distance)
    return shapely.distance(geom, points) <= distance


def _gauss01(count: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(count)
    return 0.5 * (x + 1.0), 0.5 * w


def _loop_points(value: Any, name: str, dim: int) -> np.ndarray:
    """A loop given as points: a finite ``(k, dim)`` array with k >= 3 (``dim`` 2: uv, 3: xyz)."""
    what = "uv points" if dim == 2 else "points"
    expected = f"a {dim}D NurbsCurve or a (k, {dim}) array of {what}"
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TrimError(f"{name} must be {expected}, got {type(value).__name__}") from None
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise TrimError(f"{name} must be {expected}, got an array of shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise TrimError(f"{name} has NaN or inf coordinates; {what} must be finite")
    if arr.shape[0] < 3:
        raise TrimError(f"{name} has {arr.shape[0]} points; a closed loop needs at least 3")
    return arr


def _as_loop_uv(value: Any, name: str) -> NurbsCurve:
    """A loop given as a 2D NurbsCurve or a ``(k, 2)`` polyline (closed implicitly)."""
    if isinstance(value, NurbsCurve):
        if value.dim != 2:
            raise TrimError(f"{name} is a {value.dim}D curve; loops of a TrimmedSurface are 2D "
                            "curves in uv (use TrimmedSurface.from_xyz for curves in space)")
        return value
    arr = _loop_points(value, name, 2)
    try:
        return NurbsCurve.polyline(arr, closed=True)
    except NurbsError as exc:
        raise TrimError(f"{name}: {exc}") from None


@dataclass(frozen=True, repr=False)
class TrimmedSurface:
    """A NURBS surface trimmed by an outer loop and any number of holes (in uv).

    Parameters
    ----------
    surface : NurbsSurface
        The untrimmed surface.
    outer : NurbsCurve or (k, 2) array, optional
        The outer loop, a closed 2D curve in the surface's uv domain; a ``(k, 2)`` array is a
        polyline, closed implicitly. ``None`` (default) means the domain rectangle.
    holes : sequence of NurbsCurve or (k, 2) arrays
        Holes, closed 2D curves inside the outer loop, pairwise disjoint.

    Attributes
    ----------
    outer : NurbsCurve
        The outer loop, counter-clockwise in uv.
    holes : tuple of NurbsCurve
        The holes, each clockwise in uv.

    Raises
    ------
    TrimError
        If a loop is not closed, not simple (self-intersecting or touching itself), encloses no
        area, leaves the domain, if a hole crosses, touches or lies outside the outer loop, or
        if two holes overlap or touch. The message names the loop ("outer loop", "hole 2").

    Examples
    --------
    >>> from gridkit.nurbs import NurbsCurve, NurbsSurface
    >>> plate = NurbsSurface(1, 1, [0, 0, 10, 10], [0, 0, 6, 6],
    ...                      [[[0, 0, 0], [0, 6, 0]], [[10, 0, 0], [10, 6, 0]]])   # 10 m x 6 m
    >>> trimmed = TrimmedSurface(plate, holes=(NurbsCurve.circle([5, 3], 1.0),))
    >>> trimmed.contains([[1, 1], [5, 3]])                   # the plate; the hole
    array([ True, False])
    >>> round(trimmed.area(), 3)          # 60 - pi m^2, to the hole's sampling
    56.858
    """

    surface: NurbsSurface
    outer: Any = None
    holes: Any = ()
    _rings: tuple = field(default=(), init=False, repr=False, compare=False)
    _polygon: Any = field(default=None, init=False, repr=False, compare=False)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        put = object.__setattr__
        if not isinstance(self.surface, NurbsSurface):
            raise TrimError(f"surface must be a NurbsSurface, got {type(self.surface).__name__}")
        (u0, u1), (v0, v1) = self.surface.domain
        size = max(u1 - u0, v1 - v0)
        if self.outer is None:
            outer = NurbsCurve.polyline([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], closed=True)
        else:
            outer = _as_loop_uv(self.outer, "outer loop")
        holes_in = self.holes
        if isinstance(holes_in, (NurbsCurve, np.ndarray)):
            raise TrimError("holes must be a sequence of loops (a tuple or list), not a single "
                            "curve or array; wrap one hole as (hole,)")
        try:
            holes_list = list(holes_in)
        except TypeError:
            raise TrimError(f"holes must be a sequence of loops, got "
                            f"{type(holes_in).__name__}") from None
        loops = [outer] + [_as_loop_uv(h, _loop_name(i + 1)) for i, h in enumerate(holes_list)]

        tol = CHORD_TOLERANCE * size
        eps = _DOMAIN_RTOL * size
        rings = []
        for index, curve in enumerate(loops):
            name = _loop_name(index)
            start, end = curve.evaluate(np.array(curve.domain))
            gap = float(np.linalg.norm(end - start))
            if gap > _CLOSE_RTOL * size:
                raise TrimError(f"{name} is not closed: its ends are {gap:.3g} apart in uv; a "
                                "trimming loop must end where it starts")
            ring = self._sample(curve, tol)
            out = ((ring[:, 0] < u0 - eps) | (ring[:, 0] > u1 + eps)
                   | (ring[:, 1] < v0 - eps) | (ring[:, 1] > v1 + eps))
            if np.any(out):
                p = ring[np.flatnonzero(out)[0]]
                raise TrimError(f"{name} leaves the surface domain [{u0:.6g}, {u1:.6g}] x "
                                f"[{v0:.6g}, {v1:.6g}] at {_fmt(p)}")
            no_area = TrimError(f"{name} encloses no area; a trimming loop must be a simple "
                                "closed curve around a region")
            if ring.shape[0] < 3:
                raise no_area
            if not shapely.LinearRing(ring).is_simple:
                if shapely.make_valid(shapely.Polygon(ring)).area <= 1e-12 * size * size:
                    raise no_area
                raise TrimError(f"{name} is self-intersecting at {self._self_intersection(ring)}"
                                "; a trimming loop must be a simple closed curve")
            area = _ring_area(ring)
            if abs(area) <= 1e-12 * size * size:
                raise no_area
            want_ccw = index == 0  # normalise: outer counter-clockwise, holes clockwise (uv)
            if (area > 0) != want_ccw:
                curve = _reverse(curve)
                loops[index] = curve
                ring = self._sample(curve, tol)
            rings.append(ring)

        # relations between loops, with shapely ---------------------------------------------
        outer_ring = shapely.LinearRing(rings[0])
        outer_poly = shapely.Polygon(rings[0])
        shapely.prepare(outer_poly)
        hole_polys = [shapely.Polygon(r) for r in rings[1:]]
        for k, (ring, poly) in enumerate(zip(rings[1:], hole_polys, strict=True), start=1):
            hole_ring = shapely.LinearRing(ring)
            if hole_ring.intersects(outer_ring):
                p = shapely.get_coordinates(hole_ring.intersection(outer_ring))[0]
                raise TrimError(f"hole {k} crosses or touches the outer loop at {_fmt(p)}; "
                                "holes must lie strictly inside the outer loop")
            if not outer_poly.contains(poly):
                raise TrimError(f"hole {k} lies outside the outer loop; holes must lie inside "
                                "the outer loop")
        if len(hole_polys) > 1:
            tree = shapely.STRtree(hole_polys)
            pairs = tree.query(hole_polys, predicate="intersects")
            pairs = pairs[:, pairs[0] < pairs[1]]
            if pairs.size:
                order = np.lexsort((pairs[1], pairs[0]))
                i, j = (int(x) + 1 for x in pairs[:, order[0]])
                raise TrimError(f"hole {i} overlaps hole {j}; holes must be pairwise disjoint "
                                "(not nested or touching)")

        polygon = shapely.Polygon(rings[0], rings[1:])
        shapely.prepare(polygon)
        for ring in rings:
            ring.setflags(write=False)
        put(self, "outer", loops[0])
        put(self, "holes", tuple(loops[1:]))
        put(self, "_rings", tuple(rings))
        put(self, "_polygon", polygon)
        curved = any(c.degree > 1 for c in loops)
        self._cache.update(size=size, band=tol if curved else 0.0)

    @staticmethod
    def _sample(curve: NurbsCurve, tol: float) -> np.ndarray:
        t = _adaptive_params(curve, tol)
        ring = curve.evaluate(t[:-1])
        keep = np.ones(ring.shape[0], bool)
        keep[1:] = np.any(np.diff(ring, axis=0) != 0, axis=1)
        ring = ring[keep]
        if ring.shape[0] > 1 and np.all(ring[-1] == ring[0]):
            ring = ring[:-1]
        return ring

    @staticmethod
    def _self_intersection(ring: np.ndarray) -> str:
        reason = shapely.is_valid_reason(shapely.Polygon(ring))
        if "[" in reason and "]" in reason:
            try:
                u, v = (float(x) for x in reason[reason.index("[") + 1:reason.index("]")].split())
                return _fmt(np.array([u, v]))
            except ValueError:
                pass
        # fall back: the first point shared by two non-adjacent segments
        closed = np.vstack([ring, ring[:1]])
        segs = shapely.linestrings(np.stack([closed[:-1], closed[1:]], axis=1))
        tree = shapely.STRtree(segs)
        i, j = tree.query(segs, predicate="intersects")
        n = segs.size
        far = (j > i + 1) & ~((i == 0) & (j == n - 1))
        if np.any(far):
            k = np.flatnonzero(far)[0]
            p = shapely.get_coordinates(shapely.intersection(segs[i[k]], segs[j[k]]))[0]
            return _fmt(p)
        return "a repeated point"

    def __repr__(self) -> str:
        (u0, u1), (v0, v1) = self.surface.domain
        nu, nv = self.surface.count
        loops = ", ".join(f"{_loop_name(i)}: degree {c.degree}, {c.count} control points"
                          for i, c in enumerate(self.loops))
        return (f"TrimmedSurface(surface: {nu} x {nv} control points, degrees "
                f"({self.surface.degree_u}, {self.surface.degree_v}), domain [{u0:.6g}, {u1:.6g}]"
                f" x [{v0:.6g}, {v1:.6g}]; {loops})")

    # ---------------------------------------------------------------- constructors
    @classmethod
    def from_uv(cls, surface: NurbsSurface, outer: Any = None,
                holes: Any = ()) -> TrimmedSurface:
        """Trim ``surface`` by loops given in its uv domain.

        Parameters
        ----------
        surface : NurbsSurface
        outer : NurbsCurve or (k, 2) float, optional
            Outer loop (2D curve, or polyline points; the first point need not be repeated).
            ``None``: the domain rectangle.
        holes : sequence of NurbsCurve or (k, 2) float
            Holes, in the same forms.

        Returns
        -------
        TrimmedSurface
        """
        return cls(surface, outer, holes)

    @classmethod
    def from_xyz(cls, surface: NurbsSurface, outer: Any = None, holes: Any = (),
                 tolerance: float = 1e-3) -> TrimmedSurface:
        """Trim ``surface`` by loops given in space, pulled back to uv by closest points.

        Parameters
        ----------
        surface : NurbsSurface
        outer : NurbsCurve (3D) or (k, 3) float, optional
            Outer loop on or near the surface. A curve is sampled adaptively (chord error
            ``CHORD_TOLERANCE`` times the size of its control net); each sample is pulled back
            and the uv loop is the closed polyline through the pulled-back samples. A point
            array is pulled back point by point and joined as a closed polyline.
            ``None``: the domain rectangle.
        holes : sequence of NurbsCurve (3D) or (k, 3) float
        tolerance : float
            Largest allowed distance (m) of a loop point from the surface.

        Returns
        -------
        TrimmedSurface

        Raises
        ------
        TrimError
            If a loop point lies farther than ``tolerance`` from the surface, a curve is not 3D
            or not closed, or the pulled-back loops fail validation.

        Notes
        -----
        A loop that crosses a periodic seam of the surface (where uv jumps) is not unwrapped;
        it fails validation. Trim such surfaces with loops that stay on one side of the seam.
        """
        if not isinstance(surface, NurbsSurface):
            raise TrimError(f"surface must be a NurbsSurface, got {type(surface).__name__}")
        tol = number(tolerance, "tolerance", TrimError, minimum=0.0, strict=True, unit="m")
        if isinstance(holes, (NurbsCurve, np.ndarray)):
            raise TrimError("holes must be a sequence of loops (a tuple or list), not a single "
                            "curve or array; wrap one hole as (hole,)")
        outer_uv = None if outer is None else cls._pull_back(surface, outer, "outer loop", tol)
        holes_uv = tuple(cls._pull_back(surface, h, _loop_name(i + 1), tol)
                         for i, h in enumerate(holes))
        return cls(surface, outer_uv, holes_uv)

    def to_data(self) -> dict[str, Any]:
        """The trimmed surface as plain data: the keys of :meth:`from_data`.

        Returns
        -------
        dict
            ``surface`` (:meth:`NurbsSurface.to_data`), ``outer`` (:meth:`NurbsCurve.to_data`
            of the outer loop, counter-clockwise in uv) and ``holes`` (a list of the holes'
            curve data, clockwise), JSON-ready.

        Examples
        --------
        >>> from gridkit.nurbs import NurbsSurface
        >>> patch = NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
        ...                      [[[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0]]])
        >>> trimmed = TrimmedSurface.from_uv(patch, holes=[[[.4, .4], [.6, .4], [.5, .6]]])
        >>> data = trimmed.to_data()
        >>> sorted(data), len(data["holes"])
        (['holes', 'outer', 'surface'], 1)
        >>> TrimmedSurface.from_data(data) == trimmed
        True
        """
        return {"surface": self.surface.to_data(), "outer": self.outer.to_data(),
                "holes": [hole.to_data() for hole in self.holes]}

    @classmethod
    def from_data(cls, data: Mapping[str, Any], *, where: str = "") -> TrimmedSurface:
        """Build a trimmed surface from plain data (:meth:`to_data`'s layout).

        Parameters
        ----------
        data : mapping
            ``surface`` (NurbsSurface data), optionally ``outer`` (2D NurbsCurve data; default
            the domain rectangle) and ``holes`` (a list of 2D NurbsCurve data).
        where : str
            Where the data came from, the start of every key named in an error.

        Raises
        ------
        NurbsError
            A missing, unknown or mistyped key of the surface or a loop (named).
        TrimError
            Loops the constructor refuses (open, crossing, outside the domain, ...).
        """
        prefix = f"{where}." if where else ""

        def fail(key: str, problem: str) -> TrimError:
            return TrimError(f"{prefix}{key}: {problem}")

        table = data_table(data, where or "data", lambda key, problem: TrimError(
            f"{key}: {problem}"))
        data_keys(table, ("surface", "outer", "holes"), "", fail)
        if "surface" not in table:
            raise fail("surface", "missing; a trimmed surface needs its NURBS surface data")
        surface = NurbsSurface.from_data(table["surface"], where=f"{prefix}surface")
        outer = None
        if "outer" in table:
            outer = NurbsCurve.from_data(table["outer"], where=f"{prefix}outer", dim=2)
        holes_data = table.get("holes", [])
        if not isinstance(holes_data, list):
            raise fail("holes", f"must be an array of loops, got {type_name(holes_data)}")
        holes = tuple(NurbsCurve.from_data(h, where=f"{prefix}holes[{i}]", dim=2)
                      for i, h in enumerate(holes_data))
        return cls(surface, outer, holes)

    @staticmethod
    def _pull_back(surface: NurbsSurface, loop: Any, name: str, tol: float) -> np.ndarray:
        if isinstance(loop, NurbsCurve):
            if loop.dim != 3:
                raise TrimError(f"{name} is a {loop.dim}D curve; from_xyz takes 3D curves or "
                                "(k, 3) points (use from_uv for uv loops)")
            ends = loop.evaluate(np.array(loop.domain))
            gap = float(np.linalg.norm(ends[1] - ends[0]))
            if gap > tol:
                raise TrimError(f"{name} is not closed: its ends are {gap:.3g} m apart "
                                f"(tolerance {tol:g} m); a trimming loop must end where it starts")
            extent = float(np.ptp(loop.control_points, axis=0).max())
            t = _adaptive_params(loop, CHORD_TOLERANCE * max(extent, 1e-12))
            points = loop.evaluate(t[:-1])
        else:
            points = _loop_points(loop, name, 3)
        uv, _, distance = surface.closest_points(points)
        far = distance > tol
        if np.any(far):
            i = int(np.argmax(distance))
            raise TrimError(f"{name}: point {i} at {points[i].round(6).tolist()} is "
                            f"{distance[i]:.3g} m from the surface; loop points must lie within "
                            f"tolerance={tol:g} m of it")
        return uv

    # ---------------------------------------------------------------- loops
    @property
    def loops(self) -> tuple[NurbsCurve, ...]:
        """All loops: the outer loop (index 0), then the holes (1, 2, ...)."""
        return (self.outer, *self.holes)

    @property
    def n_loops(self) -> int:
        """Number of loops (1 + number of holes)."""
        return 1 + len(self.holes)

    def _index(self, index: Any) -> int:
        index = integer(index, "loop index", TrimError)
        if not 0 <= int(index) < self.n_loops:
            raise TrimError(f"loop index {index} is out of range; valid: 0 (outer loop) .. "
                            f"{self.n_loops - 1}")
        return int(index)

    def loop_uv(self, index: int, count: int | None = None) -> np.ndarray:
        """Sample a loop in uv.

        Parameters
        ----------
        index : int
            Loop index (0 outer, 1.. holes).
        count : int, optional
            Number of points at uniform curve parameters (3 to 10 million). ``None``: the adaptive
            sampling (chord error at most ``CHORD_TOLERANCE`` times the domain size).

        Returns
        -------
        (k, 2) float
            The ring in the loop's orientation, closing point not repeated.
        """
        i = self._index(index)
        if count is None:
            return self._rings[i]
        count = integer(count, "count", TrimError, minimum=3)
        if count > MAX_LOOP_COUNT:
            raise TrimError(f"count must be at most 10 million ({MAX_LOOP_COUNT}) or None, "
                            f"got {count!r}")
        curve = self.loops[i]
        t0, t1 = curve.domain
        return curve.evaluate(np.linspace(t0, t1, int(count) + 1)[:-1])

    def loop_xyz(self, index: int, count: int | None = None) -> np.ndarray:
        """Sample a loop on the surface: ``(k, 3)`` points (m), as :meth:`loop_uv` in 3D."""
        return self.surface.evaluate(self.loop_uv(index, count))

    def polygon(self) -> shapely.Polygon:
        """The trimmed domain in uv as a shapely polygon (outer ring CCW, holes CW).

        The rings are the adaptive loop samples of :meth:`loop_uv`.
        """
        return self._polygon

    # ---------------------------------------------------------------- queries
    def seams(self) -> list[tuple[str, float, float, float, float]]:
        """Where the trimmed domain closes on itself across a seam of the surface.

        In a closed direction of the surface (:attr:`NurbsSurface.closed_directions`, e.g. a
        whole barrel's angle u) the sides ``u = u0`` and ``u = u1`` are one curve on the
        surface. Where the outer loop runs along both sides over a common stretch (longer
        than 1e-6 of the other direction's range), the trimmed domain meets itself there: a
        closed band cut open along its seam.

        Returns
        -------
        list of (name, at_0, at_1, lo, hi)
            One entry per such seam: the direction's name (``"u"`` or ``"v"``), the two sides'
            parameters, and the common stretch ``[lo, hi]`` in the other parameter. Empty
            for an open domain (a patch trimmed short of a full turn).

        Examples
        --------
        >>> from gridkit.cases import builtin_surface
        >>> builtin_surface("crescent").seams()
        []
        """
        out = []
        outer = self.loops[0]
        t0, t1 = outer.domain
        knots = np.asarray(outer.knots)
        ring = outer.evaluate(np.union1d(np.linspace(t0, t1, 4097), knots[(knots > t0)
                                                                          & (knots < t1)]))
        (u0, u1), (v0, v1) = self.surface.domain
        for axis, (closed, lo, hi, other) in enumerate(zip(
                self.surface.closed_directions, (u0, v0), (u1, v1),
                ((v0, v1), (u0, u1)), strict=True)):
            if not closed:
                continue
            tol = 1e-9 * (hi - lo)
            along = ring[:, 1 - axis]
            stretches = []
            for side in (lo, hi):
                on = np.abs(ring[:, axis] - side) <= tol
                stretches.append((along[on].min(), along[on].max()) if on.sum() > 1 else None)
            if stretches[0] is None or stretches[1] is None:
                continue
            start = max(stretches[0][0], stretches[1][0])
            end = min(stretches[0][1], stretches[1][1])
            if end - start > 1e-6 * (other[1] - other[0]):
                out.append(("uv"[axis], float(lo), float(hi), float(start), float(end)))
        return out

    def contains(self, uv: Any, tolerance: float = 0.0) -> np.ndarray:
        """Which uv points lie in the trimmed domain.

        Parameters
        ----------
        uv : (k, 2) float
            Points in the surface's parameter domain (a single ``(2,)`` point is allowed).
        tolerance : float
            Points within this distance (uv units) of a loop count as inside. Points on a loop
            count as inside for any tolerance: the test runs against the sampled polygon of
            :meth:`polygon`, and points within the sampling chord error (``CHORD_TOLERANCE``
            times the domain size) of a curved loop (degree > 1) count as inside, so that
            points exactly on a curved loop are never rejected by round-off of the sampling.
            Polyline loops are exact.

        Returns
        -------
        (k,) bool
            Inside the outer loop and outside every hole.
        """
        arr = self._points_uv(uv)
        tol = number(tolerance, "tolerance", TrimError, minimum=0.0, unit="uv units")
        inside = shapely.intersects_xy(self._polygon, arr[:, 0], arr[:, 1])
        band = self._cache["band"]
        reach = max(tol, band)
        if reach > 0.0 and not np.all(inside):
            rest = np.flatnonzero(~inside)
            if rest.size > _PREFILTER_POINTS:  # a cheap prefilter: the domain dilated by reach
                grown = self._grown(reach)
                rest = rest[shapely.intersects_xy(grown, arr[rest, 0], arr[rest, 1])]
            if rest.size:
                pts = shapely.points(arr[rest])
                near = np.zeros(rest.size, bool)
                if tol > 0.0:
                    near |= _dwithin(self._boundary("boundary"), pts, tol)
                if band > 0.0:
                    near |= _dwithin(self._boundary("curved"), pts, band)
                inside[rest[near]] = True
        return inside

    def _ring_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sides of the sampled polygon (:meth:`polygon`), every loop's ring in turn, as
        ``(start (s, 2), end (s, 2), loop (s,))`` in uv: made once, read-only."""
        segments = self._cache.get("segments")
        if segments is None:
            rings = [np.asarray(r, float) for r in self._rings]
            segments = (np.concatenate(rings),
                        np.concatenate([np.roll(r, -1, axis=0) for r in rings]),
                        np.concatenate([np.full(r.shape[0], k) for k, r in enumerate(rings)]))
            for array in segments:
                array.setflags(write=False)
            self._cache["segments"] = segments
        return segments

    def _outside_distance(self, uv: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """The uv distance of points ``uv (k, 2)`` outside the sampled polygon
        (:meth:`polygon`) from it, as ``shapely.distance`` gives it: the distance to its
        nearest ring segment. ``bound (k,)``: how far each point is at most from a point that
        :meth:`contains` counts inside (``inf`` where the caller knows none), so from the
        polygon at most that and ``contains``'s band: the ring segments that near are found
        by :func:`gridkit.guides.box_pairs` and measured exactly; the points without a bound
        are left to shapely (a scan of every ring segment: 2.9 ms for 93 points against
        British Museum case 1's 1,790).

        Returns
        -------
        (k,) float
            uv units.
        """
        from gridkit.guides import box_pairs

        s0, s1, _ = self._ring_segments()
        out = np.full(uv.shape[0], np.inf)
        size = self._cache["size"]
        reach = (np.asarray(bound, float) + self._cache["band"]) * (1.0 + 1e-9) + 1e-12 * size
        # the points in classes of reach within a factor 16, each searched with its largest
        # (one long reach does not widen the search of the others); a reach beyond
        # _NEAR_REACH of the domain is left to shapely, which scans every segment anyway
        level = np.floor(np.log(np.maximum(reach, 1e-300) / size) / math.log(16.0))
        level[~(reach < _NEAR_REACH * size)] = np.inf
        for value in unique(level[np.isfinite(level)]).tolist():
            which = np.flatnonzero(level == value)
            p = uv.take(which, axis=0)
            ip, js = box_pairs(p, p, s0, s1, float(reach[which].max()))  # every segment near
            d = _segment_distance(p.take(ip, axis=0), s0.take(js, axis=0), s1.take(js, axis=0))
            near = np.full(which.size, np.inf)
            np.minimum.at(near, ip, d)
            out[which] = near
        rest = np.flatnonzero(~np.isfinite(out))  # no bound, or none met (cannot happen)
        if rest.size:
            out[rest] = shapely.distance(shapely.points(uv.take(rest, axis=0)), self._polygon)
        return out

    def _boundary(self, which: str) -> Any:
        """All loop rings ("boundary") or the rings of curved loops ("curved"), prepared."""
        geom = self._cache.get(which)
        if geom is None:
            rings = [shapely.LinearRing(r) for r, c in zip(self._rings, self.loops, strict=True)
                     if which == "boundary" or c.degree > 1]
            geom = shapely.MultiLineString(rings)
            shapely.prepare(geom)
            self._cache[which] = geom
        return geom

    def _grown(self, reach: float) -> Any:
        grown_cache = self._cache.setdefault("grown", {})
        geom = grown_cache.get(reach)
        if geom is None:
            # buffer() approximates round joins by chords (within 2 % at 8 segments per
            # quarter circle): grow by 5 % more so that no point within `reach` is missed
            geom = self._polygon.buffer(1.05 * reach + 1e-15 * self._cache["size"])
            shapely.prepare(geom)
            if len(grown_cache) >= 8:
                grown_cache.clear()
            grown_cache[reach] = geom
        return geom

    def _memo(self, key: Any, owner: Any, build: Any) -> Any:
        """A value derived from this (immutable) trimmed surface, ``key`` and the immutable
        object ``owner`` (or None): ``build()`` the first time, then the value kept with the
        surface (the same object; at most 32 values, the oldest dropped first). ``owner`` is
        held and compared by identity, so a value is never served for another object that
        happens to reuse an id. A ``build`` that raises keeps nothing."""
        store = self._cache.setdefault("memo", {})
        entry = store.get(key)
        if entry is not None and entry[0] is owner:
            return entry[1]
        value = build()
        store.pop(key, None)
        if len(store) >= 32:
            store.pop(next(iter(store)))
        store[key] = (owner, value)
        return value

    @staticmethod
    def _points_uv(uv: Any) -> np.ndarray:
        return points(uv, 2, "uv", TrimError)

    def area(self) -> float:
        """Area of the trimmed surface (m^2).

        Integrates ``|Su x Sv|`` over the trimmed uv domain: the domain is cut into cells
        bounded by the knot lines (at least ~48 per direction); cells wholly inside use a
        6 x 6 Gauss-Legendre rule; cells cut by a loop are clipped against the trimmed polygon
        (shapely) and each clipped piece is integrated exactly as a signed fan of triangles
        from one of its vertices, each triangle with a 5 x 5 collapsed-square Gauss rule. The
        only approximation beyond quadrature is the loop sampling (chord error 1e-6 of the
        domain size), so smooth surfaces come out to about 1e-8 relative.

        Returns
        -------
        float
        """
        cached = self._cache.get("area")
        if cached is None:
            cached = self._integrate_area()
            self._cache["area"] = cached
        return cached

    def _cell_edges(self, knots: np.ndarray) -> np.ndarray:
        breaks = np.unique(knots)
        spans = breaks.size - 1
        per = max(1, math.ceil(_AREA_CELLS / spans))
        return np.concatenate([np.linspace(breaks[i], breaks[i + 1], per + 1)[:-1]
                               for i in range(spans)] + [breaks[-1:]])

    def _jacobian(self, uv: np.ndarray) -> np.ndarray:
        """``|Su x Sv|`` at ``uv (k, 2)``, in chunks to bound memory."""
        out = np.empty(uv.shape[0])
        step = 200_000
        for s in range(0, uv.shape[0], step):
            d = self.surface.derivatives(uv[s:s + step], 1)
            out[s:s + step] = row_norms(np.cross(d[:, 1, 0], d[:, 0, 1]))
        return out

    def _integrate_area(self) -> float:
        s = self.surface
        ue = self._cell_edges(s.knots_u)
        ve = self._cell_edges(s.knots_v)
        ua, ub = np.meshgrid(ue[:-1], ve[:-1], indexing="ij")
        uc, vc = np.meshgrid(ue[1:], ve[1:], indexing="ij")
        u0, v0, u1, v1 = ua.ravel(), ub.ravel(), uc.ravel(), vc.ravel()
        boxes = shapely.box(u0, v0, u1, v1)
        poly = self._polygon
        full = shapely.contains_properly(poly, boxes)
        touch = shapely.intersects(poly, boxes)
        cut = touch & ~full

        total = 0.0
        # cells wholly inside: tensor Gauss-Legendre
        if np.any(full):
            x, w = _gauss01(_AREA_GAUSS)
            du, dv = (u1 - u0)[full], (v1 - v0)[full]
            pu = u0[full, None, None] + du[:, None, None] * x[None, :, None]
            pv = v0[full, None, None] + dv[:, None, None] * x[None, None, :]
            pu, pv = np.broadcast_arrays(pu, pv)
            f = self._jacobian(np.column_stack([pu.ravel(), pv.ravel()]))
            f = f.reshape(-1, _AREA_GAUSS, _AREA_GAUSS)
            total += float(np.sum(np.einsum("kij,i,j->k", f, w, w) * du * dv))

        # cells cut by a loop: clip, then signed fans of triangles per ring
        if np.any(cut):
            pieces = shapely.intersection(boxes[cut], poly)
            parts = shapely.get_parts(pieces)
            parts = parts[shapely.get_type_id(parts) == 3]  # polygons only
            parts = parts[shapely.area(parts) > 0]
            if parts.size:
                rings = [shapely.get_exterior_ring(parts)]
                signs = [np.ones(parts.size)]
                n_int = shapely.get_num_interior_rings(parts)
                for k in range(int(n_int.max(initial=0))):
                    has = n_int > k
                    rings.append(shapely.get_interior_ring(parts[has], k))
                    signs.append(-np.ones(int(has.sum())))
                rings_all = np.concatenate(rings)
                sign_all = np.concatenate(signs)
                total += self._integrate_rings(rings_all, sign_all)
        return total

    def _integrate_rings(self, rings: np.ndarray, sign: np.ndarray) -> float:
        """Integral of |Su x Sv| over the regions bounded by ``rings`` (exterior rings with
        sign +1, interior rings with sign -1), each as a signed triangle fan."""
        coords, ring_id = shapely.get_coordinates(rings, return_index=True)
        # orientation of each ring (shoelace), so that the fan is counted with the right sign
        nxt = np.arange(1, coords.shape[0] + 1)
        same = np.zeros(coords.shape[0], bool)
        same[:-1] = ring_id[1:] == ring_id[:-1]
        a = coords[same]
        b = coords[nxt[same]]
        rid = ring_id[same]
        start = np.searchsorted(ring_id, np.arange(rings.size))
        c = coords[start[rid]]  # fan centre: the first vertex of each ring
        ea, eb = a - c, b - c
        cross = ea[:, 0] * eb[:, 1] - ea[:, 1] * eb[:, 0]
        ring_area = np.bincount(rid, weights=0.5 * cross, minlength=rings.size)
        orient = np.where(ring_area >= 0, 1.0, -1.0)
        keep = cross != 0.0
        a, b, c, cross, rid = a[keep], b[keep], c[keep], cross[keep], rid[keep]
        if a.shape[0] == 0:
            return 0.0
        # collapsed square: P(s, t) = c + s ((1 - t)(a - c) + t (b - c)), Jacobian s * cross
        x, w = _gauss01(_AREA_GAUSS_TRIANGLE)
        s_, t_ = np.meshgrid(x, x, indexing="ij")
        ws = (w[:, None] * w[None, :] * s_).ravel()  # (q,)
        s_, t_ = s_.ravel(), t_.ravel()
        ea, eb = a - c, b - c
        pts = (c[:, None, :] + s_[None, :, None] * ((1.0 - t_)[None, :, None] * ea[:, None, :]
                                                    + t_[None, :, None] * eb[:, None, :]))
        f = self._jacobian(pts.reshape(-1, 2)).reshape(a.shape[0], -1)
        tri = (f @ ws) * cross
        per_ring = np.bincount(rid, weights=tri, minlength=rings.size)
        return float(np.sum(per_ring * orient * sign))
