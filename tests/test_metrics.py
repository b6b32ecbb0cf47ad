"""Tests of gridkit.metrics (shared/reference/metrics.md)."""

from __future__ import annotations

import numpy as np
import pytest
from lattice import lattice_grid
from surfaces import freeform_surface, plane, rectangle_trimmed

from gridkit.errors import GridError
from gridkit.grid import EDGE_A, NODE_BOUNDARY, NODE_INTERIOR, Grid
from gridkit.metrics import (
    delta,
    diagonal_turning_angles,
    joint_types,
    length_stats,
    measure,
    member_chains,
    panel_planarity,
    turning_angles,
    turning_sites,
)
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.trim import TrimmedSurface

CONTRACT_KEYS = {
    "delta", "length_min", "length_mean", "length_max", "length_cv", "short_rods",
    "beam_length_similarity", "panel_planarity", "joints", "joint_types", "length_classes",
    "turning_max_deg", "turning_mean_deg", "turning_p95_deg",
}
FIDELITY_KEYS = {"surface_deviation_max", "midpoint_deviation_max", "boundary_deviation_max",
                 "outside_nodes"}


def _chain_grid(xyz: np.ndarray, edges: list[tuple[int, int]], rod_length: float = 1.0,
                lines: list[int] | None = None, faces: tuple = ()) -> Grid:
    """Interior-only grid of A edges (for length / turning tests)."""
    n = len(xyz)
    m = len(edges)
    return Grid(xyz=np.asarray(xyz, float), uv=np.asarray(xyz, float)[:, :2], edges=edges,
                faces=faces, node_roles=np.zeros(n, np.int8), node_loops=np.full(n, -1),
                boundary_t=np.full(n, np.nan), edge_roles=np.full(m, EDGE_A, np.int8),
                edge_lines=np.zeros(m, int) if lines is None else np.array(lines),
                rod_length=rod_length)


# ------------------------------------------------------------------ lengths
def test_delta_uses_the_target_length_not_the_mean() -> None:
    g = _chain_grid([[0, 0, 0], [2, 0, 0], [4, 0, 0]], [(0, 1), (1, 2)], rod_length=1.0)
    assert delta(g) == pytest.approx(1.0)  # both members 1 m too long; sigma would be 0
    g2 = _chain_grid([[0, 0, 0], [1, 0, 0], [4, 0, 0]], [(0, 1), (1, 2)], rod_length=2.0)
    assert delta(g2) == pytest.approx(1.0)  # lengths 1 and 3 against 2: sqrt((1 + 1) / 2)


def test_length_stats() -> None:
    xs = np.cumsum([0.0, 1.0, 1.001, 1.004, 1.2, 0.3])
    g = _chain_grid(np.stack([xs, 0 * xs, 0 * xs], 1), [(i, i + 1) for i in range(5)])
    lengths = np.array([1.0, 1.001, 1.004, 1.2, 0.3])
    s = length_stats(g, fabrication_step=0.005, short_fraction=0.5)
    assert s["length_min"] == pytest.approx(0.3)
    assert s["length_max"] == pytest.approx(1.2)
    assert s["length_mean"] == pytest.approx(lengths.mean())
    assert s["length_cv"] == pytest.approx(lengths.std() / lengths.mean())
    assert s["beam_length_similarity"] == pytest.approx(1 + lengths.std() / lengths.mean())
    assert s["short_rods"] == 1
    # 1.000 and 1.001 round to 200 steps of 5 mm, 1.004 to 201, 1.2 to 240, 0.3 to 60
    assert s["length_classes"] == 4
    assert length_stats(g, fabrication_step=0.5)["length_classes"] == 2
    with pytest.raises(GridError):
        length_stats(g, fabrication_step=0.0)


