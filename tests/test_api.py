"""The public Python API documented in the README, used as a notebook would."""

from __future__ import annotations

import numpy as np

import electroloc
from conftest import SCENARIOS


def test_public_names_are_exported():
    for name in electroloc.__all__:
        assert hasattr(electroloc, name), name
    assert callable(electroloc.simulate) and callable(electroloc.load_scenario)


def test_simulate_can_be_called_repeatedly():
    # The function shares its name with its module: a lazy import would turn
    # electroloc.simulate into the module after the first call.
    import electroloc.simulate

    scenario = electroloc.load_scenario(SCENARIOS / "perpendicular.yaml")
    first = electroloc.simulate(scenario)
    second = electroloc.simulate(scenario)
    assert callable(electroloc.simulate)
    np.testing.assert_array_equal(first.trajectory.d, second.trajectory.d)
    np.testing.assert_array_equal(first.measurements["two-spheres"].noisy, second.measurements["two-spheres"].noisy)
    # d falls at V = 1 m/s straight at the wall: d(t) = 4 - t.
    np.testing.assert_allclose(first.trajectory.d, 4.0 - first.trajectory.t, atol=1e-12)


def test_readme_example_shapes():
    model = electroloc.load_sensor("four-hemispheres")
    params = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}
    assert model.channels == ("I", "dI_front", "dI_rear")
    assert model.measure([1.5, 2.0], 1.2, params).shape == (2, 3)
    assert model.jacobian(1.5, 1.2, params).shape == (3, 2)
    assert "two-spheres" in electroloc.sensor_names()


def test_simulate_and_analyse_take_a_path_as_the_command_line_does(tmp_path):
    import pytest

    path = SCENARIOS / "diagonal.yaml"
    from_path = electroloc.simulate(str(path))
    from_scenario = electroloc.simulate(electroloc.load_scenario(path))
    np.testing.assert_array_equal(from_path.trajectory.d, from_scenario.trajectory.d)
    assert from_path.scenario.path == str(path)
    with pytest.raises(TypeError, match="expected a Scenario .* or the path of a scenario file, got dict"):
        electroloc.simulate({"duration": 1})
    with pytest.raises(electroloc.ScenarioError, match="not found"):
        electroloc.simulate(tmp_path / "missing.yaml")
    with pytest.raises(TypeError, match="got int"):
        electroloc.analyse(3)
