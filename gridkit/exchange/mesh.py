"""Mesh writers: OBJ and binary STL (numpy only).

Examples
--------
>>> from gridkit.grid import Grid
>>> square = Grid(xyz=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
...               uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
...               edges=[[0, 1], [1, 2], [2, 3], [3, 0]], faces=((0, 1, 2, 3),),
...               node_roles=[2, 2, 2, 2], node_loops=[0, 0, 0, 0],
...               boundary_t=[0.0, 1.0, 2.0, 3.0], edge_roles=[2, 2, 2, 2],
...               edge_lines=[0, 0, 0, 0], rod_length=1.0)
>>> print(obj_text(square).splitlines()[-1])
f 1 2 3 4
>>> len(stl_bytes(square))          # 80-byte header, count, two triangles of 50 bytes
184
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gridkit._atomic import bytes_producer, text_producer
from gridkit.errors import ExchangeError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["obj_jobs", "obj_text", "stl_bytes", "stl_jobs"]


def obj_text(grid: Grid) -> str:
    """Wavefront OBJ text: one ``v`` per node (metres), one ``f`` per grid face (1-based)."""
    out = io.StringIO()
    out.write("# gridkit grid (format gridkit.grid/1 as OBJ)\n# units: m\n")
    out.write(f"# nodes {grid.n_nodes}, faces {len(grid.faces)}\n")
    np.savetxt(out, np.asarray(grid.xyz, float), fmt="v %.17g %.17g %.17g")
    for face in grid.faces:
        out.write("f " + " ".join(str(int(i) + 1) for i in face) + "\n")
    return out.getvalue()


def stl_bytes(grid: Grid) -> bytes:
    """Binary STL of the triangulated grid faces (normals from the vertex order)."""
    triangulated = grid.triangulate()
    triangles = np.array([f for f in triangulated.faces if len(f) == 3], np.int64).reshape(-1, 3)
    if len(triangles) != len(triangulated.faces):
        raise ExchangeError("Grid.triangulate() returned faces that are not triangles")
    xyz = np.asarray(triangulated.xyz, float)
    corners = xyz[triangles]  # (t, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)
    record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    data = np.zeros(len(triangles), record)
    data["normal"] = normals
    data["corners"] = corners
    header = b"gridkit grid, binary STL, units: m".ljust(80, b" ")
    return header + np.uint32(len(triangles)).tobytes() + data.tobytes()


def obj_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.obj`` writer."""
    return [(path, text_producer(lambda: obj_text(grid)))]


def stl_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.stl`` writer."""
    return [(path, bytes_producer(lambda: stl_bytes(grid)))]
