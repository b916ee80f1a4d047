"""Monte Carlo studies: N noise realisations per (observer, initial estimate).

For each observer of a scenario, ``N`` independent noise realisations of its
sensor's measurements are drawn along the one true trajectory, and the
observer's filter runs on all of them at once, as one batch of ``N`` runs
(:func:`~electroloc.observers.base.run_filter`; no Python loop over runs),
once per initial estimate. Every initial estimate of an observer, and every
observer on the same sensor, sees the same ``N`` realisations (common random
numbers), so their differences are the filters', not the noise's.

Reproducibility. Run ``i``'s noise is child ``i`` of the sensor's
``SeedSequence`` (:func:`electroloc.simulate.sensor_rng` with ``run=i``):
its numbers depend on the seed, the sensor and ``i`` only, so they do not
change when ``N`` grows, and the same seed and ``N`` give byte-identical
outputs. (The nominal single realisation of ``simulate`` and ``observe`` is
a separate stream.)

Memory. Only per-sample summaries are kept while the filter runs (a
:class:`~electroloc.consistency.ConsistencyAccumulator` and one boolean per
run and sample for the convergence test), not every trajectory, unless
``keep_runs`` is asked for. The measurements of one sensor, ``(T, N, m)``
float64, are the largest array: 34 MB per 1,000 runs of the 1,401-sample,
3-channel diagonal test. :func:`electroloc.resources.estimate_montecarlo`
sizes a study before it starts (``--keep-runs`` costs about 360 bytes per
run and sample of every batch, mostly while ``runs.csv`` is written).

The posterior Cramer-Rao bound (:mod:`electroloc.pcrb`) of each observer is
computed along the true trajectory for the experiment simulated: the
scenario's measurement noise (``noise``, not the observer's ``R``), no
process noise (the simulated truth has none, whatever the observer's ``Q``),
and the observer's ``P0`` as the prior, from the detection sample of the
noise-free measurements (the runs' own detection samples scatter around it).
A filter whose ``Q`` lets it forget old measurements is therefore less
efficient than 1 against it, by design: that is the price of its tuning.
Likewise the ANEES of a filter with ``Q > 0`` on this noise-free truth lies
below its chi-square band (over-cautious), as it should.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from . import metrics
from .consistency import ConsistencyAccumulator, ConsistencySummary, nees
from .errors import ElectrolocError
from .estimate import build_filter, detection_start, observer_sensor
from .motion import StepInputs
from .observers.base import FilterResult, run_filter
from .pcrb import PCRB, pcrb
from .plugins import load_sensor
from .scenario import ObserverSpec, Scenario
from .sensor import ResponseBound, SubsetBound
from .simulate import Simulation, measured_inputs, noise_sigmas, sensor_rng

__all__ = [
    "CONSISTENCY_COLUMNS", "MONTECARLO_COLUMNS", "TABLE2_MC_COLUMNS", "MonteCarloRun", "MonteCarloStudy",
    "consistency_table", "experiment_bound", "monte_carlo", "montecarlo_table", "noise_realisations", "runs_table",
    "step_costs", "table2_mc",
]

MONTECARLO_COLUMNS = (
    "observer", "init", "run", "detection_time", "convergence_time", "converged_to",
    "final_d_err", "final_alpha_err", "diverged", "false_detection",
)
#: Quantiles of |error| kept per sample for the figures' bands.
BAND_QUANTILES = (0.05, 0.5, 0.95)
CONSISTENCY_COLUMNS = (
    "t", "observer", "init", "rmse_d", "rmse_alpha", "anees", "anees_lower", "anees_upper",
    "anis", "anis_lower", "anis_upper", "pcrb_d", "pcrb_alpha", "runs",
    "err_d_q05", "err_d_q50", "err_d_q95", "err_alpha_q05", "err_alpha_q50", "err_alpha_q95",
)
TABLE2_MC_COLUMNS = (
    "test", "observer", "filter", "init", "runs", "detection_time_median",
    "convergence_time_median", "convergence_time_iqr", "share_true", "share_mirror", "share_none",
    "share_diverged", "share_false_detection", "rmse_d_final", "rmse_alpha_final", "pcrb_d_final", "pcrb_alpha_final",
    "efficiency_d", "efficiency_alpha",
)


@dataclass(frozen=True)
class MonteCarloRun:
    """One (observer, initial estimate) batch of ``N`` runs.

    Attributes
    ----------
    spec : ObserverSpec
        The observer.
    init : int
        Index of the initial estimate in ``spec.initial_estimates``.
    per_run : dict of ndarray
        Shape ``(N,)`` each: ``detection_time`` (s, NaN if never),
        ``convergence_time`` (s from detection, NaN if never),
        ``converged_to`` (``true``/``mirror``/``none``), ``final_d_err`` (m)
        and ``final_alpha_err`` (rad, wrapped), signed estimate minus truth
        at the last sample, ``diverged`` (0/1), ``false_detection`` (0/1)
        and ``final_nees``, the NEES at the last sample (whether or not the
        run is live there).
    consistency : ConsistencySummary
        Per-sample RMSE, ANEES and ANIS with their bounds.
    bound : PCRB
        The observer's PCRB along the true trajectory.
    result : FilterResult or None
        Every run's estimates at every sample, with ``keep_runs`` only.
    """

    spec: ObserverSpec
    init: int
    per_run: dict
    consistency: ConsistencySummary
    bound: PCRB
    result: FilterResult | None = None


@dataclass(frozen=True)
class MonteCarloStudy:
    """What :func:`monte_carlo` returns for one scenario."""

    simulation: Simulation
    n_runs: int
    runs: tuple[MonteCarloRun, ...]

    @property
    def scenario(self) -> Scenario:
        return self.simulation.scenario

    def to_frame(self):
        """One row per (observer, initial estimate, run): ``montecarlo.csv``."""
        return montecarlo_table(self)

    def summary(self):
        """Table II over the runs: ``table2_mc.csv``'s rows for this study."""
        return table2_mc([self])


