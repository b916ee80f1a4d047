"""Where a sweep's tasks run: in this process, in local worker processes, or on a Dask cluster.

Every engine runs the same function (:func:`electroloc.sweep.work.run_task`)
on the same picklable tasks and hands back ``(task index, result)`` pairs as
they complete; the caller puts results in order, so the outputs do not
depend on the engine or on completion order.

* :class:`InProcess` -- one task after another here, with the batch
  vectorisation inside each task (the default).
* :class:`LocalProcesses` -- ``N`` long-lived worker processes
  (:mod:`electroloc.workers`: fresh Pythons, no fork of a process holding
  threads and open files, which import only installed packages and end
  when this process does), each paying the import and compile cost once.
  Each worker runs one task at a time, so when a worker dies its task is
  known: it is run again on a fresh worker (the others go on), ``retries``
  times, before the sweep stops with an error naming its cell.
* :class:`DaskEngine` -- an existing Dask distributed cluster, through
  ``dask.distributed.Client`` (optional: ``pip install "electroloc[dask]"``;
  nothing else in electroloc imports Dask). Dask reschedules the tasks of
  a lost worker itself, up to the scheduler's
  ``distributed.scheduler.allowed-failures`` (3 by default), then reports
  ``KilledWorker``, which becomes an error naming the cell.

A task's own error (an :class:`~electroloc.errors.ElectrolocError`, which
pickles with its fields) is not retried: the same input fails the same
way. It reaches the caller as :class:`TaskFailed` with the task's index.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

from ..errors import ElectrolocError

__all__ = ["DaskEngine", "InProcess", "LocalProcesses", "TaskFailed", "make_engine"]

#: Times a task whose worker process died is run again (alone) before the sweep stops.
DEFAULT_RETRIES = 2
#: Seconds between the heartbeats an engine yields while no task completes (they let the progress bar write).
HEARTBEAT = 1.0
#: Seconds to wait for a Dask scheduler to answer, and for its first worker.
DEFAULT_TIMEOUT = 10.0


class TaskFailed(ElectrolocError):
    """A task failed; ``index`` is its position in the task list, ``reason`` what happened."""

    def __init__(self, index: int, reason: str):
        self.index = index
        self.reason = reason
        super().__init__(reason)


class InProcess:
    """Run tasks here, one after another."""

    name = "in-process"
    workers = 1

    def run(self, fn: Callable, tasks: Sequence[Any], on_step: Callable[[int], None] | None = None
            ) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, result)`` of each task in order; ``on_step(index)`` after each filter sample."""
        for i, task in enumerate(tasks):
            try:
                result = fn(task, None if on_step is None else (lambda n, i=i: on_step(i)))
            except ElectrolocError as exc:
                raise TaskFailed(i, str(exc)) from None
            yield i, result

    def close(self) -> None:
        pass


