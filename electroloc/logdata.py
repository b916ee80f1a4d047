"""The log in memory: a run's samples (:class:`Log`), as read from a file or simulated.

The bottom of the log layer (docs/architecture.md): the plausibility checks
(:mod:`electroloc.plausibility`) take a :class:`Log`, and the log files
(:mod:`electroloc.logs`, which re-exports :class:`Log`) read and write one,
so it imports nothing of the package.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["GAP_FACTOR", "Log"]

#: A step this many times the median step is a gap.
GAP_FACTOR = 5.0


@dataclass(frozen=True)
class Log:
    """A run's log.

    Attributes
    ----------
    sensor : str
        The sensor whose channels the log holds.
    channels : tuple of str
    t : ndarray (T,), s
    V, psi_dot : ndarray (T,) or (T, N)
        The measured inputs (m/s, rad/s); ``(T, N)`` for a batch of Monte
        Carlo runs with their own odometry noise.
    y : ndarray (T, m) or (T, N, m), A
        The channels; NaN where a sample has no measurement.
    d, alpha : ndarray (T,) or None
        The truth, when known (m, rad).
    free_values : ndarray (m,) or None
        The far-field values of the truth (simulated logs), A.
    path : str or None
        The file it was read from.
    meta : mapping
        What made it (for simulated logs: the truth model and its provider).
    sha256 : str or None
        The hex SHA-256 of the bytes read (a log read from a file).
    """

    sensor: str
    channels: tuple[str, ...]
    t: np.ndarray
    V: np.ndarray
    psi_dot: np.ndarray
    y: np.ndarray
    d: np.ndarray | None = None
    alpha: np.ndarray | None = None
    free_values: np.ndarray | None = None
    path: str | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)
    sha256: str | None = None

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def has_truth(self) -> bool:
        return self.d is not None and self.alpha is not None

    @property
    def dts(self) -> np.ndarray:
        """The step lengths (s), shape ``(T - 1,)``."""
        return np.diff(self.t)

    def gaps(self) -> list[tuple[int, float]]:
        """``(index, length)`` of every step over :data:`GAP_FACTOR` times the median step."""
        dts = self.dts
        if dts.size == 0:
            return []
        median = float(np.median(dts))
        return [(int(i), float(dts[i])) for i in np.flatnonzero(dts > GAP_FACTOR * median)]

    def to_frame(self):
        """The log as a DataFrame in the file's column order (a single run only)."""
        import pandas as pd

        if self.y.ndim != 2:
            raise ValueError("a batch log has no single table; select a run first")
        cols: dict[str, Any] = {"t": self.t, "V": self.V, "psi_dot": self.psi_dot}
        cols.update({c: self.y[:, j] for j, c in enumerate(self.channels)})
        if self.has_truth:
            cols.update({"d": self.d, "alpha": self.alpha})
        return pd.DataFrame(cols)