def noise_realisations(scenario: Scenario, sensor: str, clean: np.ndarray, runs: Sequence[int]) -> np.ndarray:
    """Noisy measurements of ``sensor`` for the Monte Carlo runs ``runs``.

    Parameters
    ----------
    scenario : Scenario
        Gives the seed and each channel's noise standard deviation (A).
    sensor : str
        Plugin name (it keys the noise stream).
    clean : ndarray, A
        The noise-free measurements, shape ``(T, m)``.
    runs : sequence of int
        Run indices; run ``i`` uses child ``i`` of the sensor's SeedSequence.

    Returns
    -------
    ndarray, A
        Shape ``(T, len(runs), m)``.
    """
    clean = np.asarray(clean, dtype=np.float64)
    T, m = clean.shape

    sigma = noise_sigmas(scenario, load_sensor(sensor).channels)
    y = np.empty((T, len(runs), m))
    # One generator per run is unavoidable (that is what makes run i
    # independent of N); each draws its whole (T, m) block at once.
    for j, run in enumerate(runs):
        y[:, j, :] = sensor_rng(scenario.seed, sensor, int(run)).standard_normal((T, m))
    y *= sigma
    y += clean[:, None, :]
    return y


class _StepSummary:
    """The run_filter callback of one batch: consistency sums and the convergence test, per sample.

    The errors are computed once per sample and shared by both. ``ok[k, i]``
    is Table II's criterion (as :func:`electroloc.metrics.in_tolerance`:
    ``|d_hat - d| <= tol_d`` and ``|wrap(alpha_hat - alpha)| <= tol_alpha``)
    and the run is active and healthy; it feeds
    :func:`electroloc.metrics.convergence_index` at the end.
    """

    def __init__(self, scenario: Scenario, d: np.ndarray, alpha: np.ndarray, n_runs: int, n_channels: int,
                 on_step: Callable[[int], None] | None, bands: bool = True):
        self.tol = scenario.convergence
        self.d, self.alpha = d, alpha
        self.consistency = ConsistencyAccumulator(d, alpha, n_channels, quantiles=BAND_QUANTILES if bands else ())
        self.ok = np.zeros((len(d), n_runs), dtype=bool)
        self.ok_mirror_final = np.zeros(n_runs, dtype=bool)
        self.diverged_final = np.zeros(n_runs, dtype=bool)
        self.on_step = on_step

    def __call__(self, k: int, state, active, diverged) -> None:
        if self.on_step is not None:
            self.on_step(1)
        n_runs = self.ok.shape[1]
        live = np.broadcast_to(np.asarray(active, dtype=bool) & ~np.asarray(diverged, dtype=bool), (n_runs,))
        last = k == len(self.d) - 1
        if not last and not live.any():
            return  # before any detection: ok stays False, no statistics
        err_d, err_alpha = self.consistency.errors(k, state)
        self.consistency.add(k, state, live, err_d, err_alpha)
        tol = self.tol
        self.ok[k] = (np.abs(err_d) <= tol.tol_d) & (np.abs(err_alpha) <= tol.tol_alpha) & live
        if last:
            d_hat, a_hat = np.atleast_1d(state.d), np.atleast_1d(state.alpha)
            self.ok_mirror_final = metrics.in_tolerance(
                self.d[k], self.alpha[k], d_hat, a_hat, tol.tol_d, tol.tol_alpha, mirror=True) & live
            self.diverged_final = np.broadcast_to(np.asarray(diverged, dtype=bool), (n_runs,)).copy()


