"""Tests of gridkit.nurbs: geomdl as oracle, finite differences, exact conics, validation."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from geomdl import NURBS as geomdl_nurbs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gridkit.errors import (
    DegreeError,
    KnotVectorError,
    NurbsError,
    ShapeError,
    WeightError,
)
from gridkit.nurbs import NurbsCurve, NurbsSurface


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def random_knots(rng: np.random.Generator, degree: int, count: int, lo: float = 0.0,
                 hi: float = 1.0, repeat: bool = False) -> np.ndarray:
    inner = np.sort(rng.uniform(lo, hi, count - degree - 1))
    if repeat and inner.size >= 2 and degree >= 2:
        inner[1] = inner[0]  # a double interior knot
    return np.concatenate([np.full(degree + 1, lo), inner, np.full(degree + 1, hi)])


def random_surface(seed: int, degree_u: int = 3, degree_v: int = 2, nu: int = 7, nv: int = 6,
                   domain=((0.0, 1.0), (0.0, 1.0))) -> NurbsSurface:
    rng = np.random.default_rng(seed)
    (u0, u1), (v0, v1) = domain
    return NurbsSurface(
        degree_u, degree_v,
        random_knots(rng, degree_u, nu, u0, u1, repeat=True),
        random_knots(rng, degree_v, nv, v0, v1),
        rng.normal(size=(nu, nv, 3)),
        rng.uniform(0.3, 3.0, size=(nu, nv)),
    )


def random_curve(seed: int, dim: int = 3, degree: int = 3, count: int = 9,
                 rational: bool = True) -> NurbsCurve:
    rng = np.random.default_rng(seed)
    weights = rng.uniform(0.3, 3.0, count) if rational else None
    return NurbsCurve(degree, random_knots(rng, degree, count, repeat=True),
                      rng.normal(size=(count, dim)), weights)


def geomdl_surface(surface: NurbsSurface):
    """Build the geomdl oracle directly from weighted control points (x*w, y*w, z*w, w)."""
    nu, nv = surface.control_points.shape[:2]
    w = surface.weights
    weighted = np.concatenate([surface.control_points * w[..., None], w[..., None]], axis=2)
    g = geomdl_nurbs.Surface(normalize_kv=False)
    g.degree_u, g.degree_v = surface.degree_u, surface.degree_v
    g.set_ctrlpts(weighted.reshape(-1, 4).tolist(), nu, nv)
    g.knotvector_u = surface.knots_u.tolist()
    g.knotvector_v = surface.knots_v.tolist()
    return g


def geomdl_curve(curve: NurbsCurve):
    w = curve.weights
    g = geomdl_nurbs.Curve(normalize_kv=False)
    g.degree = curve.degree
    g.ctrlptsw = np.column_stack([curve.control_points * w[:, None], w]).tolist()
    g.knotvector = curve.knots.tolist()
    return g


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


# ----------------------------------------------------------------------------------------
# evaluation against geomdl
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed, degrees, counts", [
    (0, (3, 3), (7, 6)), (1, (2, 3), (5, 8)), (2, (1, 4), (4, 7)), (3, (3, 2), (10, 4)),
])
def test_surface_derivatives_match_geomdl(seed, degrees, counts):
    surface = random_surface(seed, *degrees, *counts)
    oracle = geomdl_surface(surface)
    rng = np.random.default_rng(100 + seed)
    uv = rng.uniform(0.0, 1.0, size=(40, 2))
    uv[:4] = [[0, 0], [1, 1], [0, 1], [1, 0.37]]
    uv[4] = [surface.knots_u[degrees[0] + 1], 0.5]  # exactly on a knot
    ours = surface.derivatives(uv, order=2)
    worst = 0.0
    for k, (u, v) in enumerate(uv):
        ref = np.array(oracle.derivatives(u, v, order=2))
        for i in range(3):
            for j in range(3 - i):
                worst = max(worst, relative_error(ours[k, i, j], ref[i, j]))
    assert worst < 1e-9
    points = surface.evaluate(uv)
    ref_points = np.array(oracle.evaluate_list([tuple(p) for p in uv]))
    assert relative_error(points, ref_points) < 1e-9
    # entries above the order are zero, order 0 is the point
    assert np.all(ours[:, 1, 2] == 0) and np.all(ours[:, 2, 1] == 0) and np.all(ours[:, 2, 2] == 0)
    np.testing.assert_allclose(ours[:, 0, 0], points, atol=1e-14)


def test_surface_on_nonunit_domain_matches_geomdl():
    surface = random_surface(7, domain=((-2.0, 3.0), (10.0, 10.5)))
    oracle = geomdl_surface(surface)
    rng = np.random.default_rng(7)
    uv = np.column_stack([rng.uniform(-2, 3, 20), rng.uniform(10, 10.5, 20)])
    ours = surface.derivatives(uv, 2)
    for k, (u, v) in enumerate(uv):
        ref = np.array(oracle.derivatives(u, v, order=2))
        for i in range(3):
            for j in range(3 - i):
                assert relative_error(ours[k, i, j], ref[i, j]) < 1e-9


@pytest.mark.parametrize("seed, dim, degree, count", [
    (0, 3, 3, 9), (1, 2, 2, 6), (2, 3, 1, 4), (3, 2, 5, 11), (4, 3, 4, 5),
])
def test_curve_derivatives_match_geomdl(seed, dim, degree, count):
    curve = random_curve(seed, dim, degree, count)
    oracle = geomdl_curve(curve)
    t = np.random.default_rng(seed).uniform(0, 1, 40)
    t[:3] = [0.0, 1.0, curve.knots[degree + 1]]
    ours = curve.derivatives(t, order=2)
    assert ours.shape == (40, 3, dim)
    for k, tk in enumerate(t):
        ref = np.array(oracle.derivatives(tk, order=2))
        assert relative_error(ours[k], ref) < 1e-9
    np.testing.assert_allclose(curve.evaluate(t), ours[:, 0], atol=1e-14)


def test_evaluate_grid_matches_evaluate():
    surface = random_surface(11, nu=9, nv=8)
    u = np.linspace(0, 1, 13)
    v = np.linspace(0, 1, 17) ** 2
    grid = surface.evaluate_grid(u, v)
    uv = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
    assert grid.shape == (13, 17, 3)
    np.testing.assert_allclose(grid.reshape(-1, 3), surface.evaluate(uv), atol=1e-13)
    # non-rational fast path too
    plain = dataclasses.replace(surface, weights=None)
    np.testing.assert_allclose(plain.evaluate_grid(u, v).reshape(-1, 3), plain.evaluate(uv),
                               atol=1e-13)


def test_scalar_and_single_point_inputs():
    curve = random_curve(5)
    assert curve.evaluate(0.3).shape == (1, 3)
    surface = random_surface(5)
    assert surface.evaluate([0.2, 0.4]).shape == (1, 3)
    assert surface.derivatives([[0.2, 0.4]], order=3).shape == (1, 4, 4, 3)


def test_parameters_outside_domain_are_clamped():
    curve = random_curve(6)
    np.testing.assert_array_equal(curve.evaluate([-1.0, 2.0]), curve.evaluate([0.0, 1.0]))
    surface = random_surface(6)
    np.testing.assert_array_equal(surface.evaluate([[-0.5, 1.5]]), surface.evaluate([[0, 1]]))


# ----------------------------------------------------------------------------------------
# derivatives against finite differences
# ----------------------------------------------------------------------------------------
def test_surface_derivatives_match_finite_differences():
    surface = random_surface(21, 3, 3, 6, 6)
    rng = np.random.default_rng(21)
    uv = rng.uniform(0.05, 0.95, size=(50, 2))
    h = 1e-6
    d = surface.derivatives(uv, order=2)
    eu, ev = np.array([h, 0.0]), np.array([0.0, h])
    su = (surface.evaluate(uv + eu) - surface.evaluate(uv - eu)) / (2 * h)
    sv = (surface.evaluate(uv + ev) - surface.evaluate(uv - ev)) / (2 * h)
    first_u = lambda x: surface.derivatives(x, 1)[:, 1, 0]  # noqa: E731
    first_v = lambda x: surface.derivatives(x, 1)[:, 0, 1]  # noqa: E731
    suu = (first_u(uv + eu) - first_u(uv - eu)) / (2 * h)
    suv = (first_u(uv + ev) - first_u(uv - ev)) / (2 * h)
    svv = (first_v(uv + ev) - first_v(uv - ev)) / (2 * h)
    # the random knots may put a knot within h of a sample: skip those few points
    span_u = np.searchsorted(surface.knots_u, uv[:, 0] + h) - np.searchsorted(
        surface.knots_u, uv[:, 0] - h)
    span_v = np.searchsorted(surface.knots_v, uv[:, 1] + h) - np.searchsorted(
        surface.knots_v, uv[:, 1] - h)
    ok = (span_u == 0) & (span_v == 0)
    assert ok.sum() > 40
    for ours, fd in ((d[:, 1, 0], su), (d[:, 0, 1], sv), (d[:, 2, 0], suu),
                     (d[:, 1, 1], suv), (d[:, 0, 2], svv)):
        scale = np.max(np.abs(fd[ok]))
        assert np.max(np.abs(ours[ok] - fd[ok])) < 1e-5 * max(scale, 1.0)


def test_curve_derivatives_match_finite_differences():
    curve = random_curve(22, dim=3, degree=4, count=8)
    t = np.random.default_rng(22).uniform(0.05, 0.95, 60)
    h = 1e-6
    t = t[np.searchsorted(curve.knots, t + h) == np.searchsorted(curve.knots, t - h)]
    d = curve.derivatives(t, order=2)
    d1 = (curve.evaluate(t + h) - curve.evaluate(t - h)) / (2 * h)
    d2 = (curve.derivatives(t + h, 1)[:, 1] - curve.derivatives(t - h, 1)[:, 1]) / (2 * h)
    assert relative_error(d[:, 1], d1) < 1e-6
    assert relative_error(d[:, 2], d2) < 1e-5


def test_high_order_derivatives_vanish_above_degree():
    curve = random_curve(23, degree=2, count=5, rational=False)
    d = curve.derivatives(np.linspace(0, 1, 7), order=4)
    assert np.all(d[:, 3:] == 0)


# ----------------------------------------------------------------------------------------
# exact cases: sphere, cylinder, circle
# ----------------------------------------------------------------------------------------
CENTER = np.array([0.3, -1.2, 2.0])
RADIUS = 2.5


@pytest.fixture(scope="module")
def sphere() -> NurbsSurface:
    return NurbsSurface.sphere(CENTER, RADIUS)


def test_sphere_points_are_at_exact_radius(sphere):
    rng = np.random.default_rng(31)
    uv = np.vstack([rng.uniform(0, 1, (2000, 2)), [[0, 0], [1, 1], [0.5, 0], [0.25, 0.5]]])
    radius = np.linalg.norm(sphere.evaluate(uv) - CENTER, axis=1)
    assert np.max(np.abs(radius - RADIUS)) < 1e-12
    grid = sphere.evaluate_grid(np.linspace(0, 1, 51), np.linspace(0, 1, 61))
    assert np.max(np.abs(np.linalg.norm(grid - CENTER, axis=2) - RADIUS)) < 1e-12


def test_sphere_normals_are_radial_and_outward(sphere):
    rng = np.random.default_rng(32)
    uv = np.vstack([rng.uniform(0, 1, (300, 2)), [[0.0, 0.3], [1.0, 0.8]]])  # incl. poles
    normals = sphere.normals(uv)
    radial = (sphere.evaluate(uv) - CENTER) / RADIUS
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    assert np.max(np.abs(normals[:-2] - radial[:-2])) < 1e-9
    assert np.max(np.abs(normals[-2:] - radial[-2:])) < 1e-5  # poles: nudged normal


def test_sphere_closest_points_give_exact_distance(sphere):
    rng = np.random.default_rng(33)
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    distances = rng.uniform(0.05, 3.0, 3000) * RADIUS
    query = CENTER + directions * distances[:, None]
    axis = CENTER + np.array([[0, 0, 0.5], [0, 0, -4.0], [0, 0, 1e-3], [1e-9, 0, 3.0]])
    query = np.vstack([query, axis])
    uv, points, distance = sphere.closest_points(query)
    exact = np.abs(np.linalg.norm(query - CENTER, axis=1) - RADIUS)
    assert np.max(np.abs(distance - exact)) < 1e-8
    assert np.all((uv >= 0) & (uv <= 1))
    np.testing.assert_allclose(distance, np.linalg.norm(points - query, axis=1), atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(points - CENTER, axis=1), RADIUS, atol=1e-12)


def test_sphere_warm_start_and_project_step(sphere):
    rng = np.random.default_rng(34)
    uv_true = rng.uniform(0.1, 0.9, (500, 2))
    on = sphere.evaluate(uv_true)
    query = CENTER + (on - CENTER) * rng.uniform(0.7, 1.3, (500, 1))
    exact = np.abs(np.linalg.norm(query - CENTER, axis=1) - RADIUS)
    start = np.clip(uv_true + rng.uniform(-0.03, 0.03, (500, 2)), 0, 1)
    _, _, distance = sphere.closest_points(query, uv0=start)
    assert np.max(np.abs(distance - exact)) < 1e-8
    uv = start
    previous = np.linalg.norm(sphere.evaluate(uv) - query, axis=1)
    for _ in range(6):
        uv = sphere.project_step(query, uv)
        now = np.linalg.norm(sphere.evaluate(uv) - query, axis=1)
        assert np.all(now <= previous + 1e-15)  # never moves away
        previous = now
    assert np.max(np.abs(previous - exact)) < 1e-8  # Newton converges from a warm start


def test_cylinder_exact_radius_and_closest_points():
    cylinder = NurbsSurface.cylinder((1.0, 2.0, -1.0), 1.5, 4.0)
    rng = np.random.default_rng(35)
    points = cylinder.evaluate(rng.uniform(0, 1, (1000, 2)))
    assert np.max(np.abs(np.hypot(points[:, 0] - 1, points[:, 1] - 2) - 1.5)) < 1e-12
    query = np.column_stack([rng.uniform(-3, 5, 1000), rng.uniform(-2, 6, 1000),
                             rng.uniform(-0.9, 2.9, 1000)])
    _, _, distance = cylinder.closest_points(query)
    exact = np.abs(np.hypot(query[:, 0] - 1, query[:, 1] - 2) - 1.5)
    assert np.max(np.abs(distance - exact)) < 1e-8


def test_surface_closest_points_clamped_to_boundary():
    # points beyond a corner of a flat patch project to the corner / edges
    plane = NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
                         np.array([[[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0]]], float))
    query = np.array([[2.0, 3.0, 1.0], [-1.0, 0.5, -2.0], [0.25, 0.75, 0.5]])
    uv, points, distance = plane.closest_points(query)
    np.testing.assert_allclose(uv, [[1, 1], [0, 0.5], [0.25, 0.75]], atol=1e-12)
    np.testing.assert_allclose(distance, [math.sqrt(1 + 4 + 1), math.sqrt(1 + 4), 0.5],
                               atol=1e-12)


def test_random_surface_closest_points_beat_dense_sampling():
    # a gently curved rational roof-like surface (the intended use), 10 m x 8 m
    rng = np.random.default_rng(36)
    nu, nv = 7, 6
    grid = np.stack(np.meshgrid(np.linspace(0, 10, nu), np.linspace(0, 8, nv), indexing="ij"),
                    axis=-1)
    net = np.concatenate([grid, rng.uniform(0, 3, (nu, nv, 1))], axis=2)
    surface = NurbsSurface(3, 3, random_knots(rng, 3, nu), random_knots(rng, 3, nv), net,
                           rng.uniform(0.5, 2.0, (nu, nv)))
    query = surface.evaluate(rng.uniform(0, 1, (300, 2))) + rng.normal(scale=0.5,
                                                                       size=(300, 3))
    uv, points, distance = surface.closest_points(query)
    dense = surface.evaluate_grid(np.linspace(0, 1, 400), np.linspace(0, 1, 400))
    from scipy.spatial import cKDTree

    brute, _ = cKDTree(dense.reshape(-1, 3)).query(query)
    assert np.all(distance <= brute + 1e-12)
    # first-order optimality at interior solutions
    d = surface.derivatives(uv, 1)
    r = points - query
    interior = np.all((uv > 1e-9) & (uv < 1 - 1e-9), axis=1)
    g = np.column_stack([np.einsum("kd,kd->k", d[:, 1, 0], r),
                         np.einsum("kd,kd->k", d[:, 0, 1], r)])
    assert np.max(np.abs(g[interior])) < 1e-10


def test_circle_is_exact():
    circle = NurbsCurve.circle((1.0, 2.0), 0.7)
    assert circle.domain == (0.0, 1.0) and circle.count == 9 and circle.is_rational
    t = np.linspace(0, 1, 1001)
    points = circle.evaluate(t)
    assert np.max(np.abs(np.linalg.norm(points - [1, 2], axis=1) - 0.7)) < 1e-14
    angle = np.unwrap(np.arctan2(points[:, 1] - 2, points[:, 0] - 1))
    assert np.all(np.diff(angle) > 0)  # counter-clockwise
    assert circle.is_closed()
    assert abs(circle.length() - 2 * math.pi * 0.7) < 1e-10 * 2 * math.pi * 0.7
    circle3 = NurbsCurve.circle((0.0, 0.0, 5.0), 2.0)
    assert circle3.dim == 3 and np.allclose(circle3.evaluate(t)[:, 2], 5.0)


def test_curve_closest_points_on_circle():
    circle = NurbsCurve.circle((1.0, 2.0), 0.7)
    rng = np.random.default_rng(41)
    query = rng.normal(size=(2000, 2)) + [1, 2]
    t, points, distance = circle.closest_points(query)
    exact = np.abs(np.linalg.norm(query - [1, 2], axis=1) - 0.7)
    assert np.max(np.abs(distance - exact)) < 1e-10
    t2, _, distance2 = circle.closest_points(query, t0=np.clip(t + 0.01, 0, 1))
    assert np.max(np.abs(distance2 - exact)) < 1e-10
    t3 = circle.project_step(query, np.clip(t + 0.001, 0, 1))
    assert np.all(np.linalg.norm(circle.evaluate(t3) - query, axis=1) <= np.linalg.norm(
        circle.evaluate(np.clip(t + 0.001, 0, 1)) - query, axis=1) + 1e-15)


def test_curve_closest_points_clamped_at_ends():
    line = NurbsCurve.polyline([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    t, points, distance = line.closest_points([[-1.0, 1.0, 0.0], [3.0, 0.0, 0.0], [1, 1, 1]])
    np.testing.assert_allclose(t, [0.0, 2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(distance, [math.sqrt(2), 1.0, math.sqrt(2)], atol=1e-12)


# ----------------------------------------------------------------------------------------
# curve lengths, division, editing
# ----------------------------------------------------------------------------------------
def test_length_of_polyline_and_rational_curve():
    line = NurbsCurve.polyline([[0, 0], [3, 4], [3, 10]])
    assert line.domain == (0.0, 11.0)
    assert line.length() == pytest.approx(11.0, rel=1e-14)
    curve = random_curve(51)
    # compare with a very fine chord sum (error ~ L h^2 / 24 kappa)
    fine = curve.evaluate(np.linspace(0, 1, 400_001))
    chord = np.sum(np.linalg.norm(np.diff(fine, axis=0), axis=1))
    assert curve.length() == pytest.approx(chord, rel=1e-7)
    assert curve.length() >= chord


def test_arc_length_and_param_at_length_are_inverse():
    curve = random_curve(52, dim=2)
    total = curve.length()
    s = np.linspace(0, total, 200)
    t = curve.param_at_length(s)
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(curve.arc_length(t), s, atol=1e-11 * total)
    assert curve.arc_length(np.array([1.0]))[0] == pytest.approx(total, rel=1e-13)
    assert curve.arc_length(0.0)[0] == 0.0


def test_divide_by_count_gives_equal_arcs():
    curve = random_curve(53)
    t, points = curve.divide_by_count(12)
    assert t.shape == (13,) and points.shape == (13, 3)
    assert t[0] == 0.0 and t[-1] == 1.0
    arcs = np.diff(curve.arc_length(t))
    np.testing.assert_allclose(arcs, curve.length() / 12, rtol=1e-10)
    np.testing.assert_allclose(points, curve.evaluate(t))


def test_divide_by_length():
    circle = NurbsCurve.circle((0.0, 0.0), 1.0)
    t, points = circle.divide_by_length(1.0)
    arcs = np.diff(circle.arc_length(t))
    assert t.shape == (8,)  # 2 pi = 6 full steps + a shorter last piece, ends included
    np.testing.assert_allclose(arcs[:-1], 1.0, rtol=1e-10)
    assert arcs[-1] == pytest.approx(2 * math.pi - 6, rel=1e-9)
    square = NurbsCurve.polyline([[0, 0], [1, 0], [1, 1], [0, 1]], closed=True)
    t, points = square.divide_by_length(0.5)  # exact multiple: no sliver at the end
    assert t.shape == (9,)
    np.testing.assert_allclose(points[-1], [0, 0], atol=1e-12)
    t, points = square.divide_by_length(10.0)  # longer than the curve: just the ends
    assert t.shape == (2,)


def test_extend_adds_tangent_lines():
    curve = random_curve(54, dim=2, degree=3, count=7)
    extended = curve.extend(start=0.4, end=0.25)
    (t0, t1), (e0, e1) = curve.domain, extended.domain
    assert e0 < t0 and e1 > t1 and extended.degree == curve.degree
    assert extended.length() == pytest.approx(curve.length() + 0.65, rel=1e-10)
    t = np.linspace(t0, t1, 101)
    np.testing.assert_allclose(extended.evaluate(t), curve.evaluate(t), atol=1e-12)
    ends = curve.derivatives([t0, t1], 1)
    tangent = ends[:, 1] / np.linalg.norm(ends[:, 1], axis=1, keepdims=True)
    np.testing.assert_allclose(extended.evaluate(e0)[0], ends[0, 0] - 0.4 * tangent[0],
                               atol=1e-12)
    np.testing.assert_allclose(extended.evaluate(e1)[0], ends[1, 0] + 0.25 * tangent[1],
                               atol=1e-12)
    # the extension is straight and joins C1 (same first derivative at the joint)
    line = extended.evaluate(np.linspace(e0, t0, 9)) - ends[0, 0]
    cross = line[:, 0] * tangent[0, 1] - line[:, 1] * tangent[0, 0]
    assert np.max(np.abs(cross)) < 1e-12
    np.testing.assert_allclose(extended.derivatives(t0, 1)[0, 1], ends[0, 1], rtol=1e-10)
    only_end = curve.extend(end=1.0)
    assert only_end.domain[0] == t0 and only_end.domain[1] > t1
    assert curve.extend() == curve
    with pytest.raises(NurbsError):
        curve.extend(start=-1.0)


def test_reversed_and_is_closed():
    curve = random_curve(55)
    back = curve.reversed()
    t = np.linspace(0, 1, 50)
    np.testing.assert_allclose(back.evaluate(1 - t), curve.evaluate(t), atol=1e-13)
    assert back.reversed() == curve
    assert not curve.is_closed()
    assert NurbsCurve.polyline([[0, 0], [1, 0], [0, 1]], closed=True).is_closed()


def test_polyline_and_sample():
    line = NurbsCurve.polyline([[0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 2, 0]])
    assert line.degree == 1 and line.count == 3  # duplicate dropped
    np.testing.assert_allclose(line.evaluate([0.5, 2.0]), [[0.5, 0, 0], [1, 1, 0]])
    samples = line.sample(4)
    assert samples.shape == (4, 3)
    np.testing.assert_allclose(samples[[0, -1]], [[0, 0, 0], [1, 2, 0]])


def test_interpolate_passes_through_points():
    rng = np.random.default_rng(56)
    points = np.cumsum(rng.uniform(0.2, 1.0, (15, 3)), axis=0)
    curve = NurbsCurve.interpolate(points)
    chord = np.linalg.norm(np.diff(points, axis=0), axis=1)
    params = np.concatenate([[0], np.cumsum(chord)]) / chord.sum()
    np.testing.assert_allclose(curve.evaluate(params), points, atol=1e-12)
    assert curve.degree == 3 and curve.domain == (0.0, 1.0)
    assert NurbsCurve.interpolate(points[:3]).degree == 2
    with pytest.raises(ShapeError):
        NurbsCurve.interpolate([[0, 0], [0, 0], [1, 1]])


# ----------------------------------------------------------------------------------------
# fitting and geomdl conversion
# ----------------------------------------------------------------------------------------
def test_fit_recovers_cubic_polynomial_exactly():
    u = np.linspace(0, 2, 25)
    v = np.linspace(-1, 1, 20)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    height = uu**3 - 2 * uu * vv**2 + vv - 0.5
    points = np.stack([uu, vv, height], axis=-1)
    surface = NurbsSurface.fit(points, 6, 5, u=u, v=v)
    assert surface.domain == ((0.0, 2.0), (-1.0, 1.0))
    rng = np.random.default_rng(61)
    uv = np.column_stack([rng.uniform(0, 2, 200), rng.uniform(-1, 1, 200)])
    xyz = surface.evaluate(uv)
    exact = uv[:, 0] ** 3 - 2 * uv[:, 0] * uv[:, 1] ** 2 + uv[:, 1] - 0.5
    np.testing.assert_allclose(xyz[:, :2], uv, atol=1e-12)
    np.testing.assert_allclose(xyz[:, 2], exact, atol=1e-11)


def test_fit_approximates_smooth_function():
    u = np.linspace(0, 1, 60)
    v = np.linspace(0, 1, 50)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    points = np.stack([10 * uu, 8 * vv, np.sin(3 * uu) * np.cos(2 * vv)], axis=-1)
    surface = NurbsSurface.fit(points, 14, 12)
    rng = np.random.default_rng(62)
    uv = rng.uniform(0, 1, (300, 2))
    xyz = surface.evaluate(uv)
    exact = np.sin(3 * uv[:, 0]) * np.cos(2 * uv[:, 1])
    assert np.max(np.abs(xyz[:, 2] - exact)) < 1e-5
    with pytest.raises(DegreeError):
        NurbsSurface.fit(points, 3, 12)
    with pytest.raises(NurbsError):
        NurbsSurface.fit(points, 61, 12)
    with pytest.raises(ShapeError):
        NurbsSurface.fit(points[..., :2], 10, 10)


@pytest.mark.parametrize("rational", [True, False])
def test_curve_geomdl_round_trip(rational):
    curve = random_curve(71, dim=3, rational=rational)
    curve = NurbsCurve(curve.degree, curve.knots * 3.0 - 1.0, curve.control_points,
                       curve.weights)  # a non-unit domain survives
    g = curve.to_geomdl()
    assert bool(g.rational) == rational
    back = NurbsCurve.from_geomdl(g)
    assert back.degree == curve.degree and np.array_equal(back.knots, curve.knots)
    assert (back.weights is None) == (not rational)
    if rational:  # coordinates go through x * w / w: equal to rounding
        np.testing.assert_allclose(back.weights, curve.weights, rtol=1e-15)
        np.testing.assert_allclose(back.control_points, curve.control_points, rtol=1e-14,
                                   atol=1e-15)
    else:
        assert back == curve
    t = np.linspace(-1.0, 2.0, 11)
    np.testing.assert_allclose(np.array(g.evaluate_list(t.tolist())), curve.evaluate(t),
                               atol=1e-12)
    if rational:  # geomdl stores weighted coordinates (x*w, y*w, z*w, w)
        np.testing.assert_allclose(np.array(g.ctrlptsw)[:, :3],
                                   curve.control_points * curve.weights[:, None])
        np.testing.assert_allclose(g.weights, curve.weights)
        np.testing.assert_allclose(np.array(g.ctrlpts), curve.control_points)


@pytest.mark.parametrize("rational", [True, False])
def test_surface_geomdl_round_trip(rational):
    surface = random_surface(72, domain=((0.0, 4.0), (-1.0, 1.0)))
    if not rational:
        surface = dataclasses.replace(surface, weights=None)
    g = surface.to_geomdl()
    back = NurbsSurface.from_geomdl(g)
    assert np.array_equal(back.knots_u, surface.knots_u)
    assert np.array_equal(back.knots_v, surface.knots_v)
    assert (back.degree_u, back.degree_v) == (surface.degree_u, surface.degree_v)
    np.testing.assert_allclose(back.control_points, surface.control_points, rtol=1e-14,
                               atol=1e-15)
    if rational:
        np.testing.assert_allclose(back.weights, surface.weights, rtol=1e-15)
    else:
        assert back == surface
    uv = [(0.5, 0.2), (3.9, -0.9)]
    np.testing.assert_allclose(np.array(g.evaluate_list(uv)), surface.evaluate(uv),
                               atol=1e-12)


def test_from_geomdl_reads_geomdl_built_nurbs():
    g = geomdl_nurbs.Curve()
    g.degree = 2
    g.ctrlpts = [[0, 0], [1, 1], [2, 0]]
    g.weights = [1.0, 2.0, 1.0]
    g.knotvector = [0, 0, 0, 1, 1, 1]
    curve = NurbsCurve.from_geomdl(g)
    np.testing.assert_allclose(curve.control_points, [[0, 0], [1, 1], [2, 0]])
    np.testing.assert_allclose(curve.weights, [1, 2, 1])
    np.testing.assert_allclose(curve.evaluate(0.5)[0], g.evaluate_single(0.5), atol=1e-14)
    with pytest.raises(NurbsError):
        NurbsCurve.from_geomdl(object())


def test_import_does_not_load_geomdl():
    code = "import sys, gridkit.nurbs; print('geomdl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


# ----------------------------------------------------------------------------------------
# immutability and validation
# ----------------------------------------------------------------------------------------
def test_values_are_frozen_and_read_only():
    curve = random_curve(81)
    surface = random_surface(81)
    with pytest.raises(dataclasses.FrozenInstanceError):
        curve.degree = 2
    with pytest.raises(ValueError):
        curve.control_points[0, 0] = 1.0
    with pytest.raises(ValueError):
        surface.weights[0, 0] = 1.0
    with pytest.raises(ValueError):
        surface.knots_u[0] = -1.0
    source = np.array([[0.0, 0.0], [1.0, 0.0]])
    line = NurbsCurve(1, [0, 0, 1, 1], source)
    source[0, 0] = 5.0  # the value owns a copy
    assert line.control_points[0, 0] == 0.0
    assert hash(curve) == hash(random_curve(81)) and curve == random_curve(81)


VALID_KNOTS = [0.0, 0.0, 0.0, 0.0, 0.4, 1.0, 1.0, 1.0, 1.0]
VALID_POINTS = np.arange(15, dtype=float).reshape(5, 3)


@pytest.mark.parametrize("kwargs, error", [
    ({"degree": 0}, DegreeError),
    ({"degree": -2}, DegreeError),
    ({"degree": 2.5}, DegreeError),
    ({"degree": True}, DegreeError),
    ({"degree": 5}, DegreeError),  # needs 6 control points
    ({"knots": VALID_KNOTS[:-1]}, KnotVectorError),
    ({"knots": VALID_KNOTS + [1.0]}, KnotVectorError),
    ({"knots": [0, 0, 0, 0, 0.6, 0.4, 1, 1, 1]}, KnotVectorError),  # decreasing
    ({"knots": [0, 0, 0, 0.1, 0.4, 1, 1, 1, 1]}, KnotVectorError),  # not clamped
    ({"knots": [0, 0, 0, 0, 0.4, 0.9, 1, 1, 1]}, KnotVectorError),  # not clamped at end
    ({"knots": [0, 0, 0, 0, 0.4, 1, 1, 1, 1.5]}, KnotVectorError),
    ({"knots": [1, 1, 1, 1, 1, 1, 1, 1, 1]}, KnotVectorError),  # empty domain
    ({"knots": [0, 0, 0, 0, np.nan, 1, 1, 1, 1]}, KnotVectorError),
    ({"knots": [[0, 0, 0, 0, 0.4, 1, 1, 1, 1]]}, KnotVectorError),
    ({"knots": "abc"}, KnotVectorError),
    ({"weights": [1, 1, 0, 1, 1]}, WeightError),
    ({"weights": [1, 1, -1, 1, 1]}, WeightError),
    ({"weights": [1, 1, np.nan, 1, 1]}, WeightError),
    ({"weights": [1, 1, np.inf, 1, 1]}, WeightError),
    ({"weights": [1, 1, 1, 1]}, WeightError),
    ({"weights": [[1, 1, 1, 1, 1]]}, WeightError),
    ({"control_points": np.full((5, 3), np.nan)}, ShapeError),
    ({"control_points": np.ones((5, 4))}, ShapeError),
    ({"control_points": np.ones(15)}, ShapeError),
    ({"control_points": [[0, 0, 0], [1, 1]]}, ShapeError),  # ragged
    ({"control_points": [["a", "b", "c"]] * 5}, ShapeError),
])
def test_curve_validation_errors(kwargs, error):
    args = {"degree": 3, "knots": VALID_KNOTS, "control_points": VALID_POINTS, "weights": None}
    args.update(kwargs)
    with pytest.raises(error) as info:
        NurbsCurve(**args)
    message = str(info.value)
    assert message and "\n" not in message


def test_interior_knot_multiplicity_above_degree_is_rejected():
    with pytest.raises(KnotVectorError, match="multiplicity"):
        NurbsCurve(2, [0, 0, 0, 0.5, 0.5, 0.5, 1, 1, 1], np.zeros((6, 2)))


def test_surface_validation_errors():
    good = random_surface(90)
    base = dict(degree_u=good.degree_u, degree_v=good.degree_v, knots_u=good.knots_u,
                knots_v=good.knots_v, control_points=good.control_points, weights=good.weights)
    cases = [
        ({"control_points": good.control_points[..., :2]}, ShapeError),
        ({"control_points": good.control_points[0]}, ShapeError),
        ({"weights": good.weights[:, :-1]}, WeightError),
        ({"weights": -good.weights}, WeightError),
        ({"knots_u": good.knots_v}, KnotVectorError),
        ({"knots_v": good.knots_v[::-1]}, KnotVectorError),
        ({"degree_u": 0}, DegreeError),
        ({"degree_v": 9}, DegreeError),
    ]
    for change, error in cases:
        with pytest.raises(error):
            NurbsSurface(**{**base, **change})


@pytest.mark.parametrize("bad", [np.nan, np.inf, "x", [[0.1, 0.2]], np.zeros((2, 2))])
def test_curve_parameter_errors(bad):
    with pytest.raises(ShapeError):
        random_curve(91).evaluate(bad)


@pytest.mark.parametrize("bad", [[[np.nan, 0.1]], np.zeros((3, 3)), np.zeros(3), "uv",
                                 np.zeros((2, 2, 2))])
def test_surface_parameter_errors(bad):
    surface = random_surface(92)
    with pytest.raises(ShapeError):
        surface.evaluate(bad)
    with pytest.raises(ShapeError):
        surface.normals(bad)


def test_none_and_complex_input_is_rejected_not_cast():
    curve = random_curve(94)
    with pytest.raises(ShapeError, match="t must be an array of real numbers, got None"):
        curve.evaluate(None)
    with pytest.raises(ShapeError, match="uv must be an array of real numbers, got None"):
        random_surface(94).evaluate(None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: the input is refused before a cast
        with pytest.raises(ShapeError, match="control_points must be an array of real "
                                             "numbers, got complex values"):
            NurbsCurve(1, [0, 0, 1, 1], [[0, 1j], [1, 1]])
        with pytest.raises(WeightError, match="got complex values"):
            NurbsCurve(1, [0, 0, 1, 1], [[0, 0], [1, 1]], weights=np.array([1, 1 + 0j]))
        with pytest.raises(ShapeError, match="got complex values"):
            curve.evaluate(np.array([0.5 + 0.5j]))


def test_sampling_counts_are_capped_at_ten_million():
    line = NurbsCurve(1, [0, 0, 1, 1], [[0, 0], [1, 1]])
    with pytest.raises(NurbsError, match=r"count must be an integer in \[2, 10000000\]"):
        line.sample(10_000_001)
    with pytest.raises(NurbsError, match=r"count must be an integer in \[1, 10000000\]"):
        line.divide_by_count(10**12)
    assert line.sample(2).shape == (2, 2)


def test_operation_argument_errors():
    curve = random_curve(93)
    surface = random_surface(93)
    with pytest.raises(ShapeError):
        surface.closest_points(np.zeros((3, 2)))
    with pytest.raises(ShapeError):
        surface.closest_points(np.zeros((3, 3)), uv0=np.zeros((2, 2)))
    with pytest.raises(ShapeError):
        surface.project_step(np.zeros((3, 3)), np.zeros((4, 2)))
    with pytest.raises(ShapeError):
        curve.closest_points(np.zeros((3, 2)))
    with pytest.raises(NurbsError):
        curve.derivatives([0.5], order=-1)
    with pytest.raises(NurbsError):
        curve.divide_by_count(0)
    with pytest.raises(NurbsError):
        curve.divide_by_length(0.0)
    with pytest.raises(NurbsError):
        curve.divide_by_length(np.nan)
    with pytest.raises(NurbsError):
        NurbsCurve.circle((0, 0), -1.0)
    with pytest.raises(ShapeError):
        NurbsCurve.polyline([[0, 0], [0, 0]])


# --- property tests: random corruption of valid inputs -------------------------------------
@st.composite
def curve_spec(draw):
    degree = draw(st.integers(1, 4))
    count = draw(st.integers(degree + 1, degree + 6))
    dim = draw(st.sampled_from([2, 3]))
    inner = sorted(draw(st.lists(st.floats(0.01, 0.99), min_size=count - degree - 1,
                                 max_size=count - degree - 1)))
    knots = [0.0] * (degree + 1) + inner + [1.0] * (degree + 1)
    points = draw(st.lists(st.lists(st.floats(-10, 10), min_size=dim, max_size=dim),
                           min_size=count, max_size=count))
    weights = draw(st.lists(st.floats(0.1, 10), min_size=count, max_size=count))
    return degree, knots, points, weights


def _valid(degree, knots, points, weights):
    inner = np.asarray(knots[degree + 1: -degree - 1])
    if inner.size == 0:
        return True
    return np.unique(inner, return_counts=True)[1].max() <= degree


CORRUPTIONS = ["drop_knot", "extra_knot", "decreasing", "unclamp_start", "unclamp_end",
               "nan_knot", "zero_weight", "negative_weight", "nan_weight", "short_weights",
               "nan_point", "inf_point", "bad_dim", "flat_points", "degree_zero",
               "degree_float", "too_few_points"]
EXPECTED = {
    "drop_knot": KnotVectorError, "extra_knot": KnotVectorError, "decreasing": KnotVectorError,
    "unclamp_start": KnotVectorError, "unclamp_end": KnotVectorError,
    "nan_knot": KnotVectorError, "zero_weight": WeightError, "negative_weight": WeightError,
    "nan_weight": WeightError, "short_weights": WeightError, "nan_point": ShapeError,
    "inf_point": ShapeError, "bad_dim": ShapeError, "flat_points": ShapeError,
    "degree_zero": DegreeError, "degree_float": DegreeError, "too_few_points": DegreeError,
}


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=curve_spec(), corruption=st.sampled_from(CORRUPTIONS), index=st.integers(0, 100))
def test_corrupted_curves_raise_documented_error(spec, corruption, index):
    degree, knots, points, weights = spec
    if not _valid(degree, knots, points, weights):
        return
    NurbsCurve(degree, knots, points, weights)  # the uncorrupted spec is valid
    knots, points, weights = list(knots), [list(p) for p in points], list(weights)
    i = index % len(weights)
    if corruption == "drop_knot":
        knots = knots[:-1]
    elif corruption == "extra_knot":
        knots = knots + [1.0]
    elif corruption == "decreasing":
        knots = knots[::-1]
    elif corruption == "unclamp_start":
        knots[0] = -1e-3
    elif corruption == "unclamp_end":
        knots[-1] = 1.5
    elif corruption == "nan_knot":
        knots[index % len(knots)] = math.nan
    elif corruption == "zero_weight":
        weights[i] = 0.0
    elif corruption == "negative_weight":
        weights[i] = -weights[i]
    elif corruption == "nan_weight":
        weights[i] = math.nan
    elif corruption == "short_weights":
        weights = weights[:-1]
    elif corruption == "nan_point":
        points[i][0] = math.nan
    elif corruption == "inf_point":
        points[i][-1] = -math.inf
    elif corruption == "bad_dim":
        points = [p + [0.0, 0.0] for p in points]
    elif corruption == "flat_points":
        points = [c for p in points for c in p]
    elif corruption == "degree_zero":
        degree = 0
    elif corruption == "degree_float":
        degree = degree + 0.5
    elif corruption == "too_few_points":
        degree = len(points)
        knots = [0.0] * (degree + 1) + [1.0] * (degree + 1)
        knots = knots[:-1]  # would have the right count only for len + 1 points
    with pytest.raises(EXPECTED[corruption]):
        NurbsCurve(degree, knots, points, weights)


@settings(max_examples=60, deadline=None)
@given(data=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                               st.integers(-5, 5)), min_size=0, max_size=12),
       shape=st.sampled_from([(-1,), (-1, 1), (-1, 2), (-1, 3), (1, -1, 2)]))
def test_surface_evaluate_never_raises_raw_numpy_errors(data, shape):
    surface = random_surface(95)
    arr = np.asarray(data, dtype=float)
    try:
        arr = arr.reshape(shape)
    except ValueError:
        return
    try:
        out = surface.evaluate(arr)
    except ShapeError:
        return
    assert out.shape == (arr.reshape(-1, 2).shape[0], 3)
    assert np.all(np.isfinite(out))


SURFACE_CORRUPTIONS = {
    "knots_u_short": KnotVectorError, "knots_v_decreasing": KnotVectorError,
    "knots_u_unclamped": KnotVectorError, "knots_v_nan": KnotVectorError,
    "weights_zero": WeightError, "weights_negative": WeightError, "weights_nan": WeightError,
    "weights_transposed": WeightError, "points_nan": ShapeError, "points_2d": ShapeError,
    "points_flat": ShapeError, "degree_u_zero": DegreeError, "degree_v_too_high": DegreeError,
}


@settings(max_examples=80, deadline=None)
@given(degree_u=st.integers(1, 3), degree_v=st.integers(1, 3), extra_u=st.integers(0, 3),
       extra_v=st.integers(1, 3), seed=st.integers(0, 2**16),
       corruption=st.sampled_from(sorted(SURFACE_CORRUPTIONS)), index=st.integers(0, 50))
def test_corrupted_surfaces_raise_documented_error(degree_u, degree_v, extra_u, extra_v, seed,
                                                   corruption, index):
    rng = np.random.default_rng(seed)
    nu, nv = degree_u + 1 + extra_u, degree_v + 1 + extra_v
    args = {
        "degree_u": degree_u, "degree_v": degree_v,
        "knots_u": random_knots(rng, degree_u, nu), "knots_v": random_knots(rng, degree_v, nv),
        "control_points": rng.normal(size=(nu, nv, 3)),
        "weights": rng.uniform(0.2, 5.0, (nu, nv)),
    }
    NurbsSurface(**args)  # valid before corruption
    i, j = index % nu, (index // nu) % nv
    if corruption == "knots_u_short":
        args["knots_u"] = args["knots_u"][1:]
    elif corruption == "knots_v_decreasing":
        args["knots_v"] = args["knots_v"][::-1]
    elif corruption == "knots_u_unclamped":
        args["knots_u"] = np.concatenate([[-0.5], args["knots_u"][1:]])
    elif corruption == "knots_v_nan":
        args["knots_v"] = args["knots_v"].copy()
        args["knots_v"][index % nv] = np.nan
    elif corruption == "weights_zero":
        args["weights"][i, j] = 0.0
    elif corruption == "weights_negative":
        args["weights"][i, j] = -1.0
    elif corruption == "weights_nan":
        args["weights"][i, j] = np.nan
    elif corruption == "weights_transposed":
        args["weights"] = args["weights"].T
    elif corruption == "points_nan":
        args["control_points"][i, j, index % 3] = np.nan
    elif corruption == "points_2d":
        args["control_points"] = args["control_points"][..., :2]
    elif corruption == "points_flat":
        args["control_points"] = args["control_points"].reshape(-1, 3)
    elif corruption == "degree_u_zero":
        args["degree_u"] = 0
    elif corruption == "degree_v_too_high":
        args["degree_v"] = nv
    if corruption == "weights_transposed" and nu == nv:
        args["weights"] = args["weights"][:, :-1]
    with pytest.raises(SURFACE_CORRUPTIONS[corruption]) as info:
        NurbsSurface(**args)
    assert "\n" not in str(info.value)


def test_tangents_and_normals_are_unit_and_consistent():
    curve = random_curve(96, dim=2)
    t = np.linspace(0, 1, 25)
    tangent = curve.tangents(t)
    d1 = curve.derivatives(t, 1)[:, 1]
    np.testing.assert_allclose(np.linalg.norm(tangent, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(tangent * np.linalg.norm(d1, axis=1, keepdims=True), d1,
                               atol=1e-12)
    surface = random_surface(96)
    uv = np.random.default_rng(96).uniform(0, 1, (40, 2))
    d = surface.derivatives(uv, 1)
    normal = surface.normals(uv)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("kd,kd->k", normal, d[:, 1, 0]), 0.0, atol=1e-10)
    np.testing.assert_allclose(np.einsum("kd,kd->k", normal, d[:, 0, 1]), 0.0, atol=1e-10)
    assert np.all(np.einsum("kd,kd->k", normal, np.cross(d[:, 1, 0], d[:, 0, 1])) > 0)
    assert surface.is_rational and not dataclasses.replace(surface, weights=None).is_rational
    assert curve.dim == 2 and surface.count == (7, 6)


# ----------------------------------------------------------------------------------------
# the power-form kernel: span boundaries, clamped ends, cancellation, blocks, high orders
# ----------------------------------------------------------------------------------------
def _geomdl_ders(oracle, uv: np.ndarray, order: int) -> np.ndarray:
    return np.array([oracle.derivatives(u, v, order=order) for u, v in uv])


def _assert_surface_matches(surface: NurbsSurface, oracle, uv: np.ndarray, order: int,
                            tolerance: float = 1e-9) -> None:
    ours = surface.derivatives(uv, order)
    ref = _geomdl_ders(oracle, uv, order)
    for i in range(order + 1):
        for j in range(order + 1 - i):
            if not surface.is_rational and (i > surface.degree_u or j > surface.degree_v):
                # a polynomial's derivatives above its degree are zero (geomdl returns
                # rounding noise there, amplified by tiny spans)
                assert np.all(ours[:, i, j] == 0.0), (i, j)
                continue
            assert relative_error(ours[:, i, j], ref[:, i, j]) < tolerance, (i, j)
    # above the order, exact zeros
    above = np.add.outer(np.arange(order + 1), np.arange(order + 1)) > order
    assert np.all(ours[:, above] == 0.0)


def test_surface_on_every_knot_and_at_every_corner_matches_geomdl():
    """Points exactly on every interior knot line (in u, in v, both), the domain corners and
    edges: the span convention (a knot belongs to the span on its right, the end to the
    last span) must agree with geomdl for orders 0, 1, 2 (a double knot included)."""
    surface = random_surface(201, 3, 3, 9, 8)
    oracle = geomdl_surface(surface)
    ku = np.unique(surface.knots_u)
    kv = np.unique(surface.knots_v)
    uv = np.stack(np.meshgrid(ku, kv, indexing="ij"), axis=-1).reshape(-1, 2)
    mids = np.stack(np.meshgrid(ku, 0.5 * (kv[1:] + kv[:-1]), indexing="ij"), axis=-1)
    uv = np.vstack([uv, mids.reshape(-1, 2), mids.reshape(-1, 2)[:, ::-1].clip(0, 1)])
    assert np.any(np.diff(surface.knots_u[4:-4]) == 0)  # the double knot is there
    _assert_surface_matches(surface, oracle, uv, 2)
    np.testing.assert_array_equal(surface.evaluate(uv), surface.derivatives(uv, 0)[:, 0, 0])


def test_curve_on_every_knot_matches_geomdl():
    for seed, degree, count in ((202, 3, 12), (203, 2, 9), (204, 5, 11), (205, 1, 6)):
        curve = random_curve(seed, dim=3, degree=degree, count=count)
        oracle = geomdl_curve(curve)
        t = np.unique(curve.knots)
        ours = curve.derivatives(t, 2)
        ref = np.array([oracle.derivatives(x, order=2) for x in t])
        assert relative_error(ours, ref) < 1e-9, seed
        np.testing.assert_array_equal(curve.evaluate(t), ours[:, 0])


def test_clamping_outside_the_domain_is_exact_for_derivatives_too():
    surface = random_surface(206)
    inside = np.array([[0.0, 0.3], [1.0, 0.7], [0.2, 0.0], [0.6, 1.0], [0.0, 1.0]])
    outside = np.array([[-3.0, 0.3], [7.0, 0.7], [0.2, -1e-3], [0.6, 1e9], [-1e-300, 2.0]])
    np.testing.assert_array_equal(surface.derivatives(outside, 2),
                                  surface.derivatives(inside, 2))
    curve = random_curve(206)
    np.testing.assert_array_equal(curve.derivatives([-5.0, 1.0 + 1e-12], 2),
                                  curve.derivatives([0.0, 1.0], 2))


@pytest.mark.parametrize("degrees, counts", [((3, 3), (40, 30)), ((2, 4), (25, 33))])
def test_many_spans_match_geomdl_for_orders_up_to_three(degrees, counts):
    """Many non-uniform spans (the look-up-table span location with its corrections) and
    order 3 (the generic derivative and rational quotient paths)."""
    rng = np.random.default_rng(207)
    nu, nv = counts
    knots_u = np.concatenate([[0.0] * (degrees[0] + 1),
                              np.sort(rng.uniform(0, 1, nu - degrees[0] - 1)) ** 3,
                              [1.0] * (degrees[0] + 1)])
    knots_v = random_knots(rng, degrees[1], nv, -2.0, 5.0)
    surface = NurbsSurface(*degrees, knots_u, knots_v, rng.normal(size=(nu, nv, 3)),
                           rng.uniform(0.3, 3.0, (nu, nv)))
    oracle = geomdl_surface(surface)
    uv = np.column_stack([rng.uniform(0, 1, 150), rng.uniform(-2, 5, 150)])
    on_knots = knots_u[degrees[0]:nu + 1]
    uv[: on_knots.size, 0] = on_knots  # on every knot in u
    _assert_surface_matches(surface, oracle, uv, 3, tolerance=1e-8)
    plain = dataclasses.replace(surface, weights=None)
    _assert_surface_matches(plain, geomdl_surface(dataclasses.replace(
        surface, weights=np.ones((nu, nv)))), uv, 3, tolerance=1e-8)


def test_derivatives_do_not_depend_on_where_the_surface_is():
    """Tiny spans (2 cm) far from the origin (10 km): the pieces are built from control
    points relative to each span's own window, so translating the surface changes the
    point by the translation and no derivative by more than rounding of local
    coordinates (without that, 1e4 m coordinates over h^2 = 4e-4 m^2 spans lose ~1e-8)."""
    rng = np.random.default_rng(208)
    n = 60
    knots = np.concatenate([[0.0] * 4, np.linspace(0, 1.16, n - 2)[1:-1], [1.16] * 4])
    grid = np.linspace(0, 1.16, n)
    x, y = np.meshgrid(grid, grid, indexing="ij")
    net = np.stack([x, y, 0.05 * np.sin(7 * x) * np.cos(5 * y)], axis=-1)
    near = NurbsSurface(3, 3, knots, knots, net)
    shift = np.array([1.0e4, -2.0e4, 3.0e3])
    far = NurbsSurface(3, 3, knots, knots, net + shift)
    uv = rng.uniform(0, 1.16, (500, 2))
    a, b = near.derivatives(uv, 2), far.derivatives(uv, 2)
    np.testing.assert_allclose(b[:, 0, 0] - shift, a[:, 0, 0], atol=1e-11)
    for i, j in ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2)):
        scale = np.max(np.abs(a[:, i, j]))
        assert np.max(np.abs(b[:, i, j] - a[:, i, j])) < 1e-12 * max(scale, 1.0) * 1e3, (i, j)
    # and the rational path
    w = rng.uniform(0.5, 2.0, (n, n))
    near_w = NurbsSurface(3, 3, knots, knots, net, w)
    far_w = NurbsSurface(3, 3, knots, knots, net + shift, w)
    a, b = near_w.derivatives(uv, 2), far_w.derivatives(uv, 2)
    np.testing.assert_allclose(b[:, 0, 0] - shift, a[:, 0, 0], atol=1e-11)
    for i, j in ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2)):
        scale = np.max(np.abs(a[:, i, j]))
        assert np.max(np.abs(b[:, i, j] - a[:, i, j])) < 1e-9 * max(scale, 1.0), (i, j)


def test_large_inputs_are_evaluated_in_blocks_with_the_same_result():
    """More points than one kernel block: the same values as one point at a time would
    give (each block is independent), in the input order."""
    surface = random_surface(209, 3, 3, 12, 10)
    rng = np.random.default_rng(209)
    uv = rng.uniform(-0.1, 1.1, (20_001, 2))
    whole = surface.derivatives(uv, 2)
    for start in (0, 8191, 8192, 16383, 20_000):
        np.testing.assert_array_equal(whole[start], surface.derivatives(uv[start], 2)[0])
    np.testing.assert_array_equal(surface.evaluate(uv), whole[:, 0, 0])
    curve = random_curve(209)
    t = rng.uniform(0, 1, 20_001)
    whole = curve.derivatives(t, 2)
    for start in (0, 8192, 20_000):
        np.testing.assert_array_equal(whole[start], curve.derivatives(t[start], 2)[0])
    assert surface.evaluate(np.zeros((0, 2))).shape == (0, 3)
    assert curve.derivatives(np.zeros(0), 1).shape == (0, 2, 3)


def test_span_location_is_exact_on_hard_knot_vectors():
    """The look-up-table span location equals the binary search for knots crowded within
    1e-9, far from the origin, and for parameters exactly on and next to every knot."""
    from gridkit.nurbs import _Spans, _spans

    rng = np.random.default_rng(210)
    cases = [(0.0, 1.0, None), (1e6, 3.0, None), (-50.0, 1e-3, None),
             (0.0, 1.0, np.arange(1, 8) / 8), (1.0, 4.0, np.arange(1, 64) / 64)]
    for offset, spread, uniform in cases:
        if uniform is None:
            inner = np.sort(np.concatenate([rng.uniform(0.1, 0.9, 30),
                                            0.5 + 1e-9 * np.arange(3)]))
        else:  # equal spans the bin computation separates exactly: no corrections
            inner = uniform
        knots = offset + spread * np.concatenate([[0.0] * 4, inner, [1.0] * 4])
        count = knots.size - 4
        spans = _Spans(knots)
        assert (spans.corrections == 0) == (uniform is not None)
        breaks = np.unique(knots)
        t = np.concatenate([breaks, np.nextafter(breaks, -np.inf), np.nextafter(breaks, np.inf),
                            rng.uniform(breaks[0], breaks[-1], 2000)])
        t = np.clip(t, breaks[0], breaks[-1])
        index, local = spans.locate(t)
        expected = _spans(knots, 3, count, t)
        # span indices of the unique breaks: the knot span index minus the leading knots
        np.testing.assert_array_equal(breaks[index], knots[expected])
        assert np.all((local >= -1e-12) & (local <= 1 + 1e-12))


# ----------------------------------------------------------------------------------------
# closest points: bad seeds, poles, seams, kinks, verify
# ----------------------------------------------------------------------------------------
def test_warm_start_from_a_bad_seed_converges_to_the_true_closest_point():
    """uv0 a quarter of the domain off: the safeguarded Newton still reaches the foot point
    (on a gently curved roof the only local minimum), exact to rounding."""
    rng = np.random.default_rng(211)
    nu, nv = 9, 8
    grid = np.stack(np.meshgrid(np.linspace(0, 30, nu), np.linspace(0, 20, nv),
                                indexing="ij"), axis=-1)
    net = np.concatenate([grid, 2.0 * np.sin(grid[..., :1] / 9.0)], axis=2)
    surface = NurbsSurface(3, 3, random_knots(rng, 3, nu), random_knots(rng, 3, nv), net)
    uv = rng.uniform(0.1, 0.9, (400, 2))
    d = surface.derivatives(uv, 1)
    normal = np.cross(d[:, 1, 0], d[:, 0, 1])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offset = rng.uniform(-1.0, 1.0, 400)
    query = d[:, 0, 0] + offset[:, None] * normal
    bad = np.clip(uv + rng.choice([-0.25, 0.25], size=uv.shape), 0, 1)
    found, points, distance = surface.closest_points(query, bad)
    np.testing.assert_allclose(distance, np.abs(offset), atol=1e-10)
    np.testing.assert_allclose(found, uv, atol=1e-9)


def test_sphere_closest_points_near_the_poles_and_across_the_seam():
    """Points within 1e-3 rad of the axis (closest points next to the collapsed sides,
    where the azimuth is a degenerate parameter) and at azimuths next to the v seam: cold,
    warm from a seed across the seam, and project_step, all to 1e-9 m."""
    sphere = NurbsSurface.sphere(CENTER, RADIUS)
    rng = np.random.default_rng(212)
    direction = rng.normal(size=(1200, 3))
    direction[:600, :2] *= 1e-3
    azimuth = rng.uniform(-0.02, 0.02, 600)  # both sides of the seam at azimuth 0
    polar = rng.uniform(0.2, 2.9, 600)
    direction[600:] = np.column_stack([np.sin(polar) * np.cos(azimuth),
                                       np.sin(polar) * np.sin(azimuth), np.cos(polar)])
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    query = CENTER + direction * (RADIUS * rng.uniform(0.1, 2.5, 1200))[:, None]
    exact = np.abs(np.linalg.norm(query - CENTER, axis=1) - RADIUS)
    uv, _, distance = sphere.closest_points(query)
    assert np.max(np.abs(distance - exact)) < 1e-9
    assert np.all((uv >= 0) & (uv <= 1))
    across = uv.copy()
    across[600:, 1] = np.where(azimuth > 0, 0.999, 0.001)  # seeded on the other side
    _, _, warm = sphere.closest_points(query, across)
    assert np.max(np.abs(warm - exact)) < 1e-9
    x = across
    for _ in range(8):
        nxt = sphere.project_step(query, x)
        before = np.linalg.norm(sphere.evaluate(x) - query, axis=1)
        after = np.linalg.norm(sphere.evaluate(nxt) - query, axis=1)
        assert np.all(after <= before * (1 + 1e-15) + 1e-300)
        x = nxt
    assert np.max(np.abs(after[600:] - exact[600:])) < 1e-9


def test_verify_rescues_a_warm_start_in_the_wrong_basin():
    """A U-shaped channel: between its walls a point has a local closest point on each
    wall. Warm-started on the far wall, Newton stays there; ``verify`` checks the nearest
    dense sample, finds it on the near wall and keeps the nearer point."""
    profile = np.array([[-2.0, 4.0], [-2.0, -2.0], [2.0, -2.0], [2.0, 4.0]])  # (x, z)
    net = np.stack([np.column_stack([profile[:, 0], np.full(4, y), profile[:, 1]])
                    for y in (0.0, 5.0)], axis=1)
    channel = NurbsSurface(2, 1, [0, 0, 0, 0.5, 1, 1, 1], [0, 0, 1, 1], net)
    query = np.array([[0.9, 2.5, 2.0], [1.2, 1.0, 1.5]])  # nearer the x = +2 wall
    far_wall = np.array([[0.1, 0.5], [0.1, 0.2]])  # u = 0.1 is on the x = -2 wall
    cold_uv, _, cold = channel.closest_points(query)
    assert np.all(cold_uv[:, 0] > 0.5)  # the near wall
    _, _, stuck = channel.closest_points(query, far_wall)
    assert np.all(stuck > cold + 1.0)  # a local minimum on the far wall
    uv, _, distance = channel.closest_points(query, far_wall, verify=True)
    np.testing.assert_allclose(distance, cold, atol=1e-12)
    np.testing.assert_allclose(uv, cold_uv, atol=1e-10)


def test_curve_closest_points_at_polyline_corners():
    """A polyline's corners are kinks: Newton runs piece by piece and hops across a corner;
    points near a corner, inside and outside the angle, match a dense brute force, cold and
    warm-started from the wrong side of the corner."""
    from scipy.spatial import cKDTree

    zigzag = NurbsCurve.polyline([[0, 0], [4, 0], [4, 3], [7, 7], [2, 6]])
    rng = np.random.default_rng(213)
    corners = zigzag.control_points[1:-1]
    query = np.repeat(corners, 200, axis=0) + rng.normal(scale=0.4, size=(600, 2))
    t_dense = np.linspace(*zigzag.domain, 400_001)
    brute, index = cKDTree(zigzag.evaluate(t_dense)).query(query)
    t, points, distance = zigzag.closest_points(query)
    assert np.all(distance <= brute + 1e-12)
    assert np.all(distance >= brute - 2e-4)  # the brute force's own sampling error
    np.testing.assert_allclose(np.linalg.norm(points - query, axis=1), distance, atol=1e-15)
    # warm from the other side of each corner
    knots = np.unique(zigzag.knots)[1:-1]
    wrong = np.where(t_dense[index] < np.repeat(knots, 200), np.repeat(knots, 200) + 0.3,
                     np.repeat(knots, 200) - 0.3)
    _, _, warm = zigzag.closest_points(query, wrong)
    # a warm start may stop in the local minimum of its own side, never nearer than the
    # closest point; where the corner itself is the closest point it gets there
    assert np.all(warm >= brute - 2e-4)
    at_corner = np.min(np.abs(t_dense[index][:, None] - knots[None, :]), axis=1) < 1e-4
    assert at_corner.sum() > 50
    np.testing.assert_allclose(warm[at_corner], brute[at_corner], atol=2e-4)


def test_closest_points_on_a_trimming_loop_in_space():
    """closest_points_on_surface_curve on a closed polyline loop (corners, a seam at a
    corner) and on a rational circle (a smooth seam) of a free-form roof, against a dense
    brute-force sampling of S(C(t)); cold, warm, warm from half a loop away with verify;
    parameters of the closed loops wrap into the domain."""
    from scipy.spatial import cKDTree

    from gridkit.nurbs import closest_points_on_surface_curve

    rng = np.random.default_rng(214)
    surface = NurbsSurface(3, 3, random_knots(rng, 3, 7), random_knots(rng, 3, 7),
                           np.concatenate([np.stack(np.meshgrid(np.linspace(0, 12, 7),
                                                                np.linspace(0, 12, 7),
                                                                indexing="ij"), axis=-1),
                                           rng.uniform(0, 3, (7, 7, 1))], axis=2))
    loops = [NurbsCurve.polyline([[0.1, 0.1], [0.9, 0.15], [0.8, 0.9], [0.2, 0.8]],
                                 closed=True),
             NurbsCurve.circle((0.5, 0.5), 0.3)]
    for loop in loops:
        assert loop.is_closed()
        t0, t1 = loop.domain
        t_true = rng.uniform(t0, t1, 800)
        t_true[:40] = rng.uniform(t0, t0 + 1e-3 * (t1 - t0), 40)  # next to the seam
        query = surface.evaluate(loop.evaluate(t_true)) + rng.normal(scale=0.4,
                                                                     size=(800, 3))
        dense_t = np.linspace(t0, t1, 300_001)
        dense = surface.evaluate(loop.evaluate(dense_t))
        brute, _ = cKDTree(dense).query(query)
        spacing = np.max(np.linalg.norm(np.diff(dense, axis=0), axis=1))
        t, points, distance = closest_points_on_surface_curve(surface, loop, query)
        assert np.all(distance <= brute + 1e-12)
        assert np.all(distance >= brute - spacing)
        assert np.all((t >= t0) & (t < t1))
        np.testing.assert_allclose(points, surface.evaluate(loop.evaluate(t)), atol=1e-12)
        far = t0 + np.mod(t_true + 0.5 * (t1 - t0) - t0, t1 - t0)
        _, _, verified = closest_points_on_surface_curve(surface, loop, query, far,
                                                         verify=True)
        np.testing.assert_allclose(verified, distance, atol=1e-12)
        _, _, warm = closest_points_on_surface_curve(surface, loop, query, t_true)
        assert np.all(warm >= distance - 1e-12)
        assert np.mean(warm <= distance + 1e-12) > 0.9
    # an open curve is clamped at its ends
    segment = NurbsCurve.polyline([[0.2, 0.5], [0.8, 0.5]])
    beyond = surface.evaluate([[0.95, 0.5]]) + [0.0, 0.0, 1.0]
    t, points, _ = closest_points_on_surface_curve(surface, segment, beyond)
    assert t[0] == segment.domain[1]
    np.testing.assert_allclose(points, surface.evaluate([[0.8, 0.5]]), atol=1e-12)
    with pytest.raises(NurbsError, match="curve must be a 2D NurbsCurve"):
        closest_points_on_surface_curve(surface, NurbsCurve.polyline([[0, 0, 0], [1, 1, 1]]),
                                        beyond)
    with pytest.raises(NurbsError, match="surface must be a NurbsSurface"):
        closest_points_on_surface_curve("s", segment, beyond)
    with pytest.raises(ShapeError, match=r"t0 must have shape \(1,\)"):
        closest_points_on_surface_curve(surface, segment, beyond, t0=[0.1, 0.2])
    with pytest.raises(ShapeError):
        closest_points_on_surface_curve(surface, segment, [[0.0, 1.0]])


def test_closest_points_on_surface_curve_example_runs():
    """The docstring example is runnable and right."""
    import doctest

    import gridkit.nurbs

    failures, tried = doctest.testmod(gridkit.nurbs, optionflags=doctest.ELLIPSIS)
    assert tried >= 5 and failures == 0


# --------------------------------------------------------------------------------------
# least-squares B-spline (the guides' smoothing fit)
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("samples", "spans"), [(50, 5), (300, 10), (3000, 100), (2000, 200)])
def test_lsq_spline_matches_scipy(samples, spans):
    from scipy.interpolate import make_lsq_spline

    from gridkit.nurbs import _lsq_spline

    rng = np.random.default_rng(samples)
    x = np.sort(rng.uniform(0.0, 50.0, samples))
    x[0], x[-1] = 0.0, 50.0
    y = np.column_stack([np.sin(x / 7) * 5 + x, np.cos(x / 5) * 3])
    knots = np.concatenate([[0.0] * 4, np.linspace(0.0, 50.0, spans + 1)[1:-1], [50.0] * 4])
    ours = _lsq_spline(x, y, knots, 3)
    np.testing.assert_allclose(ours, make_lsq_spline(x, y, knots, 3).c, rtol=0, atol=1e-11)
    # the fit reproduces a spline of its own space exactly
    curve = NurbsCurve(3, knots, ours)
    np.testing.assert_allclose(_lsq_spline(x, curve.evaluate(x), knots, 3), ours, atol=1e-10)


def test_lsq_spline_refuses_undetermined_control_points():
    from gridkit.nurbs import _lsq_spline

    x = np.linspace(0.0, 1.0, 10)  # 10 samples cannot fix 32 control points
    knots = np.concatenate([[0.0] * 4, np.linspace(0.0, 1.0, 30)[1:-1], [1.0] * 4])
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        _lsq_spline(x, np.column_stack([x, x]), knots, 3)


# ------------------------------------------------------------------ clamping, Bezier (issue 13)
@pytest.mark.parametrize("seed", range(6))
def test_clamp_knots_keeps_the_curve_on_its_domain(seed):
    """An unclamped (uniform or random) knot vector, clamped by knot insertion: the same curve
    on [t_p, t_n], checked against scipy's BSpline on the unclamped original (rational curves
    in homogeneous coordinates)."""
    from scipy.interpolate import BSpline

    from gridkit.nurbs import clamp_knots

    rng = np.random.default_rng(seed)
    degree = int(rng.integers(1, 5))
    count = degree + int(rng.integers(1, 7))
    knots = (np.arange(count + degree + 1, dtype=float) if seed % 2 == 0
             else np.sort(rng.uniform(-3, 5, count + degree + 1)))
    control = rng.uniform(-2, 2, (count, 3))
    weights = rng.uniform(0.5, 2.0, count) if seed % 3 == 0 else None
    new_knots, new_control, new_weights = clamp_knots(degree, knots, control, weights)
    lo, hi = knots[degree], knots[count]
    assert new_knots[0] == lo and new_knots[-1] == hi
    assert np.all(new_knots[: degree + 1] == lo) and np.all(new_knots[-degree - 1:] == hi)
    curve = NurbsCurve(degree, new_knots, new_control, new_weights)
    t = np.linspace(lo, hi, 101)
    if weights is None:
        expected = BSpline(knots, control, degree)(t)
    else:
        homogeneous = BSpline(knots, np.column_stack([control * weights[:, None], weights]),
                              degree)(t)
        expected = homogeneous[:, :3] / homogeneous[:, 3:]
    np.testing.assert_allclose(curve.evaluate(t), expected, atol=1e-11)
    # clamping a clamped vector changes nothing
    again = clamp_knots(degree, new_knots, new_control, new_weights)
    np.testing.assert_array_equal(again[0], new_knots)
    np.testing.assert_allclose(again[1], new_control, atol=1e-15)


def test_clamp_knots_refuses_bad_knot_vectors():
    from gridkit.nurbs import clamp_knots

    with pytest.raises(KnotVectorError, match="must have 6 values"):
        clamp_knots(2, [0, 1, 2, 3, 4], [[0, 0], [1, 1], [2, 0]])
    with pytest.raises(KnotVectorError, match="non-decreasing"):
        clamp_knots(2, [0, 1, 3, 2, 4, 5], [[0, 0], [1, 1], [2, 0]])
    with pytest.raises(KnotVectorError, match="domain"):
        clamp_knots(2, [0, 0, 1, 1, 1, 1], [[0, 0], [1, 1], [2, 0]])


def test_bezier_knots_give_the_bernstein_patch():
    from gridkit.nurbs import bezier_knots

    rng = np.random.default_rng(2)
    pu, pv = 3, 2
    net = rng.uniform(-1, 1, (pu + 1, pv + 1, 3))
    surface = NurbsSurface(pu, pv, bezier_knots(pu), bezier_knots(pv), net)
    uv = rng.uniform(0, 1, (50, 2))

    def bernstein(p, t):
        return np.stack([math.comb(p, i) * t**i * (1 - t) ** (p - i) for i in range(p + 1)], 1)

    expected = np.einsum("ki,kj,ijc->kc", bernstein(pu, uv[:, 0]), bernstein(pv, uv[:, 1]), net)
    np.testing.assert_allclose(surface.evaluate(uv), expected, atol=1e-13)


def test_closed_directions():
    sphere = NurbsSurface.sphere(radius=2.0)
    assert sphere.closed_directions == (False, True)   # v around z; u runs pole to pole
    half = NurbsSurface(2, 2, [0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1],
                        np.random.default_rng(0).uniform(0, 1, (3, 3, 3)))
    assert half.closed_directions == (False, False)
