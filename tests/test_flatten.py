"""Tests of gridkit.flattening: the paper's equal-area flattening (eqs 6-11) and its maps."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from surfaces import (
    clustered_dome,
    cone_patch,
    cylinder_patch,
    oblique_cylinder,
    saddle,
    sphere_patch,
    uneven_surface,
)

from gridkit.errors import FlattenError, GridkitError
from gridkit.flattening import Flattening, default_resolution, flatten
from gridkit.flattening.equal_area import (
    _equal_area,
    _equal_area_sequential,
    _sequential_order,
    _solve_nodes,
)
from gridkit.nurbs import NurbsSurface


# ----------------------------------------------------------------------------------------
# test surfaces (exact NURBS where possible)
# ----------------------------------------------------------------------------------------
def _random_uv(flattening: Flattening, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    (u0, u1), (v0, v1) = flattening.surface.domain
    return np.column_stack([rng.uniform(u0, u1, count), rng.uniform(v0, v1, count)])


# ----------------------------------------------------------------------------------------
# developable surfaces: (near) isometric
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [cylinder_patch, cone_patch, oblique_cylinder])
@pytest.mark.parametrize("method", ["equal_area", "lscm"])
@pytest.mark.parametrize("resolution", [(24, 24), (31, 12)])
def test_developable_surfaces_flatten_with_tiny_length_and_area_error(make, method, resolution):
    d = flatten(make(), resolution, method).distortion()
    assert d["length_error"] < 0.005 and d["total_length_error"] < 0.005
    assert d["area_error"] < 0.005 and d["total_area_error"] < 0.005
    assert d["foldovers"] == 0
    assert 0.995 < d["worst_area_ratio"] < 1.005


def test_developable_flattening_is_an_isometry_of_the_lattice():
    # every lattice edge and both cell diagonals keep their 3D chord length
    f = flatten(cone_patch(), (20, 16))
    for axis in (0, 1):
        flat_len = np.linalg.norm(np.diff(f.flat, axis=axis), axis=-1)
        xyz_len = np.linalg.norm(np.diff(f.xyz, axis=axis), axis=-1)
        np.testing.assert_allclose(flat_len, xyz_len, rtol=1e-9)
    diag_flat = np.linalg.norm(f.flat[1:, 1:] - f.flat[:-1, :-1], axis=-1)
    diag_xyz = np.linalg.norm(f.xyz[1:, 1:] - f.xyz[:-1, :-1], axis=-1)
    np.testing.assert_allclose(diag_flat, diag_xyz, rtol=1e-9)


# ----------------------------------------------------------------------------------------
# doubly curved surfaces: area kept, no fold-overs, distortion reported
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [sphere_patch, saddle])
@pytest.mark.parametrize("resolution", [(40, 40), (25, 60)])
def test_doubly_curved_keeps_area_without_foldovers(make, resolution):
    d = flatten(make(), resolution).distortion()
    assert d["foldovers"] == 0
    assert d["total_area_error"] < 0.01
    assert d["area_error"] < 0.01
    assert 0.95 < d["area_ratio_min"] <= d["area_ratio_max"] < 1.05
    # a doubly curved surface cannot keep lengths too: the distortion shows up there
    assert d["length_error"] > 1e-3
    for key in ("area_error", "length_error", "worst_area_ratio", "foldovers"):
        assert key in d


@pytest.mark.parametrize("make", [sphere_patch, saddle])
def test_equal_area_keeps_area_better_than_the_conformal_map(make):
    paper = flatten(make(), (40, 40)).distortion()
    conformal = flatten(make(), (40, 40), "lscm").distortion()
    assert conformal["foldovers"] == 0
    assert conformal["total_area_error"] < 1e-9           # scaled to the same total area
    assert paper["area_error"] < 0.1 * conformal["area_error"]


def _uniform_lattice_flattening(surface, resolution):
    """The flattening of the lattice uniform in the parameters (what flatten() built before
    it followed the surface's arc length), through the method itself."""
    from gridkit.flattening import METHODS

    (u0, u1), (v0, v1) = surface.domain
    u, v = np.linspace(u0, u1, resolution[0] + 1), np.linspace(v0, v1, resolution[1] + 1)
    xyz = surface.evaluate_grid(u, v)
    return Flattening(surface, None, u, v, xyz, METHODS["equal_area"](xyz), "equal_area")


def test_strongly_non_uniform_parameterisation_flattens_without_foldovers():
    surface = clustered_dome()
    for resolution in ((20, 20), (120, 30)):
        # the uniform lattice: 3D cells strongly graded, the largest many times the smallest
        f = _uniform_lattice_flattening(surface, resolution)
        d = f.distortion()
        assert d["foldovers"] == 0
        assert d["total_area_error"] < 0.01
        graded = f.cell_areas()[1]
        assert graded.max() > 20 * graded.min()
    for resolution in (None, (20, 20), (120, 30)):
        # flatten() follows the surface: u at equal arc lengths, cells within a factor 4
        f = flatten(surface, resolution)
        d = f.distortion()
        assert d["foldovers"] == 0
        assert d["total_area_error"] < 0.01
        area_3d = f.cell_areas()[1]
        assert area_3d.max() < 4 * area_3d.min()
        np.testing.assert_allclose(f.v, np.linspace(0, 1, f.v.size))  # v was even: uniform


def test_uneven_knot_span_gets_its_share_of_the_lattice():
    """Issue 13: a v-span [-1, 0] of [-520, 239] carrying a third of the surface got a fraction
    of one cell of the uniform lattice; the lattice now gives it about a third of the cells,
    and to_flat / to_uv stay inverse on it."""
    surface = uneven_surface()
    f = flatten(surface, (20, 30))
    cells = np.count_nonzero((f.v[:-1] >= -1.0) & (f.v[1:] <= 0.0))
    assert 8 <= cells <= 11
    uniform = _uniform_lattice_flattening(surface, (20, 30))
    assert np.count_nonzero((uniform.v[:-1] >= -1.0) & (uniform.v[1:] <= 0.0)) == 0
    rng = np.random.default_rng(3)
    uv = np.column_stack([rng.uniform(0, 1, 400), rng.uniform(-1.0, 0.0, 400)])
    np.testing.assert_allclose(f.to_uv(f.to_flat(uv)), uv, atol=1e-9)
    # the lattice's rows along v are about equally long on the surface
    rows = np.linalg.norm(np.diff(f.xyz[10], axis=0), axis=1)
    assert rows.max() < 1.5 * rows.min()


def test_whole_sphere_with_poles_flattens_without_foldovers():
    # collapsed edges (both poles) and a seam: a degenerate-cell stress test
    f = flatten(NurbsSurface.sphere(radius=5.0), (30, 30))
    d = f.distortion()
    assert d["foldovers"] == 0
    assert d["total_area_error"] < 0.01
    uv = _random_uv(f, 2000, seed=3)
    np.testing.assert_allclose(f.to_uv(f.to_flat(uv)), uv, atol=1e-9)


# ----------------------------------------------------------------------------------------
# the paper's equations
# ----------------------------------------------------------------------------------------
def test_centre_and_edge_neighbours_follow_eqs_6_to_9():
    surface = sphere_patch()
    f = flatten(surface, (10, 10), length_weight=0.0)
    i0, j0 = 5, 5
    assert np.array_equal(f.flat[i0, j0], [0.0, 0.0])               # a0 is the origin
    ring = [(i0 + 1, j0), (i0, j0 + 1), (i0 - 1, j0), (i0, j0 - 1)]
    a = np.array([f.flat[p] for p in ring])
    big_a = np.array([f.xyz[p] for p in ring]) - f.xyz[i0, j0]
    assert a[0, 1] == 0.0 and a[0, 0] > 0                           # a1 on +x
    # eq (8): one scale t for the four edges
    t = np.linalg.norm(a, axis=1) / np.linalg.norm(big_a, axis=1)
    np.testing.assert_allclose(t, t[0], rtol=1e-12)
    # eq (7): flat angles proportional to the 3D angles, summing to 2 pi
    alpha = np.array([math.acos(np.dot(big_a[k], big_a[(k + 1) % 4])
                                / np.linalg.norm(big_a[k]) / np.linalg.norm(big_a[(k + 1) % 4]))
                      for k in range(4)])
    phi = np.mod(np.arctan2(a[:, 1], a[:, 0]), 2 * math.pi)
    beta = np.diff(np.r_[phi, 2 * math.pi])
    np.testing.assert_allclose(beta, alpha * 2 * math.pi / alpha.sum(), rtol=1e-12)
    assert alpha.sum() < 2 * math.pi                                # positive curvature
    # eq (9): the four flat triangles keep the sum of the 3D triangle areas
    flat_area = sum(0.5 * abs(a[k, 0] * a[(k + 1) % 4, 1] - a[k, 1] * a[(k + 1) % 4, 0])
                    for k in range(4))
    xyz_area = sum(0.5 * np.linalg.norm(np.cross(big_a[k], big_a[(k + 1) % 4]))
                   for k in range(4))
    assert flat_area == pytest.approx(xyz_area, rel=1e-12)


def _delta_s(f: Flattening, node, points):
    """eq (10) for the three triangles of ``node`` when it is put at each of ``points``."""
    i, j = node
    si, sj = np.sign(i - 5), np.sign(j - 5)
    ni, nj, d = (i - si, j), (i, j - sj), (i - si, j - sj)

    def area3(a, b, c):
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a))

    def area2(a, b, c):
        return 0.5 * abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])

    x = f.xyz
    e = [area3(x[d], x[ni], x[i, j]), area3(x[d], x[nj], x[i, j]), area3(x[ni], x[nj], x[i, j])]
    out = []
    for p in points:
        s = [area2(f.flat[d], f.flat[ni], p), area2(f.flat[d], f.flat[nj], p),
             area2(f.flat[ni], f.flat[nj], p)]
        out.append(sum((si_ - ei) ** 2 for si_, ei in zip(s, e, strict=True)))
    return np.array(out)


