"""Fair relaxation: a converged energy minimisation in the surface's own parameters.

The grid's nodes move in the coordinates that keep them where they belong: every free interior
node in the surface parameters ``(u, v)``, every free boundary node along its trimming loop by
the loop parameter ``t``; corners (and the nodes in ``Grid.fixed``) stay. A state is therefore
always exactly on the surface and on its loops, and the pulls of eqs 14-15 have nothing to do.

The energy is a sum of squared, dimensionless residuals (lengths in units of the rod length l)::

    E = sum_members     w_m^2 ((L_m - l) / l)^2                          length (eq 12's springs)
      + sum_line_joints w_f^2 |P_n (d_out - d_in)|^2                     fairness
      + sum_free_nodes  w_a^2 |x - x_0|^2 / l^2                          anchor
      + sum_corners     w_b^2 b(theta; f, s)^2                           angle barrier
      + sum_members     w_b^2 b(L / l; f, s)^2                           length barrier
      + sum_node_pairs  w_b^2 b(D / l; f, s)^2                           spacing barrier

    b(v; f, s) = (s - f) / (v - f) - 1 for f < v < s, else 0 (zero at the soft limit s,
                 infinite at the floor f)

* **length**: every member towards the rod length l (the paper's slack length of eq 12), with a
  weight per kind of member (:class:`FairParams`): members along the guide-lines, the cut pieces
  where a line meets a loop, the loop members themselves, the diagonals of triangular grids.
* **fairness**: at every joint of a continuous member (consecutive members of one a/b line, and of
  one line of diagonals), the difference of the unit directions of the member leaving and the
  member entering the joint (the second difference of the line, normalised by the member lengths),
  projected onto the surface's tangent plane at the joint's input position by ``P_n = I - n n^T``
  (two residuals per joint: the components on an orthonormal basis of that plane). Its length is
  ``2 sin(turn / 2)`` for an in-surface turn, so the term penalises kinks (the turning angle of
  the fluidity measure) and not the surface's own curvature, which no node can remove.
* **anchor**: a weak pull of every free node towards its input position, so that the grid keeps
  the layout the guide-lines gave it and the problem has no flat directions.
* **barriers**: on every face corner angle (away from 0, and for corners that turn the face's way,
  from 180 degrees), every member length and the distance of every two nodes of a face that no
  member joins. The floor ``f`` is the hard limit (``min_angle_deg``, ``min_length``,
  ``min_node_distance``), or 10% below the input value where the input already lies under it (a
  short cut piece at a loop); such barriers start raised, and are raised again while the value
  stays under its hard limit (penalty continuation, a few rounds), so the target is met wherever
  the geometry allows.
* **turning cap**: a run that ends with a joint of an a/b line turning more than the input's
  sharpest turn plus ``turning_cap_deg`` resumes with a hinge
  ``w_t (|d_out - d_in| - 2 sin(cap / 2))`` on every joint past the cap (``w_t`` the cap weight
  times the fairness weight), counted in the fairness term (a continuation like the
  barriers': grids that end within the cap are as without it).

The solver is Levenberg-Marquardt on the sparse Jacobian (Nielsen's damping update, Marquardt
scaling), each step solved by block-Jacobi preconditioned conjugate gradients on the damped
normal equations. A trial step is accepted only if it lowers the energy and leaves the grid valid
(the guard): no guarded face corner flips in uv and no face turns over, no corner angle, member
or node pair falls to its floor, every interior node stays in the trimmed domain, every face with
a nearly straight corner stays simple, no two members cross (nor a node lies on a member) that
did not in the input (those three tested exactly, on candidates kept in neighbour lists that
are renewed only where nodes have moved further than a margin); a step that fails is halved a
few times before the damping is raised. A trial that passes the guard is judged by its residuals
alone; the Jacobian (five to seven times their cost) is evaluated for the accepted trial only, as
the next step's (on the 1M-node stadium 16 of the 39 trials that passed the guard did not lower
the energy enough, and each had cost a Jacobian).
The run stops when the scaled gradient (the largest cosine between the residual vector and a
Jacobian column), the step, or the relative energy decrease achieved or predicted falls under its
tolerance, or when no valid step lowers the energy (a minimum on the guard's wall); the
:class:`~gridkit.relaxation.RelaxReport` says which, after how many iterations, and gives every
energy term before and after. Nothing can diverge: every accepted state is valid and lower.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from itertools import chain
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from gridkit import _validate as check
from gridkit._rows import isin, row_max, row_norms, unique
from gridkit.errors import RelaxError
from gridkit.metrics import (
    LOOP_CROSSING_DEPTH,
    ValidityLimits,
    delta_of_lengths,
    diagonal_joints,
    leave_depth,
    line_joints,
)
from gridkit.relaxation._report import RelaxReport, replaced

if TYPE_CHECKING:
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["FairParams", "relax_fair", "ENERGY_TERMS"]

# roles (the Grid contract, gridkit.grid)
_NODE_INTERIOR = 0
_NODE_CORNER = 2
_EDGE_A, _EDGE_B, _EDGE_BOUNDARY, _EDGE_DIAGONAL = 0, 1, 2, 3

#: the energy terms, in the order of the residual vector
ENERGY_TERMS = ("length", "fairness", "anchor", "angle_barrier", "length_barrier",
                "spacing_barrier")

# diagonals continue one another across a node when they turn by at most this much
_DIAGONAL_MAX_TURN_DEG = 60.0
# face corners that turn less than this (sine of the turn, 15 degrees) in the input, nearly
# straight corners where a loop member meets a cut piece that runs almost along the loop, are
# not held to their turn: they may become slightly reflex, as long as their face stays simple
_GUARD_MIN_SINE = math.sin(math.radians(15.0))
# where the input is already below a hard limit, the guard's wall lies this margin below it
_FLOOR_MARGIN = 0.1
# _dot: OpenBLAS runs a dot product of more than this many entries on several threads, which
# on a busy machine costs 100 times the work (measured here: 3.8 us at 10,000 entries, 360 us
# at 10,001); longer vectors are summed in chunks of this size
_BLAS_DOT_MAX = 10_000
# the inexact steps: conjugate-gradient relative residual and iteration cap. The cap truncates
# the last, nearly flat steps (measured on the stadium at 27k nodes: two of 21 steps took 1,643
# and 2,000 iterations, 90% of all, for 0.1% of the energy); a truncated step is still a descent
# step. The forcing term (the CG tolerance relative to the gradient) lies between these bounds:
# loose (0.1) far from the solution, where an accurate step is wasted on a model that is about
# to change, tight where the gradient falls fast. Measured on the stadium with ftol 1e-4 (27k
# nodes; 99k): bounds (1e-4, 1e-2) and cap 500, 19 steps and 1,389 CG iterations (18, 1,711);
# (1e-4, 0.1) and 500, 20 and 893; (1e-4, 0.1) and 300, 20 and 695 (16, 740), the same delta
# to 1e-4 and p95 turning to 0.002 deg; cap 200 or 120 took as long or longer (more steps)
_CG_RTOL = (1e-4, 0.1)  # the forcing term's bounds (Eisenstat-Walker, choice 2)
_CG_MAXITER = 300
# a step that breaks the guard or does not lower the energy is halved this many times before
# the damping is raised
_BACKTRACKS = 3
# this many accepted steps in a row that lower the energy by less than ftol end the run, and
# so do this many that together lower it by less than _CRAWL_FTOL of itself
_STALLED_STEPS = 3
_CRAWL_STEPS = 10
_CRAWL_FTOL = 1e-5
# penalty continuation: rounds, and the factor on the barrier of a missed hard target
_BOOST_ROUNDS = 4
_BOOST_FACTOR = 4.0
# give up on a step when the damping grows beyond this factor of the Hessian diagonal
_MU_MAX = 1e12
# a step refused whole (every trial), predicting less than this many times ftol of the
# energy (1% at the default ftol; never with ftol = 0), after steps were kept: converged at a
# kink of the energy (_minimise)
_KINK_FTOL_FACTOR = 100.0

MAX_ITERATIONS = 10_000_000  # as the particle spring's (ParticleSpringParams)

# the cut pieces (members with an end on a loop) are held inside the domain: samples along
# each, and the guard's share of the validity contract's depth (sparse samples miss a little)
_LEAVE_SAMPLES = 17
_LEAVE_MARGIN = 0.8
# quad corners are held this far above the contract's limit (deg): the final placement of the
# boundary nodes on their loops moves a corner held at 20.0 to 19.9 (a random roof)
_QUAD_MARGIN_DEG = 0.5
# the guard's margin for a node on a member it is not an end of, a fraction of the surface's
# uv span (the validity contract counts 1e-9 of it)
_TOUCH_FRACTION = 1e-6

# the guard's neighbour lists (_Neighbours): candidate pairs within this fraction of the
# median member's uv extent, found again once a node has moved that far
_NEIGHBOUR_PAD = 0.25

# ... all of them found again at once when more than this share of the members would be
_RENEW_ALL = 0.2

# the cells of _DomainCells (the inside test of the cut pieces' samples), this fraction of the
# median cut piece's uv extent
_CELL_FRACTION = 0.1

# the per-step records of RelaxReport.history
_HISTORY = ("energy", "delta", "max_step", "gradient", "damping", "cg_iterations")


@dataclass(frozen=True)
class FairParams:
    """Weights, limits and stopping rule of the fair relaxation (see the module docstring).

    Parameters
    ----------
    length_weight : float >= 0
        Weight of the members along the guide-lines (roles a/b) in the length term.
    cut_weight : float >= 0
        Weight of the cut pieces: members along a guide-line or diagonals with an end on a loop.
        Their rest length is l like every member's: measured on the case studies, the rest
        length l with the same weight as the lines gave lower delta at equal fluency than the
        cut pieces' input lengths (which leave every short piece short) or a larger weight
        (which kinks the lines next to the loops).
    loop_weight : float >= 0
        Weight of the loop members (role boundary), rest length l. Their input lengths are set
        by where the lines meet the loop (0.3 l to 1.7 l); pulling them to l slides the boundary
        nodes along the loops, which fairness then spreads into smooth bends.
    diagonal_weight : float >= 0
        Weight of the diagonals of triangular grids, rest length l.
    fairness_weight : float >= 0
        Weight of the fairness term along the a/b lines: the designer's trade-off between even
        lengths (low) and fluent lines (high). ``0`` gives pure length relaxation. The default
        5 kept the p95 turning along the a/b lines within 1 degree of the generated grid on
        every case study and on 78 of 80 random roofs with holes (2.5: on 53 of 80), and
        lowers delta by 11-24% on the case studies (2.5: 14-29%).
    diagonal_fairness_weight : float >= 0
        Weight of the fairness term along the lines of diagonals of triangular grids (higher
        values straighten the diagonals at the a/b lines' expense). The default 2 lowered
        the diagonals' p95 turning on 15 of the 16 triangle grids checked (the 16th's
        diagonals are straight as generated; 1: on the same 15, by less) and on 35 of 37
        random roofs (1: 32), for up to 0.7% of delta, the a/b lines' p95 within 0.7 deg
        of the generated grid's on the 16 (docs/method.md).
    anchor_weight : float >= 0
        Weight of the pull towards the input positions.
    barrier_weight : float > 0
        Weight of the three barriers.
    soft_angle_deg, min_angle_deg : float, degrees, 0 < min_angle_deg < soft_angle_deg < 90
        The angle barrier starts at ``soft_angle_deg``; no face corner that starts at or above
        ``min_angle_deg`` ends below it, and one that starts below is lifted to it where the
        geometry allows (it may not fall under 90% of its input angle). A corner of a face
        of four or more nodes is held so at the validity contract's quad limit
        (:attr:`gridkit.metrics.ValidityLimits.min_quad_angle_deg`, 20 deg, and 0.5 deg)
        where that is higher, its barrier starting as much higher (30.5 deg with the
        defaults): the relaxed quad meets the contract where the generated one did. The same
        limits hold a guarded corner away from 180 degrees.
    soft_length, min_length : float, fractions of l, 0 < min_length < soft_length <= 1
        The same for member lengths (measured on 80 random roofs: a soft limit above 0.6 l
        pushed the many cut pieces of 0.6-0.7 l and bent more lines near the loops).
    soft_node_distance, min_node_distance : float, fractions of l, 0 < min < soft <= 1
        The same for the distance between two nodes of one face that are not joined by a member.
    iterations : int, 1 <= iterations <= 10 million
        Iteration budget (accepted or rejected Levenberg-Marquardt steps).
    gtol : float >= 0
        Stop when every ``|J_i^T r| / (|J_i| |r|) < gtol`` (the scaled gradient).
    xtol : float >= 0
        Stop when an accepted step moves no node by more than ``xtol * l``.
    ftol : float >= 0
        Stop when an accepted step lowers the energy by less than ``ftol`` times the energy
        (or the next is predicted to). At the default 1e-4 the case studies end with the delta
        of ``ftol=1e-6`` to 0.0003 m and the p95 turning to 0.05 deg, in up to half the time
        (the last steps of a large grid lower the energy by 1e-5 to 1e-6 each, at the
        conjugate-gradient cap). A step refused in every trial while predicting less than
        100 ``ftol`` of the energy also ends the run, once steps have been kept (a kink of the
        energy at a barrier's onset, which more damping does not get past). 0 turns both off.
    fix_corners : bool
        Keep the corner nodes fixed (their loops turn there). ``False`` lets them slide along
        their loops like other boundary nodes, even where ``grid.fixed`` marks them (its
        default); the other nodes marked in ``grid.fixed`` always stay.
    turning_cap_deg : float >= 0, degrees
        The turning cap: no joint of an a/b line may end turning more than the input's
        sharpest turn along those lines plus this margin. Where the minimisation ends past
        it (a line of two members across a loop's curve, whose middle node moves where a cut
        piece is lengthened to ``min_length``: +6 to +8 deg seen), a hinge
        ``w_t (|d_out - d_in| - 2 sin(cap / 2))`` on every joint past the cap is added to the
        fairness term and the minimisation resumed (a continuation, as for the barriers: a
        grid that ends within the cap is relaxed exactly as without it). The default 4.5
        keeps the largest turning within 5 degrees of the input's.
    turning_cap_weight : float >= 0
        The hinge's weight as a multiple of ``fairness_weight``: ``w_t = turning_cap_weight *
        fairness_weight`` (50 at the defaults; the cap is a stiffer fairness on the joints
        past it, so ``fairness_weight = 0`` stays a pure length relaxation); ``0`` turns the
        cap off.
    """

    length_weight: float = 1.0
    cut_weight: float = 1.0
    loop_weight: float = 1.0
    diagonal_weight: float = 1.0
    fairness_weight: float = 5.0
    diagonal_fairness_weight: float = 2.0
    anchor_weight: float = 0.02
    barrier_weight: float = 1.0
    soft_angle_deg: float = 20.0
    min_angle_deg: float = 10.0
    soft_length: float = 0.6
    min_length: float = 0.5
    soft_node_distance: float = 0.45
    min_node_distance: float = 0.3
    iterations: int = 200
    gtol: float = 1e-5
    xtol: float = 1e-4
    ftol: float = 1e-4
    fix_corners: bool = True
    turning_cap_deg: float = 4.5
    turning_cap_weight: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            label = f"FairParams.{name}"
            if name == "fix_corners":
                value = check.boolean(value, label, RelaxError)
            elif name == "iterations":
                value = check.integer(value, label, RelaxError, minimum=1,
                                      maximum=MAX_ITERATIONS)
            else:
                value = check.number(value, label, RelaxError, minimum=0.0,
                                     strict=name == "barrier_weight")
            object.__setattr__(self, name, value)
        for soft, hard, top, unit in (("soft_angle_deg", "min_angle_deg", 90.0, "degrees"),
                                      ("soft_length", "min_length", 1.0, "of l"),
                                      ("soft_node_distance", "min_node_distance", 1.0, "of l")):
            s, h = getattr(self, soft), getattr(self, hard)
            if not 0 < h < s <= top:
                raise RelaxError(f"FairParams needs 0 < {hard} < {soft} <= {top:g} ({unit}), "
                                 f"got {hard}={h!r}, {soft}={s!r}")

    def replace(self, **overrides: Any) -> FairParams:
        """A copy with some parameters changed (unknown names raise RelaxError)."""
        return replaced(self, "fair relaxation ", overrides)


# ------------------------------------------------------------------------------ topology
def _corners(faces: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every face corner as (prev, node, next, face, size), flat arrays."""
    sizes = np.fromiter(map(len, faces), np.intp, len(faces))
    if sizes.size and sizes.min() < 3:  # (a Grid's faces have three nodes or more)
        faces = [f for f in faces if len(f) >= 3]
        sizes = sizes[sizes >= 3]
    if not sizes.size:
        empty = np.zeros(0, np.intp)
        return empty, empty, empty, empty, empty
    node = np.fromiter(chain.from_iterable(faces), np.intp, int(sizes.sum()))
    face = np.repeat(np.arange(sizes.size), sizes)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])[face]
    local = np.arange(node.size) - start
    size = sizes[face]
    prev = node[start + (local - 1) % size]
    nxt = node[start + (local + 1) % size]
    return prev, node, nxt, face, size


