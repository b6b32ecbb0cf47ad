"""Benchmark: gridkit.nurbs evaluation against geomdl, measured in the same run.

A bicubic rational surface (10 x 10 control net, random weights) is evaluated at a
100 x 100 parameter grid by geomdl and by gridkit (``evaluate_grid`` and, for
scattered points, ``evaluate``); a cubic rational space curve at 10 000 parameters. Prints
the times, the ratios and the largest difference between the two results. Issue 2 asks
for gridkit >= 300x faster on the surface grid; the script exits 1 if that is not met.

Run: ``.venv/bin/python benchmarks/nurbs.py``
"""

from __future__ import annotations

import sys
import time

import numpy as np

from gridkit.nurbs import NurbsCurve, NurbsSurface

REQUIRED_RATIO = 300.0


def best_time(func, repeat: int, number: int = 1) -> float:
    """Best wall time of ``number`` calls over ``repeat`` rounds, seconds per call."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            func()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def make_surface(seed: int = 0) -> NurbsSurface:
    rng = np.random.default_rng(seed)
    n = 10
    x, y = np.meshgrid(np.linspace(0, 30, n), np.linspace(0, 20, n), indexing="ij")
    net = np.stack([x, y, rng.uniform(0, 6, (n, n))], axis=-1)
    inner = np.linspace(0, 1, n - 2)[1:-1]
    knots = np.concatenate([np.zeros(4), inner, np.ones(4)])
    return NurbsSurface(3, 3, knots, knots, net, rng.uniform(0.5, 2.0, (n, n)))


def make_curve(seed: int = 1) -> NurbsCurve:
    rng = np.random.default_rng(seed)
    n = 20
    knots = np.concatenate([np.zeros(4), np.sort(rng.uniform(0, 1, n - 4)), np.ones(4)])
    return NurbsCurve(3, knots, rng.normal(size=(n, 3)), rng.uniform(0.5, 2.0, n))


def main() -> int:
    surface = make_surface()
    g_surface = surface.to_geomdl()
    u = np.linspace(0, 1, 100)
    v = np.linspace(0, 1, 100)
    uv = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
    uv_list = [tuple(p) for p in uv.tolist()]

    # correctness first: same points
    ours_grid = surface.evaluate_grid(u, v).reshape(-1, 3)
    theirs = np.array(g_surface.evaluate_list(uv_list))
    surface_diff = float(np.max(np.abs(ours_grid - theirs)))
    scattered_diff = float(np.max(np.abs(surface.evaluate(uv) - theirs)))

    t_geomdl = best_time(lambda: g_surface.evaluate_list(uv_list), repeat=3)
    t_grid = best_time(lambda: surface.evaluate_grid(u, v), repeat=7, number=20)
    t_points = best_time(lambda: surface.evaluate(uv), repeat=7, number=5)
    t_ders = best_time(lambda: surface.derivatives(uv, 2), repeat=5)

    curve = make_curve()
    g_curve = curve.to_geomdl()
    t = np.linspace(0, 1, 10_000)
    t_list = t.tolist()
    curve_diff = float(np.max(np.abs(curve.evaluate(t) - np.array(g_curve.evaluate_list(t_list)))))
    t_curve_geomdl = best_time(lambda: g_curve.evaluate_list(t_list), repeat=3)
    t_curve = best_time(lambda: curve.evaluate(t), repeat=7, number=10)

    ratio_grid = t_geomdl / t_grid
    print("gridkit.nurbs vs geomdl (same run)")
    print("  bicubic rational surface, 10 x 10 control net, 100 x 100 points")
    print(f"    geomdl evaluate_list          {t_geomdl * 1e3:9.2f} ms")
    print(f"    gridkit evaluate_grid         {t_grid * 1e3:9.3f} ms   ratio {ratio_grid:8.0f}x"
          f"   max |diff| {surface_diff:.1e} m")
    print(f"    gridkit evaluate (10k points) {t_points * 1e3:9.3f} ms   ratio "
          f"{t_geomdl / t_points:8.0f}x   max |diff| {scattered_diff:.1e} m")
    print(f"    gridkit derivatives order 2   {t_ders * 1e3:9.3f} ms   (10k points, all 6 "
          f"partials)")
    print("  cubic rational space curve, 20 control points, 10 000 points")
    print(f"    geomdl evaluate_list          {t_curve_geomdl * 1e3:9.2f} ms")
    print(f"    gridkit evaluate              {t_curve * 1e3:9.3f} ms   ratio "
          f"{t_curve_geomdl / t_curve:8.0f}x   max |diff| {curve_diff:.1e}")
    met = ratio_grid >= REQUIRED_RATIO
    print(f"  requirement (issue 2): surface grid >= {REQUIRED_RATIO:.0f}x faster: "
          f"{'met' if met else 'NOT met'}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
