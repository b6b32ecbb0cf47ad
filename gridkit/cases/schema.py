"""The case-file schema: TOML tables -> a validated :class:`Case` (``docs/case-format.md``).

:func:`load_case` reads a TOML file and :func:`case_from_dict` validates the parsed document:
every key is checked (unknown, missing, mistyped or invalid keys are reported as
``<file>: <key>: <what is wrong; what would be valid>``), and the tables are mapped onto
gridkit's own values: an explicit ``[surface]`` is :meth:`NurbsSurface.from_data`, a ``nurbs``
loop or guide :meth:`NurbsCurve.from_data`, ``[relax]`` the parameters of a method of
:data:`gridkit.relaxation.METHODS` (:class:`FairParams` by default), ``[output] formats`` the
formats of :data:`gridkit.exchange.FORMATS`, ``[flattening] method`` a key of
:data:`gridkit.flattening.METHODS`, ``[design]`` a :class:`gridkit.design.GuideDesign` (the
designer's guide-line parameters).

Case files are data: they are parsed with :mod:`tomllib` and never evaluated.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._validate import (
    data_array,
    data_boolean,
    data_integer,
    data_keys,
    data_number,
    data_string,
    data_table,
    type_name,
)
from gridkit.cases.builtins import _BUILTINS, builtin_surface
from gridkit.design import DESIGN_KEYS, GuideDesign
from gridkit.errors import CaseError, GridkitError, MissingExtraError
from gridkit.exchange.formats import FORMATS, SURFACE_SUFFIXES, format_for

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.guides import Guide
    from gridkit.metrics import ValidityLimits
    from gridkit.nurbs import NurbsSurface
    from gridkit.relaxation import FairParams, ParticleSpringParams
    from gridkit.trim import TrimmedSurface

__all__ = ["OUTPUT_FORMATS", "Case", "case_from_dict", "load_case", "read_toml"]

#: the exchange formats a case can ask for (written as ``grid.<suffix>``): every registry format
#: but json and csv, which a run always writes in its own layout
_EXCHANGE = tuple(f for f in FORMATS if f.name not in ("json", "csv"))
#: every output format a case may ask for; json, csv are always written, html on request
OUTPUT_FORMATS: tuple[str, ...] = ("json", "csv", "html", *(f.name for f in _EXCHANGE))
_EXCHANGE_FORMATS = {f.name: f.suffixes[0] for f in _EXCHANGE}
#: other names accepted in ``[output] formats`` (the formats' other suffixes: stp, igs)
_FORMAT_ALIASES = {s.lstrip("."): f.name for f in _EXCHANGE for s in f.suffixes[1:]}
_SURFACE_FILE_SUFFIXES = SURFACE_SUFFIXES
#: the labels of the formats a surface is read from ("STEP, IGES, BREP or Rhino .3dm")
_SURFACE_LABELS = [f.label for f in FORMATS if f.read is not None]
_SURFACE_WORDS = ", ".join(_SURFACE_LABELS[:-1]) + " or " + _SURFACE_LABELS[-1]
#: the keys of [surface] that choose a face of a file, besides face (Format.selects)
_FACE_SELECTIONS = tuple(dict.fromkeys(k for f in FORMATS for k in f.selects))
_PATTERNS = ("quad", "triangle")
#: points of a ``points_xyz`` guide must lie this close to the surface (m)
_XYZ_GUIDE_TOLERANCE = 0.01

_TOP_KEYS = {"name": True, "description": False, "surface": True, "boundary": False,
             "guides": True, "grid": True, "flattening": False, "design": False,
             "relax": False, "output": False, "validity": False}
#: the keys of an explicit NURBS surface (NurbsSurface.to_data / from_data)
_NURBS_SURFACE_KEYS = ("degree_u", "degree_v", "knots_u", "knots_v", "control_points",
                       "weights")
_SURFACE_KEYS = ("builtin", "file", "face", *_FACE_SELECTIONS, *_NURBS_SURFACE_KEYS)
_FLATTENING_KEYS = ("method",)
_BOUNDARY_KEYS = ("outer", "holes")
_LOOP_KINDS = ("polyline", "circle", "nurbs")
_GUIDE_KINDS = ("polyline", "nurbs", "points_xyz")
_GRID_KEYS = ("rod_length", "pattern", "merge_tolerance", "resolution", "guide_smoothing")
# [relax]: "enabled", "method" and the fields of the method's parameter class
# (gridkit.relaxation.METHODS), each read by the kind of its default value
_RELAX_COMMON_KEYS = ("enabled", "method")
#: upper bound of relax.iterations and relax.initial_iterations (the particle spring preallocates
#: one history value per iteration; 10 million is hours of relaxation on any grid)
_MAX_RELAX_ITERATIONS = 10_000_000
_OUTPUT_KEYS = ("formats", *(f.name for f in _EXCHANGE if f.options))
# [validity]: accept_invalid, and the limits of gridkit.metrics.ValidityLimits but the merge
# tolerance (that is grid.merge_tolerance)
_VALIDITY_LIMIT_KEYS = ("min_triangle_angle_deg", "min_quad_angle_deg", "min_face_area",
                        "min_member_angle_deg")
_VALIDITY_KEYS = ("accept_invalid", *_VALIDITY_LIMIT_KEYS)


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
        Whether :func:`gridkit.relax` runs after generation.
    relax_params : FairParams or ParticleSpringParams
        Relaxation parameters.
    output_formats : tuple of str
        Requested formats (subset of :data:`OUTPUT_FORMATS`).
    output_options : mapping
        Format name -> the writer's options given in ``[output.<name>]`` (e.g. ``ifc``:
        ``member_diameter``, ``wall_thickness``); formats without a table are absent.
    merge_tolerance : float
        Node merge tolerance as a fraction of ``rod_length`` (passed to ``generate``).
    resolution : tuple of int or None
        Flattening lattice ``(N, M)``, or None for the flattening module's default.
    description : str
        Optional free text.
    guide_smoothing : "auto" or float
        Knot spacing (m) of the least-squares cubic that replaces each guide once mapped to the
        flat plane (0: never); ``"auto"``: only if the guides as mapped fold when advanced
        (passed to :func:`gridkit.generation.generate`).
    surface_file : pathlib.Path or None
        The CAD file the surface was read from (``surface.file``), if any.
    flattening_method : str
        The flattening method (``[flattening] method``), a key of
        :data:`gridkit.flattening.METHODS`; ``"equal_area"`` (the paper's) by default.
    design : GuideDesign or None
        The designer's guide-line parameters (``[design]``): when given, the guides are
        reshaped in the flat plane as the designer does (:mod:`gridkit.design`), even with
        every value 0; None: the guides as given.
    validity_limits : ValidityLimits or None
        The limits of the validity contract (``[validity]``, with ``grid.merge_tolerance``);
        None: :func:`gridkit.generation.generate`'s defaults.
    accept_invalid : bool
        ``[validity] accept_invalid``: a final grid that breaks the validity contract is
        accepted (``gridkit run`` still reports it, and exits 0); default False (exit 3).

    Examples
    --------
    >>> case = case_from_dict({
    ...     "name": "demo", "surface": {"builtin": "relaxation_example"},
    ...     "guides": [{"polyline": [[-18, -13], [18, 13]]}], "grid": {"rod_length": 3.0},
    ...     "flattening": {"method": "lscm"}})
    >>> case.rod_length, case.pattern, case.flattening_method, case.output_formats
    (3.0, 'quad', 'lscm', ('json', 'csv', 'html'))
    """

    name: str
    path: Path | None
    trimmed: TrimmedSurface
    guides: tuple[Guide, ...]
    rod_length: float
    pattern: str
    relax_enabled: bool
    relax_params: FairParams | ParticleSpringParams
    output_formats: tuple[str, ...]
    merge_tolerance: float = 0.3
    resolution: tuple[int, int] | None = None
    description: str = field(default="")
    guide_smoothing: str | float = "auto"
    surface_file: Path | None = None
    flattening_method: str = "equal_area"
    output_options: Mapping[str, Mapping[str, float]] = field(
        default_factory=lambda: MappingProxyType({}))
    design: GuideDesign | None = None
    validity_limits: ValidityLimits | None = None
    accept_invalid: bool = False


