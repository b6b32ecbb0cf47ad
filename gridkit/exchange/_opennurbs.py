"""The binary form of an OpenNURBS Brep (private): what rhino3dm neither exposes nor builds.

rhino3dm (the ``cad`` extra) reads and writes .3dm files, but its Python binding gives a
Brep's trims without their 2D curves and has no way to build a trimmed face. Every rhino3dm
object can, however, be encoded to and decoded from the bytes OpenNURBS archives it as
(``obj.Encode()`` / ``rhino3dm.CommonObject.Decode(data)``: a dict whose ``"data"`` is the
base64 of the object's archive chunks). This module reads and writes those bytes for
``ON_Brep``: :func:`read_brep` gives a Brep's topology with each 2D trim curve, 3D edge curve
and surface as the archive bytes of one object (decoded by rhino3dm into its own classes, so
every curve class OpenNURBS has is handled by OpenNURBS), and :func:`brep_data` writes a Brep
from NURBS curves and surfaces (:class:`Nurbs`), which rhino3dm then decodes into a
``rhino3dm.Brep``.

The layout (OpenNURBS ``opennurbs_archive.cpp``, ``opennurbs_brep_io.cpp``, archive version 6
and later): a chunk is a 4-byte type code and an 8-byte length followed by that many bytes; a
type code with the ``0x8000`` bit ends its chunk with the CRC-32 (zlib's) of the bytes written
directly in it (nested chunks excluded); a type code with the ``0x80000000`` bit is a short
chunk whose 8 bytes are a value, not a length. An object is a class chunk holding its class
UUID chunk, its data chunk and an end chunk. Numbers are little-endian; a chunk version is one
byte ``major << 4 | minor``.

Knot vectors are OpenNURBS's: ``order + count - 2`` knots (no end knots beyond the domain's);
control points are homogeneous (``x w, y w, z w, w``) for rational objects.
"""

from __future__ import annotations

import base64
import struct
import uuid
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gridkit.errors import ExchangeError

__all__ = ["BREP_CLASS", "NURBS_CURVE_CLASS", "NURBS_SURFACE_CLASS", "BrepData", "Edge", "Face",
           "Loop", "Nurbs", "Trim", "Vertex", "brep_data", "nurbs_data", "nurbs_of", "object_data",
           "read_brep"]

_CRC = 0x8000
_SHORT = 0x80000000
_ANONYMOUS = 0x40008000
_CLASS = 0x00027FFA
_CLASS_UUID = 0x0002FFFB
_CLASS_DATA = 0x0002FFFC
_CLASS_END = 0x80027FFF


def _class_id(text: str) -> bytes:
    return uuid.UUID(text).bytes_le


BREP_CLASS = _class_id("60B5DBC5-E660-11d3-BFE4-0010830122F0")
NURBS_CURVE_CLASS = _class_id("4ED7D4DD-E947-11d3-BFE5-0010830122F0")
NURBS_SURFACE_CLASS = _class_id("4ED7D4DE-E947-11d3-BFE5-0010830122F0")

#: loop types (ON_BrepLoop::TYPE) and trim types (ON_BrepTrim::TYPE) used here
LOOP_OUTER, LOOP_INNER = 1, 2
TRIM_BOUNDARY, TRIM_SINGULAR = 1, 4


# ============================================================================================
# values
# ============================================================================================
@dataclass(frozen=True)
class Nurbs:
    """A NURBS curve or surface in OpenNURBS's form.

    Attributes
    ----------
    dim : int
        Dimension of the points (2 for trims, 3 for edges and surfaces).
    order : tuple of int
        ``(order,)`` for a curve, ``(order_u, order_v)`` for a surface (order = degree + 1).
    knots : tuple of (order + count - 2,) float arrays
        One knot vector per direction, OpenNURBS's convention.
    cvs : (count, dim + rational) or (count_u, count_v, dim + rational) float
        Control points, homogeneous when ``rational``.
    rational : bool
    """

    dim: int
    order: tuple[int, ...]
    knots: tuple[np.ndarray, ...]
    cvs: np.ndarray
    rational: bool = False


@dataclass(frozen=True)
class Vertex:
    point: tuple[float, float, float]
    edges: tuple[int, ...]
    tolerance: float = 0.0


@dataclass(frozen=True)
class Edge:
    curve: int                      # index into the 3D curves
    proxy_domain: tuple[float, float]
    vertices: tuple[int, int]
    trims: tuple[int, ...]
    tolerance: float = 0.0
    reversed: bool = False
    domain: tuple[float, float] | None = None  # default: proxy_domain


