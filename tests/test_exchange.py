"""Tests of gridkit.exchange: CAD surfaces in (STEP, IGES, BREP), grids out (every format).

Fixtures are built with OCP inside the tests (no binary files in the repository): a curved
B-spline face with an outer boundary of lines and arcs and two circular holes, analytic faces
from OCP's primitives, and a small grid with every member role. Files written by gridkit are
read back with other software: OCP's own readers, trimesh, ezdxf, the csv and json modules.
"""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("OCP")

from gridkit import exchange  # noqa: E402
from gridkit.errors import ExchangeError  # noqa: E402
from gridkit.grid import Grid  # noqa: E402

ROLE_CODES = {"family_a": 0, "family_b": 1, "boundary": 2, "diagonal": 3}


# ============================================================================ OCP fixtures
def _static(owner, name):
    return getattr(owner, name + "_s", None) or getattr(owner, name)


def _arrays():
    try:
        from OCP.collections import Array1_double, Array1_int, Array2_gp_Pnt
    except ImportError:  # OCP 7.x
        from OCP.TColgp import TColgp_Array2OfPnt as Array2_gp_Pnt
        from OCP.TColStd import TColStd_Array1OfInteger as Array1_int
        from OCP.TColStd import TColStd_Array1OfReal as Array1_double
    return Array1_double, Array1_int, Array2_gp_Pnt


def curved_bspline_surface():
    """A bicubic B-spline over about 10 m x 8 m, uv domain [0, 1]^2, with an interior u knot."""
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt

    Array1_double, Array1_int, Array2_gp_Pnt = _arrays()
    nu, nv = 5, 4
    poles = Array2_gp_Pnt(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            z = 2.0 * math.sin(i) * math.cos(j)
            poles.SetValue(i + 1, j + 1, gp_Pnt(10.0 * i / (nu - 1), 8.0 * j / (nv - 1), z))

    def arr(cls, values):
        a = cls(1, len(values))
        for k, x in enumerate(values):
            a.SetValue(k + 1, x)
        return a

    return Geom_BSplineSurface(
        poles, arr(Array1_double, [0.0, 0.5, 1.0]), arr(Array1_double, [0.0, 1.0]),
        arr(Array1_int, [4, 1, 4]), arr(Array1_int, [4, 4]), 3, 3,
    )


HOLES = ((0.35, 0.3, 0.08), (0.6, 0.7, 0.1))  # (u, v, radius) of the two circular holes


def holed_face():
    """(face, surface): a trimmed B-spline face whose outer wire is two lines and two arcs
    (in uv) and whose two inner wires are circles, built from pcurves with OCP."""
    from OCP.BRepBuilderAPI import (
        BRepBuilderAPI_MakeEdge,
        BRepBuilderAPI_MakeFace,
        BRepBuilderAPI_MakeWire,
    )
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepLib import BRepLib
    from OCP.GC import GC_MakeArcOfCircle2d, GC_MakeSegment2d
    from OCP.Geom2d import Geom2d_Circle
    from OCP.gp import gp_Ax2d, gp_Dir2d, gp_Pnt2d
    from OCP.ShapeFix import ShapeFix_Face

    surface = curved_bspline_surface()
    p = [gp_Pnt2d(0.3, 0.1), gp_Pnt2d(0.7, 0.1), gp_Pnt2d(0.7, 0.9), gp_Pnt2d(0.3, 0.9)]
    pieces = [
        GC_MakeSegment2d(p[0], p[1]).Value(),
        GC_MakeArcOfCircle2d(p[1], gp_Pnt2d(0.9, 0.5), p[2]).Value(),
        GC_MakeSegment2d(p[2], p[3]).Value(),
        GC_MakeArcOfCircle2d(p[3], gp_Pnt2d(0.1, 0.5), p[0]).Value(),
    ]
    wire = BRepBuilderAPI_MakeWire()
    for curve in pieces:
        wire.Add(BRepBuilderAPI_MakeEdge(curve, surface).Edge())
    maker = BRepBuilderAPI_MakeFace(surface, wire.Wire(), True)
    for u, v, r in HOLES:
        circle = Geom2d_Circle(gp_Ax2d(gp_Pnt2d(u, v), gp_Dir2d(1, 0)), r)
        hole = BRepBuilderAPI_MakeWire(BRepBuilderAPI_MakeEdge(circle, surface).Edge()).Wire()
        maker.Add(exchange.occ._cast(hole.Reversed(), "Wire"))
    face = maker.Face()
    _static(BRepLib, "BuildCurves3d")(face)
    fixer = ShapeFix_Face(face)
    fixer.Perform()
    face = fixer.Face()
    assert BRepCheck_Analyzer(face).IsValid()
    return face, surface


def write_with_ocp(shape, path: Path, file_unit: str = "M") -> None:
    """Write a shape with OCP's own STEP/IGES/BREP writers; the shape is in metres and the
    file states ``file_unit`` (coordinates scaled accordingly by Open CASCADE)."""
    from OCP.BRepTools import BRepTools
    from OCP.Interface import Interface_Static

    set_cval = _static(Interface_Static, "SetCVal")
    suffix = path.suffix.lower()
    if suffix == ".brep":
        assert _static(BRepTools, "Write")(shape, str(path))
        return
    if suffix == ".step":
        from OCP.STEPControl import STEPControl_StepModelType, STEPControl_Writer

        writer = STEPControl_Writer()
        set_cval("xstep.cascade.unit", "M")
        set_cval("write.step.unit", file_unit)
        writer.Transfer(shape, STEPControl_StepModelType.STEPControl_AsIs)
        writer.Write(str(path))
        set_cval("xstep.cascade.unit", "MM")
        set_cval("write.step.unit", "MM")
        return
    from OCP.IGESControl import IGESControl_Controller, IGESControl_Writer

    _static(IGESControl_Controller, "Init")()
    writer = IGESControl_Writer(file_unit, 0)
    model = writer.Model()
    section = model.GlobalSection()
    section.SetCascadeUnit(1000.0)  # the shape is in metres (1000 mm)
    model.SetGlobalSection(section)
    writer.AddShape(shape)
    writer.ComputeModel()
    assert writer.Write(str(path))


def read_with_ocp(path: Path):
    """Read a file with OCP's own readers (no gridkit code), coordinates in metres."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepTools import BRepTools
    from OCP.Interface import Interface_Static
    from OCP.TopoDS import TopoDS_Shape

    suffix = path.suffix.lower()
    if suffix == ".brep":
        shape = TopoDS_Shape()
        assert _static(BRepTools, "Read")(shape, str(path), BRep_Builder())
        return shape
    if suffix in (".step", ".stp"):
        from OCP.STEPControl import STEPControl_Reader as Reader
    else:
        from OCP.IGESControl import IGESControl_Reader as Reader
    reader = Reader()
    _static(Interface_Static, "SetCVal")("xstep.cascade.unit", "M")
    reader.ReadFile(str(path))
    if hasattr(reader, "SetSystemLengthUnit"):
        reader.SetSystemLengthUnit(1000.0)
    reader.TransferRoots()
    shape = reader.OneShape()
    _static(Interface_Static, "SetCVal")("xstep.cascade.unit", "MM")
    return shape


def subshapes(shape, kind: str) -> list:
    from OCP import TopAbs
    from OCP.TopExp import TopExp_Explorer

    found, seen = [], {}
    explorer = TopExp_Explorer(shape, getattr(TopAbs, f"TopAbs_{kind}"))
    while explorer.More():
        s = explorer.Current()
        bucket = seen.setdefault(hash(s), [])
        if not any(s.IsSame(o) for o in bucket):
            bucket.append(s)
            found.append(s)
        explorer.Next()
    return found


def vertex_xyz(shape) -> np.ndarray:
    from OCP.BRep import BRep_Tool

    points = [_static(BRep_Tool, "Pnt")(exchange.occ._cast(v, "Vertex")) for v in
              subshapes(shape, "VERTEX")]
    return np.array([[p.X(), p.Y(), p.Z()] for p in points]).reshape(-1, 3)


def edge_ends(shape) -> np.ndarray:
    """(m, 2, 3) end points of every edge of ``shape``."""
    from OCP.BRep import BRep_Tool
    from OCP.TopExp import TopExp

    ends = []
    for e in subshapes(shape, "EDGE"):
        edge = exchange.occ._cast(e, "Edge")
        a = _static(BRep_Tool, "Pnt")(_static(TopExp, "FirstVertex")(edge))
        b = _static(BRep_Tool, "Pnt")(_static(TopExp, "LastVertex")(edge))
        ends.append([[a.X(), a.Y(), a.Z()], [b.X(), b.Y(), b.Z()]])
    return np.array(ends).reshape(-1, 2, 3)


def pcurve_samples(face, count: int = 60) -> list[np.ndarray]:
    """Points (k, 2) on each wire's pcurves (outer wire first), sampled with OCP."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve2d
    from OCP.BRepTools import BRepTools, BRepTools_WireExplorer

    outer = _static(BRepTools, "OuterWire")(face)
    wires = [outer] + [w for w in subshapes(face, "WIRE") if not w.IsSame(outer)]
    result = []
    for wire in wires:
        points = []
        explorer = BRepTools_WireExplorer(exchange.occ._cast(wire, "Wire"), face)
        while explorer.More():
            c = BRepAdaptor_Curve2d(explorer.Current(), face)
            for t in np.linspace(c.FirstParameter(), c.LastParameter(), count):
                p = c.Value(float(t))
                points.append((p.X(), p.Y()))
            explorer.Next()
        result.append(np.array(points))
    return result


# ============================================================================ grid fixture
def small_grid() -> Grid:
    """A 4 x 3 node quadrilateral grid on a curved sheet, triangulated so all roles occur."""
    u, v = np.meshgrid(np.linspace(0, 1, 4), np.linspace(0, 1, 3), indexing="ij")
    uv = np.column_stack([u.ravel(), v.ravel()])
    xyz = np.column_stack([uv * [6.0, 4.0], 0.3 * np.sin(uv[:, 0] * 3.0) + 0.1 * uv[:, 1]])
    xyz[:, 0] += 1234.5  # far from the origin: coordinates must survive without rounding
    idx = np.arange(12).reshape(4, 3)
    edges, roles, lines = [], [], []
    for i in range(4):
        for j in range(3):
            if i < 3:
                edges.append((idx[i, j], idx[i + 1, j]))
                roles.append(2 if j in (0, 2) else 0)
                lines.append(0 if j in (0, 2) else j)
            if j < 2:
                edges.append((idx[i, j], idx[i, j + 1]))
                roles.append(2 if i in (0, 3) else 1)
                lines.append(0 if i in (0, 3) else i)
    faces = tuple(
        (idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1])
        for i in range(3) for j in range(2)
    )
    on_boundary = (u.ravel() % 1 == 0) | (v.ravel() % 1 == 0)
    corner = (u.ravel() % 1 == 0) & (v.ravel() % 1 == 0)
    quad = Grid(
        xyz=xyz, uv=uv, edges=np.array(edges), faces=faces,
        node_roles=np.where(corner, 2, np.where(on_boundary, 1, 0)).astype(np.int8),
        node_loops=np.where(on_boundary, 0, -1),
        boundary_t=np.where(on_boundary, np.arange(12) / 12.0, np.nan),
        edge_roles=np.array(roles, np.int8), edge_lines=np.array(lines), rod_length=2.0,
    )
    # keep two quads and triangulate the rest, so faces are mixed and diagonals exist
    tri = quad.triangulate()
    n_diag = 2
    keep = np.ones(tri.n_edges, bool)
    keep[quad.n_edges + n_diag:] = False
    return Grid(
        xyz=tri.xyz, uv=tri.uv, edges=tri.edges[keep],
        faces=tri.faces[: 2 * n_diag] + faces[n_diag:],
        node_roles=tri.node_roles, node_loops=tri.node_loops, boundary_t=tri.boundary_t,
        edge_roles=tri.edge_roles[keep], edge_lines=tri.edge_lines[keep], rod_length=2.0,
    )


