"""The package root stays light: heavy CAD / plotting / widget libraries load lazily."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("OCP", "build123d", "plotly", "matplotlib", "ipywidgets", "ezdxf", "voila", "rhino3dm",
         "ifcopenshell", "dask", "distributed", "pandas", "pyarrow")


def _loaded_after(statement: str) -> set[str]:
    code = (
        f"import sys\n{statement}\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    return {m for m in out.split(",") if m}


def test_import_gridkit_loads_no_heavy_dependency():
    assert _loaded_after("import gridkit") == set()


@pytest.mark.parametrize(
    "module",
    ["nurbs", "trim", "flattening", "guides", "generation", "grid", "relaxation",
     "metrics", "cases", "exchange", "viz", "pictures", "widgets", "cli", "design",
     "exploration"],
)
def test_core_modules_load_no_heavy_dependency(module):
    assert _loaded_after(f"import gridkit.{module}") == set()


def test_unknown_attribute_is_a_clear_error():
    import gridkit

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        gridkit.nope  # noqa: B018


def test_errors_are_value_errors_with_one_base():
    import gridkit

    for name in gridkit.__all__:
        if name.endswith("Error"):
            cls = getattr(gridkit, name)
            assert issubclass(cls, gridkit.GridkitError)
            assert issubclass(cls, ValueError)


@pytest.mark.parametrize(("name", "module"), [("flatten", "flattening"),
                                             ("generate", "generation"),
                                             ("relax", "relaxation"),
                                             ("sweep", "exploration"),
                                             ("pareto", "exploration")])
def test_pipeline_functions_are_not_shadowed_by_their_modules(name, module):
    # the functions live in modules of other names, so importing any module first leaves
    # gridkit.<name> the function
    code = (
        f"import gridkit.{module}, gridkit.cases, gridkit\n"
        f"import types\nprint(isinstance(gridkit.{name}, types.FunctionType))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
