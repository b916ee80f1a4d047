"""Calibration: recovering a known gain, offset and conductivity from simulated logs, refusals, the file.

The logs are simulated with a truth of known gain and offset (or
conductivity) on a straight approach from 30 m (the far field, where the
wall term is below a tenth of the noise) to 0.77 m of the wall. A gain and
the conductivity scale the current alike, so they are recovered in turn,
never together.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

import electroloc
from _tiny import PHYS, TINY_YAML, eq6, use_exact_cache
from electroloc import ElectrolocError, ScenarioError
from electroloc.calibration import apply_calibration, calibrate, read_calibration, write_calibration
from electroloc.cli import main
from electroloc.logs import write_log
from electroloc.scenario import load_config, override

GAIN, OFFSET = 1.02, 2e-7
LOG = f"""
name: calibration-run
duration: 15.3
dt: 0.02
seed: 1
state: {{d: 30.0, alpha: 0.3}}
inputs: {{V: 2.0, psi_dot: 0.0}}
noise: {{I: 1.0e-8}}
truth:
  two-spheres: {{model: two-spheres, gain: {{I: {GAIN}}}, offset: {{I: {OFFSET}}}}}
sensors: [two-spheres]
"""
CONFIG = """
name: cfg
noise: {I: 1.0e-8}
observers:
  - name: O1
    sensor: two-spheres
    initial_estimates: [[2.5, 0.1]]
