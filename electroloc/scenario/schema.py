"""Every scenario key declared once: type, unit, default, range and meaning.

The loader validates each value against its :class:`Key`; the tables of
``docs/scenarios.md`` are generated from the same declarations
(:func:`markdown_table`, checked by the tests), and so is the JSON Schema
``electroloc schema`` prints. A key that is not declared is refused with a
suggestion.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import ScenarioError, shown
from ..sensor.parameters import PHYSICAL, range_text
from .quantities import UNITS, parse_quantity

__all__ = ["BLOCKS", "Key", "REQUIRED", "Reader", "json_schema", "markdown_table"]


class _Required:
    def __repr__(self) -> str:
        return "required"


REQUIRED: Any = _Required()
TWO_PI = 2.0 * math.pi

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


@dataclass(frozen=True)
class Key:
    """One scenario key.

    Parameters
    ----------
    name : str
    kind : str
        ``number``, ``integer``, ``boolean``, ``string``, ``name``, ``choice``,
        ``mapping``, ``list``, ``signal``, ``matrix``, ``file`` or ``any``.
    unit : str
        SI unit of a number (``rad`` makes it an angle).
    default : object
        :data:`REQUIRED` when there is none.
    doc : str
        One sentence for the documentation.
    minimum, maximum : float or None
        Inclusive bounds unless ``exclusive_*``.
    choices : tuple of str
        For ``choice``.
    hint : str
        Added to a range error (e.g. how to write degrees).
    """

    name: str
    kind: str
    unit: str = ""
    default: Any = REQUIRED
    doc: str = ""
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    exclusive_maximum: bool = False
    choices: tuple[str, ...] = ()
    hint: str = ""

    def constraint(self) -> str:
        """The range in words."""
        if self.kind == "choice":
            return "one of " + ", ".join(f"`{c}`" for c in self.choices)
        fmt = lambda v: ("2 pi" if v == TWO_PI else "-2 pi" if v == -TWO_PI else f"{v:g}")  # noqa: E731
        return range_text(self.minimum, self.maximum, self.exclusive_minimum, self.exclusive_maximum, fmt)


def _angle(name: str, default: Any = REQUIRED, doc: str = "", unit: str = "rad") -> Key:
    return Key(name, "number", unit, default, doc, -TWO_PI, TWO_PI,
               hint="angles are in radians; write e.g. '80 deg' for degrees")


def _physical() -> tuple[Key, ...]:
    out = []
    maxima = {"conductivity": 1e4, "tension": 1e4, "radius": 100.0, "spacing": 1e3, "wall_reflection": 1.0}
    for spec in PHYSICAL:
        doc = spec.description + (f"; `{spec.symbol}` in the equations" if spec.symbol else "")
        out.append(Key(spec.key, "number", spec.unit, spec.default, doc, spec.minimum,
                       maxima[spec.key], spec.exclusive_minimum))
    return tuple(out)


#: The keys of each block, by block name. Sub-blocks of lists (observers) and
#: mappings keyed by channel or sensor are declared as their own blocks.
BLOCKS: dict[str, tuple[Key, ...]] = {
    "top": (
        Key("name", "name", doc="names the output folder `DIR/<name>/`: letters, digits, `-`, `_` and `.`, "
                                "starting with a letter or digit, at most 64 characters"),
        Key("description", "string", default="", doc="free text, at most 2,000 characters"),
        Key("duration", "number", "s", doc="length of the run; a whole number of `dt` steps (to 1e-6 relative)",
            minimum=0.0, maximum=1e6, exclusive_minimum=True),
        Key("dt", "number", "s", doc="sample period, smaller than `duration`: samples at `t = k dt`, "
                                     "`k = 0 .. duration/dt`, at most 10^8 samples in all",
            minimum=0.0, maximum=1e3, exclusive_minimum=True),
        Key("seed", "integer", default=0,
            doc="seeds the measurement noise (one stream per sensor) and the odometry noise", minimum=0,
            maximum=2**63 - 1),
        *_physical(),
        Key("state", "mapping", doc="the initial true state, below"),
        Key("pose", "mapping", default={}, doc="the initial pose in the world frame, below"),
        Key("inputs", "mapping", default={}, doc="the true speed and yaw rate over time, below"),
        Key("odometry", "mapping", default={}, doc="noise and bias of the measured speed and yaw rate, below"),
        Key("noise", "mapping", default={}, doc="measurement noise per channel, below"),
        Key("truth", "mapping", default={}, doc="per observed sensor, the model that generates its channels and the "
                                               "instrument's gain and offset, below"),
        Key("sensor_parameters", "mapping", default={}, doc="per sensor model used, values of the model's own "
                                                           "parameters, below"),
        Key("detection", "mapping", default={}, doc="when an observer starts, below"),
        Key("convergence", "mapping", default={}, doc="tolerances of the convergence criterion, below"),
        Key("observers", "list", default=[], doc="observers to run, below"),
        Key("sensors", "list", default=[], doc="further sensors to simulate (installed plugin names), besides the "
                                              "observers'"),
        Key("observability", "mapping", default={}, doc="settings of the observability analysis, below"),
        Key("paper_reference", "mapping", default={}, doc="the paper's Table II figures, below"),
    ),
    "state": (
        Key("d", "number", "m", doc="distance from the dipole's centre to the wall; inside every sensor's domain",
            minimum=0.0, maximum=1e5, exclusive_minimum=True),
        _angle("alpha", doc="angle from the wall normal (towards the wall) to the robot's axis (tail to head); "
                            "not wrapped"),
    ),
    "pose": (
        Key("x", "number", "m", 0.0, "world x of the robot's centre", -1e6, 1e6),
        Key("y", "number", "m", 0.0, "world y of the robot's centre", -1e6, 1e6),
        _angle("psi", 0.0, "heading of the robot's axis, tail to head, counter-clockwise from the world x axis"),
    ),
    "inputs": (
        Key("V", "signal", "m/s", 1.0, "speed along the robot's axis, tail to head: a number or a signal", -100.0,
            100.0),
        Key("psi_dot", "signal", "rad/s", 0.0, "yaw rate, counter-clockwise seen from above: a number or a signal",
            -100.0, 100.0),
        Key("file", "file", default=None,
            doc="alone, instead of `V` and `psi_dot`: a CSV file of columns `t, V, psi_dot` inside "
                "the scenario's folder"),
    ),
    "odometry_input": (
        Key("sigma", "number", "", 0.0, "standard deviation of the white Gaussian noise added to the input at every "
                                        "sample, in the input's unit (m/s for `V`, rad/s for `psi_dot`)", 0.0, 100.0),
        Key("bias", "number", "", 0.0, "constant error added to the input at every sample, in the input's unit",
            -100.0, 100.0),
    ),
    "truth_entry": (
        Key("model", "name", doc="the sensor plugin that computes the channels; it must measure every channel of "
                                 "the sensor"),
        Key("gain", "mapping", default={}, doc="per channel, the instrument's gain (1), in (0, 1000]; 1 if absent"),
        Key("offset", "mapping", default={}, doc="per channel, the instrument's offset (A, or with a unit), in "
                                                 "[-1, 1] A; 0 if absent"),
    ),
    "detection": (
        Key("mode", "choice", default="relative", choices=("relative", "sigma"),
            doc="`relative`: threshold on `abs(I - I_0) / I_0`; "
                "`sigma`: on `abs(I - I_0)` in noise standard deviations"),
        Key("threshold", "number", "1", default=None, doc="`8.0e-4` in `relative` mode, `5.0` in `sigma` mode by "
                                                          "default", minimum=0.0,
            maximum=1e6, exclusive_minimum=True),
        Key("persistence", "integer", default=1, doc="how many consecutive samples must be over the threshold; "
                                                     "detection is at the last of them",
            minimum=1, maximum=10_000),
    ),
    "convergence": (
        Key("tol_d", "number", "m", 0.05, "distance tolerance: `abs(d_hat - d) <= tol_d`", 0.0, 1e3,
            exclusive_minimum=True),
        Key("tol_alpha", "number", "rad", 0.05, "angle tolerance on the wrapped error `abs(alpha_hat - alpha)`", 0.0,
            math.pi, exclusive_minimum=True),
    ),
    "observer": (
        Key("name", "name", doc="a plain name, as for the scenario's `name`; unique within the file"),
        Key("sensor", "name", doc="an installed sensor plugin (`electroloc sensors`), or `name@distribution`"),
        Key("filter", "name", default="ekf", doc="an installed filter (entry points `electroloc.observers`)"),
        Key("initial_estimates", "list", doc="non-empty list of `[d, alpha]` pairs (m, rad), at most 1,000, each "
                                             "inside the sensor's validity domain"),
        Key("P0", "matrix", "m^2, m rad, rad^2", default=None, doc="initial covariance of `(d, alpha)`: 2x2 symmetric "
                                                                   "positive definite; default `[1.0, 1.0]`"),
        Key("Q", "matrix", "m^2/s, m rad/s, rad^2/s", default=None,
            doc="process-noise intensity (the filter adds `Q dt` per step): 2x2 symmetric positive definite; "
                "default `[1.0e-4, 1.0e-4]`"),
        Key("R", "matrix", "A^2", default=None, doc="measurement-noise covariance, n x n for a sensor of n channels, "
                                                    "symmetric positive definite; default `diag(noise^2)`, needed "
                                                    "when a channel's noise is 0"),
        Key("options", "mapping", default={}, doc="filter-specific options, checked by the filter"),
        Key("free_value", "any", default="model", doc="the far-field values detection compares with: `model` (the "
                                                      "observer's model through its calibration), `truth` (the "
                                                      "simulated truth's; scenarios only) or a mapping channel -> A"),
        Key("calibration", "file", default=None, doc="a calibration file from `electroloc calibrate`, inside the "
                                                     "scenario's folder"),
        Key("input_noise", "mapping", default=None,
            doc="`{V, psi_dot}` standard deviations (m/s, rad/s) the filter assumes on the measured inputs; "
                "default the `odometry` sigmas"),
        Key("expect_false_detection", "boolean", default=False,
            doc="`true` for an observer uncalibrated on purpose: its detection at the earliest sample (the free "
                "value is off by more than the threshold) is expected, and reported as a `note:`, not a "
                "`warning:`; a later detection is then a warning"),
    ),
    "observability": (
        Key("order", "integer", default=1, doc="highest Lie-derivative order", minimum=1, maximum=4),
        Key("window", "number", "s", 1.0, "window of the Fisher information and the pair search; >= `dt` and at "
                                          "most `duration` (the default is `duration` when that is shorter)",
            maximum=1e4),
        Key("time_scale", "number", "s", 1.0, "time unit of the Lie rows", 0.0, 1e6, exclusive_minimum=True),
        Key("d_ref", "number", "m", 1.0, "reference distance of the scaling", 0.0, 1e6, exclusive_minimum=True),
        Key("alpha_ref", "number", "rad", 1.0, "reference angle of the scaling", 0.0, TWO_PI, exclusive_minimum=True),
        Key("rank_tol", "number", "1", 1e-6, "singular values below `rank_tol * sigma_max` do not count", 0.0, 1.0,
            exclusive_minimum=True, exclusive_maximum=True),
        Key("search_starts", "integer", default=8, doc="least-squares starts per window", minimum=1, maximum=64),
        Key("search_separation", "number", "1", 0.2, "smallest scaled distance of a pair", 0.0, 100.0,
            exclusive_minimum=True),
    ),
    "paper_reference_entry": (
        Key("convergence_time", "number", "s", None, "the paper's Table II time", 0.0, 1e6),
        Key("convergence_distance", "number", "m", None, "the paper's Table II distance", 0.0, 1e6),
    ),
    # An observer configuration's `log:` block (docs/logs.md): how a lab's own file reads as a log.
    "log": (
        Key("columns", "mapping", default={}, doc="electroloc's column name (`t`, `V`, `psi_dot`, a channel, `d`, "
                                                  "`alpha`) -> the file's column name, e.g. `t: \"Time (ms)\"`; "
                                                  "each file column once"),
        Key("units", "mapping", default={}, doc="electroloc's column name -> the unit the file uses, any unit a "
                                                "scenario key of that dimension takes (`t: ms`, `V: mm/s`, "
                                                "`psi_dot: deg/s`, `I: mA`, `d: cm`, `alpha: deg`), or "
                                                "`t: iso8601` for timestamps; default SI"),
        Key("units_row", "boolean", default=False, doc="the line after the header gives each column's unit; it "
                                                       "is read and must agree with `units`"),
        Key("comment", "string", default="", doc="lines starting with this character are skipped (e.g. `#`); "
                                                 "one character, not a digit, sign, point or the delimiter"),
        Key("delimiter", "choice", default=",", choices=(",", ";", "tab"),
            doc="what separates the cells (`tab`, or `\"\\t\"`, for a tab)"),
        Key("missing", "list", default=[], doc="cell texts that mean \"no measurement\" (e.g. `[NA, \"-\"]`), "
                                               "besides an empty cell and `nan`; a channel may be missing, never "
                                               "`t`, `V`, `psi_dot`, `d` or `alpha`; at most 16 texts"),
    ),
}

#: The keys an observer configuration (``electroloc estimate --config``) accepts at its top level.
CONFIG_TOP = ("name", "description", *(s.key for s in PHYSICAL), "odometry", "noise", "sensor_parameters",
              "detection", "convergence", "observers", "paper_reference", "log")
#: The keys of a scenario's world: a file with several of them is a scenario, not a configuration.
WORLD_KEYS = ("duration", "dt", "seed", "state", "pose", "inputs", "truth", "sensors", "observability")


def block(name: str) -> dict[str, Key]:
    return {k.name: k for k in BLOCKS[name]}


#: The blocks a scenario key path's first step leads into (its second step is a key of that block).
_NESTED = {"state": "state", "pose": "pose", "inputs": "inputs", "detection": "detection",
           "convergence": "convergence", "observability": "observability"}


def unit_of(path: str) -> str:
    """The SI unit of the value at a scenario key path, or ``""`` when it has none or the path is not declared.

    ``spacing`` -> ``m``, ``noise.I`` -> ``A`` (every channel is a current),
    ``detection.threshold`` -> ``1``, ``odometry.V.sigma`` -> ``m/s``,
    ``observers[Ofk2].P0`` -> ``""`` (a matrix of mixed units).
    """
    parts = [p for p in re.split(r"[.\[\]]", path) if p]
    if not parts:
        return ""
    head, rest = parts[0], parts[1:]
    if not rest:
        key = block("top").get(head)
    elif head == "noise" and len(rest) == 1:
        return "A"
    elif head == "odometry" and len(rest) == 2 and rest[1] in ("sigma", "bias"):
        key = block("inputs").get(rest[0])
    elif head in _NESTED and len(rest) == 1:
        key = block(_NESTED[head]).get(rest[0])
    elif head == "observers" and len(rest) == 2:
        key = block("observer").get(rest[1])
    else:
        key = None
    return key.unit if key is not None and key.kind in ("number", "integer", "signal") else ""


def _kind(value: Any) -> str:
    if value is None:
        return "nothing"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a mapping"}.get(type(value), type(value).__name__)


class Reader:
    """Typed access to one YAML mapping, remembering the file and the key path."""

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

    def check_keys(self, allowed: Iterable[str]) -> None:
        allowed = list(allowed)
        for k in self.data:
            if not isinstance(k, str):
                raise self.error(None, f"keys must be strings, got {shown(k)}")
            if k not in allowed:
                close = difflib.get_close_matches(k, allowed, n=1, cutoff=0.6)
                hint = f"; did you mean '{close[0]}'?" if close else f"; expected one of {', '.join(allowed)}"
                raise ScenarioError(self.file, self.key(k[:40]), f"unknown key '{k[:40]}'{hint}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = REQUIRED) -> Any:
        if name not in self.data:
            if default is REQUIRED:
                raise self.error(name, "missing required key")
            return default
        if self.data[name] is None:
            # A half-typed value ("conductivity:") must not run on a default.
            hint = "give a value" if default is REQUIRED else "give a value, or remove the key to use the default"
            raise self.error(name, f"has no value; {hint}")
        return self.data[name]

    # ------------------------------------------------------------- typed values
    def value(self, key: Key, default: Any = ...) -> Any:
        """The validated value of ``key`` (its declared default unless ``default`` is given)."""
        dflt = key.default if default is ... else default
        if key.kind in ("mapping", "list", "any", "signal", "matrix"):
            return self.raw(key.name, dflt)
        if key.name not in self.data and dflt is not REQUIRED:
            return dflt
        raw = self.raw(key.name, dflt)
        if key.kind == "number":
            return number(self.file, self.key(key.name), raw, key)
        if key.kind == "integer":
            return integer(self.file, self.key(key.name), raw, key)
        if key.kind == "boolean":
            if not isinstance(raw, bool):
                raise self.error(key.name, f"must be true or false, got {_kind(raw)} {shown(raw)}")
            return raw
        if key.kind in ("string", "name", "choice", "file"):
            return string(self.file, self.key(key.name), raw, key)
        raise AssertionError(key.kind)  # pragma: no cover

    def sub(self, name: str, default: Any = REQUIRED) -> Reader:
        return Reader(self.file, self.raw(name, default), self.key(name))


def _range_error(key: Key, value: float, unit: str) -> str:
    """The violated side of ``key``'s range, in words (the minimum is the usual one)."""
    lo, hi = key.minimum, key.maximum
    u = f" ({unit})" if unit else ""
    fmt = lambda v: ("2 pi" if v == TWO_PI else "-2 pi" if v == -TWO_PI else f"{v:g}")  # noqa: E731
    if lo is not None and (value < lo or (key.exclusive_minimum and value == lo)):
        text = f"must be {'>' if key.exclusive_minimum else '>='} {fmt(lo)}{u}, got {value:g}"
        if hi is not None and lo == -hi:
            text = f"must be {key.constraint()}{u}, got {value:g}"
    else:
        text = f"must be {'<' if key.exclusive_maximum else '<='} {fmt(hi)}{u}, got {value:g}"
        if lo is not None and hi is not None and lo == -hi:
            text = f"must be {key.constraint()}{u}, got {value:g}"
        elif lo is not None and lo >= 0:
            text += " (the documented maximum)"
    return text + (f"; {key.hint}" if key.hint else "")