def truth_sensor(scenario: Scenario, sensor: str):
    """The data-generating model of ``sensor``.

    Its truth model, on the sensor's channels, through the instrument's response.
    """

    spec = scenario.truth[sensor]
    bound = load_sensor(spec.model).bind(spec.params)
    channels = load_sensor(sensor).channels
    if tuple(bound.channels) != tuple(channels):
        bound = SubsetBound(bound, channels)
    return bound if spec.response.is_identity else ResponseBound(bound, spec.response)


def experiment_bound(truth, trajectory, steps: StepInputs, dt: float, R: np.ndarray, P0: np.ndarray,
                     start: int) -> PCRB:
    """The PCRB of the simulated experiment, or an undefined one (NaN, ``form == "undefined"``).

    A channel without noise (or so quiet that its information ``H^T R^-1 H``
    overflows) carries infinite information: there is no finite bound to
    report, and the recursion would fail on a singular matrix. The bound is
    then left undefined, and the ``pcrb_*`` and ``efficiency_*`` columns are
    empty, rather than the study failing.
    """
    T = len(trajectory.t)
    undefined = PCRB(np.full((T, 2, 2), np.nan), np.full((T, 2, 2), np.nan), int(start), "undefined")
    noise = np.sqrt(np.diag(R))
    if not np.all(noise > 0) or not np.all(np.isfinite(1.0 / noise)):
        return undefined
    try:
        with np.errstate(all="ignore"):
            bound = pcrb(truth, trajectory.d, trajectory.alpha, steps, dt, np.zeros((2, 2)), R, P0, start=start)
    except np.linalg.LinAlgError:
        return undefined
    live = slice(min(int(start), T), T)
    if not (np.all(np.isfinite(bound.J[live])) and np.all(np.isfinite(bound.P[live]))):
        return undefined
    return bound


