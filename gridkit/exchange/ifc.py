"""IFC4 through ifcopenshell (the ``cad`` extra): the grid as BIM members and an analysis model.

ifcopenshell is imported inside functions, so ``import gridkit.exchange`` stays light; a
missing ``cad`` extra is one line naming it.

:func:`ifc_jobs` writes one IFC4 file (STEP physical file, ``.ifc``), lengths in metres:

- the spatial hierarchy ``IfcProject`` (units: metre, square and cubic metre, radian) ->
  ``IfcSite`` -> ``IfcBuilding``, each placed at the origin, related by ``IfcRelAggregates``;
- one ``IfcMember`` per member (grid edge), contained in the building
  (``IfcRelContainedInSpatialStructure``), named ``member <id>`` (``Tag`` the id of
  ``members.csv``), placed at node i with its local z axis towards node j; its shape is an
  ``Axis`` representation (an ``IfcPolyline`` from node i to node j) and a ``Body``
  representation: an ``IfcExtrudedAreaSolid`` of one shared ``IfcCircleHollowProfileDef``
  (outer diameter ``member_diameter``, wall ``wall_thickness``, defaults
  :data:`MEMBER_DIAMETER` and :data:`WALL_THICKNESS`: a CHS 114.3 x 6.3) swept along the
  member over its length. The profile is also the members' ``IfcMaterialProfileSet``
  (``IfcMaterialProfileSetUsage`` on the members). A property set ``gridkit_member`` carries
  ``role`` (:data:`gridkit.grid.EDGE_ROLE_NAMES`), ``line`` and ``length`` (m); the
  ``Description`` is the role label and line (``family_a, line 3``);
- an ``IfcStructuralAnalysisModel`` (``LOADING_3D``, serving the building through
  ``IfcRelServicesBuildings``) grouping one ``IfcStructuralPointConnection`` per node (a
  topology representation of one ``IfcVertexPoint`` at the node) and one
  ``IfcStructuralCurveMember`` per member (``RIGID_JOINED_MEMBER``, an ``IfcEdge`` between the
  vertices of its two nodes, shared with the connections), each member related to its two
  connections by ``IfcRelConnectsStructuralMember`` and assigned to its ``IfcMember`` by
  ``IfcRelAssignsToProduct``.

GlobalIds are derived from the grid's coordinates and topology (name-based UUIDs), so writing
the same grid twice gives the same ids; the file's header has the time of writing.
Coordinates are written at full double precision.
"""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._extras import require
from gridkit.errors import ExchangeError
from gridkit.grid import EDGE_ROLE_LABELS, EDGE_ROLE_NAMES

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["MEMBER_DIAMETER", "WALL_THICKNESS", "check_section", "ifc_jobs"]

#: default outer diameter of the members' circular hollow section (m)
MEMBER_DIAMETER = 0.1143
#: default wall thickness of the members' circular hollow section (m)
WALL_THICKNESS = 0.0063


def check_section(member_diameter: Any = MEMBER_DIAMETER,
                  wall_thickness: Any = WALL_THICKNESS) -> tuple[float, float]:
    """Validated (outer diameter, wall thickness) of the members' section, in metres.

    Raises
    ------
    ExchangeError
        A value that is not a positive length, or a wall of half the diameter or more.

    Examples
    --------
    >>> check_section(0.2, 0.01)
    (0.2, 0.01)
    >>> check_section(0.1, 0.05)
    Traceback (most recent call last):
    ...
    gridkit.errors.ExchangeError: wall_thickness must be less than half the member_diameter (0.05 m), got 0.05 m
    """
    values = []
    for name, value in (("member_diameter", member_diameter),
                        ("wall_thickness", wall_thickness)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                             np.floating)):
            raise ExchangeError(f"{name} must be a length in metres (a number), got "
                                f"{type(value).__name__}")
        x = float(value)
        if not (np.isfinite(x) and x > 0):
            raise ExchangeError(f"{name} must be a positive length in metres, got {value!r}")
        values.append(x)
    diameter, thickness = values
    if not thickness < diameter / 2:
        raise ExchangeError(f"wall_thickness must be less than half the member_diameter "
                            f"({diameter / 2:g} m), got {thickness:g} m")
    return diameter, thickness


