"""The Designer widget driven from Python: controls regenerate the grid, errors are shown."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ipywidgets")
pytest.importorskip("plotly")

from gridkit import widgets  # noqa: E402
from gridkit.widgets import Designer, bend_guide, measures_html  # noqa: E402


# --------------------------------------------------------------------------- pure helpers
def test_bend_guide_identity_at_zero():
    pts = np.column_stack([np.linspace(0, 10, 9), np.linspace(0, 5, 9)])
    np.testing.assert_allclose(bend_guide(pts), pts)


def test_bend_guide_bows_middle_by_bend_along_normal():
    pts = np.column_stack([np.linspace(0, 10, 11), np.zeros(11)])
    out = bend_guide(pts, bend=2.0)
    np.testing.assert_allclose(out[[0, -1]], pts[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(out[5], [5.0, 2.0])  # left normal of +x is +y
    np.testing.assert_allclose(out[:, 1], 8.0 * np.linspace(0, 1, 11) * (1 - np.linspace(0, 1, 11)))


def test_bend_guide_rotation_and_shift():
    pts = np.column_stack([np.linspace(-1, 1, 5), np.zeros(5)])
    out = bend_guide(pts, rotate_deg=90.0, shift=(3.0, 0.0), pivot=(0.0, 0.0))
    np.testing.assert_allclose(out, np.column_stack([np.full(5, 3.0), np.linspace(-1, 1, 5)]),
                               atol=1e-12)


def test_measures_html_rows_and_previous_column():
    text = measures_html({"nodes": 12, "delta": 0.123456, "unknown": 3})
    assert "12" in text and "0.1235" in text and "unknown" not in text
    assert "before relax" not in text
    both = measures_html({"delta": 0.1}, {"delta": 0.5})
    assert "before relax" in both and "0.5000" in both


# --------------------------------------------------------------------------- the Designer
@pytest.fixture(scope="module")
def surface():
    """A 20 m x 14 m gently domed surface with a round hole, trimmed in uv."""
    from gridkit import NurbsSurface, TrimmedSurface

    nu, nv = 5, 4
    x = np.linspace(0.0, 20.0, nu)
    y = np.linspace(0.0, 14.0, nv)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    zz = 3.0 - 0.02 * (xx - 10.0) ** 2 - 0.03 * (yy - 7.0) ** 2
    cps = np.stack([xx, yy, zz], axis=-1)
    knots_u = np.r_[np.zeros(4), [0.5], np.ones(4)]
    knots_v = np.r_[np.zeros(4), np.ones(4)]
    srf = NurbsSurface(3, 3, knots_u, knots_v, cps)
    t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    hole = np.column_stack([0.62 + 0.1 * np.cos(t), 0.5 + 0.14 * np.sin(t)])
    return TrimmedSurface.from_uv(srf, holes=[hole])


@pytest.fixture()
def designer(surface):
    return Designer(surface, rod_length=1.5)


def member_xyz(designer):
    out = []
    for trace in designer.figure.data:
        if trace.name in ("members A", "members B"):
            out.append(np.asarray(trace.x, float))
    return np.concatenate(out)


def test_designer_shows_a_grid_and_its_measures(designer):
    assert designer.error == ""
    assert designer.grid is not None and designer.grid.n_nodes > 20
    assert designer.measures["nodes"] == designer.grid.n_nodes
    assert f"<td style='text-align:right'>{designer.grid.n_nodes}</td>" in \
        designer.measures_view.value
    a = next(t for t in designer.figure.data if t.name == "members A")
    assert len(a.x) == 3 * int(np.sum(np.asarray(designer.grid.edge_roles) == 0))
    holes = next(t for t in designer.figure.data if t.name == "boundary (holes)")
    assert len(holes.x) > 0


def test_both_views_hold_the_traces_of_the_grid_on_show(designer):
    # the designer writes the arrays of viz.member_lines / flat_member_lines into its traces
    # (no traces built per update): each view must then hold what grid_traces and
    # flat_grid_traces draw for the grid on show, after a regeneration and after Relax
    from gridkit import viz

    def same(a, b):
        return np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)

    designer.controls["pattern"].value = "triangle"
    for step in ("regenerate", "relax"):
        if step == "relax":
            assert designer.relax()
        grid = designer.grid
        shown = {t.name: t for t in designer.figure.data}
        for new in viz.grid_traces(grid):
            trace = shown[new.name]
            assert all(same(getattr(trace, k), getattr(new, k)) for k in "xyz"), new.name
            assert same(trace.customdata, new.customdata)
            if new.line.coloraxis:
                assert same(trace.line.color, new.line.color)
        flat = {t.name: t for t in designer.flat_view.data}
        for new in viz.flat_grid_traces(designer.flattening, grid, webgl=False):
            assert same(flat[new.name].x, new.x) and same(flat[new.name].y, new.y)
        assert len(shown["diagonals"].x) > 0


def test_moving_a_slider_changes_figure_and_measures(designer):
    before_x = member_xyz(designer).copy()
    before_html = designer.measures_view.value
    before_grid = designer.grid
    designer.controls["rotate_1"].value = 20.0
    assert designer.error == ""
    assert designer.grid is not before_grid
    after_x = member_xyz(designer)
    assert after_x.shape != before_x.shape or not np.allclose(after_x, before_x,
                                                              equal_nan=True)
    assert designer.measures_view.value != before_html
    # the flat view's guide follows the control
    guide = next(t for t in designer.flat_view.data if t.name == "guide 1")
    np.testing.assert_allclose(np.column_stack([guide.x, guide.y]),
                               designer.guide_points()[0])


def test_rod_length_slider_sets_node_count(designer):
    n_fine = designer.grid.n_nodes
    designer.controls["rod_length"].value = 3.0
    assert designer.error == ""
    assert designer.grid.rod_length == pytest.approx(3.0)
    assert designer.grid.n_nodes < n_fine / 2
    assert f"<td style='text-align:right'>{designer.grid.n_nodes}</td>" in \
        designer.measures_view.value


def test_guide_pushed_off_the_surface_shows_error_and_keeps_grid(designer):
    grid = designer.grid
    x_before = member_xyz(designer).copy()
    designer.controls["cross_x"].value = designer.controls["cross_x"].max
    assert "off the surface" in designer.error
    assert "off the surface" in designer.error_label.value
    assert designer.grid is grid
    np.testing.assert_array_equal(member_xyz(designer), x_before)
    designer.controls["cross_x"].value = 0.0
    assert designer.error == "" and designer.error_label.value == ""


def test_bad_value_from_the_method_is_shown_not_raised(designer):
    # a rod length far too small for the node budget: generate raises, the widget shows it
    designer.controls["rod_length"].min = 1e-4
    designer.controls["rod_length"].value = 1e-4
    assert designer.error != ""
    assert "gridkit-error" in designer.error_label.value


def test_triangle_pattern_fills_diagonals(designer):
    diag = next(t for t in designer.figure.data if t.name == "diagonals")
    assert len(diag.x) == 0
    designer.controls["pattern"].value = "triangle"
    assert designer.error == ""
    diag = next(t for t in designer.figure.data if t.name == "diagonals")
    assert len(diag.x) == 3 * int(np.sum(np.asarray(designer.grid.edge_roles) == 3)) > 0


def test_relax_button_runs_the_paper_method_with_progress(designer):
    designer.controls["relax_method"].value = "particle_spring"
    designer.controls["iterations"].value = 30
    seen = []
    assert designer.relax(progress=lambda i, n: seen.append((i, n)))
    assert designer.relax_result is not None
    assert designer.relax_result.method == "particle_spring"
    assert seen and seen[-1][1] == 30
    assert designer.progress.value == designer.progress.max == 30
    assert "before relax" in designer.measures_view.value
    assert designer.grid.report is designer.relax_result
    from gridkit.metrics import delta

    assert designer.measures["delta"] == pytest.approx(delta(designer.grid))
    assert designer.unrelaxed_measures["delta"] == pytest.approx(delta(designer.unrelaxed))
    # relaxation parameters alone do not regenerate
    grid = designer.grid
    designer.controls["k_spring"].value = 10.0
    designer.controls["fairness_weight"].value = 1.0
    designer.controls["relax_method"].value = "fair"
    assert designer.grid is grid


def test_relax_is_fair_by_default_and_follows_the_fairness_slider(designer):
    from gridkit.metrics import delta

    assert designer.controls["relax_method"].value == "fair"
    assert designer.controls["k_spring"].layout.display == "none"  # the other method's rows
    assert designer.controls["fairness_weight"].layout.display is None
    designer.controls["fairness_weight"].value = 0.5
    assert designer.relax_params().fairness_weight == 0.5
    assert designer.relax()
    loose = designer.grid
    assert loose.report.method == "fair" and loose.report.converged
    assert designer.progress.value == designer.progress.max
    assert delta(loose) < delta(designer.unrelaxed)
    designer.controls["fairness_weight"].value = 8.0
    assert designer.relax()
    stiff = designer.grid
    assert stiff.report.params.fairness_weight == 8.0
    # a stiffer fairness keeps lines straighter at the cost of lengths
    assert delta(stiff) > delta(loose)
    assert stiff.report.energy_after["fairness"] / 64.0 < \
        loose.report.energy_after["fairness"] / 0.25


def test_invalid_relax_parameter_is_shown(designer):
    designer.controls["relax_method"].value = "particle_spring"
    designer.controls["dt"].value = 0.0
    assert designer.relax() is False
    assert designer.error != ""


def test_export_json(designer, tmp_path):
    from gridkit.grid import Grid

    path = designer.export(tmp_path / "design.json")
    assert path is not None and designer.error == ""
    text = (tmp_path / "design.json").read_text()
    back = Grid.from_json(text)
    assert back.n_nodes == designer.grid.n_nodes
    np.testing.assert_allclose(back.xyz, designer.grid.xyz)


def test_module_constants():
    assert widgets.GUIDE_SAMPLES >= 4
    assert {key for key, _, _ in widgets.MEASURE_ROWS} >= {"nodes", "members", "delta"}


def test_export_through_exchange_by_extension(designer, tmp_path):
    path = designer.export(tmp_path / "design.obj")
    assert path is not None, designer.error
    lines = (tmp_path / "design.obj").read_text().splitlines()
    assert sum(line.startswith("v ") for line in lines) == designer.grid.n_nodes
    assert "exported" in designer.status_label.value


def test_export_bad_extension_is_shown(designer, tmp_path):
    assert designer.export(tmp_path / "design.nope") is None
    assert designer.error != "" and "gridkit-error" in designer.error_label.value


def test_buttons_are_wired(designer):
    designer.controls["relax_method"].value = "particle_spring"
    designer.controls["iterations"].value = 5
    designer.relax_button.click()
    assert designer.relax_result is not None and designer.relax_result.iterations <= 5
    assert designer.progress.value == designer.progress.max


def test_single_guide_has_its_own_controls(surface):
    from gridkit.guides import Guide

    d = Designer(surface, guides=[Guide(np.array([[0.1, 0.2], [0.9, 0.8]]), space="uv")],
                 rod_length=1.5)
    assert "rotate_1" in d.controls and "rotate_2" not in d.controls
    assert d.error == "" and d.grid.n_nodes > 10
    before = d.grid
    d.controls["bend_1"].value = d.controls["bend_1"].max / 10
    assert d.error == "" and d.grid is not before


def test_more_than_two_guides_is_refused(surface):
    from gridkit.errors import GuideError

    line = np.array([[0.1, 0.2], [0.9, 0.8]])
    with pytest.raises(GuideError, match="one or two guides"):
        Designer(surface, guides=[line, line, line])


def test_folding_guides_are_smoothed_like_a_case_file():
    """British Museum case 2: the mapped curved diagonals fold unless smoothed."""
    from pathlib import Path

    from gridkit import cases

    path = Path(__file__).resolve().parents[1] / "case_studies/british_museum/case2_quad.toml"
    d = Designer(cases.load_case(path))
    assert d.error == "", d.error
    from gridkit.guides import SMOOTHING_LADDER

    assert d.guide_smoothing in SMOOTHING_LADDER
    assert 0.0 < d.guide_deviation < 2.0  # metres: the guides keep their course
    assert f"{d.guide_smoothing:.3g} of their length" in d.status_label.value
    assert d.grid.n_nodes > 1000
    # unsmoothed, the same guides fold: the smoothing is what made this case work
    from gridkit.generation import generate
    from gridkit.guides import GuideFoldError

    with pytest.raises(GuideFoldError):
        generate(d.trimmed, d.guides(None), d.grid.rod_length, flattening=d.flattening)


def test_designer_refuses_other_sources():
    from gridkit.errors import GridkitError

    with pytest.raises(GridkitError, match="Case or a TrimmedSurface"):
        Designer(np.zeros((3, 3)))


def test_single_pattern_uses_the_first_guide_alone(designer):
    from gridkit.generation import generate

    assert "single" in designer.controls["pattern"].options
    quad_edges = designer.grid.edges.copy()
    designer.controls["pattern"].value = "single"
    assert designer.error == ""
    expected = generate(designer.trimmed, designer.guides()[:1], designer.grid.rod_length,
                        flattening=designer.flattening)
    assert designer.grid.n_nodes == expected.n_nodes
    np.testing.assert_allclose(designer.grid.xyz, expected.xyz)
    assert designer.grid.edges.shape != quad_edges.shape or \
        not np.array_equal(designer.grid.edges, quad_edges)


def test_flattening_dropdown_lists_the_registry_and_regenerates_on_the_new_plane(designer):
    from gridkit.flattening import METHODS, flatten
    from gridkit.generation import generate

    control = designer.controls["flattening"]
    assert tuple(control.options) == tuple(METHODS)
    assert control.value == designer.flattening.method == "equal_area"
    before = designer.grid
    control.value = "lscm"                     # as the user picks it
    assert designer.error == "", designer.error
    assert designer.flattening.method == "lscm"
    assert designer.grid is not before
    # the grid is generate's on the new flattening, from the controls' guides
    expected = generate(designer.trimmed, designer.guides(designer.guide_smoothing),
                        designer.controls["rod_length"].value,
                        flattening=flatten(designer.trimmed, method="lscm"))
    assert designer.grid == expected
    assert designer.flat_view in designer.widget.children       # the flat view was rebuilt
    control.value = "equal_area"
    assert designer.grid == before


def test_flattening_method_of_a_case_is_the_designers_start():
    from gridkit.cases import case_from_dict

    case = case_from_dict({"name": "c", "surface": {"builtin": "relaxation_example"},
                           "guides": [{"polyline": [[-18, -13], [18, 13]]},
                                      {"polyline": [[-18, 13], [18, -13]]}],
                           "grid": {"rod_length": 4.0}, "flattening": {"method": "lscm"}})
    d = Designer(case)
    assert d.controls["flattening"].value == d.flattening.method == "lscm"
    assert d.error == ""


def test_export_offers_every_format_and_writes_3dm_and_ifc(designer, tmp_path):
    from gridkit.exchange import FORMATS

    offered = [value for _, value in designer.export_format.options]
    assert offered == [f.suffixes[0] for f in FORMATS if f.write is not None]
    assert {".3dm", ".ifc", ".step", ".csv"} <= set(offered)
    designer.export_path.value = str(tmp_path / "roof.json")
    designer.export_format.value = ".3dm"
    assert designer.export_path.value == str(tmp_path / "roof.3dm")
    assert designer.export() == str(tmp_path / "roof.3dm"), designer.error
    rhino3dm = pytest.importorskip("rhino3dm")
    model = rhino3dm.File3dm.Read(str(tmp_path / "roof.3dm"))
    kinds = [type(o.Geometry).__name__ for o in model.Objects]
    assert kinds.count("LineCurve") == designer.grid.n_edges
    assert kinds.count("Point") == designer.grid.n_nodes
    assert kinds.count("Brep") == 1  # the design surface goes along
    designer.export_format.value = ".ifc"
    assert designer.export() == str(tmp_path / "roof.ifc"), designer.error
    assert (tmp_path / "roof.ifc").read_text().startswith("ISO-10303-21;")
    # a typed path shows its format; one gridkit does not write leaves the choice alone
    designer.export_path.value = str(tmp_path / "plan.STP")
    assert designer.export_format.value == ".step"
    assert designer.export_path.value == str(tmp_path / "plan.STP")
    designer.export_path.value = str(tmp_path / "plan.txt")
    assert designer.export_format.value == ".step"


# --------------------------------------------------------------------------- lost views
def _browser_draws(figure):
    """What a browser view sends once it has drawn the figure's last edit."""
    figure._js2py_traceDeltas = {"trace_deltas": [], "trace_edit_id":
                                 int(figure._last_trace_edit_id)}


