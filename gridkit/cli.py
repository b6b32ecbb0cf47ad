"""The ``gridkit`` command.

::

    gridkit run CASE.toml --out DIR     run a case file, write grid.json, metrics.json, CSVs, HTML
    gridkit sweep SWEEP.toml --out DIR  run every variant of a sweep file on Dask (resumable)
    gridkit cases                       list the built-in surfaces and the case files
    gridkit formats                     list the file formats gridkit reads and writes
    gridkit demo [--out out]            run British Museum case 1 (triangle grid) into out/
    gridkit app CASE_OR_BUILTIN         serve the designer as a web app on localhost (Voila)

Exit codes: 0 success, 2 bad input (one line on stderr, nothing written), 1 internal failure,
3 a grid that breaks the validity contract (:func:`gridkit.metrics.validity`; every output is
written, metrics.json says where, stderr names the first spots) unless the case file sets
``[validity] accept_invalid = true``.
``--debug`` shows the traceback of any failure.
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, NoReturn

__all__ = ["DEMO_CASE", "SWEEP_SUFFIX", "case_study_dirs", "formats_table", "list_case_files",
           "list_sweep_files", "main"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
#: the final grid breaks the validity contract (and the case does not accept it)
EXIT_INVALID_GRID = 3

#: the case ``gridkit demo`` runs when case_studies/ is not next to the package (an installed
#: wheel); identical to case_studies/british_museum/case1_triangle.toml (a test checks)
DEMO_CASE: dict[str, Any] = {
    "name": "British Museum Great Court, case 1 (triangle)",
    "description": "case 1, the two diagonals (Fig 25); triangle grid at 2 m, relaxed",
    "surface": {"builtin": "british_museum"},
    "guides": [
        {"polyline": [[-36.625, -51.125], [36.625, 46.025]]},
        {"polyline": [[36.625, -51.125], [-36.625, 46.025]]},
    ],
    "grid": {"rod_length": 2.0, "pattern": "triangle"},
    "relax": {"enabled": True},
    "output": {"formats": ["json", "csv", "html"]},
}
DEMO_FILE = Path("british_museum") / "case1_triangle.toml"
#: how a sweep file's name ends (docs/sweep-format.md); every other ``*.toml`` is a case file
SWEEP_SUFFIX = ".sweep.toml"


def case_study_dirs() -> list[Path]:
    """Directories searched for case files: ``case_studies/`` beside the package (a source
    checkout or editable install) and ``./case_studies`` (if different)."""
    here = Path(__file__).resolve().parent.parent / "case_studies"
    found = []
    for d in (here, Path.cwd() / "case_studies"):
        if d.is_dir() and all(d.resolve() != f.resolve() for f in found):
            found.append(d)
    return found


def list_case_files(sweeps: bool = False) -> list[tuple[Path, str]]:
    """Every case file (``*.toml`` but ``*.sweep.toml``) under the case-study directories,
    with its ``name`` (or a note); ``sweeps=True``: the sweep files instead."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]

    out = []
    for d in case_study_dirs():
        for path in sorted(d.rglob("*.toml")):
            if path.name.endswith(SWEEP_SUFFIX) != sweeps:
                continue
            try:
                name = tomllib.loads(path.read_text(encoding="utf-8")).get("name", "")
                name = name if isinstance(name, str) and name else "(no name)"
            except (OSError, ValueError) as exc:
                name = f"(unreadable: {exc})"
            out.append((path, name))
    return out


class _ProgressBar:
    """A text progress bar on a stream, for relax(progress=...): at most ~40 redraws."""

    def __init__(self, stream: IO[str], label: str = "relaxing", width: int = 30) -> None:
        self.stream = stream
        self.label = label
        self.width = width
        self.shown = -1
        self.started: float | None = None
        self.done = False

    def __call__(self, iteration: int, total: int) -> None:
        if self.started is None:
            self.started = time.perf_counter()
        total = max(int(total), 1)
        frac = min(max(iteration / total, 0.0), 1.0)
        step = int(frac * 40)
        if step == self.shown and iteration < total:
            return
        self.shown = step
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {iteration:>5d}/{total} "
                          f"{time.perf_counter() - self.started:5.1f} s")
        self.stream.flush()
        self.done = False

    def finish(self) -> None:
        if self.shown >= 0 and not self.done:
            self.stream.write("\n")
            self.stream.flush()
            self.done = True


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return f"{value:d}"
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if x != x:
        return "nan"
    if x == int(x) and abs(x) < 1e9 and digits == 0:
        return f"{int(x)}"
    return f"{x:.{digits}g}"


