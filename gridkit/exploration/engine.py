"""Running a sweep on Dask: every variant through the pipeline of ``gridkit run``, resumable.

:func:`sweep` submits one Dask task per variant that is not done yet. A task runs
:func:`gridkit.cases.runner.case_outputs` (the pipeline of :func:`gridkit.cases.run_case`, not
a copy of it) on its worker and sends the texts back; the client writes each finished variant
as one directory ``DIR/variants/ID/`` that appears whole, by one rename
(:func:`gridkit._atomic.write_directory`): ``case.toml`` (the variant's case file),
``row.json`` (its row of the table), and for a variant that succeeded ``grid.json``,
``grid_unrelaxed.json``, ``metrics.json``, ``nodes.csv`` and ``members.csv``, byte for byte
what ``gridkit run DIR/variants/ID/case.toml`` writes. The table ``DIR/sweep.parquet`` is
rebuilt from the rows of the sweep's variants every few seconds and at the end, atomically.

Nothing lost, nothing recomputed: a variant whose directory holds a ``row.json`` is done and is
skipped when the sweep runs again (a failed one too, unless ``retry_failed``); an interrupted
sweep (Ctrl-C, a killed client) keeps every directory already written; a worker that dies has
its running task rescheduled by Dask on another worker; a variant whose pipeline raises is
recorded as ``failed`` with its error and does not stop the others. Results are sent to the
client rather than written by the workers, so a ``distributed`` cluster needs no file system
shared with the client.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gridkit._extras import require
from gridkit.errors import GridkitError, SweepError
from gridkit.exploration.spec import Sweep, Variant, load_sweep

if TYPE_CHECKING:  # pragma: no cover - typing only
    import pandas as pd

    from gridkit.cases import Case

__all__ = ["ROW_FORMAT", "TABLE_NAME", "SweepStatus", "read_table", "sweep", "variant_dir"]

#: the layout of a variant's ``row.json``
ROW_FORMAT = "gridkit.sweep.row/1"
#: the table of a sweep, in its output directory
TABLE_NAME = "sweep.parquet"
#: the sweep's description in its output directory (axes, variants and their parameters)
MANIFEST_NAME = "sweep.json"
#: the measures of :func:`gridkit.metrics.measure` in the order of the table's columns (any
#: other measure follows them)
_COUNT_COLUMNS = ("nodes", "members", "faces")
_WHAT = "gridkit.sweep (design-space sweeps)"
#: seconds to wait for a connection to the scheduler of ``--scheduler``
CONNECT_TIMEOUT = 30.0


@dataclass(frozen=True)
class SweepStatus:
    """Where a running sweep is, passed to the ``progress`` callable of :func:`sweep`.

    Attributes
    ----------
    total : int
        Variants of the sweep.
    done : int
        Variants with a row: reused from an earlier run plus computed in this one.
    reused : int
        Rows found from an earlier run (not recomputed).
    computed : int
        Variants computed in this run so far (failed ones included).
    failed : int
        Rows of this sweep whose status is ``failed`` (reused ones included).
    lost : int
        Variants whose task was lost in this run (a worker died too often running it): they
        have no row and run again next time.
    seconds : float
        Since the sweep started.
    last : str or None
        ID of the variant just finished (None in the first call, before any task).
    dashboard : str or None
        The Dask dashboard link, when the cluster has one.
    workers : int
        Workers of the cluster (0 when nothing had to be computed).
    """

    total: int
    done: int
    reused: int
    computed: int
    failed: int
    lost: int
    seconds: float
    last: str | None = None
    dashboard: str | None = None
    workers: int = 0


def variant_dir(out: str | os.PathLike[str], variant_id: str) -> Path:
    """``DIR/variants/ID``: where a variant's files are."""
    return Path(out) / "variants" / variant_id


