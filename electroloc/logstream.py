"""Logs as a stream: a log read one line at a time, for ``electroloc track``.

The format is the one :func:`electroloc.logs.read_log` reads
(``docs/logs.md``), electroloc's own or a lab's as an observer
configuration's ``log:`` block describes it (column names, units, a units
row, a comment character, the delimiter, ``missing:`` texts, ISO 8601
times). Here the rows arrive one by one, from a pipe or a file being
appended to, so each is read alone (:class:`LogRowReader`), by the very
functions ``read_log`` reads a whole file's columns with
(:func:`~electroloc.logs.column_index` for the header,
:func:`~electroloc.logs.cell_values` for a row's cells,
:func:`~electroloc.logs.iso_timestamp` for ISO times, the units-row and
time-order rules); a bad row is an error naming its line, and the caller
decides whether the stream goes on.

The plausibility checks of :data:`~electroloc.plausibility.PLAUSIBILITY`
are made as ``read_log`` makes them, in streaming form: those that judge a
sample alone on every row (:func:`~electroloc.plausibility.check_samples`),
those that judge samples together once, on the first
:data:`WINDOW_SAMPLES` rows or first second of data
(:class:`PlausibilityWindow`).

Before the header the rules are ``read_log``'s: a ``#`` first line (the
header comment), blank lines and lines starting with the ``log:`` block's
``comment`` are skipped, and any other line is the header. After it, a
line starting with ``#`` or with ``comment`` and a blank line are skipped
anywhere (an acquisition program may interleave comments). Every line is
read with a bounded length (:func:`read_lines`): memory never grows with
the input.
"""

from __future__ import annotations

import csv
import datetime
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from .errors import ScenarioError
from .files import csv_columns
from .interrupts import StopRequest
from .logs import (
    LOG_VERSION,
    MAX_HEADER_CHARS,
    MAX_LOG_COLUMNS,
    Log,
    _check_header_format,
    _check_units_row,
    _parse_header,
    cell_values,
    column_index,
    column_where,
    iso_offset,
    iso_timestamp,
    time_order_reason,
    units_row_cells,
)
from .plausibility import PLAUSIBILITY, check_samples, check_scale, check_window
from .scenario.build import ISO_TIME
from .scenario.model import LogFormat

__all__ = ["MAX_LINE_BYTES", "WINDOW_SAMPLES", "LogRow", "LogRowReader", "PlausibilityWindow", "read_lines"]

#: The longest line read (bytes, without its newline); a longer one is a bad row.
MAX_LINE_BYTES = 64 * 1024
#: The rows the plausibility checks that judge samples together (the median step, the distance per median step)
#: are made on: these many, or fewer spanning 1 s (PLAUSIBILITY's max_step), or all if the input ends first.
WINDOW_SAMPLES = 20


@dataclass(frozen=True)
class LogRow:
    """One sample of a log: its file line, ``t`` (s), ``V`` (m/s), ``psi_dot`` (rad/s), the channels ``y`` (A,
    NaN where missing) and the truth ``d`` (m), ``alpha`` (rad), NaN when the log has no truth columns."""

    line: int
    t: float
    V: float
    psi_dot: float
    y: list[float]
    d: float = math.nan
    alpha: float = math.nan


