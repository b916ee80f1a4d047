"""Running a sweep: the units not yet stored, as tasks on an engine, reduced and stored as they complete.

:func:`run_sweep` takes a plan (:func:`~electroloc.sweep.plan.plan_sweep`),
a cell store and an engine. Units whose key is in the store are reused;
the others are split into tasks, run on the engine, and each unit is
reduced (:func:`~electroloc.sweep.metrics.unit_metrics`, from its chunks
in run order) and written to the store the moment its last chunk is in,
so an interrupted sweep keeps every unit it finished. A failed task stops
the sweep with an error naming its cell; what was stored stays stored.

:func:`write_outputs` writes the tables and figures of a result into a
folder: ``sweep.csv`` always, ``sweep.nc`` when xarray is installed, and
the maps.
"""

from __future__ import annotations

import contextlib
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from ..errors import ElectrolocError
from ..progress import ProgressBar
from .engines import InProcess, TaskFailed
from .metrics import unit_metrics
from .plan import SweepPlan, Unit, chunk_sizes
from .results import SweepResult, have_xarray, write_netcdf
from .store import CellStore
from .verify import check_record
from .work import run_task

__all__ = ["SweepRun", "collect", "published_cells", "run_sweep", "stored_records", "write_outputs"]


class SweepRun:
    """What :func:`run_sweep` did: the result, how many units it computed and reused, and the filter steps run."""

    def __init__(self, result: SweepResult, computed: int, reused: int, steps: int):
        self.result = result
        self.computed = computed
        self.reused = reused
        self.steps = steps


def run_sweep(
    plan: SweepPlan,
    store: CellStore,
    engine=None,
    *,
    report: Callable[[str], None] | None = None,
    stream: TextIO | None = None,
    interval: float = 5.0,
) -> SweepRun:
    """Compute every unit of ``plan`` not in ``store``, store each as it completes, and return the result.

    Parameters
    ----------
    plan : SweepPlan
    store : CellStore
        Where units are read from and written to (created if missing).
    engine : InProcess, LocalProcesses or DaskEngine, optional
        Default: in this process.
    report : callable, optional
        Receives one line before the work (what is reused, what is left).
    stream : file, optional
        Where the progress bar goes (default stderr): a bar on a terminal,
        else a line every ``interval`` seconds, with an ETA.

    Raises
    ------
    ElectrolocError
        A task failed (its message names the cell and observer); the units
        completed before it are in the store.
    """
    engine = engine or InProcess()
    report = report or (lambda line: None)
    store.create()
    # Every stored result this sweep needs is checked before any work: a
    # damaged or changed cell file stops the sweep now, not after hours.
    have = set(stored_records(plan, store))
    todo = [u for u in plan.units if u.key not in have]
    reused = len(plan.units) - len(todo)
    # Units of equal keys have one result (an observer's unit does not
    # depend on an axis over another observer's keys): computed once.
    first_of_key: dict[str, Unit] = {}
    for u in todo:
        first_of_key.setdefault(u.key, u)
    tasks = plan.tasks(list(first_of_key.values()))
    spec = plan.spec
    steps = {u.index: u.n_starts * (u.cell.scenario.n_steps + 1) for u in plan.units}
    # Progress is counted in filter steps (one run, one sample): what the work costs.
    expected = [t.n_runs * steps[t.unit] for t in tasks]
    total = sum(expected)
    cells_todo = {u.cell.index for u in todo}
    units_left_in_cell: defaultdict[int, int] = defaultdict(int)
    sharing: defaultdict[str, list] = defaultdict(list)
    for u in todo:
        units_left_in_cell[u.cell.index] += 1
        sharing[u.key].append(u)
    n_obs = len(plan.observers)
    report(f"sweep {spec.name}: {spec.n_cells} cells x {n_obs} observer(s), {spec.runs} runs per initial estimate; "
           + (f"{reused} of {len(plan.units)} (cell, observer) results reused from {store.path}; " if reused else "")
           + (f"{len(tasks)} task(s) of up to {spec.chunk} runs on {_engine_name(engine)}" if tasks else
              "nothing left to compute"))
    if tasks:
        n_chunks = len(chunk_sizes(spec.runs, spec.chunk))
        parts: dict[int, dict[int, dict]] = defaultdict(dict)
        counted = [0] * len(tasks)
        cells_done = 0
        label = lambda: f"sweep {spec.name} ({cells_done}/{len(cells_todo)} cells)"  # noqa: E731
        bar = ProgressBar(total, label(), stream, unit="filter steps", interval=interval)

        def on_step(i: int) -> None:
            counted[i] += tasks[i].n_runs
            bar.update(tasks[i].n_runs)

        bar.begin()
        try:
            with contextlib.closing(engine.run(run_task, tasks, on_step)) as results:
                try:
                    for i, out in results:
                        if i is None:  # no task completed for a while: let the bar write its line
                            bar.update(0)
                            continue
                        unit = plan.units[out["unit"]]
                        parts[unit.index][out["first_run"]] = out
                        if len(parts[unit.index]) == n_chunks:
                            store.write(unit.key, _unit_record(plan, unit, parts.pop(unit.index)))
                            for same in sharing[unit.key]:
                                units_left_in_cell[same.cell.index] -= 1
                                if units_left_in_cell[same.cell.index] == 0:
                                    cells_done += 1
                        bar.label = label()
                        bar.update(expected[i] - counted[i])
                        counted[i] = expected[i]
                except TaskFailed as exc:
                    raise ElectrolocError(f"{tasks[exc.index].label}: {exc.reason}") from None
        except BaseException:
            if bar.tty and bar.drawn_at is not None:  # end the bar's line; it is not "done"
                bar.stream.write("\n")
                bar.stream.flush()
            raise
        bar.close()
    return SweepRun(collect(plan, store), len(todo), reused, total)