@pytest.mark.parametrize("node", [(6, 6), (4, 6), (4, 4), (6, 4), (8, 7), (2, 9)])
def test_diagonal_and_later_nodes_minimise_the_squared_area_change(node):
    # eqs (10)-(11) without the regulariser: any small move of the node raises Delta S
    f = flatten(saddle(depth=1.5), (10, 10), length_weight=0.0)
    p = f.flat[node]
    scale = np.linalg.norm(f.flat[6, 5] - f.flat[5, 5])
    rng = np.random.default_rng(7)
    moves = p + 1e-3 * scale * rng.normal(size=(50, 2))
    best = _delta_s(f, node, [p])[0]
    assert np.all(_delta_s(f, node, moves) >= best)


@pytest.mark.parametrize("resolution", [(2, 2), (3, 5), (7, 10), (12, 9)])
def test_fronts_reproduce_the_papers_sequential_order(resolution):
    n, m = resolution
    order = _sequential_order(n, m)
    # every node but the centre ring exactly once
    i0, j0 = n // 2, m // 2
    ring = {(i0, j0), (i0 + 1, j0), (i0 - 1, j0), (i0, j0 + 1), (i0, j0 - 1)}
    assert len(order) == len(set(order)) == (n + 1) * (m + 1) - 5
    assert not ring & set(order)
    xyz = saddle(depth=2.0).evaluate_grid(np.linspace(0, 1, n + 1), np.linspace(0, 1, m + 1))
    sequential = _equal_area_sequential(xyz)
    fronts = _equal_area(xyz)
    assert np.isfinite(sequential).all()
    np.testing.assert_allclose(fronts, sequential, rtol=0, atol=1e-12)


