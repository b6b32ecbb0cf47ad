"""The one table of exchange formats: suffixes, what each carries, its reader and writer.

Every other list of formats in gridkit is derived from :data:`FORMATS`: the suffixes
:func:`gridkit.exchange.write` and :func:`gridkit.exchange.read_surface` accept, the
``[output] formats`` and ``surface.file`` suffixes of a case file, the designer's Export.

Adding an export format is one writer and one :class:`Format` entry here. A writer is a
function ``writer(grid, path, surface) -> jobs``: it returns the files to write as
``(target, produce)`` pairs, ``produce(temporary_path)`` writing one file's content, and
:func:`gridkit._atomic.write_files` writes them all or none.

Examples
--------
>>> from gridkit.exchange.formats import FORMATS, format_for
>>> [f.name for f in FORMATS]
['step', 'iges', 'brep', 'stl', 'obj', 'dxf', 'csv', 'json']
>>> format_for("roof.STP", "write").name, format_for("roof.stp", "write").extra
('step', 'cad')
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

from gridkit.errors import ExchangeError
from gridkit.exchange import dxf, mesh, occ, tables
from gridkit.exchange._paths import as_path

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["CAD_SUFFIXES", "FORMATS", "READ_FORMATS", "SURFACE_SUFFIXES", "WRITE_FORMATS",
           "Format", "as_path", "format_for"]

#: ``writer(grid, path, surface) -> [(target, produce), ...]``
Writer = Callable[["Grid", Path, "TrimmedSurface | None"], "Sequence[Job]"]
#: ``reader(path, face) -> TrimmedSurface``
Reader = Callable[[Path, "int | None"], "TrimmedSurface"]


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
    carries : str
        What a file of this format holds, in words.
    write : callable or None
        The writer (see the module notes), None for a format gridkit only reads.
    read : callable or None
        ``read(path, face) -> TrimmedSurface``, None for a format gridkit only writes.
    surface : bool
        Whether the file can carry the design surface (``write(..., surface=)``).
    extra : str or None
        The optional extra whose package the format needs (``"cad"``), None for the core.
    module : str or None
        That package's module, imported (through :func:`gridkit._extras.require`) before
        reading or writing, so a missing extra is one line naming it.
    """

    name: str
    suffixes: tuple[str, ...]
    label: str
    carries: str
    write: Writer | None = None
    read: Reader | None = None
    surface: bool = False
    extra: str | None = None
    module: str | None = None


#: every exchange format, in the order of the docs
FORMATS: tuple[Format, ...] = (
    Format("step", (".step", ".stp"), "STEP",
           "members as one wireframe of edges on shared vertices (named by role), the nodes, "
           "optionally the design surface as a trimmed B-spline face; read: a trimmed face",
           write=occ.step_jobs, read=occ.read_trimmed, surface=True, extra="cad",
           module="OCP"),
    Format("iges", (".iges", ".igs"), "IGES",
           "members as lines grouped by role (no shared vertices), the nodes, optionally the "
           "design surface; read: a trimmed face",
           write=occ.iges_jobs, read=occ.read_trimmed, surface=True, extra="cad",
           module="OCP"),
    Format("brep", (".brep",), "BREP",
           "one compound: members by role with shared vertices, the nodes, optionally the "
           "design surface; read: a trimmed face",
           write=occ.brep_jobs, read=occ.read_trimmed, surface=True, extra="cad",
           module="OCP"),
    Format("stl", (".stl",), "STL", "binary STL of the triangulated faces (metres)",
           write=mesh.stl_jobs),
    Format("obj", (".obj",), "OBJ", "nodes and polygonal faces (1-based, metres)",
           write=mesh.obj_jobs),
    Format("dxf", (".dxf",), "DXF",
           "members as 3D lines on a layer per role, nodes as points (R2010, metres)",
           write=dxf.dxf_jobs, extra="cad", module="ezdxf"),
    Format("csv", (".csv",), "CSV",
           "two tables beside each other: <stem>_nodes.csv and <stem>_members.csv",
           write=tables.csv_jobs),
    Format("json", (".json",), "JSON", "the grid as gridkit.grid/1 JSON (lossless)",
           write=tables.json_jobs),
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
