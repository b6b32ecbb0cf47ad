"""Tests of gridkit.generation: invariants of generated grids, patterns, errors."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from plane_checks import polyline_distance
from scipy.spatial import cKDTree
from surfaces import height_surface, uneven_surface

from gridkit.errors import GenerateError, GuideError
from gridkit.flattening import flatten
from gridkit.generation import generate
from gridkit.grid import (
    EDGE_A,
    EDGE_B,
    EDGE_BOUNDARY,
    NODE_BOUNDARY,
    NODE_CORNER,
    NODE_INTERIOR,
    Grid,
)
from gridkit.guides import (
    SMOOTHING_LADDER,
    Guide,
    GuideFoldError,
    GuideSmoothingWarning,
    advance,
    flat_length,
)
from gridkit.metrics import ValidityLimits, validity
from gridkit.nurbs import NurbsCurve
from gridkit.trim import TrimmedSurface


# ----------------------------------------------------------------------------------------
# fixtures
# ----------------------------------------------------------------------------------------
# ----------------------------------------------------------------------------------------
# the invariant checker
# ----------------------------------------------------------------------------------------
def check_grid(grid: Grid, trimmed: TrimmedSurface, rod: float, tol: float = 0.3) -> None:
    """Assert every invariant of issue 4 on one generated grid."""
    surface = trimmed.surface
    n = grid.n_nodes
    assert n > 0 and grid.n_edges > 0
    # nodes are surface points: exactly surface(uv), and within 1e-6 m by closest points
    np.testing.assert_array_equal(grid.xyz, surface.evaluate(grid.uv))
    _, _, dist = surface.closest_points(grid.xyz, uv0=grid.uv)
    assert np.max(dist) < 1e-6
    # inside the trimmed domain or on its boundary; none in a hole
    assert np.all(trimmed.contains(grid.uv, tolerance=1e-7))
    # boundary nodes exactly on their loop curves
    loops = trimmed.loops
    on = grid.node_roles != NODE_INTERIOR
    for li, loop in enumerate(loops):
        sel = np.flatnonzero(on & (grid.node_loops == li))
        np.testing.assert_allclose(grid.uv[sel], loop.evaluate(grid.boundary_t[sel]),
                                   atol=1e-12, rtol=0)
    # no duplicate nodes
    assert not cKDTree(grid.xyz).query_pairs(1e-6)
    # no member shorter than the merge tolerance (members between two loops excepted, which
    # the merge cannot remove; the fixtures keep loops far apart)
    length = grid.edge_lengths()
    assert np.min(length) >= tol * rod * (1 - 1e-9), np.min(length)
    # no two members crossing in uv, except at shared nodes
    e = grid.edges
    segs = shapely.linestrings(np.stack([grid.uv[e[:, 0]], grid.uv[e[:, 1]]], axis=1))
    tree = shapely.STRtree(segs)
    i, j = tree.query(segs, predicate="intersects")
    pair = i < j
    i, j = i[pair], j[pair]
    share = ((e[i, 0] == e[j, 0]) | (e[i, 0] == e[j, 1]) | (e[i, 1] == e[j, 0])
             | (e[i, 1] == e[j, 1]))
    assert not np.any(~share), f"{np.sum(~share)} crossing member pairs"
    # shared-node pairs may touch only at that node
    inter = shapely.intersection(segs[i[share]], segs[j[share]])
    assert np.all(shapely.get_type_id(inter) == 0)          # a point
    # every loop framed end to end: boundary members join consecutive nodes along the loop
    for li in range(len(loops)):
        sel = np.flatnonzero(on & (grid.node_loops == li))
        assert sel.size >= 3
        ids = sel[np.argsort(grid.boundary_t[sel], kind="stable")]
        expect = {frozenset(p) for p in zip(ids, np.roll(ids, -1), strict=True)}
        mine = {frozenset(p) for p in e[(grid.edge_roles == EDGE_BOUNDARY)
                                        & (grid.edge_lines == li)].tolist()}
        assert mine == expect
    # faces: counter-clockwise in uv
    for face in grid.faces:
        p = grid.uv[list(face)]
        area = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        assert area > 0


def grid_line_spacing(grid: Grid, flattening, rod: float) -> np.ndarray:
    """Relative error of the flat distance from interior nodes on line i of a family to the
    members of line i + 1, away from the boundaries (merging moves nodes there)."""
    flat = flattening.to_flat(grid.uv)
    e = grid.edges
    boundary = flat[grid.node_roles != NODE_INTERIOR]
    far = cKDTree(boundary).query(flat)[0] > 2.5 * rod
    inner = np.all(grid.node_roles[e] == NODE_INTERIOR, axis=1)
    err = []
    for role in (EDGE_A, EDGE_B):
        sel = grid.edge_roles == role
        lines = grid.edge_lines[sel]
        for i in np.unique(lines):
            mine = e[sel][lines == i]
            nxt = e[sel & inner][grid.edge_lines[sel & inner] == i + 1]
            if nxt.size == 0:
                continue
            nodes = np.unique(mine)
            nodes = nodes[far[nodes] & (grid.node_roles[nodes] == NODE_INTERIOR)]
            if nodes.size == 0:
                continue
            other = shapely.multilinestrings(np.stack([flat[nxt[:, 0]], flat[nxt[:, 1]]], 1))
            d = shapely.distance(shapely.points(flat[nodes]), other)
            d = d[d < 1.5 * rod]                    # where line i + 1 runs alongside
            err.append(np.abs(d / rod - 1))
    return np.concatenate(err) if err else np.zeros(0)


def family_spacing(trimmed: TrimmedSurface, flattening, guide, rod: float) -> np.ndarray:
    """Relative spacing error of consecutive lines over the flattened domain."""
    loops = flattening.loops_flat()
    pts = np.concatenate(loops)
    region = (*pts.min(axis=0), *pts.max(axis=0))
    poly = shapely.Polygon(loops[0], loops[1:])
    guide = guide if isinstance(guide, Guide) else Guide(guide)
    fam = advance(guide.to_flat(flattening), rod, region, domain=poly)
    err = []
    lines = fam.polylines()
    for a, b in zip(lines[:-1], lines[1:], strict=True):
        inside = shapely.contains_xy(poly, b[:, 0], b[:, 1])
        if inside.any():
            d = shapely.distance(shapely.points(b[inside]), shapely.LineString(a))
            err.append(np.abs(d / rod - 1))
    return np.concatenate(err) if err else np.zeros(0)


# ----------------------------------------------------------------------------------------
# exact small cases
# ----------------------------------------------------------------------------------------
def test_quad_on_a_plane_is_the_regular_lattice() -> None:
    trimmed = TrimmedSurface(height_surface(20.0, 10.0))
    # guides through x = 9 m and y = 5 m: lines x = 1, 3, .., 19 and y = 1, 3, .., 9
    gu = np.array([[0.45, 0.1], [0.45, 0.9]])
    gv = np.array([[0.1, 0.5], [0.9, 0.5]])
    grid = generate(trimmed, [gu, gv], 2.0)
    check_grid(grid, trimmed, 2.0)
    roles = np.bincount(grid.node_roles, minlength=3)
    assert roles[NODE_INTERIOR] == 50
    assert roles[NODE_BOUNDARY] == 30
    assert roles[NODE_CORNER] == 4
    e = grid.edges
    inner = np.all(grid.node_roles[e] == NODE_INTERIOR, axis=1)
    np.testing.assert_allclose(grid.edge_lengths()[inner], 2.0, rtol=1e-6)
    line = (grid.edge_roles != EDGE_BOUNDARY) & ~inner     # last member to the boundary: 1 m
    np.testing.assert_allclose(grid.edge_lengths()[line], 1.0, rtol=1e-6)
    assert len(grid.faces) == 66                       # 11 x 6 cells
    assert set(np.unique(grid.edge_roles).tolist()) == {EDGE_A, EDGE_B, EDGE_BOUNDARY}


def test_line_on_the_boundary_is_not_doubled() -> None:
    # guide x = 10 m with l = 2: lines x = 0 and x = 20 run along the boundary
    trimmed = TrimmedSurface(height_surface(20.0, 10.0))
    grid = generate(trimmed, [np.array([[0.5, 0.1], [0.5, 0.9]]),
                              np.array([[0.1, 0.5], [0.9, 0.5]])], 2.0)
    check_grid(grid, trimmed, 2.0)


def test_single_family_on_a_plane() -> None:
    trimmed = TrimmedSurface(height_surface(20.0, 10.0))
    grid = generate(trimmed, np.array([[0.1, 0.5], [0.9, 0.5]]), 2.0)
    check_grid(grid, trimmed, 2.0)
    a = grid.edge_roles == EDGE_A
    b = grid.edge_roles == EDGE_B
    # five lines y = 1..9, each divided into 10 pieces; rungs 2 m long between them
    assert np.sum(a) == 50
    np.testing.assert_allclose(grid.edge_lengths()[a], 2.0, rtol=1e-6)
    rung = grid.edge_lengths()[b]
    # 4 x 11 rungs, of which the 8 at the two ends run along the boundary and stay
    # boundary members; the 9 inner points of the outer lines y = 1 and y = 9 are joined to
    # the boundary nodes 1 m away, so every face is a 1 x 2 m or 2 x 2 m quadrilateral
    assert np.sum(np.abs(rung - 2.0) < 1e-6) == 36
    assert np.sum(np.abs(rung - 1.0) < 1e-6) == 18
    assert rung.size == 54
    assert len(grid.faces) == 60 and all(len(f) == 4 for f in grid.faces)


def test_tangency_is_not_a_crossing() -> None:
    # a 4 m hole centred in a 20 m plane; lines y = 10 +- 2k touch it at (10, 14), (10, 6).
    # Single family without merging, so that the trimming alone is seen: the tangent lines
    # are not cut at the hole and are divided into 10 equal members from x = 0 to x = 20.
    trimmed = TrimmedSurface(height_surface(20.0, 20.0),
                             holes=(NurbsCurve.circle([0.5, 0.5], 0.2),))
    grid = generate(trimmed, [np.array([[0.1, 0.5], [0.9, 0.5]])], 2.0, merge_tolerance=0.0)
    check_grid(grid, trimmed, 2.0, tol=0.0)
    xyz = grid.xyz
    for y in (14.0, 6.0):
        a = (np.abs(xyz[grid.edges][:, :, 1] - y) < 1e-4).all(axis=1)
        a &= grid.edge_roles == EDGE_A
        assert np.sum(a) == 10 and len(set(grid.edge_lines[a].tolist())) == 1
        x = np.sort(np.sort(xyz[grid.edges[a]][:, :, 0], axis=1), axis=0)
        np.testing.assert_allclose(x[:, 0], np.arange(0.0, 20.0, 2.0), atol=1e-6)
        np.testing.assert_allclose(x[:, 1], np.arange(2.0, 22.0, 2.0), atol=1e-6)
    # with the default merging the grid stays valid (nodes near the hole join its frame)
    check_grid(generate(trimmed, [np.array([[0.1, 0.5], [0.9, 0.5]])], 2.0), trimmed, 2.0)


def test_guides_given_as_guide_objects_in_every_space() -> None:
    surface = height_surface(30.0, 20.0, a=-0.01, b=0.008)
    trimmed = TrimmedSurface(surface, holes=(NurbsCurve.circle([0.5, 0.5], 0.15),))
    fl = flatten(trimmed)
    uv = np.column_stack([np.linspace(0.1, 0.9, 30), np.full(30, 0.3)])
    sketch = Guide(surface.evaluate(uv), space="xyz")
    flat = Guide(fl.to_flat(np.array([[0.3, 0.1], [0.35, 0.9]])), space="flat")
    grid = generate(trimmed, [sketch, flat], 1.5, flattening=fl)
    check_grid(grid, trimmed, 1.5)


def test_xyz_guide_off_the_surface_is_checked_against_its_tolerance() -> None:
    surface = height_surface(30.0, 20.0, a=-0.01, b=0.008)
    trimmed = TrimmedSurface(surface)
    fl = flatten(trimmed, (16, 16))
    uv = np.column_stack([np.linspace(0.1, 0.9, 30), np.full(30, 0.3)])
    xyz = surface.evaluate(uv)
    normal = surface.normals(uv)
    lifted = xyz.copy()
    lifted[7] += 0.05 * normal[7]  # one sketched point 5 cm off the surface
    other = np.array([[0.3, 0.1], [0.35, 0.9]])
    with pytest.raises(GuideError, match=r"guide 0: Guide \(xyz\) point 7 .* is 0\.05 m from "
                                         r"the surface; .*tolerance=0\.01 m"):
        generate(trimmed, [Guide(lifted, space="xyz"), other], 1.5, flattening=fl)
    # a looser tolerance accepts the same sketch, and gives the grid of the points on the
    # surface up to the 5 cm bump
    loose = generate(trimmed, [Guide(lifted, space="xyz", tolerance=0.1), other], 1.5,
                     flattening=fl)
    check_grid(loose, trimmed, 1.5)
    assert Guide(lifted, space="xyz", tolerance=0.1) != Guide(lifted, space="xyz")
    for bad in (0, -1.0, float("nan"), "1cm", True):
        with pytest.raises(GuideError,
                           match=r"Guide tolerance must be (a number|finite and > 0) \(m\)"):
            Guide(lifted, space="xyz", tolerance=bad)


def test_flattening_must_be_a_flattening() -> None:
    trimmed = TrimmedSurface(height_surface(30.0, 20.0, a=-0.01, b=0.008))
    guides = [np.array([[0.1, 0.1], [0.9, 0.9]]), np.array([[0.1, 0.9], [0.9, 0.1]])]
    for bad in ("x", 5, trimmed):
        with pytest.raises(GenerateError, match=f"flattening must be a Flattening .* got "
                                                f"{type(bad).__name__}"):
            generate(trimmed, guides, 1.5, flattening=bad)
    with pytest.raises(GuideError, match="flattening must be a Flattening"):
        Guide(guides[0]).to_flat(trimmed)


def test_round_hole_quad_and_triangle() -> None:
    surface = height_surface(40.0, 30.0, a=-0.004, b=-0.006)
    hole = NurbsCurve.circle([0.5, 0.5], 0.2)
    trimmed = TrimmedSurface(surface, holes=(hole,))
    guides = [np.array([[0.2, 0.2], [0.8, 0.8]]), np.array([[0.2, 0.8], [0.8, 0.2]])]
    grid = generate(trimmed, guides, 1.5)
    check_grid(grid, trimmed, 1.5)
    assert np.any(grid.node_loops == 1)
    # without merging, lines passing close to boundary crossings leave short rods; the
    # default merge removes every member under 0.3 l and keeps boundary nodes on the loops
    raw = generate(trimmed, guides, 1.5, merge_tolerance=0.0)
    assert np.sum(raw.edge_lengths() < 0.45) > 0
    assert np.sum(grid.edge_lengths() < 0.45) == 0
    assert grid.n_nodes < raw.n_nodes
    tri = generate(trimmed, guides, 1.5, pattern="triangle")
    assert tri.n_nodes == grid.n_nodes
    assert all(len(f) == 3 for f in tri.faces)


def test_guide_spaces_agree() -> None:
    surface = height_surface(30.0, 20.0, a=-0.01, b=-0.01)
    trimmed = TrimmedSurface(surface)
    fl = flatten(trimmed)
    uv = np.array([[0.2, 0.3], [0.8, 0.6]])
    flat_a = Guide(uv, "uv").to_flat(fl)
    xyz = surface.evaluate(np.column_stack([np.linspace(0.2, 0.8, 20),
                                            np.linspace(0.3, 0.6, 20)]))
    flat_b = Guide(xyz, "xyz").to_flat(fl)
    flat_c = Guide(fl.to_flat(np.column_stack([np.linspace(0.2, 0.8, 40),
                                               np.linspace(0.3, 0.6, 40)])), "flat").to_flat(fl)
    probe = flat_a.evaluate(np.linspace(*flat_a.domain, 50))
    for other in (flat_b, flat_c):
        d = shapely.distance(shapely.points(probe),
                             shapely.LineString(other.evaluate(np.linspace(*other.domain, 400))))
        assert np.max(d) < 1e-2


def test_corners_of_a_polygon_outline_are_corner_nodes() -> None:
    trimmed = TrimmedSurface.from_uv(height_surface(30.0, 30.0),
                                     outer=np.array([[0.1, 0.1], [0.9, 0.2], [0.7, 0.9],
                                                     [0.2, 0.7]]))
    grid = generate(trimmed, [np.array([[0.3, 0.5], [0.7, 0.5]]),
                              np.array([[0.5, 0.3], [0.5, 0.7]])], 2.0)
    check_grid(grid, trimmed, 2.0)
    corners = grid.uv[grid.node_roles == NODE_CORNER]
    assert corners.shape[0] == 4
    np.testing.assert_allclose(np.sort(corners[:, 0]), [0.1, 0.2, 0.7, 0.9], atol=1e-12)
    assert np.all(grid.fixed == (grid.node_roles == NODE_CORNER))


# ----------------------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def roof() -> tuple[TrimmedSurface, object]:
    surface = height_surface(70.0, 100.0, a=-0.003, b=-0.002)
    trimmed = TrimmedSurface(surface, holes=(NurbsCurve.circle([0.5, 0.5], 0.2),))
    return trimmed, flatten(trimmed)


GU = np.array([[0.1, 0.1], [0.9, 0.9]])
GV = np.array([[0.1, 0.9], [0.9, 0.1]])


@pytest.mark.parametrize("rod", [0.0, -1.0, float("nan"), float("inf"), "abc", None, True])
def test_bad_rod_length(roof, rod) -> None:
    trimmed, fl = roof
    with pytest.raises(GenerateError, match="rod_length"):
        generate(trimmed, [GU, GV], rod, flattening=fl)


def test_absurdly_small_rod_length_is_refused_before_work(roof) -> None:
    trimmed, fl = roof
    with pytest.raises(GenerateError, match="max_nodes"):
        generate(trimmed, [GU, GV], 1e-3, flattening=fl)
    with pytest.raises(GenerateError, match="max_nodes"):
        generate(trimmed, [GU, GV], 2.0, flattening=fl, max_nodes=100)
    with pytest.raises(GenerateError, match="max_nodes"):
        generate(trimmed, [GU, GV], 1e-200, flattening=fl)
    with pytest.raises(GenerateError, match="larger than the trimmed domain"):
        generate(trimmed, [GU, GV], 1e300, flattening=fl)


def test_bad_guides(roof) -> None:
    trimmed, fl = roof
    with pytest.raises(GuideError, match="degenerate"):
        generate(trimmed, [np.array([[0.3, 0.3], [0.3, 0.3]]), GV], 2.0, flattening=fl)
    with pytest.raises(GuideError, match="outside the surface's uv domain"):
        generate(trimmed, [np.array([[1.5, 1.5], [2.0, 3.0]]), GV], 2.0, flattening=fl)
    with pytest.raises(GuideError, match="entirely outside the trimmed domain"):
        generate(trimmed, [np.array([[0.45, 0.45], [0.55, 0.55]]), GV], 2.0, flattening=fl)
    with pytest.raises(GuideError, match="one or two guides"):
        generate(trimmed, [GU, GV, GU], 2.0, flattening=fl)
    with pytest.raises(GuideError, match="parallel"):
        generate(trimmed, [GU, GU + 0.05], 2.0, flattening=fl)
    tight = NurbsCurve.circle([0.3, 0.3], 0.02)
    with pytest.raises(GuideError, match="folds on itself"):
        generate(trimmed, [tight, GV], 2.0, flattening=fl)


def test_bad_options(roof) -> None:
    trimmed, fl = roof
    with pytest.raises(GenerateError, match="pattern"):
        generate(trimmed, [GU, GV], 2.0, pattern="hex", flattening=fl)
    with pytest.raises(GenerateError, match="merge_tolerance"):
        generate(trimmed, [GU, GV], 2.0, merge_tolerance=0.7, flattening=fl)
    with pytest.raises(GenerateError, match="max_nodes"):
        generate(trimmed, [GU, GV], 2.0, max_nodes=0, flattening=fl)


def test_bare_surface_and_foreign_flattening(roof) -> None:
    trimmed, fl = roof
    surface = height_surface(20.0, 10.0)
    grid = generate(surface, [GU, GV], 2.0)
    check_grid(grid, TrimmedSurface(surface), 2.0)
    with pytest.raises(GenerateError, match="another surface"):
        generate(surface, [GU, GV], 2.0, flattening=fl)
    with pytest.raises(GenerateError, match="TrimmedSurface"):
        generate("roof", [GU, GV], 2.0)


def test_generation_is_deterministic(roof) -> None:
    trimmed, fl = roof
    a = generate(trimmed, [GU, GV], 3.0, flattening=fl)
    b = generate(trimmed, [GU, GV], 3.0, flattening=fl)
    assert a == b


def test_what_regenerations_share_is_kept_with_the_surface() -> None:
    """The flattening generate makes, and the loops sampled in it, are made once per trimmed
    surface (and per resolution / method); the grids are those of a fresh surface."""
    surface = height_surface(70.0, 100.0, a=-0.003, b=-0.002)

    def fresh() -> TrimmedSurface:
        return TrimmedSurface(surface, holes=(NurbsCurve.circle([0.5, 0.5], 0.2),))

    trimmed = fresh()
    first = generate(trimmed, [GU, GV], 3.0)
    again = generate(trimmed, [GU, GV], 4.0)
    assert again.report.flattening is first.report.flattening        # flattened once
    assert again == generate(fresh(), [GU, GV], 4.0)
    assert first == generate(fresh(), [GU, GV], 3.0)
    coarse = generate(trimmed, [GU, GV], 3.0, resolution=(24, 24))
    assert coarse.report.flattening is not first.report.flattening
    assert coarse.report.flattening.resolution == (24, 24)
    assert coarse == generate(fresh(), [GU, GV], 3.0, resolution=(24, 24))
    other = flatten(trimmed, resolution=(30, 30))                   # loops of another flattening
    assert generate(trimmed, [GU, GV], 3.0, flattening=other) == generate(
        fresh(), [GU, GV], 3.0, flattening=other)
    loops = trimmed._memo(("coarse loops", id(other)), other, list)
    assert loops and not loops[0].flat.flags.writeable               # kept values are frozen


# ----------------------------------------------------------------------------------------
# property-based: random surfaces, outlines with holes, guide directions
# ----------------------------------------------------------------------------------------
@st.composite
def scenes(draw):
    width = draw(st.floats(20.0, 40.0))
    depth = draw(st.floats(20.0, 40.0))
    a = draw(st.floats(-0.015, 0.015))
    b = draw(st.floats(-0.015, 0.015))
    c = draw(st.floats(-0.008, 0.008))
    rod = draw(st.floats(1.5, 3.0))
    outline = draw(st.sampled_from(["domain", "ellipse", "polygon"]))
    if outline == "domain":
        outer = None
        outer_shape = shapely.box(0, 0, 1, 1)
    elif outline == "ellipse":
        outer = NurbsCurve.circle([0.5, 0.5], 0.45)
        ang = np.linspace(0, 2 * np.pi, 200, endpoint=False)
        outer_shape = shapely.Polygon(np.column_stack([0.5 + 0.45 * np.cos(ang),
                                                       0.5 + 0.45 * np.sin(ang)]))
    else:
        k = draw(st.integers(5, 7))
        radii = draw(st.lists(st.floats(0.35, 0.45), min_size=k, max_size=k))
        ang = np.linspace(0, 2 * np.pi, k, endpoint=False) + draw(st.floats(0, 1))
        outer = np.column_stack([0.5 + np.array(radii) * np.cos(ang),
                                 0.5 + np.array(radii) * np.sin(ang)])
        outer_shape = shapely.Polygon(outer)
    n_holes = draw(st.integers(0, 2))
    holes = []
    shapes = []
    scale = min(width, depth)
    for _ in range(n_holes):
        cx = draw(st.floats(0.25, 0.75))
        cy = draw(st.floats(0.25, 0.75))
        r = draw(st.floats(0.06, 0.14))
        if draw(st.booleans()):
            disc = shapely.Point(cx, cy).buffer(r, 64)
            hole = NurbsCurve.circle([cx, cy], r)
        else:                                   # a polygon hole with sharp corners
            k = draw(st.integers(3, 6))
            ang = np.linspace(0, 2 * np.pi, k, endpoint=False) + draw(st.floats(0, 1))
            hole = np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)])
            disc = shapely.Polygon(hole)
        clearance = 2.5 * rod / scale
        assume(outer_shape.buffer(-clearance).contains(disc))
        assume(all(disc.distance(s) > clearance for s in shapes))
        shapes.append(disc)
        holes.append(hole)
    theta = draw(st.floats(0.0, np.pi))
    phi = draw(st.floats(np.radians(50), np.radians(130)))
    bow = draw(st.sampled_from([0.0, 0.0, -0.05, 0.05]))
    two = draw(st.booleans())
    return width, depth, a, b, c, rod, outer, holes, theta, phi, bow, two


def _guide(theta: float, bow: float = 0.0):
    d = 0.3 * np.array([np.cos(theta), np.sin(theta)])
    if bow == 0.0:
        return np.array([[0.5, 0.5] - d, [0.5, 0.5] + d])
    n = bow * np.array([-np.sin(theta), np.cos(theta)])
    return NurbsCurve.interpolate(np.array([[0.5, 0.5] - d, [0.5, 0.5] + n, [0.5, 0.5] + d]),
                                  degree=2)


def _shallowest_crossing(surface, theta: float, phi: float, bow: float) -> float:
    """The smallest angle (deg, folded into [0, 90]) on ``surface`` between the tangents of
    guide ``_guide(theta, bow)`` (its offsets are parallel to it) and the straight direction
    ``theta + phi``, both pushed through the surface's first derivatives along the guide."""
    curve = _guide(theta, bow)
    if isinstance(curve, np.ndarray):
        curve = NurbsCurve.polyline(curve)
    lo, hi = curve.domain
    t = np.linspace(lo, hi, 201)
    uv = curve.evaluate(t)
    d_uv = curve.derivatives(t, 1)[:, 1]
    other = np.array([np.cos(theta + phi), np.sin(theta + phi)])
    ders = surface.derivatives(uv, 1)
    su, sv = ders[:, 1, 0], ders[:, 0, 1]
    first = su * d_uv[:, :1] + sv * d_uv[:, 1:]
    second = su * other[0] + sv * other[1]
    cos = np.abs(np.sum(first * second, axis=1)) / (
        np.linalg.norm(first, axis=1) * np.linalg.norm(second, axis=1))
    return float(np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))).min())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much,
                                                                 HealthCheck.too_slow])
