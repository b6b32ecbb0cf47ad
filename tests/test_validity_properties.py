"""Property tests of the grid validity contract (issue 13): random trimmed roofs (:mod:`roofs`:
polynomial and rational surfaces, uneven parametrisations, holes near each other, near the
outline and smaller than a cell, quad and triangle, one or two guides) through ``generate`` and,
for some, ``relax``.

Every grid that comes back is checked against the contract (:func:`gridkit.metrics.validity`) by
the test itself, not by trusting the report: the report must equal the check, a grid that breaks
it must come with a GridValidityWarning naming the first spot (never silent), and no kind of
breach may occur at all: the whole contract holds on every grid that comes back, generated or
relaxed (slivers and flat faces, ``face_angle``, ``face_area``, ``member_angle``; loops or nodes
joined to nothing, ``disconnected``; loops framed out of order, ``loop_order``; nodes or members
outside the domain or across a loop, ``outside``, ``loop_crossing``; nodes closer than the merge
tolerance, ``node_distance``; members crossing, ``member_crossing``). What generation cannot
frame it refuses in one line (a hole too small, a tight spot, a shallow crossing where the
grid would break the contract). Earlier versions only required some kinds to be
reported (small corners of cut cells at shallow crossings in the triangle pattern; a relaxed
loop member's chord past a curved loop, two nodes sliding together, members at a node
closing up): ``scripts/validity_campaign.py`` on seeds 8000-8199 (600 roofs, with the fair
relaxation) and these examples now meet the whole contract. Hypothesis draws
the roofs (derandomized, so CI sees the same examples every run); each example is small (25-50
cells) to keep the 500+ examples to a few minutes on two cores.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from roofs import HOLE_MODES, OUTLINES, SHAPES, random_roof

from gridkit.errors import GridkitError
from gridkit.generation import generate
from gridkit.grid import EDGE_A, EDGE_B, NODE_INTERIOR
from gridkit.metrics import GridValidityWarning, validity
from gridkit.relaxation import relax

_SETTINGS = {"deadline": None, "derandomize": True, "database": None,
             "suppress_health_check": [HealthCheck.too_slow]}

roofs = st.builds(
    dict,
    seed=st.integers(0, 2**31 - 1),
    shape=st.sampled_from(SHAPES),
    rational=st.sampled_from(["", "weights", "reparam"]),
    outline=st.sampled_from(OUTLINES),
    holes=st.lists(st.sampled_from(HOLE_MODES), max_size=4).map(tuple),
    guides=st.sampled_from([1, 2, 2]),
    pattern=st.sampled_from(["quad", "triangle"]),
    curved=st.booleans(),
    sketched=st.booleans(),
    cells=st.floats(25.0, 50.0),
)


def _run(knobs: dict, relaxed: bool):
    """(roof, generated grid, relaxed grid or None, validity warnings) or None for a roof
    refused (as input, or by generate / relax with one clear line)."""
    try:
        roof = random_roof(**knobs)
    except GridkitError:
        return None  # the random outline or hole itself is not a valid trimmed surface
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        try:
            grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
            after = relax(grid, roof.trimmed) if relaxed else None
        except GridkitError as exc:  # a refusal: one clear line, naming no internal key
            text = str(exc)
            assert "\n" not in text and text.strip()
            assert "control_points" not in text and "contains NaN" not in text
            return None
    return roof, grid, after, [w for w in seen if issubclass(w.category, GridValidityWarning)]


def _check_contract(roof, grid, validity_warnings) -> dict[str, int]:
    """Check one grid (see the module docstring); returns its breaches by kind."""
    checked = validity(grid, roof.trimmed)
    # the report is the contract, checked again here; never silent
    assert grid.report.validity.valid == checked.valid
    assert [v.message for v in grid.report.validity.violations] == \
        [v.message for v in checked.violations]
    if not checked.valid:
        assert any(checked.violations[0].message in str(w.message) for w in validity_warnings)
    # the parts of the contract a user sees first, spelled out: on the surface, inside
    xyz, uv = np.asarray(grid.xyz), np.asarray(grid.uv)
    np.testing.assert_allclose(roof.trimmed.surface.evaluate(uv), xyz, atol=1e-6)
    interior = np.asarray(grid.node_roles) == NODE_INTERIOR
    assert roof.trimmed.contains(uv[interior]).all()
    return {k: n for k, n in checked.counts.items() if n}


@settings(max_examples=400, **_SETTINGS)
@given(knobs=roofs)
def test_generated_grids_meet_the_contract(knobs):
    out = _run(knobs, relaxed=False)
    if out is not None:
        roof, grid, _, seen = out
        breaches = _check_contract(roof, grid, seen)
        assert not breaches, f"{roof.description}: {grid.report.validity.summary()}"


@settings(max_examples=100, **_SETTINGS)
@given(knobs=roofs)
def test_relaxed_grids_meet_the_contract(knobs):
    """The relaxed grid of a valid generated grid meets the whole contract, as reported: the
    fair guard holds quad corners at the contract's 20 deg, members from crossing, nodes off
    members and cut pieces within the contract's depth of the domain."""
    out = _run(knobs, relaxed=True)
    if out is not None:
        roof, grid, after, seen = out
        before = _check_contract(roof, grid, seen)
        after_breaches = _check_contract(roof, after, seen)
        assert not before and not after_breaches, \
            f"{roof.description}: {after.report.validity.summary()}"


