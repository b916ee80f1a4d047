"""Plausibility checks of a log: the numbers a robot cannot have, and the unit that explains them.

A log whose time column is in ms read as s, whose yaw rate is in deg/s read
as rad/s or whose current is in mA read as A reads without a parse error
and then estimates nonsense (a wall 300 m away, a ``d_hat`` of 1.8e6 m).
Before any work, :func:`check_log` compares a log's numbers with what a
robot does, each threshold declared once in :data:`PLAUSIBILITY` with its
reason (``docs/logs.md`` shows the table, generated from it), and refuses
in one line naming the file, the line (where one sample is at fault), the
column, the likely unit and the ``log:`` line of the configuration that
fixes it. :func:`electroloc.logs.read_log` makes the checks as it reads;
:func:`electroloc.estimate` and :func:`electroloc.calibrate` make them
again on any log read from a file, however it was read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ElectrolocError, ScenarioError
from .plugins import load_sensor
from .scenario.model import LogFormat
from .scenario.quantities import UNITS

if TYPE_CHECKING:  # pragma: no cover
    from .logdata import Log

__all__ = ["PLAUSIBILITY", "PlausibilityError", "Plausible", "check_log", "check_samples", "check_scale",
           "check_window", "expected_free_value", "mapping_hint", "plausibility_table"]


class PlausibilityError(ScenarioError):
    """A log refused by a plausibility check (:data:`PLAUSIBILITY`): a unit read wrong, so that every row is
    wrong (``electroloc track`` stops on it whatever ``--on-bad-row`` says)."""


@dataclass(frozen=True)
class Plausible:
    """One plausibility threshold of a log, with why it holds (docs/logs.md, "Plausibility checks")."""

    name: str
    value: float
    unit: str
    rule: str
    reason: str


#: Every plausibility threshold a log is checked against before any work, in one place with its reason.
PLAUSIBILITY: dict[str, Plausible] = {p.name: p for p in (
    Plausible("max_step", 1.0, "s", "the median time step is under 1 s",
              "electric-sense observers sample at tens of Hz (the paper's scenarios at 100 Hz, the aquarium bench "
              "at 50 Hz); a time column in ms read as s turns a 20 ms step into 20 s"),
    Plausible("max_travel", 1.0, "sensor length", "the distance covered in a median step (median |V| times the "
              "median step) is at most the sensor's length (`spacing`)",
              "the wall's signal changes over about a sensor's length: a robot that moves farther than that "
              "between two samples cannot be followed by a filter; ms read as s at 0.5 m/s gives 10 m per step"),
    Plausible("max_speed", 10.0, "m/s", "|V| is at most 10 m/s",
              "underwater robots move at up to a few m/s; a speed in cm/s or mm/s read as m/s is 100 or 1000 times "
              "too large"),
    Plausible("max_yaw_rate", 2 * math.pi, "rad/s", "|psi_dot| is at most 2 pi rad/s (one turn a second)",
              "a yaw rate in deg/s read as rad/s is 57 times too large: 15 deg/s, a brisk turn, reads as 15 rad/s"),
    Plausible("max_angle", 2 * math.pi, "rad", "the truth |alpha| is at most 2 pi rad",
              "an angle in deg read as rad exceeds 2 pi as soon as it exceeds 6.3 deg"),
    Plausible("max_current_ratio", 30.0, "", "the detection channel's median |value| is within a factor 30 of "
              "the model's free value",
              "the wall changes the current by far less (about 15 % at a gap of half a sphere radius) and a "
              "calibration's gain by a few %; mA read as A is 1000 times off"),
)}

def plausibility_table() -> str:
    """The Markdown table of :data:`PLAUSIBILITY` that ``docs/logs.md`` holds (checked by ``tests/test_docs.py``)."""
    rows = ["| check | threshold | why |", "|---|---|---|"]
    for p in PLAUSIBILITY.values():
        value = "2 pi" if p.value == 2 * math.pi else f"{p.value:g}"
        cells = [f"`{p.name}`: {p.rule}", f"{value} {p.unit}".strip(), p.reason]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


def mapping_hint(fmt: LogFormat | None, what: str) -> str:
    """Where ``what`` (``units: {t: ms}``) goes: the configuration's log: block, or how to get one."""
    if fmt is not None and fmt.source:
        return f'add "{what}" to the log: block of {fmt.source}'
    return (f'convert it, or read the log with a configuration (read_log(path, config=...)) whose log: block says '
            f'"{what}"')