@dataclass(frozen=True)
class Trim:
    curve: int                      # index into the 2D curves (-1: none)
    proxy_domain: tuple[float, float]
    edge: int                       # -1 for a singular trim
    vertices: tuple[int, int]
    reversed_3d: bool               # the trim runs against its edge
    kind: int                       # ON_BrepTrim::TYPE (1 boundary, 2 mated, 3 seam, 4 singular)
    iso: int                        # ON_Surface::ISO (0 not iso)
    loop: int
    tolerance: tuple[float, float] = (0.0, 0.0)
    domain: tuple[float, float] | None = None  # default: proxy_domain
    proxy_reversed: bool = False    # the trim runs against its 2D curve
    reserved: bytes = bytes(31)     # OpenNURBS's bytes after the proxy flag, kept as read
    legacy_tolerance: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Loop:
    trims: tuple[int, ...]
    kind: int                       # ON_BrepLoop::TYPE (1 outer, 2 inner, 3 slit, ...)
    face: int


@dataclass(frozen=True)
class Face:
    loops: tuple[int, ...]
    surface: int
    reversed: bool = False
    material_channel: int = 0


@dataclass(frozen=True)
class BrepData:
    """A Brep's parts. The curves and surfaces are :class:`Nurbs` values (to write) or the
    archive bytes of one object each (read; ``None`` for an empty slot)."""

    curves_2d: tuple[Any, ...]
    curves_3d: tuple[Any, ...]
    surfaces: tuple[Any, ...]
    vertices: tuple[Vertex, ...]
    edges: tuple[Edge, ...]
    trims: tuple[Trim, ...]
    loops: tuple[Loop, ...]
    faces: tuple[Face, ...]
    #: what follows the faces (bounding box, meshes, solid flag, region topology) as read:
    #: ``("raw", bytes)`` and ``("chunk", bytes)`` pieces; None writes OpenNURBS's defaults
    tail: tuple[tuple[str, bytes], ...] | None = None


# ============================================================================================
# writing
# ============================================================================================
class _Writer:
    """Bytes with OpenNURBS chunks: each open chunk collects its bytes and the bytes its CRC
    covers (those written directly in it)."""

    def __init__(self) -> None:
        self._stack: list[tuple[int, bytearray, bytearray]] = [(0, bytearray(), bytearray())]

    def raw(self, data: bytes) -> None:
        _, body, covered = self._stack[-1]
        body += data
        covered += data

    def int(self, *values: int) -> None:
        self.raw(struct.pack(f"<{len(values)}i", *values))

    def double(self, *values: float) -> None:
        self.raw(struct.pack(f"<{len(values)}d", *values))

    def doubles(self, values: np.ndarray) -> None:
        self.raw(np.ascontiguousarray(values, "<f8").tobytes())

    def byte(self, value: int) -> None:
        self.raw(bytes([value]))

    def version(self, major: int, minor: int) -> None:
        self.byte(major << 4 | minor)

    def begin(self, tcode: int) -> None:
        self._stack.append((tcode, bytearray(), bytearray()))

    def end(self) -> None:
        tcode, body, covered = self._stack.pop()
        if tcode & _CRC:
            body += struct.pack("<I", zlib.crc32(bytes(covered)))
        _, parent, _ = self._stack[-1]  # a nested chunk is outside its parent's CRC
        parent += struct.pack("<Iq", tcode, len(body)) + body

    def short(self, tcode: int, value: int) -> None:
        _, parent, _ = self._stack[-1]
        parent += struct.pack("<Iq", tcode, value)

    def embed(self, chunk: bytes) -> None:
        """Whole chunks read from another archive (outside this chunk's CRC)."""
        _, parent, _ = self._stack[-1]
        parent += chunk

    def getvalue(self) -> bytes:
        assert len(self._stack) == 1, "unclosed chunk"
        return bytes(self._stack[0][1])


def _empty_box(w: _Writer) -> None:
    """OpenNURBS's unset bounding box (min (1, 0, 0), max (-1, 0, 0))."""
    w.double(1.0, 0.0, 0.0, -1.0, 0.0, 0.0)


def _write_object(w: _Writer, class_id: bytes, write_data: Any) -> None:
    w.begin(_CLASS)
    w.begin(_CLASS_UUID)
    w.raw(class_id)
    w.end()
    w.begin(_CLASS_DATA)
    write_data(w)
    w.end()
    w.short(_CLASS_END, 0)
    w.end()


