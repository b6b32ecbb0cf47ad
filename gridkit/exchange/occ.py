"""STEP, IGES and BREP through Open CASCADE (OCP, the ``cad`` extra): surfaces in, grids out.

This is the only gridkit module that touches OCP (the Python binding of Open CASCADE). It is
imported *inside* functions, so ``import gridkit.exchange`` stays light; a missing ``cad``
extra is one line naming it (:func:`gridkit._extras.require`).

Reading
-------
:func:`read_surface` reads STEP, IGES and BREP files with Open CASCADE's own readers (which
parse data only: nothing in a file is ever executed) and returns the chosen face as a
:class:`gridkit.trim.TrimmedSurface`:

- the face's B-spline surface (poles, weights, full clamped knot vectors, degrees: an
  unclamped knot vector is clamped by knot insertion, :func:`gridkit.nurbs.clamp_knots`, and
  a Bezier surface is read as the B-spline of :func:`gridkit.nurbs.bezier_knots`); a
  periodic B-spline is made non-periodic (and clamped) over its first period when the loops lie
  in it, else cut to the loops' range (a face across the seam); a face on any
  other surface (plane, cylinder, cone, sphere, torus, revolution, extrusion, offset) is
  converted with ``BRepBuilderAPI_NurbsConvert`` (exact for analytic surfaces; offset and other
  surfaces are approximated on their own parameters by ``GeomConvert_ApproxSurface``, so the
  pcurves stay valid) and accepted only when the converted surface and loops stay within
  :data:`CONVERSION_TOLERANCE` (m) of the original surface;
- its outer wire (``BRepTools.OuterWire``) and inner wires as uv loops from the face's pcurves.
  Each edge's pcurve is trimmed to the edge's range, converted to a 2D B-spline, reversed for
  reversed edges, raised to the wire's highest degree, and the edges are joined *exactly* into
  one clamped NurbsCurve per wire (C0 joints: interior knot multiplicity = degree; a rational
  piece's weights are scaled by a constant so the shared weight matches, which leaves the piece
  unchanged). Gaps between consecutive pcurves (modelling tolerance) are closed by moving both
  end control points to their midpoint; a gap larger than :data:`LOOP_GAP_TOLERANCE` times the
  uv domain size is refused as an open wire. A loop that overshoots the surface's uv domain
  by at most :data:`DOMAIN_SNAP_TOLERANCE` of its size (CAD round-off at a natural boundary)
  has its control points clamped into the domain (moving it by at most
  :data:`DOMAIN_SNAP_DISPLACEMENT` of the size).
- STEP files without pcurves (written by many CAD systems) get pcurves projected by Open
  CASCADE's reader (about 1e-5 of the uv size); the loops are then that accurate.
- A file holding a surface split into several faces (a polysurface) gives one face only.

Units: the readers convert the file's units to metres (``xstep.cascade.unit = M``); BREP files
carry no units and are taken to be in metres.

Writing
-------
:func:`gridkit.exchange.write` writes these three through :func:`step_jobs`,
:func:`iges_jobs` and :func:`brep_jobs`:

=================  ==========================================================================
``.step``/``.stp``  AP214 via XCAF, with topology: a product ``members`` holding one
                    ``EDGE_BASED_WIREFRAME_MODEL`` whose ``EDGE_CURVE`` s (on ``LINE`` s) end
                    on one shared ``VERTEX_POINT`` per node, one ``CONNECTED_EDGE_SET`` per
                    member, each edge and set named by its role (``family_a``, ``family_b``,
                    ``boundary``, ``diagonal``; in that order); a product ``nodes`` listing
                    the same vertex points; optionally ``surface`` (the trimmed design surface
                    as a B-spline face). Unit: metre. See :func:`_write_step`.
``.iges``/``.igs``  one named item per role (compound of lines), ``nodes`` and the optional
                    surface, through IGESCAFControl. Unit: metre (global section unit flag 6);
                    numbers printed with 15 significant digits (Open CASCADE's default of ~10
                    would round coordinates to ~1e-10 relative). *No shared vertices*: IGES
                    holds topology (vertex list 502, edge list 504) only inside faces and
                    shells (MSBO 186, BRep mode ``write.iges.brep.mode = 1``), and Open
                    CASCADE's writer writes free edges as lines (110) and vertices as points
                    (116) in either mode, so read back every member has two vertices of its
                    own (2 m + n vertices); use STEP or BREP for the topology.
``.brep``           one compound holding, in this order, the non-empty role compounds (family
                    a, family b, boundary, diagonal), the nodes compound and the optional
                    surface face. BREP has no units or names (metres by convention).
=================  ==========================================================================

The trimmed design surface (``surface=``) is one B-spline face; its edges carry the loops as
pcurves and 3D curves approximated to about 1e-9 m, so readers keep the exact pcurves.

Writes are atomic (:func:`gridkit._atomic.write_files`).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._extras import require
from gridkit.errors import ExchangeError, GridkitError
from gridkit.exchange._paths import as_path
from gridkit.grid import EDGE_ROLE_LABELS

if TYPE_CHECKING:  # pragma: no cover
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.nurbs import NurbsCurve, NurbsSurface
    from gridkit.trim import TrimmedSurface

__all__ = [
    "CONVERSION_TOLERANCE",
    "DOMAIN_SNAP_DISPLACEMENT",
    "DOMAIN_SNAP_TOLERANCE",
    "LOOP_GAP_TOLERANCE",
    "FaceInfo",
    "brep_jobs",
    "geom2d_curve",
    "geom_surface",
    "iges_jobs",
    "list_faces",
    "read_shape",
    "read_surface",
    "read_trimmed",
    "step_jobs",
    "trimmed_face",
    "wireframe_shapes",
]

#: Largest distance (m) between a converted surface and the original one for a face that is not
#: a B-spline surface to be accepted (exact conversions of analytic surfaces stay near 1e-12).
CONVERSION_TOLERANCE = 1e-6

#: Largest gap between consecutive pcurves of a wire, as a fraction of the uv domain diagonal.
LOOP_GAP_TOLERANCE = 1e-4

#: Largest excursion of a loop outside the surface's uv domain that is pulled back in (by
#: clamping control points into the domain), as a fraction of the domain size. CAD files
#: often have pcurves that overshoot a natural boundary by round-off or modelling tolerance.
DOMAIN_SNAP_TOLERANCE = 1e-6

#: Largest displacement of such a loop by the pull back in, as a fraction of the domain size,
#: where its control points lie farther out than the loop (approximated pcurves)
DOMAIN_SNAP_DISPLACEMENT = 1e-5

#: Open CASCADE's Precision::Confusion (m): a member shorter than this cannot be an edge
_EDGE_CONFUSION = 1e-7


def _ocp(what: str) -> None:
    """OCP, or one line naming the ``cad`` extra."""
    require("OCP", "cad", what)


# ============================================================================================
# small OCP helpers (portable between OCP 7.x and 8.x spellings)
# ============================================================================================
def _static(owner: Any, name: str) -> Callable[..., Any]:
    """A static OCCT method: ``name_s`` on OCP 7/8 classes, plain ``name`` on namespaces."""
    fn = getattr(owner, name + "_s", None)
    return fn if fn is not None else getattr(owner, name)


def _cast(shape: Any, kind: str) -> Any:
    """Down-cast a TopoDS_Shape (``kind`` in Face, Edge, Wire, Vertex, Compound)."""
    from OCP.TopoDS import TopoDS

    return _static(TopoDS, kind)(shape)


def _arr1_double(values: Sequence[float]) -> Any:
    try:
        from OCP.collections import Array1_double as Arr
    except ImportError:  # OCP 7.x
        from OCP.TColStd import TColStd_Array1OfReal as Arr
    arr = Arr(1, len(values))
    for k, x in enumerate(values):
        arr.SetValue(k + 1, float(x))
    return arr


def _arr1_int(values: Sequence[int]) -> Any:
    try:
        from OCP.collections import Array1_int as Arr
    except ImportError:  # OCP 7.x
        from OCP.TColStd import TColStd_Array1OfInteger as Arr
    arr = Arr(1, len(values))
    for k, x in enumerate(values):
        arr.SetValue(k + 1, int(x))
    return arr


def _arr1_pnt2d(points: np.ndarray) -> Any:
    from OCP.gp import gp_Pnt2d

    try:
        from OCP.collections import Array1_gp_Pnt2d as Arr
    except ImportError:  # OCP 7.x
        from OCP.TColgp import TColgp_Array1OfPnt2d as Arr
    arr = Arr(1, len(points))
    for k, (x, y) in enumerate(points):
        arr.SetValue(k + 1, gp_Pnt2d(float(x), float(y)))
    return arr


def _arr2_pnt(points: np.ndarray) -> Any:
    from OCP.gp import gp_Pnt

    try:
        from OCP.collections import Array2_gp_Pnt as Arr
    except ImportError:  # OCP 7.x
        from OCP.TColgp import TColgp_Array2OfPnt as Arr
    nu, nv = points.shape[:2]
    arr = Arr(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            x, y, z = points[i, j]
            arr.SetValue(i + 1, j + 1, gp_Pnt(float(x), float(y), float(z)))
    return arr


def _arr2_double(values: np.ndarray) -> Any:
    try:
        from OCP.collections import Array2_double as Arr
    except ImportError:  # OCP 7.x
        from OCP.TColStd import TColStd_Array2OfReal as Arr
    nu, nv = values.shape
    arr = Arr(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            arr.SetValue(i + 1, j + 1, float(values[i, j]))
    return arr


def _unique_subshapes(shape: Any, kind: Any) -> list[Any]:
    """Sub-shapes of ``shape`` of TopAbs type ``kind``, each once (``IsSame``), in order."""
    from OCP.TopExp import TopExp_Explorer

    found: list[Any] = []
    buckets: dict[int, list[Any]] = {}
    explorer = TopExp_Explorer(shape, kind)
    while explorer.More():
        current = explorer.Current()
        bucket = buckets.setdefault(hash(current), [])
        if not any(current.IsSame(other) for other in bucket):
            bucket.append(current)
            found.append(current)
        explorer.Next()
    return found


def _compress_knots(knots: np.ndarray) -> tuple[list[float], list[int]]:
    """Full knot vector -> (distinct knots, multiplicities), OCCT's convention. Knots closer
    than 1e-12 of the span count as one (Open CASCADE rejects nearly equal distinct knots)."""
    knots = np.asarray(knots, float)
    tol = 1e-12 * float(knots[-1] - knots[0])
    values: list[float] = []
    mults: list[int] = []
    for t in knots:
        if values and abs(t - values[-1]) <= tol:
            mults[-1] += 1
        else:
            values.append(float(t))
            mults.append(1)
    return values, mults


def _set_static(name: str, value: str) -> str:
    """Set an Interface_Static text parameter, returning its previous value."""
    from OCP.Interface import Interface_Static

    previous = _static(Interface_Static, "CVal")(name) or ""
    _static(Interface_Static, "SetCVal")(name, value)
    return previous


@contextlib.contextmanager
def _statics(**values: str) -> Iterator[None]:
    """Set OCCT's global exchange parameters for one read/write, then restore them.

    Keyword names use ``__`` for ``.`` (``write__step__unit="M"``).
    """
    previous = {}
    try:
        for key, value in values.items():
            name = key.replace("__", ".")
            previous[name] = _set_static(name, value)
        yield
    finally:
        for name, value in previous.items():
            if value:
                _set_static(name, value)


# ============================================================================================
# reading
# ============================================================================================
@dataclass(frozen=True)
class FaceInfo:
    """One face of a CAD file, as listed by :func:`list_faces`.

    Attributes
    ----------
    index : int
        0-based face index (the ``face`` argument of :func:`read_surface`).
    kind : str
        Surface type (``"BSplineSurface"``, ``"Plane"``, ``"Cylinder"``, ...).
    area : float
        Face area in m^2.
    """

    index: int
    kind: str
    area: float

    def __str__(self) -> str:
        return f"{self.index}: {self.kind}, area {self.area:.6g} m^2"


def _check_file(path: Path, fmt: str) -> None:
    """Cheap structural checks before OCCT parses the file (clear errors, no crashes)."""
    if not path.exists():
        raise ExchangeError(f"cannot read '{path}': no such file")
    if not path.is_file():
        raise ExchangeError(f"cannot read '{path}': not a regular file")
    try:
        size = path.stat().st_size
        with path.open("rb") as handle:
            head = handle.read(4096)
            handle.seek(max(0, size - 4096))
            tail = handle.read()
    except OSError as err:
        raise ExchangeError(f"cannot read '{path}': {err.strerror or err}") from err
    if size == 0 or not head.strip():
        raise ExchangeError(f"cannot read '{path}': the file is empty")
    head_text = head.removeprefix(b"\xef\xbb\xbf").lstrip(b"\r\n")
    tail_text = tail.rstrip()
    if fmt == "step":
        if not head_text.lstrip().upper().startswith(b"ISO-10303-21"):
            raise ExchangeError(
                f"cannot read '{path}': not a STEP file (it does not start with 'ISO-10303-21;')"
            )
        if not tail_text.upper().endswith(b"END-ISO-10303-21;"):
            raise ExchangeError(
                f"cannot read '{path}': the STEP file is truncated "
                "(it does not end with 'END-ISO-10303-21;')"
            )
    elif fmt == "iges":
        first = head_text.splitlines()[0] if head_text else b""
        last = tail_text.splitlines()[-1] if tail_text else b""
        if len(first) < 73 or first[72:73] not in (b"S", b"G", b"F"):
            raise ExchangeError(
                f"cannot read '{path}': not an IGES file (no Start section in column 73)"
            )
        if len(last) < 73 or last[72:73] != b"T":
            raise ExchangeError(
                f"cannot read '{path}': the IGES file is truncated (no Terminate section)"
            )
    elif fmt == "brep":
        if b"CASCADE Topology" not in head:
            if b"binary" in head[:200].lower():
                raise ExchangeError(
                    f"cannot read '{path}': binary BREP is not supported; write ASCII BREP"
                )
            raise ExchangeError(
                f"cannot read '{path}': not an Open CASCADE BREP file "
                "(no 'CASCADE Topology' header)"
            )


def read_shape(path: str | os.PathLike[str]) -> Any:
    """Read a STEP, IGES or BREP file into one OCP ``TopoDS_Shape`` (coordinates in metres).

    Parameters
    ----------
    path : str or path-like
        ``.step``/``.stp``, ``.iges``/``.igs`` or ``.brep`` (case-insensitive).

    Returns
    -------
    OCP.TopoDS.TopoDS_Shape

    Raises
    ------
    ExchangeError
        Unknown extension, missing, empty, truncated or unreadable file.
    """
    from gridkit.exchange.formats import format_for

    path = as_path(path, "cannot read")
    entry = format_for(path, "read")
    if entry.module != "OCP":
        raise ExchangeError(f"cannot read '{path}': Open CASCADE reads STEP, IGES and BREP "
                            f"here; a {entry.label} file is read by "
                            "gridkit.exchange.read_surface")
    fmt = entry.name
    _check_file(path, fmt)
    _ocp(f"{fmt.upper()} import")
    from OCP.IFSelect import IFSelect_ReturnStatus

    try:
        if fmt == "brep":
            from OCP.BRep import BRep_Builder
            from OCP.BRepTools import BRepTools
            from OCP.TopoDS import TopoDS_Shape

            shape = TopoDS_Shape()
            ok = _static(BRepTools, "Read")(shape, str(path), BRep_Builder())
            if not ok or shape.IsNull():
                raise ExchangeError(
                    f"cannot read '{path}': the BREP file is truncated or corrupt "
                    "(Open CASCADE could not parse it)"
                )
            return shape
        if fmt == "step":
            from OCP.STEPControl import STEPControl_Controller, STEPControl_Reader

            _static(STEPControl_Controller, "Init")()
            reader = STEPControl_Reader()
        else:
            from OCP.IGESControl import IGESControl_Controller, IGESControl_Reader

            _static(IGESControl_Controller, "Init")()
            reader = IGESControl_Reader()
        with _quiet(), _statics(xstep__cascade__unit="M"):
            status = reader.ReadFile(str(path))
            if status != IFSelect_ReturnStatus.IFSelect_RetDone:
                raise ExchangeError(
                    f"cannot read '{path}': the {fmt.upper()} reader failed "
                    f"({status.name.replace('IFSelect_Ret', '').lower()})"
                )
            if hasattr(reader, "SetSystemLengthUnit"):
                reader.SetSystemLengthUnit(1000.0)  # metres, in the reader's millimetres
            count = reader.TransferRoots()
            shape = reader.OneShape()
    except ExchangeError:
        raise
    except Exception as err:  # OCCT Standard_Failure and friends
        raise ExchangeError(
            f"cannot read '{path}': the {fmt.upper()} file is truncated or corrupt "
            f"({type(err).__name__}: {err})"
        ) from err
    if not count or shape is None or shape.IsNull():
        raise ExchangeError(f"cannot read '{path}': the file holds no shapes")
    return shape


def _surface_kind(face: Any) -> str:
    from OCP.BRepAdaptor import BRepAdaptor_Surface

    return BRepAdaptor_Surface(face).GetType().name.replace("GeomAbs_", "")


def _face_area(face: Any) -> float:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    _static(BRepGProp, "SurfaceProperties")(face, props)
    return float(props.Mass())


def _faces(shape: Any) -> list[Any]:
    from OCP.TopAbs import TopAbs_FACE

    return [_cast(f, "Face") for f in _unique_subshapes(shape, TopAbs_FACE)]


def list_faces(path: str | os.PathLike[str]) -> list[FaceInfo]:
    """The faces of a STEP, IGES or BREP file: index, surface type and area (m^2)."""
    shape = read_shape(path)
    return [FaceInfo(i, _surface_kind(f), _face_area(f)) for i, f in enumerate(_faces(shape))]


_LISTED_FACES = 20  # faces named in an error message (the largest)


def _choose_face(path: Path, shape: Any, face: int | None) -> tuple[int, Any]:
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_VERTEX

    faces = _faces(shape)
    if not faces:
        n_edges = len(_unique_subshapes(shape, TopAbs_EDGE))
        n_vertices = len(_unique_subshapes(shape, TopAbs_VERTEX))
        raise ExchangeError(
            f"cannot read a surface from '{path}': the file has no faces "
            f"({n_edges} edges, {n_vertices} vertices); a surface file needs at least one face"
        )
    infos = [FaceInfo(i, _surface_kind(f), _face_area(f)) for i, f in enumerate(faces)]
    shown = sorted(infos, key=lambda info: -info.area)[:_LISTED_FACES]
    listing = "; ".join(str(info) for info in sorted(shown, key=lambda info: info.index))
    if len(infos) > len(shown):
        listing += (f"; and {len(infos) - len(shown)} smaller faces "
                    "(gridkit.exchange.list_faces lists all)")
    if face is None:
        areas = np.array([info.area for info in infos])
        best = int(np.argmax(areas))
        ties = np.flatnonzero(np.abs(areas - areas[best]) <= 1e-9 * max(areas[best], 1e-300))
        if ties.size > 1:
            raise ExchangeError(
                f"'{path}' has {len(faces)} faces and {ties.size} share the largest area; "
                f"choose one with face=index: {listing}"
            )
        return best, faces[best]
    if isinstance(face, bool) or not isinstance(face, (int, np.integer)):
        raise ExchangeError(
            f"cannot read '{path}': face must be an int index or None, got {face!r}; "
            f"faces: {listing}"
        )
    if not 0 <= int(face) < len(faces):
        raise ExchangeError(
            f"'{path}' has no face {int(face)}; valid indices are 0..{len(faces) - 1}: {listing}"
        )
    return int(face), faces[int(face)]


# --- B-spline surface data -------------------------------------------------------------------
@dataclass(frozen=True)
class _SurfaceData:
    degree_u: int
    degree_v: int
    knots_u: np.ndarray  # full clamped
    knots_v: np.ndarray
    poles: np.ndarray  # (nu, nv, 3)
    weights: np.ndarray | None  # (nu, nv)


def _seq(arr: Any) -> list[float]:
    return [arr.Value(i) for i in range(arr.Lower(), arr.Upper() + 1)]


def _bspline_surface_data(surface: Any) -> _SurfaceData:
    """Plain arrays from a non-periodic ``Geom_BSplineSurface`` or a ``Geom_BezierSurface``,
    with full clamped knot vectors: a Bezier patch gets :func:`gridkit.nurbs.bezier_knots`,
    an unclamped (e.g. uniform) knot vector is clamped by :func:`gridkit.nurbs.clamp_knots`
    (knot insertion: the same surface on the same domain)."""
    from OCP.Geom import Geom_BezierSurface

    from gridkit.nurbs import bezier_knots, clamp_knots

    nu, nv = surface.NbUPoles(), surface.NbVPoles()
    poles = np.empty((nu, nv, 3))
    weights = np.ones((nu, nv))
    for i in range(nu):
        for j in range(nv):
            p = surface.Pole(i + 1, j + 1)
            poles[i, j] = (p.X(), p.Y(), p.Z())
            weights[i, j] = surface.Weight(i + 1, j + 1)
    pu, pv = surface.UDegree(), surface.VDegree()
    rational = bool(surface.IsURational() or surface.IsVRational())
    if isinstance(surface, Geom_BezierSurface):
        return _SurfaceData(pu, pv, bezier_knots(pu), bezier_knots(pv), poles,
                            weights if rational else None)
    knots_u = np.array(_seq(surface.UKnotSequence()))
    knots_v = np.array(_seq(surface.VKnotSequence()))
    w = weights if rational else None
    knots_u, poles, w = clamp_knots(pu, knots_u, poles, w)
    knots_v, poles_t, w_t = clamp_knots(pv, knots_v, np.swapaxes(poles, 0, 1),
                                        None if w is None else w.T)
    poles = np.ascontiguousarray(np.swapaxes(poles_t, 0, 1))
    w = None if w_t is None else np.ascontiguousarray(w_t.T)
    return _SurfaceData(pu, pv, knots_u, knots_v, poles, w)


@dataclass(frozen=True)
class _CurveData:
    degree: int
    knots: np.ndarray  # full clamped
    points: np.ndarray  # (n, 2)
    weights: np.ndarray  # (n,)


def _bspline2d_data(curve: Any) -> _CurveData:
    n = curve.NbPoles()
    points = np.empty((n, 2))
    weights = np.ones(n)
    for i in range(n):
        p = curve.Pole(i + 1)
        points[i] = (p.X(), p.Y())
        weights[i] = curve.Weight(i + 1)
    return _CurveData(curve.Degree(), np.array(_seq(curve.KnotSequence())), points, weights)


def _pcurve_bspline(edge: Any, face: Any) -> Any | None:
    """The edge's pcurve on ``face`` as a non-periodic 2D B-spline over the edge's range,
    oriented along the edge's orientation in the face; ``None`` for a zero-range edge."""
    from OCP.BRep import BRep_Tool
    from OCP.Geom2d import Geom2d_BSplineCurve, Geom2d_TrimmedCurve
    from OCP.Geom2dConvert import Geom2dConvert, Geom2dConvert_ApproxCurve
    from OCP.GeomAbs import GeomAbs_Shape
    from OCP.TopAbs import TopAbs_REVERSED

    curve = _static(BRep_Tool, "CurveOnSurface")(edge, face, 0.0, 0.0)
    if curve is None:
        raise ExchangeError("an edge of the face has no curve on the surface (pcurve)")
    first, last = _static(BRep_Tool, "Range")(edge, face)
    if not last - first > 1e-14 * max(1.0, abs(first), abs(last)):
        return None
    trimmed = Geom2d_TrimmedCurve(curve, first, last)
    try:
        bspline = _static(Geom2dConvert, "CurveToBSplineCurve")(trimmed)
    except Exception:  # e.g. offset pcurves: approximate tightly
        approx = Geom2dConvert_ApproxCurve(trimmed, 1e-10, GeomAbs_Shape.GeomAbs_C2, 200, 9)
        if not approx.HasResult():
            raise ExchangeError("a pcurve of the face cannot be converted to a B-spline") from None
        bspline = approx.Curve()
    if not isinstance(bspline, Geom2d_BSplineCurve):
        raise ExchangeError("a pcurve of the face cannot be converted to a B-spline")
    if bspline.IsPeriodic():
        bspline.SetNotPeriodic()
    if edge.Orientation() == TopAbs_REVERSED:
        bspline.Reverse()
    return bspline