class LogRowReader:
    """The rules of the log format and of a ``log:`` block, applied to one line at a time.

    Parameters
    ----------
    source : str
        What the lines come from, for messages (a path or ``<stdin>``).
    sensor : str
        The sensor whose channels the log holds.
    channels : sequence of str
        Its channels, in the order :class:`LogRow` gives them.
    log_format : LogFormat, optional
        The observer configuration's ``log:`` block (default: electroloc's
        own format).

    :meth:`take` is given every line in turn. Errors are
    :class:`~electroloc.errors.ScenarioError` naming the source, the line
    and the column, worded as :func:`~electroloc.logs.read_log`'s (they are
    made by the same functions).
    """

    def __init__(self, source: str, sensor: str, channels: Sequence[str], log_format: LogFormat | None = None):
        self.source = source
        self.sensor = sensor
        self.channels = tuple(channels)
        self.format = log_format or LogFormat()
        self.columns: tuple[str, ...] | None = None
        self.has_truth = False
        self.index: dict[str, int] = {}
        self._header_line = 0
        self._units_pending = False
        self._rows = 0
        self._last_t: float | None = None
        self._last_line = 0
        self._iso_first: datetime.datetime | None = None

    @property
    def ready(self) -> bool:
        """The header (and the units row, if the block says there is one) has been read."""
        return self.columns is not None and not self._units_pending

    def where(self, name: str) -> str:
        """A column as messages name it (``column t ('Time (ms)')``), as read_log does."""
        return column_where(self.format, name, self.index)

    def _error(self, line: int, where: str | None, reason: str) -> ScenarioError:
        return ScenarioError(self.source, f"line {line}" + (f", {where}" if where else ""), reason)

    def _at_line(self, line: int, exc: ScenarioError) -> ScenarioError:
        """``exc`` (raised without a line) located at ``line``."""
        return self._error(line, exc.key, exc.reason)

    def take(self, line: int, raw: bytes | None) -> LogRow | None:
        """A line's sample, or None for the header, the units row, a comment or a blank line.

        ``raw`` is the line's bytes, or None for a line over
        :data:`MAX_LINE_BYTES` (refused).

        Raises
        ------
        ScenarioError
            A bad header or units row (the stream cannot go on: :attr:`ready`
            is still false) or a bad row (the caller may skip it: the reader is
            left as it was).
        """
        if raw is None:
            raise self._error(line, None, f"is longer than {MAX_LINE_BYTES} bytes; a log row is a few hundred")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self._error(line, None, "is not UTF-8 text") from None
        text = text.rstrip("\r\n")
        stripped = text.strip()
        fmt = self.format
        if self.columns is None:
            self._before_header(line, text, stripped)
            return None
        if self._units_pending:
            cells = units_row_cells(text.encode("utf-8"), f"line {line}", self.source, fmt.delimiter)
            _check_units_row(self.source, f"line {line}", cells, self.index, fmt, self.where)
            self._units_pending = False
            return None
        if not stripped:
            return None
        if stripped.startswith("#"):
            self._check_version(line, stripped)
            return None
        if fmt.comment and stripped.startswith(fmt.comment):
            return None
        return self._row(line, self._cells(line, text))

    def _check_version(self, line: int, text: str) -> None:
        header = _parse_header(text)
        if header.get("_version") not in (None, f"v{LOG_VERSION}"):
            raise self._error(line, None, f"log format {header['_version'][:10]} is not the one this electroloc "
                                          f"reads (v{LOG_VERSION})")

    def _before_header(self, line: int, text: str, stripped: str) -> None:
        """read_log's rules before the header (:func:`~electroloc.logs.csv_head`), then the header's."""
        fmt = self.format
        if line == 1 and text.startswith("#"):
            self._check_version(line, stripped)
            return
        if not stripped or (fmt.comment and text.lstrip().startswith(fmt.comment)):
            return
        data = text.encode("utf-8")
        _check_header_format(data, 0, line - 1, self.source, fmt)
        if '"' in text:
            names = {",": "commas", ";": "semicolons", "\t": "tabs"}.get(fmt.delimiter, fmt.delimiter)
            raise self._error(line, None, f"the header line holds a quote; column names are plain names separated "
                                          f"by {names}")
        try:
            cells = csv_columns(data, self.source, MAX_LOG_COLUMNS, MAX_HEADER_CHARS, "log",
                                delimiter=fmt.delimiter.encode("utf-8"))
            index = column_index(self.source, [c.strip() for c in cells], self.sensor, self.channels, fmt)
        except ScenarioError as exc:
            raise self._at_line(line, exc) from None
        self.columns = tuple(c.strip() for c in cells)
        self.index = index
        self.has_truth = "d" in index
        self._header_line = line
        self._units_pending = fmt.units_row

    def _cells(self, line: int, text: str) -> list[str]:
        try:
            cells = next(csv.reader([text], delimiter=self.format.delimiter, skipinitialspace=True), [])
        except csv.Error:
            raise self._error(line, None, "cannot be read as a CSV row") from None
        return [c.strip() for c in cells]

    def _row(self, line: int, cells: list[str]) -> LogRow:
        columns = self.columns
        assert columns is not None
        if len(cells) != len(columns):
            raise self._error(line, None, f"has {len(cells)} fields; the header has {len(columns)}")
        fmt, source, index = self.format, self.source, self.index

        def value(name: str, allow_missing: bool = False) -> float:
            at = f"line {line}, {self.where(name)}"
            one = np.array([cells[index[name]]], dtype=object)
            return float(cell_values(one, name, fmt, source, lambda _: at, allow_missing=allow_missing,
                                     first=self._rows)[0])

        iso_first = self._iso_first
        if fmt.units.get("t") == ISO_TIME:
            at = f"line {line}, {self.where('t')}"
            stamp = iso_timestamp(cells[index["t"]], at, source, fmt.missing)
            iso_first = stamp if iso_first is None else iso_first
            t = iso_offset(stamp, iso_first, at, source)
        else:
            t = value("t")
        if self._last_t is not None and not t > self._last_t:
            raise self._error(line, self.where("t"), time_order_reason(t, self._last_t, self._last_line))
        V, w = value("V"), value("psi_dot")
        y = [value(c, True) for c in self.channels]
        d = alpha = math.nan
        if self.has_truth:
            d, alpha = value("d"), value("alpha")
        row = LogRow(line, t, V, w, y, d, alpha)
        check_samples(self.one_row_log([row]), fmt, line_of=lambda _: f"line {line}", where=self.where)
        self._last_t, self._last_line, self._iso_first = t, line, iso_first
        self._rows += 1
        return row

    def one_row_log(self, rows: Sequence[LogRow]) -> Log:
        """``rows`` as a :class:`~electroloc.logs.Log` (for the plausibility checks)."""
        truth = self.has_truth
        return Log(self.sensor, self.channels, np.array([r.t for r in rows]), np.array([r.V for r in rows]),
                   np.array([r.psi_dot for r in rows]), np.array([r.y for r in rows], dtype=np.float64).reshape(
                       len(rows), len(self.channels)),
                   np.array([r.d for r in rows]) if truth else None,
                   np.array([r.alpha for r in rows]) if truth else None, path=self.source)


