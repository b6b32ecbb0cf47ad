"""Tests of the paper's particle-spring relaxation (eqs 12-19, Figs 20-22):
``gridkit.relax(..., method="particle_spring")``."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lattice import freeform_surface, lattice_grid, rectangle_trimmed
from scipy.spatial import cKDTree

from gridkit.errors import RelaxError
from gridkit.grid import EDGE_A, EDGE_B, EDGE_BOUNDARY, NODE_BOUNDARY, NODE_INTERIOR, Grid
from gridkit.metrics import delta
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.relaxation import (
    ParticleSpringParams,
    pull_stable_distance,
    spring_schedule,
    stability_limit,
)
from gridkit.relaxation import relax as _relax
from gridkit.trim import TrimmedSurface

PAPER_EXAMPLE = dict(k_curve=1000.0, k_surface=1000.0, k_spring=0.01, damping=30.0, dt=0.01,
                     e1=2.0, e2=2.0)
CASE_STUDY = dict(k_curve=15000.0, k_surface=15000.0, k_spring=64.0, damping=16.0, dt=0.01,
                  e1=2.0, e2=2.0)


@pytest.fixture(scope="module")
def surface() -> NurbsSurface:
    return freeform_surface()


@pytest.fixture(scope="module")
def trimmed(surface: NurbsSurface) -> TrimmedSurface:
    return rectangle_trimmed(surface)


@pytest.fixture(scope="module")
def coarse(surface: NurbsSurface) -> Grid:
    """Figs 20-21 left: a coarse, deliberately distorted grid on a free-form surface."""
    return lattice_grid(surface, 8, jitter=0.35, seed=1)


@pytest.fixture(scope="module")
def relaxed_case(coarse: Grid, trimmed: TrimmedSurface) -> Grid:
    return relax(coarse, trimmed, iterations=1500, **CASE_STUDY)


def relax(grid: Grid, trimmed: TrimmedSurface, params: Any = None, **overrides: Any) -> Grid:
    """Every test here is about the paper's method: gridkit.relax with method="particle_spring"."""
    if params is None:
        return _relax(grid, trimmed, method="particle_spring", **overrides)
    return _relax(grid, trimmed, params, **overrides)


def _boundary_curve_distance(trimmed: TrimmedSurface, xyz: np.ndarray) -> np.ndarray:
    """Distance of points to the 3D outer boundary curve, from a dense independent sample."""
    loop = trimmed.loops[0]
    t0, t1 = loop.domain
    dense = trimmed.surface.evaluate(loop.evaluate(np.linspace(t0, t1, 400_001)))
    return cKDTree(dense).query(xyz)[0]


# ------------------------------------------------------------------ parameters
def test_defaults_are_the_case_study_values() -> None:
    p = ParticleSpringParams()
    assert (p.k_curve, p.k_surface, p.k_spring, p.e1, p.e2, p.damping, p.dt, p.mass) == (
        15000.0, 15000.0, 64.0, 2.0, 2.0, 16.0, 0.01, 1.0)
    assert p.fix_corners and p.project


@pytest.mark.parametrize("bad", [dict(dt=0.0), dict(dt=-1.0), dict(k_spring=-1.0),
                                 dict(e1=0.5), dict(damping=float("nan")), dict(iterations=-3),
                                 dict(iterations=2.5), dict(project="yes"), dict(mass=0.0),
                                 dict(k_spring_initial=-2.0), dict(tolerance=float("inf"))])
def test_bad_parameters_raise(bad: dict) -> None:
    with pytest.raises(RelaxError):
        ParticleSpringParams(**bad)


def test_unknown_override_raises(coarse: Grid, trimmed: TrimmedSurface) -> None:
    with pytest.raises(RelaxError, match="k_sprung"):
        relax(coarse, trimmed, k_sprung=3.0)
    with pytest.raises(RelaxError):
        relax(coarse, trimmed, params={"k_spring": 3.0})
    with pytest.raises(RelaxError):
        relax("not a grid", trimmed)


def test_spring_schedule_starts_high_and_decreases() -> None:
    p = ParticleSpringParams(k_spring=64.0, k_spring_initial=640.0, initial_iterations=10,
                             iterations=40)
    k = spring_schedule(p)
    assert k.shape == (40,)
    assert np.all(k[:10] == 640.0)
    assert np.all(np.diff(k) <= 0)
    assert k[19] == pytest.approx(64.0)
    assert np.all(k[20:] == 64.0)
    assert np.all(spring_schedule(ParticleSpringParams(iterations=5)) == 64.0)


