"""Termination signals as exceptions, and a shield for the few steps that must not be cut.

Python turns SIGINT into :class:`KeyboardInterrupt` but lets SIGTERM and
SIGHUP kill the process outright, with no chance to remove a half-written
staging folder. :func:`signals_as_exceptions` makes all three raise
:class:`Interrupted`, so that ``finally`` blocks and context managers run.
:func:`shielded` holds them back instead, for a publishing step that must
finish once begun (an exception raised between two renames would leave
neither the old nor the new result in place).

Signal handlers can only be installed from the main thread; elsewhere both
context managers do nothing (Python runs every handler in the main thread
anyway, so a worker thread is never interrupted by one).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

#: The signals handled: interrupt (Ctrl-C), terminate (kill, systemd, CI
#: time-outs) and hang-up (a closed terminal or ssh session).
SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


class Interrupted(KeyboardInterrupt):
    """A termination signal arrived.

    A subclass of :class:`KeyboardInterrupt`, so code that already treats
    Ctrl-C as "stop now" treats SIGTERM and SIGHUP the same way.

    Parameters
    ----------
    signum : int
        The signal's number.
    published : Path or None
        The output folder that was completely written before the signal took
        effect (the signal arrived during the final, shielded step), or
        None if no new output was published.
    """

    def __init__(self, signum: int, published: Path | None = None):
        self.signum = int(signum)
        self.published = published
        super().__init__(self.name)

    @property
    def name(self) -> str:
        """The signal's name, e.g. ``SIGTERM``."""
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_status(self) -> int:
        """The shell's convention for a process stopped by this signal: 128 + its number."""
        return 128 + self.signum

    def __reduce__(self):
        return (type(self), (self.signum, self.published))


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise(signum, frame):
    raise Interrupted(signum)


@contextlib.contextmanager
def _handled_by(handler) -> Iterator[None]:
    """Within the block, ``handler`` takes SIGNALS (those not ignored); the previous handlers come back after.

    Only the main thread can set signal handlers; elsewhere nothing changes.
    """
    if not _main_thread():
        yield
        return
    previous = {}
    try:
        for s in SIGNALS:
            old = signal.getsignal(s)
            previous[s] = old
            if old is not signal.SIG_IGN:
                signal.signal(s, handler)
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old if old is not None else signal.SIG_DFL)


@contextlib.contextmanager
def signals_as_exceptions() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted`.

    The previous handlers are restored on exit. A signal that was ignored
    (``SIG_IGN``, e.g. SIGHUP under ``nohup``) stays ignored.
    """
    with _handled_by(_raise):
        yield


@contextlib.contextmanager
def shielded() -> Iterator[list[int]]:
    """Hold back SIGINT, SIGTERM and SIGHUP for the duration of the block.

    Yields a list that collects the numbers of the signals that arrived;
    after the block the caller decides what they mean (nothing is raised
    here). SIGKILL cannot be held back: what a shielded step leaves when
    killed must be recoverable by the next run.
    """
    caught: list[int] = []

    def record(signum, frame):
        caught.append(signum)

    with _handled_by(record):
        yield caught


class StopRequest:
    """Termination signals as a request to stop at the next safe point (:func:`stop_requests`).

    A signal is recorded in :attr:`signum`; it raises
    :class:`Interrupted` only inside :meth:`waiting` (a blocking read, a
    sleep), or at the next entry into it. Work done outside ``waiting``,
    such as writing one output row, is therefore never cut half-way.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._waiting = False

    def _handler(self, signum, frame):
        self.signum = signum
        if self._waiting:
            raise Interrupted(signum)

    @contextlib.contextmanager
    def waiting(self) -> Iterator[None]:
        """Within the block a signal raises :class:`Interrupted` at once; one that came before raises on entry."""
        self._waiting = True
        try:
            if self.signum is not None:
                raise Interrupted(self.signum)
            yield
        finally:
            self._waiting = False


@contextlib.contextmanager
def stop_requests() -> Iterator[StopRequest]:
    """Within the block, SIGINT, SIGTERM and SIGHUP are :class:`StopRequest`'s: honoured while waiting only.

    For a streaming loop (``electroloc track``): it stops while blocked
    on its input, never between two writes of one output row. Outside the
    main thread nothing is installed, and the request never fires.
    """
    request = StopRequest()
    with _handled_by(request._handler):
        yield request


__all__ = ["SIGNALS", "Interrupted", "StopRequest", "shielded", "signals_as_exceptions", "stop_requests"]
