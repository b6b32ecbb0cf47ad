"""Benchmark of gridkit.relax: iterations/s and node-iterations/s at 1k, 10k and 100k nodes.

Each iteration includes the spring assembly and the closest-point tracking step (one
warm-started Gauss-Newton step per node on the surface, per boundary node on its 3D loop
curve). The baseline is a plain per-node Python loop of the same physics (spring loop over
members, one ``NurbsSurface.derivatives`` call per node, the same Gauss-Newton step and damped
update), measured in the same run on the smallest grid; its result is checked against
``relax`` after the same iterations.

Run: ``.venv/bin/python benchmarks/relax.py``
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from lattice import freeform_surface, lattice_grid, rectangle_trimmed  # noqa: E402

from gridkit.relax import RelaxParams, relax  # noqa: E402


def per_node_loop(grid, trimmed, params: RelaxParams, iterations: int) -> np.ndarray:
    """The same physics as :func:`gridkit.relax.relax` (project=False), one node at a time."""
    surface = trimmed.surface
    loops = trimmed.loops
    l_rest = grid.rod_length
    k_spring, k_surface, k_curve = params.k_spring, params.k_surface, params.k_curve
    c, m, dt = params.damping, params.mass, params.dt
    (u0, u1), (v0, v1) = surface.domain
    n = grid.n_nodes
    x = [list(map(float, p)) for p in grid.xyz]
    vel = [[0.0, 0.0, 0.0] for _ in range(n)]
    uv = [list(map(float, p)) for p in grid.uv]
    t = [float(v) for v in grid.boundary_t]
    roles = [int(r) for r in grid.node_roles]
    loop_of = [int(i) for i in grid.node_loops]
    fixed = [bool(f) or r == 2 for f, r in zip(grid.fixed, roles, strict=True)]
    edges = [(int(a), int(b)) for a, b in grid.edges]
    for _ in range(iterations):
        force = [[0.0, 0.0, 0.0] for _ in range(n)]
        for a, b in edges:  # eqs 12-13
            d = [x[b][k] - x[a][k] for k in range(3)]
            length = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            s = k_spring * (length - l_rest) / length if length > 0 else 0.0
            for k in range(3):
                force[a][k] += s * d[k]
                force[b][k] -= s * d[k]
        for i in range(n):
            if fixed[i]:
                continue
            if roles[i] == 0:  # eq 15, one Gauss-Newton step from the tracked (u, v)
                der = surface.derivatives(np.array([uv[i]]), order=1)[0]
                sp, su, sv = der[0, 0], der[1, 0], der[0, 1]
                r = [x[i][k] - sp[k] for k in range(3)]
                gu = sum(r[k] * su[k] for k in range(3))
                gv = sum(r[k] * sv[k] for k in range(3))
                aa = sum(su[k] * su[k] for k in range(3))
                bb = sum(su[k] * sv[k] for k in range(3))
                cc = sum(sv[k] * sv[k] for k in range(3))
                det = aa * cc - bb * bb
                du = (cc * gu - bb * gv) / det if det > 0 else 0.0
                dv = (aa * gv - bb * gu) / det if det > 0 else 0.0
                nu = min(max(uv[i][0] + du, u0), u1)
                nv = min(max(uv[i][1] + dv, v0), v1)
                du, dv = nu - uv[i][0], nv - uv[i][1]
                uv[i] = [nu, nv]
                foot = [sp[k] + su[k] * du + sv[k] * dv for k in range(3)]
                kk = k_surface
            else:  # eq 14, one Gauss-Newton step on the loop parameter
                loop = loops[loop_of[i]]
                cd = loop.derivatives(np.array([t[i]]), order=1)[0]
                der = surface.derivatives(cd[:1], order=1)[0]
                sp = der[0, 0]
                tan = der[1, 0] * cd[1, 0] + der[0, 1] * cd[1, 1]
                r = [x[i][k] - sp[k] for k in range(3)]
                tt = float(tan @ tan)
                step = sum(r[k] * tan[k] for k in range(3)) / tt if tt > 0 else 0.0
                lo, hi = loop.domain
                step = min(max(step, -(hi - lo) / 8), (hi - lo) / 8)
                t[i] = lo + (t[i] + step - lo) % (hi - lo)
                foot = [sp[k] + tan[k] * step for k in range(3)]
                kk = k_curve
            dvec = [foot[k] - x[i][k] for k in range(3)]
            dist = math.sqrt(dvec[0] ** 2 + dvec[1] ** 2 + dvec[2] ** 2)
            for k in range(3):
                force[i][k] += kk * dist * dvec[k]  # k d^2 along the unit vector (e = 2)
        for i in range(n):  # eqs 17-19
            if fixed[i]:
                continue
            for k in range(3):
                acc = (force[i][k] - c * vel[i][k]) / m
                new_v = vel[i][k] + acc * dt
                x[i][k] += 0.5 * (new_v + vel[i][k]) * dt
                vel[i][k] = new_v
    return np.array(x)


def time_relax(grid, trimmed, iterations: int, repeat: int = 3) -> float:
    """Best seconds per iteration (setup and final grid construction subtracted)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        relax(grid, trimmed, iterations=0, project=False, tolerance=0.0)
        t1 = time.perf_counter()
        relax(grid, trimmed, iterations=iterations, project=False, tolerance=0.0)
        t2 = time.perf_counter()
        best = min(best, ((t2 - t1) - (t1 - t0)) / iterations)
    return best