def test_iteration_counts_are_bounded() -> None:
    assert ParticleSpringParams(iterations=10_000_000).iterations == 10_000_000
    for name in ("iterations", "initial_iterations"):
        bound = r"must be an integer in \[0, 10000000\]"
        with pytest.raises(RelaxError, match=rf"ParticleSpringParams.{name} {bound}"):
            ParticleSpringParams(**{name: 10_000_001})
    with pytest.raises(RelaxError, match=r"iterations must be an integer in \[0, 10000001\]"):
        spring_schedule(ParticleSpringParams(), 10**12)
    with pytest.raises(RelaxError, match="got -1"):
        spring_schedule(ParticleSpringParams(), -1)


def test_stability_limit_formula() -> None:
    p = ParticleSpringParams(k_spring=64.0, damping=16.0)
    # valence 4: k_max = 2 * 4 * 64 = 512; dt < 2 c / k_max = 0.0625 and dt < 2 m / c = 0.125
    assert stability_limit(p, 4) == pytest.approx(0.0625)
    assert stability_limit(ParticleSpringParams(k_spring=1.0, damping=40.0), 4) == \
        pytest.approx(0.05)
    # pulls k d^2: stiffness 2 k d, stable while 2 k d dt < 2 c: d < c / (k dt)
    d_surface, d_curve = pull_stable_distance(ParticleSpringParams(k_surface=15000.0,
                                                                   k_curve=1000.0))
    assert d_surface == pytest.approx(16.0 / 150.0)
    assert d_curve == pytest.approx(16.0 / 10.0)


def test_strong_initial_springs_push_nodes_past_the_pull_stability_distance(
        coarse: Grid, trimmed: TrimmedSurface) -> None:
    """k_spring_initial = 256 drives boundary nodes ~0.3 m off their curves, beyond the
    0.107 m where k_curve d^2 stays stable at c = 16, dt = 0.01: with the paper's uncapped
    pulls this diverges (detected, not returned); the default capped pull brings them back."""
    r = relax(coarse, trimmed, iterations=300, k_spring_initial=256.0, initial_iterations=50,
              pull_cap=False)
    assert r.report.diverged
    assert "0.107 m" in r.report.message
    assert np.isfinite(r.xyz).all()
    capped = relax(coarse, trimmed, iterations=300, k_spring_initial=256.0,
                   initial_iterations=50)
    assert not capped.report.diverged
    limit = pull_stable_distance(ParticleSpringParams())[1]
    assert capped.report.history["curve_distance_max"][:60].max() > limit
    assert capped.report.history["curve_distance_max"][-1] < limit
    assert delta(capped) < delta(coarse)
    ok = relax(coarse, trimmed, iterations=300, k_spring_initial=128.0, initial_iterations=50)
    assert not ok.report.diverged
    assert ok.report.history["k_spring"][0] == 128.0 and ok.report.history["k_spring"][-1] == 64.0


# ------------------------------------------------------------------ Figs 20-22
def test_figs_20_22_case_study_values_cut_delta(coarse: Grid, trimmed: TrimmedSurface,
                                                relaxed_case: Grid) -> None:
    """The case-study parameters reach the cut: delta falls to a plateau, >= 70% lower."""
    r = relaxed_case
    assert not r.report.diverged
    d0 = delta(coarse)
    hist = r.report.history["delta"]
    assert hist.shape == (r.report.iterations,)
    assert hist[0] < d0
    cut = 1.0 - delta(r) / d0
    assert cut >= 0.70, f"delta {d0:.4f} -> {delta(r):.4f}: cut {cut:.1%}"
    # plateau: over the last 30% of the run delta moves by less than 0.5% of its start
    tail = hist[int(0.7 * hist.size):]
    assert np.ptp(tail) < 0.005 * d0
    # the history mostly falls: never rises by more than 1% of the start between iterations
    assert np.all(np.diff(hist) < 0.01 * d0)


