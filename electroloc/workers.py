"""Worker processes that import only what is installed, and end when their parent does.

Tabulating a numeric model and running a sweep on ``--workers N`` both hand
independent, picklable calls ``function(*args)`` to worker processes. Each
worker is a fresh Python started here, not by :mod:`multiprocessing`:
``spawn`` re-imports the caller's ``__main__`` (which fails in a script
without an ``if __name__ == "__main__"`` guard) and starts the child with
``python -c``, whose ``sys.path`` begins with the working folder, then hands
it the caller's ``sys.path``; ``fork`` is unsafe once numpy's BLAS has
started threads. A worker reads pickled tasks on its stdin and writes
pickled outcomes on its stdout.

**A clean import path.** A worker starts with ``-P`` (and the caller's
``-I``, ``-E``, ``-s`` and ``-B``), so its ``sys.path`` is the
interpreter's own: the standard library, site-packages with their ``.pth``
entries (editable installs included, whether by a path or by a finder) and
the user site, after the absolute entries of ``PYTHONPATH``, which is a
setting the user made on purpose. It never holds the working folder, the
caller's script folder, an empty or relative ``PYTHONPATH`` entry (they
mean "wherever the command runs" and are dropped from the worker's
environment), nor a folder the calling program added to ``sys.path`` at run
time: a ``pickle.py`` left in a data folder is never imported. A worker
therefore finds a plugin only if it is installed; a task it cannot load
(its module is not installed) is one error naming the module, and a worker
that would import another electroloc than the caller's refuses to start.

**No orphans.** A worker polls its parent's process id every
:data:`PARENT_POLL` seconds and exits when the parent is gone, even when
the parent was killed with ``SIGKILL`` in the middle of a task; it ignores
``SIGINT``, which the parent owns.

A task's result, or the exception it raised, comes back pickled
(electroloc's errors survive pickling). A worker that dies is replaced, and
its task run again on the new worker up to ``retries`` times, before a
:class:`~electroloc.errors.WorkerDied` names the task.
"""

from __future__ import annotations

import collections
import os
import pickle
import selectors
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterable, Iterator
from typing import Any

from .errors import ElectrolocError, WorkerDied, WorkerError

__all__ = ["PARENT_POLL", "run_pool", "run_tasks", "worker_command"]

#: Seconds between a worker's checks that its parent is alive.
PARENT_POLL = 0.2
#: Exit status of a worker that cannot start (it has said why on its stdout).
_BROKEN_STATUS = 3
#: Thread-count variables of the BLAS libraries: one thread per worker, the workers are the parallelism.
_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

_HEADER = struct.Struct("<Q")

# What a worker runs. Before the import, sys.path is already clean (-P): the
# import itself is the first thing that could read a planted file, and it
# cannot. A failure is reported on the result stream, in words, before exit.
# The worker imports the caller's own electroloc package by its location (the caller runs that code
# already), without putting the folder that holds it on sys.path: with `python -m pytest` in a clone,
# that folder is the working folder, whose other files must stay out of the workers' reach.
_BOOT = f"""\
import sys
try:
    import importlib.util, os
    origin = sys.argv[2]
    init = os.path.join(origin, "__init__.py")
    if not os.path.isfile(init):
        raise ImportError("the caller's electroloc package is not at " + origin)
    spec = importlib.util.spec_from_file_location("electroloc", init, submodule_search_locations=[origin])
    module = importlib.util.module_from_spec(spec)
    sys.modules["electroloc"] = module
    spec.loader.exec_module(module)
    from electroloc.workers import _serve
except BaseException as exc:
    import pickle, struct
    data = pickle.dumps(("broken", "cannot import electroloc: " + type(exc).__name__ + ": " + str(exc)))
    sys.stdout.buffer.write(struct.pack("<Q", len(data)) + data)
    sys.stdout.flush()
    sys.exit({_BROKEN_STATUS})
_serve(int(sys.argv[1]), sys.argv[2])
"""


