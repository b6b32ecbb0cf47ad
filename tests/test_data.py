"""to_data / from_data: NurbsCurve, NurbsSurface and TrimmedSurface as plain data, the layout
the case schema maps its TOML tables onto."""

from __future__ import annotations

import json

import numpy as np
import pytest
from surfaces import bumpy, sphere_patch

from gridkit.cases import builtin_surface, case_from_dict
from gridkit.errors import CaseError, KnotVectorError, NurbsError, TrimError
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.trim import TrimmedSurface


@pytest.mark.parametrize("curve", [
    NurbsCurve.polyline([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]]),
    NurbsCurve.circle([1.0, 2.0], 0.5),
    NurbsCurve.interpolate([[0, 0, 0], [1, 2, 1], [3, 1, 0], [4, 4, 2]]),
])
def test_a_curve_survives_plain_data_and_json(curve):
    data = curve.to_data()
    assert ("weights" in data) == curve.is_rational
    assert NurbsCurve.from_data(json.loads(json.dumps(data))) == curve


@pytest.mark.parametrize("surface", [bumpy(), sphere_patch()])
def test_a_surface_survives_plain_data_and_json(surface):
    assert NurbsSurface.from_data(json.loads(json.dumps(surface.to_data()))) == surface


def test_a_trimmed_surface_survives_plain_data_and_json():
    for name in ("round_hole", "crescent"):
        trimmed = builtin_surface(name)
        again = TrimmedSurface.from_data(json.loads(json.dumps(trimmed.to_data())))
        assert again == trimmed
        assert again.loops == trimmed.loops


def test_from_data_names_the_key_at_fault():
    good = NurbsCurve.polyline([[0.0, 0.0], [1.0, 1.0]]).to_data()
    with pytest.raises(NurbsError, match=r"^g\.nurbs\.knots: must be an array of numbers"):
        NurbsCurve.from_data({**good, "knots": "0 0 1 1"}, where="g.nurbs")
    with pytest.raises(NurbsError, match=r"^degree: must be an integer >= 1, got a boolean$"):
        NurbsCurve.from_data({**good, "degree": True})
    with pytest.raises(NurbsError, match=r"^weight: unknown key; valid keys here: degree, "
                                         r"knots, control_points, weights$"):
        NurbsCurve.from_data({**good, "weight": [1, 1]})
    with pytest.raises(NurbsError, match=r"control_points: must be an array of \[u, v\] points"):
        NurbsCurve.from_data({**good, "control_points": [[0, 0, 0], [1, 1, 1]]}, dim=2)
    # the constructor's own check, prefixed with where the data came from
    with pytest.raises(KnotVectorError, match=r"^outer: knots has 3 knots"):
        NurbsCurve.from_data({**good, "knots": [0, 0, 1]}, where="outer")
    surface = bumpy().to_data()
    del surface["knots_v"]
    with pytest.raises(NurbsError, match=r"^surface\.knots_v: missing"):
        NurbsSurface.from_data(surface, where="surface")
    with pytest.raises(TrimError, match=r"^surface: missing"):
        TrimmedSurface.from_data({"outer": good})


def test_the_case_schema_reports_nurbs_data_against_the_case_key():
    patch = {"degree_u": 1, "degree_v": 1, "knots_u": [0, 0, 1, 1], "knots_v": [0, 0, 1, 1],
             "control_points": [[[0, 0, 0], [0, 4, 0]], [[4, 0, 0], [4, 4, 0]]]}
    base = {"name": "n", "surface": patch, "guides": [{"polyline": [[0.1, 0.1], [0.9, 0.9]]}],
            "grid": {"rod_length": 1.0}}
    case = case_from_dict(base, path="n.toml")
    assert case.trimmed.surface == NurbsSurface.from_data(patch)
    with pytest.raises(CaseError, match=r"^n\.toml: surface\.knots_u: must be an array of "
                                        r"numbers \(a full clamped knot vector\)$"):
        case_from_dict({**base, "surface": {**patch, "knots_u": [0, "a", 1, 1]}}, path="n.toml")
    loop = {"nurbs": {"degree": 1, "knots": [0, 0, 1, 1], "control_points": [[0, 0], [1, 1]],
                      "weights": [1, 0]}}
    with pytest.raises(CaseError, match=r"^n\.toml: guides\[0\]\.nurbs: weights must be finite "
                                        r"and > 0$"):
        case_from_dict({**base, "guides": [loop]}, path="n.toml")
    np.testing.assert_array_equal(
        case_from_dict({**base, "guides": [{"nurbs": {**loop["nurbs"], "weights": [1, 2]}}]}
                       ).guides[0].curve.weights, [1.0, 2.0])
