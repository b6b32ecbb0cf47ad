"""The gridkit command: every case study through `gridkit run`, the demo, bad input, exit codes."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gridkit import cli
from gridkit.cases import BM_A, BM_B, BM_C, BM_D, british_museum_height, load_case
from gridkit.grid import Grid

ROOT = Path(__file__).resolve().parent.parent
CASE_FILES = sorted(p for p in (ROOT / "case_studies").rglob("*.toml")
                    if not p.name.endswith(".sweep.toml"))
GRIDKIT = Path(sys.executable).parent / "gridkit"


def _check_outputs(out: Path, case_path: Path) -> tuple[Grid, dict]:
    """The guide-line issue's invariants on what `gridkit run` wrote."""
    case = load_case(case_path)
    grid = Grid.from_json((out / "grid.json").read_text())
    raw = json.loads((out / "grid.json").read_text())
    assert raw["format"] == "gridkit.grid/1" and raw["units"] == "m"
    assert raw["rod_length"] == case.rod_length
    trimmed = case.trimmed
    # nodes on the surface, at their own uv
    np.testing.assert_allclose(trimmed.surface.evaluate(grid.uv), grid.xyz, atol=1e-6)
    # none in a hole, none outside the outline
    assert trimmed.contains(grid.uv, tolerance=1e-6).all()
    # every member joins two distinct nodes and has a sensible length
    assert np.all(grid.edges[:, 0] != grid.edges[:, 1])
    lengths = grid.edge_lengths()
    assert lengths.min() > 0.1 * case.rod_length
    assert abs(np.median(lengths) / case.rod_length - 1) < 0.25
    assert grid.n_nodes > 50
    if case.pattern == "triangle":
        assert all(len(f) == 3 for f in grid.faces)
    # boundary members along every loop
    loops = set(grid.node_loops[grid.node_roles > 0].tolist())
    assert loops == set(range(1 + len(trimmed.holes)))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["format"] == "gridkit.metrics/1"
    assert metrics["counts"] == {"nodes": grid.n_nodes, "members": grid.n_edges,
                                 "faces": len(grid.faces)}
    for key in ("delta", "length_min", "length_mean", "length_max", "length_cv",
                "outside_nodes", "surface_deviation_max"):
        assert key in metrics["before"] and key in metrics["after"]
    assert metrics["after"]["outside_nodes"] == 0
    assert metrics["after"]["delta"] < metrics["before"]["delta"]  # relaxation helps
    unrelaxed = Grid.from_json((out / "grid_unrelaxed.json").read_text())
    assert unrelaxed.n_nodes == grid.n_nodes
    # CSVs agree with the grid
    with open(out / "nodes.csv", newline="") as f:
        assert f.readline() == "# gridkit.nodes/1; units m\n"  # the schema's version line
        rows = list(csv.DictReader(f))
    assert len(rows) == grid.n_nodes
    np.testing.assert_allclose([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows],
                               grid.xyz)
    with open(out / "members.csv", newline="") as f:
        assert f.readline() == "# gridkit.members/1; units m\n"
        rows = list(csv.DictReader(f))
    assert len(rows) == grid.n_edges
    np.testing.assert_allclose([float(r["length"]) for r in rows], lengths)
    assert {r["role"] for r in rows} <= {"a", "b", "boundary", "diagonal"}
    html = (out / "grid.html").read_text()
    assert "plotly" in html.lower() and len(html) > 10_000
    assert not [p for p in out.parent.iterdir() if ".tmp-" in p.name]  # no temp dirs left
    return grid, metrics