@pytest.mark.parametrize("block", [1, 5, 37, None])
def test_lattice_terms_found_ahead_give_the_fronts_bit_for_bit(monkeypatch, block):
    # _equal_area finds the lattice-only terms of many fronts in one call (blocks of about
    # _TERMS_BLOCK nodes); each front placed with its own terms found at its turn (terms=None)
    # must give the same bits, whatever the block size
    from gridkit.flattening import equal_area as ea

    n, m = 11, 16
    xyz = saddle(depth=2.0).evaluate_grid(np.linspace(0, 1, n + 1), np.linspace(0, 1, m + 1))
    reference = np.full((n + 1, m + 1, 2), np.nan)
    ea._place_centre(xyz, reference, n // 2, m // 2)
    for axis, axis_near, area, area_near in ea._fronts(n, m):
        if len(axis):
            ea._place_axis_nodes(xyz, reference, axis, *axis_near)
        if len(area):
            ea._solve_nodes(xyz, reference, area, *area_near)
    if block is not None:
        monkeypatch.setattr(ea, "_TERMS_BLOCK", block)
    assert np.isfinite(reference).all()
    assert np.array_equal(_equal_area(xyz), reference)


def test_convexity_guard_resolves_a_folding_solve():
    # 3D: P lies on the segment Ni-Nj, so the best area fit makes the flat cell a triangle;
    # the guard moves P towards the parallelogram completion until the cell is convex
    xyz = np.zeros((2, 2, 3))
    xyz[0, 1], xyz[1, 0], xyz[1, 1] = (0, 1, 0), (1, 0, 0), (0.5, 0.5, 0)
    flat = np.full((2, 2, 2), np.nan)
    flat[0, 0], flat[0, 1], flat[1, 0] = (0, 0), (0, 1), (1, 0)
    node = np.array([[1, 1]])
    p = _solve_nodes(xyz, flat, node, np.array([[0, 1]]), np.array([[1, 0]]),
                     np.array([[0, 0]]), length_weight=0.0)[0]
    assert p[0] + p[1] > 1.0 + 1e-9                 # strictly beyond the diagonal Ni-Nj
    assert p[0] == pytest.approx(p[1])              # on the segment to the guess (1, 1)
    assert p[0] < 1.0


def test_regulariser_makes_a_degenerate_solve_regular():
    # the flat inner neighbours are collinear, so the area rows alone have rank one
    xyz = np.zeros((2, 2, 3))
    xyz[0, 1], xyz[1, 0], xyz[1, 1] = (0, 1, 0), (1, 0, 0), (1, 1, 0)
    flat = np.full((2, 2, 2), np.nan)
    flat[0, 0], flat[0, 1], flat[1, 0] = (0, 0), (0, 1), (0, 2)
    args = (np.array([[1, 1]]), np.array([[0, 1]]), np.array([[1, 0]]), np.array([[0, 0]]))
    p = _solve_nodes(xyz, flat.copy(), *args, length_weight=0.1)[0]
    assert np.isfinite(p).all()
    # the length terms decide the free direction: |p - ni| and |p - nj| fitted
    lengths = np.linalg.norm(p - np.array([[0, 1], [0, 2]]), axis=1)
    guess = np.array([0.0, 3.0])
    guess_lengths = np.linalg.norm(guess - np.array([[0, 1], [0, 2]]), axis=1)
    assert np.sum((lengths - 1) ** 2) < np.sum((guess_lengths - 1) ** 2)


# ----------------------------------------------------------------------------------------
# the maps
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [sphere_patch, saddle, clustered_dome, cone_patch])
@pytest.mark.parametrize("method", ["equal_area", "lscm"])
def test_round_trip_uv_flat_uv(make, method):
    f = flatten(make(), (33, 21), method)
    uv = _random_uv(f, 5000, seed=11)
    back = f.to_uv(f.to_flat(uv))
    assert not np.isnan(back).any()
    np.testing.assert_allclose(back, uv, rtol=0, atol=1e-9)
    # and the other way, for flat points inside the lattice
    xy = f.to_flat(_random_uv(f, 2000, seed=12))
    np.testing.assert_allclose(f.to_flat(f.to_uv(xy)), xy, rtol=0, atol=1e-9)