@pytest.mark.parametrize("pattern", ["quad", "triangle"])
def test_a_hole_inside_one_cell_is_joined_to_the_grid(pattern):
    """The hole smaller than a cell: its ring is framed and joined to the face around it
    (members run to its nodes), and no member crosses it."""
    roof = random_roof(7, shape="dome", rational="", outline="domain", holes=("tiny",),
                       guides=2, pattern=pattern, curved=False, sketched=False, cells=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, pattern)
    hole = np.flatnonzero(np.asarray(grid.node_loops) == 1)
    assert hole.size >= 3
    edges = np.asarray(grid.edges)
    joined = np.isin(edges[:, 0], hole) ^ np.isin(edges[:, 1], hole)
    assert joined.sum() >= 2  # members from the grid to the hole's nodes
    assert validity(grid, roof.trimmed).valid


@pytest.mark.parametrize("seed, rational", [(8075, "weights")])
def test_a_cut_cell_no_rule_mends_gets_a_new_node(seed, rational, monkeypatch):
    """A roof of the campaign (a U outline, a hole near the outline and one near it,
    triangles) whose best split of one cut cell still breaks the contract where no mending
    rule applies: that cell gets one interior node joined by diagonals only, and the grid
    meets the contract (without the new node, and the flips after it, it does not)."""
    import gridkit.generation as generation
    from gridkit.grid import EDGE_DIAGONAL

    roof, grid, _ = _valid_triangle_grid_and_kept_cells(seed, rational)
    edges, roles = np.asarray(grid.edges), np.asarray(grid.edge_roles)
    interior = np.flatnonzero(np.asarray(grid.node_roles) == NODE_INTERIOR)
    only_diagonals = [i for i in interior
                      if np.all(roles[(edges == i).any(axis=1)] == EDGE_DIAGONAL)]
    assert len(only_diagonals) == 1
    assert all(len(f) == 3 for f in grid.faces)
    gaps = np.linalg.norm(np.asarray(grid.xyz) - np.asarray(grid.xyz)[only_diagonals[0]],
                          axis=1)
    assert np.sort(gaps)[1] >= 0.3 * grid.rod_length
    monkeypatch.setattr(generation, "_fan_bad_polygons", lambda grid, tri, *rest: tri)
    # (the flips across cells that follow, :func:`_split_and_flip`, mend this roof too)
    monkeypatch.setattr(generation, "_split_and_flip", lambda tri, *rest: tri)
    # (nor the last remedy, which keeps a cell of the quadrilateral grid unsplit)
    monkeypatch.setattr(generation, "_keep_cells", lambda tri, *rest: tri)
    plain = _generate_quietly(roof)
    assert not validity(plain, roof.trimmed).valid


