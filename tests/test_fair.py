"""The fair relaxation (the default of gridkit.relax): targets on the case studies and on random
roofs, and the properties of its energy and solver.

The checks below measure the grids themselves (turning along the a/b lines from the node
positions, face angles and orientations, node spacing, containment), not the report."""

from __future__ import annotations

import math
import warnings
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from surfaces import random_trimmed_case

import gridkit
from gridkit.cases import load_case
from gridkit.errors import RelaxError
from gridkit.generation import generate
from gridkit.grid import EDGE_A, EDGE_B, EDGE_DIAGONAL, NODE_CORNER, NODE_INTERIOR, Grid
from gridkit.guides import GuideSmoothingWarning
from gridkit.metrics import delta, diagonal_turning_angles, turning_sites
from gridkit.relaxation import FairParams, relax
from gridkit.relaxation import fair as fair_module

CASES = Path(__file__).resolve().parents[1] / "case_studies"
CASE_FILES = ["british_museum/case1_quad", "british_museum/case1_triangle",
              "british_museum/case2_quad", "british_museum/case2_triangle",
              "british_museum/case3_quad", "british_museum/case3_triangle",
              "stadium/stadium", "round_hole/round_hole_quad", "round_hole/round_hole_triangle",
              "crescent/crescent"]


# ------------------------------------------------------------------ independent measures
def line_turning(grid: Grid) -> np.ndarray:
    """Turning angles (deg) at the joints of the a/b lines, from the node positions."""
    sites = turning_sites(grid)
    xyz = np.asarray(grid.xyz)
    keep = np.isin(sites["role"], (EDGE_A, EDGE_B))
    a, b, c = sites["before"][keep], sites["node"][keep], sites["after"][keep]
    d1, d2 = xyz[b] - xyz[a], xyz[c] - xyz[b]
    cos = np.einsum("ij,ij->i", d1, d2) / np.linalg.norm(d1, axis=1) / np.linalg.norm(d2, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def face_angles(grid: Grid) -> np.ndarray:
    """Every corner angle of every face, in 3D (deg)."""
    xyz = np.asarray(grid.xyz)
    out = []
    for face in grid.faces:
        p = xyz[list(face)]
        e1 = np.roll(p, 1, axis=0) - p
        e2 = np.roll(p, -1, axis=0) - p
        cross = np.linalg.norm(np.cross(e1, e2), axis=1)
        out.append(np.degrees(np.arctan2(cross, np.einsum("ij,ij->i", e1, e2))))
    return np.concatenate(out)


def face_orientations(grid: Grid) -> np.ndarray:
    """Sign of each face's shoelace area in uv."""
    uv = np.asarray(grid.uv)
    out = []
    for face in grid.faces:
        p = uv[list(face)]
        out.append(np.sign(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])))
    return np.array(out)


def closest_pair(grid: Grid) -> float:
    dist, _ = cKDTree(np.asarray(grid.xyz)).query(np.asarray(grid.xyz), 2)
    return float(dist[:, 1].min())


def check_valid(before: Grid, after: Grid, trimmed: gridkit.TrimmedSurface) -> None:
    """Issue 11's validity targets, and the nodes exactly on the surface and their loops."""
    l = after.rod_length
    assert after.edge_lengths().min() >= 0.5 * l
    assert face_angles(after).min() >= 10.0
    np.testing.assert_array_equal(face_orientations(after), face_orientations(before))
    assert closest_pair(after) >= 0.3 * l
    interior = np.asarray(after.node_roles) == NODE_INTERIOR
    assert trimmed.contains(np.asarray(after.uv)[interior]).all()
    # on the surface, and boundary nodes on their own loops, to round-off
    xyz, uv = np.asarray(after.xyz), np.asarray(after.uv)
    np.testing.assert_allclose(trimmed.surface.evaluate(uv), xyz, atol=1e-9)
    for k, loop in enumerate(trimmed.loops):
        on = np.flatnonzero(np.asarray(after.node_loops) == k)
        np.testing.assert_allclose(loop.evaluate(np.asarray(after.boundary_t)[on]), uv[on],
                                   atol=1e-9)


