"""IFC out (issue 15): an IFC4 file with one IfcMember per member and an analysis model of the
nodes and members, read back with ifcopenshell (counts, coordinates, every member's length)."""

from __future__ import annotations

import numpy as np
import pytest

ifcopenshell = pytest.importorskip("ifcopenshell")

from gridkit import exchange  # noqa: E402
from gridkit.cases import builtin_surface  # noqa: E402
from gridkit.errors import ExchangeError  # noqa: E402
from gridkit.exchange import ifc  # noqa: E402
from gridkit.generation import generate  # noqa: E402


@pytest.fixture(scope="module")
def grid():
    roof = builtin_surface("round_hole")
    return generate(roof, [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 5.0,
                    pattern="triangle")


def _local_to_global(placement) -> np.ndarray:
    """The 4 x 4 matrix of an IfcLocalPlacement chain (each Axis2Placement3D: location, z
    axis, x axis)."""
    matrix = np.eye(4)
    while placement is not None:
        rel = placement.RelativePlacement
        z = np.array(rel.Axis.DirectionRatios if rel.Axis else (0, 0, 1.0), float)
        x = np.array(rel.RefDirection.DirectionRatios if rel.RefDirection else (1.0, 0, 0))
        z /= np.linalg.norm(z)
        x -= np.dot(x, z) * z
        x /= np.linalg.norm(x)
        local = np.eye(4)
        local[:3, 0], local[:3, 1], local[:3, 2] = x, np.cross(z, x), z
        local[:3, 3] = rel.Location.Coordinates
        matrix = local @ matrix
        placement = placement.PlacementRelTo
    return matrix


def test_ifc_reads_back_with_counts_coordinates_and_lengths(grid, tmp_path):
    (path,) = exchange.write(grid, tmp_path / "grid.ifc")
    f = ifcopenshell.open(str(path))
    assert f.schema == "IFC4"
    # the hierarchy, in metres
    (project,) = f.by_type("IfcProject")
    (length_unit,) = [u for u in project.UnitsInContext.Units if u.UnitType == "LENGTHUNIT"]
    assert (length_unit.Name, length_unit.Prefix) == ("METRE", None)
    (site,) = f.by_type("IfcSite")
    (building,) = f.by_type("IfcBuilding")
    aggregates = {(r.RelatingObject.is_a(), tuple(o.is_a() for o in r.RelatedObjects))
                  for r in f.by_type("IfcRelAggregates")}
    assert aggregates == {("IfcProject", ("IfcSite",)), ("IfcSite", ("IfcBuilding",))}
    members = f.by_type("IfcMember")
    assert len(members) == grid.n_edges
    (contained,) = f.by_type("IfcRelContainedInSpatialStructure")
    assert contained.RelatingStructure == building and len(contained.RelatedElements) == len(
        members)
    # every member: at node i, its axis towards node j, its body as long as the member
    lengths = grid.edge_lengths()
    by_tag = {int(m.Tag): m for m in members}
    assert sorted(by_tag) == list(range(grid.n_edges))
    for k, member in by_tag.items():
        i, j = grid.edges[k]
        matrix = _local_to_global(member.ObjectPlacement)
        axis, body = member.Representation.Representations
        assert (axis.RepresentationIdentifier, body.RepresentationIdentifier) == ("Axis",
                                                                                  "Body")
        a, b = (np.array(p.Coordinates) for p in axis.Items[0].Points)
        ends = (matrix @ np.r_[a, 1])[:3], (matrix @ np.r_[b, 1])[:3]
        np.testing.assert_allclose(ends[0], grid.xyz[i], atol=1e-6)
        np.testing.assert_allclose(ends[1], grid.xyz[j], atol=1e-6)
        (solid,) = body.Items
        assert abs(solid.Depth - lengths[k]) < 1e-6
        assert np.allclose(solid.ExtrudedDirection.DirectionRatios, (0, 0, 1))
        role = ("family_a", "family_b", "boundary", "diagonal")[grid.edge_roles[k]]
        assert member.Description == f"{role}, line {grid.edge_lines[k]}"
    # the section: one CHS of the default size
    (profile,) = f.by_type("IfcCircleHollowProfileDef")
    assert (profile.Radius, profile.WallThickness) == (ifc.MEMBER_DIAMETER / 2,
                                                       ifc.WALL_THICKNESS)
    # properties: role, line, length
    for rel in f.by_type("IfcRelDefinesByProperties"):
        (member,) = rel.RelatedObjects
        values = {p.Name: p.NominalValue.wrappedValue
                  for p in rel.RelatingPropertyDefinition.HasProperties}
        k = int(member.Tag)
        assert values["length"] == pytest.approx(lengths[k], abs=1e-12)
        assert values["line"] == grid.edge_lines[k]
        assert values["role"] == ("a", "b", "boundary", "diagonal")[grid.edge_roles[k]]


def test_ifc_analysis_model_has_the_nodes_and_members(grid, tmp_path):
    (path,) = exchange.write(grid, tmp_path / "grid.ifc")
    f = ifcopenshell.open(str(path))
    (model,) = f.by_type("IfcStructuralAnalysisModel")
    assert model.PredefinedType == "LOADING_3D"
    connections = f.by_type("IfcStructuralPointConnection")
    curves = f.by_type("IfcStructuralCurveMember")
    assert (len(connections), len(curves)) == (grid.n_nodes, grid.n_edges)
    (group,) = f.by_type("IfcRelAssignsToGroup")
    assert group.RelatingGroup == model
    assert set(group.RelatedObjects) == set(connections) | set(curves)
    xyz = {}
    for c in connections:
        (rep,) = c.Representation.Representations
        (vertex,) = rep.Items
        xyz[int(c.Name.split()[1])] = np.array(vertex.VertexGeometry.Coordinates)
    assert sorted(xyz) == list(range(grid.n_nodes))
    np.testing.assert_allclose(np.array([xyz[k] for k in range(grid.n_nodes)]), grid.xyz,
                               atol=1e-6)
    vertex_of = {c.Representation.Representations[0].Items[0]: int(c.Name.split()[1])
                 for c in connections}
    lengths = grid.edge_lengths()
    connected: dict[int, set[int]] = {}
    for rel in f.by_type("IfcRelConnectsStructuralMember"):
        k = int(rel.RelatingStructuralMember.Name.split()[1])
        connected.setdefault(k, set()).add(int(rel.RelatedStructuralConnection.Name.split()[1]))
    for curve in curves:
        k = int(curve.Name.split()[1])
        (edge,) = curve.Representation.Representations[0].Items
        ends = (vertex_of[edge.EdgeStart], vertex_of[edge.EdgeEnd])
        assert ends == tuple(grid.edges[k].tolist())  # the connections' own vertices
        length = np.linalg.norm(np.subtract(edge.EdgeEnd.VertexGeometry.Coordinates,
                                            edge.EdgeStart.VertexGeometry.Coordinates))
        assert abs(length - lengths[k]) < 1e-6
        assert connected[k] == set(grid.edges[k].tolist())
        assert curve.PredefinedType == "RIGID_JOINED_MEMBER"
        axis = np.array(curve.Axis.DirectionRatios)
        member_dir = grid.xyz[grid.edges[k, 1]] - grid.xyz[grid.edges[k, 0]]
        assert abs(np.dot(axis, member_dir)) < 1e-9 * lengths[k]
    assigned = {r.RelatingProduct.Tag: r.RelatedObjects[0].Name
                for r in f.by_type("IfcRelAssignsToProduct")}
    assert assigned == {str(k): f"member {k}" for k in range(grid.n_edges)}


def test_ifc_section_options_and_stable_ids(grid, tmp_path):
    (a,) = exchange.write(grid, tmp_path / "a.ifc", member_diameter=0.2, wall_thickness=0.01)
    (b,) = exchange.write(grid, tmp_path / "b.ifc", member_diameter=0.2, wall_thickness=0.01)
    fa, fb = ifcopenshell.open(str(a)), ifcopenshell.open(str(b))
    (profile,) = fa.by_type("IfcCircleHollowProfileDef")
    assert (profile.Radius, profile.WallThickness, profile.ProfileName) == (0.1, 0.01,
                                                                           "CHS 200x10")
    ids_a = [e.GlobalId for e in fa.by_type("IfcRoot")]
    assert len(set(ids_a)) == len(ids_a)  # unique
    assert ids_a == [e.GlobalId for e in fb.by_type("IfcRoot")]  # the same grid, the same ids
    other = generate(builtin_surface("round_hole"),
                     [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 6.0)
    (c,) = exchange.write(other, tmp_path / "c.ifc")
    assert not set(ids_a) & {e.GlobalId for e in ifcopenshell.open(str(c)).by_type("IfcRoot")}


@pytest.mark.parametrize(("options", "message"), [
    ({"diameter": 0.1}, "IFC has no option diameter; its options: member_diameter, "
                        "wall_thickness"),
    ({"member_diameter": -0.1}, "member_diameter must be a positive length in metres, got -0.1"),
    ({"wall_thickness": "thin"}, "wall_thickness must be a length in metres (a number), got str"),
    ({"member_diameter": 0.1, "wall_thickness": 0.05},
     "wall_thickness must be less than half the member_diameter (0.05 m), got 0.05 m"),
])
def test_bad_ifc_options_are_one_line_and_write_nothing(grid, tmp_path, options, message):
    with pytest.raises(ExchangeError) as err:
        exchange.write(grid, tmp_path / "grid.ifc", **options)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not list(tmp_path.iterdir())
    with pytest.raises(ExchangeError, match="STL has no option member_diameter; its options: "
                                            "none"):
        exchange.write(grid, tmp_path / "grid.stl", member_diameter=0.1)


def test_ifc_is_valid_ifc4_with_its_express_rules(tmp_path):
    """ifcopenshell's validator: every entity's attributes and the schema's WHERE rules."""
    import ifcopenshell.validate

    small = generate(builtin_surface("relaxation_example"),
                     [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 6.0, pattern="triangle")
    (path,) = exchange.write(small, tmp_path / "small.ifc", member_diameter=0.05,
                             wall_thickness=0.004)
    f = ifcopenshell.open(str(path))
    logger = ifcopenshell.validate.json_logger()
    ifcopenshell.validate.validate(f, logger, express_rules=True)
    assert logger.statements == []
    assert len(f.by_type("IfcMember")) == small.n_edges > 50


def test_global_ids_are_buildingsmarts_compression_of_the_hashes():
    """Against ifcopenshell.guid.compress of the same 128-bit hashes, and its expand."""
    import hashlib

    import ifcopenshell.guid

    names = [f"member {k}" for k in range(300)] + ["project", "site"]
    ids = ifc.global_ids(b"seed", names)
    for name in names:
        digest = hashlib.blake2b(name.encode(), digest_size=16, key=b"seed").hexdigest()
        assert ids[name] == ifcopenshell.guid.compress(digest)
        assert ifcopenshell.guid.expand(ids[name]) == digest
    assert len(set(ids.values())) == len(names)
