"""Pareto fronts of a sweep's table: the variants no other variant beats in every objective.

Examples
--------
>>> import pandas as pd
>>> table = pd.DataFrame({"id": list("abcd"), "delta": [1.0, 2.0, 0.5, 2.0],
...                       "length_classes": [10, 5, 20, 6]})
>>> pareto(table, ["delta", "length_classes"])["id"].tolist()
['a', 'b', 'c']
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit.errors import SweepError

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pandas as pd

__all__ = ["dominated", "pareto"]

#: how an objective may be given in a mapping
_SENSES = ("min", "max")


def dominated(values: np.ndarray) -> np.ndarray:
    """Which rows of ``values`` are dominated (all objectives minimised).

    Row j dominates row i when it is no worse in every objective and better in one. Rows with
    equal values do not dominate each other.

    Parameters
    ----------
    values : (n, k) float
        Objective values, smaller is better, finite.

    Returns
    -------
    (n,) bool

    Examples
    --------
    >>> import numpy as np
    >>> dominated(np.array([[1.0, 2.0], [2.0, 2.0], [1.0, 2.0], [0.0, 3.0]])).tolist()
    [False, True, False, False]
    """
    values = np.asarray(values, float)
    n = len(values)
    out = np.zeros(n, bool)
    if n == 0:
        return out
    # blocks of rows against all rows, about 16 M comparisons at a time
    block = max(1, int(16_000_000 // max(n * values.shape[1], 1)))
    for start in range(0, n, block):
        rows = values[start:start + block, None, :]          # (b, 1, k)
        no_worse = np.all(values[None, :, :] <= rows, axis=2)  # (b, n): j no worse than i
        better = np.any(values[None, :, :] < rows, axis=2)
        out[start:start + block] = np.any(no_worse & better, axis=1)
    return out


def pareto(table: pd.DataFrame, objectives: Sequence[str] | Mapping[str, str]
           ) -> pd.DataFrame:
    """The non-dominated variants of a sweep's table.

    Parameters
    ----------
    table : pandas.DataFrame
        A table of :func:`gridkit.sweep` (or any DataFrame of numbers).
    objectives : sequence of str or mapping str -> {"min", "max"}
        Columns to minimise, or column -> sense (e.g. ``{"delta": "min",
        "beam_length_similarity": "min", "nodes": "max"}``).

    Returns
    -------
    pandas.DataFrame
        The rows of ``table`` that no other row beats in every objective (no worse in each,
        better in one), in their order, with their index. Rows whose ``status`` is not
        ``"ok"`` or with a missing (NaN) objective take no part.

    Raises
    ------
    SweepError
        No objective, an unknown column, a column that is not numeric, a sense other than
        "min" or "max".
    """
    import pandas as pd

    if not isinstance(table, pd.DataFrame):
        raise SweepError(f"pareto: table must be a pandas DataFrame (gridkit.sweep's), got "
                         f"{type(table).__name__}")
    if isinstance(objectives, str):
        objectives = [objectives]
    senses: dict[str, str]
    if isinstance(objectives, Mapping):
        senses = {str(k): v for k, v in objectives.items()}
    else:
        senses = {str(k): "min" for k in objectives}
    if not senses:
        raise SweepError("pareto: give at least one objective (a column to minimise)")
    for column, sense in senses.items():
        if column not in table.columns:
            raise SweepError(f"pareto: no column {column!r} in the table; columns: "
                             + ", ".join(map(str, table.columns)))
        if sense not in _SENSES:
            raise SweepError(f"pareto: objective {column!r} must be \"min\" or \"max\", got "
                             f"{sense!r}")
        if table[column].dtype == bool or not pd.api.types.is_numeric_dtype(table[column]):
            raise SweepError(f"pareto: objective {column!r} is not a numeric column "
                             f"({table[column].dtype})")
    keep = np.ones(len(table), bool)
    if "status" in table.columns:
        keep &= (table["status"] == "ok").to_numpy()
    columns: list[Any] = list(senses)
    values = table[columns].to_numpy(dtype=float)
    keep &= np.all(np.isfinite(values), axis=1)
    signs = np.array([1.0 if senses[c] == "min" else -1.0 for c in columns])
    candidates = np.flatnonzero(keep)
    front = candidates[~dominated(values[candidates] * signs)]
    return table.iloc[front]
