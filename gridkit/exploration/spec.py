"""Sweep files: a base case file plus axes -> a validated :class:`Sweep` of variants.

The format is in ``docs/sweep-format.md``. :func:`load_sweep` reads a TOML sweep file and
:func:`sweep_from_dict` validates the parsed document as strictly as a case file is validated:
unknown, missing or mistyped keys, an axis of a key a sweep cannot vary, an empty or repeated
list, a bad range, and every value an axis gives (each applied to the base case and checked by
the case schema itself) are reported as ``<file>: <key>: <what is wrong; what would be valid>``.

Each variant is the base case with one value of every axis; its ID is a hash of its fully
resolved inputs (:func:`variant_id`): the surface, guides and every parameter of the pipeline
after defaults are filled in, not its name or outputs. Variants that resolve to the same inputs
(a fairness weight given to a particle-spring variant, which does not take it) are one variant.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gridkit._validate import data_integer, data_keys, data_string, data_table, type_name
from gridkit.errors import CaseError, SweepError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from gridkit.cases import Case

__all__ = ["MODES", "Axis", "Sweep", "Variant", "axis_keys", "load_sweep",
           "sweep_from_dict", "variant_id"]

#: the sweep's modes: every combination of the axes, or a random sample of them
MODES = ("grid", "random")
#: the version of what a variant ID hashes (bump when a change of the pipeline should
#: recompute every variant of every sweep)
ID_FORMAT = "gridkit.variant/1"
#: hex digits of a variant ID (64 bits)
ID_DIGITS = 16
#: formats every variant writes (the rest of a base case's [output] formats is not used)
VARIANT_FORMATS = ("json", "csv")
_TOP_KEYS = ("name", "description", "case", "mode", "samples", "seed", "axes")
#: most combinations a grid sweep may have (a random sweep samples from any number)
MAX_VARIANTS = 1_000_000


def axis_keys() -> dict[str, tuple[str, ...]]:
    """The keys a sweep may vary, by case-file table.

    ``grid`` and ``flattening`` keys, the designer's guide-line parameters (``design``) and
    ``relax.enabled``, ``relax.method`` and every parameter of every relaxation method.

    Examples
    --------
    >>> axis_keys()["design"]
    ('cross_x', 'cross_y', 'rotate_1', 'rotate_2', 'bend_1', 'bend_2')
    """
    from gridkit.cases.schema import _FLATTENING_KEYS, _GRID_KEYS
    from gridkit.design import DESIGN_KEYS
    from gridkit.relaxation import METHODS

    relax = ["enabled", "method"]
    for cls, _ in METHODS.values():
        relax += [f.name for f in dataclasses.fields(cls) if f.name not in relax]
    return {"grid": tuple(_GRID_KEYS), "flattening": tuple(_FLATTENING_KEYS),
            "relax": tuple(relax), "design": DESIGN_KEYS}


@dataclass(frozen=True)
class Axis:
    """One axis of a sweep: a case-file key and the values it takes.

    Attributes
    ----------
    key : str
        ``"table.key"``, e.g. ``"grid.rod_length"``, ``"design.rotate_1"``,
        ``"relax.fairness_weight"``.
    values : tuple
        The values in order (plain data: numbers, strings, booleans, arrays).
    """

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True, eq=False)
class Variant:
    """One variant of a sweep.

    Attributes
    ----------
    id : str
        :func:`variant_id` of its case.
    params : dict
        Axis key -> the value this variant takes (None where the axis does not apply: a
        parameter of a relaxation method the variant does not use).
    data : dict
        Its case file as plain data (the base case's document with the axis values set, its
        paths absolute, ``[output] formats = ["json", "csv"]``); ``case.toml`` of the variant.
    case : Case
        The validated case (equal to ``case_from_dict(data)``).
    """

    id: str
    params: dict[str, Any]
    data: dict[str, Any]
    case: Case


@dataclass(frozen=True, eq=False)
class Sweep:
    """A validated sweep file.

    Attributes
    ----------
    name : str
    description : str
    path : pathlib.Path or None
        The sweep file (None for one built from a dict).
    base : Case
        The base case.
    base_data : dict
        The base case file as plain data.
    axes : tuple of Axis
    mode : {"grid", "random"}
    samples : int or None
        Random mode: how many combinations are drawn.
    seed : int or None
        Random mode: the seed of the draw.
    combinations : int
        Combinations of the axes (the product of their lengths).
    variants : tuple of Variant
        In order: grid mode every combination (the last axis varying fastest), random mode
        the drawn ones in the same order; combinations that resolve to the same inputs appear
        once.
    """

    name: str
    description: str
    path: Path | None
    base: Case
    base_data: dict[str, Any]
    axes: tuple[Axis, ...]
    mode: str
    samples: int | None
    seed: int | None
    combinations: int
    variants: tuple[Variant, ...]

    @property
    def keys(self) -> tuple[str, ...]:
        """The axis keys, in order (the parameter columns of the table)."""
        return tuple(a.key for a in self.axes)


class _Ctx:
    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.label = str(path) if path is not None else "<sweep dict>"
        self.base = path.parent if path is not None else Path.cwd()

    def error(self, key: str, message: str) -> SweepError:
        return SweepError(f"{self.label}: {key}: {message}" if key else
                          f"{self.label}: {message}")


# --------------------------------------------------------------------------- axes
def _range_values(ctx: _Ctx, table: Mapping[str, Any], key: str) -> tuple[Any, ...]:
    """``{start, stop, step}`` or ``{start, stop, count}``: both ends included."""
    data_keys(table, ("start", "stop", "step", "count"), key, ctx.error)
    for k in ("start", "stop"):
        if k not in table:
            raise ctx.error(f"{key}.{k}", "missing; a range is {start = a, stop = b, step = s} "
                            "or {start = a, stop = b, count = n}")
    if ("step" in table) == ("count" in table):
        raise ctx.error(key, "a range needs exactly one of step or count, e.g. {start = 2.0, "
                        "stop = 6.0, step = 1.0} or {start = 2.0, stop = 6.0, count = 5}")
    numbers = {}
    for k in ("start", "stop", "step"):
        if k in table:
            v = table[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ctx.error(f"{key}.{k}", f"must be a finite number, got "
                                f"{type_name(v) if not isinstance(v, float) else v}")
            numbers[k] = v
    start, stop = numbers["start"], numbers["stop"]
    if "count" in table:
        count = data_integer(table["count"], f"{key}.count", ctx.error, 1, MAX_VARIANTS)
        if count == 1 and start != stop:
            raise ctx.error(f"{key}.count", "must be >= 2 for a range with stop != start")
        return tuple(float(x) for x in np.linspace(start, stop, count))
    step = numbers["step"]
    if step <= 0:
        raise ctx.error(f"{key}.step", f"must be > 0, got {step!r}")
    if stop < start:
        raise ctx.error(key, f"stop ({stop!r}) must be >= start ({start!r})")
    n = math.floor((stop - start) / step * (1 + 1e-12) + 1e-9) + 1
    if n > MAX_VARIANTS:
        raise ctx.error(key, f"gives {n} values; at most {MAX_VARIANTS}")
    if all(isinstance(numbers[k], int) for k in ("start", "stop", "step")):
        return tuple(int(start + i * step) for i in range(n))
    # rounded to 12 significant digits: 0.1 steps give 0.3, not 0.30000000000000004
    return tuple(float(f"{start + i * step:.12g}") for i in range(n))


def _axis_values(ctx: _Ctx, value: Any, key: str) -> tuple[Any, ...]:
    if isinstance(value, Mapping):
        values = _range_values(ctx, value, key)
    elif isinstance(value, list):
        if not value:
            raise ctx.error(key, "is an empty list; give at least one value")
        values = tuple(value)
    else:
        raise ctx.error(key, f"must be a list of values or a range {{start = a, stop = b, "
                        f"step = s}} / {{start = a, stop = b, count = n}}, got "
                        f"{type_name(value)}")
    seen: list[Any] = []
    for i, v in enumerate(values):
        if any(_same(v, s) for s in seen):
            raise ctx.error(f"{key}[{i}]", f"repeats the value {v!r}; each value of an axis "
                            "must be different")
        seen.append(v)
    return values


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b or (
        isinstance(a, (int, float)) and isinstance(b, (int, float))
        and not isinstance(a, bool) and not isinstance(b, bool) and a == b)


def _parse_axes(ctx: _Ctx, value: Any) -> tuple[Axis, ...]:
    allowed = axis_keys()
    table = data_table(value, "axes", ctx.error)
    axes = []
    for group, sub in table.items():
        if group not in allowed:
            raise ctx.error(f"axes.{group}", f"cannot be varied; a sweep varies keys of "
                            f"{', '.join(f'[{t}]' for t in allowed)} (e.g. axes.grid.rod_length "
                            f"= [4.0, 5.0])")
        if not isinstance(sub, Mapping):
            raise ctx.error(f"axes.{group}", f"must be a table of keys of the case's [{group}] "
                            f"(e.g. [axes.{group}] then {allowed[group][0]} = [...]), got "
                            f"{type_name(sub)}")
        data_keys(sub, allowed[group], f"axes.{group}", ctx.error)
        for k, spec in sub.items():
            key = f"{group}.{k}"
            axes.append(Axis(key=key, values=_axis_values(ctx, spec, f"axes.{key}")))
    if not axes:
        raise ctx.error("axes", "has no axis; give at least one, e.g. [axes.grid] "
                        "rod_length = [4.0, 5.0]")
    return tuple(axes)


# --------------------------------------------------------------------------- variants
def _apply(base_data: Mapping[str, Any], params: Mapping[str, Any]) -> tuple[
        dict[str, Any], dict[str, Any]]:
    """The base case document with the axis values set, and the values that applied.

    ``relax.method`` drops the base's keys of another method; a relaxation parameter applies
    only to a variant whose method has it (None in the values that applied, otherwise).
    """
    from gridkit.relaxation import DEFAULT_METHOD, METHODS

    data = copy.deepcopy(dict(base_data))
    applied: dict[str, Any] = {}
    relax = dict(data.get("relax") or {})
    method = params.get("relax.method", relax.get("method", DEFAULT_METHOD))
    own = ({f.name for f in dataclasses.fields(METHODS[method][0])}
           if method in METHODS else set())
    for key, value in params.items():
        table, name = key.split(".", 1)
        if table == "relax":
            if name == "method":
                relax = {k: v for k, v in relax.items() if k in ("enabled", "method") or k in own}
            elif name != "enabled" and name not in own:
                applied[key] = None
                continue
            relax[name] = value
        else:
            data[table] = {**dict(data.get(table) or {}), name: value}
        applied[key] = value
    if relax or "relax" in data:
        data["relax"] = relax
    return data, applied


def _plain(value: Any) -> Any:
    """A resolved Case field as plain, hashable data (see :func:`variant_id`)."""
    from gridkit.design import GuideDesign
    from gridkit.guides import Guide
    from gridkit.nurbs import NurbsCurve
    from gridkit.trim import TrimmedSurface

    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, TrimmedSurface):
        return {"sha256": _surface_digest(value)}
    if isinstance(value, NurbsCurve):
        return _plain(value.to_data())
    if isinstance(value, Guide):
        return {"space": value.space, "tolerance": _plain(value.tolerance),
                "curve": _plain(value.curve)}
    if isinstance(value, GuideDesign):
        return _plain(value.to_data())
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"class": type(value).__name__,
                **{f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}}
    raise TypeError(f"variant_id cannot hash a {type(value).__name__}")


_SURFACE_DIGESTS: dict[int, tuple[Any, str]] = {}


def _surface_digest(trimmed: Any) -> str:
    """sha256 of a trimmed surface's plain data (cached per object: a sweep's variants share
    the base case's surface)."""
    cached = _SURFACE_DIGESTS.get(id(trimmed))
    if cached is not None and cached[0] is trimmed:
        return cached[1]
    text = json.dumps(_plain(trimmed.to_data()), sort_keys=True, separators=(",", ":"))
    digest = hashlib.sha256(text.encode()).hexdigest()
    _SURFACE_DIGESTS[id(trimmed)] = (trimmed, digest)
    return digest