def named_document(file: str, data: Any, keys: Iterable[str]) -> tuple[Reader, str, str]:
    """A study or sweep file's top level: its keys checked, its ``name`` (default: the file's stem) and ``description``.

    Raises
    ------
    ScenarioError
        The file is empty, holds an unknown key, or its name or description is not valid.
    """
    from pathlib import Path

    if data is None:
        raise ScenarioError(file, None, "the file is empty")
    top = Reader(file, data)
    top.check_keys(tuple(keys))
    name = string(file, "name", top.raw("name", Path(file).stem), Key("name", "name"))
    description = string(file, "description", top.raw("description", ""), Key("description", "string"))
    return top, name, description


def number(file: str, where: str, raw: Any, key: Key | None = None, unit: str | None = None) -> float:
    """A finite float, from a number or a ``"<number> <unit>"`` string, checked against ``key``'s range."""
    unit = key.unit if unit is None and key is not None else (unit or "")
    if isinstance(raw, str):
        value, reason = parse_quantity(raw, unit if unit in UNITS else "")
        if value is None:
            example = f"; write a number in {unit}" + (f" or a quantity like '1.5 {next(iter(UNITS[unit]))}'"
                                                      if unit in UNITS else "") if unit else ""
            raise ScenarioError(file, where, f"must be a number, got a string {shown(raw)}"
                                             + (f" (it {reason})" if "unit" in reason else "") + example)
        raw = value
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ScenarioError(file, where, f"must be a number, got {_kind(raw)}"
                                         + ("" if isinstance(raw, (list, dict)) or raw is None else f" {shown(raw)}"))
    try:
        value = float(raw)
    except OverflowError:
        raise ScenarioError(file, where, f"is too large: {shown(raw)}") from None
    if not math.isfinite(value):
        raise ScenarioError(file, where, f"must be finite, got {value}")
    if key is not None:
        lo, hi = key.minimum, key.maximum
        bad = (lo is not None and (value < lo or (key.exclusive_minimum and value == lo))) or (
            hi is not None and (value > hi or (key.exclusive_maximum and value == hi)))
        if bad:
            raise ScenarioError(file, where, _range_error(key, value, unit))
    return value