# ------------------------------------------------------------------ planarity
def test_panel_planarity_of_a_twisted_quad() -> None:
    h = 0.1
    xyz = [[0, 0, h], [1, 0, -h], [1, 1, h], [0, 1, -h]]
    g = _chain_grid(xyz, [(0, 1), (1, 2), (2, 3), (3, 0)], faces=((0, 1, 2, 3),))
    # best plane z = 0 by symmetry: mean distance h over half the 3D perimeter
    expected = 1 + h / (2 * np.sqrt(1 + 4 * h * h))
    assert panel_planarity(g) == pytest.approx(expected, rel=1e-12)
    flat = _chain_grid([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
                       [(0, 1), (1, 2), (2, 3), (3, 0)], faces=((0, 1, 2, 3),))
    assert panel_planarity(flat) == pytest.approx(1.0, abs=1e-15)


def test_panel_planarity_normals_are_those_of_the_svd() -> None:
    # the closed-form normal against metrics.md's SVD on faces of 4 and 5 nodes: near-planar,
    # strongly warped, far from the origin, and degenerate (collinear, coincident nodes)
    from gridkit.metrics import _least_squares_normals

    rng = np.random.default_rng(5)
    for size in (4, 5):
        ring = np.stack([np.cos(np.arange(size) * 2 * np.pi / size),
                         np.sin(np.arange(size) * 2 * np.pi / size), np.zeros(size)], 1)
        p = (ring[None] * rng.uniform(0.1, 2.0, (600, 1, 1))
             + rng.normal(0.0, 1.0, (600, size, 3)) * 10.0 ** rng.uniform(-9, 0, (600, 1, 1))
             + rng.uniform(-1e3, 1e3, (600, 1, 3)))
        p[0] = [[k, 2.0 * k, 0.0] for k in range(size)]  # collinear
        p[1] = 0.0  # one point
        p[2, :2] = p[2, 0]  # two nodes at one point
        centred = p - p.mean(axis=1, keepdims=True)
        normal = _least_squares_normals(centred)
        assert np.allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-15)
        svd = np.linalg.svd(centred)[2][:, -1]
        ours = np.abs(np.einsum("fsj,fj->fs", centred, normal)).mean(axis=1)
        theirs = np.abs(np.einsum("fsj,fj->fs", centred, svd)).mean(axis=1)
        scale = np.abs(centred).max(axis=(1, 2))
        assert np.all(np.abs(ours - theirs) <= 1e-13 * scale + 1e-9 * theirs)
        assert ours[0] == pytest.approx(0.0, abs=1e-14) and ours[1] == 0.0


def test_triangulated_grid_is_planar() -> None:
    s = freeform_surface()
    quad = lattice_grid(s, 5)
    assert panel_planarity(quad) > 1.0 + 1e-4
    assert panel_planarity(quad.triangulate()) == 1.0


# ------------------------------------------------------------------ joints
def test_joint_types_of_a_regular_lattice() -> None:
    g = lattice_grid(plane(6.0, 6.0), 6)
    # interior (valence 4), side (valence 3) and corner (valence 2) nodes: three types,
    # whatever their orientation in the plane
    assert joint_types(g) == 3
    # invariant under a rigid rotation of the grid in 3D
    a = np.radians(37.0)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    assert joint_types(g.with_positions(g.xyz @ rot.T, g.uv)) == 3
    # a jittered lattice has (almost) as many types as joints
    j = lattice_grid(plane(6.0, 6.0), 6, jitter=0.3, seed=1)
    assert joint_types(j) > 30
    assert joint_types(j, angle_step_deg=90.0) < joint_types(j)
    with pytest.raises(GridError):
        joint_types(g, angle_step_deg=0.0)


# ------------------------------------------------------------------ fluidity
def test_turning_angles_of_a_bent_chain() -> None:
    a = np.radians(30.0)
    xyz = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2 + np.cos(a), np.sin(a), 0]]
    g = _chain_grid(xyz, [(0, 1), (2, 1), (2, 3)])  # edge direction in the list is irrelevant
    np.testing.assert_allclose(np.sort(turning_angles(g)), [0.0, 30.0], atol=1e-12)
    # two different members never pair up
    g2 = _chain_grid(xyz, [(0, 1), (1, 2), (2, 3)], lines=[0, 0, 1])
    np.testing.assert_allclose(turning_angles(g2), [0.0], atol=1e-12)


def test_turning_pairs_by_straightest_continuation() -> None:
    # one member passing twice through node 0 (E-W and N-S): pairs E-W and N-S, not E-N
    xyz = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]]
    g = _chain_grid(xyz, [(0, 1), (0, 2), (0, 3), (0, 4)])
    np.testing.assert_allclose(turning_angles(g), [0.0, 0.0], atol=1e-12)
    chains = sorted(sorted(c.tolist()) for c in member_chains(g))
    assert chains == [[0, 1, 3], [0, 2, 4]]
    assert all(c[1] == 0 for c in member_chains(g))