#: Case fields that do not change a variant's results (its name, where it came from, the
#: outputs written)
_NOT_INPUTS = frozenset({"name", "description", "path", "output_formats", "output_options",
                         "surface_file"})


def variant_id(case: Case) -> str:
    """The ID of a variant: a hash of its fully resolved inputs.

    sha256 of the canonical JSON of every field of the :class:`gridkit.cases.Case` that
    changes the results (the surface as the hash of its data, the guides, the grid, the
    flattening, the relaxation method with every parameter, the design; the relaxation
    parameters are left out when relaxation is off), with :data:`ID_FORMAT`; its first
    :data:`ID_DIGITS` hex digits. Names, descriptions, paths and output formats are not inputs.

    Examples
    --------
    >>> from gridkit.cases import load_case
    >>> import dataclasses
    >>> case = load_case("case_studies/stadium/stadium.toml")
    >>> variant_id(case) == variant_id(dataclasses.replace(case, name="other"))
    True
    >>> variant_id(case) == variant_id(dataclasses.replace(case, rod_length=5.0))
    False
    """
    inputs = {f.name: _plain(getattr(case, f.name)) for f in dataclasses.fields(case)
              if f.name not in _NOT_INPUTS}
    if not case.relax_enabled:
        inputs["relax_params"] = None
    text = json.dumps({"format": ID_FORMAT, **inputs}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:ID_DIGITS]


