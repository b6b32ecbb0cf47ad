"""Real-CAD-like test faces built with OCP (issue 13, item 5), and an OCP-only checker.

Each builder returns a ``TopoDS_Face`` (or shape) in metres; :func:`write_face` writes it as
STEP, IGES or BREP (optionally stating millimetres or inches in the file). The checker
:func:`ocp_face_check` judges grid nodes against the *face itself* with OCP only (no gridkit
code): distance to the face's surface, and the uv classification of the projected point
against the face's wires (``BRepClass_FaceClassifier``).

The faces are the kinds of the issue's 15 files: a plain Bezier face, an unclamped B-spline,
periodic and closed surfaces (a band across the seam, a torus patch), faces with poles (a
sphere cap, a cone to its apex), faces with several holes in millimetres and inches, a very
uneven parametrisation, an offset surface, a rational surface, and a face whose trimming
wire is open in uv (to be refused).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gridkit.exchange.occ import _arr1_double, _arr1_int, _arr2_double, _arr2_pnt


def _static(owner, name):
    return getattr(owner, name + "_s", None) or getattr(owner, name)


def _net(nu, nv, size_u, size_v, height, phase=0.0):
    """A wavy control net ``(nu, nv, 3)`` over ``size_u x size_v`` metres."""
    i, j = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    z = height * (np.sin(math.pi * i + phase) * np.sin(math.pi * j) + 0.2 * np.cos(3 * i + j))
    return np.stack([size_u * i, size_v * j, z], axis=-1)


def _face_on(surface, outer=None, holes=(), tol=1e-7):
    """A face on ``surface``: its natural bounds (``outer=None``) or a polygon / circle in uv,
    with circular holes ``(u, v, r)`` given in uv."""
    from OCP.BRepBuilderAPI import (
        BRepBuilderAPI_MakeEdge,
        BRepBuilderAPI_MakeFace,
        BRepBuilderAPI_MakeWire,
    )
    from OCP.BRepLib import BRepLib
    from OCP.GC import GC_MakeSegment2d
    from OCP.Geom2d import Geom2d_Circle
    from OCP.gp import gp_Ax2d, gp_Dir2d, gp_Pnt2d
    from OCP.ShapeFix import ShapeFix_Face
    from OCP.TopoDS import TopoDS

    if outer is None:
        maker = BRepBuilderAPI_MakeFace(surface, tol)
    else:
        wire = BRepBuilderAPI_MakeWire()
        pts = [gp_Pnt2d(float(u), float(v)) for u, v in outer]
        for a, b in zip(pts, pts[1:] + pts[:1], strict=True):
            wire.Add(BRepBuilderAPI_MakeEdge(GC_MakeSegment2d(a, b).Value(), surface).Edge())
        maker = BRepBuilderAPI_MakeFace(surface, wire.Wire(), True)
    for u, v, r in holes:
        circle = Geom2d_Circle(gp_Ax2d(gp_Pnt2d(u, v), gp_Dir2d(1, 0)), r)
        hole = BRepBuilderAPI_MakeWire(BRepBuilderAPI_MakeEdge(circle, surface).Edge()).Wire()
        maker.Add(_static(TopoDS, "Wire")(hole.Reversed()))
    face = maker.Face()
    _static(BRepLib, "BuildCurves3d")(face)
    fixer = ShapeFix_Face(face)
    fixer.Perform()
    return fixer.Face()


def _bspline(points, knots_u, mults_u, knots_v, mults_v, pu, pv, weights=None):
    from OCP.Geom import Geom_BSplineSurface

    args = [_arr2_pnt(points)]
    if weights is not None:
        args.append(_arr2_double(np.asarray(weights, float)))
    return Geom_BSplineSurface(*args, _arr1_double(knots_u), _arr1_double(knots_v),
                               _arr1_int(mults_u), _arr1_int(mults_v), pu, pv)


# ============================================================================ the faces
def bezier_face():
    """A plain bicubic Bezier dome (Geom_BezierSurface), 12 m x 9 m, one round hole."""
    from OCP.Geom import Geom_BezierSurface

    surface = Geom_BezierSurface(_arr2_pnt(_net(4, 4, 12.0, 9.0, 2.5)))
    return _face_on(surface, holes=[(0.55, 0.5, 0.12)])


def unclamped_face():
    """A bicubic B-spline with uniform (unclamped) knots, 8 x 7 poles, 14 m x 11 m."""
    nu, nv = 8, 7
    surface = _bspline(_net(nu, nv, 14.0, 11.0, 2.0, phase=0.3),
                       list(range(nu + 4)), [1] * (nu + 4), list(range(nv + 4)), [1] * (nv + 4),
                       3, 3)
    (u0, u1, v0, v1) = surface.Bounds()
    return _face_on(surface, holes=[(0.5 * (u0 + u1), 0.5 * (v0 + v1), 0.5)])


def _profile_curve(points):
    from OCP.collections import Array1_gp_Pnt
    from OCP.Geom import Geom_BSplineCurve
    from OCP.gp import gp_Pnt

    poles = Array1_gp_Pnt(1, len(points))
    for k, (x, z) in enumerate(points):
        poles.SetValue(k + 1, gp_Pnt(float(x), 0.0, float(z)))
    n = len(points)
    return Geom_BSplineCurve(poles, _arr1_double([0.0, 1.0]), _arr1_int([n, n]), n - 1)


def cylinder_seam_face():
    """A cylinder of radius 6 m, 8 m high, trimmed to u in [-1.1, 1.1] rad: across the seam."""
    from OCP.Geom import Geom_CylindricalSurface
    from OCP.gp import gp_Ax3

    surface = Geom_CylindricalSurface(gp_Ax3(), 6.0)
    return _face_on(surface, outer=[(-1.1, 0.0), (1.1, 0.0), (1.1, 8.0), (-1.1, 8.0)],
                    holes=[(0.0, 4.0, 0.25)])


def periodic_bspline_face(half_turn: float = 1.0):
    """A periodic B-spline surface of revolution (a barrel, u of period 2 pi), trimmed across
    its u seam to u in [-half_turn, half_turn]."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_NurbsConvert
    from OCP.Geom import Geom_SurfaceOfRevolution
    from OCP.gp import gp_Ax1, gp_Dir, gp_Pnt
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    profile = _profile_curve([(5.0, 0.0), (6.5, 2.0), (6.0, 4.0), (5.0, 6.0)])
    revol = Geom_SurfaceOfRevolution(profile, gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)))
    face = BRepBuilderAPI_MakeFace(revol, 1e-7).Face()
    converted = BRepBuilderAPI_NurbsConvert(face, True).Shape()
    explorer = TopExp_Explorer(converted, TopAbs_FACE)
    surface = _static(BRep_Tool, "Surface")(_static(TopoDS, "Face")(explorer.Current())).Copy()
    surface.SetUPeriodic()
    assert surface.IsUPeriodic()
    h = half_turn
    return _face_on(surface, outer=[(-h, 0.05), (h, 0.05), (h, 0.95), (-h, 0.95)])


