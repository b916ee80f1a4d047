"""The posterior Cramer-Rao bound (electroloc.pcrb) against the Kalman filter's covariance."""

from __future__ import annotations

import numpy as np
import pytest

import _linear
from electroloc.errors import ElectrolocError
from electroloc.pcrb import measurement_information, pcrb

DT = 0.05
T = 120
R = np.array([[0.04, 0.01], [0.01, 0.09]])
P0 = np.array([[0.5, 0.1], [0.1, 0.3]])


def _rk4_slope(alpha, V, psi_dot, dt):
    """d(Delta d)/d(alpha) of one classical RK4 step of eq. (8) with constant inputs, written out here.

    Stages at alpha, alpha + dt w/2 (twice) and alpha + dt w:
    Delta d = -dt/6 V [cos a + 4 cos(a + dt w/2) + cos(a + dt w)].
    """
    return dt / 6 * V * (np.sin(alpha) + 4 * np.sin(alpha + dt * psi_dot / 2) + np.sin(alpha + dt * psi_dot))


@pytest.mark.parametrize("Q", [np.array([[0.02, 0.005], [0.005, 0.01]]), np.zeros((2, 2))], ids=["Q>0", "Q=0"])
@pytest.mark.parametrize("V, psi_dot", [(0.0, 0.3), (1.0, 0.4)], ids=["static", "moving"])
@pytest.mark.parametrize("start", [0, 17])
def test_pcrb_equals_kalman_covariance_on_a_linear_gaussian_problem(Q, V, psi_dot, start):
    alpha = 0.2 + psi_dot * DT * np.arange(T)
    d = 3.0 - 0.01 * np.arange(T)  # the bound does not depend on d for linear channels
    sensor = _linear.LinearSensor().bind(_linear.PARAMS)
    steps = _linear.steps(T - 1, V, psi_dot)
    bound = pcrb(sensor, d, alpha, steps, DT, Q, R, P0, start=start)
    assert bound.form == ("information" if Q.any() else "covariance")

    F = np.tile(np.eye(2), (T - 1, 1, 1))
    F[:, 0, 1] = _rk4_slope(alpha[:-1], V, psi_dot, DT)
    _, P_kf = _linear.kalman(np.zeros((T, 2)), [3.0, 0.2], P0, Q, R, _linear.LinearSensor.H, DT, psi_dot, F=F,
                             start=start)
    assert np.all(np.isnan(bound.P[:start]))
    np.testing.assert_allclose(bound.P[start:], P_kf[start:], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(bound.sqrt_d[start:], np.sqrt(P_kf[start:, 0, 0]), rtol=1e-10)


def test_measurement_information_is_HtRinvH():
    sensor = _linear.LinearSensor().bind(_linear.PARAMS)
    info = measurement_information(sensor, np.array([1.0, 2.0]), np.array([0.1, -0.4]), R)
    H = _linear.LinearSensor.H
    np.testing.assert_allclose(info, np.broadcast_to(H.T @ np.linalg.solve(R, H), (2, 2, 2)), rtol=1e-12)


def test_pcrb_never_started_is_nan_and_bad_prior_is_an_error():
    sensor = _linear.LinearSensor().bind(_linear.PARAMS)
    d, alpha = np.full(5, 3.0), np.zeros(5)
    steps = _linear.steps(4)
    assert np.all(np.isnan(pcrb(sensor, d, alpha, steps, DT, np.eye(2), R, P0, start=5).P))
    with pytest.raises(ElectrolocError, match="P0"):
        pcrb(sensor, d, alpha, steps, DT, np.eye(2), R, np.diag([1.0, -1.0]))