@given(scenes())
def test_random_scenes_satisfy_every_invariant(scene) -> None:
    width, depth, a, b, c, rod, outer, holes, theta, phi, bow, two = scene
    surface = height_surface(width, depth, a, b, c)
    trimmed = TrimmedSurface.from_uv(surface, outer=outer, holes=holes)
    fl = flatten(trimmed)
    guides = [_guide(theta, bow), _guide(theta + phi)] if two else [_guide(theta, bow)]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuideSmoothingWarning)
            grid = generate(trimmed, guides, rod, flattening=fl)
            report = grid.report
    except GuideError as exc:
        message = str(exc)
        if "folds on itself" in message:
            # a bowed guide may legitimately fold over a large domain; that must be reported
            assert bow != 0.0, message
            return
        # the other documented refusal (issue 13 item 4): the lines cross on the surface
        # under the quad faces' hard minimum. uv directions 50-130 deg apart can cross far
        # more shallowly on a long plane (u and v scaled by width and depth), and a bowed
        # guide turns its family further. The angle named must be under the limit and no
        # shallower than the two families' shallowest crossing on the surface, found here
        # from the guides' own tangents (on a plane the flattening keeps angles).
        found = re.search(r"cross at ([0-9.]+) deg on the surface", message)
        assert found, message
        angle = float(found.group(1))
        assert angle < ValidityLimits().min_quad_angle_deg, message
        assert two, message
        if a == b == c == 0.0:
            assert angle >= _shallowest_crossing(surface, theta, phi, bow) - 1.0, message
        return
    check_grid(grid, trimmed, rod)
    # the family of the guide that was advanced (smoothed when it folded as mapped)
    first = Guide(report.flat_guides[0], space="flat")
    err = family_spacing(trimmed, fl, first, rod)
    assert err.size and np.max(err) < 0.01
    tri = generate(trimmed, guides, rod, pattern="triangle", flattening=fl)
    # every face a triangle, but for a cell kept where no split of it meets the contract
    # (generation._keep_cells, documented): such a cell has no node the quad grid lacks
    kept = [f for f in tri.faces if len(f) != 3]
    assert len(kept) <= 2, kept
    quad_nodes = {tuple(p) for p in np.round(np.asarray(grid.xyz), 9)}
    assert all(tuple(np.round(np.asarray(tri.xyz)[v], 9)) in quad_nodes
               for f in kept for v in f), kept
    check_grid(tri, trimmed, rod)
    if two and bow == 0.0:
        # the quad grid's own lines: interior nodes of line i are l from line i + 1 (measured
        # to the members, chords of the lines: only for the nearly straight families, where
        # the chords' sagitta is far below 1% of l)
        err = grid_line_spacing(grid, fl, rod)
        assert np.max(err, initial=0.0) < 0.01


