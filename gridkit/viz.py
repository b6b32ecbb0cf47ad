"""Plotly figures of surfaces, flattenings, grids and relaxation histories.

Every builder returns a :class:`plotly.graph_objects.Figure`. Plotly is imported inside
the functions, so ``import gridkit`` (and even ``import gridkit.viz``) stays light.

Large grids stay responsive because members are drawn as one trace per role: all the
segments of a role go into a single ``Scatter3d`` line, separated by NaN points (a NaN
breaks a plotly line). Colour by deviation from the rod length is a per-point colour on
that one line: both end points of a segment carry the segment's deviation, so each
segment is drawn in one colour.

The trace names are fixed (see :data:`MEMBER_TRACES`), and :func:`grid_traces` always
returns the same traces in the same order (empty ones for absent roles), so an
interactive view can update a figure in place, trace by trace (``gridkit.widgets``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._extras import require
from gridkit.errors import GridkitError
from gridkit.grid import EDGE_A, EDGE_B, EDGE_BOUNDARY, EDGE_DIAGONAL

if TYPE_CHECKING:  # pragma: no cover - for type checkers only
    import plotly.graph_objects as go

    from gridkit.flattening import Flattening
    from gridkit.grid import Grid
    from gridkit.guides import Guide, GuideFamily
    from gridkit.trim import TrimmedSurface

__all__ = [
    "MEMBER_TRACES",
    "deviation_percent",
    "flat_figure",
    "flat_grid_traces",
    "flat_member_lines",
    "grid_figure",
    "grid_traces",
    "history_figure",
    "lattice_figure",
    "length_histogram",
    "member_lines",
    "segments",
    "surface_figure",
    "surface_mesh",
    "turning_histogram",
]

# trace name, line width, fixed colour (None: by deviation), in the order of _role_masks
MEMBER_TRACES: tuple[tuple[str, int, str | None], ...] = (
    ("members A", 5, None),
    ("members B", 5, None),
    ("diagonals", 3, None),
    ("boundary (outer)", 7, "#1b1b1b"),
    ("boundary (holes)", 7, "#8b1a9b"),
)
"""Names, widths and colours of the member traces, in the order :func:`grid_traces` returns."""

ROLE_COLOURS = {"members A": "#1f77b4", "members B": "#2ca02c", "diagonals": "#ff7f0e",
                "boundary (outer)": "#1b1b1b", "boundary (holes)": "#8b1a9b"}
"""Fixed colours by role, used where a figure does not colour by deviation (the flat view)."""

DEVIATION_COLORSCALE = [[0.0, "#2166ac"], [0.25, "#5e8fc4"], [0.5, "#3a3a3a"],
                        [0.75, "#d6604d"], [1.0, "#b2182b"]]
"""Members shorter than l blue, exact dark grey, longer red (dark centre: visible on the
light surface mesh, unlike a white-centred diverging scale)."""
SURFACE_COLOUR = "#c9d6e3"
LOOP_COLOURS = ("#1b1b1b", "#8b1a9b")  # outer, holes


def _go() -> Any:
    """plotly.graph_objects, or one line naming the ``viz`` extra."""
    return require("plotly.graph_objects", "viz", "gridkit.viz (plotly figures)")


# --------------------------------------------------------------------------- helpers
def segments(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Interleave edge end points with NaN separators for a single plotly line.

    Parameters
    ----------
    points : (n, d) float
        Node coordinates (d = 2 or 3).
    edges : (m, 2) int
        Node index pairs.

    Returns
    -------
    (3 m, d) float
        ``p[i0], p[j0], NaN, p[i1], p[j1], NaN, ...``.
    """
    points = np.asarray(points, dtype=float)
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    out = np.full((len(edges), 3, points.shape[1]), np.nan)
    out[:, 0] = points[edges[:, 0]]
    out[:, 1] = points[edges[:, 1]]
    return out.reshape(-1, points.shape[1])


