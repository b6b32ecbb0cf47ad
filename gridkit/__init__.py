"""gridkit: structural grids for free-form gridshell roofs.

The pipeline, each stage a pure function returning a value::

    TrimmedSurface -> flatten() -> Flattening
                   -> generate() -> Grid          (grid.report: GenerateReport)
                   -> relax()    -> Grid          (grid.report: RelaxReport)
                   -> measure()  -> dict

``import gridkit`` is light: the names below load on first use, and the heavy parts
(OCP/build123d, plotly, ipywidgets, dask/distributed/pandas/pyarrow) only inside
:mod:`gridkit.exchange`, :mod:`gridkit.viz`, :mod:`gridkit.widgets` and
:mod:`gridkit.exploration` (``gridkit.sweep``), each from its optional extra
(``pip install "gridkit-shells[all]"``).

Examples
--------
>>> import gridkit
>>> trimmed = gridkit.builtin_surface("relaxation_example")
>>> grid = gridkit.generate(trimmed, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
>>> grid.n_nodes, grid.report.guide_smoothing
(92, None)
>>> round(gridkit.measure(grid, trimmed)["delta"], 3)
0.844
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
    MissingExtraError,
    NurbsError,
    RelaxError,
    ShapeError,
    SweepError,
    TrimError,
    WeightError,
)

__version__ = "0.1.0"

# public name -> module that defines it (loaded on first attribute access)
_LAZY = {
    "NurbsCurve": "gridkit.nurbs",
    "NurbsSurface": "gridkit.nurbs",
    "TrimmedSurface": "gridkit.trim",
    "flatten": "gridkit.flattening",
    "Flattening": "gridkit.flattening",
    "Guide": "gridkit.guides",
    "GuideFamily": "gridkit.guides",
    "advance": "gridkit.guides",
    "generate": "gridkit.generation",
    "GenerateReport": "gridkit.generation",
    "Grid": "gridkit.grid",
    "relax": "gridkit.relaxation",
    "RelaxReport": "gridkit.relaxation",
    "FairParams": "gridkit.relaxation",
    "ParticleSpringParams": "gridkit.relaxation",
    "measure": "gridkit.metrics",
    "load_case": "gridkit.cases",
    "builtin_surface": "gridkit.cases",
    "run_case": "gridkit.cases",
    "GuideDesign": "gridkit.design",
    "load_sweep": "gridkit.exploration",
    "sweep": "gridkit.exploration",
    "pareto": "gridkit.exploration",
}

_SUBMODULES = {
    "nurbs", "trim", "flattening", "guides", "generation", "grid", "relaxation",
    "metrics", "cases", "exchange", "viz", "widgets", "cli", "errors", "design",
    "exploration",
}

__all__ = [
    "GridkitError", "NurbsError", "KnotVectorError", "WeightError", "ShapeError",
    "DegreeError", "TrimError", "FlattenError", "GuideError", "GenerateError",
    "GridError", "RelaxError", "CaseError", "ExchangeError", "SweepError", "MissingExtraError",
    *_LAZY,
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
