"""DXF writer (ezdxf, the ``cad`` extra): members as 3D lines on a layer per role."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from gridkit.grid import EDGE_ROLE_LABELS

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit._atomic import Job
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["dxf_jobs"]

_DXF_COLOURS = MappingProxyType({0: 1, 1: 5, 2: 3, 3: 2})  # ACI: red, blue, green, yellow


def _write_dxf(grid: Grid, target: str) -> None:
    import ezdxf

    document = ezdxf.new("R2010")
    document.header["$INSUNITS"] = 6  # metres
    document.header["$MEASUREMENT"] = 1  # metric
    modelspace = document.modelspace()
    xyz = np.asarray(grid.xyz, float)
    for code, name in enumerate(EDGE_ROLE_LABELS):
        chosen = np.asarray(grid.edges)[np.asarray(grid.edge_roles) == code]
        if not len(chosen):
            continue
        layer = name.upper()
        document.layers.add(layer, color=_DXF_COLOURS[code])
        for i, j in chosen:
            modelspace.add_line(tuple(xyz[i]), tuple(xyz[j]), dxfattribs={"layer": layer})
    document.layers.add("NODES", color=7)
    for p in xyz:
        modelspace.add_point(tuple(p), dxfattribs={"layer": "NODES"})
    document.saveas(target)


def dxf_jobs(grid: Grid, path: Path, surface: TrimmedSurface | None) -> Sequence[Job]:
    """The ``.dxf`` writer: ezdxf R2010, ``$INSUNITS = 6`` (metres); members as 3D ``LINE``
    entities on layers ``FAMILY_A``, ``FAMILY_B``, ``BOUNDARY``, ``DIAGONAL``; nodes as
    ``POINT`` entities on layer ``NODES``."""
    return [(path, lambda temporary: _write_dxf(grid, temporary))]
