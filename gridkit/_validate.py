"""The argument checks every gridkit stage uses (private: not part of the API).

One function per kind of value, each raising the error class the calling stage passes in
(``error=``, a :class:`gridkit.errors.GridkitError` subclass) with a one-line message in one
style::

    <name> must be <what is valid>, got <what was given>

- :func:`real_array`: an array of real numbers (no None, strings, ragged lists or complex);
- :func:`check_finite`: no NaN or inf;
- :func:`points`: a finite ``(k, dim)`` array of points; a single ``(dim,)`` point is
  ``(1, dim)`` everywhere;
- :func:`integer`: an integer (a bool is refused), optionally in a range;
- :func:`number`: a finite real number (a bool or a string is refused), optionally bounded;
  :func:`length` is a number > 0 in metres;
- :func:`boolean`: ``True`` or ``False`` only;
- :func:`choice`: one of a few names (an unknown name lists the valid ones).

The ``data_*`` functions check plain data (a parsed TOML or JSON document: lists, numbers,
strings, tables) for the case schema and the ``from_data`` constructors, and report through a
``fail(key, problem)`` callable, so each caller names the key its own way
(``<file>: surface.knots_u: must be ...``).

Examples
--------
>>> from gridkit.errors import GenerateError
>>> length(2, "rod_length", GenerateError)
2.0
>>> length(True, "rod_length", GenerateError)
Traceback (most recent call last):
...
gridkit.errors.GenerateError: rod_length must be a number (m), got True
>>> points([1.0, 2.0], 2, "uv", GenerateError).shape
(1, 2)
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from gridkit.errors import GridkitError

__all__ = ["boolean", "check_finite", "choice", "data_array", "data_boolean", "data_integer",
           "data_keys", "data_number", "data_string", "data_table", "integer", "length",
           "number", "points", "real_array", "type_name"]

ErrorType = type[GridkitError]


def real_array(value: Any, name: str, error: ErrorType = GridkitError) -> np.ndarray:
    """``np.array(value, float)`` (a copy), raising ``error`` instead of a numpy error.

    ``None`` and complex values are refused (numpy would give NaN, or drop the imaginary part
    with a ComplexWarning).
    """
    if value is None:
        raise error(f"{name} must be an array of real numbers, got None")
    try:
        if not isinstance(value, np.ndarray):
            value = np.asarray(value)
        complex_values = value.dtype.kind == "c"
        if not complex_values:
            arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be an array of real numbers ({exc})") from None
    if complex_values:
        raise error(f"{name} must be an array of real numbers, got complex values")
    return arr


def check_finite(arr: np.ndarray, name: str, error: ErrorType = GridkitError) -> None:
    """Raise ``error`` if ``arr`` holds NaN or inf."""
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} contains NaN or inf; all values must be finite")


def points(value: Any, dim: int, name: str, error: ErrorType = GridkitError, *,
           min_count: int = 0, what: str = "points") -> np.ndarray:
    """A finite ``(k, dim)`` float array; a single ``(dim,)`` point gives ``(1, dim)``.

    Parameters
    ----------
    value : array_like
    dim : int
        Coordinates per point (2: uv or flat plane, 3: xyz in metres).
    name : str
        The argument's name in the message.
    error : GridkitError subclass
    min_count : int
        Fewest points accepted.
    what : str
        What the points are, in the message (``"points"``, ``"uv points"``, ...).
    """
    arr = real_array(value, name, error)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, dim)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise error(f"{name} must have shape (k, {dim}), got {arr.shape}")
    check_finite(arr, name, error)
    if arr.shape[0] < min_count:
        raise error(f"{name} must have at least {min_count} {what}, got {arr.shape[0]}")
    return arr


def integer(value: Any, name: str, error: ErrorType = GridkitError, *,
            minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (Python or numpy; a bool or a float is refused) in ``[minimum, maximum]``."""
    low = "" if minimum is None else f" >= {minimum}"
    both = f" in [{minimum}, {maximum}]" if minimum is not None else f" <= {maximum}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise error(f"{name} must be an integer{low or both}, got {value!r}")
    n = operator.index(value)
    if minimum is not None and n < minimum:
        raise error(f"{name} must be an integer{low}, got {n}")
    if maximum is not None and n > maximum:
        raise error(f"{name} must be an integer{both}, got {n}")
    return int(n)


def number(value: Any, name: str, error: ErrorType = GridkitError, *,
           minimum: float | None = None, maximum: float | None = None,
           strict: bool = False, unit: str = "") -> float:
    """A finite real number (a bool, a string or None is refused), optionally bounded.

    ``minimum`` is exclusive when ``strict``; ``maximum`` is always exclusive;
    ``unit`` (e.g. ``"m"``) is named in the message.
    """
    note = f" ({unit})" if unit else ""
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise error(f"{name} must be a number{note}, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number{note}, got {value!r}") from None
    bounds = []
    if minimum is not None:
        bounds.append(f"{'>' if strict else '>='} {minimum:g}")
    if maximum is not None:
        bounds.append(f"< {maximum:g}")
    bound = " and ".join(bounds)
    if minimum is not None and maximum is not None:
        bound = f"in {'(' if strict else '['}{minimum:g}, {maximum:g})"
    valid = f"finite and {bound}" if bound else "finite"
    if (not math.isfinite(x) or (minimum is not None and (x < minimum or (strict and x == minimum)))
            or (maximum is not None and x >= maximum)):
        raise error(f"{name} must be {valid}{note}, got {value!r}")
    return x


