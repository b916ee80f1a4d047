"""What a sweep measures per cell, observer and initial estimate, from the runs' own results.

A task returns, for its chunk of runs, one small record per run
(:data:`PER_RUN`: where the run ended, its convergence and detection times,
its final errors and NEES, a few flags), about 70 bytes a run. A unit's
chunks are put back in run order and every statistic is computed once, from
all its runs together (:func:`unit_metrics`). So

* the quantiles of the convergence time are exact (numpy's linear
  interpolation over every converged run), not merged sketches, and
* every sum runs over the same array in the same order whatever the
  chunking, so the results are byte-identical however the runs were split.

The statistics are those of :func:`electroloc.montecarlo.table2_mc`, per
cell: the shares by where runs ended, convergence-time quantiles over the
runs that converged to the truth, the final RMSE over the runs live at the
last sample with the PCRB and the efficiency, the final ANEES with its 95 %
chi-square interval, and the false-detection rate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .. import metrics as table_metrics

__all__ = ["CONVERGENCE_QUANTILES", "METRICS", "PER_RUN", "chunk_record", "unit_metrics"]

#: Per-run fields a task returns, with their dtypes.
PER_RUN = {
    "converged_to": np.int8,  # 0 truth, 1 mirror, 2 neither
    "convergence_time": np.float64,
    "detection_time": np.float64,
    "false_detection": np.bool_,
    "diverged": np.bool_,
    "final_d_err": np.float64,
    "final_alpha_err": np.float64,
    "final_nees": np.float64,
}
_CODES = {table_metrics.TRUE: 0, table_metrics.MIRROR: 1, table_metrics.NONE: 2}

#: Probabilities of the convergence-time quantiles.
CONVERGENCE_QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)

#: Every statistic of a (cell, observer, start): name -> (unit, meaning). The order is the table's.
METRICS: dict[str, tuple[str, str]] = {
    "runs": ("1", "Monte Carlo runs"),
    "share_true": ("1", "fraction of the runs that ended within the tolerances of the truth"),
    "share_mirror": ("1", "fraction that ended at the mirror (d, -alpha)"),
    "share_none": ("1", "fraction that ended at neither (diverged runs included)"),
    "share_diverged": ("1", "fraction whose covariance failed its health check"),
    "share_detected": ("1", "fraction in which detection fired at all"),
    "share_false_detection": ("1", "fraction in which detection fired where the noise-free departure was under half "
                                   "the threshold (noise did most of the crossing)"),
    "detection_time_median": ("s", "median detection time over the runs that detected"),
    "converged": ("1", "runs that converged to the truth"),
    "convergence_time_q05": ("s", "5 % quantile of the convergence time (from detection), over the runs that "
                                  "converged to the truth"),
    "convergence_time_q25": ("s", "25 % quantile of the convergence time"),
    "convergence_time_median": ("s", "median convergence time"),
    "convergence_time_q75": ("s", "75 % quantile of the convergence time"),
    "convergence_time_q95": ("s", "95 % quantile of the convergence time"),
    "live_final": ("1", "runs live (detected, not diverged) at the last sample"),
    "rmse_d_final": ("m", "RMSE of d at the last sample, over the live runs"),
    "rmse_alpha_final": ("rad", "RMSE of the wrapped alpha error at the last sample, over the live runs"),
    "pcrb_d_final": ("m", "square root of the posterior Cramer-Rao bound on d at the last sample"),
    "pcrb_alpha_final": ("rad", "square root of the posterior Cramer-Rao bound on alpha at the last sample"),
    "efficiency_d": ("1", "rmse_d_final / pcrb_d_final (1 is the best any estimator can do)"),
    "efficiency_alpha": ("1", "rmse_alpha_final / pcrb_alpha_final"),
    "anees_final": ("1", "average NEES at the last sample over the live runs"),
    "anees_lower": ("1", "lower end of its two-sided 95 % chi-square interval"),
    "anees_upper": ("1", "upper end of that interval"),
}


def chunk_record(run) -> dict[str, np.ndarray]:
    """The per-run fields (:data:`PER_RUN`) of one :class:`~electroloc.montecarlo.MonteCarloRun` batch."""
    p = run.per_run
    codes = np.vectorize(_CODES.__getitem__, otypes=[np.int8])(p["converged_to"]) if len(p["converged_to"]) else \
        np.zeros(0, np.int8)
    out = {"converged_to": codes}
    for name, dtype in PER_RUN.items():
        if name != "converged_to":
            out[name] = np.asarray(p[name]).astype(dtype)
    return out


def unit_metrics(chunks: Sequence[Mapping[str, np.ndarray]], pcrb_d: float, pcrb_alpha: float) -> dict[str, Any]:
    """Every statistic of :data:`METRICS` for one (cell, observer, start), from its chunks in run order.

    Parameters
    ----------
    chunks : sequence of mapping
        :func:`chunk_record` of each chunk, in the order of their runs.
    pcrb_d, pcrb_alpha : float, m and rad
        The PCRB's square roots at the last sample.

    Returns
    -------
    dict
        Floats (NaN where a statistic has no runs to stand on) and ints.
    """
    runs = {name: np.concatenate([np.asarray(c[name]) for c in chunks]) for name in PER_RUN}
    n = len(runs["converged_to"])
    to = runs["converged_to"]
    conv = runs["convergence_time"][to == 0]
    conv = conv[np.isfinite(conv)]
    detected = np.isfinite(runs["detection_time"])
    live = detected & ~runs["diverged"]
    n_live = int(np.count_nonzero(live))
    out: dict[str, Any] = {"runs": n}
    for label, code in (("true", 0), ("mirror", 1), ("none", 2)):
        out[f"share_{label}"] = float(np.count_nonzero(to == code)) / n
    out["share_diverged"] = float(np.count_nonzero(runs["diverged"])) / n
    out["share_detected"] = float(np.count_nonzero(detected)) / n
    out["share_false_detection"] = float(np.count_nonzero(runs["false_detection"])) / n
    out["detection_time_median"] = float(np.median(runs["detection_time"][detected])) if detected.any() else np.nan
    out["converged"] = int(conv.size)
    q = np.quantile(conv, CONVERGENCE_QUANTILES) if conv.size else np.full(len(CONVERGENCE_QUANTILES), np.nan)
    for label, value in zip(("q05", "q25", "median", "q75", "q95"), q):
        out[f"convergence_time_{label}"] = float(value)
    out["live_final"] = n_live
    if n_live:
        err_d, err_a = runs["final_d_err"][live], runs["final_alpha_err"][live]
        rmse_d = float(np.sqrt(np.dot(err_d, err_d) / n_live))
        rmse_a = float(np.sqrt(np.dot(err_a, err_a) / n_live))
        anees = float(np.sum(runs["final_nees"][live]) / n_live)
    else:
        rmse_d = rmse_a = anees = np.nan
    from ..consistency import STATE_DIM, chi2_bounds

    lower, upper = chi2_bounds(n_live, STATE_DIM)
    out.update(rmse_d_final=rmse_d, rmse_alpha_final=rmse_a, pcrb_d_final=float(pcrb_d),
               pcrb_alpha_final=float(pcrb_alpha))
    with np.errstate(divide="ignore", invalid="ignore"):
        out["efficiency_d"] = float(np.float64(rmse_d) / np.float64(pcrb_d))
        out["efficiency_alpha"] = float(np.float64(rmse_a) / np.float64(pcrb_alpha))
    out.update(anees_final=anees, anees_lower=float(lower), anees_upper=float(upper))
    return out
