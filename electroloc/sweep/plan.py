"""From a sweep file to work: every cell's scenario validated, units keyed by hash, tasks of runs.

* A **cell** is one point of the sweep: the base scenario with the axes'
  values set (:func:`electroloc.scenario.override`, which validates the
  changed copy again, so derived defaults such as ``R = diag(noise^2)``
  follow), then simulated once to check the trajectory stays in every
  model's domain. Every cell is built before any work starts; an error
  names the cell.
* A **unit** is one (cell, observer): what is stored, and what resumption
  skips. Its key is the SHA-256 of everything its result depends on (the
  cell's scenario without the other observers, the content of the files it
  reads, the runs, and the versions of electroloc, numpy and the plugins
  it uses), so a changed base scenario recomputes only the units it
  changes: a new ``Q`` for one observer leaves the other's results alone.
  Units of equal keys (an observer's units across an axis over another
  observer's keys, or two cells of one scenario) are one result: computed
  once, stored in one file.
* A **task** is a chunk of a unit's runs (``chunk`` runs, about 1,000 by
  default): what an engine runs. Its result depends only on the unit and
  the run indices (run ``i``'s noise depends only on the seed, the sensor
  and ``i``), so any chunking gives the same per-run results.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ElectrolocError, ScenarioError
from ..scenario import Scenario, load_scenario, override, split_path
from .spec import Axis, SweepSpec, check_base_file, value_label

__all__ = ["Cell", "SweepPlan", "Task", "Unit", "check_resources", "chunk_sizes", "plan_sweep", "unit_key"]

#: Tag of the unit key's content; bumped when what a unit computes changes.
UNIT_FORMAT = "electroloc-sweep-unit/1"
#: Scenario keys that do not change a Monte Carlo result.
_INERT_KEYS = ("name", "description", "paper_reference", "observability")


@dataclass(frozen=True)
class Cell:
    """One point of the sweep.

    Attributes
    ----------
    index : int
        Position in the sweep's order (row-major over the axes for a grid).
    position : tuple of int
        Index along each axis (grid), or ``(index,)`` repeated per axis (zip).
    changes : dict
        Key path -> value set on the base scenario.
    scenario : Scenario
        The validated scenario of the cell.
    label : str
        ``axis=value, ...``, for messages.
    """

    index: int
    position: tuple[int, ...]
    changes: dict
    scenario: Scenario
    label: str


@dataclass(frozen=True)
class Unit:
    """One (cell, observer): the unit of storage and resumption."""

    index: int
    cell: Cell
    observer: str
    key: str
    n_starts: int


@dataclass(frozen=True)
class Task:
    """A chunk of one unit's runs: what an engine runs (picklable; the scenario travels with it)."""

    unit: int
    key: str
    scenario: Scenario
    observer: str
    first_run: int
    n_runs: int
    label: str


@dataclass(frozen=True)
class SweepPlan:
    """A sweep made concrete: its cells and units, in order."""

    spec: SweepSpec
    base: Scenario
    observers: tuple[str, ...]
    cells: tuple[Cell, ...]
    units: tuple[Unit, ...]

    def unit(self, cell: int, observer: str) -> Unit:
        return self.units[cell * len(self.observers) + self.observers.index(observer)]

    def tasks(self, units: Sequence[Unit]) -> list[Task]:
        """The tasks of ``units``, unit by unit, each unit's chunks in run order."""
        out = []
        for u in units:
            first = 0
            for n in chunk_sizes(self.spec.runs, self.spec.chunk):
                out.append(Task(u.index, u.key, u.cell.scenario, u.observer, first, n,
                                f"cell {u.cell.index} ({u.cell.label}), observer {u.observer}"))
                first += n
        return out


