"""Adversarial bad-input probes of gridkit's public API and command line.

The rule under test (helpers' brief): bad input gets a clear one-line error naming what is
wrong and what would be valid, as a :class:`gridkit.errors.GridkitError` subclass (API) or
exit code 2 with exactly one line on stderr (CLI); no raw numpy/scipy/shapely/OCP exception,
no traceback, and nothing a user had is lost or half-written.

Each probe asserts the exception class and a fragment of the message; its id says what holds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from surfaces import dome

from gridkit import cli
from gridkit.errors import (
    CaseError,
    DegreeError,
    ExchangeError,
    FlattenError,
    GenerateError,
    GridError,
    GridkitError,
    GuideError,
    KnotVectorError,
    NurbsError,
    RelaxError,
    ShapeError,
    TrimError,
    WeightError,
)
from gridkit.flattening import flatten
from gridkit.generation import generate
from gridkit.grid import Grid
from gridkit.guides import Guide, advance
from gridkit.metrics import measure
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.relaxation import FairParams, ParticleSpringParams, relax
from gridkit.trim import TrimmedSurface

GRIDKIT = Path(sys.executable).parent / "gridkit"
NAN, INF = float("nan"), float("inf")


# ====================================================================== shared fixtures
SURFACE = dome()
TRIMMED = TrimmedSurface(SURFACE)
FLAT = flatten(TRIMMED, (8, 8))
G1 = [[0.05, 0.05], [0.95, 0.95]]
G2 = [[0.05, 0.95], [0.95, 0.05]]
PS = "particle_spring"  # the paper's method, by name
GRID = generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT)
LINE = NurbsCurve(1, [0, 0, 1, 1], [[0, 0], [1, 1]])
KS = [0, 0, 1, 1]
CPS = np.zeros((2, 2, 3))
CPS[1, :, 0] = 1.0
CPS[:, 1, 1] = 1.0


def _curve(**kw):
    return NurbsCurve(**{"degree": 1, "knots": [0, 0, 1, 1],
                         "control_points": [[0, 0], [1, 1]], **kw})


def _surf(**kw):
    return NurbsSurface(**{"degree_u": 1, "degree_v": 1, "knots_u": KS, "knots_v": KS,
                           "control_points": CPS, **kw})


def _sq(a, b, c, d):
    return [[a, c], [b, c], [b, d], [a, d]]


def _grid_json(**changes) -> str:
    data = json.loads(GRID.to_json())
    data.update(changes)
    return json.dumps(data)


def _check(exc_info, fragment: str) -> None:
    msg = str(exc_info.value)
    assert "\n" not in msg, f"message is not one line: {msg!r}"
    assert fragment in msg, f"{fragment!r} not in {msg!r}"


# ====================================================================== API probes
# (id, thunk, expected GridkitError subclass, message fragment)
API_PROBES = [
    # ---- NurbsCurve constructor
    ("curve degree 0", lambda: _curve(degree=0), DegreeError, "integer >= 1"),
    ("curve degree float", lambda: _curve(degree=1.5), DegreeError, "got 1.5"),
    ("curve degree str", lambda: _curve(degree="1"), DegreeError, "integer >= 1"),
    ("curve degree None", lambda: _curve(degree=None), DegreeError, "got None"),
    ("curve degree bool", lambda: _curve(degree=True), DegreeError, "got True"),
    ("curve degree huge", lambda: _curve(degree=10**20), DegreeError, "needs at least"),
    ("curve knots short", lambda: _curve(knots=[0, 0, 1]), KnotVectorError, "need 4"),
    ("curve knots decreasing", lambda: _curve(knots=[1, 1, 0, 0]), KnotVectorError,
     "non-decreasing"),
    ("curve knots unclamped",
     lambda: NurbsCurve(2, [0, 1, 2, 3, 4, 5], [[0, 0], [1, 1], [2, 0]]), KnotVectorError,
     "clamped"),
    ("curve knots nan", lambda: _curve(knots=[0, 0, NAN, 1]), KnotVectorError, "finite"),
    ("curve knots inf", lambda: _curve(knots=[0, 0, 1, INF]), KnotVectorError, "finite"),
    ("curve knots 2-D", lambda: _curve(knots=[[0, 0], [1, 1]]), KnotVectorError, "1-D"),
    ("curve knots str", lambda: _curve(knots="abcd"), KnotVectorError, "real numbers"),
    ("curve knots empty domain", lambda: _curve(knots=[0, 0, 0, 0]), KnotVectorError,
     "empty domain"),
    ("curve cp empty", lambda: _curve(control_points=[], knots=[0, 1]), ShapeError,
     "(n, 2) or (n, 3)"),
    ("curve cp empty 2-D", lambda: _curve(control_points=np.zeros((0, 2)), knots=[0, 1]),
     DegreeError, "at least 2 control points"),
    ("curve cp 1-D", lambda: _curve(control_points=[0, 1]), ShapeError, "got (2,)"),
    ("curve cp 4 columns", lambda: _curve(control_points=np.ones((2, 4))), ShapeError,
     "got (2, 4)"),
    ("curve cp 1 column", lambda: _curve(control_points=[[0], [1]]), ShapeError, "got (2, 1)"),
    ("curve cp 3-D array", lambda: _curve(control_points=np.zeros((2, 2, 2))), ShapeError,
     "got (2, 2, 2)"),
    ("curve cp nan", lambda: _curve(control_points=[[0, NAN], [1, 1]]), ShapeError, "finite"),
    ("curve cp inf", lambda: _curve(control_points=[[0, INF], [1, 1]]), ShapeError, "finite"),
    ("curve cp ragged", lambda: _curve(control_points=[[0, 0], [1]]), ShapeError,
     "array of real numbers"),
    ("curve cp strings", lambda: _curve(control_points=[["a", "b"], ["c", "d"]]), ShapeError,
     "array of real numbers"),
    ("curve weights negative", lambda: _curve(weights=[1, -1]), WeightError, "> 0"),
    ("curve weights zero", lambda: _curve(weights=[1, 0]), WeightError, "> 0"),
    ("curve weights nan", lambda: _curve(weights=[1, NAN]), WeightError, "finite"),
    ("curve weights wrong length", lambda: _curve(weights=[1, 1, 1]), WeightError,
     "shape (2,)"),
    ("curve weights scalar", lambda: _curve(weights=1.0), WeightError, "shape (2,)"),
    # ---- NurbsCurve methods
    ("curve evaluate nan", lambda: LINE.evaluate(NAN), ShapeError, "finite"),
    ("curve evaluate inf", lambda: LINE.evaluate([INF]), ShapeError, "finite"),
    ("curve evaluate 2-D t", lambda: LINE.evaluate([[0.1, 0.2]]), ShapeError, "shape (k,)"),
    ("curve evaluate str", lambda: LINE.evaluate("x"), ShapeError, "real numbers"),
    ("curve derivatives order -1", lambda: LINE.derivatives([0.5], order=-1), NurbsError,
     "integer >= 0"),
    ("curve derivatives order float", lambda: LINE.derivatives([0.5], order=1.5), NurbsError,
     "integer >= 0"),
    ("curve sample 0", lambda: LINE.sample(0), NurbsError, "integer >= 2"),
    ("curve sample 1", lambda: LINE.sample(1), NurbsError, "integer >= 2"),
    ("curve sample float", lambda: LINE.sample(2.5), NurbsError, "integer >= 2"),
    ("curve divide_by_count 0", lambda: LINE.divide_by_count(0), NurbsError, "integer >= 1"),
    ("curve divide_by_count -1", lambda: LINE.divide_by_count(-1), NurbsError,
     "integer >= 1"),
    ("curve divide_by_length 0", lambda: LINE.divide_by_length(0), NurbsError, "> 0"),
    ("curve divide_by_length -1", lambda: LINE.divide_by_length(-1), NurbsError, "> 0"),
    ("curve divide_by_length nan", lambda: LINE.divide_by_length(NAN), NurbsError, "finite"),
    ("curve divide_by_length inf", lambda: LINE.divide_by_length(INF), NurbsError, "finite"),
    ("curve divide_by_length tiny", lambda: LINE.divide_by_length(1e-15), NurbsError,
     "at most 10 million"),
    ("curve extend nan", lambda: LINE.extend(NAN), NurbsError, "start must be finite"),
    ("curve extend negative", lambda: LINE.extend(-1), NurbsError, ">= 0"),
    ("curve extend inf", lambda: LINE.extend(0, INF), NurbsError, "end must be finite"),
    ("curve closest wrong dim", lambda: LINE.closest_points([[0, 0, 0]]), ShapeError,
     "shape (k, 2)"),
    ("curve closest nan", lambda: LINE.closest_points([[NAN, 0]]), ShapeError, "finite"),
    ("curve closest iterations 0", lambda: LINE.closest_points([[0, 0]], iterations=0),
     NurbsError, "iterations must be an integer >= 1"),
    ("curve closest t0 mismatch", lambda: LINE.closest_points([[0, 0], [1, 1]], t0=[0.1]),
     ShapeError, "to match points"),
    ("curve project_step mismatch", lambda: LINE.project_step([[0, 0], [1, 1]], [0.1]),
     ShapeError, "to match points"),
    ("curve param_at_length nan", lambda: LINE.param_at_length([NAN]), ShapeError, "finite"),
    ("curve arc_length nan", lambda: LINE.arc_length([NAN]), ShapeError, "finite"),
    ("curve is_closed tol -1", lambda: LINE.is_closed(-1), NurbsError, ">= 0"),
    ("polyline one point", lambda: NurbsCurve.polyline([[0, 0]]), ShapeError,
     "2 distinct points"),
    ("polyline empty", lambda: NurbsCurve.polyline([]), ShapeError, "(k, 2) or (k, 3)"),
    ("polyline repeated point", lambda: NurbsCurve.polyline([[0, 0], [0, 0]]), ShapeError,
     "2 distinct points"),
    ("polyline 1-D", lambda: NurbsCurve.polyline([0, 1, 2]), ShapeError, "got (3,)"),
    ("polyline nan", lambda: NurbsCurve.polyline([[0, 0], [NAN, 1]]), ShapeError, "finite"),
    ("circle radius 0", lambda: NurbsCurve.circle([0, 0], 0), NurbsError, "> 0"),
    ("circle radius -1", lambda: NurbsCurve.circle([0, 0], -1), NurbsError, "> 0"),
    ("circle radius nan", lambda: NurbsCurve.circle([0, 0], NAN), NurbsError, "finite"),
    ("circle radius inf", lambda: NurbsCurve.circle([0, 0], INF), NurbsError, "finite"),
    ("circle center scalar", lambda: NurbsCurve.circle(0, 1), ShapeError, "shape (2,)"),
    ("circle center nan", lambda: NurbsCurve.circle([NAN, 0], 1), ShapeError, "finite"),
    ("interpolate one point", lambda: NurbsCurve.interpolate([[0, 0]]), ShapeError,
     "k >= 2"),
    ("interpolate repeated points",
     lambda: NurbsCurve.interpolate([[0, 0], [1, 0], [1, 0], [2, 1]]), ShapeError,
     "must not repeat"),
    ("interpolate degree 0", lambda: NurbsCurve.interpolate([[0, 0], [1, 0], [2, 1]], 0),
     DegreeError, "integer >= 1"),
    ("interpolate nan", lambda: NurbsCurve.interpolate([[0, 0], [1, NAN], [2, 1]]),
     ShapeError, "finite"),
    ("from_geomdl garbage", lambda: NurbsCurve.from_geomdl(42), NurbsError,
     "must be a geomdl curve"),
    # ---- NurbsSurface
    ("surface cp 2-D", lambda: _surf(control_points=CPS.reshape(4, 3)), ShapeError,
     "(nu, nv, 3)"),
    ("surface cp xy only", lambda: _surf(control_points=CPS[..., :2]), ShapeError,
     "(nu, nv, 3)"),
    ("surface cp 4-D", lambda: _surf(control_points=CPS[None]), ShapeError, "(nu, nv, 3)"),
    ("surface cp nan", lambda: _surf(control_points=np.where(CPS == 1, NAN, CPS)), ShapeError,
     "finite"),
    ("surface cp empty", lambda: _surf(control_points=np.zeros((0, 0, 3))), DegreeError,
     "at least 2 control points"),
    ("surface cp ragged", lambda: _surf(control_points=[[[0, 0, 0], [0, 1, 0]], [[1, 0, 0]]]),
     ShapeError, "array of real numbers"),
    ("surface knots_u length", lambda: _surf(knots_u=[0, 0, 0, 1, 1]), KnotVectorError,
     "knots_u has 5 knots"),
    ("surface knots_v nan", lambda: _surf(knots_v=[0, 0, NAN, 1]), KnotVectorError,
     "knots_v"),
    ("surface degree_v 0", lambda: _surf(degree_v=0), DegreeError, "degree_v"),
    ("surface degree_u too high", lambda: _surf(degree_u=5), DegreeError,
     "at least 6 control points"),
    ("surface weights shape", lambda: _surf(weights=np.ones(4)), WeightError, "(2, 2)"),
    ("surface weights negative", lambda: _surf(weights=-np.ones((2, 2))), WeightError, "> 0"),
    ("surface weights inf", lambda: _surf(weights=np.full((2, 2), INF)), WeightError,
     "finite"),
    ("surface evaluate 3 columns", lambda: SURFACE.evaluate([[0.5, 0.5, 0.5]]), ShapeError,
     "shape (k, 2)"),
    ("surface evaluate nan", lambda: SURFACE.evaluate([[NAN, 0.5]]), ShapeError, "finite"),
    ("surface evaluate inf", lambda: SURFACE.evaluate([[INF, 0.5]]), ShapeError, "finite"),
    ("surface evaluate str", lambda: SURFACE.evaluate("ab"), ShapeError, "real numbers"),
    ("surface evaluate 3-D array", lambda: SURFACE.evaluate(np.zeros((2, 2, 2))), ShapeError,
     "shape (k, 2)"),
    ("surface evaluate_grid 2-D u", lambda: SURFACE.evaluate_grid([[0.1]], [0.1]), ShapeError,
     "u must have shape (k,)"),
    ("surface evaluate_grid nan", lambda: SURFACE.evaluate_grid([NAN], [0.1]), ShapeError,
     "finite"),
    ("surface derivatives order -1", lambda: SURFACE.derivatives([[0.5, 0.5]], order=-1),
     NurbsError, "integer >= 0"),
    ("surface normals nan", lambda: SURFACE.normals([[NAN, 0.5]]), ShapeError, "finite"),
    ("surface closest 2 columns", lambda: SURFACE.closest_points([[0, 0]]), ShapeError,
     "shape (k, 3)"),
    ("surface closest nan", lambda: SURFACE.closest_points([[0, 0, NAN]]), ShapeError,
     "finite"),
    ("surface closest uv0 mismatch",
     lambda: SURFACE.closest_points([[0, 0, 0], [1, 1, 0]], uv0=[[0.1, 0.1]]), ShapeError,
     "to match xyz"),
    ("surface closest seeds 0", lambda: SURFACE.closest_points([[0, 0, 0]], seeds=0),
     NurbsError, "seeds must be an integer >= 1"),
    ("surface project_step mismatch",
     lambda: SURFACE.project_step([[0, 0, 0], [1, 1, 0]], [[0.1, 0.1]]), ShapeError,
     "to match xyz"),
    ("surface fit count too small", lambda: NurbsSurface.fit(np.zeros((5, 5, 3)), 2, 2),
     DegreeError, "too small for degree 3"),
    ("surface fit count > points",
     lambda: NurbsSurface.fit(np.random.default_rng(0).random((5, 5, 3)), 10, 10),
     NurbsError, "exceeds the 5 points"),
    ("surface fit points 2-D", lambda: NurbsSurface.fit(np.zeros((5, 3)), 4, 4), ShapeError,
     "(a, b, 3)"),
    ("surface fit nan", lambda: NurbsSurface.fit(np.full((5, 5, 3), NAN), 4, 4), ShapeError,
     "finite"),
    ("surface fit u repeated",
     lambda: NurbsSurface.fit(np.random.default_rng(0).random((5, 5, 3)), 4, 4, u=[0] * 5),
     NurbsError, "non-decreasing"),
    ("cylinder radius -1", lambda: NurbsSurface.cylinder(radius=-1, height=1), NurbsError,
     "radius"),
    ("cylinder height nan", lambda: NurbsSurface.cylinder(radius=1, height=NAN), NurbsError,
     "height"),
    # ---- TrimmedSurface
    ("trim surface None", lambda: TrimmedSurface(None), TrimError,
     "must be a NurbsSurface, got NoneType"),
    ("trim open loop",
     lambda: TrimmedSurface(SURFACE, NurbsCurve.polyline([[.1, .1], [.9, .1], [.9, .9]])),
     TrimError, "outer loop is not closed"),
    ("trim figure eight",
     lambda: TrimmedSurface(SURFACE, [[.1, .1], [.9, .9], [.9, .1], [.1, .9]]), TrimError,
     "outer loop is self-intersecting at (u, v) = (0.5, 0.5)"),
    ("trim bow-tie hole",
     lambda: TrimmedSurface(SURFACE, holes=[[[.3, .3], [.6, .6], [.6, .3], [.3, .6]]]),
     TrimError, "hole 1 is self-intersecting"),
    ("trim spike touching itself",
     lambda: TrimmedSurface(SURFACE, [[.1, .1], [.9, .1], [.9, .9], [.5, .5], [.9, .9],
                                      [.1, .9]]), TrimError, "self-intersecting"),
    ("trim out of domain", lambda: TrimmedSurface(SURFACE, _sq(-.5, .9, .1, .9)), TrimError,
     "leaves the surface domain [0, 1] x [0, 1]"),
    ("trim far out of domain", lambda: TrimmedSurface(SURFACE, _sq(10, 20, 10, 20)),
     TrimError, "leaves the surface domain"),
    ("trim circle out of domain",
     lambda: TrimmedSurface(SURFACE, NurbsCurve.circle([.5, .5], 1.0)), TrimError,
     "leaves the surface domain"),
    ("trim hole outside outer",
     lambda: TrimmedSurface(SURFACE, _sq(.1, .5, .1, .5), holes=[_sq(.6, .8, .6, .8)]),
     TrimError, "hole 1 lies outside the outer loop"),
    ("trim hole crossing outer",
     lambda: TrimmedSurface(SURFACE, _sq(.1, .5, .1, .5), holes=[_sq(.4, .8, .2, .3)]),
     TrimError, "hole 1 crosses or touches the outer loop"),
    ("trim hole touching outer",
     lambda: TrimmedSurface(SURFACE, _sq(.1, .5, .1, .5), holes=[_sq(.1, .3, .2, .3)]),
     TrimError, "hole 1 crosses or touches the outer loop"),
    ("trim hole equal to outer",
     lambda: TrimmedSurface(SURFACE, _sq(.1, .9, .1, .9), holes=[_sq(.1, .9, .1, .9)]),
     TrimError, "crosses or touches the outer loop"),
    ("trim overlapping holes",
     lambda: TrimmedSurface(SURFACE, holes=[_sq(.2, .5, .2, .5), _sq(.4, .7, .4, .7)]),
     TrimError, "hole 1 overlaps hole 2"),
    ("trim nested holes",
     lambda: TrimmedSurface(SURFACE, holes=[_sq(.2, .8, .2, .8), _sq(.4, .6, .4, .6)]),
     TrimError, "hole 1 overlaps hole 2"),
    ("trim identical holes",
     lambda: TrimmedSurface(SURFACE, holes=[_sq(.2, .5, .2, .5)] * 2), TrimError,
     "hole 1 overlaps hole 2"),
    ("trim touching holes",
     lambda: TrimmedSurface(SURFACE, holes=[_sq(.2, .5, .2, .5), _sq(.5, .7, .2, .5)]),
     TrimError, "pairwise disjoint"),
    ("trim collinear loop", lambda: TrimmedSurface(SURFACE, [[.1, .1], [.5, .5], [.9, .9]]),
     TrimError, "outer loop encloses no area"),
    ("trim back-and-forth loop",
     lambda: TrimmedSurface(SURFACE, [[.1, .1], [.9, .1], [.5, .1], [.2, .1]]), TrimError,
     "encloses no area"),
    ("trim tiny loop", lambda: TrimmedSurface(SURFACE, _sq(.5, .5 + 1e-14, .5, .5 + 1e-14)),
     TrimError, "encloses no area"),
    ("trim closed 2-point curve",
     lambda: TrimmedSurface(SURFACE, NurbsCurve.polyline([[.1, .1], [.9, .9]], closed=True)),
     TrimError, "encloses no area"),
    ("trim two points", lambda: TrimmedSurface(SURFACE, [[.1, .1], [.9, .9]]), TrimError,
     "needs at least 3"),
    ("trim empty (k, 2)", lambda: TrimmedSurface(SURFACE, np.zeros((0, 2))), TrimError,
     "needs at least 3"),
    ("trim empty list", lambda: TrimmedSurface(SURFACE, []), TrimError, "(k, 2) array"),
    ("trim all points equal", lambda: TrimmedSurface(SURFACE, [[.5, .5]] * 5), TrimError,
     "distinct points"),
    ("trim 3 columns", lambda: TrimmedSurface(SURFACE, [[.1, .1, 0], [.9, .1, 0], [.9, .9, 0]]),
     TrimError, "shape (3, 3)"),
    ("trim nan", lambda: TrimmedSurface(SURFACE, [[.1, .1], [NAN, .1], [.9, .9]]), TrimError,
     "NaN or inf"),
    ("trim inf", lambda: TrimmedSurface(SURFACE, [[.1, .1], [INF, .1], [.9, .9]]), TrimError,
     "NaN or inf"),
    ("trim outer str", lambda: TrimmedSurface(SURFACE, "abc"), TrimError, "got str"),
    ("trim 3-D curve",
     lambda: TrimmedSurface(SURFACE, NurbsCurve.polyline([[0, 0, 0], [1, 0, 0], [1, 1, 0]],
                                                         closed=True)),
     TrimError, "use TrimmedSurface.from_xyz"),
    ("trim holes one array", lambda: TrimmedSurface(SURFACE, holes=np.array(_sq(.2, .5, .2, .5))),
     TrimError, "wrap one hole as (hole,)"),
    ("trim holes int", lambda: TrimmedSurface(SURFACE, holes=5), TrimError,
     "sequence of loops, got int"),
    ("trim holes None", lambda: TrimmedSurface(SURFACE, holes=None), TrimError,
     "got NoneType"),
    ("trim from_xyz far", lambda: TrimmedSurface.from_xyz(SURFACE, [[0, 0, 100], [10, 0, 100],
                                                                   [10, 10, 100]]),
     TrimError, "from the surface"),
    ("trim from_xyz 2 columns",
     lambda: TrimmedSurface.from_xyz(SURFACE, [[0, 0], [10, 0], [10, 10]]), TrimError,
     "(k, 3) array"),
    ("trim from_xyz tolerance -1",
     lambda: TrimmedSurface.from_xyz(SURFACE, [[0, 0, 0], [10, 0, 0], [10, 10, 0]],
                                     tolerance=-1), TrimError, "tolerance must be finite"),
    ("trim from_xyz uv curve",
     lambda: TrimmedSurface.from_xyz(SURFACE, NurbsCurve.polyline([[0, 0], [1, 0], [1, 1]],
                                                                  closed=True)),
     TrimError, "use from_uv"),
    ("trim contains 3 columns", lambda: TRIMMED.contains([[.5, .5, .5]]), TrimError,
     "shape (k, 2)"),
    ("trim contains nan", lambda: TRIMMED.contains([[NAN, .5]]), TrimError, "NaN or inf"),
    ("trim contains tolerance -1", lambda: TRIMMED.contains([[.5, .5]], tolerance=-1),
     TrimError, ">= 0"),
    ("trim loop_uv index 5", lambda: TRIMMED.loop_uv(5), TrimError, "out of range"),
    ("trim loop_uv index -1", lambda: TRIMMED.loop_uv(-1), TrimError, "out of range"),
    ("trim loop_uv index float", lambda: TRIMMED.loop_uv(0.5), TrimError, "integer"),
    ("trim loop_uv count 2", lambda: TRIMMED.loop_uv(0, count=2), TrimError, ">= 3"),
    # ---- flatten
    ("flatten resolution 0", lambda: flatten(TRIMMED, 0), FlattenError, "2 <= N, M <= 2000"),
    ("flatten resolution (1, 1)", lambda: flatten(TRIMMED, (1, 1)), FlattenError, "(1, 1)"),
    ("flatten resolution negative", lambda: flatten(TRIMMED, (-4, 4)), FlattenError,
     "(-4, 4)"),
    ("flatten resolution float", lambda: flatten(TRIMMED, (4.5, 4)), FlattenError,
     "integers"),
    ("flatten resolution 1-tuple", lambda: flatten(TRIMMED, (4,)), FlattenError, "pair"),
    ("flatten resolution 3-tuple", lambda: flatten(TRIMMED, (4, 4, 4)), FlattenError, "pair"),
    ("flatten resolution huge", lambda: flatten(TRIMMED, (10**6, 10**6)), FlattenError,
     "<= 2000"),
    ("flatten resolution nan", lambda: flatten(TRIMMED, (NAN, 4)), FlattenError, "integers"),
    ("flatten resolution str", lambda: flatten(TRIMMED, "8x8"), FlattenError, "'8x8'"),
    ("flatten resolution bool", lambda: flatten(TRIMMED, (True, True)), FlattenError,
     "integers"),
    ("flatten method typo", lambda: flatten(TRIMMED, (8, 8), method="equal-area"),
     FlattenError, "method 'equal-area' is unknown; valid: 'equal_area', 'lscm'"),
    ("flatten method None", lambda: flatten(TRIMMED, (8, 8), method=None), FlattenError,
     "method None is unknown; valid: 'equal_area', 'lscm'"),
    ("flatten surface None", lambda: flatten(None), FlattenError,
     "NurbsSurface or a TrimmedSurface"),
    ("flatten surface array", lambda: flatten(np.zeros((4, 4, 3))), FlattenError,
     "got ndarray"),
    ("flatten length_weight -1", lambda: flatten(TRIMMED, (8, 8), length_weight=-1),
     FlattenError, ">= 0"),
    ("flatten to_flat nan", lambda: FLAT.to_flat([[NAN, .5]]), FlattenError, "finite"),
    ("flatten to_flat 3 columns", lambda: FLAT.to_flat([[.5, .5, .5]]), FlattenError,
     "shape (k, 2)"),
    ("flatten to_uv nan", lambda: FLAT.to_uv([[NAN, .5]]), FlattenError, "finite"),
    ("flatten to_uv str", lambda: FLAT.to_uv("ab"), FlattenError,
     "xy must be an array of real numbers"),
    ("flatten loops_flat count 0", lambda: FLAT.loops_flat(0), FlattenError, ">= 3"),
    # ---- Guide / advance
    ("guide space typo", lambda: Guide(G1, space="UV"), GuideError,
     "valid: 'uv', 'flat', 'xyz'"),
    ("guide one point", lambda: Guide([[.1, .1]]), GuideError, "at least two distinct"),
    ("guide repeated points", lambda: Guide([[.1, .1], [.1, .1]]), GuideError,
     "zero length"),
    ("guide nan", lambda: Guide([[.1, NAN], [.9, .9]]), GuideError, "NaN or inf"),
    ("guide inf", lambda: Guide([[.1, INF], [.9, .9]]), GuideError, "NaN or inf"),
    ("guide empty", lambda: Guide([]), GuideError, "has 0 point(s); a guide-line needs at least"),
    ("guide 1-D", lambda: Guide([.1, .9]), GuideError, "has 1 point(s); a guide-line needs"),
    ("guide 3 columns in uv", lambda: Guide([[.1, .1, 0], [.9, .9, 0]]), GuideError,
     "shape (k, 2)"),
    ("guide xyz with 2 columns", lambda: Guide(G1, space="xyz"), GuideError, "shape (k, 3)"),
    ("guide str", lambda: Guide("abc"), GuideError,
     "Guide curve (uv) must be an array of real numbers"),
    ("guide 3-D curve in uv", lambda: Guide(NurbsCurve.polyline([[0, 0, 0], [1, 1, 1]])),
     GuideError, "needs a 2D curve"),
    ("advance rod 0", lambda: advance(LINE, 0, (0, 0, 1, 1)), GuideError, "rod_length"),
    ("advance region 3 values", lambda: advance(LINE, .1, (0, 0, 1)), GuideError,
     "(xmin, ymin, xmax, ymax)"),
    ("advance region inverted", lambda: advance(LINE, .1, (1, 1, 0, 0)), GuideError,
     "xmax > xmin"),
    ("advance region nan", lambda: advance(LINE, .1, (0, 0, NAN, 1)), GuideError, "finite"),
    ("advance 3-D guide", lambda: advance(NurbsCurve.polyline([[0, 0, 0], [1, 1, 1]]), .1,
                                          (0, 0, 1, 1)), GuideError, "2D NurbsCurve"),
    # ---- generate
    ("generate guide outside domain",
     lambda: generate(TRIMMED, [[[2, 2], [3, 3]], G2], 1.0, flattening=FLAT), GuideError,
     "guide 0: Guide lies outside the surface's uv domain"),
    ("generate guide one point",
     lambda: generate(TRIMMED, [[[.5, .5]], G2], 1.0, flattening=FLAT), GuideError,
     "guide 0:"),
    ("generate guide repeated points",
     lambda: generate(TRIMMED, [[[.5, .5], [.5, .5]], G2], 1.0, flattening=FLAT), GuideError,
     "zero length"),
    ("generate guide nan",
     lambda: generate(TRIMMED, [[[.5, NAN], [.9, .9]], G2], 1.0, flattening=FLAT), GuideError,
     "NaN or inf"),
    ("generate closed-circle guide folds",
     lambda: generate(TRIMMED, [NurbsCurve.circle([.5, .5], .3), G2], 1.0, flattening=FLAT),
     GuideError, "folds on itself"),
    ("generate zig-zag guide folds",
     lambda: generate(TRIMMED, [[[.1, .1], [.9, .2], [.1, .3], [.9, .4]], G2], 1.0,
                      flattening=FLAT), GuideError, "use a less curved guide"),
    ("generate flat guide outside the domain",
     lambda: generate(TRIMMED, [Guide([[100, 100], [200, 200]], space="flat"), G2], 1.0,
                      flattening=FLAT), GuideError, "lies entirely outside the trimmed domain"),
    ("generate rod 0", lambda: generate(TRIMMED, [G1, G2], 0, flattening=FLAT), GenerateError,
     "rod_length must be finite and > 0"),
    ("generate rod -1", lambda: generate(TRIMMED, [G1, G2], -1, flattening=FLAT),
     GenerateError, "rod_length must be finite and > 0 (m), got -1"),
    ("generate rod nan", lambda: generate(TRIMMED, [G1, G2], NAN, flattening=FLAT),
     GenerateError, "got nan"),
    ("generate rod inf", lambda: generate(TRIMMED, [G1, G2], INF, flattening=FLAT),
     GenerateError, "got inf"),
    ("generate rod absurdly small", lambda: generate(TRIMMED, [G1, G2], 1e-9, flattening=FLAT),
     GenerateError, "more than max_nodes"),
    ("generate rod None", lambda: generate(TRIMMED, [G1, G2], None, flattening=FLAT),
     GenerateError, "rod_length must be a number (m), got None"),
    ("generate rod bool", lambda: generate(TRIMMED, [G1, G2], True, flattening=FLAT),
     GenerateError, "got True"),
    ("generate rod larger than domain",
     lambda: generate(TRIMMED, [G1, G2], 1e6, flattening=FLAT), GenerateError,
     "larger than the trimmed domain"),
    ("generate parallel guides",
     lambda: generate(TRIMMED, [G1, [[.1, .05], [1.0, .95]]], 1.0, flattening=FLAT),
     GuideError, "nearly parallel"),
    ("generate identical guides", lambda: generate(TRIMMED, [G1, G1], 1.0, flattening=FLAT),
     GuideError, "at least 10 deg apart"),
    ("generate three guides", lambda: generate(TRIMMED, [G1, G2, G1], 1.0, flattening=FLAT),
     GuideError, "one or two guides, got 3"),
    ("generate no guides", lambda: generate(TRIMMED, [], 1.0, flattening=FLAT), GuideError,
     "got 0"),
    ("generate guides None", lambda: generate(TRIMMED, None, 1.0, flattening=FLAT),
     GuideError, "one or two"),
    ("generate pattern typo", lambda: generate(TRIMMED, [G1, G2], 1.0, "quads", flattening=FLAT),
     GenerateError, "valid: 'quad', 'triangle'"),
    ("generate pattern None", lambda: generate(TRIMMED, [G1, G2], 1.0, None, flattening=FLAT),
     GenerateError, "pattern None is unknown"),
    ("generate merge_tolerance -0.1",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, merge_tolerance=-0.1),
     GenerateError, "merge_tolerance must be finite and in [0, 0.5)"),
    ("generate merge_tolerance 5",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, merge_tolerance=5),
     GenerateError, "merge_tolerance must be finite and in [0, 0.5)"),
    ("generate merge_tolerance nan",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, merge_tolerance=NAN),
     GenerateError, "got nan"),
    ("generate max_nodes 0",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, max_nodes=0), GenerateError,
     "max_nodes must be an integer >= 1, got 0"),
    ("generate max_nodes float",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, max_nodes=1.5), GenerateError,
     "max_nodes must be an integer >= 1, got 1.5"),
    ("generate max_nodes too low",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, max_nodes=10), GenerateError,
     "raise max_nodes"),
    ("generate flattening of another surface",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=flatten(dome(rise=3.0), (8, 8))),
     GenerateError, "of another surface"),
    ("generate resolution (0, 0)", lambda: generate(TRIMMED, [G1, G2], 1.0, resolution=(0, 0)),
     FlattenError, "resolution"),
    ("generate trimmed None", lambda: generate(None, [G1, G2], 1.0), GenerateError,
     "got NoneType"),
    ("generate guide_smoothing -1",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, guide_smoothing=-1),
     GenerateError, "guide_smoothing must be"),
    ("generate guide_smoothing typo",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening=FLAT, guide_smoothing="aut"),
     GenerateError, "'aut'"),
    # ---- relax: the paper's particle spring
    ("relax dt negative", lambda: relax(GRID, TRIMMED, method=PS, dt=-0.01), RelaxError,
     "ParticleSpringParams.dt must be finite and > 0"),
    ("relax dt 0", lambda: relax(GRID, TRIMMED, method=PS, dt=0), RelaxError, "dt"),
    ("relax dt nan", lambda: relax(GRID, TRIMMED, method=PS, dt=NAN), RelaxError, "got nan"),
    ("relax dt inf", lambda: relax(GRID, TRIMMED, method=PS, dt=INF), RelaxError, "got inf"),
    ("relax k_spring nan", lambda: relax(GRID, TRIMMED, method=PS, k_spring=NAN), RelaxError,
     "k_spring must be finite"),
    ("relax k_spring negative", lambda: relax(GRID, TRIMMED, method=PS, k_spring=-1),
     RelaxError, ">= 0"),
    ("relax k_spring str", lambda: relax(GRID, TRIMMED, method=PS, k_spring="64"), RelaxError,
     "must be a number"),
    ("relax iterations negative", lambda: relax(GRID, TRIMMED, method=PS, iterations=-1),
     RelaxError, "integer >= 0"),
    ("relax iterations float", lambda: relax(GRID, TRIMMED, method=PS, iterations=2.5),
     RelaxError, "got 2.5"),
    ("relax iterations bool", lambda: relax(GRID, TRIMMED, method=PS, iterations=True),
     RelaxError, "got True"),
    ("relax unknown override", lambda: relax(GRID, TRIMMED, method=PS, iteratons=5),
     RelaxError, "unknown relaxation parameter(s) iteratons; valid:"),
    ("relax damping negative", lambda: relax(GRID, TRIMMED, method=PS, damping=-1), RelaxError,
     "damping"),
    ("relax mass 0", lambda: relax(GRID, TRIMMED, method=PS, mass=0), RelaxError, "mass"),
    ("relax e1 0", lambda: relax(GRID, TRIMMED, method=PS, e1=0), RelaxError, ">= 1"),
    ("relax fix_corners str", lambda: relax(GRID, TRIMMED, method=PS, fix_corners="no"),
     RelaxError, "True or False"),
    ("ParticleSpringParams dt negative", lambda: ParticleSpringParams(dt=-1), RelaxError, "dt"),
    # ---- relax: the fair default, and what both share
    ("relax a spring parameter for the fair method", lambda: relax(GRID, TRIMMED, dt=0.01),
     RelaxError, "unknown fair relaxation parameter(s) dt; valid:"),
    ("relax fairness_weight negative", lambda: relax(GRID, TRIMMED, fairness_weight=-1),
     RelaxError, "FairParams.fairness_weight must be finite and >= 0"),
    ("relax fairness_weight str", lambda: relax(GRID, TRIMMED, fairness_weight="2"),
     RelaxError, "must be a number"),
    ("relax barrier_weight 0", lambda: relax(GRID, TRIMMED, barrier_weight=0), RelaxError,
     "barrier_weight must be finite and > 0"),
    ("relax iterations 0 (fair)", lambda: relax(GRID, TRIMMED, iterations=0), RelaxError,
     "FairParams.iterations must be an integer >= 1, got 0"),
    ("relax soft angle under the minimum", lambda: FairParams(soft_angle_deg=5.0), RelaxError,
     "0 < min_angle_deg < soft_angle_deg <= 90"),
    ("relax method typo", lambda: relax(GRID, TRIMMED, method="fiar"), RelaxError,
     "relaxation method 'fiar' is unknown; valid: 'fair', 'particle_spring'"),
    ("relax method and params disagree",
     lambda: relax(GRID, TRIMMED, FairParams(), method=PS), RelaxError,
     "does not match params of type FairParams"),
    ("relax params dict", lambda: relax(GRID, TRIMMED, params={"dt": .01}), RelaxError,
     "params must be one of FairParams, ParticleSpringParams, got a table"),
    ("relax grid str", lambda: relax("g", TRIMMED), RelaxError, "grid must be a gridkit Grid"),
    ("relax trimmed str", lambda: relax(GRID, "t"), RelaxError, "TrimmedSurface"),
    ("relax progress not callable", lambda: relax(GRID, TRIMMED, progress=5, iterations=2),
     RelaxError, "progress must be a callable"),
    # ---- measure
    ("measure fabrication_step -1", lambda: measure(GRID, fabrication_step=-1), GridError,
     "fabrication_step must be finite and > 0 (m)"),
    ("measure fabrication_step nan", lambda: measure(GRID, fabrication_step=NAN), GridError,
     "got nan"),
    ("measure short_fraction -1", lambda: measure(GRID, short_fraction=-1), GridError,
     ">= 0"),
    ("measure joint angle step 0", lambda: measure(GRID, joint_angle_step_deg=0), GridError,
     "joint_angle_step_deg must be finite and > 0 (deg)"),
    # ---- Grid JSON
    ("grid json garbage", lambda: Grid.from_json("not json"), GridError, "not valid JSON"),
    ("grid json empty", lambda: Grid.from_json(""), GridError, "not valid JSON"),
    ("grid json truncated", lambda: Grid.from_json(GRID.to_json()[:2000]), GridError,
     "not valid JSON"),
    ("grid json wrong format tag",
     lambda: Grid.from_json(GRID.to_json().replace("gridkit.grid/1", "gridkit.grid/2")),
     GridError, "expected 'gridkit.grid/1'"),
    ("grid json no format tag",
     lambda: Grid.from_json(json.dumps({k: v for k, v in json.loads(GRID.to_json()).items()
                                        if k != "format"})),
     GridError, "format None"),
    ("grid json list", lambda: Grid.from_json("[1, 2, 3]"), GridError, "got list"),
    ("grid json null", lambda: Grid.from_json("null"), GridError, "got NoneType"),
    ("grid json None", lambda: Grid.from_json(None), GridError, "must be text"),
    ("grid json missing key",
     lambda: Grid.from_json(json.dumps({k: v for k, v in json.loads(GRID.to_json()).items()
                                        if k != "xyz"})),
     GridError, "missing key(s) xyz"),
    ("grid json edge out of range",
     lambda: Grid.from_json(_grid_json(edges=[[0, 10**6]] + GRID.edges[1:].tolist())),
     GridError, "out of range"),
    ("grid json edge negative",
     lambda: Grid.from_json(_grid_json(edges=[[0, -1]] + GRID.edges[1:].tolist())),
     GridError, "out of range"),
    ("grid json bad node role",
     lambda: Grid.from_json(_grid_json(node_roles=["weird"] + ["interior"] * (GRID.n_nodes - 1))),
     GridError, "valid: interior, boundary, corner"),
    ("grid json xyz strings",
     lambda: Grid.from_json(_grid_json(xyz=[["a", "b", "c"]] + GRID.xyz[1:].tolist())),
     GridError, "xyz[0] must be a list of numbers"),
    ("grid json rod negative", lambda: Grid.from_json(_grid_json(rod_length=-1)), GridError,
     "rod_length must be finite and > 0"),
    ("grid json rod str", lambda: Grid.from_json(_grid_json(rod_length="x")), GridError,
     "'rod_length' must be a number"),
    ("grid json face out of range",
     lambda: Grid.from_json(_grid_json(faces=[[0, 1, 10**6]] + [list(f) for f in GRID.faces[1:]])),
     GridError, "out of range"),
    ("grid json faces not a list", lambda: Grid.from_json(_grid_json(faces=5)), GridError,
     "'faces' must be a list"),
    ("grid json float edges",
     lambda: Grid.from_json(_grid_json(edges=[[0.5, 1.5]] + GRID.edges[1:].tolist())),
     GridError, "integer node indices"),
    ("grid json NaN literal", lambda: Grid.from_json(_grid_json(rod_length=NAN)), GridError,
     "write missing values as null"),
    ("grid json self edge",
     lambda: Grid.from_json(_grid_json(edges=[[0, 0]] + GRID.edges[1:].tolist())), GridError,
     "to itself"),
    ("grid from_dict list", lambda: Grid.from_dict([1]), GridError, "got list"),
    ("grid with_positions short", lambda: GRID.with_positions(GRID.xyz[:-1], GRID.uv),
     GridError, "one row per node"),
    ("grid with_positions nan",
     lambda: GRID.with_positions(np.full_like(GRID.xyz, NAN), GRID.uv), GridError,
     "not finite"),
]


@pytest.mark.parametrize(("thunk", "error", "fragment"),
                         [p[1:] for p in API_PROBES], ids=[p[0] for p in API_PROBES])
def test_api_bad_input_raises_a_clear_gridkit_error(thunk, error, fragment):
    with pytest.raises(error) as info:
        thunk()
    assert isinstance(info.value, GridkitError)
    _check(info, fragment)


def test_a_grid_survives_its_failed_checks_untouched():
    """Failed validation leaves the values a user holds intact (read-only, same numbers)."""
    before = GRID.xyz.copy()
    with pytest.raises(GridError):
        GRID.with_positions(np.full_like(GRID.xyz, NAN), GRID.uv)
    with pytest.raises(RelaxError):
        relax(GRID, TRIMMED, method=PS, dt=-1)
    np.testing.assert_array_equal(GRID.xyz, before)
    assert not GRID.xyz.flags.writeable


# ------------------------------------------- API misuse: named errors, and no warning on the way
API_FIXED = [
    ("measure(None) is a GridError naming the grid",
     lambda: measure(None), GridError, "grid"),
    ("measure('g') is a GridError naming the grid",
     lambda: measure("g"), GridError, "grid"),
    ("measure(grid, 't') is a GridError naming TrimmedSurface",
     lambda: measure(GRID, "t"), GridError, "TrimmedSurface"),
    ("Guide.to_flat('x') is a GuideError naming Flattening",
     lambda: Guide(G1).to_flat("x"), GuideError, "Flattening"),
    ("NurbsCurve.sample(10**12) is refused before allocating",
     lambda: LINE.sample(10**12), NurbsError, "count"),
    ("NurbsCurve.divide_by_count(10**12) is refused before allocating",
     lambda: LINE.divide_by_count(10**12), NurbsError, "count"),
    ("TrimmedSurface.loop_uv(0, count=10**12) is refused before allocating",
     lambda: TRIMMED.loop_uv(0, count=10**12), TrimError, "count"),
    ("relax(iterations=10**12) is refused before the history is allocated",
     lambda: relax(GRID, TRIMMED, method=PS, iterations=10**12), RelaxError, "iterations"),
    ("relax(iterations=10**12) is refused by the fair method too",
     lambda: relax(GRID, TRIMMED, iterations=10**12), RelaxError, "iterations"),
    ("generate(flattening='x') names the type it needs (Flattening)",
     lambda: generate(TRIMMED, [G1, G2], 1.0, flattening="x"), GenerateError, "Flattening"),
    ("Grid.from_json with one xyz row short blames xyz",
     lambda: Grid.from_json(_grid_json(xyz=GRID.xyz[:-1].tolist())), GridError, "xyz"),
    ("measure(joint_angle_step_deg=0) names the keyword given",
     lambda: measure(GRID, joint_angle_step_deg=0), GridError, "joint_angle_step_deg"),
    ("NurbsCurve with complex control points is refused (real numbers only, no warning)",
     lambda: _curve(control_points=np.array([[0, 1j], [1, 1]])), ShapeError, "real"),
    ("NurbsCurve.evaluate(None) names None",
     lambda: LINE.evaluate(None), ShapeError, "None"),
    ("Guide(points, space='xyz') 100 m off the surface is refused by generate, as by a case "
     "file",
     lambda: generate(TRIMMED, [Guide([[0, 0, 100], [10, 10, 100]], space="xyz"), G2], 1.0,
                      flattening=FLAT), GuideError, "from the surface"),
    ("cases.load_case(None) is a CaseError naming the path",
     lambda: _cases().load_case(None), CaseError, "path"),
    ("cases.run_case('c', out) is a CaseError naming Case",
     lambda: _cases().run_case("c", "unused-out"), CaseError, "Case"),
]


@pytest.mark.parametrize(("thunk", "error", "fragment"), [p[1:] for p in API_FIXED],
                         ids=[p[0] for p in API_FIXED])
def test_api_misuse_is_a_named_error_without_warnings(thunk, error, fragment):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(error) as info:
            thunk()
    _check(info, fragment)


def _cases():
    from gridkit import cases
    return cases


def test_flatten_degenerate_surface_no_numpy_warning():
    flat_surface = NurbsSurface(1, 1, KS, KS, np.zeros((2, 2, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FlattenError, match="degenerate lattice"):
            flatten(flat_surface, (4, 4))


# ====================================================================== gridkit.exchange
@pytest.fixture(scope="module")
def exchange():
    pytest.importorskip("OCP")
    from gridkit import exchange as module
    return module


@pytest.fixture(scope="module")
def step_file(exchange, tmp_path_factory):
    path = tmp_path_factory.mktemp("step") / "surface.step"
    exchange.write(GRID, path, surface=TRIMMED)
    return path


def test_read_surface_bad_files(exchange, tmp_path):
    cases = {
        "nope.step": (None, "no such file"),
        "empty.step": ("", "the file is empty"),
        "empty.iges": ("", "the file is empty"),
        "junk.step": ("hello world\n" * 10, "not a STEP file"),
        "junk.igs": ("hello world\n" * 10, "not an IGES file"),
        "junk.brep": ("hello world\n" * 10, "not an Open CASCADE BREP file"),
        "x.txt": ("x", "unknown extension '.txt'; valid extensions are .3dm, .brep"),
        "noext": ("x", "unknown extension '(none)'"),
    }
    for name, (text, fragment) in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(ExchangeError) as info:
            exchange.read_surface(path)
        _check(info, fragment)
    (tmp_path / "binary.step").write_bytes(bytes(range(256)) * 8)
    with pytest.raises(ExchangeError, match="not a STEP file"):
        exchange.read_surface(tmp_path / "binary.step")
    (tmp_path / "dir.step").mkdir()
    with pytest.raises(ExchangeError, match="not a regular file"):
        exchange.read_surface(tmp_path / "dir.step")
    with pytest.raises(ExchangeError, match="cannot read"):
        exchange.read_surface(tmp_path)
    with pytest.raises(ExchangeError, match="no such file"):
        exchange.list_faces(tmp_path / "nope.step")


def test_read_surface_bad_face_and_truncated_file(exchange, step_file, tmp_path):
    for face, fragment in ((99, "has no face 99; valid indices are 0..0"),
                           (-1, "has no face -1"),
                           ("a", "face must be an int index or None, got 'a'"),
                           (0.5, "got 0.5")):
        with pytest.raises(ExchangeError) as info:
            exchange.read_surface(step_file, face=face)
        _check(info, fragment)
    text = step_file.read_text()
    (tmp_path / "cut.step").write_text(text[: len(text) // 2])
    with pytest.raises(ExchangeError, match="truncated"):
        exchange.read_surface(tmp_path / "cut.step")


def test_read_surface_path_none(exchange):
    with pytest.raises(ExchangeError, match="path"):
        exchange.read_surface(None)


def test_write_bad_arguments(exchange, tmp_path):
    probes = [
        (lambda: exchange.write(GRID, tmp_path / "g.xyz"), "unknown extension '.xyz'"),
        (lambda: exchange.write(GRID, tmp_path / "g"), "unknown extension '(none)'"),
        (lambda: exchange.write(None, tmp_path / "g.json"), "grid must be a gridkit.grid.Grid"),
        (lambda: exchange.write(GRID, tmp_path / "g.step", surface="s"),
         "surface must be a gridkit.trim.TrimmedSurface"),
        (lambda: exchange.write(GRID, tmp_path / "g.stl", surface=TRIMMED),
         "can only be written to STEP, IGES, BREP or Rhino .3dm"),
        (lambda: exchange.write(GRID, tmp_path / "nodir" / "g.json"), "does not exist"),
    ]
    for thunk, fragment in probes:
        with pytest.raises(ExchangeError) as info:
            thunk()
        _check(info, fragment)
    assert sorted(os.listdir(tmp_path)) == []  # nothing written, no temporary left behind


@pytest.mark.parametrize("ext", ["json", "csv", "stl", "obj", "dxf", "step", "iges", "brep"])
def test_write_into_an_unwritable_place(exchange, tmp_path, ext):
    """A path under a regular file cannot be written (works as root, unlike chmod)."""
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ExchangeError, match="cannot write"):
        exchange.write(GRID, tmp_path / "afile" / f"g.{ext}")
    assert sorted(os.listdir(tmp_path)) == ["afile"]


@pytest.mark.parametrize("ext", ["json", "stl", "step", "csv"])
def test_failed_write_leaves_an_existing_file_intact(exchange, tmp_path, ext):
    names = ["keep_nodes.csv", "keep_members.csv"] if ext == "csv" else [f"keep.{ext}"]
    for name in names:
        (tmp_path / name).write_text("ORIGINAL")
    with pytest.raises(ExchangeError):
        exchange.write("not a grid", tmp_path / f"keep.{ext}")
    for name in names:
        assert (tmp_path / name).read_text() == "ORIGINAL"
    assert sorted(os.listdir(tmp_path)) == sorted(names)


def test_failed_write_over_a_directory_leaves_no_temporary(exchange, tmp_path):
    (tmp_path / "g.json").mkdir()
    (tmp_path / "h_nodes.csv").mkdir()
    with pytest.raises(ExchangeError, match="cannot write"):
        exchange.write(GRID, tmp_path / "g.json")
    with pytest.raises(ExchangeError, match="cannot write"):
        exchange.write(GRID, tmp_path / "h.csv")
    assert sorted(os.listdir(tmp_path)) == ["g.json", "h_nodes.csv"]


def test_csv_pair_failure_keeps_the_nodes_file(exchange, tmp_path):
    (tmp_path / "k_nodes.csv").write_text("ORIGINAL")
    (tmp_path / "k_members.csv").mkdir()
    with pytest.raises(ExchangeError):
        exchange.write(GRID, tmp_path / "k.csv")
    assert (tmp_path / "k_nodes.csv").read_text() == "ORIGINAL"


# ====================================================================== the command line
GOOD_CASE = """\
name = "bad-input probe"
[surface]
builtin = "round_hole"
[[guides]]
polyline = [[-44.0, -8.0], [44.0, 8.0]]
[[guides]]
polyline = [[-6.0, -34.0], [6.0, 34.0]]
[grid]
rod_length = 6.0
[relax]
enabled = false
[output]
formats = ["json"]
"""


def _edit(old: str, new: str) -> str:
    assert old in GOOD_CASE
    return GOOD_CASE.replace(old, new, 1)


CLI_PROBES = [
    ("syntax error", 'name = "t\n[surface', "not valid TOML"),
    ("empty file", "", "name: missing"),
    ("rod_length string", _edit("rod_length = 6.0", 'rod_length = "six"'),
     "grid.rod_length: must be a number, got a string"),
    ("rod_length negative", _edit("rod_length = 6.0", "rod_length = -2"),
     "grid.rod_length: must be a positive length in metres, got -2"),
    ("rod_length nan", _edit("rod_length = 6.0", "rod_length = nan"),
     "grid.rod_length: must be finite"),
    ("rod_length inf", _edit("rod_length = 6.0", "rod_length = inf"),
     "grid.rod_length: must be finite"),
    ("unknown grid key", _edit("rod_length = 6.0", "rod_lenght = 6.0"),
     "grid.rod_lenght: unknown key; valid keys here: rod_length"),
    ("unknown relax key", _edit("enabled = false", "enabled = false\niteratons = 3"),
     "relax.iteratons: unknown key"),
    ("unknown top-level key", _edit('name = "bad-input probe"', 'name = "x"\nfoo = 1'),
     "foo: unknown key; valid keys here: name"),
    ("builtin typo", _edit('"round_hole"', '"round_hol"'),
     "surface.builtin: unknown built-in surface 'round_hol'; valid names:"),
    ("two surface forms",
     _edit('builtin = "round_hole"', 'builtin = "round_hole"\nfile = "x.step"'),
     "needs exactly one of"),
    ("surface file missing", _edit('builtin = "round_hole"', 'file = "nofile.step"'),
     "surface.file: no such file"),
    ("pattern typo", _edit("rod_length = 6.0", 'rod_length = 6.0\npattern = "quads"'),
     'grid.pattern: must be "quad" or "triangle"'),
    ("resolution [1, 1]", _edit("rod_length = 6.0", "rod_length = 6.0\nresolution = [1, 1]"),
     "grid.resolution: must be [N, M]"),
    ("format typo", _edit('"json"', '"jsn"'), "output.formats: unknown format 'jsn'; valid:"),
    ("guide outside domain", _edit("[-44.0, -8.0]", "[-440.0, -8.0]"),
     "guides[0].polyline: leaves the surface's uv domain"),
    ("relax dt negative",
     _edit("enabled = false", 'enabled = true\nmethod = "particle_spring"\ndt = -1'),
     "relax.dt: ParticleSpringParams.dt must be finite and > 0"),
    ("relax a spring key under the fair method", _edit("enabled = false", "enabled = true\ndt = 1"),
     "relax.dt: is a parameter of method 'particle_spring', not of 'fair'"),
    ("relax method typo", _edit("enabled = false", 'enabled = true\nmethod = "spring"'),
     "relax.method: must be one of 'fair', 'particle_spring', got 'spring'"),
    ("relax fairness_weight negative",
     _edit("enabled = false", "enabled = true\nfairness_weight = -2"),
     "relax.fairness_weight: FairParams.fairness_weight must be finite and >= 0"),
    ("relax iterations 0", _edit("enabled = false", "enabled = true\niterations = 0"),
     "relax.iterations: must be an integer >= 1"),
    ("relax iterations float", _edit("enabled = false", "enabled = true\niterations = 2.5"),
     "relax.iterations: must be an integer >= 1"),
    ("relax k_spring nan",
     _edit("enabled = false", 'enabled = true\nmethod = "particle_spring"\nk_spring = nan'),
     "relax.k_spring: must be finite"),
    ("relax enabled string", _edit("enabled = false", 'enabled = "yes"'),
     "relax.enabled: must be true or false"),
    ("rod_length boolean", _edit("rod_length = 6.0", "rod_length = true"),
     "got a boolean"),
    ("name integer", _edit('name = "bad-input probe"', "name = 5"), "name: must be a string"),
    ("three guides", _edit("[grid]", "[[guides]]\npolyline = [[0.0, 0.0], [1.0, 1.0]]\n[grid]"),
     "needs one or two [[guides]] tables, got 3"),
    ("guide one point", _edit("[[-44.0, -8.0], [44.0, 8.0]]", "[[-44.0, -8.0]]"),
     "guides[0].polyline: needs at least 2 points"),
    ("guide two forms", _edit("[[-44.0, -8.0], [44.0, 8.0]]",
                              "[[-44.0, -8.0], [44.0, 8.0]]\npoints_xyz = [[0.0, 0.0, 0.0]]"),
     "guides[0]: needs exactly one of polyline, nurbs, points_xyz"),
    ("guide far from the surface",
     _edit("polyline = [[-44.0, -8.0], [44.0, 8.0]]",
           "points_xyz = [[0.0, 0.0, 100.0], [10.0, 10.0, 100.0]]"),
     "sketched points must lie within 0.01 m"),
    ("merge_tolerance 1.0", _edit("rod_length = 6.0", "rod_length = 6.0\nmerge_tolerance = 1.0"),
     "grid.merge_tolerance: is a fraction of rod_length and must be in [0, 0.5)"),
    ("formats string", _edit('formats = ["json"]', 'formats = "json"'),
     "output.formats: must be an array of format names"),
    ("surface face without file",
     _edit('builtin = "round_hole"', 'builtin = "round_hole"\nface = 0'),
     "surface.face: only valid together with surface.file"),
    ("figure-eight outer loop",
     _edit('builtin = "round_hole"', 'builtin = "round_hole"\n[boundary]\nholes = []\nouter = '
           '{ polyline = [[-40.0, -30.0], [40.0, 30.0], [40.0, -30.0], [-40.0, 30.0]] }'),
     "outer loop is self-intersecting"),
    ("overlapping holes",
     _edit('builtin = "round_hole"', 'builtin = "round_hole"\n[boundary]\nholes = ['
           '{ circle = { center = [20.0, 0.0], radius = 5.0 } }, '
           '{ circle = { center = [22.0, 0.0], radius = 5.0 } }]'),
     "boundary.holes[1]: overlaps boundary.holes[0]"),
    ("circle radius 0",
     _edit('builtin = "round_hole"', 'builtin = "round_hole"\n[boundary]\nholes = ['
           '{ circle = { center = [20.0, 0.0], radius = 0.0 } }]'),
     "boundary.holes[0].circle.radius: must be > 0"),
]

CLI_PROBES += [
    ("merge_tolerance 0.7 (outside [0, 0.5)) is refused against grid.merge_tolerance",
     _edit("rod_length = 6.0", "rod_length = 6.0\nmerge_tolerance = 0.7"),
     "grid.merge_tolerance"),
    ("an absurdly small rod_length is refused against grid.rod_length (no advice to raise "
     "max_nodes, which a case file cannot set)",
     _edit("rod_length = 6.0", "rod_length = 1e-6"), "grid.rod_length"),
    ("relax.iterations = 10**12 is refused by the case validator (exit 2)",
     _edit("enabled = false", "enabled = true\niterations = 1000000000000"), "relax.iterations"),
    ("a figure-eight outer loop with the built-in's hole kept is reported against the outer "
     "loop (self-intersecting), not the hole",
     _edit('builtin = "round_hole"', 'builtin = "round_hole"\n[boundary]\nouter = '
           '{ polyline = [[-40.0, -30.0], [40.0, 30.0], [40.0, -30.0], [-40.0, 30.0]] }'),
     "outer loop is self-intersecting"),
    ("'guides = 5' (wrong type) is reported as a wrong type, got an integer",
     _edit("[[guides]]\npolyline = [[-44.0, -8.0], [44.0, 8.0]]\n[[guides]]\n"
           "polyline = [[-6.0, -34.0], [6.0, 34.0]]\n", "guides = 5\n"), "got"),
]


def _run_cli(argv, capsys):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _assert_one_line_error(code, err, fragment):
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("gridkit: error: ")
    assert "Traceback" not in err
    assert fragment in lines[0], lines[0]


@pytest.mark.parametrize(("text", "fragment"), [p[1:] for p in CLI_PROBES],
                         ids=[p[0] for p in CLI_PROBES])
def test_cli_bad_case_exits_2_with_one_line(text, fragment, tmp_path, capsys):
    case = tmp_path / "case.toml"
    case.write_text(text)
    out = tmp_path / "out"
    code, _, err = _run_cli(["run", str(case), "--out", str(out)], capsys)
    _assert_one_line_error(code, err, fragment)
    assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ["case.toml"]  # no temporary directory left


def test_cli_bad_paths(tmp_path, capsys):
    (tmp_path / "case.toml").write_text(GOOD_CASE)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00bin")
    (tmp_path / "grid.json").write_text(GOOD_CASE)  # a case file named like an output
    probes = [
        (["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")],
         "cannot read the case file (No such file or directory)"),
        (["run", str(tmp_path), "--out", str(tmp_path / "o")],
         "cannot read the case file (Is a directory)"),
        (["run", str(tmp_path / "bin.toml"), "--out", str(tmp_path / "o")],
         "not a UTF-8 text file"),
        (["run", str(tmp_path / "case.toml"), "--out", str(tmp_path / "afile")],
         "--out must be a directory, and this is a file"),
        (["run", str(tmp_path / "case.toml"), "--out", str(tmp_path / "afile" / "sub")],
         "cannot create the output directory"),
        (["run", str(tmp_path / "grid.json"), "--out", str(tmp_path)],
         "the outputs would overwrite the case file"),
    ]
    for argv, fragment in probes:
        code, _, err = _run_cli(argv, capsys)
        _assert_one_line_error(code, err, fragment)
    assert (tmp_path / "grid.json").read_text() == GOOD_CASE
    assert (tmp_path / "afile").read_text() == "x"
    assert sorted(os.listdir(tmp_path)) == ["afile", "bin.toml", "case.toml", "grid.json"]


def test_cli_out_dir_equal_to_the_case_folder_keeps_the_case_file(tmp_path, capsys):
    case = tmp_path / "case.toml"
    case.write_text(GOOD_CASE)
    code, _, err = _run_cli(["run", str(case), "--out", str(tmp_path), "--quiet"], capsys)
    assert code == 0, err
    assert case.read_text() == GOOD_CASE
    assert Grid.from_json((tmp_path / "grid.json").read_text()).n_nodes > 50


def test_cli_failed_run_leaves_previous_outputs_intact(tmp_path, capsys):
    case = tmp_path / "case.toml"
    case.write_text(_edit('"json"', '"json", "stl"'))
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.json").write_text("PREVIOUS")
    (out / "grid.stl").mkdir()  # the last output cannot replace a directory
    code, _, err = _run_cli(["run", str(case), "--out", str(out), "--quiet"], capsys)
    assert code != 0
    assert len(err.splitlines()) == 1
    assert (out / "grid.json").read_text() == "PREVIOUS"


def test_cli_usage_error_is_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["run"])
    assert info.value.code == 2
    assert len(capsys.readouterr().err.splitlines()) == 1


def test_the_installed_command_reports_bad_input_in_one_line(tmp_path):
    """The real executable: exit 2, one stderr line, no traceback."""
    bad = tmp_path / "bad.toml"
    bad.write_text(_edit("rod_length = 6.0", "rod_length = -2"))
    for case in (bad, tmp_path / "missing.toml"):
        proc = subprocess.run([str(GRIDKIT), "run", str(case), "--out", str(tmp_path / "o")],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.splitlines()) == 1, proc.stderr
        assert "Traceback" not in proc.stderr
        assert proc.stderr.startswith("gridkit: error: ")
    assert not (tmp_path / "o").exists()