class LocalProcesses:
    """Run tasks in ``workers`` local processes (:mod:`electroloc.workers`).

    Parameters
    ----------
    workers : int
        Worker processes (>= 1).
    retries : int
        Re-runs of a task whose worker died, before giving up on it.
    """

    name = "local processes"

    def __init__(self, workers: int, retries: int = DEFAULT_RETRIES):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ElectrolocError(f"--workers: must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self.retries = retries
        self._outcomes: Any = None  # the pool's generator while one runs

    def run(self, fn: Callable, tasks: Sequence[Any], on_step: Callable[[int], None] | None = None
            ) -> Iterator[tuple[int | None, Any]]:
        """Yield ``(index, result)`` as tasks complete, and ``(None, None)`` each second without one (for progress)."""
        from ..errors import WorkerDied, WorkerError
        from ..workers import run_pool

        self.close()
        self._outcomes = outcomes = run_pool([(fn, (t,)) for t in tasks], self.workers, retries=self.retries,
                                             heartbeat=HEARTBEAT)
        try:
            for i, kind, value in outcomes:
                if i is None:
                    yield None, None
                elif kind == "error":
                    if isinstance(value, ElectrolocError):
                        raise TaskFailed(i, str(value)) from None
                    raise value
                else:
                    yield i, value
        except WorkerDied as exc:
            raise TaskFailed(exc.index, f"its worker process died {exc.deaths} times (last: {exc.how}; killed by "
                                        "the system, out of memory?); the cells completed so far are kept") from None
        except WorkerError as exc:
            raise WorkerError(f"--workers: {exc}; or run without --workers") from None
        finally:
            self.close()

    def close(self) -> None:
        # A stopped sweep must not leave workers computing: closing the pool ends them.
        outcomes, self._outcomes = self._outcomes, None
        if outcomes is not None:
            outcomes.close()


class DaskEngine:
    """Run tasks on an existing Dask distributed cluster.

    Parameters
    ----------
    address : str or object
        The scheduler's address (``tcp://host:8786``), or a
        ``distributed.LocalCluster`` or other cluster object.
    timeout : float, s
        How long to wait for the scheduler, and for a first worker
        (default :data:`DEFAULT_TIMEOUT`).

    Raises
    ------
    ElectrolocError
        Dask is not installed; the scheduler cannot be reached or has no
        workers; a worker cannot import electroloc or runs other versions
        of it, numpy or the plugins than this process (results would then
        not be those of this electroloc, which the cells' keys promise).
    """

    name = "Dask"

    def __init__(self, address: Any, timeout: float | None = None):
        timeout = DEFAULT_TIMEOUT if timeout is None else timeout
        try:
            from distributed import Client
        except ImportError:
            raise ElectrolocError('--scheduler: running on Dask needs dask.distributed: '
                                  'pip install "electroloc[dask]"') from None
        self.address = address
        shown_address = _address_text(getattr(address, "scheduler_address", address))
        if isinstance(address, str):
            _probe(address, timeout, shown_address)
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except Exception as exc:
            raise ElectrolocError(f"--scheduler {shown_address}: cannot reach the Dask scheduler: "
                                  f"{_one_line(exc)}") from None
        try:
            try:
                self.client.wait_for_workers(1, timeout=timeout)
            except (TimeoutError, OSError):
                raise ElectrolocError(f"--scheduler {shown_address}: the scheduler has no workers "
                                      f"(waited {timeout:g} s)") from None
            self._check_workers(shown_address)
        except BaseException:
            self.client.close()
            raise
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def _check_workers(self, address: Any) -> None:
        from .work import worker_versions

        here = worker_versions()
        try:
            found = self.client.run(worker_versions)
        except Exception as exc:
            raise ElectrolocError(f"--scheduler {address}: a worker cannot run electroloc: {_one_line(exc)}") from None
        for worker, there in sorted(found.items()):
            for what in ("electroloc", "numpy", "plugins"):
                if there.get(what) != here[what]:
                    raise ElectrolocError(
                        f"--scheduler {address}: worker {worker} has {what} {_short(there.get(what))}, this process "
                        f"{_short(here[what])}; install the same versions on every worker")

    def run(self, fn: Callable, tasks: Sequence[Any], on_step: Callable[[int], None] | None = None
            ) -> Iterator[tuple[int | None, Any]]:
        """Yield ``(index, result)`` as tasks complete, and ``(None, None)`` each second without one."""
        import time

        from distributed import as_completed

        try:
            from distributed import KilledWorker
        except ImportError:  # pragma: no cover - older layouts
            from distributed.scheduler import KilledWorker
        # A task's key is its unit's key and first run: the same work has the
        # same key, so a repeated submission reuses a result the cluster holds.
        futures = [self.client.submit(fn, t, key=f"electroloc-sweep-{t.key[:20]}-{t.first_run}-{t.n_runs}",
                                      pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        pending = as_completed(futures, loop=self.client.loop)
        quiet_since = time.monotonic()
        try:
            while not pending.is_empty():
                done = pending.next_batch(block=False)
                if not done:
                    if time.monotonic() - quiet_since >= HEARTBEAT:
                        quiet_since = time.monotonic()
                        yield None, None
                    time.sleep(0.05)
                    continue
                quiet_since = time.monotonic()
                for future in sorted(done, key=lambda f: index[f.key]):
                    i = index[future.key]
                    try:
                        result = future.result()
                    except KilledWorker:
                        raise TaskFailed(i, "the Dask workers running it died repeatedly (distributed.scheduler."
                                            "allowed-failures); the cells completed so far are kept") from None
                    except ElectrolocError as exc:
                        raise TaskFailed(i, str(exc)) from None
                    future.release()
                    yield i, result
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        self.client.close()


def make_engine(workers: int | None = None, scheduler: Any = None):
    """The engine for ``--workers N`` or ``--scheduler ADDRESS`` (neither: in-process).

    Raises
    ------
    ElectrolocError
        Both given, or see :class:`LocalProcesses` and :class:`DaskEngine`.
    """
    if workers is not None and scheduler is not None:
        raise ElectrolocError("--workers and --scheduler: give one of them (the Dask cluster has its own workers)")
    if scheduler is not None:
        return DaskEngine(scheduler)
    if workers is not None:
        return LocalProcesses(workers)
    return InProcess()


def _probe(address: str, timeout: float, shown_address: str) -> None:
    """Check that ``address`` is a Dask scheduler that answers, within ``timeout`` seconds, before any Client exists.

    ``Client(address)`` waits with no limit on a server that accepts
    connections and never answers, and a Client that failed to start prints
    a traceback of its own when it is collected; so the address is first
    parsed with Dask's own rules (its protocol must be one Dask knows; not
    ``inproc://``, which names a scheduler inside this very process; for
    ``tls://``, the client's certificates must be configured), then asked
    who it is (Dask's ``identity`` message) on a connection of its own, in a
    thread this process does not wait for beyond ``timeout``.

    Raises
    ------
    ElectrolocError
        One line naming the address and the reason.
    """
    import asyncio
    import threading
    import warnings

    from distributed.comm import connect, parse_address
    from distributed.comm.registry import get_backend
    from distributed.security import Security

    where = f"--scheduler {shown_address}"
    with warnings.catch_warnings():  # e.g. ucx's deprecation: the error below says it in one line
        warnings.simplefilter("ignore")
        try:
            scheme, location = parse_address(address)
            backend = get_backend(scheme)
            if scheme == "inproc":
                raise ElectrolocError(f"{where}: an inproc:// address names a scheduler inside this very process; "
                                      "give the scheduler's tcp:// (or tls://) address")
            backend.get_address_host(location)  # a malformed host or port raises here
        except ElectrolocError:
            raise
        except Exception as exc:
            raise ElectrolocError(f"{where}: not a Dask scheduler address: {_one_line(exc)}") from None
    try:
        connection_args = Security().get_connection_args("client")
    except Exception as exc:  # a Dask TLS configuration naming files that cannot be read
        raise ElectrolocError(f"{where}: the Dask security configuration cannot be used: {_one_line(exc)}") from None
    if scheme == "tls" and connection_args.get("ssl_context") is None:
        raise ElectrolocError(f"{where}: a tls:// scheduler needs this client's certificates; set "
                              "distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and "
                              "distributed.comm.tls.client.key in the Dask configuration (or the variables "
                              "DASK_DISTRIBUTED__COMM__TLS__CA_FILE, ...__CLIENT__CERT, ...__CLIENT__KEY)")

    async def identity():
        comm = await connect(address, timeout=timeout, **connection_args)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    outcome: dict[str, Any] = {}

    def ask() -> None:
        try:
            outcome["reply"] = asyncio.run(asyncio.wait_for(identity(), timeout))
        except BaseException as exc:  # noqa: BLE001 - reported by the waiting thread
            outcome["error"] = exc

    # A daemon thread: a name lookup that hangs must not hold this process.
    thread = threading.Thread(target=ask, daemon=True, name="electroloc-dask-probe")
    thread.start()
    thread.join(timeout + 1.0)
    error = outcome.get("error")
    if thread.is_alive() or isinstance(error, TimeoutError):
        raise ElectrolocError(f"{where}: cannot reach the Dask scheduler: no answer within {timeout:g} s "
                              "(is it a Dask scheduler?)")
    if error is not None:
        raise ElectrolocError(f"{where}: cannot reach the Dask scheduler: {_one_line(error)}")
    reply = outcome.get("reply")
    kind = reply.get("type") if isinstance(reply, dict) else None
    if kind != "Scheduler":
        raise ElectrolocError(f"{where}: this address does not answer as a Dask scheduler "
                              f"(it says it is {_short(kind or type(reply).__name__)})")


def _address_text(address: Any) -> str:
    """The address as a message shows it: on one line, at most 100 characters."""
    text = " ".join(str(address).split()) or repr(address)
    return text if len(text) <= 100 else text[:97] + "..."


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _short(value: Any) -> str:
    text = str(value)
    return text if len(text) <= 80 else text[:77] + "..."

