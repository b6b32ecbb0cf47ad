"""Rhino .3dm in and out (issue 15): trimmed faces read exactly or pulled back from their edges,
unit conversion, the choice of a face, bad files, and grids written as .3dm.

Oracles: rhino3dm itself (its own encoding of the Breps it builds, its evaluation of surfaces
and edges, its reading of the files gridkit writes) and the independent NURBS evaluation and grid
invariants of ``test_independent`` (scipy's B-spline basis, shapely loops).
"""

from __future__ import annotations

import base64
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely
import tomllib

rhino3dm = pytest.importorskip("rhino3dm")

from test_independent import (  # noqa: E402
    Surface,
    case_text,
    check_faces_and_members,
    check_grid,
    loop_points,
    wave_surface,
)

from gridkit import exchange  # noqa: E402
from gridkit.cases import builtin_surface, case_from_dict  # noqa: E402
from gridkit.errors import ExchangeError  # noqa: E402
from gridkit.exchange import _fit, rhino  # noqa: E402
from gridkit.exchange import _opennurbs as on  # noqa: E402
from gridkit.generation import generate  # noqa: E402
from gridkit.grid import Grid  # noqa: E402
from gridkit.nurbs import NurbsCurve, NurbsSurface, closest_points_on_surface_curve  # noqa: E402
from gridkit.trim import TrimmedSurface  # noqa: E402

GRIDKIT = Path(sys.executable).parent / "gridkit"


# ------------------------------------------------------------------ faces of our own
def wave_loops() -> dict:
    """The wave case's loops of test_independent (a cubic outline; circle, rational-ellipse
    and polygon holes) as case-file tables."""
    from test_independent import cubic_loop, ellipse_loop

    outer = cubic_loop([[0.5, 2.2], [5.0, 2.1], [9.5, 2.2], [9.7, 4.8], [6.0, 4.9], [5.0, 3.6],
                        [4.0, 4.9], [0.3, 4.8]])
    holes = [{"circle": {"center": [2.2, 3.5], "radius": 0.35}},
             ellipse_loop((7.7, 3.4), 0.6, 0.25),
             {"polyline": [[4.6, 2.6], [5.4, 2.6], [5.3, 3.0], [4.7, 3.0]]}]
    return {"outer": outer, "holes": holes}


WAVE_GUIDES = [{"polyline": [[0.0, 3.5], [3.0, 3.4], [10.0, 3.6]]},
               {"polyline": [[5.0, 2.0], [5.2, 5.0]]}]


def wave_trimmed(scale: float = 1.0) -> TrimmedSurface:
    """The wave face (a 7 x 4 non-uniform degree 3 x 2 surface, 60 m x 24 m) with its three
    holes, coordinates multiplied by ``scale`` (1000: millimetres)."""
    spec = wave_surface()
    spec["control_points"] = (np.asarray(spec["control_points"]) * scale).tolist()
    case = case_from_dict({"name": "wave", "surface": spec, "boundary": wave_loops(),
                           "guides": WAVE_GUIDES, "grid": {"rod_length": 2.0}})
    return case.trimmed


def rational_trimmed() -> TrimmedSurface:
    """A rational biquadratic saddle with non-unit weights, a rational circle outline and a
    polygon hole (not the domain's parameters in metres: uv in [-1, 2] x [0, 4])."""
    z = [[6, 0, -6], [0, 0, 0], [-6, 0, 6.0]]
    surface = NurbsSurface(2, 2, [-1, -1, -1, 2, 2, 2], [0, 0, 0, 4, 4, 4],
                           [[[15.0 * i, 15.0 * j, z[i][j] + 5] for j in range(3)]
                            for i in range(3)],
                           [[1, 0.8, 1], [1.5, 2.0, 1.2], [1, 0.7, 1.0]])
    return TrimmedSurface.from_uv(surface, NurbsCurve.circle([0.5, 2.0], 1.4),
                                  holes=[np.array([[0.0, 1.5], [0.4, 1.2], [0.5, 1.9],
                                                   [0.2, 2.3]])])


def scaled(trimmed: TrimmedSurface, factor: float) -> TrimmedSurface:
    s = trimmed.surface
    surface = NurbsSurface(s.degree_u, s.degree_v, s.knots_u, s.knots_v,
                           np.asarray(s.control_points) * factor, s.weights)
    return TrimmedSurface(surface, trimmed.outer, trimmed.holes)


def loop_gaps(a: TrimmedSurface, b: TrimmedSurface, count: int = 3000) -> list[float]:
    """For each loop k, the largest distance (m) of loop k of ``a`` on its surface from loop k
    of ``b`` on its surface."""
    out = []
    for la, lb in zip(a.loops, b.loops, strict=True):
        points = a.surface.evaluate(la.evaluate(np.linspace(*la.domain, count)))
        _, _, distance = closest_points_on_surface_curve(b.surface, lb, points)
        out.append(float(distance.max()))
    return out


def write_model(path: Path, objects: list[tuple], units: str = "Meters") -> Path:
    """A .3dm written by rhino3dm: ``objects`` are (geometry, layer, name) triples."""
    model = rhino3dm.File3dm()
    model.Settings.ModelUnitSystem = getattr(rhino3dm.UnitSystem, units)
    layers: dict[str, int] = {}
    for geometry, layer, name in objects:
        if layer not in layers:
            layers[layer] = model.Layers.AddLayer(layer, (0, 0, 0, 255))
        attributes = rhino3dm.ObjectAttributes()
        attributes.LayerIndex = layers[layer]
        attributes.Name = name
        model.Objects.Add(geometry, attributes)
    assert model.Write(str(path), 7)
    return path