def test_maps_hit_lattice_nodes_edges_and_corners_exactly():
    f = flatten(saddle(), (9, 7))
    uu, vv = np.meshgrid(f.u, f.v, indexing="ij")
    nodes = np.column_stack([uu.ravel(), vv.ravel()])
    np.testing.assert_allclose(f.to_flat(nodes), f.flat.reshape(-1, 2), atol=1e-14)
    np.testing.assert_allclose(f.to_uv(f.flat.reshape(-1, 2)), nodes, atol=1e-12)
    # bilinear along an edge: the midpoint of a lattice edge maps to the flat midpoint
    mid = f.to_flat([[0.5 * (f.u[3] + f.u[4]), f.v[2]]])[0]
    np.testing.assert_allclose(mid, 0.5 * (f.flat[3, 2] + f.flat[4, 2]), atol=1e-14)


def test_points_outside_map_to_nan():
    f = flatten(sphere_patch(), (12, 12))
    xmin, ymin, xmax, ymax = f.bounds()
    far = np.array([[xmax + 1.0, 0.0], [xmin - 5.0, ymax + 5.0]])
    assert np.isnan(f.to_uv(far)).all()
    # inside the bounding box but outside the curved lattice (the box corner region)
    corner = f.flat[0, 0] + 1e-3 * (f.flat[0, 0] - f.flat[6, 6])
    assert np.isnan(f.to_uv(corner[None])).all()
    assert np.isnan(f.to_flat([[1.5, 0.5], [0.5, -0.1]])).all()
    assert f.to_uv(np.zeros((0, 2))).shape == (0, 2)