class _Ctx:
    """Where a value came from, for error messages: ``<file>: <key>: <problem>``."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.label = str(path) if path is not None else "<case dict>"
        self.base = path.parent if path is not None else Path.cwd()

    def error(self, key: str, message: str) -> CaseError:
        return CaseError(f"{self.label}: {key}: {message}" if key else f"{self.label}: {message}")


def _table(ctx: _Ctx, value: Any, key: str) -> Mapping[str, Any]:
    return data_table(value, key, ctx.error)


def _check_keys(ctx: _Ctx, table: Mapping[str, Any], allowed: Sequence[str], key: str) -> None:
    data_keys(table, allowed, key, ctx.error)


def _number(ctx: _Ctx, value: Any, key: str, *, positive: bool = False,
            minimum: float | None = None) -> float:
    return data_number(value, key, ctx.error, positive=positive, minimum=minimum)


def _integer(ctx: _Ctx, value: Any, key: str, minimum: int,
             maximum: int | None = None) -> int:
    return data_integer(value, key, ctx.error, minimum, maximum)


def _boolean(ctx: _Ctx, value: Any, key: str) -> bool:
    return data_boolean(value, key, ctx.error)


def _string(ctx: _Ctx, value: Any, key: str) -> str:
    return data_string(value, key, ctx.error)


def _numeric_array(ctx: _Ctx, value: Any, key: str, shape: tuple[int | None, ...],
                   what: str) -> np.ndarray:
    return data_array(value, key, shape, what, ctx.error)


def _wrap(ctx: _Ctx, key: str, exc: GridkitError) -> CaseError:
    return ctx.error(key, str(exc))


# --- surface --------------------------------------------------------------------------
def _parse_nurbs_surface(ctx: _Ctx, table: Mapping[str, Any]) -> NurbsSurface:
    """An explicit ``[surface]``: its NURBS keys are :meth:`NurbsSurface.from_data`'s."""
    from gridkit.nurbs import NurbsSurface

    data = {k: v for k, v in table.items() if k in _NURBS_SURFACE_KEYS}
    try:
        return NurbsSurface.from_data(data, where="surface")
    except GridkitError as exc:
        raise ctx.error("", str(exc)) from None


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
    for key in ("face", *_FACE_SELECTIONS):
        if key in table and "file" not in table:
            raise ctx.error(f"surface.{key}", "only valid together with surface.file")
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
            raise ctx.error("surface.file", f"{raw!r} is not a {_SURFACE_WORDS} file; valid "
                            "suffixes: " + ", ".join(_SURFACE_FILE_SUFFIXES))
        fmt = format_for(path, "read")
        selection = {}
        for key in _FACE_SELECTIONS:
            if key not in table:
                continue
            if key not in fmt.selects:
                valid = ", ".join(f.label for f in FORMATS if key in f.selects)
                raise ctx.error(f"surface.{key}", f"chooses a face of {valid} files only; "
                                f"for {fmt.label} use surface.face")
            selection[key] = _string(ctx, table[key], f"surface.{key}")
        if path.is_dir():
            raise ctx.error("surface.file", f"{str(path)!r} is a directory; give the "
                            f"{_SURFACE_WORDS} file in it")
        if not path.is_file():
            raise ctx.error("surface.file", f"no such file {str(path)!r}")
        from gridkit import exchange

        try:
            return exchange.read_surface(path, face=face, **selection)
        except MissingExtraError:
            raise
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
    # nurbs: the keys of NurbsCurve.from_data
    try:
        return kind, NurbsCurve.from_data(_table(ctx, table[kind], sub), where=sub, dim=2)
    except GridkitError as exc:
        raise ctx.error("", str(exc)) from None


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
                            f"{type_name(raw)}")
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
                        f"{type_name(value)}")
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


