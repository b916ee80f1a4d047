"""Building a :class:`~electroloc.scenario.Scenario` from a file's mapping: all validation lives here.

Every problem raises :class:`~electroloc.errors.ScenarioError` naming the
file and the dotted key path, in one line. The format is documented key by
key in ``docs/scenarios.md`` (its tables are generated from
:mod:`electroloc.scenario.schema`).
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..csvio import csv_head, parse_floats
from ..errors import ElectrolocError, ParameterError, ScenarioError, exception_text, shown
from ..files import MAGIC_BYTES, not_regular, read_bounded, refuse_compressed
from ..plugins import load_observer, load_sensor
from ..sensor import PHYSICAL, Response, check_params
from .calibration import apply_calibration
from .model import (
    Convergence,
    Detection,
    Inputs,
    LogFormat,
    ObservabilitySettings,
    ObserverSpec,
    Odometry,
    Scenario,
    Signal,
    TruthSpec,
)
from .quantities import UNITS
from .schema import BLOCKS, CONFIG_TOP, WORLD_KEYS, Key, Reader, _kind, block, number, string
from .yamlio import load_yaml

__all__ = ["DEFAULT_NOISE", "DEFAULT_P0", "DEFAULT_Q", "DEFAULT_THRESHOLD", "MAX_SAMPLES", "config_sensors",
           "from_mapping", "load_config", "load_scenario", "override", "resolve_input_file"]

#: Defaults documented in docs/scenarios.md; values from the paper or docs/model.md (Scenario parameters).
DEFAULT_NOISE = 1e-8  # A, per channel
DEFAULT_THRESHOLD = {"relative": 8e-4, "sigma": 5.0}
DEFAULT_P0 = ((1.0, 0.0), (0.0, 1.0))
DEFAULT_Q = ((1e-4, 0.0), (0.0, 1e-4))

#: The most samples one scenario may ask for (duration / dt + 1).
MAX_SAMPLES = 100_000_000
#: The most observers, initial estimates per observer and extra sensors of one file.
MAX_OBSERVERS = 64
MAX_ESTIMATES = 1000
#: The largest CSV an inputs file may be.
MAX_CSV_BYTES = 200 * 2**20

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (docs/scenarios.md).

    Raises
    ------
    ScenarioError
        One line naming the file and the key, for any problem.
    """
    data = load_yaml(path, "scenario file")
    return from_mapping(data, str(path), Path(path).parent, kind="scenario")


def as_scenario(value: Scenario | str | os.PathLike[str], what: str = "scenario") -> Scenario:
    """``value`` if it is a :class:`Scenario`, else the scenario file it names, loaded and validated.

    The public functions that take a scenario (``simulate``, ``analyse``)
    accept a path too, as the command line does.

    Raises
    ------
    TypeError
        ``value`` is neither a Scenario nor a path.
    ScenarioError
        The file is not a valid scenario.
    """
    if isinstance(value, Scenario):
        return value
    if isinstance(value, (str, os.PathLike)):
        return load_scenario(os.fspath(value))
    raise TypeError(f"{what}: expected a Scenario (electroloc.load_scenario) or the path of a scenario file, "
                    f"got {type(value).__name__}")


def _refuse_scenario(file: str, data: Mapping) -> None:
    """Refuse a scenario (a file with a world: two or more of its keys) where a configuration is expected."""
    found = [k for k in WORLD_KEYS if k in data]
    if len(found) >= 2:
        raise ScenarioError(file, None, f"is a scenario (it has {', '.join(found[:4])}), not an observer "
                                        "configuration: pass a configuration, the scenario's observers part without "
                                        "its world (docs/logs.md), or run `electroloc observe` on the scenario")


def config_sensors(path: str | Path) -> list[str]:
    """The sensors an observer configuration's observers use, in order, without reading the rest.

    ``electroloc calibrate`` takes the one sensor from here when ``--sensor``
    is not given (the observers themselves may name a calibration file that
    the calibration is to make).

    Raises
    ------
    ScenarioError
        The file is not a YAML mapping, is a scenario, or an observer's
        ``sensor`` is not a plain name.
    """
    file = str(path)
    data = load_yaml(path, "configuration file")
    if not isinstance(data, Mapping):
        raise ScenarioError(file, None, "must be a YAML mapping of keys to values")
    _refuse_scenario(file, data)
    observers = data.get("observers") or []
    if not isinstance(observers, list):
        raise ScenarioError(file, "observers", "must be a list of observers")
    names = []
    for i, entry in enumerate(observers[:MAX_OBSERVERS]):
        if isinstance(entry, Mapping) and "sensor" in entry:
            names.append(string(file, f"observers[{i}].sensor", entry["sensor"], Key("sensor", "name")))
    return list(dict.fromkeys(names))


def load_config(path: str | Path, *, sensor: str | None = None) -> Scenario:
    """Read and validate an observer configuration (for ``electroloc estimate`` and ``calibrate``).

    The observers part of a scenario, with the sensor's parameters,
    detection, calibration and noise; no world (state, inputs, duration).

    Parameters
    ----------
    sensor : str, optional
        For a calibration: the sensor to calibrate. Its channels set the
        noise keys, and the observers are not read (their calibration files
        may not exist yet: the calibration is what makes them).
    """
    data = load_yaml(path, "configuration file")
    return from_mapping(data, str(path), Path(path).parent, kind="config", calibrating=sensor)