def _join_pieces(pieces: list[_CurveData], gap_limit: float, what: str) -> _CurveData:
    """Join clamped 2D B-splines (same degree, end to end) into one closed clamped B-spline.

    The joint knots get multiplicity ``degree`` (C0, exact). A rational piece's weights are
    scaled by a constant so its first weight equals the previous piece's last weight (a
    rational curve is unchanged by a constant weight factor). Consecutive end points closer
    than ``gap_limit`` are both moved to their midpoint; farther ones raise. Each piece keeps
    its parameter range, shifted to follow the previous piece, except that a range shorter than
    1e-6 of the longest is stretched to that (an affine change of parameter, exact) so knots
    of tiny edges cannot merge by round-off.
    """
    degree = pieces[0].degree
    shortest = 1e-6 * max(float(p.knots[-1] - p.knots[0]) for p in pieces)
    points = [pieces[0].points.copy()]
    weights = [pieces[0].weights.copy()]
    knots: list[np.ndarray] = [np.full(degree + 1, 0.0)]
    end = 0.0

    def interior(piece: _CurveData, start: float) -> tuple[np.ndarray, float]:
        span = float(piece.knots[-1] - piece.knots[0])
        scale = max(span, shortest) / span
        shifted = (piece.knots - piece.knots[0]) * scale + start
        return shifted[degree + 1 : -(degree + 1)], float(shifted[-1])

    inner, end = interior(pieces[0], 0.0)
    knots.append(inner)
    for number, piece in enumerate(pieces[1:], start=2):
        prev_end = points[-1][-1]
        gap = float(np.hypot(*(piece.points[0] - prev_end)))
        if gap > gap_limit:
            raise ExchangeError(
                f"{what} is open in uv: edge {number} starts {gap:.3g} from the end of edge "
                f"{number - 1} (limit {gap_limit:.3g})"
            )
        joint = 0.5 * (prev_end + piece.points[0])
        points[-1][-1] = joint
        w = piece.weights * (weights[-1][-1] / piece.weights[0])
        points.append(piece.points[1:].copy())
        weights.append(w[1:])
        knots.append(np.full(degree, end))
        inner, end = interior(piece, end)
        knots.append(inner)
    knots.append(np.full(degree + 1, end))
    all_points = np.concatenate(points)
    all_weights = np.concatenate(weights)
    gap = float(np.hypot(*(all_points[-1] - all_points[0])))
    if gap > gap_limit:
        raise ExchangeError(
            f"{what} is not closed in uv: its end is {gap:.3g} from its start "
            f"(limit {gap_limit:.3g})"
        )
    closing = 0.5 * (all_points[0] + all_points[-1])
    all_points[0] = closing
    all_points[-1] = closing
    return _CurveData(degree, np.concatenate(knots), all_points, all_weights)


