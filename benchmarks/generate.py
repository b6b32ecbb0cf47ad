"""Benchmark: guide-line grid generation on a 70 m x 100 m roof with a 44 m round hole.

The roof is a gentle doubly curved dome (a bicubic NURBS fitted to a height field, 8 m rise,
x = 70 u, y = 100 v), trimmed by one hole that is round in plan (diameter 44 m, an exact
rational ellipse in uv). Two diagonal guide-lines, rod length l = 2 m, no relaxation.

Prints the times of flattening (the baseline, measured in the same run) and of
``generate`` given that flattening, their ratio, and the grid's counts. Issue 4 asks for
generation under 1 s; the script exits 1 if the best time is not.

Run: ``.venv/bin/python benchmarks/generate.py``
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from gridkit.flattening import flatten
from gridkit.generation import generate
from gridkit.metrics import measure
from gridkit.nurbs import NurbsCurve, NurbsSurface
from gridkit.trim import TrimmedSurface

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flatten import _best  # noqa: E402  (the benchmarks' one best-of timer)

WIDTH, DEPTH, RISE, HOLE_DIAMETER, ROD = 70.0, 100.0, 8.0, 44.0, 2.0
LIMIT_SECONDS = 1.0


def roof() -> TrimmedSurface:
    """The benchmark roof: fitted dome plus a hole round in plan, centred."""
    x = np.linspace(0.0, WIDTH, 15)
    y = np.linspace(0.0, DEPTH, 15)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    xi, eta = 2 * gx / WIDTH - 1, 2 * gy / DEPTH - 1
    z = RISE * (1 - 0.5 * xi ** 2 - 0.5 * eta ** 2) + 0.5 * np.sin(2 * xi) * eta
    surface = NurbsSurface.fit(np.stack([gx, gy, z], axis=-1), 8, 8)
    unit = NurbsCurve.circle([0.0, 0.0], 1.0)
    r = HOLE_DIAMETER / 2
    cp = np.asarray(unit.control_points) * [r / WIDTH, r / DEPTH] + [0.5, 0.5]
    hole = NurbsCurve(unit.degree, unit.knots, cp, unit.weights)       # affine image: exact
    return TrimmedSurface(surface, holes=(hole,))


def main() -> int:
    trimmed = roof()
    guides = [np.array([[0.1, 0.1], [0.9, 0.9]]), np.array([[0.1, 0.9], [0.9, 0.1]])]
    t_flat, fl = _best(lambda: flatten(trimmed), 5)
    generate(trimmed, guides, ROD, flattening=fl)                      # warm-up (imports)
    t_gen, grid = _best(lambda: generate(trimmed, guides, ROD, flattening=fl), 7)
    t_all, _ = _best(lambda: generate(trimmed, guides, ROD), 3)
    t_single, single = _best(lambda: generate(trimmed, guides[:1], ROD, flattening=fl), 3)
    roles = np.bincount(grid.node_roles, minlength=3)
    lengths = grid.edge_lengths()
    print(f"roof {WIDTH:.0f} m x {DEPTH:.0f} m, hole {HOLE_DIAMETER:.0f} m, l = {ROD} m, "
          f"lattice {fl.resolution}")
    print(f"flatten (baseline)          {t_flat * 1e3:8.1f} ms")
    print(f"generate, quad (given flat) {t_gen * 1e3:8.1f} ms   ratio to flatten "
          f"{t_gen / t_flat:6.2f}")
    print(f"generate, quad (incl. flat) {t_all * 1e3:8.1f} ms")
    print(f"generate, single family     {t_single * 1e3:8.1f} ms   ({single.n_nodes} nodes)")
    print(f"quad grid: {grid.n_nodes} nodes ({roles[0]} interior, {roles[1]} boundary, "
          f"{roles[2]} corner), {grid.n_edges} members, {len(grid.faces)} faces")
    print(f"member length min/mean/max {lengths.min():.3f} / {lengths.mean():.3f} / "
          f"{lengths.max():.3f} m")
    try:
        m = measure(grid, trimmed)
        print(f"delta {m['delta']:.4f} m, short rods {m['short_rods']}, "
              f"outside nodes {m.get('outside_nodes')}")
    except Exception as exc:                       # metrics is another module; report only
        print(f"(metrics unavailable: {exc})")
    ok = t_all < LIMIT_SECONDS
    print(f"{'PASS' if ok else 'FAIL'}: generation incl. flattening {t_all:.3f} s "
          f"(limit {LIMIT_SECONDS} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
