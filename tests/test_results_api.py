"""The results of the Python API, convertible to pandas, and Monte Carlo with the truth's free value."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import electroloc
from electroloc.calibration import calibrate
from electroloc.estimate import estimate
from electroloc.montecarlo import monte_carlo, step_costs
from electroloc.observe import observe
from electroloc.scenario import load_config
from electroloc.validate import error_map

SCENARIO = """
name: api
duration: 4.0
dt: 0.01
seed: 4
state: {d: 3.0, alpha: 0.3}
inputs: {V: 0.6, psi_dot: 0.2}
noise: {I: 1.0e-8}
truth:
  two-spheres: {model: point-charge}
observers:
  - name: O1
    sensor: two-spheres
    initial_estimates: [[2.5, 0.1], [2.0, -0.2]]
    free_value: truth
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "api.yaml"
    path.write_text(SCENARIO)
    return electroloc.load_scenario(path)


def test_each_result_converts_to_a_data_frame(scenario, tmp_path):
    sim = electroloc.simulate(scenario)
    obs = observe(sim)
    frame = obs.to_frame()
    assert isinstance(frame, pd.DataFrame) and len(frame) == 2 * sim.trajectory.t.size
    assert set(frame["observer"]) == {"O1"} and sorted(set(frame["init"])) == [0, 1]
    log = sim.log("two-spheres")
    assert list(log.to_frame().columns) == ["t", "V", "psi_dot", "I", "d", "alpha"]
    est = estimate(log, scenario)
    pd.testing.assert_frame_equal(est.to_frame(), frame)
    metrics = est.metrics_frame()
    assert list(metrics.columns)[:3] == ["test", "observer", "init"] and len(metrics) == 2
    (tmp_path / "cfg.yaml").write_text("name: cfg\nnoise: {I: 1.0e-8}\n"
                                       "observers:\n  - {name: O1, sensor: two-spheres, initial_estimates: [[2, 0]]}\n")
    cal = calibrate(log, load_config(tmp_path / "cfg.yaml"), "two-spheres", ("gain", "offset"))
    assert list(cal.to_frame()["quantity"]) == ["gain", "offset", "calibrated_free_value"]
    emap = error_map("two-spheres", "point-charge", dict(scenario.params), dict(scenario.noise), (1.0, 8.0), (0.0,))
    assert len(emap.to_frame()) == 2


def test_monte_carlo_and_its_cost_model_take_the_truths_free_value(scenario):
    sim = electroloc.simulate(scenario)
    free = sim.measurements["two-spheres"].free_values
    # The point-charge truth's I_0 is 2 R/L above eq. (6)'s: with the model's own
    # value the observer would "detect" at once; with the truth's it waits for the wall.
    segments = step_costs(sim, 4, minimum=0)
    assert sum(count for count, _ in segments) > 0 and all(cost > 0 for _, cost in segments)
    study = monte_carlo(sim, 4)
    assert [(r.spec.name, r.init) for r in study.runs] == [("O1", 0), ("O1", 1)]
    for r in study.runs:
        detected = r.per_run["detection_time"]
        assert np.all(np.isfinite(detected)) and np.all(detected > 0.5)
    single = observe(sim).estimations["two-spheres"].runs["O1"]
    np.testing.assert_allclose(single.free_values, free, rtol=1e-15)
    assert int(single.start[0]) > 50