def integer(file: str, where: str, raw: Any, key: Key | None = None) -> int:
    """A whole number within ``key``'s range."""
    if isinstance(raw, float) and raw.is_integer() and abs(raw) < 2**53:
        raw = int(raw)
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise ScenarioError(file, where, f"must be an integer, got {_kind(raw)} {shown(raw)}")
    if key is not None:
        if key.minimum is not None and raw < key.minimum:
            raise ScenarioError(file, where, f"must be >= {key.minimum:g}, got {shown(raw)}")
        if key.maximum is not None and raw > key.maximum:
            raise ScenarioError(file, where, f"must be <= {key.maximum:g} (the documented maximum), got {shown(raw)}")
    return raw


def string(file: str, where: str, raw: Any, key: Key | None = None) -> str:
    """A string; for a ``name`` a plain name, for a ``choice`` one of the choices."""
    if not isinstance(raw, str):
        raise ScenarioError(file, where, f"must be a string, got {_kind(raw)}"
                                         + ("" if isinstance(raw, (list, dict)) else f" {shown(raw)}"))
    if "\x00" in raw:
        raise ScenarioError(file, where, "must not contain a NUL character")
    kind = key.kind if key is not None else "string"
    if kind == "name" and not _NAME.fullmatch(raw):
        if (key is not None and "@" in raw and all(_NAME.fullmatch(p) for p in raw.split("@", 1))
                and key.name in ("sensor", "model")):
            return raw
        raise ScenarioError(file, where, f"must be a plain name (letters, digits, '-', '_', '.'; at most 64 "
                                         f"characters), got {shown(raw)}")
    if kind == "choice" and key is not None and raw not in key.choices:
        raise ScenarioError(file, where, f"must be one of {', '.join(key.choices)}, got {shown(raw)}")
    if kind == "string" and len(raw) > 2000:
        raise ScenarioError(file, where, f"is longer than 2,000 characters ({len(raw)})")
    if kind == "file" and (len(raw) > 1000 or "\n" in raw):
        raise ScenarioError(file, where, "must be a file name of one line")
    return raw


