"""Sweep files: a base scenario and axes over scenario keys, validated like a scenario.

A sweep file (docs/sweeps.md) names a base scenario and one or more axes,
each over one scenario key path (``noise.I``, ``spacing``,
``detection.threshold``, ``observers[Ofk2].P0``) or over several keys that
take the same value together (``keys: [noise.I, noise.dI_front]``). Axes
combine as a grid (their product, one dimension per axis) or zipped (one
cell per position, all axes of the same length).

:func:`load_sweep` checks the file itself (keys, values, lengths, names);
:func:`electroloc.sweep.plan.plan_sweep` then builds and validates every
cell's scenario before any work starts.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError, shown
from ..scenario import load_yaml, split_path
from ..scenario.schema import Key, Reader, integer, named_document, number, string, unit_of

__all__ = ["Axis", "FigureSpec", "MAX_CELLS", "MAX_VALUES", "SweepSpec", "check_base_file", "confine_scenario",
           "dimension_name", "load_sweep", "parse_sweep"]

#: The most values one axis may list or generate.
MAX_VALUES = 10_000
#: The most runs per cell, observer and initial estimate.
MAX_RUNS = 10_000_000
#: The most cells one sweep may have (a 300 x 300 grid is 90,000).
MAX_CELLS = 100_000
#: Default runs per task: large enough that the batch vectorisation, not the
#: per-task cost (simulation, bound, filter set-up, transfer), dominates.
DEFAULT_CHUNK = 1000
#: Names the dataset uses for its own dimensions.
RESERVED_NAMES = ("cell", "observer", "start")
#: Statistics a figure may draw; see electroloc.sweep.metrics.METRICS.
REDUCERS = ("mean", "min", "max", "median")

TOP_KEYS = ("name", "description", "scenario", "runs", "chunk", "observers", "combine", "axes", "figures")
AXIS_KEYS = ("key", "keys", "name", "values", "unit")
FIGURE_KEYS = ("x", "y", "metrics", "fixed", "reduce")
_AXIS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]{0,63}")


@dataclass(frozen=True)
class Axis:
    """One axis of a sweep.

    Attributes
    ----------
    name : str
        Its name in the results (sweep.csv's column, the figures; default:
        the key path, with ``[`` ``]`` turned into dots); its netCDF
        dimension is :attr:`dimension`.
    keys : tuple of str
        The scenario key paths that take each value (one, or several tied).
    values : tuple
        The values, in order (floats for ``linspace``/``logspace``).
    spacing : str
        ``list``, ``linspace`` or ``logspace`` (figures draw a logspace axis
        with logarithmic labels).
    unit : str
        The values' unit, for figure labels and the netCDF ``units``
        attribute: as given, or the unit the scenario schema declares for
        the keys (``""`` when they declare none or different ones).
    """

    name: str
    keys: tuple[str, ...]
    values: tuple[Any, ...]
    spacing: str = "list"
    unit: str = ""

    def __len__(self) -> int:
        return len(self.values)

    @property
    def numeric(self) -> bool:
        """Every value is a real number (not a bool), so the axis is a numeric coordinate."""
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)

    def labels(self) -> list[str]:
        """The values as short text, for tables of non-numeric axes and figure ticks."""
        return [value_label(v) for v in self.values]

    @property
    def dimension(self) -> str:
        """The axis's name as an identifier, its dimension in the netCDF dataset: ``detection_threshold``.

        Every character but letters, digits and ``_`` becomes ``_``, so that
        ``ds.detection_threshold`` works in xarray; the axis's name and key
        paths are the dimension's attributes ``axis`` and ``keys``.
        """
        return dimension_name(self.name)

    @property
    def label(self) -> str:
        """The axis's name with its unit, for a figure's axis: ``noise (A)``, ``spacing (m)``."""
        return f"{self.name} ({self.unit})" if self.unit and self.unit != "1" else self.name


@dataclass(frozen=True)
class FigureSpec:
    """One heat map (or, for a one-axis sweep, a line figure) to draw.

    Attributes
    ----------
    x, y : str
        Axis names; ``y`` is None for a line figure.
    metrics : tuple of str
        What to draw, one figure each.
    fixed : mapping
        Other axes held at one of their values.
    reduce : str
        How the remaining axes are reduced: ``mean``, ``min``, ``max`` or ``median``.
    """

    x: str
    y: str | None
    metrics: tuple[str, ...]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    reduce: str = "mean"


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file.

    Attributes
    ----------
    path : str
        The sweep file.
    name, description : str
    scenario : str
        The base scenario's path, resolved against the sweep file's folder.
    runs : int
        Monte Carlo realisations per cell, observer and initial estimate.
    chunk : int
        Realisations per task (the unit of work an engine runs).
    observers : tuple of str or None
        The observers to run (None: all the base scenario declares).
    combine : str
        ``grid`` or ``zip``.
    axes : tuple of Axis
    figures : tuple of FigureSpec or None
        None: the default figures (see :func:`electroloc.sweep.figures.default_figures`).
    raw : mapping
        The file's content, for provenance.
    runs_in_file : int or None
        The file's ``runs`` when ``electroloc sweep --runs`` replaced it (a
        quick look); None when ``runs`` is the file's.
    """

    path: str
    name: str
    description: str
    scenario: str
    runs: int
    chunk: int
    observers: tuple[str, ...] | None
    combine: str
    axes: tuple[Axis, ...]
    figures: tuple[FigureSpec, ...] | None = None
    raw: Any = field(default=None, repr=False, compare=False)
    runs_in_file: int | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        """Cells along each axis (grid), or ``(cells,)`` (zip)."""
        if self.combine == "zip":
            return (len(self.axes[0]),)
        return tuple(len(a) for a in self.axes)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def axis(self, name: str) -> Axis:
        for a in self.axes:
            if a.name == name:
                return a
        raise KeyError(name)


