"""The unscented Kalman filter on batches of runs (entry point ``ukf``).

The same continuous-discrete problem as :mod:`electroloc.observers.ekf`,
with the unscented transform in place of the Jacobians: the mean and
covariance are carried through eq. (8) and through the sensor by ``2n + 1 =
5`` sigma points (Julier and Uhlmann, Proc. IEEE 92(3), 2004; the scaled
parameters of Wan and van der Merwe, 2000). For a state of dimension
``n = 2`` and the options ``alpha``, ``beta``, ``kappa``:

    lambda = alpha^2 (n + kappa) - n
    X_0 = x,   X_{1,2} = x + columns of sqrt((n + lambda) P),   X_{3,4} = x - those
    Wm_0 = lambda / (n + lambda),   Wc_0 = Wm_0 + 1 - alpha^2 + beta
    Wm_i = Wc_i = 1 / (2 (n + lambda)),   i = 1..4

``sqrt`` is the lower Cholesky factor, in closed form for 2x2.

Angles. ``alpha`` (the state's angle, not the option) lives on the circle:

* a mean of angles is the *circular* mean ``atan2(sum W sin, sum W cos)``,
  for the predicted state and for any angular measurement channel; for a set
  symmetric about its centre (every predicted set here, since ``alpha``
  advances by the input alone) it is that centre exactly;
* every deviation from a mean, and the innovation of an angular channel, is
  wrapped into ``(-pi, pi]``.

Update. With ``dY_i`` the sigma points' measurement deviations and ``dX_i``
their state deviations, ``S = sum Wc dY dY^T + R``, ``C = sum Wc dX dY^T``,
and the gain ``K = C S^-1``. ``S = L L^T`` is factored by an elementwise
Cholesky (``m <= 3`` channels: a few array operations, no per-run LAPACK
call) and only forward substitutions are made: with ``c_r = L^-1 C[r]`` and
``n~ = L^-1 nu``,

    x+   = x + [c_0 . n~, c_1 . n~]
    P+   = P - [[c_0 . c_0, c_0 . c_1], [c_1 . c_0, c_1 . c_1]]   (= P - K S K^T)
    NIS  = n~ . n~

There is no measurement Jacobian, so Joseph's form has no ``I - K H`` to
use; with the statistically linearised ``H = C^T P^-1`` and its linearisation
error in ``R`` it reduces to the same ``P - K S K^T`` algebraically. The
result is symmetrised by construction (three stored entries) and checked for
positive definiteness every step by :func:`~electroloc.observers.base.run_filter`.

For a linear model the unscented transform is exact and the filter equals the
Kalman filter (tested to 1e-10).

Sigma points outside the sensor's validity domain (a sphere at or inside
the wall, where the model is singular) are evaluated at their projection
into the domain, :meth:`~electroloc.observers.base.BatchFilter.project`;
the state deviations keep the unprojected points.

Single runs (``N = 1``, Python floats) go through the same numpy code on
one-element arrays, so a single run and run ``i`` of a batch perform the
same arithmetic; only the EKF has a separate ``math`` fast path.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .base import FilterProblem, FilterState, RK4Filter, input_noise_covariance, wrap_angle

__all__ = ["UKF"]

N_STATE = 2
N_SIGMA = 2 * N_STATE + 1


def weighted_sum(weights: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``sum_i weights[i] * values[i]`` over axis 0, added in index order.

    Written out rather than as a BLAS dot product: BLAS picks its kernel (and
    so its rounding) by array size, and run ``i`` of a batch must compute
    exactly what a single run does.
    """
    total = weights[0] * values[0]
    for i in range(1, len(weights)):
        total = total + weights[i] * values[i]
    return total