def test_member_chains_of_a_lattice_are_ordered_lines() -> None:
    k = 5
    g = lattice_grid(plane(6.0, 6.0), k)
    chains = member_chains(g)
    edge_set = {frozenset(map(int, e)) for e in g.edges}
    # k - 1 interior lines per family of k + 1 nodes, and one closed boundary loop
    sizes = sorted(len(c) for c in chains)
    assert sizes == [k + 1] * (2 * (k - 1)) + [4 * k + 1]
    for c in chains:
        steps = zip(c[:-1], c[1:], strict=True)
        assert all(frozenset((int(a), int(b))) in edge_set for a, b in steps)
    loop = next(c for c in chains if len(c) == 4 * k + 1)
    assert loop[0] == loop[-1] and len(set(loop.tolist())) == 4 * k
    # every member edge is in exactly one chain
    assert sum(len(c) - 1 for c in chains) == g.n_edges
    # diagonals are not members
    assert len(member_chains(g.triangulate())) == len(chains)


def test_measure_names_a_wrong_argument() -> None:
    g = lattice_grid(plane(6.0, 6.0), 3)
    for bad in (None, "g", np.zeros((4, 3))):
        with pytest.raises(GridError, match=f"grid must be a gridkit Grid, got "
                                            f"{type(bad).__name__}"):
            measure(bad)
        with pytest.raises(GridError, match="grid must be a gridkit Grid"):
            delta(bad)
    with pytest.raises(GridError, match="trimmed must be a gridkit TrimmedSurface or None, "
                                        "got str"):
        measure(g, "t")
    for bad in (0, -1.0, float("inf"), "1", True):
        with pytest.raises(GridError, match=r"joint_angle_step_deg must be "
                                            r"(a number|finite and > 0) \(deg\)"):
            measure(g, joint_angle_step_deg=bad)
    with pytest.raises(GridError, match=r"angle_step_deg must be finite and > 0 \(deg\)"):
        joint_types(g, 0)


def test_regular_plane_lattice_is_fluent_and_diagonals_ignored() -> None:
    g = lattice_grid(plane(6.0, 6.0), 5)
    m = measure(g)
    assert m["turning_max_deg"] == pytest.approx(0.0, abs=1e-9)  # boundary corners excluded
    t = g.triangulate()
    assert turning_angles(t).size == turning_angles(g).size


def test_turning_sites_locate_the_angles() -> None:
    """A member 0-1-2-3-4 whose ends 0 and 4 are boundary nodes, bent 30 deg at node 1 and
    with a 0.4 m cut piece 3-4: sites say which angles sit next to a boundary end."""
    a = np.radians(30.0)
    xyz = np.array([[-np.cos(a), np.sin(a), 0], [0, 0, 0], [1, 0, 0], [2, 0, 0], [2.4, 0, 0]])
    roles = np.array([NODE_BOUNDARY, 0, 0, 0, NODE_BOUNDARY], np.int8)
    g = Grid(xyz=xyz, uv=xyz[:, :2], edges=[(0, 1), (2, 1), (2, 3), (4, 3)], faces=(),
             node_roles=roles, node_loops=np.where(roles > 0, 0, -1),
             boundary_t=np.where(roles > 0, 0.5, np.nan),
             edge_roles=np.full(4, EDGE_A, np.int8), edge_lines=np.full(4, 7), rod_length=1.0)
    sites = turning_sites(g)
    np.testing.assert_array_equal(sites["angle_deg"], turning_angles(g))
    by_node = {int(n): i for i, n in enumerate(sites["node"])}
    assert sorted(by_node) == [1, 2, 3]
    np.testing.assert_allclose(sites["angle_deg"][[by_node[1], by_node[2], by_node[3]]],
                               [30.0, 0.0, 0.0], atol=1e-9)
    assert sites["next_to_boundary"].tolist() == [by_node[k] in (by_node[1], by_node[3])
                                                  for k in sites["node"].tolist()]
    assert not sites["boundary_node"].any()
    assert (sites["role"] == EDGE_A).all() and (sites["line"] == 7).all()
    assert sites["cut_length"][by_node[1]] == pytest.approx(1.0)
    assert sites["cut_length"][by_node[3]] == pytest.approx(0.4)
    assert np.isnan(sites["cut_length"][by_node[2]])
    i = by_node[3]
    assert {int(sites["before"][i]), int(sites["after"][i])} == {2, 4}