def _observer_batches(
    simulation: Simulation,
    spec: ObserverSpec,
    log,
    keep_runs: bool,
    on_step: Callable[[int], None] | None,
    bands: bool = True,
) -> list[MonteCarloRun]:
    sc = simulation.scenario
    tr = simulation.trajectory
    y = log.y
    n_runs = y.shape[1]
    sensor = observer_sensor(spec, log)
    filt = build_filter(sc, spec, log, sensor)
    start = np.broadcast_to(detection_start(sc, spec, y, sensor), (n_runs,)).copy()
    nominal_start = int(detection_start(sc, spec, simulation.measurements[spec.sensor].clean, sensor)[0])
    P0 = spec.matrix("P0")
    # The bound of the experiment simulated, not of the filter's model: the
    # truth model that made the data, the scenario's true measurement noise,
    # the true inputs, and no process noise (the simulated truth has none).
    # The filter's own model, Q and R are its beliefs; a bound built on them
    # is not a bound.
    truth = truth_sensor(sc, spec.sensor)
    true_R = np.diag(np.array([sc.noise[c] for c in truth.channels], dtype=np.float64) ** 2)
    true_steps = StepInputs.sample(sc.inputs, tr.t[:-1], sc.dt)
    bound = experiment_bound(truth, tr, true_steps, sc.dt, true_R, P0, nominal_start)
    m = len(filt.sensor.channels)
    # A false detection: at the detection sample the noise-free departure is
    # under half the threshold, so noise did most of the crossing.
    channel = sensor.channels.index(sensor.model.detection)
    clean_departure = np.abs(simulation.measurements[spec.sensor].clean[:, channel]
                             - float(np.asarray(sensor.free_values())[channel]))
    det = sc.detection
    threshold = det.threshold * (sc.noise[sensor.model.detection] if det.mode == "sigma"
                                 else abs(float(np.asarray(sensor.free_values())[channel])))
    T = len(tr.t)
    false = (start < T) & (clean_departure[np.minimum(start, T - 1)] < 0.5 * threshold)
    out = []
    for j, init in enumerate(spec.initial_estimates):
        x0 = np.tile(np.asarray(init, dtype=np.float64), (n_runs, 1))
        conv = _StepSummary(sc, tr.d, tr.alpha, n_runs, m, on_step, bands)
        # batch=True: with --runs 1, run 0 takes the same arithmetic as in any larger study.
        result = run_filter(filt, y, x0, P0, start, callback=conv, keep=keep_runs, batch=True)
        index = metrics.convergence_index(conv.ok, start)
        acc = conv.consistency
        final = acc.final
        per_run = {
            "detection_time": metrics.detection_time(tr.t, start),
            "convergence_time": metrics.convergence_time(tr.t, start, index),
            "converged_to": metrics.converged_to(conv.ok[-1], conv.ok_mirror_final),
            "final_d_err": final["err_d"],
            "final_alpha_err": final["err_alpha"],
            "diverged": conv.diverged_final.astype(int),
            "false_detection": false.astype(int),
            # NEES at the last sample, for consistency statistics merged across
            # chunks of runs (NaN where P is not positive definite).
            "final_nees": nees(final["err_d"], final["err_alpha"], final["P_dd"], final["P_da"], final["P_aa"]),
        }
        out.append(MonteCarloRun(spec, j, per_run, acc.summary(), bound, result))
    return out


def monte_carlo(
    simulation: Simulation,
    n_runs: int,
    names: Iterable[str] | None = None,
    keep_runs: bool = False,
    on_step: Callable[[int], None] | None = None,
    first_run: int = 0,
    bands: bool = True,
) -> MonteCarloStudy:
    """Run every observer of the scenario (or those in ``names``) on ``n_runs`` noise realisations.

    Parameters
    ----------
    simulation : Simulation
        From :func:`electroloc.simulate.simulate`: the true trajectory and the
        clean measurements.
    n_runs : int
        Realisations per (observer, initial estimate), ``>= 1``.
    names : iterable of str, optional
        Observers to run (default: all the scenario declares).
    keep_runs : bool
        Keep every run's estimates at every sample (memory ``T N`` x 7 floats
        per batch) in :attr:`MonteCarloRun.result`.
    on_step : callable, optional
        Called with ``1`` after each filter sample of each batch, for a
        progress display; :func:`total_steps` gives the total.
    first_run : int
        Index of the first realisation: the study runs realisations
        ``first_run, ..., first_run + n_runs - 1``, so a large study can be
        split into chunks whose per-run results are those of the whole
        (run ``i``'s noise depends only on the seed, the sensor and ``i``).
    bands : bool
        Keep the per-sample quantiles of ``|error|`` (the figures' bands);
        without them the consistency summary's quantile arrays have no
        columns (a sweep needs only the per-run results; the bands cost
        10 to 20 % of a 1,000-run batch of the diagonal test).

    Returns
    -------
    MonteCarloStudy

    Raises
    ------
    ElectrolocError
        ``n_runs`` is not a positive integer.
    """
    if isinstance(n_runs, bool) or not isinstance(n_runs, (int, np.integer)) or n_runs < 1:
        raise ElectrolocError(f"runs: the number of Monte Carlo runs must be an integer >= 1, got {n_runs!r}")
    sc = simulation.scenario
    wanted = None if names is None else set(names)
    specs = [s for s in sc.observers if wanted is None or s.name in wanted]
    batches: dict[str, list[MonteCarloRun]] = {}
    if isinstance(first_run, bool) or not isinstance(first_run, (int, np.integer)) or first_run < 0:
        raise ElectrolocError(f"first_run: must be an integer >= 0, got {first_run!r}")
    runs = range(int(first_run), int(first_run) + int(n_runs))
    V, w = measured_inputs(sc, simulation.trajectory, runs)
    if sc.odometry.is_exact:
        V, w = simulation.trajectory.V, simulation.trajectory.psi_dot
    # One sensor's realisations at a time: they are the largest array.
    for sensor in dict.fromkeys(s.sensor for s in specs):
        y = noise_realisations(sc, sensor, simulation.measurements[sensor].clean, runs)
        log = simulation.log(sensor, y=y, V=V, psi_dot=w)
        for spec in (s for s in specs if s.sensor == sensor):
            batches[spec.name] = _observer_batches(simulation, spec, log, keep_runs, on_step, bands)
        del y, log
    study_runs = tuple(run for spec in specs for run in batches[spec.name])
    return MonteCarloStudy(simulation, int(n_runs), study_runs)