# --------------------------------------------------------------------------- worker side
def _plain_number(value: Any) -> Any:
    """JSON-safe scalar (NaN / inf as None)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return int(value)
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    return x if math.isfinite(x) else None


def run_variant(base: Case, data: Mapping[str, Any], case_file: str) -> dict[str, Any]:
    """One variant on a worker: the pipeline of ``gridkit run``, never raising.

    Parameters
    ----------
    base : Case
        The sweep's base case (scattered to every worker once).
    data : mapping
        The variant's case document (:attr:`Variant.data`).
    case_file : str
        Where the variant's ``case.toml`` will be (names the case in error messages, as
        ``gridkit run`` on it would).

    Returns
    -------
    dict
        ``texts`` (file name -> content, as :func:`gridkit.cases.runner.case_outputs`; empty
        for a failure) and ``row`` (status, error, measures, relaxation, guide smoothing,
        timings in seconds, worker).
    """
    import dataclasses

    from gridkit.cases.runner import case_outputs
    from gridkit.cases.schema import _vary_case

    started = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    try:
        case = dataclasses.replace(_vary_case(base, data, label=case_file),
                                   path=Path(case_file))
        texts, _, result = case_outputs(case)
    except Exception as exc:  # noqa: BLE001 - recorded in the row; the sweep goes on
        kind = "" if isinstance(exc, GridkitError) else f"{type(exc).__name__}: "
        message = " ".join(f"{kind}{exc}".split()).removeprefix("gridkit: ")
        return {"texts": {}, "row": {
            "status": "failed", "error": message, "worker": worker,
            "timings": {"total": time.perf_counter() - started}}}
    before = result["metrics"]["before"]
    after = result["metrics"]["after"]
    grid, grid0 = result["grid"], result["grid_unrelaxed"]
    final = after if after is not None else before
    measures = {"nodes": grid.n_nodes, "members": grid.n_edges, "faces": len(grid.faces),
                **final}
    unrelaxed = {"nodes": grid0.n_nodes, "members": grid0.n_edges, "faces": len(grid0.faces),
                 **before}
    relax = result["relax"]
    smoothing = result["guide_smoothing"]
    return {"texts": texts, "row": {
        "status": "ok", "error": "", "worker": worker,
        "measures": {k: _plain_number(v) for k, v in measures.items()},
        "unrelaxed": {k: _plain_number(v) for k, v in unrelaxed.items()},
        "relaxation": None if relax is None else {
            "method": relax.method, "iterations": int(relax.iterations),
            "converged": bool(relax.converged), "diverged": bool(relax.diverged),
            "message": str(relax.message)},
        "guide_smoothing": None if not smoothing else {
            "knot_spacing_max_m": max(smoothing["knot_spacing_m"]),
            "deviation_max_m": max(smoothing["max_deviation_m"])},
        "timings": {**{k: float(v) for k, v in result["timings"].items()},
                    "total": time.perf_counter() - started}}}


# --------------------------------------------------------------------------- rows and table
def _read_row(directory: Path) -> dict[str, Any] | None:
    """The row of a finished variant, or None (not done; unreadable counts as not done)."""
    try:
        row = json.loads((directory / "row.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(row, dict) or row.get("format") != ROW_FORMAT or \
            row.get("status") not in ("ok", "failed"):
        return None
    return row


def _columns(variant: Variant, row: Mapping[str, Any]) -> dict[str, Any]:
    """One line of the table: ID, status, error, the parameters, then the results."""
    line: dict[str, Any] = {"id": variant.id, "status": row["status"],
                            "error": row.get("error", "")}
    line.update(variant.params)
    line.update(row.get("measures") or {})
    line.update({f"unrelaxed.{k}": v for k, v in (row.get("unrelaxed") or {}).items()})
    relaxation = row.get("relaxation")
    for key in ("method", "iterations", "converged", "diverged", "message"):
        line[f"relaxation.{key}"] = None if relaxation is None else relaxation.get(key)
    smoothing = row.get("guide_smoothing")
    line["guides_smoothed"] = smoothing is not None if row["status"] == "ok" else None
    line["guide_deviation_max_m"] = (smoothing or {}).get("deviation_max_m",
                                                          0.0 if row["status"] == "ok"
                                                          else None)
    line.update({f"time.{k}": v for k, v in (row.get("timings") or {}).items()})
    line["worker"] = row.get("worker")
    return line


def _frame(spec: Sweep, rows: Mapping[str, Mapping[str, Any]]) -> pd.DataFrame:
    """The table of the sweep's variants that have a row, in the sweep's order."""
    import pandas as pd

    lines = [_columns(v, rows[v.id]) for v in spec.variants if v.id in rows]
    frame = pd.DataFrame(lines)
    if frame.empty:
        frame = pd.DataFrame(columns=["id", "status", "error", *spec.keys])
    for key in spec.keys:  # a parameter of mixed kinds (guide_smoothing "auto" or 2.0): text
        if key in frame:
            kinds = {_kind(v) for v in frame[key] if v is not None and v == v}
            if len(kinds) > 1:
                frame[key] = [None if v is None or v != v else str(v) for v in frame[key]]
    return frame


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    return type(value).__name__


def _write_table(out: Path, frame: pd.DataFrame) -> Path:
    from gridkit._atomic import write_file

    target = out / TABLE_NAME

    def produce(temporary: str) -> None:
        frame.to_parquet(temporary, engine="pyarrow", index=False)

    try:
        write_file(target, produce)
    except GridkitError as exc:
        raise SweepError(f"{target}: cannot write the table ({exc})") from None
    return target


def read_table(out: str | os.PathLike[str]) -> pd.DataFrame:
    """The table a sweep wrote into ``out`` (``out/sweep.parquet``), as a DataFrame.

    Raises
    ------
    SweepError
        When there is no table there.
    """
    pd = require("pandas", "sweep", _WHAT)
    require("pyarrow", "sweep", _WHAT)
    path = Path(out) / TABLE_NAME
    if not path.is_file():
        raise SweepError(f"{path}: no sweep table here; run gridkit sweep SWEEP.toml --out "
                         f"{out} first")
    return pd.read_parquet(path, engine="pyarrow")


def _manifest(spec: Sweep) -> str:
    from gridkit.cases.runner import _jsonable

    return json.dumps(_jsonable({
        "format": "gridkit.sweep/1", "name": spec.name, "description": spec.description,
        "sweep_file": None if spec.path is None else str(spec.path.resolve()),
        "case_file": None if spec.base.path is None else str(spec.base.path),
        "mode": spec.mode, "samples": spec.samples, "seed": spec.seed,
        "axes": {a.key: list(a.values) for a in spec.axes},
        "combinations": spec.combinations,
        "variants": [{"id": v.id, "params": v.params} for v in spec.variants]}),
        indent=2, allow_nan=False) + "\n"


# --------------------------------------------------------------------------- the cluster
@contextlib.contextmanager
def _connect(scheduler: str | None, workers: int | None, client: Any) -> Iterator[Any]:
    """A Dask client: the one given, one of the scheduler at ``scheduler``, or a new local
    cluster of ``workers`` worker processes (one thread each; default: one per core)."""
    distributed = require("distributed", "sweep", _WHAT)
    if client is not None:
        yield client
        return
    if scheduler is not None:
        try:
            made = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"cannot connect to the Dask scheduler at {scheduler!r} ({exc}); "
                             "start one (dask scheduler) or leave out --scheduler for a "
                             "local cluster") from None
        try:
            if workers is not None:
                try:
                    made.wait_for_workers(workers, timeout=120)
                except (TimeoutError, OSError) as exc:
                    raise SweepError(f"the Dask scheduler at {scheduler!r} has fewer than "
                                     f"{workers} workers ({exc})") from None
            yield made
        finally:
            made.close()
        return
    import logging

    count = workers if workers is not None else max(os.cpu_count() or 1, 1)
    cluster = distributed.LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                                       dashboard_address=":0", silence_logs=logging.ERROR)
    try:
        made = distributed.Client(cluster)
        try:
            yield made
        finally:
            made.close()
    finally:
        cluster.close()


def _dashboard(client: Any) -> str | None:
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        return str(client.dashboard_link)
    except Exception:  # noqa: BLE001 - a link is a convenience, never a failure
        return None


# --------------------------------------------------------------------------- sweep
def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: the output directory is a file; a sweep needs a directory "
                         "(an existing one, or a new path to create)")


def _make_out(out: Path) -> None:
    try:
        (out / "variants").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"{out}: cannot create the output directory "
                         f"({exc.strerror or exc})") from None


def sweep(sweep: Sweep | str | os.PathLike[str], out: str | os.PathLike[str], *,
          scheduler: str | None = None, workers: int | None = None, client: Any = None,
          progress: Callable[[SweepStatus], None] | None = None, retry_failed: bool = False,
          table_every: float = 5.0) -> pd.DataFrame:
    """Run every variant of a sweep on Dask and return the table of results.

    Parameters
    ----------
    sweep : Sweep or path-like
        A sweep file (``docs/sweep-format.md``) or a :class:`Sweep` from :func:`load_sweep`.
    out : path-like
        Output directory: ``sweep.parquet`` (the table), ``sweep.json`` (axes and variants)
        and ``variants/ID/`` per variant (see the module notes).
    scheduler : str, optional
        Address of a running ``distributed`` scheduler (``tcp://host:8786``); default: a local
        cluster sized to the machine.
    workers : int, optional
        Worker processes of the local cluster (one thread each; default one per core); with
        ``scheduler``, the number of workers to wait for.
    client : distributed.Client, optional
        Use this client (and its cluster) instead; it is left open.
    progress : callable ``(SweepStatus) -> None``, optional
        Called once before the first task and after every finished variant.
    retry_failed : bool
        Run again the variants recorded as failed (by default they are done, with their error).
    table_every : float
        Seconds between rewrites of the table while the sweep runs (it is always written at
        the end, and when the sweep is interrupted).

    Returns
    -------
    pandas.DataFrame
        One row per variant that has one, in the sweep's order (all of them unless some were
        lost): ``id``, ``status`` (``"ok"`` or ``"failed"``), ``error``, one column per axis
        (its key, e.g. ``grid.rod_length``; None where the axis does not apply), every
        measure of the final grid (``delta``, ``length_classes``, ``turning_p95_deg``, ...,
        ``nodes``, ``members``, ``faces``), the same of the unrelaxed grid
        (``unrelaxed.delta``, ...), ``relaxation.method`` / ``.iterations`` / ``.converged`` /
        ``.diverged`` / ``.message``, ``guides_smoothed``, ``guide_deviation_max_m``, the
        timings ``time.flatten``, ``time.generate``, ``time.measure``, ``time.relax``,
        ``time.total`` (s) and ``worker``. ``DataFrame.attrs`` holds ``reused``,
        ``computed``, ``failed``, ``lost``, ``seconds``, ``table`` (its path) and
        ``dashboard``.

    Raises
    ------
    SweepError, CaseError
        A bad sweep file or base case, an output directory that cannot be written, a scheduler
        that cannot be reached (before anything is written into ``out``).
    MissingExtraError
        Without the ``sweep`` extra (dask, distributed, pandas, pyarrow).
    KeyboardInterrupt
        After writing the table of the rows finished so far (run the same sweep again to go
        on).

    Examples
    --------
    >>> import tempfile
    >>> from distributed import Client
    >>> from gridkit.exploration import sweep_from_dict
    >>> spec = sweep_from_dict({
    ...     "case": "case_studies/relaxation_example/relaxation_example.toml",
    ...     "axes": {"grid": {"rod_length": [4.0, 6.0]}, "relax": {"enabled": [False]}}})
    >>> with Client(processes=False, n_workers=1, dashboard_address=":0") as client:
    ...     table = sweep(spec, tempfile.mkdtemp(), client=client)
    >>> table[["grid.rod_length", "status", "nodes"]].values.tolist()
    [[4.0, 'ok', 95], [6.0, 'ok', 51]]
    """
    require("pandas", "sweep", _WHAT)
    require("pyarrow", "sweep", _WHAT)
    distributed = require("distributed", "sweep", _WHAT)
    from gridkit import _validate as check

    started = time.perf_counter()
    spec = sweep if isinstance(sweep, Sweep) else load_sweep(sweep)
    if not isinstance(out, (str, os.PathLike)):
        raise SweepError(f"sweep: out must be the path of the output directory, got "
                         f"{type(out).__name__}")
    if workers is not None:
        workers = check.integer(workers, "workers", SweepError, minimum=1)
    check.boolean(retry_failed, "retry_failed", SweepError)
    check.number(table_every, "table_every", SweepError, minimum=0.0)
    if scheduler is not None and client is not None:
        raise SweepError("sweep: give a scheduler address or a client, not both")
    if workers is not None and client is not None:
        raise SweepError("sweep: workers sizes the local cluster (or is waited for on a "
                         "scheduler); a client given brings its own workers")
    if scheduler is not None and not isinstance(scheduler, str):
        raise SweepError(f"sweep: scheduler must be the address of a Dask scheduler, e.g. "
                         f"'tcp://127.0.0.1:8786', got {type(scheduler).__name__}")
    if progress is not None and not callable(progress):
        raise SweepError(f"sweep: progress must be a callable (SweepStatus) or None, got "
                         f"{type(progress).__name__}")
    out = Path(out)
    _check_out(out)

    rows: dict[str, dict[str, Any]] = {}
    todo: list[Variant] = []
    for variant in spec.variants:
        row = _read_row(variant_dir(out, variant.id))
        if row is not None and not (retry_failed and row["status"] == "failed"):
            rows[variant.id] = row
        else:
            todo.append(variant)
    reused = len(rows)
    counts = {"computed": 0, "lost": 0}
    lost: list[tuple[Variant, str]] = []
    dashboard: str | None = None
    n_workers = 0

    def status(last: str | None = None) -> SweepStatus:
        failed = sum(1 for r in rows.values() if r["status"] == "failed")
        return SweepStatus(total=len(spec.variants), done=len(rows), reused=reused,
                           computed=counts["computed"], failed=failed, lost=counts["lost"],
                           seconds=time.perf_counter() - started, last=last,
                           dashboard=dashboard, workers=n_workers)

    def begin() -> None:
        """Nothing is written before the sweep can run (a cluster to run it on, if needed)."""
        from gridkit._atomic import write_file

        _make_out(out)
        write_file(out / MANIFEST_NAME,
                   lambda tmp: Path(tmp).write_text(_manifest(spec), encoding="utf-8"))
        if progress is not None:
            progress(status())

    if not todo:
        begin()
        frame = _frame(spec, rows)
        table = _write_table(out, frame)
    else:
        with _connect(scheduler, workers, client) as connected:
            dashboard = _dashboard(connected)
            n_workers = len(connected.scheduler_info().get("workers", {}))
            begin()
            try:
                _compute(connected, distributed, spec, out, todo, rows, counts, lost,
                         status, progress, table_every)
            finally:
                frame = _frame(spec, rows)
                table = _write_table(out, frame)
    final = status()
    frame.attrs.update({"reused": final.reused, "computed": final.computed,
                        "failed": final.failed, "lost": final.lost,
                        "lost_variants": [f"{v.id}: {why}" for v, why in lost],
                        "seconds": time.perf_counter() - started, "table": str(table),
                        "dashboard": dashboard, "workers": n_workers})
    return frame


def _compute(connected: Any, distributed: Any, spec: Sweep, out: Path, todo: Sequence[Variant],
             rows: dict[str, dict[str, Any]], counts: dict[str, int],
             lost: list[tuple[Variant, str]], status: Callable[..., SweepStatus],
             progress: Callable[[SweepStatus], None] | None, table_every: float) -> None:
    """Submit one task per variant of ``todo`` and store each result as it comes."""
    base = connected.scatter(spec.base, broadcast=True, hash=False)
    futures = {}
    for variant in todo:
        case_file = str((variant_dir(out, variant.id) / "case.toml").resolve())
        future = connected.submit(run_variant, base, variant.data, case_file,
                                  key=f"gridkit-variant-{variant.id}", pure=False)
        futures[future] = variant
    last_table = time.perf_counter()
    try:
        for future in distributed.as_completed(futures):
            # dropped once stored, so the cluster frees its result
            variant = futures.pop(future)
            try:
                result = future.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker and the like
                counts["lost"] += 1
                lost.append((variant, f"{type(exc).__name__}: {exc}"))
                if progress is not None:
                    progress(status(variant.id))
                continue
            rows[variant.id] = _store(out, variant, result)
            counts["computed"] += 1
            if time.perf_counter() - last_table >= table_every:
                _write_table(out, _frame(spec, rows))
                last_table = time.perf_counter()
            if progress is not None:
                progress(status(variant.id))
    finally:
        pending = list(futures)
        if pending:
            with contextlib.suppress(Exception):
                connected.cancel(pending)


def _store(out: Path, variant: Variant, result: Mapping[str, Any]) -> dict[str, Any]:
    """Write a finished variant's directory (whole, by one rename) and return its row."""
    from gridkit._atomic import write_directory
    from gridkit._toml import dumps

    row = {"format": ROW_FORMAT, "id": variant.id, **result["row"]}
    files: dict[str, str] = {"case.toml": _case_header(variant) + dumps(variant.data),
                             **result["texts"],
                             "row.json": json.dumps(row, indent=2, allow_nan=False) + "\n"}
    target = variant_dir(out, variant.id)
    try:
        write_directory(target, files, replace=True)
    except OSError as exc:
        raise SweepError(f"{target}: cannot write the variant ({exc.strerror or exc})") from None
    return row


