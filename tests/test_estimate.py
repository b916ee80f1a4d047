"""Estimation on logs: one code path with observe, its outputs, input noise, detection with persistence."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import electroloc
from electroloc import plotting
from electroloc.cli import main
from electroloc.estimate import build_filter, detection_warnings, estimate
from electroloc.logs import Log, read_log, write_log
from electroloc.metrics import detection_index
from electroloc.motion import StepInputs, rk4_increment
from electroloc.observe import observe, table2
from electroloc.observers.base import FilterState, input_noise_covariance
from electroloc.scenario import load_config, override

SCENARIO = """
name: run
duration: 5.0
dt: 0.01
seed: 2
state: {d: 3.0, alpha: 0.4}
inputs: {V: 1.0, psi_dot: 0.25}
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}
observers:
  - name: F
    sensor: four-hemispheres
    initial_estimates: [[2.0, 0.1], [3.5, 1.0]]
    P0: [1.0, 1.0]
"""
CONFIG = """
name: cfg
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}
observers:
  - name: F
    sensor: four-hemispheres
    initial_estimates: [[2.0, 0.1], [3.5, 1.0]]
    P0: [1.0, 1.0]
"""


@pytest.fixture
def run(tmp_path):
    (tmp_path / "run.yaml").write_text(SCENARIO)
    (tmp_path / "cfg.yaml").write_text(CONFIG)
    return electroloc.load_scenario(tmp_path / "run.yaml"), load_config(tmp_path / "cfg.yaml")


# ------------------------------------------------------------ one code path
def test_estimate_on_a_simulated_log_is_observe(run):
    sc, cfg = run
    sim = electroloc.simulate(sc)
    observed = observe(sim).estimations["four-hemispheres"]
    estimated = estimate(sim.log("four-hemispheres"), cfg)
    for name in ("x", "P", "active", "diverged", "nis"):
        np.testing.assert_array_equal(getattr(estimated.runs["F"].result, name),
                                      getattr(observed.runs["F"].result, name))
    a, b = table2([observed]), table2([estimated])
    pd.testing.assert_frame_equal(a.drop(columns="test"), b.drop(columns="test"))
    assert list(estimated.to_frame().columns) == ["t", "observer", "init", "d", "alpha", "d_hat", "alpha_hat",
                                                  "P_dd", "P_da", "P_aa", "active", "diverged"]
    assert len(estimated.metrics_frame()) == 2


@pytest.mark.slow
def test_estimate_writes_estimates_metrics_errors_and_the_figure(run, tmp_path):
    sc, _ = run
    log_path = write_log(electroloc.simulate(sc).log("four-hemispheres"), tmp_path / "log")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["estimate", str(log_path), "--config", str(tmp_path / "cfg.yaml"),
                                       "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} >= {"estimates.csv", "estimates.png", "table2.csv", "table2.md",
                                               "errors.csv", "summary.csv", "run.json"}
    est = pd.read_csv(out / "estimates.csv")
    errors = pd.read_csv(out / "errors.csv")
    # The NEES from the estimates table, computed here: e^T P^-1 e while active.
    e = np.stack([est.d_hat - est.d, np.angle(np.exp(1j * (est.alpha_hat - est.alpha)))], axis=-1)
    P = np.stack([np.stack([est.P_dd, est.P_da], -1), np.stack([est.P_da, est.P_aa], -1)], -2)
    nees = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])
    active = (est.active == 1) & (est.diverged == 0)
    np.testing.assert_allclose(errors.nees[active], nees[active], rtol=1e-6)
    assert errors.nees[~active].isna().all()
    summary = pd.read_csv(out / "summary.csv")
    for (init, g) in est[active].groupby("init"):
        row = summary[summary["init"] == init].iloc[0]
        assert row.rmse_d == pytest.approx(math.sqrt(((g.d_hat - g.d) ** 2).mean()), rel=1e-6)
        assert row.samples_active == len(g)
    # Without truth columns: the estimates and the figure only.
    bare = read_log(log_path, "four-hemispheres", ("I", "dI_front", "dI_rear"))
    bare_path = write_log(Log(bare.sensor, bare.channels, bare.t, bare.V, bare.psi_dot, bare.y), tmp_path / "bare")
    out2 = tmp_path / "out2"
    result = CliRunner().invoke(main, ["estimate", str(bare_path), "--config", str(tmp_path / "cfg.yaml"),
                                       "--out", str(out2)])
    assert result.exit_code == 0, result.output
    assert {"estimates.csv", "estimates.png"} <= {p.name for p in out2.iterdir()}
    assert not (out2 / "table2.csv").exists() and not (out2 / "errors.csv").exists()
    assert pd.read_csv(out2 / "estimates.csv")["d"].isna().all()


def test_the_estimates_figure_draws_two_sigma_bands_from_the_covariance(run):
    sc, cfg = run
    est = estimate(electroloc.simulate(sc).log("four-hemispheres"), cfg)
    fig = plotting.estimates_figure(est)
    ax_d, ax_a = fig.axes[:2]
    assert ax_d.get_ylabel().startswith("wall distance") and ax_a.get_ylabel().startswith("angle")
    res = est.runs["F"].result
    assert [len([c for c in axis.collections if len(c.get_paths())]) for axis in (ax_d, ax_a)] == [2, 2]
    bands = [c for c in ax_d.collections if len(c.get_paths())]  # one per initial estimate
    for i, band in enumerate(bands):
        live = res.active[:, i]
        half = 2 * np.sqrt(res.P[live, i, 0, 0])
        ys = np.concatenate([p.vertices[:, 1] for p in band.get_paths()])
        assert ys.max() == pytest.approx((res.x[live, i, 0] + half).max(), rel=1e-12)
        assert ys.min() == pytest.approx((res.x[live, i, 0] - half).min(), rel=1e-12)


def test_the_filters_predict_through_missing_samples(run):
    sc, cfg = run
    log = electroloc.simulate(sc).log("four-hemispheres")
    y = log.y.copy()
    k = int(np.argmax(estimate(log, cfg).runs["F"].result.active[:, 0])) + 20  # well after detection
    y[k:k + 3] = np.nan
    holed = Log(log.sensor, log.channels, log.t, log.V, log.psi_dot, y, log.d, log.alpha, log.free_values)
    res = estimate(holed, cfg).runs["F"].result
    spec = cfg.observers[0]
    filt = build_filter(cfg, spec, holed)
    state = FilterState.from_arrays(res.x[k - 1], res.P[k - 1])
    for step in range(k - 1, k + 2):  # three predictions, no update
        state = filt.predict(state, step)
    np.testing.assert_allclose(state.x, res.x[k + 2], rtol=1e-12)
    np.testing.assert_allclose(state.P, res.P[k + 2], rtol=1e-12)
    assert np.all(res.P[k + 2, :, 0, 0] > res.P[k - 1, :, 0, 0])  # the uncertainty grows through the hole


def test_an_irregular_step_is_predicted_over_its_own_length(run):
    sc, cfg = run
    sim = electroloc.simulate(sc)
    log = sim.log("four-hemispheres")
    keep = np.sort(np.r_[np.arange(0, 200, 1), np.arange(200, 501, 7)])  # 0.01 s, then 0.07 s steps
    sub = Log(log.sensor, log.channels, log.t[keep], log.V[keep], log.psi_dot[keep], log.y[keep], log.d[keep],
              log.alpha[keep], log.free_values)
    filt = build_filter(cfg, cfg.observers[0], sub)
    # From the true state, a prediction lands on the true state: d(t) = d0 - (V/w)(sin(a0 + w t) - sin a0).
    for k in (10, 205):  # a step of 0.01 s, one of 0.07 s
        state = FilterState.from_arrays(np.array([[sub.d[k], sub.alpha[k]]]), np.eye(2)[None])
        new = filt.predict(state, k)
        assert new.d == pytest.approx(sub.d[k + 1], abs=1e-9) and new.alpha == pytest.approx(sub.alpha[k + 1])
    result = estimate(sub, cfg)
    assert not result.runs["F"].result.diverged.any()


# ----------------------------------------------------------------- input noise
def test_the_input_noise_covariance_is_the_spread_of_the_step_under_input_errors():
    V, w, alpha, dt, sV, sw = 1.5, 0.4, 0.7, 0.1, 0.1, 0.2
    rng = np.random.default_rng(7)
    n = 200_000
    dV, dw = sV * rng.standard_normal(n), sw * rng.standard_normal(n)
    Vs, ws = V + dV, w + dw
    dd, da, _ = rk4_increment(np.full(n, alpha), StepInputs(Vs, Vs, Vs, ws, ws, ws), dt, jacobian=False)
    empirical = np.cov(np.stack([dd, da]))
    q_dd, q_da, q_aa = input_noise_covariance(alpha + 0.5 * w * dt, V, dt, sV, sw)
    # First order in the errors; the spread of the sample covariance is sqrt(2 / n) ~ 0.3 %.
    assert q_dd == pytest.approx(empirical[0, 0], rel=0.02)
    assert q_da == pytest.approx(empirical[0, 1], rel=0.02)
    assert q_aa == pytest.approx(empirical[1, 1], rel=0.02)


@pytest.mark.parametrize("filter_name", ["ekf", "ukf"])
def test_the_prediction_covariance_adds_the_input_noise(run, filter_name):
    sc, cfg = run
    log = electroloc.simulate(sc).log("four-hemispheres")
    base = override(cfg, {"observers[F].filter": filter_name})
    noisy = override(base, {"observers[F].input_noise": {"V": 0.05, "psi_dot": 0.02}})
    assert noisy.observers[0].input_noise == (0.05, 0.02) and base.observers[0].input_noise == (0.0, 0.0)
    state = FilterState.from_arrays(np.array([[2.0, 0.3], [1.5, -1.0]]), np.array([np.eye(2) * 1e-4] * 2))
    k = 40
    p0 = build_filter(base, base.observers[0], log).predict(state, k)
    p1 = build_filter(noisy, noisy.observers[0], log).predict(state, k)
    dt = float(log.t[k + 1] - log.t[k])
    mid = state.alpha + 0.5 * float(log.psi_dot[k:k + 2].mean()) * dt
    q = input_noise_covariance(mid, float(log.V[k:k + 2].mean()), dt, 0.05, 0.02)
    np.testing.assert_allclose(p1.P_dd - p0.P_dd, q[0], rtol=1e-9)
    np.testing.assert_allclose(p1.P_da - p0.P_da, q[1], rtol=1e-9, atol=1e-20)
    np.testing.assert_allclose(p1.P_aa - p0.P_aa, q[2], rtol=1e-9)
    np.testing.assert_array_equal(p1.x, p0.x)


# ------------------------------------------------------------------ detection
def no_run_probability(n: int, k: int, p: float) -> float:
    """P(no k consecutive successes in n Bernoulli(p) trials), by the run-length recursion."""
    state = np.zeros(k)
    state[0] = 1.0  # current run length 0..k-1
    for _ in range(n):
        new = np.zeros(k)
        new[0] = state.sum() * (1 - p)
        new[1:] = state[:-1] * p
        state = new
    return float(state.sum())


@pytest.mark.parametrize("k", [1, 3])
def test_detection_with_persistence_fires_at_the_rate_of_runs_of_k(k):
    rng = np.random.default_rng(11)
    T, N, c = 60, 20_000, 1.0
    p = math.erfc(c / math.sqrt(2))
    measured = 1.0 + 1e-8 * rng.standard_normal((T, N))
    index = detection_index(measured, 1.0, c, "sigma", 1e-8, persistence=k)
    for n in (T // 2, T):
        expected = 1 - no_run_probability(n, k, p)
        got = float(np.mean(index < n))
        assert got == pytest.approx(expected, abs=4 * math.sqrt(expected * (1 - expected) / N))


def test_persistence_detects_at_the_last_of_k_samples_over_the_threshold():
    clean = np.r_[np.zeros(10), np.ones(10)] * 1e-6 + 1.0  # steps over at sample 10
    for k in (1, 2, 5):
        assert int(detection_index(clean, 1.0, 1e-7, "relative", persistence=k)) == 10 + k - 1
    blip = clean.copy()
    blip[12] = 1.0  # one sample back under: the count restarts
    assert int(detection_index(blip, 1.0, 1e-7, "relative", persistence=3)) == 15
    assert int(detection_index(np.ones(5), 1.0, 1e-7, "relative", persistence=2)) == 5  # never: T


def test_a_threshold_near_the_noise_is_reported_with_its_false_alarm_rate(run):
    sc, cfg = run
    log = electroloc.simulate(sc).log("four-hemispheres")
    spec = cfg.observers[0]
    sensor = spec.bound_sensor()
    n = log.n_samples
    near = override(cfg, {"detection": {"mode": "sigma", "threshold": 2.5}})
    (message,) = detection_warnings(near, spec, sensor, n)
    p = math.erfc(2.5 / math.sqrt(2))
    assert "2.5 noise standard deviations" in message and f"probability {p:.2g} per sample" in message
    assert f"probability {1 - (1 - p) ** n:.2g}" in message
    assert "Raise detection.threshold or detection.persistence" in message
    assert detection_warnings(override(cfg, {"detection": {"mode": "sigma", "threshold": 6.0}}), spec, sensor, n) == []
    persistent = override(cfg, {"detection": {"mode": "sigma", "threshold": 2.5, "persistence": 4}})
    assert detection_warnings(persistent, spec, sensor, n) == []
    # The default relative threshold is hundreds of sigmas away: no warning, and estimate carries the warnings.
    assert detection_warnings(cfg, spec, sensor, n) == []
    assert any("noise standard deviations" in w for w in estimate(log, near).warnings)


def test_with_noisy_odometry_the_filter_stays_consistent_only_if_it_models_the_input_noise(tmp_path):
    """Monte Carlo: the average NEES of 40 runs is near its 2 degrees of freedom only with input_noise."""
    from electroloc.montecarlo import monte_carlo

    path = tmp_path / "odometry.yaml"
    path.write_text("""
