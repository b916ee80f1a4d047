"""Scenario keys of the new features: overrides without stale values, units, own parameters, schema, sensors."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import electroloc
from electroloc import ScenarioError
from electroloc.cli import main
from electroloc.scenario import load_config, override

SCENARIO = """
name: s
duration: 1.0
dt: 0.1
state: {d: 3.0, alpha: 0.3}
noise: {I: 1.0e-8}
observers:
  - {name: A, sensor: two-spheres, initial_estimates: [[2.5, 0.1]]}
  - {name: B, sensor: two-spheres, initial_estimates: [[2.5, 0.1]], R: [4.0e-16]}
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO)
    return electroloc.load_scenario(path)


def test_a_noise_override_also_moves_the_default_R(scenario):
    assert scenario.observers[0].R == ((pytest.approx(1e-16),),)
    changed = override(scenario, {"noise.I": "20 nA"})
    assert changed.noise["I"] == pytest.approx(2e-8)
    assert changed.observers[0].R == ((pytest.approx(4e-16),),)  # the default R = noise^2 follows
    assert changed.observers[1].R == ((4e-16,),)  # an explicit R stays
    assert scenario.observers[0].R == ((pytest.approx(1e-16),),)  # the original is untouched
    odometry = override(scenario, {"odometry.V.sigma": "2 cm/s"})
    assert odometry.observers[0].input_noise == (pytest.approx(0.02), 0.0)  # the default input noise follows
    assert override(scenario, {"observers[B].P0": [2.0, 3.0]}).observers[1].P0 == ((2.0, 0.0), (0.0, 3.0))
    assert override(scenario, {"detection.persistence": 3}).detection.persistence == 3


@pytest.mark.parametrize("changes, key, message", [
    ({"noise.J": 1e-8}, "noise.J", "unknown key 'J'"),
    ({"detection.persistance": 2}, "detection.persistance", "did you mean 'persistence'"),
    ({"detection.persistence": 0}, "detection.persistence", "must be >= 1"),
    ({"observers[C].P0": [1.0, 1.0]}, "observers[C].P0", "no entry named 'C'"),
    ({"noise.I": "2 mV"}, "noise.I", "has unit 'mV', but this key takes A"),
    ({"truth.two-spheres": "four-hemispheres-exact", "sensor_parameters.four-hemispheres-exact.table_angle_points": 17},
     "truth.two-spheres", "'table_angle_points' must be even"),
])
def test_an_override_is_validated_like_the_file(scenario, changes, key, message):
    with pytest.raises(ScenarioError) as info:
        override(scenario, changes)
    assert info.value.key == key and message in str(info.value) and info.value.file == scenario.path


def test_own_parameters_of_a_model_are_checked_per_sensor(tmp_path):
    base = SCENARIO + "truth: {two-spheres: two-spheres-exact}\n"
    cases = {
        "table_gap_pts: 8": ("sensor_parameters.two-spheres-exact.table_gap_pts", "did you mean 'table_gap_points'"),
        "table_gap_points: 4": ("sensor_parameters.two-spheres-exact.table_gap_points", "must be in [8, 2048]"),
        "table_gap_points: 8.5": ("sensor_parameters.two-spheres-exact.table_gap_points", "must be an integer"),
        "solver_tolerance: '1 mA'": ("sensor_parameters.two-spheres-exact.solver_tolerance", "has unit 'mA'"),
        "table_angle_points: 17": ("truth.two-spheres", "'table_angle_points' must be even"),
    }
    for text, (key, message) in cases.items():
        path = tmp_path / "p.yaml"
        path.write_text(base + f"sensor_parameters:\n  two-spheres-exact: {{{text}}}\n")
        with pytest.raises(ScenarioError) as info:
            electroloc.load_scenario(path)
        assert info.value.key == key and message in str(info.value), text
    # A number written as a string, and the integer check on a float, are the key's own rules.
    path.write_text(base + "sensor_parameters:\n  two-spheres-exact: {table_gap_points: '12', max_degree: 40.0}\n")
    params = electroloc.load_scenario(path).truth["two-spheres"].params
    assert params["table_gap_points"] == 12 and params["max_degree"] == 40 and isinstance(params["max_degree"], int)
    # A model the scenario does not use, and a symbolic model, have no parameters to set.
    path.write_text(SCENARIO + "sensor_parameters:\n  two-spheres-exact: {table_gap_points: 8}\n")
    with pytest.raises(ScenarioError, match="uses no sensor model 'two-spheres-exact'"):
        electroloc.load_scenario(path)
    path.write_text(SCENARIO + "sensor_parameters:\n  two-spheres: {table_gap_points: 8}\n")
    with pytest.raises(ScenarioError, match="no parameters of its own"):
        electroloc.load_scenario(path)


def test_an_odd_angle_count_is_one_line_naming_the_file_from_the_command(tmp_path):
    path = tmp_path / "odd.yaml"
    path.write_text(SCENARIO + "truth: {two-spheres: two-spheres-exact}\n"
                    "sensor_parameters:\n  two-spheres-exact: {table_angle_points: 17}\n")
    result = CliRunner().invoke(main, ["simulate", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert result.output.startswith(f"electroloc: error: {path}: truth.two-spheres: ")
    assert "must be even" in result.output and not (tmp_path / "out").exists()


def test_a_configuration_has_no_world(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("name: c\nduration: 3\nobservers:\n"
                    "  - {name: A, sensor: two-spheres, initial_estimates: [[2, 0]]}\n")
    with pytest.raises(ScenarioError, match="unknown key 'duration'"):
        load_config(path)
    path.write_text("name: c\ntruth: {two-spheres: point-charge}\n"
                    "observers:\n  - {name: A, sensor: two-spheres, initial_estimates: [[2, 0]]}\n")
    with pytest.raises(ScenarioError, match="unknown key 'truth'"):
        load_config(path)


def test_schema_prints_the_new_keys():
    result = CliRunner().invoke(main, ["schema"])
    assert result.exit_code == 0
    schema = json.loads(result.output)
    top = schema["properties"]
    assert {"truth", "sensor_parameters", "odometry"} <= set(top)
    observer = top["observers"]["items"]["properties"]
    assert {"free_value", "calibration", "input_noise"} <= set(observer)
    assert top["detection"]["properties"]["persistence"] == {
        "type": "integer", "minimum": 1, "maximum": 10000,
        "description": "how many consecutive samples must be over the threshold; detection is at the last of them",
        "default": 1}
    assert schema["additionalProperties"] is False


def test_sensors_lists_the_kind_and_own_parameters_of_each_model():
    result = CliRunner().invoke(main, ["sensors"])
    assert result.exit_code == 0
    blocks = {}
    for line in result.output.splitlines():
        if not line.startswith(" "):
            name = line.split()[0]
            blocks[name] = []
        else:
            blocks[name].append(line.strip())
    assert "kind: symbolic" in blocks["point-charge"] and "kind: symbolic" in blocks["two-spheres"]
    exact = blocks["four-hemispheres-exact"]
    assert "kind: numeric (tabulated)" in exact and "channels: I, dI_front, dI_rear" in exact
    (params,) = [line for line in exact if line.startswith("parameters:")]
    for text in ("solver_tolerance (1, default 1e-08)", "max_degree (1, default 64)",
                 "table_gap_points (1, default 96)", "table_angle_points (1, default 192)"):
        assert text in params
    assert not any(line.startswith("parameters:") for line in blocks["two-spheres"])
