"""The interactive grid designer: live guide-line, rod-length and relaxation controls.

:class:`Designer` wraps the pipeline ``generate -> (relax) -> measure`` behind ipywidgets
controls and two plotly ``FigureWidget`` views (the grid in 3D, the flat plane with the
guide-lines). ipywidgets and plotly are imported when a Designer is built, never by
``import gridkit``.

Guide-line controls
-------------------
The designer starts from the case's guides (or, for a bare surface, the two diagonals of the
uv domain) and reshapes them in the flat plane, in metres, with the pure geometry of
:mod:`gridkit.design` (the one a case file's ``[design]`` table and a sweep use):

- ``cross x`` / ``cross y`` move both guides together, so their crossing point moves;
- ``rotate i`` turns guide i about the crossing point of the two guides (about its own
  midpoint when there is a single guide or they do not cross), in degrees;
- ``bend i`` bows guide i sideways: a parabolic offset ``4 s (1 - s) bend`` along the normal
  of its chord, ``s`` the arc-length fraction (0 at either end, ``bend`` metres at the middle).

With every control at zero the guides are the starting ones (sampled at :data:`GUIDE_SAMPLES`
points and interpolated by a cubic). A case with a ``[design]`` table starts with the controls
at its values. The flattening is computed once per surface and passed to
every regeneration (``generate(..., flattening=...)``).

Guide smoothing
---------------
The flattening is piecewise bilinear, so a guide mapped into the flat plane can bend locally
(near the British Museum's Reading Room, for example), and advancing it by tens of metres would
fold (``generate`` refuses with a ``GuideFoldError``). As ``generate(guide_smoothing="auto")``
does for uv guides, the designer then replaces each of its flat-plane guides by
:func:`gridkit.guides.smooth_flat` with knots 1/8, then 1/4, then 1/2 of its length apart
(:data:`gridkit.guides.SMOOTHING_LADDER`), the first step at which none folds
(:func:`gridkit.design.generate_designed`); the status line gives the largest deviation from
the unsmoothed guide.
"""

from __future__ import annotations

import asyncio
import html
import math
import os
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._extras import require
from gridkit.design import (
    GUIDE_SAMPLES,
    GuideDesign,
    _generate_designed,
    _pivot,
    bend_guide,
    designed_guides,
    reshape,
    start_points,
)
from gridkit.errors import GridkitError, GuideError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.cases import Case
    from gridkit.flattening import Flattening
    from gridkit.grid import Grid
    from gridkit.guides import Guide
    from gridkit.relaxation import FairParams, ParticleSpringParams
    from gridkit.trim import TrimmedSurface

__all__ = ["GUIDE_SAMPLES", "MEASURE_ROWS", "Designer", "bend_guide", "measures_html"]

MEASURE_ROWS: tuple[tuple[str, str, str], ...] = (
    ("nodes", "nodes", "{:d}"),
    ("members", "members", "{:d}"),
    ("delta", "delta, eq (20) (m)", "{:.4f}"),
    ("length_min", "shortest member (m)", "{:.3f}"),
    ("length_mean", "mean member (m)", "{:.3f}"),
    ("length_max", "longest member (m)", "{:.3f}"),
    ("length_cv", "length cv", "{:.4f}"),
    ("short_rods", "short rods", "{:d}"),
    ("panel_planarity", "panel planarity", "{:.4f}"),
    ("length_classes", "length classes", "{:d}"),
    ("turning_max_deg", "max turning (deg)", "{:.2f}"),
    ("turning_p95_deg", "p95 turning (deg)", "{:.2f}"),
)
"""(key, label, format) of the measures shown beside the view, in order."""

#: seconds by which a view in the browser must have applied an edit of its figure (each view
#: acknowledges every edit); past it the view is rebuilt (see :class:`_ViewWatch`). A 3D edit
#: took up to 2 s to be applied on this machine under load; a lost one never is.
VIEW_ACK_SECONDS = 15.0
#: the most times one view is rebuilt in a session (a browser that is just slow stops costing
#: re-renders after this many)
VIEW_REBUILDS = 3

FAIR_FIELDS = (("fairness_weight", "fairness"),)
"""The fair method's controls: the fairness weight, the designer's length/fluency trade-off."""
RELAX_FIELDS = (("k_spring", "k_spring"), ("k_curve", "k_curve"), ("k_surface", "k_surface"),
                ("damping", "c (damping)"), ("dt", "dt"), ("iterations", "iterations"))
"""The particle-spring method's controls (the paper's parameters)."""