def closed_band_face():
    """A whole barrel (surface of revolution, 360 deg): closed across its u seam, the seam
    edge twice in the outer wire."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_SurfaceOfRevolution
    from OCP.gp import gp_Ax1, gp_Dir, gp_Pnt

    profile = _profile_curve([(5.0, 0.0), (6.5, 2.0), (6.0, 4.0), (5.0, 6.0)])
    revol = Geom_SurfaceOfRevolution(profile, gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)))
    return BRepBuilderAPI_MakeFace(revol, 0.0, 2 * math.pi, 0.0, 1.0, 1e-7).Face()


def torus_patch_face():
    """A torus (R = 10 m, r = 4 m) patch across both seams: u in [-0.7, 0.7], v in [-1, 1]."""
    from OCP.Geom import Geom_ToroidalSurface
    from OCP.gp import gp_Ax3

    surface = Geom_ToroidalSurface(gp_Ax3(), 10.0, 4.0)
    return _face_on(surface, outer=[(-0.7, -1.0), (0.7, -1.0), (0.7, 1.0), (-0.7, 1.0)])


def sphere_cap_face():
    """A quarter of a sphere cap (R = 8 m) from latitude 0.35 rad to the pole: a degenerate
    edge at the pole."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_SphericalSurface
    from OCP.gp import gp_Ax3

    surface = Geom_SphericalSurface(gp_Ax3(), 8.0)
    return BRepBuilderAPI_MakeFace(surface, 0.0, math.pi / 2, 0.35, math.pi / 2, 1e-7).Face()