def test_package_entry_point_is_the_function() -> None:
    import sys

    import gridkit

    surface = height_surface(20.0, 10.0)
    assert gridkit.generate is generate  # not the module, whatever was imported first
    assert sys.modules["gridkit.generation"].generate is generate
    assert gridkit.generate(surface, [GU, GV], 2.0) == generate(surface, [GU, GV], 2.0)


# ----------------------------------------------------------------------------------------
# guide smoothing (British Museum: straight court diagonals bend near the Reading Room)
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def museum():
    from gridkit.cases import BM_B, BM_C, BM_D, builtin_surface

    trimmed = builtin_surface("british_museum")
    diagonals = [np.array([[-BM_B, -BM_D], [BM_B, BM_C]]),
                 np.array([[BM_B, -BM_D], [-BM_B, BM_C]])]
    return trimmed, flatten(trimmed), diagonals


#: Error of the measurement below: distances to polylines through 8001 samples of a 120 m
#: curve (h = 1.5 cm) are off by at most the chord sagitta h^2 / (8 R) ~ 1.4e-6 m for radii of
#: curvature R >= 20 m; 1e-5 m is allowed.
_CHORD = 1e-5


def _distance_both_ways(a: NurbsCurve, b: NurbsCurve, count: int = 8001) -> float:
    pa = a.evaluate(np.linspace(*a.domain, count))
    pb = b.evaluate(np.linspace(*b.domain, count))
    return float(max(polyline_distance(pa, pb).max(), polyline_distance(pb, pa).max()))