def expected_free_value(config, sensor: str) -> float | None:
    """The far-field value (A) of ``sensor``'s detection channel that a log's currents are checked against.

    That of the first observer on ``sensor``: its model's through its
    calibration (a symbolic model with ``free_value: model``) or the value
    it is given; without an observer (a calibration's configuration), the
    symbolic model's at the configuration's nominal parameters. None when
    none is known (a tabulated model).
    """

    model = load_sensor(sensor)
    spec = next((o for o in config.observers if o.sensor == sensor), None)
    if spec is not None:
        if spec.free_value == "given" and model.detection in spec.given_free:
            return float(spec.given_free[model.detection])
        if spec.free_value == "model" and model.supports("symbolic"):
            return float(spec.bound_sensor().free_values()[model.channels.index(model.detection)])
        return None
    if model.supports("symbolic"):
        bound = model.bind(model.check_params(config.sensor_params(sensor)))
        return float(bound.free_values()[model.channels.index(model.detection)])
    return None


def check_log(log: Log, config: Any = None, sensor: str | None = None, *, spacing: float | None = None,
              detection: str | None = None, free_value: float | None = None, log_format: LogFormat | None = None,
              line_of: Callable[[int], str] | None = None, where: Callable[[str], str] | None = None) -> None:
    """Refuse a log whose numbers are implausible for the robot (a unit read wrong), before any work.

    Every threshold is in :data:`PLAUSIBILITY`, with its reason. ``estimate``
    and ``calibrate`` (the commands and the functions) call it on every log
    read from a file, so that a log read without its configuration is
    checked all the same.

    Parameters
    ----------
    log : Log
    config : Scenario, optional
        Gives the sensor's length (``spacing``), the free value and the
        ``log:`` block the hints name, where the keywords do not.
    line_of, where : callable, optional
        A row's file line and a column's name in messages (default: ``row
        N`` and ``column NAME``).

    Raises
    ------
    ScenarioError
        One line naming the file, the line (where one sample is at fault),
        the column, the likely unit and the ``log:`` line that fixes it.
    """
    if config is not None:
        spacing = float(config.params["spacing"]) if spacing is None else spacing
        log_format = config.log_format if log_format is None else log_format
        if free_value is None:

            name = sensor or log.sensor
            try:
                free_value = expected_free_value(config, name)
            except ElectrolocError:
                free_value = None
            detection = detection or load_sensor(name).detection
    check_samples(log, log_format, line_of=line_of, where=where)
    check_window(log, spacing=spacing, detection=detection, free_value=free_value, log_format=log_format,
                 where=where)


def _fix(fmt: LogFormat | None, name: str, unit: str) -> str:
    return mapping_hint(fmt, f"units: {{{name}: {unit}}}")


def check_samples(log: Log, log_format: LogFormat | None = None, *, line_of: Callable[[int], str] | None = None,
                  where: Callable[[str], str] | None = None) -> None:
    """The checks of :func:`check_log` that judge each sample alone: the speed, the yaw rate, the truth angle.

    ``electroloc track`` makes them on every row as it arrives (a log of one
    sample). Raises :class:`~electroloc.errors.ScenarioError` naming the
    first implausible sample's line.
    """
    fmt = log_format
    line_of = line_of or (lambda i: f"row {i + 1}")
    where = where or (lambda name: f"column {name}")
    file = log.path
    limits = PLAUSIBILITY
    declared = fmt.units if fmt is not None else {}

    def fix(name: str, unit: str) -> str:
        return _fix(fmt, name, unit)

    checks: list[tuple[str, np.ndarray, Plausible, str, tuple[str, ...]]] = [
        ("V", np.abs(log.V), limits["max_speed"], "m/s", ("cm/s", "mm/s")),
        ("psi_dot", np.abs(log.psi_dot), limits["max_yaw_rate"], "rad/s", ("deg/s",))]
    if log.alpha is not None:
        checks.append(("alpha", np.abs(log.alpha), limits["max_angle"], "rad", ("deg",)))
    for name, values, limit, si, likely in checks:
        flat = values.reshape(values.shape[0], -1).max(axis=1)
        if flat.max() > limit.value:
            i = int(np.argmax(flat > limit.value))
            if name in declared and declared[name] != si:
                hint = f"; check its unit (the log: block says {declared[name]})"
            else:
                if len(likely) > 1:  # the unit that brings the median nearest the 1 m/s a robot typically moves at

                    typical = float(np.median(flat)) or float(flat.max())
                    likely = tuple(sorted(likely, key=lambda u: abs(math.log10(typical * UNITS[si][u]))))
                hint = f": is it in {' or '.join(likely)}? {fix(name, likely[0])}"
            raise PlausibilityError(file, f"{line_of(i)}, {where(name)}",
                                f"{flat[i]:.4g} {si} is implausible (a log's {limit.rule}){hint}")