def _combination_indices(ctx: _Ctx, axes: Sequence[Axis], mode: str, samples: int | None,
                         seed: int | None) -> tuple[int, list[int]]:
    total = math.prod(len(a.values) for a in axes)
    if mode == "grid":
        if total > MAX_VARIANTS:
            raise ctx.error("axes", f"give {total} combinations, more than {MAX_VARIANTS}; "
                            "use fewer values or mode = \"random\" with samples")
        return total, list(range(total))
    assert samples is not None and seed is not None
    if samples > total:
        raise ctx.error("samples", f"= {samples} is more than the {total} combinations of the "
                        "axes; use fewer samples or mode = \"grid\"")
    rng = np.random.default_rng(seed)
    return total, sorted(int(i) for i in rng.choice(total, size=samples, replace=False))


def _combination(axes: Sequence[Axis], index: int) -> dict[str, Any]:
    """The ``index``-th combination, the last axis varying fastest."""
    values = {}
    for axis in reversed(axes):
        index, i = divmod(index, len(axis.values))
        values[axis.key] = axis.values[i]
    return {a.key: values[a.key] for a in axes}


def _variant_data(ctx: _Ctx, base_data: Mapping[str, Any], base: Case,
                  params: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    from gridkit.cases.schema import _TOP_KEYS as order

    data, applied = _apply(base_data, params)
    data["output"] = {"formats": list(VARIANT_FORMATS)}
    surface = data.get("surface")
    if isinstance(surface, Mapping) and "file" in surface and base.surface_file is not None:
        data["surface"] = {**surface, "file": str(base.surface_file)}
    # the tables in the order of docs/case-format.md (the variant's case.toml reads that way)
    return {k: data[k] for k in (*order, *data) if k in data}, applied


def _check_values(ctx: _Ctx, base: Case, base_data: Mapping[str, Any],
                  axes: Sequence[Axis]) -> None:
    """Each value of each axis, applied alone to the base case, passes the case schema; a
    relaxation parameter is one of a method some variant uses."""
    import dataclasses

    from gridkit.cases.schema import _vary_case
    from gridkit.relaxation import METHODS

    method_axis = next((a for a in axes if a.key == "relax.method"), None)
    methods = (set(method_axis.values) if method_axis is not None
               else {next(n for n, (cls, _) in METHODS.items() if type(base.relax_params) is cls)})
    for axis in axes:
        table, name = axis.key.split(".", 1)
        if table == "relax" and name not in ("enabled", "method"):
            owners = [n for n, (cls, _) in METHODS.items()
                      if name in {f.name for f in dataclasses.fields(cls)}]
            if not methods & set(owners):
                used = ", ".join(map(repr, sorted(m for m in methods if isinstance(m, str))))
                raise ctx.error(f"axes.{axis.key}", f"is a parameter of method "
                                f"{owners[0]!r} and no variant uses it (relax.method: {used}); "
                                f"set relax.method = {owners[0]!r} in the case or add it to "
                                "axes.relax.method")
    for axis in axes:
        for i, value in enumerate(axis.values):
            where = f"axes.{axis.key}[{i}]" if len(axis.values) > 1 else f"axes.{axis.key}"
            data, _ = _variant_data(ctx, base_data, base, {axis.key: value})
            label = f"{ctx.label}: {where}"
            try:
                _vary_case(base, data, label=label)
            except CaseError as exc:
                text = str(exc)
                own = f"{label}: {axis.key}: "
                message = (f"{label}: {text[len(own):]}" if text.startswith(own) else text)
                raise SweepError(message) from None


def _build_variants(ctx: _Ctx, base: Case, base_data: Mapping[str, Any],
                    axes: Sequence[Axis], indices: Sequence[int]) -> tuple[Variant, ...]:
    from gridkit.cases.schema import _vary_case

    variants: dict[str, Variant] = {}
    for index in indices:
        params = _combination(axes, index)
        data, applied = _variant_data(ctx, base_data, base, params)
        shown = ", ".join(f"{k} = {v!r}" for k, v in params.items())
        try:
            case = _vary_case(base, data, label=f"{ctx.label}: axes ({shown})")
        except CaseError as exc:
            raise SweepError(str(exc)) from None
        vid = variant_id(case)
        if vid in variants:
            continue
        name = f"{base.name}, variant {vid}"
        values = ", ".join(f"{k} = {v!r}" for k, v in applied.items() if v is not None)
        description = f"a sweep variant ({values})" + (
            f" of: {base.description}" if base.description else "")
        data["name"], data["description"] = name, description
        data = {k: data[k] for k in ("name", "description", *data)}
        variants[vid] = Variant(id=vid, params=applied, data=data,
                                case=dataclasses.replace(case, name=name,
                                                         description=description, path=None))
    return tuple(variants.values())


# --------------------------------------------------------------------------- the file
def sweep_from_dict(data: Mapping[str, Any], path: str | os.PathLike[str] | None = None
                    ) -> Sweep:
    """Validate a parsed sweep file and build the :class:`Sweep` with its variants.

    Parameters
    ----------
    data : mapping
        The sweep document (``docs/sweep-format.md``).
    path : path-like, optional
        The file it came from: names it in errors; ``case`` is relative to its directory
        (the current directory when None).

    Raises
    ------
    SweepError
        ``"<file>: <key>: <what is wrong; what would be valid>"`` for any bad key or value.
    CaseError
        The base case file's own error (naming that file and key).

    Examples
    --------
    >>> sweep = sweep_from_dict({
    ...     "case": "case_studies/relaxation_example/relaxation_example.toml",
    ...     "axes": {"grid": {"rod_length": [4.0, 5.0]}, "relax": {"enabled": [False]}}})
    >>> sweep.mode, sweep.keys, len(sweep.variants)
    ('grid', ('grid.rod_length', 'relax.enabled'), 2)
    >>> sweep_from_dict({"case": "case_studies/stadium/stadium.toml",
    ...                  "axes": {"grid": {"rod_length": [4.0, -1.0]}}})
    Traceback (most recent call last):
    ...
    gridkit.errors.SweepError: <sweep dict>: axes.grid.rod_length[1]: must be a positive length ...
    """
    from gridkit.cases.schema import case_from_dict, read_toml

    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise SweepError(f"sweep_from_dict: path must be None or the path of the sweep file, "
                         f"got {type(path).__name__}")
    ctx = _Ctx(Path(path) if path is not None else None)
    if not isinstance(data, Mapping):
        raise ctx.error("", f"a sweep must be a table of keys, got {type_name(data)}")
    data_keys(data, _TOP_KEYS, "", ctx.error)
    if "case" not in data:
        raise ctx.error("case", "missing; a sweep needs case = \"PATH\", the base case file "
                        "(relative to the sweep file)")
    if "axes" not in data:
        raise ctx.error("axes", "missing; a sweep needs an [axes] table, e.g. [axes.grid] "
                        "rod_length = [4.0, 5.0]")
    mode = data_string(data.get("mode", "grid"), "mode", ctx.error)
    if mode not in MODES:
        raise ctx.error("mode", f"must be \"grid\" (every combination) or \"random\" (samples "
                        f"of them), got {mode!r}")
    samples = seed = None
    if mode == "random":
        if "samples" not in data:
            raise ctx.error("samples", "missing; mode = \"random\" needs samples = N (and "
                            "optionally seed = S, default 0)")
        samples = data_integer(data["samples"], "samples", ctx.error, 1, MAX_VARIANTS)
        seed = data_integer(data.get("seed", 0), "seed", ctx.error, 0)
    else:
        for key in ("samples", "seed"):
            if key in data:
                raise ctx.error(key, "is for mode = \"random\"; mode = \"grid\" runs every "
                                "combination")
    name = data_string(data.get("name", ctx.path.stem if ctx.path else "sweep"), "name",
                       ctx.error)
    description = data_string(data.get("description", ""), "description", ctx.error)
    axes = _parse_axes(ctx, data["axes"])
    raw_case = data_string(data["case"], "case", ctx.error)
    case_path = Path(raw_case).expanduser()
    if not case_path.is_absolute():
        case_path = ctx.base / case_path
    if not case_path.is_file():
        raise ctx.error("case", f"no such case file {str(case_path)!r}")
    base_data = read_toml(case_path)
    base = case_from_dict(base_data, case_path.resolve())
    _check_values(ctx, base, base_data, axes)
    total, indices = _combination_indices(ctx, axes, mode, samples, seed)
    variants = _build_variants(ctx, base, base_data, axes, indices)
    return Sweep(name=name, description=description, path=ctx.path, base=base,
                 base_data=dict(base_data), axes=axes, mode=mode, samples=samples, seed=seed,
                 combinations=total, variants=variants)


def load_sweep(path: str | os.PathLike[str]) -> Sweep:
    """Read and validate a TOML sweep file (``docs/sweep-format.md``).

    Raises
    ------
    SweepError
        The file cannot be read, is not TOML, or a key is bad (naming the file and the key).
    CaseError
        The base case file's own error.

    Examples
    --------
    >>> sweep = load_sweep("case_studies/british_museum/case1.sweep.toml")
    >>> sweep.mode, len(sweep.variants), sweep.base.name
    ('grid', 96, 'British Museum Great Court, case 1 (triangle)')
    """
    from gridkit.cases.schema import read_toml

    if not isinstance(path, (str, os.PathLike)):
        raise SweepError(f"load_sweep: path must be the path (str or os.PathLike) of a TOML "
                         f"sweep file, got {type(path).__name__}")
    p = Path(path)
    return sweep_from_dict(read_toml(p, "sweep file", SweepError), p)

