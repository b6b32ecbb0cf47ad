"""The validity campaign: random roofs through generate and relax, checked by the contract.

    .venv/bin/python scripts/validity_campaign.py [--seeds 0:200] [--relax fair|none|both]
        [--paired] [--out results.jsonl]

For every seed, :func:`roofs.random_roof` (tests/roofs.py) makes a roof; the script generates
its grid, checks it with :func:`gridkit.metrics.validity`, relaxes it (the fair method, and or
the particle spring) and checks again. Each run is one of: ``valid`` (every grid checked meets
the contract), ``invalid`` (a grid came back that breaks it: the kinds are counted), ``refused``
(a GridkitError: the message is kept, folds counted apart) or ``crash`` (any other exception).
A table of the counts is printed; ``--out`` writes one JSON line per run.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
import traceback
import warnings
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from roofs import random_roof  # noqa: E402

from gridkit.errors import GridkitError  # noqa: E402
from gridkit.generation import generate  # noqa: E402
from gridkit.metrics import validity  # noqa: E402
from gridkit.relaxation import relax  # noqa: E402


def run(seed: int, methods: list[str], rational: str | None = None) -> dict:
    """One run; ``rational`` given: the seed's knobs, all given, with that surface kind (the
    same design, polynomial or rational)."""
    out: dict = {"seed": seed}
    started = time.perf_counter()
    try:
        roof = random_roof(seed)
        if rational is not None:
            accepted = inspect.signature(random_roof).parameters
            knobs = {k: v for k, v in roof.knobs.items() if k in accepted and k != "seed"}
            roof = random_roof(seed, **{**knobs, "rational": rational})
    except GridkitError as exc:  # the random roof itself is invalid input: skip
        return {"seed": seed, "status": "skipped", "message": str(exc)}
    out["knobs"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in roof.knobs.items()}
    caught: list[str] = []
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            grid = generate(roof.trimmed, list(roof.guides), roof.rod_length, roof.pattern)
            caught += [f"{type(w.message).__name__}: {w.message}" for w in seen]
        out["nodes"] = grid.n_nodes
        checks = {"generated": validity(grid, roof.trimmed)}
        for method in methods:
            with warnings.catch_warnings(record=True) as seen:
                warnings.simplefilter("always")
                relaxed = relax(grid, roof.trimmed, method=method)
                caught += [f"{type(w.message).__name__}: {w.message}" for w in seen]
            checks[method] = validity(relaxed, roof.trimmed)
    except GridkitError as exc:
        out.update(status="refused", message=f"{type(exc).__name__}: {exc}")
    except Exception as exc:  # noqa: BLE001 - a crash is what the campaign looks for
        out.update(status="crash", message=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc())
    else:
        out["checks"] = {k: {"valid": v.valid, "counts": {a: b for a, b in v.counts.items() if b},
                             "first": [x.message for x in v.violations[:3]]}
                         for k, v in checks.items()}
        out["status"] = "valid" if all(v.valid for v in checks.values()) else "invalid"
    out["warnings"] = caught
    out["seconds"] = round(time.perf_counter() - started, 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0:200", help="a:b (range) or a,b,c")
    parser.add_argument("--relax", default="fair", choices=["fair", "particle_spring", "both",
                                                            "none"])
    parser.add_argument("--paired", action="store_true",
                        help="each seed's knobs three times: polynomial, weights, reparam")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    if ":" in args.seeds:
        a, b = (int(x) for x in args.seeds.split(":"))
        seeds = list(range(a, b))
    else:
        seeds = [int(x) for x in args.seeds.split(",")]
    methods = {"fair": ["fair"], "particle_spring": ["particle_spring"],
               "both": ["fair", "particle_spring"], "none": []}[args.relax]
    results = []
    sink = open(args.out, "w") if args.out else None  # noqa: SIM115
    kinds = ["", "weights", "reparam"] if args.paired else [None]
    for seed, rational in ((s, k) for s in seeds for k in kinds):
        r = run(seed, methods, rational)
        results.append(r)
        if sink:
            sink.write(json.dumps(r) + "\n")
            sink.flush()
        status = r["status"]
        detail = r.get("message", "")[:110] if status in ("refused", "crash") else (
            "; ".join(f"{k}: {v['counts']}" for k, v in r.get("checks", {}).items()
                      if not v["valid"]))
        kind = r.get("knobs", {}).get("rational", "?") or "poly"
        print(f"{seed:5d} {kind:7s} {status:8s} {r.get('seconds', 0):6.2f}s {detail}",
              flush=True)
    status = Counter(r["status"] for r in results)
    print("\nruns:", dict(status))
    for stage in ["generated", *methods]:
        kinds: Counter = Counter()
        bad = 0
        for r in results:
            check = r.get("checks", {}).get(stage)
            if check and not check["valid"]:
                bad += 1
                kinds.update(check["counts"].keys())
        print(f"{stage}: {bad} invalid grids; by kind: {dict(kinds)}")
    folds = sum(1 for r in results if r["status"] == "refused" and "fold" in r["message"])
    groups = {}
    for kind in ("", "weights", "reparam"):
        groups[kind or "polynomial"] = [r for r in results
                                        if r.get("knobs", {}).get("rational", None) == kind]
    for name, group in groups.items():
        ref = sum(1 for r in group if r["status"] == "refused")
        print(f"{name}: {len(group)} runs, {ref} refused "
              f"({100 * ref / max(len(group), 1):.1f}%)")
    print(f"fold refusals: {folds}")
    if sink:
        sink.close()


if __name__ == "__main__":
    main()
