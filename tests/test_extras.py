"""The light core and the optional extras: what runs without them, and the one line that names
a missing extra; the exchange format registry every list of formats comes from."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from gridkit import exchange
from gridkit.cases.schema import OUTPUT_FORMATS
from gridkit.errors import ExchangeError, GridkitError, MissingExtraError
from gridkit.exchange.formats import FORMATS, format_for
from gridkit.generation import generate

#: the top-level packages of the extras (pyproject.toml): blocked to stand for a core install
EXTRA_PACKAGES = ("OCP", "build123d", "rhino3dm", "ifcopenshell", "ezdxf", "plotly",
                  "matplotlib", "ipywidgets", "anywidget", "voila", "dask", "distributed",
                  "pandas", "pyarrow")

_BLOCKER = f"""
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {EXTRA_PACKAGES!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None
sys.meta_path.insert(0, _Block())
"""


def _core_only(code: str, tmp_path) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter where no extra can be imported."""
    return subprocess.run([sys.executable, "-c", _BLOCKER + textwrap.dedent(code)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)


def test_the_core_runs_the_pipeline_and_the_case_runner_without_extras(tmp_path):
    done = _core_only("""
        import json
        import gridkit
        from gridkit.cases import case_from_dict, run_case
        roof = gridkit.builtin_surface("relaxation_example")
        guides = [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]]
        grid = gridkit.generate(roof, guides, 4.0)
        relaxed = gridkit.relax(grid, roof, iterations=20)
        print(grid.n_nodes, relaxed.n_nodes, gridkit.measure(relaxed, roof)["outside_nodes"])
        case = case_from_dict({"name": "core", "surface": {"builtin": "relaxation_example"},
                               "guides": [{"polyline": g} for g in guides],
                               "grid": {"rod_length": 4.0}, "relax": {"iterations": 20},
                               "output": {"formats": ["json", "csv", "obj", "stl"]}})
        print(sorted(run_case(case, "out")["paths"]))
        """, tmp_path)
    assert done.returncode == 0, done.stderr
    counts, paths = done.stdout.strip().splitlines()
    assert counts == "92 92 0"
    assert paths == str(['grid.json', 'grid.obj', 'grid.stl', 'grid_unrelaxed.json',
                         'members.csv', 'metrics.json', 'nodes.csv'])


@pytest.mark.parametrize(("code", "message"), [
    ("from gridkit import viz; viz.grid_figure(grid)",
     "gridkit: gridkit.viz (plotly figures) needs the 'viz' extra: "
     "pip install \"gridkit-shells[viz]\""),
    ("from gridkit import pictures; pictures.grid_picture(grid)",
     "gridkit: gridkit.pictures (static pictures) needs the 'viz' extra: "
     "pip install \"gridkit-shells[viz]\""),
    ("from gridkit import exchange; exchange.write(grid, 'g.step')",
     "gridkit: STEP export needs the 'cad' extra: pip install \"gridkit-shells[cad]\""),
    ("from gridkit import exchange; exchange.write(grid, 'g.dxf')",
     "gridkit: DXF export needs the 'cad' extra: pip install \"gridkit-shells[cad]\""),
    ("from gridkit import exchange; exchange.write(grid, 'g.3dm', surface=roof)",
     "gridkit: Rhino .3dm export needs the 'cad' extra: pip install \"gridkit-shells[cad]\""),
    ("from gridkit import exchange; exchange.write(grid, 'g.ifc')",
     "gridkit: IFC export needs the 'cad' extra: pip install \"gridkit-shells[cad]\""),
    ("from gridkit import exchange; open('s.3dm', 'w').write('3D Geometry File Format  x'); "
     "exchange.read_surface('s.3dm')",
     "gridkit: Rhino .3dm import needs the 'cad' extra: pip install \"gridkit-shells[cad]\""),
    ("from gridkit import exchange; "
     "open('s.step', 'w').write('ISO-10303-21;\\nEND-ISO-10303-21;'); "
     "exchange.read_surface('s.step')",
     "gridkit: STEP import needs the 'cad' extra: pip install \"gridkit-shells[cad]\""),
    ("from gridkit.widgets import Designer; Designer(roof)",
     "gridkit: the designer (gridkit.widgets) needs the 'designer' extra: "
     "pip install \"gridkit-shells[designer]\""),
    ("gridkit.sweep('no-such-sweep.toml', 'out')",
     "gridkit: gridkit.sweep (design-space sweeps) needs the 'sweep' extra: "
     "pip install \"gridkit-shells[sweep]\""),
])
def test_a_missing_extra_is_one_line_naming_it(tmp_path, code, message):
    done = _core_only(f"""
        import gridkit
        from gridkit.errors import MissingExtraError
        roof = gridkit.builtin_surface("relaxation_example")
        grid = gridkit.generate(roof, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
        try:
            {code}
        except MissingExtraError as exc:
            assert isinstance(exc, ImportError) and isinstance(exc, gridkit.GridkitError)
            print(exc)
        """, tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout == message + "\n"


def test_gridkit_run_without_viz_says_so_before_any_work(tmp_path):
    (tmp_path / "c.toml").write_text(textwrap.dedent("""
        name = "c"
        [surface]
        builtin = "relaxation_example"
        [[guides]]
        polyline = [[-18.0, -13.0], [18.0, 13.0]]
        [grid]
        rod_length = 4.0
        """))
    done = _core_only("""
        import sys
        from gridkit import cli
        sys.exit(cli.main(["run", "c.toml", "--out", "out"]))
        """, tmp_path)
    assert done.returncode == 2
    assert done.stderr == ("gridkit: error: grid.html needs the 'viz' extra: "
                           "pip install \"gridkit-shells[viz]\"\n")
    assert not (tmp_path / "out").exists()


def test_a_sweep_file_is_read_without_the_sweep_extra(tmp_path):
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    done = _core_only(f"""
        import sys
        from gridkit.exploration import load_sweep
        spec = load_sweep({str(root / "case_studies/stadium/stadium.sweep.toml")!r})
        print(len(spec.variants), sorted(m for m in {EXTRA_PACKAGES!r} if m in sys.modules))
        """, tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "36 []\n"


# ------------------------------------------------------------------ the format registry
def test_every_format_list_comes_from_the_registry():
    suffixes = [s for f in FORMATS for s in f.suffixes]
    assert len(suffixes) == len(set(suffixes))
    assert dict(exchange.WRITE_FORMATS) == {s: f.name for f in FORMATS for s in f.suffixes}
    assert set(exchange.READ_FORMATS) == {".step", ".stp", ".iges", ".igs", ".brep", ".3dm"}
    assert exchange.CAD_SUFFIXES == exchange.SURFACE_SUFFIXES == tuple(exchange.READ_FORMATS)
    assert OUTPUT_FORMATS == ("json", "csv", "html", "step", "iges", "brep", "3dm", "ifc",
                              "stl", "obj", "dxf")
    assert dict(exchange.ROLE_NAMES) == {0: "family_a", 1: "family_b", 2: "boundary",
                                         3: "diagonal"}
    for f in FORMATS:
        assert f.write is not None and f.carries and f.description
        assert f.carries <= set(exchange.CONTENTS)
        assert (f.extra is None) == (f.module is None)
    carries = {f.name: sorted(f.carries) for f in FORMATS}
    assert carries["3dm"] == carries["step"] == ["members", "nodes", "surface"]
    assert carries["ifc"] == ["members", "nodes"] and carries["stl"] == ["faces"]
    assert [f.name for f in FORMATS if f.options] == ["ifc"]


def test_format_lookup_is_case_insensitive_and_names_the_valid_suffixes():
    assert format_for("A.STP", "write").name == "step"
    assert format_for("a.Json", "write").name == "json"
    with pytest.raises(ExchangeError, match=r"cannot read 'a\.obj': unknown extension '\.obj'; "
                                            r"valid extensions are \.3dm, \.brep, \.iges"):
        format_for("a.obj", "read")


def test_an_export_format_is_a_writer_and_one_registry_entry(monkeypatch, tmp_path,
                                                             relaxation_example, diagonals):
    """What adding an export format takes: a writer returning its jobs, one Format entry."""
    from gridkit._atomic import text_producer
    from gridkit.exchange import formats

    def xyz_jobs(grid, path, surface):
        return [(path, text_producer(lambda: "".join(f"{x!r} {y!r} {z!r}\n"
                                                     for x, y, z in grid.xyz.tolist())))]

    entry = formats.Format("xyz", (".xyz",), "XYZ", frozenset({"nodes"}),
                           "node coordinates, one per line", write=xyz_jobs)
    # the entry; the lookups derived from FORMATS at import are derived again here
    monkeypatch.setattr(formats, "FORMATS", (*formats.FORMATS, entry))
    monkeypatch.setattr(formats, "_BY_SUFFIX", {**formats._BY_SUFFIX, ".xyz": entry})
    monkeypatch.setattr(formats, "WRITE_FORMATS", {**formats.WRITE_FORMATS, ".xyz": "xyz"})
    grid = generate(relaxation_example, diagonals, 4.0)
    (path,) = exchange.write(grid, tmp_path / "nodes.xyz")
    assert len(path.read_text().splitlines()) == grid.n_nodes
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # atomic: no leftovers


def test_missing_extra_error_is_a_gridkit_error_and_an_import_error():
    assert issubclass(MissingExtraError, GridkitError)
    assert issubclass(MissingExtraError, ImportError)
