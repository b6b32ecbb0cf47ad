"""Every figure of issue 14 against its target, measured in one run, printed as one table.

``make bench`` runs this. Each row is measured here (each time the best of several runs
where the figure is a call; the process-level figures in fresh processes), with the other
scripts of ``benchmarks/`` giving the detail:

1. closest points on the British Museum surface (10,000 points within 0.5 m), cold and
   warm-started from 1 cm; scattered evaluation against geomdl on the British Museum net and
   the exact sphere; the sphere's closest-point accuracy; ``measure(grid, trimmed)`` on
   British Museum case 1 (``nurbs.py``, ``metrics.py``);
2. the design loop on British Museum case 1: ``generate`` (its flattening included: a new
   trimmed surface each call), a designer regeneration, the first ``load_case`` in a fresh
   process (the fitted surface read from the disk cache), ``gridkit demo`` and
   ``import gridkit`` in fresh processes;
3. scale: the stadium at about 10k, 100k and 1M nodes stage by stage with each stage's
   growth against n log n (``scale.py``), a 1000 x 1000 flattening lattice, ``to_uv``
   against ``to_flat`` on 100,000 points;
4. the anchors (``anchors.py``; the ``bench`` extra): flattening against libigl's LSCM,
   relaxation against compas_dr.

A missed target is reported, not an error: the machine is shared and noisy.

Run: ``.venv/bin/python benchmarks/summary.py [--rods 1.5 0.48 0.151] [--budget 900]``
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

CASE1 = ROOT / "case_studies" / "british_museum" / "case1_triangle.toml"
CASE1_QUAD = ROOT / "case_studies" / "british_museum" / "case1_quad.toml"

#: item, figure, measured, target, met (None: reported without a target of its own)
rows: list[tuple[str, str, str, str, bool | None]] = []


def verdict(met: bool | None) -> str:
    return "-" if met is None else "met" if met else "MISSED"


def row(item: str, figure: str, measured: str, target: str, met: bool | None) -> None:
    rows.append((item, figure, measured, target, met))
    print(f"  [{verdict(met)}] {figure}: {measured} (target {target})", flush=True)


def load() -> str:
    """The machine's load average (1, 5, 15 min): every time here is measured under it."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def best(fn, repeat: int = 7) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def fresh(code: str, env: dict | None = None) -> float:
    """Seconds of a fresh interpreter running ``code`` (its whole wall time), best of 3."""
    times = []
    for _ in range(3):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=env,
                       capture_output=True)
        times.append(time.perf_counter() - start)
    return min(times)


def fresh_report(code: str, env: dict | None = None) -> float:
    """The smallest number a fresh interpreter running ``code`` prints, over 3 runs."""
    values = []
    for _ in range(3):
        out = subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=env,
                             capture_output=True, text=True).stdout
        values.append(float(out.strip().splitlines()[-1]))
    return min(values)


