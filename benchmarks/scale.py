"""Scale: the stadium at about 10k, 100k and 1M nodes, stage by stage, time and peak memory.

Each size runs in a fresh process (so its peak memory is its own): ``generate`` (flattening
included), ``relax`` (the fair default, to convergence), ``measure``, and the writes of
``grid.json`` and ``grid.step`` (``exchange.write``, atomic). Printed per size and stage: the
wall seconds, the process's CPU seconds (all its threads: on a machine shared with other work
the wall time is the CPU time stretched by the waiting, so the CPU time is the steadier
figure), the process's peak resident memory after the stage, and, between sizes, the growth
exponent of each stage's time against ``n log n``'s; with each size, the load average when it
started. The issue's targets: the ~1M-node run
whole under 5 minutes within 8 GB, and no stage growing worse than ``n log n``.

A stage is skipped (and the run's total reported as over the budget) once the run has used
``--budget`` seconds (default 900), so a miss is measured without waiting for it to end.

Run: ``.venv/bin/python benchmarks/scale.py [--rods 1.5 0.48 0.151] [--budget 900]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "case_studies" / "stadium" / "stadium.toml"
#: rod lengths giving about 10k, 100k and 1M nodes on the stadium (n ~ 22,800 / l^2)
RODS = (1.5, 0.48, 0.151)
STAGES = ("generate", "relax", "measure", "json", "step")
TOTAL_TARGET_S = 300.0
MEMORY_TARGET_GB = 8.0


def _child(rod: float, budget: float) -> None:
    """One size in this process: print one JSON line per stage."""
    import resource
    import warnings

    import numpy as np

    from gridkit import exchange
    from gridkit.cases import load_case
    from gridkit.generation import generate
    from gridkit.guides import GuideSmoothingWarning
    from gridkit.metrics import measure
    from gridkit.relaxation import relax

    def peak_gb() -> float:
        # ru_maxrss is in KiB on Linux; GB here are 1e9 bytes, as the 8 GB target's
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9

    case = load_case(CASE)
    start = time.perf_counter()
    state: dict = {}
    out = Path(tempfile.mkdtemp(prefix="gridkit-scale-"))

    def stage(name: str, run) -> None:
        if time.perf_counter() - start > budget:
            print(json.dumps({"stage": name, "skipped": True}), flush=True)
            return
        t, cpu = time.perf_counter(), time.process_time()
        extra = run()
        row = {"stage": name, "seconds": time.perf_counter() - t,
               "cpu_s": time.process_time() - cpu, "peak_gb": peak_gb()}
        row.update(extra or {})
        print(json.dumps(row), flush=True)

    def do_generate() -> dict:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuideSmoothingWarning)
            state["grid"] = generate(case.trimmed, case.guides, rod, case.pattern,
                                     max_nodes=5_000_000)
        return {"nodes": state["grid"].n_nodes, "members": state["grid"].n_edges}

    def do_relax() -> dict:
        state["relaxed"] = relax(state["grid"], case.trimmed)
        report = state["relaxed"].report
        return {"iterations": report.iterations, "converged": bool(report.converged),
                "cg_iterations": int(np.sum(report.history["cg_iterations"]))}

    def do_measure() -> dict:
        metrics = measure(state.get("relaxed", state["grid"]), case.trimmed)
        return {"delta": metrics["delta"]}

    def do_write(suffix: str) -> dict:
        grid = state.get("relaxed", state["grid"])
        path = out / f"grid.{suffix}"
        exchange.write(grid, path, surface=case.trimmed if suffix == "step" else None)
        size = path.stat().st_size / 1e6
        path.unlink()
        return {"megabytes": size}

    stage("generate", do_generate)
    stage("relax", do_relax)
    stage("measure", do_measure)
    stage("json", lambda: do_write("json"))
    stage("step", lambda: do_write("step"))
    out.rmdir()


def run_size(rod: float, budget: float) -> dict[str, dict]:
    """The stage rows of one size, from a child process."""
    proc = subprocess.run([sys.executable, __file__, "--child", str(rod), "--budget",
                           str(budget)], capture_output=True, text=True, check=False)
    rows = {}
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            row = json.loads(line)
            rows[row["stage"]] = row
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no message)"]
        rows["error"] = {"message": tail[0]}
    return rows


def growth(n0: int, s0: float, n1: int, s1: float) -> tuple[float, float]:
    """(exponent of the time's growth from n0 to n1 nodes, that of n log n)."""
    exponent = math.log(s1 / s0) / math.log(n1 / n0)
    nlogn = math.log((n1 * math.log(n1)) / (n0 * math.log(n0))) / math.log(n1 / n0)
    return exponent, nlogn


def measure_scale(rods: tuple[float, ...] = RODS, budget: float = 900.0,
                  echo: bool = True) -> list[dict]:
    """Run every size; return one dict per size: ``rod``, ``nodes``, ``stages`` (the rows),
    ``load`` (the load average, 1, 5 and 15 minutes, as the size started)."""
    sizes = []
    for rod in rods:
        load = os.getloadavg()
        rows = run_size(rod, budget)
        nodes = rows.get("generate", {}).get("nodes", 0)
        sizes.append({"rod": rod, "nodes": nodes, "stages": rows, "load": load})
        if echo:
            print_size(sizes[-1])
    return sizes


def print_size(size: dict) -> None:
    rows = size["stages"]
    load = ", ".join(f"{x:.2f}" for x in size["load"])
    print(f"stadium at l = {size['rod']} m: {size['nodes']} nodes (load average {load})")
    total, cpu, complete = 0.0, 0.0, True
    for name in STAGES:
        row = rows.get(name)
        if row is None or row.get("skipped"):
            print(f"  {name:<9} {'skipped (budget)' if row else 'not run'}")
            complete = False
            continue
        total += row["seconds"]
        cpu += row["cpu_s"]
        extra = {k: v for k, v in row.items()
                 if k not in ("stage", "seconds", "cpu_s", "peak_gb")}
        note = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in extra.items())
        print(f"  {name:<9} {row['seconds']:8.2f} s  (cpu {row['cpu_s']:8.2f} s)   peak "
              f"{row['peak_gb']:5.2f} GB   {note}")
    if "error" in rows:
        print(f"  failed: {rows['error']['message']}")
    size["total"] = total if complete else math.inf
    size["cpu"] = cpu if complete else math.inf
    size["peak_gb"] = max((r.get("peak_gb", 0.0) for r in rows.values()), default=0.0)
    shown = f"{total:.1f} s (cpu {cpu:.1f} s)" if complete else "over the budget"
    print(f"  total {shown}, peak "
          f"{size['peak_gb']:.2f} GB")


