"""Logs: the one table through which truth and belief meet, simulated or recorded.

A log is what a robot records: the sample times ``t`` (s), the inputs as the
robot measured them, ``V`` (m/s) and ``psi_dot`` (rad/s), and the channels
of one sensor (A); optionally the truth ``d`` (m) and ``alpha`` (rad), from a
motion-capture system or from a simulation. ``electroloc simulate`` writes
its measurements in this format (``log-<sensor>.csv``) and
``electroloc estimate`` reads it, so a simulated run and a recorded one go
through the same path. The format and its rules are in ``docs/logs.md``.

Rules, enforced by :func:`read_log` (every violation is a one-line
:class:`~electroloc.errors.ScenarioError` naming the file, the line and the
column):

* columns ``t``, ``V``, ``psi_dot``, then the sensor's channels; ``d`` and
  ``alpha`` optional, together; other columns are refused (a misspelt
  channel must not be ignored);
* ``t`` strictly increasing (a repeated or decreasing time is refused);
  sampling may be irregular, and a gap (a step over 5 times the median) is
  reported and predicted through;
* every ``t``, ``V`` and ``psi_dot`` a finite number; a channel cell may be
  empty or ``nan`` (no measurement: the filters predict through that
  sample without an update);
* the detection channel's typical value must be within a factor 30 of the
  model's free value: a column in mA instead of A (1000 times off) gets an
  error saying so.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ScenarioError

__all__ = ["LOG_VERSION", "Log", "check_scale", "describe", "log_header", "read_log", "write_log"]

LOG_VERSION = 1
#: The largest log file read.
MAX_LOG_BYTES = 2 * 2**30
#: A step this many times the median step is a gap.
GAP_FACTOR = 5.0
_HEADER = re.compile(r"^#\s*electroloc log\b(.*)$")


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


def log_header(log: Log) -> str:
    """The comment line a simulated log starts with: its sensor, what made it and the truth's free values."""
    parts = [f"v{LOG_VERSION}", f"sensor={log.sensor}"]
    for key in ("truth_model", "distribution", "version"):
        if key in log.meta:
            parts.append(f"{key}={log.meta[key]}")
    if log.free_values is not None:
        parts.append("free=" + ",".join(f"{c}:{v:.17g}" for c, v in zip(log.channels, log.free_values)))
    return "# electroloc log " + " ".join(parts)


def write_log(log: Log, path_stem: str | Path, table_format: str = "csv") -> Path:
    """Write a single-run log as ``<path_stem>.csv`` (first line the :func:`log_header` comment) or ``.parquet``
    (the header in the schema's metadata)."""
    from .outputs import write_table

    return write_table(log.to_frame(), path_stem, table_format, comment=log_header(log))


def _parse_header(line: str) -> dict[str, Any]:
    m = _HEADER.match(line.strip())
    if not m:
        return {}
    out: dict[str, Any] = {}
    for part in m.group(1).split():
        if "=" in part:
            k, v = part.split("=", 1)
            out[k] = v
        elif re.fullmatch(r"v\d+", part):
            out["_version"] = part
    return out


