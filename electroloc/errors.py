"""Typed errors raised by electroloc's library code.

Library code never imports click and never exits: it raises one of these.
The command-line edge (:mod:`electroloc.cli`) turns any
:class:`ElectrolocError` into a one-line message and exit status 2.

Errors carry their facts as attributes (``file``, ``key``, ``value``,
``reason``, ...), so code that needs the key of an error reads an attribute
instead of parsing a message, and they survive pickling (they cross process
boundaries when work runs in worker processes).
"""

from __future__ import annotations

import signal
from typing import Any

#: Longest rendering of an offending value inside a message.
MAX_SHOWN = 60


def shown(value: Any, limit: int = MAX_SHOWN) -> str:
    """A bounded, one-line ``repr`` of ``value`` for error messages.

    Values can be huge (a 4,300-digit integer, an aliased YAML list of a
    billion items): the message shows at most ``limit`` characters, without
    ever building the full ``repr`` of a large container.
    """
    if isinstance(value, (list, tuple, dict, set)):
        kind = type(value).__name__
        try:
            n = len(value)
        except Exception:  # pragma: no cover - exotic containers
            n = -1
        return f"a {kind} of {n} item(s)" if n >= 0 else f"a {kind}"
    if isinstance(value, int) and not isinstance(value, bool):
        if value.bit_length() > 200:
            return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    if isinstance(value, str) and len(value) > limit:
        value = value[:limit]
        return repr(value)[:-1] + "...'"
    text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def exception_text(exc: BaseException, limit: int = 200) -> str:
    """``Type: message`` of a third party's exception as one bounded line of printable text.

    A plugin's exception is not trusted either: its ``__str__`` may raise
    (the message would be a traceback), hold several lines or terminal
    escapes, or be huge. Only its first line is kept, control characters
    become spaces, and at most ``limit`` characters are shown.
    """
    name = type(exc).__name__
    try:
        text = str(exc)
    except BaseException:  # noqa: BLE001 - an exception whose message cannot even be built
        return f"{name} (its message cannot be shown)"[:limit]
    if not isinstance(text, str):  # pragma: no cover - str() always gives a str
        return name[:limit]
    first = text[: limit * 4].splitlines()[0] if text.strip() else ""
    first = " ".join("".join(c if c.isprintable() else " " for c in first).split())
    return (f"{name}: {first}" if first else name)[:limit]


class ElectrolocError(Exception):
    """Base class of every error electroloc raises on purpose."""

    def __reduce__(self):
        # Exceptions pickle as cls(*args); ours are built from keyword facts.
        return (_rebuild, (type(self), self.__dict__.copy(), self.args))


def _rebuild(cls, state: dict, args: tuple):
    obj = cls.__new__(cls)
    Exception.__init__(obj, *args)
    obj.__dict__.update(state)
    return obj


class ScenarioError(ValueError, ElectrolocError):
    """A scenario (or observer configuration, log, calibration) file is malformed or holds an invalid value.

    Parameters
    ----------
    file : str or None
        The file the problem was found in.
    key : str or None
        Dotted key path inside the file, e.g. ``observers[0].P0``; for a
        table, ``row 12, column I``.
    reason : str
        What is wrong, in a few words.
    """

    def __init__(self, file: str | None, key: str | None, reason: str):
        self.file = None if file is None else str(file)
        self.key = key
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.file or "<scenario>"
        if self.key:
            return f"{where}: {self.key}: {self.reason}"
        return f"{where}: {self.reason}"


class ParameterError(ValueError, ElectrolocError):
    """A parameter given to a sensor model is missing, unknown or non-physical.

    Attributes
    ----------
    key : str or None
        The parameter's name (e.g. ``radius``), when the error is about one.
    value : object
        The offending value (``None`` when missing).
    reason : str
        The message.
    """

    def __init__(self, reason: str, key: str | None = None, value: Any = None):
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(reason)


class PluginError(LookupError, ElectrolocError):
    """A plugin could not be found, or failed to load."""


class DomainError(ValueError, ElectrolocError):
    """A state left a sensor model's validity domain (a sphere at the wall, or outside its table)."""


class OutputError(ElectrolocError):
    """An output folder cannot be written as asked (e.g. exists, no ``--force``)."""


class CellError(OutputError):
    """A sweep's cell file is not one electroloc wrote for this sweep (damaged, changed, or another's).

    Attributes
    ----------
    file : str
        The cell file (``OUT/cells/<key>.json``).
    key : str
        The unit key it is stored under.
    reason : str
        What is wrong with it, in a few words.
    """

    def __init__(self, file: str, key: str, reason: str):
        self.file = str(file)
        self.key = key
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        return (f"{self.file}: the cell file of key {self.key} was not written by electroloc for this sweep, or was "
                f"changed since: {self.reason}; delete it to compute that result again, or run with --force to "
                "start afresh")


class CacheError(OutputError):
    """The cache folder of tabulated sensor models cannot be created or written."""


class CacheTrustError(CacheError):
    """A cache folder or the cache key is not safe to trust (others may write it); refused, as ssh refuses a key.

    Attributes
    ----------
    path : str
        The folder or file refused.
    reason : str
        What is wrong with it, e.g. ``is writable by group or others (mode 0777)``.
    fix : str
        What to do, e.g. ``run `chmod go-w /path```.
    """

    def __init__(self, path: Any, reason: str, fix: str):
        self.path = str(path)
        self.reason = reason
        self.fix = fix
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.reason}; {self.fix}"


class ResourceError(ElectrolocError):
    """The work asked for would not fit in the memory or time available.

    Attributes
    ----------
    key : str or None
        The option or scenario key to change (e.g. ``--runs``, ``dt``).
    needed, available : float or None
        Bytes (or seconds) needed and available, when known.
    """

    def __init__(self, reason: str, key: str | None = None, needed: float | None = None,
                 available: float | None = None):
        self.key = key
        self.needed = needed
        self.available = available
        self.reason = reason
        super().__init__(reason)


class SampleError(ValueError, ElectrolocError):
    """A sample given to an online estimator is refused (its time does not increase, a value is not finite,
    it has the wrong number of channels); the estimator is left as it was.

    Attributes
    ----------
    field : str
        What is wrong: ``t``, ``V``, ``psi_dot`` or ``measurement``.
    value : object
        The offending value.
    reason : str
        The message.
    """

    def __init__(self, reason: str, field: str, value: Any = None):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(reason)


class WorkerError(ElectrolocError):
    """A worker process cannot start, cannot load its task, or died (see :mod:`electroloc.workers`)."""


class WorkerDied(WorkerError):
    """The worker processes running task ``index`` died ``deaths`` times, the last one with exit ``status``.

    Attributes
    ----------
    index : int
        The task's position in the task list.
    deaths : int
        How many times a worker died running it.
    status : int
        The last worker's exit status (negative: the number of the signal that killed it).
    """

    def __init__(self, index: int, deaths: int, status: int):
        self.index = index
        self.deaths = deaths
        self.status = status
        super().__init__(f"a worker process died {deaths} time(s) running task {index} ({self.how})")

    @property
    def how(self) -> str:
        """``exit status N`` or ``killed by SIGKILL``."""
        if self.status < 0:
            try:
                return f"killed by {signal.Signals(-self.status).name}"
            except ValueError:
                return f"killed by signal {-self.status}"
        return f"exit status {self.status}"
