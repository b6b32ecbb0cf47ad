"""Row-wise reductions over a short last axis, and sorts and set tests of integers (private).

numpy reduces a ``(n, 2)`` or ``(n, 3)`` array along its last axis one short row at a time,
about 10 to 40 times slower than the same sums written as column arithmetic. The helpers
here give the same bits as the numpy reductions they replace (a sum of two or three terms
is added in the same order), so a caller may swap them in without moving any result.
The same holds for the integer helpers (:func:`stable_argsort`, :func:`unique`,
:func:`isin`): the same answers as numpy's, found by one sort.
"""

from __future__ import annotations

import numpy as np


def row_norms(a: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows of ``a (..., d)``: ``np.linalg.norm(a, axis=-1)``, bit for
    bit, for real ``a``.

    For ``d <= 3`` the squares are summed column by column, in the order numpy's reduction
    adds them (a reduction of fewer than eight terms is sequential); longer rows go to numpy.

    Parameters
    ----------
    a : (..., d) float

    Returns
    -------
    (...) float

    Examples
    --------
    >>> import numpy as np
    >>> row_norms(np.array([[3.0, 4.0], [1.0, 0.0]])).tolist()
    [5.0, 1.0]
    """
    a = np.asarray(a)
    d = a.shape[-1]
    if d > 3 or a.dtype.kind not in "fiu":
        return np.linalg.norm(a, axis=-1)
    if d == 0:
        return np.zeros(a.shape[:-1])
    x = a[..., 0].astype(float, copy=False)
    total = x * x
    for k in range(1, d):
        x = a[..., k].astype(float, copy=False)
        total = total + x * x
    return np.sqrt(total)


def row_max(a: np.ndarray) -> np.ndarray:
    """The largest entry of each row of ``a (..., d)``: ``a.max(axis=-1)`` (same values; a
    NaN in a row gives NaN, as numpy's does).

    Examples
    --------
    >>> import numpy as np
    >>> row_max(np.array([[3.0, 4.0], [1.0, 0.0]])).tolist()
    [4.0, 1.0]
    """
    a = np.asarray(a)
    d = a.shape[-1]
    if d == 0 or d > 3:
        return a.max(axis=-1)
    out = a[..., 0]
    for k in range(1, d):
        out = np.maximum(out, a[..., k])
    return out


def column_min(a: np.ndarray) -> np.ndarray:
    """The smallest entry of each column of ``a (n, d)``: ``a.min(axis=0)`` (same values),
    one contiguous reduction per column instead of numpy's pass over short rows.

    Examples
    --------
    >>> import numpy as np
    >>> column_min(np.array([[3.0, 4.0], [1.0, 5.0]])).tolist()
    [1.0, 4.0]
    """
    a = np.asarray(a)
    return np.array([a[:, k].min() for k in range(a.shape[1])], dtype=a.dtype)


def column_max(a: np.ndarray) -> np.ndarray:
    """The largest entry of each column of ``a (n, d)``: ``a.max(axis=0)`` (same values).

    Examples
    --------
    >>> import numpy as np
    >>> column_max(np.array([[3.0, 4.0], [1.0, 5.0]])).tolist()
    [3.0, 5.0]
    """
    a = np.asarray(a)
    return np.array([a[:, k].max() for k in range(a.shape[1])], dtype=a.dtype)


def stable_argsort(keys: np.ndarray) -> np.ndarray:
    """``np.argsort(keys, kind="stable")`` of non-negative integer ``keys (n,)``, index for
    index, by sorting values instead of indices.

    Each key is joined to its position (``key * n + i``: unique, so any sort orders them
    as the stable one does) and the values are sorted; numpy sorts ``n`` integers several
    times faster than it argsorts them stably. Keys too large for the joined value to fit
    an int64 go to numpy's stable argsort.

    Parameters
    ----------
    keys : (n,) int, >= 0

    Returns
    -------
    (n,) int64

    Examples
    --------
    >>> import numpy as np
    >>> stable_argsort(np.array([2, 0, 2, 1, 0])).tolist()
    [1, 4, 3, 0, 2]
    """
    keys = np.asarray(keys)
    n = keys.size
    if n < 2:
        return np.arange(n, dtype=np.int64)
    top = int(keys.max())
    if keys.dtype.kind not in "iu" or int(keys.min()) < 0 or (top + 1) * n >= 1 << 62:
        return np.argsort(keys, kind="stable")
    joined = keys.astype(np.int64) * n + np.arange(n, dtype=np.int64)
    joined.sort()
    return joined % n


def unique(a: np.ndarray) -> np.ndarray:
    """``np.unique(a)`` (the sorted distinct values of ``a``, flattened) for integer or
    boolean ``a``, the same array, by one sort; other dtypes go to numpy.

    numpy 2.3 and later find distinct values by a hash table before sorting them: measured
    here ten times slower than a sort at 1,000 to 100,000 integers (1.5 ms against 0.16 ms at
    10,000) and 55 times at six million (6.4 s against 0.11 s, most of the relaxation's
    set-up on the 1M-node stadium).

    Parameters
    ----------
    a : array_like of int or bool, any shape

    Returns
    -------
    (k,) sorted distinct values, ``a``'s dtype

    Examples
    --------
    >>> import numpy as np
    >>> unique(np.array([[3, 1], [3, 2]])).tolist()
    [1, 2, 3]
    """
    a = np.asarray(a)
    if a.dtype.kind not in "biu":
        return np.unique(a)
    values = np.sort(a, axis=None)
    if values.size < 2:
        return values
    first = np.empty(values.size, bool)
    first[0] = True
    np.not_equal(values[1:], values[:-1], out=first[1:])
    return values[first]


def isin(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.isin(a, b)``: which entries of ``a`` are among those of ``b`` (``a``'s shape), for
    integer or boolean arrays by a binary search in ``b``'s distinct values
    (:func:`unique`: numpy's own test finds them by its hash table); other dtypes go to numpy.

    Parameters
    ----------
    a : array_like of int or bool, any shape
    b : array_like of int or bool, any shape

    Returns
    -------
    bool array of ``a``'s shape

    Examples
    --------
    >>> import numpy as np
    >>> isin(np.array([[4, 1], [2, 7]]), np.array([7, 2, 2])).tolist()
    [[False, False], [True, True]]
    """
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind not in "biu" or b.dtype.kind not in "biu":
        return np.isin(a, b)
    values = unique(b)
    if a.size == 0 or values.size == 0:
        return np.zeros(a.shape, bool)
    if a.dtype != values.dtype:  # compare in one integer type that holds both
        common = np.promote_types(a.dtype, values.dtype)
        if common.kind == "f":  # uint64 with a signed type: numpy's test
            return np.isin(a, b)
        a, values = a.astype(common, copy=False), values.astype(common, copy=False)
    at = np.searchsorted(values, a)
    np.minimum(at, values.size - 1, out=at)
    return values.take(at) == a
