"""Rhino .3dm through rhino3dm (the ``cad`` extra): trimmed NURBS faces in, grids out.

rhino3dm is McNeel's OpenNURBS reader and writer (no Rhino needed). It is imported inside
functions, so ``import gridkit.exchange`` stays light; a missing ``cad`` extra is one line
naming it (:func:`gridkit._extras.require`).

Reading
-------
:func:`read_surface` returns one face of a .3dm file as a
:class:`gridkit.trim.TrimmedSurface`. The candidate faces (:func:`list_faces`) are every face of
every Brep and Extrusion object and every surface object (an untrimmed face), in the order of
the file's object table; one is chosen by ``face`` (its index in that list), ``layer`` (the
object's layer, by name or full path ``Parent::Child``) and ``name`` (the object's name), the
largest by default. A choice that leaves several faces is ambiguous and the error lists them.

- The surface is the face's NURBS form (``ToNurbsSurface``: a NURBS surface as it is, planes,
  revolutions and the like converted by OpenNURBS), unclamped and periodic knot vectors
  clamped over the domain (:func:`gridkit.exchange._fit.clamp`, exact), the model's unit
  converted to metres (:data:`UNIT_SCALES`).
- The loops are the face's outer and inner loops, each one exact closed NurbsCurve in the
  surface's uv: the 2D trim curves, read from the Brep's OpenNURBS bytes (rhino3dm's binding
  does not expose them, :mod:`gridkit.exchange._opennurbs`), decoded by rhino3dm (any curve
  class), cut to each trim's part of its curve, reversed where the trim runs backwards, raised
  to the loop's highest degree and joined exactly (C0 joints). Where the surface's NURBS form
  has other parameters than the surface itself (a revolution, whose NURBS form is rational in
  the angle), the trims' uv do not apply, and each loop is instead the 3D edges pulled back
  onto the NURBS form (:func:`gridkit.exchange._fit.pull_back`, within
  :data:`PULL_BACK_TOLERANCE`); edges farther than :data:`EDGE_SURFACE_LIMIT` from the
  surface are refused.

Writing
-------
:func:`rhino_jobs` writes a grid as a .3dm (Rhino 7 format, readable by Rhino 7 and 8) in
metres: one layer per member role (``family_a``, ``family_b``, ``boundary``, ``diagonal``,
:data:`gridkit.grid.EDGE_ROLE_LABELS`), each member a line from node i to node j, named
``member <id>``, with the user strings ``member`` (id, as in ``members.csv``), ``node_i``,
``node_j``, ``role`` (:data:`gridkit.grid.EDGE_ROLE_NAMES`), ``line`` (``Grid.edge_lines``)
and ``length`` (m); layer ``nodes`` with one point per node (user strings ``node``, ``role``,
``loop``); and, with ``surface=``, layer ``surface`` holding the trimmed design surface as a
Brep: its NURBS surface, one trim per loop with the loop's exact NurbsCurve as 2D curve and a
3D edge within :data:`EDGE_TOLERANCE` of the loop on the surface (a cubic B-spline,
:func:`gridkit.exchange._fit.surface_curve_3d`), built as OpenNURBS bytes and decoded and
checked (``IsValid``) by rhino3dm.
"""

from __future__ import annotations

import base64
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._extras import require
from gridkit.errors import ExchangeError, GridkitError
from gridkit.exchange import _fit
from gridkit.exchange import _opennurbs as on
from gridkit.exchange._paths import as_path
from gridkit.grid import EDGE_ROLE_LABELS, EDGE_ROLE_NAMES, NODE_ROLE_NAMES

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.nurbs import NurbsCurve, NurbsSurface
    from gridkit.trim import TrimmedSurface

__all__ = ["EDGE_SURFACE_LIMIT", "EDGE_TOLERANCE", "PULL_BACK_TOLERANCE", "UNIT_SCALES",
           "RhinoFace", "brep_of", "list_faces", "read_surface", "read_trimmed", "rhino_jobs"]