def _send(stream, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)) + data)
    stream.flush()


def _read_frame(stream) -> bytes:
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        raise EOFError
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return data


def _clean_pythonpath(value: str) -> str:
    """``PYTHONPATH`` without its empty and relative entries (they name the working folder, or one below it)."""
    return os.pathsep.join(p for p in value.split(os.pathsep) if p and os.path.isabs(p))


def _origin() -> str:
    """Where this process imported electroloc from (a worker must import the same one)."""
    import electroloc

    return os.path.realpath(os.path.dirname(electroloc.__file__ or ""))


def worker_command() -> tuple[list[str], dict[str, str]]:
    """The command line and environment of a worker process with a clean import path (see the module's notes).

    Raises
    ------
    ElectrolocError
        This Python does not know its own executable (an embedded interpreter).
    """
    if not sys.executable:
        raise WorkerError("cannot start worker processes: this Python does not know its executable "
                          "(sys.executable is empty); run with one worker")
    flags = ["-P"]
    if sys.flags.isolated:
        flags.append("-I")
    else:
        flags += (["-E"] if sys.flags.ignore_environment else []) + (["-s"] if sys.flags.no_user_site else [])
    if sys.flags.dont_write_bytecode:
        flags.append("-B")
    env = dict(os.environ)
    path = _clean_pythonpath(env.pop("PYTHONPATH", ""))
    if path:
        env["PYTHONPATH"] = path
    for var in _BLAS_THREADS:
        env.setdefault(var, "1")
    return [sys.executable, *flags, "-c", _BOOT, str(os.getpid()), _origin()], env


class _Worker:
    """One worker process and the index of the task it runs (``None`` when idle)."""

    def __init__(self, argv: list[str], env: dict[str, str]):
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self.index: int | None = None

    def give(self, index: int, task: Any) -> None:
        self.index = index
        try:
            _send(self.proc.stdin, task)
        except OSError:  # it has died: the end of its stdout says so, and how
            pass

    def receive(self) -> tuple[str, Any]:
        """The worker's next outcome; ``EOFError`` when it has died."""
        data = _read_frame(self.proc.stdout)
        try:
            return pickle.loads(data)
        except Exception as exc:  # a result that does not unpickle here
            return "error", WorkerError(f"the result of a task cannot be read back from its worker: "
                                        f"{type(exc).__name__}: {exc}".splitlines()[0][:300])

    def stop(self, now: bool) -> None:
        try:
            self.proc.stdin.close()  # type: ignore[union-attr]  # a PIPE: never None
        except OSError:
            pass
        if now:
            self.proc.kill()

    def reap(self) -> int:
        try:
            return self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def run_pool(tasks: Iterable[tuple[Callable, tuple]], workers: int, retries: int = 0,
             heartbeat: float | None = None) -> Generator[tuple[int | None, str, Any], None, None]:
    """Run ``function(*args)`` for every task in ``workers`` processes; yield ``(index, kind, value)`` as they finish.

    ``kind`` is ``"ok"`` (``value`` is the result) or ``"error"`` (``value``
    is the exception the task raised; the pool goes on if asked for more).
    With a ``heartbeat`` (s), ``(None, "idle", None)`` is yielded whenever
    that long passes without an outcome. Closing the generator, or an
    error, ends every worker at once.

    Raises
    ------
    WorkerDied
        A task's worker died ``retries + 1`` times (the task named by index).
    WorkerError
        A worker cannot start, or cannot load a task (e.g. its module is
        not installed).
    """
    tasks = list(tasks)
    pending = collections.deque(range(len(tasks)))
    deaths: collections.Counter[int] = collections.Counter()
    argv, env = worker_command()
    selector = selectors.DefaultSelector()
    live: list[_Worker] = []

    def start() -> _Worker:
        worker = _Worker(argv, env)
        live.append(worker)
        selector.register(worker.proc.stdout, selectors.EVENT_READ, worker)  # type: ignore[arg-type]  # a PIPE
        return worker

    def feed(worker: _Worker) -> None:
        if pending:
            index = pending.popleft()
            worker.give(index, tasks[index])

    finished = False
    try:
        for _ in range(max(1, min(workers, len(tasks)))):
            feed(start())
        while any(w.index is not None for w in live):
            events = selector.select(heartbeat)
            if not events:
                yield None, "idle", None
                continue
            for key, _ in events:
                worker = key.data
                try:
                    kind, value = worker.receive()
                except EOFError:
                    selector.unregister(worker.proc.stdout)
                    live.remove(worker)
                    status = worker.reap()
                    index, worker.index = worker.index, None
                    if index is None:  # died idle: nothing is lost
                        continue
                    deaths[index] += 1
                    if deaths[index] > retries:
                        raise WorkerDied(index, deaths[index], status) from None
                    pending.appendleft(index)
                    feed(start())
                    continue
                index, worker.index = worker.index, None
                if kind == "broken":
                    raise WorkerError(f"a worker process {value}")
                yield index, kind, value
                feed(worker)
        finished = True
    finally:
        selector.close()
        for worker in live:
            worker.stop(now=not finished)
        for worker in live:
            worker.reap()


