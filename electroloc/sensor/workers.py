"""Worker processes for slow forward models, without multiprocessing's start-method pitfalls.

Tabulating a numeric model calls its forward model thousands of times; the
calls are independent, so they run in worker processes. ``multiprocessing``
would either fork (unsafe once numpy's BLAS has started threads, and
deprecated for multi-threaded processes) or spawn, which re-imports the
caller's ``__main__`` and fails in any script without an
``if __name__ == "__main__"`` guard. Here each worker is a fresh
``python -m electroloc.sensor.workers`` process that reads pickled tasks on
stdin and writes pickled results on stdout; the caller's ``sys.path`` is
passed on, so plugins found by the caller are found by the workers.

A task is ``(function, args)``; its result, or the exception it raised,
comes back pickled (electroloc's errors survive pickling). A worker that
dies is reported as an :class:`~electroloc.errors.ElectrolocError` naming
its exit status.
"""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from ..errors import ElectrolocError

__all__ = ["run_tasks"]

_HEADER = struct.Struct("<Q")


def _send(stream, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _receive(stream) -> Any:
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        raise EOFError
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return pickle.loads(data)


def run_tasks(tasks: Iterable[tuple[Callable, tuple]], workers: int) -> Iterator[tuple[int, Any]]:
    """Run ``function(*args)`` for every task in ``workers`` processes; yield ``(index, result)`` as they finish.

    Raises
    ------
    Exception
        The first exception a task raised (re-raised in the caller).
    ElectrolocError
        A worker process died.
    """
    import selectors

    tasks = list(tasks)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    # One BLAS thread per worker: the workers are the parallelism.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    procs = [
        subprocess.Popen([sys.executable, "-m", "electroloc.sensor.workers"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, env=env)
        for _ in range(max(1, min(workers, len(tasks))))
    ]
    pending = list(enumerate(tasks))
    busy: dict[subprocess.Popen, int] = {}
    selector = selectors.DefaultSelector()
    try:
        for proc in procs:
            selector.register(proc.stdout, selectors.EVENT_READ, proc)  # type: ignore[arg-type]  # a PIPE: never None
            if pending:
                index, task = pending.pop(0)
                _send(proc.stdin, task)
                busy[proc] = index
        while busy:
            for key, _ in selector.select():
                proc = key.data
                try:
                    ok, value = _receive(proc.stdout)
                except EOFError:
                    code = proc.wait()
                    raise ElectrolocError(f"a worker process died (exit status {code}) while evaluating a forward "
                                          "model; run with ELECTROLOC_WORKERS=1 to see the error in-process") from None
                index = busy.pop(proc)
                if not ok:
                    raise value
                yield index, value
                if pending:
                    nxt, task = pending.pop(0)
                    _send(proc.stdin, task)
                    busy[proc] = nxt
    finally:
        selector.close()
        for proc in procs:
            try:
                proc.stdin.close()  # type: ignore[union-attr]  # a PIPE: never None
            except OSError:
                pass
        for proc in procs:
            try:
                proc.wait(timeout=5 if not busy else 0.1)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _serve() -> None:  # pragma: no cover - runs in the worker processes
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    # Anything the task prints must not corrupt the result stream.
    sys.stdout = sys.stderr
    while True:
        try:
            function, args = _receive(stdin)
        except EOFError:
            return
        try:
            result = (True, function(*args))
        except KeyboardInterrupt:
            return
        except BaseException as exc:  # noqa: BLE001 - shipped back to the caller
            try:
                pickle.dumps(exc)
            except Exception:  # an unpicklable exception: keep its words
                exc = ElectrolocError(f"{type(exc).__name__}: {exc}".splitlines()[0][:300])
            result = (False, exc)
        _send(stdout, result)


if __name__ == "__main__":  # pragma: no cover
    _serve()