def _summary(case: Any, result: dict[str, Any], out: Path, seconds: float) -> str:
    before = result["metrics"]["before"]
    after = result["metrics"]["after"]
    g0, g1 = result["grid_unrelaxed"], result["grid"]
    rows: list[tuple[str, Any, Any, int]] = [
        ("nodes", g0.n_nodes, g1.n_nodes, 0),
        ("members", g0.n_edges, g1.n_edges, 0),
        ("faces", len(g0.faces), len(g1.faces), 0),
    ]
    for key, label in (("delta", "delta (eq 20)"), ("length_min", "length min (m)"),
                       ("length_mean", "length mean (m)"), ("length_max", "length max (m)"),
                       ("length_cv", "length cv"), ("short_rods", "short rods"),
                       ("turning_max_deg", "turning max (deg)"),
                       ("surface_deviation_max", "surface dev max (m)"),
                       ("outside_nodes", "outside nodes")):
        if key in before:
            rows.append((label, before.get(key), None if after is None else after.get(key), 4))
    lines = [f"case: {case.name}",
             f"pattern {case.pattern}, rod length {case.rod_length:g} m"]
    head = f"  {'':<22}{'unrelaxed':>14}{'relaxed' if after is not None else '':>14}"
    lines.append(head)
    for label, a, b, digits in rows:
        b_txt = _fmt(b, digits) if after is not None else ""
        lines.append(f"  {label:<22}{_fmt(a, digits):>14}{b_txt:>14}")
    smoothing = result.get("guide_smoothing")
    if smoothing:
        spacing = ", ".join(f"{x:.3g}" for x in smoothing["knot_spacing_m"])
        dev = max(smoothing["max_deviation_m"])
        lines.append(f"guides smoothed in the flat plane (knots every {spacing} m, within "
                     f"{dev:.3g} m of the mapped guides): as mapped they fold when advanced")
    relax = result.get("relax")
    if relax is not None:
        state = "converged" if relax.converged else ("diverged" if relax.diverged else "stopped")
        lines.append(f"relaxation ({relax.method}): {relax.iterations} iterations, {state} "
                     f"({relax.message})")
    checked = result.get("validity")
    if checked is not None:
        lines.append("validity: " + ("valid (the validity contract holds)" if checked.valid
                                     else f"INVALID, {len(checked.violations)} violation(s)"))
    names = ", ".join(sorted(result["paths"]))
    lines.append(f"wrote {out}/: {names}")
    lines.append(f"time: {seconds:.2f} s")
    return "\n".join(lines)


def _run(case_path: Path | None, out: Path, quiet: bool, *, demo: bool = False) -> int:
    from gridkit.cases import case_from_dict, load_case, run_case
    from gridkit.errors import CaseError

    started = time.perf_counter()
    if out.exists() and not out.is_dir():
        raise CaseError(f"{out}: --out must be a directory, and this is a file")
    if case_path is None:
        case = case_from_dict(DEMO_CASE)
    else:
        case = load_case(case_path)
    bar = _ProgressBar(sys.stderr) if not quiet else None
    try:
        result = run_case(case, out, progress=bar)
    finally:
        if bar is not None:
            bar.finish()
    if not quiet:
        print(_summary(case, result, out, time.perf_counter() - started))
    relax = result.get("relax")
    if relax is not None and relax.diverged:
        print(f"gridkit: warning: relaxation ({relax.method}) diverged: {relax.message}",
              file=sys.stderr)
    checked = result["validity"]
    if not checked.valid:
        accepted = " (accepted: [validity] accept_invalid = true)" if case.accept_invalid \
            else ""
        print(f"gridkit: invalid grid{accepted}: {checked.summary()}; every spot in "
              f"{out / 'metrics.json'} (validity)", file=sys.stderr)
        if not case.accept_invalid:
            return EXIT_INVALID_GRID
    return EXIT_OK


