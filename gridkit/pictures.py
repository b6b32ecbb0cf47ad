"""Static pictures of surfaces, flattenings, grids and relaxation histories (matplotlib).

The interactive views are :mod:`gridkit.viz` (plotly); these are their still counterparts, for
places without a browser engine or a kernel: the pictures of ``docs/`` (drawn by
``scripts/render_docs.py``) and the images each notebook stores beside its interactive figures,
so that a notebook viewer (a code-hosting site, nbviewer) shows the paper's figures. They are
drawn with matplotlib's Agg canvas, with no pyplot state and no browser (plotly's static export
needs one). The colours are those of :mod:`gridkit.viz`: members by their deviation from the
rod length on :data:`gridkit.viz.DEVIATION_COLORSCALE`, loops in
:data:`gridkit.viz.LOOP_COLOURS`, families by :data:`gridkit.viz.ROLE_COLOURS`.

Two levels:

- ``draw_*(ax, ...)`` draw into a matplotlib ``Axes`` (3D axes for the 3D views), to compose
  figures of several panels;
- ``*_picture(...)`` return a :class:`Picture` of one view, which a notebook displays as a PNG
  (``_repr_png_``) and :meth:`Picture.save` writes atomically.

matplotlib comes with the ``viz`` extra; it is imported inside the functions, so
``import gridkit.pictures`` stays light.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._extras import require
from gridkit.grid import EDGE_A, EDGE_B, EDGE_BOUNDARY, EDGE_DIAGONAL

if TYPE_CHECKING:  # pragma: no cover - typing only
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from gridkit.flattening import Flattening
    from gridkit.grid import Grid
    from gridkit.guides import GuideFamily
    from gridkit.trim import TrimmedSurface

__all__ = ["DPI", "Picture", "draw_flat", "draw_grid_3d", "draw_history", "draw_plan",
           "draw_surface", "flat_picture", "grid_picture", "history_picture", "new_figure",
           "surface_picture"]

DPI = 100
"""Resolution of :meth:`Picture.png` (dots per inch); the notebooks' images use it."""

# the plotly views' colours (gridkit.viz), by role code
_ROLE_COLOURS = {EDGE_A: "#1f77b4", EDGE_B: "#2ca02c", EDGE_DIAGONAL: "#ff7f0e"}
_OUTER, _HOLES = "#1b1b1b", "#8b1a9b"
_SURFACE_RGB = np.array([0.73, 0.80, 0.88])
_LIGHT = np.array([-0.4, -0.5, 0.77]) / np.linalg.norm([-0.4, -0.5, 0.77])


def _mpl() -> Any:
    """matplotlib, or one line naming the ``viz`` extra."""
    return require("matplotlib", "viz", "gridkit.pictures (static pictures)")


def _deviation_cmap() -> Any:
    from matplotlib.colors import LinearSegmentedColormap

    from gridkit.viz import DEVIATION_COLORSCALE

    return LinearSegmentedColormap.from_list("deviation", [tuple(s) for s in
                                                           DEVIATION_COLORSCALE])


# --------------------------------------------------------------------------- the picture
@dataclass(frozen=True, eq=False)
class Picture:
    """A drawn matplotlib figure: a PNG in a notebook, a file with :meth:`save`.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure (an Agg canvas, not managed by pyplot).
    title : str
        What it shows (its ``repr``).
    """

    figure: Figure
    title: str = ""

    def png(self, dpi: int = DPI) -> bytes:
        """The picture as PNG bytes at ``dpi``, cropped to what is drawn, white background."""
        buffer = io.BytesIO()
        self.figure.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight",
                            facecolor="white", metadata={"Software": None})
        return buffer.getvalue()

    def save(self, path: str | os.PathLike[str], dpi: int = DPI) -> str:
        """Write the PNG to ``path`` atomically; returns the path."""
        from pathlib import Path

        from gridkit._atomic import bytes_producer, write_file

        target = Path(path)
        write_file(target, bytes_producer(lambda: self.png(dpi)))
        return os.fspath(target)

    def _repr_png_(self) -> bytes:
        return self.png()

    def __repr__(self) -> str:
        return f"Picture({self.title!r})"


def new_figure(size: tuple[float, float]) -> Figure:
    """A matplotlib ``Figure`` of ``size`` inches on an Agg canvas (no pyplot)."""
    _mpl()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=size)
    FigureCanvasAgg(figure)
    return figure


