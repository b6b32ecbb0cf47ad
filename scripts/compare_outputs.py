"""Run every case study at two git refs and compare the outputs byte for byte.

Usage::

    .venv/bin/python scripts/compare_outputs.py REF_A REF_B [--exports] [--keep DIR]

For each ref a temporary git worktree is checked out (``git worktree add --detach``), and
``gridkit run CASE --out DIR --quiet`` runs for every ``case_studies/**/*.toml`` of that ref,
with the ref's own ``gridkit`` first on ``PYTHONPATH`` (this script checks that the ref's code is
the one imported) and the dependencies of the interpreter running this script. Then every output
file of A is compared with the file of the same name of B, byte for byte; the two sets of file
names must be the same too.

What is not compared, and why:

- ``grid.html``: plotly gives the figure's ``<div>`` a random id (``uuid4``) on every call, so two
  runs of the *same* code differ there. Each such id is replaced by ``<uuid>`` before comparing;
  every other byte of the page is compared.
- ``metrics.json``: timing fields, if it had any (a top-level ``"timings"`` key, or keys ending
  in ``"_seconds"``), would be dropped; today it has none, so it is compared byte for byte.

With ``--exports``, each ref also writes every case's final grid through
``gridkit.exchange.write`` to ``.json``, ``.csv``, ``.obj`` and ``.stl`` (formats that hold no
time stamp or random id) and those files are compared the same way.

Exit status: 0 when everything is identical, 1 when something differs (each difference is
listed), 2 for bad arguments or a failed run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

_UUID = re.compile(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")
_EXPORT_SUFFIXES = (".json", ".csv", ".obj", ".stl")
_EXPORT_SNIPPET = """
import sys
from pathlib import Path
from gridkit.grid import Grid
from gridkit import exchange
run = Path(sys.argv[1])
for source in sorted(run.rglob("grid.json")):
    grid = Grid.from_json(source.read_text())
    target = source.parent / "exports"
    target.mkdir()
    for suffix in sys.argv[2:]:
        exchange.write(grid, target / ("grid" + suffix))
"""


def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"compare_outputs: git {' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout.strip()


def _run_ref(repo: Path, ref: str, work: Path, exports: bool) -> Path:
    """Check ``ref`` out into ``work/src`` and run every case study into ``work/out``."""
    commit = _git(repo, "rev-parse", "--verify", f"{ref}^{{commit}}")
    src, out = work / "src", work / "out"
    _git(repo, "worktree", "add", "--detach", "--quiet", str(src), commit)
    env = dict(os.environ, PYTHONPATH=str(src))
    where = subprocess.run([sys.executable, "-c", "import gridkit; print(gridkit.__file__)"],
                           env=env, capture_output=True, text=True, cwd=src)
    if Path(where.stdout.strip()).resolve().parent != (src / "gridkit").resolve():
        raise SystemExit(f"compare_outputs: {ref}: imported gridkit from "
                         f"{where.stdout.strip() or where.stderr.strip()}, not from {src}")
    cases = sorted(p for p in (src / "case_studies").rglob("*.toml")
                   if not p.name.endswith(".sweep.toml"))   # sweep files are not case files
    if not cases:
        raise SystemExit(f"compare_outputs: {ref}: no case files under case_studies/")
    for case in cases:
        rel = case.relative_to(src / "case_studies").with_suffix("")
        done = subprocess.run([sys.executable, "-m", "gridkit.cli", "run", str(case), "--out",
                               str(out / rel), "--quiet"], env=env, cwd=src,
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"compare_outputs: {ref}: gridkit run {rel}.toml failed "
                             f"(exit {done.returncode}): {done.stderr.strip()}")
        print(f"{ref}: ran {rel}.toml", file=sys.stderr)
    if exports:
        done = subprocess.run([sys.executable, "-c", _EXPORT_SNIPPET, str(out),
                               *_EXPORT_SUFFIXES], env=env, cwd=src, capture_output=True,
                              text=True)
        if done.returncode != 0:
            raise SystemExit(f"compare_outputs: {ref}: exports failed: {done.stderr.strip()}")
    return out


def _normalised(path: Path) -> bytes:
    data = path.read_bytes()
    if path.name == "grid.html":
        return _UUID.sub(b"<uuid>", data)
    if path.name == "metrics.json":
        metrics = json.loads(data)
        timed = [k for k in metrics if k == "timings" or k.endswith("_seconds")]
        if timed:
            for key in timed:
                del metrics[key]
            return json.dumps(metrics, indent=2).encode()
    return data


def compare(a: Path, b: Path) -> list[str]:
    """Differences between the output trees ``a`` and ``b`` (empty when identical)."""
    files_a = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    files_b = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    problems = [f"only in A: {p}" for p in sorted(files_a - files_b)]
    problems += [f"only in B: {p}" for p in sorted(files_b - files_a)]
    for rel in sorted(files_a & files_b):
        if _normalised(a / rel) != _normalised(b / rel):
            problems.append(f"differs: {rel}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("ref_a")
    parser.add_argument("ref_b")
    parser.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1],
                        help="the git repository (default: the one holding this script)")
    parser.add_argument("--exports", action="store_true",
                        help="also compare exchange.write outputs (" +
                        ", ".join(_EXPORT_SUFFIXES) + ")")
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the outputs in this directory (default: a temporary one)")
    args = parser.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="gridkit-compare-"))
    worktrees: list[Path] = []
    try:
        outs = []
        for label, ref in (("a", args.ref_a), ("b", args.ref_b)):
            work = base / label
            work.mkdir()
            worktrees.append(work / "src")
            outs.append(_run_ref(args.repo, ref, work, args.exports))
        problems = compare(*outs)
        count = sum(1 for p in outs[0].rglob("*") if p.is_file())
        if problems:
            print("\n".join(problems))
            print(f"{len(problems)} difference(s) between {args.ref_a} and {args.ref_b}")
            return 1
        print(f"identical: {count} output files of {args.ref_a} and {args.ref_b} "
              "(grid.html compared with plotly's random div ids masked)")
        return 0
    finally:
        for tree in worktrees:
            if tree.exists():
                _git(args.repo, "worktree", "remove", "--force", str(tree))
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            for label in ("a", "b"):
                if (base / label / "out").exists():
                    shutil.move(str(base / label / "out"), str(args.keep / label))
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
