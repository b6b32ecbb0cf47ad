"""TOML text from plain data (private): how a sweep writes each variant's case file.

:func:`dumps` writes what :mod:`tomllib` reads back unchanged: a table of strings, booleans,
integers, finite floats, arrays and tables (``tomllib.loads(dumps(d)) == d``). Scalars and
arrays of scalars come first, then sub-tables as ``[a.b]`` headers and arrays of tables as
``[[a]]``, in the order of the table; tables inside arrays of arrays are inline. Floats are
written by ``repr``, so they read back bit for bit.

Examples
--------
>>> print(dumps({"name": "x", "guides": [{"polyline": [[0, 1]]}], "grid": {"rod_length": 4.0}}))
name = "x"
<BLANKLINE>
[[guides]]
polyline = [[0, 1]]
<BLANKLINE>
[grid]
rod_length = 4.0
<BLANKLINE>
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

__all__ = ["dumps"]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(key: str) -> str:
    if not isinstance(key, str):
        raise TypeError(f"TOML keys are strings, got {type(key).__name__}")
    return key if _BARE_KEY.match(key) else _string(key)


def _string(text: str) -> str:
    # JSON's escapes are TOML's, except that TOML wants DEL escaped too
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"TOML values here must be finite, got {value!r}")
        return repr(value)
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _is_table_array(value: Any) -> bool:
    return (isinstance(value, (list, tuple)) and len(value) > 0
            and all(isinstance(v, Mapping) for v in value))


def _table(table: Mapping[str, Any], path: tuple[str, ...], out: list[str]) -> None:
    simple = [(k, v) for k, v in table.items()
              if not isinstance(v, Mapping) and not _is_table_array(v)]
    for k, v in simple:
        out.append(f"{_key(k)} = {_value(v)}")
    if simple or path:
        out.append("")
    for k, v in table.items():   # sub-tables and arrays of tables, in the table's order
        header = ".".join(_key(p) for p in (*path, k))
        if _is_table_array(v):
            for item in v:
                out.append(f"[[{header}]]")
                _table(item, (*path, k), out)
        elif isinstance(v, Mapping):
            out.append(f"[{header}]")
            _table(v, (*path, k), out)


def dumps(data: Mapping[str, Any]) -> str:
    """TOML text of a table of plain data (see the module notes).

    Raises
    ------
    TypeError, ValueError
        A value TOML cannot hold (None, an object, a non-finite float).
    """
    if not isinstance(data, Mapping):
        raise TypeError(f"a TOML document is a table, got {type(data).__name__}")
    out: list[str] = []
    _table(data, (), out)
    return "\n".join(out) + ("\n" if out and out[-1] != "" else "")
