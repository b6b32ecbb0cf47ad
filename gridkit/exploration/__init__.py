"""Design-space exploration: sweeps of a case's parameters on Dask, and their Pareto fronts.

A sweep file (``docs/sweep-format.md``) names a base case file and axes of the parameters to
vary: the designer's guide-line parameters (``design.cross_x``, ``design.rotate_1``,
``design.bend_2``, ...), ``grid.rod_length``, ``grid.pattern``, ``relax.method`` and the
relaxation weights. :func:`sweep` runs every variant through the pipeline of ``gridkit run``
on a Dask cluster (a local one by default), writes one row per variant to a Parquet table and
each variant's files under ``DIR/variants/ID/``, and resumes where it stopped;
:func:`pareto` keeps the variants no other one beats in every objective.

- :mod:`gridkit.exploration.spec`: :func:`load_sweep`, :func:`sweep_from_dict`,
  :class:`Sweep`, :class:`Variant`, :func:`variant_id`;
- :mod:`gridkit.exploration.engine`: :func:`sweep`, :func:`read_table`;
- :mod:`gridkit.exploration.pareto`: :func:`pareto`.

dask, distributed, pandas and pyarrow come with the ``sweep`` extra
(``pip install "gridkit-shells[sweep]"``); reading a sweep file needs none of them.

Examples
--------
>>> from gridkit.exploration import load_sweep
>>> spec = load_sweep("case_studies/stadium/stadium.sweep.toml")
>>> spec.keys
('grid.rod_length', 'design.rotate_1', 'design.rotate_2', 'relax.fairness_weight')
"""

from __future__ import annotations

from gridkit.exploration.engine import SweepStatus, read_table, sweep, variant_dir
from gridkit.exploration.pareto import dominated, pareto
from gridkit.exploration.spec import (
    Axis,
    Sweep,
    Variant,
    axis_keys,
    load_sweep,
    sweep_from_dict,
    variant_id,
)

__all__ = ["Axis", "Sweep", "SweepStatus", "Variant", "axis_keys", "dominated", "load_sweep",
           "pareto", "read_table", "sweep", "sweep_from_dict", "variant_dir", "variant_id"]
