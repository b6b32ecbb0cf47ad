"""British Museum: the separable least-squares fit and the demo pipeline, timed.

Prints ratios against baselines measured in the same run:

- fit: our separable solve (P = Bu^+ Z Bv^+T) against the same least-squares problem solved as
  one sparse system (Kronecker design matrix, scipy.sparse.linalg.lsqr), on a coarser knot
  vector so the baseline finishes; plus the full-size fit time.
- pipeline: each stage of ``gridkit demo`` as a share of the 10 s budget.

Run: ``.venv/bin/python benchmarks/bench_british_museum.py``
"""

from __future__ import annotations

import tempfile
import time

import numpy as np


def _best(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def bench_fit() -> None:
    import scipy.sparse as sp
    from scipy.interpolate import BSpline
    from scipy.sparse.linalg import lsqr

    from gridkit import cases as C

    # a coarser problem (2 m spans, no grading) so the Kronecker baseline is quick enough
    ku = C._clamped(C._graded_breakpoints(-C.BM_B, C.BM_B, 2.0, 2.0, 1.4))
    kv = C._clamped(C._graded_breakpoints(-C.BM_D, C.BM_C, 2.0, 2.0, 1.4))
    ours = _best(lambda: C._fit_height_surface(C._british_museum_complete_height, ku, kv))

    def kronecker() -> np.ndarray:
        br_u, br_v = np.unique(ku), np.unique(kv)
        s = np.linspace(0, 1, 4)[:-1]
        us = np.r_[(br_u[:-1, None] + np.diff(br_u)[:, None] * s).ravel(), br_u[-1]]
        vs = np.r_[(br_v[:-1, None] + np.diff(br_v)[:, None] * s).ravel(), br_v[-1]]
        z = C._british_museum_complete_height(*np.meshgrid(us, vs, indexing="ij"))
        bu = BSpline.design_matrix(us, ku, 3)
        bv = BSpline.design_matrix(vs, kv, 3)
        a = sp.kron(bu, bv).tocsr()
        return lsqr(a, z.ravel(), atol=1e-12, btol=1e-12, iter_lim=20000)[0]

    base = _best(kronecker, repeat=1)
    full = _best(lambda: C._build_british_museum())
    print(f"fit, 2 m spans: separable {ours * 1e3:.1f} ms, Kronecker + lsqr {base * 1e3:.1f} ms "
          f"-> {base / ours:.0f}x faster")
    print(f"fit, full surface (95 x 119 control points, incl. trimming): {full * 1e3:.1f} ms")


def bench_pipeline() -> None:
    from gridkit.cases import case_from_dict, run_case
    from gridkit.cli import DEMO_CASE

    t = time.perf_counter()
    case = case_from_dict(DEMO_CASE)
    load = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        result = run_case(case, f"{tmp}/out")
        total = time.perf_counter() - t
    stages = {"load (incl. fit)": load, **result["timings"]}
    budget = 10.0
    print(f"demo pipeline (warm imports): {load + total:.2f} s = "
          f"{(load + total) / budget:.0%} of the 10 s budget")
    for name, seconds in stages.items():
        print(f"  {name:<18} {seconds:6.2f} s  {seconds / budget:5.1%}")
    g = result["grid"]
    print(f"  grid: {g.n_nodes} nodes, {g.n_edges} members (real roof: 1566, 4878)")


if __name__ == "__main__":
    bench_fit()
    bench_pipeline()