def markdown_table(name: str, skip: Sequence[str] = ()) -> str:
    """The documentation table of block ``name``: key, type, unit, default, allowed values and meaning.

    ``docs/scenarios.md`` holds exactly this text for every block (between
    ``<!-- table: NAME -->`` and ``<!-- /table -->``; ``tests/test_docs.py``
    checks it, and ``python tests/test_docs.py`` rewrites the tables).
    """
    kinds = {"string": "text", "choice": "text", "boolean": "true or false", "name": "name",
             "signal": "number or signal", "file": "file name",
             "any": "text or mapping"}

    def fmt(value: float) -> str:
        if value == TWO_PI:
            return "2 pi"
        if value == -TWO_PI:
            return "-2 pi"
        if value == math.pi:
            return "pi"
        if value == 2**63 - 1:
            return "2^63 - 1"
        if float(value).is_integer() and abs(value) < 1e6:
            return f"{int(value):,}"
        text = f"{value:g}"
        return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m.group(1) == "-" else "") + m.group(2), text)

    def default(key: Key) -> str:
        value = key.default
        if value is REQUIRED:
            return "required"
        if value is None:
            return "see meaning" if "default" in key.doc else "none"
        if isinstance(value, bool):
            return f"`{str(value).lower()}`"
        if not isinstance(value, (int, float)):
            return "`\"\"`" if value == "" else f"`{value}`" if isinstance(value, str) else f"`{value!r}`"
        return f"`{fmt(value)}`"

    def unit(key: Key) -> str:
        if not key.unit:
            return ""
        if key.kind in ("number", "signal") and key.unit in UNITS:
            others = [u for u in UNITS[key.unit] if u != key.unit]
            return f"{key.unit} (or " + ", ".join(f"`{u}`" for u in others) + ")" if others else key.unit
        return key.unit

    def allowed(key: Key) -> str:
        if key.kind == "choice":
            return " or ".join(f"`{c}`" for c in key.choices)
        return range_text(key.minimum, key.maximum, key.exclusive_minimum, key.exclusive_maximum, fmt, interval="")

    rows = ["| key | type | unit | default | allowed | meaning |", "|---|---|---|---|---|---|"]
    for key in BLOCKS[name]:
        if key.name in skip:
            continue
        cells = [f"`{key.name}`", kinds.get(key.kind, key.kind), unit(key), default(key), allowed(key), key.doc]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