def _wire_loop(
    wire: Any, face: Any, gap_limit: float, what: str
) -> tuple[_CurveData, np.ndarray]:
    """One wire of a face -> (one closed clamped 2D B-spline in the face's uv, sample points
    ``(k, 2)`` of the edges' pcurves)."""
    from OCP.BRepTools import BRepTools_WireExplorer

    splines = []
    explorer = BRepTools_WireExplorer(wire, face)
    while explorer.More():
        bspline = _pcurve_bspline(explorer.Current(), face)
        if bspline is not None:
            splines.append(bspline)
        explorer.Next()
    if not splines:
        raise ExchangeError(f"{what} has no edges with a pcurve")
    samples = []
    for s in splines:
        t0, t1 = s.FirstParameter(), s.LastParameter()
        for t in np.linspace(t0, t1, 9):
            p = s.Value(float(t))
            samples.append((p.X(), p.Y()))
    degree = max(s.Degree() for s in splines)
    for s in splines:
        s.IncreaseDegree(degree)
    loop = _join_pieces([_bspline2d_data(s) for s in splines], gap_limit, what)
    return loop, np.array(samples)


#: surface kinds whose B-spline form is an approximation: approximated on the face's own
#: parameters (so the face's pcurves stay valid) instead of by BRepBuilderAPI_NurbsConvert
_APPROXIMATED_KINDS = ("OffsetSurface", "OtherSurface")


