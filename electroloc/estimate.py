"""Estimation stage: observers run on a log, simulated or recorded.

For each observer on the log's sensor, the filter plugin it names runs on
the log's channels and measured inputs, once per initial estimate (the
initial estimates form one batch). The observer is gated by detection
(Sec. III-B): it starts at the first sample where the measured detection
channel departs from the observer's far-field value by more than the
threshold, for ``persistence`` consecutive samples.

``electroloc observe`` is :func:`electroloc.simulate.simulate` followed by
:func:`estimate` on each sensor's simulated log; ``electroloc estimate``
runs the same function on a recorded one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import metrics
from .consistency import chi2_bounds
from .errors import ElectrolocError, PluginError, ScenarioError, exception_text
from .logs import Log
from .motion import StepInputs, wrap_angle
from .observers.base import FilterProblem, FilterResult, run_filter
from .plausibility import check_log
from .plugins import OBSERVER_GROUP, load
from .scenario import ObserverSpec, Scenario

__all__ = [
    "ESTIMATE_COLUMNS", "DetectionRule", "Estimation", "ObserverRun", "build_filter", "detection_rule",
    "detection_start", "detection_warnings", "early_detection_line", "estimate", "log_steps", "observer_filter",
    "observer_sensor", "run_metrics", "step_length", "table2", "TABLE2_COLUMNS",
]

TABLE2_COLUMNS = (
    "test", "observer", "init", "detection_time", "convergence_time", "convergence_distance", "converged_to",
    "diverged",
)
ESTIMATE_COLUMNS = ("t", "observer", "init", "d", "alpha", "d_hat", "alpha_hat", "P_dd", "P_da", "P_aa",
                    "active", "diverged")


def log_steps(t: np.ndarray, V: np.ndarray, psi_dot: np.ndarray) -> StepInputs:
    """The RK4 inputs of every step from sampled inputs: start, mid-step (mean of the two ends), end.

    The observer knows the inputs only at the samples, so within a step
    they are taken as linear in time. ``V``, ``psi_dot`` of shape ``(T,)``
    or ``(T, N)`` give steps of shape ``(T - 1,)`` or ``(T - 1, N)``.
    """
    V = np.asarray(V, dtype=np.float64)
    w = np.asarray(psi_dot, dtype=np.float64)
    return StepInputs(V[:-1], 0.5 * (V[:-1] + V[1:]), V[1:], w[:-1], 0.5 * (w[:-1] + w[1:]), w[1:])


def observer_sensor(spec: ObserverSpec, log: Log):
    """The observer's bound sensor for this log (its free values resolved against the log's truth)."""
    return spec.bound_sensor(log.free_values if spec.free_value == "truth" else None)


@dataclass(frozen=True)
class DetectionRule:
    """An observer's detection test (Sec. III-B): which channel, compared with which far-field value, how.

    Attributes
    ----------
    channel : int
        Index of the sensor's detection channel.
    free_value : float, A
        The observer's far-field value of that channel.
    threshold, mode, sigma, persistence
        As :func:`electroloc.metrics.detection_index` takes them.
    """

    channel: int
    free_value: float
    threshold: float
    mode: str
    sigma: float
    persistence: int

    def start(self, y: np.ndarray) -> np.ndarray:
        """Detection sample per run from measurements ``(T, m)`` or ``(T, N, m)``."""
        return np.atleast_1d(metrics.detection_index(
            y[..., self.channel], self.free_value, self.threshold, self.mode, self.sigma, self.persistence))

    def latch(self) -> metrics.DetectionLatch:
        """The same test one sample at a time (:class:`electroloc.metrics.DetectionLatch`)."""
        return metrics.DetectionLatch(self.free_value, self.threshold, self.mode, self.sigma, self.persistence)


def detection_rule(config: Scenario, spec: ObserverSpec, sensor=None) -> DetectionRule:
    """The configuration's ``detection`` for this observer (``sensor``: its bound sensor, with its calibration and
    free-value choice; by default ``spec.bound_sensor()``).

    Raises
    ------
    ScenarioError
        ``relative`` mode with a free value of 0.
    """
    sensor = spec.bound_sensor() if sensor is None else sensor
    model = sensor.model
    channel = model.channels.index(model.detection)
    free = float(np.asarray(sensor.free_values())[channel])
    det = config.detection
    if det.mode == "relative" and free == 0:
        raise ScenarioError(config.path, "detection.mode",
                            f"'relative' needs a non-zero free value of '{model.detection}'; use mode 'sigma'")
    return DetectionRule(channel, free, float(det.threshold), det.mode, float(config.noise[model.detection]),
                         int(det.persistence))


def detection_start(config: Scenario, spec: ObserverSpec, y: np.ndarray, sensor=None) -> np.ndarray:
    """Detection sample per run from one sensor's measurements ``(T, m)`` or ``(T, N, m)``.

    The threshold, mode and persistence are the configuration's
    ``detection``; ``sigma`` mode uses its noise on the detection channel,
    and the far-field value is the observer's (``sensor``, with its
    calibration and free-value choice; by default ``spec.bound_sensor()``).
    """
    return detection_rule(config, spec, sensor).start(y)


def early_detection_line(spec: ObserverSpec, sensor, seen: float, sample: int, t: float, persistence: int) -> \
        tuple[str, bool]:
    """The line for a detection at the earliest sample it can latch at, and whether it was expected.

    ``seen`` is the detection channel's typical value then (A), ``sample`` and
    ``t`` (s) where detection latched, ``persistence`` the configuration's.
    One wording for :func:`estimate` and :class:`electroloc.online.OnlineEstimator`:
    a note for an observer that declares ``expect_false_detection`` (it is
    uncalibrated on purpose), otherwise a warning that the free value is
    likely wrong.
    """
    j = sensor.channels.index(sensor.model.detection)
    free = float(np.asarray(sensor.free_values())[j])
    when = f"at sample {sample} (t = {t:.4g} s), the earliest a detection with persistence {persistence} can latch"
    if spec.expect_false_detection:
        return (f"observer {spec.name} is uncalibrated on purpose (expect_false_detection): as expected, it "
                f"'detected' the wall {when}: the log's {sensor.model.detection} ({seen:.6g} A) departs from its "
                f"free value ({free:.6g} A) by more than the threshold from the start"), True
    return (f"observer {spec.name}: the wall was 'detected' {when}: the log's {sensor.model.detection} ({seen:.6g} A) "
            f"already departs from the observer's free value ({free:.6g} A) by more than the threshold. If the robot "
            "starts far from the wall, the free value is wrong: calibrate the sensor (electroloc calibrate) or set "
            "free_value (or, if it is uncalibrated on purpose, expect_false_detection: true)"), False


def detection_warnings(config: Scenario, spec: ObserverSpec, sensor, n_samples: int) -> list[str]:
    """Warn when the threshold is so near the noise that false detections are likely.

    Gaussian noise of standard deviation ``sigma`` crosses a threshold ``c``
    on ``|I - I_0|`` with probability ``p = erfc(c / (sigma sqrt 2))`` per
    sample; with a persistence of ``k`` samples a false detection needs
    ``k`` in a row, about ``p**k`` per sample. Over ``n_samples`` samples the
    chance of at least one is ``1 - (1 - p**k)**n``. A warning is given
    when it exceeds 1 %.
    """
    model = sensor.model
    j = model.channels.index(model.detection)
    sigma = config.noise[model.detection]
    if sigma <= 0:
        return []
    det = config.detection
    free = abs(float(np.asarray(sensor.free_values())[j]))
    c = det.threshold * sigma if det.mode == "sigma" else det.threshold * free
    ratio = c / sigma
    p = math.erfc(ratio / math.sqrt(2.0))
    per_sample = p ** det.persistence
    chance = -math.expm1(n_samples * math.log1p(-per_sample)) if per_sample < 1 else 1.0
    if chance <= 0.01:
        return []
    return [f"observer {spec.name}: the detection threshold is {ratio:.2g} noise standard deviations from the free "
            f"value, so noise alone crosses it with probability {p:.2g} per sample; with persistence "
            f"{det.persistence}, a false detection within the {n_samples} samples has probability {chance:.2g}. "
            "Raise detection.threshold or detection.persistence"]


def build_filter(config: Scenario, spec: ObserverSpec, log: Log | None = None, sensor=None):
    """The filter plugin ``spec.filter`` set up for this log and observer.

    Without a log, a scenario's own sample times and true inputs are used
    (what a simulated log with exact odometry holds).
    """
    if log is None:
        if config.kind != "scenario":
            raise ScenarioError(config.path, None, "a filter for a configuration needs a log")
        t = config.times
        V, w = config.inputs(t)  # type: ignore[misc]  # a scenario has inputs
        log = Log(spec.sensor, (), t, V, w, np.empty((len(t), 0)))
    sensor = observer_sensor(spec, log) if sensor is None else sensor
    steps = log_steps(log.t, log.V, log.psi_dot)
    dts = np.diff(log.t)
    lengths = step_length(dts, float(dts[0]))
    dt = float(dts[0]) if np.all(lengths == dts[0]) else lengths
    return observer_filter(spec, sensor, dt, steps)


def observer_filter(spec: ObserverSpec, sensor, dt: Any, steps: StepInputs):
    """The filter plugin ``spec.filter`` with the observer's noise, options and ``sensor``, over ``steps``."""
    problem = FilterProblem(sensor, dt, steps, spec.matrix("Q"), spec.matrix("R"), (*spec.input_noise,))
    info = load(OBSERVER_GROUP, spec.filter)
    try:
        filt = info.obj(problem, spec.options)
    except (KeyboardInterrupt, ElectrolocError):
        raise
    except BaseException as exc:  # noqa: BLE001 - a plugin's failure is one line naming it, never a traceback
        raise PluginError(f"filter plugin '{spec.filter}' ({info.distribution} {info.version}) failed in "
                          f"__init__(): {exception_text(exc)}") from exc
    filt.plugin = f"filter plugin '{spec.filter}' ({info.distribution} {info.version})"
    return filt