def run_tasks(tasks: Iterable[tuple[Callable, tuple]], workers: int) -> Iterator[tuple[int, Any]]:
    """Run ``function(*args)`` for every task in ``workers`` processes; yield ``(index, result)`` as they finish.

    Raises
    ------
    Exception
        The first exception a task raised (re-raised in the caller).
    ElectrolocError
        A worker process died, or cannot start or load its task.
    """
    outcomes = run_pool(tasks, workers)
    try:
        for index, kind, value in outcomes:
            if kind == "error":
                raise value
            yield index, value  # type: ignore[misc]  # no heartbeat: never None
    except WorkerDied as exc:
        raise WorkerError(f"a worker process died ({exc.how}) while evaluating a forward model; run with "
                          "ELECTROLOC_WORKERS=1 to see the error in-process") from None
    except WorkerError as exc:
        raise WorkerError(f"{exc}; or tabulate in this process with ELECTROLOC_WORKERS=1") from None
    finally:
        outcomes.close()


# ---------------------------------------------------------------- in the worker
def _watch_parent(parent: int) -> None:  # pragma: no cover - runs in the worker processes
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(1)


def _serve(parent: int, origin: str) -> None:  # pragma: no cover - runs in the worker processes
    """Answer tasks from stdin on stdout until stdin ends, or the parent ``parent`` (a pid) is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="electroloc-parent-watch").start()
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    # Anything a task prints must not corrupt the result stream.
    sys.stdout = sys.stderr
    if _origin() != origin:
        _send(stdout, ("broken", f"imports electroloc from {_origin()}, the caller from {origin}: install "
                                 "electroloc in this Python (workers never import from the working folder)"))
        return
    while True:
        try:
            data = _read_frame(stdin)
        except EOFError:
            return
        try:
            function, args = pickle.loads(data)
        except BaseException as exc:  # noqa: BLE001 - e.g. the task's module is not installed
            _send(stdout, ("broken", f"cannot load its task: {_words(exc)} (workers import only installed "
                                     "packages, never the working folder or a folder added to sys.path)"))
            return
        try:
            outcome = ("ok", function(*args))
        except Exception as exc:  # shipped back to the caller
            outcome = ("error", exc)
        except BaseException as exc:  # noqa: BLE001 - a SystemExit must not end the caller
            outcome = ("error", ElectrolocError(f"a task raised {_words(exc)}"))
        try:
            _send(stdout, outcome)
        except Exception as exc:  # an unpicklable result or exception: keep its words
            kind, value = outcome
            words = (_words(value) if kind == "error" else
                     f"a task's result cannot be sent back from its worker process: {_words(exc)}")
            _send(stdout, ("error", ElectrolocError(words)))


def _words(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