def distance_to_curve(points: np.ndarray, position, t0: float, t1: float, samples: int,
                      steps: int) -> np.ndarray:
    """Distance (m) of ``points (k, 3)`` from the curve ``position(t (n,)) -> (n, 3)`` on
    ``[t0, t1]``: the nearest of ``samples`` samples, then ``steps`` golden-section steps
    between its neighbours."""
    from scipy.spatial import cKDTree

    t = np.linspace(t0, t1, samples)
    nearest = cKDTree(position(t)).query(points)[1]
    lo, hi = t[np.maximum(nearest - 1, 0)], t[np.minimum(nearest + 1, t.size - 1)]

    def gap(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(position(x) - points, axis=1)

    ratio = (np.sqrt(5) - 1) / 2
    for _ in range(steps):
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        left = gap(a) < gap(b)
        hi, lo = np.where(left, b, hi), np.where(left, lo, a)
    return gap(0.5 * (lo + hi))


def distance_to_loop(points: np.ndarray, loop: NurbsCurve, own: Surface) -> np.ndarray:
    """Distance (m) of ``points (k, 3)`` from the loop on the surface ``own`` evaluates: the
    nearest of 200 001 samples, then a golden-section search between its neighbours."""
    return distance_to_curve(points, lambda t: own(loop.evaluate(t)), *loop.domain, 200_001,
                             60)


def rhino_points(curve, t: np.ndarray) -> np.ndarray:
    return np.array([[p.X, p.Y, p.Z] for p in (curve.PointAt(float(x)) for x in t)])


# ------------------------------------------------------------------ the Brep bytes
def _rhino_breps() -> dict:
    circle = rhino3dm.NurbsCurve.CreateFromCircle(rhino3dm.Circle(rhino3dm.Point3d(0, 0, 0), 5))
    # an inner profile is given in the profile plane's frame (the outer circle's centre at
    # (0, 5)): this hole is concentric, of radius 1
    hole = rhino3dm.NurbsCurve.CreateFromCircle(rhino3dm.Circle(rhino3dm.Point3d(0, 5, 0), 1))
    extrusion = rhino3dm.Extrusion.Create(circle, 3.0, True)
    assert extrusion.AddInnerProfile(hole)
    net = rhino3dm.NurbsSurface.Create(3, False, 4, 4, 4, 4)
    for i in range(4):
        for j in range(4):
            net.Points[i, j] = rhino3dm.Point4d(i, j, 0.1 * i * j, 1)
    for k, value in enumerate([0, 0, 0, 1, 1, 1]):
        net.KnotsU[k] = value
        net.KnotsV[k] = value
    return {"surface": rhino3dm.Brep.CreateFromSurface(net),
            "trimmed plane": rhino3dm.Brep.CreateTrimmedPlane(rhino3dm.Plane.WorldXY(), circle),
            "extrusion with a hole": extrusion.ToBrep(False),
            "sphere": rhino3dm.Brep.CreateFromSphere(rhino3dm.Sphere(rhino3dm.Point3d(0, 0, 0),
                                                                     3)),
            "cylinder": rhino3dm.Brep.CreateFromCylinder(rhino3dm.Cylinder(rhino3dm.Circle(
                rhino3dm.Point3d(0, 0, 0), 2.0), 4.0), True, True),
            "box": rhino3dm.Brep.CreateFromBoundingBox(rhino3dm.BoundingBox(0, 0, 0, 1, 2, 3))}


@pytest.mark.parametrize("name", list(_rhino_breps()))
def test_brep_bytes_are_read_and_written_exactly_as_opennurbs_does(name):
    """Every part of rhino3dm's own Breps read and written again gives rhino3dm's bytes."""
    brep = _rhino_breps()[name]
    encoded = brep.Encode()
    parts = on.read_brep(encoded)
    assert len(parts.faces) == len(brep.Faces) and len(parts.edges) == len(brep.Edges)
    assert on.brep_data(parts, encoded)["data"] == encoded["data"]
    # NURBS parts rewritten from their numbers give the same bytes too
    rebuilt = [tuple(on.nurbs_of(c) or c for c in group)
               for group in (parts.curves_2d, parts.curves_3d, parts.surfaces)]
    again = on.BrepData(*rebuilt, parts.vertices, parts.edges, parts.trims, parts.loops,
                        parts.faces, parts.tail)
    assert on.brep_data(again, encoded)["data"] == encoded["data"]


def test_brep_bytes_that_are_not_a_brep_are_refused():
    point = rhino3dm.Point(rhino3dm.Point3d(1, 2, 3)).Encode()
    with pytest.raises(ExchangeError, match="not an ON_Brep"):
        on.read_brep(point)
    encoded = _rhino_breps()["sphere"].Encode()
    data = base64.b64decode(encoded["data"])
    cut = dict(encoded, data=base64.b64encode(data[: len(data) // 2]).decode())
    with pytest.raises(ExchangeError, match="longer than its data|end early|cut short"):
        on.read_brep(cut)


# ------------------------------------------------------------------ curves between uv and 3D
def test_clamping_keeps_periodic_curves_and_surfaces_exactly():
    points = [rhino3dm.Point3d(3 * np.cos(a), 2 * np.sin(a), 0.1 * a)
              for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    periodic = rhino3dm.NurbsCurve.Create(True, 3, points)
    assert periodic.IsPeriodic
    curve = rhino._curve(rhino._encoded_nurbs(periodic))
    t = np.linspace(periodic.Domain.T0, periodic.Domain.T1, 101)
    assert curve.domain == (periodic.Domain.T0, periodic.Domain.T1)
    np.testing.assert_allclose(curve.evaluate(t), rhino_points(periodic, t), atol=1e-12)
    # a surface unclamped in both directions (uniform knots), rational
    net = rhino3dm.NurbsSurface.Create(3, True, 3, 4, 5, 6)
    rng = np.random.default_rng(3)
    for i in range(5):
        for j in range(6):
            w = rng.uniform(0.6, 1.6)
            x, y, z = i, j, rng.uniform(-1, 1)
            net.Points[i, j] = rhino3dm.Point4d(x * w, y * w, z * w, w)
    for k in range(6):
        net.KnotsU[k] = k - 2.0
    for k in range(8):
        net.KnotsV[k] = 0.5 * k
    assert net.IsValid and not net.KnotsU.IsClampedStart
    surface = rhino._surface(rhino._encoded_nurbs(net), 1.0)
    (u0, u1), (v0, v1) = surface.domain
    assert (u0, u1, v0, v1) == (net.Domain(0).T0, net.Domain(0).T1, net.Domain(1).T0,
                                net.Domain(1).T1)
    uv = np.column_stack([rng.uniform(u0, u1, 60), rng.uniform(v0, v1, 60)])
    theirs = np.array([[p.X, p.Y, p.Z] for p in (net.PointAt(u, v) for u, v in uv)])
    np.testing.assert_allclose(surface.evaluate(uv), theirs, atol=1e-12)


@pytest.mark.parametrize("loop", [0, 1, 2, 3], ids=["cubic", "circle", "ellipse", "polygon"])
def test_edges_and_pulled_back_loops_are_within_their_tolerance(loop):
    trimmed = wave_trimmed()
    surface, curve = trimmed.surface, trimmed.loops[loop]
    edge, error = _fit.surface_curve_3d(surface, curve, 1e-10)
    t = np.linspace(*curve.domain, 20001)
    exact = surface.evaluate(curve.evaluate(t))
    gap = np.linalg.norm(edge.evaluate(t) - exact, axis=1).max()
    assert error <= 1e-10 and gap < 2e-10
    # corners of the polygon stay corners: the edge passes through them exactly
    if curve.degree == 1:
        corners = np.unique(curve.knots)
        np.testing.assert_allclose(edge.evaluate(corners), surface.evaluate(
            curve.evaluate(corners)), atol=1e-12)
    uv, error = _fit.pull_back(surface, edge, 1e-10)
    assert error <= 1e-10
    assert np.linalg.norm(surface.evaluate(uv.evaluate(t)) - exact, axis=1).max() < 5e-10
    # an edge off the surface by 1e-5 m along the normal pulls back onto it
    shifted = NurbsCurve(edge.degree, edge.knots, np.asarray(edge.control_points)
                         + 1e-5 * surface.normals(uv.evaluate(_greville(edge))))
    back, _ = _fit.pull_back(surface, shifted, 1e-10)
    assert np.abs(back.evaluate(t) - uv.evaluate(t)).max() < 1e-6


def _greville(curve: NurbsCurve) -> np.ndarray:
    knots, p = np.asarray(curve.knots), curve.degree
    return np.array([knots[i + 1:i + p + 1].mean() for i in range(curve.count)])


# ------------------------------------------------------------------ trimmed faces in and out
def test_a_trimmed_face_with_holes_round_trips_exactly_and_carries_a_valid_grid(tmp_path,
                                                                              monkeypatch):
    trimmed = wave_trimmed()
    path = tmp_path / "wave.3dm"
    write_model(path, [(rhino.brep_of(trimmed), "roof", "wave")])
    # rhino3dm's view of the file: one valid face, outer and three inner loops, whose edges
    # lie on the loops (rhino3dm's evaluation against test_independent's)
    model = rhino3dm.File3dm.Read(str(path))
    brep = model.Objects[0].Geometry
    assert brep.IsValid and len(brep.Faces) == 1 and len(brep.Edges) == 4
    kinds = [brep.Faces[0].Loops[k].LoopType.name for k in range(len(brep.Faces[0].Loops))]
    assert kinds == ["Outer", "Inner", "Inner", "Inner"]
    own = Surface(wave_surface())
    for k, loop in enumerate(trimmed.loops):
        edge = brep.Edges[k]
        points = rhino_points(edge, np.linspace(edge.Domain.T0, edge.Domain.T1, 400))
        # rhino3dm evaluates long NURBS to ~3e-12 of their size (gridkit's to 1e-18 here)
        assert distance_to_loop(points, loop, own).max() < 1e-9
    uv = np.array([[0.3 + 0.19 * i, 2.05 + 0.058 * i] for i in range(50)])
    face_points = np.array([[p.X, p.Y, p.Z] for p in
                            (brep.Faces[0].PointAt(u, v) for u, v in uv)])
    np.testing.assert_allclose(face_points, own(uv), atol=1e-12)
    # read back: the same surface and the same loops, exactly (the 2D trims)
    back = exchange.read_surface(path)
    assert back.surface == trimmed.surface
    assert back.loops == trimmed.loops
    # the trims mapped into the NURBS form's parameters (what a surface whose NURBS form has
    # other parameters takes; here the map is the identity), and the 3D edges pulled back
    # (what a trim whose 2D curve cannot be decoded takes): within 1e-9 m
    with monkeypatch.context() as patch:
        patch.setattr(rhino, "_nurbs_form_keeps_parameters", lambda surface: False)
        mapped = exchange.read_surface(path)

    def undecodable(*args):
        raise ExchangeError("rhino3dm cannot decode a trim's 2D curve")

    with monkeypatch.context() as patch:
        patch.setattr(rhino, "_trim_curve", undecodable)
        pulled = exchange.read_surface(path)
    for other in (mapped, pulled):
        assert other.surface == trimmed.surface
        assert max(loop_gaps(other, trimmed)) < 1e-9
        assert max(loop_gaps(trimmed, other)) < 1e-9
        assert all(loop.degree == 3 for loop in other.loops)  # fitted, not the trims
    # a grid on the face read back passes every invariant of test_independent
    text = case_text("wave", wave_surface(), wave_loops()["outer"], wave_loops()["holes"],
                     WAVE_GUIDES, 2.0)
    for face in (back, mapped, pulled):
        grid = generate(face, [np.asarray(g["polyline"], float) for g in WAVE_GUIDES], 2.0)
        g = json.loads(grid.to_json())
        outer = shapely.Polygon(loop_points(wave_loops()["outer"]))
        holes = [shapely.Polygon(loop_points(h)) for h in wave_loops()["holes"]]
        check_grid(g, own, outer, holes, 2.0, relaxed=False)
        check_faces_and_members(g, text, outer, holes)


def test_a_rational_face_round_trips(tmp_path):
    trimmed = rational_trimmed()
    path = write_model(tmp_path / "saddle.3dm", [(rhino.brep_of(trimmed), "roof", "")])
    back = exchange.read_surface(path)
    # OpenNURBS keeps rational points homogeneous (x w, w): back to x within rounding
    np.testing.assert_array_equal(back.surface.weights, trimmed.surface.weights)
    np.testing.assert_allclose(back.surface.control_points, trimmed.surface.control_points,
                               rtol=1e-15, atol=1e-13)
    assert back.surface.knots_u.tolist() == trimmed.surface.knots_u.tolist()
    assert max(loop_gaps(back, trimmed)) < 1e-12
    assert [loop.count for loop in back.loops] == [loop.count for loop in trimmed.loops]


def _rhino_face_mm():
    """A rational, non-uniform degree 3 x 2 surface (7 x 5 net, 42 m x 24 m, in millimetres)
    and four closed uv curves, all built by rhino3dm: a periodic cubic made piecewise Bezier
    (the outline), its circle, an affine image of its circle (an ellipse) and a polyline."""
    surface = rhino3dm.NurbsSurface.Create(3, True, 4, 3, 7, 5)
    for k, x in enumerate([0, 0, 0, 0.7, 1.9, 2.6, 4, 4, 4]):  # OpenNURBS: no end knots
        surface.KnotsU[k] = x
    for k, x in enumerate([0, 0, 1.2, 2.1, 3, 3]):
        surface.KnotsV[k] = x
    for i in range(7):
        for j in range(5):
            x, y = 7000.0 * i + 400 * np.sin(j), 6000.0 * j + 500 * np.cos(1.7 * i)
            z = 6000 + 3500 * np.sin(0.9 * i) * np.cos(0.8 * j) + 800 * ((i * j) % 3)
            w = 1 + 0.1 * ((3 * i + 5 * j) % 4)
            surface.Points[i, j] = rhino3dm.Point4d(x * w, y * w, z * w, w)  # homogeneous
    ring = [(0.3, 0.4), (1.5, 0.15), (2.8, 0.3), (3.75, 0.9), (3.6, 2.3), (2.4, 2.85),
            (1.9, 2.2), (1.2, 2.8), (0.25, 2.5)]
    outer = rhino3dm.NurbsCurve.Create(True, 3, [rhino3dm.Point3d(a, b, 0) for a, b in ring])
    assert outer.MakePiecewiseBezier(True)
    circle = rhino3dm.NurbsCurve.CreateFromCircle(rhino3dm.Circle(rhino3dm.Point3d(0.9, 1.4, 0),
                                                                  0.3))
    ellipse = rhino3dm.NurbsCurve.CreateFromCircle(rhino3dm.Circle(rhino3dm.Point3d(0, 0, 0), 1))
    turn = rhino3dm.Transform(1.0)
    turn.M00, turn.M01, turn.M03 = 0.45 * np.cos(0.3), -0.22 * np.sin(0.3), 2.6
    turn.M10, turn.M11, turn.M13 = 0.45 * np.sin(0.3), 0.22 * np.cos(0.3), 1.4
    assert ellipse.Transform(turn)
    polygon = rhino3dm.NurbsCurve.Create(False, 1, [rhino3dm.Point3d(a, b, 0) for a, b in [
        (1.6, 0.8), (2.0, 0.75), (2.1, 1.1), (1.75, 1.25), (1.6, 0.8)]])
    loops = [outer, circle, ellipse, polygon]
    assert surface.IsValid and all(c.IsValid and c.IsClosed for c in loops)
    return surface, loops


def _gridkit_value(obj):
    """A rhino3dm NURBS curve (2D, in its xy) or surface as gridkit's (full knot vectors,
    Euclidean points: rhino3dm's are homogeneous)."""
    def full(knots):
        knots = [knots[k] for k in range(len(knots))]
        return [knots[0], *knots, knots[-1]]

    if isinstance(obj, rhino3dm.NurbsSurface):
        shape = (obj.Points.CountU, obj.Points.CountV)
        points = [[obj.Points[i, j] for j in range(shape[1])] for i in range(shape[0])]
        w = np.array([[p.W for p in row] for row in points])
        xyz = np.array([[[p.X, p.Y, p.Z] for p in row] for row in points]) / w[..., None]
        return NurbsSurface(obj.OrderU - 1, obj.OrderV - 1, full(obj.KnotsU), full(obj.KnotsV),
                            xyz, w)
    points = [obj.Points[k] for k in range(len(obj.Points))]
    w = np.array([p.W for p in points])
    return NurbsCurve(obj.Degree, full(obj.Knots),
                      np.array([[p.X, p.Y] for p in points]) / w[:, None], w)


def test_a_face_rhino3dm_builds_in_millimetres_reads_back_at_rhino3dms_evaluation(tmp_path):
    """The oracle is rhino3dm's evaluation of the surface and curves it built (the Brep's
    topology is assembled by brep_of, rhino3dm having no call that adds trims): the face read
    from the millimetre file is that surface in metres within 1e-9 m, its loops are those
    curves on it within 1e-9 m, and a grid on it has its nodes on the surface at their uv,
    inside the outline and outside the holes."""
    surface, curves = _rhino_face_mm()

    def on_surface(uv):  # rhino3dm's evaluation, metres
        return np.array([[p.X, p.Y, p.Z] for p in (surface.PointAt(float(u), float(v))
                                                  for u, v in uv)]) * 1e-3

    def uv_of(curve, t):
        return np.array([[p.X, p.Y] for p in (curve.PointAt(float(x)) for x in t)])

    def distance_to(points, curve):
        """Distance (m) of points (k, 3) from the curve on the surface: the nearest of 4001
        samples, then a golden-section search between its neighbours."""
        return distance_to_curve(points, lambda t: on_surface(uv_of(curve, t)),
                                 curve.Domain.T0, curve.Domain.T1, 4001, 45)

    metres = _gridkit_value(surface)
    metres = NurbsSurface(metres.degree_u, metres.degree_v, metres.knots_u, metres.knots_v,
                          np.asarray(metres.control_points) * 1e-3, metres.weights)
    loops = [_gridkit_value(c) for c in curves]
    trimmed = TrimmedSurface.from_uv(metres, loops[0], holes=loops[1:])
    brep = rhino.brep_of(trimmed)
    assert brep.Scale(1000.0)  # rhino3dm makes it millimetres
    path = write_model(tmp_path / "roof_mm.3dm", [(brep, "Roof", "shell")], "Millimeters")

    back = exchange.read_surface(path)
    assert back.n_loops == 4
    rng = np.random.default_rng(15)
    uv = np.column_stack([rng.uniform(0, 4, 300), rng.uniform(0, 3, 300)])
    assert np.abs(back.surface.evaluate(uv) - on_surface(uv)).max() < 1e-9
    for loop, curve in zip(back.loops, curves, strict=True):  # the file's order of loops
        points = back.surface.evaluate(loop.evaluate(np.linspace(*loop.domain, 150)))
        assert distance_to(points, curve).max() < 1e-9
    # and every curve's points on the loops read (no loop lost or shrunk)
    for curve in curves:
        t = np.linspace(curve.Domain.T0, curve.Domain.T1, 97)
        points = on_surface(uv_of(curve, t))
        gaps = [closest_points_on_surface_curve(back.surface, loop, points)[2]
                for loop in back.loops]
        assert np.min(gaps, axis=0).max() < 1e-9

    grid = generate(back, [np.array([[0.2, 1.7], [2.0, 1.65], [3.9, 1.75]]),
                           np.array([[1.45, 0.1], [1.5, 2.9]])], 1.5)
    g = json.loads(grid.to_json())
    xyz, nodes_uv = np.asarray(g["xyz"]), np.asarray(g["uv"])
    assert len(xyz) > 150
    assert np.abs(on_surface(nodes_uv) - xyz).max() < 1e-9
    outline = shapely.Polygon(uv_of(curves[0], np.linspace(curves[0].Domain.T0,
                                                           curves[0].Domain.T1, 4000)))
    holes = [shapely.Polygon(uv_of(c, np.linspace(c.Domain.T0, c.Domain.T1, 4000)))
             for c in curves[1:]]
    points = shapely.points(nodes_uv)  # 1e-5: above the chords' sagitta (2e-6) in uv
    assert shapely.contains(outline.buffer(1e-5), points).all()
    assert not any(shapely.contains(h.buffer(-1e-5), points).any() for h in holes)
    node_loops = np.asarray(g["node_loops"])
    assert (node_loops >= 0).sum() > 50
    for k, curve in enumerate(curves):  # the boundary nodes on their loops
        assert (node_loops == k).any()
        assert distance_to(xyz[node_loops == k], curve).max() < 1e-9


def test_model_units_are_converted_to_metres(tmp_path):
    trimmed = wave_trimmed()
    for units, factor in (("Millimeters", 1000.0), ("Feet", 1 / 0.3048),
                          ("Meters", 1.0)):
        path = write_model(tmp_path / f"{units}.3dm",
                           [(rhino.brep_of(scaled(trimmed, factor)), "roof", "")], units)
        back = exchange.read_surface(path)
        np.testing.assert_allclose(back.surface.control_points,
                                   trimmed.surface.control_points, rtol=1e-14, atol=1e-12)
        assert back.loops == trimmed.loops  # uv is the surface's own: unchanged
        assert abs(back.area() - trimmed.area()) < 1e-9 * trimmed.area()


def test_faces_are_chosen_by_index_layer_and_name_the_largest_by_default(tmp_path):
    big = wave_trimmed()
    small = scaled(wave_trimmed(), 0.5)
    other = scaled(builtin_surface("round_hole"), 0.1)
    plain = rhino3dm.NurbsSurface.Create(3, False, 2, 2, 2, 2)
    for i in range(2):
        for j in range(2):
            plain.Points[i, j] = rhino3dm.Point4d(3.0 * i, 2.0 * j, 0.5 * i * j, 1)
    for k, value in enumerate([0.0, 1.0]):
        plain.KnotsU[k] = value
        plain.KnotsV[k] = value
    line = rhino3dm.LineCurve(rhino3dm.Point3d(0, 0, 0), rhino3dm.Point3d(1, 0, 0))
    path = write_model(tmp_path / "many.3dm", [
        (line, "guides", "a line"),
        (rhino.brep_of(small), "roof::small", "shell"),
        (rhino.brep_of(other), "other", "disc"),
        (rhino.brep_of(big), "roof::big", "shell"),
        (plain, "plain", "patch"),
    ])
    faces = exchange.list_faces(path)  # the registry's lister of .3dm faces
    assert faces == rhino.list_faces(path)
    with pytest.raises(ExchangeError, match="Open CASCADE reads STEP, IGES and BREP here; a "
                                            "Rhino .3dm file is read by gridkit.exchange"):
        exchange.read_shape(path)
    assert [(f.index, f.object_index, f.object_name, f.layer, f.kind) for f in faces] == [
        (0, 1, "shell", "roof::small", "Brep face 0"), (1, 2, "disc", "other", "Brep face 0"),
        (2, 3, "shell", "roof::big", "Brep face 0"), (3, 4, "patch", "plain", "surface")]
    assert faces[2].area == pytest.approx(big.area(), rel=1e-12)
    assert faces[0].area == pytest.approx(0.25 * big.area(), rel=1e-9)
    assert exchange.read_surface(path).surface == big.surface  # the largest
    assert exchange.read_surface(path, face=0).surface == small.surface
    assert exchange.read_surface(path, layer="big").surface == big.surface
    assert exchange.read_surface(path, layer="roof::small").surface == small.surface
    assert exchange.read_surface(path, name="disc").surface == other.surface
    assert exchange.read_surface(path, name="shell", layer="small").surface == small.surface
    patch = exchange.read_surface(path, name="patch")  # an untrimmed surface: its domain
    assert patch.surface == NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
                                         [[[0, 0, 0], [0, 2, 0]], [[3, 0, 0], [3, 2, 0.5]]])
    assert patch.n_loops == 1 and patch.area() == pytest.approx(faces[3].area, rel=1e-12)
    with pytest.raises(ExchangeError) as err:
        exchange.read_surface(path, name="shell")
    message = str(err.value)
    assert "name 'shell' matches 2 faces; choose one with face=index: 0: Brep face 0 of " \
           "object 1 'shell' on layer 'roof::small', area" in message
    assert "2: Brep face 0 of object 3 'shell' on layer 'roof::big'" in message
    assert "\n" not in message and str(path) in message
    with pytest.raises(ExchangeError, match=r"has no face with layer 'roof::nothing'; its "
                                            r"faces: 0: Brep face 0"):
        exchange.read_surface(path, layer="roof::nothing")
    with pytest.raises(ExchangeError, match="has no face with face 9"):
        exchange.read_surface(path, face=9)
    with pytest.raises(ExchangeError, match="STEP files choose a face by face only, not by "
                                            "layer"):
        exchange.read_surface(tmp_path / "x.step", layer="roof")
    # two copies of one face: no largest
    tie = write_model(tmp_path / "tie.3dm", [(rhino.brep_of(big), "a", ""),
                                             (rhino.brep_of(big), "b", "")])
    with pytest.raises(ExchangeError, match="has 2 faces and 2 share the largest area; "
                                            "choose one with face=index: 0: Brep face 0"):
        exchange.read_surface(tie)
    assert exchange.read_surface(tie, layer="b").surface == big.surface


@pytest.mark.parametrize(("name", "units", "face_index", "loops", "area"), [
    ("extrusion with a hole", "Millimeters", 3, 2, np.pi * (25 - 1) * 1e-6),
    ("trimmed plane", "Meters", 0, 1, np.pi * 25),
    ("surface", "Meters", 0, 1, None),
    ("sphere", "Meters", 0, 1, 4 * np.pi * 9),
    ("cylinder", "Centimeters", 0, 1, 2 * np.pi * 2 * 4 * 1e-4),
], ids=["extrusion cap with a hole (mm)", "trimmed plane", "free-form surface", "sphere",
        "cylinder (cm)"])
def test_faces_rhino3dm_builds_are_read_on_their_own_edges(tmp_path, name, units, face_index,
                                                           loops, area):
    """Faces built by rhino3dm (planes, a free-form net, revolutions whose NURBS form has
    other parameters, so that their loops are their edges pulled back): every point of the
    face's own edges, as rhino3dm evaluates them, lies on the loops read."""
    brep = _rhino_breps()[name]
    scale = rhino.UNIT_SCALES[units]
    path = write_model(tmp_path / "face.3dm", [(brep, "x", name)], units)
    back = exchange.read_surface(path, face=face_index)
    assert back.n_loops == loops
    face = brep.Faces[face_index]
    edge_ids = {face.Loops[k].Trims[j].EdgeIndex for k in range(len(face.Loops))
                for j in range(face.Loops[k].TrimCount)} - {-1}
    points = np.concatenate([rhino_points(brep.Edges[e], np.linspace(
        brep.Edges[e].Domain.T0, brep.Edges[e].Domain.T1, 101)) for e in edge_ids]) * scale
    gap = np.min([closest_points_on_surface_curve(back.surface, loop, points)[2]
                  for loop in back.loops], axis=0)
    assert gap.max() < 1e-9, gap.max()
    if area is not None:
        assert back.area() == pytest.approx(area, rel=1e-5)  # area(): loops sampled to 1e-6


# ------------------------------------------------------------------ bad files
def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    text = tmp_path / "text.3dm"
    text.write_text("solid nothing\n")
    empty = tmp_path / "empty.3dm"
    empty.write_bytes(b"")
    good = write_model(tmp_path / "good.3dm", [(rhino.brep_of(wave_trimmed()), "roof", "")])
    cut = tmp_path / "cut.3dm"
    cut.write_bytes(good.read_bytes()[:200])
    mesh = rhino3dm.Mesh()
    for x, y in ((0, 0), (1, 0), (1, 1)):
        mesh.Vertices.Add(x, y, 0)
    mesh.Faces.AddFace(0, 1, 2)
    curves = write_model(tmp_path / "curves.3dm", [
        (rhino3dm.LineCurve(rhino3dm.Point3d(0, 0, 0), rhino3dm.Point3d(1, 0, 0)), "a", ""),
        (rhino3dm.LineCurve(rhino3dm.Point3d(0, 1, 0), rhino3dm.Point3d(1, 1, 0)), "a", ""),
        (rhino3dm.Point(rhino3dm.Point3d(0, 0, 1)), "a", ""), (mesh, "a", "")])
    # a Brep whose face has no surface (its slot in the Brep's surface list is empty)
    brep = rhino.brep_of(builtin_surface("relaxation_example"))
    encoded = brep.Encode()
    parts = on.read_brep(encoded)
    hollow = on.BrepData(parts.curves_2d, parts.curves_3d, (None,), parts.vertices,
                         parts.edges, parts.trims, parts.loops, parts.faces)
    nosurface = write_model(tmp_path / "nosurface.3dm", [
        (rhino3dm.CommonObject.Decode(on.brep_data(hollow, encoded)), "a", "")])
    return {"not a .3dm": (text, "not a .3dm file (it does not start with '3D Geometry File "
                                 "Format')"),
            "empty": (empty, "the file is empty"),
            "truncated": (cut, "rhino3dm could not read the .3dm file (truncated or corrupt)"),
            "no face": (curves, "the file has no faces (found 2 LineCurve, 1 Mesh, 1 Point); "
                                "a surface file needs a Brep, Extrusion or surface object"),
            "a face without NURBS": (nosurface, "the face has no NURBS surface"),
            "missing": (tmp_path / "missing.3dm", "no such file")}


def test_bad_files_are_one_line_naming_the_file(tmp_path):
    for what, (path, expected) in _bad_files(tmp_path).items():
        with pytest.raises(ExchangeError) as err:
            exchange.read_surface(path)
        message = str(err.value)
        assert expected in message, (what, message)
        assert str(path) in message and "\n" not in message, what


def test_gridkit_run_on_bad_files_exits_2_with_one_line(tmp_path):
    for what, (path, expected) in _bad_files(tmp_path).items():
        case = tmp_path / f"{path.stem}.toml"
        text = case_text("bad", {"file": path.name}, guides=WAVE_GUIDES)
        case.write_text(text)
        done = subprocess.run([str(GRIDKIT), "run", str(case), "--out", str(tmp_path / "out")],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 2, (what, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("gridkit: error: "), (what, lines)
        if what != "missing":  # the case file refuses a missing file itself
            assert expected in lines[0] and path.name in lines[0], (what, lines[0])
        else:
            assert "surface.file: no such file" in lines[0]
        assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ grids out
def test_a_grid_written_as_3dm_reads_back_with_rhino3dm(tmp_path):
    roof = builtin_surface("round_hole")
    grid = generate(roof, [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 4.0,
                    pattern="triangle")
    (path,) = exchange.write(grid, tmp_path / "grid.3dm", surface=roof)
    model = rhino3dm.File3dm.Read(str(path))
    assert model.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Meters
    layers = [model.Layers[k].Name for k in range(len(model.Layers))]
    assert layers == ["family_a", "family_b", "boundary", "diagonal", "nodes", "surface"]
    lines, points, breps = [], [], []
    for k in range(len(model.Objects)):
        obj = model.Objects[k]
        strings = dict(obj.Attributes.GetUserStrings())
        layer = layers[obj.Attributes.LayerIndex]
        if isinstance(obj.Geometry, rhino3dm.LineCurve):
            lines.append((obj.Geometry, strings, layer))
        elif isinstance(obj.Geometry, rhino3dm.Point):
            points.append((obj.Geometry, strings, layer))
        else:
            breps.append(obj.Geometry)
    assert (len(lines), len(points), len(breps)) == (grid.n_edges, grid.n_nodes, 1)
    labels = ("family_a", "family_b", "boundary", "diagonal")
    names = ("a", "b", "boundary", "diagonal")
    ends = np.array([[[g.PointAtStart.X, g.PointAtStart.Y, g.PointAtStart.Z],
                      [g.PointAtEnd.X, g.PointAtEnd.Y, g.PointAtEnd.Z]] for g, _, _ in lines])
    ids = np.array([int(s["member"]) for _, s, _ in lines])
    assert sorted(ids.tolist()) == list(range(grid.n_edges))
    edges = grid.edges[ids]
    assert np.abs(ends[:, 0] - grid.xyz[edges[:, 0]]).max() <= 1e-9
    assert np.abs(ends[:, 1] - grid.xyz[edges[:, 1]]).max() <= 1e-9
    for (_, s, layer), k in zip(lines, ids.tolist(), strict=True):
        role = int(grid.edge_roles[k])
        assert (layer, s["role"]) == (labels[role], names[role])
        assert (int(s["node_i"]), int(s["node_j"])) == tuple(grid.edges[k].tolist())
        assert int(s["line"]) == grid.edge_lines[k]
        assert float(s["length"]) == pytest.approx(grid.edge_lengths()[k], rel=1e-15)
    assert Counter(layer for _, _, layer in lines) == Counter(
        labels[r] for r in grid.edge_roles.tolist())
    node_ids = np.array([int(s["node"]) for _, s, _ in points])
    location = np.array([[g.Location.X, g.Location.Y, g.Location.Z] for g, _, _ in points])
    assert np.abs(location - grid.xyz[node_ids]).max() <= 1e-9
    assert sorted(node_ids.tolist()) == list(range(grid.n_nodes))
    assert {layer for _, _, layer in points} == {"nodes"}
    assert breps[0].IsValid and exchange.read_surface(path).loops == roof.loops


def test_3dm_is_an_output_format_and_a_surface_file_of_a_case(tmp_path):
    """The .3dm of a run carries the design surface, so it can be another case's surface."""
    roof = wave_trimmed()
    path = write_model(tmp_path / "wave.3dm", [(rhino.brep_of(roof), "roof", "wave")])
    text = case_text("wave", {"file": "wave.3dm", "layer": "roof", "name": "wave"},
                     guides=WAVE_GUIDES, formats=("json", "3dm"))
    (tmp_path / "a.toml").write_text(text)
    done = subprocess.run([str(GRIDKIT), "run", str(tmp_path / "a.toml"), "--out",
                           str(tmp_path / "a"), "--quiet"], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    first = Grid.from_json((tmp_path / "a" / "grid.json").read_text())
    assert exchange.read_surface(tmp_path / "a" / "grid.3dm").surface == roof.surface
    (tmp_path / "b.toml").write_text(text.replace('file = "wave.3dm", layer = "roof", '
                                                  'name = "wave"', 'file = "a/grid.3dm"')
                                     .replace('file = "wave.3dm"\nlayer = "roof"\n'
                                              'name = "wave"', 'file = "a/grid.3dm"'))
    assert 'file = "a/grid.3dm"' in (tmp_path / "b.toml").read_text()
    done = subprocess.run([str(GRIDKIT), "run", str(tmp_path / "b.toml"), "--out",
                           str(tmp_path / "b"), "--quiet"], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    second = Grid.from_json((tmp_path / "b" / "grid.json").read_text())
    assert second == first  # the same surface, the same grid, bit for bit
    del path


def test_the_checker_of_issue_15(tmp_path):
    """A free-form face with holes in millimetres, written with rhino3dm; ``gridkit run`` on a
    case naming it; the grid checked against the face with test_independent's evaluation; the
    run's .3dm and IFC read back with rhino3dm and ifcopenshell."""
    ifcopenshell = pytest.importorskip("ifcopenshell")
    face = rhino.brep_of(wave_trimmed(scale=1000.0))
    path = write_model(tmp_path / "roof_mm.3dm", [(face, "Roof", "shell")], "Millimeters")
    model = rhino3dm.File3dm.Read(str(path))
    assert model.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Millimeters
    assert model.Objects[0].Geometry.IsValid
    text = case_text("checker", {"file": path.name}, guides=WAVE_GUIDES, rod_length=2.0,
                     formats=("json", "csv", "3dm", "ifc"))
    case = tmp_path / "checker.toml"
    case.write_text(text)
    out = tmp_path / "out"
    done = subprocess.run([str(GRIDKIT), "run", str(case), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    g = json.loads((out / "grid.json").read_text())
    own = Surface(wave_surface())  # in metres
    outer = shapely.Polygon(loop_points(wave_loops()["outer"]))
    holes = [shapely.Polygon(loop_points(h)) for h in wave_loops()["holes"]]
    check_grid(g, own, outer, holes, 2.0, relaxed=False)
    xyz = np.asarray(g["xyz"])
    # the .3dm: members and nodes where the grid has them
    written = rhino3dm.File3dm.Read(str(out / "grid.3dm"))
    lines = [o.Geometry for o in written.Objects if isinstance(o.Geometry, rhino3dm.LineCurve)]
    nodes = [o.Geometry for o in written.Objects if isinstance(o.Geometry, rhino3dm.Point)]
    assert (len(lines), len(nodes)) == (len(g["edges"]), len(g["xyz"]))
    location = np.array([[p.Location.X, p.Location.Y, p.Location.Z] for p in nodes])
    assert np.abs(location - xyz).max() <= 1e-9
    # the IFC: one member per grid member, of the member's length
    ifc = ifcopenshell.open(str(out / "grid.ifc"))
    assert len(ifc.by_type("IfcMember")) == len(g["edges"])
    assert len(ifc.by_type("IfcStructuralPointConnection")) == len(g["xyz"])
    depth = sorted(s.Depth for s in ifc.by_type("IfcExtrudedAreaSolid"))
    edges = np.asarray(g["edges"])
    lengths = np.linalg.norm(xyz[edges[:, 0]] - xyz[edges[:, 1]], axis=1)
    np.testing.assert_allclose(depth, np.sort(lengths), atol=1e-6)
    toml = tomllib.loads(text)
    assert toml["surface"]["file"] == "roof_mm.3dm"