"""


@pytest.fixture
def files(tmp_path):
    (tmp_path / "log.yaml").write_text(LOG)
    (tmp_path / "cfg.yaml").write_text(CONFIG)
    return electroloc.load_scenario(tmp_path / "log.yaml"), load_config(tmp_path / "cfg.yaml")


def within(value, truth, se, k=3.0):
    return abs(value - truth) <= k * se


# ------------------------------------------------------------------- recovery
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_gain_and_offset_are_recovered_within_their_standard_errors(files, seed):
    sc, cfg = files
    log = electroloc.simulate(override(sc, {"seed": seed})).log("two-spheres")
    cal = calibrate(log, cfg, "two-spheres", ("gain", "offset"))
    assert within(cal.gain[0], GAIN, cal.gain_se[0]) and within(cal.offset[0], OFFSET, cal.offset_se[0])
    assert 0 < cal.gain_se[0] < 1e-3 and 0 < cal.offset_se[0] < 1e-6
    # The reduced chi-square of a right model with the right noise: 1 within its spread sqrt(2 / dof).
    assert abs(cal.reduced_chi2 - 1) < 4 * math.sqrt(2 / (cal.samples - 2))
    # The far field (d > ~22 m here) measures I_0 = gain * 2 pi gamma R e (1 + R/L) + offset directly.
    free = GAIN * 2 * math.pi * 0.01 * 0.05 * 1.05 + OFFSET
    assert cal.far_field["samples"] > 50
    assert within(cal.far_field["free"][0], free, cal.far_field["free_se"][0], 4)
    assert cal.far_field["free_se"][0] == pytest.approx(1e-8 / math.sqrt(cal.far_field["samples"]))
    # The joint fit's free value, gain * g(inf) + offset, has the error its full covariance gives: a
    # gain and an offset fitted together are correlated at nearly -1, so it is far below what the two
    # standard errors alone would say (gain_se * g(inf) is 100 times larger here).
    assert within(cal.free_value[0], free, cal.free_value_se[0], 4)
    cov = np.asarray(cal.covariance)
    assert cal.unknowns == ("gain[I]", "offset[I]") and cov.shape == (2, 2)
    assert np.sqrt(np.diag(cov)) == pytest.approx([cal.gain_se[0], cal.offset_se[0]])
    assert cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]) < -0.99
    assert cal.free_value_se[0] < 0.1 * cal.gain_se[0] * free
    frame = cal.to_frame()
    assert list(frame["quantity"]) == ["gain", "offset", "calibrated_free_value", "far_field_value"]
    assert list(frame.columns) == ["quantity", "channel", "value", "standard_error", "unit"]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_conductivity_and_offset_are_recovered_with_gain_one(files, seed):
    sc, cfg = files
    world = override(sc, {"seed": seed, "conductivity": 0.0102, "truth.two-spheres.gain.I": 1.0})
    log = electroloc.simulate(world).log("two-spheres")
    cal = calibrate(log, cfg, "two-spheres", ("conductivity", "offset"))
    assert cal.gain == (1.0,) and cal.fitted == ("conductivity", "offset")
    assert within(cal.parameters["conductivity"], 0.0102, cal.parameter_se["conductivity"])
    assert within(cal.offset[0], OFFSET, cal.offset_se[0])
    assert cal.parameter_se["conductivity"] < 1e-5
    assert cal.parameters["radius"] == 0.05  # the others as configured


def test_a_correlated_but_identifiable_fit_converges(files):
    # An approach that ends 4 m from the wall: gain and offset correlate strongly
    # but stay identifiable. Every seed must give a fit, not "did not converge".
    sc, cfg = files
    sc = override(sc, {"duration": 16.0, "inputs.psi_dot": {"kind": "table", "t": [0, 12, 12.5, 16],
                                                            "value": [0, 0, 0.6, 0.6]}})
    z = []
    for seed in range(1, 13):
        cal = calibrate(electroloc.simulate(override(sc, {"seed": seed})).log("two-spheres"), cfg, "two-spheres")
        z.append((cal.gain[0] - GAIN) / cal.gain_se[0])
    assert np.all(np.abs(z) < 4) and 0.4 < np.std(z) < 1.8


@pytest.mark.slow
def test_on_exact_physics_eq6_absorbs_its_wall_error_in_the_gain(monkeypatch, tmp_path, files):
    """Calibrating eq. (6) on data from the multipole solution (a tiny table).

    What one sees: eq. (6)'s wall term is some 9 % weaker than the exact one
    at these gaps (5 to 30 radii), and with a free offset the fit puts the
    wall term's scale into the gain (about 1.11, not 1.02) and compensates
    the far field with a large negative offset (-0.3 mA); the reduced
    chi-square stays far above 1, which is what gives the model error away.
    """
    use_exact_cache(monkeypatch, tmp_path)
    sc, cfg = files
    path = tmp_path / "exact.yaml"
    path.write_text(LOG.replace("model: two-spheres,", "model: two-spheres-exact,")
                    + f"sensor_parameters:\n  two-spheres-exact: {TINY_YAML}\n")
    sim = electroloc.simulate(electroloc.load_scenario(path))
    log = sim.log("two-spheres")
    cal = calibrate(log, cfg, "two-spheres", ("gain", "offset"))
    # The expected gain, independently: the least-squares ratio of the exact wall term to eq. (6)'s.
    exact = (sim.measurements["two-spheres"].clean[:, 0] - OFFSET) / GAIN
    wall_exact = exact - sim.measurements["two-spheres"].free_values[0] / GAIN + OFFSET / GAIN
    wall_eq6 = eq6(log.d, log.alpha, PHYS) - eq6(np.inf, 0.0, PHYS)
    ratio = float(wall_exact @ wall_eq6 / (wall_eq6 @ wall_eq6))
    assert 1.05 < ratio < 1.15
    assert cal.gain[0] == pytest.approx(GAIN * ratio, rel=0.01)
    # The far field is still right: gain * free(eq. 6) + offset is the truth's I_0.
    assert cal.gain[0] * eq6(np.inf, 0.0, PHYS) + cal.offset[0] == pytest.approx(
        sim.measurements["two-spheres"].free_values[0], rel=1e-4)
    assert cal.offset[0] < -1e-4
    assert cal.reduced_chi2 > 5
    # Calibrating the exact model itself on the same data recovers the instrument.
    own = tmp_path / "cfg-exact.yaml"
    own.write_text(CONFIG.replace("sensor: two-spheres", "sensor: two-spheres-exact")
                   + f"sensor_parameters:\n  two-spheres-exact: {TINY_YAML}\n")
    cal = calibrate(log, load_config(own), "two-spheres-exact", ("gain", "offset"))
    assert within(cal.gain[0], GAIN, cal.gain_se[0]) and within(cal.offset[0], OFFSET, cal.offset_se[0])
    assert abs(cal.reduced_chi2 - 1) < 0.2
    # ... and the file keeps the table's grid: applied without it, it is another parameter set.
    write_calibration(cal, tmp_path / "cal.yaml")
    model = electroloc.load_sensor("two-spheres-exact")
    with pytest.raises(ScenarioError, match=r"made with solver_tolerance = 1e-06, this observer has 1e-08: "
                                            r"it belongs to another parameter set"):
        apply_calibration(tmp_path / "cal.yaml", "two-spheres-exact", model, PHYS | {"wall_reflection": 1.0}, {},
                          "observers[0].calibration", "cfg.yaml")
    params, response, _ = apply_calibration(tmp_path / "cal.yaml", "two-spheres-exact", model,
                                         PHYS | {"wall_reflection": 1.0}, yaml.safe_load(TINY_YAML),
                                         "observers[0].calibration", "cfg.yaml")
    assert response.gain == cal.gain


# ------------------------------------------------------------------ refusals
@pytest.mark.parametrize("fit, names", [
    (("gain", "conductivity"), ("gain[I]", "conductivity")),
    (("gain", "offset", "conductivity"), ("gain[I]", "conductivity")),
    (("gain", "offset", "radius"), ("gain[I]", "offset[I]", "radius")),
])
def test_a_fit_the_log_cannot_identify_is_refused_naming_the_unknowns(files, fit, names):
    sc, cfg = files
    log = electroloc.simulate(sc).log("two-spheres")
    with pytest.raises(ScenarioError, match="not identifiable from this log") as info:
        calibrate(log, cfg, "two-spheres", fit)
    for name in names:
        assert name in str(info.value)


def test_gain_and_offset_far_from_the_wall_are_refused_naming_both(files):
    sc, cfg = files
    log = electroloc.simulate(override(sc, {"state.d": 40.0, "duration": 3.0})).log("two-spheres")
    with pytest.raises(ScenarioError, match=r"not identifiable.*: gain\[I\] and offset\[I\] change the residuals"):
        calibrate(log, cfg, "two-spheres", ("gain", "offset"))
    # The gain alone (offset taken from the far field) is identifiable there.
    cal = calibrate(log, cfg, "two-spheres", ("gain",))
    assert cal.far_field["samples"] == log.n_samples


def test_a_fit_that_does_not_converge_is_refused_with_the_reason(files, monkeypatch):
    import scipy.optimize

    sc, cfg = files
    log = electroloc.simulate(sc).log("two-spheres")
    real = scipy.optimize.least_squares

    def stopped(*args, **kwargs):
        return real(*args, **{**kwargs, "max_nfev": 1})

    monkeypatch.setattr(scipy.optimize, "least_squares", stopped)
    with pytest.raises(ScenarioError, match="did not converge.*maximum number of function evaluations"):
        calibrate(log, cfg, "two-spheres", ("gain", "offset"))


@pytest.mark.slow
def test_other_refusals(files, monkeypatch, tmp_path):
    sc, cfg = files
    log = electroloc.simulate(sc).log("two-spheres")
    with pytest.raises(ElectrolocError, match="--fit: unknown quantity 'gian'"):
        calibrate(log, cfg, "two-spheres", ("gian",))
    no_truth = electroloc.logs.Log(log.sensor, log.channels, log.t, log.V, log.psi_dot, log.y)
    with pytest.raises(ScenarioError, match="needs the truth columns d and alpha"):
        calibrate(no_truth, cfg, "two-spheres")
    use_exact_cache(monkeypatch, tmp_path)
    with pytest.raises(ElectrolocError, match="--fit: fitting radius needs a symbolic model"):
        calibrate(log, cfg, "two-spheres-exact", ("gain", "radius"))


# ------------------------------------------------------- the file and the CLI
@pytest.mark.slow
def test_calibrate_writes_the_file_that_estimate_applies(files, tmp_path):
    sc, _ = files
    log_path = write_log(electroloc.simulate(sc).log("two-spheres"), tmp_path / "calibration-log")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["calibrate", str(log_path), "--config", str(tmp_path / "cfg.yaml"),
                                       "--sensor", "two-spheres", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} >= {"calibration.yaml", "calibration.csv", "residuals.csv",
                                              "residuals.png", "run.json"}
    cal = read_calibration(out / "calibration.yaml")
    assert cal.sensor == "two-spheres" and cal.fitted == ("gain", "offset")
    assert within(cal.gain[0], GAIN, cal.gain_se[0]) and within(cal.offset[0], OFFSET, cal.offset_se[0])
    residuals = pd.read_csv(out / "residuals.csv")
    assert list(residuals.columns) == ["t", "d", "I_residual_sigmas"]
    assert residuals["I_residual_sigmas"].std() == pytest.approx(1.0, rel=0.15)
    table = pd.read_csv(out / "calibration.csv")
    assert table.loc[table.quantity == "gain", "value"].item() == pytest.approx(cal.gain[0], rel=1e-9)

    # An observer that applies it compares with the calibrated I_0 and sees no wall at 30 m.
    (tmp_path / "cal.yaml").write_text((out / "calibration.yaml").read_text())
    config = tmp_path / "calibrated.yaml"
    config.write_text(CONFIG + "    calibration: cal.yaml\n")
    spec = load_config(config).observers[0]
    assert spec.calibration == str((tmp_path / "cal.yaml").resolve())
    assert spec.response.gain == cal.gain and spec.response.offset == cal.offset
    free = float(spec.bound_sensor().free_values()[0])
    assert free == pytest.approx(cal.gain[0] * eq6(np.inf, 0.0, PHYS) + cal.offset[0], rel=1e-14)
    est_out = tmp_path / "est"
    result = CliRunner().invoke(main, ["estimate", str(log_path), "--config", str(config), "--out", str(est_out)])
    assert result.exit_code == 0, result.output
    assert "'detected'" not in result.output
    plain = CliRunner().invoke(main, ["estimate", str(log_path), "--config", str(tmp_path / "cfg.yaml"),
                                      "--out", str(tmp_path / "plain")])
    assert "warning: observer O1: the wall was 'detected' at sample 0 (t = 0 s)" in plain.output  # uncalibrated,
    # the 2 % gain looks like a wall


@pytest.mark.parametrize("change, message", [
    ("none", None),
    ("conductivity", "made with conductivity = 0.01, this observer has 0.011: it belongs to another parameter set"),
    ("sensor", "the calibration is for 'two-spheres', not 'point-charge'"),
])
def test_a_calibration_for_another_sensor_or_parameter_set_is_refused(files, tmp_path, change, message):
    sc, cfg = files
    cal = calibrate(electroloc.simulate(sc).log("two-spheres"), cfg, "two-spheres")
    write_calibration(cal, tmp_path / "cal.yaml")
    text = CONFIG + "    calibration: cal.yaml\n"
    if change == "conductivity":
        text = "conductivity: 0.011\n" + text
    elif change == "sensor":
        text = text.replace("sensor: two-spheres", "sensor: point-charge")
    config = tmp_path / "c.yaml"
    config.write_text(text)
    if message is None:
        assert load_config(config).observers[0].response.gain == cal.gain
        return
    with pytest.raises(ScenarioError, match=message) as info:
        load_config(config)
    assert info.value.file == str(config) and info.value.key == "observers[0].calibration"


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["channels"]["I"].update(gain=-1.0), "channels"),
    (lambda d: d["channels"]["I"].update(gain="big"), "channels.I.gain"),
    (lambda d: d.update(electroloc_calibration=7), "electroloc_calibration"),
    (lambda d: d.update(fitted=["gain", "colour"]), "fitted"),
    (lambda d: d.update(extra=1), "extra"),
    (lambda d: d["covariance"].update(matrix=[[1.0, 2.0], [2.0, 1.0]]), "covariance.matrix"),
    (lambda d: d["covariance"].update(matrix=[[1.0, 0.0]]), "covariance.matrix"),
    (lambda d: d["covariance"].update(unknowns=["gain[I]", "colour"]), "covariance.unknowns"),
    (lambda d: d["free_value"]["se"].update(I=-1.0), "free_value.se"),
    # its square overflowed in R: refused as the configuration's R[0], a key the user never wrote
    (lambda d: d["free_value"]["se"].update(I=1.0e300), "free_value.se"),
    (lambda d: d.update(electroloc_calibration=True), "electroloc_calibration"),
])
def test_a_malformed_calibration_file_is_one_line_naming_the_key(files, tmp_path, edit, key):
    sc, cfg = files
    cal = calibrate(electroloc.simulate(sc).log("two-spheres"), cfg, "two-spheres")
    path = write_calibration(cal, tmp_path / "cal.yaml")
    doc = yaml.safe_load(path.read_text())
    edit(doc)
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError) as info:
        read_calibration(path)
    assert info.value.file == str(path) and info.value.key == key and "\n" not in str(info.value)
    config = tmp_path / "c.yaml"
    config.write_text(CONFIG + "    calibration: cal.yaml\n")
    result = CliRunner().invoke(main, ["estimate", str(tmp_path / "nolog.csv"), "--config", str(config),
                                       "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and str(path) in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


def test_calibrate_refuses_a_log_without_truth_with_exit_2(files, tmp_path):
    sc, _ = files
    log = electroloc.simulate(sc).log("two-spheres")
    bare = electroloc.logs.Log(log.sensor, log.channels, log.t, log.V, log.psi_dot, log.y)
    path = write_log(bare, tmp_path / "bare")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["calibrate", str(path), "--config", str(tmp_path / "cfg.yaml"),
                                       "--sensor", "two-spheres", "--out", str(out)])
    assert result.exit_code == 2
    assert result.output.strip() == (f"electroloc: error: {path}: columns d, alpha: a calibration log needs the "
                                     "truth columns d and alpha")
    assert not out.exists()


# ------------------------------------------------------- the file reads back
@pytest.mark.slow
def test_every_string_the_file_holds_reads_back_as_written(files, tmp_path):
    """A digest beginning '0b' (1 log in 256) or made of digits and one 'e' is a string, not a number."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    sc, cfg = files
    cal = calibrate(electroloc.simulate(sc).log("two-spheres"), cfg, "two-spheres")
    hexdigest = st.text(alphabet="0123456789abcdef", min_size=64, max_size=64)
    tricky = st.sampled_from(["0b" + "1" * 62, "0b12" + "a" * 60, "1e5" + "0" * 61, "0" * 64, "010", "0x1f",
                              "1:30", "true", "null", "~", ".nan", "-.inf", "yes", "1_000", "'", '"', "#x"])
    names = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), min_size=1, max_size=40)

    @settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(sha=st.one_of(hexdigest, tricky), name=st.one_of(names, tricky), version=st.one_of(names, tricky),
           gain=st.floats(1e-6, 1e6), offset=st.floats(-1.0, 1.0, allow_subnormal=False))
    def roundtrip(sha, name, version, gain, offset):
        made = dataclasses.replace(cal, log_sha256=sha, log=name, version=version, distribution=version,
                                   gain=(gain,), offset=(offset,))
        path = write_calibration(made, tmp_path / "cal.yaml")
        back = read_calibration(path)
        assert (back.log_sha256, back.log, back.version, back.distribution) == (sha, Path(name).name, version,
                                                                                version)
        assert back.gain == (gain,) and back.offset == (offset,)
        assert back.covariance == made.covariance and back.unknowns == made.unknowns
        assert back.free_value == made.free_value and back.free_value_se == made.free_value_se
        assert back.far_field == made.far_field

    roundtrip()