def _approximate_surface(face: Any, surface: Any) -> Any:
    """A B-spline approximation (1e-8 m aimed) of ``surface`` over the face's uv bounds, in
    the same parameters."""
    from OCP.BRepTools import BRepTools
    from OCP.Geom import Geom_RectangularTrimmedSurface
    from OCP.GeomAbs import GeomAbs_Shape
    from OCP.GeomConvert import GeomConvert_ApproxSurface

    u0, u1, v0, v1 = _static(BRepTools, "UVBounds")(face)
    bounded = Geom_RectangularTrimmedSurface(surface, u0, u1, v0, v1)
    # C1, not C2: an offset of a C2 B-spline is only C1 at its knots, and asking for C2
    # there returns a surface off by ~1e-4 m although it reports 1e-9
    approx = GeomConvert_ApproxSurface(
        bounded, 1e-8, GeomAbs_Shape.GeomAbs_C1, GeomAbs_Shape.GeomAbs_C1, 9, 9, 2000, 0
    )
    if not approx.HasResult():
        raise ExchangeError("Open CASCADE could not approximate the surface by a B-spline")
    return approx.Surface()


def _as_bspline_face(face: Any) -> tuple[Any, Any, str, bool]:
    """(face whose pcurves lie on the B-spline, its Geom_BSplineSurface, original surface kind,
    whether the B-spline is a conversion to be checked against the original)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
    from OCP.Geom import (
        Geom_BezierSurface,
        Geom_BSplineSurface,
        Geom_RectangularTrimmedSurface,
    )

    kind = _surface_kind(face)
    surface = _static(BRep_Tool, "Surface")(face)  # located: in the file's coordinates
    while isinstance(surface, Geom_RectangularTrimmedSurface):
        surface = surface.BasisSurface()
    if isinstance(surface, (Geom_BSplineSurface, Geom_BezierSurface)):
        return face, surface, kind, False  # read as it is (Bezier: bezier_knots)
    try:
        if kind in _APPROXIMATED_KINDS:
            return face, _approximate_surface(face, surface), kind, True
        converter = BRepBuilderAPI_NurbsConvert(face, True)
        converted = _cast(converter.Shape(), "Face")
        new_surface = _static(BRep_Tool, "Surface")(converted)
    except ExchangeError:
        raise
    except Exception as err:
        raise ExchangeError(
            f"the {kind} face cannot be converted to a B-spline surface ({err})"
        ) from err
    while isinstance(new_surface, Geom_RectangularTrimmedSurface):
        new_surface = new_surface.BasisSurface()
    if not isinstance(new_surface, Geom_BSplineSurface):
        raise ExchangeError(
            f"the {kind} face cannot be converted to a B-spline surface "
            f"(Open CASCADE returned {type(new_surface).__name__})"
        )
    return converted, new_surface, kind, True


def _make_non_periodic(surface: Any, samples: np.ndarray) -> tuple[Any, np.ndarray]:
    """A non-periodic copy of ``surface`` whose domain holds every loop, and the uv shift
    ``(2,)`` (whole periods) to add to the loops.

    In a periodic direction the surface keeps its first period when the loops lie in it;
    otherwise (a face across the seam) it is cut to the loops' range, at most one period.
    """
    surface = surface.Copy()
    shift = np.zeros(2)
    periodic = (bool(surface.IsUPeriodic()), bool(surface.IsVPeriodic()))
    if not any(periodic):
        return surface, shift
    lo, hi = samples.min(axis=0), samples.max(axis=0)
    u0, u1, v0, v1 = surface.Bounds()
    bounds = [[u0, u1], [v0, v1]]
    periods = [surface.UPeriod() if periodic[0] else 0.0,
               surface.VPeriod() if periodic[1] else 0.0]
    cut = False
    for k, name in enumerate("uv"):
        if not periodic[k]:
            continue
        period, tol = periods[k], 1e-9 * periods[k]
        if hi[k] - lo[k] > period + tol:
            raise ExchangeError(
                f"the face's loops span more than one period of its surface in {name}"
            )
        if not (lo[k] >= bounds[k][0] - tol and hi[k] <= bounds[k][1] + tol):
            bounds[k] = [lo[k], min(hi[k], lo[k] + period)]
            cut = True
    if cut:
        surface.Segment(bounds[0][0], bounds[0][1], bounds[1][0], bounds[1][1])
    if surface.IsUPeriodic():
        surface.SetUNotPeriodic()
    if surface.IsVPeriodic():
        surface.SetVNotPeriodic()
    # SetNotPeriodic leaves unclamped end knots when their multiplicity was below degree + 1;
    # segmenting to the surface's own bounds clamps them (the surface is unchanged)
    surface.Segment(*surface.Bounds())
    new = surface.Bounds()
    for k in range(2):
        if periodic[k]:  # Open CASCADE may place the cut range one period away
            shift[k] = round((new[2 * k] - bounds[k][0]) / periods[k]) * periods[k]
    return surface, shift


def _conversion_error(
    original: Any, surface: Any, samples: np.ndarray, same_parameters: bool
) -> float:
    """Largest distance (m) between the B-spline ``surface`` and the original face's surface,
    over a 17 x 17 uv lattice on the loops' bounding box (cell centres, off the knot lines a
    regular lattice would hit) and the loops' own points.

    ``same_parameters``: compare S(u, v) with the original at the same (u, v) (approximations
    that keep the face's pcurves); otherwise the distance of S(u, v) to the original surface
    (conversions that reparametrise, with their own pcurves).
    """
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf

    target = _static(BRep_Tool, "Surface")(original)
    lo, hi = samples.min(axis=0), samples.max(axis=0)
    centres = (np.arange(17) + 0.5) / 17
    gu, gv = np.meshgrid(lo[0] + centres * (hi[0] - lo[0]), lo[1] + centres * (hi[1] - lo[1]))
    step = max(1, len(samples) // 100)
    points = np.concatenate([np.column_stack([gu.ravel(), gv.ravel()]), samples[::step]])
    worst = 0.0
    for u, v in points:
        p = surface.Value(float(u), float(v))
        if same_parameters:
            distance = p.Distance(target.Value(float(u), float(v)))
        else:
            projector = GeomAPI_ProjectPointOnSurf(p, target)
            if projector.NbPoints() == 0:  # e.g. a cone's apex: no normal, no projection
                distance = _singular_distance(target, p)
            else:
                distance = projector.LowerDistance()
        worst = max(worst, float(distance))
    return worst


def _singular_distance(target: Any, point: Any) -> float:
    """Distance (m) from ``point`` to the surface ``target`` where the orthogonal projection
    finds none (at a singular point: a cone's apex, a sphere's pole, where every direction is
    normal): Open CASCADE's ``ShapeAnalysis_Surface``, which checks the singularities first;
    inf if it finds nothing either."""
    from OCP.ShapeAnalysis import ShapeAnalysis_Surface

    analysis = ShapeAnalysis_Surface(target)
    uv = analysis.ValueOfUV(point, 1e-9)
    if not (math.isfinite(uv.X()) and math.isfinite(uv.Y())):
        return math.inf
    return float(target.Value(uv.X(), uv.Y()).Distance(point))


def _shifted(loop: _CurveData, shift: np.ndarray) -> _CurveData:
    return _CurveData(loop.degree, loop.knots, loop.points + shift, loop.weights)


def _face_data(face: Any) -> tuple[_SurfaceData, _CurveData, list[_CurveData], str]:
    """(surface arrays, outer loop, hole loops, original kind) of one face, plain numpy."""
    from OCP.BRepTools import BRepTools
    from OCP.TopAbs import TopAbs_FORWARD, TopAbs_WIRE

    face = _cast(face.Oriented(TopAbs_FORWARD), "Face")
    bs_face, surface, kind, converted = _as_bspline_face(face)
    same_parameters = bs_face is face  # an approximation on the face's own pcurves
    bs_face = _cast(bs_face.Oriented(TopAbs_FORWARD), "Face")
    u0, u1, v0, v1 = surface.Bounds()
    if surface.IsUPeriodic() or surface.IsVPeriodic():
        bu0, bu1, bv0, bv1 = _static(BRepTools, "UVBounds")(bs_face)
        size = float(np.hypot(bu1 - bu0, bv1 - bv0))
    else:
        size = float(np.hypot(u1 - u0, v1 - v0))
    gap_limit = LOOP_GAP_TOLERANCE * size
    outer_wire = _static(BRepTools, "OuterWire")(bs_face)
    if outer_wire.IsNull():
        raise ExchangeError("the face has no outer wire")
    outer, samples = _wire_loop(outer_wire, bs_face, gap_limit, "the outer wire")
    holes = []
    all_samples = [samples]
    number = 0
    for wire in _unique_subshapes(bs_face, TopAbs_WIRE):
        if wire.IsSame(outer_wire):
            continue
        number += 1
        hole, samples = _wire_loop(_cast(wire, "Wire"), bs_face, gap_limit, f"inner wire {number}")
        holes.append(hole)
        all_samples.append(samples)
    samples = np.concatenate(all_samples)
    surface, shift = _make_non_periodic(surface, samples)
    if np.any(shift):
        samples = samples + shift
        outer, holes = _shifted(outer, shift), [_shifted(h, shift) for h in holes]
    if converted:
        error = _conversion_error(face, surface, samples, same_parameters)
        if not error <= CONVERSION_TOLERANCE:
            raise ExchangeError(
                f"the {kind} face converts to a B-spline surface only within {error:.3g} m, "
                f"more than the tolerance {CONVERSION_TOLERANCE:g} m"
            )
    return _bspline_surface_data(surface), outer, holes, kind


def _nurbs_curve(data: _CurveData) -> NurbsCurve:
    from gridkit.nurbs import NurbsCurve

    uniform = np.allclose(data.weights, data.weights[0], rtol=0, atol=1e-15)
    weights = None if uniform else data.weights
    return NurbsCurve(data.degree, data.knots, data.points, weights)


def _snap_into_domain(curve: NurbsCurve, surface: NurbsSurface) -> NurbsCurve:
    """``curve`` with its control points clamped into the surface's uv domain when the curve
    leaves the domain by at most :data:`DOMAIN_SNAP_TOLERANCE` of its size.

    The curve is a convex combination of its control points (positive weights), so moving
    every control point by at most d moves the curve by at most d. Control points may lie
    farther out than the curve (the approximated pcurves of a converted torus overshoot a
    side by 3e-7 of the domain, their control points by 2e-5): the snapped curve is accepted
    when it stays within :data:`DOMAIN_SNAP_DISPLACEMENT` of the size from the curve, on a
    dense sample.
    """
    (u0, u1), (v0, v1) = surface.domain
    lo, hi = np.array([u0, v0]), np.array([u1, v1])
    size = float(max(u1 - u0, v1 - v0))
    points = curve.sample(4000)
    excursion = float(np.max(np.maximum(lo - points, points - hi).clip(min=0.0)))
    limit = DOMAIN_SNAP_TOLERANCE * size
    if excursion == 0.0 or excursion > limit:
        return curve
    control = np.clip(np.asarray(curve.control_points), lo, hi)
    if float(np.max(np.abs(control - curve.control_points))) <= limit:
        return type(curve)(curve.degree, curve.knots, control, curve.weights)
    snapped = type(curve)(curve.degree, curve.knots, control, curve.weights)
    t = np.linspace(*curve.domain, 16001)
    moved = float(np.max(np.abs(snapped.evaluate(t) - curve.evaluate(t))))
    return snapped if moved <= DOMAIN_SNAP_DISPLACEMENT * size else curve


def _nurbs_surface(data: _SurfaceData) -> NurbsSurface:
    from gridkit.nurbs import NurbsSurface

    return NurbsSurface(
        data.degree_u, data.degree_v, data.knots_u, data.knots_v, data.poles, data.weights
    )


def read_surface(path: str | os.PathLike[str], face: int | None = None) -> TrimmedSurface:
    """Read one trimmed NURBS face of a STEP, IGES or BREP file.

    Parameters
    ----------
    path : str or path-like
        ``.step``/``.stp``, ``.iges``/``.igs`` or ``.brep`` (case-insensitive). Coordinates are
        converted to metres.
    face : int, optional
        0-based index of the face (see :func:`list_faces`). Default: the face of largest area;
        a tie for the largest raises, listing the faces.

    Returns
    -------
    TrimmedSurface
        The face's B-spline surface and its outer and inner wires as uv loops (each wire one
        exact closed NurbsCurve, see the module notes).

    Raises
    ------
    ExchangeError
        Naming the file: unknown extension, missing, empty, truncated or unreadable file, no
        faces, an out-of-range or ambiguous face choice (with the list of faces), a surface
        that cannot be converted to a B-spline within :data:`CONVERSION_TOLERANCE`, or loops
        that do not make a valid trimmed surface.
    """
    path = as_path(path, "cannot read")
    shape = read_shape(path)
    index, chosen = _choose_face(path, shape, face)
    try:
        surface_data, outer, holes, _ = _face_data(chosen)
    except ExchangeError as err:
        raise ExchangeError(f"cannot read face {index} of '{path}': {err}") from err
    except Exception as err:  # OCCT failures on malformed geometry
        raise ExchangeError(
            f"cannot read face {index} of '{path}': {type(err).__name__}: {err}"
        ) from err
    from gridkit.trim import TrimmedSurface

    try:
        nurbs = _nurbs_surface(surface_data)
        loops = [_snap_into_domain(_nurbs_curve(loop), nurbs) for loop in (outer, *holes)]
        return TrimmedSurface(nurbs, outer=loops[0], holes=tuple(loops[1:]))
    except GridkitError as err:
        raise ExchangeError(f"cannot read face {index} of '{path}': {err}") from err


# ============================================================================================
# plain arrays -> OCP shapes
# ============================================================================================
def geom_surface(surface: NurbsSurface) -> Any:
    """A gridkit :class:`~gridkit.nurbs.NurbsSurface` as an OCP ``Geom_BSplineSurface``."""
    from OCP.Geom import Geom_BSplineSurface

    ku, mu = _compress_knots(surface.knots_u)
    kv, mv = _compress_knots(surface.knots_v)
    poles = _arr2_pnt(np.asarray(surface.control_points, float))
    if surface.weights is None:
        return Geom_BSplineSurface(
            poles, _arr1_double(ku), _arr1_double(kv), _arr1_int(mu), _arr1_int(mv),
            int(surface.degree_u), int(surface.degree_v),
        )
    return Geom_BSplineSurface(
        poles, _arr2_double(np.asarray(surface.weights, float)), _arr1_double(ku),
        _arr1_double(kv), _arr1_int(mu), _arr1_int(mv),
        int(surface.degree_u), int(surface.degree_v),
    )


def geom2d_curve(curve: NurbsCurve) -> Any:
    """A 2D gridkit :class:`~gridkit.nurbs.NurbsCurve` as an OCP ``Geom2d_BSplineCurve``."""
    from OCP.Geom2d import Geom2d_BSplineCurve

    points = np.asarray(curve.control_points, float)
    if points.shape[1] != 2:
        raise ExchangeError(f"a uv loop must be a 2D curve, got dimension {points.shape[1]}")
    knots, mults = _compress_knots(curve.knots)
    if curve.weights is None:
        return Geom2d_BSplineCurve(
            _arr1_pnt2d(points), _arr1_double(knots), _arr1_int(mults), int(curve.degree)
        )
    return Geom2d_BSplineCurve(
        _arr1_pnt2d(points), _arr1_double(np.asarray(curve.weights, float)),
        _arr1_double(knots), _arr1_int(mults), int(curve.degree),
    )


def trimmed_face(trimmed: TrimmedSurface) -> Any:
    """The trimmed design surface as an OCP ``TopoDS_Face``.

    The face lies on the B-spline surface; each loop becomes one edge whose pcurve is the
    loop's NurbsCurve (3D curves are built from the pcurves, ``BRepLib.BuildCurves3d``).
    TrimmedSurface's orientation (outer counter-clockwise, holes clockwise in uv) is Open
    CASCADE's convention for a forward face, so loops are used as they are.
    """
    from OCP.BRepBuilderAPI import (
        BRepBuilderAPI_MakeEdge,
        BRepBuilderAPI_MakeFace,
        BRepBuilderAPI_MakeWire,
    )
    from OCP.BRepLib import BRepLib
    from OCP.GeomAbs import GeomAbs_Shape
    from OCP.ShapeFix import ShapeFix_Face

    surface = geom_surface(trimmed.surface)
    loops = trimmed.loops

    def wire(loop: NurbsCurve) -> Any:
        edge = BRepBuilderAPI_MakeEdge(geom2d_curve(loop), surface).Edge()
        # the 3D curve approximates the pcurve on the surface; Open CASCADE's default of
        # 30 segments leaves ~1e-3 m on large surfaces, 10000 reaches ~1e-9 m
        _static(BRepLib, "BuildCurves3d")(edge, 1e-9, GeomAbs_Shape.GeomAbs_C1, 8, 10000)
        maker = BRepBuilderAPI_MakeWire(edge)
        if not maker.IsDone():
            raise ExchangeError("a trimming loop cannot be made into a closed wire")
        return maker.Wire()

    maker = BRepBuilderAPI_MakeFace(surface, wire(loops[0]), True)
    for loop in loops[1:]:
        maker.Add(wire(loop))
    if not maker.IsDone():
        raise ExchangeError("the trimmed surface cannot be made into an Open CASCADE face")
    fixer = ShapeFix_Face(maker.Face())
    fixer.Perform()
    return fixer.Face()


def _compound(shapes: Sequence[Any]) -> Any:
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    builder = BRep_Builder()
    compound = TopoDS_Compound()
    builder.MakeCompound(compound)
    for shape in shapes:
        builder.Add(compound, shape)
    return compound


def wireframe_shapes(
    xyz: np.ndarray, edges: np.ndarray, edge_roles: np.ndarray
) -> tuple[dict[str, Any], Any]:
    """Members as straight OCP edges sharing vertices, one compound per role, and the nodes.

    Parameters
    ----------
    xyz : (n, 3) float
        Node positions (m).
    edges : (m, 2) int
        Node index pairs.
    edge_roles : (m,) int
        Role codes (0 family a, 1 family b, 2 boundary, 3 diagonal).

    Returns
    -------
    compounds : dict
        Role name (:data:`gridkit.grid.EDGE_ROLE_LABELS`) -> ``TopoDS_Compound`` of edges,
        non-empty roles only, in role order.
    nodes : TopoDS_Compound
        One vertex per node, in node order (the same vertices the edges use).
    """
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeVertex
    from OCP.gp import gp_Pnt

    xyz = np.asarray(xyz, float)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    edge_roles = np.asarray(edge_roles).reshape(-1)
    vertices = [BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, p))).Vertex() for p in xyz]
    compounds: dict[str, Any] = {}
    for code, name in enumerate(EDGE_ROLE_LABELS):
        chosen = edges[edge_roles == code]
        if not len(chosen):
            continue
        members = []
        for i, j in chosen:
            maker = BRepBuilderAPI_MakeEdge(vertices[i], vertices[j])
            if not maker.IsDone():
                raise ExchangeError(
                    f"member ({i}, {j}) cannot be made into an edge (zero length?)"
                )
            members.append(maker.Edge())
        compounds[name] = _compound(members)
    return compounds, _compound(vertices)


# ============================================================================================
# CAD writers (STEP, IGES, BREP)
# ============================================================================================
@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence Open CASCADE's console messages (statistics of transfer) for one call."""
    try:
        from OCP.Message import Message, Message_Gravity
    except ImportError:  # pragma: no cover
        yield
        return
    printers = _static(Message, "DefaultMessenger")().Printers()
    saved = []
    for i in range(1, printers.Length() + 1):
        printer = printers.Value(i)
        saved.append((printer, printer.GetTraceLevel()))
        printer.SetTraceLevel(Message_Gravity.Message_Fail)
    try:
        yield
    finally:
        for printer, level in saved:
            printer.SetTraceLevel(level)


