"""Lattice geometry shared by the flattening methods and :class:`Flattening` (private)."""

from __future__ import annotations

import numpy as np

from gridkit._rows import row_norms


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z component of the cross product of 2D vectors, broadcast over leading axes."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _norm(a: np.ndarray) -> np.ndarray:
    """Euclidean norms over the last axis: ``np.sqrt(np.sum(a * a, axis=-1))``, bit for bit
    (the squares summed column by column, as numpy's reduction of a short row adds them)."""
    return row_norms(a)


def _cross3(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Components of the cross product of 3D vectors ``(..., 3)`` (as ``np.cross`` forms
    them, without its axis handling)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _triangle_area_3d(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Unsigned area of 3D triangles ``(..., 3)`` -> ``(...)``, m^2."""
    x, y, z = _cross3(b - a, c - a)
    return 0.5 * np.sqrt(x * x + y * y + z * z)


def _angle_3d(centre: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle ``a - centre - b`` in radians, ``(..., 3)`` -> ``(...)`` (robust atan2 form)."""
    ca, cb = a - centre, b - centre
    x, y, z = _cross3(ca, cb)
    dot = ca[..., 0] * cb[..., 0] + ca[..., 1] * cb[..., 1] + ca[..., 2] * cb[..., 2]  # np.sum's
    return np.arctan2(np.sqrt(x * x + y * y + z * z), dot)


def _cell_area_3d(xyz: np.ndarray) -> np.ndarray:
    """3D area of each lattice cell ``(N, M)``: the mean of its two triangulations."""
    p00, p10, p11, p01 = xyz[:-1, :-1], xyz[1:, :-1], xyz[1:, 1:], xyz[:-1, 1:]
    return 0.5 * (_triangle_area_3d(p00, p10, p11) + _triangle_area_3d(p00, p11, p01)
                  + _triangle_area_3d(p00, p10, p01) + _triangle_area_3d(p10, p11, p01))


def _cell_area_flat(flat: np.ndarray) -> np.ndarray:
    """Signed area of each flat cell ``(N, M)`` (shoelace of the quad 00-10-11-01)."""
    return 0.5 * _cross2(flat[1:, 1:] - flat[:-1, :-1], flat[:-1, 1:] - flat[1:, :-1])
