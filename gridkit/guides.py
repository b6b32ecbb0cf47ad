"""Guide-lines and their advancing families (paper, "Grid generation based on an improved
guide-line method", Figs 14-16).

A designer's guide-line (:class:`Guide`) is given in the surface's uv domain, as points sketched
on the 3D surface, or directly in the flat plane. :meth:`Guide.to_flat` maps it into the flat
plane of a :class:`gridkit.flattening.Flattening`; :func:`advance` then covers the flattened domain
with a :class:`GuideFamily` of lines that are the rod length ``l`` apart.

Guide smoothing: a guide whose offsets fold (:class:`GuideFoldError`: the offset exceeds its
radius of curvature, as for uv lines mapped across a doubly curved roof) can be replaced by a
least-squares cubic (:func:`smooth_flat`); ``advance(..., guide_smoothing="auto")`` and
:func:`gridkit.generation.generate` (by default) try :data:`SMOOTHING_LADDER` in turn and say so
with a :class:`GuideSmoothingWarning`.

The plane geometry used by :mod:`gridkit.generation` (vectorised segment crossings) lives here too,
as plain functions on ``(n, 2)`` arrays.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gridkit import _validate as check
from gridkit._rows import column_max, column_min, row_max, row_norms, stable_argsort
from gridkit.errors import GuideError
from gridkit.nurbs import NurbsCurve, _lsq_spline

__all__ = [
    "SMOOTHING_FALLBACK",
    "SMOOTHING_LADDER",
    "XYZ_TOLERANCE",
    "Guide",
    "GuideFamily",
    "GuideFoldError",
    "GuideSmoothing",
    "GuideSmoothingWarning",
    "advance",
    "check_guide_smoothing",
    "flat_length",
    "offset_points",
    "box_pairs",
    "segment_crossings",
    "self_crossings",
    "smooth_flat",
    "straighten_flat",
]

_SPACES = ("uv", "flat", "xyz")

#: Default ``Guide.tolerance``: points of an xyz guide must lie this close to the surface (m),
#: as a ``points_xyz`` guide of a case file.
XYZ_TOLERANCE = 0.01

#: Number of points of the dense sample that maps a uv / xyz guide into the flat plane before
#: it is re-interpolated there (the flattening map is only piecewise smooth, so the image of a
#: curve is sampled densely and a cubic is interpolated through it).
_MAP_SAMPLES = 129

#: Knot spacing of the least-squares fit of a mapped guide, in lattice cells.
_FIT_CELLS = 3.0

#: A mapped sample whose largest step is this many times its mean step is taken again at
#: equal flat arc length (a very uneven parametrisation bunches the points up).
_UNEVEN_STEPS = 4.0

#: ``guide_smoothing="auto"``: knot spacings tried in turn, as fractions of each guide's flat
#: length (least smoothing first), when the guide as given folds when advanced.
SMOOTHING_LADDER: tuple[float, ...] = (1 / 8, 1 / 4, 1 / 2)

#: ``guide_smoothing="auto"``, after :data:`SMOOTHING_LADDER`, for guides drawn on the
#: surface whose own offsets do not fold there (the flattening bent them): one cubic span
#: (1, of the guide's length), then the least-squares straight line (``"line"``), which
#: never folds. Such a fold is absorbed, never refused.
SMOOTHING_FALLBACK: tuple[float | str, ...] = (1.0, "line")

#: Samples of a flat guide that a smoothing cubic is fitted to (and its deviation measured on).
_SMOOTH_SAMPLES = 2001

#: Samples on which the deviation of a smoothing cubic from its guide is measured.
_DEVIATION_SAMPLES = 8 * (_SMOOTH_SAMPLES - 1) + 1

#: At most this many spans in a smoothing cubic.
_SMOOTH_MAX_SPANS = 200

#: At most this many lines per family side; more means a rod length absurdly small for the
#: region (``generate`` checks node counts before it gets here).
_MAX_LINES_PER_SIDE = 20_000


class GuideFoldError(GuideError):
    """An offset of a guide-line folds on itself inside the region (raised by :func:`advance`).

    The offset distance exceeds the guide's radius of curvature on its concave side. Guide
    smoothing (``guide_smoothing="auto"``) retries exactly these.
    """


class GuideSmoothingWarning(UserWarning):
    """A guide was replaced by a smoothing cubic because its offsets folded as given."""


# ----------------------------------------------------------------------------------------
# small array helpers
# ----------------------------------------------------------------------------------------
def _drop_repeats(points: np.ndarray, tol: float) -> np.ndarray:
    """Drop consecutive points closer than ``tol`` (keeps the first and the last)."""
    if points.shape[0] < 2:
        return points
    step = row_norms(np.diff(points, axis=0))
    keep = np.concatenate([[True], step > tol])
    out = points[keep]
    if not keep[-1] and out.shape[0] >= 2:
        out[-1] = points[-1]
    return out


def _polyline_curves(lines: np.ndarray, tol: float) -> tuple[NurbsCurve, ...]:
    """``NurbsCurve.polyline(_drop_repeats(line, tol))`` of every line of ``lines (K, n, 2)``
    (the same curves), the steps of all lines measured at once."""
    if lines.shape[1] < 2 or not np.all(np.isfinite(lines)):
        return tuple(NurbsCurve.polyline(_drop_repeats(line, tol)) for line in lines)
    step = row_norms(np.diff(lines, axis=1))
    keep = np.concatenate([np.ones((lines.shape[0], 1), bool), step > tol], axis=1)
    # every line's kept points one after another, each line's last point in place of its
    # last kept one (where that is not the last), then the curves made together
    last = keep.shape[1] - 1 - np.argmax(keep[:, ::-1], axis=1)
    moved = np.flatnonzero(~keep[:, -1] & (keep.sum(axis=1) >= 2))
    ends = lines.copy() if moved.size else lines
    ends[moved, last[moved]] = lines[moved, -1]
    together = NurbsCurve._polylines_of(ends[keep], keep.sum(axis=1))
    if together is not None:
        return tuple(together)
    curves = []
    for line, kept in zip(lines, keep, strict=True):
        points = line[kept]
        if not kept[-1] and points.shape[0] >= 2:
            points[-1] = line[-1]
        curves.append(NurbsCurve._polyline_of(points))
    return tuple(curves)


def _interpolate(points: np.ndarray, name: str) -> NurbsCurve:
    """A smooth curve through ``points`` (cubic; lower degree for 2 or 3 points)."""
    scale = float(np.max(np.ptp(points, axis=0))) if points.shape[0] else 0.0
    pts = _drop_repeats(points, 1e-12 * max(scale, 1e-300))
    length = float(np.sum(row_norms(np.diff(pts, axis=0)))) if pts.shape[0] else 0.0
    if pts.shape[0] < 2 or not length > 1e-12 * max(scale, 1.0):
        raise GuideError(f"{name} is degenerate (zero length); a guide-line needs at least two "
                         "distinct points")
    if pts.shape[0] == 2:
        return NurbsCurve.polyline(pts)
    return NurbsCurve.interpolate(pts, degree=min(3, pts.shape[0] - 1))


def _cell_size(flattening: Any) -> float:
    """Mean edge length (m) of the flattened lattice; 0 when unknown."""
    flat = getattr(flattening, "flat", None)
    return 0.0 if flat is None else _mean_edge(np.asarray(flat, float))


def _mean_edge(lattice: np.ndarray) -> float:
    """Mean edge length of a lattice of points ``(N + 1, M + 1, d)``."""
    du = row_norms(np.diff(lattice, axis=0))
    dv = row_norms(np.diff(lattice, axis=1))
    return float(0.5 * (du.mean() + dv.mean()))


def _finite_fit(s: np.ndarray, pts: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """The least-squares cubic's control points, or LinAlgError when the fit is not finite (a
    nearly singular normal matrix gives NaN or inf, which must fail here as the fit, not later
    as a curve's "control_points", a key no user wrote)."""
    control = _lsq_spline(s, pts, knots, 3)
    if not np.isfinite(control).all():
        raise np.linalg.LinAlgError("the least-squares fit is not finite")
    return control


def _smooth_fit(points: np.ndarray, cell: float, name: str) -> NurbsCurve:
    """Least-squares cubic through a dense sample, knots ``_FIT_CELLS * cell`` apart."""
    pts = _drop_repeats(points, 1e-12 * max(float(np.max(np.ptp(points, axis=0))), 1e-300))
    s = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(pts, axis=0)))])
    length = float(s[-1]) if s.size else 0.0
    if pts.shape[0] < 16 or not cell > 0 or not length > 0:
        return _interpolate(points, name)
    fit = _smooth_fit_param(s, pts, cell)
    return fit if fit is not None else _interpolate(points, name)