def _cad_items(grid: Grid, surface: TrimmedSurface | None,
               fmt: str = "brep") -> list[tuple[str, Any]]:
    """(name, shape) in file order: role compounds, nodes, optional design surface.

    For STEP the ``members`` and ``nodes`` items are placeholders (a compound of one vertex
    each) whose representations :func:`_write_step` fills with the wireframe topology: Open
    CASCADE's translation of every member and node, thrown away there, took half the time of
    a STEP export (2.5 s of 5.6 s at 9,315 nodes).
    """
    if fmt == "step":
        xyz = np.asarray(grid.xyz, float)
        edges = np.asarray(grid.edges, np.int64).reshape(-1, 2)
        length = np.linalg.norm(xyz[edges[:, 1]] - xyz[edges[:, 0]], axis=1)
        short = np.flatnonzero(~(length > _EDGE_CONFUSION))
        if short.size:  # what BRepBuilderAPI_MakeEdge refuses (wireframe_shapes)
            i, j = (int(k) for k in edges[short[0]])
            raise ExchangeError(f"member ({i}, {j}) cannot be made into an edge (zero length?)")
        from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeVertex
        from OCP.gp import gp_Pnt

        # shaped as the real items (a compound of role compounds of edges, a compound of
        # vertices), so the file's representations are of the same types
        ends = [BRepBuilderAPI_MakeVertex(gp_Pnt(x, 0.0, 0.0)).Vertex() for x in (0, 1, 2)]
        pair = [BRepBuilderAPI_MakeEdge(a, b).Edge() for a, b in zip(ends, ends[1:], strict=False)]
        items = [("members", _compound([_compound(pair)])), ("nodes", _compound(ends))]
    else:
        compounds, nodes = wireframe_shapes(grid.xyz, grid.edges, grid.edge_roles)
        items = [*compounds.items(), ("nodes", nodes)]
    if surface is not None:
        items.append(("surface", trimmed_face(surface)))
    return items


