"""Relaxation of a grid on its trimmed surface: ``relax(grid, trimmed) -> Grid``.

Two methods, chosen by name or by the type of the parameters:

- ``"fair"`` (the default, :mod:`gridkit.relaxation.fair`): a converged minimisation of one
  energy (member lengths towards the rod length, fairness along every continuous member,
  barriers that keep every face valid) in the surface's own parameters, so every state is
  exactly on the surface and on its loops;
- ``"particle_spring"`` (:mod:`gridkit.relaxation.particle_spring`): the paper's particle-spring
  system of eqs 12-19, explicit damped dynamics with pulls to the surface and the loops.

The relaxed grid carries a :class:`RelaxReport` as ``grid.report``.

Examples
--------
>>> import gridkit
>>> trimmed = gridkit.builtin_surface("relaxation_example")
>>> grid = gridkit.generate(trimmed, [[[-18, -13], [18, 13]], [[-18, 13], [18, -13]]], 4.0)
>>> relaxed = gridkit.relax(grid, trimmed)
>>> relaxed.report.method, relaxed.report.converged
('fair', True)
>>> gridkit.measure(relaxed)["delta"] < gridkit.measure(grid)["delta"]
True
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit import _validate as check
from gridkit._rows import isin, unique
from gridkit.errors import RelaxError
from gridkit.relaxation._report import RelaxReport
from gridkit.relaxation.fair import ENERGY_TERMS, FairParams, relax_fair
from gridkit.relaxation.particle_spring import (
    ParticleSpringParams,
    pull_stable_distance,
    relax_particle_spring,
    spring_schedule,
    stability_limit,
)

if TYPE_CHECKING:
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = [
    "relax",
    "METHODS",
    "DEFAULT_METHOD",
    "RelaxReport",
    "FairParams",
    "ParticleSpringParams",
    "ENERGY_TERMS",
    "params_for",
    "spring_schedule",
    "stability_limit",
    "pull_stable_distance",
]

#: method name -> (parameter class, implementation ``(grid, trimmed, params, *, progress)``)
METHODS: dict[str, tuple[type, Callable[..., tuple[Any, RelaxReport]]]] = {
    "fair": (FairParams, relax_fair),
    "particle_spring": (ParticleSpringParams, relax_particle_spring),
}
DEFAULT_METHOD = "fair"


def params_for(method: str, **values: Any) -> FairParams | ParticleSpringParams:
    """The parameters of a method by name, with some values set (unknown names refused).

    Examples
    --------
    >>> params_for("fair", fairness_weight=4.0).fairness_weight
    4.0
    """
    method = check.choice(method, "relaxation method", METHODS, RelaxError)
    return METHODS[method][0]().replace(**values)


def relax(grid: Grid, trimmed: TrimmedSurface,
          params: FairParams | ParticleSpringParams | None = None, *,
          method: str | None = None, progress: Callable[[int, int], None] | None = None,
          **overrides: Any) -> Grid:
    """Relax a grid on its trimmed surface.

    Parameters
    ----------
    grid : Grid
        The grid to relax, its nodes on ``trimmed``'s surface (as :func:`gridkit.generate`
        makes them).
    trimmed : TrimmedSurface
        The surface and its loops.
    params : FairParams or ParticleSpringParams, optional
        The method's parameters; their type chooses the method. Default: the defaults of
        ``method``.
    method : {"fair", "particle_spring"}, optional
        The method, when ``params`` is not given (default ``"fair"``); given with ``params``
        it must agree with their type.
    progress : callable ``(iteration, budget) -> None``, optional
        Called as the run advances.
    **overrides
        Single parameters replacing those of ``params`` (for example ``fairness_weight=4``).

    Returns
    -------
    Grid
        The relaxed grid (same topology and roles), with its :class:`RelaxReport` as
        ``.report``; ``.report.validity`` is the grid checked against the validity contract
        (:func:`gridkit.metrics.validity`). Where the relaxed grid breaks it at a spot the
        input did not, those nodes are moved back toward their input places (a final
        clean-up, kept only where it helps; the report's ``message`` says how many nodes
        were), except with the paper's unguarded ``prevent_folds=False``.

    Warns
    -----
    GridValidityWarning
        The relaxed grid breaks the validity contract (the message names the spots).

    Raises
    ------
    RelaxError
        On a grid or surface of the wrong type, an unknown method or parameter, parameters of
        another method than ``method``, or a progress that is not callable.
    """
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

    if not isinstance(grid, Grid):
        raise RelaxError(f"grid must be a gridkit Grid, got {check.type_name(grid)}")
    if not isinstance(trimmed, TrimmedSurface):
        raise RelaxError(f"trimmed must be a gridkit TrimmedSurface, got "
                         f"{check.type_name(trimmed)}")
    if params is None:
        name = DEFAULT_METHOD if method is None else check.choice(
            method, "relaxation method", METHODS, RelaxError)
        params = METHODS[name][0]()
    else:
        by_type = [key for key, (cls, _) in METHODS.items() if type(params) is cls]
        if not by_type:
            kinds = ", ".join(cls.__name__ for cls, _ in METHODS.values())
            raise RelaxError(f"params must be one of {kinds}, got {check.type_name(params)}")
        name = by_type[0]
        if method is not None and check.choice(method, "relaxation method", METHODS,
                                               RelaxError) != name:
            raise RelaxError(f"method {method!r} does not match params of type "
                             f"{type(params).__name__} (method {name!r})")
    if overrides:
        params = params.replace(**overrides)
    if progress is not None and not callable(progress):
        raise RelaxError("progress must be a callable (iteration, total) -> None or None")
    relaxed, report = METHODS[name][1](grid, trimmed, params, progress=progress)
    from gridkit.generation import _warn
    from gridkit.metrics import GridValidityWarning, ValidityLimits, validity

    before = getattr(grid.report, "validity", None)
    limits = before.limits if before is not None else ValidityLimits()
    checked = validity(relaxed, trimmed, limits)
    if not checked.valid and getattr(params, "prevent_folds", True):
        # (the paper's unguarded particle spring, prevent_folds=False, is left as it moved)
        relaxed, checked, moved = _step_back(grid, relaxed, trimmed, limits, checked)
        if moved:
            report = dataclasses.replace(report, message=(
                f"{report.message}; {moved} nodes moved back toward the input where the "
                "relaxed grid broke the validity contract at spots the input did not"))
    report = dataclasses.replace(report, validity=checked)
    if not checked.valid:
        _warn(GridValidityWarning(f"relax ({name}): {checked.summary()}"))
    return relaxed.with_report(report)



#: the fractions of the way back to the input tried, in turn, by :func:`_step_back`
_STEP_BACK = (0.5, 1.0)
#: rounds of :func:`_step_back` (each may widen the nodes moved by one ring of neighbours;
#: campaign roof 8862 weights, a fan of 5-10 l members, needed 6: two spots mended by the
#: first round came back one ring out)
_STEP_BACK_ROUNDS = 8


def _step_back(grid: Any, relaxed: Any, trimmed: Any, limits: Any, checked: Any
               ) -> tuple[Any, Any, int]:
    """The relaxation's final clean-up: where ``relaxed`` breaks the validity contract at a
    spot (a kind and its nodes) that the input ``grid`` does not, the nodes of those spots
    are moved back toward their input places (interior nodes in uv, loop nodes along their
    loop), half-way and then all the way, then with their neighbours too; a move is kept
    only when the grid then has fewer such new spots and no more spots in all. Returns the
    grid kept, its check, and how many nodes were moved (0: ``relaxed`` as it was)."""
    from gridkit.grid import NODE_INTERIOR
    from gridkit.metrics import validity

    base = validity(grid, trimmed, limits)
    old = {(v.kind, frozenset(v.nodes)) for v in base.violations}

    def new_spots(c: Any) -> list[Any]:
        return [v for v in c.violations if (v.kind, frozenset(v.nodes)) not in old]

    fresh = new_spots(checked)
    if not fresh:
        return relaxed, checked, 0
    uv0, uv1 = np.asarray(grid.uv, float), np.asarray(relaxed.uv, float)
    t0, t1 = np.asarray(grid.boundary_t, float), np.asarray(relaxed.boundary_t, float)
    roles, loops = np.asarray(grid.node_roles), np.asarray(grid.node_loops)
    edges = np.asarray(grid.edges)
    current, now, moved = relaxed, checked, np.zeros(grid.n_nodes, bool)

    def placed(nodes: np.ndarray, alpha: float) -> Any:
        uv = np.asarray(current.uv, float).copy()
        bt = np.asarray(current.boundary_t, float).copy()
        inner = nodes[roles[nodes] == NODE_INTERIOR]
        uv[inner] = uv1[inner] + alpha * (uv0[inner] - uv1[inner])
        for li in unique(loops[nodes[roles[nodes] != NODE_INTERIOR]]).tolist():
            curve = trimmed.loops[int(li)]
            lo, hi = curve.domain
            period = hi - lo
            on = nodes[(roles[nodes] != NODE_INTERIOR) & (loops[nodes] == li)]
            step = (t0[on] - t1[on] + 0.5 * period) % period - 0.5 * period
            bt[on] = lo + (t1[on] + alpha * step - lo) % period
            uv[on] = np.asarray(curve.evaluate(bt[on]), float).reshape(-1, 2)
        xyz = np.asarray(trimmed.surface.evaluate(uv), float)
        return current.with_positions(xyz, uv, boundary_t=bt)

    ring = 0
    for _ in range(_STEP_BACK_ROUNDS):
        fresh = new_spots(now)
        if not fresh:
            break
        nodes = unique(np.concatenate([np.asarray(v.nodes, np.intp) for v in fresh]))
        for _ in range(ring):
            nodes = unique(np.concatenate([nodes, edges[isin(edges, nodes).any(axis=1)]
                                              .ravel()]))
        for alpha in _STEP_BACK:
            trial = placed(nodes, alpha)
            c = validity(trial, trimmed, limits)
            if len(new_spots(c)) < len(fresh) and len(c.violations) <= len(now.violations):
                current, now = trial, c
                moved[nodes] = True
                break
        else:
            ring += 1
    return current, now, int(moved.sum())