@pytest.fixture(scope="module")
def grid() -> Grid:
    g = small_grid()
    assert set(np.unique(g.edge_roles)) == {0, 1, 2, 3}
    assert {len(f) for f in g.faces} == {3, 4}
    return g


@pytest.fixture(scope="module")
def holed(tmp_path_factory):
    """The holed face, and the files OCP's own writers make of it."""
    face, surface = holed_face()
    directory = tmp_path_factory.mktemp("holed")
    files = {}
    for ext in ("step", "iges", "brep"):
        files[ext] = directory / f"holed.{ext}"
        write_with_ocp(face, files[ext])
    return face, surface, files


def _nearest(points: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.linalg.norm(points[:, None, :] - targets[None, :, :], axis=2)
    index = d.argmin(axis=1)
    return index, d[np.arange(len(points)), index]


# ============================================================================ package
def test_import_does_not_load_heavy_modules():
    code = (
        "import sys, gridkit, gridkit.exchange\n"
        "heavy = [m for m in sys.modules if m.split('.')[0] in ('OCP', 'build123d', 'ezdxf')]\n"
        "print(heavy)\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


# ============================================================================ grids out: CAD
@pytest.mark.parametrize("ext", ["step", "stp", "iges", "igs", "brep", "STEP"])
def test_cad_round_trip_counts_and_coordinates(grid, tmp_path, ext):
    path = tmp_path / f"grid.{ext}"
    assert exchange.write(grid, path) == (path,)
    shape = read_with_ocp(path)
    ends = edge_ends(shape)
    assert len(ends) == grid.n_edges
    # vertices: every node once (STEP/IGES repeat shared vertices per item, so compare
    # distinct positions), each within 1e-6 m of its node
    positions = np.unique(vertex_xyz(shape).round(7), axis=0)
    assert len(positions) == grid.n_nodes
    index, distance = _nearest(positions, grid.xyz)
    assert distance.max() < 1e-6
    assert sorted(index) == list(range(grid.n_nodes))
    # every edge joins the right two nodes
    i, di = _nearest(ends[:, 0], grid.xyz)
    j, dj = _nearest(ends[:, 1], grid.xyz)
    assert max(di.max(), dj.max()) < 1e-6
    pairs = {frozenset(p) for p in zip(i, j, strict=True)}
    assert pairs == {frozenset(map(int, e)) for e in grid.edges}


def test_step_and_iges_name_roles_and_state_metres(grid, tmp_path):
    step, iges = tmp_path / "g.step", tmp_path / "g.iges"
    exchange.write(grid, step)
    exchange.write(grid, iges)
    step_text, iges_text = step.read_text(), iges.read_text()
    for name in (*ROLE_CODES, "nodes"):
        # STEP: the roles are the named edge sets of the one "members" wireframe model (OCP's
        # reader shares vertices only within one model), the nodes a product of their own
        assert (f"CONNECTED_EDGE_SET('{name}'" if name in ROLE_CODES
                else f"PRODUCT('{name}'") in step_text
        assert name in iges_text
    assert "PRODUCT('members'" in step_text
    assert "EDGE_BASED_WIREFRAME_MODEL('members'" in step_text
    assert "SI_UNIT($,.METRE.)" in step_text
    assert "MILLI" not in step_text
    # IGES global section: unit flag 6 and unit name "M"
    global_section = "".join(line[:72] for line in iges_text.splitlines() if line[72:73] == "G")
    fields = global_section.split(",")
    assert fields[fields.index("1HM") - 1] == "6"  # unit flag, unit name
    assert "2HMM" not in global_section


def test_brep_groups_members_by_role(grid, tmp_path):
    """BREP: a compound of the role compounds in role order, then the nodes."""
    from OCP.TopoDS import TopoDS_Iterator

    path = tmp_path / "g.brep"
    exchange.write(grid, path)
    shape = read_with_ocp(path)
    children = []
    it = TopoDS_Iterator(shape)
    while it.More():
        children.append(it.Value())
        it.Next()
    assert len(children) == 5
    for code, child in enumerate(children[:4]):
        assert len(subshapes(child, "EDGE")) == int(np.sum(grid.edge_roles == code))
    nodes = vertex_xyz(children[4])
    np.testing.assert_allclose(nodes, grid.xyz, atol=1e-12)
    # members share the node vertices (one topology): 12 distinct vertices in the whole file
    assert len(subshapes(shape, "VERTEX")) == grid.n_nodes


def distinct_vertices(shape) -> list:
    """Every distinct TopoDS_Vertex of ``shape`` (TopTools_IndexedMapOfShape, IsSame)."""
    from OCP.TopAbs import TopAbs_ShapeEnum
    from OCP.TopExp import TopExp
    try:
        from OCP.TopTools import TopTools_IndexedMapOfShape
    except ImportError:  # OCP 8: the collection classes moved
        from OCP.collections import (
            IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher as TopTools_IndexedMapOfShape,
        )

    found = TopTools_IndexedMapOfShape()
    _static(TopExp, "MapShapes")(shape, TopAbs_ShapeEnum.TopAbs_VERTEX, found)
    return [found.FindKey(k) for k in range(1, found.Extent() + 1)]


def children(shape) -> list:
    from OCP.TopoDS import TopoDS_Iterator

    found, it = [], TopoDS_Iterator(shape)
    while it.More():
        found.append(it.Value())
        it.Next()
    return found


def test_step_reals_read_back_bit_for_bit():
    # ISO 10303-21 REAL: sign, digits, a decimal point, digits, an optional E exponent
    from gridkit.exchange.occ import _step_list, _step_real_rows

    rng = np.random.default_rng(11)
    values = rng.normal(0.0, 1.0, (4000, 3)) * 10.0 ** rng.integers(-12, 20, (4000, 3))
    values[:3] = [[1e16, 5e-324, -1.5e-7], [1e-5, 1e-6, 1e-7], [-0.0, 2.0, 1e22]]
    rows = _step_real_rows(values)
    reals = [text for row in rows for text in row.split(",")]
    real = re.compile(r"[+-]?\d+\.\d*(E[+-]?\d+)?")
    assert all(real.fullmatch(text) for text in reals)
    back = np.array([float(text) for text in reals]).reshape(values.shape)
    assert np.array_equal(back.view(np.int64), values.view(np.int64))
    assert rows[0] == "1.E+16,5.E-324,-1.5E-7" and rows[2] == "-0.0,2.0,1.E+22"
    assert _step_real_rows(np.zeros((0, 3))) == []
    assert _step_list(np.arange(3, 13)) == "#3,#4,#5,#6,#7,#8,#9,#10,\n  #11,#12"
    assert _step_list(np.arange(3, 11)) == "#3,#4,#5,#6,#7,#8,#9,#10"
    assert _step_list(np.array([7])) == "#7" and _step_list(np.zeros(0, int)) == ""


@pytest.mark.parametrize("with_surface", [False, True])
def test_step_members_share_one_vertex_per_node(grid, holed, tmp_path, with_surface):
    """STEP keeps the topology: edges on shared vertices, one per node, grouped by role."""
    from OCP.BRep import BRep_Tool

    path = tmp_path / "g.step"
    design = exchange.read_surface(holed[2]["step"])
    exchange.write(grid, path, surface=design if with_surface else None)
    shape = read_with_ocp(path)
    members, nodes, *surface = children(shape)
    assert len(surface) == int(with_surface)
    # one single-edge wire per member, in role order (family a, family b, boundary, diagonal)
    wires = children(members)
    assert len(wires) == grid.n_edges
    assert all(w.ShapeType().name == "TopAbs_WIRE" and len(subshapes(w, "EDGE")) == 1
               for w in wires)
    # every member's edge and edge set carry its role's name, in role order
    text = path.read_text()
    for code, name in enumerate(ROLE_CODES):
        count = int(np.sum(grid.edge_roles == code))
        assert text.count(f"CONNECTED_EDGE_SET('{name}'") == count
        assert text.count(f"EDGE_CURVE('{name}'") == count
    order = [name for name in re.findall(r"EDGE_CURVE\('(\w+)'", text)]
    assert order == sorted(order, key=list(ROLE_CODES).index)
    assert len(subshapes(shape, "EDGE")) == grid.n_edges + (
        len(subshapes(surface[0], "EDGE")) if with_surface else 0)
    # the members' vertices: exactly one TopoDS_Vertex per node, within 1e-6 m of it
    vertices = distinct_vertices(members)
    assert len(vertices) == grid.n_nodes
    points = np.array([[p.X(), p.Y(), p.Z()] for p in
                       (_static(BRep_Tool, "Pnt")(exchange.occ._cast(v, "Vertex"))
                        for v in vertices)])
    index, distance = _nearest(points, grid.xyz)
    assert distance.max() < 1e-6 and sorted(index) == list(range(grid.n_nodes))
    # OCP does not translate bare VERTEX_POINT items: the nodes product reads as empty, and the
    # file's only other vertices are the design face's own
    assert len(distinct_vertices(nodes)) == 0
    extra = len(distinct_vertices(surface[0])) if with_surface else 0
    assert len(distinct_vertices(shape)) == grid.n_nodes + extra
    # every edge joins its two nodes' shared vertices
    vertex_node = {i: int(n) for i, n in enumerate(index)}
    joined = set()
    for edge in subshapes(members, "EDGE"):
        ends = [next(k for k, v in enumerate(vertices) if v.IsSame(end)) for end in
                distinct_vertices(edge)]
        joined.add(frozenset(vertex_node[k] for k in ends))
    assert joined == {frozenset(map(int, e)) for e in grid.edges}
    # and the surface still reads back as the design surface
    if with_surface:
        assert exchange.read_surface(path).loops[0].degree == design.loops[0].degree


def test_iges_members_keep_no_shared_vertices_as_documented(grid, tmp_path):
    """The limit _write_iges documents: OCP's IGES writer has no wireframe topology, in
    either mode; every member comes back with two vertices of its own."""
    from OCP.IGESControl import IGESControl_Controller, IGESControl_Writer

    path = tmp_path / "g.iges"
    exchange.write(grid, path)
    shape = read_with_ocp(path)
    assert len(subshapes(shape, "EDGE")) == grid.n_edges
    assert len(distinct_vertices(shape)) == 2 * grid.n_edges + grid.n_nodes
    # BRep mode (write.iges.brep.mode = 1) writes the same lines (110) and points (116), and
    # no vertex list (502), edge list (504) or MSBO (186)
    _static(IGESControl_Controller, "Init")()
    items = exchange.occ._cad_items(grid, None)
    writer = IGESControl_Writer("M", 1)
    writer.AddShape(exchange.occ._compound([shape for _, shape in items]))
    writer.ComputeModel()
    brep_mode = tmp_path / "brep_mode.iges"
    assert writer.Write(str(brep_mode))
    lines = [line for line in brep_mode.read_text().splitlines() if line[72:73] == "D"]
    types = Counter(int(line[:8]) for line in lines[::2])
    assert types[110] == grid.n_edges and types[116] == grid.n_nodes
    assert not {502, 504, 186} & set(types)


@pytest.mark.parametrize("ext", ["step", "iges", "brep"])
def test_cad_export_with_design_surface(grid, holed, tmp_path, ext):
    trimmed = exchange.read_surface(holed[2]["brep"])
    path = tmp_path / f"with_surface.{ext}"
    exchange.write(grid, path, surface=trimmed)
    shape = read_with_ocp(path)
    assert len(subshapes(shape, "FACE")) == 1
    assert len(edge_ends(shape)) >= grid.n_edges + 3  # members + the three loops
    back = exchange.read_surface(path)
    uv = np.random.default_rng(3).random((300, 2))
    # 15 significant digits in every format (IGES too: gridkit prints its own floats)
    np.testing.assert_allclose(back.surface.evaluate(uv), trimmed.surface.evaluate(uv),
                               atol=1e-12)
    assert len(back.holes) == 2
    assert back.area() == pytest.approx(trimmed.area(), rel=1e-9)


# ============================================================================ surfaces in
@pytest.mark.parametrize("ext", ["step", "iges", "brep"])
def test_holed_face_imports_with_same_surface_and_loops(holed, ext):
    from OCP.gp import gp_Pnt

    face, surface, files = holed
    trimmed = exchange.read_surface(files[ext])
    nurbs = trimmed.surface
    assert (nurbs.degree_u, nurbs.degree_v) == (3, 3)
    np.testing.assert_array_equal(nurbs.knots_u, [0, 0, 0, 0, 0.5, 1, 1, 1, 1])
    assert nurbs.domain == ((0.0, 1.0), (0.0, 1.0))
    # the surface: evaluation against OCP's own Geom_Surface.D0
    uv = np.random.default_rng(7).random((400, 2))
    reference = np.empty((len(uv), 3))
    p = gp_Pnt()
    for k, (u, v) in enumerate(uv):
        surface.D0(float(u), float(v), p)
        reference[k] = (p.X(), p.Y(), p.Z())
    assert np.abs(nurbs.evaluate(uv) - reference).max() < 1e-9
    # the loops: outer then the two holes, each the same curve as the face's pcurves
    assert len(trimmed.loops) == 3
    for loop, expected in zip(trimmed.loops, pcurve_samples(face), strict=True):
        _, _, distance = loop.closest_points(expected)
        assert distance.max() < 1e-9
        mine = loop.evaluate(np.linspace(*loop.domain, 500))
        dense = np.concatenate(pcurve_samples(face, 400))
        assert _nearest(mine, dense)[1].max() < 2e-3  # on the same loops (sample spacing)
        assert np.allclose(loop.evaluate(loop.domain[0]), loop.evaluate(loop.domain[1]),
                           atol=1e-12)
    # hole centres are outside, a point of the ring between them inside
    centres = np.array([[u, v] for u, v, _ in HOLES])
    assert not trimmed.contains(centres).any()
    assert trimmed.contains([[0.5, 0.5], [0.35, 0.45]]).all()


def test_step_without_pcurves_and_a_moved_face(holed, tmp_path):
    """Many CAD systems write STEP faces without pcurves; Open CASCADE's reader then
    projects the 3D edges onto the surface. A face placed by a location is read in place."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Trsf, gp_Vec
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_Controller

    face, surface, _ = holed
    path = tmp_path / "no_pcurves.step"
    _static(STEPControl_Controller, "Init")()
    _static(Interface_Static, "SetIVal")("write.surfacecurve.mode", 0)
    try:
        write_with_ocp(face, path)
    finally:
        _static(Interface_Static, "SetIVal")("write.surfacecurve.mode", 1)
    assert "PCURVE" not in path.read_text()
    trimmed = exchange.read_surface(path)
    assert len(trimmed.holes) == 2
    for loop, expected in zip(trimmed.loops, pcurve_samples(face), strict=True):
        assert loop.closest_points(expected)[2].max() < 1e-4  # projected, not exact

    shift = gp_Trsf()
    shift.SetTranslation(gp_Vec(100.0, 0.0, 5.0))
    moved = BRepBuilderAPI_Transform(face, shift, False).Shape()
    assert not moved.Location().IsIdentity()
    path = tmp_path / "moved.brep"
    write_with_ocp(moved, path)
    trimmed = exchange.read_surface(path)
    uv = np.random.default_rng(2).random((50, 2))
    expected = np.array([[q.X() + 100.0, q.Y(), q.Z() + 5.0]
                         for q in (surface.Value(float(u), float(v)) for u, v in uv)])
    np.testing.assert_allclose(trimmed.surface.evaluate(uv), expected, atol=1e-9)


def test_british_museum_design_surface_keeps_exact_loops(grid, tmp_path):
    """A large surface (95 x 119 poles) with a circular hole: the exported edges' 3D curves are
    accurate (small tolerances), so STEP readers keep the exact pcurves."""
    from OCP.BRep import BRep_Tool

    from gridkit.cases import builtin_surface

    trimmed = builtin_surface("british_museum")
    for ext in ("step", "iges"):
        path = tmp_path / f"bm.{ext}"
        exchange.write(grid, path, surface=trimmed)
        face = subshapes(read_with_ocp(path), "FACE")[0]
        tolerances = [_static(BRep_Tool, "Tolerance")(exchange.occ._cast(e, "Edge"))
                      for e in subshapes(face, "EDGE")]
        # IGES readers set at least the file's resolution (1e-5 m) as tolerance
        assert max(tolerances) < (1e-6 if ext == "step" else 1.01e-5)
        back = exchange.read_surface(path)
        assert len(back.holes) == len(trimmed.holes) == 1
        for mine, original in zip(back.loops, trimmed.loops, strict=True):
            assert mine.closest_points(original.sample(500))[2].max() < 1e-8
        assert back.area() == pytest.approx(trimmed.area(), rel=1e-9)


def test_untrimmed_design_surface_round_trip(grid, tmp_path):
    """A TrimmedSurface with the default outer loop (the domain rectangle) as a STEP face."""
    from gridkit.nurbs import NurbsSurface
    from gridkit.trim import TrimmedSurface

    x, y = np.meshgrid(np.linspace(0, 6, 4), np.linspace(0, 4, 3), indexing="ij")
    points = np.stack([x, y, 0.2 * x * y], axis=-1)
    weights = np.linspace(0.8, 1.3, 12).reshape(4, 3)
    surface = NurbsSurface(2, 1, [0, 0, 0, 0.5, 1, 1, 1], [0, 0, 0.4, 1, 1], points, weights)
    trimmed = TrimmedSurface(surface)
    path = tmp_path / "plain.step"
    exchange.write(grid, path, surface=trimmed)
    back = exchange.read_surface(path)
    assert back.surface.is_rational
    np.testing.assert_allclose(back.surface.weights, weights, rtol=1e-12)
    uv = np.random.default_rng(4).random((100, 2))
    np.testing.assert_allclose(back.surface.evaluate(uv), surface.evaluate(uv), atol=1e-9)
    assert back.area() == pytest.approx(trimmed.area(), rel=1e-9)


@pytest.mark.parametrize("overshoot", [3e-8, 1e-3])
def test_loops_overshooting_the_domain(tmp_path, overshoot):
    """A loop a hair outside the natural boundary (CAD tolerance) is pulled in; one clearly
    outside is refused, naming the file and the loop."""
    from OCP.BRepBuilderAPI import (
        BRepBuilderAPI_MakeEdge,
        BRepBuilderAPI_MakeFace,
        BRepBuilderAPI_MakeWire,
    )
    from OCP.BRepLib import BRepLib
    from OCP.GC import GC_MakeSegment2d
    from OCP.gp import gp_Pnt2d

    surface = curved_bspline_surface()
    d = overshoot
    corners = [(-d, -d), (1 + d, -d), (1 + d, 1 + d), (-d, 1 + d)]
    wire = BRepBuilderAPI_MakeWire()
    for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
        segment = GC_MakeSegment2d(gp_Pnt2d(*a), gp_Pnt2d(*b)).Value()
        wire.Add(BRepBuilderAPI_MakeEdge(segment, surface).Edge())
    face = BRepBuilderAPI_MakeFace(surface, wire.Wire(), True).Face()
    _static(BRepLib, "BuildCurves3d")(face)
    path = tmp_path / "overshoot.brep"
    write_with_ocp(face, path)
    if overshoot < exchange.DOMAIN_SNAP_TOLERANCE:
        ring = exchange.read_surface(path).loop_uv(0)
        np.testing.assert_allclose([ring.min(axis=0), ring.max(axis=0)], [[0, 0], [1, 1]],
                                   atol=1e-15)
    else:
        with pytest.raises(ExchangeError, match="overshoot.brep.*outer loop leaves the surface"):
            exchange.read_surface(path)


def test_holed_face_area_matches_ocp(holed):
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    face, _, files = holed
    props = GProp_GProps()
    _static(BRepGProp, "SurfaceProperties")(face, props, 1e-10)
    for path in files.values():
        # TrimmedSurface.area() integrates over sampled loops: about 1e-6 relative
        assert exchange.read_surface(path).area() == pytest.approx(props.Mass(), rel=1e-5)


@pytest.mark.parametrize("ext", ["step", "iges"])
def test_file_in_millimetres_is_read_in_metres(holed, tmp_path, ext):
    face, surface, _ = holed
    path = tmp_path / f"holed_mm.{ext}"
    write_with_ocp(face, path, file_unit="MM")
    text = path.read_text()
    assert (".MILLI." in text) if ext == "step" else ("2HMM" in text)
    assert "1.E+04" in text or "10000." in text  # the file's numbers are millimetres
    trimmed = exchange.read_surface(path)
    p = surface.Value(0.25, 0.75)
    np.testing.assert_allclose(trimmed.surface.evaluate([[0.25, 0.75]])[0],
                               [p.X(), p.Y(), p.Z()], atol=1e-9)


def test_generated_grid_on_imported_face(holed, tmp_path):
    """The guide-line invariants (issue 4) on a grid generated on the imported holed face."""
    from gridkit.generation import generate

    trimmed = exchange.read_surface(holed[2]["step"])
    guides = [np.array([[0.3, 0.5], [0.7, 0.5]]), np.array([[0.5, 0.1], [0.5, 0.9]])]
    rod = 0.8
    grid = generate(trimmed, guides, rod)
    assert grid.n_nodes > 20
    # nodes are surface points, inside the trimmed domain or on its boundary, none in a hole
    _, _, distance = trimmed.surface.closest_points(grid.xyz, uv0=grid.uv)
    assert distance.max() < 1e-6
    np.testing.assert_allclose(grid.xyz, trimmed.surface.evaluate(grid.uv), atol=1e-6)
    assert trimmed.contains(grid.uv, tolerance=1e-6).all()
    for u, v, r in HOLES:
        assert np.hypot(grid.uv[:, 0] - u, grid.uv[:, 1] - v).min() > r - 1e-6
    # no duplicate nodes, no member shorter than the default merge tolerance (0.3 l)
    assert len(np.unique(grid.xyz.round(9), axis=0)) == grid.n_nodes
    assert grid.edge_lengths().min() > 0.3 * rod * (1 - 1e-9)
    # every loop (outer and both holes) is framed end to end by its boundary members
    for index, loop in enumerate(trimmed.loops):
        on_loop = np.flatnonzero(grid.node_loops == index)
        assert len(on_loop) >= 3
        assert loop.closest_points(grid.uv[on_loop])[2].max() < 1e-6
        members = grid.edges[(grid.edge_roles == 2) & (grid.edge_lines == index)]
        degree = np.bincount(members.ravel(), minlength=grid.n_nodes)
        assert len(members) == len(on_loop)
        assert (degree[on_loop] == 2).all()
    # and the grid goes back out to STEP with its design surface
    path = tmp_path / "generated.step"
    exchange.write(grid, path, surface=trimmed)
    shape = read_with_ocp(path)
    assert len(edge_ends(shape)) == grid.n_edges + 3


def test_analytic_faces_are_converted_exactly(tmp_path):
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.BRepPrimAPI import (
        BRepPrimAPI_MakeBox,
        BRepPrimAPI_MakeCylinder,
        BRepPrimAPI_MakeSphere,
    )
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt

    rng = np.random.default_rng(5)

    def sample(trimmed, count=200):
        (u0, u1), (v0, v1) = trimmed.surface.domain
        uv = np.column_stack([rng.uniform(u0, u1, count), rng.uniform(v0, v1, count)])
        return trimmed.surface.evaluate(uv[trimmed.contains(uv)])

    # a quarter cylinder, radius 2 m, height 3 m: the curved face is the largest
    path = tmp_path / "cylinder.brep"
    write_with_ocp(BRepPrimAPI_MakeCylinder(2.0, 3.0, math.pi / 2).Shape(), path)
    assert [f.kind for f in exchange.list_faces(path)][0] == "Cylinder"
    cylinder = exchange.read_surface(path)
    xyz = sample(cylinder)
    assert len(xyz) > 50
    assert np.abs(np.hypot(xyz[:, 0], xyz[:, 1]) - 2.0).max() < 1e-12
    assert cylinder.area() == pytest.approx(2.0 * 3.0 * math.pi / 2, rel=1e-9)

    # a sphere zone
    path = tmp_path / "sphere.step"
    write_with_ocp(BRepPrimAPI_MakeSphere(1.5, 0.3, 1.0, 2.0).Shape(), path)
    sphere = exchange.read_surface(path, face=0)
    assert np.abs(np.linalg.norm(sample(sphere), axis=1) - 1.5).max() < 1e-9
    zone = 2 * math.pi * 1.5**2 * (math.sin(1.0) - math.sin(0.3)) * 2.0 / (2 * math.pi)
    assert sphere.area() == pytest.approx(zone, rel=1e-8)

    # a plane with a round hole: the top face of a plate with a drilled hole
    plate = BRepPrimAPI_MakeBox(4.0, 3.0, 0.2).Shape()
    drill = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(1.5, 1.5, -1.0), gp_Dir(0, 0, 1)), 0.5,
                                     3.0).Shape()
    path = tmp_path / "plate.iges"
    write_with_ocp(BRepAlgoAPI_Cut(plate, drill).Shape(), path)
    faces = exchange.list_faces(path)
    top = max((f for f in faces if f.kind == "Plane"), key=lambda f: (round(f.area, 6), -f.index))
    with pytest.raises(ExchangeError, match="share the largest area"):
        exchange.read_surface(path)  # top and bottom faces have equal areas
    trimmed = exchange.read_surface(path, face=top.index)
    assert len(trimmed.holes) == 1
    assert trimmed.area() == pytest.approx(12.0 - math.pi * 0.25, rel=1e-5)
    assert trimmed.loops[1].closest_points([[1.5, 1.5]])[2][0] == pytest.approx(0.5, abs=1e-9)
    xyz = sample(trimmed)
    assert np.ptp(xyz[:, 2]) < 1e-12


@pytest.mark.parametrize("name", ["sphere", "cone", "torus"])
def test_closed_analytic_faces_with_seams_and_poles(tmp_path, name):
    """Whole sphere (two poles), cone to its apex, torus (periodic both ways): seam edges
    and degenerate edges become the sides of the uv rectangle; the areas are exact."""
    from OCP.BRepPrimAPI import (
        BRepPrimAPI_MakeCone,
        BRepPrimAPI_MakeSphere,
        BRepPrimAPI_MakeTorus,
    )

    shape, area = {
        "sphere": (BRepPrimAPI_MakeSphere(2.0).Shape(), 16 * math.pi),
        "cone": (BRepPrimAPI_MakeCone(2.0, 0.0, 3.0).Shape(), 2 * math.pi * math.sqrt(13)),
        "torus": (BRepPrimAPI_MakeTorus(3.0, 1.0).Shape(), 12 * math.pi**2),
    }[name]
    path = tmp_path / f"{name}.brep"
    write_with_ocp(shape, path)
    trimmed = exchange.read_surface(path)
    assert trimmed.holes == ()
    assert trimmed.area() == pytest.approx(area, rel=1e-9)


@pytest.mark.parametrize("kind", ["OffsetSurface", "SurfaceOfRevolution", "SurfaceOfExtrusion"])
def test_swept_and_offset_faces(tmp_path, monkeypatch, kind):
    """Revolution and extrusion convert exactly; an offset surface is approximated on its own
    parameters (within CONVERSION_TOLERANCE). Checked by projecting onto the original."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace
    from OCP.BRepGProp import BRepGProp
    from OCP.BRepPrimAPI import BRepPrimAPI_MakePrism, BRepPrimAPI_MakeRevol
    from OCP.BRepTools import BRepTools
    from OCP.Geom import Geom_BSplineCurve, Geom_OffsetSurface
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Ax1, gp_Dir, gp_Pnt, gp_Vec
    from OCP.GProp import GProp_GProps

    Array1_double, Array1_int, _ = _arrays()
    try:
        from OCP.collections import Array1_gp_Pnt
    except ImportError:  # OCP 7.x
        from OCP.TColgp import TColgp_Array1OfPnt as Array1_gp_Pnt
    poles = Array1_gp_Pnt(1, 4)
    for k, (x, z) in enumerate([(2.0, 0.0), (2.6, 1.0), (1.8, 2.0), (2.2, 3.0)]):
        poles.SetValue(k + 1, gp_Pnt(x, 0.0, z))
    knots, mults = Array1_double(1, 2), Array1_int(1, 2)
    for k in (1, 2):
        knots.SetValue(k, float(k - 1))
        mults.SetValue(k, 4)
    profile = BRepBuilderAPI_MakeEdge(Geom_BSplineCurve(poles, knots, mults, 3)).Edge()
    shape = {
        "OffsetSurface": lambda: BRepBuilderAPI_MakeFace(
            Geom_OffsetSurface(curved_bspline_surface(), 0.5), 0.0, 1.0, 0.0, 1.0, 1e-7).Face(),
        "SurfaceOfRevolution": lambda: BRepPrimAPI_MakeRevol(
            profile, gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), 2.0).Shape(),
        "SurfaceOfExtrusion": lambda: BRepPrimAPI_MakePrism(profile, gp_Vec(0, 3, 0.5)).Shape(),
    }[kind]()
    path = tmp_path / "swept.brep"
    write_with_ocp(shape, path)
    assert [f.kind for f in exchange.list_faces(path)] == [kind]
    trimmed = exchange.read_surface(path)
    face = exchange.occ._cast(subshapes(shape, "FACE")[0], "Face")
    original = _static(BRep_Tool, "Surface")(face)
    (u0, u1), (v0, v1) = trimmed.surface.domain
    rng = np.random.default_rng(11)
    uv = np.column_stack([rng.uniform(u0, u1, 60), rng.uniform(v0, v1, 60)])
    worst = max(
        GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, p)), original).LowerDistance()
        for p in trimmed.surface.evaluate(uv)
    )
    assert worst < (exchange.CONVERSION_TOLERANCE if kind == "OffsetSurface" else 1e-9)
    # area: the faces are whole uv rectangles of the original surfaces, so integrate
    # |S_u x S_v| of the original directly (Gauss-Legendre, 8 x 8 cells of 8 x 8 points;
    # OCP's own GProp is only about 1e-5 accurate on offset surfaces)
    b0, b1, c0, c1 = _static(BRepTools, "UVBounds")(exchange.occ._cast(subshapes(shape, "FACE")[0],
                                                                   "Face"))
    x, w = np.polynomial.legendre.leggauss(8)
    cells = (np.arange(8)[:, None] + (x[None, :] + 1) / 2).ravel() / 8
    weights = np.tile(w / 16, 8)
    p, du, dv = gp_Pnt(), gp_Vec(), gp_Vec()
    area = 0.0
    for a, wa in zip(b0 + cells * (b1 - b0), weights, strict=True):
        for b, wb in zip(c0 + cells * (c1 - c0), weights, strict=True):
            original.D1(float(a), float(b), p, du, dv)
            area += wa * wb * du.Crossed(dv).Magnitude()
    area *= (b1 - b0) * (c1 - c0)
    props = GProp_GProps()
    _static(BRepGProp, "SurfaceProperties")(shape, props, 1e-9)
    assert area == pytest.approx(props.Mass(), rel=1e-4)  # the two references agree roughly
    assert trimmed.area() == pytest.approx(area, rel=1e-9)
    if kind == "OffsetSurface":  # an approximation is refused when the tolerance is tighter
        monkeypatch.setattr(exchange.occ, "CONVERSION_TOLERANCE", 1e-13)
        with pytest.raises(ExchangeError, match=r"swept.brep.*OffsetSurface face converts to a "
                                                r"B-spline surface only within .* m, more than"):
            exchange.read_surface(path)