# --------------------------------------------------------------------------------- item 1
def item1() -> None:
    import nurbs as bn

    from gridkit.cases import load_case
    from gridkit.generation import generate
    from gridkit.metrics import measure
    from gridkit.nurbs import NurbsSurface

    print(f"1. closest points, scattered evaluation, measure ({load()})", flush=True)
    case = load_case(CASE1)
    surface = case.trimmed.surface
    count = 10_000
    xyz, uv_true, offset, rng = bn.closest_queries(surface, count)
    uv0 = uv_true + rng.uniform(-0.01, 0.01, uv_true.shape)
    surface.closest_points(xyz[:10])
    cold = count / bn.best_time(lambda: surface.closest_points(xyz), repeat=9)
    warm = count / bn.best_time(lambda: surface.closest_points(xyz, uv0), repeat=9)
    _, _, dist = surface.closest_points(xyz, uv0)
    row("1", "closest points, BM surface, cold", f"{cold / 1e3:.0f} k points/s",
        ">= 200 k points/s", cold >= 2e5)
    row("1", "closest points, BM surface, warm (1 cm)", f"{warm / 1e3:.0f} k points/s",
        ">= 1 M points/s", warm >= 1e6)
    err = float(np.max(np.abs(dist - np.abs(offset))))
    row("1", "closest points, BM surface, distance error", f"{err:.1e} m", "1e-9 m",
        err <= 1e-9)
    for name, surf in (("BM net 95 x 119", surface),
                       ("exact sphere (rational)", NurbsSurface.sphere((0, 0, 0), 1.0))):
        ref_uv = bn.random_uv(surf, bn.GEOMDL_POINTS, 7)
        costs, _ = bn.geomdl_surface_costs(surf, ref_uv)
        uv = bn.random_uv(surf, count, count)
        surf.evaluate(uv[:10])
        ratio = costs[0] * count / bn.best_time(lambda s=surf, x=uv: s.evaluate(x), repeat=15)
        row("1", f"scattered evaluate, 10k points, {name}", f"{ratio:.0f}x geomdl",
            ">= 300x geomdl", ratio >= 300)
    center, radius = np.array([1.0, -2.0, 0.5]), 2.5
    sphere = NurbsSurface.sphere(center, radius)
    direction = rng.normal(size=(count, 3))
    direction[:500, :2] *= 1e-3
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    query = center + direction * (radius * rng.uniform(0.05, 3.0, count))[:, None]
    exact = np.abs(np.linalg.norm(query - center, axis=1) - radius)
    err = float(np.max(np.abs(sphere.closest_points(query)[2] - exact)))
    row("1", "closest points, exact sphere, error (500 near the poles)", f"{err:.1e} m",
        "<= 1e-9 m", err <= 1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grid = generate(case.trimmed, case.guides, case.rod_length, case.pattern)
    measure(grid, case.trimmed)
    ms = bn.best_time(lambda: measure(grid, case.trimmed)) * 1e3
    row("1", "measure(grid, trimmed), BM case 1 triangle", f"{ms:.1f} ms", "< 50 ms", ms < 50)


# --------------------------------------------------------------------------------- item 2
def item2() -> None:
    from gridkit.cases import load_case
    from gridkit.flattening import flatten
    from gridkit.generation import generate
    from gridkit.guides import GuideSmoothingWarning

    print(f"2. the design loop ({load()})", flush=True)
    case = load_case(CASE1)
    warnings.simplefilter("ignore", GuideSmoothingWarning)
    run = lambda **k: generate(case.trimmed, case.guides, case.rod_length, case.pattern, **k)  # noqa: E731
    run()
    # generate keeps the flattening it makes with the trimmed surface (TrimmedSurface._memo),
    # so a repeat on one surface does not flatten again: the figure judged is generate on a
    # new trimmed surface of the same inputs each call (made before the clock starts)
    fresh_surfaces = [dataclasses.replace(case.trimmed) for _ in range(7)]
    full = best(lambda: generate(fresh_surfaces.pop(), case.guides, case.rod_length,
                                 case.pattern)) * 1e3
    repeated = best(run) * 1e3
    flattening = flatten(case.trimmed)
    given = best(lambda: run(flattening=flattening)) * 1e3
    flat_ms = best(lambda: flatten(case.trimmed)) * 1e3
    row("2", "generate, BM case 1 (flattening included, a new trimmed surface each call)",
        f"{full:.0f} ms (flatten alone {flat_ms:.0f} ms; generate given the flattening "
        f"{given:.0f} ms; repeated on one surface, its flattening kept, {repeated:.0f} ms)",
        "< 150 ms", full < 150)
    try:
        from gridkit.widgets import Designer
    except ImportError:
        print("  (designer extra not installed: regeneration skipped)")
    else:
        designer = Designer(load_case(CASE1_QUAD))
        times = []
        for k in range(5):
            designer.controls["rotate_1"].value = 0.5 * ((k % 2) + 1)
            times.append(designer.regeneration_seconds)
        regen = min(times) * 1e3
        row("2", "designer regeneration, BM case 1 (no relaxation)", f"{regen:.0f} ms",
            "< 150 ms", regen < 150)
    code = ("import time, gridkit.cases, gridkit.relaxation, gridkit.trim, gridkit.flattening;"
            f" t = time.perf_counter(); gridkit.cases.load_case({str(CASE1)!r}); "
            "print(time.perf_counter() - t)")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, capture_output=True)
    first = fresh_report(code) * 1e3
    row("2", "load_case of a built-in, first call in a fresh process (cache warm)",
        f"{first:.0f} ms", "< 100 ms", first < 100)
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    demo = [str(Path(sys.executable).parent / "gridkit"), "demo", "--quiet", "--out"]
    out = Path(os.environ.get("TMPDIR", "/tmp")) / f"gridkit-bench-demo-{os.getpid()}"
    subprocess.run(demo + [str(out)], check=True, cwd=ROOT, env=env, capture_output=True)
    walls = {}
    cached, shell = "bytecode cached", "this shell"
    for label, environment in ((cached, env), (shell, None)):
        times = []
        for _ in range(3):
            start = time.perf_counter()
            subprocess.run(demo + [str(out)], check=True, cwd=ROOT, env=environment,
                           capture_output=True)
            times.append(time.perf_counter() - start)
        walls[label] = min(times)
    import shutil

    shutil.rmtree(out, ignore_errors=True)
    note = ""
    if os.environ.get("PYTHONDONTWRITEBYTECODE"):
        note = (f"; {walls[shell]:.2f} s with this shell's PYTHONDONTWRITEBYTECODE=1, every "
                "gridkit module compiled at each start")
    wall = walls[cached]
    row("2", "gridkit demo, wall from a cold start (imports included)", f"{wall:.2f} s{note}",
        "< 2 s", wall < 2.0)
    imp = fresh("import gridkit", env=env)
    empty = fresh("pass", env=env)
    row("2", "import gridkit (fresh interpreter)", f"{imp:.3f} s "
        f"({imp - empty:.3f} s beyond an empty interpreter)", "< 0.3 s", imp < 0.3)