#: metres per model unit, by the name of rhino3dm's ``UnitSystem`` (``None``: unitless, taken
#: as metres; ``CustomUnits`` is refused: rhino3dm does not give its scale)
UNIT_SCALES: Mapping[str, float] = MappingProxyType({
    "None": 1.0, "Angstroms": 1e-10, "Nanometers": 1e-9, "Microns": 1e-6,
    "Millimeters": 1e-3, "Centimeters": 1e-2, "Decimeters": 1e-1, "Meters": 1.0,
    "Dekameters": 10.0, "Hectometers": 100.0, "Kilometers": 1e3, "Megameters": 1e6,
    "Gigameters": 1e9, "Microinches": 2.54e-8, "Mils": 2.54e-5, "Inches": 0.0254,
    "Feet": 0.3048, "Yards": 0.9144, "Miles": 1609.344, "PrinterPoints": 0.0254 / 72,
    "PrinterPicas": 0.0254 / 6, "NauticalMiles": 1852.0, "AstronomicalUnits": 1.495978707e11,
    "LightYears": 9.4607304725808e15, "Parsecs": 3.08567758149137e16,
})

#: largest distance (m) of a written 3D edge from its loop on the surface (at least; 1e-12 of
#: the surface's size on surfaces larger than 100 m, where rounding is near that)
EDGE_TOLERANCE = 1e-10
#: largest distance (m) of a loop pulled back from 3D edges from the edges' closest points on
#: the surface (the same scaling)
PULL_BACK_TOLERANCE = 1e-10
#: edges farther than this (m) from their face's surface are refused
EDGE_SURFACE_LIMIT = 1e-3

#: Rhino layer colours (RGBA) by edge role code, the DXF export's: red, blue, green, yellow
_ROLE_COLOURS = ((255, 0, 0, 255), (0, 0, 255, 255), (0, 160, 0, 255), (230, 180, 0, 255))
_NODES_COLOUR = (40, 40, 40, 255)
_SURFACE_COLOUR = (150, 170, 200, 255)
#: the file version written (Rhino 7; Rhino 8 reads it)
_FILE_VERSION = 7
_MAGIC = b"3D Geometry File Format "
_LISTED_FACES = 20


def _rhino(what: str) -> Any:
    return require("rhino3dm", "cad", what)


# ============================================================================================
# values between rhino3dm and gridkit
# ============================================================================================
def _encoded_nurbs(obj: Any) -> on.Nurbs:
    """The :class:`_opennurbs.Nurbs` of a rhino3dm NurbsCurve or NurbsSurface."""
    value = on.nurbs_of(base64.b64decode(obj.Encode()["data"]))
    if value is None:  # pragma: no cover - rhino3dm NURBS objects encode as NURBS
        raise ExchangeError(f"a {type(obj).__name__} did not encode as NURBS")
    return value


def _curve(value: on.Nurbs, scale: float = 1.0) -> NurbsCurve:
    from gridkit.nurbs import NurbsCurve

    degree = value.order[0] - 1
    knots, cvs = _fit.clamp(degree, value.knots[0], value.cvs)
    dim = value.dim
    if value.rational:
        weights = cvs[:, dim]
        return NurbsCurve(degree, knots, cvs[:, :dim] / weights[:, None] * scale,
                          weights if np.ptp(weights) > 0 else None)
    return NurbsCurve(degree, knots, cvs * scale)


def _surface(value: on.Nurbs, scale: float) -> NurbsSurface:
    from gridkit.nurbs import NurbsSurface

    pu, pv = value.order[0] - 1, value.order[1] - 1
    knots_u, cvs = _fit.clamp(pu, value.knots[0], value.cvs)
    knots_v, cvs = _fit.clamp(pv, value.knots[1], np.swapaxes(cvs, 0, 1))
    cvs = np.swapaxes(cvs, 0, 1)
    if value.rational:
        weights = cvs[..., 3]
        return NurbsSurface(pu, pv, knots_u, knots_v, cvs[..., :3] / weights[..., None] * scale,
                            weights if np.ptp(weights) > 0 else None)
    return NurbsSurface(pu, pv, knots_u, knots_v, cvs * scale)


def _nurbs_record(curve: NurbsCurve) -> on.Nurbs:
    """A gridkit curve as OpenNURBS NURBS (knots without the end ones, homogeneous points)."""
    points = np.asarray(curve.control_points, float)
    if curve.weights is None:
        cvs, rational = points, False
    else:
        w = np.asarray(curve.weights, float)[:, None]
        cvs, rational = np.hstack([points * w, w]), True
    return on.Nurbs(points.shape[1], (curve.degree + 1,), (np.asarray(curve.knots)[1:-1],),
                    cvs, rational)


