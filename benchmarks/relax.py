"""Benchmark of gridkit.relax: the fair method and the paper's particle spring side by side.

1. British Museum case 1, triangular grid (1,687 nodes): wall time of each method (best of
   three runs), iterations, whether it converged, and what it gives (delta, p95 turning along
   the a/b lines). Target: the fair method under 0.3 s; and the designer's Relax on the same
   case (relaxation, measures and views), under 0.3 s.
2. The stadium case study generated at rod lengths giving about 10k, 30k and 100k nodes:
   wall time of the fair method to convergence and of 100 particle-spring iterations, and the
   growth of the fair method's time against n log n. Target: 100,000 nodes under 20 s,
   growth no worse than n log n.

Times are ratios-friendly: both methods run on the same grids in the same run.

Run: ``.venv/bin/python benchmarks/relax.py``
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from gridkit.cases import load_case  # noqa: E402
from gridkit.generation import generate  # noqa: E402
from gridkit.guides import GuideSmoothingWarning  # noqa: E402
from gridkit.metrics import delta, turning_sites  # noqa: E402
from gridkit.relaxation import relax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from flatten import _best  # noqa: E402  (the benchmarks' one best-of timer)


def p95_lines(grid) -> float:
    sites = turning_sites(grid)
    return float(np.percentile(sites["angle_deg"][sites["role"] < 2], 95))


def load() -> str:
    """The machine's 1-minute load average (2 cores): every time here is measured under it."""
    return f"load {os.getloadavg()[0]:.1f}"


def case_study() -> bool:
    case = load_case(ROOT / "case_studies/british_museum/case1_triangle.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        grid = generate(case.trimmed, case.guides, case.rod_length, case.pattern)
    print(f"British Museum case 1 triangle: {grid.n_nodes} nodes, {grid.n_edges} members")
    print(f"  {'method':<16}{'seconds':>9}{'iterations':>11}{'converged':>10}{'delta m':>9}"
          f"{'p95 deg':>9}")
    print(f"  {'(unrelaxed)':<16}{'':>9}{'':>11}{'':>10}{delta(grid):>9.3f}{p95_lines(grid):>9.1f}")
    seconds = {}
    for method in ("fair", "particle_spring"):
        sec, out = _best(lambda m=method: relax(grid, case.trimmed, method=m), 3)
        seconds[method] = sec
        r = out.report
        print(f"  {method:<16}{sec:>9.3f}{r.iterations:>11d}{str(r.converged):>10}"
              f"{delta(out):>9.3f}{p95_lines(out):>9.1f}")
    ok = seconds["fair"] < 0.3
    print(f"  fair / particle spring time: {seconds['fair'] / seconds['particle_spring']:.2f}; "
          f"target fair < 0.3 s: {'met' if ok else 'MISSED'} ({seconds['fair']:.3f} s; "
          f"{load()})")
    designer_ok = designer_relax()  # printed whatever the line above says
    return ok and designer_ok


def designer_relax() -> bool:
    """The designer's Relax on British Museum case 1 triangle: the fair relaxation of the grid
    on show, its measures and both views updated (what a click costs), best of five, each on
    a fresh regeneration. Target: under 0.3 s."""
    try:
        from gridkit.widgets import Designer
    except ImportError:
        print("  (designer extra not installed: the designer's Relax skipped)")
        return True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        designer = Designer(load_case(ROOT / "case_studies/british_museum/case1_triangle.toml"))
    times = []
    for _ in range(5):
        designer.regenerate()
        t = time.perf_counter()
        assert designer.relax(), designer.error
        times.append(time.perf_counter() - t)
    best = min(times)
    ok = best < 0.3
    print(f"  designer Relax ({designer.unrelaxed.n_nodes} nodes, "
          f"{designer.relax_result.iterations} iterations, measures and views included): "
          f"{best:.3f} s best of 5 (median {sorted(times)[2]:.3f} s); target < 0.3 s: "
          f"{'met' if ok else 'MISSED'} ({load()})")
    return ok


def lattices() -> bool:
    case = load_case(ROOT / "case_studies/stadium/stadium.toml")
    print("\nThe stadium (quad grid) at rod lengths for 10k, 30k and 100k nodes")
    print(f"  {'nodes':>8}{'l m':>6}{'fair s':>9}{'iters':>7}{'conv':>6}{'s / (n log n) x1e6':>20}"
          f"{'spring s/100 it':>17}")
    rows = []
    for rod in (1.6, 0.92, 0.48):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuideSmoothingWarning)
            grid = generate(case.trimmed, case.guides, rod, case.pattern, max_nodes=2_000_000)
        t = time.perf_counter()
        out = relax(grid, case.trimmed)
        sec = time.perf_counter() - t
        t = time.perf_counter()
        relax(grid, case.trimmed, method="particle_spring", iterations=100)
        spring = time.perf_counter() - t
        n = grid.n_nodes
        rows.append((n, sec))
        print(f"  {n:>8}{rod:>6.2f}{sec:>9.2f}{out.report.iterations:>7d}"
              f"{str(out.report.converged):>6}{sec / (n * math.log(n)) * 1e6:>20.2f}"
              f"{spring:>17.2f}   {load()}")
    (n0, s0), (n1, s1) = rows[0], rows[-1]
    exponent = math.log(s1 / s0) / math.log(n1 / n0)
    nlogn = math.log((n1 * math.log(n1)) / (n0 * math.log(n0))) / math.log(n1 / n0)
    fast = s1 < 20.0
    growth = exponent <= nlogn + 0.1
    print(f"  time grows as n^{exponent:.2f} from {n0} to {n1} nodes (n log n: n^{nlogn:.2f}); "
          f"target no worse than n log n: {'met' if growth else 'MISSED'}")
    print(f"  target {n1} nodes under 20 s: {'met' if fast else 'MISSED'} ({s1:.1f} s)")
    return fast and growth


def main() -> None:
    met = [case_study(), lattices()]
    print(f"\nrelax targets met: {sum(met)} of {len(met)}")


if __name__ == "__main__":
    main()