def test_museum_diagonals_are_smoothed_by_default(museum) -> None:
    trimmed, fl, diagonals = museum
    with pytest.warns(GuideSmoothingWarning, match=r"guide \d: guide-line offset .* folds on "
                      r"itself.*guide 0 with knots .* m apart \(within .* m of the guide as "
                      r"mapped\), guide 1 with knots") as record:
        grid = generate(trimmed, diagonals, 2.0, flattening=fl)
    assert record[0].filename == __file__            # attributed to the caller of generate
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        again = generate(trimmed, diagonals, 2.0, flattening=fl)
        report = again.report
    assert grid == again
    check_grid(grid, trimmed, 2.0)
    info = report.guide_smoothing
    assert set(info) == {"knot_spacing_m", "max_deviation_m"}
    for k, diagonal in enumerate(diagonals):
        mapped = Guide(diagonal).to_flat(fl)
        assert report.mapped_guides[k] == mapped
        smoothed = report.flat_guides[k]
        # the first step of the ladder is enough for these (knots 1/8 of the length apart)
        assert info["knot_spacing_m"][k] == pytest.approx(SMOOTHING_LADDER[0]
                                                          * flat_length(mapped))
        # measured: the smoothed guide stays within the reported deviation of the mapped one,
        # and the report is not a loose bound; a few centimetres on a 120 m diagonal
        measured = _distance_both_ways(smoothed, mapped)
        assert measured <= info["max_deviation_m"][k] + _CHORD
        assert measured > 0.5 * info["max_deviation_m"][k]
        assert 0.01 < info["max_deviation_m"][k] < 0.3
        # the family of the smoothed guide is l apart over the domain
        err = family_spacing(trimmed, fl, Guide(smoothed, space="flat"), 2.0)
        assert err.size and np.max(err) < 0.01