def total_steps(scenario: Scenario, names: Iterable[str] | None = None) -> int:
    """Filter samples :func:`monte_carlo` will report through ``on_step`` for ``scenario``."""
    wanted = None if names is None else set(names)
    batches = sum(len(s.initial_estimates) for s in scenario.observers if wanted is None or s.name in wanted)
    return batches * (scenario.n_steps + 1)


def step_costs(
    simulation: Simulation,
    n_runs: int,
    names: Iterable[str] | None = None,
    keep_runs: bool = False,
    samples: int = 16,
    clock: Callable[[], float] | None = None,
    minimum: int = 1_000_000,
) -> list[tuple[int, float]]:
    """A measured cost model of :func:`monte_carlo`: seconds per ``on_step`` call, before the work.

    For each observer, the filter and the per-sample summaries run on
    ``n_runs`` noisy copies of ``samples`` samples twice: with every
    run active (the cost of a sample after detection; the batch is computed
    whole as soon as one run is live) and with none (before it); the nominal
    detection sample of the noise-free measurements splits each batch
    between the two (the runs' own detections scatter by a few samples
    around it). Drawing each sensor's realisations is timed on a few runs
    and charged to its first sample; each run's stream is made afresh from
    the seed, and the pilot's noise comes from a generator of its own, so
    the pilot changes no result. The whole costs a few
    per cent of the study at most (about 2 % at N = 2,000 on the paper's
    tests), and nothing for a study of fewer than ``minimum`` run-samples
    (``total_steps * n_runs``; about a second of work), which needs no
    estimate.

    Returns
    -------
    list of (int, float)
        Segments of ``(count, seconds each)`` in the order of the
        ``on_step`` calls, covering :func:`total_steps` (for
        :class:`electroloc.progress.ProgressBar`); empty below ``minimum``.
    """
    import time

    clock = clock or time.perf_counter
    sc = simulation.scenario
    tr = simulation.trajectory
    T = len(tr.t)
    k = max(1, min(int(samples), T))
    wanted = None if names is None else set(names)
    specs = [s for s in sc.observers if wanted is None or s.name in wanted]
    segments: list[tuple[int, float]] = []
    if total_steps(sc, names) * int(n_runs) < minimum:
        return segments
    for sensor in dict.fromkeys(s.sensor for s in specs):
        clean = simulation.measurements[sensor].clean
        # Drawing the realisations (before the sensor's first sample): per run
        # it costs the same whatever N, so a few runs measure it.
        few = min(int(n_runs), 32)
        # The closures timed here run at once, in this iteration (B023 cannot see that).
        setup = _median_time(lambda: noise_realisations(sc, sensor, clean, range(few)), clock) * n_runs / few  # noqa: B023
        # The nominal log: it carries the truth's free values, which an observer
        # with free_value 'truth' compares with (the scenario alone does not).
        log = simulation.log(sensor)
        for spec in (s for s in specs if s.sensor == sensor):
            filt = build_filter(sc, spec, log)
            m = len(filt.sensor.channels)
            nominal = int(detection_start(sc, spec, clean, filt.sensor)[0])
            k0 = min(max(nominal, 0), T - k)
            # Noisy like the study's runs (identical runs made the quantile
            # bands several times dearer), from a stream of its own: the
            # study's streams are not touched.
            sigma = noise_sigmas(sc, filt.sensor.channels)
            y = clean[k0:k0 + k, None, :] + sigma * np.random.default_rng(0).standard_normal((k, n_runs, m))
            x0 = np.tile(np.asarray(spec.initial_estimates[0], dtype=np.float64), (n_runs, 1))
            P0 = spec.matrix("P0")
            cost = {}
            for label, first in (("active", 0), ("idle", k)):
                start = np.full(n_runs, first, dtype=np.int64)

                def pilot():
                    summary = _StepSummary(sc, tr.d[k0:k0 + k], tr.alpha[k0:k0 + k], n_runs, m, None)  # noqa: B023
                    run_filter(filt, y, x0, P0, start, callback=summary, keep=keep_runs)  # noqa: B023

                if label == "active":  # untimed: the first call of a filter and its summaries pays one-off costs
                    summary = _StepSummary(sc, tr.d[k0:k0 + 2], tr.alpha[k0:k0 + 2], n_runs, m, None)
                    run_filter(filt, y[:2], x0, P0, start, callback=summary, keep=keep_runs)
                cost[label] = _median_time(pilot, clock) / k
            idle, active = min(nominal, T), T - min(nominal, T)
            for _ in spec.initial_estimates:
                for count, each in ((idle, cost["idle"]), (active, cost["active"])):
                    if count and setup:  # charged to the sensor's first sample, which waits for it
                        segments.append((1, each + setup))
                        count, setup = count - 1, 0.0
                    if count:
                        segments.append((count, each))
    return segments