def test_figs_20_22_relaxed_grid_stays_on_surface_and_curves(
        relaxed_case: Grid, trimmed: TrimmedSurface) -> None:
    g = relaxed_case
    _, _, dist = trimmed.surface.closest_points(g.xyz)
    assert dist.max() < 1e-3
    np.testing.assert_allclose(trimmed.surface.evaluate(g.uv), g.xyz, atol=1e-9)
    b = g.node_roles != NODE_INTERIOR
    assert _boundary_curve_distance(trimmed, g.xyz[b]).max() < 1e-3
    # each boundary node sits exactly on its curve at its own parameter
    on_curve = trimmed.surface.evaluate(trimmed.loops[0].evaluate(g.boundary_t[b]))
    np.testing.assert_allclose(on_curve, g.xyz[b], atol=1e-9)
    # corners (fixed) did not move
    corner = g.node_roles == 2
    assert np.all(g.fixed[corner])


def test_figs_20_22_paper_example_values_are_far_too_slow(coarse: Grid,
                                                          trimmed: TrimmedSurface) -> None:
    """With k_spring = 0.01 and c = 30 (mass 1) a member's stretch relaxes at a rate of about
    dt * k_spring / c = 3.3e-6 per iteration (0.04 with the case-study values): after 1500
    iterations delta has hardly moved, while the grid stays on the surface."""
    r = relax(coarse, trimmed, iterations=1500, **PAPER_EXAMPLE)
    assert not r.report.diverged
    d0 = delta(coarse)
    cut = 1.0 - r.report.history["delta"][-1] / d0
    assert 0.0 < cut < 0.05
    assert r.report.history["surface_distance_max"].max() < 1e-3
    _, _, dist = trimmed.surface.closest_points(r.xyz)
    assert dist.max() < 1e-9


def test_without_projection_nodes_track_the_surface(coarse: Grid,
                                                    trimmed: TrimmedSurface) -> None:
    r = relax(coarse, trimmed, iterations=400, project=False)
    g = r
    uv_ref, _, dist = trimmed.surface.closest_points(g.xyz)
    interior = g.node_roles == NODE_INTERIOR
    # the tracked (u, v) is the closest point of the final position, to first order
    np.testing.assert_allclose(g.uv[interior], uv_ref[interior], atol=1e-4)
    # the pull equilibrium leaves nodes a little off the surface (k d^2 balances the springs)
    assert dist.max() < 0.05
    assert r.report.history["surface_distance_max"][-1] == pytest.approx(dist[interior].max(),
                                                                          rel=0.05)


def test_history_fields(relaxed_case: Grid) -> None:
    h = relaxed_case.report.history
    for key in ("delta", "max_force", "kinetic_energy", "max_step", "k_spring"):
        assert h[key].shape == (relaxed_case.report.iterations,)
        assert np.isfinite(h[key]).all()
    assert h["kinetic_energy"][-1] < 1e-3 * h["kinetic_energy"].max()
    assert h["max_force"][-1] < 0.05 * h["max_force"][0]
    with pytest.raises(ValueError):
        h["delta"][0] = 1.0


def test_converges_on_a_plane_to_the_regular_lattice() -> None:
    """On a flat square with corners fixed the regular lattice is the equilibrium."""
    plane = NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1],
                         np.array([[[0, 0, 0], [0, 6, 0]], [[6, 0, 0], [6, 6, 0]]], float))
    tr = rectangle_trimmed(plane)
    regular = lattice_grid(plane, 6, jitter=0.0)
    jittered = lattice_grid(plane, 6, jitter=0.3, seed=2, rod_length=regular.rod_length)
    r = relax(jittered, tr, iterations=4000, tolerance=1e-7)
    assert not r.report.diverged
    # quadrilaterals shear almost freely (lengths change to second order), so the last
    # approach is slow; the e = 2 pulls leave boundary nodes ~sqrt(F / k) off their lines
    np.testing.assert_allclose(r.xyz, regular.xyz, atol=3e-4)
    assert delta(r) < 1e-3 * delta(jittered)
    # a looser tolerance is reached, and the stop is at the first state below it
    r1 = relax(jittered, tr, iterations=4000, tolerance=1e-4)
    assert r1.report.converged and 0 < r1.report.iterations < 4000
    assert r1.report.history["max_force"][-1] <= 1e-4 * 64.0 * regular.rod_length
    assert r1.report.history["max_force"][-2] > 1e-4 * 64.0 * regular.rod_length
    assert "converged" in r1.report.message
    # a grid already in equilibrium stops at once
    r0 = relax(regular, tr)
    assert r0.report.converged and r0.report.iterations == 0
    np.testing.assert_allclose(r0.xyz, regular.xyz, atol=1e-12)