def _xcaf_document(items: list[tuple[str, Any]]) -> Any:
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    document = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    shapes = _static(XCAFDoc_DocumentTool, "ShapeTool")(document.Main())
    with contextlib.suppress(Exception):  # OCCT >= 7.6: the document's own unit is the metre
        _static(XCAFDoc_DocumentTool, "SetLengthUnit")(document, 1.0)
    for name, shape in items:
        label = shapes.AddShape(shape, False)
        _static(TDataStd_Name, "Set")(label, TCollection_ExtendedString(name))
    return document


def _step_real_rows(values: np.ndarray) -> list[str]:
    """ISO 10303-21 reals of the finite ``values (k, c)``, each row as ``"x,y,z"`` text.

    The digits are the shortest that read back bit for bit (orjson's, as :func:`repr`'s),
    with the decimal point and upper-case exponent the format requires: ``2.0``, ``0.00001``,
    ``1.5E-7``, ``1.E+16``.
    """
    import orjson

    if values.shape[0] == 0:
        return []
    rows = orjson.dumps(np.ascontiguousarray(values, np.float64),
                        option=orjson.OPT_SERIALIZE_NUMPY).decode()[2:-2].split("],[")
    # exponents are rare (|x| < 1e-6 or >= 1e16): "1.5e-7" -> "1.5E-7", "1e+16" -> "1.E+16"
    return [_EXPONENT.sub(r"\1.E", row.replace("e", "E")) if "e" in row else row
            for row in rows]