def override(scenario: Scenario, changes: Mapping[str, Any]) -> Scenario:
    """A copy of ``scenario`` with keys changed, re-validated from its file's content.

    Parameters
    ----------
    changes : mapping
        Key path to new value: ``"noise.I"``, ``"spacing"``,
        ``"detection.threshold"``, ``"observers[Ofk2].P0"`` (an observer by
        name or index), ``"sensor_parameters.two-spheres-exact.max_degree"``.

    Every derived value follows (e.g. a default ``R`` follows a new noise),
    because the scenario is built again from the changed mapping.

    Raises
    ------
    ScenarioError
        A path that does not name a key the schema knows, or a value the
        key's validation refuses.
    """
    if scenario.raw is None:
        raise ScenarioError(scenario.path, None, "was not loaded from a file; nothing to override")
    data = copy.deepcopy(scenario.raw)
    for path, value in changes.items():
        set_path(data, path, value, scenario.path)
    return from_mapping(data, scenario.path, Path(scenario.base or "."), kind=scenario.kind)


_STEP = re.compile(r"([^.\[\]]+)|\[([^\]]+)\]")


def split_path(path: str) -> list[str | int]:
    """``"observers[Ofk2].P0"`` -> ``["observers", "Ofk2", "P0"]``; an all-digit index becomes an int."""
    parts: list[str | int] = []
    for name, index in _STEP.findall(path):
        if index:
            parts.append(int(index) if index.isdigit() else index)
        else:
            parts.append(name)
    if not parts or "".join(str(p) for p in parts) == "":
        raise ValueError(path)
    return parts


def set_path(data: dict, path: str, value: Any, file: str) -> None:
    """Set ``path`` in the nested mapping ``data`` (creating mappings on the way)."""
    try:
        parts = split_path(path)
    except ValueError:
        raise ScenarioError(file, path, "is not a key path (e.g. noise.I or observers[Ofk2].P0)") from None
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(node, list):
            node = _list_item(node, part, file, path)
            continue
        if not isinstance(node, dict):
            raise ScenarioError(file, path, f"'{part}' is not inside a mapping")
        if part not in node or node[part] is None:
            node[part] = [] if isinstance(nxt, int) else {}
        node = node[part]
    last = parts[-1]
    if isinstance(node, list):
        item_index = _list_index(node, last, file, path)
        node[item_index] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ScenarioError(file, path, "does not lead to a mapping")


def _list_index(items: list, part: Any, file: str, path: str) -> int:
    if isinstance(part, int):
        if not 0 <= part < len(items):
            raise ScenarioError(file, path, f"index {part} is out of range ({len(items)} entries)")
        return part
    for j, item in enumerate(items):
        if isinstance(item, dict) and item.get("name") == part:
            return j
    raise ScenarioError(file, path, f"no entry named '{part}'")


def _list_item(items: list, part: Any, file: str, path: str) -> Any:
    return items[_list_index(items, part, file, path)]


