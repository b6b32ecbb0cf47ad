"""Tests of gridkit.guides: plane geometry, guide validation, advancing families."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from plane_checks import polyline_distance

from gridkit.errors import GuideError
from gridkit.guides import (
    SMOOTHING_LADDER,
    Guide,
    GuideFamily,
    GuideFoldError,
    GuideSmoothingWarning,
    _drop_repeats,
    _polyline_curves,
    advance,
    box_pairs,
    check_guide_smoothing,
    flat_length,
    offset_points,
    segment_crossings,
    self_crossings,
    smooth_flat,
)
from gridkit.nurbs import NurbsCurve


# ----------------------------------------------------------------------------------------
# segment crossings
# ----------------------------------------------------------------------------------------
def test_segment_crossings_simple_cross() -> None:
    a0, a1 = np.array([[0.0, 0.0]]), np.array([[2.0, 2.0]])
    b0, b1 = np.array([[0.0, 2.0]]), np.array([[2.0, 0.0]])
    ia, ib, pts, fa, fb = segment_crossings(a0, a1, b0, b1)
    assert ia.tolist() == [0] and ib.tolist() == [0]
    np.testing.assert_allclose(pts, [[1.0, 1.0]])
    np.testing.assert_allclose(fa, [0.5])
    np.testing.assert_allclose(fb, [0.5])


def test_segment_crossings_disjoint_and_parallel() -> None:
    a0, a1 = np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[1.0, 0.0], [1.0, 0.0]])
    b0, b1 = np.array([[0.0, 1.0], [2.0, -1.0]]), np.array([[1.0, 1.0], [2.0, 1.0]])
    ia, *_ = segment_crossings(a0, a1, b0, b1)
    assert ia.size == 0


def test_chain_through_vertex_counts_once_and_touch_counts_even() -> None:
    # a horizontal line y = 0 against a V whose vertex lies exactly on it
    line0, line1 = np.array([[-5.0, 0.0]]), np.array([[5.0, 0.0]])
    cross_chain = np.array([[-1.0, -1.0], [0.0, 0.0], [1.0, 1.0]])     # passes through
    touch_chain = np.array([[-1.0, 1.0], [0.0, 0.0], [1.0, 1.0]])      # touches from above
    below_chain = np.array([[-1.0, -1.0], [0.0, 0.0], [1.0, -1.0]])    # touches from below
    n = [segment_crossings(line0, line1, c[:-1], c[1:])[0].size
         for c in (cross_chain, touch_chain, below_chain)]
    assert n[0] == 1
    assert n[1] % 2 == 0 and n[2] % 2 == 0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_segment_crossings_match_shapely(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a0, a1 = rng.uniform(0, 10, (40, 2)), rng.uniform(0, 10, (40, 2))
    b0, b1 = rng.uniform(0, 10, (50, 2)), rng.uniform(0, 10, (50, 2))
    ia, ib, pts, _, _ = segment_crossings(a0, a1, b0, b1)
    la = shapely.linestrings(np.stack([a0, a1], 1))
    lb = shapely.linestrings(np.stack([b0, b1], 1))
    expect = {(i, j) for i in range(40) for j in range(50) if shapely.intersects(la[i], lb[j])}
    assert set(zip(ia.tolist(), ib.tolist(), strict=True)) == expect
    # the points lie on both segments
    d = shapely.distance(shapely.points(pts), lb[ib])
    assert np.all(d < 1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 1e-3, 0.4]), st.booleans())
def test_box_pairs_between_near_pairs_and_box_pairs(seed: int, pad: float, itself: bool
                                                    ) -> None:
    # every pair within pad is found, and no pair whose whole boxes (each grown by pad) are
    # apart; short segments with a few long ones (cut into pieces), and points
    rng = np.random.default_rng(seed)
    a0 = rng.uniform(0, 10, (60, 2))
    a1 = a0 + rng.normal(0, 0.5, (60, 2)) * np.where(rng.uniform(size=(60, 1)) < 0.2, 12, 1)
    a1[:5] = a0[:5]
    b0, b1 = (a0, a1) if itself else (rng.uniform(0, 10, (45, 2)), rng.uniform(0, 10, (45, 2)))
    ia, ib = box_pairs(a0, a1, b0, b1, pad=pad)
    found = set(zip(ia.tolist(), ib.tolist(), strict=True))
    assert len(found) == ia.size and np.all(np.diff(ia * b0.shape[0] + ib) > 0)  # sorted, once
    la = shapely.linestrings(np.stack([a0, a1], 1))
    lb = shapely.linestrings(np.stack([b0, b1], 1))
    dist = shapely.distance(la[:, None], lb[None, :])
    near = {(i, j) for i, j in zip(*np.nonzero(dist <= pad), strict=True)}
    assert near <= found
    lo_a, hi_a = np.minimum(a0, a1) - pad, np.maximum(a0, a1) + pad
    lo_b, hi_b = np.minimum(b0, b1) - pad, np.maximum(b0, b1) + pad
    slack = 1e-6
    apart = np.any((lo_a[:, None] > hi_b[None] + slack) | (lo_b[None] > hi_a[:, None] + slack),
                   axis=2)
    assert not any(apart[i, j] for i, j in found)
    if itself:
        assert found == {(j, i) for i, j in found}


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 1e-3, 0.4]))
def test_box_pairs_of_one_set_searched_in_half_are_those_of_two_copies(seed: int, pad: float
                                                                       ) -> None:
    # one set with itself is searched in half (each piece taking only the entries after its
    # own); two equal copies are searched in full: the same pairs, and self_crossings the
    # crossings of segment_crossings of the copies with i < j. Short segments, a few long
    # ones (cut into pieces), points, and ends on a lattice (boxes sharing cells and walls)
    rng = np.random.default_rng(seed)
    a0 = np.round(rng.uniform(0, 10, (80, 2)), int(seed % 3))
    a1 = a0 + rng.normal(0, 0.5, (80, 2)) * np.where(rng.uniform(size=(80, 1)) < 0.2, 12, 1)
    a1[:5] = a0[:5]
    c0, c1 = a0.copy(), a1.copy()
    half = box_pairs(a0, a1, a0, a1, pad=pad)
    full = box_pairs(a0, a1, c0, c1, pad=pad)
    assert half[0].tolist() == full[0].tolist() and half[1].tolist() == full[1].tolist()
    ia, ib, points, fa, fb = self_crossings(a0, a1)
    ja, jb, q, ga, gb = segment_crossings(a0, a1, c0, c1)
    upper = ja < jb
    assert ia.tolist() == ja[upper].tolist() and ib.tolist() == jb[upper].tolist()
    assert np.array_equal(points, q[upper]) and np.array_equal(fa, ga[upper])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_polylines_made_together_are_those_made_one_by_one(seed: int) -> None:
    # a family's polylines (_polyline_curves: the steps within tol dropped, each line's last
    # point kept) are the curves NurbsCurve.polyline makes of each line alone, bit for bit
    rng = np.random.default_rng(seed)
    lines = np.cumsum(rng.normal(0, 1, (int(rng.integers(1, 6)), int(rng.integers(8, 40)), 2)),
                      axis=1)
    lines[:, 2:4] = lines[:, 1:2]                        # repeated points
    lines[0, -2:] = lines[0, -3] + 1e-15                 # a last step within tol
    tol = 1e-12
    together = _polyline_curves(lines, tol)
    for line, curve in zip(lines, together, strict=True):
        alone = NurbsCurve.polyline(_drop_repeats(line, tol))
        assert curve == alone and curve.knots.tobytes() == alone.knots.tobytes()
        assert np.array_equal(curve.evaluate(np.linspace(*curve.domain, 7)),
                              alone.evaluate(np.linspace(*alone.domain, 7)))
        assert not curve.control_points.flags.writeable and not curve.knots.flags.writeable


# ----------------------------------------------------------------------------------------
# Guide
# ----------------------------------------------------------------------------------------
def test_guide_validation() -> None:
    with pytest.raises(GuideError, match="space"):
        Guide(np.zeros((3, 2)), space="3d")
    with pytest.raises(GuideError, match="shape"):
        Guide(np.zeros((3, 3)), space="uv")
    with pytest.raises(GuideError, match="degenerate"):
        Guide(np.ones((4, 2)), space="uv")
    with pytest.raises(GuideError, match="at least two"):
        Guide(np.ones((1, 2)), space="flat")
    with pytest.raises(GuideError, match="NaN"):
        Guide(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(GuideError, match="2D"):
        Guide(NurbsCurve.polyline(np.array([[0.0, 0, 0], [1, 1, 1]])), space="uv")
    g = Guide([[0.0, 0.0], [1.0, 0.5]], space="flat")
    assert not g.curve.flags.writeable


def test_guide_and_family_value_semantics() -> None:
    a = Guide(np.array([[0.0, 0.0], [1.0, 0.5]]))
    b = Guide([[0.0, 0.0], [1.0, 0.5]])
    c = Guide(np.array([[0.0, 0.0], [1.0, 0.6]]))
    assert a == b and hash(a) == hash(b) and a != c
    assert Guide(a.curve, "flat") != a
    curve = NurbsCurve.polyline(np.array([[0.0, 0.0], [3.0, 1.0]]))
    assert Guide(curve) == Guide(curve)
    f1 = advance(curve, 1.0, (0, 0, 5, 5))
    f2 = advance(curve, 1.0, (0, 0, 5, 5))
    assert f1 == f2 and hash(f1) == hash(f2)
    assert f1 != advance(curve, 1.5, (0, 0, 5, 5))


def test_flat_guide_to_flat_without_flattening() -> None:
    g = Guide(np.array([[0.0, 0.0], [5.0, 1.0], [10.0, 0.0]]), space="flat")
    c = g.to_flat(None)
    np.testing.assert_allclose(c.evaluate(np.array(c.domain)), [[0, 0], [10, 0]], atol=1e-12)


# ----------------------------------------------------------------------------------------
# advancing
# ----------------------------------------------------------------------------------------
def _spacing(family: GuideFamily, region: tuple[float, float, float, float]) -> np.ndarray:
    """Distances from the vertices (inside region) of each line to the previous line."""
    lines = family.polylines()
    out = []
    box = shapely.box(*region)
    for a, b in zip(lines[:-1], lines[1:], strict=True):
        inside = shapely.contains_xy(box, b[:, 0], b[:, 1])
        if inside.any():
            out.append(shapely.distance(shapely.points(b[inside]), shapely.LineString(a)))
    return np.concatenate(out)


def test_offset_points_is_translation_for_a_straight_line() -> None:
    p = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    t = np.tile([1.0, 0.0], (3, 1))
    out = offset_points(p, t, np.array([-2.0, 3.0]))
    np.testing.assert_allclose(out[0], p + [0.0, -2.0])
    np.testing.assert_allclose(out[1], p + [0.0, 3.0])


def test_advance_straight_guide_covers_region_with_parallel_lines() -> None:
    region = (0.0, 0.0, 30.0, 20.0)
    guide = NurbsCurve.polyline(np.array([[5.0, 5.0], [25.0, 15.0]]))   # shorter than region
    fam = advance(guide, 2.0, region)
    assert 0 in fam.offsets.tolist()
    assert np.all(np.diff(fam.offsets) == 1)
    d = _spacing(fam, region)
    np.testing.assert_allclose(d, 2.0, rtol=1e-9)
    # every line reaches beyond the region at both ends (tangent extensions) ...
    for pts in fam.polylines():
        line = shapely.LineString(pts)
        clipped = shapely.clip_by_rect(line, *region)
        if not clipped.is_empty:
            ends = shapely.points(pts[[0, -1]])
            assert not np.any(shapely.contains(shapely.box(*region), ends))
    # ... and the family covers the region: between two lines a point is within l / 2 of
    # one; beyond the outermost line (the next one would miss the region) within l
    rng = np.random.default_rng(1)
    probe = rng.uniform([0, 0], [30, 20], (2000, 2))
    union = shapely.MultiLineString([p for p in fam.polylines()])
    dist = shapely.distance(shapely.points(probe), union)
    assert np.max(dist) <= 2.0 + 1e-9
    normal = np.array([-1.0, 2.0]) / np.sqrt(5.0)
    across = (probe - [5.0, 5.0]) @ normal
    between = (across > fam.offsets.min() * 2.0) & (across < fam.offsets.max() * 2.0)
    assert np.max(dist[between]) <= 1.0 + 1e-9


def test_advance_arc_keeps_lines_rod_length_apart() -> None:
    # a gentle arc of radius 200 m; offsets up to ~40 m stay far from folding
    ang = np.linspace(-0.2, 0.2, 9)
    pts = np.column_stack([200.0 * np.sin(ang) + 20.0, 200.0 * (1 - np.cos(ang)) + 5.0])
    guide = NurbsCurve.interpolate(pts, degree=3)
    region = (0.0, 0.0, 40.0, 30.0)
    fam = advance(guide, 1.5, region)
    d = _spacing(fam, region)
    np.testing.assert_allclose(d, 1.5, rtol=1e-2)


def test_advance_detects_fold_and_names_the_line() -> None:
    # a tight arc (radius 5 m) inside a 40 m region: offsets on the concave side fold
    guide = NurbsCurve.interpolate(np.array([[15.0, 20.0], [20.0, 25.0], [25.0, 20.0]]))
    with pytest.raises(GuideError, match=r"offset [+-]\d+ .*folds on itself near flat"):
        advance(guide, 2.0, (0.0, 0.0, 40.0, 40.0))


def test_advance_reports_folds_only_near_the_domain() -> None:
    guide = NurbsCurve.interpolate(np.array([[15.0, 20.0], [20.0, 25.0], [25.0, 20.0]]))
    region = (0.0, 0.0, 40.0, 40.0)
    with pytest.raises(GuideError, match="folds on itself"):
        advance(guide, 2.0, region, domain=shapely.box(*region))
    # the folded (reversed) parts lie under the arc, around (20, 20) and beyond; a domain that
    # keeps 2 m clear of them (here a strip along the top) accepts the family
    fam = advance(guide, 2.0, region, domain=shapely.box(0.0, 38.0, 40.0, 40.0))
    assert len(fam.lines) > 10


def test_advance_detects_self_crossing_guide() -> None:
    loop = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]])
    guide = NurbsCurve.polyline(loop)
    with pytest.raises(GuideError):
        advance(guide, 20.0, (0.0, 0.0, 10.0, 10.0))


def test_advance_validation() -> None:
    guide = NurbsCurve.polyline(np.array([[0.0, 0.0], [1.0, 1.0]]))
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(GuideError, match="rod_length"):
            advance(guide, bad, (0, 0, 1, 1))
    with pytest.raises(GuideError, match="region"):
        advance(guide, 1.0, (0, 0, -1, 1))
    with pytest.raises(GuideError, match="larger rod length"):
        advance(guide, 1e-6, (0, 0, 100, 100))
    with pytest.raises(GuideError, match="2D NurbsCurve"):
        advance(np.zeros((2, 2)), 1.0, (0, 0, 1, 1))


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, np.pi), st.floats(0.5, 4.0), st.floats(-10.0, 10.0))
def test_advance_spacing_any_direction(theta: float, rod: float, shift: float) -> None:
    region = (-20.0, -15.0, 20.0, 15.0)
    d = np.array([np.cos(theta), np.sin(theta)])
    c = np.array([shift, 0.3 * shift])
    guide = NurbsCurve.polyline(np.array([c - 3 * d, c + 3 * d]))
    fam = advance(guide, rod, region)
    np.testing.assert_allclose(_spacing(fam, region), rod, rtol=1e-9)
    # coverage: exactly the lines that meet the region, i.e. offsets within its extent
    normal = np.array([-d[1], d[0]])
    corners = np.array([[region[0], region[1]], [region[2], region[1]],
                        [region[0], region[3]], [region[2], region[3]]])
    reach = (corners - c) @ normal
    lo, hi = fam.offsets.min() * rod, fam.offsets.max() * rod
    assert reach.min() - 1e-9 <= lo < reach.min() + rod
    assert reach.max() - rod < hi <= reach.max() + 1e-9


# ----------------------------------------------------------------------------------------
# guide smoothing
# ----------------------------------------------------------------------------------------
def _bumped_line(amplitude: float, width: float) -> NurbsCurve:
    """y = a exp(-((x - 50) / w)^2) on 0 <= x <= 100: straight but for a local bump whose
    radius of curvature at the top is w^2 / (2 a)."""
    x = np.linspace(0.0, 100.0, 201)
    return NurbsCurve.interpolate(np.column_stack([x, amplitude * np.exp(-((x - 50) / width)
                                                                         ** 2)]), degree=3)


_BUMP_REGION = (0.0, -40.0, 100.0, 40.0)


def _hausdorff(a: NurbsCurve, b: NurbsCurve, count: int = 8001) -> float:
    """Largest distance between two curves, both ways, measured on polylines through
    ``count`` samples (chord sagitta below 1e-5 m here: h = 1.25 cm, radii >= 8 m)."""
    pa = a.evaluate(np.linspace(*a.domain, count))
    pb = b.evaluate(np.linspace(*b.domain, count))
    return float(max(polyline_distance(pa, pb).max(), polyline_distance(pb, pa).max()))


def test_smooth_flat_keeps_a_straight_line_and_reports_its_spacing() -> None:
    line = NurbsCurve.polyline(np.array([[0.0, 0.0], [30.0, 40.0]]))     # 50 m
    rec = smooth_flat(line, 12.0)                                         # 5 spans of 10 m
    assert rec.smoothed and rec.knot_spacing == pytest.approx(10.0)
    assert rec.max_deviation < 1e-9
    assert len(rec.curve.knots) == 4 + 4 + 4 and rec.curve.degree == 3
    assert _hausdorff(rec.curve, line) < 1e-9
    assert flat_length(line) == pytest.approx(50.0)
    with pytest.raises(GuideError, match="knot_spacing"):
        smooth_flat(line, 0.0)
    with pytest.raises(GuideError, match="2D NurbsCurve"):
        smooth_flat(np.zeros((2, 2)), 1.0)


def test_smooth_flat_deviation_is_the_distance_to_the_guide() -> None:
    guide = _bumped_line(1.0, 4.0)
    for spacing in (5.0, 12.5, 50.0):
        rec = smooth_flat(guide, spacing)
        measured = _hausdorff(rec.curve, guide)
        # the reported deviation bounds the distance both ways and is not a loose bound
        assert measured <= rec.max_deviation + 1e-5
        assert measured > 0.5 * rec.max_deviation
    # coarser knots smooth more: the bump is followed less closely
    devs = [smooth_flat(guide, h).max_deviation for h in (5.0, 12.5, 50.0)]
    assert devs[0] < devs[1] < devs[2] < 1.0


def test_check_guide_smoothing() -> None:
    assert check_guide_smoothing("auto") == "auto"
    assert check_guide_smoothing(0) == 0.0
    assert check_guide_smoothing(np.float64(2.5)) == 2.5
    for bad in (True, "yes", -1.0, np.nan, np.inf, None, [1.0]):
        with pytest.raises(GuideError, match="guide_smoothing must be"):
            check_guide_smoothing(bad)
    guide = NurbsCurve.polyline(np.array([[0.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(GuideError, match="guide_smoothing must be"):
        advance(guide, 1.0, (0, 0, 1, 1), guide_smoothing="on")


def test_advance_is_strict_by_default_and_fold_errors_are_guide_errors() -> None:
    guide = _bumped_line(0.3, 3.0)         # radius 15 m at the bump, offsets up to 40 m
    with pytest.raises(GuideFoldError, match="folds on itself"):
        advance(guide, 2.0, _BUMP_REGION)
    with pytest.raises(GuideFoldError):
        advance(guide, 2.0, _BUMP_REGION, guide_smoothing=0)
    assert issubclass(GuideFoldError, GuideError)


@pytest.mark.parametrize(("amplitude", "width", "step"), [(0.3, 3.0, 0), (2.0, 6.0, 1),
                                                           (3.0, 8.0, 2)])
def test_advance_auto_takes_the_first_ladder_step_that_does_not_fold(amplitude, width, step):
    guide = _bumped_line(amplitude, width)
    length = flat_length(guide)
    with pytest.warns(GuideSmoothingWarning, match=r"folds on itself.*knots (\d|\.)+ m apart "
                      r"\(within (\d|\.)+ m of the guide as given\)"):
        fam = advance(guide, 2.0, _BUMP_REGION, guide_smoothing="auto")
    want = smooth_flat(guide, SMOOTHING_LADDER[step] * length)
    assert want.knot_spacing == pytest.approx(SMOOTHING_LADDER[step] * length)
    # the family is advanced from exactly that smoothing, and the finer steps do fold
    assert fam == advance(want.curve, 2.0, _BUMP_REGION)
    for finer in SMOOTHING_LADDER[:step]:
        with pytest.raises(GuideFoldError):
            advance(smooth_flat(guide, finer * length).curve, 2.0, _BUMP_REGION)
    np.testing.assert_allclose(_spacing(fam, _BUMP_REGION), 2.0, rtol=1e-2)


def test_advance_auto_leaves_a_guide_that_does_not_fold_alone() -> None:
    guide = _bumped_line(0.3, 3.0)
    small = (0.0, -10.0, 100.0, 10.0)           # offsets below 10 m < the 15 m radius
    with warnings.catch_warnings():
        warnings.simplefilter("error", GuideSmoothingWarning)
        fam = advance(guide, 2.0, small, guide_smoothing="auto")
    assert fam == advance(guide, 2.0, small)


def test_advance_auto_raises_the_original_fold_when_even_the_coarsest_smoothing_folds():
    # a tight arc (radius 5 m): no least-squares cubic of it is straight enough
    guide = NurbsCurve.interpolate(np.array([[15.0, 20.0], [20.0, 25.0], [25.0, 20.0]]))
    with pytest.raises(GuideFoldError, match="folds on itself") as info:
        advance(guide, 2.0, (0.0, 0.0, 40.0, 40.0), guide_smoothing="auto")
    with pytest.raises(GuideFoldError) as strict:
        advance(guide, 2.0, (0.0, 0.0, 40.0, 40.0))
    assert str(info.value) == str(strict.value)


def test_advance_with_a_fixed_knot_spacing_smooths_first() -> None:
    guide = _bumped_line(0.3, 3.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", GuideSmoothingWarning)   # asked for: no warning
        fam = advance(guide, 2.0, _BUMP_REGION, guide_smoothing=20.0)
    assert fam == advance(smooth_flat(guide, 20.0).curve, 2.0, _BUMP_REGION)


def test_design_fold_is_judged_at_the_member_length() -> None:
    """A guide is refused for folding on the surface only when it bends by more than its
    offsets can take over a member (the mean curvature over one rod length): a bend of
    radius 2 m only 0.1 m long (a wiggle of a rational parametrisation) folds no line of a
    grid of 1 m members 11 m across; the same radius over 4 m does."""
    from gridkit.guides import _design_fold

    guide = NurbsCurve.polyline(np.array([[0.0, 0.0], [20.0, 0.0]]))
    region = (0.0, -10.0, 20.0, 10.0)
    domain = shapely.box(*region)
    fraction = np.linspace(0.0, 1.0, 4001)
    along = 20.0 * fraction

    def design(width: float) -> tuple[np.ndarray, np.ndarray]:
        return fraction, np.where(np.abs(along - 10.0) < 0.5 * width, 0.5, 0.02)

    assert _design_fold(guide, design(0.1), 1.0, region, domain) is None
    message = _design_fold(guide, design(4.0), 1.0, region, domain)
    assert message is not None and "radius of curvature on the surface there is 2" in message
    # over a member of 0.1 m the short bend is a fold again (the grid resolves it)
    assert _design_fold(guide, design(0.1), 0.1, region, domain) is not None


@pytest.mark.parametrize("domain", [None, shapely.box(0.0, 0.0, 40.0, 40.0),
                                    shapely.box(0.0, 30.0, 40.0, 40.0),
                                    shapely.box(18.0, 14.0, 23.0, 19.0)])
@pytest.mark.parametrize("scale", [1.0, 0.6, -0.8, 0.05])
def test_first_fold_is_the_first_folding_pair_in_the_domain(domain, scale: float) -> None:
    """_first_fold returns the first (offset, sample) pair, offset by offset, of the whole
    table ``dist * kappa >= 1 - 1e-9`` (offsets kept, the guide itself left out) whose cusp
    point lies within l of the domain: here against that table built whole, for a tight arc
    with its curvature scaled (and flipped), folding in and out of several domains."""
    from gridkit.guides import _first_fold, _offsets

    guide = NurbsCurve.interpolate(np.array([[15.0, 20.0], [20.0, 25.0], [25.0, 20.0]]))
    region = (0.0, 0.0, 40.0, 40.0)
    off = _offsets(guide, 2.0, region, domain)
    kappa = scale * off.fine_kappa
    fold = off.dist[:, None] * kappa[None, :] >= 1.0 - 1e-9
    fold[off.side] = False
    fold[~np.isin(np.arange(off.ks.size), off.keep)] = False
    expected = None
    normal = np.stack([-off.fine_tan[:, 1], off.fine_tan[:, 0]], axis=1)
    for k, j in np.argwhere(fold):
        at = off.fine_pts[j] + off.dist[k] * normal[j]
        if off.near is not None:
            inside = bool(shapely.contains_xy(off.near, at[0], at[1]))
        else:
            inside = bool(np.all((at >= off.grown[:2]) & (at <= off.grown[2:])))
        if inside:
            expected = (int(k), int(j), at)
            break
    found = _first_fold(off, kappa)
    if expected is None:
        assert found is None
    else:
        assert found is not None and found[:2] == expected[:2]
        np.testing.assert_array_equal(found[2], expected[2])