def test_fixed_nodes_do_not_move(surface: NurbsSurface, trimmed: TrimmedSurface) -> None:
    g = lattice_grid(surface, 6, jitter=0.3, seed=4)
    fixed = g.node_roles == 2
    fixed[[8, 16, 24]] = True
    g = Grid(xyz=g.xyz, uv=g.uv, edges=g.edges, faces=g.faces, node_roles=g.node_roles,
             node_loops=g.node_loops, boundary_t=g.boundary_t, edge_roles=g.edge_roles,
             edge_lines=g.edge_lines, rod_length=g.rod_length, fixed=fixed)
    r = relax(g, trimmed, iterations=200)
    np.testing.assert_array_equal(r.xyz[fixed], g.xyz[fixed])
    assert np.abs(r.xyz[~fixed] - g.xyz[~fixed]).max() > 0.01
    # freeing the corners lets them slide along the boundary curve
    r2 = relax(g, trimmed, iterations=200, fix_corners=False)
    corner = g.node_roles == 2
    assert np.abs(r2.xyz[corner] - g.xyz[corner]).max() > 1e-4
    assert _boundary_curve_distance(trimmed, r2.xyz[corner]).max() < 1e-3


def test_triangular_grid_relaxes(surface: NurbsSurface, trimmed: TrimmedSurface) -> None:
    tri = lattice_grid(surface, 6, jitter=0.3, seed=7, triangulate=True)
    assert tri.n_edges > 2 * 6 * 7
    r = relax(tri, trimmed, iterations=800)
    assert not r.report.diverged
    assert delta(r) < 0.6 * delta(tri)
    _, _, dist = trimmed.surface.closest_points(r.xyz)
    assert dist.max() < 1e-9


def test_deterministic(coarse: Grid, trimmed: TrimmedSurface) -> None:
    a = relax(coarse, trimmed, iterations=50)
    b = relax(coarse, trimmed, iterations=50)
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.report.history["delta"], b.report.history["delta"])


def test_progress_callback(coarse: Grid, trimmed: TrimmedSurface) -> None:
    calls = []
    relax(coarse, trimmed, iterations=7, progress=lambda i, n: calls.append((i, n)))
    assert calls == [(i, 7) for i in range(1, 8)]


def test_divergence_detected_and_last_stable_state_returned(coarse: Grid,
                                                            trimmed: TrimmedSurface) -> None:
    # dt = 0.2 > 2c/k_max = 0.0625 for valence 4 and k_spring 64, c 16
    with pytest.warns(RuntimeWarning, match="stability bound"):
        r = relax(coarse, trimmed, dt=0.2, iterations=300)
    assert r.report.diverged and not r.report.converged
    assert "diverged" in r.report.message
    assert r.report.iterations < 300
    g = r
    assert np.isfinite(g.xyz).all()
    _, _, dist = trimmed.surface.closest_points(g.xyz)
    assert dist.max() < 1e-9
    # the returned state is no worse than a grid blown apart: members stay near the size
    assert g.edge_lengths().max() < 5 * coarse.edge_lengths().max()


def test_absurd_time_step_diverges_with_one_clear_warning(coarse: Grid,
                                                          trimmed: TrimmedSurface) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = relax(coarse, trimmed, dt=1e308, iterations=20)
    assert r.report.diverged and np.isfinite(r.xyz).all()
    assert [str(w.message) for w in caught if "stability bound" not in str(w.message)] == []


def test_stable_parameters_do_not_warn(coarse: Grid, trimmed: TrimmedSurface) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        relax(coarse, trimmed, iterations=5)


