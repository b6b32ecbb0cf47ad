"""The one table of exchange formats: suffixes, what each carries, its reader and writer.

Every other list of formats in gridkit is derived from :data:`FORMATS`: the suffixes
:func:`gridkit.exchange.write` and :func:`gridkit.exchange.read_surface` accept, the
``[output] formats`` and ``surface.file`` suffixes of a case file, the designer's Export and
``gridkit formats``.

Adding an export format is one writer and one :class:`Format` entry here. A writer is a
function ``writer(grid, path, surface, **options) -> jobs``: it returns the files to write as
``(target, produce)`` pairs, ``produce(temporary_path)`` writing one file's content, and
:func:`gridkit._atomic.write_files` writes them all or none. ``options`` are the format's own
keyword arguments (the ``options`` of :class:`Format`, with their defaults), passed through
:func:`gridkit.exchange.write` and a case file's ``[output.<name>]`` table.

Examples
--------
>>> from gridkit.exchange.formats import FORMATS, format_for
>>> [f.name for f in FORMATS]
['step', 'iges', 'brep', '3dm', 'ifc', 'stl', 'obj', 'dxf', 'csv', 'json']
>>> format_for("roof.STP", "write").name, format_for("roof.stp", "write").extra
('step', 'cad')
>>> sorted(format_for("roof.3dm", "read").carries)
['members', 'nodes', 'surface']
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from gridkit.errors import ExchangeError
from gridkit.exchange import dxf, ifc, mesh, occ, rhino, tables
from gridkit.exchange._paths import as_path

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.trim import TrimmedSurface

__all__ = ["CAD_SUFFIXES", "CONTENTS", "FORMATS", "READ_FORMATS", "SURFACE_SUFFIXES",
           "WRITE_FORMATS", "Format", "as_path", "format_for"]

#: what an exchange file can carry: the design surface (a trimmed NURBS face), the members,
#: the nodes, the faces (panels) of the grid
CONTENTS: tuple[str, ...] = ("surface", "members", "nodes", "faces")

#: ``writer(grid, path, surface, **options) -> [(target, produce), ...]``
Writer = Callable[..., "Sequence[Job]"]
#: ``reader(path, face, **selection) -> TrimmedSurface``
Reader = Callable[..., "TrimmedSurface"]


@dataclass(frozen=True)
class Format:
    """One exchange format.

    Attributes
    ----------
    name : str
        Short name (``"step"``), also the name in a case file's ``[output] formats``.
    suffixes : tuple of str
        File suffixes, lower case, the usual one first (``(".step", ".stp")``).
    label : str
        Name in messages (``"STEP"``).
    carries : frozenset of str
        What a file gridkit writes holds, a subset of :data:`CONTENTS` (``"surface"`` when
        the design surface is given, ``write(..., surface=)``).
    description : str
        The layout in words.
    write : callable or None
        The writer (see the module notes), None for a format gridkit only reads.
    read : callable or None
        ``read(path, face, **selection) -> TrimmedSurface``, None for a format gridkit only
        writes.
    selects : tuple of str
        The keyword choices of a face the reader takes besides ``face`` (``("layer",
        "name")`` for .3dm).
    faces : callable or None
        ``faces(path) -> list`` of the file's faces (index, kind, area, ...), for readable
        formats: what ``face=`` chooses from.
    options : mapping
        The writer's keyword options and their defaults.
    check_options : callable or None
        ``check_options(**options)`` raises an ExchangeError (one line, no file named) for
        values the writer would refuse; a case file's ``[output.<name>]`` is checked with it
        before any work.
    extra : str or None
        The optional extra whose package the format needs (``"cad"``), None for the core.
    module : str or None
        That package's module, imported (through :func:`gridkit._extras.require`) before
        reading or writing, so a missing extra is one line naming it.
    """

    name: str
    suffixes: tuple[str, ...]
    label: str
    carries: frozenset[str]
    description: str
    write: Writer | None = None
    read: Reader | None = None
    selects: tuple[str, ...] = ()
    faces: Callable[..., Any] | None = None
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    check_options: Callable[..., Any] | None = None
    extra: str | None = None
    module: str | None = None

    @property
    def surface(self) -> bool:
        """Whether a written file can carry the design surface (``write(..., surface=)``)."""
        return "surface" in self.carries


_WIREFRAME = frozenset({"surface", "members", "nodes"})

#: every exchange format, in the order of the docs
FORMATS: tuple[Format, ...] = (
    Format("step", (".step", ".stp"), "STEP", _WIREFRAME,
           "AP214: the members as one wireframe of edges on shared vertices (named by role), "
           "the nodes, the design surface as a trimmed B-spline face",
           write=occ.step_jobs, read=occ.read_trimmed, faces=occ.list_faces, extra="cad",
           module="OCP"),
    Format("iges", (".iges", ".igs"), "IGES", _WIREFRAME,
           "the members as lines grouped by role (no shared vertices), the nodes, the design "
           "surface as a trimmed B-spline face",
           write=occ.iges_jobs, read=occ.read_trimmed, faces=occ.list_faces, extra="cad",
           module="OCP"),
    Format("brep", (".brep",), "BREP", _WIREFRAME,
           "one Open CASCADE compound: the members by role with shared vertices, the nodes, "
           "the design surface as a trimmed B-spline face",
           write=occ.brep_jobs, read=occ.read_trimmed, faces=occ.list_faces, extra="cad",
           module="OCP"),
    Format("3dm", (".3dm",), "Rhino .3dm", _WIREFRAME,
           "Rhino 7 model in metres: a layer per role with one line per member (user strings "
           "member, node_i, node_j, role, line, length), the nodes as points, the design "
           "surface as a trimmed Brep face",
           write=rhino.rhino_jobs, read=rhino.read_trimmed, selects=("layer", "name"),
           faces=rhino.list_faces, extra="cad", module="rhino3dm"),
    Format("ifc", (".ifc",), "IFC", frozenset({"members", "nodes"}),
           "IFC4 in metres: project, site, building; one IfcMember per member (axis and a "
           "circular hollow section swept along it); an IfcStructuralAnalysisModel with an "
           "IfcStructuralPointConnection per node and an IfcStructuralCurveMember per member",
           write=ifc.ifc_jobs,
           options=MappingProxyType({"member_diameter": ifc.MEMBER_DIAMETER,
                                     "wall_thickness": ifc.WALL_THICKNESS}),
           check_options=ifc.check_section,
           extra="cad", module="ifcopenshell"),
    Format("stl", (".stl",), "STL", frozenset({"faces"}),
           "binary STL of the triangulated faces (metres)", write=mesh.stl_jobs),
    Format("obj", (".obj",), "OBJ", frozenset({"nodes", "faces"}),
           "the nodes as vertices and the faces as polygons (1-based, metres)",
           write=mesh.obj_jobs),
    Format("dxf", (".dxf",), "DXF", frozenset({"members", "nodes"}),
           "R2010: the members as 3D lines on a layer per role, the nodes as points (metres)",
           write=dxf.dxf_jobs, extra="cad", module="ezdxf"),
    Format("csv", (".csv",), "CSV", frozenset({"members", "nodes"}),
           "two tables beside each other: <stem>_nodes.csv (gridkit.nodes/1) and "
           "<stem>_members.csv (gridkit.members/1)",
           write=tables.csv_jobs),
    Format("json", (".json",), "JSON", frozenset({"members", "nodes", "faces"}),
           "the grid as gridkit.grid/1 JSON (lossless)", write=tables.json_jobs),
)

_BY_SUFFIX: Mapping[str, Format] = MappingProxyType(
    {suffix: f for f in FORMATS for suffix in f.suffixes})

#: suffix -> format name, for reading
READ_FORMATS: Mapping[str, str] = MappingProxyType(
    {s: f.name for s, f in _BY_SUFFIX.items() if f.read is not None})
#: suffix -> format name, for writing
WRITE_FORMATS: Mapping[str, str] = MappingProxyType(
    {s: f.name for s, f in _BY_SUFFIX.items() if f.write is not None})
#: the suffixes of the CAD formats (those that carry a trimmed surface, in and out)
CAD_SUFFIXES: tuple[str, ...] = tuple(s for s, f in _BY_SUFFIX.items() if f.surface)
#: the suffixes a surface can be read from (a case file's ``surface.file``)
SURFACE_SUFFIXES: tuple[str, ...] = tuple(READ_FORMATS)


def format_for(path: str | PathLike[str], mode: str) -> Format:
    """The format of ``path`` by its suffix (case-insensitive), for ``mode`` "read" or "write".

    Raises
    ------
    ExchangeError
        An unknown suffix, listing the valid ones.
    """
    path = Path(path)
    table = READ_FORMATS if mode == "read" else WRITE_FORMATS
    suffix = path.suffix.lower()
    if suffix not in table:
        valid = ", ".join(sorted(table))
        raise ExchangeError(
            f"cannot {mode} '{path}': unknown extension {path.suffix or '(none)'!r}; "
            f"valid extensions are {valid}"
        )
    return _BY_SUFFIX[suffix]
