"""Tests of the Grid value type: validation, triangulation, JSON round trip."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gridkit.errors import GridError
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


def quad_patch(k: int, seed: int = 0, jitter: float = 0.3) -> Grid:
    """A k x k patch of quadrilaterals on a bumpy height field, with all node/edge roles."""
    rng = np.random.default_rng(seed)
    n1 = k + 1
    i, j = np.meshgrid(np.arange(n1), np.arange(n1), indexing="ij")
    u = i.ravel() / k + rng.uniform(-0.1, 0.1, n1 * n1) / k
    v = j.ravel() / k + rng.uniform(-0.1, 0.1, n1 * n1) / k
    on_edge = (i.ravel() == 0) | (i.ravel() == k) | (j.ravel() == 0) | (j.ravel() == k)
    u = np.where((i.ravel() == 0) | (i.ravel() == k), i.ravel() / k, u)
    v = np.where((j.ravel() == 0) | (j.ravel() == k), j.ravel() / k, v)
    uv = np.column_stack([u, v])
    z = jitter * rng.standard_normal(n1 * n1)
    xyz = np.column_stack([3.0 * u, 2.0 * v, z])

    def idx(a: int, b: int) -> int:
        return a * n1 + b

    corner = np.zeros(n1 * n1, bool)
    for a, b in ((0, 0), (0, k), (k, 0), (k, k)):
        corner[idx(a, b)] = True
    roles = np.where(corner, NODE_CORNER, np.where(on_edge, NODE_BOUNDARY, NODE_INTERIOR))
    loops = np.where(on_edge, 0, -1)
    t = np.where(on_edge, np.arange(n1 * n1) * 0.1, np.nan)

    edges, eroles, elines = [], [], []
    for a in range(n1):
        for b in range(k):
            e = (idx(a, b), idx(a, b + 1))
            edges.append(e)
            boundary = a in (0, k)
            eroles.append(EDGE_BOUNDARY if boundary else EDGE_A)
            elines.append(0 if boundary else a)
    for b in range(n1):
        for a in range(k):
            edges.append((idx(a + 1, b), idx(a, b)))  # reversed order on purpose
            boundary = b in (0, k)
            eroles.append(EDGE_BOUNDARY if boundary else EDGE_B)
            elines.append(0 if boundary else b)
    faces = tuple((idx(a, b), idx(a + 1, b), idx(a + 1, b + 1), idx(a, b + 1))
                  for a in range(k) for b in range(k))
    return Grid(xyz=xyz, uv=uv, edges=edges, faces=faces, node_roles=roles, node_loops=loops,
                boundary_t=t, edge_roles=eroles, edge_lines=elines, rod_length=0.7)


def kwargs_of(grid: Grid) -> dict:
    return {f.name: getattr(grid, f.name) for f in dataclasses.fields(grid)}


def bitwise_equal(a: Grid, b: Grid) -> None:
    for f in dataclasses.fields(Grid):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            if x.dtype.kind == "f":
                assert np.array_equal(np.isnan(x), np.isnan(y)), f.name
                ok = ~np.isnan(x)
                assert x[ok].tobytes() == y[ok].tobytes(), f.name
            else:
                assert x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y and type(x) is type(y), f.name


# ------------------------------------------------------------------ value semantics
def test_constants_and_defaults():
    assert (NODE_INTERIOR, NODE_BOUNDARY, NODE_CORNER) == (0, 1, 2)
    assert (EDGE_A, EDGE_B, EDGE_BOUNDARY, EDGE_DIAGONAL) == (0, 1, 2, 3)
    g = quad_patch(3)
    assert g.n_nodes == 16 and g.n_edges == 24 and g.n_faces == 9
    assert g.node_roles.dtype == np.int8 and g.edge_roles.dtype == np.int8
    assert g.edges.dtype == np.int64 and g.fixed.dtype == bool
    # fixed defaults to the corners
    assert np.array_equal(np.flatnonzero(g.fixed), [0, 3, 12, 15])
    assert "n_nodes=16" in repr(g)


def test_arrays_read_only_and_frozen():
    g = quad_patch(2)
    for name in ("xyz", "uv", "edges", "node_roles", "node_loops", "boundary_t",
                 "edge_roles", "edge_lines", "fixed"):
        arr = getattr(g, name)
        with pytest.raises(ValueError):
            arr[0] = arr[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.rod_length = 2.0  # type: ignore[misc]


def test_grid_owns_copies_of_inputs():
    g = quad_patch(2)
    xyz = np.array(g.xyz)
    g2 = dataclasses.replace(g, xyz=xyz)
    xyz[0] = 99.0
    assert g2.xyz[0, 0] != 99.0
    assert xyz.flags.writeable


def test_edge_lengths():
    g = quad_patch(3, seed=4)
    i, j = g.edges.T
    expected = np.sqrt(((g.xyz[i] - g.xyz[j]) ** 2).sum(axis=1))
    np.testing.assert_allclose(g.edge_lengths(), expected, rtol=0, atol=1e-15)
    assert g.edge_lengths().shape == (g.n_edges,)


def test_with_positions():
    g = quad_patch(3)
    moved = g.with_positions(g.xyz + [0.0, 0.0, 1.0], g.uv, boundary_t=g.boundary_t * 2)
    np.testing.assert_array_equal(moved.xyz[:, 2], g.xyz[:, 2] + 1.0)
    np.testing.assert_array_equal(moved.edges, g.edges)
    assert moved.faces == g.faces
    np.testing.assert_array_equal(moved.boundary_t, g.boundary_t * 2)
    same_t = g.with_positions(g.xyz, g.uv)
    assert same_t == g
    with pytest.raises(GridError, match="xyz"):
        g.with_positions(g.xyz[:-1], g.uv)
    with pytest.raises(GridError, match="uv"):
        g.with_positions(g.xyz, g.uv[:, :1])


def test_equality():
    g = quad_patch(2)
    assert g == quad_patch(2)
    assert g != quad_patch(2, seed=1)
    assert g != dataclasses.replace(g, rod_length=0.8)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"xyz": np.zeros((16, 2))}, r"xyz must have shape \(n, 3\)"),
        ({"uv": np.zeros((15, 2))}, r"uv must have shape \(16, 2\)"),
        ({"xyz": np.zeros((15, 3))}, r"Grid.xyz and Grid.uv need one row per node, got 15 xyz "
                                     r"rows and 16 uv rows"),
        ({"edges": [[0, 1, 2]]}, r"edges must have shape \(n, 2\)"),
        ({"edges": [[0, 16]]}, r"edges\[0\] = \[0, 16\] refers to a node out of range.*0\.\.15"),
        ({"edges": [[-1, 3]]}, "out of range"),
        ({"edges": [[2, 2]]}, "joins node 2 to itself"),
        ({"edges": [[0.5, 2]]}, "must hold integers"),
        ({"faces": ((0, 1),)}, r"faces\[0\] has 2 nodes"),
        ({"faces": ((0, 1, 99),)}, r"faces\[0\].*out of range"),
        ({"faces": ((0, 1, 1),)}, "repeats a node"),
        ({"node_roles": np.full(16, 3)}, r"node_roles\[0\] = 3 is not a node role"),
        ({"node_roles": np.zeros(15)}, r"node_roles must have shape \(16,\)"),
        ({"rod_length": 0.0}, "rod_length must be finite and > 0"),
        ({"rod_length": float("nan")}, "rod_length"),
        ({"rod_length": "long"}, "rod_length must be a number"),
        ({"fixed": np.zeros(16)}, "fixed must be a boolean array"),
        ({"fixed": np.zeros(3, bool)}, r"fixed must have shape \(16,\)"),
    ],
)
def test_validation_errors(change, match):
    g = quad_patch(3)
    kw = kwargs_of(g)
    if "edges" in change:  # keep per-edge arrays consistent with the new edge list
        m = np.asarray(change["edges"]).shape[0] if np.asarray(change["edges"]).ndim else 0
        kw.update(edge_roles=np.zeros(m, np.int8), edge_lines=np.zeros(m, int))
    kw.update(change)
    with pytest.raises(GridError, match=match):
        Grid(**kw)


def test_non_finite_coordinates():
    g = quad_patch(3)
    xyz = np.array(g.xyz)
    xyz[5, 1] = np.nan
    with pytest.raises(GridError, match="xyz of node 5 is not finite"):
        dataclasses.replace(g, xyz=xyz)
    uv = np.array(g.uv)
    uv[2, 0] = np.inf
    with pytest.raises(GridError, match="uv of node 2 is not finite"):
        dataclasses.replace(g, uv=uv)


def test_duplicate_edges_either_direction():
    g = quad_patch(2)
    e = np.array(g.edges)
    extra = e[4][::-1]
    kw = kwargs_of(g)
    kw.update(edges=np.vstack([e, extra]), edge_roles=np.append(g.edge_roles, EDGE_A),
              edge_lines=np.append(g.edge_lines, 0))
    with pytest.raises(GridError, match=r"edges\[4\] and Grid.edges\[12\] both join nodes"):
        Grid(**kw)


def test_role_consistency():
    g = quad_patch(3)
    interior = int(np.flatnonzero(g.node_roles == NODE_INTERIOR)[0])
    loops = np.array(g.node_loops)
    loops[interior] = 0
    with pytest.raises(GridError, match="interior nodes have loop index -1"):
        dataclasses.replace(g, node_loops=loops)
    loops = np.array(g.node_loops)
    loops[0] = -1
    with pytest.raises(GridError, match="boundary/corner node"):
        dataclasses.replace(g, node_loops=loops)
    t = np.array(g.boundary_t)
    t[interior] = 0.5
    with pytest.raises(GridError, match="interior nodes have boundary_t NaN"):
        dataclasses.replace(g, boundary_t=t)
    t = np.array(g.boundary_t)
    t[1] = np.nan
    with pytest.raises(GridError, match=r"boundary_t\[1\] is nan"):
        dataclasses.replace(g, boundary_t=t)
    er = np.array(g.edge_roles)
    er[0] = 7
    with pytest.raises(GridError, match=r"edge_roles\[0\] = 7 is not an edge role"):
        dataclasses.replace(g, edge_roles=er)
    er = np.array(g.edge_roles)
    er[0] = EDGE_DIAGONAL
    with pytest.raises(GridError, match="diagonals have line index -1"):
        dataclasses.replace(g, edge_roles=er)
    el = np.array(g.edge_lines)
    el[0] = -1
    with pytest.raises(GridError, match="must be the guide-line or loop index"):
        dataclasses.replace(g, edge_lines=el)


# ------------------------------------------------------------------ triangulation
@pytest.mark.parametrize("k", [1, 3, 6])
def test_triangulate_quad_patch_counts(k):
    g = quad_patch(k, seed=k)
    t = g.triangulate()
    assert all(len(f) == 3 for f in t.faces)
    assert t.n_faces == 2 * k * k
    diag = t.edge_roles == EDGE_DIAGONAL
    assert diag.sum() == k * k
    assert t.n_edges == g.n_edges + k * k
    np.testing.assert_array_equal(t.edge_lines[diag], -1)
    np.testing.assert_array_equal(t.edges[: g.n_edges], g.edges)  # existing edges first
    euler = g.n_nodes - g.n_edges + g.n_faces
    assert t.n_nodes - t.n_edges + t.n_faces == euler == 1  # a disc
    # nodes and roles untouched
    np.testing.assert_array_equal(t.xyz, g.xyz)
    np.testing.assert_array_equal(t.node_roles, g.node_roles)
    np.testing.assert_array_equal(t.fixed, g.fixed)
    # triangles keep the counter-clockwise orientation in uv
    tri = np.array(t.faces)
    p = t.uv[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert np.all(signed > 0)
    # triangulating twice changes nothing
    assert t.triangulate() == t


def _worst_angle(xyz, tri):
    p = xyz[list(tri)]
    out = []
    for k in range(3):
        e1, e2 = p[k - 1] - p[k], p[(k + 1) % 3] - p[k]
        out.append(np.arctan2(np.linalg.norm(np.cross(e1, e2)), e1 @ e2))
    return min(out)


def test_every_quad_diagonal_gives_the_larger_smallest_angle():
    g = quad_patch(8, seed=11, jitter=0.8)
    t = g.triangulate()
    diag = {tuple(sorted(e)) for e in t.edges[t.edge_roles == EDGE_DIAGONAL].tolist()}
    assert len(diag) == 64
    chose_02 = shorter_not_best = 0
    for a, b, c, d in g.faces:
        w02 = min(_worst_angle(g.xyz, (a, b, c)), _worst_angle(g.xyz, (a, c, d)))
        w13 = min(_worst_angle(g.xyz, (b, c, d)), _worst_angle(g.xyz, (b, d, a)))
        want = tuple(sorted((a, c))) if w02 > w13 else tuple(sorted((b, d)))
        assert want in diag
        chose_02 += w02 > w13
        l02 = np.linalg.norm(g.xyz[a] - g.xyz[c])
        l13 = np.linalg.norm(g.xyz[b] - g.xyz[d])
        shorter_not_best += (l02 < l13) != (w02 > w13)
    assert 0 < chose_02 < 64  # both kinds occur, so the test can tell them apart
    assert shorter_not_best > 0  # and the rule is not the shortest-diagonal rule


def test_triangulated_rhombi_take_the_short_diagonal():
    # a sheared lattice (rhombi of 70 degrees): the short diagonal is the better split
    n = 4
    ij = np.array([(i, j) for j in range(n + 1) for i in range(n + 1)], float)
    c, s_ = np.cos(np.radians(70)), np.sin(np.radians(70))
    uv = np.stack([ij[:, 0] + c * ij[:, 1], s_ * ij[:, 1]], axis=1)
    xyz = np.column_stack([uv, np.zeros(len(uv))])
    idx = lambda i, j: j * (n + 1) + i  # noqa: E731
    faces = [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1))
             for j in range(n) for i in range(n)]
    edges = sorted({tuple(sorted((f[k], f[(k + 1) % 4]))) for f in faces for k in range(4)})
    g = Grid(xyz=xyz, uv=uv, edges=edges, faces=faces, node_roles=np.zeros(len(uv), np.int8),
             node_loops=np.full(len(uv), -1), boundary_t=np.full(len(uv), np.nan),
             edge_roles=np.zeros(len(edges), np.int8), edge_lines=np.zeros(len(edges), int),
             rod_length=1.0)
    t = g.triangulate()
    lengths = t.edge_lengths()[t.edge_roles == EDGE_DIAGONAL]
    np.testing.assert_allclose(lengths, 2 * np.sin(np.radians(35)), rtol=1e-12)


def test_polygon_faces_along_a_straight_loop_leave_no_sliver():
    # a pentagon cut by a straight loop: nodes 0, 1, 2 lie almost on one line (the loop).
    # The shortest closing chord 0-2 would make the 179.8 degree sliver (0, 1, 2).
    uv = np.array([[0.0, 0.0], [1.0, 0.003], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    xyz = np.column_stack([uv, np.zeros(5)])
    face = (0, 1, 2, 3, 4)
    edges = [(k, (k + 1) % 5) for k in range(5)]
    g = Grid(xyz=xyz, uv=uv, edges=edges, faces=[face], node_roles=np.ones(5, np.int8),
             node_loops=np.zeros(5, int), boundary_t=np.linspace(0, 0.8, 5),
             edge_roles=np.full(5, 2, np.int8), edge_lines=np.zeros(5, int), rod_length=1.0)
    t = g.triangulate()
    assert len(t.faces) == 3
    worst = min(_worst_angle(t.xyz, f) for f in t.faces)
    assert worst > np.radians(25)
    assert (0, 2) not in {tuple(sorted(e)) for e in t.edges.tolist()}


def test_triangulate_tie_broken_by_lowest_node():
    # a flat unit square: both diagonals have length sqrt(2)
    xyz = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    kw = dict(uv=xyz[:, :2], edges=[[0, 1], [1, 2], [2, 3], [3, 0]],
              node_roles=np.full(4, NODE_CORNER), node_loops=np.zeros(4, int),
              boundary_t=np.arange(4.0), edge_roles=np.full(4, EDGE_BOUNDARY),
              edge_lines=np.zeros(4, int), rod_length=1.0)
    # face starting at node 1: diagonals (1, 3) and (2, 0); node 0 is the lowest -> 0-2
    t = Grid(xyz=xyz, faces=((1, 2, 3, 0),), **kw).triangulate()
    assert t.n_edges == 5 and sorted(t.edges[-1].tolist()) == [0, 2]
    # corners in counter-clockwise order are nodes 2, 0, 3, 1: diagonals 2-3 and 0-1
    xyz2 = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0], [1, 1, 0]], float)
    kw2 = dict(kw, uv=xyz2[:, :2], edges=[[2, 0], [0, 3], [3, 1], [1, 2]])
    t2 = Grid(xyz=xyz2, faces=((2, 0, 3, 1),), **kw2).triangulate()
    assert t2.n_edges == 5 and sorted(t2.edges[-1].tolist()) == [0, 1]
    # a tiny difference (well above round-off) is decided by length, against the tie rule
    xyz3 = np.array(xyz2)
    xyz3[3] = [1.0 - 1e-6, 1.0 - 1e-6, 0.0]
    t3 = Grid(xyz=xyz3, faces=((2, 0, 3, 1),), **dict(kw2, uv=xyz3[:, :2])).triangulate()
    assert sorted(t3.edges[-1].tolist()) == [2, 3]


def _polygon_grid(uv: np.ndarray, z: np.ndarray | None = None) -> Grid:
    n = len(uv)
    z = np.zeros(n) if z is None else z
    edges = [[i, (i + 1) % n] for i in range(n)]
    return Grid(xyz=np.column_stack([uv, z]), uv=uv, edges=edges, faces=(tuple(range(n)),),
                node_roles=np.full(n, NODE_BOUNDARY), node_loops=np.zeros(n, int),
                boundary_t=np.arange(n, dtype=float), edge_roles=np.full(n, EDGE_BOUNDARY),
                edge_lines=np.zeros(n, int), rod_length=1.0)


def _shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@pytest.mark.parametrize(
    "ring",
    [
        # an L-shaped hexagon (one reflex vertex)
        [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]],
        # a comb with two notches (octagon, two reflex vertices)
        [[0, 0], [3, 0], [3, 2], [2, 2], [2, 1], [1, 1], [1, 2], [0, 2]],
        # a regular heptagon
        [[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 8)[:-1]],
        # a boundary face with collinear nodes along a straight border
        [[0, 0], [0.5, 0], [1, 0], [1.5, 0], [2, 0], [1, 1]],
    ],
)
def test_triangulate_polygons_by_ear_clipping(ring):
    uv = np.array(ring, float)
    g = _polygon_grid(uv)
    t = g.triangulate()
    n = len(uv)
    assert t.n_faces == n - 2 and all(len(f) == 3 for f in t.faces)
    assert t.n_edges == n + (n - 3)
    tri = np.array(t.faces)
    areas = np.array([_shoelace(uv[f]) for f in tri])
    assert np.all(areas > 0)  # every triangle counter-clockwise and non-degenerate
    assert abs(areas.sum() - _shoelace(uv)) < 1e-12  # they tile the polygon exactly
    assert g.n_nodes - g.n_edges + g.n_faces == t.n_nodes - t.n_edges + t.n_faces


def test_triangulate_clockwise_polygon_keeps_orientation():
    uv = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)[::-1].copy()
    t = _polygon_grid(uv).triangulate()
    areas = np.array([_shoelace(uv[list(f)]) for f in t.faces])
    assert np.all(areas < 0)
    assert abs(areas.sum() - _shoelace(uv)) < 1e-12


def test_triangulate_pentagon_maximises_its_smallest_angle_in_3d():
    # a convex pentagon whose node 3 is lifted far up: the angles are judged in 3D, and the
    # chosen split is the best of the pentagon's five (each a fan from one node)
    uv = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 6)[:-1]])
    z = np.array([0, 0, 0, 5.0, 0])
    g = _polygon_grid(uv, z)
    t = g.triangulate()
    got = min(_worst_angle(t.xyz, f) for f in t.faces)
    fans = [[(k, (k + i) % 5, (k + i + 1) % 5) for i in (1, 2, 3)] for k in range(5)]
    best = max(min(_worst_angle(g.xyz, f) for f in fan) for fan in fans)
    assert got == pytest.approx(best, abs=1e-12)
    flat = _polygon_grid(uv, np.zeros(5)).triangulate()
    lifted = {tuple(sorted(e)) for e in t.edges[t.edge_roles == EDGE_DIAGONAL].tolist()}
    level = {tuple(sorted(e)) for e in flat.edges[flat.edge_roles == EDGE_DIAGONAL].tolist()}
    assert lifted != level  # the lift changes the choice: it is made in 3D, not in uv


# ------------------------------------------------------------------ serialisation
def test_json_round_trip_bit_for_bit():
    g = quad_patch(3, seed=7).triangulate()
    # every role present
    assert set(g.node_roles.tolist()) == {0, 1, 2}
    assert set(g.edge_roles.tolist()) == {0, 1, 2, 3}
    xyz = np.array(g.xyz)
    xyz[0] = [-0.0, 1e-310, 1.0 / 3.0]  # negative zero, a subnormal, a repeating fraction
    xyz[1] = [1e300, -np.pi, np.nextafter(1.0, 2.0)]
    fixed = np.array(g.fixed)
    fixed[5] = True
    g = dataclasses.replace(g, xyz=xyz, fixed=fixed, rod_length=0.1 + 0.2)
    text = g.to_json()
    back = Grid.from_json(text)
    bitwise_equal(g, back)
    assert back == g
    assert np.signbit(back.xyz[0, 0])
    assert Grid.from_json(back.to_json()).to_json() == text
    assert Grid.from_dict(g.to_dict()) == g


def test_json_numbers_are_those_of_the_arrays_bit_for_bit():
    # the floats whose shortest text the writer spells differently from json.dumps (exponent
    # thresholds, subnormals, huge values): any JSON reader must read the same doubles
    rng = np.random.default_rng(3)
    g = quad_patch(4, seed=2).triangulate()
    xyz = rng.normal(0.0, 1.0, g.xyz.shape) * 10.0 ** rng.integers(-9, 18, g.xyz.shape)
    xyz[:4] = [[1e-5, 1e-6, 1e-7], [1.5e-7, 5e-324, -0.0], [1e16, 9.999999999999999e15, 1e22],
               [0.1 + 0.2, 123456789012.5, -2.0]]
    g = dataclasses.replace(g, xyz=xyz, uv=rng.random(g.uv.shape) * 1e-6)
    text = g.to_json()
    data = json.loads(text)
    assert np.array_equal(np.array(data["xyz"]).view(np.int64), xyz.view(np.int64))
    assert np.array_equal(np.array(data["uv"]).view(np.int64), g.uv.view(np.int64))
    expected = json.loads(json.dumps(g.to_dict(), allow_nan=False))
    assert data == expected  # the same numbers, names and nulls as to_dict's
    bt = np.array([np.nan if v is None else v for v in data["boundary_t"]])
    assert np.array_equal(np.isnan(bt), np.isnan(g.boundary_t))
    assert np.array_equal(bt[~np.isnan(bt)].view(np.int64),
                          g.boundary_t[~np.isnan(g.boundary_t)].view(np.int64))
    assert type(data["edges"][0][0]) is int and type(data["fixed"][0]) is bool
    pretty = g.to_json(indent=2)
    assert pretty.count("\n") > g.n_nodes and json.loads(pretty) == data
    with pytest.raises(GridError, match="indent must be None or 2, got 4"):
        g.to_json(indent=4)


@pytest.mark.parametrize("rows", [1, 3, 16])
def test_json_written_in_runs_of_rows_is_the_text_of_one_call(rows, monkeypatch, tmp_path):
    """Long arrays are written in runs of ``_JSON_ROWS`` rows (the arrays here longer than
    the runs): the same bytes as orjson's text of the whole layout in one call, and the
    ``.json`` writer's file the same bytes again."""
    import orjson

    import gridkit.grid as grid_module
    from gridkit import exchange

    g = quad_patch(4, seed=5).triangulate()
    assert np.isnan(np.asarray(g.boundary_t)).any() and g.n_nodes > 16
    whole = orjson.dumps(g.to_dict())  # one call, from lists (NaN written null)
    monkeypatch.setattr(grid_module, "_JSON_ROWS", rows)
    pieces = g._json_pieces()
    assert len(pieces) > g.n_nodes // rows  # the arrays were cut
    assert b"".join(pieces) == whole == g.to_json().encode()
    exchange.write(g, tmp_path / "grid.json")
    assert (tmp_path / "grid.json").read_bytes() == whole