def dimension_name(name: str) -> str:
    """``name`` as an identifier (letters, digits, ``_``): ``detection.threshold`` -> ``detection_threshold``."""
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


def value_label(value: Any) -> str:
    """A value as short, exact-enough text: numbers with 6 significant digits, lists in brackets."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(value_label(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {value_label(v)}" for k, v in value.items()) + "}"
    return str(value)


def load_sweep(path: str | Path, allow: Iterable[str | Path] = (), runs: int | None = None) -> SweepSpec:
    """Read and validate a sweep file (docs/sweeps.md); the cells are built by :func:`plan_sweep`.

    Parameters
    ----------
    path : path
    allow : paths, optional
        Folders the base scenario may also be in (see :func:`confine_scenario`).
    runs : int, optional
        Replaces the file's ``runs`` (``electroloc sweep --runs``, a quick
        look); the file's own is kept as ``runs_in_file``.

    Raises
    ------
    ScenarioError
        One line naming the file and the key, for any problem.
    """
    _check_regular(str(path), "sweep file", "")
    data = load_yaml(path, "sweep file")
    spec = parse_sweep(data, str(path), allow)
    if runs is None or runs == spec.runs:
        return spec
    if not 1 <= runs <= MAX_RUNS:
        raise ScenarioError(str(path), "runs", f"--runs {runs}: must be between 1 and {MAX_RUNS:,}")
    return dataclasses.replace(spec, runs=int(runs), runs_in_file=spec.runs)


def parse_sweep(data: Any, file: str, allow: Iterable[str | Path] = ()) -> SweepSpec:
    """Validate a parsed sweep file; ``file`` names it in errors and anchors the base scenario's path.

    The base scenario must lie in the sweep file's folder or in one of the
    folders ``allow`` names (:func:`confine_scenario`).
    """
    top, name, description = named_document(file, data, TOP_KEYS)
    scenario_name = string(file, "scenario", top.raw("scenario"), Key("scenario", "file"))
    scenario = confine_scenario(file, scenario_name, allow)
    runs = integer(file, "runs", top.raw("runs"), Key("runs", "integer", minimum=1, maximum=MAX_RUNS))
    chunk = integer(file, "chunk", top.raw("chunk", DEFAULT_CHUNK), Key("chunk", "integer", minimum=2,
                                                                        maximum=10_000_000))
    observers = None
    if top.has("observers"):
        raw_obs = top.raw("observers")
        if not isinstance(raw_obs, list) or not raw_obs:
            raise top.error("observers", f"must be a non-empty list of observer names, got {shown(raw_obs)}")
        observers = tuple(string(file, f"observers[{i}]", v, Key("observer", "name")) for i, v in enumerate(raw_obs))
        if len(set(observers)) != len(observers):
            raise top.error("observers", "names an observer twice")
    combine = string(file, "combine", top.raw("combine", "grid"), Key("combine", "choice", choices=("grid", "zip")))
    raw_axes = top.raw("axes")
    if not isinstance(raw_axes, list) or not raw_axes:
        raise top.error("axes", f"must be a non-empty list of axes (key and values), got {shown(raw_axes)}")
    axes = tuple(_axis(file, i, entry) for i, entry in enumerate(raw_axes))
    names = [a.name for a in axes]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ScenarioError(file, f"axes[{i}].name", f"'{n}' names two axes; give each a distinct 'name'")
        same = [j for j, a in enumerate(axes[:i]) if a.dimension == axes[i].dimension]
        if same or axes[i].dimension in RESERVED_NAMES:
            why = (f"axes[{same[0]}] ('{axes[same[0]].name}')" if same else "a dimension the results use already")
            raise ScenarioError(file, f"axes[{i}].name", f"'{n}' is the netCDF dimension '{axes[i].dimension}', as "
                                                         f"is {why}; give the axis another 'name'")
    keys = [(i, k) for i, a in enumerate(axes) for k in a.keys]
    for j, (i, k) in enumerate(keys):
        earlier = [i2 for i2, k2 in keys[:j] if k2 == k]
        if earlier:
            where = "this axis" if earlier[0] == i else f"axes[{earlier[0]}]"
            raise ScenarioError(file, f"axes[{i}]", f"sets '{k}', which {where} sets too")
    if combine == "zip":
        lengths = {len(a) for a in axes}
        if len(lengths) > 1:
            shown_lengths = ", ".join(f"{a.name}: {len(a)}" for a in axes)
            raise top.error("axes", f"combine: zip needs axes of one length, got {shown_lengths}")
        cells = len(axes[0])
    else:
        cells = math.prod(len(a) for a in axes)
    if cells > MAX_CELLS:
        raise top.error("axes", f"make {cells:,} cells; at most {MAX_CELLS:,}: use fewer values")
    spec = SweepSpec(file, name, description, scenario, runs, chunk, observers, combine, axes, None, data)
    figures = None
    if top.has("figures"):
        raw_fig = top.raw("figures")
        if not isinstance(raw_fig, list):
            raise top.error("figures", f"must be a list of figures, got {shown(raw_fig)}")
        figures = tuple(_figure(file, i, entry, spec) for i, entry in enumerate(raw_fig))
    return SweepSpec(file, name, description, scenario, runs, chunk, observers, combine, axes, figures, data)


def confine_scenario(file: str, written: str, allow: Iterable[str | Path] = ()) -> str:
    """The base scenario's path, joined to the sweep file's folder, if it lies where a sweep may read.

    A sweep file can come from anyone, and its ``scenario:`` is read (and
    stored in run.json): so it must resolve, symbolic links followed, to a
    path inside the sweep file's own folder or inside a folder of
    ``allow`` (the person who runs the sweep names those:
    ``--allow-scenarios``). An absolute path outside them, or a ``..`` or a
    link that leads out, is refused before the file is opened, so the
    refusal tells nothing about the file, not even whether it exists.
    While ``electroloc rerun`` runs, the copies it wrote from run.json are
    allowed too (they were confined when the sweep was recorded).

    Returns
    -------
    str
        ``sweep file's folder / written`` as written (not resolved: it is
        what the outputs name).

    Raises
    ------
    ScenarioError
        Keyed ``scenario``.
    """
    folder = Path(file).parent
    joined = folder / written
    if "\x00" in written:
        raise ScenarioError(file, "scenario", "holds a NUL character; it is not a path")
    try:
        resolved = joined.resolve()
        roots = [folder.resolve(), *(Path(a).resolve() for a in allow)]
    except (OSError, RuntimeError, ValueError):
        raise ScenarioError(file, "scenario", f"{shown(written)} cannot be resolved to a file (a loop of links?)") \
            from None
    copy = _rerun_copy_of(str(resolved))
    if copy is not None:  # a re-run reads the stored copy of a recorded base, never the file at that path
        return copy
    if not any(resolved.is_relative_to(root) for root in roots) and str(resolved) not in _rerun_copies():
        raise ScenarioError(file, "scenario", f"{shown(written)} is outside the sweep file's folder ({folder}), "
                                              "links followed; a sweep reads its base scenario only from its own "
                                              "folder or from a folder allowed with --allow-scenarios DIR")
    return str(joined)


def check_base_file(spec: SweepSpec) -> None:
    """Refuse a base scenario that is not a regular file of at most the YAML size limit, before it is opened.

    (A FIFO or a device would block or never end a read.)

    Raises
    ------
    ScenarioError
        Keyed ``scenario`` of the sweep file.
    """
    _check_regular(spec.scenario, "base scenario", spec.path)


def _check_regular(path: str, what: str, sweep_file: str) -> None:
    from ..files import file_kind
    from ..scenario.yamlio import MAX_BYTES

    def refuse(reason: str) -> ScenarioError:
        if sweep_file:
            return ScenarioError(sweep_file, "scenario", f"{path}: {reason}")
        return ScenarioError(path, None, reason)

    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise refuse(f"{what} not found") from None
    except (OSError, ValueError) as exc:
        raise refuse(f"cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise refuse(f"is {file_kind(info.st_mode)}, not a regular file; the {what} must be a regular file")
    if info.st_size > MAX_BYTES:
        raise refuse(f"the {what} is {info.st_size / 2**20:.1f} MiB, larger than {MAX_BYTES // 2**20} MiB")


def _rerun_copy_of(original: str) -> str | None:
    """The copy the active ``electroloc rerun`` wrote of the recorded input ``original`` (None if none, or no re-run).

    A base scenario the sweep file names by an absolute path (allowed with
    ``--allow-scenarios`` when it was recorded) resolves to the original,
    not to its copy: the re-run reads the copy instead, which it may, as it
    replays no ``--allow-scenarios``.
    """
    from .. import provenance

    plan = provenance._RERUN.get()
    if plan is None:
        return None
    for copy, recorded in (getattr(plan, "aliases", None) or {}).items():
        if recorded == original:
            return copy
    return None


def _rerun_copies() -> set[str]:
    """The files the active ``electroloc rerun`` wrote from its record (none outside a re-run)."""
    from .. import provenance

    plan = provenance._RERUN.get()
    return set(getattr(plan, "aliases", None) or ()) if plan is not None else set()


def _axis(file: str, i: int, entry: Any) -> Axis:
    where = f"axes[{i}]"
    r = Reader(file, entry, where)
    r.check_keys(AXIS_KEYS)
    if r.has("key") == r.has("keys"):
        raise r.error(None, "give either 'key' (one key path) or 'keys' (several that take the same value)")
    if r.has("key"):
        keys: tuple[str, ...] = (string(file, r.key("key"), r.raw("key"), Key("key", "string")),)
    else:
        raw_keys = r.raw("keys")
        if not isinstance(raw_keys, list) or not raw_keys:
            raise r.error("keys", f"must be a non-empty list of key paths, got {shown(raw_keys)}")
        keys = tuple(string(file, f"{where}.keys[{j}]", k, Key("key", "string")) for j, k in enumerate(raw_keys))
    for j, k in enumerate(keys):
        at = r.key("key") if r.has("key") else f"{where}.keys[{j}]"
        try:
            split_path(k)
        except ValueError:
            raise ScenarioError(file, at,
                                f"{shown(k)} is not a key path (e.g. noise.I or observers[Ofk2].P0)") from None
    if r.has("name"):
        name = string(file, r.key("name"), r.raw("name"), Key("name", "string"))
    elif len(keys) == 1:
        name = re.sub(r"\[([^\]]*)\]", r".\1", keys[0]).strip(".")
    else:
        raise r.error("name", "an axis over several keys needs a 'name' (its dimension in the results)")
    if not _AXIS_NAME.fullmatch(name) or name in RESERVED_NAMES:
        why = (f"'{name}' is a dimension the results use already" if name in RESERVED_NAMES else
               f"{shown(name)} is not a plain name (a letter or '_', then letters, digits, '_', '.', '-')")
        raise ScenarioError(file, r.key("name") if r.has("name") else where,
                            f"{why}; give the axis a 'name'")
    values, spacing = _values(file, r.key("values"), r.raw("values"))
    if r.has("unit"):
        unit = string(file, r.key("unit"), r.raw("unit"), Key("unit", "string"))
        # '$' and '\\' would be read as math text by matplotlib when the maps are drawn, after all the work.
        if len(unit) > 32 or any(not c.isprintable() or c in "$\\" for c in unit):
            raise r.error("unit", f"must be a short unit such as 'A' or 'm/s' (printable, no '$' or '\\'), "
                                  f"got {shown(unit)}")
    else:
        declared = {unit_of(k) for k in keys}
        unit = declared.pop() if len(declared) == 1 else ""
    return Axis(name, keys, values, spacing, unit)


def _values(file: str, where: str, raw: Any) -> tuple[tuple[Any, ...], str]:
    """The values of an axis: a list, or ``{linspace: [start, stop, num]}`` / ``{logspace: ...}``."""
    if isinstance(raw, list):
        if not raw:
            raise ScenarioError(file, where, "is an empty list; an axis needs at least one value")
        if len(raw) > MAX_VALUES:
            raise ScenarioError(file, where, f"lists {len(raw):,} values; at most {MAX_VALUES:,}")
        for j, v in enumerate(raw):
            if v is None:
                raise ScenarioError(file, f"{where}[{j}]", "has no value")
        return tuple(raw), "list"
    if not isinstance(raw, Mapping) or len(raw) != 1 or next(iter(raw)) not in ("linspace", "logspace"):
        raise ScenarioError(file, where, "must be a list of values, {linspace: [start, stop, num]} or "
                                         f"{{logspace: [start, stop, num]}}, got {shown(raw)}")
    kind, args = next(iter(raw.items()))
    at = f"{where}.{kind}"
    if isinstance(args, Mapping):
        r = Reader(file, args, at)
        r.check_keys(("start", "stop", "num"))
        args = [r.raw("start"), r.raw("stop"), r.raw("num")]
    if not isinstance(args, list) or len(args) != 3:
        raise ScenarioError(file, at, f"must be [start, stop, num] or {{start, stop, num}}, got {shown(args)}")
    start = number(file, f"{at}.start", args[0])
    stop = number(file, f"{at}.stop", args[1])
    num = integer(file, f"{at}.num", args[2], Key("num", "integer", minimum=1, maximum=MAX_VALUES))
    if kind == "logspace":
        if start <= 0 or stop <= 0:
            raise ScenarioError(file, at, f"start and stop are the end values themselves (not exponents) and must "
                                          f"be > 0, got {start:g} and {stop:g}")
        # Computed from the exponents, like numpy.geomspace, but with the ends
        # exactly as written (no round trip through log10 at the ends).
        values = [start] if num == 1 else [float(v) for v in np.geomspace(start, stop, num)]
        if num > 1:
            values[0], values[-1] = start, stop
    else:
        values = [float(v) for v in np.linspace(start, stop, num)]
    return tuple(values), kind


def _figure(file: str, i: int, entry: Any, spec: SweepSpec) -> FigureSpec:
    from .metrics import METRICS

    where = f"figures[{i}]"
    r = Reader(file, entry, where)
    r.check_keys(FIGURE_KEYS)
    names = [a.name for a in spec.axes]

    def axis_name(key: str) -> str:
        value = string(file, r.key(key), r.raw(key), Key(key, "string"))
        if value not in names:
            raise r.error(key, f"no axis is named {shown(value)}; the axes are {', '.join(names)}")
        return value

    x = axis_name("x")
    y = axis_name("y") if r.has("y") else None
    if y == x:
        raise r.error("y", "must be another axis than x")
    if spec.combine == "zip" and y is not None:
        raise r.error("y", "a zipped sweep has one dimension (its cells); a heat map needs combine: grid")
    metrics = tuple(METRICS) if not r.has("metrics") else None
    if metrics is None:
        raw_m = r.raw("metrics")
        raw_m = [raw_m] if isinstance(raw_m, str) else raw_m
        if not isinstance(raw_m, list) or not raw_m:
            raise r.error("metrics", f"must be a metric name or a list of them, got {shown(raw_m)}")
        for j, m in enumerate(raw_m):
            if m not in METRICS:
                raise ScenarioError(file, f"{where}.metrics[{j}]", f"unknown metric {shown(m)}; expected one of "
                                                                   f"{', '.join(METRICS)}")
        metrics = tuple(raw_m)
    fixed: dict[str, Any] = {}
    if r.has("fixed"):
        fr = r.sub("fixed")
        fr.check_keys([n for n in names if n not in (x, y)] or ["(no other axis)"])
        for n in fr.data:
            axis = spec.axis(n)
            value = fr.data[n]
            if not any(_same(value, v) for v in axis.values):
                raise fr.error(n, f"{shown(value)} is not a value of the axis; its values are "
                                  f"{', '.join(axis.labels()[:8])}{', ...' if len(axis) > 8 else ''}")
            fixed[n] = value
    reduce = string(file, r.key("reduce"), r.raw("reduce", "mean"), Key("reduce", "choice", choices=REDUCERS))
    return FigureSpec(x, y, metrics, fixed, reduce)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0) or a == b
    return a == b