# ---------------------------------------------------------------------- building
def from_mapping(data: Any, file: str, base: Path, kind: str = "scenario", calibrating: str | None = None) -> Scenario:
    """Validate a parsed file (``kind`` ``scenario`` or ``config``) and build the dataclasses.

    ``calibrating`` (configurations only) names the sensor being calibrated:
    the observers are then not read.
    """

    if data is None:
        raise ScenarioError(file, None, "the file is empty")
    if not isinstance(data, Mapping):

        raise ScenarioError(file, None, f"must be a YAML mapping of keys to values, got {_kind(data)}")
    raw = copy.deepcopy(dict(data))
    world = kind == "scenario"
    top = Reader(file, data)
    keys = block("top")
    if not world:
        _refuse_scenario(file, data)
    top.check_keys(list(keys) if world else list(CONFIG_TOP))

    name = top.value(keys["name"])
    description = top.value(keys["description"])

    if world:
        duration = top.value(keys["duration"])
        dt = top.value(keys["dt"])
        if dt >= duration:
            raise top.error("dt", f"must be smaller than duration ({duration:g} s), got {dt:g}")
        steps = duration / dt
        if steps + 1 > MAX_SAMPLES:
            raise top.error("dt", f"asks for {steps:.3g} samples ({duration:g} s at {dt:g} s); "
                                  f"at most {MAX_SAMPLES:.0e}: raise dt or shorten duration")
        if abs(steps - round(steps)) > 1e-6 * steps:
            raise top.error("duration", f"must be a whole number of dt steps ({duration:g} / {dt:g} = {steps:.6g})")
        seed = top.value(keys["seed"])
    else:
        duration = dt = 0.0
        seed = 0

    params = {}
    for pspec in PHYSICAL:
        params[pspec.key] = top.value(keys[pspec.key])
    try:
        check_params(params)
    except ParameterError as exc:
        raise top.error(exc.key, exc.reason.replace(f"'{exc.key}' ", "")) from None

    # Sensors: every one named must be installed; their channels set the noise keys.
    def sensor_at(key: str, value: Any):
        if not isinstance(value, str):
            raise ScenarioError(file, key, f"must be a sensor name, got {shown(value)}")
        string(file, key, value, Key("sensor", "name"))
        try:
            return load_sensor(value)
        except ElectrolocError as exc:
            raise ScenarioError(file, key, str(exc)) from None

    observers_raw = [] if calibrating else top.value(keys["observers"])
    if not isinstance(observers_raw, list):
        raise top.error("observers", f"must be a list of observers, got {shown(observers_raw)}")
    if len(observers_raw) > MAX_OBSERVERS:
        raise top.error("observers", f"lists {len(observers_raw)} observers; at most {MAX_OBSERVERS}")
    observer_keys = block("observer")
    observer_models = []
    for i, entry in enumerate(observers_raw):
        r = Reader(file, entry, f"observers[{i}]")
        # Check the keys before reading 'sensor', so a misspelt 'sensr' gets
        # a suggestion rather than "missing required key".
        r.check_keys(observer_keys)
        observer_models.append(sensor_at(r.key("sensor"), r.raw("sensor")))
    extra_models = []
    if world:
        extra = top.value(keys["sensors"])
        if not isinstance(extra, list) or len(extra) > MAX_OBSERVERS:
            raise top.error("sensors", f"must be a list of at most {MAX_OBSERVERS} sensor names")
        extra_models = [sensor_at(f"sensors[{i}]", v) for i, v in enumerate(extra)]
    observed: dict[str, Any] = {}
    for o_raw, m in zip(observers_raw, observer_models):
        observed.setdefault(o_raw["sensor"], m)
    for written, m in zip(top.raw("sensors", []) if world else [], extra_models):
        observed.setdefault(written, m)
    if calibrating:
        observed[calibrating] = sensor_at("--sensor", calibrating)
    if not observed:
        raise top.error(None, "nothing to do: declare 'observers'" + (" or list 'sensors'" if world else ""))

    # Truth: the model behind each observed sensor's channels (scenarios only).
    truth_models: dict[str, Any] = {}
    truth_raw: dict[str, tuple[str, Any]] = {}
    if world:
        truth_r = top.sub("truth", {})
        for sensor_name in truth_r.data:
            where = truth_r.key(str(sensor_name)[:40])
            if sensor_name not in observed:
                raise ScenarioError(file, where, "no observer or 'sensors' entry uses a sensor "
                                                 f"'{str(sensor_name)[:40]}'; "
                                                 f"the scenario observes {', '.join(observed)}")
            entry = truth_r.data[sensor_name]
            if isinstance(entry, Mapping):
                er = Reader(file, entry, where)
                er.check_keys(block("truth_entry"))
                model_name = er.value(block("truth_entry")["model"])
                model_where = er.key("model")
            else:
                model_name, model_where = entry, where
            model = sensor_at(model_where, model_name)
            missing = [c for c in observed[sensor_name].channels if c not in model.channels]
            if missing:
                raise ScenarioError(file, model_where,
                                    f"'{model_name}' has channels {', '.join(model.channels)}, not the "
                                    f"{', '.join(missing)} of '{sensor_name}'; a truth model must measure every "
                                    "channel of the sensor it stands for")
            truth_models[sensor_name] = model
            truth_raw[sensor_name] = (model_where, entry)

    # Own parameters of the models used, per model.
    used_models: dict[str, Any] = dict(observed)
    for sensor_name, model in truth_models.items():
        used_models[_entry_model(truth_raw[sensor_name], sensor_name)] = model
    sp_r = top.sub("sensor_parameters", {})
    sensor_parameters: dict[str, dict[str, float | int]] = {}
    for model_name in sp_r.data:
        where = sp_r.key(str(model_name)[:40])
        if model_name not in used_models:
            raise ScenarioError(file, where, f"the scenario uses no sensor model '{str(model_name)[:40]}'; it uses "
                                             f"{', '.join(sorted(used_models))}")
        model = used_models[model_name]
        own = {s.key: s for s in model.own_parameters()}
        pr = sp_r.sub(model_name)
        pr.check_keys(list(own) or ["(none: this model has no parameters of its own)"])
        values: dict[str, Any] = {}  # the name is reused below for the observability settings
        for key, pspec in own.items():
            if pr.has(key):
                try:
                    values[key] = pspec.check(_quantity_or_raw(file, pr.key(key), pr.raw(key), pspec.unit))
                except ParameterError as exc:
                    raise pr.error(key, exc.reason.replace(f"'{key}' ", "")) from None
        sensor_parameters[model_name] = values

    def model_params(model_name: str, model, where: str, physical: Mapping[str, float]) -> dict:
        try:
            return model.check_params({**physical, **sensor_parameters.get(model_name, {})})
        except ParameterError as exc:
            raise ScenarioError(file, where, str(exc)) from None

    channels = list(dict.fromkeys(c for m in observed.values() for c in m.channels))
    noise_r = top.sub("noise", {})
    noise_r.check_keys(channels)
    noise_key = Key("noise", "number", "A", minimum=0.0, maximum=1.0)
    noise = {c: (number(file, noise_r.key(c), noise_r.raw(c), noise_key) if noise_r.has(c) else DEFAULT_NOISE)
             for c in channels}

    odometry = _odometry(file, top, world)
    log_format = LogFormat() if world else _log_format(file, top, channels)

    # World: state, pose, inputs.
    d0 = alpha0 = 0.0
    pose0 = (0.0, 0.0, 0.0)
    inputs = None
    input_files: list[str] = []
    if world:
        state = top.sub("state")
        state.check_keys(block("state"))
        d0 = state.value(block("state")["d"])
        alpha0 = state.value(block("state")["alpha"])
        pose = top.sub("pose", {})
        pose.check_keys(block("pose"))
        pose0 = tuple(pose.value(block("pose")[k]) for k in ("x", "y", "psi"))
        inputs_r = top.sub("inputs", {})
        if inputs_r.has("file"):
            inputs_r.check_keys(("file",))
            inputs, source = _inputs_from_csv(file, inputs_r.key("file"), base, inputs_r.raw("file"), duration)
            input_files.append(source)
        else:
            inputs_r.check_keys(("V", "psi_dot", "file"))
            inputs = Inputs(
                _signal(file, inputs_r.key("V"), inputs_r.raw("V", 1.0), block("inputs")["V"]),
                _signal(file, inputs_r.key("psi_dot"), inputs_r.raw("psi_dot", 0.0), block("inputs")["psi_dot"]),
            )

    # Truth specs (for every observed sensor) and the initial state's domain.
    truth: dict[str, TruthSpec] = {}
    if world:
        for sensor_name, model in observed.items():
            tmodel = truth_models.get(sensor_name, model)
            tname = _entry_model(truth_raw.get(sensor_name), sensor_name)
            where = truth_raw[sensor_name][0] if sensor_name in truth_raw else "state.d"
            tparams = model_params(tname, tmodel, where, params)
            gain, offset = {}, {}
            if sensor_name in truth_raw and isinstance(truth_raw[sensor_name][1], Mapping):
                er = Reader(file, truth_raw[sensor_name][1], f"truth.{sensor_name}")
                gain = _per_channel(file, er, "gain", model.channels, Key("gain", "number", "1", minimum=0.0,
                                                                          maximum=1e3, exclusive_minimum=True))
                offset = _per_channel(file, er, "offset", model.channels, Key("offset", "number", "A", minimum=-1.0,
                                                                              maximum=1.0))
            truth[sensor_name] = TruthSpec(sensor_name, tname, tparams,
                                           Response.from_mappings(model.channels, gain, offset))
            tbound = tmodel.bind(tparams)
            if not float(tbound.margin_scalar(d0, alpha0)) > 0:
                raise ScenarioError(file, "state.d", f"initial state (d={d0:g} m, alpha={alpha0:g} rad) is outside the "
                                                     f"domain of '{tname}': {tbound.domain_reason()}")

    detection_r = top.sub("detection", {})
    dk = block("detection")
    detection_r.check_keys(dk)
    mode = detection_r.value(dk["mode"])
    threshold = detection_r.value(dk["threshold"]) if detection_r.has("threshold") else DEFAULT_THRESHOLD[mode]
    detection = Detection(threshold, mode, detection_r.value(dk["persistence"]))

    conv_r = top.sub("convergence", {})
    ck = block("convergence")
    conv_r.check_keys(ck)
    convergence = Convergence(conv_r.value(ck["tol_d"]), conv_r.value(ck["tol_alpha"]))

    observability = ObservabilitySettings()
    if world:
        obs_r = top.sub("observability", {})
        ok = block("observability")
        obs_r.check_keys(ok)
        values = {k: obs_r.value(ok[k]) for k in ok}
        if not obs_r.has("window"):
            # The default window, 1 s, must not make a shorter scenario invalid.
            values["window"] = min(values["window"], duration)
        observability = ObservabilitySettings(**values)
        if observability.window < dt:
            raise obs_r.error("window", f"must be >= dt ({dt:g} s), got {observability.window:g}")
        if observability.window > duration:
            raise obs_r.error("window", f"must not exceed duration ({duration:g} s), got {observability.window:g}")

    observers = []
    for i, (entry, model) in enumerate(zip(observers_raw, observer_models)):
        spec = _observer(file, base, i, entry, model, noise, params, sensor_parameters, odometry, world, input_files)
        observers.append(spec)
    seen: dict[str, int] = {}
    for i, spec in enumerate(observers):
        if spec.name in seen:
            raise ScenarioError(file, f"observers[{i}].name", f"duplicate observer name '{spec.name}' "
                                                              f"(also observers[{seen[spec.name]}])")
        seen[spec.name] = i

    # Detection must be decidable for every observer's sensor.
    for i, spec in enumerate(observers):
        model = observer_models[i]
        channel = model.detection
        if detection.mode == "sigma" and noise[channel] <= 0:
            raise detection_r.error("mode", f"'sigma' needs a non-zero noise on the detection channel '{channel}' "
                                            f"of '{model.name}' (observers[{i}])")
        if detection.mode == "relative" and model.supports("symbolic") and spec.free_value == "model":
            if model.free_value(channel, spec.params) == 0:
                raise detection_r.error("mode", f"'relative' needs a non-zero free value of the detection channel "
                                                f"'{channel}' of '{model.name}' (observers[{i}]); use mode 'sigma'")

    ref_r = top.sub("paper_reference", {})
    ref_r.check_keys(sorted(seen) or ["(an observer's name)"])
    reference = {}
    rk = block("paper_reference_entry")
    for obs_name in ref_r.data:
        sub = ref_r.sub(obs_name)
        sub.check_keys(rk)
        reference[obs_name] = {k: sub.value(rk[k]) for k in rk if sub.has(k)}

    return Scenario(
        path=file, name=name, description=description, duration=duration, dt=dt, seed=seed,
        params=params, d0=d0, alpha0=alpha0, pose0=pose0, inputs=inputs, noise=noise,
        detection=detection, convergence=convergence, observers=tuple(observers),
        extra_sensors=tuple(top.raw("sensors", [])) if world else (), observability=observability,
        paper_reference=reference, truth=truth, sensor_parameters=sensor_parameters, odometry=odometry,
        kind=kind, raw=raw, base=str(base), input_files=tuple(dict.fromkeys(input_files)), log_format=log_format,
    )