def _median_time(work: Callable[[], object], clock: Callable[[], float], budget: float = 0.02,
                 most: int = 5) -> float:
    """Median wall time of ``work`` over repeats until ``budget`` seconds are spent (``most`` at most).

    A single pilot of a few milliseconds is at the mercy of the scheduler on
    a busy machine (it varied fivefold); the median of several is not.
    """
    times: list[float] = []
    while len(times) < most and (not times or sum(times) < budget):
        t0 = clock()
        work()
        times.append(clock() - t0)
    return float(np.median(times))


# ------------------------------------------------------------------- tables
def montecarlo_table(study: MonteCarloStudy):
    """``montecarlo.csv``: one row per (observer, init, run); times in s, errors in m and rad."""
    import pandas as pd

    frames = []
    for run in study.runs:
        n = len(run.per_run["detection_time"])
        frames.append(pd.DataFrame({
            "observer": run.spec.name, "init": run.init, "run": np.arange(n),
            **{k: run.per_run[k] for k in MONTECARLO_COLUMNS[3:]},
        }))
    if not frames:
        return pd.DataFrame(columns=list(MONTECARLO_COLUMNS))
    return pd.concat(frames, ignore_index=True)[list(MONTECARLO_COLUMNS)]


def consistency_table(study: MonteCarloStudy):
    """``consistency.csv``: one row per sample and (observer, init).

    ``rmse_d`` (m) and ``rmse_alpha`` (rad, wrapped errors), ``anees`` and
    ``anis`` with their 95 % chi-square bounds, ``pcrb_d`` (m) and
    ``pcrb_alpha`` (rad), the square roots of the PCRB's diagonal, ``runs``
    the live runs the statistics are over, and the 5 %, 50 % and 95 %
    quantiles of ``|error|``. Empty where no run is live yet.
    """
    import pandas as pd

    t = study.simulation.trajectory.t
    frames = []
    for run in study.runs:
        c = run.consistency
        frames.append(pd.DataFrame({
            "t": t, "observer": run.spec.name, "init": run.init,
            "rmse_d": c.rmse_d, "rmse_alpha": c.rmse_alpha,
            "anees": c.anees, "anees_lower": c.anees_lower, "anees_upper": c.anees_upper,
            "anis": c.anis, "anis_lower": c.anis_lower, "anis_upper": c.anis_upper,
            "pcrb_d": run.bound.sqrt_d, "pcrb_alpha": run.bound.sqrt_alpha, "runs": c.runs,
            "err_d_q05": c.err_d_quantiles[:, 0], "err_d_q50": c.err_d_quantiles[:, 1],
            "err_d_q95": c.err_d_quantiles[:, 2], "err_alpha_q05": c.err_alpha_quantiles[:, 0],
            "err_alpha_q50": c.err_alpha_quantiles[:, 1], "err_alpha_q95": c.err_alpha_quantiles[:, 2],
        }))
    if not frames:
        return pd.DataFrame(columns=list(CONSISTENCY_COLUMNS))
    return pd.concat(frames, ignore_index=True)[list(CONSISTENCY_COLUMNS)]


