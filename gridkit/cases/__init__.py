"""Cases: the built-in surfaces, the case-file schema and the runner.

A *case* is everything one run of the pipeline needs: a trimmed surface, one or two guide-lines,
a rod length, a pattern, the flattening method, relaxation settings and the output formats.
Cases are written as TOML files (``docs/case-format.md``).

- :mod:`gridkit.cases.builtins`: :func:`builtin_surface` and the British Museum roof
  (:func:`british_museum_height`);
- :mod:`gridkit.cases.schema`: :func:`load_case`, :func:`case_from_dict`, :class:`Case`;
- :mod:`gridkit.cases.runner`: :func:`run_case`, which ``gridkit run`` calls.

Examples
--------
>>> from gridkit.cases import load_case
>>> case = load_case("case_studies/stadium/stadium.toml")
>>> case.rod_length, case.pattern, case.flattening_method, len(case.trimmed.holes)
(4.0, 'quad', 'equal_area', 4)
"""

from __future__ import annotations

from gridkit.cases.builtins import (
    BM_A,
    BM_B,
    BM_C,
    BM_D,
    BM_H_CEN,
    BM_H_EDG,
    british_museum_height,
    builtin_description,
    builtin_names,
    builtin_surface,
)
from gridkit.cases.runner import run_case
from gridkit.cases.schema import OUTPUT_FORMATS, Case, case_from_dict, load_case

__all__ = [
    "BM_A",
    "BM_B",
    "BM_C",
    "BM_D",
    "BM_H_CEN",
    "BM_H_EDG",
    "OUTPUT_FORMATS",
    "Case",
    "british_museum_height",
    "builtin_description",
    "builtin_names",
    "builtin_surface",
    "case_from_dict",
    "load_case",
    "run_case",
]