def _polylines(rings: Sequence[np.ndarray], closed: bool) -> np.ndarray:
    """Concatenate polylines ``(k_i, d)`` into one NaN-separated array."""
    parts = []
    for ring in rings:
        ring = np.asarray(ring, dtype=float)
        if len(ring) == 0:
            continue
        if closed:
            ring = np.vstack([ring, ring[:1]])
        parts.append(ring)
        parts.append(np.full((1, ring.shape[1]), np.nan))
    if not parts:
        return np.zeros((0, 2))
    return np.vstack(parts)


def deviation_percent(grid: Grid) -> np.ndarray:
    """Member deviation from the rod length, ``100 (l_i - l) / l``, shape ``(m,)`` percent."""
    return 100.0 * (np.asarray(grid.edge_lengths(), float) - grid.rod_length) / grid.rod_length


def _role_masks(grid: Grid) -> list[np.ndarray]:
    """Boolean edge masks in :data:`MEMBER_TRACES` order."""
    roles = np.asarray(grid.edge_roles)
    boundary = roles == EDGE_BOUNDARY
    lines = np.asarray(grid.edge_lines)
    return [roles == EDGE_A, roles == EDGE_B, roles == EDGE_DIAGONAL,
            boundary & (lines <= 0), boundary & (lines > 0)]


def _deviation_range(deviation: np.ndarray) -> float:
    """Symmetric colour range (percent): the 98th percentile of |deviation|, at least 1 %."""
    if deviation.size == 0:
        return 10.0
    return float(max(1.0, np.percentile(np.abs(deviation), 98)))


# --------------------------------------------------------------------------- 3D views
def surface_mesh(trimmed: TrimmedSurface, count: int = 48, **style: Any) -> go.Mesh3d:
    """The trimmed surface as a light triangle mesh.

    The uv domain is sampled on a ``count x count`` lattice; triangles whose centroid lies in
    the trimmed domain are kept (the trimmed edge is therefore stepped at the lattice size;
    the exact loops are drawn as separate lines by :func:`grid_figure`).

    Parameters
    ----------
    trimmed : TrimmedSurface
    count : int
        Lattice cells per parameter direction.
    **style
        Extra ``go.Mesh3d`` properties (override the defaults).
    """
    go = _go()
    (u0, u1), (v0, v1) = trimmed.surface.domain
    u = np.linspace(u0, u1, count + 1)
    v = np.linspace(v0, v1, count + 1)
    xyz = np.asarray(trimmed.surface.evaluate_grid(u, v), float).reshape(-1, 3)
    idx = np.arange((count + 1) ** 2).reshape(count + 1, count + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    uu, vv = np.meshgrid(u, v, indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], 1)
    centroids = uv[tris].mean(axis=1)
    tris = tris[np.asarray(trimmed.contains(centroids), bool)]
    props = dict(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], i=tris[:, 0], j=tris[:, 1],
                 k=tris[:, 2], color=SURFACE_COLOUR, opacity=0.35, flatshading=False,
                 hoverinfo="skip", name="surface", showlegend=True,
                 lighting=dict(ambient=0.8, diffuse=0.3, specular=0.05))
    props.update(style)
    return go.Mesh3d(**props)


def _loop_traces(trimmed: TrimmedSurface) -> list[Any]:
    go = _go()
    loops = trimmed.loops
    traces = []
    for name, colour, indices in (("outer loop", LOOP_COLOURS[0], [0]),
                                  ("holes", LOOP_COLOURS[1], list(range(1, len(loops))))):
        rings = [np.asarray(trimmed.loop_xyz(i), float) for i in indices]
        line = _polylines(rings, closed=True)
        if len(line) == 0:
            line = np.zeros((0, 3))
        traces.append(go.Scatter3d(x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines",
                                   name=name, line=dict(color=colour, width=3, dash="dash"),
                                   hoverinfo="skip"))
    return traces