def test_periodic_bspline_face_across_the_seam(tmp_path):
    from OCP.BRep import BRep_Tool
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_NurbsConvert
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder

    cylinder = subshapes(BRepPrimAPI_MakeCylinder(2.0, 3.0).Shape(), "FACE")[0]
    converted = BRepBuilderAPI_NurbsConvert(cylinder, True).Shape()
    surface = _static(BRep_Tool, "Surface")(exchange.occ._cast(subshapes(converted, "FACE")[0],
                                                           "Face")).Copy()
    surface.SetUPeriodic()
    assert surface.IsUPeriodic()
    for name, face in {
        "full": BRepBuilderAPI_MakeFace(surface, 1e-7).Face(),
        "across": BRepBuilderAPI_MakeFace(surface, -1.0, 1.0, 0.5, 2.5, 1e-7).Face(),
    }.items():
        path = tmp_path / f"{name}.brep"
        write_with_ocp(face, path)
        trimmed = exchange.read_surface(path)
        (u0, u1), _ = trimmed.surface.domain
        ring = trimmed.loop_uv(0)
        assert ring[:, 0].min() >= u0 - 1e-12 and ring[:, 0].max() <= u1 + 1e-12
        uv = np.column_stack([np.linspace(u0, u1, 50), np.full(50, 1.0)])
        xyz = trimmed.surface.evaluate(uv)
        assert np.abs(np.hypot(xyz[:, 0], xyz[:, 1]) - 2.0).max() < 1e-12
        from OCP.BRepGProp import BRepGProp
        from OCP.GProp import GProp_GProps

        props = GProp_GProps()
        _static(BRepGProp, "SurfaceProperties")(face, props, 1e-10)
        assert trimmed.area() == pytest.approx(props.Mass(), rel=1e-7)


