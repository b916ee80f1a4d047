"""The UKF observer plugin: exact on linear problems, angles on the circle, batches, options."""

from __future__ import annotations

import math

import numpy as np
import pytest

import _linear
from electroloc.observers.base import run_filter, wrap_angle
from electroloc.observers.ukf import UKF, circular_mean
from electroloc.plugins import load_observer

DT = 0.05
T = 200
Q = np.array([[0.02, 0.004], [0.004, 0.01]])
R = np.array([[0.04, 0.01], [0.01, 0.09]])
P0 = np.array([[0.5, 0.05], [0.05, 0.2]])


def _compare_with_kalman(sensor_cls, truth0, psi_dot, options=None, start=0):
    rng = np.random.default_rng(7)
    truth, y = _linear.simulate(rng, 1, T, DT, truth0, Q, R, sensor_cls.H, psi_dot)
    y = y[:, 0, :]
    if sensor_cls.angular_channels:
        y[:, 1] = wrap_angle(y[:, 1])  # an angle sensor reports wrapped angles
    x0 = np.array(truth0) + np.array([0.4, -0.3])
    filt = UKF(_linear.problem(sensor_cls, T, DT, Q, R, psi_dot=psi_dot), options)
    res = run_filter(filt, y, x0[None], P0, np.array([start]))
    angular = [i for i, c in enumerate(sensor_cls.channels) if c in sensor_cls.angular_channels]
    x_kf, P_kf = _linear.kalman(y, x0, P0, Q, R, sensor_cls.H, DT, psi_dot, angular=angular, start=start)
    return res, x_kf, P_kf


@pytest.mark.parametrize("options", [None, {"alpha": 0.5, "beta": 2.0, "kappa": 0.0},
                                     {"alpha": 1.0, "beta": 0.0, "kappa": 3.0}])
def test_ukf_equals_the_kalman_filter_on_a_linear_problem(options):
    res, x_kf, P_kf = _compare_with_kalman(_linear.LinearSensor, [4.0, -0.2], 0.05, options, start=11)
    assert not res.diverged.any()
    np.testing.assert_allclose(res.x[:, 0, 0], x_kf[:, 0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.x[:, 0, 1], x_kf[:, 1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.P[:, 0], P_kf, rtol=1e-10, atol=1e-14)


def test_ukf_handles_alpha_across_pi_in_means_and_residuals():
    # alpha starts near pi and crosses it; the angle channel's measurements are wrapped.
    res, x_kf, P_kf = _compare_with_kalman(_linear.AngleSensor, [4.0, math.pi - 0.15], 0.3)
    assert np.ptp(res.x[:, 0, 1]) > math.pi  # the estimate did wrap
    np.testing.assert_allclose(wrap_angle(res.x[:, 0, 1] - x_kf[:, 1]), 0.0, atol=1e-10)
    np.testing.assert_allclose(res.x[:, 0, 0], x_kf[:, 0], rtol=1e-10)
    np.testing.assert_allclose(res.P[:, 0], P_kf, rtol=1e-10, atol=1e-14)


def test_circular_mean_across_pi():
    angles = np.array([math.pi - 0.1, -math.pi + 0.1, math.pi - 0.3, -math.pi + 0.3, math.pi])
    w = np.array([0.2, 0.2, 0.2, 0.2, 0.2])
    assert abs(wrap_angle(circular_mean(angles, w) - math.pi)) < 1e-12


@pytest.mark.slow
def test_batch_run_i_equals_single_run_on_the_paper_sensor(paper_scenario):
    from electroloc.observe import build_filter, detection_start
    from electroloc.scenario import load_scenario
    from electroloc.simulate import simulate

    sc = load_scenario(paper_scenario("diagonal"))
    sim = simulate(sc)
    spec = next(o for o in sc.observers if o.sensor == "four-hemispheres")
    filt = build_filter(sc, spec)
    filt = UKF(filt.problem)
    y = sim.measurements[spec.sensor].noisy
    start = detection_start(sc, spec, y)
    x0 = np.array([[2.5, 0.1], [2.5, -0.1], [2.2, 1.0]])
    batch = run_filter(filt, y, x0, spec.matrix("P0"), np.full(3, start[0]))
    for i in range(3):
        single = run_filter(filt, y, x0[i:i + 1], spec.matrix("P0"), start)
        np.testing.assert_allclose(batch.x[:, i], single.x[:, 0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(batch.P[:, i], single.P[:, 0], rtol=1e-12, atol=1e-18)
    assert batch.active[-1].all() and not batch.diverged.any()


def test_ukf_is_registered_as_an_observer_plugin():
    assert load_observer("ukf") is UKF


@pytest.mark.parametrize("options, message", [
    ({"alpha": 0.0}, "alpha: "), ({"alpha": 1.5}, "alpha: "), ({"beta": -1.0}, "beta: "),
    ({"kappa": -2.0}, "kappa: "), ({"lambda": 1.0}, "unknown option 'lambda'"), ({"alpha": "big"}, "alpha: "),
])
def test_ukf_rejects_bad_sigma_point_options(options, message):
    with pytest.raises(ValueError, match=message):
        UKF.check_options(options)


def test_ukf_default_options_are_documented_values():
    assert UKF.check_options({}) == {"domain_margin": 0.01, "alpha": 1.0, "beta": 2.0, "kappa": 1.0}