def _surface_record(surface: NurbsSurface) -> on.Nurbs:
    points = np.asarray(surface.control_points, float)
    if surface.weights is None:
        cvs, rational = points, False
    else:
        w = np.asarray(surface.weights, float)[..., None]
        cvs, rational = np.concatenate([points * w, w], axis=2), True
    return on.Nurbs(3, (surface.degree_u + 1, surface.degree_v + 1),
                    (np.asarray(surface.knots_u)[1:-1], np.asarray(surface.knots_v)[1:-1]),
                    cvs, rational)


def _size(surface: NurbsSurface) -> float:
    return float(np.linalg.norm(np.ptp(np.asarray(surface.control_points).reshape(-1, 3),
                                       axis=0)))


def _tolerance(base: float, surface: NurbsSurface) -> float:
    return max(base, 1e-12 * _size(surface))


# ============================================================================================
# reading
# ============================================================================================
@dataclass(frozen=True)
class RhinoFace:
    """One candidate face of a .3dm file, as listed by :func:`list_faces`.

    Attributes
    ----------
    index : int
        0-based index over the file's candidate faces (``face`` of :func:`read_surface`).
    object_index : int
        The object's position in the file's object table.
    object_name : str
        The object's name ("" when it has none).
    layer : str
        The object's layer, full path (``Parent::Child``).
    kind : str
        ``"Brep face k"``, ``"Extrusion face k"`` or ``"surface"``.
    area : float or None
        Area of the trimmed face in m^2 (None when the face cannot be read; see ``problem``).
    problem : str
        Why the face cannot be read ("" when it can).
    """

    index: int
    object_index: int
    object_name: str
    layer: str
    kind: str
    area: float | None = None
    problem: str = ""

    def __str__(self) -> str:
        name = f" '{self.object_name}'" if self.object_name else ""
        size = (f"area {self.area:.6g} m^2" if self.area is not None
                else f"unreadable: {self.problem}")
        return (f"{self.index}: {self.kind} of object {self.object_index}{name} on layer "
                f"'{self.layer}', {size}")


@dataclass(frozen=True)
class _Candidate:
    info: RhinoFace
    brep: Any          # rhino3dm.Brep holding the face
    face: int          # the face's index in the Brep


def _check_file(path: Path) -> None:
    if not path.exists():
        raise ExchangeError(f"cannot read '{path}': no such file")
    if not path.is_file():
        raise ExchangeError(f"cannot read '{path}': not a regular file")
    try:
        with path.open("rb") as handle:
            head = handle.read(len(_MAGIC) + 8)
    except OSError as err:
        raise ExchangeError(f"cannot read '{path}': {err.strerror or err}") from err
    if not head:
        raise ExchangeError(f"cannot read '{path}': the file is empty")
    if not head.startswith(_MAGIC):
        raise ExchangeError(f"cannot read '{path}': not a .3dm file (it does not start with "
                            f"'{_MAGIC.decode().strip()}')")


def _read_model(path: Path) -> Any:
    _check_file(path)  # first: a missing file is the same error with or without rhino3dm
    rhino3dm = _rhino("Rhino .3dm import")
    model = rhino3dm.File3dm.Read(str(path))
    if model is None:
        raise ExchangeError(f"cannot read '{path}': rhino3dm could not read the .3dm file "
                            "(truncated or corrupt)")
    return model


def _unit_scale(path: Path, model: Any) -> float:
    name = model.Settings.ModelUnitSystem.name
    if name not in UNIT_SCALES:
        raise ExchangeError(f"cannot read '{path}': its model unit system is {name}, whose "
                            "scale rhino3dm does not give; set the model units to a named "
                            "unit (millimetres, metres, ...)")
    return UNIT_SCALES[name]


def _layer_paths(model: Any) -> list[str]:
    out = []
    for k in range(len(model.Layers)):
        layer = model.Layers[k]
        out.append(layer.FullPath or layer.Name or "")
    return out


