"""Observation stage: run a scenario's observers on its simulated measurements, build Table II.

For each observer the scenario declares, the filter plugin it names runs on
its sensor's noisy measurements, once per initial estimate (the initial
estimates form one batch). The observer is gated by detection (Sec. III-B):
it starts at the first sample where the measured detection channel departs
from its free value by more than the scenario's threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from . import metrics
from .errors import ElectrolocError
from .motion import StepInputs, wrap_angle
from .observers.base import FilterProblem, FilterResult, run_filter
from .plugins import load_observer, load_sensor
from .scenario import ObserverSpec, Scenario
from .simulate import Simulation

TABLE2_COLUMNS = (
    "test", "observer", "init", "detection_time", "convergence_time", "convergence_distance", "converged_to", "diverged",
)


@dataclass(frozen=True)
class ObserverRun:
    """One observer's batch of runs (one per initial estimate).

    Attributes
    ----------
    spec : ObserverSpec
        The scenario's declaration.
    result : FilterResult
        Estimates, covariances and flags at every sample, shape ``(T, N, ...)``.
    start : ndarray of int (N,)
        The detection sample of each run (``T`` if never detected).
    """

    spec: ObserverSpec
    result: FilterResult
    start: np.ndarray


@dataclass(frozen=True)
class Observation:
    """What :func:`observe` returns: the simulation and its observers' runs, by observer name."""

    simulation: Simulation
    runs: Mapping[str, ObserverRun]

    @property
    def scenario(self) -> Scenario:
        return self.simulation.scenario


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
            raise sc.error("observers", f"declares none of the observers asked for ({', '.join(names)}); "
                                        f"it declares {', '.join(o.name for o in sc.observers)}")
    if not names:
        return None
    declared = list(dict.fromkeys(o.name for sc in scenarios for o in sc.observers))
    unknown = [n for n in names if n not in declared]
    if unknown:
        listed = ", ".join(declared) if declared else "none"
        raise ElectrolocError(f"--observer: unknown observer '{unknown[0]}'; the scenarios declare: {listed}")
    return names


def detection_start(scenario: Scenario, spec: ObserverSpec, measured: np.ndarray) -> np.ndarray:
    """Detection sample per run from one sensor's measurements ``(T, m)`` or ``(T, N, m)``.

    The threshold and its mode are the scenario's ``detection``; ``sigma``
    mode uses the scenario's noise on the detection channel.
    """
    model = load_sensor(spec.sensor)
    channel = model.channels.index(model.detection)
    free = model.free_value(model.detection, scenario.params)
    # scenario.py has already refused thresholds that cannot be decided.
    return np.atleast_1d(metrics.detection_index(
        measured[..., channel], free, scenario.detection.threshold, scenario.detection.mode,
        scenario.noise[model.detection],
    ))


def build_filter(scenario: Scenario, spec: ObserverSpec):
    """The filter plugin ``spec.filter`` set up for this scenario and observer."""
    sensor = load_sensor(spec.sensor).bind(scenario.params)
    steps = StepInputs.sample(scenario.inputs, scenario.times[:-1], scenario.dt)
    problem = FilterProblem(sensor, scenario.dt, steps, spec.matrix("Q"), spec.matrix("R"))
    return load_observer(spec.filter)(problem, spec.options)


