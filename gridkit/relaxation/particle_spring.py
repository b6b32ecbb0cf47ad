"""The paper's particle-spring relaxation (eqs 12-19): ``relax(..., method="particle_spring")``.

Every node is a particle of mass ``m`` and every member a linear spring of slack length
``l = grid.rod_length`` (the paper; opt-in, diagonals and cut pieces at the boundary may keep
their input lengths instead, see ``ParticleSpringParams.diagonal_rest`` / ``cut_rest``).
Boundary particles are pulled to the closest point of their own boundary curve in 3D, all
other particles to the closest point of the surface; the motion is integrated with viscous
damping.

Closest points are tracked without global searches: every particle keeps its surface
parameters (u, v) (boundary particles their loop parameter t) and refreshes them with one
warm-started Gauss-Newton step per iteration, the surface and its loops evaluated by
:mod:`gridkit.nurbs`; the final projection is the kernel's closest points, warm-started from the
tracked parameters.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit import _validate as check
from gridkit.errors import RelaxError
from gridkit.metrics import delta_of_lengths
from gridkit.nurbs import closest_points_on_surface_curve
from gridkit.relaxation._report import RelaxReport, replaced

if TYPE_CHECKING:
    from gridkit.grid import Grid
    from gridkit.nurbs import NurbsCurve, NurbsSurface
    from gridkit.trim import TrimmedSurface

__all__ = [
    "ParticleSpringParams",
    "relax_particle_spring",
    "spring_schedule",
    "stability_limit",
    "pull_stable_distance",
]

_NODE_INTERIOR = 0  # gridkit.grid.NODE_INTERIOR (roles are part of the Grid contract)
_EDGE_BOUNDARY = 2  # gridkit.grid.EDGE_BOUNDARY
_EDGE_DIAGONAL = 3  # gridkit.grid.EDGE_DIAGONAL
_REST_MODES = ("rod", "initial")  # ParticleSpringParams.diagonal_rest / cut_rest


# --------------------------------------------------------------------------------------
# Parameters and result
# --------------------------------------------------------------------------------------
#: Upper bound of ``ParticleSpringParams.iterations`` and ``initial_iterations``: the history arrays
#: are allocated up front, one value per iteration.
MAX_ITERATIONS = 10_000_000


@dataclass(frozen=True)
class ParticleSpringParams:
    """Parameters of the particle-spring relaxation (defaults: the paper's case studies).

    Parameters
    ----------
    k_spring : float >= 0
        Axial stiffness of every member (eq 12), force per metre of stretch.
    k_spring_initial : float >= 0 or None
        The paper's schedule: a larger stiffness for the first ``initial_iterations``
        iterations, then reduced geometrically to ``k_spring`` over as many iterations
        again (see :func:`spring_schedule`). ``None`` means no schedule.
    initial_iterations : int >= 0
    k_curve, k_surface : float >= 0
        Coefficients of the pull to the boundary curve (eq 14) and to the surface (eq 15).
    e1, e2 : float >= 1
        Distance exponents of eqs 14 and 15 (>= 1 keeps the pull continuous at d = 0).
    damping : float >= 0
        Viscous damping c (eq 17).
    dt : float > 0
        Time step (eqs 18-19).
    mass : float > 0
        Lumped mass of every particle (eq 17).
    iterations : int, 0 <= iterations <= 10 million
        Iteration limit (``MAX_ITERATIONS``; the history arrays are allocated up front).
    tolerance : float >= 0
        Stop when the largest residual force on a free node is below
        ``tolerance * k_spring * rod_length`` (a relative equilibrium test).
    fix_corners : bool
        Keep corner nodes fixed. ``False`` frees corner nodes even if ``grid.fixed`` marks
        them; other nodes marked in ``grid.fixed`` always stay fixed.
    project : bool
        At the end, put interior nodes exactly on the surface and boundary nodes exactly on
        their boundary curves (full Newton from the tracked parameters).
    diagonal_rest : {"rod", "initial"}
        Slack length of the diagonals (``EDGE_DIAGONAL``) of a triangular grid. ``"rod"``
        (the paper: every member has the one slack length ``l = grid.rod_length``) or
        ``"initial"``: each diagonal keeps its length in the input grid, so diagonals of about
        sqrt(2) l do not shear the cells towards equilateral triangles.
    cut_rest : {"rod", "initial"}
        Slack length of the cut pieces: the non-boundary members (A, B, diagonals) with a
        boundary or corner node at an end, where a grid line meets a loop. ``"rod"`` (the
        paper) or ``"initial"``: they keep their input length. Cut pieces are often much
        shorter than l; pulled to l they push their inner node inwards and slide their
        boundary node along the loop, which kinks the member at its last interior node (the
        largest turning angles of relaxed case-study grids sit there). Boundary members keep
        the slack length l in both modes.
    pull_cap : bool
        Cap the pulls of eqs 14-15 where the explicit update of eqs 17-19 would overshoot.
        The pull ``k d^e`` has stiffness ``e k d^(e-1)``; beyond the distance of
        :func:`pull_stable_distance` it exceeds what the damped update can integrate
        (``k_eff dt < 2c``), and a particle pushed that far off (strong early springs, coarse
        triangulated cells) oscillates with growing amplitude. With the cap the pull grows
        only linearly beyond that point, as ``2c / (max(e, 2) dt) * d``, so it still pulls
        back but cannot blow up. Inside that distance (where every settled state lies) the
        force is exactly the paper's. ``False`` gives the uncapped forces of eqs 14-15.
    prevent_folds : bool
        Keep the grid a valid tiling of the trimmed domain. The paper's system has nothing
        that stops a member from crossing another or an interior node from being pushed across
        the boundary members into a hole or out of the outline (seen on coarse triangulated
        and quad grids near corners and small holes). With this guard, every 5 iterations and
        at the end, each face corner (``prev, node, next`` in uv) that turned the face's way in
        the input grid must still do so; the nodes of a corner that flipped go back to their
        position at the previous check with zero velocity (repeated until no corner is
        flipped). A node that stays inside the kernel of the polygon of its faces cannot fold
        a face nor leave the domain, so this keeps both. The history's ``guarded_nodes``
        counts the nodes sent back. ``False`` gives the unconstrained motion of eqs 17-19.
    """

    k_spring: float = 64.0
    k_spring_initial: float | None = None
    initial_iterations: int = 0
    k_curve: float = 15000.0
    k_surface: float = 15000.0
    e1: float = 2.0
    e2: float = 2.0
    damping: float = 16.0
    dt: float = 0.01
    mass: float = 1.0
    iterations: int = 500
    tolerance: float = 1e-6
    fix_corners: bool = True
    project: bool = True
    diagonal_rest: str = "rod"
    cut_rest: str = "rod"
    pull_cap: bool = True
    prevent_folds: bool = True

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        def label(name: str) -> str:
            return f"ParticleSpringParams.{name}"

        for name in ("k_spring", "k_curve", "k_surface", "damping", "tolerance"):
            put(name, check.number(getattr(self, name), label(name), RelaxError, minimum=0.0))
        for name in ("dt", "mass"):
            put(name, check.number(getattr(self, name), label(name), RelaxError, minimum=0.0,
                                   strict=True))
        for name in ("e1", "e2"):
            put(name, check.number(getattr(self, name), label(name), RelaxError, minimum=1.0))
        if self.k_spring_initial is not None:
            put("k_spring_initial", check.number(self.k_spring_initial, label("k_spring_initial"),
                                                 RelaxError, minimum=0.0))
        # the history arrays are allocated up front, one float per iteration
        for name in ("initial_iterations", "iterations"):
            put(name, check.integer(getattr(self, name), label(name), RelaxError, minimum=0,
                                    maximum=MAX_ITERATIONS))
        for name in ("fix_corners", "project", "pull_cap", "prevent_folds"):
            put(name, check.boolean(getattr(self, name), label(name), RelaxError))
        for name in ("diagonal_rest", "cut_rest"):
            check.choice(getattr(self, name), label(name), _REST_MODES, RelaxError)

    def replace(self, **overrides: Any) -> ParticleSpringParams:
        """A copy with some parameters changed (unknown names raise RelaxError)."""
        return replaced(self, "relaxation ", overrides)


def spring_schedule(params: ParticleSpringParams, iterations: int | None = None) -> np.ndarray:
    """Spring stiffness used at each iteration, ``(iterations,)``.

    The paper sets k_spring "to a larger value during the first few iterations to accelerate
    convergence and then gradually reduced". Our reading: ``k_spring_initial`` for the first
    ``initial_iterations`` iterations, then a geometric decrease to ``k_spring`` over the
    next ``initial_iterations`` iterations, then ``k_spring``.
    """
    if iterations is not None and (
            isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer))
            or not 0 <= iterations <= MAX_ITERATIONS + 1):  # relax asks for one extra
        raise RelaxError(f"iterations must be an integer in [0, {MAX_ITERATIONS + 1}], got "
                         f"{iterations!r}")
    n = params.iterations if iterations is None else int(iterations)
    k = np.full(n, params.k_spring)
    n0 = params.initial_iterations
    if params.k_spring_initial is None or n0 == 0:
        return k
    k_hi = params.k_spring_initial
    k[: min(n0, n)] = k_hi
    ramp = np.arange(n0, min(2 * n0, n))
    if ramp.size:
        frac = (ramp - n0 + 1) / n0
        if k_hi > 0 and params.k_spring > 0:
            k[ramp] = k_hi * (params.k_spring / k_hi) ** frac
        else:
            k[ramp] = k_hi + (params.k_spring - k_hi) * frac
    return k


def stability_limit(params: ParticleSpringParams, max_valence: int) -> float:
    """Largest stable time step of the damped update (eqs 17-19) for the springs.

    With mass m, damping c and a stiffness k, one step of eqs 17-19 maps (x, v) linearly with
    characteristic polynomial ``z^2 - (2 - c dt/m - k dt^2/(2m)) z + (1 - c dt/m + k dt^2/(2m))``.
    Its roots lie in the unit circle exactly when ``dt < 2 c / k`` and ``dt < 2 m / c``
    (Jury's test; the scheme is unstable without damping). The largest spring stiffness a
    node sees is at most ``2 * valence * k_spring`` (Gershgorin bound on the spring
    Laplacian). The pulls of eqs 14-15 with e > 1 have zero stiffness on the surface and
    are not included.

    Returns
    -------
    float, the time-step bound (inf if nothing limits it).
    """
    k_max = 2.0 * max(max_valence, 1) * max(params.k_spring, params.k_spring_initial or 0.0)
    limits = [math.inf]
    if k_max > 0:
        limits.append(2.0 * params.damping / k_max if params.damping > 0 else 0.0)
    if params.damping > 0:
        limits.append(2.0 * params.mass / params.damping)
    return min(limits)


def pull_stable_distance(params: ParticleSpringParams) -> tuple[float, float]:
    """Distances (m) from the surface and from the boundary curves within which the pulls of
    eqs 15 and 14 keep the damped update stable.

    The pull ``k d^e`` has stiffness ``e k d^(e - 1)`` at distance d; with the bound of
    :func:`stability_limit` (``k_eff dt < 2 c``) the update is stable while
    ``d < (2 c / (e k dt))^(1 / (e - 1))``. A particle driven farther off (by strong spring
    forces, e.g. a large initial k_spring) starts to oscillate with growing amplitude.

    Returns
    -------
    (surface distance, curve distance), inf where the pull is linear-free (e = 1) or zero.
    """

    def bound(k: float, e: float) -> float:
        if k == 0 or e == 1.0:
            return math.inf
        return (2.0 * params.damping / (e * k * params.dt)) ** (1.0 / (e - 1.0))

    return bound(params.k_surface, params.e2), bound(params.k_curve, params.e1)


# --------------------------------------------------------------------------------------
# The relaxation
# --------------------------------------------------------------------------------------
def _pull_factor(k: float, e: float, d: np.ndarray, cap: float = math.inf) -> np.ndarray:
    """``k d^(e - 1)``: the pull ``k d^e`` along the unit vector ``dvec / d`` is this times dvec.

    ``cap`` bounds the factor (``ParticleSpringParams.pull_cap``): beyond it the pull is
    linear in d.
    """
    if e == 2.0:
        factor = k * d
    elif e == 1.0:
        factor = np.divide(k, d, out=np.zeros_like(d), where=d > 0)
    else:
        factor = k * d ** (e - 1.0)
    if cap < math.inf:
        np.minimum(factor, cap, out=factor)
    return factor


def _pull_cap(params: ParticleSpringParams, e: float) -> float:
    """Largest pull factor the damped explicit update integrates stably (see ``pull_cap``)."""
    if not params.pull_cap:
        return math.inf
    return 2.0 * params.damping / (max(e, 2.0) * params.dt)


class _Tracker:
    """Closest-point tracking of the interior particles on the surface."""

    def __init__(self, surface: NurbsSurface, uv: np.ndarray) -> None:
        self.surface = surface
        self.u = np.ascontiguousarray(uv[:, 0], dtype=float)
        self.v = np.ascontiguousarray(uv[:, 1], dtype=float)

    def step(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One warm-started Gauss-Newton step towards the closest points of ``x (3, k)``.

        Returns the foot points ``p (3, k)`` (the projection of x on the tangent plane at the
        tracked parameter, i.e. the closest point to first order in the step) and updates
        the tracked (u, v).
        """
        u, v = self.u, self.v
        d = self.surface.derivatives(np.stack([u, v], axis=1), 1)
        surf, su, sv = d[:, 0, 0].T, d[:, 1, 0].T, d[:, 0, 1].T
        r = x - surf
        g_u = np.einsum("ik,ik->k", r, su)
        g_v = np.einsum("ik,ik->k", r, sv)
        a = np.einsum("ik,ik->k", su, su)
        b = np.einsum("ik,ik->k", su, sv)
        c = np.einsum("ik,ik->k", sv, sv)
        det = a * c - b * b
        det[det <= 0] = np.inf  # degenerate parametrisation: no step there
        du = (c * g_u - b * g_v) / det
        dv = (a * g_v - b * g_u) / det
        (u0, u1), (v0, v1) = self.surface.domain
        new_u = np.clip(u + du, u0, u1)
        new_v = np.clip(v + dv, v0, v1)
        du = new_u - u
        dv = new_v - v
        self.u = new_u
        self.v = new_v
        foot = surf + su * du + sv * dv
        return foot, np.stack([new_u, new_v], axis=1)


def _wrap(curve: NurbsCurve, t: np.ndarray) -> np.ndarray:
    """Parameters of a closed loop brought into its domain ``[t0, t1)``."""
    t0, t1 = curve.domain
    return t0 + np.mod(t - t0, t1 - t0)


def _loop_track_step(surface: NurbsSurface, curve: NurbsCurve, x: np.ndarray, t: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """One warm-started Gauss-Newton step on the loop parameter; returns (foot (3, k), t)."""
    dc = curve.derivatives(t, 1)  # (k, 2, 2): C, C'
    d = surface.derivatives(dc[:, 0], 1)
    s = d[:, 0, 0].T
    tangent = d[:, 1, 0].T * dc[:, 1, 0] + d[:, 0, 1].T * dc[:, 1, 1]
    r = x - s
    tt = np.einsum("ik,ik->k", tangent, tangent)
    step = np.einsum("ik,ik->k", r, tangent) / np.where(tt > 0, tt, np.inf)
    t0, t1 = curve.domain
    step = np.clip(step, -(t1 - t0) / 8, (t1 - t0) / 8)
    foot = s + tangent * step
    return foot, _wrap(curve, t + step)


def relax_particle_spring(grid: Grid, trimmed: TrimmedSurface,
                          params: ParticleSpringParams | None = None, *,
                          progress: Callable[[int, int], None] | None = None
                          ) -> tuple[Grid, RelaxReport]:
    """Relax a grid with the paper's particle-spring method (eqs 12-19).

    Use :func:`gridkit.relax` with ``method="particle_spring"`` (or a
    :class:`ParticleSpringParams`); this is its implementation.

    Parameters
    ----------
    grid : Grid
        Nodes ``xyz (n, 3)`` on the surface with their ``uv (n, 2)``; boundary and corner
        nodes carry ``node_loops`` and ``boundary_t``. Quadrilateral and triangular grids alike
        (every edge is a spring).
    trimmed : TrimmedSurface
    params : ParticleSpringParams, optional
        Defaults to the paper's case-study values.
    progress : callable ``(iteration, total) -> None``, optional

    Returns
    -------
    grid : Grid
        The relaxed grid (nodes exactly on the surface and boundary nodes exactly on their
        curves when ``params.project``). A run that blows up (non-finite values, a node jumping
        more than one rod length in one step or leaving the surface by more than one rod
        length) returns the last stable state with ``report.diverged``.
    report : RelaxReport
        ``history``: one value per iteration of ``delta`` (eq 20, m), ``max_force`` (largest
        residual force on a free node), ``kinetic_energy``, ``max_step`` (m), ``k_spring``,
        ``surface_distance_max`` / ``curve_distance_max`` (m), ``guarded_nodes``.

    Notes
    -----
    Forces, per particle i (metres, mass ``m``):

    * springs, eqs 12-13: ``f = k_spring (l_d - l)`` along each member, summed per node;
    * boundary particles, eq 14: ``k_curve d^e1`` towards the closest point of their own
      boundary curve ``S(C(t))`` in 3D;
    * other particles, eq 15: ``k_surface d^e2`` towards the closest point of the surface;
    * eq 16 adds them; eqs 17-19 integrate with damping c and step dt.

    The closest points are tracked: each iteration takes one Gauss-Newton step from the
    particle's previous (u, v) (or t) and uses the foot of that step (the projection on the
    tangent plane / tangent line). Fixed nodes do not move and feel no force.
    """
    params = ParticleSpringParams() if params is None else params
    setup = _setup(grid, trimmed, params)
    # A blow-up (absurd dt or stiffness) is detected from non-finite values and reported;
    # numpy's overflow warnings on the way there would only be noise.
    with np.errstate(over="ignore", invalid="ignore"):
        return _run(grid, setup, params, progress)


@dataclass
class _Setup:
    surface: NurbsSurface
    curves: tuple[NurbsCurve, ...]
    order: np.ndarray  # permuted position -> original node index
    n_int: int  # free interior nodes: positions [0, n_int)
    loop_slices: list[tuple[int, int, int]]  # (loop, start, stop) of free boundary nodes
    n_free: int
    x: np.ndarray  # (3, n) permuted positions
    uv: np.ndarray  # (n, 2) permuted uv
    t: np.ndarray  # (n,) permuted boundary t
    i: np.ndarray  # (m,) permuted edge ends
    j: np.ndarray
    rod_length: float
    rest: np.ndarray  # (m,) slack length of every member (m)
    max_valence: int
    corners: np.ndarray  # (3, k) permuted (prev, node, next) of the guarded face corners
    corner_sign: np.ndarray  # (k,) +1 / -1: the turn each guarded corner must keep in uv
    loop_of: np.ndarray  # (n,) permuted loop index of every node (-1 interior)


def _rest_lengths(
    xyz: np.ndarray, edges: np.ndarray, edge_roles: np.ndarray, node_roles: np.ndarray,
    rod_length: float, params: ParticleSpringParams,
) -> np.ndarray:
    """Slack length of every member ``(m,)``: ``rod_length`` (eq 12's l), or the input length
    for diagonals / members ending on the boundary when the params ask for ``"initial"``."""
    rest = np.full(edges.shape[0], rod_length)
    if edges.shape[0] == 0:
        return rest
    keep = np.zeros(edges.shape[0], bool)
    if params.diagonal_rest == "initial":
        keep |= edge_roles == _EDGE_DIAGONAL
    if params.cut_rest == "initial":
        on_boundary = node_roles != _NODE_INTERIOR
        keep |= (on_boundary[edges[:, 0]] | on_boundary[edges[:, 1]]) & (
            edge_roles != _EDGE_BOUNDARY)
    if keep.any():
        d = xyz[edges[keep, 1]] - xyz[edges[keep, 0]]
        rest[keep] = np.sqrt(np.einsum("ij,ij->i", d, d))
    return rest


def _setup(grid: Any, trimmed: Any, params: ParticleSpringParams) -> _Setup:
    try:
        xyz = np.asarray(grid.xyz, float)
        uv = np.asarray(grid.uv, float)
        edges = np.asarray(grid.edges, np.intp)
        roles = np.asarray(grid.node_roles)
        loops_of = np.asarray(grid.node_loops, np.intp)
        bt = np.asarray(grid.boundary_t, float)
        fixed = np.asarray(grid.fixed, bool).copy()
        rod_length = float(grid.rod_length)
        edge_roles = np.asarray(grid.edge_roles)
    except AttributeError as exc:
        raise RelaxError(f"grid must be a gridkit Grid, got {type(grid).__name__}") from exc
    try:
        surface = trimmed.surface
        loops = tuple(trimmed.loops)
    except AttributeError as exc:
        raise RelaxError(
            f"trimmed must be a gridkit TrimmedSurface, got {type(trimmed).__name__}"
        ) from exc
    n = xyz.shape[0]
    if xyz.shape != (n, 3) or uv.shape != (n, 2) or not np.isfinite(xyz).all():
        raise RelaxError("grid nodes must be finite (n, 3) xyz with matching (n, 2) uv")
    if not (rod_length > 0 and math.isfinite(rod_length)):
        raise RelaxError(f"grid.rod_length must be a positive length in metres, got {rod_length}")
    corner = roles == 2
    if params.fix_corners:
        fixed |= corner
    else:
        fixed &= ~corner
    boundary = roles != _NODE_INTERIOR
    free_b = boundary & ~fixed
    bad = free_b & ((loops_of < 0) | (loops_of >= len(loops)))
    if bad.any():
        raise RelaxError(
            f"boundary node {int(np.flatnonzero(bad)[0])} has loop {int(loops_of[bad][0])}; "
            f"valid loops are 0..{len(loops) - 1}"
        )
    curves = loops

    interior_free = np.flatnonzero(~boundary & ~fixed)
    parts = [interior_free]
    loop_slices = []
    start = interior_free.size
    for index in range(len(loops)):
        nodes = np.flatnonzero(free_b & (loops_of == index))
        if nodes.size:
            parts.append(nodes)
            loop_slices.append((index, start, start + nodes.size))
            start += nodes.size
    parts.append(np.flatnonzero(fixed))
    order = np.concatenate(parts)
    position = np.empty(n, np.intp)
    position[order] = np.arange(n)
    t = bt[order].copy()
    x = np.ascontiguousarray(xyz[order].T)
    for index, a, b in loop_slices:
        missing = ~np.isfinite(t[a:b])
        if missing.any():  # no parameter given: seed from a dense sample of the loop
            t[a:b][missing] = closest_points_on_surface_curve(
                surface, curves[index], x[:, a:b][:, missing].T)[0]
        t[a:b] = _wrap(curves[index], t[a:b])
    valence = np.bincount(edges.ravel(), minlength=n) if edges.size else np.zeros(n, int)
    return _Setup(
        surface=surface, curves=curves, order=order, n_int=interior_free.size,
        loop_slices=loop_slices,
        n_free=start, x=x, uv=uv[order].copy(), t=t,
        i=position[edges[:, 0]] if edges.size else np.zeros(0, np.intp),
        j=position[edges[:, 1]] if edges.size else np.zeros(0, np.intp),
        rod_length=rod_length,
        rest=_rest_lengths(xyz, edges.reshape(-1, 2), edge_roles.reshape(-1), roles,
                           rod_length, params),
        max_valence=int(valence.max()) if n else 0,
        loop_of=np.where(boundary, loops_of, -1)[order],
        **_face_corners(getattr(grid, "faces", ()), position, uv[order]),
    )


# prevent_folds checks the face corners every this many iterations (and at the end), and
# sends the nodes of flipped corners back to the state of the previous check.
_FOLD_CHECK_EVERY = 5
# corners turning less than this (sine of the turn) in the input grid are not guarded
_FOLD_MIN_SINE = 1e-6


def _face_corners(faces: Any, position: np.ndarray, uv: np.ndarray) -> dict[str, np.ndarray]:
    """The face corners guarded by ``ParticleSpringParams.prevent_folds`` (permuted node positions).

    Every corner ``(prev, node, next)`` of every face, one corner per triangle (its turn is
    the triangle's orientation), kept when it turns the face's own way in the input uv (a
    reflex corner of a non-convex boundary face, or a straight one, is not guarded).
    """
    empty = {"corners": np.zeros((3, 0), np.intp), "corner_sign": np.zeros(0)}
    faces = [f for f in faces if len(f) >= 3]
    if not faces:
        return empty
    lengths = np.fromiter((len(f) for f in faces), np.intp, len(faces))
    flat = position[np.concatenate([np.asarray(f, np.intp) for f in faces])]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    face_of = np.repeat(np.arange(lengths.size), lengths)
    local = np.arange(flat.size) - starts[face_of]
    size = lengths[face_of]
    prev = flat[starts[face_of] + (local - 1) % size]
    nxt = flat[starts[face_of] + (local + 1) % size]
    a, b, c = uv[prev], uv[flat], uv[nxt]
    # the face's orientation: its shoelace area, summed over its corners
    shoelace = np.bincount(face_of, b[:, 0] * c[:, 1] - c[:, 0] * b[:, 1], minlength=lengths.size)
    orient = np.sign(shoelace)[face_of]
    turn = _corner_turn(a, b, c)
    # only corners that really turn: nodes in a row along a straight loop (turn ~ 0) may
    # slide past the line by round-off without folding anything
    scale = np.hypot(*(b - a).T) * np.hypot(*(c - b).T)
    keep = (turn * orient > _FOLD_MIN_SINE * scale) & ((size > 3) | (local == 0))
    return {"corners": np.stack([prev[keep], flat[keep], nxt[keep]]),
            "corner_sign": orient[keep]}


def _corner_turn(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed turn ``(b - a) x (c - b)`` of corners ``a -> b -> c`` (each ``(k, 2)``)."""
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - b[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - b[:, 0])


def _run(grid: Grid, st: _Setup, params: ParticleSpringParams,
         progress: Callable[[int, int], None] | None) -> tuple[Grid, RelaxReport]:
    n = st.x.shape[1]
    nf, ni = st.n_free, st.n_int
    total = params.iterations
    l_rest = st.rod_length  # l of eq (20) and the scale of the divergence tests
    slack = st.rest  # (m,) slack length of each spring (l, or the input length if asked)
    ks = spring_schedule(params, total + 1)
    dt, c, m = params.dt, params.damping, params.mass
    limit = stability_limit(params, st.max_valence)
    if dt >= limit:
        warnings.warn(
            f"relax: dt={dt:g} is not below the stability bound {limit:.3g} of the damped "
            f"update for this stiffness and damping (dt < 2c/k_max and dt < 2m/c); "
            "expect divergence",
            RuntimeWarning,
            stacklevel=3,
        )
    x = st.x
    vel = np.zeros((3, nf))
    tracker = _Tracker(st.surface, st.uv[:ni])
    t = st.t
    ei, ej = st.i, st.j

    hist = {
        key: np.full(total, np.nan)
        for key in ("delta", "max_force", "kinetic_energy", "max_step", "k_spring",
                    "surface_distance_max", "curve_distance_max", "guarded_nodes")
    }

    cap_surface, cap_curve = _pull_cap(params, params.e2), _pull_cap(params, params.e1)

    def forces(k_spring: float) -> tuple[np.ndarray, float, float, float, float]:
        """Resultant forces on the free nodes (3, nf), delta, max |F|, pull distances."""
        force = np.zeros((3, nf))
        if ei.size:
            d = np.take(x, ej, axis=1)
            d -= np.take(x, ei, axis=1)
            length = np.sqrt(np.einsum("ik,ik->k", d, d))
            delta = delta_of_lengths(length, l_rest)  # eq (20), always against l
            stretch = length - slack
            # eq (12): f = (l_d - l) k_spring, along the member (unit vector d / l_d)
            scale = np.divide(k_spring * stretch, length, out=np.zeros_like(length),
                              where=length > 0)
            d *= scale
            for axis in range(3):  # eq (13): sum over the springs at each particle
                force[axis] = (np.bincount(ei, d[axis], minlength=n)[:nf]
                               - np.bincount(ej, d[axis], minlength=n)[:nf])
        else:
            delta = 0.0
        surf_max = 0.0
        if ni:
            xi = x[:, :ni]
            foot, _ = tracker.step(xi)
            foot -= xi
            dist = np.sqrt(np.einsum("ik,ik->k", foot, foot))
            foot *= _pull_factor(params.k_surface, params.e2, dist, cap_surface)  # eq (15)
            force[:, :ni] += foot
            surf_max = float(dist.max())
        curve_max = 0.0
        for index, a, b in st.loop_slices:
            xb = x[:, a:b]
            foot, t[a:b] = _loop_track_step(st.surface, st.curves[index], xb, t[a:b])
            foot -= xb
            dist = np.sqrt(np.einsum("ik,ik->k", foot, foot))
            foot *= _pull_factor(params.k_curve, params.e1, dist, cap_curve)  # eq (14)
            force[:, a:b] += foot  # eq (16): curve pull for boundary particles
            curve_max = max(curve_max, float(dist.max()))
        fmax = float(np.sqrt(np.einsum("ik,ik->k", force, force).max())) if nf else 0.0
        return force, delta, fmax, surf_max, curve_max

    def snapshot() -> tuple[np.ndarray, ...]:
        return x[:, :nf].copy(), tracker.u.copy(), tracker.v.copy(), t.copy()

    corners, corner_sign = st.corners, st.corner_sign
    guard = params.prevent_folds and corners.shape[1] > 0
    check_every = _FOLD_CHECK_EVERY

    def current_uv() -> np.ndarray:
        """uv (n, 2) of every permuted node in the current state."""
        uv_now = st.uv.copy()  # fixed nodes keep theirs
        uv_now[:ni, 0], uv_now[:ni, 1] = tracker.u, tracker.v
        for index, a, b in st.loop_slices:
            uv_now[a:b] = st.curves[index].evaluate(t[a:b])
        return uv_now

    def flipped_corners(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        a, b, cc = corners
        ua, ub, uc = u[a], u[b], u[cc]
        va, vb, vc = v[a], v[b], v[cc]
        turn = (ub - ua) * (vc - vb) - (vb - va) * (uc - ub)
        return turn * corner_sign <= 0

    def undo_folds(uv_now: np.ndarray) -> int:
        """Send the nodes of flipped corners back to the checkpoint (prevent_folds)."""
        u, v = uv_now[:, 0].copy(), uv_now[:, 1].copy()
        reverted = np.zeros(n, bool)
        for _ in range(32):
            flipped = flipped_corners(u, v)
            if not flipped.any():
                break
            back = np.zeros(n, bool)
            back[corners[:, flipped].ravel()] = True
            back[nf:] = False
            if not (back & ~reverted).any():  # only reverted nodes left: undo the whole step
                back[:nf] = True
            idx = np.flatnonzero(back & ~reverted)
            x[:, idx] = chk["x"][:, idx]
            vel[:, idx] = 0.0
            inner = idx[idx < ni]
            tracker.u[inner], tracker.v[inner] = chk["u"][inner], chk["v"][inner]
            t[idx] = chk["t"][idx]
            u[idx], v[idx] = chk["uv"][idx, 0], chk["uv"][idx, 1]
            reverted |= back
            if back[:nf].all():
                break
        return int(np.count_nonzero(reverted))

    def checkpoint() -> dict[str, np.ndarray]:
        return {"x": x[:, :nf].copy(), "u": tracker.u.copy(), "v": tracker.v.copy(),
                "t": t.copy(), "uv": current_uv()}

    chk = checkpoint() if guard else {}
    stable = snapshot()
    stable_iteration = 0
    converged = diverged = False
    reason = ""
    done = 0
    last_fmax = math.nan
    for it in range(total + 1):
        k_now = float(ks[min(it, total)])
        force, delta, fmax, surf_max, curve_max = forces(k_now)
        if guard and it > 0 and (it % check_every == 0 or it == total):
            guarded = undo_folds(current_uv())
            if guarded:
                force, delta, fmax, surf_max, curve_max = forces(k_now)
            hist["guarded_nodes"][it - 1] = guarded
            chk = checkpoint()
        if it > 0:
            hist["delta"][it - 1] = delta
            hist["max_force"][it - 1] = fmax
            hist["surface_distance_max"][it - 1] = surf_max
            hist["curve_distance_max"][it - 1] = curve_max
        if not (math.isfinite(fmax) and math.isfinite(delta)):
            diverged, reason = True, "non-finite forces"
        elif max(surf_max, curve_max) > l_rest:
            diverged, reason = True, "a node left the surface by more than one rod length"
        if diverged:
            break
        last_fmax = fmax
        if it >= 2 * params.initial_iterations and fmax <= params.tolerance * max(
            params.k_spring, 1e-300
        ) * l_rest:
            converged = True
            break
        if it == total:
            break
        # eqs (17)-(19): a = (F - c v) / m; v' = v + a dt; d' = d + (v' + v) dt / 2
        acc = force
        acc -= c * vel
        acc /= m  # eq (17)
        new_vel = vel + acc * dt  # eq (18)
        move = new_vel + vel
        move *= 0.5 * dt
        x[:, :nf] += move  # eq (19)
        vel = new_vel
        step = float(np.sqrt(np.einsum("ik,ik->k", move, move).max())) if nf else 0.0
        kinetic = 0.5 * m * float(np.einsum("ik,ik->", vel, vel))
        hist["kinetic_energy"][it] = kinetic
        hist["max_step"][it] = step
        hist["k_spring"][it] = k_now
        done = it + 1
        if not math.isfinite(kinetic) or not math.isfinite(step):
            diverged, reason = True, "non-finite velocities"
            break
        if step > l_rest:
            diverged, reason = True, "a node moved more than one rod length in one step"
            break
        if done % 25 == 0 and step < 0.1 * l_rest:
            stable = snapshot()
            stable_iteration = done
        if progress is not None:
            progress(done, total)

    if guard and not diverged:  # the final state is checked too (e.g. after convergence)
        undo_folds(current_uv())
    if diverged:
        x[:, :nf], tracker.u, tracker.v, t[:] = stable
        d_surface, d_curve = pull_stable_distance(params)
        message = (
            f"diverged at iteration {done} ({reason}); returned the last stable state "
            f"(iteration {stable_iteration}); the damped update is stable for dt < {limit:.3g} "
            f"for these springs, and the pulls only for nodes within {d_surface:.3g} m of the "
            f"surface and {d_curve:.3g} m of the boundary curves: reduce dt or the "
            "stiffnesses, or raise damping"
        )
        hist = {key: val[:done] for key, val in hist.items()}
    elif converged:
        message = (f"converged after {done} iterations: largest residual force "
                   f"{last_fmax:.3g} <= tolerance")
        hist = {key: val[:done] for key, val in hist.items()}
    else:
        message = (f"stopped at the iteration limit ({done}); largest residual force "
                   f"{last_fmax:.3g} above the tolerance")

    xyz_p, uv_p, t_p = _finish(st, x, tracker, t, params.project)
    xyz = np.empty_like(xyz_p)
    uv = np.empty_like(uv_p)
    bt = np.empty_like(t_p)
    xyz[st.order] = xyz_p
    uv[st.order] = uv_p
    bt[st.order] = t_p
    relaxed = grid.with_positions(xyz, uv, boundary_t=bt)
    report = RelaxReport(
        method="particle_spring", converged=converged, diverged=diverged, iterations=done,
        message=message, energy_before=_spring_energy(grid, st.rest),
        energy_after=_spring_energy(relaxed, st.rest), history=hist, params=params)
    return relaxed, report


def _spring_energy(grid: Grid, rest: np.ndarray) -> dict[str, float]:
    """The springs' energy of eq 12 in the units of :data:`gridkit.relaxation.fair.ENERGY_TERMS`:
    ``sum ((l_d - l) / l)^2`` over the members (l the rod length, rest the slack lengths)."""
    lengths = grid.edge_lengths()
    # rest is in the permuted edge order of _Setup, which keeps the grid's edge order
    return {"length": float(np.sum(((lengths - rest) / grid.rod_length) ** 2))}


def _finish(
    st: _Setup, x: np.ndarray, tracker: _Tracker, t: np.ndarray, project: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Permuted (xyz (n, 3), uv (n, 2), boundary_t (n,)) of the final state.

    With ``project`` interior nodes go to their closest surface points and boundary nodes to
    their closest points on their own loop in 3D (full Newton, warm-started from the tracked
    parameters), so the result lies exactly on the surface and the loops.
    """
    xyz = np.ascontiguousarray(x.T).copy()
    uv = st.uv.copy()
    ni = st.n_int
    if ni:
        uv_int = np.stack([tracker.u, tracker.v], axis=1)
        if project:
            uv_int, xyz[:ni], _ = st.surface.closest_points(xyz[:ni], uv_int)
        uv[:ni] = uv_int
    for index, a, b in st.loop_slices:
        curve = st.curves[index]
        if project:
            tracked = t[a:b].copy()
            t_p = closest_points_on_surface_curve(st.surface, curve, xyz[a:b], tracked)[0]
            t[a:b] = _keep_loop_order(curve, t, st.loop_of == index, a, b, t_p)
            xyz[a:b] = st.surface.evaluate(curve.evaluate(t[a:b]))
        uv[a:b] = curve.evaluate(t[a:b])
    return xyz, uv, t.copy()


#: the final projection may move a boundary node along its loop by at most this fraction of
#: the parameter gap to its neighbour on that side (so two neighbours keep at least half
#: their gap and their order)
_PROJECTION_REACH = 0.25


def _keep_loop_order(curve: NurbsCurve, t: np.ndarray, on_loop: np.ndarray, a: int, b: int,
                     t_projected: np.ndarray) -> np.ndarray:
    """The projected loop parameters ``t_projected`` (b - a,) of the free boundary nodes at
    permuted positions ``[a, b)``, held within :data:`_PROJECTION_REACH` of the gaps to their
    neighbours along the loop (``on_loop`` (n,) bool: every node of the loop, fixed ones
    too, at their tracked parameters ``t``).

    The closest point on the loop in 3D of a node that the springs left off the loop can lie
    on the far side of its neighbour, or on a neighbour's foot: unheld, the projection swapped
    nodes along a loop (members overlapping it) and collapsed boundary members to 2e-6 l.
    """
    t0, t1 = curve.domain
    period = t1 - t0
    members = np.flatnonzero(on_loop)
    if members.size < 2:
        return t_projected
    tracked = t[a:b]
    order = np.argsort(t[members], kind="stable")
    sorted_t = t[members][order]
    rank = np.empty(members.size, np.intp)
    rank[order] = np.arange(members.size)
    where = rank[np.searchsorted(members, np.arange(a, b))]
    gaps = np.diff(np.concatenate([sorted_t, [sorted_t[0] + period]]))  # to the next one
    ahead = gaps[where]
    behind = gaps[(where - 1) % members.size]
    offset = np.mod(t_projected - tracked + period / 2, period) - period / 2
    offset = np.clip(offset, -_PROJECTION_REACH * behind, _PROJECTION_REACH * ahead)
    return _wrap(curve, tracked + offset)
