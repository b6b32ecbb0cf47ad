"""The report every relaxation method leaves on the grid it returns (``relax(...).report``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["RelaxReport"]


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

    def __post_init__(self) -> None:
        for value in self.history.values():
            value.setflags(write=False)