def _face_pairs(faces: Any, edges: np.ndarray) -> np.ndarray:
    """Pairs ``(k, 2)`` of nodes of one face that no member joins (quad diagonals, ...)."""
    by_size: dict[int, list[Any]] = {}
    for f in faces:
        if len(f) >= 4:
            by_size.setdefault(len(f), []).append(f)
    pairs = []
    for k, group in by_size.items():  # the faces of k nodes as one (F, k) array
        nodes = np.asarray(group, np.intp).reshape(-1, k)
        a, b = zip(*[(a, b) for a in range(k) for b in range(a + 2, k if a else k - 1)],
                   strict=True)
        pairs.append(np.stack([nodes[:, list(a)].ravel(), nodes[:, list(b)].ravel()], axis=1))
    if not pairs:
        return np.zeros((0, 2), np.intp)
    return _unjoined(_unique_rows(np.sort(np.concatenate(pairs), axis=1)), edges)


def _unique_rows(pairs: np.ndarray) -> np.ndarray:
    """The distinct rows of ``pairs (k, 2)`` (non-negative ints), sorted (as
    ``np.unique(pairs, axis=0)`` gives them, by one key per row: several times faster)."""
    if not pairs.size:
        return pairs.reshape(0, 2).astype(np.intp)
    n = int(pairs.max()) + 1
    key = unique(pairs[:, 0].astype(np.int64) * n + pairs[:, 1])
    return np.stack([key // n, key % n], axis=1).astype(np.intp)


def _unjoined(pairs: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The rows of ``pairs (k, 2)`` (each sorted) that no member of ``edges (m, 2)`` joins."""
    if not (pairs.size and edges.size):
        return pairs
    n = int(max(pairs.max(), edges.max())) + 1
    key_e = np.sort(edges, axis=1) @ np.array([n, 1])
    return pairs[~isin(pairs @ np.array([n, 1]), key_e)]


#: loop nodes that share no face but lie within this many rod lengths of each other at the
#: start (an outline and a hole a gap apart, two stretches of one loop across a neck) are
#: held apart like a face's node pairs: they may slide along their loops towards each other
_LOOP_PAIR_REACH = 2.0


def _loop_pairs(pairs: np.ndarray, x: np.ndarray, loop_nodes: np.ndarray, edges: np.ndarray,
                reach: float) -> np.ndarray:
    """``pairs (k, 2)`` (sorted rows, unique) with the pairs of ``loop_nodes`` within
    ``reach`` (m) of each other in ``x (n, 3)`` that no member joins, added: the node pairs
    the spacing barrier and the guard hold at least ``min_node_distance`` apart."""
    if loop_nodes.size < 2:
        return pairs
    from scipy.spatial import cKDTree

    near = cKDTree(x[loop_nodes]).query_pairs(reach, output_type="ndarray")
    if not near.size:
        return pairs
    near = _unjoined(np.sort(loop_nodes[near], axis=1), edges)
    return _unique_rows(np.concatenate([pairs.reshape(-1, 2), near]).astype(np.intp))


def _wall(hard: float, start: np.ndarray) -> np.ndarray:
    """What the guard holds a value above, and where its barrier becomes infinite: the hard
    limit, or ``_FLOOR_MARGIN`` below the input value where the input lies under it. A value
    that starts above its hard limit never ends below it; one that starts below may not get
    much worse, and its barrier, raised by the penalty continuation of ``relax_fair`` where
    needed, lifts it."""
    return np.minimum(hard, (1.0 - _FLOOR_MARGIN) * start)


def _band(value: np.ndarray, floor: np.ndarray, soft: float, weight: float | np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """The inverse barrier ``w ((s - f) / (v - f) - 1)`` (zero at the soft limit s, infinite at
    the floor f) and its derivative in v, for values in (f, s)."""
    gap = value - floor
    r = weight * ((soft - floor) / gap - 1.0)
    return r, -weight * (soft - floor) / gap**2


def _joint_bends(x: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """``|d_out - d_in|`` (k,) at the joints ``(k, 3)`` (node before, joint, node after) of
    positions ``x`` (n, 3), the difference of the members' unit directions: ``2 sin(turn / 2)``
    of the joint's turning angle."""
    a, b, c = joints.T
    xb = x.take(b, axis=0)
    e1, e2 = xb - x.take(a, axis=0), x.take(c, axis=0) - xb
    return row_norms(e2 / row_norms(e2)[:, None] - e1 / row_norms(e1)[:, None])


def _turn_uv(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed turn ``(b - a) x (c - b)`` of uv corners a -> b -> c, each ``(k, 2)``."""
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - b[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - b[:, 0])


def _tangent_basis(normal: np.ndarray) -> np.ndarray:
    """Orthonormal bases ``(k, 2, 3)`` of the planes normal to ``normal`` ``(k, 3)``: rows
    ``t1, t2`` with ``t1 x t2`` along the normal, so that ``I - n n^T = t1 t1^T + t2 t2^T``."""
    n = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    helper = np.zeros_like(n)
    helper[np.arange(n.shape[0]), np.argmin(np.abs(n), axis=1)] = 1.0
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return np.stack([t1, np.cross(n, t1)], axis=1)


def _angles(x: np.ndarray, prev: np.ndarray, node: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """Angles (radians) at ``node`` of the corners ``prev - node - next``."""
    at = x.take(node, axis=0)  # (take: the gathers at a third of fancy indexing's cost)
    e1 = x.take(prev, axis=0) - at
    e2 = x.take(nxt, axis=0) - at
    cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), np.einsum("ij,ij->i", e1, e2))


class _DomainCells:
    """:meth:`gridkit.trim.TrimmedSurface.contains` for many points, the same answers faster:
    the uv plane cut into square cells of side ``size``; a cell that no loop passes within a
    cell of (*clear*) lies wholly on one side of every loop, and so does a run of clear cells
    along a row: its cells' points are answered by the centre of its first cell (tested once,
    when the cells are made); the points of the other cells are tested exactly.

    The cells near a loop are those of the 3 x 3 neighbourhoods of samples of the loops'
    polygon (:meth:`~gridkit.trim.TrimmedSurface.polygon`) spaced at most ``size / 2``: a
    point of a loop lies within ``size / 4`` of a sample, so a cell holding one, or a point
    within ``contains``'s band of one (``CHORD_TOLERANCE`` of the domain, far under a cell),
    is not clear. Where more than half the points of a call lie in cells near a loop (cells
    grown to fit ``_MAX_CELLS`` on a large grid), the cells stand aside and ``contains``
    answers. Measured on British Museum case 1 triangle: 17 samples of each of its 536
    cut pieces, 1.11 ms a state by ``contains``, 0.56 ms by the cells (a quarter of the samples
    lie in cells near a loop)."""

    _MAX_CELLS = 8_000_000  # (one byte each)

    def __init__(self, trimmed: TrimmedSurface, size: float) -> None:
        import shapely

        from gridkit.trim import CHORD_TOLERANCE

        self.trimmed = trimmed
        poly = trimmed.polygon()
        lo_x, lo_y, hi_x, hi_y = poly.bounds
        span = max(hi_x - lo_x, hi_y - lo_y, 1e-300)
        (u0, u1), (v0, v1) = trimmed.surface.domain
        domain = max(u1 - u0, v1 - v0, span)
        size = max(size, span * math.sqrt(1.0 / self._MAX_CELLS), 1e-300)
        # the band of contains (CHORD_TOLERANCE of the domain) must lie well inside a cell
        self.active = size > 10.0 * CHORD_TOLERANCE * domain
        self.size = size
        self.origin = np.array([lo_x - 2.0 * size, lo_y - 2.0 * size])
        self.shape = (int(math.ceil((hi_y - lo_y) / size)) + 5,
                      int(math.ceil((hi_x - lo_x) / size)) + 5)  # (rows: v, columns: u)
        # 0: clear, outside; 1: clear, inside; 2: near a loop
        self.state = np.zeros(self.shape, np.int8)
        for ring in (poly.exterior, *poly.interiors):
            xy = shapely.get_coordinates(ring)
            a, b = xy[:-1], xy[1:]
            steps = np.maximum(np.ceil(np.hypot(*(b - a).T) / (0.5 * size)), 1).astype(np.intp)
            seg = np.repeat(np.arange(a.shape[0]), steps)
            f = (np.arange(seg.size) - np.repeat(np.cumsum(steps) - steps, steps)) / steps[seg]
            pts = np.concatenate([a[seg] + f[:, None] * (b - a)[seg], xy[-1:]])
            cell = self._cells(pts)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    self.state[cell[:, 1] + dy, cell[:, 0] + dx] = 2
        # the cells run by run along each row (a run: cells all near a loop, or all clear): a
        # clear run crosses no loop, so the centre of its first cell classifies it
        flat = self.state.reshape(-1)
        cols = self.shape[1]
        change = np.empty(flat.size, bool)
        change[0] = True
        np.not_equal(flat[1:], flat[:-1], out=change[1:])
        change[::cols] = True
        starts = np.flatnonzero(change)
        value = flat[starts].copy()
        clear = np.flatnonzero(value != 2)
        at = starts[clear]
        centre = self.origin + (np.stack([at % cols, at // cols], axis=1) + 0.5) * size
        value[clear] = trimmed.contains(centre)
        self.state = np.repeat(value, np.diff(np.append(starts, flat.size))).reshape(self.shape)

    def _cells(self, uv: np.ndarray) -> np.ndarray:
        return np.floor((uv - self.origin) / self.size).astype(np.intp)

    def contains(self, uv: np.ndarray) -> np.ndarray:
        """Which of the points ``uv (k, 2)`` lie in the trimmed domain (as ``contains``)."""
        if not self.active or uv.shape[0] == 0:
            return self.trimmed.contains(uv)
        cell = self._cells(uv)
        rows, cols = self.shape
        within = (cell[:, 0] >= 0) & (cell[:, 0] < cols) & (cell[:, 1] >= 0) & (cell[:, 1] < rows)
        # a point beyond the cells lies two cells or more outside the domain's bounds
        flat = np.where(within, cell[:, 1] * cols + cell[:, 0], 0)
        now = np.where(within, self.state.reshape(-1)[flat], 0)
        inside = now == 1
        near = np.flatnonzero(now == 2)
        if near.size:
            inside[near] = self.trimmed.contains(uv[near])
        if near.size > 0.5 * uv.shape[0]:  # cells too coarse for these points: no gain
            self.active = False
        return inside


class _BoxGrid:
    """Axis-aligned boxes (low and high corners, ``(k, 2)`` each) in a uniform grid of cells
    as large as the largest box, each box entered in the cell of its low corner, in cell
    order: the boxes meeting a box of no more than a cell lie in three runs of cells (three
    rows), found by binary search. Boxes can be moved (their cells sorted again); a moved box
    larger than a cell makes the cells anew."""

    _OFFSET = 1 << 30  # cell indices, shifted positive
    _WIDTH = 1 << 31

    def __init__(self, lo: np.ndarray, hi: np.ndarray, size: float = 0.0) -> None:
        self._build(lo, hi, size)

    def _build(self, lo: np.ndarray, hi: np.ndarray, size: float = 0.0) -> None:
        self.lo, self.hi = lo.copy(), hi.copy()
        extent = float((hi - lo).max()) if lo.size else 0.0
        span = float((hi.max(axis=0) - lo.min(axis=0)).max()) if lo.size else 1.0
        self.size = max(1.0001 * extent, size, 1e-9 * span, 1e-300)
        self.origin = lo.min(axis=0) if lo.size else np.zeros(2)
        self.key = self._key(lo)
        self._sort()

    def _cells(self, xy: np.ndarray) -> np.ndarray:
        return np.floor((xy - self.origin) / self.size).astype(np.int64) + self._OFFSET

    def _key(self, lo: np.ndarray) -> np.ndarray:
        cell = self._cells(lo)
        return cell[:, 1] * self._WIDTH + cell[:, 0]

    def _sort(self) -> None:
        self.order = np.argsort(self.key, kind="stable")
        self.sorted = self.key[self.order]

    def move(self, which: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """New corners ``lo``, ``hi`` for the boxes ``which``."""
        self.lo[which], self.hi[which] = lo, hi
        if lo.size and float((hi - lo).max()) > self.size:
            self._build(self.lo, self.hi, self.size)
            return
        self.key[which] = self._key(lo)
        self._sort()

    def meeting(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs ``(i, j)`` of query boxes ``lo[i]``-``hi[i]`` (``(k, 2)``, none larger than a
        cell) and boxes ``j`` of the grid that touch or overlap."""
        c0 = self._cells(lo - self.size)
        c1 = self._cells(hi)
        starts, counts = [], []
        for row in range(3):
            y = (c0[:, 1] + row) * self._WIDTH
            first = np.searchsorted(self.sorted, y + c0[:, 0], "left")
            last = np.searchsorted(self.sorted, y + c1[:, 0], "right")
            starts.append(first)
            counts.append(np.where(c0[:, 1] + row <= c1[:, 1], last - first, 0))
        start = np.concatenate(starts)
        count = np.concatenate(counts)
        total = int(count.sum())
        qi = np.repeat(np.tile(np.arange(lo.shape[0]), 3), count)
        at = np.repeat(start - (np.cumsum(count) - count), count) + np.arange(total)
        j = self.order[at]
        meet = np.ones(qi.size, bool)
        for axis in (0, 1):  # coordinate by coordinate (see _meeting_pairs)
            meet &= (np.maximum(lo[qi, axis], self.lo[j, axis])
                     <= np.minimum(hi[qi, axis], self.hi[j, axis]))
        return qi[meet], j[meet]


def _meeting_pairs(lo: np.ndarray, hi: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair ``(i, j)``, ``i < j``, of axis-aligned boxes (low and high corners, ``(k, 2)``
    each) that touch or overlap, each pair once, in no particular order: a sweep in strips.

    The plane is cut into horizontal strips of ``height`` (about the median box: a box then
    lies in one or two strips); each box is entered in every strip it overlaps, the entries
    sorted by strip and low x, and each entry's candidates are the later entries of its strip
    whose low x is at most its high x (a binary search): the pairs that overlap in x, about
    twice the pairs that meet. A pair found in two strips is kept in the strip of its overlap's
    low corner only (the higher of the two boxes' first strips: floor is monotonic). Measured
    on British Museum case 1 triangle (4,788 members and 1,687 nodes as boxes): 3.8 ms (8.1 ms
    with the box test as one reduction over rows of two), against 13 ms for the two searches by
    cells of :func:`gridkit.guides.box_pairs` (which look at the boxes of cells as large as the
    largest box), the same pairs.
    """
    empty = np.zeros(0, np.intp)
    k = lo.shape[0]
    if k < 2:
        return empty, empty
    xmin, ymin = float(lo[:, 0].min()), float(lo[:, 1].min())
    xspan = float(hi[:, 0].max()) - xmin
    yspan = float(hi[:, 1].max()) - ymin
    # no more than about 4 sqrt(k) strips, nor strips below rounding of the span
    height = max(height, yspan / (4.0 * math.sqrt(k)), 1e-12 * max(xspan, yspan), 1e-300)
    first = np.floor((lo[:, 1] - ymin) / height).astype(np.int64)
    last = np.floor((hi[:, 1] - ymin) / height).astype(np.int64)
    count = last - first + 1
    box = np.repeat(np.arange(k), count)
    strip = first[box] + np.arange(box.size) - np.repeat(np.cumsum(count) - count, count)
    # one float key per entry: strips a pitch apart, low x within (exact enough: the last
    # test below is exact, and the search reaches a little beyond each high x)
    pitch = 2.0 * xspan + 1.0
    key = strip * pitch + (lo[box, 0] - xmin)
    order = np.argsort(key, kind="stable")
    key, box, strip = key[order], box[order], strip[order]
    reach = strip * pitch + (hi[box, 0] - xmin)
    end = np.searchsorted(key, reach + 1e-12 * pitch * (1.0 + strip), "right")
    n = np.maximum(end - np.arange(key.size) - 1, 0)
    at = np.repeat(np.arange(key.size), n)
    partner = at + 1 + np.arange(at.size) - np.repeat(np.cumsum(n) - n, n)
    i, j = box[at], box[partner]
    # the exact test coordinate by coordinate on 1-d arrays (a reduction over rows of two,
    # .all(axis=1), cost three times the rest together)
    meet = np.maximum(first[i], first[j]) == strip[at]
    for axis in (0, 1):
        low, high = lo[:, axis].copy(), hi[:, axis].copy()
        meet &= np.maximum(low[i], low[j]) <= np.minimum(high[i], high[j])
    i, j = i[meet], j[meet]
    return np.minimum(i, j), np.maximum(i, j)


class _Neighbours:
    """The guard's candidate pairs, kept with a margin (a Verlet list) and renewed node by node.

    Member pairs that could cross, (node, member) pairs where the node could come within
    ``eps`` of the member, and the interior nodes that could reach a loop, are those whose
    boxes (each grown by ``pad``) meet at the nodes' reference positions. While no node is
    further than ``pad - eps`` (in u or v) from its reference, every pair that crosses (or
    touches) now is among the candidates, and every interior node that is not a candidate is
    on the same side of every loop as at its reference: the exact tests on the candidates
    alone give what they give on all pairs. A node further away takes its present position
    as its reference, and the candidates of the members it ends (and its own) are found
    again (:class:`_BoxGrid`); the rest are kept. Where that is more than ``_RENEW_ALL`` of
    the members, every node takes its present position and all candidates are found anew
    (:func:`_meeting_pairs`).
    """

    def __init__(self, trimmed: TrimmedSurface, ei: np.ndarray, ej: np.ndarray,
                 interior: np.ndarray, eps: float, pad: float,
                 contains: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        import shapely

        self.trimmed, self.ei, self.ej, self.interior = trimmed, ei, ej, interior
        # the inside test (TrimmedSurface.contains, or the same answers by _DomainCells)
        self.contains = trimmed.contains if contains is None else contains
        self.eps = eps
        self.pad = max(pad, 2.0 * eps)
        self.limit = self.pad - eps
        start, end, _ = trimmed._ring_segments()
        self.ring_tree = shapely.STRtree(shapely.linestrings(np.stack([start, end], axis=1)))
        self.ref: np.ndarray | None = None
        self.renewed = 0  # nodes given a new reference (the first build counts them all)

    def _member_boxes(self, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r0, r1 = self.ref[self.ei[members]], self.ref[self.ej[members]]
        return np.minimum(r0, r1) - self.pad, np.maximum(r0, r1) + self.pad

    def _node_boxes(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self.ref[nodes]
        return r - self.pad, r + self.pad

    def _apart(self, ia: np.ndarray, ib: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a0, a1, b0, b1 = self.ei[ia], self.ej[ia], self.ei[ib], self.ej[ib]
        keep = (a0 != b0) & (a0 != b1) & (a1 != b0) & (a1 != b1)
        return ia[keep], ib[keep]

    def _off(self, node: np.ndarray, member: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        keep = (self.ei[member] != node) & (self.ej[member] != node)
        return node[keep], member[keep]

    def _build(self, uv: np.ndarray) -> None:
        """Every reference at ``uv``, every candidate found anew."""
        self.ref = uv.copy()
        self.renewed += uv.shape[0]
        m, n = self.ei.size, uv.shape[0]
        member_lo, member_hi = self._member_boxes(np.arange(m))
        node_lo, node_hi = self._node_boxes(np.arange(n))
        # the member and node boxes in one sweep: member pairs, and (member, node) pairs
        # (members come first, so a mixed pair is (member, m + node))
        i, j = _meeting_pairs(np.concatenate([member_lo, node_lo]),
                              np.concatenate([member_hi, node_hi]),
                              float(np.median(member_hi[:, 1] - member_lo[:, 1])) if m else 0.0)
        both = j < m
        self.cross_a, self.cross_b = self._apart(i[both], j[both])
        mixed = (i < m) & (j >= m)
        self.touch_node, self.touch_member = self._off(j[mixed] - m, i[mixed])
        self.members = _BoxGrid(member_lo, member_hi)
        self.nodes = _BoxGrid(node_lo, node_hi, size=self.members.size)
        self.near = np.zeros(self.interior.size, bool)
        self.far_out = np.zeros(self.interior.size, bool)
        self._loop_status(np.arange(self.interior.size))

    def _loop_status(self, which: np.ndarray) -> None:
        """Near a loop, or (far from every loop) outside the domain, for the interior nodes
        at positions ``which`` of ``interior``, from their references."""
        import shapely

        pts = self.ref[self.interior[which]]
        hit, _ = self.ring_tree.query(shapely.points(pts), predicate="dwithin",
                                      distance=2.0 * self.pad)
        near = np.zeros(which.size, bool)
        near[hit] = True
        self.near[which] = near
        far = which[~near]
        self.far_out[which] = False
        if far.size:
            self.far_out[far] = ~self.contains(self.ref[self.interior[far]])

    def update(self, uv: np.ndarray) -> None:
        """Renew the references (and candidates) of the nodes of ``uv`` beyond the margin."""
        if self.ref is None:
            self._build(uv)
            return
        away = np.abs(uv - self.ref)
        moved = (away[:, 0] > self.limit) | (away[:, 1] > self.limit)
        if not moved.any():
            return
        dirty = moved[self.ei] | moved[self.ej]
        if np.count_nonzero(dirty) > _RENEW_ALL * dirty.size:  # cheaper all at once
            self._build(uv)
            return
        nodes, members = np.flatnonzero(moved), np.flatnonzero(dirty)
        m = self.ei.size
        self.ref[nodes] = uv[nodes]
        self.renewed += nodes.size
        self.members.move(members, *self._member_boxes(members))
        self.nodes.move(nodes, *self._node_boxes(nodes))
        if self.nodes.size < self.members.size:  # a member grew beyond the cells
            self.nodes = _BoxGrid(self.nodes.lo, self.nodes.hi, size=self.members.size)
        # member pairs
        keep = ~(dirty[self.cross_a] | dirty[self.cross_b])
        ia, ib = self.members.meeting(*self._member_boxes(members))
        ia = members[ia]
        key = unique(np.minimum(ia, ib) * m + np.maximum(ia, ib))  # two renewed: twice
        ia, ib = self._apart(key // m, key % m)
        self.cross_a = np.concatenate([self.cross_a[keep], ia])
        self.cross_b = np.concatenate([self.cross_b[keep], ib])
        # (node, member) pairs: renewed nodes with every member, every node with renewed
        # members
        keep = ~(moved[self.touch_node] | dirty[self.touch_member])
        pa, ma = self.members.meeting(*self._node_boxes(nodes))
        mb, pb = self.nodes.meeting(*self._member_boxes(members))
        key = unique(np.concatenate([nodes[pa] * m + ma, pb * m + members[mb]]))
        pi, mi = self._off(key // m, key % m)
        self.touch_node = np.concatenate([self.touch_node[keep], pi])
        self.touch_member = np.concatenate([self.touch_member[keep], mi])
        which = np.flatnonzero(moved[self.interior])
        if which.size:
            self._loop_status(which)

    def crossings(self, uv: np.ndarray) -> np.ndarray:
        """Keys ``a * m + b`` (a < b) of the member pairs that cross in ``uv``, members
        sharing a node left out (as :func:`gridkit.guides.self_crossings` finds them)."""
        from gridkit.guides import _crossings_of

        self.update(uv)
        a0, a1 = uv.take(self.ei, axis=0), uv.take(self.ej, axis=0)
        ia, ib, _, _, _ = _crossings_of(a0, a1, a0, a1, self.cross_a, self.cross_b, False)
        return unique(ia.astype(np.int64) * self.ei.size + ib)

    def touching(self, uv: np.ndarray) -> np.ndarray:
        """Keys ``node * m + member`` of the nodes within ``eps`` of a member they are not an
        end of (point-to-segment distance)."""
        self.update(uv)
        node, member = self.touch_node, self.touch_member
        p, a, b = (uv.take(node, axis=0), uv.take(self.ei.take(member), axis=0),
                   uv.take(self.ej.take(member), axis=0))
        ab, ap = b - a, p - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        f = np.clip(np.einsum("ij,ij->i", ap, ab) / np.where(length2 > 0, length2, 1.0),
                    0.0, 1.0)
        gap = ap - f[:, None] * ab
        hit = np.einsum("ij,ij->i", gap, gap) <= self.eps * self.eps
        return unique(node[hit].astype(np.int64) * self.ei.size + member[hit])

    def inside(self, uv: np.ndarray) -> bool:
        """Whether every interior node lies in the trimmed domain
        (:meth:`gridkit.trim.TrimmedSurface.contains`)."""
        self.update(uv)
        if self.far_out.any():
            return False
        near = self.interior[self.near]
        return bool(np.all(self.contains(uv[near]))) if near.size else True


class _Problem:
    """Everything about one relaxation that does not change while nodes move."""

    def __init__(self, grid: Grid, trimmed: TrimmedSurface, params: FairParams) -> None:
        self.params = params
        self.surface = trimmed.surface
        self.loops = tuple(trimmed.loops)
        self.trimmed = trimmed
        l = float(grid.rod_length)
        self.l = l
        n = grid.n_nodes
        self.n = n
        roles = np.asarray(grid.node_roles)
        loops_of = np.asarray(grid.node_loops, np.intp)
        fixed = np.asarray(grid.fixed, bool).copy()
        if params.fix_corners:
            fixed |= roles == _NODE_CORNER
        else:  # as the particle spring does: corners slide even where grid.fixed marks them
            fixed &= roles != _NODE_CORNER
        self.x0 = np.asarray(grid.xyz, float).copy()
        self.uv0 = np.asarray(grid.uv, float).copy()
        self.t0 = np.asarray(grid.boundary_t, float).copy()
        boundary = roles != _NODE_INTERIOR
        self.interior = np.flatnonzero(~boundary & ~fixed)
        self.bnodes = np.flatnonzero(boundary & ~fixed)
        self.bloop = loops_of[self.bnodes]
        bad = (self.bloop < 0) | (self.bloop >= len(self.loops))
        if bad.any():
            i = int(self.bnodes[np.flatnonzero(bad)[0]])
            raise RelaxError(f"boundary node {i} has loop {int(loops_of[i])}; valid loops are "
                             f"0..{len(self.loops) - 1}")
        self.loop_groups = [(k, np.flatnonzero(self.bloop == k)) for k in unique(self.bloop)]
        for k, sel in self.loop_groups:  # a boundary node without a parameter: find it
            missing = ~np.isfinite(self.t0[self.bnodes[sel]])
            if missing.any():
                nodes = self.bnodes[sel][missing]
                self.t0[nodes] = self.loops[k].closest_points(self.uv0[nodes])[0]
        self.movable = np.concatenate([self.interior, self.bnodes])
        ni, nb = self.interior.size, self.bnodes.size
        self.n_int, self.nvar = ni, 2 * ni + nb
        # variable layout per node: interior -> columns (2a, 2a + 1); boundary -> 2 ni + b
        self.node_col = np.full(n, -1, np.intp)
        self.node_col[self.interior] = 2 * np.arange(ni)
        self.node_col[self.bnodes] = 2 * ni + np.arange(nb)
        self.node_kind = np.zeros(n, np.int8)  # 0 fixed, 1 interior, 2 boundary
        self.node_kind[self.interior] = 1
        self.node_kind[self.bnodes] = 2

        edges = np.asarray(grid.edges, np.intp).reshape(-1, 2)
        edge_roles = np.asarray(grid.edge_roles)
        self.ei, self.ej = edges[:, 0], edges[:, 1]
        cut = (edge_roles != _EDGE_BOUNDARY) & (boundary[self.ei] | boundary[self.ej])
        w = np.full(edges.shape[0], params.length_weight)
        w[edge_roles == _EDGE_DIAGONAL] = params.diagonal_weight
        w[cut] = params.cut_weight
        w[edge_roles == _EDGE_BOUNDARY] = params.loop_weight
        self.w_length = w
        length0 = row_norms(self.x0[self.ej] - self.x0[self.ei])
        # a boundary node sliding along a convex stretch of its loop (the round end of a
        # hole) swings its cut pieces: one that meets the loop at a grazing angle then runs
        # through the hole; the guard holds each to the validity contract's depth, or to where
        # it started if it starts deeper
        self.leave_members = np.flatnonzero(cut)
        lm = self.leave_members
        depth0 = leave_depth(trimmed, self.uv0[self.ei[lm]], self.uv0[self.ej[lm]],
                             self.x0[self.ei[lm]], self.x0[self.ej[lm]], _LEAVE_SAMPLES)
        self.leave_allowed = np.maximum(_LEAVE_MARGIN * LOOP_CROSSING_DEPTH * l,
                                        (1.0 + _FLOOR_MARGIN) * depth0)
        self.leave_ring = None
        contains = None
        if lm.size:
            self.leave_ring = trimmed.polygon().boundary
            extent = row_max(np.abs(self.uv0[self.ej[lm]] - self.uv0[self.ei[lm]]))
            self.leave_cells = _DomainCells(trimmed, _CELL_FRACTION * float(np.median(extent)))
            contains = self.leave_cells.contains
        # no two members that do not cross in the input cross in the output (in uv): a cut
        # piece swinging past the corner of a nearby hole crosses its loop members between
        # the depth samples
        # (and no node comes onto a member it was not on): both found among the candidate
        # pairs of a neighbour list (_Neighbours), renewed when nodes have moved far enough
        (u0, u1), (v0, v1) = trimmed.surface.domain
        touch_eps = _TOUCH_FRACTION * max(u1 - u0, v1 - v0)
        extent = row_max(np.abs(self.uv0[self.ej] - self.uv0[self.ei])) if self.ei.size \
            else np.zeros(1)
        self.neighbours = _Neighbours(trimmed, self.ei, self.ej, self.interior, touch_eps,
                                      _NEIGHBOUR_PAD * float(np.median(extent)), contains)
        self.crossings0 = self.neighbours.crossings(self.uv0)
        self.touching0 = self.neighbours.touching(self.uv0)

        line = line_joints(grid, (_EDGE_A, _EDGE_B))
        diag = diagonal_joints(grid, _DIAGONAL_MAX_TURN_DEG)
        self.joints = np.concatenate([line, diag]).reshape(-1, 3)
        self.w_fair = np.concatenate([np.full(line.shape[0], params.fairness_weight),
                                      np.full(diag.shape[0], params.diagonal_fairness_weight)])
        keep = self.w_fair > 0
        self.joints, self.w_fair = self.joints[keep], self.w_fair[keep]
        self.n0 = self.surface.normals(self.uv0) if n else np.zeros((0, 3))
        # the turning cap (FairParams.turning_cap_deg) on the a/b lines' joints (the first
        # of self.joints while fairness_weight > 0, which the cap needs), as a bound on
        # |d_out - d_in| = 2 sin(turn / 2); its hinge is on only once a run ends past it
        self.cap_joints = line.reshape(-1, 3)
        self.cap_on = False
        if self.cap_joints.size:
            bend0 = float(np.max(_joint_bends(self.x0, self.cap_joints)))
            cap = 2.0 * math.asin(min(0.5 * bend0, 1.0)) + math.radians(params.turning_cap_deg)
            self.cap_limit = 2.0 * math.sin(min(cap, math.pi) / 2.0)
        else:
            self.cap_limit = 2.0

        prev, node, nxt, face, size = _corners(grid.faces)
        self.cprev, self.cnode, self.cnext = prev, node, nxt
        uv = self.uv0
        if node.size:
            shoelace = np.bincount(face, uv[node, 0] * uv[nxt, 1] - uv[nxt, 0] * uv[node, 1])
            orient = np.sign(shoelace)[face]
            turn = _turn_uv(uv[prev], uv[node], uv[nxt])
            scale = (row_norms(uv[node] - uv[prev])
                     * row_norms(uv[nxt] - uv[node]))
            guarded = turn * orient > _GUARD_MIN_SINE * scale
        else:
            orient = turn = np.zeros(0)
            guarded = np.zeros(0, bool)
        self.guard = np.flatnonzero(guarded)
        self.guard_corners = (prev[self.guard], node[self.guard], nxt[self.guard])
        self.guard_sign = orient[guarded]
        self.corner_face = face
        self.face_sign = np.sign(shoelace) if node.size else np.zeros(0)
        loose = unique(face[~guarded])
        self.loose_faces = [tuple(grid.faces[i]) for i in loose.tolist()] if loose.size else []
        # their nodes end to end, and which face each belongs to (the rings in one call)
        self.loose_nodes = np.fromiter(chain.from_iterable(self.loose_faces), np.intp)
        self.loose_ring = np.repeat(np.arange(len(self.loose_faces)),
                                    [len(f) for f in self.loose_faces]).astype(np.intp)
        angle0 = _angles(self.x0, prev, node, nxt)
        # a corner of three nodes of one loop (a triangle cut off by the loop) has the angles
        # the loop gives it; moving the nodes along the loop cannot open it, so it is only held
        # to not getting worse (the guard), with no barrier pushing the rest of the grid
        same_loop = ((loops_of[prev] >= 0) & (loops_of[prev] == loops_of[node])
                     & (loops_of[node] == loops_of[nxt])) if node.size else np.zeros(0, bool)
        self.low_corners = np.flatnonzero(~same_loop)
        self.reflex_floor = _wall(math.radians(params.min_angle_deg), np.pi - angle0)
        self.reflex_soft = math.radians(params.soft_angle_deg)
        # the barriers' floors, which the guard also holds: the hard limit (per corner: the
        # contract's quad limit where higher for faces of four or more nodes), or below the
        # input value where that is lower (_wall)
        quad_raise = max(0.0, ValidityLimits().min_quad_angle_deg + _QUAD_MARGIN_DEG
                         - params.min_angle_deg)
        raised = np.where(size >= 4, quad_raise, 0.0) if node.size else np.zeros(0)
        self.angle_hard = np.radians(params.min_angle_deg + raised)
        self.angle_soft = np.radians(params.soft_angle_deg + raised)
        self.angle_floor = _wall(self.angle_hard, angle0)
        self.length_soft = params.soft_length * l
        self.length_floor = _wall(params.min_length * l, length0)
        self.pairs = _loop_pairs(_face_pairs(grid.faces, edges), self.x0,
                                 np.flatnonzero(boundary), edges, _LOOP_PAIR_REACH * l)
        d0 = row_norms(self.x0[self.pairs[:, 1]] - self.x0[self.pairs[:, 0]])
        self.pair_soft = params.soft_node_distance * l
        self.pair_floor = _wall(params.min_node_distance * l, d0)
        # fairness projects on the tangent plane at the joint's input position: a fixed
        # projection keeps the energy an exact sum of squares (its Jacobian exact)
        # (as the two components on an orthonormal basis of that plane, rows of (k, 2, 3): the
        # same squares as the projected 3-vector, in two residuals instead of three)
        self.joint_plane = _tangent_basis(self.n0[self.joints[:, 1]])
        # barrier weight factors, raised where a hard target is still missed (see boost)
        # (those that start below their hard limit start raised once: they have to get up)
        self.boost_angle = np.where(angle0 < self.angle_hard, _BOOST_FACTOR, 1.0)
        self.boost_length = np.where(length0 < params.min_length * l, _BOOST_FACTOR, 1.0)
        self.boost_pair = np.where(d0 < params.min_node_distance * l, _BOOST_FACTOR, 1.0)
        self._pattern()

    # ------------------------------------------------------------------ state
    def start(self) -> np.ndarray:
        return np.concatenate([self.uv0[self.interior].ravel(), self.t0[self.bnodes]])

    def wrap(self, q: np.ndarray) -> np.ndarray:
        """Loop parameters brought back into their (closed) loops' domains."""
        q = q.copy()
        tb = q[2 * self.n_int:]
        for k, sel in self.loop_groups:
            t0, t1 = self.loops[k].domain
            tb[sel] = t0 + np.mod(tb[sel] - t0, t1 - t0)
        (u0, u1), (v0, v1) = self.surface.domain
        q[0:2 * self.n_int:2] = np.clip(q[0:2 * self.n_int:2], u0, u1)
        q[1:2 * self.n_int:2] = np.clip(q[1:2 * self.n_int:2], v0, v1)
        return q

    def state(self, q: np.ndarray) -> _State:
        ni = self.n_int
        uv = self.uv0.copy()
        uv[self.interior] = q[:2 * ni].reshape(-1, 2)
        t = self.t0.copy()
        tb = q[2 * ni:]
        t[self.bnodes] = tb
        dc = np.zeros((self.bnodes.size, 2))
        for k, sel in self.loop_groups:
            d = self.loops[k].derivatives(tb[sel], 1)
            uv[self.bnodes[sel]] = d[:, 0]
            dc[sel] = d[:, 1]
        x = self.x0.copy()
        tangent = np.zeros((self.n, 2, 3))
        mov = self.movable
        if mov.size:
            d = self.surface.derivatives(uv[mov], 1)
            x[mov] = d[:, 0, 0]
            su, sv = d[:, 1, 0], d[:, 0, 1]
            tangent[self.interior, 0] = su[:ni]
            tangent[self.interior, 1] = sv[:ni]
            tangent[self.bnodes, 0] = su[ni:] * dc[:, :1] + sv[ni:] * dc[:, 1:]
        uv_tangent = np.zeros((self.n, 2))
        uv_tangent[self.bnodes] = dc
        return _State(q=q, x=x, uv=uv, t=t, tangent=tangent, uv_tangent=uv_tangent)

    def leave(self, s: _State, members: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """How far (m, about) the cut pieces ``members`` (indices into ``leave_members``) run
        outside the domain, as :func:`gridkit.metrics.leave_depth` measures it, and the
        derivative of that depth in the uv of each end (``(k, 2)`` twice; the deepest sample
        moved straight away from the nearest point of the domain's boundary)."""
        import shapely

        k = self.leave_members[members]
        a, b = self.ei[k], self.ej[k]
        uv_a, uv_b = s.uv[a], s.uv[b]
        frac = np.linspace(0.0, 1.0, _LEAVE_SAMPLES)
        if members.size == self.leave_members.size:  # all of them: found once per state
            flat, out = self.leave_samples(s)
        else:
            pts = ((1.0 - frac)[None, :, None] * uv_a[:, None]
                   + frac[None, :, None] * uv_b[:, None])
            flat = pts.reshape(-1, 2)
            out = ~self.trimmed.contains(flat)
        gap = np.zeros(flat.shape[0])
        away = np.zeros_like(flat)
        if out.any():
            lines = shapely.shortest_line(shapely.points(flat[out]), self.leave_ring)
            coords = shapely.get_coordinates(lines).reshape(-1, 2, 2)
            vec = coords[:, 0] - coords[:, 1]  # from the nearest boundary point to the sample
            dist = row_norms(vec)
            gap[out] = dist
            away[out] = vec / np.where(dist > 0, dist, 1.0)[:, None]
        gap = gap.reshape(k.size, -1)
        deepest = np.argmax(gap, axis=1)
        rows = np.arange(k.size)
        depth_uv = gap[rows, deepest]
        direction = away.reshape(k.size, -1, 2)[rows, deepest]
        metres = row_norms(s.x[b] - s.x[a])
        per_metre = np.maximum(row_norms(uv_b - uv_a)
                               / np.maximum(metres, 1e-300), 1e-300)
        depth = depth_uv / per_metre
        f = frac[deepest][:, None]
        g = direction / per_metre[:, None]
        return depth, (1.0 - f) * g, f * g

    def leave_samples(self, s: _State) -> tuple[np.ndarray, np.ndarray]:
        """The ``_LEAVE_SAMPLES`` samples in uv of every cut piece (``leave_members``),
        ``(k * _LEAVE_SAMPLES, 2)``, as :func:`gridkit.metrics.leave_depth` takes them, and
        which lie outside the trimmed domain: computed once per state (the guard and the
        leave barrier test the same points)."""
        if s.leave_out is None:
            k = self.leave_members
            uv_a, uv_b = s.uv.take(self.ei.take(k), axis=0), s.uv.take(self.ej.take(k), axis=0)
            frac = np.linspace(0.0, 1.0, _LEAVE_SAMPLES)
            pts = ((1.0 - frac)[None, :, None] * uv_a[:, None]
                   + frac[None, :, None] * uv_b[:, None])
            s.leave_points = pts.reshape(-1, 2)
            s.leave_out = ~self.leave_cells.contains(s.leave_points)
        return s.leave_points, s.leave_out

    def angles(self, s: _State) -> np.ndarray:
        """Every face corner's angle (radians), computed once per state."""
        if s.angles is None:
            s.angles = _angles(s.x, self.cprev, self.cnode, self.cnext)
        return s.angles

    def pair_distances(self, s: _State) -> tuple[np.ndarray, np.ndarray]:
        """The vectors ``(k, 3)`` and distances (m) between the nodes of ``pairs``, computed
        once per state."""
        if s.pair_distances is None:
            dp = s.x.take(self.pairs[:, 1], axis=0) - s.x.take(self.pairs[:, 0], axis=0)
            s.pair_vectors, s.pair_distances = dp, row_norms(dp)
        return s.pair_vectors, s.pair_distances

    def lengths(self, s: _State) -> np.ndarray:
        """Every member's length (m), computed once per state."""
        if s.lengths is None:
            d = s.x.take(self.ej, axis=0) - s.x.take(self.ei, axis=0)
            s.lengths = np.sqrt(np.einsum("ij,ij->i", d, d))
        return s.lengths

    def missed_targets(self, s: _State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Corners under ``min_angle_deg``, members under ``min_length`` l and face node pairs
        under ``min_node_distance`` l (index arrays): hard targets the barriers have not met,
        which happens only where the input was below them."""
        p = self.params
        theta = self.angles(s)
        corners = self.low_corners[theta[self.low_corners] < self.angle_hard[self.low_corners]]
        members = np.flatnonzero(self.lengths(s) < p.min_length * self.l)
        pairs = np.flatnonzero(self.pair_distances(s)[1] < p.min_node_distance * self.l) \
            if self.pairs.size else np.zeros(0, np.intp)
        return corners, members, pairs

    def delta(self, s: _State) -> float:
        """Eq 20 of a state (m)."""
        return delta_of_lengths(self.lengths(s), self.l)

    # ------------------------------------------------------------------ residuals
    def _pattern(self) -> None:
        """The fixed sparsity of the smooth blocks (length, fairness, anchor) of the Jacobian.

        Every residual row of these blocks depends on the positions of a fixed set of nodes
        (its *slots*); through the chain rule a slot gives two columns (u, v) for an interior
        node, one (t) for a boundary node and none for a fixed node. The CSR pattern is built
        once; each iteration only computes the values, slot by slot, and gathers them into the
        CSR order with ``self.csr_take`` (the slots' arrays are not kept: at a million nodes
        they are 0.8 GB).
        """
        a, b, c = self.joints.T
        mov = self.movable if self.params.anchor_weight > 0 else np.zeros(0, np.intp)
        m, k, nm = self.ei.size, a.size, mov.size
        self.n_smooth = m + 2 * k + 3 * nm
        rows_f = m + 2 * np.arange(k)[:, None] + np.arange(2)  # (k, 2)
        rows_a = m + 2 * k + 3 * np.arange(nm)[:, None] + np.arange(3)  # (nm, 3)
        slot_row = [np.arange(m), np.arange(m)]
        slot_node = [self.ej, self.ei]
        for node in (a, b, c):
            slot_row.append(rows_f.ravel())
            slot_node.append(np.repeat(node, 2))
        slot_row.append(rows_a.ravel())
        slot_node.append(np.repeat(mov, 3))
        self.anchor_nodes = mov
        row = np.concatenate(slot_row)
        node = np.concatenate(slot_node)
        kind = self.node_kind[node]
        col = self.node_col[node]
        si, sb = np.flatnonzero(kind == 1), np.flatnonzero(kind == 2)
        coo_row = np.concatenate([row[si], row[si], row[sb]])
        coo_col = np.concatenate([col[si], col[si] + 1, col[sb]])
        # the CSR order of the entries (row, then column: no two share both), by one stable
        # sort of one key per entry (a merge of the runs the blocks are built in) instead of
        # scipy's COO conversion: 0.3 against 1.0 ms on British Museum case 1 triangle (77k
        # entries), 17 against 60 ms on the stadium at 99k nodes (3.7M)
        perm = np.argsort(coo_row.astype(np.int64) * max(self.nvar, 1) + coo_col, kind="stable")
        wide = max(coo_row.size, self.nvar, self.n_smooth) >= np.iinfo(np.int32).max
        index = np.int64 if wide else np.int32
        self.csr_indices = coo_col[perm].astype(index)
        self.csr_indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(coo_row, minlength=self.n_smooth))]).astype(index)
        # the CSR values in one gather from the per-slot derivatives [d/du or d/dt..., d/dv...]
        self.csr_take = np.concatenate([si, node.size + si, sb])[perm]

    def residuals(self, s: _State, jacobian: bool
                  ) -> tuple[np.ndarray, sp.csr_matrix | None, dict[str, float]]:
        """The residual vector, its Jacobian in the variables q (if asked) and the terms."""
        p, l, x = self.params, self.l, s.x
        terms: dict[str, float] = {}
        tangent = s.tangent
        vals_u: list[np.ndarray] = []  # smooth blocks: d r / d(u or t), d r / d v per slot,
        vals_v: list[np.ndarray] = []  # in the slot order of _pattern

        # length (eq 12's springs, slack length l)
        length = self.lengths(s)
        if s.length_terms is None:
            d = x.take(self.ej, axis=0) - x.take(self.ei, axis=0)
            unit = d / np.where(length > 0, length, 1.0)[:, None]
            s.length_terms = (unit, self.w_length * (length - l) / l)
        unit, r_length = s.length_terms
        terms["length"] = _dot(r_length, r_length)
        if jacobian:
            g = (self.w_length / l)[:, None] * unit
            tangent_u = np.ascontiguousarray(tangent[:, 0])
            tangent_v = np.ascontiguousarray(tangent[:, 1])
            for node, sign in ((self.ej, 1.0), (self.ei, -1.0)):
                vals_u.append(sign * np.einsum("ij,ij->i", g, tangent_u.take(node, axis=0)))
                vals_v.append(sign * np.einsum("ij,ij->i", g, tangent_v.take(node, axis=0)))

        # fairness: projected difference of unit directions at every line joint
        a, b, c = self.joints.T
        if a.size:
            plane = self.joint_plane  # (k, 2, 3): B, with P_n = B^T B
            wf = self.w_fair
            if s.fair_terms is None:
                xb = x.take(b, axis=0)
                e1, e2 = xb - x.take(a, axis=0), x.take(c, axis=0) - xb
                n1 = np.sqrt(np.einsum("ij,ij->i", e1, e1))
                n2 = np.sqrt(np.einsum("ij,ij->i", e2, e2))
                d1, d2 = e1 / n1[:, None], e2 / n2[:, None]
                r = (wf[:, None] * np.einsum("kij,kj->ki", plane, d2 - d1)).ravel()
                s.fair_terms = (n1, n2, d1, d2, r)
            n1, n2, d1, d2, r_fair = s.fair_terms
            if jacobian:
                # d r / d x_a = wf B (I - d1 d1^T) / |e1|, d r / d x_c = wf B (I - d2 d2^T) / |e2|,
                # d r / d x_b = -(both); applied to each node's tangent vectors
                # (B t and d . t once per node and column: the middle node's B t serves both
                # of its members, s1 (B t - (d1 . t) B d1) + s2 (B t - (d2 . t) B d2))
                bd1 = np.einsum("kij,kj->ki", plane, d1)
                bd2 = np.einsum("kij,kj->ki", plane, d2)
                s1, s2 = (wf / n1)[:, None], (wf / n2)[:, None]
                s12 = s1 + s2
                t_a, t_b, t_c = (tangent.take(a, axis=0), tangent.take(b, axis=0),
                                 tangent.take(c, axis=0))  # (k, 2, 3) each
                for col, out in ((0, vals_u), (1, vals_v)):
                    ta, tb, tc = t_a[:, col], t_b[:, col], t_c[:, col]
                    out.append((s1 * (np.einsum("kij,kj->ki", plane, ta)
                                      - bd1 * np.einsum("ij,ij->i", d1, ta)[:, None])).ravel())
                    out.append((s1 * np.einsum("ij,ij->i", d1, tb)[:, None] * bd1
                                + s2 * np.einsum("ij,ij->i", d2, tb)[:, None] * bd2
                                - s12 * np.einsum("kij,kj->ki", plane, tb)).ravel())
                    out.append((s2 * (np.einsum("kij,kj->ki", plane, tc)
                                      - bd2 * np.einsum("ij,ij->i", d2, tc)[:, None])).ravel())
                del t_a, t_b, t_c, ta, tb, tc  # (k, 2, 3) each: let go before the rest
        else:
            r_fair = np.zeros(0)
        terms["fairness"] = _dot(r_fair, r_fair)

        # anchor
        mov = self.anchor_nodes
        if mov.size:
            wa = p.anchor_weight / l
            r_anchor = (wa * (x[mov] - self.x0[mov])).ravel()
            if jacobian:
                vals_u.append((wa * tangent[mov, 0]).ravel())
                vals_v.append((wa * tangent[mov, 1]).ravel())
        else:
            r_anchor = np.zeros(0)
        terms["anchor"] = _dot(r_anchor, r_anchor)

        # the barriers: (residual, [(node, d r / d x_node (k, 3)), ...]) per block
        barrier_r: list[np.ndarray] = []
        barrier_entries: list[list[tuple[np.ndarray, np.ndarray]]] = []
        wb = p.barrier_weight
        # angles: away from 0 (every corner but those of three nodes of one loop) and away
        # from 180 degrees (the guarded corners, which must not turn reflex)
        prev, node, nxt = self.cprev, self.cnode, self.cnext
        if node.size:
            theta = self.angles(s)
            low = self.low_corners[theta[self.low_corners] < self.angle_soft[self.low_corners]]
            high = self.guard[np.pi - theta[self.guard] < self.reflex_soft]
            act = np.concatenate([low, high])
        else:
            act = np.zeros(0, np.intp)
        if act.size:
            sign = np.concatenate([np.ones(low.size), -np.ones(high.size)])
            value = np.concatenate([theta[low], np.pi - theta[high]])
            floor = np.concatenate([self.angle_floor[low], self.reflex_floor[high]])
            soft = np.concatenate([self.angle_soft[low], np.full(high.size, self.reflex_soft)])
            r, dr = _band(value, floor, soft, wb * self.boost_angle[act])
            entries = []
            if jacobian:
                th = theta[act]
                e1 = x[prev[act]] - x[node[act]]
                e2 = x[nxt[act]] - x[node[act]]
                n1, n2 = row_norms(e1), row_norms(e2)
                u1, u2 = e1 / n1[:, None], e2 / n2[:, None]
                cos, sin = np.cos(th)[:, None], np.sin(th)[:, None]
                dth = (dr * sign)[:, None]
                ga = dth * (-(u2 - cos * u1) / (n1[:, None] * sin))
                gc = dth * (-(u1 - cos * u2) / (n2[:, None] * sin))
                entries = [(prev[act], ga), (node[act], -(ga + gc)), (nxt[act], gc)]
            barrier_r.append(r)
            barrier_entries.append(entries)
            terms["angle_barrier"] = _dot(r, r)
        else:
            terms["angle_barrier"] = 0.0
        # member lengths
        act = np.flatnonzero(length < self.length_soft)
        if act.size:
            r, dr = _band(length[act], self.length_floor[act], self.length_soft,
                          wb * self.boost_length[act])
            g = dr[:, None] * unit[act]
            barrier_r.append(r)
            barrier_entries.append([(self.ej[act], g), (self.ei[act], -g)] if jacobian else [])
            terms["length_barrier"] = _dot(r, r)
        else:
            terms["length_barrier"] = 0.0
        # node pairs of a face that no member joins, and nearby loop nodes (_loop_pairs)
        if self.pairs.size:
            pi, pj = self.pairs[:, 0], self.pairs[:, 1]
            dp, dist = self.pair_distances(s)
            act = np.flatnonzero(dist < self.pair_soft)
        else:
            act = np.zeros(0, np.intp)
        if act.size:
            r, dr = _band(dist[act], self.pair_floor[act], self.pair_soft,
                          wb * self.boost_pair[act])
            g = dr[:, None] * (dp[act] / dist[act, None])
            barrier_r.append(r)
            barrier_entries.append([(pj[act], g), (pi[act], -g)] if jacobian else [])
            terms["spacing_barrier"] = _dot(r, r)
        else:
            terms["spacing_barrier"] = 0.0
        # cut pieces outside the domain (the guard's leave_allowed is the floor): zero while
        # inside, rising to infinity at the validity contract's depth; entries in uv; a
        # barrier on members, counted in length_barrier (ENERGY_TERMS)
        if self.leave_members.size:
            if s.leave_all is None:
                s.leave_all = self.leave(s, np.arange(self.leave_members.size))
            depth, ga, gb = s.leave_all
            act = np.flatnonzero(depth > 0)
            if act.size:
                r, dr = _band(-depth[act], -self.leave_allowed[act], 0.0, wb)
                k = self.leave_members[act]
                barrier_r.append(r)
                barrier_entries.append([(self.ei[k], -dr[:, None] * ga[act]),
                                        (self.ej[k], -dr[:, None] * gb[act])]
                                       if jacobian else [])
                terms["length_barrier"] += _dot(r, r)

        # the turning cap's hinge, once on (relax_fair): counted in the fairness term, on the
        # fairness term's own unit directions at the a/b lines' joints (s.fair_terms)
        if self.cap_on:
            k = self.cap_joints.shape[0]
            n1, n2, d1, d2 = (t[:k] for t in s.fair_terms[:4])
            f = d2 - d1
            size = row_norms(f)
            act = np.flatnonzero(size > self.cap_limit)
            if act.size:
                wt = p.turning_cap_weight * p.fairness_weight
                r = wt * (size[act] - self.cap_limit)
                entries = []
                if jacobian:
                    # d |f| / d x_a = (m - d1 (d1 . m)) / |e1| with m = f / |f|, likewise x_c
                    # with d2 and |e2|, and x_b the negative of their sum
                    a, b, c = self.cap_joints[act].T
                    m = f[act] / size[act, None]
                    u1, u2 = d1[act], d2[act]
                    ga = wt * (m - u1 * np.einsum("ij,ij->i", u1, m)[:, None]) / n1[act, None]
                    gc = wt * (m - u2 * np.einsum("ij,ij->i", u2, m)[:, None]) / n2[act, None]
                    entries = [(a, ga), (b, -(ga + gc)), (c, gc)]
                barrier_r.append(r)
                barrier_entries.append(entries)
                terms["fairness"] += _dot(r, r)
        r = np.concatenate([r_length, r_fair, r_anchor, *barrier_r])
        if not jacobian:
            return r, None, terms
        # smooth blocks through the fixed pattern (the blocks let go once joined, the joined
        # array once taken: each is as large as the Jacobian's values, 0.3 GB at a million
        # nodes, and the run's peak memory is while a Jacobian is built)
        values = np.concatenate(vals_u + vals_v)
        vals_u.clear()
        vals_v.clear()
        smooth = sp.csr_matrix((values.take(self.csr_take), self.csr_indices, self.csr_indptr),
                               shape=(self.n_smooth, self.nvar))
        del values
        if not barrier_r:
            return r, smooth, terms
        # barrier rows, few: assembled as they come
        rows, cols, vals = [], [], []
        base = 0
        for rb, entries in zip(barrier_r, barrier_entries, strict=True):
            idx = base + np.arange(rb.size)
            for nodes, g in entries:
                kind = self.node_kind[nodes]
                col = self.node_col[nodes]
                inner, outer = kind == 1, kind == 2
                rows += [idx[inner], idx[inner], idx[outer]]
                cols += [col[inner], col[inner] + 1, col[outer]]
                if g.shape[1] == 2:  # d r / d uv (the leave barrier)
                    dc = s.uv_tangent[nodes]
                    vals += [g[inner, 0], g[inner, 1],
                             np.einsum("ij,ij->i", g[outer], dc[outer])]
                    continue
                tn = tangent[nodes]
                vals += [np.einsum("ij,ij->i", g[inner], tn[inner, 0]),
                         np.einsum("ij,ij->i", g[inner], tn[inner, 1]),
                         np.einsum("ij,ij->i", g[outer], tn[outer, 0])]
            base += rb.size
        # in CSR order by one stable sort of one key per entry (no two share a row and a
        # column: a barrier's nodes are distinct), as scipy's COO conversion orders them
        b_row, b_col = np.concatenate(rows), np.concatenate(cols)
        order = np.argsort(b_row.astype(np.int64) * self.nvar + b_col, kind="stable")
        b_indptr = np.cumsum(np.bincount(b_row, minlength=base))
        # the barrier rows under the smooth ones: the two CSR arrays end to end (what
        # scipy.sparse.vstack gives, without its checks and copies)
        indptr = np.concatenate([smooth.indptr, b_indptr + smooth.indptr[-1]])
        index = smooth.indices.dtype
        stacked = sp.csr_matrix((np.concatenate([smooth.data, np.concatenate(vals)[order]]),
                                 np.concatenate([smooth.indices, b_col[order].astype(index)]),
                                 indptr.astype(index)),
                                shape=(self.n_smooth + base, self.nvar))
        return r, stacked, terms

    # ------------------------------------------------------------------ the guard
    def violation(self, s: _State) -> str | None:
        """What makes a state invalid, or None."""
        uv, x = s.uv, s.x
        g = self.guard
        if g.size:
            gp, gn, gx = self.guard_corners
            turn = _turn_uv(uv.take(gp, axis=0), uv.take(gn, axis=0), uv.take(gx, axis=0))
            if np.any(turn * self.guard_sign <= 0):
                return "a face would fold"
        if self.cnode.size:
            node, nxt = self.cnode, self.cnext
            area = np.bincount(self.corner_face,
                               uv[node, 0] * uv[nxt, 1] - uv[nxt, 0] * uv[node, 1])
            if np.any(area * self.face_sign <= 0):
                return "a face would turn over"
        if self.cnode.size:
            theta = self.angles(s)
            if np.any(theta <= self.angle_floor):
                return "a face corner would fall under the minimum angle"
            if np.any(np.pi - theta[self.guard] <= self.reflex_floor[self.guard]):
                return "a face corner would open to nearly 180 degrees"
        if np.any(self.lengths(s) <= self.length_floor):
            return "a member would fall under the minimum length"
        if self.pairs.size:
            if np.any(self.pair_distances(s)[1] <= self.pair_floor):
                return "two nodes of a face would come too close"
        if self.interior.size and not self.neighbours.inside(uv):
            return "an interior node would leave the trimmed domain"
        lm = self.leave_members
        if lm.size:
            # depth 0 (under every leave_allowed) where every sample is inside: the depth
            # measured only for the pieces with a sample outside (the same samples)
            _, out = self.leave_samples(s)
            some = np.flatnonzero(out.reshape(lm.size, -1).any(axis=1))
            a, b = self.ei[lm[some]], self.ej[lm[some]]
            if some.size and np.any(leave_depth(self.trimmed, uv[a], uv[b], x[a], x[b],
                                                _LEAVE_SAMPLES) >= self.leave_allowed[some]):
                return "a member at a loop would leave the trimmed domain"
        if self.loose_faces:
            import shapely

            rings = shapely.linearrings(uv[self.loose_nodes], indices=self.loose_ring)
            if not np.all(shapely.is_simple(rings)):
                return "a face would cross itself"
        if self.ei.size > 1 and not np.all(isin(self.neighbours.crossings(uv),
                                                   self.crossings0)):
            return "two members would cross"
        if self.ei.size and not np.all(isin(self.neighbours.touching(uv), self.touching0)):
            return "a node would lie on a member"
        return None


@dataclass
class _State:
    q: np.ndarray
    x: np.ndarray  # (n, 3)
    uv: np.ndarray  # (n, 2)
    t: np.ndarray  # (n,)
    tangent: np.ndarray  # (n, 2, 3): d x / d(u, v) (interior), d x / d t in [:, 0] (boundary)
    angles: np.ndarray | None = None  # face corner angles, once computed (_Problem.angles)
    uv_tangent: np.ndarray | None = None  # (n, 2): d uv / d t (boundary nodes), else 0
    lengths: np.ndarray | None = None  # member lengths, once computed (_Problem.lengths)
    # (k, 3) and (k,): vectors and distances of the face node pairs, once computed
    # (_Problem.pair_distances)
    pair_vectors: np.ndarray | None = None
    pair_distances: np.ndarray | None = None
    # (k * _LEAVE_SAMPLES, 2) and (k * _LEAVE_SAMPLES,): the samples of the cut pieces
    # (k = all leave_members) and which lie outside the domain, once found
    # (_Problem.leave_samples: the guard and the leave barrier share them)
    leave_points: np.ndarray | None = None
    leave_out: np.ndarray | None = None
    # :meth:`_Problem.leave` of every cut piece, once found (the residuals of a trial and then,
    # once it is accepted, its Jacobian take the same depths)
    leave_all: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    # the length and fairness residuals and what their Jacobian reuses, once computed
    # (_Problem.residuals: a trial's residuals, then its Jacobian once it is accepted)
    length_terms: tuple[np.ndarray, np.ndarray] | None = None
    fair_terms: tuple[np.ndarray, ...] | None = None

    def forget(self) -> None:
        """Drop what the residuals kept for the Jacobian (once it is made: at a million nodes
        some hundred megabytes a state)."""
        self.length_terms = self.fair_terms = self.leave_all = None


# ------------------------------------------------------------------------------ solver
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Inner product by single-threaded BLAS calls: in blocks of ``_BLAS_DOT_MAX`` entries.

    OpenBLAS splits a dot product of more than 10,000 entries over the cores and spins on
    them; on a busy machine that made one dot of 18,000 entries take 1.2 ms instead of 7 us
    and more than half the relaxation's time. Up to ``_BLAS_DOT_MAX`` entries BLAS runs on one
    thread (3.8 us at 10,000 entries, three times einsum's loop); a longer vector is one
    batched product of its blocks (48 us at 180,000 entries, einsum 98 us).
    """
    n = a.size
    if n <= _BLAS_DOT_MAX:
        return float(np.dot(a, b))
    k = n // _BLAS_DOT_MAX
    m = k * _BLAS_DOT_MAX
    blocks = a[:m].reshape(k, 1, _BLAS_DOT_MAX) @ b[:m].reshape(k, _BLAS_DOT_MAX, 1)
    return float(blocks.sum()) + float(np.dot(a[m:], b[m:]))


def _block_jacobi(a_mat: sp.csr_matrix, pairs: int, damp: np.ndarray | None = None,
                  diag: np.ndarray | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """The preconditioner of :func:`_pcg`: ``r -> z`` with the inverted 2 x 2 blocks of the
    first ``pairs`` pairs of unknowns (an interior node's u and v), then the inverted diagonal
    (boundary nodes' t), applied entry by entry (no sparse product: the blocks of the block
    ``[[a, b], [b, c]]`` give ``z_2i = (c r_2i - b r_2i+1) / det``,
    ``z_2i+1 = (a r_2i+1 - b r_2i) / det``), of ``a_mat + diag(damp)`` when ``damp`` is given
    (``diag``: ``a_mat``'s diagonal, if known)."""
    diag = a_mat.diagonal() if diag is None else diag
    if damp is not None:
        diag = diag + damp
    m = 2 * pairs
    a, c = diag[0:m:2], diag[1:m:2]
    off = a_mat.diagonal(1)[0:m:2]
    det = a * c - off * off
    inv_a, inv_c, inv_off = c / det, a / det, -off / det
    inv_t = 1.0 / diag[m:]
    # products into two buffers made once: temporaries of every call cost eight times the
    # arithmetic (measured: 4.2 ms against 0.5 ms a call at 97,000 blocks)
    t1, t2 = np.empty(pairs), np.empty(pairs)

    def apply(r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        z = np.empty_like(r) if out is None else out
        ru, rv = r[0:m:2], r[1:m:2]
        np.multiply(inv_a, ru, out=t1)
        np.multiply(inv_off, rv, out=t2)
        np.add(t1, t2, out=z[0:m:2])
        np.multiply(inv_off, ru, out=t1)
        np.multiply(inv_c, rv, out=t2)
        np.add(t1, t2, out=z[1:m:2])
        np.multiply(inv_t, r[m:], out=z[m:])
        return z

    return apply


def _pcg(a_mat: sp.csr_matrix, b: np.ndarray, rtol: float, maxiter: int, pairs: int,
         damp: np.ndarray | None = None, diag: np.ndarray | None = None
         ) -> tuple[np.ndarray, int]:
    """Conjugate gradients on the symmetric positive definite ``A x = b`` from x = 0, until
    ``|b - A x| <= rtol |b|`` or ``maxiter`` iterations, preconditioned block by block
    (:func:`_block_jacobi`): the 2 x 2 blocks of the first ``pairs`` pairs of unknowns (an
    interior node's u and v) inverted, the rest of the diagonal (boundary nodes' t) divided by.
    ``A`` is ``a_mat``, or ``a_mat + diag(damp)`` when ``damp`` is given (the damped normal
    equations without a damped copy of the matrix: the damping is added in each product;
    ``diag``: ``a_mat``'s diagonal, if known).
    Stopped early, the iterate is still a descent direction of the quadratic model (a truncated
    Newton step), which the Levenberg-Marquardt loop accepts or shortens like any other.
    Vector updates run in place."""
    precondition = _block_jacobi(a_mat, pairs, damp, diag)
    x = np.zeros_like(b)
    r = b.copy()
    z = precondition(r)
    p = z.copy()
    work = np.empty_like(b)
    rz = _dot(r, z)
    target = (rtol * rtol) * _dot(b, b)
    for k in range(1, maxiter + 1):
        ap = a_mat @ p
        if damp is not None:
            np.multiply(damp, p, out=work)
            ap += work
        alpha = rz / _dot(p, ap)
        np.multiply(p, alpha, out=work)
        x += work
        np.multiply(ap, alpha, out=work)
        r -= work
        if _dot(r, r) <= target:
            return x, k
        precondition(r, z)
        rz_new = _dot(r, z)
        p *= rz_new / rz
        p += z
        rz = rz_new
    return x, maxiter


def _scaled_gradient(g: np.ndarray, diag: np.ndarray, energy: float) -> float:
    if g.size == 0 or energy <= 0:
        return 0.0
    col = np.sqrt(np.maximum(diag, 1e-300))
    return float(np.max(np.abs(g) / col) / math.sqrt(energy))


def _max_move(pr: _Problem, a: _State, b: _State) -> float:
    if pr.movable.size == 0:
        return 0.0
    d = b.x[pr.movable] - a.x[pr.movable]
    return float(np.sqrt(np.einsum("ij,ij->i", d, d).max()))


def _minimise(pr: _Problem, state: _State, budget: int, hist: dict[str, list[float]],
              progress: Callable[[int, int], None] | None, start: int, mu: float = 1e-3,
              first: tuple[np.ndarray, sp.csr_matrix] | None = None
              ) -> tuple[_State, bool, str, int, float]:
    """Levenberg-Marquardt from ``state`` with damping ``mu`` until a stopping rule or
    ``budget`` iterations (counted from ``start``); appends to ``hist``. Returns (state,
    converged, message, iterations used so far, damping). ``first``: the residuals and
    Jacobian at ``state``, if known."""
    r, jac = pr.residuals(state, True)[:2] if first is None else first
    energy = _dot(r, r)
    nu = 2.0
    forcing, previous_gnorm = _CG_RTOL[1], None
    params = pr.params
    converged, message = False, ""
    stalled = 0
    window: list[float] = []  # the energy after each step accepted by this call
    iteration = start
    grad = diag = None
    gscale = math.inf
    while iteration < budget:
        if grad is None:
            jac_t = jac.T.tocsr()
            grad = jac_t @ r
            hess = jac_t @ jac
            diag = hess.diagonal()
            gscale = _scaled_gradient(grad, diag, energy)
            if gscale < params.gtol:
                converged, message = True, (f"converged: scaled gradient {gscale:.2e} < gtol "
                                            f"{params.gtol:g}")
                break
        iteration += 1
        damp = mu * np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-300))
        gnorm = math.sqrt(_dot(grad, grad))
        if previous_gnorm is not None:  # solve as accurately as the gradient is falling
            forcing = min(_CG_RTOL[1], max(_CG_RTOL[0], 0.9 * (gnorm / previous_gnorm) ** 2))
        previous_gnorm = gnorm
        step, cg_iterations = _pcg(hess, -grad, forcing, _CG_MAXITER, pr.n_int, damp, diag)
        hstep = _dot(step, hess @ step)
        gstep = _dot(grad, step)
        predicted = -(2.0 * gstep + hstep)
        if 0 <= predicted < params.ftol * energy and mu <= 1.0:
            converged, message = True, (f"converged: the best step predicts an energy decrease "
                                        f"of {predicted / max(energy, 1e-300):.2e} of itself "
                                        "(ftol)")
            break
        # the step, shortened (halved up to _BACKTRACKS times) while it would break the guard
        # or fail to lower the energy: the quadratic model cannot see the barriers' walls
        ok, fraction = False, 1.0
        for _ in range(_BACKTRACKS + 1):
            pred = -(2.0 * fraction * gstep + fraction * fraction * hstep)
            if pred <= 0:
                break
            trial = pr.state(pr.wrap(state.q + fraction * step))
            why = pr.violation(trial)
            if why is None:
                # the residuals alone (a fifth to a seventh of the cost with the Jacobian): a
                # trial that passes the guard can still fail to lower the energy (on the
                # 1M-node stadium 16 of 39 did); the Jacobian only for the accepted trial, the
                # next step's (where every trial is accepted, 100k-300k nodes, this costs one
                # residual evaluation more per step)
                r_new = pr.residuals(trial, False)[0]
                energy_new = _dot(r_new, r_new)
                rho = (energy - energy_new) / pred
                if rho > 1e-4 and math.isfinite(energy_new):
                    # the old Jacobian, its transpose and the normal matrix go before the
                    # new Jacobian is built (the next step makes its own): the run's peak
                    # memory was here, with both Jacobians alive
                    jac = jac_t = hess = None
                    jac_new = pr.residuals(trial, True)[1]
                    trial.forget()
                    ok = True
                    break
            fraction *= 0.5
        if ok:
            moved = _max_move(pr, state, trial)
            decrease = (energy - energy_new) / max(energy, 1e-300)
            hist["energy"].append(energy_new)
            hist["delta"].append(pr.delta(trial))
            hist["max_step"].append(moved)
            hist["gradient"].append(gscale)
            hist["damping"].append(mu)
            hist["cg_iterations"].append(cg_iterations)
            state = trial
            r, jac, energy = r_new, jac_new, energy_new
            grad = None
            if fraction == 1.0:  # a full step the model predicted well: trust it more
                mu *= max(0.1, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if progress is not None:
                progress(iteration, budget)
            if moved < params.xtol * pr.l and mu <= 1.0:
                converged, message = True, (f"converged: the last step moved no node more "
                                            f"than {moved:.2e} m (xtol)")
                break
            stalled = stalled + 1 if decrease < params.ftol else 0
            window.append(energy)
            crawl = (len(window) > _CRAWL_STEPS
                     and window[-1 - _CRAWL_STEPS] - energy < _CRAWL_FTOL * energy)
            if decrease < params.ftol and mu <= 1.0:
                converged, message = True, (f"converged: the last step lowered the energy by "
                                            f"{decrease:.2e} of itself (ftol)")
                break
            if crawl:
                converged, message = True, (
                    f"converged: the last {_CRAWL_STEPS} steps lowered the energy by less than "
                    f"{_CRAWL_FTOL:g} of itself together (damped steps against a barrier; "
                    f"scaled gradient {gscale:.2e})")
                break
            if stalled >= _STALLED_STEPS:
                # damped steps that no longer lower the energy: a minimum where the energy is
                # not smooth (a boundary node at a corner of a polyline loop) or a wall of the
                # guard; nothing is left to gain
                converged, message = True, (
                    f"converged: {_STALLED_STEPS} steps in a row lowered the energy by less "
                    f"than ftol of itself (a stationary point at a kink of a loop or a limit "
                    f"of the guard; scaled gradient {gscale:.2e})")
                break
        else:
            if window and 0 <= predicted < _KINK_FTOL_FACTOR * params.ftol * energy:
                # every trial of a step refused, once steps have been kept, the step predicting
                # less than 100 ftol of the energy: the energy has a kink here (members
                # pushed past a barrier's onset, where the quadratic model does not see the
                # barrier) and more damping brings the same refused step back (on the 1M-node
                # stadium six times, 24 trials, for no decrease)
                converged, message = True, (
                    f"converged: no trial of a step predicting an energy decrease of "
                    f"{predicted / max(energy, 1e-300):.2e} of itself lowered it (a kink of the "
                    f"energy at a barrier's onset; scaled gradient {gscale:.2e})")
                break
            mu *= nu
            nu *= 2.0
            if mu > _MU_MAX:
                # no step, however short, both lowers the energy and keeps the grid valid:
                # a minimum on the guard's wall (a member held at min_length, a corner at
                # min_angle), where the gradient need not vanish
                gs = _scaled_gradient(grad, diag, energy)
                converged, message = True, (
                    f"converged at a limit of the guard after {iteration} iterations: no "
                    f"valid step lowers the energy further (scaled gradient {gs:.2e})")
                break
    else:
        message = (f"stopped at the iteration budget ({budget}) before converging "
                   f"(scaled gradient {gscale:.2e})")
    return state, converged, message, iteration, mu


def relax_fair(grid: Grid, trimmed: TrimmedSurface, params: FairParams | None = None, *,
               progress: Callable[[int, int], None] | None = None
               ) -> tuple[Grid, RelaxReport]:
    """Relax a grid by minimising the fair energy in the surface's own parameters.

    Parameters
    ----------
    grid : Grid
        Nodes on the surface with their ``uv``; boundary nodes with their loop and ``t``.
    trimmed : TrimmedSurface
        The surface and its loops.
    params : FairParams, optional
    progress : callable ``(iteration, total) -> None``, optional
        Called after every accepted step with the iteration budget as ``total``, and once at
        the end with ``(iterations, iterations)``.

    Returns
    -------
    grid : Grid
        The relaxed grid: interior nodes at ``S(u, v)``, boundary nodes at ``S(C(t))``.
    report : RelaxReport
        ``history``: per accepted step, ``energy``, ``delta`` (eq 20, m), ``max_step``
        (largest node move, m),
        ``gradient`` (the scaled gradient before the step), ``damping`` (the
        Levenberg-Marquardt factor), ``cg_iterations``.
    """
    params = FairParams() if params is None else params
    pr = _Problem(grid, trimmed, params)
    state = pr.state(pr.start())
    if pr.nvar == 0:
        r, _, terms = pr.residuals(state, False)
        report = RelaxReport("fair", True, False, 0, "nothing to move: every node is fixed",
                             terms, terms, {key: np.zeros(0) for key in _HISTORY}, params)
        return grid, report
    r0, jac0, terms0 = pr.residuals(state, True)  # the terms before, and the first step's
    state.forget()
    hist: dict[str, list[float]] = {key: [] for key in _HISTORY}
    budget = params.iterations
    state, converged, message, used, mu = _minimise(pr, state, budget, hist, progress, 0,
                                                    first=(r0, jac0))
    # Penalty continuation: a stub the input had shorter than min_length (or a corner under
    # min_angle, a pair of nodes nearer than min_node_distance) can end just short of the
    # target where its barrier and the fairness balance; its barrier is raised and the
    # minimisation resumed, a few times at most.
    raised = 0
    for _ in range(_BOOST_ROUNDS):
        corners, members, pairs = pr.missed_targets(state)
        if not (corners.size or members.size or pairs.size) or used >= budget:
            break
        pr.boost_angle[corners] *= _BOOST_FACTOR
        pr.boost_length[members] *= _BOOST_FACTOR
        pr.boost_pair[pairs] *= _BOOST_FACTOR
        raised += corners.size + members.size + pairs.size
        state, converged, message, used, mu = _minimise(pr, state, budget, hist, progress,
                                                        used, mu)
    # The turning cap: a run that ends with a joint of an a/b line past it resumes with the
    # cap's hinge on (a grid that ends within it is as without the cap); the barriers stay
    # as raised above.
    capped = ""
    if (params.turning_cap_weight * params.fairness_weight > 0 and pr.cap_joints.size
            and used < budget
            and np.max(_joint_bends(state.x, pr.cap_joints)) > pr.cap_limit):
        pr.cap_on = True
        state.forget()
        state, converged, message, used, mu = _minimise(pr, state, budget, hist, progress,
                                                        used, mu)
        pr.cap_on = False
        cap = math.degrees(2.0 * math.asin(0.5 * pr.cap_limit))
        capped = (f"; resumed with the turning cap on ({cap:.1f} deg: the input's sharpest "
                  f"turn plus {params.turning_cap_deg:g} deg), which a line went past")
    if raised:
        message += (f"; barriers raised {raised} times where the input was below a hard "
                    "target")
        corners, members, pairs = pr.missed_targets(state)
        missed = [f"{k} {what}" for k, what in ((corners.size, "face corners under "
                                                 f"{params.min_angle_deg:g} deg"),
                                                (members.size, f"members under "
                                                 f"{params.min_length:g} l"),
                                                (pairs.size, "node pairs nearer than "
                                                 f"{params.min_node_distance:g} l")) if k]
        if missed:
            message += "; still " + ", ".join(missed)
    message += capped
    # the terms with the barriers as defined, comparable with those of the input
    pr.boost_angle[:], pr.boost_length[:], pr.boost_pair[:] = 1.0, 1.0, 1.0
    _, _, terms = pr.residuals(state, False)
    iteration = used
    bt = pr.t0.copy()
    bt[pr.bnodes] = state.t[pr.bnodes]
    roles = np.asarray(grid.node_roles)
    bt[roles == _NODE_INTERIOR] = np.nan
    relaxed = grid.with_positions(state.x, state.uv, boundary_t=bt)
    if progress is not None:  # the run is over: a progress bar shows it complete
        progress(iteration, iteration)
    report = RelaxReport(
        method="fair", converged=converged, diverged=False, iterations=iteration,
        message=message,
        energy_before=terms0, energy_after=terms,
        history={k: np.asarray(v, float) for k, v in hist.items()}, params=params)
    return relaxed, report