name: odometry
duration: 2.0
dt: 0.01
seed: 4
state: {d: 2.0, alpha: 0.4}
inputs: {V: 0.3, psi_dot: 0.3}
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}
odometry: {V: {sigma: 0.3}, psi_dot: {sigma: 0.3}}
detection: {mode: sigma, threshold: 5}
observers:
  - {name: modelled, sensor: four-hemispheres, initial_estimates: [[2.0, 0.4]], P0: [1.0e-4, 1.0e-4],
     Q: [1.0e-8, 1.0e-8]}
  - {name: ignored, sensor: four-hemispheres, initial_estimates: [[2.0, 0.4]], P0: [1.0e-4, 1.0e-4],
     Q: [1.0e-8, 1.0e-8], input_noise: {V: 0, psi_dot: 0}}
""")
    sc = electroloc.load_scenario(path)
    assert sc.observers[0].input_noise == (0.3, 0.3)
    study = monte_carlo(electroloc.simulate(sc), 40)
    anees = {}
    for r in study.runs:
        live = r.consistency.runs == 40
        assert live.sum() > 150
        anees[r.spec.name] = float(np.mean(r.consistency.anees[live]))
    assert 1.5 < anees["modelled"] < 2.6
    assert anees["ignored"] > 100


# ------------------------------------------------------- expected false detection
FALSE_DETECTION = """
name: uncalibrated
duration: 3.0
dt: 0.01
seed: 2
state: {d: 3.0, alpha: 0.4}
inputs: {V: 0.5, psi_dot: 0.0}
noise: {I: 1.0e-8}
detection: {mode: relative, threshold: 8.0e-4, persistence: 3}
truth:
  two-spheres: {model: two-spheres, gain: {I: 1.01}}