def chunk_sizes(runs: int, chunk: int) -> list[int]:
    """Split ``runs`` into the fewest chunks of at most ``chunk`` runs, of sizes differing by at most one."""
    n = -(-int(runs) // int(chunk))
    base, extra = divmod(int(runs), n)
    return [base + 1] * extra + [base] * (n - extra)


def _positions(spec: SweepSpec) -> list[tuple[int, ...]]:
    if spec.combine == "zip":
        return [(i,) * len(spec.axes) for i in range(len(spec.axes[0]))]
    return list(itertools.product(*(range(len(a)) for a in spec.axes)))


def _changes(axes: Sequence[Axis], position: Sequence[int]) -> dict:
    return {key: axis.values[i] for axis, i in zip(axes, position) for key in axis.keys}


def _label(axes: Sequence[Axis], position: Sequence[int]) -> str:
    return ", ".join(f"{a.name}={value_label(a.values[i])}" for a, i in zip(axes, position))


def plan_sweep(spec: SweepSpec, check_domain: bool = True) -> SweepPlan:
    """Build and validate every cell of ``spec`` before any work.

    Parameters
    ----------
    spec : SweepSpec
    check_domain : bool
        Also simulate each cell's true trajectory (milliseconds each), so
        that a value that drives the robot out of a model's domain fails
        here, naming the cell, rather than in a worker.

    Raises
    ------
    ScenarioError
        The base scenario is invalid; an axis names a key the scenario's
        schema does not have; an observer the base does not declare; a
        cell's scenario is invalid (the message names the cell and its
        values).
    """
    check_base_file(spec)
    base = load_scenario(spec.scenario)
    _check_spellings(spec, base)
    declared = [o.name for o in base.observers]
    if spec.observers is None:
        observers = tuple(declared)
    else:
        for i, name in enumerate(spec.observers):
            if name not in declared:
                raise ScenarioError(spec.path, f"observers[{i}]", f"{spec.scenario} declares no observer '{name}'; "
                                                                  f"it declares {', '.join(declared)}")
        observers = tuple(o for o in declared if o in spec.observers)
    if not observers:
        raise ScenarioError(spec.path, "scenario", f"{spec.scenario} declares no observers; a sweep runs observers")
    # Each axis on its own first: an unknown key is the axis's fault, named as such.
    for i, axis in enumerate(spec.axes):
        try:
            override(base, {k: axis.values[0] for k in axis.keys})
        except ScenarioError as exc:
            raise ScenarioError(spec.path, f"axes[{i}]", f"({', '.join(axis.keys)}) {exc}") from None
    cells = []
    n_cells = spec.n_cells
    for index, position in enumerate(_positions(spec)):
        label = _label(spec.axes, position)
        changes = _changes(spec.axes, position)
        try:
            sc = override(base, changes)
            if check_domain:
                from ..simulate import simulate

                simulate(sc)
        except ElectrolocError as exc:
            raise ScenarioError(spec.path, f"cell {index} of {n_cells}", f"({label}) {exc}") from None
        cells.append(Cell(index, tuple(position), changes, sc, label))
    units: list[Unit] = []
    for cell in cells:
        for name in observers:
            spec_o = next(o for o in cell.scenario.observers if o.name == name)
            units.append(Unit(len(units), cell, name, unit_key(cell.scenario, name, spec.runs),
                              len(spec_o.initial_estimates)))
    return SweepPlan(spec, base, observers, tuple(cells), tuple(units))


def _canonical(raw: Any, path: str) -> tuple:
    """The steps of a key path in ``raw``, a list entry always by its index (``observers[Ofk2]`` is ``observers[1]``).

    ``noise.I`` and ``noise[I]``, ``observers[Ofk2].P0`` and ``observers[1].P0``
    or ``observers.Ofk2.P0`` all lead to one key; this gives them one spelling.
    """
    steps: list[Any] = []
    node = raw
    for part in split_path(path):
        if isinstance(node, list):
            index = part if isinstance(part, int) and 0 <= part < len(node) else next(
                (j for j, item in enumerate(node) if isinstance(item, dict) and item.get("name") == part), None)
            steps.append(("item", index if index is not None else part))
            node = node[index] if index is not None else None
        else:
            steps.append(("key", str(part)))
            node = node.get(part) if isinstance(node, dict) else None
    return tuple(steps)


def _check_spellings(spec: SweepSpec, base: Scenario) -> None:
    """Refuse two axis keys that are one key (or one inside the other) under two spellings, before any work.

    The later would silently overwrite the earlier in every cell (and the
    cells then repeat one another).
    """
    seen: list[tuple[tuple, int, str]] = []
    for i, axis in enumerate(spec.axes):
        for key in axis.keys:
            try:
                steps = _canonical(base.raw, key)
            except ValueError:
                continue  # not a key path: the axis's own check names it
            for other_steps, j, other in seen:
                n = min(len(steps), len(other_steps))
                if steps[:n] == other_steps[:n]:
                    where = "this axis" if j == i else f"axes[{j}]"
                    how = ("is the same key as" if len(steps) == len(other_steps) else
                           "lies inside" if len(steps) > len(other_steps) else "holds")
                    raise ScenarioError(spec.path, f"axes[{i}]", f"'{key}' {how} '{other}' of {where} (one key "
                                                                 "under two spellings); set each key on one axis, "
                                                                 "spelt once")
            seen.append((steps, i, key))


def unit_key(scenario: Scenario, observer: str, runs: int) -> str:
    """The SHA-256 (hex) of everything the Monte Carlo result of ``observer`` in ``scenario`` depends on.

    The scenario's content as validated again (with the other observers
    left out, and the keys that change no result: name, description,
    paper_reference, observability), the bytes of every file it reads, the
    number of runs, and the versions of electroloc, numpy, the sensor
    models it uses and the observer's filter plugin. The chunking is not
    part of it: it does not change the result.
    """
    import numpy as np

    from .. import __version__
    from ..plugins import OBSERVER_GROUP, provider
    from ..provenance import model_providers, sha256_bytes

    raw = {k: v for k, v in dict(scenario.raw).items() if k not in _INERT_KEYS}
    index = [o.name for o in scenario.observers].index(observer)
    raw["observers"] = [scenario.raw["observers"][index]]
    files = {}
    from ..files import read_bounded
    from ..scenario.build import MAX_CSV_BYTES

    for f in scenario.input_files:
        files[f] = sha256_bytes(read_bounded(Path(f), MAX_CSV_BYTES, "inputs file", error=lambda file, _key, reason:
                                             ElectrolocError(f"{scenario.path}: cannot read {file}: {reason}")))
    spec = scenario.observers[index]
    content = {
        "format": UNIT_FORMAT,
        "scenario": raw,
        "files": files,
        "runs": int(runs),
        "electroloc": __version__,
        "numpy": np.__version__,
        "models": model_providers([scenario]),
        "filter": [spec.filter, *provider(OBSERVER_GROUP, spec.filter)],
    }
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), default=_plain)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _plain(value: Any) -> Any:
    if isinstance(value, (tuple, set)):
        return list(value)
    return str(value)


