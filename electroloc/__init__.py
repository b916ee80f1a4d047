"""electroloc: electric-sense perception for underwater robots.

The public API, kept small and stable (see the README):

* :func:`load_sensor` -- a sensor model by plugin name, with ``channels``,
  ``measure(d, alpha, params)`` and ``jacobian(d, alpha, params)``;
* :func:`sensor_names` -- the installed sensor plugins;
* :class:`SymbolicSensor`, :class:`NumericSensor` -- the base classes a
  sensor plugin subclasses (sympy expressions, or a numeric forward model),
  both presenting the :class:`SensorModel` face;
* :func:`load_scenario` -- a scenario YAML file as a frozen dataclass;
* :func:`load_config` -- an observer configuration (a scenario without its world);
* :func:`override` -- a scenario with keys changed, validated again;
* :func:`simulate` -- the true trajectory, measured inputs and every sensor's channels;
* :func:`observe` -- simulate, then run the observers on each sensor's log;
* :func:`read_log`, :class:`Log` -- a recorded (or simulated) log;
* :func:`estimate` -- the observers on a log;
* :class:`OnlineEstimator`, :class:`OnlineEstimate` -- one observer run online, sample by sample (a robot's
  control loop), equal to :func:`estimate` on the same log;
* :func:`calibrate` -- a sensor's gain, offset and parameters from a log with truth;
* :func:`analyse` -- the observability analysis of a scenario;
* :func:`monte_carlo` -- N noise realisations per observer and initial estimate;
* :func:`error_map` -- a model's error against a reference model;
* :class:`ElectrolocError` and its subclasses.

Every result converts to a pandas DataFrame with ``to_frame()``.

Importing the package loads only the errors: every other public name, and
every submodule, is imported on first use (PEP 562 ``__getattr__``), so
``electroloc --help`` does not pay for numpy, and heavy modules (pandas,
sympy, matplotlib, scipy) are imported only when used.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from typing import TYPE_CHECKING, Any

from ._version import __version__
from .errors import (
    CacheError,
    CacheTrustError,
    DomainError,
    ElectrolocError,
    OutputError,
    ParameterError,
    PluginError,
    ResourceError,
    SampleError,
    ScenarioError,
)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from .calibration import calibrate
    from .estimate import estimate
    from .logs import Log, read_log
    from .montecarlo import monte_carlo
    from .observability import analyse
    from .observe import observe
    from .online import OnlineEstimate, OnlineEstimator
    from .plugins import load_sensor, sensor_names
    from .scenario import load_config, load_scenario, override
    from .sensor import PARAMETERS, PHYSICAL, NumericSensor, ParameterSpec, SensorModel, SymbolicSensor
    from .simulate import simulate
    from .validate import error_map

#: Public name -> the module that defines it, imported when the name is first read.
_LAZY = {
    "load_sensor": "plugins",
    "sensor_names": "plugins",
    "load_scenario": "scenario",
    "PARAMETERS": "sensor",
    "PHYSICAL": "sensor",
    "NumericSensor": "sensor",
    "ParameterSpec": "sensor",
    "SensorModel": "sensor",
    "SymbolicSensor": "sensor",
    "simulate": "simulate",
    "observe": "observe",
    "estimate": "estimate",
    "OnlineEstimator": "online",
    "OnlineEstimate": "online",
    "calibrate": "calibration",
    "analyse": "observability",
    "monte_carlo": "montecarlo",
    "load_config": "scenario",
    "override": "scenario",
    "read_log": "logs",
    "Log": "logs",
    "error_map": "validate",
}

#: Public functions that share their name with the module defining them.
_SHADOWED = ("simulate", "observe", "estimate")

__all__ = [
    "PARAMETERS",
    "PHYSICAL",
    "CacheError",
    "CacheTrustError",
    "DomainError",
    "ElectrolocError",
    "OutputError",
    "ParameterError",
    "PluginError",
    "ResourceError",
    "SampleError",
    "ScenarioError",
    "NumericSensor",
    "ParameterSpec",
    "SensorModel",
    "SymbolicSensor",
    "__version__",
    "load_scenario",
    "load_sensor",
    "sensor_names",
    "simulate",
    "observe",
    "estimate",
    "OnlineEstimator",
    "OnlineEstimate",
    "calibrate",
    "analyse",
    "monte_carlo",
    "load_config",
    "override",
    "read_log",
    "Log",
    "error_map",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        setattr(sys.modules[__name__], name, value)
        return value
    if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        # ``electroloc.motion`` after a bare ``import electroloc``, as when the
        # package imported its submodules eagerly.
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """The package's module type: ``electroloc.simulate`` (``observe``, ``estimate``) stays the function.

    The function shares its name with its module, and importing the module
    ``electroloc.simulate`` (whoever does it first) binds the module to the
    package's attribute of that name. The public name is the function, so
    that binding is turned into the module's function.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
