"""Guide-line grid generation on a trimmed surface (paper, Figs 13-18).

:func:`generate` is the one entry point::

    trimmed surface --flatten--> flat plane --advance guides--> families of lines l apart
        --trim by every loop (Fig 17)--> pieces --nodes, members, faces--> merge short rods
        --flat -> uv -> xyz (Fig 18)--> Grid

Everything geometric happens in the flat plane on dense polyline samples (``(n, 2)`` arrays,
vectorised). Boundary nodes are computed on the uv loop curves themselves (their uv is
``loop.evaluate(t)`` exactly) and every node's ``xyz`` is ``surface.evaluate(uv)``.

Two guides give the quadrilateral pattern (nodes at the crossings of the two families); one
guide gives the single-family pattern (each trimmed piece divided equally, dividing points of
neighbouring lines connected).
"""

from __future__ import annotations

import functools
import math
import os
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from gridkit._rows import column_max, column_min, isin, row_norms, unique
from gridkit._validate import choice, integer, length, number
from gridkit.errors import FlattenError, GenerateError, GuideError
from gridkit.grid import (
    EDGE_A,
    EDGE_B,
    EDGE_BOUNDARY,
    EDGE_DIAGONAL,
    NODE_BOUNDARY,
    NODE_CORNER,
    NODE_INTERIOR,
    Grid,
)
from gridkit.grid import _min_angle as _tri_min_angle
from gridkit.guides import (
    Guide,
    GuideFamily,
    GuideFoldError,
    GuideSmoothingWarning,
    _advance_guides,
    _crossings_of,
    _smoothing_message,
    box_pairs,
    check_guide_smoothing,
    segment_crossings,
    self_crossings,
)
from gridkit.metrics import (
    GridValidity,
    GridValidityWarning,
    ValidityLimits,
    Violation,
    _at,
    validity,
)
from gridkit.nurbs import NurbsCurve

if TYPE_CHECKING:  # pragma: no cover - typing only
    from numpy.typing import ArrayLike

    from gridkit.flattening import Flattening
    from gridkit.nurbs import NurbsSurface
    from gridkit.trim import TrimmedSurface

__all__ = ["CORNER_ANGLE_DEG", "SHALLOW_CROSSING_DEG", "GenerateReport", "GuideCrossingWarning",
           "GuideLike", "crossing_angles", "generate"]

#: one guide-line as :func:`generate` takes it: a Guide, a 2D NurbsCurve in uv, or a
#: ``(k, 2)`` uv polyline
GuideLike = Union[Guide, NurbsCurve, "ArrayLike"]

#: A loop vertex whose tangent turns by more than this (degrees, in the flat plane) is a
#: corner: it becomes a NODE_CORNER node so the loop's shape is kept.
CORNER_ANGLE_DEG = 30.0

#: Loops are sampled with a flat chord of at most ``rod_length / _LOOP_DENSITY``.
_LOOP_DENSITY = 16

#: A gap between consecutive boundary nodes along a loop longer than this many rod lengths is
#: divided equally by extra boundary nodes (boundary members stay near l).
_GAP_FACTOR = 1.5

#: Two guides closer than this angle (degrees, in the flat plane, where they cross) cannot
#: make a quadrilateral pattern (checked before any line is advanced).
_MIN_GUIDE_ANGLE_DEG = 10.0

#: Guide-lines crossing at less than this angle (degrees, on the surface) give a
#: :class:`GuideCrossingWarning`: members along them run up to l / sin(angle) (2 l at 30 deg).
#: Under the smallest face angle of the validity contract for the pattern
#: (:class:`gridkit.metrics.ValidityLimits`: 20 deg for quads, 10 for triangles) the design is
#: refused; so is a triangle grid with a face corner under its limit near a crossing under
#: this angle (:func:`_shallow_breach`).
SHALLOW_CROSSING_DEG = 30.0


class GuideCrossingWarning(UserWarning):
    """The two families of guide-lines cross at a shallow angle (under
    :data:`SHALLOW_CROSSING_DEG`): the message names the angle, where, and the longest member
    it implies."""

_PATTERNS = ("quad", "triangle")

#: Lines passing within 1e-7 l of a loop sample are moved off it by this fraction of l.
_NUDGE = 1e-5


# ----------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------
def _as_guides(guides: Any) -> list[Guide]:
    if isinstance(guides, (Guide, NurbsCurve)):
        items = [guides]
    elif isinstance(guides, np.ndarray) and guides.ndim == 2:
        items = [guides]
    else:
        try:
            items = list(guides)
        except TypeError:
            raise GuideError("guides must be one or two Guide, NurbsCurve or (k, 2) uv arrays"
                             ) from None
        # a single (k, 2) polyline given as nested lists
        if items and all(np.ndim(g) == 1 and len(g) == 2 for g in items
                         if not isinstance(g, (Guide, NurbsCurve))) \
                and not any(isinstance(g, (Guide, NurbsCurve)) for g in items):
            items = [np.asarray(items, float)]
    if len(items) not in (1, 2):
        raise GuideError(f"generate takes one or two guides, got {len(items)}")
    out = []
    for k, g in enumerate(items):
        try:
            out.append(g if isinstance(g, Guide) else Guide(g, space="uv"))
        except GuideError as exc:
            raise GuideError(f"guide {k}: {exc}") from None
    return out


# ----------------------------------------------------------------------------------------
# loops in the flat plane
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Loop:
    """One trimming loop sampled in the flat plane (closed polyline, last point = first)."""

    curve: NurbsCurve          # the uv loop
    t: np.ndarray              # (k + 1,) parameters, t[-1] = t1 (same point as t[0])
    flat: np.ndarray           # (k + 1, 2)
    arc: np.ndarray            # (k + 1,) cumulative flat arc length

    @property
    def period(self) -> float:
        return float(self.t[-1] - self.t[0])

    def flat_at(self, flattening: Any, t: np.ndarray) -> np.ndarray:
        return np.asarray(flattening.to_flat(self.curve.evaluate(t)), float)


def _loop_params(curve: NurbsCurve, count: int) -> np.ndarray:
    t0, t1 = curve.domain
    knots = np.asarray(curve.knots)
    inner = knots[(knots > t0) & (knots < t1)]
    return np.union1d(np.linspace(t0, t1, count + 1), inner)


def _sample_loop(curve: NurbsCurve, flattening: Any, count: int) -> _Loop:
    """The loop at ``count`` uniform parameters (and its knots), refined where a step is
    longer than twice the mean in the flat plane: a loop running through a short knot span
    of an uneven surface (a v-span [-1, 0] of [-520, 239] holding a third of the roof) gets
    samples there as dense as elsewhere, so its flat polyline stays on the lattice."""
    t = _loop_params(curve, count)
    for _ in range(3):
        flat = np.asarray(flattening.to_flat(curve.evaluate(t)), float)
        if not np.all(np.isfinite(flat)):
            raise GenerateError("a trimming loop could not be mapped into the flat plane "
                                "(NaN); the flattening must cover the whole trimmed domain")
        step = row_norms(np.diff(flat, axis=0))
        target = float(step.sum()) / count
        long = np.flatnonzero(step > 2.0 * target)
        if long.size == 0 or not target > 0:
            break
        pieces = np.minimum(np.ceil(step[long] / target).astype(np.int64), 4096)
        extra = [t[i] + (t[i + 1] - t[i]) * np.arange(1, k) / k
                 for i, k in zip(long, pieces, strict=True)]
        t = np.union1d(t, np.concatenate(extra))
    flat[-1] = flat[0]
    arc = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(flat, axis=0)))])
    for a in (t, flat, arc):
        a.setflags(write=False)  # kept with the trimmed surface (_memo): never changed
    return _Loop(curve=curve, t=t, flat=flat, arc=arc)


def _ring_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def _corner_params(loop: _Loop, flattening: Any) -> np.ndarray:
    """Parameters of the loop's sharp corners (turning > CORNER_ANGLE_DEG in the flat plane).

    Candidates are where the curve may lose tangent continuity: interior knots of
    multiplicity >= degree (every vertex of a polyline) and the closing point. The turning
    angle is measured between one-sided chords of 1e-6 of the domain in the flat plane.
    """
    curve = loop.curve
    knots = np.asarray(curve.knots)
    t0, t1 = curve.domain
    values, counts = np.unique(knots[(knots > t0) & (knots < t1)], return_counts=True)
    cand = np.concatenate([[t0], values[counts >= curve.degree]])
    angle = _turning(loop, flattening, cand)
    return cand[angle > CORNER_ANGLE_DEG]


def _turning(loop: _Loop, flattening: Any, t: np.ndarray) -> np.ndarray:
    """How much the loop turns at parameters ``t`` (degrees, in the flat plane), between
    one-sided chords of 1e-6 of its domain; 0 where a chord has no length."""
    t0, t1 = loop.curve.domain
    h = 1e-6 * (t1 - t0)
    before = np.where(t == t0, t1 - h, t - h)
    after = np.minimum(t + h, t1)
    pm, pc, pp = (loop.flat_at(flattening, x) for x in (before, t, after))
    pc_end = loop.flat_at(flattening, np.array([t1]))[0]
    d_in = np.where((t == t0)[:, None], pc_end - pm, pc - pm)
    d_out = pp - pc
    norm = row_norms(d_in) * row_norms(d_out)
    cosang = np.einsum("kd,kd->k", d_in, d_out) / np.maximum(norm, 1e-300)
    return np.where(norm > 0, np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))), 0.0)


