"""Process isolation with hard deadlines: every task runs in its own worker process.

Workers are forked from a forkserver that has numpy, scipy and the problem layer preloaded
(a run starts in ms), or, inside a daemonic process such as a dask nanny worker, started as
a ``python -m polnlos_opt.bench.worker --worker FD`` subprocess. Scripts that call
:func:`polnlos_opt.bench.run_benchmark` or :func:`execute_task` need the usual
``if __name__ == "__main__":`` guard. The parent kills a worker that is still solving at
``hard_limit`` s after ``started`` (:func:`hard_limit`: time_limit + grace; status
``time_limit``); a worker that dies (os._exit, a signal, a segfault) is ``crashed``, with
its exit code and log tail; one that makes no progress while starting (STARTUP_TIMEOUT) or
computing metrics (:data:`.worker.METRICS_TIMEOUT`) is killed and ``failed``. Trace rows a run
streams while solving (``trace`` events) are kept: a run killed at its hard limit records them.

A task is a JSON-serialisable dict: ``kind`` ("prepare", "reference" or "run"), ``id``,
``log_path``, ``hard_limit`` and ``time_limit`` (s), ``threads``, and for a solve
``problem_path`` (a problem file of :mod:`.cache`), ``backend_name``, ``module`` (custom
backend or None), ``options`` (SolverOptions fields), ``f_ref`` and ``x_path`` (or None).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from .metadata import REPO_ROOT

STARTUP_TIMEOUT = 300.0  #: s for a worker to import, load its problem and start solving
_POLL_SECONDS = 60.0  #: longest single wait on a worker's pipe (deadlines are rechecked)

_LIVE: set = set()
_LIVE_LOCK = threading.Lock()
_FORKSERVER_PRELOAD = ["numpy", "scipy.sparse", "scipy.linalg", "threadpoolctl",
                       "polnlos_opt.problem.io", "polnlos_opt.solvers", "polnlos_opt.bench.worker"]
_CONTEXT = {}


def _forkserver_context():
    """A forkserver with numpy/scipy and the problem layer preloaded: a run starts in ms."""
    import multiprocessing as mp

    if "ctx" not in _CONTEXT:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_FORKSERVER_PRELOAD)
        _CONTEXT["ctx"] = ctx
    return _CONTEXT["ctx"]


def default_isolation() -> str:
    """``forkserver``, or ``subprocess`` inside a daemonic process (e.g. a dask nanny worker),
    which multiprocessing forbids to have children."""
    import multiprocessing as mp

    return "subprocess" if mp.current_process().daemon else "forkserver"


class _Worker:
    """A started worker process (either isolation) and the reading end of its events."""

    def __init__(self, task: dict, isolation: str):
        Path(task["log_path"]).parent.mkdir(parents=True, exist_ok=True)
        open(task["log_path"], "wb").close()
        from .worker import METRICS_TIMEOUT, THREAD_ENV, worker_body

        self.metrics_timeout = METRICS_TIMEOUT

        if isolation == "forkserver":
            ctx = _forkserver_context()
            self.conn, w = ctx.Pipe(duplex=False)
            self.proc = ctx.Process(target=worker_body, args=(task, w), daemon=False)
            self.proc.start()
            w.close()
        elif isolation == "subprocess":
            from multiprocessing.connection import Connection

            r, w = os.pipe()
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT)] + (
                [env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
            if task.get("threads", 1):
                env.update({k: str(task.get("threads", 1)) for k in THREAD_ENV})
            with open(task["log_path"], "ab") as log:
                self.proc = subprocess.Popen(
                    [sys.executable, "-m", "polnlos_opt.bench.worker", "--worker", str(w)],
                    stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, pass_fds=(w,),
                    env=env, start_new_session=True, cwd=str(REPO_ROOT))
            os.close(w)
            self.conn = Connection(r, writable=False)
            try:
                self.proc.stdin.write(json.dumps(task).encode())
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        else:
            raise ValueError(f"isolation: must be 'forkserver' or 'subprocess', got {isolation!r}")
        self.pid = self.proc.pid

    def kill(self) -> None:
        """SIGKILL the worker's process group (its children too), then reap it."""
        for kill in (lambda: os.killpg(self.pid, signal.SIGKILL),
                     lambda: os.kill(self.pid, signal.SIGKILL)):
            try:
                kill()
            except (ProcessLookupError, PermissionError):
                pass
        self.wait(None)

    def wait(self, timeout) -> int | None:
        """The exit code, or None if still running after ``timeout`` s (None: forever)."""
        if isinstance(self.proc, subprocess.Popen):
            try:
                return self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                return None
        self.proc.join(timeout)
        return self.proc.exitcode


