"""Lattice geometry shared by the flattening methods and :class:`Flattening` (private)."""

from __future__ import annotations

import numpy as np


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z component of the cross product of 2D vectors, broadcast over leading axes."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(a * a, axis=-1))


def _triangle_area_3d(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Unsigned area of 3D triangles ``(..., 3)`` -> ``(...)``, m^2."""
    return 0.5 * _norm(np.cross(b - a, c - a))


def _angle_3d(centre: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle ``a - centre - b`` in radians, ``(..., 3)`` -> ``(...)`` (robust atan2 form)."""
    ca, cb = a - centre, b - centre
    return np.arctan2(_norm(np.cross(ca, cb)), np.sum(ca * cb, axis=-1))


def _cell_area_3d(xyz: np.ndarray) -> np.ndarray:
    """3D area of each lattice cell ``(N, M)``: the mean of its two triangulations."""
    p00, p10, p11, p01 = xyz[:-1, :-1], xyz[1:, :-1], xyz[1:, 1:], xyz[:-1, 1:]
    return 0.5 * (_triangle_area_3d(p00, p10, p11) + _triangle_area_3d(p00, p11, p01)
                  + _triangle_area_3d(p00, p10, p01) + _triangle_area_3d(p10, p11, p01))


def _cell_area_flat(flat: np.ndarray) -> np.ndarray:
    """Signed area of each flat cell ``(N, M)`` (shoelace of the quad 00-10-11-01)."""
    return 0.5 * _cross2(flat[1:, 1:] - flat[:-1, :-1], flat[:-1, 1:] - flat[1:, :-1])
