"""Case files: schema, strict validation, built-in surfaces (gridkit.cases)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import tomllib

from gridkit import cases
from gridkit.cases import Case, builtin_names, builtin_surface, case_from_dict, load_case
from gridkit.errors import CaseError

ROOT = Path(__file__).resolve().parent.parent
CASE_FILES = sorted(p for p in (ROOT / "case_studies").rglob("*.toml")
                    if not p.name.endswith(".sweep.toml"))

# a 20 m x 10 m bilinear-ish patch: degree 1 x 1 with a raised middle row (3 x 2 points)
EXPLICIT = """
name = "explicit patch"

[surface]
degree_u = 2
degree_v = 1
knots_u = [0, 0, 0, 20, 20, 20]
knots_v = [0, 0, 10, 10]
control_points = [[[0, 0, 0], [0, 10, 0]], [[10, 0, 3], [10, 10, 3]], [[20, 0, 0], [20, 10, 0]]]

[boundary]
outer = { polyline = [[1, 1], [19, 1], [19, 9], [1, 9]] }

[[boundary.holes]]
circle = { center = [6, 5], radius = 1.5 }

[[boundary.holes]]
[boundary.holes.nurbs]
degree = 1
knots = [0, 0, 1, 2, 3, 4, 4]
control_points = [[13, 4], [15, 4], [15, 6], [13, 6], [13, 4]]

[[guides]]
polyline = [[0, 0], [20, 10]]

[[guides]]
nurbs = { degree = 2, knots = [0, 0, 0, 1, 1, 1], control_points = [[20, 0], [10, 6], [0, 10]] }

[grid]
rod_length = 1.0
pattern = "triangle"

[relax]
enabled = false
method = "particle_spring"
iterations = 50
k_spring = 10

[output]
formats = ["json", "csv"]
"""


def _write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _data() -> dict:
    return tomllib.loads(EXPLICIT)


def _error(data: dict, path: str = "my.toml") -> str:
    with pytest.raises(CaseError) as info:
        case_from_dict(data, path)
    message = str(info.value)
    assert message.startswith("my.toml: "), message
    assert "\n" not in message
    return message


# --------------------------------------------------------------------------------------
# valid cases
# --------------------------------------------------------------------------------------
def test_explicit_case_loads_with_every_loop_kind(tmp_path):
    case = load_case(_write(tmp_path, EXPLICIT))
    assert isinstance(case, Case)
    assert case.name == "explicit patch"
    assert case.path == (tmp_path / "case.toml").resolve()
    assert case.rod_length == 1.0 and case.pattern == "triangle"
    assert case.relax_enabled is False
    assert case.relax_params.iterations == 50 and case.relax_params.k_spring == 10.0
    assert case.output_formats == ("json", "csv")
    assert len(case.guides) == 2
    t = case.trimmed
    assert len(t.holes) == 2
    assert t.surface.domain == ((0.0, 20.0), (0.0, 10.0))
    # outer square 18 x 8 minus a circle r = 1.5 and a 2 x 2 square
    assert t.polygon().area == pytest.approx(144 - np.pi * 1.5**2 - 4, rel=1e-3)
    inside = t.contains(np.array([[3.0, 3.0], [6.0, 5.0], [14.0, 5.0], [0.5, 5.0]]))
    assert inside.tolist() == [True, False, False, False]


def test_defaults_when_optional_tables_are_absent():
    data = _data()
    for key in ("relax", "output", "boundary"):
        del data[key]
    data["grid"] = {"rod_length": 2}
    case = case_from_dict(data)
    assert case.pattern == "quad"
    assert case.relax_enabled is True
    assert case.output_formats == ("json", "csv", "html")
    assert case.path is None
    assert case.trimmed.holes == ()
    assert case.trimmed.polygon().area == pytest.approx(200.0)


def test_points_xyz_guide_is_accepted_near_the_surface():
    data = _data()
    surface = case_from_dict(data).trimmed.surface
    uv = np.column_stack([np.linspace(2, 18, 6), np.full(6, 5.0)])
    data["guides"][1] = {"points_xyz": surface.evaluate(uv).tolist()}
    case = case_from_dict(data)
    assert case.guides[1].space == "xyz"


def test_builtin_case_needs_no_boundary():
    data = {"name": "bm", "surface": {"builtin": "british_museum"},
            "guides": [{"polyline": [[-36.625, -51.125], [36.625, 46.025]]}],
            "grid": {"rod_length": 2.0}}
    case = case_from_dict(data)
    assert case.trimmed is builtin_surface("british_museum")


def test_boundary_overrides_builtin_holes():
    data = {"name": "no hole", "surface": {"builtin": "relaxation_example"},
            "boundary": {"holes": [{"circle": {"center": [0.0, 0.0], "radius": 3.0}}]},
            "guides": [{"polyline": [[-20, -15], [20, 15]]}], "grid": {"rod_length": 2.0}}
    case = case_from_dict(data)
    assert len(case.trimmed.holes) == 1
    assert case.trimmed.polygon().area == pytest.approx(1200 - np.pi * 9, rel=1e-3)


def test_surface_file_resolves_relative_to_the_case_file(tmp_path, monkeypatch):
    from gridkit import exchange

    (tmp_path / "cad").mkdir()
    (tmp_path / "cad" / "roof.step").write_text("ISO-10303-21;")
    seen = {}

    def fake_read_surface(path, face=None):
        seen["path"], seen["face"] = Path(path), face
        return builtin_surface("relaxation_example")

    monkeypatch.setattr(exchange, "read_surface", fake_read_surface)
    text = """