def _candidates(path: Path, model: Any) -> list[_Candidate]:
    """Every face of the file (module notes); no faces: an error saying what was found."""
    rhino3dm = _rhino("Rhino .3dm import")
    layers = _layer_paths(model)
    found: dict[str, int] = {}
    out: list[_Candidate] = []
    for number, obj in enumerate(model.Objects):  # iterated: indexing walks the table each time
        geometry, attributes = obj.Geometry, obj.Attributes
        layer = layers[attributes.LayerIndex] if 0 <= attributes.LayerIndex < len(layers) else ""
        kind = type(geometry).__name__
        brep, label = None, ""
        if isinstance(geometry, rhino3dm.Brep):
            brep, label = geometry, "Brep face"
        elif isinstance(geometry, rhino3dm.Extrusion):
            brep, label = geometry.ToBrep(False), "Extrusion face"
        elif isinstance(geometry, rhino3dm.Surface):
            brep, label = rhino3dm.Brep.CreateFromSurface(geometry), "surface"
        if brep is None:
            found[kind] = found.get(kind, 0) + 1
            continue
        for k in range(len(brep.Faces)):
            name = f"{label} {k}" if label != "surface" else label
            info = RhinoFace(len(out), number, attributes.Name or "", layer, name)
            out.append(_Candidate(info, brep, k))
    if not out:
        what = ", ".join(f"{count} {kind}" for kind, count in sorted(found.items()))
        raise ExchangeError(f"cannot read a surface from '{path}': the file has no faces "
                            f"(found {what or 'no objects'}); a surface file needs a Brep, "
                            "Extrusion or surface object")
    return out


def _nurbs_form_keeps_parameters(surface: Any) -> bool:
    """Whether the NURBS form of a rhino3dm surface has the surface's own parameters."""
    (u0, u1), (v0, v1) = ((surface.Domain(d).T0, surface.Domain(d).T1) for d in (0, 1))
    for u in (u0, 0.5 * (u0 + u1), 0.37 * u0 + 0.63 * u1, u1):
        for v in (v0, 0.5 * (v0 + v1), 0.71 * v0 + 0.29 * v1, v1):
            ok, nu, nv = surface.GetNurbsFormParameterFromSurfaceParameter(u, v)
            if not ok or abs(nu - u) > 1e-12 * max(1.0, abs(u)) or \
                    abs(nv - v) > 1e-12 * max(1.0, abs(v)):
                return False
    return True


def _decoded(rhino3dm: Any, chunk: bytes | None, like: Mapping[str, Any], what: str) -> Any:
    obj = None if chunk is None else rhino3dm.CommonObject.Decode(on.object_data(chunk, like))
    if obj is None:
        raise ExchangeError(f"rhino3dm cannot decode {what}")
    return obj


def _cut(curve: Any, domain: tuple[float, float], what: str) -> Any:
    """A rhino3dm curve cut to ``domain`` (a sub-interval of its own), as a NurbsCurve."""
    lo, hi = domain
    own = curve.Domain
    if lo > own.T0 or hi < own.T1:
        cut = curve.Trim(lo, hi)
        if cut is None:
            raise ExchangeError(f"{what} cannot be cut to [{lo:.6g}, {hi:.6g}]")
        curve = cut
    nurbs = curve.ToNurbsCurve()
    if nurbs is None:
        raise ExchangeError(f"{what} ({type(curve).__name__}) has no NURBS form")
    return nurbs


def _trim_curve(rhino3dm: Any, parts: on.BrepData, trim: on.Trim, like: Mapping[str, Any]
                ) -> NurbsCurve:
    """A trim's 2D curve, cut to the trim and in its direction, in the surface's parameters."""
    chunk = parts.curves_2d[trim.curve] if 0 <= trim.curve < len(parts.curves_2d) else None
    nurbs = _cut(_decoded(rhino3dm, chunk, like, "a trim's 2D curve"), trim.proxy_domain,
                 "a trim's 2D curve")
    if trim.proxy_reversed:
        nurbs.Reverse()
    return _curve(_encoded_nurbs(nurbs))


def _edge_curve(rhino3dm: Any, parts: on.BrepData, trim: on.Trim, like: Mapping[str, Any],
                scale: float) -> NurbsCurve:
    """A trim's 3D edge as a gridkit curve in metres, in the trim's direction."""
    edge = parts.edges[trim.edge]
    chunk = parts.curves_3d[edge.curve] if 0 <= edge.curve < len(parts.curves_3d) else None
    nurbs = _cut(_decoded(rhino3dm, chunk, like, f"the 3D curve of edge {trim.edge}"),
                 edge.proxy_domain, f"the 3D curve of edge {trim.edge}")
    if edge.reversed != trim.reversed_3d:
        nurbs.Reverse()
    return _curve(_encoded_nurbs(nurbs), scale)