def test_the_calibrated_free_values_variance_inflates_the_default_R_only(files, tmp_path):
    sc, cfg = files
    cal = calibrate(electroloc.simulate(sc).log("two-spheres"), cfg, "two-spheres")
    write_calibration(cal, tmp_path / "cal.yaml")
    noise = 1e-8
    config = tmp_path / "c.yaml"
    config.write_text(CONFIG + "    calibration: cal.yaml\n")
    R = load_config(config).observers[0].R
    assert R[0][0] == pytest.approx(noise**2 + cal.free_value_se[0] ** 2, rel=1e-12)
    assert cal.free_value_se[0] ** 2 > 1e-3 * noise**2  # large enough that the test sees it
    # An explicit R is the user's; free values given as a mapping replace the calibration's offsets.
    config.write_text(CONFIG + "    calibration: cal.yaml\n    R: [2.0e-16]\n")
    assert load_config(config).observers[0].R[0][0] == 2.0e-16
    config.write_text(CONFIG + "    calibration: cal.yaml\n    free_value: {I: 3.4e-3}\n")
    assert load_config(config).observers[0].R[0][0] == pytest.approx(noise**2, rel=1e-12)
    # A format-1 file (no covariance) is still read and inflates nothing.
    doc = yaml.safe_load((tmp_path / "cal.yaml").read_text())
    for key in ("covariance", "free_value"):
        doc.pop(key)
    doc["far_field"].pop("wall_correction")
    doc["electroloc_calibration"] = 1
    (tmp_path / "cal.yaml").write_text(yaml.safe_dump(doc))
    config.write_text(CONFIG + "    calibration: cal.yaml\n")
    assert load_config(config).observers[0].R[0][0] == pytest.approx(noise**2, rel=1e-12)
    assert read_calibration(tmp_path / "cal.yaml").covariance is None