def observe(
    simulation: Simulation,
    names: Iterable[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Observation:
    """Run the scenario's observers (or those in ``names``) on its noisy measurements.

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
    runs = {}
    for spec in scenario.observers:
        if wanted is not None and spec.name not in wanted:
            continue
        filt = build_filter(scenario, spec)
        measured = simulation.measurements[spec.sensor].noisy
        start = detection_start(scenario, spec, measured)
        x0 = np.array(spec.initial_estimates, dtype=np.float64)
        start = np.broadcast_to(start, (len(x0),)).copy()
        result = run_filter(filt, measured, x0, spec.matrix("P0"), start)
        runs[spec.name] = ObserverRun(spec, result, start)
        if progress is not None:
            when = metrics.detection_time(scenario.times, start[0])
            detected = "no detection" if np.isnan(when) else f"detection at t = {float(when):.2f} s"
            progress(f"observed {scenario.name}/{spec.name} ({spec.filter} on {spec.sensor}, "
                     f"{len(x0)} initial estimate(s)): {detected}")
    return Observation(simulation, runs)


def estimates_table(observation: Observation):
    """``estimates.csv`` as a DataFrame, rows by observer, then initial estimate, then time.

    Columns ``t`` (s), ``observer``, ``init`` (0-based), the truth ``d`` (m)
    and ``alpha`` (rad), ``d_hat``, ``alpha_hat`` (both angles wrapped into
    ``(-pi, pi]``, so they compare directly; trajectory.csv keeps the
    continuous, unwrapped ``alpha``),
    ``P_dd`` (m^2), ``P_da`` (m rad), ``P_aa`` (rad^2), and the flags
    ``active`` (detection latched) and ``diverged`` as 0/1.
    """
    import pandas as pd

    tr = observation.simulation.trajectory
    frames = []
    for name, run in observation.runs.items():
        res = run.result
        for i in range(res.x.shape[1]):
            frames.append(pd.DataFrame({
                "t": tr.t, "observer": name, "init": i, "d": tr.d, "alpha": wrap_angle(tr.alpha),
                "d_hat": res.x[:, i, 0], "alpha_hat": res.x[:, i, 1],
                "P_dd": res.P[:, i, 0, 0], "P_da": res.P[:, i, 0, 1], "P_aa": res.P[:, i, 1, 1],
                "active": res.active[:, i].astype(int), "diverged": res.diverged[:, i].astype(int),
            }))
    if not frames:
        return pd.DataFrame(columns=["t", "observer", "init", "d", "alpha", "d_hat", "alpha_hat",
                                     "P_dd", "P_da", "P_aa", "active", "diverged"])
    return pd.concat(frames, ignore_index=True)


def run_metrics(observation: Observation, name: str) -> dict[str, np.ndarray]:
    """Table II's measures for every run of one observer, as arrays of shape ``(N,)``."""
    sc = observation.scenario
    tr = observation.simulation.trajectory
    run = observation.runs[name]
    res = run.result
    tol = sc.convergence
    healthy = res.active & ~res.diverged
    d, alpha = tr.d[:, None], tr.alpha[:, None]
    d_hat, alpha_hat = res.x[..., 0], res.x[..., 1]
    ok = metrics.in_tolerance(d, alpha, d_hat, alpha_hat, tol.tol_d, tol.tol_alpha) & healthy
    ok_mirror = metrics.in_tolerance(d, alpha, d_hat, alpha_hat, tol.tol_d, tol.tol_alpha, mirror=True) & healthy
    index = metrics.convergence_index(ok, run.start)
    return {
        "detection_time": metrics.detection_time(tr.t, run.start),
        "convergence_time": metrics.convergence_time(tr.t, run.start, index),
        "convergence_distance": metrics.convergence_distance(tr.d, index),
        "converged_to": metrics.converged_to(ok[-1], ok_mirror[-1]),
        "diverged": res.diverged[-1].astype(int),
    }


def table2(observations: Sequence[Observation]):
    """Table II: one row per (test, observer, initial estimate); times in s, distances in m.

    ``convergence_time`` and ``convergence_distance`` are empty (NaN) when the
    estimate never stays within the scenario's tolerances until the end.
    """
    import pandas as pd

    rows = []
    for obs in observations:
        for name in obs.runs:
            m = run_metrics(obs, name)
            for i in range(len(m["detection_time"])):
                rows.append({
                    "test": obs.scenario.name, "observer": name, "init": i,
                    **{k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in m.items()},
                })
    return pd.DataFrame(rows, columns=list(TABLE2_COLUMNS))


def _cell(value, fmt: str = "{:.2f}") -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "-"
    return fmt.format(value)


def table2_markdown(table, observations: Sequence[Observation]) -> str:
    """Table II in Markdown, each row beside the paper's values (``paper_reference``)."""
    refs = {obs.scenario.name: obs.scenario.paper_reference for obs in observations}
    inits = {(obs.scenario.name, name): run.spec.initial_estimates for obs in observations for name, run in obs.runs.items()}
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


__all__ = [
    "Observation", "ObserverRun", "build_filter", "check_observer_names", "detection_start",
    "estimates_table", "observe", "run_metrics", "table2", "table2_markdown",
]