def member_lines(grid: Grid, deviation: np.ndarray | None = None
                 ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """What :func:`grid_traces` draws, as arrays: per role, in :data:`MEMBER_TRACES` order,
    ``(line, lengths, colours)``: the members as one polyline broken by NaN rows, ``(3 k, 3)``
    (m), each point's member length ``(3 k,)`` (m), and for the roles coloured by deviation
    each point's deviation from the rod length (percent, ``(3 k,)``; None for fixed colours).
    ``deviation``: :func:`deviation_percent` of the grid, if known. (The designer updates its
    figure from these, without building traces.)

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.generation import generate
    >>> roof = builtin_surface("relaxation_example")
    >>> grid = generate(roof, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
    >>> [(line.shape[1], colours is None) for line, _, colours in member_lines(grid)]
    [(3, False), (3, False), (3, False), (3, True), (3, True)]
    >>> lines = flat_member_lines(grid.report.flattening, grid)
    >>> len(lines), lines[0].shape[1]
    (5, 2)
    """
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    lengths = np.asarray(grid.edge_lengths(), float)
    deviation = deviation_percent(grid) if deviation is None else deviation
    out = []
    for (_, _, colour), mask in zip(MEMBER_TRACES, _role_masks(grid), strict=True):
        line = segments(xyz, edges[mask])
        if line.size == 0:
            line = np.zeros((0, 3))
        out.append((line, np.repeat(lengths[mask], 3),
                    np.repeat(deviation[mask], 3) if colour is None else None))
    return out


def grid_traces(grid: Grid) -> list[go.Scatter3d]:
    """The member traces of a grid, one per role, in :data:`MEMBER_TRACES` order.

    A and B members and diagonals are coloured by their deviation from the rod length
    (percent, on the figure's shared ``coloraxis``); boundary members of the outer loop and
    of the holes have fixed colours. Absent roles give empty traces, so the list always has
    the same length and names.
    """
    go = _go()
    traces = []
    for (name, width, colour), (line, per_point, shade) in zip(MEMBER_TRACES,
                                                                member_lines(grid), strict=True):
        line_style: dict[str, Any] = dict(width=width)
        if colour is None:
            line_style.update(color=shade, coloraxis="coloraxis")
        else:
            line_style.update(color=colour)
        traces.append(go.Scatter3d(
            x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines", name=name,
            line=line_style, customdata=per_point, connectgaps=False,
            hovertemplate="length %{customdata:.3f} m<extra>" + name + "</extra>"))
    return traces


def _nodes_trace(grid: Grid) -> Any:
    go = _go()
    fixed = np.asarray(grid.fixed, bool)
    xyz = np.asarray(grid.xyz, float)[fixed]
    return go.Scatter3d(x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], mode="markers",
                        name="fixed nodes", marker=dict(size=3, color="#d62728"),
                        hoverinfo="skip")


