"""Filter consistency over Monte Carlo runs: RMSE, ANEES and ANIS with chi-square bounds.

A filter is *consistent* when its errors are as large as its covariance says.
Over ``N`` independent runs, at each sample:

* the normalised estimation error squared of run ``i`` is
  ``NEES_i = e_i^T P_i^-1 e_i`` with ``e_i = x_hat_i - x_i`` (``alpha``
  wrapped); its average over the runs, ANEES, times ``N`` is chi-square with
  ``N n`` degrees of freedom (``n = 2``) when the filter is consistent;
* the normalised innovation squared of the sample's update, averaged, ANIS,
  times ``N`` is chi-square with ``N m`` degrees of freedom (``m`` channels).

The two-sided 95 % acceptance interval of the average is
``chi2.ppf([0.025, 0.975], N * dof) / N`` (:func:`chi2_bounds`, :func:`chi2_ppf`).
Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and
Navigation* (2001), Sec. 5.4.2.

Only runs that are *live* at a sample count there: detection has latched
(the filter is running) and the run has not diverged (a diverged run is
frozen at its last healthy state and would carry a stale error). The count
of live runs is reported beside every statistic and sets its bounds.

:class:`ConsistencyAccumulator` is a :func:`electroloc.observers.base.run_filter`
callback: it keeps per-sample sums, not trajectories, so memory does not grow
with ``N`` times ``T``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .motion import wrap_angle

#: State dimension, the degrees of freedom of one NEES.
STATE_DIM = 2

__all__ = [
    "ConsistencyAccumulator", "ConsistencySummary", "STATE_DIM", "average_with_bounds", "chi2_bounds", "chi2_ppf",
    "nees", "quantiles_along_last",
]


def quantiles_along_last(values: np.ndarray, probabilities: Sequence[float]) -> np.ndarray:
    """Quantiles over the last axis by linear interpolation (numpy's default method).

    One ``np.partition`` call for every probability and every leading row,
    instead of a full sort per row: the per-sample bands of a 10,000-run
    batch cost a few microseconds per sample more than the sums do.

    Returns
    -------
    ndarray
        Shape ``values.shape[:-1] + (len(probabilities),)``.
    """
    values = np.asarray(values, dtype=np.float64)
    n = values.shape[-1]
    position = np.asarray(probabilities, dtype=np.float64) * (n - 1)
    lower = np.floor(position).astype(np.intp)
    upper = np.minimum(lower + 1, n - 1)
    part = np.partition(values, np.unique(np.concatenate([lower, upper])), axis=-1)
    frac = position - lower
    return part[..., lower] + frac * (part[..., upper] - part[..., lower])


def chi2_ppf(p: Any, dof: Any) -> np.ndarray:
    """Quantile function of the chi-square distribution: ``x`` with ``P(X <= x) = p``.

    The chi-square distribution with ``k`` degrees of freedom is the gamma
    distribution of shape ``k / 2`` and scale 2, so its quantile is twice the
    inverse of the regularised lower incomplete gamma function,
    ``2 gammaincinv(k / 2, p)``: the computation ``scipy.stats.chi2.ppf``
    makes, without importing ``scipy.stats`` (0.4 s, against 0.1 s for
    ``scipy.special``). The tests check the two agree to 1e-12.

    Parameters
    ----------
    p : array_like
        Probabilities in ``[0, 1]``.
    dof : array_like
        Degrees of freedom, ``> 0``.

    Returns
    -------
    ndarray
        Broadcast shape of ``p`` and ``dof``.
    """
    from scipy.special import gammaincinv

    return 2.0 * gammaincinv(0.5 * np.asarray(dof, dtype=np.float64), np.asarray(p, dtype=np.float64))


def chi2_bounds(n_runs: Any, dof: int, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided acceptance interval of an average of ``n_runs`` chi-square(``dof``) values.

    Parameters
    ----------
    n_runs : int or array_like of int
        Number of runs averaged (``N``); where it is 0 the bounds are NaN.
    dof : int
        Degrees of freedom of one value (``n = 2`` for NEES, ``m`` for NIS).
    level : float
        Probability inside the interval (0.95 gives the 2.5 % and 97.5 % points).

    Returns
    -------
    lower, upper : ndarray
        ``chi2.ppf([(1 - level)/2, (1 + level)/2], N * dof) / N``.
    """
    n = np.asarray(n_runs, dtype=np.float64)
    safe = np.where(n > 0, n, 1.0)
    tail = (1.0 - level) / 2.0
    lower = chi2_ppf(tail, safe * dof) / safe
    upper = chi2_ppf(1.0 - tail, safe * dof) / safe
    return np.where(n > 0, lower, np.nan), np.where(n > 0, upper, np.nan)


def nees(err_d: Any, err_alpha: Any, P_dd: Any, P_da: Any, P_aa: Any) -> np.ndarray:
    """``e^T P^-1 e`` for 2-vectors ``e = (err_d, err_alpha)`` (m, rad), elementwise.

    The 2x2 system is solved in closed form, ``P^-1 = adj(P) / det(P)``
    (exact for 2x2; no inverse is formed as a matrix). Non-positive-definite
    ``P`` gives NaN.
    """
    err_d, err_alpha = np.asarray(err_d, dtype=np.float64), np.asarray(err_alpha, dtype=np.float64)
    P_dd, P_da, P_aa = (np.asarray(v, dtype=np.float64) for v in (P_dd, P_da, P_aa))
    det = P_dd * P_aa - P_da * P_da
    quad = P_aa * err_d * err_d - 2.0 * P_da * err_d * err_alpha + P_dd * err_alpha * err_alpha
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((det > 0) & (P_dd > 0), quad / det, np.nan)


def average_with_bounds(total: np.ndarray, count: np.ndarray, dof: int, level: float = 0.95):
    """``total / count`` with its chi-square acceptance interval; NaN where ``count`` is 0."""
    count = np.asarray(count)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.where(count > 0, np.asarray(total, dtype=np.float64) / np.maximum(count, 1), np.nan)
    lower, upper = chi2_bounds(count, dof, level)
    return mean, lower, upper


@dataclass(frozen=True)
class ConsistencySummary:
    """Per-sample statistics over the live runs; every array has shape ``(T,)``.

    Attributes
    ----------
    runs : ndarray of int
        Live runs at each sample (active, not diverged): the ``N`` of the bounds.
    rmse_d, rmse_alpha : ndarray
        Root-mean-square error of ``d`` (m) and of wrapped ``alpha`` (rad).
    err_d_quantiles, err_alpha_quantiles : ndarray, shape (T, q)
        Quantiles of ``|error|`` (m, rad) at :attr:`quantiles`, for bands.
    quantiles : tuple of float
        The probabilities of those quantiles.
    anees, anees_lower, anees_upper : ndarray
        Average NEES (dof 2) and its 95 % chi-square interval.
    anis, anis_lower, anis_upper : ndarray
        Average NIS (dof ``m``) and its 95 % chi-square interval.
    """

    runs: np.ndarray
    rmse_d: np.ndarray
    rmse_alpha: np.ndarray
    err_d_quantiles: np.ndarray
    err_alpha_quantiles: np.ndarray
    quantiles: tuple[float, ...]
    anees: np.ndarray
    anees_lower: np.ndarray
    anees_upper: np.ndarray
    anis: np.ndarray
    anis_lower: np.ndarray
    anis_upper: np.ndarray

    def share_inside(self, which: str = "anees") -> float:
        """Fraction of the samples with live runs whose average lies inside its interval."""
        value = getattr(self, which)
        lower, upper = getattr(self, f"{which}_lower"), getattr(self, f"{which}_upper")
        valid = self.runs > 0
        if not valid.any():
            return float("nan")
        inside = (value[valid] >= lower[valid]) & (value[valid] <= upper[valid])
        return float(inside.mean())


class ConsistencyAccumulator:
    """Collect per-sample error statistics of a batch while :func:`run_filter` runs.

    Pass the instance as ``run_filter(..., callback=acc)``; read
    :meth:`summary` afterwards.

    Parameters
    ----------
    truth_d, truth_alpha : ndarray, shape (T,) or (T, N)
        The true state at every sample (m, rad): one trajectory shared by all
        runs, or one per run.
    n_channels : int
        Measurement channels ``m`` (the NIS degrees of freedom).
    quantiles : sequence of float
        Probabilities of the ``|error|`` quantiles to keep per sample.
    level : float
        Probability inside the chi-square intervals.

    Attributes
    ----------
    final : dict of ndarray
        The last sample's per-run errors ``err_d`` (m) and ``err_alpha``
        (rad, wrapped) and covariance ``P_dd``, ``P_da``, ``P_aa``, each shape
        ``(N,)``, for every run whether live or not.
    """

    def __init__(
        self,
        truth_d: np.ndarray,
        truth_alpha: np.ndarray,
        n_channels: int,
        quantiles: Sequence[float] = (0.05, 0.5, 0.95),
        level: float = 0.95,
    ):
        self.truth_d = np.asarray(truth_d, dtype=np.float64)
        self.truth_alpha = np.asarray(truth_alpha, dtype=np.float64)
        T = self.truth_d.shape[0]
        self.n_channels = int(n_channels)
        self.quantiles = tuple(float(q) for q in quantiles)
        self.level = float(level)
        self.count = np.zeros(T, dtype=np.int64)
        self.sq_d = np.zeros(T)
        self.sq_alpha = np.zeros(T)
        self.nees_sum = np.zeros(T)
        self.nis_sum = np.zeros(T)
        self.q_d = np.full((T, len(self.quantiles)), np.nan)
        self.q_alpha = np.full((T, len(self.quantiles)), np.nan)
        self.final: dict[str, np.ndarray] = {}

    def errors(self, k: int, state) -> tuple[np.ndarray, np.ndarray]:
        """Estimate minus truth at sample ``k``: ``d`` (m) and wrapped ``alpha`` (rad), shape ``(N,)``."""
        err_d = np.atleast_1d(np.asarray(state.d, dtype=np.float64)) - self.truth_d[k]
        err_alpha = wrap_angle(np.atleast_1d(np.asarray(state.alpha, dtype=np.float64)) - self.truth_alpha[k])
        return err_d, err_alpha

    def __call__(self, k: int, state, active: Any, diverged: Any) -> None:
        live = np.atleast_1d(np.asarray(active, dtype=bool) & ~np.asarray(diverged, dtype=bool))
        last = k == self.count.shape[0] - 1
        if not last and not live.any():
            return  # nothing running yet: skip the error computation entirely
        err_d, err_alpha = self.errors(k, state)
        self.add(k, state, np.broadcast_to(live, err_d.shape), err_d, err_alpha)

    def add(self, k: int, state, live: np.ndarray, err_d: np.ndarray, err_alpha: np.ndarray) -> None:
        """Record sample ``k`` from errors already computed (see :meth:`errors`) and the live mask."""
        P_dd, P_da, P_aa, nis = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in state.components()[2:])
        if k == self.count.shape[0] - 1:
            self.final = {"P_dd": P_dd.copy(), "P_da": P_da.copy(), "P_aa": P_aa.copy(),
                          "err_d": err_d.copy(), "err_alpha": err_alpha.copy()}
        n = int(np.count_nonzero(live))
        self.count[k] = n
        if n == 0:
            return
        if n < live.size:
            err_d, err_alpha = err_d[live], err_alpha[live]
            P_dd, P_da, P_aa, nis = P_dd[live], P_da[live], P_aa[live], nis[live]
        # Elementwise square and numpy's pairwise sum, not np.dot: for more
        # than 10,000 runs OpenBLAS's ddot splits the sum over threads, and on
        # a machine whose other cores are busy every sample then waits for
        # one (the study ran 2.2 times slower than linear at N = 50,000).
        self.sq_d[k] = np.sum(err_d * err_d)
        self.sq_alpha[k] = np.sum(err_alpha * err_alpha)
        self.nees_sum[k] = float(np.sum(nees(err_d, err_alpha, P_dd, P_da, P_aa)))
        self.nis_sum[k] = float(np.sum(nis))
        if self.quantiles:
            q = quantiles_along_last(np.abs(np.stack([err_d, err_alpha])), self.quantiles)
            self.q_d[k], self.q_alpha[k] = q[0], q[1]

    def summary(self) -> ConsistencySummary:
        """The per-sample statistics gathered so far."""
        count = self.count
        with np.errstate(divide="ignore", invalid="ignore"):
            rmse_d = np.where(count > 0, np.sqrt(self.sq_d / np.maximum(count, 1)), np.nan)
            rmse_alpha = np.where(count > 0, np.sqrt(self.sq_alpha / np.maximum(count, 1)), np.nan)
        anees, anees_lo, anees_hi = average_with_bounds(self.nees_sum, count, STATE_DIM, self.level)
        anis, anis_lo, anis_hi = average_with_bounds(self.nis_sum, count, self.n_channels, self.level)
        return ConsistencySummary(
            count.copy(), rmse_d, rmse_alpha, self.q_d.copy(), self.q_alpha.copy(), self.quantiles,
            anees, anees_lo, anees_hi, anis, anis_lo, anis_hi,
        )