def test_the_far_field_value_takes_out_the_walls_remaining_signal(tmp_path):
    """Far from the wall but not infinitely far: the segment's mean is corrected by the model's wall term.

    A noise-free truth of the model's form (eq. 6, the instrument's gain and offset) held 6 m from the
    wall, where the wall adds ~1e-7 A, below a tenth of the 2e-6 A noise the configuration states: the
    raw mean of the segment is off by that signal, the corrected value is right to the 6e-12 A that
    fitting a gain without an offset leaves (the gain absorbs the offset, 6e-5 of the current).
    """
    (tmp_path / "log.yaml").write_text(LOG.replace("d: 30.0", "d: 6.0").replace("V: 2.0", "V: 0.0")
                                       .replace("noise: {I: 1.0e-8}", "noise: {I: 0.0}"))
    (tmp_path / "cfg.yaml").write_text(CONFIG.replace("noise: {I: 1.0e-8}", "noise: {I: 2.0e-6}"))
    log = electroloc.simulate(electroloc.load_scenario(tmp_path / "log.yaml")).log("two-spheres")
    cfg = load_config(tmp_path / "cfg.yaml")
    free = GAIN * eq6(np.inf, 0.0, PHYS) + OFFSET
    raw = GAIN * eq6(6.0, 0.3, PHYS) + OFFSET
    assert abs(raw - free) > 3e-8  # the wall is still there
    with pytest.raises(ScenarioError):  # gain and offset are not identifiable from one point...
        calibrate(log, cfg, "two-spheres", ("gain", "offset"))
    cal = calibrate(log, cfg, "two-spheres", ("gain",))  # ...a gain alone is, with the far field's offset
    assert cal.far_field["samples"] == log.n_samples
    assert cal.far_field["free"][0] == pytest.approx(free, abs=1e-11)
    assert cal.far_field["wall_correction"][0] == pytest.approx(raw - free, rel=1e-4)