name = "from CAD"
[surface]
file = "cad/roof.step"
face = 2
[[guides]]
polyline = [[-20, -15], [20, 15]]
[grid]
rod_length = 2.0
"""
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)
    case = load_case(_write(tmp_path, text))
    assert seen["path"] == (tmp_path / "cad" / "roof.step").resolve()
    assert seen["face"] == 2
    assert case.trimmed is builtin_surface("relaxation_example")


@pytest.mark.parametrize("path", CASE_FILES, ids=[p.stem for p in CASE_FILES])
def test_every_case_study_file_validates(path):
    case = load_case(path)
    assert case.rod_length > 0
    assert case.pattern in ("quad", "triangle")
    assert case.relax_enabled
    assert (path.parent / "README.md").is_file()


def test_case_studies_cover_the_paper():
    names = {p.relative_to(ROOT / "case_studies").as_posix() for p in CASE_FILES}
    for n in (1, 2, 3):
        for pattern in ("quad", "triangle"):
            assert f"british_museum/case{n}_{pattern}.toml" in names
    assert {"stadium/stadium.toml", "round_hole/round_hole_quad.toml",
            "round_hole/round_hole_triangle.toml", "crescent/crescent.toml",
            "relaxation_example/relaxation_example.toml"} <= names
    for path in CASE_FILES:
        if path.parent.name == "british_museum":
            assert load_case(path).rod_length == 2.0


def test_demo_case_matches_its_file():
    from gridkit.cli import DEMO_CASE, DEMO_FILE

    with open(ROOT / "case_studies" / DEMO_FILE, "rb") as f:
        assert tomllib.load(f) == DEMO_CASE


# --------------------------------------------------------------------------------------
# built-in surfaces
# --------------------------------------------------------------------------------------
def test_builtin_names():
    assert builtin_names() == ("british_museum", "crescent", "stadium", "round_hole",
                               "relaxation_example")
    with pytest.raises(CaseError, match="valid names: british_museum"):
        builtin_surface("louvre")


@pytest.mark.parametrize("name", ["crescent", "stadium", "round_hole", "relaxation_example"])
def test_own_builtins_use_plan_coordinates(name):
    t = builtin_surface(name)
    (u0, u1), (v0, v1) = t.surface.domain
    rng = np.random.default_rng(3)
    uv = np.column_stack([rng.uniform(u0, u1, 500), rng.uniform(v0, v1, 500)])
    np.testing.assert_allclose(t.surface.evaluate(uv)[:, :2], uv, atol=1e-9)
    assert t.area() > t.polygon().area > 0  # a curved roof has more area than its plan


def test_crescent_has_holes_and_a_non_convex_outline():
    t = builtin_surface("crescent")
    assert len(t.holes) >= 2
    outer = t.polygon().exterior
    import shapely

    hull = shapely.Polygon(outer).convex_hull
    assert hull.area > 1.5 * shapely.Polygon(outer).area  # a crescent, not a blob


def test_stadium_outline_and_voids():
    import shapely

    t = builtin_surface("stadium")
    assert len(t.holes) >= 3
    outline = shapely.Polygon(t.loop_uv(0))
    assert outline.convex_hull.area - outline.area > 300.0  # non-convex
    holes = [shapely.Polygon(t.loop_uv(i + 1)) for i in range(len(t.holes))]
    assert min(h.exterior.distance(outline.exterior) for h in holes) < 6.0  # one near the edge
    areas = sorted(round(h.area) for h in holes)
    assert len(set(areas)) == len(areas)  # different shapes and sizes
    # a 20,000-seat stadium: roof of the order of 20,000 m^2, over 200 m long
    assert 15_000 < t.polygon().area < 30_000
    minx, miny, maxx, maxy = outline.bounds
    assert 200 < maxx - minx < 300 and 140 < maxy - miny < 250


def test_round_hole_has_one_round_hole():
    t = builtin_surface("round_hole")
    assert len(t.holes) == 1
    ring = t.loop_uv(1)
    r = np.hypot(ring[:, 0] - 9.0, ring[:, 1] - 4.0)
    np.testing.assert_allclose(r, 8.0, atol=1e-9)


def test_closed_bspline_is_closed_and_smooth():
    pts = cases.builtins._ellipse_points((0.0, 0.0), 4.0, 2.0, 12)
    curve = cases.builtins._closed_bspline(pts)
    t0, t1 = curve.domain
    ends = curve.evaluate(np.array([t0, t1]))
    np.testing.assert_allclose(ends[0], ends[1], atol=1e-12)
    d = curve.derivatives(np.array([t0, t1, 0.999999 * t1, 1.0000001]), order=2)
    np.testing.assert_allclose(d[0, 1], d[1, 1], atol=1e-9)  # tangent continuous at the seam
    np.testing.assert_allclose(d[0, 2], d[1, 2], atol=1e-9)  # curvature continuous at the seam


# --------------------------------------------------------------------------------------
# bad case files: each names the file, the key and what would be valid
# --------------------------------------------------------------------------------------
def test_missing_keys():
    for key, expect in (("name", "name: missing"), ("surface", "surface: missing"),
                        ("guides", "guides: missing"), ("grid", "grid: missing")):
        data = _data()
        del data[key]
        assert expect in _error(data)
    data = _data()
    del data["grid"]["rod_length"]
    assert "grid.rod_length: missing" in _error(data)
    data = _data()
    del data["surface"]["knots_v"]
    assert "surface.knots_v: missing" in _error(data)


def test_unknown_keys():
    data = _data()
    data["colour"] = "red"
    msg = _error(data)
    assert "colour: unknown key" in msg and "valid keys here" in msg
    data = _data()
    data["relax"]["iteratons"] = 10
    msg = _error(data)
    assert "relax.iteratons: unknown key" in msg and "iterations" in msg
    data = _data()
    data["guides"][0]["spline"] = [[0, 0], [1, 1]]
    assert "guides[0].spline: unknown key" in _error(data)


@pytest.mark.parametrize(("mutate", "expect"), [
    (lambda d: d["grid"].__setitem__("rod_length", "2.0"), "grid.rod_length: must be a number"),
    (lambda d: d["grid"].__setitem__("rod_length", True), "grid.rod_length: must be a number"),
    (lambda d: d["grid"].__setitem__("pattern", "hex"), "grid.pattern: must be \"quad\" or"),
    (lambda d: d.__setitem__("name", 3), "name: must be a string"),
    (lambda d: d["relax"].__setitem__("enabled", "yes"), "relax.enabled: must be true or false"),
    (lambda d: d["relax"].__setitem__("iterations", 2.5), "relax.iterations: must be an integer"),
    (lambda d: d["surface"].__setitem__("degree_u", "2"), "surface.degree_u: must be an integer"),
    (lambda d: d["surface"].__setitem__("control_points", [[1, 2, 3]]),
     "surface.control_points: must be nu rows of nv [x, y, z] points"),
    (lambda d: d["guides"][0].__setitem__("polyline", [[0, 0, 0], [1, 1, 1]]),
     "guides[0].polyline: must be an array of [u, v] points"),
    (lambda d: d.__setitem__("guides", {"polyline": [[0, 0], [1, 1]]}),
     "guides: must be an array of tables"),
    (lambda d: d["output"].__setitem__("formats", ["json", "pdf"]),
     "output.formats: unknown format 'pdf'; valid: json, csv, html"),
    (lambda d: d["boundary"].__setitem__("holes", {"circle": {}}),
     "boundary.holes: must be an array"),
    (lambda d: d["grid"].__setitem__("resolution", [10]), "grid.resolution: must be [N, M]"),
])
def test_wrong_types(mutate, expect):
    data = _data()
    mutate(data)
    assert expect in _error(data)


def test_negative_and_zero_rod_length():
    for value in (-2.0, 0):
        data = _data()
        data["grid"]["rod_length"] = value
        msg = _error(data)
        assert "grid.rod_length: must be a positive length in metres" in msg


def test_hole_outside_the_outline():
    data = _data()
    data["boundary"]["holes"].append({"circle": {"center": [18.5, 5.0], "radius": 1.0}})
    msg = _error(data)
    assert "boundary.holes[2]: is not inside the outer loop" in msg


def test_overlapping_holes():
    data = _data()
    data["boundary"]["holes"].append({"circle": {"center": [7.0, 5.0], "radius": 1.0}})
    assert "boundary.holes[2]: overlaps boundary.holes[0]" in _error(data)


def test_loop_outside_the_domain():
    data = _data()
    data["boundary"]["outer"] = {"polyline": [[1, 1], [25, 1], [19, 9]]}
    assert "boundary.outer: leaves the surface's uv domain [0, 20] x [0, 10]" in _error(data)


def test_guide_outside_the_domain():
    data = _data()
    data["guides"][0]["polyline"] = [[0, 0], [30, 10]]
    msg = _error(data)
    assert "guides[0].polyline: leaves the surface's uv domain" in msg
    assert "u = 30" in msg
    data = _data()
    data["guides"][1]["nurbs"]["control_points"][1] = [10, 30]
    assert "guides[1].nurbs: leaves the surface's uv domain" in _error(data)


def test_xyz_guide_off_the_surface():
    data = _data()
    data["guides"][0] = {"points_xyz": [[2, 5, 10], [18, 5, 10]]}
    assert "guides[0].points_xyz: point 0 is" in _error(data)


def test_guide_count():
    data = _data()
    data["guides"] = data["guides"] * 2
    assert "guides: needs one or two [[guides]] tables, got 4" in _error(data)
    data["guides"] = []
    assert "guides: needs one or two" in _error(data)


def test_surface_forms_are_exclusive():
    data = _data()
    data["surface"]["builtin"] = "british_museum"
    msg = _error(data)
    assert "surface: needs exactly one of builtin" in msg
    assert "found builtin and explicit NURBS" in msg
    data = {"name": "x", "surface": {"builtin": "british_museum", "file": "roof.step"},
            "guides": [{"polyline": [[0, 0], [1, 1]]}], "grid": {"rod_length": 1.0}}
    assert "found builtin and file" in _error(data)
    data["surface"] = {}
    assert "found none of them" in _error(data)
    data["surface"] = {"builtin": "louvre"}
    assert "surface.builtin: unknown built-in surface 'louvre'; valid names" in _error(data)
    data["surface"] = {"builtin": "crescent", "face": 1}
    assert "surface.face: only valid together with surface.file" in _error(data)


def test_surface_file_problems(tmp_path):
    data = {"name": "x", "surface": {"file": "roof.pdf"},
            "guides": [{"polyline": [[0, 0], [1, 1]]}], "grid": {"rod_length": 1.0}}
    assert ("surface.file: 'roof.pdf' is not a STEP, IGES, BREP or Rhino .3dm file; valid "
            "suffixes: .step, .stp, .iges, .igs, .brep, .3dm") in _error(data)
    data["surface"] = {"file": str(tmp_path / "missing.step")}
    assert "surface.file: no such file" in _error(data)


def test_invalid_nurbs_is_reported_against_surface():
    data = _data()
    data["surface"]["knots_u"] = [0, 0, 1, 2, 2, 2]  # not clamped for degree 2
    msg = _error(data)
    assert msg.startswith("my.toml: surface: ")


def test_relax_parameter_out_of_range_names_the_key():
    data = _data()
    data["relax"]["dt"] = -0.01
    assert "relax.dt:" in _error(data)


def test_relax_rest_length_modes_are_read_and_checked():
    from gridkit.cases import case_from_dict

    data = _data()
    data["relax"]["diagonal_rest"] = "initial"
    data["relax"]["cut_rest"] = "initial"
    case = case_from_dict(data, path="my.toml")
    assert (case.relax_params.diagonal_rest, case.relax_params.cut_rest) == ("initial", "initial")
    data["relax"]["pull_cap"] = False
    assert case_from_dict(data, path="my.toml").relax_params.pull_cap is False
    data["relax"]["pull_cap"] = "no"
    assert "relax.pull_cap" in _error(data)
    data["relax"]["pull_cap"] = True
    data["relax"]["cut_rest"] = "free"
    assert ("relax.cut_rest: ParticleSpringParams.cut_rest 'free' is unknown; valid: 'rod', "
            "'initial'") in _error(data)


def test_relax_defaults_to_the_fair_method_and_reads_its_weights():
    from gridkit.cases import case_from_dict
    from gridkit.relaxation import FairParams

    data = _data()
    data["relax"] = {"enabled": True, "fairness_weight": 4.0, "iterations": 80}
    params = case_from_dict(data, path="my.toml").relax_params
    assert params == FairParams(fairness_weight=4.0, iterations=80)
    data["relax"] = {"enabled": True}
    assert case_from_dict(data, path="my.toml").relax_params == FairParams()
    data["relax"] = {"enabled": True, "k_spring": 5.0}
    assert ("relax.k_spring: is a parameter of method 'particle_spring', not of 'fair' (set "
            "relax.method = 'particle_spring' to use it)") in _error(data)
    data["relax"] = {"enabled": True, "method": "particle_spring", "fairness_weight": 1.0}
    assert "relax.fairness_weight: is a parameter of method 'fair'" in _error(data)
    data["relax"] = {"enabled": True, "method": 3}
    assert "relax.method: must be a string" in _error(data)


def test_unreadable_files(tmp_path):
    with pytest.raises(CaseError, match=r"missing\.toml: cannot read the case file"):
        load_case(tmp_path / "missing.toml")
    bad = _write(tmp_path, "name = \"x\"\n[grid\nrod_length = 2\n", "broken.toml")
    with pytest.raises(CaseError, match=r"broken\.toml: not valid TOML"):
        load_case(bad)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(CaseError, match="not a UTF-8 text file"):
        load_case(binary)
    with pytest.raises(CaseError, match="cannot read"):
        load_case(tmp_path)  # a directory


def test_case_from_dict_does_not_modify_its_input():
    data = _data()
    before = copy.deepcopy(data)
    case_from_dict(data)
    assert data == before


# --------------------------------------------------------------------------------------
# guide smoothing: done by generate, reported by run_case
# --------------------------------------------------------------------------------------
ROOT_CASES = Path(__file__).resolve().parents[1] / "case_studies"


def _relaxation_case(smoothing=None) -> Case:
    path = ROOT_CASES / "relaxation_example" / "relaxation_example.toml"
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    data["relax"]["enabled"] = False
    data["output"]["formats"] = ["json", "csv"]
    if smoothing is not None:
        data["grid"]["guide_smoothing"] = smoothing
    return case_from_dict(data)


def test_run_case_reports_the_smoothing_generate_did(tmp_path):
    import json
    import warnings

    from gridkit.flattening import flatten
    from gridkit.generation import generate
    from gridkit.guides import GuideSmoothingWarning

    case = _relaxation_case()
    assert case.guide_smoothing == "auto"
    with warnings.catch_warnings():
        warnings.simplefilter("error", GuideSmoothingWarning)   # reported, not warned
        result = cases.run_case(case, tmp_path / "out")
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    fl = flatten(case.trimmed, resolution=case.resolution)
    with pytest.warns(GuideSmoothingWarning, match="guide 1"):
        grid = generate(case.trimmed, list(case.guides), case.rod_length,
                        flattening=fl)
        report = grid.report
    assert result["grid"] == grid
    info = report.guide_smoothing
    assert set(info) == {"knot_spacing_m", "max_deviation_m"}
    assert result["guide_smoothing"] == info
    np.testing.assert_allclose(metrics["guide_smoothing"]["knot_spacing_m"],
                               info["knot_spacing_m"])
    np.testing.assert_allclose(metrics["guide_smoothing"]["max_deviation_m"],
                               info["max_deviation_m"])
    assert all(0.0 < d < 0.3 for d in info["max_deviation_m"])


def test_run_case_guide_smoothing_key(tmp_path):
    import json

    from gridkit.errors import GuideError

    with pytest.raises(GuideError, match="folds on itself"):
        cases.run_case(_relaxation_case(0), tmp_path / "off")
    assert not (tmp_path / "off").exists()
    with pytest.raises(GuideError, match="folds on itself"):     # knots too close to help
        cases.run_case(_relaxation_case(5.0), tmp_path / "fine")
    result = cases.run_case(_relaxation_case(20.0), tmp_path / "fixed")
    metrics = json.loads((tmp_path / "fixed" / "metrics.json").read_text())
    spacing = metrics["guide_smoothing"]["knot_spacing_m"]
    # guides of about 41.8 m and 37.9 m: 3 and 2 spans of at most 20 m
    assert len(spacing) == 2 and all(12.0 < h <= 20.0 for h in spacing)
    assert result["guide_smoothing"]["knot_spacing_m"] == spacing
    unsmoothed = cases.case_from_dict({
        "name": "plain", "surface": {"builtin": "round_hole"},
        "guides": [{"polyline": [[-30.0, -20.0], [30.0, 20.0]]},
                   {"polyline": [[-30.0, 20.0], [30.0, -20.0]]}],
        "grid": {"rod_length": 3.0}, "relax": {"enabled": False},
        "output": {"formats": ["json"]}})
    result = cases.run_case(unsmoothed, tmp_path / "plain")
    assert result["guide_smoothing"] is None
    assert json.loads((tmp_path / "plain" / "metrics.json").read_text())["guide_smoothing"] \
        is None


# --------------------------------------------------------------------------------------
# bad input: all-or-nothing outputs, later-stage errors in the case file's words
# --------------------------------------------------------------------------------------
def _quick_case(**grid) -> Case:
    return case_from_dict({
        "name": "quick", "surface": {"builtin": "round_hole"},
        "guides": [{"polyline": [[-30.0, -20.0], [30.0, 20.0]]},
                   {"polyline": [[-30.0, 20.0], [30.0, -20.0]]}],
        "grid": {"rod_length": 6.0, **grid}, "relax": {"enabled": False},
        "output": {"formats": ["json", "csv"]}}, "quick.toml")


def test_run_case_directory_in_the_way_changes_nothing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.json").write_text("PREVIOUS")
    (out / "nodes.csv").mkdir()
    with pytest.raises(CaseError) as info:
        cases.run_case(_quick_case(), out)
    message = str(info.value)
    assert "nodes.csv: is a directory" in message and "\n" not in message
    assert (out / "grid.json").read_text() == "PREVIOUS"
    assert sorted(p.name for p in out.iterdir()) == ["grid.json", "nodes.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary left


def test_run_case_failed_move_puts_every_original_back(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.json").write_text("PREVIOUS JSON")
    (out / "members.csv").write_text("PREVIOUS MEMBERS")
    (out / "keep.txt").write_text("mine")
    real_replace = cases.runner.os.replace
    moves = []

    def failing_replace(src, dst):
        if ".tmp-" in str(src) and ".previous" not in str(src) and Path(dst).parent == out:
            moves.append(Path(dst).name)
            if len(moves) == 4:  # grid.json, members.csv, metrics.json (new) moved; then fail
                raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(cases.runner.os, "replace", failing_replace)
    with pytest.raises(CaseError, match="cannot move the outputs .*No space left on device"):
        cases.run_case(_quick_case(), out)
    assert moves == ["grid.json", "members.csv", "metrics.json", "nodes.csv"]
    assert sorted(p.name for p in out.iterdir()) == ["grid.json", "keep.txt", "members.csv"]
    assert (out / "grid.json").read_text() == "PREVIOUS JSON"
    assert (out / "members.csv").read_text() == "PREVIOUS MEMBERS"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    monkeypatch.setattr(cases.runner.os, "replace", real_replace)
    result = cases.run_case(_quick_case(), out)  # and a good run replaces them all
    assert sorted(result["paths"]) == ["grid.json", "members.csv", "metrics.json", "nodes.csv"]
    assert (out / "grid.json").read_text().startswith("{")
    assert (out / "keep.txt").read_text() == "mine"


def test_run_case_removes_stale_gridkit_outputs_and_keeps_the_users_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    stale = {"grid_unrelaxed.json": "OLD UNRELAXED", "grid.stl": "OLD STL",
             "grid.html": "OLD HTML", "grid.step": "OLD STEP"}
    mine = {"notes.txt": "mine", "grid.json.bak": "my backup", "grid_nodes.csv": "my nodes",
            "grid.STL": "my upper-case name"}
    for name, text in {**stale, **mine}.items():
        (out / name).write_text(text)
    (out / "grid.obj").mkdir()  # a directory of an output name is not a gridkit output
    (out / "grid.obj" / "inside.txt").write_text("kept")
    result = cases.run_case(_quick_case(), out)
    written = ["grid.json", "members.csv", "metrics.json", "nodes.csv"]
    assert sorted(result["paths"]) == written
    names = {p.name for p in out.iterdir()}
    if "grid.STL" not in names:  # a case-insensitive file system: one file for both names
        mine.pop("grid.STL")
    assert names == {*written, *mine, "grid.obj"}
    for name, text in mine.items():
        assert (out / name).read_text() == text
    assert (out / "grid.obj" / "inside.txt").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_run_case_failed_move_keeps_the_stale_outputs_too(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.json").write_text("PREVIOUS JSON")
    (out / "grid_unrelaxed.json").write_text("PREVIOUS UNRELAXED")
    (out / "grid.dxf").write_text("PREVIOUS DXF")
    real_replace = cases.runner.os.replace

    def failing_replace(src, dst):
        # the second stale file fails to move aside: everything must be put back
        if Path(src) == out / "grid_unrelaxed.json":
            raise OSError(13, "Permission denied")
        return real_replace(src, dst)

    monkeypatch.setattr(cases.runner.os, "replace", failing_replace)
    with pytest.raises(CaseError, match="cannot move the outputs .*Permission denied"):
        cases.run_case(_quick_case(), out)
    assert sorted(p.name for p in out.iterdir()) == ["grid.dxf", "grid.json",
                                                     "grid_unrelaxed.json"]
    assert (out / "grid.json").read_text() == "PREVIOUS JSON"
    assert (out / "grid.dxf").read_text() == "PREVIOUS DXF"
    assert (out / "grid_unrelaxed.json").read_text() == "PREVIOUS UNRELAXED"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_run_case_never_removes_its_own_surface_file_as_stale(tmp_path):
    from gridkit import exchange

    out = tmp_path / "out"
    out.mkdir()
    quick = _quick_case()
    grid = cases.run_case(quick, tmp_path / "first")["grid"]
    exchange.write(grid, out / "grid.brep", surface=quick.trimmed)
    data = {"name": "from_file", "surface": {"file": str(out / "grid.brep")},
            "guides": [{"polyline": [[-30.0, -20.0], [30.0, 20.0]]}],
            "grid": {"rod_length": 6.0}, "relax": {"enabled": False},
            "output": {"formats": ["json"]}}
    case = case_from_dict(data, tmp_path / "c.toml")
    before = (out / "grid.brep").read_bytes()
    cases.run_case(case, out)
    assert (out / "grid.brep").read_bytes() == before
    assert (out / "grid.json").is_file()


def test_run_case_api_errors_do_not_speak_cli(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(CaseError) as info:
        cases.run_case(_quick_case(), tmp_path / "afile")
    assert "--out" not in str(info.value) and "output directory is a file" in str(info.value)
    with pytest.raises(CaseError, match="out_dir must be a path"):
        cases.run_case(_quick_case(), None)
    with pytest.raises(CaseError, match="case must be a gridkit.cases.Case"):
        cases.run_case({"name": "x"}, tmp_path / "o")
    with pytest.raises(CaseError, match="path must be the path"):
        load_case(None)
    with pytest.raises(CaseError, match="path must be None or the path"):
        case_from_dict(_data(), 5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_later_stage_errors_name_the_file_and_the_key(tmp_path):
    from gridkit.errors import FlattenError, GenerateError, GuideError

    with pytest.raises(GenerateError) as info:
        cases.run_case(_quick_case(rod_length=1e-6), tmp_path / "o")
    message = str(info.value)
    assert message.startswith("quick.toml: grid.rod_length: "), message
    assert "max_nodes" not in message and "use a rod length of at least" in message
    with pytest.raises(FlattenError, match=r"^quick\.toml: grid\.resolution: "):
        cases.run_case(_quick_case(resolution=[100000, 100000]), tmp_path / "o")
    parallel = case_from_dict({
        "name": "parallel", "surface": {"builtin": "round_hole"},
        "guides": [{"polyline": [[-30.0, -20.0], [30.0, 20.0]]},
                   {"polyline": [[-30.0, -20.1], [30.0, 20.2]]}],
        "grid": {"rod_length": 6.0}, "relax": {"enabled": False}}, "p.toml")
    with pytest.raises(GuideError, match=r"^p\.toml: guides: the two guides are nearly parallel"):
        cases.run_case(parallel, tmp_path / "o")
    data = {"name": "o", "surface": {"builtin": "round_hole"},
            "guides": [{"polyline": [[-30.0, -20.0], [30.0, 20.0]]},
                       {"polyline": [[40.0, -35.0], [45.0, -35.0]]}],
            "grid": {"rod_length": 6.0}, "relax": {"enabled": False}}
    with pytest.raises(GuideError, match=r"^o\.toml: guides\[1\]: lies entirely outside"):
        cases.run_case(case_from_dict(data, "o.toml"), tmp_path / "o")
    flat = {"name": "flat", "surface": {"degree_u": 1, "degree_v": 1, "knots_u": [0, 0, 1, 1],
                                        "knots_v": [0, 0, 1, 1],
                                        "control_points": [[[0, 0, 0], [0, 0, 0]],
                                                           [[0, 0, 0], [0, 0, 0]]]},
            "guides": [{"polyline": [[0.1, 0.1], [0.9, 0.9]]}], "grid": {"rod_length": 0.1}}
    with pytest.raises(FlattenError, match=r"^f\.toml: surface: surface is degenerate"):
        cases.run_case(case_from_dict(flat, "f.toml"), tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_merge_tolerance_and_iterations_bounds():
    data = _data()
    data["grid"]["merge_tolerance"] = 0.5
    assert "grid.merge_tolerance: is a fraction of rod_length and must be in [0, 0.5), got " \
           "0.5" in _error(data)
    data["grid"]["merge_tolerance"] = 0.49
    assert case_from_dict(data).merge_tolerance == 0.49
    data["grid"]["merge_tolerance"] = -0.1
    assert "[0, 0.5)" in _error(data)
    data = _data()
    data["relax"] = {"iterations": 10_000_001}
    assert "relax.iterations: must be an integer in [1, 10000000], got 10000001" in _error(data)
    data["relax"] = {"method": "particle_spring", "initial_iterations": 10**12}
    assert "relax.initial_iterations: must be an integer in [0, 10000000]" in _error(data)
    data["relax"] = {"iterations": 10_000_000}
    assert case_from_dict(data).relax_params.iterations == 10_000_000


def test_broken_outer_loop_is_reported_against_boundary_outer():
    data = _data()
    data["boundary"]["outer"] = {"polyline": [[1, 1], [19, 9], [19, 1], [1, 9]]}  # a bow tie
    message = _error(data)
    assert "boundary.outer: outer loop is self-intersecting" in message, message


def test_trim_error_hole_numbers_become_case_keys():
    from gridkit.errors import TrimError

    ctx = cases.schema._Ctx(Path("c.toml"))
    error = cases.schema._boundary_error(ctx, TrimError("hole 2 overlaps hole 1; holes must be "
                                                 "pairwise disjoint"))
    assert str(error) == ("c.toml: boundary.holes[1]: overlaps boundary.holes[0]; holes must be "
                          "pairwise disjoint")
    error = cases.schema._boundary_error(ctx, TrimError("outer loop is open"))
    assert str(error) == "c.toml: boundary.outer: outer loop is open"


def test_a_top_level_key_under_a_table_is_named():
    data = _data()
    data["boundary"]["guides"] = data.pop("guides")[0]["polyline"]  # written after [boundary]
    message = _error(data)
    assert ("guides: missing at the top level; got boundary.guides = an array instead (a key "
            "after the [boundary] header belongs to that table)") in message, message
    data = _data()
    data["guides"] = 5
    assert "guides: must be an array of tables ([[guides]]), got an integer" in _error(data)


def test_surface_file_that_is_a_directory(tmp_path):
    (tmp_path / "shape.step").mkdir()
    data = _data()
    data["surface"] = {"file": str(tmp_path / "shape.step")}
    del data["boundary"]
    assert "surface.file: '" in _error(data) and "shape.step' is a directory" in _error(data)


def test_surface_layer_and_name_choose_a_face_of_a_3dm_file_only(tmp_path):
    pytest.importorskip("rhino3dm")
    from gridkit import exchange
    from gridkit.cases import builtin_surface
    from gridkit.generation import generate

    roof = builtin_surface("round_hole")
    grid = generate(roof, [[[-40, -30], [40, 30]], [[-40, 30], [40, -30]]], 10.0)
    exchange.write(grid, tmp_path / "roof.3dm", surface=roof)
    exchange.write(grid, tmp_path / "roof.step", surface=roof)
    data = {"name": "x", "surface": {"file": str(tmp_path / "roof.3dm"), "layer": "surface",
                                     "name": "design surface"},
            "guides": [{"polyline": [[-40, -30], [40, 30]]}], "grid": {"rod_length": 10.0}}
    assert case_from_dict(data).trimmed.surface == roof.surface
    data["surface"]["name"] = "roof"
    assert ("surface.file: '" + str(tmp_path / "roof.3dm") + "' has no face with layer "
            "'surface', name 'roof'") in _error(data)
    data["surface"] = {"file": str(tmp_path / "roof.step"), "layer": "surface"}
    assert ("surface.layer: chooses a face of Rhino .3dm files only; for STEP use "
            "surface.face") in _error(data)
    data["surface"] = {"builtin": "stadium", "name": "x"}
    assert "surface.name: only valid together with surface.file" in _error(data)
    data["surface"] = {"file": str(tmp_path / "roof.3dm"), "layer": 3}
    assert "surface.layer: must be a string" in _error(data)


def test_output_format_options_are_read_and_checked():
    data = _data()
    data["output"] = {"formats": ["json", "ifc"],
                      "ifc": {"member_diameter": 0.2, "wall_thickness": 0.008}}
    case = case_from_dict(data, "my.toml")
    assert dict(case.output_options["ifc"]) == {"member_diameter": 0.2, "wall_thickness": 0.008}
    assert dict(case_from_dict(_data()).output_options) == {}
    data["output"]["ifc"] = {"diameter": 0.2}
    assert ("output.ifc.diameter: unknown key; valid keys here: member_diameter, "
            "wall_thickness") in _error(data)
    data["output"]["ifc"] = {"member_diameter": -1}
    assert "output.ifc.member_diameter: must be > 0, got -1" in _error(data)
    data["output"]["ifc"] = {"member_diameter": 0.1, "wall_thickness": 0.06}
    assert ("output.ifc: wall_thickness must be less than half the member_diameter (0.05 m), "
            "got 0.06 m") in _error(data)
    data["output"] = {"formats": ["json"], "ifc": {"member_diameter": 0.2}}
    assert ("output.ifc: options of a format that is not written; add 'ifc' to "
            "output.formats") in _error(data)
    data["output"] = {"formats": ["json"], "stl": {"x": 1}}
    assert "output.stl: unknown key; valid keys here: formats, ifc" in _error(data)


# --------------------------------------------------------------------------------------
# the disk cache of fitted built-in surfaces
# --------------------------------------------------------------------------------------
def _fit(knots_u=None):
    from gridkit.cases import builtins as B

    ku = B._uniform_knots(-20.0, 20.0, 6) if knots_u is None else knots_u
    kv = B._uniform_knots(-15.0, 15.0, 5)
    return B._fit_height_surface(B._relaxation_height, ku, kv, cache_name="relaxation_example")


def test_fitted_surface_cache_round_trip(tmp_path, monkeypatch):
    from gridkit.cases import builtins as B

    monkeypatch.setenv("GRIDKIT_CACHE_DIR", str(tmp_path))
    fitted = _fit()
    files = list(tmp_path.glob("fit-relaxation_example-*.npy"))
    assert len(files) == 1
    # the file holds exactly the fitted net, and a later fit reads it instead of fitting
    np.testing.assert_array_equal(np.load(files[0]), fitted.control_points)
    monkeypatch.setattr(B, "_fit_control_net", lambda *a: pytest.fail("fitted again"))
    again = _fit()
    assert again == fitted
    np.testing.assert_array_equal(again.control_points, fitted.control_points)
    # the cached net is the one the uncached fit gives, bit for bit
    monkeypatch.undo()
    monkeypatch.setenv("GRIDKIT_CACHE_DIR", "")
    np.testing.assert_array_equal(_fit().control_points, fitted.control_points)


def test_fitted_surface_cache_rebuilds_when_inputs_change(tmp_path, monkeypatch):
    from gridkit.cases import builtins as B

    monkeypatch.setenv("GRIDKIT_CACHE_DIR", str(tmp_path))
    _fit()
    other = _fit(B._uniform_knots(-20.0, 20.0, 7))  # other knots: another key, a new fit
    assert len(list(tmp_path.glob("fit-*.npy"))) == 2
    assert other.control_points.shape[0] == 10
    # a damaged file is fitted anew (and replaced)
    first = _fit()
    for path in tmp_path.glob("fit-*.npy"):
        path.write_bytes(b"not an array")
    np.testing.assert_array_equal(_fit().control_points, first.control_points)
    readable = []
    for path in tmp_path.glob("fit-*.npy"):
        try:
            readable.append(np.load(path).shape)
        except ValueError:
            pass
    assert readable == [first.control_points.shape]  # the other key's file is still damaged


def test_fitted_surface_cache_off_or_unwritable(tmp_path, monkeypatch):
    monkeypatch.setenv("GRIDKIT_CACHE_DIR", "")
    _fit()
    assert not list(tmp_path.iterdir())
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache directory would go")
    monkeypatch.setenv("GRIDKIT_CACHE_DIR", str(blocked / "cache"))
    assert _fit().control_points.shape == (9, 8, 3)  # fitted, nothing written, no error
