"""Table II's measures: detection, convergence time and distance, what an estimate converged to.

Every function takes time along axis 0 and works on one run (arrays of
shape ``(T,)``) or a batch (``(T, N)``, one column per run) alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .motion import wrap_angle

#: Labels of :func:`converged_to`.
TRUE, MIRROR, NONE = "true", "mirror", "none"


def detection_index(
    measured: np.ndarray, free_value: float, threshold: float, mode: str, sigma: float = 0.0, persistence: int = 1
) -> np.ndarray:
    """First sample at which the detection channel departs from its free value (Sec. III-B).

    Parameters
    ----------
    measured : ndarray, A
        The measured detection channel, shape ``(T,)`` or ``(T, N)``.
    free_value : float, A
        Its value with no wall in sight (``I_0``).
    threshold : float
        ``relative``: on ``|I - I_0| / |I_0|`` (dimensionless); ``sigma``: on
        ``|I - I_0|`` in units of ``sigma``.
    mode : {"relative", "sigma"}
    sigma : float, A
        The channel's noise standard deviation (``sigma`` mode).
    persistence : int
        Consecutive samples that must be over the threshold; detection is
        at the last of them (the first sample at which it is known). A
        missing (NaN) sample is not over the threshold.

    Returns
    -------
    ndarray of int
        Shape ``measured.shape[1:]``: the detection sample, or ``T`` where
        there is none. Detection latches: the observer runs from this sample
        to the end, whatever the later samples do.

    Raises
    ------
    ValueError
        ``mode`` is unknown, or ``relative`` with ``I_0 = 0``.
    """
    measured = np.asarray(measured, dtype=np.float64)
    over = over_threshold(measured, free_value, threshold, mode, sigma)
    T = measured.shape[0]
    k = int(persistence)
    if k > 1:
        # Run lengths of consecutive exceedances via cumulative sums.
        counts = np.cumsum(over, axis=0, dtype=np.int64)
        # counts k samples earlier (0 before the k-th); [:T], not counts[:-k], for a log shorter than k.
        lagged = np.concatenate([np.zeros((k,) + over.shape[1:], dtype=np.int64), counts], axis=0)[:T]
        over = (counts - lagged) >= k
    return np.where(over.any(axis=0), np.argmax(over, axis=0), T)


def over_threshold(measured: Any, free_value: float, threshold: float, mode: str, sigma: float = 0.0) -> Any:
    """Per sample: the detection channel departs from its free value by more than the threshold.

    The test of :func:`detection_index`, for an array (elementwise) or one
    Python float (an online detector, :class:`DetectionLatch`; the same
    IEEE operations, so the same answer); a missing (NaN) sample is not
    over.

    Raises
    ------
    ValueError
        ``mode`` is unknown, or ``relative`` with ``I_0 = 0``.
    """
    if isinstance(measured, float):  # the same IEEE arithmetic, without numpy's per-call cost
        departure: Any = abs(measured - free_value)
        if departure != departure:
            departure = 0.0
    else:
        with np.errstate(invalid="ignore"):
            departure = np.nan_to_num(np.abs(np.asarray(measured, dtype=np.float64) - free_value), nan=0.0)
    if mode == "relative":
        if free_value == 0:
            raise ValueError("a relative detection threshold needs a non-zero free value of the detection channel")
        return departure / abs(free_value) > threshold
    if mode == "sigma":
        return departure > threshold * sigma
    raise ValueError(f"unknown detection mode '{mode}'; expected relative or sigma")


class DetectionLatch:
    """:func:`detection_index` one sample at a time, with no look-ahead.

    :meth:`push` takes each sample of the detection channel in turn; the
    latch closes at the sample that completes ``persistence`` consecutive
    samples over the threshold (:func:`over_threshold`), the sample
    :func:`detection_index` returns for the same sequence, and stays
    closed. The state is one counter: constant time and memory per sample.
    """

    __slots__ = ("free_value", "threshold", "mode", "sigma", "persistence", "run", "samples", "index")

    def __init__(self, free_value: float, threshold: float, mode: str, sigma: float = 0.0, persistence: int = 1):
        over_threshold(0.0, free_value, threshold, mode, sigma)  # refuse a bad mode now, not at the first sample
        self.free_value, self.threshold, self.mode, self.sigma = free_value, threshold, mode, sigma
        self.persistence = int(persistence)
        self.run = 0  # consecutive samples over the threshold, up to the latest
        self.samples = 0
        self.index: int | None = None  # the detection sample, once latched

    @property
    def latched(self) -> bool:
        return self.index is not None

    def push(self, value: float) -> bool:
        """Take the next sample; True from the detection sample on."""
        k = self.samples
        self.samples = k + 1
        if self.index is not None:
            return True
        if over_threshold(value, self.free_value, self.threshold, self.mode, self.sigma):
            self.run += 1
            if self.run >= self.persistence:
                self.index = k
                return True
        else:
            self.run = 0
        return False


def detection_time(t: np.ndarray, start: Any) -> np.ndarray:
    """Time (s) of the detection sample ``start``; NaN where there was none (``start >= T``)."""
    t = np.asarray(t, dtype=np.float64)
    start = np.asarray(start)
    return np.where(start < len(t), t[np.minimum(start, len(t) - 1)], np.nan)


def in_tolerance(
    d: np.ndarray, alpha: np.ndarray, d_hat: np.ndarray, alpha_hat: np.ndarray, tol_d: float, tol_alpha: float,
    mirror: bool = False,
) -> np.ndarray:
    """Per sample: ``|d_hat - d| <= tol_d`` and ``|wrap(alpha_hat -+ alpha)| <= tol_alpha``.

    ``mirror=True`` compares ``alpha_hat`` with ``-alpha``, the state O_fk,1
    cannot tell from the truth when ``psi_dot = 0``. Arrays broadcast, so the
    truth ``(T,)`` may be given with ``(T, N)`` estimates as ``d[:, None]``.
    """
    target = -np.asarray(alpha) if mirror else np.asarray(alpha)
    return (np.abs(np.asarray(d_hat) - d) <= tol_d) & (np.abs(wrap_angle(np.asarray(alpha_hat) - target)) <= tol_alpha)


def convergence_index(ok: np.ndarray, start: Any) -> np.ndarray:
    """First sample from which ``ok`` holds until the end, counted from ``start`` on.

    Parameters
    ----------
    ok : ndarray of bool, shape (T,) or (T, N)
        Whether the estimate is within tolerance at each sample.
    start : int or ndarray of int
        Detection sample(s); samples before it never count.

    Returns
    -------
    ndarray of int
        Shape ``ok.shape[1:]``; ``T`` where ``ok`` does not hold at the last
        sample (never converged).
    """
    ok = np.asarray(ok, dtype=bool)
    T = ok.shape[0]
    k = np.arange(T).reshape((T,) + (1,) * (ok.ndim - 1))
    ok = ok & (k >= np.asarray(start))
    # Index after the last failing sample: where the tail of successes begins.
    failing = ~ok
    last_fail = np.where(failing.any(axis=0), T - 1 - np.argmax(failing[::-1], axis=0), -1)
    return np.where(ok[-1], last_fail + 1, T)


def convergence_time(t: np.ndarray, start: Any, index: Any) -> np.ndarray:
    """Seconds from detection (sample ``start``) to convergence (sample ``index``); NaN if never."""
    t = np.asarray(t, dtype=np.float64)
    index, start = np.asarray(index), np.asarray(start)
    T = len(t)
    valid = (index < T) & (start < T)
    return np.where(valid, t[np.minimum(index, T - 1)] - t[np.minimum(start, T - 1)], np.nan)


def convergence_distance(d: np.ndarray, index: Any) -> np.ndarray:
    """The true ``d`` (m) at the convergence sample ``index``; NaN if never."""
    d = np.asarray(d, dtype=np.float64)
    index = np.asarray(index)
    return np.where(index < len(d), d[np.minimum(index, len(d) - 1)], np.nan)


def converged_to(ok_true_final: Any, ok_mirror_final: Any) -> np.ndarray:
    """Classify where each run ends: ``true``, ``mirror`` or ``none``.

    Parameters
    ----------
    ok_true_final : bool or ndarray of bool
        At the last sample, the estimate is within tolerance of the truth
        (and the run is active and healthy).
    ok_mirror_final : bool or ndarray of bool
        At the last sample, it is within tolerance of the mirror ``(d, -alpha)``.

    Returns
    -------
    ndarray of str
        ``true`` wins when both hold (``alpha`` near 0 is its own mirror).
    """
    t, m = np.asarray(ok_true_final, dtype=bool), np.asarray(ok_mirror_final, dtype=bool)
    return np.where(t, TRUE, np.where(m, MIRROR, NONE))
