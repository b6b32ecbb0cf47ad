"""Equal-area flattening of a NURBS surface and the maps between uv and the flat plane.

The paper (section "Surface flattening", eqs 6-11, Figs 9-12) divides the full parameter
domain into an ``N x M`` lattice, maps it onto the surface, and unfolds the resulting quad
mesh into the plane by the *rule of identical area*, sweeping outwards from a flattening
centre at the middle of the lattice. :func:`flatten` does exactly that (``method="equal_area"``)
and, for comparison, a global least-squares conformal map (``method="lscm"``). The result is a
:class:`Flattening`: the flat lattice plus exact, vectorised maps ``uv -> flat`` (bilinear in a
lattice cell) and ``flat -> uv`` (its inverse), the trimming loops in the plane, and the
distortion measures of ``shared/reference/metrics.md``.

Lattice indices
---------------
``xyz[i, j]`` and ``flat[i, j]`` belong to ``(u[i], v[j])``, ``i = 0..N``, ``j = 0..M``. The
flattening centre is ``(i0, j0) = (N // 2, M // 2)``. For a node ``(i, j)`` write
``a = |i - i0|``, ``b = |j - j0|`` and ``(si, sj)`` for the signs of ``i - i0`` and ``j - j0``:
the node's region is the quadrant ``(si, sj)``, and its *inner neighbours* are
``Ni = (i - si, j)``, ``Nj = (i, j - sj)`` and the inner diagonal ``D = (i - si, j - sj)``.

Where the paper is vague (which triangles a later node uses, how a degenerate solve is
resolved, where the four regions meet) the choices are documented at the code that makes
them; the short version is in :func:`_equal_area`.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from gridkit.errors import FlattenError

__all__ = ["Flattening", "flatten", "METHODS", "default_resolution"]

METHODS = ("equal_area", "lscm")

#: smallest and largest accepted number of lattice cells per side
MIN_CELLS = 2
MAX_CELLS = 2000
#: the default lattice has about DEFAULT_CELLS cells per side on a square-ish surface,
#: each side clamped to DEFAULT_RANGE
DEFAULT_CELLS = 64
DEFAULT_RANGE = (10, 200)
#: weight of the length-preserving regulariser in the identical-area solve (see _solve_nodes)
LENGTH_WEIGHT = 1e-2

_TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------------------------------
# small vector helpers
# ----------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------
# input handling
# ----------------------------------------------------------------------------------------
def _split_surface(surface: Any) -> tuple[Any, Any]:
    """Return ``(nurbs_surface, trimmed_or_None)`` for a NurbsSurface or TrimmedSurface."""
    if hasattr(surface, "surface") and hasattr(surface, "loops") and hasattr(surface, "loop_uv"):
        trimmed, base = surface, surface.surface
    else:
        trimmed, base = None, surface
    if not (hasattr(base, "evaluate_grid") and hasattr(base, "domain")):
        raise FlattenError(f"surface must be a NurbsSurface or a TrimmedSurface, got "
                           f"{type(surface).__name__}")
    return base, trimmed


def _domain(surface: Any) -> tuple[float, float, float, float]:
    try:
        (u0, u1), (v0, v1) = surface.domain
        u0, u1, v0, v1 = float(u0), float(u1), float(v0), float(v1)
    except (TypeError, ValueError) as exc:
        raise FlattenError(f"surface.domain must be ((u0, u1), (v0, v1)), got "
                           f"{surface.domain!r}") from exc
    if not (np.isfinite([u0, u1, v0, v1]).all() and u1 > u0 and v1 > v0):
        raise FlattenError(f"surface domain must be finite with u0 < u1 and v0 < v1, got "
                           f"(({u0}, {u1}), ({v0}, {v1}))")
    return u0, u1, v0, v1


def _grid(surface: Any, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    xyz = np.asarray(surface.evaluate_grid(u, v), dtype=float)
    if xyz.shape != (u.size, v.size, 3):
        raise FlattenError(f"surface.evaluate_grid returned shape {xyz.shape}, expected "
                           f"{(u.size, v.size, 3)}")
    if not np.isfinite(xyz).all():
        raise FlattenError("the surface evaluates to NaN or inf on the flattening lattice")
    return xyz


def _polyline_length(points: np.ndarray) -> np.ndarray:
    """Lengths of polylines ``(..., k, 3)`` along their second-last axis."""
    return _norm(np.diff(points, axis=-2)).sum(axis=-1)


def default_resolution(surface: Any) -> tuple[int, int]:
    """The default lattice ``(N, M)`` for a surface: cells roughly square in 3D.

    Following the paper ("on the basis of a relationship between surface adjacent boundary
    lengths"), ``Lu`` is the mean length of the iso-curves ``v = v0``, ``v = v1`` and the middle
    iso-curve ``v = (v0 + v1) / 2`` (the middle one keeps a collapsed edge, such as a pole, from
    spoiling the ratio), ``Lv`` likewise along v. Then ``N / M = Lu / Lv`` with ``N * M`` about
    ``DEFAULT_CELLS ** 2``, each side rounded and clamped to ``DEFAULT_RANGE`` (10..200).

    Parameters
    ----------
    surface : NurbsSurface or TrimmedSurface

    Returns
    -------
    (N, M) : tuple of int
        Cells along u and along v.
    """
    base, _ = _split_surface(surface)
    u0, u1, v0, v1 = _domain(base)
    t = np.linspace(0.0, 1.0, 129)
    u, v = u0 + t * (u1 - u0), v0 + t * (v1 - v0)
    along_u = _grid(base, u, np.array([v0, 0.5 * (v0 + v1), v1]))  # (129, 3, 3)
    along_v = _grid(base, np.array([u0, 0.5 * (u0 + u1), u1]), v)  # (3, 129, 3)
    length_u = float(_polyline_length(np.swapaxes(along_u, 0, 1)).mean())
    length_v = float(_polyline_length(along_v).mean())
    if not (length_u > 0.0 and length_v > 0.0):
        raise FlattenError(f"surface is degenerate: iso-curve lengths along u {length_u:g} m "
                           f"and along v {length_v:g} m must both be positive")
    ratio = math.sqrt(length_u / length_v)
    lo, hi = DEFAULT_RANGE
    n = int(min(max(round(DEFAULT_CELLS * ratio), lo), hi))
    m = int(min(max(round(DEFAULT_CELLS / ratio), lo), hi))
    return n, m


def _as_resolution(resolution: Any) -> tuple[int, int]:
    valid = f"a pair (N, M) of integers with {MIN_CELLS} <= N, M <= {MAX_CELLS} cells per side"
    if isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        resolution = (resolution, resolution)
    try:
        pair = tuple(resolution)
    except TypeError:
        raise FlattenError(f"resolution must be {valid}, got {resolution!r}") from None
    if len(pair) != 2 or any(isinstance(x, bool) for x in pair):
        raise FlattenError(f"resolution must be {valid}, got {resolution!r}")
    try:
        n, m = (operator.index(x) for x in pair)
    except TypeError:
        raise FlattenError(f"resolution must be {valid}, got {resolution!r}") from None
    if not (MIN_CELLS <= n <= MAX_CELLS and MIN_CELLS <= m <= MAX_CELLS):
        raise FlattenError(f"resolution must be {valid}, got ({n}, {m})")
    return int(n), int(m)


def _as_points(xy: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(xy, dtype=float)
    except (TypeError, ValueError):
        raise FlattenError(f"{name} must be a (k, 2) array of floats") from None
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise FlattenError(f"{name} must have shape (k, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise FlattenError(f"{name} contains NaN or inf; all coordinates must be finite")
    return arr


# ----------------------------------------------------------------------------------------
# the paper's flattening: eqs (6)-(11)
# ----------------------------------------------------------------------------------------
def _place_centre(xyz: np.ndarray, flat: np.ndarray, i0: int, j0: int) -> None:
    """Flatten the centre A0 and its edge neighbours A1..A4 (eqs 6-9), in place.

    ``A1 = (i0+1, j0)``, ``A2 = (i0, j0+1)``, ``A3 = (i0-1, j0)``, ``A4 = (i0, j0-1)``, i.e.
    counter-clockwise in uv. ``a0`` is the origin and ``a1`` lies on the +x axis, so +u maps
    to +x and the flat lattice has the orientation of uv.
    """
    ring = [(i0 + 1, j0), (i0, j0 + 1), (i0 - 1, j0), (i0, j0 - 1)]
    a0_3d = xyz[i0, j0]
    points = np.array([xyz[p] for p in ring])                   # A1..A4, (4, 3)
    following = np.roll(points, -1, axis=0)                     # A2, A3, A4, A1
    length = _norm(points - a0_3d)                              # |A0 Ai|
    alpha = _angle_3d(a0_3d, points, following)                 # angle A_i A0 A_(i+1)
    gamma = _TWO_PI - alpha.sum()                               # eq (6)
    # a degenerate ring (all angles 0) gives NaN here; it is detected and reported just below
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = alpha + gamma * alpha / alpha.sum()              # eq (7)
        pair = length * np.roll(length, -1)                     # |A0 Ai| |A0 A(i+1)|
        area_3d = np.sum(pair * np.sin(alpha))                  # eq (9), left side
        area_flat = np.sum(pair * np.sin(beta))                 # eq (9), right side / t^2
    if not (np.all(length > 0.0) and area_3d > 0.0 and area_flat > 0.0):
        raise FlattenError(f"degenerate lattice at the flattening centre (node ({i0}, {j0})): "
                           f"its four neighbours must be distinct points spanning an area; "
                           f"try another resolution")
    t = math.sqrt(area_3d / area_flat)                          # eq (9) solved for t
    direction = np.concatenate([[0.0], np.cumsum(beta[:3])])    # a1 on +x, then beta_1..3
    radius = t * length                                         # eq (8): |a0 ai| = t |A0 Ai|
    flat[i0, j0] = 0.0
    for (i, j), r, phi in zip(ring, radius, direction, strict=True):
        flat[i, j] = (r * math.cos(phi), r * math.sin(phi))


def _place_axis_nodes(xyz: np.ndarray, flat: np.ndarray, node: np.ndarray, centre: np.ndarray,
                      back: np.ndarray, side1: np.ndarray, side2: np.ndarray) -> None:
    """Place nodes on the four half-axes through A0 beyond the first ring (vectorised).

    Choice (the paper says only that A1 "can then be used as a center to flatten its
    surrounding points according to the same principle"): the new node R is the outward edge
    neighbour of an already flattened axis node C, whose other three edge neighbours (``back``
    towards A0 and the two ``side`` nodes across the axis) are flat. As at A0, R is placed from
    C by an angle and a length:

    - the flat angle around c left over by the two fixed angles (side1-c-back, back-c-side2) is
      shared between the two new angles side1-c-r and r-c-side2 in proportion to their 3D
      angles: eq (7) applied to the angles that are still free;
    - ``|cr| = t |CR|`` with ``t`` such that the two new triangles c-side1-r and c-r-side2 keep
      the sum of their 3D areas: eqs (8)-(9) with one free edge. If that is degenerate (a new
      angle of pi or more) the 3D length ``|CR|`` is kept.

    All index arguments are ``(k, 2)`` integer arrays.
    """
    def at(grid: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return grid[idx[:, 0], idx[:, 1]]

    c3, r3, s13, s23 = at(xyz, centre), at(xyz, node), at(xyz, side1), at(xyz, side2)
    c, b, s1, s2 = at(flat, centre), at(flat, back), at(flat, side1), at(flat, side2)
    alpha1 = _angle_3d(c3, s13, r3)                              # 3D angle side1-C-R
    alpha2 = _angle_3d(c3, r3, s23)                              # 3D angle R-C-side2
    psi1 = np.arctan2(s1[:, 1] - c[:, 1], s1[:, 0] - c[:, 0])
    psi2 = np.arctan2(s2[:, 1] - c[:, 1], s2[:, 0] - c[:, 0])
    psib = np.arctan2(b[:, 1] - c[:, 1], b[:, 0] - c[:, 0])
    ccw_2 = np.mod(psi2 - psi1, _TWO_PI)                         # side1 -> side2 counter-clockwise
    ccw_b = np.mod(psib - psi1, _TWO_PI)
    # the free arc is the one from side1 to side2 that does not contain 'back'
    turn = np.where(ccw_b > ccw_2, 1.0, -1.0)
    free = np.where(turn > 0, ccw_2, _TWO_PI - ccw_2)            # flat angle left for R
    share = alpha1 / np.maximum(alpha1 + alpha2, 1e-300)
    beta1, beta2 = free * share, free * (1.0 - share)  # rule of eq 7, free angles only
    phi = psi1 + turn * beta1
    area_3d = _triangle_area_3d(c3, s13, r3) + _triangle_area_3d(c3, r3, s23)
    per_length = 0.5 * (_norm(s1 - c) * np.sin(beta1) + _norm(s2 - c) * np.sin(beta2))
    length_3d = _norm(r3 - c3)
    ok = (per_length > 1e-12 * np.maximum(_norm(s1 - c) + _norm(s2 - c), 1e-300)) & (area_3d > 0)
    radius = np.where(ok, area_3d / np.where(ok, per_length, 1.0), length_3d)  # as eqs 8-9
    flat[node[:, 0], node[:, 1]] = c + radius[:, None] * np.column_stack([np.cos(phi),
                                                                          np.sin(phi)])


def _solve_nodes(xyz: np.ndarray, flat: np.ndarray, node: np.ndarray, inner_i: np.ndarray,
                 inner_j: np.ndarray, diag: np.ndarray,
                 length_weight: float = LENGTH_WEIGHT) -> np.ndarray:
    """Identical-area placement of nodes from their three flat inner neighbours (eqs 10-11).

    For a node P with flat inner neighbours ``Ni``, ``Nj`` and inner diagonal ``D`` the three
    triangles are D-Ni-P, D-Nj-P and Ni-Nj-P: for a5 these are exactly the paper's
    A0A2A5, A0A1A5 and A1A2A5 (A0 = D, A1 = Nj, A2 = Ni), and every later node uses the same
    three triangles of the quad it closes (choice: the paper leaves the later triangles open).

    Choices that make the 2x2 solve well posed and fold-free:

    - **signed areas.** ``S_i`` is the signed flat area with the sign the triangle has in the
      (unfolded) uv lattice, so ``S_i = E_i`` can only be met on the correct side: the
      minimiser never mirrors P across a base line. Each ``S_i`` is then linear in P and
      eq (11) is a 2x2 linear system.
    - **a small length-preserving regulariser.** ``length_weight * A * (|p - q| - L) / L'``
      for the two edges P-Ni, P-Nj (``L`` the 3D edge length, ``A = E_1 + E_2`` the 3D cell
      area, ``L' = max(L, sqrt(A))``: a relative length error in units of area for a long
      edge, so a needle cell is not dominated by it, and an absolute one for a short or
      collapsed edge) is added to the least squares. It does not matter where the area rows
      determine P (for a developable surface both terms vanish together) and makes the
      solve regular where they do not (a collapsed cell, or base lines D-Ni and D-Nj that
      are parallel). Gauss-Newton from the parallelogram completion ``ni + nj - d``.
    - **convexity guard.** If the new flat cell D-Nj-P-Ni is not strictly convex (its bilinear
      map would fold), P is moved back towards the parallelogram completion (halving the
      step) until it is (where the parallelogram itself is convex, see _convexity_guard).

    All index arguments are ``(k, 2)`` integer arrays. Returns the flat points ``(k, 2)``
    (also written into ``flat``).
    """
    def at(grid: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return grid[idx[:, 0], idx[:, 1]]

    p3, ni3, nj3, d3 = at(xyz, node), at(xyz, inner_i), at(xyz, inner_j), at(xyz, diag)
    ni, nj, d = at(flat, inner_i), at(flat, inner_j), at(flat, diag)
    # triangle (q1, q2, P): E from 3D, sign from the uv lattice (index space)
    q1 = np.stack([d, d, ni], axis=1)                            # (k, 3, 2)
    q2 = np.stack([ni, nj, nj], axis=1)
    area_3d = np.stack([_triangle_area_3d(d3, ni3, p3), _triangle_area_3d(d3, nj3, p3),
                        _triangle_area_3d(ni3, nj3, p3)], axis=1)  # E_1..E_3
    idx_q1 = np.stack([diag, diag, inner_i], axis=1).astype(float)
    idx_q2 = np.stack([inner_i, inner_j, inner_j], axis=1).astype(float)
    sign = np.sign(_cross2(idx_q2 - idx_q1, node[:, None, :].astype(float) - idx_q1))
    target = sign * area_3d
    # S_i = 0.5 cross(q2 - q1, p - q1) = grad_i . p + offset_i  (linear in p)
    edge = q2 - q1
    grad = 0.5 * np.stack([-edge[..., 1], edge[..., 0]], axis=-1)  # (k, 3, 2)
    offset = -np.sum(grad * q1, axis=-1)                         # (k, 3)
    length_3d = np.stack([_norm(p3 - ni3), _norm(p3 - nj3)], axis=1)  # (k, 2)
    cell_size = np.sqrt(area_3d[:, 0] + area_3d[:, 1])[:, None]
    safe_length = np.maximum(np.maximum(length_3d, cell_size), 1e-300)
    cell_area = cell_size * cell_size                               # (k, 1)
    ends = np.stack([ni, nj], axis=1)                            # (k, 2, 2)
    guess = ni + nj - d
    p = guess.copy()
    scale = np.maximum(_norm(ni - d) + _norm(nj - d), 1e-300)
    for _ in range(8):
        area_res = np.sum(grad * p[:, None, :], axis=-1) + offset - target   # S_i - E_i
        diff = p[:, None, :] - ends                              # (k, 2, 2)
        dist = np.maximum(_norm(diff), 1e-300)
        weight = length_weight * cell_area / safe_length
        len_res = weight * (dist - length_3d)
        len_jac = (weight / dist)[..., None] * diff              # (k, 2, 2)
        jac = np.concatenate([grad, len_jac], axis=1)            # (k, 5, 2)
        res = np.concatenate([area_res, len_res], axis=1)        # (k, 5)
        # eq (10): Delta S = sum (S_i - E_i)^2 (+ regulariser); eq (11): grad Delta S = 0,
        # solved by Gauss-Newton (exact in one step when length_weight == 0)
        jtj = np.einsum("kra,krb->kab", jac, jac)
        jtr = np.einsum("kra,kr->ka", jac, res)
        det = jtj[:, 0, 0] * jtj[:, 1, 1] - jtj[:, 0, 1] * jtj[:, 1, 0]
        good = np.abs(det) > 1e-30 * np.maximum(jtj[:, 0, 0] * jtj[:, 1, 1], 1e-300)
        det = np.where(good, det, 1.0)
        step_x = -(jtj[:, 1, 1] * jtr[:, 0] - jtj[:, 0, 1] * jtr[:, 1]) / det
        step_y = -(jtj[:, 0, 0] * jtr[:, 1] - jtj[:, 1, 0] * jtr[:, 0]) / det
        step = np.where(good[:, None], np.column_stack([step_x, step_y]), 0.0)
        p = p + step
        if np.all(_norm(step) <= 1e-13 * scale):
            break
    p = _convexity_guard(p, guess, d, ni, nj, sign[:, 1])
    flat[node[:, 0], node[:, 1]] = p
    return p


def _convex(p: np.ndarray, d: np.ndarray, ni: np.ndarray, nj: np.ndarray,
            orientation: np.ndarray) -> np.ndarray:
    """True where the cell D-Nj-P-Ni (orientation sign ``orientation``) is strictly convex."""
    ring = [d, nj, p, ni]
    size = (_norm(nj - d) + _norm(ni - d)) ** 2
    ok = np.ones(len(p), dtype=bool)
    for k in range(4):
        turn = _cross2(ring[k] - ring[k - 1], ring[(k + 1) % 4] - ring[k])
        ok &= orientation * turn > 1e-12 * size
    return ok


def _convexity_guard(p: np.ndarray, guess: np.ndarray, d: np.ndarray, ni: np.ndarray,
                     nj: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """Move non-convex solutions back towards the parallelogram completion ``guess``.

    Only where that helps: if the guess itself is not convex (the inner neighbours are
    already degenerate, e.g. collinear) no position of P makes the cell convex, and the
    solve's answer is kept.
    """
    bad = ~_convex(p, d, ni, nj, orientation)
    if bad.any():
        bad &= _convex(guess, d, ni, nj, orientation)
    if not bad.any():
        return p
    p = p.copy()
    for _ in range(40):
        p[bad] = guess[bad] + 0.5 * (p[bad] - guess[bad])
        bad &= ~_convex(p, d, ni, nj, orientation)
        if not bad.any():
            break
    p[bad] = guess[bad]
    return p


def _schedule(n: int, m: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fronts of the outward sweep: per step ``(axis_nodes (k, 2), area_nodes (l, 2))``.

    Step ``s`` (2, 3, ...) first places the half-axis nodes at distance ``a = s - 1 >= 2`` from
    A0, then every node with ``a + b = s``, ``a, b >= 1``. Each node depends only on nodes of
    earlier steps (or, for area nodes, on the axis nodes of its own step), so a whole front is
    solved at once. The result is identical to the paper's sequential order (Fig 11: each
    region row by row and column by column outward from A0), which
    :func:`_sequential_order` produces and the tests compare against.
    """
    i0, j0 = n // 2, m // 2
    steps = []
    for s in range(2, n + m + 1):
        a = s - 1
        axis = [(i0 + a, j0), (i0 - a, j0), (i0, j0 + a), (i0, j0 - a)] if a >= 2 else []
        axis = [(i, j) for i, j in axis if 0 <= i <= n and 0 <= j <= m]
        a_vals = np.arange(1, s)
        b_vals = s - a_vals
        nodes = []
        for si in (1, -1):
            for sj in (1, -1):
                i, j = i0 + si * a_vals, j0 + sj * b_vals
                keep = (i >= 0) & (i <= n) & (j >= 0) & (j <= m)
                nodes.append(np.column_stack([i[keep], j[keep]]))
        area = np.concatenate(nodes).astype(np.intp)
        if not axis and area.size == 0:
            continue
        steps.append((np.array(axis, dtype=np.intp).reshape(-1, 2), area))
    return steps


def _axis_neighbours(node: np.ndarray, i0: int, j0: int) -> tuple[np.ndarray, ...]:
    """``(centre, back, side1, side2)`` for half-axis nodes ``(k, 2)``."""
    out = []
    for i, j in node:
        if j == j0:                        # on the u axis through A0
            si = 1 if i > i0 else -1
            out.append(((i - si, j), (i - 2 * si, j), (i - si, j + 1), (i - si, j - 1)))
        else:                              # on the v axis through A0
            sj = 1 if j > j0 else -1
            out.append(((i, j - sj), (i, j - 2 * sj), (i + 1, j - sj), (i - 1, j - sj)))
    arr = np.array(out, dtype=np.intp).reshape(-1, 4, 2)
    return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]


def _area_neighbours(node: np.ndarray, i0: int, j0: int) -> tuple[np.ndarray, ...]:
    """``(inner_i, inner_j, diag)`` for off-axis nodes ``(k, 2)``."""
    si = np.sign(node[:, 0] - i0)[:, None] * np.array([1, 0])
    sj = np.sign(node[:, 1] - j0)[:, None] * np.array([0, 1])
    return node - si, node - sj, node - si - sj


def _equal_area(xyz: np.ndarray, length_weight: float = LENGTH_WEIGHT) -> np.ndarray:
    """The paper's flattening of a lattice ``xyz (N+1, M+1, 3)`` -> ``flat (N+1, M+1, 2)``.

    1. A0 = ``(N // 2, M // 2)`` goes to the origin, A1..A4 by eqs (6)-(9)
       (:func:`_place_centre`).
    2. Nodes on the four half-axes through A0 are placed from their inner axis neighbour used
       as a centre, by the same angle-sharing and area rule (:func:`_place_axis_nodes`).
    3. Every other node (a5..a8 first) by minimising the squared area change of its three
       triangles with its flat inner neighbours, eqs (10)-(11) (:func:`_solve_nodes`).

    The four regions are swept outwards together, one front at a time (:func:`_schedule`).
    """
    n, m = xyz.shape[0] - 1, xyz.shape[1] - 1
    i0, j0 = n // 2, m // 2
    flat = np.full((n + 1, m + 1, 2), np.nan)
    _place_centre(xyz, flat, i0, j0)
    for axis, area in _schedule(n, m):
        if len(axis):
            _place_axis_nodes(xyz, flat, axis, *_axis_neighbours(axis, i0, j0))
        if len(area):
            _solve_nodes(xyz, flat, area, *_area_neighbours(area, i0, j0), length_weight)
    return flat


def _sequential_order(n: int, m: int) -> list[tuple[int, int]]:
    """The paper's node order (Fig 11), one node at a time, for checking the fronts.

    After A0..A8: the half-axes grow one node at a time, each followed by its two diagonal
    neighbours across the axis (A1 used as a centre flattens its surrounding points); then each
    region (+u+v, -u+v, -u-v, +u-v) is filled row by row outward from A0, each row traversed
    along u away from the v axis.
    """
    i0, j0 = n // 2, m // 2
    order = [(i0 + si, j0 + sj) for si, sj in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    for a in range(2, max(n, m) + 1):
        for si, sj, along_u in ((1, 0, True), (0, 1, False), (-1, 0, True), (0, -1, False)):
            i, j = i0 + si * a, j0 + sj * a
            if not (0 <= i <= n and 0 <= j <= m):
                continue
            order.append((i, j))
            order.extend([(i, j0 + 1), (i, j0 - 1)] if along_u else [(i0 + 1, j), (i0 - 1, j)])
    for si, sj in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        b = 2
        while 0 <= j0 + sj * b <= m:
            a = 2
            while 0 <= i0 + si * a <= n:
                order.append((i0 + si * a, j0 + sj * b))
                a += 1
            b += 1
    return order


def _equal_area_sequential(xyz: np.ndarray, length_weight: float = LENGTH_WEIGHT) -> np.ndarray:
    """Reference: :func:`_equal_area` one node at a time in the paper's order (slow)."""
    n, m = xyz.shape[0] - 1, xyz.shape[1] - 1
    i0, j0 = n // 2, m // 2
    flat = np.full((n + 1, m + 1, 2), np.nan)
    _place_centre(xyz, flat, i0, j0)
    for node in _sequential_order(n, m):
        one = np.array([node], dtype=np.intp)
        if node[0] == i0 or node[1] == j0:
            _place_axis_nodes(xyz, flat, one, *_axis_neighbours(one, i0, j0))
        else:
            _solve_nodes(xyz, flat, one, *_area_neighbours(one, i0, j0), length_weight)
    return flat


# ----------------------------------------------------------------------------------------
# the global comparison: least-squares conformal map
# ----------------------------------------------------------------------------------------
def _cell_area_3d(xyz: np.ndarray) -> np.ndarray:
    """3D area of each lattice cell ``(N, M)``: the mean of its two triangulations."""
    p00, p10, p11, p01 = xyz[:-1, :-1], xyz[1:, :-1], xyz[1:, 1:], xyz[:-1, 1:]
    return 0.5 * (_triangle_area_3d(p00, p10, p11) + _triangle_area_3d(p00, p11, p01)
                  + _triangle_area_3d(p00, p10, p01) + _triangle_area_3d(p10, p11, p01))


def _cell_area_flat(flat: np.ndarray) -> np.ndarray:
    """Signed area of each flat cell ``(N, M)`` (shoelace of the quad 00-10-11-01)."""
    return 0.5 * _cross2(flat[1:, 1:] - flat[:-1, :-1], flat[:-1, 1:] - flat[1:, :-1])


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


# ----------------------------------------------------------------------------------------
# the inverse map: cell location + inverse bilinear
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _CellIndex:
    """A uniform bucket grid over the flat cells' bounding boxes (CSR lists of cells)."""

    origin: np.ndarray          # (2,) lower-left corner of the bucket grid
    size: np.ndarray            # (2,) bucket width and height
    shape: tuple[int, int]      # buckets along x and along y
    start: np.ndarray           # (buckets + 1,) CSR offsets
    cells: np.ndarray           # cell ids (flattened i * M + j), grouped by bucket


def _build_index(corners: np.ndarray) -> _CellIndex:
    """Index of cells ``corners (C, 4, 2)`` (00, 10, 11, 01)."""
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    pad = 1e-9 * np.maximum(hi - lo, 1e-300).max(axis=1, keepdims=True)
    lo, hi = lo - pad, hi + pad
    origin, top = lo.min(axis=0), hi.max(axis=0)
    extent = np.maximum(top - origin, 1e-300)
    ncell = corners.shape[0]
    gx = max(1, int(math.ceil(math.sqrt(ncell * extent[0] / extent[1]))))
    gy = max(1, int(math.ceil(ncell / gx)))
    gx, gy = min(gx, 4 * ncell), min(gy, 4 * ncell)
    size = extent / np.array([gx, gy])
    ix0, iy0 = _bucket(lo, origin, size, (gx, gy)).T
    ix1, iy1 = _bucket(hi, origin, size, (gx, gy)).T
    wx, wy = ix1 - ix0 + 1, iy1 - iy0 + 1
    counts = wx * wy
    owner = np.repeat(np.arange(ncell), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    bucket = (iy0[owner] + local // wx[owner]) * gx + ix0[owner] + local % wx[owner]
    order = np.argsort(bucket, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(bucket, minlength=gx * gy))])
    return _CellIndex(origin, size, (gx, gy), start, owner[order])


def _bucket(points: np.ndarray, origin: np.ndarray, size: np.ndarray,
            shape: tuple[int, int]) -> np.ndarray:
    cell = np.floor((points - origin) / size).astype(np.intp)
    return np.clip(cell, 0, np.array(shape) - 1)


def _inverse_bilinear(corners: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``bilinear(corners, s, t) = x`` for ``(s, t)``; corners ``(k, 4, 2)``, x ``(k, 2)``.

    Closed form (a quadratic in s, the root nearest [0, 1]) followed by two Newton steps on
    the full 2x2 system for full precision. Returns ``(st (k, 2), violation (k,))`` where
    ``violation`` is how far ``(s, t)`` lies outside the unit square (inf if unsolved).
    """
    p00, p10, p11, p01 = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    e, f, g, h = p10 - p00, p01 - p00, p11 - p10 - p01 + p00, x - p00
    a2 = _cross2(e, g)
    a1 = _cross2(e, f) - _cross2(h, g)
    a0 = -_cross2(h, f)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        root = np.sqrt(np.maximum(a1 * a1 - 4.0 * a2 * a0, 0.0))
        q = -0.5 * (a1 + np.where(a1 >= 0, root, -root))
        r1 = np.where(a2 != 0, q / a2, np.inf)
        r2 = np.where(q != 0, a0 / q, 0.0)
        d1 = np.maximum(np.maximum(-r1, r1 - 1.0), 0.0)
        d2 = np.maximum(np.maximum(-r2, r2 - 1.0), 0.0)
        s = np.where(np.nan_to_num(d1, nan=np.inf) < np.nan_to_num(d2, nan=np.inf), r1, r2)
        s = np.nan_to_num(s, nan=0.5, posinf=0.5, neginf=0.5)
        col = f + s[:, None] * g
        t = np.sum((h - s[:, None] * e) * col, axis=1) / np.sum(col * col, axis=1)
        t = np.nan_to_num(t, nan=0.5, posinf=0.5, neginf=0.5)
        for _ in range(2):
            ju, jv = e + t[:, None] * g, f + s[:, None] * g
            res = s[:, None] * e + t[:, None] * f + (s * t)[:, None] * g - h
            det = _cross2(ju, jv)
            ds = _cross2(res, jv) / det
            dt = _cross2(ju, res) / det
            ok = np.isfinite(ds) & np.isfinite(dt)
            s, t = np.where(ok, s - ds, s), np.where(ok, t - dt, t)
        res = s[:, None] * e + t[:, None] * f + (s * t)[:, None] * g - h
        size = _norm(e) + _norm(f) + _norm(p11 - p10) + _norm(p11 - p01)
        violation = np.maximum.reduce([-s, s - 1.0, -t, t - 1.0, np.zeros_like(s)])
        violation = np.where(_norm(res) <= 1e-10 * size, violation, np.inf)
    return np.column_stack([s, t]), violation


# ----------------------------------------------------------------------------------------
# the value
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Flattening:
    """A surface's lattice flattened into the plane, with exact maps between uv and flat.

    Parameters
    ----------
    surface : NurbsSurface
        The (untrimmed) surface.
    trimmed : TrimmedSurface or None
        The trimmed surface this flattening was made for, if any.
    u : (N + 1,) float
        Lattice parameters along u, strictly increasing, spanning the domain.
    v : (M + 1,) float
        Lattice parameters along v.
    xyz : (N + 1, M + 1, 3) float
        Lattice nodes on the surface, metres; ``xyz[i, j] = S(u[i], v[j])``.
    flat : (N + 1, M + 1, 2) float
        The same nodes in the flat plane, metres.
    method : str
        ``"equal_area"`` (the paper's, eqs 6-11) or ``"lscm"``.
    """

    surface: Any
    trimmed: Any
    u: np.ndarray
    v: np.ndarray
    xyz: np.ndarray
    flat: np.ndarray
    method: str

    def __post_init__(self) -> None:
        u = np.array(self.u, dtype=float)
        v = np.array(self.v, dtype=float)
        xyz = np.array(self.xyz, dtype=float)
        flat = np.array(self.flat, dtype=float)
        if u.ndim != 1 or v.ndim != 1 or u.size < MIN_CELLS + 1 or v.size < MIN_CELLS + 1:
            raise FlattenError(f"u and v must be 1-D with at least {MIN_CELLS + 1} values, got "
                               f"shapes {u.shape} and {v.shape}")
        if not (np.isfinite(u).all() and np.isfinite(v).all()
                and np.all(np.diff(u) > 0) and np.all(np.diff(v) > 0)):
            raise FlattenError("u and v must be finite and strictly increasing")
        shape = (u.size, v.size)
        if xyz.shape != (*shape, 3) or flat.shape != (*shape, 2):
            raise FlattenError(f"xyz must have shape {(*shape, 3)} and flat {(*shape, 2)}, got "
                               f"{xyz.shape} and {flat.shape}")
        if not (np.isfinite(xyz).all() and np.isfinite(flat).all()):
            raise FlattenError("xyz and flat must be finite (no NaN or inf)")
        if self.method not in METHODS:
            raise FlattenError(f"method must be one of {METHODS}, got {self.method!r}")
        for name, arr in (("u", u), ("v", v), ("xyz", xyz), ("flat", flat)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # --- basic facts ------------------------------------------------------------------
    @property
    def resolution(self) -> tuple[int, int]:
        """Cells ``(N, M)`` along u and v."""
        return self.u.size - 1, self.v.size - 1

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the flat lattice, metres."""
        lo = self.flat.reshape(-1, 2).min(axis=0)
        hi = self.flat.reshape(-1, 2).max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @cached_property
    def _corners(self) -> np.ndarray:
        """Flat cell corners ``(N * M, 4, 2)`` in the order 00, 10, 11, 01."""
        f = self.flat
        c = np.stack([f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]], axis=2)
        return c.reshape(-1, 4, 2)

    @cached_property
    def _index(self) -> _CellIndex:
        return _build_index(self._corners)

    # --- maps -------------------------------------------------------------------------
    def to_flat(self, uv: Any) -> np.ndarray:
        """Map parameters to the flat plane, bilinearly in the lattice cell containing them.

        Parameters
        ----------
        uv : (k, 2) float
            Surface parameters (a single ``(2,)`` pair is accepted).

        Returns
        -------
        (k, 2) float, metres
            NaN rows for parameters outside the domain (beyond a rounding tolerance of
            1e-12 of the domain size).
        """
        uv = _as_points(uv, "uv")
        out = np.full(uv.shape, np.nan)
        u, v = self.u, self.v
        tol_u, tol_v = 1e-12 * (u[-1] - u[0]), 1e-12 * (v[-1] - v[0])
        inside = ((uv[:, 0] >= u[0] - tol_u) & (uv[:, 0] <= u[-1] + tol_u)
                  & (uv[:, 1] >= v[0] - tol_v) & (uv[:, 1] <= v[-1] + tol_v))
        pu, pv = np.clip(uv[inside, 0], u[0], u[-1]), np.clip(uv[inside, 1], v[0], v[-1])
        i = np.clip(np.searchsorted(u, pu, side="right") - 1, 0, u.size - 2)
        j = np.clip(np.searchsorted(v, pv, side="right") - 1, 0, v.size - 2)
        s = ((pu - u[i]) / (u[i + 1] - u[i]))[:, None]
        t = ((pv - v[j]) / (v[j + 1] - v[j]))[:, None]
        f = self.flat
        out[inside] = ((1 - s) * (1 - t) * f[i, j] + s * (1 - t) * f[i + 1, j]
                       + s * t * f[i + 1, j + 1] + (1 - s) * t * f[i, j + 1])
        return out

    def to_uv(self, xy: Any) -> np.ndarray:
        """Map flat points back to parameters: the exact inverse of :meth:`to_flat`.

        The containing cell is found with a bucket grid over the flat cells' bounding boxes,
        then the bilinear map of that cell is inverted (closed form plus two Newton steps).

        Parameters
        ----------
        xy : (k, 2) float, metres

        Returns
        -------
        (k, 2) float
            Surface parameters; NaN rows for points outside the flattened lattice.
        """
        xy = _as_points(xy, "xy")
        out = np.full(xy.shape, np.nan)
        if xy.shape[0] == 0:
            return out
        index = self._index
        top = index.origin + index.size * np.array(index.shape)
        inside = np.all((xy >= index.origin) & (xy <= top), axis=1)
        point_ids = np.flatnonzero(inside)
        cell_xy = _bucket(xy[point_ids], index.origin, index.size, index.shape)
        bucket = cell_xy[:, 1] * index.shape[0] + cell_xy[:, 0]
        first, last = index.start[bucket], index.start[bucket + 1]
        counts = last - first
        pair_point = np.repeat(np.arange(point_ids.size), counts)
        local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        pair_cell = index.cells[np.repeat(first, counts) + local]
        if pair_cell.size == 0:
            return out
        st, violation = _inverse_bilinear(self._corners[pair_cell], xy[point_ids[pair_point]])
        # best candidate per point: smallest violation (cells sharing an edge both contain it)
        order = np.lexsort((violation, pair_point))
        pair_point, pair_cell = pair_point[order], pair_cell[order]
        st, violation = st[order], violation[order]
        head = np.flatnonzero(np.r_[True, pair_point[1:] != pair_point[:-1]])
        accept = violation[head] <= 1e-9
        head = head[accept]
        m = self.v.size - 1
        ci, cj = pair_cell[head] // m, pair_cell[head] % m
        s, t = np.clip(st[head, 0], 0.0, 1.0), np.clip(st[head, 1], 0.0, 1.0)
        u, v = self.u, self.v
        rows = point_ids[pair_point[head]]
        out[rows, 0] = u[ci] + s * (u[ci + 1] - u[ci])
        out[rows, 1] = v[cj] + t * (v[cj + 1] - v[cj])
        return out

    def loops_flat(self, count: int | None = None) -> list[np.ndarray]:
        """The trimming loops mapped into the plane, outer first.

        Parameters
        ----------
        count : int or None
            Points per loop, passed to ``TrimmedSurface.loop_uv``. Without a trimmed surface
            the outer loop is the domain rectangle: the lattice boundary nodes
            (``count=None``) or ``count`` points evenly spaced along the rectangle in uv.

        Returns
        -------
        list of (k, 2) float
            Closed rings (the closing point not repeated), metres.
        """
        if count is not None:
            if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 3:
                raise FlattenError(f"count must be None or an integer >= 3, got {count!r}")
            count = int(count)
        if self.trimmed is not None:
            return [self.to_flat(self.trimmed.loop_uv(k, count))
                    for k in range(len(self.trimmed.loops))]
        n, m = self.resolution
        if count is None:
            ring = np.concatenate([self.flat[:, 0], self.flat[n, 1:], self.flat[n - 1::-1, m],
                                   self.flat[0, m - 1:0:-1]])
            return [ring.copy()]
        u0, u1, v0, v1 = self.u[0], self.u[-1], self.v[0], self.v[-1]
        du, dv = u1 - u0, v1 - v0
        walk = np.arange(count) * (2 * (du + dv) / count)
        corners_at = np.cumsum([0.0, du, dv, du, dv])
        uv = np.column_stack([np.interp(walk, corners_at, [u0, u1, u1, u0, u0]),
                              np.interp(walk, corners_at, [v0, v0, v1, v1, v0])])
        return [self.to_flat(uv)]

    # --- distortion -------------------------------------------------------------------
    def cell_areas(self) -> tuple[np.ndarray, np.ndarray]:
        """``(area_flat, area_3d)``, each ``(N, M)`` m^2.

        ``area_flat`` is the signed flat area of each cell (positive when not flipped);
        ``area_3d`` the mean of the areas of the 3D cell's two triangulations.
        """
        return _cell_area_flat(self.flat), _cell_area_3d(self.xyz)

    @cached_property
    def _distortion(self) -> dict[str, Any]:
        area_flat, area_3d = self.cell_areas()
        total_3d = float(area_3d.sum())
        ratio = area_flat / np.where(area_3d > 0, area_3d, np.nan)
        log_ratio = np.abs(np.log(np.where(ratio > 0, ratio, np.nan)))
        if np.all(np.isnan(log_ratio)):
            worst = (0, 0)
        else:
            worst = np.unravel_index(np.nanargmax(np.where(ratio > 0, log_ratio, np.inf)),
                                     ratio.shape)
        f, x = self.flat, self.xyz
        flat_len = np.concatenate([_norm(np.diff(f, axis=0)).ravel(),
                                   _norm(np.diff(f, axis=1)).ravel()])
        len_3d = np.concatenate([_norm(np.diff(x, axis=0)).ravel(),
                                 _norm(np.diff(x, axis=1)).ravel()])
        # bilinear Jacobian at the four corners of each cell; it is affine in (s, t), so
        # positive at all four corners means orientation-preserving on the whole cell
        p00, p10, p11, p01 = f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]
        jac = np.stack([_cross2(p10 - p00, p01 - p00), _cross2(p10 - p00, p11 - p10),
                        _cross2(p11 - p01, p11 - p10), _cross2(p11 - p01, p01 - p00)])
        # edges of (near) zero 3D length, e.g. along a pole, have no meaningful ratio
        real = len_3d > 1e-9 * len_3d.mean()
        length_ratio = flat_len[real] / len_3d[real]
        return {
            "area_error": float(np.abs(area_flat - area_3d).sum() / total_3d),
            "total_area_error": float(abs(area_flat.sum() - total_3d) / total_3d),
            "worst_area_ratio": float(ratio[worst]),
            "worst_cell": (int(worst[0]), int(worst[1])),
            "area_ratio_min": float(np.nanmin(ratio)),
            "area_ratio_max": float(np.nanmax(ratio)),
            "length_error": float(np.abs(flat_len - len_3d).sum() / len_3d.sum()),
            "total_length_error": float(abs(flat_len.sum() - len_3d.sum()) / len_3d.sum()),
            "length_ratio_min": float(length_ratio.min()),
            "length_ratio_max": float(length_ratio.max()),
            "foldovers": int(np.count_nonzero(np.any(jac <= 0.0, axis=0))),
            "cells": int(area_3d.size),
            "area_3d": total_3d,
            "area_flat": float(area_flat.sum()),
        }

    def distortion(self) -> dict[str, Any]:
        """Distortion of the flat lattice against the 3D lattice (metrics.md), a plain dict.

        Keys
        ----
        area_error : float
            ``sum |A_flat - A_3d| / sum A_3d`` over cells.
        total_area_error : float
            ``|sum A_flat - sum A_3d| / sum A_3d``.
        worst_area_ratio : float
            ``A_flat / A_3d`` of the cell farthest from 1 (in log scale); ``worst_cell`` is its
            ``(i, j)``; ``area_ratio_min`` / ``area_ratio_max`` the extremes.
        length_error : float
            ``sum |l_flat - l_3d| / sum l_3d`` over lattice edges (3D chord lengths);
            ``total_length_error`` the relative difference of the sums;
            ``length_ratio_min`` / ``length_ratio_max`` the extremes of ``l_flat / l_3d``.
        foldovers : int
            Cells whose bilinear map is not orientation-preserving everywhere (a flipped or
            non-convex flat cell). Must be zero for :meth:`to_uv` to be single-valued.
        cells, area_3d, area_flat
            Cell count and total areas (m^2).
        """
        return dict(self._distortion)


# ----------------------------------------------------------------------------------------
# entry point
# ----------------------------------------------------------------------------------------
def flatten(surface: Any, resolution: Any = None, method: str = "equal_area", *,
            length_weight: float = LENGTH_WEIGHT) -> Flattening:
    """Flatten a surface's ``N x M`` parameter lattice into the plane.

    Parameters
    ----------
    surface : NurbsSurface or TrimmedSurface
        The full parameter domain is flattened (holes and trimming ignored, as in the paper);
        a TrimmedSurface is kept for :meth:`Flattening.loops_flat`.
    resolution : (N, M) or int or None
        Cells along u and v (2..2000 each); ``None`` picks :func:`default_resolution`.
        The lattice is uniform in the parameters.
    method : {"equal_area", "lscm"}
        ``"equal_area"``: the paper's identical-area unfolding (eqs 6-11).
        ``"lscm"``: a global least-squares conformal map, scaled to the same total area.
    length_weight : float
        Weight (>= 0, keyword only) of the small length-preserving regulariser in the
        identical-area solve (see :func:`_solve_nodes`); ignored by ``"lscm"``.

    Returns
    -------
    Flattening

    Raises
    ------
    FlattenError
        For a bad surface, resolution or method, or a degenerate lattice.
    """
    base, trimmed = _split_surface(surface)
    if method not in METHODS:
        raise FlattenError(f"method must be one of {METHODS}, got {method!r}")
    try:
        length_weight = float(length_weight)
    except (TypeError, ValueError):
        raise FlattenError(f"length_weight must be a float >= 0, got {length_weight!r}") from None
    if not (math.isfinite(length_weight) and length_weight >= 0.0):
        raise FlattenError(f"length_weight must be a finite float >= 0, got {length_weight!r}")
    n, m = default_resolution(base) if resolution is None else _as_resolution(resolution)
    u0, u1, v0, v1 = _domain(base)
    u = np.linspace(u0, u1, n + 1)
    v = np.linspace(v0, v1, m + 1)
    xyz = _grid(base, u, v)
    if method == "equal_area":
        flat = _equal_area(xyz, length_weight)
    else:
        flat = _lscm(xyz)
    if not np.isfinite(flat).all():
        raise FlattenError("flattening produced non-finite points; the lattice is degenerate "
                           "(collapsed cells), try another resolution")
    return Flattening(base, trimmed, u, v, xyz, flat, method)