# ------------------------------------------------------------------ curved loop
def _spider_grid(surface: NurbsSurface, loop: NurbsCurve, rings: int, spokes: int,
                 jitter: float, seed: int) -> Grid:
    """Polar grid in uv: a centre node, ``rings`` rings of ``spokes`` nodes, the outer ring on
    the circular loop (boundary nodes, no corners)."""
    rng = np.random.default_rng(seed)
    centre, radius = np.array([0.5, 0.5]), 0.4
    angle = 2 * np.pi * np.arange(spokes) / spokes
    uv = [centre]
    for k in range(1, rings + 1):
        r = radius * k / rings
        a = angle + (rng.uniform(-jitter, jitter, spokes) * 2 * np.pi / spokes)
        rr = r + (0 if k == rings else rng.uniform(-jitter, jitter, spokes) * radius / rings)
        uv.extend(np.stack([centre[0] + rr * np.cos(a), centre[1] + rr * np.sin(a)], 1))
    uv = np.array(uv)
    ring = lambda k, i: 1 + (k - 1) * spokes + (i % spokes)  # noqa: E731
    edges, roles, lines, faces = [], [], [], []
    for i in range(spokes):
        edges.append((0, ring(1, i)))
        roles.append(EDGE_B)
        lines.append(i)
        faces.append((0, ring(1, i), ring(1, i + 1)))
        for k in range(1, rings + 1):
            edges.append((ring(k, i), ring(k, i + 1)))
            roles.append(EDGE_BOUNDARY if k == rings else EDGE_A)
            lines.append(0 if k == rings else k)
            if k < rings:
                edges.append((ring(k, i), ring(k + 1, i)))
                roles.append(EDGE_B)
                lines.append(i)
                faces.append((ring(k, i), ring(k + 1, i), ring(k + 1, i + 1), ring(k, i + 1)))
    n = uv.shape[0]
    outer = np.arange(n) >= 1 + (rings - 1) * spokes
    t, _, _ = loop.closest_points(uv[outer])
    bt = np.full(n, np.nan)
    bt[outer] = t
    roles_n = np.where(outer, NODE_BOUNDARY, NODE_INTERIOR).astype(np.int8)
    lengths = np.linalg.norm(np.diff(surface.evaluate(uv)[np.array(edges)], axis=1), axis=2)
    return Grid(xyz=surface.evaluate(uv), uv=uv, edges=np.array(edges), faces=tuple(faces),
                node_roles=roles_n, node_loops=np.where(outer, 0, -1), boundary_t=bt,
                edge_roles=np.array(roles, np.int8), edge_lines=np.array(lines),
                rod_length=float(np.median(lengths)))


def test_boundary_nodes_stay_on_a_circular_loop(surface: NurbsSurface) -> None:
    circle = NurbsCurve.circle((0.5, 0.5), 0.4)
    tr = TrimmedSurface.from_uv(surface, outer=circle)
    g = _spider_grid(surface, tr.loops[0], rings=4, spokes=16, jitter=0.3, seed=8)
    r = relax(g, tr, iterations=600)
    assert not r.report.diverged
    out = r
    b = out.node_roles == NODE_BOUNDARY
    # analytic check in uv: on the circle of radius 0.4, and xyz = S(uv)
    radius = np.linalg.norm(out.uv[b] - 0.5, axis=1)
    np.testing.assert_allclose(radius, 0.4, atol=1e-9)
    np.testing.assert_allclose(surface.evaluate(out.uv), out.xyz, atol=1e-9)
    # boundary nodes moved along the loop (t wraps at the seam without jumping off it)
    assert np.abs(out.boundary_t[b] - g.boundary_t[b]).max() > 1e-3
    assert delta(out) < delta(g)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), jitter=st.floats(0.05, 0.4), cells=st.integers(3, 7),
       triangulate=st.booleans())
def test_relaxation_property(surface: NurbsSurface, trimmed: TrimmedSurface, seed: int,
                             jitter: float, cells: int, triangulate: bool) -> None:
    """Any distorted lattice: no divergence, delta does not grow, nodes end on the surface and
    boundary nodes exactly on the rectangle loop (checked analytically in uv).

    At the default dt = 0.01: with the paper's uncapped pulls about 3% of coarse triangulated
    lattices diverge (see test_coarse_triangles_overshoot_the_pull_at_the_default_step); the
    default capped pull keeps every one stable."""
    g = lattice_grid(surface, cells, jitter=jitter, seed=seed, triangulate=triangulate)
    r = relax(g, trimmed, iterations=250)
    assert not r.report.diverged
    out = r
    assert delta(out) < delta(g)
    np.testing.assert_allclose(surface.evaluate(out.uv), out.xyz, atol=1e-9)
    b = out.node_roles != NODE_INTERIOR
    u, v = out.uv[b, 0], out.uv[b, 1]
    side = np.minimum(np.minimum(np.abs(u), np.abs(1 - u)), np.minimum(np.abs(v), np.abs(1 - v)))
    assert side.max() < 1e-9
    assert np.all((out.uv >= -1e-12) & (out.uv <= 1 + 1e-12))


