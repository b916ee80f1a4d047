"""Numbers with units in scenario files: ``80 deg``, ``150 cm``, ``2 mA``.

A quantity is written either as a plain number, in the key's SI unit, or as
a string ``"<number> <unit>"`` with one of the units below for the key's
dimension; it is converted to SI on load. The table is deliberately small:
units a robot engineer writes, nothing that needs a prefix calculus.
"""

from __future__ import annotations

import math
import re

__all__ = ["UNITS", "parse_quantity"]

#: Per SI unit of a key, the units accepted and their factor to it.
UNITS: dict[str, dict[str, float]] = {
    "m": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "km": 1e3},
    "rad": {"rad": 1.0, "deg": math.pi / 180.0, "°": math.pi / 180.0},
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "s": {"s": 1.0, "ms": 1e-3, "min": 60.0},
    "m/s": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
    "A": {"A": 1.0, "mA": 1e-3, "uA": 1e-6, "µA": 1e-6, "nA": 1e-9, "pA": 1e-12},
    "V": {"V": 1.0, "mV": 1e-3},
    "S/m": {"S/m": 1.0, "mS/m": 1e-3, "uS/cm": 1e-4, "µS/cm": 1e-4, "mS/cm": 0.1},
    "Hz": {"Hz": 1.0},
}

_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d][^\s]*)?\s*$")


def parse_quantity(text: str, unit: str) -> tuple[float | None, str]:
    """Parse ``"<number> [<unit>]"`` for a key whose SI unit is ``unit``.

    Returns
    -------
    value : float or None
        The value in ``unit``; ``None`` if ``text`` is not a quantity.
    reason : str
        Why not, when ``value`` is ``None`` (for the error message).
    """
    if len(text) > 60:
        return None, "is not a number"
    m = _QUANTITY.match(text)
    if not m:
        return None, "is not a number" + (f" or a quantity like '1.5 {next(iter(UNITS[unit]))}'"
                                          if unit in UNITS else "")
    number, written = m.group(1), m.group(2)
    value = float(number)
    if written is None:
        return value, ""
    table = UNITS.get(unit, {unit: 1.0} if unit else {})
    if written not in table:
        accepted = ", ".join(table) if table else "none (a plain number)"
        return None, f"has unit '{written[:12]}', but this key takes {accepted}"
    return value * table[written], ""