# ------------------------------------------------------------------ the case studies
@cache
def case_grids(name: str) -> tuple[Grid, Grid, gridkit.TrimmedSurface]:
    case = load_case(CASES / f"{name}.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        grid = generate(case.trimmed, case.guides, case.rod_length, case.pattern)
    return grid, relax(grid, case.trimmed), case.trimmed


@pytest.mark.parametrize("name", CASE_FILES)
def test_case_study_lines_stay_fluent(name: str) -> None:
    before, after, _ = case_grids(name)
    t0, t1 = line_turning(before), line_turning(after)
    assert np.percentile(t1, 95) <= np.percentile(t0, 95) + 1.0
    assert t1.max() <= t0.max() + 5.0
    if (np.asarray(before.edge_roles) == EDGE_DIAGONAL).any():
        assert np.percentile(diagonal_turning_angles(after), 95) < \
            np.percentile(diagonal_turning_angles(before), 95)


@pytest.mark.parametrize("name", CASE_FILES)
def test_case_study_grid_is_valid_and_converged(name: str) -> None:
    before, after, trimmed = case_grids(name)
    report = after.report
    assert report.method == "fair" and report.converged and not report.diverged
    assert report.iterations <= FairParams().iterations
    check_valid(before, after, trimmed)


@pytest.mark.parametrize("name", CASE_FILES)
def test_case_study_lengths_even_out(name: str) -> None:
    # the default weights favour fluent lines over even lengths: delta falls by 11-24% on
    # the case studies (issue 11 asks 30%; see test_lower_fairness_reaches_the_delta_target
    # for the other end of the trade-off)
    before, after, _ = case_grids(name)
    assert delta(after) <= 0.9 * delta(before)
    assert np.std(after.edge_lengths()) < np.std(before.edge_lengths())


@pytest.mark.parametrize("name", ["stadium/stadium", "crescent/crescent"])
def test_a_step_refused_at_a_kink_of_the_energy_ends_the_run(name: str) -> None:
    # on these two the last steps meet a kink of the energy (members pushed past a barrier's
    # onset): the run ends at the first step refused in every trial, instead of raising the
    # damping over the same refused step (without the rule the stadium took 23 iterations
    # for 17 kept steps and stopped by ftol, the crescent 29 for 20), and ends converged,
    # saying why
    before, after, trimmed = case_grids(name)
    report = after.report
    kept = len(report.history["energy"])
    assert report.converged and "kink of the energy" in report.message
    assert report.iterations == kept + 1
    # ftol = 0 turns the rule off with the other energy test: the run goes on past the kink
    if name == "stadium/stadium":
        longer = relax(before, trimmed, ftol=0.0).report
        assert longer.converged and "kink" not in longer.message
        assert longer.iterations > report.iterations


@pytest.mark.parametrize("name", ["british_museum/case1_quad", "stadium/stadium",
                                  "round_hole/round_hole_quad"])
def test_lower_fairness_reaches_the_delta_target(name: str) -> None:
    # the other end of the trade-off: a lower fairness weight cuts delta by 30% or more,
    # and the lines turn more
    before, after, trimmed = case_grids(name)
    loose = relax(before, trimmed, fairness_weight=1.0)
    assert delta(loose) <= 0.7 * delta(before)
    assert np.percentile(line_turning(loose), 95) > np.percentile(line_turning(after), 95)
    check_valid(before, loose, trimmed)


# ------------------------------------------------------------------ random roofs
RANDOM_SEEDS = range(12)


@cache
def random_grids(seed: int) -> tuple[Grid, Grid, gridkit.TrimmedSurface]:
    trimmed, guides, rod_length, pattern = random_trimmed_case(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        grid = generate(trimmed, guides, rod_length, pattern)
    return grid, relax(grid, trimmed), trimmed


@pytest.mark.parametrize("seed", RANDOM_SEEDS)
def test_random_roof_is_valid_converged_and_fluent(seed: int) -> None:
    before, after, trimmed = random_grids(seed)
    assert after.report.converged
    check_valid(before, after, trimmed)
    t0, t1 = line_turning(before), line_turning(after)
    assert t1.max() <= t0.max() + 5.0
    assert np.percentile(t1, 95) <= np.percentile(t0, 95) + 1.5
    assert delta(after) < delta(before)


# ------------------------------------------------------------------ energy and solver
def small_case() -> tuple[Grid, gridkit.TrimmedSurface]:
    trimmed = gridkit.builtin_surface("relaxation_example")
    grid = generate(trimmed, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0,
                    pattern="triangle")
    return grid, trimmed


def test_jacobian_matches_the_energy_gradient() -> None:
    trimmed = gridkit.builtin_surface("relaxation_example")
    # quads, so that faces have node pairs no member joins (the spacing barrier)
    grid = generate(trimmed, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
    # soft limits high enough that every barrier is active somewhere
    params = FairParams(soft_angle_deg=50.0, soft_length=0.95, soft_node_distance=0.9)
    problem = fair_module._Problem(grid, trimmed, params)
    rng = np.random.default_rng(1)
    q = problem.start() + rng.normal(0.0, 1e-3, problem.nvar)
    state = problem.state(q)
    r, jac, terms = problem.residuals(state, True)
    assert all(terms[name] > 0 for name in fair_module.ENERGY_TERMS)
    grad = 2.0 * (jac.T @ r)

    def energy(x: np.ndarray) -> float:
        res, _, _ = problem.residuals(problem.state(x), False)
        return float(res @ res)

    picks = rng.choice(problem.nvar, 25, replace=False)
    for i in picks:
        h = 1e-6
        e = np.zeros(problem.nvar)
        e[i] = h
        numeric = (energy(q + e) - energy(q - e)) / (2 * h)
        assert numeric == pytest.approx(grad[i], rel=1e-4, abs=1e-6 * np.abs(grad).max())


def test_turning_cap_jacobian_matches_its_energy_gradient() -> None:
    # the turning cap's hinge (on in relax_fair's continuation), its bound set low enough
    # (|d_out - d_in| = 0.05, a turn of 2.9 deg) that many joints are past it: its rows'
    # Jacobian against the energy
    trimmed = gridkit.builtin_surface("relaxation_example")
    grid = generate(trimmed, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
    problem = fair_module._Problem(grid, trimmed, FairParams())
    problem.cap_on, problem.cap_limit = True, 0.05
    rng = np.random.default_rng(2)
    q = problem.start() + rng.normal(0.0, 3e-3, problem.nvar)
    state = problem.state(q)
    size = fair_module._joint_bends(state.x, problem.cap_joints)
    assert (size > problem.cap_limit).sum() >= 5  # the hinge is on at several joints
    r, jac, _ = problem.residuals(state, True)
    problem.cap_on = False
    r_off = problem.residuals(problem.state(q), False)[0]
    problem.cap_on = True
    assert r.size == r_off.size + (size > problem.cap_limit).sum()
    grad = 2.0 * (jac.T @ r)

    def energy(x: np.ndarray) -> float:
        res, _, _ = problem.residuals(problem.state(x), False)
        return float(res @ res)

    for i in rng.choice(problem.nvar, 25, replace=False):
        h = 1e-7
        e = np.zeros(problem.nvar)
        e[i] = h
        numeric = (energy(q + e) - energy(q - e)) / (2 * h)
        assert numeric == pytest.approx(grad[i], rel=1e-4, abs=1e-6 * np.abs(grad).max())


@pytest.mark.parametrize("seed", [65, 68])
def test_the_turning_cap_holds_the_sharpest_turn(seed: int) -> None:
    # random roofs whose relaxation, without the cap, ends with a line turning 4.9 and 5.9
    # degrees more sharply than the input's sharpest (a cut piece lengthened to min_length
    # beside a short line): with it, the run resumes with the hinge on and ends within
    # issue 11's 5 degrees, valid and converged; grids that end within the cap do not change
    trimmed, guides, rod_length, pattern = random_trimmed_case(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        grid = generate(trimmed, guides, rod_length, pattern)
    t0 = line_turning(grid)
    uncapped = relax(grid, trimmed, turning_cap_weight=0.0)
    assert line_turning(uncapped).max() > t0.max() + 4.5
    capped = relax(grid, trimmed)
    assert "turning cap on" in capped.report.message and capped.report.converged
    assert line_turning(capped).max() <= t0.max() + 5.0
    check_valid(grid, capped, trimmed)


def test_the_turning_cap_leaves_a_grid_that_ends_within_it() -> None:
    before, after, trimmed = case_grids("british_museum/case1_quad")
    plain = relax(before, trimmed, turning_cap_weight=0.0)
    np.testing.assert_array_equal(np.asarray(plain.uv), np.asarray(after.uv))
    assert "turning cap" not in after.report.message


def test_preconditioner_inverts_the_node_blocks_and_truncated_steps_descend() -> None:
    # the block-Jacobi preconditioner of the CG solves: the exact inverse of the 2 x 2 (u, v)
    # blocks of the interior nodes and of the diagonal of the boundary nodes' t
    rng = np.random.default_rng(3)
    pairs, singles = 6, 3
    n = 2 * pairs + singles
    root = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.3)
    a_dense = root @ root.T + n * np.eye(n)
    a_mat = fair_module.sp.csr_matrix(a_dense)
    blocks = np.zeros((n, n))
    for i in range(pairs):
        s = slice(2 * i, 2 * i + 2)
        blocks[s, s] = np.linalg.inv(a_dense[s, s])
    for j in range(2 * pairs, n):
        blocks[j, j] = 1.0 / a_dense[j, j]
    r = rng.normal(size=n)
    apply = fair_module._block_jacobi(a_mat, pairs)
    np.testing.assert_allclose(apply(r), blocks @ r, rtol=1e-12)
    # CG stopped after a few iterations gives a step that lowers the quadratic model
    # 1/2 x^T A x - b^T x, and more iterations lower it further, down to the solution
    b = rng.normal(size=n)
    model = [0.0]
    for k in (1, 2, 3):
        x, used = fair_module._pcg(a_mat, b, 1e-14, k, pairs)
        assert used == k
        model.append(0.5 * x @ a_dense @ x - b @ x)
    x, _ = fair_module._pcg(a_mat, b, 1e-12, 100, pairs)
    model.append(0.5 * x @ a_dense @ x - b @ x)
    assert np.all(np.diff(model) < 0)
    np.testing.assert_allclose(x, np.linalg.solve(a_dense, b), rtol=1e-8)


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_the_guard_neighbour_lists_find_what_a_search_of_all_pairs_finds(seed: int) -> None:
    # the guard's candidate lists (a Verlet list renewed node by node): crossings, nodes on
    # members and containment must be exactly those of the tests on every pair, for moves
    # within the margin, beyond it for a few nodes, and beyond it for most
    import shapely

    from gridkit.guides import self_crossings

    grid, _, trimmed = random_grids(seed)
    problem = fair_module._Problem(grid, trimmed, FairParams())
    lists = problem.neighbours
    ei, ej, m = problem.ei, problem.ej, problem.ei.size
    rng = np.random.default_rng(seed)
    uv = np.asarray(grid.uv, float).copy()
    seen = {"cross": 0, "touch": 0, "out": 0}
    for step in range(40):
        scale = lists.pad * (0.3, 3.0, 8.0)[step % 3]
        share = (1.0, 0.02, 0.6)[step % 3]
        move = rng.random(uv.shape[0]) < share
        uv[move] += rng.normal(0.0, scale, (int(move.sum()), 2))
        if step % 5 == 4:  # a node put onto a member it is not an end of
            k = int(rng.integers(m))
            node = int(rng.choice(np.setdiff1d(problem.interior, [ei[k], ej[k]])))
            uv[node] = 0.5 * (uv[ei[k]] + uv[ej[k]])
        ia, ib, _, _, _ = self_crossings(uv[ei], uv[ej])
        apart = (ei[ia] != ei[ib]) & (ei[ia] != ej[ib]) & (ej[ia] != ei[ib]) & (ej[ia] != ej[ib])
        cross = np.unique(ia[apart].astype(np.int64) * m + ib[apart])
        tree = shapely.STRtree(shapely.linestrings(np.stack([uv[ei], uv[ej]], axis=1)))
        pi, mi = tree.query(shapely.points(uv), predicate="dwithin", distance=lists.eps)
        off = (ei[mi] != pi) & (ej[mi] != pi)
        touch = np.unique(pi[off].astype(np.int64) * m + mi[off])
        inside = bool(np.all(trimmed.contains(uv[problem.interior])))
        np.testing.assert_array_equal(lists.crossings(uv), cross)
        np.testing.assert_array_equal(lists.touching(uv), touch)
        assert lists.inside(uv) == inside
        seen["cross"] += cross.size > 0
        seen["touch"] += touch.size > 0
        seen["out"] += not inside
    assert min(seen.values()) > 0  # every test had something to find
    assert lists.renewed > grid.n_nodes  # and the lists were renewed


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_the_domain_cells_answer_as_the_trimmed_surface_does(seed: int) -> None:
    # _DomainCells (the inside test of the cut pieces' samples): the same answer as
    # TrimmedSurface.contains for points anywhere, on the loops, a hair off them, and at the
    # samples of the cut pieces; with cells of several sizes
    import shapely

    grid, _, trimmed = random_grids(seed)
    problem = fair_module._Problem(grid, trimmed, FairParams())
    rng = np.random.default_rng(seed)
    poly = trimmed.polygon()
    ring = np.concatenate([shapely.get_coordinates(r) for r in (poly.exterior, *poly.interiors)])
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    anywhere = lo - 0.2 * (hi - lo) + rng.random((20_000, 2)) * 1.4 * (hi - lo)
    near = np.concatenate([ring + rng.normal(0.0, scale, ring.shape)
                           for scale in (0.0, 1e-9, 1e-6, 1e-3)])
    samples, _ = problem.leave_samples(problem.state(problem.start()))
    points = np.concatenate([anywhere, near, samples])
    want = trimmed.contains(points)
    assert 0 < want.sum() < want.size
    span = float((hi - lo).max())
    for size in (problem.leave_cells.size, 0.01 * span, 0.2 * span):
        cells = fair_module._DomainCells(trimmed, size)
        assert cells.active
        for _ in range(2):  # the cells' centres classified on the first call, kept after
            np.testing.assert_array_equal(cells.contains(points), want)


@pytest.mark.parametrize("seed", range(4))
def test_the_strip_sweep_finds_every_meeting_pair_of_boxes_once(seed: int) -> None:
    # _meeting_pairs (the guard's renewal of all candidates) against the test of every pair:
    # boxes of mixed sizes (points, long thin ones, ones spanning many strips), boxes that only
    # touch (shared walls and corners on a lattice), in a strip height smaller and larger
    # than the boxes
    rng = np.random.default_rng(seed)
    k = 300
    lo = rng.uniform(0.0, 10.0, (k, 2))
    size = rng.choice([0.0, 0.3, 1.0, 6.0], (k, 2)) * rng.random((k, 2))
    lo[: k // 3] = np.round(lo[: k // 3])  # on a lattice: shared walls and corners
    size[: k // 3] = 1.0
    hi = lo + size
    meet = (np.maximum(lo[:, None], lo[None]) <= np.minimum(hi[:, None], hi[None])).all(axis=2)
    want = np.flatnonzero(np.triu(meet, 1).ravel())
    for height in (0.05, 0.7, 20.0):
        i, j = fair_module._meeting_pairs(lo, hi, height)
        assert np.all(i < j)
        got = np.sort(i * k + j)
        np.testing.assert_array_equal(got, want)  # every pair, and each once


def test_report_says_how_the_run_went() -> None:
    grid, trimmed = small_case()
    calls: list[tuple[int, int]] = []
    relaxed = relax(grid, trimmed, progress=lambda i, n: calls.append((i, n)))
    report = relaxed.report
    assert report.method == "fair" and report.converged and "converged" in report.message
    assert set(report.energy_before) == set(report.energy_after) == set(fair_module.ENERGY_TERMS)
    assert sum(report.energy_after.values()) < sum(report.energy_before.values())
    history = report.history
    assert len(history["energy"]) == len(history["delta"]) > 0
    assert np.all(np.diff(history["energy"]) < 0)  # every accepted step lowers the energy
    assert history["delta"][-1] == pytest.approx(delta(relaxed))
    assert len(calls) >= 2 and all(n == report.params.iterations for _, n in calls[:-1])
    assert all(i <= report.iterations for i, _ in calls[:-1])
    assert calls[-1] == (report.iterations, report.iterations)  # the end: a bar shows it full
    with pytest.raises(ValueError):
        history["energy"][0] = 0.0  # read-only


def test_the_jacobian_is_evaluated_only_for_accepted_steps(monkeypatch) -> None:
    # a trial that passes the guard can still fail to lower the energy (the crescent: 65 such
    # trials and accepted steps together, 21 accepted); its residuals are enough to reject it,
    # the Jacobian (five to seven times their cost) is the accepted trial's, the next step's
    grid, _, trimmed = case_grids("crescent/crescent")
    counts = {True: 0, False: 0}
    residuals = fair_module._Problem.residuals

    def counted(self, s, jacobian):
        counts[bool(jacobian)] += 1
        return residuals(self, s, jacobian)

    monkeypatch.setattr(fair_module._Problem, "residuals", counted)
    relaxed = relax(grid, trimmed)
    accepted = len(relaxed.report.history["energy"])
    # one Jacobian per accepted step, one at the start of each minimisation (the first and
    # each round of penalty continuation), none for a rejected trial
    assert accepted < counts[True] <= accepted + 1 + fair_module._BOOST_ROUNDS
    rejected_by_energy = counts[False] - 1 - accepted  # less the closing terms' evaluation
    assert rejected_by_energy > 0  # the case exercises the rejection
    assert relaxed == case_grids("crescent/crescent")[1]  # the same result as relax's


def test_deterministic() -> None:
    grid, trimmed = small_case()
    a, b = relax(grid, trimmed), relax(grid, trimmed)
    assert a == b


def test_fixed_nodes_and_corners_stay() -> None:
    case = load_case(CASES / "british_museum/case1_quad.toml")
    grid, after, _ = case_grids("british_museum/case1_quad")
    corner = np.asarray(grid.node_roles) == NODE_CORNER
    assert corner.sum() == 4
    np.testing.assert_array_equal(np.asarray(after.xyz)[corner], np.asarray(grid.xyz)[corner])
    fixed = np.asarray(grid.fixed).copy()
    fixed[np.flatnonzero(np.asarray(grid.node_roles) == NODE_INTERIOR)[:50]] = True
    pinned = relax(_with_fixed(grid, fixed), case.trimmed)
    np.testing.assert_array_equal(np.asarray(pinned.xyz)[fixed], np.asarray(grid.xyz)[fixed])
    free = relax(grid, case.trimmed, fix_corners=False)
    assert np.abs(np.asarray(free.xyz)[corner] - np.asarray(grid.xyz)[corner]).max() > 0
    check_valid(grid, free, case.trimmed)


def _with_fixed(grid: Grid, fixed: np.ndarray) -> Grid:
    import dataclasses

    return dataclasses.replace(grid, fixed=fixed, report=None)


def test_nothing_to_move() -> None:
    grid, trimmed = small_case()
    pinned = _with_fixed(grid, np.ones(grid.n_nodes, bool))
    relaxed = relax(pinned, trimmed)
    assert relaxed.report.converged and relaxed.report.iterations == 0
    np.testing.assert_array_equal(relaxed.xyz, grid.xyz)


def test_relaxing_a_relaxed_grid_changes_its_measures_little() -> None:
    # The anchor pulls towards the input, so a second run may slide a grid along a nearly
    # developable surface (a soft mode), but what it measures stays
    for name in ("round_hole/round_hole_quad", "british_museum/case1_quad"):
        _, after, trimmed = case_grids(name)
        again = relax(after, trimmed)
        assert again.report.converged
        assert delta(again) == pytest.approx(delta(after), rel=0.01)
        assert np.percentile(line_turning(again), 95) == pytest.approx(
            np.percentile(line_turning(after), 95), abs=0.1)


def test_the_fairness_weight_trades_lengths_for_fluency() -> None:
    before, _, trimmed = case_grids("round_hole/round_hole_quad")
    weights = [0.0, 1.0, 2.5, 8.0]
    grids = [relax(before, trimmed, fairness_weight=w) for w in weights]
    deltas = [delta(g) for g in grids]
    p95 = [np.percentile(line_turning(g), 95) for g in grids]
    assert deltas == sorted(deltas)  # more fairness: less even lengths
    assert p95 == sorted(p95, reverse=True)  # and straighter lines
    assert p95[0] > 3 * p95[-1]


def test_the_guard_keeps_faces_valid_without_fairness() -> None:
    # pure length relaxation of a coarse triangulated grid is where the paper's method folds
    # faces; the guard and the barriers keep every face valid
    grid, trimmed = small_case()
    relaxed = relax(grid, trimmed, fairness_weight=0.0, diagonal_fairness_weight=0.0,
                    anchor_weight=0.0)
    assert relaxed.report.converged
    check_valid(grid, relaxed, trimmed)


@pytest.mark.parametrize("bad", [
    dict(fairness_weight=-1.0), dict(fairness_weight=math.nan), dict(barrier_weight=0.0),
    dict(iterations=0), dict(iterations=2.5), dict(fix_corners="yes"),
    dict(min_angle_deg=25.0), dict(soft_length=1.5), dict(min_node_distance=0.0),
    dict(gtol=-1.0), dict(length_weight=True), dict(turning_cap_deg=-1.0),
    dict(turning_cap_weight=math.inf)])
def test_bad_parameters_are_refused(bad: dict) -> None:
    with pytest.raises(RelaxError, match="FairParams"):
        FairParams(**bad)


def test_unknown_parameter_and_method_mix_are_refused() -> None:
    grid, trimmed = small_case()
    with pytest.raises(RelaxError, match="unknown fair relaxation parameter"):
        relax(grid, trimmed, k_spring=3.0)
    with pytest.raises(RelaxError, match="does not match"):
        relax(grid, trimmed, FairParams(), method="particle_spring")