def _nurbs_form_mapping(underlying: Any) -> Any:
    """``uv (k, 2) -> (k, 2)``: a surface's own parameters to those of its NURBS form."""

    def mapping(uv: np.ndarray) -> np.ndarray:
        out = np.empty_like(uv)
        for k, (u, v) in enumerate(uv.tolist()):
            ok, out[k, 0], out[k, 1] = underlying.GetNurbsFormParameterFromSurfaceParameter(u, v)
            if not ok:
                raise ExchangeError(f"rhino3dm cannot map the surface parameters ({u:.6g}, "
                                    f"{v:.6g}) to its NURBS form")
        return out

    return mapping


def _loop_pieces(rhino3dm: Any, parts: on.BrepData, trims: Sequence[on.Trim],
                 like: Mapping[str, Any], surface: NurbsSurface, underlying: Any,
                 exact: bool, scale: float, what: str) -> list[NurbsCurve | None]:
    """The uv pieces of a loop, one per trim (module notes): the trim's 2D curve (``exact``:
    the NURBS form has the surface's parameters), or mapped into the NURBS form's parameters;
    where the 2D curve cannot be decoded, the trim's 3D edge pulled back; None for a trim with
    neither (a singular trim, with no edge)."""
    tolerance = _tolerance(PULL_BACK_TOLERANCE, surface)
    mapping = None if exact else _nurbs_form_mapping(underlying)
    pieces: list[NurbsCurve | None] = []
    for number, trim in enumerate(trims):
        try:
            piece = _trim_curve(rhino3dm, parts, trim, like)
        except ExchangeError:
            piece = None
        if piece is not None:
            if mapping is not None:
                piece, _ = _fit.mapped_curve(surface, piece, mapping, tolerance,
                                             f"trim {number} of {what}")
            pieces.append(piece)
            continue
        if trim.edge < 0:
            pieces.append(None)
            continue
        edge = _edge_curve(rhino3dm, parts, trim, like, scale)
        _, _, distance = surface.closest_points(edge.evaluate(np.linspace(*edge.domain, 65)))
        if float(distance.max()) > EDGE_SURFACE_LIMIT:
            raise ExchangeError(f"{what}: edge {trim.edge} lies up to {float(distance.max()):.3g}"
                                f" m off the face's surface (limit {EDGE_SURFACE_LIMIT:g} m)")
        pieces.append(_fit.pull_back(surface, edge, tolerance, f"edge {trim.edge}")[0])
    return pieces


def _rhino_curve(rhino3dm: Any, curve: NurbsCurve, like: Mapping[str, Any]) -> Any:
    """A gridkit curve as a rhino3dm NurbsCurve (through its OpenNURBS bytes)."""
    return rhino3dm.CommonObject.Decode(on.nurbs_data(_nurbs_record(curve), like))


def _joined(rhino3dm: Any, pieces: list[NurbsCurve | None], like: Mapping[str, Any],
            gap_limit: float, what: str) -> NurbsCurve:
    """uv pieces end to end -> one closed clamped curve: raised to the highest degree
    (rhino3dm's exact degree elevation) and joined exactly (C0 joints,
    :func:`gridkit.exchange.occ._join_pieces`); a missing piece (a singular trim) is the
    straight segment between its neighbours' ends."""
    from gridkit.exchange.occ import _CurveData, _join_pieces
    from gridkit.nurbs import NurbsCurve

    known = [p for p in pieces if p is not None]
    if not known:
        raise ExchangeError(f"{what} has no trims with a curve")
    filled: list[NurbsCurve] = []
    for k, piece in enumerate(pieces):
        if piece is None:
            before = next(p for p in reversed(pieces[:k]) if p is not None) if any(
                p is not None for p in pieces[:k]) else known[-1]
            after = next((p for p in pieces[k + 1:] if p is not None), known[0])
            a = before.evaluate([before.domain[1]])[0]
            b = after.evaluate([after.domain[0]])[0]
            piece = NurbsCurve(1, [0.0, 0.0, 1.0, 1.0], np.stack([a, b]))
        filled.append(piece)
    degree = max(p.degree for p in filled)
    data = []
    for piece in filled:
        if piece.degree < degree:
            raised = _rhino_curve(rhino3dm, piece, like)
            if not raised.IncreaseDegree(degree):
                raise ExchangeError(f"{what}: a trim's degree cannot be raised to {degree}")
            piece = _curve(_encoded_nurbs(raised))
        weights = (np.ones(piece.count) if piece.weights is None
                   else np.asarray(piece.weights, float))
        data.append(_CurveData(degree, np.asarray(piece.knots, float),
                               np.asarray(piece.control_points, float), weights))
    joined = _join_pieces(data, gap_limit, what)
    uniform = np.allclose(joined.weights, joined.weights[0], rtol=0, atol=1e-15)
    return NurbsCurve(joined.degree, joined.knots, joined.points,
                      None if uniform else joined.weights)