def table2_mc(studies: Sequence[MonteCarloStudy]):
    """``table2_mc.csv``: Table II over the Monte Carlo runs, one row per (test, observer, init).

    * ``convergence_time_median`` and ``convergence_time_iqr`` (s, the 75 %
      minus the 25 % quantile) are over the runs that converged to the
      truth; empty if none did;
    * ``share_true``, ``share_mirror``, ``share_none``: fractions of the runs
      by where they ended (``converged_to``); ``share_diverged`` the fraction
      flagged diverged (those count as ``none``);
    * ``rmse_d_final``, ``rmse_alpha_final``: the RMSE at the last sample
      over the live runs; ``pcrb_d_final``, ``pcrb_alpha_final`` the PCRB's
      square roots there;
    * ``efficiency_d``, ``efficiency_alpha``: RMSE / sqrt(PCRB) **at the last
      sample** (1 is the best any estimator can do; the end, where every run
      has long been active, rather than a time average, which would mix in
      each run's transient after detection). Runs that ended at the mirror
      count in the RMSE, so an observer that cannot tell ``alpha`` from
      ``-alpha`` shows it here.
    """
    import pandas as pd

    rows = []
    for study in studies:
        for run in study.runs:
            p = run.per_run
            conv = p["convergence_time"][np.isfinite(p["convergence_time"])]
            det = p["detection_time"][np.isfinite(p["detection_time"])]
            q25, q50, q75 = np.quantile(conv, [0.25, 0.5, 0.75]) if conv.size else (np.nan,) * 3
            c = run.consistency
            rmse_d, rmse_a = c.rmse_d[-1], c.rmse_alpha[-1]
            bound_d, bound_a = run.bound.sqrt_d[-1], run.bound.sqrt_alpha[-1]
            to = p["converged_to"]
            rows.append({
                "test": study.scenario.name, "observer": run.spec.name, "filter": run.spec.filter,
                "init": run.init, "runs": study.n_runs,
                "detection_time_median": float(np.median(det)) if det.size else np.nan,
                "convergence_time_median": q50, "convergence_time_iqr": q75 - q25,
                "share_true": float(np.mean(to == metrics.TRUE)),
                "share_mirror": float(np.mean(to == metrics.MIRROR)),
                "share_none": float(np.mean(to == metrics.NONE)),
                "share_diverged": float(np.mean(p["diverged"])),
                "share_false_detection": float(np.mean(p["false_detection"])),
                "rmse_d_final": rmse_d, "rmse_alpha_final": rmse_a,
                "pcrb_d_final": bound_d, "pcrb_alpha_final": bound_a,
                "efficiency_d": rmse_d / bound_d, "efficiency_alpha": rmse_a / bound_a,
            })
    return pd.DataFrame(rows, columns=list(TABLE2_MC_COLUMNS))


def runs_table(study: MonteCarloStudy):
    """``runs.csv`` (``--keep-runs``): every run's estimate at every sample.

    Columns ``t, observer, init, run, d_hat, alpha_hat, P_dd, P_da, P_aa,
    active, diverged``; rows by observer, init, run, then time.
    """
    import pandas as pd

    t = study.simulation.trajectory.t
    frames = []
    for run in study.runs:
        res = run.result
        if res is None:
            raise ElectrolocError("runs_table: the study was run without keep_runs")
        T, N = res.x.shape[:2]
        frames.append(pd.DataFrame({
            "t": np.tile(t, N), "observer": run.spec.name, "init": run.init, "run": np.repeat(np.arange(N), T),
            "d_hat": res.x[:, :, 0].T.ravel(), "alpha_hat": res.x[:, :, 1].T.ravel(),
            "P_dd": res.P[:, :, 0, 0].T.ravel(), "P_da": res.P[:, :, 0, 1].T.ravel(),
            "P_aa": res.P[:, :, 1, 1].T.ravel(),
            "active": res.active.T.ravel().astype(int), "diverged": res.diverged.T.ravel().astype(int),
        }))
    return pd.concat(frames, ignore_index=True)