def test_face_choice(tmp_path):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox

    path = tmp_path / "box.step"
    write_with_ocp(BRepPrimAPI_MakeBox(1.0, 2.0, 3.0).Shape(), path)
    faces = exchange.list_faces(path)
    assert len(faces) == 6 and {f.kind for f in faces} == {"Plane"}
    assert sorted(round(f.area, 9) for f in faces) == [2, 2, 3, 3, 6, 6]
    with pytest.raises(ExchangeError) as err:
        exchange.read_surface(path)
    message = str(err.value)
    assert "box.step" in message and "face=index" in message and "5: Plane, area" in message
    with pytest.raises(ExchangeError, match=r"no face 6; valid indices are 0\.\.5.*0: Plane"):
        exchange.read_surface(path, face=6)
    with pytest.raises(ExchangeError, match="face must be an int"):
        exchange.read_surface(path, face="top")
    small = min(faces, key=lambda f: (f.area, f.index))
    assert exchange.read_surface(path, face=small.index).area() == pytest.approx(2.0)


_STEP_HEAD = """ISO-10303-21;
HEADER;
FILE_DESCRIPTION(('a trimmed roof surface written by hand'),'2;1');
FILE_NAME('roof.stp','2024-05-01T12:00:00',('gridkit tests'),('none'),'hand','hand','');
FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));
ENDSEC;
DATA;
#1=APPLICATION_CONTEXT('automotive design');
#2=APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',2000,#1);
#3=PRODUCT_CONTEXT('',#1,'mechanical');
#4=PRODUCT('roof','roof','',(#3));
#5=PRODUCT_DEFINITION_FORMATION('','',#4);
#6=PRODUCT_DEFINITION_CONTEXT('part definition',#1,'design');
#7=PRODUCT_DEFINITION('design','',#5,#6);
#8=PRODUCT_DEFINITION_SHAPE('','',#7);
#9=SHAPE_DEFINITION_REPRESENTATION(#8,#10);
#20=(GEOMETRIC_REPRESENTATION_CONTEXT(3) GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT((#24))
 GLOBAL_UNIT_ASSIGNED_CONTEXT((#21,#22,#23)) REPRESENTATION_CONTEXT('',''));
#21=(LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.));
#22=(NAMED_UNIT(*) PLANE_ANGLE_UNIT() SI_UNIT($,.RADIAN.));
#23=(NAMED_UNIT(*) SI_UNIT($,.STERADIAN.) SOLID_ANGLE_UNIT());
#24=UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(0.001),#21,'distance_accuracy_value','');
"""