def test_museum_diagonals_fold_with_smoothing_off(museum) -> None:
    trimmed, fl, diagonals = museum
    with pytest.raises(GuideFoldError, match=r"guide \d: guide-line offset .* folds on itself"):
        generate(trimmed, diagonals, 2.0, flattening=fl, guide_smoothing=0)
    with pytest.raises(GuideError, match="folds on itself"):
        generate(trimmed, diagonals, 2.0, flattening=fl, guide_smoothing=0.0)


def test_museum_fixed_knot_spacing_smooths_every_guide_without_warning(museum) -> None:
    trimmed, fl, diagonals = museum
    with warnings.catch_warnings():
        warnings.simplefilter("error", GuideSmoothingWarning)
        grid = generate(trimmed, diagonals, 2.0, flattening=fl,
                        guide_smoothing=25.0)
        report = grid.report
    check_grid(grid, trimmed, 2.0)
    info = report.guide_smoothing
    for k in range(2):
        length = flat_length(report.mapped_guides[k])
        assert info["knot_spacing_m"][k] == pytest.approx(length / np.ceil(length / 25.0))
        assert info["knot_spacing_m"][k] <= 25.0
        assert _distance_both_ways(report.flat_guides[k], report.mapped_guides[k]) \
            <= info["max_deviation_m"][k] + _CHORD


