"""An observer run online: one sample in, the current belief out, with no look-ahead.

:class:`OnlineEstimator` is what a robot's control loop owns. Built from an
observer configuration (or a scenario) and one of its observers, it takes
each sample as it is measured, ``step(t, V, psi_dot, measurement)``, and
returns an :class:`OnlineEstimate`: the estimate and covariance of every
initial estimate, whether the wall has been detected, whether a run has
diverged, the NIS of the update and any warning.

It computes exactly what :func:`electroloc.estimate.estimate` computes on
the same log, sample for sample and bit for bit (``tests/test_online.py``
checks it on simulated logs, with gaps and missing samples, for the EKF and
the UKF), because every rule is the one the batch path uses:

* the step from sample ``k`` to ``k + 1`` is predicted when sample ``k + 1``
  arrives, with the inputs at both ends (:func:`~electroloc.estimate.log_steps`'
  start, mean and end) and the length :func:`~electroloc.estimate.step_length`
  gives; the filter is re-targeted at that step by
  :meth:`~electroloc.observers.base.BatchFilter.for_step` (for the EKF and
  the UKF, only the step's constants are computed);
* detection is :class:`~electroloc.metrics.DetectionLatch`, the rule of
  :func:`~electroloc.metrics.detection_index` one sample at a time;
* gating, missing channels, health checks and divergence are
  :meth:`~electroloc.observers.base.FilterLoop.advance`, the rule
  :func:`~electroloc.observers.base.run_filter` applies.

A step costs the same bounded work whatever the history: one prediction,
one update, a few dozen float operations; memory does not grow.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import SampleError, ScenarioError, shown
from .estimate import detection_rule, early_detection_line, observer_filter, step_length
from .logdata import GAP_FACTOR
from .motion import StepInputs, wrap_angle
from .observers.base import NEVER, FilterLoop
from .scenario import ObserverSpec, Scenario, load_config

__all__ = ["OnlineEstimate", "OnlineEstimator"]

#: How many recent steps the gap warning takes its median over.
GAP_WINDOW = 100
#: How many first samples of the detection channel the early-detection warning quotes the median of.
EARLY_SAMPLES = 5


_INFINITE = (math.inf, -math.inf)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class OnlineEstimate:
    """The belief after one sample (:meth:`OnlineEstimator.step`).

    Attributes
    ----------
    sample : int
        0-based index of the sample.
    t : float, s
        Its time.
    x : ndarray (N, 2), read-only
        The estimate ``[d_hat, alpha_hat]`` (m, rad; ``alpha_hat`` wrapped
        into ``(-pi, pi]``) of each of the ``N`` initial estimates; the
        initial estimate itself before detection.
    P : ndarray (N, 2, 2), read-only
        Their covariances (m^2, m rad, rad^2).
    nis : ndarray (N,), read-only
        Normalised innovation squared of each run's latest update (NaN
        before the first).
    active : bool
        The wall has been detected (detection latches).
    diverged : ndarray of bool (N,), read-only
        The run failed its health check; it is frozen at its last healthy
        state from then on.
    warnings : tuple of str
        What this sample gave cause to say (a gap before it, a detection at
        the first possible sample, a run that diverged at it).
    """

    sample: int
    t: float
    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    active: bool
    diverged: np.ndarray
    warnings: tuple[str, ...] = ()

    @property
    def d_hat(self) -> np.ndarray:
        """The distance estimates (m), shape ``(N,)``."""
        return self.x[:, 0]

    @property
    def alpha_hat(self) -> np.ndarray:
        """The angle estimates (rad), shape ``(N,)``."""
        return self.x[:, 1]

    def rows(self, observer: str, d: float = math.nan, alpha: float = math.nan) -> list[tuple]:
        """This sample's rows of ``estimates.csv`` (:data:`~electroloc.estimate.ESTIMATE_COLUMNS`), one per
        initial estimate: ``t``, ``observer``, ``init``, the truth ``d``, ``alpha`` (wrapped; NaN when unknown),
        ``d_hat``, ``alpha_hat``, ``P_dd``, ``P_da``, ``P_aa``, ``active`` and ``diverged`` (0/1)."""
        alpha = wrap_angle(alpha) if alpha == alpha else alpha
        active = int(self.active)
        return [(self.t, observer, i, d, alpha, float(x[0]), float(x[1]), float(P[0, 0]), float(P[0, 1]),
                 float(P[1, 1]), active, int(div)) for i, (x, P, div) in enumerate(zip(self.x, self.P, self.diverged))]


class OnlineEstimator:
    """One observer of a configuration, run online, one sample at a time.

    Parameters
    ----------
    config : Scenario, str or path
        An observer configuration (:func:`electroloc.load_config`), or the
        path of its file (read with ``load_config``), or a scenario.
    observer : str, optional
        The observer's name; by default the configuration's only observer
        (a configuration with several must name one).
    initial : int, optional
        Run only this initial estimate (0-based index into the observer's
        ``initial_estimates``); by default all of them, as one batch.
    batch : bool
        Take the array path even for one run, so that ``initial=i`` gives
        bit for bit what run ``i`` of the whole batch gives (the single-run
        path uses Python floats, faster, and may differ in the last bit).
    free_values : array_like (m,), optional, A
        The truth's far-field values, for a scenario's observer with
        ``free_value: truth`` (a simulated log's ``free_values``).

    Raises
    ------
    ScenarioError
        No such observer, several and none named, an initial-estimate
        index out of range, or ``free_value: truth`` without
        ``free_values``.

    Examples
    --------
    >>> est = OnlineEstimator(load_config("config.yaml"), "Ofk1")  # doctest: +SKIP
    >>> for t, V, psi_dot, currents in robot.samples():             # doctest: +SKIP
    ...     belief = est.step(t, V, psi_dot, currents)
    ...     if belief.active and not belief.diverged[0]:
    ...         steer(belief.x[0], belief.P[0])
    """

    def __init__(self, config: Scenario | str | os.PathLike[str], observer: str | None = None,
                 initial: int | None = None, *, batch: bool = False, free_values: Any = None):
        if isinstance(config, (str, os.PathLike)):

            config = load_config(os.fspath(config))
        elif not isinstance(config, Scenario):
            raise TypeError("config: expected an observer configuration (electroloc.load_config), a scenario or "
                            f"the path of a configuration file, got {type(config).__name__}")
        self.config = config
        self.spec = spec = _observer(config, observer)
        if spec.free_value == "truth" and free_values is None:
            raise ScenarioError(config.path, f"observers[{spec.name}].free_value",
                                "'truth' needs the truth's far-field values: pass free_values (a simulated log's)")
        self.sensor = sensor = spec.bound_sensor(  # as estimate's observer_sensor
            np.asarray(free_values, dtype=np.float64) if spec.free_value == "truth" else None)
        inits = np.array(spec.initial_estimates, dtype=np.float64)
        if initial is not None:
            if isinstance(initial, bool) or not isinstance(initial, (int, np.integer)) \
                    or not 0 <= initial < len(inits):
                raise ScenarioError(config.path, f"observers[{spec.name}].initial_estimates",
                                    f"has {len(inits)} initial estimate(s); initial={shown(initial)} is not an index "
                                    f"from 0 to {len(inits) - 1}")
            inits = inits[[int(initial)]]
        self.initial_estimates = _frozen(inits)
        self.channels: tuple[str, ...] = tuple(sensor.channels)
        self._m = len(self.channels)
        self.rule = detection_rule(config, spec, sensor)
        self._latch = self.rule.latch()
        # A filter over one placeholder step: every real step is for_step's.
        placeholder = StepInputs(*(np.zeros(1) for _ in range(6)))
        self._filter = observer_filter(spec, sensor, 1.0, placeholder)
        self._loop = FilterLoop(inits, spec.matrix("P0"), NEVER, batch=batch)
        self._k = 0
        self._last: tuple[float, float, float] | None = None  # t, V, psi_dot of the previous sample
        self._first_step = math.nan
        self._min_step = math.inf
        self._recent: deque[float] = deque(maxlen=GAP_WINDOW)
        self._early: list[float] = []
        self._reported = np.zeros(len(inits), dtype=bool)

    # ------------------------------------------------------------- queries
    @property
    def name(self) -> str:
        """The observer's name."""
        return self.spec.name

    @property
    def n_runs(self) -> int:
        """How many initial estimates run (``N``)."""
        return int(self.initial_estimates.shape[0])

    @property
    def samples(self) -> int:
        """How many samples have been taken."""
        return self._k

    @property
    def detection_sample(self) -> int | None:
        """The 0-based sample at which the wall was detected, or None."""
        return self._latch.index

    # --------------------------------------------------------------- steps
    def step(self, t: float, V: float, psi_dot: float, measurement: Sequence[float] | np.ndarray) -> OnlineEstimate:
        """Take one sample and return the belief after it.

        Parameters
        ----------
        t : float, s
            The sample's time: strictly later than the previous one's
            (steps may be irregular).
        V, psi_dot : float, m/s and rad/s
            The measured speed and yaw rate at ``t``.
        measurement : sequence of float, A
            The sensor's channels, in the order of :attr:`channels`; NaN
            for a missing one (the sample then gets no update).

        Raises
        ------
        SampleError
            ``t`` not after the previous sample's, a non-finite ``t``, ``V``
            or ``psi_dot``, an infinite channel, or the wrong number of
            channels. The estimator is left as it was: the next sample may
            follow.
        """
        t, V, w, y = self._checked(t, V, psi_dot, measurement)
        k = self._k
        loop = self._loop
        warnings: list[str] = []
        length = 0.0
        if self._last is not None:
            t0, V0, w0 = self._last
            raw = t - t0
            if k == 1:
                self._first_step = raw
            length = step_length(raw, self._first_step)
            warnings += self._gap(raw, t0)
        latch = self._latch
        was = latch.latched
        value = y[self.rule.channel]
        if latch.push(value) and not was:
            loop.detect(k)
            if k == self.rule.persistence - 1:
                line, expected = early_detection_line(self.spec, self.sensor, float(np.nanmedian(
                    self._early + [value])), k, float(t), self.rule.persistence)
                if not expected:  # an observer uncalibrated on purpose: expected, nothing to warn about
                    warnings.append(line)
        if len(self._early) < EARLY_SAMPLES:
            self._early.append(value)
        filt = self._filter
        if self._last is not None and k > loop.first:  # a prediction from the previous sample: its step's filter
            filt = filt.for_step(length, StepInputs(V0, 0.5 * (V0 + V), V, w0, 0.5 * (w0 + w), w))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            loop.advance(filt, k, 0, y if loop.scalar else np.array(y, dtype=np.float64))
        self._last = (t, V, w)
        self._k = k + 1
        return self._result(k, t, warnings)

    def _checked(self, t: Any, V: Any, psi_dot: Any, measurement: Any) -> tuple[float, float, float, list[float]]:
        """The sample as floats, or a SampleError (before anything changes)."""
        isfinite = math.isfinite
        try:
            t, V, w = float(t), float(V), float(psi_dot)
            ok = isfinite(t) and isfinite(V) and isfinite(w)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            for field, value in (("t", t), ("V", V), ("psi_dot", psi_dot)):
                try:
                    number = float(value)
                except (TypeError, ValueError):
                    raise SampleError(f"{field} must be a number, got {shown(value)}", field, value) from None
                if not isfinite(number):
                    raise SampleError(f"{field} must be finite, got {number}", field, value)
        if self._last is not None and not t > self._last[0]:
            before = self._last[0]
            what = "repeats the time before it" if t == before else "goes back in time"
            raise SampleError(f"t = {t:.17g} s {what} ({before:.17g} s); times must be strictly increasing",
                              "t", t)
        try:
            y = [float(v) for v in measurement]
        except (TypeError, ValueError):
            raise SampleError(f"the measurement must be {self._m} number(s) ({', '.join(self.channels)}), got "
                              f"{shown(measurement)}", "measurement", measurement) from None
        if len(y) != self._m:
            raise SampleError(f"the measurement has {len(y)} value(s); the sensor has {self._m} channel(s) "
                              f"({', '.join(self.channels)})", "measurement", measurement)
        for c, v in zip(self.channels, y):
            if v in _INFINITE:
                raise SampleError(f"channel {c} must be finite (or NaN for missing), got {v}", "measurement", v)
        return t, V, w, y

    def _gap(self, raw: float, t0: float) -> list[str]:
        """A warning for a step over GAP_FACTOR times the median of the recent steps (as estimate's, causally)."""
        out = []
        # A gap is longer than GAP_FACTOR times the median of the window, so
        # than GAP_FACTOR times the shortest step seen: the median is only
        # computed for a step that passes that cheap test.
        if self._recent and raw > GAP_FACTOR * self._min_step:
            median = float(np.median(self._recent))
            if raw > GAP_FACTOR * median:
                out.append(f"observer {self.name}: a gap of {raw:.3g} s after t = {t0:.4g} s (over {GAP_FACTOR:g} "
                           f"times the median of the last {len(self._recent)} steps); the filter predicts "
                           "through it")
        self._recent.append(raw)
        self._min_step = min(self._min_step, raw)
        return out

    def _result(self, k: int, t: float, warnings: list[str]) -> OnlineEstimate:
        loop = self._loop
        d, alpha, P_dd, P_da, P_aa, nis = loop.state.components()
        # One read-only array per result and the fields as views of it
        # (views of a read-only array are read-only): a few numpy calls.
        if loop.scalar:
            values = np.array([[d, alpha, P_dd, P_da, P_da, P_aa, nis]])
            diverged = np.array([loop.diverged])
        else:
            values = np.stack([d, alpha, P_dd, P_da, P_da, P_aa, np.broadcast_to(nis, d.shape)], axis=-1)
            diverged = np.array(loop.diverged, dtype=bool)
        values.setflags(write=False)
        diverged.setflags(write=False)
        if (loop.diverged is True or loop.diverged is not False and loop.diverged.any()) and \
                not self._reported.all():
            fresh = diverged & ~self._reported
            self._reported = self._reported | diverged
            for i in np.flatnonzero(fresh):
                warnings.append(f"observer {self.name}, initial estimate {int(i)}: diverged at t = {t:.6g} s (the "
                                "covariance failed its health check); frozen at its last healthy state")
        return OnlineEstimate(k, t, values[:, 0:2], values[:, 2:6].reshape(-1, 2, 2), values[:, 6],
                              self._latch.latched, diverged, tuple(warnings))


def _observer(config: Scenario, name: str | None) -> ObserverSpec:
    specs = list(config.observers)
    names = ", ".join(s.name for s in specs)
    if name is None:
        if len(specs) != 1:
            raise ScenarioError(config.path, "observers", f"has {len(specs)} observers ({names}); name the one "
                                                          "to run")
        return specs[0]
    for s in specs:
        if s.name == name:
            return s
    raise ScenarioError(config.path, "observers", f"has no observer {shown(name)}; it has {names or 'none'}")