def _face_trimmed(rhino3dm: Any, candidate: _Candidate, scale: float,
                  cache: dict[int, tuple[Mapping[str, Any], on.BrepData]] | None = None
                  ) -> TrimmedSurface:
    """The candidate face as a TrimmedSurface (module notes). GridkitErrors name no file.
    ``cache`` keeps each Brep's bytes and parts for its other faces."""
    from gridkit.exchange.occ import LOOP_GAP_TOLERANCE, _snap_into_domain
    from gridkit.trim import TrimmedSurface

    brep_face = candidate.brep.Faces[candidate.face]
    underlying = brep_face.UnderlyingSurface()
    nurbs_form = underlying.ToNurbsSurface() if underlying is not None else None
    record = None if nurbs_form is None else _encoded_nurbs(nurbs_form)
    if record is None or min(record.order) < 2 or record.cvs.size == 0:
        raise ExchangeError(f"the face has no NURBS surface (its surface, a "
                            f"{type(underlying).__name__}, gives no NURBS form)")
    surface = _surface(record, scale)
    exact = _nurbs_form_keeps_parameters(underlying)
    cache = {} if cache is None else cache
    if id(candidate.brep) not in cache:
        like = candidate.brep.Encode()
        cache[id(candidate.brep)] = (like, on.read_brep(like))
    like, parts = cache[id(candidate.brep)]
    face = parts.faces[candidate.face]
    (u0, u1), (v0, v1) = surface.domain
    gap_limit = LOOP_GAP_TOLERANCE * float(np.hypot(u1 - u0, v1 - v0))
    outer, holes = None, []
    for number, li in enumerate(face.loops):
        loop = parts.loops[li]
        if loop.kind not in (on.LOOP_OUTER, on.LOOP_INNER):
            continue  # slits, curves and points on the surface bound nothing
        what = "its outer loop" if loop.kind == on.LOOP_OUTER else f"its inner loop {number}"
        pieces = _loop_pieces(rhino3dm, parts, [parts.trims[ti] for ti in loop.trims], like,
                              surface, underlying, exact, scale, what)
        curve = _snap_into_domain(_joined(rhino3dm, pieces, like, gap_limit, what), surface)
        if loop.kind == on.LOOP_OUTER:
            outer = curve
        else:
            holes.append(curve)
    if outer is None:
        raise ExchangeError("the face has no outer loop")
    return TrimmedSurface(surface, outer=outer, holes=tuple(holes))


def _described(path: Path, model: Any, candidates: list[_Candidate], scale: float
               ) -> list[RhinoFace]:
    """The candidates with their areas (or why they cannot be read)."""
    rhino3dm = _rhino("Rhino .3dm import")
    out = []
    cache: dict[int, tuple[Mapping[str, Any], on.BrepData]] = {}
    for c in candidates:
        try:
            area, problem = _face_trimmed(rhino3dm, c, scale, cache).area(), ""
        except GridkitError as err:
            area, problem = None, str(err)
        out.append(RhinoFace(c.info.index, c.info.object_index, c.info.object_name,
                             c.info.layer, c.info.kind, area, problem))
    return out


def list_faces(path: str | os.PathLike[str]) -> list[RhinoFace]:
    """The candidate faces of a .3dm file (module notes), with their areas in m^2.

    Raises
    ------
    ExchangeError
        A missing, empty or corrupt file, or one without faces (saying what it holds).
    """
    path = as_path(path, "cannot read")
    model = _read_model(path)
    return _described(path, model, _candidates(path, model), _unit_scale(path, model))


def _listing(faces: Sequence[RhinoFace]) -> str:
    shown = sorted(faces, key=lambda f: -(f.area or 0.0))[:_LISTED_FACES]
    text = "; ".join(str(f) for f in sorted(shown, key=lambda f: f.index))
    if len(faces) > len(shown):
        text += (f"; and {len(faces) - len(shown)} smaller faces "
                 "(gridkit.exchange.list_faces lists all)")
    return text


def _layer_matches(layer: str, wanted: str) -> bool:
    return layer == wanted or layer.rsplit("::", 1)[-1] == wanted