def _smooth_fit_param(s: np.ndarray, pts: np.ndarray, cell: float) -> NurbsCurve | None:
    """Least-squares cubic ``C(s)`` through ``pts (k, d)`` at increasing parameters ``s``,
    knots about ``_FIT_CELLS * cell`` apart (fewer spans where the fit is ill-posed: spans
    without enough data give no finite solution); None when no fit is finite."""
    length = float(s[-1] - s[0])
    spans = int(min(max(round(length / (_FIT_CELLS * cell)) if cell > 0 else 1, 1),
                    max((pts.shape[0] - 1) // 8, 1)))
    while spans >= 1:
        inner = np.linspace(s[0], s[-1], spans + 1)[1:-1]
        knots = np.concatenate([[s[0]] * 4, inner, [s[-1]] * 4])
        try:
            with np.errstate(all="ignore"):
                coefficients = np.asarray(_lsq_spline(s, pts, knots, 3), float)
        except (ValueError, np.linalg.LinAlgError):
            coefficients = np.full((1,), np.nan)
        if np.all(np.isfinite(coefficients)):
            return NurbsCurve(3, knots, coefficients)
        spans //= 2
    return None


def _curve_sample(curve: NurbsCurve, count: int) -> tuple[np.ndarray, np.ndarray]:
    t0, t1 = curve.domain
    t = np.linspace(t0, t1, count)
    return t, curve.evaluate(t)


def _sketch_on_surface(surface: Any, xyz: np.ndarray, uv: np.ndarray, count: int
                       ) -> np.ndarray:
    """``(count, 2)`` uv points of a guide sketched by points ``xyz (k, 3)`` on the surface
    (their closest points ``uv (k, 2)``): the cubic through the sketch *in 3D* (chord-length
    parameters), sampled at ``count`` parameters and each sample pulled back to the surface by
    its closest point, warm-started between the sketch's own uv points.

    The pull-back follows the surface, not its parameters: a cubic through the uv points
    (chord-length parameters in uv) rings wherever the parametrisation is uneven (a v-span
    [-1, 0] of [-520, 239] holding a third of a roof shrinks a third of the guide to a
    1/759 of its uv length; the interpolant then swung back across the span).
    """
    curve = _interpolate(xyz, "Guide (xyz)")
    t, dense = _curve_sample(curve, count)
    pts = _drop_repeats(xyz, 1e-12 * max(float(np.max(np.ptp(xyz, axis=0))), 1e-300))
    chord = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(pts, axis=0)))])
    if pts.shape[0] != uv.shape[0]:  # repeated sketch points: their uv, once
        keep = np.concatenate([[True], row_norms(np.diff(xyz, axis=0)) > 0])
        uv = uv[keep][: pts.shape[0]]
    at = (t - t[0]) / (t[-1] - t[0]) * chord[-1]
    seed = np.column_stack([np.interp(at, chord, uv[:, 0]), np.interp(at, chord, uv[:, 1])])
    back = np.asarray(surface.closest_points(dense, uv0=seed, verify=True)[0], float)
    back[0], back[-1] = uv[0], uv[-1]
    return back


def _polyline_dense(points: np.ndarray, count: int) -> np.ndarray:
    """``count`` points at equal arc-length steps along a polyline (its vertices kept)."""
    seg = row_norms(np.diff(points, axis=0))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.union1d(np.linspace(0.0, cum[-1], count), cum)
    return np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], axis=1)


# ----------------------------------------------------------------------------------------
# Guide
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Guide:
    """A designer's guide-line.

    Parameters
    ----------
    curve : NurbsCurve or (k, 2) / (k, 3) float
        ``space="uv"``: a 2D ``NurbsCurve`` or ``(k, 2)`` polyline in the surface's uv domain.
        ``space="flat"``: the same in the flat plane (metres).
        ``space="xyz"``: ``(k, 3)`` points sketched on (or near) the 3D surface (metres), or a
        3D ``NurbsCurve`` (sampled); they are pulled back to uv by closest points and a cubic is
        interpolated through them in uv.
    space : {"uv", "flat", "xyz"}
    tolerance : float > 0, keyword-only
        ``space="xyz"`` only: the largest distance (m) of a sketched point (or of a sample of a
        3D curve) from the surface; a guide farther away raises :class:`GuideError` when it is
        pulled back (:meth:`uv_points`, :meth:`to_flat`). Default :data:`XYZ_TOLERANCE`
        (1 cm, the case-file check).

    Raises
    ------
    GuideError
        Unknown space, wrong shape, NaN/inf, a bad tolerance, or a degenerate (zero-length)
        guide.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.flattening import flatten
    >>> roof = builtin_surface("relaxation_example")
    >>> guide = Guide([[-18.0, -13.0], [18.0, 13.0]])          # a uv polyline (plan metres)
    >>> curve = guide.to_flat(flatten(roof, resolution=(20, 15)))
    >>> curve.dim, round(float(curve.length()), 1)            # the diagonal in the flat plane (m)
    (2, 44.0)
    """

    curve: Any
    space: str = "uv"
    tolerance: float = field(default=XYZ_TOLERANCE, kw_only=True)

    def __post_init__(self) -> None:
        check.choice(self.space, "Guide space", _SPACES, GuideError)
        tol = check.length(self.tolerance, "Guide tolerance", GuideError)
        object.__setattr__(self, "tolerance", tol)
        dim = 3 if self.space == "xyz" else 2
        if isinstance(self.curve, NurbsCurve):
            if self.curve.dim != dim:
                raise GuideError(f"a Guide in space {self.space!r} needs a {dim}D curve, got a "
                                 f"{self.curve.dim}D NurbsCurve")
            pts = self.curve.evaluate(np.linspace(*self.curve.domain, 65))
        else:
            pts = check.points(self.curve, dim, f"Guide curve ({self.space})", GuideError)
            pts.setflags(write=False)
            object.__setattr__(self, "curve", pts)
        if pts.shape[0] < 2:
            raise GuideError(f"Guide curve has {pts.shape[0]} point(s); a guide-line needs at "
                             "least two distinct points")
        length = float(np.sum(row_norms(np.diff(pts, axis=0))))
        scale = float(np.max(np.abs(pts)))
        if not length > 1e-12 * max(scale, 1.0):
            raise GuideError("Guide curve is degenerate (zero length); a guide-line needs at "
                             "least two distinct points")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Guide):
            return NotImplemented
        if (self.space != other.space or type(self.curve) is not type(other.curve)
                or self.tolerance != other.tolerance):
            return False
        if isinstance(self.curve, NurbsCurve):
            return self.curve == other.curve
        return bool(np.array_equal(self.curve, other.curve))

    def __hash__(self) -> int:
        if isinstance(self.curve, NurbsCurve):
            return hash((self.space, self.tolerance, self.curve))
        return hash((self.space, self.tolerance, self.curve.shape, self.curve.tobytes()))

    def _check_flattening(self, flattening: Any) -> None:
        if not (hasattr(flattening, "surface") and hasattr(flattening, "to_flat")):
            raise GuideError(f"flattening must be a Flattening (from gridkit.flattening.flatten), "
                             f"got {type(flattening).__name__}")

    # ------------------------------------------------------------------------------------
    def uv_points(self, flattening: Any, count: int = _MAP_SAMPLES) -> np.ndarray:
        """Dense ``(k, 2)`` sample of the guide in uv (for ``space`` "uv" or "xyz").

        Raises
        ------
        GuideError
            For a flat-plane guide; for an xyz guide with a point farther than
            ``tolerance`` from the surface.
        """
        if self.space == "flat":
            raise GuideError("a flat-plane guide has no uv points before it is mapped; use "
                             "to_flat")
        if self.space == "uv":
            if isinstance(self.curve, NurbsCurve):
                return _curve_sample(self.curve, count)[1]
            return _polyline_dense(np.asarray(self.curve), count)
        # xyz: closest points on the surface, then a uv interpolant through them
        self._check_flattening(flattening)
        surface = flattening.surface
        if isinstance(self.curve, NurbsCurve):
            xyz = _curve_sample(self.curve, count)[1]
            what = "sample"
        else:
            xyz = np.asarray(self.curve)
            what = "point"
        uv, _, dist = surface.closest_points(xyz)
        dist = np.asarray(dist, float)
        if np.any(dist > self.tolerance):
            i = int(np.argmax(dist))
            raise GuideError(f"Guide (xyz) {what} {i} {np.round(xyz[i], 6).tolist()} is "
                             f"{dist[i]:.3g} m from the surface; sketched points must lie "
                             f"within tolerance={self.tolerance:g} m of it")
        if what == "sample":
            return np.asarray(uv, float)
        return _sketch_on_surface(surface, xyz, np.asarray(uv, float), count)

    def to_flat(self, flattening: Any) -> NurbsCurve:
        """The guide in the flat plane.

        A uv (or pulled-back xyz) guide is sampled densely in uv (about 8 points per lattice
        cell it crosses, at least ``_MAP_SAMPLES``), the part inside the surface's uv domain is
        mapped by ``flattening.to_flat``, and a least-squares cubic B-spline with knots about
        ``_FIT_CELLS`` lattice cells apart (in flat arc length) is fitted to the mapped points.
        Mapping a dense sample, rather than the control points, is deliberate: the flattening is
        piecewise bilinear, so the image of a control polygon is not the control polygon of the
        image. Fitting rather than interpolating is deliberate too: the bilinear map bends the
        image slightly at every cell edge, and an interpolant would turn those tiny kinks into
        curvature spikes that make the advanced offsets fold; the fit stays within millimetres
        of the mapped guide on the surfaces tested. A guide given in the flat plane is used
        exactly (interpolated through its points).

        Parameters
        ----------
        flattening : gridkit.flattening.Flattening

        Returns
        -------
        NurbsCurve
            2D, in the flat plane (metres).

        Raises
        ------
        GuideError
            When the guide lies outside the surface's uv domain, or maps to a degenerate curve.
        """
        if self.space == "flat":
            if isinstance(self.curve, NurbsCurve):
                return self.curve
            return _interpolate(np.asarray(self.curve), "Guide (flat)")
        _, flat = self._mapped(flattening)
        return _smooth_fit(flat, _cell_size(flattening), "Guide (mapped to the flat plane)")

    def _mapped(self, flattening: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(uv (k, 2), flat (k, 2))``: the dense sample of :meth:`to_flat`, the longest run
        of the guide inside the surface's uv domain, in uv and mapped into the flat plane.

        About 8 points per lattice cell crossed (at least ``_MAP_SAMPLES``). Where the
        parametrisation is so uneven that the mapped points bunch up (a step more than
        ``_UNEVEN_STEPS`` times the mean), the guide is sampled again at equal flat arc
        length, so that a fit to the sample sees the whole guide.
        """
        self._check_flattening(flattening)
        (u0, u1), (v0, v1) = flattening.surface.domain
        # sample density: about 8 points per lattice cell crossed
        coarse = self.uv_points(flattening)
        lattice_u = np.asarray(getattr(flattening, "u", [u0, u1]), float)
        lattice_v = np.asarray(getattr(flattening, "v", [v0, v1]), float)
        # in lattice coordinates (cell index plus the fraction across the cell)
        cu = np.interp(coarse[:, 0], lattice_u, np.arange(lattice_u.size))
        cv = np.interp(coarse[:, 1], lattice_v, np.arange(lattice_v.size))
        crossed = np.sum(np.abs(np.diff(cu))) + np.sum(np.abs(np.diff(cv)))
        count = int(min(max(8 * crossed + 1, _MAP_SAMPLES), 20_001))
        uv = coarse if count <= _MAP_SAMPLES else self.uv_points(flattening, count)
        fraction = np.linspace(0.0, 1.0, uv.shape[0])
        uv, fraction = self._inside_run(uv, fraction, flattening)
        flat = np.asarray(flattening.to_flat(uv), float)
        if not np.all(np.isfinite(flat)):
            raise GuideError("Guide could not be mapped into the flat plane (the flattening "
                             "returned NaN); keep the guide inside the surface's uv domain")
        step = row_norms(np.diff(flat, axis=0))
        if step.size and step.max() > _UNEVEN_STEPS * max(step.mean(), 1e-300):
            arc = np.concatenate([[0.0], np.cumsum(step)])
            even = np.interp(np.linspace(0.0, arc[-1], flat.shape[0]), arc, fraction)
            uv = self._uv_at(flattening, even, uv.shape[0])
            (u0, u1), (v0, v1) = flattening.surface.domain
            uv = np.clip(uv, [u0, v0], [u1, v1])
            flat = np.asarray(flattening.to_flat(uv), float)
        return uv, flat

    def _inside_run(self, uv: np.ndarray, fraction: np.ndarray, flattening: Any
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The longest run of consecutive samples inside the uv domain (clipped into it)."""
        (u0, u1), (v0, v1) = flattening.surface.domain
        tol = 1e-12 * max(u1 - u0, v1 - v0)
        inside = ((uv[:, 0] >= u0 - tol) & (uv[:, 0] <= u1 + tol)
                  & (uv[:, 1] >= v0 - tol) & (uv[:, 1] <= v1 + tol))
        if inside.sum() < 2:
            raise GuideError(f"Guide lies outside the surface's uv domain [{u0}, {u1}] x "
                             f"[{v0}, {v1}]; draw it on the surface")
        # keep the longest run of consecutive samples inside the domain
        idx = np.flatnonzero(inside)
        breaks = np.flatnonzero(np.diff(idx) > 1)
        starts = np.concatenate([[0], breaks + 1])
        ends = np.concatenate([breaks, [idx.size - 1]])
        best = int(np.argmax(ends - starts))
        run = idx[starts[best]: ends[best] + 1]
        return np.clip(uv[run], [u0, v0], [u1, v1]), fraction[run]

    def _uv_at(self, flattening: Any, fraction: np.ndarray, count: int) -> np.ndarray:
        """uv points at fractions ``(k,)`` in [0, 1] of the sample of :meth:`uv_points`
        with ``count`` points (linear between its samples)."""
        dense = self.uv_points(flattening, max(count, _MAP_SAMPLES))
        where = np.linspace(0.0, 1.0, dense.shape[0])
        return np.column_stack([np.interp(fraction, where, dense[:, 0]),
                                np.interp(fraction, where, dense[:, 1])])

    def surface_curvature(self, flattening: Any, count: int = 2049
                          ) -> tuple[np.ndarray, np.ndarray] | None:
        """The guide's geodesic curvature on the surface, as :meth:`to_flat` smooths it.

        What the designer drew, judged on the surface and not in the flat plane: the part
        of the guide that :meth:`to_flat` maps, fitted in uv by a least-squares cubic with
        knots about ``_FIT_CELLS`` lattice cells apart (3D arc length; the same smoothing as
        the flat fit), and its geodesic curvature
        ``kappa_g = (C' x C'') . n / |C'|^3`` on the surface (``n`` the unit normal
        ``Su x Sv``; positive where the guide turns left, as seen from the normal's side).
        An offset of the guide at distance ``d`` on the surface folds where
        ``d kappa_g >= 1``.

        Parameters
        ----------
        flattening : gridkit.flattening.Flattening
        count : int
            Number of points.

        Returns
        -------
        (fraction (count,), kappa (count,)) or None
            Fractions of the guide's 3D arc length and the curvature there (1/m; 0 where
            the normal is undefined, at a pole); None for a guide given in the flat plane.

        Examples
        --------
        >>> from gridkit.cases import builtin_surface
        >>> from gridkit.flattening import flatten
        >>> roof = builtin_surface("relaxation_example")
        >>> arc = NurbsCurve.circle([0.0, 0.0], 10.0)                # 10 m round, in plan
        >>> _, kappa = Guide(arc).surface_curvature(flatten(roof, resolution=(20, 15)))
        >>> 0.08 < float(np.median(kappa)) < 0.1                      # about 1 / 10 m
        True
        """
        if self.space == "flat":
            return None
        surface = flattening.surface
        uv, _ = self._mapped(flattening)
        xyz = np.asarray(surface.evaluate(uv), float)
        arc = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(xyz, axis=0)))])
        length = float(arc[-1])
        cell = _mean_edge(np.asarray(flattening.xyz, float))
        keep = np.concatenate([[True], np.diff(arc) > 1e-12 * max(length, 1e-300)])
        uv, arc = uv[keep], arc[keep]
        if uv.shape[0] < 4 or not length > 0:
            return np.linspace(0.0, 1.0, count), np.zeros(count)
        fit = _smooth_fit_param(arc, uv, cell)
        s = np.linspace(0.0, arc[-1], count)
        d = fit.derivatives(s, order=2)
        c, dc, ddc = d[:, 0], d[:, 1], d[:, 2]
        sd = surface.derivatives(c, order=2)
        su, sv = sd[:, 1, 0], sd[:, 0, 1]
        suu, suv, svv = sd[:, 2, 0], sd[:, 1, 1], sd[:, 0, 2]
        first = su * dc[:, :1] + sv * dc[:, 1:]
        second = (suu * dc[:, :1] ** 2 + 2.0 * suv * dc[:, :1] * dc[:, 1:]
                  + svv * dc[:, 1:] ** 2 + su * ddc[:, :1] + sv * ddc[:, 1:])
        normal = np.cross(su, sv)
        size = row_norms(normal)
        speed = row_norms(first)
        good = (size > 1e-12 * max(float(size.max(initial=0.0)), 1e-300)) & (speed > 0)
        kappa = np.zeros(count)
        kappa[good] = (np.einsum("ij,ij->i", np.cross(first[good], second[good]), normal[good])
                       / size[good] / speed[good] ** 3)
        return s / arc[-1], kappa