def _aspect(points: np.ndarray) -> dict[str, float]:
    """True proportions with the longest side 1.

    plotly's ``aspectmode="data"`` normalises the box to unit volume, so a shallow roof gets a
    box much larger than the camera distance and opens cropped; a manual ratio with the longest
    side 1 keeps true proportions and fits the default camera.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return dict(x=1.0, y=1.0, z=1.0)
    span = pts.max(axis=0) - pts.min(axis=0)
    span = span / span.max() if span.max() > 0 else np.ones(3)
    return dict(x=float(max(span[0], 0.02)), y=float(max(span[1], 0.02)),
                z=float(max(span[2], 0.02)))


def _scene_layout(title: str | None, points: np.ndarray) -> dict[str, Any]:
    return dict(
        title=title, margin=dict(l=0, r=0, t=40 if title else 10, b=0),
        scene=dict(aspectmode="manual", aspectratio=_aspect(points), xaxis_title="x (m)",
                   yaxis_title="y (m)", zaxis=dict(title="z (m)", nticks=4),
                   camera=dict(eye=dict(x=-0.8, y=-1.1, z=0.75))),
        legend=dict(x=0.0, y=1.0, bgcolor="rgba(255,255,255,0.6)"),
    )


def grid_figure(grid: Grid, trimmed: TrimmedSurface | None = None, *,
                title: str | None = None, surface_count: int = 48) -> go.Figure:
    """The grid on its surface in 3D.

    Parameters
    ----------
    grid : Grid
    trimmed : TrimmedSurface, optional
        When given, the trimmed surface is drawn as a light mesh with its outer loop and
        holes as dashed lines.
    title : str, optional
    surface_count : int
        Lattice density of the surface mesh (cells per parameter direction).

    Returns
    -------
    plotly.graph_objects.Figure
        Traces: ``surface``, ``outer loop``, ``holes`` (when ``trimmed`` is given), then the
        member traces of :func:`grid_traces` and the fixed nodes. Members are coloured by
        deviation from the rod length, in percent of l, on a symmetric diverging scale.

    Examples
    --------
    >>> from gridkit.cases import load_case
    >>> from gridkit.generation import generate
    >>> case = load_case("case_studies/round_hole/round_hole_quad.toml")
    >>> figure = grid_figure(generate(case.trimmed, case.guides, 6.0), case.trimmed)
    >>> [trace.name for trace in figure.data]               # one trace per role
    ['surface', 'outer loop', 'holes', 'members A', 'members B', 'diagonals',
     'boundary (outer)', 'boundary (holes)', 'fixed nodes']
    """
    go = _go()
    traces: list[Any] = []
    points = np.asarray(grid.xyz, float)
    if trimmed is not None:
        mesh = surface_mesh(trimmed, surface_count)
        traces.append(mesh)
        traces.extend(_loop_traces(trimmed))
        points = np.vstack([points, np.column_stack([mesh.x, mesh.y, mesh.z])])
    traces.extend(grid_traces(grid))
    traces.append(_nodes_trace(grid))
    fig = go.Figure(traces)
    span = _deviation_range(deviation_percent(grid))
    fig.update_layout(
        **_scene_layout(title, points),
        coloraxis=dict(colorscale=DEVIATION_COLORSCALE, cmin=-span, cmax=span,
                       colorbar=dict(title="l<sub>i</sub> - l<br>(% of l)", len=0.6)),
    )
    return fig


def _curve_points(curve: Any, count: int = 200) -> np.ndarray:
    """Sample a NurbsCurve (a degree-1 curve gives its control points) or pass an array."""
    if getattr(curve, "degree", None) == 1 and not getattr(curve, "is_rational", True):
        return np.asarray(curve.control_points, float)
    if hasattr(curve, "sample"):
        return np.asarray(curve.sample(count), float)
    return np.asarray(curve, float)


def surface_figure(trimmed: TrimmedSurface, guides: Sequence[Guide] = (), *,
                   flattening: Flattening | None = None,
                   families: Sequence[GuideFamily] = (), title: str | None = None,
                   surface_count: int = 48) -> go.Figure:
    """The trimmed surface in 3D, optionally with guides or guide families mapped onto it.

    Parameters
    ----------
    trimmed : TrimmedSurface
    guides : sequence of Guide
        Drawn on the surface (Fig 14); needs ``flattening`` for guides given in the flat plane.
    flattening : Flattening, optional
        Maps flat-plane curves (guides, families) back to uv (``Flattening.to_uv``).
    families : sequence of GuideFamily
        Families of flat-plane guide lines (Fig 18); parts outside the lattice are dropped.
    """
    go = _go()
    traces: list[Any] = [surface_mesh(trimmed, surface_count), *_loop_traces(trimmed)]
    colours = ("#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd")

    def to_xyz(uv: np.ndarray) -> np.ndarray:
        out = np.full((len(uv), 3), np.nan)
        ok = np.all(np.isfinite(uv), axis=1)
        if ok.any():
            out[ok] = np.asarray(trimmed.surface.evaluate(uv[ok]), float)
        return out

    for index, family in enumerate(families):
        if flattening is None:
            raise GridkitError("surface_figure: families need flattening= to map back to uv")
        rings = [np.asarray(flattening.to_uv(_curve_points(line)), float)
                 for line in family.lines]
        line = to_xyz(_polylines(rings, closed=False))
        traces.append(go.Scatter3d(x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines",
                                   name=f"family {index + 1}", hoverinfo="skip",
                                   line=dict(color=colours[index % 4], width=2)))
    for index, guide in enumerate(guides):
        uv = _guide_uv(guide, flattening)
        line = to_xyz(uv)
        traces.append(go.Scatter3d(x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines",
                                   name=f"guide {index + 1}", hoverinfo="skip",
                                   line=dict(color=colours[index % 4], width=8)))
    fig = go.Figure(traces)
    mesh = traces[0]
    fig.update_layout(**_scene_layout(title, np.column_stack([mesh.x, mesh.y, mesh.z])))
    return fig


def _guide_uv(guide: Any, flattening: Flattening | None) -> np.ndarray:
    """uv samples of a Guide (any space), a 2D uv NurbsCurve or a (k, 2) uv polyline."""
    space = getattr(guide, "space", "uv")
    curve = getattr(guide, "curve", guide)
    if space == "uv":
        return _curve_points(curve)
    if flattening is None:
        raise GridkitError(f"a guide in space {space!r} needs flattening= to be drawn")
    flat = _curve_points(guide.to_flat(flattening))
    return np.asarray(flattening.to_uv(flat), float)


def lattice_figure(flattening: Flattening, trimmed: TrimmedSurface | None = None, *,
                   title: str | None = None) -> go.Figure:
    """The discretised complete surface in 3D: the flattening's N x M lattice (Fig 9).

    Parameters
    ----------
    flattening : Flattening
        Its ``xyz (N + 1, M + 1, 3)`` lattice points are joined along both parameter directions
        in one NaN-separated trace.
    trimmed : TrimmedSurface, optional
        Adds the trimming loops (defaults to ``flattening.trimmed``).
    """
    go = _go()
    xyz = np.asarray(flattening.xyz, float)
    rows = [xyz[i] for i in range(xyz.shape[0])]
    cols = [xyz[:, j] for j in range(xyz.shape[1])]
    line = _polylines(rows + cols, closed=False)
    traces: list[Any] = [go.Scatter3d(x=line[:, 0], y=line[:, 1], z=line[:, 2], mode="lines",
                                      name="lattice", hoverinfo="skip",
                                      line=dict(color="#5a6b7d", width=1.5))]
    trimmed = trimmed if trimmed is not None else getattr(flattening, "trimmed", None)
    if trimmed is not None:
        traces.extend(_loop_traces(trimmed))
    fig = go.Figure(traces)
    fig.update_layout(**_scene_layout(title, xyz))
    return fig


# --------------------------------------------------------------------------- flat view
def flat_figure(flattening: Flattening, families: Sequence[GuideFamily] = (),
                grid: Grid | None = None, *, lattice: bool = True,
                title: str | None = None, webgl: bool = True) -> go.Figure:
    """The flattened plane: lattice, mapped trimming loops, guide families, grid (Figs 12-17).

    Parameters
    ----------
    flattening : Flattening
        Its lattice ``flat (N + 1, M + 1, 2)`` is drawn as thin grey lines (Fig 12) and its
        trimming loops ``loops_flat()`` as the outer loop and holes (Fig 13).
    families : sequence of GuideFamily
        Each family's lines in one trace, with the initial guide (offset 0) drawn thick
        (Figs 15-16).
    grid : Grid, optional
        The grid's members mapped to the plane by ``flattening.to_flat(grid.uv)``, one trace
        per role (Fig 17).
    lattice : bool
        Draw the lattice.
    webgl : bool
        Draw with ``Scattergl`` (fast for large grids) or plain SVG ``Scatter``.

    Returns
    -------
    plotly.graph_objects.Figure
        Equal axis scales, metres.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.flattening import flatten
    >>> figure = flat_figure(flatten(builtin_surface("round_hole"), resolution=(16, 12)))
    >>> figure.layout.yaxis.scaleanchor                     # metres the same along x and y
    'x'
    """
    go = _go()
    scatter = go.Scattergl if webgl else go.Scatter
    traces: list[Any] = []
    if lattice:
        flat = np.asarray(flattening.flat, float)
        rows = [flat[i] for i in range(flat.shape[0])]
        cols = [flat[:, j] for j in range(flat.shape[1])]
        line = _polylines(rows + cols, closed=False)
        traces.append(scatter(x=line[:, 0], y=line[:, 1], mode="lines", name="lattice",
                                   line=dict(color="#b0b0b0", width=1), hoverinfo="skip"))
    loops = [np.asarray(loop, float) for loop in flattening.loops_flat()]
    for name, colour, rings in (("outer loop", LOOP_COLOURS[0], loops[:1]),
                                ("holes", LOOP_COLOURS[1], loops[1:])):
        line = _polylines(rings, closed=True)
        if len(line) == 0:
            line = np.zeros((0, 2))
        traces.append(scatter(x=line[:, 0], y=line[:, 1], mode="lines", name=name,
                                   line=dict(color=colour, width=2.5), hoverinfo="skip"))
    colours = ("#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd")
    for index, family in enumerate(families):
        offsets = np.asarray(family.offsets)
        colour = colours[index % len(colours)]
        others = [_curve_points(c) for c, o in zip(family.lines, offsets, strict=True) if o != 0]
        initial = [_curve_points(c) for c, o in zip(family.lines, offsets, strict=True) if o == 0]
        line = _polylines(others, closed=False)
        if len(line):
            traces.append(scatter(x=line[:, 0], y=line[:, 1], mode="lines",
                                       name=f"family {index + 1}", hoverinfo="skip",
                                       line=dict(color=colour, width=1)))
        line = _polylines(initial, closed=False)
        if len(line):
            traces.append(scatter(x=line[:, 0], y=line[:, 1], mode="lines",
                                       name=f"guide {index + 1}", hoverinfo="skip",
                                       line=dict(color=colour, width=4)))
    if grid is not None:
        traces.extend(t for t in flat_grid_traces(flattening, grid, webgl=webgl) if len(t.x))
    fig = go.Figure(traces)
    fig.update_layout(title=title, margin=dict(l=10, r=10, t=40 if title else 10, b=10),
                      xaxis=dict(title="x (m, flat)"),
                      yaxis=dict(title="y (m, flat)", scaleanchor="x", scaleratio=1),
                      plot_bgcolor="white")
    return fig


def flat_grid_traces(flattening: Flattening, grid: Grid, *, webgl: bool = True) -> list[Any]:
    """The grid's members in the flat plane, one ``Scattergl`` (or ``Scatter``) per role.

    Nodes are mapped by ``flattening.to_flat(grid.uv)``. Like :func:`grid_traces`, the list
    always has the :data:`MEMBER_TRACES` names in order (empty traces for absent roles).
    """
    go = _go()
    scatter = go.Scattergl if webgl else go.Scatter
    traces = []
    for (name, _, _), line in zip(MEMBER_TRACES, flat_member_lines(flattening, grid),
                                  strict=True):
        traces.append(scatter(x=line[:, 0], y=line[:, 1], mode="lines", name=name,
                                   line=dict(color=ROLE_COLOURS[name], width=1.5),
                                   hoverinfo="skip"))
    return traces


def flat_member_lines(flattening: Flattening, grid: Grid) -> list[np.ndarray]:
    """What :func:`flat_grid_traces` draws, as arrays: per role, in :data:`MEMBER_TRACES`
    order, the members in the flat plane as one polyline broken by NaN rows, ``(3 k, 2)``
    (m)."""
    flat_nodes = np.asarray(flattening.to_flat(np.asarray(grid.uv, float)), float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    out = []
    for mask in _role_masks(grid):
        line = segments(flat_nodes, edges[mask])
        out.append(line if line.size else np.zeros((0, 2)))
    return out


# --------------------------------------------------------------------------- charts
HISTORY_SERIES = (("delta", "delta (m), eq (20)", False),
                  ("energy", "energy (fair relaxation)", True),
                  ("max_force", "max force", True),
                  ("kinetic_energy", "kinetic energy", True))


def history_figure(history: Mapping[str, Any], *, title: str | None = None) -> go.Figure:
    """Relaxation history: delta and the energy (fair) or the maximum force and the kinetic
    energy (particle spring) against iteration.

    Parameters
    ----------
    history : mapping
        ``RelaxReport.history``: arrays ``delta``, ``energy``, ``max_force``,
        ``kinetic_energy``, one value per iteration of the particle spring or per accepted step
        of the fair method (missing series are skipped). A ``RelaxReport``, or a relaxed Grid
        carrying one, is accepted too.

    Returns
    -------
    plotly.graph_objects.Figure
        One row per series, shared iteration axis; force and energy on log scales.
    """
    from plotly.subplots import make_subplots

    go = _go()
    history = getattr(history, "report", history)
    history = getattr(history, "history", history)
    series = [(key, label, log) for key, label, log in HISTORY_SERIES if key in history]
    if not series:
        raise GridkitError("history_figure: history has none of "
                           + ", ".join(key for key, _, _ in HISTORY_SERIES))
    fig = make_subplots(rows=len(series), cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=[label for _, label, _ in series])
    for row, (key, _label, log) in enumerate(series, start=1):
        values = np.asarray(history[key], float)
        fig.add_trace(go.Scatter(x=np.arange(1, len(values) + 1), y=values, mode="lines",
                                 name=key, line=dict(width=2)), row=row, col=1)
        if log and np.all(values[np.isfinite(values)] > 0):
            fig.update_yaxes(type="log", row=row, col=1)
    fig.update_xaxes(title_text="iteration", row=len(series), col=1)
    fig.update_layout(title=title, showlegend=False, height=220 * len(series) + 60,
                      margin=dict(l=50, r=20, t=60 if title else 30, b=40))
    return fig


def length_histogram(grid: Grid, *, bins: int = 40, title: str | None = None) -> go.Figure:
    """Histogram of member lengths, stacked by role, with the rod length marked.

    Parameters
    ----------
    grid : Grid
    bins : int
        Number of bins over the full length range.
    """
    go = _go()
    lengths = np.asarray(grid.edge_lengths(), float)
    lo, hi = (float(lengths.min()), float(lengths.max())) if lengths.size else (0.0, 1.0)
    size = max((hi - lo) / bins, 1e-9)
    traces = []
    for (name, _, _), mask in zip(MEMBER_TRACES, _role_masks(grid), strict=True):
        if mask.any():
            traces.append(go.Histogram(x=lengths[mask], name=name,
                                       marker_color=ROLE_COLOURS[name],
                                       xbins=dict(start=lo, end=hi + size, size=size)))
    fig = go.Figure(traces)
    fig.add_vline(x=grid.rod_length, line=dict(color="#d62728", dash="dash"),
                  annotation_text=f"l = {grid.rod_length:g} m")
    fig.update_layout(barmode="stack", title=title, xaxis_title="member length (m)",
                      yaxis_title="members", bargap=0.02,
                      margin=dict(l=50, r=20, t=50 if title else 30, b=40))
    return fig


def turning_histogram(grid: Grid, *, bins: int = 40, title: str | None = None) -> go.Figure:
    """Distribution of turning angles along continuous members (fluidity), in degrees.

    Uses :func:`gridkit.metrics.turning_angles`; the 95th percentile is marked.
    """
    from gridkit.metrics import turning_angles

    go = _go()
    angles = np.asarray(turning_angles(grid), float)
    fig = go.Figure([go.Histogram(x=angles, nbinsx=bins, name="turning angle",
                                  marker_color="#1f77b4")])
    if angles.size:
        p95 = float(np.percentile(angles, 95))
        fig.add_vline(x=p95, line=dict(color="#d62728", dash="dash"),
                      annotation_text=f"95th percentile {p95:.1f} deg")
    fig.update_layout(title=title, xaxis_title="turning angle (deg)", yaxis_title="nodes",
                      bargap=0.02, margin=dict(l=50, r=20, t=50 if title else 30, b=40))
    return fig
