"""Observation stage: simulate a scenario, then estimate on each sensor's log; Table II.

``observe`` is :func:`electroloc.simulate.simulate` followed by
:func:`electroloc.estimate.estimate` on every observed sensor's simulated
log: the filters see only what a robot would record (the measured inputs
and the noisy channels), exactly as on a recorded log.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ElectrolocError, shown
from .estimate import (
    TABLE2_COLUMNS,
    Estimation,
    ObserverRun,
    build_filter,
    detection_start,
    estimate,
    run_metrics,
    table2,
)
from .estimate import estimates_table as _estimates_table
from .logs import Log
from .scenario import Scenario
from .simulate import Simulation


@dataclass(frozen=True)
class Observation:
    """What :func:`observe` returns: the simulation and an :class:`Estimation` per observed sensor."""

    simulation: Simulation
    estimations: Mapping[str, Estimation]

    @property
    def scenario(self) -> Scenario:
        return self.simulation.scenario

    @property
    def runs(self) -> dict[str, ObserverRun]:
        """Every observer's runs by name, in the scenario's order."""
        merged = {}
        for spec in self.scenario.observers:
            for est in self.estimations.values():
                if spec.name in est.runs:
                    merged[spec.name] = est.runs[spec.name]
        return merged

    def log_of(self, observer: str) -> Log:
        """The log an observer ran on."""
        for est in self.estimations.values():
            if observer in est.runs:
                return est.log
        raise KeyError(observer)

    def to_frame(self):
        """``estimates.csv`` as a DataFrame."""
        return estimates_table_of([self])


def check_observer_names(scenarios: Sequence[Scenario], names: Iterable[str] | None) -> tuple[str, ...] | None:
    """Validate ``--observer`` names against the scenarios' declarations.

    Raises
    ------
    ElectrolocError
        A name no scenario declares (the message lists those declared).
    ScenarioError
        A scenario would run no observer: it declares none, or none of the
        names given.
    """
    names = tuple(dict.fromkeys(names)) if names else None
    for sc in scenarios:
        if not sc.observers:
            raise sc.error("observers", "declares no observer, so there is nothing to observe")
        if names and not any(o.name in names for o in sc.observers):
            raise sc.error("observers", f"declares none of the observers asked for ({shown(', '.join(names))[1:-1]}); "
                                        f"it declares {', '.join(o.name for o in sc.observers)}")
    if not names:
        return None
    declared = list(dict.fromkeys(o.name for sc in scenarios for o in sc.observers))
    unknown = [n for n in names if n not in declared]
    if unknown:
        listed = ", ".join(declared) if declared else "none"
        raise ElectrolocError(f"--observer: unknown observer {shown(unknown[0])}; the scenarios declare: {listed}")
    return names


def observe(
    simulation: Simulation,
    names: Iterable[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Observation:
    """Run the scenario's observers (or those in ``names``) on each sensor's simulated log.

    Parameters
    ----------
    simulation : Simulation
        From :func:`electroloc.simulate.simulate`.
    names : iterable of str, optional
        Observer names to run; those the scenario does not declare are
        skipped (see :func:`check_observer_names` for validation).
    progress : callable, optional
        Receives one line per observer.

    Returns
    -------
    Observation
    """
    scenario = simulation.scenario
    wanted = None if names is None else set(names)
    estimations = {}
    for sensor in dict.fromkeys(o.sensor for o in scenario.observers if wanted is None or o.name in wanted):
        estimations[sensor] = estimate(simulation.log(sensor), scenario, names, progress)
    return Observation(simulation, estimations)


def estimates_table_of(observations: Sequence) -> object:
    """``estimates.csv`` of observations or estimations, rows by observer, initial estimate, time."""
    ests = []
    for obs in observations:
        ests += list(obs.estimations.values()) if isinstance(obs, Observation) else [obs]
    return _estimates_table(ests)


def _cell(value, fmt: str = "{:.2f}") -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "-"
    return fmt.format(value)


def table2_markdown(table, observations: Sequence[Observation]) -> str:
    """Table II in Markdown, each row beside the paper's values (``paper_reference``)."""
    refs = {obs.scenario.name: obs.scenario.paper_reference for obs in observations}
    inits = {(obs.scenario.name, name): run.spec.initial_estimates
             for obs in observations for name, run in obs.runs.items()}
    lines = [
        "# Table II: convergence time and wall distance",
        "",
        "Convergence time is counted from detection; the distance is the true `d` at convergence. "
        "'-' means the estimate never stayed within tolerance until the end. The paper's values "
        "are from its Table II (one run each; it gives one row per test and observer).",
        "",
        "| test | observer | initial estimate (m, rad) | detection (s) | convergence time (s) | paper (s) "
        "| distance (m) | paper (m) | converged to | diverged |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in table.itertuples(index=False):
        ref = refs.get(row.test, {}).get(row.observer, {})
        d0, a0 = inits[(row.test, row.observer)][row.init]
        lines.append(
            f"| {row.test} | {row.observer} | [{d0:g}, {a0:g}] | {_cell(row.detection_time)} "
            f"| {_cell(row.convergence_time)} | {_cell(ref.get('convergence_time'), '{:g}')} "
            f"| {_cell(row.convergence_distance)} | {_cell(ref.get('convergence_distance'), '{:g}')} "
            f"| {row.converged_to} | {'yes' if row.diverged else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def estimates_table(observation) -> object:
    """``estimates.csv`` of one observation (or estimation) as a DataFrame."""
    return estimates_table_of([observation])


__all__ = [
    "TABLE2_COLUMNS", "Observation", "ObserverRun", "build_filter", "check_observer_names", "detection_start",
    "estimates_table", "estimates_table_of", "observe", "run_metrics", "table2", "table2_markdown",
]