def cone_apex_face():
    """A cone (half angle 30 deg) from its apex to 7 m along the slant, u in [0, 2] rad."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_ConicalSurface
    from OCP.gp import gp_Ax3

    surface = Geom_ConicalSurface(gp_Ax3(), math.radians(30), 0.0)  # apex at v = 0
    return BRepBuilderAPI_MakeFace(surface, 0.0, 2.0, 0.0, 7.0, 1e-7).Face()


def holed_face(count: int, size: float = 16.0):
    """A bicubic B-spline, ``size`` m square, an interior knot, with ``count`` round holes."""
    nu, nv = 6, 5
    surface = _bspline(_net(nu, nv, size, 0.8 * size, 0.15 * size, phase=0.2),
                       [0.0, 0.3, 0.6, 1.0], [4, 1, 1, 4], [0.0, 0.5, 1.0], [4, 1, 4], 3, 3)
    rng = np.random.default_rng(count)
    holes: list[tuple[float, float, float]] = []
    while len(holes) < count:
        u, v = rng.uniform(0.2, 0.8, 2)
        r = rng.uniform(0.035, 0.06)
        if all(math.hypot(u - a, v - b) > r + c + 0.08 for a, b, c in holes):
            holes.append((float(u), float(v), float(r)))
    outer = [(0.05, 0.05), (0.95, 0.08), (0.9, 0.95), (0.45, 0.85), (0.08, 0.92)]
    return _face_on(surface, outer=outer, holes=holes)


def uneven_face():
    """A B-spline over 20 m x 15 m whose v-span [-1, 0] of [-520, 239] carries a third of its
    size (knots -520, -1, 0, 239), one hole inside the short span."""
    nu, nv = 5, 10  # v: three Bezier pieces of 5 m each, joined C0 at v = -1 and v = 0
    points = _net(nu, nv, 20.0, 15.0, 2.0)
    surface = _bspline(points, [0.0, 1.0, 2.0], [4, 1, 4], [-520.0, -1.0, 0.0, 239.0],
                       [4, 3, 3, 4], 3, 3)
    return _face_on(surface, holes=[(1.0, -0.5, 0.15)])


def offset_face():
    """An offset (0.4 m) of a wavy B-spline, with one hole."""
    from OCP.Geom import Geom_OffsetSurface

    base = _bspline(_net(5, 5, 12.0, 10.0, 2.0), [0.0, 1.0], [5, 5], [0.0, 1.0], [5, 5], 4, 4)
    return _face_on(Geom_OffsetSurface(base, 0.4), holes=[(0.4, 0.55, 0.09)])


def rational_face():
    """A rational biquadratic B-spline (weights 0.6-1.8), 15 m x 12 m, two holes."""
    nu, nv = 6, 5
    points = _net(nu, nv, 15.0, 12.0, 3.0, phase=0.5)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    weights = 1.2 + 0.6 * np.sin(1.7 * i + 0.9 * j)
    surface = _bspline(points, [0.0, 1.0, 2.0, 3.0, 4.0], [3, 1, 1, 1, 3],
                       [0.0, 1.0, 2.0, 3.0], [3, 1, 1, 3], 2, 2, weights)
    return _face_on(surface, holes=[(1.2, 1.0, 0.25), (2.8, 2.0, 0.3)])


def extrusion_face():
    """A surface of linear extrusion of a wavy profile (a corrugated vault), 18 m long."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_SurfaceOfLinearExtrusion
    from OCP.gp import gp_Dir

    profile = _profile_curve([(0.0, 0.0), (3.0, 4.0), (7.0, 5.0), (11.0, 3.0), (14.0, 0.0)])
    surface = Geom_SurfaceOfLinearExtrusion(profile, gp_Dir(0, 1, 0))
    return BRepBuilderAPI_MakeFace(surface, 0.0, 1.0, 0.0, 18.0, 1e-7).Face()


def open_wire_face():
    """The holed face of :func:`holed_face` with one hole's pcurve moved 0.02 in uv off its
    edge: closed in 3D, open in uv (to be refused)."""
    from OCP.BRep import BRep_Builder, BRep_Tool
    from OCP.BRepTools import BRepTools
    from OCP.gp import gp_Pnt2d
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    face = holed_face(1)
    outer = _static(BRepTools, "OuterWire")(face)
    explorer = TopExp_Explorer(outer, TopAbs_EDGE)
    edge = _static(TopoDS, "Edge")(explorer.Current())
    curve = _static(BRep_Tool, "CurveOnSurface")(edge, face, 0.0, 0.0)
    first, last = _static(BRep_Tool, "Range")(edge, face)
    moved = curve.Translated(gp_Pnt2d(0, 0), gp_Pnt2d(0.0, 0.02))
    BRep_Builder().UpdateEdge(edge, moved, face, 1e-7)
    BRep_Builder().Range(edge, face, first, last)
    return face