def test_flat_guides_are_never_smoothed_automatically(museum) -> None:
    trimmed, fl, diagonals = museum
    mapped = [Guide(Guide(d).to_flat(fl), space="flat") for d in diagonals]
    with pytest.raises(GuideFoldError, match="folds on itself"):
        generate(trimmed, mapped, 2.0, flattening=fl)


def test_no_smoothing_and_no_warning_when_nothing_folds() -> None:
    surface = height_surface(20.0, 10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", GuideSmoothingWarning)
        grid = generate(surface, [GU, GV], 2.0)
        report = grid.report
    assert report.guide_smoothing is None
    assert report.flat_guides == report.mapped_guides
    assert grid == generate(surface, [GU, GV], 2.0, guide_smoothing=0)


def test_bad_guide_smoothing(roof) -> None:
    trimmed, fl = roof
    for bad in ("on", -1.0, np.nan, True, None):
        with pytest.raises(GenerateError, match="guide_smoothing must be"):
            generate(trimmed, [GU, GV], 2.0, flattening=fl, guide_smoothing=bad)


# ----------------------------------------------------------------------------------------
# short rods at a small hole
# ----------------------------------------------------------------------------------------
_DIAGONALS = [np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[1.0, 0.0], [0.0, 1.0]])]


def test_two_close_nodes_of_a_three_node_hole_merge() -> None:
    # A 4 m x 3 m hole at l = 4 m is crossed by lines at three places, two of them 0.9 m
    # apart (under the merge tolerance 1.2 m). The loop may not drop to two nodes: the two
    # merge into one node (its lines re-attached there) and the node freed of lines goes to
    # the middle of the largest gap, so the hole stays framed by three members >= 1.2 m.
    trimmed = TrimmedSurface(height_surface(40.0, 30.0),
                             holes=(NurbsCurve.circle([0.45, 0.45], 0.05),))
    raw = generate(trimmed, _DIAGONALS, 4.0, merge_tolerance=0.0)
    assert raw.edge_lengths().min() < 1.0
    grid = generate(trimmed, _DIAGONALS, 4.0)
    check_grid(grid, trimmed, 4.0)
    hole = np.flatnonzero(grid.node_loops == 1)
    assert hole.size == 3
    degree = np.bincount(grid.edges.ravel(), minlength=grid.n_nodes)
    assert np.sum(degree[hole] == 2) == 1            # the free node: two boundary members only
    sides = grid.edge_lengths()[(grid.edge_roles == EDGE_BOUNDARY) & (grid.edge_lines == 1)]
    assert sides.size == 3 and sides.min() > 2.0


def test_hole_too_small_for_three_members_of_the_tolerance_is_refused() -> None:
    # A 0.8 m x 0.6 m hole (2.2 m round) cannot be framed by three nodes the merge tolerance
    # (0.3 x 4 m = 1.2 m) apart: three nodes on it keep at most 0.57 m from one another. It is
    # refused, naming the hole, that spacing and the tolerance that would frame it.
    trimmed = TrimmedSurface(height_surface(40.0, 30.0),
                             holes=(NurbsCurve.circle([0.45, 0.45], 0.01),))
    with pytest.raises(GenerateError, match=r"^hole 1 is too small to be framed: three nodes on "
                       r"it can be at most 0\.573 m apart, less than the merge tolerance 1\.2 m "
                       r".* about 2\.21 m round; .* lower merge_tolerance to 0\.14 or less$"):
        generate(trimmed, _DIAGONALS, 4.0)
    # with that tolerance the hole is framed by three nodes, and the grid meets the contract
    grid = generate(trimmed, _DIAGONALS, 4.0, merge_tolerance=0.14)
    assert np.sum(grid.node_loops == 1) == 3
    assert grid.report.validity.valid
    sides = grid.edge_lengths()[(grid.edge_roles == EDGE_BOUNDARY) & (grid.edge_lines == 1)]
    assert sides.size == 3 and sides.min() >= 0.14 * 4.0