@pytest.mark.parametrize("path", CASE_FILES, ids=[p.stem for p in CASE_FILES])
def test_every_case_study_runs_through_the_command(path, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "nodes" in captured.out and "delta (eq 20)" in captured.out
    assert "relaxing [" in captured.err  # the progress bar
    grid, _ = _check_outputs(out, path)
    if path.parent.name == "british_museum":
        # within 1 cm of Williams' surface, none in the Reading Room or outside the court
        x, y, z = grid.xyz.T
        r = np.hypot(x, y)
        assert np.all(r >= BM_A - 1e-6)
        assert np.all((np.abs(x) <= BM_B + 1e-6) & (y <= BM_C + 1e-6) & (y >= -BM_D - 1e-6))
        xs = np.clip(x, -BM_B, BM_B)
        ys = np.clip(y, -BM_D, BM_C)
        scale = np.maximum(r, BM_A) / np.maximum(r, 1e-12)
        williams = british_museum_height(np.where(r < BM_A, xs * scale, xs),
                                         np.where(r < BM_A, ys * scale, ys))
        assert np.nanmax(np.abs(z - williams)) < 0.01


def test_demo_from_the_installed_command(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([str(GRIDKIT), "demo", "--out", str(out)], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "British Museum Great Court, case 1 (triangle)" in proc.stdout
    grid, metrics = _check_outputs(out, ROOT / "case_studies" / cli.DEMO_FILE)
    # the real roof: 1,566 nodes, 4,878 members; ours at 2 m is of the same order
    assert 1566 / 3 < grid.n_nodes < 1566 * 3
    assert 4878 / 3 < grid.n_edges < 4878 * 3


def test_python_dash_m_gridkit_is_the_command(tmp_path):
    """``python -m gridkit`` runs the same command as the installed script: a case runs and
    writes its grid, and bad input exits 2 with one line naming the command."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    case = ROOT / "case_studies" / "relaxation_example" / "relaxation_example.toml"
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, "-m", "gridkit", "run", str(case), "--out", str(out)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert Grid.from_json((out / "grid.json").read_text()).n_nodes > 0
    proc = subprocess.run([sys.executable, "-m", "gridkit", "run", str(tmp_path / "no.toml")],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("gridkit")


def test_cases_lists_builtins_and_files(capsys):
    assert cli.main(["cases"]) == 0
    out = capsys.readouterr().out
    for name in ("british_museum", "crescent", "stadium", "round_hole", "relaxation_example"):
        assert name in out
    assert "case1_triangle.toml" in out and "Stadium roof with internal voids" in out


# --------------------------------------------------------------------------------------
# bad input: exit 2, one line naming the problem, nothing written
# --------------------------------------------------------------------------------------
GOOD = """
name = "small"
[surface]
builtin = "relaxation_example"
[[guides]]
polyline = [[-20, -15], [20, 15]]
[[guides]]
polyline = [[20, -15], [-20, 15]]
[grid]
rod_length = 3.0
[relax]
enabled = true
iterations = 20
"""

BAD = {
    "missing_key": (GOOD.replace("rod_length = 3.0", ""), "grid.rod_length: missing"),
    "wrong_type": (GOOD.replace("rod_length = 3.0", "rod_length = \"3\""),
                   "grid.rod_length: must be a number"),
    "negative_rod": (GOOD.replace("rod_length = 3.0", "rod_length = -3.0"),
                     "grid.rod_length: must be a positive length"),
    "unknown_key": (GOOD.replace("iterations = 20", "iteration = 20"),
                    "relax.iteration: unknown key"),
    "hole_outside": (GOOD.replace("[[guides]]", "[boundary]\nouter = { polyline = [[-15, -10], "
                                  "[15, -10], [15, 10], [-15, 10]] }\nholes = [ { circle = { "
                                  "center = [15, 0], radius = 3 } } ]\n[[guides]]", 1),
                     "boundary.holes[0]: is not inside the outer loop"),
    "guide_outside": (GOOD.replace("[[-20, -15], [20, 15]]", "[[-20, -15], [40, 15]]"),
                      "guides[0].polyline: leaves the surface's uv domain"),
    "builtin_and_file": (GOOD.replace("builtin = \"relaxation_example\"",
                                      "builtin = \"relaxation_example\"\nfile = \"roof.step\""),
                         "surface: needs exactly one of builtin"),
    "not_toml": ("name = \"x\"\n[grid\n", "not valid TOML"),
    "rod_too_small": (GOOD.replace("rod_length = 3.0", "rod_length = 0.001"), "rod"),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_case_files_exit_2_and_write_nothing(kind, tmp_path, capsys):
    text, expect = BAD[kind]
    path = tmp_path / f"{kind}.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gridkit: error: ")
    assert expect in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_unreadable_file_exits_2(tmp_path, capsys):
    assert cli.main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "nope.toml: cannot read the case file" in err
    assert not (tmp_path / "o").exists()


def test_bad_input_leaves_an_existing_output_directory_alone(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.json").write_text("previous")
    path = tmp_path / "bad.toml"
    path.write_text(BAD["negative_rod"][0])
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    assert (out / "grid.json").read_text() == "previous"
    assert sorted(p.name for p in out.iterdir()) == ["grid.json"]


def test_rerun_replaces_outputs_in_an_existing_directory(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    out = tmp_path / "out"
    out.mkdir()
    (out / "grid.json").write_text("previous")
    (out / "notes.txt").write_text("mine")
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "grid.json").read_text())["format"] == "gridkit.grid/1"
    assert (out / "notes.txt").read_text() == "mine"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_failure_while_writing_leaves_nothing(tmp_path, monkeypatch, capsys):
    from gridkit import cases

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(cases.runner, "members_csv", lambda grid: "id\n")
    path = tmp_path / "good.toml"
    path.write_text(GOOD.replace("[relax]", "[output]\nformats = [\"json\", \"stl\"]\n[relax]"))
    from gridkit import exchange

    monkeypatch.setattr(exchange, "write", broken)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 1
    assert "internal error: OSError: disk full" in capsys.readouterr().err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.toml"]


def test_exchange_formats_are_written(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(GOOD.replace("[relax]", "[output]\nformats = [\"json\", \"obj\"]\n[relax]"))
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert (out / "grid.obj").stat().st_size > 0
    assert not (out / "grid.html").exists()  # html was not asked for


def test_internal_failure_exits_1_and_debug_shows_the_traceback(tmp_path, monkeypatch, capsys):
    from gridkit import cases

    def boom(*args, **kwargs):
        raise RuntimeError("unexpected")

    monkeypatch.setattr(cases, "run_case", boom)
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "internal error: RuntimeError: unexpected" in err and "Traceback" not in err
    assert cli.main(["--debug", "run", str(path), "--out", str(tmp_path / "o")]) == 1
    assert "Traceback" in capsys.readouterr().err
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o"), "--debug"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_usage_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["run"])
    assert info.value.code == 2
    with pytest.raises(SystemExit) as info:
        cli.main([])
    assert info.value.code == 2


@pytest.mark.parametrize(("argv", "expected"), [
    (["run"], "gridkit: error: run: the following arguments are required: CASE.toml, --out "
              "(see 'gridkit run --help')"),
    (["frob"], "gridkit: error: argument COMMAND: invalid choice: 'frob'"),
    (["demo", "--bogus"], "gridkit: error: unrecognized arguments: --bogus "
                          "(see 'gridkit --help')"),
    ([], "gridkit: error: the following arguments are required: COMMAND"),
])
def test_usage_errors_are_one_line(argv, expected, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(expected), captured.err


def test_the_command_exits_2_on_bad_input(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(BAD["guide_outside"][0])
    env = dict(os.environ)
    proc = subprocess.run([str(GRIDKIT), "run", str(path), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "guides[0].polyline" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_html_without_the_viz_extra_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    # plotly missing (a core install without the viz extra): refused before any work
    monkeypatch.setitem(sys.modules, "plotly", None)
    monkeypatch.setitem(sys.modules, "plotly.graph_objects", None)
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == ("gridkit: error: grid.html needs the 'viz' extra: "
                   "pip install \"gridkit-shells[viz]\"\n")
    assert not out.exists()
    # without html in the formats the same case runs
    path.write_text(GOOD.replace("[relax]", "[output]\nformats = [\"json\", \"csv\"]\n[relax]"))
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["grid.json", "grid_unrelaxed.json",
                                                     "members.csv", "metrics.json", "nodes.csv"]


def test_cad_round_trip_through_case_files(tmp_path):
    """Export a grid with its design surface to STEP, then run a case whose surface.file (a
    relative path) is that STEP file: the surface and its loops come back from the CAD file."""
    (tmp_path / "a").mkdir()
    first = tmp_path / "a" / "export.toml"
    first.write_text(GOOD.replace("[relax]", "[output]\nformats = [\"json\", \"step\"]\n[relax]"))
    assert cli.main(["run", str(first), "--out", str(tmp_path / "a" / "out"), "--quiet"]) == 0
    (tmp_path / "b" / "cad").mkdir(parents=True)
    os.replace(tmp_path / "a" / "out" / "grid.step", tmp_path / "b" / "cad" / "roof.step")
    second = tmp_path / "b" / "from_step.toml"
    second.write_text(GOOD.replace("builtin = \"relaxation_example\"", "file = \"cad/roof.step\""))
    assert cli.main(["run", str(second), "--out", str(tmp_path / "b" / "out"), "--quiet"]) == 0
    grid, _ = _check_outputs(tmp_path / "b" / "out", second)
    original = load_case(first).trimmed
    np.testing.assert_allclose(original.surface.evaluate(grid.uv), grid.xyz, atol=1e-6)


def test_outputs_never_overwrite_the_inputs(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    case = out / "grid.json"  # a case file named like an output, inside --out
    case.write_text(GOOD)
    assert cli.main(["run", str(case), "--out", str(out)]) == 2
    assert "would overwrite the case file" in capsys.readouterr().err
    assert case.read_text() == GOOD


def test_relaxation_off(tmp_path, capsys):
    path = tmp_path / "plain.toml"
    path.write_text(GOOD.replace("enabled = true", "enabled = false"))
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out.count("relaxed") == captured.out.count("unrelaxed") == 1
    assert "relaxing [" not in captured.err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["after"] is None and metrics["relax"] is None
    assert not (out / "grid_unrelaxed.json").exists()
    grid = Grid.from_json((out / "grid.json").read_text())
    assert metrics["before"]["delta"] == pytest.approx(  # eq (20), metres
        float(np.sqrt(np.mean((grid.edge_lengths() - 3.0) ** 2))), rel=1e-9)


def test_warnings_are_one_line_each(tmp_path, monkeypatch, capsys):
    import warnings

    from gridkit import cases

    real = cases.run_case

    def warn_then_run(*args, **kwargs):
        warnings.warn("relax: dt is not below the stability bound;\n  expect divergence",
                      RuntimeWarning, stacklevel=1)
        return real(*args, **kwargs)

    monkeypatch.setattr(cases, "run_case", warn_then_run)
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err == ("gridkit: warning: relax: dt is not below the stability bound; expect "
                   "divergence (RuntimeWarning)\n")
    assert warnings.showwarning is not cli._show_warning  # restored after the command


def test_formats_lists_what_is_read_and_written(capsys):
    from gridkit.exchange import FORMATS

    assert cli.main(["formats"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line for line in lines[2:] if line.startswith("  ")}
    assert list(rows) == [f.name for f in FORMATS]
    assert rows["3dm"].split()[1:4] == [".3dm", "surface", "surface,"]
    assert "surface, members, nodes" in rows["3dm"] and "cad extra (installed)" in rows["3dm"]
    assert rows["ifc"].split()[1:3] == [".ifc", "-"] and "members, nodes" in rows["ifc"]
    assert rows["stl"].split()[1:] == [".stl", "-", "faces", "core"]
    assert lines[-1] == ("writer options ([output.<format>] of a case, keywords of write): "
                         "ifc: member_diameter = 0.1143 m, wall_thickness = 0.0063 m")


def test_run_and_exchange_write_one_csv_schema(tmp_path):
    """nodes.csv and members.csv of `gridkit run` are exchange.write's tables of the grid."""
    from gridkit import exchange
    from gridkit.grid import Grid

    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    grid = Grid.from_json((tmp_path / "out" / "grid.json").read_text())
    nodes, members = exchange.write(grid, tmp_path / "again.csv")
    assert nodes.read_text() == (tmp_path / "out" / "nodes.csv").read_text()
    assert members.read_text() == (tmp_path / "out" / "members.csv").read_text()


# ------------------------------------------------------------------ the validity contract
def _strict_case(tmp_path: Path, accept: str = "") -> Path:
    """GOOD without relaxation and with a face area limit (1.5 l^2) its cells cannot meet."""
    path = tmp_path / "strict.toml"
    path.write_text(GOOD.replace("enabled = true", "enabled = false")
                    + f"[validity]\nmin_face_area = 1.5\n{accept}")
    return path


def test_an_invalid_grid_exits_3_written_and_reported(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(_strict_case(tmp_path)), "--out", str(out)]) == \
        cli.EXIT_INVALID_GRID == 3
    captured = capsys.readouterr()
    err = [line for line in captured.err.splitlines() if line.startswith("gridkit: invalid")]
    assert len(err) == 1 and "face_area" in err[0] and " l^2, under 1.5 l^2" in err[0]
    assert "validity: INVALID" in captured.out
    metrics = json.loads((out / "metrics.json").read_text())
    check = metrics["validity"]
    assert check["valid"] is False and check["accepted_invalid"] is False
    assert check["before"]["counts"]["face_area"] > 0
    assert check["before"]["limits"]["min_face_area"] == 1.5
    first = check["before"]["violations"][0]
    assert first["kind"] == "face_area" and first["value"] < 1.5 and len(first["xyz"]) == 3
    grid = Grid.from_json((out / "grid.json").read_text())  # written all the same
    assert grid.n_nodes == metrics["counts"]["nodes"]


def test_an_invalid_grid_accepted_by_the_case_exits_0_and_says_so(tmp_path, capsys):
    out = tmp_path / "out"
    path = _strict_case(tmp_path, "accept_invalid = true\n")
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "gridkit: invalid grid (accepted: [validity] accept_invalid = true)" in err
    check = json.loads((out / "metrics.json").read_text())["validity"]
    assert check["valid"] is False and check["accepted_invalid"] is True


def test_a_valid_run_reports_the_contract_before_and_after(tmp_path, capsys):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    assert "validity: valid" in capsys.readouterr().out
    check = json.loads((out / "metrics.json").read_text())["validity"]
    assert check["valid"] and check["before"]["valid"] and check["after"]["valid"]
    assert check["after"]["limits"]["merge_tolerance"] == 0.3
    assert not any(check["after"]["counts"].values())


@pytest.mark.parametrize(("text", "expect"), [
    ("accept_invalid = 1", "validity.accept_invalid: must be true or false"),
    ("min_quad_angle_deg = 95", "validity.min_quad_angle_deg must be in (0, 90) degrees"),
    ("merge_tolerance = 0.2", "validity.merge_tolerance: unknown key"),
])
def test_bad_validity_keys_exit_2(text, expect, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD + f"[validity]\n{text}\n")
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1
