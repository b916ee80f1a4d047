"""The posterior Cramer-Rao bound (PCRB) along a true trajectory.

For the discrete model the filters use,

    x_{k+1} = f_k(x_k) + w_k,   w_k ~ N(0, Q dt)
    y_k     = g(x_k) + v_k,     v_k ~ N(0, R)

with ``f_k`` the RK4 step of eq. (8) and ``g`` the sensor plugin's
measurement, the mean-square error of *any* estimator of ``x_k`` is bounded
below by ``J_k^-1``, where the Fisher information ``J_k`` obeys Tichavsky's
recursion (Tichavsky, Muravchik and Nehorai, IEEE Trans. Signal Processing
46(5), 1998):

    J_{k+1} = D22 - D21 (J_k + D11)^-1 D12
    D11 = F_k^T (Q dt)^-1 F_k,   D12 = D21^T = -F_k^T (Q dt)^-1,
    D22 = (Q dt)^-1 + H_{k+1}^T R^-1 H_{k+1},

with ``F_k`` the step's Jacobian (from :func:`electroloc.motion.rk4_increment`)
and ``H`` the sensor's Jacobian. The expectations in the ``D`` terms are
taken at the true trajectory, the usual deterministic-trajectory
approximation; for a linear-Gaussian model the recursion is then exact and
``J_k^-1`` equals the Kalman filter's covariance.

When ``Q`` is singular (the scenario format allows a positive
semi-definite ``Q``), ``(Q dt)^-1`` does not exist; the recursion is then
evaluated in its equivalent covariance form, by the matrix inversion lemma,

    J_{k+1} = (Q dt + F_k J_k^-1 F_k^T)^-1 + H_{k+1}^T R^-1 H_{k+1},

which is the Kalman filter's Riccati recursion in information form. Both
forms are tested against the Kalman filter.

The recursion starts, like the observers, at a detection sample ``start``,
from the prior ``J = P0^-1`` and that sample's measurement, with no
prediction: ``J_start = P0^-1 + H_start^T R^-1 H_start``. Before ``start``
the bound is undefined (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import ElectrolocError
from .motion import StepInputs, rk4_increment
from .sensor import BoundSensor

__all__ = ["PCRB", "measurement_information", "pcrb"]


@dataclass(frozen=True)
class PCRB:
    """The bound at every sample.

    Attributes
    ----------
    J : ndarray, shape (T, 2, 2)
        Fisher information (1/m^2, 1/(m rad), 1/rad^2); NaN before ``start``.
    P : ndarray, shape (T, 2, 2)
        The bound ``J^-1`` on the error covariance (m^2, m rad, rad^2).
    start : int
        The sample the recursion starts at.
    form : str
        ``"information"`` (the D-terms, ``Q`` positive definite) or
        ``"covariance"`` (singular ``Q``); ``"undefined"`` (NaN throughout)
        when the information is infinite, e.g. a channel without noise
        (:func:`electroloc.montecarlo.experiment_bound`).
    """

    J: np.ndarray
    P: np.ndarray
    start: int
    form: str

    @property
    def sqrt_d(self) -> np.ndarray:
        """``sqrt(P_dd)`` (m): the bound on the RMSE of ``d``."""
        return np.sqrt(self.P[:, 0, 0])

    @property
    def sqrt_alpha(self) -> np.ndarray:
        """``sqrt(P_aa)`` (rad): the bound on the RMSE of ``alpha``."""
        return np.sqrt(self.P[:, 1, 1])


def measurement_information(sensor: BoundSensor, d: np.ndarray, alpha: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``H^T R^-1 H`` at every state ``(d, alpha)``: shape ``(T, 2, 2)``.

    ``R = C C^T`` is factored once and ``H`` whitened by a triangular solve,
    ``H~ = C^-1 H``, so the information is ``H~^T H~``, symmetric positive
    semi-definite by construction.
    """
    _, H = sensor.measure_and_jacobian(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
    T, m = H.shape[0], H.shape[1]
    chol = np.linalg.cholesky(np.asarray(R, dtype=np.float64))
    # Solve for all samples at once: (m, T*2) right-hand sides.
    Hw = scipy.linalg.solve_triangular(chol, H.transpose(1, 0, 2).reshape(m, T * 2), lower=True)
    Hw = Hw.reshape(m, T, 2).transpose(1, 0, 2)
    return np.einsum("tji,tjk->tik", Hw, Hw)


def pcrb(
    sensor: BoundSensor,
    d: np.ndarray,
    alpha: np.ndarray,
    steps: StepInputs,
    dt: float,
    Q: np.ndarray,
    R: np.ndarray,
    P0: np.ndarray,
    start: int = 0,
) -> PCRB:
    """The PCRB along the true trajectory ``(d, alpha)`` (Tichavsky's recursion).

    Parameters
    ----------
    sensor : BoundSensor
        Measurement model with its parameters fixed.
    d, alpha : ndarray, shape (T,)
        The true state at every sample (m, rad).
    steps : StepInputs
        The inputs of the ``T - 1`` steps.
    dt : float or ndarray (T - 1,), s
        Sample period, or every step's length.
    Q : ndarray (2, 2)
        Process-noise intensity (per s); ``Q * dt`` per step.
    R : ndarray (m, m)
        Measurement-noise covariance (A^2), positive definite.
    P0 : ndarray (2, 2)
        Prior covariance at ``start`` (positive definite).
    start : int
        First sample with a measurement update (the detection sample); a
        value ``>= T`` gives a bound that is NaN throughout.

    Returns
    -------
    PCRB

    Raises
    ------
    ElectrolocError
        ``P0`` is not positive definite.
    """
    d = np.asarray(d, dtype=np.float64)
    alpha = np.asarray(alpha, dtype=np.float64)
    T = d.shape[0]
    J = np.full((T, 2, 2), np.nan)
    P = np.full((T, 2, 2), np.nan)
    Q = np.asarray(Q, dtype=np.float64)
    Q = 0.5 * (Q + Q.T)
    dts = np.broadcast_to(np.asarray(dt, dtype=np.float64), (max(T - 1, 0),))
    P0 = np.asarray(P0, dtype=np.float64)
    if P0.shape != (2, 2) or not np.allclose(P0, P0.T) or np.linalg.eigvalsh(0.5 * (P0 + P0.T)).min() <= 0:
        raise ElectrolocError("PCRB: P0 must be a symmetric positive definite 2x2 matrix")
    info0 = np.linalg.solve(P0, np.eye(2))
    # A Q that is numerically singular would make (Q dt)^-1 meaningless.
    eig = np.linalg.eigvalsh(Q)
    information_form = eig.min() > 1e-12 * max(eig.max(), np.finfo(float).tiny)
    form = "information" if information_form else "covariance"
    start = int(start)
    if start >= T:
        return PCRB(J, P, start, form)

    Im = measurement_information(sensor, d[start:], alpha[start:], R)
    _, _, slope = rk4_increment(alpha[:-1], steps, dts)
    slope = np.broadcast_to(slope, (T - 1,))
    eye = np.eye(2)
    if information_form:
        Qinv_unit = np.linalg.solve(Q, eye)

    Jk = info0 + Im[0]
    J[start] = 0.5 * (Jk + Jk.T)
    for k in range(start, T - 1):
        F = np.array([[1.0, slope[k]], [0.0, 1.0]])
        Qdt = Q * dts[k]
        if information_form:
            Qinv = Qinv_unit / dts[k]
            D11 = F.T @ Qinv @ F
            D12 = -F.T @ Qinv
            D22 = Qinv + Im[k + 1 - start]
            Jk = D22 - D12.T @ np.linalg.solve(Jk + D11, D12)
        else:
            predicted = Qdt + F @ np.linalg.solve(Jk, F.T)
            Jk = np.linalg.solve(predicted, eye) + Im[k + 1 - start]
        Jk = 0.5 * (Jk + Jk.T)
        J[k + 1] = Jk
    P[start:] = np.linalg.solve(J[start:], np.broadcast_to(eye, (T - start, 2, 2)))
    P[start:] = 0.5 * (P[start:] + P[start:].transpose(0, 2, 1))
    return PCRB(J, P, start, form)