def test_json_layout():
    g = quad_patch(2).triangulate()
    d = json.loads(g.to_json())
    assert d["format"] == "gridkit.grid/1" and d["units"] == "m"
    assert d["rod_length"] == 0.7
    assert d["node_roles"][0] == "corner"
    assert set(d["node_roles"]) == {"interior", "boundary", "corner"}
    assert set(d["edge_roles"]) == {"a", "b", "boundary", "diagonal"}
    interior = g.node_roles == NODE_INTERIOR
    assert all(d["boundary_t"][i] is None for i in np.flatnonzero(interior))
    assert d["edges"][0] == g.edges[0].tolist()
    assert d["faces"][0] == list(g.faces[0])
    assert d["fixed"][0] is True
    assert "NaN" not in g.to_json()
    assert len(d["xyz"]) == g.n_nodes and len(d["xyz"][0]) == 3


def test_empty_grid_round_trip():
    g = Grid(xyz=np.zeros((0, 3)), uv=np.zeros((0, 2)), edges=np.zeros((0, 2), int), faces=(),
             node_roles=[], node_loops=[], boundary_t=[], edge_roles=[], edge_lines=[],
             rod_length=1.0)
    back = Grid.from_json(g.to_json())
    assert back == g and back.xyz.shape == (0, 3) and back.edges.shape == (0, 2)
    assert back.triangulate() == g


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d.update(format="gridkit.grid/2"), "format 'gridkit.grid/2'; expected"),
        (lambda d: d.pop("format"), "format None; expected 'gridkit.grid/1'"),
        (lambda d: d.pop("edges"), "missing key.*edges"),
        (lambda d: d.pop("fixed"), "missing key.*fixed"),
        (lambda d: d.update(colour="red"), "unknown key.*colour"),
        (lambda d: d.update(units="mm"), "units 'mm'"),
        (lambda d: d["node_roles"].__setitem__(0, "corners"), r"node_roles\[0\] = 'corners'"),
        (lambda d: d["edge_roles"].__setitem__(2, "c"), r"edge_roles\[2\] = 'c' is not a role"),
        (lambda d: d["edges"].__setitem__(0, [0, 999]), "out of range"),
        (lambda d: d["edges"].__setitem__(0, [0, "1"]), "edges"),
        (lambda d: d["xyz"].__setitem__(0, [0, 1]), "xyz"),
        (lambda d: d["xyz"].__setitem__(0, None), r"xyz\[0\] must be a list of numbers"),
        (lambda d: d["fixed"].__setitem__(0, 1), "'fixed' must be a list of true/false"),
        (lambda d: d["faces"].__setitem__(0, [0, 1.5, 2]), "'faces'"),
        (lambda d: d.update(rod_length="2"), "rod_length"),
        (lambda d: d.update(node_loops=3), "node_loops"),
        (lambda d: d["boundary_t"].__setitem__(0, "x"), "boundary_t"),
    ],
)
def test_from_dict_errors(mutate, match):
    d = quad_patch(2).triangulate().to_dict()
    mutate(d)
    with pytest.raises(GridError, match=match):
        Grid.from_dict(d)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2, 3]", "must be a JSON object"),
        ('{"format": "gridkit.grid/1", "x": NaN}', "contains NaN"),
        ("", "not valid JSON"),
    ],
)
def test_from_json_errors(text, match):
    with pytest.raises(GridError, match=match):
        Grid.from_json(text)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, finite, finite), min_size=3, max_size=12),
       st.floats(min_value=1e-6, max_value=1e6))
