"""The British Museum Great Court roof: Williams' function and the built-in NURBS surface.

Check values from shared/reference/british-museum.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from gridkit import cases
from gridkit.cases import (
    BM_A,
    BM_B,
    BM_C,
    BM_D,
    BM_H_CEN,
    BM_H_EDG,
    british_museum_height,
    builtin_surface,
)
from gridkit.errors import CaseError

CHECK_VALUES = [
    ((29.435, 0.0), 22.6638),
    ((0.0, 34.135), 26.1568),
    ((0.0, -36.685), 25.3340),
    ((20.0, 30.0), 26.1545),
    ((-25.0, -40.0), 24.0537),
    ((36.0, 45.0), 20.0652),
]


@pytest.fixture(scope="module")
def bm():
    return builtin_surface("british_museum")


def _roof_sample(rng: np.random.Generator) -> np.ndarray:
    """A dense sample of the roof region, heavy near the circle, the edges and the corners."""
    n = 60_000
    pts = [np.column_stack([rng.uniform(-BM_B, BM_B, n), rng.uniform(-BM_D, BM_C, n)])]
    th = rng.uniform(0, 2 * np.pi, 20_000)
    r = BM_A + rng.uniform(0, 0.6, 20_000)
    pts.append(np.column_stack([r * np.cos(th), r * np.sin(th)]))
    th = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    pts.append(np.column_stack([BM_A * np.cos(th), BM_A * np.sin(th)]))
    m = 5_000
    pts.append(np.column_stack([BM_B - rng.uniform(0, 0.4, m), rng.uniform(-BM_D, BM_C, m)]))
    pts.append(np.column_stack([-BM_B + rng.uniform(0, 0.4, m), rng.uniform(-BM_D, BM_C, m)]))
    pts.append(np.column_stack([rng.uniform(-BM_B, BM_B, m), BM_C - rng.uniform(0, 0.4, m)]))
    pts.append(np.column_stack([rng.uniform(-BM_B, BM_B, m), -BM_D + rng.uniform(0, 0.4, m)]))
    for sx in (-1, 1):
        for cy in (BM_C, -BM_D):
            d = rng.uniform(0, 1.5, (m, 2))
            pts.append(np.column_stack([sx * (BM_B - d[:, 0]), cy - np.sign(cy) * d[:, 1]]))
    # the rectangle itself and its corners
    s = np.linspace(0, 1, 200)
    pts.append(np.column_stack([np.full_like(s, BM_B), -BM_D + s * (BM_C + BM_D)]))
    pts.append(np.column_stack([-BM_B + 2 * BM_B * s, np.full_like(s, BM_C)]))
    pts.append(np.array([[BM_B, BM_C], [-BM_B, BM_C], [BM_B, -BM_D], [-BM_B, -BM_D]]))
    xy = np.vstack(pts)
    return xy[np.hypot(xy[:, 0], xy[:, 1]) >= BM_A]


@pytest.mark.parametrize(("xy", "z"), CHECK_VALUES)
def test_check_values_of_williams_function(xy, z):
    assert british_museum_height(*xy) == pytest.approx(z, abs=1e-4)


def test_components_at_20_30():
    # z1 20.3787, z2 2.9957, z3 2.7801 sum to 26.1545; a wrong term would move the total
    assert float(british_museum_height(20.0, 30.0)) == pytest.approx(
        20.3787 + 2.9957 + 2.7801, abs=2e-4)


def test_exact_limits_on_the_boundaries():
    th = np.linspace(0, 2 * np.pi, 97)
    z_circle = british_museum_height(BM_A * np.cos(th), BM_A * np.sin(th))
    np.testing.assert_allclose(z_circle, BM_H_CEN, atol=1e-12)
    s = np.linspace(0, 1, 51)
    edges_x = np.r_[np.full_like(s, BM_B), np.full_like(s, -BM_B), -BM_B + 2 * BM_B * s,
                    -BM_B + 2 * BM_B * s]
    edges_y = np.r_[-BM_D + s * (BM_C + BM_D), -BM_D + s * (BM_C + BM_D), np.full_like(s, BM_C),
                    np.full_like(s, -BM_D)]
    z_rect = british_museum_height(edges_x, edges_y)
    assert np.all(z_rect == BM_H_EDG)  # corners included (0/0 in the formula)
    # continuity: approaching the boundaries gives the limits
    assert british_museum_height(BM_B - 1e-7, 3.0) == pytest.approx(BM_H_EDG, abs=1e-5)
    assert british_museum_height(0.0, BM_A + 1e-7) == pytest.approx(BM_H_CEN, abs=1e-5)


def test_outside_the_roof_region_is_nan_and_shapes_broadcast():
    z = british_museum_height([0.0, 5.0, 40.0, 0.0], [0.0, 5.0, 0.0, -60.0])
    assert np.all(np.isnan(z))
    grid = british_museum_height(np.array([[25.0], [30.0]]), np.array([0.0, 10.0, 20.0]))
    assert grid.shape == (2, 3)
    assert np.all(np.isfinite(grid))


def test_bad_input_raises_case_error():
    with pytest.raises(CaseError, match="finite"):
        british_museum_height(np.nan, 30.0)
    with pytest.raises(CaseError):
        british_museum_height([1.0, 2.0], [1.0, 2.0, 3.0])


def test_maximum_over_the_region():
    x, y = np.meshgrid(np.linspace(-BM_B, BM_B, 733), np.linspace(-BM_D, BM_C, 972),
                       indexing="ij")
    z = british_museum_height(x, y)
    i = np.nanargmax(z)
    assert z.flat[i] == pytest.approx(26.29, abs=0.01)
    assert abs(x.flat[i]) == pytest.approx(14.56, abs=0.3)
    assert y.flat[i] == pytest.approx(31.88, abs=0.3)


def test_surface_domain_is_the_court_in_williams_coordinates(bm):
    (u0, u1), (v0, v1) = bm.surface.domain
    assert (u0, u1, v0, v1) == (-BM_B, BM_B, -BM_D, BM_C)
    rng = np.random.default_rng(7)
    uv = np.column_stack([rng.uniform(u0, u1, 2000), rng.uniform(v0, v1, 2000)])
    xyz = bm.surface.evaluate(uv)
    np.testing.assert_allclose(xyz[:, :2], uv, atol=1e-9)  # u = x, v = y exactly


def test_surface_within_5mm_of_williams_function(bm):
    xy = _roof_sample(np.random.default_rng(2026))
    z_fit = bm.surface.evaluate(xy)[:, 2]
    err = np.abs(z_fit - british_museum_height(xy[:, 0], xy[:, 1]))
    assert err.max() < 0.005, f"max deviation {err.max() * 1000:.2f} mm"
    # in fact about 1 mm; a coarser knot vector would fail this
    assert err.max() < 0.002


@pytest.mark.parametrize(("xy", "z"), CHECK_VALUES)
def test_surface_matches_check_values(bm, xy, z):
    assert bm.surface.evaluate(np.array([xy]))[0, 2] == pytest.approx(z, abs=0.005)


def test_surface_on_boundaries(bm):
    th = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    circle = bm.surface.evaluate(np.column_stack([BM_A * np.cos(th), BM_A * np.sin(th)]))
    np.testing.assert_allclose(circle[:, 2], BM_H_CEN, atol=0.005)
    rect = bm.loop_xyz(0)
    np.testing.assert_allclose(rect[:, 2], BM_H_EDG, atol=0.005)


def test_trimming_loops_are_court_and_reading_room(bm):
    assert len(bm.holes) == 1
    hole = bm.loop_uv(1)
    np.testing.assert_allclose(np.hypot(hole[:, 0], hole[:, 1]), BM_A, atol=1e-9)
    outer = bm.loop_uv(0)
    assert outer[:, 0].min() == pytest.approx(-BM_B) and outer[:, 0].max() == pytest.approx(BM_B)
    assert outer[:, 1].min() == pytest.approx(-BM_D) and outer[:, 1].max() == pytest.approx(BM_C)
    inside = bm.contains(np.array([[0.0, 0.0], [10.0, 15.0], [30.0, 0.0], [0.0, 40.0],
                                   [40.0, 0.0], [0.0, -52.0]]))
    assert inside.tolist() == [False, False, True, True, False, False]


def test_plan_and_surface_area(bm):
    plan = 2 * BM_B * (BM_C + BM_D) - np.pi * BM_A**2
    assert plan == pytest.approx(5561.7, abs=0.05)
    assert bm.polygon().area == pytest.approx(5561.7, rel=1e-3)
    assert bm.area() == pytest.approx(6072.0, rel=0.005)


def test_extension_inside_the_disc_is_smooth():
    # value and radial slope (and curvature) continuous across r = a
    th = np.linspace(0, 2 * np.pi, 37)
    h = 1e-3

    def z(r):
        x, y = r * np.cos(th), r * np.sin(th)
        return cases.builtins._british_museum_complete_height(x, y)

    inner_slope = (z(BM_A) - z(BM_A - h)) / h
    outer_slope = (z(BM_A + h) - z(BM_A)) / h
    np.testing.assert_allclose(inner_slope, outer_slope, atol=0.01)
    inner_curv = (z(BM_A) - 2 * z(BM_A - h) + z(BM_A - 2 * h)) / h**2
    outer_curv = (z(BM_A + 2 * h) - 2 * z(BM_A + h) + z(BM_A)) / h**2
    np.testing.assert_allclose(inner_curv, outer_curv, atol=0.1)
    centre = cases.builtins._british_museum_complete_height(np.array([0.0]), np.array([0.0]))
    assert np.isfinite(centre).all()


def test_fit_is_deterministic(bm):
    again = cases.builtins._build_british_museum()
    np.testing.assert_array_equal(again.surface.control_points, bm.surface.control_points)
    np.testing.assert_array_equal(again.surface.knots_u, bm.surface.knots_u)


@pytest.mark.parametrize(("spacing", "edge"), [(1.0, 0.02), (2.0, 2.0), (1.0, 1.5)])
def test_graded_breakpoints(spacing, edge):
    t = cases.builtins._graded_breakpoints(-BM_B, BM_B, spacing, edge, 1.4)
    assert t[0] == -BM_B and t[-1] == BM_B
    steps = np.diff(t)
    assert np.all(steps > 0)
    assert steps.max() <= spacing + 1e-9
    if edge < spacing:
        assert steps[0] == pytest.approx(edge, rel=1e-9)  # graded down to the edge spacing
        assert np.all(steps[1:len(steps) // 2] >= steps[:len(steps) // 2 - 1] - 1e-12)
    else:
        np.testing.assert_allclose(steps, steps[0], rtol=1e-9)  # uniform
    np.testing.assert_allclose(steps, steps[::-1], rtol=1e-9, atol=1e-12)  # symmetric grading
