"""The designer's guide-line parameters as pure geometry: crossing point, rotation and bend.

The interactive designer (:class:`gridkit.widgets.Designer`), a case file's ``[design]`` table
and the sweeps of :mod:`gridkit.exploration` reshape the guides the same way, with this one
implementation (no ipywidgets needed):

1. the starting guides (a case's guides, or the two diagonals of the uv domain) are mapped into
   the flat plane and sampled at :data:`GUIDE_SAMPLES` points (:func:`start_points`);
2. :func:`reshape` moves them as the designer's controls do (:class:`GuideDesign`, metres in
   the flat plane, degrees): ``cross_x`` / ``cross_y`` move both guides together, so their
   crossing point moves; ``rotate_i`` turns guide i about the crossing point of the two
   starting guides (about its own midpoint when there is a single guide or they do not cross);
   ``bend_i`` bows guide i sideways by a parabolic offset ``4 s (1 - s) bend`` along the left
   normal of its chord, ``s`` the arc-length fraction (:func:`bend_guide`);
3. :func:`generate_designed` interpolates each reshaped polyline by a cubic in the flat plane
   and generates the grid; with ``guide_smoothing="auto"``, if the guides fold when advanced,
   they are replaced by :func:`gridkit.guides.smooth_flat` cubics with knots 1/8, then 1/4,
   then 1/2 of their length apart (:data:`gridkit.guides.SMOOTHING_LADDER`), the first step at
   which none folds.

With every parameter at zero the guides are the starting ones, resampled and interpolated in
the flat plane (what the designer shows before a control is moved).

Examples
--------
>>> import numpy as np
>>> line = np.array([[0.0, 0.0], [10.0, 0.0]])
>>> (bend_guide(line, rotate_deg=90.0, pivot=(0.0, 0.0)).round(6) + 0.0).tolist()
[[0.0, 0.0], [0.0, 10.0]]
>>> GuideDesign(cross_x=2.0, rotate_1=10.0).to_data()["rotate_1"]
10.0
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit import _validate as check
from gridkit.errors import GuideError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.flattening import Flattening
    from gridkit.grid import Grid
    from gridkit.guides import Guide, GuideSmoothing
    from gridkit.metrics import ValidityLimits
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

__all__ = ["DESIGN_KEYS", "GUIDE_SAMPLES", "GuideDesign", "bend_guide", "designed_guides",
           "generate_designed", "guide_crossing", "reshape", "start_points"]

GUIDE_SAMPLES = 65
"""Points at which a starting guide is sampled before being reshaped and re-interpolated."""


@dataclass(frozen=True)
class GuideDesign:
    """The designer's guide-line parameters (a case file's ``[design]`` table).

    Attributes
    ----------
    cross_x, cross_y : float
        Move of both guides, so of their crossing point, in the flat plane (m).
    rotate_1, rotate_2 : float
        Counter-clockwise rotation of guide 1 / guide 2 about the starting guides' crossing
        point (degrees).
    bend_1, bend_2 : float
        Sideways bow of guide 1 / guide 2 at its middle, along the left normal of its chord
        (m).

    Raises
    ------
    GuideError
        A value that is not a finite number.

    Examples
    --------
    >>> design = GuideDesign(cross_x=1.5, bend_2=-3.0)
    >>> design.rotate(1), design.bend(2), design.is_identity
    (0.0, -3.0, False)
    """

    cross_x: float = 0.0
    cross_y: float = 0.0
    rotate_1: float = 0.0
    rotate_2: float = 0.0
    bend_1: float = 0.0
    bend_2: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            unit = "deg" if f.name.startswith("rotate") else "m"
            value = check.number(getattr(self, f.name), f"design.{f.name}", GuideError,
                                 unit=unit)
            object.__setattr__(self, f.name, value)

    def rotate(self, guide: int) -> float:
        """Rotation of guide ``guide`` (1 or 2), degrees."""
        return float(getattr(self, f"rotate_{guide}"))

    def bend(self, guide: int) -> float:
        """Bend of guide ``guide`` (1 or 2), metres."""
        return float(getattr(self, f"bend_{guide}"))

    @property
    def is_identity(self) -> bool:
        """Whether every parameter is zero."""
        return all(getattr(self, f.name) == 0.0 for f in fields(self))

    def to_data(self) -> dict[str, float]:
        """The parameters as plain data (the keys of ``[design]``)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def replace(self, **changes: float) -> GuideDesign:
        """A copy with some parameters changed (validated)."""
        return replace(self, **changes)


