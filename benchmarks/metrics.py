"""Benchmark: ``metrics.measure`` on the British Museum case 1 grid, measured in one run.

The grid is case 1 with the triangle pattern as generated (1,687 nodes, 4,788 members; not
relaxed). Printed: ``measure(grid, trimmed)`` (best of several runs) against its target of
50 ms, the time of each part, and a naive baseline measured in the same run: the same
fidelity measures from global (cold) closest-point searches of every node, member midpoint
and boundary node, as one would compute them without the grid's own parameters as warm
starts. Both must give the same numbers (checked to 1e-9 m); the script exits 1 otherwise.

Run: ``.venv/bin/python benchmarks/metrics.py``
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

from gridkit import metrics
from gridkit.cases import load_case
from gridkit.generation import generate
from gridkit.nurbs import closest_points_on_surface_curve

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "case_studies" / "british_museum" / "case1_triangle.toml"
TARGET_MS = 50.0


def best_time(func, repeat: int = 9) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - start)
    return best


def naive_deviations(grid, trimmed) -> dict[str, float]:
    """Fidelity maxima from cold closest points of every point (no warm starts)."""
    surface = trimmed.surface
    xyz, edges = grid.xyz, grid.edges
    out = {"surface_deviation_max": float(surface.closest_points(xyz)[2].max())}
    mid = 0.5 * (xyz[edges[:, 0]] + xyz[edges[:, 1]])
    out["midpoint_deviation_max"] = float(surface.closest_points(mid)[2].max())
    worst = 0.0
    for index, loop in enumerate(trimmed.loops):
        nodes = np.flatnonzero(grid.node_loops == index)
        if nodes.size:
            worst = max(worst, float(closest_points_on_surface_curve(
                surface, loop, xyz[nodes])[2].max()))
    out["boundary_deviation_max"] = worst
    return out


def main() -> int:
    case = load_case(CASE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the case's guide smoothing warning
        grid = generate(case.trimmed, case.guides, case.rod_length, case.pattern)
    trimmed = case.trimmed
    result = metrics.measure(grid, trimmed)  # warm: patches, samples and trees built once
    print(f"metrics.measure on British Museum case 1 (triangle): {grid.n_nodes} nodes, "
          f"{grid.n_edges} members, {len(grid.faces)} faces")
    t = best_time(lambda: metrics.measure(grid, trimmed))
    met = t * 1e3 <= TARGET_MS
    print(f"  measure(grid, trimmed)   {t * 1e3:8.2f} ms   target {TARGET_MS:.0f} ms: "
          f"{TARGET_MS / (t * 1e3):.2f}x the target, {'met' if met else 'MISSED'}")
    parts = (("delta", lambda: metrics.delta(grid)),
             ("length_stats", lambda: metrics.length_stats(grid)),
             ("panel_planarity", lambda: metrics.panel_planarity(grid)),
             ("joint_types", lambda: metrics.joint_types(grid)),
             ("turning_angles", lambda: metrics.turning_angles(grid)),
             ("deviations", lambda: metrics.deviations(grid, trimmed)))
    for name, func in parts:
        print(f"    {name:<20} {best_time(func) * 1e3:8.2f} ms")
    naive = naive_deviations(grid, trimmed)
    t_naive = best_time(lambda: naive_deviations(grid, trimmed), repeat=3)
    t_dev = best_time(lambda: metrics.deviations(grid, trimmed))
    print(f"  naive fidelity (cold closest points of every point): {t_naive * 1e3:.1f} ms; "
          f"deviations() {t_naive / t_dev:.0f}x faster")
    worst = max(abs(naive[key] - result[key]) for key in naive)
    print(f"  same fidelity values as the naive search: max difference {worst:.1e} m")
    for key in ("delta", "joint_types", "turning_max_deg", "midpoint_deviation_max",
                "outside_nodes"):
        print(f"    {key} = {result[key]}")
    if worst > 1e-9:
        print("ACCURACY FAILURE: measure() and the naive search disagree")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
