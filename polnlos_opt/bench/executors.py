"""Where tasks run: local threads, or a dask.distributed scheduler.

``--jobs N`` runs N workers at once (threads, each waiting on one isolated worker process);
``--dask ADDRESS`` submits the same tasks to a dask.distributed scheduler, whose workers
start the isolated processes themselves (subprocess isolation inside a daemonic nanny
worker). Dask workers must see the output folder: a shared file system. Both executors
offer ``submit(task)``, ``wait(futures)`` (done, pending after at most 1 s) and ``close``.
"""

from __future__ import annotations

import concurrent.futures as cf
import uuid

from .isolation import execute_task
from .spec import BenchmarkError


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
        done, pending = cf.wait(futures, timeout=1.0, return_when=cf.FIRST_COMPLETED)
        return done, pending

    def close(self, cancel=False):
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


class DaskExecutor:
    """The same tasks on a dask.distributed scheduler (each task's worker spawns the subprocess)."""

    def __init__(self, address: str):
        from distributed import Client

        try:
            self.client = Client(address, timeout=30)
        except (OSError, TimeoutError) as e:
            raise BenchmarkError(f"--dask: cannot connect to scheduler {address!r} ({e})") from None
        self.jobs = max(1, sum(self.client.nthreads().values()))

    def submit(self, task):
        return self.client.submit(execute_task, task, pure=False,
                                  key=f"{task['kind']}-{task['id']}-{uuid.uuid4().hex[:8]}")

    def wait(self, futures):
        from distributed import wait

        try:
            res = wait(list(futures), timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set(), set(futures)
        return set(res.done), set(res.not_done)

    def close(self, cancel=False):
        self.client.close()