def _entry_model(entry: tuple[str, Any] | None, default: str) -> str:
    if entry is None:
        return default
    value = entry[1]
    return value["model"] if isinstance(value, Mapping) else value


def _quantity_or_raw(file: str, where: str, raw: Any, unit: str) -> Any:
    if isinstance(raw, str):
        return number(file, where, raw, None, unit)
    return raw


def _per_channel(file: str, r: Reader, name: str, channels, key: Key) -> dict[str, float]:
    sub = r.sub(name, {})
    sub.check_keys(channels)
    return {c: number(file, sub.key(c), sub.raw(c), key) for c in channels if sub.has(c)}


#: The SI unit of each of a log's columns (a channel is a current, A), and the dimensions' names.
LOG_COLUMN_UNITS = {"t": "s", "V": "m/s", "psi_dot": "rad/s", "d": "m", "alpha": "rad"}
DIMENSIONS = {"s": "time", "m/s": "speed", "rad/s": "yaw rate", "m": "length", "rad": "angle", "A": "current",
              "V": "voltage", "S/m": "conductivity", "Hz": "frequency"}
#: The time column's unit for ISO 8601 timestamps.
ISO_TIME = "iso8601"
MAX_MISSING = 16


def log_column_unit(name: str) -> str:
    """The SI unit of the log column ``name`` (a channel: A)."""
    return LOG_COLUMN_UNITS.get(name, "A")