#: Relative difference under which a step is taken to be the log's first step (a rounding of its times).
STEP_ROUNDING = 1e-12


def step_length(dt: Any, first: float) -> Any:
    """The length (s) the filters give a step of ``dt``: the log's ``first`` step where the two differ by less
    than :data:`STEP_ROUNDING` relative (the rounding of times written as decimals, ``k * 0.01``), else ``dt``.

    A rule of each step and the first alone, so that an online estimator,
    which knows no later step, applies it too. Arrays elementwise, or one
    Python float.
    """
    if isinstance(dt, float):
        return first if abs(dt - first) <= STEP_ROUNDING * abs(first) else dt
    dt = np.asarray(dt, dtype=np.float64)
    return np.where(np.abs(dt - first) <= STEP_ROUNDING * abs(first), first, dt)


@dataclass(frozen=True)
class ObserverRun:
    """One observer's batch of runs on a log (one per initial estimate).

    Attributes
    ----------
    spec : ObserverSpec
    result : FilterResult
        Estimates, covariances and flags at every sample, shape ``(T, N, ...)``.
    start : ndarray of int (N,)
        The detection sample of each run (``T`` if never detected).
    free_values : ndarray (m,), A
        The far-field values the observer compared with.
    """

    spec: ObserverSpec
    result: FilterResult
    start: np.ndarray
    free_values: np.ndarray | None = None