def _campaign_roof(seed: int, rational: str):
    """The roof of ``scripts/validity_campaign.py --paired``: the seed's knobs with that
    surface kind."""
    import inspect

    first = random_roof(seed)
    accepted = inspect.signature(random_roof).parameters
    knobs = {k: v for k, v in first.knobs.items() if k in accepted and k != "seed"}
    return random_roof(seed, **{**knobs, "rational": rational})


@pytest.mark.parametrize("seed, rational", [(8048, "weights"), (8000, "reparam")])
def test_a_three_node_hole_ring_keeps_the_tolerance(seed, rational):
    """A hole inside one cell framed by three nodes, two of them merged or placed closer
    than the merge tolerance (0.249 l and 0.297 l in the campaign): the three are placed
    again a third of the loop apart, and the grid meets the contract."""
    roof = _campaign_roof(seed, rational)
    with warnings.catch_warnings():
        warnings.simplefilter("error", GridValidityWarning)
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
    assert validity(grid, roof.trimmed).valid
    loops = np.asarray(grid.node_loops)
    xyz = np.asarray(grid.xyz)
    small = [k for k in set(loops.tolist()) if k > 0 and (loops == k).sum() == 3]
    assert small
    for k in small:
        ring = xyz[loops == k]
        gaps = np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1)
        assert gaps.min() >= 0.3 * grid.rod_length


def _generate_quietly(roof):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)


@pytest.mark.parametrize("seed, rational", [(8039, "reparam"), (8053, "weights"),
                                            (8075, "reparam"), (8077, "weights")])
def test_triangles_flipped_across_cells_meet_the_contract(seed, rational, monkeypatch):
    """Roofs of the campaign whose triangles kept a corner of 2.6-9.8 deg after every
    remedy inside one cell (a hole's corner on a line, a line grazing the outline at a
    corner of a star): the flips of diagonals, cut pieces and lines through a node lying
    almost on them across cells give a grid that meets the contract, with no new node and
    every face a triangle; without the flips it does not."""
    import gridkit.generation as generation

    roof = _campaign_roof(seed, rational)
    assert roof.pattern == "triangle"
    with warnings.catch_warnings():
        warnings.simplefilter("error", GridValidityWarning)
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
    assert validity(grid, roof.trimmed).valid
    assert all(len(f) == 3 for f in grid.faces)
    monkeypatch.setattr(generation, "_split_and_flip", lambda tri, *rest: tri)
    # (nor the last remedy, which keeps a cell of the quadrilateral grid unsplit; nor the
    # refusal of a grid breaking the contract near guides crossing under 30 deg, which
    # 8053's 22.2 deg crossing would otherwise meet)
    monkeypatch.setattr(generation, "_keep_cells", lambda tri, *rest: tri)
    monkeypatch.setattr(generation, "_shallow_breach", lambda *args: "")
    plain = _generate_quietly(roof)
    assert plain.n_nodes == grid.n_nodes  # the flips add no node
    assert not validity(plain, roof.trimmed).valid


@pytest.mark.parametrize("seed, rational", [(8029, "weights"), (8061, "reparam")])
def test_a_long_member_of_a_bad_triangle_is_split(seed, rational, monkeypatch):
    """Roofs of the campaign whose bad triangles the flips alone do not mend (a fan of
    slivers at one corner of a long cell): a long member gets one new node, the flips run
    again, and the grid meets the contract with every new node at least the merge tolerance
    from every other; without the split it does not."""
    import gridkit.generation as generation

    roof = _campaign_roof(seed, rational)
    grid = _generate_quietly(roof)
    assert validity(grid, roof.trimmed).valid
    xyz = np.asarray(grid.xyz)
    gaps = np.linalg.norm(xyz[:, None] - xyz[None], axis=2) + np.eye(grid.n_nodes) * 1e9
    assert gaps.min() >= 0.3 * grid.rod_length
    monkeypatch.setattr(generation, "_split_member", lambda *args: None)
    # (nor the last remedy, which keeps a cell of the quadrilateral grid unsplit)
    monkeypatch.setattr(generation, "_keep_cells", lambda tri, *rest: tri)
    plain = _generate_quietly(roof)
    assert plain.n_nodes < grid.n_nodes
    assert not validity(plain, roof.trimmed).valid


