"""The row and column reductions of gridkit._rows give numpy's bits, and the batched
max-min-angle triangulation gives what one polygon at a time gives."""

from __future__ import annotations

import numpy as np
import pytest

from gridkit._rows import (
    column_max,
    column_min,
    isin,
    row_max,
    row_norms,
    stable_argsort,
    unique,
)
from gridkit.grid import _best_triangulation, _best_triangulations


@pytest.mark.parametrize("d", [1, 2, 3, 4])
@pytest.mark.parametrize("scale", [1e-200, 1e-6, 1.0, 1e6, 1e150])
def test_row_norms_and_row_max_are_numpys_bits(d: int, scale: float) -> None:
    rng = np.random.default_rng(d)
    a = rng.standard_normal((5000, d)) * scale * np.exp(3 * rng.standard_normal((5000, 1)))
    with np.errstate(over="ignore"):                   # squares past 1e308 are inf in both
        assert np.array_equal(row_norms(a), np.linalg.norm(a, axis=-1))
    assert np.array_equal(row_max(a), a.max(axis=-1))
    stacked = a.reshape(50, 100, d)
    assert np.array_equal(row_norms(stacked), np.linalg.norm(stacked, axis=-1))
    assert np.array_equal(row_norms(np.arange(6).reshape(3, 2)), [1.0, np.hypot(2, 3),
                                                                  np.hypot(4, 5)])


@pytest.mark.parametrize("top", [1, 7, 80_000, 1 << 50])
@pytest.mark.parametrize("n", [0, 1, 2, 3, 1000, 30_000])
def test_stable_argsort_is_numpys_stable_argsort(n: int, top: int) -> None:
    rng = np.random.default_rng(n + top % 97)
    keys = rng.integers(0, top, n)                   # many ties for the small tops
    order = stable_argsort(keys)
    assert order.dtype == np.int64
    assert np.array_equal(order, np.argsort(keys, kind="stable"))
    if top < 1 << 31:                                # narrower keys give the same order
        assert np.array_equal(stable_argsort(keys.astype(np.int32)),
                              np.argsort(keys, kind="stable"))


@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.uint32, np.uint8, np.bool_])
@pytest.mark.parametrize("n", [0, 1, 2, 1000, 30_000])
def test_unique_and_isin_are_numpys(dtype: type, n: int) -> None:
    rng = np.random.default_rng(n + 3)
    top = 2 if dtype is np.bool_ else (200 if dtype is np.uint8 else 3 * n + 5)
    a = rng.integers(0, top, (n, 2)).astype(dtype)                # repeats, two columns
    b = rng.integers(0, top, n // 3 + 1).astype(np.int64)
    assert np.array_equal(unique(a), np.unique(a)) and unique(a).dtype == np.unique(a).dtype
    assert np.array_equal(isin(a, b), np.isin(a, b)) and isin(a, b).shape == a.shape
    assert np.array_equal(isin(b, a), np.isin(b, a))
    assert not isin(a, b[:0]).any() and isin(a[:0], b).shape == (0, 2)
    # signed against unsigned, negative values, and floats (numpy's own)
    c = rng.integers(-50, 50, n).astype(np.int32)
    assert np.array_equal(isin(c, a), np.isin(c, a))
    f = rng.random(n).round(1)
    assert np.array_equal(unique(f), np.unique(f))
    assert np.array_equal(isin(f, f[: n // 2]), np.isin(f, f[: n // 2]))


def test_column_min_and_max_are_numpys() -> None:
    rng = np.random.default_rng(7)
    a = rng.standard_normal((999, 2))
    assert np.array_equal(column_min(a), a.min(axis=0))
    assert np.array_equal(column_max(a), a.max(axis=0))
    a[17, 1] = np.nan
    assert np.isnan(column_min(a)[1]) and np.isnan(column_max(a)[1])
    assert column_min(a)[0] == a[:, 0].min()


def _polygon(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A star-shaped polygon of ``n`` nodes (counter-clockwise) on a bumpy surface."""
    angle = np.sort(rng.uniform(0, 2 * np.pi, n))
    radius = rng.uniform(0.4, 1.0, n)
    uv = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    xyz = np.column_stack([uv, 0.3 * np.sin(3 * uv[:, 0]) * uv[:, 1]])
    return uv, xyz


def test_polygons_triangulated_together_as_one_by_one() -> None:
    rng = np.random.default_rng(11)
    polygons = [_polygon(rng, n) for n in (5, 6, 5, 7, 8, 5, 6, 9)]
    forbidden: list[np.ndarray | None] = [None] * len(polygons)
    ban = np.zeros((6, 6), bool)
    ban[0, 3] = ban[3, 0] = True                       # one chord of the first hexagon
    forbidden[1] = ban
    together = _best_triangulations([p[0] for p in polygons], [p[1] for p in polygons],
                                    forbidden)
    for (uv, xyz), banned, found in zip(polygons, forbidden, together, strict=True):
        alone = _best_triangulation(uv, xyz, banned)
        assert found == alone
        quality, triangles, chords = found
        assert len(triangles) == uv.shape[0] - 2 and len(chords) == uv.shape[0] - 3
        assert quality > 0
    assert (0, 3) not in together[1][2] and (3, 0) not in together[1][2]
    # a degenerate polygon (all nodes on a line) has no admissible triangulation
    line = np.column_stack([np.linspace(0, 1, 5), np.zeros(5)])
    flat = _best_triangulations([line, polygons[0][0]],
                                [np.column_stack([line, np.zeros(5)]), polygons[0][1]])
    assert flat[0] is None and flat[1] == together[0]