def _log_format(file: str, top: Reader, channels: list[str]) -> LogFormat:
    """The configuration's ``log:`` block, validated against the columns a log of its sensors has."""
    if not top.has("log"):
        return LogFormat(source=file)
    r = top.sub("log")
    keys = block("log")
    r.check_keys(keys)
    names = ["t", "V", "psi_dot", *channels, "d", "alpha"]
    columns: dict[str, str] = {}
    cr = r.sub("columns", {})
    cr.check_keys(names)
    seen: dict[str, str] = {}
    for name in cr.data:
        where = cr.key(name)
        value = string(file, where, cr.raw(name), Key(name, "string"))
        value = value.strip()
        if not value or len(value) > 200 or not value.isprintable() or '"' in value:
            raise ScenarioError(file, where, "must be a column name of the file: printable, without quotes, at "
                                             "most 200 characters")
        if value in seen:
            raise ScenarioError(file, where, f"maps to the file's column '{value[:60]}', as {cr.key(seen[value])} "
                                             "does; a file column is one of electroloc's")
        seen[value] = name
        columns[name] = value
    for name, value in columns.items():
        if value in names and value != name and value not in columns:
            raise ScenarioError(file, cr.key(name), f"maps to '{value}', which is electroloc's name of another "
                                                    f"column; map '{value}' too (to the file's column for it)")
    units: dict[str, str] = {}
    factors: dict[str, float] = {}
    ur = r.sub("units", {})
    ur.check_keys(names)
    for name in ur.data:
        where = ur.key(name)
        written = string(file, where, ur.raw(name), Key(name, "string")).strip()
        si = log_column_unit(name)
        table = UNITS[si]
        if name == "t" and written == ISO_TIME:
            units[name] = written
            continue
        if written not in table:
            accepted = ", ".join(table) + (f", {ISO_TIME}" if name == "t" else "")
            other = next((u for u, t in UNITS.items() if written in t), None)
            if other is not None:
                reason = (f"'{written}' is a unit of {DIMENSIONS.get(other, other)} ({other}); the column {name} "
                          f"holds a {DIMENSIONS[si]} ({si}), in {accepted}")
            else:
                import difflib

                close = difflib.get_close_matches(written, list(table), n=1, cutoff=0.5)
                reason = (f"'{written[:20]}' is not a unit electroloc knows"
                          + (f"; did you mean '{close[0]}'?" if close else "") + f" The column {name} takes "
                          f"{accepted}")
            raise ScenarioError(file, where, reason)
        units[name] = written
        if table[written] != 1.0:
            factors[name] = table[written]
    units_row = r.value(keys["units_row"])
    comment = r.value(keys["comment"])
    raw_delimiter = r.raw("delimiter", ",")
    delimiter = r.value(keys["delimiter"]) if raw_delimiter != "\t" else "tab"
    delimiter = "\t" if delimiter == "tab" else delimiter
    if comment and (len(comment) != 1 or comment in "0123456789+-.eE \t\r\n" or comment == delimiter
                    or not comment.isprintable()):
        raise r.error("comment", f"must be one character that cannot start a number or a cell (e.g. '#'), not the "
                                 f"delimiter, got {shown(comment)}")
    missing_raw = r.value(keys["missing"])
    if isinstance(missing_raw, str):
        missing_raw = [missing_raw]
    if not isinstance(missing_raw, list) or len(missing_raw) > MAX_MISSING:
        raise r.error("missing", f"must be a list of at most {MAX_MISSING} cell texts, e.g. [NA, \"-\"]")
    missing = []
    for i, value in enumerate(missing_raw):
        where = r.key(f"missing[{i}]")
        if not isinstance(value, str):
            raise ScenarioError(file, where, f"must be a text (quote it: \"{shown(value)}\"), got {shown(value)}")
        text = value.strip()
        if len(text) > 20 or delimiter in text or (comment and comment in text):
            raise ScenarioError(file, where, "must be a short cell text (at most 20 characters) without the "
                                             "delimiter or the comment character")
        try:
            float(text)
        except ValueError:
            pass
        else:
            if text.lower() not in ("nan", "-nan", "+nan"):
                raise ScenarioError(file, where, f"{shown(value)} is a number: a number cannot mean missing")
        missing.append(text)
    return LogFormat(columns, units, factors, units_row, comment, delimiter, tuple(missing), file)