def _unit_record(plan: SweepPlan, unit, chunks: dict[int, dict]) -> dict:
    """A unit's stored record from its chunk results (ordered by first run, so any chunking gives the same)."""
    from .. import __version__

    ordered = [chunks[k] for k in sorted(chunks)]
    first = ordered[0]
    metrics = [unit_metrics([c["records"][s] for c in ordered], *first["pcrb"]) for s in range(unit.n_starts)]
    coords = {a.name: a.values[p] for a, p in zip(plan.spec.axes, unit.cell.position)}
    return {"cell": unit.cell.index, "coords": coords, "observer": unit.observer, "filter": first["filter"],
            "runs": plan.spec.runs, "inits": [list(x) for x in first["inits"]], "metrics": metrics,
            "electroloc": __version__}


def stored_records(plan: SweepPlan, store: CellStore) -> dict[str, dict]:
    """The records in ``store`` of the keys ``plan`` needs, each read and checked; absent keys left out.

    Raises
    ------
    CellError
        A cell file of a needed key is there but is not a record electroloc
        could have written for its unit (:func:`~electroloc.sweep.verify.check_record`):
        one line naming the file and the key.
    """
    present = store.keys()
    out: dict[str, dict] = {}
    for u in plan.units:
        if u.key in out or u.key not in present:
            continue
        rec = store.read(u.key)
        if rec is not None:
            out[u.key] = check_record(rec, u.key, u, plan.spec.runs, str(store.file(u.key)))
    return out


def collect(plan: SweepPlan, store: CellStore) -> SweepResult:
    """The result of a sweep whose units are all in ``store``, every record read and checked again.

    Raises
    ------
    ElectrolocError
        A unit is missing; or (CellError) its file is not a record
        electroloc could have written for it.
    """
    stored = stored_records(plan, store)
    records, filters = {}, {}
    for u in plan.units:
        rec = stored.get(u.key)
        if rec is None:
            raise ElectrolocError(f"{store.file(u.key)}: the result of cell {u.cell.index} ({u.cell.label}), "
                                  f"observer {u.observer} is missing; run the sweep again")
        records[(u.cell.index, u.observer)] = rec
        filters[u.observer] = rec["filter"]
    return SweepResult(plan.spec, plan.observers, filters, tuple(c.position for c in plan.cells), records)


def published_cells(plan: SweepPlan, result: SweepResult) -> dict[str, dict]:
    """The cell files to publish, key -> record, from the checked records of ``result``.

    One file per distinct key; its ``cell`` and ``coords`` name the first
    cell of this sweep that uses it (a record reused from an earlier,
    different sweep named the cell it was computed for then).
    """
    out: dict[str, dict] = {}
    for u in plan.units:
        if u.key in out:
            continue
        rec = dict(result.records[(u.cell.index, u.observer)])
        rec["cell"] = u.cell.index
        rec["coords"] = {a.name: a.values[p] for a, p in zip(plan.spec.axes, u.cell.position)}
        out[u.key] = rec
    return out


def write_outputs(result: SweepResult, folder: str | Path, figure_format: str = "png",
                  report: Callable[[str], None] | None = None) -> list[Path]:
    """Write ``sweep.csv``, ``sweep.nc`` (with xarray) and the maps of ``result`` into ``folder``.

    Returns
    -------
    list of Path
        The files written.
    """
    from ..plotting import save
    from ..tables import write_csv
    from .figures import default_figures, draw_figure, figure_names

    report = report or (lambda line: None)
    folder = Path(folder)
    written = [write_csv(result.to_frame(), folder / "sweep.csv")]
    if have_xarray():
        written.append(write_netcdf(result, folder / "sweep.nc"))
    else:
        report('sweep.nc not written: the netCDF dataset needs xarray (pip install "electroloc[dask]"); '
               "sweep.csv holds the same numbers")
    specs = list(result.spec.figures) if result.spec.figures is not None else default_figures(result)
    for spec, names in zip(specs, figure_names(specs)):
        for metric, stem in zip(spec.metrics, names):
            fig = draw_figure(result, spec, metric)
            written.append(save(fig, folder / "maps" / f"{stem}.{figure_format}"))
    return written


def _engine_name(engine) -> str:
    workers = getattr(engine, "workers", 1)
    if isinstance(engine, InProcess):
        return "this process"
    return f"{engine.name} ({workers} worker{'s' if workers != 1 else ''})"