def _generate_quietly(roof):
    """``generate`` on a random roof (:mod:`roofs`), its warnings silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)


def test_a_sharp_corner_closer_than_the_tolerance_to_another_loop() -> None:
    """A sharp corner of one loop closer than the merge tolerance to another loop is a node
    the other loop's frame must pass within the tolerance. Where the grid still meets the
    contract, it is kept; where it breaks the contract near such a corner, the design is
    refused in one line naming the corner, the gap and a tolerance that would do."""
    from roofs import random_roof

    # a square hole (a diamond in uv) whose right corner comes 0.5 m (0.13 l) from the
    # outline: framed, and the contract met
    ang = np.linspace(0, 2 * np.pi, 4, endpoint=False)
    diamond = np.column_stack([0.862 + 0.13 * np.cos(ang), 0.5 + 0.13 * np.sin(ang)])
    near = TrimmedSurface(height_surface(40.0, 30.0), holes=(diamond,))
    grid = generate(near, _DIAGONALS, 4.0)
    assert grid.report.validity.valid
    # a random roof (bumpy, rational weights, a U outline, two holes next to each other,
    # triangles): the outline's corner 0.19 m from hole 2; no split of the cell across the
    # gap meets the contract, so that cell stays the quadrilateral grid's (refused before)
    roof = random_roof(7024, shape="bumpy", rational="weights", outline="u",
                       holes=("near_hole", "near_hole"), guides=2, pattern="triangle",
                       curved=False, sketched=False, cells=74)
    kept = _generate_quietly(roof)
    assert validity(kept, roof.trimmed).valid
    assert sum(len(f) > 3 for f in kept.faces) == 1
    # a random roof (a barrel, a star outline, two holes near it, quads): the outline's
    # corner 0.21 m from hole 3 leaves two nodes 0.16 l apart that the mender cannot part
    roof = random_roof(8013, shape="barrel", rational="", outline="star",
                       holes=("near_outline", "tiny", "near_outline"), guides=2,
                       pattern="quad", curved=False, sketched=False, cells=265)
    with pytest.raises(GenerateError, match=r"^the outline has a sharp corner at \(.*\) "
                       r"0\.21\d* m from hole 3, less than the merge tolerance .* and the grid "
                       r"cannot frame the gap \(.*\): move the loops apart, or lower "
                       r"merge_tolerance to 0\.1\d or less$"):
        _generate_quietly(roof)


def test_a_loop_narrower_than_the_tolerance_at_a_corner() -> None:
    """A loop that comes back within the merge tolerance of one of its own sharp corners (a
    thin hole, a narrow arm of the outline) can leave two of its frame's nodes closer than
    the tolerance. _narrow_corners finds such corners (their own two sides do not count);
    where the grid breaks the contract near one, the design is refused in one line naming
    the loop, the corner, the width and a tolerance that would do."""
    from roofs import random_roof

    from gridkit.generation import _narrow_corners

    def ring(*points):  # a closed polyline in z = 0, 400 samples a side (m)
        t = np.linspace(0.0, 1.0, 401)[:-1, None]
        sides = [(1 - t) * np.array(p) + t * np.array(q)
                 for p, q in zip(points, points[1:] + points[:1], strict=True)]
        return np.column_stack([np.concatenate(sides), np.zeros(400 * len(points))])

    # a thin rhombus 4 m long, 0.4 m wide: its side corners (0, +-0.2) see the other side
    # 2 / sqrt(25.25) = 0.398 m away, beyond their own sides (2 m long); its tips' sides meet
    # at the tip and do not count; a unit square has no such corner
    rhombus = ring((-2.0, 0.0), (0.0, -0.2), (2.0, 0.0), (0.0, 0.2))
    sides = np.array([[0.0, -0.2, 0.0], [0.0, 0.2, 0.0]])
    tips = np.array([[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    found = _narrow_corners([sides], 0.5, 1.0, [rhombus])
    assert [width for _, width, _, _ in found] == pytest.approx([2 / np.sqrt(25.25)] * 2,
                                                                abs=1e-5)
    assert "the outline comes back within 0.398 m of its sharp corner at (0, -0.2, 0)" in \
        found[0][2]
    assert _narrow_corners([sides], 0.3, 1.0, [rhombus]) == []
    assert _narrow_corners([tips], 0.5, 1.0, [rhombus]) == []
    square = ring((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
    assert _narrow_corners([np.array([[1.0, 0.0, 0.0]])], 0.5, 1.0, [square]) == []
    # a random roof (a dome, an L outline, four holes, uneven parametrisation, one guide,
    # triangles): hole 2, a small rhombus, comes back 0.43 m from a corner of its own where
    # its four-node frame puts two nodes 0.275 l apart (reported as an invalid grid before)
    roof = random_roof(8154, shape="dome", rational="reparam", outline="ell",
                       holes=("tiny", "tiny", "near_outline", "free"), guides=1,
                       pattern="triangle", curved=False, sketched=True, cells=246)
    with pytest.raises(GenerateError, match=r"^hole 2 comes back within 0\.429 m of its sharp "
                       r"corner at \(.*\), less than the merge tolerance .*: it is too narrow "
                       r"there for the grid to frame \(nodes .* are 0\.275 l apart, .*\): "
                       r"widen it there or remove the hole, or lower merge_tolerance to 0\.24 "
                       r"or less$"):
        _generate_quietly(roof)


# ------------------------------------------------------------- issue 13, item 5 (CAD faces)
def test_uneven_parametrisation_with_sketched_guides():
    """Guides sketched in 3D (the roof's diagonals) on a surface whose short v-span holds a
    third of it: the grid is as even there as elsewhere (before: the xyz guides' uv
    interpolant swung back across the span and the guides came out 0.2 deg apart)."""
    from gridkit.guides import Guide

    surface = uneven_surface()
    trimmed = TrimmedSurface(surface)
    s = np.linspace(0.0, 1.0, 9)

    def diagonal(a, b):
        chord = a[None] + s[:, None] * (b - a)[None]
        return surface.closest_points(chord)[1]

    corners = surface.evaluate(np.array([[0, -520], [1, 239], [0, 239], [1, -520]]))
    guides = [Guide(diagonal(corners[0], corners[1]), space="xyz"),
              Guide(diagonal(corners[2], corners[3]), space="xyz")]
    rod = 1.0
    grid = generate(trimmed, guides, rod)
    assert grid.n_nodes > 250
    np.testing.assert_allclose(grid.xyz, surface.evaluate(grid.uv), atol=1e-9)
    family = grid.edges[grid.edge_roles <= EDGE_B]
    lengths = np.linalg.norm(grid.xyz[family[:, 0]] - grid.xyz[family[:, 1]], axis=1)
    # family members in the short span (y 5-10 m) are as long as the others
    middle = np.all((grid.xyz[family][:, :, 1] > 5.5) & (grid.xyz[family][:, :, 1] < 9.5), 1)
    assert middle.sum() > 40
    assert abs(np.median(lengths[middle]) - rod) < 0.03
    assert abs(np.median(lengths[~middle]) - rod) < 0.03


def test_closed_surface_across_its_seam_is_refused():
    """A trimmed domain that runs along both sides of a closed direction's seam (a whole
    sphere's v) is refused with a message naming the seam, not gridded into two loops of
    nodes on one curve."""
    from gridkit.nurbs import NurbsSurface

    sphere = TrimmedSurface(NurbsSurface.sphere(radius=5.0))
    assert sphere.seams() == [("v", 0.0, 1.0, pytest.approx(0.0, abs=1e-3),
                               pytest.approx(1.0, abs=1e-3))]
    guides = [np.array([[0.2, 0.1], [0.8, 0.9]]), np.array([[0.2, 0.9], [0.8, 0.1]])]
    with pytest.raises(GenerateError, match=r"closed across its seam v = 0 / 1 .* split the "
                                            r"face along a line the design allows"):
        generate(sphere, guides, 1.0)
    # trimmed short of a full turn: no seam, a grid
    band = TrimmedSurface(NurbsSurface.sphere(radius=5.0),
                          outer=np.array([[0.2, 0.05], [0.8, 0.05], [0.8, 0.7], [0.2, 0.7]]))
    assert band.seams() == []
    assert generate(band, guides, 1.0).n_nodes > 50


def test_a_non_finite_smoothing_fit_is_a_guide_error(monkeypatch):
    """A NaN from the least-squares fit is the fit's failure, never a curve whose
    "control_points contains NaN" (a key no user wrote)."""
    import gridkit.guides as guides_module

    curve = NurbsCurve.interpolate(np.array([[0.0, 0.0], [3.0, 1.0], [6.0, 0.0], [9.0, 1.0]]))
    monkeypatch.setattr(guides_module, "_lsq_spline",
                        lambda x, y, knots, degree: np.full((knots.size - 4, 2), np.nan))
    with pytest.raises(GuideError, match="could not be smoothed") as err:
        guides_module.smooth_flat(curve, 2.0)
    assert "control_points" not in str(err.value)


def test_two_sharp_corners_closer_than_the_tolerance_merge_into_one_node() -> None:
    """An outline corner cut by a chamfer 0.68 m long (two sharp corners of 45 deg, closer
    than the merge tolerance 1.2 m at l = 4 m) is framed with one node there (the sharper
    corner stays, the outline's member runs past the other as a chord), and the grid meets
    the contract in both patterns; it used to be refused."""
    ring = np.array([[0.1, 0.1], [0.888, 0.1], [0.9, 0.116], [0.9, 0.9], [0.1, 0.9]])
    trimmed = TrimmedSurface(height_surface(40.0, 30.0), ring)
    corners = trimmed.surface.evaluate(np.array([[0.888, 0.1], [0.9, 0.116]]))
    assert 0.6 < float(np.linalg.norm(corners[1] - corners[0])) < 0.7
    for pattern in ("quad", "triangle"):
        grid = generate(trimmed, _DIAGONALS, 4.0, pattern)
        check_grid(grid, trimmed, 4.0)
        assert grid.report.validity.valid
        near = np.linalg.norm(grid.xyz - corners.mean(axis=0), axis=1) < 1.2
        assert np.sum(near) == 1
        assert grid.node_roles[near][0] == NODE_CORNER


def test_a_fold_on_the_surface_a_curve_within_the_tolerance_does_not_have_is_absorbed() -> None:
    """A guide whose own offsets fold on the surface, where a curve within the merge
    tolerance of it does not fold, is smoothed (warned, naming the fold and the deviation)
    and the grid meets the contract; when the grid from the smoothed guide would break the
    contract, the fold is refused after all, in one line saying so. Both used to be refused
    (random roofs with rational weights: uv-straight guides bent on the surface)."""
    from roofs import random_roof

    knobs = {"shape": "saddle", "rational": "weights", "guides": 2, "pattern": "triangle",
             "curved": False, "sketched": False}
    roof = random_roof(8081, outline="ell", holes=("near_hole", "tiny"), cells=191, **knobs)
    with pytest.warns(GuideSmoothingWarning, match=r"guide 0: guide-line offset .* folds on "
                      r"itself .* on the surface there is .* over a member"):
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
    assert grid.report.validity.valid
    deviation = grid.report.guide_smoothing["max_deviation_m"]
    assert 0.0 < max(deviation) <= 0.3 * roof.rod_length
    # (campaign roof 8061 on weights, triangles, was refused so before the triangle pattern
    # kept a cell its splits could not mend; 8030, quads: the smoothed guides cross too
    # shallowly for quadrilaterals)
    roof = random_roof(8030, outline="domain", holes=(), cells=268,
                       **{**knobs, "shape": "barrel", "pattern": "quad"})
    with pytest.raises(GuideFoldError, match=r"^guide 1: guide-line offset .* folds on itself "
                       r".* \(smoothing the guides within 0\.\d+ m of it, under the merge "
                       r"tolerance .*, gives no valid grid: .*\)$"):
        _generate_quietly(roof)


@pytest.mark.parametrize("seed", [11, 19, 53, 2])
def test_triangles_judged_by_their_triangulation_give_the_grid_of_two_checks(monkeypatch, seed):
    # the triangle pattern judges the first grid by its triangulation where the grid's own
    # faces, member angles, spacing and connections pass (_Mender._meets_by_triangles); the
    # grid and verdict must be those of the plain flow (the quadrilateral grid checked whole,
    # then its triangulation) on roofs taking each branch: 11 (its own faces fail), 19 (the
    # triangulation fails, the quadrilateral grid passes: its triangulation is reused), 53
    # (the quadrilateral grid crosses a loop: the triangulation fails too), 2 (both pass)
    from roofs import random_roof

    import gridkit.generation as generation

    roof = random_roof(seed)

    def run() -> tuple:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, "triangle")
        return (grid.xyz.tobytes(), grid.edges.tobytes(), grid.faces,
                grid.edge_roles.tobytes(), grid.report.validity.summary())

    taken = []
    meets = generation._Mender._meets_by_triangles

    def spy(self, grid):
        taken.append(meets(self, grid))
        return taken[-1]

    monkeypatch.setattr(generation._Mender, "_meets_by_triangles", spy)
    judged = run()
    assert taken and taken[0] == (seed == 2)
    monkeypatch.setattr(generation._Mender, "_meets_by_triangles", lambda self, grid: False)
    assert run() == judged


def test_bracketed_roots_find_every_root_of_a_bracket_in_few_calls():
    # the loop crossings' root finder (_trim): Illinois false position on many brackets at
    # once; roots within 2**-40 of their bracket, in far fewer calls than 40 halvings; no
    # bracket (the same sign at both ends): the middle
    from gridkit.generation import _bracketed_roots

    lo = np.array([1.0, 0.0, -1.0, 0.0, 2.0, 0.0])
    hi = np.array([2.0, 3.0, 1.0, 1.0, 3.0, 1e-3])
    exact = np.array([2.0 ** (1 / 3), np.pi / 2, -0.3, 0.999, np.nan, 2e-4])
    calls = []

    def f(x: np.ndarray) -> np.ndarray:
        calls.append(1)
        with np.errstate(over="ignore"):  # (the one-root runs below feed x[0] to them all)
            return np.array([x[0] ** 3 - 2.0, np.cos(x[1]), 5.0 * (x[2] + 0.3),
                             np.tanh(40.0 * (x[3] - 0.999)), x[4] ** 2 + 1.0,
                             np.expm1(1e4 * (x[5] - 2e-4))])

    f_lo, f_hi = f(lo), f(hi)
    calls.clear()
    root = _bracketed_roots(f, lo, hi, f_lo, f_hi)
    bracketed = ~np.isnan(exact)
    assert np.all(np.abs(root - exact)[bracketed] <= 2.0 ** -40 * (hi - lo)[bracketed] + 1e-15)
    assert root[4] == 2.5  # x^2 + 1 has no root in [2, 3]: the middle
    # 40 halvings: 40 calls; here 18, the exponential's (a smooth root alone: 2 to 8)
    assert len(calls) <= 20
    for k, most in ((0, 8), (1, 6), (2, 2), (3, 6)):
        calls.clear()
        one = _bracketed_roots(lambda x, k=k: f(np.full(6, x[0]))[k:k + 1],
                               lo[k:k + 1], hi[k:k + 1], f_lo[k:k + 1], f_hi[k:k + 1])
        assert abs(one[0] - exact[k]) <= 2.0 ** -40 * (hi[k] - lo[k]) + 1e-15
        assert len(calls) <= most


@pytest.mark.parametrize("phi_deg, limits, advice", [
    (15.0, ValidityLimits(), "at least 30 deg for even members)"),
    (45.0, ValidityLimits(min_quad_angle_deg=60.0), "at least 60 deg)"),
])
def test_a_crossing_under_the_face_limit_is_refused_with_advice_that_meets_it(
        phi_deg: float, limits: ValidityLimits, advice: str) -> None:
    """Guides crossing under the quad faces' smallest angle are refused; the advice names an
    angle that meets both that limit and the shallow-crossing warning's 30 deg (a limit of 60
    deg is not answered with 'at least 30')."""
    surface = height_surface(20.0, 20.0)
    trimmed = TrimmedSurface.from_uv(surface)
    guides = [_guide(0.0), _guide(np.radians(phi_deg))]
    with pytest.raises(GuideError, match=r"cross at ([0-9.]+) deg") as caught:
        generate(trimmed, guides, 1.5, validity_limits=limits)
    message = str(caught.value)
    assert message.endswith(advice), message
    assert abs(float(re.search(r"cross at ([0-9.]+) deg", message).group(1)) - phi_deg) < 1.0