def circular_mean(angles: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted circular mean over axis 0 (rad, in ``(-pi, pi]``).

    Where the weighted resultant vanishes (points spread evenly round the
    circle) the mean is undefined; the first (central) point is returned
    there instead.
    """
    s = weighted_sum(weights, np.sin(angles))
    c = weighted_sum(weights, np.cos(angles))
    return np.where(np.hypot(s, c) > 1e-12, np.arctan2(s, c), wrap_angle(angles[0]))


class UKF(RK4Filter):
    """Continuous-discrete unscented Kalman filter on batches of runs (entry point ``ukf``).

    Parameters
    ----------
    problem : FilterProblem
        Sensor, sample period, the steps' inputs, ``Q`` (intensity, per s)
        and ``R`` (A^2).
    options : mapping, optional
        ``domain_margin`` (m, default 0.01): see :meth:`BatchFilter.project`.
        ``alpha`` (default 1, in ``[1e-4, 1]``, Wan and van der Merwe's
        range): the sigma points' spread. ``beta`` (default 2, in
        ``[0, 1000]``): prior knowledge of the distribution; 2 is optimal
        for a Gaussian. ``kappa`` (default 1, in ``(-2, 1000]``): secondary
        scaling; with ``alpha = 1``, ``n + kappa = 3`` matches the Gaussian's
        fourth moment (Julier and Uhlmann) and keeps every weight positive.
        A small ``alpha`` makes the central weight large and negative
        (``1 - 1 / (alpha^2 (n + kappa))``): runs whose covariance then
        loses positive definiteness are flagged as diverged.
    """

    #: Documented ranges of the options (inclusive unless noted in check_options).
    ALPHA_RANGE = (1e-4, 1.0)
    BETA_MAX = 1000.0
    KAPPA_MAX = 1000.0

    OPTIONS = {"domain_margin": 0.01, "alpha": 1.0, "beta": 2.0, "kappa": 1.0}

    @classmethod
    def check_options(cls, options: dict) -> dict:
        """Validate and complete the options (see the class docstring).

        Raises
        ------
        ValueError
            An unknown option or a bad value, the message starting with its name.
        """
        out = super().check_options(options)
        lo, hi = cls.ALPHA_RANGE
        if not lo <= out["alpha"] <= hi:
            raise ValueError(f"alpha: the sigma-point spread must lie in [{lo:g}, {hi:g}], got {out['alpha']:g}")
        if not 0.0 <= out["beta"] <= cls.BETA_MAX:
            raise ValueError(f"beta: must be in [0, {cls.BETA_MAX:g}], got {out['beta']:g}")
        if not (N_STATE + out["kappa"] > 0.0 and out["kappa"] <= cls.KAPPA_MAX):
            raise ValueError(f"kappa: must be > -{N_STATE} (so that n + kappa > 0) and <= {cls.KAPPA_MAX:g}, "
                             f"got {out['kappa']:g}")
        return out

    def __init__(self, problem: FilterProblem, options: Mapping[str, Any] | None = None):
        super().__init__(problem, options)
        a, b, kappa = self.options["alpha"], self.options["beta"], self.options["kappa"]
        # n + lambda = alpha^2 (n + kappa), computed as such: as N_STATE + lambda
        # it cancels to 0 for a small alpha (lambda rounds to -n).
        self._scale = a * a * (N_STATE + kappa)
        lam = self._scale - N_STATE
        w = 1.0 / (2.0 * self._scale)
        self._wm = np.array([lam / self._scale] + [w] * (N_SIGMA - 1))
        self._wc = np.array([lam / self._scale + 1.0 - a * a + b] + [w] * (N_SIGMA - 1))
        R = np.asarray(problem.R, dtype=np.float64)
        self._R = [[float(0.5 * (R[i, j] + R[j, i])) for j in range(len(R))] for i in range(len(R))]
        self._angular = tuple(self.sensor.angular)
        self._m = len(self.sensor.channels)

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _arrays(state: FilterState) -> tuple:
        """The state's components as 1-D arrays (a single run becomes one element)."""
        return tuple(np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in state.components()[:5])

    @staticmethod
    def _state(scalar: bool, d, alpha, P_dd, P_da, P_aa, nis) -> FilterState:
        if scalar:
            return FilterState(*(float(v[0]) for v in (d, alpha, P_dd, P_da, P_aa, nis)))
        return FilterState(d, alpha, P_dd, P_da, P_aa, nis)

    def _sigma(self, d, alpha, P_dd, P_da, P_aa) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sigma points ``(D, A)`` and their offsets ``(oD, oA)``, each shape ``(5, N)``.

        A covariance that is not positive definite gives NaN points, which
        the health check then flags.
        """
        c = self._scale
        with np.errstate(invalid="ignore", divide="ignore"):
            l00 = np.sqrt(c * P_dd)
            l10 = c * P_da / l00
            l11 = np.sqrt(c * P_aa - l10 * l10)
        zero = np.zeros_like(l00)
        oD = np.stack([zero, l00, zero, -l00, zero])
        oA = np.stack([zero, l10, l11, -l10, -l11])
        return d + oD, alpha + oA, oD, oA

    # ----------------------------------------------------------------- predict
    def predict(self, state: FilterState, k: int) -> FilterState:
        """Propagate the batch over step ``k`` (from sample ``k`` to ``k + 1``)."""
        scalar = state.scalar
        d, alpha, P_dd, P_da, P_aa = self._arrays(state)
        D, A, _, _ = self._sigma(d, alpha, P_dd, P_da, P_aa)
        D = D + self._dd0[k] * np.cos(A) + self._f0[k] * np.sin(A)
        A = A + self._dalpha[k]
        d_mean = weighted_sum(self._wm, D)
        a_mean = circular_mean(A, self._wm)
        dD = D - d_mean
        dA = wrap_angle(A - a_mean)
        wc = self._wc
        q00, q01, q11 = self._q[k]
        sigma_V, sigma_w = self._input_noise
        if sigma_V or sigma_w:
            h = self._dts[k]
            u00, u01, u11 = input_noise_covariance(alpha + 0.5 * np.asarray(self._wh[k]) * h, self._Vh[k], h,
                                                   sigma_V, sigma_w)
            q00, q01, q11 = q00 + u00, q01 + u01, q11 + u11
        P_dd = weighted_sum(wc, dD * dD) + q00
        P_da = weighted_sum(wc, dD * dA) + q01
        P_aa = weighted_sum(wc, dA * dA) + q11
        nis = np.atleast_1d(np.asarray(state.nis, dtype=np.float64))
        return self._state(scalar, self.project(d_mean, a_mean), a_mean, P_dd, P_da, P_aa, nis)

    # ------------------------------------------------------------------ update
    def update(self, state: FilterState, y: list) -> FilterState:
        """Correct the batch with one sample ``y`` (a list of ``m`` channel values, A)."""
        scalar = state.scalar
        m = self._m
        d, alpha, P_dd, P_da, P_aa = self._arrays(state)
        D, A, oD, oA = self._sigma(d, alpha, P_dd, P_da, P_aa)
        out = self.sensor.fused(self.project(D, A), A)
        shape = D.shape
        dY, nu = [], []
        for j in range(m):
            Yj = np.broadcast_to(np.asarray(out[j], dtype=np.float64), shape)
            yj = np.asarray(y[j], dtype=np.float64)
            if self._angular[j]:
                mean = circular_mean(Yj, self._wm)
                dY.append(wrap_angle(Yj - mean))
                nu.append(wrap_angle(yj - mean))
            else:
                mean = weighted_sum(self._wm, Yj)
                dY.append(Yj - mean)
                nu.append(yj - mean)
        wc = self._wc
        # S and C entries, each an (N,) array: S[j][l], C[r][j] with r over (d, alpha).
        S = [[weighted_sum(wc, dY[j] * dY[l]) + self._R[j][l] for l in range(j + 1)] for j in range(m)]
        C = [[weighted_sum(wc, o * dY[j]) for j in range(m)] for o in (oD, oA)]
        # Elementwise Cholesky S = L L^T, then forward substitution of C's rows and nu.
        L: list[list[Any]] = [[None] * m for _ in range(m)]
        with np.errstate(invalid="ignore", divide="ignore"):
            for j in range(m):
                diag = S[j][j] - sum(L[j][i] * L[j][i] for i in range(j))
                L[j][j] = np.sqrt(diag)
                for r in range(j + 1, m):
                    L[r][j] = (S[r][j] - sum(L[r][i] * L[j][i] for i in range(j))) / L[j][j]

            def forward(b: list) -> list:
                z: list[Any] = []
                for j in range(m):
                    z.append((b[j] - sum(L[j][i] * z[i] for i in range(j))) / L[j][j])
                return z

            c0, c1, zn = forward(C[0]), forward(C[1]), forward(nu)
        dot = lambda u, v: sum(a * b for a, b in zip(u, v))  # noqa: E731
        alpha_new = wrap_angle(alpha + dot(c1, zn))
        d_new = self.project(d + dot(c0, zn), alpha_new)
        return self._state(
            scalar, d_new, alpha_new,
            P_dd - dot(c0, c0), P_da - dot(c0, c1), P_aa - dot(c1, c1),
            np.broadcast_to(dot(zn, zn), d.shape),
        )
