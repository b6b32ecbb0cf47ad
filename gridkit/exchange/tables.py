"""Table and data writers: the two CSV layouts and JSON (numpy only).

- :func:`nodes_csv`, :func:`members_csv`: the ``.csv`` export of :func:`gridkit.exchange.write`
  (``<stem>_nodes.csv`` and ``<stem>_members.csv``, see :func:`csv_paths`);
- :func:`case_nodes_csv`, :func:`case_members_csv`: ``nodes.csv`` and ``members.csv`` of
  ``gridkit run`` (another layout; the two are to be unified later);
- JSON: :meth:`gridkit.grid.Grid.to_json`.

Examples
--------
>>> from gridkit.grid import Grid
>>> grid = Grid(xyz=[[0, 0, 0], [1, 0, 0]], uv=[[0, 0], [1, 0]], edges=[[0, 1]], faces=(),
...             node_roles=[2, 2], node_loops=[0, 0], boundary_t=[0.0, 1.0],
...             edge_roles=[2], edge_lines=[0], rod_length=1.0)
>>> print(members_csv(grid), end="")
member,node_i,node_j,role,line,length_m
0,0,1,boundary,0,1.0
>>> print(case_members_csv(grid), end="")
id,node_i,node_j,length,role,line
0,0,1,1.0,boundary,0
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gridkit._atomic import text_producer
from gridkit.exchange._paths import as_path
from gridkit.grid import EDGE_ROLE_LABELS, EDGE_ROLE_NAMES, NODE_ROLE_NAMES

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["case_members_csv", "case_nodes_csv", "csv_jobs", "csv_paths", "json_jobs",
           "members_csv", "nodes_csv"]


def nodes_csv(grid: Grid) -> str:
    """The grid's nodes as CSV text.

    Columns: ``node, x_m, y_m, z_m, u, v, role, loop, boundary_t, fixed`` (one row per node,
    0-based ``node``; ``role`` is ``interior``/``boundary``/``corner``; ``boundary_t`` is empty
    for interior nodes; ``fixed`` is 0/1). Coordinates in metres, written with ``repr``
    precision (lossless).
    """
    fixed = np.zeros(grid.n_nodes, bool) if grid.fixed is None else np.asarray(grid.fixed)
    lines = ["node,x_m,y_m,z_m,u,v,role,loop,boundary_t,fixed"]
    for k in range(grid.n_nodes):
        x, y, z = (repr(float(c)) for c in grid.xyz[k])
        u, v = (repr(float(c)) for c in grid.uv[k])
        t = float(grid.boundary_t[k])
        lines.append(
            f"{k},{x},{y},{z},{u},{v},{NODE_ROLE_NAMES[int(grid.node_roles[k])]},"
            f"{int(grid.node_loops[k])},{'' if math.isnan(t) else repr(t)},{int(fixed[k])}"
        )
    return "\n".join(lines) + "\n"


def members_csv(grid: Grid) -> str:
    """The grid's members as CSV text.

    Columns: ``member, node_i, node_j, role, line, length_m`` (``role`` is ``family_a``,
    ``family_b``, ``boundary`` or ``diagonal``, :data:`gridkit.grid.EDGE_ROLE_LABELS`; ``line``
    as ``Grid.edge_lines``; length in metres).
    """
    lengths = grid.edge_lengths()
    lines = ["member,node_i,node_j,role,line,length_m"]
    for k, (i, j) in enumerate(np.asarray(grid.edges)):
        lines.append(
            f"{k},{int(i)},{int(j)},{EDGE_ROLE_LABELS[int(grid.edge_roles[k])]},"
            f"{int(grid.edge_lines[k])},{float(lengths[k])!r}"
        )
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
    """The ``.json`` writer: :meth:`Grid.to_json` (format ``gridkit.grid/1``)."""
    return [(path, text_producer(grid.to_json))]


def case_nodes_csv(grid: Grid) -> str:
    """``nodes.csv`` of ``gridkit run``: ``id, x, y, z, u, v, role, loop, fixed``.

    One row per node; ``role`` as :data:`gridkit.grid.NODE_ROLE_NAMES`; floats at ``repr``
    precision. (A layout of its own, not :func:`nodes_csv`'s: to be unified in one schema.)
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "x", "y", "z", "u", "v", "role", "loop", "fixed"])
    for i in range(grid.n_nodes):
        x, y, z = grid.xyz[i]
        u, v = grid.uv[i]
        w.writerow([i, repr(float(x)), repr(float(y)), repr(float(z)), repr(float(u)),
                    repr(float(v)), NODE_ROLE_NAMES[int(grid.node_roles[i])],
                    int(grid.node_loops[i]), int(bool(grid.fixed[i]))])
    return buf.getvalue()


def case_members_csv(grid: Grid) -> str:
    """``members.csv`` of ``gridkit run``: ``id, node_i, node_j, length, role, line``.

    ``length`` in m; ``role`` as :data:`gridkit.grid.EDGE_ROLE_NAMES` (``a``, ``b``,
    ``boundary``, ``diagonal``). (A layout of its own, not :func:`members_csv`'s.)
    """
    lengths = grid.edge_lengths()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "node_i", "node_j", "length", "role", "line"])
    for k in range(grid.n_edges):
        i, j = grid.edges[k]
        w.writerow([k, int(i), int(j), repr(float(lengths[k])),
                    EDGE_ROLE_NAMES[int(grid.edge_roles[k])], int(grid.edge_lines[k])])
    return buf.getvalue()
