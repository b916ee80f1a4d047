"""What every observer (filter) plugin shares: batched state, the filter protocol, the time loop.

A filter estimates ``X = [d, alpha]`` (m, rad) for a batch of ``N``
independent runs at once. The batch carries several initial estimates, or
Monte Carlo realisations: run ``i`` of a batch follows exactly the
arithmetic of a single run fed the same data, because every operation is
elementwise across runs and no run ever reads another's numbers.

The state of a batch is held as its five scalar components (``d``,
``alpha``, ``P_dd``, ``P_da``, ``P_aa``), each an array of shape ``(N,)``.
With the state only 2-dimensional, explicit 2x2 algebra on these components
costs a handful of elementwise operations, where stacked ``(N, 2, 2)``
matrix calls would cost microseconds each in numpy's dispatch. Storing the
three distinct entries of ``P`` keeps it symmetric by construction.

For ``N = 1`` the components are plain Python floats and the sensor is
evaluated with ``math`` instead of numpy (:meth:`BoundSensor.fused_scalar`):
the same code and expressions, about twenty times faster at that size. The
two may differ in the last bit where numpy's and the C library's
transcendental functions differ.

:func:`run_filter` drives a filter over time: detection gating, domain
health checks and divergence flagging live in :meth:`FilterLoop.advance`,
once for every filter, and for the online estimator
(:class:`electroloc.online.OnlineEstimator`) too, which re-targets a filter
at each new step with :meth:`BatchFilter.for_step`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ..errors import ElectrolocError, PluginError, exception_text, shown
from ..motion import TWO_PI, StepInputs, rk4_increment, wrap_angle  # noqa: F401  (wrap_angle re-exported)
from ..sensor import BoundSensor


class FilterState:
    """The estimates and covariances of a batch of runs at one time.

    Attributes
    ----------
    d, alpha : ndarray (N,) or float
        Estimated distance (m) and angle (rad, wrapped into ``(-pi, pi]``).
    P_dd, P_da, P_aa : ndarray (N,) or float
        The covariance entries (m^2, m rad, rad^2).
    nis : ndarray (N,) or float
        Normalised innovation squared of the last update (NaN before any).
    """

    __slots__ = ("d", "alpha", "P_dd", "P_da", "P_aa", "nis")

    def __init__(self, d, alpha, P_dd, P_da, P_aa, nis=math.nan):
        self.d, self.alpha, self.P_dd, self.P_da, self.P_aa, self.nis = d, alpha, P_dd, P_da, P_aa, nis

    @property
    def scalar(self) -> bool:
        """True when the components are Python floats (a single run)."""
        return isinstance(self.d, float)

    @property
    def x(self) -> np.ndarray:
        """The estimates, shape ``(N, 2)`` (m, rad)."""
        return np.stack([np.atleast_1d(self.d), np.atleast_1d(self.alpha)], axis=-1).astype(np.float64)

    @property
    def P(self) -> np.ndarray:
        """The covariances, shape ``(N, 2, 2)``."""
        dd, da, aa = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (self.P_dd, self.P_da, self.P_aa))
        return np.stack([np.stack([dd, da], -1), np.stack([da, aa], -1)], -2)

    def components(self) -> tuple:
        return (self.d, self.alpha, self.P_dd, self.P_da, self.P_aa, self.nis)

    def select(self, mask: Any, other: FilterState) -> FilterState:
        """Runs where ``mask`` is true from ``self``, the others from ``other``."""
        if self.scalar:
            return self if mask else other
        return FilterState(*(np.where(mask, a, b) for a, b in zip(self.components(), other.components())))

    def healthy(self) -> Any:
        """Per run: every component finite and ``P`` positive definite.

        For a symmetric 2x2 matrix, positive definite is exactly
        ``P_dd > 0`` and ``det P > 0`` (then ``P_aa > 0`` follows; it is
        tested too, for the diagnostic's sake).
        """
        det = self.P_dd * self.P_aa - self.P_da * self.P_da
        if self.scalar:
            isfinite = math.isfinite  # written out: a generator over the five costs more than the tests
            return (isfinite(self.d) and isfinite(self.alpha) and isfinite(self.P_dd) and isfinite(self.P_da)
                    and isfinite(self.P_aa) and self.P_dd > 0 and self.P_aa > 0 and det > 0)
        finite = np.isfinite(self.d) & np.isfinite(self.alpha) & np.isfinite(det)
        finite &= np.isfinite(self.P_dd) & np.isfinite(self.P_da) & np.isfinite(self.P_aa)
        return finite & (self.P_dd > 0) & (self.P_aa > 0) & (det > 0)

    @classmethod
    def from_arrays(cls, x0: np.ndarray, P0: np.ndarray, batch: bool = False) -> FilterState:
        """A batch state from ``x0`` ``(N, 2)`` and ``P0`` ``(N, 2, 2)``; floats when ``N = 1``, unless ``batch``."""
        x0 = np.asarray(x0, dtype=np.float64)
        P0 = np.asarray(P0, dtype=np.float64)
        if x0.shape[0] == 1 and not batch:
            return cls(float(x0[0, 0]), float(wrap_angle(x0[0, 1])), float(P0[0, 0, 0]),
                       float(0.5 * (P0[0, 0, 1] + P0[0, 1, 0])), float(P0[0, 1, 1]))
        nan = np.full(x0.shape[0], np.nan)
        return cls(x0[:, 0].copy(), wrap_angle(x0[:, 1]), P0[:, 0, 0].copy(),
                   0.5 * (P0[:, 0, 1] + P0[:, 1, 0]), P0[:, 1, 1].copy(), nan)


@dataclass(frozen=True)
class FilterProblem:
    """Everything a filter knows besides the measurements.

    Attributes
    ----------
    sensor : BoundSensor
        The measurement model with its parameters fixed (and the observer's
        response: calibration, free value).
    dt : float or ndarray, s
        The sample period, or every step's length (shape ``(T - 1,)``) for
        irregular sampling.
    steps : StepInputs
        The measured inputs of each of the ``T - 1`` steps (start, middle,
        end), shape ``(T - 1,)`` or ``(T - 1, N)`` when every run has its
        own odometry.
    Q : ndarray (2, 2)
        Process-noise intensity (m^2/s, m rad/s, rad^2/s); ``Q * dt`` is
        added each step.
    R : ndarray (m, m)
        Measurement-noise covariance (A^2).
    input_noise : (float, float)
        Standard deviations of the measured speed (m/s) and yaw rate
        (rad/s) at each sample; see :func:`input_noise_covariance`.
    """

    sensor: BoundSensor
    dt: Any
    steps: StepInputs
    Q: np.ndarray
    R: np.ndarray
    input_noise: tuple[float, float] = (0.0, 0.0)

    @property
    def n_steps(self) -> int:
        return int(np.asarray(self.steps.V0).shape[0])

    @property
    def dts(self) -> np.ndarray:
        """Every step's length (s), shape ``(T - 1,)``."""
        return np.broadcast_to(np.asarray(self.dt, dtype=np.float64), (self.n_steps,))

    def step_columns(self) -> tuple[np.ndarray, StepInputs]:
        """``dt`` shaped to broadcast against the steps' inputs, and the inputs."""
        shape = np.asarray(self.steps.V0).shape
        return self.dts.reshape((self.n_steps,) + (1,) * (len(shape) - 1)), self.steps


def input_noise_covariance(alpha: Any, V: Any, dt: Any, sigma_V: float, sigma_w: float) -> tuple[Any, Any, Any]:
    """The covariance one step's input errors add to ``(d, alpha)``: ``(q_dd, q_da, q_aa)``.

    With the measured speed and yaw rate off by independent errors of
    standard deviations ``sigma_V`` (m/s) and ``sigma_w`` (rad/s) over a
    step of length ``dt``, the step's increments ``Delta d = -V cos(alpha) dt``
    and ``Delta alpha = psi_dot dt`` change, to first order, by
    ``G (dV, dw)`` with

        G = [[-dt cos(a), V dt^2 sin(a) / 2], [0, dt]],   a = alpha + psi_dot dt / 2 (mid-step),

    and the step adds ``G diag(sigma_V^2, sigma_w^2) G^T`` to the predicted
    covariance. The errors of consecutive samples are taken as independent
    from step to step (white odometry noise); a constant bias is not
    modelled (it is an error the filter cannot see).
    """
    c, s = np.cos(alpha), np.sin(alpha)
    g00 = -dt * c
    g01 = 0.5 * V * dt * dt * s
    g11 = dt
    vV, vw = sigma_V * sigma_V, sigma_w * sigma_w
    return g00 * g00 * vV + g01 * g01 * vw, g01 * g11 * vw, g11 * g11 * vw


@dataclass(frozen=True)
class StepTables:
    """The per-step constants of the RK4 prediction, one entry per step (Python floats, or ``(N,)`` rows).

    Every RK4 stage angle is ``alpha + c_i`` with ``c_i`` fixed by the
    inputs, so a step's ``d``-increment at any ``alpha`` follows from its
    value ``dd0`` and slope ``f0`` at ``alpha = 0``
    (:mod:`electroloc.observers.ekf`); ``dalpha`` is the step's angle
    increment, ``q`` the entries of ``Q dt``, ``Vh``, ``wh`` the mid-step
    inputs and ``dt`` the step's length, for the input noise.
    """

    dd0: list
    f0: list
    dalpha: list
    q: list
    Vh: list
    wh: list
    dt: list

    @staticmethod
    def intensity(Q: np.ndarray) -> tuple[float, float, float]:
        """``Q``'s three distinct entries (the off-diagonal one symmetrised), as floats."""
        Q = np.asarray(Q, dtype=np.float64)
        return float(Q[0, 0]), float(0.5 * (Q[0, 1] + Q[1, 0])), float(Q[1, 1])

    @classmethod
    def of(cls, problem: FilterProblem) -> StepTables:
        """Every step of ``problem``, vectorised (one call of :func:`~electroloc.motion.rk4_increment`)."""
        dt, steps = problem.step_columns()
        shape = np.asarray(steps.V0).shape
        dd0, dalpha, f0 = rk4_increment(np.zeros(shape), steps, dt)
        q00, q01, q11 = cls.intensity(problem.Q)
        dts = problem.dts.tolist()
        # Python lists: indexing them with an int is ~10x cheaper than numpy;
        # with every run's own inputs, rows of (N,) arrays.
        rows = (lambda a: np.asarray(a).tolist()) if len(shape) == 1 else list
        return cls(rows(dd0), rows(f0), rows(np.broadcast_to(dalpha, shape)),
                   [(q00 * h, q01 * h, q11 * h) for h in dts],
                   rows(np.asarray(steps.Vh, dtype=np.float64) * np.ones(shape)),
                   rows(np.asarray(steps.wh, dtype=np.float64) * np.ones(shape)),
                   rows(np.reshape(problem.dts, (len(dts),) + (1,) * (len(shape) - 1)) * np.ones(shape)))

    @classmethod
    def one(cls, dt: float, inputs: StepInputs, intensity: tuple[float, float, float]) -> StepTables:
        """One step of length ``dt`` (s) with float ``inputs`` and ``Q``'s :meth:`intensity`: the numbers
        :meth:`of` gives that step, bit for bit (the same expressions on floats;
        :func:`~electroloc.motion.rk4_increment` uses numpy's cos and sin on floats too), in a few
        microseconds."""
        dd0, dalpha, f0 = rk4_increment(0.0, inputs, dt)
        q00, q01, q11 = intensity
        return cls([dd0], [f0], [dalpha], [(q00 * dt, q01 * dt, q11 * dt)], [inputs.Vh], [inputs.wh], [dt])


#: The largest ``domain_margin`` option (m): a margin beyond any sensor's size is a typo.
MAX_DOMAIN_MARGIN = 1000.0


class BatchFilter(ABC):
    """Base class of observer plugins (entry-point group ``electroloc.observers``).

    A subclass implements :meth:`predict` (from sample ``k`` to ``k + 1``)
    and :meth:`update` (with sample ``k``'s measurement), both on a whole
    :class:`FilterState` batch, returning a new state. Gating, health
    checks and recording are :func:`run_filter`'s job.

    Parameters
    ----------
    problem : FilterProblem
    options : mapping
        The scenario's ``options`` for this observer, as returned by
        :meth:`check_options`.
    """

    #: Options a subclass accepts, with their defaults.
    OPTIONS: ClassVar[Mapping[str, float]] = {"domain_margin": 0.01}
    #: How errors name this filter, e.g. ``filter plugin 'ekf' (electroloc 0.2.0)``; the host sets it on load.
    plugin: str = ""

    def __init__(self, problem: FilterProblem, options: Mapping[str, Any] | None = None):
        self.problem = problem
        self.sensor = problem.sensor
        self.options = dict(self.check_options(dict(options or {})))
        self.domain_margin = float(self.options["domain_margin"])

    @classmethod
    def check_options(cls, options: dict) -> dict:
        """Validate and complete the scenario's ``options``.

        ``domain_margin`` (m, default 0.01, in ``[0, 1000]``) is how far
        inside the validity domain :meth:`project` keeps the estimate.

        A value may be a number or a string holding one (``'1e-3'``), as
        everywhere in a scenario.

        Raises
        ------
        ValueError
            An unknown option, or a bad value; the message starts with the
            option's name (the scenario loader adds the file and key).
        """

        out = dict(cls.OPTIONS)
        for key, value in options.items():
            if key not in cls.OPTIONS:
                raise ValueError(f"unknown option {shown(key)}; expected {', '.join(cls.OPTIONS) or 'none'}")
            if isinstance(value, str):
                try:
                    value = float(value.strip())
                except ValueError:
                    raise ValueError(f"{key}: must be a number, got the string {shown(value)}") from None
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{key}: must be a number, got {shown(value)}")
            try:
                value = float(value)
            except OverflowError:
                raise ValueError(f"{key}: is too large: {shown(value)}") from None
            if not math.isfinite(value):
                raise ValueError(f"{key}: must be finite, got {value}")
            out[key] = value
        if not 0.0 <= out["domain_margin"] <= MAX_DOMAIN_MARGIN:
            raise ValueError(f"domain_margin: must be >= 0 and <= {MAX_DOMAIN_MARGIN:g} (m), "
                             f"got {out['domain_margin']:g}")
        return out

    # ------------------------------------------------------------ filter API
    @abstractmethod
    def predict(self, state: FilterState, k: int) -> FilterState:
        """Propagate the batch from sample ``k`` to ``k + 1``."""

    @abstractmethod
    def update(self, state: FilterState, y: list) -> FilterState:
        """Correct the batch with one sample: ``y`` is a list of ``m`` channel values (arrays or floats)."""

    def for_step(self, dt: float, inputs: StepInputs) -> BatchFilter:
        """This filter re-targeted at one new step: a filter whose step ``0`` has length ``dt`` (s) and ``inputs``
        (floats), for an online estimator that learns the inputs one sample at a time.

        Its ``predict(state, 0)`` must compute exactly what this filter's
        ``predict(state, k)`` does for a step ``k`` with the same length and
        inputs. This default rebuilds the filter from a one-step
        :class:`FilterProblem` (correct for any plugin whose set-up is
        elementwise over the steps, but it repeats the whole set-up);
        a filter with a cheaper way overrides it (the EKF and the UKF
        replace their :class:`StepTables`).
        """
        one = StepInputs(*(np.array([float(getattr(inputs, f))]) for f in ("V0", "Vh", "V1", "w0", "wh", "w1")))
        return type(self)(replace(self.problem, dt=float(dt), steps=one), self.options)

    # --------------------------------------------------------------- helpers
    def project(self, d: Any, alpha: Any) -> Any:
        """Keep the estimate in the model's domain: return ``d`` raised where needed.

        The sensor models are valid only while both spheres are clear of the
        wall (``margin > 0``, with ``margin = d - (L/2)|cos alpha| - R`` for
        the dipoles) and singular at ``2 d = L cos alpha``. An estimate
        whose margin falls below ``domain_margin`` is moved along ``d``, at
        fixed ``alpha``, to margin ``domain_margin``: the smallest change
        that restores validity, since a clearance grows one-for-one with
        ``d``. ``alpha`` is left alone: it carries the orientation, which the
        domain does not constrain. The covariance is not changed.
        """
        floor = self.domain_margin
        if isinstance(d, float):
            short = floor - self.sensor.margin_scalar(d, alpha)
            return d + short if short > 0 else d
        shortfall = floor - np.asarray(self.sensor.margin(d, alpha), dtype=np.float64)
        return d + np.maximum(shortfall, 0.0)


class RK4Filter(BatchFilter):
    """A filter whose prediction is the RK4 step of eq. (8), read from :class:`StepTables` (the EKF, the UKF).

    Its set-up computes every step's constants at once; :meth:`for_step`
    computes one step's (:meth:`StepTables.one`) and shares the rest (the
    sensor, the whitening of ``R``, the options), so an online estimator
    re-targets it in microseconds.
    """

    def __init__(self, problem: FilterProblem, options: Mapping[str, Any] | None = None):
        super().__init__(problem, options)
        self._input_noise = tuple(float(v) for v in problem.input_noise)
        self._intensity = StepTables.intensity(problem.Q)
        self._set_steps(StepTables.of(problem))

    def _set_steps(self, tables: StepTables) -> None:
        self._dd0, self._f0, self._dalpha, self._q = tables.dd0, tables.f0, tables.dalpha, tables.q
        self._Vh, self._wh, self._dts = tables.Vh, tables.wh, tables.dt

    def for_step(self, dt: float, inputs: StepInputs) -> RK4Filter:
        """This filter at one new step (see :meth:`BatchFilter.for_step`): a shallow copy with that step's
        constants."""
        new = object.__new__(type(self))  # a shallow copy, as copy.copy makes it but 5 times cheaper
        new.__dict__.update(self.__dict__)
        new._set_steps(StepTables.one(dt, inputs, self._intensity))
        return new


@dataclass
class FilterResult:
    """A batch's estimates over time, from :func:`run_filter` with ``keep=True``.

    Attributes
    ----------
    x : ndarray (T, N, 2)
        Estimates (m, rad) at every sample.
    P : ndarray (T, N, 2, 2)
        Covariances.
    nis : ndarray (T, N)
        NIS of the latest update made by each sample (NaN before the first).
    active : ndarray of bool (T, N)
        The observer had been set in motion (detection latched) by then.
    diverged : ndarray of bool (T, N)
        The run had failed its health check by then; it is frozen at its
        last healthy state.
    start : ndarray of int (N,)
        Sample index of detection per run (``T`` if never).
    """

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    active: np.ndarray
    diverged: np.ndarray
    start: np.ndarray


StepCallback = Callable[[int, FilterState, Any, Any], None]

#: What a filter's arithmetic raises when a run diverges; anything else a plugin raises is its failure.
DIVERGENCE = (FloatingPointError, OverflowError, ZeroDivisionError, np.linalg.LinAlgError)


def _arithmetic(exc: BaseException) -> bool:
    """``exc`` is a divergence: one of :data:`DIVERGENCE`, or ``math``'s domain error (``math.sqrt(-1)``)."""
    if isinstance(exc, DIVERGENCE):
        return True
    return (isinstance(exc, ValueError) and not isinstance(exc, ElectrolocError)
            and "math domain error" in exception_text(exc))


def _failed(filt: BatchFilter, what: str, exc: BaseException) -> PluginError:
    """A filter's own failure (not arithmetic) in one line naming it and the exception."""
    who = filt.plugin or f"filter {type(filt).__name__}"
    return PluginError(f"{who} failed in {what}: {exception_text(exc)}")


#: A detection sample later than any real one: "not detected (yet)".
NEVER = np.iinfo(np.int64).max


class FilterLoop:
    """A batch of runs advanced one sample at a time: the per-sample rule of :func:`run_filter`.

    Detection gating, missing channels, health checks and divergence are
    written here once, for :func:`run_filter` (which knows every sample)
    and for :class:`electroloc.online.OnlineEstimator` (which learns them
    one at a time, and the detection sample when it happens).

    Parameters
    ----------
    x0 : ndarray (N, 2)
        Initial estimates (m, rad).
    P0 : ndarray (2, 2) or (N, 2, 2)
        Initial covariances.
    start : ndarray of int (N,)
        Per run, the detection sample (:data:`NEVER`: not known, see
        :meth:`detect`).
    batch : bool
        Take the array path even for ``N = 1`` (see :func:`run_filter`).

    Attributes
    ----------
    state : FilterState
        After the latest sample.
    active, diverged : bool or ndarray of bool (N,)
        After the latest sample: detection latched; the run failed its
        health check (and is frozen at its last healthy state). Floats and
        bools on the single-run path, arrays on the batch path.
    """

    __slots__ = ("state", "scalar", "start", "first", "initial_ok", "active", "diverged", "n_runs")

    def __init__(self, x0: np.ndarray, P0: np.ndarray, start: Any, batch: bool = False):
        x0 = np.asarray(x0, dtype=np.float64)
        self.n_runs = n_runs = x0.shape[0]
        P0 = np.broadcast_to(np.asarray(P0, dtype=np.float64), (n_runs, 2, 2))
        self.start = np.broadcast_to(np.asarray(start, dtype=np.int64), (n_runs,)).copy()
        self.state = FilterState.from_arrays(x0, P0, batch=batch)
        self.scalar = self.state.scalar
        self.initial_ok = self.state.healthy()
        self.first = int(self.start[0])
        self.active: Any = False if self.scalar else np.zeros(n_runs, dtype=bool)
        self.diverged: Any = False if self.scalar else np.zeros(n_runs, dtype=bool)

    def detect(self, k: int) -> None:
        """Detection latched at sample ``k`` for every run (before :meth:`advance` of sample ``k``)."""
        self.start[:] = k
        self.first = k

    def advance(self, filt: BatchFilter, k: int, step: int, y: Any) -> None:
        """Process sample ``k``: before detection nothing; at it the first update from the initial state, with
        no prediction; after it ``filt.predict(state, step)`` (from sample ``k - 1``) then the update.

        ``y`` is the sample's measurement: on the single-run path a list of
        ``m`` floats, on the batch path an array ``(m,)`` (shared by every
        run) or ``(N, m)``. A sample with any channel missing (NaN) gets no
        update. Callers run this under ``np.errstate`` with invalid, over
        and divide ignored (non-finite numbers are the health check's
        business).
        """
        if self.scalar:
            first = self.first
            active: Any = k >= first
            self.active = active
            if k == first and not self.initial_ok:
                self.diverged = True
            if active and not self.diverged:
                state = self.state
                what = "predict()"
                try:
                    new = state if k == first else filt.predict(state, step)
                    if not any(v != v for v in y):  # a missing channel (NaN): predict through
                        what = "update()"
                        new = filt.update(new, y)
                    healthy = new.healthy()
                except (KeyboardInterrupt, ElectrolocError):
                    raise
                except BaseException as exc:  # noqa: BLE001 - a plugin's failure must not pass for divergence
                    # Python floats raise (overflow, division by zero) where numpy arrays give inf or
                    # NaN: the same divergence. Anything else is the filter's own failure.
                    if not _arithmetic(exc):
                        raise _failed(filt, what, exc) from exc
                    healthy = False
                if healthy:
                    self.state = new
                else:
                    self.diverged = True
            return
        start = self.start
        active = k >= start
        self.active = active
        diverged: Any = self.diverged | ((k == start) & ~self.initial_ok)
        live = active & ~diverged
        if live.any():
            state = self.state
            what = "predict()"
            try:
                moving = live & (k > start)
                new = filt.predict(state, step).select(moving, state) if moving.any() else state
                what = "update()"
                per_run = y.ndim == 2
                yk: list[Any] = [y[:, j] for j in range(y.shape[-1])] if per_run else [float(v) for v in y]
                missing = np.isnan(y).any(axis=-1)
                if np.all(missing):
                    pass  # no measurement at this sample: predict through
                elif np.any(missing):
                    filled = [np.where(missing, 0.0, v) for v in yk] if per_run else yk
                    new = filt.update(new, filled).select(~missing, new)
                else:
                    new = filt.update(new, yk)
                ok = new.healthy()
            except (KeyboardInterrupt, ElectrolocError):
                raise
            except BaseException as exc:  # noqa: BLE001 - as on the single-run path
                if not _arithmetic(exc):
                    raise _failed(filt, what, exc) from exc
                new, ok = state, np.zeros(self.n_runs, dtype=bool)  # which run failed is unknown: all stepped
            diverged = diverged | (live & ~ok)
            self.state = new.select(live & ok, state)
        self.diverged = diverged


def run_filter(
    filt: BatchFilter,
    y: np.ndarray,
    x0: np.ndarray,
    P0: np.ndarray,
    start: np.ndarray,
    *,
    callback: StepCallback | None = None,
    keep: bool = True,
    batch: bool = False,
) -> FilterResult | None:
    """Run a filter over every sample, with detection gating and health checks.

    Parameters
    ----------
    filt : BatchFilter
    y : ndarray, A
        Measurements, shape ``(T, m)`` (the same for every run) or
        ``(T, N, m)``.
    x0 : ndarray, shape (N, 2)
        Initial estimates (m, rad).
    P0 : ndarray, shape (2, 2) or (N, 2, 2)
        Initial covariances.
    start : ndarray of int, shape (N,)
        Per run, the sample index at which detection latched (``>= T``:
        never). Before it the estimate stays at ``x0`` and ``P`` at ``P0``;
        at it the first update is made, with no prediction (the initial
        estimate is the estimate at detection); after it each sample is a
        prediction then an update.
    callback : callable, optional
        ``callback(k, state, active, diverged)`` after each sample ``k``;
        lets a caller keep summaries instead of trajectories.
    keep : bool
        Record and return every sample's state (else return ``None``).
    batch : bool
        Take the array path even for ``N = 1``: a Monte Carlo study of one
        run then computes exactly what run 0 of a larger study does (the
        single-run fast path, Python floats and ``math``, may differ in the
        last bit).

    Returns
    -------
    FilterResult or None

    Raises
    ------
    PluginError
        The filter raised something other than an arithmetic error
        (:data:`DIVERGENCE`) or an :class:`~electroloc.errors.ElectrolocError`,
        ``SystemExit`` included: one line naming it, its method and the
        exception.

    Notes
    -----
    A sample with any channel missing (NaN) gets no update: the filter
    predicts through it. An arithmetic error raised in ``predict`` or
    ``update`` flags the runs being stepped as diverged, like a non-finite
    result. After every prediction and update the run's health is checked
    (:meth:`FilterState.healthy`), and the initial state's at detection. A
    run that fails is flagged as diverged from that sample on and frozen at
    its last healthy state, so outputs never carry silent NaN. The rule for
    one sample is :meth:`FilterLoop.advance`.
    """
    loop = FilterLoop(x0, P0, start, batch=batch)
    n_runs = loop.n_runs
    y = np.asarray(y, dtype=np.float64)
    T = y.shape[0]
    if loop.scalar:
        rows: Any = [[float(v) for v in row] for row in (y if y.ndim == 2 else y[:, 0, :])]
    else:
        rows = y
    advance = loop.advance
    if keep:
        record: list[tuple] = []
        active_log = np.zeros((T, n_runs), dtype=bool)
        diverged_log = np.zeros((T, n_runs), dtype=bool)
    # Non-finite numbers are the health check's business (the run is flagged
    # diverged), not numpy warnings on the user's terminal.
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        for k in range(T):
            advance(filt, k, k - 1, rows[k])
            if keep:
                record.append(loop.state.components())
                active_log[k] = loop.active
                diverged_log[k] = loop.diverged
            if callback is not None:
                callback(k, loop.state, loop.active, loop.diverged)
    if not keep:
        return None
    comps = np.array(record, dtype=np.float64).reshape(T, 6, n_runs)
    x = np.stack([comps[:, 0], comps[:, 1]], axis=-1)
    P = np.empty((T, n_runs, 2, 2))
    P[..., 0, 0], P[..., 0, 1], P[..., 1, 0], P[..., 1, 1] = comps[:, 2], comps[:, 3], comps[:, 3], comps[:, 4]
    return FilterResult(x, P, comps[:, 5], active_log, diverged_log, np.minimum(loop.start, T))