def test_coarse_triangles_overshoot_the_pull_at_the_default_step(
        surface: NurbsSurface, trimmed: TrimmedSurface) -> None:
    """A coarse triangulated lattice (rods 3.2 m, diagonals ~sqrt(2) l pulled to l): in the
    first iterations the boundary nodes fly ~0.25 m off their curves before the soft k d^2
    pull catches them, beyond its 0.107 m stable range at dt = 0.01, and the run diverges
    (detected and reported). The equilibrium itself lies inside the range: at dt = 0.005 the
    same run settles."""
    g = lattice_grid(surface, 4, jitter=0.25, seed=4, triangulate=True)
    r = relax(g, trimmed, iterations=250, pull_cap=False)
    assert r.report.diverged and "0.107 m" in r.report.message
    capped = relax(g, trimmed, iterations=250)  # the default: the pull cannot overshoot
    assert not capped.report.diverged and delta(capped) < delta(g)
    _, _, dist = trimmed.surface.closest_points(r.xyz)
    assert np.isfinite(r.xyz).all() and dist.max() < 1e-9
    slow = relax(g, trimmed, iterations=1500, dt=0.005)
    assert not slow.report.diverged
    curve = slow.report.history["curve_distance_max"]
    assert curve[:20].max() > pull_stable_distance(ParticleSpringParams())[1]
    assert curve[-1] < pull_stable_distance(ParticleSpringParams())[1]
    assert delta(slow) < 0.6 * delta(g)


# ------------------------------------------------------------------ slack lengths (opt-in)
def _plane_surface(size: float) -> NurbsSurface:
    pts = np.array([[[0, 0, 0], [0, size, 0]], [[size, 0, 0], [size, size, 0]]], float)
    return NurbsSurface(1, 1, [0, 0, 1, 1], [0, 0, 1, 1], pts)


