"""gridkit: structural grids for free-form gridshell roofs.

The pipeline, each step a pure function::

    TrimmedSurface -> flatten() -> guides -> generate() -> relax() -> measure()

``import gridkit`` is light: numpy and the core modules load on first use, and the
heavy parts (OCP/build123d, plotly, ipywidgets) load only inside
:mod:`gridkit.exchange`, :mod:`gridkit.viz` and :mod:`gridkit.widgets`.
"""

from __future__ import annotations

import importlib
from typing import Any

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

__version__ = "0.1.0"

# Three pipeline functions share their name with the module that defines them. Python binds a
# submodule to its package attribute when the submodule is first loaded, which would shadow a
# lazily bound function of the same name (``gridkit.generate`` becoming the module). Loading
# these three here, before binding the functions, keeps ``gridkit.flatten``,
# ``gridkit.generate`` and ``gridkit.relax`` the functions whatever is imported later. They
# need only numpy at import time (scipy and shapely load inside functions or are light).
from gridkit.flatten import flatten  # noqa: E402
from gridkit.generate import generate, generate_with_report  # noqa: E402
from gridkit.relax import relax  # noqa: E402

# public name -> module that defines it (loaded on first attribute access)
_LAZY = {
    "NurbsCurve": "gridkit.nurbs",
    "NurbsSurface": "gridkit.nurbs",
    "TrimmedSurface": "gridkit.trim",
    "Flattening": "gridkit.flatten",
    "Guide": "gridkit.guides",
    "GuideFamily": "gridkit.guides",
    "advance": "gridkit.guides",
    "Grid": "gridkit.grid",
    "RelaxParams": "gridkit.relax",
    "RelaxResult": "gridkit.relax",
    "measure": "gridkit.metrics",
    "load_case": "gridkit.cases",
    "builtin_surface": "gridkit.cases",
    "run_case": "gridkit.cases",
}

_SUBMODULES = {
    "nurbs", "trim", "flatten", "guides", "generate", "grid", "relax", "metrics",
    "cases", "exchange", "viz", "widgets", "cli", "errors",
}

__all__ = [
    "flatten", "generate", "generate_with_report", "relax",
    "GridkitError", "NurbsError", "KnotVectorError", "WeightError", "ShapeError",
    "DegreeError", "TrimError", "FlattenError", "GuideError", "GenerateError",
    "GridError", "RelaxError", "CaseError", "ExchangeError", *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"gridkit.{name}")
    raise AttributeError(f"module 'gridkit' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | _SUBMODULES)
