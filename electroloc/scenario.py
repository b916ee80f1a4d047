"""Scenario files: YAML in, frozen dataclasses out. All validation lives here.

The format is documented key by key, with units and defaults, in
``docs/scenarios.md``. Every problem raises :class:`ScenarioError` naming
the file and the dotted key path, in one line.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .errors import ElectrolocError, ParameterError, ScenarioError
from .sensor import PARAMETERS, check_params

#: Defaults documented in docs/scenarios.md; values from the paper or MODEL-NOTES.
DEFAULT_NOISE = 1e-8  # A, per channel
DEFAULT_THRESHOLD = {"relative": 8e-4, "sigma": 5.0}
DEFAULT_TOL_D = 0.05  # m
DEFAULT_TOL_ALPHA = 0.05  # rad
DEFAULT_P0 = ((1.0, 0.0), (0.0, 1.0))
DEFAULT_Q = ((1e-4, 0.0), (0.0, 1e-4))

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


# ----------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class Signal:
    """One input signal as a function of time.

    ``kind`` is ``constant`` (``value``), ``sine``
    (``offset + amplitude * sin(2 pi frequency (t - start) + phase)`` from
    ``t = start`` on, ``offset`` before it), or ``table``
    / ``file`` (piecewise-linear through ``(times, values)``, held constant
    outside them).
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
    """The known inputs: speed ``V`` (m/s) and yaw rate ``psi_dot`` (rad/s)."""

    V: Signal
    psi_dot: Signal
    source: str | None = None  # the CSV file, if the inputs came from one

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.V(t), self.psi_dot(t)


@dataclass(frozen=True)
class Detection:
    """Wall detection: the observer starts once ``|I - I_0|`` exceeds the threshold.

    ``mode`` is ``relative`` (threshold on ``|I - I_0| / I_0``) or ``sigma``
    (threshold in units of the detection channel's noise standard deviation).
    """

    threshold: float
    mode: str


@dataclass(frozen=True)
class Convergence:
    """Tolerances of the convergence criterion: ``tol_d`` (m), ``tol_alpha`` (rad)."""

    tol_d: float = DEFAULT_TOL_D
    tol_alpha: float = DEFAULT_TOL_ALPHA


@dataclass(frozen=True)
class ObserverSpec:
    """One observer: a filter on a sensor, run from each initial estimate.

    Matrices are tuples of tuples (frozen); use :meth:`matrix` for arrays.
    ``P0`` is in (m, rad) units squared, ``Q`` is the process-noise intensity
    (per second: the filter adds ``Q * dt`` each step) and ``R`` the
    measurement-noise covariance in A^2, one row per sensor channel.
    """

    name: str
    sensor: str
    filter: str
    initial_estimates: tuple[tuple[float, float], ...]
    P0: tuple[tuple[float, ...], ...]
    Q: tuple[tuple[float, ...], ...]
    R: tuple[tuple[float, ...], ...]
    options: Mapping[str, Any] = field(default_factory=dict)

    def matrix(self, which: str) -> np.ndarray:
        """``P0``, ``Q`` or ``R`` as a float64 array."""
        return np.array(getattr(self, which), dtype=np.float64)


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
    """A validated scenario. See docs/scenarios.md for every field."""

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
    inputs: Inputs
    noise: Mapping[str, float]
    detection: Detection
    convergence: Convergence
    observers: tuple[ObserverSpec, ...]
    extra_sensors: tuple[str, ...]
    observability: ObservabilitySettings
    paper_reference: Mapping[str, Mapping[str, float]]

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
        """Every sensor the scenario uses, observers' first, without repeats."""
        names = [o.sensor for o in self.observers] + list(self.extra_sensors)
        return tuple(dict.fromkeys(names))

    def error(self, key: str | None, reason: str) -> ScenarioError:
        """A :class:`ScenarioError` about this scenario's file."""
        return ScenarioError(self.path, key, reason)