#: a mantissa without a decimal point before its exponent (in upper-cased orjson text)
_EXPONENT = re.compile(r"(?<![\d.])(\d+)E")


def _step_ids(ids: np.ndarray) -> list[str]:
    """The decimal text of the integers ``ids (k,)``."""
    import orjson

    if ids.size == 0:
        return []
    return orjson.dumps(np.ascontiguousarray(ids, np.int64),
                        option=orjson.OPT_SERIALIZE_NUMPY).decode()[1:-1].split(",")


def _step_list(ids: np.ndarray) -> str:
    """``#a,#b,...`` of entity ids, eight to a line (readers need no line limit; people do)."""
    import orjson

    ids = np.ascontiguousarray(ids, np.int64).reshape(-1)
    if ids.size == 0:
        return ""
    whole = ids.size - ids.size % 8
    lines = []
    for part in (ids[:whole].reshape(-1, 8), ids[whole:].reshape(1, -1)):
        if part.size:  # "[[1,2],[3,4]]" -> "#1,#2,\n  #3,#4"
            text = orjson.dumps(part, option=orjson.OPT_SERIALIZE_NUMPY).decode()[2:-2]
            lines.append("#" + text.replace(",", ",#").replace("],#[", ",\n  #"))
    return ",\n  ".join(lines)


def _step_wireframe_text(grid: Grid, first: int, out: io.TextIOBase) -> tuple[int, np.ndarray]:
    """Write the grid's wireframe as ISO 10303-21 entities numbered from ``first`` to ``out``:
    one ``CARTESIAN_POINT`` and ``VERTEX_POINT`` per node, then per member (in role order:
    family a, family b, boundary, diagonal) a ``DIRECTION``, ``VECTOR``, ``LINE`` (through
    node i's point, towards node j), ``EDGE_CURVE`` (from node i's vertex to node j's) and a
    ``CONNECTED_EDGE_SET`` of that one edge, the edge and the set named by the role
    (:data:`gridkit.grid.EDGE_ROLE_LABELS`), and last one ``EDGE_BASED_WIREFRAME_MODEL``
    named ``members`` holding every set.

    One set per member rather than per role: Open CASCADE's reader makes each set a wire and
    heals a wire of unconnected edges by moving their ends and adding edges (a quad grid's
    family set came back with 7 members fewer and dozens of invented ones).

    The text is made from numbers turned to text a block at a time (:func:`_step_real_rows`,
    :func:`_step_ids`) and one format string per entity (Open CASCADE's STEP entities, one
    Python call each, took 0.25 ms per member, and its writer 0.08 ms). The
    ids: points ``first + k``, vertices ``first + n + k`` (node k of n), the five entities of
    the s-th member written ``first + 2 n + 5 s`` on, the model ``first + 2 n + 5 m`` (m
    members). Returns the model's id and the vertex ids ``(n,)``.
    """
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.int64).reshape(-1, 2)
    roles = np.asarray(grid.edge_roles).reshape(-1)
    n = xyz.shape[0]
    point = first + np.arange(n)
    vertex = point + n
    block = 100_000
    for start in range(0, n, block):
        ids = _step_ids(point[start:start + block])
        rows = _step_real_rows(xyz[start:start + block])
        out.write("".join([f"#{i} = CARTESIAN_POINT('',({r}));\n"
                           for i, r in zip(ids, rows, strict=True)]))
        out.write("".join([f"#{v} = VERTEX_POINT('',#{c});\n"
                           for v, c in zip(_step_ids(vertex[start:start + block]), ids,
                                           strict=True)]))
    order = np.concatenate([np.flatnonzero(roles == code)
                            for code in range(len(EDGE_ROLE_LABELS))]).astype(np.int64)
    direction = xyz[edges[:, 1]] - xyz[edges[:, 0]]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)  # zero length refused before
    base = first + 2 * n
    sets = base + 5 * np.arange(order.size) + 4
    labels = np.array(EDGE_ROLE_LABELS, object)
    for start in range(0, order.size, block):
        ks = order[start:start + block]
        e = base + 5 * np.arange(start, start + ks.size)
        i, j = edges[ks, 0], edges[ks, 1]
        columns = [_step_ids(e + k) for k in range(5)]
        out.write("".join([
            f"#{e0} = DIRECTION('',({d}));\n"
            f"#{e1} = VECTOR('',#{e0},1.);\n"
            f"#{e2} = LINE('',#{pi},#{e1});\n"
            f"#{e3} = EDGE_CURVE('{name}',#{vi},#{vj},#{e2},.T.);\n"
            f"#{e4} = CONNECTED_EDGE_SET('{name}',(#{e3}));\n"
            for e0, e1, e2, e3, e4, d, pi, vi, vj, name in zip(
                *columns, _step_real_rows(direction[ks]), _step_ids(point[i]),
                _step_ids(vertex[i]), _step_ids(vertex[j]), labels[roles[ks]].tolist(),
                strict=True)]))
    model = base + 5 * order.size
    out.write(f"#{model} = EDGE_BASED_WIREFRAME_MODEL('members',(\n  {_step_list(sets)}));\n")
    return model, vertex


def _step_representations(step_model: Any) -> dict[str, Any]:
    """Product name -> its shape representation, for every product of a STEP model."""
    from OCP.StepShape import StepShape_ShapeDefinitionRepresentation

    found: dict[str, Any] = {}
    for k in range(1, step_model.NbEntities() + 1):
        entity = step_model.Value(k)
        if isinstance(entity, StepShape_ShapeDefinitionRepresentation):
            definition = entity.Definition().PropertyDefinition().Definition()
            product = definition.ProductDefinition().Formation().OfProduct()
            found[product.Name().ToCString()] = entity.UsedRepresentation()
    return found