def test_the_tip_of_a_thin_hole_is_its_own_corner(monkeypatch):
    """A thin lens-shaped hole (campaign seed 8000 on a weighted surface, quads) framed by
    three nodes, one at its tip where its two chords meet at 9 deg: that node becomes a
    corner of its loop (judged as the loop's own corner) and the grid meets the contract;
    without that rule it breaks it at the tip."""
    import gridkit.generation as generation
    from gridkit.grid import EDGE_BOUNDARY, NODE_CORNER

    roof = _campaign_roof(8000, "weights")
    assert roof.pattern == "quad"
    grid = _generate_quietly(roof)
    checked = validity(grid, roof.trimmed)
    assert checked.valid, checked.summary()
    tips = [v for v in checked.design_limits if v.kind == "member_angle" and v.value < 10]
    assert tips
    edges, roles = np.asarray(grid.edges), np.asarray(grid.edge_roles)
    for v in tips:
        node = v.nodes[0]
        assert grid.node_roles[node] == NODE_CORNER
        at = (edges == node).any(axis=1)
        assert at.sum() == 2 and np.all(roles[at] == EDGE_BOUNDARY)
    monkeypatch.setattr(generation._Mender, "_tip", lambda self, i, members: False)
    plain = _generate_quietly(roof)
    assert not validity(plain, roof.trimmed).valid


def _valid_triangle_grid_and_kept_cells(seed: int, rational: str):
    """(roof, grid, kept cells) of a campaign roof in the triangle pattern, generated with no
    validity warning and meeting the contract; the kept cells are its faces of 4+ nodes."""
    roof = _campaign_roof(seed, rational)
    assert roof.pattern == "triangle"
    with warnings.catch_warnings():
        warnings.simplefilter("error", GridValidityWarning)
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
    checked = validity(grid, roof.trimmed)
    assert checked.valid, checked.summary()
    return roof, grid, [f for f in grid.faces if len(f) > 3]


@pytest.mark.parametrize("seed, rational", [(8008, "weights"), (8040, "reparam"),
                                            (8079, "reparam"), (8081, "reparam"), (8082, "")])
def test_a_cell_no_split_of_which_meets_the_contract_is_kept(seed, rational, monkeypatch):
    """Campaign roofs (triangles) that came back breaking the contract after every remedy: a
    tiny hole's three-node ring whose arc bulges past both diagonals of the cell beside it
    (0.02-0.07 l outside the domain), or a cut cell whose every split leaves a corner under
    10 deg. That cell stays the quadrilateral grid's cell (judged at the contract's 20 deg
    for quadrilaterals), every other face a triangle, and the grid meets the contract;
    without that rule it does not (8040 reparam, whose guides cross at 16.1 deg, is then
    refused as a shallow crossing where the grid breaks the contract)."""
    import gridkit.generation as generation
    from gridkit.errors import GuideError

    roof, grid, kept = _valid_triangle_grid_and_kept_cells(seed, rational)
    assert len(kept) == 1
    on_loop = np.asarray(grid.node_roles) != NODE_INTERIOR
    assert on_loop[list(kept[0])].sum() >= 2  # a cell at a loop, not one inside the grid
    monkeypatch.setattr(generation, "_keep_cells", lambda tri, *rest: tri)
    if (seed, rational) == (8040, "reparam"):
        with pytest.raises(GuideError, match=r"cross at 16\.1 deg .* that a cell of four "
                           r"nodes needs .* breaks the contract there"):
            _generate_quietly(roof)
        return
    plain = _generate_quietly(roof)
    assert all(len(f) == 3 for f in plain.faces)
    assert not validity(plain, roof.trimmed).valid