def _later():
    """A time past every edit's due time."""
    import time

    return time.monotonic() + widgets.VIEW_ACK_SECONDS + 1.0


def test_a_view_that_does_not_apply_an_edit_is_built_again_with_the_grid_on_show(designer):
    from gridkit import viz

    _browser_draws(designer.figure)
    _browser_draws(designer.flat_view)
    old_figure, old_flat = designer.figure, designer.flat_view
    designer.controls["rotate_1"].value = 12.0       # an edit of both views
    _browser_draws(designer.flat_view)              # the flat view applies it, the 3D not
    designer._check_views()                         # not yet due: nothing is lost
    assert designer.figure is old_figure
    assert designer._watches["figure"].lost(_later())
    assert not designer._watches["flat_view"].lost(_later())
    designer._check_views(_later())
    assert designer.figure is not old_figure and designer.flat_view is old_flat
    assert designer.view_rebuilds == {"figure": 1, "flat_view": 0}
    assert designer.widget.children[1:3] == (designer.flat_view, designer.figure)
    a = next(t for t in designer.figure.data if t.name == "members A")
    expected = next(t for t in viz.grid_traces(designer.grid) if t.name == "members A")
    np.testing.assert_allclose(np.asarray(a.x, float), np.asarray(expected.x, float))
    # the new view is watched too: drawn, then not its next edit
    _browser_draws(designer.figure)
    designer.controls["rotate_1"].value = 14.0
    assert designer._watches["figure"].lost(_later())


def test_no_view_is_rebuilt_without_a_browser_or_once_it_applied_the_edit(designer):
    old = designer.figure
    designer.controls["rotate_1"].value = 12.0       # no browser: nothing ever drew it
    designer._check_views(_later())
    assert designer.figure is old and designer.view_rebuilds["figure"] == 0
    _browser_draws(designer.figure)                 # drawn: nothing lost
    designer._check_views(_later())
    assert designer.figure is old
    assert designer._watches["figure"].due(_later()) is None


def test_a_lost_view_is_rebuilt_at_most_view_rebuilds_times(designer):
    for k in range(widgets.VIEW_REBUILDS + 2):
        _browser_draws(designer.figure)
        designer.controls["rotate_1"].value = 10.0 + k
        designer._check_views(_later())
    assert designer.view_rebuilds["figure"] == widgets.VIEW_REBUILDS
