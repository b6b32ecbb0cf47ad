"""Benchmark of gridkit.sweep: throughput on 2 Dask worker processes, interruption and resume.

The sweep is case_studies/british_museum/case1_random.sweep.toml: 100 variants of British
Museum case 1 drawn from 1500 combinations (rod length 4-6 m, rotation of both guides, bend of
guide 1, fairness weight).

1. Baseline: the 100 variants run one after the other with ``gridkit run`` (``cli.main`` in
   this process, so no interpreter start-up is counted against it), each on the variant's own
   case file.
2. The sweep on a ``LocalCluster`` of 2 worker processes (one thread each), its start-up
   included. Target: at least 1.7x the baseline's throughput.

   The machine is shared, and its load drifts over minutes; so the variants are taken in four
   batches of 25, each batch run one by one and then swept (the order swapped every other
   batch), and the ratio is of the totals: a slow minute costs both sides alike. The load
   average is printed before and after, and so is a control: a numpy kernel (arrays of 200k
   points: norms, sorts, gathers) run 8 times one after the other and on 2 processes, what
   the machine gives two processes of array code at that moment (about 2x on an idle 2-core
   machine; far less while other jobs share it).
3. The same sweep interrupted half way (a Ctrl-C after 50 finished variants), then run again on
   a new cluster, as a user would: every variant must be present once, none of the finished
   ones recomputed, and every output byte-equal to the one-by-one ``gridkit run``.

Both timings are measured in the same run, on the same machine; the ratio is what counts.

Run: ``.venv/bin/python benchmarks/sweep.py``
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from distributed import Client, LocalCluster  # noqa: E402

from gridkit._toml import dumps  # noqa: E402
from gridkit.cli import main  # noqa: E402
from gridkit.exploration import load_sweep, sweep, variant_dir  # noqa: E402

SWEEP = ROOT / "case_studies/british_museum/case1_random.sweep.toml"
OUTPUTS = ("grid.json", "grid_unrelaxed.json", "metrics.json", "nodes.csv", "members.csv")
TARGET = 1.7


def kernel(seed: int) -> float:
    """The control's array work: about a second of norms, sorts and gathers."""
    import numpy as np

    rng = np.random.default_rng(seed)
    points = rng.random((200_000, 3))
    total = 0.0
    for _ in range(60):
        norms = np.sqrt((points * points).sum(axis=1))
        order = np.argsort(norms)
        total += float(norms[order[:10]].sum())
        points = points[order] * 1.0000001
    return total


def control() -> float:
    """Speed-up of the kernel on 2 processes over one after the other, now."""
    import multiprocessing

    started = time.perf_counter()
    for seed in range(8):
        kernel(seed)
    serial = time.perf_counter() - started
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(kernel, [0, 1])
        started = time.perf_counter()
        pool.map(kernel, range(8), chunksize=1)
        parallel = time.perf_counter() - started
    return serial / parallel


def one_by_one(spec, root: Path) -> float:
    """Every variant through ``gridkit run`` on its own case file; seconds."""
    cases = root / "cases"
    cases.mkdir(parents=True, exist_ok=True)
    for v in spec.variants:  # the case files are written first, not timed
        (cases / f"{v.id}.toml").write_text(dumps(v.data), encoding="utf-8")
    started = time.perf_counter()
    for v in spec.variants:
        with contextlib.redirect_stderr(io.StringIO()):
            code = main(["run", str(cases / f"{v.id}.toml"), "--out", str(root / v.id),
                         "--quiet"])
        if code != 0:
            raise SystemExit(f"gridkit run failed on variant {v.id}")
    return time.perf_counter() - started


def main_() -> bool:
    spec = load_sweep(SWEEP)
    n = len(spec.variants)
    print(f"{spec.name}: {n} variants of {spec.combinations} combinations")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        print(f"  load average at the start: {os.getloadavg()[0]:.1f} (2 cores); control: "
              f"a numpy kernel on 2 processes {control():.2f}x")
        serial = parallel = 0.0
        tables = []
        started = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        parallel += time.perf_counter() - started
        try:
            batches = [spec.variants[i:i + 25] for i in range(0, n, 25)]
            for k, batch in enumerate(batches):
                part = dataclasses.replace(spec, variants=tuple(batch))

                def swept(part=part):
                    started = time.perf_counter()
                    tables.append(sweep(part, root / "sweep", client=client))
                    return time.perf_counter() - started

                def alone(part=part):
                    return one_by_one(part, root / "serial")

                first, second = (alone, swept) if k % 2 == 0 else (swept, alone)
                a, b = first(), second()
                serial += a if first is alone else b
                parallel += b if first is alone else a
        finally:
            started = time.perf_counter()
            client.close()
            cluster.close()
            parallel += time.perf_counter() - started
        ratio = serial / parallel
        ok_parallel = ratio >= TARGET and all((t["status"] == "ok").all() for t in tables)
        print(f"  one by one (gridkit run)      {serial:7.1f} s   {n / serial:5.2f} variants/s")
        print(f"  sweep, 2 worker processes     {parallel:7.1f} s   {n / parallel:5.2f} "
              f"variants/s   {ratio:.2f}x (target {TARGET}x): "
              f"{'ok' if ok_parallel else 'MISSED'}")
        print(f"  load average after: {os.getloadavg()[0]:.1f}; control: a numpy kernel on 2 "
              f"processes {control():.2f}x")

        out = root / "resumed"

        def interrupt(status):
            if status.computed == n // 2:
                raise KeyboardInterrupt

        started = time.perf_counter()
        try:
            sweep(spec, out, workers=2, progress=interrupt)
        except KeyboardInterrupt:
            pass
        first = time.perf_counter() - started
        kept = {p.parent.name: p.stat().st_mtime_ns
                for p in (out / "variants").glob("*/row.json")}
        started = time.perf_counter()
        resumed = sweep(spec, out, workers=2)
        second = time.perf_counter() - started
        untouched = all((variant_dir(out, vid) / "row.json").stat().st_mtime_ns == stamp
                        for vid, stamp in kept.items())
        once = resumed["id"].tolist() == [v.id for v in spec.variants]
        differing = [f"{v.id}/{name}" for v in spec.variants for name in OUTPUTS
                     if (variant_dir(out, v.id) / name).read_bytes()
                     != (root / "serial" / v.id / name).read_bytes()]
        ok_resume = (len(kept) == n // 2 and resumed.attrs["reused"] == len(kept)
                     and resumed.attrs["computed"] == n - len(kept) and untouched and once
                     and not differing)
        print(f"  interrupted after {len(kept)} variants ({first:.1f} s), resumed: "
              f"{resumed.attrs['reused']} reused, {resumed.attrs['computed']} computed "
              f"({second:.1f} s); finished rows rewritten: {0 if untouched else 'some'}; "
              f"every variant once: {once}; files differing from gridkit run: "
              f"{len(differing)} of {n * len(OUTPUTS)}: {'ok' if ok_resume else 'FAILED'}")
    print(f"sweep targets met: {int(ok_parallel) + int(ok_resume)} of 2")
    return ok_resume


if __name__ == "__main__":
    # a missed timing target is printed (these machines are shared); a wrong result fails
    sys.exit(0 if main_() else 1)