def test_bounds_enclose_the_lattice():
    f = flatten(saddle(), (10, 14))
    xmin, ymin, xmax, ymax = f.bounds()
    flat = f.flat.reshape(-1, 2)
    assert (xmin, ymin) == tuple(flat.min(axis=0)) and (xmax, ymax) == tuple(flat.max(axis=0))


def test_loops_flat_without_trimming_is_the_lattice_boundary():
    f = flatten(cone_patch(), (8, 6))
    (ring,) = f.loops_flat()
    assert ring.shape == (2 * (8 + 6), 2)
    np.testing.assert_array_equal(ring[0], f.flat[0, 0])
    np.testing.assert_array_equal(ring[8], f.flat[8, 0])
    np.testing.assert_array_equal(ring[14], f.flat[8, 6])
    # counter-clockwise in the plane (the flat lattice keeps the uv orientation)
    x, y = ring[:, 0], ring[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
    (sampled,) = f.loops_flat(40)
    assert sampled.shape == (40, 2) and not np.isnan(sampled).any()
    with pytest.raises(FlattenError):
        f.loops_flat(2)


def test_loops_flat_of_a_trimmed_surface_keeps_the_trimmed_area():
    import shapely

    from gridkit import trim

    surface = sphere_patch()
    angle = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    outer = np.column_stack([0.5 + 0.45 * np.cos(angle), 0.5 + 0.4 * np.sin(angle)])
    hole = np.column_stack([0.55 + 0.1 * np.cos(angle), 0.45 + 0.15 * np.sin(angle)])
    trimmed = trim.TrimmedSurface.from_uv(surface, outer, [hole])
    f = flatten(trimmed, (40, 40))
    assert f.trimmed is trimmed and f.surface is trimmed.surface
    loops = f.loops_flat()
    assert len(loops) == 2
    for k, ring in enumerate(loops):
        np.testing.assert_allclose(f.to_uv(ring), trimmed.loop_uv(k), atol=1e-9)
    # equal-area flattening: the flat trimmed region has (nearly) the surface's trimmed area
    flat_area = shapely.Polygon(loops[0], [loops[1]]).area
    assert flat_area == pytest.approx(trimmed.area(), rel=2e-3)


# ----------------------------------------------------------------------------------------
# resolution, validation, value semantics
# ----------------------------------------------------------------------------------------
def test_default_resolution_makes_roughly_square_cells():
    long_patch = cylinder_patch(angle=math.pi / 3, radius=1.0, height=4.0)   # 1.05 m x 4 m
    n, m = default_resolution(long_patch)
    assert 10 <= n < m <= 200
    f = flatten(long_patch)
    assert f.resolution == (n, m)
    du = np.linalg.norm(np.diff(f.xyz, axis=0), axis=-1).mean()
    dv = np.linalg.norm(np.diff(f.xyz, axis=1), axis=-1).mean()
    assert 0.8 < du / dv < 1.25
    # a very long strip is clamped to the sane range
    assert default_resolution(cylinder_patch(angle=0.05, radius=1.0, height=20.0)) == (10, 200)


@pytest.mark.parametrize("bad", [(1, 5), (5, 1), (5,), (2.5, 3), (True, 4), "ab", (3000, 3),
                                 (4, 4, 4), 0, object()])
def test_bad_resolution_raises_flatten_error(bad):
    with pytest.raises(FlattenError, match="resolution"):
        flatten(saddle(), bad)


def test_degenerate_surface_raises_without_numpy_warnings():
    knots = [0, 0, 1, 1]
    point = NurbsSurface(1, 1, knots, knots, np.zeros((2, 2, 3)))  # the whole patch is a point
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FlattenError, match="degenerate lattice at the flattening centre"):
            flatten(point, (4, 4))