#: the keys of a case file's ``[design]`` table (the designer's control names)
DESIGN_KEYS: tuple[str, ...] = tuple(f.name for f in fields(GuideDesign))


def bend_guide(points: np.ndarray, *, shift: Sequence[float] = (0.0, 0.0),
               rotate_deg: float = 0.0, bend: float = 0.0,
               pivot: Sequence[float] | None = None) -> np.ndarray:
    """Reshape a flat-plane guide polyline: bow, rotate about ``pivot``, then shift.

    Parameters
    ----------
    points : (k, 2) float
        Guide polyline in the flat plane (m), k >= 2.
    shift : (2,) float
        Translation (m).
    rotate_deg : float
        Counter-clockwise rotation about ``pivot`` (degrees).
    bend : float
        Sideways bow at the middle of the guide (m), along the left normal of its chord;
        the offset is ``4 s (1 - s) bend`` with ``s`` the arc-length fraction.
    pivot : (2,) float, optional
        Centre of rotation; default the polyline's arc-length midpoint.

    Returns
    -------
    (k, 2) float

    Raises
    ------
    GuideError
        A polyline of zero length.

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.column_stack([np.linspace(0.0, 10.0, 3), np.zeros(3)])
    >>> bend_guide(pts, bend=2.0).tolist()          # the middle point moves 2 m to the left
    [[0.0, 0.0], [5.0, 2.0], [10.0, 0.0]]
    """
    pts = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if not total > 0:
        raise GuideError("a guide-line has zero length; give at least two distinct points")
    s = s / total
    if pivot is None:
        pivot = np.array([np.interp(0.5, s, pts[:, 0]), np.interp(0.5, s, pts[:, 1])])
    pivot = np.asarray(pivot, float)
    chord = pts[-1] - pts[0]
    chord_len = np.linalg.norm(chord)
    normal = (np.array([-chord[1], chord[0]]) / chord_len if chord_len > 0
              else np.array([0.0, 1.0]))
    pts = pts + np.outer(4.0 * s * (1.0 - s) * bend, normal)
    angle = math.radians(rotate_deg)
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    pts = (pts - pivot) @ rot.T + pivot
    return pts + np.asarray(shift, float)


