"""Where tasks run: local threads, or a dask.distributed scheduler.

``--jobs N`` runs N workers at once (threads, each waiting on one isolated worker process);
``--dask ADDRESS`` submits the same tasks to a dask.distributed scheduler, whose workers
start the isolated processes themselves (subprocess isolation inside a daemonic nanny
worker). Dask workers must see the output folder: a shared file system. Both executors
offer ``submit(task)``, ``wait(futures)`` (done, pending after at most 1 s) and ``close``.

Lost machines with dask:

* a task whose workers keep dying (dask gives up with ``KilledWorker`` after
  ``distributed.scheduler.allowed-failures`` deaths) is an outcome with status ``failed``
  and a message starting with :data:`LOST_WORKER`; :func:`retry_on_resume` tells the sweep
  that such a row is not final, so the next resume runs it again;
* losing the scheduler (its futures cancelled, the connection closed) raises
  :class:`DaskSchedulerLost`, a BenchmarkError: one ``error:`` line, the rows written so far
  intact, the sweep resumable;
* a scheduler without workers, at the start or for :func:`worker_timeout` s during the sweep,
  raises :class:`DaskNoWorkers` instead of waiting silently (``POLNLOS_DASK_WORKER_TIMEOUT``
  sets the timeout in seconds, default 60).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import os
import time
import uuid

from .isolation import execute_task
from .spec import BenchmarkError

#: message prefix of a task whose dask workers kept dying: recorded, retried on resume
LOST_WORKER = "dask worker lost"
_DEFAULT_WORKER_TIMEOUT = 60.0
#: client-side dask loggers whose errors (with tracebacks) the executor turns into one
#: DaskSchedulerLost message; silenced while a DaskExecutor is open
_QUIET_LOGGERS = ("distributed.client", "distributed.core", "distributed.comm",
                  "distributed.batched", "distributed.utils")


class DaskSchedulerLost(BenchmarkError):
    """The dask scheduler went away during a sweep; rows written so far are intact."""


class DaskNoWorkers(BenchmarkError):
    """The dask scheduler has had no worker for longer than :func:`worker_timeout`."""


def worker_timeout() -> float:
    """Seconds a sweep waits for a dask worker (``POLNLOS_DASK_WORKER_TIMEOUT``, default 60)."""
    raw = os.environ.get("POLNLOS_DASK_WORKER_TIMEOUT", "")
    try:
        value = float(raw) if raw else _DEFAULT_WORKER_TIMEOUT
    except ValueError:
        raise BenchmarkError(f"POLNLOS_DASK_WORKER_TIMEOUT: expected seconds, got {raw!r}") from None
    if not value > 0 or value != value:
        raise BenchmarkError(f"POLNLOS_DASK_WORKER_TIMEOUT: must be > 0, got {raw!r}")
    return value


def retry_on_resume(row: dict) -> bool:
    """Whether a results (or references) row records a task lost with its dask workers, so
    that a resume runs it again instead of keeping the row as final."""
    return str(row.get("message") or "").startswith(LOST_WORKER)


class LocalExecutor:
    """``jobs`` threads, each waiting on one worker subprocess at a time."""

    def __init__(self, jobs: int):
        self.pool = cf.ThreadPoolExecutor(max_workers=jobs)
        self.jobs = jobs

    def submit(self, task):
        """A future of :func:`.isolation.execute_task` (task)."""
        return self.pool.submit(execute_task, task)

    def wait(self, futures):
        """(done, pending) after the first completes or 1 s."""
        return cf.wait(futures, timeout=1.0, return_when=cf.FIRST_COMPLETED)

    def close(self, cancel=False):
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


class _DaskTask:
    """A submitted task: its dask future; ``result()`` turns dying workers into an outcome."""

    def __init__(self, future):
        self.future = future

    def result(self) -> dict:
        from distributed import KilledWorker

        try:
            return self.future.result()
        except KilledWorker as e:
            return {"status": "failed", "killed": True, "seconds": float("nan"),
                    "message": f"{LOST_WORKER}: {type(e).__name__}: {e} (the workers running it "
                               f"kept dying; retried on the next resume)"}


class DaskExecutor:
    """The same tasks on a dask.distributed scheduler (each task's worker spawns the subprocess)."""

    def __init__(self, address: str, *, timeout: float | None = None):
        from distributed import Client

        self.address = address
        self.timeout = worker_timeout() if timeout is None else float(timeout)
        self._levels = {n: logging.getLogger(n).level for n in _QUIET_LOGGERS}
        for n in _QUIET_LOGGERS:
            logging.getLogger(n).setLevel(logging.CRITICAL)
        try:
            self.client = Client(address, timeout=30)
        except Exception as e:  # OSError, TimeoutError, ValueError for a malformed address
            self._restore_logging()
            raise BenchmarkError(f"--dask: cannot connect to scheduler {address!r} ({e})") from None
        try:
            self.client.wait_for_workers(1, timeout=self.timeout)
        except (TimeoutError, OSError):
            self._close()
            raise DaskNoWorkers(f"--dask {address}: no worker joined the scheduler within "
                                f"{self.timeout:g} s; start workers (dask worker {address})") from None
        self.jobs = max(1, sum(self.client.nthreads().values()))
        self._no_workers_since = None

    def submit(self, task):
        try:
            fut = self.client.submit(execute_task, task, pure=False,
                                     key=f"{task['kind']}-{task['id']}-{uuid.uuid4().hex[:8]}")
        except Exception as e:  # a closed connection refuses new work
            raise self._lost(e) from None
        return _DaskTask(fut)

    def wait(self, tasks):
        """(done, pending) after the first completes or 1 s; DaskSchedulerLost or DaskNoWorkers
        instead of waiting on a scheduler that is gone or has no worker."""
        from distributed import wait

        by_future = {t.future: t for t in tasks}
        try:
            res = wait(list(by_future), timeout=1.0, return_when="FIRST_COMPLETED")
            done = set(res.done)
        except TimeoutError:
            done = set()
        except Exception as e:  # FuturesCancelledError, CommClosedError: the scheduler is gone
            raise self._lost(e) from None
        if any(f.status in ("cancelled", "lost") for f in done) or self.client.status != "running":
            raise self._lost(None)
        self._check_workers()
        return ({by_future[f] for f in done}, {t for f, t in by_future.items() if f not in done})

    def _check_workers(self) -> None:
        try:
            n_workers = len(self.client.scheduler_info().get("workers", {}))
        except Exception as e:
            raise self._lost(e) from None
        if n_workers:
            self._no_workers_since = None
            return
        now = time.monotonic()
        if self._no_workers_since is None:
            self._no_workers_since = now
        elif now - self._no_workers_since > self.timeout:
            self._close()
            raise DaskNoWorkers(f"--dask {self.address}: no worker for {self.timeout:g} s; the "
                                f"rows written so far are kept, start workers and rerun to resume")

    def _lost(self, error) -> DaskSchedulerLost:
        why = f" ({type(error).__name__})" if error is not None else ""
        self._close()
        return DaskSchedulerLost(f"--dask {self.address}: lost the scheduler{why}; the rows "
                                 f"written so far are kept, rerun the same command to resume")

    def _close(self) -> None:
        try:
            self.client.close(timeout=5)
        except Exception:  # closing a dead connection: nothing left to release
            pass
        self._restore_logging()

    def _restore_logging(self) -> None:
        for n, level in self._levels.items():
            logging.getLogger(n).setLevel(level)

    def close(self, cancel=False):
        self._close()