def hand_step(poles_mm: np.ndarray) -> str:
    """STEP AP214 text written the way other CAD systems do (not by Open CASCADE):
    millimetres, a shell-based surface model, one bicubic face bounded by its four B-spline
    boundary edges, no pcurves. ``poles_mm``: (4, 4, 3) control net in mm."""
    lines: list[str] = []

    def ent(text: str) -> str:
        ref = f"#{101 + len(lines)}"
        lines.append(f"{ref}={text};")
        return ref

    pts = [[ent("CARTESIAN_POINT('',({:.10f},{:.10f},{:.10f}))".format(*p)) for p in row]
           for row in poles_mm]
    net = ",".join("(" + ",".join(row) + ")" for row in pts)
    surface = ent(f"B_SPLINE_SURFACE_WITH_KNOTS('',3,3,({net}),.UNSPECIFIED.,.F.,.F.,.F.,"
                  "(4,4),(4,4),(0.,1.),(0.,1.),.UNSPECIFIED.)")
    corner = {ij: ent(f"VERTEX_POINT('',{pts[ij[0]][ij[1]]})")
              for ij in ((0, 0), (3, 0), (3, 3), (0, 3))}

    def edge(start, end, poles) -> str:
        curve = ent(f"B_SPLINE_CURVE_WITH_KNOTS('',3,({','.join(poles)}),.UNSPECIFIED.,.F.,"
                    ".F.,(4,4),(0.,1.),.UNSPECIFIED.)")
        return ent(f"EDGE_CURVE('',{corner[start]},{corner[end]},{curve},.T.)")

    edges = [
        (edge((0, 0), (3, 0), [pts[i][0] for i in range(4)]), ".T."),
        (edge((3, 0), (3, 3), [pts[3][j] for j in range(4)]), ".T."),
        (edge((0, 3), (3, 3), [pts[i][3] for i in range(4)]), ".F."),
        (edge((0, 0), (0, 3), [pts[0][j] for j in range(4)]), ".F."),
    ]
    oriented = [ent(f"ORIENTED_EDGE('',*,*,{e},{sense})") for e, sense in edges]
    loop = ent(f"EDGE_LOOP('',({','.join(oriented)}))")
    bound = ent(f"FACE_OUTER_BOUND('',{loop},.T.)")
    face = ent(f"ADVANCED_FACE('',({bound}),{surface},.T.)")
    shell = ent(f"OPEN_SHELL('',({face}))")
    model = ent(f"SHELL_BASED_SURFACE_MODEL('',({shell}))")
    origin = ent("CARTESIAN_POINT('',(0.,0.,0.))")
    z_axis = ent("DIRECTION('',(0.,0.,1.))")
    x_axis = ent("DIRECTION('',(1.,0.,0.))")
    axes = ent(f"AXIS2_PLACEMENT_3D('',{origin},{z_axis},{x_axis})")
    representation = f"#10=MANIFOLD_SURFACE_SHAPE_REPRESENTATION('roof',({model},{axes}),#20);"
    return _STEP_HEAD + representation + "\n" + "\n".join(lines) + "\nENDSEC;\nEND-ISO-10303-21;\n"