def read_log(path: str | Path, sensor: str, channels: Sequence[str], free_value: float | None = None,
             detection: str | None = None) -> Log:
    """Read and validate a log file for a sensor with ``channels``.

    Parameters
    ----------
    path : path
        A CSV file (or Parquet, ``.parquet``) in the log format.
    sensor : str
        The sensor whose channels the observers read (a simulated log's
        header names the sensor it was made for; any sensor with these
        channels may read it).
    channels : sequence of str
        The sensor's channels; every one must be a column.
    free_value : float, optional
        The model's far-field value of the ``detection`` channel (A), for the
        unit check.
    detection : str, optional
        The detection channel.

    Raises
    ------
    ScenarioError
        One line naming the file, the line and the column.
    """
    file = str(path)
    p = Path(path)
    try:
        size = p.stat().st_size
    except FileNotFoundError:
        raise ScenarioError(file, None, "log file not found") from None
    except (OSError, ValueError) as exc:
        raise ScenarioError(file, None, f"cannot read the log: {getattr(exc, 'strerror', None) or exc}") from None
    if not p.is_file():
        raise ScenarioError(file, None, "is not a file")
    if size > MAX_LOG_BYTES:
        raise ScenarioError(file, None, f"the log is {size / 2**30:.1f} GiB; at most {MAX_LOG_BYTES // 2**30} GiB")
    header: dict[str, Any] = {}
    skip = 0
    if p.suffix.lower() == ".parquet":
        table, header = _read_parquet(p, file)
    else:
        try:
            with open(p, encoding="utf-8") as fh:
                first = fh.readline()
        except (OSError, UnicodeDecodeError):
            raise ScenarioError(file, None, "is not a UTF-8 text (CSV) file") from None
        if first.startswith("#"):
            header = _parse_header(first)
            skip = 1
        import pandas as pd

        try:
            table = pd.read_csv(p, dtype=str, keep_default_na=False, skiprows=skip, skipinitialspace=True)
        except pd.errors.ParserError as exc:
            # "Expected 4 fields in line 3, saw 5": pandas counts the file's lines.
            m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
            if m:
                raise ScenarioError(file, f"line {m.group(2)}",
                                    f"has {m.group(3)} fields; the header has {m.group(1)}") from None
            raise ScenarioError(file, None, "cannot read it as a CSV table with a header line") from None
        except Exception:  # noqa: BLE001 - never echo the content
            raise ScenarioError(file, None, "cannot read it as a CSV table with a header line") from None
    version = str(header.get("v", header.get("version_tag", "")))
    if header and header.get("_version") not in (None, f"v{LOG_VERSION}"):
        raise ScenarioError(file, "header", f"log format {header['_version'][:10]} is not the one this electroloc "
                                            f"reads (v{LOG_VERSION})")
    del version
    columns = [str(c).strip() for c in table.columns]
    if skip or p.suffix.lower() != ".parquet":
        with open(p, encoding="utf-8") as fh:
            for _ in range(skip):
                fh.readline()
            raw_header = [c.strip() for c in fh.readline().rstrip("\n").split(",")]
        if len(set(raw_header)) != len(raw_header):
            twice = next(c for c in raw_header if raw_header.count(c) > 1)
            raise ScenarioError(file, f"column {twice[:30]}", "is named twice in the header")
    allowed = ["t", "V", "psi_dot", *channels, "d", "alpha"]
    for i, c in enumerate(columns):
        if c not in allowed:
            name = c if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,30}", c) else f"number {i + 1}"
            raise ScenarioError(file, f"column {name}", f"is not a column of a '{sensor}' log; expected t, V, "
                                                        f"psi_dot, {', '.join(channels)} and optionally d, alpha")
    for c in ("t", "V", "psi_dot", *channels):
        if c not in columns:
            raise ScenarioError(file, f"column {c}", f"missing; a '{sensor}' log needs t, V, psi_dot, "
                                                     f"{', '.join(channels)}")
    if ("d" in columns) != ("alpha" in columns):
        raise ScenarioError(file, "column d" if "d" not in columns else "column alpha",
                            "missing: the truth columns d and alpha go together")
    first_line = skip + 2  # file line of the first data row, when no blank line precedes it

    def line_of(i: int) -> str:
        """Where data row ``i`` is (called once, for the error): its file line (pandas skips blank lines, a
        message must not), or in a Parquet table its row, from 1."""
        if p.suffix.lower() == ".parquet":
            return f"row {i + 1}"
        rows = -2  # the header line becomes row -1
        with open(p, encoding="utf-8") as fh:
            for number, text in enumerate(fh, start=1):
                if number > skip and text.strip():
                    rows += 1
                    if rows == i:
                        return f"line {number}"
        return f"line {first_line + i}"

    n = len(table)
    if n < 2:
        raise ScenarioError(file, None, "needs at least two rows of samples")

    def column(c: str, allow_nan: bool) -> np.ndarray:
        raw = table.iloc[:, columns.index(c)].astype(str).str.strip()
        empty = ((raw == "") | (raw.str.lower() == "nan")).to_numpy()
        values = parse_floats(raw.where(~empty, "nan").to_numpy(dtype=object))
        if empty.any() and not allow_nan:
            i = int(np.flatnonzero(empty)[0])
            raise ScenarioError(file, f"{line_of(i)}, column {c}",
                                "is empty or NaN; t, V, psi_dot and the truth columns d, alpha must be finite "
                                "numbers (only a channel may be missing)")
        bad = (np.isnan(values) & ~empty) | np.isinf(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = "must be finite" if np.isinf(values[i]) else "is not a number"
            raise ScenarioError(file, f"{line_of(i)}, column {c}", what)
        return values

    t = column("t", False)
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        what = "repeats the time before it" if steps[i - 1] == 0 else "goes back in time"
        raise ScenarioError(file, f"{line_of(i)}, column t", f"{what} (t = {t[i]:g} s after {t[i - 1]:g} s); "
                                                                     "times must be strictly increasing")
    V = column("V", False)
    w = column("psi_dot", False)
    if np.abs(V).max() > 100 or np.abs(w).max() > 100:
        c = "V" if np.abs(V).max() > 100 else "psi_dot"
        i = int(np.argmax(np.abs(V if c == "V" else w) > 100))
        raise ScenarioError(file, f"{line_of(i)}, column {c}", "exceeds 100 (m/s or rad/s); check its unit")
    y = np.stack([column(c, True) for c in channels], axis=-1)
    if np.isnan(y).all():
        raise ScenarioError(file, None, "has no measurement: every channel cell is empty")
    d = alpha = None
    if "d" in columns:
        d, alpha = column("d", False), column("alpha", False)
    free = None
    if "free" in header:
        try:
            pairs = dict(item.split(":", 1) for item in header["free"].split(","))
            free = np.array([float(pairs[c]) for c in channels])
        except (KeyError, ValueError):
            raise ScenarioError(file, "header", "the free values in the header line are malformed") from None
    log = Log(sensor, tuple(channels), t, V, w, y, d, alpha, free, file,
              {k: v for k, v in header.items() if k in ("truth_model", "distribution", "version")})
    if free_value is not None and detection is not None:
        check_scale(log, detection, free_value)
    return log


def parse_floats(cells: np.ndarray) -> np.ndarray:
    """Numbers from text cells, correctly rounded (so a float written with every digit reads back exactly);
    NaN where a cell is not a number.

    ``pandas.to_numeric`` is not used: before pandas 2.1 its parser drops digits
    past the 16th (a Parquet log read back 1e-14 off). Python's ``float`` is
    exact; it also takes ``1_000`` and non-ASCII digits, which a log must not
    contain, so such a cell counts as not a number.
    """
    try:
        if all(c.isascii() and "_" not in c for c in cells):
            return cells.astype(np.float64)
    except (ValueError, TypeError):
        pass

    def one(c: str) -> float:
        if "_" in c or not c.isascii():  # float() also reads '١٢٣' (Arabic-Indic digits) as 123
            return math.nan
        try:
            return float(c)
        except ValueError:
            return math.nan

    return np.array([one(c) for c in cells], dtype=np.float64)


def _read_parquet(p: Path, file: str):
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ScenarioError(file, None, "reading Parquet needs pyarrow: pip install \"electroloc[parquet]\"") from None
    try:
        table = pq.read_table(p)
    except Exception:  # noqa: BLE001
        raise ScenarioError(file, None, "cannot read it as a Parquet table") from None
    meta = table.schema.metadata or {}
    header = _parse_header(meta.get(b"electroloc", b"").decode("utf-8", "replace"))
    frame = table.to_pandas()
    # A null cell is a missing value, like an empty CSV cell (not the text "None").
    frame = frame.astype(object).where(frame.notna(), "").astype(str)
    return frame, header


def check_scale(log: Log, detection: str, free_value: float) -> None:
    """Refuse a detection channel whose typical value is far from the model's free value (a unit error).

    Raises
    ------
    ScenarioError
        The median is more than 30 times off; the message gives the factor
        and, near 1000, says "mA instead of A".
    """
    if free_value == 0:
        return
    j = log.channels.index(detection)
    values = log.y[..., j]
    values = values[np.isfinite(values)]
    if values.size == 0:
        return
    median = float(np.median(np.abs(values)))
    ratio = median / abs(free_value)
    if 1 / 30 <= ratio <= 30:
        return
    hint = ""
    for factor, unit in ((1e3, "mA"), (1e6, "uA"), (1e9, "nA"), (1e-3, "kA")):
        if 0.3 * factor <= ratio <= 3 * factor:
            hint = f": is the column in {unit} instead of A? convert it to A"
            break
    raise ScenarioError(log.path, f"column {detection}",
                        f"its typical value ({median:.3g}) is {ratio:.3g} times the model's free value "
                        f"({free_value:.3g} A){hint or '; check the unit (A) and the sensor parameters'}")


def describe(log: Log) -> str:
    """One line: samples, span, rate, gaps, missing values."""
    dts = log.dts
    nan = int(np.isnan(log.y).any(axis=-1).sum()) if log.y.ndim == 2 else 0
    gaps = log.gaps()
    return (f"{log.n_samples} samples over {log.t[-1] - log.t[0]:.4g} s (median step {np.median(dts):.4g} s"
            f"{', irregular' if np.ptp(dts) > 1e-9 * np.median(dts) else ''}), {len(gaps)} gap(s), "
            f"{nan} sample(s) without a measurement" + ("" if not log.has_truth else ", with truth"))

