"""Issue 13, item 5: real CAD faces through ``gridkit run``, checked against the files with OCP.

The faces of :mod:`cad_faces` (a plain Bezier face, an unclamped B-spline, a cylinder and a
periodic B-spline trimmed across their seams, a torus patch, a sphere cap and a cone with a
pole, faces with 1-7 holes in millimetres and inches, a very uneven parametrisation, an offset
surface, a rational surface, an extrusion, a wire open in uv, and a whole closed barrel) are
written as STEP, IGES or BREP with OCP's own writers. A case file names each one; the guides
are the two iso-lines through the middle of the face's outer loop (a designer's first try),
and the rod gives about 300 cells. Every run that exits 0 must give a grid that meets the
validity contract (``gridkit.metrics.validity``, recomputed here and as metrics.json records
it) and whose nodes lie on the face, inside its wires, by OCP's own projection and
classification of the file read back with OCP.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("OCP")

import cad_faces  # noqa: E402
from test_exchange import read_with_ocp  # noqa: E402

from gridkit import exchange  # noqa: E402
from gridkit.cli import main  # noqa: E402
from gridkit.grid import Grid  # noqa: E402

#: faces whose refusal is right, and the message that says why
REFUSED = {
    "open_wire": r"surface\.file: cannot read face 0 of .*open_wire\.brep.*: the outer wire is "
                 r"open in uv: edge 2 starts 0\.02 from the end of edge 1",
    "closed_band": r"surface: the surface is closed across its seam u = 0 / 6\.28319 .* "
                   r"gridkit grids open faces only .* split the face along a line the design "
                   r"allows, or trim it short of a full turn",
}
#: the issue's 15 kinds of file; two more: a whole barrel (refused, its seam named) and a
#: barrel patch of 320 deg across its seam
EXTRA = ("closed_band", "periodic_wide")
FIFTEEN = [name for name in cad_faces.FACES if name not in EXTRA]
TRIANGLES = ("holes3_inch", "torus_patch", "cone_apex", "offset")


def _case(directory: Path, name: str) -> Path:
    builder, file_name, unit = cad_faces.FACES[name]
    path = directory / file_name
    cad_faces.write_face(builder(), path, unit)
    try:
        trimmed = exchange.read_surface(path)
    except exchange.ExchangeError:
        outer = np.array([[0.0, 0.0], [1.0, 1.0]])  # refused at reading: any guide
        rod = 1.0
    else:
        outer = trimmed.loop_uv(0)
        rod = math.sqrt(trimmed.area() / 300)
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    mid = 0.5 * (lo + hi)
    s = np.linspace(0.0, 1.0, 41)
    along_u = np.column_stack([lo[0] + s * (hi[0] - lo[0]), np.full_like(s, mid[1])])
    along_v = np.column_stack([np.full_like(s, mid[0]), lo[1] + s * (hi[1] - lo[1])])
    case = directory / "case.toml"
    case.write_text(
        f'name = "{name}"\n[surface]\nfile = "{file_name}"\n'
        f"[[guides]]\npolyline = {json.dumps(along_u.tolist())}\n"
        f"[[guides]]\npolyline = {json.dumps(along_v.tolist())}\n"
        f'[grid]\nrod_length = {rod:.6g}\npattern = "'
        f'{"triangle" if name in TRIANGLES else "quad"}"\n'
        f'[output]\nformats = ["json"]\n')
    return case


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """name -> (exit code, stderr, output directory, face file)."""
    out = {}
    for name in cad_faces.FACES:
        directory = tmp_path_factory.mktemp(name)
        case = _case(directory, name)
        capture = directory / "stderr.txt"
        with capture.open("w") as err, contextlib.redirect_stderr(err):
            code = main(["run", str(case), "--out", str(directory / "out")])
        out[name] = (code, capture.read_text(), directory / "out",
                     directory / cad_faces.FACES[name][1])
    return out


@pytest.mark.parametrize("name", list(cad_faces.FACES))
def test_cad_face_gives_a_valid_grid_or_a_clear_refusal(runs, name):
    code, stderr, out, path = runs[name]
    if name in REFUSED:
        assert code == 2
        lines = [line for line in stderr.splitlines() if line.startswith("gridkit: error:")]
        assert len(lines) == 1
        assert re.search(REFUSED[name], lines[0]), lines[0]
        assert not (out / "grid.json").exists()
        return
    from gridkit.metrics import validity

    assert code == 0, stderr
    grid = Grid.from_json((out / "grid.json").read_text())
    trimmed = exchange.read_surface(path)
    report = validity(grid, trimmed)
    assert report.valid, report.summary()
    recorded = json.loads((out / "metrics.json").read_text())["validity"]
    assert recorded["valid"] and not recorded["accepted_invalid"]
    assert recorded["after"]["valid"] and recorded["after"]["counts"] == dict.fromkeys(
        recorded["after"]["counts"], 0)
    # against the file itself, with OCP only: on the face's surface, inside its wires
    face = cad_faces.first_face(read_with_ocp(path))
    distance, outside, depth = cad_faces.ocp_face_check(face, grid.xyz)
    assert distance < 1e-6
    # no node outside the face or in a hole by more than 1e-3 l (a node on a loop may test
    # outside by round-off and by the conversion's 1e-6 m)
    assert outside == 0 or depth < 1e-3 * grid.rod_length, (outside, depth)
    assert grid.n_nodes > 200


def test_at_least_14_of_the_15_files_give_a_valid_grid(runs):
    valid = [name for name in FIFTEEN if runs[name][0] == 0]
    assert len(valid) >= 14, sorted(set(FIFTEEN) - set(valid))


@pytest.mark.parametrize("name", ["holes4_mm", "holes3_inch", "holes7_iges_mm"])
def test_units_are_converted_to_metres(runs, name):
    """The face's area read by gridkit equals OCP's own area of the file read back (m^2)."""
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    path = runs[name][3]
    face = cad_faces.first_face(read_with_ocp(path))
    props = GProp_GProps()
    cad_faces._static(BRepGProp, "SurfaceProperties")(face, props, 1e-9)
    trimmed = exchange.read_surface(path)
    assert trimmed.area() == pytest.approx(props.Mass(), rel=1e-5)
    size = {"holes7_iges_mm": 24.0}.get(name, 16.0)  # the face's metres, whatever the unit
    corners = trimmed.surface.evaluate(np.array(trimmed.surface.domain).T.reshape(-1, 2))
    assert np.ptp(corners[:, 0]) == pytest.approx(size, rel=1e-9)


@pytest.mark.parametrize("name", ["bezier", "unclamped"])
def test_bezier_and_unclamped_surfaces_keep_their_parameters(runs, name):
    """A Bezier surface read as the B-spline of bezier_knots, an unclamped one clamped by
    knot insertion: the same points as Open CASCADE's surface at the same (u, v)."""
    from OCP.BRep import BRep_Tool

    path = runs[name][3]
    face = cad_faces.first_face(read_with_ocp(path))
    original = cad_faces._static(BRep_Tool, "Surface")(face)
    trimmed = exchange.read_surface(path)
    (u0, u1), (v0, v1) = trimmed.surface.domain
    assert (u0, u1, v0, v1) == pytest.approx(original.Bounds())
    rng = np.random.default_rng(4)
    uv = np.column_stack([rng.uniform(u0, u1, 200), rng.uniform(v0, v1, 200)])
    expected = np.array([[p.X(), p.Y(), p.Z()] for p in
                         (original.Value(float(u), float(v)) for u, v in uv)])
    np.testing.assert_allclose(trimmed.surface.evaluate(uv), expected, atol=1e-12)
