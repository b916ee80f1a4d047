"""ANEES / ANIS / RMSE over Monte Carlo runs (electroloc.consistency)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import _linear
from electroloc.consistency import ConsistencyAccumulator, chi2_bounds, chi2_ppf, nees, quantiles_along_last
from electroloc.observers.base import run_filter
from electroloc.observers.ekf import EKF


def test_chi2_bounds_match_closed_form_for_two_dof():
    # chi-square with 2 dof is exponential with mean 2: ppf(p) = -2 ln(1 - p).
    lower, upper = chi2_bounds(1, 2)
    assert lower == pytest.approx(-2 * math.log(0.975), rel=1e-12)
    assert upper == pytest.approx(-2 * math.log(0.025), rel=1e-12)


@pytest.mark.slow
def test_chi2_ppf_equals_scipy_stats_to_1e_12():
    # The bounds' degrees of freedom run from 2 (one run, NEES) to 3e5
    # (10^5 runs of a 3-channel NIS); scipy.stats is the reference here only.
    from scipy.stats import chi2

    dof = np.array([1, 2, 3, 4, 6, 10, 33, 200, 2000, 20000, 200000, 300000], dtype=np.float64)
    p = np.array([1e-6, 0.001, 0.025, 0.1, 0.5, 0.9, 0.975, 0.999, 1 - 1e-6])
    got = chi2_ppf(p[:, None], dof[None, :])
    expected = chi2.ppf(p[:, None], dof[None, :])
    assert got.shape == (len(p), len(dof))
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)


def test_chi2_ppf_inverts_the_cdf_of_the_exponential_case():
    # 2 dof: P(X <= x) = 1 - exp(-x / 2), a closed form independent of scipy.
    p = np.linspace(0.01, 0.99, 25)
    np.testing.assert_allclose(chi2_ppf(p, 2), -2.0 * np.log1p(-p), rtol=1e-12)


def test_consistency_does_not_import_scipy_stats():
    import subprocess
    import sys

    code = ("import sys; from electroloc.consistency import chi2_bounds; chi2_bounds([1, 10], 2); "
            "print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_chi2_bounds_shrink_towards_dof_and_are_nan_without_runs():
    lower, upper = chi2_bounds(np.array([0, 10, 1000, 100000]), 3)
    assert np.isnan(lower[0]) and np.isnan(upper[0])
    width = upper[1:] - lower[1:]
    assert np.all(np.diff(width) < 0)
    assert lower[-1] < 3 < upper[-1] and upper[-1] - lower[-1] < 0.05


def test_nees_equals_solve():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((50, 2, 2))
    P = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(2)
    e = rng.standard_normal((50, 2))
    expected = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])
    got = nees(e[:, 0], e[:, 1], P[:, 0, 0], P[:, 0, 1], P[:, 1, 1])
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def _linear_monte_carlo(R_scale: float, Q_scale: float, N: int = 200, T: int = 300):
    """The EKF on a linear-Gaussian problem, N runs; the filter's R and Q scaled by the given factors."""
    rng = np.random.default_rng(12345)
    # alpha stays far from +-pi: the linear channels are not periodic in alpha as the wrapped state is.
    dt, psi_dot = 0.1, 0.02
    Q = np.array([[0.02, 0.005], [0.005, 0.01]])
    R = np.array([[0.04, 0.01], [0.01, 0.09]])
    P0 = np.diag([0.25, 0.04])
    truth0 = np.array([5.0, -0.3])
    truth, y = _linear.simulate(rng, N, T, dt, truth0, Q, R, _linear.LinearSensor.H, psi_dot)
    # Initial errors drawn from the prior, as consistency requires.
    x0 = truth0 + rng.standard_normal((N, 2)) @ np.linalg.cholesky(P0).T
    filt = EKF(_linear.problem(_linear.LinearSensor, T, dt, Q * Q_scale, R * R_scale, psi_dot=psi_dot))
    acc = ConsistencyAccumulator(truth[..., 0], truth[..., 1], n_channels=2)
    run_filter(filt, y, x0, P0, np.zeros(N, dtype=int), callback=acc, keep=False)
    return acc.summary()


def test_anees_of_a_correctly_tuned_linear_filter_lies_inside_its_bounds():
    s = _linear_monte_carlo(1.0, 1.0)
    assert np.all(s.runs == 200)
    # Each sample's average is inside its 95 % interval with probability 0.95;
    # the samples are correlated, so allow a generous margin on the share.
    assert 0.88 <= s.share_inside("anees") <= 1.0
    assert 0.88 <= s.share_inside("anis") <= 1.0
    assert np.mean(s.anees) == pytest.approx(2.0, abs=0.15)
    assert np.mean(s.anis) == pytest.approx(2.0, abs=0.15)


def test_anees_of_an_over_confident_filter_lies_outside_its_bounds():
    # The filter believes the measurement and process noise 10 times smaller in variance.
    s = _linear_monte_carlo(0.1, 0.1)
    assert s.share_inside("anees") < 0.05
    assert np.median(s.anees / s.anees_upper) > 2.0
    assert s.share_inside("anis") < 0.05


def test_rmse_wraps_alpha_and_counts_only_live_runs():
    class State:
        def __init__(self, *c):
            self.c = c
            self.d, self.alpha = c[0], c[1]

        def components(self):
            return self.c

    acc = ConsistencyAccumulator(np.array([1.0]), np.array([math.pi - 0.1]), n_channels=1, quantiles=(0.5,))
    d = np.array([1.3, 0.9, 50.0])
    alpha = np.array([-math.pi + 0.1, math.pi - 0.2, 0.0])  # errors +0.2 (across pi), -0.1; run 2 diverged
    one = np.ones(3)
    acc(0, State(d, alpha, one, 0 * one, one, np.array([1.0, 3.0, 1e9])), np.ones(3, bool),
        np.array([False, False, True]))
    s = acc.summary()
    assert s.runs[0] == 2
    assert s.rmse_d[0] == pytest.approx(math.sqrt((0.3**2 + 0.1**2) / 2), rel=1e-12)
    assert s.rmse_alpha[0] == pytest.approx(math.sqrt((0.2**2 + 0.1**2) / 2), rel=1e-9)
    assert s.anis[0] == pytest.approx(2.0)
    assert s.anees[0] == pytest.approx((0.3**2 + 0.2**2 + 0.1**2 + 0.1**2) / 2, rel=1e-9)


def test_quantiles_along_last_match_numpy():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 1000):
        values = rng.standard_normal((2, n))
        q = (0.05, 0.5, 0.95)
        np.testing.assert_allclose(quantiles_along_last(values, q), np.quantile(values, q, axis=-1).T, rtol=1e-12)


