"""The validated scenario, as frozen dataclasses.

Truth and belief are kept apart. What makes the data (the world) is the
trajectory (``state``, ``pose``, ``inputs``), each observed sensor's
:class:`TruthSpec` (the model that generates its channels and the
instrument's gain and offset), the measurement ``noise`` and the
:class:`Odometry` errors of the measured inputs. What interprets the data
(belief) is each :class:`ObserverSpec`: its sensor model with its own
parameters (possibly calibrated), its response (gain, offset, free value),
its filter and tuning. They meet only through a log (:mod:`electroloc.logs`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..plugins import load_sensor
from ..sensor import Response, ResponseBound

__all__ = [
    "Convergence", "Detection", "Inputs", "LogFormat", "ObservabilitySettings", "ObserverSpec", "Odometry",
    "Scenario", "Signal", "TruthSpec",
]


@dataclass(frozen=True)
class LogFormat:
    """How a log file is written: an observer configuration's ``log:`` block (docs/logs.md).

    The default is electroloc's own format: columns named ``t``, ``V``,
    ``psi_dot``, the channels, ``d``, ``alpha``, in SI units, comma-separated.

    Attributes
    ----------
    columns : mapping
        electroloc's column name -> the file's.
    units : mapping
        electroloc's column name -> the unit the file uses (``ms``,
        ``deg/s``, ``mA``, ``iso8601`` for a time column of timestamps).
    factors : mapping
        electroloc's column name -> the factor from the file's unit to SI
        (absent: 1; not given for ``iso8601``).
    units_row : bool
        The line after the header gives the units.
    comment : str
        A line starting with this character is skipped ("" for none).
    delimiter : str
        ``,``, ``;`` or a tab.
    missing : tuple of str
        Cell texts read as "no measurement", besides empty and ``nan``.
    source : str or None
        The file that declared the block, for messages ("add ... to the
        log: block of <source>"); None for the default.
    """

    columns: Mapping[str, str] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    factors: Mapping[str, float] = field(default_factory=dict)
    units_row: bool = False
    comment: str = ""
    delimiter: str = ","
    missing: tuple[str, ...] = ()
    source: str | None = None

    def file_column(self, name: str) -> str:
        """The file's name of electroloc's column ``name``."""
        return self.columns.get(name, name)


@dataclass(frozen=True)
class Signal:
    """One input signal as a function of time.

    ``kind`` is ``constant`` (``value``), ``sine``
    (``offset + amplitude * sin(2 pi frequency (t - start) + phase)`` from
    ``t = start`` on, ``offset`` before it), or ``table`` / ``file``
    (piecewise-linear through ``(times, values)``, held constant outside).
    """

    kind: str
    value: float = 0.0
    offset: float = 0.0
    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0
    start: float = 0.0
    times: tuple[float, ...] = ()
    values: tuple[float, ...] = ()

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        if self.kind == "constant":
            return np.full(t.shape, self.value)
        if self.kind == "sine":
            wave = self.amplitude * np.sin(2 * np.pi * self.frequency * (t - self.start) + self.phase)
            return self.offset + np.where(t >= self.start, wave, 0.0)
        return np.interp(t, self.times, self.values)


@dataclass(frozen=True)
class Inputs:
    """The true inputs: speed ``V`` (m/s) and yaw rate ``psi_dot`` (rad/s)."""

    V: Signal
    psi_dot: Signal
    source: str | None = None  # the CSV file, if the inputs came from one

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.V(t), self.psi_dot(t)


@dataclass(frozen=True)
class Odometry:
    """Errors of the measured inputs: white noise ``sigma`` and a constant ``bias``, per input.

    ``V_sigma``, ``V_bias`` in m/s; ``psi_dot_sigma``, ``psi_dot_bias`` in
    rad/s. The noise is drawn independently at every sample.
    """

    V_sigma: float = 0.0
    V_bias: float = 0.0
    psi_dot_sigma: float = 0.0
    psi_dot_bias: float = 0.0

    @property
    def is_exact(self) -> bool:
        return not (self.V_sigma or self.V_bias or self.psi_dot_sigma or self.psi_dot_bias)


@dataclass(frozen=True)
class Detection:
    """Wall detection: the observer starts once ``|I - I_0|`` exceeds the threshold.

    ``mode`` is ``relative`` (threshold on ``|I - I_0| / I_0``) or ``sigma``
    (threshold in units of the detection channel's noise standard deviation);
    ``persistence`` is how many consecutive samples must exceed it.
    """

    threshold: float
    mode: str
    persistence: int = 1


@dataclass(frozen=True)
class Convergence:
    """Tolerances of the convergence criterion: ``tol_d`` (m), ``tol_alpha`` (rad)."""

    tol_d: float = 0.05
    tol_alpha: float = 0.05


@dataclass(frozen=True)
class TruthSpec:
    """What generates the channels of one observed sensor.

    Attributes
    ----------
    sensor : str
        The observed sensor (its channels are the log's columns).
    model : str
        The plugin that computes them (the sensor itself by default).
    params : mapping
        Every parameter of ``model``: the world's physical parameters and
        the model's own (``sensor_parameters``).
    response : Response
        The instrument's gain and offset per channel of ``sensor``.
    """

    sensor: str
    model: str
    params: Mapping[str, float | int]
    response: Response


@dataclass(frozen=True)
class ObserverSpec:
    """One observer: a filter on a sensor model, run from each initial estimate.

    Matrices are tuples of tuples (frozen); use :meth:`matrix` for arrays.
    ``P0`` is in (m, rad) units squared, ``Q`` is the process-noise intensity
    (per second: the filter adds ``Q * dt`` each step) and ``R`` the
    measurement-noise covariance in A^2, one row per sensor channel.

    Attributes
    ----------
    params : mapping
        Every parameter of the observer's model (calibrated where a
        calibration says so).
    response : Response
        The observer's belief about the instrument: gain and offset per
        channel (from a calibration and the ``free_value`` choice).
    free_value : str
        ``model`` (the model's own far-field values, through the response),
        ``truth`` (the truth model's: a perfectly calibrated instrument) or
        ``given`` (``given_free``, per channel, in A).
    input_noise : tuple of float
        ``(sigma_V, sigma_psi_dot)`` the filter assumes on the measured
        inputs (m/s, rad/s).
    calibration : str or None
        The calibration file applied, if any.
    expect_false_detection : bool
        The observer is uncalibrated on purpose: a detection at the
        earliest sample is expected (a note), not a warning.
    """

    name: str
    sensor: str
    filter: str
    initial_estimates: tuple[tuple[float, float], ...]
    P0: tuple[tuple[float, ...], ...]
    Q: tuple[tuple[float, ...], ...]
    R: tuple[tuple[float, ...], ...]
    options: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, float | int] = field(default_factory=dict)
    response: Response | None = None
    free_value: str = "model"
    input_noise: tuple[float, float] = (0.0, 0.0)
    calibration: str | None = None
    given_free: Mapping[str, float] = field(default_factory=dict)
    expect_false_detection: bool = False

    def matrix(self, which: str) -> np.ndarray:
        """``P0``, ``Q`` or ``R`` as a float64 array."""
        return np.array(getattr(self, which), dtype=np.float64)

    def bound_sensor(self, truth_free: np.ndarray | None = None):
        """The observer's sensor model, bound to its parameters and seen through its response.

        Parameters
        ----------
        truth_free : ndarray, optional
            The truth's far-field values (A) per channel, needed when
            ``free_value`` is ``truth``.

        With ``free_value`` ``truth`` or ``given``, the response's offsets
        are set so that the observer's far-field values are those.
        """

        bound = load_sensor(self.sensor).bind(self.params)
        response = self.response or Response.identity(len(bound.channels))
        if self.free_value in ("truth", "given"):
            own = bound.free_values()
            target = list(response.apply(own))
            if self.free_value == "truth":
                if truth_free is None:
                    raise ScenarioError(None, f"observers[{self.name}].free_value",
                                        "'truth' needs the truth's far-field values (a simulated log)")
                target = [float(v) for v in truth_free]
            else:
                for j, c in enumerate(bound.channels):
                    if c in self.given_free:
                        target[j] = float(self.given_free[c])
            offset = tuple(t - g * float(f) for t, g, f in zip(target, response.gain, own))
            response = Response(tuple(response.gain), offset)
        if response.is_identity:
            return bound
        return ResponseBound(bound, response)


@dataclass(frozen=True)
class ObservabilitySettings:
    """Settings of the observability analysis (see docs/scenarios.md)."""

    order: int = 1
    window: float = 1.0  # s
    time_scale: float = 1.0  # s
    d_ref: float = 1.0  # m
    alpha_ref: float = 1.0  # rad
    rank_tol: float = 1e-6  # relative to sigma_max
    search_starts: int = 8
    search_separation: float = 0.2  # in reference units


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (or, with ``kind == "config"``, an observer configuration).

    See docs/scenarios.md for every field. A configuration (for
    ``electroloc estimate``) has no world: ``duration``, ``dt``, ``d0``,
    ``alpha0``, ``inputs`` and ``truth`` are empty there.

    Attributes
    ----------
    raw : mapping
        The file's content as read (after unit conversion it is not
        changed): :func:`electroloc.scenario.override` re-validates a copy
        with changes, so no derived value goes stale.
    input_files : tuple of str
        Every file the scenario reads besides itself (inputs CSV,
        calibrations), for provenance and for ``--force``'s safety check.
    log_format : LogFormat
        A configuration's ``log:`` block: how its logs are written
        (electroloc's own format by default, and always for a scenario).
    """

    path: str
    name: str
    description: str
    duration: float
    dt: float
    seed: int
    params: Mapping[str, float]
    d0: float
    alpha0: float
    pose0: tuple[float, float, float]
    inputs: Inputs | None
    noise: Mapping[str, float]
    detection: Detection
    convergence: Convergence
    observers: tuple[ObserverSpec, ...]
    extra_sensors: tuple[str, ...]
    observability: ObservabilitySettings
    paper_reference: Mapping[str, Mapping[str, float]]
    truth: Mapping[str, TruthSpec] = field(default_factory=dict)
    sensor_parameters: Mapping[str, Mapping[str, float | int]] = field(default_factory=dict)
    odometry: Odometry = field(default_factory=Odometry)
    kind: str = "scenario"
    raw: Any = field(default=None, repr=False, compare=False)
    base: str | None = field(default=None, repr=False, compare=False)
    input_files: tuple[str, ...] = ()
    log_format: LogFormat = field(default_factory=LogFormat)

    @property
    def n_steps(self) -> int:
        """Number of steps; there are ``n_steps + 1`` samples."""
        return int(round(self.duration / self.dt))

    @property
    def times(self) -> np.ndarray:
        """Sample times ``k * dt``, k = 0..n_steps, in s."""
        return np.arange(self.n_steps + 1, dtype=np.float64) * self.dt

    @property
    def sensors(self) -> tuple[str, ...]:
        """Every observed sensor, observers' first, without repeats."""
        names = [o.sensor for o in self.observers] + list(self.extra_sensors)
        return tuple(dict.fromkeys(names))

    def sensor_params(self, model: str) -> dict[str, float | int]:
        """The world's physical parameters with ``model``'s own ones (``sensor_parameters``)."""
        return {**self.params, **dict(self.sensor_parameters.get(model, {}))}

    def error(self, key: str | None, reason: str) -> ScenarioError:
        """A :class:`ScenarioError` about this scenario's file."""
        return ScenarioError(self.path, key, reason)