def main() -> None:
    surface = freeform_surface()
    trimmed = rectangle_trimmed(surface)
    params = RelaxParams()
    print("gridkit.relax benchmark (case-study parameters, quad lattice, bicubic surface)")
    print(f"{'nodes':>8} {'members':>8} {'ms/iter':>9} {'iter/s':>9} {'Mnode-it/s':>11} "
          f"{'us/node-it':>11} {'final projection s':>19}")
    rows = []
    for cells, iterations in ((31, 400), (99, 120), (316, 40)):
        grid = lattice_grid(surface, cells, jitter=0.3, seed=1)
        sec = time_relax(grid, trimmed, iterations)
        t0 = time.perf_counter()
        relax(grid, trimmed, iterations=0, project=True)
        t1 = time.perf_counter()
        relax(grid, trimmed, iterations=0, project=False)
        t2 = time.perf_counter()
        proj = (t1 - t0) - (t2 - t1)
        rate = grid.n_nodes / sec
        rows.append((grid.n_nodes, sec))
        print(f"{grid.n_nodes:>8} {grid.n_edges:>8} {sec * 1e3:>9.3f} {1 / sec:>9.1f} "
              f"{rate / 1e6:>11.2f} {sec / grid.n_nodes * 1e6:>11.4f} {proj:>19.3f}")

    small = lattice_grid(surface, 31, jitter=0.3, seed=1)
    loop_iterations = 3
    t0 = time.perf_counter()
    x_loop = per_node_loop(small, trimmed, params, loop_iterations)
    loop_sec = (time.perf_counter() - t0) / loop_iterations
    x_vec = relax(small, trimmed, iterations=loop_iterations, project=False,
                  tolerance=0.0).grid.xyz
    diff = float(np.abs(x_loop - x_vec).max())
    print(f"\nper-node Python loop at {small.n_nodes} nodes: {loop_sec * 1e3:.1f} ms/iter "
          f"({small.n_nodes / loop_sec / 1e6:.4f} Mnode-it/s); same positions as relax to "
          f"{diff:.1e} m after {loop_iterations} iterations")
    n0, s0 = rows[0]
    print(f"speed-up of relax over the loop at {n0} nodes: {loop_sec / s0:.0f}x")
    n2, s2 = rows[-1]
    print(f"at {n2} nodes: {n2 / s2 / 1e6:.2f} M node-iterations/s "
          f"(target >= 3); {loop_sec / small.n_nodes / (s2 / n2):.0f}x the loop's per-node rate")
    for (na, sa), (nb, sb) in zip(rows, rows[1:], strict=False):
        print(f"cost growth {na} -> {nb} nodes: x{sb / sa:.1f} time for x{nb / na:.1f} nodes "
              f"(per node-iteration x{(sb / nb) / (sa / na):.2f})")


if __name__ == "__main__":
    main()