# ----------------------------------------------------------------------------------------
# GuideFamily and advancing
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GuideFamily:
    """A family of guide-lines in the flat plane, ``rod_length`` apart.

    Parameters
    ----------
    lines : tuple of NurbsCurve
        2D degree-1 curves in the flat plane (metres), ordered by offset. Their control points
        are the dense offset samples (see :func:`advance`).
    offsets : (k,) int
        Signed offset index of each line: line ``i`` lies ``offsets[i] * rod_length`` from the
        initial guide (0), positive on the guide's left (its normal ``(-t_y, t_x)``).
    rod_length : float
        The spacing l (m).
    """

    lines: tuple
    offsets: np.ndarray
    rod_length: float

    def __post_init__(self) -> None:
        lines = tuple(self.lines)
        if not lines or not all(isinstance(c, NurbsCurve) and c.dim == 2 for c in lines):
            raise GuideError("GuideFamily.lines must be a non-empty tuple of 2D NurbsCurves")
        offsets = np.asarray(self.offsets)
        if offsets.shape != (len(lines),) or not np.issubdtype(offsets.dtype, np.integer):
            raise GuideError(f"GuideFamily.offsets must be ({len(lines)},) integers, got "
                             f"{offsets.shape} {offsets.dtype}")
        if np.any(np.diff(offsets) <= 0):
            raise GuideError("GuideFamily.offsets must be strictly increasing")
        rod = check.length(self.rod_length, "GuideFamily.rod_length", GuideError)
        offsets = np.array(offsets, dtype=np.int64)
        offsets.setflags(write=False)
        object.__setattr__(self, "lines", lines)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "rod_length", rod)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GuideFamily):
            return NotImplemented
        return (self.rod_length == other.rod_length
                and np.array_equal(self.offsets, other.offsets)
                and len(self.lines) == len(other.lines)
                and all(a == b for a, b in zip(self.lines, other.lines, strict=True)))

    def __hash__(self) -> int:
        return hash((self.rod_length, self.offsets.tobytes(), self.lines))

    def polylines(self) -> tuple[np.ndarray, ...]:
        """The lines as ``(n_i, 2)`` point arrays (dense samples for curved lines)."""
        out = []
        for c in self.lines:
            if c.degree == 1 and not c.is_rational:
                out.append(np.asarray(c.control_points))
            else:
                out.append(_curve_sample(c, 8 * c.count + 1)[1])
        return tuple(out)