def json_schema(kind: str = "scenario") -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) of a scenario file, or with ``kind="config"`` of an observer
    configuration (its ``log:`` block included), from the same declarations."""
    def leaf(key: Key) -> dict[str, Any]:
        if key.kind == "number":
            out: dict[str, Any] = {"anyOf": [{"type": "number"}, {"type": "string"}]} if key.unit in UNITS \
                else {"type": "number"}
            num = out["anyOf"][0] if "anyOf" in out else out
            if key.minimum is not None:
                num["exclusiveMinimum" if key.exclusive_minimum else "minimum"] = key.minimum
            if key.maximum is not None:
                num["exclusiveMaximum" if key.exclusive_maximum else "maximum"] = key.maximum
        elif key.kind == "integer":
            out = {"type": "integer"}
            if key.minimum is not None:
                out["minimum"] = key.minimum
            if key.maximum is not None:
                out["maximum"] = key.maximum
        elif key.kind == "choice":
            out = {"enum": list(key.choices)}
        elif key.kind == "boolean":
            out = {"type": "boolean"}
        elif key.kind in ("string", "name", "file"):
            out = {"type": "string"}
        elif key.kind == "mapping":
            out = {"type": "object"}
        elif key.kind == "list":
            out = {"type": "array"}
        else:
            out = {}
        if key.doc:
            out["description"] = key.doc + (f" ({key.unit})" if key.unit else "")
        if key.default is not REQUIRED and key.default is not None:
            out["default"] = key.default
        return out

    def obj(name: str) -> dict[str, Any]:
        keys = BLOCKS[name]
        return {"type": "object", "additionalProperties": False,
                "properties": {k.name: leaf(k) for k in keys},
                "required": [k.name for k in keys if k.default is REQUIRED]}

    top = obj("top")
    for sub in ("state", "pose", "detection", "convergence", "observability"):
        top["properties"][sub] = {**obj(sub), "description": top["properties"][sub].get("description", "")}
    top["properties"]["observers"] = {"type": "array", "items": obj("observer")}
    top["properties"]["inputs"]["properties"] = {k.name: leaf(k) for k in BLOCKS["inputs"]}
    if kind == "config":
        properties = {k: v for k, v in top["properties"].items() if k in CONFIG_TOP}
        properties["log"] = {**obj("log"), "description": "how a lab's own log file reads (docs/logs.md)"}
        properties["log"]["properties"]["delimiter"]["enum"].append("\t")
        for name in ("columns", "units"):
            properties["log"]["properties"][name]["additionalProperties"] = {"type": "string"}
        properties["log"]["properties"]["missing"]["items"] = {"type": "string"}
        return {"$schema": "https://json-schema.org/draft/2020-12/schema",
                "title": "electroloc observer configuration", **top, "properties": properties,
                "required": [k for k in top["required"] if k in CONFIG_TOP]}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "electroloc scenario", **top}


def check_unique_names(file: str, values: Sequence[str], where: Callable[[int], str], what: str) -> None:
    seen: dict[str, int] = {}
    for i, v in enumerate(values):
        if v in seen:
            raise ScenarioError(file, where(i), f"duplicate {what} '{v}' (also at {where(seen[v])})")
        seen[v] = i
