"""What the relaxation methods share: the report they leave on the grid they return
(``relax(...).report``), and the copy-with-changes of their parameter classes."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from gridkit.errors import RelaxError

__all__ = ["RelaxReport", "replaced"]

P = TypeVar("P")


def replaced(params: P, kind: str, overrides: Mapping[str, Any]) -> P:
    """A copy of a frozen parameter dataclass with some fields changed; an unknown name raises
    ``RelaxError`` listing the valid ones (``kind`` names the method in the message)."""
    names = {f.name for f in dataclasses.fields(params)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise RelaxError(f"unknown {kind}parameter(s) {', '.join(unknown)}; valid: "
                         f"{', '.join(sorted(names))}")
    return dataclasses.replace(params, **overrides)


@dataclass(frozen=True)
class RelaxReport:
    """How a relaxation ran: ``gridkit.relax(grid, trimmed).report``.

    Attributes
    ----------
    method : str
        ``"fair"`` or ``"particle_spring"``.
    converged : bool
        The method's stopping rule was met within its iteration budget (fair: the scaled
        gradient, the step or the energy decrease; particle spring: the largest residual force).
    diverged : bool
        The run blew up and the last stable state was returned (particle spring only; the fair
        method only accepts steps that lower its energy and keep the grid valid).
    iterations : int
        Iterations used.
    message : str
        One line: how the run ended.
    energy_before, energy_after : mapping of str -> float
        The energy terms of the input and of the result, dimensionless (lengths in units of the
        rod length): every term of :data:`gridkit.relaxation.fair.ENERGY_TERMS` for the fair
        method; ``length`` (``sum ((l_d - l) / l)^2``, the springs of eq 12) for the particle
        spring.
    history : mapping of str -> (k,) float arrays
        Per iteration (particle spring) or per accepted step (fair); the keys are listed in the
        method's documentation.
    params : FairParams or ParticleSpringParams
        The parameters used.
    validity : GridValidity or None
        The relaxed grid checked against the validity contract
        (:func:`gridkit.metrics.validity`, with the limits ``generate`` used when the input
        grid carries its report, else the defaults); :func:`gridkit.relax` sets it and warns
        (:class:`gridkit.metrics.GridValidityWarning`) when it does not hold.
    """

    method: str
    converged: bool
    diverged: bool
    iterations: int
    message: str
    energy_before: Mapping[str, float]
    energy_after: Mapping[str, float]
    history: Mapping[str, np.ndarray] = field(repr=False)
    params: Any
    validity: Any = None

    def __post_init__(self) -> None:
        for value in self.history.values():
            value.setflags(write=False)
