"""Optional dependencies: which extra brings which module (private).

The core (``pip install gridkit-shells``) needs numpy, scipy, shapely and geomdl only. The
heavy parts come with extras (``pyproject.toml``):

========  ==========================================  =====================================
extra     brings                                      for
========  ==========================================  =====================================
cad       build123d (with OCP), rhino3dm,             STEP / IGES / BREP / .3dm in and out,
          ifcopenshell, ezdxf                         IFC and DXF out
viz       plotly, matplotlib                          :mod:`gridkit.viz`, ``grid.html``,
                                                      :mod:`gridkit.pictures`
designer  ipywidgets, anywidget, plotly               :mod:`gridkit.widgets`
app       the designer's, voila                       ``gridkit app``
sweep     dask, distributed, pandas, pyarrow          :func:`gridkit.sweep` (Dask), its table
all       all of the above
========  ==========================================  =====================================

:func:`require` imports a module of an extra, or raises :class:`MissingExtraError` with one
line naming the extra to install.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from gridkit.errors import MissingExtraError

__all__ = ["DISTRIBUTION", "EXTRAS", "require"]

#: the distribution name on the package index (the import name is gridkit)
DISTRIBUTION = "gridkit-shells"

#: extra -> the top-level modules it brings
EXTRAS: dict[str, tuple[str, ...]] = {
    "cad": ("OCP", "build123d", "rhino3dm", "ifcopenshell", "ezdxf"),
    "viz": ("plotly", "matplotlib"),
    "designer": ("ipywidgets", "anywidget", "plotly"),
    "app": ("voila", "ipywidgets", "anywidget", "plotly"),
    "sweep": ("dask", "distributed", "pandas", "pyarrow"),
}


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` (a module of ``extra``), or say in one line which extra is missing.

    Parameters
    ----------
    module : str
        The module to import, e.g. ``"OCP.STEPControl"``.
    extra : str
        The extra of :data:`EXTRAS` that brings it.
    what : str
        What needs it, the start of the message (``"STEP export"``).

    Raises
    ------
    MissingExtraError
        ``gridkit: STEP export needs the 'cad' extra: pip install "gridkit-shells[cad]"``
        when the module's package is not installed. Any other import failure of an installed
        package is raised as it is.

    Examples
    --------
    >>> require("math", "cad", "nothing").__name__
    'math'
    >>> try:
    ...     require("gridkit_no_such_module", "cad", "STEP export")
    ... except MissingExtraError as exc:
    ...     print(exc)
    gridkit: STEP export needs the 'cad' extra: pip install "gridkit-shells[cad]"
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        missing = getattr(exc, "name", None) or ""
        if missing.split(".")[0] != module.split(".")[0]:
            raise
        raise MissingExtraError(f"gridkit: {what} needs the {extra!r} extra: pip install "
                                f"\"{DISTRIBUTION}[{extra}]\"") from exc