#: name -> (builder, file name, unit stated in the file)
FACES = {
    "bezier": (bezier_face, "bezier.brep", "M"),
    "unclamped": (unclamped_face, "unclamped.brep", "M"),
    "cylinder_seam": (cylinder_seam_face, "cylinder_seam.step", "M"),
    "periodic_bspline": (periodic_bspline_face, "periodic.brep", "M"),
    "periodic_wide": (lambda: periodic_bspline_face(2.8), "periodic_wide.step", "M"),
    "torus_patch": (torus_patch_face, "torus.step", "M"),
    "sphere_pole": (sphere_cap_face, "sphere_cap.step", "M"),
    "cone_apex": (cone_apex_face, "cone.iges", "M"),
    "holes4_mm": (lambda: holed_face(4), "holes4_mm.step", "MM"),
    "holes3_inch": (lambda: holed_face(3), "holes3_inch.step", "INCH"),
    "holes7_iges_mm": (lambda: holed_face(7, 24.0), "holes7_mm.iges", "MM"),
    "uneven": (uneven_face, "uneven.step", "M"),
    "offset": (offset_face, "offset.brep", "M"),
    "rational": (rational_face, "rational.step", "M"),
    "extrusion": (extrusion_face, "extrusion.iges", "M"),
    "open_wire": (open_wire_face, "open_wire.brep", "M"),
    "closed_band": (closed_band_face, "closed_band.step", "M"),
}


def write_face(shape, path: Path, file_unit: str = "M") -> None:
    """Write ``shape`` (metres) with OCP's own writers, the file stating ``file_unit``."""
    from test_exchange import write_with_ocp

    write_with_ocp(shape, path, file_unit)


def ocp_face_check(face, xyz: np.ndarray, tol: float = 1e-6) -> tuple[float, int, float]:
    """(largest distance (m) of the points to the face's surface, number of points the face
    classifies OUT of its wires, the largest distance (m) of those to the trimmed face, by
    ``BRepExtrema_DistShapeShape``: how far outside they are), with OCP only.

    Each point is projected by ``GeomAPI_ProjectPointOnSurf`` (a global search on a uniform
    parameter sample); where that misses (a very uneven parametrisation defeats its sample),
    ``ShapeAnalysis_Surface.NextValueOfUV`` continues from the projection of the nearest point
    already on the surface, for a few rounds.
    """
    from OCP.BRep import BRep_Tool
    from OCP.BRepClass import BRepClass_FaceClassifier
    from OCP.BRepTools import BRepTools
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt, gp_Pnt2d
    from OCP.ShapeAnalysis import ShapeAnalysis_Surface
    from OCP.TopAbs import TopAbs_OUT

    surface = _static(BRep_Tool, "Surface")(face)
    u_min, _, v_min, _ = _static(BRepTools, "UVBounds")(face)
    periods = (surface.UPeriod() if surface.IsUPeriodic() else 0.0,
               surface.VPeriod() if surface.IsVPeriodic() else 0.0)
    analysis = ShapeAnalysis_Surface(surface)
    points = [gp_Pnt(*map(float, p)) for p in xyz]
    uv = np.full((len(points), 2), np.nan)
    distance = np.full(len(points), np.inf)
    for k, p in enumerate(points):
        projector = GeomAPI_ProjectPointOnSurf(p, surface)
        if projector.NbPoints():
            distance[k] = projector.LowerDistance()
            uv[k] = projector.LowerDistanceParameters()
    for _ in range(6):
        good, bad = np.flatnonzero(distance <= tol), np.flatnonzero(distance > tol)
        if bad.size == 0 or good.size == 0:
            break
        for k in bad:
            seed = good[np.argmin(np.linalg.norm(xyz[good] - xyz[k], axis=1))]
            found = analysis.NextValueOfUV(gp_Pnt2d(*uv[seed]), points[k], 1e-10)
            near = surface.Value(found.X(), found.Y()).Distance(points[k])
            if near < distance[k]:
                distance[k], uv[k] = near, (found.X(), found.Y())
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape

    outside, depth = 0, 0.0
    for (u, v), p in zip(uv, points, strict=True):
        if not np.isfinite(u):
            return float(distance.max()), len(points), math.inf
        if periods[0]:  # the face's own period of a closed direction
            u = u_min + (u - u_min + 1e-9) % periods[0] - 1e-9
        if periods[1]:
            v = v_min + (v - v_min + 1e-9) % periods[1] - 1e-9
        if BRepClass_FaceClassifier(face, gp_Pnt2d(u, v), 1e-5).State() == TopAbs_OUT:
            outside += 1
            vertex = BRepBuilderAPI_MakeVertex(p).Vertex()
            depth = max(depth, float(BRepExtrema_DistShapeShape(vertex, face).Value()))
    return float(distance.max()), outside, depth


def first_face(shape):
    """The first face of a shape read back with OCP."""
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    if shape.ShapeType() == TopAbs_FACE:
        return _static(TopoDS, "Face")(shape)
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    return _static(TopoDS, "Face")(explorer.Current())
