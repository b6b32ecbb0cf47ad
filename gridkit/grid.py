"""The :class:`Grid` value type: nodes, members, faces and their roles.

A grid is what :func:`gridkit.generate` produces and what relaxation, metrics, views and exports
consume. It is an immutable, validated value: every array is read-only, every index is checked
at construction, and a grid survives a JSON round trip bit for bit (:meth:`Grid.to_json` writes
floats with ``repr`` precision).

Role codes
----------
Node roles (``Grid.node_roles``, ``int8``):

- :data:`NODE_INTERIOR` = 0: a free node inside the trimmed domain (``node_loops == -1``,
  ``boundary_t`` NaN).
- :data:`NODE_BOUNDARY` = 1: a node on trimming loop ``node_loops[i]`` at curve parameter
  ``boundary_t[i]``.
- :data:`NODE_CORNER` = 2: a boundary node at a corner of its loop (fixed by default).

Edge roles (``Grid.edge_roles``, ``int8``):

- :data:`EDGE_A` = 0, :data:`EDGE_B` = 1: members along guide-line ``edge_lines[k]`` of family
  a or b.
- :data:`EDGE_BOUNDARY` = 2: a member along trimming loop ``edge_lines[k]``.
- :data:`EDGE_DIAGONAL` = 3: a diagonal added by :meth:`Grid.triangulate` (``edge_lines == -1``).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from itertools import chain
from typing import Any

import numpy as np

from gridkit._rows import isin, row_norms
from gridkit._validate import length, real_array
from gridkit.errors import GridError

__all__ = [
    "EDGE_A",
    "EDGE_B",
    "EDGE_BOUNDARY",
    "EDGE_DIAGONAL",
    "EDGE_ROLE_LABELS",
    "EDGE_ROLE_NAMES",
    "FORMAT",
    "Grid",
    "NODE_BOUNDARY",
    "NODE_CORNER",
    "NODE_INTERIOR",
    "NODE_ROLE_NAMES",
]

NODE_INTERIOR = 0
NODE_BOUNDARY = 1
NODE_CORNER = 2

EDGE_A = 0
EDGE_B = 1
EDGE_BOUNDARY = 2
EDGE_DIAGONAL = 3

#: role code -> name used in JSON, the CSV tables (``gridkit.nodes/1``, ``gridkit.members/1``),
#: the ``role`` user string of .3dm members and property of IFC members
NODE_ROLE_NAMES: tuple[str, ...] = ("interior", "boundary", "corner")
EDGE_ROLE_NAMES: tuple[str, ...] = ("a", "b", "boundary", "diagonal")
#: edge role code -> name in CAD and exchange files (STEP/IGES item names, BREP compounds, DXF
#: layers in upper case, .3dm layers, IFC member descriptions)
EDGE_ROLE_LABELS: tuple[str, ...] = ("family_a", "family_b", "boundary", "diagonal")

#: rows of a long array :meth:`Grid.to_json` writes at a time (its pieces stay in cache)
_JSON_ROWS = 32768
#: format tag of the JSON layout written by :meth:`Grid.to_json`
FORMAT = "gridkit.grid/1"

_JSON_KEYS = (
    "format", "units", "rod_length", "xyz", "uv", "edges", "faces", "node_roles",
    "node_loops", "boundary_t", "edge_roles", "edge_lines", "fixed",
)

# relative tolerance under which two diagonals of a quadrilateral count as equally long
_TIE_RTOL = 1e-12
# two triangulations whose smallest angles differ by less than this (radians) count as equal
_ANGLE_TIE = 1e-9


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------
def _float_array(value: Any, name: str, width: int | None, n: int | None) -> np.ndarray:
    arr = real_array(value, f"Grid.{name}", GridError)  # a copy: the grid owns its arrays
    if width is not None and arr.size == 0 and arr.ndim == 1:
        arr = arr.reshape(0, width)
    want = f"({'n' if n is None else n}, {width})" if width is not None else f"({n},)"
    if width is not None:
        if arr.ndim != 2 or arr.shape[1] != width:
            raise GridError(f"Grid.{name} must have shape {want}, got {arr.shape}")
    elif arr.ndim != 1:
        raise GridError(f"Grid.{name} must have shape {want}, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise GridError(f"Grid.{name} must have shape {want} (one row per node), got {arr.shape}")
    return arr


def _int_array(value: Any, name: str, shape: tuple[int | None, ...], dtype: Any) -> np.ndarray:
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise GridError(f"Grid.{name} must be an array of integers ({exc})") from None
    if raw.size == 0 and len(shape) == 2:
        raw = raw.reshape(0, shape[1])
    if raw.dtype == bool or not (np.issubdtype(raw.dtype, np.integer)
                                 or np.issubdtype(raw.dtype, np.floating)):
        raise GridError(f"Grid.{name} must hold integers, got dtype {raw.dtype}")
    if np.issubdtype(raw.dtype, np.floating):
        if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            raise GridError(f"Grid.{name} must hold integers, got non-integral values")
    dims = ["n" if s is None else str(s) for s in shape]
    want = f"({dims[0]},)" if len(dims) == 1 else "(" + ", ".join(dims) + ")"
    if raw.ndim != len(shape) or any(
            s is not None and s != a for s, a in zip(shape, raw.shape, strict=True)):
        raise GridError(f"Grid.{name} must have shape {want}, got {raw.shape}")
    if np.any(raw > np.iinfo(dtype).max) or np.any(raw < np.iinfo(dtype).min):
        raise GridError(f"Grid.{name} holds values outside the range of {np.dtype(dtype).name}")
    return np.array(raw, dtype=dtype)


def _freeze(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


# --------------------------------------------------------------------------------------
# the value type
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False, repr=False)
class Grid:
    """A structural grid on a surface: nodes, members (edges), faces and their roles.

    Parameters
    ----------
    xyz : (n, 3) float
        Node positions on the surface (m).
    uv : (n, 2) float
        Surface parameters of the nodes.
    edges : (m, 2) int
        Members as pairs of node indices (0-based). ``i < j`` is not required; an edge may not
        join a node to itself and no two edges may join the same pair of nodes.
    faces : sequence of sequences of int
        Node cycles (at least three distinct nodes each), counter-clockwise in uv (the
        producer's duty, e.g. :func:`gridkit.generate`; not checked here, since relaxation may
        move nodes). Stored as a tuple of tuples of Python ints.
    node_roles : (n,) int8
        :data:`NODE_INTERIOR`, :data:`NODE_BOUNDARY` or :data:`NODE_CORNER`.
    node_loops : (n,) int
        Trimming-loop index of boundary and corner nodes (0 outer, 1.. holes), -1 for interior
        nodes.
    boundary_t : (n,) float
        Curve parameter of boundary and corner nodes on their loop; NaN for interior nodes.
    edge_roles : (m,) int8
        :data:`EDGE_A`, :data:`EDGE_B`, :data:`EDGE_BOUNDARY` or :data:`EDGE_DIAGONAL`.
    edge_lines : (m,) int
        Guide-line index within its family for A/B edges, loop index for boundary edges, -1
        for diagonals. Edges sharing ``(edge_roles, edge_lines)`` form continuous members.
    rod_length : float
        The target (slack) member length l (m), > 0.
    fixed : (n,) bool, optional
        Nodes relaxation must not move. Default: the corner nodes.
    report : object, optional (keyword only)
        The report of the stage that made the grid (:class:`gridkit.generation.GenerateReport`
        for :func:`gridkit.generate`), read-only; None for a grid built otherwise. It is not
        part of the value: equality, :meth:`to_dict` and :meth:`to_json` ignore it, and grids
        derived from this one (:meth:`triangulate`, :meth:`with_positions`) have none.

    Raises
    ------
    GridError
        On a wrong shape, a non-finite coordinate, an index out of range, an unknown role code,
        role data that disagree (an interior node with a loop index, a diagonal with a line
        index, ...), a duplicate edge or a degenerate face.

    Examples
    --------
    >>> square = Grid(xyz=[[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]],
    ...               uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
    ...               edges=[[0, 1], [1, 2], [2, 3], [3, 0]], faces=((0, 1, 2, 3),),
    ...               node_roles=[NODE_CORNER] * 4, node_loops=[0, 0, 0, 0],
    ...               boundary_t=[0.0, 1.0, 2.0, 3.0], edge_roles=[EDGE_BOUNDARY] * 4,
    ...               edge_lines=[0, 0, 0, 0], rod_length=2.0)
    >>> square.edge_lengths()
    array([2., 2., 2., 2.])
    >>> square.triangulate().n_edges                          # one diagonal added
    5
    >>> Grid.from_json(square.to_json()) == square            # a lossless round trip
    True
    """

    xyz: np.ndarray
    uv: np.ndarray
    edges: np.ndarray
    faces: tuple[tuple[int, ...], ...]
    node_roles: np.ndarray
    node_loops: np.ndarray
    boundary_t: np.ndarray
    edge_roles: np.ndarray
    edge_lines: np.ndarray
    rod_length: float
    fixed: np.ndarray | None = field(default=None)
    report: Any = field(default=None, kw_only=True)

    # ---------------------------------------------------------------- construction
    def __post_init__(self) -> None:
        put = object.__setattr__
        xyz = _float_array(self.xyz, "xyz", 3, None)
        n = xyz.shape[0]
        uv = _float_array(self.uv, "uv", 2, None)
        if uv.shape[0] != n:
            raise GridError(f"Grid.xyz and Grid.uv need one row per node, got {n} xyz rows and "
                            f"{uv.shape[0]} uv rows (uv must have shape ({n}, 2) to match xyz)")
        for name, arr in (("xyz", xyz), ("uv", uv)):
            if np.isfinite(arr).all():
                continue
            bad = ~np.all(np.isfinite(arr), axis=1)
            if np.any(bad):
                raise GridError(f"Grid.{name} of node {_first_bad(bad)} is not finite "
                                "(NaN or inf); node coordinates must be finite numbers")

        edges = _int_array(self.edges, "edges", (None, 2), np.int64)
        m = edges.shape[0]
        if m:
            out = (edges < 0) | (edges >= n)
            if np.any(out):
                k = _first_bad(np.any(out, axis=1))
                raise GridError(f"Grid.edges[{k}] = {edges[k].tolist()} refers to a node out of "
                                f"range; valid node indices are 0..{n - 1}")
            loops = edges[:, 0] == edges[:, 1]
            if np.any(loops):
                k = _first_bad(loops)
                raise GridError(f"Grid.edges[{k}] joins node {edges[k, 0]} to itself; an edge "
                                "needs two different nodes")
            key = np.stack([np.minimum(edges[:, 0], edges[:, 1]),
                            np.maximum(edges[:, 0], edges[:, 1])], axis=1)
            order = np.lexsort((key[:, 1], key[:, 0]))
            low, high = key[order, 0], key[order, 1]
            same = (low[1:] == low[:-1]) & (high[1:] == high[:-1])
            if np.any(same):
                j = _first_bad(same)
                a, b = sorted((int(order[j]), int(order[j + 1])))
                raise GridError(f"Grid.edges[{a}] and Grid.edges[{b}] both join nodes "
                                f"{key[order[j]].tolist()}; edges must not be duplicated")

        faces = self._check_faces(self.faces, n)

        node_roles = _int_array(self.node_roles, "node_roles", (n,), np.int8)
        bad = (node_roles < 0) | (node_roles > NODE_CORNER)
        if np.any(bad):
            i = _first_bad(bad)
            raise GridError(f"Grid.node_roles[{i}] = {node_roles[i]} is not a node role; valid: "
                            "0 interior, 1 boundary, 2 corner")
        node_loops = _int_array(self.node_loops, "node_loops", (n,), np.int64)
        boundary_t = _float_array(self.boundary_t, "boundary_t", None, n)
        interior = node_roles == NODE_INTERIOR
        bad = interior & (node_loops != -1)
        if np.any(bad):
            i = _first_bad(bad)
            raise GridError(f"Grid.node_loops[{i}] = {node_loops[i]} for an interior node; "
                            "interior nodes have loop index -1")
        bad = ~interior & (node_loops < 0)
        if np.any(bad):
            i = _first_bad(bad)
            raise GridError(f"Grid.node_loops[{i}] = {node_loops[i]} for a boundary/corner node; "
                            "it must be the loop index (0 outer, 1.. holes)")
        bad = interior & ~np.isnan(boundary_t)
        if np.any(bad):
            i = _first_bad(bad)
            raise GridError(f"Grid.boundary_t[{i}] = {boundary_t[i]} for an interior node; "
                            "interior nodes have boundary_t NaN")
        bad = ~interior & ~np.isfinite(boundary_t)
        if np.any(bad):
            i = _first_bad(bad)
            raise GridError(f"Grid.boundary_t[{i}] is {boundary_t[i]} for a boundary/corner node;"
                            " it must be the finite parameter on its loop curve")

        edge_roles = _int_array(self.edge_roles, "edge_roles", (m,), np.int8)
        bad = (edge_roles < 0) | (edge_roles > EDGE_DIAGONAL)
        if np.any(bad):
            k = _first_bad(bad)
            raise GridError(f"Grid.edge_roles[{k}] = {edge_roles[k]} is not an edge role; valid: "
                            "0 a, 1 b, 2 boundary, 3 diagonal")
        edge_lines = _int_array(self.edge_lines, "edge_lines", (m,), np.int64)
        diagonal = edge_roles == EDGE_DIAGONAL
        bad = diagonal & (edge_lines != -1)
        if np.any(bad):
            k = _first_bad(bad)
            raise GridError(f"Grid.edge_lines[{k}] = {edge_lines[k]} for a diagonal; diagonals "
                            "have line index -1")
        bad = ~diagonal & (edge_lines < 0)
        if np.any(bad):
            k = _first_bad(bad)
            raise GridError(f"Grid.edge_lines[{k}] = {edge_lines[k]} for an "
                            f"{EDGE_ROLE_NAMES[edge_roles[k]]!r} edge; it must be the guide-line "
                            "or loop index (>= 0)")

        rod_length = length(self.rod_length, "Grid.rod_length", GridError)

        if self.fixed is None:
            fixed = node_roles == NODE_CORNER
        else:
            raw = np.asarray(self.fixed)
            if raw.dtype != bool:
                raise GridError(f"Grid.fixed must be a boolean array, got dtype {raw.dtype}")
            if raw.shape != (n,):
                raise GridError(f"Grid.fixed must have shape ({n},), got {raw.shape}")
            fixed = np.array(raw, dtype=bool)

        for name, value in (("xyz", xyz), ("uv", uv), ("edges", edges),
                            ("node_roles", node_roles), ("node_loops", node_loops),
                            ("boundary_t", boundary_t), ("edge_roles", edge_roles),
                            ("edge_lines", edge_lines), ("fixed", fixed)):
            put(self, name, _freeze(value))
        put(self, "faces", faces)
        put(self, "rod_length", rod_length)

    @staticmethod
    def _check_faces(faces: Any, n: int) -> tuple[tuple[int, ...], ...]:
        """Validate and normalise faces to a tuple of tuples of Python ints (vectorised)."""
        if isinstance(faces, (str, bytes)) or not hasattr(faces, "__iter__"):
            raise GridError("Grid.faces must be a sequence (tuple or list) of node-index "
                            "sequences")
        faces = list(faces)
        # tuples (what gridkit makes) are sized at once; anything else is looked at face by face
        plain = all(type(face) is tuple for face in faces)
        sized = list(map(len, faces)) if plain else [
            -1 if isinstance(face, (str, bytes)) or not hasattr(face, "__len__") else len(face)
            for face in faces]
        lengths = np.array(sized, dtype=np.int64).reshape(-1)
        if np.any(lengths < 0):
            f = _first_bad(lengths < 0)
            raise GridError(f"Grid.faces[{f}] is not a sequence of node indices")
        if not faces:
            return ()
        short = lengths < 3
        if np.any(short):
            f = _first_bad(short)
            raise GridError(f"Grid.faces[{f}] has {lengths[f]} nodes; a face needs at least 3")
        try:
            flat = np.array(list(chain.from_iterable(faces)))
        except (TypeError, ValueError):
            flat = np.array([], dtype=object)
        face_id = np.repeat(np.arange(len(faces)), lengths)
        if flat.ndim != 1 or flat.shape[0] != face_id.shape[0] or flat.dtype == bool or not (
                np.issubdtype(flat.dtype, np.integer) or np.issubdtype(flat.dtype, np.floating)):
            for f, face in enumerate(faces):  # find the offending face for the message
                raw = np.asarray(face, dtype=object)
                if raw.ndim != 1 or not all(isinstance(i, (int, np.integer))
                                            and not isinstance(i, (bool, np.bool_)) for i in raw):
                    raise GridError(f"Grid.faces[{f}] must be a flat sequence of integer node "
                                    "indices")
            raise GridError("Grid.faces must hold integer node indices")
        if np.issubdtype(flat.dtype, np.floating):
            bad = ~np.isfinite(flat) | (flat != np.round(np.nan_to_num(flat)))
            if np.any(bad):
                f = int(face_id[_first_bad(bad)])
                raise GridError(f"Grid.faces[{f}] must be a flat sequence of integer node "
                                "indices")
        out_of_range = (flat < 0) | (flat >= n)
        if np.any(out_of_range):
            f = int(face_id[_first_bad(out_of_range)])
            raise GridError(f"Grid.faces[{f}] = {list(faces[f])} refers to a node out of "
                            f"range; valid node indices are 0..{n - 1}")
        flat = flat.astype(np.int64)
        order = np.lexsort((flat, face_id))
        repeat = (face_id[order][1:] == face_id[order][:-1]) & (flat[order][1:] == flat[order][:-1])
        if np.any(repeat):
            f = int(face_id[order][_first_bad(repeat)])
            raise GridError(f"Grid.faces[{f}] = {list(faces[f])} repeats a node; a face is a "
                            "cycle of distinct nodes")
        if plain and set(map(type, chain.from_iterable(faces))) == {int}:
            return tuple(faces)  # tuples of Python ints already: what the cut below makes
        values = flat.tolist()
        if lengths.min() == lengths.max():  # faces of one size (all triangles, say): cut at once
            return tuple(zip(*[iter(values)] * int(lengths[0]), strict=True))
        bounds = np.concatenate([[0], np.cumsum(lengths)]).tolist()
        return tuple(tuple(values[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True))

    # ---------------------------------------------------------------- basic queries
    @property
    def n_nodes(self) -> int:
        """Number of nodes n."""
        return int(self.xyz.shape[0])

    @property
    def n_edges(self) -> int:
        """Number of edges (members) m."""
        return int(self.edges.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces."""
        return len(self.faces)

    def edge_lengths(self) -> np.ndarray:
        """Length of every edge in 3D.

        Returns
        -------
        (m,) float
            ``|xyz[j] - xyz[i]|`` for each edge ``(i, j)`` (m).
        """
        d = self.xyz[self.edges[:, 1]] - self.xyz[self.edges[:, 0]]
        return np.sqrt(np.einsum("ij,ij->i", d, d))

    def with_positions(self, xyz: Any, uv: Any, boundary_t: Any = None) -> Grid:
        """The same grid (topology and roles) with new node positions.

        Parameters
        ----------
        xyz : (n, 3) float
            New node positions (m).
        uv : (n, 2) float
            Their surface parameters.
        boundary_t : (n,) float, optional
            New loop parameters of boundary nodes (NaN for interior); default: unchanged.

        Returns
        -------
        Grid
        """
        xyz = _float_array(xyz, "xyz", 3, self.n_nodes)
        uv = _float_array(uv, "uv", 2, self.n_nodes)
        bt = self.boundary_t if boundary_t is None else boundary_t
        return replace(self, xyz=xyz, uv=uv, boundary_t=bt, report=None)

    def with_report(self, report: Any) -> Grid:
        """The same grid (sharing its read-only arrays, not validated again) with ``report``.

        For the pipeline stages that return a Grid: the stage's report rides on the value it
        describes (:attr:`report`). Equality and the file formats ignore it.
        """
        new = copy.copy(self)
        object.__setattr__(new, "report", report)
        return new

    def __eq__(self, other: object) -> bool:
        """Equal when every field is equal (NaN equal to NaN in ``boundary_t``)."""
        if not isinstance(other, Grid):
            return NotImplemented
        for f in fields(self):
            if f.name == "report":  # not part of the value
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape:
                    return False
                if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays: not hashable

    def __repr__(self) -> str:
        return (f"Grid(n_nodes={self.n_nodes}, n_edges={self.n_edges}, n_faces={self.n_faces}, "
                f"rod_length={self.rod_length!r})")

    # ---------------------------------------------------------------- triangulation
    def triangulate(self, trimmed: Any = None) -> Grid:
        """Split every face into triangles by adding diagonal members (the paper's Fig 29).

        The rule:

        - A triangle is kept as it is.
        - A quadrilateral ``(a, b, c, d)`` gets one diagonal, ``a-c`` or ``b-d``, among those
          whose two triangles both keep the face's orientation in uv (a non-convex or
          degenerate quadrilateral has only one such diagonal): the one whose two triangles
          have the larger smallest angle in 3D (no sliver where another split exists). When
          both are as good (within 1e-9 rad) the shorter in 3D is taken, and when both are
          equally long (within a relative 1e-12) the one through the lowest node index, so the
          choice does not depend on round-off or face order. (On the rhombi of a guide-line
          grid the shorter diagonal is also the better one.) The two triangles keep the face's
          orientation: ``(a, b, c), (a, c, d)`` or ``(b, c, d), (b, d, a)``.
        - A face of more than four nodes (a cell cut by a loop) gets the triangulation that
          maximises its smallest angle in 3D, by dynamic programming over its sub-polygons,
          among those whose triangles keep the face's orientation in uv and whose diagonals lie
          inside the face. Three consecutive nodes of a loop therefore form a triangle only
          where every other split is worse, which removes the slivers of 179 degrees that an
          ear-clipping by the shortest diagonal left along nearly straight loops. A degenerate
          polygon with no admissible triangulation is fanned from its first node.

        With ``trimmed`` (the :class:`gridkit.trim.TrimmedSurface` the grid lies on), a
        diagonal of a face with a node on a loop that would leave the trimmed domain by more
        than ``gridkit.metrics.LOOP_CROSSING_DEPTH`` l (where a loop curves into the face
        past its chord, the face's loop member) is taken only where no other split exists.

        Each diagonal becomes an edge with role :data:`EDGE_DIAGONAL` and line index -1,
        appended after the existing edges in face order; a diagonal that already is an edge is
        not added twice. Nodes, roles and ``fixed`` are unchanged. Each n-gon adds n - 3 edges
        and n - 3 faces, so V - E + F is preserved.

        Returns
        -------
        Grid
            A grid whose faces are all triangles.
        """
        diag: list[tuple[int, int]] = []  # chosen diagonals, in face order

        quads = [f for f, face in enumerate(self.faces) if len(face) == 4]
        if quads:
            q = np.array([self.faces[f] for f in quads], dtype=np.int64)  # (k, 4)
            p = self.xyz.take(q, axis=0)                                 # (k, 4, 3)
            d02 = row_norms(p[:, 0] - p[:, 2])
            d13 = row_norms(p[:, 1] - p[:, 3])
            tie = np.abs(d02 - d13) <= _TIE_RTOL * np.maximum(d02, d13)
            low02 = np.minimum(q[:, 0], q[:, 2]) < np.minimum(q[:, 1], q[:, 3])
            # the diagonal whose two triangles have the larger smallest angle (in 3D); equal
            # within 1e-9 rad: the shorter; equally long: the one through the lowest node
            worst02 = np.minimum(_min_angle(p[:, 0], p[:, 1], p[:, 2]),
                                 _min_angle(p[:, 0], p[:, 2], p[:, 3]))
            worst13 = np.minimum(_min_angle(p[:, 1], p[:, 2], p[:, 3]),
                                 _min_angle(p[:, 1], p[:, 3], p[:, 0]))
            shorter = np.where(tie, low02, d02 < d13)
            use02 = np.where(np.abs(worst02 - worst13) <= _ANGLE_TIE, shorter, worst02 > worst13)
            # A diagonal is admissible only if both of its triangles keep the face's
            # orientation in uv (non-convex or degenerate quads, e.g. a boundary node lying
            # on the segment between two others): take the admissible one when only one is.
            w = self.uv.take(q, axis=0)  # (k, 4, 2)
            quad_area = _signed_area(w)
            ok02 = (_tri_area(w[:, 0], w[:, 1], w[:, 2]) * quad_area > 0) & (
                _tri_area(w[:, 0], w[:, 2], w[:, 3]) * quad_area > 0)
            ok13 = (_tri_area(w[:, 1], w[:, 2], w[:, 3]) * quad_area > 0) & (
                _tri_area(w[:, 1], w[:, 3], w[:, 0]) * quad_area > 0)
        polygons = [f for f, face in enumerate(self.faces) if len(face) > 4]
        rings = [np.asarray(self.faces[f], np.intp) for f in polygons]
        chords = [_chord_pairs(ring.size) for ring in rings]
        chord_leaves: list[np.ndarray] | None = None
        if trimmed is not None:
            # the quadrilaterals' two diagonals and every chord of the polygons in one call
            ends = [np.concatenate([q[:, 0], q[:, 1]]), np.concatenate([q[:, 2], q[:, 3]])] \
                if quads else [np.zeros(0, np.intp)] * 2
            a = np.concatenate([ends[0], *(r[ii] for r, (ii, _) in zip(rings, chords,
                                                                         strict=True))])
            b = np.concatenate([ends[1], *(r[jj] for r, (_, jj) in zip(rings, chords,
                                                                         strict=True))])
            leaves = self._leaves(trimmed, a, b)
            k2 = ends[0].size
            chord_leaves = np.split(leaves[k2:], np.cumsum([ii.size for ii, _ in chords])[:-1]) \
                if rings else []
            if quads:
                leave02, leave13 = np.split(leaves[:k2], 2)
                use02 = np.where(leave02 & ~leave13, False,
                                 np.where(leave13 & ~leave02, True, use02))
        if quads:
            use02 = np.where(ok02 & ~ok13, True, np.where(ok13 & ~ok02, False, use02))
        split = dict(zip(polygons, self._polygon_triangles(rings, chords, chord_leaves),
                         strict=True))
        # triangles per face, in face order (quads handled from the arrays above)
        quad_tris: list[Any] = []
        quad_diag: list[Any] = []
        if quads:
            a, b, c, d = q.T
            first = np.where(use02[:, None], np.stack([a, b, c], 1), np.stack([b, c, d], 1))
            second = np.where(use02[:, None], np.stack([a, c, d], 1), np.stack([b, d, a], 1))
            quad_tris = list(zip(map(tuple, first.tolist()), map(tuple, second.tolist()),
                                 strict=True))
            quad_diag = list(map(tuple, np.where(use02[:, None], np.stack([a, c], 1),
                                                 np.stack([b, d], 1)).tolist()))
        faces_out: list[tuple[int, ...]] = []
        k_quad = 0
        for f, face in enumerate(self.faces):
            if len(face) == 3:
                faces_out.append(face)
            elif len(face) == 4:
                faces_out.extend(quad_tris[k_quad])
                diag.append(quad_diag[k_quad])
                k_quad += 1
            else:
                tris, dg = split[f]
                faces_out.extend(tris)
                diag.extend(dg)

        faces = tuple(faces_out)
        # the diagonals that are not members yet, each once, in face order
        n = max(self.n_nodes, 1)
        ends = np.array(diag, dtype=np.int64).reshape(-1, 2)
        key = np.minimum(ends[:, 0], ends[:, 1]) * n + np.maximum(ends[:, 0], ends[:, 1])
        have = np.minimum(self.edges[:, 0], self.edges[:, 1]) * n + np.maximum(
            self.edges[:, 0], self.edges[:, 1])
        first_of = np.zeros(key.size, bool)
        first_of[np.unique(key, return_index=True)[1]] = True
        new_edges = ends[first_of & ~isin(key, have)]
        k = new_edges.shape[0]
        edges = np.concatenate([self.edges, new_edges])
        edge_roles = np.concatenate([self.edge_roles, np.full(k, EDGE_DIAGONAL, np.int8)])
        edge_lines = np.concatenate([self.edge_lines, np.full(k, -1, np.int64)])
        return replace(self, report=None, edges=edges, faces=faces, edge_roles=edge_roles,
                       edge_lines=edge_lines)

    def _leaves(self, trimmed: Any, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether the chords between nodes ``a (k,)`` and ``b (k,)`` leave the trimmed domain
        (in uv) by more than ``LOOP_CROSSING_DEPTH`` l; only chords with an end on a loop are
        looked at (the others cannot reach a loop past a face's loop members)."""
        from gridkit.metrics import LOOP_CROSSING_DEPTH, leave_depth

        a, b = np.asarray(a, np.intp), np.asarray(b, np.intp)
        out = np.zeros(a.size, bool)
        near = (self.node_roles[a] != NODE_INTERIOR) | (self.node_roles[b] != NODE_INTERIOR)
        if near.any():
            depth = leave_depth(trimmed, self.uv[a[near]], self.uv[b[near]],
                                self.xyz[a[near]], self.xyz[b[near]])
            out[near] = depth > LOOP_CROSSING_DEPTH * self.rod_length
        return out

    def _polygon_triangles(self, rings: list[np.ndarray],
                           chords: list[tuple[np.ndarray, np.ndarray]],
                           leaves: list[np.ndarray] | None = None
                           ) -> list[tuple[list[tuple[int, int, int]], list[tuple[int, int]]]]:
        """The triangulation of each polygonal face (``rings``: its nodes, five or more) that
        maximises its smallest triangle angle in 3D (see :meth:`triangulate` and
        :func:`_best_triangulations`), without chords that leave the trimmed domain where one
        exists (``leaves``: for each face, which of its ``chords`` (:func:`_chord_pairs`)
        do; None: no trimmed surface); a degenerate polygon is fanned. Returns
        ``(triangles, diagonals)`` per face (node indices)."""
        forbidden: list[np.ndarray | None] = [None] * len(rings)
        if leaves is not None and rings:
            for k, (ring, (ii, jj), out) in enumerate(zip(rings, chords, leaves, strict=True)):
                if out.any():
                    n = ring.size
                    mask = np.zeros((n, n), bool)
                    mask[ii[out], jj[out]] = mask[jj[out], ii[out]] = True
                    forbidden[k] = mask
        found = _best_triangulations([self.uv[r] for r in rings], [self.xyz[r] for r in rings],
                                     forbidden)
        again = [k for k, f in enumerate(found) if f is None and forbidden[k] is not None]
        for k, f in zip(again, _best_triangulations([self.uv[rings[k]] for k in again],
                                                    [self.xyz[rings[k]] for k in again]),
                        strict=True):
            found[k] = f
        out_faces = []
        for ring, f in zip(rings, found, strict=True):
            if f is None:
                out_faces.append(self._fan(tuple(ring.tolist())))  # degenerate: no admissible
                continue
            _, tris, chords = f
            out_faces.append(([(int(ring[i]), int(ring[k]), int(ring[j])) for i, k, j in tris],
                              [(int(ring[i]), int(ring[j])) for i, j in chords]))
        return out_faces

    def _fan(self, face: tuple[int, ...]
             ) -> tuple[list[tuple[int, int, int]], list[tuple[int, int]]]:
        """Fan triangulation from the face's first node (degenerate polygons only)."""
        ring = list(face)
        tris = [(ring[0], ring[k], ring[k + 1]) for k in range(1, len(ring) - 1)]
        return tris, [(ring[0], ring[k]) for k in range(2, len(ring) - 1)]

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """The grid as plain Python data in the ``gridkit.grid/1`` layout.

        Returns
        -------
        dict
            Keys ``format``, ``units``, ``rod_length``, ``xyz``, ``uv``, ``edges``, ``faces``,
            ``node_roles`` and ``edge_roles`` (as names: ``"interior" | "boundary" |
            "corner"``, ``"a" | "b" | "boundary" | "diagonal"``), ``node_loops``,
            ``boundary_t`` (NaN as ``None``), ``edge_lines``, ``fixed``. Indices are 0-based.
        """
        bt = [None if math.isnan(t) else t for t in self.boundary_t.tolist()]
        return {
            "format": FORMAT,
            "units": "m",
            "rod_length": self.rod_length,
            "xyz": self.xyz.tolist(),
            "uv": self.uv.tolist(),
            "edges": self.edges.tolist(),
            "faces": [list(face) for face in self.faces],
            "node_roles": [NODE_ROLE_NAMES[r] for r in self.node_roles.tolist()],
            "node_loops": self.node_loops.tolist(),
            "boundary_t": bt,
            "edge_roles": [EDGE_ROLE_NAMES[r] for r in self.edge_roles.tolist()],
            "edge_lines": self.edge_lines.tolist(),
            "fixed": self.fixed.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Grid:
        """Rebuild a grid from :meth:`to_dict` output (or parsed ``gridkit.grid/1`` JSON).

        Raises
        ------
        GridError
            On a wrong or missing format tag, a missing or unknown key, an unknown role name,
            or any inconsistency :class:`Grid` itself rejects.
        """
        if not isinstance(data, dict):
            raise GridError(f"a {FORMAT} grid must be a JSON object / dict, got "
                            f"{type(data).__name__}")
        tag = data.get("format")
        if tag != FORMAT:
            raise GridError(f"grid data has format {tag!r}; expected {FORMAT!r}")
        missing = [k for k in _JSON_KEYS if k not in data]
        if missing:
            raise GridError(f"grid data is missing key(s) {', '.join(missing)}; a {FORMAT} grid "
                            f"has keys {', '.join(_JSON_KEYS)}")
        unknown = sorted(set(data) - set(_JSON_KEYS))
        if unknown:
            raise GridError(f"grid data has unknown key(s) {', '.join(map(str, unknown))}; a "
                            f"{FORMAT} grid has keys {', '.join(_JSON_KEYS)}")
        if data["units"] != "m":
            raise GridError(f"grid data has units {data['units']!r}; only 'm' is supported")

        def roles(key: str, names: tuple[str, ...]) -> np.ndarray:
            value = data[key]
            if not isinstance(value, list):
                raise GridError(f"grid data key {key!r} must be a list of role names")
            lookup = {name: code for code, name in enumerate(names)}
            out = np.empty(len(value), dtype=np.int8)
            for i, name in enumerate(value):
                if not isinstance(name, str) or name not in lookup:
                    raise GridError(f"grid data {key}[{i}] = {name!r} is not a role; valid: "
                                    f"{', '.join(names)}")
                out[i] = lookup[name]
            return out

        def numbers(key: str, allow_null: bool = False) -> Any:
            value = data[key]
            if not isinstance(value, list):
                raise GridError(f"grid data key {key!r} must be a list")
            if allow_null:
                if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                           for v in value):
                    raise GridError(f"grid data key {key!r} must hold numbers or null")
                return [math.nan if v is None else v for v in value]
            return value

        def check_rows(key: str) -> Any:
            value = numbers(key)
            for i, row in enumerate(value):
                if not isinstance(row, list) or not all(
                        isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
                    raise GridError(f"grid data {key}[{i}] must be a list of numbers")
            return value

        fixed = data["fixed"]
        if not isinstance(fixed, list) or not all(isinstance(v, bool) for v in fixed):
            raise GridError("grid data key 'fixed' must be a list of true/false")
        faces = data["faces"]
        if not isinstance(faces, list) or not all(
                isinstance(f, list) and all(isinstance(i, int) and not isinstance(i, bool)
                                            for i in f) for f in faces):
            raise GridError("grid data key 'faces' must be a list of lists of node indices")
        for key in ("node_loops", "edge_lines"):
            if not isinstance(data[key], list) or not all(
                    isinstance(v, int) and not isinstance(v, bool) for v in data[key]):
                raise GridError(f"grid data key {key!r} must be a list of integers")
        edges = check_rows("edges")
        if not all(isinstance(i, int) and not isinstance(i, bool) for r in edges for i in r):
            raise GridError("grid data key 'edges' must hold integer node indices")
        rod = data["rod_length"]
        if not isinstance(rod, (int, float)) or isinstance(rod, bool):
            raise GridError(f"grid data key 'rod_length' must be a number, got {rod!r}")
        return cls(
            xyz=check_rows("xyz"),
            uv=check_rows("uv"),
            edges=edges,
            faces=tuple(tuple(f) for f in faces),
            node_roles=roles("node_roles", NODE_ROLE_NAMES),
            node_loops=data["node_loops"],
            boundary_t=numbers("boundary_t", allow_null=True),
            edge_roles=roles("edge_roles", EDGE_ROLE_NAMES),
            edge_lines=data["edge_lines"],
            rod_length=rod,
            fixed=np.array(fixed, dtype=bool),
        )

    def to_json(self, indent: int | None = None) -> str:
        """The grid as ``gridkit.grid/1`` JSON text: the :meth:`to_dict` layout, floats as
        their shortest round-trip digits (lossless: read back bit for bit).

        Written by ``orjson`` straight from the arrays (about 20x :func:`json.dumps` of
        :meth:`to_dict` at a million nodes). The text is compact (no spaces after ``,`` and
        ``:``), and small or large floats are spelled as orjson spells them (``0.00001`` and
        ``1.5e-7`` where :func:`json.dumps` writes ``1e-05`` and ``1.5e-07``): the same
        numbers to every JSON reader.

        Parameters
        ----------
        indent : {None, 2}, optional
            ``2`` pretty-prints with two-space indents; None (the default) writes one line.

        Raises
        ------
        GridError
            On an ``indent`` other than None or 2.

        Examples
        --------
        >>> square = Grid(xyz=[[0, 0, 0], [1e-5, 0, 0], [1, 1, 0], [0, 1, 0]],
        ...               uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
        ...               edges=[[0, 1], [1, 2], [2, 3], [3, 0]], faces=((0, 1, 2, 3),),
        ...               node_roles=[2, 2, 2, 2], node_loops=[0, 0, 0, 0],
        ...               boundary_t=[0.0, 0.25, 0.5, 0.75], edge_roles=[2, 2, 2, 2],
        ...               edge_lines=[0, 0, 0, 0], rod_length=1.0)
        >>> square.to_json()[:52]
        '{"format":"gridkit.grid/1","units":"m","rod_length":'
        >>> '[0.00001,0.0,0.0]' in square.to_json()
        True
        """
        return b"".join(self._json_pieces(indent)).decode()

    def _json_pieces(self, indent: int | None = None) -> list[bytes]:
        """:meth:`to_json`'s UTF-8 bytes in pieces, as orjson writes them (the ``.json``
        writer stores them one after the other). The compact text's long arrays are written
        in runs of :data:`_JSON_ROWS` rows, joined as orjson joins rows: the same bytes as
        one call, in time that grows with the grid (one call's grows faster past about 20 MB:
        0.68 s for a million rows of three floats against 0.044 s for 100k) and without
        decoding and encoding the whole text again."""
        import orjson

        if indent is None:
            option = orjson.OPT_SERIALIZE_NUMPY
        elif indent == 2 and not isinstance(indent, bool):
            option = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_INDENT_2
        else:
            raise GridError(f"Grid.to_json indent must be None or 2, got {indent!r}")

        def contiguous(values: Any, dtype: Any) -> np.ndarray:
            return np.ascontiguousarray(values, dtype=dtype)

        # boundary_t is NaN (written null) or finite (Grid checks it); the other floats finite
        data = {
            "format": FORMAT,
            "units": "m",
            "rod_length": float(self.rod_length),
            "xyz": contiguous(self.xyz, np.float64),
            "uv": contiguous(self.uv, np.float64),
            "edges": contiguous(self.edges, np.int64),
            "faces": self.faces,
            "node_roles": np.array(NODE_ROLE_NAMES, object)[self.node_roles].tolist(),
            "node_loops": contiguous(self.node_loops, np.int64),
            "boundary_t": contiguous(self.boundary_t, np.float64),
            "edge_roles": np.array(EDGE_ROLE_NAMES, object)[self.edge_roles].tolist(),
            "edge_lines": contiguous(self.edge_lines, np.int64),
            "fixed": contiguous(self.fixed, np.bool_),
        }
        if indent is not None:
            return [orjson.dumps(data, option=option)]
        pieces = [b"{"]
        for k, (key, value) in enumerate(data.items()):
            pieces.append((b"," if k else b"") + orjson.dumps(key) + b":")
            rows = len(value) if isinstance(value, (np.ndarray, list, tuple)) else 0
            if rows <= _JSON_ROWS:
                pieces.append(orjson.dumps(value, option=option))
                continue
            pieces.append(b"[")
            for start in range(0, rows, _JSON_ROWS):
                run = orjson.dumps(value[start:start + _JSON_ROWS], option=option)[1:-1]
                pieces.append((b"," if start else b"") + run)
            pieces.append(b"]")
        pieces.append(b"}")
        return pieces

    @classmethod
    def from_json(cls, text: str | bytes) -> Grid:
        """Read a grid from ``gridkit.grid/1`` JSON text.

        Raises
        ------
        GridError
            If the text is not valid JSON (``NaN``/``Infinity`` literals included) or not a
            valid grid.
        """

        def no_constants(name: str) -> Any:
            raise GridError(f"grid JSON contains {name}; write missing values as null")

        try:
            data = json.loads(text, parse_constant=no_constants)
        except json.JSONDecodeError as exc:
            raise GridError(f"grid JSON is not valid JSON: {exc}") from None
        except (TypeError, UnicodeDecodeError) as exc:
            raise GridError(f"grid JSON must be text: {exc}") from None
        return cls.from_dict(data)


def _best_triangulation(uv: np.ndarray, xyz: np.ndarray, forbidden: np.ndarray | None = None
                        ) -> tuple[float, list[tuple[int, int, int]], list[tuple[int, int]]] | None:
    """The triangulation of one polygon ``uv (n, 2)`` (nodes at ``xyz (n, 3)``):
    :func:`_best_triangulations` of a batch of one."""
    return _best_triangulations([uv], [xyz], [forbidden])[0]


_TRIANGULATION_BATCH = 1 << 21  # polygons of n nodes are solved k at a time, k n^3 <= this


def _best_triangulations(uvs: list[np.ndarray], xyzs: list[np.ndarray],
                         forbidden: list[np.ndarray | None] | None = None
                         ) -> list[tuple[float, list[tuple[int, int, int]],
                                         list[tuple[int, int]]] | None]:
    """For each polygon ``uvs[p] (n, 2)`` (its nodes at ``xyzs[p] (n, 3)``), the
    triangulation that maximises its smallest triangle angle in 3D, without new nodes.

    Dynamic programming over the sub-polygons ``ring[i..j]`` (the classic optimal polygon
    triangulation): ``best[i, j]`` is the largest achievable smallest angle of a
    triangulation of ``ring[i..j]`` closed by the chord ``i-j``; a triangle ``(i, k, j)`` is
    admissible when it keeps the polygon's orientation in uv and its chords lie inside the
    polygon (cross no side of it, contain no other node) and are not ``forbidden[p]`` (an
    ``(n, n)`` bool, or None). Equal qualities keep the lower k.
    A polygon that touches itself at a node (a keyhole: the same point twice) is allowed.
    Polygons of the same node count are solved together, the programme's steps running
    across them as arrays.

    Returns
    -------
    list of (quality, triangles, chords) or None
        Per polygon: the smallest angle (radians), the triangles as ring positions
        ``(i, k, j)`` and the chords (diagonals) as ring positions ``(i, j)``; None when no
        triangulation is admissible (a degenerate polygon).
    """
    out: list[tuple[float, list[tuple[int, int, int]], list[tuple[int, int]]] | None]
    out = [None] * len(uvs)
    if forbidden is None:
        forbidden = [None] * len(uvs)
    by_size: dict[int, list[int]] = {}
    for p, uv in enumerate(uvs):
        by_size.setdefault(int(uv.shape[0]), []).append(p)
    for n, members in by_size.items():
        step = max(1, _TRIANGULATION_BATCH // (n ** 3))
        for start in range(0, len(members), step):
            group = members[start:start + step]
            uv = np.stack([uvs[p] for p in group]).astype(float, copy=False)
            xyz = np.stack([xyzs[p] for p in group]).astype(float, copy=False)
            banned = ([forbidden[p] for p in group]
                      if any(forbidden[p] is not None for p in group) else None)
            for p, found in zip(group, _triangulate_batch(uv, xyz, banned), strict=True):
                out[p] = found
    return out


def _triangulate_batch(uv: np.ndarray, xyz: np.ndarray, forbidden: list[np.ndarray | None] | None
                       ) -> list[tuple[float, list[tuple[int, int, int]],
                                       list[tuple[int, int]]] | None]:
    """:func:`_best_triangulations` of ``b`` polygons of ``n`` nodes each: ``uv (b, n, 2)``,
    ``xyz (b, n, 3)``, ``forbidden`` a list of ``(n, n)`` bool or None."""
    b, n = uv.shape[0], uv.shape[1]
    orient = np.where(_signed_area(uv) >= 0.0, 1.0, -1.0)                       # (b,)
    scale = np.ptp(uv, axis=1).max(axis=1)
    scale = np.where(scale != 0.0, scale, 1.0)
    eps = 1e-14 * scale * scale                                                 # (b,)
    inside = _chords_inside(uv, orient, eps)  # (b, n, n) chord i-j lies in the polygon
    if forbidden is not None:  # chords that must not be used (sides always may)
        side = np.zeros((n, n), bool)
        idx = np.arange(n)
        side[idx, (idx + 1) % n] = side[(idx + 1) % n, idx] = True
        for p, banned in enumerate(forbidden):
            if banned is not None:
                inside[p] &= ~banned | side
    i_, k_, j_ = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n), np.arange(n),
                                                 indexing="ij"))
    turn = (orient[:, None] * 2.0 * _tri_area(uv[:, i_].reshape(-1, 2), uv[:, k_].reshape(-1, 2),
                                              uv[:, j_].reshape(-1, 2)).reshape(b, -1))
    quality = np.where(turn > eps[:, None],
                       _min_angle(xyz[:, i_].reshape(-1, 3), xyz[:, k_].reshape(-1, 3),
                                  xyz[:, j_].reshape(-1, 3)).reshape(b, -1),
                       -np.inf).reshape(b, n, n, n)
    best = np.full((b, n, n), -np.inf)
    choice = np.full((b, n, n), -1, np.intp)
    for i in range(n - 1):
        best[:, i, i + 1] = np.inf
    rows = np.arange(b)
    for span in range(2, n):
        for i in range(n - span):
            j = i + span
            live = rows[inside[:, i, j]]
            if live.size == 0:
                continue
            ks = np.arange(i + 1, j)
            value = np.minimum(np.minimum(best[live, i][:, ks], best[live][:, ks, j]),
                               quality[live, i][:, ks, j])
            pick = np.argmax(value, axis=1)
            best[live, i, j] = value[np.arange(live.size), pick]
            choice[live, i, j] = ks[pick]
    results: list[tuple[float, list[tuple[int, int, int]], list[tuple[int, int]]] | None] = []
    for p in range(b):
        total = float(best[p, 0, n - 1])
        if not math.isfinite(total) or total <= 0:
            results.append(None)
            continue
        tris: list[tuple[int, int, int]] = []
        chords: list[tuple[int, int]] = []
        stack = [(0, n - 1)]
        while stack:
            i, j = stack.pop()
            if j - i < 2:
                continue
            k = int(choice[p, i, j])
            tris.append((i, k, j))
            for a, c in ((i, k), (k, j)):
                if c - a >= 2:
                    chords.append((a, c))
                    stack.append((a, c))
        results.append((total, tris, chords))
    return results


@lru_cache(maxsize=64)
def _chord_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, 2)``: the node pairs ``i < j - 1`` of an ``n``-gon, made once per
    size (read-only; cut polygons come in a few sizes, many of each)."""
    ii, jj = np.triu_indices(n, 2)
    ii.setflags(write=False)
    jj.setflags(write=False)
    return ii, jj


def _tri_area(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed areas of triangles ``(a, b, c)``; ``a, b, c`` are ``(k, 2)``."""
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                  - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def _min_angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Smallest angle (radians) of triangles ``(a, b, c)``; points are ``(k, 3)``."""
    def angle(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        e1, e2 = q - p, r - p
        return np.arctan2(row_norms(np.cross(e1, e2)), np.einsum("ij,ij->i", e1, e2))

    return np.minimum(np.minimum(angle(a, b, c), angle(b, c, a)), angle(c, a, b))


def _chords_inside(uv: np.ndarray, orient: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """``(b, n, n)`` bool: the chord between ring nodes i and j lies inside the polygon
    ``uv[p] (n, 2)`` of the batch ``uv (b, n, 2)`` (orientations ``orient (b,)``, ±1, and
    tolerances ``eps (b,)``); edges of the polygon count as inside. A chord is inside when it
    crosses no edge and leaves node i into the polygon's interior angle."""
    b, n = uv.shape[0], uv.shape[1]
    idx = np.arange(n)
    ok = np.zeros((b, n, n), bool)
    ok[:, idx, (idx + 1) % n] = ok[:, (idx + 1) % n, idx] = True

    def cross(o: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
        return (a[..., 0] - o[..., 0]) * (c[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
            c[..., 0] - o[..., 0])

    ii, jj = _chord_pairs(n)
    keep = ~((ii == 0) & (jj == n - 1))
    ii, jj = ii[keep], jj[keep]
    if ii.size == 0:
        return ok
    tol = eps[:, None, None]
    p, q = uv[:, ii][:, :, None], uv[:, jj][:, :, None]  # (b, m, 1, 2)
    e0, e1 = uv[:, None, idx], uv[:, None, (idx + 1) % n]  # (b, 1, n, 2)
    d1, d2 = cross(p, q, e0), cross(p, q, e1)
    d3, d4 = cross(e0, e1, p), cross(e0, e1, q)
    proper = (d1 * d2 < -tol) & (d3 * d4 < -tol)
    # an edge end on the chord's interior also blocks it
    touch = (((np.abs(d1) <= tol) & _between(p, q, e0))
             | ((np.abs(d2) <= tol) & _between(p, q, e1)))
    shares = (idx[None] == ii[:, None]) | (idx[None] == jj[:, None]) | (
        (idx[None] + 1) % n == ii[:, None]) | ((idx[None] + 1) % n == jj[:, None])
    blocked = np.any((proper | touch) & ~shares, axis=-1)                       # (b, m)
    # leaving node i into the interior: the chord direction lies in the cone at i
    prev, nxt = uv[:, (ii - 1) % n], uv[:, (ii + 1) % n]
    at, to = uv[:, ii], uv[:, jj]
    sign = orient[:, None]
    convex = sign * cross(prev, at, nxt) > 0
    left_next = sign * cross(at, nxt, to) > 0  # target left of at->nxt
    left_prev = sign * cross(prev, at, to) > 0  # target left of prev->at
    in_cone = np.where(convex, left_next & left_prev, left_next | left_prev)
    good = ~blocked & in_cone
    ok[:, ii, jj] = good
    ok[:, jj, ii] = good
    return ok


def _between(p: np.ndarray, q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """x strictly between p and q along the segment p-q (x assumed on its line)."""
    d = q - p
    t = np.einsum("...i,...i->...", x - p, d) / np.maximum(np.einsum("...i,...i->...", d, d),
                                                          1e-300)
    return (t > 1e-12) & (t < 1 - 1e-12)


def _signed_area(ring: np.ndarray) -> np.ndarray:
    """Signed (shoelace) areas of polygons ``ring (k, n, 2)``."""
    x, y = ring[..., 0], ring[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)
