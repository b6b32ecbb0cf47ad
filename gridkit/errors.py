"""The error hierarchy of gridkit.

Every error a user can cause is a :class:`GridkitError` (a ``ValueError``) with a
one-line message naming what is wrong and what would be valid. Each pipeline stage
has its own subclass so callers can catch one stage's failures.
"""

from __future__ import annotations


class GridkitError(ValueError):
    """Base class of every gridkit error caused by bad input."""


# --- NURBS kernel (gridkit.nurbs) -------------------------------------------------
class NurbsError(GridkitError):
    """A NURBS curve or surface is invalid or an operation on it cannot be done."""


class KnotVectorError(NurbsError):
    """A knot vector has the wrong length, is decreasing, or is not clamped."""


class WeightError(NurbsError):
    """Weights are not positive and finite, or do not match the control points."""


class ShapeError(NurbsError):
    """An array has the wrong shape, dtype or contains NaN/inf."""


class DegreeError(NurbsError):
    """A degree is not a positive integer compatible with the control points."""


# --- later stages -----------------------------------------------------------------
class TrimError(GridkitError):
    """A trimming loop is open, self-intersecting, outside the domain or overlapping."""


class FlattenError(GridkitError):
    """Flattening cannot be done (bad resolution, degenerate surface, fold-over)."""


class GuideError(GridkitError):
    """A guide-line is degenerate, outside the domain, or its offsets fold."""


class GenerateError(GridkitError):
    """Grid generation cannot proceed (bad rod length, too many nodes, empty grid)."""


class GridError(GridkitError):
    """A Grid value is inconsistent (indices out of range, bad roles) or unreadable."""


class RelaxError(GridkitError):
    """Relaxation parameters are invalid."""


class CaseError(GridkitError):
    """A case file is unreadable or has a missing, misspelled or invalid key."""


class ExchangeError(GridkitError):
    """A CAD or data file cannot be read or written."""


class SweepError(GridkitError):
    """A sweep file is unreadable or has a bad key, or a sweep cannot write its results."""


class MissingExtraError(GridkitError, ImportError):
    """An optional part of gridkit needs a dependency that is not installed.

    The message names the extra to install, e.g. ``gridkit: STEP export needs the 'cad'
    extra: pip install "gridkit-shells[cad]"``. It is an :class:`ImportError` too.
    """