class _SweepBar:
    """The progress bar of ``gridkit sweep`` on a stream (one redraw per finished variant)."""

    def __init__(self, stream: IO[str], width: int = 30) -> None:
        self.stream = stream
        self.width = width
        self.drawn = False
        self.announced = False

    def __call__(self, status: Any) -> None:
        if not self.announced:
            self.announced = True
            todo = status.total - status.reused
            where = (f"on {status.workers} Dask workers" if status.workers else
                     "nothing to compute")
            self.stream.write(f"sweep: {status.total} variants, {status.reused} done before, "
                              f"{todo} to compute {where}\n")
            if status.dashboard:
                self.stream.write(f"Dask dashboard: {status.dashboard}\n")
            if todo == 0:
                return
        frac = status.done / max(status.total, 1)
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        rate = status.computed / status.seconds if status.seconds > 0 else 0.0
        left = status.total - status.done - status.lost
        eta = f", {left / rate:4.0f} s left" if rate > 0 and left else ""
        extra = "".join(f", {n} {what}" for n, what in ((status.failed, "failed"),
                                                         (status.lost, "lost")) if n)
        self.stream.write(f"\rsweep [{bar}] {status.done:>4d}/{status.total}{extra} "
                          f"{status.seconds:6.1f} s{eta}   ")
        self.stream.flush()
        self.drawn = True

    def finish(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False


def _cmd_sweep(args: argparse.Namespace) -> int:
    from gridkit.errors import SweepError
    from gridkit.exploration import load_sweep, sweep
    from gridkit.exploration.engine import summary_lines

    if args.workers is not None and args.workers < 1:
        raise SweepError(f"--workers must be an integer >= 1, got {args.workers}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: --out must be a directory, and this is a file")
    spec = load_sweep(args.sweep)   # every bad key is found before anything runs or is written
    bar = _SweepBar(sys.stderr) if not args.quiet else None
    try:
        table = sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                      progress=bar, retry_failed=args.retry_failed)
    except KeyboardInterrupt:
        if bar is not None:
            bar.finish()
        print(f"gridkit: sweep interrupted; the finished variants are kept in {out}/variants and "
              f"{out}/sweep.parquet: run the same command again to go on", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.finish()
    if not args.quiet:
        print(f"sweep: {spec.name}")
        print("\n".join(summary_lines(table)))
    return EXIT_OK


def list_sweep_files() -> list[tuple[Path, str]]:
    """Every sweep file (``*.sweep.toml``) under the case-study directories, with its name."""
    return list_case_files(sweeps=True)


def _cmd_cases(_: argparse.Namespace) -> int:
    from gridkit.cases import builtin_description, builtin_names

    print("built-in surfaces (surface.builtin = \"NAME\"):")
    for name in builtin_names():
        print(f"  {name:<20} {builtin_description(name)}")
    files = list_case_files()
    print("case files:" if files else "case files: none found (no case_studies/ directory)")
    sweeps = list_sweep_files()
    cwd = Path.cwd()
    for heading, listed in ((None, files), ("sweep files (gridkit sweep):", sweeps)):
        if heading and listed:
            print(heading)
        for path, name in listed:
            try:
                shown = path.relative_to(cwd)
            except ValueError:
                shown = path
            print(f"  {str(shown):<56} {name}")
    return EXIT_OK


def formats_table() -> str:
    """What ``gridkit formats`` prints: every format of :data:`gridkit.exchange.FORMATS`, what
    gridkit reads from it and writes to it, its extra (and whether it is installed) and the
    writer's options with their defaults."""
    import importlib.util

    from gridkit.exchange.formats import CONTENTS, FORMATS

    rows = [("format", "suffixes", "reads", "writes", "needs")]
    for f in FORMATS:
        needs = "core"
        if f.extra is not None:
            found = importlib.util.find_spec(f.module or f.extra) is not None
            needs = f"{f.extra} extra ({'installed' if found else 'not installed'})"
        rows.append((f.name, " ".join(f.suffixes), "surface" if f.read is not None else "-",
                     ", ".join(c for c in CONTENTS if c in f.carries) if f.write else "-",
                     needs))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    lines = ["formats (read: surface.file of a case, gridkit.exchange.read_surface; "
             "write: output.formats, gridkit.exchange.write):"]
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
              for r in rows]
    options = [f"{f.name}: " + ", ".join(f"{k} = {v:g} m" for k, v in f.options.items())
               for f in FORMATS if f.options]
    if options:
        lines.append("writer options ([output.<format>] of a case, keywords of write): "
                     + "; ".join(options))
    return "\n".join(lines)


def _cmd_formats(_: argparse.Namespace) -> int:
    print(formats_table())
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    return _run(Path(args.case), Path(args.out), args.quiet)


def _cmd_demo(args: argparse.Namespace) -> int:
    path = None
    for d in case_study_dirs():
        if (d / DEMO_FILE).is_file():
            path = d / DEMO_FILE
            break
    return _run(path, Path(args.out), args.quiet, demo=True)