def _parse_relax(ctx: _Ctx, value: Any) -> tuple[bool, FairParams | ParticleSpringParams]:
    """``[relax]``: ``enabled``, ``method`` (default ``"fair"``) and the method's parameters.

    A parameter of the other method is refused with a line that says so; each value is read as
    the kind of its default (number, integer, boolean, string), then the parameter class
    checks its range.
    """
    import dataclasses

    from gridkit.relaxation import DEFAULT_METHOD, METHODS

    table = _table(ctx, value, "relax") if value is not None else {}
    enabled = _boolean(ctx, table.get("enabled", True), "relax.enabled")
    method = DEFAULT_METHOD
    if "method" in table:
        method = _string(ctx, table["method"], "relax.method")
        if method not in METHODS:
            raise ctx.error("relax.method", f"must be one of "
                            f"{', '.join(map(repr, METHODS))}, got {method!r}")
    cls = METHODS[method][0]
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for key in table:
        if key in _RELAX_COMMON_KEYS or key in defaults:
            continue
        owner = [name for name, (other, _) in METHODS.items()
                 if key in {f.name for f in dataclasses.fields(other)}]
        if owner:
            raise ctx.error(f"relax.{key}", f"is a parameter of method {owner[0]!r}, not of "
                            f"{method!r} (set relax.method = {owner[0]!r} to use it)")
    _check_keys(ctx, table, (*_RELAX_COMMON_KEYS, *defaults), "relax")
    kwargs: dict[str, Any] = {}
    for key, default in defaults.items():
        if key not in table:
            continue
        raw, name = table[key], f"relax.{key}"
        if isinstance(default, bool):
            kwargs[key] = _boolean(ctx, raw, name)
        elif isinstance(default, int):  # iteration counts, capped as both methods cap them
            kwargs[key] = _integer(ctx, raw, name, 1 if key == "iterations" else 0,
                                   _MAX_RELAX_ITERATIONS)
        elif isinstance(default, str):
            kwargs[key] = _string(ctx, raw, name)
        else:  # float, or None for an optional number
            kwargs[key] = _number(ctx, raw, name)
    try:
        params = cls(**kwargs)
    except GridkitError as exc:
        import re

        m = re.search(rf"{cls.__name__}\.(\w+)", str(exc))
        key = f"relax.{m.group(1)}" if m and m.group(1) in defaults else "relax"
        raise _wrap(ctx, key, exc) from None
    return enabled, params