def _odometry(file: str, top: Reader, world: bool = True) -> Odometry:
    r = top.sub("odometry", {})
    r.check_keys(("V", "psi_dot"))
    values = {}
    for name, unit in (("V", "m/s"), ("psi_dot", "rad/s")):
        sub = r.sub(name, {})
        keys = block("odometry_input")
        sub.check_keys(keys if world else ("sigma",))
        for k in ("sigma", "bias"):
            key = Key(k, "number", unit, 0.0, minimum=keys[k].minimum, maximum=keys[k].maximum)
            values[f"{name}_{k}"] = sub.value(key)
    return Odometry(**values)


def _signal(file: str, key: str, value: Any, decl: Key) -> Signal:
    unit = decl.unit
    bounded = Key(decl.name, "number", unit, minimum=decl.minimum, maximum=decl.maximum)
    if not isinstance(value, Mapping):
        return Signal("constant", value=number(file, key, value, bounded))
    r = Reader(file, value, key)
    kind = string(file, r.key("kind"), r.raw("kind"), Key("kind", "choice", choices=("constant", "sine", "table")))
    if kind == "constant":
        r.check_keys(("kind", "value"))
        return Signal("constant", value=number(file, r.key("value"), r.raw("value"), bounded))
    if kind == "sine":
        r.check_keys(("kind", "offset", "amplitude", "frequency", "phase", "start"))
        return Signal(
            "sine",
            offset=number(file, r.key("offset"), r.raw("offset", 0.0), bounded),
            amplitude=number(file, r.key("amplitude"), r.raw("amplitude"), bounded),
            frequency=number(file, r.key("frequency"), r.raw("frequency"),
                             Key("frequency", "number", "Hz", minimum=0.0, maximum=1e4)),
            phase=number(file, r.key("phase"), r.raw("phase", 0.0), Key("phase", "number", "rad", minimum=-1e3,
                                                                         maximum=1e3)),
            start=number(file, r.key("start"), r.raw("start", 0.0), Key("start", "number", "s", minimum=0.0,
                                                                         maximum=1e6)),
        )
    r.check_keys(("kind", "t", "value"))
    times = r.raw("t")
    values = r.raw("value")
    for name, seq in (("t", times), ("value", values)):
        if not isinstance(seq, list) or not 1 <= len(seq) <= 100_000:
            raise r.error(name, "must be a non-empty list of at most 100,000 numbers")
    if len(times) != len(values):
        raise r.error("value", f"must have as many entries as 't' ({len(times)}), got {len(values)}")
    t_key = Key("t", "number", "s", minimum=-1e6, maximum=1e6)
    ts = [number(file, f"{key}.t[{i}]", v, t_key) for i, v in enumerate(times)]
    vs = [number(file, f"{key}.value[{i}]", v, bounded) for i, v in enumerate(values)]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise r.error("t", "must be strictly increasing")
    return Signal("table", times=tuple(ts), values=tuple(vs))


def resolve_input_file(file: str, key: str, base: Path, name: Any, what: str = "input file") -> Path:
    """The path of a file a scenario names, refused unless it lies inside the scenario's folder.

    Relative to the scenario's folder, and inside it (subfolders allowed):
    an absolute path, ``..`` leaving the folder, or a symbolic link
    pointing out of it is refused, so a scenario cannot make electroloc
    read (and report on) files elsewhere.
    """
    if not isinstance(name, str) or not name or len(name) > 1000 or "\x00" in name or "\n" in name:
        raise ScenarioError(file, key, f"must be the name of a file in the scenario's folder, got {shown(name)}")
    if os.path.isabs(name):
        raise ScenarioError(file, key, f"'{name[:60]}' is an absolute path; name a file in the scenario's folder "
                                       "(relative to it)")
    root = Path(base).resolve()
    try:
        path = (root / name).resolve()
    except (OSError, RuntimeError, ValueError):
        raise ScenarioError(file, key, f"cannot resolve '{name[:60]}'") from None
    if root != path and root not in path.parents:
        raise ScenarioError(file, key, f"'{name[:60]}' lies outside the scenario's folder {root}; copy it there")
    if not path.is_file():

        kind = not_regular(path)
        if kind is not None:
            raise ScenarioError(file, key, f"{what} '{name[:60]}' is {kind}, not a regular file")
        raise ScenarioError(file, key, f"{what} '{name[:60]}' not found in {root}")
    return path