def _write_nurbs(w: _Writer, value: Nurbs) -> None:
    cv_size = value.dim + int(value.rational)
    if len(value.order) == 1:  # ON_NurbsCurve, chunk version 1.1
        w.version(1, 1)
        count = value.cvs.shape[0]
        w.int(value.dim, int(value.rational), value.order[0], count, 0, 0)
        _empty_box(w)
        w.int(len(value.knots[0]))
        w.doubles(value.knots[0])
        w.int(count)
        w.doubles(value.cvs.reshape(count, cv_size))
        w.byte(0)  # SubD-friendly tag
    else:  # ON_NurbsSurface, chunk version 1.0
        w.version(1, 0)
        nu, nv = value.cvs.shape[:2]
        w.int(value.dim, int(value.rational), value.order[0], value.order[1], nu, nv, 0, 0)
        _empty_box(w)
        for knots in value.knots:
            w.int(len(knots))
            w.doubles(knots)
        w.int(nu * nv)
        w.doubles(value.cvs.reshape(nu * nv, cv_size))


def _write_array(w: _Writer, items: Sequence[Any]) -> None:
    """ON_CurveArray / ON_SurfaceArray: a chunk of (present flag, object) per slot."""
    w.begin(_ANONYMOUS)
    w.version(1, 0)
    w.int(len(items))
    for item in items:
        w.int(0 if item is None else 1)
        if item is None:
            continue
        if isinstance(item, (bytes, bytearray)):
            w.embed(item)
        else:
            cls = NURBS_CURVE_CLASS if len(item.order) == 1 else NURBS_SURFACE_CLASS
            _write_object(w, cls, lambda w, item=item: _write_nurbs(w, item))
    w.end()


def _write_list(w: _Writer, items: Sequence[Any], write_item: Any, minor: int = 0,
                after: Any = None) -> None:
    """ON_BrepVertexArray and the like: a chunk of a count and the items."""
    w.begin(_ANONYMOUS)
    w.version(1, minor)
    w.int(len(items))
    for index, item in enumerate(items):
        write_item(w, index, item)
    if after is not None:
        after(w)
    w.end()


def _write_vertex(w: _Writer, index: int, v: Vertex) -> None:
    w.int(index)
    w.double(*v.point)
    w.int(len(v.edges), *v.edges)
    w.double(v.tolerance)


def _write_edge(w: _Writer, index: int, e: Edge) -> None:
    w.int(index, e.curve, int(e.reversed))
    w.double(*e.proxy_domain)
    w.int(*e.vertices)
    w.int(len(e.trims), *e.trims)
    w.double(e.tolerance)
    w.double(*(e.domain or e.proxy_domain))


def _write_trim(w: _Writer, index: int, t: Trim) -> None:
    w.int(index, t.curve)
    w.double(*t.proxy_domain)
    w.int(t.edge, *t.vertices, int(t.reversed_3d), t.kind, t.iso, t.loop)
    w.double(*t.tolerance)
    w.double(*(t.domain or t.proxy_domain))
    w.raw(bytes([int(t.proxy_reversed)]) + t.reserved)
    w.double(*t.legacy_tolerance)


def _write_loop(w: _Writer, index: int, loop: Loop) -> None:
    w.int(index, len(loop.trims), *loop.trims, loop.kind, loop.face)


def _write_brep_body(w: _Writer, brep: BrepData) -> None:
    w.version(3, 3)
    _write_array(w, brep.curves_2d)
    _write_array(w, brep.curves_3d)
    _write_array(w, brep.surfaces)
    for items, write_item in ((brep.vertices, _write_vertex), (brep.edges, _write_edge),
                              (brep.trims, _write_trim), (brep.loops, _write_loop)):
        _write_list(w, items, write_item)
    # faces: chunk version 1.1, the items then one (nil) uuid per face
    _write_list(w, brep.faces, lambda w, i, f: w.int(i, len(f.loops), *f.loops, f.surface,
                                                      int(f.reversed), f.material_channel),
                minor=1, after=lambda w: w.raw(bytes(16 * len(brep.faces))))
    if brep.tail is not None:
        for kind, piece in brep.tail:
            (w.raw if kind == "raw" else w.embed)(piece)
        return
    _empty_box(w)  # the Brep's bounding box, computed by the reader
    for _ in range(2):  # render meshes, analysis meshes: none
        w.begin(_ANONYMOUS)
        w.raw(bytes(len(brep.faces)))
        w.end()
    w.int(0)  # m_is_solid: unknown
    w.begin(_ANONYMOUS)  # region topology (chunk version 3.3): none
    w.int(1, 1)
    w.byte(0)
    w.end()


