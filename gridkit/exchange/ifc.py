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

GlobalIds are derived from the grid's coordinates and topology (keyed hashes of each entity's
name, :func:`global_ids`), so writing the same grid twice gives the same ids; the file's
header has the time of writing. The file is ISO 10303-21 text written here, checked by parsing
it with ifcopenshell (``ifcopenshell.file.from_string``) before it is written; the tests read
it back and run ifcopenshell's validator (attributes and the schema's WHERE rules) on it.
Coordinates are written at full double precision (``repr``).
"""

from __future__ import annotations

import hashlib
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

__all__ = ["MEMBER_DIAMETER", "WALL_THICKNESS", "check_section", "global_ids", "ifc_jobs"]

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
    gridkit.errors.ExchangeError: wall_thickness must be less than half the member_diameter ...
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


#: the standard base-64 alphabet -> the IFC GlobalId alphabet ("0-9A-Za-z_$")
_IFC_BASE64 = str.maketrans(
    "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/",
    "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz_$")


def global_ids(seed: bytes, names: Sequence[str]) -> dict[str, str]:
    """Name -> IFC GlobalId (22 characters): the 128-bit keyed BLAKE2b hash of the name,
    in the IFC's base-64 (buildingSMART's GUID compression, as ``ifcopenshell.guid.compress``,
    for all names at once: two zero bytes before each hash make 24 base-64 characters of which
    the last 22 are the id).

    Examples
    --------
    >>> ids = global_ids(b"grid", ["member 0", "member 1"])
    >>> [len(v) for v in ids.values()], ids["member 0"] != ids["member 1"]
    ([22, 22], True)
    """
    import base64

    raw = b"".join(b"\0\0" + hashlib.blake2b(name.encode(), digest_size=16, key=seed).digest()
                   for name in names)
    text = base64.b64encode(raw).decode("ascii").translate(_IFC_BASE64)
    return {name: text[24 * k + 2:24 * k + 24] for k, name in enumerate(names)}


def _grid_seed(grid: Grid) -> bytes:
    """A key from the grid's coordinates and topology (the same grid gives the same ids)."""
    digest = hashlib.sha256()
    for arr in (grid.xyz, grid.edges, grid.edge_roles):
        digest.update(np.ascontiguousarray(arr).tobytes())
    return digest.digest()[:32]


_FIXED_NAMES = ("project", "site", "building", "project/site", "site/building",
                "analysis model", "model/building", "members in building", "member profiles",
                "analysis member profiles", "analysis model items")
_MEMBER_NAMES = ("member {k}", "member {k} properties", "member {k} pset",
                 "analysis member {k}", "member {k} end i", "member {k} end j",
                 "member {k} analysis")


def _real(x: float) -> str:
    """A REAL of ISO 10303-21 (a point in the mantissa, ``E`` for the exponent), exact."""
    text = repr(float(x))
    mantissa, _, exponent = text.partition("e")
    if "." not in mantissa:
        mantissa += "."
    return mantissa + ("E" + exponent if exponent else "")


def _text(value: str) -> str:
    if not value.isascii():  # pragma: no cover - gridkit writes ASCII names only
        raise ExchangeError(f"IFC text must be ASCII here, got {value!r}")
    return "'" + value.replace("\\", "\\\\").replace("'", "''") + "'"


def _point(p: Any) -> str:
    return "IFCCARTESIANPOINT((" + ",".join(_real(c) for c in p) + "))"


def _direction(d: Any) -> str:
    return "IFCDIRECTION((" + ",".join(_real(c) for c in d) + "))"