# --------------------------------------------------------------------------- pure helpers
def _fmt(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    try:
        if "d" in fmt:
            return fmt.format(int(value))
        value = float(value)
        return "-" if not math.isfinite(value) else fmt.format(value)
    except (TypeError, ValueError):
        return html.escape(str(value))


def measures_html(measures: dict[str, Any], previous: dict[str, Any] | None = None) -> str:
    """An HTML table of the measures in :data:`MEASURE_ROWS`.

    With ``previous`` (for example the unrelaxed grid's measures) a second column shows them.
    """
    head = "<tr><th style='text-align:left'>measure</th><th>value</th>"
    head += "<th>before relax</th></tr>" if previous else "</tr>"
    rows = []
    for key, label, fmt in MEASURE_ROWS:
        if key not in measures:
            continue
        row = f"<tr><td>{html.escape(label)}</td><td style='text-align:right'>" \
              f"{_fmt(measures[key], fmt)}</td>"
        if previous:
            row += f"<td style='text-align:right'>{_fmt(previous.get(key), fmt)}</td>"
        rows.append(row + "</tr>")
    return ("<table class='gridkit-measures' style='border-collapse:collapse;font-size:12px'>"
            + head + "".join(rows) + "</table>")


def _error_html(message: str) -> str:
    return ("<div class='gridkit-error' style='color:#b00020;font-weight:600;max-width:320px'>"
            + html.escape(message) + "</div>")


# --------------------------------------------------------------------------- Designer
class Designer:
    """Interactive grid designer for a case or a trimmed surface.

    Parameters
    ----------
    source : Case or TrimmedSurface
        A :class:`gridkit.cases.Case` (its surface, guides, rod length, pattern and relaxation
        parameters are the starting values) or a :class:`gridkit.trim.TrimmedSurface`.
    guides : sequence of Guide, optional
        Starting guides (one or two); default the case's guides, or the two diagonals of the
        surface's uv domain.
    rod_length : float, optional
        Starting rod length (m); default the case's, or 1/20 of the flat plane's larger side.
    pattern : {"quad", "triangle", "single"}, optional
        ``"single"`` (two guides only): guide 1 alone, the single-family pattern.
    relax_params : FairParams or ParticleSpringParams, optional
        The starting relaxation method and parameters; default the case's, or ``FairParams()``.
    flattening : Flattening, optional
        Reuse a flattening of the same surface; default ``flatten(trimmed, resolution,
        method=flattening_method)``.
    flattening_method : str, optional
        The starting flattening method (a key of :data:`gridkit.flattening.METHODS`); default
        the case's ``flattening_method``, the given flattening's method, or ``"equal_area"``.
        The ``flattening`` dropdown changes it (the flat plane, and with it the guides, are
        then those of the new method; the controls keep their values).
    resolution : (int, int), optional
        Flattening resolution when ``flattening`` is not given; default the case's.
    design : GuideDesign, optional
        Starting values of the guide-line controls; default the case's ``[design]`` (all zero
        without one). A case's merge tolerance is used too, so a case with a ``[design]``
        table shows the grid ``gridkit run`` generates for it.
    export_path : str
        Default path of the Export button. The ``export_format`` dropdown offers every format
        of :data:`gridkit.exchange.FORMATS` that gridkit writes (STEP, IGES, BREP, .3dm, IFC,
        STL, OBJ, DXF, CSV, JSON); choosing one sets the path's suffix, and a path typed with
        one of their suffixes shows its format. The design surface goes along to the formats
        that can carry it.
    figure_height : int
        Height of each view in pixels.

    Attributes
    ----------
    grid : Grid or None
        The grid on show (relaxed after Relax, until the next regeneration).
    measures : dict
        ``measure(grid)`` plus ``nodes`` and ``members``.
    error : str
        The last error message ("" when the last regeneration worked).
    controls : dict[str, ipywidgets.Widget]
        Every control by name (``cross_x``, ``cross_y``, ``rotate_1``, ``bend_1``, ...,
        ``rod_length``, ``pattern``, ``flattening``, ``k_spring``, ``k_curve``,
        ``k_surface``, ``damping``, ``dt``, ``iterations``).
    figure, flat_view : plotly.graph_objects.FigureWidget
    widget : ipywidgets.Box
        The whole designer (displaying the Designer displays it).
    regeneration_seconds : float
        Wall time of the last regeneration (generate + measure + view update).

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> designer = Designer(builtin_surface("relaxation_example"), rod_length=4.0)
    >>> designer.grid.n_nodes, designer.error
    (93, '')
    >>> designer.controls["flattening"].options
    ('equal_area', 'lscm')
    >>> designer.set_flattening("lscm"), designer.flattening.method
    (True, 'lscm')
    """

    def __init__(self, source: Case | TrimmedSurface,
                 guides: Sequence[Guide | np.ndarray] | None = None, *,
                 rod_length: float | None = None, pattern: str | None = None,
                 relax_params: FairParams | ParticleSpringParams | None = None,
                 flattening: Flattening | None = None,
                 flattening_method: str | None = None,
                 resolution: tuple[int, int] | None = None,
                 design: GuideDesign | None = None,
                 export_path: str = "design.json", figure_height: int = 520) -> None:
        w = require("ipywidgets", "designer", "the designer (gridkit.widgets)")
        require("anywidget", "designer", "the designer (gridkit.widgets)")
        go = require("plotly.graph_objects", "designer", "the designer (gridkit.widgets)")

        from gridkit import viz
        from gridkit.flattening import DEFAULT_METHOD, check_method, flatten
        from gridkit.relaxation import FairParams
        from gridkit.trim import TrimmedSurface

        self._w, self._go, self._viz = w, go, viz
        if isinstance(source, TrimmedSurface):
            case = None
        elif isinstance(getattr(source, "trimmed", None), TrimmedSurface):
            case = source
        else:
            raise GridkitError(f"Designer needs a gridkit.cases.Case or a TrimmedSurface, got "
                               f"{type(source).__name__}")
        self.case = case
        self.trimmed = source if case is None else case.trimmed
        if flattening_method is None:
            flattening_method = (flattening.method if flattening is not None else
                                 getattr(case, "flattening_method", None) or DEFAULT_METHOD)
        check_method(flattening_method)
        if flattening is not None and flattening.method != flattening_method:
            raise GridkitError(f"flattening_method {flattening_method!r} differs from the "
                               f"method of the flattening given ({flattening.method!r}); "
                               "give one of the two")
        if resolution is None:
            resolution = getattr(case, "resolution", None)
        self._resolution = resolution
        self._merge_tolerance = float(getattr(case, "merge_tolerance", 0.3))
        self.flattening = (flattening if flattening is not None
                           else flatten(self.trimmed, resolution=resolution,
                                        method=flattening_method))
        bounds = np.asarray(self.flattening.bounds(), float)
        self._extent = np.array([bounds[2] - bounds[0], bounds[3] - bounds[1]])

        if guides is None:
            guides = getattr(case, "guides", None) or ()
        self._start_guides = list(guides)
        if len(self._start_guides) > 2:
            raise GuideError(f"the designer takes one or two guides, got "
                             f"{len(self._start_guides)}")
        self._set_base()
        if design is None:
            design = getattr(case, "design", None) or GuideDesign()
        if not isinstance(design, GuideDesign):
            raise GridkitError(f"design must be a gridkit.design.GuideDesign or None, got "
                               f"{type(design).__name__}")
        reshape(self._base, design)  # a second guide's values with one guide: refused here

        if rod_length is None:
            rod_length = getattr(case, "rod_length", None) or float(self._extent.max() / 20)
        pattern = pattern or getattr(case, "pattern", None) or "quad"
        if relax_params is None:
            relax_params = getattr(case, "relax_params", None) or FairParams()

        self.grid: Grid | None = None
        self.unrelaxed: Grid | None = None
        self.measures: dict[str, Any] = {}
        self.unrelaxed_measures: dict[str, Any] | None = None
        self.relax_result: Any = None
        self.error = ""
        self.regeneration_seconds = float("nan")
        self.guide_smoothing: float | None = None
        self.guide_deviation = 0.0
        self.controls: dict[str, Any] = {}
        self._default_export = export_path
        self._build_controls(rod_length, pattern, relax_params, self.flattening.method,
                             design)
        self._build_side()
        # first grid before the views: a FigureWidget shows the data it was built with, and
        # edits made before its first display would not reach the browser
        self.figure: Any = None
        self.flat_view: Any = None
        self._shown: Grid | None = None
        self._watches: dict[str, _ViewWatch] = {}
        self._view_check: Any = None
        self.view_rebuilds = {"figure": 0, "flat_view": 0}
        self.regenerate()
        self._figure_height = figure_height
        self._build_views(figure_height)
        self._layout()
        for control in self.controls.values():
            control.observe(self._on_change, names="value")

    # ---------------------------------------------------------------- construction
    def _set_base(self) -> None:
        """The starting guides in the current flat plane, and the point they turn about."""
        self._base = start_points(self.flattening, self._start_guides)
        self._pivot = _pivot(self._base)  # None: each guide turns about its middle

    def _build_controls(self, rod_length: float, pattern: str, params: Any,
                        method: str, design: GuideDesign) -> None:
        from gridkit.flattening import METHODS

        w = self._w
        style = {"description_width": "92px"}
        layout = w.Layout(width="300px")

        def slider(name: str, description: str, value: float, lo: float, hi: float,
                   step: float) -> Any:
            # the range always holds the starting value (a case's [design] may lie outside it)
            ctrl = w.FloatSlider(value=value, min=min(lo, value), max=max(hi, value), step=step,
                                 description=description, continuous_update=False,
                                 readout_format=".2f", style=style, layout=layout)
            self.controls[name] = ctrl
            return ctrl

        ex, ey = self._extent
        guide_rows = [slider("cross_x", "cross x (m)", design.cross_x, -ex, ex, ex / 200),
                      slider("cross_y", "cross y (m)", design.cross_y, -ey, ey, ey / 200)]
        for i, base in enumerate(self._base, start=1):
            chord = float(np.linalg.norm(base[-1] - base[0]))
            guide_rows.append(slider(f"rotate_{i}", f"rotate {i} (deg)", design.rotate(i), -60,
                                     60, 0.5))
            guide_rows.append(slider(f"bend_{i}", f"bend {i} (m)", design.bend(i), -chord / 3,
                                     chord / 3, chord / 300))
        lo = max(rod_length / 4, 1e-3)
        grid_rows = [slider("rod_length", "rod length (m)", rod_length, lo, rod_length * 4,
                            rod_length / 100)]
        self.controls["rod_length"].readout_format = ".3f"
        # with two guides, "single" uses guide 1 alone (the single-family pattern)
        options = ["quad", "triangle", "single"] if len(self._base) == 2 else ["quad", "triangle"]
        self.controls["pattern"] = w.Dropdown(options=options, value=pattern,
                                              description="pattern", style=style,
                                              layout=layout)
        grid_rows.append(self.controls["pattern"])
        self.controls["flattening"] = w.Dropdown(options=list(METHODS), value=method,
                                                 description="flattening", style=style,
                                                 layout=layout)
        grid_rows.append(self.controls["flattening"])

        from gridkit.relaxation import METHODS

        method_name = next(name for name, (cls, _) in METHODS.items() if type(params) is cls)
        self.controls["relax_method"] = w.Dropdown(options=list(METHODS), value=method_name,
                                                   description="method", style=style,
                                                   layout=layout)
        # every method's controls, from its defaults or from the parameters given
        self._relax_fields: dict[str, list[str]] = {}
        rows_of: dict[str, list[Any]] = {}
        for name, (cls, _) in METHODS.items():
            source = params if type(params) is cls else cls()
            fields = FAIR_FIELDS if name == "fair" else RELAX_FIELDS
            rows_of[name] = []
            for field, label in fields:
                value = getattr(source, field)
                own = w.Layout(width="300px")  # its own: the rows are shown per method
                if field == "fairness_weight":
                    ctrl = w.FloatSlider(value=float(value), min=0.0, max=10.0, step=0.1,
                                         description=label, continuous_update=False,
                                         readout_format=".1f", style=style, layout=own)
                elif field == "iterations":
                    ctrl = w.BoundedIntText(value=int(value), min=1, max=100_000,
                                            description=label, style=style, layout=own)
                else:
                    ctrl = w.BoundedFloatText(value=float(value), min=0.0, max=1e12, step=None,
                                              description=label, style=style, layout=own)
                self.controls[field] = ctrl
                rows_of[name].append(ctrl)
            self._relax_fields[name] = [field for field, _ in fields]
        self._relax_rows = rows_of
        self._relax_names = ["relax_method"] + [n for f in self._relax_fields.values()
                                                for n in f]
        self._relax_params_given = params
        self.controls["relax_method"].observe(lambda _c: self._show_relax_rows(), "value")
        relax_rows = [self.controls["relax_method"]] + [c for rows in rows_of.values()
                                                        for c in rows]
        self._show_relax_rows()
        self._guide_box = w.VBox(guide_rows)
        self._grid_box = w.VBox(grid_rows)
        self._relax_box = w.VBox(relax_rows)

    def _build_views(self, height: int) -> None:
        self._build_figure(height)
        self._build_flat_view(height)

    def _on_show(self) -> Any:
        """The grid the views show (the last one put in them, else the current grid)."""
        grid = self._shown if self._shown is not None else self.grid
        return grid if grid is not None else _empty_grid_like()

    def _build_figure(self, height: int) -> None:
        """The 3D view of the grid on show and the surface."""
        go, viz = self._go, self._viz
        fig = viz.grid_figure(self._on_show(), self.trimmed)
        fig.update_layout(height=height, width=640, uirevision="keep",
                          legend=dict(font=dict(size=10)))
        self.figure = go.FigureWidget(fig)
        self._watches["figure"] = _ViewWatch(self.figure)
        names = [name for name, _, _ in viz.MEMBER_TRACES]
        self._member_traces = [t for t in self.figure.data if t.name in names]
        self._nodes_trace = next(t for t in self.figure.data if t.name == "fixed nodes")

    def _build_flat_view(self, height: int) -> None:
        """The flat-plane view of the current flattening, guides and grid on show."""
        go, viz = self._go, self._viz
        grid = self._on_show()
        names = [name for name, _, _ in viz.MEMBER_TRACES]
        flat = viz.flat_figure(self.flattening, webgl=False)
        for trace in viz.flat_grid_traces(self.flattening, grid, webgl=False):
            flat.add_trace(trace)
        for i, pts in enumerate(self.guide_points()):
            flat.add_scatter(x=pts[:, 0], y=pts[:, 1], mode="lines", name=f"guide {i + 1}",
                             line=dict(width=4, color=("#d62728", "#9467bd")[i]))
        flat.update_layout(height=height, width=440, uirevision="keep", showlegend=False,
                           margin=dict(l=40, r=10, t=10, b=40))
        self.flat_view = go.FigureWidget(flat)
        self._watches["flat_view"] = _ViewWatch(self.flat_view)
        self._flat_guides = [t for t in self.flat_view.data if t.name.startswith("guide ")]
        self._flat_members = [t for t in self.flat_view.data if t.name in names][-len(names):]

    def _build_side(self) -> None:
        w = self._w
        self.measures_view = w.HTML(value="", layout=w.Layout(min_width="260px"))
        self.error_label = w.HTML(value="")
        self.status_label = w.HTML(value="")
        self.relax_button = w.Button(description="Relax", button_style="primary",
                                     icon="magic")
        self.progress = w.IntProgress(value=0, min=0, max=1, description="relax",
                                      layout=w.Layout(width="260px"))
        self.export_path = w.Text(value=self._default_export, description="export to",
                                  layout=w.Layout(width="260px"))
        # every format gridkit writes (gridkit.exchange.FORMATS); choosing one sets the suffix
        from gridkit.exchange.formats import FORMATS

        choices = [(f"{f.label} ({f.suffixes[0]})", f.suffixes[0]) for f in FORMATS
                   if f.write is not None]
        #: every suffix gridkit writes -> its format's first suffix (the dropdown's value)
        self._export_suffixes = {s: f.suffixes[0] for f in FORMATS if f.write is not None
                                 for s in f.suffixes}
        suffix = os.path.splitext(self._default_export)[1].lower()
        known = [value for _, value in choices]
        self.export_format = w.Dropdown(options=choices,
                                        value=suffix if suffix in known else known[0],
                                        description="format", layout=w.Layout(width="260px"))
        self.export_format.observe(lambda change: self._set_export_suffix(change["new"]),
                                   "value")
        # and a path typed with a suffix gridkit writes shows that format
        self.export_path.observe(lambda change: self._show_export_format(change["new"]),
                                 "value")
        self.export_button = w.Button(description="Export", icon="download")
        self.relax_button.on_click(lambda _b: self.relax())
        self.export_button.on_click(lambda _b: self.export())

    def _layout(self) -> None:
        w = self._w
        controls = w.Accordion(children=[self._guide_box, self._grid_box, self._relax_box])
        for i, title in enumerate(("guide-lines", "grid", "relaxation")):
            controls.set_title(i, title)
        controls.selected_index = 0
        self._controls_box = controls
        self._side = w.VBox([w.HTML("<b>measures</b>"), self.measures_view, self.error_label,
                             self.relax_button, self.progress, self.export_format,
                             self.export_path, self.export_button, self.status_label])
        self.widget = w.HBox([controls, self.flat_view, self.figure, self._side],
                             layout=w.Layout(flex_flow="row wrap"))

    def _place_views(self) -> None:
        """Put the current views in the layout (after one of them was built again)."""
        self.widget.children = (self._controls_box, self.flat_view, self.figure, self._side)

    # ---------------------------------------------------------------- current design
    def design(self) -> GuideDesign:
        """The guide-line controls as a :class:`gridkit.design.GuideDesign` (a case file's
        ``[design]`` table)."""
        c = self.controls
        values = {name: float(c[name].value) for name in ("cross_x", "cross_y")}
        for i in range(1, len(self._base) + 1):
            values[f"rotate_{i}"] = float(c[f"rotate_{i}"].value)
            values[f"bend_{i}"] = float(c[f"bend_{i}"].value)
        return GuideDesign(**values)

    def guide_points(self) -> list[np.ndarray]:
        """The current guides as flat-plane polylines ``(GUIDE_SAMPLES, 2)`` (m)."""
        return reshape(self._base, self.design(), pivot=self._pivot)

    def guides(self, smoothing: float | None = None) -> list[Any]:
        """The current guides as flat-plane :class:`gridkit.guides.Guide` values.

        Parameters
        ----------
        smoothing : float, optional
            None: a cubic through the guide's samples; a fraction f: that cubic replaced by
            :func:`gridkit.guides.smooth_flat` with knots f of its length apart (see the
            module notes on guide smoothing).

        Raises
        ------
        GuideError
            When a guide has no point inside the trimmed surface (pushed off it).
        """
        guides, _ = designed_guides(self.guide_points(), self.flattening, self.trimmed,
                                    smoothing)
        return guides

    def _show_relax_rows(self) -> None:
        """Show the controls of the chosen relaxation method only."""
        chosen = self.controls["relax_method"].value
        for name, rows in self._relax_rows.items():
            for ctrl in rows:
                ctrl.layout.display = None if name == chosen else "none"

    def relax_params(self) -> FairParams | ParticleSpringParams:
        """The relaxation parameters of the chosen method, from the controls.

        The parameters given to the designer (or the case's) are the starting point when they
        are of the chosen method, the method's defaults otherwise; the controls replace the
        fields they show.
        """
        from gridkit.relaxation import METHODS

        method = self.controls["relax_method"].value
        cls = METHODS[method][0]
        given = self._relax_params_given
        base = given if type(given) is cls else cls()
        values = {name: self.controls[name].value for name in self._relax_fields[method]}
        if "iterations" in values:
            values["iterations"] = int(values["iterations"])
        return base.replace(**values)

    # ---------------------------------------------------------------- actions
    def _on_change(self, _change: Any = None) -> None:
        if _change is not None and _change.get("name") == "value" and \
                _change.get("owner") in [self.controls[n] for n in self._relax_names]:
            return  # relaxation parameters take effect on the next Relax
        if self.controls["flattening"].value != self.flattening.method:
            self.set_flattening(self.controls["flattening"].value)
            return
        self.regenerate()

    def set_flattening(self, method: str) -> bool:
        """Flatten the surface with ``method`` (a key of :data:`gridkit.flattening.METHODS`),
        map the starting guides into the new flat plane and regenerate (the guide controls keep
        their values). Returns :meth:`regenerate`'s result; an error is shown in the widget."""
        from gridkit.flattening import flatten

        try:
            flattening = flatten(self.trimmed, resolution=self._resolution, method=method)
        except Exception as exc:  # noqa: BLE001 - shown to the designer, never raised
            self._fail(exc)
            return False
        self.flattening = flattening
        if self.controls["flattening"].value != method:
            self.controls["flattening"].value = method  # observed: comes back here, a no-op
        self._set_base()
        if self.flat_view is not None:
            self._build_flat_view(self._figure_height)
            self._place_views()
        return self.regenerate()

    def regenerate(self) -> bool:
        """Regenerate the grid from the controls (no relaxation) and refresh the views.

        Returns
        -------
        bool
            False when the method failed; the error is then shown in the widget
            (``error``) and the previous grid stays on show.
        """
        start = time.perf_counter()
        single = self.controls["pattern"].value == "single"
        pattern = "quad" if single else self.controls["pattern"].value
        try:
            points = self.guide_points()
            grid, fraction, records = _generate_designed(
                self.trimmed, points[:1] if single else points,
                float(self.controls["rod_length"].value), pattern,
                flattening=self.flattening, merge_tolerance=self._merge_tolerance,
                guide_smoothing="auto")
            self.guide_smoothing = fraction
            self.guide_deviation = max(float(r.max_deviation) for r in records)
            measures = self._measure(grid)
        except Exception as exc:  # noqa: BLE001 - shown to the designer, never raised
            self._fail(exc)
            self._show_guides()  # where the failing guides are
            return False
        self.grid = self.unrelaxed = grid
        self.measures = measures
        self.unrelaxed_measures = None
        self.relax_result = None
        self.error = ""
        self.error_label.value = ""
        self.progress.value = 0
        self._show_grid(grid, guides=True)
        self.measures_view.value = measures_html(measures)
        self.regeneration_seconds = time.perf_counter() - start
        smoothed = ("" if self.guide_smoothing is None else
                    f"; guides smoothed (knots {self.guide_smoothing:.3g} of their length "
                    f"apart, within {100 * self.guide_deviation:.0f} cm)")
        self.status_label.value = (f"<small>regenerated in "
                                   f"{1000 * self.regeneration_seconds:.0f} ms{smoothed}</small>")
        return True

    def relax(self, progress: Callable[[int, int], None] | None = None) -> bool:
        """Relax the current grid with the parameters in the controls; shows progress.

        Returns
        -------
        bool
            False when there was no grid or relaxation failed (error shown in the widget).
        """
        from gridkit.relaxation import relax

        if self.unrelaxed is None:
            self._fail(GridkitError("nothing to relax: the last regeneration failed"))
            return False
        self.relax_button.disabled = True
        try:
            params = self.relax_params()
            total = int(params.iterations)
            self.progress.max = max(total, 1)
            self.progress.value = 0
            step = max(1, total // 100)

            def report(iteration: int, total_: int) -> None:
                if iteration % step == 0 or iteration >= total_:
                    self.progress.value = min(int(iteration), self.progress.max)
                if progress is not None:
                    progress(iteration, total_)

            relaxed = relax(self.unrelaxed, self.trimmed, params, progress=report)
            result = relaxed.report
            measures = self._measure(relaxed)
        except Exception as exc:  # noqa: BLE001 - shown to the designer, never raised
            self._fail(exc)
            return False
        finally:
            self.relax_button.disabled = False
        self.progress.value = self.progress.max
        self.relax_result = result
        self.unrelaxed_measures = self.measures if self.grid is self.unrelaxed else \
            self.unrelaxed_measures
        self.grid = relaxed
        self.measures = measures
        self.error = ""
        self.error_label.value = ""
        self._show_grid(relaxed)
        self.measures_view.value = measures_html(measures, self.unrelaxed_measures)
        self.status_label.value = f"<small>{html.escape(str(result.message))} " \
                                  f"({result.iterations} iterations)</small>"
        return True

    def _set_export_suffix(self, suffix: str) -> None:
        """The export path with the suffix of the format chosen in ``export_format``."""
        stem, current = os.path.splitext(self.export_path.value or "design")
        if self._export_suffixes.get(current.lower()) != suffix:  # keep .STP for STEP
            self.export_path.value = stem + suffix

    def _show_export_format(self, path: str) -> None:
        """``export_format`` set to the format of a typed path's suffix, if gridkit writes it."""
        suffix = self._export_suffixes.get(os.path.splitext(path)[1].lower())
        if suffix is not None:
            self.export_format.value = suffix

    def export(self, path: str | os.PathLike[str] | None = None) -> str | None:
        """Write the grid on show; by extension through :func:`gridkit.exchange.write`.

        Returns the path written, or None on failure (shown; a format whose extra is not
        installed says which extra to install).
        """
        if self.grid is None:
            self._fail(GridkitError("nothing to export: there is no grid yet"))
            return None
        path = os.fspath(path if path is not None else self.export_path.value)
        from gridkit.exchange import CAD_SUFFIXES, write

        try:
            # the design surface goes along where the format can hold it (CAD B-reps)
            cad = os.path.splitext(path)[1].lower() in CAD_SUFFIXES
            write(self.grid, path, surface=self.trimmed if cad else None)
        except Exception as exc:  # noqa: BLE001 - shown to the designer, never raised
            self._fail(exc)
            return None
        self.status_label.value = f"<small>exported {html.escape(path)}</small>"
        return path

    # ---------------------------------------------------------------- internals
    def _measure(self, grid: Any) -> dict[str, Any]:
        from gridkit.metrics import measure

        values = dict(measure(grid))
        values["nodes"] = int(grid.n_nodes)
        values["members"] = int(grid.n_edges)
        return values

    def _fail(self, exc: BaseException) -> None:
        kind = "" if isinstance(exc, GridkitError) else f"{type(exc).__name__}: "
        self.error = f"{kind}{exc}"
        self.error_label.value = _error_html(self.error)

    # Each view gets at most one batched update per user action: two updates of one
    # FigureWidget in quick succession were seen to lose the second in the browser.
    def _show_guides(self) -> None:
        if self.flat_view is None:
            return
        with self.flat_view.batch_update():
            self._set_flat_guides()
        self._watch_views()

    def _set_flat_guides(self) -> None:
        for trace, p in zip(self._flat_guides, self.guide_points(), strict=True):
            trace.x, trace.y = p[:, 0], p[:, 1]

    def _show_grid(self, grid: Any, guides: bool = False) -> None:
        """Put ``grid`` in both views (and the current guides in the flat view)."""
        self._shown = grid
        if self.figure is None:
            return
        viz = self._viz
        # the arrays the traces would hold (viz.member_lines), not new traces: a trace built
        # and then copied validates every array twice (half the time of this update)
        deviation = viz.deviation_percent(grid)
        lines = viz.member_lines(grid, deviation)
        fixed = np.asarray(grid.xyz, float)[np.asarray(grid.fixed, bool)]
        span = viz._deviation_range(deviation)
        with self.figure.batch_update():
            for trace, (line, per_point, shade) in zip(self._member_traces, lines, strict=True):
                trace.x, trace.y, trace.z = line[:, 0], line[:, 1], line[:, 2]
                trace.customdata = per_point
                if shade is not None:
                    trace.line.color = shade
            self._nodes_trace.x, self._nodes_trace.y, self._nodes_trace.z = fixed.T
            self.figure.layout.coloraxis.cmin = -span
            self.figure.layout.coloraxis.cmax = span
        with self.flat_view.batch_update():
            for trace, line in zip(self._flat_members, viz.flat_member_lines(self.flattening,
                                                                             grid), strict=True):
                trace.x, trace.y = line[:, 0], line[:, 1]
            if guides:
                self._set_flat_guides()
        self._watch_views()

    def _watch_views(self) -> None:
        """Check, :data:`VIEW_ACK_SECONDS` after each edit, that the browser applied it.

        Seen in Voila under load (plotly 7, anywidget 0.11): now and then one of the two
        FigureWidget views comes up with no listeners for edits, so it shows the first grid for
        the whole session while the measures follow the controls; a page reload mends it, and
        so does a new widget. Each view acknowledges every edit it applies (plotly's
        ``_js2py_traceDeltas``), so a view that has acknowledged one (a browser is there) but
        not an edit sent this long ago is built again with the grid on show, at most
        :data:`VIEW_REBUILDS` times. Without an event loop (no kernel) there is no view to
        watch.
        """
        for watch in self._watches.values():
            watch.note_edit()
        if self._view_check is None:
            self._schedule_view_check(VIEW_ACK_SECONDS)

    def _schedule_view_check(self, seconds: float) -> None:
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        self._view_check = loop.call_later(seconds, self._check_views)

    def _check_views(self, now: float | None = None) -> None:
        """Build again each view that has not applied an edit sent
        :data:`VIEW_ACK_SECONDS` before ``now`` (``time.monotonic()``, by default)."""
        now = time.monotonic() if now is None else now
        self._view_check = None
        lost = [name for name, watch in self._watches.items()
                if watch.lost(now) and self.view_rebuilds[name] < VIEW_REBUILDS]
        old = [getattr(self, name) for name in lost]
        for name in lost:
            self.view_rebuilds[name] += 1
            if name == "figure":
                self._build_figure(self._figure_height)
            else:
                self._build_flat_view(self._figure_height)
        if lost:
            self._place_views()
            for widget in old:
                widget.close()  # its model in the browser goes with it
        due = [watch.due(now) for watch in self._watches.values()]
        if any(d is not None for d in due):  # edits still young: look again when they are due
            self._schedule_view_check(min(d for d in due if d is not None))

    def _repr_mimebundle_(self, **kwargs: Any) -> Any:
        return self.widget._repr_mimebundle_(**kwargs)

    def _ipython_display_(self) -> None:
        from IPython.display import display

        display(self.widget)


class _ViewWatch:
    """Which edits of one plotly ``FigureWidget`` its browser view has applied.

    plotly numbers each edit (``_last_trace_edit_id``) and the browser's view sends the number
    back (``_js2py_traceDeltas``) once it has drawn it, and once when it first draws.
    """

    def __init__(self, figure: Any) -> None:
        self.figure = figure
        self.applied = -1  # no view has drawn anything yet
        self.sent: list[tuple[int, float]] = []  # (edit number, time.monotonic()) not applied
        figure.observe(self._on_applied, names="_js2py_traceDeltas")

    def _on_applied(self, change: Any) -> None:
        message = change["new"]
        if message and "trace_edit_id" in message:
            self.applied = max(self.applied, int(message["trace_edit_id"]))
            self.sent = [(n, t) for n, t in self.sent if n > self.applied]

    def note_edit(self) -> None:
        """Remember the figure's last edit and when it was sent (now)."""
        number = int(self.figure._last_trace_edit_id)
        if number > self.applied and (not self.sent or self.sent[-1][0] < number):
            self.sent.append((number, time.monotonic()))

    def lost(self, now: float) -> bool:
        """A view has drawn the figure (a browser is there) but not an edit sent at least
        :data:`VIEW_ACK_SECONDS` before ``now``."""
        return self.applied >= 0 and any(
            n > self.applied and now - t >= VIEW_ACK_SECONDS for n, t in self.sent)

    def due(self, now: float) -> float | None:
        """Seconds from ``now`` until the next edit not yet applied is due, or None (none
        waits: those past due are lost, or no browser has drawn the figure)."""
        waiting = [t + VIEW_ACK_SECONDS - now for n, t in self.sent if n > self.applied]
        waiting = [s for s in waiting if s > 0.0]
        return min(waiting) if waiting else None


def _empty_grid_like() -> Any:
    """A one-member placeholder grid used to lay out the traces before the first grid."""
    from gridkit.grid import EDGE_BOUNDARY, NODE_CORNER, Grid

    return Grid(xyz=np.zeros((2, 3)) + [[0, 0, 0], [1e-9, 0, 0]], uv=np.zeros((2, 2)),
                edges=np.array([[0, 1]]), faces=(), node_roles=np.full(2, NODE_CORNER),
                node_loops=np.zeros(2, int), boundary_t=np.zeros(2),
                edge_roles=np.array([EDGE_BOUNDARY]), edge_lines=np.array([0]),
                rod_length=1.0)