class PlausibilityWindow:
    """The plausibility checks of ``read_log`` made on a stream as soon as enough rows have arrived to judge.

    :meth:`add` is given every good row before the estimator sees it:

    * the detection channel's scale (:func:`~electroloc.plausibility.check_scale`,
      against the model's free value) on the first row that measures it,
      so that a current in mA is refused before any row is written;
    * the median step and the distance per median step against the
      sensor's length (:func:`~electroloc.plausibility.check_window`, as on
      a whole log) once the window is full: :data:`WINDOW_SAMPLES` rows, or
      rows spanning :data:`~electroloc.plausibility.PLAUSIBILITY`
      ``max_step`` (1 s), whichever comes first; so a time in ms read as s
      is refused at its second row. :meth:`finish` judges a window the
      input ended (or was stopped) before filling.

    Rows are not held back (a robot gets every estimate as its row
    arrives): a window refused after its first rows means those rows'
    estimates were written, and the stream ends with exit status 2.

    Parameters
    ----------
    reader : LogRowReader
        The rows' reader (its source, columns and ``log:`` block).
    spacing, detection, free_value
        As for :func:`~electroloc.plausibility.check_window` (``free_value``
        None: no scale check).
    """

    def __init__(self, reader: LogRowReader, *, spacing: float | None, detection: str | None,
                 free_value: float | None, size: int = WINDOW_SAMPLES):
        self.reader = reader
        self.spacing = spacing
        self.detection = detection
        self.free_value = free_value
        self.size = size
        self.rows: list[LogRow] = []
        self.judged = False
        self._scale_pending = free_value is not None and detection is not None and detection in reader.channels

    def add(self, row: LogRow) -> None:
        """Check ``row`` with the rows before it. Raises ScenarioError (every row would be wrong: the stream
        must stop)."""
        if self._scale_pending:
            assert self.detection is not None and self.free_value is not None
            if not math.isnan(row.y[self.reader.channels.index(self.detection)]):
                self._scale_pending = False
                try:
                    check_scale(self.reader.one_row_log([row]), self.detection, self.free_value,
                                self.reader.format, self.reader.where(self.detection))
                except ScenarioError as exc:
                    raise self._located([row], exc) from None
        if self.judged:
            return
        self.rows.append(row)
        if len(self.rows) >= self.size or row.t - self.rows[0].t >= PLAUSIBILITY["max_step"].value:
            self.finish()

    def finish(self) -> None:
        """Judge the rows so far, if not yet judged (the window is full, or the input ended first)."""
        rows, self.rows = self.rows, []
        if self.judged or not rows:
            return
        self.judged = True
        try:
            check_window(self.reader.one_row_log(rows), spacing=self.spacing, log_format=self.reader.format,
                         where=self.reader.where)
        except ScenarioError as exc:
            raise self._located(rows, exc) from None

    def _located(self, rows: list[LogRow], exc: ScenarioError) -> ScenarioError:
        """``exc`` naming the lines judged: ``line 9`` for one row, ``lines 3 to 22`` for several."""
        lines = f"line {rows[0].line}" if len(rows) == 1 else f"lines {rows[0].line} to {rows[-1].line}"
        return type(exc)(exc.file, f"{lines}, {exc.key}" if exc.key else lines, exc.reason)


def read_lines(stream: BinaryIO, stop: StopRequest, *, follow: bool = False, idle_timeout: float | None = None,
               poll: float = 0.05, limit: int = MAX_LINE_BYTES) -> Iterator[tuple[int, bytes | None]]:
    """Yield ``(line number, bytes)`` for every line of ``stream``, from 1; ``None`` for a line over ``limit``
    bytes, whose rest is read and dropped as it comes (memory stays bounded).

    Without ``follow`` the end of the stream ends it (a last line without a
    newline counts). With ``follow`` the stream is a file being appended
    to: at its end, wait ``poll`` s and read again, and a line counts only
    once its newline is written; ``idle_timeout`` s without a new byte end
    it (None: never). Termination signals raise
    :class:`~electroloc.interrupts.Interrupted` only while waiting here
    (``stop.waiting()``), so the caller never stops half-way through a
    line's work.
    """
    number = 0
    partial = b""
    overlong = False
    last = time.monotonic()
    while True:
        with stop.waiting():
            chunk = stream.readline(limit + 1 - len(partial))
        if chunk:
            last = time.monotonic()
            if overlong:
                if chunk.endswith(b"\n"):
                    number += 1
                    overlong = False
                    yield number, None
                continue
            partial += chunk
            if partial.endswith(b"\n"):
                number += 1
                line, partial = partial, b""
                yield number, line
            elif len(partial) > limit:
                overlong, partial = True, b""
            continue
        if follow and (idle_timeout is None or time.monotonic() - last < idle_timeout):
            with stop.waiting():
                time.sleep(poll)
            continue
        if overlong or partial:
            number += 1
            yield number, None if overlong else partial
        return
