"""Sensor models: the common face, symbolic and numeric models, their parameters.

* :class:`SensorModel` -- what the rest of electroloc sees (``measure``,
  ``jacobian``, ``margin``, ``free_value``, ``bind``, ``supports``);
* :class:`SymbolicSensor` -- a model written once as sympy expressions;
* :class:`NumericSensor` -- a numeric forward model, tabulated and cached;
* :class:`ParameterSpec`, :data:`PHYSICAL`, :func:`check_params` -- parameters;
* :class:`Response` -- a per-channel gain and offset (a sensor's calibration).
"""

from .base import RESERVED_COLUMNS, BoundSensor, SensorModel, validate_declaration
from .numeric import TABLE_PARAMETERS, NumericSensor, TableBound
from .parameters import PHYSICAL, PHYSICAL_KEYS, ParameterSpec, check_params
from .response import Response, ResponseBound, SubsetBound
from .symbolic import SymbolicBound, SymbolicSensor, Symbols, guarded, symbols

#: Backwards-compatible names of the 0.1 API.
PARAMETERS = PHYSICAL
PARAMETER_KEYS = PHYSICAL_KEYS

__all__ = [
    "PARAMETERS", "PARAMETER_KEYS", "PHYSICAL", "PHYSICAL_KEYS", "RESERVED_COLUMNS", "TABLE_PARAMETERS",
    "BoundSensor", "NumericSensor", "ParameterSpec", "Response", "ResponseBound", "SensorModel", "Symbols",
    "SubsetBound", "SymbolicBound", "SymbolicSensor", "TableBound", "check_params", "guarded", "symbols",
    "validate_declaration",
]
