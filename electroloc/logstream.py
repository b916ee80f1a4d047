"""Logs as a stream: the CSV log format read one line at a time, for ``electroloc track``.

The format is the one :func:`electroloc.logs.read_log` reads
(``docs/logs.md``): a header line ``t,V,psi_dot,<channels>[,d,alpha]``,
then one row per sample. Here the rows arrive one by one, from a pipe or a
file being appended to, so each is checked alone, by the same rules
(:class:`LogRowReader`); a bad row is an error naming its line, and the
caller decides whether the stream goes on. Lines starting with ``#`` and
blank lines are skipped anywhere (an acquisition program may interleave
comments). Every line is read with a bounded length
(:func:`read_lines`): memory never grows with the input.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from .errors import ScenarioError
from .interrupts import StopRequest
from .logs import LOG_VERSION, _parse_header, parse_floats

__all__ = ["MAX_LINE_BYTES", "LogRow", "LogRowReader", "read_lines"]

#: The longest line read (bytes, without its newline); a longer one is a bad row.
MAX_LINE_BYTES = 64 * 1024
#: A speed or yaw rate beyond this (m/s, rad/s) is a unit error, as in read_log.
MAX_INPUT = 100.0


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
    """The rules of the CSV log format, applied to one line at a time.

    Parameters
    ----------
    source : str
        What the lines come from, for messages (a path or ``<stdin>``).
    sensor : str
        The sensor whose channels the log holds.
    channels : sequence of str
        Its channels, in the order :class:`LogRow` gives them.

    :meth:`take` is given every line in turn. Errors are
    :class:`~electroloc.errors.ScenarioError` naming the source, the line
    and the column, worded as :func:`~electroloc.logs.read_log`'s.
    """

    def __init__(self, source: str, sensor: str, channels: Sequence[str]):
        self.source = source
        self.sensor = sensor
        self.channels = tuple(channels)
        self.columns: tuple[str, ...] | None = None
        self.has_truth = False
        self._index: list[int] = []
        self._last_t: float | None = None
        self._last_line = 0

    def _error(self, line: int, where: str | None, reason: str) -> ScenarioError:
        return ScenarioError(self.source, f"line {line}" + (f", column {where}" if where else ""), reason)

    def take(self, line: int, raw: bytes | None) -> LogRow | None:
        """A line's sample, or None for the header, a comment or a blank line.

        ``raw`` is the line's bytes, or None for a line over
        :data:`MAX_LINE_BYTES` (refused).

        Raises
        ------
        ScenarioError
            A bad header (the stream cannot go on) or a bad row (the caller
            may skip it: the reader is left as it was).
        """
        if raw is None:
            raise self._error(line, None, f"is longer than {MAX_LINE_BYTES} bytes; a log row is a few hundred")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self._error(line, None, "is not UTF-8 text") from None
        text = text.rstrip("\r\n")
        stripped = text.strip()
        if not stripped:
            return None
        if stripped.startswith("#"):
            header = _parse_header(stripped)
            if header.get("_version") not in (None, f"v{LOG_VERSION}"):
                raise self._error(line, None, f"log format {header['_version'][:10]} is not the one this electroloc "
                                              f"reads (v{LOG_VERSION})")
            return None
        cells = self._cells(line, text)
        if self.columns is None:
            self._header(line, cells)
            return None
        return self._row(line, cells)

    def _cells(self, line: int, text: str) -> list[str]:
        try:
            cells = next(csv.reader([text], skipinitialspace=True), [])
        except csv.Error:
            raise self._error(line, None, "cannot be read as a CSV row") from None
        return [c.strip() for c in cells]

    def _header(self, line: int, cells: list[str]) -> None:
        """Check the column names as read_log does."""
        for c in cells:
            if cells.count(c) > 1:
                raise self._error(line, c[:30], "is named twice in the header")
        allowed = ["t", "V", "psi_dot", *self.channels, "d", "alpha"]
        for i, c in enumerate(cells):
            if c not in allowed:
                name = c if c.isidentifier() and c.isascii() and len(c) <= 31 else f"number {i + 1}"
                raise self._error(line, name, f"is not a column of a '{self.sensor}' log; expected t, V, psi_dot, "
                                              f"{', '.join(self.channels)} and optionally d, alpha")
        for c in ("t", "V", "psi_dot", *self.channels):
            if c not in cells:
                raise self._error(line, c, f"missing; a '{self.sensor}' log needs t, V, psi_dot, "
                                           f"{', '.join(self.channels)}")
        if ("d" in cells) != ("alpha" in cells):
            raise self._error(line, "d" if "d" not in cells else "alpha",
                              "missing: the truth columns d and alpha go together")
        self.columns = tuple(cells)
        self.has_truth = "d" in cells
        order = ["t", "V", "psi_dot", *self.channels] + (["d", "alpha"] if self.has_truth else [])
        self._index = [cells.index(c) for c in order]

    def _row(self, line: int, cells: list[str]) -> LogRow:
        columns = self.columns
        assert columns is not None
        if len(cells) != len(columns):
            raise self._error(line, None, f"has {len(cells)} fields; the header has {len(columns)}")
        names = [columns[i] for i in self._index]
        raw = [cells[i] for i in self._index]
        empty = [c == "" or c.lower() == "nan" for c in raw]
        values = parse_floats(np.array([("nan" if e else c) for c, e in zip(raw, empty)], dtype=object)).tolist()
        n_channels = len(self.channels)
        for j, (name, value, is_empty) in enumerate(zip(names, values, empty)):
            channel = 3 <= j < 3 + n_channels
            if is_empty and not channel:
                raise self._error(line, name, "is empty or NaN; t, V, psi_dot and the truth columns d, alpha must "
                                              "be finite numbers (only a channel may be missing)")
            if math.isinf(value):
                raise self._error(line, name, "must be finite")
            if value != value and not is_empty:
                raise self._error(line, name, "is not a number")
        t, V, w = values[:3]
        for name, value in (("V", V), ("psi_dot", w)):
            if abs(value) > MAX_INPUT:
                raise self._error(line, name, "exceeds 100 (m/s or rad/s); check its unit")
        if self._last_t is not None and not t > self._last_t:
            what = "repeats the time before it" if t == self._last_t else "goes back in time"
            raise self._error(line, "t", f"{what} (t = {t:g} s after {self._last_t:g} s at line {self._last_line}); "
                                         "times must be strictly increasing")
        self._last_t, self._last_line = t, line
        y = values[3:3 + n_channels]
        if self.has_truth:
            return LogRow(line, t, V, w, y, values[-2], values[-1])
        return LogRow(line, t, V, w, y)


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
