"""The continuous-discrete extended Kalman filter of O_fk,1 and O_fk,2 (Sec. III).

Prediction integrates eq. (8) with the known inputs by the same classical
RK4 step the simulator uses (:func:`electroloc.motion.rk4_increment`), and
propagates the covariance with that step's Jacobian
``F = [[1, dDelta_d/dalpha], [0, 1]]``: ``P <- F P F^T + Q dt``.

Each RK4 stage angle is ``alpha + c_i``, with ``c_i`` fixed by the inputs
alone, so by the angle-addition formulas the increment at any ``alpha`` is

    Delta_d(alpha)   =  Delta_d(0) cos(alpha) + Delta_d'(0) sin(alpha)
    Delta_d'(alpha)  = -Delta_d(0) sin(alpha) + Delta_d'(0) cos(alpha)

``rk4_increment`` is therefore evaluated once, at ``alpha = 0``, for every
step of the scenario; each prediction then costs two trigonometric calls.
This is the same RK4 step, not an approximation of it.

The update uses the sensor plugin's derived Jacobian ``H``. With the state
only 2-dimensional, it is written in the state space: with the measurements
whitened by ``R = C C^T`` (``H~ = C^-1 H``, ``nu~ = C^-1 nu``), ``A =
H~^T H~``, ``b = H~^T nu~`` and ``M = I + P A``,

    K nu    = M^-1 P b                   (the correction)
    I - K H = M^-1
    P+      = M^-1 (P + P A P) M^-T      (Joseph form: (I-KH) P (I-KH)^T + K R K^T)
    NIS     = nu~^T nu~ - b^T (K nu)     (nu^T S^-1 nu, by the Woodbury identity)

so the only system solved is the 2x2 one in ``M``, in closed form. This
equals the textbook update with ``S = H P H^T + R`` and ``solve`` (the
tests check it to 1e-10), but costs the same for any number of channels and
a few dozen elementwise operations per sample. ``P+`` is a congruence of
the positive semi-definite ``P + P A P``, so it stays symmetric positive
semi-definite whatever the rounding of the gain, which is the point of
Joseph's form.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import scipy.linalg

from ..motion import rk4_increment
from .base import BatchFilter, FilterProblem, FilterState, wrap_angle

__all__ = ["EKF"]


class EKF(BatchFilter):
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
        n_steps = np.asarray(problem.steps.V0).size
        dd0, dalpha, f0 = rk4_increment(np.zeros(n_steps), problem.steps, problem.dt)
        # Python lists: indexing them with an int is ~10x cheaper than numpy.
        self._dd0 = dd0.tolist()
        self._f0 = f0.tolist()
        self._dalpha = np.broadcast_to(dalpha, (n_steps,)).tolist()
        Qdt = np.asarray(problem.Q, dtype=np.float64) * problem.dt
        self._q = (float(Qdt[0, 0]), float(0.5 * (Qdt[0, 1] + Qdt[1, 0])), float(Qdt[1, 1]))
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
        q00, q01, q11 = self._q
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
        a00 = a01 = a11 = b0 = b1 = nn = 0.0
        for row in self._whiten:
            wn = wd = wa = 0.0
            for j, w in row:
                wn = wn + w * nu[j]
                wd = wd + w * out[m + 2 * j]
                wa = wa + w * out[m + 2 * j + 1]
            a00 = a00 + wd * wd
            a01 = a01 + wd * wa
            a11 = a11 + wa * wa
            b0 = b0 + wd * wn
            b1 = b1 + wa * wn
            nn = nn + wn * wn
        p00, p01, p11 = state.P_dd, state.P_da, state.P_aa
        # M = I + P A, and its closed-form solve.
        m00 = 1.0 + p00 * a00 + p01 * a01
        m01 = p00 * a01 + p01 * a11
        m10 = p01 * a00 + p11 * a01
        m11 = 1.0 + p01 * a01 + p11 * a11
        det = m00 * m11 - m01 * m10
        g00, g01, g10, g11 = m11 / det, -m01 / det, -m10 / det, m00 / det
        pb0 = p00 * b0 + p01 * b1
        pb1 = p01 * b0 + p11 * b1
        dx0 = g00 * pb0 + g01 * pb1
        dx1 = g10 * pb0 + g11 * pb1
        # Z = P + P A P (symmetric), then P+ = G Z G^T.
        t00 = p00 * a00 + p01 * a01  # (P A)
        t01 = p00 * a01 + p01 * a11
        t10 = p01 * a00 + p11 * a01
        t11 = p01 * a01 + p11 * a11
        z00 = p00 + t00 * p00 + t01 * p01
        z01 = p01 + t00 * p01 + t01 * p11
        z11 = p11 + t10 * p01 + t11 * p11
        u00 = g00 * z00 + g01 * z01  # (G Z)
        u01 = g00 * z01 + g01 * z11
        u10 = g10 * z00 + g11 * z01
        u11 = g10 * z01 + g11 * z11
        alpha = wrap_angle(state.alpha + dx1)
        return FilterState(
            self.project(state.d + dx0, alpha),
            alpha,
            u00 * g00 + u01 * g01,
            u00 * g10 + u01 * g11,
            u10 * g10 + u11 * g11,
            nn - (b0 * dx0 + b1 * dx1),
        )
