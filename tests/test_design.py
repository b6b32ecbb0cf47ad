"""The designer's guide-line parameters as pure geometry (gridkit.design) and as a case file's
``[design]`` table: one implementation for the designer, ``gridkit run`` and sweeps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gridkit.cases import case_from_dict, run_case
from gridkit.design import (
    GuideDesign,
    generate_designed,
    guide_crossing,
    reshape,
    start_points,
)
from gridkit.errors import CaseError, GuideError
from gridkit.flattening import flatten

DIAGONALS = [{"polyline": [[-18.0, -13.0], [18.0, 13.0]]},
             {"polyline": [[-18.0, 13.0], [18.0, -13.0]]}]


def case_dict(**tables):
    data = {"name": "design", "surface": {"builtin": "relaxation_example"},
            "guides": DIAGONALS, "grid": {"rod_length": 4.0}, "relax": {"enabled": False},
            "output": {"formats": ["json", "csv"]}}
    data.update(tables)
    return data


def test_guide_design_refuses_what_is_not_a_number():
    with pytest.raises(GuideError, match=r"design.rotate_1 must be a number \(deg\), got True"):
        GuideDesign(rotate_1=True)
    with pytest.raises(GuideError, match="design.bend_2 must be finite"):
        GuideDesign(bend_2=float("nan"))
    assert GuideDesign().is_identity and not GuideDesign(cross_y=0.1).is_identity


def test_rotation_turns_about_the_crossing_and_shift_moves_it():
    roof = case_from_dict(case_dict()).trimmed
    base = start_points(flatten(roof), [d["polyline"] for d in DIAGONALS])
    assert [b.shape for b in base] == [(65, 2), (65, 2)]
    cross = guide_crossing(*base)
    turned = reshape(base, GuideDesign(rotate_1=25.0, rotate_2=-10.0))
    np.testing.assert_allclose(guide_crossing(*turned), cross, atol=1e-9)
    # the angle between the two guides' chords grew by 35 degrees
    def angle(p):
        d = p[-1] - p[0]
        return np.degrees(np.arctan2(d[1], d[0]))
    assert angle(turned[0]) - angle(base[0]) == pytest.approx(25.0)
    assert angle(turned[1]) - angle(base[1]) == pytest.approx(-10.0)
    moved = reshape(base, GuideDesign(cross_x=3.0, cross_y=-2.0))
    np.testing.assert_allclose(guide_crossing(*moved), cross + [3.0, -2.0], atol=1e-9)
    bent = reshape(base, GuideDesign(bend_1=2.0))
    np.testing.assert_allclose(bent[1], base[1])
    assert np.max(np.linalg.norm(bent[0] - base[0], axis=1)) == pytest.approx(2.0)
    with pytest.raises(GuideError, match="only one"):
        reshape(base[:1], GuideDesign(bend_2=1.0))


@pytest.mark.parametrize(("design", "message"), [
    ({"rotate_3": 1.0}, "design.rotate_3: unknown key; valid keys here: cross_x, cross_y"),
    ({"bend_1": "2"}, "design.bend_1: must be a number, got a string"),
    ({"cross_x": True}, "design.cross_x: must be a number, got a boolean"),
])
def test_bad_design_table(design, message):
    with pytest.raises(CaseError, match="^<case dict>: " + message):
        case_from_dict(case_dict(design=design))


def test_second_guide_parameter_needs_a_second_guide():
    with pytest.raises(CaseError, match="design.rotate_2: shapes a second guide"):
        case_from_dict(case_dict(guides=DIAGONALS[:1], design={"rotate_2": 4.0}))


def test_run_with_design_is_the_designed_generation(tmp_path):
    case = case_from_dict(case_dict(design={"cross_x": 2.0, "rotate_1": 12.0, "bend_2": 1.5}))
    result = run_case(case, tmp_path)
    flat = flatten(case.trimmed)
    points = reshape(start_points(flat, case.guides), case.design)
    expected = generate_designed(case.trimmed, points, 4.0, flattening=flat)
    assert result["grid"] == expected
    plain = run_case(case_from_dict(case_dict()), tmp_path / "plain")["grid"]
    assert result["grid"].n_nodes != plain.n_nodes or not np.allclose(
        result["grid"].xyz, plain.xyz)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["design"] == {"cross_x": 2.0, "cross_y": 0.0, "rotate_1": 12.0,
                                 "rotate_2": 0.0, "bend_1": 0.0, "bend_2": 1.5}
    assert "design" not in json.loads((tmp_path / "plain" / "metrics.json").read_text())


def test_designer_opens_a_case_with_design_on_the_grid_gridkit_run_makes(tmp_path):
    pytest.importorskip("ipywidgets")
    pytest.importorskip("plotly")
    from gridkit.widgets import Designer

    case = case_from_dict(case_dict(design={"cross_y": -1.0, "rotate_2": -65.0,
                                            "bend_1": -2.5}))
    designer = Designer(case)
    assert designer.error == ""
    # the sliders start at the case's values (the range widened to hold rotate_2 = -65)
    assert designer.controls["rotate_2"].value == -65.0
    assert designer.controls["rotate_2"].min <= -65.0
    assert designer.design() == case.design
    assert designer.grid == run_case(case, tmp_path)["grid"]
    # a case without [design]: every control at zero, the designer's starting guides
    bare = case_from_dict(case_dict())
    zero = case_from_dict(case_dict(design={}))
    assert Designer(bare).grid == run_case(zero, tmp_path / "zero")["grid"]
