"""The one validation module (gridkit._validate): every stage checks alike, in one style."""

from __future__ import annotations

import numpy as np
import pytest

from gridkit import _validate as check
from gridkit.errors import (
    FlattenError,
    GenerateError,
    GridError,
    GuideError,
    NurbsError,
    ShapeError,
    TrimError,
)
from gridkit.flattening import flatten
from gridkit.generation import generate
from gridkit.grid import Grid
from gridkit.guides import Guide, GuideFamily, advance
from gridkit.nurbs import NurbsCurve


def test_a_single_point_is_one_point_in_every_stage(dome, dome_trimmed):
    f = flatten(dome_trimmed, (6, 6))
    point = [0.25, 0.75]
    np.testing.assert_array_equal(dome.evaluate(point), dome.evaluate([point]))
    np.testing.assert_array_equal(f.to_flat(point), f.to_flat([point]))
    np.testing.assert_array_equal(dome_trimmed.contains(point), [True])
    # a guide-line needs two points: one point is refused as one point, not as a bad shape
    with pytest.raises(GuideError, match=r"has 1 point\(s\); a guide-line needs at least two"):
        Guide(point)


@pytest.mark.parametrize("stage", ["generate", "advance", "Grid", "GuideFamily"])
def test_a_boolean_is_refused_where_a_rod_length_is_meant(stage, dome_trimmed):
    line = NurbsCurve.polyline([[0.0, 0.0], [1.0, 0.0]])
    calls = {
        "generate": lambda: generate(dome_trimmed, [[[0.1, 0.1], [0.9, 0.9]]], True),
        "advance": lambda: advance(line, True, (0, -1, 1, 1)),
        "Grid": lambda: Grid(xyz=np.zeros((0, 3)), uv=np.zeros((0, 2)), edges=[], faces=(),
                             node_roles=[], node_loops=[], boundary_t=[], edge_roles=[],
                             edge_lines=[], rod_length=True),
        "GuideFamily": lambda: GuideFamily((line,), np.array([0]), True),
    }
    with pytest.raises((GenerateError, GuideError, GridError),
                       match=r"rod_length must be a number \(m\), got True"):
        calls[stage]()


def test_the_message_style_is_the_same_in_every_stage():
    for error in (NurbsError, TrimError, FlattenError, GuideError, GenerateError, GridError):
        with pytest.raises(error) as info:
            check.length(-2, "rod_length", error)
        assert str(info.value) == "rod_length must be finite and > 0 (m), got -2"
        with pytest.raises(error, match=r"^count must be an integer >= 3, got 2.5$"):
            check.integer(2.5, "count", error, minimum=3)
        with pytest.raises(error, match=r"^uv must have shape \(k, 2\), got \(2, 3\)$"):
            check.points(np.zeros((2, 3)), 2, "uv", error)
        with pytest.raises(error, match=r"^method 'x' is unknown; valid: 'a', 'b'$"):
            check.choice("x", "method", ("a", "b"), error)


@pytest.mark.parametrize("bad", [True, np.True_, "1", None, float("nan"), float("inf")])
def test_number_refuses_booleans_strings_and_non_finite_values(bad):
    with pytest.raises(GenerateError, match="merge_tolerance must be"):
        check.number(bad, "merge_tolerance", GenerateError, minimum=0.0, maximum=0.5)


def test_number_bounds_are_named():
    with pytest.raises(GenerateError, match=r"must be finite and in \[0, 0.5\)"):
        check.number(0.5, "merge_tolerance", GenerateError, minimum=0.0, maximum=0.5)
    assert check.number(0, "x", GenerateError, minimum=0.0) == 0.0
    with pytest.raises(GenerateError, match=r"x must be finite and > 0, got 0"):
        check.number(0, "x", GenerateError, minimum=0.0, strict=True)


def test_boolean_accepts_only_true_and_false():
    assert check.boolean(np.False_, "flag", ShapeError) is False
    for bad in (0, 1, "true", None):
        with pytest.raises(ShapeError, match="flag must be True or False"):
            check.boolean(bad, "flag", ShapeError)


def test_real_array_refuses_none_and_complex_values():
    with pytest.raises(ShapeError, match="got None"):
        check.real_array(None, "t", ShapeError)
    with pytest.raises(ShapeError, match="got complex values"):
        check.real_array(np.array([1j]), "t", ShapeError)
    copy = check.real_array(np.arange(3), "t", ShapeError)
    assert copy.dtype == float


def test_data_checks_report_through_the_callers_fail():
    seen = []

    def fail(key: str, problem: str) -> Exception:
        seen.append((key, problem))
        return ValueError(f"{key}: {problem}")

    with pytest.raises(ValueError, match="k: must be an array of numbers"):
        check.data_array([[1, 2], [3]], "k", (None, 2), "an array of numbers", fail)
    with pytest.raises(ValueError, match="n: must be an integer >= 1, got a boolean"):
        check.data_integer(True, "n", fail, 1)
    with pytest.raises(ValueError, match=r"t\.z: unknown key; valid keys here: a, b"):
        check.data_keys({"a": 1, "z": 2}, ("a", "b"), "t", fail)
    assert [k for k, _ in seen] == ["k", "n", "t.z"]
    np.testing.assert_array_equal(
        check.data_array([[1, 2]], "k", (None, 2), "points", fail), [[1.0, 2.0]])
