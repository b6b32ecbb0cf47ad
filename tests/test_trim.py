"""Tests of TrimmedSurface: validation, orientation, containment, sampling, area, pull-back."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from surfaces import bumpy, plane

from gridkit.errors import TrimError
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.trim import CHORD_TOLERANCE, TrimmedSurface


def signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def square(u0, v0, u1, v1):
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], float)


# ------------------------------------------------------------------ construction
def test_default_outer_is_domain_rectangle():
    ts = TrimmedSurface(plane())
    assert ts.n_loops == 1 and ts.holes == ()
    ring = ts.loop_uv(0)
    np.testing.assert_array_equal(ring, square(0, 0, 1, 1))
    assert ts.contains([[0.5, 0.5], [0.0, 0.0], [1.0, 0.3], [1.01, 0.5]]).tolist() == \
        [True, True, True, False]
    assert ts.polygon().area == pytest.approx(1.0)


def test_orientation_normalised():
    cw_outer = square(0.05, 0.05, 0.95, 0.95)[::-1]
    ccw_hole = NurbsCurve.circle([0.5, 0.5], 0.2)
    ts = TrimmedSurface.from_uv(plane(), cw_outer, [ccw_hole, square(0.1, 0.1, 0.2, 0.2)])
    assert signed_area(ts.loop_uv(0)) > 0
    assert signed_area(ts.loop_uv(1)) < 0
    assert signed_area(ts.loop_uv(2)) < 0
    # the reversed circle is the same point set, run the other way over the same domain
    assert ts.holes[0].domain == ccw_hole.domain
    t = np.linspace(0, 1, 17)
    np.testing.assert_allclose(ts.holes[0].evaluate(t), ccw_hole.evaluate(1 - t), atol=1e-14)
    # a uniform-count sample also follows the normalised direction
    assert signed_area(ts.loop_uv(1, count=64)) < 0
    assert ts.loops == (ts.outer, *ts.holes)
    assert isinstance(ts.outer, NurbsCurve) and ts.outer.degree == 1


def test_polyline_loops_closed_implicitly_or_explicitly():
    open_ring = square(0.1, 0.1, 0.9, 0.9)
    closed_ring = np.vstack([open_ring, open_ring[:1]])
    a = TrimmedSurface.from_uv(plane(), open_ring)
    b = TrimmedSurface.from_uv(plane(), closed_ring)
    np.testing.assert_array_equal(a.loop_uv(0), b.loop_uv(0))
    assert a.loop_uv(0).shape == (4, 2)
    assert a == b and hash(a) == hash(b)


def test_frozen_and_read_only():
    ts = TrimmedSurface(plane(), holes=(NurbsCurve.circle([0.5, 0.5], 0.1),))
    with pytest.raises(dataclasses.FrozenInstanceError):
        ts.outer = None  # type: ignore[misc]
    with pytest.raises(ValueError):
        ts.loop_uv(1)[0, 0] = 3.0


# ------------------------------------------------------------------ validation
def bow_tie():
    return np.array([[0.2, 0.2], [0.8, 0.8], [0.8, 0.2], [0.2, 0.8]])


@pytest.mark.parametrize(
    ("outer", "holes", "match"),
    [
        (bow_tie(), (), r"outer loop is self-intersecting at \(u, v\) = \(0\.5, 0\.5\)"),
        (None, (bow_tie(),), r"hole 1 is self-intersecting at \(u, v\) = \(0\.5, 0\.5\)"),
        (NurbsCurve.polyline([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9]]), (),
         "outer loop is not closed: its ends are 1.13 apart in uv"),
        (None, (NurbsCurve.polyline([[0.1, 0.1], [0.3, 0.1], [0.3, 0.3]]),),
         "hole 1 is not closed"),
        (square(-0.1, 0.1, 0.5, 0.5), (), r"outer loop leaves the surface domain \[0, 1\] x"),
        (None, (NurbsCurve.circle([0.9, 0.5], 0.2),), "hole 1 leaves the surface domain"),
        (square(0.1, 0.1, 0.6, 0.6), (NurbsCurve.circle([0.6, 0.3], 0.1),),
         r"hole 1 crosses or touches the outer loop at \(u, v\) = \(0\.6, "),
        (square(0.1, 0.1, 0.6, 0.6), (square(0.3, 0.3, 0.6, 0.4),),
         "hole 1 crosses or touches the outer loop"),
        (square(0.1, 0.1, 0.5, 0.5), (square(0.7, 0.7, 0.8, 0.8),),
         "hole 1 lies outside the outer loop"),
        (None, (NurbsCurve.circle([0.3, 0.5], 0.15), NurbsCurve.circle([0.5, 0.5], 0.15)),
         "hole 1 overlaps hole 2; holes must be pairwise disjoint"),
        (None, (square(0.1, 0.1, 0.2, 0.2), square(0.5, 0.5, 0.9, 0.9),
                square(0.6, 0.6, 0.7, 0.7)), "hole 2 overlaps hole 3"),  # nested
        (None, (square(0.1, 0.1, 0.3, 0.3), square(0.3, 0.1, 0.5, 0.3)),
         "hole 1 overlaps hole 2"),  # touching along a side
        (np.array([[0.1, 0.1], [0.5, 0.5], [0.9, 0.9]]), (), "outer loop encloses no area"),
        (np.array([[0.1, 0.1], [0.5, 0.5]]), (), "outer loop has 2 points"),
        (np.array([[0.1, 0.1, 0], [0.5, 0.5, 0], [0.9, 0.1, 0]]), (),
         r"outer loop must be a 2D NurbsCurve or a \(k, 2\) array.*\(3, 3\)"),
        (np.array([[0.1, 0.1], [np.nan, 0.5], [0.9, 0.1]]), (), "outer loop has NaN"),
        (NurbsCurve.circle([0.5, 0.5, 0.0], 0.2), (), "outer loop is a 3D curve"),
        ("square", (), "outer loop must be a 2D NurbsCurve"),
        (None, square(0.1, 0.1, 0.2, 0.2), "holes must be a sequence of loops"),
        (None, 5, "holes must be a sequence of loops"),
    ],
)
def test_validation_errors(outer, holes, match):
    with pytest.raises(TrimError, match=match):
        TrimmedSurface.from_uv(plane(), outer, holes)


def test_surface_must_be_a_nurbs_surface():
    with pytest.raises(TrimError, match="surface must be a NurbsSurface"):
        TrimmedSurface("plane")  # type: ignore[arg-type]


def test_loop_index_and_count_errors():
    ts = TrimmedSurface(plane(), holes=(NurbsCurve.circle([0.5, 0.5], 0.1),))
    with pytest.raises(TrimError, match=r"loop index 2 is out of range; valid: 0 .* 1"):
        ts.loop_uv(2)
    with pytest.raises(TrimError, match="loop index must be an integer"):
        ts.loop_xyz(0.5)  # type: ignore[arg-type]
    with pytest.raises(TrimError, match="count must be an integer >= 3"):
        ts.loop_uv(0, count=2)
    with pytest.raises(TrimError, match=r"count must be at most 10 million \(10000000\)"):
        ts.loop_xyz(1, count=10_000_001)
    with pytest.raises(TrimError, match=r"uv must have shape \(k, 2\)"):
        ts.contains(np.zeros((3, 3)))
    with pytest.raises(TrimError, match="NaN or inf"):
        ts.contains([[np.nan, 0.5]])
    with pytest.raises(TrimError, match="tolerance must be finite and >= 0"):
        ts.contains([[0.5, 0.5]], tolerance=-1.0)


# ------------------------------------------------------------------ sampling
def test_adaptive_sampling_chord_error():
    circle = NurbsCurve.circle([0.45, 0.55], 0.3)
    ts = TrimmedSurface(plane(), holes=(circle,))
    ring = ts.loop_uv(1)
    assert ring.ndim == 2 and ring.shape[1] == 2 and 100 < ring.shape[0] < 20_000
    assert not np.allclose(ring[0], ring[-1])  # closing point not repeated
    # samples lie on the circle, and chords stay within the tolerance of it
    r = np.linalg.norm(ring - [0.45, 0.55], axis=1)
    np.testing.assert_allclose(r, 0.3, atol=1e-13)
    closed = np.vstack([ring, ring[:1]])
    mid = 0.5 * (closed[1:] + closed[:-1])
    sag = 0.3 - np.linalg.norm(mid - [0.45, 0.55], axis=1)
    assert sag.max() <= CHORD_TOLERANCE * 1.0 + 1e-15
    assert sag.max() > 0.1 * CHORD_TOLERANCE  # not absurdly over-sampled either
    assert CHORD_TOLERANCE <= 1e-4  # the contract's bound


def test_loop_uv_count_and_xyz():
    s = bumpy()
    hole = NurbsCurve.circle([0.5, 0.5], 0.2)
    ts = TrimmedSurface(s, holes=(hole,))
    ring = ts.loop_uv(1, count=40)
    assert ring.shape == (40, 2)
    np.testing.assert_allclose(np.linalg.norm(ring - 0.5, axis=1), 0.2, atol=1e-13)
    xyz = ts.loop_xyz(1, count=40)
    np.testing.assert_allclose(xyz, s.evaluate(ring), atol=1e-12)
    assert ts.loop_xyz(0).shape == (ts.loop_uv(0).shape[0], 3)


# ------------------------------------------------------------------ containment
def test_contains_near_a_curved_hole():
    centre, radius = np.array([0.4, 0.6]), 0.25
    ts = TrimmedSurface(plane(), holes=(NurbsCurve.circle(centre, radius),))
    rng = np.random.default_rng(3)
    angles = rng.uniform(0, 2 * np.pi, 2000)
    direction = np.column_stack([np.cos(angles), np.sin(angles)])
    gap = 1e-5  # ten times the chord tolerance: must be classified right
    outside_hole = centre + (radius + gap) * direction
    inside_hole = centre + (radius - gap) * direction
    assert ts.contains(outside_hole).all()
    assert not ts.contains(inside_hole).any()
    # random points: agree with the exact classification away from a 2e-6 band
    uv = rng.uniform(0, 1, (50_000, 2))
    d = np.linalg.norm(uv - centre, axis=1)
    clear = np.abs(d - radius) > 2e-6
    got = ts.contains(uv)
    assert got.shape == (50_000,) and got.dtype == bool
    np.testing.assert_array_equal(got[clear], d[clear] > radius)


def test_contains_tolerance():
    outer = square(0.1, 0.1, 0.9, 0.9)
    ts = TrimmedSurface.from_uv(plane(), outer, [square(0.4, 0.4, 0.6, 0.6)])
    pts = np.array([
        [0.09, 0.5],   # 0.01 outside the outer loop
        [0.41, 0.5],   # 0.01 inside the hole
        [0.5, 0.5],    # hole centre: 0.1 from its loop
        [0.3, 0.3],    # clearly inside
        [0.1, 0.5],    # on the outer loop
        [0.4, 0.45],   # on the hole loop
    ])
    assert ts.contains(pts).tolist() == [False, False, False, True, True, True]
    assert ts.contains(pts, tolerance=0.02).tolist() == [True, True, False, True, True, True]
    assert ts.contains(pts, tolerance=0.005).tolist() == [False, False, False, True, True, True]
    assert ts.contains([0.3, 0.3]).tolist() == [True]


def star(rng_radii: list[float], phase: float, centre=(0.5, 0.5), scale=0.4) -> np.ndarray:
    k = len(rng_radii)
    a = phase + np.arange(k) * 2 * np.pi / k
    r = scale * np.asarray(rng_radii)
    return np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.2, 1.0), min_size=3, max_size=14), st.floats(0, 6.3),
       st.booleans())
def test_star_polygons_contains_matches_shapely(radii, phase, reverse):
    ring = star(radii, phase)
    if reverse:
        ring = ring[::-1]
    ts = TrimmedSurface.from_uv(plane(), ring)
    assert signed_area(ts.loop_uv(0)) > 0
    rng = np.random.default_rng(len(radii))
    uv = rng.uniform(0, 1, (500, 2))
    poly = shapely.Polygon(ring)
    expected = shapely.contains_xy(poly, uv[:, 0], uv[:, 1])
    assert np.array_equal(ts.contains(uv), expected)
    assert ts.area() == pytest.approx(poly.area * 6.0, rel=1e-12)


# ------------------------------------------------------------------ area
def test_area_plane_with_circular_hole():
    ts = TrimmedSurface(plane(3.0, 2.0), holes=(NurbsCurve.circle([0.5, 0.5], 0.2),))
    exact = 6.0 - np.pi * 0.2**2 * 6.0
    assert ts.area() == pytest.approx(exact, rel=1e-5)
    assert ts.area() == ts.area()  # cached, same value


def test_area_plane_with_holes_given_as_3d_circles():
    s = plane(3.0, 2.0, z=1.5)
    holes = (NurbsCurve.circle([1.0, 1.0, 1.5], 0.4), NurbsCurve.circle([2.2, 0.9, 1.5], 0.3))
    ts = TrimmedSurface.from_xyz(s, holes=holes)
    exact = 6.0 - np.pi * (0.4**2 + 0.3**2)
    assert ts.area() == pytest.approx(exact, rel=1e-5)
    assert signed_area(ts.loop_uv(1)) < 0 and signed_area(ts.loop_uv(2)) < 0


def test_area_cylinder_patch():
    cyl = NurbsSurface.cylinder(radius=2.0, height=3.0)
    ts = TrimmedSurface.from_uv(cyl, square(0.1, 0.1, 0.9, 0.4))
    ends = cyl.evaluate([[0.0, 0.1], [0.0, 0.4]])
    theta = np.arctan2(ends[:, 1], ends[:, 0])
    exact = (0.8 * 3.0) * 2.0 * (theta[1] - theta[0])
    assert ts.area() == pytest.approx(exact, rel=1e-9)
    full = TrimmedSurface(cyl)
    assert full.area() == pytest.approx(2 * np.pi * 2.0 * 3.0, rel=1e-9)


def test_area_spherical_cap_rational_and_degenerate_pole():
    sphere = NurbsSurface.sphere(radius=5.0)
    ts = TrimmedSurface.from_uv(sphere, square(0.0, 0.0, 0.3, 1.0))
    z = sphere.evaluate([[0.3, 0.0]])[0, 2]
    exact = 2 * np.pi * 5.0 * (5.0 - z)  # cap area 2 pi R h
    assert ts.area() == pytest.approx(exact, rel=1e-9)


def test_area_additive_on_curved_surface():
    s = bumpy(1)
    hole = NurbsCurve.circle([0.45, 0.55], 0.2)
    whole = TrimmedSurface(s)
    holed = TrimmedSurface(s, holes=(hole,))
    disc = TrimmedSurface(s, outer=hole)
    assert holed.area() + disc.area() == pytest.approx(whole.area(), rel=1e-12)
    # whole area against a brute-force midpoint rule on a fine grid
    n = 800
    c = (np.arange(n) + 0.5) / n
    uu, vv = np.meshgrid(c, c, indexing="ij")
    d = s.derivatives(np.column_stack([uu.ravel(), vv.ravel()]), 1)
    brute = np.linalg.norm(np.cross(d[:, 1, 0], d[:, 0, 1]), axis=1).sum() / n**2
    assert whole.area() == pytest.approx(brute, rel=1e-5)
    # the disc against the midpoint rule masked by the exact circle (looser: staircase error)
    inside = np.hypot(uu.ravel() - 0.45, vv.ravel() - 0.55) < 0.2
    f = np.linalg.norm(np.cross(d[:, 1, 0], d[:, 0, 1]), axis=1)
    assert disc.area() == pytest.approx(f[inside].sum() / n**2, rel=2e-3)


# ------------------------------------------------------------------ pull-back
def test_from_xyz_points_round_trip():
    s = bumpy(2)
    uv_loop = star([0.5, 0.9, 0.6, 1.0, 0.7, 0.8], 0.3, scale=0.3)
    xyz = s.evaluate(uv_loop)
    ts = TrimmedSurface.from_xyz(s, outer=xyz)
    np.testing.assert_allclose(ts.loop_uv(0), uv_loop, atol=1e-8)
    ref = TrimmedSurface.from_uv(s, uv_loop)
    assert ts.area() == pytest.approx(ref.area(), rel=1e-8)


def test_from_xyz_curve_round_trip():
    s = bumpy(4)
    uv_hole = NurbsCurve.circle([0.5, 0.4], 0.15)
    t = np.linspace(0, 1, 200)[:-1]
    xyz = s.evaluate(uv_hole.evaluate(t))
    space_curve = NurbsCurve.interpolate(np.vstack([xyz, xyz[:1]]), degree=3)
    ts = TrimmedSurface.from_xyz(s, holes=[space_curve])
    ring = ts.loop_uv(1)
    # pulled-back samples lie on the circle up to the interpolation error
    np.testing.assert_allclose(np.linalg.norm(ring - [0.5, 0.4], axis=1), 0.15, atol=1e-5)
    ref = TrimmedSurface(s, holes=(uv_hole,))
    assert ts.area() == pytest.approx(ref.area(), rel=1e-5)


def test_from_xyz_errors():
    s = bumpy(2)
    uv_loop = star([0.5, 0.9, 0.6, 1.0, 0.7], 0.3, scale=0.3)
    xyz = s.evaluate(uv_loop)
    lifted = xyz + 0.01 * s.normals(uv_loop)
    with pytest.raises(TrimError, match=r"hole 1: point \d+ at .* is 0.01 m from the surface"):
        TrimmedSurface.from_xyz(s, holes=[lifted])
    assert TrimmedSurface.from_xyz(s, holes=[lifted], tolerance=0.02).n_loops == 2
    with pytest.raises(TrimError, match="outer loop is a 2D curve; from_xyz takes 3D"):
        TrimmedSurface.from_xyz(s, outer=NurbsCurve.circle([0.5, 0.5], 0.1))
    with pytest.raises(TrimError, match="outer loop is not closed"):
        TrimmedSurface.from_xyz(s, outer=NurbsCurve.polyline(xyz))
    with pytest.raises(TrimError, match=r"hole 1 must be a 3D NurbsCurve or a \(k, 3\) array"):
        TrimmedSurface.from_xyz(s, holes=[uv_loop])
    with pytest.raises(TrimError, match="tolerance must be finite and > 0"):
        TrimmedSurface.from_xyz(s, outer=xyz, tolerance=0.0)


def test_points_on_curved_loops_count_as_inside():
    outer = NurbsCurve.circle([0.5, 0.5], 0.45)
    hole = NurbsCurve.circle([0.45, 0.5], 0.2)
    ts = TrimmedSurface(plane(), outer=outer, holes=(hole,))
    t = np.random.default_rng(5).uniform(0, 1, 5000)
    for curve, centre, radius in ((outer, [0.5, 0.5], 0.45), (hole, [0.45, 0.5], 0.2)):
        on = curve.evaluate(t)
        assert ts.contains(on).all()
        direction = (on - centre) / radius
        # 3e-6 beyond the loop (three times the band): outside the domain
        beyond = on + 3e-6 * direction * (1 if radius == 0.45 else -1)
        assert not ts.contains(beyond).any()
    # polyline loops are exact: no band
    sq = TrimmedSurface.from_uv(plane(), square(0.2, 0.2, 0.8, 0.8))
    assert sq.contains([[0.5, 0.8], [0.5, 0.8 + 1e-9], [0.2 - 1e-9, 0.5]]).tolist() == \
        [True, False, False]
    assert sq.contains([[0.5, 0.8 + 1e-9]], tolerance=2e-9).tolist() == [True]


def test_repr_is_short():
    ts = TrimmedSurface(bumpy(), holes=(NurbsCurve.circle([0.5, 0.5], 0.2),))
    text = repr(ts)
    assert text.startswith("TrimmedSurface(surface: 6 x 6 control points, degrees (3, 3)")
    assert "hole 1: degree 2, 9 control points" in text and len(text) < 300