# --------------------------------------------------------------------------------- item 3
def item3(rods: tuple[float, ...], budget: float) -> None:
    import scale

    from gridkit.cases import builtin_surface
    from gridkit.flattening import flatten

    print(f"3. scale ({load()})", flush=True)
    sizes = scale.measure_scale(rods, budget)
    for size in sizes:
        for name in scale.STAGES:
            stage = size["stages"].get(name, {})
            measured = (f"{stage['seconds']:.2f} s (cpu {stage['cpu_s']:.2f} s), peak "
                        f"{stage['peak_gb']:.2f} GB"
                        if "seconds" in stage else "skipped (budget)" if stage else "not run")
            row("3", f"stadium l = {size['rod']} m ({size['nodes']} nodes): {name}", measured,
                "(growth below)", None)
    big = sizes[-1]
    finite = math.isfinite(big["total"])
    row("3", f"stadium at l = {big['rod']} m ({big['nodes']} nodes): generate, relax, "
        "measure, grid.json, STEP", (f"{big['total']:.0f} s (cpu {big['cpu']:.0f} s)" if finite else
                                     "over the budget") + f", peak {big['peak_gb']:.2f} GB",
        "< 300 s, < 8 GB", finite and big["total"] < 300 and big["peak_gb"] < 8)
    span = f"{sizes[0]['nodes'] // 1000}k to {sizes[-1]['nodes'] // 1000}k nodes"
    for name, worst, ref in scale.print_growth(sizes):
        row("3", f"growth of {name}'s time, {span} (worst step)", f"n^{worst:.2f}",
            f"<= n log n (n^{ref:.2f})", worst <= ref + 0.05)
    for name, worst, ref in scale.print_growth(sizes, "cpu_s"):
        row("3", f"growth of {name}'s CPU time, {span} (worst step)", f"n^{worst:.2f}",
            f"<= n log n (n^{ref:.2f})", worst <= ref + 0.05)
    for name, worst, ref in scale.print_growth(sizes, "peak_gb"):
        row("3", f"growth of the peak memory after {name}, {span} (worst step)",
            f"n^{worst:.2f}", f"<= n log n (n^{ref:.2f})", worst <= ref + 0.05)
    surface = builtin_surface("british_museum")
    start = time.perf_counter()
    flatten(surface, (1000, 1000))
    sec = time.perf_counter() - start
    row("3", "flatten a 1000 x 1000 lattice (BM, equal area)", f"{sec:.1f} s", "< 60 s",
        sec < 60)
    rng = np.random.default_rng(0)
    small = flatten(surface, (100, 100))
    (u0, u1), (v0, v1) = surface.surface.domain
    uv = np.column_stack([rng.uniform(u0, u1, 100_000), rng.uniform(v0, v1, 100_000)])
    xy = small.to_flat(uv)
    t_flat = best(lambda: small.to_flat(uv))
    t_uv = best(lambda: small.to_uv(xy))
    back = float(np.max(np.abs(small.to_uv(xy) - uv)))
    row("3", "to_uv / to_flat, 100k points, 100 x 100 lattice",
        f"{t_uv / t_flat:.1f}x ({t_uv * 1e3:.1f} vs {t_flat * 1e3:.1f} ms, round trip "
        f"{back:.0e})", "<= 1x", t_uv <= t_flat)


# --------------------------------------------------------------------------------- item 4
def item4() -> None:
    import anchors

    print(f"4. anchors ({load()})", flush=True)
    for figure, measured, ratio, target, ok in (anchors.flattening_rows(echo=False)
                                                + anchors.relaxation_rows(echo=False)):
        row("4", figure, f"{measured} ({ratio:.2f}x)", target, ok)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rods", type=float, nargs="+", default=None,
                        help="stadium rod lengths for item 3 (default scale.RODS)")
    parser.add_argument("--budget", type=float, default=900.0)
    parser.add_argument("--items", default="1234")
    args = parser.parse_args()
    import scale

    started = time.perf_counter()
    if "1" in args.items:
        item1()
    if "2" in args.items:
        item2()
    if "3" in args.items:
        item3(tuple(args.rods) if args.rods else scale.RODS, args.budget)
    if "4" in args.items:
        item4()
    width = max((len(r[1]) for r in rows), default=6) + 2
    wide = max((len(r[2]) for r in rows), default=8) + 2
    aim = max((len(r[3]) for r in rows), default=6) + 2
    print(f"\nissue 14, every figure against its target (one run, "
          f"{time.perf_counter() - started:.0f} s; at the end {load()} on "
          f"{os.cpu_count()} cores)")
    print(f"{'item':<5}{'figure':<{width}}{'measured':<{wide}}{'target':<{aim}}result")
    for item, figure, measured, target, ok in rows:
        print(f"{item:<5}{figure:<{width}}{measured:<{wide}}{target:<{aim}}{verdict(ok)}")
    targets = [r[4] for r in rows if r[4] is not None]
    print(f"{sum(targets)} of {len(targets)} targets met ('-': reported without a target)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