def length(value: Any, name: str, error: ErrorType = GridkitError, *,
           allow_zero: bool = False) -> float:
    """A length in metres: a finite number > 0 (>= 0 with ``allow_zero``)."""
    return number(value, name, error, minimum=0.0, strict=not allow_zero, unit="m")


def boolean(value: Any, name: str, error: ErrorType = GridkitError) -> bool:
    """``True`` or ``False`` (numpy bools too); 0, 1 and strings are refused."""
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be True or False, got {value!r}")
    return bool(value)


def choice(value: Any, name: str, choices: Iterable[str],
           error: ErrorType = GridkitError) -> str:
    """One of ``choices``; anything else lists the valid names."""
    valid = tuple(choices)
    if not isinstance(value, str) or value not in valid:
        raise error(f"{name} {value!r} is unknown; valid: " + ", ".join(map(repr, valid)))
    return value


# ----------------------------------------------------------------------------------------
# plain data (parsed TOML / JSON): the case schema and the ``from_data`` constructors
# ----------------------------------------------------------------------------------------
#: ``fail(key, problem) -> exception``: how a data check reports a bad value
Fail = Callable[[str, str], Exception]


# plain data kinds in words, the first that matches (bool before int: a bool is an int)
_KINDS: tuple[tuple[type, str], ...] = ((bool, "a boolean"), (int, "an integer"),
                                        (float, "a number"), (str, "a string"),
                                        (list, "an array"), (Mapping, "a table"))


def type_name(value: Any) -> str:
    """The kind of a plain data value in words: ``"a string"``, ``"an array"``, ``"a table"``."""
    return next((words for kind, words in _KINDS if isinstance(value, kind)),
                type(value).__name__)


def data_table(value: Any, key: str, fail: Fail) -> Mapping[str, Any]:
    """``value`` if it is a table (mapping)."""
    if not isinstance(value, Mapping):
        raise fail(key, f"must be a table, got {type_name(value)}")
    return value


def data_keys(table: Mapping[str, Any], allowed: Sequence[str], key: str, fail: Fail) -> None:
    """Refuse any key of ``table`` not in ``allowed``, naming the valid ones."""
    for k in table:
        if k not in allowed:
            where = f"{key}.{k}" if key else str(k)
            raise fail(where, "unknown key; valid keys here: " + ", ".join(allowed))


def data_integer(value: Any, key: str, fail: Fail, minimum: int,
                 maximum: int | None = None) -> int:
    """An integer (a boolean or a number with a fraction is refused) in ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise fail(key, f"must be an integer >= {minimum}, got {type_name(value)}")
    if value < minimum:
        raise fail(key, f"must be an integer >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise fail(key, f"must be an integer in [{minimum}, {maximum}], got {value}")
    return int(value)


def data_number(value: Any, key: str, fail: Fail, *, positive: bool = False,
                minimum: float | None = None) -> float:
    """A finite number (integer or float; a boolean is refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(key, f"must be a number, got {type_name(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise fail(key, f"must be finite, got {value!r}")
    if positive and x <= 0:
        raise fail(key, f"must be > 0, got {value!r}")
    if minimum is not None and x < minimum:
        raise fail(key, f"must be >= {minimum}, got {value!r}")
    return x


def data_boolean(value: Any, key: str, fail: Fail) -> bool:
    """``true`` or ``false`` only."""
    return _data_kind(value, key, fail, bool, "true or false")


def data_string(value: Any, key: str, fail: Fail) -> str:
    """A string."""
    return _data_kind(value, key, fail, str, "a string")


def _data_kind(value: Any, key: str, fail: Fail, kind: type, words: str) -> Any:
    if not isinstance(value, kind):
        raise fail(key, f"must be {words}, got {type_name(value)}")
    return value


def data_array(value: Any, key: str, shape: tuple[int | None, ...], what: str,
               fail: Fail) -> np.ndarray:
    """Nested lists of numbers of the given shape (None: any length >= 1), as a float array."""

    def bad() -> Exception:
        return fail(key, f"must be {what}")

    def walk(v: Any, depth: int) -> None:
        if depth == len(shape):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise bad()
            return
        if not isinstance(v, list) or not v:
            raise bad()
        if shape[depth] is not None and len(v) != shape[depth]:
            raise bad()
        for item in v:
            walk(item, depth + 1)

    walk(value, 0)
    try:
        arr = np.array(value, dtype=float)
    except ValueError:  # ragged
        raise bad() from None
    if arr.ndim != len(shape):
        raise bad()
    if not np.all(np.isfinite(arr)):
        raise fail(key, "contains a non-finite number; all values must be finite")
    return arr