def test_diagonal_lines_of_a_triangulated_lattice() -> None:
    k, size = 5, 6.0
    t = lattice_grid(plane(size, size), k).triangulate()
    assert diagonal_turning_angles(lattice_grid(plane(size, size), k)).size == 0
    straight = diagonal_turning_angles(t)
    # all diagonals run one way (u - v = const): 2k - 1 lines, k^2 diagonals
    assert straight.size == k * k - (2 * k - 1)
    assert straight.max() < 1e-5
    # shift the node at uv (0.4, 0.4) by e across its diagonal line (h = one cell)
    h, e = size / k, 0.12
    node = int(np.flatnonzero(np.all(np.isclose(t.uv, 0.4), axis=1))[0])
    xyz = t.xyz.copy()
    xyz[node, :2] += [e, -e]
    bent = np.sort(diagonal_turning_angles(t.with_positions(xyz, t.uv)))
    expected = np.degrees([np.arctan(e / h), np.arctan(e / h), 2 * np.arctan(e / h)])
    np.testing.assert_allclose(bent[-3:], expected, rtol=1e-9)
    assert bent[:-3].max() < 1e-5
    assert diagonal_turning_angles(t.with_positions(xyz, t.uv), max_turn_deg=10.0).size == (
        straight.size - 1)
    with pytest.raises(GridError):
        diagonal_turning_angles(t, max_turn_deg=0.0)


# ------------------------------------------------------------------ fidelity
def test_deviations_on_a_cylinder() -> None:
    radius = 2.0
    cyl = NurbsSurface.cylinder((0.0, 0.0, 0.0), radius, 3.0)
    tr = TrimmedSurface.from_uv(cyl, outer=NurbsCurve.polyline(
        [[0, 0], [1, 0], [1, 1], [0, 1]], closed=True))
    g = lattice_grid(cyl, 8)  # v = k/8: 45 degrees around the axis per member
    m = measure(g, tr)
    assert m["surface_deviation_max"] < 1e-9
    assert m["boundary_deviation_max"] < 1e-9
    assert m["outside_nodes"] == 0
    # chords of 45 degrees: the sagitta of the circumferential members
    assert m["midpoint_deviation_max"] == pytest.approx(radius * (1 - np.cos(np.pi / 8)),
                                                        rel=1e-9)
    # lift one interior node radially by 5 cm; slide a boundary node off its curve
    xyz = g.xyz.copy()
    interior = int(np.flatnonzero(g.node_roles == NODE_INTERIOR)[10])
    xyz[interior, :2] *= (radius + 0.05) / radius
    moved = g.with_positions(xyz, g.uv)
    m2 = measure(moved, tr)
    assert m2["surface_deviation_max"] == pytest.approx(0.05, rel=1e-9)
    # a side node of the bottom circle (u = 0) at half-way round, lifted 0.3 m up the
    # surface: 0.3 m from its boundary curve, still on the surface
    side = int(np.flatnonzero((g.node_roles == 1) & np.isclose(g.uv[:, 0], 0.0)
                              & np.isclose(g.uv[:, 1], 0.5))[0])
    uv2 = g.uv.copy()
    uv2[side, 0] = 0.1
    m3 = measure(g.with_positions(cyl.evaluate(uv2), uv2), tr)
    assert m3["boundary_deviation_max"] == pytest.approx(0.3, rel=1e-9)
    assert m3["surface_deviation_max"] < 1e-9


def test_outside_nodes_of_a_circular_trim() -> None:
    s = freeform_surface()
    tr = TrimmedSurface.from_uv(s, outer=NurbsCurve.circle((0.5, 0.5), 0.4))
    g = lattice_grid(s, 6)  # the square lattice sticks out of the circle
    uv = g.uv
    outside = np.linalg.norm(uv - 0.5, axis=1) > 0.4 + 1e-9
    assert measure(g, tr)["outside_nodes"] == int(outside.sum())