# --------------------------------------------------------------------------- drawing
def _surface_triangles(trimmed: TrimmedSurface, count: int = 60) -> np.ndarray:
    """``(t, 3, 3)`` xyz of the lattice triangles whose centroid is in the trimmed domain."""
    (u0, u1), (v0, v1) = trimmed.surface.domain
    u = np.linspace(u0, u1, count + 1)
    v = np.linspace(v0, v1, count + 1)
    xyz = np.asarray(trimmed.surface.evaluate_grid(u, v), float).reshape(-1, 3)
    idx = np.arange((count + 1) ** 2).reshape(count + 1, count + 1)
    a, b, c, d = (idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(),
                  idx[:-1, 1:].ravel())
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    uu, vv = np.meshgrid(u, v, indexing="ij")
    uv = np.stack([uu.ravel(), vv.ravel()], 1)
    keep = np.asarray(trimmed.contains(uv[tris].mean(axis=1)), bool)
    return xyz[tris[keep]]


def _equal_3d(ax: Axes, points: np.ndarray, z_exaggeration: float = 1.0) -> None:
    """True proportions (heights times ``z_exaggeration``) over the box of ``points``."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = hi - lo
    ax.set_box_aspect((span[0], span[1], max(span[2] * z_exaggeration, 0.05 * span.max())),
                      zoom=1.0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])


def draw_surface(ax: Axes, trimmed: TrimmedSurface, *, alpha: float = 0.35,
                 loops: bool = True) -> np.ndarray:
    """The trimmed surface as shaded triangles on 3D axes, its loops dashed.

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.Axes3D
    trimmed : TrimmedSurface
    alpha : float
        Opacity of the surface.
    loops : bool
        Draw the outer loop (black) and the holes (purple), dashed.

    Returns
    -------
    (k, 3) float
        The triangle corners drawn (m), for the axes' limits.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tris = _surface_triangles(trimmed)
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    shade = 0.55 + 0.45 * np.abs(normal @ _LIGHT)
    colours = np.column_stack([shade[:, None] * _SURFACE_RGB, np.full(len(tris), alpha)])
    ax.add_collection3d(Poly3DCollection(tris, facecolors=colours, edgecolors="none"))
    if loops:
        for index in range(len(trimmed.loops)):
            ring = np.asarray(trimmed.loop_xyz(index), float)
            ring = np.vstack([ring, ring[:1]])
            ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color=_OUTER if index == 0 else _HOLES,
                    lw=1.2, ls="--")
    return tris.reshape(-1, 3)