def _parse_flattening(ctx: _Ctx, value: Any) -> str:
    """``[flattening] method``: a key of :data:`gridkit.flattening.METHODS`."""
    from gridkit.flattening import DEFAULT_METHOD, METHODS

    if value is None:
        return DEFAULT_METHOD
    table = _table(ctx, value, "flattening")
    _check_keys(ctx, table, _FLATTENING_KEYS, "flattening")
    method = _string(ctx, table.get("method", DEFAULT_METHOD), "flattening.method")
    if method not in METHODS:
        raise ctx.error("flattening.method", f"unknown method {method!r}; valid: "
                        + ", ".join(METHODS))
    return method


def _parse_design(ctx: _Ctx, value: Any) -> GuideDesign | None:
    """``[design]``: the designer's guide-line parameters (:class:`GuideDesign`), or None."""
    if value is None:
        return None
    table = _table(ctx, value, "design")
    _check_keys(ctx, table, DESIGN_KEYS, "design")
    return GuideDesign(**{key: _number(ctx, table[key], f"design.{key}") for key in table})


def _check_design(ctx: _Ctx, design: GuideDesign | None, guides: Sequence[Any]) -> None:
    """A second guide's parameters need a second guide."""
    if design is None or len(guides) != 1:
        return
    for key in ("rotate_2", "bend_2"):
        if getattr(design, key) != 0.0:
            raise ctx.error(f"design.{key}", "shapes a second guide and the case has one "
                            "[[guides]] table; set it to 0 or add a second guide")