def test_hand_written_step_in_millimetres(tmp_path):
    """A STEP file not written by Open CASCADE: the surface comes back in metres, exactly."""
    from gridkit.nurbs import NurbsSurface
    from gridkit.trim import TrimmedSurface

    x, y = np.meshgrid(np.linspace(0, 30000, 4), np.linspace(0, 20000, 4), indexing="ij")
    poles = np.stack([x, y, 3000 * np.sin(x / 15000) * np.cos(y / 20000)], axis=-1)
    path = tmp_path / "roof.stp"
    path.write_text(hand_step(poles))
    trimmed = exchange.read_surface(path)
    clamped = [0, 0, 0, 0, 1, 1, 1, 1]
    expected = NurbsSurface(3, 3, clamped, clamped, poles / 1000.0)
    uv = np.random.default_rng(9).random((200, 2))
    np.testing.assert_allclose(trimmed.surface.evaluate(uv), expected.evaluate(uv), atol=1e-9)
    ring = trimmed.loop_uv(0)
    np.testing.assert_allclose([ring.min(axis=0), ring.max(axis=0)], [[0, 0], [1, 1]],
                               atol=1e-9)
    assert trimmed.area() == pytest.approx(TrimmedSurface(expected).area(), rel=1e-9)


# ============================================================================ errors
def test_read_errors_name_the_file(tmp_path, grid):
    cases = {}
    for ext in ("step", "iges", "brep"):
        empty = tmp_path / f"empty.{ext}"
        empty.write_bytes(b"")
        cases[empty] = "empty"
    text = tmp_path / "notes.step"
    text.write_text("these are my notes, not CAD\n")
    cases[text] = "not a STEP file"
    iges_text = tmp_path / "notes.igs"
    iges_text.write_text("hello\n")
    cases[iges_text] = "not an IGES file"
    brep_text = tmp_path / "notes.brep"
    brep_text.write_text("hello\n")
    cases[brep_text] = "not an Open CASCADE BREP"
    # truncated files: a real export cut in half
    face, _ = holed_face()
    for ext, expected in (("step", "truncated"), ("iges", "truncated"), ("brep", "BREP")):
        whole = tmp_path / f"whole.{ext}"
        write_with_ocp(face, whole)
        data = whole.read_bytes()
        cut = tmp_path / f"cut.{ext}"
        cut.write_bytes(data[: len(data) // 2])
        cases[cut] = expected
    # a file with no faces: a grid exported as a wireframe
    wire = tmp_path / "wireframe.step"
    exchange.write(grid, wire)
    cases[wire] = "no faces"
    cases[tmp_path / "missing.step"] = "no such file"
    cases[tmp_path / "surface.sat"] = r"unknown extension '\.sat'.*\.3dm, \.brep, \.iges, \.igs"
    for path, expected in cases.items():
        with pytest.raises(ExchangeError, match=expected) as err:
            exchange.read_surface(path)
        assert str(path) in str(err.value), str(err.value)
        assert "\n" not in str(err.value)


def test_unknown_write_extension_lists_valid_ones(grid, holed, tmp_path):
    with pytest.raises(ExchangeError, match=r"unknown extension '\.xlsx'.*\.dxf.*\.obj.*\.stl"):
        exchange.write(grid, tmp_path / "grid.xlsx")
    with pytest.raises(ExchangeError, match="only be written to STEP, IGES, BREP or Rhino .3dm"):
        exchange.write(grid, tmp_path / "grid.stl", surface=exchange.read_surface(holed[2]["brep"]))
    with pytest.raises(ExchangeError, match="surface must be a gridkit.trim.TrimmedSurface"):
        exchange.write(grid, tmp_path / "grid.step", surface="roof.step")
    with pytest.raises(ExchangeError, match="does not exist"):
        exchange.write(grid, tmp_path / "no" / "such" / "grid.json")
    with pytest.raises(ExchangeError, match="must be a gridkit.grid.Grid"):
        exchange.write({"xyz": []}, tmp_path / "grid.json")
    assert list(tmp_path.iterdir()) == []


def test_writes_are_atomic(grid, tmp_path, monkeypatch):
    target = tmp_path / "grid.step"
    target.write_text("previous content")

    def failing(items, temporary, *grid):
        Path(temporary).write_text("ISO-10303-21; half written")
        raise RuntimeError("disk full")

    monkeypatch.setattr(exchange.occ, "_write_step", failing)
    with pytest.raises(ExchangeError, match="grid.step.*disk full"):
        exchange.write(grid, target)
    assert target.read_text() == "previous content"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.step"]
    monkeypatch.undo()
    exchange.write(grid, target)
    assert target.read_text().startswith("ISO-10303-21;")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.step"]
    mode = target.stat().st_mode & 0o777
    assert mode & 0o600 == 0o600
    # the two CSV files: both or neither
    def broken(_grid):
        raise GridError("no members today")

    from gridkit.errors import GridError

    monkeypatch.setattr(exchange.tables, "members_csv", broken)
    with pytest.raises(ExchangeError, match="no members today"):
        exchange.write(grid, tmp_path / "grid.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.step"]


# ============================================================ grids out: meshes and data
def test_stl_read_back_with_trimesh(grid, tmp_path):
    import trimesh
    path = tmp_path / "grid.stl"
    exchange.write(grid, path)
    assert path.read_bytes()[:80].rstrip().endswith(b"units: m")
    mesh = trimesh.load(path, process=False)
    triangles = grid.triangulate().faces
    assert len(mesh.faces) == len(triangles) == 12
    merged = np.unique(np.asarray(mesh.vertices).round(3), axis=0)
    assert len(merged) == grid.n_nodes  # every node is a corner of some triangle here
    assert _nearest(np.asarray(mesh.vertices), grid.xyz)[1].max() < 1e-3  # float32 in STL
    area = sum(
        0.5 * np.linalg.norm(np.cross(grid.xyz[b] - grid.xyz[a], grid.xyz[c] - grid.xyz[a]))
        for a, b, c in triangles
    )
    assert mesh.area == pytest.approx(area, rel=1e-5)


def test_obj_read_back_with_trimesh(grid, tmp_path):
    import trimesh
    path = tmp_path / "grid.obj"
    exchange.write(grid, path)
    text = path.read_text()
    assert "# units: m" in text
    assert sum(line.startswith("f ") for line in text.splitlines()) == len(grid.faces)
    mesh = trimesh.load(path, process=False, maintain_order=True)
    assert len(mesh.vertices) == grid.n_nodes
    np.testing.assert_allclose(mesh.vertices, grid.xyz, atol=1e-9)
    assert len(mesh.faces) == sum(len(f) - 2 for f in grid.faces)


def test_dxf_read_back_with_ezdxf(grid, tmp_path):
    ezdxf = pytest.importorskip("ezdxf")
    path = tmp_path / "grid.dxf"
    exchange.write(grid, path)
    document = ezdxf.readfile(str(path))
    assert document.header["$INSUNITS"] == 6
    modelspace = document.modelspace()
    lines = Counter(e.dxf.layer for e in modelspace.query("LINE"))
    expected = {name.upper(): int(np.sum(grid.edge_roles == code))
                for name, code in ROLE_CODES.items()}
    assert lines == expected
    assert len(modelspace.query("POINT")) == grid.n_nodes
    for e in modelspace.query("LINE"):
        ends = np.array([tuple(e.dxf.start), tuple(e.dxf.end)])
        assert _nearest(ends, grid.xyz)[1].max() < 1e-9


def _table(path: Path) -> tuple[str, list[dict[str, str]], list[str]]:
    """(schema line, rows, columns) of a gridkit CSV table."""
    with path.open(newline="") as handle:
        first = handle.readline()
        reader = csv.DictReader(handle)
        rows = list(reader)
    return first.rstrip("\n"), rows, list(reader.fieldnames or [])


def test_csv_files(grid, tmp_path):
    nodes_path, members_path = exchange.write(grid, tmp_path / "grid.csv")
    assert (nodes_path.name, members_path.name) == ("grid_nodes.csv", "grid_members.csv")
    schema, nodes, columns = _table(nodes_path)
    assert schema == "# gridkit.nodes/1; units m"
    assert columns == ["id", "x", "y", "z", "u", "v", "role", "loop", "fixed", "boundary_t"]
    schema, members, columns = _table(members_path)
    assert schema == "# gridkit.members/1; units m"
    assert columns == ["id", "node_i", "node_j", "length", "role", "line"]
    assert len(nodes) == grid.n_nodes and len(members) == grid.n_edges
    assert [int(r["id"]) for r in nodes] == list(range(grid.n_nodes))
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in nodes])
    np.testing.assert_array_equal(xyz, grid.xyz)  # lossless
    uv = np.array([[float(r["u"]), float(r["v"])] for r in nodes])
    np.testing.assert_array_equal(uv, grid.uv)
    roles = Counter(r["role"] for r in members)  # the JSON's role names
    assert roles == {name: int(np.sum(grid.edge_roles == c))
                     for c, name in enumerate(("a", "b", "boundary", "diagonal"))
                     if np.any(grid.edge_roles == c)}
    lengths = np.array([float(r["length"]) for r in members])
    np.testing.assert_allclose(lengths, grid.edge_lengths(), rtol=0, atol=0)
    pairs = np.array([[int(r["node_i"]), int(r["node_j"])] for r in members])
    np.testing.assert_array_equal(pairs, grid.edges)
    assert [int(r["line"]) for r in members] == grid.edge_lines.tolist()
    interior = [r for r in nodes if r["role"] == "interior"]
    assert interior and all(r["boundary_t"] == "" and r["loop"] == "-1" for r in interior)
    boundary = [k for k, r in enumerate(nodes) if r["role"] != "interior"]
    np.testing.assert_array_equal([float(nodes[k]["boundary_t"]) for k in boundary],
                                  grid.boundary_t[boundary])
    assert [int(r["fixed"]) for r in nodes] == grid.fixed.astype(int).tolist()


