"""Shared fixtures: the standard test surfaces (built by ``surfaces.py``) and the built-ins.

Every hypothesis test runs derandomized (the same examples on every run, no example database),
so the suite passes or fails the same way on every clean clone; ``HYPOTHESIS_PROFILE=explore``
draws new random examples (and more of them) for a search by hand.
"""

from __future__ import annotations

import os

import pytest
import surfaces
from hypothesis import settings

from gridkit.nurbs import NurbsSurface
from gridkit.trim import TrimmedSurface

settings.register_profile("gridkit", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False, database=None,
                          max_examples=settings.default.max_examples * 4)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "gridkit"))


@pytest.fixture
def dome() -> NurbsSurface:
    """:func:`surfaces.dome`: a 10 m bicubic patch with a 1 m bump, uv [0, 1]^2."""
    return surfaces.dome()


@pytest.fixture
def dome_trimmed(dome: NurbsSurface) -> TrimmedSurface:
    """The dome trimmed by its domain rectangle."""
    return TrimmedSurface(dome)


@pytest.fixture
def plane() -> NurbsSurface:
    """:func:`surfaces.plane`: the 3 m x 2 m rectangle at z = 0, uv [0, 1]^2."""
    return surfaces.plane()


@pytest.fixture
def freeform() -> TrimmedSurface:
    """:func:`surfaces.freeform_surface` trimmed by its unit-square loop (the lattice tests')."""
    return surfaces.rectangle_trimmed(surfaces.freeform_surface())


@pytest.fixture(scope="session")
def relaxation_example() -> TrimmedSurface:
    """The built-in ``relaxation_example``: 40 m x 30 m, untrimmed, uv = plan metres."""
    from gridkit.cases import builtin_surface

    return builtin_surface("relaxation_example")


#: the two diagonals of ``relaxation_example`` (uv = plan metres), the guides of many tests
DIAGONALS = [[[-18.0, -13.0], [18.0, 13.0]], [[-18.0, 13.0], [18.0, -13.0]]]


@pytest.fixture
def diagonals() -> list[list[list[float]]]:
    """:data:`DIAGONALS`, a fresh copy."""
    return [[list(p) for p in g] for g in DIAGONALS]