def test_bad_inputs_raise_flatten_error():
    with pytest.raises(FlattenError, match="method"):
        flatten(saddle(), (4, 4), method="arap")
    with pytest.raises(FlattenError, match="NurbsSurface or a TrimmedSurface"):
        flatten(object(), (4, 4))
    with pytest.raises(FlattenError, match="length_weight"):
        flatten(saddle(), (4, 4), length_weight=-1.0)
    f = flatten(saddle(), (4, 4))
    with pytest.raises(FlattenError, match=r"\(k, 2\)"):
        f.to_flat(np.zeros((3, 3)))
    with pytest.raises(FlattenError, match="NaN"):
        f.to_uv([[np.nan, 0.0]])
    assert issubclass(FlattenError, GridkitError)


def test_flattening_is_immutable_and_deterministic():
    a = flatten(saddle(), (16, 12))
    b = flatten(saddle(), (16, 12))
    assert np.array_equal(a.flat, b.flat)
    for name in ("u", "v", "xyz", "flat"):
        with pytest.raises(ValueError):
            getattr(a, name)[0] = 0.0
    with pytest.raises(AttributeError):
        a.method = "lscm"
    assert a.method == "equal_area" and a.xyz.shape == (17, 13, 3) and a.flat.shape == (17, 13, 2)
    np.testing.assert_allclose(a.xyz, saddle().evaluate_grid(a.u, a.v))


def test_flattening_validates_its_fields():
    f = flatten(saddle(), (4, 4))
    with pytest.raises(FlattenError):
        Flattening(f.surface, None, f.u, f.v, f.xyz, f.flat[:-1], "equal_area")
    with pytest.raises(FlattenError):
        Flattening(f.surface, None, f.u[::-1], f.v, f.xyz, f.flat, "equal_area")
    with pytest.raises(FlattenError):
        Flattening(f.surface, None, f.u, f.v, f.xyz, f.flat, "other")