@pytest.mark.parametrize("seed, rational", [(8070, ""), (8047, ""), (8010, "reparam"),
                                            (8066, "reparam")])
def test_a_gap_between_two_loops_is_framed_by_a_kept_cell(seed, rational, monkeypatch):
    """Campaign roofs (triangles) with two loops closer than the merge tolerance (a hole
    0.16-0.45 m from the outline or from another hole, a sharp corner 0.39 m from a hole)
    whose quadrilateral grid meets the contract, but every split of the cell across the gap
    crossed a loop or left a sliver, so the design was refused as a tight spot: the cell is
    kept unsplit and the grid meets the contract; without that rule the design is refused
    as before."""
    import gridkit.generation as generation

    roof, grid, kept = _valid_triangle_grid_and_kept_cells(seed, rational)
    assert 1 <= len(kept) <= 2
    monkeypatch.setattr(generation, "_keep_cells", lambda tri, *rest: tri)
    with pytest.raises(GridkitError, match=r"(comes|has a sharp corner at) .* less than the "
                       r"merge tolerance .* and the grid cannot frame the gap"):
        _generate_quietly(roof)


def test_a_triangle_grid_breaking_the_contract_at_a_shallow_crossing_is_refused(monkeypatch):
    """Campaign roof 8020 (reparametrised saddle, L outline, triangles): the guides cross at
    17.1 deg, under the contract's 20 deg for the cells of four nodes a triangle grid keeps
    whole, and the narrow arm's long cut cells kept corners of 2.5-9.4 deg after every
    remedy: an invalid grid (exit 3). It is refused in one line naming the crossing, the
    breach and the angle that would do; without the rule the grid breaks the contract, and
    the same roof in the quad pattern is refused by the crossing alone."""
    import gridkit.generation as generation
    from gridkit.errors import GuideError

    roof = _campaign_roof(8020, "reparam")
    assert roof.pattern == "triangle"
    with pytest.raises(GuideError, match=r"^the guide-lines cross at 17\.1 deg .* under the 20 "
                       r"deg that a cell of four nodes needs .* and the grid breaks the "
                       r"contract there \(face \d+ has a corner of \d\.\d+ deg .*\): draw the "
                       r"two guides further apart in direction \(at least 30 deg\)$") as info:
        _generate_quietly(roof)
    assert "\n" not in str(info.value)
    with pytest.raises(GuideError, match=r"cross at 17\.1 deg .* under the 20 deg that a quad "
                       r"grid's faces need"):
        generate(roof.trimmed, list(roof.guides), roof.rod_length, "quad")
    monkeypatch.setattr(generation, "_shallow_breach", lambda *args: "")
    plain = _generate_quietly(roof)
    checked = validity(plain, roof.trimmed)
    assert not checked.valid and checked.counts["face_angle"] >= 1


def test_a_triangle_grid_breaking_the_contract_near_a_crossing_under_30_deg_is_refused(
        monkeypatch):
    """Campaign roof 8700 (wave with weights, blob outline, a tiny, a near and a free hole,
    triangles): the guides cross at 21.2-21.7 deg, above the contract's 20 deg but under the
    30 deg shallow-crossing warning, and a cell a hole cuts from one of their long rhombi
    kept corners of 15.1 and 24.8 deg beside two of 158 and 163 deg (each split leaves a
    corner under 9 deg): an invalid grid (exit 3). It is refused in one line naming the
    crossing, the breach and the 30 deg that would do; without the rule the grid breaks the
    contract at that cell."""
    import gridkit.generation as generation
    from gridkit.errors import GuideError

    roof = _campaign_roof(8700, "weights")
    assert roof.pattern == "triangle"
    with pytest.raises(GuideError, match=r"^the guide-lines cross at 2[01]\.\d deg on the "
                       r"surface near .* under 30 deg, where the loops cut the long rhombi "
                       r"into cells with corners sharper than theirs, and the grid breaks the "
                       r"contract there \(face \d+ has a corner of 15\.1 deg .*\): draw the "
                       r"two guides further apart in direction \(at least 30 deg\)$") as info:
        _generate_quietly(roof)
    assert "\n" not in str(info.value)
    assert float(re.search(r"cross at ([0-9.]+) deg", str(info.value)).group(1)) >= 20.0
    monkeypatch.setattr(generation, "_shallow_breach", lambda *args: "")
    plain = _generate_quietly(roof)
    checked = validity(plain, roof.trimmed)
    assert not checked.valid and checked.counts["face_angle"] == 1
    assert sum(checked.counts.values()) == 1