observers:
  - name: Raw
    sensor: two-spheres
    initial_estimates: [[2.5, 0.1]]
"""


@pytest.mark.parametrize("declared", [False, True])
def test_a_detection_at_the_earliest_sample_names_the_sample_and_is_a_note_when_expected(tmp_path, declared):
    path = tmp_path / "s.yaml"
    path.write_text(FALSE_DETECTION + ("    expect_false_detection: true\n" if declared else ""))
    result = CliRunner().invoke(main, ["observe", str(path), "--out", str(tmp_path / "out"), "--no-figures"])
    assert result.exit_code == 0, result.output
    # A 1 % gain is 12 thresholds: detection latches at sample 2 (t = 0.02 s), the earliest with persistence 3.
    assert "detection at t = 0.02 s" in result.output
    lines = [line for line in result.output.splitlines() if "'detected'" in line]
    assert len(lines) == 1
    assert "at sample 2 (t = 0.02 s), the earliest a detection with persistence 3 can latch" in lines[0]
    assert "first sample" not in lines[0]
    if declared:
        assert lines[0].startswith("note: observer Raw is uncalibrated on purpose (expect_false_detection)")
        assert "warning:" not in result.output
    else:
        assert lines[0].startswith("warning: observer Raw: the wall was 'detected' at sample 2")
        assert "expect_false_detection: true" in lines[0]


def test_an_expected_false_detection_that_does_not_happen_is_a_warning(tmp_path):
    path = tmp_path / "s.yaml"
    calibrated = FALSE_DETECTION.replace("gain: {I: 1.01}", "gain: {I: 1.0}")
    path.write_text(calibrated + "    expect_false_detection: true\n")
    sc = electroloc.load_scenario(path)
    est = observe(electroloc.simulate(sc)).estimations["two-spheres"]
    assert est.notes == ()
    assert len(est.warnings) == 1
    assert est.warnings[0].startswith("observer Raw: declares expect_false_detection, but detection came at sample "
                                      "235 (t = 2.35 s), not at sample 2, the earliest")  # the wall itself


def test_expect_false_detection_is_true_or_false(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(FALSE_DETECTION + "    expect_false_detection: 1\n")
    with pytest.raises(electroloc.ScenarioError, match=r"observers\[0\]\.expect_false_detection: must be true or "
                                                       r"false, got an integer 1"):
        electroloc.load_scenario(path)
    path.write_text(FALSE_DETECTION + "    expect_false_detecton: true\n")
    with pytest.raises(electroloc.ScenarioError, match="did you mean 'expect_false_detection'"):
        electroloc.load_scenario(path)
