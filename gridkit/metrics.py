"""Quality measures of a grid (shared/reference/metrics.md).

:func:`measure` returns every measure as a plain ``dict`` of numbers; the pieces are public
functions too (:func:`delta`, :func:`turning_angles`, :func:`joint_types`,
:func:`panel_planarity`, :func:`deviations`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields, replace
from itertools import chain
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit import _validate as check
from gridkit._rows import column_max, column_min, isin, row_norms, unique
from gridkit.errors import GridError
from gridkit.grid import EDGE_BOUNDARY as _EDGE_BOUNDARY
from gridkit.grid import EDGE_DIAGONAL as _EDGE_DIAGONAL
from gridkit.grid import NODE_CORNER as _NODE_CORNER
from gridkit.grid import NODE_INTERIOR as _NODE_INTERIOR
from gridkit.nurbs import closest_points_on_surface_curve

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = [
    "measure",
    "delta",
    "delta_of_lengths",
    "length_stats",
    "turning_angles",
    "member_chains",
    "turning_sites",
    "diagonal_turning_angles",
    "line_joints",
    "diagonal_joints",
    "joint_types",
    "panel_planarity",
    "deviations",
    "leave_depth",
    "validity",
    "GridValidity",
    "GridValidityWarning",
    "ValidityLimits",
    "Violation",
    "VALIDITY_KINDS",
]



def _lengths(grid: Grid) -> np.ndarray:
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    d = xyz[edges[:, 1]] - xyz[edges[:, 0]]
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def _rod_length(grid: Grid) -> float:
    return check.length(grid.rod_length, "grid.rod_length", GridError)


_GRID_ATTRIBUTES = ("xyz", "uv", "edges", "faces", "rod_length", "edge_roles", "node_roles")
_TRIMMED_ATTRIBUTES = ("surface", "loops", "contains")


def _require_grid(grid: Grid) -> None:
    """Raise GridError unless ``grid`` has the attributes of a :class:`gridkit.grid.Grid`."""
    if not all(hasattr(grid, name) for name in _GRID_ATTRIBUTES):
        raise GridError(f"grid must be a gridkit Grid, got {type(grid).__name__}")


def _require_trimmed(trimmed: Any, *, optional: bool = False) -> None:
    """Raise GridError unless ``trimmed`` has the attributes of a TrimmedSurface."""
    if not all(hasattr(trimmed, name) for name in _TRIMMED_ATTRIBUTES):
        valid = "a gridkit TrimmedSurface or None" if optional else "a gridkit TrimmedSurface"
        raise GridError(f"trimmed must be {valid}, got {type(trimmed).__name__}")


def delta(grid: Grid) -> float:
    """Length variation of eq (20), ``sqrt(sum_i (l_i - l)^2 / N)`` (m).

    ``l`` is the target (slack) rod length ``grid.rod_length``, not the mean length; ``N``
    the number of members. 0.0 for a grid without members.

    Examples
    --------
    >>> from gridkit.grid import Grid
    >>> square = Grid(xyz=[[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]],
    ...               uv=[[0, 0], [1, 0], [1, 1], [0, 1]], edges=[[0, 1], [1, 2], [2, 3], [3, 0]],
    ...               faces=((0, 1, 2, 3),), node_roles=[2] * 4, node_loops=[0] * 4,
    ...               boundary_t=[0.0, 1.0, 2.0, 3.0], edge_roles=[2] * 4, edge_lines=[0] * 4,
    ...               rod_length=2.5)
    >>> delta(square)                           # every member 2 m against l = 2.5 m
    0.5
    """
    _require_grid(grid)
    return delta_of_lengths(_lengths(grid), _rod_length(grid))


def delta_of_lengths(lengths: np.ndarray, rod_length: float) -> float:
    """Eq (20) from member lengths: ``sqrt(mean((lengths - rod_length)^2))`` (m), 0.0 for none.

    The one implementation of eq 20 (:func:`delta` and the relaxation's history use it).

    Examples
    --------
    >>> delta_of_lengths(np.array([1.0, 3.0]), 2.0)
    1.0
    """
    if lengths.size == 0:
        return 0.0
    dev = lengths - rod_length
    return float(np.sqrt(np.mean(dev * dev)))  # eq (20)


def length_stats(grid: Grid, *, fabrication_step: float = 0.005,
                 short_fraction: float = 0.5) -> dict[str, float | int]:
    """Member length spread: min, mean, max, CV, short rods, similarity, length classes.

    ``length_cv`` is sigma / mu (population standard deviation), ``beam_length_similarity``
    1 + sigma / mu (freeGrid), ``short_rods`` the members shorter than ``short_fraction *
    rod_length``, ``length_classes`` the distinct lengths after rounding to
    ``fabrication_step`` metres.
    """
    _require_grid(grid)
    check.length(fabrication_step, "fabrication_step", GridError)
    check.number(short_fraction, "short_fraction", GridError, minimum=0.0)
    lengths = _lengths(grid)
    rod = _rod_length(grid)
    if lengths.size == 0:
        return {"length_min": 0.0, "length_mean": 0.0, "length_max": 0.0, "length_cv": 0.0,
                "short_rods": 0, "beam_length_similarity": 1.0, "length_classes": 0}
    mean = float(lengths.mean())
    cv = float(lengths.std() / mean) if mean > 0 else 0.0
    return {
        "length_min": float(lengths.min()),
        "length_mean": mean,
        "length_max": float(lengths.max()),
        "length_cv": cv,
        "short_rods": int(np.count_nonzero(lengths < short_fraction * rod)),
        "beam_length_similarity": 1.0 + cv,
        "length_classes": int(np.unique(np.round(lengths / fabrication_step)).size),
    }


# ----------------------------------------------------------------------------- fluidity
def _turn(xyz: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Turning angle (degrees) at b of the path a -> b -> c."""
    d_in = xyz[b] - xyz[a]
    d_out = xyz[c] - xyz[b]
    norm = np.linalg.norm(d_in, axis=1) * np.linalg.norm(d_out, axis=1)
    cos = np.divide(np.einsum("ij,ij->i", d_in, d_out), norm, out=np.ones(norm.shape),
                    where=norm > 0)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _pairings(grid: Grid) -> tuple[np.ndarray, ...]:
    """Consecutive edge pairs of the continuous members, at each chain-interior node.

    Returns ``(edge_a, edge_b, node, angle_deg, counted)``, one entry per pair; edge indices
    refer to ``grid.edges``; ``counted`` is False at corner nodes of boundary members.
    """
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    roles = np.asarray(grid.edge_roles, np.int64)
    lines = np.asarray(grid.edge_lines, np.int64)
    node_roles = np.asarray(grid.node_roles)
    keep = np.flatnonzero(lines >= 0)
    empty = np.zeros(0, np.intp)
    if keep.size == 0:
        return empty, empty, empty, np.zeros(0), np.zeros(0, bool)
    # continuous members: one group per (role, line), numbered in lexicographic order
    width = int(lines[keep].max()) + 1
    member, group = np.unique(roles[keep] * width + lines[keep], return_inverse=True)
    group = group.reshape(-1)
    boundary_group = member // width == _EDGE_BOUNDARY
    n = xyz.shape[0]
    eid = np.concatenate([keep, keep])
    node = np.concatenate([edges[keep, 0], edges[keep, 1]])
    other = np.concatenate([edges[keep, 1], edges[keep, 0]])
    grp = np.concatenate([group, group])
    order = np.argsort(grp.astype(np.int64) * n + node, kind="stable")
    eid, node, other, grp = eid[order], node[order], other[order], grp[order]
    key = grp.astype(np.int64) * n + node  # sorted: runs of equal keys are one node's ends
    start = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    count = np.diff(np.append(start, key.size))
    s2 = start[count == 2]
    ea, eb, at = [eid[s2]], [eid[s2 + 1]], [node[s2]]
    ang = [_turn(xyz, other[s2], node[s2], other[s2 + 1])]
    for s, c in zip(start[count > 2], count[count > 2], strict=True):
        ends = list(range(s, s + c))
        centre = int(node[s])
        while len(ends) >= 2:  # straightest continuation first
            a_idx, b_idx = np.triu_indices(len(ends), 1)
            ends_arr = np.array(ends)
            turn = _turn(xyz, other[ends_arr[a_idx]], np.full(a_idx.size, centre),
                         other[ends_arr[b_idx]])
            best = int(np.argmin(turn))
            ha, hb = ends_arr[a_idx[best]], ends_arr[b_idx[best]]
            ea.append(eid[[ha]])
            eb.append(eid[[hb]])
            at.append(np.array([centre]))
            ang.append(turn[best : best + 1])
            for i in sorted((a_idx[best], b_idx[best]), reverse=True):
                ends.pop(i)
    edge_a, edge_b, at_node = np.concatenate(ea), np.concatenate(eb), np.concatenate(at)
    group_of_edge = np.full(edges.shape[0], -1)
    group_of_edge[keep] = group
    counted = ~(boundary_group[group_of_edge[edge_a]] & (node_roles[at_node] == _NODE_CORNER))
    return edge_a, edge_b, at_node, np.concatenate(ang), counted


def turning_angles(grid: Grid) -> np.ndarray:
    """Turning angles (degrees) at the interior nodes of every continuous member.

    A continuous member is a chain of edges sharing ``(edge_roles, edge_lines)``; diagonals
    (``edge_lines == -1``) form no members and are left out. At a node where a member has
    exactly two edges, the angle is between the incoming and outgoing edge directions. Where
    a member has more than two edges at one node (a line crossing itself), edges are paired
    by straightest continuation: repeatedly the pair with the smallest turning angle, a
    leftover edge being a chain end. Boundary members are not counted at corner nodes
    (``NODE_CORNER``), where the boundary itself turns.

    Returns
    -------
    (k,) float, one angle per chain-interior node and member, in degrees.
    """
    _require_grid(grid)
    _, _, _, angle, counted = _pairings(grid)
    return angle[counted]


def turning_sites(grid: Grid) -> dict[str, np.ndarray]:
    """Where the turning angles of :func:`turning_angles` are, one entry per angle.

    Returns
    -------
    dict of (k,) arrays, in the order of :func:`turning_angles`:
    ``angle_deg``; ``node`` (the chain-interior node); ``role`` and ``line`` (the member's
    ``edge_roles`` / ``edge_lines``); ``before``, ``after`` (the chain neighbours);
    ``boundary_node`` (the node itself is a boundary or corner node); ``next_to_boundary``
    (an interior node with a chain neighbour on a boundary: the last interior node of a
    member that ends on a loop, where the cut piece joins); ``cut_length`` (length of the
    shortest of the two edges at the node whose far end is on a boundary, m; NaN if none).
    """
    _require_grid(grid)
    edge_a, edge_b, at_node, angle, counted = _pairings(grid)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    node_roles = np.asarray(grid.node_roles)
    roles = np.asarray(grid.edge_roles, np.int64)
    lines = np.asarray(grid.edge_lines, np.int64)
    edge_a, edge_b, at_node, angle = (edge_a[counted], edge_b[counted], at_node[counted],
                                      angle[counted])
    ends_a, ends_b = edges[edge_a], edges[edge_b]
    before = np.where(ends_a[:, 0] == at_node, ends_a[:, 1], ends_a[:, 0])
    after = np.where(ends_b[:, 0] == at_node, ends_b[:, 1], ends_b[:, 0])
    on_b = node_roles != _NODE_INTERIOR
    lengths = _lengths(grid)
    cut = np.fmin(np.where(on_b[before], lengths[edge_a], np.nan),
                  np.where(on_b[after], lengths[edge_b], np.nan))
    return {
        "angle_deg": angle, "node": at_node, "role": roles[edge_a], "line": lines[edge_a],
        "before": before, "after": after, "boundary_node": on_b[at_node],
        "next_to_boundary": ~on_b[at_node] & (on_b[before] | on_b[after]),
        "cut_length": cut,
    }


def line_joints(grid: Grid, roles: tuple[int, ...] = (0, 1)) -> np.ndarray:
    """The joints of the continuous members of the given edge roles, ``(k, 3)`` node indices.

    Each row ``(before, node, after)`` is a chain-interior node of a member and its two chain
    neighbours, paired as :func:`turning_angles` pairs them (straightest continuation where a
    member has more than two edges at a node). ``roles`` defaults to the guide-line members
    (``EDGE_A``, ``EDGE_B``).
    """
    _require_grid(grid)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    edge_roles = np.asarray(grid.edge_roles)
    edge_a, edge_b, at_node, _, _ = _pairings(grid)
    keep = isin(edge_roles[edge_a], roles)
    edge_a, edge_b, at_node = edge_a[keep], edge_b[keep], at_node[keep]
    ends_a, ends_b = edges[edge_a], edges[edge_b]
    before = np.where(ends_a[:, 0] == at_node, ends_a[:, 1], ends_a[:, 0])
    after = np.where(ends_b[:, 0] == at_node, ends_b[:, 1], ends_b[:, 0])
    return np.stack([before, at_node, after], axis=1).reshape(-1, 3)


def diagonal_joints(grid: Grid, max_turn_deg: float = 60.0) -> np.ndarray:
    """The joints of the lines formed by the diagonals of a triangular grid, ``(k, 3)``.

    The diagonals (``EDGE_DIAGONAL``) are no members of :func:`turning_angles`, yet they are
    the third family of rods of a triangulated grid. At each node the diagonal edges are
    paired by straightest continuation (repeatedly the pair with the smallest turning angle);
    a pair turning by more than ``max_turn_deg`` is not a continuation (the diagonal
    direction flips there, or the lines end), and those edges end their lines. Each row is
    ``(before, node, after)``; empty for a grid without diagonals.
    """
    _require_grid(grid)
    check.number(max_turn_deg, "max_turn_deg", GridError, minimum=0.0, strict=True, unit="deg")
    if max_turn_deg > 180:
        raise GridError(f"max_turn_deg must be in (0, 180] (deg), got {max_turn_deg!r}")
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    diag = edges[np.asarray(grid.edge_roles) == _EDGE_DIAGONAL]
    if diag.shape[0] == 0:
        return np.zeros((0, 3), np.intp)
    node = np.concatenate([diag[:, 0], diag[:, 1]])
    other = np.concatenate([diag[:, 1], diag[:, 0]])
    order = np.argsort(node, kind="stable")
    node, other = node[order], other[order]
    _, start, count = np.unique(node, return_index=True, return_counts=True)
    s2 = start[count == 2]
    joints = [np.stack([other[s2], node[s2], other[s2 + 1]], axis=1)]
    joints[0] = joints[0][_turn(xyz, *joints[0].T) <= max_turn_deg]
    # nodes with more diagonals: repeatedly the straightest pair of those left, all nodes of
    # one count of diagonals at once (round by round), in the order of a node-by-node loop
    # (by node, then round): the first of equal turns in the order of the pairs (a < b)
    found, keys = [], []
    for c in unique(count[count > 2]).tolist():
        s = start[count == c]
        ends = other[s[:, None] + np.arange(c)]  # (F, c)
        centre = node[s]
        a_idx, b_idx = np.triu_indices(c, 1)
        f = ends.shape[0]
        turn = _turn(xyz, ends[:, a_idx].ravel(), np.repeat(centre, a_idx.size),
                     ends[:, b_idx].ravel()).reshape(f, -1)
        alive = np.ones((f, c), bool)
        going = np.ones(f, bool)
        rows = np.arange(f)
        for round_ in range(c // 2):
            masked = np.where(alive[:, a_idx] & alive[:, b_idx], turn, np.inf)
            best = np.argmin(masked, axis=1)
            going &= masked[rows, best] <= max_turn_deg
            if not going.any():
                break
            at = rows[going]
            ia, ib = a_idx[best[at]], b_idx[best[at]]
            found.append(np.stack([ends[at, ia], centre[at], ends[at, ib]], axis=1))
            keys.append(np.stack([centre[at], np.full(at.size, round_)], axis=1))
            alive[at, ia] = False
            alive[at, ib] = False
    if found:
        key = np.concatenate(keys)
        joints.append(np.concatenate(found)[np.lexsort((key[:, 1], key[:, 0]))])
    return np.concatenate(joints).astype(np.intp)


def diagonal_turning_angles(grid: Grid, max_turn_deg: float = 60.0) -> np.ndarray:
    """Turning angles (degrees) along the lines formed by the diagonals of a triangular grid.

    One angle per joint of :func:`diagonal_joints` (same pairing rule and ``max_turn_deg``),
    the third family of rods of a triangulated grid, the rods whose kinks the paper's
    relaxation of triangular grids is said to remove.

    Returns
    -------
    (k,) float, one angle per continuation, in degrees; empty for a grid without diagonals.
    """
    joints = diagonal_joints(grid, max_turn_deg)
    return _turn(np.asarray(grid.xyz, float), *joints.T) if joints.size else np.zeros(0)


def member_chains(grid: Grid) -> list[np.ndarray]:
    """The continuous members as node sequences ordered by connectivity.

    Edges sharing ``(edge_roles, edge_lines)`` are linked at each node by the pairing of
    :func:`turning_angles` (straightest continuation; boundary loops run through their
    corners). Open chains run from one end to the other; a closed chain (a boundary loop)
    repeats its first node at the end. Diagonals are not members.

    Returns
    -------
    list of (k,) int arrays of node indices, in the order of the chains' first edges.
    """
    _require_grid(grid)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    lines = np.asarray(grid.edge_lines, np.int64)
    edge_a, edge_b, at_node, _, _ = _pairings(grid)
    partner: dict[tuple[int, int], int] = {}
    for a, b, v in zip(edge_a.tolist(), edge_b.tolist(), at_node.tolist(), strict=True):
        partner[(a, v)] = b
        partner[(b, v)] = a
    members = np.flatnonzero(lines >= 0).tolist()
    visited: set[int] = set()
    chains: list[np.ndarray] = []

    def walk(first: int, start_node: int) -> None:
        nodes = [start_node]
        e, v = first, start_node
        while True:
            visited.add(e)
            i, j = int(edges[e, 0]), int(edges[e, 1])
            v = j if v == i else i
            nodes.append(v)
            nxt = partner.get((e, v))
            if nxt is None or nxt in visited:
                break
            e = nxt
        chains.append(np.array(nodes, np.intp))

    for e in members:  # open chains first, from an end
        if e in visited:
            continue
        for end in (int(edges[e, 0]), int(edges[e, 1])):
            if (e, end) not in partner:
                walk(e, end)
                break
    for e in members:  # what is left are closed chains
        if e not in visited:
            walk(e, int(edges[e, 0]))
    return chains


# ----------------------------------------------------------------------------- joints
def _flat_faces(faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """Faces as ``(nodes (N,) int, sizes (nf,) int)``: the node cycles end to end."""
    sizes = np.fromiter(map(len, faces), np.intp, len(faces))
    return np.fromiter(chain.from_iterable(faces), np.intp, int(sizes.sum())), sizes


def _node_normals(xyz: np.ndarray, faces: Any, n: int) -> np.ndarray:
    """Area-weighted node normals from the faces (Newell's method), (n, 3), unnormalised."""
    normals = np.zeros((n, 3))
    flat, sizes = _flat_faces(faces)
    if sizes.size == 0:
        return normals
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    following = np.arange(1, flat.size + 1)
    following[starts[1:] - 1] = starts[:-1]  # each face's last node closes on its first
    following[-1] = starts[-1]
    p = xyz[flat]
    # sum over each face of p_i x p_(i+1): 2 * area * unit normal
    face_normal = np.add.reduceat(np.cross(p, p[following]), starts, axis=0)
    for axis in range(3):
        normals[:, axis] = np.bincount(flat, np.repeat(face_normal[:, axis], sizes),
                                       minlength=n)
    return normals


def joint_types(grid: Grid, angle_step_deg: float = 1.0) -> int:
    """Number of distinct joint (node) types (freeGrid joint similarity).

    Each node's star of unit member directions is described in a local frame whose normal is
    the area-weighted normal of the adjacent faces (the best-fit plane of the star where a
    node has no faces): going round the normal, the azimuth gap to the next member and the
    elevation of each member out of the tangent plane. Nodes of equal valence whose stars,
    with angles rounded to ``angle_step_deg`` degrees and compared up to a cyclic relabelling
    of the members, coincide are one type. The tolerance is therefore the rounding step:
    stars that differ by less than half a step in every angle are the same type unless a
    value sits on a rounding boundary. Nodes without members are not joints and not counted.

    All joints are handled at once: stars are padded to the largest valence and the padding
    is kept out of the sorting, the gaps and the rotations.
    """
    _require_grid(grid)
    check.number(angle_step_deg, "angle_step_deg", GridError, minimum=0.0, strict=True,
                 unit="deg")
    xyz = np.asarray(grid.xyz, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    n = xyz.shape[0]
    if edges.shape[0] == 0:
        return 0
    node = np.concatenate([edges[:, 0], edges[:, 1]])
    other = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.argsort(node, kind="stable")
    node, other = node[order], other[order]
    valence = np.bincount(node, minlength=n)
    offset = np.concatenate([[0], np.cumsum(valence)])
    direction = xyz[other] - xyz[node]
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    normals = _node_normals(xyz, grid.faces, n)
    joints = np.flatnonzero(valence > 0)
    k = valence[joints]  # (nj,)
    top = int(k.max())
    slot = np.arange(top)
    valid = slot[None, :] < k[:, None]  # (nj, top)
    last = (k - 1)[:, None]
    star = direction[offset[joints][:, None] + np.minimum(slot[None, :], last)]  # (nj, top, 3)
    nrm = normals[joints]
    # "no faces" is judged against the coordinates of the nodes of the same valence
    size = np.zeros(top + 1)
    np.maximum.at(size, k, np.abs(xyz[joints]).max(axis=1))
    weak = np.linalg.norm(nrm, axis=1) < 1e-12 * (1.0 + size[k])
    for kw in unique(k[weak]):  # no faces: the normal of the best-fit plane of the star
        rows = np.flatnonzero(weak & (k == kw))
        _, _, vh = np.linalg.svd(star[rows, :kw])
        nrm[rows] = vh[:, -1]
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    along = np.einsum("nkj,nj->nk", star, nrm)
    elevation = np.degrees(np.arcsin(np.clip(along, -1.0, 1.0)))
    tangent = star - along[..., None] * nrm[:, None, :]
    ref = tangent[:, 0]
    ref_len = np.linalg.norm(ref, axis=1, keepdims=True)
    ref = np.where(ref_len > 1e-12, ref / np.maximum(ref_len, 1e-300), _any_perp(nrm))
    side = np.cross(nrm, ref)
    azimuth = np.degrees(np.arctan2(np.einsum("nkj,nj->nk", tangent, side),
                                    np.einsum("nkj,nj->nk", tangent, ref))) % 360.0
    azimuth[~valid] = np.inf  # padding sorts last
    row = (np.arange(joints.size) * top)[:, None]
    sort = np.argsort(azimuth, axis=1, kind="stable") + row  # flat indices
    azimuth = azimuth.take(sort)
    elevation = elevation.take(sort)
    azimuth[~valid] = 0.0  # the padding, now last in every row
    following = np.where(slot[None, :] + 1 < k[:, None], slot[None, :] + 1, 0) + row
    gap = (azimuth.take(following) - azimuth) % 360.0  # 0 for k = 1
    gap[~valid] = 0.0
    elevation[~valid] = 0.0
    gap = np.round(gap / angle_step_deg).astype(np.int64)  # >= 0
    elevation = np.round(elevation / angle_step_deg).astype(np.int64)
    # each member's (gap, elevation) as one integer ordered as the pairs lexicographically
    low = int(elevation.min())
    feat = gap * (int(elevation.max()) - low + 1) + (elevation - low)  # (nj, top)
    keys = np.ascontiguousarray(np.concatenate([k[:, None], _canonical_rotation(feat, k)],
                                               axis=1))
    # distinct rows, compared as byte strings
    return int(np.unique(keys.view(np.dtype((np.void, keys.itemsize * keys.shape[1])))).size)


def _any_perp(nrm: np.ndarray) -> np.ndarray:
    trial = np.where(np.abs(nrm[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    perp = np.cross(nrm, trial)
    return perp / np.linalg.norm(perp, axis=1, keepdims=True)


def _canonical_rotation(feat: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Lexicographically smallest cyclic rotation of the first ``count[i]`` entries of each
    row of ``feat (n, k)`` int (the rest, padding, stays in place), ``(n, k)``."""
    n, k = feat.shape
    # rotation r of a row of c entries: entry j is (j + r) mod c (j < c), j itself after
    slot = np.arange(k)
    c = np.arange(k + 1)[:, None, None]
    table = np.where(slot[None, None, :] < c, (slot[None, None, :] + slot[None, :, None])
                     % np.maximum(c, 1), slot[None, None, :])  # (k + 1, r, j)
    rots = feat.take(table[count] + (np.arange(n) * k)[:, None, None])  # (n, r, j)
    alive = slot[None, :] < count[:, None]  # rotations r < count
    # compare whole rotations column by column; values that fit in 16 bits are packed four
    # to an unsigned 64-bit word first (the lexicographic order is the same)
    if feat.size and feat.min() >= 0 and feat.max() < 1 << 16:
        width = -(-k // 4) * 4
        padded = np.zeros((n, k, width), dtype=np.uint64)
        padded[:, :, :k] = rots
        words = padded.reshape(n, k, width // 4, 4)
        columns = ((words[..., 0] << np.uint64(48)) | (words[..., 1] << np.uint64(32))
                   | (words[..., 2] << np.uint64(16)) | words[..., 3])
        big = np.iinfo(np.uint64).max
    else:
        columns = rots
        big = np.iinfo(np.int64).max
    for col in range(columns.shape[2]):
        vals = np.where(alive, columns[:, :, col], big)
        alive &= vals == vals.min(axis=1, keepdims=True)
    first = np.argmax(alive, axis=1)
    return rots[np.arange(n), first]


# ----------------------------------------------------------------------------- planarity
def panel_planarity(grid: Grid) -> float:
    """freeGrid panel planarity: 1 + mean over faces of >= 4 nodes of (mean node distance to
    the face's least-squares plane / half the face perimeter). 1.0 is ideal (and the value
    when there are no such faces, e.g. a triangulated grid).

    The least-squares plane passes through the face's centroid, normal to the right singular
    vector of the smallest singular value of the centred nodes (metrics.md's SVD): the
    eigenvector of the smallest eigenvalue of their 3 x 3 scatter matrix, found in closed
    form (:func:`_least_squares_normals`); the distances agree with the SVD's to rounding.

    Examples
    --------
    >>> from gridkit.grid import Grid
    >>> tent = Grid(xyz=[[0, 0, 0], [1, 0, 0], [1, 1, 0.2], [0, 1, 0]],
    ...             uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
    ...             edges=[[0, 1], [1, 2], [2, 3], [3, 0]], faces=((0, 1, 2, 3),),
    ...             node_roles=[2, 2, 2, 2], node_loops=[0, 0, 0, 0],
    ...             boundary_t=[0.0, 0.25, 0.5, 0.75], edge_roles=[2, 2, 2, 2],
    ...             edge_lines=[0, 0, 0, 0], rod_length=1.0)
    >>> round(panel_planarity(tent), 6)
    1.024506
    """
    _require_grid(grid)
    xyz = np.asarray(grid.xyz, float)
    flat, sizes = _flat_faces(grid.faces)
    starts = np.cumsum(sizes) - sizes
    ratios = []
    for size in unique(sizes[sizes >= 4]).tolist():
        first = starts[sizes == size]
        p = xyz[flat[first[:, None] + np.arange(size)]]  # (nf, s, 3)
        centred = p - p.mean(axis=1, keepdims=True)
        normal = _least_squares_normals(centred)
        dist = np.abs(np.einsum("fsj,fj->fs", centred, normal)).mean(axis=1)
        perimeter = np.linalg.norm(np.roll(p, -1, axis=1) - p, axis=2).sum(axis=1)
        ratios.append(np.divide(dist, 0.5 * perimeter, out=np.zeros_like(dist),
                                where=perimeter > 0))
    if not ratios:
        return 1.0
    return float(1.0 + np.concatenate(ratios).mean())


def _least_squares_normals(centred: np.ndarray) -> np.ndarray:
    """Unit normals ``(nf, 3)`` of the total-least-squares planes of point sets ``centred
    (nf, s, 3)`` (each centred on its mean): the eigenvector of the smallest eigenvalue of
    the scatter matrix ``C = centred^T centred``, which is the SVD's last right singular
    vector (up to sign).

    The eigenvalue by the trigonometric closed form of a symmetric 3 x 3 matrix (Smith,
    CACM 1961), the eigenvector as the longest cross product of two rows of ``C - lambda I``
    (they span the plane orthogonal to it). Where the smallest eigenvalue is (near) double,
    so that no such product is well defined (collinear or coincident nodes), the normal
    comes from :func:`numpy.linalg.eigh`, any vector of that eigenspace fitting equally.
    """
    cx, cy, cz = (np.ascontiguousarray(centred[:, :, k]) for k in range(3))
    a, b, d = (np.einsum("fs,fs->f", u, u) for u in (cx, cy, cz))  # the diagonal of C
    x, y, z = (np.einsum("fs,fs->f", u, w) for u, w in ((cx, cy), (cx, cz), (cy, cz)))
    q = (a + b + d) / 3.0
    a, b, d = a - q, b - q, d - q  # C - q I
    half = np.sqrt((a * a + b * b + d * d + 2.0 * (x * x + y * y + z * z)) / 6.0)
    scale = np.where(half > 0.0, half, 1.0)
    det = a * (b * d - z * z) - x * (x * d - z * y) + y * (x * z - b * y)
    phi = np.arccos(np.clip(det / (2.0 * scale ** 3), -1.0, 1.0)) / 3.0
    shift = 2.0 * half * np.cos(phi + 2.0 * np.pi / 3.0)  # smallest eigenvalue - q
    a, b, d = a - shift, b - shift, d - shift  # rows (a x y), (x b z), (y z d) of C - lambda I
    normal = np.stack([x * z - y * b, y * x - a * z, a * b - x * x])  # row 0 x row 1
    length = np.einsum("kf,kf->f", normal, normal)
    for other in (np.stack([x * d - y * z, y * y - a * d, a * z - x * y]),   # row 0 x row 2
                  np.stack([b * d - z * z, z * y - x * d, x * z - b * y])):  # row 1 x row 2
        other_length = np.einsum("kf,kf->f", other, other)
        longer = other_length > length
        normal = np.where(longer, other, normal)
        length = np.where(longer, other_length, length)
    normal = (normal / np.sqrt(np.where(length > 0.0, length, 1.0))).T
    # a product under 1e-8 of |C - lambda I|^2 is rounding: the smallest eigenvalue is double
    rows_squared = a * a + b * b + d * d + 2.0 * (x * x + y * y + z * z)
    weak = np.flatnonzero(~(length > 1e-16 * rows_squared * rows_squared))
    if weak.size:
        scatter = np.einsum("fsi,fsj->fij", centred[weak], centred[weak])
        normal[weak] = np.linalg.eigh(scatter)[1][:, :, 0]
    return normal


# ----------------------------------------------------------------------------- fidelity
# Closest points come from gridkit.nurbs: Newton warm-started from the grid's own parameters
# (a node's uv, a member's mean uv, a boundary node's loop parameter), each result checked
# against a global seed (``verify``: Newton also from the nearest sample of a dense sampling
# wherever that lies in another basin of the distance; the nearer result is kept).

def _verified_max(local: np.ndarray, verify: Callable[[np.ndarray], np.ndarray],
                  rounding: float = 0.0) -> float:
    """Largest verified distance, verifying as few points as the maximum needs.

    ``local (k,)`` are warm-started closest-point distances, upper bounds of the verified
    ones; ``verify(indices)`` returns the verified distances of those points. Points are
    verified in decreasing order of ``local`` until the largest verified distance is at
    least the next bound: the result is the maximum over all points of the verified
    distance, as if every point had been verified. When every bound is at most
    ``rounding`` (m) the maximum is zero to rounding whatever verification would give, and
    the largest bound is returned as it is.
    """
    if local.size and float(local.max()) <= rounding:
        return float(local.max())
    order = np.argsort(local)[::-1]
    best, start, batch = -np.inf, 0, 8
    while start < order.size:
        best = max(best, float(np.max(verify(order[start : start + batch]))))
        start += batch
        if start >= order.size or best >= local[order[start]]:
            break
        batch *= 4
    return best


def _loop_distances(surface: Any, loop: Any, xyz: np.ndarray, t0: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Warm-started ``(t, distance)`` of ``xyz`` on the loop's 3D curve ``S(C(t))``, from
    the nodes' own loop parameters ``t0`` (a global search where one is not finite)."""
    t, dist = np.empty(xyz.shape[0]), np.empty(xyz.shape[0])
    warm = np.isfinite(t0)
    if warm.any():
        t[warm], _, dist[warm] = closest_points_on_surface_curve(surface, loop, xyz[warm],
                                                                 t0[warm])
    if not warm.all():
        t[~warm], _, dist[~warm] = closest_points_on_surface_curve(surface, loop, xyz[~warm])
    return t, dist


def deviations(grid: Any, trimmed: Any) -> dict[str, float | int]:
    """Fidelity to the design surface.

    Returns
    -------
    dict with ``surface_deviation_max`` (largest node distance to the surface, m, by closest
    points, not a uv look-up), ``midpoint_deviation_max`` (same for member midpoints),
    ``boundary_deviation_max`` (largest distance of a boundary or corner node to its own
    boundary curve in 3D, m) and ``outside_nodes`` (nodes whose closest surface point lies
    outside the outer loop or inside a hole by more than 1e-6 of the uv domain size).
    """
    _require_grid(grid)
    _require_trimmed(trimmed)
    surface = trimmed.surface
    xyz = np.asarray(grid.xyz, float)
    uv = np.asarray(grid.uv, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    out: dict[str, float | int] = {}
    rounding = 1e-12 * (float(np.abs(xyz).max(initial=0.0)) + 1.0)  # of distances, m
    if xyz.shape[0] == 0:
        return {"surface_deviation_max": 0.0, "midpoint_deviation_max": 0.0,
                "boundary_deviation_max": 0.0, "outside_nodes": 0}
    # every node verified: outside_nodes needs each node's closest point
    uv_c, _, dist = surface.closest_points(xyz, uv, verify=True)
    out["surface_deviation_max"] = float(dist.max())
    if edges.shape[0]:
        mid = 0.5 * (xyz[edges[:, 0]] + xyz[edges[:, 1]])
        uv_m, _, mdist = surface.closest_points(mid, 0.5 * (uv[edges[:, 0]] + uv[edges[:, 1]]))
        out["midpoint_deviation_max"] = _verified_max(
            mdist, lambda i: surface.closest_points(mid[i], uv_m[i], verify=True)[2],
            rounding)
    else:
        out["midpoint_deviation_max"] = 0.0
    loops_of = np.asarray(grid.node_loops, np.intp)
    bt = np.asarray(grid.boundary_t, float)
    worst = 0.0
    for index, loop in enumerate(trimmed.loops):
        nodes = np.flatnonzero(loops_of == index)
        if nodes.size:
            on = xyz[nodes]
            t, bdist = _loop_distances(surface, loop, on, bt[nodes])
            worst = max(worst, _verified_max(bdist, lambda i, loop=loop, on=on, t=t: (
                closest_points_on_surface_curve(surface, loop, on[i], t[i], verify=True)[2]),
                rounding))
    out["boundary_deviation_max"] = worst
    (u0, u1), (v0, v1) = surface.domain
    tol = 1e-6 * max(u1 - u0, v1 - v0)
    out["outside_nodes"] = int(np.count_nonzero(~trimmed.contains(uv_c, tolerance=tol)))
    return out


# ----------------------------------------------------------------------------- all
def measure(grid: Grid, trimmed: TrimmedSurface | None = None, *, fabrication_step: float = 0.005,
            short_fraction: float = 0.5, joint_angle_step_deg: float = 1.0
            ) -> dict[str, float | int]:
    """Every quality measure of shared/reference/metrics.md, as a plain dict of numbers.

    Parameters
    ----------
    grid : Grid
    trimmed : TrimmedSurface, optional
        When given, the fidelity measures are added (see :func:`deviations`).
    fabrication_step : float
        Rounding step (m) for ``length_classes``.
    short_fraction : float
        ``short_rods`` counts members shorter than this fraction of the rod length.
    joint_angle_step_deg : float
        Angle rounding step of :func:`joint_types` (degrees).

    Returns
    -------
    dict
        ``delta`` (eq 20, m), ``length_min``, ``length_mean``, ``length_max`` (m),
        ``length_cv``, ``short_rods``, ``beam_length_similarity``, ``panel_planarity``,
        ``joints`` (node count), ``joint_types``, ``length_classes``, ``members``,
        ``faces``, ``turning_max_deg``, ``turning_mean_deg``, ``turning_p95_deg`` and with
        ``trimmed``: ``surface_deviation_max``, ``midpoint_deviation_max``,
        ``boundary_deviation_max`` (m), ``outside_nodes``.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.generation import generate
    >>> roof = builtin_surface("relaxation_example")
    >>> grid = generate(roof, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
    >>> m = measure(grid, roof)
    >>> m["members"], m["outside_nodes"], round(m["delta"], 3)
    (175, 0, 0.844)
    """
    _require_grid(grid)
    if trimmed is not None:
        _require_trimmed(trimmed, optional=True)
    check.number(joint_angle_step_deg, "joint_angle_step_deg", GridError, minimum=0.0,
                 strict=True, unit="deg")
    result: dict[str, float | int] = {"delta": delta(grid)}
    result.update(length_stats(grid, fabrication_step=fabrication_step,
                               short_fraction=short_fraction))
    result["panel_planarity"] = panel_planarity(grid)
    result["joints"] = int(np.asarray(grid.xyz).shape[0])
    result["joint_types"] = joint_types(grid, joint_angle_step_deg)
    result["members"] = int(np.asarray(grid.edges).reshape(-1, 2).shape[0])
    result["faces"] = len(grid.faces)
    angles = turning_angles(grid)
    if angles.size:
        result["turning_max_deg"] = float(angles.max())
        result["turning_mean_deg"] = float(angles.mean())
        result["turning_p95_deg"] = float(np.percentile(angles, 95))
    else:
        result["turning_max_deg"] = result["turning_mean_deg"] = 0.0
        result["turning_p95_deg"] = 0.0
    if trimmed is not None:
        result.update(deviations(grid, trimmed))
    return result


# ----------------------------------------------------------------------------- validity
#: a member that is not a loop member may leave the domain by up to this fraction of the rod
#: length where it crosses a loop (the loops' own chords, the boundary members, lie off a
#: curved loop by their sagitta); farther is a ``loop_crossing``
LOOP_CROSSING_DEPTH = 0.01
#: samples along a member for the depth of a loop crossing
_CROSSING_SAMPLES = 33

#: the kinds of breach of the validity contract, in the order :func:`validity` reports them
VALIDITY_KINDS = ("face_angle", "face_area", "member_angle", "node_distance", "disconnected",
                  "member_crossing", "loop_crossing", "loop_order", "outside")


@dataclass(frozen=True)
class ValidityLimits:
    """The limits of the grid validity contract (:func:`validity`).

    Parameters
    ----------
    min_triangle_angle_deg : float, degrees, in (0, 60)
        No corner of a triangular face under this angle (3D). Default 10.
    min_quad_angle_deg : float, degrees, in (0, 90)
        No corner of a face of four or more nodes under this angle (3D). Default 20.
    min_face_area : float > 0, fraction of l^2
        No face whose area (3D vector area) is under this fraction of ``rod_length ** 2``.
        Default 0.01.
    min_member_angle_deg : float, degrees, in (0, 90)
        No two members at a node closer than this angle (3D). Default 10.
    merge_tolerance : float, fraction of l, in (0, 0.5)
        No two nodes closer than this fraction of the rod length (3D); the default 0.3 is
        :func:`gridkit.generation.generate`'s default ``merge_tolerance``.

    Examples
    --------
    >>> ValidityLimits().min_quad_angle_deg
    20.0
    >>> ValidityLimits(min_quad_angle_deg=95)
    Traceback (most recent call last):
    ...
    gridkit.errors.GridError: ValidityLimits.min_quad_angle_deg must be in (0, 90) degrees, got 95
    """

    min_triangle_angle_deg: float = 10.0
    min_quad_angle_deg: float = 20.0
    min_face_area: float = 0.01
    min_member_angle_deg: float = 10.0
    merge_tolerance: float = 0.3

    def __post_init__(self) -> None:
        bounds = {"min_triangle_angle_deg": (60.0, "degrees"), "min_quad_angle_deg":
                  (90.0, "degrees"), "min_face_area": (math.inf, "of l^2"),
                  "min_member_angle_deg": (90.0, "degrees"),
                  "merge_tolerance": (0.5, "of the rod length")}
        for f in fields(self):
            top, unit = bounds[f.name]
            name = f"ValidityLimits.{f.name}"
            value = check.number(getattr(self, f.name), name, GridError)
            if not 0.0 < value < top:
                span = f"> 0 ({unit})" if math.isinf(top) else f"in (0, {top:g}) {unit}"
                raise GridError(f"{name} must be {span}, got {getattr(self, f.name)!r}")
            object.__setattr__(self, f.name, value)

    def replace(self, **changes: Any) -> ValidityLimits:
        """A copy with some limits changed (an unknown name raises GridError)."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise GridError(f"unknown validity limit(s) {', '.join(unknown)}; valid: "
                            f"{', '.join(sorted(names))}")
        return replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        """The limits as plain numbers (``metrics.json``)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class Violation:
    """One spot where a grid breaks the validity contract (see :func:`validity`).

    Attributes
    ----------
    kind : str
        One of :data:`VALIDITY_KINDS`.
    message : str
        One line saying what is wrong where, and the limit.
    xyz : (3,) tuple of float
        Where (m): the node, the face's centre, the crossing point.
    value, limit : float
        The measured value and the contract's limit (degrees for angles, fractions of l for
        distances, of l^2 for areas; 0 where a count or a yes/no is meant).
    nodes, members, faces : tuple of int
        The node, member (edge) and face indices involved (0-based).
    loop : int
        The loop involved (0 outer, 1.. holes), -1 for none.
    """

    kind: str
    message: str
    xyz: tuple[float, float, float]
    value: float
    limit: float
    nodes: tuple[int, ...] = ()
    members: tuple[int, ...] = ()
    faces: tuple[int, ...] = ()
    loop: int = -1

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``metrics.json``)."""
        return {"kind": self.kind, "message": self.message, "xyz": list(self.xyz),
                "value": self.value, "limit": self.limit, "nodes": list(self.nodes),
                "members": list(self.members), "faces": list(self.faces), "loop": self.loop}


@dataclass(frozen=True)
class GridValidity:
    """The result of :func:`validity`: whether a grid meets the contract, and where not.

    Attributes
    ----------
    valid : bool
        No violation.
    violations : tuple of Violation
        Every breach, in the order of :data:`VALIDITY_KINDS`, the worst first within a kind.
    design_limits : tuple of Violation
        Corners where a loop itself turns more sharply than the angle limits (a spike of the
        outline): the two boundary members there meet at the loop's own angle, which no grid
        on that outline can open. Listed, not violations.
    limits : ValidityLimits
        The limits checked.
    """

    valid: bool
    violations: tuple[Violation, ...]
    design_limits: tuple[Violation, ...]
    limits: ValidityLimits

    @property
    def counts(self) -> dict[str, int]:
        """Violations per kind (every kind of :data:`VALIDITY_KINDS`, zeros included)."""
        out = dict.fromkeys(VALIDITY_KINDS, 0)
        for v in self.violations:
            out[v.kind] += 1
        return out

    def summary(self, max_items: int = 3) -> str:
        """One line: valid, or the counts per kind and the first ``max_items`` messages."""
        if self.valid:
            return "valid grid (the validity contract holds)"
        counts = ", ".join(f"{k} {c}" for k, c in self.counts.items() if c)
        first = "; ".join(v.message for v in self.violations[:max_items])
        more = len(self.violations) - max_items
        tail = f"; and {more} more" if more > 0 else ""
        return f"{len(self.violations)} validity violation(s) ({counts}): {first}{tail}"

    def to_dict(self, max_items: int = 100) -> dict[str, Any]:
        """Plain data for ``metrics.json``: ``valid``, ``counts``, ``limits``, the first
        ``max_items`` ``violations`` and ``design_limits`` (each :meth:`Violation.to_dict`) and
        ``truncated`` (how many violations were left out)."""
        return {"valid": self.valid, "counts": self.counts, "limits": self.limits.to_dict(),
                "violations": [v.to_dict() for v in self.violations[:max_items]],
                "truncated": max(0, len(self.violations) - max_items),
                "design_limits": [v.to_dict() for v in self.design_limits[:max_items]]}


class GridValidityWarning(UserWarning):
    """A grid was returned that breaks the validity contract somewhere (the message names
    the spots; ``validity(grid, trimmed)`` lists them all)."""


def _point(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def _at(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in p) + ")"


def _corner_angles(xyz: np.ndarray, prev: np.ndarray, node: np.ndarray, nxt: np.ndarray
                   ) -> np.ndarray:
    """Angles (degrees) at ``node`` between the directions to ``prev`` and ``next`` (3D)."""
    from gridkit.flattening._lattice import _cross3  # np.cross's products, bit for bit

    at = xyz.take(node, axis=0)
    e1, e2 = xyz.take(prev, axis=0) - at, xyz.take(nxt, axis=0) - at
    cross = row_norms(np.stack(_cross3(e1, e2), axis=1))
    return np.degrees(np.arctan2(cross, np.einsum("ij,ij->i", e1, e2)))


def validity(grid: Grid, trimmed: TrimmedSurface | None = None,
             limits: ValidityLimits | None = None, *, kinds: Iterable[str] | None = None,
             **changes: Any) -> GridValidity:
    """Check a grid against the validity contract: a grid an engineer can use.

    The contract (limits from :class:`ValidityLimits`, ``l`` the rod length):

    - ``face_angle``: no face corner under ``min_triangle_angle_deg`` (triangles) or
      ``min_quad_angle_deg`` (faces of four or more nodes), measured in 3D;
    - ``face_area``: no face of area under ``min_face_area * l**2`` (3D vector area);
    - ``member_angle``: no two members leaving a node less than ``min_member_angle_deg``
      apart (3D);
    - ``node_distance``: no two nodes closer than ``merge_tolerance * l`` (3D);
    - ``disconnected``: every node, and so every loop, connected to the rest of the grid
      by members;
    - ``member_crossing``: no two members crossing or overlapping, and no node lying on a
      member it is not an end of (in uv, the grid's planar embedding);
    - ``loop_crossing`` (with ``trimmed``): no member crossing a loop away from its own ends
      and running more than ``LOOP_CROSSING_DEPTH`` (0.01) l outside the domain there
      (:func:`leave_depth`; a loop member is only held to the other loops: it is a chord of
      its own);
    - ``loop_order`` (with ``trimmed``): the boundary members of each loop join its nodes in
      their order along the loop, all the way round;
    - ``outside`` (with ``trimmed``): no node outside the outer loop or inside a hole (beyond
      1e-6 of the uv domain size), and no member that is not a loop member running outside
      from end to end (more than ``LOOP_CROSSING_DEPTH`` l out: a member between two nodes of
      a hole, across it).

    The corner of a loop sharper than the angle limits (a spike of the outline, its two
    boundary members meeting at the loop's own angle) breaks no rule: it is listed in
    ``design_limits``.

    Parameters
    ----------
    grid : Grid
    trimmed : TrimmedSurface, optional
        The trimmed surface the grid was made on; without it the checks that need the loops
        (``loop_crossing``, ``loop_order``, ``outside``) are skipped.
    limits : ValidityLimits, optional
        Default: ``ValidityLimits()``.
    kinds : iterable of str, optional
        Only these kinds of :data:`VALIDITY_KINDS` are checked (default: every kind); the
        result's ``valid`` then says that the grid breaks none of them. For example
        ``kinds=("face_angle", "face_area")`` checks the faces alone, in a small part of the
        time of the whole contract.
    **changes
        Single limits replacing those of ``limits`` (for example ``merge_tolerance=0.2``).

    Returns
    -------
    GridValidity

    Raises
    ------
    GridError
        A grid or trimmed surface of the wrong type, a bad limit, or an unknown kind.

    Examples
    --------
    >>> from gridkit.cases import builtin_surface
    >>> from gridkit.generation import generate
    >>> roof = builtin_surface("relaxation_example")
    >>> grid = generate(roof, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
    >>> report = validity(grid, roof)
    >>> report.valid, report.counts["face_angle"]
    (True, 0)
    >>> validity(grid, roof, min_quad_angle_deg=89).summary()  # doctest: +ELLIPSIS
    '... validity violation(s) (face_angle ...): face ... has a corner of ... deg at node ...'
    """
    _require_grid(grid)
    if trimmed is not None:
        _require_trimmed(trimmed, optional=True)
    if limits is None:
        limits = ValidityLimits()
    elif not isinstance(limits, ValidityLimits):
        raise GridError(f"limits must be a ValidityLimits or None, got {type(limits).__name__}")
    if changes:
        limits = limits.replace(**changes)
    if kinds is None:
        want = set(VALIDITY_KINDS)
    else:
        want = set(kinds) if not isinstance(kinds, str) else {kinds}
        unknown = sorted(want - set(VALIDITY_KINDS))
        if unknown:
            raise GridError(f"unknown validity kind(s) {', '.join(map(repr, unknown))}; the "
                            f"kinds are {', '.join(VALIDITY_KINDS)}")
    found: dict[str, list[tuple[float, Violation]]] = {k: [] for k in VALIDITY_KINDS}
    design: list[Violation] = []
    xyz = np.asarray(grid.xyz, float)
    uv = np.asarray(grid.uv, float)
    edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
    edge_roles = np.asarray(grid.edge_roles)
    edge_lines = np.asarray(grid.edge_lines)
    node_roles = np.asarray(grid.node_roles)
    node_loops = np.asarray(grid.node_loops)
    rod = _rod_length(grid)
    n, m = xyz.shape[0], edges.shape[0]

    def add(kind: str, severity: float, violation: Violation) -> None:
        found[kind].append((severity, violation))

    boundary_edge = edge_roles == _EDGE_BOUNDARY
    key_of: dict[tuple[int, int], int] = {}  # member of each node pair, made when first asked

    def loop_side(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether each pair (a, b) is joined by a boundary member."""
        if not key_of:
            for k, (i, j) in enumerate(edges.tolist()):
                key_of[(min(i, j), max(i, j))] = k
        out = np.zeros(a.size, bool)
        for s, (i, j) in enumerate(zip(a.tolist(), b.tolist(), strict=True)):
            k = key_of.get((min(i, j), max(i, j)))
            out[s] = k is not None and bool(boundary_edge[k])
        return out

    # --- faces: corner angles and areas ---------------------------------------------
    faces = grid.faces  # a Grid's faces have 3 nodes or more (it checks them): kept whole
    if len(faces) and int(np.fromiter(map(len, faces), np.intp, len(faces)).min()) < 3:
        faces = [f for f in faces if len(f) >= 3]
    if faces and want & {"face_angle", "face_area"}:
        flat, sizes = _flat_faces(faces)
        face_id = np.repeat(np.arange(sizes.size), sizes)
        start = np.concatenate([[0], np.cumsum(sizes)[:-1]])[face_id]
        local = np.arange(flat.size) - start
        prev = flat[start + (local - 1) % sizes[face_id]]
        nxt = flat[start + (local + 1) % sizes[face_id]]
        angle = _corner_angles(xyz, prev, flat, nxt)
        limit = np.where(sizes[face_id] == 3, limits.min_triangle_angle_deg,
                         limits.min_quad_angle_deg)
        low = np.flatnonzero(angle < limit)
        if low.size:
            sharp_loop = (node_roles[flat[low]] == _NODE_CORNER) & loop_side(prev[low], flat[low]) \
                & loop_side(flat[low], nxt[low])
            for c, own in zip(low.tolist(), sharp_loop.tolist(), strict=True):
                f, i = int(face_id[c]), int(flat[c])
                v = Violation(
                    "face_angle", f"face {f} has a corner of {angle[c]:.3g} deg at node {i} "
                    f"{_at(xyz[i])}, under {limit[c]:g} deg", _point(xyz[i]), float(angle[c]),
                    float(limit[c]), nodes=(int(prev[c]), i, int(nxt[c])), faces=(f,),
                    loop=int(node_loops[i]))
                if own:
                    design.append(replace(v, message=v.message + " (the loop's own corner)"))
                else:
                    add("face_angle", -float(angle[c]), v)
        # vector areas: 1/2 |sum (p_i - c) x (p_(i+1) - c)| about each face's centroid
        corner = xyz.take(flat, axis=0)
        centre = np.stack([np.bincount(face_id, corner[:, a]) / sizes for a in range(3)], 1)
        at_face = centre.take(face_id, axis=0)
        p, q = corner - at_face, xyz.take(nxt, axis=0) - at_face
        vec = np.stack([np.bincount(face_id, c, minlength=sizes.size)
                        for c in np.cross(p, q).T], axis=1)
        area = 0.5 * row_norms(vec) / (rod * rod)
        for f in np.flatnonzero(area < limits.min_face_area).tolist():
            add("face_area", float(area[f]), Violation(
                "face_area", f"face {f} near {_at(centre[f])} has an area of {area[f]:.3g} "
                f"l^2, under {limits.min_face_area:g} l^2", _point(centre[f]), float(area[f]),
                limits.min_face_area, nodes=tuple(int(i) for i in faces[f]), faces=(f,)))

    # --- members at each node ---------------------------------------------------------
    if m and "member_angle" in want:
        node = np.concatenate([edges[:, 0], edges[:, 1]])
        other = np.concatenate([edges[:, 1], edges[:, 0]])
        member = np.concatenate([np.arange(m), np.arange(m)])
        order = np.argsort(node, kind="stable")
        node, other, member = node[order], other[order], member[order]
        first = np.searchsorted(node, np.arange(n))
        valence = np.bincount(node, minlength=n)
        width = int(valence.max())
        # padded stars: (n, width) member directions
        slot = np.arange(node.size) - first[node]
        direction = np.full((n, width, 3), np.nan)
        d = xyz.take(other, axis=0) - xyz.take(node, axis=0)
        length = row_norms(d)
        at = node * width + slot                   # each star slot, in the arrays' rows
        direction.reshape(-1, 3)[at] = d / np.where(length > 0, length, 1.0)[:, None]
        ids = np.full((n, width), -1)
        ids.reshape(-1)[at] = member
        ends = np.full((n, width), -1)
        ends.reshape(-1)[at] = other
        a_idx, b_idx = np.triu_indices(width, 1)
        cos = np.einsum("nkd,nkd->nk", direction.take(a_idx, axis=1),
                        direction.take(b_idx, axis=1))
        with np.errstate(invalid="ignore"):
            pair_angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        close = np.argwhere(pair_angle < limits.min_member_angle_deg)
        for i, k in close.tolist():
            ea, eb = int(ids[i, a_idx[k]]), int(ids[i, b_idx[k]])
            v = Violation(
                "member_angle", f"members {ea} and {eb} leave node {i} {_at(xyz[i])} "
                f"{pair_angle[i, k]:.3g} deg apart, under {limits.min_member_angle_deg:g} deg",
                _point(xyz[i]), float(pair_angle[i, k]), limits.min_member_angle_deg,
                nodes=(i, int(ends[i, a_idx[k]]), int(ends[i, b_idx[k]])), members=(ea, eb),
                loop=int(node_loops[i]))
            own = (node_roles[i] == _NODE_CORNER and boundary_edge[ea] and boundary_edge[eb])
            if own:
                design.append(replace(v, message=v.message + " (the loop's own corner)"))
            else:
                add("member_angle", float(pair_angle[i, k]), v)

    # --- node spacing -----------------------------------------------------------------
    if n > 1 and "node_distance" in want:
        from scipy.spatial import cKDTree

        tol = limits.merge_tolerance * rod
        pairs = cKDTree(xyz).query_pairs(tol, output_type="ndarray")
        if pairs.size:
            dist = row_norms(xyz[pairs[:, 0]] - xyz[pairs[:, 1]]) / rod
            for (i, j), dd in zip(pairs.tolist(), dist.tolist(), strict=True):
                mid = 0.5 * (xyz[i] + xyz[j])
                add("node_distance", dd, Violation(
                    "node_distance", f"nodes {i} and {j} near {_at(mid)} are {dd:.3g} l apart, "
                    f"closer than the merge tolerance {limits.merge_tolerance:g} l",
                    _point(mid), dd, limits.merge_tolerance, nodes=(i, j)))

    # --- connectivity -----------------------------------------------------------------
    if n > 1 and "disconnected" in want:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        graph = coo_matrix((np.ones(m), (edges[:, 0], edges[:, 1])), shape=(n, n))
        count, label = connected_components(graph, directed=False)
        if count > 1:
            sizes_c = np.bincount(label, minlength=count)
            main = int(np.argmax(sizes_c))
            for c in range(count):
                if c == main:
                    continue
                members_c = np.flatnonzero(label == c)
                loops_c = unique(node_loops[members_c])
                where = xyz[members_c].mean(axis=0)
                if loops_c.size == 1 and loops_c[0] >= 0:
                    name = "the outer loop" if loops_c[0] == 0 else f"hole {int(loops_c[0])}"
                    what = f"{name} ({members_c.size} nodes)"
                else:
                    what = f"{members_c.size} nodes"
                add("disconnected", -float(members_c.size), Violation(
                    "disconnected", f"{what} near {_at(where)} not connected to the rest of "
                    "the grid by any member", _point(where), float(members_c.size), 0.0,
                    nodes=tuple(int(i) for i in members_c[:50]),
                    loop=int(loops_c[0]) if loops_c.size == 1 else -1))

    # --- crossings in uv --------------------------------------------------------------
    scale = float((column_max(uv) - column_min(uv)).max()) if n else 0.0
    if trimmed is not None:
        (u0, u1), (v0, v1) = trimmed.surface.domain
        scale = max(u1 - u0, v1 - v0)
    if m > 1 and "member_crossing" in want:
        import shapely

        from gridkit.guides import box_pairs, self_crossings

        a0, a1 = uv.take(edges[:, 0], axis=0), uv.take(edges[:, 1], axis=0)
        ia, ib, pts, _, _ = self_crossings(a0, a1)               # each pair once, ia < ib
        shared = ((edges[ia, 0] == edges[ib, 0]) | (edges[ia, 0] == edges[ib, 1])
                  | (edges[ia, 1] == edges[ib, 0]) | (edges[ia, 1] == edges[ib, 1]))
        seen: set[tuple[int, int]] = set()
        for a, b in zip(ia[~shared].tolist(), ib[~shared].tolist(), strict=True):
            seen.add((a, b))
            where = 0.25 * (xyz[edges[a, 0]] + xyz[edges[a, 1]] + xyz[edges[b, 0]]
                            + xyz[edges[b, 1]])
            add("member_crossing", 0.0, Violation(
                "member_crossing", f"members {a} and {b} cross near {_at(where)}",
                _point(where), 0.0, 0.0, nodes=(*map(int, edges[a]), *map(int, edges[b])),
                members=(a, b)))
        # a node on a member it is not an end of (overlapping members, T-junctions): the
        # nodes whose boxes come within eps of a member's box other than their own members'
        # (numpy, box_pairs) are the only ones shapely is asked about, on the tree of every
        # member (so each hit comes in the order the whole query gives it)
        eps = 1e-9 * max(scale, 1e-300)
        ni, mk = box_pairs(uv, uv, a0, a1, pad=eps)
        other = (edges[mk, 0] != ni) & (edges[mk, 1] != ni)
        ni, mk = ni[other], mk[other]
        # of those, the nodes within 2 eps of such a member (numpy, rounding far below eps):
        # a superset of those shapely finds within eps, and for a grid without such nodes
        # (the usual case) shapely is not asked at all
        a0_mk = a0.take(mk, axis=0)
        seg = a1.take(mk, axis=0) - a0_mk
        rel = uv.take(ni, axis=0) - a0_mk
        along = np.einsum("ij,ij->i", seg, seg)
        t = np.clip(np.einsum("ij,ij->i", rel, seg) / np.where(along > 0, along, 1.0), 0.0, 1.0)
        gap = row_norms(rel - t[:, None] * seg)
        near = unique(ni[gap <= 2.0 * eps])
        pi = mi = np.zeros(0, np.int64)
        if near.size:
            tree = shapely.STRtree(shapely.linestrings(np.stack([a0, a1], axis=1)))
            pi, mi = tree.query(shapely.points(uv[near]), predicate="dwithin", distance=eps)
            pi = near[pi]
        off = (edges[mi, 0] != pi) & (edges[mi, 1] != pi)
        for i, k in zip(pi[off].tolist(), mi[off].tolist(), strict=True):
            add("member_crossing", 0.0, Violation(
                "member_crossing", f"node {i} {_at(xyz[i])} lies on member {k} "
                f"({int(edges[k, 0])}-{int(edges[k, 1])}), which it is not an end of",
                _point(xyz[i]), 0.0, 0.0, nodes=(i, *map(int, edges[k])), members=(k,)))

    if trimmed is not None and want & {"loop_crossing", "loop_order", "outside"}:
        _loop_checks(grid, trimmed, add, xyz, uv, edges, boundary_edge, edge_lines,
                     node_roles, node_loops, scale)

    violations = tuple(v for kind in VALIDITY_KINDS if kind in want
                       for _, v in sorted(found[kind], key=lambda item: item[0]))
    return GridValidity(valid=not violations, violations=violations,
                        design_limits=tuple(design), limits=limits)


def leave_depth(trimmed: TrimmedSurface, uv_a: np.ndarray, uv_b: np.ndarray,
                xyz_a: np.ndarray, xyz_b: np.ndarray, samples: int = _CROSSING_SAMPLES
                ) -> np.ndarray:
    """How far straight members leave the trimmed domain (m, about; 0 inside).

    Each member, from ``uv_a`` to ``uv_b`` (``(k, 2)``, ends at ``xyz_a``, ``xyz_b``
    ``(k, 3)``), is sampled at ``samples`` points in uv; the largest uv distance of a sample
    outside the domain (its sampled polygon) from the domain is turned into metres by the
    member's own scale (its 3D length over its uv length).

    Returns
    -------
    (k,) float, m
    """
    k = uv_a.shape[0]
    if k == 0:
        return np.zeros(0)
    t = np.linspace(0.0, 1.0, samples)[None, :, None]
    points = ((1.0 - t) * uv_a[:, None] + t * uv_b[:, None]).reshape(-1, 2)
    gap = np.zeros(points.shape[0])
    out = ~trimmed.contains(points)  # prepared and fast; distances only for what is out
    if out.any():
        # a sample outside lies no farther from the domain than the nearest sample of its
        # member that contains() counts inside (within its band of the polygon): the bound
        # that lets the distance look only at the ring segments near it
        rows = out.reshape(k, samples)
        index = np.broadcast_to(np.arange(samples), rows.shape)
        before = np.maximum.accumulate(np.where(rows, -1, index), axis=1)
        after = np.minimum.accumulate(np.where(rows, samples, index)[:, ::-1], axis=1)[:, ::-1]
        reach = np.where(before >= 0, index - before, samples)
        reach = np.minimum(reach, np.where(after < samples, after - index, samples))
        step = row_norms(uv_b - uv_a) / max(samples - 1, 1)
        bound = np.where(reach < samples, reach * step[:, None], np.inf).reshape(-1)
        gap[out] = trimmed._outside_distance(points.compress(out, axis=0), bound.compress(out))
    gap = gap.reshape(k, -1).max(axis=1)
    metres = row_norms(xyz_b - xyz_a)
    per_metre = row_norms(uv_b - uv_a) / np.maximum(metres, 1e-300)
    return gap / np.maximum(per_metre, 1e-300)


def _loop_checks(grid: Any, trimmed: Any, add: Callable[[str, float, Violation], None],
                 xyz: np.ndarray, uv: np.ndarray, edges: np.ndarray, boundary_edge: np.ndarray,
                 edge_lines: np.ndarray, node_roles: np.ndarray, node_loops: np.ndarray,
                 scale: float) -> None:
    """The checks of :func:`validity` that need the loops: loop crossings, loop order and
    containment."""
    from gridkit.guides import segment_crossings

    tol = 1e-6 * scale
    n_loops = len(trimmed.loops)
    # --- members leaving the domain ---------------------------------------------------
    rings = [np.asarray(trimmed.loop_uv(k), float) for k in range(n_loops)]
    b0, b1, bloop = trimmed._ring_segments()
    rod = float(grid.rod_length)
    limit = LOOP_CROSSING_DEPTH * rod
    if edges.shape[0]:
        a0, a1 = uv.take(edges[:, 0], axis=0), uv.take(edges[:, 1], axis=0)
        ia, ib, _, fa, _ = segment_crossings(a0, a1, b0, b1)
        loop = bloop[ib]
        own = boundary_edge[ia] & (edge_lines[ia] == loop)
        seg = row_norms(a1.take(ia, axis=0) - a0.take(ia, axis=0))
        # crossings within 1e-3 of a member's length of its ends are where it meets a loop
        inner = (fa * seg > 1e-3 * seg + tol) & ((1.0 - fa) * seg > 1e-3 * seg + tol)
        crossed = {}
        for k, lp in zip(ia[~own & inner].tolist(), loop[~own & inner].tolist(),
                         strict=True):
            crossed.setdefault(k, lp)
        # line members (and diagonals): how far they leave the domain, if they meet a loop
        on_loop = node_roles != _NODE_INTERIOR
        cand = np.flatnonzero(~boundary_edge & (on_loop[edges[:, 0]] | on_loop[edges[:, 1]]
                                                | isin(np.arange(edges.shape[0]),
                                                          list(crossed))))
        ends = edges.take(cand, axis=0)
        depth = leave_depth(trimmed, a0.take(cand, axis=0), a1.take(cand, axis=0),
                            xyz.take(ends[:, 0], axis=0), xyz.take(ends[:, 1], axis=0))
        for k, d in zip(cand[depth > limit].tolist(), depth[depth > limit].tolist(),
                        strict=True):
            i, j = int(edges[k, 0]), int(edges[k, 1])
            where = 0.5 * (xyz[i] + xyz[j])
            lp = crossed.get(k)
            if lp is None:  # no loop crossed: it runs outside from end to end
                add("outside", -d / rod, Violation(
                    "outside", f"member {k} ({i}-{j}) runs outside the trimmed domain near "
                    f"{_at(where)} ({d / rod:.3g} l out)", _point(where), d / rod,
                    LOOP_CROSSING_DEPTH, nodes=(i, j), members=(k,)))
                continue
            name = "the outer loop" if lp == 0 else f"hole {lp}"
            add("loop_crossing", -d / rod, Violation(
                "loop_crossing", f"member {k} ({i}-{j}) crosses {name} near {_at(where)}, "
                f"running {d / rod:.3g} l outside the domain (more than "
                f"{LOOP_CROSSING_DEPTH:g} l)", _point(where), d / rod, LOOP_CROSSING_DEPTH,
                nodes=(i, j), members=(k,), loop=int(lp)))
        # loop members: only into the other loops (a loop member is a chord of its own)
        import shapely

        for k, lp in crossed.items():
            if not boundary_edge[k]:
                continue
            i, j = int(edges[k, 0]), int(edges[k, 1])
            t = np.linspace(0.0, 1.0, _CROSSING_SAMPLES)[:, None]
            samples = (1.0 - t) * uv[i] + t * uv[j]
            ring = shapely.LinearRing(rings[lp])
            inside_ring = shapely.contains_xy(shapely.Polygon(rings[lp]), samples[:, 0],
                                              samples[:, 1])
            wrong = inside_ring if lp >= 1 else ~inside_ring
            if not wrong.any():
                continue
            metres = float(np.linalg.norm(xyz[j] - xyz[i]))
            per_metre = float(np.linalg.norm(uv[j] - uv[i])) / max(metres, 1e-300)
            d = float(shapely.distance(shapely.points(samples[wrong]), ring).max())
            d /= max(per_metre, 1e-300)
            if d <= limit:
                continue
            where = 0.5 * (xyz[i] + xyz[j])
            name = "the outer loop" if lp == 0 else f"hole {lp}"
            add("loop_crossing", -d / rod, Violation(
                "loop_crossing", f"member {k} ({i}-{j}) of loop {int(edge_lines[k])} crosses "
                f"{name} near {_at(where)}, {d / rod:.3g} l into it", _point(where), d / rod,
                LOOP_CROSSING_DEPTH, nodes=(i, j), members=(k,), loop=int(lp)))
    # --- loop order -------------------------------------------------------------------
    bt = np.asarray(grid.boundary_t, float)
    on_loop = node_roles != _NODE_INTERIOR
    for k, curve in enumerate(trimmed.loops):
        ids = np.flatnonzero(on_loop & (node_loops == k))
        name = "the outer loop" if k == 0 else f"hole {k}"
        if ids.size == 0:
            where = np.asarray(trimmed.loop_xyz(k, 16), float).mean(axis=0)
            add("loop_order", 0.0, Violation(
                "loop_order", f"{name} has no nodes: it is not framed by the grid",
                _point(where), 0.0, 0.0, loop=k))
            continue
        t0, t1 = curve.domain
        ids = ids[np.argsort(np.mod(bt[ids] - t0, t1 - t0), kind="stable")]
        mine = np.flatnonzero(boundary_edge & (edge_lines == k))
        want = {(min(a, b), max(a, b)) for a, b in zip(ids.tolist(), np.roll(ids, -1).tolist(),
                                                      strict=True) if a != b}
        have = {(min(a, b), max(a, b)) for a, b in edges[mine].tolist()}
        wrong = sorted(have - want) + sorted(want - have)
        for a, b in wrong[:20]:
            mid = 0.5 * (xyz[a] + xyz[b])
            verb = "joins" if (a, b) in have else "has no boundary member between"
            add("loop_order", 0.0, Violation(
                "loop_order", f"{name} {verb} nodes {a} and {b} near {_at(mid)}, "
                + ("which are not next to each other along it" if (a, b) in have
                   else "which are next to each other along it"), _point(mid), 0.0, 0.0,
                nodes=(a, b), loop=k))
    # --- containment ------------------------------------------------------------------
    inside = trimmed.contains(uv, tolerance=tol)
    for i in np.flatnonzero(~inside).tolist():
        add("outside", 0.0, Violation(
            "outside", f"node {i} {_at(xyz[i])} lies outside the trimmed domain",
            _point(xyz[i]), 0.0, 0.0, nodes=(i,), loop=int(node_loops[i])))