def _parse_output(ctx: _Ctx, value: Any) -> tuple[tuple[str, ...],
                                               Mapping[str, Mapping[str, float]]]:
    """``[output]``: the formats, and the options of the ``[output.<format>]`` tables."""
    if value is None:
        return ("json", "csv", "html"), MappingProxyType({})
    table = _table(ctx, value, "output")
    _check_keys(ctx, table, _OUTPUT_KEYS, "output")
    options: dict[str, Mapping[str, float]] = {}
    for fmt in _EXCHANGE:
        if fmt.name not in table:
            continue
        key = f"output.{fmt.name}"
        given = _table(ctx, table[fmt.name], key)
        _check_keys(ctx, given, tuple(fmt.options), key)
        values = {k: _number(ctx, v, f"{key}.{k}", positive=True) for k, v in given.items()}
        if fmt.check_options is not None:
            try:
                fmt.check_options(**values)
            except GridkitError as exc:
                raise ctx.error(key, str(exc)) from None
        options[fmt.name] = MappingProxyType(values)
    raw = table.get("formats", ["json", "csv", "html"])
    if not isinstance(raw, list) or any(not isinstance(f, str) for f in raw):
        raise ctx.error("output.formats", "must be an array of format names; valid: "
                        + ", ".join(OUTPUT_FORMATS))
    out: list[str] = []
    for f in raw:
        name = f.lower().lstrip(".")
        name = _FORMAT_ALIASES.get(name, name)
        if name not in OUTPUT_FORMATS:
            raise ctx.error("output.formats", f"unknown format {f!r}; valid: "
                            + ", ".join(OUTPUT_FORMATS))
        if name not in out:
            out.append(name)
    for name in options:
        if name not in out:
            raise ctx.error(f"output.{name}", f"options of a format that is not written; add "
                            f"{name!r} to output.formats")
    return tuple(out), MappingProxyType(options)


