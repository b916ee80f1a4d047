"""Scenario files: YAML in, frozen dataclasses out. All validation lives here.

* :func:`load_scenario` -- a scenario (world and observers) for ``simulate``,
  ``observe`` and ``observability``;
* :func:`load_config` -- an observer configuration for ``estimate`` and
  ``calibrate`` (a scenario without its world);
* :func:`override` -- a changed copy, validated again from the file's
  content, so no derived value goes stale;
* the dataclasses of :mod:`electroloc.scenario.model`.

The format is documented key by key, with units and defaults, in
``docs/scenarios.md``; the tables there are generated from
:mod:`electroloc.scenario.schema`. Every problem raises
:class:`~electroloc.errors.ScenarioError` naming the file and the dotted key
path, in one line.
"""

from .build import (
    DEFAULT_NOISE,
    DEFAULT_P0,
    DEFAULT_Q,
    DEFAULT_THRESHOLD,
    MAX_SAMPLES,
    as_scenario,
    config_sensors,
    from_mapping,
    load_config,
    load_scenario,
    override,
    resolve_input_file,
    set_path,
    split_path,
)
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
from .schema import BLOCKS, Key, json_schema, markdown_table
from .yamlio import load_yaml, parse_yaml

#: Documented defaults of the physical parameters (paper, Sec. IV, and docs/model.md).
PARAMETER_DEFAULTS = {k.name: k.default for k in BLOCKS["top"] if k.name in
                      ("conductivity", "tension", "radius", "spacing", "wall_reflection")}

__all__ = [
    "BLOCKS", "DEFAULT_NOISE", "DEFAULT_P0", "DEFAULT_Q", "DEFAULT_THRESHOLD", "MAX_SAMPLES", "PARAMETER_DEFAULTS",
    "Convergence", "Detection", "Inputs", "Key", "LogFormat", "ObservabilitySettings", "ObserverSpec", "Odometry",
    "Scenario", "Signal", "TruthSpec", "as_scenario", "config_sensors", "from_mapping", "json_schema", "load_config",
    "load_scenario", "load_yaml", "markdown_table", "override", "parse_yaml", "resolve_input_file", "set_path",
    "split_path",
]