def _inputs_from_csv(file: str, key: str, base: Path, name: Any, duration: float) -> tuple[Inputs, str]:
    path = resolve_input_file(file, key, base, name)
    shown_name = name[:60]

    def refused(_file: str, at: str | None, reason: str) -> ScenarioError:
        return ScenarioError(file, key, f"'{shown_name}': {at + ': ' if at else ''}{reason}")

    data = read_bounded(path, MAX_CSV_BYTES, "inputs file", error=refused)
    refuse_compressed(str(path), data[:MAGIC_BYTES], "table", error=refused)
    try:
        _, start, _ = csv_head(data, str(path), "table")
    except ScenarioError as exc:
        raise refused(str(path), exc.key, exc.reason) from None
    try:
        import io

        import pandas as pd

        buffer = io.BytesIO(data)
        buffer.seek(start)
        table = pd.read_csv(buffer, dtype=str, keep_default_na=False, compression=None, encoding="utf-8")
    except MemoryError:
        raise
    except Exception:  # noqa: BLE001 - pandas raises many kinds; never echo the content
        raise ScenarioError(file, key, f"cannot read '{shown_name}' as a CSV table") from None
    cols = [str(c).strip() for c in table.columns]
    if cols != ["t", "V", "psi_dot"]:
        safe = all(re.fullmatch(r"[A-Za-z_][A-Za-z0-9_ ]{0,20}", c) for c in cols) and len(cols) <= 10
        got = ", ".join(cols) if safe else f"{len(cols)} other column(s)"
        raise ScenarioError(file, key, f"'{shown_name}' must have columns t, V, psi_dot; got {got}")
    text = table.apply(lambda col: col.str.strip())
    empty = ((text == "") | (text.apply(lambda col: col.str.lower()) == "nan")).to_numpy()
    arr = np.column_stack([parse_floats(text[c].where(text[c] != "", "nan").to_numpy(dtype=object))
                           for c in table.columns])
    if (np.isnan(arr) & ~empty).any():
        raise ScenarioError(file, key, f"'{shown_name}' holds non-numeric values")
    if len(arr) < 2 or not np.isfinite(arr).all():
        raise ScenarioError(file, key, f"'{shown_name}' needs at least two rows of finite numbers")
    t = arr[:, 0]
    if np.any(np.diff(t) <= 0):
        row = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 2
        raise ScenarioError(file, key, f"'{shown_name}': column t must be strictly increasing (row {row})")
    if t[0] > 0 or t[-1] < duration:
        raise ScenarioError(file, key, f"'{shown_name}' covers t = {t[0]:g}..{t[-1]:g} s but the scenario needs "
                                       f"0..{duration:g} s")
    if np.abs(arr[:, 1:]).max() > 100:
        raise ScenarioError(file, key, f"'{shown_name}': V and psi_dot must stay within +-100 (m/s, rad/s)")
    return Inputs(Signal("file", times=tuple(t), values=tuple(arr[:, 1])),
                  Signal("file", times=tuple(t), values=tuple(arr[:, 2])), source=str(path)), str(path)


def _matrix(file: str, key: str, value: Any, size: int, *, covariance: bool) -> tuple[tuple[float, ...], ...]:
    """A ``size x size`` matrix from a nested list, or its diagonal from a flat list."""
    if not isinstance(value, list) or len(value) > 64:
        raise ScenarioError(file, key, f"must be a {size}x{size} matrix (a list of rows) or a list of its {size} "
                                       "diagonal entries")
    entry = Key("entry", "number", minimum=-1e30, maximum=1e30)
    if value and all(not isinstance(v, list) for v in value):
        if len(value) != size:
            raise ScenarioError(file, key, f"diagonal must have {size} entries, got {len(value)}")
        mat = np.diag([number(file, f"{key}[{i}]", v, entry) for i, v in enumerate(value)])
    else:
        if len(value) != size or any(not isinstance(r, list) or len(r) != size for r in value):
            raise ScenarioError(file, key, f"must be {size}x{size}, or a list of its {size} diagonal entries")
        mat = np.array([[number(file, f"{key}[{i}][{j}]", v, entry) for j, v in enumerate(r)]
                        for i, r in enumerate(value)])
    if covariance:
        if not np.allclose(mat, mat.T, rtol=1e-12, atol=0.0):
            raise ScenarioError(file, key, "must be symmetric")
        with np.errstate(all="ignore"):
            eig = np.linalg.eigvalsh(mat)
        # Q too must be positive definite: a filter with a singular Q can
        # lock onto a wrong state for good; a tiny Q does not.
        if not np.isfinite(eig).all() or np.min(eig) <= 0:
            raise ScenarioError(file, key, f"must be positive definite (smallest eigenvalue {np.min(eig):.3g})")
        if np.max(eig) > 1e30 * np.min(eig):
            raise ScenarioError(file, key, "is too badly conditioned (eigenvalue ratio above 1e30)")
    return tuple(tuple(float(v) for v in row) for row in mat)