def _perpendicular(direction: np.ndarray) -> np.ndarray:
    """Unit vectors (k, 3) perpendicular to unit ``direction (k, 3)``: global z made
    perpendicular, or global x for (nearly) vertical directions."""
    up = np.tile([0.0, 0.0, 1.0], (len(direction), 1))
    up[np.abs(direction[:, 2]) > 0.9] = [1.0, 0.0, 0.0]
    out = up - np.sum(up * direction, axis=1, keepdims=True) * direction
    return out / np.linalg.norm(out, axis=1, keepdims=True)


class _Ids:
    """Name-based GlobalIds from the grid's content (the same grid gives the same ids)."""

    def __init__(self, grid: Grid) -> None:
        import ifcopenshell.guid

        digest = hashlib.sha256()
        for arr in (grid.xyz, grid.edges, grid.edge_roles):
            digest.update(np.ascontiguousarray(arr).tobytes())
        self._space = uuid.UUID(bytes=digest.digest()[:16])
        self._compress = ifcopenshell.guid.compress

    def __call__(self, name: str) -> str:
        return self._compress(uuid.uuid5(self._space, name).hex)


def _write_ifc(grid: Grid, target: str, diameter: float, thickness: float) -> None:
    ifcopenshell = require("ifcopenshell", "cad", "IFC export")
    f = ifcopenshell.file(schema="IFC4")
    gid = _Ids(grid)
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.int64).reshape(-1, 2)
    roles = np.asarray(grid.edge_roles).tolist()
    lines = np.asarray(grid.edge_lines).tolist()
    vectors = xyz[edges[:, 1]] - xyz[edges[:, 0]]
    lengths = np.linalg.norm(vectors, axis=1)
    if np.any(lengths <= 0):
        k = int(np.flatnonzero(lengths <= 0)[0])
        raise ExchangeError(f"member {k} has zero length; IFC members need a length")
    directions = vectors / lengths[:, None]
    normals = _perpendicular(directions)

    def point(p: Any) -> Any:
        return f.createIfcCartesianPoint(tuple(float(c) for c in p))

    def direction(d: Any) -> Any:
        return f.createIfcDirection(tuple(float(c) for c in d))

    origin = f.createIfcAxis2Placement3D(point((0.0, 0.0, 0.0)), None, None)
    context = f.createIfcGeometricRepresentationContext(None, "Model", 3, 1e-9, origin, None)
    body = f.createIfcGeometricRepresentationSubContext("Body", "Model", None, None, None, None,
                                                        context, None, "MODEL_VIEW", None)
    axis = f.createIfcGeometricRepresentationSubContext("Axis", "Model", None, None, None, None,
                                                        context, None, "GRAPH_VIEW", None)
    reference = f.createIfcGeometricRepresentationSubContext(
        "Reference", "Model", None, None, None, None, context, None, "GRAPH_VIEW", None)
    units = f.createIfcUnitAssignment([
        f.createIfcSIUnit(None, "LENGTHUNIT", None, "METRE"),
        f.createIfcSIUnit(None, "AREAUNIT", None, "SQUARE_METRE"),
        f.createIfcSIUnit(None, "VOLUMEUNIT", None, "CUBIC_METRE"),
        f.createIfcSIUnit(None, "PLANEANGLEUNIT", None, "RADIAN")])
    project = f.createIfcProject(gid("project"), None, "gridkit grid", None, None, None, None,
                                 [context], units)
    site_place = f.createIfcLocalPlacement(None, origin)
    site = f.createIfcSite(gid("site"), None, "site", None, None, site_place, None, None,
                           "ELEMENT", None, None, None, None, None)
    building_place = f.createIfcLocalPlacement(site_place, origin)
    building = f.createIfcBuilding(gid("building"), None, "gridshell", None, None,
                                   building_place, None, None, "ELEMENT", None, None, None)
    f.createIfcRelAggregates(gid("project/site"), None, None, None, project, [site])
    f.createIfcRelAggregates(gid("site/building"), None, None, None, site, [building])

    profile_name = f"CHS {diameter * 1000:g}x{thickness * 1000:g}"
    profile = f.createIfcCircleHollowProfileDef("AREA", profile_name, None, diameter / 2,
                                                thickness)
    profile_set = f.createIfcMaterialProfileSet(
        profile_name, None, [f.createIfcMaterialProfile(profile_name, None, None, profile,
                                                        None, None)], None)
    usage = f.createIfcMaterialProfileSetUsage(profile_set, 5, None)  # 5: the centroid
    up = direction((0.0, 0.0, 1.0))
    start = point((0.0, 0.0, 0.0))

    # the analysis model: one vertex per node, shared by connections and member edges
    shared = f.createIfcLocalPlacement(None, origin)
    model = f.createIfcStructuralAnalysisModel(gid("analysis model"), None, "gridkit grid",
                                               None, None, "LOADING_3D", None, None, None,
                                               shared)
    f.createIfcRelServicesBuildings(gid("model/building"), None, None, None, model,
                                    [building])
    node_points = [point(p) for p in xyz]
    vertices = [f.createIfcVertexPoint(p) for p in node_points]
    connections = []
    for k, vertex in enumerate(vertices):
        shape = f.createIfcProductDefinitionShape(None, None, [f.createIfcTopologyRepresentation(
            reference, "Reference", "Vertex", [vertex])])
        connections.append(f.createIfcStructuralPointConnection(
            gid(f"node {k}"), None, f"node {k}", None, None, shared, shape, None, None))

    members, analytic = [], []
    for k, ((i, j), role, line, length) in enumerate(zip(edges.tolist(), roles, lines,
                                                         lengths.tolist(), strict=True)):
        label = EDGE_ROLE_LABELS[role]
        normal = direction(normals[k])
        place = f.createIfcLocalPlacement(building_place, f.createIfcAxis2Placement3D(
            node_points[i], direction(directions[k]), normal))
        centre_line = f.createIfcShapeRepresentation(
            axis, "Axis", "Curve3D", [f.createIfcPolyline([start, point((0.0, 0.0, length))])])
        solid = f.createIfcShapeRepresentation(
            body, "Body", "SweptSolid", [f.createIfcExtrudedAreaSolid(profile, None, up,
                                                                       length)])
        member = f.createIfcMember(gid(f"member {k}"), None, f"member {k}",
                                   f"{label}, line {line}", None, place,
                                   f.createIfcProductDefinitionShape(None, None,
                                                                     [centre_line, solid]),
                                   str(k), "MEMBER")
        members.append(member)
        properties = f.createIfcPropertySet(gid(f"member {k} properties"), None,
                                            "gridkit_member", None, [
            f.createIfcPropertySingleValue("role", None,
                                           f.createIfcLabel(EDGE_ROLE_NAMES[role]), None),
            f.createIfcPropertySingleValue("line", None, f.createIfcInteger(line), None),
            f.createIfcPropertySingleValue("length", None,
                                           f.createIfcPositiveLengthMeasure(length), None)])
        f.createIfcRelDefinesByProperties(gid(f"member {k} pset"), None, None, None, [member],
                                          properties)
        edge_shape = f.createIfcProductDefinitionShape(None, None, [
            f.createIfcTopologyRepresentation(reference, "Reference", "Edge",
                                              [f.createIfcEdge(vertices[i], vertices[j])])])
        curve = f.createIfcStructuralCurveMember(gid(f"analysis member {k}"), None,
                                                 f"member {k}", None, None, shared,
                                                 edge_shape, "RIGID_JOINED_MEMBER", normal)
        analytic.append(curve)
        for end, node in (("i", i), ("j", j)):
            f.createIfcRelConnectsStructuralMember(gid(f"member {k} end {end}"), None, None,
                                                   None, curve, connections[node], None, None,
                                                   None, None)
        f.createIfcRelAssignsToProduct(gid(f"member {k} analysis"), None, None, None, [curve],
                                       None, member)
    f.createIfcRelContainedInSpatialStructure(gid("members in building"), None, None, None,
                                              members, building)
    if members:
        f.createIfcRelAssociatesMaterial(gid("member profiles"), None, None, None, members,
                                         usage)
        f.createIfcRelAssociatesMaterial(gid("analysis member profiles"), None, None, None,
                                         analytic, profile_set)
    f.createIfcRelAssignsToGroup(gid("analysis model items"), None, None, None,
                                 [*connections, *analytic], None, model)
    f.write(target, format=".ifc")


def ifc_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None, *,
             member_diameter: float = MEMBER_DIAMETER,
             wall_thickness: float = WALL_THICKNESS) -> Sequence[Job]:
    """The ``.ifc`` writer (module notes); ``member_diameter`` and ``wall_thickness`` (m) set
    the circular hollow section."""
    try:
        diameter, thickness = check_section(member_diameter, wall_thickness)
    except ExchangeError as err:
        raise ExchangeError(f"cannot write '{path}': {err}") from err
    return [(path, lambda temporary: _write_ifc(grid, temporary, diameter, thickness))]