def brep_data(brep: BrepData, like: Mapping[str, Any]) -> dict[str, Any]:
    """The dict ``rhino3dm.CommonObject.Decode`` takes for ``brep``.

    ``like`` is the ``Encode()`` dict of any rhino3dm object of this session: its versions
    (``version``, ``archive3dm``, ``opennurbs``) are copied.
    """
    w = _Writer()
    _write_object(w, BREP_CLASS, lambda w: _write_brep_body(w, brep))
    return object_data(w.getvalue(), like)


def nurbs_data(value: Nurbs, like: Mapping[str, Any]) -> dict[str, Any]:
    """The ``Decode`` dict of a NURBS curve or surface (see :func:`brep_data`)."""
    w = _Writer()
    cls = NURBS_CURVE_CLASS if len(value.order) == 1 else NURBS_SURFACE_CLASS
    _write_object(w, cls, lambda w: _write_nurbs(w, value))
    return object_data(w.getvalue(), like)


def object_data(chunk: bytes, like: Mapping[str, Any]) -> dict[str, Any]:
    """The ``Decode`` dict of one object's archive bytes (a class chunk)."""
    return {"version": like["version"], "archive3dm": like["archive3dm"],
            "opennurbs": like["opennurbs"], "data": base64.b64encode(chunk).decode("ascii")}


# ============================================================================================
# reading
# ============================================================================================
class _Reader:
    def __init__(self, data: bytes, start: int = 0, end: int | None = None) -> None:
        self.data = data
        self.pos = start
        self.stop = len(data) if end is None else end

    def _take(self, size: int) -> int:
        at = self.pos
        if at + size > self.stop:
            raise ExchangeError("the Brep's archive bytes end early")
        self.pos += size
        return at

    def int(self, count: int = 1) -> tuple[int, ...]:
        return struct.unpack_from(f"<{count}i", self.data, self._take(4 * count))

    def one(self) -> int:
        return self.int()[0]

    def double(self, count: int = 1) -> tuple[float, ...]:
        return struct.unpack_from(f"<{count}d", self.data, self._take(8 * count))

    def byte(self) -> int:
        return self.data[self._take(1)]

    def raw(self, size: int) -> bytes:
        at = self._take(size)
        return self.data[at:at + size]

    def chunk(self) -> tuple[int, int, int]:
        """(type code, start of the content, end of the content) of the next chunk."""
        tcode, length = struct.unpack_from("<Iq", self.data, self._take(12))
        if tcode & _SHORT:
            return tcode, self.pos, self.pos
        start = self.pos
        if length < 0 or start + length > self.stop:
            raise ExchangeError("a chunk of the Brep's archive is longer than its data")
        self.pos = start + length
        return tcode, start, start + length

    def enter(self, expected: int) -> _Reader:
        at = self.pos
        tcode, start, end = self.chunk()
        if tcode != expected:
            raise ExchangeError(f"unexpected chunk {tcode:#010x} at byte {at} of the Brep "
                                f"(expected {expected:#010x})")
        return _Reader(self.data, start, end - (4 if tcode & _CRC else 0))


def _read_object(r: _Reader) -> tuple[bytes, bytes]:
    """(class UUID, whole object chunk bytes) of the next object."""
    at = r.pos
    inner = r.enter(_CLASS)
    class_id = inner.enter(_CLASS_UUID).raw(16)
    return class_id, r.data[at:r.pos]


def _object_body(chunk: bytes) -> _Reader:
    """A reader on the data chunk of an object's bytes."""
    inner = _Reader(chunk).enter(_CLASS)
    inner.enter(_CLASS_UUID)
    return inner.enter(_CLASS_DATA)


def _read_array(r: _Reader) -> tuple[bytes | None, ...]:
    body = r.enter(_ANONYMOUS)
    body.byte()  # chunk version 1.0
    items: list[bytes | None] = []
    for _ in range(body.one()):
        if body.one():
            items.append(_read_object(body)[1])
        else:
            items.append(None)
    return tuple(items)


def _read_list(r: _Reader, read_item: Any) -> tuple[Any, ...]:
    body = r.enter(_ANONYMOUS)
    body.byte()
    return tuple(read_item(body) for _ in range(body.one()))


def _ints(r: _Reader) -> tuple[int, ...]:
    return r.int(r.one())


def _read_vertex(r: _Reader) -> Vertex:
    r.one()
    point = r.double(3)
    edges = _ints(r)
    return Vertex((point[0], point[1], point[2]), edges, r.double()[0])