# -------------------------------------------------------------------- reading
class _Reader:
    """Typed access to one YAML mapping, remembering the file and key path."""

    def __init__(self, file: str, data: Any, path: str = ""):
        self.file = file
        self.path = path
        if not isinstance(data, Mapping):
            raise ScenarioError(file, path or None, f"expected a mapping, got {_kind(data)}")
        self.data = data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str | None, reason: str) -> ScenarioError:
        return ScenarioError(self.file, self.key(name) if name else (self.path or None), reason)

    def check_keys(self, allowed: list[str] | tuple[str, ...]) -> None:
        for k in self.data:
            if not isinstance(k, str):
                raise self.error(None, f"keys must be strings, got {k!r}")
            if k not in allowed:
                close = difflib.get_close_matches(k, allowed, n=1, cutoff=0.6)
                hint = f"; did you mean '{close[0]}'?" if close else f"; expected one of {', '.join(allowed)}"
                raise ScenarioError(self.file, self.key(k), f"unknown key '{k}'{hint}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ...) -> Any:
        if not self.has(name):
            if default is ...:
                raise self.error(name, "missing required key")
            return default
        if self.data[name] is None:
            # A half-typed value ("conductivity:") must not run on a default.
            hint = "give a value" if default is ... else "give a value, or remove the key to use the default"
            raise self.error(name, f"has no value; {hint}")
        return self.data[name]

    def number(self, name: str, default: Any = ..., *, check: Callable[[float], bool] | None = None, what: str = "") -> float:
        value = self.raw(name, default)
        return _number(self.file, self.key(name), value, check, what)

    def integer(self, name: str, default: Any = ..., *, minimum: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {_kind(value)} {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}, got {value}")
        return value

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_kind(value)} {value!r}")
        if choices and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}, got '{value}'")
        return value

    def sub(self, name: str, default: Any = ...) -> "_Reader":
        return _Reader(self.file, self.raw(name, default), self.key(name))


def _kind(value: Any) -> str:
    if value is None:
        return "nothing"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a mapping"}.get(
        type(value), type(value).__name__
    )