def read_surface(path: str | os.PathLike[str], face: int | None = None, *,
                 layer: str | None = None, name: str | None = None) -> TrimmedSurface:
    """Read one trimmed NURBS face of a .3dm file (module notes), in metres.

    Parameters
    ----------
    path : str or path-like
        The .3dm file.
    face : int, optional
        Index of the face among the file's candidate faces (:func:`list_faces`).
    layer, name : str, optional
        Only faces of objects on this layer (its name or full path) / with this object name.

    Returns
    -------
    TrimmedSurface

    Raises
    ------
    ExchangeError
        One line naming the file: not a .3dm file, no faces (and what the file holds), no
        face matching the choice, an ambiguous choice (listing the candidates), a face
        without a NURBS form, or loops that make no valid trimmed surface.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from gridkit import exchange
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.generation import generate
    >>> roof = builtin_surface("round_hole")
    >>> grid = generate(roof, [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 8.0)
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "roof.3dm"
    >>> _ = exchange.write(grid, path, surface=roof)
    >>> again = read_surface(path)
    >>> again.n_loops, again.surface == roof.surface    # the outline and the hole, exactly
    (2, True)
    """
    path = as_path(path, "cannot read")
    if face is not None and (isinstance(face, bool) or not isinstance(face, (int, np.integer))):
        raise ExchangeError(f"cannot read '{path}': face must be an int index or None, got "
                            f"{face!r}")
    for key, value in (("layer", layer), ("name", name)):
        if value is not None and not isinstance(value, str):
            raise ExchangeError(f"cannot read '{path}': {key} must be a string or None, got "
                                f"{type(value).__name__}")
    model = _read_model(path)
    rhino3dm = _rhino("Rhino .3dm import")
    scale = _unit_scale(path, model)
    candidates = _candidates(path, model)
    chosen = [c for c in candidates
              if (face is None or c.info.index == int(face))
              and (layer is None or _layer_matches(c.info.layer, layer))
              and (name is None or c.info.object_name == name)]
    choice = ", ".join(f"{k} {v!r}" for k, v in (("face", face), ("layer", layer),
                                                  ("name", name)) if v is not None)
    if not chosen:
        listing = _listing(_described(path, model, candidates, scale))
        raise ExchangeError(f"'{path}' has no face with {choice}; its faces: {listing}")
    if len(chosen) > 1:
        described = _described(path, model, chosen, scale)
        if choice:
            raise ExchangeError(f"'{path}': {choice} matches {len(chosen)} faces; choose one "
                                f"with face=index: {_listing(described)}")
        readable = [f for f in described if f.area is not None]
        if not readable:
            raise ExchangeError(f"cannot read a surface from '{path}': no face can be read: "
                                f"{_listing(described)}")
        areas = np.array([f.area for f in readable])
        best = int(np.argmax(areas))
        ties = np.flatnonzero(np.abs(areas - areas[best]) <= 1e-9 * max(areas[best], 1e-300))
        if ties.size > 1:
            raise ExchangeError(f"'{path}' has {len(chosen)} faces and {ties.size} share the "
                                f"largest area; choose one with face=index: "
                                f"{_listing(described)}")
        chosen = [candidates[readable[best].index]]
    candidate = chosen[0]
    try:
        return _face_trimmed(rhino3dm, candidate, scale)
    except GridkitError as err:
        raise ExchangeError(f"cannot read face {candidate.info.index} ({candidate.info.kind} "
                            f"of object {candidate.info.object_index}) of '{path}': {err}"
                            ) from err


def read_trimmed(path: Path, face: int | None = None, *, layer: str | None = None,
                 name: str | None = None) -> TrimmedSurface:
    """The .3dm reader of the format registry: :func:`read_surface`."""
    return read_surface(path, face, layer=layer, name=name)