def check_resources(plan: SweepPlan, workers: int = 1) -> None:
    """Refuse, before any work, tasks that would not fit in this machine's memory ``workers`` at a time.

    Each task holds one chunk of runs (the peak of
    :func:`electroloc.resources.estimate_montecarlo` for its cell, observer
    and chunk size); ``workers`` of them run at once. (On Dask the workers'
    memory is the cluster's to manage: pass ``workers=0`` to skip the check.)

    Raises
    ------
    ResourceError
        The estimate exceeds 90 % of the available memory (cgroup and
        rlimit included); the message says which key to change (``chunk``).
    """
    from ..errors import ResourceError
    from ..resources import USABLE_FRACTION, available_memory, estimate_montecarlo, format_bytes

    memory = available_memory()
    if memory is None or workers < 1 or not plan.units:
        return
    chunk = max(chunk_sizes(plan.spec.runs, plan.spec.chunk))
    budget = USABLE_FRACTION * memory.bytes
    # One representative cell per (samples, observer): the tasks that differ in size.
    cases = {(u.cell.scenario.n_steps, u.observer): u for u in plan.units}

    def need(runs: int) -> tuple[int, Any]:
        """The largest task's peak at ``runs`` per task, times the tasks at once, and its unit."""
        peaks = [(estimate_montecarlo([u.cell.scenario], max(runs, 2), [u.observer]).peak, u)
                 for u in cases.values()]
        peak, unit = max(peaks, key=lambda p: p[0])
        return peak * workers, unit

    needed, unit = need(chunk)
    if needed <= budget:
        return
    lo, hi = 1, chunk  # the largest chunk that fits, by bisection on the estimate (it is not linear)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if need(mid)[0] <= budget:
            lo = mid
        else:
            hi = mid - 1
    where = (f"{plan.spec.path}: chunk: {workers} task(s) of {chunk} runs at once would need about "
             f"{format_bytes(needed)}, and {format_bytes(memory.bytes)} is available ({memory.source})")
    if need(lo)[0] <= budget and lo >= 2:
        advice = f"; set chunk to at most {lo}" + (" or use fewer --workers" if workers > 1 else "")
    else:
        advice = (f"; even {workers} task(s) of 2 runs do not fit: cell {unit.cell.index}'s scenario is too long "
                  "(raise dt or shorten duration in the base scenario or an axis)"
                  + (", or use fewer --workers" if workers > 1 else ""))
    raise ResourceError(where + advice, key="chunk", needed=float(needed), available=float(memory.bytes))
