"""Exchange: trimmed NURBS surfaces in, grids out, in the formats of one registry.

:data:`FORMATS` (:mod:`gridkit.exchange.formats`) is the one table of formats: each suffix, what
the file carries, its reader and writer, the writer's options and the optional extra it needs.
:func:`write` picks the format by the path's suffix (case-insensitive) and writes atomically;
:func:`read_surface` reads a trimmed surface from STEP, IGES, BREP or Rhino .3dm.
``gridkit formats`` prints the table.

==================  =============================================  ============================
suffix              carries                                        written by
==================  =============================================  ============================
``.step``/``.stp``  members (one wireframe, shared vertices),      ``gridkit.exchange.occ``
                    nodes, optional design surface                 (``cad`` extra)
``.iges``/``.igs``  members as lines by role, nodes, surface       ``gridkit.exchange.occ``
``.brep``           members by role, nodes, surface                ``gridkit.exchange.occ``
``.3dm``            a layer per role (lines with user strings),    ``gridkit.exchange.rhino``
                    nodes as points, surface as a Brep             (``cad`` extra)
``.ifc``            IFC4 members (axis, hollow section), an        ``gridkit.exchange.ifc``
                    analysis model of nodes and members            (``cad`` extra)
``.stl``            triangulated faces (binary)                    ``gridkit.exchange.mesh``
``.obj``            nodes and polygonal faces                      ``gridkit.exchange.mesh``
``.dxf``            3D lines on a layer per role, points           ``gridkit.exchange.dxf``
                                                                   (``cad`` extra)
``.csv``            ``<stem>_nodes.csv`` + ``<stem>_members.csv``  ``gridkit.exchange.tables``
``.json``           ``Grid.to_json()`` (``gridkit.grid/1``)        ``gridkit.exchange.tables``
==================  =============================================  ============================

The details of each layout are in the writer's module. Importing this package is light (numpy
only); OCP, rhino3dm, ifcopenshell and ezdxf are imported when a file needing them is read or
written, and a missing ``cad`` extra is one line: ``gridkit: STEP export needs the 'cad'
extra: pip install "gridkit-shells[cad]"``.

Examples
--------
>>> import tempfile, pathlib
>>> from gridkit import exchange
>>> from gridkit.cases import builtin_surface
>>> from gridkit.generation import generate
>>> roof = builtin_surface("relaxation_example")
>>> grid = generate(roof, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> [p.name for p in exchange.write(grid, folder / "roof.csv")]
['roof_nodes.csv', 'roof_members.csv']
>>> exchange.write(grid, folder / "roof.obj")[0].read_text().splitlines()[1]
'# units: m'
>>> exchange.write(grid, folder / "roof.xyz")
Traceback (most recent call last):
...
gridkit.errors.ExchangeError: cannot write '...roof.xyz': unknown extension '.xyz'; valid ...
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from gridkit._atomic import write_files
from gridkit._extras import require
from gridkit.errors import ExchangeError
from gridkit.exchange._paths import as_path
from gridkit.exchange.formats import (
    CAD_SUFFIXES,
    CONTENTS,
    FORMATS,
    READ_FORMATS,
    SURFACE_SUFFIXES,
    WRITE_FORMATS,
    Format,
    format_for,
)
from gridkit.exchange.mesh import obj_text
from gridkit.exchange.occ import (
    CONVERSION_TOLERANCE,
    DOMAIN_SNAP_TOLERANCE,
    LOOP_GAP_TOLERANCE,
    FaceInfo,
    geom2d_curve,
    geom_surface,
    read_shape,
    trimmed_face,
    wireframe_shapes,
)
from gridkit.exchange.tables import csv_paths, members_csv, nodes_csv
from gridkit.grid import EDGE_ROLE_LABELS

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = [
    "CAD_SUFFIXES",
    "CONTENTS",
    "CONVERSION_TOLERANCE",
    "DOMAIN_SNAP_TOLERANCE",
    "FORMATS",
    "LOOP_GAP_TOLERANCE",
    "READ_FORMATS",
    "ROLE_NAMES",
    "SURFACE_SUFFIXES",
    "WRITE_FORMATS",
    "FaceInfo",
    "Format",
    "csv_paths",
    "geom2d_curve",
    "geom_surface",
    "list_faces",
    "members_csv",
    "nodes_csv",
    "obj_text",
    "read_shape",
    "read_surface",
    "trimmed_face",
    "wireframe_shapes",
    "write",
]

#: edge role code -> name used for compounds, labels, layers and CSV rows
#: (:data:`gridkit.grid.EDGE_ROLE_LABELS`)
ROLE_NAMES: Mapping[int, str] = MappingProxyType(dict(enumerate(EDGE_ROLE_LABELS)))


def read_surface(path: str | os.PathLike[str], face: int | None = None,
                 **selection: str | None) -> TrimmedSurface:
    """Read a trimmed surface (one face) from a file, by the reader of its format.

    STEP, IGES and BREP are read by :func:`gridkit.exchange.occ.read_surface`, .3dm by
    :func:`gridkit.exchange.rhino.read_surface` (``cad`` extra): ``face`` is the 0-based face
    index (:func:`list_faces`), by default the largest face; a .3dm file also
    takes ``layer=`` and ``name=`` (the object's layer and name, :attr:`Format.selects`).
    Every error is an :class:`ExchangeError` naming the file, or a :class:`MissingExtraError`.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.generation import generate
    >>> roof = builtin_surface("round_hole")
    >>> step = pathlib.Path(tempfile.mkdtemp()) / "roof.step"
    >>> _ = write(generate(roof, [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 8.0), step,
    ...           surface=roof)
    >>> read_surface(step).n_loops                      # the outline and the round hole
    2
    """
    path = as_path(path, "cannot read")
    fmt = format_for(path, "read")
    chosen = {key: value for key, value in selection.items() if value is not None}
    unknown = sorted(set(chosen) - set(fmt.selects))
    if unknown:
        valid = ", ".join(("face", *fmt.selects))
        raise ExchangeError(f"cannot read '{path}': {fmt.label} files choose a face by "
                            f"{valid} only, not by {', '.join(unknown)}")
    assert fmt.read is not None
    return fmt.read(path, face, **chosen)


def list_faces(path: str | os.PathLike[str]) -> list[Any]:
    """The faces of a surface file that ``face=`` of :func:`read_surface` chooses from.

    Dispatched by the suffix to the lister of the file's format (:attr:`Format.faces`).

    Parameters
    ----------
    path : str or path-like
        A STEP, IGES, BREP or .3dm file.

    Returns
    -------
    list of FaceInfo or list of RhinoFace
        For STEP, IGES and BREP :class:`gridkit.exchange.occ.FaceInfo` (index, surface kind,
        area in m^2), for .3dm :class:`gridkit.exchange.rhino.RhinoFace` (index, object index,
        object name, layer, kind, area in m^2, the problem of a face that cannot be read);
        ``index`` is ``face`` of :func:`read_surface`.

    Raises
    ------
    ExchangeError
        A missing, empty or corrupt file, or a suffix that is not read (listing those that are).
    MissingExtraError
        Without the ``cad`` extra.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.generation import generate
    >>> roof = builtin_surface("round_hole")
    >>> model = pathlib.Path(tempfile.mkdtemp()) / "roof.3dm"
    >>> _ = write(generate(roof, [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 8.0), model,
    ...           surface=roof)
    >>> [(f.index, f.layer, f.kind) for f in list_faces(model)]
    [(0, 'surface', 'Brep face 0')]
    """
    path = as_path(path, "cannot read")
    fmt = format_for(path, "read")
    assert fmt.faces is not None
    return fmt.faces(path)


def write(grid: Grid, path: str | os.PathLike[str], *,
          surface: TrimmedSurface | None = None, **options: Any) -> tuple[Path, ...]:
    """Write a grid to a file whose format is chosen by the extension (:data:`FORMATS`).

    Parameters
    ----------
    grid : Grid
        The grid (coordinates in metres).
    path : str or path-like
        Target file; the extension (case-insensitive) picks the format: ``.step``/``.stp``,
        ``.iges``/``.igs``, ``.brep`` (members as edges grouped by role, nodes as vertices,
        optional design surface), ``.3dm`` (a layer per role, nodes, optional surface as a
        Brep), ``.ifc`` (IFC4 members and an analysis model), ``.stl`` (triangulated faces),
        ``.obj`` (polygonal faces), ``.dxf`` (3D lines on a layer per role), ``.csv`` (two
        files, see :func:`csv_paths`), ``.json`` (``Grid.to_json()``).
    surface : TrimmedSurface, optional
        The design surface, added as a trimmed NURBS face (STEP, IGES, BREP, .3dm only).
    **options
        The format's own options (the ``options`` of :class:`Format`): for ``.ifc``
        ``member_diameter`` and ``wall_thickness`` (m) of the circular hollow section.

    Returns
    -------
    tuple of Path
        The files written (two for ``.csv``, one otherwise).

    Raises
    ------
    ExchangeError
        Unknown extension (listing the valid ones), a missing directory, ``surface`` given for
        a format that cannot hold it, an option the format does not have, or a failure of the
        writer. Writes are atomic: on failure no target file is created or changed.
    MissingExtraError
        A format of an extra that is not installed (STEP, IGES, BREP, .3dm, IFC and DXF need
        ``cad``).
    """
    from gridkit.grid import Grid

    path = as_path(path, "cannot write")
    fmt = format_for(path, "write")
    if not isinstance(grid, Grid):
        raise ExchangeError(
            f"cannot write '{path}': grid must be a gridkit.grid.Grid, got {type(grid).__name__}"
        )
    if surface is not None and not hasattr(surface, "loops"):
        raise ExchangeError(
            f"cannot write '{path}': surface must be a gridkit.trim.TrimmedSurface, "
            f"got {type(surface).__name__}"
        )
    if surface is not None and not fmt.surface:
        labels = [f.label for f in FORMATS if f.surface]
        raise ExchangeError(f"cannot write '{path}': a design surface can only be written to "
                            f"{', '.join(labels[:-1])} or {labels[-1]}")
    unknown = sorted(set(options) - set(fmt.options))
    if unknown:
        valid = ", ".join(fmt.options) or "none"
        raise ExchangeError(f"cannot write '{path}': {fmt.label} has no option "
                            f"{', '.join(unknown)}; its options: {valid}")
    if fmt.module is not None:
        require(fmt.module, fmt.extra or "all", f"{fmt.label} export")
    assert fmt.write is not None
    jobs = fmt.write(grid, path, surface, **options)
    write_files(jobs)
    return tuple(target for target, _ in jobs)