def check_window(log: Log, *, spacing: float | None = None, detection: str | None = None,
                 free_value: float | None = None, log_format: LogFormat | None = None,
                 where: Callable[[str], str] | None = None) -> None:
    """The checks of :func:`check_log` that judge samples together: the median step, the distance per median step
    against the sensor's length (``spacing``), the detection channel's scale (:func:`check_scale`).

    ``electroloc track`` makes them once, on its first rows
    (:data:`electroloc.logstream.WINDOW_SAMPLES`).
    """
    fmt = log_format
    where = where or (lambda name: f"column {name}")
    file = log.path
    limits = PLAUSIBILITY
    declared = fmt.units if fmt is not None else {}

    def fix(name: str, unit: str) -> str:
        return _fix(fmt, name, unit)

    if log.n_samples >= 2:
        step = float(np.median(np.diff(log.t)))
        speed = float(np.median(np.abs(log.V)))
        suspect_ms = declared.get("t", "s") == "s"
        if step >= limits["max_step"].value:
            raise PlausibilityError(file, where("t"), f"the median time step is {step:.4g} s; a log's is under "
                                f"{limits['max_step'].value:g} s (tens of Hz)"
                                + (f": is t in ms? {fix('t', 'ms')}" if suspect_ms else "; check its unit"))
        if spacing is not None and speed * step > limits["max_travel"].value * spacing:
            raise PlausibilityError(file, where("t"), f"the robot moves {speed * step:.3g} m in a median step "
                                f"({speed:.3g} m/s for {step:.4g} s), more than the sensor's length ({spacing:g} m): "
                                "the times or the speed are in the wrong unit"
                                + (f"; is t in ms? {fix('t', 'ms')}" if suspect_ms and step > 1e-3 else ""))
    if free_value is not None and detection is not None and detection in log.channels:
        check_scale(log, detection, free_value, fmt, where(detection))




def check_scale(log: Log, detection: str, free_value: float, log_format: LogFormat | None = None,
                where: str | None = None) -> None:
    """Refuse a detection channel whose typical value is far from the model's free value (a unit error).

    Parameters
    ----------
    log_format : LogFormat, optional
        The ``log:`` block the log was read with: the unit it declares for
        the channel, and the file the fix names.
    where : str, optional
        The column as messages name it (default ``column <detection>``).

    Raises
    ------
    ScenarioError
        The median is more than :data:`PLAUSIBILITY` ``max_current_ratio``
        times off; the message gives the factor and, where a unit explains
        it (mA read as A), that unit and the ``log:`` line that fixes it.
    """

    if free_value == 0:
        return
    j = log.channels.index(detection)
    values = log.y[..., j]
    values = values[np.isfinite(values)]
    if values.size == 0:
        return
    median = float(np.median(np.abs(values)))
    ratio = median / abs(free_value)
    limit = PLAUSIBILITY["max_current_ratio"].value
    if 1 / limit <= ratio <= limit:
        return
    declared = (log_format.units.get(detection, "A") if log_format is not None else "A")
    factor = UNITS["A"].get(declared, 1.0)
    hint = ""
    for unit, f in UNITS["A"].items():
        if unit != declared and unit != "µA" and 0.3 <= f * ratio / factor <= 3:
            hint = (f": is the column in {unit} instead of {declared}? "
                    + mapping_hint(log_format, f"units: {{{detection}: {unit}}}"))
            break
    raise PlausibilityError(log.path, where or f"column {detection}",
                        f"its typical value ({median:.3g}) is {ratio:.3g} times the model's free value "
                        f"({free_value:.3g} A){hint or '; check the unit (A) and the sensor parameters'}")
