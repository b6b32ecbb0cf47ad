"""One shape for the pipeline API: each stage returns its value, the stage report rides on it,
and the flattening method is chosen by name from one registry everywhere a method is named."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import gridkit
from gridkit import flattening
from gridkit.cases import case_from_dict, run_case
from gridkit.errors import CaseError, FlattenError, GenerateError
from gridkit.flattening import METHODS, Flattening, flatten
from gridkit.generation import GenerateReport, generate
from gridkit.grid import Grid


def test_generate_returns_a_grid_whose_report_says_what_was_done(relaxation_example,
                                                                 diagonals):
    grid = generate(relaxation_example, diagonals, 4.0)
    assert isinstance(grid, Grid)
    report = grid.report
    assert isinstance(report, GenerateReport)
    assert isinstance(report.flattening, Flattening)
    assert report.flattening.method == "equal_area"
    assert report.guide_smoothing is None
    assert len(report.mapped_guides) == len(report.flat_guides) == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        report.guide_smoothing = {}  # type: ignore[misc]


def test_the_report_is_not_part_of_the_value(relaxation_example, diagonals):
    grid = generate(relaxation_example, diagonals, 4.0)
    bare = Grid.from_json(grid.to_json())
    assert bare.report is None
    assert bare == grid and grid == bare                 # equality ignores the report
    assert bare.to_json() == grid.to_json()              # so does every file format
    assert "report" not in grid.to_dict()
    assert grid.with_report("anything") == grid
    # values derived from the grid are new values: no report
    assert grid.triangulate().report is None
    assert grid.with_positions(grid.xyz, grid.uv).report is None
    # with_report shares the read-only arrays
    again = bare.with_report(grid.report)
    assert again.report is grid.report and again.xyz is bare.xyz


def test_triangle_pattern_keeps_the_report(relaxation_example, diagonals):
    grid = generate(relaxation_example, diagonals, 4.0, pattern="triangle")
    assert isinstance(grid.report, GenerateReport)


def test_flattening_has_no_report_of_its_own(relaxation_example):
    assert flatten(relaxation_example, (10, 8)).report is None


def test_the_package_functions_are_the_stage_functions():
    assert gridkit.flatten is flatten
    assert gridkit.generate is generate
    assert gridkit.GenerateReport is GenerateReport
    assert not hasattr(gridkit, "generate_with_report")


# ------------------------------------------------------------------ flattening methods
def test_every_registered_method_flattens_and_is_recorded(relaxation_example):
    assert tuple(METHODS) == ("equal_area", "lscm")
    for name in METHODS:
        f = flatten(relaxation_example, (12, 9), method=name)
        assert f.method == name
        assert f.distortion()["foldovers"] == 0


def test_an_unknown_method_is_refused_everywhere_with_the_valid_names(relaxation_example,
                                                                      diagonals):
    valid = "valid: 'equal_area', 'lscm'"
    with pytest.raises(FlattenError, match=f"method 'lcsm' is unknown; {valid}"):
        flatten(relaxation_example, method="lcsm")
    with pytest.raises(FlattenError, match=f"flattening_method 'lcsm' is unknown; {valid}"):
        generate(relaxation_example, diagonals, 4.0, flattening_method="lcsm")
    data = {"name": "x", "surface": {"builtin": "relaxation_example"},
            "guides": [{"polyline": diagonals[0]}], "grid": {"rod_length": 4.0},
            "flattening": {"method": "lcsm"}}
    with pytest.raises(CaseError, match=r"x\.toml: flattening\.method: unknown method 'lcsm'; "
                                        r"valid: equal_area, lscm"):
        case_from_dict(data, path="x.toml")
    data["flattening"] = {"methd": "lscm"}
    with pytest.raises(CaseError, match=r"flattening\.methd: unknown key; valid keys here: "
                                        r"method"):
        case_from_dict(data, path="x.toml")


def test_generate_takes_the_method_by_name(relaxation_example, diagonals):
    lscm = generate(relaxation_example, diagonals, 4.0, flattening_method="lscm")
    assert lscm.report.flattening.method == "lscm"
    given = flatten(relaxation_example, method="lscm")
    assert generate(relaxation_example, diagonals, 4.0, flattening=given) == lscm
    assert generate(relaxation_example, diagonals, 4.0, flattening=given,
                    flattening_method="lscm") == lscm
    with pytest.raises(GenerateError, match="flattening_method 'equal_area' differs from the "
                                            "method of the flattening given"):
        generate(relaxation_example, diagonals, 4.0, flattening=given,
                 flattening_method="equal_area")
    assert lscm != generate(relaxation_example, diagonals, 4.0)   # it is another flattening


def test_a_case_file_selects_the_method_and_the_outputs_keep_their_format(tmp_path,
                                                                          diagonals):
    data = {"name": "lscm case", "surface": {"builtin": "relaxation_example"},
            "guides": [{"polyline": g} for g in diagonals], "grid": {"rod_length": 4.0},
            "relax": {"enabled": False}, "output": {"formats": ["json", "csv"]}}
    default = case_from_dict(data)
    assert default.flattening_method == "equal_area"
    data["flattening"] = {"method": "lscm"}
    case = case_from_dict(data)
    assert case.flattening_method == "lscm"
    result = run_case(case, tmp_path / "out")
    assert result["flattening"].method == "lscm"
    assert result["grid"] == generate(case.trimmed, list(case.guides), 4.0,
                                      flattening_method="lscm")
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert set(metrics) == {"format", "case", "rod_length", "pattern", "counts",
                            "guide_smoothing", "before", "after", "relax", "validity"}


def test_a_method_added_to_the_registry_is_selectable_everywhere(monkeypatch, tmp_path,
                                                                 relaxation_example,
                                                                 diagonals):
    """What adding a method takes: its function and one registry entry."""
    def plan_view(xyz: np.ndarray, *, length_weight: float = 0.0) -> np.ndarray:
        return xyz[..., :2] - xyz[xyz.shape[0] // 2, xyz.shape[1] // 2, :2]

    monkeypatch.setitem(flattening._METHODS, "plan_view", plan_view)
    f = flatten(relaxation_example, (10, 8), method="plan_view")
    np.testing.assert_allclose(f.flat, f.xyz[..., :2] - f.xyz[5, 4, :2])
    grid = generate(relaxation_example, diagonals, 4.0, flattening_method="plan_view")
    assert grid.report.flattening.method == "plan_view"
    data = {"name": "plan", "surface": {"builtin": "relaxation_example"},
            "guides": [{"polyline": g} for g in diagonals], "grid": {"rod_length": 4.0},
            "flattening": {"method": "plan_view"}, "relax": {"enabled": False},
            "output": {"formats": ["json"]}}
    result = run_case(case_from_dict(data), tmp_path / "out")
    assert result["grid"] == grid