# ------------------------------------------------------------------ measure
def test_measure_returns_every_measure_as_plain_numbers() -> None:
    s = freeform_surface()
    tr = rectangle_trimmed(s)
    g = lattice_grid(s, 6, jitter=0.2, seed=3)
    m = measure(g, tr)
    assert CONTRACT_KEYS | FIDELITY_KEYS <= set(m)
    for key, value in m.items():
        assert type(value) in (int, float), key
    assert m["joints"] == g.n_nodes
    assert m["delta"] == pytest.approx(delta(g))
    angles = turning_angles(g)
    assert m["turning_p95_deg"] == pytest.approx(np.percentile(angles, 95))
    assert m["turning_max_deg"] >= m["turning_p95_deg"] >= m["turning_mean_deg"] > 0
    bare = measure(g)
    assert CONTRACT_KEYS <= set(bare) and not (FIDELITY_KEYS & set(bare))


def test_fidelity_needs_no_relaxation_module() -> None:
    """The closest points of measure() come from gridkit.nurbs alone: measuring a grid with
    its fidelity measures loads no relaxation code (checked in a fresh interpreter)."""
    import subprocess
    import sys
    from pathlib import Path

    here = str(Path(__file__).parent)
    code = (
        "import sys\n"
        f"sys.path.insert(0, {here!r})\n"
        "from lattice import freeform_surface, lattice_grid, rectangle_trimmed\n"
        "from gridkit.metrics import measure\n"
        "s = freeform_surface()\n"
        "m = measure(lattice_grid(s, 4), rectangle_trimmed(s))\n"
        "assert m['surface_deviation_max'] < 1e-9 and m['boundary_deviation_max'] < 1e-9\n"
        "assert m['midpoint_deviation_max'] > 1e-4\n"
        "print(sorted(k for k in sys.modules if k.startswith('gridkit.relax')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


def test_verified_maximum_equals_verifying_every_point() -> None:
    """_verified_max verifies points in decreasing order of their local bound and stops
    early; whatever the verification lowers, its result is the maximum of the verified
    distances over all points (and it verified only a few points when bounds are tight)."""
    from gridkit.metrics import _verified_max

    rng = np.random.default_rng(5)
    for trial in range(50):
        local = rng.uniform(0, 1, 300)
        factor = np.where(rng.uniform(size=300) < 0.3 * (trial % 3),
                          rng.uniform(0, 1, 300), 1.0)
        verified = local * factor  # never above the local bound
        seen: list[int] = []

        def verify(i, verified=verified, seen=seen):
            seen.extend(np.atleast_1d(i).tolist())
            return verified[i]

        assert _verified_max(local, verify) == verified.max()
        if trial % 3 == 0:  # nothing lowered: the first batch settles it
            assert len(seen) == 8


def test_boundary_deviation_at_a_polyline_corner() -> None:
    """A boundary node moved off its loop near a corner of the rectangle loop: its distance
    to the loop's 3D curve is to the corner, on the other side of the loop's seam."""
    s = freeform_surface()
    tr = rectangle_trimmed(s)
    g = lattice_grid(s, 6)
    corner = int(np.flatnonzero(np.all(np.isclose(g.uv, 0.0), axis=1))[0])
    uv = g.uv.copy()
    xyz = g.xyz.copy()
    xyz[corner] += np.array([-0.3, -0.4, 0.0])  # outside the corner, in plan
    moved = g.with_positions(xyz, uv)
    m = measure(moved, tr)
    assert m["boundary_deviation_max"] == pytest.approx(0.5, rel=1e-9)


# ------------------------------------------------------------------ validity
def test_validity_names_a_node_lying_on_a_member_and_no_other() -> None:
    # nodes 1 and 5 hang below the members 0-2 and 3-4 on members of their own: node 1 on
    # member 0-2 (a T-junction in the plane), node 5 1e-6 m below 3-4 (far beyond the
    # 1e-9 tolerance of the uv size)
    from gridkit.metrics import validity

    def on_members(xyz: np.ndarray) -> list:
        grid = _chain_grid(xyz, [(0, 2), (1, 6), (3, 4), (5, 7), (0, 3), (2, 4)])
        return [(v.nodes, v.members, v.message) for v in validity(grid).violations
                if "lies on member" in v.message]

    xyz = np.array([[0.0, 0.0, 0], [1.0, 0.0, 0], [2.0, 0.0, 0], [0.0, 2.0, 0],
                    [2.0, 2.0, 0], [1.0, 2.0 - 1e-6, 0], [1.0, -1.0, 0], [1.0, 1.0, 0]])
    found = on_members(xyz)
    assert [(nodes, members) for nodes, members, _ in found] == [((1, 0, 2), (0,))]
    assert found[0][2] == "node 1 (1, 0, 0) lies on member 0 (0-2), which it is not an end of"
    xyz[1, 1] = -1e-6   # moved off the member by 1e-6 m: no longer on it
    assert on_members(xyz) == []
    xyz[5, 1] = 2.0     # and node 5 onto member 3-4
    assert [(nodes, members) for nodes, members, _ in on_members(xyz)] == [((5, 3, 4), (2,))]


def test_validity_checks_only_the_kinds_asked() -> None:
    # the relaxation example's grid breaks the contract where its limits are raised: faces
    # (every quad corner under 89 deg) and node spacing (a merge tolerance of 0.9 l); a check
    # of some kinds gives the full check's violations of those kinds, in its order, and no
    # other
    from gridkit.cases import builtin_surface
    from gridkit.generation import generate
    from gridkit.metrics import VALIDITY_KINDS, validity

    roof = builtin_surface("relaxation_example")
    grid = generate(roof, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
    strict = {"min_quad_angle_deg": 89, "merge_tolerance": 0.45}
    full = validity(grid, roof, **strict)
    assert full.counts["face_angle"] > 0 and full.counts["node_distance"] > 0
    for kinds in [("face_angle", "face_area"), ("node_distance",), ("member_crossing",
                                                                     "outside"), VALIDITY_KINDS]:
        part = validity(grid, roof, kinds=kinds, **strict)
        assert part.violations == tuple(v for v in full.violations if v.kind in kinds)
        assert part.valid == (not any(full.counts[k] for k in kinds))
    assert validity(grid, roof, kinds="face_angle", **strict).counts["face_angle"] \
        == full.counts["face_angle"]
    with pytest.raises(GridError, match=r"unknown validity kind\(s\) 'faces'; the kinds are "
                                        r"face_angle, face_area, "):
        validity(grid, roof, kinds=("faces", "face_area"))


@pytest.mark.parametrize("name", ["crescent", "stadium", "round_hole"])
def test_leave_depth_is_the_sampled_distance_from_the_domain(name: str) -> None:
    """leave_depth measures, in metres by each member's scale, the largest distance of its 33
    samples outside the domain from the sampled polygon: here against shapely's distance of
    every sample, for members from loop points in every direction, some far outside."""
    import shapely

    from gridkit.cases import builtin_surface
    from gridkit.metrics import _CROSSING_SAMPLES, leave_depth

    trimmed = builtin_surface(name)
    (u0, u1), (v0, v1) = trimmed.surface.domain
    span = max(u1 - u0, v1 - v0)
    rng = np.random.default_rng(7)
    loops = np.concatenate([trimmed.loop_uv(k) for k in range(len(trimmed.loops))])
    a = loops[rng.integers(0, loops.shape[0], 1500)]
    reach = span * rng.choice([0.003, 0.02, 0.1], a.shape[0])[:, None]
    b = np.clip(a + rng.normal(size=a.shape) * reach, (u0, v0), (u1, v1))
    xa, xb = trimmed.surface.evaluate(a), trimmed.surface.evaluate(b)
    depth = leave_depth(trimmed, a, b, xa, xb)
    t = np.linspace(0.0, 1.0, _CROSSING_SAMPLES)[None, :, None]
    samples = ((1.0 - t) * a[:, None] + t * b[:, None]).reshape(-1, 2)
    gap = np.where(trimmed.contains(samples), 0.0,
                   shapely.distance(shapely.points(samples), trimmed.polygon()))
    per_metre = np.linalg.norm(b - a, axis=1) / np.linalg.norm(xb - xa, axis=1)
    expected = gap.reshape(a.shape[0], -1).max(axis=1) / per_metre
    assert np.count_nonzero(expected > 0) > 200
    np.testing.assert_allclose(depth, expected, rtol=1e-9, atol=1e-12 * span)
