"""The calibration file, re-exported: it lives in :mod:`electroloc.scenario.calibration`.

A scenario's observers apply calibration files while the scenario is read,
so the file format belongs to the world layer, below the fit
(docs/architecture.md); these names stay importable from here.
"""

from ..scenario.calibration import (
    CALIBRATION_PARAMETERS,
    FORMAT_VERSION,
    PHYSICAL_FIT,
    READ_VERSIONS,
    Calibration,
    apply_calibration,
    calibration_text,
    read_calibration,
    write_calibration,
)

__all__ = ["CALIBRATION_PARAMETERS", "FORMAT_VERSION", "PHYSICAL_FIT", "READ_VERSIONS", "Calibration",
           "apply_calibration", "calibration_text", "read_calibration", "write_calibration"]