# ----------------------------------------------------------------------------------------
# lines as concatenated segment arrays
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Lines:
    """All lines of one family as one segment soup, with arc-length bookkeeping."""

    a0: np.ndarray             # (S, 2) segment starts
    a1: np.ndarray             # (S, 2) segment ends
    line: np.ndarray           # (S,) line index of each segment
    s0: np.ndarray             # (S,) arc length at the segment start along its line
    seg_len: np.ndarray        # (S,)
    base: np.ndarray           # (L,) global key offset of each line (key = base[line] + s)
    points: tuple              # per line (n_i, 2) vertices
    cum: tuple                 # per line (n_i,) cumulative arc length
    # candidate (segment, loop chord) pairs whose boxes meet (box_pairs, a superset of the
    # crossings), when _clear_loops found them for these very segments; else None
    loop_pairs: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def build(cls, polylines: tuple, box: tuple[float, ...] | None = None) -> _Lines:
        """The segment soup of ``polylines``; with ``box`` (xmin, ymin, xmax, ymax) only the
        segments whose bounding boxes meet it (the lines run far beyond the trimmed region,
        three quarters of their length on the stadium; nothing outside it crosses a loop or
        another line inside it). Arc lengths stay those along the whole lines."""
        # all lines at once: the arc lengths by a cumulative sum along the rows of a padded
        # table (the same sums, in the same order, as line by line)
        count = np.array([p.shape[0] for p in polylines], np.int64)
        points = np.concatenate(polylines)
        first = np.concatenate([[0], np.cumsum(count)[:-1]])
        is_seg = np.ones(points.shape[0], bool)
        is_seg[(first + count - 1)[count > 0]] = False     # a line's last point starts none
        seg_at = np.flatnonzero(is_seg)
        start, end = points.take(seg_at, axis=0), points.take(seg_at + 1, axis=0)
        d = row_norms(end - start)
        line = np.repeat(np.arange(count.size, dtype=np.int64), np.maximum(count - 1, 0))
        col = seg_at - first[line]
        table = np.zeros((count.size, max(int(count.max()), 1)))
        table[line, col + 1] = d
        table = np.cumsum(table, axis=1)
        s0 = table[line, col]
        if box is not None:
            lo, hi = np.minimum(start, end), np.maximum(start, end)
            near = np.flatnonzero((lo[:, 0] <= box[2]) & (hi[:, 0] >= box[0])
                                  & (lo[:, 1] <= box[3]) & (hi[:, 1] >= box[1]))
            start, end = start.take(near, axis=0), end.take(near, axis=0)
            line, s0, d = line[near], s0[near], d[near]
        cums = tuple(table[k, :max(n, 1)] for k, n in enumerate(count.tolist()))
        lengths = table[np.arange(count.size), np.maximum(count - 1, 0)]
        base = np.concatenate([[0.0], np.cumsum(lengths + 1.0)[:-1]])
        return cls(start, end, line, s0, d, base, tuple(polylines), cums)

    def point_at(self, line: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Points at arc lengths ``s`` along lines ``line`` (vectorised over a global key)."""
        keys = np.concatenate([self.base[i] + c for i, c in enumerate(self.cum)])
        xs = np.concatenate([p[:, 0] for p in self.points])
        ys = np.concatenate([p[:, 1] for p in self.points])
        k = self.base[line] + s
        return np.stack([np.interp(k, keys, xs), np.interp(k, keys, ys)], axis=1)


@dataclass(frozen=True)
class _Crossings:
    """Where the lines of one family cross the loops, sorted along each line."""

    line: np.ndarray           # (c,)
    s: np.ndarray              # (c,) arc length along the line
    loop: np.ndarray           # (c,) loop index
    t: np.ndarray              # (c,) loop parameter (refined on the uv curve)
    flat: np.ndarray           # (c, 2) flat position of the boundary point
    is_end: np.ndarray         # (c,) True where a piece ends (odd rank along the line)
    keys: np.ndarray           # (c,) global keys, sorted
    first: np.ndarray          # (L + 1,) index of each line's first crossing

    def count_before(self, lines: _Lines, line: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Number of crossings of ``line`` strictly before arc length ``s``."""
        return np.searchsorted(self.keys, lines.base[line] + s) - self.first[line]

    def inside(self, lines: _Lines, line: np.ndarray, s: np.ndarray) -> np.ndarray:
        return self.count_before(lines, line, s) % 2 == 1


def _clear_loops(polylines: tuple, loops: list[_Loop], polygon: Any, rod: float) -> _Lines:
    """Nudge lines that run exactly through loop samples off the loops; returns the segment
    soup of the lines (:meth:`_Lines.build` within l of the loops' box).

    A line that coincides with a stretch of a loop (a straight boundary parallel to the
    family at a multiple of l from the guide) or touches a loop exactly at a sample (a
    tangency) makes its crossings a matter of rounding. Such a line is moved by ``_NUDGE * l``
    along its normal, to the side where it crosses the loops fewer times: a tangent line
    passes by the loop (a tangency is not a crossing), a line along a boundary leaves the
    domain (the boundary members stand in for it). On a tie it moves out of the domain.
    """
    import shapely

    verts = np.concatenate([lp.flat[:-1] for lp in loops])
    b0 = verts
    b1 = np.concatenate([lp.flat[1:] for lp in loops])
    built = _Lines.build(polylines, _grown_box(verts, rod))
    near = 1e-7 * rod
    # segments near a loop chord (boxes within ``near``): the candidates of both the
    # crossings (:func:`_trim`) and the loop vertices near a segment (each vertex ends a chord)
    ci, cj = box_pairs(built.a0, built.a1, b0, b1, pad=near)
    size = np.array([lp.flat.shape[0] - 1 for lp in loops])
    start = np.concatenate([[0], np.cumsum(size)[:-1]])
    chord_end = np.arange(verts.shape[0]) + 1                 # the vertex each chord ends at
    last = start + size - 1
    chord_end[last] = start                                   # a loop's closing chord
    nv = verts.shape[0]
    both = unique(np.concatenate([ci * nv + cj, ci * nv + chord_end[cj]]))
    si, vi = both // nv, both % nv
    if si.size:  # within ``near`` of the segment (the distance to its nearest point)
        a = built.a0.take(si, axis=0)
        d = built.a1.take(si, axis=0) - a
        dd = np.einsum("ij,ij->i", d, d)
        f = np.clip(np.einsum("ij,ij->i", verts[vi] - a, d) / np.where(dd > 0, dd, 1.0), 0, 1)
        gap = verts.take(vi, axis=0) - (a + f[:, None] * d)
        close = np.einsum("ij,ij->i", gap, gap) <= near * near
        si, vi = si[close], vi[close]
        order = np.lexsort((si, vi))
        si, vi = si[order], vi[order]
    if vi.size == 0:  # no line moved: the soup of the lines as they are
        return replace(built, loop_pairs=(ci, cj))
    out = list(polylines)
    hit_line = built.line[si]
    for k in unique(hit_line):
        pts = polylines[k]
        tangent = np.gradient(pts, axis=0)
        tangent /= np.maximum(row_norms(tangent), 1e-300)[:, None]
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        v = verts[vi[np.flatnonzero(hit_line == k)[0]]]
        j = int(np.argmin(row_norms(pts - v)))
        step = _NUDGE * rod
        probe = pts[j] + step * normal[j]
        outward = -1.0 if shapely.contains_xy(polygon, probe[0], probe[1]) else 1.0
        best = None
        for sign in (outward, -outward):
            moved = pts + sign * step * normal
            count = segment_crossings(moved[:-1], moved[1:], b0, b1)[0].size
            if best is None or count < best[0]:
                best = (count, moved)
        out[k] = best[1]
    return _Lines.build(tuple(out), _grown_box(verts, rod))


def _grown_box(points: np.ndarray, rod: float) -> tuple[float, float, float, float]:
    """The bounding box of ``points (k, 2)`` grown by ``rod`` on every side."""
    lo, hi = column_min(points) - rod, column_max(points) + rod
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _trim(families: list[_Lines], loops: list[_Loop], polygon: Any, flattening: Any,
          rod: float) -> list[_Crossings]:
    """Intersect every line of each family with every loop (Fig 17) and refine the points on
    the uv loops (the crossings of both families refined together, one flattening call per
    step of the bisection).

    A tangency (the line only touches a loop) gives two crossings at the same point under the
    half-open rule of :func:`gridkit.guides.segment_crossings`; such pairs are dropped, so a
    tangency is not a crossing. Lines start and end outside the region, so along each line
    the crossings alternate entering / leaving the trimmed domain (outside the outer loop or
    inside a hole is outside): pieces between crossing ``2p`` and ``2p + 1`` are kept.
    """
    b0 = np.concatenate([lp.flat[:-1] for lp in loops])
    b1 = np.concatenate([lp.flat[1:] for lp in loops])
    bloop = np.concatenate([np.full(lp.flat.shape[0] - 1, i, np.int64)
                            for i, lp in enumerate(loops)])
    bseg = np.concatenate([np.arange(lp.flat.shape[0] - 1) for lp in loops])
    found = [_line_crossings(lines, b0, b1, bloop, bseg, polygon, rod) for lines in families]
    # boundary points on the uv loop curves: bisection on the loop parameter between the two
    # samples of the crossed chord, for the crossing of F(t) = to_flat(loop(t)) with the line
    # (every loop's crossings of every family at once: one flattening call per step)
    loop = np.concatenate([f[1] for f in found])
    j = np.concatenate([f[2] for f in found])
    fb = np.concatenate([f[3] for f in found])
    p0 = np.concatenate([f[4] for f in found]).reshape(-1, 2)
    d = np.concatenate([f[5] for f in found]).reshape(-1, 2)
    per_loop = [(li, lp, np.flatnonzero(loop == li)) for li, lp in enumerate(loops)]
    per_loop = [(li, lp, sel) for li, lp, sel in per_loop if sel.size]
    lo, hi = np.empty(loop.size), np.empty(loop.size)
    for _, lp, sel in per_loop:
        lo[sel], hi[sel] = lp.t[j[sel]], lp.t[j[sel] + 1]
    t_lin = lo + fb * (hi - lo)

    def flat_at(tt: np.ndarray) -> np.ndarray:
        uv = np.empty((tt.size, 2))
        for _, lp, sel in per_loop:
            uv[sel] = lp.curve.evaluate(tt[sel])
        return np.asarray(flattening.to_flat(uv), float)

    def side(tt: np.ndarray) -> np.ndarray:
        q = flat_at(tt) - p0
        return d[:, 0] * q[:, 1] - d[:, 1] * q[:, 0]

    t, flat = t_lin, np.empty((0, 2))
    if loop.size:
        glo, ghi = side(lo), side(hi)
        ok = glo * ghi < 0
        t = np.where(ok, _bracketed_roots(side, lo, hi, glo, ghi), t_lin)
        for _, lp, sel in per_loop:                           # a closing point is t0
            t[sel] = np.where(t[sel] >= lp.t[-1], lp.t[0], t[sel])
        flat = flat_at(t)
    out = []
    at = 0
    for lines, (line, fam_loop, _, _, _, _, s_, rank, first) in zip(families, found,
                                                                   strict=True):
        c = line.size
        keys = lines.base[line] + s_
        out.append(_Crossings(line=line, s=s_, loop=fam_loop, t=t[at:at + c],
                              flat=flat[at:at + c] if loop.size else np.empty((0, 2)),
                              is_end=rank % 2 == 1, keys=keys, first=first))
        at += c
    return out


#: the loop-crossing roots of :func:`_trim` are found to this fraction of their bracket (a
#: loop chord's parameter span), as 40 halvings would
_ROOT_FRACTION = 2.0 ** -40
#: at most this many steps of :func:`_bracketed_roots` (each halving the bracket at worst)
_ROOT_STEPS = 60


def _bracketed_roots(f: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                     f_lo: np.ndarray, f_hi: np.ndarray) -> np.ndarray:
    """Roots of ``f`` (vectorised: one call for all) in the brackets ``[lo, hi]`` (``(k,)``
    each, ``f_lo``, ``f_hi`` the values at their ends; where they have the same sign there
    is no bracket, and the middle is returned), by the Illinois variant of false position:
    the secant point of the bracket each step, the end with its sign moved there, and the
    other end's value halved when one end has moved twice in a row (so both ends close in:
    superlinear, never slower than about one halving a step). A root is kept once its
    bracket or its last step is under :data:`_ROOT_FRACTION` of the first bracket, its value
    is 0, or the secant point falls on an end (whose value is then nil to rounding: that
    end). Measured on British Museum case 1's loops: 7 calls of ``f`` where 40 halvings
    took 40, the crossings within 7e-14 (loop parameter and flat metres) of theirs."""
    lo, hi, f_lo, f_hi = lo.copy(), hi.copy(), f_lo.copy(), f_hi.copy()
    tol = _ROOT_FRACTION * np.abs(hi - lo)
    root = 0.5 * (lo + hi)
    active = f_lo * f_hi < 0  # a bracket
    moved = np.zeros(lo.size, np.int8)  # the end moved last: -1 low, +1 high
    for count in range(_ROOT_STEPS):
        if not active.any():
            break
        span = f_hi - f_lo
        x = np.where(span != 0, lo - f_lo * (hi - lo) / np.where(span != 0, span, 1.0),
                     0.5 * (lo + hi))
        inside = (x > np.minimum(lo, hi)) & (x < np.maximum(lo, hi))
        # a secant point on an end (not strictly inside): that end's value is nil to rounding
        # next to the other's, so it is the root
        ends = active & ~inside
        root = np.where(ends, np.where(np.abs(f_lo) <= np.abs(f_hi), lo, hi), root)
        active &= inside
        x = np.where(inside, x, 0.5 * (lo + hi))
        fx = f(x)
        low = np.sign(fx) == np.sign(f_lo)                   # x replaces the low end
        step = np.abs(x - root) if count else np.full(lo.size, np.inf)  # (root: an iterate)
        root = np.where(active, x, root)
        f_hi = np.where(active & low & (moved == -1), 0.5 * f_hi, f_hi)
        f_lo = np.where(active & ~low & (moved == 1), 0.5 * f_lo, f_lo)
        lo, f_lo = np.where(active & low, x, lo), np.where(active & low, fx, f_lo)
        hi, f_hi = np.where(active & ~low, x, hi), np.where(active & ~low, fx, f_hi)
        moved = np.where(active, np.where(low, -1, 1), moved).astype(np.int8)
        active &= ~((np.abs(hi - lo) <= tol) | (step <= tol) | (fx == 0))
    return root


def _line_crossings(lines: _Lines, b0: np.ndarray, b1: np.ndarray, bloop: np.ndarray,
                    bseg: np.ndarray, polygon: Any, rod: float) -> tuple[np.ndarray, ...]:
    """The crossings of one family's lines with the loops' chords (:func:`_trim`), sorted
    along each line, tangencies dropped: ``(line, loop, chord, fraction along the chord,
    the crossed line segment's start and direction, arc length along the line, rank along
    the line, each line's first crossing)``."""
    import shapely

    if lines.loop_pairs is not None:  # the candidates _clear_loops found (a superset)
        ia, ib, _, fa, fb = _crossings_of(lines.a0, lines.a1, b0, b1, *lines.loop_pairs,
                                          mirror=False)
    else:
        ia, ib, _, fa, fb = segment_crossings(lines.a0, lines.a1, b0, b1)
    line = lines.line[ia]
    s = lines.s0[ia] + fa * lines.seg_len[ia]
    order = np.lexsort((s, line))
    ia, ib, fa, fb, line, s = ia[order], ib[order], fa[order], fb[order], line[order], s[order]
    loop = bloop[ib]

    # tangencies: two crossings of the same loop at the same place along the line
    same = ((line[1:] == line[:-1]) & (loop[1:] == loop[:-1])
            & (s[1:] - s[:-1] <= 1e-9 * rod))
    drop = np.zeros(line.size, bool)
    for k in np.flatnonzero(same):
        if not drop[k]:
            drop[k] = drop[k + 1] = True
    keep = ~drop
    ia, ib, fa, fb, line, s, loop = (x[keep] for x in (ia, ib, fa, fb, line, s, loop))

    n_lines = len(lines.points)
    counts = np.bincount(line, minlength=n_lines)
    odd = np.flatnonzero(counts % 2)
    if odd.size:
        # a numerically ambiguous line (should not happen after _clear_loops): keep only the
        # crossings where containment of the neighbouring intervals' midpoints changes
        keep = np.ones(line.size, bool)
        for k in odd:
            sel = np.flatnonzero(line == k)
            mids = 0.5 * (s[sel][1:] + s[sel][:-1])
            pts = lines.point_at(np.full(mids.size, k), mids)
            state = np.concatenate([[False], shapely.contains_xy(polygon, *pts.T), [False]])
            keep[sel] = state[1:] != state[:-1]
        ia, ib, fa, fb, line, s, loop = (x[keep] for x in (ia, ib, fa, fb, line, s, loop))
        counts = np.bincount(line, minlength=n_lines)
    first = np.concatenate([[0], np.cumsum(counts)])
    rank = np.arange(line.size) - first[line]

    return line, loop, bseg[ib], fb, lines.a0[ia], lines.a1[ia] - lines.a0[ia], s, rank, first


def _kept_segments(lines: _Lines, cr: _Crossings) -> np.ndarray:
    """Indices of segments that overlap a kept piece of their line."""
    c0 = cr.count_before(lines, lines.line, lines.s0)
    c1 = cr.count_before(lines, lines.line, lines.s0 + lines.seg_len)
    return np.flatnonzero((c0 % 2 == 1) | (c1 != c0))


# ----------------------------------------------------------------------------------------
# node and edge bookkeeping
# ----------------------------------------------------------------------------------------
class _Builder:
    """Accumulates nodes (flat position, role, loop, t) and edges (pairs, role, line)."""

    def __init__(self) -> None:
        self.flat: list[np.ndarray] = []
        self.role: list[np.ndarray] = []
        self.loop: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.n = 0
        self.edges: list[np.ndarray] = []
        self.erole: list[np.ndarray] = []
        self.eline: list[np.ndarray] = []

    def add_nodes(self, flat: np.ndarray, role: int, loop: np.ndarray | int = -1,
                  t: np.ndarray | float = np.nan) -> np.ndarray:
        k = flat.shape[0]
        self.flat.append(np.asarray(flat, float).reshape(k, 2))
        self.role.append(np.full(k, role, np.int8))
        self.loop.append(np.broadcast_to(np.asarray(loop, np.int64), (k,)).copy())
        self.t.append(np.broadcast_to(np.asarray(t, float), (k,)).copy())
        ids = np.arange(self.n, self.n + k)
        self.n += k
        return ids

    def add_edges(self, pairs: np.ndarray, role: int, line: np.ndarray | int) -> None:
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        self.edges.append(pairs)
        self.erole.append(np.full(pairs.shape[0], role, np.int8))
        self.eline.append(np.broadcast_to(np.asarray(line, np.int64), (pairs.shape[0],)).copy())

    def arrays(self) -> tuple[np.ndarray, ...]:
        def cat(parts: list[np.ndarray], shape: tuple[int, ...], dtype: Any) -> np.ndarray:
            return np.concatenate(parts) if parts else np.zeros(shape, dtype)
        return (cat(self.flat, (0, 2), float), cat(self.role, (0,), np.int8),
                cat(self.loop, (0,), np.int64), cat(self.t, (0,), float),
                cat(self.edges, (0, 2), np.int64), cat(self.erole, (0,), np.int8),
                cat(self.eline, (0,), np.int64))


def _line_edges(builder: _Builder, line: np.ndarray, s: np.ndarray, node: np.ndarray,
                is_end: np.ndarray, role: int) -> None:
    """Members along each line between consecutive nodes of the same piece."""
    order = np.lexsort((s, line))
    line, node, is_end = line[order], node[order], is_end[order]
    link = (line[1:] == line[:-1]) & ~is_end[:-1] & (node[1:] != node[:-1])
    pairs = np.stack([node[:-1][link], node[1:][link]], axis=1)
    builder.add_edges(pairs, role, line[:-1][link])


def _boundary_nodes(builder: _Builder, cr: _Crossings) -> np.ndarray:
    return builder.add_nodes(cr.flat, NODE_BOUNDARY, cr.loop, cr.t)


def _frame_loops(builder: _Builder, loops: list[_Loop], flattening: Any, rod: float) -> None:
    """Corners, gap-filling boundary nodes, and boundary members along every loop.

    Each loop gets NODE_CORNER nodes at its sharp corners; a gap between consecutive boundary
    nodes longer than ``_GAP_FACTOR * l`` (flat arc length) is divided equally into pieces
    near ``l``; every loop has at least three nodes. Boundary members join consecutive nodes
    along the loop, all the way round.
    """
    flat, role, loop, t, *_ = builder.arrays()
    for li, lp in enumerate(loops):
        corners = _corner_params(lp, flattening)
        if corners.size:
            builder.add_nodes(lp.flat_at(flattening, corners), NODE_CORNER, li, corners)
    flat, role, loop, t, *_ = builder.arrays()
    for li, lp in enumerate(loops):
        ids = np.flatnonzero(loop == li)
        total = float(lp.arc[-1])
        pos = np.interp(t[ids], lp.t, lp.arc)
        order = np.argsort(pos, kind="stable")
        ids, pos = ids[order], pos[order]
        if ids.size == 0:
            count = max(3, int(round(total / rod)))
            new_pos = np.arange(count) * (total / count)
        else:
            gaps = np.diff(np.concatenate([pos, [pos[0] + total]]))
            pieces = np.where(gaps > _GAP_FACTOR * rod, np.maximum(np.rint(gaps / rod), 1), 1)
            pieces = pieces.astype(np.int64)
            while ids.size + int(np.sum(pieces - 1)) < 3:
                pieces[int(np.argmax(gaps / pieces))] += 1
            reps = pieces - 1
            start = np.repeat(pos, reps)
            step = np.repeat(gaps / pieces, reps)
            k = np.concatenate([np.arange(1, r + 1) for r in reps]) if reps.sum() else \
                np.zeros(0)
            new_pos = np.mod(start + k * step, total)
        if new_pos.size:
            new_t = np.interp(new_pos, lp.arc, lp.t)
            new_t = np.where(new_t >= lp.t[-1], lp.t[0], new_t)
            builder.add_nodes(lp.flat_at(flattening, new_t), NODE_BOUNDARY, li, new_t)
    flat, role, loop, t, *_ = builder.arrays()
    for li, lp in enumerate(loops):
        ids = np.flatnonzero(loop == li)
        pos = np.interp(t[ids], lp.t, lp.arc)
        ids = ids[np.argsort(pos, kind="stable")]
        pairs = np.stack([ids, np.roll(ids, -1)], axis=1)
        builder.add_edges(pairs[pairs[:, 0] != pairs[:, 1]], EDGE_BOUNDARY, li)


# ----------------------------------------------------------------------------------------
# the two patterns
# ----------------------------------------------------------------------------------------
def _quad_pattern(builder: _Builder, fams: list[_Lines], crs: list[_Crossings]) -> None:
    """Nodes at the crossings of family a with family b inside the domain (Fig 18)."""
    la, lb = fams
    ca, cb = crs
    bnd = [_boundary_nodes(builder, c) for c in crs]
    ka, kb = _kept_segments(la, ca), _kept_segments(lb, cb)
    ia, ib, pts, fa, fb = segment_crossings(la.a0[ka], la.a1[ka], lb.a0[kb], lb.a1[kb])
    ia, ib = ka[ia], kb[ib]
    line_a, line_b = la.line[ia], lb.line[ib]
    sa = la.s0[ia] + fa * la.seg_len[ia]
    sb = lb.s0[ib] + fb * lb.seg_len[ib]
    ok = ca.inside(la, line_a, sa) & cb.inside(lb, line_b, sb)
    nodes = builder.add_nodes(pts[ok], NODE_INTERIOR)
    for role, cr, ids, line, s in ((EDGE_A, ca, bnd[0], line_a[ok], sa[ok]),
                                   (EDGE_B, cb, bnd[1], line_b[ok], sb[ok])):
        _line_edges(builder,
                    np.concatenate([cr.line, line]), np.concatenate([cr.s, s]),
                    np.concatenate([ids, nodes]),
                    np.concatenate([cr.is_end, np.zeros(nodes.size, bool)]), role)


def _single_pattern(builder: _Builder, lines: _Lines, cr: _Crossings,
                    loops: list[_Loop], polygon: Any, rod: float) -> dict | None:
    """One family: each trimmed piece divided equally into round(length / l) members, and
    each dividing point joined to the nearest dividing point of each neighbouring line.

    Joins ("rungs") longer than 2 l, leaving the domain or crossing a loop are dropped, and
    of two rungs between the same pair of lines that would cross, the longer is dropped.
    Rungs are EDGE_B members; rungs that continue each other through a node (exactly one rung
    to each neighbouring line there) share a chain index in ``edge_lines``.
    """
    import shapely
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    bnd = _boundary_nodes(builder, cr)
    starts = np.flatnonzero(~cr.is_end)
    s_a, s_b = cr.s[starts], cr.s[starts + 1]
    piece_line = cr.line[starts]
    count = np.maximum(np.rint((s_b - s_a) / rod), 1).astype(np.int64)
    reps = count - 1
    j = np.concatenate([np.arange(1, r + 1) for r in reps]) if reps.sum() else np.zeros(0)
    s_div = np.repeat(s_a, reps) + j * np.repeat((s_b - s_a) / count, reps)
    line_div = np.repeat(piece_line, reps)
    div = builder.add_nodes(lines.point_at(line_div, s_div), NODE_INTERIOR)
    all_line = np.concatenate([cr.line, line_div])
    all_s = np.concatenate([cr.s, s_div])
    all_node = np.concatenate([bnd, div])
    _line_edges(builder, all_line, all_s, all_node,
                np.concatenate([cr.is_end, np.zeros(div.size, bool)]), EDGE_A)
    if all_node.size == 0:
        return None

    flat = np.concatenate(builder.flat)
    pts = flat[all_node]
    # rank of each node along its line (for the non-crossing rule)
    order = np.lexsort((all_s, all_line))
    rank = np.empty(order.size, np.int64)
    rank[order] = np.arange(order.size)
    big = 10.0 * (float(np.max(column_max(pts) - column_min(pts))) + rod) * 4.0
    tree = cKDTree(np.column_stack([pts, all_line * big]))
    pairs = []
    for step in (1, -1):
        q = np.column_stack([pts, (all_line + step) * big])
        dist, idx = tree.query(q)
        ok = (dist < 0.5 * big) & (all_line[np.minimum(idx, all_line.size - 1)]
                                    == all_line + step)
        a = np.flatnonzero(ok)
        pairs.append(np.stack([a, idx[a]], axis=1))
    cand = np.concatenate(pairs)
    # orient lower line first, dedupe
    swap = all_line[cand[:, 0]] > all_line[cand[:, 1]]
    cand[swap] = cand[swap][:, ::-1]
    cand = np.unique(cand, axis=0)
    p, q = pts[cand[:, 0]], pts[cand[:, 1]]
    length = row_norms(q - p)
    ok = (length <= 2.0 * rod) & (length > 0)
    # two boundary nodes of one loop are joined by boundary members along the loop already;
    # a rung between them would run along (or cut across) the boundary
    node_loop = np.concatenate([cr.loop, np.full(div.size, -1)])
    la, lb = node_loop[cand[:, 0]], node_loop[cand[:, 1]]
    ok &= ~((la >= 0) & (la == lb))
    ok &= shapely.contains_xy(polygon, *(0.5 * (p + q)).T)
    cand, p, q, length = cand[ok], p[ok], q[ok], length[ok]
    # no rung may cross a loop (away from its own ends)
    b0 = np.concatenate([lp.flat[:-1] for lp in loops])
    b1 = np.concatenate([lp.flat[1:] for lp in loops])
    ia, _, _, fa, _ = segment_crossings(p, q, b0, b1)
    margin = 1e-3 * rod / np.maximum(length[ia], 1e-300)
    bad = unique(ia[(fa > margin) & (fa < 1 - margin)])
    keep = np.ones(cand.shape[0], bool)
    keep[bad] = False
    cand, length = cand[keep], length[keep]
    # non-crossing between the same pair of lines: greedy by length
    lower = all_line[cand[:, 0]]
    accepted = np.zeros(cand.shape[0], bool)
    for pair_line in unique(lower):
        sel = np.flatnonzero(lower == pair_line)
        sel = sel[np.argsort(length[sel], kind="stable")]
        ri, rj = rank[cand[sel, 0]], rank[cand[sel, 1]]
        acc_i: list[int] = []
        acc_j: list[int] = []
        for k in range(sel.size):
            if acc_i:
                ai, aj = np.array(acc_i), np.array(acc_j)
                if np.any((ai - ri[k]) * (aj - rj[k]) < 0):
                    continue
            acc_i.append(int(ri[k]))
            acc_j.append(int(rj[k]))
            accepted[sel[k]] = True
    cand = cand[accepted]
    n_all = all_node.size
    context = {"node": all_node, "line": all_line, "s": all_s,
               "is_div": np.concatenate([np.zeros(bnd.size, bool), np.ones(div.size, bool)]),
               "up": np.bincount(cand[:, 0], minlength=n_all) if cand.size else np.zeros(n_all),
               "down": np.bincount(cand[:, 1], minlength=n_all) if cand.size
               else np.zeros(n_all), "label_up": np.full(n_all, -1),
               "label_down": np.full(n_all, -1), "n_labels": 0}
    if cand.shape[0] == 0:
        return context
    # chains: rungs continuing through a node with exactly one rung up and one rung down
    n_all = all_node.size
    up = np.bincount(cand[:, 0], minlength=n_all)       # rungs going to the next line
    down = np.bincount(cand[:, 1], minlength=n_all)     # rungs coming from the previous line
    through = (up == 1) & (down == 1)
    r_up = np.full(n_all, -1)
    r_down = np.full(n_all, -1)
    r_up[cand[:, 0]] = np.arange(cand.shape[0])
    r_down[cand[:, 1]] = np.arange(cand.shape[0])
    v = np.flatnonzero(through)
    graph = coo_matrix((np.ones(v.size), (r_down[v], r_up[v])),
                       shape=(cand.shape[0], cand.shape[0]))
    n_labels, label = connected_components(graph, directed=False)
    builder.add_edges(all_node[cand], EDGE_B, label)
    context["label_up"][cand[:, 0]] = label
    context["label_down"][cand[:, 1]] = label
    context["n_labels"] = int(n_labels)
    return context


def _proper_crossings(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray
                      ) -> np.ndarray:
    """(k, j) bool: segment p[k]-q[k] properly crosses a[j]-b[j] (strict signs)."""
    def orient(o: np.ndarray, d: np.ndarray, x: np.ndarray) -> np.ndarray:
        return (d[..., 0] * (x[..., 1] - o[..., 1]) - d[..., 1] * (x[..., 0] - o[..., 0]))

    P, Q = p[:, None, :], q[:, None, :]
    A, B = a[None, :, :], b[None, :, :]
    s1, s2 = orient(P, Q - P, A), orient(P, Q - P, B)
    s3, s4 = orient(A, B - A, P), orient(A, B - A, Q)
    return (s1 * s2 < 0) & (s3 * s4 < 0)


def _boundary_rungs(builder: _Builder, ctx: dict | None, lines: _Lines, loops: list[_Loop],
                    polygon: Any, rod: float) -> None:
    """Single-family pattern: join dividing points that have no neighbouring line on one
    side (the strip between the outermost line and a boundary) to the nearest boundary node
    in front of them on that side, so no face spans a whole strip.

    A join is kept when it is at most 1.6 l long, points to that side (its direction within
    about 70 deg of the line normal), stays inside the domain and crosses no member, loop or
    other join. It continues the rung chain on the point's other side, if there is one.
    """
    import shapely
    from scipy.spatial import cKDTree

    if ctx is None:
        return
    flat, role, *_ = builder.arrays()[:2]
    edges = np.concatenate(builder.edges) if builder.edges else np.zeros((0, 2), np.int64)
    boundary = np.flatnonzero(role != NODE_INTERIOR)
    if boundary.size == 0:
        return
    node, line, s_pos, is_div = ctx["node"], ctx["line"], ctx["s"], ctx["is_div"]
    h = 1e-3 * rod
    tangent = lines.point_at(line, s_pos + h) - lines.point_at(line, np.maximum(s_pos - h, 0))
    tangent /= np.maximum(row_norms(tangent), 1e-300)[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    todo_p, todo_side, todo_label = [], [], []
    for side, missing, count, other in ((1.0, ctx["up"] == 0, ctx["down"], ctx["label_down"]),
                                        (-1.0, ctx["down"] == 0, ctx["up"], ctx["label_up"])):
        sel = np.flatnonzero(is_div & missing)
        todo_p.append(sel)
        todo_side.append(np.full(sel.size, side))
        todo_label.append(np.where(count[sel] == 1, other[sel], -1))
    who = np.concatenate(todo_p)
    if who.size == 0:
        return
    side = np.concatenate(todo_side)
    other_label = np.concatenate(todo_label)
    tree = cKDTree(flat[boundary])
    k = min(8, boundary.size)
    dist, idx = tree.query(flat[node[who]], k=k)
    dist, idx = dist.reshape(who.size, k), idx.reshape(who.size, k)
    p = flat[node[who]][:, None, :]
    q = flat[boundary[idx]]
    d = q - p
    front = np.einsum("kjd,kd->kj", d, side[:, None] * normal[who]) >= 0.35 * dist
    ok = front & (dist <= 1.6 * rod) & (dist > 0)
    rows, cols = np.nonzero(ok)
    if rows.size == 0:
        return
    pp, qq = p[rows, 0], q[rows, cols]
    inside = shapely.contains_xy(polygon, *(0.5 * (pp + qq)).T)
    b0 = np.concatenate([lp.flat[:-1] for lp in loops])
    b1 = np.concatenate([lp.flat[1:] for lp in loops])
    ia, _, _, fa, _ = segment_crossings(pp, qq, b0, b1)
    length = row_norms(qq - pp)
    margin = 1e-3 * rod / np.maximum(length[ia], 1e-300)
    inside[unique(ia[(fa > margin) & (fa < 1 - margin)])] = False
    if edges.size:
        ia, _, _, fa, _ = segment_crossings(pp, qq, flat[edges[:, 0]], flat[edges[:, 1]])
        margin = 1e-6 * rod / np.maximum(length[ia], 1e-300)
        inside[unique(ia[(fa > margin) & (fa < 1 - margin)])] = False
    rows, cols, length = rows[inside], cols[inside], length[inside]
    if rows.size == 0:
        return
    # the shortest valid join per point, then greedily without crossings
    order = np.lexsort((length, rows))
    rows, cols, length = rows[order], cols[order], length[order]
    first = np.concatenate([[True], rows[1:] != rows[:-1]])
    rows, cols, length = rows[first], cols[first], length[first]
    order = np.argsort(length, kind="stable")
    acc_p: list[np.ndarray] = []
    acc_q: list[np.ndarray] = []
    pairs, labels = [], []
    next_label = ctx["n_labels"]
    for r in order:
        a, b = flat[node[who[rows[r]]]], flat[boundary[idx[rows[r], cols[r]]]]
        if acc_p and _proper_crossings(a[None], b[None], np.array(acc_p), np.array(acc_q)).any():
            continue
        acc_p.append(a)
        acc_q.append(b)
        pairs.append((node[who[rows[r]]], boundary[idx[rows[r], cols[r]]]))
        lab = other_label[rows[r]]
        if lab < 0:
            lab, next_label = next_label, next_label + 1
        labels.append(lab)
    if pairs:
        builder.add_edges(np.array(pairs), EDGE_B, np.array(labels))


# ----------------------------------------------------------------------------------------
# merging short rods, faces
# ----------------------------------------------------------------------------------------
_ROLE_PREFERENCE = np.array([1, 2, 0, 3])   # on duplicates keep boundary, then a, then b


def _dedupe_edges(edges: np.ndarray, erole: np.ndarray, eline: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    keep = edges[:, 0] != edges[:, 1]
    edges, erole, eline = edges[keep], erole[keep], eline[keep]
    if edges.shape[0] == 0:
        return edges, erole, eline
    low = np.minimum(edges[:, 0], edges[:, 1])
    high = np.maximum(edges[:, 0], edges[:, 1])
    order = np.lexsort((_ROLE_PREFERENCE[erole], high, low))
    low, high = low[order], high[order]
    first = np.concatenate([[True], (low[1:] != low[:-1]) | (high[1:] != high[:-1])])
    sel = np.sort(order[first])
    return edges[sel], erole[sel], eline[sel]


def _circular_mid(ta: float, tb: float, t0: float, period: float) -> float:
    d = (tb - ta) % period
    if d > 0.5 * period:
        d -= period
    return t0 + (ta + 0.5 * d - t0) % period


class _State:
    """Nodes with flat, uv and xyz positions, and edges, during merging."""

    def __init__(self, builder: _Builder, loops: list[_Loop], flattening: Any,
                 surface: Any) -> None:
        (self.flat, self.role, self.loop, self.t, edges, erole, eline) = builder.arrays()
        self.loops, self.flattening, self.surface = loops, flattening, surface
        self.edges, self.erole, self.eline = _dedupe_edges(edges, erole, eline)
        self.uv = np.empty_like(self.flat)
        self.alive = np.ones(self.flat.shape[0], bool)
        self._place(np.arange(self.flat.shape[0]))

    def _place(self, ids: np.ndarray) -> None:
        """uv and xyz of nodes ``ids``: boundary uv = loop(t), interior uv = to_uv(flat)."""
        if ids.size == 0:
            return
        interior = ids[self.role[ids] == NODE_INTERIOR]
        if interior.size:
            uv = np.asarray(self.flattening.to_uv(self.flat[interior]), float)
            if not np.all(np.isfinite(uv)):
                raise GenerateError("a grid node fell outside the flattened lattice (to_uv "
                                    "gave NaN); the flattening must cover the trimmed domain")
            self.uv[interior] = uv
        for li, lp in enumerate(self.loops):
            sel = ids[(self.role[ids] != NODE_INTERIOR) & (self.loop[ids] == li)]
            if sel.size:
                self.uv[sel] = lp.curve.evaluate(self.t[sel])
                self.flat[sel] = lp.flat_at(self.flattening, self.t[sel])
        if not hasattr(self, "xyz"):
            self.xyz = np.empty((self.flat.shape[0], 3))
        self.xyz[ids] = self.surface.evaluate(self.uv[ids])

    def merge_short(self, min_length: float) -> None:
        """Merge nodes closer than ``min_length`` (3D): the ends of short members, and nodes
        that lie that close without a member between them (a dividing point on a boundary
        node, say).

        Each pass merges a matching of close pairs, closest first: an interior node merges
        into a boundary node (which stays on its loop), a boundary node into a corner, two
        boundary nodes of one loop into one at the mid parameter, two interior nodes into
        their flat midpoint. Nodes on different loops are never merged, two corners only
        along a short side of their loop (the sharper stays: a pole's or a cone apex's
        collapsed side becomes one node), and
        a loop keeps at least three nodes: when two nodes of a loop with only three merge,
        the merged-away node stays on the loop free of lines (they go to the merged node)
        and the loop's nodes free of lines are spread equally along the gaps between its
        line ends and corners (:meth:`_spread_free_nodes`), provided every member of the
        loop is then at least ``min_length`` long; otherwise (a loop too small for that) the
        pair is left as it is.
        """
        if min_length <= 0:
            return
        from scipy.spatial import cKDTree

        for _ in range(10):
            if self.edges.shape[0] == 0:
                return
            alive = np.flatnonzero(self.alive)
            near = cKDTree(self.xyz[alive]).query_pairs(min_length, output_type="ndarray")
            e = np.concatenate([self.edges, alive[near].reshape(-1, 2)])
            # two nodes of one loop merge only along a boundary member (consecutive on the
            # loop), never across the loop's inside
            along = np.concatenate([self.erole == EDGE_BOUNDARY, np.zeros(near.shape[0], bool)])
            length = row_norms(self.xyz[e[:, 0]] - self.xyz[e[:, 1]])
            short = np.flatnonzero(length < min_length)
            if short.size == 0:
                return
            short = short[np.lexsort((short, length[short]))]
            target = np.arange(self.flat.shape[0])
            used = np.zeros(self.flat.shape[0], bool)
            on_loop = self.alive & (self.role != NODE_INTERIOR)
            per_loop = np.bincount(self.loop[on_loop], minlength=len(self.loops))
            moved: list[int] = []
            reframe: set[int] = set()
            for k in short:
                i, j = int(e[k, 0]), int(e[k, 1])
                if used[i] or used[j]:
                    continue
                ri, rj = int(self.role[i]), int(self.role[j])
                if ri == NODE_CORNER and rj == NODE_CORNER:
                    # two corners of one loop along a short side: the sharper one stays
                    li = int(self.loop[i])
                    if li != int(self.loop[j]) or li in reframe or not along[k] \
                            or per_loop[li] <= 3:
                        continue
                    turn = _turning(self.loops[li], self.flattening, self.t[[i, j]])
                    keep, drop = (i, j) if turn[0] >= turn[1] else (j, i)
                    per_loop[li] -= 1
                    target[drop] = keep
                    used[i] = used[j] = True
                    self.alive[drop] = False
                    continue
                if ri != NODE_INTERIOR and rj != NODE_INTERIOR:
                    li = int(self.loop[i])
                    if li != int(self.loop[j]) or li in reframe or not along[k]:
                        continue
                    lp = self.loops[li]
                    if ri == NODE_CORNER or rj == NODE_CORNER:
                        keep, drop = (i, j) if ri == NODE_CORNER else (j, i)
                        t_keep = float(self.t[keep])
                    else:
                        keep, drop = i, j
                        t_keep = _circular_mid(self.t[i], self.t[j], lp.t[0], lp.period)
                    if per_loop[li] <= 3:
                        # a loop keeps three nodes: the dropped one, its lines moved to
                        # ``keep``, stays as a node free of lines, and the loop's free nodes
                        # are spread along it, if that frames the loop with members no
                        # shorter than min_length
                        target[drop] = keep
                        plan = self._spread_free_nodes(li, keep, t_keep, target, min_length)
                        if plan is None:
                            target[drop] = drop
                            continue
                        reframe.add(li)
                        used[i] = used[j] = True
                        for node, value in plan.items():
                            self.t[node] = value
                            moved.append(node)
                        continue
                    per_loop[li] -= 1
                    if t_keep != self.t[keep]:
                        self.t[keep] = t_keep
                        moved.append(keep)
                elif ri == NODE_INTERIOR and rj == NODE_INTERIOR:
                    keep, drop = i, j
                    self.flat[keep] = 0.5 * (self.flat[i] + self.flat[j])
                    moved.append(keep)
                else:
                    keep, drop = (j, i) if ri == NODE_INTERIOR else (i, j)
                target[drop] = keep
                used[i] = used[j] = True
                self.alive[drop] = False
            if not used.any():
                return
            self._place(np.array(moved, np.int64))
            self.edges, self.erole, self.eline = _dedupe_edges(target[self.edges], self.erole,
                                                               self.eline)
            for li in sorted(reframe):
                self._reframe(li)

    def _loop_ring(self, li: int, t_of: dict[int, float] | None = None,
                   skip: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Alive nodes of loop ``li`` in order along it: ``(ids, t, arc position)``.

        ``t_of`` overrides the parameter of some nodes, ``skip`` leaves one node out.
        """
        lp = self.loops[li]
        ids = np.flatnonzero(self.alive & (self.role != NODE_INTERIOR) & (self.loop == li))
        ids = ids[ids != skip]
        t = self.t[ids].copy()
        for node, value in (t_of or {}).items():
            t[ids == node] = value
        pos = np.interp(t, lp.t, lp.arc)
        order = np.argsort(pos, kind="stable")
        return ids[order], t[order], pos[order]

    def _spread_free_nodes(self, li: int, keep: int, t_keep: float, target: np.ndarray,
                           min_length: float) -> dict[int, float] | None:
        """New loop parameters for a loop of few nodes after one of them merged into ``keep``.

        Nodes that end a line (after ``target``), corners and ``keep`` (at ``t_keep``) stay;
        the loop's other nodes (free of lines, the merged-away node among them) are spread
        along the gaps between those: each goes to the gap whose pieces are longest, and the
        nodes of a gap divide it equally (flat arc length). The plan (node -> t, ``keep``
        included) is returned if every member of the loop framed that way is at least
        ``min_length`` long (3D chord), else None: the loop is too small (circumference under
        about ``3 * min_length``), or its line ends too close together, to be framed by
        members that long.
        """
        lp = self.loops[li]
        ids = np.flatnonzero(self.alive & (self.role != NODE_INTERIOR) & (self.loop == li))
        lines = target[self.edges[self.erole != EDGE_BOUNDARY]]
        ends = np.zeros(self.flat.shape[0], bool)
        ends[lines[lines[:, 0] != lines[:, 1]].ravel()] = True
        t = np.where(ids == keep, t_keep, self.t[ids])
        fixed = ends[ids] | (self.role[ids] == NODE_CORNER) | (ids == keep)
        free = ids[~fixed]
        anchor_t = t[fixed]
        total = float(lp.arc[-1])
        pos = np.sort(np.interp(anchor_t, lp.t, lp.arc))
        gaps = np.diff(np.concatenate([pos, [pos[0] + total]]))
        pieces = np.ones(gaps.size, np.int64)
        for _ in range(free.size):
            pieces[int(np.argmax(gaps / pieces))] += 1
        reps = pieces - 1
        k = np.concatenate([np.arange(1, r + 1) for r in reps]) if reps.sum() else np.zeros(0)
        new_pos = np.mod(np.repeat(pos, reps) + k * np.repeat(gaps / pieces, reps), total)
        new_t = np.interp(new_pos, lp.arc, lp.t)
        new_t = np.where(new_t >= lp.t[-1], lp.t[0], new_t)
        ring = np.concatenate([anchor_t, new_t])
        ring = ring[np.argsort(np.interp(ring, lp.t, lp.arc), kind="stable")]
        xyz = np.asarray(self.surface.evaluate(lp.curve.evaluate(ring)), float)
        sides = row_norms(np.roll(xyz, -1, axis=0) - xyz)
        if ring.size < 3 or float(sides.min()) < min_length:
            return None
        plan = {int(node): float(value) for node, value in zip(free, new_t, strict=True)}
        plan[int(keep)] = float(t_keep)
        return plan

    def _reframe(self, li: int) -> None:
        """Replace the boundary members of loop ``li`` by members between consecutive alive
        nodes along it (after a node of the loop moved to another place on it)."""
        ids, _, _ = self._loop_ring(li)
        mine = (self.erole == EDGE_BOUNDARY) & (self.eline == li)
        pairs = np.stack([ids, np.roll(ids, -1)], axis=1)
        pairs = pairs[pairs[:, 0] != pairs[:, 1]]
        self.edges = np.concatenate([self.edges[~mine], pairs])
        self.erole = np.concatenate([self.erole[~mine],
                                     np.full(pairs.shape[0], EDGE_BOUNDARY, self.erole.dtype)])
        self.eline = np.concatenate([self.eline[~mine],
                                     np.full(pairs.shape[0], li, self.eline.dtype)])
        self.edges, self.erole, self.eline = _dedupe_edges(self.edges, self.erole, self.eline)


    def drop_short_lines(self, min_length: float) -> None:
        """Remove line members still shorter than ``min_length`` after merging.

        Those join nodes that may not merge (two loops, two corners): a stub of a line between
        a hole and the outer boundary, say. Boundary members stay (loops stay framed).
        """
        e = self.edges
        length = row_norms(self.xyz[e[:, 0]] - self.xyz[e[:, 1]])
        keep = (length >= min_length) | (self.erole == EDGE_BOUNDARY)
        self.edges, self.erole, self.eline = e[keep], self.erole[keep], self.eline[keep]

    def drop_crossings(self) -> None:
        """Remove line members that cross another member away from a shared node.

        Merging moves the ends of a few members along a loop (two boundary nodes become one
        at their mid parameter, or an interior node joins a boundary node); a member that
        met a loop at a grazing angle can then cut a boundary member. Boundary members are
        never removed (each loop stays framed); of two crossing line members the longer goes.
        Crossings are looked for both in the flat plane and in uv.
        """
        for _ in range(5):
            e = self.edges
            if e.shape[0] < 2:
                return
            bad: set[int] = set()
            for pos in (self.flat, self.uv):
                a0, a1 = pos[e[:, 0]], pos[e[:, 1]]
                ia, ib, _, _, _ = self_crossings(a0, a1)         # each pair once, ia < ib
                shared = ((e[ia, 0] == e[ib, 0]) | (e[ia, 0] == e[ib, 1])
                          | (e[ia, 1] == e[ib, 0]) | (e[ia, 1] == e[ib, 1]))
                ia, ib = ia[~shared], ib[~shared]
                if ia.size == 0:
                    continue
                length = row_norms(a1 - a0)
                a_bnd = self.erole[ia] == EDGE_BOUNDARY
                b_bnd = self.erole[ib] == EDGE_BOUNDARY
                pick = np.where(a_bnd, ib, np.where(b_bnd, ia,
                                                    np.where(length[ia] >= length[ib], ia, ib)))
                pick = pick[~(a_bnd & b_bnd)]
                bad.update(pick.tolist())
            if not bad:
                return
            keep = np.ones(e.shape[0], bool)
            keep[list(bad)] = False
            self.edges, self.erole, self.eline = e[keep], self.erole[keep], self.eline[keep]

    def drop_slivers(self, distance: float) -> None:
        """Remove line members that join two nodes of one loop and run along it.

        After merging, a line that passed within the merge tolerance of a boundary can be left
        as a member between two boundary nodes, lying on top of the boundary members. Such a
        member (its flat midpoint within ``distance`` of the loop) is dropped: the boundary
        members frame that stretch.
        """
        import shapely

        e = self.edges
        ends = self.role[e] != NODE_INTERIOR
        cand = np.flatnonzero((self.erole != EDGE_BOUNDARY) & ends.all(axis=1)
                              & (self.loop[e[:, 0]] == self.loop[e[:, 1]]))
        if cand.size == 0:
            return
        mid = 0.5 * (self.flat[e[cand, 0]] + self.flat[e[cand, 1]])
        rings = [shapely.LinearRing(lp.flat) for lp in self.loops]
        li = self.loop[e[cand, 0]]
        dist = np.empty(cand.size)
        for k, ring in enumerate(rings):
            sel = li == k
            if sel.any():
                dist[sel] = shapely.distance(shapely.points(mid[sel]), ring)
        drop = cand[dist < distance]
        keep = np.ones(e.shape[0], bool)
        keep[drop] = False
        self.edges, self.erole, self.eline = e[keep], self.erole[keep], self.eline[keep]


# ----------------------------------------------------------------------------------------
# validity repairs (the validity contract, gridkit.metrics.validity)
# ----------------------------------------------------------------------------------------
#: rounds of repairs (check, mend, check again) before the grid is returned as it is
_REPAIR_ROUNDS = 20
#: a free loop node is taken out of its loop only if the member that then joins its two
#: neighbours is at most this many rod lengths long (else it slides along the loop instead)
_DISSOLVE_MAX = 2.0
#: ... and only if the loop between those neighbours strays at most this many rod lengths
#: from that member (the frame of a curved loop keeps its nodes)
_DISSOLVE_SAGITTA = 0.1
#: an interior node of a bad triangle closer than this many rod lengths to a loop member of
#: it goes onto the loop (:meth:`_Mender._snap`)
_SNAP_DISTANCE = 0.25


#: the kinds of the validity contract a grid's triangulation does not answer for it (its own
#: faces differ; the rest are cheap): :meth:`_Mender._meets_by_triangles` checks them on it
_OWN_KINDS = ("face_angle", "face_area", "member_angle", "node_distance", "disconnected")


class _Mender:
    """Mends a merged state where its grid breaks the validity contract.

    Each round assembles the grid, checks it (:func:`gridkit.metrics.validity`) and acts on
    what the check names, in the state's own node and member numbers:

    - a face corner, a face or a pair of members at a node under its limit: a line member
      there goes (a cut piece, a member with an end on a loop, first: where a line meets a
      loop at a grazing angle, the faces on both sides of its last piece become one);
    - a line member that crosses a loop or another member, or runs outside the domain:
      it goes;
    - two nodes closer than the merge tolerance that may not merge (on two loops, or two
      stretches of one loop): a free loop node (only its two loop members, not a corner) is
      taken out of the loop (its neighbours joined) or slid along it, away from the other;
    - a hole ring joined to nothing (a hole inside one cell): it is joined to the nodes of
      the face around it (:meth:`connect`).

    After each round, what the removals left is tidied: an interior node with one member
    goes with it, and an interior node on one line between two of its members only is taken
    out (the two members become one). Boundary members are never removed, only joined.
    """

    def __init__(self, state: _State, rod: float, limits: ValidityLimits,
                 trimmed: TrimmedSurface) -> None:
        self.state, self.rod, self.limits, self.trimmed = state, rod, limits, trimmed
        self.checked: tuple[Grid, GridValidity] | None = None
        self.assembled: tuple[Grid, np.ndarray] | None = None
        # (grid, its triangulation, that one's verdict): :meth:`run` with ``triangles``
        self.triangulated: tuple[Grid, Grid, GridValidity] | None = None

    def check(self, grid: Grid) -> GridValidity:
        """:func:`gridkit.metrics.validity` of ``grid`` under the mender's limits; the last
        grid checked and its verdict are kept (:meth:`validity_of` reuses them)."""
        checked = validity(grid, self.trimmed, self.limits)
        self.checked = (grid, checked)
        return checked

    def validity_of(self, grid: Grid) -> GridValidity:
        """The verdict on ``grid``: the one :meth:`check` gave if it was the last grid
        checked (the same object: grids are immutable), else a fresh check."""
        if self.checked is not None and self.checked[0] is grid:
            return self.checked[1]
        return self.check(grid)

    # ------------------------------------------------------------------ bookkeeping
    def degree(self) -> np.ndarray:
        return np.bincount(self.state.edges.ravel(), minlength=self.state.flat.shape[0])

    def _line_degree(self) -> np.ndarray:
        st = self.state
        line = st.edges[st.erole != EDGE_BOUNDARY]
        return np.bincount(line.ravel(), minlength=st.flat.shape[0])

    def _drop(self, members: set[int]) -> None:
        st = self.state
        keep = np.ones(st.edges.shape[0], bool)
        keep[list(members)] = False
        keep |= st.erole == EDGE_BOUNDARY  # loops stay framed
        st.edges, st.erole, st.eline = st.edges[keep], st.erole[keep], st.eline[keep]

    def _pick(self, candidates: list[int], cut_only: bool = False) -> int | None:
        """The member to remove among ``candidates`` (state member indices): not a loop
        member; a cut piece (an end on a loop) first, then the one whose far ends have more
        members (no dangling node left), then the longer. ``cut_only``: only cut pieces (a
        corner, face or pair of members that is bad away from the loops is the design's:
        its members stay and the spot is reported)."""
        st = self.state
        on_loop = st.role != NODE_INTERIOR
        cand = [k for k in candidates if st.erole[k] != EDGE_BOUNDARY
                and (not cut_only or bool(on_loop[st.edges[k, 0]] or on_loop[st.edges[k, 1]]))]
        if not cand:
            return None
        degree = self.degree()

        def key(k: int) -> tuple[float, float, float]:
            i, j = st.edges[k]
            cut = bool(on_loop[i] or on_loop[j])
            length = float(np.linalg.norm(st.xyz[i] - st.xyz[j]))
            return (0.0 if cut else 1.0, -float(min(degree[i], degree[j])), -length)

        return min(cand, key=key)

    # ------------------------------------------------------------------ the rounds
    def run(self, state_grid: Any, triangles: bool = False) -> Grid:
        """Mend until the grid meets the contract or no rule applies; returns the grid.

        ``triangles`` (the triangle pattern, :meth:`run_triangles` to follow): the grid as
        first assembled is judged by its triangulation first (:meth:`_meets_by_triangles`),
        which the triangle pattern checks anyway; the same grid and verdicts as without."""
        grid, keep = state_grid()
        for round_ in range(_REPAIR_ROUNDS):
            if triangles and round_ == 0 and self._meets_by_triangles(grid):
                self.assembled = (grid, keep)  # the state's grid as it stands: nothing mended
                break
            checked = self.check(grid)
            if checked.valid:
                self.assembled = (grid, keep)  # the state's grid as it stands: nothing mended
                break
            if not self.mend(grid, keep, checked):
                break
            self.tidy()
            grid, keep = state_grid()
        return grid

    def _meets_by_triangles(self, grid: Grid) -> bool:
        """Whether ``grid`` meets the contract, judged in part by its triangulation (kept,
        with its verdict, for :meth:`run_triangles`, which checks it anyway).

        The rules of the grid's own faces, of the members at each node, of node spacing and
        of connections are checked on ``grid`` (:func:`gridkit.metrics.validity` with
        ``kinds``: a few milliseconds); where it breaks one (most grids that need mending
        do), False at once. Otherwise the triangulation is checked: every node and member of
        ``grid`` is one of its, and its diagonals join nodes of one face, so where it has no
        crossing member, loop crossing, loop out of order or member outside, ``grid`` has
        none either. One check of the whole contract instead of two where both grids meet it
        (British Museum case 1 triangle: 17 ms a generation less)."""
        if not validity(grid, None, self.limits, kinds=_OWN_KINDS).valid:
            return False
        tri = _triangulate(grid, self.trimmed)
        checked = self.check(tri)
        self.triangulated = (grid, tri, checked)
        return checked.valid

    def run_triangles(self, state_grid: Any) -> Grid:
        """The triangle pattern: triangulate the (mended) quadrilateral grid and mend what
        the triangles break, in the quadrilateral grid, until they meet the contract or no
        rule applies; returns the triangulated grid.

        A bad triangle (a small angle or area, a diagonal leaving the domain) comes from one
        face of the quadrilateral grid: a free loop node of that face (the third of three
        nodes in a row along a loop, where the sliver of 179 degrees was) is taken out of
        its loop; where the face has none, the face's cut piece at the bad corner goes
        (:meth:`mend` rules on the quadrilateral grid's members). What no rule mends (a
        narrow gap between two loops, a long cut cell whose best split still has a corner
        under 10 deg) gets a new interior node in that cell (:func:`_fan_bad_polygons`);
        then the flips and splits across cells (:func:`_split_and_flip`); and a cell no
        split of which meets the contract stays the quadrilateral grid's (:func:`_keep_cells`).
        """
        for _ in range(_REPAIR_ROUNDS):
            grid, keep = self.assembled if self.assembled is not None else state_grid()
            self.assembled = None
            if self.triangulated is not None and self.triangulated[0] is grid:
                _, tri, checked = self.triangulated  # :meth:`run` triangulated this grid
                self.checked = (tri, checked)
            else:
                tri = _triangulate(grid, self.trimmed)
                checked = self.check(tri)
            self.triangulated = None
            if checked.valid or not self._mend_triangles(grid, keep, tri, checked):
                break
            self.tidy()
        else:
            grid, keep = state_grid()
            tri = _triangulate(grid, self.trimmed)
            checked = self.check(tri)
        if checked.valid:
            return tri
        tri = _fan_bad_polygons(grid, tri, self.trimmed, self.limits, checked)
        checked = self.check(tri)
        if checked.valid:
            return tri
        tri = _split_and_flip(tri, self.trimmed, self.limits, checked)
        checked = self.check(tri)
        if checked.valid:
            return tri
        return _keep_cells(tri, self.trimmed, self.limits, checked)

    def _mend_triangles(self, grid: Grid, keep: np.ndarray, tri: Grid,
                        checked: GridValidity) -> bool:
        st = self.state
        owner = np.repeat(np.arange(grid.n_faces), [len(f) - 2 for f in grid.faces])
        m = grid.n_edges
        free = np.zeros(st.flat.shape[0], bool)
        free[(st.role == NODE_BOUNDARY) & (self._line_degree() == 0)] = True
        done_faces: set[int] = set()
        dissolve: list[int] = []
        drop: set[int] = set()
        quad: list[Violation] = []
        split = False
        spots: list[tuple[int, int]] = []
        for v in checked.violations:
            if v.kind == "node_distance":  # as in the quadrilateral grid (:meth:`mend`)
                spots.append((int(keep[v.nodes[0]]), int(keep[v.nodes[1]])))
                continue
            faces = list(v.faces)
            if not faces and v.members:
                diagonals = [k for k in v.members if k >= m]
                if not diagonals:
                    if not v.faces:
                        quad.append(v)
                    continue
                if v.kind in ("loop_crossing", "outside") and v.loop >= 0:
                    a, b = (int(keep[x]) for x in tri.edges[diagonals[0]])
                    if self._split_frame(a, b, v.loop):
                        split = True
                        continue
                # a diagonal: the faces on its two sides
                a, b = tri.edges[diagonals[0]]
                faces = [f for f, face in enumerate(tri.faces) if a in face and b in face]
            for f in faces:
                polygon = int(owner[f])
                if polygon in done_faces:
                    continue
                done_faces.add(polygon)
                nodes = keep[np.asarray(grid.faces[polygon], np.intp)]
                # an interior node of the bad triangle next to a loop member of it (a
                # triangle of nearly 180 deg there): the node goes onto the loop
                if self._snap(v.nodes, keep):
                    return True
                # a loop of the face bulging into it past its loop member (the split that
                # avoids the chords through the bulge is the bad one): the member is split
                if self._split_bulge(nodes):
                    return True
                hit = [int(keep[i]) for i in v.nodes if free[int(keep[i])]]
                rest = [int(x) for x in nodes if free[x]]
                if hit + rest:
                    dissolve.extend(hit + rest)
                    continue
                # no free loop node to take out: the face's cut piece at the spot goes
                corner = {int(keep[i]) for i in v.nodes}
                inside = set(nodes.tolist())
                pick = self._pick([k for k in range(m)
                                   if (st.edges[k, 0] in corner or st.edges[k, 1] in corner)
                                   and st.edges[k, 0] in inside and st.edges[k, 1] in inside])
                if pick is not None:
                    drop.add(pick)
        changed = split
        if split:  # the frame changed: the members' numbers are those of before
            return True
        for a, b in spots:
            if self.free_spot(a, b):
                return True
        if quad:  # the quadrilateral grid's own members: the rules of mend
            changed |= self.mend(grid, keep, replace(checked, violations=tuple(quad)))
        elif drop:
            self._drop(drop)
            changed = True
        taken: set[int] = set()
        for x in dissolve:
            if x not in taken and self._dissolve_free(x):
                taken.add(x)
                changed = True
        return changed

    def _split_bulge(self, nodes: np.ndarray) -> bool:
        """The first loop member among the sides of the face ``nodes`` (state nodes, in
        order) that its loop bulges past by more than ``LOOP_CROSSING_DEPTH`` l is split
        (:meth:`_split_loop_member`); whether one was."""
        st = self.state
        ring = [int(x) for x in nodes]
        boundary = {(int(i), int(j)) for i, j in st.edges[st.erole == EDGE_BOUNDARY].tolist()}
        for a, b in zip(ring, ring[1:] + ring[:1], strict=True):
            if st.role[a] == NODE_INTERIOR or st.role[b] == NODE_INTERIOR or \
                    st.loop[a] != st.loop[b] or not ((a, b) in boundary or (b, a) in boundary):
                continue
            li = int(st.loop[a])
            ids, _, _ = st._loop_ring(li)
            k = int(np.flatnonzero(ids == a)[0])
            first, second = (a, b) if int(ids[(k + 1) % ids.size]) == b else (b, a)
            if self._split_loop_member(first, second, li):
                return True
        return False

    def _snap(self, corner: tuple[int, ...], keep: np.ndarray) -> bool:
        """A bad triangle ``corner`` (grid nodes) of one interior node and two nodes that a
        loop member joins, the interior node closer than ``_SNAP_DISTANCE`` l to that
        member: the node is moved onto the loop (the point of the loop nearest to it, at
        least the merge tolerance from the member's ends), the member split there. Whether
        it was."""
        import shapely

        st = self.state
        ids = [int(keep[i]) for i in corner]
        inner = [i for i in ids if st.role[i] == NODE_INTERIOR]
        ends = [i for i in ids if st.role[i] != NODE_INTERIOR]
        if len(inner) != 1 or len(ends) != 2 or st.loop[ends[0]] != st.loop[ends[1]]:
            return False
        x, (a, b) = inner[0], ends
        pair = (np.sort(st.edges, axis=1) == sorted((a, b))).all(axis=1) & (
            st.erole == EDGE_BOUNDARY)
        if not pair.any():
            return False
        li = int(st.loop[a])
        lp = st.loops[li]
        ring = shapely.LineString(lp.flat)
        t = float(np.interp(shapely.line_locate_point(ring, shapely.Point(*st.flat[x])),
                            lp.arc, lp.t))
        xyz = np.asarray(st.surface.evaluate(lp.curve.evaluate(np.array([t]))), float)[0]
        tol = self.limits.merge_tolerance * self.rod
        if float(np.linalg.norm(xyz - st.xyz[x])) > _SNAP_DISTANCE * self.rod or min(
                float(np.linalg.norm(xyz - st.xyz[a])),
                float(np.linalg.norm(xyz - st.xyz[b]))) < tol:
            return False
        ring_ids, ts, _ = st._loop_ring(li)
        k = int(np.flatnonzero(ring_ids == a)[0])
        first, second = (a, b) if int(ring_ids[(k + 1) % ring_ids.size]) == b else (b, a)
        span = (st.t[second] - st.t[first]) % lp.period
        if not 0 < (t - st.t[first]) % lp.period < span:
            return False
        st.role[x], st.loop[x], st.t[x] = NODE_BOUNDARY, li, t
        st._place(np.array([x]))
        st.edges = st.edges[~pair]
        st.erole, st.eline = st.erole[~pair], st.eline[~pair]
        st.edges = np.concatenate([st.edges, [[first, x], [x, second]]])
        st.erole = np.concatenate([st.erole, [EDGE_BOUNDARY, EDGE_BOUNDARY]]).astype(np.int8)
        st.eline = np.concatenate([st.eline, [li, li]])
        return True

    def _dissolve_free(self, i: int) -> bool:
        """Take free loop node ``i`` out of its loop (if the loop keeps four nodes and the
        member joining its neighbours is at most ``_DISSOLVE_MAX`` l)."""
        st = self.state
        if not st.alive[i]:
            return False
        li = int(st.loop[i])
        ids, _, _ = st._loop_ring(li)
        if ids.size <= 3:
            return False
        k = int(np.flatnonzero(ids == i)[0])
        prev, nxt = int(ids[k - 1]), int(ids[(k + 1) % ids.size])
        if not self._may_dissolve(i, prev, nxt, li):
            return False
        self._dissolve(i, prev, nxt, li)
        return True

    def mend(self, grid: Grid, keep: np.ndarray, checked: GridValidity) -> bool:
        """Act on the violations of one check; whether anything changed."""
        st = self.state
        # grid members are the state's members in the same order; grid nodes are keep[...]
        key = {}
        for k, (i, j) in enumerate(st.edges.tolist()):
            key[(min(i, j), max(i, j))] = k

        def member(a: int, b: int) -> int | None:
            i, j = int(keep[a]), int(keep[b])
            return key.get((min(i, j), max(i, j)))

        drop: set[int] = set()
        free: list[tuple[int, int]] = []
        rings: list[np.ndarray] = []
        for v in checked.violations:
            if v.kind in ("face_angle",):
                a, x, c = v.nodes
                pick = self._pick([k for k in (member(x, a), member(x, c)) if k is not None],
                                  cut_only=True)
            elif v.kind == "member_angle":
                pick = self._pick(list(v.members), cut_only=True)
                if pick is None and self._tip(int(keep[v.nodes[0]]), v.members):
                    return True  # the loop's own tip: checked again as such
            elif v.kind == "face_area":
                ring = list(v.nodes)
                sides = [member(ring[i], ring[(i + 1) % len(ring)]) for i in range(len(ring))]
                pick = self._pick([k for k in sides if k is not None], cut_only=True)
            elif v.kind in ("loop_crossing", "outside") and v.members:
                # where a loop bulges past its frame (a chord of a tight bend), the frame gets
                # a node at the bulge; else the member goes
                k = member(*v.nodes[:2])
                ends = (int(keep[v.nodes[0]]), int(keep[v.nodes[1]]))
                if v.loop >= 0 and self._split_frame(*ends, v.loop):
                    return True  # the frame changed: check again before anything else
                else:
                    pick = self._pick(list(v.members))
                if pick is None and v.kind == "loop_crossing" and k is not None \
                        and st.erole[k] == EDGE_BOUNDARY:
                    # a loop member of one loop crossing another: free its nodes' spots
                    free.extend((int(keep[a]), -1) for a in v.nodes)
            elif v.kind == "member_crossing" and v.members:
                pick = self._pick(list(v.members))
            elif v.kind == "node_distance":
                a, b = (int(keep[i]) for i in v.nodes)
                free.append((a, b))
                pick = None
            elif v.kind == "disconnected":
                rings.append(keep[np.asarray(v.nodes, np.intp)])
                pick = None
            else:
                pick = None
            if pick is not None:
                drop.add(pick)
        changed = False
        if drop:
            self._drop(drop)
            changed = True
        for a, b in free:
            changed |= self.free_spot(a, b)
        for ring in rings:
            changed |= self.connect(ring)
        return changed

    def _tip(self, i: int, members: tuple[int, ...]) -> bool:
        """State node ``i``, a loop node (not a corner) whose two members under the member
        angle (state members ``members``) are its loop's own members, becomes a corner of
        its loop (``NODE_CORNER``): the loop turns there, within one frame member on either
        side, by more than ``180 - min_member_angle_deg`` (the tip of a thin lens-shaped
        hole), so the two members meet at the loop's own angle wherever a node is put near
        the tip (a chord across it would leave the domain). Whether it did."""
        st = self.state
        if st.role[i] != NODE_BOUNDARY or not all(
                st.erole[k] == EDGE_BOUNDARY and st.eline[k] == st.loop[i] for k in members):
            return False
        st.role[i] = NODE_CORNER
        return True

    def tidy(self) -> None:
        """After removals: close nodes merged and stray members dropped as at first
        (:meth:`_State.merge_short` and the rest); interior nodes left with one member go;
        interior nodes between two members of one line only are taken out of it (the two
        members joined)."""
        st = self.state
        tol = self.limits.merge_tolerance * self.rod
        st.merge_short(tol)
        st.drop_crossings()
        st.drop_short_lines(tol)
        for _ in range(50):
            degree = self.degree()
            interior = (st.role == NODE_INTERIOR) & st.alive
            dangling = np.flatnonzero(interior & (degree == 1))
            if dangling.size:
                gone = isin(st.edges, dangling).any(axis=1)
                st.edges, st.erole, st.eline = st.edges[~gone], st.erole[~gone], st.eline[~gone]
                st.alive[dangling] = False
                continue
            st.alive[np.flatnonzero(interior & (degree == 0))] = False
            two = np.flatnonzero(interior & (degree == 2))
            joined = False
            for x in two.tolist():
                ends = np.flatnonzero((st.edges == x).any(axis=1))
                if ends.size != 2:
                    continue
                e1, e2 = ends
                if st.erole[e1] != st.erole[e2] or st.eline[e1] != st.eline[e2]:
                    continue
                a = st.edges[e1][st.edges[e1] != x][0]
                b = st.edges[e2][st.edges[e2] != x][0]
                if a == b:
                    continue
                st.edges[e1] = (a, b)
                gone = np.ones(st.edges.shape[0], bool)
                gone[e2] = False
                st.edges, st.erole, st.eline = st.edges[gone], st.erole[gone], st.eline[gone]
                st.alive[x] = False
                joined = True
                break  # member numbers changed: count again
            if not joined:
                st.edges, st.erole, st.eline = _dedupe_edges(st.edges, st.erole, st.eline)
                return

    # ------------------------------------------------------------------ loop nodes
    def _free_loop_node(self, i: int) -> bool:
        st = self.state
        return bool(st.role[i] == NODE_BOUNDARY and self._line_degree()[i] == 0)

    def free_spot(self, a: int, b: int) -> bool:
        """Two nodes too close that may not merge (``b`` -1: only ``a``'s spot): a free loop
        node among them is taken out of its loop, or slid along it away from the other; if
        neither is free, the cut pieces of the one that is not a corner go (it is free next
        round)."""
        st = self.state
        if self._respace_small_ring(a, b) or self._unpin(a, b):
            return True
        for i in (a, b):
            if i < 0 or not st.alive[i] or st.role[i] != NODE_BOUNDARY:
                continue
            mine = np.flatnonzero((st.edges == i).any(axis=1) & (st.erole != EDGE_BOUNDARY))
            if mine.size:
                self._drop(set(mine.tolist()))
                return True
        return False

    def _respace_small_ring(self, a: int, b: int) -> bool:
        """Two nodes of one loop framed by three nodes (a small hole), closer than the merge
        tolerance: the three nodes are placed again along the loop a third of its length
        (3D) apart, at the start of the 60 tried that keeps them farthest apart (as
        :func:`_frame_spacing` measures what a hole allows), or, where one of the three is a
        corner (the tip of a thin hole, :meth:`_tip`), from that corner, which stays, if the
        others then keep the merge tolerance (else it is placed with them, a corner no
        more); each node keeping its place in the ring's order; only where that parts them
        more than now. Whether it did."""
        st = self.state
        if a < 0 or b < 0 or st.role[a] == NODE_INTERIOR or st.role[b] == NODE_INTERIOR or \
                st.loop[a] != st.loop[b]:
            return False
        li = int(st.loop[a])
        ids, ring_t, _ = st._loop_ring(li)
        corner = np.flatnonzero(st.role[ids] == NODE_CORNER)
        if ids.size != 3 or corner.size > 1:
            return False
        lp = st.loops[li]
        t = np.linspace(*lp.curve.domain, 601)
        xyz = np.asarray(st.surface.evaluate(lp.curve.evaluate(t)), float)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
        total = float(arc[-1])
        if not total > 0:
            return False

        def places(start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            at = np.mod(start[:, None] + total * np.array([0.0, 1 / 3, 2 / 3])[None, :], total)
            p = np.stack([np.column_stack([np.interp(at[:, k], arc, xyz[:, d])
                                           for d in range(3)]) for k in range(3)], axis=1)
            return at, p, np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).min(axis=1)

        at, p, gaps = places(np.linspace(0.0, total / 3.0, 60, endpoint=False))  # (60, 3, 3)
        best = int(np.argmax(gaps))
        keep_corner = False
        if corner.size:
            # a corner (the tip of a thin hole, _tip) stays where the others, a third of the
            # loop on either side of it, keep the tolerance; else it is a corner no more
            at_c, p_c, gaps_c = places(np.interp([ring_t[corner[0]]], t, arc))
            if gaps_c[0] >= self.limits.merge_tolerance * self.rod:
                at, p, gaps, best, keep_corner = at_c, p_c, gaps_c, 0, True
        now = np.linalg.norm(st.xyz[ids] - np.roll(st.xyz[ids], -1, axis=0), axis=1).min()
        if not gaps[best] > now + 1e-9 * self.rod:
            return False
        new_t = np.interp(at[best], arc, t)                    # increasing along the loop
        # the rotation of the new places that moves the ring's nodes least, order kept
        moved = [np.linalg.norm(st.xyz[ids] - np.roll(p[best], -r, axis=0), axis=1).sum()
                 for r in range(3)]
        r = int(np.argmin(moved)) if not keep_corner else int(-corner[0]) % 3  # (it stays)
        if corner.size and not keep_corner:
            st.role[ids[corner]] = NODE_BOUNDARY
        st.t[ids] = np.roll(new_t, -r)
        st._place(ids)
        return True

    def _unpin(self, a: int, b: int) -> bool:
        """:meth:`free_spot` for a free loop node among ``a``, ``b``."""
        st = self.state
        for i, other in ((a, b), (b, a)):
            if i < 0 or not st.alive[i] or not self._free_loop_node(i):
                continue
            li = int(st.loop[i])
            ids, t, pos = st._loop_ring(li)
            if ids.size <= 3:
                continue
            k = int(np.flatnonzero(ids == i)[0])
            prev, nxt = int(ids[k - 1]), int(ids[(k + 1) % ids.size])
            if self._may_dissolve(i, prev, nxt, li):
                self._dissolve(i, prev, nxt, li)
                return True
            if other >= 0 and self._slide(i, other, li, t[k - 1], t[(k + 1) % ids.size]):
                return True
        return False

    def _split_frame(self, i: int, j: int, li: int) -> bool:
        """A member between nodes ``i`` and ``j`` crossing loop ``li``: if the loop there
        bulges past the loop member
        that frames it by more than ``LOOP_CROSSING_DEPTH`` l, that loop member is split by a
        new loop node at the bulge (where the loop strays farthest from it), provided both
        halves keep the merge tolerance. Whether it was split."""
        import shapely

        st = self.state
        lp = st.loops[li]
        a, b = st.flat[i], st.flat[j]
        ring = shapely.LineString(lp.flat)
        # the loop's point nearest the middle of the part of the member past it
        along = (np.linspace(0.0, 1.0, 33)[:, None] * (b - a)) + a
        near = shapely.distance(shapely.points(along), ring)
        spot = along[int(np.argmin(near))]
        t_spot = float(np.interp(shapely.line_locate_point(ring, shapely.Point(*spot)),
                                 lp.arc, lp.t))
        ids, t, pos = st._loop_ring(li)
        if ids.size < 2:
            return False
        s_spot = float(np.interp(t_spot, lp.t, lp.arc))
        j = int(np.searchsorted(pos, s_spot, side="right")) - 1   # the frame member's start
        first, second = int(ids[j % ids.size]), int(ids[(j + 1) % ids.size])
        return self._split_loop_member(first, second, li)

    def _split_loop_member(self, first: int, second: int, li: int) -> bool:
        """The loop member from node ``first`` to the next node ``second`` of loop ``li``:
        split by a new loop node where the loop strays farthest from it, if that is more
        than ``LOOP_CROSSING_DEPTH`` l and the new node keeps the merge tolerance from both
        ends and from every other loop's node. Whether it was split."""
        from gridkit.metrics import LOOP_CROSSING_DEPTH

        st = self.state
        lp = st.loops[li]
        period = lp.period
        span = (st.t[second] - st.t[first]) % period
        if span <= 0:
            return False
        ts = lp.t[0] + (st.t[first] + span * np.linspace(0.0, 1.0, 65)[1:-1] - lp.t[0]) % period
        arc = lp.flat_at(st.flattening, ts)
        p, q = st.flat[first], st.flat[second]
        d = q - p
        foot = np.clip(((arc - p) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
        stray = row_norms(arc - (p + foot[:, None] * d))
        m = int(np.argmax(stray))
        if stray[m] <= LOOP_CROSSING_DEPTH * self.rod:
            return False
        xyz = np.asarray(st.surface.evaluate(lp.curve.evaluate(ts[m:m + 1])), float)[0]
        tol = self.limits.merge_tolerance * self.rod
        if min(np.linalg.norm(xyz - st.xyz[first]), np.linalg.norm(xyz - st.xyz[second])) < tol:
            return False
        # nor within it of a node of another loop: where two loops nearly touch, the bulge is
        # next to the other loop's node, and the new node there makes the sliver face (and the node
        # pair) that taking a node out of this frame had just removed: the two rules undid
        # each other until the rounds ran out
        # (and of another stretch of this loop: across a sharp tip of the outline)
        other = np.flatnonzero(st.alive & (st.role != NODE_INTERIOR))
        other = other[(other != first) & (other != second)]
        if other.size and float(row_norms(st.xyz[other] - xyz).min()) < tol:
            return False
        self._add_loop_node(li, float(ts[m]), first, second)
        return True

    def _add_loop_node(self, li: int, t: float, first: int, second: int) -> int:
        """A new free node of loop ``li`` at parameter ``t``, between loop nodes ``first`` and
        ``second`` (their loop member replaced by two)."""
        st = self.state
        lp = st.loops[li]
        node = st.flat.shape[0]
        st.flat = np.concatenate([st.flat, lp.flat_at(st.flattening, np.array([t]))])
        st.uv = np.concatenate([st.uv, np.zeros((1, 2))])
        st.xyz = np.concatenate([st.xyz, np.zeros((1, 3))])
        st.role = np.concatenate([st.role, [NODE_BOUNDARY]]).astype(np.int8)
        st.loop = np.concatenate([st.loop, [li]])
        st.t = np.concatenate([st.t, [t]])
        st.alive = np.concatenate([st.alive, [True]])
        st._place(np.array([node]))
        gone = (np.sort(st.edges, axis=1) == sorted((first, second))).all(axis=1) & (
            st.erole == EDGE_BOUNDARY)
        st.edges, st.erole, st.eline = st.edges[~gone], st.erole[~gone], st.eline[~gone]
        st.edges = np.concatenate([st.edges, [[first, node], [node, second]]])
        st.erole = np.concatenate([st.erole, [EDGE_BOUNDARY, EDGE_BOUNDARY]]).astype(np.int8)
        st.eline = np.concatenate([st.eline, [li, li]])
        return node

    def _may_dissolve(self, i: int, prev: int, nxt: int, li: int) -> bool:
        """Whether free loop node ``i`` may be taken out: the member joining its neighbours is
        at most ``_DISSOLVE_MAX`` l long and the loop between them strays at most
        ``_DISSOLVE_SAGITTA`` l from it (flat plane)."""
        st = self.state
        if float(np.linalg.norm(st.xyz[prev] - st.xyz[nxt])) > _DISSOLVE_MAX * self.rod:
            return False
        lp = st.loops[li]
        t0, period = lp.t[0], lp.period
        span = (st.t[nxt] - st.t[prev]) % period
        if span <= 0:
            return False
        ts = t0 + (st.t[prev] + span * np.linspace(0.0, 1.0, 33) - t0) % period
        arc = lp.flat_at(st.flattening, ts)
        a, b = st.flat[prev], st.flat[nxt]
        d = b - a
        along = np.clip(((arc - a) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
        stray = row_norms(arc - (a + along[:, None] * d)).max()
        return bool(stray <= _DISSOLVE_SAGITTA * self.rod)

    def _dissolve(self, i: int, prev: int, nxt: int, li: int) -> None:
        st = self.state
        gone = (st.edges == i).any(axis=1)
        st.edges, st.erole, st.eline = st.edges[~gone], st.erole[~gone], st.eline[~gone]
        st.edges = np.concatenate([st.edges, [[prev, nxt]]])
        st.erole = np.concatenate([st.erole, [EDGE_BOUNDARY]]).astype(np.int8)
        st.eline = np.concatenate([st.eline, [li]])
        st.alive[i] = False
        st.edges, st.erole, st.eline = _dedupe_edges(st.edges, st.erole, st.eline)

    def _slide(self, i: int, other: int, li: int, t_prev: float, t_next: float) -> bool:
        """Move free loop node ``i`` along its loop, between its neighbours, to where it is
        farthest from node ``other`` (keeping at least the tolerance from its neighbours)."""
        st = self.state
        lp = st.loops[li]
        period = lp.period
        span = (t_next - t_prev) % period
        ts = lp.t[0] + (t_prev + span * np.linspace(0.15, 0.85, 15) - lp.t[0]) % period
        xyz = np.asarray(st.surface.evaluate(lp.curve.evaluate(ts)), float)
        far = row_norms(xyz - st.xyz[other])
        best = int(np.argmax(far))
        if far[best] <= float(np.linalg.norm(st.xyz[i] - st.xyz[other])) + 1e-9 * self.rod:
            return False
        st.t[i] = ts[best]
        st._place(np.array([i]))
        return True

    # ------------------------------------------------------------------ small holes
    def connect(self, ring: np.ndarray) -> bool:
        """Join a loop ring that nothing joins (a hole inside one face) to the face around
        it: the face is split into triangles between its nodes and the ring's, the
        triangulation of the annulus between them with the largest smallest angle (3D); the
        new members are diagonals (role ``diagonal``)."""
        st = self.state
        ring = np.asarray(ring, np.intp)
        li = int(st.loop[ring[0]])
        if li < 1 or not np.all(st.loop[ring] == li):
            return False
        ids, _, _ = st._loop_ring(li)
        grid_faces, face_keep = self._faces_around(ids)
        if grid_faces is None:
            return False
        outer = face_keep
        pairs = _annulus_diagonals(st.xyz, st.flat, outer, ids)
        if pairs is None:
            return False
        st.edges = np.concatenate([st.edges, pairs])
        st.erole = np.concatenate([st.erole, np.full(pairs.shape[0], EDGE_DIAGONAL,
                                                     np.int8)])
        st.eline = np.concatenate([st.eline, np.full(pairs.shape[0], -1, np.int64)])
        st.edges, st.erole, st.eline = _dedupe_edges(st.edges, st.erole, st.eline)
        return True

    def _faces_around(self, ring: np.ndarray) -> tuple[Any, np.ndarray]:
        """The face of the rest of the grid (its node cycle, state numbers) that holds the
        ring, found in the flat plane."""
        import shapely

        st = self.state
        grid, keep = _assemble_state(st, self.rod)
        inside = shapely.Polygon(st.flat[ring]).representative_point()
        point = np.array([inside.x, inside.y])
        best = None
        for face in grid.faces:
            nodes = keep[np.asarray(face, np.intp)]
            if isin(nodes, ring).any():
                continue
            poly = shapely.Polygon(st.flat[nodes])
            if poly.is_valid and poly.contains(shapely.Point(*point)):
                if best is None or poly.area < best[0]:
                    best = (poly.area, nodes)
        if best is None:
            return None, np.zeros(0, np.intp)
        return True, best[1]



#: the Steiner point of a cut cell whose best split still breaks the contract
#: (:func:`_fan_bad_polygons`) is sought among the cell's area centroid and points on the
#: way from it to each of its nodes, at these fractions of the way, each joined first to
#: the ``_STEINER_NEAREST`` nodes nearest to it
_STEINER_STEPS = (0.0, 0.15, 0.3, 0.45)
_STEINER_NEAREST = 3
#: the best splits of a face tried, in turn, until one breaks the contract nowhere new
_STEINER_TRIES = 6


def _steiner_split(ring: np.ndarray, uv: np.ndarray, xyz: np.ndarray, trimmed: TrimmedSurface,
                   clear: float, others: np.ndarray, rod: float
                   ) -> list[tuple[float, np.ndarray, np.ndarray, list[tuple[int, int, int]]]]:
    """The best splits (at most :data:`_STEINER_TRIES`, best first) of the face ``ring
    (n,)`` (node ids into ``uv (N, 2)``, ``xyz (N, 3)``) with one new interior node, each
    ``(smallest angle rad, node uv (2,), node xyz (3,), triangles)``, the triangles as node
    ids with the new node as ``-1``; empty where no candidate is admissible.

    Each candidate point (:data:`_STEINER_STEPS`) inside the trimmed domain and at least
    ``clear`` (m, 3D) from every point of ``others (k, 3)`` is joined to one of its nearest
    nodes of the face (a slit: the face ``r_0 .. r_i, p, r_i .. r_n-1`` touches itself at
    ``r_i``), and that face is split by :func:`gridkit.grid._best_triangulation` (its
    largest smallest angle in 3D, every triangle keeping the face's orientation in uv, every
    chord inside the face and none leaving the trimmed domain by more than
    ``LOOP_CROSSING_DEPTH`` of the rod length ``rod``, m): the fan from the point to all the
    face's nodes is one of the splits it weighs."""
    from gridkit.grid import _best_triangulation

    w = uv[ring]
    nxt = np.roll(w, -1, axis=0)
    cross = w[:, 0] * nxt[:, 1] - nxt[:, 0] * w[:, 1]
    area = 0.5 * float(cross.sum())
    if not abs(area) > 0.0:
        return []
    centroid = ((w + nxt) * cross[:, None]).sum(axis=0) / (6.0 * area)
    cand = np.concatenate([centroid[None, :]]
                          + [centroid + s * (w - centroid) for s in _STEINER_STEPS[1:]])
    cand = cand[trimmed.contains(cand)]
    if not cand.shape[0]:
        return []
    p = np.asarray(trimmed.surface.evaluate(cand), float).reshape(-1, 3)
    gap = np.linalg.norm(p[:, None, :] - others[None, :, :], axis=2).min(axis=1)
    cand, p = cand[gap >= clear], p[gap >= clear]
    best: list[tuple[float, np.ndarray, np.ndarray, list[tuple[int, int, int]]]] = []
    n = ring.size
    from gridkit.metrics import LOOP_CROSSING_DEPTH, leave_depth

    def leaves(ring_uv: np.ndarray, ring_xyz: np.ndarray) -> np.ndarray:
        """(n + 1, n + 1) bool: the chords that leave the trimmed domain by more than the
        contract's depth (where a loop curves into the face past its chord)."""
        ii, jj = np.triu_indices(ring_uv.shape[0], 2)
        out = np.zeros((ring_uv.shape[0],) * 2, bool)
        deep = leave_depth(trimmed, ring_uv[ii], ring_uv[jj], ring_xyz[ii], ring_xyz[jj])
        far = deep > LOOP_CROSSING_DEPTH * rod
        out[ii[far], jj[far]] = out[jj[far], ii[far]] = True
        return out

    for c_uv, c_xyz in zip(cand, p, strict=True):
        near = np.argsort(np.linalg.norm(w - c_uv, axis=1))[:_STEINER_NEAREST]
        for i in near.tolist():
            order = np.concatenate([np.arange(i + 1), [-1], np.arange(i, n)])   # ring slots
            ids = np.where(order >= 0, ring[np.maximum(order, 0)], -1)
            ring_uv = np.where((order >= 0)[:, None], w[np.maximum(order, 0)], c_uv)
            ring_xyz = np.where((order >= 0)[:, None], xyz[ring][np.maximum(order, 0)], c_xyz)
            found = _best_triangulation(ring_uv, ring_xyz, leaves(ring_uv, ring_xyz))
            if found is not None:
                best.append((found[0], c_uv, c_xyz,
                             [tuple(int(ids[k]) for k in t) for t in found[1]]))
    best.sort(key=lambda x: -x[0])
    return best[:_STEINER_TRIES]


def _fan_bad_polygons(grid: Grid, tri: Grid, trimmed: TrimmedSurface,
                      limits: ValidityLimits, checked: GridValidity) -> Grid:
    """The triangle pattern's last remedy: a face of ``grid`` (four or more nodes) whose
    best split in ``tri`` (its triangulation) still has a corner, a face or a diagonal that
    breaks the contract (``checked``: a narrow gap between two loops, a long cut cell of
    shallow crossings) gets one new interior node, and is split again with it
    (:func:`_steiner_split`) where that raises its smallest angle. Face by face, the best
    splits are tried in turn; one is kept when the grid then breaks the contract at fewer
    spots and at no more of any kind than before. Returns the grid kept (``tri`` where no
    split was)."""
    counts = [len(f) - 2 for f in grid.faces]
    owner = np.repeat(np.arange(grid.n_faces), counts)
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    m = grid.n_edges
    bad: set[int] = set()
    for v in checked.violations:
        faces = list(v.faces)
        if not faces and v.members and v.kind in ("member_angle", "loop_crossing", "outside",
                                                  "member_crossing"):
            ends = {int(x) for k in v.members if k >= m for x in tri.edges[k]}
            if not ends:
                continue
            faces = [f for f, face in enumerate(tri.faces) if len(ends & set(face)) >= 2]
        bad.update(int(owner[f]) for f in faces)
    bad = {f for f in bad if len(grid.faces[f]) >= 4}
    if not bad:
        return tri
    per_face = [list(tri.faces[starts[f]:starts[f + 1]]) for f in range(grid.n_faces)]
    sides = {(min(i, j), max(i, j)) for i, j in grid.edges.tolist()}
    clear = limits.merge_tolerance * float(tri.rod_length)
    n0 = tri.n_nodes
    current, now = tri, checked

    def build(per: list, new_uv: np.ndarray, new_xyz: np.ndarray) -> Grid:
        faces = tuple(tuple(int(x) for x in t3) for ts in per for t3 in ts)
        chords: dict[tuple[int, int], None] = {}
        for t3 in faces:
            for i in range(3):
                e = (min(t3[i], t3[(i + 1) % 3]), max(t3[i], t3[(i + 1) % 3]))
                if e not in sides:
                    chords[e] = None
        pairs = np.asarray(list(chords), np.int64).reshape(-1, 2)
        extra = new_xyz.shape[0]
        return replace(
            tri, report=None,
            xyz=np.concatenate([tri.xyz, new_xyz]), uv=np.concatenate([tri.uv, new_uv]),
            node_roles=np.concatenate([tri.node_roles,
                                       np.full(extra, NODE_INTERIOR, tri.node_roles.dtype)]),
            node_loops=np.concatenate([tri.node_loops,
                                       np.full(extra, -1, tri.node_loops.dtype)]),
            boundary_t=np.concatenate([tri.boundary_t, np.full(extra, np.nan)]),
            fixed=np.concatenate([np.asarray(tri.fixed, bool), np.zeros(extra, bool)]),
            edges=np.concatenate([tri.edges[:m], pairs]),
            edge_roles=np.concatenate([tri.edge_roles[:m],
                                       np.full(pairs.shape[0], EDGE_DIAGONAL,
                                               tri.edge_roles.dtype)]),
            edge_lines=np.concatenate([tri.edge_lines[:m],
                                       np.full(pairs.shape[0], -1, tri.edge_lines.dtype)]),
            faces=faces)

    new_uv, new_xyz = np.zeros((0, 2)), np.zeros((0, 3))
    for f in sorted(bad):
        ring = np.asarray(grid.faces[f], np.intp)
        t = np.asarray(per_face[f], np.intp)
        xyz, uv = np.asarray(current.xyz, float), np.asarray(current.uv, float)
        before = float(np.min(_tri_min_angle(xyz[t[:, 0]], xyz[t[:, 1]], xyz[t[:, 2]])))
        node = n0 + new_xyz.shape[0]
        for quality, c_uv, c_xyz, tris in _steiner_split(ring, uv, xyz, trimmed, clear, xyz,
                                                         float(tri.rod_length)):
            if not quality > before:
                break
            per = list(per_face)
            per[f] = [tuple(node if x < 0 else x for x in t3) for t3 in tris]
            nu, nx = np.concatenate([new_uv, c_uv[None]]), np.concatenate([new_xyz, c_xyz[None]])
            trial = build(per, nu, nx)
            after = validity(trial, trimmed, limits)
            if _better(after, now):
                per_face, new_uv, new_xyz, current, now = per, nu, nx, trial, after
                break
    return current


#: passes of :func:`_flip_bad_diagonals` over the triangles under the contract's angle
_FLIP_ROUNDS = 200


def _flipped(tri: Grid, trimmed: TrimmedSurface, limits: ValidityLimits) -> Grid:
    """The triangle pattern's remedy across cells: a diagonal member (role ``diagonal``, not
    a line or loop member) of a triangle with a corner under the contract's angle is swapped
    for the other diagonal of the two triangles on its sides (a Lawson flip) where that
    raises the smaller of their smallest angles (3D), the two new triangles keep their
    orientation in uv and the new diagonal leaves the domain by no more than
    ``LOOP_CROSSING_DEPTH`` l. Flips go on, worst triangle first, until none helps; where a
    hole joined to a long cell (:meth:`_Mender.connect`) or a cut cell's own split left fans
    of slivers at one corner, the flips gather the corner's small angles into one triangle.
    A line member is swapped the same way where the triangle's third node lies almost on
    it (a corner over ``180 - 3 * min_triangle_angle_deg``: a hole's or the outline's corner
    touching a line) and the triangle's two other sides are diagonals: the line runs through
    that node instead (its two pieces take the line's role), the flat triangle goes. And a
    cut piece (a line member with an end on a loop: a line meeting a loop at a grazing
    angle) is swapped likewise, the new member a diagonal (the line then ends a piece
    earlier, as where :class:`_Mender` removes a cut piece).
    Returns the flipped grid (``tri`` itself where no flip helps)."""
    from gridkit.metrics import LOOP_CROSSING_DEPTH, leave_depth

    xyz, uv = np.asarray(tri.xyz, float), np.asarray(tri.uv, float)
    rod = float(tri.rod_length)
    faces = [tuple(int(x) for x in f) for f in tri.faces]
    if not faces or any(len(f) != 3 for f in faces):
        return tri
    edges = [tuple(int(x) for x in e) for e in tri.edges.tolist()]
    roles = np.asarray(tri.edge_roles).tolist()
    lines = np.asarray(tri.edge_lines).tolist()
    index = {frozenset(e): k for k, e in enumerate(edges)}
    limit = math.radians(limits.min_triangle_angle_deg)
    flat_corner = math.pi - 3.0 * limit
    on_loop = np.asarray(tri.node_roles) != NODE_INTERIOR

    def corner(a: int, c: int, b: int) -> float:
        u, w = xyz[a] - xyz[c], xyz[b] - xyz[c]
        return math.acos(max(-1.0, min(1.0, float(u @ w) / max(
            float(np.linalg.norm(u) * np.linalg.norm(w)), 1e-300))))

    def quality(t: tuple[int, int, int]) -> float:
        a, b, c = t
        return float(_tri_min_angle(xyz[[a]], xyz[[b]], xyz[[c]])[0])

    def signed(t: tuple[int, int, int]) -> float:
        a, b, c = (uv[x] for x in t)
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    side: dict[frozenset, list[int]] = {}
    for f, t in enumerate(faces):
        for i in range(3):
            side.setdefault(frozenset((t[i], t[(i + 1) % 3])), []).append(f)
    angle = [quality(t) for t in faces]
    refused: set[frozenset] = set()
    changed = False
    for _ in range(_FLIP_ROUNDS):
        best = None
        for f in sorted((f for f in range(len(faces)) if angle[f] < limit),
                        key=lambda f: angle[f]):
            t = faces[f]
            for i in range(3):
                a, b, c = t[i], t[(i + 1) % 3], t[(i + 2) % 3]
                key = frozenset((a, b))
                k = index.get(key)
                if k is None or roles[k] == EDGE_BOUNDARY or len(side.get(key, ())) != 2:
                    continue
                through = roles[k] != EDGE_DIAGONAL and corner(a, c, b) > flat_corner and all(
                    roles[index.get(frozenset(e), k)] == EDGE_DIAGONAL for e in ((a, c), (c, b)))
                if roles[k] != EDGE_DIAGONAL and not through and not (on_loop[a] or on_loop[b]):
                    continue
                g = [x for x in side[key] if x != f][0]
                d = [x for x in faces[g] if x != a and x != b][0]
                new = frozenset((c, d))
                if new in index or new in refused:
                    continue
                t1, t2 = (a, d, c), (d, b, c)   # t = (a, b, c) ccw, its neighbour (b, a, d)
                s = signed(t)
                if not (signed(t1) * s > 0 and signed(t2) * s > 0):
                    continue
                gain = min(quality(t1), quality(t2)) - min(angle[f], angle[g])
                if gain > 1e-9 and (best is None or gain > best[0]):
                    best = (gain, f, g, key, (c, d), t1, t2, through)
            if best is not None:
                break
        if best is None:
            break
        _, f, g, key, (c, d), t1, t2, through = best
        new = frozenset((c, d))
        deep = leave_depth(trimmed, uv[[c]], uv[[d]], xyz[[c]], xyz[[d]])[0]
        if deep > LOOP_CROSSING_DEPTH * rod:
            refused.add(new)
            continue
        k = index.pop(key)
        if through:  # the line runs through c: its pieces take its role
            a, b = (int(x) for x in key)
            for e in ((a, c), (c, b)):
                j = index[frozenset(e)]
                roles[j], lines[j] = roles[k], lines[k]
        roles[k], lines[k] = EDGE_DIAGONAL, -1
        edges[k] = (c, d)
        index[new] = k
        for x in (f, g):
            for i in range(3):
                e = frozenset((faces[x][i], faces[x][(i + 1) % 3]))
                side[e] = [y for y in side.get(e, []) if y != x]
        faces[f], faces[g] = t1, t2
        for x in (f, g):
            for i in range(3):
                side.setdefault(frozenset((faces[x][i], faces[x][(i + 1) % 3])), []).append(x)
        angle[f], angle[g] = quality(t1), quality(t2)
        changed = True
    if not changed:
        return tri
    return replace(tri, report=None, edges=np.asarray(edges, np.int64).reshape(-1, 2),
                   edge_roles=np.asarray(roles, tri.edge_roles.dtype),
                   edge_lines=np.asarray(lines, tri.edge_lines.dtype), faces=tuple(faces))


def _better(after: GridValidity, before: GridValidity) -> bool:
    """Whether ``after`` breaks the contract at fewer spots than ``before`` and at no more
    of any kind (the rule by which the mender's last remedies keep a change)."""
    return len(after.violations) < len(before.violations) and not any(
        n > before.counts.get(k, 0) for k, n in after.counts.items())


def _merged_cells(tri: Grid, start: int) -> list[tuple[list[int], tuple[int, ...]]]:
    """The cells that triangle ``start`` of ``tri`` may be merged into, smallest first, each
    as (its triangles, its nodes counter-clockwise in uv as the triangles run): with the
    triangle across each of its diagonal members (role ``diagonal``; a quadrilateral), then
    all the triangles reached from it across diagonal members (the split of one cell of
    the quadrilateral grid, with any node a remedy added inside it); only those that make
    one simple cell (not a ring of triangles round a hole joined to the grid)."""
    faces = tri.faces
    if len(faces[start]) != 3:
        return []
    roles = np.asarray(tri.edge_roles)
    index = {frozenset((int(i), int(j))): k for k, (i, j) in enumerate(tri.edges.tolist())}
    side: dict[frozenset, list[int]] = {}
    for f, t in enumerate(faces):
        if len(t) == 3:
            for i in range(3):
                side.setdefault(frozenset((t[i], t[(i + 1) % 3])), []).append(f)

    def across(f: int) -> list[int]:
        t, out = faces[f], []
        for i in range(3):
            e = frozenset((t[i], t[(i + 1) % 3]))
            k = index.get(e)
            if k is not None and roles[k] == EDGE_DIAGONAL:
                out += [g for g in side.get(e, []) if g != f]
        return out

    cell, todo = {start}, [start]
    while todo:
        for g in across(todo.pop()):
            if g not in cell:
                cell.add(g)
                todo.append(g)
    groups = [{start, g} for g in across(start)] + ([cell] if len(cell) > 2 else [])
    out = []
    for group in groups:
        ring = _cell_ring(faces, group)
        if ring is not None:
            out.append((sorted(group), ring))
    return out


def _across_line(tri: Grid, beside: list[int]) -> list[tuple[list[int], tuple[int, ...]]]:
    """The cell that the triangles ``beside`` a line member of ``tri`` (face indices) make
    without it (a cut piece ending on a tiny hole's ring that runs across the hole's arc,
    which no diagonal of its cells caused), as :func:`_merged_cells` gives cells; none where
    the member does not lie between two triangles."""
    ring = _cell_ring(tri.faces, set(beside)) if len(beside) == 2 else None
    return [] if ring is None else [(sorted(beside), ring)]


def _cell_ring(faces: tuple, cell: set[int]) -> tuple[int, ...] | None:
    """The outline of the triangles ``cell`` (indices into ``faces``), counter-clockwise as
    they run; None where it is not one simple cycle."""
    directed: dict[tuple[int, int], int] = {}
    for f in cell:
        t = faces[f]
        for i in range(3):
            directed[(int(t[i]), int(t[(i + 1) % 3]))] = f
    outer = {a: b for (a, b) in directed if (b, a) not in directed}
    if not outer or len(outer) != len({b for b in outer.values()}):
        return None
    first = next(iter(outer))
    ring = [first]
    while len(ring) <= len(outer):
        nxt = outer.get(ring[-1])
        if nxt is None:
            return None
        if nxt == first:
            break
        ring.append(nxt)
    if len(ring) != len(outer):
        return None
    return tuple(ring)


def _keep_cells(tri: Grid, trimmed: TrimmedSurface, limits: ValidityLimits,
                checked: GridValidity) -> Grid:
    """The triangle pattern's remedy where no split of a cell meets the contract (a cell
    spanning the gap between two loops closer than the merge tolerance, whose every
    diagonal crosses a loop or leaves a sliver; a cut cell at such a gap): some of the
    triangles at the spot become one cell again, judged as a quadrilateral (or polygon) by
    the contract (:func:`_merged_cells`: the triangle with one across a diagonal, or the
    whole split of the quadrilateral grid's cell, any node a remedy added inside it gone
    with its diagonals). Spot by spot, of the merges that break the contract at fewer spots
    and at no more of any kind (:func:`_better`), the one leaving the fewest spots is kept
    (the smaller cell on a tie). Returns the grid kept (``tri`` where none was)."""
    current, now = tri, checked
    tried: set[tuple[int, ...]] = set()
    for _ in range(_SPLIT_TRIES):
        m_roles = np.asarray(current.edge_roles)
        starts: list[int] = []
        crossing: dict[int, list[int]] = {}  # line members across a loop: their triangles
        for v in now.violations:
            starts += [f for f in v.faces if len(current.faces[f]) == 3]
            for k in v.members:
                line = v.kind == "loop_crossing" and m_roles[k] in (EDGE_A, EDGE_B)
                if m_roles[k] != EDGE_DIAGONAL and not line:
                    continue
                a, b = (int(x) for x in current.edges[k])
                beside = [f for f, t in enumerate(current.faces)
                          if len(t) == 3 and a in t and b in t]
                if line:
                    crossing[int(k)] = beside
                else:
                    starts += beside
        spots = ([_merged_cells(current, f) for f in dict.fromkeys(starts)]
                 + [_across_line(current, beside) for beside in crossing.values()])
        found = False
        for cells in spots:
            best = None
            for merged in cells:
                if tuple(sorted(merged[1])) in tried:
                    continue
                tried.add(tuple(sorted(merged[1])))
                trial = _with_cell(current, *merged)
                after = validity(trial, trimmed, limits)
                rank = (len(after.violations), len(merged[1]))
                if _better(after, now) and (best is None or rank < best[0]):
                    best = (rank, trial, after)
            if best is not None:
                _, current, now = best
                found = True
                break
        if not found:
            break
    return current


def _with_cell(tri: Grid, triangles: list[int], ring: tuple[int, ...]) -> Grid:
    """``tri`` with ``triangles`` (face indices) replaced by the one face ``ring`` (nodes,
    counter-clockwise in uv): the diagonal members inside it go, and so does any node left
    with no member (a node a remedy had added inside the cell)."""
    gone = set(triangles)
    on_ring = set(ring)
    sides = {frozenset((ring[i], ring[(i + 1) % len(ring)])) for i in range(len(ring))}
    inner: set[frozenset] = set()
    for f in triangles:
        t = tri.faces[f]
        for i in range(3):
            e = frozenset((int(t[i]), int(t[(i + 1) % 3])))
            if e not in sides:
                inner.add(e)
    edges = np.asarray(tri.edges)
    keep_edge = np.array([frozenset((int(i), int(j))) not in inner for i, j in edges.tolist()])
    faces = [t for f, t in enumerate(tri.faces) if f not in gone] + [ring]
    used = np.zeros(tri.n_nodes, bool)
    used[edges[keep_edge].ravel()] = True
    used[list(on_ring)] = True
    index = np.cumsum(used) - 1
    fixed = np.asarray(tri.fixed, bool)
    return replace(
        tri, report=None, xyz=np.asarray(tri.xyz)[used], uv=np.asarray(tri.uv)[used],
        node_roles=np.asarray(tri.node_roles)[used], node_loops=np.asarray(tri.node_loops)[used],
        boundary_t=np.asarray(tri.boundary_t)[used], fixed=fixed[used],
        edges=index[edges[keep_edge]].astype(edges.dtype),
        edge_roles=np.asarray(tri.edge_roles)[keep_edge],
        edge_lines=np.asarray(tri.edge_lines)[keep_edge],
        faces=tuple(tuple(int(index[x]) for x in t) for t in faces))


def _flip_bad_diagonals(tri: Grid, trimmed: TrimmedSurface, limits: ValidityLimits,
                        checked: GridValidity) -> tuple[Grid, GridValidity]:
    """:func:`_flipped` ``tri``, kept when it breaks the contract at fewer spots and at no
    more of any kind than ``tri`` (``checked``); returns the grid kept and its check."""
    trial = _flipped(tri, trimmed, limits)
    if trial is tri:
        return tri, checked
    after = validity(trial, trimmed, limits)
    return (trial, after) if _better(after, checked) else (tri, checked)


#: where a triangle stays under the contract's angle after the flips, its longest member
#: that is not a loop member (longer than ``_SPLIT_MIN`` l) gets a new node at these
#: fractions of its length, tried in turn (:func:`_split_and_flip`)
_SPLIT_AT = (0.5, 0.35, 0.65)
_SPLIT_MIN = 1.2
#: rounds of :func:`_split_and_flip` (one new node each at most), and the most splits it
#: tries in all (each a check of the whole grid: a grid bad in many places, by design, is
#: not searched at length)
_SPLIT_ROUNDS = 6
_SPLIT_TRIES = 24


def _split_member(tri: Grid, trimmed: TrimmedSurface, k: int, at: float) -> Grid | None:
    """``tri`` with member ``k`` (a line member or a diagonal with a triangle on each side)
    split by a new interior node at the fraction ``at`` of its uv chord (on the surface):
    its two pieces keep its role and line, the new node is joined to the third node of each
    triangle (four triangles for two). None where the member has not two triangles."""
    a, b = (int(x) for x in tri.edges[k])
    faces = [tuple(int(x) for x in f) for f in tri.faces]
    around = [f for f, t in enumerate(faces) if a in t and b in t]
    if len(around) != 2:
        return None
    n = tri.n_nodes
    uv_new = (1.0 - at) * np.asarray(tri.uv[a], float) + at * np.asarray(tri.uv[b], float)
    if not bool(trimmed.contains(uv_new[None])[0]):
        return None
    xyz_new = np.asarray(trimmed.surface.evaluate(uv_new[None]), float).reshape(1, 3)
    others = []
    for f in around:
        t = faces[f]
        i = t.index(a)
        c = [x for x in t if x != a and x != b][0]
        others.append(c)
        if t[(i + 1) % 3] == b:  # (a, b, c) ccw
            faces[f] = (a, n, c)
            faces.append((n, b, c))
        else:  # (b, a, c) ccw
            faces[f] = (b, n, c)
            faces.append((n, a, c))
    edges = np.asarray(tri.edges).copy()
    edges[k] = (a, n)
    extra = np.array([[n, b]] + [[n, c] for c in others], edges.dtype)
    roles = np.concatenate([tri.edge_roles, np.array(
        [tri.edge_roles[k]] + [EDGE_DIAGONAL] * len(others), tri.edge_roles.dtype)])
    lines = np.concatenate([tri.edge_lines, np.array(
        [tri.edge_lines[k]] + [-1] * len(others), tri.edge_lines.dtype)])
    return replace(
        tri, report=None,
        xyz=np.concatenate([tri.xyz, xyz_new]), uv=np.concatenate([tri.uv, uv_new[None]]),
        node_roles=np.concatenate([tri.node_roles, np.full(1, NODE_INTERIOR,
                                                           tri.node_roles.dtype)]),
        node_loops=np.concatenate([tri.node_loops, np.full(1, -1, tri.node_loops.dtype)]),
        boundary_t=np.concatenate([tri.boundary_t, [np.nan]]),
        fixed=np.concatenate([np.asarray(tri.fixed, bool), [False]]),
        edges=np.concatenate([edges, extra]), edge_roles=roles, edge_lines=lines,
        faces=tuple(faces))


def _split_and_flip(tri: Grid, trimmed: TrimmedSurface, limits: ValidityLimits,
                    checked: GridValidity) -> Grid:
    """The triangle pattern's last remedies: the flips of :func:`_flipped`, then, while a
    triangle keeps a corner under the contract's angle (a long cell of shallow crossings or
    around a hole joined to it, whose corner gathers a fan of slivers), its longest member
    that is not a loop member is split by a new node (:func:`_split_member`, at the
    fractions ``_SPLIT_AT``) and the flips run again: the corner then keeps one triangle.
    Each change is kept when the grid then breaks the contract at fewer spots and at no more
    of any kind (:func:`_better`), at most ``_SPLIT_TRIES`` splits tried in all. Returns the
    grid kept."""
    current, now = _flip_bad_diagonals(tri, trimmed, limits, checked)
    rod = float(tri.rod_length)
    tried: set[tuple[int, int]] = set()
    budget = _SPLIT_TRIES
    for _ in range(_SPLIT_ROUNDS):
        bad = sorted((v for v in now.violations if v.kind == "face_angle" and v.faces),
                     key=lambda v: v.value)
        if not bad:
            break
        xyz = np.asarray(current.xyz, float)
        edges = np.asarray(current.edges)
        index = {frozenset((int(i), int(j))): k for k, (i, j) in enumerate(edges.tolist())}
        found = False
        for v in bad:
            t = current.faces[v.faces[0]]
            sides = [index.get(frozenset((t[i], t[(i + 1) % 3]))) for i in range(3)]
            sides = [k for k in sides if k is not None
                     and current.edge_roles[k] != EDGE_BOUNDARY]
            sides.sort(key=lambda k: -float(np.linalg.norm(xyz[edges[k, 0]]
                                                           - xyz[edges[k, 1]])))
            for k in sides[:2]:
                ends = (int(min(edges[k])), int(max(edges[k])))
                if ends in tried or float(np.linalg.norm(
                        xyz[ends[0]] - xyz[ends[1]])) < _SPLIT_MIN * rod:
                    continue
                tried.add(ends)
                for at in _SPLIT_AT:
                    if budget <= 0:
                        return current
                    budget -= 1
                    split = _split_member(current, trimmed, k, at)
                    if split is None:
                        break
                    trial = _flipped(split, trimmed, limits)
                    after = validity(trial, trimmed, limits)
                    if _better(after, now):
                        current, now, found = trial, after, True
                        break
                if found:
                    break
            if found:
                break
        if not found:
            break
    return current

def _annulus_diagonals(xyz: np.ndarray, flat: np.ndarray, outer: np.ndarray,
                       inner: np.ndarray) -> np.ndarray | None:
    """Members ``(k, 2)`` that split the annulus between the cycle ``outer`` and the cycle
    ``inner`` (inside it) into triangles, maximising the smallest triangle angle (3D).

    The annulus is cut open along a bridge from an outer node to an inner node (every pair
    is tried); the polygon that makes (outer once round, the bridge, inner once round the
    other way, the bridge back) is triangulated by the dynamic programme of
    :meth:`gridkit.grid.Grid.triangulate` on its flat positions; the best over bridges wins.
    """
    from gridkit.grid import _best_triangulations

    outer = np.asarray(outer, np.intp)
    inner = np.asarray(inner, np.intp)

    def area(ids: np.ndarray) -> float:
        p = flat[ids]
        return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))

    if area(outer) < 0:
        outer = outer[::-1]
    if area(inner) > 0:
        inner = inner[::-1]  # the hole's ring runs the other way round the annulus
    best: tuple[float, list[tuple[int, int]]] | None = None
    bridges = [(np.roll(outer, -a), np.roll(inner, -b))
               for a in range(outer.size) for b in range(inner.size)]
    rings = [np.concatenate([o, [o[0]], h, [h[0]]]) for o, h in bridges]
    solved = _best_triangulations([flat[r] for r in rings], [xyz[r] for r in rings])
    for (o, h), ring, found in zip(bridges, rings, solved, strict=True):
        if found is None:
            continue
        quality, _, chords = found
        pairs = {(min(int(ring[i]), int(ring[j])), max(int(ring[i]), int(ring[j])))
                 for i, j in chords}
        pairs.add((min(int(o[0]), int(h[0])), max(int(o[0]), int(h[0]))))
        pairs = {p for p in pairs if p[0] != p[1]}
        if best is None or quality > best[0]:
            best = (quality, sorted(pairs))
    if best is None:
        return None
    return np.array(best[1], np.int64).reshape(-1, 2)


def _cycles(nxt: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The cycles of the permutation ``nxt (k,)``, numbered in the order of their smallest
    element, each walked from it along ``nxt``: the walk ``(k,)`` (cycle after cycle), the
    cycle of each element of the walk ``(k,)`` and the number of cycles.

    The cycles are the components of the graph ``h -> nxt[h]`` (scipy's connected
    components); the place of each element along its cycle comes from list ranking by
    pointer jumping (each round doubles the steps known; rounds grow as the log of the
    longest cycle), so time grows as ``k log k`` at most, in numpy.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    k = nxt.size
    every = np.arange(k)
    graph = csr_matrix((np.ones(k, np.int8), (every, nxt)), shape=(k, k))
    n_cycles, component = connected_components(graph, directed=True, connection="weak")
    _, smallest = np.unique(component, return_index=True)     # each component's first element
    rank = np.empty(n_cycles, np.int64)
    rank[np.argsort(smallest, kind="stable")] = np.arange(n_cycles)
    label = rank[component]
    root = np.zeros(k, bool)
    root[smallest] = True
    # steps from each cycle's smallest element: list ranking along the reversed permutation
    ahead = np.empty(k, np.int64)
    ahead[nxt] = every                                          # the element before each
    ahead[root] = every[root]
    steps = (~root).astype(np.int64)
    longest = int(np.bincount(label).max())
    for _ in range(max(longest - 1, 1).bit_length()):
        steps += steps[ahead]
        ahead = ahead[ahead]
    walk = np.lexsort((steps, label))
    return walk, label[walk], int(n_cycles)


def _faces(flat: np.ndarray, uv: np.ndarray, edges: np.ndarray, erole: np.ndarray,
           eline: np.ndarray) -> list[tuple[int, ...]]:
    """Bounded faces of the planar graph in the flat plane, returned counter-clockwise in uv.

    Half-edges around each node are sorted by angle; the face to the left of ``u -> v`` goes
    on along the edge leaving ``v`` next clockwise after ``v -> u``. Cycles of positive flat
    area with distinct nodes are faces, except the cycle inside a hole (only boundary members
    of that hole). A face is reversed where the flattening flips orientation relative to uv.
    """
    m = edges.shape[0]
    if m == 0:
        return []
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    d = flat[dst] - flat[src]
    ang = np.arctan2(d[:, 1], d[:, 0])
    order = np.lexsort((ang, src))
    pos = np.empty(2 * m, np.int64)
    pos[order] = np.arange(2 * m)
    cnt = np.bincount(src, minlength=flat.shape[0])
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    twin = (np.arange(2 * m) + m) % (2 * m)
    v = src[twin]
    nxt = order[start[v] + (pos[twin] - start[v] - 1) % cnt[v]]
    hs, lab, n_cycles = _cycles(nxt)
    size = np.bincount(lab, minlength=n_cycles)

    def area(p: np.ndarray) -> np.ndarray:
        a, b = p[src[hs]], p[dst[hs]]
        return np.bincount(lab, a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1], minlength=n_cycles)

    area_flat, area_uv = area(flat), area(uv)
    # distinct nodes per cycle
    key = np.lexsort((src[hs], lab))
    dup = (lab[key][1:] == lab[key][:-1]) & (src[hs][key][1:] == src[hs][key][:-1])
    repeated = np.bincount(lab[key][1:][dup], minlength=n_cycles) > 0
    ek = hs % m
    not_boundary = np.bincount(lab, erole[ek] != EDGE_BOUNDARY, minlength=n_cycles)
    line_min = np.full(n_cycles, np.iinfo(np.int64).max)
    line_max = np.full(n_cycles, np.iinfo(np.int64).min)
    np.minimum.at(line_min, lab, eline[ek])
    np.maximum.at(line_max, lab, eline[ek])
    hole = (not_boundary == 0) & (line_min == line_max) & (line_min >= 1)
    good = (size >= 3) & (area_flat > 0) & ~repeated & ~hole
    bounds = np.concatenate([[0], np.cumsum(size)]).tolist()
    forward = (area_uv > 0).tolist()
    nodes = src[hs].tolist()
    out = []
    for c in np.flatnonzero(good).tolist():
        face = nodes[bounds[c]: bounds[c + 1]]
        out.append(tuple(face) if forward[c] else tuple(face[::-1]))
    return out


# ----------------------------------------------------------------------------------------
# the entry point
# ----------------------------------------------------------------------------------------
def _guides_apart(a: NurbsCurve, b: NurbsCurve) -> float:
    """The angle (degrees, 0-90) between two flat guides where they cross: the angle between
    their tangents there (their end-to-end chords would misjudge curved guides); between their
    chords when they do not cross."""
    import shapely

    pa = a.evaluate(np.linspace(*a.domain, 513))
    pb = b.evaluate(np.linspace(*b.domain, 513))
    la, lb = shapely.LineString(pa), shapely.LineString(pb)
    meet = np.asarray(shapely.get_coordinates(shapely.intersection(la, lb)), float)

    def unit(d: np.ndarray) -> np.ndarray:
        return d / max(float(np.linalg.norm(d)), 1e-300)

    def tangent(points: np.ndarray, at: Any) -> np.ndarray:
        k = int(np.argmin(row_norms(points - np.asarray(at, float))))
        k = min(max(k, 1), points.shape[0] - 2)
        return unit(points[k + 1] - points[k - 1])

    if meet.shape[0] == 0:  # they cross beyond their ends: their chords' directions
        cos = abs(float(np.dot(unit(pa[-1] - pa[0]), unit(pb[-1] - pb[0]))))
    else:
        cos = abs(float(np.dot(tangent(pa, meet[0]), tangent(pb, meet[0]))))
    return math.degrees(math.acos(min(cos, 1.0)))


def crossing_angles(grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Where the two families of a quadrilateral grid cross, and at what angle (3D).

    At every interior node with two members of each family, each at least half the rod
    length long (a regular crossing), the smallest angle between one of its a members and one
    of its b members, folded into [0, 90] degrees: the corner of the rhombi there. A grid
    with no regular crossing (guides so close in direction that each pair of lines crosses
    once, near a loop) is measured at every interior node where members of both families
    (at least half the rod length) meet.

    Returns
    -------
    angle_deg : (k,) float
    node : (k,) int
        The nodes (regular crossings, or the meetings above where there is none; empty for a
        single-family grid).
    """
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    roles = np.asarray(grid.edge_roles)
    xyz = np.asarray(grid.xyz, float)
    n = xyz.shape[0]
    dirs = []
    long_enough = grid.edge_lengths() >= 0.5 * grid.rod_length
    for role in (EDGE_A, EDGE_B):
        e = edges[(roles == role) & long_enough]
        node = np.concatenate([e[:, 0], e[:, 1]])
        other = np.concatenate([e[:, 1], e[:, 0]])
        order = np.argsort(node, kind="stable")
        node, other = node[order], other[order]
        count = np.bincount(node, minlength=n)
        rank = np.arange(node.size) - np.searchsorted(node, node)
        d = xyz[other] - xyz[node]
        d /= np.maximum(row_norms(d), 1e-300)[:, None]
        padded = np.full((n, 2, 3), np.nan)
        keep = rank < 2
        padded[node[keep], rank[keep]] = d[keep]
        dirs.append((padded, count))
    (da, ca), (db, cb) = dirs
    inside = np.asarray(grid.node_roles) == NODE_INTERIOR
    regular = np.flatnonzero((ca == 2) & (cb == 2) & inside)
    if regular.size == 0:
        # no line of either family runs through a crossing (guides so close in direction
        # that each pair of lines crosses once, near a loop: campaign roof 8862 weights,
        # 10.3 deg): the interior nodes where members of both families meet
        regular = np.flatnonzero((ca >= 1) & (cb >= 1) & inside)
        if regular.size == 0:
            return np.zeros(0), np.zeros(0, np.intp)
    cos = np.abs(np.einsum("nid,njd->nij", da[regular], db[regular]))
    cos = np.where(np.isnan(cos), -1.0, cos)  # (a node with one member of a family)
    angle = np.degrees(np.arccos(np.clip(cos.max(axis=(1, 2)), 0.0, 1.0)))
    return angle, regular


def _check_crossing(grid: Grid, pattern: str, limits: Any) -> dict[str, Any] | None:
    """The shallowest crossing of the two families: refused under the pattern's smallest
    face angle (its faces could not meet the validity contract), a
    :class:`GuideCrossingWarning` under :data:`SHALLOW_CROSSING_DEG`. Returns the record of
    ``GenerateReport.crossing`` (None for a single family)."""
    angle, node = crossing_angles(grid)
    if angle.size == 0:
        return None
    k = int(np.argmin(angle))
    theta, at = float(angle[k]), grid.xyz[node[k]]
    rod = grid.rod_length
    implied = rod / max(math.sin(math.radians(theta)), 1e-300)
    lines = isin(np.asarray(grid.edge_roles), (EDGE_A, EDGE_B))
    longest = float(grid.edge_lengths()[lines].max(initial=0.0))
    where = _at(at)
    hard = (limits.min_triangle_angle_deg if pattern == "triangle"
            else limits.min_quad_angle_deg)
    if theta < hard:
        raise GuideError(
            f"the guide-lines cross at {theta:.1f} deg on the surface near {where}, under the "
            f"{hard:g} deg that a {pattern} grid's faces need; members along them would run "
            f"up to {implied:.3g} m ({implied / rod:.2g} l): draw the two guides further apart "
            f"in direction (at least {max(hard, SHALLOW_CROSSING_DEG):g} deg"
            + ("" if hard > SHALLOW_CROSSING_DEG else " for even members") + ")")
    record = {"min_deg": theta, "node": int(node[k]), "implied_member_m": implied,
              "longest_member_m": longest, "shallow": theta < SHALLOW_CROSSING_DEG}
    if theta < SHALLOW_CROSSING_DEG:
        _warn(GuideCrossingWarning(
            f"the guide-lines cross at {theta:.1f} deg on the surface near {where} (under "
            f"{SHALLOW_CROSSING_DEG:g} deg): members along them run up to {implied:.3g} m "
            f"({implied / rod:.2g} l) there, l / sin(angle); the longest a/b member is "
            f"{longest:.3g} m"))
    return record


def generate(trimmed: TrimmedSurface | NurbsSurface,
             guides: GuideLike | Sequence[GuideLike], rod_length: float,
             pattern: str = "quad", *, flattening: Flattening | None = None,
             flattening_method: str | None = None, resolution: tuple[int, int] | None = None,
             merge_tolerance: float = 0.3, max_nodes: int = 200_000,
             guide_smoothing: str | float = "auto",
             validity_limits: ValidityLimits | None = None) -> Grid:
    """Generate a structural grid on a trimmed surface from one or two guide-lines.

    Parameters
    ----------
    trimmed : gridkit.trim.TrimmedSurface or gridkit.nurbs.NurbsSurface
        The surface with its outer loop and holes (a bare surface means its whole domain).
    guides : Guide, NurbsCurve, (k, 2) array, or a sequence of one or two of them
        Designer guide-lines; bare curves / arrays are in uv. Two guides give the
        quadrilateral pattern (crossings of the two families), one guide the single-family
        pattern.
    rod_length : float
        Target member length l (m), > 0.
    pattern : {"quad", "triangle"}
        "triangle" returns the same grid with one diagonal per quadrilateral
        (:meth:`Grid.triangulate`; a quadrilateral that the shorter diagonal would split into a
        flat triangle gets the other one). A cell at a loop no split of which meets the
        validity contract (across a gap between two loops closer than the merge tolerance,
        beside a tiny hole's three-node ring) stays a quadrilateral, judged as one.
    flattening : gridkit.flattening.Flattening, optional
        Reuse a flattening of ``trimmed``; computed with ``resolution`` and
        ``flattening_method`` when omitted.
    flattening_method : str, optional
        The flattening method, a key of :data:`gridkit.flattening.METHODS` (``"equal_area"``,
        the paper's, by default, or ``"lscm"``). With ``flattening`` given it must name that
        flattening's method (or be None).
    resolution : (N, M), optional
        Lattice resolution for :func:`gridkit.flattening.flatten`.
    merge_tolerance : float
        Members shorter than ``merge_tolerance * l`` (3D) are removed by merging their end
        nodes (the paper merges vertices near the boundary to avoid short rods). The default
        0.3 removes the slivers where a line passes close to a boundary crossing or a corner,
        yet never merges two regular nodes (those are about l apart); it must be < 0.5.
    max_nodes : int
        Refuse (before generating) when the estimated node count, flattened area / l^2 plus
        boundary length / l, exceeds this.
    guide_smoothing : "auto", 0 or float
        ``"auto"`` (the default): the guides are advanced as mapped into the flat plane, and
        only if an offset folds inside the domain are the mapped uv / xyz guides replaced by
        least-squares cubics with knots 1/8, then 1/4, then 1/2 of their length apart
        (:data:`gridkit.guides.SMOOTHING_LADDER`), the first step at which none folds; a
        :class:`gridkit.guides.GuideSmoothingWarning` names each smoothed guide, its knot
        spacing and its largest deviation (m) from the mapped guide (``grid.report`` holds
        them). ``0``: never smooth (a fold raises).
        A knot spacing ``h > 0`` (m): every guide is smoothed with knots ``h`` apart.

    Returns
    -------
    Grid
        Nodes on the surface (``xyz = surface.evaluate(uv)``), boundary nodes exactly on their
        loops (``uv = loop.evaluate(boundary_t)``), faces counter-clockwise in uv. Its
        ``report`` is a :class:`GenerateReport`: the flattening used, what smoothing was done
        to the guides, and the guides as mapped and as advanced in the flat plane.

    Warns
    -----
    GuideSmoothingWarning
        When ``"auto"`` smoothed the guides.

    Raises
    ------
    GenerateError
        Bad rod length (not positive and finite, larger than the domain, or so small that
        the node estimate exceeds ``max_nodes``), pattern, merge tolerance or max_nodes; a
        flattening that is not a Flattening or is of another surface; an empty grid.
    GuideError
        Degenerate guides, guides outside the domain, nearly parallel guides (< 10 deg),
        offsets that fold inside the domain (:class:`gridkit.guides.GuideFoldError`; with
        ``"auto"``: even after the coarsest smoothing, reported for the guides as mapped).

    Notes
    -----
    Choices where the paper is silent:

    - ``rod_length`` is the spacing of the lines of a family (the paper advances by l). In
      the quadrilateral pattern the members along a line are ``l / sin(angle)`` long where
      the families cross at ``angle``; guides at right angles give members of length l.
    - Trimming (Fig 17): lines are cut at every loop; a line exactly tangent to a loop, or
      running along it, is moved off it by 1e-5 l so the tangency is not a crossing.
    - Boundary nodes are the crossings, refined on the uv loop by bisection, plus a NODE_CORNER
      node at every loop corner turning more than ``CORNER_ANGLE_DEG``, plus equal divisions
      of any gap along a loop longer than 1.5 l; boundary members join them all round.
    - Short rods: nodes closer than ``merge_tolerance * l`` are merged (interior into boundary,
      boundary into corner, two boundary nodes of a loop at their mid parameter, two interior
      nodes at their midpoint); line members then lying on a boundary, crossing another
      member, or still shorter than the tolerance are dropped. A loop keeps at least three
      nodes: when two close nodes of a three-node loop merge, the node freed of its lines
      (re-attached to the merged node) moves along the loop, and the loop's line-free nodes
      are spread equally between its line ends and corners. Boundary members are never
      dropped: the only members left shorter than the tolerance are loop sides between two
      corners, and the sides of a loop too small to be framed by three members of at least
      the tolerance (circumference under about 3 x the tolerance, e.g. a 0.8 m x 0.6 m hole
      at l = 4 m), which keeps its three nodes however close.
    - Single-family pattern: dividing points are joined to the nearest dividing point of each
      neighbouring line (rungs, EDGE_B); points with no neighbouring line on one side (the
      strip along a boundary) are joined to the nearest boundary node on that side.
    - Guide smoothing (``"auto"``): the flattening is piecewise bilinear and a doubly curved
      roof bends the image of a uv line locally (the British Museum diagonals map to lines
      within 0.4 m of straight, with radii of curvature down to 20-60 m over a few metres near
      the Reading Room), so offsets of tens of metres fold. Only guides given in uv or xyz
      (mapped ones) are smoothed automatically: a guide given in the flat plane is the
      designer's exact curve and a fold of it is reported. When one mapped guide folds, every
      mapped guide takes the same step of the ladder, so the two families are treated alike.
      A guide whose own offsets fold on the surface (its geodesic curvature over one member)
      is refused unless a curve within ``merge_tolerance * l`` of it does not fold and gives
      a grid that meets the validity contract; then that curve is used (warned).

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> roof = builtin_surface("relaxation_example")          # 40 m x 30 m, uv = plan metres
    >>> diagonals = [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]]
    >>> grid = generate(roof, diagonals, 4.0)
    >>> grid.n_nodes, grid.n_edges, grid.report.flattening.method
    (92, 175, 'equal_area')
    >>> generate(roof, diagonals, 4.0, flattening_method="lscm").n_nodes
    94
    >>> triangles = generate(roof, diagonals, 4.0, pattern="triangle")
    >>> all(len(face) == 3 for face in triangles.faces), triangles.n_nodes == grid.n_nodes
    (True, True)
    """
    grid, records = _generate(
        trimmed, guides, rod_length, pattern, flattening=flattening,
        flattening_method=flattening_method, resolution=resolution,
        merge_tolerance=merge_tolerance, max_nodes=max_nodes, guide_smoothing=guide_smoothing,
        validity_limits=validity_limits)
    _warn_smoothing(records, guide_smoothing)
    return grid


@dataclass(frozen=True)
class GenerateReport:
    """What :func:`generate` did besides the grid: ``generate(...).report``.

    Attributes
    ----------
    flattening : Flattening
        The flattening the grid was generated on (given, or computed).
    guide_smoothing : mapping or None
        None when no guide was smoothed, else ``{"knot_spacing_m": [...],
        "max_deviation_m": [...]}``, one entry per guide (0.0 for a guide left as mapped): the
        knot spacing used (m) and the largest distance (m) between the smoothed and the mapped
        guide in the flat plane (what ``metrics.json`` records as ``guide_smoothing``).
    mapped_guides : tuple of NurbsCurve
        The guides as mapped into the flat plane (``Guide.to_flat``), 2D, m.
    flat_guides : tuple of NurbsCurve
        The curves actually advanced (smoothed or as mapped), 2D, m.
    crossing : mapping or None
        Two guides: the shallowest crossing of the two families on the surface
        (:func:`crossing_angles`): ``min_deg``, ``node``, ``implied_member_m`` (l / sin of it),
        ``longest_member_m`` (the longest a/b member), ``shallow`` (under
        :data:`SHALLOW_CROSSING_DEG`, warned); None for one guide.
    validity : GridValidity
        The grid checked against the validity contract (:func:`gridkit.metrics.validity`,
        with ``validity_limits``).
    """

    flattening: Flattening
    guide_smoothing: Mapping[str, list[float]] | None
    mapped_guides: tuple[NurbsCurve, ...]
    flat_guides: tuple[NurbsCurve, ...]
    crossing: Mapping[str, Any] | None = None
    validity: GridValidity | None = None


def _warn(warning: Warning) -> None:
    """Issue ``warning`` attributed to the first caller outside the gridkit package
    (``gridkit.generate(...)`` may go through the module's ``__call__``)."""
    package = os.path.dirname(os.path.abspath(__file__)) + os.sep
    level, frame = 1, sys._getframe(0)
    while frame is not None and frame.f_code.co_filename.startswith(package):
        frame, level = frame.f_back, level + 1
    warnings.warn(warning, stacklevel=level)


def _warn_smoothing(records: list[Any], smoothing: str | float) -> None:
    """The GuideSmoothingWarning of an "auto" smoothing."""
    if smoothing != "auto" or not any(r.smoothed for r in records):
        return
    labels = [f"guide {k}" for k in range(len(records))]
    _warn(GuideSmoothingWarning(_smoothing_message(labels, records)))


def _generate(trimmed: TrimmedSurface | NurbsSurface, guides: Any, rod_length: float,
              pattern: str, *, flattening: Flattening | None, flattening_method: str | None,
              resolution: tuple[int, int] | None, merge_tolerance: float, max_nodes: int,
              guide_smoothing: str | float, validity_limits: ValidityLimits | None = None
              ) -> tuple[Grid, list[Any]]:
    """The work of :func:`generate`: the grid (with its report) and the smoothing records."""
    rod = length(rod_length, "rod_length", GenerateError)
    choice(pattern, "pattern", _PATTERNS, GenerateError)
    tol = number(merge_tolerance, "merge_tolerance", GenerateError, minimum=0.0, maximum=0.5,
                 unit="a fraction of the rod length")
    if validity_limits is None:
        limits = ValidityLimits(merge_tolerance=tol) if 0.0 < tol < 0.5 else ValidityLimits()
    elif isinstance(validity_limits, ValidityLimits):
        limits = validity_limits
    else:
        raise GenerateError(f"validity_limits must be a gridkit.metrics.ValidityLimits or None, "
                            f"got {type(validity_limits).__name__}")
    integer(max_nodes, "max_nodes", GenerateError, minimum=1)
    try:
        smoothing = check_guide_smoothing(guide_smoothing)
    except GuideError as exc:
        raise GenerateError(str(exc)) from None
    guide_list = _as_guides(guides)
    from gridkit.nurbs import NurbsSurface
    from gridkit.trim import TrimmedSurface

    if isinstance(trimmed, NurbsSurface):
        trimmed = TrimmedSurface(trimmed)               # the whole domain, no holes
    if not isinstance(trimmed, TrimmedSurface):
        raise GenerateError(f"generate needs a TrimmedSurface (or a NurbsSurface), got "
                            f"{type(trimmed).__name__}")
    for name, at_0, at_1, lo, hi in trimmed.seams():
        other = "v" if name == "u" else "u"
        raise GenerateError(
            f"the surface is closed across its seam {name} = {at_0:.6g} / {at_1:.6g} and the "
            f"trimmed domain runs along both sides of it ({other} in [{lo:.6g}, {hi:.6g}]): "
            f"gridkit grids open faces only (a grid cut along the seam would put two loops "
            f"of nodes on one curve); split the face along a line the design allows, or trim "
            f"it short of a full turn")

    from gridkit.flattening import DEFAULT_METHOD, METHODS, Flattening, flatten

    if flattening_method is not None:
        choice(flattening_method, "flattening_method", METHODS, FlattenError)
    if flattening is None:
        method = flattening_method or DEFAULT_METHOD
        flattening = _memo(trimmed, ("flattening", resolution, method), None,
                           lambda: flatten(trimmed, resolution=resolution, method=method))
    else:
        if not isinstance(flattening, Flattening):
            raise GenerateError(f"flattening must be a Flattening (from gridkit.flattening."
                                f"flatten) or None, got {type(flattening).__name__}")
        if not (flattening.surface == trimmed.surface):
            raise GenerateError("the flattening given is of another surface; flatten this "
                                "TrimmedSurface (or leave flattening=None)")
        if flattening_method is not None and flattening_method != flattening.method:
            raise GenerateError(f"flattening_method {flattening_method!r} differs from the "
                                f"method of the flattening given ({flattening.method!r}); "
                                "give one of the two")
    surface = trimmed.surface
    curves = list(trimmed.loops)

    # node-count estimate from a coarse sample, before anything proportional to 1 / l
    coarse = _memo(trimmed, ("coarse loops", id(flattening)), flattening,
                   lambda: [_sample_loop(c, flattening, 64) for c in curves])
    area = abs(_ring_area(coarse[0].flat)) - sum(abs(_ring_area(lp.flat)) for lp in coarse[1:])
    perimeter = sum(float(lp.arc[-1]) for lp in coarse)
    estimate = max(area, 0.0) / rod / rod + perimeter / rod      # inf for absurdly small l
    span = float(np.hypot(*np.ptp(np.concatenate([lp.flat for lp in coarse]), axis=0)))
    if rod > span:
        raise GenerateError(f"rod_length {rod} m is larger than the trimmed domain "
                            f"({span:.4g} m across); use a rod length below {span:.4g} m")
    if estimate > max_nodes:
        raise GenerateError(f"rod_length {rod} m would give about {estimate:.3g} nodes on this "
                            f"surface (flattened area {area:.4g} m^2), more than max_nodes = "
                            f"{max_nodes}; use a rod length of at least "
                            f"{math.sqrt(max(area, 0.0) / max_nodes):.3g} m or raise max_nodes")

    counts = tuple(int(min(max(math.ceil(_LOOP_DENSITY * lp.arc[-1] / rod), 64), 200_000))
                   for lp in coarse)
    loops = _memo(trimmed, ("loops", id(flattening), counts), flattening,
                  lambda: [_sample_loop(c, flattening, count)
                           for c, count in zip(curves, counts, strict=True)])
    tight = _memo(trimmed, ("frameable", limits.merge_tolerance * rod, rod), None,
                  lambda: _check_frameable(surface, curves, limits.merge_tolerance * rod, rod))
    import shapely

    polygon = shapely.Polygon(loops[0].flat, [lp.flat for lp in loops[1:]])
    allpts = np.concatenate([lp.flat for lp in loops])
    region = (*column_min(allpts), *column_max(allpts))

    flat_guides = []
    for k, g in enumerate(guide_list):
        try:
            gf = g.to_flat(flattening)
        except GuideError as exc:
            raise GuideError(f"guide {k}: {exc}") from None
        pts = gf.evaluate(np.linspace(*gf.domain, 257))
        if not shapely.intersects(shapely.LineString(pts), polygon):
            raise GuideError(f"guide {k} lies entirely outside the trimmed domain (outside the "
                             "outer boundary or inside a hole); draw it across the surface")
        flat_guides.append(gf)
    if len(flat_guides) == 2:
        apart = _guides_apart(flat_guides[0], flat_guides[1])
        if apart < _MIN_GUIDE_ANGLE_DEG:
            raise GuideError(f"the two guides are nearly parallel ({apart:.1f} deg "
                             "apart); the quadrilateral pattern needs two directions at "
                             f"least {_MIN_GUIDE_ANGLE_DEG:.0f} deg apart")

    families: list[GuideFamily]
    families, records = _advance_guides(
        flat_guides, rod, region, domain=polygon, guide_smoothing=smoothing,
        smoothable=[g.space != "flat" for g in guide_list],
        labels=[f"guide {k}" for k in range(len(flat_guides))],
        design=[functools.partial(g.surface_curvature, flattening) for g in guide_list],
        absorb_deviation=tol * rod)
    lines = [_clear_loops(f.polylines(), loops, polygon, rod) for f in families]
    crossings = _trim(lines, loops, polygon, flattening, rod)

    builder = _Builder()
    if len(families) == 2:
        _quad_pattern(builder, lines, crossings)
    else:
        context = _single_pattern(builder, lines[0], crossings[0], loops, polygon, rod)
    _frame_loops(builder, loops, flattening, rod)
    if len(families) == 1:
        _boundary_rungs(builder, context, lines[0], loops, polygon, rod)

    state = _State(builder, loops, flattening, surface)
    state.merge_short(tol * rod)
    state.drop_slivers(max(0.5 * tol, 1e-3) * rod)
    state.drop_crossings()
    state.drop_short_lines(tol * rod)
    mender = _Mender(state, rod, limits, trimmed) if tol > 0 else None
    grid = (mender.run(lambda: _assemble_state(state, rod), triangles=pattern == "triangle")
            if mender is not None else _assemble(state, rod))
    if grid.n_edges == 0:
        raise GenerateError("generation produced no members; the rod length is larger than "
                            "the trimmed domain")
    try:
        crossing = _check_crossing(grid, pattern, limits) if len(families) == 2 else None
    except GuideError as exc:  # the smoothing that absorbed a fold made the crossing shallow
        _refuse_absorbed_fold(records, str(exc), tol * rod)
        raise
    smoothing_report = None
    if any(r.smoothed for r in records):
        smoothing_report = {"knot_spacing_m": [r.knot_spacing for r in records],
                            "max_deviation_m": [r.max_deviation for r in records]}
    quads = grid
    if pattern == "triangle":
        grid = (mender.run_triangles(lambda: _assemble_state(state, rod))
                if mender is not None else _triangulate(grid, trimmed))
    checked = (mender.validity_of(grid) if mender is not None
               else validity(grid, trimmed, limits))
    _refuse_tight_corner(grid, checked, tight, rod)
    if pattern == "triangle" and crossing is not None and not checked.valid:
        shallow = _shallow_breach(quads, grid, checked, limits)
        if shallow:
            _refuse_absorbed_fold(records, shallow, tol * rod)
            raise GuideError(shallow)
    if not checked.valid:
        _refuse_absorbed_fold(records, checked.violations[0].message, tol * rod)
    report = GenerateReport(flattening=flattening, guide_smoothing=smoothing_report,
                            mapped_guides=tuple(flat_guides),
                            flat_guides=tuple(r.curve for r in records),
                            crossing=crossing, validity=checked)
    if not checked.valid:
        _warn(GridValidityWarning(f"generate: {checked.summary()}"))
    return grid.with_report(report), records


def _memo(trimmed: TrimmedSurface, key: tuple[Any, ...], owner: Any, build: Any) -> Any:
    """``build()`` kept with ``trimmed`` under ``key`` and ``owner`` (the flattening it was
    made from, or None): what a designer's regenerations of one surface share (its
    flattening, the loops sampled in it, the frameability of its holes) is made once
    (:meth:`gridkit.trim.TrimmedSurface._memo`). A key that cannot be hashed (a resolution
    given as a list, say) is built every time."""
    try:
        hash(key)
    except TypeError:
        return build()
    return trimmed._memo(key, owner, build)


def _frame_spacing(surface: NurbsSurface, curve: NurbsCurve, count: int = 600
                   ) -> tuple[float, float]:
    """``(spacing, length)`` (m, 3D): the largest distance that three nodes on a loop can
    keep from one another (the best of 60 placements a third of the loop's length apart),
    and the loop's length."""
    t = np.linspace(*curve.domain, count + 1)
    xyz = np.asarray(surface.evaluate(curve.evaluate(t)), float)
    arc = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(xyz, axis=0)))])
    total = float(arc[-1])
    if not total > 0:
        return 0.0, 0.0
    start = np.linspace(0.0, total / 3.0, 60, endpoint=False)
    at = np.mod(start[:, None] + total * np.array([0.0, 1 / 3, 2 / 3])[None, :], total)
    p = np.stack([np.column_stack([np.interp(at[:, k], arc, xyz[:, d]) for d in range(3)])
                  for k in range(3)], axis=1)                                  # (60, 3, 3)
    gaps = np.stack([row_norms(p[:, 0] - p[:, 1]),
                     row_norms(p[:, 1] - p[:, 2]),
                     row_norms(p[:, 2] - p[:, 0])], axis=1)
    return float(gaps.min(axis=1).max()), total


def _check_frameable(surface: NurbsSurface, curves: list[NurbsCurve], tolerance: float,
                     rod: float) -> list[tuple[Any, ...]]:
    """Refuse a hole too small to be framed: three nodes on it (the fewest a loop has) could
    not keep the merge tolerance from one another, so its members would be shorter than
    the tolerance and its nodes closer than it (the validity contract). Returns the tight
    spots, refused by :func:`generate` only where the grid breaks the contract near them:
    two sharp corners of one loop (turning more than ``CORNER_ANGLE_DEG``) closer than the
    tolerance (:func:`_close_corners`: merged into one node), the sharp corners of one loop
    closer than the tolerance to another loop (:func:`_tight_corners`) and two loops closer
    than it (:func:`_close_loops`)."""
    loop_corners: list[np.ndarray] = []
    for curve in curves:
        knots = np.asarray(curve.knots)
        t0, t1 = curve.domain
        values, counts = np.unique(knots[(knots > t0) & (knots < t1)], return_counts=True)
        cand = np.concatenate([[t0], values[counts >= curve.degree]])
        if cand.size < 2:
            loop_corners.append(np.zeros((0, 3)))
            continue
        h = 1e-6 * (t1 - t0)
        pm, pc, pp = (np.asarray(surface.evaluate(curve.evaluate(x)), float) for x in
                      (np.where(cand == t0, t1 - h, cand - h), cand, np.minimum(cand + h, t1)))
        d1, d2 = pc - pm, pp - pc
        turn = np.degrees(np.arctan2(row_norms(np.cross(d1, d2)),
                                     np.einsum("ij,ij->i", d1, d2)))
        corners = pc[turn > CORNER_ANGLE_DEG]
        if corners.shape[0] > 1:  # the two ends of a side collapsed to a point (a pole, a
            # cone's apex) are one corner: merge_short makes them one node
            apart = row_norms(corners - np.roll(corners, 1, axis=0))
            corners = corners[apart > 1e-6 * tolerance] if np.any(
                apart > 1e-6 * tolerance) else corners[:1]
        loop_corners.append(corners)
    dense = _dense_loops(surface, curves)           # one sample of the loops for both checks
    tight = _close_corners(curves, loop_corners, tolerance, rod)
    tight += _tight_corners(surface, curves, loop_corners, tolerance, rod, dense)
    tight += _narrow_corners(loop_corners, tolerance, rod, dense)
    tight += _close_loops(surface, curves, tolerance, rod, dense=dense)
    for k, curve in enumerate(curves[1:], start=1):
        spacing, size = _frame_spacing(surface, curve)
        if spacing < tolerance:
            raise GenerateError(
                f"hole {k} is too small to be framed: three nodes on it can be at most "
                f"{spacing:.3g} m apart, less than the merge tolerance {tolerance:.3g} m "
                f"({tolerance / rod:.3g} of the rod length {rod:.4g} m), about {size:.3g} m "
                f"round; enlarge or remove the hole, or lower merge_tolerance to "
                f"{math.floor(100 * spacing / rod) / 100:g} or less")
    return tight


def _dense_loops(surface: NurbsSurface, curves: list[NurbsCurve], samples: int = 2001
                 ) -> list[np.ndarray]:
    """Each loop (``curves``, uv) at ``samples`` points equally spaced in its parameter, on
    ``surface`` ((samples, 3) m each)."""
    return [np.asarray(surface.evaluate(c.evaluate(np.linspace(*c.domain, samples))), float)
            for c in curves]


def _close_corners(curves: list[NurbsCurve], loop_corners: list[np.ndarray], tolerance: float,
                   rod: float) -> list[tuple[np.ndarray, float, str, str]]:
    """The pairs of consecutive sharp corners of one loop (``loop_corners[k]``, (n_k, 3) m,
    on the surface) closer than the merge tolerance, each as ``(spot (3,) m, gap m, the
    refusal's message, its remedy)``: the spot is the midpoint of the two corners.

    Each corner starts as a node, so the member between two such corners would be shorter
    than the tolerance; :meth:`_State.merge_short` merges them into one node (the sharper
    corner stays, the loop member runs as a chord past the other), as it merges any two
    nodes that close. :func:`generate` refuses the design only where the grid still breaks
    the contract within a rod length of the spot (a small loop whose corners cannot all
    merge and keep three nodes), as for :func:`_tight_corners`."""
    close = []
    for k, corners in enumerate(loop_corners):
        if corners.shape[0] < 2:
            continue
        gaps = row_norms(corners - np.roll(corners, -1, axis=0))
        name = "the outline" if k == 0 else f"hole {k}"
        for i in np.flatnonzero(gaps < tolerance).tolist():
            spot = 0.5 * (corners[i] + corners[(i + 1) % corners.shape[0]])
            close.append((spot, float(gaps[i]), (
                f"{name} has two sharp corners {gaps[i]:.3g} m apart near "
                f"{_at(spot)}, less than the merge tolerance "
                f"{tolerance:.3g} m ({tolerance / rod:.3g} of the rod length {rod:.4g} m), "
                f"and the grid cannot merge them into one node there"), "redraw that side longer"))
    return close


def _tight_corners(surface: NurbsSurface, curves: list[NurbsCurve],
                   loop_corners: list[np.ndarray], tolerance: float, rod: float,
                   dense: list[np.ndarray] | None = None
                   ) -> list[tuple[np.ndarray, float, str]]:
    """The sharp corners of one loop (``loop_corners[k]``, (n_k, 3) m, on the surface) closer
    than the merge tolerance to another loop (``curves``, uv, sampled densely on
    ``surface``), each as ``(corner (3,) m, gap m, the refusal's message)``.

    The corner is a node of its loop's frame and nodes of two loops never merge, so the
    other loop's frame may put a node closer than the tolerance to it (the validity
    contract's ``node_distance``) or run a member past it through the gap, leaving a sliver
    face between the two loops (random roofs: a square hole's corner 0.05 m from the outline
    gave a triangle of 0.8 deg). Often the mender frames the gap anyway; :func:`generate`
    refuses the design only when the grid breaks the contract near such a corner. ``dense``:
    :func:`_dense_loops` of the loops, if made already."""
    from gridkit.trim import _segment_distance

    samples = _dense_loops(surface, curves) if dense is None else dense
    tight = []
    for a, corners in enumerate(loop_corners):
        for b, ring in enumerate(samples):
            if a == b or not corners.shape[0]:
                continue
            p = np.repeat(corners, ring.shape[0] - 1, axis=0)
            s0 = np.tile(ring[:-1], (corners.shape[0], 1))
            s1 = np.tile(ring[1:], (corners.shape[0], 1))
            gaps = _segment_distance(p, s0, s1).reshape(corners.shape[0], -1).min(axis=1)
            for i in np.flatnonzero(gaps < tolerance):
                names = ["the outline" if k == 0 else f"hole {k}" for k in (a, b)]
                tight.append((corners[i], float(gaps[i]), (
                    f"{names[0]} has a sharp corner at "
                    f"{_at(corners[i])} {gaps[i]:.3g} m from "
                    f"{names[1]}, less than the merge tolerance {tolerance:.3g} m "
                    f"({tolerance / rod:.3g} of the rod length {rod:.4g} m), and the grid "
                    f"cannot frame the gap")))
    return tight


def _narrow_corners(loop_corners: list[np.ndarray], tolerance: float, rod: float,
                    dense: list[np.ndarray]) -> list[tuple[np.ndarray, float, str, str]]:
    """The sharp corners of a loop that the same loop comes back to within the merge
    tolerance (a hole or an arm of the outline narrower than the tolerance there), each as
    ``(corner (3,) m, gap m, the refusal's message, its remedy)``.

    The loop's dense samples (``dense[k]``, (s, 3) m) within the tolerance of the corner that
    run on from its nearest sample both ways are its own two sides; a sample within the
    tolerance beyond a sample outside it is the loop's other side. The corner is a node
    of its loop's frame, so the frame may put another of its own nodes there, closer than the
    tolerance (random roofs: a four-node frame of a thin hole with opposite corners 0.275 l
    apart). :func:`generate` refuses the design only where the grid breaks the contract within
    a rod length of such a corner (:func:`_refuse_tight_corner`)."""
    narrow = []
    for k, (corners, ring) in enumerate(zip(loop_corners, dense, strict=True)):
        if not corners.shape[0]:
            continue
        ring = ring[:-1] if np.all(ring[0] == ring[-1]) else ring  # closed: last = first
        count = ring.shape[0]
        name = "the outline" if k == 0 else f"hole {k}"
        for corner in corners:
            gap = row_norms(ring - corner)
            near = gap < tolerance
            far = np.flatnonzero(~near)
            if far.size == 0 or not near.any():  # the whole loop near the corner, or none
                continue
            # the corner's own sides: the run of near samples through the nearest one, between
            # the far samples before and after it (cyclically)
            at = int(np.argmin(gap))
            j = int(np.searchsorted(far, at))
            before, after = int(far[j - 1]), int(far[j % far.size])
            run = (after - before) % count if far.size > 1 else count
            along = (np.arange(count) - before) % count  # from the far sample before it
            other = near & ~((along > 0) & (along < run))
            if not other.any():
                continue
            width = float(gap[other].min())
            narrow.append((corner, width, (
                f"{name} comes back within {width:.3g} m of its sharp corner at "
                f"{_at(corner)}, less than the merge tolerance "
                f"{tolerance:.3g} m ({tolerance / rod:.3g} of the rod length {rod:.4g} m): it is "
                f"too narrow there for the grid to frame"),
                "widen it there" + ("" if k == 0 else " or remove the hole")))
    return narrow


def _close_loops(surface: NurbsSurface, curves: list[NurbsCurve], tolerance: float,
                 rod: float, samples: int = 2001, dense: list[np.ndarray] | None = None
                 ) -> list[tuple[np.ndarray, float, str]]:
    """The spots where two loops (``curves``, uv, sampled at ``samples`` points each on
    ``surface``) come closer than the merge tolerance (m) to each other, one per pair of
    loops, as ``(stretch (k, 3) m, gap m, the refusal's message)``: the samples of both
    loops within the tolerance of the other, and the smallest gap (named, with the point
    midway across it, in the message).

    Nodes of two loops never merge, so a frame on each side of such a gap has nodes or
    members closer than the tolerance, or chords that cut through the other loop (random
    roofs: a round hole 0.1 m from the outline at l = 1.9 m, framed by three nodes whose
    diagonals to the outline ran 0.19 l through the hole). :func:`generate` refuses the
    design only where the mended grid breaks the contract within a rod length of the spot.
    ``dense``: :func:`_dense_loops` of the loops at ``samples`` points, if made already."""
    from scipy.spatial import cKDTree

    points = _dense_loops(surface, curves, samples) if dense is None else dense
    trees = [cKDTree(p) for p in points]
    close = []
    for a in range(len(curves)):
        for b in range(a + 1, len(curves)):
            gap, at = trees[b].query(points[a], distance_upper_bound=tolerance)
            near = np.isfinite(gap)
            if not near.any():
                continue
            i = int(np.argmin(gap))
            spot = 0.5 * (points[a][i] + points[b][int(at[i])])
            # the whole stretch of the gap (both sides), where a breach is looked for: a
            # hole running along the outline for several rod lengths has its worst cell
            # where the gap closes, rods away from the closest point
            stretch = np.concatenate([points[a][near], points[b][at[near]]])
            names = ["the outline" if k == 0 else f"hole {k}" for k in (a, b)]
            close.append((stretch, float(gap[i]), (
                f"{names[0]} comes {gap[i]:.3g} m from {names[1]} near "
                f"{_at(spot)}, less than the merge tolerance "
                f"{tolerance:.3g} m ({tolerance / rod:.3g} of the rod length {rod:.4g} m), "
                f"and the grid cannot frame the gap")))
    return close


def _refuse_absorbed_fold(records: list[Any], outcome: str, deviation: float) -> None:
    """Raise the fold of a guide's own offsets on the surface that guide smoothing absorbed
    (``GuideSmoothing.design_fold``: a curve within the merge tolerance ``deviation`` (m) of
    the design does not fold) when what the smoothed guides gave is no grid (``outcome``:
    the grid's first breach of the validity contract, or the refusal of their crossing);
    nothing when no fold was absorbed. An absorbed fold gives a valid grid or this refusal."""
    fold = next((r.design_fold for r in records if r.design_fold), "")
    if not fold:
        return
    moved = max(r.max_deviation for r in records)
    raise GuideFoldError(
        f"{fold} (smoothing the guides within {moved:.3g} m of it, under the merge tolerance "
        f"{deviation:.3g} m, gives no valid grid: {outcome.rstrip('.')})")


def _shallow_breach(quads: Grid, grid: Grid, checked: GridValidity, limits: ValidityLimits
                    ) -> str:
    """The refusal of a triangle grid that breaks the contract near a shallow crossing, or "".

    A triangle grid keeps whole a cell no split of which meets the contract (a long cut
    cell at a loop), and such a cell of four nodes is held to the contract's quad angle
    (:attr:`~gridkit.metrics.ValidityLimits.min_quad_angle_deg`); where the guide-lines
    cross under that angle its corners cannot meet it, nor, often, the triangles of its best
    split. Nor, where they cross under :data:`SHALLOW_CROSSING_DEG` (the shallow-crossing
    warning), can a cell that a loop cuts from one of their long rhombi: its corners at the
    loop are sharper than the rhombus's (campaign roof 8700: guides 21.2 deg apart, a kept
    cell with corners of 15.1 and 24.8 deg beside two of 158 and 163 deg on a hole, each
    split leaving a corner under 9 deg). So where ``grid`` breaks the contract
    (``checked``) within two of the members the crossing implies (``2 l / sin(angle)``, the
    reach of its long rhombi) of a crossing of ``quads`` (the grid before triangulation,
    :func:`crossing_angles`) under the quad angle, or has a face corner under its limit
    within that reach of a crossing under the larger of the two angles, the design is
    refused, naming both; a valid grid never is.
    """
    angle, node = crossing_angles(quads)
    shallowest = max(limits.min_quad_angle_deg, SHALLOW_CROSSING_DEG)
    shallow = angle < shallowest
    if not shallow.any():
        return ""
    angle, where = angle[shallow], np.asarray(quads.xyz, float)[node[shallow]]
    reach = 2.0 * grid.rod_length / np.sin(np.radians(angle))
    xyz = np.asarray(grid.xyz, float)
    below_quad = angle < limits.min_quad_angle_deg
    for v in checked.violations:
        if not v.nodes:
            continue
        spot = xyz[np.asarray(v.nodes, np.intp)]
        gap = row_norms(spot[:, None, :] - where[None, :, :]).min(axis=0)
        # between the quad limit and 30 deg only a corner is the rhombi's doing
        near = np.flatnonzero((gap <= reach) & (below_quad | (v.kind == "face_angle")))
        if near.size == 0:
            continue
        k = int(near[np.argmin(angle[near])])
        why = (f"the {limits.min_quad_angle_deg:g} deg that a cell of four nodes needs (a "
               f"triangle grid keeps whole the cells no split of which meets the contract)"
               if angle[k] < limits.min_quad_angle_deg else
               f"{SHALLOW_CROSSING_DEG:g} deg, where the loops cut the long rhombi into cells "
               f"with corners sharper than theirs")
        return (f"the guide-lines cross at {angle[k]:.1f} deg on the surface near "
                f"{_at(where[k])}, under {why}, and the grid breaks the contract there "
                f"({v.message}): draw the two guides further apart in direction (at least "
                f"{shallowest:g} deg)")
    return ""


def _refuse_tight_corner(grid: Grid, checked: GridValidity,
                         tight: list[tuple[Any, ...]], rod: float) -> None:
    """Raise the refusal of the first tight spot (:func:`_close_corners`,
    :func:`_tight_corners`, :func:`_narrow_corners`, :func:`_close_loops`: ``(spot, gap,
    message[, remedy])``, the spot a point (3,) or a gap's stretch (k, 3)) within a rod
    length of a spot where ``grid`` breaks the contract (``checked``); else nothing."""
    if checked.valid or not tight:
        return
    xyz = np.asarray(grid.xyz, float)
    for v in checked.violations:
        if not v.nodes:
            continue
        spot = xyz[np.asarray(v.nodes, np.intp)]
        for corner, gap, message, *remedy in tight:
            where = np.reshape(corner, (-1, 3))  # a corner (3,), or a gap's stretch (k, 3)
            if row_norms(spot[:, None, :] - where[None, :, :]).min() <= rod:
                raise GenerateError(
                    f"{message} ({v.message}): {remedy[0] if remedy else 'move the loops apart'}"
                    f", or lower "
                    f"merge_tolerance to {math.floor(100 * gap / rod) / 100:g} or less")


def _triangulate(grid: Grid, trimmed: TrimmedSurface | None = None) -> Grid:
    """``grid.triangulate()``, with any quadrilateral split into a triangle of no area swapped
    for the other diagonal.

    :meth:`Grid.triangulate` takes the shorter diagonal of each quadrilateral. A cell whose
    side runs straight through a node (a corner cell with a boundary node on one side) has a
    straight angle there; if the diagonal through that node is the shorter one it lies on
    two members and one triangle is flat. Such quadrilaterals get the other diagonal.
    """
    from dataclasses import replace

    from gridkit.grid import EDGE_DIAGONAL

    tri = grid.triangulate(trimmed)
    counts = [len(f) - 2 for f in grid.faces]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    quads = [k for k, f in enumerate(grid.faces) if len(f) == 4]
    if not quads:
        return tri
    uv = grid.uv
    scale = float(np.max(column_max(uv) - column_min(uv))) or 1.0
    eps = 1e-9 * scale * scale

    def areas(t: np.ndarray) -> np.ndarray:
        a, b, c = uv[t[:, 0]], uv[t[:, 1]], uv[t[:, 2]]
        return ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))

    faces = list(tri.faces)
    q = np.array([grid.faces[k] for k in quads])
    made = np.array([faces[starts[k]] + faces[starts[k] + 1] for k in quads])    # (k, 6)
    bad = np.minimum(areas(made[:, :3]), areas(made[:, 3:])) <= eps
    if not np.any(bad):
        return tri
    a, b, c, d = q.T
    split02 = np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1)
    split13 = np.stack([np.stack([b, c, d], 1), np.stack([b, d, a], 1)], 1)
    used02 = np.all(made[:, :3] == split02[:, 0], axis=1)
    other = np.where(used02[:, None, None], split13, split02)
    ok = np.minimum(areas(other[:, 0]), areas(other[:, 1])) > eps
    swap = np.flatnonzero(bad & ok)
    if swap.size == 0:
        return tri
    edges = [tuple(e) for e in tri.edges.tolist()]
    roles = tri.edge_roles.tolist()
    lines = tri.edge_lines.tolist()
    index = {frozenset(e): i for i, e in enumerate(edges)}
    drop: set[int] = set()
    for k in swap.tolist():
        old = (a[k], c[k]) if used02[k] else (b[k], d[k])
        new = (b[k], d[k]) if used02[k] else (a[k], c[k])
        i = index.get(frozenset(old))
        if i is not None and roles[i] == EDGE_DIAGONAL:
            drop.add(i)
        if frozenset(new) not in index:
            index[frozenset(new)] = len(edges)
            edges.append((int(new[0]), int(new[1])))
            roles.append(EDGE_DIAGONAL)
            lines.append(-1)
        f = quads[k]
        faces[starts[f]] = tuple(int(x) for x in other[k, 0])
        faces[starts[f] + 1] = tuple(int(x) for x in other[k, 1])
    keep = [i for i in range(len(edges)) if i not in drop]
    return replace(tri, edges=np.array([edges[i] for i in keep], np.int64),
                   edge_roles=np.array([roles[i] for i in keep], np.int8),
                   edge_lines=np.array([lines[i] for i in keep], np.int64),
                   faces=tuple(faces))


def _assemble(state: _State, rod: float) -> Grid:
    """Compact the merged state into a Grid with faces counter-clockwise in uv."""
    return _assemble_state(state, rod)[0]


def _assemble_state(state: _State, rod: float) -> tuple[Grid, np.ndarray]:
    """:func:`_assemble`, and the state node of each grid node ``(n,)`` (grid members are
    the state's, in the same order)."""
    used = np.zeros(state.flat.shape[0], bool)
    used[state.edges.ravel()] = True
    keep = np.flatnonzero(state.alive & used)
    index = np.full(state.flat.shape[0], -1, np.int64)
    index[keep] = np.arange(keep.size)
    edges = index[state.edges]
    flat = state.flat[keep]
    uv = state.uv[keep]
    faces = _faces(flat, uv, edges, state.erole, state.eline)
    role = state.role[keep]
    interior = role == NODE_INTERIOR
    grid = Grid(xyz=state.xyz[keep], uv=uv, edges=edges, faces=tuple(faces),
                node_roles=role, node_loops=np.where(interior, -1, state.loop[keep]),
                boundary_t=np.where(interior, np.nan, state.t[keep]),
                edge_roles=state.erole, edge_lines=state.eline, rod_length=rod)
    return grid, keep