def draw_grid_3d(ax: Axes, grid: Grid, trimmed: TrimmedSurface | None = None, *,
                 colour_by_deviation: bool = True, z_exaggeration: float = 1.0,
                 lw: float = 0.8, span: float | None = None) -> Any:
    """The grid's members on 3D axes (with the surface when ``trimmed`` is given).

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.Axes3D
    grid : Grid
    trimmed : TrimmedSurface, optional
        Drawn below the members (:func:`draw_surface`).
    colour_by_deviation : bool
        A, B members and diagonals coloured by ``100 (l_i - l) / l`` (blue short, dark exact,
        red long, as :func:`gridkit.viz.grid_figure`), or by role.
    z_exaggeration : float
        Heights are drawn this many times taller.
    lw : float
        Line width (points); boundary members are 1.8 times wider.
    span : float, optional
        Half-range of the colour scale (percent); default the 98th percentile of the absolute
        deviations, at least 1 %.

    Returns
    -------
    matplotlib.collections.Collection or None
        The deviation-coloured members (for a colour bar), None when coloured by role.
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    from gridkit.viz import _deviation_range, deviation_percent

    xyz = np.asarray(grid.xyz, float)
    points = xyz if trimmed is None else np.vstack([xyz, draw_surface(ax, trimmed)])
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    roles = np.asarray(grid.edge_roles)
    lines = np.asarray(grid.edge_lines)
    seg = xyz[edges]
    inner = roles != EDGE_BOUNDARY
    mappable = None
    if colour_by_deviation:
        from matplotlib.colors import TwoSlopeNorm

        dev = deviation_percent(grid)
        span = span or _deviation_range(dev[inner])
        coll = Line3DCollection(seg[inner], cmap=_deviation_cmap(), linewidths=lw,
                                norm=TwoSlopeNorm(vcenter=0.0, vmin=-span, vmax=span))
        coll.set_array(dev[inner])
        ax.add_collection3d(coll)
        mappable = coll
    else:
        colours = [_ROLE_COLOURS[r] for r in roles[inner]]
        ax.add_collection3d(Line3DCollection(seg[inner], colors=colours, linewidths=lw))
    for mask, colour in (((roles == EDGE_BOUNDARY) & (lines <= 0), _OUTER),
                         ((roles == EDGE_BOUNDARY) & (lines > 0), _HOLES)):
        if mask.any():
            ax.add_collection3d(Line3DCollection(seg[mask], colors=colour, linewidths=lw * 1.8))
    _equal_3d(ax, points, z_exaggeration)
    ax.set_axis_off()
    return mappable


def draw_flat(ax: Axes, flattening: Flattening, families: Sequence[GuideFamily] = (),
              grid: Grid | None = None, *, lattice: bool = True, guides: bool = True) -> None:
    """The flat plane on 2D axes: lattice, trimming loops, guide families, grid (Figs 12-17).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    flattening : Flattening
        Its lattice ``flat`` (grey) and its loops ``loops_flat()``.
    families : sequence of GuideFamily
        Each family's lines; the initial guide (offset 0) in red when ``guides``.
    grid : Grid, optional
        Its members mapped by ``flattening.to_flat(grid.uv)``, coloured by role.
    lattice, guides : bool
        Draw the lattice; mark the initial guides.
    """
    from matplotlib.collections import LineCollection

    if lattice:
        flat = np.asarray(flattening.flat, float)
        rows = [flat[i] for i in range(flat.shape[0])] + [flat[:, j]
                                                           for j in range(flat.shape[1])]
        ax.add_collection(LineCollection(rows, colors="#b8b8b8", linewidths=0.4))
    for index, loop in enumerate(flattening.loops_flat()):
        loop = np.vstack([loop, loop[:1]])
        ax.plot(loop[:, 0], loop[:, 1], color=_OUTER if index == 0 else _HOLES, lw=1.4)
    colours = (_ROLE_COLOURS[EDGE_A], _ROLE_COLOURS[EDGE_B])
    for index, family in enumerate(families):
        for line, offset in zip(family.lines, np.asarray(family.offsets), strict=True):
            pts = np.asarray(line.sample(200), float)
            if offset == 0 and guides:
                ax.plot(pts[:, 0], pts[:, 1], color="#d62728", lw=2.2, zorder=5)
            else:
                ax.plot(pts[:, 0], pts[:, 1], color=colours[index % 2], lw=0.6)
    if grid is not None:
        flat_nodes = np.asarray(flattening.to_flat(np.asarray(grid.uv, float)), float)
        edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
        roles = np.asarray(grid.edge_roles)
        lines = np.asarray(grid.edge_lines)
        colours = [_HOLES if (r == EDGE_BOUNDARY and k > 0) else _ROLE_COLOURS.get(r, _OUTER)
                   for r, k in zip(roles, lines, strict=True)]
        ax.add_collection(LineCollection(flat_nodes[edges], colors=colours, linewidths=0.7))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m, flat)")
    ax.set_ylabel("y (m, flat)")


def draw_plan(ax: Axes, grid: Grid, *, marked: np.ndarray | None = None,
              lw: float = 0.6) -> None:
    """The grid in plan (x, y, m) on 2D axes, members by role, ``marked`` nodes in red.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    grid : Grid
    marked : (k,) int, optional
        Node indices to mark (for example the kinked joints of a line).
    lw : float
        Member line width (points); boundary members are 1.5 times wider.
    """
    from matplotlib.collections import LineCollection

    xy = np.asarray(grid.xyz, float)[:, :2]
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    roles = np.asarray(grid.edge_roles)
    lines = np.asarray(grid.edge_lines)
    colours = [_HOLES if (r == EDGE_BOUNDARY and k > 0) else _ROLE_COLOURS.get(r, _OUTER)
               for r, k in zip(roles, lines, strict=True)]
    widths = np.where(roles == EDGE_BOUNDARY, 1.5 * lw, lw)
    ax.add_collection(LineCollection(xy[edges], colors=colours, linewidths=widths))
    if marked is not None and len(marked):
        marked = np.asarray(marked, np.intp)
        ax.plot(xy[marked, 0], xy[marked, 1], "o", color="#d62728", ms=2.5, zorder=5)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_history(ax: Axes, history: Mapping[str, Any], label: str | None = None) -> None:
    """delta (eq 20) against iteration on 2D axes, from ``RelaxReport.history``."""
    delta = np.asarray(history["delta"], float)
    ax.plot(np.arange(1, len(delta) + 1), delta, lw=1.8, label=label)
    ax.set_xlabel("iteration")
    ax.set_ylabel("delta (m), eq (20)")
    ax.grid(alpha=0.3)


# --------------------------------------------------------------------------- pictures
def surface_picture(trimmed: TrimmedSurface, *, title: str | None = None,
                    size: tuple[float, float] = (7.0, 4.5)) -> Picture:
    """The trimmed surface in 3D with its loops (Fig 8), as :func:`gridkit.viz.surface_figure`.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> picture = surface_picture(builtin_surface("round_hole"), title="round hole")
    >>> picture, picture.png()[:4]
    (Picture('round hole'), b'\\x89PNG')
    """
    figure = new_figure(size)
    ax = figure.add_subplot(projection="3d")
    _equal_3d(ax, draw_surface(ax, trimmed, alpha=0.6))
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    return Picture(figure, title or "surface")


def grid_picture(grid: Grid, trimmed: TrimmedSurface | None = None, *,
                 title: str | None = None, z_exaggeration: float = 1.0,
                 view: tuple[float, float] = (35.0, -60.0), lw: float = 0.7,
                 size: tuple[float, float] = (9.0, 5.5)) -> Picture:
    """The grid on its surface in 3D, members by deviation from l, with a colour bar.

    The still of :func:`gridkit.viz.grid_figure`.

    Parameters
    ----------
    grid : Grid
    trimmed : TrimmedSurface, optional
        Draws the surface and its loops.
    title : str, optional
        Default: the node and member counts.
    z_exaggeration : float
        Heights drawn this many times taller (shallow roofs).
    view : (float, float)
        Elevation and azimuth of the camera (degrees).
    lw : float
        Member line width (points).
    size : (float, float)
        Figure size (inches).

    Examples
    --------
    >>> from gridkit.cases import load_case
    >>> from gridkit.generation import generate
    >>> case = load_case("case_studies/round_hole/round_hole_quad.toml")
    >>> grid_picture(generate(case.trimmed, case.guides, 6.0), case.trimmed)
    Picture('... nodes, ... members')
    """
    figure = new_figure(size)
    ax = figure.add_subplot(projection="3d")
    mappable = draw_grid_3d(ax, grid, trimmed, z_exaggeration=z_exaggeration, lw=lw)
    ax.view_init(elev=view[0], azim=view[1])
    figure.colorbar(mappable, ax=ax, shrink=0.55, label="l_i - l (% of l)")
    title = title or f"{grid.n_nodes} nodes, {grid.n_edges} members"
    ax.set_title(title)
    return Picture(figure, title)


def flat_picture(flattening: Flattening, families: Sequence[GuideFamily] = (),
                 grid: Grid | None = None, *, lattice: bool = True, title: str | None = None,
                 size: tuple[float, float] = (7.0, 5.5)) -> Picture:
    """The flat plane (Figs 12-17), the still of :func:`gridkit.viz.flat_figure`.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.flattening import flatten
    >>> flat_picture(flatten(builtin_surface("round_hole"), resolution=(16, 12)))
    Picture('flat plane')
    """
    figure = new_figure(size)
    ax = figure.add_subplot()
    draw_flat(ax, flattening, families, grid, lattice=lattice)
    if title:
        ax.set_title(title)
    return Picture(figure, title or "flat plane")


def history_picture(history: Any, *, title: str | None = None,
                    size: tuple[float, float] = (6.0, 3.5)) -> Picture:
    """delta against iteration (Fig 22), the still of :func:`gridkit.viz.history_figure`.

    Parameters
    ----------
    history : mapping, RelaxReport or relaxed Grid
        ``RelaxReport.history`` (its ``delta``), or what carries it.
    """
    history = getattr(history, "report", history)
    history = getattr(history, "history", history)
    figure = new_figure(size)
    ax = figure.add_subplot()
    draw_history(ax, history)
    if title:
        ax.set_title(title)
    return Picture(figure, title or "relaxation history")