def _cmd_app(args: argparse.Namespace) -> int:
    from gridkit.app import serve

    def ready(url: str) -> None:
        print(f"gridkit: the designer of {args.source} is at {url} (Ctrl-C stops it)",
              flush=True)

    code = serve(args.source, port=args.port, open_browser=not args.no_browser, ready=ready)
    print("gridkit: app stopped", file=sys.stderr)
    return code


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error: ``gridkit: error: ...`` and a pointer to --help,
    exit code 2 (argparse's own prints the usage block first)."""

    def error(self, message: str) -> NoReturn:  # type: ignore[override]
        text = " ".join(message.split())
        command = self.prog.partition(" ")[2]  # "run" for the prog "gridkit run"
        where = f"{command}: " if command else ""
        self.exit(EXIT_BAD_INPUT, f"gridkit: error: {where}{text} (see '{self.prog} --help')\n")


def _parser() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of any failure")
    parser = _Parser(
        prog="gridkit", parents=[common],
        description="Structural grids for free-form gridshell roofs on trimmed NURBS surfaces.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    run = sub.add_parser("run", parents=[common], help="run a case file",
                         description="Run a TOML case file and write its outputs into DIR.")
    run.add_argument("case", metavar="CASE.toml", help="the case file (docs/case-format.md)")
    run.add_argument("--out", required=True, metavar="DIR", help="output directory")
    run.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    run.set_defaults(func=_cmd_run)
    sweep = sub.add_parser(
        "sweep", parents=[common], help="run every variant of a sweep file on Dask",
        description="Run every variant of a TOML sweep file (docs/sweep-format.md) through the "
                    "pipeline of gridkit run on Dask, write DIR/sweep.parquet (one row per "
                    "variant) and DIR/variants/ID/. Running it again skips what is done.")
    sweep.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file")
    sweep.add_argument("--out", required=True, metavar="DIR", help="output directory")
    sweep.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="address of a running distributed scheduler (tcp://host:8786); "
                            "default: a local cluster sized to the machine")
    sweep.add_argument("--workers", metavar="N", type=int, default=None,
                       help="worker processes of the local cluster (default one per core); "
                            "with --scheduler, the workers to wait for")
    sweep.add_argument("--retry-failed", action="store_true",
                       help="run again the variants recorded as failed")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    sweep.set_defaults(func=_cmd_sweep)
    cases = sub.add_parser("cases", parents=[common],
                           help="list built-in surfaces and case files")
    cases.set_defaults(func=_cmd_cases)
    formats = sub.add_parser("formats", parents=[common],
                             help="list the file formats gridkit reads and writes")
    formats.set_defaults(func=_cmd_formats)
    demo = sub.add_parser("demo", parents=[common],
                          help="run British Museum case 1 (triangle grid) into out/")
    demo.add_argument("--out", default="out", metavar="DIR", help="output directory (out)")
    demo.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    demo.set_defaults(func=_cmd_demo)
    app = sub.add_parser("app", parents=[common],
                         help="serve the designer as a web app on localhost (Voila)",
                         description="Serve the interactive designer of a case file or a "
                                     "built-in surface at http://127.0.0.1:PORT/ until Ctrl-C.")
    app.add_argument("source", metavar="CASE_OR_BUILTIN",
                     help="a case file (.toml) or a built-in surface (gridkit cases)")
    app.add_argument("--port", type=int, default=8866, help="port on 127.0.0.1 (8866)")
    app.add_argument("--no-browser", action="store_true", help="do not open a browser")
    app.set_defaults(func=_cmd_app)
    return parser


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: IO[str] | None = None, line: str | None = None) -> None:
    """Warnings as one line on stderr, ``gridkit: warning: ...`` (no source line)."""
    text = " ".join(str(message).split())
    print(f"gridkit: warning: {text} ({category.__name__})", file=file or sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gridkit`` command; returns the exit code.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 2 bad input (one line on stderr), 1 internal failure, 3 a grid that breaks
        the validity contract (written, reported on stderr and in metrics.json) unless the
        case accepts it (``[validity] accept_invalid = true``).

    Examples
    --------
    >>> main(["cases"])
    built-in surfaces (surface.builtin = "NAME"):
      british_museum       British Museum Great Court roof ...
    0
    >>> main(["run", "no-such-case.toml", "--out", "out"])  # one line on stderr, exit 2
    2
    """
    parser = _parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    debug = getattr(args, "debug", False)
    from gridkit.errors import GridkitError

    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.func(args))
    except GridkitError as exc:
        if debug:
            traceback.print_exc()
        message = " ".join(str(exc).split()).removeprefix("gridkit: ")
        print(f"gridkit: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("gridkit: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the command's last line of defence
        if debug:
            traceback.print_exc()
        message = " ".join(str(exc).split())
        print(f"gridkit: internal error: {type(exc).__name__}: {message} "
              "(run with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