def _number(file: str, key: str, value: Any, check: Callable[[float], bool] | None, what: str) -> float:
    if isinstance(value, str):
        try:  # YAML 1.1 reads "1e-8" (no dot) as a string; accept it as a number.
            value = float(value)
        except ValueError:
            raise ScenarioError(file, key, f"must be a number, got a string {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(file, key, f"must be a number, got {_kind(value)} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(file, key, f"must be finite, got {value}")
    if check is not None and not check(value):
        raise ScenarioError(file, key, f"must be {what}, got {value:g}")
    return value


def _positive(v: float) -> bool:
    return v > 0


def _matrix(file: str, key: str, value: Any, size: int, *, covariance: bool) -> tuple[tuple[float, ...], ...]:
    """A ``size x size`` matrix from a nested list, or its diagonal from a flat list."""
    if not isinstance(value, list):
        raise ScenarioError(file, key, f"must be a {size}x{size} matrix (a list of rows) or a list of its {size} diagonal entries")
    if value and all(not isinstance(v, list) for v in value):
        if len(value) != size:
            raise ScenarioError(file, key, f"diagonal must have {size} entries, got {len(value)}")
        diag = [_number(file, f"{key}[{i}]", v, None, "") for i, v in enumerate(value)]
        mat = np.diag(diag)
    else:
        if len(value) != size or any(not isinstance(r, list) or len(r) != size for r in value):
            shape = f"{len(value)} rows" if all(isinstance(r, list) for r in value) else "mixed rows"
            raise ScenarioError(file, key, f"must be {size}x{size}, got {shape}" + (
                "" if not all(isinstance(r, list) for r in value) else f" of lengths {[len(r) for r in value]}"))
        mat = np.array([[_number(file, f"{key}[{i}][{j}]", v, None, "") for j, v in enumerate(r)] for i, r in enumerate(value)])
    if covariance:
        if not np.allclose(mat, mat.T, rtol=1e-12, atol=0.0):
            raise ScenarioError(file, key, "must be symmetric")
        eig = np.linalg.eigvalsh(mat)
        # Q too must be positive definite (issue #3): a filter with a
        # singular Q can lock onto a wrong state for good; a tiny Q does not.
        if eig.min() <= 0:
            raise ScenarioError(file, key, f"must be positive definite (smallest eigenvalue {eig.min():.3g})")
    return tuple(tuple(float(v) for v in row) for row in mat)


def _signal(file: str, key: str, value: Any) -> Signal:
    if not isinstance(value, Mapping):
        return Signal("constant", value=_number(file, key, value, None, ""))
    r = _Reader(file, value, key)
    kind = r.string("kind", choices=("constant", "sine", "table"))
    if kind == "constant":
        r.check_keys(("kind", "value"))
        return Signal("constant", value=r.number("value"))
    if kind == "sine":
        r.check_keys(("kind", "offset", "amplitude", "frequency", "phase", "start"))
        return Signal(
            "sine",
            offset=r.number("offset", 0.0),
            amplitude=r.number("amplitude"),
            frequency=r.number("frequency", check=lambda v: v >= 0, what=">= 0 (Hz)"),
            phase=r.number("phase", 0.0),
            start=r.number("start", 0.0, check=lambda v: v >= 0, what=">= 0 (s)"),
        )
    r.check_keys(("kind", "t", "value"))
    times = r.raw("t")
    values = r.raw("value")
    for name, seq in (("t", times), ("value", values)):
        if not isinstance(seq, list) or len(seq) < 1:
            raise r.error(name, "must be a non-empty list of numbers")
    if len(times) != len(values):
        raise r.error("value", f"must have as many entries as 't' ({len(times)}), got {len(values)}")
    ts = [_number(file, f"{key}.t[{i}]", v, None, "") for i, v in enumerate(times)]
    vs = [_number(file, f"{key}.value[{i}]", v, None, "") for i, v in enumerate(values)]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise r.error("t", "must be strictly increasing")
    return Signal("table", times=tuple(ts), values=tuple(vs))


def _inputs_from_csv(file: str, key: str, base: Path, name: Any, duration: float) -> Inputs:
    if not isinstance(name, str):
        raise ScenarioError(file, key, f"must be a file name, got {_kind(name)}")
    path = (base / name).resolve()
    if not path.is_file():
        raise ScenarioError(file, key, f"input file '{name}' not found (looked for {path})")
    try:
        import pandas as pd

        table = pd.read_csv(path)
    except Exception as exc:  # pandas raises many kinds
        raise ScenarioError(file, key, f"cannot read '{name}' as CSV: {exc}".splitlines()[0]) from None
    cols = [c.strip() for c in table.columns]
    if cols != ["t", "V", "psi_dot"]:
        raise ScenarioError(file, key, f"'{name}' must have columns t, V, psi_dot; got {', '.join(cols)}")
    try:
        arr = table.to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise ScenarioError(file, key, f"'{name}' holds non-numeric values") from None
    if len(arr) < 2 or not np.isfinite(arr).all():
        raise ScenarioError(file, key, f"'{name}' needs at least two rows of finite numbers")
    t = arr[:, 0]
    if np.any(np.diff(t) <= 0):
        raise ScenarioError(file, key, f"'{name}': column t must be strictly increasing")
    if t[0] > 0 or t[-1] < duration:
        raise ScenarioError(file, key, f"'{name}' covers t = {t[0]:g}..{t[-1]:g} s but the scenario needs 0..{duration:g} s")
    return Inputs(
        Signal("file", times=tuple(t), values=tuple(arr[:, 1])),
        Signal("file", times=tuple(t), values=tuple(arr[:, 2])),
        source=str(path),
    )


class _DuplicateKey(Exception):
    def __init__(self, key: Any, line: int, first: int):
        self.key, self.line, self.first = str(key), line, first


_LOADER = None


def _strict_loader():
    """yaml.SafeLoader that refuses a key given twice in one mapping."""
    global _LOADER
    if _LOADER is None:
        import yaml

        class StrictLoader(yaml.SafeLoader):
            pass

        def mapping(loader, node, deep=False):
            seen: dict = {}
            for key_node, _ in node.value:
                key = loader.construct_object(key_node, deep=deep)
                try:
                    if key in seen:
                        raise _DuplicateKey(key, key_node.start_mark.line + 1, seen[key])
                    seen[key] = key_node.start_mark.line + 1
                except TypeError:  # an unhashable key; the reader reports it
                    pass
            return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

        StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
        _LOADER = StrictLoader
    return _LOADER


TOP_KEYS = (
    "name", "description", "duration", "dt", "seed",
    *(p.key for p in PARAMETERS),
    "state", "pose", "inputs", "noise", "detection", "convergence",
    "observers", "sensors", "observability", "paper_reference",
)
OBSERVER_KEYS = ("name", "sensor", "filter", "initial_estimates", "P0", "Q", "R", "options")
OBSERVABILITY_KEYS = ("order", "window", "time_scale", "d_ref", "alpha_ref", "rank_tol", "search_starts", "search_separation")

#: Documented defaults of the physical parameters (paper, Sec. IV, and MODEL-NOTES).
PARAMETER_DEFAULTS = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0, "wall_reflection": 1.0}


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path
        A YAML file, documented in ``docs/scenarios.md``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line naming the file and the key, for any problem.
    """
    import yaml

    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(file, None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(file, None, f"cannot read: {exc}") from None
    try:
        data = yaml.load(text, Loader=_strict_loader())
    except _DuplicateKey as exc:
        raise ScenarioError(file, exc.key, f"duplicate key at line {exc.line} (first given at line {exc.first}); "
                                           "YAML would silently keep the last one") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ScenarioError(file, None, f"YAML syntax error{where}: {problem}") from None
    if data is None:
        raise ScenarioError(file, None, "the file is empty")
    if not isinstance(data, Mapping):
        raise ScenarioError(file, None, f"must be a YAML mapping of keys to values, got {_kind(data)}")
    return _build(file, Path(path).parent, data)


def _build(file: str, base: Path, data: Mapping) -> Scenario:
    from .plugins import load_sensor

    top = _Reader(file, data)
    top.check_keys(TOP_KEYS)

    name = top.string("name")
    if not _NAME_RE.match(name):
        raise top.error("name", f"must be a plain name (letters, digits, '-', '_', '.'), got '{name}'")
    description = top.string("description", "")
    duration = top.number("duration", check=_positive, what="> 0 (s)")
    dt = top.number("dt", check=_positive, what="> 0 (s)")
    if dt >= duration:
        raise top.error("dt", f"must be smaller than duration ({duration:g} s), got {dt:g}")
    steps = duration / dt
    if abs(steps - round(steps)) > 1e-6 * steps:
        raise top.error("duration", f"must be a whole number of dt steps ({duration:g} / {dt:g} = {steps:.6g})")
    seed = top.integer("seed", 0, minimum=0)

    params = {k: top.number(k, PARAMETER_DEFAULTS[k]) for k in PARAMETER_DEFAULTS}
    try:
        check_params(params)
    except ParameterError as exc:
        bad = next((k for k in PARAMETER_DEFAULTS if f"'{k}'" in str(exc)), None)
        raise top.error(bad, str(exc).replace("sensor parameter ", "")) from None

    state = top.sub("state")
    state.check_keys(("d", "alpha"))
    d0 = state.number("d", check=_positive, what="> 0 (m)")
    alpha0 = state.number("alpha")

    pose = top.sub("pose", {})
    pose.check_keys(("x", "y", "psi"))
    pose0 = (pose.number("x", 0.0), pose.number("y", 0.0), pose.number("psi", 0.0))

    inputs_r = top.sub("inputs", {})
    if inputs_r.has("file"):
        inputs_r.check_keys(("file",))
        inputs = _inputs_from_csv(file, inputs_r.key("file"), base, inputs_r.raw("file"), duration)
    else:
        inputs_r.check_keys(("V", "psi_dot", "file"))
        inputs = Inputs(
            _signal(file, inputs_r.key("V"), inputs_r.raw("V", 1.0)),
            _signal(file, inputs_r.key("psi_dot"), inputs_r.raw("psi_dot", 0.0)),
        )

    detection_r = top.sub("detection", {})
    detection_r.check_keys(("threshold", "mode"))
    mode = detection_r.string("mode", "relative", choices=("relative", "sigma"))
    detection = Detection(detection_r.number("threshold", DEFAULT_THRESHOLD[mode], check=_positive, what="> 0"), mode)

    conv_r = top.sub("convergence", {})
    conv_r.check_keys(("tol_d", "tol_alpha"))
    convergence = Convergence(
        conv_r.number("tol_d", DEFAULT_TOL_D, check=_positive, what="> 0 (m)"),
        conv_r.number("tol_alpha", DEFAULT_TOL_ALPHA, check=_positive, what="> 0 (rad)"),
    )

    obs_r = top.sub("observability", {})
    obs_r.check_keys(OBSERVABILITY_KEYS)
    observability = ObservabilitySettings(
        order=obs_r.integer("order", 1, minimum=1),
        window=obs_r.number("window", 1.0, check=lambda v: v >= dt, what=f">= dt ({dt:g} s)"),
        time_scale=obs_r.number("time_scale", 1.0, check=_positive, what="> 0 (s)"),
        d_ref=obs_r.number("d_ref", 1.0, check=_positive, what="> 0 (m)"),
        alpha_ref=obs_r.number("alpha_ref", 1.0, check=_positive, what="> 0 (rad)"),
        rank_tol=obs_r.number("rank_tol", 1e-6, check=lambda v: 0 < v < 1, what="in (0, 1)"),
        search_starts=obs_r.integer("search_starts", 8, minimum=1),
        search_separation=obs_r.number("search_separation", 0.2, check=_positive, what="> 0"),
    )
    if observability.window > duration:
        raise obs_r.error("window", f"must not exceed duration ({duration:g} s), got {observability.window:g}")

    # Sensors: every one named must be installed; its channels set the noise keys.
    def sensor_at(key: str, value: Any):
        if not isinstance(value, str):
            raise ScenarioError(file, key, f"must be a sensor name, got {_kind(value)}")
        try:
            return load_sensor(value)
        except ElectrolocError as exc:
            raise ScenarioError(file, key, str(exc)) from None

    extra = top.raw("sensors", [])
    if not isinstance(extra, list):
        raise top.error("sensors", "must be a list of sensor names")
    extra_models = [sensor_at(f"sensors[{i}]", v) for i, v in enumerate(extra)]

    observers_raw = top.raw("observers", [])
    if not isinstance(observers_raw, list):
        raise top.error("observers", f"must be a list of observers, got {_kind(observers_raw)}")
    observer_models = []
    for i, entry in enumerate(observers_raw):
        r = _Reader(file, entry, f"observers[{i}]")
        # Check the keys before reading 'sensor', so a misspelt 'sensr' gets
        # a suggestion rather than "missing required key".
        r.check_keys(OBSERVER_KEYS)
        observer_models.append(sensor_at(r.key("sensor"), r.raw("sensor")))
    models = {m.name: m for m in observer_models + extra_models}
    if not models:
        raise top.error(None, "nothing to simulate: declare 'observers' or list 'sensors'")

    channels = list(dict.fromkeys(c for m in models.values() for c in m.channels))
    noise_r = top.sub("noise", {})
    noise_r.check_keys(channels)
    noise = {c: noise_r.number(c, DEFAULT_NOISE, check=lambda v: v >= 0, what=">= 0 (A)") for c in channels}

    margin_ok = lambda model, d, a: float(model.margin(d, a, params)) > 0  # noqa: E731
    for model in models.values():
        if not margin_ok(model, d0, alpha0):
            raise state.error("d", f"initial state (d={d0:g} m, alpha={alpha0:g} rad) puts a sphere of '{model.name}' "
                                   "at or inside the wall; need d - (spacing/2)|cos(alpha)| > radius")

    observers = []
    seen: set[str] = set()
    for i, (entry, model) in enumerate(zip(observers_raw, observer_models)):
        observers.append(_observer(file, i, entry, model, noise, params, margin_ok))
        if observers[-1].name in seen:
            raise ScenarioError(file, f"observers[{i}].name", f"duplicate observer name '{observers[-1].name}'")
        seen.add(observers[-1].name)

    # Detection must be decidable for every observer's sensor.
    for i, model in enumerate(observer_models):
        channel = model.detection
        if detection.mode == "sigma" and noise[channel] <= 0:
            raise detection_r.error("mode", f"'sigma' needs a non-zero noise on the detection channel '{channel}' "
                                            f"of '{model.name}' (observers[{i}])")
        if detection.mode == "relative":
            free = model.free_value(channel, params)
            if free == 0:
                raise detection_r.error("mode", f"'relative' needs a non-zero free value of the detection channel "
                                                f"'{channel}' of '{model.name}' (observers[{i}]); use mode 'sigma'")

    ref_raw = top.raw("paper_reference", {})
    ref_r = _Reader(file, ref_raw, "paper_reference")
    ref_r.check_keys(sorted(seen))
    reference = {}
    for obs_name in ref_r.data:
        sub = ref_r.sub(obs_name)
        sub.check_keys(("convergence_time", "convergence_distance"))
        reference[obs_name] = {k: sub.number(k) for k in ("convergence_time", "convergence_distance") if sub.has(k)}

    return Scenario(
        path=file, name=name, description=description, duration=duration, dt=dt, seed=seed,
        params=params, d0=d0, alpha0=alpha0, pose0=pose0, inputs=inputs, noise=noise,
        detection=detection, convergence=convergence, observers=tuple(observers),
        extra_sensors=tuple(m.name for m in extra_models), observability=observability,
        paper_reference=reference,
    )


def _observer(file, i, entry, model, noise, params, margin_ok) -> ObserverSpec:
    from .plugins import load_observer

    r = _Reader(file, entry, f"observers[{i}]")
    r.check_keys(OBSERVER_KEYS)
    name = r.string("name")
    if not _NAME_RE.match(name):
        raise r.error("name", f"must be a plain name (letters, digits, '-', '_', '.'), got '{name}'")
    filter_name = r.string("filter", "ekf")
    try:
        filter_cls = load_observer(filter_name)
    except ElectrolocError as exc:
        raise r.error("filter", str(exc)) from None
    inits = r.raw("initial_estimates")
    if not isinstance(inits, list) or not inits:
        raise r.error("initial_estimates", "must be a non-empty list of [d, alpha] pairs (m, rad)")
    estimates = []
    for j, pair in enumerate(inits):
        key = r.key(f"initial_estimates[{j}]")
        if not isinstance(pair, list) or len(pair) != 2:
            raise ScenarioError(file, key, "must be a pair [d, alpha] (m, rad)")
        d_hat = _number(file, key + "[0]", pair[0], _positive, "> 0 (m)")
        a_hat = _number(file, key + "[1]", pair[1], None, "")
        if not margin_ok(model, d_hat, a_hat):
            raise ScenarioError(file, key, f"[{d_hat:g}, {a_hat:g}] is outside the domain of '{model.name}': "
                                           "need d - (spacing/2)|cos(alpha)| > radius")
        estimates.append((d_hat, a_hat))
    m = len(model.channels)
    P0 = _matrix(file, r.key("P0"), r.raw("P0", [list(row) for row in DEFAULT_P0]), 2, covariance=True)
    Q = _matrix(file, r.key("Q"), r.raw("Q", [list(row) for row in DEFAULT_Q]), 2, covariance=True)
    default_R = [noise[c] ** 2 for c in model.channels]
    if not r.has("R") and min(default_R) <= 0:
        raise r.error("R", "needed: a channel's noise is 0, so the default R = diag(noise^2) is singular")
    R = _matrix(file, r.key("R"), r.raw("R", default_R), m, covariance=True)
    options = r.raw("options", {})
    if not isinstance(options, Mapping):
        raise r.error("options", "must be a mapping of filter options")
    # A filter plugin may validate its own options: check_options(dict) -> dict,
    # raising ValueError/TypeError whose message starts with the option's name.
    check = getattr(filter_cls, "check_options", None)
    if check is not None:
        try:
            options = check(dict(options))
        except (TypeError, ValueError) as exc:
            raise r.error("options", str(exc)) from None
    return ObserverSpec(name, model.name, filter_name, tuple(estimates), P0, Q, R, dict(options))