def _cut_lattice(cells: int, rod: float, cut: float, fix_boundary: bool) -> tuple[Grid, Any]:
    """A regular lattice of spacing ``rod`` on a plane whose outermost lines lie ``cut`` from
    the boundary: every member reaching the boundary from inside is a short cut piece."""
    from lattice import _rectangle_t

    width = 2 * cut + (cells - 2) * rod
    plane = _plane_surface(width)
    tr = rectangle_trimmed(plane)
    base = lattice_grid(plane, cells, rod_length=rod)
    offsets = np.concatenate([[0.0], cut + rod * np.arange(cells - 1), [width]]) / width
    uu, vv = np.meshgrid(offsets, offsets, indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    boundary = base.node_roles != NODE_INTERIOR
    bt = np.where(boundary, _rectangle_t(uv), np.nan)
    g = base.with_positions(plane.evaluate(uv), uv, boundary_t=bt)
    fixed = boundary if fix_boundary else base.node_roles == 2
    g = Grid(xyz=g.xyz, uv=g.uv, edges=g.edges, faces=g.faces, node_roles=g.node_roles,
             node_loops=g.node_loops, boundary_t=g.boundary_t, edge_roles=g.edge_roles,
             edge_lines=g.edge_lines, rod_length=rod, fixed=fixed)
    return g, tr


def test_rest_modes_default_to_the_paper_and_are_validated() -> None:
    p = ParticleSpringParams()
    assert (p.diagonal_rest, p.cut_rest) == ("rod", "rod")
    for bad in (dict(diagonal_rest="initally"), dict(cut_rest=1), dict(diagonal_rest=None)):
        with pytest.raises(RelaxError, match=r"_rest .* is unknown; valid: .rod., .initial."):
            ParticleSpringParams(**bad)


def test_short_cut_pieces_pulled_to_the_rod_length_kink_the_members() -> None:
    """The mechanism behind the kinks of relaxed case-study grids: with the one slack length l
    (the paper) the short pieces where lines meet the boundary push their inner node inwards
    and bend the member there; with cut_rest="initial" the lattice is in equilibrium."""
    from gridkit.metrics import turning_angles

    g, tr = _cut_lattice(6, 1.0, 0.3, fix_boundary=True)
    assert turning_angles(g).max() < 1e-9
    rod = relax(g, tr, iterations=800)
    assert not rod.report.diverged
    inner = g.node_roles == NODE_INTERIOR
    assert np.abs(rod.xyz[inner] - g.xyz[inner]).max() > 0.1
    assert turning_angles(rod).max() > 5.0  # kinked at the last interior nodes
    kept = relax(g, tr, iterations=800, cut_rest="initial")
    assert kept.report.converged and kept.report.iterations == 0
    np.testing.assert_allclose(kept.xyz, g.xyz, atol=1e-12)
    assert turning_angles(kept).max() < 1e-9
    # the diagonal option alone changes nothing on a quadrilateral grid
    quad = relax(g, tr, iterations=800, diagonal_rest="initial")
    np.testing.assert_array_equal(quad.xyz, rod.xyz)


def test_diagonal_rest_initial_keeps_a_square_triangulated_lattice() -> None:
    """Diagonals of sqrt(2) l pulled to l shear the squares (the paper's physics); keeping
    their input length leaves the regular lattice in equilibrium. delta is always eq (20)
    against l, whatever the slack lengths."""
    plane = _plane_surface(6.0)
    tr = rectangle_trimmed(plane)
    tri = lattice_grid(plane, 6, rod_length=1.0, triangulate=True)
    diagonal = tri.edge_roles == 3
    np.testing.assert_allclose(tri.edge_lengths()[diagonal], np.sqrt(2.0))
    rod = relax(tri, tr, iterations=600)
    assert not rod.report.diverged
    assert rod.edge_lengths()[diagonal].mean() < np.sqrt(2.0) - 0.05
    assert np.abs(rod.xyz - tri.xyz).max() > 0.05
    kept = relax(tri, tr, iterations=5, tolerance=0.0, diagonal_rest="initial")
    np.testing.assert_allclose(kept.xyz, tri.xyz, atol=1e-12)
    np.testing.assert_allclose(kept.report.history["delta"], delta(tri), rtol=1e-12)
    assert delta(tri) == pytest.approx(np.sqrt(diagonal.mean()) * (np.sqrt(2.0) - 1.0))


def test_diagonals_pulled_to_the_rod_length_kink_the_lines_where_they_flip() -> None:
    """Where a triangulation switches from one diagonal of the quadrilaterals to the other,
    diagonals of sqrt(2) l pulled to l shear the cells in opposite senses on the two sides,
    and the lines crossing the switch kink there (the interior kinks of relaxed case-study
    triangle grids sit on such lines). With diagonal_rest="initial" nothing moves."""
    from gridkit.metrics import turning_angles, turning_sites

    k = 6
    plane = _plane_surface(float(k))
    tr = rectangle_trimmed(plane)
    quad = lattice_grid(plane, k, rod_length=1.0)
    idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1)
    diagonals, faces = [], []
    for i in range(k):
        for j in range(k):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            if i < k // 2:  # left half: diagonal a-c, right half: b-d
                diagonals.append((a, c))
                faces += [(a, b, c), (a, c, d)]
            else:
                diagonals.append((b, d))
                faces += [(a, b, d), (b, c, d)]
    m = len(diagonals)
    g = Grid(xyz=quad.xyz, uv=quad.uv, edges=np.concatenate([quad.edges, diagonals]),
             faces=tuple(faces), node_roles=quad.node_roles, node_loops=quad.node_loops,
             boundary_t=quad.boundary_t,
             edge_roles=np.concatenate([quad.edge_roles, np.full(m, 3, np.int8)]),
             edge_lines=np.concatenate([quad.edge_lines, np.full(m, -1)]), rod_length=1.0)
    assert turning_angles(g).max() < 1e-9
    rod = relax(g, tr, iterations=1500)
    assert not rod.report.diverged
    sites = turning_sites(rod)
    crossing = sites["role"] == EDGE_A  # the lines of constant v cross the switch u = 0.5
    on_switch = crossing & np.isclose(g.uv[sites["node"], 0], 0.5) & ~sites["boundary_node"]
    elsewhere = ~on_switch & ~sites["boundary_node"] & ~sites["next_to_boundary"]
    assert on_switch.sum() == k - 1
    assert sites["angle_deg"][on_switch].min() > 20.0
    assert sites["angle_deg"][on_switch].min() > sites["angle_deg"][elsewhere].max()
    kept = relax(g, tr, iterations=1500, diagonal_rest="initial")
    assert kept.report.converged and kept.report.iterations == 0
    assert turning_angles(kept).max() < 1e-9