def test_guides_crossing_once_near_a_loop_are_measured_where_their_lines_meet():
    """Campaign roof 8862 with weights (saddle, the whole domain, triangles): the guides as
    smoothed run 13 deg apart in the flat plane, so each pair of lines crosses once, and no
    line of either family runs through a crossing; the crossing went unmeasured (no record,
    no warning) and the grid came back with a/b members of 5.6 l and one of 9.6 l. It is
    measured where members of both families meet (10.3 deg): the triangle pattern warns
    naming the angle and the longest member, the quad pattern is refused under its 20 deg."""
    from gridkit.errors import GuideError
    from gridkit.generation import GuideCrossingWarning, crossing_angles

    roof = _campaign_roof(8862, "weights")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, "triangle")
    crossing = grid.report.crossing
    assert crossing is not None and crossing["shallow"]
    assert 10.0 <= crossing["min_deg"] < 11.0
    assert crossing["longest_member_m"] > 5.0 * roof.rod_length
    shallow = [w for w in caught if issubclass(w.category, GuideCrossingWarning)]
    assert len(shallow) == 1
    assert re.search(r"cross at 10\.3 deg .* \(5\.6 l\) there", str(shallow[0].message))
    with pytest.raises(GuideError, match=r"cross at 10\.3 deg .* under the 20 deg that a quad "
                       r"grid's faces need"):
        generate(roof.trimmed, list(roof.guides), roof.rod_length, "quad")
    # where lines do run through crossings, those alone are measured: the same seed's
    # polynomial surface (other guides), whose lines cross at 62.7 deg
    plain = _campaign_roof(8862, "")
    quads = _generate_quietly(plain) if plain.pattern == "quad" else generate(
        plain.trimmed, list(plain.guides), plain.rod_length, "quad")
    angle, node = crossing_angles(quads)
    edges, roles = np.asarray(quads.edges), np.asarray(quads.edge_roles)
    for family in (EDGE_A, EDGE_B):
        count = np.bincount(edges[roles == family].ravel(), minlength=quads.n_nodes)
        assert (count[node] == 2).all()
    assert abs(angle.min() - 62.69) < 0.01


def test_the_relaxation_steps_back_until_its_new_spots_are_gone(monkeypatch):
    """Campaign roof 8862 with weights (triangles, guides crossing at 10.3 deg, a fan of
    members of 5-10 l at two loop nodes): the fair relaxation left members 8-9 deg apart at
    nodes whose generated members were 11.5-12 deg apart. The final clean-up moves those
    spots' nodes back toward their input places, widening by a ring of neighbours where a
    round helps neither; the first round mended three spots and two came back one ring out,
    which four rounds did not reach and eight do: the relaxed grid meets the contract."""
    import gridkit.relaxation as relaxation

    roof = _campaign_roof(8862, "weights")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
    assert validity(grid, roof.trimmed).valid

    def relaxed_quietly():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GridValidityWarning)
            return relax(grid, roof.trimmed)

    after = relaxed_quietly()
    assert validity(after, roof.trimmed).valid and after.report.validity.valid
    moved = int(re.search(r"(\d+) nodes moved back toward the input", after.report.message)[1])
    assert 0 < moved < grid.n_nodes  # not the input handed back whole
    monkeypatch.setattr(relaxation, "_STEP_BACK_ROUNDS", 4)
    fewer = relaxed_quietly()
    assert fewer.report.validity.counts["member_angle"] >= 1


