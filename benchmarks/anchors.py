"""gridkit against the tools people would use instead, side by side in one run.

Needs the ``bench`` extra (``pip install "gridkit-shells[bench]"``: libigl, compas_dr); an
anchor that is not installed is reported as such and its rows are skipped.

1. **Flattening** of the same 100 x 100 lattices (two triangles per cell for libigl) by
   gridkit's equal-area method (the paper's) and its LSCM, and by libigl's LSCM
   (``igl.lscm``, two pinned nodes) and ARAP (``igl.arap_precomputation`` / ``arap_solve``,
   started from libigl's LSCM, as libigl's own tutorial does). Every result is measured by
   the same code (:meth:`gridkit.flattening.Flattening.distortion`: area error = sum of
   |A_flat - A_3d| / sum A_3d over the cells, length error likewise over lattice edges); the
   conformal maps, whose scale is free, are scaled to the 3D lattice's total area as gridkit
   scales its own. Target: gridkit's flattening no slower than libigl's LSCM at 100 x 100,
   with a lower area error.
2. **Relaxation** of the same lattice of springs: N rows of N nodes of an equilateral
   triangular lattice on a plane, 1 m apart, border nodes fixed, interior nodes moved off the
   lattice by up to 0.15 m, every member's rest length 1 m (the exact equilibrium is the
   lattice itself: every member at its target length). gridkit's fair
   relaxation with only its length term (``fairness_weight = diagonal_fairness_weight =
   anchor_weight = 0``; the barriers stay inactive) minimises ``sum ((L - l) / l)^2``, whose
   stationary point is the equilibrium of linear springs of stiffness EA / l; COMPAS's
   dynamic relaxation (``compas_dr.dr_numpy``, EA = 1 kN, ``linit = l``) is run to the
   residual gridkit reached (its ``tol1`` set to gridkit's residual norm, its displacement
   tolerance off). Both residuals are computed by the same function from the final positions
   (the out-of-balance force of the free nodes, in units of EA). Target: gridkit at least 10x
   faster to the same residual. Both tools are timed warm: before the timed runs each relaxes
   a 6 x 6 lattice once, so neither pays its one-time costs in a timed run (gridkit's
   relaxation imports scipy.sparse and scipy.spatial on its first call: 0.8-2 s in a fresh
   process, more than the whole 30 x 30 relaxation). Also reported, without target: a 30 x 30
   lattice prestressed (rest length 0.9 m, the equilibrium a net in tension), where every
   member keeps a residual at the solution and a Gauss-Newton method such as gridkit's
   converges only linearly (it leaves out the geometric stiffness of members in tension),
   while dynamic relaxation does not care.

Run: ``.venv/bin/python benchmarks/anchors.py``
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from flatten import _best, oblique_cylinder, saddle, sphere_patch  # noqa: E402

from gridkit.flattening import Flattening, flatten  # noqa: E402
from gridkit.flattening.lscm import _normalise_similarity  # noqa: E402

RESOLUTION = (100, 100)
LSCM_SPEED_TARGET = 1.0  # gridkit's time / libigl LSCM's at most this
RELAX_SPEED_TARGET = 10.0  # compas_dr's time / gridkit's at least this
LATTICES = (30, 60, 100)
PRESTRESSED = 30  # the prestressed lattice (rest 0.9 m), reported without target


def _available(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def _triangles(n1: int, m1: int) -> np.ndarray:
    index = np.arange(n1 * m1).reshape(n1, m1)
    c00, c10 = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c11, c01 = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    return np.concatenate([np.column_stack([c00, c10, c11]),
                           np.column_stack([c00, c11, c01])]).astype(np.int64)


def _as_flattening(reference: Flattening, flat: np.ndarray) -> Flattening:
    """The same lattice with another flat image (for measuring it by the same code)."""
    return Flattening(reference.surface, None, reference.u, reference.v, reference.xyz, flat,
                      reference.method)


def libigl_lscm(xyz: np.ndarray) -> np.ndarray:
    import igl

    n1, m1 = xyz.shape[:2]
    vertices = np.ascontiguousarray(xyz.reshape(-1, 3))
    faces = _triangles(n1, m1)
    j0 = (m1 - 1) // 2
    pins = np.array([j0, (n1 - 1) * m1 + j0], np.int64)
    span = float(np.linalg.norm(vertices[pins[1]] - vertices[pins[0]]))
    values = np.array([[0.0, 0.0], [span, 0.0]])
    uv, _ = igl.lscm(vertices, faces, pins, values)
    return _normalise_similarity(uv.reshape(n1, m1, 2), xyz)


def libigl_arap(xyz: np.ndarray, start: np.ndarray) -> np.ndarray:
    import igl

    n1, m1 = xyz.shape[:2]
    vertices = np.ascontiguousarray(xyz.reshape(-1, 3))
    faces = _triangles(n1, m1)
    data = igl.ARAPData()
    data.max_iter = 10
    start = np.ascontiguousarray(start.reshape(-1, 2))
    pin = np.array([((n1 - 1) // 2) * m1 + (m1 - 1) // 2], np.int32)   # the centre node
    igl.arap_precomputation(vertices, faces, 2, pin, data)
    uv = igl.arap_solve(np.ascontiguousarray(start[pin]), data, start)
    return uv.reshape(n1, m1, 2)


def flattening_rows(echo: bool = True) -> list[tuple[str, str, float, str, bool | None]]:
    """Per surface: times and errors; returns summary rows (figure, value text, ratio,
    target text, met; met is None for a row reported without target)."""
    rows = []
    if not _available("igl"):
        print("libigl is not installed (pip install 'gridkit-shells[bench]'): flattening "
              "anchors skipped")
        return rows
    surfaces = [("oblique cylinder", oblique_cylinder()), ("sphere patch 60 deg", sphere_patch()),
                ("saddle", saddle())]
    try:
        from gridkit.cases import builtin_surface
        surfaces.append(("British Museum", builtin_surface("british_museum")))
    except Exception as exc:  # pragma: no cover - the case module is part of gridkit
        print(f"(British Museum skipped: {exc})")
    if echo:
        print(f"flattening a {RESOLUTION[0]} x {RESOLUTION[1]} lattice (best of 3 each)")
        print(f"  {'surface':<22}{'method':<22}{'ms':>8}{'area err':>10}{'length err':>11}"
              f"{'folds':>6}")
    for name, surface in surfaces:
        t_ea, ea = _best(lambda s=surface: flatten(s, RESOLUTION, "equal_area"))
        t_gl, gl = _best(lambda s=surface: flatten(s, RESOLUTION, "lscm"))
        xyz = ea.xyz
        t_il, il_flat = _best(lambda x=xyz: libigl_lscm(x))
        t_ia, ia_flat = _best(lambda x=xyz, f=il_flat: libigl_arap(x, f))
        results = [("gridkit equal_area", t_ea, ea), ("gridkit lscm", t_gl, gl),
                   ("libigl lscm", t_il, _as_flattening(ea, il_flat)),
                   ("libigl arap (+lscm)", t_ia + t_il, _as_flattening(ea, ia_flat))]
        for label, sec, f in results:
            d = f.distortion()
            if echo:
                print(f"  {name:<22}{label:<22}{sec * 1e3:8.1f}{d['area_error']:10.2e}"
                      f"{d['length_error']:11.2e}{d['foldovers']:6d}")
        ea_d, il_d, ia_d = (results[k][2].distortion() for k in (0, 2, 3))
        ratio = t_ea / t_il
        ok = ratio <= LSCM_SPEED_TARGET and ea_d["area_error"] < il_d["area_error"]
        rows.append((f"flatten 100x100 {name}: equal_area vs libigl LSCM",
                     f"{t_ea * 1e3:.0f} vs {t_il * 1e3:.0f} ms, area err "
                     f"{ea_d['area_error']:.1e} vs {il_d['area_error']:.1e}, length err "
                     f"{ea_d['length_error']:.1e} vs {il_d['length_error']:.1e}", ratio,
                     "time <= 1x, lower area error", ok))
        rows.append((f"flatten 100x100 {name}: equal_area vs libigl ARAP (+LSCM)",
                     f"{t_ea * 1e3:.0f} vs {(t_ia + t_il) * 1e3:.0f} ms, area err "
                     f"{ea_d['area_error']:.1e} vs {ia_d['area_error']:.1e}, length err "
                     f"{ea_d['length_error']:.1e} vs {ia_d['length_error']:.1e}",
                     t_ea / (t_ia + t_il), "(reported, no target)", None))
    return rows


# ------------------------------------------------------------------------------ relaxation
def spring_lattice(count: int, jitter: float = 0.15, seed: int = 0, rest: float = 1.0):
    """The benchmark's lattice as a gridkit Grid on a plane, with its TrimmedSurface and the
    mask of its fixed border nodes: ``count`` rows of ``count`` nodes of an equilateral
    triangular lattice 1 m apart, rest length ``rest`` (m), interior nodes moved by up to
    ``jitter``."""
    from gridkit.grid import EDGE_A, EDGE_B, EDGE_DIAGONAL, Grid
    from gridkit.nurbs import NurbsSurface
    from gridkit.trim import TrimmedSurface

    i, j = np.meshgrid(np.arange(count), np.arange(count), indexing="ij")
    x = i + 0.5 * (j % 2)
    y = j * math.sqrt(3.0) / 2.0
    width, height = float(count - 0.5), float((count - 1) * math.sqrt(3.0) / 2.0)
    plane = NurbsSurface(1, 1, [0, 0, width, width], [0, 0, height, height],
                         [[[0, 0, 0], [0, height, 0]], [[width, 0, 0], [width, height, 0]]])
    uv = np.column_stack([x.ravel(), y.ravel()]).astype(float)
    border = ((i == 0) | (j == 0) | (i == count - 1) | (j == count - 1)).ravel()
    rng = np.random.default_rng(seed)
    uv[~border] += rng.uniform(-jitter, jitter, (int((~border).sum()), 2))
    idx = np.arange(count * count).reshape(count, count)
    edges, roles, lines, faces = [], [], [], []
    for jj in range(count):
        for ii in range(count):
            if ii + 1 < count:                                  # along the row
                edges.append((idx[ii, jj], idx[ii + 1, jj]))
                roles.append(EDGE_A)
                lines.append(jj)
            if jj + 1 < count:                                  # to the row above
                shift = jj % 2                                  # odd rows sit half a step right
                up_left, up_right = ii - 1 + shift, ii + shift
                for kk, role in ((up_left, EDGE_B), (up_right, EDGE_DIAGONAL)):
                    if 0 <= kk < count:
                        edges.append((idx[ii, jj], idx[kk, jj + 1]))
                        roles.append(role)
                        lines.append(0 if role == EDGE_B else -1)
                if 0 <= up_right < count and ii + 1 < count:
                    faces.append((idx[ii, jj], idx[ii + 1, jj], idx[up_right, jj + 1]))
                if 0 <= up_left < count and 0 <= up_right < count:
                    faces.append((idx[ii, jj], idx[up_right, jj + 1], idx[up_left, jj + 1]))
    xyz = np.column_stack([uv, np.zeros(len(uv))])
    n = count * count
    grid = Grid(xyz=xyz, uv=uv, edges=np.array(edges), faces=tuple(
        tuple(int(v) for v in f) for f in faces), node_roles=np.zeros(n, np.int8),
        node_loops=np.full(n, -1), boundary_t=np.full(n, np.nan),
        edge_roles=np.array(roles, np.int8), edge_lines=np.array(lines), rod_length=rest,
        fixed=border)
    return grid, TrimmedSurface(plane), border


def spring_residual(xyz: np.ndarray, edges: np.ndarray, rest: float, free: np.ndarray
                    ) -> tuple[float, float]:
    """(2-norm, max norm) of the free nodes' out-of-balance forces of springs
    ``EA (L - l) / l`` with EA = 1."""
    d = xyz[edges[:, 1]] - xyz[edges[:, 0]]
    length = np.linalg.norm(d, axis=1)
    force = ((length - rest) / rest / length)[:, None] * d
    total = np.zeros_like(xyz)
    np.add.at(total, edges[:, 0], force)
    np.add.at(total, edges[:, 1], -force)
    per_node = np.linalg.norm(total[free], axis=1)
    return float(np.sqrt(np.sum(per_node ** 2))), float(per_node.max())


def run_compas_dr(grid, border: np.ndarray, tol: float) -> tuple[float, np.ndarray, int]:
    from compas_dr.numdata import InputData
    from compas_dr.solvers import dr_numpy

    edges = np.asarray(grid.edges)
    m = len(edges)
    fixed = np.flatnonzero(border).tolist()
    steps = []
    indata = InputData(np.asarray(grid.xyz).tolist(), edges.tolist(), fixed,
                       [[0.0, 0.0, 0.0]] * grid.n_nodes, [0.0] * m, [0.0] * m, [0.0] * m,
                       [float(grid.rod_length)] * m, [1.0 / 3.14159] * m, [1.0] * m)
    start = time.perf_counter()
    with np.errstate(divide="ignore", invalid="ignore"):  # its own 0 / 0 where lpre = 0
        result = dr_numpy(indata, kmax=200_000, tol1=tol, tol2=0.0,
                          callback=lambda k, *_: steps.append(k))
    seconds = time.perf_counter() - start
    return seconds, np.asarray(result.xyz), len(steps)


def relaxation_rows(echo: bool = True) -> list[tuple[str, str, float, str, bool | None]]:
    from gridkit.relaxation import FairParams, relax

    rows = []
    if not _available("compas_dr"):
        print("compas_dr is not installed (pip install 'gridkit-shells[bench]'): relaxation "
              "anchor skipped")
        return rows
    params = FairParams(fairness_weight=0.0, diagonal_fairness_weight=0.0, anchor_weight=0.0)
    if echo:
        print("relaxation of a triangular spring lattice, border fixed, rest length 1 m")
        print(f"  {'nodes':>7}{'rest':>6}{'gridkit s':>11}{'iters':>7}{'residual':>10}"
              f"{'compas_dr s':>13}"
              f"{'steps':>8}{'residual':>10}{'speed-up':>10}")
    with warnings.catch_warnings():   # the warm-up: one-time costs out of the timed runs
        warnings.filterwarnings("ignore", message=".*the outer loop has no nodes")
        grid, trimmed, border = spring_lattice(6)
        warm = relax(grid, trimmed, params)
        run_compas_dr(grid, border, spring_residual(np.asarray(warm.xyz),
                                                    np.asarray(grid.edges), 1.0, ~border)[0])
    for count, rest in [(c, 1.0) for c in LATTICES] + [(PRESTRESSED, 0.9)]:
        grid, trimmed, border = spring_lattice(count, rest=rest)
        free = ~border
        edges = np.asarray(grid.edges)
        with warnings.catch_warnings():
            # the lattice is a bare spring net (its border nodes are fixed, none lies on the
            # plane's outer loop): validity says so on every call, which is not the benchmark
            warnings.filterwarnings("ignore", message=".*the outer loop has no nodes")
            t_gk, relaxed = _best(lambda g=grid, t=trimmed: relax(g, t, params), repeat=1)
        res_gk = spring_residual(np.asarray(relaxed.xyz), edges, grid.rod_length, free)
        t_dr, xyz_dr, steps = run_compas_dr(grid, border, res_gk[0])
        res_dr = spring_residual(xyz_dr, edges, grid.rod_length, free)
        ratio = t_dr / t_gk
        if echo:
            print(f"  {grid.n_nodes:>7}{rest:>6.1f}{t_gk:>11.3f}{relaxed.report.iterations:>7d}"
                  f"{res_gk[0]:>10.1e}{t_dr:>13.3f}{steps:>8d}{res_dr[0]:>10.1e}"
                  f"{ratio:>9.1f}x")
        if rest == 1.0:
            rows.append((f"relax {count}x{count} triangular spring lattice: gridkit vs "
                         "compas_dr", f"{t_gk:.3f} vs {t_dr:.2f} s at residual "
                         f"{res_gk[0]:.1e} / {res_dr[0]:.1e}", ratio, ">= 10x faster",
                         ratio >= RELAX_SPEED_TARGET))
        else:  # no target: what a least-squares method does on a prestressed net
            rows.append((f"(no target) relax {count}x{count}, prestressed (rest 0.9 m): "
                         "gridkit vs compas_dr", f"{t_gk:.2f} vs {t_dr:.2f} s at residual "
                         f"{res_gk[0]:.1e} / {res_dr[0]:.1e}", ratio, "(reported, no target)",
                         None))
    return rows


def main() -> int:
    rows = flattening_rows() + relaxation_rows()
    print("\nanchors: " + ", ".join(f"{name}: {'met' if ok else 'MISSED'}"
                                    for name, _, _, _, ok in rows if ok is not None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