class _Entities:
    """The DATA section: ``add(entity)`` appends ``#k=ENTITY(...);`` and returns ``#k``."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def add(self, entity: str) -> str:
        self.lines.append(f"#{len(self.lines) + 1}={entity};")
        return f"#{len(self.lines)}"


def _refs(items: Sequence[str]) -> str:
    return "(" + ",".join(items) + ")"


def _step_text(grid: Grid, diameter: float, thickness: float) -> str:
    """The grid as IFC4 (module notes) in ISO 10303-21 text."""
    import datetime

    import ifcopenshell

    from gridkit import __version__

    names = [*_FIXED_NAMES, *(f"node {k}" for k in range(grid.n_nodes)),
             *(form.format(k=k) for k in range(grid.n_edges) for form in _MEMBER_NAMES)]
    ids = global_ids(_grid_seed(grid), names)

    def gid(name: str) -> str:
        return "'" + ids[name] + "'"

    e = _Entities()
    add = e.add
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

    origin = add(f"IFCAXIS2PLACEMENT3D({add(_point((0.0, 0.0, 0.0)))},$,$)")
    context = add(f"IFCGEOMETRICREPRESENTATIONCONTEXT($,'Model',3,{_real(1e-9)},{origin},$)")
    body, axis, reference = (
        add(f"IFCGEOMETRICREPRESENTATIONSUBCONTEXT('{name}','Model',*,*,*,*,{context},$,"
            f".{view}.,$)")
        for name, view in (("Body", "MODEL_VIEW"), ("Axis", "GRAPH_VIEW"),
                           ("Reference", "GRAPH_VIEW")))
    units = [add(f"IFCSIUNIT(*,.{kind}.,$,.{name}.)")
             for kind, name in (("LENGTHUNIT", "METRE"), ("AREAUNIT", "SQUARE_METRE"),
                                ("VOLUMEUNIT", "CUBIC_METRE"), ("PLANEANGLEUNIT", "RADIAN"))]
    project = add(f"IFCPROJECT({gid('project')},$,'gridkit grid',$,$,$,$,({context}),"
                  f"{add('IFCUNITASSIGNMENT(' + _refs(units) + ')')})")
    site_place = add(f"IFCLOCALPLACEMENT($,{origin})")
    site = add(f"IFCSITE({gid('site')},$,'site',$,$,{site_place},$,$,.ELEMENT.,$,$,$,$,$)")
    building_place = add(f"IFCLOCALPLACEMENT({site_place},{origin})")
    building = add(f"IFCBUILDING({gid('building')},$,'gridshell',$,$,{building_place},$,$,"
                   f".ELEMENT.,$,$,$)")
    add(f"IFCRELAGGREGATES({gid('project/site')},$,$,$,{project},({site}))")
    add(f"IFCRELAGGREGATES({gid('site/building')},$,$,$,{site},({building}))")

    name = _text(f"CHS {diameter * 1000:g}x{thickness * 1000:g}")
    profile = add(f"IFCCIRCLEHOLLOWPROFILEDEF(.AREA.,{name},$,{_real(diameter / 2)},"
                  f"{_real(thickness)})")
    profile_set = add(f"IFCMATERIALPROFILESET({name},$,"
                      f"({add(f'IFCMATERIALPROFILE({name},$,$,{profile},$,$)')}),$)")
    usage = add(f"IFCMATERIALPROFILESETUSAGE({profile_set},5,$)")  # 5: the centroid
    up = add(_direction((0.0, 0.0, 1.0)))
    start = add(_point((0.0, 0.0, 0.0)))

    # the analysis model: one vertex per node, shared by connections and member edges
    shared = add(f"IFCLOCALPLACEMENT($,{origin})")
    model = add(f"IFCSTRUCTURALANALYSISMODEL({gid('analysis model')},$,'gridkit grid',$,$,"
                f".LOADING_3D.,$,$,$,{shared})")
    add(f"IFCRELSERVICESBUILDINGS({gid('model/building')},$,$,$,{model},({building}))")
    node_points = [add(_point(p)) for p in xyz.tolist()]
    vertices = [add(f"IFCVERTEXPOINT({p})") for p in node_points]
    connections = []
    for k, vertex in enumerate(vertices):
        rep = add(f"IFCTOPOLOGYREPRESENTATION({reference},'Reference','Vertex',({vertex}))")
        shape = add(f"IFCPRODUCTDEFINITIONSHAPE($,$,({rep}))")
        connections.append(add(f"IFCSTRUCTURALPOINTCONNECTION({gid(f'node {k}')},$,"
                               f"'node {k}',$,$,{shared},{shape},$,$)"))

    members, analytic = [], []
    for k, ((i, j), role, line, length) in enumerate(zip(edges.tolist(), roles, lines,
                                                         lengths.tolist(), strict=True)):
        normal = add(_direction(normals[k]))
        frame = add(f"IFCAXIS2PLACEMENT3D({node_points[i]},{add(_direction(directions[k]))},"
                    f"{normal})")
        place = add(f"IFCLOCALPLACEMENT({building_place},{frame})")
        centre = add(f"IFCPOLYLINE(({start},{add(_point((0.0, 0.0, length)))}))")
        centre_rep = add(f"IFCSHAPEREPRESENTATION({axis},'Axis','Curve3D',({centre}))")
        solid = add(f"IFCEXTRUDEDAREASOLID({profile},$,{up},{_real(length)})")
        solid_rep = add(f"IFCSHAPEREPRESENTATION({body},'Body','SweptSolid',({solid}))")
        shape = add(f"IFCPRODUCTDEFINITIONSHAPE($,$,({centre_rep},{solid_rep}))")
        description = _text(f"{EDGE_ROLE_LABELS[role]}, line {line}")
        member = add(f"IFCMEMBER({gid(f'member {k}')},$,'member {k}',{description},$,{place},"
                     f"{shape},'{k}',.MEMBER.)")
        members.append(member)
        values = (add(f"IFCPROPERTYSINGLEVALUE('role',$,IFCLABEL("
                      f"{_text(EDGE_ROLE_NAMES[role])}),$)"),
                  add(f"IFCPROPERTYSINGLEVALUE('line',$,IFCINTEGER({line}),$)"),
                  add(f"IFCPROPERTYSINGLEVALUE('length',$,IFCPOSITIVELENGTHMEASURE("
                      f"{_real(length)}),$)"))
        properties = add(f"IFCPROPERTYSET({gid(f'member {k} properties')},$,'gridkit_member',"
                         f"$,{_refs(values)})")
        add(f"IFCRELDEFINESBYPROPERTIES({gid(f'member {k} pset')},$,$,$,({member}),"
            f"{properties})")
        edge = add(f"IFCEDGE({vertices[i]},{vertices[j]})")
        edge_rep = add(f"IFCTOPOLOGYREPRESENTATION({reference},'Reference','Edge',({edge}))")
        edge_shape = add(f"IFCPRODUCTDEFINITIONSHAPE($,$,({edge_rep}))")
        curve = add(f"IFCSTRUCTURALCURVEMEMBER({gid(f'analysis member {k}')},$,'member {k}',$,"
                    f"$,{shared},{edge_shape},.RIGID_JOINED_MEMBER.,{normal})")
        analytic.append(curve)
        for end, node in (("i", i), ("j", j)):
            add(f"IFCRELCONNECTSSTRUCTURALMEMBER({gid(f'member {k} end {end}')},$,$,$,{curve},"
                f"{connections[node]},$,$,$,$)")
        add(f"IFCRELASSIGNSTOPRODUCT({gid(f'member {k} analysis')},$,$,$,({curve}),$,{member})")
    add(f"IFCRELCONTAINEDINSPATIALSTRUCTURE({gid('members in building')},$,$,$,"
        f"{_refs(members)},{building})")
    if members:
        add(f"IFCRELASSOCIATESMATERIAL({gid('member profiles')},$,$,$,{_refs(members)},"
            f"{usage})")
        add(f"IFCRELASSOCIATESMATERIAL({gid('analysis member profiles')},$,$,$,"
            f"{_refs(analytic)},{profile_set})")
    add(f"IFCRELASSIGNSTOGROUP({gid('analysis model items')},$,$,$,"
        f"{_refs([*connections, *analytic])},$,{model})")
    stamp = datetime.datetime.now().replace(microsecond=0).isoformat()
    header = ("ISO-10303-21;\nHEADER;\n"
              "FILE_DESCRIPTION(('ViewDefinition [CoordinationView]'),'2;1');\n"
              f"FILE_NAME('',{_text(stamp)},(''),(''),"
              f"{_text('IfcOpenShell ' + ifcopenshell.version)},"
              f"{_text('gridkit ' + __version__)},'');\n"
              "FILE_SCHEMA(('IFC4'));\nENDSEC;\nDATA;\n")
    return header + "\n".join(e.lines) + "\nENDSEC;\nEND-ISO-10303-21;\n"


def _write_ifc(grid: Grid, target: str, diameter: float, thickness: float) -> None:
    """The ISO 10303-21 text of :func:`_step_text`, checked by parsing it with ifcopenshell,
    then written (building the entities through ifcopenshell's Python API took about 0.1 ms an
    attribute, 15 s for British Museum case 1's 4,788 members; parsing the text takes about a
    tenth of that, and ifcopenshell's own writer would add three times as much again)."""
    ifcopenshell = require("ifcopenshell", "cad", "IFC export")
    text = _step_text(grid, diameter, thickness)
    try:
        ifcopenshell.file.from_string(text)
    except Exception as err:  # pragma: no cover - the text is gridkit's own
        raise ExchangeError(f"ifcopenshell cannot parse the IFC written ({err})") from err
    with open(target, "w", encoding="ascii", newline="\n") as handle:
        handle.write(text)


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