def test_json_round_trip(grid, tmp_path):
    path = tmp_path / "grid.json"
    exchange.write(grid, path)
    data = json.loads(path.read_text())
    assert data["format"] == "gridkit.grid/1" and data["units"] == "m"
    assert Grid.from_json(path.read_text()) == grid


# ============================================================================ joining pcurves
def test_join_pieces_is_exact_for_mixed_rational_pieces():
    """Three pieces (a quarter circle with weights scaled by 3, a line raised to degree 2, and
    a line with a 1e-12 parameter range, after a 1e-9 gap) join into one valid clamped curve
    that is still the exact circle on the arc."""
    from gridkit.nurbs import NurbsCurve

    Piece = exchange.occ._CurveData
    s = math.sqrt(0.5)
    arc = Piece(2, np.array([0, 0, 0, 1, 1, 1.0]), np.array([[1, 0], [1, 1], [0, 1.0]]),
                3.0 * np.array([1, s, 1]))
    line = Piece(2, np.array([5, 5, 5, 7, 7, 7.0]), np.array([[0, 1], [0, 0.5], [0, 1e-9]]),
                 np.ones(3))
    tiny = Piece(2, np.array([0, 0, 0, 1e-12, 1e-12, 1e-12]),
                 np.array([[0, 0], [0.5, 0], [1, 0.0]]), np.ones(3))
    joined = exchange.occ._join_pieces([arc, line, tiny], 1e-6, "test wire")
    curve = NurbsCurve(joined.degree, joined.knots, joined.points, joined.weights)
    points = curve.sample(2000)
    radius = np.hypot(points[:, 0], points[:, 1])
    on_arc = (points[:, 0] > 1e-9) & (points[:, 1] > 1e-9)
    assert np.abs(radius[on_arc] - 1.0).max() < 1e-14  # still the exact circle
    assert np.allclose(curve.evaluate(curve.domain[0]), curve.evaluate(curve.domain[1]))
    assert len(joined.knots) == len(joined.points) + 3
    with pytest.raises(ExchangeError, match="test wire is open in uv: edge 2"):
        far = Piece(2, line.knots, line.points + 0.1, line.weights)
        exchange.occ._join_pieces([arc, far, tiny], 1e-6, "test wire")