def _case_header(variant: Variant) -> str:
    shown = ", ".join(f"{k} = {v!r}" for k, v in variant.params.items() if v is not None)
    return (f"# a variant of a gridkit sweep ({shown}); gridkit run this file to run it alone\n"
            if shown else "# a variant of a gridkit sweep; gridkit run this file to run it\n")


def summary_lines(frame: pd.DataFrame, objectives: Sequence[str] = (
        "delta", "turning_p95_deg", "length_classes", "nodes")) -> list[str]:
    """The closing lines of ``gridkit sweep``: counts, the best variants, the table."""
    from gridkit.exploration.pareto import pareto

    attrs = frame.attrs
    total = len(frame) + int(attrs.get("lost", 0))
    lines = [f"variants: {total}: {attrs.get('computed', 0)} computed, "
             f"{attrs.get('reused', 0)} reused from an earlier run, "
             f"{attrs.get('failed', 0)} failed, {attrs.get('lost', 0)} lost"]
    if "status" in frame and (frame["status"] == "failed").any():
        first = frame[frame["status"] == "failed"].iloc[0]
        lines.append(f"  first failure: {first['id']}: {first['error']}")
    for item in attrs.get("lost_variants", [])[:3]:
        lines.append(f"  lost (runs again next time): {item}")
    ok = frame[frame["status"] == "ok"] if "status" in frame else frame.iloc[:0]
    present = [c for c in objectives if c in ok]
    if len(ok) and present:
        best = ok.loc[ok["delta"].idxmin()] if "delta" in ok else None
        if best is not None:
            lines.append(f"  smallest delta: {best['delta']:.4g} m ({best['id']})")
        front = pareto(ok, present)
        lines.append(f"  non-dominated for {', '.join(present)}: {len(front)} variants")
    lines.append(f"wrote {attrs.get('table', TABLE_NAME)} and variants/ID/ "
                 f"({attrs.get('seconds', 0.0):.1f} s)")
    return lines