def guide_crossing(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """First intersection point ``(2,)`` of two polylines ``(k, 2)``, or None.

    Examples
    --------
    >>> import numpy as np
    >>> guide_crossing(np.array([[0.0, 0.0], [2.0, 2.0]]), np.array([[0.0, 2.0], [2.0, 0.0]]))
    array([1., 1.])
    """
    from shapely import LineString, Point

    inter = LineString(a).intersection(LineString(b))
    if inter.is_empty:
        return None
    if isinstance(inter, Point):
        return np.array([inter.x, inter.y])
    geoms = getattr(inter, "geoms", [inter])
    first = geoms[0]
    return np.asarray(first.coords[0], float)


def start_points(flattening: Flattening, guides: Sequence[Any] = ()) -> list[np.ndarray]:
    """The starting guides as flat-plane polylines ``(GUIDE_SAMPLES, 2)`` (m).

    Parameters
    ----------
    flattening : Flattening
        The flat plane the guides are reshaped in.
    guides : sequence of Guide, NurbsCurve or (k, 2) uv array
        One or two starting guides (bare curves and arrays are in uv); none: the two diagonals
        of the surface's uv domain.

    Returns
    -------
    list of (GUIDE_SAMPLES, 2) float
    """
    from gridkit.guides import Guide
    from gridkit.nurbs import NurbsCurve

    if len(guides) > 2:
        raise GuideError(f"the designer takes one or two guides, got {len(guides)}")
    if not guides:
        (u0, u1), (v0, v1) = flattening.surface.domain
        s = np.linspace(0.0, 1.0, GUIDE_SAMPLES)[:, None]
        d1 = np.array([u0, v0]) + s * np.array([u1 - u0, v1 - v0])
        d2 = np.array([u0, v1]) + s * np.array([u1 - u0, v0 - v1])
        return [np.asarray(flattening.to_flat(d), float) for d in (d1, d2)]
    out = []
    for guide in guides:
        if not isinstance(guide, Guide):
            guide = Guide(guide if isinstance(guide, NurbsCurve) else np.asarray(guide, float),
                          space="uv")
        out.append(np.asarray(guide.to_flat(flattening).sample(GUIDE_SAMPLES), float))
    return out


def _pivot(base: Sequence[np.ndarray]) -> np.ndarray | None:
    """The centre every guide turns about: the starting guides' crossing, or None."""
    return guide_crossing(*base) if len(base) == 2 else None


def reshape(base: Sequence[np.ndarray], design: GuideDesign,
            pivot: np.ndarray | None | str = "crossing") -> list[np.ndarray]:
    """The starting polylines moved, turned and bent by ``design``.

    Parameters
    ----------
    base : sequence of (k, 2) float
        One or two starting guides in the flat plane (:func:`start_points`), m.
    design : GuideDesign
    pivot : (2,) float, None or "crossing"
        Centre of rotation; ``"crossing"``: the crossing point of the two starting guides
        (None, each guide's midpoint, when there is a single guide or they do not cross).

    Returns
    -------
    list of (k, 2) float

    Raises
    ------
    GuideError
        A second guide's parameter set (``rotate_2``, ``bend_2``) with a single guide.

    Examples
    --------
    >>> import numpy as np
    >>> a = np.array([[-1.0, 0.0], [1.0, 0.0]])
    >>> b = np.array([[0.0, -1.0], [0.0, 1.0]])
    >>> moved = reshape([a, b], GuideDesign(cross_x=1.0, rotate_2=90.0))
    >>> [(p.round(6) + 0.0).tolist() for p in moved]
    [[[0.0, 0.0], [2.0, 0.0]], [[2.0, 0.0], [0.0, 0.0]]]
    """
    if not isinstance(design, GuideDesign):
        raise GuideError(f"design must be a GuideDesign, got {type(design).__name__}")
    if len(base) == 1 and (design.rotate_2 != 0.0 or design.bend_2 != 0.0):
        raise GuideError("design.rotate_2 and design.bend_2 shape a second guide, and there is "
                         "only one; set them to 0 or give two guides")
    centre = _pivot(base) if isinstance(pivot, str) else pivot
    shift = (design.cross_x, design.cross_y)
    return [bend_guide(points, shift=shift, rotate_deg=design.rotate(i), bend=design.bend(i),
                       pivot=centre)
            for i, points in enumerate(base, start=1)]


def designed_guides(points: Sequence[np.ndarray], flattening: Flattening,
                    trimmed: TrimmedSurface, smoothing: float | None = None
                    ) -> tuple[list[Guide], list[GuideSmoothing]]:
    """Flat-plane guides through reshaped polylines: a cubic through each.

    Parameters
    ----------
    points : sequence of (k, 2) float
        The reshaped guides (:func:`reshape`), flat plane, m.
    flattening : Flattening
    trimmed : TrimmedSurface
        The surface (a guide must cross it).
    smoothing : float, optional
        None: the cubic through the points; a fraction f: that cubic replaced by
        :func:`gridkit.guides.smooth_flat` with knots f of its length apart.

    Returns
    -------
    guides : list of Guide
        ``Guide(curve, space="flat")``, one per polyline.
    records : list of GuideSmoothing
        What smoothing did to each (knot spacing 0 when not smoothed).

    Raises
    ------
    GuideError
        When a guide has no point inside the trimmed surface (pushed off it).
    """
    from gridkit.guides import Guide, GuideSmoothing, smooth_flat
    from gridkit.nurbs import NurbsCurve

    guides, records = [], []
    for i, pts in enumerate(points, start=1):
        uv = np.asarray(flattening.to_uv(pts), float)
        ok = np.all(np.isfinite(uv), axis=1)
        inside = np.zeros(len(pts), bool)
        if ok.any():
            inside[ok] = np.asarray(trimmed.contains(uv[ok]), bool)
        if not inside.any():
            raise GuideError(f"guide {i} lies entirely off the surface; move it back so "
                             "that it crosses the trimmed surface")
        curve: NurbsCurve = NurbsCurve.interpolate(pts, degree=3)
        record = GuideSmoothing(curve=curve)
        if smoothing is not None:
            record = smooth_flat(curve, smoothing * curve.length())
        records.append(record)
        guides.append(Guide(record.curve, space="flat"))
    return guides, records


def _smoothing_report(records: Sequence[GuideSmoothing]) -> Mapping[str, list[float]] | None:
    """``GenerateReport.guide_smoothing`` of the smoothing records (None: none smoothed)."""
    if not any(r.smoothed for r in records):
        return None
    return {"knot_spacing_m": [float(r.knot_spacing) for r in records],
            "max_deviation_m": [float(r.max_deviation) for r in records]}


def generate_designed(trimmed: TrimmedSurface, points: Sequence[np.ndarray],
                      rod_length: float, pattern: str = "quad", *, flattening: Flattening,
                      merge_tolerance: float = 0.3,
                      guide_smoothing: str | float = "auto",
                      validity_limits: ValidityLimits | None = None) -> Grid:
    """Generate the grid of reshaped guides, as the designer does.

    Parameters
    ----------
    trimmed : TrimmedSurface
    points : sequence of (k, 2) float
        One or two reshaped guides in the flat plane (:func:`reshape`), m.
    rod_length : float
        Target member length l (m).
    pattern : {"quad", "triangle"}
    flattening : Flattening
        The flattening ``points`` are in.
    merge_tolerance : float
        As :func:`gridkit.generation.generate`'s.
    guide_smoothing : "auto", 0 or float
        ``"auto"``: the cubics through the points, and only if their offsets fold, the
        smoothing cubics of :data:`gridkit.guides.SMOOTHING_LADDER` (fractions of each guide's
        length) in turn, the first at which none folds; ``0``: never smooth (a fold raises);
        ``h > 0``: every guide smoothed with knots ``h`` m apart (``generate``'s smoothing).
    validity_limits : ValidityLimits or None
        As :func:`gridkit.generation.generate`'s.

    Returns
    -------
    Grid
        With ``generate``'s report, whose ``guide_smoothing`` records the designer's smoothing
        (knot spacing and largest deviation per guide, m) when it smoothed.

    Raises
    ------
    GuideError
        A guide off the surface, or offsets that fold even at the coarsest smoothing.
    GenerateError
        As :func:`gridkit.generation.generate`.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.flattening import flatten
    >>> roof = builtin_surface("relaxation_example")
    >>> flat = flatten(roof)
    >>> base = start_points(flat, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]])
    >>> grid = generate_designed(roof, reshape(base, GuideDesign(rotate_1=10.0)), 4.0,
    ...                          flattening=flat)
    >>> grid.n_nodes
    111
    """
    grid, _, _ = _generate_designed(trimmed, points, rod_length, pattern,
                                    flattening=flattening, merge_tolerance=merge_tolerance,
                                    guide_smoothing=guide_smoothing,
                                    validity_limits=validity_limits)
    return grid


def _generate_designed(trimmed: TrimmedSurface, points: Sequence[np.ndarray],
                       rod_length: float, pattern: str, *, flattening: Flattening,
                       merge_tolerance: float, guide_smoothing: str | float,
                       validity_limits: ValidityLimits | None = None
                       ) -> tuple[Grid, float | None, list[GuideSmoothing]]:
    """:func:`generate_designed`, also returning the ladder's fraction used (None: none) and
    the smoothing records (the designer's status line)."""
    from gridkit.generation import generate
    from gridkit.guides import SMOOTHING_LADDER, GuideFoldError, check_guide_smoothing

    smoothing = check_guide_smoothing(guide_smoothing)
    if smoothing != "auto":
        guides, records = designed_guides(points, flattening, trimmed)
        grid = generate(trimmed, guides, rod_length, pattern=pattern, flattening=flattening,
                        merge_tolerance=merge_tolerance, guide_smoothing=smoothing,
                        validity_limits=validity_limits)
        return grid, None, records
    ladder = (None, *SMOOTHING_LADDER)
    for attempt, fraction in enumerate(ladder):
        guides, records = designed_guides(points, flattening, trimmed, fraction)
        try:
            grid = generate(trimmed, guides, rod_length, pattern=pattern,
                            flattening=flattening, merge_tolerance=merge_tolerance,
                            guide_smoothing=0.0, validity_limits=validity_limits)
        except GuideFoldError:
            if attempt == len(ladder) - 1:
                raise
            continue
        report = _smoothing_report(records)
        if report is not None:
            grid = grid.with_report(replace(grid.report, guide_smoothing=report))
        return grid, fraction, records
    raise AssertionError("unreachable")  # pragma: no cover