# ----------------------------------------------------------------------------------------
# the distortion measures themselves
# ----------------------------------------------------------------------------------------
def test_distortion_measures_a_known_distortion():
    f = flatten(cone_patch(), (10, 8))
    scaled = Flattening(f.surface, None, f.u, f.v, f.xyz, 2.0 * f.flat, f.method)
    d = scaled.distortion()
    assert d["area_error"] == pytest.approx(3.0, rel=1e-9)        # area x 4
    assert d["worst_area_ratio"] == pytest.approx(4.0, rel=1e-9)
    assert d["length_error"] == pytest.approx(1.0, rel=1e-9)      # lengths x 2
    assert d["foldovers"] == 0
    mirrored = Flattening(f.surface, None, f.u, f.v, f.xyz, f.flat * [1.0, -1.0], f.method)
    assert mirrored.distortion()["foldovers"] == 80               # every cell flipped


def test_distortion_counts_a_single_folded_cell():
    f = flatten(saddle(), (10, 10))
    flat = np.array(f.flat)
    flat[4, 4] = flat[6, 6]          # node (4, 4) pushed across its neighbours
    d = Flattening(f.surface, None, f.u, f.v, f.xyz, flat, f.method).distortion()
    assert 1 <= d["foldovers"] <= 4  # only the four cells around the node can fold
    assert d["area_error"] > 0.01


@settings(max_examples=15, deadline=None)
@given(depth=st.floats(0.0, 2.5), n=st.integers(2, 40), m=st.integers(2, 40),
       seed=st.integers(0, 2**16))
def test_saddles_of_any_depth_and_resolution(depth, n, m, seed):
    f = flatten(saddle(depth=depth), (n, m))
    d = f.distortion()
    assert d["foldovers"] == 0
    # the area error falls with the cell size (first order; coarse deep saddles have
    # strongly non-planar cells)
    if depth <= 1.0 and min(n, m) >= 6:
        assert d["total_area_error"] < 0.01
    assert d["total_area_error"] < 0.1
    uv = _random_uv(f, 200, seed)
    np.testing.assert_allclose(f.to_uv(f.to_flat(uv)), uv, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["british_museum", "crescent"])
def test_to_uv_walk_agrees_with_the_search_of_every_cell(name):
    """to_uv's walk from a first guess gives what solving every candidate cell gives: on
    random points, on every lattice node (each on four cells' corners), on points along cell
    edges, and NaN outside the lattice."""
    from gridkit.cases import builtin_surface
    from gridkit.flattening import _bucket

    trimmed = builtin_surface(name)
    f = flatten(trimmed, (40, 30))
    rng = np.random.default_rng(4)
    (u0, u1), (v0, v1) = trimmed.surface.domain
    nodes = np.stack(np.meshgrid(f.u, f.v, indexing="ij"), axis=-1).reshape(-1, 2)
    on_edges = np.column_stack([rng.choice(f.u, 500), rng.uniform(v0, v1, 500)])
    uv = np.vstack([np.column_stack([rng.uniform(u0, u1, 3000), rng.uniform(v0, v1, 3000)]),
                    nodes, on_edges])
    xy = np.vstack([f.to_flat(uv), [[1e6, 1e6], [-1e6, 0.0]]])
    back = f.to_uv(xy)
    assert np.isnan(back[-2:]).all() and not np.isnan(back[:-2]).any()
    np.testing.assert_allclose(back[:-2], uv, rtol=0, atol=1e-12 * (u1 - u0))
    index = f._index
    cell_xy = _bucket(xy[:-2], index.origin, index.size, index.shape)
    found, cells, st = f._search_cells(xy[:-2], cell_xy[:, 1] * index.shape[0] + cell_xy[:, 0])
    assert found.size == uv.shape[0]
    m = f.v.size - 1
    s, t = np.clip(st[:, 0], 0, 1), np.clip(st[:, 1], 0, 1)
    ci, cj = cells // m, cells % m
    searched = np.column_stack([f.u[ci] + s * (f.u[ci + 1] - f.u[ci]),
                                f.v[cj] + t * (f.v[cj + 1] - f.v[cj])])
    np.testing.assert_allclose(back[:-2][found], searched, rtol=0, atol=1e-13 * (u1 - u0))