def print_growth(sizes: list[dict], key: str = "seconds") -> list[tuple[str, float, float]]:
    """Each stage's growth exponent between consecutive sizes against n log n's, of its wall
    time (``key="seconds"``), its CPU time (``"cpu_s"``) or the process's peak memory after
    it (``"peak_gb"``); returns
    (stage, worst exponent, n log n exponent) per stage measured at two sizes or more."""
    out = []
    what = {"seconds": "time", "cpu_s": "CPU time"}.get(key, "peak memory after it")
    print(f"growth of each stage's {what} (exponent p of n^p between sizes; n log n in "
          "brackets)")
    for name in STAGES:
        parts, worst, ref = [], -math.inf, 0.0
        for a, b in zip(sizes, sizes[1:], strict=False):
            ra, rb = a["stages"].get(name, {}), b["stages"].get(name, {})
            if "seconds" not in ra or "seconds" not in rb:
                continue
            p, q = growth(a["nodes"], ra[key], b["nodes"], rb[key])
            parts.append(f"{a['nodes'] // 1000}k->{b['nodes'] // 1000}k: n^{p:.2f} "
                         f"(n^{q:.2f})")
            if p - q > worst - ref:
                worst, ref = p, q
        if parts:
            print(f"  {name:<9} " + ", ".join(parts))
            out.append((name, worst, ref))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rods", type=float, nargs="+", default=list(RODS))
    parser.add_argument("--budget", type=float, default=900.0)
    parser.add_argument("--child", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        _child(args.child, args.budget)
        return 0
    sizes = measure_scale(tuple(args.rods), args.budget)
    print_growth(sizes)
    print_growth(sizes, "cpu_s")
    print_growth(sizes, "peak_gb")
    big = sizes[-1]
    ok = big["total"] < TOTAL_TARGET_S and big["peak_gb"] < MEMORY_TARGET_GB
    shown = (f"{big['total']:.0f} s (cpu {big['cpu']:.0f} s)" if math.isfinite(big["total"])
             else "over the budget")
    print(f"{big['nodes']} nodes end to end: {shown} "
          f"(target {TOTAL_TARGET_S:.0f} s), peak {big['peak_gb']:.2f} GB (target "
          f"{MEMORY_TARGET_GB:.0f} GB): {'met' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
