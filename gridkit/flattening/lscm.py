"""A global least-squares conformal map of a lattice (the comparison method, ``"lscm"``).

:func:`flatten_lattice` is the ``"lscm"`` entry of :data:`gridkit.flattening.METHODS`: every
lattice cell is cut into two triangles and the Cauchy-Riemann residuals of the piecewise-linear
map are minimised in one sparse least-squares solve, then the result is placed as the paper's
method places its own (centre node at the origin, +u along +x) and scaled to the same total area.
"""

from __future__ import annotations

import math

import numpy as np

from gridkit.errors import FlattenError
from gridkit.flattening._lattice import _cell_area_3d, _cell_area_flat, _norm

__all__ = ["flatten_lattice"]


def _lscm(xyz: np.ndarray) -> np.ndarray:
    """Least-squares conformal map of the lattice (two triangles per cell), scipy.sparse.

    Per triangle (in its own plane) the Cauchy-Riemann residuals ``U_x - V_y`` and
    ``U_y + V_x`` of the piecewise-linear map, weighted by sqrt(area), are minimised with two
    pinned nodes (which fixes only a similarity). The result is moved so the centre node is
    at the origin with the +u edge on +x (as the paper's method) and scaled so the total
    flat cell area equals the total 3D cell area.
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n1, m1 = xyz.shape[:2]
    count = n1 * m1
    index = np.arange(count).reshape(n1, m1)
    c00, c10 = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c11, c01 = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    tri = np.concatenate([np.column_stack([c00, c10, c11]), np.column_stack([c00, c11, c01])])
    points = xyz.reshape(-1, 3)
    p0, p1, p2 = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    len1 = _norm(e1)
    normal = np.cross(e1, e2)
    twice_area = _norm(normal)
    valid = (twice_area > 1e-14 * np.maximum(len1 * len1, 1e-300)) & (len1 > 0)
    tri, e1, e2, len1 = tri[valid], e1[valid], e2[valid], len1[valid]
    normal, twice_area = normal[valid], twice_area[valid]
    if tri.shape[0] == 0:
        raise FlattenError("the lattice has no non-degenerate triangle; the surface is "
                           "degenerate")
    x_axis = e1 / len1[:, None]
    y_axis = np.cross(normal / twice_area[:, None], x_axis)
    local = np.zeros((tri.shape[0], 3, 2))
    local[:, 1, 0] = len1
    local[:, 2, 0] = np.sum(e2 * x_axis, axis=1)
    local[:, 2, 1] = np.sum(e2 * y_axis, axis=1)
    opposite = local[:, [2, 0, 1]] - local[:, [1, 2, 0]]         # q_(k+2) - q_(k+1)
    gx = -opposite[..., 1] / twice_area[:, None]                 # grad of barycentric phi_k
    gy = opposite[..., 0] / twice_area[:, None]
    root = np.sqrt(0.5 * twice_area)[:, None]
    gx, gy = gx * root, gy * root
    rows_t = np.arange(tri.shape[0])
    r1, r2 = 2 * rows_t, 2 * rows_t + 1
    rows = np.concatenate([np.repeat(r1, 3), np.repeat(r1, 3), np.repeat(r2, 3),
                           np.repeat(r2, 3)])
    cols = np.concatenate([tri.ravel(), tri.ravel() + count, tri.ravel(), tri.ravel() + count])
    vals = np.concatenate([gx.ravel(), -gy.ravel(), gy.ravel(), gx.ravel()])
    n_rows = 2 * tri.shape[0]
    # nodes in no non-degenerate triangle (a collapsed edge such as a pole): one row each
    # ties them to the mean of their lattice neighbours, so the system stays regular
    lonely = np.setdiff1d(np.arange(count), tri.ravel())
    if lonely.size:
        li, lj = np.divmod(lonely, m1)
        extra_rows, extra_cols, extra_vals = [], [], []
        for k, (i, j) in enumerate(zip(li, lj, strict=True)):
            near = [index[a, b] for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
                    if 0 <= a < n1 and 0 <= b < m1]
            for shift in (0, count):                             # U row, then V row
                row = n_rows + 2 * k + (shift > 0)
                extra_rows += [row] * (len(near) + 1)
                extra_cols += [lonely[k] + shift] + [q + shift for q in near]
                extra_vals += [1.0] + [-1.0 / len(near)] * len(near)
        rows = np.concatenate([rows, extra_rows])
        cols = np.concatenate([cols, extra_cols])
        vals = np.concatenate([vals, extra_vals])
        n_rows += 2 * lonely.size
    matrix = sp.csr_matrix((vals, (rows, cols)), shape=(n_rows, 2 * count))
    j0 = (m1 - 1) // 2
    pins = np.array([index[0, j0], index[n1 - 1, j0]])
    pin_values = np.array([0.0, 1.0, 0.0, 0.0])                  # U(p0), U(p1), V(p0), V(p1)
    pin_cols = np.concatenate([pins, pins + count])
    free = np.ones(2 * count, dtype=bool)
    free[pin_cols] = False
    a_free = matrix[:, np.flatnonzero(free)]
    rhs = -(matrix[:, pin_cols] @ pin_values)
    normal_matrix = (a_free.T @ a_free).tocsc()
    solution = spsolve(normal_matrix, a_free.T @ rhs)
    if not np.isfinite(solution).all():
        raise FlattenError("the conformal solve failed (singular system); the lattice is "
                           "degenerate, try method='equal_area' or another resolution")
    full = np.empty(2 * count)
    full[free] = solution
    full[pin_cols] = pin_values
    flat = np.column_stack([full[:count], full[count:]]).reshape(n1, m1, 2)
    return _normalise_similarity(flat, xyz)


def _normalise_similarity(flat: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Centre node at the origin, its +u edge on +x, total flat area = total 3D area."""
    n1, m1 = flat.shape[:2]
    i0, j0 = (n1 - 1) // 2, (m1 - 1) // 2
    flat = flat - flat[i0, j0]
    if _cell_area_flat(flat).sum() < 0:
        flat = flat * np.array([1.0, -1.0])
    direction = flat[i0 + 1, j0]
    angle = math.atan2(direction[1], direction[0])
    c, s = math.cos(-angle), math.sin(-angle)
    flat = flat @ np.array([[c, s], [-s, c]])
    area_flat = _cell_area_flat(flat).sum()
    area_3d = _cell_area_3d(xyz).sum()
    if not area_flat > 0:
        raise FlattenError("the flat lattice has no area; the surface is degenerate")
    return flat * math.sqrt(area_3d / area_flat)


def flatten_lattice(xyz: np.ndarray, *, length_weight: float = 0.0) -> np.ndarray:
    """Flatten a lattice by a least-squares conformal map.

    Parameters
    ----------
    xyz : (N + 1, M + 1, 3) float
        Lattice nodes on the surface (m).
    length_weight : float
        Not used (the conformal map has no length regulariser); accepted so that every
        flattening method is called alike.

    Returns
    -------
    (N + 1, M + 1, 2) float
        The nodes in the flat plane (m), total cell area equal to the 3D lattice's.

    Examples
    --------
    >>> import numpy as np
    >>> x, y = np.mgrid[0:3, 0:3].astype(float)                    # a 2 x 2 lattice, 1 m cells
    >>> tilted = np.stack([x, y, 0.5 * x], axis=-1)                # on a plane tilted in x
    >>> flat = flatten_lattice(tilted)
    >>> (flat[2, 1] - flat[1, 1]).round(6), (flat[1, 2] - flat[1, 1]).round(6)   # unfolds exactly
    (array([1.118034, 0.      ]), array([0., 1.]))
    """
    return _lscm(xyz)