def _observer(file, base, i, entry, model, noise, params, sensor_parameters, odometry, world,
              input_files) -> ObserverSpec:

    r = Reader(file, entry, f"observers[{i}]")
    keys = block("observer")
    r.check_keys(keys)
    name = r.value(keys["name"])
    filter_name = r.value(keys["filter"])
    try:
        filter_cls = load_observer(filter_name)
    except ElectrolocError as exc:
        raise r.error("filter", str(exc)) from None
    sensor_name = r.raw("sensor")
    own = dict(sensor_parameters.get(sensor_name, {}))
    physical = dict(params)
    response = Response.identity(len(model.channels))
    calibration = None
    calibration_variance = (0.0,) * len(model.channels)
    if r.has("calibration"):
        path = resolve_input_file(file, r.key("calibration"), base, r.raw("calibration"), "calibration file")
        physical, response, calibration_variance = apply_calibration(path, sensor_name, model, physical, own,
                                                                     r.key("calibration"), file)
        calibration = str(path)
        input_files.append(str(path))
    try:
        values = model.check_params({**physical, **own})
    except ParameterError as exc:
        raise r.error("sensor", str(exc)) from None

    free = r.value(keys["free_value"])
    if isinstance(free, Mapping):
        fr = r.sub("free_value")
        fr.check_keys(model.channels)
        free_value: Any = {c: number(file, fr.key(c), fr.raw(c), Key(c, "number", "A", minimum=-1.0, maximum=1.0))
                           for c in model.channels if fr.has(c)}
    elif free in ("model", "truth"):
        free_value = free
        if free == "truth" and not world:
            raise r.error("free_value", "'truth' needs a simulated truth; in a configuration give the far-field "
                                        "values (a mapping channel -> A) or a calibration")
    else:
        raise r.error("free_value", f"must be 'model', 'truth' or a mapping of channel to A, got {shown(free)}")

    inits = r.raw("initial_estimates")
    if not isinstance(inits, list) or not inits:
        raise r.error("initial_estimates", "must be a non-empty list of [d, alpha] pairs (m, rad)")
    if len(inits) > MAX_ESTIMATES:
        raise r.error("initial_estimates", f"lists {len(inits)} estimates; at most {MAX_ESTIMATES}")
    d_key = Key("d", "number", "m", minimum=0.0, maximum=1e5, exclusive_minimum=True)
    a_key = BLOCKS["state"][1]
    bound = model.bind(values)
    estimates = []
    for j, pair in enumerate(inits):
        key = r.key(f"initial_estimates[{j}]")
        if not isinstance(pair, list) or len(pair) != 2:
            raise ScenarioError(file, key, "must be a pair [d, alpha] (m, rad)")
        d_hat = number(file, key + "[0]", pair[0], d_key)
        a_hat = number(file, key + "[1]", pair[1], a_key)
        if not float(bound.margin_scalar(d_hat, a_hat)) > 0:
            raise ScenarioError(file, key, f"[{d_hat:g}, {a_hat:g}] is outside the domain of '{model.name}': "
                                           f"{bound.domain_reason()}")
        estimates.append((d_hat, a_hat))
    m = len(model.channels)
    P0 = _matrix(file, r.key("P0"), r.raw("P0", [list(row) for row in DEFAULT_P0]), 2, covariance=True)
    Q = _matrix(file, r.key("Q"), r.raw("Q", [list(row) for row in DEFAULT_Q]), 2, covariance=True)
    # The filter reads raw measurements, so R is the instrument's noise, whatever the response; a
    # calibration adds the variance of the calibrated free value it gives (its own offsets only: a
    # free_value mapping or 'truth' replaces them), an error the filter cannot average away.
    own_offsets = not isinstance(free_value, Mapping) and free_value == "model"
    default_R = [noise[c] ** 2 + (calibration_variance[j] if own_offsets else 0.0)
                 for j, c in enumerate(model.channels)]
    if not r.has("R") and min(default_R) <= 0:
        raise r.error("R", "needed: a channel's noise is 0, so the default R = diag(noise^2) is singular")
    R = _matrix(file, r.key("R"), r.raw("R", default_R), m, covariance=True)
    options = r.value(keys["options"])
    if not isinstance(options, Mapping) or len(options) > 32:
        raise r.error("options", "must be a mapping of filter options")
    # A filter plugin may validate its own options: check_options(dict) -> dict,
    # raising ValueError/TypeError whose message starts with the option's name.
    check = getattr(filter_cls, "check_options", None)
    if check is not None:
        try:
            options = check(dict(options))
        except (TypeError, ValueError, OverflowError) as exc:
            raise r.error("options", exception_text(exc, 300).partition(": ")[2] or type(exc).__name__) from None
        except (KeyboardInterrupt, ElectrolocError):
            raise
        except BaseException as exc:  # noqa: BLE001 - the plugin's own failure: one line naming it
            raise r.error("filter", f"filter plugin '{filter_name}' failed in check_options(): "
                                    f"{exception_text(exc, 300)}") from None
    noise_in = r.raw("input_noise", None) if r.has("input_noise") else None
    if noise_in is None:
        input_noise = (odometry.V_sigma, odometry.psi_dot_sigma)
    else:
        nr = r.sub("input_noise")
        nr.check_keys(("V", "psi_dot"))
        input_noise = (
            number(file, nr.key("V"), nr.raw("V", 0.0), Key("V", "number", "m/s", minimum=0.0, maximum=100.0)),
            number(file, nr.key("psi_dot"), nr.raw("psi_dot", 0.0),
                   Key("psi_dot", "number", "rad/s", minimum=0.0, maximum=100.0)),
        )
    given = free_value if isinstance(free_value, Mapping) else {}
    expected = r.value(keys["expect_false_detection"])
    return ObserverSpec(name, sensor_name, filter_name, tuple(estimates), P0, Q, R, dict(options), values, response,
                        "given" if given else free_value, input_noise, calibration, given, expected)
