"""Running a case: flatten, generate, measure, relax, measure, and write every output.

:func:`run_case` is what ``gridkit run`` calls. Its outputs (``docs/case-format.md``) are
written into a temporary directory beside the output directory and moved into place only when
the whole run has succeeded (:func:`gridkit._atomic.move_into`).
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._atomic import move_into
from gridkit._extras import require
from gridkit.cases.schema import _EXCHANGE_FORMATS, Case
from gridkit.errors import CaseError, GridkitError
from gridkit.exchange.formats import FORMATS
from gridkit.exchange.tables import members_csv, nodes_csv

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.flattening import Flattening
    from gridkit.grid import Grid
    from gridkit.trim import TrimmedSurface

__all__ = ["case_outputs", "run_case"]

#: the case formats whose files carry the design surface (a trimmed B-spline face)
_SURFACE_FORMATS = frozenset(f.name for f in FORMATS if f.surface)
_CORE_FILES = ("grid.json", "metrics.json", "nodes.csv", "members.csv")
#: every file name a run can write into its output directory; a successful run removes those
#: of them it did not write this time (left by an earlier run), and never any other file
_OUTPUT_NAMES = frozenset({*_CORE_FILES, "grid_unrelaxed.json", "grid.html",
                           *("grid" + ext for ext in _EXCHANGE_FORMATS.values())})


def _jsonable(value: Any) -> Any:
    """Plain JSON types (NaN and inf as null) from numpy scalars, arrays, dicts and lists."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def _html(grid: Grid, trimmed: TrimmedSurface, title: str) -> str:
    """``grid.html``: :func:`gridkit.viz.grid_figure` as a self-contained page."""
    from gridkit import viz

    fig = viz.grid_figure(grid, trimmed)
    fig.update_layout(title=title)
    return fig.to_html(include_plotlyjs=True, full_html=True)


def _check_extras(case: Case) -> None:
    """Before any work: every output the case asks for can be written with what is installed
    (one line naming the missing extra, else)."""
    if "html" in case.output_formats:
        require("plotly", "viz", "grid.html")
    for fmt in FORMATS:
        if fmt.name in case.output_formats and fmt.module is not None:
            require(fmt.module, fmt.extra or "all", f"{fmt.label} export")


