"""Progress of long work on a stream: a bar on a terminal, periodic lines in a log, both with an ETA.

A :class:`ProgressBar` counts units of work (for a Monte Carlo study, filter
samples of a batch of runs). It announces the work, with an estimate of its
duration when it is given one, before the first unit; then

* on a terminal, redraws one line (at most 10 times a second, from
  ``delay`` seconds on, so short runs stay clean);
* elsewhere (stderr piped to a log), writes a line every ``interval``
  seconds, so a log shows the run is alive and when it will end.

The ETA is the remaining work at the speed seen so far. Units need not cost
the same: given a cost model (seconds per unit, as runs of equal-cost
segments), the bar measures progress in modelled seconds, so a stretch of
cheap units (samples before any run detects the wall) does not make the ETA
too hopeful. The model's total is the estimate announced before the work.

Library code: no click, the stream and the clock are arguments.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import TextIO


def format_duration(seconds: float) -> str:
    """A duration for people: ``0.4 s``, ``12 s``, ``1 min 46 s``, ``2 h 05 min``."""
    seconds = max(float(seconds), 0.0)
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        m, s = divmod(int(round(seconds)), 60)
        return f"{m} min {s:02d} s"
    h, m = divmod(int(round(seconds / 60)), 60)
    return f"{h} h {m:02d} min"


class ProgressBar:
    """Progress of ``total`` units of work on ``stream``, with an ETA.

    Parameters
    ----------
    total : int
        Units of work.
    label : str
        Starts every line, e.g. ``slalom: 2000 runs``.
    stream : file, optional
        Default ``sys.stderr``.
    costs : sequence of (count, seconds), optional
        A cost model: consecutive segments of ``count`` units costing
        ``seconds`` each, in the order the units are done, covering
        ``total``. Its sum is announced as the estimate.
    unit : str
        What a unit is, for the lines (plural).
    delay : float, s
        On a terminal, the bar appears only after this long.
    interval : float, s
        Off a terminal, the time between two lines.
    clock : callable, optional
        Seconds as a float (default ``time.monotonic``); replaceable in tests.
    """

    WIDTH = 30

    def __init__(
        self,
        total: int,
        label: str,
        stream: TextIO | None = None,
        *,
        costs: Sequence[tuple[int, float]] | None = None,
        unit: str = "steps",
        delay: float = 2.0,
        interval: float = 5.0,
        clock: Callable[[], float] | None = None,
    ):
        self.stream = stream if stream is not None else sys.stderr
        self.total = max(int(total), 1)
        self.label = label
        self.unit = unit
        self.delay = delay
        self.interval = interval
        self.clock = clock or time.monotonic
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.segments = [(int(n), float(c)) for n, c in (costs or ()) if int(n) > 0]
        modelled = sum(n * c for n, c in self.segments)
        self.modelled_total = modelled if modelled > 0 else None
        self.done = 0
        self.start = self.clock()
        self.started = False
        self.drawn_at: float | None = None
        self.line_at: float | None = None
        self._width = 0

    # ----------------------------------------------------------- estimates
    @property
    def estimate(self) -> float | None:
        """The cost model's total, s (None without a model)."""
        return self.modelled_total

    def _modelled_done(self) -> float:
        left, acc = self.done, 0.0
        for n, c in self.segments:
            take = min(n, left)
            acc += take * c
            left -= take
            if left <= 0:
                break
        return acc

    def elapsed(self) -> float:
        """Seconds since the bar was made (or started)."""
        return self.clock() - self.start

    def eta(self) -> float | None:
        """Seconds left at the speed seen so far; None before any unit is done."""
        if self.done <= 0:
            return None
        elapsed = self.elapsed()
        if self.modelled_total is not None:
            done = self._modelled_done()
            if done > 0:
                return max(self.modelled_total - done, 0.0) * elapsed / done
        return elapsed * max(self.total - self.done, 0) / self.done

    # -------------------------------------------------------------- output
    def begin(self) -> None:
        """Announce the work (and its estimated duration) before the first unit; restarts the clock."""
        self.start = self.clock()
        self.started = True
        what = f"{self.label}: {self.total:,} {self.unit}"
        if self.modelled_total is not None:
            what += f", estimated {format_duration(self.modelled_total)}"
        self._line(what)

    def update(self, n: int = 1) -> None:
        """Record ``n`` more units done; redraw or write a line if due."""
        self.done += n
        now = self.clock()
        if self.tty:
            if now - self.start < self.delay or (self.drawn_at is not None and now - self.drawn_at < 0.1):
                return
            self._draw()
            self.drawn_at = now
        elif now - (self.line_at if self.line_at is not None else self.start) >= self.interval:
            self._line(self._status())
            self.line_at = now

    def close(self) -> None:
        """Finish: end the terminal's line, or log the time taken if the work was long enough to be logged."""
        if self.tty:
            if self.drawn_at is not None:
                self._draw(final=True)
                self.stream.write("\n")
                self.stream.flush()
        elif self.line_at is not None:
            self._line(f"{self.label}: done in {format_duration(self.elapsed())}")

    def _status(self) -> str:
        frac = min(self.done / self.total, 1.0)
        eta = self.eta()
        left = f", about {format_duration(eta)} left" if eta is not None else ""
        return (f"{self.label}: {frac:4.0%} ({self.done:,}/{self.total:,} {self.unit}), "
                f"{format_duration(self.elapsed())} elapsed{left}")

    def _draw(self, final: bool = False) -> None:
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(frac * self.WIDTH)
        eta = self.eta()
        tail = (f"{format_duration(self.elapsed())}" if final or eta is None
                else f"{format_duration(self.elapsed())}, ETA {format_duration(eta)}")
        text = f"{self.label} [{bar:<{self.WIDTH}}] {frac:4.0%}  {tail}"
        pad = " " * max(self._width - len(text), 0)  # wipe what a longer line left
        self._width = len(text)
        self.stream.write(f"\r{text}{pad}")
        self.stream.flush()

    def _line(self, text: str) -> None:
        if self.tty and self.drawn_at is not None:
            self.stream.write("\n")
        self.stream.write(text + "\n")
        self.stream.flush()


__all__ = ["ProgressBar", "format_duration"]
