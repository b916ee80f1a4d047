"""The continuous-discrete extended Kalman filter of O_fk,1 and O_fk,2 (Sec. III).

Prediction integrates eq. (8) with the measured inputs by the same classical
RK4 step the simulator uses (:func:`electroloc.motion.rk4_increment`), and
propagates the covariance with that step's Jacobian
``F = [[1, dDelta_d/dalpha], [0, 1]]``: ``P <- F P F^T + Q dt + G S G^T``,
the last term the inputs' measurement noise
(:func:`electroloc.observers.base.input_noise_covariance`). Steps may have
different lengths (irregular sampling) and, in a Monte Carlo batch, every
run may have its own measured inputs.

Each RK4 stage angle is ``alpha + c_i``, with ``c_i`` fixed by the inputs
alone, so by the angle-addition formulas the increment at any ``alpha`` is

    Delta_d(alpha)   =  Delta_d(0) cos(alpha) + Delta_d'(0) sin(alpha)
    Delta_d'(alpha)  = -Delta_d(0) sin(alpha) + Delta_d'(0) cos(alpha)

``rk4_increment`` is therefore evaluated once, at ``alpha = 0``, for every
step of the scenario; each prediction then costs two trigonometric calls.
This is the same RK4 step, not an approximation of it.

The update uses the sensor plugin's derived Jacobian ``H``. The
measurements are whitened, ``R = C C^T``, ``h_j`` the rows of ``C^-1 H`` and
``nu~ = C^-1 nu``, so that the channels are independent with unit variance
and can be absorbed one after the other, all linearised at the prior
estimate; that is exactly the batch update. For one channel, with
``u = P h``, ``s = 1 + h^T u`` (its innovation variance) and ``k = u / s``,
the Joseph form ``(I - k h^T) P (I - k h^T)^T + k k^T`` equals, entry by
entry,

    P+ = ( P + det(P) [[h1^2, -h0 h1], [-h0 h1, h0^2]] ) / s,    det(P+) = det(P) / s

(expand ``P - u u^T / s`` and collect). Written this way no entry is the
small difference of two large numbers, which the textbook expression is
when the noise is small (``s >> 1``); the diagonal entries and ``det`` stay
positive, so ``P+`` stays positive definite whatever the rounding, which is
the point of Joseph's form. The NIS is the sum over channels of ``r^2 / s``
for the innovations ``r`` left after the channels before (the innovations
decomposition of ``nu^T S^-1 nu``). There is no matrix to solve or invert:
each channel costs a few dozen elementwise operations, for one run or many.
The tests check this against the textbook update (``S``, ``solve``, Joseph)
to 1e-10, and against a 50-digit reference at small noise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.linalg

from .base import FilterProblem, FilterState, RK4Filter, input_noise_covariance, wrap_angle

__all__ = ["EKF"]


class EKF(RK4Filter):
    """Continuous-discrete EKF on batches of runs (entry point ``ekf``).

    Parameters
    ----------
    problem : FilterProblem
        Sensor, sample period, the steps' inputs, ``Q`` (intensity, per s)
        and ``R`` (A^2).
    options : mapping, optional
        ``domain_margin`` (m, default 0.01): see :meth:`BatchFilter.project`.
    """

    def __init__(self, problem: FilterProblem, options: Mapping[str, Any] | None = None):
        super().__init__(problem, options)
        R = np.asarray(problem.R, dtype=np.float64)
        m = len(self.sensor.channels)
        chol = np.linalg.cholesky(R)
        W = scipy.linalg.solve_triangular(chol, np.eye(m), lower=True)
        # The whitening C^-1 as its non-zero entries per row: a diagonal R
        # (the usual case) then costs one multiplication per channel.
        self._whiten = [[(j, float(W[i, j])) for j in range(i + 1) if W[i, j] != 0.0] for i in range(m)]
        self._angular = [j for j, a in enumerate(self.sensor.angular) if a]
        self._m = m

    # ------------------------------------------------------------------ predict
    def predict(self, state: FilterState, k: int) -> FilterState:
        """Propagate the batch over step ``k`` (from sample ``k`` to ``k + 1``)."""
        dd0, f0 = self._dd0[k], self._f0[k]
        if state.scalar:
            c, s = math.cos(state.alpha), math.sin(state.alpha)
        else:
            c, s = np.cos(state.alpha), np.sin(state.alpha)
        f = f0 * c - dd0 * s
        alpha = wrap_angle(state.alpha + self._dalpha[k])
        d = self.project(state.d + dd0 * c + f0 * s, alpha)
        q00, q01, q11 = self._q[k]
        sigma_V, sigma_w = self._input_noise
        if sigma_V or sigma_w:
            dt = self._dts[k]
            u00, u01, u11 = input_noise_covariance(state.alpha + 0.5 * self._wh[k] * dt, self._Vh[k], dt,
                                                   sigma_V, sigma_w)
            q00, q01, q11 = q00 + u00, q01 + u01, q11 + u11
        p00, p01, p11 = state.P_dd, state.P_da, state.P_aa
        return FilterState(
            d,
            alpha,
            p00 + f * (2.0 * p01 + f * p11) + q00,
            p01 + f * p11 + q01,
            p11 + q11,
            state.nis,
        )

    # ------------------------------------------------------------------- update
    def update(self, state: FilterState, y: list) -> FilterState:
        """Correct the batch with one sample ``y`` (a list of ``m`` channel values, A)."""
        m = self._m
        if state.scalar:
            out = self.sensor.fused_scalar(state.d, state.alpha)
        else:
            out = self.sensor.fused(state.d, state.alpha)
        nu = [y[j] - out[j] for j in range(m)]
        for j in self._angular:
            nu[j] = wrap_angle(nu[j])
        p00, p01, p11 = state.P_dd, state.P_da, state.P_aa
        det = p00 * p11 - p01 * p01
        dx0 = dx1 = nis = 0.0
        # The whitened channels are independent with unit variance, so they
        # are absorbed one at a time, all linearised at the prior estimate:
        # exactly the batch update, with no matrix to solve.
        for row in self._whiten:
            wn = h0 = h1 = 0.0
            for j, w in row:
                wn = wn + w * nu[j]
                h0 = h0 + w * out[m + 2 * j]
                h1 = h1 + w * out[m + 2 * j + 1]
            r = wn - (h0 * dx0 + h1 * dx1)  # innovation left after the channels before
            u0 = p00 * h0 + p01 * h1  # P h
            u1 = p01 * h0 + p11 * h1
            s = 1.0 + h0 * u0 + h1 * u1  # the channel's innovation variance
            g = r / s
            dx0 = dx0 + u0 * g
            dx1 = dx1 + u1 * g
            nis = nis + r * g
            # Joseph form (I - k h^T) P (I - k h^T)^T + k k^T, k = P h / s,
            # written without cancellation (see the module docstring).
            p00, p01, p11 = (p00 + det * h1 * h1) / s, (p01 - det * h0 * h1) / s, (p11 + det * h0 * h0) / s
            det = det / s
        alpha = wrap_angle(state.alpha + dx1)
        return FilterState(self.project(state.d + dx0, alpha), alpha, p00, p01, p11, nis)
