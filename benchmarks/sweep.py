"""Benchmark of gridkit.sweep: throughput on 2 Dask worker processes, interruption and resume.

The sweep is case_studies/british_museum/case1_random.sweep.toml: 100 variants of British
Museum case 1 drawn from 1500 combinations (rod length 4-6 m, rotation of both guides, bend of
guide 1, fairness weight).

1. Baseline: the 100 variants run one after the other with ``gridkit run`` (``cli.main`` in
   this process, so no interpreter start-up is counted against it), each on the variant's own
   case file.
2. The sweep on a new ``LocalCluster`` of 2 worker processes (one thread each), cluster
   start-up included. Target: at least 1.7x the baseline's throughput.
3. The same sweep interrupted half way (a Ctrl-C after 50 finished variants), then run again on
   a new cluster, as a user would: every variant must be present once, none of the finished
   ones recomputed, and every output byte-equal to the one-by-one ``gridkit run``.

Both timings are measured in the same run, on the same machine; the ratio is what counts.

Run: ``.venv/bin/python benchmarks/sweep.py``
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from gridkit._toml import dumps  # noqa: E402
from gridkit.cli import main  # noqa: E402
from gridkit.exploration import load_sweep, sweep, variant_dir  # noqa: E402

SWEEP = ROOT / "case_studies/british_museum/case1_random.sweep.toml"
OUTPUTS = ("grid.json", "grid_unrelaxed.json", "metrics.json", "nodes.csv", "members.csv")
TARGET = 1.7


def one_by_one(spec, root: Path) -> float:
    """Every variant through ``gridkit run`` on its own case file; seconds."""
    cases = root / "cases"
    cases.mkdir(parents=True)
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
        serial = one_by_one(spec, root / "serial")
        print(f"  one by one (gridkit run)      {serial:7.1f} s   {n / serial:5.2f} variants/s")

        started = time.perf_counter()
        table = sweep(spec, root / "sweep", workers=2)
        parallel = time.perf_counter() - started
        ratio = serial / parallel
        ok_parallel = ratio >= TARGET and (table["status"] == "ok").all()
        print(f"  sweep, 2 worker processes     {parallel:7.1f} s   {n / parallel:5.2f} "
              f"variants/s   {ratio:.2f}x (target {TARGET}x): "
              f"{'ok' if ok_parallel else 'MISSED'}")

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