# ------------------------------------------------------------------ prevent_folds
SADDLE_CASE = """
name = "rational saddle, whole domain"
[surface]
degree_u = 2
degree_v = 2
knots_u = [-1, -1, -1, 2, 2, 2]
knots_v = [0, 0, 0, 4, 4, 4]
control_points = [[[0.0, 0.0, 11], [0.0, 15.0, 5], [0.0, 30.0, -1]],
                  [[15.0, 0.0, 5], [15.0, 15.0, 5], [15.0, 30.0, 5]],
                  [[30.0, 0.0, -1], [30.0, 15.0, 5], [30.0, 30.0, 11.0]]]
weights = [[1, 0.8, 1], [1.5, 2.0, 1.2], [1, 0.7, 1.0]]
[[guides]]
polyline = [[-1.0, 0.0], [2.0, 4.0]]
[[guides]]
polyline = [[2.0, 0.0], [-1.0, 4.0]]
[grid]
rod_length = 2.4
pattern = "triangle"
"""


def _flipped_faces(grid: Grid) -> int:
    count = 0
    for face in grid.faces:
        p = grid.uv[list(face)]
        x, y = p[:, 0], p[:, 1]
        count += 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) <= 0
    return count


def test_prevent_folds_keeps_a_valid_tiling() -> None:
    """A coarse triangulated grid on a rational saddle (found by the independent checker):
    the paper's unconstrained motion folds cells near a domain corner; the guard does not."""
    import tomllib

    from gridkit.cases import case_from_dict
    from gridkit.generation import generate

    case = case_from_dict(tomllib.loads(SADDLE_CASE), path="saddle.toml")
    grid = generate(case.trimmed, case.guides, case.rod_length, pattern="triangle")
    assert _flipped_faces(grid) == 0
    free = relax(grid, case.trimmed, prevent_folds=False)
    assert _flipped_faces(free) > 0
    guarded = relax(grid, case.trimmed)
    assert _flipped_faces(guarded) == 0
    assert np.nansum(guarded.report.history["guarded_nodes"]) > 0
    assert case.trimmed.contains(guarded.uv, tolerance=1e-9).all()
    assert delta(guarded) < 0.8 * delta(grid)


def test_final_projection_keeps_boundary_nodes_in_order_along_their_loop() -> None:
    """The final projection of a boundary node on its loop is held to a quarter of the gap
    to each neighbour (issue 13: nodes left off the loop projected past a neighbour or onto
    its foot, collapsing boundary members to 2e-6 l): a node projected past its neighbour
    stops a quarter of the way there, across the seam too, and a node projected near its
    own place is left where it is."""
    from gridkit.relaxation.particle_spring import _keep_loop_order

    circle = NurbsCurve.circle((0.5, 0.5), 0.4)
    t0, t1 = circle.domain
    period = t1 - t0
    # eight nodes at even parameters; positions 2..5 are the free ones of the slice
    t = t0 + period * np.array([0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875])
    on_loop = np.ones(t.size, bool)
    gap = period / 8
    projected = np.array([t[2] + 0.01 * gap,    # its own place, a little on: kept
                          t[4] + 0.1 * gap,     # past its next neighbour: held at +gap / 4
                          t[4] - 0.9 * gap,     # onto the previous neighbour's foot
                          t[5]])                # unmoved
    held = _keep_loop_order(circle, t, on_loop, 2, 6, projected)
    np.testing.assert_allclose(held, [t[2] + 0.01 * gap, t[3] + 0.25 * gap,
                                      t[4] - 0.25 * gap, t[5]], atol=1e-12)
    # across the seam: the last node projected beyond the first one wraps and is held
    held = _keep_loop_order(circle, t, on_loop, 7, 8, np.array([t0 + 0.2 * gap]))
    np.testing.assert_allclose(held, [t[7] + 0.25 * gap], atol=1e-12)
    # order and spacing kept: no two nodes closer than half their gap
    every = t.copy()
    every[2:6] = _keep_loop_order(circle, t, on_loop, 2, 6, projected)
    assert np.diff(every).min() >= 0.5 * gap - 1e-12
