"""Figures of gridkit.viz: one trace per role, NaN-separated, coloured by deviation."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("plotly")

from gridkit import viz  # noqa: E402
from gridkit.grid import (  # noqa: E402
    EDGE_A,
    EDGE_B,
    EDGE_BOUNDARY,
    NODE_BOUNDARY,
    NODE_CORNER,
    NODE_INTERIOR,
    Grid,
)


def lattice_grid(count: int = 5, rod_length: float = 1.0, hole_ring: bool = False) -> Grid:
    """A (count x count)-node square lattice on z = 0.1 x y with known roles.

    Perimeter edges are boundary members of loop 0; interior edges along x are A members
    (line = row), along y B members (line = column). With ``hole_ring`` the four edges
    around the central cell are relabelled as boundary members of loop 1 (a hole).
    """
    i, j = np.meshgrid(np.arange(count), np.arange(count), indexing="ij")
    uv = np.stack([i.ravel(), j.ravel()], 1).astype(float) * rod_length
    xyz = np.column_stack([uv, 0.1 * uv[:, 0] * uv[:, 1]])
    idx = np.arange(count * count).reshape(count, count)
    edges, roles, lines = [], [], []
    on_edge = (i == 0) | (i == count - 1) | (j == 0) | (j == count - 1)
    for a in range(count):
        for b in range(count - 1):
            # along y (varying j): B unless on the perimeter column
            edges.append((idx[a, b], idx[a, b + 1]))
            perim = a in (0, count - 1)
            roles.append(EDGE_BOUNDARY if perim else EDGE_B)
            lines.append(0 if perim else a)
            # along x (varying i)
            edges.append((idx[b, a], idx[b + 1, a]))
            perim = a in (0, count - 1)
            roles.append(EDGE_BOUNDARY if perim else EDGE_A)
            lines.append(0 if perim else a)
    node_roles = np.where(on_edge.ravel(), NODE_BOUNDARY, NODE_INTERIOR)
    corners = [idx[0, 0], idx[0, -1], idx[-1, 0], idx[-1, -1]]
    node_roles[corners] = NODE_CORNER
    node_loops = np.where(node_roles == NODE_INTERIOR, -1, 0)
    boundary_t = np.where(node_roles == NODE_INTERIOR, np.nan, 0.0)
    roles = np.array(roles)
    lines = np.array(lines)
    edges = np.array(edges)
    if hole_ring:
        c = count // 2 - 1
        ring = {idx[c, c], idx[c + 1, c], idx[c, c + 1], idx[c + 1, c + 1]}
        in_ring = np.array([a in ring and b in ring for a, b in edges])
        roles[in_ring] = EDGE_BOUNDARY
        lines[in_ring] = 1
        for n in ring:
            node_roles[n] = NODE_BOUNDARY
            node_loops[n] = 1
            boundary_t[n] = 0.0
    faces = [(idx[a, b], idx[a + 1, b], idx[a + 1, b + 1], idx[a, b + 1])
             for a in range(count - 1) for b in range(count - 1)]
    return Grid(xyz=xyz, uv=uv, edges=edges, faces=faces, node_roles=node_roles,
                node_loops=node_loops, boundary_t=boundary_t, edge_roles=roles,
                edge_lines=lines, rod_length=rod_length)


def by_name(fig):
    return {t.name: t for t in fig.data}


def test_segments_interleave_nan():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    out = viz.segments(pts, np.array([[0, 1], [1, 2]]))
    assert out.shape == (6, 2)
    np.testing.assert_array_equal(out[[0, 1, 3, 4]], pts[[0, 1, 1, 2]])
    assert np.isnan(out[[2, 5]]).all()


def test_grid_figure_one_trace_per_role_with_all_members():
    grid = lattice_grid(6)
    fig = viz.grid_figure(grid)
    traces = by_name(fig)
    names = [name for name, _, _ in viz.MEMBER_TRACES]
    assert [t.name for t in fig.data][: len(names)] == names
    roles = np.asarray(grid.edge_roles)
    counts = {"members A": (roles == EDGE_A).sum(), "members B": (roles == EDGE_B).sum(),
              "boundary (outer)": (roles == EDGE_BOUNDARY).sum(), "diagonals": 0,
              "boundary (holes)": 0}
    for name, count in counts.items():
        x = np.asarray(traces[name].x, dtype=float)
        assert len(x) == 3 * count, name
        assert np.isnan(x[2::3]).all()
    assert sum(counts.values()) == grid.n_edges


def test_grid_figure_segments_are_the_edges():
    grid = lattice_grid(4)
    trace = by_name(viz.grid_figure(grid))["members A"]
    pts = np.column_stack([np.asarray(trace.x, float), np.asarray(trace.y, float),
                           np.asarray(trace.z, float)])
    a = np.asarray(grid.edges)[np.asarray(grid.edge_roles) == EDGE_A]
    np.testing.assert_allclose(pts[0::3], grid.xyz[a[:, 0]])
    np.testing.assert_allclose(pts[1::3], grid.xyz[a[:, 1]])


def test_member_colour_is_deviation_percent_per_segment():
    grid = lattice_grid(5, rod_length=0.8)  # the bump makes every member longer than l
    trace = by_name(viz.grid_figure(grid))["members B"]
    colour = np.asarray(trace.line.color, float)
    mask = np.asarray(grid.edge_roles) == EDGE_B
    expected = 100 * (grid.edge_lengths()[mask] - 0.8) / 0.8
    np.testing.assert_allclose(colour[0::3], expected)
    np.testing.assert_allclose(colour[1::3], expected)
    assert colour[0::3].min() > 0 and np.ptp(expected) > 1  # not a constant colour
    assert trace.line.coloraxis == "coloraxis"
    np.testing.assert_allclose(np.asarray(trace.customdata, float)[0::3],
                               grid.edge_lengths()[mask])


def test_colour_range_is_symmetric_and_covers_typical_deviation():
    grid = lattice_grid(5, rod_length=0.9)
    fig = viz.grid_figure(grid)
    ca = fig.layout.coloraxis
    assert ca.cmin == -ca.cmax
    dev = np.abs(viz.deviation_percent(grid))
    assert ca.cmax >= np.percentile(dev, 98) - 1e-9


def test_holes_are_a_distinct_trace():
    grid = lattice_grid(6, hole_ring=True)
    traces = by_name(viz.grid_figure(grid))
    assert len(traces["boundary (holes)"].x) == 3 * 4
    assert traces["boundary (holes)"].line.color != traces["boundary (outer)"].line.color
    assert traces["boundary (outer)"].line.color is not None


def test_grid_traces_same_names_for_any_grid():
    a = [t.name for t in viz.grid_traces(lattice_grid(3))]
    b = [t.name for t in viz.grid_traces(lattice_grid(7, hole_ring=True))]
    assert a == b == [name for name, _, _ in viz.MEMBER_TRACES]


def test_diagonals_after_triangulate():
    grid = lattice_grid(5).triangulate()
    trace = by_name(viz.grid_figure(grid))["diagonals"]
    assert len(trace.x) == 3 * 16  # one diagonal per quad


def test_large_grid_keeps_trace_count():
    grid = lattice_grid(60)
    fig = viz.grid_figure(grid)
    assert len(fig.data) == len(viz.MEMBER_TRACES) + 1  # members + fixed nodes
    assert sum(len(t.x) for t in fig.data[:5]) == 3 * grid.n_edges


def test_history_figure_rows_and_log_axes():
    history = {"delta": np.linspace(2.0, 0.5, 50), "max_force": np.geomspace(10, 1e-3, 50),
               "kinetic_energy": np.geomspace(1, 1e-6, 50)}
    fig = viz.history_figure(history)
    assert len(fig.data) == 3
    np.testing.assert_allclose(fig.data[0].y, history["delta"])
    np.testing.assert_array_equal(fig.data[0].x, np.arange(1, 51))
    assert fig.layout.yaxis.type != "log"
    assert fig.layout.yaxis2.type == "log" and fig.layout.yaxis3.type == "log"


def test_history_figure_accepts_partial_history_and_rejects_empty():
    fig = viz.history_figure({"delta": [3.0, 2.0]})
    assert len(fig.data) == 1
    with pytest.raises(ValueError, match="delta"):
        viz.history_figure({"other": [1.0]})


def test_length_histogram_counts_every_member_once():
    grid = lattice_grid(6, hole_ring=True)
    fig = viz.length_histogram(grid)
    assert sum(len(t.x) for t in fig.data) == grid.n_edges
    assert fig.layout.barmode == "stack"
    np.testing.assert_allclose(sorted(np.concatenate([t.x for t in fig.data])),
                               np.sort(grid.edge_lengths()))
    assert any(shape.x0 == grid.rod_length for shape in fig.layout.shapes)


def test_turning_histogram_shows_the_turning_angles_of_metrics():
    from gridkit import metrics

    grid = lattice_grid(6)
    fig = viz.turning_histogram(grid)
    np.testing.assert_allclose(np.sort(fig.data[0].x), np.sort(metrics.turning_angles(grid)))


def test_importing_viz_does_not_import_plotly():
    code = "import sys, gridkit.viz; print('plotly' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


# --------------------------------------------------------------------------- with a real surface
@pytest.fixture(scope="module")
def crescent():
    from gridkit.cases import builtin_surface

    return builtin_surface("crescent")


@pytest.fixture(scope="module")
def crescent_flat(crescent):
    from gridkit.flattening import flatten

    return flatten(crescent, resolution=(24, 28))


def test_surface_mesh_keeps_only_trimmed_triangles(crescent):
    mesh = viz.surface_mesh(crescent, count=30)
    (u0, u1), (v0, v1) = crescent.surface.domain
    tris = np.column_stack([mesh.i, mesh.j, mesh.k])
    assert 0 < len(tris) < 2 * 30 * 30
    xyz = np.column_stack([mesh.x, mesh.y, mesh.z])
    # built-ins have u = x, v = y, so the centroids' plan coordinates are their uv
    centroids = xyz[tris].mean(axis=1)[:, :2]
    assert np.asarray(crescent.contains(centroids, tolerance=1e-6)).all()


def test_grid_figure_with_surface_draws_loops(crescent):
    grid = lattice_grid(4)
    traces = by_name(viz.grid_figure(grid, crescent))
    assert traces["surface"].type == "mesh3d"
    holes_x = np.asarray(traces["holes"].x, float)
    assert np.isnan(holes_x).sum() == len(crescent.holes)
    outer_x = np.asarray(traces["outer loop"].x, float)
    assert np.isnan(outer_x).sum() == 1
    ring = np.asarray(crescent.loop_xyz(0), float)
    np.testing.assert_allclose(outer_x[: len(ring)], ring[:, 0])


def test_flat_figure_lattice_loops_families_grid(crescent, crescent_flat):
    from gridkit.guides import advance
    from gridkit.nurbs import NurbsCurve

    flat = np.asarray(crescent_flat.flat)
    (xmin, ymin, xmax, ymax) = crescent_flat.bounds()
    guide = NurbsCurve.polyline(np.array([[xmin, ymin], [xmax, ymax]]))
    family = advance(guide, 6.0, crescent_flat.bounds())
    grid = lattice_grid(4)
    fig = viz.flat_figure(crescent_flat, [family], grid=grid)
    traces = by_name(fig)
    lattice = np.asarray(traces["lattice"].x, float)
    assert np.isnan(lattice).sum() == flat.shape[0] + flat.shape[1]
    assert np.isnan(np.asarray(traces["holes"].x, float)).sum() == len(crescent.holes)
    initial = np.asarray(traces["guide 1"].x, float)
    assert np.isnan(initial).sum() == 1  # the offset-0 line alone
    others = np.asarray(traces["family 1"].x, float)
    assert np.isnan(others).sum() == len(family.lines) - 1
    a = np.asarray(traces["members A"].x, float)
    edges = np.asarray(grid.edges)[np.asarray(grid.edge_roles) == EDGE_A]
    expected = np.asarray(crescent_flat.to_flat(grid.uv))[edges[:, 0], 0]
    np.testing.assert_allclose(a[0::3], expected)
    assert fig.layout.yaxis.scaleanchor == "x"


def test_flat_figure_svg_option(crescent_flat):
    fig = viz.flat_figure(crescent_flat, webgl=False)
    assert {t.type for t in fig.data} == {"scatter"}
    assert {t.type for t in viz.flat_figure(crescent_flat).data} == {"scattergl"}


def test_surface_figure_maps_guides_onto_the_surface(crescent, crescent_flat):
    guide = np.array([[-20.0, -10.0], [10.0, 20.0]])
    fig = viz.surface_figure(crescent, [guide])
    trace = by_name(fig)["guide 1"]
    pts = np.column_stack([trace.x, trace.y, trace.z]).astype(float)
    expected = np.asarray(crescent.surface.evaluate(pts[:, :2]))
    np.testing.assert_allclose(pts, expected, atol=1e-9)  # u = x, v = y on the built-ins


def test_scene_keeps_true_proportions_with_longest_side_one(crescent):
    grid = lattice_grid(5)
    scene = viz.grid_figure(grid, crescent).layout.scene
    assert scene.aspectmode == "manual"
    ratio = np.array([scene.aspectratio.x, scene.aspectratio.y, scene.aspectratio.z])
    mesh = viz.surface_mesh(crescent)
    pts = np.column_stack([mesh.x, mesh.y, mesh.z])
    span = np.ptp(np.vstack([pts, grid.xyz]), axis=0)
    np.testing.assert_allclose(ratio, np.maximum(span / span.max(), 0.02))
    assert ratio.max() == 1.0


def test_lattice_figure_joins_rows_and_columns(crescent, crescent_flat):
    fig = viz.lattice_figure(crescent_flat)
    traces = by_name(fig)
    xyz = np.asarray(crescent_flat.xyz)
    x = np.asarray(traces["lattice"].x, float)
    assert np.isnan(x).sum() == xyz.shape[0] + xyz.shape[1]
    assert np.isfinite(x).sum() == 2 * xyz.shape[0] * xyz.shape[1]
    np.testing.assert_allclose(x[: xyz.shape[1]], xyz[0, :, 0])
    assert "holes" in traces  # the flattening's trimmed surface brings its loops