# ============================================================================================
# writing
# ============================================================================================
def brep_of(trimmed: TrimmedSurface) -> Any:
    """The trimmed surface as a ``rhino3dm.Brep`` of one face (module notes).

    Raises
    ------
    ExchangeError
        rhino3dm finds the Brep invalid (its log in the message), or a 3D edge cannot be
        fitted within :data:`EDGE_TOLERANCE`.
    """
    rhino3dm = _rhino("Rhino .3dm export")
    surface = trimmed.surface
    tolerance = _tolerance(EDGE_TOLERANCE, surface)
    curves_2d, curves_3d = [], []
    vertices, edges, trims, loops = [], [], [], []
    for k, loop in enumerate(trimmed.loops):
        what = "the outer loop" if k == 0 else f"hole {k}"
        edge_curve, error = _fit.surface_curve_3d(surface, loop, tolerance, what)
        t0, t1 = loop.domain
        start = surface.evaluate(loop.evaluate([t0]))[0]
        curves_2d.append(_nurbs_record(loop))
        curves_3d.append(_nurbs_record(edge_curve))
        vertices.append(on.Vertex((float(start[0]), float(start[1]), float(start[2])), (k,)))
        edges.append(on.Edge(k, edge_curve.domain, (k, k), (k,), error))
        trims.append(on.Trim(k, (t0, t1), k, (k, k), False, on.TRIM_BOUNDARY, 0, k))
        loops.append(on.Loop((k,), on.LOOP_OUTER if k == 0 else on.LOOP_INNER, 0))
    parts = on.BrepData(tuple(curves_2d), tuple(curves_3d), (_surface_record(surface),),
                        tuple(vertices), tuple(edges), tuple(trims), tuple(loops),
                        (on.Face(tuple(range(len(loops))), 0),))
    like = rhino3dm.Point(rhino3dm.Point3d(0.0, 0.0, 0.0)).Encode()
    brep = rhino3dm.CommonObject.Decode(on.brep_data(parts, like))
    if not isinstance(brep, rhino3dm.Brep):
        raise ExchangeError("rhino3dm could not decode the trimmed surface's Brep")
    valid, log = brep.IsValidWithLog
    if not valid:
        raise ExchangeError("rhino3dm finds the trimmed surface's Brep invalid: "
                            + " ".join(str(log).split())[:300])
    return brep


def _attributes(rhino3dm: Any, layer: int, name: str, strings: Mapping[str, str]) -> Any:
    attributes = rhino3dm.ObjectAttributes()
    attributes.LayerIndex = layer
    attributes.Name = name
    for key, value in strings.items():
        attributes.SetUserString(key, value)
    return attributes


def _write_3dm(grid: Grid, brep: Any, target: str) -> None:
    rhino3dm = _rhino("Rhino .3dm export")
    model = rhino3dm.File3dm()
    model.Settings.ModelUnitSystem = rhino3dm.UnitSystem.Meters
    xyz = np.asarray(grid.xyz, float)
    points = [rhino3dm.Point3d(*p) for p in xyz.tolist()]
    edges = np.asarray(grid.edges).tolist()
    roles = np.asarray(grid.edge_roles).tolist()
    lines = np.asarray(grid.edge_lines).tolist()
    lengths = grid.edge_lengths().tolist()
    layer_of = {}
    for code, label in enumerate(EDGE_ROLE_LABELS):
        if code in roles:
            layer_of[code] = model.Layers.AddLayer(label, _ROLE_COLOURS[code])
    for k, ((i, j), role, line, length) in enumerate(zip(edges, roles, lines, lengths,
                                                         strict=True)):
        attributes = _attributes(rhino3dm, layer_of[role], f"member {k}", {
            "member": str(k), "node_i": str(i), "node_j": str(j),
            "role": EDGE_ROLE_NAMES[role], "line": str(line), "length": repr(length)})
        model.Objects.AddLine(points[i], points[j], attributes)
    nodes = model.Layers.AddLayer("nodes", _NODES_COLOUR)
    node_roles = np.asarray(grid.node_roles).tolist()
    node_loops = np.asarray(grid.node_loops).tolist()
    for k, (point, role, loop) in enumerate(zip(points, node_roles, node_loops, strict=True)):
        attributes = _attributes(rhino3dm, nodes, f"node {k}", {
            "node": str(k), "role": NODE_ROLE_NAMES[role], "loop": str(loop)})
        model.Objects.AddPoint(point, attributes)
    if brep is not None:
        layer = model.Layers.AddLayer("surface", _SURFACE_COLOUR)
        model.Objects.AddBrep(brep, _attributes(rhino3dm, layer, "design surface", {}))
    if not model.Write(target, _FILE_VERSION):
        raise ExchangeError("rhino3dm could not write the .3dm file")


def rhino_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.3dm`` writer (module notes)."""
    try:
        brep = None if surface is None else brep_of(surface)
    except GridkitError as err:
        raise ExchangeError(f"cannot write '{path}': {err}") from err
    return [(path, lambda temporary: _write_3dm(grid, brep, temporary))]
