"""Where a sweep's tasks run: in this process, in local worker processes, or on a Dask cluster.

Every engine runs the same function (:func:`electroloc.sweep.work.run_task`)
on the same picklable tasks and hands back ``(task index, result)`` pairs as
they complete; the caller puts results in order, so the outputs do not
depend on the engine or on completion order.

* :class:`InProcess` -- one task after another here, with the batch
  vectorisation inside each task (the default).
* :class:`LocalProcesses` -- ``N`` long-lived worker processes
  (:class:`concurrent.futures.ProcessPoolExecutor`, started by ``spawn``:
  no fork of a process holding threads and open files), each paying the
  import and compile cost once. At most ``N`` tasks are in flight, so when
  a worker dies the suspects are the few tasks that were running; each is
  then re-run alone on a fresh pool, which tells the task that kills its
  worker from its innocent neighbours, and that task is retried
  ``retries`` times before the sweep stops with an error naming its cell.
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

import collections
import signal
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


def _worker_init() -> None:
    # The parent owns Ctrl-C: it stops the sweep and ends the workers. A
    # worker that took SIGINT too would print a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalProcesses:
    """Run tasks in ``workers`` local processes.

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
        self._pool: Any = None  # a ProcessPoolExecutor while one runs

    def _new_pool(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._shutdown()
        self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_worker_init)
        return self._pool

    def _shutdown(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # A stopped sweep must not leave workers computing: end them, then
        # let the executor collect them (it has no public terminate before 3.14).
        processes = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            if p.is_alive():
                p.terminate()
        for p in processes:
            p.join(timeout=5)

    def run(self, fn: Callable, tasks: Sequence[Any], on_step: Callable[[int], None] | None = None
            ) -> Iterator[tuple[int | None, Any]]:
        """Yield ``(index, result)`` as tasks complete, and ``(None, None)`` each second without one (for progress)."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        pending = collections.deque(range(len(tasks)))
        suspects: collections.deque[int] = collections.deque()
        deaths: collections.Counter[int] = collections.Counter()
        inflight: dict[Any, int] = {}
        pool = self._new_pool()
        try:
            while pending or inflight or suspects:
                if suspects:  # alone on the pool: a death now is this task's
                    i = suspects.popleft()
                    try:
                        result = pool.submit(fn, tasks[i]).result()
                    except BrokenProcessPool:
                        deaths[i] += 1
                        if deaths[i] > self.retries:
                            raise TaskFailed(i, f"its worker process died {deaths[i]} times (killed by the system, "
                                                "out of memory?); the cells completed so far are kept") from None
                        suspects.appendleft(i)
                        pool = self._new_pool()
                        continue
                    except ElectrolocError as exc:
                        raise TaskFailed(i, str(exc)) from None
                    yield i, result
                    continue
                while pending and len(inflight) < self.workers:
                    i = pending.popleft()
                    inflight[pool.submit(fn, tasks[i])] = i
                done, _ = wait(list(inflight), timeout=HEARTBEAT, return_when=FIRST_COMPLETED)
                if not done:
                    yield None, None
                    continue
                broken = False
                for future in sorted(done, key=inflight.__getitem__):
                    i = inflight.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        broken = True
                        suspects.append(i)
                        continue
                    except ElectrolocError as exc:
                        raise TaskFailed(i, str(exc)) from None
                    yield i, result
                if broken:  # every task still in flight went down with the pool
                    suspects.extend(sorted(inflight.values()))
                    inflight.clear()
                    pool = self._new_pool()
        finally:
            self._shutdown()

    def close(self) -> None:
        self._shutdown()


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
        shown_address = getattr(address, "scheduler_address", address)
        try:
            self.client = Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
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


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _short(value: Any) -> str:
    text = str(value)
    return text if len(text) <= 80 else text[:77] + "..."

