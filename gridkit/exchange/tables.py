"""Table and data writers: the one node/member CSV schema and JSON (numpy only).

One CSV schema serves both ``gridkit run`` (``nodes.csv``, ``members.csv``) and
:func:`gridkit.exchange.write` (``<stem>_nodes.csv``, ``<stem>_members.csv``, see
:func:`csv_paths`). Each file starts with one line naming its schema and version, then the
column names:

``nodes.csv`` (:data:`NODES_SCHEMA`, ``gridkit.nodes/1``)::

    # gridkit.nodes/1; units m
    id,x,y,z,u,v,role,loop,fixed,boundary_t

one row per node, 0-based ``id``; ``x, y, z`` in metres; ``u, v`` the surface parameters;
``role`` ``interior``, ``boundary`` or ``corner`` (:data:`gridkit.grid.NODE_ROLE_NAMES`);
``loop`` the loop of a boundary node (0 outer, 1.. holes; -1 interior); ``fixed`` 0/1;
``boundary_t`` the node's parameter on its loop curve (empty for interior nodes).

``members.csv`` (:data:`MEMBERS_SCHEMA`, ``gridkit.members/1``)::

    # gridkit.members/1; units m
    id,node_i,node_j,length,role,line

one row per member (grid edge), 0-based ``id``; ``node_i, node_j`` node ids; ``length`` in
metres; ``role`` ``a``, ``b``, ``boundary`` or ``diagonal`` (:data:`gridkit.grid.EDGE_ROLE_NAMES`,
as in the JSON); ``line`` as ``Grid.edge_lines`` (the guide-line or loop of the member, -1 for
diagonals).

Floats are written at ``repr`` precision (the shortest text that reads back to the same
double): the files are lossless. Readers skip the first line as a comment (``#``) or check it.

JSON: :meth:`gridkit.grid.Grid.to_json` (``gridkit.grid/1``).

Examples
--------
>>> from gridkit.grid import Grid
>>> grid = Grid(xyz=[[0, 0, 0], [1, 0, 0]], uv=[[0, 0], [1, 0]], edges=[[0, 1]], faces=(),
...             node_roles=[2, 2], node_loops=[0, 0], boundary_t=[0.0, 1.0],
...             edge_roles=[2], edge_lines=[0], rod_length=1.0)
>>> print(members_csv(grid), end="")
# gridkit.members/1; units m
id,node_i,node_j,length,role,line
0,0,1,1.0,boundary,0
>>> print(nodes_csv(grid).splitlines()[2])
0,0.0,0.0,0.0,0.0,0.0,corner,0,1,0.0
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gridkit._atomic import pieces_producer, text_producer
from gridkit.exchange._paths import as_path
from gridkit.grid import EDGE_ROLE_NAMES, NODE_ROLE_NAMES

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["MEMBERS_COLUMNS", "MEMBERS_SCHEMA", "NODES_COLUMNS", "NODES_SCHEMA", "csv_jobs",
           "csv_paths", "json_jobs", "members_csv", "nodes_csv"]

#: the schema and version of the node table (its first line: ``# gridkit.nodes/1; units m``)
NODES_SCHEMA = "gridkit.nodes/1"
#: the schema and version of the member table (``# gridkit.members/1; units m``)
MEMBERS_SCHEMA = "gridkit.members/1"
#: the columns of the node table, in order
NODES_COLUMNS: tuple[str, ...] = ("id", "x", "y", "z", "u", "v", "role", "loop", "fixed",
                                  "boundary_t")
#: the columns of the member table, in order
MEMBERS_COLUMNS: tuple[str, ...] = ("id", "node_i", "node_j", "length", "role", "line")


def _head(schema: str, columns: Sequence[str]) -> list[str]:
    return [f"# {schema}; units m", ",".join(columns)]


def nodes_csv(grid: Grid) -> str:
    """The grid's nodes as CSV text in the schema ``gridkit.nodes/1`` (module notes)."""
    fixed = (np.zeros(grid.n_nodes, bool) if grid.fixed is None
             else np.asarray(grid.fixed, bool))
    xyz = np.asarray(grid.xyz, float).tolist()
    uv = np.asarray(grid.uv, float).tolist()
    roles = [NODE_ROLE_NAMES[r] for r in np.asarray(grid.node_roles).tolist()]
    loops = np.asarray(grid.node_loops).tolist()
    ts = np.asarray(grid.boundary_t, float).tolist()
    lines = _head(NODES_SCHEMA, NODES_COLUMNS)
    for k, ((x, y, z), (u, v), role, loop, fix, t) in enumerate(
            zip(xyz, uv, roles, loops, fixed.tolist(), ts, strict=True)):
        lines.append(f"{k},{x!r},{y!r},{z!r},{u!r},{v!r},{role},{loop},{int(fix)},"
                     f"{'' if math.isnan(t) else repr(t)}")
    return "\n".join(lines) + "\n"


def members_csv(grid: Grid) -> str:
    """The grid's members as CSV text in the schema ``gridkit.members/1`` (module notes)."""
    lengths = grid.edge_lengths().tolist()
    edges = np.asarray(grid.edges).tolist()
    roles = [EDGE_ROLE_NAMES[r] for r in np.asarray(grid.edge_roles).tolist()]
    line_of = np.asarray(grid.edge_lines).tolist()
    lines = _head(MEMBERS_SCHEMA, MEMBERS_COLUMNS)
    for k, ((i, j), length, role, line) in enumerate(
            zip(edges, lengths, roles, line_of, strict=True)):
        lines.append(f"{k},{i},{j},{length!r},{role},{line}")
    return "\n".join(lines) + "\n"


def csv_paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The two files ``write(grid, "dir/name.csv")`` writes: ``dir/name_nodes.csv`` and
    ``dir/name_members.csv``."""
    path = as_path(path, "csv_paths")
    return (
        path.with_name(f"{path.stem}_nodes{path.suffix}"),
        path.with_name(f"{path.stem}_members{path.suffix}"),
    )


def csv_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.csv`` writer: both tables of :func:`csv_paths`, both or neither."""
    nodes_path, members_path = csv_paths(path)
    return [(nodes_path, text_producer(lambda: nodes_csv(grid))),
            (members_path, text_producer(lambda: members_csv(grid)))]


def json_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.json`` writer: :meth:`Grid.to_json` (format ``gridkit.grid/1``), its UTF-8
    bytes in the pieces orjson makes them."""
    return [(path, pieces_producer(grid._json_pieces))]