def test_round_trip_random_floats(rows, rod):
    data = np.array(rows)
    n = len(data)
    edges = [[i, i + 1] for i in range(n - 1)]
    g = Grid(xyz=data[:, :3], uv=data[:, 3:], edges=edges, faces=((0, 1, 2),),
             node_roles=np.full(n, NODE_BOUNDARY), node_loops=np.arange(n),
             boundary_t=data[:, 0], edge_roles=np.full(n - 1, EDGE_A),
             edge_lines=np.arange(n - 1), rod_length=rod)
    bitwise_equal(g, Grid.from_json(g.to_json()))


def test_faces_accept_arrays_and_normalise_to_int_tuples():
    g = quad_patch(2)
    as_array = dataclasses.replace(g, faces=np.array(g.faces, dtype=np.int32))
    assert as_array.faces == g.faces
    assert all(type(i) is int for face in as_array.faces for i in face)
    as_lists = dataclasses.replace(g, faces=[list(f) for f in g.faces])
    assert as_lists == g
    with pytest.raises(GridError, match=r"faces\[1\] must be a flat sequence of integer"):
        dataclasses.replace(g, faces=[g.faces[0], (0, 1, (2, 3))])
    with pytest.raises(GridError, match=r"faces\[0\] is not a sequence"):
        dataclasses.replace(g, faces=[5])
    with pytest.raises(GridError, match="faces must be a sequence"):
        dataclasses.replace(g, faces="0 1 2")
    with pytest.raises(GridError, match=r"faces\[0\] must be a flat sequence of integer"):
        dataclasses.replace(g, faces=[(True, False, True)])


@pytest.mark.parametrize(
    "ring",
    [
        # node 1 lies on the segment 0-2 (a boundary node on a straight border): a-c would give
        # a flat triangle, so b-d must be taken although a-c is shorter in 3D
        [[0, 0], [0.5, 0], [1, 0], [0.2, 3.0]],
        # a dart (non-convex at node 2): only the diagonal through the reflex node is valid
        [[0, 0], [2, -1], [0.6, 0.0], [2, 1]],
    ],
)
def test_triangulate_quad_takes_the_diagonal_that_keeps_both_triangles(ring):
    uv = np.array(ring, float)
    t = _polygon_grid(uv).triangulate()
    areas = np.array([_shoelace(uv[list(f)]) for f in t.faces])
    assert t.n_faces == 2 and np.all(areas > 0)
    assert abs(areas.sum() - _shoelace(uv)) < 1e-12
