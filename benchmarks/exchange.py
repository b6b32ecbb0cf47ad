"""Benchmark: gridkit.exchange writers on a large grid, measured in the same run.

A 100 x 100 node quadrilateral grid (10 000 nodes, 19 800 members, 9 801 faces) on a curved
sheet is written in every format. Times are printed with their ratio to the JSON write
(``Grid.to_json`` + atomic rename), the baseline measured in the same run, since these
machines are noisy. Also prints the time of reading the STEP file back with ``read_shape``
and of reading the .3dm file's surface back (``read_surface``; the .3dm carries the sheet as a
trimmed face with a hole, so it holds 10 000 points and 19 800 lines besides).

Run: ``.venv/bin/python benchmarks/exchange.py``
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from gridkit import exchange
from gridkit.grid import Grid


def sheet_grid(n: int) -> Grid:
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    uv = np.column_stack([u.ravel(), v.ravel()])
    xyz = np.column_stack([uv * 90.0, 5.0 * np.sin(3 * uv[:, 0]) * np.cos(2 * uv[:, 1])])
    idx = np.arange(n * n).reshape(n, n)
    a = np.column_stack([idx[:-1, :].ravel(), idx[1:, :].ravel()])
    b = np.column_stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()])
    edges = np.concatenate([a, b])
    roles = np.concatenate([np.zeros(len(a), np.int8), np.ones(len(b), np.int8)])
    lines = np.concatenate([np.repeat(np.arange(n), n - 1), np.repeat(np.arange(n), n - 1)])
    faces = tuple(
        (int(idx[i, j]), int(idx[i + 1, j]), int(idx[i + 1, j + 1]), int(idx[i, j + 1]))
        for i in range(n - 1) for j in range(n - 1)
    )
    return Grid(
        xyz=xyz, uv=uv, edges=edges, faces=faces, node_roles=np.zeros(n * n, np.int8),
        node_loops=np.full(n * n, -1), boundary_t=np.full(n * n, np.nan), edge_roles=roles,
        edge_lines=lines, rod_length=90.0 / (n - 1),
    )


def sheet_surface():
    """The sheet as a cubic NURBS surface with a round hole (the .3dm's design surface)."""
    from gridkit.nurbs import NurbsCurve, NurbsSurface
    from gridkit.trim import TrimmedSurface

    s = np.linspace(0, 1, 8)
    u, v = np.meshgrid(s, s, indexing="ij")
    points = np.stack([u * 90.0, v * 90.0, 5.0 * np.sin(3 * u) * np.cos(2 * v)], axis=-1)
    knots = np.r_[np.zeros(4), np.linspace(0, 1, 6)[1:-1], np.ones(4)]
    surface = NurbsSurface(3, 3, knots, knots, points)
    return TrimmedSurface(surface, holes=(NurbsCurve.circle([0.5, 0.5], 0.1),))


def timed(func) -> float:
    start = time.perf_counter()
    func()
    return time.perf_counter() - start


def main() -> None:
    grid = sheet_grid(100)
    print(f"grid: {grid.n_nodes} nodes, {grid.n_edges} members, {len(grid.faces)} faces")
    with tempfile.TemporaryDirectory() as directory:
        out = Path(directory)
        baseline = min(timed(lambda: exchange.write(grid, out / "g.json")) for _ in range(3))
        print(f"{'json':>5}: {baseline * 1e3:9.1f} ms   1.0 x (baseline)")
        for ext in ("csv", "obj", "stl", "dxf", "brep", "step", "iges", "3dm", "ifc"):
            surface = sheet_surface() if ext == "3dm" else None
            t = timed(lambda ext=ext, s=surface: exchange.write(grid, out / f"g.{ext}", surface=s))
            print(f"{ext:>5}: {t * 1e3:9.1f} ms {t / baseline:6.1f} x json")
        t = timed(lambda: exchange.read_shape(out / "g.step"))
        print(f"read STEP back (read_shape): {t * 1e3:.1f} ms {t / baseline:.1f} x json write")
        t = timed(lambda: exchange.read_surface(out / "g.3dm"))
        print(f"read .3dm surface back (read_surface): {t * 1e3:.1f} ms {t / baseline:.1f} x json "
              "write")


if __name__ == "__main__":
    main()