# ============================================================================ bad targets
def test_csv_pair_second_rename_failure_puts_the_first_back(grid, tmp_path, monkeypatch):
    (tmp_path / "k_nodes.csv").write_text("ORIGINAL NODES")
    (tmp_path / "k_members.csv").write_text("ORIGINAL MEMBERS")
    real_replace = exchange.os.replace
    calls = []

    def failing_replace(src, dst):
        calls.append(Path(dst).name)
        if Path(dst).name == "k_members.csv" and str(src).endswith(".tmp"):
            raise OSError(28, "No space left on device", str(src))
        return real_replace(src, dst)

    monkeypatch.setattr(exchange.os, "replace", failing_replace)
    with pytest.raises(ExchangeError) as info:
        exchange.write(grid, tmp_path / "k.csv")
    message = str(info.value)
    assert message == f"cannot write '{tmp_path / 'k_members.csv'}': No space left on device"
    assert calls[:2] == ["k_nodes.csv", "k_members.csv"]  # the nodes file had been replaced
    assert (tmp_path / "k_nodes.csv").read_text() == "ORIGINAL NODES"
    assert (tmp_path / "k_members.csv").read_text() == "ORIGINAL MEMBERS"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k_members.csv", "k_nodes.csv"]
    monkeypatch.setattr(exchange.os, "replace", real_replace)
    exchange.write(grid, tmp_path / "k.csv")
    assert (tmp_path / "k_nodes.csv").read_text().startswith("# gridkit.nodes/1; units m\nid,x,")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k_members.csv", "k_nodes.csv"]


def test_bad_targets_are_named_plainly(grid, tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ExchangeError) as info:
        exchange.write(grid, tmp_path / "afile" / "sub" / "g.json")
    assert str(info.value) == (f"cannot write '{tmp_path / 'afile' / 'sub' / 'g.json'}': "
                               f"'{tmp_path / 'afile'}' is not a directory (it is a file); "
                               "write into a directory")
    (tmp_path / "d.stl").mkdir()
    (tmp_path / "p_members.csv").mkdir()
    (tmp_path / "p_nodes.csv").write_text("ORIGINAL")
    for target, named in ((tmp_path / "d.stl", tmp_path / "d.stl"),
                          (tmp_path / "p.csv", tmp_path / "p_members.csv")):
        with pytest.raises(ExchangeError) as info:
            exchange.write(grid, target)
        assert str(info.value) == (f"cannot write '{named}': it is a directory; give a file "
                                   "path, or remove or rename the directory")
        assert ".tmp" not in str(info.value)
    assert (tmp_path / "p_nodes.csv").read_text() == "ORIGINAL"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "d.stl", "p_members.csv",
                                                          "p_nodes.csv"]
    for call in (lambda: exchange.read_surface(None), lambda: exchange.list_faces(3),
                 lambda: exchange.write(grid, None), lambda: exchange.csv_paths(None)):
        with pytest.raises(ExchangeError, match=r"path must be a file path \(str or "
                                                r"os.PathLike\), got (NoneType|int)"):
            call()
