"""Truth apart from belief: the model that makes the data, the instrument's response, odometry, I_0 choices."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import electroloc
from _tiny import PHYS, TINY, TINY_YAML, eq6, use_exact_cache
from electroloc import ScenarioError
from electroloc.cli import main
from electroloc.estimate import estimate
from electroloc.logs import Log
from electroloc.observe import observe
from electroloc.scenario import load_config

BASE = """
name: {name}
duration: 4.0
dt: 0.01
seed: 5
state: {{d: 3.5, alpha: 0.3}}
inputs: {{V: 0.8, psi_dot: 0.2}}
noise: {noise}
"""
OBSERVER = """
observers:
  - name: O1
    sensor: {sensor}
    initial_estimates: [[2.5, 0.1]]
"""


def scenario_file(tmp_path: Path, extra: str = "", sensor: str = "two-spheres", name: str = "truth",
                  observer: str = "") -> Path:
    path = tmp_path / f"{name}.yaml"
    noise = "{I: 1.0e-8}" if sensor == "two-spheres" else "{I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}"
    path.write_text(BASE.format(name=name, noise=noise) + extra + OBSERVER.format(sensor=sensor) + observer)
    return path


# ------------------------------------------------------------------- the model
def test_without_a_truth_the_observers_own_model_makes_the_data(tmp_path):
    sc = electroloc.load_scenario(scenario_file(tmp_path))
    spec = sc.truth["two-spheres"]
    assert spec.model == "two-spheres" and spec.response.is_identity
    sim = electroloc.simulate(sc)
    m = sim.measurements["two-spheres"]
    assert m.model == "two-spheres" and m.distribution == "electroloc-two-spheres"
    np.testing.assert_allclose(m.clean[:, 0], eq6(sim.trajectory.d, sim.trajectory.alpha, PHYS), rtol=1e-13)


def test_a_truth_with_gain_and_offset_is_the_instrument_seen_through_them(tmp_path):
    extra = "truth:\n  two-spheres: {model: two-spheres, gain: {I: 1.02}, offset: {I: '0.2 uA'}}\n"
    sc = electroloc.load_scenario(scenario_file(tmp_path, extra))
    assert sc.truth["two-spheres"].response.gain == (1.02,)
    assert sc.truth["two-spheres"].response.offset == (pytest.approx(2e-7, rel=1e-12),)
    sim = electroloc.simulate(sc)
    m = sim.measurements["two-spheres"]
    tr = sim.trajectory
    np.testing.assert_allclose(m.clean[:, 0], 1.02 * eq6(tr.d, tr.alpha, PHYS) + 2e-7, rtol=1e-13)
    free = 2 * math.pi * 0.01 * 0.05 * (1 + 0.05)
    assert m.free_values[0] == pytest.approx(1.02 * free + 2e-7, rel=1e-13)
    noise = m.noisy[:, 0] - m.clean[:, 0]
    assert abs(noise.mean()) < 4 * 1e-8 / math.sqrt(len(noise))
    assert noise.std() == pytest.approx(1e-8, rel=0.15)
    log = sim.log("two-spheres")
    assert log.meta["truth_model"] == "two-spheres" and log.free_values[0] == m.free_values[0]


def test_a_truth_with_more_channels_stands_for_a_sensor_with_fewer(monkeypatch, tmp_path):
    use_exact_cache(monkeypatch, tmp_path)
    extra = (f"sensor_parameters:\n  four-hemispheres-exact: {TINY_YAML}\n"
             "truth:\n  two-spheres: four-hemispheres-exact\n")
    sc = electroloc.load_scenario(scenario_file(tmp_path, extra))
    sim = electroloc.simulate(sc)
    m = sim.measurements["two-spheres"]
    assert m.channels == ("I",) and m.model == "four-hemispheres-exact"
    assert m.distribution == "electroloc-exact-spheres"
    exact = electroloc.load_sensor("four-hemispheres-exact").measure(sim.trajectory.d, sim.trajectory.alpha,
                                                                     {**PHYS, **TINY})
    np.testing.assert_array_equal(m.clean[:, 0], exact[:, 0])


@pytest.mark.parametrize("extra, key, message", [
    ("truth:\n  four-hemispheres: two-spheres\n", "truth.four-hemispheres",
     "'two-spheres' has channels I, not the dI_front, dI_rear of 'four-hemispheres'"),
    ("truth:\n  three-spheres: two-spheres\n", "truth.three-spheres", "no observer or 'sensors' entry uses"),
    ("truth:\n  four-hemispheres: {model: four-hemispheres, gain: {J: 1.0}}\n", "truth.four-hemispheres.gain.J",
     "unknown key 'J'"),
    ("truth:\n  four-hemispheres: {model: four-hemispheres, gain: {I: 0}}\n", "truth.four-hemispheres.gain.I",
     "must be > 0"),
    ("truth:\n  four-hemispheres: {modl: four-hemispheres}\n", "truth.four-hemispheres.modl",
     "did you mean 'model'"),
    ("truth:\n  four-hemispheres: no-such-model\n", "truth.four-hemispheres", "unknown sensor 'no-such-model'"),
])
def test_a_bad_truth_is_one_line_naming_the_file_and_key(tmp_path, extra, key, message):
    path = scenario_file(tmp_path, extra, sensor="four-hemispheres")
    with pytest.raises(ScenarioError) as info:
        electroloc.load_scenario(path)
    assert info.value.file == str(path) and info.value.key == key
    assert message in str(info.value)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["simulate", str(path), "--out", str(out)])
    assert result.exit_code == 2
    assert result.output.strip() == f"electroloc: error: {info.value}"
    assert not out.exists()


@pytest.mark.slow
def test_simulate_says_which_model_made_the_channels(tmp_path):
    extra = "truth:\n  two-spheres: point-charge\n"
    path = scenario_file(tmp_path, extra)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["simulate", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    header = (out / "truth" / "log-two-spheres.csv").read_text().splitlines()[0]
    assert "sensor=two-spheres truth_model=point-charge distribution=electroloc-point-charge" in header
    record = json.loads((out / "run.json").read_text())
    assert record["models"]["point-charge"] == {"distribution": "electroloc-point-charge", "version": "0.2.0",
                                                "kind": "symbolic"}
    assert record["models"]["two-spheres"]["kind"] == "symbolic"
    measured = pd.read_csv(out / "truth" / "measurements-two-spheres.csv")
    sc = electroloc.load_scenario(path)
    tr = electroloc.simulate(sc).trajectory
    point = electroloc.load_sensor("point-charge").measure(tr.d, tr.alpha, PHYS)[:, 0]
    np.testing.assert_allclose(measured["I_clean"], point, rtol=1e-11)
    # Not eq. (6): the point-charge model's free value is higher by about 2 R/L (1/(1 - R/L) vs 1 + R/L).
    assert abs(measured["I_clean"].iloc[0] / eq6(tr.d[0], tr.alpha[0], PHYS) - 1) > 1e-3


# ------------------------------------------------------------------------ I_0
@pytest.mark.parametrize("choice", ["model", "truth", "given"])
def test_the_observer_compares_with_the_free_value_it_chose(tmp_path, choice):
    extra = "truth:\n  two-spheres: {model: two-spheres, gain: {I: 1.01}}\n"
    free_eq6 = 2 * math.pi * 0.01 * 0.05 * (1 + 0.05)
    value = {"model": "model", "truth": "truth", "given": "{I: '3.3317 mA'}"}[choice]
    sc = electroloc.load_scenario(scenario_file(tmp_path, extra, observer=f"    free_value: {value}\n"))
    est = observe(electroloc.simulate(sc)).estimations["two-spheres"]
    run = est.runs["O1"]
    expected = {"model": free_eq6, "truth": 1.01 * free_eq6, "given": 3.3317e-3}[choice]
    assert run.free_values[0] == pytest.approx(expected, rel=1e-12)
    # A 1 % gain puts the log 12 thresholds (8e-4) away from the model's own I_0: it "detects" at once.
    if choice == "model":
        assert run.start[0] == 0 and any("the wall was 'detected' at sample 0 (t = 0 s)" in w for w in est.warnings)
    else:
        assert run.start[0] > 100 and not any("'detected'" in w for w in est.warnings)


def test_a_configuration_cannot_choose_the_truths_free_value(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("name: cfg\nobservers:\n  - {name: O1, sensor: two-spheres, initial_estimates: [[2, 0]], "
                    "free_value: truth}\n")
    with pytest.raises(ScenarioError, match=r"observers\[0\].free_value: 'truth' needs a simulated truth"):
        load_config(path)


# -------------------------------------------------------------------- odometry
def test_the_filters_see_only_the_measured_inputs(tmp_path):
    extra = "odometry: {V: {sigma: 0.02, bias: '1 cm/s'}, psi_dot: {sigma: 0.01, bias: -0.005}}\n"
    sc = electroloc.load_scenario(scenario_file(tmp_path, extra))
    assert sc.observers[0].input_noise == (0.02, 0.01)
    sim = electroloc.simulate(sc)
    tr = sim.trajectory
    dV, dw = sim.V_measured - tr.V, sim.psi_dot_measured - tr.psi_dot
    n = len(dV)
    assert dV.mean() == pytest.approx(0.01, abs=4 * 0.02 / math.sqrt(n))
    assert dw.mean() == pytest.approx(-0.005, abs=4 * 0.01 / math.sqrt(n))
    assert dV.std() == pytest.approx(0.02, rel=0.15) and dw.std() == pytest.approx(0.01, rel=0.15)
    # The truth integrates the true inputs, not the measured ones.
    np.testing.assert_allclose(tr.alpha, 0.3 + 0.2 * tr.t, atol=1e-12)
    log = sim.log("two-spheres")
    np.testing.assert_array_equal(log.V, sim.V_measured)
    observed = observe(sim).estimations["two-spheres"].runs["O1"].result
    with_measured = estimate(log, sc).runs["O1"].result
    np.testing.assert_array_equal(observed.x, with_measured.x)
    true_inputs = Log(log.sensor, log.channels, log.t, tr.V, tr.psi_dot, log.y, log.d, log.alpha, log.free_values)
    assert not np.array_equal(estimate(true_inputs, sc).runs["O1"].result.x, observed.x)


@pytest.mark.slow
def test_simulate_writes_the_true_and_the_measured_inputs(tmp_path):
    extra = "odometry: {V: {sigma: 0.02}}\n"
    path = scenario_file(tmp_path, extra)
    out = tmp_path / "out"
    assert CliRunner().invoke(main, ["simulate", str(path), "--out", str(out)]).exit_code == 0
    trajectory = pd.read_csv(out / "truth" / "trajectory.csv")
    log = pd.read_csv(out / "truth" / "log-two-spheres.csv", comment="#")
    assert {"V", "psi_dot", "V_measured", "psi_dot_measured"} <= set(trajectory.columns)
    np.testing.assert_allclose(trajectory["V"], 0.8)
    np.testing.assert_allclose(log["V"], trajectory["V_measured"], rtol=1e-11)
    np.testing.assert_allclose(log["psi_dot"], trajectory["psi_dot"], rtol=1e-11)  # exact yaw rate: no noise
    assert log["V"].std() == pytest.approx(0.02, rel=0.15)