def _write_outputs(out: Path, texts: Mapping[str, str],
                   exports: Sequence[tuple[str, Callable[[Path], None]]],
                   label: str = "<case dict>",
                   keep: frozenset[str] = frozenset()) -> dict[str, Path]:
    """Write every output into a temporary directory beside ``out``, then move it into place.

    All or nothing: every target is checked first (an output name that is a directory in
    ``out`` is bad input); a new ``out`` is created by one ``rename`` of the finished temporary
    directory; into an existing directory every file is moved with ``os.replace`` (atomic per
    file) after its original was kept aside (a hard link, else a move, inside the temporary
    directory), and if any move fails every file already moved is put back. On any failure the
    temporary directory is removed and ``out`` holds exactly what it held before.

    Stale outputs: in an existing ``out``, the files of :data:`_OUTPUT_NAMES` that this run does
    not write (``grid_unrelaxed.json`` of an earlier relaxed run, ``grid.stl`` of an earlier run
    with more formats, ...) are removed as part of the same move (kept aside with the
    originals and put back if anything fails), so ``out`` never mixes two runs. Only regular
    files of those names are removed, and never a name in ``keep`` (the case file or surface
    file when it lies in ``out`` under such a name); any other file is never touched.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CaseError(f"{out}: the output directory is a file; the outputs need a directory "
                        "(an existing one, or a new path to create)")
    names = sorted({*texts, *(name for name, _ in exports)})
    if out.is_dir():
        for name in names:
            target = out / name
            if target.is_dir() or (os.path.lexists(target) and not target.is_file()):
                kind = "a directory" if target.is_dir() else "not a regular file"
                raise CaseError(f"{target}: is {kind}, where the output file {name} goes; "
                                "remove or rename it, or choose another output directory")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        # not tempfile.mkdtemp: its 0700 mode would become the output directory's mode
        tmp = parent / f".{out.name}.tmp-{secrets.token_hex(6)}"
        tmp.mkdir()
    except OSError as exc:
        raise CaseError(f"{out}: cannot create the output directory "
                        f"({exc.strerror or exc})") from None
    keep_tmp = False
    try:
        for name, text in texts.items():
            (tmp / name).write_text(text, encoding="utf-8")
        for name, write in exports:
            try:
                write(tmp / name)
            except GridkitError as exc:
                # name the final place, not the temporary directory
                message = str(exc).replace(str(tmp / name), str(out / name))
                raise type(exc)(f"{label}: output.formats: {message}") from exc
        try:
            if not out.exists():
                os.rename(tmp, out)
            else:
                stale = sorted(name for name in _OUTPUT_NAMES - set(names) - keep
                               if (out / name).is_file() and not (out / name).is_symlink())
                try:
                    move_into(tmp, out, names, stale, error=CaseError)
                except CaseError:  # the rollback failed: the originals are kept in tmp
                    keep_tmp = True
                    raise
                shutil.rmtree(tmp)
        except OSError as exc:  # like "cannot create": the place, not the run, is at fault
            raise CaseError(f"{out}: cannot move the outputs into the output directory "
                            f"({exc.strerror or exc}); it is unchanged") from exc
    except BaseException:
        if not keep_tmp:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {name: out / name for name in names}


def _same_directory(source: Path, out: Path) -> bool:
    """Whether the file ``source`` lies directly in the directory ``out`` (False if unknown)."""
    try:
        return source.resolve().parent == out.resolve()
    except OSError:
        return False


def _generate(case: Case, flattening: Flattening) -> Grid:
    """generate() for the case, with the guide smoothing of ``case.guide_smoothing``.

    The smoothing itself is :func:`gridkit.generation.generate`'s ``guide_smoothing``
    (``"auto"``: the guides as mapped, and only if their offsets fold, least-squares cubics with
    knots 1/8, then 1/4, then 1/2 of their length apart; a number: that knot spacing in metres;
    0: never). Its report (``grid.report.guide_smoothing``: knot spacing used and largest
    deviation from the mapped guide, per guide) goes into ``metrics.json``; the
    GuideSmoothingWarning is not repeated, the summary says it.

    With a ``[design]`` table (``case.design``) the guides are reshaped in the flat plane as
    the designer does and generated by :func:`gridkit.design.generate_designed` (whose
    ``"auto"`` smoothing is the designer's ladder on the reshaped guides).
    """
    from gridkit.generation import generate
    from gridkit.guides import GuideSmoothingWarning
    from gridkit.metrics import GridValidityWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuideSmoothingWarning)
        # reported in metrics.json and by gridkit run (validity), not warned twice
        warnings.simplefilter("ignore", GridValidityWarning)
        if case.design is not None:
            from gridkit.design import generate_designed, reshape, start_points

            points = reshape(start_points(flattening, case.guides), case.design)
            return generate_designed(case.trimmed, points, case.rod_length, case.pattern,
                                     flattening=flattening,
                                     merge_tolerance=case.merge_tolerance,
                                     guide_smoothing=case.guide_smoothing,
                                     validity_limits=case.validity_limits)
        return generate(case.trimmed, list(case.guides), case.rod_length, pattern=case.pattern,
                        flattening=flattening, merge_tolerance=case.merge_tolerance,
                        guide_smoothing=case.guide_smoothing,
                        validity_limits=case.validity_limits)


def run_case(case: Case, out_dir: str | os.PathLike[str],
             progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run a case through the pipeline and write its outputs atomically into ``out_dir``.

    flatten -> generate -> measure -> relax (if enabled) -> measure, then writes ``grid.json``
    (the final grid, format ``gridkit.grid/1``), ``grid_unrelaxed.json`` (when relaxation ran),
    ``metrics.json`` (every measure before and after relaxation), ``nodes.csv``, ``members.csv``,
    ``grid.html`` (if ``"html"`` is among the formats) and ``grid.<ext>`` for each exchange
    format. Nothing is written unless every step succeeded.

    Parameters
    ----------
    case : Case
    out_dir : path-like
        Output directory (created if missing; existing files of the same names are replaced,
        and outputs of an earlier run that this run does not write are removed; other files
        are left alone).
    progress : callable ``(iteration, total) -> None``, optional
        Passed to :func:`gridkit.relax`.

    Returns
    -------
    dict
        ``grid`` (final Grid), ``grid_unrelaxed``, ``relax`` (the RelaxReport, or None),
        ``metrics`` (``{"before": ..., "after": ...}``), ``flattening``, ``paths``
        (output name -> Path), ``timings`` (stage -> seconds), ``guide_smoothing`` (the
        ``guide_smoothing`` of ``metrics.json``), ``html`` (``"viz"`` when ``grid.html`` was
        written, else None), ``validity`` (the final grid's
        :class:`gridkit.metrics.GridValidity`; ``metrics.json`` has ``validity``: ``before``
        and ``after`` relaxation, ``valid`` for the final grid, ``accepted_invalid``). A grid
        that breaks the validity contract is written all the same: the caller decides
        (``gridkit run`` exits 3 unless ``[validity] accept_invalid``).

    Raises
    ------
    CaseError
        Bad arguments, an output directory that cannot be written, or a later stage's error
        restated against the case file's key (the error keeps its class, e.g. GenerateError).
    MissingExtraError
        An output that needs an extra that is not installed (``html``: ``viz``; STEP, IGES,
        BREP, .3dm, IFC, DXF: ``cad``), before any work.

    Examples
    --------
    >>> import tempfile
    >>> from gridkit.cases import case_from_dict
    >>> case = case_from_dict({
    ...     "name": "demo", "surface": {"builtin": "relaxation_example"},
    ...     "guides": [{"polyline": [[-18, -13], [18, 13]]}, {"polyline": [[-18, 13], [18, -13]]}],
    ...     "grid": {"rod_length": 4.0}, "relax": {"enabled": False},
    ...     "output": {"formats": ["json", "csv", "obj"]}})
    >>> result = run_case(case, tempfile.mkdtemp())
    >>> sorted(result["paths"])
    ['grid.json', 'grid.obj', 'members.csv', 'metrics.json', 'nodes.csv']
    >>> result["grid"].n_nodes, result["relax"] is None
    (92, True)
    """
    if not isinstance(case, Case):
        raise CaseError(f"run_case: case must be a gridkit.cases.Case (from load_case or "
                        f"case_from_dict), got {type(case).__name__}")
    if not isinstance(out_dir, (str, os.PathLike)):
        raise CaseError(f"run_case: out_dir must be a path (str or os.PathLike) of the output "
                        f"directory, got {type(out_dir).__name__}")
    if progress is not None and not callable(progress):
        raise CaseError(f"run_case: progress must be a callable (iteration, total) or None, "
                        f"got {type(progress).__name__}")
    label = str(case.path) if case.path is not None else "<case dict>"
    out = Path(out_dir)
    outputs = {*_CORE_FILES, "grid.html", "grid_unrelaxed.json",
               *("grid" + _EXCHANGE_FORMATS[f] for f in case.output_formats
                 if f in _EXCHANGE_FORMATS)}
    for what, source in (("case file", case.path), ("surface file", case.surface_file)):
        if source is None:
            continue
        try:
            clash = source.resolve().parent == out.resolve() and source.name in outputs
        except OSError:
            clash = False
        if clash:
            raise CaseError(f"{source}: the outputs would overwrite the {what}; choose another "
                            "output directory")
    _check_extras(case)
    texts, exports, result = case_outputs(case, progress)
    t = time.perf_counter()
    # the case or surface file may lie in out under an output name this run does not write
    # (run_case refuses only the names it does write): never remove it as a stale output
    keep = frozenset(source.name for source in (case.path, case.surface_file)
                     if source is not None and _same_directory(source, out))
    try:
        result["paths"] = _write_outputs(out, texts, exports, label, keep)
    except GridkitError as exc:
        err = _case_error(exc, label)
        if err is exc:
            raise
        raise err from exc
    result["timings"]["write"] = time.perf_counter() - t
    return result


def case_outputs(case: Case, progress: Callable[[int, int], None] | None = None
                 ) -> tuple[dict[str, str], list[tuple[str, Callable[[Path], None]]],
                            dict[str, Any]]:
    """The pipeline of :func:`run_case` without the writing: what it would write.

    flatten -> generate -> measure -> relax (if enabled) -> measure, then the texts of
    ``grid.json``, ``grid_unrelaxed.json``, ``metrics.json``, ``nodes.csv``, ``members.csv`` and
    ``grid.html``, and the writers of the exchange formats. A sweep's workers run this
    (:mod:`gridkit.exploration`) and send the texts back to be written.

    Returns
    -------
    texts : dict
        File name -> content.
    exports : list of (file name, writer(path))
        The exchange formats of ``case.output_formats`` (none for json / csv / html).
    result : dict
        As :func:`run_case`'s, without ``paths`` (and without the ``write`` timing).

    Raises
    ------
    GridkitError
        A stage's error restated against the case file's key (see :func:`run_case`).
    """
    label = str(case.path) if case.path is not None else "<case dict>"
    try:
        return _pipeline_outputs(case, progress)
    except GridkitError as exc:
        err = _case_error(exc, label)
        if err is exc:
            raise
        raise err from exc


def _case_error(exc: GridkitError, label: str) -> GridkitError:
    """``exc`` as it is when it already names the case file, else restated against it."""
    if isinstance(exc, CaseError) or str(exc).startswith(label + ": "):
        return exc
    return _stage_error(exc, label)


def _stage_error(exc: GridkitError, label: str) -> GridkitError:
    """A later stage's error in the case file's words: the file, and the key responsible.

    The error keeps its class (a GenerateError stays a GenerateError). The key is chosen from
    the stage and what its message is about; generate's advice to "raise max_nodes" is dropped
    (a case file cannot set it).
    """
    import re

    from gridkit.errors import FlattenError, GenerateError, GuideError, RelaxError

    text = str(exc)
    key = ""
    if isinstance(exc, FlattenError):
        key = "grid.resolution" if "resolution" in text else "surface"
    elif isinstance(exc, GuideError):
        m = re.match(r"guide (\d+):?\s+", text)  # generate's 0-based "guide k", as guides[k]
        key = f"guides[{m.group(1)}]" if m is not None else "guides"
        text = text[m.end():] if m is not None else text
    elif isinstance(exc, GenerateError):
        for words, k in ((("closed across its seam",), "surface"),
                         (("merge_tolerance",), "grid.merge_tolerance"),
                         (("guide_smoothing", "smoothing"), "grid.guide_smoothing"),
                         (("pattern",), "grid.pattern"),
                         (("rod_length", "rod length", "nodes", "members"), "grid.rod_length")):
            if any(w in text for w in words):
                key = k
                break
        text = re.sub(r"\s*or raise max_nodes", "", text)
        text = re.sub(r"more than max_nodes = (\d+)", r"more than the limit of \1 nodes", text)
    elif isinstance(exc, RelaxError):
        key = "relax"
    message = f"{label}: {key}: {text}" if key else f"{label}: {text}"
    try:
        return type(exc)(message)
    except Exception:  # noqa: BLE001 - a subclass with another signature
        return CaseError(message)


def _pipeline_outputs(case: Case, progress: Callable[[int, int], None] | None
                      ) -> tuple[dict[str, str], list[tuple[str, Callable[[Path], None]]],
                                 dict[str, Any]]:
    """:func:`case_outputs` before its errors are restated."""
    from gridkit.flattening import flatten
    from gridkit.metrics import measure

    timings: dict[str, float] = {}
    t = time.perf_counter()
    flattening = flatten(case.trimmed, resolution=case.resolution,
                         method=case.flattening_method)
    timings["flatten"] = time.perf_counter() - t
    t = time.perf_counter()
    grid0 = _generate(case, flattening)
    smoothing = grid0.report.guide_smoothing
    timings["generate"] = time.perf_counter() - t
    t = time.perf_counter()
    before = measure(grid0, case.trimmed)
    timings["measure"] = time.perf_counter() - t
    result = None
    grid = grid0
    after = None
    if case.relax_enabled:
        from gridkit.metrics import GridValidityWarning
        from gridkit.relaxation import relax

        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GridValidityWarning)  # in metrics.json (validity)
            grid = relax(grid0, case.trimmed, case.relax_params, progress=progress)
        result = grid.report
        timings["relax"] = time.perf_counter() - t
        t = time.perf_counter()
        after = measure(grid, case.trimmed)
        timings["measure"] += time.perf_counter() - t

    final_validity = grid.report.validity
    metrics = {
        "format": "gridkit.metrics/1",
        "case": case.name,
        "rod_length": case.rod_length,
        "pattern": case.pattern,
        "counts": {"nodes": grid.n_nodes, "members": grid.n_edges, "faces": len(grid.faces)},
        "guide_smoothing": smoothing,
        **({} if case.design is None else {"design": case.design.to_data()}),
        "before": before,
        "after": after,
        "validity": {
            "before": grid0.report.validity.to_dict(),
            "after": None if result is None else result.validity.to_dict(),
            "valid": final_validity.valid,
            "accepted_invalid": case.accept_invalid and not final_validity.valid,
        },
        "relax": None if result is None else {
            "method": result.method,
            "iterations": result.iterations, "converged": result.converged,
            "diverged": result.diverged, "message": result.message,
            "energy_before": dict(result.energy_before),
            "energy_after": dict(result.energy_after),
            "delta_history_first": (float(result.history["delta"][0])
                                    if len(result.history.get("delta", ())) else None),
            "delta_history_last": (float(result.history["delta"][-1])
                                   if len(result.history.get("delta", ())) else None),
        },
    }
    texts: dict[str, str] = {
        "grid.json": grid.to_json(),
        "metrics.json": json.dumps(_jsonable(metrics), indent=2, allow_nan=False) + "\n",
        "nodes.csv": nodes_csv(grid),
        "members.csv": members_csv(grid),
    }
    if result is not None:
        texts["grid_unrelaxed.json"] = grid0.to_json()
    html_source = None
    if "html" in case.output_formats:
        t = time.perf_counter()
        texts["grid.html"] = _html(grid, case.trimmed, case.name)
        html_source = "viz"
        timings["html"] = time.perf_counter() - t
    exports: list[tuple[str, Callable[[Path], None]]] = []
    wanted = [f for f in case.output_formats if f in _EXCHANGE_FORMATS]
    if wanted:
        from gridkit import exchange

        for f in wanted:
            name = "grid" + _EXCHANGE_FORMATS[f]

            def write(path: Path, _grid: Grid = grid, _fmt: str = f) -> None:
                # CAD formats carry the design surface too (a trimmed NURBS face)
                surface = case.trimmed if _fmt in _SURFACE_FORMATS else None
                exchange.write(_grid, path, surface=surface,
                               **case.output_options.get(_fmt, {}))

            exports.append((name, write))
    return texts, exports, {
        "grid": grid, "grid_unrelaxed": grid0, "relax": result, "guide_smoothing": smoothing,
        "validity": final_validity,
        "metrics": {"before": before, "after": after}, "flattening": flattening,
        "timings": timings, "html": html_source}
