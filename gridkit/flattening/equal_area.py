"""The paper's equal-area flattening of a lattice (eqs 6-11, Figs 9-12).

:func:`flatten_lattice` divides nothing itself: it takes the lattice nodes on the surface,
``xyz (N + 1, M + 1, 3)``, and unfolds them into the plane by the *rule of identical area*,
sweeping outwards from a flattening centre at the middle of the lattice. It is the
``"equal_area"`` entry of :data:`gridkit.flattening.METHODS`.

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
from functools import lru_cache
from typing import Any

import numpy as np

from gridkit.errors import FlattenError
from gridkit.flattening._lattice import _angle_3d, _cross2, _norm, _triangle_area_3d

__all__ = ["LENGTH_WEIGHT", "flatten_lattice"]

#: weight of the length-preserving regulariser in the identical-area solve (see _solve_nodes)
LENGTH_WEIGHT = 1e-2

_TWO_PI = 2.0 * math.pi

#: nodes whose lattice-only terms :func:`_equal_area` finds in one call: few fronts' worth
#: on a large lattice (temporaries that stay in cache), every front on a small one (one call
#: instead of two per front; measured on British Museum case 1, 56 x 75 nodes: 31 -> 25 ms)
_TERMS_BLOCK = 8192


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


def _axis_terms(xyz: np.ndarray, node: np.ndarray, centre: np.ndarray, side1: np.ndarray,
                side2: np.ndarray) -> tuple[np.ndarray, ...]:
    """The 3D side of :func:`_place_axis_nodes` for half-axis nodes ``(k, 2)``: each new
    angle's share of the free flat angle (eq 7), the 3D area of the two new triangles
    (eq 9's left side) and the 3D length ``|CR|``, each ``(k,)``. They depend on the lattice
    alone, so :func:`_equal_area` finds them for every front at once."""
    def at(idx: np.ndarray) -> np.ndarray:
        return xyz[idx[:, 0], idx[:, 1]]

    c3, r3, s13, s23 = at(centre), at(node), at(side1), at(side2)
    alpha1 = _angle_3d(c3, s13, r3)                              # 3D angle side1-C-R
    alpha2 = _angle_3d(c3, r3, s23)                              # 3D angle R-C-side2
    share = alpha1 / np.maximum(alpha1 + alpha2, 1e-300)
    area_3d = _triangle_area_3d(c3, s13, r3) + _triangle_area_3d(c3, r3, s23)
    return share, area_3d, _norm(r3 - c3)


def _place_axis_nodes(xyz: np.ndarray, flat: np.ndarray, node: np.ndarray, centre: np.ndarray,
                      back: np.ndarray, side1: np.ndarray, side2: np.ndarray,
                      terms: tuple[np.ndarray, ...] | None = None) -> None:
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

    All index arguments are ``(k, 2)`` integer arrays; ``terms``: :func:`_axis_terms` of
    these nodes, if known.
    """
    def at(grid: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return grid[idx[:, 0], idx[:, 1]]

    share, area_3d, length_3d = (_axis_terms(xyz, node, centre, side1, side2) if terms is None
                                 else terms)
    c, b, s1, s2 = at(flat, centre), at(flat, back), at(flat, side1), at(flat, side2)
    psi1 = np.arctan2(s1[:, 1] - c[:, 1], s1[:, 0] - c[:, 0])
    psi2 = np.arctan2(s2[:, 1] - c[:, 1], s2[:, 0] - c[:, 0])
    psib = np.arctan2(b[:, 1] - c[:, 1], b[:, 0] - c[:, 0])
    ccw_2 = np.mod(psi2 - psi1, _TWO_PI)                         # side1 -> side2 counter-clockwise
    ccw_b = np.mod(psib - psi1, _TWO_PI)
    # the free arc is the one from side1 to side2 that does not contain 'back'
    turn = np.where(ccw_b > ccw_2, 1.0, -1.0)
    free = np.where(turn > 0, ccw_2, _TWO_PI - ccw_2)            # flat angle left for R
    beta1, beta2 = free * share, free * (1.0 - share)  # rule of eq 7, free angles only
    phi = psi1 + turn * beta1
    side_1, side_2 = _norm(s1 - c), _norm(s2 - c)
    per_length = 0.5 * (side_1 * np.sin(beta1) + side_2 * np.sin(beta2))
    ok = (per_length > 1e-12 * np.maximum(side_1 + side_2, 1e-300)) & (area_3d > 0)
    radius = np.where(ok, area_3d / np.where(ok, per_length, 1.0), length_3d)  # as eqs 8-9
    flat[node[:, 0], node[:, 1]] = c + radius[:, None] * np.column_stack([np.cos(phi),
                                                                          np.sin(phi)])


def _area_terms(xyz: np.ndarray, node: np.ndarray, inner_i: np.ndarray, inner_j: np.ndarray,
                diag: np.ndarray, length_weight: float = LENGTH_WEIGHT) -> tuple[np.ndarray, ...]:
    """The 3D side of :func:`_solve_nodes` for nodes ``(k, 2)``: the signed 3D areas of the
    three triangles, ``(3, k)`` (the goals ``E_i`` of eq 10, signed as in the uv lattice), the
    sign of the second triangle ``(k,)`` (the new cell's orientation), the 3D lengths P-Ni and
    P-Nj and the regulariser's weights, ``(2, k)`` each. They depend on the lattice alone, so
    :func:`_equal_area` finds them for every front at once."""
    def at(idx: np.ndarray) -> np.ndarray:
        return xyz[idx[:, 0], idx[:, 1]]

    p3, ni3, nj3, d3 = at(node), at(inner_i), at(inner_j), at(diag)
    # triangle (q1, q2, P): E from 3D, sign from the uv lattice (index space)
    # (the three triangles D-Ni-P, D-Nj-P, Ni-Nj-P, component by component)
    area_3d = _triangle_area_3d(np.stack([d3, d3, ni3], axis=1), np.stack([ni3, nj3, nj3], axis=1),
                                p3[:, None])                       # E_1..E_3, (k, 3)
    idx_q1 = np.stack([diag, diag, inner_i], axis=1).astype(float)
    idx_q2 = np.stack([inner_i, inner_j, inner_j], axis=1).astype(float)
    sign = np.sign(_cross2(idx_q2 - idx_q1, node[:, None, :].astype(float) - idx_q1))
    goals = (sign * area_3d).T
    lengths = _norm(p3[None] - np.stack([ni3, nj3]))                   # 3D P-Ni, P-Nj
    cell_size = np.sqrt(area_3d[:, 0] + area_3d[:, 1])
    cell_area = cell_size * cell_size
    # the regulariser's weights (constant over the iterations)
    weights = length_weight * cell_area / np.maximum(np.maximum(lengths, cell_size), 1e-300)
    return goals, sign[:, 1], lengths, weights


def _solve_nodes(xyz: np.ndarray, flat: np.ndarray, node: np.ndarray, inner_i: np.ndarray,
                 inner_j: np.ndarray, diag: np.ndarray,
                 length_weight: float = LENGTH_WEIGHT,
                 terms: tuple[np.ndarray, ...] | None = None) -> np.ndarray:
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

    All index arguments are ``(k, 2)`` integer arrays; ``terms``: :func:`_area_terms` of these
    nodes (with ``length_weight``), if known. Returns the flat points ``(k, 2)`` (also written
    into ``flat``).
    """
    def at(grid: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return grid[idx[:, 0], idx[:, 1]]

    goals, orientation, lengths, weights = (
        _area_terms(xyz, node, inner_i, inner_j, diag, length_weight) if terms is None
        else terms)
    ni, nj, d = at(flat, inner_i), at(flat, inner_j), at(flat, diag)
    # S_i = 0.5 cross(q2 - q1, p - q1) = grad_i . p + offset_i  (linear in p); the three
    # area rows stacked (3, k) and the two length rows (2, k): every operation is the one a
    # row-by-row form does, element by element, and each sum over rows adds them in order
    q1 = np.stack([d, d, ni])                                          # (3, k, 2)
    q2 = np.stack([ni, nj, nj])
    grad_x = 0.5 * -(q2[:, :, 1] - q1[:, :, 1])                        # d S_i / d p_x
    grad_y = 0.5 * (q2[:, :, 0] - q1[:, :, 0])                         # d S_i / d p_y
    shift = -(grad_x * q1[:, :, 0] + grad_y * q1[:, :, 1])
    ends = np.stack([ni, nj])                                          # (2, k, 2)
    end_x, end_y = ends[:, :, 0], ends[:, :, 1]
    # the area rows' part of J^T J (constant)
    g_xx, g_xy, g_yy = grad_x * grad_x, grad_x * grad_y, grad_y * grad_y
    a00 = g_xx[0] + g_xx[1] + g_xx[2]
    a01 = g_xy[0] + g_xy[1] + g_xy[2]
    a11 = g_yy[0] + g_yy[1] + g_yy[2]
    guess = ni + nj - d
    px, py = guess[:, 0].copy(), guess[:, 1].copy()
    scale = np.maximum(_norm(ni - d) + _norm(nj - d), 1e-300)
    limit = 1e-13 * scale
    for _ in range(8):
        # residuals: S_i - E_i (three area rows), then the two length rows
        area_res = grad_x * px + grad_y * py + shift - goals
        lx, ly = px - end_x, py - end_y
        dist = np.maximum(np.sqrt(lx * lx + ly * ly), 1e-300)
        len_res = weights * (dist - lengths)
        per = weights / dist
        jx, jy = per * lx, per * ly
        # eq (10): Delta S = sum (S_i - E_i)^2 (+ regulariser); eq (11): grad Delta S = 0,
        # solved by Gauss-Newton (exact in one step when length_weight == 0)
        xx, xy, yy = jx * jx, jx * jy, jy * jy
        j00 = a00 + xx[0] + xx[1]
        j01 = a01 + xy[0] + xy[1]
        j11 = a11 + yy[0] + yy[1]
        ga_x, ga_y = grad_x * area_res, grad_y * area_res
        jl_x, jl_y = jx * len_res, jy * len_res
        r0 = ga_x[0] + ga_x[1] + ga_x[2] + jl_x[0] + jl_x[1]
        r1 = ga_y[0] + ga_y[1] + ga_y[2] + jl_y[0] + jl_y[1]
        det = j00 * j11 - j01 * j01
        good = np.abs(det) > 1e-30 * np.maximum(j00 * j11, 1e-300)
        if good.all():  # the usual case: no singular solve to leave where it is
            step_x = -(j11 * r0 - j01 * r1) / det
            step_y = -(j00 * r1 - j01 * r0) / det
        else:
            det = np.where(good, det, 1.0)
            step_x = np.where(good, -(j11 * r0 - j01 * r1) / det, 0.0)
            step_y = np.where(good, -(j00 * r1 - j01 * r0) / det, 0.0)
        px = px + step_x
        py = py + step_y
        if (np.sqrt(step_x * step_x + step_y * step_y) <= limit).all():
            break
    p = np.column_stack([px, py])
    p = _convexity_guard(p, guess, d, ni, nj, orientation)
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
    What a node's placement takes from the lattice alone (3D angles, areas and lengths:
    :func:`_axis_terms`, :func:`_area_terms`) is found for every front at once, before the
    sweep; the sweep does the flat side, front by front (the same arithmetic, element by
    element, as front by front throughout).
    """
    n, m = xyz.shape[0] - 1, xyz.shape[1] - 1
    i0, j0 = n // 2, m // 2
    flat = np.full((n + 1, m + 1, 2), np.nan)
    _place_centre(xyz, flat, i0, j0)
    fronts, (axis_all, axis_near_all, axis_at), (area_all, area_near_all, area_at) = \
        _sweep(n, m)
    end = 0  # the fronts before ``end`` have their terms found
    for f, (axis, axis_near, area, area_near) in enumerate(fronts):
        if f == end:  # the terms of the next fronts, about _TERMS_BLOCK nodes (one at least)
            end = max(int(np.searchsorted(area_at, area_at[f] + _TERMS_BLOCK, "right")) - 1,
                      f + 1)
            ax, ar = slice(axis_at[f], axis_at[end]), slice(area_at[f], area_at[end])
            axis_terms = _axis_terms(xyz, axis_all[ax], *(axis_near_all[k][ax]
                                                          for k in (0, 2, 3)))
            area_terms = _area_terms(xyz, area_all[ar], *(x[ar] for x in area_near_all),
                                     length_weight)
            axis_base, area_base = axis_at[f], area_at[f]
        if len(axis):
            a0, a1 = axis_at[f] - axis_base, axis_at[f + 1] - axis_base
            _place_axis_nodes(xyz, flat, axis, *axis_near,
                              terms=tuple(t[a0:a1] for t in axis_terms))
        if len(area):
            a0, a1 = area_at[f] - area_base, area_at[f + 1] - area_base
            _solve_nodes(xyz, flat, area, *area_near, length_weight,
                         terms=tuple(t[..., a0:a1] for t in area_terms))
    return flat


@lru_cache(maxsize=8)
def _fronts(n: int, m: int) -> tuple[tuple[np.ndarray, tuple[np.ndarray, ...], np.ndarray,
                                          tuple[np.ndarray, ...]], ...]:
    """:func:`_schedule` with each front's neighbours, built once per lattice shape (read-only
    arrays; the same lattice shape is flattened again for every surface and resolution)."""
    i0, j0 = n // 2, m // 2
    out = []
    for axis, area in _schedule(n, m):
        axis_near = _axis_neighbours(axis, i0, j0) if len(axis) else ()
        area_near = _area_neighbours(area, i0, j0) if len(area) else ()
        for arr in (axis, area, *axis_near, *area_near):
            arr.setflags(write=False)
        out.append((axis, axis_near, area, area_near))
    return tuple(out)


@lru_cache(maxsize=8)
def _sweep(n: int, m: int) -> tuple[Any, ...]:
    """:func:`_fronts`, and its axis and area nodes of all fronts end to end with their
    neighbours and where each front's begin: ``(fronts, (axis (a, 2), axis neighbours (4
    of (a, 2)), offsets (f + 1,)), (area, area neighbours (3 of (b, 2)), offsets))``."""
    fronts = _fronts(n, m)

    def joined(at: int, near_at: int, count: int) -> tuple[Any, ...]:
        nodes = [front[at] for front in fronts]
        sizes = [len(x) for x in nodes]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp)
        nodes_all = np.concatenate([x.reshape(-1, 2) for x in nodes]).astype(np.intp)
        near_all = tuple(np.concatenate([front[near_at][k] for front in fronts
                                         if len(front[at])] or [np.zeros((0, 2), np.intp)])
                         for k in range(count))
        for arr in (offsets, nodes_all, *near_all):
            arr.setflags(write=False)
        return nodes_all, near_all, offsets

    return fronts, joined(0, 1, 4), joined(2, 3, 3)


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


def flatten_lattice(xyz: np.ndarray, *, length_weight: float = LENGTH_WEIGHT) -> np.ndarray:
    """Flatten a lattice by the paper's rule of identical area (eqs 6-11).

    Parameters
    ----------
    xyz : (N + 1, M + 1, 3) float
        Lattice nodes on the surface (m), ``xyz[i, j] = S(u[i], v[j])``.
    length_weight : float
        Weight (>= 0) of the small length-preserving regulariser of the node solve.

    Returns
    -------
    (N + 1, M + 1, 2) float
        The nodes in the flat plane (m): the centre node at the origin, +u along +x.

    Examples
    --------
    >>> import numpy as np
    >>> u, v = np.meshgrid(np.linspace(0, 2, 5), np.linspace(0, 1, 3), indexing="ij")
    >>> plane = np.stack([u, v, np.zeros_like(u)], axis=-1)    # a flat 4 x 2 lattice
    >>> flat = flatten_lattice(plane)
    >>> bool(np.allclose(flat, plane[..., :2] - plane[2, 1, :2]))   # already flat: unchanged
    True
    """
    return _equal_area(xyz, length_weight)