def kill_live_workers() -> None:
    """SIGKILL every worker this process has started and not yet reaped (on Ctrl-C)."""
    with _LIVE_LOCK:
        workers = list(_LIVE)
    for w in workers:
        w.kill()


def _log_tail(path: Path, n: int = 5) -> str:
    try:
        lines = Path(path).read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])[-600:]


def _exit_description(code) -> str:
    if code is None:
        return "no exit code"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def execute_task(task: dict, isolation: str | None = None) -> dict:
    """Run ``task`` in a fresh worker process with hard deadlines; never raises for it.

    Returns the worker's result dict, or a record with status ``time_limit`` (killed while
    solving past ``task["hard_limit"]`` s), ``crashed`` (died) or ``failed`` (no progress
    during startup or metrics).
    """
    worker = _Worker(task, isolation or default_isolation())
    with _LIVE_LOCK:
        _LIVE.add(worker)
    t_solve = time.monotonic()
    phase, deadline, killed = "starting", t_solve + STARTUP_TIMEOUT, False
    solved_seconds, result, streamed = None, None, []
    try:
        while result is None:
            timeout = deadline - time.monotonic()
            if timeout <= 0:
                killed = True
                worker.kill()
                break
            try:
                if not worker.conn.poll(min(timeout, _POLL_SECONDS)):
                    continue
                msg = json.loads(worker.conn.recv_bytes())
            except (EOFError, OSError):
                break
            if msg["event"] == "started":
                phase, deadline = "solving", time.monotonic() + task["hard_limit"]
                t_solve = time.monotonic()
            elif msg["event"] == "trace":
                streamed.append({**msg["row"], "k": len(streamed)})
            elif msg["event"] == "solved":
                phase, deadline = "metrics", time.monotonic() + worker.metrics_timeout
                solved_seconds = msg["seconds"]
            elif msg["event"] == "done":
                result = msg["result"]
        code = worker.wait(30)
        if code is None:
            worker.kill()
            code = worker.wait(None)
    finally:
        worker.conn.close()
        with _LIVE_LOCK:
            _LIVE.discard(worker)
    tail = _log_tail(task["log_path"])
    if not tail:
        Path(task["log_path"]).unlink(missing_ok=True)
    if result is not None:
        result.update(killed=False, exit_code=code)
        return result
    if killed and phase == "solving":
        return {"status": "time_limit", "killed": True, "exit_code": code,
                "seconds": time.monotonic() - t_solve, "trace": streamed,
                "message": f"killed by the harness after {task['hard_limit']:.3g} s "
                           f"(time limit {task.get('time_limit', 0):g} s + grace)"
                           + (f"; {len(streamed)} trace samples streamed before" if streamed
                              else "")}
    if killed:
        return {"status": "failed", "killed": True, "exit_code": code,
                "seconds": solved_seconds if solved_seconds is not None else float("nan"),
                "message": f"worker killed: no progress during {phase} | {tail}"}
    return {"status": "crashed", "killed": False, "exit_code": code, "trace": streamed,
            "seconds": (solved_seconds if solved_seconds is not None else
                        time.monotonic() - t_solve if phase == "solving" else float("nan")),
            "message": f"worker died during {phase} ({_exit_description(code)}) | {tail}"}


def hard_limit(time_limit: float) -> float:
    """Seconds after ``started`` at which a solving worker is killed: the limit plus grace."""
    return time_limit + max(2.0, 0.25 * time_limit)