def _parse_validity(ctx: _Ctx, value: Any, merge: float) -> tuple[ValidityLimits | None, bool]:
    if value is None:
        return None, False
    table = _table(ctx, value, "validity")
    _check_keys(ctx, table, _VALIDITY_KEYS, "validity")
    accept = table.get("accept_invalid", False)
    if not isinstance(accept, bool):
        raise ctx.error("validity.accept_invalid", f"must be true or false, got "
                        f"{type_name(accept)}")
    given = {k: _number(ctx, table[k], f"validity.{k}") for k in _VALIDITY_LIMIT_KEYS
             if k in table}
    if not given:
        return None, accept
    from gridkit.metrics import ValidityLimits

    tolerance = merge if 0.0 < merge < 0.5 else ValidityLimits().merge_tolerance
    try:
        limits = ValidityLimits(merge_tolerance=tolerance, **given)
    except GridkitError as exc:
        text = str(exc).replace("ValidityLimits.", "validity.")
        raise CaseError(f"{ctx.label}: {text}") from None
    return limits, accept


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

    Examples
    --------
    >>> case_from_dict({"name": "x", "surface": {"builtin": "stadium"}, "guides": [],
    ...                 "grid": {"rod_length": 4.0}}, path="my.toml")
    Traceback (most recent call last):
    ...
    gridkit.errors.CaseError: my.toml: guides: needs one or two [[guides]] tables, got 0
    """
    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise CaseError(f"case_from_dict: path must be None or the path (str or os.PathLike) "
                        f"of the case file, got {type(path).__name__}")
    ctx = _Ctx(Path(path) if path is not None else None)
    if not isinstance(data, Mapping):
        raise ctx.error("", f"a case must be a table of keys, got {type_name(data)}")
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
                                f"{type_name(data[where][k])} instead (a key after the "
                                f"[{where}] header belongs to that table); a case needs {hint}")
            raise ctx.error(k, f"missing; a case needs {hint}")
    name = _string(ctx, data["name"], "name")
    description = _string(ctx, data.get("description", ""), "description")
    # cheap checks first, so an error in [grid] / [relax] / [output] costs no surface build
    rod, pattern, merge, resolution, smoothing = _parse_grid(ctx, data["grid"])
    flattening_method = _parse_flattening(ctx, data.get("flattening"))
    relax_enabled, relax_params = _parse_relax(ctx, data.get("relax"))
    design = _parse_design(ctx, data.get("design"))
    formats, output_options = _parse_output(ctx, data.get("output"))
    validity_limits, accept_invalid = _parse_validity(ctx, data.get("validity"), merge)
    trimmed = _parse_surface(ctx, data["surface"])
    surface_file = _surface_file_path(ctx, data["surface"])
    if "boundary" in data:
        trimmed = _parse_boundary(ctx, data["boundary"], trimmed)
    guides = _parse_guides(ctx, data["guides"], trimmed)
    _check_design(ctx, design, guides)
    return Case(name=name, path=ctx.path, trimmed=trimmed, guides=guides, rod_length=rod,
                pattern=pattern, relax_enabled=relax_enabled, relax_params=relax_params,
                output_formats=formats, merge_tolerance=merge, resolution=resolution,
                description=description, guide_smoothing=smoothing,
                surface_file=surface_file, flattening_method=flattening_method,
                output_options=output_options, design=design,
                validity_limits=validity_limits, accept_invalid=accept_invalid)


#: the tables :func:`_vary_case` parses again (those a sweep may change); the others (surface,
#: boundary, guides) are the base case's
VARIABLE_TABLES = ("name", "description", "grid", "flattening", "relax", "design", "output",
                   "validity")


def _vary_case(case: Case, data: Mapping[str, Any], label: str | None = None) -> Case:
    """``case`` with the keys of :data:`VARIABLE_TABLES` read from ``data``, a case document
    whose ``[surface]``, ``[boundary]`` and ``[[guides]]`` are those ``case`` was read from.

    Every table is validated as :func:`case_from_dict` validates it, so the result equals
    ``case_from_dict(data, case.path)`` without building the surface again (how a sweep makes
    its variants, :mod:`gridkit.exploration`). Errors are ``<label>: <key>: <problem>``
    (``label`` defaults to the case file).
    """
    ctx = _Ctx(case.path)
    if label is not None:
        ctx.label = label
    if not isinstance(data, Mapping):
        raise ctx.error("", f"a case must be a table of keys, got {type_name(data)}")
    _check_keys(ctx, data, tuple(_TOP_KEYS), "")
    for key in ("name", "grid"):
        if key not in data:
            raise ctx.error(key, "missing")
    rod, pattern, merge, resolution, smoothing = _parse_grid(ctx, data["grid"])
    relax_enabled, relax_params = _parse_relax(ctx, data.get("relax"))
    design = _parse_design(ctx, data.get("design"))
    _check_design(ctx, design, case.guides)
    formats, output_options = _parse_output(ctx, data.get("output"))
    validity_limits, accept_invalid = _parse_validity(ctx, data.get("validity"), merge)
    import dataclasses

    return dataclasses.replace(
        case, name=_string(ctx, data["name"], "name"),
        description=_string(ctx, data.get("description", ""), "description"),
        rod_length=rod, pattern=pattern, merge_tolerance=merge, resolution=resolution,
        guide_smoothing=smoothing, flattening_method=_parse_flattening(ctx,
                                                                      data.get("flattening")),
        relax_enabled=relax_enabled, relax_params=relax_params, design=design,
        output_formats=formats, output_options=output_options,
        validity_limits=validity_limits, accept_invalid=accept_invalid)


def read_toml(path: str | os.PathLike[str], what: str = "case file",
              error: type[GridkitError] = CaseError) -> dict[str, Any]:
    """Read a TOML document (a case file, a sweep file) as plain data.

    Raises
    ------
    error
        ``<path>: cannot read the <what> (...)``, ``<path>: not a UTF-8 text file; ...`` or
        ``<path>: not valid TOML (...)``, one line.

    Examples
    --------
    >>> read_toml("case_studies/stadium/stadium.toml")["grid"]
    {'rod_length': 4.0, 'pattern': 'quad'}
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]

    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise error(f"{p}: not a UTF-8 text file; a {what} is TOML text") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{p}: not valid TOML ({exc})") from None


def load_case(path: str | os.PathLike[str]) -> Case:
    """Read and validate a TOML case file.

    Relative paths inside the file (``surface.file``) resolve against the file's directory.

    Raises
    ------
    CaseError
        If the file cannot be read, is not valid TOML, or fails validation
        (:func:`case_from_dict`); the message names the file and the key.

    Examples
    --------
    >>> case = load_case("case_studies/british_museum/case1_quad.toml")
    >>> case.name, case.rod_length, len(case.guides)
    ('British Museum Great Court, case 1 (quad)', 2.0, 2)
    >>> load_case("no/such/case.toml")
    Traceback (most recent call last):
    ...
    gridkit.errors.CaseError: no/such/case.toml: cannot read the case file (...)
    """
    if not isinstance(path, (str, os.PathLike)):
        raise CaseError(f"load_case: path must be the path (str or os.PathLike) of a TOML case "
                        f"file, got {type(path).__name__}")
    p = Path(path)
    return case_from_dict(read_toml(p), p.resolve())
