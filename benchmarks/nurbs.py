"""Benchmark: the gridkit.nurbs kernel against geomdl and a naive loop, measured in one run.

Every figure is printed with its baseline measured in the same run and with its target, as
ratios (these machines are noisy: each time is the best of several runs).

0. The tensor fast path ``evaluate_grid`` on a bicubic rational surface (10 x 10 control
   net, random weights) at 100 x 100 parameters against geomdl (issue 2: >= 300x).

1. Scattered evaluation: ``NurbsSurface.evaluate`` and ``derivatives`` (orders 0, 1, 2) at
   1,700, 10,000 and 100,000 random parameters on the British Museum surface (bicubic,
   95 x 119 control points, non-rational) and on the exact rational sphere; curves
   (a cubic rational space curve, the British Museum loops: a polyline rectangle and a
   rational circle) at 1,700 and 100,000. Baseline: geomdl on the same points
   (``evaluate_list`` for points, ``derivatives`` per point otherwise); geomdl runs a
   Python loop per point, so it is timed on the first 1,000 points and scaled per point.
   Target: >= 300x. The largest difference to geomdl is checked (1e-9 relative).
2. Repeated evaluation of one surface at moving points, as a relaxation solver does
   (``derivatives(uv, 1)`` once per iteration): ms per call at 1,700 and 100,000 points.
3. Closest points on the British Museum surface, 10,000 points within 0.5 m of it: cold
   (no ``uv0``; target 200 k points/s), warm-started from parameters within 0.01 m of the
   answer (target 1 M points/s; also 5 cm and 2 m off, reported), warm with ``verify``,
   and ``project_step``. Baseline: a plain per-point Newton loop on geomdl's derivatives
   (timed on 200 points, scaled). The exact distances are checked (1e-9 m).
   Accuracy: the exact rational sphere, distance = | |p - c| - R | to 1e-9 m, including
   points near its poles.
4. Closest points on the British Museum trimming loops in 3D
   (``closest_points_on_surface_curve``), 2,000 points, cold and warm, against a dense
   brute-force sampling (200,000 points per loop, KD-tree).

The script exits 1 only if an accuracy check fails; timing targets are reported as met or
missed (a missed target on a loaded machine is not a failure of the code).

Run: ``.venv/bin/python benchmarks/nurbs.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from gridkit.cases import load_case
from gridkit.nurbs import NurbsCurve, NurbsSurface, closest_points_on_surface_curve

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "case_studies" / "british_museum" / "case1_triangle.toml"
EVAL_RATIO = 300.0  # scattered evaluation against geomdl
WARM_RATE = 1e6  # closest points per second, warm-started
COLD_RATE = 2e5  # closest points per second, cold
SPHERE_TOLERANCE = 1e-9  # m
GEOMDL_POINTS = 1000  # geomdl is timed on this many points and scaled per point

results: list[tuple[str, bool]] = []
accuracy_failures: list[str] = []


def best_time(func, repeat: int = 9, number: int | None = None,
              round_time: float = 0.003) -> float:
    """Best wall time per call over ``repeat`` rounds of ``number`` calls (by default as
    many as take about ``round_time`` s), seconds. The best of many short rounds is the
    figure least disturbed by other work on a shared machine."""
    if number is None:
        start = time.perf_counter()
        func()
        once = time.perf_counter() - start
        number = max(1, min(200, int(round_time / max(once, 1e-9))))
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            func()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def verdict(name: str, ratio: float, target: float) -> str:
    met = ratio >= target
    results.append((name, met))
    return f"{ratio / target:5.2f}x target {'met' if met else 'MISSED'}"


def check(name: str, error: float, tolerance: float) -> str:
    if not error <= tolerance:
        accuracy_failures.append(f"{name}: {error:.1e} > {tolerance:.0e}")
    return f"max err {error:.1e}"


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def random_uv(surface: NurbsSurface, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    (u0, u1), (v0, v1) = surface.domain
    return np.column_stack([rng.uniform(u0, u1, count), rng.uniform(v0, v1, count)])


def cubic_curve() -> NurbsCurve:
    rng = np.random.default_rng(1)
    n = 20
    knots = np.concatenate([np.zeros(4), np.sort(rng.uniform(0, 1, n - 4)), np.ones(4)])
    return NurbsCurve(3, knots, rng.normal(size=(n, 3)), rng.uniform(0.5, 2.0, n))


# ---------------------------------------------------------------------------- evaluation
def bench_grid() -> None:
    rng = np.random.default_rng(0)
    n = 10
    x, y = np.meshgrid(np.linspace(0, 30, n), np.linspace(0, 20, n), indexing="ij")
    net = np.stack([x, y, rng.uniform(0, 6, (n, n))], axis=-1)
    inner = np.linspace(0, 1, n - 2)[1:-1]
    knots = np.concatenate([np.zeros(4), inner, np.ones(4)])
    surface = NurbsSurface(3, 3, knots, knots, net, rng.uniform(0.5, 2.0, (n, n)))
    g = surface.to_geomdl()
    u = v = np.linspace(0, 1, 100)
    uv = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
    pts = [tuple(p) for p in uv.tolist()]
    theirs = np.array(g.evaluate_list(pts))
    err = relative(surface.evaluate_grid(u, v).reshape(-1, 3), theirs)
    t_geomdl = best_time(lambda: g.evaluate_list(pts), repeat=2)
    t_grid = best_time(lambda: surface.evaluate_grid(u, v), repeat=7, number=20)
    ratio = t_geomdl / t_grid
    print(f"  evaluate_grid 100 x 100, bicubic rational 10 x 10: {t_grid * 1e3:.3f} ms, geomdl "
          f"{t_geomdl * 1e3:.0f} ms, {ratio:.0f}x  {verdict('evaluate_grid', ratio, EVAL_RATIO)}"
          f"  {check('evaluate_grid', err, 1e-9)}")


def geomdl_surface_costs(surface: NurbsSurface, uv: np.ndarray
                         ) -> tuple[list[float], list[np.ndarray]]:
    """Seconds per point of geomdl: evaluate_list, derivatives order 0, 1, 2; and results."""
    g = surface.to_geomdl()
    pts = [tuple(p) for p in uv.tolist()]
    costs = [best_time(lambda: g.evaluate_list(pts), repeat=3, number=1) / len(pts)]
    refs = [np.array(g.evaluate_list(pts))]
    few = pts[: len(pts) // 2]
    for order in (0, 1, 2):
        costs.append(best_time(lambda o=order: [g.derivatives(u, v, o) for u, v in few],
                               repeat=3, number=1) / len(few))
        refs.append(np.array([g.derivatives(u, v, order) for u, v in few]))
    return costs, refs


def bench_surface(name: str, surface: NurbsSurface) -> None:
    uv_ref = random_uv(surface, GEOMDL_POINTS, 7)
    costs, refs = geomdl_surface_costs(surface, uv_ref)
    # accuracy against geomdl on the same points
    err = relative(surface.evaluate(uv_ref), refs[0])
    ours = surface.derivatives(uv_ref[: GEOMDL_POINTS // 2], 2)
    for order in (0, 1, 2):
        ref = refs[order + 1]
        for i in range(order + 1):
            for j in range(order + 1 - i):
                err = max(err, relative(ours[:, i, j], ref[:, i, j]))
    print(f"  {name}: geomdl evaluate_list {costs[0] * 1e6:.1f} us/point, derivatives "
          f"{costs[1] * 1e6:.0f} / {costs[2] * 1e6:.0f} / {costs[3] * 1e6:.0f} us/point "
          f"(order 0 / 1 / 2); gridkit vs geomdl {check(name, err, 1e-9)} (relative)")
    print(f"    {'points':>7} {'call':<17} {'gridkit ms':>10} {'geomdl ms':>10} {'ratio':>7}")
    for count in (1_700, 10_000, 100_000):
        uv = random_uv(surface, count, count)
        surface.evaluate(uv[:10])  # the patches are built on first use, once per surface
        calls = [("evaluate", lambda uv=uv: surface.evaluate(uv), costs[0])]
        for order in (0, 1, 2):
            calls.append((f"derivatives({order})",
                          lambda uv=uv, o=order: surface.derivatives(uv, o), costs[order + 1]))
        for label, func, cost in calls:
            t = best_time(func, repeat=15 if count < 100_000 else 7)
            ratio = cost * count / t
            print(f"    {count:>7} {label:<17} {t * 1e3:>10.3f} {cost * count * 1e3:>10.1f} "
                  f"{ratio:>6.0f}x  {verdict(f'{name} {label} {count}', ratio, EVAL_RATIO)}")


def bench_curve(name: str, curve: NurbsCurve) -> None:
    g = curve.to_geomdl()
    t0, t1 = curve.domain
    t_ref = np.random.default_rng(3).uniform(t0, t1, GEOMDL_POINTS)
    ts = t_ref.tolist()
    costs = [best_time(lambda: g.evaluate_list(ts), repeat=3, number=1) / len(ts)]
    err = relative(curve.evaluate(t_ref), np.array(g.evaluate_list(ts)))
    for order in (0, 1, 2):
        costs.append(best_time(lambda o=order: [g.derivatives(x, o) for x in ts[:500]],
                               repeat=3, number=1) / 500)
        ref = np.array([g.derivatives(x, order) for x in ts[:500]])
        err = max(err, relative(curve.derivatives(t_ref[:500], order), ref))
    print(f"  {name}: geomdl {costs[0] * 1e6:.1f} us/point (evaluate_list); gridkit vs geomdl "
          f"{check(name, err, 1e-9)}")
    for count in (1_700, 100_000):
        t = np.random.default_rng(count).uniform(t0, t1, count)
        curve.evaluate(t[:10])
        calls = [("evaluate", lambda t=t: curve.evaluate(t), costs[0])]
        for order in (0, 1, 2):
            calls.append((f"derivatives({order})", lambda t=t, o=order: curve.derivatives(t, o),
                          costs[order + 1]))
        for label, func, cost in calls:
            sec = best_time(func, repeat=15 if count < 100_000 else 7)
            ratio = cost * count / sec
            print(f"    {count:>7} {label:<17} {sec * 1e3:>10.3f} {cost * count * 1e3:>10.1f} "
                  f"{ratio:>6.0f}x  {verdict(f'{name} {label} {count}', ratio, EVAL_RATIO)}")


def bench_moving(surface: NurbsSurface) -> None:
    """derivatives(uv, 1) at points that move a little between calls (a solver's loop)."""
    g = surface.to_geomdl()
    probe = random_uv(surface, 500, 11).tolist()
    cost = best_time(lambda: [g.derivatives(u, v, 1) for u, v in probe], repeat=3,
                     number=1) / 500
    (u0, u1), (v0, v1) = surface.domain
    lo, hi = np.array([u0, v0]), np.array([u1, v1])
    print("  repeated derivatives(uv, 1) at moving points (a solver iteration each call; "
          "the points move by ~1 cm between calls, moved outside the timing):")
    for count in (1_700, 100_000):
        rng = np.random.default_rng(count)
        uv = random_uv(surface, count, 5)
        frames = []
        for _ in range(8):
            uv = np.clip(uv + rng.normal(scale=0.01, size=uv.shape), lo, hi)
            frames.append(uv)
        state = {"i": 0}

        def iteration(state=state, frames=frames) -> None:
            surface.derivatives(frames[state["i"] % 8], 1)
            state["i"] += 1

        sec = best_time(iteration, repeat=15 if count < 100_000 else 7)
        print(f"    {count:>7} points: {sec * 1e3:8.3f} ms per call; geomdl "
              f"{cost * count * 1e3:9.1f} ms ({cost * count / sec:.0f}x)")


# ---------------------------------------------------------------------------- closest points
def newton_geomdl(g, target: np.ndarray, uv: np.ndarray, iterations: int = 8) -> np.ndarray:
    """The naive approach: plain Newton per point on geomdl's derivatives (no safeguards)."""
    out = uv.copy()
    for k in range(target.shape[0]):
        u, v = out[k]
        for _ in range(iterations):
            d = np.array(g.derivatives(u, v, 2))
            r = d[0, 0] - target[k]
            su, sv = d[1, 0], d[0, 1]
            grad = np.array([su @ r, sv @ r])
            hess = np.array([[su @ su + d[2, 0] @ r, su @ sv + d[1, 1] @ r],
                             [su @ sv + d[1, 1] @ r, sv @ sv + d[0, 2] @ r]])
            du, dv = np.linalg.solve(hess, -grad)
            u, v = u + du, v + dv
            if abs(du) + abs(dv) < 1e-12:
                break
        out[k] = u, v
    return out


def closest_queries(surface: NurbsSurface, count: int = 10_000, seed: int = 21
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    """``count`` points within 0.5 m of the surface along its normal: ``(xyz, uv of their
    feet, offsets (the exact distances' signs and sizes), the generator for more)``."""
    rng = np.random.default_rng(seed)
    uv_true = random_uv(surface, count, seed)
    (u0, u1), (v0, v1) = surface.domain
    margin = 0.5
    uv_true = np.clip(uv_true, [u0 + margin, v0 + margin], [u1 - margin, v1 - margin])
    d = surface.derivatives(uv_true, 1)
    normal = np.cross(d[:, 1, 0], d[:, 0, 1])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offset = rng.uniform(-0.5, 0.5, count)
    return d[:, 0, 0] + offset[:, None] * normal, uv_true, offset, rng


def bench_closest(surface: NurbsSurface) -> None:
    count = 10_000
    xyz, uv_true, offset, rng = closest_queries(surface, count)
    # warm starts as a tracking solver has them: the last answer, the point having moved
    # by up to 1 cm (uv of the British Museum surface are plan metres); also 5 cm and a
    # bad seed 2 m off, reported without target
    uv0 = uv_true + rng.uniform(-0.01, 0.01, uv_true.shape)
    uv5 = uv_true + rng.uniform(-0.05, 0.05, uv_true.shape)
    bad = uv_true + rng.uniform(-2.0, 2.0, uv_true.shape)
    surface.closest_points(xyz[:10])  # builds the sample grid and its KD-tree, once
    uv_c, _, dist_c = surface.closest_points(xyz)
    uv_w, _, dist_w = surface.closest_points(xyz, uv0)
    exact = np.abs(offset)  # the surface is smooth and gently curved at 0.5 m
    _, _, dist_b = surface.closest_points(xyz, bad)
    err = max(float(np.max(np.abs(dist_c - exact))), float(np.max(np.abs(dist_w - exact))),
              float(np.max(np.abs(dist_b - exact))))
    print(f"  British Museum surface, {count} points within 0.5 m of it along the normal "
          f"(|offset| is the exact distance): cold, warm and from the bad seed "
          f"{check('BM closest points', err, 1e-9)} m")
    g = surface.to_geomdl()
    few = 200
    naive = best_time(lambda: newton_geomdl(g, xyz[:few], uv0[:few]), repeat=1) / few
    for label, func, target in (
            ("cold (no uv0)", lambda: surface.closest_points(xyz), COLD_RATE),
            ("warm, 1 cm", lambda: surface.closest_points(xyz, uv0), WARM_RATE),
            ("warm, 5 cm", lambda: surface.closest_points(xyz, uv5), None),
            ("warm, 2 m off", lambda: surface.closest_points(xyz, bad), None),
            ("warm 1 cm+verify", lambda: surface.closest_points(xyz, uv0, verify=True),
             COLD_RATE)):
        sec = best_time(func, repeat=9)
        rate = count / sec
        line = (f"    {label:<16} {sec * 1e3:8.2f} ms  {rate / 1e3:8.0f} k points/s  "
                f"{naive / (sec / count):6.0f}x the geomdl Newton loop")
        if target is not None:
            line += f"  {verdict(f'closest points {label}', rate, target)}"
        print(line)
    sec = best_time(lambda: surface.project_step(xyz, uv0), repeat=9)
    print(f"    project_step     {sec * 1e3:8.2f} ms  {count / sec / 1e3:8.0f} k points/s  "
          f"{naive / 8 / (sec / count):6.0f}x one geomdl Newton step")
    print(f"    naive geomdl Newton loop: {naive * 1e6:.0f} us/point ({1 / naive:.0f} points/s)")


def bench_sphere() -> None:
    center, radius = np.array([1.0, -2.0, 0.5]), 2.5
    sphere = NurbsSurface.sphere(center, radius)
    rng = np.random.default_rng(5)
    direction = rng.normal(size=(10_000, 3))
    direction[:500, :2] *= 1e-3  # close to the axis: closest points near the poles
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    query = center + direction * (radius * rng.uniform(0.05, 3.0, 10_000))[:, None]
    exact = np.abs(np.linalg.norm(query - center, axis=1) - radius)
    _, _, cold = sphere.closest_points(query)
    uv, _, _ = sphere.closest_points(query)
    start = np.clip(uv + rng.uniform(-0.02, 0.02, uv.shape), 0, 1)
    _, _, warm = sphere.closest_points(query, start)
    sec = best_time(lambda: sphere.closest_points(query), repeat=3)
    err_c, err_w = float(np.max(np.abs(cold - exact))), float(np.max(np.abs(warm - exact)))
    print(f"  exact rational sphere (R = {radius} m), 10000 points at 0.05 R .. 3 R, 500 "
          f"near the poles: cold {check('sphere cold', err_c, SPHERE_TOLERANCE)} m, warm "
          f"{check('sphere warm', err_w, SPHERE_TOLERANCE)} m (target {SPHERE_TOLERANCE:.0e}); "
          f"cold {10_000 / sec / 1e3:.0f} k points/s")


def bench_loops(trimmed) -> None:
    from scipy.spatial import cKDTree

    surface = trimmed.surface
    rng = np.random.default_rng(8)
    print("  British Museum trimming loops in 3D (closest_points_on_surface_curve), 2000 "
          "points within ~0.5 m:")
    for index, loop in enumerate(trimmed.loops):
        t0, t1 = loop.domain
        dense = cKDTree(surface.evaluate(loop.evaluate(np.linspace(t0, t1, 200_000))))
        t_true = rng.uniform(t0, t1, 2000)
        xyz = surface.evaluate(loop.evaluate(t_true)) + rng.normal(scale=0.3, size=(2000, 3))
        brute, _ = dense.query(xyz)
        _, _, cold = closest_points_on_surface_curve(surface, loop, xyz)
        _, _, warm = closest_points_on_surface_curve(surface, loop, xyz, t_true, verify=True)
        spacing = float(np.max(np.linalg.norm(np.diff(dense.data, axis=0), axis=1)))
        worse = float(np.max(np.maximum(cold, warm) - brute))
        t_cold = best_time(lambda loop=loop, xyz=xyz: closest_points_on_surface_curve(
            surface, loop, xyz))
        t_warm = best_time(lambda loop=loop, xyz=xyz, t=t_true: closest_points_on_surface_curve(
            surface, loop, xyz, t))
        brute_sec = best_time(lambda dense=dense, xyz=xyz: dense.query(xyz), repeat=3)
        kind = "outer" if index == 0 else f"hole {index}"
        print(f"    loop {index} ({kind}, degree {loop.degree}, {loop.count} control points): "
              f"cold {t_cold * 1e3:.1f} ms, warm {t_warm * 1e3:.1f} ms "
              f"({2000 / t_warm / 1e3:.0f} k points/s), brute-force KD query alone "
              f"{brute_sec * 1e3:.1f} ms; worse than brute force by at most {worse:.1e} m "
              f"(brute-force sample spacing {spacing:.1e} m)")
        if worse > spacing:
            accuracy_failures.append(f"loop {index}: {worse:.1e} m worse than brute force")


def main() -> int:
    case = load_case(CASE)
    bm = case.trimmed.surface
    print("gridkit.nurbs kernel (one run; best of several timings each)")
    print("0. tensor grid against geomdl, target >= 300x")
    bench_grid()
    print("1. scattered evaluation against geomdl, target >= 300x")
    bench_surface("British Museum (bicubic, 95 x 119, non-rational)", bm)
    bench_surface("sphere (biquadratic, rational)", NurbsSurface.sphere((0, 0, 0), 1.0))
    print("  curves:")
    loops = case.trimmed.loops
    for name, curve in (("cubic rational space curve, 20 control points", cubic_curve()),
                        ("BM outer loop (degree 1 polyline)", loops[0]),
                        ("BM hole (rational circle)", loops[1])):
        bench_curve(name, curve)
    print("2. a solver's loop")
    bench_moving(bm)
    print("3. closest points on a surface")
    bench_closest(bm)
    bench_sphere()
    print("4. closest points on trimming loops")
    bench_loops(case.trimmed)
    met = sum(ok for _, ok in results)
    print(f"timing targets met: {met} / {len(results)}")
    for name, ok in results:
        if not ok:
            print(f"  missed: {name}")
    if accuracy_failures:
        print("ACCURACY FAILURES:\n  " + "\n  ".join(accuracy_failures))
        return 1
    print("accuracy checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