def _check_region(region: Any) -> tuple[float, float, float, float]:
    try:
        arr = np.asarray(region, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise GuideError("region must be (xmin, ymin, xmax, ymax)") from None
    if arr.shape != (4,) or not np.all(np.isfinite(arr)) or arr[2] <= arr[0] or arr[3] <= arr[1]:
        raise GuideError(f"region must be finite (xmin, ymin, xmax, ymax) with xmax > xmin and "
                         f"ymax > ymin, got {arr.tolist()}")
    return float(arr[0]), float(arr[1]), float(arr[2]), float(arr[3])


def _sample_curve(curve: NurbsCurve, count: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points, unit tangents, signed curvature and speed at ``count`` uniform parameters."""
    t = np.linspace(*curve.domain, count)
    d = curve.derivatives(t, order=2)
    speed = row_norms(d[:, 1])
    kappa = (d[:, 1, 0] * d[:, 2, 1] - d[:, 1, 1] * d[:, 2, 0]) / np.maximum(speed, 1e-300) ** 3
    return d[:, 0], d[:, 1] / np.maximum(speed, 1e-300)[:, None], kappa, speed


#: Chord error allowed when a guide (and so each offset line) is replaced by a polyline, as
#: a fraction of the rod length.
_CHORD_TOLERANCE = 1e-4


def _smooth_sample(curve: NurbsCurve, rod_length: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Polyline sample of a smooth flat curve, plus a finer sample for the fold check.

    The polyline's spacing h is at most ``l / 2`` and keeps the chord error h^2 kappa / 8
    below ``_CHORD_TOLERANCE * l`` at the largest curvature, so consecutive offset lines stay
    ``l`` apart to far better than 1%. Returns the polyline points, unit tangents and signed
    curvatures, and the fine sample's curvatures and points (for :func:`advance`'s fold test,
    which must not miss a short tight bend between polyline vertices).
    """
    fine_pts, fine_tan, fine_kappa, fine_speed = _sample_curve(curve, 2049)
    t0, t1 = curve.domain
    length = float(np.sum(row_norms(np.diff(fine_pts, axis=0))))
    if np.any(fine_speed <= 1e-14 * max(length, 1e-300) / max(t1 - t0, 1e-300)):
        raise GuideError("the guide-line has a stationary point (zero tangent); give a guide "
                         "with a regular parametrisation")
    kmax = float(np.max(np.abs(fine_kappa)))
    step = rod_length / 2.0
    if kmax > 0:
        step = min(step, math.sqrt(8.0 * _CHORD_TOLERANCE * rod_length / kmax))
    count = int(min(max(math.ceil(float(np.max(fine_speed)) * (t1 - t0) / step) + 1, 33),
                    40_001))
    points, tangents, kappa, _ = _sample_curve(curve, count)
    return points, tangents, kappa, fine_pts, np.column_stack([fine_tan, fine_kappa])


def offset_points(points: np.ndarray, tangents: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Move every point of a sampled curve along its left unit normal.

    This is the paper's advancing step (Fig 16): each control point of the preceding line
    moves by the rod length along the curve normal ``N = (-t_y, t_x)`` (the tangent turned by
    +90 degrees). Because the offsets of a curve share its normals, moving line ``k`` by ``l``
    along its normals gives line ``k + 1 = C + (k + 1) l N``: consecutive lines are exactly
    ``l`` apart (for a straight guide this is a parallel translation).

    Parameters
    ----------
    points : (n, 2) float
        Samples of the curve (flat plane, m).
    tangents : (n, 2) float
        Unit tangents at the samples.
    distances : (k,) float
        Signed offset distances (m), positive to the left.

    Returns
    -------
    (k, n, 2) float
    """
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    return points[None, :, :] + np.asarray(distances, float)[:, None, None] * normals[None]


def _exit_length(origin: np.ndarray, direction: np.ndarray,
                 box: tuple[float, float, float, float]) -> np.ndarray:
    """Distance along unit ``direction`` from ``origin (k, 2)`` until the ray has left
    ``box`` for good (slab method); 0 where the ray never meets the box."""
    lo = np.array(box[:2])
    hi = np.array(box[2:])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ta = (lo - origin) / direction
        tb = (hi - origin) / direction
    near = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb))
    far = np.where(np.isnan(tb), np.inf, np.maximum(ta, tb))
    # an axis the ray is parallel to: inside the slab -> (-inf, inf), outside -> empty
    parallel = direction == 0
    inside_slab = (origin >= lo) & (origin <= hi)
    near = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), near)
    far = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), far)
    t_in, t_out = np.max(near, axis=1), np.min(far, axis=1)
    meets = (t_out >= np.maximum(t_in, 0.0)) & (t_out > 0)
    return np.where(meets, t_out, 0.0)


def advance(guide_flat: NurbsCurve, rod_length: float,
            region: tuple[float, float, float, float], *, domain: Any = None,
            guide_smoothing: str | float = 0.0) -> GuideFamily:
    """Cover ``region`` with guide-lines advanced from ``guide_flat`` by ``rod_length``.

    Lines are generated on both sides of the guide by moving each control point of the
    preceding line by ``l`` along the curve normal (:func:`offset_points`), until a line no
    longer meets the region (Figs 15-16). The smooth guide is first sampled (spacing <= l/2,
    chord error <= 1e-4 l) and the sample is used as the control polygon of a degree-1
    curve: advancing the control points of a coarse cubic would not keep curved lines ``l``
    apart. A line whose tangent ray at an end still meets the region is extended along that
    tangent line until it has left the region (plus ``l``), as the paper does for guides too
    short to reach the boundary.

    Parameters
    ----------
    guide_flat : NurbsCurve
        2D guide in the flat plane (metres). A degree-1 curve with more than two control points
        is first replaced by a cubic through its vertices (offsets of kinks are undefined).
    rod_length : float
        l (m), > 0.
    region : (xmin, ymin, xmax, ymax)
        Box to cover, in the flat plane (the bounds of the flattened trimming loops).
    domain : shapely geometry, optional
        The flattened trimmed domain. When given, folds and self-crossings are reported only
        where they come within ``l`` of it: a line that folds inside a hole (the concave side
        of a guide bending round a hole) is trimmed away there and does no harm. Without it
        the whole region box counts.
    guide_smoothing : "auto" or float
        0 (the default): the guide is advanced exactly as given. A knot spacing ``h > 0`` (m):
        the guide is first replaced by :func:`smooth_flat` ``(guide_flat, h)``. ``"auto"``: the
        guide as given, and only if its offsets fold, the least-squares cubics with knots
        :data:`SMOOTHING_LADDER` of its length apart in turn, the first that does not fold; a
        :class:`GuideSmoothingWarning` then names the knot spacing and the largest deviation.

    Returns
    -------
    GuideFamily

    Raises
    ------
    GuideFoldError
        An offset line that folds on itself inside the region (the offset exceeds the radius
        of curvature on the concave side), naming the line and where; with ``"auto"``, when
        even the coarsest smoothing folds (the error of the guide as given).
    GuideError
        Bad rod length, region or guide_smoothing; a line that crosses itself inside the
        region.

    Examples
    --------
    >>> from gridkit.nurbs import NurbsCurve
    >>> line = NurbsCurve.polyline([[0.0, 5.0], [10.0, 5.0]])    # a straight guide, flat plane (m)
    >>> family = advance(line, 2.0, (0.0, 0.0, 10.0, 10.0))
    >>> family.offsets.tolist()                  # lines 2 m apart, y = 1 .. 9, cover the box
    [-2, -1, 0, 1, 2]
    """
    smoothing = check_guide_smoothing(guide_smoothing)
    families, records = _advance_guides([guide_flat], rod_length, region, domain=domain,
                                        guide_smoothing=smoothing)
    if smoothing == "auto" and records[0].smoothed:
        warnings.warn(GuideSmoothingWarning(_smoothing_message(["the guide"], records,
                                                               "as given")), stacklevel=2)
    return families[0]


# ----------------------------------------------------------------------------------------
# guide smoothing
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GuideSmoothing:
    """What guide smoothing did to one guide (see :func:`smooth_flat`).

    Attributes
    ----------
    curve : NurbsCurve
        The flat-plane curve that was advanced (the guide as given when not smoothed).
    knot_spacing : float
        Knot spacing (m) of the smoothing cubic; 0 when the guide was not smoothed.
    max_deviation : float
        Largest distance (m) between the smoothed and the given guide; 0 when not smoothed.
    reason : str
        With ``"auto"``: the fold of the guides as given that made smoothing necessary.
    straight : bool
        The guide was replaced by a straight line (:func:`straighten_flat`, the last step of
        :data:`SMOOTHING_FALLBACK`; ``knot_spacing`` is then the line's length).
    design_fold : str
        The fold of the guide's own offsets on the surface that the smoothing absorbed
        (``max_deviation`` within the deviation allowed, see :func:`generate
        <gridkit.generation.generate>`); empty when none.
    """

    curve: NurbsCurve
    knot_spacing: float = 0.0
    max_deviation: float = 0.0
    reason: str = ""
    straight: bool = False
    design_fold: str = ""

    @property
    def smoothed(self) -> bool:
        """Whether the guide was replaced by a smoothing cubic."""
        return self.knot_spacing > 0.0


def check_guide_smoothing(value: Any) -> str | float:
    """Validate a ``guide_smoothing`` option: ``"auto"`` or a knot spacing in metres >= 0.

    Raises
    ------
    GuideError
        Anything else (a bool, another string, a negative or non-finite number).
    """
    if isinstance(value, str) and value == "auto":
        return "auto"
    bad = GuideError(f"guide_smoothing must be \"auto\" or a knot spacing in metres >= 0 "
                     f"(0: never smooth), got {value!r}")
    if isinstance(value, (bool, np.bool_, str)):
        raise bad
    try:
        spacing = float(value)
    except (TypeError, ValueError):
        raise bad from None
    if not (math.isfinite(spacing) and spacing >= 0.0):
        raise bad
    return spacing


def _arc_sample(curve: NurbsCurve) -> tuple[np.ndarray, np.ndarray]:
    """``_SMOOTH_SAMPLES`` points of ``curve`` at uniform parameters and their arc lengths."""
    pts = curve.evaluate(np.linspace(*curve.domain, _SMOOTH_SAMPLES))
    arc = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(pts, axis=0)))])
    return pts, arc


def flat_length(curve: NurbsCurve) -> float:
    """Length (m) of a flat curve (polyline through ``_SMOOTH_SAMPLES`` uniform samples)."""
    return float(_arc_sample(curve)[1][-1])


def smooth_flat(curve: NurbsCurve, knot_spacing: float) -> GuideSmoothing:
    """Replace a flat guide by a least-squares cubic B-spline with knots ``knot_spacing`` apart.

    The flattening is piecewise bilinear and a doubly curved roof bends the image of a
    straight uv line locally (on the British Museum the court diagonals map to lines within
    0.4 m of straight, but with radii of curvature of 20-60 m over a few metres near the
    Reading Room); offsets of tens of metres then fold. A least-squares cubic with knots
    metres apart keeps the guide's course and removes the local bends.

    The curve is sampled at ``_SMOOTH_SAMPLES`` uniform parameters; the cubic is parametrised
    by the sample's arc length s, with ``ceil(length / knot_spacing)`` equal spans (at most
    ``_SMOOTH_MAX_SPANS``), fitted by least squares to the samples at their s. The deviation
    reported is ``max |smoothed(s(t)) - guide(t)|`` over a sample 8 times finer (s(t) its arc
    length): a bound on the distance from the guide's points to the smoothed curve and from
    the smoothed curve's points to the guide, both ways.

    Parameters
    ----------
    curve : NurbsCurve
        2D guide in the flat plane (m).
    knot_spacing : float
        Wanted knot spacing (m), > 0; the spacing used is ``length / spans``.

    Returns
    -------
    GuideSmoothing

    Raises
    ------
    GuideError
        Not a 2D curve, a spacing that is not positive, or a degenerate guide.
    """
    if not isinstance(curve, NurbsCurve) or curve.dim != 2:
        raise GuideError("smooth_flat needs the guide as a 2D NurbsCurve in the flat plane")
    spacing = check.length(knot_spacing, "knot_spacing", GuideError)
    pts, arc = _arc_sample(curve)
    length = float(arc[-1])
    if not length > 0.0 or np.any(np.diff(arc) <= 0.0):
        raise GuideError("the guide has a stationary point or zero length; it cannot be "
                         "smoothed")
    spans = min(max(1, math.ceil(length / spacing - 1e-9)), _SMOOTH_MAX_SPANS)
    inner = np.linspace(0.0, length, spans + 1)[1:-1]
    knots = np.concatenate([[0.0] * 4, inner, [length] * 4])
    try:
        control = _finite_fit(arc, pts, knots)
    except (ValueError, np.linalg.LinAlgError):
        raise GuideError(f"the guide could not be smoothed with knots {spacing:.4g} m apart; "
                         "use a larger knot spacing") from None
    smooth = NurbsCurve(3, knots, control)
    # deviation on a sample 8 times finer than the fit's, at matching arc lengths:
    # |smooth(s(t)) - curve(t)| bounds the distance from curve(t) to the smoothed curve and
    # from smooth(s(t)) to the guide, and s(t) runs over the whole smoothed curve
    fine = curve.evaluate(np.linspace(*curve.domain, _DEVIATION_SAMPLES))
    fine_arc = np.concatenate([[0.0], np.cumsum(row_norms(np.diff(fine, axis=0)))])
    fine_arc *= length / fine_arc[-1]
    gap = row_norms(smooth.evaluate(fine_arc) - fine)
    deviation = float(max(gap.max(), row_norms(smooth.evaluate(arc) - pts).max()))
    return GuideSmoothing(curve=smooth, knot_spacing=length / spans, max_deviation=deviation)


def _smoothing_message(labels: Sequence[str], records: Sequence[GuideSmoothing],
                       given: str = "as mapped") -> str:
    """One line: why the guides were smoothed, then each smoothed guide's knot spacing and
    largest deviation."""
    parts = [(f"{label} by a straight line" if r.straight else
              f"{label} with knots {r.knot_spacing:.3g} m apart")
             + f" (within {r.max_deviation:.3g} m of the guide {given})"
             for label, r in zip(labels, records, strict=True) if r.smoothed]
    reason = next((r.reason for r in records if r.smoothed), "")
    reason = reason.removesuffix("; use a less curved guide")
    return (f"{reason}; so the guides {given} were replaced by least-squares cubics in the "
            "flat plane: "
            + ", ".join(parts) + " (guide_smoothing=0 refuses instead)")


def _advance_guides(guides_flat: Sequence[NurbsCurve], rod_length: float,
                    region: tuple[float, float, float, float], *, domain: Any = None,
                    guide_smoothing: str | float = 0.0,
                    smoothable: Sequence[bool] | None = None, labels: Sequence[str] | None = None,
                    design: Sequence[Any] | None = None, absorb_deviation: float = 0.0
                    ) -> tuple[list[GuideFamily], list[GuideSmoothing]]:
    """Advance every guide, with guide smoothing (no warning; see :func:`advance`).

    With ``"auto"`` the guides are first advanced as given; if any folds, every guide marked
    ``smoothable`` is replaced by its least-squares cubic with knots ``f`` of its length apart,
    for ``f`` in :data:`SMOOTHING_LADDER` in turn, until none folds. All smoothable guides take
    the same step of the ladder (both families of a grid are treated alike). A knot spacing
    ``h > 0`` smooths every guide with knots ``h`` apart. Errors name ``labels[k]`` when given.

    ``design`` (per guide, :meth:`Guide.surface_curvature`, a callable giving it, or None)
    judges a fold on the surface when even the ladder's coarsest step folds: a guide whose own
    offsets fold on the surface where the domain needs them is refused
    (:class:`GuideFoldError`, naming its radius on the surface); when no smoothable guide
    does (each has a design), the fold is the flattening's doing and the ladder goes on to
    :data:`SMOOTHING_FALLBACK` (one cubic span, then a straight line), so it is absorbed,
    never refused. A fold of the guide's own offsets on the surface is absorbed the same way
    when a step of the fallback keeps every smoothed guide within ``absorb_deviation`` (m) of
    its given curve (the records then carry the fold in ``design_fold``; :func:`generate
    <gridkit.generation.generate>` refuses it after all if the grid breaks the validity
    contract); otherwise it is refused.
    """
    smoothing = check_guide_smoothing(guide_smoothing)
    curves = list(guides_flat)
    names = list(labels) if labels is not None else [""] * len(curves)
    can_smooth = [True] * len(curves) if smoothable is None else list(smoothable)
    designs = list(design) if design is not None else [None] * len(curves)

    def run(records: list[GuideSmoothing]) -> list[GuideFamily]:
        # every guide's offsets checked (folds, self-crossings) before any family's curves
        # are made: a fold of a later guide wastes no curves of an earlier one
        checked = []
        for name, rec in zip(names, records, strict=True):
            try:
                checked.append(_advance_checked(rec.curve, rod_length, region, domain=domain))
            except GuideError as exc:
                if not name:
                    raise
                raise type(exc)(f"{name}: {exc}") from None
        return [_family(off) for off in checked]

    as_given = [GuideSmoothing(curve=c) for c in curves]
    if smoothing != "auto":
        if smoothing == 0.0:
            return run(as_given), as_given
        records = [smooth_flat(c, float(smoothing)) for c in curves]
        return run(records), records
    try:
        return run(as_given), as_given
    except GuideFoldError as exc:
        if not any(can_smooth):
            raise
        first = exc
    lengths = [flat_length(c) for c in curves]

    def attempt(step: float | str) -> tuple[list[GuideFamily], list[GuideSmoothing]] | None:
        records = [(replace(straighten_flat(c) if step == "line" else
                            smooth_flat(c, float(step) * n), reason=str(first))
                    if ok else GuideSmoothing(curve=c))
                   for c, n, ok in zip(curves, lengths, can_smooth, strict=True)]
        try:
            return run(records), records
        except GuideFoldError:
            return None

    for step in SMOOTHING_LADDER:
        done = attempt(step)
        if done is not None:
            return done
    # judged on the design: a guide whose own offsets fold on the surface is refused; if
    # none does, the fold is the flattening's and the fallback absorbs it
    designs = [shape() if callable(shape) else shape for shape in designs]
    for name, curve, ok, shape in zip(names, curves, can_smooth, designs, strict=True):
        if ok and shape is not None:
            fold = _design_fold(curve, shape, rod_length, region, domain)
            if fold is None:
                continue
            fold = f"{name}: {fold}" if name else fold
            # a curve within absorb_deviation of the design whose offsets do not fold: the
            # design's fold is smaller than what the grid can tell apart; it is absorbed
            for step in SMOOTHING_FALLBACK if absorb_deviation > 0 else ():
                done = attempt(step)
                if done is not None and all(r.max_deviation <= absorb_deviation
                                            for r in done[1] if r.smoothed):
                    return done[0], [replace(r, reason=fold, design_fold=fold)
                                     if r.smoothed else r for r in done[1]]
            raise GuideFoldError(fold)
    if all(shape is not None for ok, shape in zip(can_smooth, designs, strict=True) if ok):
        for step in SMOOTHING_FALLBACK:
            done = attempt(step)
            if done is not None:
                return done
    raise first


def straighten_flat(curve: NurbsCurve) -> GuideSmoothing:
    """Replace a flat guide by the straight line that fits it best (least squares).

    The last resort of guide smoothing (:data:`SMOOTHING_FALLBACK`): a straight guide never
    folds. The line runs through the centroid of ``_SMOOTH_SAMPLES`` arc-length samples of
    the guide along their principal direction, from the projection of the guide's start to
    that of its end. The deviation is the largest distance between the guide's samples and
    the line segment, both ways.

    Parameters
    ----------
    curve : NurbsCurve
        2D guide in the flat plane (m).

    Returns
    -------
    GuideSmoothing
        ``straight`` True, ``knot_spacing`` the line's length (one span).

    Examples
    --------
    >>> arc = NurbsCurve.interpolate(np.array([[0.0, 0.0], [5.0, 1.0], [10.0, 0.0]]))
    >>> line = straighten_flat(arc)
    >>> line.straight, round(line.max_deviation, 2)
    (True, 0.66)
    """
    import shapely

    if not isinstance(curve, NurbsCurve) or curve.dim != 2:
        raise GuideError("straighten_flat needs the guide as a 2D NurbsCurve in the flat plane")
    pts, arc = _arc_sample(curve)
    if not arc[-1] > 0.0:
        raise GuideError("the guide has zero length; it cannot be straightened")
    even = np.column_stack([np.interp(np.linspace(0, arc[-1], pts.shape[0]), arc, pts[:, k])
                            for k in range(2)])
    centre = even.mean(axis=0)
    _, _, vt = np.linalg.svd(even - centre, full_matrices=False)
    direction = vt[0] if np.dot(vt[0], pts[-1] - pts[0]) >= 0 else -vt[0]
    a = centre + np.dot(pts[0] - centre, direction) * direction
    b = centre + np.dot(pts[-1] - centre, direction) * direction
    line = NurbsCurve.polyline(np.stack([a, b]))
    segment = shapely.LineString([a, b])
    path = shapely.LineString(pts)
    along = np.column_stack([np.linspace(a[0], b[0], 257), np.linspace(a[1], b[1], 257)])
    deviation = float(max(shapely.distance(shapely.points(pts), segment).max(),
                          shapely.distance(shapely.points(along), path).max()))
    return GuideSmoothing(curve=line, knot_spacing=float(np.linalg.norm(b - a)),
                          max_deviation=deviation, straight=True)


@dataclass(frozen=True, eq=False)
class _Offsets:
    """A guide sampled and offset by every multiple of the rod length that may be needed."""

    rod: float
    points: np.ndarray          # (n, 2) the polyline sample of the guide
    tangents: np.ndarray        # (n, 2)
    fine_pts: np.ndarray        # (f, 2) the fine sample of the fold test
    fine_tan: np.ndarray        # (f, 2)
    fine_kappa: np.ndarray      # (f,) signed curvature in the flat plane
    ks: np.ndarray              # (K,) offset indices
    dist: np.ndarray            # (K,) offset distances
    side: int                   # index of offset 0 in ks
    keep: np.ndarray            # indices into ks of the lines that meet the region
    lines: np.ndarray           # (K, n + 2, 2) the offset lines with their end extensions
    geoms: Any                  # their shapely linestrings
    near: Any                   # the domain grown by l (or None)
    grown: tuple[float, float, float, float]
    diameter: float


def _offsets(guide_flat: NurbsCurve, rod_length: float,
             region: tuple[float, float, float, float], domain: Any) -> _Offsets:
    """Sample a flat guide and offset it to cover ``region`` (the work of :func:`advance`
    before its fold and self-crossing tests)."""
    rod = check.length(rod_length, "rod_length", GuideError)
    box = _check_region(region)
    if not isinstance(guide_flat, NurbsCurve) or guide_flat.dim != 2:
        raise GuideError("advance needs the guide as a 2D NurbsCurve in the flat plane")
    curve = guide_flat
    if curve.degree == 1 and curve.count > 2:
        curve = _interpolate(np.asarray(curve.control_points), "guide")
    points, tangents, kappa, fine_pts, fine = _smooth_sample(curve, rod)
    fine_tan, fine_kappa = fine[:, :2], fine[:, 2]

    # candidate offsets: enough to sweep the union of the guide's and the region's boxes
    lo = np.minimum(column_min(points), box[:2])
    hi = np.maximum(column_max(points), box[2:])
    diameter = float(np.hypot(*(hi - lo)))
    side = math.ceil(diameter / rod) + 1
    if side > _MAX_LINES_PER_SIDE:
        raise GuideError(f"rod_length {rod} m would need {2 * side + 1} guide-lines to cover a "
                         f"region {diameter:.3g} m across; use a larger rod length")
    ks = np.arange(-side, side + 1)
    dist = ks * rod
    body = offset_points(points, tangents, dist)                 # (K, n, 2)

    # tangent-line extensions at both ends of every line whose end ray still meets the region
    grown = (box[0] - rod, box[1] - rod, box[2] + rod, box[3] + rod)
    e0 = _exit_length(body[:, 0], np.broadcast_to(-tangents[0], body[:, 0].shape), grown)
    e1 = _exit_length(body[:, -1], np.broadcast_to(tangents[-1], body[:, -1].shape), grown)
    e0 = np.where(e0 > 0, e0 + rod, 0.0)
    e1 = np.where(e1 > 0, e1 + rod, 0.0)
    start = body[:, 0] - e0[:, None] * tangents[0]
    end = body[:, -1] + e1[:, None] * tangents[-1]
    lines = np.concatenate([start[:, None], body, end[:, None]], axis=1)

    import shapely

    geoms = shapely.linestrings(lines)
    hits = shapely.intersects(geoms, shapely.box(*box))
    hits[side] = True                                            # the initial guide stays
    sel = np.flatnonzero(hits)
    keep = np.arange(sel.min(), sel.max() + 1)
    near = _grown_domain(domain, rod) if domain is not None else None
    return _Offsets(rod=rod, points=points, tangents=tangents, fine_pts=fine_pts,
                    fine_tan=fine_tan, fine_kappa=fine_kappa, ks=ks, dist=dist, side=side,
                    keep=keep, lines=lines, geoms=geoms, near=near, grown=grown,
                    diameter=diameter)


#: the last domain grown by :func:`_grown_domain`: ``(domain, rod, grown)`` (geometries are
#: immutable, and the domain is held, so it is the same object while it is kept here)
_GROWN: list[tuple[Any, float, Any]] = []


def _grown_domain(domain: Any, rod: float) -> Any:
    """``shapely.buffer(domain, rod)``, made once for the offsets of every guide (and every
    step of the smoothing ladder) advanced in one domain at one rod length."""
    import shapely

    last = _GROWN[0] if _GROWN else None
    if last is not None and last[0] is domain and last[1] == rod:
        return last[2]
    grown = shapely.buffer(domain, rod)
    _GROWN[:] = [(domain, rod, grown)]
    return grown


def _first_fold(off: _Offsets, kappa: np.ndarray) -> tuple[int, int, np.ndarray] | None:
    """The first offset that folds where the domain needs it, judged with the curvature
    ``kappa`` at the fine samples: ``(k, j, point)`` (offset index into ``ks``, fine sample,
    flat point of the cusp) or None.

    The parallel curve C + d N has speed |C'| (1 - d kappa); it cusps where d kappa >= 1
    (offset beyond the radius of curvature on the concave side). Only cusps within l of the
    domain (or of the region, without a domain) count.
    """
    import shapely

    # the (offset, sample) pairs with dist * kappa >= 1 - 1e-9, in that order, among the
    # offsets kept and not on the guide's side, and the samples where one of them can fold:
    # a rounded product is monotone in each factor, so a sample's largest is that of the
    # largest or the smallest distance (the same products as the whole table's)
    row = np.zeros(off.ks.size, bool)
    row[off.keep] = True
    row[off.side] = False
    rows = np.flatnonzero(row)
    if not rows.size:
        return None
    dist = off.dist[rows]
    threshold = 1.0 - 1e-9
    cols = np.flatnonzero(np.maximum(float(dist.max()) * kappa, float(dist.min()) * kappa)
                          >= threshold)
    if not cols.size:
        return None
    r, c = np.nonzero(dist[:, None] * kappa[cols][None, :] >= threshold)
    if not r.size:
        return None
    cand = np.column_stack([rows[r], cols[c]])
    fine_normal = np.stack([-off.fine_tan[:, 1], off.fine_tan[:, 0]], axis=1)
    at = off.fine_pts[cand[:, 1]] + off.dist[cand[:, 0], None] * fine_normal[cand[:, 1]]
    if off.near is not None:
        hit = shapely.contains_xy(off.near, at[:, 0], at[:, 1])
    else:
        hit = np.all((at >= np.array(off.grown[:2])) & (at <= np.array(off.grown[2:])), axis=1)
    if not np.any(hit):
        return None
    first = int(np.flatnonzero(hit)[0])
    k, j = (int(x) for x in cand[first])
    return k, j, at[first]


def _fine_fractions(off: _Offsets) -> np.ndarray:
    """Fractions of the flat arc length at the fine samples of the fold test."""
    arc = _fine_arc(off)
    return arc / max(float(arc[-1]), 1e-300)


def _fine_arc(off: _Offsets) -> np.ndarray:
    """Flat arc length (m) at the fine samples of the fold test, ``(f,)``."""
    return np.concatenate([[0.0], np.cumsum(row_norms(np.diff(off.fine_pts, axis=0)))])


def _member_curvature(arc: np.ndarray, kappa: np.ndarray, rod_length: float) -> np.ndarray:
    """A curve's curvature as a grid of members ``rod_length`` long resolves it: the mean of
    ``kappa`` over the arc ``[s - l / 2, s + l / 2]`` about each sample (cut at the ends).

    A polyline of members ``l`` long turning by ``theta`` at a node has an offset at distance
    ``d`` that folds when about ``d theta / l >= 1``: the turning per member over its length,
    the mean curvature over ``l``, is what the grid's guide-lines fold by. A bend shorter than
    a member (a wiggle that an uneven or rational parametrisation gives a uv-straight guide)
    folds an exact offset in a swallowtail smaller than a member, which the grid cannot
    show and guide smoothing absorbs.

    Parameters
    ----------
    arc : (n,) float
        Arc length at the samples (m), increasing.
    kappa : (n,) float
        Signed curvature there (1/m).
    rod_length : float
        The member length l (m).

    Returns
    -------
    (n,) float
        The mean signed curvature over one member about each sample (1/m).

    Examples
    --------
    >>> s = np.linspace(0.0, 10.0, 1001)
    >>> spike = np.where(np.abs(s - 5.0) < 0.05, 1.0, 0.1)      # radius 1 m over 0.1 m
    >>> mean = _member_curvature(s, spike, 2.0)                   # over a 2 m member
    >>> bool(0.14 < mean.max() < 0.16)                             # 0.1 + 0.9 x 0.1 / 2
    True
    """
    arc = np.asarray(arc, float)
    kappa = np.asarray(kappa, float)
    if arc.size < 2 or not rod_length > 0:
        return kappa.copy()
    area = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(arc))])
    lo = np.clip(arc - 0.5 * rod_length, arc[0], arc[-1])
    hi = np.clip(arc + 0.5 * rod_length, arc[0], arc[-1])
    width = hi - lo
    mean = (np.interp(hi, arc, area) - np.interp(lo, arc, area)) / np.maximum(width, 1e-300)
    return np.where(width > 0, mean, kappa)


def _design_fold(guide_flat: NurbsCurve, design: tuple[np.ndarray, np.ndarray],
                 rod_length: float, region: tuple[float, float, float, float],
                 domain: Any) -> str | None:
    """Whether the guide's own offsets fold on the surface where the domain needs them.

    ``design`` is :meth:`Guide.surface_curvature` (fractions of the guide's length and its
    geodesic curvature); the offsets needed and where they lie come from the flat guide, the
    curvature that makes them fold from the surface, as a grid of members ``rod_length``
    long resolves it (:func:`_member_curvature`: a bend shorter than a member, such as the
    wiggle an uneven or rational parametrisation gives a uv-straight guide, is absorbed,
    not refused). Returns the fold's message, or None.
    """
    off = _offsets(guide_flat, rod_length, region, domain)
    fraction, kappa = design
    arc = _fine_arc(off)
    on_surface = _member_curvature(
        arc, np.interp(arc / max(float(arc[-1]), 1e-300), fraction, kappa), off.rod)
    found = _first_fold(off, on_surface)
    if found is None:
        return None
    k, j, (x, y) = found
    return (f"guide-line offset {int(off.ks[k]):+d} ({abs(off.dist[k]):.4g} m) folds on "
            f"itself near flat ({x:.4g}, {y:.4g}): the guide's radius of curvature on the "
            f"surface there is {1 / abs(on_surface[j]):.4g} m over a member "
            f"({off.rod:.4g} m), less than the offset; use a less curved guide")


def _family(off: _Offsets) -> GuideFamily:
    """The family of the offsets ``off`` checked by :func:`_advance_checked`: the lines
    that meet the region as polylines."""
    keep = off.keep
    curves = _polyline_curves(off.lines[keep], 1e-12 * off.diameter)
    return GuideFamily(lines=curves, offsets=off.ks[keep].astype(np.int64), rod_length=off.rod)


def _advance_checked(guide_flat: NurbsCurve, rod_length: float,
                     region: tuple[float, float, float, float], *, domain: Any = None
                     ) -> _Offsets:
    """The offsets of the guide exactly as given, checked: none folds where the domain needs
    it (:class:`GuideFoldError`) and none crosses itself inside the region
    (:class:`GuideError`)."""
    import shapely

    off = _offsets(guide_flat, rod_length, region, domain)
    found = _first_fold(off, off.fine_kappa)
    if found is not None:
        k, j, (x, y) = found
        raise GuideFoldError(
            f"guide-line offset {int(off.ks[k]):+d} ({abs(off.dist[k]):.4g} m) folds on itself "
            f"near flat ({x:.4g}, {y:.4g}): the guide's radius of curvature there is "
            f"{1 / abs(off.fine_kappa[j]):.4g} m, less than the offset; use a less curved guide")
    keep = off.keep
    # a line whose segments all point into one open half-plane (positive along their mean
    # direction; repeated points aside) is monotone along it, so simple, and so is every piece
    # of it: only the other lines are clipped to the region and checked by shapely
    seg = np.diff(off.lines[keep], axis=1)                        # (k, n - 1, 2)
    seg_len = np.sqrt(np.einsum("knd,knd->kn", seg, seg))
    mean = np.einsum("knd,kn->kd", seg, 1.0 / np.maximum(seg_len, 1e-300))
    mean /= np.maximum(row_norms(mean), 1e-300)[:, None]
    monotone = np.all((np.einsum("knd,kd->kn", seg, mean) > 1e-9 * seg_len)
                      | (seg_len == 0), axis=1)
    check_idx = keep[~monotone]
    if off.near is not None:
        # a line simple within the box of the grown domain is simple within the grown domain
        # (a part of a simple line is simple): only the others are clipped to it
        box = shapely.bounds(off.near)
        check_idx = check_idx[~shapely.is_simple(shapely.clip_by_rect(off.geoms[check_idx],
                                                                      *box))]
        clipped = shapely.intersection(off.geoms[check_idx], off.near)
    else:
        clipped = shapely.clip_by_rect(off.geoms[check_idx], *off.grown)
    simple = shapely.is_simple(clipped)
    if not np.all(simple):
        k = int(check_idx[np.flatnonzero(~simple)[0]])
        where = _self_crossing(off.lines[k])
        name = "the initial guide" if off.ks[k] == 0 else f"guide-line offset {int(off.ks[k]):+d}"
        raise GuideError(f"{name} crosses itself near flat ({where[0]:.4g}, {where[1]:.4g}) "
                         "inside the region; use a guide without loops")
    return off


def _self_crossing(line: np.ndarray) -> np.ndarray:
    """A point where a polyline crosses itself (non-adjacent segments), or its midpoint."""
    a0, a1 = line[:-1], line[1:]
    ia, ib, pts, _, _ = segment_crossings(a0, a1, a0, a1)
    ok = np.abs(ia - ib) > 1
    if np.any(ok):
        return pts[np.flatnonzero(ok)[0]]
    return line[line.shape[0] // 2]


# ----------------------------------------------------------------------------------------
# plane geometry shared with gridkit.generation
# ----------------------------------------------------------------------------------------
def _cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    return ax * by - ay * bx


def _piece_boxes(s0: np.ndarray, s1: np.ndarray, ext: np.ndarray, cell: float, grow: float
                 ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The segments ``s0[i]-s1[i]`` cut into pieces no longer than ``cell`` (m): each piece's
    segment (None when no segment is cut) and its box grown by ``grow`` (m), as x low, y low,
    x high, y high, each ``(pieces,)``."""
    pieces = np.maximum(np.ceil(ext / cell), 1).astype(np.int64)
    owner = None
    cut = np.flatnonzero(pieces > 1)
    if cut.size == 0:                                        # every segment is one piece
        c0, c1 = s0, s1
    else:  # the whole segments first, then the pieces of the cut ones (the pairs found do
        # not depend on the order of the pieces)
        whole = np.flatnonzero(pieces == 1)
        count = pieces[cut]
        which = np.repeat(np.arange(cut.size), count)         # of the cut segments
        first = np.cumsum(count) - count
        k = (np.arange(which.size) - first[which])[:, None]
        s0_cut, s1_cut = s0.take(cut, axis=0), s1.take(cut, axis=0)
        start = s0_cut.take(which, axis=0)
        step = ((s1_cut - s0_cut) / count[:, None]).take(which, axis=0)
        p0 = start + k * step
        p1 = start + (k + 1) * step
        p1[first + count - 1] = s1_cut                      # each last piece ends exactly
        owner = np.concatenate([whole, cut[which]])
        c0 = np.concatenate([s0.take(whole, axis=0), p0])
        c1 = np.concatenate([s1.take(whole, axis=0), p1])
    x0, y0, x1, y1 = c0[:, 0], c0[:, 1], c1[:, 0], c1[:, 1]
    return (owner, np.minimum(x0, x1) - grow, np.minimum(y0, y1) - grow,
            np.maximum(x0, x1) + grow, np.maximum(y0, y1) + grow)


def box_pairs(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
              pad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of segments ``a0[i]-a1[i]``, ``b0[j]-b1[j]`` whose bounding boxes, grown by
    ``pad`` (m), touch or overlap: a superset of the pairs that cross or come within ``pad``.

    A uniform grid in numpy (no geometry objects). Every segment is cut for this search into
    pieces no longer than nine segments in ten of both sets (so a long segment covers a thin
    band of boxes, not its whole box); a pair is kept when a box of a piece of each meets
    (grown by ``pad`` and 1e-9 of the piece length), so the pairs lie between those within
    ``pad`` and those whose whole boxes meet. The set with more pieces is entered in a grid
    of cells a little larger than every piece box, each piece once, in the cell of its box's
    low corner, in cell order; each piece of the other set searches the three rows of cells
    that can hold the low corner of a box meeting its own (a run of cells per row), and the
    boxes found are tested exactly, about ``2**17`` candidates at a time. Pairs are unique,
    sorted by ``(i, j)``; for one set with itself (the same arrays) each pair is searched once
    (each piece takes only the entries after its own in cell order: a pair of pieces that
    meet is found from both) and mirrored.
    Time grows with the number of pieces and of candidate pairs, as a sort of them; memory
    with the pieces and the pairs found.

    Parameters
    ----------
    a0, a1 : (p, 2) float
    b0, b1 : (q, 2) float
    pad : float >= 0

    Returns
    -------
    ia, ib : (c,) int64
        Indices into the ``a`` and ``b`` segments.

    Examples
    --------
    >>> import numpy as np
    >>> a0, a1 = np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([[1.0, 1.0], [6.0, 6.0]])
    >>> b0, b1 = np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]])
    >>> box_pairs(a0, a1, b0, b1)
    (array([0]), array([0]))
    """
    q = b0.shape[0]
    if a0 is b0 and a1 is b1 and q:  # one set with itself: half the pairs, then mirrored
        ia, ib = _box_pairs(a0, a1, b0, b1, pad, upper=True)
        every = np.arange(q, dtype=np.int64)
        pair = np.concatenate([ia * q + ib, ib * q + ia, every * q + every])
        pair.sort()
        return pair // q, pair % q
    return _box_pairs(a0, a1, b0, b1, pad)


#: candidate pairs :func:`box_pairs` tests at a time (their temporaries stay in cache)
_BOX_CHUNK = 1 << 17


def _box_pairs(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
               pad: float = 0.0, upper: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`box_pairs`; with ``upper`` (``a`` and ``b`` the same arrays) only the pairs
    ``i < j``."""
    empty = np.zeros(0, np.int64)
    p, q = a0.shape[0], b0.shape[0]
    if p == 0 or q == 0:
        return empty, empty
    same = a0 is b0 and a1 is b1
    ext_a = row_max(np.abs(a1 - a0))
    ext_b = ext_a if same else row_max(np.abs(b1 - b0))
    lo = np.minimum(column_min(np.minimum(a0, a1)), column_min(np.minimum(b0, b1))) - 2 * pad
    hi = np.maximum(column_max(np.maximum(a0, a1)), column_max(np.maximum(b0, b1))) + 2 * pad
    span = float(np.max(hi - lo))
    if not (np.isfinite(span) and span > 0):
        ia = np.repeat(np.arange(p, dtype=np.int64), q)
        ib = np.tile(np.arange(q, dtype=np.int64), p)
        return (ia[ia < ib], ib[ia < ib]) if upper else (ia, ib)
    # pieces as long as nine segments in ten (most segments stay whole: cutting the many
    # segments of about the typical length in two would double the boxes), and no more than
    # about 4 (p + q) cells of that size, nor pieces below rounding of the span
    cell = float(np.percentile(np.concatenate([ext_a, ext_b]), 90)) + 2.0 * pad
    cell = max(cell, span / (2.0 * math.sqrt(p + q)), 1e-12 * span)
    grow = pad + 1e-9 * cell  # a point on a box's wall meets the box
    box_a = _piece_boxes(a0, a1, ext_a, cell, grow)
    box_b = box_a if same else _piece_boxes(b0, b1, ext_b, cell, grow)
    swap = box_b[1].size < box_a[1].size
    own_s, lxs, lys, hxs, hys = box_b if swap else box_a      # the set that searches
    own_e, lxe, lye, hxe, hye = box_a if swap else box_b      # the set entered in the grid
    # cells as large as the pieces and a little larger than every box: a box meeting another
    # has its low corner in the other's cells or in the row or column of cells below them;
    # no more than about 4 (p + q) cells
    size = max(cell, float((hxs - lxs).max()), float((hys - lys).max()),
               float((hxe - lxe).max()), float((hye - lye).max())) * (1 + 1e-6) + 1e-9 * span
    width = int(math.ceil(span / size)) + 4
    key = ((np.floor((lye - lo[1]) / size).astype(np.int64) + 1) * width
           + np.floor((lxe - lo[0]) / size).astype(np.int64) + 1)
    order = stable_argsort(key)
    begin = np.zeros(width * width + 1, np.int64)           # each cell's first sorted entry
    np.cumsum(np.bincount(key, minlength=width * width), out=begin[1:])
    # boxes as rows (low x, low y, high x, high y): one gather per candidate and side; the
    # entered ones in cell order, so that the candidates of one cell are neighbours in memory
    rows_e = np.stack([lxe, lye, hxe, hye], axis=1).take(order, axis=0)
    # the searched cells, in key coordinates (cell + 1; below 0 there is no cell)
    gx0 = np.maximum(np.floor((lxs - lo[0]) / size).astype(np.int64), 0)
    gx1 = np.floor((hxs - lo[0]) / size).astype(np.int64) + 1
    gy0 = np.maximum(np.floor((lys - lo[1]) / size).astype(np.int64), 0)
    gy1 = np.floor((hys - lo[1]) / size).astype(np.int64) + 1
    # the searching boxes in cell order too, so that consecutive searches read neighbouring
    # entries (the pairs are sorted at the end: the order of the search changes none)
    walk = stable_argsort(gy0 * width + gx0)
    gx0, gx1, gy0, gy1 = gx0[walk], gx1[walk], gy0[walk], gy1[walk]
    rows_s = np.stack([lxs, lys, hxs, hys], axis=1).take(walk, axis=0)
    # one set with itself: a pair of boxes that meet is found from each of the two (each
    # box's low corner lies in the other's searched cells), so each box takes only the
    # entries after its own in cell order (those before it find it): half the candidates
    half = upper and same
    if half:
        after = np.empty(order.size, np.int64)
        after[order] = np.arange(1, order.size + 1)           # own entry position + 1
        after = after[walk]
    starts, counts = [], []
    for row in range(3):                  # a box spans at most two rows: three to search
        y = (gy0 + row) * width
        first = begin[y + gx0]
        if half:
            first = np.maximum(first, after)
        starts.append(first)
        counts.append(np.where(gy0 + row <= gy1,
                               np.maximum(begin[y + gx1 + 1] - first, 0), 0))
    start = np.stack(starts, axis=1).ravel()                 # each box's three rows together
    count = np.stack(counts, axis=1).ravel()
    ends = np.cumsum(count)
    total = int(ends[-1])
    if total == 0:
        return empty, empty
    ids_s = walk if own_s is None else own_s[walk]            # segments, in search order
    ids_e = order if own_e is None else own_e[order]          # of the entries in cell order
    # the candidates in runs of about _BOX_CHUNK (each a run of whole box rows): their
    # temporaries stay small (in cache, and no fresh pages per call at a million segments)
    cuts = np.searchsorted(ends, np.arange(_BOX_CHUNK, total, _BOX_CHUNK), side="right")
    bounds = np.concatenate([[0], cuts, [count.size]]).tolist()
    found = []
    for r0, r1 in zip(bounds[:-1], bounds[1:], strict=True):
        if r1 <= r0:
            continue
        run = count[r0:r1]
        size = int(ends[r1 - 1] - (ends[r0 - 1] if r0 else 0))
        if size == 0:
            continue
        es = np.repeat(np.arange(r0, r1, dtype=np.int64) // 3, run)
        at = np.repeat(start[r0:r1] - (np.cumsum(run) - run), run) + np.arange(size)  # sorted
        if upper and not half:  # each pair of segments once, from its lower index
            below = ids_s[es] < ids_e[at]
            es, at = es[below], at[below]
        bs, be = rows_s.take(es, axis=0), rows_e.take(at, axis=0)
        meet = ((np.maximum(bs[:, 0], be[:, 0]) <= np.minimum(bs[:, 2], be[:, 2]))
                & (np.maximum(bs[:, 1], be[:, 1]) <= np.minimum(bs[:, 3], be[:, 3])))
        hit_s, hit_e = ids_s[es[meet]], ids_e[at[meet]]
        if half:  # each pair once, as (lower, higher) segment; a segment's own pieces none
            two = hit_s != hit_e
            hit_s, hit_e = (np.minimum(hit_s[two], hit_e[two]),
                            np.maximum(hit_s[two], hit_e[two]))
        found.append(hit_e * q + hit_s if swap else hit_s * q + hit_e)
    pair = np.concatenate(found) if found else empty
    pair.sort()
    if pair.size and (own_s is not None or own_e is not None):  # pieces of a pair may meet twice
        pair = pair[np.concatenate([[True], pair[1:] != pair[:-1]])]
    return pair // q, pair % q


def segment_crossings(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All crossings between segments ``a0[i]-a1[i]`` and ``b0[j]-b1[j]`` (vectorised).

    Candidate pairs are those whose bounding boxes meet (:func:`box_pairs`, a uniform grid);
    each pair is then tested exactly with orientation signs under a half-open rule (a point on
    a line counts as being on its non-positive side). With that rule a chain that crosses
    another chain at a shared vertex is counted exactly once, and a chain that only touches
    another (a tangency) is counted zero or two times at the same point, never once.

    Parameters
    ----------
    a0, a1 : (p, 2) float
        Segment ends of the first set.
    b0, b1 : (q, 2) float
        Segment ends of the second set.

    Returns
    -------
    ia, ib : (c,) int
        Indices of the crossing segment pairs, sorted by ``(ia, ib)``.
    points : (c, 2) float
        Crossing points (computed on the ``a`` segments).
    fa, fb : (c,) float
        Fractions along ``a`` and ``b`` segments, in [0, 1].
    """
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0),
             np.zeros(0))
    if a0.shape[0] == 0 or b0.shape[0] == 0:
        return empty
    same = a0 is b0 and a1 is b1
    # one set with itself: each pair once (a segment never crosses itself under the rule), the
    # test being symmetric to the bit: the pair (j, i) computes the same four sides as (i, j)
    ia, ib = _box_pairs(a0, a1, b0, b1, upper=True) if same else box_pairs(a0, a1, b0, b1)
    return _crossings_of(a0, a1, b0, b1, ia, ib, mirror=same)


def self_crossings(a0: np.ndarray, a1: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The crossings of segments ``a0[i]-a1[i]`` among themselves, each pair once: what
    :func:`segment_crossings` ``(a0, a1, a0, a1)`` gives with ``ia < ib`` (the same arrays,
    in the same order), without the mirrored half.

    Examples
    --------
    >>> import numpy as np
    >>> a0, a1 = np.array([[0.0, 0.0], [0.0, 1.0]]), np.array([[1.0, 1.0], [1.0, 0.0]])
    >>> ia, ib, points, _, _ = self_crossings(a0, a1)
    >>> ia.tolist(), ib.tolist(), points.tolist()
    ([0], [1], [[0.5, 0.5]])
    """
    ia, ib = _box_pairs(a0, a1, a0, a1, upper=True)
    return _crossings_of(a0, a1, a0, a1, ia, ib, mirror=False)


def _crossings_of(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                  ia: np.ndarray, ib: np.ndarray, mirror: bool
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The crossings among candidate pairs ``(ia, ib)`` (:func:`segment_crossings`); with
    ``mirror`` (one set, pairs ``i < j``) each crossing also as ``(j, i)``."""
    if ia.size == 0:
        return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0),
                np.zeros(0))
    parts = []
    for at in range(0, ia.size, _BOX_CHUNK):    # in runs: small temporaries
        ja, jb = ia[at:at + _BOX_CHUNK], ib[at:at + _BOX_CHUNK]
        p0, p1, q0, q1 = (a0.take(ja, axis=0), a1.take(ja, axis=0), b0.take(jb, axis=0),
                          b1.take(jb, axis=0))
        dax, day = p1[:, 0] - p0[:, 0], p1[:, 1] - p0[:, 1]
        dbx, dby = q1[:, 0] - q0[:, 0], q1[:, 1] - q0[:, 1]
        s0 = _cross(dax, day, q0[:, 0] - p0[:, 0], q0[:, 1] - p0[:, 1])   # side of q0 wrt a
        s1 = _cross(dax, day, q1[:, 0] - p0[:, 0], q1[:, 1] - p0[:, 1])
        r0 = _cross(dbx, dby, p0[:, 0] - q0[:, 0], p0[:, 1] - q0[:, 1])   # side of p0 wrt b
        r1 = _cross(dbx, dby, p1[:, 0] - q0[:, 0], p1[:, 1] - q0[:, 1])
        hit = ((s0 > 0) != (s1 > 0)) & ((r0 > 0) != (r1 > 0))
        s0, s1, r0, r1 = s0[hit], s1[hit], r0[hit], r1[hit]
        parts.append((ja[hit], jb[hit], np.clip(r0 / (r0 - r1), 0.0, 1.0),
                      np.clip(s0 / (s0 - s1), 0.0, 1.0)))
    ia, ib, fa, fb = (np.concatenate(x) for x in zip(*parts, strict=True))
    if mirror:
        q = a0.shape[0]
        ia, ib, fa, fb = (np.concatenate([ia, ib]), np.concatenate([ib, ia]),
                          np.concatenate([fa, fb]), np.concatenate([fb, fa]))
        order = np.argsort(ia * q + ib)
        ia, ib, fa, fb = ia[order], ib[order], fa[order], fb[order]
    a0_hit = a0.take(ia, axis=0)
    points = a0_hit + fa[:, None] * (a1.take(ia, axis=0) - a0_hit)
    return ia, ib, points, fa, fb