@dataclass(frozen=True)
class Estimation:
    """What :func:`estimate` returns: the log, the configuration and every observer's runs by name."""

    config: Scenario
    log: Log
    runs: Mapping[str, ObserverRun]
    warnings: tuple[str, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())

    @property
    def scenario(self) -> Scenario:
        return self.config

    def to_frame(self):
        """``estimates.csv`` as a DataFrame (see :func:`estimates_table`)."""
        return estimates_table([self])

    def metrics_frame(self):
        """Table II's measures per observer and initial estimate (needs truth columns)."""
        return table2([self])


def estimate(
    log: Log,
    config: Scenario,
    names: Iterable[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Estimation:
    """Run the configuration's observers on ``log`` (those on the log's sensor, or those in ``names``).

    Parameters
    ----------
    log : Log
        From :func:`electroloc.logs.read_log` or a simulation's ``log()``.
    config : Scenario
        A scenario or an observer configuration (:func:`electroloc.scenario.load_config`).
    names : iterable of str, optional
        Observer names to run; default every observer on the log's sensor.
    progress : callable, optional
        Receives one line per observer, and warnings.

    Returns
    -------
    Estimation

    Raises
    ------
    ScenarioError
        No observer uses the log's sensor, or a log read from a file fails a
        plausibility check (:func:`electroloc.plausibility.check_log`: a unit read
        wrong), whichever way it was read.
    """
    wanted = None if names is None else set(names)
    specs = [s for s in config.observers if s.sensor == log.sensor and (wanted is None or s.name in wanted)]
    if not specs:
        raise ScenarioError(config.path, "observers", f"no observer uses the log's sensor '{log.sensor}'")
    if log.path is not None:  # a recorded log, however it was read: the same checks as the command's
        check_log(log, config)
    runs = {}
    warnings: list[str] = []
    notes: list[str] = []
    for gap_index, length in log.gaps()[:3]:
        warnings.append(f"{log.path or 'log'}: a gap of {length:.3g} s after t = {log.t[gap_index]:.4g} s; the "
                        "filters predict through it")
    for spec in specs:
        sensor = observer_sensor(spec, log)
        filt = build_filter(config, spec, log, sensor)
        start = detection_start(config, spec, log.y, sensor)
        warnings += detection_warnings(config, spec, sensor, log.n_samples)
        x0 = np.array(spec.initial_estimates, dtype=np.float64)
        start = np.broadcast_to(start, (len(x0),)).copy() if start.size == 1 else start
        result = run_filter(filt, log.y, x0, spec.matrix("P0"), start)
        line, expected = _first_sample_detection(config, spec, sensor, log, start)
        if line is not None:
            (notes if expected else warnings).append(line)
        runs[spec.name] = ObserverRun(spec, result, start, np.asarray(sensor.free_values()))  # type: ignore[arg-type]  # keep=True: a result
        if progress is not None:
            when = metrics.detection_time(log.t, start[0])
            detected = "no detection" if np.isnan(when) else f"detection at t = {float(when):.2f} s"
            progress(f"observed {config.name}/{spec.name} ({spec.filter} on {spec.sensor}, "
                     f"{len(x0)} initial estimate(s)): {detected}")
    if progress is not None:
        for n in notes:
            progress(f"note: {n}")
        for w in warnings:
            progress(f"warning: {w}")
    return Estimation(config, log, runs, tuple(warnings), tuple(notes))


def _first_sample_detection(config: Scenario, spec: ObserverSpec, sensor, log: Log,
                            start: np.ndarray) -> tuple[str | None, bool]:
    """The line to report about a detection at the earliest sample it can latch at, and whether it was expected.

    With a persistence of ``k`` samples, detection latches at sample
    ``k - 1`` at the earliest (t = (k - 1) dt from the log's start). A
    detection there says the log departs from the observer's free value
    from the start: a wrong free value if the robot starts far from the
    wall. An observer that declares ``expect_false_detection`` is
    uncalibrated on purpose: that is a note; without such a detection it
    is a warning (the declaration no longer holds).
    """
    earliest = config.detection.persistence - 1
    fired = np.asarray(start)[np.asarray(start) < log.n_samples]  # no detection is the index T
    at_first = bool(np.any(fired == earliest))
    if not at_first and not spec.expect_false_detection:
        return None, False
    if not at_first:
        when = (f"at sample {int(fired.min())} (t = {float(log.t[int(fired.min())]):.4g} s)" if fired.size
                else "never")
        return (f"observer {spec.name}: declares expect_false_detection, but detection came {when}, not at sample "
                f"{earliest}, the earliest; the free value may be calibrated now: remove the key"), False
    j = sensor.channels.index(sensor.model.detection)
    rows = min(earliest + 1, log.n_samples)
    seen = float(np.nanmedian(np.atleast_2d(log.y[:rows].reshape(rows, -1, len(sensor.channels))[..., j])))
    return early_detection_line(spec, sensor, seen, earliest, float(log.t[earliest]), config.detection.persistence)


def estimates_table(estimations: Sequence[Estimation]):
    """``estimates.csv`` as a DataFrame, rows by observer, then initial estimate, then time.

    Columns ``t`` (s), ``observer``, ``init`` (0-based), the truth ``d`` (m)
    and ``alpha`` (rad) when the log has it (empty otherwise), ``d_hat``,
    ``alpha_hat`` (both angles wrapped into ``(-pi, pi]``), ``P_dd`` (m^2),
    ``P_da`` (m rad), ``P_aa`` (rad^2), and the flags ``active`` (detection
    latched) and ``diverged`` as 0/1.
    """
    import pandas as pd

    frames = []
    for est in estimations:
        log = est.log
        d = log.d if log.has_truth else np.full(log.n_samples, np.nan)
        alpha = wrap_angle(log.alpha) if log.has_truth else np.full(log.n_samples, np.nan)
        for name, run in est.runs.items():
            res = run.result
            for i in range(res.x.shape[1]):
                frames.append(pd.DataFrame({
                    "t": log.t, "observer": name, "init": i, "d": d, "alpha": alpha,
                    "d_hat": res.x[:, i, 0], "alpha_hat": res.x[:, i, 1],
                    "P_dd": res.P[:, i, 0, 0], "P_da": res.P[:, i, 0, 1], "P_aa": res.P[:, i, 1, 1],
                    "active": res.active[:, i].astype(int), "diverged": res.diverged[:, i].astype(int),
                }))
    if not frames:
        return pd.DataFrame(columns=list(ESTIMATE_COLUMNS))
    return pd.concat(frames, ignore_index=True)


ERROR_COLUMNS = ("t", "observer", "init", "err_d", "err_alpha", "nees", "nis", "active")
SUMMARY_COLUMNS = ("observer", "init", "samples_active", "rmse_d", "rmse_alpha", "nees_mean", "nees_share_in_band",
                   "nees_lower", "nees_upper")


def errors_table(estimation: Estimation):
    """``errors.csv``: per sample, each run's error (estimate minus truth; alpha wrapped), NEES and NIS.

    The NEES ``e^T P^-1 e`` is left empty before detection (the filter has
    not started); the NIS is the filter's, of the latest update. Needs a log
    with truth columns.
    """
    import pandas as pd

    log = estimation.log
    if not log.has_truth:
        raise ScenarioError(log.path, "columns d, alpha", "errors need the truth columns d and alpha")
    frames = []
    for name, run in estimation.runs.items():
        res = run.result
        for i in range(res.x.shape[1]):
            e_d = res.x[:, i, 0] - log.d
            e_a = wrap_angle(res.x[:, i, 1] - log.alpha)
            P = res.P[:, i]
            det = P[:, 0, 0] * P[:, 1, 1] - P[:, 0, 1] ** 2
            with np.errstate(divide="ignore", invalid="ignore"):
                nees = (P[:, 1, 1] * e_d**2 - 2 * P[:, 0, 1] * e_d * e_a + P[:, 0, 0] * e_a**2) / det
            active = res.active[:, i] & ~res.diverged[:, i]
            frames.append(pd.DataFrame({
                "t": log.t, "observer": name, "init": i, "err_d": e_d, "err_alpha": e_a,
                "nees": np.where(active, nees, np.nan), "nis": np.where(active, res.nis[:, i], np.nan),
                "active": active.astype(int),
            }))
    return pd.concat(frames, ignore_index=True)[list(ERROR_COLUMNS)]


def summary_table(estimation: Estimation):
    """``summary.csv``: per run, the RMSE over the samples after detection and how the NEES sits in its 95 % band."""
    import pandas as pd


    errors = errors_table(estimation)
    lower, upper = (float(v) for v in chi2_bounds(1, 2))
    rows = []
    for (name, init), g in errors.groupby(["observer", "init"], sort=False):
        act = g[g["active"] == 1]
        nees = act["nees"].to_numpy()
        rows.append({
            "observer": name, "init": int(init), "samples_active": int(len(act)),
            "rmse_d": float(np.sqrt(np.mean(act["err_d"] ** 2))) if len(act) else np.nan,
            "rmse_alpha": float(np.sqrt(np.mean(act["err_alpha"] ** 2))) if len(act) else np.nan,
            "nees_mean": float(np.mean(nees)) if len(act) else np.nan,
            "nees_share_in_band": float(np.mean((nees >= lower) & (nees <= upper))) if len(act) else np.nan,
            "nees_lower": lower, "nees_upper": upper,
        })
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def _log_of(obj, name: str) -> Log:
    return obj.log if isinstance(obj, Estimation) else obj.log_of(name)


def run_metrics(observation, name: str) -> dict[str, np.ndarray]:
    """Table II's measures for every run of one observer, as arrays of shape ``(N,)``.

    ``observation`` is an :class:`~electroloc.observe.Observation` or an :class:`Estimation`
    whose log has truth columns.
    """
    sc = observation.scenario
    log = _log_of(observation, name)
    if not log.has_truth:
        raise ElectrolocError(f"{log.path or 'the log'}: Table II needs the truth columns d and alpha")
    run = observation.runs[name]
    res = run.result
    tol = sc.convergence
    healthy = res.active & ~res.diverged
    d, alpha = log.d[:, None], log.alpha[:, None]  # type: ignore[index]  # has_truth: both set
    d_hat, alpha_hat = res.x[..., 0], res.x[..., 1]
    ok = metrics.in_tolerance(d, alpha, d_hat, alpha_hat, tol.tol_d, tol.tol_alpha) & healthy
    ok_mirror = metrics.in_tolerance(d, alpha, d_hat, alpha_hat, tol.tol_d, tol.tol_alpha, mirror=True) & healthy
    index = metrics.convergence_index(ok, run.start)
    return {
        "detection_time": metrics.detection_time(log.t, run.start),
        "convergence_time": metrics.convergence_time(log.t, run.start, index),
        "convergence_distance": metrics.convergence_distance(log.d, index),  # type: ignore[arg-type]
        "converged_to": metrics.converged_to(ok[-1], ok_mirror[-1]),
        "diverged": res.diverged[-1].astype(int),
    }


def table2(observations: Sequence[Any]):
    """Table II: one row per (test, observer, initial estimate); times in s, distances in m.

    ``observations``: each an :class:`~electroloc.observe.Observation` or an :class:`Estimation` whose log has
    truth columns.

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