def _read_edge(r: _Reader) -> Edge:
    _, curve, rev = r.int(3)
    proxy = r.double(2)
    vertices = r.int(2)
    trims = _ints(r)
    tolerance = r.double()[0]
    domain = r.double(2)
    return Edge(curve, (proxy[0], proxy[1]), (vertices[0], vertices[1]), trims, tolerance,
                bool(rev), (domain[0], domain[1]))


def _read_trim(r: _Reader) -> Trim:
    _, curve = r.int(2)
    proxy = r.double(2)
    edge, v0, v1, rev3d, kind, iso, loop = r.int(7)
    tolerance = r.double(2)
    domain = r.double(2)
    flags = r.raw(32)
    legacy = r.double(2)
    return Trim(curve, (proxy[0], proxy[1]), edge, (v0, v1), bool(rev3d), kind, iso, loop,
                (tolerance[0], tolerance[1]), (domain[0], domain[1]), flags[0] == 1,
                flags[1:], (legacy[0], legacy[1]))


def _read_loop(r: _Reader) -> Loop:
    r.one()
    trims = _ints(r)
    kind, face = r.int(2)
    return Loop(trims, kind, face)


def _read_face(r: _Reader) -> Face:
    r.one()
    loops = _ints(r)
    surface, rev, channel = r.int(3)
    return Face(loops, surface, bool(rev), channel)


def read_brep(encoded: Mapping[str, Any]) -> BrepData:
    """The parts of a Brep from its ``rhino3dm`` ``Encode()`` dict (see the module notes).

    Raises
    ------
    ExchangeError
        The bytes are not a Brep of chunk version 3 (OpenNURBS 3 and later) or are cut short.
    """
    try:
        data = base64.b64decode(encoded["data"])
    except (KeyError, TypeError, ValueError) as err:
        raise ExchangeError(f"the Brep's archive data cannot be decoded ({err})") from err
    try:
        class_id, _ = _read_object(_Reader(data))
        if class_id != BREP_CLASS:
            raise ExchangeError("the object is not an ON_Brep")
        body = _object_body(data)
        version = body.byte()
        major, minor = version >> 4, version & 15
        if major != 3:
            raise ExchangeError(f"Brep chunk version {major} is not supported (only 3)")
        curves_2d = _read_array(body)
        curves_3d = _read_array(body)
        surfaces = _read_array(body)
        vertices = _read_list(body, _read_vertex)
        edges = _read_list(body, _read_edge)
        trims = _read_list(body, _read_trim)
        loops = _read_list(body, _read_loop)
        faces = _read_list(body, _read_face)
        tail = _read_tail(body) if minor == 3 else None
    except struct.error as err:
        raise ExchangeError(f"the Brep's archive bytes are cut short ({err})") from err
    return BrepData(curves_2d, curves_3d, surfaces, vertices, edges, trims, loops, faces, tail)


def _read_tail(r: _Reader) -> tuple[tuple[str, bytes], ...]:
    """Chunk version 3.3 after the faces: box, two mesh chunks, solid flag, one chunk."""
    pieces = [("raw", r.raw(48))]
    for kind in ("chunk", "chunk", "raw", "chunk"):
        at = r.pos
        if kind == "raw":
            r.raw(4)
        else:
            r.chunk()
        pieces.append((kind, r.data[at:r.pos]))
    return tuple(pieces)


def nurbs_of(chunk: bytes) -> Nurbs | None:
    """The :class:`Nurbs` of an object's bytes if it is an ON_NurbsCurve or ON_NurbsSurface,
    else None."""
    class_id, _ = _read_object(_Reader(chunk))
    if class_id not in (NURBS_CURVE_CLASS, NURBS_SURFACE_CLASS):
        return None
    r = _object_body(chunk)
    r.byte()
    if class_id == NURBS_CURVE_CLASS:
        dim, rat, order, count = r.int(6)[:4]
        r.double(6)
        knots = np.array(r.double(r.one()))
        cvs = np.array(r.double(r.one() * (dim + bool(rat)))).reshape(count, dim + bool(rat))
        return Nurbs(dim, (order,), (knots,), cvs, bool(rat))
    dim, rat, order_u, order_v, nu, nv = r.int(8)[:6]
    r.double(6)
    knots_u = np.array(r.double(r.one()))
    knots_v = np.array(r.double(r.one()))
    size = dim + bool(rat)
    cvs = np.array(r.double(r.one() * size)).reshape(nu, nv, size)
    return Nurbs(dim, (order_u, order_v), (knots_u, knots_v), cvs, bool(rat))
