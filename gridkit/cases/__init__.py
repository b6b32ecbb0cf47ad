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

from gridkit.cases import builtins as _builtins
from gridkit.cases import schema as _schema
from gridkit.cases.builtins import *  # noqa: F403 - the names of builtins.__all__
from gridkit.cases.runner import run_case
from gridkit.cases.schema import *  # noqa: F403 - the names of schema.__all__

__all__ = [*_builtins.__all__, *_schema.__all__, "run_case"]
