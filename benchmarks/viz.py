"""Figure building time: one trace per role (gridkit.viz) against one trace per member.

    .venv/bin/python benchmarks/viz.py

A large hand-built lattice grid (no pipeline needed). The baseline builds one Scatter3d per
member for a sample of members and is scaled to the full grid; both are measured in this run.
The JSON size is what a browser receives.
"""

from __future__ import annotations

import time

import numpy as np

from gridkit import viz
from gridkit.grid import EDGE_A, EDGE_B, EDGE_BOUNDARY, NODE_BOUNDARY, NODE_CORNER, Grid


def lattice(count: int) -> Grid:
    i, j = np.meshgrid(np.arange(count), np.arange(count), indexing="ij")
    uv = np.stack([i.ravel(), j.ravel()], 1).astype(float)
    xyz = np.column_stack([uv, 0.002 * (uv[:, 0] - count / 2) * (uv[:, 1] - count / 2)])
    idx = np.arange(count * count).reshape(count, count)
    a = np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1)
    b = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)
    edges = np.vstack([a, b])
    roles = np.r_[np.full(len(a), EDGE_A), np.full(len(b), EDGE_B)]
    lines = np.r_[j[:-1, :].ravel(), i[:, :-1].ravel()]
    on_edge = ((i == 0) | (i == count - 1) | (j == 0) | (j == count - 1)).ravel()
    both = on_edge[edges[:, 0]] & on_edge[edges[:, 1]]
    roles[both] = EDGE_BOUNDARY
    lines[both] = 0
    node_roles = np.where(on_edge, NODE_BOUNDARY, 0)
    node_roles[[idx[0, 0], idx[0, -1], idx[-1, 0], idx[-1, -1]]] = NODE_CORNER
    return Grid(xyz=xyz, uv=uv, edges=edges, faces=(), node_roles=node_roles,
                node_loops=np.where(on_edge, 0, -1), boundary_t=np.where(on_edge, 0.0, np.nan),
                edge_roles=roles, edge_lines=lines, rod_length=1.0)


def main() -> None:
    import plotly.graph_objects as go

    for count in (60, 200):
        grid = lattice(count)
        start = time.perf_counter()
        fig = viz.grid_figure(grid)
        ours = time.perf_counter() - start
        size = len(fig.to_json())
        sample = min(500, grid.n_edges)
        start = time.perf_counter()
        go.Figure([go.Scatter3d(x=grid.xyz[e, 0], y=grid.xyz[e, 1], z=grid.xyz[e, 2],
                                mode="lines") for e in grid.edges[:sample]])
        per_member = (time.perf_counter() - start) / sample * grid.n_edges
        print(f"{grid.n_edges} members: grid_figure {1000 * ours:.0f} ms in {len(fig.data)} "
              f"traces ({size / 1e6:.1f} MB JSON); one trace per member ~{per_member:.1f} s "
              f"(ratio {per_member / ours:.0f}x)")


if __name__ == "__main__":
    main()