def _set_items(representation: Any, new_items: Sequence[Any]) -> None:
    """Replace a representation's geometric curve sets by ``new_items`` (its placement and
    any other items stay)."""
    from OCP.StepShape import StepShape_GeometricCurveSet

    try:
        from OCP.collections import HArray1_StepRepr_RepresentationItem as ItemArray
    except ImportError:  # OCP 7.x
        from OCP.StepRepr import StepRepr_HArray1OfRepresentationItem as ItemArray
    kept = [representation.ItemsValue(k) for k in range(1, representation.NbItems() + 1)]
    kept = [item for item in kept if not isinstance(item, StepShape_GeometricCurveSet)]
    items = ItemArray(1, len(kept) + len(new_items))
    for slot, item in enumerate([*kept, *new_items], start=1):
        items.SetValue(slot, item)
    representation.SetItems(items)


def _write_step(items: list[tuple[str, Any]], target: str, grid: Grid) -> None:
    """STEP AP214 with the members as topology (see the module notes).

    Open CASCADE's STEP writer turns free edges and vertices into geometry only
    (``GEOMETRIC_CURVE_SET`` s of trimmed lines and points: every member gets two vertices of
    its own when read back). So the XCAF document is transferred for its products, names,
    units and the design surface; the ``members`` and ``nodes`` representations get their
    curve sets replaced by one named marker point each, the model's entities are rebuilt
    from its roots (the replaced curve sets are dropped) and written; then
    :func:`_splice_wireframe` writes the wireframe into that text in place of the markers
    (:func:`_step_wireframe_text`): one edge-based wireframe model whose edges share one
    ``VERTEX_POINT`` per node, and the nodes' representation lists those same vertices.

    Open CASCADE's reader shares vertices within one wireframe model only (its vertex map is
    local to the model), hence one model for all roles, the roles named on the edges and edge
    sets, rather than a product per role as before. It does not
    translate a bare ``VERTEX_POINT`` item, so in OCP the ``nodes`` product reads as an empty
    compound: the nodes are there as the members' vertices.
    """
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Interface import Interface_ShareTool
    from OCP.STEPCAFControl import STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_Controller, STEPControl_StepModelType
    from OCP.StepGeom import StepGeom_CartesianPoint
    from OCP.TCollection import TCollection_HAsciiString

    document = _xcaf_document(items)
    _static(STEPControl_Controller, "Init")()  # registers the statics (once per process)
    with _quiet(), _statics(write__step__unit="M", xstep__cascade__unit="M"):
        writer = STEPCAFControl_Writer()
        writer.SetNameMode(True)
        if not writer.Transfer(document, STEPControl_StepModelType.STEPControl_AsIs):
            raise ExchangeError("Open CASCADE could not translate the grid to STEP")
        step_model = writer.ChangeWriter().Model()
        roots = Interface_ShareTool(step_model).RootEntities()
        kept_roots = []
        while roots.More():
            kept_roots.append(roots.Value())
            roots.Next()
        representations = _step_representations(step_model)
        if "members" not in representations or "nodes" not in representations:
            raise ExchangeError("Open CASCADE's STEP model lacks the members or nodes product")
        for name in ("members", "nodes"):  # a named point marks where the items go
            marker = StepGeom_CartesianPoint()
            marker.Init3D(TCollection_HAsciiString(_STEP_MARKER + name), 0.0, 0.0, 0.0)
            _set_items(representations[name], [marker])
        step_model.ClearEntities()
        for root in kept_roots:
            step_model.AddWithRefs(root)
        status = writer.Write(target)
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise ExchangeError(f"Open CASCADE could not write STEP ({status.name})")
    _splice_wireframe(Path(target), grid)


#: the name of the points that stand in the STEP text for the members' and nodes' items
_STEP_MARKER = "gridkit wireframe of the "


def _splice_wireframe(path: Path, grid: Grid) -> None:
    """Put the grid's wireframe (:func:`_step_wireframe_text`) into the STEP file Open
    CASCADE wrote at ``path``: the marker points go, their references in the two
    representations become the wireframe model (``members``) and the list of the vertices
    (``nodes``), and the new entities, numbered after the file's last, end the data section.
    """

    text = path.read_text()
    marker = {}
    for name in ("members", "nodes"):
        hit = re.search(rf"^#(\d+) = CARTESIAN_POINT\('{_STEP_MARKER}{name}',.*?;\n", text,
                        re.MULTILINE | re.DOTALL)
        if hit is None:
            raise ExchangeError(f"Open CASCADE's STEP text lacks the {name} representation")
        marker[name] = hit.group(1)
        text = text[:hit.start()] + text[hit.end():]
    first = max(int(k) for k in re.findall(r"^#(\d+) = ", text, re.MULTILINE)) + 1
    n, m = grid.n_nodes, grid.n_edges
    new = {marker["members"]: f"#{first + 2 * n + 5 * m}",             # the wireframe model
           marker["nodes"]: _step_list(first + n + np.arange(n))}      # the vertices
    text = re.sub(r"#(\d+)(?!\d)", lambda hit: new.get(hit.group(1), hit.group(0)), text)
    end = text.rindex("ENDSEC;")                                        # of the data section
    with path.open("w") as out:
        out.write(text[:end])
        _step_wireframe_text(grid, first, out)
        out.write(text[end:])


def _write_iges(items: list[tuple[str, Any]], target: str) -> None:
    """IGES 5.3 of the named items (see the module notes).

    The members keep no shared vertices: Open CASCADE's IGES writer writes a free edge as a
    line (110) and a vertex as a point (116) in both its modes; BRep mode
    (``write.iges.brep.mode = 1``) makes vertex and edge lists (502, 504) only for faces and
    shells (MSBO 186), which a wireframe has none of (checked on OCCT 8.0: the same 110/116
    entities, 2 m + n vertices read back).
    """
    from OCP.IGESCAFControl import IGESCAFControl_Writer
    from OCP.IGESControl import IGESControl_Controller
    from OCP.IGESData import IGESData_IGESWriter
    from OCP.IGESSelect import IGESSelect_WorkLibrary
    from OCP.XSControl import XSControl_WorkSession

    document = _xcaf_document(items)
    _static(IGESControl_Controller, "Init")()
    with _quiet():
        session = XSControl_WorkSession()
        session.SelectNorm("IGES")
        writer = IGESCAFControl_Writer(session, "M")  # global section: unit flag 6, metres
        writer.SetNameMode(True)
        if not writer.Transfer(document):
            raise ExchangeError("Open CASCADE could not translate the grid to IGES")
        # print the model ourselves: Open CASCADE's default float format keeps ~10 significant
        # digits (1e-10 relative); 15 digits round-trip doubles to ~1e-15
        printer = IGESData_IGESWriter(writer.Model())
        floats = printer.FloatWriter()
        floats.SetFormat("%.15E", True)
        floats.SetFormatForRange("%.15f", 0.1, 1000.0)
        printer.SendModel(_static(IGESSelect_WorkLibrary, "DefineProtocol")())
        stream = io.BytesIO()
        if not printer.Print(stream):
            raise ExchangeError("Open CASCADE could not write IGES")
    with open(target, "wb") as handle:
        handle.write(stream.getvalue())


def _write_brep(items: list[tuple[str, Any]], target: str) -> None:
    from OCP.BRepTools import BRepTools

    with _quiet():
        if not _static(BRepTools, "Write")(_compound([shape for _, shape in items]), target):
            raise ExchangeError("Open CASCADE could not write BREP")


# ============================================================================================
# the registry's reader and writers (gridkit.exchange.formats)
# ============================================================================================
def read_trimmed(path: Path, face: int | None = None) -> TrimmedSurface:
    """The STEP / IGES / BREP reader of the format registry: :func:`read_surface`."""
    return read_surface(path, face=face)


def _cad_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None, fmt: str,
              writer: Callable[[list[tuple[str, Any]], str], None]) -> Sequence[Job]:
    try:
        items = _cad_items(grid, surface, fmt)
    except GridkitError as err:
        raise ExchangeError(f"cannot write '{path}': {err}") from err
    except Exception as err:  # OCCT construction failures
        raise ExchangeError(f"cannot write '{path}': {type(err).__name__}: {err}") from err
    return [(path, lambda temporary: writer(items, temporary))]


def step_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.step`` writer (AP214 with topology, see the module notes)."""
    return _cad_jobs(grid, path, surface, "step",
                     lambda items, temporary: _write_step(items, temporary, grid))


def iges_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.iges`` writer (no shared vertices, see the module notes)."""
    return _cad_jobs(grid, path, surface, "iges", _write_iges)


def brep_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.brep`` writer (one compound, see the module notes)."""
    return _cad_jobs(grid, path, surface, "brep", _write_brep)
