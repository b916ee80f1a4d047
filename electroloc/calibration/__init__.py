"""Sensor calibration: fitting gain, offset and effective parameters, and the calibration file.

:func:`calibrate` fits, from a calibration log with known geometry (truth
columns ``d``, ``alpha``), a gain and an offset per channel, optionally the
water's conductivity and the effective ``radius`` and ``spacing``, by
weighted least squares, with standard errors. :func:`write_calibration` and
:func:`read_calibration` give the file format (docs/calibration.md) that
``estimate`` and ``observe`` apply to an observer (``calibration:``).
"""

from .files import FORMAT_VERSION, apply_calibration, read_calibration, write_calibration
from .fit import CALIBRATION_PARAMETERS, Calibration, calibrate

__all__ = [
    "CALIBRATION_PARAMETERS", "FORMAT_VERSION", "Calibration", "apply_calibration", "calibrate",
    "read_calibration", "write_calibration",
]