def test_a_three_node_ring_with_a_tip_corner_is_respaced():
    """Campaign roof 9398 reparametrised (barrel, star outline, a tiny thin hole, triangles):
    the tiny hole's three-node ring had its tip made a corner of the loop (its two loop
    members met under the member angle) and two other nodes 0.072 l apart, which the
    respacing of three-node rings left alone for the corner: an invalid grid (exit 3). Placed
    a third of the loop from the corner the two would be 0.299 l apart, under the 0.3 l
    tolerance, so the three are placed as on a ring without a corner (the tip a corner no
    more): the grid meets the contract."""
    roof = _campaign_roof(9398, "reparam")
    grid = _generate_quietly(roof)
    assert validity(grid, roof.trimmed).valid
    loops = np.asarray(grid.node_loops)
    sizes = np.bincount(loops[loops >= 0])
    tiny = int(np.flatnonzero(sizes == 3)[0])
    ring = np.asarray(grid.xyz)[loops == tiny]
    gaps = np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1)
    assert gaps.min() >= 0.3 * roof.rod_length


def test_a_cut_piece_across_a_tiny_hole_is_taken_out_with_its_cells(monkeypatch):
    """A hypothesis roof (rational dome, elliptic outline, a free and a tiny hole, triangles):
    after every other remedy a line member ending on the tiny hole's three-node ring ran
    0.024 l across the hole's arc (a loop crossing no diagonal caused). The two triangles
    beside it become one cell without it (:func:`gridkit.generation._across_line`, judged
    as a quadrilateral) and the grid meets the contract; without that remedy it does not."""
    import gridkit.generation as generation

    roof = random_roof(625, shape="dome", rational="weights", outline="ellipse",
                       holes=("free", "tiny"), guides=2, pattern="triangle", curved=True,
                       sketched=False, cells=33.5)
    grid = _generate_quietly(roof)
    assert validity(grid, roof.trimmed).valid

    def kept_at_the_tiny_hole(g):
        loops = np.asarray(g.node_loops)
        return [f for f in g.faces if len(f) == 4 and (loops[list(f)] == loops.max()).sum() == 2]

    monkeypatch.setattr(generation, "_across_line", lambda tri, member: [])
    plain = _generate_quietly(roof)
    checked = validity(plain, roof.trimmed)
    assert checked.counts["loop_crossing"] == 1 and checked.counts.get("face_angle", 0) == 0
    # the remedy's cell: one more four-node cell with two nodes of the tiny hole's ring
    assert len(kept_at_the_tiny_hole(grid)) == len(kept_at_the_tiny_hole(plain)) + 1


def test_a_breach_along_a_narrow_gap_is_refused_as_the_gap():
    """A hypothesis roof (reparametrised wave, L outline, a hole near the outline, triangles):
    the hole runs along the outline 0.26 m from it (the merge tolerance is 1.25 m) and the
    cell kept across the gap had a corner of 15.3 deg where the gap closes, two rod lengths
    from the gap's closest point: an invalid grid. A gap is the whole stretch where the two
    loops are closer than the tolerance, so the design is refused as that gap, in one line."""
    import re

    roof = random_roof(7110444, shape="wave", rational="reparam", outline="ell",
                       holes=("near_outline", "free", "free"), guides=2, pattern="triangle",
                       curved=True, sketched=False, cells=39.25)
    with pytest.raises(GridkitError, match=r"^the outline comes 0\.265 m from hole 1 near .* "
                       r"less than the merge tolerance 1\.25 m .* and the grid cannot frame the "
                       r"gap \(face \d+ has a corner of 15\.3 deg .*\): move the loops apart, or "
                       r"lower merge_tolerance to [\d.]+ or less$") as info:
        _generate_quietly(roof)
    text = str(info.value)
    assert "\n" not in text
    points = [np.array([float(c) for c in m.split(",")])
              for m in re.findall(r"\(([-\d.e]+, [-\d.e]+, [-\d.e]+)\)", text)]
    closest, breach = points[0], points[1]
    assert np.linalg.norm(breach - closest) > 1.5 * roof.rod_length  # beyond the old reach
