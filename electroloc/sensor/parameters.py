"""Parameters of the sensor models: one declaration each, with unit, default and constraint.

Every sensor model reads the five physical parameters of :data:`PHYSICAL`
(the water, the emitter-sensor and the wall). A plugin may declare
parameters of its own (a solver's resolution, a table's size) as
:class:`ParameterSpec` entries in its ``parameters`` attribute; scenario
files set them per sensor under ``sensor_parameters``. Validation, the
scenario documentation and error messages all read these declarations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ParameterError, shown

__all__ = ["PHYSICAL", "PHYSICAL_KEYS", "ParameterSpec", "check_params"]


def range_text(lo: float | None, hi: float | None, exclusive_minimum: bool = False, exclusive_maximum: bool = False,
               fmt: Callable[[float], str] = lambda v: f"{v:g}", interval: str = "in ") -> str:
    """A range in words: ``in [lo, hi]`` (brackets by exclusivity), ``>= lo``, ``< hi``, or ``""`` when unbounded.

    ``interval`` is what precedes a two-sided range (``""`` in a table column
    that already says "allowed").
    """
    if lo is not None and hi is not None:
        left = "(" if exclusive_minimum else "["
        right = ")" if exclusive_maximum else "]"
        return f"{interval}{left}{fmt(lo)}, {fmt(hi)}{right}"
    if lo is not None:
        return f"{'>' if exclusive_minimum else '>='} {fmt(lo)}"
    if hi is not None:
        return f"{'<' if exclusive_maximum else '<='} {fmt(hi)}"
    return ""


@dataclass(frozen=True)
class ParameterSpec:
    """One named parameter: its unit, default and the range it must lie in.

    Parameters
    ----------
    key : str
        Name used in scenario files and in ``params`` mappings.
    unit : str
        SI unit (``"1"`` for a pure number).
    description : str
        One line for documentation and messages.
    default : float or int or None
        Value when the key is absent; ``None`` means required.
    minimum, maximum : float or None
        Bounds; ``exclusive_minimum``/``exclusive_maximum`` make them strict.
    integer : bool
        The value must be a whole number (a resolution, a count).
    symbol : str
        The paper's symbol, if any.
    """

    key: str
    unit: str
    description: str
    default: float | int | None = None
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    exclusive_maximum: bool = False
    integer: bool = False
    symbol: str = ""

    def constraint(self) -> str:
        """The range in words, e.g. ``> 0`` or ``in [-1, 1]``."""
        return range_text(self.minimum, self.maximum, self.exclusive_minimum, self.exclusive_maximum) or \
            "any finite number"

    def check(self, raw: Any) -> float | int:
        """Validate one value; return it as float (or int when ``integer``).

        Raises
        ------
        ParameterError
            With ``key`` and ``value`` set.
        """
        what = "an integer" if self.integer else "a real number"
        if isinstance(raw, bool) or not isinstance(raw, (int, float, np.floating, np.integer)):
            raise ParameterError(f"'{self.key}' must be {what} ({self.unit}), got {shown(raw)}", self.key, raw)
        if self.integer:
            if isinstance(raw, (float, np.floating)) and not float(raw).is_integer():
                raise ParameterError(f"'{self.key}' must be an integer, got {shown(raw)}", self.key, raw)
            if abs(int(raw)) > 10**9:
                raise ParameterError(f"'{self.key}' is far too large: {shown(raw)}", self.key, raw)
            value: float | int = int(raw)
        else:
            try:
                value = float(raw)
            except OverflowError:
                raise ParameterError(f"'{self.key}' is too large for a float: {shown(raw)}", self.key, raw) from None
            if not math.isfinite(value):
                raise ParameterError(f"'{self.key}' must be finite, got {value}", self.key, raw)
        lo, hi = self.minimum, self.maximum
        bad = (lo is not None and (value < lo or (self.exclusive_minimum and value == lo))) or (
            hi is not None and (value > hi or (self.exclusive_maximum and value == hi))
        )
        if bad:
            raise ParameterError(f"'{self.key}' must be {self.constraint()} ({self.unit}), got {value:g}",
                                 self.key, raw)
        return value


#: The physical parameters every sensor model reads, in argument order.
PHYSICAL: tuple[ParameterSpec, ...] = (
    ParameterSpec("conductivity", "S/m", "conductivity of the water", 0.01, minimum=0.0, exclusive_minimum=True,
                  symbol="gamma"),
    ParameterSpec("tension", "V", "emitter-sensor tension between the two poles", 1.0, minimum=0.0,
                  exclusive_minimum=True, symbol="e"),
    ParameterSpec("radius", "m", "radius of each sphere (pole)", 0.05, minimum=0.0, exclusive_minimum=True,
                  symbol="R"),
    ParameterSpec("spacing", "m", "distance between the two sphere centres (> 2 radius)", 1.0, minimum=0.0,
                  exclusive_minimum=True, symbol="L"),
    ParameterSpec("wall_reflection", "1",
                  "reflection coefficient of the wall, (gamma - gamma_wall)/(gamma + gamma_wall): +1 insulator, "
                  "-1 perfect conductor, 0 no wall; scales every wall term", 1.0, minimum=-1.0, maximum=1.0,
                  symbol="k"),
)
PHYSICAL_KEYS: tuple[str, ...] = tuple(p.key for p in PHYSICAL)


def check_params(params: Mapping[str, Any], extra: Iterable[ParameterSpec] = (), *,
                 defaults: bool = False) -> dict[str, float | int]:
    """Validate a parameter mapping; return every parameter's value, physical ones first.

    Parameters
    ----------
    params : mapping
        ``conductivity`` (S/m), ``tension`` (V), ``radius`` (m), ``spacing``
        (m), optionally ``wall_reflection`` (default +1), and any of the
        model's own parameters ``extra``.
    extra : iterable of ParameterSpec
        The model's own parameters (their defaults apply when absent).
    defaults : bool
        Also fill the physical parameters from their documented defaults
        (the scenario loader does; the Python API requires them, except
        ``wall_reflection``).

    Raises
    ------
    ParameterError
        A key is missing or unknown, or a value is out of its range, or
        ``spacing <= 2 * radius``.
    """
    specs = list(PHYSICAL) + list(extra)
    known = {s.key for s in specs}
    unknown = sorted(str(k) for k in params if k not in known)
    if unknown:
        raise ParameterError(
            f"unknown sensor parameter(s) {', '.join(unknown)}; expected {', '.join(s.key for s in specs)}",
            unknown[0], None,
        )
    values: dict[str, float | int] = {}
    for spec in specs:
        if spec.key in params:
            values[spec.key] = spec.check(params[spec.key])
        elif spec.default is not None and (defaults or spec.key == "wall_reflection" or spec not in PHYSICAL):
            values[spec.key] = spec.default
        else:
            raise ParameterError(f"missing sensor parameter '{spec.key}' ({spec.description}, {spec.unit})",
                                 spec.key, None)
    if values["spacing"] <= 2 * values["radius"]:
        raise ParameterError(
            f"'spacing' must exceed 2*radius = {2 * values['radius']:g} m (the spheres would overlap), "
            f"got {values['spacing']:g}", "spacing", values["spacing"],
        )
    return values
